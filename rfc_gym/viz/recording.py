"""Rerun recordings of poses: the humanoid of a reference, a stream writing to a file, poses over
time, and the ``.rrd`` of CVAE samples (``rfc-gym data view``, ``rfc-gym cvae sample``).

Shared by :mod:`rfc_gym.cli.view_cmd` and :mod:`rfc_gym.cli.cvae_cmd` (which do not import each
other); heavy imports stay inside the functions so that ``rfc-gym --help`` stays quick.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import mujoco

    from rfc_gym.kinematic.samples import SampleSet
    from rfc_gym.mocap.reference import ReferenceMotion

__all__ = ["SAMPLE_PALETTE", "reference_model", "open_stream", "log_poses", "write_samples_rrd"]

#: Colours of CVAE samples in ``.rrd`` files and mp4 videos (RGBA in [0, 1]), cycled.
SAMPLE_PALETTE: tuple[tuple[float, float, float, float], ...] = (
    (0.95, 0.45, 0.2, 0.85), (0.3, 0.75, 0.35, 0.85), (0.85, 0.3, 0.7, 0.85),
    (0.95, 0.8, 0.2, 0.85), (0.3, 0.8, 0.85, 0.85),
)


def reference_model(reference: ReferenceMotion) -> mujoco.MjModel:
    """The humanoid model of ``reference`` (its own skeleton, the default physical table)."""
    from rfc_gym.mocap.asf import read_asf
    from rfc_gym.mocap.humanoid import build_humanoid

    model = build_humanoid(read_asf(reference.skeleton_path)).model
    if model.nq != reference.qpos.shape[1]:
        raise ValueError(
            f"the humanoid of {reference.skeleton_path} has nq={model.nq} but the clip "
            f"{reference.clip_name!r} has qpos of width {reference.qpos.shape[1]}"
        )
    return model


def open_stream(path: Path, name: str, spawn: bool) -> Any:
    """A new recording stream writing to ``path`` (and to a spawned viewer)."""
    import rerun as rr

    from rfc_gym.viz import rerun_log as rl

    rec = rl.new_recording(name)
    blueprint = rl.default_blueprint()
    if spawn:
        rec.spawn(connect=False)
        rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(), default_blueprint=blueprint)
    else:
        rec.save(str(path), default_blueprint=blueprint)
    return rec


def log_poses(rec: Any, model: Any, root: str, qpos: Any, frames: Any, fps: float,
               rgba: Any = None, include_fixed: bool = True) -> None:
    """Static layout of ``model`` under ``root``, then pose ``qpos[i]`` at step ``frames[i]``."""
    import mujoco

    from rfc_gym.viz import rerun_log as rl

    layout = rl.log_humanoid_static(rec, model, root, rgba=rgba, include_fixed=include_fixed)
    data = mujoco.MjData(model)
    for frame, q in zip(frames, qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        rl.set_time(rec, int(frame), float(frame) / fps)
        rl.log_humanoid_pose(rec, layout, model, data)


def write_samples_rrd(path: str | Path, samples: SampleSet) -> None:
    """``rfc-gym cvae sample --out X.rrd``: the clip's frames and each sampled continuation.

    ``world/ref/...``: the clip's own frames over the window (ghost colour); ``world/samples/<i>``:
    sample i (its first ``p`` frames are the observed ones, shared by all samples), one colour per
    sample. Step ``k`` is clip frame ``samples.start + k``; ``sim_time`` = that frame / fps, s.
    The humanoid is rebuilt from the clip's default skeleton (written atomically).
    """
    import numpy as np
    import rerun as rr

    from rfc_gym._atomic import atomic_path
    from rfc_gym.mocap.reference import load_reference
    from rfc_gym.viz import rerun_log as rl

    ref = load_reference(samples.clip)
    model = reference_model(ref)
    qpos = np.asarray(samples.qpos, dtype=float)
    if qpos.shape[-1] != model.nq:
        raise ValueError(
            f"samples have qpos of width {qpos.shape[-1]} but the default skeleton's humanoid of "
            f"{samples.clip!r} has nq={model.nq}; write them as .npz instead"
        )
    with atomic_path(Path(path), suffix=".rrd") as tmp:
        rec = open_stream(tmp, f"{samples.clip} CVAE samples", spawn=False)
        try:
            past = len(samples.past_qpos)
            rec.log("world/samples", rr.AnyValues(
                past_frames=past, future_frames=qpos.shape[1] - past, start_frame=samples.start,
                doc="each sample: the clip's first past_frames frames, then its continuation",
            ), static=True)
            ref_frames = range(samples.start, samples.start + len(samples.reference_qpos))
            log_poses(rec, model, rl.REF_ROOT, samples.reference_qpos, ref_frames, samples.fps,
                       rgba=rl.GHOST_RGBA, include_fixed=True)
            frames = range(samples.start, samples.start + qpos.shape[1])
            for i, q in enumerate(qpos):
                color = SAMPLE_PALETTE[i % len(SAMPLE_PALETTE)]
                log_poses(rec, model, f"world/samples/{i}", q, frames, samples.fps, rgba=color,
                           include_fixed=False)
            rec.flush()
        finally:
            rec.disconnect()
