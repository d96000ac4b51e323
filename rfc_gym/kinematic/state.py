"""Heading-invariant per-frame state ``x`` of a free-root humanoid, and the way back to qpos.

MuJoCo free-root humanoid coordinates (the only input this module accepts):

* ``qpos = [root position (3, world m), root quaternion (4, wxyz, body → world),
  hinge angles (nq - 7, rad)]``;
* ``qvel = [root linear velocity (3, world m/s), root angular velocity (3, rad/s, ROOT BODY
  frame: MuJoCo's free joint integrates ``q ← q ⊗ exp(ω dt)``), hinge velocities (nv - 6, rad/s)]``.

State layout (one frame, ``D = 13 + 2·(nq − 7)``), see :func:`state_structure`:

=================  ======  ==================================================================
name               size    meaning
=================  ======  ==================================================================
``root_height``    1       root z, world m
``root_rot6d``     6       root orientation with the heading removed
                           (``math3d.remove_heading``), as the first two columns of its
                           rotation matrix, column-major: ``[R[:,0], R[:,1]]``
``joint_pos``      nq−7    hinge angles, rad
``root_lin_vel``   3       root linear velocity in the heading frame, m/s
``root_ang_vel``   3       root angular velocity in the heading frame, rad/s
``joint_vel``      nv−6    hinge velocities, rad/s
=================  ======  ==================================================================

Nothing in ``x`` depends on the root's world x-y position or on its heading yaw: rotating a
motion about world +z and translating it on the ground leaves its ``x`` unchanged. Those three
numbers are recovered by integration in :func:`states_to_qpos`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from rfc_gym import math3d

__all__ = [
    "ROOT_QPOS",
    "ROOT_QVEL",
    "state_dim",
    "state_structure",
    "qpos_qvel_to_states",
    "states_to_qpos",
    "states_to_qvel",
    "continuation_to_qpos",
    "rot6d_to_quat",
]

# Free joint sizes: 3 position + 4 quaternion coordinates, 3 linear + 3 angular velocities.
ROOT_QPOS = 7
ROOT_QVEL = 6
# Fixed (non-hinge) part of the state: height 1 + rot6d 6 + linear velocity 3 + angular velocity 3.
_ROOT_STATE = 13
# Below this squared norm a rotation vector is treated as zero in the exponential map.
_EXP_SMALL = 1e-12

IntegrationRule = Literal["trapezoid", "forward"]


def _check_sizes(nq: int, nv: int) -> int:
    nh = nq - ROOT_QPOS
    if nh < 0 or nv - ROOT_QVEL != nh:
        raise ValueError(
            f"expected a free-root humanoid with hinge joints only (nq = 7 + n, nv = 6 + n), "
            f"got nq={nq}, nv={nv}; ball or slide joints are not supported by this state"
        )
    return nh


def state_dim(nq: int, nv: int) -> int:
    """Length of one state frame for a humanoid with ``nq`` / ``nv`` coordinates."""
    return _ROOT_STATE + 2 * _check_sizes(nq, nv)


def state_structure(nq: int, nv: int) -> dict[str, slice]:
    """Name → slice of each block of a state frame (see the module docstring for units/frames)."""
    nh = _check_sizes(nq, nv)
    sizes = [
        ("root_height", 1),
        ("root_rot6d", 6),
        ("joint_pos", nh),
        ("root_lin_vel", 3),
        ("root_ang_vel", 3),
        ("joint_vel", nh),
    ]
    out: dict[str, slice] = {}
    start = 0
    for name, size in sizes:
        out[name] = slice(start, start + size)
        start += size
    return out


def _nq_nv_from_state(d: int) -> tuple[int, int]:
    nh2 = d - _ROOT_STATE
    if nh2 < 0 or nh2 % 2:
        raise ValueError(f"state frames have length 13 + 2·(hinge count); got length {d}")
    nh = nh2 // 2
    return ROOT_QPOS + nh, ROOT_QVEL + nh


def qpos_qvel_to_states(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """States ``x[..., D]`` from ``qpos[..., nq]`` and ``qvel[..., nv]`` (any leading axes)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.asarray(qvel, dtype=np.float64)
    if qpos.shape[:-1] != qvel.shape[:-1]:
        raise ValueError(f"qpos {qpos.shape} and qvel {qvel.shape} must share leading axes")
    _check_sizes(qpos.shape[-1], qvel.shape[-1])
    quat = math3d.quat_normalize(qpos[..., 3:7])
    heading = math3d.heading_quat(quat)
    q_local = math3d.quat_mul(math3d.quat_conj(heading), quat)  # == remove_heading(quat)
    rot = math3d.quat_to_mat(q_local)
    rot6d = np.concatenate([rot[..., :, 0], rot[..., :, 1]], axis=-1)
    lin_h = math3d.quat_rotate_inv(heading, qvel[..., 0:3])
    # Body-frame ω → heading frame is one rotation by the heading-free orientation.
    ang_h = math3d.quat_rotate(q_local, qvel[..., 3:6])
    return np.concatenate(
        [qpos[..., 2:3], rot6d, qpos[..., ROOT_QPOS:], lin_h, ang_h, qvel[..., ROOT_QVEL:]],
        axis=-1,
    )


