"""Crash-safe training checkpoints: model + VecNormalize statistics + a JSON manifest.

Layout of a run folder::

    RUN_DIR/checkpoint.json                       manifest, written last (atomically)
    RUN_DIR/model.zip                             the latest model (copy of the newest checkpoint)
    RUN_DIR/vecnormalize.pkl                      its VecNormalize statistics
    RUN_DIR/checkpoints/model_it000010.zip        SB3 model (PPO.save)
    RUN_DIR/checkpoints/vec_normalize_it000010.pkl VecNormalize statistics (VecNormalize.save)
    RUN_DIR/milestones/it000035/                  the policy that first met an imitation target
                                                  (save_snapshot: model.zip, vecnormalize.pkl,
                                                  manifest.json, the shipped-model layout)

``model.zip`` + ``vecnormalize.pkl`` are the layout SB3 users expect (``PPO.load(RUN/model.zip)``,
``VecNormalize.load(RUN/vecnormalize.pkl, venv)``); each is replaced atomically at every
checkpoint and the manifest records their hashes too, so a reader can tell a pair that a crash
split (one file replaced, the other not yet) from a complete one.

Every file is written to a temporary name and renamed (:func:`rfc_gym._atomic.atomic_path`), and
each checkpoint gets new file names, so the manifest, whenever it exists, names a complete and
consistent pair: a run killed at any moment resumes from its last manifest (losing at most the
iterations since it). The manifest stores SHA-256 hashes; a file that does not match (truncated,
edited, from another run) is refused, as is a manifest lacking a field a resume needs, and a
statistics file that does not unpickle into ``VecNormalize``. Older checkpoints are pruned after
the manifest moved on; temporary files left by a run killed while writing (``.NAME.*.tmp``, see
:mod:`rfc_gym._atomic`) are removed when the run resumes (:func:`remove_stale_temp_files`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from rfc_gym._atomic import atomic_path, atomic_write_text
from rfc_gym.mocap.data import sha256_file

__all__ = [
    "MANIFEST_NAME",
    "CHECKPOINT_DIR",
    "MANIFEST_FORMAT",
    "CheckpointError",
    "Checkpoint",
    "save_checkpoint",
    "save_snapshot",
    "MILESTONE_DIR",
    "read_checkpoint",
    "check_manifest_fields",
    "find_checkpoint",
    "remove_stale_temp_files",
    "REQUIRED_FIELDS",
]

MANIFEST_NAME = "checkpoint.json"
CHECKPOINT_DIR = "checkpoints"
#: Snapshots of the policy at each first crossing of an imitation target (never pruned).
MILESTONE_DIR = "milestones"
#: A snapshot's manifest: the name shipped model folders use (rfc_gym.models).
SNAPSHOT_MANIFEST = "manifest.json"
#: The run root's copies of the latest checkpoint (SB3 / RL Zoo names).
LATEST_MODEL = "model.zip"
LATEST_VEC_NORMALIZE = "vecnormalize.pkl"
#: Bumped when the manifest's meaning changes; older manifests are refused with a clear message.
MANIFEST_FORMAT = 1
#: Checkpoints kept on disk (the newest one is what the manifest names; one older as a spare).
KEEP_CHECKPOINTS = 2
_FILE_RE = re.compile(r"^(model|vec_normalize)_it(\d+)\.(zip|pkl)$")
#: rfc_gym._atomic's temporary names: "." + destination name + "." + random + [suffix] + ".tmp".
_TEMP_RE = re.compile(r"^\..+\.tmp$")
#: Manifest fields (and their JSON types) that resuming and loading a run read.
REQUIRED_FIELDS: dict[str, type | tuple[type, ...]] = {
    "env_id": str, "clip": str, "env_kwargs": dict, "seed": int, "n_envs": int, "n_steps": int,
    "batch_size": int, "total_timesteps": int, "num_timesteps": int, "iteration": int,
    "obs_shape": list, "action_shape": list, "files": dict,
}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (missing, corrupt, or from a different setup)."""


@dataclass(frozen=True)
class Checkpoint:
    """A verified checkpoint: its manifest, the paths of its files and their contents as read
    and verified (each file read once, so what was checked is what a loader uses)."""

    run_dir: Path
    manifest: dict[str, Any]
    model_path: Path
    vec_normalize_path: Path | None
    model_bytes: bytes = field(default=b"", repr=False, compare=False)
    vec_normalize_bytes: bytes | None = field(default=None, repr=False, compare=False)

    @property
    def num_timesteps(self) -> int:
        return int(self.manifest["num_timesteps"])

    @property
    def iteration(self) -> int:
        return int(self.manifest["iteration"])


