"""Observation: the humanoid's state in its heading (or root) frame plus the reference phase.

Layout (``observation_structure``), for nq = 7 + J, nv = 6 + J:

=================  ====  ================================================================
key                size  meaning
=================  ====  ================================================================
root_height        1     root z, metres (world)
root_quat          4     root orientation with the heading removed, (w, x, y, z)
joint_pos          J     hinge angles, rad
root_lin_vel       3     root linear velocity, m/s, heading frame (or root frame)
root_ang_vel       3     root angular velocity, rad/s, heading frame (or root frame)
joint_vel          J     hinge velocities, rad/s
phase              1     reference frame index / (T − 1), in [0, 1] (omitted if disabled)
=================  ====  ================================================================

The root's x-y position is left out (the policy must not depend on where it stands).
"""

from __future__ import annotations

import numpy as np

from rfc_gym.math3d import heading_quat, quat_conj, quat_mul, quat_rotate, quat_rotate_inv

OBS_FRAMES = ("heading", "root")


def observation_structure(num_hinges: int, include_phase: bool = True) -> dict[str, slice]:
    sizes = [("root_height", 1), ("root_quat", 4), ("joint_pos", num_hinges), ("root_lin_vel", 3),
             ("root_ang_vel", 3), ("joint_vel", num_hinges)]
    if include_phase:
        sizes.append(("phase", 1))
    out, i = {}, 0
    for k, n in sizes:
        out[k] = slice(i, i + n)
        i += n
    return out


def build_observation(qpos: np.ndarray, qvel: np.ndarray, phase: np.ndarray | None, frame: str = "heading") -> np.ndarray:
    """Batched observation (B, obs_dim) float32 from qpos (B, nq), qvel (B, nv), phase (B,)."""
    root_quat = qpos[:, 3:7]
    if frame == "heading":
        h = heading_quat(root_quat)
        local_quat = quat_mul(quat_conj(h), root_quat)
        lin = quat_rotate_inv(h, qvel[:, 0:3])
        ang = quat_rotate_inv(h, quat_rotate(root_quat, qvel[:, 3:6]))
    else:  # root frame: velocities as the root body sees them
        local_quat = quat_mul(quat_conj(heading_quat(root_quat)), root_quat)
        lin = quat_rotate_inv(root_quat, qvel[:, 0:3])
        ang = qvel[:, 3:6]
    parts = [qpos[:, 2:3], local_quat, qpos[:, 7:], lin, ang, qvel[:, 6:]]
    if phase is not None:
        parts.append(phase[:, None])
    return np.concatenate(parts, axis=1).astype(np.float32)
