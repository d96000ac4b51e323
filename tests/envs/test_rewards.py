"""Imitation reward checked against values computed by hand from the RFC supplement's formulas.

The state is set directly (``data.qpos``/``qvel`` + ``mj_forward``) and the env's reward is read
with ``_reward()`` at a chosen ``ref_index``; the expected values use the weights and sharpnesses
written out below from the paper (not read from ``rfc_gym.config``) and, where a perturbation moves
end effectors or the CoM in a way not obvious by hand, forward kinematics computed here with MuJoCo.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401  (registers the ids)

CLIP = "cartwheel"
END_EFFECTORS = ("lfoot", "rfoot", "lwrist", "rwrist", "head")
# RFC supplement: world (DeepMimic) and local (EgoPose) rewards, (weight, alpha) per term.
WORLD = {"pose": (0.3, 2.0), "vel": (0.1, 0.005), "ee": (0.5, 5.0), "com": (0.1, 100.0)}
LOCAL = {"pose": (0.5, 2.0), "ee": (0.3, 20.0), "root_pose": (0.1, 300.0), "root_vel": (0.1, 0.1)}
# A standing frame and a mid-cartwheel frame (non-trivial heading, tilt and velocity).
FRAMES = (0, 60)


@pytest.fixture(scope="module", autouse=True)
def _data(cmu_env):
    yield


@pytest.fixture(scope="module")
def envs():
    return {kind: gym.make("RFCHumanoid-Implicit-v0", clip=CLIP, reward=kind, start_frame=0).unwrapped
            for kind in ("world", "local")}


def _reward(env, qpos, qvel, frame):
    env.data.qpos[:] = qpos
    env.data.qvel[:] = qvel
    mujoco.mj_forward(env.model, env.data)
    env.ref_index = frame
    total, terms = env._reward()
    return float(total[0]), {k: float(v[0]) for k, v in terms.items()}


def _fk(model, qpos):
    """(end-effector world positions (5, 3), CoM (3,)) by MuJoCo forward kinematics."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in END_EFFECTORS]
    mass = model.body_mass
    return d.xpos[ids].copy(), (mass[:, None] * d.xipos).sum(axis=0) / mass.sum()


def _qadr(model, joint: str) -> int:
    return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)])


def _yaw_times(q: np.ndarray, yaw: float) -> np.ndarray:
    """(cos yaw/2, 0, 0, sin yaw/2) ⊗ q, written out (a world-z rotation applied to q)."""
    c, s = math.cos(yaw / 2), math.sin(yaw / 2)
    w, x, y, z = q
    return np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])


def _total(spec, terms):
    return sum(w * terms[k] for k, (w, _) in spec.items())


def test_config_matches_the_supplement():
    from rfc_gym.config import LOCAL_REWARD, WORLD_REWARD

    for spec, cfg in ((WORLD, WORLD_REWARD), (LOCAL, LOCAL_REWARD)):
        assert cfg.weights == {k: w for k, (w, _) in spec.items()}
        assert cfg.alphas == {k: a for k, (_, a) in spec.items()}
        assert math.isclose(sum(cfg.weights.values()), 1.0)


@pytest.mark.parametrize("kind", ["world", "local"])
@pytest.mark.parametrize("frame", FRAMES)
def test_reward_at_the_reference_is_one(envs, kind, frame):
    env = envs[kind]
    ref = env.reference
    total, terms = _reward(env, ref.qpos[frame], ref.qvel[frame], frame)
    spec = WORLD if kind == "world" else LOCAL
    assert set(terms) == set(spec)
    for k, v in terms.items():
        assert v == pytest.approx(1.0, abs=1e-9), k
    assert total == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("frame", FRAMES)
def test_root_shift_world_and_local(envs, frame):
    """Whole body 10 cm along x: world ee = exp(−5·5·0.01), com = exp(−100·0.01); local: all 1."""
    ref = envs["world"].reference
    qpos = ref.qpos[frame].copy()
    qpos[0] += 0.1
    total, terms = _reward(envs["world"], qpos, ref.qvel[frame], frame)
    exp_terms = {"pose": 1.0, "vel": 1.0, "ee": math.exp(-5 * 5 * 0.01), "com": math.exp(-100 * 0.01)}
    assert terms == pytest.approx(exp_terms, rel=1e-9)
    assert total == pytest.approx(_total(WORLD, exp_terms), rel=1e-9)

    total, terms = _reward(envs["local"], qpos, ref.qvel[frame], frame)
    assert terms == pytest.approx(dict.fromkeys(LOCAL, 1.0), rel=1e-9)
    assert total == pytest.approx(1.0, rel=1e-9)


