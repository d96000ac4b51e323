"""Extended motion synthesis wrapper (KinematicPolicyTargets), set_reference and
reference_from_qpos. A tiny CVAE (p=4, f=5, z=8) is trained once for the module on cartwheel."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

torch.set_num_threads(1)  # the test machine is shared

P, F, Z = 4, 5, 8
NQ = 59  # skeleton 08: free root (7) + 52 hinges
NH = NQ - 7


@pytest.fixture(scope="module")
def cvae_dir(tmp_path_factory, cmu_env):
    from rfc_gym.kinematic.train import train_cvae

    out = tmp_path_factory.mktemp("tiny_cvae")
    train_cvae(
        ["cartwheel"], out, epochs=2, windows_per_epoch=64, batch_size=32, p=P, f=F, z_dim=Z,
        hidden_size=16, mlp_sizes=(16,), progress=False, checkpoint_every=2, heldout_fraction=0.0,
    )
    return out


@pytest.fixture(scope="module")
def cvae(cvae_dir):
    from rfc_gym.kinematic.train import load_cvae

    return load_cvae(cvae_dir)


def _make(cvae, **kw):
    from rfc_gym.wrappers.kinematic_targets import make_synthesis_env

    return make_synthesis_env(cvae, **kw)


def _quat_mat(q):
    """Independent unit quaternion (w, x, y, z) → rotation matrix."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _yaw(q):
    r = _quat_mat(q)
    return math.atan2(r[1, 0], r[0, 0])


def _zero(env):
    return np.zeros(env.action_space.shape, dtype=np.float32)


# ------------------------------------------------------------------------------ layout
def test_observation_layout_space_and_blocks(cvae):
    env = _make(cvae, clip="cartwheel", seed=0, termination_margin=100.0)
    s = env.observation_structure
    n_x = 1 + 4 + NH + 3 + 3 + NH  # the env's observation without phase
    d = 13 + 2 * NH
    assert s == {"x": slice(0, n_x), "x_hat": slice(n_x, n_x + d), "x_hat_root": slice(n_x + d, n_x + d + 3),
                 "z": slice(n_x + d + 3, n_x + d + 3 + Z)}
    assert env.observation_space.shape == (n_x + d + 3 + Z,)
    assert env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=1)
    assert info["cvae_z_resampled"] is True
    rng = np.random.default_rng(0)
    base = env.unwrapped
    for t in range(2 * F + 1):
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)
        q = base.data.qpos
        # x: the simulated humanoid
        assert obs[s["x"]][0] == pytest.approx(q[2], abs=1e-6)
        np.testing.assert_allclose(obs[s["x"]][5 : 5 + NH], q[7:], atol=1e-6)
        # x_hat: the next window frame (the one the next step is rewarded against)
        tgt = base.reference.qpos[base.ref_index + 1]
        xh = obs[s["x_hat"]]
        assert xh[0] == pytest.approx(tgt[2], abs=1e-6)
        np.testing.assert_allclose(xh[7 : 7 + NH], tgt[7:], atol=1e-6)
        # x_hat_root: target root offset in the simulated heading frame, and yaw difference
        yaw = _yaw(q[3:7])
        d_world = tgt[:2] - q[:2]
        expect = [math.cos(yaw) * d_world[0] + math.sin(yaw) * d_world[1],
                  -math.sin(yaw) * d_world[0] + math.cos(yaw) * d_world[1]]
        np.testing.assert_allclose(obs[s["x_hat_root"]][:2], expect, atol=1e-5)
        dyaw = (_yaw(tgt[3:7]) - yaw + math.pi) % (2 * math.pi) - math.pi
        assert obs[s["x_hat_root"]][2] == pytest.approx(dyaw, abs=1e-5)
        np.testing.assert_allclose(obs[s["z"]], env.z, atol=1e-7)
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32))


