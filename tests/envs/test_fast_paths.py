"""The fused per-step code (``ImitationReward``, ``write_observation``) against the readable
batched formulas (``imitation_reward``, the observation written out) on perturbed, moving states."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import rfc_gym  # noqa: F401
from rfc_gym.envs.rewards import imitation_reward
from rfc_gym.math3d import heading_quat, quat_conj, quat_mul, quat_rotate, quat_rotate_inv


def _expected_observation(qpos, qvel, phase, frame):
    """The observation layout of rfc_gym.envs.observations, from math3d directly."""
    q = qpos[3:7]
    h = heading_quat(q)
    if frame == "heading":
        lin = quat_rotate_inv(h, qvel[0:3])
        ang = quat_rotate_inv(h, quat_rotate(q, qvel[3:6]))
    else:
        lin = quat_rotate_inv(q, qvel[0:3])
        ang = qvel[3:6]
    parts = [[qpos[2]], quat_mul(quat_conj(h), q), qpos[7:], lin, ang, qvel[6:], [phase]]
    return np.concatenate(parts).astype(np.float32)


def _random_states(env, rng, n=8):
    """Reference frames with noise on every coordinate (so no term is trivially 1)."""
    ref = env.reference
    for _ in range(n):
        i = int(rng.integers(0, ref.num_frames - 1))
        qpos = ref.qpos[i].copy()
        qpos[:3] += rng.normal(0, 0.05, 3)
        qpos[3:7] += rng.normal(0, 0.1, 4)
        qpos[3:7] /= np.linalg.norm(qpos[3:7])
        qpos[7:] += rng.normal(0, 0.2, qpos.shape[0] - 7)
        qvel = ref.qvel[i] + rng.normal(0, 0.5, ref.qvel.shape[1])
        yield i, qpos, qvel


@pytest.mark.parametrize("kind", ["world", "local"])
@pytest.mark.parametrize("obs_frame", ["heading", "root"])
def test_fused_reward_and_observation_equal_readable_formulas(kind, obs_frame):
    env = gym.make("RFCHumanoid-Explicit-v0", clip="cartwheel", reward=kind, obs_frame=obs_frame).unwrapped
    env.reset(seed=0)
    sim, ref = env.sim, env.reference
    rng = np.random.default_rng(7)
    for i, qpos, qvel in _random_states(env, rng):
        sim.data.qpos[:] = qpos
        sim.data.qvel[:] = qvel
        mujoco.mj_kinematics(sim.model, sim.data)
        mujoco.mj_comPos(sim.model, sim.data)
        env.ref_index = i
        fast_total, fast_terms = env._reward()

        d = sim.data
        sim_feats = {
            "body_quat": d.xquat[sim.body_ids][None], "qvel": d.qvel[None].copy(),
            "ee_pos": d.xpos[sim.ee_ids][None], "com": d.subtree_com[sim.body_ids[0]][None],
            "root_pos": d.qpos[None, 0:3].copy(), "root_quat": d.qpos[None, 3:7].copy(),
        }
        ref_feats = {
            "body_quat": ref.body_quat[i : i + 1], "qvel": ref.qvel[i : i + 1], "ee_pos": ref.ee_pos[i : i + 1],
            "com": ref.com[i : i + 1], "root_pos": ref.qpos[i : i + 1, 0:3], "root_quat": ref.qpos[i : i + 1, 3:7],
        }
        total, terms = imitation_reward(kind, env.reward_spec, sim_feats, ref_feats, sim.parent_index)
        assert 0.0 < total[0] < 1.0
        np.testing.assert_allclose(fast_total, total, rtol=0, atol=1e-12)
        for k in terms:
            np.testing.assert_allclose(fast_terms[k], terms[k], rtol=0, atol=1e-12)

        expected_obs = _expected_observation(d.qpos.copy(), d.qvel.copy(), i / (ref.num_frames - 1), obs_frame)
        np.testing.assert_allclose(env._observation(), expected_obs, rtol=1e-6, atol=1e-6)


def test_batched_contact_decoding_equals_mj_contact_force():
    """The all-at-once pyramid decoding against one ``mj_contactForce`` per contact."""
    from rfc_gym.envs.contacts import all_pyramidal_condim3, contact_forces_world

    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel", start_frame=0).unwrapped
    env.reset(seed=0)
    m, d = env.model, env.data
    assert all_pyramidal_condim3(m)  # the humanoid takes the batched path
    seen = 0
    for _ in range(10):
        env.step(np.zeros(env.action_space.shape))
        pos, total, normal = contact_forces_world(m, d)
        buf = np.zeros(6)
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, buf)
            frame = d.contact.frame[i].reshape(3, 3)
            np.testing.assert_allclose(total[i], frame.T @ buf[:3], atol=1e-9)
            np.testing.assert_allclose(normal[i], frame[0] * buf[0], atol=1e-9)
            np.testing.assert_allclose(pos[i], d.contact.pos[i])
        seen += d.ncon
    assert seen > 0
