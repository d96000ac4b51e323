"""Logging primitives: MuJoCo humanoids, residual forces and contacts → a rerun recording.

Every function takes an explicit :class:`rerun.RecordingStream` (never rerun's global stream), so
each env / evaluation run writes its own recording with its own recording id.

A model is drawn in batches, a handful of log calls per pose (what
:class:`~rfc_gym.wrappers.rerun_recorder.RerunRecorder` does): :func:`log_humanoid_static` once,
then :func:`log_humanoid_pose` per step. All 3D data is in the MuJoCo **world frame**, Z-up, metres.
Forces: :func:`log_arrow_scales` and :func:`log_force_styles` once, then
:func:`log_residual_vectors` / :func:`log_contact_vectors` per step (the envs' ``info`` carries
their inputs; :func:`rfc_gym.envs.contacts.contact_forces_world` decodes any model's contacts).
Scalars: :class:`ScalarBuffer`.

Entity layout:

=====================================  ===========================================================
``<root>/geoms/capsules``              ``Capsules3D``, one instance per capsule geom of a moving
                                       body; per step ``translations`` (the capsule's start cap
                                       centre: rerun capsules run from their origin along +z,
                                       MuJoCo's are centred) and ``quaternions`` (xyzw, world);
                                       static ``lengths``, ``radii``, ``colors``, and ``geom_names``
                                       / ``body_names`` per instance (``AnyValues``)
``<root>/geoms/{boxes,ellipsoids,      the same for boxes, spheres + ellipsoids, cylinders
cylinders}``                           (per step ``centers`` + ``quaternions``)
``<root>/geoms/mesh/<geom>``           a mesh geom: static ``Mesh3D`` in the geom frame, per step
                                       ``Transform3D`` = the geom's world pose
``<root>/fixed/<geom>``                geoms of bodies welded to the world (the floor): static,
                                       world frame
``<root>/bodies``                      ``Points3D`` per step: every moving body's origin
                                       (``data.xpos``); static ``labels`` = body names (hidden)
``<root>/frames/<body>``               optional: ``Transform3D`` per step (xpos, xquat) drawn as
                                       axes (``TransformAxes3D``)
``world/sim/...``                      the simulated humanoid (``<root>`` = ``world/sim``)
``world/ref/...``                      the reference pose (``<root>`` = ``world/ref``), ghost colour
``world/residual/force``               ``Arrows3D``: residual force f_j at its point e_j, vector =
                                       f × ``force_scale`` (m per N, default 1 m per 500 N)
``world/residual/torque``              ``Arrows3D``: residual torque τ_j at e_j, vector =
                                       τ × ``torque_scale`` (m per N·m, default 1 m per 100 N·m)
``world/contacts/points``              ``Points3D``: contact positions
``world/contacts/normal_force``        ``Arrows3D``: normal part of the force on geom2, × scale
``world/contacts/friction_force``      ``Arrows3D``: tangential (friction) part, × scale
``scalars/reward/<term>``              ``Scalars``: ``info["reward_<term>"]``; ``.../total``
``scalars/residual/force``             ``Scalars``, one series per residual body: ‖f_j‖ N
                                       (``.../torque``: ‖τ_j‖ N·m); series names static
                                       (``SeriesLines``)
``scalars/torque``                     ``Scalars``, one series per joint: joint torque, N·m
                                       (hinge) or N (slide); series names static
=====================================  ===========================================================

Each arrow entity also carries a static ``AnyValues`` component ``scale_m_per_unit`` (and a
``unit`` string) so the scale is visible in the viewer's selection panel and readable from the file.

Timelines: ``step`` (sequence: policy steps) and ``sim_time`` (duration, seconds), both set with
:func:`set_time` (or given per row to :class:`ScalarBuffer`, which sends buffered scalars with
``rr.send_columns``: one call per entity instead of one ``log`` per value and step; the paths
of the scalar entities are relative to ``scalars/``: :data:`REWARD_SCALARS`,
:data:`RESIDUAL_FORCE_SCALARS`, :data:`RESIDUAL_TORQUE_SCALARS`, :data:`JOINT_TORQUE_SCALARS`).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rfc_gym.envs.rendering import CONTACT_FORCE_SCALE, FORCE_SCALE, TORQUE_SCALE
from rfc_gym.math3d import quat_mul, quat_rotate, wxyz_to_xyzw
from rfc_gym.mocap import scene

__all__ = [
    "APPLICATION_ID", "SIM_ROOT", "REF_ROOT", "RESIDUAL_FORCE_PATH", "RESIDUAL_TORQUE_PATH",
    "CONTACT_POINTS_PATH", "CONTACT_NORMAL_PATH", "CONTACT_FRICTION_PATH", "SCALARS_ROOT",
    "DEFAULT_FORCE_SCALE", "DEFAULT_TORQUE_SCALE", "DEFAULT_CONTACT_FORCE_SCALE", "GHOST_RGBA",
    "new_recording", "default_blueprint", "log_world_axes", "set_time",
    "log_arrow_scales", "geom_entity_name", "joint_action_names",
    "HumanoidLayout", "geom_group_path", "log_humanoid_static", "log_humanoid_pose", "log_force_styles",
    "log_residual_vectors", "log_contact_vectors", "ScalarBuffer", "REWARD_SCALARS",
    "RESIDUAL_FORCE_SCALARS", "RESIDUAL_TORQUE_SCALARS", "JOINT_TORQUE_SCALARS",
]

APPLICATION_ID = "rfc_gym"

SIM_ROOT = "world/sim"
REF_ROOT = "world/ref"
RESIDUAL_FORCE_PATH = "world/residual/force"
RESIDUAL_TORQUE_PATH = "world/residual/torque"
CONTACT_POINTS_PATH = "world/contacts/points"
CONTACT_NORMAL_PATH = "world/contacts/normal_force"
CONTACT_FRICTION_PATH = "world/contacts/friction_force"
SCALARS_ROOT = "scalars"
# Batched layout (log_humanoid_static / log_humanoid_pose), relative to a humanoid's root.
GEOMS_PART = "geoms"
FIXED_PART = "fixed"
BODIES_PART = "bodies"
FRAMES_PART = "frames"
# Batched scalar entities, relative to SCALARS_ROOT (one series per body / joint).
REWARD_SCALARS = "reward"
RESIDUAL_FORCE_SCALARS = "residual/force"
RESIDUAL_TORQUE_SCALARS = "residual/torque"
JOINT_TORQUE_SCALARS = "torque"

# Arrow lengths: metres of arrow per unit of force / torque. 1 m per 500 N makes a body-weight
# residual (~600 N for a 60 kg humanoid) about as long as the humanoid's leg. The MuJoCo renders
# (rfc_gym.envs.rendering) draw the residual arrows at the same scales.
DEFAULT_FORCE_SCALE = FORCE_SCALE  # m per N
DEFAULT_TORQUE_SCALE = TORQUE_SCALE  # m per N·m
DEFAULT_CONTACT_FORCE_SCALE = CONTACT_FORCE_SCALE  # m per N

# The one colour scheme (rfc_gym.mocap.scene): the simulated humanoid in the model's orange, the
# reference as a translucent blue ghost (solid-ish blue when drawn alone), as in the videos.
GHOST_RGBA = scene.REF_RGBA
REF_SOLID_RGBA = scene.REF_SOLID_RGBA
RESIDUAL_FORCE_RGBA = scene.RESIDUAL_FORCE_RGBA
RESIDUAL_TORQUE_RGBA = scene.RESIDUAL_TORQUE_RGBA
CONTACT_POINT_RGBA = scene.CONTACT_POINT_RGBA
CONTACT_NORMAL_RGBA = scene.CONTACT_NORMAL_RGBA
CONTACT_FRICTION_RGBA = scene.CONTACT_FRICTION_RGBA
ARROW_RADIUS = 0.008  # m, shaft radius of every force / torque arrow
CONTACT_POINT_RADIUS = 0.015  # m
BODY_POINT_RGBA = (0.15, 0.15, 0.15, 1.0)
BODY_POINT_RADIUS = 0.02  # m, body-origin markers (mostly hidden inside the capsules)
BODY_FRAME_AXIS_LENGTH = 0.1  # m, axes drawn for the optional per-body frames

# A MuJoCo plane with size 0 in x or y is infinite; rerun needs a finite slab.
INFINITE_PLANE_HALF_EXTENT = 10.0  # m
# Planes are drawn as a thin box whose top face is the plane (so bodies resting on it sit on it).
PLANE_THICKNESS = 0.01  # m

# MuJoCo's mjOBJ_* codes used to name objects.
_OBJ_BODY = mujoco.mjtObj.mjOBJ_BODY
_OBJ_GEOM = mujoco.mjtObj.mjOBJ_GEOM
_OBJ_JOINT = mujoco.mjtObj.mjOBJ_JOINT


# --------------------------------------------------------------------------------------------
# Streams, blueprint, time
# --------------------------------------------------------------------------------------------

def new_recording(
    recording_name: str | None = None,
    application_id: str = APPLICATION_ID,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A fresh, non-global recording stream with its own recording id (a random UUID by default).

    Nothing is sent anywhere until a sink is attached (``rec.save(path)``, ``rec.memory_recording()``).
    """
    rec = rr.RecordingStream(
        application_id=application_id,
        recording_id=recording_id if recording_id is not None else str(uuid.uuid4()),
        make_default=False,
        make_thread_default=False,
    )
    if recording_name is not None:
        rec.send_recording_name(recording_name)
    return rec


