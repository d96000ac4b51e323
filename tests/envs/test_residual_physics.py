"""Residual forces checked against physics, not against the env's own code.

* Implicit η_r: with gravity and contacts off and every joint gain zero, the only external force on
  the humanoid is the residual, so Newton for the whole system fixes the centre of mass's motion
  (F / M_total) and the angular momentum about it (τ), whatever the joints do.
* Explicit ξ_j: the generalized force MuJoCo applies must be J(e_j)ᵀ [f; τ], with the point
  Jacobians computed here with ``mujoco.mj_jac`` from the body pose.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401  (registers the ids)

CLIP = "cartwheel"
# Residual action → N (N·m): the paper's scale, given explicitly (the env's default is ×1000 in a
# ±1 Box); the checks below hold for any scale.
SCALE = 100.0
# A standing frame (every clip starts standing) and one mid-clip frame, for a non-trivial pose.
FRAMES = (0, 60)


@pytest.fixture(scope="module", autouse=True)
def _data(cmu_env):
    yield


def _free_floating(env_id: str, gain_multiplier: float = 0.0, **kwargs):
    """An env whose humanoid feels no gravity, no contacts and (by default) no joint torques
    (kp = kd = 0). Joint torques are internal forces: they change neither the CoM's motion nor
    the angular momentum about it, so the checks below hold with any gains."""
    env = gym.make(env_id, clip=CLIP, gain_multiplier=gain_multiplier, start_frame=0, residual_scale=SCALE,
                   **kwargs).unwrapped
    env.model.opt.gravity[:] = 0.0
    env.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return env


def test_residual_range_holds_the_weight():
    """The largest force the action Box allows on the root (implicit, and the Explicit root) is
    ≥ 1.5 m·g per axis; every other Explicit body's wrench bound is the root's × m_body / m_root
    and its contact point stays within the body's geoms; joint targets stay in [-1, 1]."""
    for env_id in ("RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0"):
        env = gym.make(env_id, clip=CLIP).unwrapped
        weight = float(mujoco.mj_getTotalmass(env.model)) * 9.81
        high = env.action_space.high.astype(float)
        np.testing.assert_array_equal(env.action_space.low, -env.action_space.high)
        residual = high[env.num_joint_actions :].reshape(len(env.residual_body_names), -1)
        force = residual[:, 0:3] if env_id.endswith("Implicit-v0") else residual[:, 3:6]
        assert (force[0] * env.residual_scale >= 1.5 * weight).all(), (env_id, force, weight)
        assert (high[: env.num_joint_actions] == 1.0).all()
        if env_id.endswith("Explicit-v0"):
            ids = [env.model.body(n).id for n in env.residual_body_names]
            mass = env.model.body_mass[ids]
            np.testing.assert_allclose(residual[:, 3:], np.repeat(force[0, 0] * mass[:, None] / mass[0], 6, axis=1), rtol=1e-6)
            for j, body in enumerate(ids):
                geoms = np.flatnonzero(env.model.geom_bodyid == body)
                reach = max(np.linalg.norm(env.model.geom_pos[g]) + env.model.geom_rbound[g] for g in geoms)
                np.testing.assert_allclose(residual[j, 0:3], min(1.0, reach), rtol=1e-6)  # contact points, metres
        # SB3 clips to the Box; so does the env: beyond the bound is the bound.
        a = np.zeros(env.action_space.shape)
        k = env.num_joint_actions + (0 if env_id.endswith("Implicit-v0") else 3)
        a[k] = 3 * high[k]
        assert env._check_action(a)[k] == high[k]


def _set_state(env, qpos: np.ndarray, qvel: np.ndarray) -> None:
    env.data.qpos[:] = qpos
    env.data.qvel[:] = qvel
    mujoco.mj_forward(env.model, env.data)


