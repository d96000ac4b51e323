"""Residual forces: the action layout and how each mode reaches MuJoCo.

* **Implicit** (η_r ∈ R⁶, paper Sec. 4.2): the root's generalized force. The action's force part
  is in the heading frame and becomes world-frame ``qfrc_applied[0:3]`` (a free joint's
  translational dofs are world-frame); the torque part, also in the heading frame, becomes
  ``qfrc_applied[3:6]`` in the root's local frame (a free joint's rotational dofs are local). The
  heading is taken once per policy step (30 Hz) and the generalized force is held for the
  ``frame_skip`` substeps.
* **Explicit** (ξ_j, e_j per body j, paper Sec. 4.1): for each residual body a site at e_j (body
  frame, metres) and one site-transmission actuator whose 6-D gear is ξ_j (force then torque, body
  frame) with ctrl = 1. MuJoCo then applies J_e(q)ᵀ ξ_j *every substep*, with the point and wrench
  moving with the body, entirely in C. The site position and gear are model fields, so every env
  owns its model copy.

Actions: joint targets in [-1, 1]; the Implicit wrench components in
[−``residual_bound``, ``residual_bound``]. Wrenches are multiplied by ``residual_scale`` (N or
N·m per unit; the paper's unit is 100) and contact points by ``contact_scale`` (metres, default 1).
The paper's residual output is never clipped; SB3 clips every action to its Box, so the root's
wrench bound must be wide enough to hold the body up (1 × 1000 N ≥ 1.7 × this humanoid's weight).

An Explicit body can only carry a wrench in proportion to its mass: 1000 N on a 0.7 kg hand is an
acceleration of ~1400 m/s² that no solver step survives, and a uniformly random action would make
nearly every step unstable. So body j's wrench components are bounded by ``residual_bound`` ·
m_j / m_root (:func:`explicit_body_limits`; the root keeps ``residual_bound``, a hand of this
humanoid gets ~0.09 of it) and its contact point by the body's own extent (the radius about the
body's origin of the sphere holding its geoms, ~0.16–0.22 m here; at most 1 action unit), since a
point a metre away from a hand turns its force into a torque it could not feel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

RESIDUAL_MODES = ("none", "implicit", "explicit")
EXPLICIT_PER_BODY = 9  # contact point (3), force (3), torque (3)
IMPLICIT_SIZE = 6  # force (3), torque (3)


#: Default bound of the wrench components of the action (action units; ×residual_scale N).
RESIDUAL_BOUND = 1.0
#: Default residual_scale: N (force) or N·m (torque) per action unit. With RFCPolicy's fixed std
#: 0.1 the wrench explores ±100 N per axis (the paper's ×100 unit explores 10 N, too little for
#: the policy to find the help it needs; docs/design.md).
RESIDUAL_SCALE = 1000.0
#: RFC-Explicit's default residual bodies: the root, the feet and the hands (97 action dimensions
#: instead of 241 for every body), where the acrobatics take their support.
EXPLICIT_BODIES: tuple[str, ...] = ("root", "lfoot", "rfoot", "lwrist", "rwrist")


def action_bounds(
    num_joints: int, mode: str, num_bodies: int, residual_bound: float,
    wrench_share: np.ndarray | None = None, point_bound: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the action Box: ±1 for joint targets, ±residual_bound for the residual wrench
    components (force and torque; Explicit: times ``wrench_share[j]`` for body j) and ±1 for
    contact points (Explicit: ``point_bound[j]`` for body j, action units), see
    :func:`explicit_body_limits`."""
    high = np.ones(num_joints + residual_action_size(mode, num_bodies))
    wrench = residual_wrench_indices(mode, num_joints, num_bodies)
    high[wrench] = residual_bound
    if mode == "explicit":
        per_body = high[num_joints:].reshape(num_bodies, EXPLICIT_PER_BODY)
        if wrench_share is not None:
            per_body[:, 3:] *= np.asarray(wrench_share, dtype=float)[:, None]
        if point_bound is not None:
            per_body[:, :3] = np.asarray(point_bound, dtype=float)[:, None]
    return -high, high


def body_extent(model: mujoco.MjModel, body_id: int) -> float:
    """Radius (m) about the origin of body ``body_id`` of a sphere holding all its geoms (their
    bounding spheres, body frame); 0 for a body without geoms."""
    geoms = np.flatnonzero(model.geom_bodyid == body_id)
    if geoms.size == 0:
        return 0.0
    return float(np.max(np.linalg.norm(model.geom_pos[geoms], axis=1) + model.geom_rbound[geoms]))