def default_blueprint() -> rrb.Blueprint:
    """3D view of ``world/**`` beside a time-series view of ``scalars/**``."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="humanoid", origin="/world", contents="/world/**"),
            rrb.TimeSeriesView(name="scalars", origin="/scalars", contents="/scalars/**"),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def set_time(rec: rr.RecordingStream, step: int, sim_time: float) -> None:
    """Set both timelines: ``step`` (policy steps, sequence) and ``sim_time`` (seconds, duration)."""
    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=float(sim_time))


def log_world_axes(rec: rr.RecordingStream) -> None:
    """Declare ``world`` right-handed Z-up (MuJoCo's convention) so the viewer's camera is upright."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)


# --------------------------------------------------------------------------------------------
# Names and paths
# --------------------------------------------------------------------------------------------

def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, idx: int, prefix: str) -> str:
    name = mujoco.mj_id2name(model, obj, idx)
    # Unnamed objects get their index: names must be unique among siblings of an entity path.
    return name if name else f"{prefix}_{idx}"


def geom_entity_name(model: mujoco.MjModel, geom_id: int) -> str:
    """Entity path part of a geom: its name, or ``geom_<id>`` when unnamed (escaped for rerun)."""
    return rr.escape_entity_path_part(_name(model, _OBJ_GEOM, geom_id, "geom"))


