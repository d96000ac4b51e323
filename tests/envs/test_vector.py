"""The vector env against N independent single envs, and its SB3 adapter.

The reference for every check is N separate ``gym.make(id, ...)`` single envs reset with seeds
``seed + i`` and stepped with the same actions, run through Gymnasium's documented autoreset rules
by hand (NEXT_STEP: the step after an end returns the reset observation, reward 0, not done); the
vector env must reproduce them bit for bit (it runs the same per-env code on its own copies).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import rfc_gym  # noqa: F401  (registers the ids)
from rfc_gym.envs.vector import RFCHumanoidVectorEnv
from rfc_gym.sb3.vec_env import make_sb3_vec_env

CLIP = "cartwheel"
N = 3
SEED = 10
DETAIL_KEYS = ("residual_force", "residual_torque", "residual_point", "joint_torque")


@pytest.fixture(scope="module", autouse=True)
def _data(cmu_env):
    yield


@pytest.fixture(scope="module")
def reference():
    return gym.make("RFCHumanoid-Implicit-v0", clip=CLIP).unwrapped.reference


def _mode(env_id: str) -> str:
    return gym.spec(env_id).kwargs["residual"]


def _run_singles_next_step(env_id, kwargs, actions, seed=SEED):
    """N single envs under NEXT_STEP autoreset: per step (obs, reward, term, trunc, info|None)."""
    envs = [gym.make(env_id, **kwargs) for _ in range(actions.shape[1])]
    first = [e.reset(seed=seed + i) for i, e in enumerate(envs)]
    pending = [False] * len(envs)
    out = []
    for a in actions:
        row = []
        for i, e in enumerate(envs):
            if pending[i]:
                obs, info = e.reset()
                row.append((obs, 0.0, False, False, None, info["frame"]))
                pending[i] = False
            else:
                obs, r, term, trunc, info = e.step(a[i])
                pending[i] = term or trunc
                row.append((obs, r, term, trunc, info, info["frame"]))
        out.append(row)
    return first, out


def _assert_same(vec_step, single_row, reward_keys):
    obs, rew, term, trunc, info = vec_step
    for i, (s_obs, s_r, s_term, s_trunc, s_info, s_frame) in enumerate(single_row):
        assert np.array_equal(obs[i], s_obs)
        assert rew[i] == s_r and term[i] == s_term and trunc[i] == s_trunc
        assert info["frame"][i] == s_frame and info["_frame"][i]
        stepped = s_info is not None
        assert info["_unstable"][i] == stepped
        for k in reward_keys:
            assert info[f"_{k}"][i] == stepped
            if stepped:
                assert info[k][i] == s_info[k]
        if stepped:
            assert info["unstable"][i] == s_info["unstable"]
            assert info["deviated"][i] == s_info["deviated"]


@pytest.mark.parametrize("env_id", ["RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0"])
@pytest.mark.parametrize("threads", [1, 2])
def test_same_transitions_as_single_envs_through_autoreset(env_id, threads, reference):
    # Start 4 frames before the clip's end: every env truncates at step 3 and autoresets at step 4.
    kwargs = dict(clip=CLIP, reference=reference, start_frame=reference.num_frames - 4, init_noise=0.05)
    rng = np.random.default_rng(0)
    venv = RFCHumanoidVectorEnv(N, num_threads=threads, residual=_mode(env_id), **kwargs)
    actions = rng.uniform(-1.0, 1.0, (10, N) + venv.single_action_space.shape)
    first, singles = _run_singles_next_step(env_id, kwargs, actions)
    obs0, info0 = venv.reset(seed=SEED)
    assert np.array_equal(obs0, np.stack([o for o, _ in first]))
    assert info0["frame"].tolist() == [i["frame"] for _, i in first]
    reward_keys = [k for k in singles[0][0][4] if k.startswith("reward_")]
    truncations = 0
    for a, row in zip(actions, singles):
        step = venv.step(a)
        _assert_same(step, row, reward_keys)
        truncations += int(step[3].sum())
    assert truncations == 2 * N  # two episode ends per env inside the window, each followed by a reset
    venv.close()


def test_terminations_and_random_starts_match(reference):
    # Random start frames and zero-ish actions: the humanoid falls (terminated) at different steps.
    kwargs = dict(clip=CLIP, reference=reference, init_noise=0.1)
    actions = np.full((45, N, gym.make("RFCHumanoid-NoResidual-v0", **kwargs).action_space.shape[0]), -0.3)
    first, singles = _run_singles_next_step("RFCHumanoid-NoResidual-v0", kwargs, actions, seed=3)
    venv = RFCHumanoidVectorEnv(N, num_threads=2, residual="none", **kwargs)
    venv.reset(seed=3)
    reward_keys = [k for k in singles[0][0][4] if k.startswith("reward_")]
    terminated = 0
    for a, row in zip(actions, singles):
        step = venv.step(a)
        _assert_same(step, row, reward_keys)
        terminated += int(step[2].sum())
    assert terminated >= 1


def test_unstable_env_matches_single_env(reference, tmp_path, monkeypatch):
    # residual_scale 1e6 with a full root force blows the integration up in the first substeps.
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    kwargs = dict(clip=CLIP, reference=reference, start_frame=10, residual_scale=1e6)
    venv = RFCHumanoidVectorEnv(2, num_threads=2, residual="implicit", **kwargs)
    actions = np.zeros((3, 2) + venv.single_action_space.shape)
    actions[0, 0, -6:] = 1.0  # env 0 goes unstable at step 0, env 1 does not
    _, singles = _run_singles_next_step("RFCHumanoid-Implicit-v0", kwargs, actions)
    venv.reset(seed=SEED)
    reward_keys = [k for k in singles[0][0][4] if k.startswith("reward_")]
    steps = [venv.step(a) for a in actions]
    for step, row in zip(steps, singles):
        _assert_same(step, row, reward_keys)
    obs, rew, term, _, info = steps[0]
    assert info["unstable"].tolist() == [True, False] and term[0] and rew[0] == 0.0
    assert all(info[k][0] == 0.0 for k in reward_keys)


def test_deviation_termination_matches_single_env(reference):
    """termination_distance: a 1000 N push along x carries env 0's root away from the reference
    (deviated, terminated, then reset), env 1 is left alone; the vector env does what the single
    envs do, step by step."""
    kwargs = dict(clip=CLIP, reference=reference, start_frame=0, residual_scale=1000.0, residual_bound=1.0,
                  termination_distance=0.15)
    venv = RFCHumanoidVectorEnv(2, num_threads=2, residual="implicit", **kwargs)
    actions = np.zeros((8, 2) + venv.single_action_space.shape)
    actions[:, 0, -6] = 1.0  # heading-frame x force, 1000 N
    _, singles = _run_singles_next_step("RFCHumanoid-Implicit-v0", kwargs, actions)
    venv.reset(seed=SEED)
    reward_keys = [k for k in singles[0][0][4] if k.startswith("reward_")]
    deviated = []
    for a, row in zip(actions, singles):
        step = venv.step(a)
        _assert_same(step, row, reward_keys)
        deviated.append(step[4]["deviated"].tolist())
    assert [True, False] in deviated and not any(d[1] for d in deviated)


def test_same_step_autoreset(reference):
    kwargs = dict(clip=CLIP, reference=reference, start_frame=reference.num_frames - 3)
    venv = RFCHumanoidVectorEnv(2, autoreset_mode=AutoresetMode.SAME_STEP, residual="implicit", **kwargs)
    singles = [gym.make("RFCHumanoid-Implicit-v0", **kwargs) for _ in range(2)]
    venv.reset(seed=SEED)
    for i, e in enumerate(singles):
        e.reset(seed=SEED + i)
    a = np.zeros((2,) + venv.single_action_space.shape)
    venv.step(a)
    for e in singles:
        e.step(a[0])
    obs, rew, term, trunc, info = venv.step(a)  # the clip's last frame: truncated, reset in this step
    assert trunc.all() and not term.any()
    for i, e in enumerate(singles):
        s_obs, s_r, _, s_trunc, s_info = e.step(a[i])
        assert s_trunc and rew[i] == s_r
        assert np.array_equal(info["final_obs"][i], s_obs)
        assert info["final_info"]["reward_ee"][i] == s_info["reward_ee"] and info["final_info"]["_reward_ee"][i]
        assert not info["_reward_ee"][i]  # the step's values moved to final_info
        r_obs, r_info = e.reset()
        assert np.array_equal(obs[i], r_obs) and info["frame"][i] == r_info["frame"]


def test_make_vec_entry_point_spaces_and_dtypes():
    venv = gym.make_vec("RFCHumanoid-Explicit-v0", num_envs=2, vectorization_mode="vector_entry_point", clip=CLIP)
    assert isinstance(venv.unwrapped, RFCHumanoidVectorEnv)
    assert venv.unwrapped.residual_mode == "explicit"
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = gym.make("RFCHumanoid-Explicit-v0", clip=CLIP)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space.shape == (2,) + single.observation_space.shape
    obs, info = venv.reset(seed=0)
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
    assert info["_frame"].dtype == np.bool_ and info["frame"].shape == (2,)
    for _ in range(3):
        obs, rew, term, trunc, info = venv.step(venv.action_space.sample() * 3.0)  # out of range: clipped
        assert venv.observation_space.contains(obs)
        assert rew.dtype == np.float64 and rew.shape == (2,)
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (2,)
        assert info["reward_pose"].dtype == np.float64 and info["_reward_pose"].dtype == np.bool_
        assert info["unstable"].dtype == np.bool_
        assert not any(k in info for k in DETAIL_KEYS + ("contact_pos",))  # kept out by default
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, single.action_space.shape[0])))
    bad = np.zeros(venv.action_space.shape)
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        venv.step(bad)
    venv.close()


def test_info_details_match_single_env(reference):
    kwargs = dict(clip=CLIP, reference=reference, start_frame=40)
    venv = RFCHumanoidVectorEnv(2, residual="explicit", vector_info_details=True, residual_bodies=["root", "lfoot"], **kwargs)
    singles = [gym.make("RFCHumanoid-Explicit-v0", residual_bodies=["root", "lfoot"], **kwargs) for _ in range(2)]
    venv.reset(seed=1)
    rng = np.random.default_rng(5)
    for i, e in enumerate(singles):
        e.reset(seed=1 + i)
    for _ in range(3):
        a = rng.uniform(-1, 1, venv.action_space.shape)
        _, _, _, _, info = venv.step(a)
        for i, e in enumerate(singles):
            s_info = e.step(a[i])[4]
            for k in DETAIL_KEYS + ("contact_pos", "contact_force", "contact_normal_force"):
                assert np.array_equal(info[k][i], s_info[k]), k
    assert info["residual_force"].shape == (2, 2, 3)


def test_seeding_and_attributes(reference):
    venv = RFCHumanoidVectorEnv(3, residual="none", clip=CLIP, reference=reference)
    a, _ = venv.reset(seed=7)
    b, _ = venv.reset(seed=[7, 8, 9])
    assert np.array_equal(a, b)
    c, _ = venv.reset(seed=7)
    assert np.array_equal(a, c)
    assert not np.array_equal(a[0], a[1])  # different seeds, different start frames
    assert venv.get_attr("ref_index") == tuple(int(x) for x in venv.ref_index)
    assert venv.get_attr("residual_mode") == ("none",) * 3
    models = venv.get_attr("model")
    assert len({id(m) for m in models}) == 3  # each core owns its model copy
    venv.set_attr("start_frame", 5)
    _, info = venv.reset()
    assert info["frame"].tolist() == [5, 5, 5]
    with pytest.raises(AttributeError, match="start_frame"):
        venv.set_attr("clip", "backflip")


def test_sb3_adapter_ppo_and_terminal_observation(reference):
    from stable_baselines3 import PPO

    kwargs = dict(clip=CLIP, reference=reference, start_frame=reference.num_frames - 6)
    venv = make_sb3_vec_env("RFCHumanoid-Implicit-v0", 2, seed=0, num_threads=2, **kwargs)
    assert venv.num_envs == 2 and venv.residual_mode == "implicit"
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert len(model.ep_info_buffer) > 0 and {"r", "l", "t"} <= set(model.ep_info_buffer[0])

    # By hand: a single env with the same seed and actions gives the terminal observation.
    single = gym.make("RFCHumanoid-Implicit-v0", **kwargs)
    venv.seed(3)
    obs = venv.reset()
    s_obs, _ = single.reset(seed=3)
    assert np.array_equal(obs[0], s_obs)
    a = np.zeros((2,) + venv.action_space.shape, dtype=np.float32)
    ret = 0.0
    for t in range(5):
        obs, rew, dones, infos = venv.step(a)
        s_obs, s_r, s_term, s_trunc, s_info = single.step(a[0])
        ret += s_r
        assert rew.dtype == np.float32 and dones[0] == (s_term or s_trunc)
        assert infos[0]["reward_pose"] == s_info["reward_pose"]
    assert dones.all() and s_trunc
    assert np.array_equal(infos[0]["terminal_observation"], s_obs)
    assert infos[0]["TimeLimit.truncated"] is True
    assert infos[0]["episode"]["l"] == 5 and infos[0]["episode"]["r"] == pytest.approx(ret, abs=1e-5)
    assert np.array_equal(obs[0], single.reset()[0])  # reset in the same step
    assert venv.get_attr("num_joint_actions") == [single.unwrapped.num_joint_actions] * 2
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False]
    venv.close()


def test_sb3_adapter_infos_match_the_single_env(reference):
    """Every info key the SB3 adapter reports carries the single env's value and type (Python
    scalars, per-env array rows), detail keys included."""
    kwargs = dict(clip=CLIP, reference=reference, start_frame=3)
    venv = make_sb3_vec_env("RFCHumanoid-Explicit-v0", 2, seed=0, num_threads=1, vector_info_details=True,
                            residual_bodies=["root", "lfoot"], **kwargs)
    single = gym.make("RFCHumanoid-Explicit-v0", residual_bodies=["root", "lfoot"], **kwargs)
    venv.seed(7)
    venv.reset()
    single.reset(seed=7)
    a = np.full((2,) + venv.action_space.shape, 0.3, dtype=np.float32)
    _, _, _, infos = venv.step(a)
    _, _, _, _, s_info = single.step(a[0])
    shared = set(infos[0]) & set(s_info)
    assert {"frame", "reward_pose", "residual_force", "contact_pos", "joint_torque"} <= shared
    for key in shared:
        mine, theirs = infos[0][key], s_info[key]
        assert type(mine) is type(theirs), key
        np.testing.assert_allclose(np.asarray(mine, dtype=float), np.asarray(theirs, dtype=float), rtol=1e-12, atol=1e-12, err_msg=key)
    venv.close()
