"""Find a trained model and THE observation statistics it was trained with, or refuse.

A PPO policy trained on normalised observations acts on ``(obs − mean) / std`` of its own
:class:`~stable_baselines3.common.vec_env.VecNormalize` statistics; with another iteration's
statistics (or none) it still runs, only worse, and nothing says so. Every loader of rfc_gym
(``rfc-gym eval`` / ``view``, :func:`rfc_gym.models.load`, the callbacks, the example) goes through
:func:`load_policy`, which pairs a model with the statistics saved at the same moment or raises
:class:`PairingError` naming both files.

Accepted ``path``:

==================================================  ===============================================
``rfc-gym train`` run folder (``checkpoint.json``)   the manifest's model + statistics (SHA-256
                                                     verified), env id, clip and env kwargs
``RUN/model.zip`` (+ ``RUN/vecnormalize.pkl``)       the run root's copies, verified against the
                                                     manifest's hashes
``RUN/checkpoints/model_itK.zip``                    ``vec_normalize_itK.pkl`` beside it (same K)
shipped model ``models/NAME`` (``manifest.json``)    like a run folder (:mod:`rfc_gym.models`)
RL Zoo run folder ``logs/ppo/ENV_ID_N``              ``ENV_ID.zip`` + ``ENV_ID/vecnormalize.pkl``
                                                     (saved together at the end of training); clip
                                                     and env kwargs from ``ENV_ID/args.yml`` and
                                                     ``config.yml``, read as ``rl_zoo3.enjoy`` reads
                                                     them (the ``zoo`` extra)
RL Zoo ``best_model.zip``                            ``best_model_vecnormalize.pkl`` beside it, which
                                                     the YAML callback ``ZooBestModelStatistics``
                                                     (:mod:`rfc_gym.sb3.zoo_best_model`) writes;
                                                     without it ``ENV_ID/vecnormalize.pkl`` only if
                                                     of the same moment (RL Zoo overwrites it at the
                                                     end of training; checked, see below)
RL Zoo ``rl_model_N_steps.zip``                      ``rl_model_vecnormalize_N_steps.pkl`` (same N)
any other model ``.zip``                             ``vec_normalize=``, else ``vecnormalize.pkl`` /
                                                     ``vec_normalize.pkl`` beside it (checked)
==================================================  ===============================================

"Same moment", checked on every path (a manifest's hashes say which files a run wrote together,
not that someone did not rewrite a hash): while training, VecNormalize adds one discounted return
per env step to ``ret_rms`` (``ret_rms.count`` = 1e-4 + num_envs per step; resets add none, unlike
``obs_rms.count``, which grows by num_envs at every ``learn()`` call and so drifts with each
resume) and the model counts the same steps (``num_timesteps``). Statistics saved with their
model have counted exactly the model's steps; fewer: they are older than the model; more, newer.

Each file is read once and what was read is checked (hash, zip, statistics) and then used, so a
run that writes a checkpoint meanwhile cannot slip in a file of another moment after the check.
Statistics with non-finite values are refused too.

No statistics at all is an error unless the caller says ``normalize=False``
(``--no-normalize``): the policy was trained on raw observations.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

import rfc_gym
from rfc_gym.sb3.checkpoint import (
    MANIFEST_NAME,
    SNAPSHOT_MANIFEST,
    CheckpointError,
    check_model_zip,
    find_checkpoint,
    parse_manifest,
    read_checkpoint,
)

__all__ = [
    "PairingError", "LoadedPolicy", "load_policy", "load_vec_normalize", "model_num_timesteps",
    "check_same_moment", "read_zoo_settings", "ZOO_BEST_STATS", "ZOO_BEST_CALLBACK", "SHIPPED_MANIFEST", "SHIPPED_FIELDS",
]

#: The manifest of a shipped model folder (``models/NAME``; :mod:`rfc_gym.models`) and of a
#: run's milestone snapshot (the same layout).
SHIPPED_MANIFEST = SNAPSHOT_MANIFEST
#: Fields (and JSON types) a shipped model's manifest must have (:func:`rfc_gym.models.package`).
SHIPPED_FIELDS: dict[str, type | tuple[type, ...]] = {
    "env_id": str, "clip": str, "env_kwargs": dict, "num_timesteps": int, "files": dict,
}
_ENV_IDS: tuple[str, ...] = tuple(rfc_gym.ENV_IDS) + tuple(rfc_gym.SYNTHESIS_ENV_IDS)
#: Env kwargs of the training run that an evaluation does not reuse (it sets its own).
_EVAL_OVERRIDDEN_KWARGS = ("clip", "start_frame", "render_mode")
#: The statistics of RL Zoo's ``best_model.zip``, beside it (:mod:`rfc_gym.sb3.zoo_best_model`).
ZOO_BEST_STATS = "best_model_vecnormalize.pkl"
#: The YAML callback that writes them (named in the refusal when they are missing).
ZOO_BEST_CALLBACK = "rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics"
_CKPT_RE = re.compile(r"^model_it(\d+)\.zip$")
_ZOO_CKPT_RE = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")


class PairingError(CheckpointError):
    """A model and observation statistics that do not belong together (or statistics missing)."""


@dataclass
class LoadedPolicy:
    """A model with what it needs to act: observation statistics and its training env setup.

    :ivar stats_path: the statistics file used (None: raw observations, ``normalize=False``).
    """

    model: PPO
    env_id: str
    obs_rms: VecNormalize | None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    clip: str | None = None
    source: str = ""
    model_path: Path | None = None
    stats_path: Path | None = None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Raw env observation → what the policy was trained on."""
        return obs if self.obs_rms is None else self.obs_rms.normalize_obs(obs)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic (mean) action, clipped to the action space."""
        action, _ = self.model.predict(self.normalize(obs), deterministic=True)
        return action


# ------------------------------------------------------------------------------ files


def load_vec_normalize(path: str | os.PathLike) -> VecNormalize:
    """VecNormalize statistics from ``path`` (frozen: ``training`` and ``norm_reward`` off)."""
    return _stats_from_bytes(_read(Path(path), "VecNormalize statistics"), Path(path))


def _read(path: Path, what: str) -> bytes:
    """The contents of ``path``, read once (every check and the loading use these bytes)."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read {what} {path} ({exc.strerror or exc}).") from exc


