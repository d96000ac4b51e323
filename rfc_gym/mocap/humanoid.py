"""Build the MuJoCo humanoid from an ASF skeleton with ``mujoco.MjSpec``.

Frames and units. The ASF is Y-up in inches/0.45 with subjects facing +z; MuJoCo's world here is
Z-up in metres with the humanoid facing +x. The map is the proper rotation
``P: (x, y, z)_asf → (z, x, y)_mujoco`` (a cyclic permutation, so handedness is kept); lengths are
multiplied by ``Skeleton.length_to_m``.

Every body frame is aligned with the world in the rest pose (body quaternions are identity), so a
bone's rotation relative to its parent, ``C·M·C⁻¹`` in Acclaim terms, is exactly the product of its
hinges: hinge k turns about ``P·C·e_k`` and, because MuJoCo composes a body's joints in the order
they are listed (each about an axis in the frame the previous ones produced), listing the hinges in
reverse Euler order (``z, y, x`` for ``XYZ``) reproduces ``M = Rz·Ry·Rx``.

Bones the config does not actuate (hip offsets, toes, hands, fingers) are welded to their nearest
actuated ancestor; their capsules become extra geoms of that body.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from rfc_gym.config import DEFAULT_HUMANOID, HumanoidConfig, torque_limit_for
from rfc_gym.mocap.asf import Skeleton
from rfc_gym.mocap.scene import add_visual_scene

# Y-up ASF coordinates → Z-up MuJoCo coordinates (x forward, y left, z up).
ASF_TO_MUJOCO = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

ROOT_BODY = "root"
# End effectors used by the imitation rewards and metrics: feet, hands (wrists), head.
END_EFFECTORS = ("lfoot", "rfoot", "lwrist", "rwrist", "head")
FOOT_BODIES = ("lfoot", "rfoot")
SHANK_BODIES = ("ltibia", "rtibia")
# The foot's welded child bones, covered by its sole box.
_TOE_BONES = {"lfoot": "ltoes", "rfoot": "rtoes"}
# HumanoidConfig.solver names → MuJoCo's constraint solvers.
SOLVERS = {"pgs": mujoco.mjtSolver.mjSOL_PGS, "newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}

# Collision bits: the ground collides with everything; humanoid parts with each other only when
# self-collision is on.
_GROUND_BITS = (1, 1)  # contype, conaffinity
_BODY_BITS_SELF = (1, 1)
_BODY_BITS_NOSELF = (2, 1)  # (2 & 1) == 0 between two humanoid geoms, (2 & 1) | (1 & 1) with ground


@dataclass
class HingeInfo:
    """One hinge joint: which bone and which ASF rotation dof (``"rx"``, ``"ry"``, ``"rz"``)."""

    name: str
    bone: str
    dof: str
    axis: np.ndarray  # unit vector, body frame = world frame at rest (Z-up)
    range: tuple[float, float] | None  # radians
    in_asf: bool  # False for hinges the paper adds where the ASF has no dof
    kp: float
    kd: float
    torque_limit: float


@dataclass
class Humanoid:
    """A built humanoid: its spec (editable until compiled), the model, and name tables.

    :ivar hinges: hinge joints in qpos order (qpos[7 + i] is ``hinges[i]``).
    :ivar bodies: MuJoCo body names in model order, ``bodies[0] == "root"`` (world excluded).
    :ivar collision_pairs: body pairs allowed to collide with each other (besides the ground).
    """

    skeleton: Skeleton
    config: HumanoidConfig
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    hinges: list[HingeInfo]
    bodies: list[str]
    actuator: str
    excluded_pairs: list[tuple[str, str]] = field(default_factory=list)
    collision_pairs: list[tuple[str, str]] = field(default_factory=list)

    @property
    def num_hinges(self) -> int:
        return len(self.hinges)

    @property
    def kp(self) -> np.ndarray:
        return np.array([h.kp for h in self.hinges])

    @property
    def kd(self) -> np.ndarray:
        return np.array([h.kd for h in self.hinges])

    @property
    def torque_limit(self) -> np.ndarray:
        return np.array([h.torque_limit for h in self.hinges])

    def body_id(self, name: str) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)

    @property
    def total_mass(self) -> float:
        return float(self.model.body_mass.sum())


def rest_points(skeleton: Skeleton) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Start and end point of every bone in the rest pose, MuJoCo frame (Z-up), metres."""
    offsets = skeleton.rest_offsets_m()
    start: dict[str, np.ndarray] = {"root": np.zeros(3)}
    end: dict[str, np.ndarray] = {"root": np.zeros(3)}
    for name in skeleton.depth_first():
        if name == "root":
            continue
        parent = skeleton.bones[name].parent
        start[name] = end[parent]
        end[name] = start[name] + ASF_TO_MUJOCO @ offsets[name]
    return start, end


