"""The training recipe: one entry of the RL Zoo YAML ``zoo_configs/ppo.yml``, read and checked.

``rfc-gym train`` and ``python -m rl_zoo3.train -conf zoo_configs/ppo.yml`` read the same file, one
entry per registered env id (a synthesis id without an entry uses the entry of the RFC id with
its residual mode). The CLI may only change sizes (:data:`SIZE_KEYS`). Everything is checked
before anything is built: each number against a bound that :data:`LIMITS` names, the Python
expressions of ``policy_kwargs`` / ``normalize`` parsed as literals (:func:`parse_expression`),
never executed, and every class path imported.
"""

from __future__ import annotations

import ast
import copy
import importlib
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

import rfc_gym

__all__ = [
    "CONFIG_ENV",
    "LIMITS",
    "SIZE_KEYS",
    "LinearSchedule",
    "ZooHyperparams",
    "find_config",
    "hyperparams_entry",
    "import_class",
    "installed_config",
    "base_env_id",
    "load_hyperparams",
    "parse_expression",
    "recipe_entries",
    "synthesis_env_id",
]

#: Environment variable naming the YAML when it is not passed explicitly.
CONFIG_ENV = "RFC_GYM_PPO_CONFIG"
#: Where the YAML lives in a source checkout (repo_root/zoo_configs/ppo.yml).
_REPO_CONFIG = Path(rfc_gym.__file__).resolve().parent.parent / "zoo_configs" / "ppo.yml"
#: Where a (non-editable) pip install puts it: setup.cfg's [options.data_files] share/rfc_gym.
_INSTALLED_CONFIG_PARTS = ("share", "rfc_gym", "ppo.yml")
#: Keys that scale the run (and only these may be overridden from the command line).
SIZE_KEYS = ("n_timesteps", "n_envs", "n_steps", "batch_size")
#: Zoo keys that describe the run rather than PPO's constructor.
_ZOO_RUN_KEYS = {"n_timesteps", "n_envs", "policy", "policy_kwargs", "normalize", "env_wrapper", "env_kwargs", "callback"}
#: PPO constructor keys an entry may set.
_PPO_KEYS = {
    "learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range",
    "clip_range_vf", "normalize_advantage", "ent_coef", "vf_coef", "max_grad_norm", "use_sde",
    "sde_sample_freq", "target_kl", "stats_window_size",
}
#: Bounds of the entry's numbers: (low, high, whether low itself is allowed). The sizes keep one
#: iteration within what this machine's memory holds (10 M samples of a 58-dim action) and make
#: every size check a few thousand operations at most.
LIMITS: dict[str, tuple[float, float, bool]] = {
    "n_timesteps": (1, 1e10, True),
    "n_envs": (1, 4096, True),
    "n_steps": (1, 1_000_000, True),
    "samples_per_iteration": (1, 10_000_000, True),
    "batch_size": (2, 10_000_000, True),
    "n_epochs": (1, 1000, True),
    "gamma": (0.0, 1.0, False),
    "gae_lambda": (0.0, 1.0, True),
    "clip_range": (0.0, 1.0, False),
    "learning_rate": (0.0, 1.0, False),
    "ent_coef": (0.0, 1.0, True),
    "vf_coef": (0.0, 100.0, True),
    "max_grad_norm": (0.0, 1e12, False),
}
#: Names a ``policy_kwargs`` / ``normalize`` expression may use: ``dict`` and the activation classes.
_ACTIVATIONS = {name: getattr(nn, name) for name in ("ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid")}


