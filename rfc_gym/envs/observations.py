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

from rfc_gym.envs.residual import heading_half_angle, rotate_scalar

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


def write_observation(qpos: np.ndarray, qvel: np.ndarray, phase: float | None, frame: str, out: np.ndarray) -> None:
    """One observation into ``out`` (obs_dim,) float32 from qpos (nq,), qvel (nv,), phase.

    The root part (heading-free orientation, two rotated velocities: ~60 float operations) is
    computed on Python floats, which costs ~3 µs where the same formulas as NumPy calls on (1, 4)
    arrays cost ~30 µs (each call ~0.5–1 µs); the hinge parts are two slice copies. The single and
    the vector env both build every observation with this function (identical results).
    With h = (cos ψ/2, 0, 0, sin ψ/2) the heading quaternion of the root orientation q:
    root_quat = h⁻¹ ⊗ q; heading frame: linear velocity h⁻¹ v h (world → heading), angular
    velocity (h⁻¹ ⊗ q) ω (root local → heading); root frame: q⁻¹ v q and ω itself.
    """
    nj = qpos.shape[0] - 7
    z0, w, x, y, z = qpos[2:7].tolist()
    vx, vy, vz, ox, oy, oz = qvel[0:6].tolist()
    if frame == "heading":
        ch, sh = heading_half_angle(w, x, y, z)
        # h⁻¹ ⊗ q with h⁻¹ = (ch, 0, 0, −sh) (Hamilton product, zero terms dropped).
        lw, lx, ly, lz = ch * w + sh * z, ch * x + sh * y, ch * y - sh * x, ch * z - sh * w
        out[1:5] = (lw, lx, ly, lz)
        out[5 + nj : 11 + nj] = rotate_scalar(ch, 0.0, 0.0, -sh, vx, vy, vz) + rotate_scalar(lw, lx, ly, lz, ox, oy, oz)
    else:  # root frame: velocities as the root body sees them
        ch, sh = heading_half_angle(w, x, y, z)
        out[1:5] = (ch * w + sh * z, ch * x + sh * y, ch * y - sh * x, ch * z - sh * w)
        out[5 + nj : 8 + nj] = rotate_scalar(w, -x, -y, -z, vx, vy, vz)
        out[8 + nj : 11 + nj] = (ox, oy, oz)
    out[0] = z0
    out[5 : 5 + nj] = qpos[7:]
    out[11 + nj : 11 + 2 * nj] = qvel[6:]
    if phase is not None:
        out[11 + 2 * nj] = phase
