"""Reference motions (rfc_gym.mocap.reference) against an independent Acclaim forward kinematics
(conftest.py), plus velocities, ground placement and the on-disk cache."""

from __future__ import annotations

import math
import shutil

import mujoco
import numpy as np
import pytest

from rfc_gym.mocap import reference as reference_mod
from rfc_gym.mocap.reference import PENETRATION_TOLERANCE, load_reference, reference_cache_dir

pytestmark = pytest.mark.usefixtures("cmu_env")

CLIPS = ("ballet1", "ballet2", "ballet3", "backflip", "cartwheel", "jump_kick", "side_flip", "handspring")
FK_ATOL_M = 1e-6  # the brief asks for 1 mm; both sides are exact, so hold them to a micrometre
N_SAMPLES = 5


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


#: Retargeting may move the pelvis horizontally (balance where the performer stood still).
MAX_ROOT_SHIFT_M = 0.2


@pytest.fixture(scope="module")
def raw_frames(acclaim):
    """Clip → its segment's AMC frames at 30 Hz (every 2nd of 60 fps, every 4th of 120 fps),
    read by the independent reader."""
    out = {}
    for c in CLIPS:
        fps, first, last = acclaim.segments[c]
        stride = fps // 30
        out[c] = acclaim.parse_amc(acclaim.amc_path(acclaim.clip_ids[c]).read_text())[first * stride : last * stride + 1 : stride]
    return out


def _vertical_offset(acclaim, mini_asf, ref, t: int, root_line: list[float]) -> np.ndarray:
    """qpos root position − raw root position (MuJoCo frame): a vertical placement and, where
    the retargeting balanced a still frame, a horizontal shift of at most MAX_ROOT_SHIFT_M."""
    rv = dict(zip(mini_asf.root_order, root_line))
    raw = acclaim.to_mujoco(np.array([rv["tx"], rv["ty"], rv["tz"]]) * mini_asf.to_m)
    off = ref.qpos[t, :3] - raw
    assert np.linalg.norm(off[:2]) <= MAX_ROOT_SHIFT_M, f"{ref.clip_name} frame {t}: root moved {off[:2]}"
    return off


def _check_pose(acclaim, mini_asf, hum, ref, t, root_line, angles, geoms: bool, data):
    start, end, w = acclaim.fk(mini_asf, root_line, angles)
    off = _vertical_offset(acclaim, mini_asf, ref, t, root_line)
    assert ref.body_names == hum.bodies
    for i, name in enumerate(hum.bodies):
        np.testing.assert_allclose(ref.body_pos[t, i], acclaim.to_mujoco(start[name]) + off, atol=FK_ATOL_M,
                                   err_msg=f"{ref.clip_name} frame {t} body {name}")
        np.testing.assert_allclose(_quat_to_mat(ref.body_quat[t, i]), acclaim.rot_to_mujoco(w[name]), atol=1e-8,
                                   err_msg=f"{ref.clip_name} frame {t} body {name} orientation")
    if geoms:
        # Capsules span their bones, welded bones (hip offsets, hands) included; the sole boxes
        # are checked by test_humanoid.
        data.qpos[:] = ref.qpos[t]
        mujoco.mj_kinematics(hum.model, data)
        for g in range(1, hum.model.ngeom):
            if hum.model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE or g in _shortened_shanks(hum):
                continue
            bone = mujoco.mj_id2name(hum.model, mujoco.mjtObj.mjOBJ_GEOM, g).removesuffix("_geom")
            mid = acclaim.to_mujoco((start[bone] + end[bone]) / 2) + off
            np.testing.assert_allclose(data.geom_xpos[g], mid, atol=FK_ATOL_M,
                                       err_msg=f"{ref.clip_name} frame {t} geom {bone}")


def _shortened_shanks(hum) -> set[int]:
    """The shank capsules, shortened at the ankle so they cannot reach below the sole."""
    return {mujoco.mj_name2id(hum.model, mujoco.mjtObj.mjOBJ_GEOM, f"{s}tibia_geom") for s in "lr"}


@pytest.mark.parametrize("clip", CLIPS)
def test_fk_with_repaired_angles(clip, references, raw_frames, humanoid08, mini_asf08, acclaim):
    """(a) Every body, orientation and capsule of 5 frames equals the Acclaim chain fed with the
    hinge angles as the reference's qpos holds them (qpos[7 + i] ↔ hinges[i].bone / .dof): checks
    axes, Euler order, offsets, the Y-up → Z-up map and the root quaternion."""
    ref = references[clip]
    frames = raw_frames[clip]
    assert len(frames) == ref.num_frames
    data = mujoco.MjData(humanoid08.model)
    for t in np.linspace(0, ref.num_frames - 1, N_SAMPLES).astype(int):
        angles: dict[str, dict[str, float]] = {}
        for i, h in enumerate(humanoid08.hinges):
            angles.setdefault(h.bone, {})[h.dof] = ref.qpos[t, 7 + i]
        _check_pose(acclaim, mini_asf08, humanoid08, ref, t, frames[t]["root"], angles, True, data)