# Not rl_zoo3's linear_schedule (nor get_class_by_name for import_class): rfc-gym trains without the zoo extra.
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
    :ivar ppo_kwargs: keyword arguments for ``PPO(...)`` (schedules resolved, policy_kwargs parsed).
    :ivar normalize_kwargs: ``VecNormalize`` kwargs, or None for no normalisation.
    :ivar wrappers: ``(class path, kwargs)`` of the entry's ``env_wrapper`` items, in order.
    :ivar env_kwargs: env kwargs given in the entry (the CLI's ``--clip`` etc. go on top).
    :ivar entry: the YAML entry read (the env id's own, or its fallback: :func:`hyperparams_entry`).
    :ivar callbacks: ``(class path, kwargs)`` of the entry's ``callback`` items, in order (each
        class imported and checked to be an SB3 callback).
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
    callbacks: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    @property
    def samples_per_iteration(self) -> int:
        return self.n_envs * int(self.ppo_kwargs["n_steps"])

    def callback_kwargs(self, path: str) -> dict[str, Any] | None:
        """The kwargs of the entry's callback ``path`` (None: the entry names none)."""
        return next((dict(kw) for name, kw in self.callbacks if name == path), None)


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


def read_table(config: str | os.PathLike | None) -> tuple[Path, Any]:
    """The hyper-parameter YAML's path (:func:`find_config`) and its parsed content."""
    path = find_config(config)
    try:
        with open(path, encoding="utf-8") as fh:
            return path, yaml.safe_load(fh)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read the hyper-parameter YAML {path} ({exc}); pass --config zoo_configs/ppo.yml or fix it.") from exc


def _same_mode_id(env_id: str, targets: dict[str, str]) -> str:
    """The id in ``targets`` (id → residual mode) with ``env_id``'s residual mode."""
    modes = {**rfc_gym.ENV_IDS, **rfc_gym.SYNTHESIS_ENV_IDS}
    if env_id not in modes:
        raise ValueError(f"unknown env id {env_id!r}; valid: {', '.join(modes)}.")
    return next(t for t, m in targets.items() if m == modes[env_id])


def synthesis_env_id(env_id: str) -> str:
    """The synthesis id with ``env_id``'s residual mode (``RFCHumanoid-Implicit-v0`` →
    ``RFCHumanoidSynthesis-Implicit-v0``); a synthesis id maps to itself."""
    return _same_mode_id(env_id, rfc_gym.SYNTHESIS_ENV_IDS)


def base_env_id(env_id: str) -> str:
    """The RFC (mocap) id with ``env_id``'s residual mode; an RFC id maps to itself."""
    return _same_mode_id(env_id, rfc_gym.ENV_IDS)


def hyperparams_entry(env_id: str, entries: Any) -> str | None:
    """The YAML entry that configures ``env_id``: its own, else, for a synthesis id, the entry of
    the RFC id with the same residual mode (the synthesis trains the same policy with the same
    PPO and the same regulariser, or none for NoResidual). None if neither exists."""
    if not isinstance(entries, dict):
        return None
    if env_id in entries:
        return env_id
    if env_id in rfc_gym.SYNTHESIS_ENV_IDS and base_env_id(env_id) in entries:
        return base_env_id(env_id)
    return None


def parse_expression(text: str, what: str) -> Any:
    """The value of a ``policy_kwargs`` / ``normalize`` string of the YAML, parsed, never run.

    Accepted: numbers, strings, True / False / None, lists, tuples, ``{...}`` and ``dict(k=v, …)``
    of those, and the activation classes ``nn.ReLU`` / ``th.nn.ReLU`` (also Tanh, ELU, LeakyReLU,
    SiLU, GELU, Sigmoid) as values. Anything else (a call, an attribute chain, a name) is refused.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{what} {text!r} in the YAML is not an expression ({exc.msg}); write it as e.g. \"dict(a=1)\".") from None

    def refuse(node: ast.AST) -> Any:
        raise ValueError(
            f"{what} {text!r} in the YAML uses {ast.unparse(node)!r}, which is not allowed: only numbers, strings, "
            "True/False/None, lists, tuples, dicts (dict(k=v) or {...}) and nn.<Activation> classes are parsed "
            "(the expression is never executed)."
        )

    def value(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)) and isinstance(node.operand, ast.Constant) \
                and isinstance(node.operand.value, (int, float)) and not isinstance(node.operand.value, bool):
            return -node.operand.value if isinstance(node.op, ast.USub) else node.operand.value
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [value(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Dict):
            if any(k is None for k in node.keys):
                refuse(node)
            return {value(k): value(v) for k, v in zip(node.keys, node.values)}
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args \
                and all(k.arg is not None for k in node.keywords):
            return {k.arg: value(k.value) for k in node.keywords}
        if isinstance(node, ast.Attribute) and node.attr in _ACTIVATIONS:
            chain = node.value
            if (isinstance(chain, ast.Name) and chain.id == "nn") or (
                isinstance(chain, ast.Attribute) and chain.attr == "nn" and isinstance(chain.value, ast.Name) and chain.value.id == "th"
            ):
                return _ACTIVATIONS[node.attr]
        return refuse(node)

    return value(tree.body)


def import_class(path: str, what: str, base: type | None = None) -> Any:
    """The class at dotted ``path`` named in the YAML (``what`` says where), a subclass of ``base``."""
    module, _, name = str(path).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"cannot import {what} {path!r} named in the YAML ({exc}); fix the dotted path.") from exc
    if base is not None and not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"{what} {path!r} in the YAML is not a {base.__module__}.{base.__qualname__} subclass.")
    return cls


def recipe_entries(value: Any, key: str) -> list[tuple[str, dict[str, Any]]]:
    """RL Zoo's forms of ``env_wrapper`` / ``callback``: null, "a.B", {"a.B": {kw}}, or a list of those."""
    if value is None:
        return []
    out = []
    for item in value if isinstance(value, list) else [value]:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1 and isinstance(next(iter(item.values())) or {}, dict):
            name, kwargs = next(iter(item.items()))
            out.append((str(name), dict(kwargs or {})))
        else:
            raise ValueError(f"{key} item {item!r} must be a class path or {{path: {{kwargs}}}}; fix the YAML.")
    return out


def _schedule(value: Any, key: str) -> Any:
    if isinstance(value, str):
        kind, _, initial = value.partition("_")
        try:
            number = float(initial)
        except ValueError:
            number = math.nan
        if kind != "lin" or not math.isfinite(number):
            raise ValueError(f"{key}: {value!r} is not a number or 'lin_<value>'; fix the YAML.")
        _check_number(key, number)
        return LinearSchedule(number)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        _check_number(key, value)
        return float(value)
    raise ValueError(f"{key}: {value!r} is not a number or 'lin_<value>'; fix the YAML.")


def _check_number(key: str, value: Any) -> None:
    low, high, low_ok = LIMITS[key]
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and (value >= low if low_ok else value > low) and value <= high
    if not ok:
        sign = ">=" if low_ok else ">"
        raise ValueError(f"{key} must be a number {sign} {low:g} and <= {high:g}, got {value!r}; fix the YAML or the flag.")


def _divisor_near(n: int, target: float) -> int | None:
    """The divisor of ``n`` within [0.75, 1.34] × ``target`` nearest to it (None: none); O(√n)."""
    best = None
    for small in range(1, math.isqrt(n) + 1):
        if n % small:
            continue
        for d in (small, n // small):
            if d >= 2 and 0.75 * target <= d <= 1.34 * target and (best is None or abs(d - target) < abs(best - target)):
                best = d
    return best


def _rescale_batch_size(raw: dict[str, Any], yaml_entry: dict[str, Any], overrides: dict[str, Any], path: Path) -> None:
    """Keep the entry's mini-batches per epoch when --n-envs / --n-steps change the samples per
    iteration and --batch-size is not given (a divisor of the iteration near the scaled size, so
    SB3 trains no truncated mini-batch); refuse a batch larger than an iteration."""
    spi = int(raw.get("n_envs", 1)) * int(raw.get("n_steps", 2048))
    yaml_spi = int(yaml_entry.get("n_envs", 1)) * int(yaml_entry.get("n_steps", 2048))
    if overrides.get("batch_size") is None and spi != yaml_spi and "batch_size" in raw:
        target = int(yaml_entry["batch_size"]) * spi / yaml_spi
        raw["batch_size"] = _divisor_near(spi, target) or max(2, min(spi, round(target)))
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
) -> ZooHyperparams:
    """Read ``env_id``'s entry of the YAML (or its fallback, :func:`hyperparams_entry`), apply size
    overrides (None values are ignored) and check it (module docstring). When n_envs / n_steps
    change the samples per iteration and batch_size is not given, batch_size keeps the entry's
    mini-batches per epoch.

    :raises ValueError: unknown env id, an override of a non-size key, a number out of its bound,
        a key or a class we do not support.
    """
    base_env_id(env_id)  # refuses an unknown id, naming the valid ones
    path, table = read_table(config)
    entry = hyperparams_entry(env_id, table)
    if entry is None:
        known = ", ".join(sorted(map(str, table))) if isinstance(table, dict) else "none"
        raise ValueError(f"{path} has no entry for {env_id!r}; entries: {known}. Add one or fix --env.")
    if not isinstance(table[entry], dict):
        raise ValueError(f"{path} entry {entry!r} must be a mapping of hyper-parameters, got {table[entry]!r}.")
    raw = copy.deepcopy(table[entry])
    for key, value in (overrides or {}).items():
        if key not in SIZE_KEYS:
            raise ValueError(f"only sizes may be overridden ({', '.join(SIZE_KEYS)}); got {key!r}. Edit {path} instead.")
        if value is not None:
            raw[key] = value
    unknown = set(raw) - _ZOO_RUN_KEYS - _PPO_KEYS
    if unknown:
        raise ValueError(
            f"{path} entry {entry!r} has keys rfc-gym train does not support: {sorted(unknown)}; "
            f"supported: {sorted(_ZOO_RUN_KEYS | _PPO_KEYS)}. Remove them or train with RL Zoo."
        )
    raw["n_timesteps"] = float(raw.get("n_timesteps", 1e6))
    for key in ("n_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"):
        if key in raw:
            _check_number(key, raw[key])
            if key != "n_timesteps" and raw[key] != int(raw[key]):
                raise ValueError(f"{key} must be a whole number, got {raw[key]!r}; fix the YAML or the flag.")
            raw[key] = int(raw[key])
    raw.setdefault("n_steps", 2048)
    _check_number("samples_per_iteration", int(raw.get("n_envs", 1)) * raw["n_steps"])
    _rescale_batch_size(raw, table[entry], overrides or {}, path)
    for key in ("gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"):
        if key in raw:
            _check_number(key, raw[key])
    env_kwargs = raw.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{path} entry {entry!r}: env_kwargs must be a mapping (KEY: VALUE), got {env_kwargs!r}.")
    ppo_kwargs = {k: raw[k] for k in _PPO_KEYS if k in raw}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in ppo_kwargs:
            ppo_kwargs[key] = _schedule(ppo_kwargs[key], "clip_range" if key == "clip_range_vf" else key)
    policy_kwargs = raw.get("policy_kwargs")
    if isinstance(policy_kwargs, str):
        policy_kwargs = parse_expression(policy_kwargs, "policy_kwargs")
    if policy_kwargs is not None and not isinstance(policy_kwargs, dict):
        raise ValueError(f"{path} entry {entry!r}: policy_kwargs must be a dict, got {policy_kwargs!r}.")
    if policy_kwargs:
        ppo_kwargs["policy_kwargs"] = dict(policy_kwargs)
    policy = raw.get("policy", "MlpPolicy")
    if isinstance(policy, str) and "." in policy:
        policy = import_class(policy, "policy")
    normalize = raw.get("normalize", False)
    if isinstance(normalize, str):
        normalize = parse_expression(normalize, "normalize")
    normalize_kwargs: dict[str, Any] | None
    if normalize is True:
        normalize_kwargs = {}
    elif isinstance(normalize, dict):
        normalize_kwargs = dict(normalize)
    else:
        normalize_kwargs = None
    if normalize_kwargs is not None and "gamma" in raw:
        normalize_kwargs["gamma"] = float(raw["gamma"])  # as RL Zoo does (only used by norm_reward)
    callbacks = recipe_entries(raw.get("callback"), "callback")
    for name, _ in callbacks:
        import_class(name, "callback", BaseCallback)
    return ZooHyperparams(
        raw=raw,
        n_timesteps=int(raw["n_timesteps"]),
        n_envs=int(raw.get("n_envs", 1)),
        policy=policy,
        ppo_kwargs=ppo_kwargs,
        normalize_kwargs=normalize_kwargs,
        wrappers=recipe_entries(raw.get("env_wrapper"), "env_wrapper"),
        env_kwargs=dict(env_kwargs),
        entry=entry,
        callbacks=callbacks,
    )