def _stats_from_bytes(data: bytes, path: Path) -> VecNormalize:
    """Frozen VecNormalize statistics unpickled from ``data`` (read from ``path``), refused when
    they are not VecNormalize statistics or hold non-finite means, variances or counts."""
    # VecNormalize.load() also wants a venv; only the statistics are needed to normalise.
    try:
        stats = pickle.loads(data)  # noqa: S301 - statistics files are pickles (the README says so)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a damaged file
        raise CheckpointError(f"cannot read VecNormalize statistics {path} ({exc}); the file is damaged.") from exc
    if not isinstance(stats, VecNormalize):
        raise CheckpointError(f"{path} holds a {type(stats).__name__}, not VecNormalize statistics.")
    rms = [stats.ret_rms] + (list(stats.obs_rms.values()) if isinstance(stats.obs_rms, dict) else [stats.obs_rms])
    if not all(np.isfinite(r.mean).all() and np.isfinite(r.var).all() and np.isfinite(r.count) for r in rms):
        raise PairingError(
            f"VecNormalize statistics {path} hold non-finite means, variances or counts (NaN or inf): the file is "
            "damaged or training diverged; use the statistics of another checkpoint."
        )
    stats.training = False
    stats.norm_reward = False
    return stats


def _zip_num_timesteps(data: bytes, path: Path) -> int:
    """``num_timesteps`` in the SB3 model zip ``data`` (read from ``path``; its ``data`` JSON, no torch)."""
    check_model_zip(path, data)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        try:
            steps = json.loads(zf.read("data")).get("num_timesteps", 0)
        except (ValueError, AttributeError) as exc:
            raise CheckpointError(f"model file {path} has an unreadable 'data' entry ({exc}); retrain or reinstall.") from exc
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise CheckpointError(f"model file {path} records num_timesteps {steps!r}, not a step count; it is damaged.")
    return steps


