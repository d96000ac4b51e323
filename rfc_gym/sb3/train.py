"""Train an RFC humanoid with SB3 PPO, the paper's way, with crash-safe checkpoints.

Hyper-parameters come from ONE file, the RL Zoo YAML ``zoo_configs/ppo.yml`` (the same file
``python -m rl_zoo3.train -conf zoo_configs/ppo.yml`` reads); callers may only override sizes
(total timesteps, ``n_envs``, ``n_steps``, ``batch_size``).

Env stack (innermost first)::

    make_train_env(...)       fast RFC vector env (or DummyVecEnv / SubprocVecEnv of gym.make)
    VecResidualRegularizer    + w_reg · r_reg (the YAML's env_wrapper ResidualRegularizer)
    VecMonitor                episode return (regulariser included) / length for SB3's logs
    VecNormalize              running observation normalisation only (norm_reward=False)

Run folder: ``checkpoint.json`` + ``checkpoints/`` (see :mod:`rfc_gym.sb3.checkpoint`),
``tensorboard/`` (SB3 scalars + ``rfc/*`` from :class:`~rfc_gym.sb3.callbacks.RFCTensorboardCallback`
+ ``eval/*``), ``evaluations.jsonl`` and ``imitation.json`` (periodic evaluation from frame 0,
:mod:`rfc_gym.sb3.eval_callback`; the manifest copies the summary and ``train_wall_s``),
``milestones/itNNNNNN/`` (the policy of the evaluation that first met a target, in the shipped
model layout, never pruned: ``rfc-gym eval RUN/milestones/it000035``), ``run.lock`` (held for
the whole run: a second training into the folder is refused, see :mod:`rfc_gym.sb3.run_lock`).
On resume, temporary files of a killed write are removed and the TensorBoard curve is cut back
to the checkpoint's step (no step appears twice).

Presets: the YAML entry ``<ENV_ID>-<PRESET>`` (e.g. ``RFCHumanoid-Implicit-v0-fast``) is a second
recipe for the same env, selected with ``preset="fast"`` (``rfc-gym train --preset fast``). A
preset named like a clip (``RFCHumanoid-Implicit-v0-backflip``) is that clip's own recipe: a new
run of that env and clip without a preset trains with it, as the original RFC kept a config per
motion (``preset="none"``: the env's entry all the same; :func:`default_preset`).
"""

from __future__ import annotations

import copy
import importlib
import inspect
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor, VecNormalize
from torch import nn

import rfc_gym
from rfc_gym.sb3.callbacks import (
    IterationTimer,
    PeriodicCheckpointCallback,
    ResidualActionLayout,
    RFCTensorboardCallback,
    TorchThreadsPerPhase,
    UnstableStepsWarning,
    resume_logger,
)
from rfc_gym.sb3.checkpoint import (
    MILESTONE_DIR,
    Checkpoint,
    CheckpointError,
    check_manifest_fields,
    load_vec_normalize,
    read_checkpoint,
    remove_stale_temp_files,
    save_checkpoint,
    save_snapshot,
)
from rfc_gym.sb3.eval_callback import ImitationEvalCallback, ImitationTargets, RunClock
from rfc_gym.sb3.run_lock import run_lock
from rfc_gym.sb3.policy import RFCPolicy
from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer, residual_layout, residual_scale_of

__all__ = [
    "ENV_IDS",
    "SYNTHESIS_ENV_IDS",
    "TRAIN_ENV_IDS",
    "CONFIG_ENV",
    "VEC_ENV_KINDS",
    "LinearSchedule",
    "ZooHyperparams",
    "TrainConfig",
    "TrainResult",
    "find_config",
    "synthesis_env_id",
    "base_env_id",
    "load_hyperparams",
    "default_preset",
    "NO_PRESET",
    "make_train_env",
    "wrap_train_env",
    "train",
]

