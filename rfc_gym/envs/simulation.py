"""One simulated humanoid tracking a reference: the physics core shared by the single and the
vector env (so both produce identical transitions).

It owns its ``MjModel`` copy (Explicit residuals write site positions and actuator gears into the
model) and its ``MjData``; it turns an action into controls, steps the physics ``frame_skip`` times
and reports what was applied. Rewards, observations and episode logic live elsewhere.

MuJoCo prints each warning (e.g. "Nan, Inf or huge value in QACC") to stdout and appends it to
``MUJOCO_LOG.TXT`` in the working folder, once per ``MjData`` reset. Building a
:class:`HumanoidSim` routes those messages to the ``logging`` logger ``rfc_gym.mujoco`` at DEBUG
level instead (:func:`route_mujoco_warnings`; a handler the program installed itself is kept),
and :meth:`HumanoidSim.simulate` reads MjData's warning counters, so the env reports each kind
of warning once per episode (``info["mujoco_warnings"]`` and a :class:`SimulationWarning`).
"""

from __future__ import annotations

import copy
import logging
import math
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

from rfc_gym.config import HumanoidConfig
from rfc_gym.envs.contacts import all_pyramidal_condim3, contact_forces_world
from rfc_gym.envs.control import CONTROLLERS, TARGET_MODES, StablePD
from rfc_gym.envs.residual import (
    EXPLICIT_PER_BODY,
    RESIDUAL_MODES,
    ResidualState,
    add_explicit_actuators,
    implicit_generalized_force,
    residual_action_size,
    rotate_scalar,
)
from rfc_gym.mocap.asf import read_asf
from rfc_gym.mocap.humanoid import END_EFFECTORS, build_humanoid
from rfc_gym.mocap.reference import ReferenceMotion

_MUJOCO_LOG = logging.getLogger("rfc_gym.mujoco")


class SimulationWarning(RuntimeWarning):
    """A MuJoCo warning raised while stepping an rfc_gym env (issued once per episode and kind)."""


def _log_mujoco_message(message: str) -> None:
    """MuJoCo's warning handler: the message to the debug log. It never raises: an exception
    thrown back into MuJoCo's C code aborts the process."""
    try:
        _MUJOCO_LOG.debug("%s", message.strip())
    except BaseException:  # noqa: BLE001 - see above; logging failures are not worth a crash
        pass


