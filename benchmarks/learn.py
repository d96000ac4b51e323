"""Learning benchmark: named variants trained at an equal budget with the same seeds, an ablation
table and learning curves.

    python benchmarks/learn.py --clip cartwheel --timesteps 5000000            # the three env ids
    python benchmarks/learn.py --ablation ablation.yml                         # named variants
    python benchmarks/learn.py --ablation ablation.yml --plot-only             # redraw from the runs
    python benchmarks/learn.py --ablation ablation.yml --only kd01             # train one variant

A variant is an env id + env kwargs + recipe overrides (any key of a ``zoo_configs/ppo.yml``
entry, e.g. ``learning_rate``, ``n_steps``, ``policy_kwargs``, ``callback``) on top of the
project's entry for that env id. A variant may name a ``base``: one of the file's ``recipes``, a
partial entry merged over the env id's entry before the variant's own ``recipe`` and
``env_kwargs`` (so variants measured under one recipe share it, pinned in the file). Top-level
keys replace the entry's; ``env_kwargs`` merge key by key. The ablation file (YAML)::

    clip: cartwheel
    timesteps: 2000000          # per run (--timesteps overrides)
    seeds: [0, 1]
    recipes:
      paper-unit:
        env_kwargs: {residual_scale: 100, residual_bound: 10}
    variants:
      - name: default
        env: RFCHumanoid-Implicit-v0
      - name: paper-unit
        env: RFCHumanoid-Implicit-v0
        base: paper-unit
      - name: paper-unit-lr-1e-4
        env: RFCHumanoid-Implicit-v0
        base: paper-unit
        recipe: {learning_rate: 1.0e-4}

Each (seed, variant) run, one after another (all variants at the first seed, then the next seed),
writes its recipe to ``OUT/<name>-s<seed>/ppo.yml`` (one RL Zoo entry, the env id's) and trains
with ``rfc-gym train``'s code path from that file, with the periodic frame-0 evaluation
(``--eval-every``; ``OUT/<name>-s<seed>/evaluations.jsonl``). A finished run is not trained again
and an interrupted one resumes when the benchmark is run again; a variant whose recipe changed
since its run started is refused (delete the folder or rename the variant). Every run is then
evaluated with ``rfc-gym eval``'s code (deterministic episodes from frame 0 and random frames).

Output: a markdown table (printed, and written to ``OUT/learn_table.md``) with one row per variant
(means over its seeds; "first met" = samples and wall-clock of the first periodic evaluation that
met each imitation target, mean over the seeds that met it), the reports as JSON (``--json``) and
the learning-curve figure (``--figure``, default ``benchmarks/learn_curve.png``): root-relative
MPJPE, completion and mean residual force of the frame-0 evaluations and the training episode length, against samples
and against training wall-clock, one colour per variant (one line per seed; filled markers where
the frame-0 episode completed). Needs the ``bench`` extra (matplotlib).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rfc_gym._atomic import atomic_path, atomic_write_text

_ENV_IDS = ("RFCHumanoid-Implicit-v0", "RFCHumanoid-Explicit-v0", "RFCHumanoid-NoResidual-v0")
_NAME_RE = re.compile(r"^[A-Za-z0-9_.+-]+$")
#: Figure panels: (record → value, y label); the rows are samples and wall-clock.
_PANELS = (
    ("mpjpe_root_relative_mm", "frame-0 MPJPE root-relative (mm)"),
    ("completion", "frame-0 completion"),
    ("residual_force_mean_n", "frame-0 mean residual |F| (N)"),
    ("train_episode_length", "training episode length (steps)"),
)
DEFAULT_FIGURE = Path(__file__).resolve().parent / "learn_curve.png"


@dataclass
class Variant:
    """One row of the ablation: ``env`` + ``base_recipe`` (the file's recipe ``base``) +
    ``recipe`` overrides + ``env_kwargs``."""

    name: str
    env: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    recipe: dict[str, Any] = field(default_factory=dict)
    base: str | None = None
    base_recipe: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        parts = [f"base {self.base}"] if self.base else []
        parts += [f"{k}={v}" for k, v in self.env_kwargs.items()]
        parts += [f"{k}: {v}" for k, v in self.recipe.items()]
        return ", ".join(parts) or "–"


@dataclass
class Spec:
    clip: str
    timesteps: int
    seeds: list[int]
    variants: list[Variant]


def _mapping(value: Any, what: str) -> dict[str, Any]:
    """``value`` (None: empty) as a dict; ``what`` names it in the error."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a mapping, got {value!r}.")
    return dict(value)