#: The RFC (mocap-tracking) env ids.
ENV_IDS: tuple[str, ...] = tuple(rfc_gym.ENV_IDS)
#: The extended-motion-synthesis ids (a CVAE proposes the reference; ``--cvae DIR``).
SYNTHESIS_ENV_IDS: tuple[str, ...] = tuple(rfc_gym.SYNTHESIS_ENV_IDS)
#: Every env id this trainer accepts.
TRAIN_ENV_IDS: tuple[str, ...] = ENV_IDS + SYNTHESIS_ENV_IDS
#: Env kwarg of the synthesis ids naming the CVAE (directory or cvae.pt).
CVAE_KWARG = "cvae_model"
#: Environment variable naming the YAML when it is not passed explicitly.
CONFIG_ENV = "RFC_GYM_PPO_CONFIG"
#: Where the YAML lives in a source checkout (repo_root/zoo_configs/ppo.yml).
_REPO_CONFIG = Path(rfc_gym.__file__).resolve().parent.parent / "zoo_configs" / "ppo.yml"
#: Where a (non-editable) pip install puts it: setup.cfg's [options.data_files] share/rfc_gym.
_INSTALLED_CONFIG_PARTS = ("share", "rfc_gym", "ppo.yml")
#: Base vector env choices for :func:`make_train_env`.
VEC_ENV_KINDS: tuple[str, ...] = ("auto", "fast", "dummy", "subproc")
#: Class path of the Gymnasium regulariser in the YAML; rfc-gym train applies its VecEnv twin.
REGULARIZER_WRAPPER = "rfc_gym.wrappers.residual_regularizer.ResidualRegularizer"
#: TensorBoard run name (SB3 appends _1, _2…; a resumed run continues the latest one).
TB_LOG_NAME = "PPO"
#: Zoo keys that describe the run rather than PPO's constructor.
#: ("callback": RL Zoo's extra callbacks; rfc-gym train adds RFCTensorboardCallback itself.)
_ZOO_RUN_KEYS = {"n_timesteps", "n_envs", "policy", "policy_kwargs", "normalize", "env_wrapper", "env_kwargs", "callback"}
#: The only YAML ``callback`` rfc-gym train understands (it builds its own from --eval-every).
EVAL_CALLBACK = "rfc_gym.sb3.eval_callback.ImitationEvalCallback"
#: The YAML's TensorBoard callback for RL Zoo runs; rfc-gym train builds its own instead.
TB_CALLBACK = "rfc_gym.sb3.callbacks.RFCTensorboardCallback"
#: YAML callbacks that change learning: rfc-gym train builds them with the entry's kwargs, as RL Zoo does.
RECIPE_CALLBACKS = (
    "rfc_gym.sb3.exploration.ResidualStdSchedule",
    "rfc_gym.sb3.regularizer_schedule.RegularizerWeightSchedule",
    "rfc_gym.sb3.residual_scale_schedule.ResidualScaleSchedule",
    "rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty",
)
#: A preset name: the suffix of a YAML entry ``<ENV_ID>-<PRESET>``.
_PRESET_RE = re.compile(r"^[A-Za-z0-9_]+$")
#: The preset that asks for the env's own entry even where the clip has one (``--preset none``).
NO_PRESET = "none"
#: Default number of iterations between periodic evaluations (``--eval-every``).
DEFAULT_EVAL_EVERY = 5
#: PPO constructor keys a YAML entry may set.
_PPO_KEYS = {
    "learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range",
    "clip_range_vf", "normalize_advantage", "ent_coef", "vf_coef", "max_grad_norm", "use_sde",
    "sde_sample_freq", "target_kl", "stats_window_size",
}
#: Torch CPU threads during the rollout. The policy runs on batches of n_envs observations there,
#: and more intra-op threads only contend with the vector env's physics threads (2 shared cores:
#: 1 838 rollout samples/s with 1 thread, 1 126 with 2). The update switches to every usable
#: core (:class:`~rfc_gym.sb3.callbacks.TorchThreadsPerPhase`; BENCHMARKS.md "Train throughput").
DEFAULT_ROLLOUT_THREADS = 1
#: Former name of :data:`DEFAULT_ROLLOUT_THREADS` (benchmarks and scripts import it).
DEFAULT_TORCH_THREADS = DEFAULT_ROLLOUT_THREADS
#: Keys that scale the run (and only these may be overridden from the command line).
SIZE_KEYS = ("n_timesteps", "n_envs", "n_steps", "batch_size")


class LinearSchedule:
    """``initial · progress_remaining`` (RL Zoo's ``lin_<value>`` schedules), picklable."""

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial

    def __repr__(self) -> str:
        return f"lin_{self.initial}"


@dataclass
class ZooHyperparams:
    """One YAML entry, split into what builds the env and what builds PPO.

    :ivar raw: the entry after size overrides (JSON-able; stored in the manifest).
    :ivar n_timesteps: total samples to train on.
    :ivar n_envs: sub-envs stepped per policy step.
    :ivar policy: the policy class (or an SB3 policy name).
    :ivar ppo_kwargs: keyword arguments for ``PPO(...)`` (schedules resolved, policy_kwargs evaluated).
    :ivar normalize_kwargs: ``VecNormalize`` kwargs, or None for no normalisation.
    :ivar wrappers: ``(class path, kwargs)`` of the YAML's ``env_wrapper`` entries, in order.
    :ivar env_kwargs: env kwargs given in the YAML (the CLI's ``--clip`` etc. are added on top).
    :ivar entry: the YAML entry read (``env_id`` itself, or its fallback: :func:`hyperparams_entry`).
    :ivar preset: the preset asked for (None: the env's own entry).
    :ivar eval_callback_kwargs: kwargs of the entry's ``callback`` :data:`EVAL_CALLBACK` (RL Zoo
        form), or None when it names none.
    :ivar recipe_callbacks: ``(class path, kwargs)`` of the entry's :data:`RECIPE_CALLBACKS`.
    """

    raw: dict[str, Any]
    n_timesteps: int
    n_envs: int
    policy: Any
    ppo_kwargs: dict[str, Any]
    normalize_kwargs: dict[str, Any] | None
    wrappers: list[tuple[str, dict[str, Any]]]
    env_kwargs: dict[str, Any]
    entry: str = ""
    preset: str | None = None
    eval_callback_kwargs: dict[str, Any] | None = None
    recipe_callbacks: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    @property
    def samples_per_iteration(self) -> int:
        return self.n_envs * int(self.ppo_kwargs["n_steps"])


def installed_config() -> Path:
    """Where ``pip install`` (non-editable) puts the YAML: ``<sys.prefix>/share/rfc_gym/ppo.yml``."""
    return Path(sys.prefix).joinpath(*_INSTALLED_CONFIG_PARTS)


def find_config(path: str | os.PathLike | None = None) -> Path:
    """The hyper-parameter YAML: ``path``, else ``$RFC_GYM_PPO_CONFIG``, else the source
    checkout's ``zoo_configs/ppo.yml``, else the installed copy (:func:`installed_config`)."""
    candidates = [Path(path)] if path is not None else []
    if path is None and os.environ.get(CONFIG_ENV):
        candidates.append(Path(os.environ[CONFIG_ENV]))
    if path is None:
        candidates += [_REPO_CONFIG, installed_config()]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"PPO hyper-parameter file not found (looked at {', '.join(map(str, candidates))}). Pass "
        f"--config PATH (zoo_configs/ppo.yml of the rfc_gym source tree), set ${CONFIG_ENV}, or "
        "reinstall rfc_gym (pip install rfc_gym installs it under <prefix>/share/rfc_gym/)."
    )


def _same_mode_id(env_id: str, targets: dict[str, str]) -> str:
    """The id in ``targets`` (id → residual mode) with ``env_id``'s residual mode."""
    modes = {**rfc_gym.ENV_IDS, **rfc_gym.SYNTHESIS_ENV_IDS}
    if env_id not in modes:
        raise ValueError(f"unknown env id {env_id!r}; valid: {', '.join(TRAIN_ENV_IDS)}.")
    return next(t for t, m in targets.items() if m == modes[env_id])