def test_root_height_local(envs):
    """Root 5 cm up: local root_pose = exp(−300·0.05²), every other local term 1."""
    ref = envs["local"].reference
    qpos = ref.qpos[0].copy()
    qpos[2] += 0.05
    total, terms = _reward(envs["local"], qpos, ref.qvel[0], 0)
    exp_terms = {"pose": 1.0, "ee": 1.0, "root_pose": math.exp(-300 * 0.05**2), "root_vel": 1.0}
    assert terms == pytest.approx(exp_terms, rel=1e-9)
    assert total == pytest.approx(_total(LOCAL, exp_terms), rel=1e-9)


@pytest.mark.parametrize("frame", FRAMES)
def test_knee_and_shift(envs, frame):
    """Left knee +0.3 rad and root +10 cm along x."""
    ref = envs["world"].reference
    model = envs["world"].model
    qpos = ref.qpos[frame].copy()
    qpos[_qadr(model, "ltibia_rx")] += 0.3
    qpos[0] += 0.1
    ee_ref, com_ref = _fk(model, ref.qpos[frame])
    ee, com = _fk(model, qpos)
    shift = np.array([0.1, 0.0, 0.0])
    # FK sanity: only the left foot moves beyond the shift, and by a visible amount.
    np.testing.assert_allclose(ee[1:] - ee_ref[1:], np.tile(shift, (4, 1)), atol=1e-12)
    d_foot = ee[0] - ee_ref[0] - shift
    assert np.linalg.norm(d_foot) > 0.05

    total, terms = _reward(envs["world"], qpos, ref.qvel[frame], frame)
    exp_world = {
        "pose": math.exp(-2.0 * 0.3**2),
        "vel": 1.0,
        "ee": math.exp(-5.0 * ((ee - ee_ref) ** 2).sum()),
        "com": math.exp(-100.0 * ((com - com_ref) ** 2).sum()),
    }
    assert terms == pytest.approx(exp_world, rel=1e-9)
    assert total == pytest.approx(_total(WORLD, exp_world), rel=1e-9)

    # Local: the shift cancels (root-relative), the heading rotation keeps |Δ|, so only the foot.
    total, terms = _reward(envs["local"], qpos, ref.qvel[frame], frame)
    exp_local = {"pose": math.exp(-2.0 * 0.3**2), "ee": math.exp(-20.0 * (d_foot**2).sum()),
                 "root_pose": 1.0, "root_vel": 1.0}
    assert terms == pytest.approx(exp_local, rel=1e-9)
    assert total == pytest.approx(_total(LOCAL, exp_local), rel=1e-9)


def test_velocity_terms(envs):
    """World vel: one hinge +2 rad/s → exp(−0.005·4). Local root_vel: root linear +0.5 m/s (world
    x) and angular +1 rad/s about the root's z → exp(−(0.25 + 0.1·1))."""
    ref = envs["world"].reference
    model = envs["world"].model
    frame = 60
    qvel = ref.qvel[frame].copy()
    qvel[6 + 10] += 2.0
    total, terms = _reward(envs["world"], ref.qpos[frame], qvel, frame)
    exp_world = {"pose": 1.0, "vel": math.exp(-0.005 * 4.0), "ee": 1.0, "com": 1.0}
    assert terms == pytest.approx(exp_world, rel=1e-9)
    assert total == pytest.approx(_total(WORLD, exp_world), rel=1e-9)

    qvel = ref.qvel[frame].copy()
    qvel[0] += 0.5
    qvel[5] += 1.0
    total, terms = _reward(envs["local"], ref.qpos[frame], qvel, frame)
    exp_local = {"pose": 1.0, "ee": 1.0, "root_pose": 1.0, "root_vel": math.exp(-(0.25 + 0.1 * 1.0))}
    assert terms == pytest.approx(exp_local, rel=1e-9)
    assert total == pytest.approx(_total(LOCAL, exp_local), rel=1e-9)
    assert model.nv == ref.qvel.shape[1]