def save_checkpoint(
    run_dir: str | os.PathLike,
    model: BaseAlgorithm,
    vec_normalize: VecNormalize | None,
    iteration: int,
    meta: dict[str, Any],
) -> Path:
    """Write model, VecNormalize statistics and (last) the manifest; prune old checkpoints.

    A write that fails (a full disk) raises an ``OSError`` naming the file, after removing this
    iteration's checkpoint files that no manifest names (no orphan is left; the last manifest and
    its files stay as they were).

    :param meta: run description stored in the manifest (env id, clip, env kwargs, seed, sizes…).
    :return: the manifest path.
    """
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / CHECKPOINT_DIR
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    try:
        return _write_checkpoint(run_dir, model, vec_normalize, iteration, meta, written)
    except OSError:
        _remove_unnamed(run_dir, written)
        raise


def _write_checkpoint(run_dir: Path, model: BaseAlgorithm, vec_normalize: VecNormalize | None, iteration: int,
                      meta: dict[str, Any], written: list[Path]) -> Path:
    """The writes of :func:`save_checkpoint`; each numbered file written is appended to ``written``."""
    files: dict[str, dict[str, str]] = {}
    model_rel = f"{CHECKPOINT_DIR}/model_it{iteration:06d}.zip"
    with _writing(run_dir / model_rel) as tmp:
        model.save(tmp)  # the temp name ends in ".tmp", so SB3 appends no ".zip"
    written.append(run_dir / model_rel)
    files["model"] = {"path": model_rel, "sha256": sha256_file(run_dir / model_rel)}
    if vec_normalize is not None:
        norm_rel = f"{CHECKPOINT_DIR}/vec_normalize_it{iteration:06d}.pkl"
        with _writing(run_dir / norm_rel) as tmp:
            vec_normalize.save(str(tmp))
        written.append(run_dir / norm_rel)
        files["vec_normalize"] = {"path": norm_rel, "sha256": sha256_file(run_dir / norm_rel)}
    # The root copies: SB3's usual names, each replaced atomically (copy to a temporary name, rename).
    for key, name in (("model", LATEST_MODEL), ("vec_normalize", LATEST_VEC_NORMALIZE)):
        if key in files:
            with _writing(run_dir / name) as tmp:
                shutil.copyfile(run_dir / files[key]["path"], tmp)
            files[f"{key}_latest"] = {"path": name, "sha256": files[key]["sha256"]}
    if "vec_normalize" not in files:
        (run_dir / LATEST_VEC_NORMALIZE).unlink(missing_ok=True)  # never pair the model with stale statistics
    manifest = {
        "format": MANIFEST_FORMAT,
        **meta,
        "num_timesteps": int(model.num_timesteps),
        "iteration": int(iteration),
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "files": files,
    }
    manifest_path = run_dir / MANIFEST_NAME
    with _writing(manifest_path) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    _prune(run_dir / CHECKPOINT_DIR, keep_iteration=iteration)
    return manifest_path


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[Path]:
    """:func:`~rfc_gym._atomic.atomic_path` for a checkpoint file whose ``OSError`` (a full disk,
    whose message from a plain ``write`` names no file) names ``path`` and the fix."""
    try:
        with atomic_path(path) as tmp:
            yield tmp
    except OSError as exc:
        message = f"cannot write {path} ({exc.strerror or exc}); free disk space, then resume the run (--resume)"
        raise (OSError(exc.errno, message) if exc.errno is not None else OSError(message)) from exc