def model_num_timesteps(path: str | os.PathLike) -> int:
    """``num_timesteps`` stored in an SB3 model zip (read from its ``data`` JSON, no torch)."""
    return _zip_num_timesteps(_read(Path(path), "model"), Path(path))


def check_same_moment(model_path: Path, steps: int, stats_path: Path, stats: VecNormalize, hint: str = "") -> None:
    """Raise :class:`PairingError` unless ``stats`` counted exactly the model's ``steps`` env steps
    (module docstring: one ``ret_rms`` update per env step while training)."""
    seen = round(float(stats.ret_rms.count))
    if seen == steps:
        return
    n = max(int(getattr(stats, "num_envs", 1)), 1)
    when = "older than" if seen < steps else "newer than"
    raise PairingError(
        f"{stats_path} and {model_path} are not from the same moment of training: the statistics have counted "
        f"{seen} env steps, the model {steps} steps ({num_envs_text(n)}), so the statistics are {when} the model. "
        f"{hint}Pass the statistics saved with this model (--vec-normalize FILE), or evaluate the model they belong to."
    )


def num_envs_text(n: int) -> str:
    return f"{n} env" + ("s" if n != 1 else "")


def _policy(
    model_path: Path, model_data: bytes, stats_path: Path | None, stats_data: bytes | None, env_id: str,
    env_kwargs: dict[str, Any], clip: str | None, source: str, hint: str = "",
) -> LoadedPolicy:
    """A :class:`LoadedPolicy` from file contents already read: the zip checked, the statistics
    checked to be of the model's moment, then the model built (from the same bytes)."""
    steps = _zip_num_timesteps(model_data, model_path)
    stats = None
    if stats_data is not None and stats_path is not None:
        stats = _stats_from_bytes(stats_data, stats_path)
        check_same_moment(model_path, steps, stats_path, stats, hint)
    try:
        model = PPO.load(io.BytesIO(model_data), device="cpu")
    except Exception as exc:  # noqa: BLE001 - torch / SB3 errors of a damaged zip, as one line
        raise CheckpointError(f"cannot load model {model_path} ({type(exc).__name__}: {exc}); it is damaged.") from exc
    return LoadedPolicy(model, env_id, stats, env_kwargs, clip, source, model_path, stats_path)


def _verified_bytes(path: Path, entry: dict[str, str] | None) -> bytes | None:
    """The contents of ``path`` if it exists and matches ``entry``'s SHA-256 (read once), else None."""
    if entry is None or not path.is_file():
        return None
    data = _read(path, "file")
    return data if hashlib.sha256(data).hexdigest() == entry.get("sha256") else None


def _rl_zoo_utils() -> Any:
    """``rl_zoo3.utils``, imported when an RL Zoo run is read (the ``zoo`` extra; about 0.2 s once
    SB3 is loaded), or an ImportError that names the extra."""
    try:
        import rl_zoo3.utils
    except ImportError as exc:
        raise ImportError(
            f"reading an RL Zoo run folder needs rl_zoo3 ({exc}): pip install 'rfc_gym[zoo]'."
        ) from exc
    return rl_zoo3.utils


