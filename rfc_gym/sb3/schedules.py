"""The recipe's schedules: values ramped over training samples, optionally counted from an event.

One idea, one spelling: a :class:`Ramp` goes from ``a`` to ``b`` between ``start`` and ``end``
samples (linearly or geometrically) and holds ``a`` before and ``b`` after. A schedule with
``after=TARGET`` counts its samples from its parent's first evaluation that met an imitation
target (``"completes"``: the policy reached the clip's last frame from frame 0; see
:data:`~rfc_gym.sb3.eval_callback.TARGET_KEYS`) and holds ``a`` until then. Such a schedule is
a ``callback_after_eval`` of the run's :class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback`
(SB3's composition: the child reads ``self.parent.records``), so on ``--resume`` the anchor
comes back with the reloaded records.

* :class:`ResidualMeanPenalty` penalises the policy's *mean* residual in every PPO update;
* :class:`ResidualStdSchedule` sets the exploration std of the residual wrench.

Both act on :class:`~rfc_gym.sb3.policy.RFCPolicy`. Why the mean: at the residual's default
unit (×1000 N per action unit, 100 N of noise at the fixed std 0.1) the sampled regulariser
``r_reg = exp(−k ‖η‖²)`` is flattened ~e⁻⁶ by the noise alone, so it no longer pulls back a
residual the tracking does not need (docs/design.md). The penalty's gradient on the mean is
deterministic and grows with the residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.envs.residual import residual_wrench_indices, residual_wrench_is_torque
from rfc_gym.sb3.eval_callback import TARGET_KEYS, first_crossings
from rfc_gym.sb3.vec_regularizer import find_vec_regularizer, require_residual, residual_body_names, residual_scale_of
from rfc_gym.wrappers.residual_regularizer import DEFAULT_K_F, DEFAULT_K_R, DEFAULT_W_REG, PAPER_WRENCH_UNIT

__all__ = [
    "FORMS",
    "MAGNITUDE_EPS",
    "Ramp",
    "ResidualMeanPenalty",
    "ResidualStdSchedule",
    "apply_mean_penalty",
    "check_policy",
    "set_wrench_std",
]

#: Forms of the mean penalty: ``w k ‖η‖²`` and ``w (‖F‖ + t ‖T‖)`` (η, F, T in the paper's N / 100).
FORMS = ("squared", "magnitude")
#: The magnitude form's smoothing of a vector's length near zero, in the paper's units (1 N).
MAGNITUDE_EPS = 0.01
#: Floor on the advantages' std (reward units), so near-constant advantages cannot blow a penalty up.
_MIN_ADVANTAGE_STD = 1e-3
_SHAPES = ("linear", "geometric")


@dataclass(frozen=True)
class Ramp:
    """``a`` until ``start`` samples, ``b`` from ``end`` on, linear or geometric in between.

    :param owner: the schedule's name, for error messages.
    """

    a: float
    b: float
    start: float = 0.0
    end: float = 0.0
    shape: str = "linear"
    owner: str = "Ramp"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and math.isfinite(self.end) and 0 <= self.start <= self.end):
            raise ValueError(f"{self.owner}: need 0 <= start <= end (samples), got {self.start!r}, {self.end!r}.")
        if self.shape not in _SHAPES:
            raise ValueError(f"{self.owner}: shape must be one of {_SHAPES}, got {self.shape!r}.")
        if self.shape == "geometric" and not (self.a > 0 and self.b > 0):
            raise ValueError(f"{self.owner}: a geometric ramp needs a, b > 0, got {self.a!r}, {self.b!r}.")

    def at(self, samples: float) -> float:
        """The value after ``samples`` samples of the ramp's clock."""
        if samples <= self.start:
            return self.a
        if samples >= self.end:
            return self.b
        t = (samples - self.start) / (self.end - self.start)
        return self.a + t * (self.b - self.a) if self.shape == "linear" else self.a * (self.b / self.a) ** t


def check_policy(model: Any, owner: str) -> None:
    """``model``'s policy must have a fixed (untrained) std and ``set_mean_penalty`` (RFCPolicy)."""
    policy = model.policy
    log_std = getattr(policy, "log_std", None)
    if not hasattr(policy, "set_mean_penalty") or not isinstance(log_std, th.Tensor) or log_std.requires_grad:
        raise ValueError(
            f"{owner} needs rfc_gym.sb3.policy.RFCPolicy (a fixed std and set_mean_penalty); "
            f"{type(policy).__name__} is not one."
        )