def _com_momentum(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray):
    """(CoM (3,), CoM velocity (3,), angular momentum about the CoM (3,)), world, from a fresh MjData."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(model, d)
    mass = model.body_mass
    com = (mass[:, None] * d.xipos).sum(axis=0) / mass.sum()
    mujoco.mj_subtreeVel(model, d)
    return com, d.subtree_linvel[1].copy(), d.subtree_angmom[1].copy()


def _quat_yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """Rz(yaw)·Ry(pitch) as a (w, x, y, z) quaternion (written out by hand)."""
    cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
    cy, sy = math.cos(pitch / 2), math.sin(pitch / 2)
    # (cz, 0, 0, sz) ⊗ (cy, 0, sy, 0)
    return np.array([cz * cy, -sz * sy, cz * sy, sz * cy])


def _step_from_rest(env, qpos: np.ndarray, residual: np.ndarray):
    """Put the humanoid at rest in ``qpos``, take one env step with zero joint action."""
    _set_state(env, qpos, np.zeros(env.model.nv))
    com0, v0, l0 = _com_momentum(env.model, env.data.qpos, env.data.qvel)
    assert np.allclose(v0, 0) and np.allclose(l0, 0)
    action = np.zeros(env.action_space.shape)
    action[env.num_joint_actions :] = residual
    _, _, _, _, info = env.step(action)
    assert not info["unstable"]
    com1, v1, l1 = _com_momentum(env.model, env.data.qpos, env.data.qvel)
    return com1 - com0, v1, l1


def _expected_displacement(acc: np.ndarray, env) -> np.ndarray:
    """CoM displacement after one env step from rest under constant acceleration.

    MuJoCo's implicitfast integrator is semi-implicit Euler (v ← v + h·a, then x ← x + h·v), so
    after n substeps of h the displacement is a·h²·n(n+1)/2 = ½·a·t²·(1 + 1/n), not ½·a·t²: with
    n = 15 the continuous formula would be 6.7% off.
    """
    n = env.sim.options.frame_skip
    t = env.dt
    return 0.5 * acc * t**2 * (1.0 + 1.0 / n)


@pytest.mark.parametrize("frame", FRAMES)
def test_implicit_vertical_force_moves_com_by_newton(frame):
    env = _free_floating("RFCHumanoid-Implicit-v0")
    mass = env.model.body_mass.sum()
    a = 0.7  # 70 N: small enough that the limbs barely move (armature is not momentum-free)
    disp, vel, angmom = _step_from_rest(env, env.reference.qpos[frame], np.array([0, 0, a, 0, 0, 0]))
    acc = np.array([0.0, 0.0, SCALE * a / mass])
    np.testing.assert_allclose(vel, acc * env.dt, rtol=0.01, atol=0.01 * np.abs(acc).max() * env.dt)
    expected = _expected_displacement(acc, env)
    np.testing.assert_allclose(disp, expected, rtol=0.01, atol=0.01 * np.abs(expected).max())
    assert abs(env.dt - 1.0 / 30.0) < 1e-12


@pytest.mark.parametrize("yaw", [0.0, 0.9, -2.4])
def test_implicit_horizontal_force_is_in_the_heading_frame(yaw):
    """Root turned to heading ``yaw`` and pitched 0.4 rad: force (a, 0, 0) pushes the CoM along
    (cos yaw, sin yaw, 0) — horizontal, so the root's pitch must not tilt it."""
    env = _free_floating("RFCHumanoid-Implicit-v0")
    mass = env.model.body_mass.sum()
    qpos = env.reference.qpos[0].copy()
    qpos[3:7] = _quat_yaw_pitch(yaw, 0.4)
    a = -0.8
    disp, vel, _ = _step_from_rest(env, qpos, np.array([a, 0, 0, 0, 0, 0]))
    acc = SCALE * a / mass * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    tol = 0.01 * np.linalg.norm(acc)
    np.testing.assert_allclose(vel, acc * env.dt, atol=tol * env.dt)
    expected = _expected_displacement(acc, env)
    np.testing.assert_allclose(disp, expected, atol=0.01 * np.linalg.norm(expected))


def test_implicit_torque_is_in_the_heading_frame():
    """Torque (b, 0, 0) in the heading frame: the angular momentum about the CoM grows as
    τ_world·t with τ_world = SCALE·b·(cos yaw, sin yaw, 0), and the CoM does not move.

    The torque is held in the root's frame for the 15 substeps, so the root must not spin
    within the step: the joints keep their PD gains here, making the body turn as one piece
    (with kp = 0 the light pelvis alone would turn ~10° and drag the torque with it)."""
    env = _free_floating("RFCHumanoid-Implicit-v0", gain_multiplier=1.0, target_mode="reference")
    yaw, b = 0.6, 0.5
    qpos = env.reference.qpos[0].copy()
    qpos[3:7] = _quat_yaw_pitch(yaw, -0.3)
    disp, vel, angmom = _step_from_rest(env, qpos, np.array([0, 0, 0, b, 0, 0]))
    tau = SCALE * b * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    np.testing.assert_allclose(angmom, tau * env.dt, atol=0.01 * np.linalg.norm(tau) * env.dt)
    # No net force: the CoM stays at rest up to the integrator's O(h) momentum drift (~3e-5 m/s;
    # a force of the same size, 50 N, would give 0.028 m/s).
    np.testing.assert_allclose(vel, 0.0, atol=1e-3)


