"""Schedules that start on the policy's progress instead of at fixed sample counts.

The recipe's schedules (:class:`~rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty`,
:class:`~rfc_gym.sb3.exploration.ResidualStdSchedule`) count their windows in training samples
from the run's start. With ``after=TARGET`` they count them from the run's first periodic
evaluation that met an imitation target (:data:`~rfc_gym.sb3.eval_callback.TARGET_KEYS`, e.g.
``"completes"``: the policy reached the clip's last frame from frame 0), and hold their
before-the-window value until then. Why: the backflip's landing is learnt only while the mean
residual is free to grow (BENCHMARKS.md, "Fourteenth session"); a penalty that starts at a fixed
0.5 M samples holds it down before the policy has found the landing, where the cartwheel had
long completed by then.

The evaluation is the run's :class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback`: a schedule
finds the one training the same model (:func:`~rfc_gym.sb3.eval_callback.evaluation_of`), in
``rfc-gym train`` and under RL Zoo alike (which builds each callback of a YAML entry on its own),
unless one was handed to it (``follow_evaluation``). On ``--resume`` the evaluation reloads the
run's earlier records, so the anchor survives a restart.
"""

from __future__ import annotations

from typing import Any

from rfc_gym.sb3.eval_callback import TARGET_KEYS, evaluation_of, first_crossings

__all__ = ["TargetClock"]


class TargetClock:
    """Training samples since the run first met ``after`` (or since the run's start: None).

    :param owner: the schedule's name, for error messages.
    :param after: an imitation target key, or None for plain sample counts.
    """

    def __init__(self, owner: str, after: str | None) -> None:
        if after is not None and after not in TARGET_KEYS:
            raise ValueError(
                f"{owner}: after must be an imitation target ({', '.join(TARGET_KEYS)}) or None, got {after!r}."
            )
        self.owner = owner
        self.after = after
        self._evaluation: Any = None

    def attach(self, evaluation: Any) -> None:
        """The run's ImitationEvalCallback (anything with ``records``: its evaluations so far)."""
        self._evaluation = evaluation

    def check(self, model: Any = None) -> None:
        """At training start: an anchored schedule needs the run's evaluation (if none was
        attached, the one training ``model``)."""
        if self.after is None:
            return
        if self._evaluation is None and model is not None:
            self._evaluation = evaluation_of(model)
        if self._evaluation is None:
            raise ValueError(
                f"{self.owner}(after={self.after!r}) counts its samples from the run's first evaluation that met "
                f"{self.after!r}, and this run has none: train with periodic evaluation on (rfc-gym train "
                "--eval-every >= 1; under RL Zoo, rfc_gym.sb3.eval_callback.ImitationEvalCallback among the "
                "entry's callbacks), or a recipe without after= (e.g. rfc-gym train --preset none: the env's "
                "entry instead of the backflip's own or preset after_completion)."
            )

    def anchor(self) -> int | None:
        """Samples at which ``after`` was first met (0 without ``after``; None: not met yet)."""
        if self.after is None:
            return 0
        first = first_crossings(self._evaluation.records if self._evaluation is not None else [])[self.after]
        return None if first is None else int(first["samples"])

    def samples(self, num_timesteps: int) -> float | None:
        """``num_timesteps`` counted from the anchor; None while ``after`` is not met."""
        start = self.anchor()
        return None if start is None else float(num_timesteps - start)
