"""The RFC humanoid env: API conformance, determinism, initialisation, episode ends, bad input and
both PD controllers."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import rfc_gym  # noqa: F401  (registers the ids)
from rfc_gym.envs.humanoid_env import RFCHumanoidEnv

CLIP = "cartwheel"
IDS = ("RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0", "RFCHumanoid-NoResidual-v0")
# Residual action sizes per mode (paper): implicit η_r = force + torque; explicit 9 per body.
RESIDUAL_SIZE = {"RFCHumanoid-Implicit-v0": 6, "RFCHumanoid-NoResidual-v0": 0}


@pytest.fixture(scope="module", autouse=True)
def _data(cmu_env):
    yield


def _make(env_id="RFCHumanoid-Implicit-v0", **kw):
    return gym.make(env_id, **{"clip": CLIP, **kw})


# ------------------------------------------------------------------ API conformance


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value")  # unbounded on purpose
@pytest.mark.parametrize("env_id", IDS)
def test_env_checkers(env_id):
    env = _make(env_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env, warn=False)


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_attributes(env_id):
    u = _make(env_id).unwrapped
    nj = u.num_joint_actions
    assert nj == u.model.nq - 7 == u.model.nv - 6
    n_res = RESIDUAL_SIZE.get(env_id, 9 * len(u.residual_body_names))
    assert u.action_space.shape == (nj + n_res,)
    # Joint targets in [-1, 1]; wrench components in [-1, 1] (residual_bound 1), an Explicit body's
    # times its mass over the root's, its contact point within the reach of its geoms.
    high = np.ones(nj + n_res)
    if env_id == "RFCHumanoid-Explicit-v0":
        m = u.model
        ids = [m.body(n).id for n in u.residual_body_names]
        for j, body in enumerate(ids):
            geoms = np.flatnonzero(m.geom_bodyid == body)
            high[nj + 9 * j : nj + 9 * j + 3] = max(np.linalg.norm(m.geom_pos[g]) + m.geom_rbound[g] for g in geoms)
            high[nj + 9 * j + 3 : nj + 9 * j + 9] = m.body_mass[body] / m.body_mass[ids[0]]
    np.testing.assert_allclose(u.action_space.high, high, rtol=1e-6)
    np.testing.assert_array_equal(u.action_space.low, -u.action_space.high)
    # root height 1, root quat 4, hinges J, root lin/ang velocity 6, hinge velocities J, phase 1
    assert u.observation_space.shape == (1 + 4 + nj + 6 + nj + 1,)
    assert u.dt == pytest.approx(1.0 / 30.0)
    # RFC-Explicit by default: the root, the feet and the hands.
    expected_bodies = {"RFCHumanoid-Implicit-v0": ["root"], "RFCHumanoid-NoResidual-v0": [],
                       "RFCHumanoid-Explicit-v0": ["root", "lfoot", "rfoot", "lwrist", "rwrist"]}
    assert u.residual_body_names == expected_bodies[env_id]
    assert u.residual_mode == {"RFCHumanoid-Implicit-v0": "implicit", "RFCHumanoid-Explicit-v0": "explicit",
                               "RFCHumanoid-NoResidual-v0": "none"}[env_id]


# ------------------------------------------------------------------ determinism


def _rollout(seed, actions, **kw):
    env = _make(**kw)
    obs, info = env.reset(seed=seed)
    out_obs, out_rew = [obs], []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out_obs.append(obs)
        out_rew.append(r)
        if term or trunc:
            break
    return info["frame"], np.array(out_obs), np.array(out_rew)


def test_same_seed_same_actions_identical():
    actions = np.random.default_rng(1).uniform(-1, 1, size=(8, 58))
    a = _rollout(7, actions, init_noise=0.05)
    b = _rollout(7, actions, init_noise=0.05)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    assert len(a[2]) > 0


def test_different_seeds_different_start_frames():
    env = _make()
    frames = [env.reset(seed=s)[1]["frame"] for s in range(6)]
    assert len(set(frames)) >= 4, frames
    t = env.unwrapped.reference.num_frames
    assert all(0 <= f < t - 1 for f in frames)


# ------------------------------------------------------------------ initialisation


@pytest.mark.parametrize("frame", [0, 37, 80])
def test_reset_puts_the_humanoid_in_the_reference_state(frame):
    env = _make(start_frame=frame)
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    ref = u.reference
    assert info["frame"] == frame == u.ref_index
    ids = [mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_BODY, n) for n in ref.body_names]
    np.testing.assert_allclose(u.data.xpos[ids], ref.body_pos[frame], atol=1e-6)
    np.testing.assert_allclose(u.data.qvel, ref.qvel[frame], atol=1e-12)
    # Observation layout (observations.py docstring), checked against the reference's own arrays.
    nj = u.num_joint_actions
    assert obs[0] == pytest.approx(ref.qpos[frame, 2], abs=1e-6)
    np.testing.assert_allclose(obs[5 : 5 + nj], ref.qpos[frame, 7:], atol=1e-5)
    np.testing.assert_allclose(obs[5 + nj + 6 : 5 + 2 * nj + 6], ref.qvel[frame, 6:], rtol=1e-5, atol=1e-5)
    assert obs[-1] == pytest.approx(frame / (ref.num_frames - 1))


def test_reset_option_overrides_start_frame():
    env = _make()
    _, info = env.reset(seed=0, options={"start_frame": 5})
    assert info["frame"] == 5


def test_truncated_at_clip_end():
    env = _make()
    t = env.unwrapped.reference.num_frames
    env.reset(seed=0, options={"start_frame": t - 3})
    zero = np.zeros(env.action_space.shape)
    _, _, _, trunc, info = env.step(zero)
    assert not trunc
    _, _, term, trunc, info = env.step(zero)
    assert trunc and info["frame"] == t - 1


# ------------------------------------------------------------------ episode ends


def test_falling_terminates():
    """Nearly limp joints from a standing frame: the humanoid collapses, root z drops below
    (lowest reference root height − margin), and the episode terminates well before the clip end."""
    env = _make("RFCHumanoid-NoResidual-v0", gain_multiplier=0.01, start_frame=0)
    env.reset(seed=0)
    u = env.unwrapped
    threshold = u.reference.qpos[:, 2].min() - 0.1
    zero = np.zeros(env.action_space.shape)
    for i in range(60):
        _, _, term, trunc, info = env.step(zero)
        assert not info["unstable"]
        assert term == bool(u.data.qpos[2] < threshold)
        if term or trunc:
            break
    assert term and not trunc
    assert i < 30


def test_teleported_down_terminates():
    env = _make(start_frame=0)
    env.reset(seed=0)
    u = env.unwrapped
    # Root 0.3 m below the lowest reference root height, free of the ground (contacts off).
    u.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    u.data.qpos[2] = u.reference.qpos[:, 2].min() - 0.3
    mujoco.mj_forward(u.model, u.data)
    _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape))
    assert term and not trunc and not info["unstable"]


@pytest.mark.parametrize("env_id", ["RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0"])
def test_absurd_residual_is_unstable_not_an_exception(env_id, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to ./MUJOCO_LOG.TXT
    kw = {"residual_bodies": ["root", "lradius"]} if "Explicit" in env_id else {}
    env = _make(env_id, residual_scale=1e12, start_frame=0, **kw)
    obs0, _ = env.reset(seed=0)
    u = env.unwrapped
    action = np.zeros(env.action_space.shape)
    action[u.num_joint_actions :] = 1.0
    obs, r, term, trunc, info = env.step(action)
    assert info["unstable"] is True
    assert term is True
    assert np.isfinite(obs).all() and np.isfinite(r)
    np.testing.assert_array_equal(obs, obs0)  # the last valid observation
    assert r == 0.0


# ------------------------------------------------------------------ bad input


def test_wrong_action_shape():
    env = _make()
    env.reset(seed=0)
    n = env.action_space.shape[0]
    with pytest.raises(ValueError, match=rf"expected \({n},\)"):
        env.step(np.zeros(n - 1))
    with pytest.raises(ValueError, match=rf"expected \({n},\)"):
        env.step(np.zeros((1, n)))


def test_nan_action():
    env = _make()
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape)
    a[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.step(a)
    a[3] = np.inf
    with pytest.raises(ValueError):
        env.step(a)


def test_termination_distance_ends_an_episode_that_leaves_the_reference():
    """Carried 0.3 m sideways (qpos set by hand, then one zero-action step): with termination_distance
    0.2 m the episode ends with info["deviated"], whose distance we recompute from MuJoCo's FK of
    the reference frame; without it (the paper's termination) the root is high enough to go on."""
    import mujoco

    for limit, expect in ((0.2, True), (None, False)):
        env = _make("RFCHumanoid-NoResidual-v0", start_frame=0, termination_distance=limit)
        base = env.unwrapped
        env.reset(seed=0)
        base.data.qpos[1] += 0.3
        mujoco.mj_forward(base.model, base.data)
        _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape))
        assert info["deviated"] is expect and terminated is expect
        ref = mujoco.MjData(base.model)
        ref.qpos[:] = base.reference.qpos[1]
        mujoco.mj_kinematics(base.model, ref)
        worst = np.linalg.norm(base.data.xpos[1:] - ref.xpos[1:], axis=1).max()
        assert worst > 0.2  # what the test above saw
    with pytest.raises(ValueError, match="termination_distance"):
        _make(termination_distance=0.0)


