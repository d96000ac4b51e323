"""SB3 callbacks for RFC training: TensorBoard scalars, iteration timing, periodic checkpoints.

One PPO *iteration* = one rollout of ``n_envs × n_steps`` samples followed by one update. SB3
has no "after the update" hook; the next ``on_rollout_start`` (or ``on_training_end`` after
the last one) is the first moment the updated parameters are visible, so timing of the update
and checkpoints happen there.
"""

from __future__ import annotations

import math
import os
import re
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat


__all__ = [
    "ResidualActionLayout",
    "IterationTimer",
    "RFCTensorboardCallback",
    "PeriodicCheckpointCallback",
    "SamplesProgressBar",
    "TorchThreadsPerPhase",
    "UnstableStepsWarning",
    "resume_logger",
    "usable_cores",
    "REWARD_PREFIX",
]

#: Every ``info`` key starting with this is a reward term (see the env's ``info`` contract).
REWARD_PREFIX = "reward_"
#: TensorBoard namespace of our scalars.
TB_NAMESPACE = "rfc"


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask on Linux, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class TorchThreadsPerPhase(BaseCallback):
    """Torch intra-op threads per PPO phase: ``rollout_threads`` while the envs are stepped,
    ``update_threads`` during the update (and restores the caller's count when training ends).

    Why: in the rollout the policy runs on batches of ``n_envs`` observations between env steps,
    and the RFC vector env steps its physics on threads of its own; a second torch (OpenMP)
    thread then only competes with the physics for the cores (measured on 2 cores, 16 envs:
    1 126 against 1 838 rollout samples/s). The update (10 epochs of 2048-sample mini-batches)
    runs while the envs are idle, and there every core helps (14.2 s → 7.4 s per 50 000 samples
    on 2 cores; BENCHMARKS.md "Train throughput").
    SB3 calls ``on_rollout_end`` after the rollout's last value prediction and GAE, immediately
    before ``train()``, and ``on_rollout_start`` right after the update, so the switch points
    are exactly the phase boundaries. The counts change the speed, not the algorithm (at most
    the floating-point summation order of a matrix product).

    :param rollout_threads: threads while collecting (default 1).
    :param update_threads: threads during the update (None: :func:`usable_cores`).
    """

    def __init__(self, rollout_threads: int = 1, update_threads: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        update_threads = usable_cores() if update_threads is None else update_threads
        for name, value in (("rollout_threads", rollout_threads), ("update_threads", update_threads)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value!r}.")
        self.rollout_threads = int(rollout_threads)
        self.update_threads = int(update_threads)
        self._caller_threads: int | None = None

    def _on_training_start(self) -> None:
        self._caller_threads = th.get_num_threads()

    def _on_rollout_start(self) -> None:
        th.set_num_threads(self.rollout_threads)

    def _on_rollout_end(self) -> None:
        th.set_num_threads(self.update_threads)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self._caller_threads is not None:
            th.set_num_threads(self._caller_threads)


class IterationTimer(BaseCallback):
    """Wall time per iteration split into rollout (env stepping + policy forward) and update.

    After each iteration ``last_rollout_s``, ``last_update_s`` and ``last_samples`` hold the
    values of the iteration that just finished (the update time is known only at the next
    rollout start or at the end of training); ``history`` keeps ``(samples, rollout_s,
    update_s)`` for every finished iteration.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.history: list[tuple[int, float, float]] = []
        self._rollout_start: float | None = None
        self._rollout_end: float | None = None
        self._steps_at_start = 0
        self.last_rollout_s = math.nan
        self.last_update_s = math.nan
        self.last_samples = 0

    def _close_iteration(self) -> None:
        if self._rollout_start is None or self._rollout_end is None:
            return
        now = time.perf_counter()
        self.last_rollout_s = self._rollout_end - self._rollout_start
        self.last_update_s = now - self._rollout_end
        self.history.append((self.last_samples, self.last_rollout_s, self.last_update_s))
        self._rollout_start = self._rollout_end = None

    def _on_rollout_start(self) -> None:
        self._close_iteration()
        self._rollout_start = time.perf_counter()
        self._steps_at_start = self.model.num_timesteps

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._rollout_end = time.perf_counter()
        self.last_samples = self.model.num_timesteps - self._steps_at_start

    def _on_training_end(self) -> None:
        self._close_iteration()


@dataclass(frozen=True)
class ResidualActionLayout:
    """Where the residual wrench sits in an RFC action, and its scale (N or N·m per unit).

    :ivar mode: "implicit" ([force 3, torque 3]) or "explicit" ([point 3, force 3, torque 3] per body).
    """

    mode: str
    num_joint_actions: int
    num_bodies: int
    scale: float

    def norms(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean over residual bodies of ‖force‖ (N) and ‖torque‖ (N·m) per env, from (N, A) actions."""
        r = np.asarray(actions, dtype=np.float64)[:, self.num_joint_actions :]
        if self.mode == "implicit":
            wrench = r.reshape(len(r), 1, 6)
        elif self.mode == "explicit":
            wrench = r.reshape(len(r), self.num_bodies, 9)[..., 3:]
        else:
            zeros = np.zeros(len(r))
            return zeros, zeros
        force = np.linalg.norm(wrench[..., :3], axis=-1).mean(axis=-1) * self.scale
        torque = np.linalg.norm(wrench[..., 3:6], axis=-1).mean(axis=-1) * self.scale
        return force, torque


# Info values averaged as scalars (Python and NumPy numbers).
_SCALAR_TYPES = (float, int, np.floating, np.integer)


class RFCTensorboardCallback(BaseCallback):
    """Logs per-iteration means of the RFC env's diagnostics to the SB3 logger (TensorBoard).

    Scalars (recorded at each rollout end, written with SB3's own dump of that iteration):

    * ``rfc/reward_<term>``: mean over all steps of the rollout of every ``info["reward_*"]``
      float (the env's reward terms and the regulariser's ``reward_residual``);
    * ``rfc/episode_length``: mean length (policy steps) of the episodes that ended in the
      rollout (omitted when none ended);
    * ``rfc/residual_force_n`` / ``rfc/residual_torque_nm``: mean over steps and residual bodies
      of ``‖info["residual_force"]‖`` (N) / ``‖info["residual_torque"]‖`` (N·m), world frame.
      Vector envs that leave these arrays out of the info (the fast RFC env by default) get the
      same numbers from the applied actions when ``residual`` is given: the env only rotates
      ``scale × action`` wrenches, and a rotation keeps the norm;
    * ``rfc/unstable_rate``: fraction of steps flagged ``info["unstable"]``;
    * ``rfc/samples_per_s``: samples of the previous iteration / its wall time (rollout +
      update), and ``rfc/rollout_s``, ``rfc/update_s`` (seconds);
    * ``train/<group>_grad_norm`` (mean pre-clip L2 norm over the previous update's optimizer
      steps), ``train/<group>_grad_norm_max`` and ``train/<group>_clip_fraction`` (share of
      steps clipped) for every param group the optimizer clips (RFCPolicy: the actor, at 40;
      :class:`~rfc_gym.sb3.policy.GradClipMixin`). Recorded with SB3's own ``train/*`` values of
      that update, which SB3 also dumps at the end of the next rollout.
    """

    def __init__(
        self,
        timer: IterationTimer | None = None,
        residual: ResidualActionLayout | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.timer = timer
        self.residual = residual
        self._sums: dict[str, float] = defaultdict(float)
        self._counts: dict[str, int] = defaultdict(int)
        self._episode_lengths: list[int] = []
        self._current_lengths: np.ndarray | None = None

    def _on_rollout_start(self) -> None:
        self._sums.clear()
        self._counts.clear()
        self._episode_lengths = []

    def _add(self, key: str, value: float) -> None:
        self._sums[key] += value
        self._counts[key] += 1

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals.get("infos", [])
        dones = np.asarray(self.locals.get("dones", np.zeros(len(infos), dtype=bool)), dtype=bool)
        if self._current_lengths is None or len(self._current_lengths) != len(infos):
            self._current_lengths = np.zeros(len(infos), dtype=np.int64)
        self._current_lengths += 1
        from_actions = self.residual is not None and not any("residual_force" in info for info in infos[:1])
        sums, counts = self._sums, self._counts
        if from_actions and self.residual is not None and "clipped_actions" in self.locals:
            forces, torques = self.residual.norms(np.asarray(self.locals["clipped_actions"]))
            for name, values in (("residual_force_n", forces), ("residual_torque_nm", torques)):
                sums[name] += float(values.sum())
                counts[name] += len(values)
        # Runs every step over every env's info (50 dicts per step in training): plain loops on
        # the dicts' items, no per-value NumPy calls.
        for info in infos:
            for key, value in info.items():
                if key.startswith(REWARD_PREFIX) and isinstance(value, _SCALAR_TYPES):
                    sums[key] += float(value)
                    counts[key] += 1
            for key, name in (("residual_force", "residual_force_n"), ("residual_torque", "residual_torque_nm")):
                vectors = info.get(key)
                if vectors is not None and np.size(vectors):
                    self._add(name, float(np.linalg.norm(np.reshape(vectors, (-1, 3)), axis=-1).mean()))
            if "unstable" in info:
                sums["unstable_rate"] += float(bool(info["unstable"]))
                counts["unstable_rate"] += 1
        for i in np.flatnonzero(dones):
            self._episode_lengths.append(int(self._current_lengths[i]))
            self._current_lengths[i] = 0
        return True

    def _on_rollout_end(self) -> None:
        for key, total in self._sums.items():
            self.logger.record(f"{TB_NAMESPACE}/{key}", total / max(self._counts[key], 1))
        if self._episode_lengths:
            self.logger.record(f"{TB_NAMESPACE}/episode_length", float(np.mean(self._episode_lengths)))
        timer = self.timer
        if timer is not None and timer.history:
            samples, rollout_s, update_s = timer.history[-1]
            self.logger.record(f"{TB_NAMESPACE}/samples_per_s", samples / max(rollout_s + update_s, 1e-9))
            self.logger.record(f"{TB_NAMESPACE}/rollout_s", rollout_s)
            self.logger.record(f"{TB_NAMESPACE}/update_s", update_s)
        pop = getattr(getattr(self.model, "policy", None), "optimizer", None)
        pop = getattr(pop, "pop_grad_norm_stats", None)
        if pop is not None:
            for name, stats in pop().items():
                self.logger.record(f"train/{name}_grad_norm", stats["mean_norm"])
                self.logger.record(f"train/{name}_grad_norm_max", stats["max_norm"])
                self.logger.record(f"train/{name}_clip_fraction", stats["clip_fraction"])


class PeriodicCheckpointCallback(BaseCallback):
    """Calls ``save_fn(model, iteration)`` after every ``every`` iterations (post-update).

    ``iteration`` is the global iteration count ``num_timesteps // samples_per_iteration`` (it
    continues across ``--resume``). The save happens at the next rollout start, i.e. after the
    update of the iteration that completed the multiple of ``every``; the final state is saved
    by the caller after ``learn`` returns.
    """

    def __init__(
        self,
        save_fn: Callable[[BaseAlgorithm, int], None],
        every: int,
        samples_per_iteration: int,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if int(every) < 1:
            raise ValueError(f"checkpoint every must be >= 1 iteration, got {every!r}.")
        if int(samples_per_iteration) < 1:
            raise ValueError(f"samples_per_iteration must be >= 1, got {samples_per_iteration!r}.")
        self.every = int(every)
        self.samples_per_iteration = int(samples_per_iteration)
        self.save_fn = save_fn
        self.last_saved_iteration: int | None = None
        self._start_timesteps: int | None = None

    def _on_training_start(self) -> None:
        self._start_timesteps = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps == self._start_timesteps:
            return  # nothing trained yet in this run
        iteration = self.model.num_timesteps // self.samples_per_iteration
        if iteration % self.every == 0 and iteration != self.last_saved_iteration:
            self.save_fn(self.model, iteration)
            self.last_saved_iteration = iteration

    def _on_step(self) -> bool:
        return True


class UnstableStepsWarning(BaseCallback):
    """Warns (``RuntimeWarning``, once per run) when a rollout is dominated by unstable steps.

    A step is unstable when the env flags ``info["unstable"]`` (a MuJoCo warning, a non-finite
    state, or one beyond :mod:`rfc_gym.envs.simulation`'s bounds): the episode ends there with
    reward 0, so a rollout made mostly of them teaches the policy nothing, typically because of
    an absurd setting (``residual_scale=1e9``, huge gains) that the env cannot refuse by value.

    :param threshold: fraction of the rollout's steps (all sub-envs) at or above which to warn.
    :param hint: appended to the message (e.g. the run's env kwargs).
    """

    def __init__(self, threshold: float = 0.5, hint: str = "", verbose: int = 0) -> None:
        super().__init__(verbose)
        if not 0.0 < float(threshold) <= 1.0:
            raise ValueError(f"threshold must be in (0, 1], got {threshold!r}.")
        self.threshold = float(threshold)
        self.hint = hint
        self.warned = False
        self._unstable = 0
        self._steps = 0

    def _on_rollout_start(self) -> None:
        self._unstable = self._steps = 0

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if "unstable" in info:
                self._steps += 1
                self._unstable += bool(info["unstable"])
        return True

    def _on_rollout_end(self) -> None:
        if self.warned or self._steps == 0 or self._unstable < self.threshold * self._steps:
            return
        self.warned = True
        warnings.warn(
            f"rfc_gym: {self._unstable} of the {self._steps} steps of the rollout ending at {self.model.num_timesteps} "
            f"samples were unstable ({100.0 * self._unstable / self._steps:.0f} %: MuJoCo warnings or a state beyond "
            "rfc_gym.envs.simulation's bounds); each ends its episode with reward 0, so training learns little. "
            "Check the env settings (residual_scale, gain_multiplier, frame_skip) and the clip"
            + (f" ({self.hint})" if self.hint else "") + ".",
            RuntimeWarning,
            stacklevel=2,
        )


def resume_logger(tensorboard_log: str, tb_log_name: str, verbose: int, resume_step: int) -> Logger:
    """SB3's logger for a resumed run (the latest ``<tb_log_name>_N`` folder, as SB3 picks it with
    ``reset_num_timesteps=False``), whose TensorBoard writer first records a restart at
    ``resume_step + 1``: TensorBoard then discards the events a killed run wrote after its last
    checkpoint (``resume_step``), so no step is shown twice. (A ``SessionLog.START`` event at
    step s makes TensorBoard purge every earlier-loaded event with step ≥ s; ``SummaryWriter``'s
    ``purge_step`` writes it, in the same file as what follows. TensorBoard loads a folder's files
    in name order, so the new file must sort after the killed run's: see
    :func:`_wait_past_event_files`.)"""
    from stable_baselines3.common.utils import configure_logger
    from torch.utils.tensorboard import SummaryWriter

    logger = configure_logger(verbose, tensorboard_log, tb_log_name, reset_num_timesteps=False)
    for fmt in logger.output_formats:
        if isinstance(fmt, TensorBoardOutputFormat):
            log_dir = fmt.writer.log_dir
            fmt.writer.close()
            _wait_past_event_files(log_dir)
            fmt.writer = SummaryWriter(log_dir=log_dir, purge_step=int(resume_step) + 1)
    return logger


_EVENT_FILE_STAMP = re.compile(r"events\.out\.tfevents\.(\d+)\.")


def _wait_past_event_files(log_dir: str, max_wait_s: float = 2.0) -> None:
    """Return once the clock's whole second is later than every event file's in ``log_dir``.

    An event file is named ``events.out.tfevents.<unix second>.<host>.<pid>.<counter>``, and the
    counter compares as text ("10" before "9"): a file opened in the same second as an earlier one
    may sort before it, and TensorBoard would then apply the restart before the events it purges.
    (SB3's logger has just opened a file of its own, so a resume waits under 1 s.)"""
    stamps = [int(m.group(1)) for name in os.listdir(log_dir) if (m := _EVENT_FILE_STAMP.match(name))]
    if not stamps:
        return
    deadline = time.monotonic() + max_wait_s
    while int(time.time()) <= max(stamps):
        if time.monotonic() > deadline:
            warnings.warn(
                f"{log_dir} holds TensorBoard event files stamped after this machine's clock; "
                "TensorBoard may show the steps after the resume twice. Check the clock.",
                RuntimeWarning, stacklevel=3)
            return
        time.sleep(0.02)


class SamplesProgressBar(ProgressBarCallback):
    """SB3's progress bar counted in samples, with the run's mean samples/s as its rate: a rate
    smoothed over recent steps drops to "? it/s" across each PPO update, when no sample is
    collected for tens of seconds."""

    def _on_training_start(self) -> None:
        from tqdm.rich import tqdm  # noqa: PLC0415 - SB3's own bar

        self.pbar = tqdm(total=self.locals["total_timesteps"] - self.model.num_timesteps, unit="samples",
                         unit_scale=True, smoothing=0.0)

