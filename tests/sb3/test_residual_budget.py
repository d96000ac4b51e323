"""The residual budget (``rfc_gym.sb3.residual_budget``): its rule on hand-made evaluation records
(weights worked out by hand below), its composition under ImitationEvalCallback (SB3's
``callback_after_eval`` / ``parent``), and a tiny real run that resumes from its records."""

from __future__ import annotations

import math

import pytest
import torch as th

pytest.importorskip("stable_baselines3")

from rfc_gym.sb3.eval_callback import ImitationEvalCallback, build_callback, read_evaluations  # noqa: E402
from rfc_gym.sb3.residual_budget import RECORD_KEY, ResidualBudget  # noqa: E402
from rfc_gym.sb3.train import train  # noqa: E402
from conftest import tiny_train_config as tiny  # noqa: E402


def record(samples, completed=True, success=False, force=20.0, torque=30.0):
    return {"samples": samples, "frame0": {
        "completed": completed, "success": success,
        "residual_force_total_n": force, "residual_torque_mean_nm": torque}}


def run_rule(budget: ResidualBudget, records):
    out = []
    for r in records:
        budget.state = budget.update(r)
        out.append((budget.state["weight_force"], budget.state["weight_torque"], budget.state["best_level"]))
    return out


def test_weights_stay_zero_until_the_first_completion():
    budget = ResidualBudget(force_n=10, torque_nm=40)
    steps = run_rule(budget, [record(0, completed=False, force=80), record(50_000, completed=False, force=90)])
    assert steps == [(0.0, 0.0, 0), (0.0, 0.0, 0)]
    assert budget.state["completed_at"] is None
    assert budget.std_at(100_000) == 0.1  # the noise is not annealed yet either


def test_rise_relax_and_fall_by_hand():
    budget = ResidualBudget(force_n=10, torque_nm=40, loose=1.0, weight_start=0.1, rise=1.5, relax=1.25, fall=2.0)
    steps = run_rule(budget, [
        record(100_000, force=20, torque=30),   # completes: force over budget starts at 0.1; torque under stays 0
        record(150_000, force=19, torque=50),   # holds: force fell 5 % only, 0.1 * 1.5; torque waits for the force
        record(200_000, force=5, torque=50),    # force under -> 0.15 / 1.25; force met, torque over: starts at 0.1
        record(250_000, completed=False),       # slips below level 1: both halve
    ])
    expected = [(0.1, 0.0, 1), (0.15, 0.0, 1), (0.12, 0.1, 1), (0.06, 0.05, 1)]
    for got, want in zip(steps, expected):
        assert got[0] == pytest.approx(want[0]) and got[1] == pytest.approx(want[1]) and got[2] == want[2]
    assert budget.state["completed_at"] == 100_000
    assert (budget.state["force_n"], budget.state["torque_nm"]) == (20.0, 30.0)  # the last evaluation's


def test_a_weight_holds_while_its_quantity_falls_at_pace():
    budget = ResidualBudget(force_n=10, torque_nm=40, loose=1.0, weight_start=0.1, rise=1.5, pace=0.15)
    steps = run_rule(budget, [
        record(0, force=40, torque=200),   # 0.1; the torque is far over its budget but waits for the force
        record(1, force=30, torque=200),   # fell 25 % >= 15 %: held at 0.1
        record(2, force=28, torque=200),   # fell 6.7 %: 0.15
        record(3, force=27, torque=200),   # fell 3.6 %: 0.225
        record(4, force=9, torque=200),    # under its budget: 0.225 / 1.25; the torque starts
        record(5, force=9, torque=160),    # the torque fell 20 %: held
    ])
    assert [s[0] for s in steps] == pytest.approx([0.1, 0.1, 0.15, 0.225, 0.18, 0.144])
    assert [s[1] for s in steps] == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.1, 0.1])


def test_success_raises_the_level_and_only_a_fall_is_a_slip():
    budget = ResidualBudget(force_n=10, torque_nm=40)  # success: the budgets at once, not loose
    steps = run_rule(budget, [
        record(0, success=True, force=20, torque=10),     # level 2 at once
        record(1, success=False, force=20, torque=10),    # completes without success: holds, rises
        record(2, completed=False, force=20, torque=10),  # falls: slips, halves
    ])
    assert steps[0] == (0.1, 0.0, 2)
    assert steps[1][0] == pytest.approx(0.15) and steps[1][2] == 2
    assert steps[2][0] == pytest.approx(0.075) and steps[2][2] == 2


def test_heading_frame_clips_do_not_ask_for_success():
    budget = ResidualBudget(force_n=10, torque_nm=40, loose=1.0)
    budget._world = False
    steps = run_rule(budget, [record(0, success=True, force=20), record(1, success=False, force=20)])
    assert [s[2] for s in steps] == [1, 1]
    assert steps[1][0] == pytest.approx(0.15)  # held: rose again


