"""Clip registry and clip / skeleton resolution (rfc_gym.mocap.clips). No network."""

from __future__ import annotations

import shutil
import urllib.request
from pathlib import Path

import pytest

from rfc_gym.mocap import clips
from rfc_gym.mocap.clips import CLIPS, DEFAULT_SKELETON, num_reference_frames, resolve_clip, resolve_skeleton
from rfc_gym.mocap.errors import DataNotFoundError
from conftest import SEGMENTS

SHARED = Path("/work/shared/cmu_mocap")
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="CMU files of /work/shared not available")

# Written out by hand from the project brief, not derived from the registry.
EXPECTED = {
    "ballet1": ("05_06", "local"),
    "ballet2": ("05_07", "local"),
    "ballet3": ("05_13", "local"),
    "backflip": ("88_01", "world"),
    "cartwheel": ("90_02", "world"),
    "jump_kick": ("90_05", "world"),
    "side_flip": ("90_08", "world"),
    "handspring": ("90_11", "world"),
}
EXPECTED_SEGMENT = SEGMENTS
EXPECTED_SUBJECT = {"05_06": "05", "05_07": "05", "05_13": "05", "88_01": "88",
                    "90_02": "90", "90_05": "90", "90_08": "90", "90_11": "90"}


@pytest.fixture(autouse=True)
def _isolated(tmp_path, monkeypatch):
    """No data roots but an empty cache, downloads off, and any network use fails the test."""
    monkeypatch.delenv("RFC_GYM_DATA_DIR", raising=False)
    monkeypatch.setenv("RFC_GYM_OFFLINE", "1")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))

    def no_network(*args, **kwargs):
        pytest.fail(f"test tried to use the network: {args!r}")

    monkeypatch.setattr(urllib.request, "urlopen", no_network)


def test_registry_matches_the_paper_clips():
    assert {n: (c.cmu_id, c.reward_kind) for n, c in CLIPS.items()} == EXPECTED
    for name, info in CLIPS.items():
        assert info.name == name
        assert info.subject == EXPECTED_SUBJECT[info.cmu_id]
        assert info.amc_relpath == f"subjects/{info.subject}/{info.cmu_id}.amc"
    assert DEFAULT_SKELETON == "08"


@pytest.mark.parametrize("name", list(EXPECTED))
def test_name_and_id_round_trip(name):
    cmu_id, kind = EXPECTED[name]
    by_name = resolve_clip(name)
    by_id = resolve_clip(cmu_id)
    fps, first, last = EXPECTED_SEGMENT[name]
    # The name is the original segment; the id the whole file, both at the motion's capture rate.
    assert (by_name.frames, by_name.capture_fps) == ((first, last), fps)
    assert (by_id.frames, by_id.capture_fps, by_id.name) == (None, fps, cmu_id)
    assert resolve_clip(f"{cmu_id}[{first}:{last + 1}]").frames == by_name.frames
    assert (by_name.name, by_name.cmu_id, by_name.reward_kind) == (name, cmu_id, kind)
    assert by_id.reward_kind == kind
    assert by_name.subject == EXPECTED_SUBJECT[cmu_id]
    assert by_name.amc_relpath == f"subjects/{cmu_id[:2]}/{cmu_id}.amc"
    assert by_name.amc_path is None  # no data root holds it in this isolated environment


def test_registry_records_capture_rate_and_segment():
    for name, (fps, first, last) in EXPECTED_SEGMENT.items():
        info = CLIPS[name]
        assert (info.capture_fps, info.segment, info.num_frames) == (fps, (first, last), last - first + 1)


def test_segment_forms():
    assert resolve_clip("90_02[66:151]").frames == (66, 150)
    assert resolve_clip("90_02", frames=(66, 150)).frames == (66, 150)
    assert resolve_clip("cartwheel[:]").frames is None  # the whole file
    assert resolve_clip("90_02[:100]").frames == (0, 99)
    assert resolve_clip("90_02[100:]").frames == (100, None)
    assert resolve_clip("124_03", capture_fps=60).capture_fps == 60
    for bad, match in [("90_02[5:6]", "fewer than 2"), ("90_02[a:b]", "slice notation"),
                       ("90_02[-3:9]", "slice notation")]:
        with pytest.raises(ValueError, match=match):
            resolve_clip(bad)
    with pytest.raises(ValueError, match="multiple of the reference rate"):
        resolve_clip("124_03", capture_fps=50)
    with pytest.raises(ValueError, match="last .* greater than first"):
        resolve_clip("90_02", frames=(10, 10))
    with pytest.raises(ValueError, match="non-negative integers"):
        resolve_clip("90_02", frames=(-1, 10))


@pytest.mark.parametrize("typo, meant", [("cartweel", "cartwheel"), ("jumpkick", "jump_kick"),
                                          ("ballet", "ballet1"), ("handsprng", "handspring")])
def test_unknown_clip_suggests_the_nearest_names(typo, meant):
    with pytest.raises(ValueError, match=f"did you mean.*'{meant}'") as err:
        resolve_clip(typo)
    assert "Known clips: ballet1" in str(err.value)


def test_name_spelling_variants():
    assert resolve_clip("Jump-Kick").name == "jump_kick"
    assert resolve_clip("  CARTWHEEL ").cmu_id == "90_02"