#: Bones the retargeting re-solves in support frames (soles flat, balance), so their raw angles
#: are not the reference's there.
LEG_BONES = {f"{s}{b}" for s in "lr" for b in ("femur", "tibia", "foot")}


def _in_range_frames(frames, hum, mini_asf) -> list[int]:
    """30 Hz frames whose raw AMC hinge values (legs aside) all lie within the humanoid's joint
    ranges (so the reference did not have to repair any of them)."""
    ok = []
    for t, fr in enumerate(frames):
        good = True
        for h in hum.hinges:
            if h.bone in LEG_BONES:
                continue
            dofs = mini_asf.bones[h.bone].dofs
            v = math.radians(fr[h.bone][dofs.index(h.dof)]) if h.dof in dofs else 0.0
            good &= h.range[0] <= v <= h.range[1]
        if good:
            ok.append(t)
    return ok


@pytest.mark.parametrize("clip", CLIPS)
def test_fk_with_raw_angles(clip, references, raw_frames, humanoid08, mini_asf08, acclaim):
    """(b) Where no angle needed repair, bodies and orientations of the upper body equal the
    Acclaim chain fed with the raw AMC values of every bone that has a joint (welded bones have
    no joint, so their raw values cannot show and their capsules are not compared; legs are
    retargeted; frames near a repaired spike are skipped)."""
    ref = references[clip]
    frames = raw_frames[clip]
    stride = {120: 4, 60: 2}[acclaim.segments[clip][0]]
    first = acclaim.segments[clip][1]
    spiky = {t for s in ref.report["spikes"]["spikes"] for t in range(s["first"] // stride - first - 1, s["last"] // stride - first + 2)}
    ok = [t for t in _in_range_frames(frames, humanoid08, mini_asf08) if t not in spiky]
    if not ok:
        pytest.skip(f"{clip}: every frame has a raw angle outside the joint ranges")
    data = mujoco.MjData(humanoid08.model)
    actuated = {h.bone for h in humanoid08.hinges}
    for t in [ok[k] for k in np.linspace(0, len(ok) - 1, min(N_SAMPLES, len(ok))).astype(int)]:
        angles = {
            bone: {d: math.radians(v) for d, v in zip(mini_asf08.bones[bone].dofs, vals)}
            for bone, vals in frames[t].items() if bone in actuated and bone not in LEG_BONES
        }
        for i, h in enumerate(humanoid08.hinges):  # the legs as the reference holds them
            if h.bone in LEG_BONES:
                angles.setdefault(h.bone, {})[h.dof] = ref.qpos[t, 7 + i]
        _check_pose(acclaim, mini_asf08, humanoid08, ref, t, frames[t]["root"], angles, False, data)


def test_raw_angle_frames_exist(references, raw_frames, humanoid08, mini_asf08):
    """Check (b) must not be skipped for most clips (else it would check nothing)."""
    counts = {c: len(_in_range_frames(raw_frames[c], humanoid08, mini_asf08)) for c in CLIPS}
    assert sum(n > 0 for n in counts.values()) >= 6, counts


@pytest.mark.parametrize("clip", CLIPS)
def test_qvel_integrates_to_next_qpos(clip, references, humanoid08):
    ref = references[clip]
    m = humanoid08.model
    assert ref.qpos.shape == (ref.num_frames, m.nq) and ref.qvel.shape == (ref.num_frames, m.nv)
    assert ref.qpos.dtype == ref.qvel.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(ref.qpos[:, 3:7], axis=1), 1.0, atol=1e-12)
    for t in range(ref.num_frames - 1):
        q = ref.qpos[t].copy()
        mujoco.mj_integratePos(m, q, ref.qvel[t], 1.0 / 30.0)
        np.testing.assert_allclose(q, ref.qpos[t + 1], atol=1e-9, err_msg=f"{clip} frame {t}")
    np.testing.assert_array_equal(ref.qvel[-1], ref.qvel[-2])


def _floor_distances(m, d) -> np.ndarray:
    """Signed distance (m) of every humanoid geom from the ground plane, by MuJoCo's own
    collision code (independent of the package's lowest-point arithmetic)."""
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    return np.array([mujoco.mj_geomDistance(m, d, ground, g, 1.0, None) for g in range(m.ngeom) if m.geom_bodyid[g] > 0])


@pytest.mark.parametrize("clip", CLIPS)
def test_ground_placement(clip, references, humanoid08):
    ref = references[clip]
    m = humanoid08.model
    d = mujoco.MjData(m)
    soles = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}foot_sole") for s in "lr"]
    body_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0]
    lowest = np.empty(ref.num_frames)
    for t in range(ref.num_frames):
        d.qpos[:] = ref.qpos[t]
        mujoco.mj_forward(m, d)
        dist = _floor_distances(m, d)
        if t == 0:  # every clip starts standing: a sole on the floor
            sole = min(dist[body_geoms.index(g)] for g in soles)
            assert abs(sole) <= 0.01, f"{clip}: first-frame sole at {sole:.3f} m"
        lowest[t] = dist.min()
    assert lowest.min() >= -(PENETRATION_TOLERANCE + 0.01), f"{clip}: {lowest.min():.4f} m at {lowest.argmin()}"
    assert ref.min_root_height == pytest.approx(ref.qpos[:, 2].min())
    assert 0.0 < ref.min_root_height < 1.2