def read_zoo_settings(env_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(``args.yml``, ``config.yml``) of an RL Zoo run's ``ENV_ID/`` folder, as ``rl_zoo3.enjoy``
    reads them: config.yml through ``rl_zoo3.utils.get_saved_hyperparams`` (which resolves
    ``normalize``: False when the entry has none), args.yml with PyYAML's unsafe loader (both hold
    Python objects: OrderedDicts, tuples of ``--env-kwargs``). The run folder is trusted as a whole
    (its model and statistics are pickles too). A missing args.yml reads as {}."""
    utils = _rl_zoo_utils()
    try:
        config, _ = utils.get_saved_hyperparams(str(env_dir))
        args: dict[str, Any] = {}
        if (env_dir / "args.yml").is_file():
            with open(env_dir / "args.yml") as fh:
                args = dict(yaml.load(fh, Loader=yaml.UnsafeLoader) or {})  # noqa: S506 - as rl_zoo3.enjoy
    except Exception as exc:  # noqa: BLE001 - YAML or eval errors of the files RL Zoo wrote: a damaged folder
        raise CheckpointError(f"cannot read the RL Zoo settings in {env_dir} ({exc}); the run folder is damaged.") from exc
    return args, dict(config)


def _eval_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in kwargs.items() if k not in _EVAL_OVERRIDDEN_KWARGS}


def _manifest_env_kwargs(manifest: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs a manifest's policy is evaluated with: the training env's constructor kwargs."""
    return _eval_kwargs(manifest.get("env_kwargs") or {})


def _default_clip() -> str:
    import inspect

    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv

    return str(inspect.signature(RFCHumanoidEnv.__init__).parameters["clip"].default)


# ------------------------------------------------------------------------------ layouts


def _from_manifest(manifest: dict[str, Any], model: Path, model_data: bytes, stats: Path | None,
                   stats_data: bytes | None, source: str, normalize: bool) -> LoadedPolicy:
    use = stats_data is not None and normalize
    return _policy(model, model_data, stats if use else None, stats_data if use else None, manifest["env_id"],
                   _manifest_env_kwargs(manifest), manifest.get("clip"), source)


def _run_folder(path: Path, normalize: bool) -> LoadedPolicy:
    ckpt = read_checkpoint(path)  # each file read once and verified; these bytes are what loads
    return _from_manifest(ckpt.manifest, ckpt.model_path, ckpt.model_bytes, ckpt.vec_normalize_path,
                          ckpt.vec_normalize_bytes, str(path), normalize)


def _check_env_id(manifest: dict[str, Any], manifest_path: Path) -> None:
    if manifest["env_id"] not in _ENV_IDS:
        raise CheckpointError(
            f"{manifest_path} names env_id {manifest['env_id']!r}, which is not an rfc_gym env ({', '.join(_ENV_IDS)}); "
            "the manifest was edited or damaged: reinstall the model."
        )


def _trained_normalized(manifest: dict[str, Any]) -> bool:
    """Whether a shipped manifest's recipe normalised observations (its hyperparams' ``normalize``;
    a manifest without the recipe: assumed, as every rfc_gym recipe does)."""
    hyperparams = manifest.get("hyperparams")
    return not isinstance(hyperparams, dict) or bool(hyperparams.get("normalize", True))


def _shipped_folder(path: Path, normalize: bool) -> LoadedPolicy:
    manifest_path = path / SHIPPED_MANIFEST
    fix = "reinstall the model (or package it again with rfc_gym.models.package)"
    manifest = parse_manifest(_read(manifest_path, "manifest"), manifest_path, SHIPPED_FIELDS, fix)
    _check_env_id(manifest, manifest_path)
    files = manifest["files"]
    model = path / files["model"]["path"]
    model_data = _verified_bytes(model, files["model"])
    if model_data is None:
        raise CheckpointError(f"{model} is missing or does not match the SHA-256 in {manifest_path}; reinstall the model.")
    stats = stats_data = None
    if "vec_normalize" in files:
        stats = path / files["vec_normalize"]["path"]
        stats_data = _verified_bytes(stats, files["vec_normalize"])
        if stats_data is None:
            raise PairingError(
                f"{stats} is missing or does not match the SHA-256 in {manifest_path}, so it is not the statistics "
                f"of {model}; reinstall the model."
            )
    elif normalize and _trained_normalized(manifest):
        raise PairingError(
            f"{manifest_path} names no observation statistics (files.vec_normalize), but its recipe normalises "
            "observations: the policy would act on raw ones. Reinstall the model, or pass --no-normalize "
            "(normalize=False) if it was trained without VecNormalize."
        )
    return _from_manifest(manifest, model, model_data, stats, stats_data, str(path), normalize)