def explicit_body_limits(
    model: mujoco.MjModel, body_ids: np.ndarray, root_id: int, contact_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """(wrench share, contact-point bound) of each Explicit residual body, for :func:`action_bounds`.

    The share is m_j / m_root (body masses, kg), so every body's residual accelerates it at most
    as much as the root's bound accelerates the root. The contact-point bound is the body's
    :func:`body_extent` in action units (÷ ``contact_scale``, m per unit), at most 1 (all of
    [-1, 1] where ``contact_scale`` is 0 or the body is larger than a unit).
    """
    mass = np.asarray(model.body_mass[body_ids], dtype=float)
    share = mass / float(model.body_mass[root_id])
    extent = np.array([body_extent(model, int(b)) for b in body_ids])
    point = np.ones(len(body_ids)) if contact_scale <= 0 else np.minimum(1.0, extent / contact_scale)
    return share, point


def residual_wrench_indices(mode: str, num_joints: int, num_bodies: int) -> np.ndarray:
    """Indices of the wrench components (force, torque; not contact points) in the action."""
    if mode == "implicit":
        return np.arange(num_joints, num_joints + IMPLICIT_SIZE)
    if mode == "explicit":
        starts = num_joints + EXPLICIT_PER_BODY * np.arange(num_bodies)
        return (starts[:, None] + np.arange(3, EXPLICIT_PER_BODY)).ravel()
    residual_action_size(mode, num_bodies)  # raises on an unknown mode
    return np.arange(0)


def residual_wrench_is_torque(mode: str, num_joints: int, num_bodies: int) -> np.ndarray:
    """For each index of :func:`residual_wrench_indices`: True where it is a torque component
    (N·m), False where a force (N). Each wrench is force (3) then torque (3) in both modes."""
    return (np.arange(len(residual_wrench_indices(mode, num_joints, num_bodies))) % 6) >= 3


def residual_action_size(mode: str, num_bodies: int) -> int:
    if mode == "none":
        return 0
    if mode == "implicit":
        return IMPLICIT_SIZE
    if mode == "explicit":
        return EXPLICIT_PER_BODY * num_bodies
    raise ValueError(f"residual mode must be one of {RESIDUAL_MODES}, got {mode!r}")


def add_explicit_actuators(spec: mujoco.MjSpec, bodies: list[str]) -> None:
    """Add a site and a 6-D site actuator per residual body (gear and site pos set per step)."""
    for name in bodies:
        body = spec.body(name)
        site = body.add_site()
        site.name = f"residual_{name}"
        site.size = [0.02, 0.0, 0.0]
        site.rgba = [0.1, 0.6, 1.0, 0.5]
        act = spec.add_actuator()
        act.name = f"residual_{name}"
        act.target = site.name
        act.trntype = mujoco.mjtTrn.mjTRN_SITE
        act.gear = np.zeros(6)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE


@dataclass
class ResidualState:
    """Residual wrenches applied in the current step, world frame (for ``info`` and loggers)."""

    force: np.ndarray  # (nb, 3) N
    torque: np.ndarray  # (nb, 3) N·m
    point: np.ndarray  # (nb, 3) m


def rotate_scalar(w: float, x: float, y: float, z: float, a: float, b: float, c: float) -> tuple[float, float, float]:
    """Rotate the vector (a, b, c) by the unit quaternion (w, x, y, z), on Python floats.

    The operations of :func:`rfc_gym.math3d.quat_rotate` (v + w·t + u × t with t = 2 u × v), in
    the same order, so the result is bitwise the one NumPy gives; used where one vector is rotated
    per step, for which a NumPy call (~0.5–1 µs each, a rotation is ~10 of them) costs far more
    than the ~30 float operations.
    """
    t0 = 2.0 * (y * c - z * b)
    t1 = 2.0 * (z * a - x * c)
    t2 = 2.0 * (x * b - y * a)
    return (a + w * t0 + (y * t2 - z * t1), b + w * t1 + (z * t0 - x * t2), c + w * t2 + (x * t1 - y * t0))


def heading_half_angle(w: float, x: float, y: float, z: float) -> tuple[float, float]:
    """(cos ψ/2, sin ψ/2) of the heading yaw ψ of the root orientation (w, x, y, z), on floats.

    ψ = atan2(2(xy + wz), 1 − 2(y² + z²)) (the yaw of the body +x axis, as
    :func:`rfc_gym.math3d.heading_yaw`); the heading quaternion is (cos ψ/2, 0, 0, sin ψ/2).
    """
    half = 0.5 * math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return math.cos(half), math.sin(half)


def implicit_generalized_force(eta: np.ndarray, root_quat: np.ndarray, scale: float) -> tuple[float, ...]:
    """η_r (6,) in the heading frame → free-joint generalized force (6 floats): world force (N),
    root-local torque (N·m).

    f_world = h ⊗ f ⊗ h⁻¹ and τ_local = (q⁻¹ ⊗ h) ⊗ τ ⊗ (q⁻¹ ⊗ h)⁻¹ with h the heading quaternion
    of the root orientation q: the formulas of ``quat_rotate(heading_quat(q), ·)`` and
    ``quat_rotate(quat_mul(quat_conj(q), h), ·)`` written out on Python floats (one policy step
    needs one of each; as NumPy calls on (4,) arrays they cost ~30 µs, here ~3 µs).
    """
    w, x, y, z = root_quat.tolist()
    fx, fy, fz, tx, ty, tz = (e * scale for e in eta.tolist())
    ch, sh = heading_half_angle(w, x, y, z)
    f = rotate_scalar(ch, 0.0, 0.0, sh, fx, fy, fz)
    # q⁻¹ ⊗ h with q⁻¹ = (w, −x, −y, −z) and h = (ch, 0, 0, sh) (Hamilton product, zero terms dropped).
    rw = w * ch + z * sh
    rx = -x * ch - y * sh
    ry = -y * ch + x * sh
    rz = -z * ch + w * sh
    return f + rotate_scalar(rw, rx, ry, rz, tx, ty, tz)
