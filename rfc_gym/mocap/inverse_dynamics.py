"""Inverse dynamics of a reference motion on the humanoid: the forces the clip asks for.

For each reference frame, ``mj_inverse`` with contacts disabled (the acceleration by central
differences of the reference's qvel) gives the generalized force M·q̈ + c that would produce the
motion. The floor can supply part of it: every humanoid geom within :data:`CONTACT_MARGIN` of the
floor is a contact (MuJoCo's collision detection with that margin) whose force lies in its
friction pyramid (μ = the config's friction, 4 edges); the contact forces that best explain the
free joint's six rows are found by non-negative least squares on the pyramid edges. What remains
on the free joint is the *root wrench* no joint can produce (what a residual force would have to
supply); the hinge rows minus the contacts' share are the joint torques the clip needs.

The least squares weighs a newton of root force against a newton-metre of root torque
(``torque_cost`` = 1: equal). A small ``torque_cost`` asks for the wrench with the least root
*force*: the contacts then supply all the linear momentum they can, and what the root still needs
is torque (angular momentum the contact points cannot give), which tells a clip whose residual
could be a torque (the cartwheel: 1.4 N with 74 N·m at cost 0.1) from one whose centre of mass
leaves its contacts' reach (the backflip's flight: 207 N whatever the cost).

MuJoCo's own ``mj_inverse`` with contacts would compute contact forces from the soft-contact
model's penetration, which a kinematic reference does not have (every standing frame would then
need its full weight as residual): hence the least-squares split.

Used by the env's ``feedforward`` option (:func:`rfc_gym.envs.control.feedforward_targets`) and by
``benchmarks/feasibility.py``. World frame, Z-up; N, N·m; about 0.1 s for an 85-frame clip.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from rfc_gym.mocap.humanoid import Humanoid
from rfc_gym.mocap.reference import ReferenceMotion

__all__ = ["CONTACT_MARGIN", "InverseDynamics", "nnls", "reference_inverse_dynamics"]

#: Geoms this close to the floor (m) may push on it.
CONTACT_MARGIN = 0.01
_PYRAMID_EDGES = 4


@dataclass(frozen=True)
class InverseDynamics:
    """Per-frame forces of a reference (``T`` frames).

    :ivar hinge_torque: (T, nj) joint torques the motion needs after the floor's share, N·m.
    :ivar root_force: (T, 3) residual force on the root the floor cannot supply, world frame, N.
    :ivar root_torque: (T, 3) residual torque on the root, world frame, N·m.
    :ivar contact_force: (T, 3) total floor force on the body, world frame, N.
    :ivar weight: the body's weight m·g, N.
    """

    hinge_torque: np.ndarray
    root_force: np.ndarray
    root_torque: np.ndarray
    contact_force: np.ndarray
    weight: float


def nnls(A: np.ndarray, b: np.ndarray, iterations: int = 200) -> np.ndarray:
    """``argmin ‖A x − b‖`` subject to ``x ≥ 0`` (Lawson–Hanson active set; numpy only, so the
    package does not depend on SciPy for this one solve)."""
    n = A.shape[1]
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    for _ in range(iterations):
        w = A.T @ (b - A @ x)
        if passive.all() or (w[~passive] <= 1e-10).all():
            break
        j = int(np.argmax(np.where(passive, -np.inf, w)))
        passive[j] = True
        while True:
            z = np.zeros(n)
            z[passive] = np.linalg.lstsq(A[:, passive], b, rcond=None)[0]
            if (z[passive] > 0).all():
                x = z
                break
            neg = passive & (z <= 0)
            alpha = np.min(x[neg] / (x[neg] - z[neg]))
            x = x + alpha * (z - x)
            passive &= x > 1e-12
    return x


def _floor_contact_basis(m: mujoco.MjModel, d: mujoco.MjData, friction: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalized forces (nv, 4·ncon) of unit forces along each floor contact's friction-pyramid
    edges, and those edges' world directions (4·ncon, 3)."""
    cols, dirs = [], []
    jacp = np.zeros((3, m.nv))
    for c in d.contact[: d.ncon]:
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        if (b1 == 0) == (b2 == 0):
            continue  # not a floor contact
        body, sign = (b2, 1.0) if b1 == 0 else (b1, -1.0)  # the frame's normal points from geom1 to geom2
        frame = c.frame.reshape(3, 3)
        n, t1, t2 = sign * frame[0], frame[1], frame[2]
        mujoco.mj_jac(m, d, jacp, None, c.pos, body)
        for t in (t1, -t1, t2, -t2):
            e = n + friction * t
            e = e / np.linalg.norm(e)
            cols.append(jacp.T @ e)
            dirs.append(e)
    if not cols:
        return np.zeros((m.nv, 0)), np.zeros((0, 3))
    return np.array(cols).T, np.array(dirs)


def reference_inverse_dynamics(
    reference: ReferenceMotion,
    humanoid: Humanoid,
    contact_margin: float = CONTACT_MARGIN,
    torque_cost: float = 1.0,
) -> InverseDynamics:
    """The forces ``reference`` needs on ``humanoid`` (see the module docstring).

    :param humanoid: the body the reference was computed for (``build_humanoid``); its model is
        copied (the contact margin is changed on the copy only).
    :param contact_margin: distance (m) within which a geom counts as touching the floor.
    :param torque_cost: weight of the root torque's rows (N·m) against the root force's (N) in the
        least squares (see the module docstring); > 0.
    """
    if not (np.isfinite(torque_cost) and torque_cost > 0):
        raise ValueError(f"torque_cost must be a finite weight > 0, got {torque_cost!r}.")
    row_weight = np.array([1.0, 1.0, 1.0, torque_cost, torque_cost, torque_cost])
    m = copy.deepcopy(humanoid.model)
    m.geom_margin[:] = contact_margin
    # MuJoCo's midphase tests a multi-geom body by bounding boxes made when the model was
    # compiled, which a margin set afterwards does not widen: a hand 6 mm above the floor (its
    # body has two geoms) then makes no contact at a 1 cm margin. Without the midphase every geom
    # pair is tested with its margin (the cartwheel's root force: 35 N on average, not 47 N).
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    d = mujoco.MjData(m)
    friction = float(humanoid.config.friction)
    qacc = np.gradient(reference.qvel, 1.0 / reference.fps, axis=0)
    T = reference.num_frames
    tau = np.empty((T, humanoid.num_hinges))
    root_f = np.empty((T, 3))
    root_t = np.empty((T, 3))
    contact = np.empty((T, 3))
    no_contact = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for t in range(T):
        d.qpos[:] = reference.qpos[t]
        d.qvel[:] = reference.qvel[t]
        mujoco.mj_forward(m, d)  # contacts within the margin, Jacobians
        J, dirs = _floor_contact_basis(m, d, friction)
        d.qacc[:] = qacc[t]
        m.opt.disableflags |= no_contact
        mujoco.mj_inverse(m, d)
        m.opt.disableflags &= ~no_contact
        need = d.qfrc_inverse.copy()  # M·q̈ + c
        lam = nnls(row_weight[:, None] * J[:6], row_weight * need[:6]) if J.shape[1] else np.zeros(0)
        f = need - J @ lam
        tau[t] = f[6:]
        root_f[t] = f[0:3]  # the free joint's translational dofs are world-frame
        root_t[t] = d.xmat[1].reshape(3, 3) @ f[3:6]  # its rotational dofs are root-local
        contact[t] = lam @ dirs if lam.size else 0.0
    return InverseDynamics(tau, root_f, root_t, contact, float(mujoco.mj_getTotalmass(m)) * 9.81)