def test_reward_is_local_and_regularizer_stacks(cvae):
    from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

    plain = _make(cvae, clip="cartwheel", reward="world")  # switched to local by the wrapper
    assert plain.unwrapped.reward_kind == "local"
    reg = ResidualRegularizer(_make(cvae, clip="cartwheel"), w_reg=0.1, k_r=1.0)
    plain.reset(seed=3)
    reg.reset(seed=3)
    a = np.zeros(plain.action_space.shape, dtype=np.float32)
    a[-6:] = [0.5, -0.2, 0.1, 0.0, 0.3, -0.4]
    _, r0, *_, info0 = plain.step(a)
    _, r1, *_, info1 = reg.step(a)
    assert {"reward_pose", "reward_ee", "reward_root_pose", "reward_root_vel"} <= set(info0)
    # r_reg scores the wrench in the paper's units, N / 100: action × residual_scale / 100 (= 1).
    unit = reg.unwrapped.residual_scale / 100.0
    assert r1 - r0 == pytest.approx(0.1 * math.exp(-unit**2 * (0.25 + 0.04 + 0.01 + 0.09 + 0.16)), abs=1e-6)


# ------------------------------------------------------------------------------ z schedule
def test_z_changes_exactly_every_f_steps(cvae):
    env = _make(cvae, clip="cartwheel", termination_margin=100.0)  # no fall termination
    zs = env.observation_structure["z"]
    obs, _ = env.reset(seed=5)
    prev = obs[zs].copy()
    for t in range(1, 4 * F + 2):
        obs, _, term, trunc, info = env.step(_zero(env))
        assert not term and not trunc
        changed = not np.array_equal(obs[zs], prev)
        assert changed == (t % F == 0), t
        assert info["cvae_z_resampled"] == (t % F == 0)
        assert info["cvae_window_step"] == t % F
        prev = obs[zs].copy()


def test_same_seed_same_samples(cvae):
    def run(seed, n=2 * F + 2):
        env = _make(cvae, clip="cartwheel", termination_margin=100.0)
        rng = np.random.default_rng(42)
        out = [env.reset(seed=seed)[0]]
        for _ in range(n):
            out.append(env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))[0])
        return env, np.stack(out)

    env_a, a = run(7)
    _, b = run(7)
    _, c = run(8)
    np.testing.assert_array_equal(a, b)
    zs = env_a.observation_structure["z"]
    assert not np.allclose(a[0, zs], c[0, zs])
    # Reseeding the same env reproduces its first observation (codes included).
    np.testing.assert_array_equal(env_a.reset(seed=7)[0], a[0])


# ------------------------------------------------------------------------------ the window
def test_reference_is_decoded_from_the_simulated_past(cvae):
    from rfc_gym.kinematic.state import continuation_to_qpos, qpos_qvel_to_states, states_to_qvel

    env = _make(cvae, clip="cartwheel", termination_margin=100.0, start_frame=10)
    base, zs = env.unwrapped, env.observation_structure["z"]
    clip = env.clip_reference
    obs, _ = env.reset(seed=11)
    sim_q, sim_v = [base.data.qpos.copy()], [base.data.qvel.copy()]

    def decoded(past_q, past_v, z):
        past_x = qpos_qvel_to_states(past_q, past_v)
        with torch.no_grad():
            fut = cvae.decode(torch.as_tensor(past_x[None], dtype=torch.float32),
                              torch.as_tensor(z[None], dtype=torch.float32))[0].double().numpy()
        q = continuation_to_qpos(past_q[-1], past_x[-1], fut, 1.0 / 30.0)
        return q, states_to_qvel(fut, q)

    # First window: clip frames 7, 8, 9 then the humanoid's reset state.
    q, v = decoded(np.vstack([clip.qpos[7:10], sim_q[0]]), np.vstack([clip.qvel[7:10], sim_v[0]]), obs[zs])
    ref = base.reference
    assert ref.num_frames == F + 2
    np.testing.assert_allclose(ref.qpos[0], sim_q[0])
    np.testing.assert_allclose(ref.qpos[1 : F + 1], q, atol=1e-5)
    np.testing.assert_allclose(ref.qvel[1 : F + 1], v, atol=1e-5)

    rng = np.random.default_rng(1)
    for _ in range(F):
        first = base.reference
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        sim_q.append(base.data.qpos.copy())
        sim_v.append(base.data.qvel.copy())
    # Second window: decoded from the last P SIMULATED frames with the observed z.
    q, v = decoded(np.stack(sim_q[-P:]), np.stack(sim_v[-P:]), obs[zs])
    ref = base.reference
    assert base.ref_index == 0
    np.testing.assert_allclose(ref.qpos[0], first.qpos[F])  # the target of the current time
    np.testing.assert_allclose(ref.qpos[1 : F + 1], q, atol=1e-5)
    np.testing.assert_allclose(ref.qpos[F + 1], q[-1], atol=1e-5)
    # ... and it is not the mocap clip's continuation (frames 16..20 after 5 steps from 10).
    assert np.abs(ref.qpos[1 : F + 1, 7:] - clip.qpos[16 : 16 + F, 7:]).max() > 1e-2
    # The FK features match MuJoCo's own forward kinematics of the window's qpos.
    data = mujoco.MjData(base.model)
    for i in (1, F):
        data.qpos[:] = ref.qpos[i]
        mujoco.mj_kinematics(base.model, data)
        mujoco.mj_comPos(base.model, data)
        np.testing.assert_allclose(ref.body_pos[i], data.xpos[1:], atol=1e-9)
        np.testing.assert_allclose(ref.com[i], data.subtree_com[1], atol=1e-9)