def build_humanoid(
    skeleton: Skeleton,
    config: HumanoidConfig = DEFAULT_HUMANOID,
    actuator: str = "position",
) -> Humanoid:
    """Build the humanoid.

    :param actuator: ``"position"``: MuJoCo position servos (kp, kd, force-limited), run under the
        implicitfast integrator so the damping is implicit; ``"motor"``: torque motors (ctrl in
        N·m, clipped to the limit) for the stable-PD controller, which computes torques itself.
    """
    if actuator not in ("position", "motor"):
        raise ValueError(f"actuator must be 'position' or 'motor', got {actuator!r}")
    if config.solver not in SOLVERS:
        raise ValueError(f"unknown solver {config.solver!r}; choose one of {', '.join(SOLVERS)}")
    missing = [b for b in config.joints if b not in skeleton.bones]
    if missing:
        raise ValueError(
            f"skeleton {skeleton.path} lacks bones the humanoid actuates: {', '.join(missing)}; "
            "use a CMU-style ASF skeleton (e.g. subject 08)"
        )
    start, end = rest_points(skeleton)

    spec = mujoco.MjSpec()
    spec.modelname = f"rfc_humanoid_{skeleton.name}"
    spec.compiler.degree = False  # every angle below is radians
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # MuJoCo's "auto" picks dense constraint Jacobians below 60 dofs (nv = 58 here), but this
    # tree is sparse: with the Newton solver sparse took 0.55 vs 0.77 ms per 15-substep policy
    # step. With PGS (the default) the two are within 2 % on training states (BENCHMARKS.md,
    # "Constraint solver", --options), so sparse stays.
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    spec.option.solver = SOLVERS[config.solver]
    spec.stat.extent = 2.0

    ground = spec.worldbody.add_geom()
    ground.name = "ground"
    ground.type = mujoco.mjtGeom.mjGEOM_PLANE
    ground.size = [50.0, 50.0, 0.1]
    ground.friction = [config.friction, 0.005, 0.0001]
    ground.contype, ground.conaffinity = _GROUND_BITS
    ground.rgba = [0.8, 0.85, 0.9, 1.0]
    add_visual_scene(spec)  # floor texture, sky, lights, cameras: visuals only (rfc_gym.mocap.scene)

    body_bits = _BODY_BITS_SELF if config.self_collision else _BODY_BITS_NOSELF
    hinges: list[HingeInfo] = []
    body_of_bone: dict[str, mujoco.MjsBody] = {}
    owner_of_bone: dict[str, str] = {}

    for name in skeleton.depth_first():
        bone = skeleton.bones[name]
        if name == "root":
            body = spec.worldbody.add_body()
            body.name = ROOT_BODY
            body.pos = [0.0, 0.0, 1.0]
            fj = body.add_freejoint()
            fj.name = "root"
            body_of_bone[name] = body
            owner_of_bone[name] = name
            continue
        parent_owner = owner_of_bone[bone.parent]
        if name in config.joints:
            js = config.joints[name]
            body = body_of_bone[parent_owner].add_body()
            body.name = name
            body.pos = start[name] - start[parent_owner]
            body_of_bone[name] = body
            owner_of_bone[name] = name
            hinges.extend(_add_hinges(body, skeleton, name, js, config))
            radius = js.radius
        else:
            owner_of_bone[name] = parent_owner
            radius = config.passive_radius.get(name)
        owner = owner_of_bone[name]
        if config.foot is not None and name in FOOT_BODIES:
            _add_sole(body_of_bone[owner], name, start, end, skeleton, config, body_bits)
            continue
        if radius is not None and bone.length > 0:
            g = body_of_bone[owner].add_geom()
            g.name = f"{name}_geom"
            g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            a, b = start[name] - start[owner], end[name] - start[owner]
            if config.foot is not None and name in SHANK_BODIES:
                # Pull the shank's lower cap up so it can never reach below the ankle (the sole).
                u = (a - b) / np.linalg.norm(a - b)
                b = b + u * (radius + config.foot.shank_clearance)
            g.fromto = np.concatenate([a, b])
            g.size = [radius, 0.0, 0.0]
            g.density = config.density
            g.friction = [config.friction, 0.005, 0.0001]
            g.contype, g.conaffinity = body_bits
            g.rgba = [0.85, 0.6, 0.45, 1.0]

    for h in hinges:
        act = spec.add_actuator()
        act.name = h.name
        act.target = h.name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-h.torque_limit, h.torque_limit]
        if actuator == "position":
            gain = np.zeros(10)
            gain[0] = h.kp
            bias = np.zeros(10)
            bias[1], bias[2] = -h.kp, -h.kd
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.gainprm = gain
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm = bias
        else:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = [-h.torque_limit, h.torque_limit]

    model = spec.compile()
    bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, model.nbody)]
    hum = Humanoid(skeleton, config, spec, model, hinges, bodies, actuator)
    if config.self_collision:
        _exclude_overlapping_pairs(hum)
    return hum


