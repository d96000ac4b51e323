"""Standard motion-imitation metrics (pure NumPy) over one simulated vs reference trajectory.

Inputs are per-frame arrays of the humanoid's bodies, in the world frame:

* positions ``(T, nb, 3)`` in metres, orientations ``(T, nb, 4)`` as unit quaternions (w, x, y, z);
* body 0 is the **root** (pelvis). The arrays must hold the humanoid's bodies only: drop MuJoCo's
  world body (``data.xpos[1:]``; ``ReferenceMotion.body_pos`` already excludes it) first, or it adds zero errors
  and becomes the "root".

Frame ``t`` of the simulation is compared with frame ``t`` of the reference (the caller aligns
them: e.g. ``ref_body_pos[env.ref_index]`` at every step). Units in the results are in the key
names: millimetres (``_mm``), radians (``_rad``), per frame of the trajectory (``_per_frame``),
newtons (``_n``), newton-metres (``_nm``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from rfc_gym.math3d import quat_angle, quat_conj, quat_mul, quat_normalize

__all__ = [
    "SUCCESS_THRESHOLD_M",
    "ROOT_INDEX",
    "mpjpe",
    "root_relative_mpjpe",
    "rotation_error",
    "velocity_error",
    "acceleration_error",
    "max_body_error",
    "success",
    "mean_magnitude",
    "total_magnitude",
    "episode_metrics",
    "aggregate",
]

#: A body farther than this from its reference position at any frame counts as a failure (m).
SUCCESS_THRESHOLD_M: float = 0.5
#: Index of the root body in the per-body arrays.
ROOT_INDEX: int = 0
_M_TO_MM = 1000.0


def _positions(sim: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sim = np.asarray(sim, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if sim.shape != ref.shape or sim.ndim != 3 or sim.shape[-1] != 3:
        raise ValueError(
            f"body positions must both be (T, nb, 3) world metres; got sim {sim.shape}, ref {ref.shape}."
        )
    return sim, ref


def mpjpe(sim_body_pos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """Global mean per-joint (body) position error, mm: mean over frames and bodies of ‖p_sim − p_ref‖."""
    sim, ref = _positions(sim_body_pos, ref_body_pos)
    return float(np.linalg.norm(sim - ref, axis=-1).mean() * _M_TO_MM)


def root_relative_mpjpe(sim_body_pos: np.ndarray, ref_body_pos: np.ndarray, root_index: int = ROOT_INDEX) -> float:
    """MPJPE after subtracting each trajectory's own root position per frame, mm.

    Positions stay in world orientation (no rotation alignment); the root itself contributes 0.
    """
    sim, ref = _positions(sim_body_pos, ref_body_pos)
    sim_rel = sim - sim[:, root_index : root_index + 1]
    ref_rel = ref - ref[:, root_index : root_index + 1]
    return mpjpe(sim_rel, ref_rel)


def rotation_error(
    sim_body_quat: np.ndarray,
    ref_body_quat: np.ndarray,
    include_root: bool = True,
    root_index: int = ROOT_INDEX,
) -> float:
    """Mean geodesic angle between simulated and reference body orientations, rad.

    Angle of ``q_sim⁻¹ ⊗ q_ref`` (world-frame orientations, sign of q ignored), in [0, π],
    averaged over frames and **all bodies, root included** by default (``include_root=False``
    averages over the non-root bodies only).
    """
    sim = np.asarray(sim_body_quat, dtype=np.float64)
    ref = np.asarray(ref_body_quat, dtype=np.float64)
    if sim.shape != ref.shape or sim.ndim != 3 or sim.shape[-1] != 4:
        raise ValueError(
            f"body orientations must both be (T, nb, 4) wxyz; got sim {sim.shape}, ref {ref.shape}."
        )
    if not include_root:
        keep = np.arange(sim.shape[1]) != root_index
        sim, ref = sim[:, keep], ref[:, keep]
    angles = quat_angle(quat_mul(quat_conj(quat_normalize(sim)), quat_normalize(ref)))
    return float(angles.mean())


def _difference_error(sim: np.ndarray, ref: np.ndarray, order: int) -> float:
    sim, ref = _positions(sim, ref)
    if sim.shape[0] <= order:
        return math.nan  # not enough frames for this finite difference
    d = np.diff(sim, n=order, axis=0) - np.diff(ref, n=order, axis=0)
    return float(np.linalg.norm(d, axis=-1).mean() * _M_TO_MM)


def velocity_error(sim_body_pos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """Mean ‖Δp_sim − Δp_ref‖ over bodies and frames (first differences), mm/frame.

    Divide by the frame time (1/30 s for the RFC envs) for mm/s. NaN for fewer than 2 frames.
    """
    return _difference_error(sim_body_pos, ref_body_pos, 1)


def acceleration_error(sim_body_pos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """Mean ‖Δ²p_sim − Δ²p_ref‖ over bodies and frames (second differences), mm/frame².

    NaN for fewer than 3 frames.
    """
    return _difference_error(sim_body_pos, ref_body_pos, 2)


def max_body_error(sim_body_pos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """Largest body position error over all frames and bodies, m."""
    sim, ref = _positions(sim_body_pos, ref_body_pos)
    return float(np.linalg.norm(sim - ref, axis=-1).max()) if sim.size else 0.0


def success(
    sim_body_pos: np.ndarray,
    ref_body_pos: np.ndarray,
    completed: bool,
    success_threshold: float = SUCCESS_THRESHOLD_M,
) -> bool:
    """The episode imitated the whole clip: ``completed`` (reached the clip end without falling /
    early termination) **and** every body stayed within ``success_threshold`` m of its reference
    at every frame (distance ≤ threshold)."""
    return bool(completed) and max_body_error(sim_body_pos, ref_body_pos) <= success_threshold


def mean_magnitude(vectors: np.ndarray) -> float:
    """Mean Euclidean norm of ``(T, nb, 3)`` vectors over frames and bodies (same unit as input)."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise ValueError(f"expected (..., 3) vectors, got {v.shape}.")
    return float(np.linalg.norm(v, axis=-1).mean()) if v.size else math.nan


