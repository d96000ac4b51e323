"""Imitation under the one recipe: every clip's frame-0 evaluations against samples.

    python benchmarks/imitation.py                        # table of the logged runs + the figure
    python benchmarks/imitation.py --runs DIR --figure F  # other logs / another figure

Reads ``RUNS/<clip>-s<seed>/evaluations.jsonl`` (the periodic evaluations of ``rfc-gym train
--env RFCHumanoid-Implicit-v0 --clip CLIP --timesteps 5000000 --seed SEED``; copy a run's file
there to add it) and prints, per run, the samples and training minutes of its first completion
and first evaluation meeting the must-targets (``targets_met.must``), how many evaluations meet
them from that one on, and its last evaluation.
The figure has one column per quantity (root-relative and global MPJPE, mean residual force and
torque) and one line per run; markers are filled where the frame-0 episode completed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
#: (record → value, axis label) of the figure's panels.
PANELS = (
    ("mpjpe_root_relative_mm", "root-relative MPJPE (mm)"),
    ("mpjpe_global_mm", "global MPJPE (mm)"),
    ("residual_force_total_n", "mean residual force (N)"),
    ("residual_torque_mean_nm", "mean residual torque (N·m)"),
)


def read_runs(runs: Path) -> dict[str, list[dict[str, Any]]]:
    """run name → its evaluation records, in order of samples."""
    out = {}
    for path in sorted(runs.glob("*/evaluations.jsonl")):
        out[path.parent.name] = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return out


def _first(records: list[dict[str, Any]], key: str) -> str:
    hit = next((r for r in records if r.get("targets_met", {}).get(key)), None)
    return "—" if hit is None else f"{hit['samples'] / 1e6:.2f} M ({hit['wall_s'] / 60:.0f} min)"


def _share_after_first(records: list[dict[str, Any]], key: str) -> str:
    """Evaluations meeting ``key`` from the first that does on, as "k of n"."""
    hits = [bool(r.get("targets_met", {}).get(key)) for r in records]
    if True not in hits:
        return "—"
    after = hits[hits.index(True):]
    return f"{sum(after)} of {len(after)}"


def table(runs: dict[str, list[dict[str, Any]]]) -> str:
    rows = ["| run | first completes | first meets must | meets must from then | samples | root-rel. mm | global mm | force N | torque N·m | must |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for name, records in runs.items():
        last, f = records[-1], records[-1]["frame0"]
        rows.append(f"| {name} | {_first(records, 'completes')} | {_first(records, 'must')} | {_share_after_first(records, 'must')} "
                    f"| {last['samples'] / 1e6:.2f} M "
                    f"| {f['mpjpe_root_relative_mm']:.1f} | {f['mpjpe_global_mm']:.1f} | {f.get('residual_force_total_n', 0):.1f} "
                    f"| {f.get('residual_torque_mean_nm', 0):.1f} | {'yes' if last['targets_met'].get('must') else 'no'} |")
    return "\n".join(rows)


def plot(runs: dict[str, list[dict[str, Any]]], figure: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.6), constrained_layout=True)
    for (name, records), colour in zip(runs.items(), plt.cm.tab10.colors * 3):
        x = [r["samples"] / 1e6 for r in records]
        done = [bool(r["frame0"]["completed"]) for r in records]
        for ax, (key, label) in zip(axes, PANELS):
            y = [r["frame0"].get(key) for r in records]
            ax.plot(x, y, color=colour, lw=1, label=name)
            ax.scatter([a for a, d in zip(x, done) if d], [b for b, d in zip(y, done) if d], s=6, color=colour)
            ax.set_xlabel("samples (M)")
            ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    for ax in axes[:2]:
        ax.set_yscale("log")
    fig.suptitle("RFC-Implicit, one recipe: frame-0 evaluations (filled: the episode completes)")
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=HERE / "results" / "recipe")
    parser.add_argument("--figure", type=Path, default=HERE / "learn_curves.png")
    args = parser.parse_args(argv)
    runs = read_runs(args.runs)
    if not runs:
        raise SystemExit(f"no runs under {args.runs} (folders with an evaluations.jsonl)")
    print(table(runs))
    plot(runs, args.figure)
    print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