def synthesis_env_id(env_id: str) -> str:
    """The synthesis id with ``env_id``'s residual mode (``RFCHumanoid-Implicit-v0`` →
    ``RFCHumanoidSynthesis-Implicit-v0``); a synthesis id maps to itself."""
    return _same_mode_id(env_id, rfc_gym.SYNTHESIS_ENV_IDS)


def base_env_id(env_id: str) -> str:
    """The RFC (mocap) id with ``env_id``'s residual mode; an RFC id maps to itself."""
    return _same_mode_id(env_id, rfc_gym.ENV_IDS)


def preset_entry(env_id: str, preset: str | None) -> str:
    """The YAML entry name of ``env_id``'s ``preset``: ``<ENV_ID>-<PRESET>`` (None: ``env_id``)."""
    if preset is None:
        return env_id
    if not _PRESET_RE.match(str(preset)):
        raise ValueError(f"preset {preset!r} must be letters, digits or '_' (the YAML entry is <ENV_ID>-<PRESET>).")
    return f"{env_id}-{preset}"


def presets_of(env_id: str, entries: Any) -> list[str]:
    """The presets the YAML ``entries`` define for ``env_id`` (entries ``<ENV_ID>-<PRESET>``)."""
    if not isinstance(entries, dict):
        return []
    prefix = f"{env_id}-"
    return sorted(k[len(prefix):] for k in entries if isinstance(k, str) and k.startswith(prefix) and _PRESET_RE.match(k[len(prefix):]))


def default_preset(env_id: str, clip: str | None, preset: str | None, config: str | os.PathLike | None = None) -> str | None:
    """The preset a new run trains with: ``preset`` as asked (:data:`NO_PRESET`: None, the env's
    own entry); without one, the clip's own recipe, preset ``clip``, where the YAML has the entry
    ``<ENV_ID>-<CLIP>`` for ``env_id`` itself; else None."""
    if preset == NO_PRESET:
        return None
    if preset is not None or not clip or not _PRESET_RE.match(str(clip)):
        return preset
    _, table = _read_table(config)
    return clip if isinstance(table, dict) and preset_entry(env_id, clip) in table else None


def _read_table(config: str | os.PathLike | None) -> tuple[Path, Any]:
    """The hyper-parameter YAML's path (:func:`find_config`) and its parsed content."""
    path = find_config(config)
    try:
        with open(path, encoding="utf-8") as fh:
            return path, yaml.safe_load(fh)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read the hyper-parameter YAML {path} ({exc}); pass --config zoo_configs/ppo.yml or fix it.") from exc


def hyperparams_entry(env_id: str, entries: Any, preset: str | None = None) -> str | None:
    """The YAML entry that configures ``env_id`` (with ``preset``: ``<ENV_ID>-<PRESET>``): its
    own, else, for a synthesis id, the entry of the RFC id with the same residual mode (the
    synthesis trains the same policy with the same PPO; that entry also has the right
    ``env_wrapper``: the regulariser for a residual, none for NoResidual, which the Implicit
    synthesis entry would get wrong). None if neither exists."""
    if not isinstance(entries, dict):
        return None
    if preset_entry(env_id, preset) in entries:
        return preset_entry(env_id, preset)
    if env_id in SYNTHESIS_ENV_IDS and preset_entry(base_env_id(env_id), preset) in entries:
        return preset_entry(base_env_id(env_id), preset)
    return None


def _eval_python(text: str, what: str) -> Any:
    # RL Zoo evals these strings with nn / th in scope; do the same, with only harmless builtins.
    namespace = {"__builtins__": {"dict": dict, "list": list, "tuple": tuple, "float": float, "int": int}, "nn": nn, "th": th}
    try:
        return eval(text, namespace)  # noqa: S307 - trusted config file, like RL Zoo
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"cannot evaluate {what} {text!r} from the YAML: {exc}. Write it as e.g. \"dict(a=1)\".") from exc


def _schedule(value: Any, key: str) -> Any:
    if isinstance(value, str):
        kind, _, initial = value.partition("_")
        if kind != "lin":
            raise ValueError(f"{key}: {value!r} is not a number or 'lin_<value>'; fix the YAML.")
        return LinearSchedule(float(initial))
    if isinstance(value, (int, float)):
        return float(value)
    raise ValueError(f"{key}: {value!r} is not a number or 'lin_<value>'; fix the YAML.")


def _import(path: str) -> Any:
    module, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot import {path!r} named in the YAML ({exc}); fix the dotted path.") from exc


def _wrapper_entries(value: Any) -> list[tuple[str, dict[str, Any]]]:
    """RL Zoo's ``env_wrapper`` forms: null, "a.B", {"a.B": {kw}}, or a list of those."""
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((str(name), dict(kwargs or {})))
        else:
            raise ValueError(f"env_wrapper entry {item!r} must be a class path or {{path: {{kwargs}}}}; fix the YAML.")
    return out


def _rescale_batch_size(raw: dict[str, Any], yaml_entry: dict[str, Any], overrides: dict[str, Any], path: Path) -> None:
    """Keep the YAML's mini-batches per epoch when --n-envs / --n-steps change the samples per
    iteration and --batch-size is not given; refuse a batch larger than an iteration.

    The paper's 50 000 samples in mini-batches of 2048 are ~24 mini-batches per epoch; 50 × 100
    samples keep 25 with mini-batches of 200 (a divisor of the iteration within ~25 % of
    2048 × 5000 / 50 000 = 205; SB3 would otherwise train one truncated batch of 5000 per epoch
    and warn).
    """
    spi = int(raw.get("n_envs", 1)) * int(raw.get("n_steps", 2048))
    yaml_spi = int(yaml_entry.get("n_envs", 1)) * int(yaml_entry.get("n_steps", 2048))
    if overrides.get("batch_size") is None and spi != yaml_spi and "batch_size" in raw:
        target = int(yaml_entry["batch_size"]) * spi / yaml_spi
        # A divisor of the iteration near the target (SB3 warns about, and trains, a truncated last
        # mini-batch otherwise), else the target itself.
        divisors = [d for d in range(2, spi + 1) if spi % d == 0 and 0.75 * target <= d <= 1.34 * target]
        raw["batch_size"] = min(divisors, key=lambda d: abs(d - target)) if divisors else max(2, min(spi, round(target)))
    if int(raw.get("batch_size", 64)) > spi:
        raise ValueError(
            f"batch_size {raw['batch_size']} is larger than the {spi} samples of one iteration (n_envs "
            f"{raw.get('n_envs', 1)} x n_steps {raw.get('n_steps', 2048)}); pass --batch-size <= {spi} "
            f"(or leave it out: it then keeps {path.name}'s mini-batches per epoch)."
        )