def _check_recipe(recipe: Any, what: str) -> dict[str, Any]:
    """``recipe`` (a partial zoo_configs/ppo.yml entry) as a dict; ``what`` names it in the error."""
    recipe = _mapping(recipe, what)
    _mapping(recipe.get("env_kwargs"), f"{what}: env_kwargs")
    return recipe


def parse_spec(data: Any, source: str) -> Spec:
    """An ablation spec from the YAML's mapping (see the module docstring)."""
    if not isinstance(data, dict) or not isinstance(data.get("variants"), list) or not data["variants"]:
        raise ValueError(f"{source}: expected a mapping with a non-empty 'variants' list (see benchmarks/learn.py).")
    unknown = set(data) - {"clip", "timesteps", "seeds", "recipes", "variants"}
    if unknown:
        raise ValueError(f"{source}: unknown keys {sorted(unknown)}; allowed: clip, timesteps, seeds, recipes, variants.")
    recipes = {str(k): _check_recipe(v, f"{source}: recipe {k!r}")
               for k, v in _mapping(data.get("recipes"), f"{source}: recipes (name -> partial entry)").items()}
    variants = []
    for i, item in enumerate(data["variants"]):
        if not isinstance(item, dict) or "name" not in item or "env" not in item:
            raise ValueError(f"{source}: variant {i} needs 'name' and 'env' (got {item!r}).")
        extra = set(item) - {"name", "env", "env_kwargs", "recipe", "base"}
        if extra:
            raise ValueError(f"{source}: variant {item['name']!r} has unknown keys {sorted(extra)}; "
                             "allowed: name, env, env_kwargs, recipe, base.")
        if not _NAME_RE.match(str(item["name"])):
            raise ValueError(f"{source}: variant name {item['name']!r} must be a folder name (letters, digits, . _ + -).")
        if item["env"] not in _ENV_IDS:
            raise ValueError(f"{source}: variant {item['name']!r}: env {item['env']!r} is not one of {', '.join(_ENV_IDS)}.")
        env_kwargs = _mapping(item.get("env_kwargs"), f"{source}: variant {item['name']!r}: env_kwargs")
        recipe = _check_recipe(item.get("recipe"), f"{source}: variant {item['name']!r}: recipe")
        base = item.get("base")
        if base is not None and base not in recipes:
            raise ValueError(f"{source}: variant {item['name']!r}: base {base!r} is not one of the file's recipes "
                             f"({', '.join(recipes) or 'none'}).")
        variants.append(Variant(str(item["name"]), item["env"], env_kwargs, recipe, base,
                                recipes[base] if base is not None else {}))
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise ValueError(f"{source}: variant names repeat: {names}.")
    seeds = data.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) for s in seeds):
        raise ValueError(f"{source}: seeds must be a list of integers, got {seeds!r}.")
    return Spec(str(data.get("clip", "cartwheel")), int(float(data.get("timesteps", 2_000_000))), seeds, variants)


def variant_entry(variant: Variant, config: Path | None = None) -> dict[str, Any]:
    """The YAML entry a variant trains with: the project's entry for ``variant.env``, its base
    recipe and then its recipe overrides on top (each key replaced), the env kwargs of all three
    and the variant's own merged key by key into ``env_kwargs``."""
    from rfc_gym.sb3.recipe import find_config, hyperparams_entry

    path = find_config(config)
    table = yaml.safe_load(path.read_text())
    name = hyperparams_entry(variant.env, table)
    if name is None:
        raise ValueError(f"variant {variant.name!r}: {path} has no entry for {variant.env}.")
    layers = (table[name], variant.base_recipe, variant.recipe)
    entry = copy.deepcopy({**layers[0], **layers[1], **layers[2]})
    env_kwargs = {**(layers[0].get("env_kwargs") or {}), **(layers[1].get("env_kwargs") or {}),
                  **(layers[2].get("env_kwargs") or {}), **variant.env_kwargs}
    if env_kwargs:
        entry["env_kwargs"] = copy.deepcopy(env_kwargs)
    return entry


