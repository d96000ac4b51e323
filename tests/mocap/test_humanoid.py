"""The MuJoCo humanoid built from skeleton 08 (rfc_gym.mocap.humanoid) and ``rfc-gym model export``.

Sizes, gains and limits are checked against numbers written out from the paper / the brief, the
geometry against the independent Acclaim reader of conftest.py."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import rfc_gym.cli
from rfc_gym.mocap.asf import read_asf
from rfc_gym.mocap.humanoid import build_humanoid

pytestmark = pytest.mark.usefixtures("cmu_env")

ACTUATED = (
    "lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot", "lowerback", "upperback", "thorax",
    "lowerneck", "upperneck", "head", "lclavicle", "lhumerus", "lradius", "lwrist", "rclavicle",
    "rhumerus", "rradius", "rwrist",
)
ONE_HINGE = ("ltibia", "rtibia", "lradius", "rradius")  # knees and elbows


def test_sizes(humanoid08):
    m = humanoid08.model
    # 20 actuated bones: 16 × 3 hinges + 4 × 1 hinge = 52, plus the 6-DoF free root.
    assert (m.nq, m.nv) == (59, 58)
    assert m.njnt == 53 and m.nu == 52
    assert len(humanoid08.bodies) == 21 == m.nbody - 1
    assert humanoid08.bodies[0] == "root"
    assert set(humanoid08.bodies) == {"root", *ACTUATED}
    per_bone = {b: sum(h.bone == b for h in humanoid08.hinges) for b in ACTUATED}
    assert per_bone == {b: 1 if b in ONE_HINGE else 3 for b in ACTUATED}
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert all(m.jnt_type[1:] == mujoco.mjtJoint.mjJNT_HINGE)
    # qpos[7 + i] is hinges[i].
    for i, h in enumerate(humanoid08.hinges):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, h.name)
        assert m.jnt_qposadr[j] == 7 + i and m.jnt_dofadr[j] == 6 + i


def test_gains_limits_armature_timestep(humanoid08):
    m = humanoid08.model
    assert m.opt.timestep == pytest.approx(1.0 / 450.0)
    np.testing.assert_allclose(m.dof_armature[6:], 0.01)
    np.testing.assert_allclose(m.dof_armature[:6], 0.0)
    np.testing.assert_allclose(m.dof_damping, 0.0)  # the PD actuators do all the damping
    kp = humanoid08.kp
    np.testing.assert_allclose(humanoid08.kd, 0.1 * kp)  # the original code's damping (the paper says 0.2)
    assert kp.min() >= 200 and kp.max() <= 1000  # paper: kp in 200-1000
    lim = humanoid08.torque_limit
    assert lim.min() >= 50 and lim.max() <= 200
    for a in range(m.nu):
        h = humanoid08.hinges[a]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) == h.name
        assert m.actuator_trnid[a, 0] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, h.name)
        # Position servo: force = kp·ctrl − kp·q − kd·qdot, clipped to ±limit.
        assert m.actuator_gainprm[a, 0] == pytest.approx(h.kp)
        np.testing.assert_allclose(m.actuator_biasprm[a, :3], [0.0, -h.kp, -0.1 * h.kp])
        np.testing.assert_allclose(m.actuator_forcerange[a], [-h.torque_limit, h.torque_limit])
        assert m.actuator_forcelimited[a]
    # Legs strongest, head weakest (hand-written from config: leg 1000, head 200 → limit 50).
    assert humanoid08.hinges[0].name == "lfemur_rz" and humanoid08.hinges[0].torque_limit == 200
    head = [h for h in humanoid08.hinges if h.bone == "head"]
    assert all(h.kp == 200 and h.torque_limit == 50 for h in head)


def test_motor_actuators(acclaim):
    hum = build_humanoid(read_asf(acclaim.skeleton_08), actuator="motor")
    m = hum.model
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 1.0)
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], 0.0)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], hum.torque_limit)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 0], -hum.torque_limit)
    with pytest.raises(ValueError, match="position"):
        build_humanoid(read_asf(acclaim.skeleton_08), actuator="servo")


def test_hinge_axes_order_and_ranges(humanoid08, mini_asf08, acclaim):
    """Hinge k of a bone turns about P·C·e_k (C from the ASF axis), listed z, y, x so that MuJoCo's
    composition equals Rz·Ry·Rx; ASF ranges widened by 45°, capped at ±180°; added hinges ±60°."""
    m = humanoid08.model
    for bone in ACTUATED:
        mb = mini_asf08.bones[bone]
        c = acclaim.euler_xyz(*np.radians(mb.axis_deg))
        hinges = [h for h in humanoid08.hinges if h.bone == bone]
        expected_dofs = mb.dofs if bone in ONE_HINGE else ["rz", "ry", "rx"]
        assert [h.dof for h in hinges] == expected_dofs, bone
        for h in hinges:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, h.name)
            body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.jnt_bodyid[j])
            assert body == bone
            e = np.zeros(3)
            e["xyz".index(h.dof[1])] = 1.0
            np.testing.assert_allclose(m.jnt_axis[j], acclaim.to_mujoco(c @ e), atol=1e-9)
            if h.dof in mb.dofs:
                lo, hi = mb.limits_deg[mb.dofs.index(h.dof)]
                want = (max(lo - 45.0, -180.0), min(hi + 45.0, 180.0))
                assert h.in_asf
            else:
                want = (-60.0, 60.0)
                assert not h.in_asf
            np.testing.assert_allclose(np.degrees(m.jnt_range[j]), want, atol=1e-9)
            assert m.jnt_limited[j]
    # Hand-checked examples: knee (-10, 170) → (-55, 180); hip flexion (-160, 20) → (-180, 65).
    r = {h.name: np.degrees(h.range) for h in humanoid08.hinges}
    np.testing.assert_allclose(r["ltibia_rx"], [-55, 180])
    np.testing.assert_allclose(r["lfemur_rx"], [-180, 65])
    np.testing.assert_allclose(r["lfoot_ry"], [-60, 60])  # ASF foot has rx rz only


def test_rest_pose_geometry(humanoid08, mini_asf08, acclaim):
    """At qpos0 (root at (0, 0, 1), identity) every body sits at its bone's start and every capsule
    spans its bone, as the independent Acclaim FK with zero angles puts them."""
    m = humanoid08.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    start, end, w = acclaim.fk(mini_asf08, [0.0] * 6, {})
    lift = np.array([0.0, 0.0, 1.0])
    for i, name in enumerate(humanoid08.bodies, start=1):
        np.testing.assert_allclose(d.xpos[i], acclaim.to_mujoco(start[name]) + lift, atol=1e-9)
        np.testing.assert_allclose(d.xmat[i].reshape(3, 3), np.eye(3), atol=1e-12)
    for g in range(1, m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        if name.endswith("_sole") or name in ("ltibia_geom", "rtibia_geom"):
            continue  # test_feet_have_soles
        bone = name.removesuffix("_geom")
        mid = acclaim.to_mujoco((start[bone] + end[bone]) / 2) + lift
        np.testing.assert_allclose(d.geom_xpos[g], mid, atol=1e-9)
        half = np.linalg.norm(end[bone] - start[bone]) / 2
        assert m.geom_size[g, 1] == pytest.approx(half)


def test_feet_have_soles(humanoid08, mini_asf08, acclaim):
    """Each foot is one box from heel to toe tip, flat in the rest pose, reaching FootSpec.depth
    below the ankle and FootSpec.heel behind it; the shank ends at the ankle, so in the rest
    pose (a standing pose) the lowest points of the body are the soles."""
    from rfc_gym.config import DEFAULT_HUMANOID

    foot = DEFAULT_HUMANOID.foot
    m = humanoid08.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    start, end, _ = acclaim.fk(mini_asf08, [0.0] * 6, {})
    lift = np.array([0.0, 0.0, 1.0])
    lowest = {}
    for g in range(1, m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        fromto = np.zeros(6)
        mujoco.mj_geomDistance(m, d, g, ground, 5.0, fromto)
        lowest[name] = fromto[2]  # the geom's point nearest the floor
    for s in "lr":
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}foot_sole")
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        ankle = acclaim.to_mujoco(start[f"{s}foot"]) + lift
        tip = acclaim.to_mujoco(end[f"{s}toes"]) + lift
        c, h = d.geom_xpos[g], m.geom_size[g]
        np.testing.assert_allclose(d.geom_xmat[g].reshape(3, 3), np.eye(3), atol=1e-12)  # level
        assert c[2] - h[2] == pytest.approx(ankle[2] - foot.depth)  # bottom below the ankle
        assert c[0] - h[0] == pytest.approx(ankle[0] - foot.heel)  # a heel behind the ankle
        assert c[0] + h[0] == pytest.approx(tip[0] + foot.toe)  # to beyond the toes
        assert h[1] == pytest.approx(foot.half_width)
        assert lowest[f"{s}foot_sole"] == pytest.approx(ankle[2] - foot.depth, abs=1e-9)
        # The shank's cap is pulled up by its radius along the (tilted) shank: its lowest point
        # is within a few millimetres of the ankle, centimetres above the sole.
        assert lowest[f"{s}tibia_geom"] >= ankle[2] - 0.005
        assert lowest[f"{s}tibia_geom"] >= lowest[f"{s}foot_sole"] + 0.04
    soles = max(lowest["lfoot_sole"], lowest["rfoot_sole"])
    others = min(z for n, z in lowest.items() if not n.endswith("_sole"))
    assert others > soles + 0.02, f"lowest non-sole point {others:.3f} vs soles {soles:.3f}"


def test_rest_pose_no_self_penetration(humanoid08):
    m = humanoid08.model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    # Raise the rest pose so that its lowest point is 5 cm above the floor.
    low = min(d.geom_xpos[g, 2] - abs(d.geom_xmat[g, 8]) * m.geom_size[g, 1] - m.geom_size[g, 0]
              for g in range(1, m.ngeom))
    d.qpos[2] += 0.05 - low
    mujoco.mj_forward(m, d)
    humanoid_contacts = [c for c in d.contact[: d.ncon] if m.geom_bodyid[c.geom[0]] and m.geom_bodyid[c.geom[1]]]
    assert not [c for c in humanoid_contacts if c.dist < 0]
    assert d.ncon == 0  # nothing touches the ground either
    # Every pair that may collide is also apart by the exact geom distance.
    ids = {n: humanoid08.body_id(n) for n in humanoid08.bodies}
    geoms_of = {b: [g for g in range(m.ngeom) if m.geom_bodyid[g] == ids[b]] for b in humanoid08.bodies}
    for a, b in humanoid08.collision_pairs:
        for ga in geoms_of[a]:
            for gb in geoms_of[b]:
                assert mujoco.mj_geomDistance(m, d, ga, gb, 10.0, None) > 0, (a, b)


def test_collision_filter(humanoid08):
    """Allowed pairs collide, excluded pairs (parent/child and near relatives) do not, and every
    humanoid geom collides with the ground."""
    m = humanoid08.model
    pairs = {frozenset(p) for p in humanoid08.collision_pairs}
    excluded = {frozenset(p) for p in humanoid08.excluded_pairs}
    n = len(humanoid08.bodies)
    assert not pairs & excluded and len(pairs | excluded) == n * (n - 1) // 2
    signatures = set(int(s) for s in m.exclude_signature)
    for p in excluded:
        a, b = sorted(humanoid08.body_id(x) for x in p)
        assert (a << 16) + b in signatures
    for p in pairs:
        a, b = sorted(humanoid08.body_id(x) for x in p)
        assert (a << 16) + b not in signatures
    for i, name in enumerate(humanoid08.bodies, start=1):  # parent-child never collide
        parent = int(m.body_parentid[i])
        if parent:
            assert frozenset((name, humanoid08.bodies[parent - 1])) in excluded
    # Hand-picked: the two shins may touch, a hand may touch the head, the thighs are siblings.
    assert frozenset(("ltibia", "rtibia")) in pairs
    assert frozenset(("lwrist", "head")) in pairs
    assert frozenset(("lfemur", "rfemur")) in excluded
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    for g in range(m.ngeom):
        if g != ground:
            assert (m.geom_contype[g] & m.geom_conaffinity[ground]) or (m.geom_contype[ground] & m.geom_conaffinity[g])
            assert m.geom_contype[g] & m.geom_conaffinity[g]  # self-collision is on by default


def test_total_mass(humanoid08):
    total = humanoid08.total_mass
    assert 50.0 <= total <= 90.0
    assert total == pytest.approx(float(mujoco.mj_getTotalmass(humanoid08.model)))
    # Water density: a capsule's mass is ρ·(π r² L + 4/3 π r³), a box's ρ·8·hx·hy·hz.
    m = humanoid08.model
    box = mujoco.mjtGeom.mjGEOM_BOX
    vol = sum(8 * np.prod(m.geom_size[g]) if m.geom_type[g] == box else
              math.pi * m.geom_size[g, 0] ** 2 * 2 * m.geom_size[g, 1] + 4 / 3 * math.pi * m.geom_size[g, 0] ** 3
              for g in range(1, m.ngeom))
    assert total == pytest.approx(1000.0 * vol, rel=1e-6)


def test_model_export_cli(tmp_path, capsys, monkeypatch, humanoid08):
    monkeypatch.setenv("COLUMNS", "200")
    out = tmp_path / "sub" / "humanoid.xml"
    assert rfc_gym.cli.main(["model", "export", "--out", str(out)]) == 0
    loaded = mujoco.MjModel.from_xml_path(str(out))
    ref = humanoid08.model
    assert (loaded.nq, loaded.nv, loaded.nbody, loaded.nu, loaded.ngeom) == (59, 58, 22, 52, ref.ngeom)
    assert loaded.nexclude == ref.nexclude
    # MjSpec.to_xml prints numbers with ~6 significant digits, hence the tolerances.
    np.testing.assert_allclose(loaded.body_mass, ref.body_mass, rtol=1e-4)
    np.testing.assert_allclose(loaded.jnt_range, ref.jnt_range, atol=1e-5)
    np.testing.assert_allclose(loaded.jnt_axis, ref.jnt_axis, atol=1e-5)
    text = capsys.readouterr().out
    for word in ("lfemur_rz", "ltibia_rx", "added", "59.03", "collide", "ground", "thorax"):
        assert word in text, word
    assert [p.name for p in out.parent.iterdir()] == ["humanoid.xml"]  # no temp file left behind

    # Motor actuators and an explicit skeleton path.
    out2 = tmp_path / "motor.xml"
    assert rfc_gym.cli.main(["model", "export", "--out", str(out2), "--actuator", "motor",
                             "--skeleton", str(humanoid08.skeleton.path)]) == 0
    m2 = mujoco.MjModel.from_xml_path(str(out2))
    np.testing.assert_allclose(m2.actuator_biasprm[:, :3], 0.0)


def test_model_export_cli_bad_skeleton(tmp_path, capsys):
    out = tmp_path / "h.xml"
    assert rfc_gym.cli.main(["model", "export", "--out", str(out), "--skeleton", "nonsense"]) == 2
    err = capsys.readouterr().err
    assert "nonsense" in err and "08" in err
    assert not out.exists()


def test_solver_choice_keeps_the_physics(humanoid08):
    """PGS (the default, for speed) and MuJoCo's Newton solve the same soft-contact problem: from
    a lying-on-the-floor state with several contacts, one 15-substep policy step ends in the same
    state up to the solvers' tolerance, and the contact forces agree."""
    import dataclasses

    from rfc_gym.config import DEFAULT_HUMANOID

    assert humanoid08.model.opt.solver == mujoco.mjtSolver.mjSOL_PGS
    newton = build_humanoid(
        humanoid08.skeleton,
        dataclasses.replace(DEFAULT_HUMANOID, solver="newton"),
    )
    assert newton.model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    states = []
    for m in (humanoid08.model, newton.model):
        d = mujoco.MjData(m)
        # Rest pose turned 90° about +y (lying on its back), dropped from 0.3 m: falls flat.
        d.qpos[2] = 0.3
        d.qpos[3:7] = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]
        mujoco.mj_forward(m, d)
        for _ in range(60):  # 2 s; zero targets hold the rest pose
            mujoco.mj_step(m, d, 15)
        states.append(d)
    pgs_d, newton_d = states
    assert pgs_d.ncon >= 4 and newton_d.ncon == pgs_d.ncon
    # 60 policy steps of chaotic contact dynamics drift apart a little; one step from the same
    # state must agree to the tolerance.
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    s = np.empty(mujoco.mj_stateSize(newton.model, spec))
    mujoco.mj_getState(newton.model, newton_d, s, spec)
    mujoco.mj_setState(humanoid08.model, pgs_d, s, spec)
    mujoco.mj_step(humanoid08.model, pgs_d, 15)
    mujoco.mj_step(newton.model, newton_d, 15)
    np.testing.assert_allclose(pgs_d.qpos, newton_d.qpos, atol=1e-5)  # 1 PGS iteration: 3e-4
    # Total normal contact force balances the weight on both (resting: within 5 %).
    weight = float(np.sum(humanoid08.model.body_mass)) * 9.81
    for m, d in ((humanoid08.model, pgs_d), (newton.model, newton_d)):
        f = np.zeros(6)
        normal = 0.0
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, f)
            normal += f[0]
        assert normal == pytest.approx(weight, rel=0.05)


def test_unknown_solver(acclaim):
    import dataclasses

    from rfc_gym.config import DEFAULT_HUMANOID

    with pytest.raises(ValueError, match="unknown solver 'foo'; choose one of pgs, newton, cg"):
        build_humanoid(acclaim.skeleton_08 and read_asf(acclaim.skeleton_08), dataclasses.replace(DEFAULT_HUMANOID, solver="foo"))
