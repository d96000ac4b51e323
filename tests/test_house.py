"""The house: layering (imports go one way), friendly errors, the README's quick start, ignores."""

from __future__ import annotations

import ast
import re
import shlex
from pathlib import Path

import pytest

from rfc_gym.cli import build_parser, main

REPO = Path(__file__).resolve().parent.parent
PKG = REPO / "rfc_gym"
#: Lower layers first; a module may import its own layer and the ones before it.
LAYERS = ("mocap", "envs", "wrappers", "sb3", "cli")


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


@pytest.mark.parametrize("layer", LAYERS[:-1])
def test_lower_layers_never_import_higher_ones(layer: str) -> None:
    higher = LAYERS[LAYERS.index(layer) + 1 :]
    for path in (PKG / layer).glob("*.py"):
        bad = {m for m in imported_modules(path) for h in higher if m == f"rfc_gym.{h}" or m.startswith(f"rfc_gym.{h}.")}
        assert not bad, f"{path.relative_to(REPO)} imports {sorted(bad)}"


def test_cli_modules_do_not_import_each_other() -> None:
    for a, b in (("cvae_cmd", "view_cmd"), ("view_cmd", "cvae_cmd")):
        assert f"rfc_gym.cli.{b}" not in imported_modules(PKG / "cli" / f"{a}.py")


def test_gitignore_has_logs() -> None:
    assert "logs/" in (REPO / ".gitignore").read_text().split()


def test_unknown_env_kwarg_names_the_nearest(capsys) -> None:
    assert main(["train", "--env", "RFCHumanoid-Implicit-v0", "--clip", "cartwheel", "--env-kwarg", "frame_skp=10",
                 "--out", "/nonexistent/never-written"]) == 2
    err = capsys.readouterr().err
    assert "frame_skp" in err and "did you mean frame_skip" in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [
    ["data", "view", "cartwheel", "--out", "sp.txt"],
    ["data", "view", "cartwheel", "--out", "sp.rrd", "--video", "sp.avi"],
    ["view", "runs/x", "--out", "sp.txt"],
    ["model", "export", "--out", "humanoid.json"],
])
def test_wrong_output_suffix_is_refused(argv: list[str], tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "name it e.g." in err
    assert not any(tmp_path.iterdir())  # nothing written


# ------------------------------------------------------------------------------ quick start


def readme_first_train_command() -> list[str]:
    text = (REPO / "README.md").read_text()
    quick = text[text.index("## Quick start") :]
    block = quick[quick.index("```bash") : quick.index("```", quick.index("```bash") + 7)]
    line = next(ln for ln in block.replace("\\\n", " ").splitlines() if ln.strip().startswith("rfc-gym train"))
    return shlex.split(line.split("#")[0])[1:]


def test_quick_start_has_a_small_consistent_budget() -> None:
    from rfc_gym.sb3.recipe import load_hyperparams

    args = build_parser().parse_args(readme_first_train_command())
    assert args.timesteps is not None and args.timesteps <= 300_000  # minutes on 2 cores, not 17 h
    hp = load_hyperparams(args.env, overrides={"n_envs": args.n_envs, "n_steps": args.n_steps,
                                               "batch_size": args.batch_size, "n_timesteps": args.timesteps})
    spi = hp.samples_per_iteration
    assert hp.n_timesteps >= spi  # at least one iteration
    assert 2 <= hp.ppo_kwargs["batch_size"] <= spi
    # The paper's ~24 mini-batches per epoch (50 000 / 2048), kept within rounding, no truncated one.
    assert spi / hp.ppo_kwargs["batch_size"] == pytest.approx(50_000 / 2048, rel=0.34)
    # A rescaled mini-batch divides the iteration; the paper's own 50 000 / 2048 leaves one of 848.
    assert spi % hp.ppo_kwargs["batch_size"] == 0 or (spi, hp.ppo_kwargs["batch_size"]) == (50_000, 2048)


def test_size_flags_rescale_or_refuse_batch_size() -> None:
    from rfc_gym.sb3.recipe import load_hyperparams

    hp = load_hyperparams("RFCHumanoid-Implicit-v0", overrides={"n_envs": 50, "n_steps": 100})
    assert hp.ppo_kwargs["batch_size"] == 200  # the divisor of 5000 nearest 2048 × 5000 / 50 000 = 204.8
    hp = load_hyperparams("RFCHumanoid-Implicit-v0", overrides={"n_envs": 4, "n_steps": 256})
    batch = hp.ppo_kwargs["batch_size"]
    assert 1024 % batch == 0 and abs(batch / (2048 * 1024 / 50_000) - 1) <= 0.25  # 32 (target 41.9)
    assert load_hyperparams("RFCHumanoid-Implicit-v0").ppo_kwargs["batch_size"] == 2048  # the paper's, untouched
    given = load_hyperparams("RFCHumanoid-Implicit-v0", overrides={"n_envs": 4, "n_steps": 256, "batch_size": 128})
    assert given.ppo_kwargs["batch_size"] == 128
    with pytest.raises(ValueError, match=r"batch_size 2048 is larger than the 1024 samples"):
        load_hyperparams("RFCHumanoid-Implicit-v0", overrides={"n_envs": 4, "n_steps": 256, "batch_size": 2048})


def test_readme_states_the_paper_budget() -> None:
    text = (REPO / "README.md").read_text()
    quick = text[text.index("## Quick start") : text.index("## ", text.index("## Quick start") + 5)]
    assert re.search(r"1e8|10⁸|100 million", quick) and re.search(r"\d+ h\b", quick)
    assert "docs/frame.png" in text and (REPO / "docs" / "frame.png").is_file()


@pytest.mark.slow
def test_example_uses_public_api_and_writes_a_run_eval_accepts(tmp_path: Path, cmu_env) -> None:
    import subprocess
    import sys

    example = REPO / "examples" / "train_cartwheel.py"
    private = {m for m in imported_modules(example) if m.startswith("rfc_gym")
               and (any(part.startswith("_") for part in m.split(".")) or m.startswith("rfc_gym.cli"))}
    assert not private, f"the example imports private / CLI modules: {sorted(private)}"
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(example), "--timesteps", "400", "--n-envs", "4", "--out", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert {"model.zip", "vecnormalize.pkl", "checkpoint.json"} <= {p.name for p in out.iterdir()}
    assert main(["eval", str(out), "--episodes", "1"]) == 0
