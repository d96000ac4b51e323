"""Gymnasium wrapper streaming an RFC humanoid episode to a rerun ``.rrd`` file.

One wrapper = one :class:`rerun.RecordingStream` with its own random recording id, saved to its
own file, so several wrapped envs (e.g. the members of a vector env) never mix their data.

What is logged at every reset and every ``every``-th step (entity paths in
:mod:`rfc_gym.viz.rerun_log`): the simulated bodies, the reference pose as a translucent ghost
(``env.unwrapped.reference.qpos[env.unwrapped.ref_index]``), the residual force / torque arrows
(``info["residual_force"]``, ``info["residual_torque"]`` at ``info["residual_point"]``), contacts
(``info["contact_pos"]``, ``info["contact_normal_force"]``, friction = ``info["contact_force"]`` −
normal), every ``info["reward_*"]``, the total reward, ‖residual‖ per body and
``info["joint_torque"]``. The info values are logged as given, never recomputed.

Timelines are monotonic over the whole recording: ``step`` counts logged env states (a reset is a
state of its own), ``sim_time`` is the simulated time with each episode starting one ``dt`` after
the previous one ended, so successive episodes follow each other on both timelines.

Durability: the file is written as the episode runs (rerun streams to disk), flushed at every
episode end, and closed with its footer by :meth:`close`, when the wrapper is garbage-collected,
or at interpreter exit (also after an uncaught exception). A file cut short by a hard kill is still
readable with ``rerun.chunk.RrdReader(path).stream()``. The file is therefore written in place, not
through ``rfc_gym._atomic`` (a streamed log that only appeared on success would lose exactly the
crashes it is meant to show); :class:`rfc_gym.sb3.rerun_callback.RerunEvalCallback` records to a
temporary name and renames on success.
"""

from __future__ import annotations

import uuid
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np
import rerun as rr

from rfc_gym.viz import rerun_log as rl

__all__ = ["RerunRecorder"]


def _close_stream(rec: rr.RecordingStream) -> None:
    """Flush and close ``rec``'s file sink (writes the footer). Safe to call at interpreter exit."""
    try:
        rec.flush()
    finally:
        rec.disconnect()


