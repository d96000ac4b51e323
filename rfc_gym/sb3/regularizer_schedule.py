"""The residual regulariser's weight w_reg, ramped over training (a callback).

The paper's w_reg = 0.1 puts at most 0.1 per step on keeping the residual small, against an
imitation reward of up to 1. Measured on the cartwheel (BENCHMARKS.md, "Annealing late"), a policy
that found the residual under 100 N of exploration kept 129 N of it when the noise was annealed to
the paper's 10 N: r_reg = exp(−k_r ‖η‖²) rose from 0.016 to 0.19, and at w_reg = 0.1 the whole
regulariser was worth less per step than the tracking the residual buys.
:class:`RegularizerWeightSchedule` raises w_reg linearly from ``start_w`` to ``end_w`` between
``ramp_start`` and ``ramp_end`` samples. Use it with the noise anneal: under 100 N of noise r_reg
is ≈ e⁻⁶ for every sample, and no weight would give it a gradient.

Measured (BENCHMARKS.md, seventh session, variant ``strong_reg``: the noise 100 → 10 N and w_reg
0.1 → 1.0 over 1.5–3 M samples, held to 5 M): the frame-0 residual fell to 88 N (late anneal
alone: 129 N) and the root-relative MPJPE rose to 83 mm (72 mm); still 4× the original's 20.6 N.

The weight is set at the start of each rollout, so each rollout's rewards (and the advantages PPO
computes from them) use one weight; ``rfc/w_reg`` is logged. It works on the regulariser of
``rfc-gym train`` (:class:`~rfc_gym.sb3.vec_regularizer.VecResidualRegularizer`, on the vector
env) and on RL Zoo's (:class:`~rfc_gym.wrappers.residual_regularizer.ResidualRegularizer`, one per
sub-env, through Gymnasium's ``set_wrapper_attr``).
"""

from __future__ import annotations

import math

from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.sb3.ramps import check_window, linear_ramp
from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer, find_vec_regularizer
from rfc_gym.wrappers.residual_regularizer import DEFAULT_W_REG, ResidualRegularizer

__all__ = ["RegularizerWeightSchedule"]


class RegularizerWeightSchedule(BaseCallback):
    """Ramp the regulariser's weight w_reg linearly over training.

    :param start_w: w_reg until ``ramp_start`` samples (the paper's 0.1).
    :param end_w: w_reg from ``ramp_end`` samples on.
    :param ramp_start, ramp_end: samples (training timesteps) between which w_reg goes linearly.
    """

    def __init__(
        self,
        start_w: float = DEFAULT_W_REG,
        end_w: float = 1.0,
        ramp_start: float = 2.5e6,
        ramp_end: float = 4e6,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        for name, value in (("start_w", start_w), ("end_w", end_w)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"RegularizerWeightSchedule: {name} must be a finite weight >= 0, got {value!r}.")
        self.ramp_start, self.ramp_end = check_window(
            "RegularizerWeightSchedule", ramp_start, ramp_end, ("ramp_start", "ramp_end")
        )
        self.start_w, self.end_w = float(start_w), float(end_w)
        self._vec: VecResidualRegularizer | None = None

    def weight_at(self, samples: float) -> float:
        """w_reg after ``samples`` training samples."""
        return linear_ramp(samples, self.ramp_start, self.ramp_end, self.start_w, self.end_w)

    def _on_training_start(self) -> None:
        env = find_vec_regularizer(self.training_env)
        self._vec = env
        if env is None:
            try:
                wrapped = all(self.training_env.env_is_wrapped(ResidualRegularizer))
            except (NotImplementedError, AttributeError):
                wrapped = False
            if not wrapped:
                raise ValueError(
                    "RegularizerWeightSchedule needs the residual regulariser on the training env "
                    "(env_wrapper: rfc_gym.wrappers.residual_regularizer.ResidualRegularizer in the YAML entry); "
                    "this one has none."
                )

    def _on_rollout_start(self) -> None:
        w = self.weight_at(self.num_timesteps)
        if self._vec is not None:
            self._vec.w_reg = w
        else:
            self.training_env.env_method("set_wrapper_attr", "w_reg", w)
        self.logger.record("rfc/w_reg", w)

    def _on_step(self) -> bool:
        return True
