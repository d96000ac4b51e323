"""Periodic imitation evaluation during training, so that "time to imitation" is read off a run.

Every ``every`` PPO iterations (after the update; also before the first iteration of a fresh run
and after the last one) :class:`ImitationEvalCallback` rolls the *current* policy out with its
mean action on a separate, single (non-vector) env: one episode from reference frame 0, and
optionally ``random_starts`` episodes from fixed random frames (seeds ``seed + 1 …``, the same
at every evaluation). Observations are normalised with a frozen copy of the training run's
current ``VecNormalize`` statistics (taken at that moment, never updated by the evaluation).
The rollout and the metrics are ``rfc-gym eval``'s own (:func:`rfc_gym.sb3.evaluate.rollout_episode`,
:func:`~rfc_gym.sb3.evaluate.record_metrics`, :func:`rfc_gym.metrics.aggregate`).

Each evaluation is

* logged to TensorBoard with ``global_step`` = samples trained on: ``eval/completion``,
  ``eval/completed`` (1 = reached the clip's end without the fall termination),
  ``eval/mpjpe_root_relative_mm``, ``eval/mpjpe_global_mm``, ``eval/residual_force_n`` (mean
  ‖F‖ over steps and residual bodies, N), ``eval/residual_torque_nm`` (N·m), ``eval/frames``,
  ``eval/wall_clock_s`` …, and ``eval_random/*`` (means over the random starts);
* appended to ``LOG_DIR/evaluations.jsonl`` (one JSON object per evaluation: ``samples``,
  ``iteration``, ``wall_s`` = training wall-clock seconds since the run started (``rfc-gym
  train`` entry, env construction included; on ``--resume`` it continues from the checkpoint's
  ``train_wall_s``, so time spent after the last checkpoint of a killed session is not counted);
  ``eval_s`` (this evaluation's own seconds, included in ``wall_s``); ``train_episode_length``; ``frame0`` metrics; ``random`` aggregate;
  ``targets_met``; and what its ``callback_after_eval`` adds, e.g. ``residual_budget``), the
  whole file rewritten atomically each time;
* summarised in ``LOG_DIR/imitation.json`` (:meth:`ImitationEvalCallback.summary`): the targets,
  the first ``samples`` / ``wall_s`` / ``iteration`` at which each target was met, and the
  latest evaluation. ``rfc-gym train`` also copies it into the checkpoint manifest.

**Targets** (:class:`ImitationTargets`: the original RFC's checkpoints on the clip, evaluated from
frame 0, :data:`CLIP_TARGETS`; other clips :data:`GENERIC_TARGETS`): ``completes`` (the frame-0
episode completes: no fall termination), ``succeeds`` (it completes with every body within
0.5 m of the reference throughout, the metrics' ``success``: a body that crouches through a
backflip completes but does not succeed), ``root_relative`` (completes and root-relative MPJPE ≤
``root_relative_mm``), ``global`` (completes and global MPJPE ≤ ``global_mm``), ``residual``
(completes and mean residual force ≤ ``residual_force_n``, summed over the residual bodies:
``residual_force_total_n``, which for RFC-Implicit's one root force is its mean), ``local``
(completes, root_relative and residual), ``must`` (local, and succeeds where the targets ask for
success: the clips scored in the world frame) and ``all`` (must and global). MPJPE and residual
only count on a completed episode: a policy that falls after a few frames has a small error over
those frames.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import time
from collections.abc import Callable, Mapping
import dataclasses
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EventCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat

from rfc_gym._atomic import atomic_write_text
from rfc_gym.metrics import aggregate
from rfc_gym.sb3.evaluate import LoadedPolicy, finite_or_none, record_metrics, rollout_episode
from rfc_gym.sb3.recipe import import_class

__all__ = [
    "EVALUATIONS_NAME",
    "SUMMARY_NAME",
    "TARGET_KEYS",
    "CLIP_TARGETS",
    "GENERIC_TARGETS",
    "ImitationTargets",
    "build_callback",
    "RunClock",
    "targets_for_clip",
    "parse_targets",
    "targets_met",
    "first_crossings",
    "read_evaluations",
    "ImitationEvalCallback",
]

#: One JSON object per evaluation, in order of samples.
EVALUATIONS_NAME = "evaluations.jsonl"
#: Targets, first crossings and the latest evaluation.
SUMMARY_NAME = "imitation.json"
#: Names of the targets, in the order they are usually met.
TARGET_KEYS: tuple[str, ...] = ("completes", "succeeds", "root_relative", "global", "residual", "local", "must", "all")
#: The frame-0 metrics logged to TensorBoard (``eval/<name>``) and what they are read from.
_TB_METRICS: tuple[tuple[str, str], ...] = (
    ("completion", "completion"),
    ("completed", "completed"),
    ("success", "success"),
    ("frames", "num_frames"),
    ("mpjpe_root_relative_mm", "mpjpe_root_relative_mm"),
    ("mpjpe_global_mm", "mpjpe_global_mm"),
    ("rotation_error_rad", "rotation_error_rad"),
    ("residual_force_n", "residual_force_mean_n"),
    ("residual_force_total_n", "residual_force_total_n"),
    ("residual_torque_nm", "residual_torque_mean_nm"),
    ("return", "return"),
)


@dataclass(frozen=True)
class ImitationTargets:
    """Thresholds of "imitates the clip" (from frame 0, mean action).

    :ivar root_relative_mm: root-relative MPJPE limit, mm.
    :ivar global_mm: global MPJPE limit, mm (None: not a target).
    :ivar residual_force_n: mean residual-force limit, N (None: not a target).
    :ivar name: where the numbers come from (a clip name, or "custom").
    :ivar needs_success: whether ``must`` also asks for success (every body within 0.5 m of the
        reference throughout): the clips scored with the world-frame reward.
    """

    root_relative_mm: float
    global_mm: float | None
    residual_force_n: float | None
    name: str = "custom"
    needs_success: bool = False

    def __post_init__(self) -> None:
        for key in ("root_relative_mm", "global_mm", "residual_force_n"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"imitation target {key} must be a positive number (or None), got {value!r}.")


#: The original RFC's checkpoints (~50 M samples each) on the paper's segments, from frame 0
#: with the mean action: root-relative and global MPJPE (mm) and mean residual force (N). The
#: world-reward clips must also succeed.
CLIP_TARGETS: dict[str, ImitationTargets] = {
    name: ImitationTargets(rr, g, f, name, needs_success=world)
    for name, rr, g, f, world in (
        ("ballet1", 174.0, 1052.0, 15.4, False),
        ("ballet2", 120.0, 675.0, 15.6, False),
        ("ballet3", 55.0, 307.0, 18.2, False),
        ("backflip", 71.0, 101.0, 15.4, True),
        ("cartwheel", 60.0, 223.0, 20.6, True),
        ("jump_kick", 41.0, 164.0, 21.3, True),
        ("side_flip", 70.0, 108.0, 16.6, True),
        ("handspring", 50.0, 90.0, 23.2, True),
    )
}
#: Clips without original numbers: completion and a root-relative error that any tracked clip
#: reaches (the originals' range is 41-174 mm), no global or residual threshold.
GENERIC_TARGETS = ImitationTargets(100.0, None, None, "generic")


def targets_for_clip(clip: str | os.PathLike | None, reward_kind: str | None = None) -> ImitationTargets:
    """The original's numbers for ``clip`` (by name, or a file / CMU id whose stem is a name), else
    :data:`GENERIC_TARGETS`, which ask for success where ``reward_kind`` is ``"world"``."""
    name = Path(str(clip)).stem if clip is not None else ""
    if name in CLIP_TARGETS:
        return CLIP_TARGETS[name]
    return dataclasses.replace(GENERIC_TARGETS, needs_success=reward_kind == "world")


def parse_targets(text: str) -> ImitationTargets:
    """``"backflip"`` (a name in :data:`CLIP_TARGETS`) or
    ``"root_relative_mm=60,global_mm=223,residual_force_n=20.6"`` (missing keys: those of
    :data:`GENERIC_TARGETS`; ``none`` drops a target)."""
    text = text.strip()
    if text in CLIP_TARGETS:
        return CLIP_TARGETS[text]
    values: dict[str, float | None] = {
        "root_relative_mm": GENERIC_TARGETS.root_relative_mm,
        "global_mm": GENERIC_TARGETS.global_mm,
        "residual_force_n": GENERIC_TARGETS.residual_force_n,
    }
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or key.strip() not in values:
            raise ValueError(
                f"bad imitation target {part!r}: give a clip name ({', '.join(CLIP_TARGETS)}) or "
                f"KEY=VALUE pairs with KEY in {', '.join(values)}, e.g. root_relative_mm=60,global_mm=223."
            )
        try:
            values[key.strip()] = None if value.strip().lower() == "none" else float(value)
        except ValueError:
            raise ValueError(f"imitation target {key.strip()}={value!r} is not a number (or none).") from None
    if values["root_relative_mm"] is None:
        raise ValueError("root_relative_mm cannot be none: it is the imitation target every clip has.")
    return ImitationTargets(values["root_relative_mm"], values["global_mm"], values["residual_force_n"], "custom")


def targets_met(frame0: Mapping[str, Any], targets: ImitationTargets) -> dict[str, bool]:
    """Which targets the frame-0 episode's metrics (:func:`record_metrics`) meet (see the module
    docstring: the error and residual targets need a completed episode)."""
    completes = bool(frame0.get("completed"))

    def within(key: str, limit: float | None) -> bool:
        if limit is None:
            return completes
        value = frame0.get(key)
        return completes and value is not None and math.isfinite(float(value)) and float(value) <= limit

    met = {
        "completes": completes,
        "root_relative": within("mpjpe_root_relative_mm", targets.root_relative_mm),
        "global": within("mpjpe_global_mm", targets.global_mm),
        # The total over residual bodies (RFC-Explicit's whole help; older records: the mean).
        # NoResidual episodes report 0 N, and so meet it whenever they complete.
        "residual": within("residual_force_total_n" if "residual_force_total_n" in frame0 else "residual_force_mean_n",
                           targets.residual_force_n),
    }
    met["local"] = met["completes"] and met["root_relative"] and met["residual"]
    met["succeeds"] = completes and bool(frame0.get("success"))
    met["must"] = met["local"] and (met["succeeds"] or not targets.needs_success)
    met["all"] = met["must"] and met["global"]
    return {key: met[key] for key in TARGET_KEYS}


def first_crossings(records: list[Mapping[str, Any]]) -> dict[str, dict[str, Any] | None]:
    """For each target, ``{"samples", "wall_s", "iteration"}`` of the first record that met it
    (records in order of samples), or None."""
    out: dict[str, dict[str, Any] | None] = dict.fromkeys(TARGET_KEYS)
    for record in records:
        for key, met in record.get("targets_met", {}).items():
            if met and out.get(key) is None:
                out[key] = {k: record.get(k) for k in ("samples", "wall_s", "iteration")}
    return out


def read_evaluations(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of ``run_dir/evaluations.jsonl`` ([] when there is none).

    :raises ValueError: a line that is not JSON (names the file and line).
    """
    path = Path(run_dir) / EVALUATIONS_NAME
    if not path.is_file():
        return []
    records = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{number} is not a JSON object ({exc}); the file is damaged.") from exc
    return records