def run_dir(out: Path, variant: Variant, seed: int) -> Path:
    return out / f"{variant.name}-s{seed}"


def train_variant(variant: Variant, seed: int, spec: Spec, args: argparse.Namespace) -> Path:
    """Train one (variant, seed) run to ``spec.timesteps`` (resuming it if it was interrupted)."""
    from rfc_gym.sb3.checkpoint import find_checkpoint, read_checkpoint
    from rfc_gym.sb3.train import TrainConfig, train

    folder = run_dir(args.out, variant, seed)
    recipe_path = folder / "ppo.yml"
    recipe = yaml.safe_dump({variant.env: variant_entry(variant, args.config)}, sort_keys=True)
    started = find_checkpoint(folder) is not None
    if started and recipe_path.is_file() and recipe_path.read_text() != recipe:
        raise SystemExit(
            f"variant {variant.name!r} changed since {folder} was started (its ppo.yml differs). Delete "
            f"{folder} to retrain it, or give the new recipe another name."
        )
    if started and read_checkpoint(folder).num_timesteps >= spec.timesteps:
        return folder
    atomic_write_text(recipe_path, recipe)
    print(f"[learn] training {variant.name} seed {seed}: {variant.env}, {variant.describe()}", flush=True)
    train(TrainConfig(
        env_id=variant.env, clip=spec.clip, out_dir=folder, timesteps=spec.timesteps, seed=seed,
        n_envs=args.n_envs, n_steps=args.n_steps, batch_size=args.batch_size, threads=args.threads,
        config=recipe_path, resume=started, eval_every=args.eval_every, eval_random_starts=args.eval_random_starts,
        progress_bar=not args.no_progress, verbose=0,
    ))
    return folder


# ------------------------------------------------------------------------------------ table


def _mean(values: list[float | None]) -> float | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(finite) / len(finite) if finite else None


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:.0f}"


def _first_met(summaries: list[dict[str, Any]], key: str) -> str:
    """Mean samples (M) and wall-clock (min) of the first evaluations that met ``key`` over the
    seeds that met it, and how many did."""
    hits = [(s.get("first_crossed") or {}).get(key) for s in summaries]
    met = [h for h in hits if h]
    if not met:
        return f"– (0/{len(hits)})"
    samples = _mean([h["samples"] for h in met]) / 1e6
    minutes = _mean([h["wall_s"] for h in met]) / 60.0
    return f"{samples:.2f} M, {minutes:.0f} min ({len(met)}/{len(hits)})"


TABLE_COLUMNS = (
    "variant", "env", "changes", "completes (frame 0)", "completion (frame 0)", "MPJPE root-rel (mm)",
    "MPJPE global (mm)", "residual (N)", "completion (random)", "train episode length", "first completes",
    "first root-rel target", "first all targets", "wall-clock (min)",
)


def table_row(variant: Variant, reports: list[dict[str, Any]], summaries: list[dict[str, Any]],
              records: list[list[dict[str, Any]]], manifests: list[dict[str, Any]]) -> list[str]:
    """One markdown row (means over the variant's seeds) from its runs' ``rfc-gym eval`` reports,
    ``imitation.json`` summaries, evaluation records and manifests."""
    frame0 = [r["results"]["frame0"]["aggregate"] for r in reports]
    random = [r["results"]["random"]["aggregate"] for r in reports if "random" in r["results"]]
    completes = sum(a.get("completed_rate", 0.0) == 1.0 for a in frame0)
    lengths = [recs[-1].get("train_episode_length") for recs in records if recs]
    return [
        variant.name, variant.env.split("-")[1], variant.describe(), f"{completes}/{len(frame0)}",
        _fmt(_mean([a.get("completion") for a in frame0])),
        _fmt(_mean([a.get("mpjpe_root_relative_mm") for a in frame0])),
        _fmt(_mean([a.get("mpjpe_global_mm") for a in frame0])),
        _fmt(_mean([a.get("residual_force_mean_n") for a in frame0])),
        _fmt(_mean([a.get("completion") for a in random])),
        _fmt(_mean(lengths)),
        _first_met(summaries, "completes"), _first_met(summaries, "root_relative"), _first_met(summaries, "all"),
        _fmt(_mean([(m.get("train_wall_s") or 0.0) / 60.0 for m in manifests])),
    ]


