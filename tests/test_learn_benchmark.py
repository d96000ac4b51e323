"""``benchmarks/learn.py``: the learning-curve figure from a synthetic evaluations log (no training),
the table's aggregation by hand, the spec's errors, and one tiny end-to-end ablation (two
variants × 32 samples)."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("matplotlib")

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def learn():
    spec = importlib.util.spec_from_file_location("bench_learn", REPO / "benchmarks" / "learn.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


def record(samples: int, wall_s: float, rr: float, completion: float, completed: bool, length: float | None) -> dict:
    return {
        "samples": samples, "wall_s": wall_s, "iteration": samples // 1000, "train_episode_length": length,
        "frame0": {"mpjpe_root_relative_mm": rr, "completion": completion, "completed": completed,
                   "residual_force_mean_n": rr / 10.0},
        "targets_met": {"completes": completed},
    }


SYNTHETIC = {
    "paper": [
        [record(0, 2.0, 300.0, 0.1, False, None), record(50_000, 40.0, 250.0, 0.3, False, 20.0),
         record(100_000, 80.0, 120.0, 1.0, True, 45.0)],
        [record(0, 2.5, 310.0, 0.1, False, None), record(50_000, 41.0, 260.0, 0.2, False, 19.0)],
    ],
    "fast": [[record(0, 1.0, 290.0, 0.1, False, None), record(4096, 5.0, 100.0, 1.0, True, 60.0)]],
}


def test_figure_from_a_synthetic_log(learn, tmp_path: Path):
    path = tmp_path / "curve.png"
    fig = learn.plot_curves(SYNTHETIC, path, "synthetic", target_mm=60.0)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    axes = fig.axes
    assert len(axes) == 8  # 4 quantities x (samples, wall-clock)
    labels = [ax.get_ylabel() for ax in axes[:4]]
    assert labels == ["frame-0 MPJPE root-relative (mm)", "frame-0 completion", "frame-0 mean residual |F| (N)",
                      "training episode length (steps)"]
    assert [ax.get_xlabel() for ax in (axes[0], axes[4])] == ["samples (millions)", "training wall-clock (min)"]
    # Top-left: MPJPE against samples; one line per seed, plus a marker line where it completed.
    lines = [ln for ln in axes[0].get_lines() if ln.get_linestyle() == "-"]
    assert len(lines) == 3
    assert list(lines[0].get_xdata()) == pytest.approx([0.0, 0.05, 0.1])
    assert list(lines[0].get_ydata()) == pytest.approx([300.0, 250.0, 120.0])
    markers = [ln for ln in axes[0].get_lines() if ln.get_marker() == "o"]
    assert [list(m.get_ydata()) for m in markers] == [[120.0], [100.0]]  # the completed evaluations
    # Bottom-middle: completion against wall-clock minutes.
    fast = [ln for ln in axes[5].get_lines() if ln.get_linestyle() == "-"][2]
    assert list(fast.get_xdata()) == pytest.approx([1.0 / 60, 5.0 / 60])
    assert list(fast.get_ydata()) == pytest.approx([0.1, 1.0])
    # Top, third: the residual force against samples.
    residual = [ln for ln in axes[2].get_lines() if ln.get_linestyle() == "-"][0]
    assert list(residual.get_ydata()) == pytest.approx([30.0, 25.0, 12.0])
    # Episode length: no finished training episode before the first update is a gap (NaN).
    first = [ln for ln in axes[3].get_lines() if ln.get_linestyle() == "-"][0]
    assert math.isnan(first.get_ydata()[0]) and list(first.get_ydata()[1:]) == [20.0, 45.0]
    legend = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert legend == ["paper", "fast", "target"]
    (target,) = [ln for ln in axes[0].get_lines() if ln.get_linestyle() == "--"]
    assert list(target.get_ydata()) == [60.0, 60.0]


def test_table_row_by_hand(learn):
    variant = learn.Variant("res1000", "RFCHumanoid-Implicit-v0", {"residual_scale": 1000})
    def report(completed_rate, completion, rr, g, force, random_completion):
        agg = dict(completed_rate=completed_rate, completion=completion, mpjpe_root_relative_mm=rr,
                   mpjpe_global_mm=g, residual_force_mean_n=force)
        return {"results": {"frame0": {"aggregate": agg}, "random": {"aggregate": {"completion": random_completion}}}}
    reports = [report(1.0, 1.0, 50.0, 200.0, 10.0, 0.9), report(0.0, 0.5, 70.0, 300.0, 20.0, 0.7)]
    summaries = [
        {"first_crossed": {"completes": {"samples": 1_000_000, "wall_s": 600.0}, "root_relative": None, "all": None}},
        {"first_crossed": {"completes": {"samples": 3_000_000, "wall_s": 1800.0}, "root_relative": None, "all": None}},
    ]
    records = [[{"train_episode_length": 40.0}], [{"train_episode_length": 60.0}]]
    manifests = [{"train_wall_s": 3000.0}, {"train_wall_s": 3600.0}]
    row = learn.table_row(variant, reports, summaries, records, manifests)
    assert row == [
        "res1000", "Implicit", "residual_scale=1000", "1/2", "0.75", "60", "250", "15", "0.8", "50",
        "2.00 M, 20 min (2/2)", "– (0/2)", "– (0/2)", "55",
    ]
    text = learn.markdown_table([row], "t")
    assert text.splitlines()[2].count("|") == len(learn.TABLE_COLUMNS) + 1


@pytest.mark.parametrize(
    "data, match",
    [
        ({"variants": []}, "non-empty"),
        ({"variants": [{"name": "a"}]}, "needs 'name' and 'env'"),
        ({"variants": [{"name": "a", "env": "Humanoid-v5"}]}, "not one of"),
        ({"variants": [{"name": "a b", "env": "RFCHumanoid-Implicit-v0"}]}, "folder name"),
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0", "lr": 1}]}, "unknown keys"),
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0"}] * 2}, "repeat"),
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0"}], "seeds": 3}, "list of integers"),
    ],
)
def test_bad_specs_are_refused(learn, data, match):
    with pytest.raises(ValueError, match=match):
        learn.parse_spec(data, "spec.yml")


def test_tiny_ablation_end_to_end(learn, tmp_path: Path, cmu_env, capsys):
    spec = {
        "clip": "cartwheel", "timesteps": 32, "seeds": [0],
        "variants": [
            {"name": "paper", "env": "RFCHumanoid-Implicit-v0"},
            {"name": "scale432", "env": "RFCHumanoid-Implicit-v0", "env_kwargs": {"residual_scale": 432.0},
             "recipe": {"learning_rate": 1.0e-4}},
        ],
    }
    spec_path = tmp_path / "ablation.yml"
    spec_path.write_text(yaml.safe_dump(spec))
    out, figure = tmp_path / "runs", tmp_path / "curve.png"
    argv = ["--ablation", str(spec_path), "--out", str(out), "--n-envs", "2", "--n-steps", "16", "--batch-size", "32",
            "--episodes", "1", "--eval-every", "1", "--figure", str(figure), "--no-progress"]
    assert learn.main(argv) == 0
    table = (out / "learn_table.md").read_text()
    assert "| paper | Implicit | – |" in table and "| scale432 | Implicit | residual_scale=432.0, learning_rate: 0.0001 |" in table
    assert figure.is_file()
    from rfc_gym.sb3.checkpoint import read_checkpoint

    m = read_checkpoint(out / "scale432-s0").manifest
    assert m["env_kwargs"]["residual_scale"] == 432.0 and m["hyperparams"]["learning_rate"] == 1e-4
    assert m["num_timesteps"] == 32
    assert read_checkpoint(out / "paper-s0").manifest["hyperparams"]["learning_rate"] == 5e-5
    recipe = yaml.safe_load((out / "scale432-s0" / "ppo.yml").read_text())
    assert recipe["RFCHumanoid-Implicit-v0"]["env_kwargs"] == {"residual_scale": 432.0, "residual_bound": 1, "kd_ratio": 0.1,
                                                                "feedforward": True}
    # Run again: nothing is retrained (the manifests are untouched).
    saved = (out / "paper-s0" / "checkpoint.json").read_text()
    assert learn.main(argv) == 0
    assert (out / "paper-s0" / "checkpoint.json").read_text() == saved
    # A changed recipe under the same name is refused.
    spec["variants"][1]["recipe"] = {"learning_rate": 2.0e-4}
    spec_path.write_text(yaml.safe_dump(spec))
    with pytest.raises(SystemExit, match="changed since"):
        learn.main(argv)
    json.loads(json.dumps(spec))  # the spec stayed plain data


def test_only_trains_the_named_variants(learn, tmp_path: Path, cmu_env):
    spec = {"clip": "cartwheel", "timesteps": 32, "seeds": [0],
            "variants": [{"name": "paper", "env": "RFCHumanoid-Implicit-v0"},
                         {"name": "kd01", "env": "RFCHumanoid-Implicit-v0", "env_kwargs": {"kd_ratio": 0.1}}]}
    spec_path = tmp_path / "ablation.yml"
    spec_path.write_text(yaml.safe_dump(spec))
    out = tmp_path / "runs"
    argv = ["--ablation", str(spec_path), "--out", str(out), "--n-envs", "2", "--n-steps", "16", "--batch-size", "32",
            "--episodes", "1", "--eval-every", "1", "--figure", str(tmp_path / "curve.png"), "--no-progress"]
    with pytest.raises(SystemExit):
        learn.main(argv + ["--only", "kd01,nosuch"])
    assert learn.main(argv + ["--only", "kd01"]) == 0
    assert not (out / "paper-s0").exists()
    from rfc_gym.sb3.checkpoint import read_checkpoint

    assert read_checkpoint(out / "kd01-s0").manifest["env_kwargs"]["kd_ratio"] == 0.1
    table = (out / "learn_table.md").read_text()
    assert "| kd01 |" in table and "| paper |" not in table


@pytest.mark.parametrize("path", sorted((REPO / "benchmarks").glob("ablation_*.yml")), ids=lambda p: p.name)
def test_every_shipped_ablation_variant_builds(learn, path: Path, tmp_path: Path):
    """Each variant of the ablation files in benchmarks/ resolves to an entry rfc-gym train
    accepts, and its recipe callbacks construct with their YAML kwargs (a misspelt kwarg or value
    fails here, not an hour into a run)."""
    from rfc_gym.sb3.train import _import, load_hyperparams

    spec = learn.parse_spec(yaml.safe_load(path.read_text()), str(path))
    assert spec.variants
    for variant in spec.variants:
        recipe = tmp_path / f"{variant.name}.yml"
        recipe.write_text(yaml.safe_dump({variant.env: learn.variant_entry(variant)}))
        hp = load_hyperparams(variant.env, recipe)
        for name, kwargs in hp.recipe_callbacks:
            _import(name)(**kwargs)