class RunClock:
    """Wall-clock seconds of a run: ``offset_s`` (time of earlier sessions, e.g. the
    checkpoint manifest's ``train_wall_s`` on ``--resume``) plus the time since construction."""

    def __init__(self, offset_s: float = 0.0) -> None:
        self.offset_s = float(offset_s)
        self._start = time.monotonic()

    def __call__(self) -> float:
        return self.offset_s + (time.monotonic() - self._start)


def build_callback(spec: BaseCallback | Mapping[str, Any] | str | list | None) -> BaseCallback | None:
    """A callback, or one built from RL Zoo's YAML form ``{"pkg.mod.Class": {kwargs}}`` or
    ``"pkg.mod.Class"`` (so a child callback can be written inside its parent's kwargs); a list
    of those is a ``CallbackList``."""
    if spec is None or isinstance(spec, BaseCallback):
        return spec
    if isinstance(spec, list):
        return CallbackList([build_callback(item) for item in spec])
    if isinstance(spec, str):
        spec = {spec: {}}
    if not (isinstance(spec, Mapping) and len(spec) == 1):
        raise ValueError(f"a callback is a class path or {{class path: {{kwargs}}}}, got {spec!r}; fix the YAML.")
    path, kwargs = next(iter(spec.items()))
    return import_class(str(path), "callback", BaseCallback)(**dict(kwargs or {}))