def joint_action_names(model: mujoco.MjModel, num_joint_actions: int) -> list[str]:
    """Names for the ``num_joint_actions`` entries of ``info["joint_torque"]``.

    Uses the actuated joints when the model has exactly that many joint actuators, otherwise the
    non-free joints in model order when their count matches, otherwise ``joint_<i>``.
    """
    if model.nu == num_joint_actions and np.all(
        model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
    ):
        return [_name(model, _OBJ_JOINT, int(j), "joint") for j in model.actuator_trnid[:, 0]]
    hinged = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    if len(hinged) == num_joint_actions:
        return [_name(model, _OBJ_JOINT, j, "joint") for j in hinged]
    return [f"joint_{i}" for i in range(num_joint_actions)]


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------

def _rgba_u8(rgba: Sequence[float]) -> np.ndarray:
    return np.clip(np.round(np.asarray(rgba, dtype=float) * 255.0), 0, 255).astype(np.uint8)


def _geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """A geom's colour as MuJoCo renders it: its material's rgba if it has one, else geom_rgba."""
    mat = model.geom_matid[geom_id]
    return np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom_id], dtype=float)


def _geom_archetype(
    model: mujoco.MjModel, geom_id: int, rgba: np.ndarray
) -> Any | None:
    """The rerun archetype drawing geom ``geom_id`` in its **body frame** (None: not drawable)."""
    gtype = model.geom_type[geom_id]
    size = model.geom_size[geom_id]
    pos = np.array(model.geom_pos[geom_id], dtype=float)
    quat_wxyz = np.array(model.geom_quat[geom_id], dtype=float)
    quat = rr.Quaternion(xyzw=wxyz_to_xyzw(quat_wxyz))
    color = _rgba_u8(rgba)
    solid = rr.components.FillMode.Solid
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        # MuJoCo: centred on the geom frame, half-length size[1] along geom z.
        # rerun: from its origin to +length along its z. So start at pos − R·(0, 0, half).
        half = float(size[1])
        start = pos - quat_rotate(quat_wxyz, np.array([0.0, 0.0, half]))
        return rr.Capsules3D(
            lengths=[2.0 * half], radii=[float(size[0])], translations=[start],
            quaternions=[quat], colors=[color],
        )
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        # Both centred, axis along z, MuJoCo size = (radius, half-length).
        return rr.Cylinders3D(
            lengths=[2.0 * float(size[1])], radii=[float(size[0])], centers=[pos],
            quaternions=[quat], colors=[color], fill_mode=solid,
        )
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        r = float(size[0])
        return rr.Ellipsoids3D(
            half_sizes=[[r, r, r]], centers=[pos], quaternions=[quat], colors=[color],
            fill_mode=solid,
        )
    if gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(
            half_sizes=[size[:3]], centers=[pos], quaternions=[quat], colors=[color],
            fill_mode=solid,
        )
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return rr.Boxes3D(
            half_sizes=[size[:3]], centers=[pos], quaternions=[quat], colors=[color],
            fill_mode=solid,
        )
    if gtype == mujoco.mjtGeom.mjGEOM_PLANE:
        hx = float(size[0]) if size[0] > 0 else INFINITE_PLANE_HALF_EXTENT
        hy = float(size[1]) if size[1] > 0 else INFINITE_PLANE_HALF_EXTENT
        # The slab hangs below the plane: its centre is half a thickness down the plane normal.
        centre = pos - quat_rotate(quat_wxyz, np.array([0.0, 0.0, 0.5 * PLANE_THICKNESS]))
        return rr.Boxes3D(
            half_sizes=[[hx, hy, 0.5 * PLANE_THICKNESS]], centers=[centre], quaternions=[quat],
            colors=[color], fill_mode=solid,
        )
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[geom_id]
        if mesh < 0:
            return None
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        # Mesh vertices are in the mesh frame, which the compiler aligned with the geom frame.
        verts = quat_rotate(quat_wxyz, np.asarray(model.mesh_vert[v0:v0 + nv], dtype=float)) + pos
        faces = np.asarray(model.mesh_face[f0:f0 + nf], dtype=np.uint32)
        return rr.Mesh3D(vertex_positions=verts, triangle_indices=faces, albedo_factor=color)
    return None  # height fields, SDFs, flex: not drawn