def total_magnitude(vectors: np.ndarray) -> float:
    """Mean over frames of the Euclidean norms summed over bodies, of ``(T, nb, 3)`` vectors (same
    unit as input; the norm is frame-independent)."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape[-1:] != (3,) or v.ndim != 3:
        raise ValueError(f"expected (T, nb, 3) vectors, got {v.shape}.")
    return float(np.linalg.norm(v, axis=-1).sum(axis=1).mean()) if v.size else math.nan


def episode_metrics(
    sim_body_pos: np.ndarray,
    ref_body_pos: np.ndarray,
    sim_body_quat: np.ndarray,
    ref_body_quat: np.ndarray,
    completed: bool,
    clip_length: int,
    residual_force: np.ndarray | None = None,
    residual_torque: np.ndarray | None = None,
    success_threshold: float = SUCCESS_THRESHOLD_M,
) -> dict[str, float | bool | int]:
    """All metrics of one episode.

    :param sim_body_pos, ref_body_pos: ``(T, nb, 3)`` world m, frame-aligned.
    :param sim_body_quat, ref_body_quat: ``(T, nb, 4)`` wxyz, world frame.
    :param completed: the episode reached the end of the clip without early termination.
    :param clip_length: number of frames of the reference clip (for ``completion``).
    :param residual_force: ``(T, nb_res, 3)`` world N (env ``info["residual_force"]`` per step).
    :param residual_torque: ``(T, nb_res, 3)`` world N·m.
    :return: ``mpjpe_global_mm``, ``mpjpe_root_relative_mm``, ``rotation_error_rad``,
        ``velocity_error_mm_per_frame``, ``acceleration_error_mm_per_frame2``,
        ``max_body_error_m``, ``success`` (bool), ``completed`` (bool), ``num_frames``,
        ``clip_length``, ``completion`` (num_frames / clip_length, capped at 1), and, when given,
        ``residual_force_mean_n`` / ``residual_torque_mean_nm`` (mean norm over steps and bodies)
        and ``residual_force_total_n`` (mean over steps of the norms summed over the residual
        bodies: RFC-Explicit's whole help, comparable with RFC-Implicit's one root force).
    """
    if clip_length <= 0:
        raise ValueError(f"clip_length must be a positive number of frames, got {clip_length}.")
    num_frames = int(np.asarray(sim_body_pos).shape[0])
    out: dict[str, float | bool | int] = {
        "mpjpe_global_mm": mpjpe(sim_body_pos, ref_body_pos),
        "mpjpe_root_relative_mm": root_relative_mpjpe(sim_body_pos, ref_body_pos),
        "rotation_error_rad": rotation_error(sim_body_quat, ref_body_quat),
        "velocity_error_mm_per_frame": velocity_error(sim_body_pos, ref_body_pos),
        "acceleration_error_mm_per_frame2": acceleration_error(sim_body_pos, ref_body_pos),
        "max_body_error_m": max_body_error(sim_body_pos, ref_body_pos),
        "success": success(sim_body_pos, ref_body_pos, completed, success_threshold),
        "completed": bool(completed),
        "num_frames": num_frames,
        "clip_length": int(clip_length),
        "completion": min(num_frames / clip_length, 1.0),
    }
    if residual_force is not None:
        out["residual_force_mean_n"] = mean_magnitude(residual_force)
        out["residual_force_total_n"] = total_magnitude(residual_force)
    if residual_torque is not None:
        out["residual_torque_mean_nm"] = mean_magnitude(residual_torque)
    return out


def aggregate(episodes: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """Average episode metrics.

    Numeric keys → mean over the episodes that have a finite value for them (NaN, e.g. a
    one-frame velocity error, and missing keys are skipped). Boolean keys → ``<key>_rate``
    (fraction True), e.g. ``success_rate``. Adds ``num_episodes``.
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("aggregate() needs at least one episode's metrics.")
    keys: list[str] = []
    for ep in episodes:
        keys.extend(k for k in ep if k not in keys)
    out: dict[str, float] = {"num_episodes": float(len(episodes))}
    for key in keys:
        values = [ep[key] for ep in episodes if key in ep and ep[key] is not None]
        if values and all(isinstance(v, (bool, np.bool_)) for v in values):
            out[f"{key}_rate"] = float(np.mean(values))
            continue
        numbers = np.asarray(values, dtype=np.float64)
        finite = numbers[np.isfinite(numbers)]
        out[key] = float(finite.mean()) if finite.size else math.nan
    return out