def _root_pair(path: Path, run: Path, files: dict[str, Any], normalize: bool) -> tuple[bytes, Path, bytes | None]:
    """(model bytes, statistics path, statistics bytes) of ``RUN/model.zip`` and its
    ``RUN/vecnormalize.pkl``, each read once and checked against the manifest's hashes."""
    manifest_path = run / MANIFEST_NAME
    stats = run / "vecnormalize.pkl"
    model_data = _verified_bytes(path, files.get("model_latest"))
    if model_data is None:
        raise PairingError(
            f"{path} is not the model that {manifest_path} names as the latest (its SHA-256 differs): a checkpoint "
            f"was interrupted, or is being written, while {path.name} and {stats.name} were being replaced, or a file "
            f"was copied in. Evaluate the run folder {run} (its manifest names a verified pair)."
        )
    if "vec_normalize" not in files or not normalize:
        return model_data, stats, None
    stats_data = _verified_bytes(stats, files.get("vec_normalize_latest"))
    if stats_data is None:
        raise PairingError(
            f"{stats} is not the statistics of {path} (missing, or its SHA-256 differs from {manifest_path}). "
            f"Evaluate the run folder {run} instead."
        )
    return model_data, stats, stats_data


def _numbered_pair(path: Path, run: Path, manifest: dict[str, Any], normalize: bool) -> tuple[bytes, Path, bytes | None]:
    """(model bytes, statistics path, statistics bytes) of ``RUN/checkpoints/model_itK.zip`` and
    ``vec_normalize_itK.pkl`` beside it (same K), each read once; their moment is checked later."""
    m = _CKPT_RE.match(path.name)
    stats = path.parent / f"vec_normalize_it{m.group(1)}.pkl" if m else path.with_suffix(".pkl")
    model_data = _read(path, "model")
    if "vec_normalize" not in manifest.get("files", {}) or not normalize:
        return model_data, stats, None
    if not stats.is_file():
        others = sorted(p.name for p in path.parent.glob("vec_normalize_it*.pkl"))
        raise PairingError(
            f"{path} needs its own observation statistics {stats}, which do not exist (found: "
            f"{', '.join(others) or 'none'}; statistics of another iteration would normalise wrongly). "
            f"Evaluate the run folder {run}, or a checkpoint whose statistics exist."
        )
    return model_data, stats, _read(stats, "VecNormalize statistics")


def _file_in_run(path: Path, run: Path, normalize: bool) -> LoadedPolicy:
    """``RUN/model.zip`` or ``RUN/checkpoints/model_itK.zip``: statistics of the same checkpoint."""
    manifest_path = run / MANIFEST_NAME
    manifest = parse_manifest(_read(manifest_path, "manifest"), manifest_path, {"env_id": str, "files": dict},
                              "evaluate another run")
    if path.parent == run:
        model_data, stats, stats_data = _root_pair(path, run, manifest["files"], normalize)
    else:
        model_data, stats, stats_data = _numbered_pair(path, run, manifest, normalize)
    return _policy(path, model_data, stats if stats_data is not None else None, stats_data, manifest["env_id"],
                   _manifest_env_kwargs(manifest), manifest.get("clip"), str(path))


def _zoo_env_folder(run: Path) -> Path | None:
    """The ``ENV_ID/`` folder of an RL Zoo run (it holds args.yml / config.yml / vecnormalize.pkl)."""
    found = [p for p in run.iterdir() if p.is_dir() and ((p / "args.yml").is_file() or (p / "config.yml").is_file())]
    return found[0] if len(found) == 1 else None