def load_hyperparams(
    env_id: str,
    config: str | os.PathLike | None = None,
    overrides: dict[str, int | None] | None = None,
    preset: str | None = None,
) -> ZooHyperparams:
    """Read ``env_id``'s entry of the YAML (``<ENV_ID>-<PRESET>`` with ``preset``; or the
    fallback of :func:`hyperparams_entry`) and apply size overrides (None values are ignored).
    When n_envs / n_steps change the samples per iteration and batch_size is not given,
    batch_size is rescaled to keep the YAML's number of mini-batches per epoch; a batch_size
    above the samples per iteration is refused.

    :raises ValueError: unknown env id or preset, an override of a non-size key, or a key we do
        not support.
    """
    path, table = _read_table(config)
    entry = hyperparams_entry(env_id, table, preset)
    if entry is None and preset is not None:
        known = presets_of(env_id, table) or (presets_of(base_env_id(env_id), table) if env_id in SYNTHESIS_ENV_IDS else [])
        raise ValueError(
            f"{path} has no entry {preset_entry(env_id, preset)!r} for preset {preset!r}; presets of {env_id}: "
            f"{', '.join(known) or 'none'}. Add the entry, fix --preset, or drop it for the paper's recipe."
        )
    if entry is None:
        known = ", ".join(sorted(table)) if isinstance(table, dict) else "none"
        raise ValueError(f"{path} has no entry for {env_id!r}; entries: {known}. Add one or fix --env.")
    raw = copy.deepcopy(table[entry])
    for key, value in (overrides or {}).items():
        if key not in SIZE_KEYS:
            raise ValueError(f"only sizes may be overridden ({', '.join(SIZE_KEYS)}); got {key!r}. Edit {path} instead.")
        if value is not None:
            if int(value) < 1:
                raise ValueError(f"{key} must be >= 1, got {value}.")
            raw[key] = int(value)
    _rescale_batch_size(raw, table[entry], overrides or {}, path)
    unknown = set(raw) - _ZOO_RUN_KEYS - _PPO_KEYS
    if unknown:
        raise ValueError(
            f"{path} entry {entry!r} has keys rfc-gym train does not support: {sorted(unknown)}; "
            f"supported: {sorted(_ZOO_RUN_KEYS | _PPO_KEYS)}. Remove them or train with RL Zoo."
        )
    eval_callback_kwargs = None
    recipe_callbacks = []
    for name, kwargs in _wrapper_entries(raw.get("callback")):
        if name == TB_CALLBACK:
            continue  # rfc-gym train adds its own (with its timer)
        if name in RECIPE_CALLBACKS:
            recipe_callbacks.append((name, kwargs))
        elif name == EVAL_CALLBACK:
            eval_callback_kwargs = kwargs
        else:
            raise ValueError(
                f"{path} entry {entry!r} names callback {name!r}; rfc-gym train runs only its own "
                f"({TB_CALLBACK}, and {EVAL_CALLBACK} set with --eval-every) and {', '.join(RECIPE_CALLBACKS)}. "
                "Remove it or train with RL Zoo."
            )
    env_kwargs = raw.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{path} entry {entry!r}: env_kwargs must be a mapping (KEY: VALUE), got {env_kwargs!r}.")
    ppo_kwargs = {k: raw[k] for k in _PPO_KEYS if k in raw}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in ppo_kwargs:
            ppo_kwargs[key] = _schedule(ppo_kwargs[key], key)
    ppo_kwargs.setdefault("n_steps", 2048)
    policy_kwargs = raw.get("policy_kwargs")
    if isinstance(policy_kwargs, str):
        policy_kwargs = _eval_python(policy_kwargs, "policy_kwargs")
    if policy_kwargs:
        ppo_kwargs["policy_kwargs"] = dict(policy_kwargs)
    policy = raw.get("policy", "MlpPolicy")
    if isinstance(policy, str) and "." in policy:
        policy = _import(policy)
    normalize = raw.get("normalize", False)
    normalize_kwargs: dict[str, Any] | None
    if isinstance(normalize, str):
        normalize = _eval_python(normalize, "normalize")
    if normalize is True:
        normalize_kwargs = {}
    elif isinstance(normalize, dict):
        normalize_kwargs = dict(normalize)
    else:
        normalize_kwargs = None
    if normalize_kwargs is not None and "gamma" in raw:
        normalize_kwargs["gamma"] = float(raw["gamma"])  # as RL Zoo does (only used by norm_reward)
    return ZooHyperparams(
        raw=raw,
        n_timesteps=int(float(raw["n_timesteps"])),
        n_envs=int(raw.get("n_envs", 1)),
        policy=policy,
        ppo_kwargs=ppo_kwargs,
        normalize_kwargs=normalize_kwargs,
        wrappers=_wrapper_entries(raw.get("env_wrapper")),
        env_kwargs=dict(env_kwargs),
        entry=entry,
        preset=preset,
        eval_callback_kwargs=eval_callback_kwargs,
        recipe_callbacks=recipe_callbacks,
    )


def _fast_vec_env_factory() -> Any | None:
    try:
        module = importlib.import_module("rfc_gym.sb3.vec_env")
    except ImportError:
        return None
    return getattr(module, "make_sb3_vec_env", None)


def make_train_env(
    env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any] | None = None, kind: str = "auto"
) -> VecEnv:
    """The base (unwrapped) vector env of the rollout: THE place that picks the implementation.

    :param kind: ``"fast"`` the RFC vector env (``rfc_gym.sb3.vec_env.make_sb3_vec_env``),
        ``"dummy"`` / ``"subproc"`` SB3's DummyVecEnv / SubprocVecEnv over ``gym.make(env_id)``,
        ``"auto"`` fast when available and the id is an RFC (mocap) id, else dummy. The
        synthesis ids wrap a Gymnasium env (the CVAE proposes each env's reference), which the
        fast env does not batch: they run in a DummyVecEnv (or SubprocVecEnv).
    :param seed: sub-env i is seeded with ``seed + i``.
    """
    if kind not in VEC_ENV_KINDS:
        raise ValueError(f"unknown vector env kind {kind!r}; choose one of {', '.join(VEC_ENV_KINDS)}.")
    env_kwargs = dict(env_kwargs or {})
    if env_id not in ENV_IDS and kind == "fast":
        raise ValueError(
            f"the fast RFC vector env steps the RFC ids ({', '.join(ENV_IDS)}), not {env_id!r}; "
            "use --vec-env auto, dummy or subproc."
        )
    fast = _fast_vec_env_factory() if kind in ("auto", "fast") and env_id in ENV_IDS else None
    if kind == "fast" and fast is None:
        raise ValueError(
            "the fast RFC vector env (rfc_gym.sb3.vec_env.make_sb3_vec_env) is not available in this "
            "install; use --vec-env dummy or subproc."
        )
    if fast is not None:
        return fast(env_id, n_envs, seed, **env_kwargs)
    def make(rank: int):
        def _thunk() -> gym.Env:
            # SubprocVecEnv workers unpickle this closure by value, so they must register the ids.
            import rfc_gym  # noqa: F401, PLC0415

            return gym.make(env_id, **env_kwargs)

        return _thunk

    factories = [make(i) for i in range(n_envs)]
    venv: VecEnv = SubprocVecEnv(factories, start_method="spawn") if kind == "subproc" else DummyVecEnv(factories)
    venv.seed(seed)
    return venv


def _default_residual_scale() -> float:
    """``RFCHumanoidEnv``'s default ``residual_scale`` (N or N·m per action unit)."""
    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv  # noqa: PLC0415

    return float(inspect.signature(RFCHumanoidEnv.__init__).parameters["residual_scale"].default)


def residual_action_layout(venv: VecEnv, env_kwargs: dict[str, Any] | None = None) -> ResidualActionLayout | None:
    """The residual layout and wrench scale of an RFC vector env (None if it cannot tell).

    The scale is read from sub-env 0's simulation where it lives in this process; a
    SubprocVecEnv cannot send its simulation across (MuJoCo objects do not pickle), so there it
    is ``env_kwargs["residual_scale"]``, else the env's default.
    """
    try:
        mode, num_joint, num_bodies = residual_layout(venv)
        if isinstance(venv, SubprocVecEnv):
            scale = float((env_kwargs or {}).get("residual_scale", _default_residual_scale()))
        else:
            scale = float(venv.get_attr("sim", indices=[0])[0].options.residual_scale)
    except (ValueError, AttributeError, NotImplementedError, KeyError):
        return None
    return ResidualActionLayout(mode, num_joint, num_bodies, scale)


def wrap_train_env(venv: VecEnv, hp: ZooHyperparams, vec_normalize_path: str | os.PathLike | None = None) -> VecEnv:
    """Regulariser (if the YAML asks for it), VecMonitor, then VecNormalize (new or loaded)."""
    for name, kwargs in hp.wrappers:
        if name != REGULARIZER_WRAPPER:
            raise ValueError(
                f"env_wrapper {name!r} has no vector-env version in rfc-gym train (only {REGULARIZER_WRAPPER}); "
                "remove it from the YAML or train with RL Zoo (python -m rl_zoo3.train)."
            )
        venv = VecResidualRegularizer(venv, **kwargs)
    venv = VecMonitor(venv)
    if hp.normalize_kwargs is None:
        return venv
    if vec_normalize_path is not None:
        venv = load_vec_normalize(vec_normalize_path, venv)
        venv.training = True  # keep updating the running statistics where they left off
        return venv
    return VecNormalize(venv, **hp.normalize_kwargs)


