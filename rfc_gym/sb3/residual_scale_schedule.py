"""A curriculum on the residual's range: the wrench unit shrinks over training (a callback).

The default RFC-Implicit recipe learns fast because its residual is big: ×1000 N (N·m) per action
unit in a ±1 Box, so PPO's fixed std 0.1 explores with 100 N. The policy then keeps leaning on it:
the seventh session's cartwheel policy applied 153 N on average (the original RFC: 20.6 N), most
of it a 150–260 N forward push (world x) while it stands and winds up, the momentum the clip needs. The regulariser
r_reg = exp(−k_r ‖η‖²) is flat out there, so neither a heavier w_reg nor annealing the noise took
the residual below ~90 N (BENCHMARKS.md, sixth and seventh sessions).

:class:`ResidualScaleSchedule` takes the range away instead: the env's ``residual_scale`` goes
geometrically from ``start_scale`` to ``end_scale`` between ``ramp_start`` and ``ramp_end``
samples and stays there, so the same action buys less and less force and the joints must take
over. The policy's distribution does not change (the std stays 0.1 action units), so, unlike the
noise anneal, PPO's probability ratios are not inflated by a shrinking std; the noise in newtons
shrinks with the unit. The scale is set at the start of each rollout, on every sub-env; the
residual regulariser (which penalises the wrench in the paper's ×100 units) follows it, and
``rfc/residual_scale`` is logged.

Evaluations follow the training env: :class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback`
evaluates with the training env's current scale, and ``rfc-gym train`` records it in the run's
manifest (``eval_env_kwargs``), which ``rfc-gym eval RUN`` and ``rfc-gym model`` use. An RL Zoo
run records only its constructor kwargs: evaluate it with ``residual_scale`` = ``end_scale``.
"""

from __future__ import annotations

import math

from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.sb3.ramps import check_window, geometric_ramp
from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer, find_vec_regularizer, require_residual, residual_scale_of
from rfc_gym.wrappers.residual_regularizer import PAPER_WRENCH_UNIT, ResidualRegularizer

__all__ = ["ResidualScaleSchedule"]


class ResidualScaleSchedule(BaseCallback):
    """Shrink the residual wrench's unit (N or N·m per action unit) geometrically over training.

    :param end_scale: the unit from ``ramp_end`` samples on (e.g. 100: the paper's ×100).
    :param start_scale: the unit until ``ramp_start``; None: the training env's own
        (its ``residual_scale`` kwarg).
    :param ramp_start, ramp_end: samples (training timesteps) between which the unit goes
        geometrically from ``start_scale`` to ``end_scale``.
    """

    def __init__(
        self,
        end_scale: float = 100.0,
        start_scale: float | None = None,
        ramp_start: float = 1.5e6,
        ramp_end: float = 3.5e6,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        for name, value in (("end_scale", end_scale), ("start_scale", start_scale)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"ResidualScaleSchedule: {name} must be a positive unit (N or N·m per action unit), got {value!r}."
                )
        self.ramp_start, self.ramp_end = check_window(
            "ResidualScaleSchedule", ramp_start, ramp_end, ("ramp_start", "ramp_end")
        )
        self.end_scale = float(end_scale)
        self.start_scale = float(start_scale) if start_scale is not None else None
        self._vec_regularizer: VecResidualRegularizer | None = None
        self._per_env_regularizer = False

    def scale_at(self, samples: float) -> float:
        """The wrench unit (N or N·m per action unit) after ``samples`` training samples."""
        assert self.start_scale is not None, "the start scale is read from the env at training start"
        return geometric_ramp(samples, self.ramp_start, self.ramp_end, self.start_scale, self.end_scale)

    def _on_training_start(self) -> None:
        require_residual(self.training_env, "ResidualScaleSchedule")
        if self.start_scale is None:
            # On --resume the env is built afresh with its kwargs, so this is still the start unit.
            self.start_scale = residual_scale_of(self.training_env)
            if self.start_scale is None or self.start_scale <= 0:
                raise ValueError(
                    f"ResidualScaleSchedule cannot read a positive residual_scale from the training env (got "
                    f"{self.start_scale!r}); give start_scale."
                )
        env = find_vec_regularizer(self.training_env)
        self._vec_regularizer = env
        if env is None:
            try:
                self._per_env_regularizer = all(self.training_env.env_is_wrapped(ResidualRegularizer))
            except (NotImplementedError, AttributeError):
                self._per_env_regularizer = False

    def _on_rollout_start(self) -> None:
        scale = self.scale_at(self.num_timesteps)
        self.training_env.env_method("set_residual_scale", scale)
        # The regulariser penalises the wrench in the paper's units (×100 per unit); keep it on
        # the physical force, not on the action.
        unit = scale / PAPER_WRENCH_UNIT
        if self._vec_regularizer is not None:
            self._vec_regularizer.wrench_unit = unit
        elif self._per_env_regularizer:
            self.training_env.env_method("set_wrapper_attr", "wrench_unit", unit)
        self.logger.record("rfc/residual_scale", scale)

    def _on_step(self) -> bool:
        return True
