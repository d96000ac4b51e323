"""Inverse dynamics of the references (rfc_gym.mocap.inverse_dynamics) and the feedforward PD
targets built from it (rfc_gym.envs.control.feedforward_targets, env kwarg ``feedforward``)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401  (registers the env ids)
from rfc_gym.envs.control import feedforward_targets
from rfc_gym.mocap.inverse_dynamics import nnls, reference_inverse_dynamics


def test_nnls_meets_its_optimality_conditions():
    """KKT of min ‖Ax − b‖, x ≥ 0: x ≥ 0, the gradient Aᵀ(b − Ax) is ≈ 0 where x > 0 and ≤ 0 where
    x = 0; and an exactly representable b with a non-negative solution is recovered."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 12))
    b = rng.normal(size=6)
    x = nnls(A, b)
    w = A.T @ (b - A @ x)
    assert (x >= 0).all()
    assert np.all(np.abs(w[x > 0]) < 1e-8) and np.all(w[x == 0] < 1e-8)
    x_true = np.zeros(12)
    x_true[[1, 4, 7]] = [0.5, 2.0, 1.0]
    assert np.linalg.norm(A @ nnls(A, A @ x_true) - A @ x_true) < 1e-9


def test_the_floor_holds_a_standing_frame(references, humanoid08):
    """Cartwheel frame 0, standing on both soles: the floor carries the weight (its vertical force
    within 5 % of m·g) and no residual is needed on the root."""
    r = reference_inverse_dynamics(references["cartwheel"], humanoid08)
    assert abs(r.contact_force[0, 2] - r.weight) < 0.05 * r.weight
    assert np.linalg.norm(r.root_force[0]) < 1e-6 * r.weight
    assert r.weight == pytest.approx(mujoco.mj_getTotalmass(humanoid08.model) * 9.81)


def test_a_hand_just_above_the_floor_is_a_contact(references, humanoid08):
    """Cartwheel frame 40: the left hand's capsule is 6 mm above the floor (MuJoCo's own geom
    distance), inside the 1 cm contact margin, and carries the inverted body. MuJoCo's midphase
    would skip it (its bounding boxes do not grow with a margin set after compiling; the hand's
    body has two geoms), leaving ~470 N on the root; the floor must supply the body's support."""
    ref = references["cartwheel"]
    m = humanoid08.model
    d = mujoco.MjData(m)
    d.qpos[:] = ref.qpos[40]
    mujoco.mj_forward(m, d)
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "lhand_geom")
    assert 0.0 < mujoco.mj_geomDistance(m, d, 0, hand, 0.1, None) < 0.01
    r = reference_inverse_dynamics(ref, humanoid08)
    assert r.contact_force[40, 2] > 0.7 * r.weight
    assert np.linalg.norm(r.root_force[40]) < 0.1 * r.weight


def test_cheap_root_torque_leaves_the_linear_momentum_to_the_floor(references, humanoid08):
    """torque_cost moves the root's share between force and torque, never the total: the floor's
    force plus the root force is the same at any cost (m·a_com − m·g, which no split changes).
    At a small cost the cartwheel's frames on a hand or foot need (almost) no root force, and the
    backflip's flight frames, with nothing to push on, need the same root force at any cost."""
    for clip in ("cartwheel", "backflip"):
        equal = reference_inverse_dynamics(references[clip], humanoid08)
        cheap = reference_inverse_dynamics(references[clip], humanoid08, torque_cost=0.01)
        w = equal.weight
        np.testing.assert_allclose(cheap.root_force + cheap.contact_force,
                                   equal.root_force + equal.contact_force, atol=1e-6 * w)
        if clip == "cartwheel":  # always on a hand or a foot
            on_floor = cheap.contact_force[:, 2] > 0.2 * w
            assert on_floor.all()
            # (frame 34 asks more sideways push of the hand than its friction pyramid gives: 70 N stay)
            cheap_f = np.linalg.norm(cheap.root_force, axis=1)
            assert (cheap_f < 0.01 * w).mean() > 0.95
            assert cheap_f.mean() < 0.1 * np.linalg.norm(equal.root_force, axis=1).mean()
        else:
            airborne = np.linalg.norm(equal.contact_force, axis=1) == 0.0
            assert airborne.sum() > 5
            np.testing.assert_allclose(cheap.root_force[airborne], equal.root_force[airborne], atol=1e-9 * w)
    with pytest.raises(ValueError, match="torque_cost"):
        reference_inverse_dynamics(references["cartwheel"], humanoid08, torque_cost=0.0)


