"""rerun logging: primitives on a hand-written MuJoCo model, the recorder wrapper, the SB3 callback.

Every recording is read back with rerun's own reader (``rerun.chunk.RrdReader``) and compared
with the values that were passed in or with hand-computed geometry / physics.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from rerun.chunk import RrdReader

from rfc_gym.envs.contacts import contact_forces_world
from rfc_gym.math3d import quat_rotate
from rfc_gym.viz import rerun_log as rl
from rfc_gym.wrappers.rerun_recorder import RerunRecorder
from rrd import by_step, has_footer, read_rrd, static_value, static_value_list

REPO_ROOT = Path(__file__).resolve().parents[2]

# A small "humanoid": free torso capsule with hinged capsule limbs, plus a free box and a free
# sphere (with a cylinder and a mesh on it) so every drawable geom type appears.
TOY_MJCF = """
<mujoco model="toy">
  <option timestep="0.005"/>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1" rgba="0.8 0.8 0.8 1"/>
    <body name="torso" pos="0 0 1.2">
      <freejoint name="root"/>
      <geom name="torso_geom" type="capsule" fromto="0 0 -0.2 0 0 0.2" size="0.1"/>
      <geom type="sphere" pos="0 0 0.35" size="0.09"/>
      <body name="left_thigh" pos="0 0.1 -0.25">
        <joint name="left_hip" type="hinge" axis="0 1 0" range="-90 90"/>
        <geom name="left_thigh_geom" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.05"/>
        <body name="left_shin" pos="0 0 -0.45">
          <joint name="left_knee" type="hinge" axis="0 1 0" range="-150 0"/>
          <geom name="left_shin_geom" type="capsule" fromto="0 0 0 0.05 0 -0.4" size="0.04"/>
          <geom name="left_foot" type="box" pos="0.05 0 -0.45" size="0.1 0.04 0.02"/>
        </body>
      </body>
      <body name="right_thigh" pos="0 -0.1 -0.25">
        <joint name="right_hip" type="hinge" axis="0 1 0" range="-90 90"/>
        <geom name="right_thigh_geom" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.05"/>
      </body>
      <body name="arm" pos="0 0.15 0.15">
        <joint name="shoulder" type="hinge" axis="1 0 0"/>
        <geom name="arm_geom" type="capsule" fromto="0 0 0 0 0.3 0" size="0.04"/>
        <geom name="hand" type="ellipsoid" pos="0 0.35 0" size="0.03 0.05 0.02"/>
        <geom name="invisible" type="sphere" size="0.01" rgba="1 1 1 0"/>
      </body>
    </body>
    <body name="crate" pos="1 0 0.21">
      <freejoint/>
      <geom name="crate_geom" type="box" size="0.1 0.15 0.2" mass="3"/>
    </body>
    <body name="ball" pos="-1 0 0.5">
      <freejoint/>
      <geom name="ball_geom" type="sphere" size="0.1"/>
      <geom name="ball_can" type="cylinder" size="0.03 0.1" pos="0 0 0.15"/>
      <geom name="ball_tet" type="mesh" mesh="tet" pos="0 0 -0.2"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="left_hip"/><motor joint="left_knee"/><motor joint="right_hip"/>
    <motor joint="shoulder"/>
  </actuator>