def set_wrench_std(model: Any, indices: th.Tensor, std: float) -> None:
    """Set the policy's exploration std of the action dimensions ``indices`` (action units)."""
    with th.no_grad():
        model.policy.log_std[indices] = math.log(std)


def apply_mean_penalty(model: Any, indices: th.Tensor, weights: np.ndarray, form: str, k: float = DEFAULT_K_R) -> float:
    """Give the coming PPO update a penalty on the mean of the action dimensions ``indices``.

    ``weights`` (one per index) are per-step costs in reward units: ``w k ‖η‖²`` in the squared
    form, ``w ‖v‖`` per 3-vector in the magnitude form (η, v in the paper's units, N / 100).
    SB3 normalises each mini-batch's advantages to unit std, so the term is divided by the std of
    the rollout's advantages. Returns the coefficient's scale (loss units per weight unit).
    """
    unit = (residual_scale_of(model.get_env()) or PAPER_WRENCH_UNIT) / PAPER_WRENCH_UNIT  # action unit → η
    advantage_std = max(float(np.std(model.rollout_buffer.advantages)), _MIN_ADVANTAGE_STD)
    if form == "squared":  # per action unit²
        scale = k * unit**2 / advantage_std
        model.policy.set_mean_penalty(indices, th.as_tensor(weights * scale, dtype=th.float32))
    else:  # per action unit of length
        scale = unit / advantage_std
        model.policy.set_mean_penalty(indices, th.as_tensor(weights * scale, dtype=th.float32),
                                      magnitude_eps=MAGNITUDE_EPS / unit)
    return scale


class _Scheduled(BaseCallback):
    """A callback whose clock counts samples from the run's start, or with ``after`` from its
    parent's first evaluation that met that target."""

    owner = "schedule"

    def __init__(self, after: str | None, verbose: int = 0) -> None:
        super().__init__(verbose)
        if after is not None and after not in TARGET_KEYS:
            raise ValueError(f"{self.owner}: after must be an imitation target ({', '.join(TARGET_KEYS)}) or None, got {after!r}.")
        self.after = after

    def _init_callback(self) -> None:
        if self.after is not None and not hasattr(self.parent, "records"):
            raise ValueError(
                f"{self.owner}(after={self.after!r}) counts its samples from the run's first evaluation that met "
                f"{self.after!r}: give it as callback_after_eval of rfc_gym.sb3.eval_callback.ImitationEvalCallback."
            )

    def clock(self) -> float | None:
        """Samples of the schedule's clock now; None while ``after`` is not met."""
        if self.after is None:
            return float(self.model.num_timesteps)
        first = first_crossings(self.parent.records)[self.after]
        return None if first is None else float(self.model.num_timesteps - int(first["samples"]))

    def _on_step(self) -> bool:
        return True


