"""The residual-range curriculum: set_residual_scale on the envs and ResidualScaleSchedule."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import rfc_gym  # noqa: F401
from rfc_gym.sb3.residual_scale_schedule import ResidualScaleSchedule
from rfc_gym.wrappers.residual_regularizer import INFO_KEY, ResidualRegularizer

# An implicit residual action: force (3) then torque (3), in action units.
_ETA = np.array([0.3, -0.2, 0.5, 0.1, 0.2, -0.4])


def _implicit_action(env) -> np.ndarray:
    a = np.zeros(env.action_space.shape)
    a[env.unwrapped.num_joint_actions:] = _ETA
    return a


def test_the_applied_root_force_follows_the_scale():
    """After set_residual_scale(s) the free joint's world force has norm s · ‖η_force‖ (the heading
    rotation keeps the norm), in the single env and in every core of the fast vector env."""
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", start_frame=0, residual_scale=1000, residual_bound=1)
    env.reset(seed=0)
    box = (env.action_space.low.copy(), env.action_space.high.copy())
    for scale in (1000.0, 250.0, 0.0):
        env.unwrapped.set_residual_scale(scale)
        env.step(_implicit_action(env))
        force = env.unwrapped.data.qfrc_applied[0:3]
        assert np.linalg.norm(force) == pytest.approx(scale * np.linalg.norm(_ETA[:3]), abs=1e-9)
        assert env.unwrapped.residual_scale == scale
    np.testing.assert_array_equal(env.action_space.low, box[0])  # the action space does not change
    np.testing.assert_array_equal(env.action_space.high, box[1])

    from rfc_gym.envs.vector import RFCHumanoidVectorEnv

    venv = RFCHumanoidVectorEnv(3, num_threads=1, residual="implicit", clip="cartwheel", start_frame=0,
                                residual_scale=1000, residual_bound=1)
    venv.reset(seed=0)
    venv.set_residual_scale(40.0)
    venv.step(np.stack([_implicit_action(env)] * 3))
    for sim in venv.sims:
        assert np.linalg.norm(sim.data.qfrc_applied[0:3]) == pytest.approx(40.0 * np.linalg.norm(_ETA[:3]), abs=1e-9)
    assert venv.residual_scale == 40.0
    venv.close()


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "big"])
def test_set_residual_scale_refuses_bad_values(bad):
    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel").unwrapped
    with pytest.raises(ValueError, match="residual_scale must be a finite number"):
        env.set_residual_scale(bad)


def test_set_residual_scale_refuses_the_no_residual_env():
    env = gym.make("RFCHumanoid-NoResidual-v0", clip="cartwheel").unwrapped
    with pytest.raises(ValueError, match="has no residual force"):
        env.set_residual_scale(10.0)


def test_scale_is_flat_then_geometric_then_flat():
    s = ResidualScaleSchedule(start_scale=1000, end_scale=10, ramp_start=1e6, ramp_end=3e6)
    assert s.scale_at(0) == 1000 and s.scale_at(1e6) == 1000
    assert s.scale_at(2e6) == pytest.approx(100.0, rel=1e-12)  # the geometric mean of 1000 and 10
    assert s.scale_at(2.5e6) == pytest.approx(1000 * 0.01 ** 0.75, rel=1e-12)
    assert s.scale_at(3e6) == 10 and s.scale_at(9e6) == 10


@pytest.mark.parametrize(
    "kwargs", [{"end_scale": 0.0}, {"start_scale": -5.0}, {"end_scale": float("nan")}, {"ramp_start": 2.0, "ramp_end": 1.0}]
)
def test_scale_schedule_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError, match="ResidualScaleSchedule"):
        ResidualScaleSchedule(**kwargs)


class _Regularizer(BaseCallback):
    """Per step: (clipped actions, r_reg of every env) from the rollout's locals."""

    def __init__(self):
        super().__init__()
        self.steps = []

    def _on_step(self) -> bool:
        self.steps.append((self.num_timesteps, np.array(self.locals["clipped_actions"]),
                           [info[INFO_KEY] for info in self.locals["infos"]]))
        return True