def test_unknown_clip_lists_known_clips():
    with pytest.raises(ValueError) as exc:
        gym.make("RFCHumanoid-Implicit-v0", clip="no_such_clip")
    msg = str(exc.value)
    assert "no_such_clip" in msg
    for name in ("ballet1", "backflip", "cartwheel", "handspring"):
        assert name in msg


def test_unknown_kwarg():
    with pytest.raises(TypeError, match="not_a_kwarg"):
        gym.make("RFCHumanoid-Implicit-v0", clip=CLIP, not_a_kwarg=1)


def test_unknown_residual_body_lists_valid_bodies():
    with pytest.raises(ValueError) as exc:
        gym.make("RFCHumanoid-Explicit-v0", clip=CLIP, residual_bodies=["root", "tail"])
    msg = str(exc.value)
    assert "tail" in msg
    for name in ("root", "lradius", "rfoot", "head"):
        assert name in msg


@pytest.mark.parametrize("kw", [{"reward": "banana"}, {"controller": "banana"}, {"target_mode": "banana"},
                                {"obs_frame": "banana"}, {"start_frame": 10**6}])
def test_bad_choice_is_value_error(kw):
    with pytest.raises(ValueError, match="banana" if "banana" in kw.values() else "start_frame"):
        _make(**kw)


