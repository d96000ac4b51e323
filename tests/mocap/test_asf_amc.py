"""ASF / AMC parsers (rfc_gym.mocap.asf, rfc_gym.mocap.amc) on the real CMU files, and their errors
on malformed files (file and line number). Expected values come from the file text itself (an
independent minimal reader in conftest.py, and numbers copied by hand from 08.asf / 90_02.amc)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc_gym.mocap.amc import parse_amc, read_amc
from rfc_gym.mocap.asf import euler_matrix, parse_asf, read_asf
from rfc_gym.mocap.errors import MocapFormatError

pytestmark = pytest.mark.usefixtures("cmu_env")


# ------------------------------------------------------------------------------------ ASF


def test_asf_08_by_hand(acclaim):
    """Values copied by hand from /work/shared/cmu_mocap/subjects/08/08.asf."""
    sk = read_asf(acclaim.skeleton_08)
    assert sk.length_to_m == pytest.approx(0.0254 / 0.45)
    assert sk.root_order == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert sk.root_axis_order == "XYZ"
    fem = sk.bones["lfemur"]
    np.testing.assert_allclose(fem.direction, [0.34202, -0.939693, 0.0], atol=1e-6)
    assert fem.length == pytest.approx(6.79288)
    np.testing.assert_allclose(fem.axis, [0.0, 0.0, math.radians(20.0)])
    assert fem.dofs == ("rx", "ry", "rz")
    np.testing.assert_allclose(
        np.degrees(np.array(fem.limits, dtype=float)), [[-160, 20], [-70, 70], [-60, 70]]
    )
    assert fem.parent == "lhipjoint" and fem.children == ["ltibia"]
    assert sk.bones["lhipjoint"].dofs == ()
    assert sk.bones["ltibia"].dofs == ("rx",)
    assert set(sk.bones["root"].children) == {"lhipjoint", "rhipjoint", "lowerback"}
    assert set(sk.bones["thorax"].children) == {"lowerneck", "lclavicle", "rclavicle"}
    assert len(sk.bones) == 31  # root + 30 bones


def test_asf_all_bones_match_independent_reader(acclaim):
    for path in (acclaim.skeleton_08, acclaim.shared / "subjects/01/01.asf"):
        text = path.read_text()
        mini = acclaim.parse_asf(text)
        sk = read_asf(path)
        assert sk.length_to_m == pytest.approx(mini.to_m)
        assert set(sk.bones) == set(mini.bones) | {"root"}
        for name, mb in mini.bones.items():
            b = sk.bones[name]
            np.testing.assert_allclose(b.direction, mb.direction / np.linalg.norm(mb.direction), atol=1e-12)
            assert b.length == pytest.approx(mb.length)
            np.testing.assert_allclose(b.axis, np.radians(mb.axis_deg), atol=1e-12)
            assert b.axis_order == mb.axis_order
            assert list(b.dofs) == mb.dofs
            if mb.dofs:
                np.testing.assert_allclose(np.array(b.limits, dtype=float), np.radians(mb.limits_deg))
            assert b.parent == mb.parent
            # The bone's local frame C: Acclaim XYZ axis angles → Rz·Ry·Rx.
            np.testing.assert_allclose(b.axis_matrix, acclaim.euler_xyz(*np.radians(mb.axis_deg)), atol=1e-12)


def test_euler_matrix_orders(acclaim):
    a = np.radians([10.0, -25.0, 40.0])
    np.testing.assert_allclose(euler_matrix(a, "XYZ"), acclaim.euler_xyz(*a), atol=1e-12)
    # ZYX: z applied first → Rx · Ry · Rz.
    rx, ry, rz = (acclaim.euler_xyz(a[0], 0, 0), acclaim.euler_xyz(0, a[1], 0), acclaim.euler_xyz(0, 0, a[2]))
    np.testing.assert_allclose(euler_matrix(a[[2, 1, 0]], "ZYX"), rx @ ry @ rz, atol=1e-12)


# ------------------------------------------------------------------------------------ AMC


@pytest.mark.parametrize("clip", ["ballet1", "ballet2", "ballet3", "backflip", "cartwheel",
                                  "jump_kick", "side_flip", "handspring"])
def test_amc_frame_counts_and_values(acclaim, clip):
    from rfc_gym.mocap.clips import num_reference_frames

    path = acclaim.amc_path(acclaim.clip_ids[clip])
    text = path.read_text()
    # Independent count: every frame has exactly one 'root' line.
    n120 = sum(1 for line in text.splitlines() if line.split()[:1] == ["root"])
    numbers = [int(line) for line in text.splitlines() if line.strip().isdigit()]
    motion = read_amc(path, read_asf(acclaim.skeleton_08))
    assert motion.num_frames == n120 > 100
    assert list(motion.frame_numbers) == numbers == list(range(1, n120 + 1))
    assert motion.degrees
    assert num_reference_frames(n120) == (n120 - 1) // 4 + 1 == len(range(0, n120, 4))
    mini = acclaim.parse_amc(text)
    for fi in (0, n120 // 2, n120 - 1):
        for bone, vals in mini[fi].items():
            np.testing.assert_array_equal(motion.values[bone][fi], vals)


# Segment lengths (30 Hz frames) of the original RFC results.
SEGMENT_FRAMES = {"ballet1": 176, "ballet2": 298, "ballet3": 182, "backflip": 101, "cartwheel": 85,
                  "jump_kick": 109, "side_flip": 76, "handspring": 90}


def test_reference_frame_counts_are_the_original_segments(references):
    for clip, ref in references.items():
        assert ref.num_frames == SEGMENT_FRAMES[clip], clip
        assert ref.fps == 30


# ------------------------------------------------------------------------ malformed files

AMC_HEAD = 100  # the first 100 lines of 90_02.amc: 3 header lines, frames 1-3 and part of frame 4


def _amc_lines(acclaim) -> list[str]:
    return acclaim.amc_path("90_02").read_text().splitlines()[:AMC_HEAD]


def _with_line(lines: list[str], k: int, new: str) -> str:
    """The text with 1-based line ``k`` replaced."""
    out = list(lines)
    out[k - 1] = new
    return "\n".join(out) + "\n"


def _raises_at(fn, text: str, line: int, *words: str) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info:
        fn(text)
    err = info.value
    assert err.line == line, str(err)
    for w in words:
        assert w in str(err), str(err)
    return err


def test_amc_truncated_last_frame(acclaim, tmp_path):
    lines = _amc_lines(acclaim)
    assert lines[3] == "1" and lines[33] == "2" and lines[93] == "4"  # 30 lines per frame
    # 100 lines end inside frame 4 (number on line 94, bones on 95-100): the file is truncated.
    path = tmp_path / "90_02.amc"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MocapFormatError) as info:
        read_amc(path)
    assert info.value.line == AMC_HEAD
    assert info.value.path == str(path)
    assert str(path) in str(info.value) and "frame 4" in str(info.value) and "missing" in str(info.value)
    # Cut at a frame boundary instead, the file is fine: 3 frames.
    assert parse_amc("\n".join(lines[:93])).num_frames == 3


def test_amc_unknown_bone(acclaim):
    lines = _amc_lines(acclaim)
    k = 40  # frame 2 (line 34), sixth bone
    bone = lines[k - 1].split()[0]
    bad = _with_line(lines[:93], k, lines[k - 1].replace(bone, "lwing", 1))
    _raises_at(parse_amc, bad, k, "lwing")
    # With a skeleton, an unknown bone is caught in the first frame too, and the valid names listed.
    skel = read_asf(acclaim.skeleton_08)
    k = 8
    bad = _with_line(lines[:93], k, "lwing 1 2 3")
    _raises_at(lambda t: parse_amc(t, skeleton=skel), bad, k, "lwing", "lfemur")


def test_amc_wrong_number_of_values(acclaim):
    lines = _amc_lines(acclaim)
    skel = read_asf(acclaim.skeleton_08)
    k = 66  # frame 3, 'upperback' or similar: three values, drop one
    assert len(lines[k - 1].split()) == 4
    bad = _with_line(lines[:93], k, " ".join(lines[k - 1].split()[:3]))
    _raises_at(parse_amc, bad, k, "needs 3 values, got 2")
    # Against the skeleton, a wrong count in the first frame is caught as well.
    k = 5  # the root line: 6 values
    bad = _with_line(lines[:93], k, lines[k - 1] + " 0.5")
    _raises_at(lambda t: parse_amc(t, skeleton=skel), bad, k, "needs 6 values, got 7")


def test_amc_non_numeric(acclaim):
    lines = _amc_lines(acclaim)
    k = 50
    words = lines[k - 1].split()
    words[1] = "1.2.3"
    _raises_at(parse_amc, _with_line(lines[:93], k, " ".join(words)), k, "'1.2.3'")


def test_amc_empty_and_header_only(tmp_path):
    for text in ("", "\n\n", "#!OML:ASF x\n:FULLY-SPECIFIED\n:DEGREES\n"):
        path = tmp_path / "empty.amc"
        path.write_text(text)
        with pytest.raises(MocapFormatError) as info:
            read_amc(path)
        assert info.value.line == 0
        assert info.value.path == str(path)


def test_amc_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_amc(tmp_path / "nope.amc")


def _asf_lines(acclaim) -> list[str]:
    return acclaim.skeleton_08.read_text().splitlines()


def test_asf_empty(tmp_path):
    path = tmp_path / "x.asf"
    path.write_text("# only a comment\n")
    with pytest.raises(MocapFormatError) as info:
        read_asf(path)
    assert info.value.line == 0 and info.value.path == str(path)


def test_asf_missing_hierarchy(acclaim):
    lines = _asf_lines(acclaim)
    h = lines.index(":hierarchy")
    err = _raises_at(parse_asf, "\n".join(lines[:h]) + "\n", 0, "hierarchy")
    assert err.problem


def test_asf_unknown_dof(acclaim):
    lines = _asf_lines(acclaim)
    k = 31
    assert lines[k - 1].split() == ["dof", "rx", "ry", "rz"]
    _raises_at(parse_asf, _with_line(lines, k, "    dof rx ry rq"), k, "'rq'", "rx")


def test_asf_malformed_limits_single_line(acclaim):
    lines = _asf_lines(acclaim)
    k = 43  # ltibia: 'limits (-10.0 170.0)'
    assert lines[k - 1].split() == ["limits", "(-10.0", "170.0)"]
    _raises_at(parse_asf, _with_line(lines, k, "    limits (-10.0 170.0"), k, "limits")
    _raises_at(parse_asf, _with_line(lines, k, "    limits (-10.0 abc)"), k, "'abc'")
    # One pair for a bone with three dofs (lfemur, line 32), the other two lines removed.
    short = lines[:32] + lines[34:]
    _raises_at(parse_asf, "\n".join(short) + "\n", 32, "3 dofs but 1 limits")


def test_asf_malformed_limits_continuation_line(acclaim):
    lines = _asf_lines(acclaim)
    k = 33  # lfemur's second limits line '(-70.0 70.0)' of a three-line block (32-34)
    assert lines[k - 1].split() == ["(-70.0", "70.0)"]
    _raises_at(parse_asf, _with_line(lines, k, "           (-70.0 70.0"), k, "limits")


def test_asf_bad_number_and_missing_length(acclaim):
    lines = _asf_lines(acclaim)
    k = 29  # lfemur 'length 6.79288'
    assert lines[k - 1].split() == ["length", "6.79288"]
    _raises_at(parse_asf, _with_line(lines, k, "     length six"), k, "'six'")
    # A bone without a length: reported at its 'begin' line (25).
    _raises_at(parse_asf, "\n".join(lines[: k - 1] + lines[k:]) + "\n", 25, "length")