</mujoco>
"""

GRAVITY = 9.81  # m/s², MuJoCo's default |gravity|


def box_on_plane_mjcf(tilt_deg: float) -> str:
    """A 4 kg box resting on a plane tilted by ``tilt_deg`` about +y (friction 1 > tan 15°)."""
    return f"""
    <mujoco>
      <option timestep="0.002"/>
      <worldbody>
        <geom name="ground" type="plane" size="5 5 0.1" euler="0 {tilt_deg} 0" friction="1 0.005 0.0001"/>
        <body name="box" pos="0 0 0.3" euler="0 {tilt_deg} 0">
          <freejoint/>
          <geom type="box" size="0.2 0.15 0.1" mass="4" friction="1 0.005 0.0001"/>
        </body>
      </worldbody>
    </mujoco>"""


def xyzw_rotate(q_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    q = np.asarray(q_xyzw, dtype=float)
    return quat_rotate(np.concatenate([q[3:], q[:3]]), np.asarray(v, dtype=float))


# ------------------------------------------------------------------------------------------
# Primitives
# ------------------------------------------------------------------------------------------

@pytest.fixture()
def toy() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(TOY_MJCF)
    return model, mujoco.MjData(model)


def posed_toy(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """A tilted root, bent hinges and moved free bodies: no geom axis-aligned by accident."""
    data.qpos[3:7] = [np.cos(0.3), 0.2 * np.sin(0.3), np.sin(0.3) * 0.6, np.sin(0.3) * 0.77]
    data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    data.qpos[7:11] = [0.4, -0.8, -0.3, 1.1]
    crate, ball = model.body("crate").jntadr[0], model.body("ball").jntadr[0]
    for jnt, quat in ((crate, [0.9, 0.1, -0.3, 0.2]), (ball, [0.6, -0.5, 0.4, 0.3])):
        adr = model.jnt_qposadr[jnt]
        data.qpos[adr + 3:adr + 7] = np.array(quat) / np.linalg.norm(quat)
    mujoco.mj_kinematics(model, data)


# MJCF ``fromto`` / radius of every capsule, in its body's frame.
TOY_CAPSULES = {
    "torso_geom": ([0.0, 0.0, -0.2], [0.0, 0.0, 0.2], 0.1),
    "left_thigh_geom": ([0.0, 0.0, 0.0], [0.0, 0.0, -0.4], 0.05),
    "left_shin_geom": ([0.0, 0.0, 0.0], [0.05, 0.0, -0.4], 0.04),
    "right_thigh_geom": ([0.0, 0.0, 0.0], [0.0, 0.0, -0.4], 0.05),
    "arm_geom": ([0.0, 0.0, 0.0], [0.0, 0.3, 0.0], 0.04),
}


def test_geometry_matches_mjcf(tmp_path: Path, toy) -> None:
    """Logged shapes against the MJCF's own numbers, carried to the world by the body's pose.

    (Independent of MuJoCo's geom_xpos / geom_xmat, which the next test compares against.)
    """
    model, data = toy
    posed_toy(model, data)
    path = tmp_path / "static.rrd"
    rec = rl.new_recording("static")
    rec.save(path)
    layout = rl.log_humanoid_static(rec, model)
    rl.set_time(rec, 0, 0.0)
    rl.log_humanoid_pose(rec, layout, model, data)
    rec.disconnect()
    rows = read_rrd(path)

    def to_world(body: str, p_body: Any) -> np.ndarray:
        b = model.body(body).id
        return data.xpos[b] + data.xmat[b].reshape(3, 3) @ np.asarray(p_body, dtype=float)

    # Every named visible geom is drawn, the unnamed head sphere as geom_<id>, the floor (welded to
    # the world) under fixed/, the mesh under geoms/mesh/; the alpha-0 geom is skipped.
    drawn = set()
    for group in ("capsules", "boxes", "ellipsoids", "cylinders"):
        drawn |= set(static_value_list(rows, f"world/sim/geoms/{group}", "geom_names"))
    drawn |= {e.rsplit("/", 1)[1] for e in rows if e.startswith(("/world/sim/geoms/mesh/", "/world/sim/fixed/"))}
    every = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom_{g}" for g in range(model.ngeom)}
    assert drawn == every - {"invisible"}
    assert {"geom_2", "floor", "ball_tet"} <= drawn and "/world/sim/fixed/floor" in rows

    # Capsules: rerun's runs from its translation along its rotated +z for `length`; its two cap
    # centres are the MJCF fromto points (in the body frame) and its radius the MJCF size.
    ent = "world/sim/geoms/capsules"
    names = list(static_value_list(rows, ent, "geom_names"))
    bodies = list(static_value_list(rows, ent, "body_names"))
    assert sorted(names) == sorted(TOY_CAPSULES)
    start = by_step(rows, ent, "Capsules3D:translations")[0]
    quat = by_step(rows, ent, "Capsules3D:quaternions")[0]
    lengths = static_value(rows, ent, "Capsules3D:lengths")
    radii = static_value(rows, ent, "Capsules3D:radii")
    for i, name in enumerate(names):
        p0, p1, radius = TOY_CAPSULES[name]
        end = start[i] + xyzw_rotate(quat[i], [0.0, 0.0, lengths[i]])
        expected = sorted([tuple(to_world(bodies[i], p0)), tuple(to_world(bodies[i], p1))])
        np.testing.assert_allclose(sorted([tuple(start[i]), tuple(end)]), expected, atol=1e-5)
        assert radii[i] == pytest.approx(radius)
    assert bodies[names.index("left_shin_geom")] == "left_shin"

    # Foot box: centre (0.05, 0, −0.45) in the shin frame, axes the shin's (no geom rotation),
    # half sizes as in the MJCF.
    ent = "world/sim/geoms/boxes"
    i = list(static_value_list(rows, ent, "geom_names")).index("left_foot")
    np.testing.assert_allclose(by_step(rows, ent, "Boxes3D:centers")[0][i],
                               to_world("left_shin", [0.05, 0.0, -0.45]), atol=1e-5)
    q = by_step(rows, ent, "Boxes3D:quaternions")[0][i]
    axes = np.stack([xyzw_rotate(q, e) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(axes, data.xmat[model.body("left_shin").id].reshape(3, 3), atol=1e-5)
    np.testing.assert_allclose(static_value(rows, ent, "Boxes3D:half_sizes")[i], [0.1, 0.04, 0.02], atol=1e-6)
    # The floor slab (top face z = 0) and the mesh's vertices against the MJCF tetrahedron are
    # checked in test_batched_geoms_in_world_match_mujoco.
def test_batched_geoms_in_world_match_mujoco(tmp_path: Path, toy) -> None:
    """One entity per shape type, world frame, checked against MuJoCo's geom_xpos / geom_xmat."""
    model, data = toy
    posed_toy(model, data)
    path = tmp_path / "batched.rrd"
    rec = rl.new_recording()
    rec.save(path)
    layout = rl.log_humanoid_static(rec, model, body_frames=True)
    rl.set_time(rec, 0, 0.0)
    rl.log_humanoid_pose(rec, layout, model, data)
    rec.disconnect()
    rows = read_rrd(path)

    def world_axes(q_xyzw: np.ndarray) -> np.ndarray:
        """Columns: the instance's x, y, z axes in the world."""
        return np.stack([xyzw_rotate(q_xyzw, e) for e in np.eye(3)], axis=1)

    # Capsules: rerun's capsule runs from `translation` along its +z for `length`; MuJoCo's spans
    # geom_xpos ± half-length along geom z (column 2 of geom_xmat).
    ent = "world/sim/geoms/capsules"
    names = list(static_value_list(rows, ent, "geom_names"))
    assert sorted(names) == sorted(["torso_geom", "left_thigh_geom", "left_shin_geom",
                                    "right_thigh_geom", "arm_geom"])
    start = by_step(rows, ent, "Capsules3D:translations")[0]
    quat = by_step(rows, ent, "Capsules3D:quaternions")[0]
    lengths = static_value(rows, ent, "Capsules3D:lengths")
    radii = static_value(rows, ent, "Capsules3D:radii")
    for i, name in enumerate(names):
        g = model.geom(name).id
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g][1]
        end = start[i] + xyzw_rotate(quat[i], [0.0, 0.0, lengths[i]])
        np.testing.assert_allclose(start[i], data.geom_xpos[g] - axis, atol=1e-5)
        np.testing.assert_allclose(end, data.geom_xpos[g] + axis, atol=1e-5)
        assert radii[i] == pytest.approx(model.geom_size[g][0])
    assert radii[names.index("left_shin_geom")] == pytest.approx(0.04)  # from the MJCF
    # Boxes (the foot, the crate) and ellipsoids (the unnamed head sphere, the hand, the ball):
    # centre = geom_xpos, axes = geom_xmat, half sizes from the MJCF.
    expected_half = {"left_foot": [0.1, 0.04, 0.02], "crate_geom": [0.1, 0.15, 0.2],
                     "geom_2": [0.09, 0.09, 0.09], "hand": [0.03, 0.05, 0.02], "ball_geom": [0.1, 0.1, 0.1]}
    for ent, kind in (("world/sim/geoms/boxes", "Boxes3D"), ("world/sim/geoms/ellipsoids", "Ellipsoids3D")):
        names = list(static_value_list(rows, ent, "geom_names"))
        centers = by_step(rows, ent, f"{kind}:centers")[0]
        quats = by_step(rows, ent, f"{kind}:quaternions")[0]
        half = static_value(rows, ent, f"{kind}:half_sizes")
        for i, name in enumerate(names):
            g = model.geom(name).id if not name.startswith("geom_") else int(name[5:])
            np.testing.assert_allclose(centers[i], data.geom_xpos[g], atol=1e-5)
            np.testing.assert_allclose(world_axes(quats[i]), data.geom_xmat[g].reshape(3, 3), atol=1e-5)
            np.testing.assert_allclose(half[i], expected_half[name], atol=1e-6)
    assert sorted(static_value_list(rows, "world/sim/geoms/ellipsoids", "geom_names")) == sorted(
        ["geom_2", "hand", "ball_geom"])
    # The cylinder: centred, axis = geom z, length = 2 × half-length 0.1.
    g = model.geom("ball_can").id
    np.testing.assert_allclose(by_step(rows, "world/sim/geoms/cylinders", "Cylinders3D:centers")[0][0],
                               data.geom_xpos[g], atol=1e-5)
    q = by_step(rows, "world/sim/geoms/cylinders", "Cylinders3D:quaternions")[0][0]
    np.testing.assert_allclose(xyzw_rotate(q, [0, 0, 1]), data.geom_xmat[g].reshape(3, 3)[:, 2], atol=1e-5)
    assert static_value(rows, "world/sim/geoms/cylinders", "Cylinders3D:lengths")[0] == pytest.approx(0.2)
    # The mesh: static vertices in the geom frame, placed by a per-step transform = geom pose.
    g = model.geom("ball_tet").id
    ent = "world/sim/geoms/mesh/ball_tet"
    verts = static_value(rows, ent, "Mesh3D:vertex_positions")
    t = by_step(rows, ent, "Transform3D:translation")[0][0]
    q = by_step(rows, ent, "Transform3D:quaternion")[0][0]
    world = np.array([t + xyzw_rotate(q, v) for v in verts])
    # The tetrahedron's corners in the ball body frame (geom pos (0, 0, -0.2), no rotation).
    ball = model.body("ball").id
    tet = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]) + [0, 0, -0.2]
    expected = data.xpos[ball] + tet @ data.xmat[ball].reshape(3, 3).T
    np.testing.assert_allclose(np.sort(world, axis=0), np.sort(expected, axis=0), atol=1e-5)
    # The floor is welded to the world: static only, a slab whose top face is z = 0.
    floor = "/world/sim/fixed/floor"
    assert all("step" not in r for r in rows[floor])
    centre = static_value(rows, floor[1:], "Boxes3D:centers")[0]
    half = static_value(rows, floor[1:], "Boxes3D:half_sizes")[0]
    assert centre[2] + half[2] == pytest.approx(0.0, abs=1e-6)
    # Body origins (every moving body) and the optional per-body frames.
    labels = list(static_value_list(rows, "world/sim/bodies", "Points3D:labels"))
    assert labels == ["torso", "left_thigh", "left_shin", "right_thigh", "arm", "crate", "ball"]
    points = by_step(rows, "world/sim/bodies", "Points3D:positions")[0]
    np.testing.assert_allclose(points, [data.xpos[model.body(n).id] for n in labels], atol=1e-6)
    shin = model.body("left_shin").id
    np.testing.assert_allclose(by_step(rows, "world/sim/frames/left_shin", "Transform3D:translation")[0][0],
                               data.xpos[shin], atol=1e-6)
    q = by_step(rows, "world/sim/frames/left_shin", "Transform3D:quaternion")[0][0]
    np.testing.assert_allclose(world_axes(q), data.xmat[shin].reshape(3, 3), atol=1e-5)
    # The invisible geom is not drawn anywhere.
    assert not any("invisible" in e for e in rows)
    for ent in ("world/sim/geoms/capsules", "world/sim/geoms/boxes"):
        assert "invisible" not in static_value_list(rows, ent, "geom_names")


