"""The residual as a constrained quantity: penalty weights that each clip's own evaluations set.

RFC's residual must help the humanoid where its joints cannot (a backflip's landing, a
cartwheel's support on the hands) and stay small. How much help a clip needs is a property of
the clip, so no fixed schedule serves every clip: a penalty that starts at a fixed sample count
holds a backflip's residual down before its landing is learnt, and one that starts at the first
completion crushes a cartwheel's residual while its path is still far from the reference.

:class:`ResidualBudget` treats the mean residual force and torque as constraints,
``|F| <= force_n`` and ``|T| <= torque_nm`` on the frame-0 evaluation (mean over the episode's
steps, N and N·m, world frame), and gives each a multiplier ``w`` (reward units per step per
paper unit, 100 N or 100 N·m) that every PPO update applies to the policy's *mean* residual:
``w_F |F(μ)| + w_T |T(μ)|`` (the magnitude form of :func:`~rfc_gym.sb3.schedules.apply_mean_penalty`).
After each evaluation of its parent
:class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback` (SB3's ``callback_after_eval``):

* the *tracking level* of an evaluation is 0 when it falls, 1 when it completes and 2 when it
  also succeeds (every body within 0.5 m of the reference throughout; world-reward clips only, as
  the heading-frame reward does not ask for the world path). Tracking *slips* when an evaluation
  falls after the clip was first completed, and *holds* otherwise: a clip at the edge of success
  (a backflip 0.2-0.3 m off its path) loses and regains it from one evaluation to the next, and
  counting each loss as a slip halves the weights faster than they rise, so the residual is
  never pressed (a backflip's force stays at 84-121 N over 0.45 M samples);
* until the clip is first completed from frame 0 the weights are 0: the residual is free, so the
  policy can find what the joints cannot do;
* from the first completion the budgets are ``loose`` times larger and tighten geometrically to
  ``force_n`` / ``torque_nm`` over ``tighten`` samples, or at once when the clip first succeeds:
  a clip whose path is still far from the reference keeps the help it tracks with (a cartwheel
  whose residual is pressed to 0.5 N from its first completion, 0.58 m off its path, stays 0.3-0.6
  m off through 2.25 M samples), and one that tracks needs no more than the budget;
* while tracking holds, a weight whose quantity is over its budget rises by ``rise`` (from
  ``weight_start``), one under its budget relaxes by ``relax``; when tracking slips both fall by
  ``fall``. Each clip's balance between help and size is thus found by the run, not set per clip;
* a weight whose quantity already fell by ``pace`` or more since the previous evaluation holds
  instead of rising: the policy's answer to a weight lags it by a few updates, and a weight that
  kept rising meanwhile overshoots (a backflip whose force went 63 → 41 N in one evaluation at
  a rising weight dropped to 17 N in the next and lost its landing);
* the force is pressed first: while the force is over its budget the torque counts as within
  its own, so the torque may stand in for force the policy gives up (a backflip lands on ~90 N·m
  of root torque once its root force is gone) and is pressed once the force meets its budget;
* over the same window the residual's exploration noise falls geometrically from ``start_std``
  to ``end_std`` (action units): 100 N of noise scatters a body by ~0.5 m/s over a clip once it
  tracks, and it flattens the sampled regulariser ``r_reg`` so that only the mean penalty pulls.

The state is a function of the parent's records, each of which carries it (``residual_budget``),
so ``--resume`` continues from the last record. Logged: ``rfc/budget_weight_force``,
``rfc/budget_weight_torque``, ``rfc/residual_std``, ``rfc/mean_penalty``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.envs.residual import residual_wrench_indices, residual_wrench_is_torque
from rfc_gym.sb3.schedules import Ramp, apply_mean_penalty, check_policy, set_wrench_std
from rfc_gym.sb3.vec_regularizer import require_residual

__all__ = ["ResidualBudget", "RECORD_KEY"]

#: Key of the controller's state in each evaluation record: ``{"weight_force", "weight_torque",
#: "best_level", "completed_at", "force_n", "torque_nm"}`` (JSON-able; the last two are the
#: evaluation's own residual, N and N·m, that the next one's ``pace`` compares with).
RECORD_KEY = "residual_budget"


def _positive(owner: str, name: str, value: float, above_one: bool = False) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > (1.0 if above_one else 0.0)):
        raise ValueError(f"{owner}: {name} must be a finite number > {1 if above_one else 0}, got {value!r}.")
    return value


class ResidualBudget(BaseCallback):
    """Penalty weights on the mean residual set from the run's evaluations (module docstring).

    Use it as the ``callback_after_eval`` of an ImitationEvalCallback (it reads
    ``self.parent.records``); the parent forwards the rollout events to it.

    :param force_n: budget of the mean residual force over an evaluation episode, N (summed over
        RFC-Explicit's residual bodies).
    :param torque_nm: budget of the mean residual torque, N·m (per residual body).
    :param loose: factor on both budgets at the first completion.
    :param tighten: samples from the first completion over which the factor falls to 1 and the
        exploration noise to ``end_std``.
    :param weight_start: the weights' first non-zero value (reward units per step per 100 N or
        100 N·m).
    :param weight_max: the weights' ceiling. At 0.8, 100 N of mean residual costs 0.8 per step,
        most of what a step of imitation earns (at most 1); higher, a weight crushes the residual
        faster than the policy can replace its help (a jump kick's torque pressed at 1.28 fell from
        67 to 33 N·m in one evaluation, and the clip was not completed again in the 0.5 M samples
        that followed).
    :param rise, relax, fall: factors > 1 by which a weight grows (holds, over budget), shrinks
        (holds, under budget) and falls (tracking slips) after an evaluation.
    :param pace: fraction in (0, 1): a quantity that fell by at least this much since the previous
        evaluation keeps its weight where it is instead of raising it.
    :param start_std, end_std: exploration std of the wrench dimensions (action units) before the
        first completion and from ``tighten`` samples after it.
    """

    def __init__(
        self,
        force_n: float = 10.0,
        torque_nm: float = 45.0,
        loose: float = 3.0,
        tighten: float = 500_000,
        weight_start: float = 0.1,
        weight_max: float = 0.8,
        rise: float = 1.5,
        relax: float = 1.25,
        fall: float = 2.0,
        pace: float = 0.15,
        start_std: float = 0.1,
        end_std: float = 0.03,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        owner = "ResidualBudget"
        self.force_n = _positive(owner, "force_n", force_n)
        self.torque_nm = _positive(owner, "torque_nm", torque_nm)
        if not (math.isfinite(loose) and loose >= 1):
            raise ValueError(f"{owner}: loose must be a factor >= 1 on the budgets, got {loose!r}.")
        if not (math.isfinite(tighten) and tighten >= 0):
            raise ValueError(f"{owner}: tighten must be a sample count >= 0, got {tighten!r}.")
        self.looseness = Ramp(float(loose), 1.0, 0.0, float(tighten), "geometric", owner)
        self.weight_start = _positive(owner, "weight_start", weight_start)
        self.weight_max = _positive(owner, "weight_max", weight_max)
        if self.weight_max < self.weight_start:
            raise ValueError(f"{owner}: weight_max {weight_max!r} is below weight_start {weight_start!r}.")
        self.rise = _positive(owner, "rise", rise, above_one=True)
        self.relax = _positive(owner, "relax", relax, above_one=True)
        self.fall = _positive(owner, "fall", fall, above_one=True)
        if not (math.isfinite(pace) and 0 < pace < 1):
            raise ValueError(f"{owner}: pace must be a fraction in (0, 1), got {pace!r}.")
        self.pace = float(pace)
        self.noise = Ramp(_positive(owner, "start_std", start_std), _positive(owner, "end_std", end_std),
                          0.0, float(tighten), "geometric", owner)
        self.state: dict[str, Any] = {"weight_force": 0.0, "weight_torque": 0.0, "best_level": 0, "completed_at": None,
                                      "force_n": None, "torque_nm": None}
        self._indices: th.Tensor | None = None
        self._is_torque: np.ndarray | None = None
        self._world = True

    # ------------------------------------------------------------------ the rule
    def level(self, frame0: dict[str, Any]) -> int:
        """Tracking level of a frame-0 evaluation: 0 falls, 1 completes, 2 also succeeds (world reward)."""
        if not frame0.get("completed"):
            return 0
        return 2 if self._world and frame0.get("success") else 1

    def _step_weight(self, weight: float, holds: bool, value: float | None, before: float | None,
                     budget: float) -> float:
        if not holds:
            weight /= self.fall
        elif value is not None and value > budget:
            if before is None or value > (1.0 - self.pace) * before:
                weight = max(weight * self.rise, self.weight_start)
        else:
            weight /= self.relax
        weight = min(weight, self.weight_max)
        return weight if weight >= 0.01 * self.weight_start else 0.0

    def budget_factor(self, state: dict[str, Any], samples: int) -> float:
        """The factor on both budgets for an evaluation at ``samples`` (module docstring)."""
        if state["best_level"] >= 2 or state["completed_at"] is None:
            return 1.0
        return self.looseness.at(samples - state["completed_at"])

    def update(self, record: dict[str, Any]) -> dict[str, Any]:
        """Apply one evaluation record to the state (the rule of the module docstring)."""
        frame0 = record.get("frame0") or {}
        level = self.level(frame0)
        state = dict(self.state)
        if level == 0 and state["best_level"] == 0:
            return state
        if state["completed_at"] is None:
            state["completed_at"] = int(record["samples"])
        holds = level >= 1
        state["best_level"] = max(state["best_level"], level)
        factor = self.budget_factor(state, int(record["samples"]))
        force = frame0.get("residual_force_total_n")
        torque = frame0.get("residual_torque_mean_nm")
        force_budget = factor * self.force_n
        # The torque is pressed only once the force meets its budget (module docstring).
        torque_budget = math.inf if force is not None and force > force_budget else factor * self.torque_nm
        state["weight_force"] = self._step_weight(
            state["weight_force"], holds, force, state.get("force_n"), force_budget)
        state["weight_torque"] = self._step_weight(
            state["weight_torque"], holds, torque, state.get("torque_nm"), torque_budget)
        state["force_n"], state["torque_nm"] = force, torque
        return state

    def std_at(self, samples: int) -> float:
        """Exploration std of the wrench (action units) for a rollout starting at ``samples``."""
        anchor = self.state["completed_at"]
        return self.noise.a if anchor is None else self.noise.at(samples - anchor)

    # ------------------------------------------------------------------ SB3 hooks
    def _init_callback(self) -> None:
        if self.parent is None or not hasattr(self.parent, "records"):
            raise ValueError(
                "ResidualBudget reads the run's evaluations: give it as callback_after_eval of "
                "rfc_gym.sb3.eval_callback.ImitationEvalCallback, not on its own."
            )

    def _on_training_start(self) -> None:
        mode, num_joint, num_bodies = require_residual(self.training_env, "ResidualBudget")
        check_policy(self.model, "ResidualBudget")
        self._indices = th.as_tensor(residual_wrench_indices(mode, num_joint, num_bodies))
        self._is_torque = residual_wrench_is_torque(mode, num_joint, num_bodies)
        self._world = self.parent.reward_kind() == "world"
        # The state as the run's last evaluation left it (a resumed run's records are reloaded).
        for record in reversed(self.parent.records):
            if RECORD_KEY in record:
                self.state = dict(record[RECORD_KEY])
                break

    def _on_step(self) -> bool:
        # Called by the parent after each evaluation, with its new record last.
        record = self.parent.records[-1]
        self.state = self.update(record)
        record[RECORD_KEY] = dict(self.state)
        return True

    def _on_rollout_start(self) -> None:
        assert self._indices is not None
        stats = self.model.policy.pop_mean_penalty_stats()
        if stats:  # the update that just ran
            self.logger.record("rfc/mean_penalty", float(np.mean(stats)))
        std = self.std_at(self.model.num_timesteps)
        set_wrench_std(self.model, self._indices, std)
        self.logger.record("rfc/residual_std", std)

    def _on_rollout_end(self) -> None:
        # After the rollout's advantages are computed, before the update that uses them.
        self._apply_penalty()

    def _apply_penalty(self) -> None:
        """Hand the policy this update's penalty (none while both weights are 0)."""
        assert self._indices is not None and self._is_torque is not None
        w_force, w_torque = self.state["weight_force"], self.state["weight_torque"]
        self.logger.record("rfc/budget_weight_force", w_force)
        self.logger.record("rfc/budget_weight_torque", w_torque)
        if w_force == 0.0 and w_torque == 0.0:
            self.model.policy.set_mean_penalty(None)
            return
        apply_mean_penalty(self.model, self._indices, np.where(self._is_torque, w_torque, w_force), "magnitude")

    def _on_training_end(self) -> None:
        self.model.policy.set_mean_penalty(None)
