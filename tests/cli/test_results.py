"""``rfc-gym results``: rows worked out by hand from a made-up manifest, and the README's table is
the command's output on the shipped models."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rfc_gym.cli import main
from rfc_gym.cli.results_cmd import BEGIN, END, results_table, table_row

REPO = Path(__file__).resolve().parents[2]


def manifest(env_id="RFCHumanoid-Implicit-v0", clip="side_flip", completed=1.0, success=1.0, **first):
    frame0 = {"mpjpe_root_relative_mm": 41.26, "mpjpe_global_mm": 99.94, "residual_force_total_n": 7.05,
              "residual_torque_mean_nm": 30.0, "completed_rate": completed, "success_rate": success, "num_frames": 40.0}
    return {"env_id": env_id, "clip": clip, "num_timesteps": 3_250_000,
            "eval": {"results": {"frame0": {"aggregate": frame0}}},
            "evaluation": {"first_crossed": {k: {"samples": s, "wall_s": w} for k, (s, w) in first.items()}}}


def test_a_row_by_hand():
    row = table_row("side_flip-implicit", manifest(completes=(500_000, 300.0), must=(2_750_000, 1800.0)))
    # 24.1 N·m × 578 / 304 = 45.8 -> 46
    assert row == ("| side_flip-implicit | 41.3 | 99.9 | 7.0 | 30.0 | yes | 3.25 M | 0.50 M, 5 min | 2.75 M, 30 min "
                   "| 70 | 108 | 16.6 | 46 (24.1) |")


def test_rows_without_residual_without_crossings_and_for_other_clips():
    fall = table_row("x", manifest(env_id="RFCHumanoid-NoResidual-v0", completed=0.0, success=0.0))
    assert "| — | — | falls at frame 40 | 3.25 M | — | — |" in fall
    other = table_row("y", manifest(clip="124_03"))
    assert other.endswith("| — | — | — | — |")
    # A ballet is scored in the heading frame: success is no target of it (nor of a clip outside
    # the eight, whose row says plainly "no").
    ballet = table_row("z", manifest(clip="ballet2", success=0.0))
    assert "| 30.0 | no (not asked) | 3.25 M |" in ballet and "| 120 | 675 | 15.6 | 40 (20.9) |" in ballet
    assert "| 30.0 | no | 3.25 M |" in table_row("w", manifest(clip="124_03", success=0.0))


def test_bad_folders_are_named(tmp_path: Path):
    with pytest.raises(ValueError, match="no shipped models"):
        results_table(tmp_path)
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "manifest.json").write_text(json.dumps({"clip": "cartwheel"}))
    with pytest.raises(ValueError, match=r"m/manifest.json has no usable evaluation report"):
        results_table(tmp_path)


def test_the_readme_table_is_the_command_s_output(capsys):
    assert main(["results", "--models", str(REPO / "models")]) == 0
    printed = capsys.readouterr().out.strip()
    readme = (REPO / "README.md").read_text()
    table = readme[readme.index(BEGIN) + len(BEGIN):readme.index(END)].strip()
    assert table == printed, "README.md's results table is stale: paste `rfc-gym results` between its markers"


def test_the_original_s_clips_without_a_model_get_their_own_row(tmp_path: Path):
    for name, env_id, clip in (("a", "RFCHumanoid-Implicit-v0", "side_flip"), ("b", "RFCHumanoid-NoResidual-v0", "ballet1")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps(manifest(env_id=env_id, clip=clip)))
    rows = results_table(tmp_path).splitlines()[2:]
    missing = [r.split(" | ")[0].lstrip("| ") for r in rows if "no model yet" in r]
    # Every clip of the original's eight but the side flip (a no-residual baseline is no model of it).
    assert missing == [f"{c}: no model yet" for c in ("ballet1", "ballet2", "ballet3", "backflip", "cartwheel",
                                                      "jump_kick", "handspring")]
    assert rows[-1] == "| handspring: no model yet | — | — | — | — | — | — | — | — | 50 | 90 | 23.2 | 46 (24.0) |"
