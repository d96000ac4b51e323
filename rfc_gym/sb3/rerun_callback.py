"""SB3 callback: every K rollouts, record one evaluation episode to ``run_dir/rerun/iter_XXXX.rrd``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from rfc_gym._atomic import atomic_path
from rfc_gym.wrappers.rerun_recorder import RerunRecorder

__all__ = ["RerunEvalCallback", "DEFAULT_MAX_EPISODE_STEPS"]

# Safety cap on one evaluation episode when the env has no time limit of its own (policy steps).
DEFAULT_MAX_EPISODE_STEPS = 10_000


class RerunEvalCallback(BaseCallback):
    """Record one deterministic evaluation episode every ``every_iterations`` rollouts.

    The file for iteration n (n-th collected rollout, counted from 1) is
    ``run_dir/rerun/iter_{n:04d}.rrd``; it is recorded under a temporary name and renamed when the
    episode is complete, so a file with the final name is always whole.

    :param eval_env_fn: builds the (single, non-vectorised) evaluation env; called once, on the
        first recording, and the env is reused (closed at the end of training).
    :param run_dir: the run's folder; recordings go to ``run_dir/rerun/``.
    :param every_iterations: K, record after every K-th rollout.
    :param deterministic: use the policy's deterministic action (its mean).
    :param obs_normalizer: maps a raw observation to what the policy expects. None: the model's
        ``VecNormalize`` (``model.get_vec_normalize_env().normalize_obs``) when it has one,
        otherwise the identity.
    :param max_episode_steps: cap on the recorded episode's length, policy steps.
    :param recorder_kwargs: extra keyword arguments for :class:`RerunRecorder` (scales, ``every``…).
    :param seed: reset seed of the evaluation env (None: unseeded).
    """

    def __init__(
        self,
        eval_env_fn: Callable[[], gym.Env],
        run_dir: str | Path,
        every_iterations: int = 10,
        deterministic: bool = True,
        obs_normalizer: Callable[[Any], Any] | None = None,
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        recorder_kwargs: dict[str, Any] | None = None,
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if int(every_iterations) < 1:
            raise ValueError(f"every_iterations must be >= 1 (rollouts between recordings), got {every_iterations!r}")
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps!r}")
        self.eval_env_fn = eval_env_fn
        self.run_dir = Path(run_dir)
        self.every_iterations = int(every_iterations)
        self.deterministic = deterministic
        self.obs_normalizer = obs_normalizer
        self.max_episode_steps = int(max_episode_steps)
        self.recorder_kwargs = dict(recorder_kwargs or {})
        self.seed = seed
        self.iteration = 0
        self.recordings: list[Path] = []
        self._eval_env: gym.Env | None = None

    @property
    def rerun_dir(self) -> Path:
        return self.run_dir / "rerun"

    def recording_path(self, iteration: int) -> Path:
        return self.rerun_dir / f"iter_{iteration:04d}.rrd"

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.iteration += 1
        if self.iteration % self.every_iterations == 0:
            self.record_episode(self.iteration)

    def _on_training_end(self) -> None:
        if self._eval_env is not None:
            self._eval_env.close()
            self._eval_env = None

    def _normalizer(self) -> Callable[[Any], Any]:
        if self.obs_normalizer is not None:
            return self.obs_normalizer
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            # Uses the running statistics as they are now (normalize_obs does not update them).
            return vec_normalize.normalize_obs
        return lambda obs: obs

    def record_episode(self, iteration: int) -> Path:
        """Run one evaluation episode with the current policy and save it; returns the file."""
        if self._eval_env is None:
            self._eval_env = self.eval_env_fn()
        normalize = self._normalizer()
        dest = self.recording_path(iteration)
        total_reward = 0.0
        steps = 0
        with atomic_path(dest, suffix=".rrd") as tmp:
            recorder = RerunRecorder(
                self._eval_env, tmp, recording_name=f"{self.run_dir.name} iter {iteration}",
                **self.recorder_kwargs,
            )
            try:
                obs, _ = recorder.reset(seed=self.seed)
                while steps < self.max_episode_steps:
                    action, _ = self.model.predict(normalize(obs), deterministic=self.deterministic)
                    obs, reward, terminated, truncated, _ = recorder.step(np.asarray(action))
                    total_reward += float(reward)
                    steps += 1
                    if terminated or truncated:
                        break
            finally:
                # Close only the recording: the eval env is reused for the next recording.
                recorder.close_recording()
        self.recordings.append(dest)
        self.logger.record("rerun/episode_return", total_reward)
        self.logger.record("rerun/episode_length", steps)
        if self.verbose:
            print(f"rerun: iteration {iteration}: {steps} steps, return {total_reward:.2f} -> {dest}")
        return dest
