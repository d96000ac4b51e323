"""Schedules anchored on the policy's progress (``after=``): rfc_gym.sb3.progress.TargetClock,
and ResidualMeanPenalty / ResidualStdSchedule counting their windows from the run's first
evaluation that met an imitation target."""

from __future__ import annotations

import math

import pytest
from stable_baselines3.common.callbacks import BaseCallback

import rfc_gym  # noqa: F401
from rfc_gym.sb3.exploration import ResidualStdSchedule
from rfc_gym.sb3.mean_regularizer import ResidualMeanPenalty
from rfc_gym.sb3.progress import TargetClock


class _Evaluation:
    """Stands in for ImitationEvalCallback: its ``records`` so far."""

    def __init__(self) -> None:
        self.records: list[dict] = []

    def add(self, samples: int, completes: bool) -> None:
        self.records.append({"samples": samples, "wall_s": 1.0, "iteration": samples // 50_000,
                             "targets_met": {"completes": completes, "root_relative": False}})


def test_the_clock_counts_from_the_first_evaluation_that_met_the_target():
    evaluation = _Evaluation()
    clock = TargetClock("X", "completes")
    clock.attach(evaluation)
    evaluation.add(0, False)
    evaluation.add(250_000, False)
    assert clock.anchor() is None and clock.samples(300_000) is None
    evaluation.add(500_000, True)
    evaluation.add(750_000, False)  # a later miss does not move the anchor
    evaluation.add(1_000_000, True)
    assert clock.anchor() == 500_000
    assert clock.samples(1_300_000) == 800_000
    plain = TargetClock("X", None)
    assert plain.anchor() == 0 and plain.samples(123) == 123.0


def test_anchored_schedules_hold_then_run_their_window_from_the_crossing():
    """Penalty 0 and std at start_std until the target is met at 2.0 M samples; then the same
    ramps as unanchored schedules over samples − 2.0 M."""
    evaluation = _Evaluation()
    penalty = ResidualMeanPenalty(weight=0.3, start=0, ramp_end=1_000_000, after="completes")
    noise = ResidualStdSchedule(start_std=0.1, end_std=0.03, anneal_start=0, anneal_end=1_000_000, after="completes")
    for cb in (penalty, noise):
        cb.follow_evaluation(evaluation)
    evaluation.add(1_000_000, False)
    assert penalty.clock.samples(1_500_000) is None  # not met: the callbacks use weight 0, start_std
    evaluation.add(2_000_000, True)
    at = penalty.clock.samples(2_500_000)
    assert at == 500_000
    assert penalty.weight_at(at) == pytest.approx(0.15)  # half way up the 1 M ramp
    assert noise.std_at(noise.clock.samples(2_500_000)) == pytest.approx(math.sqrt(0.1 * 0.03))
    assert penalty.weight_at(penalty.clock.samples(3_000_000)) == 0.3


def test_an_unknown_target_is_refused():
    with pytest.raises(ValueError, match="after must be an imitation target .*completes"):
        ResidualMeanPenalty(after="lands")
    with pytest.raises(ValueError, match="ResidualStdSchedule: after must be"):
        ResidualStdSchedule(after="")


def _tiny(tmp_path, callbacks, eval_every):
    """A real tiny run of preset ff (no schedules of its own) with ``callbacks``."""
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    cfg = tiny_train_config(tmp_path / "run", timesteps=96, eval_every=eval_every, preset="ff",
                            env_kwargs={"residual_scale": 1000, "residual_bound": 1}, extra_callbacks=callbacks)
    return train(cfg)


class _PenaltySet(BaseCallback):
    """After each rollout (following the penalty): whether the policy has a mean penalty set."""

    def __init__(self) -> None:
        super().__init__()
        self.set: list[bool] = []

    def _on_rollout_end(self) -> None:
        self.set.append(self.model.policy._mean_penalty is not None)

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("after", [None, "completes"])
def test_rfc_gym_train_hands_the_run_s_evaluation_to_the_schedule(tmp_path, after):
    """In a real tiny run (3 updates, an evaluation every iteration) the penalty anchored on
    "completes", which a 96-sample policy never meets, stays off at every update, and it has
    the run's evaluations; its plain twin is on at every update."""
    penalty, seen = ResidualMeanPenalty(weight=0.1, after=after), _PenaltySet()
    _tiny(tmp_path, [penalty, seen], eval_every=1)
    assert len(seen.set) == 3
    if after is None:
        assert all(seen.set)
    else:
        assert not any(seen.set)
        records = penalty.clock._evaluation.records
        assert len(records) >= 3 and not any(r["targets_met"]["completes"] for r in records)


def test_without_evaluation_an_anchored_schedule_says_what_it_needs(tmp_path):
    with pytest.raises(ValueError, match=r"ResidualStdSchedule\(after='completes'\) .*--eval-every >= 1"):
        _tiny(tmp_path, [ResidualStdSchedule(after="completes")], eval_every=0)


def test_a_schedule_nobody_handed_the_evaluation_finds_the_one_training_its_model(cmu_env):
    """RL Zoo builds each callback of a YAML entry on its own: the anchored schedule, listed
    before the evaluation, finds it once SB3 has initialised the run's callbacks, and only its
    own model's."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList

    from rfc_gym.sb3.eval_callback import ImitationEvalCallback, evaluation_of

    def model():
        return PPO("MlpPolicy", gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel"), n_steps=8, batch_size=8,
                   device="cpu")

    ours, other = model(), model()
    noise, evaluation = ResidualStdSchedule(after="completes"), ImitationEvalCallback(every=1)
    assert evaluation_of(ours) is None
    CallbackList([noise, evaluation]).init_callback(ours)
    assert evaluation_of(ours) is evaluation and evaluation_of(other) is None
    noise.clock.check(ours)  # found: no refusal
    assert noise.clock._evaluation is evaluation
    lone = TargetClock("ResidualMeanPenalty", "completes")
    with pytest.raises(ValueError, match="ImitationEvalCallback among the entry's callbacks"):
        lone.check(other)
