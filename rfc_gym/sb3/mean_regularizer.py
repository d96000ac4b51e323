"""The residual regulariser, applied to the policy's mean residual as well as to its samples.

RFC keeps the residual small with the reward term ``w_reg · r_reg``, ``r_reg = exp(−k ‖η‖²)``
(η: the wrench in the paper's units, N / 100). The policy gradient only sees that term through
the sampled actions, so its pull on the *mean* residual is what survives the exploration noise:

* with the paper's unit (×100 N per action unit, std 0.1 = 10 N of noise) the noise costs r_reg
  little and the pull is there, but the policy learns to use the residual too slowly
  (BENCHMARKS.md: 2 N after 1.75 M samples, no completion);
* with our default unit (×1000, std 0.1 = 100 N of noise, six components) the noise alone makes
  ``E[r_reg] ≈ 3⁻³ exp(−‖μ‖²/3)``: 27 times flatter, and the policy's estimate of its gradient is
  lost in the tracking reward's. Nothing then pulls back a residual the tracking does not need:
  the eighth session's cartwheel policy pushes 130–250 N forward (world x) while it stands,
  where its legs hold against the push, and its mean residual is 126 N (the original: 20.6 N).

:class:`ResidualMeanPenalty` adds the pull back without touching the exploration: each PPO update
also minimises ``w · k ‖η(μ(s))‖²`` per sample (``μ``: the policy's mean action; ``k``: the
regulariser's ``k_r`` or ``k_f``), the regulariser's exponent at the mean. It is a per-step cost in
reward units: SB3 normalises each mini-batch's advantages to unit std, so the term is divided by
the std of the rollout's advantages (reward units), and ``w = w_reg = 0.1`` gives it the weight
the paper's ``w_reg · r_reg ≈ w_reg (1 − k ‖η‖²)`` has near zero residual (``torque_weight``
scales the torque components' share of ``‖η‖²``; 1, the default, is the paper's). Its gradient is
deterministic and grows with the residual, where ``exp`` flattens out, so a residual that buys no
tracking is driven back to zero while one the tracking needs stays if it is worth more than its
cost. The sampled ``w_reg · r_reg`` reward stays as it is.

``form="magnitude"`` penalises the wrench's *lengths* instead, ``w (‖F(μ)‖ + t ‖T(μ)‖)`` per step
in paper units (smoothed within 1 N of zero, :meth:`RFCPolicy.set_mean_penalty`), the quantity
the imitation targets measure (mean residual |F| over a clip). The squared form's cost of a
residual grows with its square, so a short burst costs far more than a steady push with the same
mean: a backflip's landing, which a few frames of 200–250 N can cushion (the ``ff`` preset's
policy does), costs ~20 times more there than the same mean force spread over the clip; the
magnitude form costs both alike.

The unit follows the env's ``residual_scale`` at every update (also under
:class:`~rfc_gym.sb3.residual_scale_schedule.ResidualScaleSchedule`); contact points (RFC-Explicit)
are not penalised here (their 0.1 noise costs r_reg little). Logged: ``rfc/mean_penalty`` (the
term per sample, loss units, mean over the update's mini-batches) and ``rfc/mean_penalty_coef``.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.envs.residual import residual_wrench_indices, residual_wrench_is_torque
from rfc_gym.sb3.progress import TargetClock
from rfc_gym.sb3.ramps import check_window, linear_ramp
from rfc_gym.sb3.vec_regularizer import find_vec_regularizer, require_residual, residual_scale_of
from rfc_gym.wrappers.residual_regularizer import DEFAULT_K_F, DEFAULT_K_R, DEFAULT_W_REG, PAPER_WRENCH_UNIT

__all__ = ["FORMS", "MAGNITUDE_EPS", "ResidualMeanPenalty"]

#: Forms of the penalty: ``w k ‖η‖²`` and ``w (‖F‖ + t ‖T‖)`` (η, F, T in the paper's N / 100).
FORMS = ("squared", "magnitude")
#: The magnitude form's smoothing of a vector's length near zero, in the paper's units (1 N).
MAGNITUDE_EPS = 0.01
#: Floor on the advantages' std (reward units), so a rollout with (near) constant advantages
#: cannot blow the penalty up.
_MIN_ADVANTAGE_STD = 1e-3


class ResidualMeanPenalty(BaseCallback):
    """Penalise the policy's mean residual wrench in every PPO update (see the module docstring).

    :param weight: weight of the per-step cost ``k ‖η(μ)‖²`` in reward units (default 0.1, the
        paper's ``w_reg``).
    :param start: samples (training timesteps) before which the penalty is off.
    :param ramp_end: samples at which the weight reaches ``weight``, rising linearly from 0 at
        ``start`` (None: the full weight from ``start`` on).
    :param torque_weight: factor on the torque components' weight (1: the paper's ``‖η‖²`` over
        force and torque alike). Below 1 the policy is pushed to take the help it needs as torque
        rather than force: the cartwheel's reference needs almost no root force once the root
        torque is free (inverse dynamics: 1.4 N with 74 N·m, against 35 N with 44 N·m when both
        cost the same; BENCHMARKS.md "Twelfth session").
    :param form: ``"squared"`` (``w k ‖η‖²``, the regulariser's exponent; the default) or
        ``"magnitude"`` (``w (‖F‖ + torque_weight ‖T‖)``, per paper unit of length; module docstring).
    :param after: an imitation target (e.g. ``"completes"``): ``start`` and ``ramp_end`` count from
        the run's first evaluation that met it, and the penalty is off until then
        (:mod:`rfc_gym.sb3.progress`); None: from the run's start.
    """

    def __init__(
        self,
        weight: float = DEFAULT_W_REG,
        start: float = 0.0,
        ramp_end: float | None = None,
        torque_weight: float = 1.0,
        form: str = "squared",
        after: str | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"ResidualMeanPenalty: weight must be a finite cost >= 0 (reward units), got {weight!r}.")
        if not math.isfinite(start):
            raise ValueError(f"ResidualMeanPenalty: start must be a sample count >= 0, got {start!r}.")
        self.start, self.ramp_end = check_window(
            "ResidualMeanPenalty", start, start if ramp_end is None else ramp_end, ("start", "ramp_end")
        )
        if not (math.isfinite(torque_weight) and torque_weight >= 0):
            raise ValueError(
                f"ResidualMeanPenalty: torque_weight must be a finite factor >= 0, got {torque_weight!r}."
            )
        if form not in FORMS:
            raise ValueError(f"ResidualMeanPenalty: form must be one of {FORMS}, got {form!r}.")
        self.form = form
        self.clock = TargetClock("ResidualMeanPenalty", after)
        self.weight = float(weight)
        self.torque_weight = float(torque_weight)
        self._indices: th.Tensor | None = None
        self._factors: th.Tensor | None = None
        self._k = DEFAULT_K_R

    def weight_at(self, samples: float) -> float:
        """The weight (reward units) of the update after ``samples`` training samples."""
        if samples < self.start:
            return 0.0
        return linear_ramp(samples, self.start, self.ramp_end, 0.0, self.weight) if self.ramp_end > self.start else self.weight

    def follow_evaluation(self, evaluation: object) -> None:
        """Use this ImitationEvalCallback for ``after`` (default: the one training the model)."""
        self.clock.attach(evaluation)

    def _on_training_start(self) -> None:
        self.clock.check(self.model)
        mode, num_joint, num_bodies = require_residual(self.training_env, "ResidualMeanPenalty")
        policy = self.model.policy
        if not hasattr(policy, "set_mean_penalty"):
            raise ValueError(
                "ResidualMeanPenalty needs a policy with set_mean_penalty (rfc_gym.sb3.policy.RFCPolicy); "
                f"{type(policy).__name__} has none."
            )
        self._indices = th.as_tensor(residual_wrench_indices(mode, num_joint, num_bodies))
        is_torque = residual_wrench_is_torque(mode, num_joint, num_bodies)
        self._factors = th.as_tensor(np.where(is_torque, self.torque_weight, 1.0), dtype=th.float32)
        env = find_vec_regularizer(self.training_env)
        # The regulariser's own k when it is a vector wrapper; the paper's otherwise.
        if mode == "implicit":
            self._k = env.k_r if env is not None else DEFAULT_K_R
        else:
            self._k = env.k_f if env is not None else DEFAULT_K_F

    def _on_rollout_start(self) -> None:
        stats = self.model.policy.pop_mean_penalty_stats()
        if stats:  # the update that just ran
            self.logger.record("rfc/mean_penalty", float(np.mean(stats)))

    def _on_rollout_end(self) -> None:
        # Called after the rollout's advantages are computed and before the update that uses them.
        assert self._indices is not None
        policy = self.model.policy
        samples = self.clock.samples(self.num_timesteps)
        weight = 0.0 if samples is None else self.weight_at(samples)
        self.logger.record("rfc/mean_penalty_weight", weight)
        if weight == 0.0:
            policy.set_mean_penalty(None)
            return
        scale = residual_scale_of(self.training_env) or PAPER_WRENCH_UNIT
        advantage_std = max(float(np.std(self.model.rollout_buffer.advantages)), _MIN_ADVANTAGE_STD)
        unit = scale / PAPER_WRENCH_UNIT  # action unit -> the paper's eta
        if self.form == "squared":  # per action unit²
            coef = weight * self._k * unit**2 / advantage_std
            policy.set_mean_penalty(self._indices, coef * self._factors)
        else:  # per action unit of length
            coef = weight * unit / advantage_std
            policy.set_mean_penalty(self._indices, coef * self._factors, magnitude_eps=MAGNITUDE_EPS / unit)
        self.logger.record("rfc/mean_penalty_coef", coef)

    def _on_training_end(self) -> None:
        self.model.policy.set_mean_penalty(None)

    def _on_step(self) -> bool:
        return True