# --------------------------------------------------------------------------------------------
# Humanoid drawing, batched: a handful of log calls per pose
# --------------------------------------------------------------------------------------------

_SOLID = rr.components.FillMode.Solid


def _fixed_bodies(model: mujoco.MjModel) -> np.ndarray:
    """Bool per body: welded to the world and not moved as (or under) a mocap body."""
    mocap = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):  # parents come before children in MuJoCo's body order
        mocap[b] = model.body_mocapid[b] >= 0 or mocap[model.body_parentid[b]]
    return (model.body_weldid == 0) & ~mocap


@dataclass(frozen=True)
class HumanoidLayout:
    """What :func:`log_humanoid_static` logged for one model under one root, used per pose.

    Geom id arrays (``int``) of the moving drawable geoms, by how they are batched, and the body
    ids whose origins are logged. Built once: per pose only index look-ups and NumPy remain.
    """

    root: str
    capsules: np.ndarray
    capsule_half: np.ndarray  # (n,) half-lengths, m
    boxes: np.ndarray
    ellipsoids: np.ndarray
    cylinders: np.ndarray
    meshes: np.ndarray
    mesh_paths: tuple[str, ...]
    bodies: np.ndarray  # moving body ids (origins in <root>/bodies)
    body_frame_paths: tuple[str, ...]  # <root>/frames/<body> per entry of `bodies`; () when off
    moving: np.ndarray  # every moving drawable geom (concatenation of the groups above)

    def path(self, group: str) -> str:
        """Entity of a batched group: ``"capsules"``, ``"boxes"``, ``"ellipsoids"``, ``"cylinders"``."""
        return geom_group_path(self.root, group)


