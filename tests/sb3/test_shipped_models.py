"""Every policy shipped under ``models/`` still imitates its clip, as its manifest reports.

For each ``models/<name>/`` holding a manifest (``manifest.json``, or an ``rfc-gym train`` run's
``checkpoint.json``) the model and its observation statistics are loaded with ``rfc-gym eval``'s
loader (:func:`rfc_gym.sb3.evaluate.load_policy`), the env is rebuilt from the manifest's env id,
clip and env kwargs, and one deterministic episode (mean action) is rolled out from frame 0. It
must reach the clip's last frame without the fall termination, with root-relative and global
MPJPE no worse than the manifest records (+ :data:`MPJPE_TOLERANCE_MM` or
:data:`MPJPE_TOLERANCE_REL`, whichever is larger), so that a change of the env that breaks
trained policies is caught. A policy whose manifest records that it does not complete (a
no-residual baseline, shipped to show that it fails) must still survive as many frames as
recorded (− :data:`FRAME_TOLERANCE`). A few seconds per model.

The recorded frame-0 metrics are read from the first of (see :func:`recorded_frame0`):
``manifest["eval"]["results"]["frame0"]["aggregate"]`` (an ``rfc-gym eval --json`` report),
``manifest["evaluation"]["latest"]["frame0"]`` (``rfc-gym train``'s periodic evaluation), or
``manifest["frame0"]``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

pytest.importorskip("stable_baselines3")

from rfc_gym.sb3.evaluate import load_policy, record_metrics, rollout_episode  # noqa: E402

pytestmark = pytest.mark.slow  # whole replays of the shipped policies

#: The shipped models; $RFC_GYM_SHIPPED_MODELS points the test at another folder (to try a model
#: before committing it).
MODELS = Path(os.environ.get("RFC_GYM_SHIPPED_MODELS") or Path(__file__).resolve().parents[2] / "models")
MANIFEST_NAMES = ("manifest.json", "checkpoint.json")
STATS_NAMES = ("vecnormalize.pkl", "vec_normalize.pkl", "obs_stats.pkl")
#: Allowed MPJPE increase over the recorded value (mm, or relative): the same code on another
#: CPU may round differently, and 85–100 frames of contact-rich physics amplify that a little.
MPJPE_TOLERANCE_MM = 5.0
MPJPE_TOLERANCE_REL = 0.05
#: A shipped policy that does not complete its clip (a baseline) may fall this many frames earlier.
FRAME_TOLERANCE = 3
#: Env kwargs an evaluation sets itself.
_EVAL_SETS = ("clip", "start_frame")


def shipped() -> list[Path]:
    if not MODELS.is_dir():
        return []
    return sorted(d for d in MODELS.iterdir() if d.is_dir() and any((d / n).is_file() for n in MANIFEST_NAMES))


def manifest_of(folder: Path) -> dict[str, Any]:
    path = next(folder / n for n in MANIFEST_NAMES if (folder / n).is_file())
    return json.loads(path.read_text())


def recorded_frame0(manifest: dict[str, Any]) -> dict[str, Any] | None:
    """The frame-0 metrics the manifest records (see the module docstring), or None."""
    candidates = [
        ((manifest.get("eval") or {}).get("results") or {}).get("frame0", {}).get("aggregate"),
        ((manifest.get("evaluation") or {}).get("latest") or {}).get("frame0"),
        manifest.get("frame0"),
    ]
    return next((c for c in candidates if isinstance(c, dict) and "mpjpe_root_relative_mm" in c), None)


def load(folder: Path, manifest: dict[str, Any]):
    """rfc-gym eval's loader: a run folder as it is, else ``model.zip`` + the statistics beside it."""
    if (folder / "checkpoint.json").is_file():
        return load_policy(folder)
    model = folder / "model.zip"
    if not model.is_file():
        pytest.fail(f"{folder} has a manifest but no model.zip; ship the SB3 model as {model}.")
    stats = next((folder / n for n in STATS_NAMES if (folder / n).is_file()), None)
    policy = load_policy(model, env_id=manifest["env_id"], vec_normalize=stats)
    policy.env_kwargs = {k: v for k, v in (manifest.get("env_kwargs") or {}).items() if k not in _EVAL_SETS}
    policy.clip = manifest.get("clip")
    return policy


