"""The RFC humanoid imitation env (Gymnasium API).

Ids: ``RFCHumanoid-Implicit-v0`` (joint PD targets + root generalized force η_r),
``RFCHumanoid-Explicit-v0`` (joint PD targets + a wrench ξ_j and contact point e_j per residual
body) and ``RFCHumanoid-NoResidual-v0`` (joint PD targets only: the DeepMimic baseline). All share
the reward: the motion-imitation reward r_im; the residual regulariser is a wrapper
(:class:`rfc_gym.wrappers.ResidualRegularizer`).

Constructor kwargs (every knob; unknown ones are an error):

========================  ===============  ===================================================
kwarg                     default          meaning
========================  ===============  ===================================================
clip                      "cartwheel"      registry name, CMU id ("90_02") or path to an .amc
skeleton                  None             .asf path or subject id; None: the clip's own
                                           subject if present, else 08
data_dir                  None             extra CMU data root (see ``rfc-gym data list``)
frames                    None             (first, last) 30 Hz frames of the file, inclusive;
                                           None: the clip's registry segment, or the whole file
                                           (also ``clip="90_02[66:151]"``, a slice)
capture_fps               None             the AMC's frame rate for files the registry does not
                                           know (default 120; must be a multiple of 30)
anchor_root               False            move the reference's root path horizontally so that
                                           planted feet and hands do not slide (the pose
                                           relative to the root unchanged; rfc_gym.mocap.anchoring)
reward                    None             "world" (DeepMimic) or "local" (EgoPose); None: the
                                           clip's registry default
residual                  (set by the id)  "implicit", "explicit" or "none"
residual_scale            1000.0           wrench = action × scale (N, N·m); the paper's unit is
                                           100.0 (with the fixed std 0.1: 10 N of exploration)
residual_bound            1.0              Box bound of the wrench components (action units):
                                           ±1000 N holds 1.7× the body's weight (578 N), as the
                                           paper's never-clipped output could; joint targets stay
                                           in [-1, 1]. Explicit: body j's wrench bound is
                                           residual_bound · m_j / m_root and its contact point
                                           stays within the body's extent (rfc_gym.envs.residual)
residual_bodies           None             Explicit: body names; None: root, feet and hands
                                           (rfc_gym.envs.residual.EXPLICIT_BODIES)
contact_scale             1.0              Explicit: contact point = action × scale (m, body frame)
frame_skip                15               physics steps (1/450 s) per env step; must fill one
                                           reference frame (1/30 s): 15 with the default timestep
gain_multiplier           1.0              scales every kp and kd
kd_ratio                  None             kd = kd_ratio · kp (s); None: ``config.kd_ratio``
                                           (0.1, the original code's; the paper says 0.2)
termination_margin        0.1              terminate when root z < min reference root z − margin (m)
termination_distance      None             also terminate when a body is farther than this from its
                                           reference position (m, world); None: never (the paper)
start_frame               "random"         "random" (reference-state initialisation) or a frame index
init_noise                0.0              std of Gaussian noise on the initial hinge angles (rad)
                                           and all velocities (rad/s, m/s)
obs_frame                 "heading"        velocities in the "heading" or "root" frame
obs_include_phase         True             append the reference phase
controller                "native"         "native" (MuJoCo position servos, implicitfast) or
                                           "stable_pd" (the original's stable PD); native is the
                                           default because it measured faster (BENCHMARKS.md)
                                           with the same implicit damping
target_mode               "reference"      joint action → target: "reference" (next reference
                                           angle + action × reference_target_scale; measured to
                                           learn far faster), "range" (span each
                                           joint's range: absolute targets) or "neutral" (the
                                           paper's: rest pose + action × reference_target_scale)
reference_target_scale    0.5              rad per unit action ("reference", "neutral")
feedforward               None             "reference" mode: the zero action's targets make the
                                           servos give the reference's inverse-dynamics joint
                                           torques instead of dragging behind it
                                           (rfc_gym.envs.control.feedforward_targets); None: on
                                           in "reference" mode with non-zero gains, else off
config                    DEFAULT_HUMANOID the humanoid's physical table (rfc_gym.config)
render_mode               None             "rgb_array" (frames with the reference ghost, residual
                                           and contact arrows, caption) or "human" (MuJoCo's
                                           viewer; needs a display): rfc_gym.envs.rendering
width, height             640, 480         rgb_array frame size, px (up to 1920 x 1080)
camera_name               "track"          "track" (follows the humanoid, fixed world
                                           orientation), "wide" (fixed position) or None (free)
========================  ===============  ===================================================

Episodes: reset puts the humanoid in the state of a reference frame (``start_frame``); each step
advances the reference by one frame; ``terminated`` when the root falls more than
``termination_margin`` below the reference's lowest root height, when a body is farther than
``termination_distance`` from its reference position (if set: ``info["deviated"] = True``; the
paper has no such test, so a body may crouch through a flip without falling), or the simulation
becomes invalid (``info["unstable"] = True``: a MuJoCo warning, a non-finite state, or one beyond
the bounds of :mod:`rfc_gym.envs.simulation`, ‖qvel‖ ≤ 1000 and ‖qpos[2:]‖ ≤ 1000, which keep every
observation entry within ±1000; the observation is then the last valid one and the reward 0; a step
that raised a MuJoCo warning, the first of its kind in the episode, also has
``info["mujoco_warnings"]``, MuJoCo's texts, and issues a
:class:`~rfc_gym.envs.simulation.SimulationWarning`, while MuJoCo itself prints nothing);
``truncated`` at the last reference frame. After an episode ended, ``step`` raises
:class:`gymnasium.error.ResetNeeded` until ``reset`` is called.

Bad settings are refused when the env is built (each message names the kwarg and its allowed
range): numbers must be finite, ``residual_scale``, ``contact_scale``, ``gain_multiplier``,
``kd_ratio``, ``termination_margin`` ≥ 0, ``termination_distance`` > 0 (or None), ``init_noise`` in
[0, π], ``reference_target_scale`` > 0, ``residual_bound`` in (0, 1e4], ``frame_skip`` the int that
fills one reference frame (15), ``width`` / ``height`` ints in [1, 1920] / [1, 1080],
``residual_bodies`` a list of distinct names, ``start_frame`` "random" or an
int (not a bool) in [0, T − 2] for a clip of T frames; ``reset(options={"start_frame": ...})`` is
checked the same way. A reference with non-finite values or a state beyond the simulation's bounds
is refused too (:func:`check_reference`; also by ``set_reference``).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import EzPickle

from rfc_gym.config import DEFAULT_HUMANOID, REWARDS, HumanoidConfig, RewardSpec
from rfc_gym.envs.control import feedforward_targets
from rfc_gym.envs.observations import OBS_FRAMES, observation_structure, write_observation
from rfc_gym.envs.residual import EXPLICIT_BODIES, RESIDUAL_BOUND, RESIDUAL_SCALE, action_bounds, explicit_body_limits
from rfc_gym.envs.rewards import ImitationReward
from rfc_gym.envs.simulation import MAX_QPOS_NORM, MAX_QVEL_NORM, ROOT_BODY, HumanoidSim, SimOptions, warn_simulation
from rfc_gym.mocap.inverse_dynamics import reference_inverse_dynamics
from rfc_gym.mocap.reference import ReferenceMotion, load_reference


#: Largest ``residual_bound`` (action units): × the default 1000 N per unit, 10 MN, far beyond any
#: support a body needs; the limit keeps the float32 action Box finite.
MAX_RESIDUAL_BOUND = 1e4
#: Largest rendered frame, px (width, height): the humanoid model's offscreen buffer.
MAX_FRAME_SIZE = (1920, 1080)


def check_frame_skip(value: Any, fps: float, timestep: float) -> int:
    """``value`` as physics steps per env step, which must be round(1 / (fps · timestep)).

    Each env step advances the reference by one frame (1/``fps`` s), so its physics must last that
    frame: 15 steps of 1/450 s for a 30 Hz reference. Any other count makes the humanoid chase a
    reference that runs faster or slower than its own time (and ``frame_skip`` 10⁹ would run for
    hours in one uninterruptible call). Another control rate needs another ``config.timestep``.
    """
    steps = max(1, round(1.0 / (fps * timestep)))
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value != steps:
        raise ValueError(
            f"frame_skip must be {steps}, got {value!r}: an env step advances the {fps:g} Hz reference by one frame "
            f"({1.0 / fps:.4g} s), which is {steps} physics steps of {timestep:.4g} s (config.timestep sets the rate)"
        )
    return int(value)


def check_residual_bodies(value: Any) -> None:
    """Refuse ``residual_bodies`` that are not None or a list / tuple of distinct body names: the
    action's layout follows their order, which a set does not keep (it differs between processes)."""
    if value is None:
        return
    if not isinstance(value, (list, tuple)) or not all(isinstance(b, str) for b in value):
        raise ValueError(
            f"residual_bodies must be a list of body names or None (a list: the action's layout follows its order), "
            f"got {value!r}"
        )
    repeated = sorted({b for b in value if list(value).count(b) > 1})
    if repeated:
        raise ValueError(f"residual_bodies names {', '.join(repeated)} more than once; give each body once")