def _zoo_settings(env_dir: Path) -> tuple[str, dict[str, Any], bool]:
    """(env id, env kwargs, whether observations were normalised) of an RL Zoo run, as
    ``rl_zoo3.enjoy`` reads them: the env kwargs of args.yml (the command line's, which replaced
    the YAML's in training) when it has any, else config.yml's. Without a config.yml (which RL Zoo
    always writes) the statistics file says whether observations were normalised: the policy must
    not silently act on raw ones."""
    args, config = read_zoo_settings(env_dir)
    kwargs = dict(args.get("env_kwargs") or config.get("env_kwargs") or {})
    env_id = str(args.get("env") or env_dir.name)
    if not (env_dir / "config.yml").is_file():
        return env_id, kwargs, (env_dir / "vecnormalize.pkl").is_file()
    return env_id, kwargs, bool(config.get("normalize"))


def _zoo_best_stats(path: Path, final: Path) -> Path:
    """The statistics of RL Zoo's ``best_model.zip`` at ``path``: its own copy beside it
    (:data:`ZOO_BEST_STATS`), else the run's ``final`` ones (accepted only if of the same moment)."""
    own = path.parent / ZOO_BEST_STATS
    if own.is_file():
        return own
    if not final.is_file():
        raise PairingError(f"{path}: the run was trained with normalisation but neither {own} nor {final} exists.")
    return final


def _zoo_stats(path: Path, env_dir: Path) -> Path:
    """The statistics file of the RL Zoo model ``path`` (the module docstring's table), or
    :class:`PairingError` when the one of its moment does not exist."""
    final = env_dir / "vecnormalize.pkl"
    m = _ZOO_CKPT_RE.match(path.name)
    if path.name == "best_model.zip":
        return _zoo_best_stats(path, final)
    if m:
        stats = path.parent / f"{m['prefix']}_vecnormalize_{m['steps']}_steps.pkl"
        if not stats.is_file():
            raise PairingError(
                f"{path} needs the statistics of the same step, {stats}, which do not exist: RL Zoo saves "
                f"checkpoints without them, and {final} is from the end of training (another moment). Evaluate "
                f"the final model {path.parent / (env_dir.name + '.zip')}, or pass --vec-normalize FILE."
            )
        return stats
    if not final.is_file():  # the final model (saved together with them) or another model
        raise PairingError(f"{path}: the run was trained with normalisation but {final} does not exist.")
    return final


def _zoo_file(path: Path, env_dir: Path, normalize: bool, vec_normalize: Path | None) -> LoadedPolicy:
    env_id, kwargs, trained_normalized = _zoo_settings(env_dir)
    stats: Path | None = None
    if normalize and trained_normalized:
        stats = vec_normalize if vec_normalize is not None else _zoo_stats(path, env_dir)
    hint = (f"RL Zoo saves ENV_ID/vecnormalize.pkl with each new best model and overwrites it at the end of "
            f"training; add {ZOO_BEST_CALLBACK} to the YAML entry's callback list to keep the best model's "
            f"own statistics ({ZOO_BEST_STATS}). "
            if path.name == "best_model.zip" and vec_normalize is None and stats == env_dir / "vecnormalize.pkl"
            else "")
    stats_data = _read(stats, "VecNormalize statistics") if stats is not None else None
    clip = kwargs.get("clip") or _default_clip()
    return _policy(path, _read(path, "model"), stats, stats_data, env_id, _eval_kwargs(kwargs), clip, str(path), hint)


def _zoo_run(path: Path, env_dir: Path, normalize: bool, vec_normalize: Path | None) -> LoadedPolicy:
    final = path / f"{env_dir.name}.zip"
    if not final.is_file():
        zips = sorted(p.name for p in path.glob("*.zip"))
        raise FileNotFoundError(
            f"{path} is an RL Zoo run without its final model {final.name} (training did not finish?); pass one "
            f"of its models: {', '.join(zips) or 'none'}."
        )
    return _zoo_file(final, env_dir, normalize, vec_normalize)


