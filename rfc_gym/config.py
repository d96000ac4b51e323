"""The one typed table of the humanoid's physical numbers, and the reward weights.

Everything the paper fixes (gains, torque limits, armature, timestep) lives here, not in the
modules that use it; ``rfc-gym model export`` prints it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class JointSpec:
    """One actuated ASF bone.

    :ivar hinges: 3 (a ball-like joint as three hinges) or 1 (elbows and knees, per the paper).
    :ivar kp: PD stiffness, N·m/rad; kd = ``HumanoidConfig.kd_ratio`` · kp (N·m·s/rad).
    :ivar radius: capsule radius of the bone's geom, metres.
    """

    hinges: int
    kp: float
    radius: float


def torque_limit_for(kp: float) -> float:
    """Torque limit (N·m) by gain: 0.2·kp, kept within the paper's 50–200 N·m.

    Checked against what the clips need (``benchmarks/feasibility.py``: inverse dynamics of each
    retargeted reference with the floor's contact forces chosen within their friction cones;
    BENCHMARKS.md, "Feasibility"): on the cartwheel the 95th percentile of |τ| is 115 N·m at the
    hips, 126 at the knees, 69 at the ankles, 106 along the spine (limits 200, 200, 160, 200) and
    0–4 % of hinge-frames exceed their limit in any group; the backflip's are 132 / 151 / 62 /
    132. So the paper's limits suffice for the joints; what the body cannot do is on the root
    (cartwheel: 20 N median, 190 N at p95; backflip 33 N and 1 642 N at take-off and landing),
    which is the residual's job.
    """
    return min(200.0, max(50.0, 0.2 * kp))


# Legs and spine strongest, arms and head weakest (paper: kp 200–1000).
_LEG, _SPINE, _SHOULDER, _ARM, _NECK, _HEAD = 1000.0, 1000.0, 400.0, 300.0, 300.0, 200.0


def _default_joints() -> dict[str, JointSpec]:
    j = {}
    for side in "lr":
        j[f"{side}femur"] = JointSpec(3, _LEG, 0.06)
        j[f"{side}tibia"] = JointSpec(1, _LEG, 0.05)  # knee: one hinge
        j[f"{side}foot"] = JointSpec(3, 800.0, 0.035)
        j[f"{side}clavicle"] = JointSpec(3, _SHOULDER, 0.04)
        j[f"{side}humerus"] = JointSpec(3, _SHOULDER, 0.04)
        j[f"{side}radius"] = JointSpec(1, _ARM, 0.035)  # elbow: one hinge
        j[f"{side}wrist"] = JointSpec(3, _HEAD, 0.03)
    j["lowerback"] = JointSpec(3, _SPINE, 0.08)
    j["upperback"] = JointSpec(3, _SPINE, 0.08)
    j["thorax"] = JointSpec(3, _SPINE, 0.09)
    j["lowerneck"] = JointSpec(3, _NECK, 0.05)
    j["upperneck"] = JointSpec(3, _NECK, 0.05)
    j["head"] = JointSpec(3, _HEAD, 0.09)
    return j


def _default_passive() -> dict[str, float | None]:
    # Bones without a joint of their own are welded to their nearest actuated ancestor; their
    # capsule radius (m), or None for no geom (fingers and thumbs are too small to matter).
    p: dict[str, float | None] = {}
    for side in "lr":
        p[f"{side}hipjoint"] = 0.07
        p[f"{side}toes"] = None  # inside the foot's sole box (FootSpec)
        p[f"{side}hand"] = 0.035
        p[f"{side}fingers"] = None
        p[f"{side}thumb"] = None
    return p


@dataclass(frozen=True)
class FootSpec:
    """The foot's collision shape: one box ("sole") from heel to toe tip, flat in the rest pose.

    A capsule foot has no heel and rolls; the shank's capsule reached below it, so the humanoid
    stood on the end of its shin. The box is axis-aligned in the foot body's frame,
    which is the world frame in the rest pose (a standing pose: the sole is then level). Lengths
    in metres, measured from the ankle (the foot body's origin) along the rest-pose forward (+x),
    lateral (±y, centred on the foot bone) and up (+z) axes. The original RFC's box foot reached
    3.6 cm below the ankle and extended behind it.

    :ivar heel: how far the sole extends behind the ankle.
    :ivar toe: how far it extends beyond the end of the toes bone.
    :ivar half_width: half the sole's width.
    :ivar depth: how far the sole's bottom is below the ankle.
    :ivar top: height of the box's top above the ankle.
    :ivar shank_clearance: the shank (tibia) capsule's lower cap ends this far above the ankle:
        its axis is shortened by its radius plus this, so the shank can never reach below the
        ankle, let alone the sole ``depth`` below it.
    """

    heel: float = 0.06
    toe: float = 0.02
    half_width: float = 0.045
    depth: float = 0.05
    top: float = 0.01
    shank_clearance: float = 0.0


@dataclass(frozen=True)
class HumanoidConfig:
    """Physical parameters of the humanoid built from an ASF skeleton.

    :ivar joints: actuated bones and their joint spec; every other bone is welded (no joint).
    :ivar passive_radius: capsule radius (m) for welded bones, ``None`` = no geom.
    :ivar density: kg/m³ of every geom (water: a human body is close to it).
    :ivar kd_ratio: kd = kd_ratio · kp (s). The original code's 0.1 (the paper says 0.2): with it
        the learnt policies complete the clips far sooner (docs/design.md).
    :ivar armature: rotor inertia added to every hinge, kg·m².
    :ivar timestep: physics step, seconds (450 Hz; 15 substeps per 30 Hz policy step).
    :ivar extra_hinge_range: range (rad) of hinges the ASF gives no dof for (the paper uses three
        hinges where the ASF sometimes has one or two).
    :ivar range_margin: radians added on both sides of every ASF joint limit. The ASF limits were
        measured on that skeleton's own subject; the clips come from other subjects and exceed
        them routinely (the 8 clips on skeleton 08: 9% of hinge values outside the ASF limits,
        2% still more than 45° outside after taking equivalent angles), so the humanoid's range
        is the ASF range widened by this margin (capped at ±π) and the reference is clipped to it.
    :ivar foot: the sole boxes of the feet (``None``: the old capsule feet, kept only to compare).
    :ivar friction: sliding friction of the ground and the humanoid's geoms.
    :ivar self_collision: let non-adjacent body parts collide (pairs that already overlap in the
        rest pose, or that are within two links of each other, are excluded).
    :ivar solver: MuJoCo constraint solver, one of ``rfc_gym.mocap.humanoid.SOLVERS``. All of
        them solve the same convex soft-contact problem (the physics is the same up to the solver
        tolerance: qpos after one policy step within 3e-6 of Newton's); PGS is the cheapest on the
        states training visits, where this humanoid has a handful of contact rows and every
        Newton iteration still factors a 58 × 58 Hessian: 0.87× Newton's time per policy step
        (0.97× lying on the floor; CG is 0.76× there but 1.47× on training states). Measured by
        ``benchmarks/solver.py`` (BENCHMARKS.md, "Constraint solver").
    """

    joints: dict[str, JointSpec] = field(default_factory=_default_joints)
    passive_radius: dict[str, float | None] = field(default_factory=_default_passive)
    density: float = 1000.0
    kd_ratio: float = 0.1
    armature: float = 0.01
    timestep: float = 1.0 / 450.0
    extra_hinge_range: float = math.radians(60.0)
    range_margin: float = math.radians(45.0)
    foot: FootSpec | None = field(default_factory=FootSpec)
    friction: float = 1.0
    self_collision: bool = True
    root_radius: float = 0.07
    solver: str = "pgs"


DEFAULT_HUMANOID = HumanoidConfig()


@dataclass(frozen=True)
class RewardSpec:
    """Weights w and sharpness α of one imitation reward (``r = Σ w_i exp(−α_i e_i)``)."""

    weights: dict[str, float]
    alphas: dict[str, float]


# Supplement of the RFC paper: DeepMimic-style world reward for short acrobatics ...
WORLD_REWARD = RewardSpec(
    weights={"pose": 0.3, "vel": 0.1, "ee": 0.5, "com": 0.1},
    alphas={"pose": 2.0, "vel": 0.005, "ee": 5.0, "com": 100.0},
)
# ... and EgoPose-style local (heading-frame) reward for long clips.
LOCAL_REWARD = RewardSpec(
    weights={"pose": 0.5, "ee": 0.3, "root_pose": 0.1, "root_vel": 0.1},
    alphas={"pose": 2.0, "ee": 20.0, "root_pose": 300.0, "root_vel": 0.1},
)
REWARDS = {"world": WORLD_REWARD, "local": LOCAL_REWARD}
