"""Train RFC-Implicit, RFC-Explicit and NoResidual with the same budget and seed, then compare.

    python benchmarks/learn.py --clip cartwheel --timesteps 5000000

Each variant trains with ``rfc-gym train``'s code path (the YAML's hyper-parameters, checkpoints
in ``--out/<env id>``; an interrupted benchmark resumes where it stopped when run again), then
is evaluated with ``rfc-gym eval``'s code (deterministic rollouts from frame 0 and from random
frames). The table shows the three side by side.

``--variants`` picks which ids to train and in which order (default: all three; e.g. the
baseline right after the first RFC variant, when the budget may run out before the third).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from rfc_gym._atomic import atomic_write_text
from rfc_gym.cli.train_cmd import TABLE_METRICS, format_value
from rfc_gym.sb3.checkpoint import find_checkpoint, read_checkpoint
from rfc_gym.sb3.evaluate import evaluate, finite_or_none
from rfc_gym.sb3.train import DEFAULT_ROLLOUT_THREADS, ENV_IDS, TrainConfig, train


def _variants(text: str) -> list[str]:
    ids = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [i for i in ids if i not in ENV_IDS]
    if unknown or not ids:
        raise argparse.ArgumentTypeError(f"unknown env ids {unknown or ids}; choose from {', '.join(ENV_IDS)}")
    return ids


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clip", default="cartwheel")
    parser.add_argument("--timesteps", type=int, default=5_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes per start mode")
    parser.add_argument("--out", type=Path, default=Path("runs/learn"))
    parser.add_argument("--n-envs", type=int, default=None)
    parser.add_argument("--n-steps", type=int, default=None)
    parser.add_argument("--threads", type=int, default=DEFAULT_ROLLOUT_THREADS,
                        help="torch CPU threads in the rollout (the update uses every core)")
    parser.add_argument("--json", type=Path, default=None, help="also write the reports to this JSON file")
    parser.add_argument("--variants", type=_variants, default=list(ENV_IDS),
                        help=f"comma-separated env ids, trained in this order (default: {','.join(ENV_IDS)})")
    args = parser.parse_args()

    reports = {}
    for env_id in args.variants:
        run_dir = args.out / f"{env_id}-{args.clip}-s{args.seed}"
        done = find_checkpoint(run_dir) is not None and read_checkpoint(run_dir).num_timesteps >= args.timesteps
        if not done:
            train(TrainConfig(
                env_id=env_id, clip=args.clip, out_dir=run_dir, timesteps=args.timesteps, seed=args.seed,
                n_envs=args.n_envs, n_steps=args.n_steps, threads=args.threads,
                resume=find_checkpoint(run_dir) is not None, verbose=0,
            ))
        reports[env_id] = evaluate(run_dir, clip=args.clip, episodes=args.episodes, seed=args.seed)

    table = Table(title=f"{args.clip}: {args.timesteps} samples per variant, seed {args.seed}")
    table.add_column("metric")
    columns = [(env_id, mode) for env_id in ENV_IDS if env_id in reports for mode in ("frame0", "random")]
    for env_id, mode in columns:
        table.add_column(f"{env_id.split('-')[1]}\n{mode}", justify="right")
    for key, label in TABLE_METRICS:
        values = [reports[e]["results"][m]["aggregate"].get(key) for e, m in columns]
        if any(v is not None for v in values):
            table.add_row(label, *(format_value(v) for v in values))
    Console().print(table)
    if args.json:
        atomic_write_text(args.json, json.dumps(finite_or_none(reports), indent=2))


if __name__ == "__main__":
    main()