def test_batched_ghost_has_no_floor(tmp_path: Path, toy) -> None:
    model, data = toy
    path = tmp_path / "ghost.rrd"
    rec = rl.new_recording()
    rec.save(path)
    rl.log_humanoid_static(rec, model, rl.REF_ROOT, rgba=rl.GHOST_RGBA, include_fixed=False)
    rec.disconnect()
    rows = read_rrd(path)
    assert not any(e.startswith("/world/ref/fixed") for e in rows)
    colors = static_value(rows, "world/ref/geoms/capsules", "Capsules3D:colors")
    assert {int(c) & 0xFF for c in colors} == {round(rl.GHOST_RGBA[3] * 255)}  # RGBA packed


def simulate_and_log(model: mujoco.MjModel, data: mujoco.MjData, path: Path, steps: int = 40):
    """Drop the toy, push the torso with a known residual wrench, log each step via the primitives.

    The recorder's calls, without the recorder: the batched humanoid, residual / contact vectors,
    and the scalars buffered in a :class:`~rfc_gym.viz.rerun_log.ScalarBuffer` and sent at the end.
    Returns per-step ground truth: the wrench applied, its point, ncon, contacts, sim time.
    """
    rng = np.random.default_rng(0)
    torso = model.body("torso").id
    names = rl.joint_action_names(model, model.nu)
    rec = rl.new_recording("primitives")
    rec.save(path, default_blueprint=rl.default_blueprint())
    layout = rl.log_humanoid_static(rec, model)
    rl.log_arrow_scales(rec)
    rl.log_force_styles(rec, ["torso"])
    scalars = rl.ScalarBuffer()
    scalars.name_series(rec, rl.RESIDUAL_FORCE_SCALARS, ["torso"])
    scalars.name_series(rec, rl.RESIDUAL_TORQUE_SCALARS, ["torso"])
    scalars.name_series(rec, rl.JOINT_TORQUE_SCALARS, names)
    truth: list[dict[str, Any]] = []
    for k in range(steps):
        force = rng.normal(scale=200.0, size=3)
        torque = rng.normal(scale=20.0, size=3)
        data.xfrc_applied[torso] = np.concatenate([force, torque])
        data.ctrl[:] = rng.normal(size=model.nu)
        for _ in range(6):
            mujoco.mj_step(model, data)
        # xfrc_applied acts at the body's centre of mass.
        point = data.xipos[torso].copy()
        pos, normal, friction = _contacts(model, data)
        info = {
            "reward_pose": float(np.exp(-k / 10)), "reward_vel": 0.25,
            "residual_force": force[None], "residual_torque": torque[None],
            "residual_point": point[None], "joint_torque": data.ctrl.copy(),
        }
        t = float(data.time)
        rl.set_time(rec, k, t)
        rl.log_humanoid_pose(rec, layout, model, data)
        rl.log_residual_vectors(rec, info["residual_point"], info["residual_force"], info["residual_torque"])
        rl.log_contact_vectors(rec, pos, normal, friction)
        for term in ("pose", "vel"):
            scalars.add(f"{rl.REWARD_SCALARS}/{term}", k, t, info[f"reward_{term}"])
        scalars.add(f"{rl.REWARD_SCALARS}/total", k, t, info["reward_pose"] + info["reward_vel"])
        scalars.add(rl.RESIDUAL_FORCE_SCALARS, k, t, np.linalg.norm(info["residual_force"], axis=1))
        scalars.add(rl.RESIDUAL_TORQUE_SCALARS, k, t, np.linalg.norm(info["residual_torque"], axis=1))
        scalars.add(rl.JOINT_TORQUE_SCALARS, k, t, info["joint_torque"])
        truth.append(dict(info, ncon=int(data.ncon), contact_pos=pos, normal=normal,
                          friction=friction, time=t, xpos=data.xpos.copy()))
    assert len(scalars) == steps
    scalars.send(rec)
    assert len(scalars) == 0
    rec.disconnect()
    return truth