@pytest.mark.parametrize("frame", FRAMES)
def test_explicit_wrench_is_jacobian_transpose(frame):
    bodies = ["root", "lradius"]
    env = gym.make("RFCHumanoid-Explicit-v0", clip=CLIP, gain_multiplier=0.0, residual_bodies=bodies, start_frame=frame,
                   residual_scale=SCALE).unwrapped
    env.reset(seed=0)
    m, d = env.model, env.data
    nj = env.num_joint_actions
    rng = np.random.default_rng(frame)
    # Within each body's bounds (the forearm's wrench and contact point are bounded tighter).
    high = env.action_space.high[nj:].reshape(len(bodies), 9)
    residual = rng.uniform(-0.9, 0.9, size=(len(bodies), 9)) * high
    action = np.concatenate([np.zeros(nj), residual.ravel()])
    env.step(action)
    mujoco.mj_forward(m, d)
    # kp = kd = 0: the position servos produce no force, so qfrc_actuator is the residuals' alone.
    np.testing.assert_array_equal(d.actuator_force[:nj], 0.0)
    expected = np.zeros(m.nv)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for name, r in zip(bodies, residual):
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        rot = d.xmat[bid].reshape(3, 3)
        e, f_body, tau_body = r[0:3], r[3:6], r[6:9]
        point = d.xpos[bid] + rot @ e
        mujoco.mj_jac(m, d, jacp, jacr, point, bid)
        expected += jacp.T @ (rot @ f_body * SCALE) + jacr.T @ (rot @ tau_body * SCALE)
    np.testing.assert_allclose(d.qfrc_actuator, expected, rtol=0, atol=1e-8)
    # A wrench on the forearm must reach the arm's hinges (and not the legs'), so the check above
    # is not trivially satisfied by root-only forces.
    lradius_dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "lradius_rx")]
    ltibia_dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "ltibia_rx")]
    assert abs(expected[lradius_dof]) > 1e-3
    assert expected[ltibia_dof] == 0.0


def test_explicit_info_reports_world_wrench():
    """``info`` gives the world-frame wrench R_j·ξ_j·SCALE of each residual body."""
    bodies = ["root", "lradius"]
    env = gym.make("RFCHumanoid-Explicit-v0", clip=CLIP, residual_bodies=bodies, start_frame=0,
                   residual_scale=SCALE).unwrapped
    env.reset(seed=0)
    high = env.action_space.high[env.num_joint_actions:].reshape(len(bodies), 9)
    residual = np.array([[0.1, 0.0, 0.0, 0.5, -0.2, 0.3, 0.0, 0.4, -0.1],
                         [0.0, 0.05, 0.0, -0.3, 0.6, 0.1, 0.2, 0.0, 0.3]]) * high
    action = np.concatenate([np.zeros(env.num_joint_actions), residual.ravel()])
    _, _, _, _, info = env.step(action)
    d, m = env.data, env.model
    for i, name in enumerate(bodies):
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        rot = d.xmat[bid].reshape(3, 3)
        # The body has moved by one substep since the reported wrench was applied: compare norms
        # exactly (rotations preserve them) and directions loosely.
        np.testing.assert_allclose(np.linalg.norm(info["residual_force"][i]), SCALE * np.linalg.norm(residual[i, 3:6]))
        np.testing.assert_allclose(np.linalg.norm(info["residual_torque"][i]), SCALE * np.linalg.norm(residual[i, 6:9]))
        np.testing.assert_allclose(info["residual_force"][i], rot @ residual[i, 3:6] * SCALE, atol=5.0)
        np.testing.assert_allclose(info["residual_point"][i], d.xpos[bid] + rot @ residual[i, 0:3], atol=0.05)