def test_train_follows_the_schedule_everywhere(tmp_path):
    """A real (tiny) rfc-gym train run on the fast vector env, 4 rollouts of 32 samples with the
    unit going 1000 → 100 N per action unit over 0–128 samples: the regulariser scores each
    rollout's actions in that rollout's unit, each evaluation uses the unit the policy was last
    trained in, and the manifest and rfc-gym eval's loader carry the final unit."""
    from rfc_gym.sb3.loading import PairingError, load_policy
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    def by_hand(samples: float) -> float:  # the geometric ramp, written out
        return 1000.0 * 0.1 ** (min(max(samples, 0.0), 128.0) / 128.0)

    capture = _Regularizer()
    schedule = ResidualScaleSchedule(end_scale=100, ramp_start=0, ramp_end=128)
    cfg = tiny_train_config(tmp_path / "run", timesteps=128, eval_every=1, vec_env="fast",
                            env_kwargs={"residual_scale": 1000, "residual_bound": 1},
                            extra_callbacks=[schedule, capture])
    train(cfg)

    nj = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel").unwrapped.num_joint_actions
    for num_timesteps, actions, r_reg in capture.steps:
        rollout_start = 32 * ((num_timesteps - 1) // 32)
        eta = actions[:, nj:].astype(np.float64) * by_hand(rollout_start) / 100.0  # paper units (×100 N per unit)
        np.testing.assert_allclose(r_reg, np.exp(-np.sum(eta * eta, axis=1)), rtol=1e-5)  # float32 actions

    records = [json.loads(line) for line in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()]
    assert [r["samples"] for r in records] == [0, 32, 64, 96, 128]
    for r in records:
        assert r["residual_scale"] == pytest.approx(by_hand(r["samples"] - 32) if r["samples"] else 1000.0)

    manifest = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    assert manifest["env_kwargs"]["residual_scale"] == 1000  # what the run was built with
    assert manifest["eval_env_kwargs"] == {"residual_scale": pytest.approx(by_hand(96))}
    assert load_policy(tmp_path / "run").env_kwargs["residual_scale"] == pytest.approx(by_hand(96))
    old = sorted((tmp_path / "run" / "checkpoints").glob("model_it*.zip"))[0]
    with pytest.raises(PairingError, match="Evaluate the run folder"):
        load_policy(old)


def test_zoo_style_wrappers_follow_the_scale():
    """RL Zoo's per-env envs (DummyVecEnv of gym.make + ResidualRegularizer + Monitor) get the unit
    and the regulariser's wrench unit with it."""
    make = lambda: Monitor(ResidualRegularizer(gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel",  # noqa: E731
                                                        residual_scale=1000, residual_bound=1)))
    venv = DummyVecEnv([make] * 2)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, device="cpu")
    model.learn(64, callback=ResidualScaleSchedule(end_scale=10, ramp_start=0, ramp_end=64))
    want = 1000 * 0.01 ** 0.5  # set at 32 samples
    assert [e.unwrapped.residual_scale for e in venv.envs] == [pytest.approx(want)] * 2
    assert [e.get_wrapper_attr("wrench_unit") for e in venv.envs] == [pytest.approx(want / 100)] * 2
    assert math.isclose(venv.envs[0].unwrapped.sim.options.residual_scale, want)


def test_scale_schedule_refuses_the_no_residual_env(tmp_path):
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    cfg = tiny_train_config(tmp_path / "run", env_id="RFCHumanoid-NoResidual-v0", timesteps=32, eval_every=0,
                            extra_callbacks=[ResidualScaleSchedule()])
    with pytest.raises(ValueError, match="needs an env with a residual force"):
        train(cfg)