def test_logged_values_match_inputs(tmp_path: Path, toy) -> None:
    model, data = toy
    path = tmp_path / "prim.rrd"
    truth = simulate_and_log(model, data, path)
    rows = read_rrd(path)
    for ent in ("world/sim/bodies", "world/sim/geoms/capsules", "world/residual/force",
                "world/residual/torque", "world/contacts/points", "world/contacts/normal_force",
                "world/contacts/friction_force", "scalars/reward/pose", "scalars/reward/vel",
                "scalars/reward/total", "scalars/residual/force", "scalars/residual/torque",
                "scalars/torque"):
        assert "/" + ent in rows, f"{ent} missing; have {sorted(rows)}"
    assert "left_shin_geom" in static_value_list(rows, "world/sim/geoms/capsules", "geom_names")
    # Series names: one per residual body / actuated joint, in the order of the logged values.
    assert static_value_list(rows, "scalars/residual/force", "SeriesLines:names") == ["torso"]
    joints = list(static_value_list(rows, "scalars/torque", "SeriesLines:names"))
    assert joints == ["left_hip", "left_knee", "right_hip", "shoulder"]
    assert static_value_list(rows, "world/residual/force", "Arrows3D:labels") == ["torso"]
    bodies = list(static_value_list(rows, "world/sim/bodies", "Points3D:labels"))
    torso = model.body("torso").id

    fvec = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    forig = by_step(rows, "world/residual/force", "Arrows3D:origins")
    tvec = by_step(rows, "world/residual/torque", "Arrows3D:vectors")
    npts = by_step(rows, "world/contacts/points", "Points3D:positions")
    nvec = by_step(rows, "world/contacts/normal_force", "Arrows3D:vectors")
    fric = by_step(rows, "world/contacts/friction_force", "Arrows3D:vectors")
    body_pts = by_step(rows, "world/sim/bodies", "Points3D:positions")
    pose = by_step(rows, "scalars/reward/pose", "Scalars:scalars")
    total = by_step(rows, "scalars/reward/total", "Scalars:scalars")
    torques = by_step(rows, "scalars/torque", "Scalars:scalars")
    fmag = by_step(rows, "scalars/residual/force", "Scalars:scalars")
    tmag = by_step(rows, "scalars/residual/torque", "Scalars:scalars")
    assert sorted(fvec) == sorted(total) == sorted(torques) == list(range(len(truth)))
    sim_times = {r["step"]: r["sim_time"] for r in rows["/world/residual/force"] if "step" in r}
    scalar_times = {r["step"]: r["sim_time"] for r in rows["/scalars/reward/total"] if "step" in r}
    for k, t in enumerate(truth):
        # Arrows are float32 on disk.
        np.testing.assert_allclose(fvec[k][0] / rl.DEFAULT_FORCE_SCALE, t["residual_force"][0], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(forig[k][0], t["residual_point"][0], atol=1e-6)
        np.testing.assert_allclose(tvec[k][0] / rl.DEFAULT_TORQUE_SCALE, t["residual_torque"][0], rtol=1e-5, atol=1e-4)
        assert len(npts.get(k, [])) == t["ncon"]
        if t["ncon"]:
            np.testing.assert_allclose(npts[k], t["contact_pos"], atol=1e-6)
            np.testing.assert_allclose(nvec[k] / rl.DEFAULT_CONTACT_FORCE_SCALE, t["normal"], rtol=1e-5, atol=1e-3)
            np.testing.assert_allclose(fric[k] / rl.DEFAULT_CONTACT_FORCE_SCALE, t["friction"], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(body_pts[k][bodies.index("torso")], t["xpos"][torso], atol=1e-6)
        assert pose[k][0] == pytest.approx(t["reward_pose"])
        assert total[k][0] == pytest.approx(t["reward_pose"] + t["reward_vel"])
        assert torques[k][joints.index("left_knee")] == pytest.approx(t["joint_torque"][1])
        np.testing.assert_allclose(torques[k], t["joint_torque"], rtol=1e-12)
        assert fmag[k][0] == pytest.approx(np.linalg.norm(t["residual_force"][0]))
        assert tmag[k][0] == pytest.approx(np.linalg.norm(t["residual_torque"][0]))
        assert sim_times[k] == pytest.approx(t["time"], abs=1e-9)
        assert scalar_times[k] == pytest.approx(t["time"], abs=1e-9)
    # The drop produced contacts and their number changed over time.
    counts = {t["ncon"] for t in truth}
    assert max(counts) > 0 and len(counts) > 1
    # The scale is written next to the arrows.
    assert static_value(rows, "world/residual/force", "scale_m_per_unit")[0] == pytest.approx(rl.DEFAULT_FORCE_SCALE)


def _contacts(model, data):
    """(points, normal forces, friction forces), world frame, from the envs' contact decoding."""
    pos, total, normal = contact_forces_world(model, data)
    return pos, normal, total - normal


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0])
def test_contact_forces_balance_gravity(tilt_deg: float) -> None:
    """A box at rest: contact forces carry its weight; on a slope, split as m·g·cos / m·g·sin."""
    model = mujoco.MjModel.from_xml_string(box_on_plane_mjcf(tilt_deg))
    data = mujoco.MjData(model)
    for _ in range(1500):  # 3 s: settle
        mujoco.mj_step(model, data)
    assert np.linalg.norm(data.qvel) < 1e-2, "box did not come to rest"
    pos, normal, friction = _contacts(model, data)
    assert len(pos) == data.ncon >= 3
    weight = 4.0 * GRAVITY
    theta = np.deg2rad(tilt_deg)
    # Plane normal: +z rotated about +y by tilt.
    n = np.array([np.sin(theta), 0.0, np.cos(theta)])
    nsum, fsum = normal.sum(axis=0), friction.sum(axis=0)
    assert np.linalg.norm(nsum) == pytest.approx(weight * np.cos(theta), rel=0.02)
    np.testing.assert_allclose(nsum / np.linalg.norm(nsum), n, atol=1e-6)
    assert np.linalg.norm(fsum) == pytest.approx(weight * np.sin(theta), rel=0.02, abs=0.02 * weight)
    np.testing.assert_allclose(np.abs(friction @ n), 0.0, atol=1e-9)  # friction is tangential
    np.testing.assert_allclose(nsum + fsum, [0.0, 0.0, weight], rtol=0.0, atol=0.02 * weight)
    # MuJoCo's own generalized constraint force on the free joint's translation (world frame).
    np.testing.assert_allclose(nsum + fsum, data.qfrc_constraint[:3], atol=1e-6 * weight)