FOLDERS = shipped()


@pytest.mark.skipif(not FOLDERS, reason="no shipped models yet (no models/<name>/ with manifest.json or checkpoint.json)")
@pytest.mark.parametrize("folder", FOLDERS, ids=[f.name for f in FOLDERS])
def test_shipped_model_completes_its_clip_from_frame_0(folder: Path, cmu_env):
    manifest = manifest_of(folder)
    for key in ("env_id", "clip"):
        assert manifest.get(key), f"{folder}: the manifest must record {key!r}"
    expected = recorded_frame0(manifest)
    assert expected is not None, (
        f"{folder}: the manifest records no frame-0 metrics; store the `rfc-gym eval --json` report as "
        "manifest['eval'] (or the frame-0 metrics as manifest['frame0'])."
    )
    policy = load(folder, manifest)
    clip = manifest["clip"]
    env = gym.make(policy.env_id, **{**policy.env_kwargs, "clip": clip})
    try:
        record = rollout_episode(env, policy.act, 0, seed=0)
        clip_frames = int(env.unwrapped.reference.num_frames)
    finally:
        env.close()
    got = record_metrics(record)
    if expected.get("completed_rate", 1.0) < 1.0:
        # A baseline shipped to show that it fails (the no-residual policy on an acrobatic clip):
        # it must still get as far as it did.
        assert got["num_frames"] >= float(expected["num_frames"]) - FRAME_TOLERANCE, (
            f"{folder.name} fell at frame {got['num_frames']:.0f}; the manifest records {expected['num_frames']:.0f}"
        )
        return
    assert not record.terminated, (
        f"{folder.name} fell at frame {int(record.ref_index[-1])} of {clip_frames} ({clip}); the env changed in a "
        "way that breaks this trained policy (or the model is not the one the manifest describes)."
    )
    assert record.completed and got["num_frames"] == clip_frames, f"{folder.name} stopped before the clip's end"
    for key in ("mpjpe_root_relative_mm", "mpjpe_global_mm"):
        if expected.get(key) is None:
            continue
        limit = float(expected[key]) + max(MPJPE_TOLERANCE_MM, MPJPE_TOLERANCE_REL * float(expected[key]))
        assert got[key] <= limit, f"{folder.name}: {key} {got[key]:.1f} > recorded {expected[key]:.1f} (+ tolerance)"


@pytest.mark.skipif(not FOLDERS, reason="no shipped models yet")
@pytest.mark.parametrize("folder", FOLDERS, ids=[f.name for f in FOLDERS])
def test_shipped_model_holds_no_optimizer_state(folder: Path):
    """Shipped models are a few MB: rfc_gym.models.package leaves Adam's moments out (two thirds of
    the zip); a model.zip copied from a run folder by hand would carry them."""
    import io
    import zipfile

    import torch

    model = folder / "model.zip"
    if not model.is_file():
        pytest.skip(f"{folder.name} ships a run folder")
    with zipfile.ZipFile(model) as z:
        state = torch.load(io.BytesIO(z.read("policy.optimizer.pth")), map_location="cpu", weights_only=True)
    assert state["state"] == {}, f"{folder.name}/model.zip holds optimizer state; ship it with rfc_gym.models.package"


def test_models_load_with_sb3_evaluate_policy_gives_rfc_gym_eval_s_return():
    """The README's snippet: SB3's own evaluation of ``rfc_gym.models.load`` (frame 0, imitation
    reward) is the frame-0 return of the model's ``rfc-gym eval`` report."""
    import rfc_gym
    from stable_baselines3.common.evaluation import evaluate_policy

    model, venv = rfc_gym.models.load(MODELS / "cartwheel-implicit")
    mean, std = evaluate_policy(model, venv, n_eval_episodes=1)
    manifest = json.loads((MODELS / "cartwheel-implicit" / "manifest.json").read_text())
    assert mean == pytest.approx(manifest["eval"]["results"]["frame0"]["aggregate"]["return"], abs=1e-4)
    assert std == 0.0