def test_weights_are_capped_and_vanish_when_tiny():
    budget = ResidualBudget(loose=1.0, weight_start=0.1, weight_max=0.2, rise=1.5, fall=2.0)
    steps = run_rule(budget, [record(i, force=50) for i in range(4)])
    assert [s[0] for s in steps] == pytest.approx([0.1, 0.15, 0.2, 0.2])
    run_rule(budget, [record(10 + i, completed=False) for i in range(5)])  # 0.2 / 2**5 = 0.00625 >= 0.001
    assert budget.state["weight_force"] == pytest.approx(0.00625)
    run_rule(budget, [record(20 + i, completed=False) for i in range(3)])  # 0.00078 < 1 % of the start
    assert budget.state["weight_force"] == 0.0


def test_the_budgets_start_loose_and_tighten_until_the_clip_succeeds():
    budget = ResidualBudget(force_n=10, torque_nm=40, loose=4.0, tighten=1_000_000)
    assert budget.noise.end == 1_000_000  # the noise falls over the same window
    # 25 N at the first completion is under the loose 40 N budget: no penalty yet.
    run_rule(budget, [record(2_000_000, force=25, torque=10)])
    assert budget.state["weight_force"] == 0.0
    assert budget.budget_factor(budget.state, 2_500_000) == pytest.approx(2.0)  # halfway: sqrt(4)
    run_rule(budget, [record(2_500_000, force=25, torque=10)])  # over the 20 N of halfway
    assert budget.state["weight_force"] == pytest.approx(0.1)
    run_rule(budget, [record(3_500_000, force=22, torque=10)])  # past the window: 10 N
    assert budget.state["weight_force"] == pytest.approx(0.15)
    fresh = ResidualBudget(force_n=10, torque_nm=40, loose=4.0)
    run_rule(fresh, [record(0, force=25), record(1, success=True, force=24)])  # success: 10 N at once
    assert fresh.state["weight_force"] == pytest.approx(0.1)


def test_noise_falls_geometrically_from_the_first_completion():
    budget = ResidualBudget(start_std=0.1, end_std=0.025, tighten=200_000)
    run_rule(budget, [record(300_000, force=5)])
    assert budget.std_at(300_000) == pytest.approx(0.1)
    assert budget.std_at(400_000) == pytest.approx(0.05)  # halfway: sqrt(0.1 * 0.025)
    assert budget.std_at(900_000) == pytest.approx(0.025)


@pytest.mark.parametrize("kwargs, words", [
    ({"force_n": 0}, "force_n"), ({"torque_nm": math.inf}, "torque_nm"), ({"rise": 1.0}, "rise"),
    ({"loose": 0.5}, "loose"), ({"tighten": -1}, "tighten"), ({"pace": 1.0}, "pace"),
    ({"weight_start": 1.0, "weight_max": 0.5}, "weight_max"), ({"end_std": 0}, "end_std"),
])
def test_bad_settings_are_refused(kwargs, words):
    with pytest.raises(ValueError, match=words):
        ResidualBudget(**kwargs)


def test_it_composes_as_the_evaluations_child():
    parent = ImitationEvalCallback(
        every=1, callback_after_eval={"rfc_gym.sb3.residual_budget.ResidualBudget": {"force_n": 7}})
    assert isinstance(parent.callback, ResidualBudget) and parent.callback.parent is parent
    assert parent.callback.force_n == 7
    with pytest.raises(ValueError, match="callback_after_eval"):
        ResidualBudget().init_callback(model=None)
    with pytest.raises(ValueError, match="not a stable_baselines3.common.callbacks.BaseCallback"):
        build_callback({"rfc_gym.sb3.residual_budget.RECORD_KEY": {}})


def test_a_tiny_run_applies_the_penalty_and_resumes_from_its_records(cmu_env, tmp_path, monkeypatch):
    # Every evaluation counts as a completion (an untrained policy falls), so the rule runs from
    # the first one on.
    monkeypatch.setattr(ResidualBudget, "level", lambda self, frame0: 1)
    seen = []
    monkeypatch.setattr(ResidualBudget, "_on_rollout_end", lambda self: (
        ResidualBudget._apply_penalty(self), seen.append(self.model.policy._mean_penalty is not None)))
    out = tmp_path / "run"
    train(tiny(out, timesteps=64, eval_every=1))
    records = read_evaluations(out)
    assert [r["samples"] for r in records] == [0, 32, 64]
    states = [r[RECORD_KEY] for r in records]
    assert all(s["best_level"] == 1 and s["completed_at"] == 0 for s in states)
    assert states[0]["weight_force"] == pytest.approx(0.1) or records[0]["frame0"]["residual_force_total_n"] <= 10
    assert any(seen)  # the penalty reached the policy of some update
    result = train(tiny(out, timesteps=96, eval_every=1, resume=True))
    resumed = read_evaluations(out)
    assert [r["samples"] for r in resumed] == [0, 32, 64, 96]
    # The resumed rule started from the stored state: replaying the records by hand agrees.
    budget = ResidualBudget()
    budget.level = lambda frame0: 1  # as patched in the run
    for r in resumed:
        budget.state = budget.update(r)
        assert budget.state == r[RECORD_KEY]
    log_std = result.model.policy.log_std.detach()
    assert float(log_std[-1].exp()) < 0.1  # the wrench noise has started to fall
    assert th.isfinite(log_std).all()