# ------------------------------------------------------------------------------------------
# Wrapper, on a toy env that has the RFC env's interface and real physics
# ------------------------------------------------------------------------------------------

class ToyRFCEnv(gym.Env):
    """The toy model behind the RFC env interface: joint torques + an implicit residual on the torso."""

    FRAME_SKIP = 6
    RESIDUAL_SCALE = 100.0  # action units → N, N·m

    def __init__(self, max_steps: int = 20) -> None:
        self.model = mujoco.MjModel.from_xml_string(TOY_MJCF)
        self.data = mujoco.MjData(self.model)
        self.num_joint_actions = self.model.nu
        self.residual_mode = "implicit"
        self.residual_body_names = ["torso"]
        self.dt = self.model.opt.timestep * self.FRAME_SKIP
        qpos = np.tile(self.model.qpos0, (max_steps + 5, 1))
        qpos[:, 2] = 1.0 + 0.01 * np.arange(len(qpos))  # reference root rises 1 cm per frame
        self.reference = SimpleNamespace(qpos=qpos)
        self.ref_index = 0
        self.max_steps = max_steps
        n = self.num_joint_actions + 6
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
        nobs = self.model.nq + self.model.nv
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (nobs,), np.float64)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self._t = 0
        self.ref_index = 0
        return self._obs(), {}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        torso = self.model.body("torso").id
        force = a[self.num_joint_actions:self.num_joint_actions + 3] * self.RESIDUAL_SCALE
        torque = a[self.num_joint_actions + 3:] * self.RESIDUAL_SCALE
        self.data.ctrl[:] = a[: self.num_joint_actions]
        self.data.xfrc_applied[torso] = np.concatenate([force, torque])
        for _ in range(self.FRAME_SKIP):
            mujoco.mj_step(self.model, self.data)
        self._t += 1
        self.ref_index = self._t
        pos, normal, friction = _contacts(self.model, self.data)
        info = {
            "reward_pose": float(np.exp(-abs(self.data.qpos[2] - 1.0))),
            "reward_residual": float(-1e-4 * force @ force),
            "unstable": False,
            "residual_force": force[None], "residual_torque": torque[None],
            "residual_point": self.data.xipos[torso][None].copy(),
            "contact_pos": pos, "contact_normal_force": normal, "contact_force": normal + friction,
            "joint_torque": self.data.ctrl.copy(),
        }
        reward = info["reward_pose"] + info["reward_residual"]
        truncated = self._t >= self.max_steps
        return self._obs(), reward, False, truncated, info