def _remove_unnamed(run_dir: Path, written: list[Path]) -> None:
    """Delete the files of ``written`` that the run's manifest on disk does not name."""
    try:
        named = {run_dir / e["path"] for e in json.loads((run_dir / MANIFEST_NAME).read_text())["files"].values()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        named = set()
    for path in written:
        if path not in named:
            path.unlink(missing_ok=True)


def save_snapshot(
    out_dir: str | os.PathLike,
    model: BaseAlgorithm,
    vec_normalize: VecNormalize | None,
    meta: dict[str, Any],
) -> Path:
    """Write the policy as it is now into ``out_dir`` in the shipped-model layout
    (``model.zip``, ``vecnormalize.pkl``, ``manifest.json`` last; each atomically), which
    ``rfc-gym eval``, ``rfc_gym.models.load`` and :func:`rfc_gym.models.package` read.

    :param meta: run description for the manifest (env id, clip, env kwargs, …).
    :return: the manifest path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, dict[str, str]] = {}
    with atomic_path(out / LATEST_MODEL) as tmp:
        model.save(tmp)
    files["model"] = {"path": LATEST_MODEL, "sha256": sha256_file(out / LATEST_MODEL)}
    if vec_normalize is not None:
        with atomic_path(out / LATEST_VEC_NORMALIZE) as tmp:
            vec_normalize.save(str(tmp))
        files["vec_normalize"] = {"path": LATEST_VEC_NORMALIZE, "sha256": sha256_file(out / LATEST_VEC_NORMALIZE)}
    else:
        (out / LATEST_VEC_NORMALIZE).unlink(missing_ok=True)
    manifest = {
        "format": MANIFEST_FORMAT, **meta, "num_timesteps": int(model.num_timesteps),
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": files,
    }
    path = out / SNAPSHOT_MANIFEST
    atomic_write_text(path, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return path


def _prune(ckpt_dir: Path, keep_iteration: int) -> None:
    """Delete all but the newest KEEP_CHECKPOINTS iterations (never the one just written)."""
    iterations = sorted({int(m.group(2)) for p in ckpt_dir.iterdir() if (m := _FILE_RE.match(p.name))})
    keep = set(iterations[-KEEP_CHECKPOINTS:]) | {keep_iteration}
    for p in ckpt_dir.iterdir():
        m = _FILE_RE.match(p.name)
        if m and int(m.group(2)) not in keep:
            p.unlink(missing_ok=True)


def find_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """The manifest path of ``run_dir`` if it has one."""
    path = Path(run_dir) / MANIFEST_NAME
    return path if path.is_file() else None


def _read_verified(run_dir: Path, entry: dict[str, str], what: str, manifest_path: Path) -> tuple[Path, bytes]:
    """(path, contents) of the file a manifest ``entry`` names, read once and checked against its
    SHA-256 (no window between the check and the use)."""
    path = run_dir / entry["path"]
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(
            f"{manifest_path} names {what} file {path}, which does not exist. The run folder is "
            "incomplete: restore the file, or start a new run (without --resume / another --out)."
        ) from None
    except OSError as exc:
        raise CheckpointError(f"cannot read {what} file {path} ({exc.strerror or exc}).") from exc
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry["sha256"]:
        raise CheckpointError(
            f"{what} file {path} is corrupt or was replaced: its SHA-256 {digest[:12]}… does not match "
            f"{entry['sha256'][:12]}… recorded in {manifest_path}. Restore the original file, or start "
            "a new run (without --resume / another --out)."
        )
    return path, data


def check_model_zip(path: Path, data: bytes | None = None) -> None:
    """Refuse a file that is not a complete SB3 model zip (e.g. truncated); ``data``: its
    contents as already read (else the file is read)."""
    try:
        with zipfile.ZipFile(path if data is None else io.BytesIO(data)) as zf:
            bad = zf.testzip()
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise CheckpointError(
            f"model file {path} is not a readable zip ({exc}): it is truncated or corrupt. Use an "
            "earlier checkpoint or retrain."
        ) from exc
    if bad is not None or "data" not in names:
        raise CheckpointError(
            f"model file {path} is damaged (bad member {bad!r}) or not an SB3 model (no 'data' "
            "entry). Use an earlier checkpoint or retrain."
        )


def read_checkpoint(run_dir: str | os.PathLike, expect: dict[str, Any] | None = None) -> Checkpoint:
    """Read and verify the manifest of ``run_dir``: format, file hashes, and expected fields.

    :param expect: manifest fields that must be equal (e.g. ``env_id``, ``clip``, ``obs_shape``);
        a difference is refused, naming the field, both values and the fix.
    :raises CheckpointError: for a missing, corrupt or mismatched checkpoint.
    """
    run_dir = Path(run_dir)
    manifest_path = run_dir / MANIFEST_NAME
    if not manifest_path.is_file():
        raise CheckpointError(
            f"no checkpoint in {run_dir}: {manifest_path} does not exist. Train first "
            f"(rfc-gym train --out {run_dir} ...), or drop --resume to start a new run."
        )
    manifest = parse_manifest(manifest_path.read_bytes(), manifest_path, REQUIRED_FIELDS, "start a new run (another --out)")
    files = manifest["files"]
    model_path, model_bytes = _read_verified(run_dir, files["model"], "model", manifest_path)
    check_model_zip(model_path, model_bytes)
    norm_path = norm_bytes = None
    if "vec_normalize" in files:
        norm_path, norm_bytes = _read_verified(run_dir, files["vec_normalize"], "VecNormalize statistics", manifest_path)
    check_manifest_fields(manifest, expect or {}, manifest_path)
    return Checkpoint(run_dir, manifest, model_path, norm_path, model_bytes, norm_bytes)


def parse_manifest(
    text: bytes, manifest_path: Path, fields: dict[str, type | tuple[type, ...]], fix: str
) -> dict[str, Any]:
    """The manifest JSON ``text`` (read from ``manifest_path``) checked: an object of format
    :data:`MANIFEST_FORMAT` with every field of ``fields`` of its type (no bools for ints) and a
    ``files`` mapping of ``{"path": str, "sha256": str}`` entries that names a model.

    :param fix: what the user can do, ending each message (e.g. "start a new run (another --out)").
    :raises CheckpointError: naming the manifest and what is wrong with it.
    """
    try:
        manifest = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{manifest_path} is not valid JSON ({exc}); the folder is damaged: {fix}.") from exc
    if not isinstance(manifest, dict):
        raise CheckpointError(
            f"{manifest_path} holds a JSON {type(manifest).__name__}, not a manifest object; the folder is damaged: {fix}."
        )
    if manifest.get("format") != MANIFEST_FORMAT or isinstance(manifest.get("format"), bool):
        raise CheckpointError(
            f"{manifest_path} has manifest format {manifest.get('format')!r}; this rfc_gym reads format "
            f"{MANIFEST_FORMAT}. Use the rfc_gym version that wrote it, or {fix}."
        )
    missing = [k for k in fields if k not in manifest]
    wrong = [
        f"{k} ({type(manifest[k]).__name__})" for k, t in fields.items()
        if k in manifest and (not isinstance(manifest[k], t) or isinstance(manifest[k], bool))
    ]
    if missing or wrong:
        what = (f"lacks {', '.join(missing)}" if missing else "") + ("; " if missing and wrong else "") + (
            f"has fields of the wrong type: {', '.join(wrong)}" if wrong else "")
        raise CheckpointError(f"{manifest_path} {what}: the manifest was edited or damaged. Restore it, or {fix}.")
    files = manifest["files"]
    if not all(isinstance(v, dict) and isinstance(v.get("path"), str) and isinstance(v.get("sha256"), str)
               for v in files.values()):
        raise CheckpointError(f"{manifest_path} has a malformed 'files' entry; the folder is damaged: {fix}.")
    if "model" not in files:
        raise CheckpointError(f"{manifest_path} names no model file; the folder is damaged: {fix}.")
    return manifest


def check_manifest_fields(manifest: dict[str, Any], expect: dict[str, Any], manifest_path: Path) -> None:
    """Raise :class:`CheckpointError` unless every ``expect`` field equals the manifest's (a field
    the manifest lacks counts as None), in ``expect``'s order."""
    for key, value in expect.items():
        stored = manifest.get(key)
        if _jsonable(stored) != _jsonable(value):
            raise CheckpointError(
                f"checkpoint {manifest_path} was made with {key}={stored!r}, but this run asks for "
                f"{key}={value!r}. Resume with the same setting ({key}={stored!r}), or start a new run "
                "in another folder (--out) without --resume."
            )


def _jsonable(value: Any) -> Any:
    """Normalise a value the way a JSON round trip does (tuples → lists)."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def remove_stale_temp_files(run_dir: str | os.PathLike) -> list[Path]:
    """Delete the temporary files (``.NAME.*.tmp``) a killed writer left in ``run_dir`` and its
    ``checkpoints/``; returns what was removed. Call it only while holding the run's lock
    (:mod:`rfc_gym.sb3.run_lock`): a live writer's temporary file would be removed as well."""
    removed = []
    run_dir = Path(run_dir)
    for folder in (run_dir, run_dir / CHECKPOINT_DIR):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if _TEMP_RE.match(p.name) and p.is_file():
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed
