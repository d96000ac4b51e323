"""Pretrained policies in one line: ``model, env = rfc_gym.models.load("cartwheel-implicit")``.

A shipped model is a folder ``models/NAME/`` of the source tree (or of ``$RFC_GYM_MODELS_DIR``)::

    models/NAME/model.zip          the SB3 PPO model (PPO.save), without the optimizer's state
    models/NAME/vecnormalize.pkl   its observation statistics (VecNormalize.save), same moment
    models/NAME/manifest.json      env id, clip, env kwargs, samples trained, SHA-256 of both files

:func:`load` returns the model and a ready :class:`~stable_baselines3.common.vec_env.VecEnv` of the
env it was trained on: the right id, clip and env kwargs, the residual regulariser (as in training),
and the observation statistics loaded and frozen (``training=False``, ``norm_reward=False``), so
that SB3's own tools work on it::

    from stable_baselines3.common.evaluation import evaluate_policy
    model, env = rfc_gym.models.load("cartwheel-implicit")
    mean_return, std_return = evaluate_policy(model, env, n_eval_episodes=5)

The same folders work in the CLI (``rfc-gym eval models/NAME``, ``rfc-gym view models/NAME``),
and ``load`` also takes any run :func:`rfc_gym.sb3.loading.load_policy` accepts (an
``rfc-gym train`` run, an RL Zoo run, a model .zip). :func:`package` makes a shipped folder from
an ``rfc-gym train`` run.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

__all__ = ["MODELS_ENV", "models_dir", "available", "resolve", "load", "make_env", "package", "resolved_env_kwargs",
           "strip_optimizer_state"]

#: Environment variable naming another folder of shipped models.
MODELS_ENV = "RFC_GYM_MODELS_DIR"
_REPO_MODELS = Path(__file__).resolve().parent.parent / "models"


def models_dir() -> Path:
    """``$RFC_GYM_MODELS_DIR``, else the source tree's ``models/``."""
    return Path(os.environ[MODELS_ENV]) if os.environ.get(MODELS_ENV) else _REPO_MODELS


def available() -> list[str]:
    """Names of the shipped models (folders with a manifest.json)."""
    root = models_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "manifest.json").is_file())


def resolve(name_or_path: str | os.PathLike) -> Path:
    """A path as given if it exists, else ``models_dir() / name``; an unknown name is an error."""
    path = Path(name_or_path)
    if path.exists():
        return path
    shipped = models_dir() / str(name_or_path)
    if shipped.is_dir():
        return shipped
    names = available()
    raise FileNotFoundError(
        f"{name_or_path} does not exist, and no shipped model has that name in {models_dir()} (shipped: "
        f"{', '.join(names) or 'none yet'}). Pass a run folder, a model .zip, or one of those names."
    )