@dataclass
class TrainConfig:
    """What to train and where (see ``rfc-gym train --help``).

    :ivar timesteps: total samples of the run (None: the YAML's n_timesteps; on --resume the
        target stored in the checkpoint).
    :ivar n_envs, n_steps, batch_size: size overrides of the YAML (None: YAML / checkpoint).
    :ivar checkpoint_every: K, save after every K iterations (plus at the end).
    :ivar threads: torch CPU threads during the rollout (default :data:`DEFAULT_ROLLOUT_THREADS`);
        None: leave torch's thread count alone in both phases (and ignore ``update_threads``).
    :ivar update_threads: torch CPU threads during the PPO update (None: every usable core).
    :ivar compute_dtype: ``"float32"`` or ``"bfloat16"``: the dtype the policy's networks multiply
        in (``RFCPolicy``'s ``compute_dtype``; bfloat16 halves the update on CPUs with AMX, see
        :mod:`rfc_gym.sb3.policy`). None: the YAML's ``policy_kwargs`` (default float32); on
        ``resume`` the run's own, and a different value is refused.
    :ivar cvae: a CVAE (``rfc-gym cvae train`` output directory or its ``cvae.pt``): train the
        extended motion synthesis, i.e. ``env_id``'s synthesis id (:func:`synthesis_env_id`)
        with ``cvae_model`` = this path, resolved. On ``resume`` None means the run's own CVAE.
    :ivar preset: train with the YAML entry ``<ENV_ID>-<PRESET>`` instead of ``<ENV_ID>``
        (None: the clip's own entry ``<ENV_ID>-<CLIP>`` where the YAML has one, else the paper's;
        :data:`NO_PRESET`: the paper's; on ``resume`` the run's own, and another one is refused).
    :ivar eval_every: evaluate the policy from frame 0 every K iterations
        (:class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback`; also before the first and after
        the last iteration); None: the YAML entry's ``callback`` ``every``, else
        :data:`DEFAULT_EVAL_EVERY`; 0: never. Only the RFC (mocap) ids are evaluated.
    :ivar eval_random_starts: episodes from fixed random frames per evaluation, besides frame 0.
    :ivar eval_targets: imitation thresholds (an :class:`ImitationTargets`, a clip name or
        ``"root_relative_mm=…,global_mm=…,residual_force_n=…"``); None: the clip's own
        (:func:`~rfc_gym.sb3.eval_callback.targets_for_clip`).
    """

    env_id: str
    clip: str
    out_dir: Path
    timesteps: int | None = None
    n_envs: int | None = None
    n_steps: int | None = None
    batch_size: int | None = None
    seed: int = 0
    checkpoint_every: int = 10
    resume: bool = False
    threads: int | None = DEFAULT_ROLLOUT_THREADS
    update_threads: int | None = None
    compute_dtype: str | None = None
    cvae: Path | None = None
    preset: str | None = None
    eval_every: int | None = None
    eval_random_starts: int = 0
    eval_targets: ImitationTargets | str | None = None
    config: Path | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    vec_env: str = "auto"
    progress_bar: bool = True
    tensorboard: bool = True
    device: str = "cpu"
    verbose: int = 1
    extra_callbacks: list[BaseCallback] = field(default_factory=list)


@dataclass
class TrainResult:
    model: PPO
    run_dir: Path
    checkpoint: Checkpoint
    timer: IterationTimer


def _json_safe(value: Any) -> Any:
    return json.loads(json.dumps(value, default=repr))


def _check_resume_sizes(cfg: TrainConfig, manifest: dict[str, Any], path: Path) -> None:
    for key, asked in (("n_envs", cfg.n_envs), ("n_steps", cfg.n_steps), ("batch_size", cfg.batch_size)):
        if asked is not None and int(asked) != int(manifest[key]):
            raise CheckpointError(
                f"checkpoint {path} was trained with {key}={manifest[key]}, --resume asks for {asked}: "
                f"an exact continuation needs the same size. Drop --{key.replace('_', '-')} or start a new "
                "run (another --out)."
            )