def test_unregistered_cmu_ids():
    three = resolve_clip("124_03")
    assert (three.name, three.cmu_id, three.subject) == ("124_03", "124_03", "124")
    assert three.amc_relpath == "subjects/124/124_03.amc"
    assert three.reward_kind == "local"
    two = resolve_clip("01_01")
    assert (two.subject, two.amc_relpath) == ("01", "subjects/01/01_01.amc")


@pytest.mark.parametrize("bad", ["5_6", "005_06", "90_2", "90-02", "moonwalk", "", "90_02.bvh"])
def test_unknown_spec_lists_known_clips(bad):
    with pytest.raises(ValueError) as exc:
        resolve_clip(bad)
    msg = str(exc.value)
    for name in EXPECTED:
        assert name in msg
    assert "124_03" in msg and ".amc" in msg  # explains the accepted forms


def test_loose_id_suggests_padded_form():
    with pytest.raises(ValueError, match="05_06"):
        resolve_clip("5_6")


def test_missing_amc_path_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.amc"):
        resolve_clip(tmp_path / "nope.amc")


def test_existing_non_amc_file_is_rejected(tmp_path):
    other = tmp_path / "motion.bvh"
    other.write_text("HIERARCHY\n")
    with pytest.raises(ValueError, match="not an .amc"):
        resolve_clip(other)


def test_explicit_path_with_custom_name(tmp_path):
    f = tmp_path / "my_dance.amc"
    f.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    src = resolve_clip(str(f))
    assert src.name == "my_dance"
    assert src.cmu_id is None and src.subject is None and src.amc_relpath is None
    assert src.amc_path == f.resolve()
    assert src.reward_kind == "local"
    assert src.find_amc() == f.resolve()


@needs_shared
def test_explicit_path_to_cmu_file_keeps_registry_identity():
    src = resolve_clip(SHARED / "subjects/90/90_02.amc")
    assert (src.name, src.cmu_id, src.subject, src.reward_kind) == ("90_02", "90_02", "90", "world")
    assert (src.frames, src.capture_fps) == (None, 120)
    assert resolve_clip(SHARED / "subjects/88/88_01.amc").capture_fps == 60
    assert src.amc_path == (SHARED / "subjects/90/90_02.amc").resolve()


@needs_shared
def test_amc_path_found_in_data_roots(monkeypatch):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    assert resolve_clip("backflip").amc_path == SHARED / "subjects/88/88_01.amc"
    assert resolve_clip("124_03").amc_path is None


def test_find_amc_offline_raises_data_not_found():
    with pytest.raises(DataNotFoundError, match="subjects/90/90_11.amc"):
        resolve_clip("handspring").find_amc()


def test_resolve_clip_passes_a_clip_source_through():
    src = resolve_clip("ballet2")
    assert resolve_clip(src) is src


def test_num_reference_frames_keeps_every_fourth_frame():
    # Frames 0, 4, ..., kept: hand counts.
    assert [num_reference_frames(n) for n in (0, 1, 4, 5, 8, 9, 781)] == [0, 1, 1, 2, 2, 3, 196]


# ------------------------------------------------------------------------------ resolve_skeleton


@needs_shared
def test_skeleton_by_subject_id_and_path(monkeypatch):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    assert resolve_skeleton("01") == SHARED / "subjects/01/01.asf"
    assert resolve_skeleton(8) == SHARED / "subjects/08/08.asf"
    direct = SHARED / "subjects/01/01.asf"
    assert resolve_skeleton(str(direct)) == direct.resolve()


@needs_shared
def test_skeleton_default_when_clip_subject_absent(monkeypatch):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))  # holds 01.asf and 08.asf, not 90.asf
    assert resolve_skeleton(None, clip="cartwheel") == SHARED / "subjects/08/08.asf"
    assert resolve_skeleton() == SHARED / "subjects/08/08.asf"


@needs_shared
def test_skeleton_prefers_clip_subject_when_present(tmp_path, monkeypatch):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    own = tmp_path / "extra" / "subjects/90/90.asf"
    own.parent.mkdir(parents=True)
    shutil.copyfile(SHARED / "subjects/08/08.asf", own)
    assert resolve_skeleton(None, clip="side_flip", data_dir=tmp_path / "extra") == own
    # Subject 88 has no skeleton there: default.
    assert resolve_skeleton(None, clip="backflip", data_dir=tmp_path / "extra") == SHARED / "subjects/08/08.asf"


def test_skeleton_sibling_of_explicit_amc(tmp_path):
    amc = tmp_path / "90_05.amc"
    amc.write_text("1\nroot 0 0 0 0 0 0\n")
    asf = tmp_path / "90.asf"
    asf.write_text("# placeholder\n")
    assert resolve_skeleton(None, clip=amc) == asf


def test_skeleton_offline_missing_names_default_file():
    with pytest.raises(DataNotFoundError, match="subjects/08/08.asf"):
        resolve_skeleton(None, clip="cartwheel")


@pytest.mark.parametrize("bad", ["8", "008", "skel.txt", "cartwheel"])
def test_bad_skeleton_spec(bad):
    with pytest.raises(ValueError, match="subject id"):
        resolve_skeleton(bad)


def test_missing_asf_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="gone.asf"):
        resolve_skeleton(tmp_path / "gone.asf")


def test_is_cmu_id_forms():
    assert clips.is_cmu_id("05_06") and clips.is_cmu_id("124_03")
    assert not clips.is_cmu_id("5_06") and not clips.is_cmu_id("012_03") and not clips.is_cmu_id("05_6")
