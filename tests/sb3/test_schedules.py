"""Schedules anchored on the policy's progress (``after=``): ResidualMeanPenalty / ResidualStdSchedule
counting their windows from their parent ImitationEvalCallback's first evaluation that met an
imitation target (SB3's ``callback_after_eval`` composition), checked on hand-made records and in
a real tiny run."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from stable_baselines3.common.callbacks import BaseCallback

import rfc_gym  # noqa: F401
from rfc_gym.sb3.eval_callback import ImitationEvalCallback
from rfc_gym.sb3.schedules import Ramp, ResidualMeanPenalty, ResidualStdSchedule


class _Evaluation:
    """Stands in for ImitationEvalCallback: its ``records`` so far."""

    def __init__(self) -> None:
        self.records: list[dict] = []

    def add(self, samples: int, completes: bool) -> None:
        self.records.append({"samples": samples, "wall_s": 1.0, "iteration": samples // 50_000,
                             "targets_met": {"completes": completes, "root_relative": False}})


def _at(schedule, evaluation, samples):
    """The schedule's clock with ``evaluation`` as parent and the model at ``samples``."""
    schedule.parent = evaluation
    schedule.model = SimpleNamespace(num_timesteps=samples)
    return schedule.clock()


def test_the_clock_counts_from_the_first_evaluation_that_met_the_target():
    evaluation, noise = _Evaluation(), ResidualStdSchedule(after="completes")
    evaluation.add(0, False)
    evaluation.add(250_000, False)
    assert _at(noise, evaluation, 300_000) is None
    evaluation.add(500_000, True)
    evaluation.add(750_000, False)  # a later miss does not move the anchor
    evaluation.add(1_000_000, True)
    assert _at(noise, evaluation, 1_300_000) == 800_000
    assert _at(ResidualStdSchedule(), None, 123) == 123.0


def test_anchored_schedules_hold_then_run_their_window_from_the_crossing():
    """Penalty 0 and std at start_std until the target is met at 2.0 M samples; then the same
    ramps as unanchored schedules over samples − 2.0 M."""
    evaluation = _Evaluation()
    penalty = ResidualMeanPenalty(weight=0.3, start=0, end=1_000_000, after="completes")
    noise = ResidualStdSchedule(start_std=0.1, end_std=0.03, start=0, end=1_000_000, after="completes")
    evaluation.add(1_000_000, False)
    assert _at(penalty, evaluation, 1_500_000) is None
    evaluation.add(2_000_000, True)
    assert _at(penalty, evaluation, 2_500_000) == 500_000
    assert penalty.weight_at(500_000) == pytest.approx(0.15)  # half way up the 1 M ramp
    assert noise.std_at(_at(noise, evaluation, 2_500_000)) == pytest.approx(math.sqrt(0.1 * 0.03))
    assert penalty.weight_at(_at(penalty, evaluation, 3_000_000)) == 0.3


def test_one_ramp_linear_or_geometric():
    linear, geometric = Ramp(1.0, 3.0, 10, 20), Ramp(1.0, 4.0, 10, 20, "geometric")
    assert [linear.at(x) for x in (0, 10, 15, 20, 99)] == [1.0, 1.0, 2.0, 3.0, 3.0]
    assert geometric.at(15) == pytest.approx(2.0)  # halfway in samples is halfway in log
    for bad in (dict(start=5, end=1), dict(start=-1), dict(shape="cubic")):
        with pytest.raises(ValueError, match="Ramp"):
            Ramp(1.0, 2.0, **{"start": 0, "end": 0, **bad})
    with pytest.raises(ValueError, match="a, b > 0"):
        Ramp(0.0, 1.0, shape="geometric")


def test_an_unknown_target_is_refused():
    with pytest.raises(ValueError, match="after must be an imitation target .*completes"):
        ResidualMeanPenalty(after="lands")
    with pytest.raises(ValueError, match="ResidualStdSchedule: after must be"):
        ResidualStdSchedule(after="")


class _PenaltySet(BaseCallback):
    """After each rollout (following the penalty): whether the policy has a mean penalty set."""

    def __init__(self) -> None:
        super().__init__()
        self.set: list[bool] = []

    def _on_rollout_end(self) -> None:
        self.set.append(self.model.policy._mean_penalty is not None)

    def _on_step(self) -> bool:
        return True


def _plain_recipe(tmp_path, after_eval=None):
    """The Implicit entry with a plain evaluation every iteration (``after_eval`` its child)."""
    import yaml

    from rfc_gym.sb3.recipe import find_config

    table = yaml.safe_load(find_config().read_text())
    entry = dict(table["RFCHumanoid-Implicit-v0"])
    evaluation = {"every": 1} if after_eval is None else {"every": 1, "callback_after_eval": after_eval}
    entry["callback"] = [{"rfc_gym.sb3.eval_callback.ImitationEvalCallback": evaluation}]
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({"RFCHumanoid-Implicit-v0": entry}))
    return path


@pytest.mark.parametrize("after", [None, "completes"])
def test_an_anchored_penalty_reads_its_parent_s_evaluations_in_a_real_run(tmp_path, cmu_env, after):
    """In a real tiny run (3 updates, an evaluation every iteration) the penalty anchored on
    "completes", which a 96-sample policy never meets, stays off at every update; its plain
    twin is on at every update."""
    from rfc_gym.sb3.train import train
    from tests.conftest import tiny_train_config

    spec = {"rfc_gym.sb3.schedules.ResidualMeanPenalty": {"weight": 0.1, **({"after": after} if after else {})}}
    seen = _PenaltySet()
    result = train(tiny_train_config(tmp_path / "run", timesteps=96, config=_plain_recipe(tmp_path, spec),
                                     extra_callbacks=[seen]))
    assert len(seen.set) == 3
    assert all(seen.set) if after is None else not any(seen.set)
    assert result.checkpoint.manifest["evaluation"]["evaluations"] == 4  # 0, 32, 64, 96 samples


def test_an_anchored_schedule_outside_an_evaluation_says_where_it_belongs():
    with pytest.raises(ValueError, match=r"ResidualStdSchedule\(after='completes'\).*callback_after_eval"):
        ResidualStdSchedule(after="completes").init_callback(model=None)
    children = ImitationEvalCallback(callback_after_eval=[
        {"rfc_gym.sb3.schedules.ResidualStdSchedule": {"after": "completes"}},
        {"rfc_gym.sb3.schedules.ResidualMeanPenalty": {"after": "completes"}}])
    assert [c.parent for c in children.callback.callbacks] == [children, children]