def geom_group_path(root: str, group: str) -> str:
    """``<root>/geoms/<group>``, the batched entity of one shape type."""
    return f"{root}/{GEOMS_PART}/{group}"


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, ids: np.ndarray, prefix: str) -> list[str]:
    return [_name(model, obj, int(i), prefix) for i in ids]


def log_humanoid_static(
    rec: rr.RecordingStream,
    model: mujoco.MjModel,
    root: str = SIM_ROOT,
    rgba: Sequence[float] | None = None,
    include_fixed: bool = True,
    body_frames: bool = False,
) -> HumanoidLayout:
    """Log a model's unchanging parts once (static) for the batched layout; see the module table.

    Sizes, colours and names of every visible geom of a moving body go on ``<root>/geoms/...``
    (one entity per shape type); geoms welded to the world are drawn in place under
    ``<root>/fixed/<geom>`` (skip them with ``include_fixed=False``, e.g. for a ghost: one floor
    is enough). Geoms with alpha 0 (collision-only) are skipped, as MuJoCo's renderer does.

    :param rgba: one RGBA in [0, 1] for every geom (e.g. :data:`GHOST_RGBA`); None: the model's.
    :param body_frames: also prepare ``<root>/frames/<body>`` (a ``Transform3D`` per body per pose,
        shown as axes): exact body orientations, at one log call per body per pose.
    """
    log_world_axes(rec)
    fixed_body = _fixed_bodies(model)
    groups: dict[int, list[int]] = {}
    fixed: list[int] = []
    for g in range(model.ngeom):
        if _geom_rgba(model, g)[3] <= 0.0:
            continue
        if fixed_body[model.geom_bodyid[g]]:
            fixed.append(g)
        else:
            groups.setdefault(int(model.geom_type[g]), []).append(g)

    def ids(*types: mujoco.mjtGeom) -> np.ndarray:
        return np.array(sorted(sum((groups.get(int(t), []) for t in types), [])), dtype=int)

    capsules = ids(mujoco.mjtGeom.mjGEOM_CAPSULE)
    boxes = ids(mujoco.mjtGeom.mjGEOM_BOX)
    ellipsoids = ids(mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    cylinders = ids(mujoco.mjtGeom.mjGEOM_CYLINDER)
    meshes = np.array([g for g in ids(mujoco.mjtGeom.mjGEOM_MESH) if model.geom_dataid[g] >= 0], dtype=int)
    size = np.asarray(model.geom_size, dtype=float)

    def colors(geoms: np.ndarray) -> np.ndarray:
        if rgba is not None:
            return np.tile(_rgba_u8(rgba), (len(geoms), 1))
        return np.array([_rgba_u8(_geom_rgba(model, int(g))) for g in geoms], dtype=np.uint8).reshape(-1, 4)

    def names(geoms: np.ndarray) -> rr.AnyValues:
        return rr.AnyValues(
            geom_names=_names(model, _OBJ_GEOM, geoms, "geom"),
            body_names=_names(model, _OBJ_BODY, model.geom_bodyid[geoms], "body"),
        )

    if len(capsules):
        rec.log(geom_group_path(root, "capsules"), rr.Capsules3D(
            lengths=2.0 * size[capsules, 1], radii=size[capsules, 0], colors=colors(capsules),
            fill_mode=_SOLID,
        ), names(capsules), static=True)
    if len(boxes):
        rec.log(geom_group_path(root, "boxes"), rr.Boxes3D(
            half_sizes=size[boxes], colors=colors(boxes), fill_mode=_SOLID,
        ), names(boxes), static=True)
    if len(ellipsoids):
        half = size[ellipsoids].copy()
        spheres = model.geom_type[ellipsoids] == mujoco.mjtGeom.mjGEOM_SPHERE
        half[spheres] = half[spheres, :1]  # a sphere's size is (r, -, -)
        rec.log(geom_group_path(root, "ellipsoids"), rr.Ellipsoids3D(
            half_sizes=half, colors=colors(ellipsoids), fill_mode=_SOLID,
        ), names(ellipsoids), static=True)
    if len(cylinders):
        rec.log(geom_group_path(root, "cylinders"), rr.Cylinders3D(
            lengths=2.0 * size[cylinders, 1], radii=size[cylinders, 0], colors=colors(cylinders),
            fill_mode=_SOLID,
        ), names(cylinders), static=True)
    mesh_paths = []
    for g, color in zip(meshes, colors(meshes)):
        mesh = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        path = f"{root}/{GEOMS_PART}/mesh/{geom_entity_name(model, int(g))}"
        # Mesh vertices are in the mesh frame, which the compiler aligned with the geom frame.
        rec.log(path, rr.Mesh3D(
            vertex_positions=np.asarray(model.mesh_vert[v0:v0 + nv], dtype=float),
            triangle_indices=np.asarray(model.mesh_face[f0:f0 + nf], dtype=np.uint32),
            albedo_factor=color,
        ), static=True)
        mesh_paths.append(path)

    if include_fixed and fixed:
        # Bodies welded to the world are where the model puts them: pose them once.
        scratch = mujoco.MjData(model)
        mujoco.mj_kinematics(model, scratch)
        for g in fixed:
            arche = _geom_archetype(model, g, np.asarray(rgba, dtype=float) if rgba is not None else _geom_rgba(model, g))
            if arche is None:
                continue
            path = f"{root}/{FIXED_PART}/{geom_entity_name(model, g)}"
            body = int(model.geom_bodyid[g])
            # _geom_archetype draws in the body frame; place the body frame in the world.
            rec.log(path, rr.Transform3D(
                translation=scratch.xpos[body], quaternion=rr.Quaternion(xyzw=wxyz_to_xyzw(scratch.xquat[body])),
            ), arche, static=True)

    bodies = np.array([b for b in range(1, model.nbody) if not fixed_body[b]], dtype=int)
    body_names = _names(model, _OBJ_BODY, bodies, "body")
    if len(bodies):
        rec.log(f"{root}/{BODIES_PART}", rr.Points3D.from_fields(
            radii=[BODY_POINT_RADIUS], colors=[_rgba_u8(BODY_POINT_RGBA)], labels=body_names,
            show_labels=False,
        ), static=True)
    frame_paths: tuple[str, ...] = ()
    if body_frames:
        frame_paths = tuple(f"{root}/{FRAMES_PART}/{rr.escape_entity_path_part(n)}" for n in body_names)
        for path in frame_paths:
            rec.log(path, rr.TransformAxes3D(BODY_FRAME_AXIS_LENGTH), static=True)
    moving = np.concatenate([capsules, boxes, ellipsoids, cylinders, meshes]).astype(int)
    return HumanoidLayout(root, capsules, size[capsules, 1], boxes, ellipsoids, cylinders, meshes,
                          tuple(mesh_paths), bodies, frame_paths, moving)


def log_humanoid_pose(
    rec: rr.RecordingStream,
    layout: HumanoidLayout,
    model: mujoco.MjModel,
    data: mujoco.MjData,
) -> None:
    """Log the pose in ``data`` (after ``mj_kinematics`` / a step) for a :func:`log_humanoid_static` layout.

    Geom world orientations are ``xquat[body] ⊗ geom_quat`` (MuJoCo's own composition), world
    positions ``data.geom_xpos``; capsules are shifted by half their length along their −z so
    that rerun's capsule (origin = one cap centre, extending along +z) covers MuJoCo's (centred).
    """
    g = layout.moving
    quat = wxyz_to_xyzw(quat_mul(np.asarray(data.xquat)[model.geom_bodyid[g]], np.asarray(model.geom_quat)[g]))
    pos = np.asarray(data.geom_xpos)[g]
    n1 = len(layout.capsules)
    if n1:
        # Column 2 of the row-major geom_xmat is the capsule axis (geom z) in the world.
        axis = np.asarray(data.geom_xmat)[layout.capsules][:, 2::3]
        rec.log(layout.path("capsules"), rr.Capsules3D.from_fields(
            translations=pos[:n1] - axis * layout.capsule_half[:, None], quaternions=quat[:n1],
        ))
    for name, group, archetype in (
        ("boxes", layout.boxes, rr.Boxes3D),
        ("ellipsoids", layout.ellipsoids, rr.Ellipsoids3D),
        ("cylinders", layout.cylinders, rr.Cylinders3D),
    ):
        n0, n1 = n1, n1 + len(group)
        if n1 > n0:
            rec.log(layout.path(name), archetype.from_fields(centers=pos[n0:n1], quaternions=quat[n0:n1]))
    for k, path in enumerate(layout.mesh_paths, start=n1):
        rec.log(path, rr.Transform3D(translation=pos[k], quaternion=rr.Quaternion(xyzw=quat[k])))
    if len(layout.bodies):
        rec.log(f"{layout.root}/{BODIES_PART}", rr.Points3D.from_fields(positions=np.asarray(data.xpos)[layout.bodies]))
    if layout.body_frame_paths:
        body_quat = wxyz_to_xyzw(np.asarray(data.xquat)[layout.bodies])
        for path, b, q in zip(layout.body_frame_paths, layout.bodies, body_quat):
            rec.log(path, rr.Transform3D(translation=data.xpos[b], quaternion=rr.Quaternion(xyzw=q)))


# --------------------------------------------------------------------------------------------
# Forces
# --------------------------------------------------------------------------------------------

def log_arrow_scales(
    rec: rr.RecordingStream,
    force_scale: float = DEFAULT_FORCE_SCALE,
    torque_scale: float = DEFAULT_TORQUE_SCALE,
    contact_force_scale: float = DEFAULT_CONTACT_FORCE_SCALE,
) -> None:
    """Attach each arrow entity's scale (static ``AnyValues``) so viewers and readers can undo it."""
    for path, scale, unit in (
        (RESIDUAL_FORCE_PATH, force_scale, "N"),
        (RESIDUAL_TORQUE_PATH, torque_scale, "N·m"),
        (CONTACT_NORMAL_PATH, contact_force_scale, "N"),
        (CONTACT_FRICTION_PATH, contact_force_scale, "N"),
    ):
        rec.log(
            path,
            rr.AnyValues(
                scale_m_per_unit=float(scale), unit=unit,
                doc=f"arrow length = value x {scale:g} m/{unit} (1 m per {1.0 / scale:g} {unit})",
            ),
            static=True,
        )


def _as_vec3(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=float).reshape(-1, 3)


def log_force_styles(rec: rr.RecordingStream, residual_names: Sequence[str] | None = None) -> None:
    """Static colours, radii (and residual body labels) of the force / contact entities.

    With these logged once, :func:`log_residual_vectors` and :func:`log_contact_vectors` only send
    what changes per step (points and vectors). The arrow ``labels`` are the residual body names;
    the magnitudes are in ``scalars/residual/...``.
    """
    for path, rgba in ((RESIDUAL_FORCE_PATH, RESIDUAL_FORCE_RGBA), (RESIDUAL_TORQUE_PATH, RESIDUAL_TORQUE_RGBA),
                       (CONTACT_NORMAL_PATH, CONTACT_NORMAL_RGBA), (CONTACT_FRICTION_PATH, CONTACT_FRICTION_RGBA)):
        labels = list(residual_names) if residual_names and path in (RESIDUAL_FORCE_PATH, RESIDUAL_TORQUE_PATH) else None
        rec.log(path, rr.Arrows3D.from_fields(colors=[_rgba_u8(rgba)], radii=[ARROW_RADIUS], labels=labels),
                static=True)
    rec.log(CONTACT_POINTS_PATH, rr.Points3D.from_fields(
        colors=[_rgba_u8(CONTACT_POINT_RGBA)], radii=[CONTACT_POINT_RADIUS]), static=True)


def log_residual_vectors(
    rec: rr.RecordingStream,
    points: np.ndarray,
    forces: np.ndarray,
    torques: np.ndarray | None = None,
    force_scale: float = DEFAULT_FORCE_SCALE,
    torque_scale: float = DEFAULT_TORQUE_SCALE,
) -> None:
    """Residual forces (and torques) as arrows starting at their application points.

    Only what changes per step is sent; colours, radii and body labels come from
    :func:`log_force_styles`. An empty batch clears the previous step's arrows.

    :param points: (nb, 3) application points e_j, world frame, m.
    :param forces: (nb, 3) residual forces f_j, world frame, N; drawn as ``forces * force_scale``.
    :param torques: (nb, 3) residual torques τ_j, world frame, N·m; drawn as
        ``torques * torque_scale`` on ``world/residual/torque``. None: not logged.
    """
    points = _as_vec3(points)
    rec.log(RESIDUAL_FORCE_PATH, rr.Arrows3D.from_fields(origins=points, vectors=_as_vec3(forces) * force_scale))
    if torques is not None:
        rec.log(RESIDUAL_TORQUE_PATH, rr.Arrows3D.from_fields(
            origins=points, vectors=_as_vec3(torques) * torque_scale))


def log_contact_vectors(
    rec: rr.RecordingStream,
    pos: np.ndarray,
    normal_force: np.ndarray,
    friction_force: np.ndarray,
    force_scale: float = DEFAULT_CONTACT_FORCE_SCALE,
) -> None:
    """Contact points and their normal / friction forces (world frame; arrows × ``force_scale``).

    Only what changes per step is sent; colours and radii come from :func:`log_force_styles`.
    Always logs, even with no contacts, so the previous step's contacts disappear.

    :param pos: (ncon, 3) contact positions, world frame, m.
    :param normal_force: (ncon, 3) normal part of the force on geom2, world frame, N.
    :param friction_force: (ncon, 3) tangential (friction) part, world frame, N.
    """
    pos = _as_vec3(pos)
    rec.log(CONTACT_POINTS_PATH, rr.Points3D.from_fields(positions=pos))
    rec.log(CONTACT_NORMAL_PATH, rr.Arrows3D.from_fields(origins=pos, vectors=_as_vec3(normal_force) * force_scale))
    rec.log(CONTACT_FRICTION_PATH, rr.Arrows3D.from_fields(
        origins=pos, vectors=_as_vec3(friction_force) * force_scale))


# --------------------------------------------------------------------------------------------
# Scalars
# --------------------------------------------------------------------------------------------

class ScalarBuffer:
    """Scalar rows kept in memory and sent with ``rr.send_columns``: one call per entity per send.

    Logging ~100 scalars per step with ``rec.log`` costs ~100 log calls per step; buffering them
    and sending each entity's rows as one column costs a few calls per episode. An entity holds
    one value per row (``add(path, ..., 0.3)``) or a fixed number of series
    (``add(path, ..., [v_0, …, v_k])``; name them once with :meth:`name_series`).

    Paths are relative to ``scalars/``. ``sim_time`` is in seconds.
    """

    def __init__(self) -> None:
        self._rows: dict[str, tuple[list[int], list[float], list[Any]]] = {}
        self._named: set[str] = set()

    def __len__(self) -> int:
        """The largest number of rows buffered for one entity."""
        return max((len(steps) for steps, _, _ in self._rows.values()), default=0)

    def add(self, path: str, step: int, sim_time: float, value: float | Sequence[float] | np.ndarray) -> None:
        steps, times, values = self._rows.setdefault(path, ([], [], []))
        steps.append(int(step))
        times.append(float(sim_time))
        values.append(np.asarray(value, dtype=float).ravel() if np.ndim(value) else float(value))

    def name_series(self, rec: rr.RecordingStream, path: str, names: Sequence[str]) -> None:
        """Static ``SeriesLines(names=…)`` for a multi-series entity (once per path)."""
        if path not in self._named:
            rec.log(f"{SCALARS_ROOT}/{path}", rr.SeriesLines(names=list(names)), static=True)
            self._named.add(path)

    def send(self, rec: rr.RecordingStream) -> None:
        """Send every buffered row (then forget them). Rows of one entity need equal widths."""
        rows, self._rows = self._rows, {}
        for path, (steps, times, values) in rows.items():
            if isinstance(values[0], np.ndarray):
                width = {len(v) for v in values}
                if len(width) != 1:
                    raise ValueError(f"scalars/{path}: rows of different widths {sorted(width)}; "
                                     "log a fixed set of series per entity")
                column = rr.Scalars.columns(scalars=np.concatenate(values)).partition([width.pop()] * len(values))
            else:
                column = rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
            rec.send_columns(
                f"{SCALARS_ROOT}/{path}",
                indexes=[rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times)],
                columns=column,
            )