def run_episode(env: gym.Env, steps: int, seed: int = 0, raise_at: int | None = None):
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    infos, rewards = [], []
    for k in range(steps):
        if raise_at is not None and k == raise_at:
            raise RuntimeError("boom inside the loop")
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            break
    return infos, rewards


def test_recorder_logs_info_values(tmp_path: Path) -> None:
    path = tmp_path / "toy.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=8), path, recording_name="toy")
    infos, rewards = run_episode(env, 8)
    env.close()
    assert has_footer(path)
    rows = read_rrd(path)
    fvec = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    forig = by_step(rows, "world/residual/force", "Arrows3D:origins")
    npts = by_step(rows, "world/contacts/points", "Points3D:positions")
    nfric = by_step(rows, "world/contacts/friction_force", "Arrows3D:vectors")
    # Body origins in model order: the torso is the first moving body.
    ghost = by_step(rows, "world/ref/bodies", "Points3D:positions")
    ghost_caps = by_step(rows, "world/ref/geoms/capsules", "Capsules3D:translations")
    total = by_step(rows, "scalars/reward/total", "Scalars:scalars")
    torques = by_step(rows, "scalars/torque", "Scalars:scalars")
    residual_term = by_step(rows, "scalars/reward/residual", "Scalars:scalars")
    fmag = by_step(rows, "scalars/residual/force", "Scalars:scalars")
    tmag = by_step(rows, "scalars/residual/torque", "Scalars:scalars")
    assert static_value_list(rows, "scalars/torque", "SeriesLines:names") == [
        "left_hip", "left_knee", "right_hip", "shoulder"]
    assert static_value_list(rows, "scalars/residual/force", "SeriesLines:names") == ["torso"]
    # Step 0 is the reset state (no residual: an empty arrow set), then one state per env step.
    assert len(fvec.get(0, [])) == 0
    assert sorted(ghost) == sorted(ghost_caps) == list(range(len(infos) + 1))
    assert sorted(torques) == list(range(1, len(infos) + 1))  # no torque at the reset state
    for k, (info, r) in enumerate(zip(infos, rewards), start=1):
        np.testing.assert_allclose(fvec[k] / rl.DEFAULT_FORCE_SCALE, info["residual_force"], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(forig[k], info["residual_point"], atol=1e-6)
        assert len(npts.get(k, [])) == len(info["contact_pos"])
        friction = info["contact_force"] - info["contact_normal_force"]
        np.testing.assert_allclose(nfric.get(k, np.zeros((0, 3))) / rl.DEFAULT_CONTACT_FORCE_SCALE,
                                   friction, rtol=1e-5, atol=1e-3)
        assert ghost[k][0][2] == pytest.approx(1.0 + 0.01 * k)  # reference qpos[ref_index = k]
        assert total[k][0] == pytest.approx(r)
        assert residual_term[k][0] == pytest.approx(info["reward_residual"])
        np.testing.assert_allclose(torques[k], info["joint_torque"], rtol=1e-12)
        assert fmag[k][0] == pytest.approx(np.sqrt(np.sum(info["residual_force"] ** 2)))
        assert tmag[k][0] == pytest.approx(np.sqrt(np.sum(info["residual_torque"] ** 2)))
    assert any(len(i["contact_pos"]) for i in infos)


def test_reference_ghost_pose(tmp_path: Path) -> None:
    """The ghost is the reference qpos posed by kinematics in a data of its own: the sim is untouched."""
    def make() -> ToyRFCEnv:
        env = ToyRFCEnv(max_steps=4)
        # Root x, y (z rises 1 cm per frame); identity rotation, hinges at 0.
        env.reference.qpos[:, :2] = [0.3, -0.2]
        return env

    path = tmp_path / "ref.rrd"
    env = RerunRecorder(make(), path)
    _, rewards = run_episode(env, 4)
    qpos, qvel = env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()
    env.close()
    plain = make()
    _, plain_rewards = run_episode(plain, 4)
    # Recording (ghost included) left the simulation bit-for-bit where it is without a recorder.
    assert rewards == plain_rewards
    np.testing.assert_array_equal(qpos, plain.data.qpos)
    np.testing.assert_array_equal(qvel, plain.data.qvel)
    rows = read_rrd(path)
    labels = list(static_value_list(rows, "world/ref/bodies", "Points3D:labels"))
    ghost = by_step(rows, "world/ref/bodies", "Points3D:positions")
    assert sorted(ghost) == list(range(5))  # reset + 4 steps; reference frame = step
    for k, points in ghost.items():
        torso, thigh, shin = (points[labels.index(b)] for b in ("torso", "left_thigh", "left_shin"))
        np.testing.assert_allclose(torso, [0.3, -0.2, 1.0 + 0.01 * k], atol=1e-6)
        np.testing.assert_allclose(thigh, torso + [0.0, 0.1, -0.25], atol=1e-6)  # MJCF body offsets
        np.testing.assert_allclose(shin, thigh + [0.0, 0.0, -0.45], atol=1e-6)
    names = list(static_value_list(rows, "world/ref/geoms/capsules", "geom_names"))
    colors = static_value(rows, "world/ref/geoms/capsules", "Capsules3D:colors")
    alpha = round(rl.GHOST_RGBA[3] * 255)
    assert int(colors[names.index("torso_geom")]) & 0xFF == alpha  # RGBA packed, alpha low byte


def test_recorder_timelines_continue_across_episodes(tmp_path: Path) -> None:
    path = tmp_path / "two_episodes.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=3), path, every=2)
    run_episode(env, 10)
    run_episode(env, 10)
    env.close()
    rows = read_rrd(path)
    t = sorted((r["step"], r["sim_time"]) for r in rows["/world/sim/bodies"] if "step" in r)
    # every=2 over 3-step episodes: reset, step 2, step 3 (the episode end) per episode.
    assert [s for s, _ in t] == list(range(6))
    dt = 6 * 0.005
    np.testing.assert_allclose([x for _, x in t], np.array([0, 2, 3, 4, 6, 7]) * dt, atol=1e-9)


def test_two_recorders_write_two_recordings(tmp_path: Path) -> None:
    paths = [tmp_path / "env0.rrd", tmp_path / "env1.rrd"]
    envs = [RerunRecorder(ToyRFCEnv(max_steps=n), p) for n, p in zip((3, 5), paths)]
    for env in envs:
        run_episode(env, 10)
    for env in envs:
        env.close()
    ids = []
    for env, p, n in zip(envs, paths, (3, 5)):
        recs = RrdReader(p).recordings()
        assert len(recs) == 1
        assert recs[0].recording_id == env.recording_id and recs[0].application_id == "rfc_gym"
        ids.append(recs[0].recording_id)
        steps = by_step(read_rrd(p), "world/sim/bodies", "Points3D:positions")
        assert sorted(steps) == list(range(n + 1))  # each file holds only its own env's states
    assert ids[0] != ids[1]


def test_recorder_flushes_at_episode_end(tmp_path: Path) -> None:
    path = tmp_path / "open.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=4), path)
    run_episode(env, 10)
    # Still open (no footer), but the finished episode is on disk.
    assert not has_footer(path)
    rows = read_rrd(path)
    assert sorted(by_step(rows, "world/sim/bodies", "Points3D:positions")) == list(range(5))
    assert sorted(by_step(rows, "scalars/reward/total", "Scalars:scalars")) == list(range(1, 5))
    env.close()
    assert has_footer(path)


def test_recorder_body_transforms_option(tmp_path: Path) -> None:
    on, off = tmp_path / "frames.rrd", tmp_path / "plain.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=3), on, log_body_transforms=True)
    run_episode(env, 3)
    shin = env.unwrapped.data.xpos[env.unwrapped.model.body("left_shin").id].copy()
    env.close()
    env = RerunRecorder(ToyRFCEnv(max_steps=3), off)
    run_episode(env, 3)
    env.close()
    rows = read_rrd(on)
    frames = by_step(rows, "world/sim/frames/left_shin", "Transform3D:translation")
    assert sorted(frames) == list(range(4))
    np.testing.assert_allclose(frames[3][0], shin, atol=1e-6)
    assert sorted(by_step(rows, "world/ref/frames/torso", "Transform3D:translation")) == list(range(4))
    assert not any("/frames/" in e for e in read_rrd(off))


def test_recorder_file_complete_after_exception(tmp_path: Path) -> None:
    path = tmp_path / "crash.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=50), path)
    with pytest.raises(RuntimeError, match="boom"):
        run_episode(env, 50, raise_at=6)
    del env  # never closed: the finalizer closes the file when the wrapper is collected
    gc.collect()
    assert has_footer(path)
    rows = read_rrd(path)
    steps = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    assert sorted(steps) == list(range(7))  # reset + 6 steps before the exception
    # The buffered scalars of the unfinished episode were sent before the file was closed.
    assert sorted(by_step(rows, "scalars/reward/total", "Scalars:scalars")) == list(range(1, 7))


@pytest.mark.slow
def test_recorder_file_complete_after_uncaught_exception(tmp_path: Path) -> None:
    """An uncaught exception ends the interpreter; the atexit hook still writes a whole file."""
    path = tmp_path / "uncaught.rrd"
    script = textwrap.dedent(f"""
        import sys
        sys.path[:0] = [{str(Path(__file__).parent)!r}, {str(Path(__file__).parents[1])!r}]
        from test_rerun import ToyRFCEnv, run_episode
        from rfc_gym.wrappers.rerun_recorder import RerunRecorder
        env = RerunRecorder(ToyRFCEnv(max_steps=50), {str(path)!r})
        run_episode(env, 50, raise_at=5)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, cwd=REPO_ROOT)
    assert proc.returncode != 0 and "boom inside the loop" in proc.stderr
    assert has_footer(path)
    rows = read_rrd(path)
    steps = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    assert sorted(steps) == list(range(6))
    assert sorted(by_step(rows, "scalars/torque", "Scalars:scalars")) == list(range(1, 6))


@pytest.mark.parametrize("kwargs", [{"path": None}, {"enabled": False}])
def test_disabled_recorder_only_forwards(tmp_path: Path, kwargs: dict[str, Any]) -> None:
    path = tmp_path / "never.rrd"
    env = RerunRecorder(ToyRFCEnv(max_steps=5), **{"path": path, **kwargs})
    assert env.recording is None and env.recording_id is None
    infos, rewards = run_episode(env, 5)
    env.close()
    plain_infos, plain_rewards = run_episode(ToyRFCEnv(max_steps=5), 5)
    assert rewards == plain_rewards
    np.testing.assert_array_equal(infos[-1]["residual_force"], plain_infos[-1]["residual_force"])
    assert list(tmp_path.iterdir()) == []


def test_recorder_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="every"):
        RerunRecorder(ToyRFCEnv(), tmp_path / "x.rrd", every=0)
    with pytest.raises(ValueError, match="force_scale"):
        RerunRecorder(ToyRFCEnv(), tmp_path / "x.rrd", force_scale=0.0)


# ------------------------------------------------------------------------------------------
# SB3 callback
# ------------------------------------------------------------------------------------------

def test_eval_callback_records_every_k_iterations(tmp_path: Path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rfc_gym.sb3.rerun_callback import RerunEvalCallback

    venv = VecNormalize(DummyVecEnv([lambda: ToyRFCEnv(max_steps=8)]), norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, n_epochs=1, seed=0,
                policy_kwargs={"net_arch": [8]}, device="cpu")
    seen: list[np.ndarray] = []
    predict = model.predict

    def spy(obs, **kw):
        seen.append(np.array(obs))
        return predict(obs, **kw)

    model.predict = spy  # type: ignore[method-assign]
    cb = RerunEvalCallback(lambda: ToyRFCEnv(max_steps=5), tmp_path / "run", every_iterations=2)
    model.learn(total_timesteps=8 * 4, callback=cb)
    files = sorted((tmp_path / "run" / "rerun").iterdir())
    assert [f.name for f in files] == ["iter_0002.rrd", "iter_0004.rrd"]  # no temporary left
    for f in files:
        assert has_footer(f)
        steps = by_step(read_rrd(f), "world/residual/force", "Arrows3D:vectors")
        assert sorted(steps) == list(range(6))  # reset + 5 steps
    # The policy saw VecNormalize-normalised observations: (obs − mean) / sqrt(var + eps), clipped.
    raw0 = ToyRFCEnv().reset()[0]
    rms = venv.obs_rms
    expected = np.clip((raw0 - rms.mean) / np.sqrt(rms.var + venv.epsilon), -venv.clip_obs, venv.clip_obs)
    # Two recorded episodes of 5 predictions each; [5] is the second one's reset observation
    # (no env step happens after it, so obs_rms is still the statistics it was normalised with).
    assert len(seen) == 10
    np.testing.assert_allclose(seen[5], expected, rtol=1e-6, atol=1e-6)
    assert not np.allclose(seen[5], raw0)


# ------------------------------------------------------------------------------------------
# The real env (written by the lead): fails until RFCHumanoid-Explicit-v0 exists
# ------------------------------------------------------------------------------------------

def test_recorder_on_real_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import rfc_gym  # noqa: F401  (registers the env ids)

    shared = REPO_ROOT.parent / "shared" / "cmu_mocap"
    if "RFC_GYM_DATA_DIR" not in os.environ and shared.is_dir():
        monkeypatch.setenv("RFC_GYM_DATA_DIR", str(shared))
    path = tmp_path / "cartwheel.rrd"
    env = RerunRecorder(gym.make("RFCHumanoid-Explicit-v0", clip="cartwheel"), path)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    infos, rewards, ref_root = [], [], []
    for _ in range(5):
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        infos.append(info)
        rewards.append(float(reward))
        ref_root.append(np.asarray(base.reference.qpos[base.ref_index][:3]))
    root = mujoco.mj_id2name(base.model, mujoco.mjtObj.mjOBJ_BODY, 1)
    nb = len(base.residual_body_names)
    env.close()
    rows = read_rrd(path)
    fvec = by_step(rows, "world/residual/force", "Arrows3D:vectors")
    forig = by_step(rows, "world/residual/force", "Arrows3D:origins")
    tvec = by_step(rows, "world/residual/torque", "Arrows3D:vectors")
    npts = by_step(rows, "world/contacts/points", "Points3D:positions")
    ghost = by_step(rows, "world/ref/bodies", "Points3D:positions")  # [0]: the root body
    total = by_step(rows, "scalars/reward/total", "Scalars:scalars")
    assert static_value_list(rows, "world/sim/bodies", "Points3D:labels")[0] == root
    assert "/world/sim/geoms/capsules" in rows
    for k, (info, reward) in enumerate(zip(infos, rewards), start=1):
        assert np.shape(info["residual_force"]) == (nb, 3)
        np.testing.assert_allclose(fvec[k] / rl.DEFAULT_FORCE_SCALE, info["residual_force"], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(tvec[k] / rl.DEFAULT_TORQUE_SCALE, info["residual_torque"], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(forig[k], info["residual_point"], atol=1e-5)
        assert len(npts.get(k, [])) == len(info["contact_pos"])
        np.testing.assert_allclose(ghost[k][0], ref_root[k - 1], atol=1e-5)
        assert total[k][0] == pytest.approx(reward, rel=1e-6, abs=1e-9)
        for key, value in info.items():
            if key.startswith("reward_"):
                logged = by_step(rows, f"scalars/reward/{key[len('reward_'):]}", "Scalars:scalars")
                assert logged[k][0] == pytest.approx(float(value), rel=1e-6, abs=1e-9)