# ------------------------------------------------------------------------------ episodes
def test_episode_runs_past_the_clip_and_truncates_at_horizon(cvae, references):
    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv
    from rfc_gym.wrappers.kinematic_targets import KinematicPolicyTargets

    full = references["cartwheel"]
    short = dataclasses.replace(full, **{k: getattr(full, k)[:12] for k in
                                         ("qpos", "qvel", "body_pos", "body_quat", "ee_pos", "com")})
    inner = RFCHumanoidEnv(reference=short, residual="implicit", reward="local", start_frame=0,
                           termination_margin=100.0, obs_include_phase=False)
    inner.model.opt.gravity[:] = 0.0
    env = KinematicPolicyTargets(inner, cvae, horizon=30)
    env.reset(seed=0)
    for t in range(1, 31):
        _, _, term, trunc, info = env.step(_zero(env))
        assert not term and not info["unstable"]
        assert trunc == (t == 30), t  # the 12-frame clip would have truncated at step 11


def test_fall_termination_uses_the_window(cvae):
    env = _make(cvae, clip="cartwheel", horizon=300)
    base = env.unwrapped
    env.reset(seed=2)
    for _ in range(300):
        threshold = base.reference.qpos[:, 2].min() - base.termination_margin
        _, _, term, trunc, info = env.step(_zero(env))
        fell = base.data.qpos[2] < threshold
        assert term == (fell or info["unstable"])
        if term or trunc:
            break
    assert term, "zero actions should make the humanoid fall"


# ------------------------------------------------------------------------------ pieces
def test_set_reference_keeps_the_simulation_state(references, cmu_env):
    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv

    env = RFCHumanoidEnv(clip="cartwheel", start_frame=3)
    env.reset(seed=0)
    q, v = env.data.qpos.copy(), env.data.qvel.copy()
    other = references["jump_kick"]
    env.set_reference(other, 5)
    np.testing.assert_array_equal(env.data.qpos, q)
    np.testing.assert_array_equal(env.data.qvel, v)
    assert env.reference is other and env.ref_index == 5
    assert env._min_root_z == pytest.approx(other.qpos[:, 2].min() - env.termination_margin)
    env.step(np.zeros(env.action_space.shape))
    assert env.ref_index == 6
    with pytest.raises(ValueError, match="index must be in"):
        env.set_reference(other, other.num_frames - 1)
    bad = dataclasses.replace(other, qpos=other.qpos[:, :20])
    with pytest.raises(ValueError, match="skeleton"):
        env.set_reference(bad)


def test_registered_id_and_model_mismatch(cvae, cvae_dir):
    import rfc_gym.wrappers.kinematic_targets as kt
    from rfc_gym.kinematic.model import CVAE, CVAEConfig

    env = gym.make("RFCHumanoidSynthesis-Implicit-v0", cvae_model=str(cvae_dir), clip="jump_kick")
    assert env.unwrapped.residual_mode == "implicit"
    assert env.observation_space.shape == (115 + 117 + 3 + Z,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    wrong = CVAE(CVAEConfig(state_dim=15, past_frames=P, future_frames=F, z_dim=Z, hidden_size=8, mlp_sizes=(8,)))
    with pytest.raises(ValueError, match="state"):
        kt.make_synthesis_env(wrong, clip="cartwheel")