class ImitationEvalCallback(EventCallback):
    """Evaluate the current policy every ``every`` iterations (see the module docstring).

    Like SB3's ``EvalCallback`` it takes a ``callback_after_eval``, which runs after each
    evaluation with this callback as its ``parent`` (the new record is ``parent.records[-1]``,
    and what the child adds to it is written with it); the rollout and training events reach the
    child too, so it can act on the training between evaluations
    (:class:`~rfc_gym.sb3.residual_budget.ResidualBudget`).

    :param every: K, evaluate after every K-th iteration's update (global iteration count
        ``num_timesteps // (n_envs · n_steps)``, so it continues over ``--resume``).
    :param env_id, env_kwargs: the env to evaluate on (its ``clip`` among the kwargs). None: read
        from the training env's spec (``gym.make`` envs, e.g. RL Zoo's); the RFC fast vector env
        has none, so ``rfc-gym train`` passes both.
    :param log_dir: where ``evaluations.jsonl`` / ``imitation.json`` go (None: the SB3 logger's
        folder, else the working directory). Records of an earlier session with more samples
        than the model has at the start of training (evaluations after the checkpoint a run
        resumed from) are dropped.
    :param random_starts: episodes from random reference frames per evaluation (0: frame 0 only).
    :param seed: reset seed of the frame-0 episode; random starts use ``seed + 1 …``.
    :param targets: the thresholds (None: :func:`targets_for_clip` of the env's clip).
    :param clock: run wall-clock seconds (None: a :class:`RunClock` started now).
    :param evaluate_at_start: also evaluate the untrained policy (a fresh run's 0 samples).
    :param on_first_crossing: called as ``on_first_crossing(model, keys, record)`` after an
        evaluation that met targets ``keys`` for the first time in the run (``rfc-gym train``
        keeps that policy; a run's periodic checkpoints are pruned).
    :param callback_after_eval: a callback, or its YAML form ``{class path: {kwargs}}``
        (:func:`build_callback`).
    """

    def __init__(
        self,
        every: int = 5,
        env_id: str | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        log_dir: str | os.PathLike | None = None,
        random_starts: int = 0,
        seed: int = 0,
        targets: ImitationTargets | str | None = None,
        clock: Callable[[], float] | None = None,
        evaluate_at_start: bool = True,
        on_first_crossing: Callable[[Any, list[str], dict[str, Any]], None] | None = None,
        callback_after_eval: BaseCallback | Mapping[str, Any] | str | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(build_callback(callback_after_eval), verbose)
        if isinstance(self.callback, CallbackList):
            for child in self.callback.callbacks:  # each child reads the evaluations itself
                child.parent = self
        if int(every) < 1:
            raise ValueError(f"evaluate every must be >= 1 iteration, got {every!r}.")
        if int(random_starts) < 0:
            raise ValueError(f"random_starts must be >= 0 episodes, got {random_starts!r}.")
        self.every = int(every)
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs) if env_kwargs is not None else None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.random_starts = int(random_starts)
        self.seed = int(seed)
        self.targets = parse_targets(targets) if isinstance(targets, str) else targets
        self.clock = clock if clock is not None else RunClock()
        self.evaluate_at_start = bool(evaluate_at_start)
        self.on_first_crossing = on_first_crossing
        self.records: list[dict[str, Any]] = []
        self._env: gym.Env | None = None
        self._last_samples: int | None = None

    # ------------------------------------------------------------------ SB3 hooks
    def _on_training_start(self) -> None:
        if self.env_id is None or self.env_kwargs is None:
            spec = self.training_env.get_attr("spec", indices=[0])[0]
            if spec is None:
                raise ValueError(
                    "ImitationEvalCallback cannot tell which env to evaluate on (the training env has no "
                    "Gymnasium spec); pass env_id= and env_kwargs= (with clip=...)."
                )
            self.env_id = self.env_id or spec.id
            self.env_kwargs = dict(spec.kwargs) if self.env_kwargs is None else self.env_kwargs
        if self.targets is None:
            self.targets = targets_for_clip((self.env_kwargs or {}).get("clip"), self.reward_kind())
        if self.log_dir is None:
            self.log_dir = Path(self.logger.get_dir() or ".")
        start = self.model.num_timesteps
        self.records = [r for r in read_evaluations(self.log_dir) if int(r["samples"]) <= start]
        self._last_samples = int(self.records[-1]["samples"]) if self.records else None
        super()._on_training_start()  # the child, with the records loaded
        if start == 0 and self.evaluate_at_start and self._last_samples != 0:
            self.evaluate()
        elif self.records:
            self._write()  # drop the records past the checkpoint at once

    def _on_rollout_start(self) -> None:
        samples = self.model.num_timesteps
        per_iteration = self.model.n_envs * int(getattr(self.model, "n_steps", 1))
        if samples != self._last_samples and samples != 0 and (samples // per_iteration) % self.every == 0:
            self.evaluate()
        if self.callback is not None:
            self.callback.on_rollout_start()

    def _on_rollout_end(self) -> None:
        if self.callback is not None:
            self.callback.on_rollout_end()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        try:
            if self.model.num_timesteps != self._last_samples:
                self.evaluate()
            if self.callback is not None:
                self.callback.on_training_end()
        finally:
            if self._env is not None:
                self._env.close()
                self._env = None

    # ------------------------------------------------------------------ evaluation
    def _eval_env(self) -> gym.Env:
        if self._env is None:
            import rfc_gym.envs  # noqa: F401, PLC0415 - registers the ids (RL Zoo imports rfc_gym itself)

            env = gym.make(self.env_id, **(self.env_kwargs or {}))
            want = self.model.observation_space.shape
            if env.observation_space.shape != want:
                env.close()
                raise ValueError(
                    f"the evaluation env {self.env_id} ({self.env_kwargs}) gives observations of shape "
                    f"{env.observation_space.shape}, the policy expects {want}; pass the training env's kwargs."
                )
            self._env = env
        return self._env

    def reward_kind(self) -> str:
        """The evaluated env's reward kind (``"world"`` or ``"local"``)."""
        return str(self._eval_env().unwrapped.reward_kind)

    def _frozen_policy(self) -> LoadedPolicy:
        vec_normalize = self.model.get_vec_normalize_env()
        stats = None
        if vec_normalize is not None:
            # A detached copy of the statistics as they are now (VecNormalize pickles without its
            # venv); normalize_obs does not update them, and the copy cannot see later updates.
            stats = pickle.loads(pickle.dumps(vec_normalize))
            stats.training = False
            stats.norm_reward = False
        return LoadedPolicy(self.model, str(self.env_id), stats, dict(self.env_kwargs or {}))

    def evaluate(self) -> dict[str, Any]:
        """Evaluate now; log, store and return the record."""
        t0 = time.perf_counter()
        env = self._eval_env()
        policy = self._frozen_policy()
        frame0 = record_metrics(rollout_episode(env, policy.act, 0, seed=self.seed))
        random = None
        if self.random_starts:
            episodes = [
                record_metrics(rollout_episode(env, policy.act, "random", seed=self.seed + 1 + k))
                for k in range(self.random_starts)
            ]
            random = aggregate(episodes)
        assert self.targets is not None
        buffer = getattr(self.model, "ep_info_buffer", None) or []
        samples = int(self.model.num_timesteps)
        record = finite_or_none({
            "samples": samples,
            "iteration": samples // (self.model.n_envs * int(getattr(self.model, "n_steps", 1))),
            "wall_s": float(self.clock()),
            "eval_s": time.perf_counter() - t0,
            "train_episode_length": float(np.mean([ep["l"] for ep in buffer])) if len(buffer) else None,
            "frame0": frame0,
            "random": random,
            "targets_met": targets_met(frame0, self.targets),
        })
        crossed_before = {key for key, first in first_crossings(self.records).items() if first is not None}
        self.records.append(record)
        self._last_samples = samples
        self._on_event()  # the child sees the new record (and may add to it) before it is written
        self._write()
        self._log(record)
        new = [key for key, met in record["targets_met"].items() if met and key not in crossed_before]
        if new and self.on_first_crossing is not None:
            self.on_first_crossing(self.model, new, record)
        if self.verbose:
            f = record["frame0"]
            print(
                f"eval @ {samples} samples: {f['num_frames']}/{f['clip_length']} frames, completed={f['completed']}, "
                f"MPJPE root-rel {f['mpjpe_root_relative_mm']:.0f} mm, global {f['mpjpe_global_mm']:.0f} mm"
            )
        return record

    # ------------------------------------------------------------------ outputs
    def summary(self) -> dict[str, Any]:
        """Targets, first crossings and the latest record (what ``imitation.json`` holds)."""
        return {
            "targets": asdict(self.targets) if self.targets is not None else None,
            "every": self.every,
            "random_starts": self.random_starts,
            "first_crossed": first_crossings(self.records),
            "evaluations": len(self.records),
            "latest": self.records[-1] if self.records else None,
        }

    def _write(self) -> None:
        assert self.log_dir is not None
        text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in self.records)
        atomic_write_text(self.log_dir / EVALUATIONS_NAME, text)
        atomic_write_text(self.log_dir / SUMMARY_NAME, json.dumps(self.summary(), indent=2, sort_keys=True) + "\n")

    def _scalars(self, record: Mapping[str, Any]) -> dict[str, float]:
        out: dict[str, float] = {}
        for prefix, metrics in (("eval", record["frame0"]), ("eval_random", record["random"])):
            if not metrics:
                continue
            for name, key in _TB_METRICS:
                # The random starts' aggregate has rates for the booleans (completed_rate, …).
                value = metrics.get(key, metrics.get(f"{key}_rate"))
                if value is not None:
                    out[f"{prefix}/{name}"] = float(value)
        out["eval/wall_clock_s"] = float(record["wall_s"])
        for key, met in record["targets_met"].items():
            out[f"eval/target_{key}"] = float(met)
        return out

    def _log(self, record: Mapping[str, Any]) -> None:
        scalars = self._scalars(record)
        # Straight to SB3's TensorBoard writer with the samples the policy was trained on as the
        # step: a logger.record() here would be dumped with the next rollout's step instead.
        for fmt in getattr(self.logger, "output_formats", []):
            if isinstance(fmt, TensorBoardOutputFormat):
                for key, value in scalars.items():
                    fmt.writer.add_scalar(key, value, int(record["samples"]))
                fmt.writer.flush()
        for key, value in scalars.items():  # stdout / CSV tables, with the next dump
            self.logger.record(key, value, exclude="tensorboard")