def _add_sole(body, name: str, start, end, skeleton: Skeleton, config: HumanoidConfig, bits) -> None:
    """The foot's sole box (see :class:`rfc_gym.config.FootSpec`), in the foot body's frame."""
    f = config.foot
    ankle = start[name]
    toes = _TOE_BONES.get(name)
    tip = end[toes] if toes in skeleton.bones else end[name]
    length_fwd = float(tip[0] - ankle[0]) + f.toe
    lateral = 0.5 * float(tip[1] - ankle[1])
    g = body.add_geom()
    g.name = f"{name}_sole"
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    half = np.array([0.5 * (length_fwd + f.heel), f.half_width, 0.5 * (f.depth + f.top)])
    g.size = half
    g.pos = [0.5 * (length_fwd - f.heel), lateral, 0.5 * (f.top - f.depth)]
    g.density = config.density
    g.friction = [config.friction, 0.005, 0.0001]
    g.contype, g.conaffinity = bits
    g.rgba = [0.85, 0.6, 0.45, 1.0]


def _add_hinges(body, skeleton: Skeleton, name: str, js, config: HumanoidConfig) -> list[HingeInfo]:
    bone = skeleton.bones[name]
    c = ASF_TO_MUJOCO @ bone.axis_matrix
    rot_dofs = [d for d in bone.dofs if d.startswith("r")]
    if js.hinges == 3:
        # Reverse Euler order so MuJoCo's joint composition equals M = R_last ... R_first.
        dofs = ["r" + ax.lower() for ax in reversed(bone.axis_order)]
    elif js.hinges == 1:
        if len(rot_dofs) != 1:
            raise ValueError(
                f"bone {name!r} is configured with one hinge but its ASF lists rotation dofs {rot_dofs}; "
                "a one-hinge joint needs exactly one"
            )
        dofs = rot_dofs
    else:
        raise ValueError(f"bone {name!r}: hinges must be 1 or 3, got {js.hinges}")
    out = []
    for d in dofs:
        axis = c[:, "xyz".index(d[1])]
        in_asf = d in bone.dofs
        if in_asf:
            lo, hi = bone.limits[bone.dofs.index(d)]
            if lo is None or hi is None:
                rng = None
            else:
                m = config.range_margin
                rng = (max(float(lo) - m, -np.pi), min(float(hi) + m, np.pi))
        else:
            rng = (-config.extra_hinge_range, config.extra_hinge_range)
        j = body.add_joint()
        j.name = f"{name}_{d}"
        j.type = mujoco.mjtJoint.mjJNT_HINGE
        j.axis = axis
        j.armature = config.armature
        # Stiffness and damping stay at MuJoCo's default 0: the PD controller does all of it.
        if rng is not None:
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.range = list(rng)
        else:
            j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        out.append(
            HingeInfo(j.name, name, d, axis, rng, in_asf, js.kp, config.kd_ratio * js.kp, torque_limit_for(js.kp))
        )
    return out


def _exclude_overlapping_pairs(hum: Humanoid) -> None:
    """Exclude self-collision between bodies within two links of each other or that already
    interpenetrate in the rest pose (they would push each other apart from the first step)."""
    model = hum.model
    parent = {i: int(model.body_parentid[i]) for i in range(1, model.nbody)}

    def near(a: int, b: int) -> bool:
        chain_a = {a, parent[a], parent.get(parent[a], 0)}
        chain_b = {b, parent[b], parent.get(parent[b], 0)}
        return b in chain_a or a in chain_b or parent[a] == parent[b]

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    overlapping = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = int(model.geom_bodyid[c.geom[0]]), int(model.geom_bodyid[c.geom[1]])
        if b1 and b2 and c.dist < 0:
            overlapping.add((min(b1, b2), max(b1, b2)))
    excluded, allowed = [], []
    for a in range(1, model.nbody):
        for b in range(a + 1, model.nbody):
            pair = (hum.bodies[a - 1], hum.bodies[b - 1])
            if near(a, b) or (a, b) in overlapping:
                ex = hum.spec.add_exclude()
                ex.bodyname1, ex.bodyname2 = pair
                excluded.append(pair)
            else:
                allowed.append(pair)
    hum.model = hum.spec.compile()
    hum.excluded_pairs = excluded
    hum.collision_pairs = allowed


def humanoid_table(hum: Humanoid) -> tuple[list[dict], list[dict]]:
    """Rows describing joints (name, bone, axis, range deg, kp, kd, limit) and bodies (mass kg)."""
    joints = [
        {
            "joint": h.name,
            "bone": h.bone,
            "axis": np.round(h.axis, 3).tolist(),
            "range_deg": None if h.range is None else [round(float(np.degrees(r)), 1) for r in h.range],
            "from_asf": h.in_asf,
            "kp": h.kp,
            "kd": h.kd,
            "torque_limit": h.torque_limit,
        }
        for h in hum.hinges
    ]
    bodies = [
        {"body": n, "mass_kg": round(float(hum.model.body_mass[i + 1]), 3)} for i, n in enumerate(hum.bodies)
    ]
    return joints, bodies