def test_yaw_turn(envs):
    """Whole body turned by ψ about the vertical through the root, velocities unchanged.

    Local: pose, ee (heading frame) unchanged → 1; root_pose = exp(−300 ψ²); root_vel: the world
    linear velocity seen from a heading turned by ψ differs by |R(ψ)u − u|² = 2(1 − cos ψ)|v_xy|²,
    the angular one (root frame) not at all. World: pose = exp(−2 ψ²) (the root's world rotation),
    ee/com from FK.
    """
    psi = 0.05
    ref = envs["world"].reference
    frame = int(np.argmax((ref.qvel[:-1, 0:2] ** 2).sum(axis=1)))  # the fastest horizontal motion
    model = envs["world"].model
    qpos = ref.qpos[frame].copy()
    qpos[3:7] = _yaw_times(qpos[3:7], psi)
    qvel = ref.qvel[frame]
    v_xy2 = float(qvel[0] ** 2 + qvel[1] ** 2)
    assert v_xy2 > 0.1  # the check of the velocity term is not vacuous

    total, terms = _reward(envs["local"], qpos, qvel, frame)
    exp_local = {"pose": 1.0, "ee": 1.0, "root_pose": math.exp(-300 * psi**2),
                 "root_vel": math.exp(-2 * (1 - math.cos(psi)) * v_xy2)}
    assert terms == pytest.approx(exp_local, rel=1e-9)
    assert total == pytest.approx(_total(LOCAL, exp_local), rel=1e-9)

    ee_ref, com_ref = _fk(model, ref.qpos[frame])
    ee, com = _fk(model, qpos)
    total, terms = _reward(envs["world"], qpos, qvel, frame)
    exp_world = {"pose": math.exp(-2 * psi**2), "vel": 1.0, "ee": math.exp(-5.0 * ((ee - ee_ref) ** 2).sum()),
                 "com": math.exp(-100.0 * ((com - com_ref) ** 2).sum())}
    assert terms == pytest.approx(exp_world, rel=1e-9)
    assert total == pytest.approx(_total(WORLD, exp_world), rel=1e-9)


@pytest.mark.parametrize("kind", ["world", "local"])
def test_step_info_terms_sum_to_reward(kind):
    env = gym.make("RFCHumanoid-Explicit-v0", clip=CLIP, reward=kind, residual_bodies=["root"])
    env.reset(seed=3)
    spec = WORLD if kind == "world" else LOCAL
    rng = np.random.default_rng(0)
    for _ in range(3):
        _, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, env.action_space.shape))
        parts = {k: info[f"reward_{k}"] for k in spec}
        assert all(0.0 <= v <= 1.0 for v in parts.values())
        assert r == pytest.approx(_total(spec, parts), rel=1e-12)
        if term or trunc:
            break


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix."""
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def test_forward_tilt_uses_the_heading_not_the_root_frame(envs):
    """Whole body pitched forward by θ about the root (axis horizontal, perpendicular to the
    heading), world velocities unchanged. The heading is unchanged, so in the heading frame the
    root's linear velocity is identical and the error comes from the ee offsets and the angular
    velocity only (a root-frame implementation would see the linear velocity turn by θ).

    Local: ee = exp(−20 Σ|G·d_e − d_e|²) with d_e = ee − root; root_pose = exp(−300 θ²);
    root_vel = exp(−0.1 |G·ω_w − ω_w|²) with ω_w the world angular velocity.
    """
    theta = 0.1
    ref = envs["local"].reference
    model = envs["local"].model
    frame = int(np.argmax((ref.qvel[:-1, 0:3] ** 2).sum(axis=1)))
    qpos, qvel = ref.qpos[frame].copy(), ref.qvel[frame]
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    root_rot = d.xmat[1].reshape(3, 3)
    x_h = np.array([root_rot[0, 0], root_rot[1, 0], 0.0])
    axis = np.cross(np.array([0.0, 0.0, 1.0]), x_h)
    g = _axis_angle_matrix(axis, theta)
    # q' = g ⊗ q: compose as matrices and convert with MuJoCo.
    new_quat = np.zeros(4)
    mujoco.mju_mat2Quat(new_quat, (g @ root_rot).ravel())
    qpos[3:7] = new_quat
    ee_ref, _ = _fk(model, ref.qpos[frame])
    offsets = ee_ref - qpos[0:3]
    omega_w = root_rot @ qvel[3:6]
    assert (qvel[0:3] ** 2).sum() > 0.5  # a root-frame linear velocity error would be visible

    total, terms = _reward(envs["local"], qpos, qvel, frame)
    exp_local = {
        "pose": 1.0,
        "ee": math.exp(-20.0 * ((offsets @ g.T - offsets) ** 2).sum()),
        "root_pose": math.exp(-300 * theta**2),
        "root_vel": math.exp(-0.1 * ((g @ omega_w - omega_w) ** 2).sum()),
    }
    assert terms == pytest.approx(exp_local, rel=1e-9)
    assert total == pytest.approx(_total(LOCAL, exp_local), rel=1e-9)

    ee, com = _fk(model, qpos)
    _, com_ref = _fk(model, ref.qpos[frame])
    np.testing.assert_allclose(ee - qpos[0:3], offsets @ g.T, atol=1e-9)  # FK agrees with G
    total, terms = _reward(envs["world"], qpos, qvel, frame)
    exp_world = {"pose": math.exp(-2 * theta**2), "vel": 1.0, "ee": math.exp(-5.0 * ((ee - ee_ref) ** 2).sum()),
                 "com": math.exp(-100.0 * ((com - com_ref) ** 2).sum())}
    assert terms == pytest.approx(exp_world, rel=1e-9)
    assert total == pytest.approx(_total(WORLD, exp_world), rel=1e-9)