def test_features_match_fk(references, humanoid08):
    """ee_pos are the listed bodies' positions; com is the mass-weighted mean of body CoMs."""
    m = humanoid08.model
    d = mujoco.MjData(m)
    ref = references["cartwheel"]
    assert ref.ee_names == ["lfoot", "rfoot", "lwrist", "rwrist", "head"]
    idx = [ref.body_names.index(n) for n in ref.ee_names]
    np.testing.assert_array_equal(ref.ee_pos, ref.body_pos[:, idx])
    for t in (0, ref.num_frames // 2):
        d.qpos[:] = ref.qpos[t]
        mujoco.mj_kinematics(m, d)
        com = (m.body_mass[:, None] * d.xipos).sum(axis=0) / m.body_mass.sum()
        np.testing.assert_allclose(ref.com[t], com, atol=1e-9)


# ------------------------------------------------------------------------------------ cache


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert str(reference_cache_dir()).startswith(str(tmp_path))
    return reference_cache_dir()


def _count_computes(monkeypatch) -> list:
    calls = []
    real = reference_mod.compute_reference

    def spy(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(reference_mod, "compute_reference", spy)
    return calls


def test_cache_hit(fresh_cache, monkeypatch):
    calls = _count_computes(monkeypatch)
    first = load_reference("backflip", skeleton="08")
    assert len(calls) == 1
    files = list(fresh_cache.glob("*.npz"))
    assert len(files) == 1 and files[0].name.startswith("backflip-")
    second = load_reference("backflip", skeleton="08")
    assert len(calls) == 1  # served from the cache
    for k in ("qpos", "qvel", "body_pos", "body_quat", "ee_pos", "com"):
        np.testing.assert_array_equal(getattr(first, k), getattr(second, k))
    assert second.body_names == first.body_names and second.report == first.report
    uncached = load_reference("backflip", skeleton="08", use_cache=False)
    assert len(calls) == 2
    np.testing.assert_array_equal(uncached.qpos, first.qpos)


def test_cache_key_includes_file_content(fresh_cache, tmp_path, monkeypatch, acclaim):
    calls = _count_computes(monkeypatch)
    amc = tmp_path / "clip" / "88_01.amc"
    amc.parent.mkdir()
    shutil.copyfile(acclaim.amc_path("88_01"), amc)
    before = load_reference(amc, skeleton="08")
    lines = amc.read_text().splitlines()
    for k, line in enumerate(lines):
        if line.startswith("root "):  # tx + 10 file units in every frame: ASF x is MuJoCo y
            words = line.split()
            words[1] = repr(float(words[1]) + 10.0)
            lines[k] = " ".join(words)
    amc.write_text("\n".join(lines) + "\n")
    after = load_reference(amc, skeleton="08")
    assert len(calls) == 2 and len(list(fresh_cache.glob("*.npz"))) == 2
    # The whole clip moved sideways; nothing else changed (placement and retargeting are
    # translation invariant).
    np.testing.assert_allclose(after.qpos[:, 1] - before.qpos[:, 1], 10.0 * 0.0254 / 0.45, atol=1e-6)
    np.testing.assert_allclose(after.qpos[:, [0, *range(2, before.qpos.shape[1])]],
                               before.qpos[:, [0, *range(2, before.qpos.shape[1])]], atol=1e-6)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "wrong_arrays"])
def test_corrupted_cache_is_recomputed(fresh_cache, monkeypatch, damage):
    good = load_reference("handspring", skeleton="08")
    (path,) = fresh_cache.glob("*.npz")
    data = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:
        with open(path, "wb") as fh:
            np.savez(fh, qpos=np.zeros((3, 59)))  # a valid npz missing most arrays
    calls = _count_computes(monkeypatch)
    again = load_reference("handspring", skeleton="08")
    assert len(calls) == 1
    np.testing.assert_array_equal(again.qpos, good.qpos)
    # The damaged entry was replaced by a good one.
    with np.load(path) as z:
        np.testing.assert_array_equal(z["qpos"], good.qpos)
    load_reference("handspring", skeleton="08")
    assert len(calls) == 1
