"""Gymnasium wrapper streaming an RFC humanoid episode to a rerun ``.rrd`` file.

One wrapper = one :class:`rerun.RecordingStream` with its own random recording id, saved to its
own file, so several wrapped envs (e.g. the members of a vector env) never mix their data.

What is logged at every reset and every ``every``-th step (entity paths in
:mod:`rfc_gym.viz.rerun_log`, batched layout): the simulated humanoid (all its capsules as one
``Capsules3D`` entity, its body origins as one ``Points3D``; per-body ``Transform3D`` axes with
``log_body_transforms=True``), the reference pose as a translucent ghost
(``env.unwrapped.reference.qpos[env.unwrapped.ref_index]``, same layout under ``world/ref``), the
residual force / torque arrows (``info["residual_force"]``, ``info["residual_torque"]`` at
``info["residual_point"]``), contacts (``info["contact_pos"]``, ``info["contact_normal_force"]``,
friction = ``info["contact_force"]`` − normal), every ``info["reward_*"]``, the total reward,
‖residual‖ per body (one multi-series entity each for forces and torques) and
``info["joint_torque"]`` (one multi-series entity ``scalars/torque``). The info values are logged
as given, never recomputed.

Cost: about a dozen log calls per logged state (BENCHMARKS.md, "Rerun recording cost"). The
scalars are buffered and sent with ``rr.send_columns`` at every episode end, every
:data:`SCALAR_SEND_ROWS` states, on :meth:`RerunRecorder.flush` and on close; the 3D entities are
streamed as they are logged (a live viewer, ``spawn=True``, shows the scalars of an episode once
it ends).

Timelines are monotonic over the whole recording: ``step`` counts logged env states (a reset is a
state of its own), ``sim_time`` is the simulated time with each episode starting one ``dt`` after
the previous one ended, so successive episodes follow each other on both timelines.

Durability: the file is written as the episode runs (rerun streams to disk), flushed at every
episode end, and closed with its footer (buffered scalars sent first) by :meth:`close`, when the
wrapper is garbage-collected, or at interpreter exit (also after an uncaught exception). A file
cut short by a hard kill is still readable with ``rerun.chunk.RrdReader(path).stream()``; it lacks
the scalars of the states since the last send. The file is therefore written in place, not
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

__all__ = ["RerunRecorder", "SCALAR_SEND_ROWS"]

#: Buffered scalar rows (logged states) after which they are sent even within an episode: bounds
#: both the memory held and what a hard kill can lose.
SCALAR_SEND_ROWS = 512
#: Files an open RerunRecorder of this process writes (resolved paths): a second recorder on the
#: same file would truncate it and interleave two streams, so it is refused.
_OPEN_PATHS: set[str] = set()


def _close_stream(rec: rr.RecordingStream, scalars: rl.ScalarBuffer, path_key: str | None = None) -> None:
    """Send buffered scalars, flush and close ``rec``'s sinks (writes the footer). Safe at exit."""
    try:
        scalars.send(rec)
        rec.flush()
    finally:
        rec.disconnect()
        _OPEN_PATHS.discard(path_key)


