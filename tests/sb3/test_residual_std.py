"""The residual wrench's exploration std schedule (rfc_gym.sb3.schedules)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

from rfc_gym.envs.residual import residual_wrench_indices
from rfc_gym.sb3.schedules import ResidualStdSchedule


def test_std_schedule_is_flat_then_geometric_then_flat():
    s = ResidualStdSchedule(start_std=1.0, end_std=0.1, start=1e6, end=3e6)
    assert s.std_at(0) == 1.0 and s.std_at(1e6) == 1.0
    # Halfway in samples is halfway in log-std: the geometric mean sqrt(1.0 · 0.1).
    assert s.std_at(2e6) == pytest.approx(math.sqrt(0.1), rel=1e-12)
    assert s.std_at(1.5e6) == pytest.approx(0.1**0.25, rel=1e-12)
    assert s.std_at(3e6) == pytest.approx(0.1) and s.std_at(5e6) == pytest.approx(0.1)


@pytest.mark.parametrize("kwargs", [{"start_std": 0.0}, {"end_std": float("nan")}, {"start": 2.0, "end": 1.0}])
def test_std_schedule_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError, match="ResidualStdSchedule"):
        ResidualStdSchedule(**kwargs)


def test_wrench_indices_skip_joints_and_contact_points():
    assert residual_wrench_indices("implicit", 4, 0).tolist() == [4, 5, 6, 7, 8, 9]
    # Explicit: per body [point 3, force 3, torque 3] after the joints.
    assert residual_wrench_indices("explicit", 2, 2).tolist() == [5, 6, 7, 8, 9, 10, 14, 15, 16, 17, 18, 19]
    assert residual_wrench_indices("none", 5, 0).size == 0


def _sampled_noise(model) -> np.ndarray:
    """Last rollout's (action − policy mean) in action units, (samples, action_dim)."""
    buf = model.rollout_buffer
    obs = th.as_tensor(buf.observations.reshape(-1, *model.observation_space.shape))
    with th.no_grad():
        mean = model.policy.get_distribution(obs).distribution.mean.numpy()
    return buf.actions.reshape(len(mean), -1) - mean


def test_train_builds_the_schedule_from_the_yaml_and_samples_with_it(tmp_path):
    """A real (tiny) rfc-gym train run whose YAML entry names the schedule: the last rollout's
    wrench noise has the std the schedule gives at that sample count, the joints' the paper's 0.1."""
    import yaml
    from stable_baselines3.common.callbacks import BaseCallback

    from rfc_gym.sb3.train import train
    from rfc_gym.sb3.recipe import find_config
    from tests.conftest import tiny_train_config

    class Capture(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.noise = _sampled_noise(self.model)

    # 40 iterations of 32 samples; the last rollout starts at 1248 samples.
    table = yaml.safe_load(find_config().read_text())
    entry = table["RFCHumanoid-Implicit-v0"]
    entry["callback"] = [
        {"rfc_gym.sb3.schedules.ResidualStdSchedule": {"start_std": 2.0, "end_std": 0.05, "start": 0, "end": 2496}}
    ]
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump(table))
    capture = Capture()
    cfg = tiny_train_config(
        tmp_path / "run", timesteps=1280, checkpoint_every=100, config=config, eval_every=0, extra_callbacks=[capture]
    )
    train(cfg)
    noise = capture.noise
    wrench = residual_wrench_indices("implicit", noise.shape[1] - 6, 0)
    joints = np.setdiff1d(np.arange(noise.shape[1]), wrench)
    expected = 2.0 * (0.05 / 2.0) ** (1248 / 2496)  # = sqrt(2.0 · 0.05) = 0.316
    n = noise[:, wrench].size  # 192 draws: the sample std is within ~15 % (3 standard errors)
    assert np.std(noise[:, wrench]) == pytest.approx(expected, rel=3 / math.sqrt(2 * n))
    assert np.std(noise[:, joints]) == pytest.approx(0.1, rel=0.05)


def test_schedule_refuses_an_env_without_residual(tmp_path):
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    cfg = tiny_train_config(
        tmp_path / "run", env_id="RFCHumanoid-NoResidual-v0", timesteps=32, eval_every=0,
        extra_callbacks=[ResidualStdSchedule()],
    )
    with pytest.raises(ValueError, match="needs an env with a residual force"):
        train(cfg)


def test_the_schedule_can_name_the_bodies_it_sets(tmp_path):
    """RFC-Explicit with residual bodies root and lwrist: ``bodies=["lwrist"]`` sets the std of the
    wrist's six wrench components only (after 52 joints and the root's 9: 52 + 9 + 3 … 52 + 9 + 8);
    the root's wrench, the contact points and the joints keep 0.1. An unknown body is refused."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv
    import gymnasium as gym

    from rfc_gym.sb3.policy import RFCPolicy

    venv = DummyVecEnv([lambda: gym.make("RFCHumanoid-Explicit-v0", clip="cartwheel", residual_bodies=["root", "lwrist"])])
    model = PPO(RFCPolicy, venv, n_steps=16, batch_size=16, n_epochs=1, device="cpu", seed=0)
    model.learn(16, callback=ResidualStdSchedule(start_std=0.01, end_std=0.01, start=0, end=0,
                                                 bodies=["lwrist"]))
    std = model.policy.log_std.exp().detach().numpy()
    wrist = np.arange(52 + 9 + 3, 52 + 9 + 9)
    np.testing.assert_allclose(std[wrist], 0.01, rtol=1e-6)
    np.testing.assert_allclose(np.delete(std, wrist), 0.1, rtol=1e-6)
    with pytest.raises(ValueError, match="not residual bodies of this env"):
        PPO(RFCPolicy, venv, n_steps=16, batch_size=16, device="cpu").learn(
            16, callback=ResidualStdSchedule(bodies=["head"]))