class RerunRecorder(gym.Wrapper):
    """Record an RFC humanoid env to a rerun ``.rrd`` file.

    ============================  ================================================================
    ``path``                      destination ``.rrd`` (parent folders are created); None: disabled
    ``recording_name``            name shown in the viewer (default: the file's stem)
    ``log_reference``             draw the reference pose as a ghost under ``world/ref``
    ``log_contacts``              draw contact points and normal / friction force arrows
    ``force_scale``               residual force arrows, m per N (default 1 m per 500 N)
    ``torque_scale``              residual torque arrows, m per N·m (default 1 m per 100 N·m)
    ``contact_force_scale``       contact force arrows, m per N (default 1 m per 500 N)
    ``every``                     log every ``every``-th step (resets and episode ends always)
    ``enabled``                   False: no stream is created and the wrapper only forwards
    ``recording_id``              rerun recording id (default: a fresh UUID4)
    ============================  ================================================================

    The wrapped env must expose, on ``env.unwrapped``: ``model``, ``data``, ``reference``
    (with ``qpos (T, nq)``), ``ref_index``, ``dt``, ``residual_body_names``, ``num_joint_actions``.
    """

    def __init__(
        self,
        env: gym.Env,
        path: str | Path | None,
        recording_name: str | None = None,
        log_reference: bool = True,
        log_contacts: bool = True,
        force_scale: float = rl.DEFAULT_FORCE_SCALE,
        torque_scale: float = rl.DEFAULT_TORQUE_SCALE,
        contact_force_scale: float = rl.DEFAULT_CONTACT_FORCE_SCALE,
        every: int = 1,
        enabled: bool = True,
        recording_id: str | None = None,
    ) -> None:
        super().__init__(env)
        if int(every) < 1:
            raise ValueError(f"every must be an integer >= 1 (log every N-th step), got {every!r}")
        for name, scale in (("force_scale", force_scale), ("torque_scale", torque_scale),
                            ("contact_force_scale", contact_force_scale)):
            if not scale > 0:
                raise ValueError(f"{name} must be > 0 (metres of arrow per unit), got {scale!r}")
        self.enabled: bool = bool(enabled) and path is not None
        self.path: Path | None = Path(path) if path is not None else None
        self.log_reference = log_reference
        self.log_contacts = log_contacts
        self.force_scale = float(force_scale)
        self.torque_scale = float(torque_scale)
        self.contact_force_scale = float(contact_force_scale)
        self.every = int(every)
        self.recording_id: str | None = None
        self._rec: rr.RecordingStream | None = None
        if not self.enabled:
            return
        assert self.path is not None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        rec = rl.new_recording(
            recording_name if recording_name is not None else self.path.stem,
            recording_id=self.recording_id,
        )
        rec.save(str(self.path), default_blueprint=rl.default_blueprint())
        self._rec = rec
        # Closes the file (footer included) on close(), garbage collection or interpreter exit;
        # it holds the stream, not self, so it never keeps the wrapper alive.
        self._finalizer = weakref.finalize(self, _close_stream, rec)
        self._static_logged = False
        self._ref_data: mujoco.MjData | None = None
        self._joint_names: list[str] | None = None
        self._step_index = -1  # value of the `step` timeline at the last logged state
        self._episode = -1
        self._episode_steps = 0
        self._time_base = 0.0  # recorded sim_time at the start of the current episode, s
        self._t0 = 0.0  # data.time at the start of the current episode, s
        self._last_time = 0.0  # recorded sim_time of the last state, s

    # ---------------------------------------------------------------- gym API

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if self._rec is not None:
            self._episode += 1
            self._episode_steps = 0
            self._t0 = float(self.env.unwrapped.data.time)
            # The new episode starts one control step after the previous one's last state.
            self._time_base = 0.0 if self._episode == 0 else self._last_time + self._dt()
            self._log_state(info, reward=None)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._rec is not None:
            self._episode_steps += 1
            done = bool(terminated) or bool(truncated)
            if done or self._episode_steps % self.every == 0:
                self._log_state(info, reward=float(reward))
            if done:
                self._rec.flush()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.close_recording()
        super().close()

    # ---------------------------------------------------------------- recording

    def flush(self) -> None:
        """Push everything logged so far to the file (blocking)."""
        if self._rec is not None:
            self._rec.flush()

    def close_recording(self) -> None:
        """Finish the ``.rrd`` file (footer included) but keep the wrapped env open."""
        if self._rec is not None:
            self._rec = None
            self._finalizer()

    @property
    def recording(self) -> rr.RecordingStream | None:
        """The open recording stream (None when disabled or closed)."""
        return self._rec

    def _dt(self) -> float:
        base = self.env.unwrapped
        dt = getattr(base, "dt", None)
        return float(dt) if dt is not None else float(base.model.opt.timestep)

    def _log_static(self) -> None:
        assert self._rec is not None
        base = self.env.unwrapped
        rl.log_model_static(self._rec, base.model, rl.SIM_ROOT)
        if self.log_reference:
            rl.log_model_static(self._rec, base.model, rl.REF_ROOT, rgba=rl.GHOST_RGBA)
            self._ref_data = mujoco.MjData(base.model)
        rl.log_arrow_scales(self._rec, self.force_scale, self.torque_scale, self.contact_force_scale)
        self._joint_names = rl.joint_action_names(
            base.model, int(getattr(base, "num_joint_actions", base.model.nu))
        )
        self._static_logged = True

    def _log_state(self, info: Mapping[str, Any], reward: float | None) -> None:
        rec = self._rec
        assert rec is not None
        if not self._static_logged:
            self._log_static()
        base = self.env.unwrapped
        model, data = base.model, base.data
        self._step_index += 1
        self._last_time = self._time_base + (float(data.time) - self._t0)
        rl.set_time(rec, self._step_index, self._last_time)

        rl.log_bodies(rec, model, data, rl.SIM_ROOT)
        if self.log_reference and self._ref_data is not None:
            ref_qpos = np.asarray(base.reference.qpos)
            frame = min(max(int(base.ref_index), 0), len(ref_qpos) - 1)
            rl.log_reference_pose(rec, model, self._ref_data, ref_qpos[frame], rl.REF_ROOT)

        names = list(getattr(base, "residual_body_names", []))
        if "residual_force" in info and "residual_point" in info:
            forces = np.asarray(info["residual_force"], dtype=float).reshape(-1, 3)
            torques = info.get("residual_torque")
            torques = None if torques is None else np.asarray(torques, dtype=float).reshape(-1, 3)
            rl.log_residual(
                rec, info["residual_point"], forces, torques, names=names,
                force_scale=self.force_scale, torque_scale=self.torque_scale,
            )
            rl.log_residual_magnitudes(rec, forces, torques, names)
        else:
            # No residual this state (e.g. a reset): clear the previous episode's arrows.
            empty = np.zeros((0, 3))
            rl.log_residual(rec, empty, empty, empty)

        if self.log_contacts:
            if "contact_pos" in info and "contact_force" in info and "contact_normal_force" in info:
                normal = np.asarray(info["contact_normal_force"], dtype=float).reshape(-1, 3)
                total = np.asarray(info["contact_force"], dtype=float).reshape(-1, 3)
                rl.log_contacts(
                    rec, info["contact_pos"], normal, total - normal,
                    force_scale=self.contact_force_scale,
                )
            else:
                empty = np.zeros((0, 3))
                rl.log_contacts(rec, empty, empty, empty)

        rl.log_reward_terms(rec, info, reward)
        if "joint_torque" in info and self._joint_names is not None:
            rl.log_joint_torques(rec, info["joint_torque"], self._joint_names)
