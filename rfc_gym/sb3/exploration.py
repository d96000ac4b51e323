"""Exploration noise of the residual wrench, annealed over training (a callback).

RFCPolicy's Gaussian has a fixed std of 0.1 on every action dimension (the paper's). On the
wrench part of the action that is 10 N / 10 N·m of noise at the paper's ×100 unit, and measured
on the cartwheel (BENCHMARKS.md, "Imitation") it is the choice between two failures within 5 M
samples:

* at 10 N the policy learns to use the residual too slowly: after 1.75 M samples it used 1–2 N
  and had not completed the clip from frame 0 once;
* at 100 N (the same std with a ×1000 unit) it completed the clip after 0.75 M samples, but the
  noise alone then costs the regulariser r_reg = exp(−k_r ‖η‖²) a factor ~e⁻⁶ (six components of
  ~1 paper unit each), so r_reg carries no gradient and the mean residual stayed at 140 N
  (the original's: 20.6 N).

:class:`ResidualStdSchedule` tries to get the first, then the second: the wrench components explore
with ``start_std`` (action units) until ``anneal_start`` samples, then the std falls geometrically
to ``end_std`` (default: the paper's 0.1) at ``anneal_end`` and stays there. Measured (1.0 → 0.1
over 1–3 M samples, the YAML's preset ``anneal``): the cartwheel completes from frame 0 after 1.0 M
samples and the residual stays at ~60 N, but at 3 M samples the tracking is much worse than with
100 N throughout (root-relative 227 against 76 mm); BENCHMARKS.md, "Imitation". Joint targets and
contact points keep RFCPolicy's fixed std throughout. The std is set at the start of each rollout,
so every PPO update computes its probability ratios with the std its samples were drawn with; on
``--resume`` it follows from the samples already trained on. The std is never trained.

Annealing *late* does not get the small residual either (sixth session, BENCHMARKS.md): with the
×1000 unit's 100 N for 2.5 M samples and then 100 → 10 N by 4 M, the regulariser starts to pay
(``rfc/reward_residual`` 0.016 → 0.18) but the frame-0 residual stays at 114–136 N to 5 M samples
(root-relative 72 mm, global 170 mm), while PPO's clip fraction rises from 0.38 to 0.60. Keeping
PPO's step per update constant in units of the shrinking std (the mean's gain scaled with it, run
at commit 43b3b02) did not shrink it either: 122 N, clip fraction 0.58.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym.envs.residual import residual_wrench_indices
from rfc_gym.sb3.progress import TargetClock
from rfc_gym.sb3.ramps import check_window, geometric_ramp
from rfc_gym.sb3.vec_regularizer import require_residual, residual_body_names

__all__ = ["ResidualStdSchedule"]


class ResidualStdSchedule(BaseCallback):
    """Anneal the exploration std of the residual wrench dimensions (action units).

    :param start_std: std until ``anneal_start`` samples (1.0 = 100 N / 100 N·m at ×100).
    :param end_std: std from ``anneal_end`` samples on (0.1: the paper's).
    :param anneal_start, anneal_end: samples (training timesteps) between which the std goes
        geometrically from ``start_std`` to ``end_std``.
    :param bodies: RFC-Explicit: only the wrenches of these residual bodies (names from the env's
        ``residual_bodies``; None: every residual body's). E.g. the light hands and feet can
        explore with a tenth of the root's newtons.
    :param after: an imitation target (e.g. ``"completes"``): ``anneal_start`` and ``anneal_end``
        count from the run's first evaluation that met it, and the std stays ``start_std`` until
        then (:mod:`rfc_gym.sb3.progress`); None: from the run's start.
    """

    def __init__(
        self,
        start_std: float = 1.0,
        end_std: float = 0.1,
        anneal_start: float = 1e6,
        anneal_end: float = 3e6,
        bodies: list[str] | None = None,
        after: str | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.bodies = None if bodies is None else [str(b) for b in bodies]
        for name, value in (("start_std", start_std), ("end_std", end_std)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ResidualStdSchedule: {name} must be a positive std in action units, got {value!r}.")
        self.anneal_start, self.anneal_end = check_window(
            "ResidualStdSchedule", anneal_start, anneal_end, ("anneal_start", "anneal_end")
        )
        self.start_std, self.end_std = float(start_std), float(end_std)
        self.clock = TargetClock("ResidualStdSchedule", after)
        self._indices: th.Tensor | None = None

    def std_at(self, samples: float) -> float:
        """The wrench std (action units) after ``samples`` training samples."""
        return geometric_ramp(samples, self.anneal_start, self.anneal_end, self.start_std, self.end_std)

    def follow_evaluation(self, evaluation: object) -> None:
        """Use this ImitationEvalCallback for ``after`` (default: the one training the model)."""
        self.clock.attach(evaluation)

    def _on_training_start(self) -> None:
        self.clock.check(self.model)
        mode, num_joint, num_bodies = require_residual(self.training_env, "ResidualStdSchedule")
        log_std = getattr(self.model.policy, "log_std", None)
        if not isinstance(log_std, th.Tensor) or log_std.requires_grad:
            raise ValueError(
                "ResidualStdSchedule needs a policy with a fixed (untrained) log_std per action dimension, "
                f"as rfc_gym.sb3.policy.RFCPolicy; {type(self.model.policy).__name__} has none."
            )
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
        self._indices = th.as_tensor(indices, device=log_std.device)

    def _on_rollout_start(self) -> None:
        assert self._indices is not None
        samples = self.clock.samples(self.num_timesteps)
        std = self.start_std if samples is None else self.std_at(samples)
        with th.no_grad():
            self.model.policy.log_std[self._indices] = math.log(std)
        self.logger.record("rfc/residual_std", std)

    def _on_step(self) -> bool:
        return True
