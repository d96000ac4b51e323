"""The regulariser's weight schedule (rfc_gym.sb3.regularizer_schedule)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import rfc_gym  # noqa: F401
from rfc_gym.config import REWARDS
from rfc_gym.sb3.regularizer_schedule import RegularizerWeightSchedule
from rfc_gym.wrappers.residual_regularizer import INFO_KEY, ResidualRegularizer


def test_weight_is_flat_then_linear_then_flat():
    s = RegularizerWeightSchedule(start_w=0.1, end_w=1.0, ramp_start=2e6, ramp_end=4e6)
    assert s.weight_at(0) == 0.1 and s.weight_at(2e6) == 0.1
    assert s.weight_at(3e6) == pytest.approx(0.55, rel=1e-12)
    assert s.weight_at(4e6) == 1.0 and s.weight_at(9e6) == 1.0


@pytest.mark.parametrize("kwargs", [{"start_w": -0.1}, {"end_w": float("inf")}, {"ramp_start": 2.0, "ramp_end": 1.0}])
def test_weight_schedule_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError, match="RegularizerWeightSchedule"):
        RegularizerWeightSchedule(**kwargs)


class _Rewards(BaseCallback):
    """Per rollout: (reward − Σ_k w_k r_k, r_reg) of every step, from the env's infos."""

    def __init__(self, weights: dict[str, float]):
        super().__init__()
        self.weights, self.rollouts = weights, []

    def _on_rollout_start(self) -> None:
        self.rollouts.append([])

    def _on_step(self) -> bool:
        for reward, info in zip(self.locals["rewards"], self.locals["infos"]):
            imitation = sum(w * info[f"reward_{k}"] for k, w in self.weights.items())
            self.rollouts[-1].append((float(reward) - imitation, info[INFO_KEY]))
        return True


def test_train_adds_the_scheduled_weight_to_the_reward(tmp_path):
    """A real (tiny) rfc-gym train run: in each rollout the reward is the imitation reward (its
    terms and weights, from the info) plus the schedule's w_reg at that sample count × r_reg."""
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel").unwrapped
    capture = _Rewards(REWARDS[env.reward_kind].weights)
    schedule = RegularizerWeightSchedule(start_w=0.0, end_w=2.0, ramp_start=0, ramp_end=128)
    cfg = tiny_train_config(tmp_path / "run", timesteps=128, checkpoint_every=100, eval_every=0,
                            extra_callbacks=[schedule, capture])
    train(cfg)
    assert len(capture.rollouts) == 4  # 32 samples each: w_reg 0, 0.5, 1.0, 1.5
    for i, rollout in enumerate(capture.rollouts):
        extra, r_reg = np.array(rollout).T
        assert (r_reg > 0).all()
        np.testing.assert_allclose(extra, 0.5 * i * r_reg, atol=1e-5)


def test_zoo_style_wrappers_get_the_weight():
    """RL Zoo's per-env ResidualRegularizer (under a Monitor) gets the weight too."""
    venv = DummyVecEnv([lambda: Monitor(ResidualRegularizer(gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel")))] * 2)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, device="cpu")
    model.learn(64, callback=RegularizerWeightSchedule(start_w=0.0, end_w=1.0, ramp_start=0, ramp_end=64))
    assert [e.get_wrapper_attr("w_reg") for e in venv.envs] == [0.5, 0.5]  # set at 32 samples


def test_weight_schedule_refuses_an_env_without_the_regulariser(tmp_path):
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    cfg = tiny_train_config(tmp_path / "run", env_id="RFCHumanoid-NoResidual-v0", timesteps=32, eval_every=0,
                            extra_callbacks=[RegularizerWeightSchedule()])
    with pytest.raises(ValueError, match="needs the residual regulariser"):
        train(cfg)


def test_rfc_gym_train_builds_it_from_the_yaml(tmp_path):
    import yaml

    from rfc_gym.sb3.train import find_config, load_hyperparams

    table = yaml.safe_load(find_config().read_text())
    kwargs = {"start_w": 0.1, "end_w": 0.7, "ramp_start": 10, "ramp_end": 20}
    table["RFCHumanoid-Implicit-v0"]["callback"] = [{"rfc_gym.sb3.regularizer_schedule.RegularizerWeightSchedule": kwargs}]
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump(table))
    hp = load_hyperparams("RFCHumanoid-Implicit-v0", config, {})
    assert hp.recipe_callbacks == [("rfc_gym.sb3.regularizer_schedule.RegularizerWeightSchedule", kwargs)]