class RerunRecorder(gym.Wrapper):
    """Record an RFC humanoid env to a rerun ``.rrd`` file.

    ============================  ================================================================
    ``path``                      destination ``.rrd`` (parent folders are created); None: disabled;
                                  a file another open recorder writes is refused
    ``recording_name``            name shown in the viewer (default: the file's stem)
    ``log_reference``             draw the reference pose as a ghost under ``world/ref``
    ``log_contacts``              draw contact points and normal / friction force arrows
    ``force_scale``               residual force arrows, m per N (default 1 m per 500 N)
    ``torque_scale``              residual torque arrows, m per N·m (default 1 m per 100 N·m)
    ``contact_force_scale``       contact force arrows, m per N (default 1 m per 500 N)
    ``every``                     log every ``every``-th step (resets and episode ends always)
    ``enabled``                   False: no stream is created and the wrapper only forwards
    ``recording_id``              rerun recording id (default: a fresh UUID4)
    ``log_body_transforms``       also one ``Transform3D`` per body per state (drawn as axes
                                  under ``<root>/frames/<body>``); off by default: it is one log
                                  call per body, and the geoms and body origins already show
                                  the pose
    ``spawn``                     also stream live to a rerun viewer started with ``rr.spawn``
                                  (needs a display and the ``rerun`` executable of rerun-sdk)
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
        log_body_transforms: bool = False,
        spawn: bool = False,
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
        self.log_body_transforms = bool(log_body_transforms)
        self.recording_id: str | None = None
        self._rec: rr.RecordingStream | None = None
        if not self.enabled:
            return
        assert self.path is not None
        path_key = str(self.path.resolve())
        if path_key in _OPEN_PATHS:
            raise ValueError(
                f"another RerunRecorder is already writing {self.path}; give each recorder its own file "
                "(or close the first one)"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        rec = rl.new_recording(
            recording_name if recording_name is not None else self.path.stem,
            recording_id=self.recording_id,
        )
        blueprint = rl.default_blueprint()
        if spawn:
            # Start the viewer, then stream to it and to the file (one sink each).
            rec.spawn(connect=False)
            rec.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink(), default_blueprint=blueprint)
        else:
            rec.save(str(self.path), default_blueprint=blueprint)
        self._rec = rec
        self._scalars = rl.ScalarBuffer()
        _OPEN_PATHS.add(path_key)
        # Closes the file (footer included) on close(), garbage collection or interpreter exit;
        # it holds the stream and the buffer, not self, so it never keeps the wrapper alive.
        self._finalizer = weakref.finalize(self, _close_stream, rec, self._scalars, path_key)
        self._static_logged = False
        self._ref_data: mujoco.MjData | None = None
        self._sim_layout: rl.HumanoidLayout | None = None
        self._ref_layout: rl.HumanoidLayout | None = None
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
            self._scalars.send(self._rec)  # an episode cut short by this reset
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
            if done or len(self._scalars) >= SCALAR_SEND_ROWS:
                self._scalars.send(self._rec)
            if done:
                self._rec.flush()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.close_recording()
        super().close()

    # ---------------------------------------------------------------- recording

    def flush(self) -> None:
        """Send the buffered scalars and push everything logged so far to the file (blocking)."""
        if self._rec is not None:
            self._scalars.send(self._rec)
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
        rec = self._rec
        assert rec is not None
        base = self.env.unwrapped
        model = base.model
        self._sim_layout = rl.log_humanoid_static(
            rec, model, rl.SIM_ROOT, body_frames=self.log_body_transforms,
        )
        if self.log_reference:
            # One floor is enough: the ghost leaves out the geoms welded to the world.
            self._ref_layout = rl.log_humanoid_static(
                rec, model, rl.REF_ROOT, rgba=rl.GHOST_RGBA, include_fixed=False,
                body_frames=self.log_body_transforms,
            )
            self._ref_data = mujoco.MjData(model)
        names = [str(n) for n in getattr(base, "residual_body_names", [])]
        rl.log_arrow_scales(rec, self.force_scale, self.torque_scale, self.contact_force_scale)
        rl.log_force_styles(rec, names)
        self._joint_names = rl.joint_action_names(
            model, int(getattr(base, "num_joint_actions", model.nu))
        )
        if names:
            self._scalars.name_series(rec, rl.RESIDUAL_FORCE_SCALARS, names)
            self._scalars.name_series(rec, rl.RESIDUAL_TORQUE_SCALARS, names)
        self._scalars.name_series(rec, rl.JOINT_TORQUE_SCALARS, self._joint_names)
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
        step, t = self._step_index, self._last_time
        rl.set_time(rec, step, t)

        assert self._sim_layout is not None
        rl.log_humanoid_pose(rec, self._sim_layout, model, data)
        if self._ref_layout is not None and self._ref_data is not None:
            ref_qpos = np.asarray(base.reference.qpos)
            frame = min(max(int(base.ref_index), 0), len(ref_qpos) - 1)
            self._ref_data.qpos[:] = ref_qpos[frame]
            mujoco.mj_kinematics(model, self._ref_data)
            rl.log_humanoid_pose(rec, self._ref_layout, model, self._ref_data)

        if "residual_force" in info and "residual_point" in info:
            forces = np.asarray(info["residual_force"], dtype=float).reshape(-1, 3)
            torques = info.get("residual_torque")
            torques = None if torques is None else np.asarray(torques, dtype=float).reshape(-1, 3)
            rl.log_residual_vectors(
                rec, info["residual_point"], forces, torques,
                force_scale=self.force_scale, torque_scale=self.torque_scale,
            )
            if len(forces):
                self._scalars.add(rl.RESIDUAL_FORCE_SCALARS, step, t, np.linalg.norm(forces, axis=1))
                if torques is not None:
                    self._scalars.add(rl.RESIDUAL_TORQUE_SCALARS, step, t, np.linalg.norm(torques, axis=1))
        else:
            # No residual this state (e.g. a reset): clear the previous episode's arrows.
            empty = np.zeros((0, 3))
            rl.log_residual_vectors(rec, empty, empty, empty)

        if self.log_contacts:
            if "contact_pos" in info and "contact_force" in info and "contact_normal_force" in info:
                normal = np.asarray(info["contact_normal_force"], dtype=float).reshape(-1, 3)
                total = np.asarray(info["contact_force"], dtype=float).reshape(-1, 3)
                rl.log_contact_vectors(
                    rec, info["contact_pos"], normal, total - normal,
                    force_scale=self.contact_force_scale,
                )
            else:
                empty = np.zeros((0, 3))
                rl.log_contact_vectors(rec, empty, empty, empty)

        for key, value in info.items():
            if key.startswith("reward_") and np.ndim(value) == 0:
                term = rr.escape_entity_path_part(key[len("reward_"):])
                self._scalars.add(f"{rl.REWARD_SCALARS}/{term}", step, t, float(value))
        if reward is not None:
            self._scalars.add(f"{rl.REWARD_SCALARS}/total", step, t, float(reward))
        if "joint_torque" in info and self._joint_names is not None:
            torque = np.asarray(info["joint_torque"], dtype=float).ravel()
            if len(torque) == len(self._joint_names):
                self._scalars.add(rl.JOINT_TORQUE_SCALARS, step, t, torque)