def resolve_env(env_id: str, cvae: str | os.PathLike | None, env_kwargs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The env id and kwargs a run trains on: with a CVAE (``cvae``, or a ``cvae_model`` path in
    ``env_kwargs``), ``env_id``'s synthesis id and ``cvae_model`` = the CVAE's absolute path (so a
    resumed run finds it from any directory)."""
    if env_id not in TRAIN_ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; valid: {', '.join(TRAIN_ENV_IDS)}.")
    kwargs = dict(env_kwargs)
    given = kwargs.pop(CVAE_KWARG, None)
    if given is not None and not isinstance(given, (str, os.PathLike)):
        # A CVAE object (Python API): nothing to resolve; it selects the synthesis id all the same.
        if cvae is not None:
            raise ValueError(f"give the CVAE once: cvae={cvae} or env kwarg {CVAE_KWARG}, not both.")
        return synthesis_env_id(env_id), {**kwargs, CVAE_KWARG: given}
    if cvae is not None and given is not None and Path(given).resolve() != Path(cvae).resolve():
        raise ValueError(f"two CVAEs: --cvae {cvae} and the env kwarg {CVAE_KWARG}={given}; give one.")
    cvae = cvae if cvae is not None else given
    if cvae is None:
        if env_id in SYNTHESIS_ENV_IDS:
            raise ValueError(
                f"{env_id} tracks the motion a CVAE proposes; pass --cvae DIR (an `rfc-gym cvae train` "
                f"output), e.g. rfc-gym train --env {base_env_id(env_id)} --cvae runs/cvae."
            )
        return env_id, kwargs
    return synthesis_env_id(env_id), {**kwargs, CVAE_KWARG: str(Path(cvae).resolve())}


def phase_threads_callback(cfg: TrainConfig) -> TorchThreadsPerPhase | None:
    """The per-phase torch thread switch of ``cfg`` (None when ``cfg.threads`` is None)."""
    if cfg.threads is None:
        return None
    return TorchThreadsPerPhase(rollout_threads=int(cfg.threads), update_threads=cfg.update_threads)


def eval_callback(
    cfg: TrainConfig, hp: ZooHyperparams, env_id: str, env_kwargs: dict[str, Any], run_dir: Path, seed: int,
    clock: RunClock,
) -> ImitationEvalCallback | None:
    """The periodic frame-0 evaluation of a run (None: off, or a synthesis id, whose episodes
    follow CVAE motion for 30 s rather than a clip)."""
    # The YAML's callback entry (RL Zoo form) may set every / random_starts / targets / seed /
    # evaluate_at_start; the run fixes the env, the folder and the clock itself; flags win.
    yaml_kwargs = {
        k: v for k, v in (hp.eval_callback_kwargs or {}).items() if k not in ("env_id", "env_kwargs", "log_dir", "clock")
    }
    every = int(yaml_kwargs.pop("every", DEFAULT_EVAL_EVERY))
    if cfg.eval_every is not None:
        every = int(cfg.eval_every)
    if every < 0:
        raise ValueError(f"eval_every must be >= 0 iterations (0: no evaluation), got {every}.")
    if every == 0 or env_id not in ENV_IDS:
        return None
    kwargs: dict[str, Any] = {"seed": seed, "verbose": 0, **yaml_kwargs}
    if cfg.eval_targets is not None:
        kwargs["targets"] = cfg.eval_targets
    if cfg.eval_random_starts:
        kwargs["random_starts"] = int(cfg.eval_random_starts)
    return ImitationEvalCallback(
        every=int(every), env_id=env_id, env_kwargs=env_kwargs, log_dir=run_dir, clock=clock, **kwargs
    )


def train(cfg: TrainConfig) -> TrainResult:
    """Train (or resume) one run; returns the model and the final checkpoint.

    The run folder's lock (:func:`rfc_gym.sb3.run_lock.run_lock`) is held throughout.
    """
    clock = RunClock()  # the run's wall-clock starts here (env construction included)
    if cfg.env_id not in TRAIN_ENV_IDS:
        raise ValueError(f"unknown env id {cfg.env_id!r}; valid: {', '.join(TRAIN_ENV_IDS)}.")
    if "clip" in cfg.env_kwargs and cfg.env_kwargs["clip"] != cfg.clip:
        raise ValueError(
            f"two clips: clip={cfg.clip!r} and the env kwarg clip={cfg.env_kwargs['clip']!r}; give it once (--clip)."
        )
    if cfg.resume and not Path(cfg.out_dir).is_dir():
        read_checkpoint(cfg.out_dir)  # raises "no checkpoint in …" without creating the folder
    with run_lock(cfg.out_dir):
        return _train_locked(cfg, clock)


def _train_locked(cfg: TrainConfig, clock: RunClock) -> TrainResult:
    threads_cb = phase_threads_callback(cfg)
    if cfg.threads is not None:
        th.set_num_threads(int(cfg.threads))  # env construction and the first rollout
    run_dir = Path(cfg.out_dir)
    ckpt: Checkpoint | None = None
    cvae = cfg.cvae
    preset = cfg.preset
    if cfg.resume:
        ckpt = read_checkpoint(run_dir)
        remove_stale_temp_files(run_dir)  # left by a kill during a write; we hold the lock
        if cvae is None and CVAE_KWARG not in cfg.env_kwargs:
            cvae = ckpt.manifest.get("cvae")  # the run's own CVAE (an absolute path)
        stored_preset = ckpt.manifest.get("preset")
        if preset == NO_PRESET and stored_preset is None:
            preset = None
        if preset is not None and preset != stored_preset:
            raise CheckpointError(
                f"{run_dir} was trained with preset {stored_preset!r}; --resume cannot switch it to {preset!r}. "
                "Drop --preset or start a new run (another --out)."
            )
        preset = stored_preset
        clock.offset_s = float(ckpt.manifest.get("train_wall_s") or 0.0)
    env_id, env_kwargs = resolve_env(cfg.env_id, cvae, {**cfg.env_kwargs, "clip": cfg.clip})
    cvae_path = env_kwargs.get(CVAE_KWARG) if isinstance(env_kwargs.get(CVAE_KWARG), str) else None
    if ckpt is not None:
        manifest_path = run_dir / "checkpoint.json"
        check_manifest_fields(ckpt.manifest, {"env_id": env_id, "clip": cfg.clip, "cvae": cvae_path}, manifest_path)
        _check_resume_sizes(cfg, ckpt.manifest, manifest_path)
        sizes = {k: ckpt.manifest[k] for k in ("n_envs", "n_steps", "batch_size")}
        target = int(cfg.timesteps) if cfg.timesteps is not None else int(ckpt.manifest["total_timesteps"])
        seed = int(ckpt.manifest["seed"])
    else:
        if (run_dir / "checkpoint.json").exists():
            raise CheckpointError(
                f"{run_dir} already holds a run ({run_dir / 'checkpoint.json'}). Add --resume to continue "
                "it, or choose another --out."
            )
        sizes = {"n_envs": cfg.n_envs, "n_steps": cfg.n_steps, "batch_size": cfg.batch_size}
        target = None if cfg.timesteps is None else int(cfg.timesteps)
        seed = int(cfg.seed)
        preset = default_preset(env_id, cfg.clip, preset, cfg.config)
    hp = load_hyperparams(env_id, cfg.config, {**sizes, "n_timesteps": target}, preset=preset)
    if cfg.verbose >= 1:
        own = " (the clip's own recipe; --preset none for the env's entry)" if preset is not None and preset == cfg.clip else ""
        print(f"recipe: {hp.entry} of {find_config(cfg.config)}{own}", file=sys.stderr)
    if env_id.endswith("NoResidual-v0") and any(n == REGULARIZER_WRAPPER for n, _ in hp.wrappers):
        raise ValueError(
            f"the YAML entry {hp.entry} applies {REGULARIZER_WRAPPER} to {env_id}, which has no residual; "
            "set env_wrapper: null."
        )
    # The YAML entry's env_kwargs, then the caller's (--env-kwarg, --clip) on top; the manifest
    # stores the merged dict, which rfc-gym eval rebuilds the env from.
    env_kwargs = {**hp.env_kwargs, **env_kwargs}
    if ckpt is not None:
        check_manifest_fields(ckpt.manifest, {"env_kwargs": _json_safe(env_kwargs)}, run_dir / "checkpoint.json")
    # A resumed run reseeds with seed + samples done, so it does not replay the random start
    # frames (and sampling noise) of the run's beginning; a fresh run uses the seed itself.
    run_seed = seed + (ckpt.num_timesteps if ckpt is not None else 0)
    set_random_seed(run_seed)

    base = make_train_env(env_id, hp.n_envs, run_seed, env_kwargs, kind=cfg.vec_env)
    obs_shape = list(base.observation_space.shape or ())
    action_shape = list(base.action_space.shape or ())
    if ckpt is not None:
        for key, now in (("obs_shape", obs_shape), ("action_shape", action_shape)):
            if list(ckpt.manifest[key]) != now:
                base.close()
                raise CheckpointError(
                    f"checkpoint {run_dir / 'checkpoint.json'} was made for {key}={ckpt.manifest[key]} but "
                    f"{env_id} with clip {cfg.clip!r} now has {key}={now} (the env changed). Start a "
                    "new run (another --out) without --resume."
                )
    venv = wrap_train_env(base, hp, ckpt.vec_normalize_path if ckpt is not None else None)
    tb_dir = str(run_dir / "tensorboard") if cfg.tensorboard else None
    if ckpt is not None:
        try:
            model = PPO.load(ckpt.model_path, env=venv, device=cfg.device)
        except Exception as exc:  # noqa: BLE001 - a zip with the right hash but unusable content
            venv.close()
            raise CheckpointError(
                f"model file {ckpt.model_path} cannot be loaded ({type(exc).__name__}: {exc}); it is damaged. "
                "Use an earlier checkpoint or start a new run (another --out)."
            ) from exc
        model.set_random_seed(run_seed)
        model.tensorboard_log = tb_dir
        model.verbose = cfg.verbose
        if tb_dir is not None:
            # Cut the curve back to the checkpoint: a killed run may have logged steps after it.
            model.set_logger(resume_logger(tb_dir, TB_LOG_NAME, cfg.verbose, ckpt.num_timesteps))
    else:
        ppo_kwargs = dict(hp.ppo_kwargs)
        if cfg.compute_dtype is not None:
            if not (isinstance(hp.policy, type) and issubclass(hp.policy, RFCPolicy)):
                venv.close()
                raise ValueError(
                    f"--compute-dtype needs the YAML's policy to be rfc_gym.sb3.policy.RFCPolicy, got {hp.policy!r}."
                )
            ppo_kwargs["policy_kwargs"] = {**(ppo_kwargs.get("policy_kwargs") or {}), "compute_dtype": cfg.compute_dtype}
        model = PPO(hp.policy, venv, seed=seed, device=cfg.device, tensorboard_log=tb_dir, verbose=cfg.verbose, **ppo_kwargs)
    # Policies other than RFCPolicy (a YAML may name SB3's own) multiply in float32.
    compute_dtype = getattr(model.policy, "compute_dtype", "float32")
    if cfg.compute_dtype is not None and cfg.compute_dtype != compute_dtype:  # only on resume
        venv.close()
        raise CheckpointError(
            f"{run_dir} was trained with compute_dtype={compute_dtype}; --resume cannot switch it to "
            f"{cfg.compute_dtype} (the policy would change). Drop --compute-dtype or start a new run."
        )

    meta = {
        "env_id": env_id,
        "clip": cfg.clip,
        "cvae": cvae_path,
        "env_kwargs": _json_safe(env_kwargs),
        "seed": seed,
        "n_envs": hp.n_envs,
        "n_steps": int(hp.ppo_kwargs["n_steps"]),
        "batch_size": int(model.batch_size),
        "samples_per_iteration": hp.samples_per_iteration,
        "total_timesteps": hp.n_timesteps,
        "obs_shape": obs_shape,
        "action_shape": action_shape,
        "hyperparams": _json_safe(hp.raw),
        "hyperparams_entry": hp.entry,
        "preset": preset,
        "vec_env": type(base).__name__,
        "compute_dtype": compute_dtype,
        "rfc_gym_version": rfc_gym.__version__,
    }

    evaluation = eval_callback(cfg, hp, env_id, env_kwargs, run_dir, seed, clock)

    # The wrench unit the env was built with (N or N·m per action unit); only a curriculum
    # (ResidualScaleSchedule) moves it, and set_residual_scale refuses the NoResidual env.
    built_scale = residual_scale_of(base)

    def run_meta(m: PPO) -> dict[str, Any]:
        out = {**meta, "train_wall_s": clock(), "evaluation": evaluation.summary() if evaluation else None}
        # The policy is evaluated with the unit it has now been trained for.
        scale_now = residual_scale_of(m.get_env())  # not `base`: keep the env out of this closure
        if scale_now is not None and scale_now != built_scale:
            out["eval_env_kwargs"] = {"residual_scale": scale_now}
        return out

    def save(m: PPO, iteration: int) -> None:
        save_checkpoint(run_dir, m, m.get_vec_normalize_env(), iteration, run_meta(m))

    def keep_milestone(m: PPO, targets: list[str], record: dict[str, Any]) -> None:
        # Periodic checkpoints are pruned; the policy that first met a target is kept for good.
        iteration = int(record["iteration"])
        save_snapshot(run_dir / MILESTONE_DIR / f"it{iteration:06d}", m, m.get_vec_normalize_env(),
                      {**run_meta(m), "iteration": iteration, "milestone": targets, "milestone_eval": record})

    if evaluation is not None:
        evaluation.on_first_crossing = keep_milestone

    timer = IterationTimer()
    checkpoints = PeriodicCheckpointCallback(save, cfg.checkpoint_every, hp.samples_per_iteration)
    tb = RFCTensorboardCallback(timer, residual=residual_action_layout(base, env_kwargs))
    # The evaluation runs before the checkpoint at the same rollout start, so the manifest holds it.
    unstable = UnstableStepsWarning(hint=f"env kwargs {_json_safe(env_kwargs)}")
    recipe = [_import(name)(**kwargs) for name, kwargs in hp.recipe_callbacks]
    # At each rollout start the evaluation and the checkpoint come before the recipe's schedules,
    # so they see the env as the last update trained for (a ResidualScaleSchedule's unit); the
    # TensorBoard callback comes after them, to log the coming rollout in its unit.
    callbacks = CallbackList(
        [cb for cb in (threads_cb, timer, evaluation, checkpoints) if cb is not None]
        + recipe
        + [tb, unstable]
        + list(cfg.extra_callbacks)
    )
    remaining = hp.n_timesteps - model.num_timesteps
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                reset_num_timesteps=ckpt is None,
                tb_log_name=TB_LOG_NAME,
                progress_bar=cfg.progress_bar,
            )
        final_iteration = model.num_timesteps // hp.samples_per_iteration
        if ckpt is None or final_iteration != ckpt.iteration:
            save(model, final_iteration)
    finally:
        venv.close()
    return TrainResult(model=model, run_dir=run_dir, checkpoint=read_checkpoint(run_dir), timer=timer)