def test_the_forces_reproduce_the_reference_acceleration_in_flight(references, humanoid08):
    """In the backflip's flight frames (no floor contact) forward dynamics, driven by the returned
    root wrench (applied in the world frame at the root's centre of mass) and hinge torques,
    gives back the acceleration the inverse dynamics was asked for."""
    ref = references["backflip"]
    r = reference_inverse_dynamics(ref, humanoid08)
    flight = np.flatnonzero(np.linalg.norm(r.contact_force, axis=1) == 0)
    assert flight.size >= 10  # the flip's airborne frames
    m = humanoid08.model
    d = mujoco.MjData(m)
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "root")
    qacc = np.gradient(ref.qvel, 1.0 / ref.fps, axis=0)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    try:
        for t in flight:
            d.qpos[:], d.qvel[:] = ref.qpos[t], ref.qvel[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            arm = d.xipos[root] - d.xpos[root]  # a force at the CoM also turns the body about the joint
            d.xfrc_applied[root, :3] = r.root_force[t]
            d.xfrc_applied[root, 3:] = r.root_torque[t] - np.cross(arm, r.root_force[t])
            d.qfrc_applied[:] = 0.0
            d.qfrc_applied[6:] = r.hinge_torque[t]
            mujoco.mj_forward(m, d)
            assert np.allclose(d.qacc, qacc[t], atol=1e-6 * max(1.0, np.abs(qacc[t]).max())), t
    finally:
        m.opt.disableflags = 0
        d.xfrc_applied[:] = 0.0


def _one_hinge_model(kp: float, kd: float) -> mujoco.MjModel:
    """A heavy rod on a hinge (no gravity), driven by a position servo like the humanoid's."""
    return mujoco.MjModel.from_xml_string(f"""
<mujoco><option timestep="{1 / 450}" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody><body><joint name="j" type="hinge" axis="0 0 1" armature="0.01"/>
    <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.04" mass="20"/></body></worldbody>
  <actuator><position joint="j" kp="{kp}" kv="{kd}"/></actuator></mujoco>""")


def _track(model, targets, q0, v0, frame_skip=15):
    d = mujoco.MjData(model)
    d.qpos[0], d.qvel[0] = q0, v0
    out = [d.qpos[0]]
    for u in targets[1:]:
        d.ctrl[0] = u
        mujoco.mj_step(model, d, frame_skip)
        out.append(d.qpos[0])
    return np.array(out)


def test_feedforward_targets_make_a_servo_follow_an_accelerating_swing():
    """A rod swung with constant angular acceleration α = 6 rad/s² from 2 rad/s needs the torque
    I·α (I: MuJoCo's inertia about the hinge, 1.16 kg·m²). Driven at the next frame's angle, the
    kd = 0.1 kp servo drags it far behind (measured 0.64 rad after a second); the feedforward
    targets without the torque term cancel the drag only (0.032 rad); with it the rod stays within
    0.015 rad (measured 0.009)."""
    kp, kd, dt = 200.0, 20.0, 1 / 30
    m = _one_hinge_model(kp, kd)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    full = np.zeros((1, 1))
    mujoco.mj_fullM(m, d, full)
    inertia = float(full[0, 0])  # rod about the hinge + armature
    alpha, v0 = 6.0, 2.0
    t = np.arange(31) * dt
    q = v0 * t + 0.5 * alpha * t**2

    def error(targets):
        return np.abs(_track(m, targets, q[0], v0) - q).max()

    def ff(torque):
        return feedforward_targets(q[:, None], np.full((q.size, 1), torque), np.array([kp]), np.array([kd]), dt)[:, 0]

    with_torque = error(ff(inertia * alpha))
    assert error(q) > 0.3
    assert with_torque < 0.015
    assert error(ff(0.0)) > 2 * with_torque


def test_feedforward_targets_refuse_bad_input():
    q = np.zeros((5, 2))
    with pytest.raises(ValueError, match="both be"):
        feedforward_targets(q, np.zeros((4, 2)), np.ones(2), np.ones(2), 0.1)
    with pytest.raises(ValueError, match="kp > 0"):
        feedforward_targets(q, q, np.zeros(2), np.ones(2), 0.1)


def _zero_action_root_relative_error(feedforward: bool, frames: int = 10) -> float:
    """Mean root-relative body error (m) at ``frames`` of the cartwheel, zero action from frame 0."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", kd_ratio=0.1, start_frame=0, feedforward=feedforward)
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(frames):
        _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        assert not (terminated or truncated)
    x = u.sim.data.xpos[u.sim.body_ids]
    xr = u.reference.body_pos[frames]
    env.close()
    return float(np.linalg.norm((x - x[0]) - (xr - xr[0]), axis=1).mean())


def test_feedforward_zero_action_follows_the_cartwheel_more_closely(cmu_env):
    """Open loop from frame 0 (no policy, no residual), a third of a second in: the feedforward
    targets keep the bodies within 25 mm of the reference's (root-relative), the plain next-frame
    targets drift more than twice as far (measured: 13 mm against 42 mm)."""
    with_ff = _zero_action_root_relative_error(True)
    plain = _zero_action_root_relative_error(False)
    assert with_ff < 0.025
    assert plain > 2 * with_ff


def test_feedforward_kwarg_is_checked(cmu_env):
    with pytest.raises(ValueError, match="target_mode='reference'"):
        gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", feedforward=True, target_mode="range")
    with pytest.raises(ValueError, match="feedforward must be True, False or None"):
        gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", feedforward="yes")


def test_the_fast_vector_env_uses_the_feedforward_targets(cmu_env):
    """The fast vector env steps its humanoids with the same targets as the single env: the same
    start and actions give the same states."""
    from rfc_gym.envs.vector import RFCHumanoidVectorEnv

    kwargs = dict(clip="cartwheel", kd_ratio=0.1, start_frame=0, feedforward=True)
    single = gym.make("RFCHumanoid-Implicit-v0", **kwargs)
    vec = RFCHumanoidVectorEnv(2, num_threads=1, residual="implicit", **kwargs)
    single.reset(seed=3)
    vec.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-0.3, 0.3, single.action_space.shape).astype(np.float32)
        obs, *_ = single.step(a)
        vobs, *_ = vec.step(np.stack([a, a]))
    np.testing.assert_array_equal(vobs[0], obs)
    vec.close()
    single.close()
