"""One simulated humanoid tracking a reference: the physics core shared by the single and the
vector env (so both produce identical transitions).

It owns its ``MjModel`` copy (Explicit residuals write site positions and actuator gears into the
model) and its ``MjData``; it turns an action into controls, steps the physics ``frame_skip`` times
and reports what was applied. Rewards, observations and episode logic live elsewhere.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from rfc_gym.config import HumanoidConfig
from rfc_gym.envs.control import CONTROLLERS, TARGET_MODES, StablePD
from rfc_gym.envs.residual import (
    RESIDUAL_MODES,
    ResidualState,
    add_explicit_actuators,
    implicit_generalized_force,
    residual_action_size,
    split_explicit,
)
from rfc_gym.math3d import quat_rotate
from rfc_gym.mocap.asf import read_asf
from rfc_gym.mocap.humanoid import END_EFFECTORS, build_humanoid
from rfc_gym.mocap.reference import ReferenceMotion

# Warnings that mean the integration can no longer be trusted.
_FATAL_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)
_FATAL_WARNING_IDS = np.array([int(w) for w in _FATAL_WARNINGS])
# Pyramidal friction cone with condim 3: 2·(3 − 1) = 4 constraint rows per contact.
_PYRAMID_ROWS = np.arange(4)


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
    target_mode: str = "range"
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
        self.target = np.zeros(self.nj)
        self._residual = np.zeros(self.num_residual_actions)
        # Views into MjData's buffers (stable for the data's lifetime): attribute access on
        # MjData costs ~0.1–0.4 µs per call and these are read every step.
        self._warning_number = self.data.warning.number
        self._qpos = self.data.qpos
        self._qvel = self.data.qvel
        self._ctrl = self.data.ctrl
        self._qfrc_applied = self.data.qfrc_applied
        # Every contact has condim 3 when every geom does and no explicit pair overrides it; with
        # the pyramidal cone, contacts() then decodes all contact forces at once.
        self._pyramid3 = bool(
            m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and (m.geom_condim == 3).all() and m.npair == 0
        )

    # ------------------------------------------------------------------ state
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        d = self.data
        mujoco.mj_resetData(self.model, d)
        if self.options.residual == "explicit":
            d.ctrl[self.res_act_ids] = 1.0
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(self.model, d)

    def _warning_count(self) -> int:
        return int(self._warning_number[_FATAL_WARNING_IDS].sum())

    # ------------------------------------------------------------------ step
    def apply_action(self, action: np.ndarray, ref_next_hinges: np.ndarray | None) -> None:
        """Set PD targets and residual wrenches from a clipped action in [-1, 1]."""
        o = self.options
        a_joint = action[: self.nj]
        if o.target_mode == "range":
            self.target = self.target_center + a_joint * self.target_half
        else:
            self.target = ref_next_hinges + a_joint * o.reference_target_scale
        if o.controller == "native":
            self._ctrl[: self.nj] = self.target
        res = action[self.nj :]
        self._residual = res
        m = self.model
        if o.residual == "implicit":
            self._qfrc_applied[0:6] = implicit_generalized_force(res, self._qpos[3:7], o.residual_scale)
        elif o.residual == "explicit":
            e, f, tau = split_explicit(res, len(self.residual_body_names))
            m.site_pos[self.res_site_ids] = e * o.contact_scale
            m.actuator_gear[self.res_act_ids, 0:3] = f * o.residual_scale
            m.actuator_gear[self.res_act_ids, 3:6] = tau * o.residual_scale

    def simulate(self) -> bool:
        """Step the physics ``frame_skip`` times. Returns False if the state became invalid."""
        m, d = self.model, self.data
        warn0 = self._warning_count()
        if self.stable_pd is None:
            # nstep: the frame_skip steps in one C call (the GIL released once, not per step).
            mujoco.mj_step(m, d, self.options.frame_skip)
        else:
            spd = self.stable_pd
            for _ in range(self.options.frame_skip):
                mujoco.mj_step1(m, d)
                d.ctrl[: self.nj] = spd.torque(d, self.target)
                mujoco.mj_step2(m, d)
        if self._warning_count() != warn0:
            return False
        # One reduction instead of two isfinite passes: a sum is finite iff every term is (or
        # it overflowed, in which case the element-wise check decides).
        if np.isfinite(self._qpos.sum() + self._qvel.sum()):
            return True
        return bool(np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all())

    def residual_state(self) -> ResidualState:
        """World-frame residual wrenches applied in the last substep (call before ``refresh``)."""
        o, d = self.options, self.data
        if o.residual == "implicit":
            gen = d.qfrc_applied[0:6]
            f = gen[0:3].copy()[None]
            tau = quat_rotate(d.xquat[1], gen[3:6])[None]
            return ResidualState(f, tau, d.xpos[1:2].copy())
        if o.residual == "explicit":
            e, fb, tb = split_explicit(self._residual, len(self.residual_body_names))
            rot = d.xmat[self.res_body_ids].reshape(-1, 3, 3)
            force = np.einsum("bij,bj->bi", rot, fb * o.residual_scale)
            torque = np.einsum("bij,bj->bi", rot, tb * o.residual_scale)
            point = d.site_xpos[self.res_site_ids].copy()
            return ResidualState(force, torque, point)
        z = np.zeros((0, 3))
        return ResidualState(z, z, z)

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
        """Contact points (ncon, 3) and total / normal contact forces on the humanoid (ncon, 3), world, N."""
        m, d = self.model, self.data
        n = d.ncon
        if n == 0:
            return np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3))
        con = d.contact
        adr = con.efc_address
        frame = con.frame.reshape(n, 3, 3)  # rows: normal, tangent 1, tangent 2 (world)
        local = np.empty((n, 3))  # normal, tangent-1, tangent-2 force in the contact frame
        if self._pyramid3 and adr.min() >= 0:
            # mj_contactForce (mju_decodePyramid) for all contacts at once: normal = Σ of the 4
            # pyramid-edge forces (in order), friction_k = (p_2k − p_2k+1) · μ_k.
            p = d.efc_force[adr[:, None] + _PYRAMID_ROWS]
            local[:, 0] = np.add.reduce(p, axis=1)
            local[:, 1:] = (p[:, 0::2] - p[:, 1::2]) * con.friction[:, 0:2]
        else:
            buf = np.zeros(6)
            for i in range(n):
                mujoco.mj_contactForce(m, d, i, buf)
                local[i] = buf[:3]
        total = np.matmul(local[:, None, :], frame)[:, 0]  # Σ_k f_k · frame row k
        normal = frame[:, 0] * local[:, 0:1]
        return con.pos.copy(), total, normal

    def joint_torque(self) -> np.ndarray:
        return self.data.actuator_force[: self.nj].copy()