def route_mujoco_warnings() -> None:
    """Send MuJoCo's warning messages to ``logging`` (logger ``rfc_gym.mujoco``, DEBUG) instead of
    stdout and ``MUJOCO_LOG.TXT`` in the working folder, unless the program set its own handler
    (``mujoco.set_mju_user_warning``). The envs report the warnings themselves, from MjData's
    counters (:meth:`HumanoidSim.simulate`)."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_log_mujoco_message)


def warn_simulation(messages: tuple[str, ...], where: str) -> None:
    """Issue a :class:`SimulationWarning` per MuJoCo warning text of one env step; ``where``
    names the env (kept short: Python shows each distinct message once per location by default)."""
    for text in messages:
        warnings.warn(f"MuJoCo warning in {where}: {text}", SimulationWarning, stacklevel=3)


# Warnings that mean the integration can no longer be trusted.
_FATAL_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)
_FATAL_WARNING_IDS = tuple(int(w) for w in _FATAL_WARNINGS)
# Body id of the humanoid's root (the free joint's body; 0 is MuJoCo's world body).
ROOT_BODY = 1
#: Bounds of a trusted state, which bound every observation entry (see ``observations.py``: its
#: velocities are rotations of qvel's parts, its positions qpos[2:]). A human body's joints move
#: under ~50 rad/s, so ‖qvel‖ (58 dofs) stays far below 1000 in any real motion; a state past a
#: bound is a simulation blow-up that MuJoCo did not warn about (e.g. residual wrenches pumping
#: energy in), and the step is flagged unstable like a MuJoCo warning.
MAX_QVEL_NORM = 1e3  # ‖qvel‖₂: m/s and rad/s mixed
MAX_QPOS_NORM = 1e3  # ‖qpos[2:]‖₂: root height (m), root quaternion, hinge angles (rad)
_MAX_QVEL_SQ = MAX_QVEL_NORM**2
_MAX_QPOS_SQ = MAX_QPOS_NORM**2


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    """``ids`` as a slice when they are consecutive ascending (basic indexing: a view, ~5× cheaper
    than a fancy-index gather or scatter on these small arrays), else ``ids`` itself."""
    ids = np.asarray(ids)
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


# The residual state of residual="none": no bodies (read-only, shared by every step's info).
_NO_RESIDUAL = np.zeros((0, 3))
_NO_RESIDUAL.flags.writeable = False


@dataclass(frozen=True)
class SimOptions:
    """Knobs of the physics core (see the env's docstring table for their meaning)."""

    residual: str = "implicit"
    residual_bodies: tuple[str, ...] | None = None
    residual_scale: float = 100.0
    contact_scale: float = 1.0
    controller: str = "native"
    frame_skip: int = 15
    gain_multiplier: float = 1.0
    target_mode: str = "reference"
    reference_target_scale: float = 0.5


class HumanoidSim:
    """The humanoid's model and data plus the action → physics step.

    :param template: another, not yet stepped, ``HumanoidSim`` built with the same reference,
        config and options; its compiled model is copied instead of building the humanoid again
        (the vector env builds N cores this way: one build, N−1 ``MjModel`` copies).
    """

    def __init__(
        self,
        reference: ReferenceMotion,
        config: HumanoidConfig,
        options: SimOptions,
        template: HumanoidSim | None = None,
    ):
        if options.residual not in RESIDUAL_MODES:
            raise ValueError(f"residual must be one of {RESIDUAL_MODES}, got {options.residual!r}")
        if options.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {options.controller!r}")
        if options.target_mode not in TARGET_MODES:
            raise ValueError(f"target_mode must be one of {TARGET_MODES}, got {options.target_mode!r}")
        if options.frame_skip < 1:
            raise ValueError(f"frame_skip must be ≥ 1, got {options.frame_skip}")
        self.options = options
        self.reference = reference
        if template is not None:
            if template.options != options or template.reference is not reference:
                raise ValueError("template must be a HumanoidSim with the same reference and options")
            hum = template.humanoid
        else:
            hum = build_humanoid(
                read_asf(reference.skeleton_path), config, actuator="position" if options.controller == "native" else "motor"
            )
        self.humanoid = hum
        self.body_names = list(hum.bodies)
        if template is not None:
            # An exact copy of the template's compiled model (its per-step fields, the Explicit
            # site positions and gears, are rewritten before every step).
            self.model = copy.deepcopy(template.model)
            self.residual_body_names = list(template.residual_body_names)
        elif options.residual == "explicit":
            names = list(options.residual_bodies) if options.residual_bodies is not None else list(self.body_names)
            unknown = [n for n in names if n not in self.body_names]
            if unknown or not names:
                raise ValueError(
                    f"unknown residual bodies {unknown or names}; valid bodies: {', '.join(self.body_names)}"
                )
            add_explicit_actuators(hum.spec, names)
            self.model = hum.spec.compile()
            self.residual_body_names = names
        else:
            if options.residual_bodies is not None:
                raise ValueError("residual_bodies only applies to residual='explicit'")
            self.model = hum.model
            self.residual_body_names = ["root"] if options.residual == "implicit" else []
        m = self.model
        route_mujoco_warnings()
        self.data = mujoco.MjData(m)
        self.nj = hum.num_hinges
        self.hinge_qpos = slice(7, 7 + self.nj)
        self.hinge_dofs = slice(6, 6 + self.nj)
        self.num_residual_actions = residual_action_size(options.residual, len(self.residual_body_names))
        self.action_size = self.nj + self.num_residual_actions

        rng = np.array([h.range if h.range else (-np.pi, np.pi) for h in hum.hinges])
        self.target_center = rng.mean(axis=1)
        self.target_half = 0.5 * (rng[:, 1] - rng[:, 0])
        self.kp = hum.kp * options.gain_multiplier
        self.kd = hum.kd * options.gain_multiplier
        self.torque_limit = hum.torque_limit
        if options.controller == "native":
            m.actuator_gainprm[: self.nj, 0] = self.kp
            m.actuator_biasprm[: self.nj, 1] = -self.kp
            m.actuator_biasprm[: self.nj, 2] = -self.kd
            self.stable_pd = None
        else:
            self.stable_pd = StablePD(m, self.kp, self.kd, self.torque_limit, self.hinge_dofs)

        self.body_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.body_names])
        self.ee_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in END_EFFECTORS])
        # Parent index of each body within body_names (−1 for the root), for local rotations.
        self.parent_index = np.array([int(m.body_parentid[b]) - 1 for b in self.body_ids])
        self.parent_index[0] = -1
        if options.residual == "explicit":
            self.res_body_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.residual_body_names])
            self.res_site_ids = np.array(
                [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"residual_{n}") for n in self.residual_body_names]
            )
            self.res_act_ids = np.array(
                [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"residual_{n}") for n in self.residual_body_names]
            )
            self.data.ctrl[self.res_act_ids] = 1.0
            m.site_sameframe[self.res_site_ids] = 0  # site_pos changes every step: no "same frame as body" shortcut
            # Per-step targets of apply_action: views of the model's site positions and gears
            # (slices when the ids are consecutive, as add_explicit_actuators creates them).
            self._res_site_idx = _as_slice(self.res_site_ids)
            self._res_act_idx = _as_slice(self.res_act_ids)
            self._res_body_idx = _as_slice(self.res_body_ids)
        self.target = np.zeros(self.nj)
        # The implicit generalized force of the current step (6 floats: world force, local torque).
        self._implicit_force: tuple[float, ...] = (0.0,) * 6
        # Views into MjData's buffers (stable for the data's lifetime): attribute access on
        # MjData costs ~0.1–0.4 µs per call and these are read every step.
        self._warning_number = self.data.warning.number
        self._warning_lastinfo = self.data.warning.lastinfo
        #: Texts of the MuJoCo warnings the last :meth:`simulate` raised for the first time since
        #: the state was set (so each kind once per episode); empty almost always.
        self.last_warnings: tuple[str, ...] = ()
        self._qpos = self.data.qpos
        self._qpos_tail = self.data.qpos[2:]
        self._qvel = self.data.qvel
        self._ctrl = self.data.ctrl
        self._qfrc_applied = self.data.qfrc_applied
        self._xquat = self.data.xquat
        self._xpos = self.data.xpos
        self._subtree_com = self.data.subtree_com
        self._actuator_force = self.data.actuator_force
        self._site_pos = m.site_pos
        self._actuator_gear = m.actuator_gear
        self._frame_skip = options.frame_skip
        self._native = options.controller == "native"
        self._range_targets = options.target_mode == "range"
        self._neutral_targets = options.target_mode == "neutral"
        self._mode = options.residual
        # With the pyramidal cone and condim 3 everywhere, contacts() decodes all at once.
        self._pyramid3 = all_pyramidal_condim3(m)

    # ------------------------------------------------------------------ state
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        d = self.data
        mujoco.mj_resetData(self.model, d)
        if self.options.residual == "explicit":
            d.ctrl[self.res_act_ids] = 1.0
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(self.model, d)

    def _new_warnings(self, before: list[int], after: list[int]) -> tuple[str, ...]:
        """MuJoCo's texts of the warning kinds whose counter left 0 between ``before`` and ``after``."""
        info = self._warning_lastinfo
        return tuple(mujoco.mju_warningText(k, int(info[k])) for k, (a, b) in enumerate(zip(before, after)) if b and not a)

    # ------------------------------------------------------------------ step
    def apply_action(self, action: np.ndarray, ref_next_hinges: np.ndarray | None) -> None:
        """Set PD targets and residual wrenches from a clipped action in [-1, 1]."""
        nj = self.nj
        a_joint = action[:nj]
        if self._range_targets:
            self.target = self.target_center + a_joint * self.target_half
        elif self._neutral_targets:
            # The paper's mapping: a fixed neutral pose (the skeleton's rest pose, all hinges 0)
            # plus a scaled action.
            self.target = a_joint * self.options.reference_target_scale
        else:
            self.target = ref_next_hinges + a_joint * self.options.reference_target_scale
        if self._native:
            self._ctrl[:nj] = self.target
        res = action[nj:]
        if self._mode == "implicit":
            self._implicit_force = implicit_generalized_force(res, self._qpos[3:7], self.options.residual_scale)
            self._qfrc_applied[0:6] = self._implicit_force
        elif self._mode == "explicit":
            o = self.options
            r = res.reshape(-1, EXPLICIT_PER_BODY)  # per body: contact point (3), force (3), torque (3)
            self._site_pos[self._res_site_idx] = r[:, 0:3] * o.contact_scale
            self._actuator_gear[self._res_act_idx] = r[:, 3:9] * o.residual_scale

    def simulate(self) -> bool:
        """Step the physics ``frame_skip`` times. Returns False if the state became invalid: a
        MuJoCo warning (bad qpos / qvel / qacc), a non-finite value, or ‖qvel‖ > :data:`MAX_QVEL_NORM`
        or ‖qpos[2:]‖ > :data:`MAX_QPOS_NORM`."""
        m, d = self.model, self.data
        warn0 = self._warning_number.tolist()
        self.last_warnings = ()
        if self.stable_pd is None:
            # nstep: the frame_skip steps in one C call (the GIL released once, not per step).
            mujoco.mj_step(m, d, self._frame_skip)
        else:
            spd = self.stable_pd
            for _ in range(self.options.frame_skip):
                mujoco.mj_step1(m, d)
                d.ctrl[: self.nj] = spd.torque(d, self.target)
                mujoco.mj_step2(m, d)
        warn1 = self._warning_number.tolist()
        if warn1 != warn0:
            self.last_warnings = self._new_warnings(warn0, warn1)
            if any(warn1[k] != warn0[k] for k in _FATAL_WARNING_IDS):
                return False
        # Two dot products check finiteness and the bounds at once (a NaN or inf makes the squared
        # norm NaN or inf, and the comparison False): ~1 µs, against ~1 ms of physics.
        # The root's x-y (not observed) need only be finite.
        qv, qp, q = self._qvel, self._qpos_tail, self._qpos
        return bool(np.dot(qv, qv) <= _MAX_QVEL_SQ and np.dot(qp, qp) <= _MAX_QPOS_SQ and math.isfinite(q[0] + q[1]))

    def residual_state(self) -> ResidualState:
        """World-frame residual wrenches applied in the last substep (call before ``refresh``)."""
        mode = self._mode
        if mode == "implicit":
            f = self._implicit_force  # = qfrc_applied[0:6], as written by apply_action
            w, x, y, z = self._xquat[ROOT_BODY].tolist()
            tau = rotate_scalar(w, x, y, z, f[3], f[4], f[5])  # root-local → world
            return ResidualState(np.array([f[0:3]]), np.array([tau]), self._xpos[ROOT_BODY : ROOT_BODY + 1].copy())
        if mode == "explicit":
            # The gears are (f_j, τ_j) · residual_scale in the body frame; rotate both to world at once.
            gear = self._actuator_gear[self._res_act_idx].reshape(-1, 2, 3)
            rot = self.data.xmat[self._res_body_idx].reshape(-1, 3, 3)
            world = np.matmul(gear, rot.transpose(0, 2, 1))  # row k: (R · gear_k)ᵀ
            point = self.data.site_xpos[self._res_site_idx].copy()
            return ResidualState(world[:, 0].copy(), world[:, 1].copy(), point)
        return ResidualState(_NO_RESIDUAL, _NO_RESIDUAL, _NO_RESIDUAL)

    def refresh(self) -> None:
        """Recompute kinematics and CoM for the post-step state (mj_step leaves them one substep old)."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def features(self) -> dict[str, np.ndarray]:
        """Arrays the rewards need, without a batch axis (world frame)."""
        d = self.data
        return {
            "body_quat": d.xquat[self.body_ids],
            "qvel": d.qvel,
            "ee_pos": d.xpos[self.ee_ids],
            "com": d.subtree_com[self.body_ids[0]],
            "root_pos": d.qpos[0:3],
            "root_quat": d.qpos[3:7],
        }

    def contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contact points (ncon, 3) and total / normal contact forces (ncon, 3), world, m and N."""
        return contact_forces_world(self.model, self.data, self._pyramid3)

    def joint_torque(self) -> np.ndarray:
        return self._actuator_force[: self.nj].copy()