def rot6d_to_quat(rot6d: np.ndarray) -> np.ndarray:
    """6-D rotation representation ``[c0 (3), c1 (3)]`` → unit quaternions (wxyz).

    Gram–Schmidt makes the two (possibly network-decoded, not quite orthonormal) columns an
    orthonormal pair; the third column is their cross product."""
    a1, a2 = rot6d[..., 0:3], rot6d[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return math3d.mat_to_quat(np.stack([b1, b2, b3], axis=-1))


def _quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (axis · angle, rad) → unit quaternion, safe at zero."""
    theta2 = np.sum(rotvec * rotvec, axis=-1, keepdims=True)
    theta = np.sqrt(theta2)
    small = theta2 < _EXP_SMALL
    # sin(θ/2)/θ → 1/2 − θ²/48 as θ → 0.
    safe = np.where(small, 1.0, theta)
    scale = np.where(small, 0.5 - theta2 / 48.0, np.sin(0.5 * safe) / safe)
    return np.concatenate([np.cos(0.5 * theta), scale * rotvec], axis=-1)


def states_to_qpos(
    x_seq: np.ndarray,
    start_xy: np.ndarray | tuple[float, float],
    start_yaw: float,
    dt: float,
    rule: IntegrationRule = "forward",
) -> np.ndarray:
    """Rebuild world ``qpos (T, nq)`` from a state sequence ``x_seq (T, D)``.

    Frame 0 gets root x-y ``start_xy`` (world m) and heading yaw ``start_yaw`` (rad about
    world +z); the rest are integrated over steps of ``dt`` seconds:

    * **orientation / yaw.** Write each root orientation as ``q_t = Y(ψ_t) ⊗ h_t`` with
      ``h_t`` the heading-free orientation decoded from ``root_rot6d`` (re-projected with
      ``remove_heading`` so decoded, slightly inconsistent frames stay heading-free) and
      ``Y(ψ)`` a yaw about +z. One step of the body-frame angular velocity
      ``ω_b = h_tᵀ ω_heading`` gives ``q_{t+1} = q_t ⊗ exp(ω̄_b dt)``, hence
      ``Y(Δψ_t) = h_t ⊗ exp(ω̄_b dt) ⊗ h_{t+1}⁻¹`` and ``Δψ_t`` is that quaternion's yaw;
      ``ψ = start_yaw + cumsum(Δψ)``. Unlike integrating ``ω_z`` this stays right when the
      heading jumps by π (the body +x axis passing through vertical in a flip): the jump is
      in ``h_{t+1}`` and so is reproduced in ``Δψ_t``.
    * **x-y.** World velocity ``v_t = Y(ψ_t) · root_lin_vel_t``;
      ``xy_{t+1} = xy_t + dt · v̄_t[:2]`` (cumsum).
    * ``v̄`` / ``ω̄`` is ``v_t`` for ``rule="forward"`` (default): exact when ``qvel_t`` is the
      forward difference ``(qpos_{t+1} ⊖ qpos_t) / dt``, which is how
      ``rfc_gym.mocap.reference`` computes its qvel (``mj_differentiatePos``), so a reference
      clip round-trips to float precision; ``rule="trapezoid"`` uses ``(v_t + v_{t+1}) / 2``,
      second order for velocities that are central differences or samples of a smooth signal.
    * root z and hinge angles are copied from the state.

    :returns: ``qpos (T, nq)``, quaternions wxyz with consecutive signs continuous.
    """
    x_seq = np.asarray(x_seq, dtype=np.float64)
    if x_seq.ndim != 2:
        raise ValueError(f"x_seq must be (T, D), got shape {x_seq.shape}")
    if rule not in ("trapezoid", "forward"):
        raise ValueError(f"unknown integration rule {rule!r}; use 'trapezoid' or 'forward'")
    nq, nv = _nq_nv_from_state(x_seq.shape[1])
    s = state_structure(nq, nv)
    t_len = len(x_seq)
    h = math3d.remove_heading(rot6d_to_quat(x_seq[:, s["root_rot6d"]]))
    ang_b = math3d.quat_rotate_inv(h, x_seq[:, s["root_ang_vel"]])
    lin_h = x_seq[:, s["root_lin_vel"]]

    def step_mean(v: np.ndarray) -> np.ndarray:
        return 0.5 * (v[:-1] + v[1:]) if rule == "trapezoid" else v[:-1]

    step_q = math3d.quat_mul(
        math3d.quat_mul(h[:-1], _quat_exp(step_mean(ang_b) * dt)), math3d.quat_conj(h[1:])
    )
    dyaw = math3d.heading_yaw(step_q)
    yaw = float(start_yaw) + np.concatenate([[0.0], np.cumsum(dyaw)])
    yq = math3d.yaw_quat(yaw)
    quat = math3d.make_continuous(math3d.quat_mul(yq, h))
    vel_w = math3d.quat_rotate(yq, lin_h)
    xy = np.asarray(start_xy, dtype=np.float64)[None, :] + np.concatenate(
        [np.zeros((1, 2)), np.cumsum(step_mean(vel_w)[:, :2] * dt, axis=0)], axis=0
    )
    qpos = np.empty((t_len, nq))
    qpos[:, 0:2] = xy
    qpos[:, 2] = x_seq[:, s["root_height"]][:, 0]
    qpos[:, 3:7] = quat
    qpos[:, ROOT_QPOS:] = x_seq[:, s["joint_pos"]]
    return qpos


def states_to_qvel(x_seq: np.ndarray, qpos: np.ndarray) -> np.ndarray:
    """``qvel (T, nv)`` (MuJoCo frames: linear world, angular root body) for states ``x_seq``
    whose world placement is ``qpos`` (e.g. the output of :func:`states_to_qpos`)."""
    x_seq = np.asarray(x_seq, dtype=np.float64)
    qpos = np.asarray(qpos, dtype=np.float64)
    nq, nv = _nq_nv_from_state(x_seq.shape[-1])
    s = state_structure(nq, nv)
    quat = math3d.quat_normalize(qpos[..., 3:7])
    lin_w = math3d.quat_rotate(math3d.heading_quat(quat), x_seq[..., s["root_lin_vel"]])
    ang_b = math3d.quat_rotate_inv(math3d.remove_heading(quat), x_seq[..., s["root_ang_vel"]])
    return np.concatenate([lin_w, ang_b, x_seq[..., s["joint_vel"]]], axis=-1)


def continuation_to_qpos(
    last_qpos: np.ndarray,
    last_x: np.ndarray,
    future_x: np.ndarray,
    dt: float,
    rule: IntegrationRule = "forward",
) -> np.ndarray:
    """World ``qpos (f, nq)`` of predicted frames ``future_x (f, D)`` that follow a frame whose
    qpos is ``last_qpos (nq,)`` and state ``last_x (D,)``: integration starts at that frame's
    root x-y and heading yaw, so the continuation joins the observed motion."""
    last_qpos = np.asarray(last_qpos, dtype=np.float64)
    seq = np.concatenate([np.asarray(last_x, dtype=np.float64)[None], future_x], axis=0)
    yaw0 = float(math3d.heading_yaw(math3d.quat_normalize(last_qpos[3:7])))
    return states_to_qpos(seq, last_qpos[0:2], yaw0, dt, rule=rule)[1:]