def check_frame_size(name: str, value: Any, most: int) -> int:
    """``value`` as a rendered frame's ``name`` ("width" / "height"): an int in [1, ``most``] px."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 1 <= value <= most:
        raise ValueError(f"{name} must be an integer in [1, {most}] (px), got {value!r}")
    return int(value)


def check_start_frame(value: Any, num_frames: int, what: str = "start_frame") -> str | int:
    """``value`` as a start frame for a clip of ``num_frames`` frames: ``"random"`` or an int in
    [0, num_frames − 2] (the last frame only ends an episode). Bools are refused (``True`` is not
    frame 1), as are other strings and non-integral numbers.

    :param what: the name used in the error (``"start_frame"``, ``'options["start_frame"]'``).
    :raises ValueError: naming ``what``, the allowed range and the value given.
    """
    if isinstance(value, str) and value == "random":
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and 0 <= value <= num_frames - 2:
        return int(value)
    raise ValueError(
        f"{what} must be 'random' or an integer frame index in [0, {num_frames - 2}] (the clip has {num_frames} "
        f"frames; its last frame only ends an episode), got {value!r}"
    )


def body_deviation(xpos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """The largest distance (m, world frame) of a body from its reference position.

    :param xpos: MuJoCo's ``data.xpos`` (the world body first, then the humanoid's bodies).
    :param ref_body_pos: the reference frame's body positions, ``(num_bodies, 3)``, same order.
    """
    d = xpos[1:] - ref_body_pos
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d))))


def check_number(
    name: str, value: Any, low: float, low_inclusive: bool = True, unit: str = "", high: float = math.inf
) -> float:
    """``value`` as a float that is finite, ≥ ``low`` (> ``low`` when not ``low_inclusive``) and
    ≤ ``high``; else a ValueError naming ``name``, the range and the value."""
    bound = f"{'≥' if low_inclusive else '>'} {low:g}" if high == math.inf else f"in {'[' if low_inclusive else '('}{low:g}, {high:g}]"
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, (bool, np.bool_)) or not math.isfinite(v) or v < low or (v == low and not low_inclusive) or v > high:
        raise ValueError(f"{name} must be a finite number {bound}{' (' + unit + ')' if unit else ''}, got {value!r}")
    return v


def check_reference(reference: ReferenceMotion) -> None:
    """Refuse a reference the env cannot track: non-finite arrays, or a frame whose state is
    beyond the simulation's bounds (‖qvel‖ ≤ :data:`~rfc_gym.envs.simulation.MAX_QVEL_NORM`,
    ‖qpos[2:]‖ ≤ :data:`~rfc_gym.envs.simulation.MAX_QPOS_NORM`; the eight CMU clips stay under
    ~170 and ~7): a reset there would return observations beyond the documented bound, and a
    NaN would reach the rewards. Cheap (one pass over the clip's arrays)."""
    for name in ("qpos", "qvel", "body_pos", "body_quat", "ee_pos", "com"):
        arr = np.asarray(getattr(reference, name))
        if not np.isfinite(arr).all():
            frame = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise ValueError(
                f"reference {reference.clip_name!r} has non-finite {name} at frame {frame} (from {reference.amc_path}); "
                "it cannot be imitated"
            )
    qv = np.einsum("ij,ij->i", reference.qvel, reference.qvel)
    qp = np.einsum("ij,ij->i", reference.qpos[:, 2:], reference.qpos[:, 2:])
    bad = np.flatnonzero((qv > MAX_QVEL_NORM**2) | (qp > MAX_QPOS_NORM**2))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"reference {reference.clip_name!r} frame {k} has a state beyond the simulation's bounds (‖qvel‖ = "
            f"{math.sqrt(qv[k]):.3g}, ‖qpos[2:]‖ = {math.sqrt(qp[k]):.3g}; at most {MAX_QVEL_NORM:g} and "
            f"{MAX_QPOS_NORM:g}): the motion jumps implausibly (check {reference.amc_path})"
        )


