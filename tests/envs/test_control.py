"""Stable PD against an independent dense solve of (M + Kd·Δt) q̈ = −c − Kp(q + q̇Δt − u) − Kd q̇."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401


def test_stable_pd_matches_dense_solve():
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", controller="stable_pd").unwrapped
    env.reset(seed=1)
    m, d, spd = env.model, env.data, env.sim.stable_pd
    d.qvel[:] = np.random.default_rng(0).normal(0.0, 0.5, m.nv)
    mujoco.mj_step1(m, d)
    target = np.random.default_rng(1).uniform(-0.3, 0.3, env.sim.nj)
    tau = spd.torque(d, target)

    dt = m.opt.timestep
    kp = np.r_[np.zeros(6), env.sim.kp]
    kd = np.r_[np.zeros(6), env.sim.kd]
    dense = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, dense)
    err = np.r_[np.zeros(6), d.qpos[7:] + d.qvel[6:] * dt - target]
    qacc = np.linalg.solve(dense + np.diag(kd * dt), -d.qfrc_bias - kp * err - kd * d.qvel)
    expected = -kp[6:] * err[6:] - kd[6:] * (d.qvel[6:] + qacc[6:] * dt)
    limit = env.sim.torque_limit
    np.testing.assert_allclose(tau, np.clip(expected, -limit, limit), atol=1e-9)
    assert (np.abs(expected) > limit).any() and (np.abs(expected) < limit).any()  # both regimes hit

    # The factorisation handed to mj_step2 is that of M itself, not of M + Kd·Δt.
    x = np.zeros((1, m.nv))
    y = np.ones((1, m.nv))
    mujoco.mj_solveM(m, d, x, y)
    np.testing.assert_allclose(x[0], np.linalg.solve(dense, y[0]), rtol=1e-9, atol=1e-12)


def test_native_position_actuator_force_is_pd():
    """Native controller: actuator force = clip(kp (u − q) − kd q̇) per hinge, from MuJoCo."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", controller="native", target_mode="range").unwrapped
    env.reset(seed=2)
    m, d = env.model, env.data
    action = np.random.default_rng(3).uniform(-1, 1, env.action_space.shape)
    env.sim.apply_action(action, None)
    mujoco.mj_forward(m, d)
    u = env.sim.target
    expected = env.sim.kp * (u - d.qpos[7:]) - env.sim.kd * d.qvel[6:]
    limit = env.sim.torque_limit
    np.testing.assert_allclose(d.actuator_force[: env.sim.nj], np.clip(expected, -limit, limit), atol=1e-9)
    # The range mapping: action −1 → lower limit, +1 → upper limit.
    rng = np.array([h.range for h in env.sim.humanoid.hinges])
    np.testing.assert_allclose(u, rng[:, 0] + (action + 1) / 2 * (rng[:, 1] - rng[:, 0]), atol=1e-12)


def test_kd_ratio_kwarg_sets_the_damping():
    """kd_ratio=0.1 (the original code's): a hinge moving at q̇ with its target on q feels −0.1·kp·q̇,
    in the single env and in every copy of the fast vector env; kp is unchanged."""
    from rfc_gym.envs.vector import RFCHumanoidVectorEnv

    base = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel").unwrapped
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", kd_ratio=0.1).unwrapped
    np.testing.assert_allclose(env.sim.kp, base.sim.kp)
    m, d = env.model, env.data
    env.reset(seed=0, options={"start_frame": 0})
    nj = env.sim.nj
    d.ctrl[:nj] = d.qpos[7:]  # no position error: the servo's force is its damping alone
    d.qvel[:] = 0.0
    d.qvel[6:] = 0.3
    mujoco.mj_forward(m, d)
    kp = m.actuator_gainprm[:nj, 0]
    np.testing.assert_allclose(d.actuator_force[:nj], -0.1 * kp * 0.3, rtol=1e-9)
    venv = RFCHumanoidVectorEnv(2, num_threads=1, residual="none", clip="cartwheel", kd_ratio=0.1)
    for sim in venv.sims:
        np.testing.assert_allclose(sim.model.actuator_biasprm[:nj, 2], -0.1 * kp)
    venv.close()


@pytest.mark.parametrize("mode", ["reference", "neutral"])
def test_target_modes(mode):
    """reference: u = next reference angle + 0.5·a; neutral (the paper's): u = rest pose (0) + 0.5·a."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", target_mode=mode, start_frame=3).unwrapped
    env.reset(seed=0)
    a = np.random.default_rng(4).uniform(-1, 1, env.action_space.shape)
    ref_next = env.reference.qpos[4, 7:]
    env.sim.apply_action(a, ref_next)
    expected = (ref_next if mode == "reference" else 0.0) + 0.5 * a
    np.testing.assert_allclose(env.sim.target, expected, atol=1e-12)