class ResidualMeanPenalty(_Scheduled):
    """Penalise the policy's mean residual wrench in every PPO update (module docstring).

    :param weight: the per-step cost's weight in reward units (default 0.1, the paper's ``w_reg``):
        ``weight · k ‖η(μ)‖²`` (squared form; ``k`` the regulariser's ``k_r`` or ``k_f``) or
        ``weight (‖F(μ)‖ + torque_weight ‖T(μ)‖)`` (magnitude form), η, F, T in the paper's units.
    :param start, end: samples over which the weight rises linearly from 0 (0 before ``start``).
    :param torque_weight: factor on the torque components' weight.
    :param form: ``"squared"`` or ``"magnitude"`` (a short burst costs what a steady push of the
        same mean costs, where the squared form makes it far dearer).
    :param after: an imitation target the clock counts from (None: the run's start).
    """

    owner = "ResidualMeanPenalty"

    def __init__(self, weight: float = DEFAULT_W_REG, start: float = 0.0, end: float | None = None,
                 torque_weight: float = 1.0, form: str = "squared", after: str | None = None, verbose: int = 0) -> None:
        super().__init__(after, verbose)
        for name, value in (("weight", weight), ("torque_weight", torque_weight)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ResidualMeanPenalty: {name} must be a finite number >= 0, got {value!r}.")
        if form not in FORMS:
            raise ValueError(f"ResidualMeanPenalty: form must be one of {FORMS}, got {form!r}.")
        self.ramp = Ramp(0.0, float(weight), float(start), float(start if end is None else end), owner=self.owner)
        self.torque_weight = float(torque_weight)
        self.form = form
        self._indices: th.Tensor | None = None
        self._factors: np.ndarray | None = None
        self._k = DEFAULT_K_R

    def weight_at(self, samples: float) -> float:
        """The weight (reward units) of the update after ``samples`` samples of the clock."""
        return 0.0 if samples < self.ramp.start else self.ramp.at(samples) if self.ramp.end > self.ramp.start else self.ramp.b

    def _on_training_start(self) -> None:
        mode, num_joint, num_bodies = require_residual(self.training_env, self.owner)
        check_policy(self.model, self.owner)
        self._indices = th.as_tensor(residual_wrench_indices(mode, num_joint, num_bodies))
        self._factors = np.where(residual_wrench_is_torque(mode, num_joint, num_bodies), self.torque_weight, 1.0)
        regularizer = find_vec_regularizer(self.training_env)  # its own k when it is a vector wrapper
        if mode == "implicit":
            self._k = regularizer.k_r if regularizer is not None else DEFAULT_K_R
        else:
            self._k = regularizer.k_f if regularizer is not None else DEFAULT_K_F

    def _on_rollout_start(self) -> None:
        stats = self.model.policy.pop_mean_penalty_stats()
        if stats:  # the update that just ran
            self.logger.record("rfc/mean_penalty", float(np.mean(stats)))

    def _on_rollout_end(self) -> None:
        # After the rollout's advantages are computed, before the update that uses them.
        assert self._indices is not None and self._factors is not None
        samples = self.clock()
        weight = 0.0 if samples is None else self.weight_at(samples)
        self.logger.record("rfc/mean_penalty_weight", weight)
        if weight == 0.0:
            self.model.policy.set_mean_penalty(None)
            return
        scale = apply_mean_penalty(self.model, self._indices, weight * self._factors, self.form, self._k)
        self.logger.record("rfc/mean_penalty_coef", weight * scale)

    def _on_training_end(self) -> None:
        self.model.policy.set_mean_penalty(None)


class ResidualStdSchedule(_Scheduled):
    """The exploration std of the residual wrench dimensions (action units), geometric from
    ``start_std`` to ``end_std`` between ``start`` and ``end`` samples. Joint targets and contact
    points keep RFCPolicy's fixed std. Set at each rollout's start, so every update computes its
    probability ratios with the std its samples were drawn with.

    :param bodies: RFC-Explicit: only these residual bodies' wrenches (names from the env's
        ``residual_bodies``; None: every one), e.g. the light hands and feet explore with a tenth
        of the root's newtons.
    :param after: an imitation target the clock counts from (None: the run's start).
    """

    owner = "ResidualStdSchedule"

    def __init__(self, start_std: float = 0.1, end_std: float = 0.03, start: float = 0.0, end: float = 0.0,
                 bodies: list[str] | None = None, after: str | None = None, verbose: int = 0) -> None:
        super().__init__(after, verbose)
        for name, value in (("start_std", start_std), ("end_std", end_std)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ResidualStdSchedule: {name} must be a positive std in action units, got {value!r}.")
        self.ramp = Ramp(float(start_std), float(end_std), float(start), float(end), "geometric", self.owner)
        self.bodies = None if bodies is None else [str(b) for b in bodies]
        self._indices: th.Tensor | None = None

    def std_at(self, samples: float) -> float:
        """The wrench std (action units) after ``samples`` samples of the clock."""
        return self.ramp.at(samples)

    def _on_training_start(self) -> None:
        mode, num_joint, num_bodies = require_residual(self.training_env, self.owner)
        check_policy(self.model, self.owner)
        indices = residual_wrench_indices(mode, num_joint, num_bodies)
        if self.bodies is not None:
            names = residual_body_names(self.training_env)
            unknown = [b for b in self.bodies if b not in names]
            if unknown:
                raise ValueError(
                    f"ResidualStdSchedule: bodies {unknown} are not residual bodies of this env ({names}); "
                    "name bodies from its residual_bodies."
                )
            per_body = indices.reshape(len(names), -1)  # six wrench components per body, in body order
            indices = np.concatenate([per_body[names.index(b)] for b in self.bodies])
        self._indices = th.as_tensor(indices)

    def _on_rollout_start(self) -> None:
        assert self._indices is not None
        samples = self.clock()
        std = self.ramp.a if samples is None else self.std_at(samples)
        set_wrench_std(self.model, self._indices, std)
        self.logger.record("rfc/residual_std", std)