def _bare_file(path: Path, env_id: str | None, normalize: bool, vec_normalize: Path | None) -> LoadedPolicy:
    env_id = env_id or (path.stem if path.stem in _ENV_IDS else None)
    if env_id is None:
        raise ValueError(f"cannot tell which env {path} was trained on; pass --env ({', '.join(_ENV_IDS)}).")
    stats_path: Path | None = None
    if normalize:
        candidates = [vec_normalize] if vec_normalize is not None else [
            path.parent / path.stem / "vecnormalize.pkl", path.parent / "vecnormalize.pkl",
            path.parent / "vec_normalize.pkl",
        ]
        found = [c for c in candidates if c.is_file()]
        if not found:
            raise PairingError(
                f"no observation statistics for {path} (looked for {', '.join(str(c) for c in candidates)}). "
                "A policy trained with VecNormalize acts wrongly on raw observations: pass --vec-normalize FILE "
                "(python: vec_normalize=...), or --no-normalize (normalize=False) if it was trained without."
            )
        stats_path = found[0]
    stats_data = _read(stats_path, "VecNormalize statistics") if stats_path is not None else None
    return _policy(path, _read(path, "model"), stats_path, stats_data, env_id, {}, None, str(path))


def load_policy(
    path: str | os.PathLike,
    env_id: str | None = None,
    vec_normalize: str | os.PathLike | None = None,
    normalize: bool = True,
) -> LoadedPolicy:
    """Load a model and the observation statistics it was trained with (see the module docstring).

    :param env_id: only for a model whose env cannot be told otherwise; a run's own must agree.
    :param vec_normalize: statistics file for a model ``.zip`` (checked to be of the same moment).
    :param normalize: False: use raw observations (a policy trained without VecNormalize).
    :raises PairingError: the model's statistics are missing or from another moment (both named).
    """
    path = Path(path)
    if vec_normalize is not None and not normalize:
        raise ValueError("give either vec_normalize (--vec-normalize) or normalize=False (--no-normalize), not both.")
    vec = Path(vec_normalize) if vec_normalize is not None else None
    if vec is not None and not vec.is_file():
        raise FileNotFoundError(f"--vec-normalize {vec} does not exist.")
    if not path.exists():
        raise FileNotFoundError(
            f"{path} does not exist; pass an rfc-gym train run folder, a shipped model (models/NAME), an RL Zoo "
            "run folder (logs/ppo/ENV_ID_1) or a model .zip."
        )
    if path.is_dir():
        if vec is not None:
            raise ValueError(f"{path} is a folder with its own statistics; --vec-normalize is only for a model .zip.")
        if find_checkpoint(path) is not None:
            policy = _run_folder(path, normalize)
        elif (path / SHIPPED_MANIFEST).is_file():
            policy = _shipped_folder(path, normalize)
        elif (env_dir := _zoo_env_folder(path)) is not None:
            policy = _zoo_run(path, env_dir, normalize, None)
        else:
            raise FileNotFoundError(
                f"{path} is not a run: it has no checkpoint.json (rfc-gym train), no {SHIPPED_MANIFEST} (shipped "
                "model) and no ENV_ID/args.yml (RL Zoo); pass the model .zip itself."
            )
    else:
        if path.suffix != ".zip":
            raise ValueError(f"{path} is not a model: expected an SB3 model .zip or a run folder.")
        run = next((p for p in (path.parent, path.parent.parent) if find_checkpoint(p) is not None), None)
        env_dir = _zoo_env_folder(path.parent)
        if run is not None and vec is None:
            policy = _file_in_run(path, run, normalize)
        elif env_dir is not None:
            policy = _zoo_file(path, env_dir, normalize, vec)
        else:
            policy = _bare_file(path, env_id, normalize, vec)
    if env_id is not None and env_id != policy.env_id:
        raise ValueError(f"{path} was trained on {policy.env_id}, not {env_id}; drop --env or pass the right run.")
    return policy