def initial_state(
    reference: ReferenceMotion, start: str | int, init_noise: float, rng: np.random.Generator
) -> tuple[int, np.ndarray, np.ndarray]:
    """Reference-state initialisation: (frame index, qpos (nq,), qvel (nv,)) for a reset.

    ``start`` is "random" (a frame drawn uniformly from [0, T − 2] with ``rng``) or a frame
    index; with ``init_noise`` > 0 Gaussian noise of that std is added to the hinge angles (rad)
    and all velocities (rad/s, m/s), drawn from ``rng`` after the frame. Shared by the single and
    the vector env so that both consume their generators identically.
    """
    start = check_start_frame(start, reference.num_frames, "start")
    if start == "random":
        start = int(rng.integers(0, reference.num_frames - 1))
    index = int(start)
    qpos = reference.qpos[index].copy()
    qvel = reference.qvel[index].copy()
    if init_noise > 0:
        qpos[7:] += rng.normal(0.0, init_noise, size=qpos.shape[0] - 7)
        qvel += rng.normal(0.0, init_noise, size=qvel.shape)
    return index, qpos, qvel


def nearest_names(name: str, valid: Iterable[str]) -> list[str]:
    """Up to three of ``valid`` spelt like ``name`` (``frame_skp`` → ``frame_skip``)."""
    return difflib.get_close_matches(name, sorted(valid), n=3, cutoff=0.5)


