"""``benchmarks/learn.py``: the learning-curve figure from a synthetic evaluations log (no training),
the table's aggregation by hand, the spec's errors, a variant's entry from its layers (env id's
entry, base recipe, recipe, env kwargs), every variant of the shipped ablation files built into
its callbacks, and one tiny end-to-end ablation (two variants × 32 samples)."""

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
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0", "preset": "ff"}]}, "unknown keys"),
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0", "base": "ff"}]},
         r"base 'ff' is not one of the file's recipes \(none\)"),
        ({"recipes": {"ff": {}, "anneal": {}}, "variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0", "base": "fff"}]},
         r"base 'fff' is not one of the file's recipes \(ff, anneal\)"),
        ({"recipes": [], "variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0"}]}, r"recipes \(name -> partial entry\) must be a mapping"),
        ({"recipes": {"ff": 3}, "variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0"}]}, "recipe 'ff' must be a mapping"),
        ({"recipes": {"ff": {"env_kwargs": [1]}}, "variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0"}]},
         "recipe 'ff': env_kwargs must be a mapping"),
        ({"variants": [{"name": "a", "env": "RFCHumanoid-Implicit-v0", "recipe": {"env_kwargs": 1}}]},
         "recipe: env_kwargs must be a mapping"),
    ],
)
def test_bad_specs_are_refused(learn, data, match):
    with pytest.raises(ValueError, match=match):
        learn.parse_spec(data, "spec.yml")


def test_variant_entry_layers_base_recipe_and_env_kwargs(learn, tmp_path: Path):
    """The env id's entry, then the base recipe, then the variant's recipe (each key replaced);
    env kwargs merge key by key, the variant's own last."""
    config = tmp_path / "ppo.yml"
    config.write_text(yaml.safe_dump({"RFCHumanoid-Implicit-v0": {
        "n_steps": 1000, "learning_rate": 5e-5, "gamma": 0.95, "env_kwargs": {"residual_scale": 1000, "kd_ratio": 0.1},
        "callback": ["rfc_gym.sb3.callbacks.RFCTensorboardCallback"],
    }}))
    spec = learn.parse_spec({
        "recipes": {"paper": {"learning_rate": 1e-4, "gamma": 0.9, "env_kwargs": {"residual_scale": 100, "residual_bound": 10},
                              "callback": []}},
        "variants": [{"name": "v", "env": "RFCHumanoid-Implicit-v0", "base": "paper", "env_kwargs": {"residual_bound": 5},
                      "recipe": {"gamma": 0.99, "env_kwargs": {"kd_ratio": 0.2, "residual_bound": 7}}},
                     {"name": "plain", "env": "RFCHumanoid-Implicit-v0"}],
    }, "spec.yml")
    variant, plain = spec.variants
    assert variant.base == "paper" and variant.describe().startswith("base paper, residual_bound=5, gamma: 0.99")
    entry = learn.variant_entry(variant, config)
    assert entry == {"n_steps": 1000, "learning_rate": 1e-4, "gamma": 0.99, "callback": [],
                     "env_kwargs": {"residual_scale": 100, "kd_ratio": 0.2, "residual_bound": 5}}
    entry["env_kwargs"]["residual_scale"] = 1  # the entry is a copy: the spec's recipes stay as read
    assert variant.base_recipe["env_kwargs"]["residual_scale"] == 100
    assert learn.variant_entry(plain, config)["env_kwargs"] == {"residual_scale": 1000, "kd_ratio": 0.1}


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
    assert recipe["RFCHumanoid-Implicit-v0"]["env_kwargs"] == {"residual_scale": 432.0}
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


#: Env kwargs whose defaults have changed under measured variants: every shipped variant pins them.
_PINNED = {
    "RFCHumanoid-Implicit-v0": ("residual_scale", "residual_bound", "kd_ratio", "feedforward"),
    "RFCHumanoid-Explicit-v0": ("residual_scale", "residual_bound", "kd_ratio", "feedforward", "residual_bodies"),
    "RFCHumanoid-NoResidual-v0": ("kd_ratio", "feedforward"),
}


def _build_callbacks(callbacks: list[tuple[str, dict]]) -> list:
    """Instantiate ``(class path, kwargs)`` callbacks as rfc-gym train does; the evaluation's
    ``callback_after_eval`` children are built by ImitationEvalCallback itself."""
    from rfc_gym.sb3.eval_callback import ImitationEvalCallback
    from rfc_gym.sb3.recipe import import_class

    built = []
    for name, kwargs in callbacks:
        cls = import_class(name, "callback")
        built.append(ImitationEvalCallback(**kwargs) if cls is ImitationEvalCallback else cls(**kwargs))
    return built


@pytest.mark.parametrize("path", [REPO / "benchmarks" / "ablation_cartwheel.yml", REPO / "benchmarks" / "ablation_backflip.yml"],
                         ids=lambda p: p.name)
def test_every_shipped_ablation_variant_builds(learn, path: Path, tmp_path: Path):
    """Each variant of the shipped ablation files resolves to an entry rfc-gym train accepts, its
    callbacks (and the evaluation's callback_after_eval children) construct with their YAML kwargs
    (a stale key, path or value fails here, not an hour into a run), and it pins the env kwargs
    whose defaults have changed (so it still names what was measured)."""
    from stable_baselines3.common.callbacks import CallbackList

    from rfc_gym.sb3.eval_callback import ImitationEvalCallback
    from rfc_gym.sb3.recipe import load_hyperparams

    spec = learn.parse_spec(yaml.safe_load(path.read_text()), str(path))
    assert spec.variants
    for variant in spec.variants:
        recipe = tmp_path / f"{variant.name}.yml"
        recipe.write_text(yaml.safe_dump({variant.env: learn.variant_entry(variant)}))
        hp = load_hyperparams(variant.env, config=recipe)
        missing = [k for k in _PINNED[variant.env] if k not in hp.env_kwargs]
        assert not missing, f"{path.name}: variant {variant.name} does not pin {missing}"
        built = _build_callbacks(hp.callbacks)
        (evaluation,) = [cb for cb in built if isinstance(cb, ImitationEvalCallback)]
        children = evaluation.callback.callbacks if isinstance(evaluation.callback, CallbackList) else [evaluation.callback]
        for child in children:
            if child is not None:
                assert child.parent is evaluation
