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
    # Written for speed on small batches (the single env calls it with B = 1, where every NumPy
    # call costs ~0.5 µs): both velocities go through one rotation and the parts are written
    # into a preallocated array. Same operations per element as the part-wise formulas.
    b, nj = qpos.shape[0], qpos.shape[1] - 7
    root_quat = qpos[:, 3:7]
    h = heading_quat(root_quat)
    local_quat = quat_mul(quat_conj(h), root_quat)
    out = np.empty((b, 12 + 2 * nj if phase is not None else 11 + 2 * nj), dtype=np.float32)
    if frame == "heading":
        # Linear (world) and angular (root local → world) velocity, both rotated into the heading frame.
        vel = np.empty((b, 2, 3))
        vel[:, 0] = qvel[:, 0:3]
        vel[:, 1] = quat_rotate(root_quat, qvel[:, 3:6])
        out[:, 5 + nj : 11 + nj] = quat_rotate_inv(h[:, None, :], vel).reshape(b, 6)
    else:  # root frame: velocities as the root body sees them
        out[:, 5 + nj : 8 + nj] = quat_rotate_inv(root_quat, qvel[:, 0:3])
        out[:, 8 + nj : 11 + nj] = qvel[:, 3:6]
    out[:, 0] = qpos[:, 2]
    out[:, 1:5] = local_quat
    out[:, 5 : 5 + nj] = qpos[:, 7:]
    out[:, 11 + nj : 11 + 2 * nj] = qvel[:, 6:]
    if phase is not None:
        out[:, 11 + 2 * nj] = phase
    return out
