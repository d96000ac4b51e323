"""Data roots, cache, downloader and the ``rfc-gym data`` commands. No network: urlopen is either
forbidden or replaced by a fake serving bytes of the CMU files in /work/shared."""

from __future__ import annotations

import hashlib
import io
import json
import re
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from conftest import SEGMENTS

import rfc_gym.cli
from rfc_gym.mocap.data import cache_root, data_roots, find_data_file, sha256_file
from rfc_gym.mocap.errors import DataNotFoundError

SHARED = Path("/work/shared/cmu_mocap")
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="CMU files of /work/shared not available")

# From /work/shared/cmu_mocap/README.md (checksums of the files as published).
SHA_90_02 = "e00037289d962eef38827096dec0a3f09c7c2602a1f6cba2dd7a519a3e97d832"
SHA_08_ASF = "b4e0a77603de53d276e0cc564810e83b43df2b79e2f6abac43195aad5b6d7c76"

CLIP_IDS = {"ballet1": "05_06", "ballet2": "05_07", "ballet3": "05_13", "backflip": "88_01",
            "cartwheel": "90_02", "jump_kick": "90_05", "side_flip": "90_08", "handspring": "90_11"}


@pytest.fixture(autouse=True)
def env(tmp_path, monkeypatch):
    """Isolated HOME / cache, no RFC_GYM_DATA_DIR, offline, network forbidden."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("RFC_GYM_DATA_DIR", raising=False)
    monkeypatch.setenv("RFC_GYM_OFFLINE", "1")
    monkeypatch.setenv("COLUMNS", "200")  # rich tables wide enough not to fold cells

    def no_network(*args, **kwargs):
        pytest.fail(f"test tried to use the network: {args!r}")

    monkeypatch.setattr(urllib.request, "urlopen", no_network)
    return tmp_path


class FakeResponse(io.BytesIO):
    def __init__(self, body: bytes, content_length: int | None = None, on_read=None):
        super().__init__(body)
        self.status = 200
        self.headers = {} if content_length is None else {"Content-Length": str(content_length)}
        self.on_read = on_read

    def read(self, size: int | None = -1) -> bytes:
        if self.on_read is not None:
            self.on_read()
        return super().read(size)


def serve(monkeypatch, files: dict[str, bytes], calls: list, content_length: dict[str, int] | None = None,
          on_read=None):
    """Replace urlopen by a server of ``files`` (URL -> bytes); unknown URLs answer HTTP 404."""
    monkeypatch.setenv("RFC_GYM_OFFLINE", "0")

    def fake_urlopen(url, timeout=None):
        calls.append((url, timeout))
        if url not in files:
            raise urllib.error.HTTPError(url, 404, "Not Found", {}, None)
        return FakeResponse(files[url], (content_length or {}).get(url), on_read)

    monkeypatch.setattr(urllib.request, "urlopen", fake_urlopen)


def files_under(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()] if root.exists() else []


def touch(root: Path, rel: str, text: str = "x") -> Path:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def count_frames_120hz(path: Path) -> int:
    """Independent frame count: an AMC frame starts with a line holding only its number."""
    return sum(1 for line in path.read_text().splitlines() if re.fullmatch(r"\s*\d+\s*", line))


# ---------------------------------------------------------------------------------- data roots


def test_cache_root_respects_xdg(env, monkeypatch):
    assert cache_root() == env / "xdg" / "rfc_gym" / "cmu_mocap"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_root() == env / "home" / ".cache" / "rfc_gym" / "cmu_mocap"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/dir")  # invalid per the XDG spec: ignored
    assert cache_root() == env / "home" / ".cache" / "rfc_gym" / "cmu_mocap"


def test_data_root_order(env, monkeypatch):
    a, b, explicit = env / "a", env / "b", env / "explicit"
    monkeypatch.setenv("RFC_GYM_DATA_DIR", f"{a}:{b}:")
    cache = env / "xdg" / "rfc_gym" / "cmu_mocap"
    assert data_roots() == [a, b, cache]
    assert data_roots(explicit) == [explicit, a, b, cache]
    assert data_roots(str(a)) == [a, b, cache]  # duplicates dropped, first kept


def test_find_data_file_precedence(env, monkeypatch):
    rel = "subjects/90/90_02.amc"
    explicit, envdir, cache = env / "explicit", env / "envdir", env / "xdg" / "rfc_gym" / "cmu_mocap"
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(envdir))
    in_cache = touch(cache, rel)
    assert find_data_file(rel) == in_cache
    in_env = touch(envdir, rel)
    assert find_data_file(rel) == in_env
    assert find_data_file(rel, data_dir=explicit) == in_env  # explicit root lacks it
    in_explicit = touch(explicit, rel)
    assert find_data_file(rel, data_dir=explicit) == in_explicit


def test_offline_error_names_file_and_every_place(env, monkeypatch):
    rel = "subjects/90/90_08.amc"
    monkeypatch.setenv("RFC_GYM_DATA_DIR", f"{env / 'd1'}:{env / 'd2'}")
    with pytest.raises(DataNotFoundError) as exc:
        find_data_file(rel, data_dir=env / "mine")
    msg = str(exc.value)
    for root in (env / "mine", env / "d1", env / "d2", env / "xdg" / "rfc_gym" / "cmu_mocap"):
        assert str(root / rel) in msg
    assert "RFC_GYM_OFFLINE" in msg and "RFC_GYM_DATA_DIR" in msg and "data_dir=" in msg
    assert "rfc-gym data fetch 90_08" in msg
    assert isinstance(exc.value, FileNotFoundError)


def test_download_false_is_not_attempted_even_online(env, monkeypatch):
    calls: list = []
    serve(monkeypatch, {}, calls)
    with pytest.raises(DataNotFoundError, match="download=False"):
        find_data_file("subjects/08/08.asf", download=False)
    assert calls == []


@pytest.mark.parametrize("rel", ["/etc/passwd", "../x.amc", "subjects/../../x.amc", ""])
def test_relpath_must_stay_inside_a_root(rel):
    with pytest.raises(ValueError):
        find_data_file(rel)


def test_sha256_file(env):
    p = env / "blob"
    p.write_bytes(b"rfc" * 1000)
    assert sha256_file(p) == hashlib.sha256(b"rfc" * 1000).hexdigest()


@needs_shared
def test_sha256_of_shared_skeleton_matches_published():
    assert sha256_file(SHARED / "subjects/08/08.asf") == SHA_08_ASF


# ------------------------------------------------------------------------------------ download


@needs_shared
def test_simulated_download_lands_atomically_in_cache(env, monkeypatch):
    rel = "subjects/90/90_02.amc"
    url = "http://mocap.cs.cmu.edu/subjects/90/90_02.amc"
    body = (SHARED / rel).read_bytes()
    dest = env / "xdg" / "rfc_gym" / "cmu_mocap" / rel
    calls: list = []
    reads: list = []

    def during_transfer() -> None:
        # While bytes are still arriving the final name must not exist yet.
        reads.append(dest.exists())

    serve(monkeypatch, {url: body}, calls, content_length={url: len(body)}, on_read=during_transfer)
    got = find_data_file(rel)
    assert got == dest
    assert calls == [(url, 30.0)]
    assert hashlib.sha256(got.read_bytes()).hexdigest() == SHA_90_02
    assert reads and not any(reads)
    assert files_under(env / "xdg") == [dest]  # no temporary file left behind
    # Second look-up is served from the cache, no network.
    assert find_data_file(rel) == dest and len(calls) == 1


@needs_shared
@pytest.mark.parametrize(
    "corrupt",
    ["truncated", "short_body", "html", "binary_garbage", "empty"],
)
def test_corrupt_download_leaves_nothing(env, monkeypatch, corrupt):
    rel = "subjects/90/90_02.amc"
    url = "http://mocap.cs.cmu.edu/" + rel
    good = (SHARED / rel).read_bytes()
    # Cut in the middle of a frame (not at a line boundary of a whole frame).
    cut = good.index(b"\nrfemur", len(good) // 2) + 5
    bodies = {
        "truncated": (good[:cut], None),
        # Cut at a frame boundary, so it parses: only the announced length gives it away.
        "short_body": (good[: good.index(b"\n391\n") + 1], len(good)),
        "html": (b"<html><body>404 Not Found</body></html>\n", None),
        "binary_garbage": (bytes(range(256)) * 40, None),
        "empty": (b"", None),
    }
    body, length = bodies[corrupt]
    serve(monkeypatch, {url: body}, [], content_length={url: length} if length else None)
    with pytest.raises(DataNotFoundError) as exc:
        find_data_file(rel)
    msg = str(exc.value)
    assert "Download failed" in msg and url in msg
    assert files_under(env / "xdg") == []


@needs_shared
def test_corrupt_skeleton_download_rejected(env, monkeypatch):
    rel = "subjects/08/08.asf"
    url = "http://mocap.cs.cmu.edu/" + rel
    good = (SHARED / rel).read_bytes()
    serve(monkeypatch, {url: good[: len(good) // 3]}, [])
    with pytest.raises(DataNotFoundError, match="not a valid .asf"):
        find_data_file(rel)
    assert files_under(env / "xdg") == []


def test_http_error_reported(env, monkeypatch):
    serve(monkeypatch, {}, [])
    with pytest.raises(DataNotFoundError, match="404"):
        find_data_file("subjects/124/124_03.amc")
    assert files_under(env / "xdg") == []


# ------------------------------------------------------------------------------------- the CLI


def run_cli(monkeypatch, argv: list[str]) -> int:
    # Only the data group: these tests must not depend on other command modules importing.
    monkeypatch.setattr(rfc_gym.cli, "_COMMAND_MODULES", ["rfc_gym.cli.data_cmd"])
    return rfc_gym.cli.main(argv)


@needs_shared
def test_data_list_json_reports_all_clips_with_independent_frame_counts(monkeypatch, capsys):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    assert run_cli(monkeypatch, ["data", "list", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {r["name"]: r for r in report["clips"]}
    assert set(rows) == set(CLIP_IDS)
    for name, cmu_id in CLIP_IDS.items():
        r = rows[name]
        amc = SHARED / "subjects" / cmu_id[:2] / f"{cmu_id}.amc"
        n_amc = count_frames_120hz(amc)
        fps, first, last = SEGMENTS[name]
        assert r["cmu_id"] == cmu_id and r["present"] and r["path"] == str(amc)
        assert r["root"] == str(SHARED)
        assert (r["capture_fps"], r["segment"]) == (fps, [first, last])
        assert r["amc_frames"] == n_amc
        assert r["file_frames_30hz"] == len(range(0, n_amc, fps // 30))
        assert r["frames_30hz"] == last - first + 1
        assert r["duration_s"] == pytest.approx((last - first) / 30, abs=1e-3)
    # Hand value for the cartwheel file: 23433 lines = 3 header + 781 frames x 30 lines.
    assert rows["cartwheel"]["amc_frames"] == 781 and rows["cartwheel"]["file_frames_30hz"] == 196
    assert rows["cartwheel"]["frames_30hz"] == 85
    skel = {s["subject"]: s for s in report["skeletons"]}
    assert skel["08"]["present"] and skel["08"]["default"] and skel["01"]["present"]
    assert not skel["90"]["present"] and not skel["05"]["present"] and not skel["88"]["present"]


@needs_shared
def test_data_list_table(monkeypatch, capsys):
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    assert run_cli(monkeypatch, ["data", "list"]) == 0
    out = capsys.readouterr().out
    for name, cmu_id in CLIP_IDS.items():
        line = next(row for row in out.splitlines() if f" {name} " in row)
        assert cmu_id in line and " yes " in line
    assert f"found in {SHARED}" in out
    assert re.search(r"cartwheel\s+90_02\s+120\s+66–150\s+85\s+2\.80\s+world", out)
    assert re.search(r"backflip\s+88_01\s+60\s+0–100\s+101\s+3\.33\s+world", out)


def test_data_list_nothing_present(monkeypatch, capsys):
    assert run_cli(monkeypatch, ["data", "list", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert not any(r["present"] for r in report["clips"])
    assert all(r["frames_30hz"] is None for r in report["clips"])


@needs_shared
def test_data_fetch_downloads_missing_and_skips_present(env, monkeypatch, capsys):
    base = "http://mocap.cs.cmu.edu/"
    amc = (SHARED / "subjects/90/90_02.amc").read_bytes()
    asf = (SHARED / "subjects/08/08.asf").read_bytes()
    files = {base + "subjects/90/90_02.amc": amc, base + "subjects/90/90.asf": asf,
             base + "subjects/08/08.asf": asf}
    calls: list = []
    serve(monkeypatch, files, calls)
    dest = env / "dest"
    assert run_cli(monkeypatch, ["data", "fetch", "cartwheel", "--data-dir", str(dest)]) == 0
    assert sorted(u for u, _ in calls) == sorted(files)
    assert (dest / "subjects/90/90_02.amc").read_bytes() == amc
    assert (dest / "subjects/90/90.asf").read_bytes() == asf
    assert (dest / "subjects/08/08.asf").read_bytes() == asf
    assert len(files_under(dest)) == 3
    assert capsys.readouterr().out.count("fetched") == 3

    assert run_cli(monkeypatch, ["data", "fetch", "90_02", "--data-dir", str(dest)]) == 0
    assert len(calls) == 3  # nothing downloaded again
    assert capsys.readouterr().out.count("present") == 3


def test_data_fetch_failure_exit_code_and_message(env, monkeypatch, capsys):
    serve(monkeypatch, {}, [])
    assert run_cli(monkeypatch, ["data", "fetch", "124_03", "--skeleton", "01"]) == 1
    err = capsys.readouterr().err
    assert "subjects/124/124_03.amc" in err and "404" in err and "could not be fetched" in err
    assert files_under(env / "xdg") == []


def test_data_fetch_offline_refuses(env, monkeypatch, capsys):
    assert run_cli(monkeypatch, ["data", "fetch", "handspring"]) == 1
    assert "RFC_GYM_OFFLINE" in capsys.readouterr().err


def test_data_fetch_bad_arguments(monkeypatch, capsys):
    assert run_cli(monkeypatch, ["data", "fetch"]) == 1
    assert run_cli(monkeypatch, ["data", "fetch", "moonwalk"]) == 1
    assert "cartwheel" in capsys.readouterr().err
    assert run_cli(monkeypatch, ["data", "fetch", "--skeleton", "8"]) == 1