class RFCHumanoidEnv(gym.Env, EzPickle):
    """Residual Force Control humanoid imitating one reference clip. See the module docstring.

    Pickling and ``copy.deepcopy`` rebuild the env from its constructor's arguments (Gymnasium's
    ``EzPickle``, as its MuJoCo envs do: MuJoCo's model objects do not pickle).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}

    def __new__(cls, *args: Any, **kwargs: Any) -> RFCHumanoidEnv:
        # Python's own refusal of a misspelt kwarg names no valid one; this one does.
        valid = inspect.signature(cls.__init__).parameters
        for name in kwargs:
            if name not in valid:
                close = nearest_names(name, set(valid) - {"self"})
                hint = f"; did you mean {' or '.join(close)}?" if close else "."
                raise TypeError(f"{cls.__name__} has no argument {name!r}{hint} Its arguments are listed in "
                                "rfc_gym/envs/humanoid_env.py (docs/env_kwargs.md).")
        return super().__new__(cls)

    def __init__(
        self,
        clip: str = "cartwheel",
        skeleton: str | None = None,
        data_dir: str | None = None,
        frames: tuple[int, int | None] | None = None,
        capture_fps: float | None = None,
        reward: str | None = None,
        residual: str = "implicit",
        residual_scale: float = RESIDUAL_SCALE,
        residual_bound: float = RESIDUAL_BOUND,
        residual_bodies: list[str] | tuple[str, ...] | None = None,
        contact_scale: float = 1.0,
        frame_skip: int = 15,
        gain_multiplier: float = 1.0,
        kd_ratio: float | None = None,
        termination_margin: float = 0.1,
        termination_distance: float | None = None,
        start_frame: str | int = "random",
        init_noise: float = 0.0,
        obs_frame: str = "heading",
        obs_include_phase: bool = True,
        controller: str = "native",
        target_mode: str = "reference",
        reference_target_scale: float = 0.5,
        config: HumanoidConfig = DEFAULT_HUMANOID,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        camera_name: str | None = "track",
        reference: ReferenceMotion | None = None,
        anchor_root: bool = False,
        feedforward: bool | None = None,
    ):
        # The pickled kwargs hold what a None stood for, so a copy of this env (and a shipped
        # model's manifest, rfc_gym.models.resolved_env_kwargs) stays this env when a default changes.
        if feedforward is None:  # zero gains have no servo to give the torques through
            feedforward = target_mode == "reference" and gain_multiplier != 0
        if kd_ratio is None and isinstance(config, HumanoidConfig):
            kd_ratio = config.kd_ratio
        EzPickle.__init__(self, **{k: v for k, v in locals().items() if k not in ("self", "__class__")})
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if not isinstance(anchor_root, (bool, np.bool_)):
            raise ValueError(f"anchor_root must be True or False, got {anchor_root!r}")
        if not isinstance(feedforward, (bool, np.bool_)):
            raise ValueError(f"feedforward must be True, False or None, got {feedforward!r}")
        if feedforward and target_mode != "reference":
            raise ValueError(
                f"feedforward=True needs target_mode='reference' (it replaces the next reference angle as the "
                f"zero action's target), got target_mode={target_mode!r}"
            )
        #: Whether the zero action's PD targets carry the reference's inverse-dynamics torques.
        self.feedforward = bool(feedforward)
        self.render_mode = render_mode
        self._render_options = {"width": check_frame_size("width", width, MAX_FRAME_SIZE[0]),
                                "height": check_frame_size("height", height, MAX_FRAME_SIZE[1]),
                                "camera": -1 if camera_name is None else camera_name}
        self._renderer = None  # made on the first render() (rfc_gym.envs.rendering)
        #: (force, torque, point) of the last step's residual (world N, N·m, m), or None after a reset.
        self.last_residual = None
        #: The last step's reward (None after a reset); shown in the rendered caption.
        self.last_reward = None
        if kd_ratio is not None:
            # A kwarg of its own so that the CLI and RL Zoo's env_kwargs, which cannot build a
            # HumanoidConfig, can train with the original code's 0.1.
            kd_ratio = check_number("kd_ratio", kd_ratio, 0.0, unit="s (kd = kd_ratio · kp)")
            config = dataclasses.replace(config, kd_ratio=kd_ratio)
        #: The humanoid's physical table in use (``config`` with ``kd_ratio`` applied).
        self.config = config
        self.reference = reference if reference is not None else load_reference(
            clip, skeleton=skeleton, data_dir=data_dir, config=config, frames=frames, capture_fps=capture_fps,
            anchor_root=anchor_root,
        )
        ref = self.reference
        if ref.num_frames < 2:
            raise ValueError(f"clip {ref.clip_name!r} has {ref.num_frames} frame(s); need at least 2")
        check_reference(ref)
        self.reward_kind = reward if reward is not None else ref.reward_kind
        if self.reward_kind not in REWARDS:
            raise ValueError(f"reward must be one of {sorted(REWARDS)} or None, got {reward!r}")
        if obs_frame not in OBS_FRAMES:
            raise ValueError(f"obs_frame must be one of {OBS_FRAMES}, got {obs_frame!r}")
        start_frame = check_start_frame(start_frame, ref.num_frames)
        residual_scale = check_number("residual_scale", residual_scale, 0.0, unit="N or N·m per action unit")
        residual_bound = check_number(
            "residual_bound", residual_bound, 0.0, low_inclusive=False, high=MAX_RESIDUAL_BOUND, unit="action units"
        )
        contact_scale = check_number("contact_scale", contact_scale, 0.0, unit="m per action unit")
        gain_multiplier = check_number("gain_multiplier", gain_multiplier, 0.0, unit="factor on every kp and kd")
        termination_margin = check_number("termination_margin", termination_margin, 0.0, unit="m")
        if termination_distance is not None:
            termination_distance = check_number(
                "termination_distance", termination_distance, 0.0, low_inclusive=False, unit="m (or None)"
            )
        init_noise = check_number("init_noise", init_noise, 0.0, unit="rad, rad/s, m/s", high=math.pi)
        reference_target_scale = check_number(
            "reference_target_scale", reference_target_scale, 0.0, low_inclusive=False, unit="rad per action unit"
        )
        frame_skip = check_frame_skip(frame_skip, ref.fps, config.timestep)
        if not isinstance(obs_include_phase, (bool, np.bool_)):
            raise ValueError(f"obs_include_phase must be True or False, got {obs_include_phase!r}")
        check_residual_bodies(residual_bodies)
        if residual_bodies is None and residual == "explicit":
            residual_bodies = EXPLICIT_BODIES
        self.sim = HumanoidSim(
            ref,
            config,
            SimOptions(
                residual=residual,
                residual_bodies=tuple(residual_bodies) if residual_bodies is not None else None,
                residual_scale=float(residual_scale),
                contact_scale=float(contact_scale),
                controller=controller,
                frame_skip=int(frame_skip),
                gain_multiplier=float(gain_multiplier),
                target_mode=target_mode,
                reference_target_scale=float(reference_target_scale),
            ),
        )
        self.reward_spec = REWARDS[self.reward_kind]
        self.termination_margin = float(termination_margin)
        #: Terminate when a body is farther than this from the reference (m); None: never.
        self.termination_distance = termination_distance
        self.start_frame = start_frame
        self.init_noise = float(init_noise)
        self.obs_frame = obs_frame
        self.obs_include_phase = bool(obs_include_phase)
        self.residual_mode = residual
        self.residual_scale = float(residual_scale)
        self.residual_bound = float(residual_bound)
        self.num_joint_actions = self.sim.nj
        self.residual_body_names = list(self.sim.residual_body_names)
        self.dt = self.sim.model.opt.timestep * frame_skip
        self.observation_structure = observation_structure(self.sim.nj, self.obs_include_phase)
        obs_dim = next(reversed(self.observation_structure.values())).stop
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        low, high = self._action_bounds()
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        # The Box's own (float32) bounds, so that the env clips exactly where SB3 and the vector env do.
        self._action_low, self._action_high = (b.astype(np.float64) for b in (self.action_space.low, self.action_space.high))
        self._min_root_z = ref.min_root_height - self.termination_margin
        self.joint_targets = self._joint_targets(ref)
        self._imitation: ImitationReward | None = None  # built on first use for self.reference
        self._obs_dim = obs_dim
        self._action_shape = self.action_space.shape
        self._reward_vec: np.ndarray | None = None  # (1, vector_size) row of the reward's inputs
        self.ref_index = 0
        self._last_obs: np.ndarray | None = None
        # Why no episode is running (None while one runs): step() then needs a reset first. A
        # fresh env may be stepped from a state set by hand (physics tests do); gym.make's
        # OrderEnforcing wrapper already asks for the first reset.
        self._ended: str | None = None

    # ----------------------------------------------------------------- properties
    @property
    def reward_kind(self) -> str:
        """"world" or "local"; settable (with ``reward_spec``), e.g. by
        :class:`rfc_gym.wrappers.kinematic_targets.KinematicPolicyTargets`."""
        return self._reward_kind

    @reward_kind.setter
    def reward_kind(self, kind: str) -> None:
        self._reward_kind = kind
        self._imitation = None  # rebuilt for the new kind on first use

    @property
    def reward_spec(self) -> RewardSpec:
        """Weights and sharpnesses of the reward's terms (``rfc_gym.config.REWARDS[reward_kind]``); settable."""
        return self._reward_spec

    @reward_spec.setter
    def reward_spec(self, spec: RewardSpec) -> None:
        self._reward_spec = spec
        self._reward_info_keys = [f"reward_{k}" for k in spec.weights]
        self._imitation = None

    @property
    def model(self):
        return self.sim.model

    @property
    def data(self):
        return self.sim.data

    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the action Box; Explicit bodies' bounds follow their masses and sizes
        (:func:`rfc_gym.envs.residual.explicit_body_limits`)."""
        sim = self.sim
        share = point = None
        if self.residual_mode == "explicit":
            share, point = explicit_body_limits(sim.model, sim.res_body_ids, ROOT_BODY, sim.options.contact_scale)
        return action_bounds(sim.nj, self.residual_mode, len(self.residual_body_names), self.residual_bound, share, point)

    def _joint_targets(self, reference: ReferenceMotion) -> np.ndarray:
        """(T, nj) hinge targets of the zero joint action in "reference" mode, rad: row n for the
        step that ends at frame n. The reference's own angles, or with ``feedforward`` the targets
        that add its inverse-dynamics torques (~0.1 s for an 85-frame clip)."""
        hinges = reference.qpos[:, 7:]
        if not self.feedforward:
            return hinges
        forces = reference_inverse_dynamics(reference, self.sim.humanoid)
        return feedforward_targets(hinges, forces.hinge_torque, self.sim.kp, self.sim.kd, self.dt)

    # ----------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "start_frame" in options:
            start = check_start_frame(options["start_frame"], self.reference.num_frames, 'options["start_frame"]')
        else:
            start = self.start_frame
        self.ref_index, qpos, qvel = initial_state(self.reference, start, self.init_noise, self.np_random)
        self._ended = None
        self.sim.set_state(qpos, qvel)
        obs = self._observation()
        self._last_obs = obs
        self.last_residual = self.last_reward = None
        if self.render_mode == "human":
            self.render()
        return obs.copy(), {"frame": self.ref_index}

    def set_reference(self, reference: ReferenceMotion, index: int = 0) -> None:
        """Track ``reference`` from its frame ``index`` on (``ref_index = index``), without touching
        the simulation state; the next step's target and reward use frame ``index + 1``.

        Recomputes the reward features and the fall threshold (``reference.min_root_height −
        termination_margin``, m) exactly as the constructor does. The reference must be of this
        env's humanoid (same ``nq``/``nv``/bodies) with at least ``index + 2`` frames. Used by
        :class:`rfc_gym.wrappers.kinematic_targets.KinematicPolicyTargets` to swap in generated
        motion; ``reset`` picks its start frame from whatever reference is set.
        """
        if reference.qpos.shape[1:] != self.reference.qpos.shape[1:] or reference.qvel.shape[1:] != self.reference.qvel.shape[1:] \
                or reference.body_quat.shape[1:] != self.reference.body_quat.shape[1:]:
            raise ValueError(
                f"reference {reference.clip_name!r} has qpos/qvel/bodies {reference.qpos.shape[1:]}/"
                f"{reference.qvel.shape[1:]}/{reference.body_quat.shape[1:2]}, this env's humanoid needs "
                f"{self.reference.qpos.shape[1:]}/{self.reference.qvel.shape[1:]}/{self.reference.body_quat.shape[1:2]}; "
                "build it on the env's skeleton"
            )
        if not 0 <= int(index) <= reference.num_frames - 2:
            raise ValueError(f"index must be in [0, {reference.num_frames - 2}] for a reference of {reference.num_frames} frames, got {index}")
        check_reference(reference)
        self.reference = reference
        self._min_root_z = reference.min_root_height - self.termination_margin
        self.joint_targets = self._joint_targets(reference)
        self._imitation = None  # the reward's reference tables are rebuilt on first use
        self.ref_index = int(index)

    def step(self, action):
        if self._ended is not None:
            raise ResetNeeded(f"no episode is running ({self._ended}); call reset() before step()")
        action = self._check_action(action)
        sim, ref = self.sim, self.reference
        nxt = self.ref_index + 1
        sim.apply_action(action, self.joint_targets[nxt])
        ok = sim.simulate()
        residual = sim.residual_state()
        self.last_residual = (residual.force, residual.torque, residual.point)
        contact_pos, contact_force, contact_normal = sim.contacts()
        self.ref_index = nxt
        truncated = nxt >= ref.num_frames - 1
        info: dict[str, Any] = {
            "frame": nxt,
            "unstable": not ok,
            "deviated": False,
            "residual_force": residual.force,
            "residual_torque": residual.torque,
            "residual_point": residual.point,
            "contact_pos": contact_pos,
            "contact_force": contact_force,
            "contact_normal_force": contact_normal,
            "joint_torque": sim.joint_torque(),
        }
        if sim.last_warnings:
            info["mujoco_warnings"] = sim.last_warnings
            warn_simulation(sim.last_warnings, self.spec.id if self.spec is not None else type(self).__name__)
        if not ok:
            for k in self._reward_info_keys:
                info[k] = 0.0
            self._ended = f"the last one was terminated at reference frame {nxt}: the simulation became unstable"
            return self._last_obs.copy(), 0.0, True, truncated, info
        sim.refresh()
        total, terms = self._reward_arrays()
        info.update(zip(self._reward_info_keys, terms[0].tolist()))
        obs = self._observation()
        self._last_obs = obs
        fell = bool(sim._qpos[2] < self._min_root_z)
        limit = self.termination_distance
        deviated = limit is not None and body_deviation(sim._xpos, ref.body_pos[nxt]) > limit
        info["deviated"] = bool(deviated)
        terminated = fell or deviated
        if terminated or truncated:
            self._ended = (
                f"the last one was terminated at reference frame {nxt}: the root fell below the threshold" if fell
                else f"the last one was terminated at reference frame {nxt}: a body was more than "
                f"{self.termination_distance} m from the reference" if deviated
                else f"the last one was truncated at reference frame {nxt}, the clip's last"
            )
        self.last_reward = reward = total.item()
        if self.render_mode == "human":
            self.render()
        return obs.copy(), reward, terminated, truncated, info

    def render(self):
        """The current frame ("rgb_array": (H, W, 3) uint8) or a viewer update ("human"); see
        :mod:`rfc_gym.envs.rendering`. Without a render_mode: a warning and None (Gymnasium's way)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() was called without a render_mode; make the env with "
                'gym.make(id, render_mode="rgb_array") (or "human").'
            )
            return None
        if self._renderer is None:
            from rfc_gym.envs.rendering import make_renderer  # noqa: PLC0415 - OpenGL only when rendering

            opts = self._render_options if self.render_mode == "rgb_array" else {}
            self._renderer = make_renderer(self.render_mode, self.sim.model, self.sim.data, **opts)
        return self._renderer.render(self)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()

    # ----------------------------------------------------------------- helpers
    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self._action_shape:
            raise ValueError(
                f"action has shape {a.shape}, expected {self.action_space.shape}: {self.num_joint_actions} "
                f"joint targets then {self.sim.num_residual_actions} residual values ({self.residual_mode})"
            )
        # One reduction instead of an element-wise pass: a sum is finite iff every term is (or it
        # overflowed, in which case the element-wise check decides).
        if not math.isfinite(np.add.reduce(a)) and not np.isfinite(a).all():
            raise ValueError(f"action contains non-finite values at indices {np.flatnonzero(~np.isfinite(a)).tolist()}")
        # Anything outside the action Box is clipped, as SB3 does for Box spaces
        # (= np.clip for finite values, in two ufunc calls: ~60 % of np.clip's cost).
        out = np.maximum(a, self._action_low)
        return np.minimum(out, self._action_high, out=out)

    def reward_function(self) -> ImitationReward:
        """The reward against the current reference (its tables built once per reference)."""
        if self._imitation is None:
            sim = self.sim
            m = sim.model
            self._imitation = ImitationReward(
                self.reward_kind, self.reward_spec, self.reference, sim.body_ids, m.body_parentid[sim.body_ids],
                sim.ee_ids, sim.hinge_dofs,
            )
            self._reward_vec = np.empty((1, self._imitation.vector_size))
        return self._imitation

    def _reward_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(reward (1,), terms (1, n_terms)) of the current simulation state at ``ref_index``."""
        fn = self.reward_function()
        sim, vec = self.sim, self._reward_vec
        fn.write_vector(sim._qpos, sim._qvel, sim._xpos, sim._subtree_com, vec[0])
        return fn(sim._xquat[None], vec, self.ref_index)

    def _reward(self):
        """(reward (1,), {term: value (1,)}) of the current state (kinematics must be current)."""
        total, terms = self._reward_arrays()
        return total, {k: terms[:, j] for j, k in enumerate(self._imitation.names)}

    def _observation(self) -> np.ndarray:
        sim = self.sim
        out = np.empty(self._obs_dim, dtype=np.float32)
        phase = self.ref_index / (self.reference.num_frames - 1) if self.obs_include_phase else None
        write_observation(sim._qpos, sim._qvel, phase, self.obs_frame, out)
        return out