def make_env(policy: Any, clip: str | None = None, n_envs: int = 1, seed: int = 0, regularize: bool = True,
             **env_kwargs: Any):
    """The VecEnv a :class:`~rfc_gym.sb3.loading.LoadedPolicy` acts in: its env id, clip and kwargs
    (``env_kwargs`` on top), the residual regulariser where the env has a residual (the reward of
    training), SB3's Monitor, and its statistics."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

    import rfc_gym  # noqa: F401 - registers the ids
    from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

    clip = clip or policy.clip
    if not clip:
        raise ValueError(f"{policy.source} does not record the clip it was trained on; pass clip=NAME.")
    kwargs = {**policy.env_kwargs, **env_kwargs, "clip": clip}

    def thunk() -> gym.Env:
        env = gym.make(policy.env_id, **kwargs)
        if regularize and getattr(env.unwrapped, "residual_mode", "none") != "none":
            env = ResidualRegularizer(env)
        return Monitor(env)  # episode returns / lengths for SB3's evaluate_policy

    venv: VecEnv = DummyVecEnv([thunk] * int(n_envs))
    venv.seed(seed)
    if policy.obs_rms is not None:
        stats = policy.obs_rms
        stats.set_venv(venv)  # checks the observation space; training and norm_reward are off
        return stats
    return venv


def load(name_or_path: str | os.PathLike, clip: str | None = None, n_envs: int = 1, seed: int = 0,
         normalize: bool = True, start_frame: int | str = 0, regularize: bool = False, **env_kwargs: Any):
    """(SB3 model, VecEnv) of a shipped model name or any run / model path (module docstring).

    :param clip: clip to act on (default: the one it was trained on).
    :param start_frame: the reference frame every episode starts from: 0, as ``rfc-gym eval``
        reports, or ``"random"`` (reference-state initialisation, as in training).
    :param regularize: add the residual regulariser's reward to the env's (training's reward);
        False, the default, gives the imitation reward alone, the return ``rfc-gym eval`` reports.
    :param env_kwargs: env constructor arguments on top of the training run's.
    :raises FileNotFoundError: unknown name; :class:`~rfc_gym.sb3.loading.PairingError`: the
        statistics are missing or from another moment.
    """
    from rfc_gym.sb3.loading import load_policy

    policy = load_policy(resolve(name_or_path), normalize=normalize)
    env = make_env(policy, clip=clip, n_envs=n_envs, seed=seed, regularize=regularize,
                   **{**env_kwargs, "start_frame": start_frame})
    for what in ("observation", "action"):
        # The innermost VecEnv's: VecNormalize keeps the spaces it was pickled with.
        want, got = getattr(policy.model, f"{what}_space").shape, getattr(env.unwrapped, f"{what}_space").shape
        if want != got:
            env.close()
            raise ValueError(
                f"{policy.source} expects {what}s of shape {want}, the env ({policy.env_id}) has {got}; load it with "
                "the env settings it was trained with."
            )
    return policy.model, env


def package(
    run_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    notes: str = "",
    eval_report: dict | None = None,
) -> Path:
    """Make a shipped model folder ``out_dir`` from the latest checkpoint of an ``rfc-gym train`` run,
    or from one of its milestone snapshots (``RUN/milestones/itNNNNNN``: the policy that first met
    a target).

    Copies the verified model (without the optimizer's state, :func:`strip_optimizer_state`) and
    statistics, each written atomically, and writes manifest.json last (atomically). The manifest
    carries the env id, clip, env kwargs (every setting, resolved: :func:`resolved_env_kwargs`),
    recipe (hyperparams), seed, samples, the run's wall-clock (``train_wall_s``) and its periodic
    evaluation summary (first crossings of the targets), ``notes`` and, if given, an ``rfc-gym
    eval --json`` report of the checkpoint (``eval``: what the shipped-model test compares
    against; the paths it names are rewritten as ``models/NAME/...``, so the manifest names no
    machine path). Returns the manifest path.
    """
    from rfc_gym._atomic import atomic_path, atomic_write_text
    from rfc_gym.mocap.data import sha256_file
    from rfc_gym.sb3.checkpoint import MANIFEST_NAME, SNAPSHOT_MANIFEST, read_checkpoint

    if (Path(run_dir) / SNAPSHOT_MANIFEST).is_file() and not (Path(run_dir) / MANIFEST_NAME).is_file():
        m, sources = _snapshot(Path(run_dir))
    else:
        ckpt = read_checkpoint(run_dir)
        m, sources = ckpt.manifest, {"model": ckpt.model_path, "vec_normalize": ckpt.vec_normalize_path}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, dict[str, str]] = {}
    for key, name in (("model", "model.zip"), ("vec_normalize", "vecnormalize.pkl")):
        src = sources.get(key)
        if src is None:
            continue
        with atomic_path(out / name) as tmp:
            if key == "model":
                strip_optimizer_state(src, tmp)
            else:
                shutil.copyfile(src, tmp)
        files[key] = {"path": name, "sha256": sha256_file(out / name)}
    manifest = {
        "format": 1,
        "env_kwargs": resolved_env_kwargs(m["env_id"], {**(m.get("env_kwargs") or {}),
                                                        **({"clip": m["clip"]} if m.get("clip") else {})}),
        **{k: m.get(k) for k in ("env_id", "clip", "cvae", "num_timesteps", "iteration", "seed",
                                  "hyperparams", "hyperparams_entry", "compute_dtype", "rfc_gym_version",
                                  "train_wall_s", "evaluation")},
        **({"milestone": m["milestone"]} if m.get("milestone") else {}),
        "notes": notes,
        "eval": None if eval_report is None else {**eval_report, **_shipped_paths(eval_report, out)},
        "files": files,
    }
    path = out / "manifest.json"
    atomic_write_text(path, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return path


#: Env kwargs that say where data lives or how frames are drawn, not what the policy was trained on.
_MACHINE_KWARGS = ("data_dir", "render_mode", "width", "height", "camera_name", "start_frame")


def resolved_env_kwargs(env_id: str, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Every setting of ``env_id`` built with ``env_kwargs`` that decides what the policy acts in:
    the env's pickled kwargs, which hold what its None defaults stood for (``kd_ratio``,
    ``feedforward``), so a shipped model keeps its env when the defaults change. Leaves out what
    says where data lives or how frames are drawn (``_MACHINE_KWARGS``) and the default
    ``config``; an env built from other objects (a ``config`` or ``reference`` of its own) is
    refused: a manifest holds JSON."""
    import gymnasium as gym

    import rfc_gym  # noqa: F401 - registers the ids
    from rfc_gym.config import DEFAULT_HUMANOID

    if gym.spec(env_id).entry_point != "rfc_gym.envs.humanoid_env:RFCHumanoidEnv":
        # A synthesis env's settings are its wrapper's (cvae, horizon) on top of a generated
        # reference: the run's own kwargs are what rebuilds it.
        return dict(env_kwargs)
    env = gym.make(env_id, **env_kwargs)
    given = dict(env.unwrapped._ezpickle_kwargs)  # gymnasium.utils.EzPickle's record of them
    env.close()
    out: dict[str, Any] = {}
    for key, value in given.items():
        default_object = (key == "config" and value == DEFAULT_HUMANOID) or (key == "reference" and value is None)
        if key in _MACHINE_KWARGS or default_object:
            continue
        if isinstance(value, tuple):
            value = list(value)
        try:
            json.dumps(value)
        except TypeError as exc:
            raise ValueError(f"{env_id}'s {key}={value!r} cannot go in a manifest (not JSON); package a run "
                             "whose env is built from named settings.") from exc
        out[key] = value
    return out


def _shipped_paths(report: dict, out: Path) -> dict[str, str]:
    """The paths an ``rfc-gym eval`` report names, as ``models/NAME/...`` of the shipped folder."""
    folder = f"{out.parent.name}/{out.name}"
    names = {"model": folder, "model_file": f"{folder}/model.zip", "statistics": f"{folder}/vecnormalize.pkl"}
    return {key: path for key, path in names.items() if key in report}


#: The entry of an SB3 model zip that holds the policy's optimizer (``PPO.save``).
_OPTIMIZER_ENTRY = "policy.optimizer.pth"


def strip_optimizer_state(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Copy the SB3 model zip ``src`` to ``dst`` without its optimizer's state.

    Adam's moment estimates are two thirds of an RFC policy's zip (3.2 of 4.9 MB) and are needed
    only to continue the same training run, which resumes from the run folder, not from a shipped
    model. ``PPO.load`` requires the optimizer entry, so it is kept with its hyper-parameters
    (``param_groups``: learning rates, the actor's gradient-norm limit) and an empty ``state``;
    training a loaded model starts Adam afresh. Every other entry is copied byte for byte.
    """
    import io
    import zipfile

    import torch

    try:
        zin = zipfile.ZipFile(src)
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{src} is not an SB3 model zip (PPO.save): {exc}") from exc
    with zin:
        names = zin.namelist()
        if _OPTIMIZER_ENTRY not in names:
            raise ValueError(f"{src} is not an SB3 model zip with an optimizer (no {_OPTIMIZER_ENTRY} among {names})")
        with zipfile.ZipFile(dst, "w") as zout:
            for info in zin.infolist():
                data = zin.read(info)
                if info.filename == _OPTIMIZER_ENTRY:
                    state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
                    state["state"] = {}
                    buffer = io.BytesIO()
                    torch.save(state, buffer)
                    data = buffer.getvalue()
                zout.writestr(info, data)


def _snapshot(folder: Path) -> tuple[dict[str, Any], dict[str, Path | None]]:
    """(manifest, {"model", "vec_normalize": path}) of a snapshot folder, its files verified."""
    from rfc_gym.mocap.data import sha256_file
    from rfc_gym.sb3.checkpoint import SNAPSHOT_MANIFEST, CheckpointError

    path = folder / SNAPSHOT_MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read {path} ({exc}); the snapshot is damaged.") from exc
    sources: dict[str, Path | None] = {"vec_normalize": None}
    for key, entry in (manifest.get("files") or {}).items():
        file = folder / entry["path"]
        if not file.is_file() or sha256_file(file) != entry["sha256"]:
            raise CheckpointError(f"{file} is missing or does not match the SHA-256 in {path}.")
        sources[key] = file
    if "model" not in sources:
        raise CheckpointError(f"{path} names no model file.")
    return manifest, sources
