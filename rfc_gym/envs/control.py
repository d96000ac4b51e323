"""Joint control: action → PD targets, and the two PD controllers.

Action mapping (joint part, per hinge i, a_i ∈ [-1, 1]):

* ``target_mode="reference"`` (default): u_i = q̂_i(t+1) + a_i · ``reference_target_scale`` (rad),
  a residual over the next reference frame. Not the paper's mapping, but the zero action then
  tracks the clip, and it learns far faster (measured on a 196-frame cartwheel: it completes
  after 2 M samples, where "range" reaches 35 frames after 5 M).
* ``target_mode="range"`` (the policy outputs absolute target angles): u_i = c_i + a_i · s_i with
  c_i the centre and s_i the half-width of the hinge's range (rad), so the action spans the
  joint's range (its zero action is a crouch).
* ``target_mode="neutral"`` (the paper's mapping, PD target = a_ref + a_scale · a):
  u_i = 0 + a_i · ``reference_target_scale`` (rad) about the fixed neutral pose, the skeleton's
  rest pose (all hinges 0: standing, arms out).

Feedforward (``feedforward=True``, "reference" mode only): the zero action's target q̂_i(t+1) is
replaced by :func:`feedforward_targets`, the target at which the PD servo, on the reference, gives
the joint torque the reference needs (its inverse dynamics) instead of a drag: with kd = 0.1 kp
a joint moving at q̇ gets about −kd q̇ + kp Δq/2 ≈ −0.083 kp q̇ from the servo at the next frame's
angle (−208 N·m at 5 rad/s for kp 500).

Controllers:

* ``"native"``: MuJoCo position actuators (force = kp(u − q) − kd q̇, clamped to the torque limit)
  under the implicitfast integrator, which treats the −kd q̇ term implicitly, i.e. solves the same
  (M + Δt·Kd) system as stable PD; it differs from :class:`StablePD` by the kp·Δt·q̇ prediction
  term and where torque limits bind (MuJoCo drops the clamped actuator's implicit damping).
* ``"stable_pd"``: the original's stable PD (Tan et al. 2011):
  τ = −kp(q + q̇Δt − u) − kd(q̇ + q̈Δt) with q̈ from (M + Kd Δt) q̈ = −c − kp(q + q̇Δt − u) − kd q̇,
  solved each substep with MuJoCo's sparse L'DL factorisation (``mj_factorM``/``mj_solveM``).
"""

from __future__ import annotations

import mujoco
import numpy as np

CONTROLLERS = ("native", "stable_pd")
TARGET_MODES = ("reference", "range", "neutral")


def feedforward_targets(
    hinge_qpos: np.ndarray, hinge_torque: np.ndarray, kp: np.ndarray, kd: np.ndarray, dt: float
) -> np.ndarray:
    """PD targets that make a servo on the reference produce the reference's joint torques.

    Over the control step from frame n−1 to n the servo's torque kp(u − q) − kd q̇ averages, on the
    reference, to kp(u − q̄) − kd v̄ with q̄ = (q̂(n−1) + q̂(n)) / 2 and v̄ = (q̂(n) − q̂(n−1)) / dt;
    setting that to τ̄ = (τ(n−1) + τ(n)) / 2, the inverse-dynamics torques averaged over the step,
    gives u(n) = q̄ + (τ̄ + kd v̄) / kp. The servo's torque limit still applies (MuJoCo clamps it).

    :param hinge_qpos: (T, nj) reference hinge angles, rad.
    :param hinge_torque: (T, nj) joint torques the reference needs, N·m
        (:func:`rfc_gym.mocap.inverse_dynamics.reference_inverse_dynamics`).
    :param kp: (nj,) stiffness, N·m/rad; ``kd``: (nj,) damping, N·m·s/rad.
    :param dt: control step, s (one reference frame).
    :return: (T, nj) targets, rad; row n is the target of the step that ends at frame n (row 0,
        never a target, is frame 0's angles).
    """
    q = np.asarray(hinge_qpos, dtype=np.float64)
    tau = np.asarray(hinge_torque, dtype=np.float64)
    if q.shape != tau.shape or q.ndim != 2 or q.shape[0] < 2:
        raise ValueError(f"hinge_qpos and hinge_torque must both be (T >= 2, nj); got {q.shape} and {tau.shape}")
    if not (np.all(np.asarray(kp) > 0) and dt > 0):
        raise ValueError("feedforward targets need kp > 0 on every hinge and dt > 0")
    q_mid = 0.5 * (q[:-1] + q[1:])
    v_mid = np.diff(q, axis=0) / dt
    tau_mid = 0.5 * (tau[:-1] + tau[1:])
    out = np.empty_like(q)
    out[0] = q[0]
    out[1:] = q_mid + (tau_mid + kd * v_mid) / kp
    return out


class StablePD:
    """Per-substep stable PD torques for the hinges of one MjData (root dofs get none)."""

    def __init__(self, model: mujoco.MjModel, kp: np.ndarray, kd: np.ndarray, limit: np.ndarray, hinge_dofs: slice):
        nv = model.nv
        self.model = model
        self.dt = model.opt.timestep
        self.kp = np.zeros(nv)
        self.kd = np.zeros(nv)
        self.kp[hinge_dofs] = kp
        self.kd[hinge_dofs] = kd
        self.limit = limit
        self.hinge_dofs = hinge_dofs
        # Diagonal entries of MuJoCo's sparse (CSR, lower-triangular) mass matrix.
        self.diag = model.M_rowadr + model.M_rownnz - 1
        self.kd_dt = self.kd * self.dt
        self.rhs = np.zeros((1, nv))
        self.qacc = np.zeros((1, nv))
        self.err = np.zeros(nv)

    def torque(self, data: mujoco.MjData, target: np.ndarray) -> np.ndarray:
        """Torques (N·m, clipped) for the hinges; ``data`` must have had ``mj_step1`` run."""
        hd = self.hinge_dofs
        qvel = data.qvel
        err = self.err
        err[:] = 0.0
        # q + q̇Δt − u for the hinges (qpos hinge index = dof index + 1 past the free joint).
        err[hd] = data.qpos[hd.start + 1 : hd.stop + 1] + qvel[hd] * self.dt - target
        self.rhs[0] = -data.qfrc_bias - self.kp * err - self.kd * qvel
        data.M[self.diag] += self.kd_dt
        mujoco.mj_factorM(self.model, data)
        mujoco.mj_solveM(self.model, data, self.qacc, self.rhs)
        data.M[self.diag] -= self.kd_dt
        mujoco.mj_factorM(self.model, data)  # mj_step2 needs the factorisation of M itself
        tau = -self.kp[hd] * err[hd] - self.kd[hd] * (qvel[hd] + self.qacc[0, hd] * self.dt)
        return np.clip(tau, -self.limit, self.limit)