def markdown_table(rows: list[list[str]], title: str) -> str:
    lines = [title, "", "| " + " | ".join(TABLE_COLUMNS) + " |",
             "|" + "|".join(["---"] * 3 + ["---:"] * (len(TABLE_COLUMNS) - 3)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------ figure


def plot_curves(
    curves: dict[str, list[list[dict[str, Any]]]], path: Path, title: str = "", target_mm: float | None = None
) -> Any:
    """Draw the learning curves of ``curves`` (variant → one evaluation-record list per seed, as
    ``read_evaluations`` returns them) to ``path`` (PNG, written atomically); returns the figure.

    Top row against samples (millions), bottom row against training wall-clock (minutes); the
    columns are :data:`_PANELS`. A missing value (e.g. no finished training episode yet) is a gap.
    ``target_mm``: the root-relative MPJPE target, drawn dashed on the MPJPE panels.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise SystemExit("the learning-curve figure needs matplotlib: pip install -e '.[bench]'") from exc

    fig, axes = plt.subplots(2, len(_PANELS), figsize=(5.0 * len(_PANELS), 7.5), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if len(curves) > len(colours):  # more variants than the default cycle: no two share a colour
        colours = [plt.get_cmap("tab20")(i) for i in range(20)]
    for v, (name, runs) in enumerate(curves.items()):
        colour = colours[v % len(colours)]
        for s, records in enumerate(runs):
            for row, (x_key, scale) in enumerate((("samples", 1e-6), ("wall_s", 1.0 / 60.0))):
                xs = [r[x_key] * scale for r in records]
                for col, (key, _) in enumerate(_PANELS):
                    source = (lambda r: r.get(key)) if key == "train_episode_length" else (lambda r: r["frame0"].get(key))
                    ys = [math.nan if source(r) is None else float(source(r)) for r in records]
                    ax = axes[row][col]
                    ax.plot(xs, ys, color=colour, lw=1.2, alpha=0.9, marker=".", ms=3, label=name if s == 0 else None)
                    done = [(x, y) for x, y, r in zip(xs, ys, records) if r["frame0"].get("completed")]
                    if done and key != "train_episode_length":
                        ax.plot(*zip(*done), "o", color=colour, ms=4)
    for row, x_label in enumerate(("samples (millions)", "training wall-clock (min)")):
        for col, (_, y_label) in enumerate(_PANELS):
            ax = axes[row][col]
            ax.set_xlabel(x_label)
            ax.set_ylabel(y_label)
            ax.grid(alpha=0.3)
        if target_mm is not None:
            axes[row][0].axhline(target_mm, color="k", ls="--", lw=0.8, label="target" if row == 0 else None)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return fig


# ------------------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ablation", type=Path, default=None, help="ablation spec (YAML, see above)")
    parser.add_argument("--variants", default=None,
                        help="without --ablation: comma-separated env ids, one unchanged variant each "
                        f"(default: {','.join(_ENV_IDS)})")
    parser.add_argument("--clip", default=None, help="clip (default: the spec's, else cartwheel)")
    parser.add_argument("--timesteps", type=lambda t: int(float(t)), default=None,
                        help="samples per run (default: the spec's, else 5e6)")
    parser.add_argument("--seeds", type=lambda t: [int(s) for s in t.split(",")], default=None,
                        help="comma-separated seeds (default: the spec's, else 0)")
    parser.add_argument("--episodes", type=int, default=5, help="final evaluation episodes per start mode")
    parser.add_argument("--out", type=Path, default=Path("runs/learn"))
    parser.add_argument("--config", type=Path, default=None, help="base hyper-parameter YAML (default: zoo_configs/ppo.yml)")
    parser.add_argument("--n-envs", type=int, default=None)
    parser.add_argument("--n-steps", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads in the rollout")
    parser.add_argument("--eval-every", type=int, default=5, help="periodic evaluation every K iterations")
    parser.add_argument("--eval-random-starts", type=int, default=0)
    parser.add_argument("--plot-only", action="store_true", help="no training or evaluation: redraw the figure")
    parser.add_argument("--only", type=lambda t: [n.strip() for n in t.split(",") if n.strip()], default=None,
                        help="comma-separated variant names to train and evaluate (the table and figure still "
                        "show every variant whose run folder is in --out)")
    parser.add_argument("--figure", type=Path, default=DEFAULT_FIGURE, help="learning-curve PNG")
    parser.add_argument("--json", type=Path, default=None, help="also write the reports to this JSON file")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    if args.ablation is not None:
        spec = parse_spec(yaml.safe_load(args.ablation.read_text()), str(args.ablation))
    else:
        ids = [t.strip() for t in (args.variants or ",".join(_ENV_IDS)).split(",") if t.strip()]
        spec = parse_spec({"variants": [{"name": i.split("-")[1], "env": i} for i in ids], "timesteps": 5_000_000},
                          "--variants")
    spec.clip = args.clip or spec.clip
    spec.timesteps = args.timesteps or spec.timesteps
    spec.seeds = args.seeds or spec.seeds

    from rfc_gym.sb3.eval_callback import SUMMARY_NAME, read_evaluations

    names = [v.name for v in spec.variants]
    unknown = sorted(set(args.only or []) - set(names))
    if unknown:
        parser.error(f"--only: no variant {', '.join(unknown)} in the spec; its variants: {', '.join(names)}.")
    if not args.plot_only:
        for seed in spec.seeds:
            for variant in spec.variants:
                if args.only is None or variant.name in args.only:
                    train_variant(variant, seed, spec, args)

    curves = {v.name: [read_evaluations(run_dir(args.out, v, s)) for s in spec.seeds] for v in spec.variants}
    curves = {k: [r for r in runs if r] for k, runs in curves.items()}
    title = f"{spec.clip}: {spec.timesteps / 1e6:g} M samples per run, seeds {spec.seeds}"
    from rfc_gym.sb3.eval_callback import targets_for_clip

    plot_curves({k: runs for k, runs in curves.items() if runs}, args.figure, title,
                target_mm=targets_for_clip(spec.clip).root_relative_mm)
    print(f"[learn] figure {args.figure}")
    if args.plot_only:
        return 0

    from rfc_gym.sb3.checkpoint import read_checkpoint
    from rfc_gym.sb3.evaluate import evaluate, finite_or_none

    rows, reports_json = [], {}
    for variant in spec.variants:
        if args.only is not None and variant.name not in args.only:
            continue
        folders = [run_dir(args.out, variant, s) for s in spec.seeds]
        reports = [evaluate(f, clip=spec.clip, episodes=args.episodes, seed=s) for f, s in zip(folders, spec.seeds)]
        summaries = [json.loads((f / SUMMARY_NAME).read_text()) if (f / SUMMARY_NAME).is_file() else {} for f in folders]
        manifests = [read_checkpoint(f).manifest for f in folders]
        rows.append(table_row(variant, reports, summaries, curves[variant.name], manifests))
        reports_json[variant.name] = {"variant": variant.__dict__, "reports": reports, "imitation": summaries}
    text = markdown_table(rows, f"**{title}** (frame-0 columns: mean over seeds of {args.episodes} episodes each)")
    print(text)
    atomic_write_text(args.out / "learn_table.md", text)
    if args.json:
        atomic_write_text(args.json, json.dumps(finite_or_none(reports_json), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