# ------------------------------------------------------------------ controllers


def _standing_still_frame(ref, steps: int = 6) -> int:
    """The start of the ``steps``-frame window where the reference's fastest hinge is slowest.

    The cartwheel's first frames are standing but the arms already swing at ~5 rad/s, which no
    PD with kd/kp = 0.2 s follows within 0.5 rad; ~frame 57 it stands still (< 1 rad/s)."""
    v = np.abs(ref.qvel[:-1, 6:]).max(axis=1)
    window = np.array([v[i : i + steps + 1].max() for i in range(len(v) - steps)])
    return int(window.argmin())


@pytest.mark.parametrize("controller", ["native", "stable_pd"])
def test_controllers_hold_the_reference(controller):
    # The jump kick's whole file starts with a second of standing still (the cartwheel segment
    # starts moving at once).
    env = _make("RFCHumanoid-NoResidual-v0", clip="90_05", controller=controller, target_mode="reference", reward="world")
    ref = env.unwrapped.reference
    frame = _standing_still_frame(ref)
    assert ref.qpos[frame, 2] > 0.95 * ref.qpos[0, 2]  # upright, as at the (standing) start
    env.reset(seed=0, options={"start_frame": frame})
    zero = np.zeros(env.action_space.shape)
    for _ in range(5):
        _, r, term, trunc, info = env.step(zero)
        assert not term and not info["unstable"]
        assert info["reward_pose"] > 0.8, info["reward_pose"]
    assert np.abs(info["joint_torque"]).max() > 1.0  # the PD is actually doing work


def test_zero_gain_does_not_hold_the_reference():
    """The counterpart of the test above: without PD the pose drifts (so that test can fail)."""
    env = _make("RFCHumanoid-NoResidual-v0", clip="90_05", gain_multiplier=0.0, target_mode="reference", reward="world")
    env.reset(seed=0, options={"start_frame": _standing_still_frame(env.unwrapped.reference)})
    zero = np.zeros(env.action_space.shape)
    poses = []
    for _ in range(5):
        _, _, term, _, info = env.step(zero)
        poses.append(info["reward_pose"])
        if term:
            break
    assert min(poses) < 0.5


def test_envs_pickle_and_deepcopy_like_gymnasium_s_mujoco_envs(cmu_env):
    """The copy is rebuilt from the constructor's arguments (EzPickle): the same seed gives the
    same first observation and the same step as the original."""
    import copy
    import pickle

    env = gym.make("RFCHumanoid-Explicit-v0", clip="cartwheel").unwrapped
    for twin in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        a, _ = env.reset(seed=5)
        b, _ = twin.reset(seed=5)
        np.testing.assert_array_equal(a, b)
        action = np.full(env.action_space.shape, 0.01, dtype=np.float32)
        np.testing.assert_array_equal(env.step(action)[0], twin.step(action)[0])
        assert twin.action_space == env.action_space


def test_a_misspelt_kwarg_names_the_nearest_valid_ones(cmu_env):
    with pytest.raises(TypeError, match=r"no argument 'frame_skp'; did you mean frame_skip"):
        gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", frame_skp=10)
    with pytest.raises(TypeError, match=r"no argument 'qwerty'\. Its arguments"):
        RFCHumanoidEnv(clip="cartwheel", qwerty=1)
