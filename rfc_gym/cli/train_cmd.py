"""``rfc-gym train`` and ``rfc-gym eval``.

* ``rfc-gym train --env ID --clip NAME [--cvae DIR] [--timesteps N] [--n-envs N] [--n-steps N]
  [--batch-size N] [--out DIR] [--resume] [--seed S] [--checkpoint-every K] [--threads T]
  [--update-threads T] [--config YAML] [--eval-every K] [--eval-random-starts N]
  [--eval-targets CLIP|KEY=VALUE,…]``

``--eval-every K`` evaluates the policy from frame 0 every K iterations (default: the YAML
entry's, 1 for RFC-Implicit, whose residual budget acts on the evaluations; 0: never) into ``OUT/evaluations.jsonl``, ``OUT/imitation.json`` and TensorBoard ``eval/*``,
with the first samples / wall-clock at which each imitation target was met.

``--cvae DIR`` trains the extended motion synthesis: ``--env RFCHumanoid-Implicit-v0 --cvae DIR``
trains ``RFCHumanoidSynthesis-Implicit-v0`` with ``cvae_model=<DIR, absolute>`` (likewise
Explicit / NoResidual); the YAML entry of the synthesis id gives the hyper-parameters, and an id
without an entry uses the entry of its RFC id (same residual mode, so the same regulariser).
* ``rfc-gym eval RUN_DIR_OR_MODEL [--clip NAME] [--episodes N] [--start-frames 0,20,40] [--env-kwarg K=V] [--json]``
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

import rfc_gym
from rfc_gym.cli.checks import check_env_kwargs, out_dir

#: Default run folder: runs/<env id>-<clip>-s<seed>.
_RUNS_ROOT = Path("runs")
_ENV_IDS: tuple[str, ...] = tuple(rfc_gym.ENV_IDS)
#: ``rfc-gym train`` also accepts the synthesis ids (with --cvae).
_TRAIN_ENV_IDS: tuple[str, ...] = _ENV_IDS + tuple(rfc_gym.SYNTHESIS_ENV_IDS)
_VEC_ENV_KINDS = ("auto", "fast", "dummy", "subproc")
#: Metrics shown by the eval table, with the label they get (the JSON has every key).
TABLE_METRICS: tuple[tuple[str, str], ...] = (
    ("mpjpe_global_mm", "MPJPE global (mm)"),
    ("mpjpe_root_relative_mm", "MPJPE root-relative (mm)"),
    ("rotation_error_rad", "rotation error (rad)"),
    ("velocity_error_mm_per_frame", "velocity error (mm/frame)"),
    ("acceleration_error_mm_per_frame2", "acceleration error (mm/frame²)"),
    ("max_body_error_m", "max body error (m)"),
    ("success_rate", "success rate"),
    ("completed_rate", "completed rate"),
    ("completion", "completion"),
    ("num_frames", "frames per episode"),
    ("residual_force_mean_n", "residual force (N)"),
    ("residual_force_total_n", "residual force, all bodies (N)"),
    ("residual_torque_mean_nm", "residual torque (N·m)"),
    ("return", "return"),
    ("num_episodes", "episodes"),
)


def _positive(text: str) -> int:
    try:
        number = float(text)  # accepts 1e6
    except ValueError:
        number = math.nan
    if not (math.isfinite(number) and number == int(number) and number >= 1):
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1 (e.g. 5e6), got {text!r}")
    return int(number)


#: Most torch threads a phase may use: more than the machine's cores only contend (a 1 024-sample
#: run with 1 000 update threads takes minutes instead of seconds).
MAX_THREADS = max(1, os.cpu_count() or 1)


def _threads(text: str) -> int:
    number = _positive(text)
    if number > MAX_THREADS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_THREADS} (this machine's cores), got {text!r}")
    return number


def _frame_list(text: str) -> tuple[int, ...]:
    """``"0,20,40"`` → (0, 20, 40): reference frame indices (the env checks them against the clip)."""
    try:
        frames = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        frames = ()
    if not frames or any(f < 0 for f in frames):
        raise argparse.ArgumentTypeError(f"must be comma-separated frame indices >= 0 (e.g. 0,20,40), got {text!r}")
    return frames


def _non_negative(text: str) -> int:
    value = int(float(text))
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _env_kwarg(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value  # a bare word is a string


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``train`` and ``eval`` commands to the ``rfc-gym`` parser."""
    p = subparsers.add_parser(
        "train",
        help="train an RFC humanoid with PPO (the paper's hyper-parameters)",
        description="Train with SB3 PPO. Hyper-parameters come from zoo_configs/ppo.yml (the RL Zoo file); "
        "the flags below only change sizes. A checkpoint (model + observation statistics + manifest) is "
        "written atomically every --checkpoint-every iterations; --resume continues a run exactly.",
    )
    p.add_argument("--env", required=True, choices=_TRAIN_ENV_IDS, help="env id")
    p.add_argument("--clip", required=True,
                   help="clip name (rfc-gym data list), CMU id or .amc path (with --cvae: the start poses)")
    p.add_argument("--cvae", type=Path, default=None, metavar="DIR",
                   help="train the motion synthesis with this CVAE (rfc-gym cvae train output): --env's "
                   "RFCHumanoidSynthesis-* id; on --resume default: the run's own CVAE")
    p.add_argument("--timesteps", type=_positive, default=None, help="total samples (default: the YAML's n_timesteps)")
    p.add_argument("--n-envs", type=_positive, default=None, help="sub-envs (default: YAML)")
    p.add_argument("--n-steps", type=_positive, default=None, help="steps per sub-env per iteration (default: YAML)")
    p.add_argument("--batch-size", type=_positive, default=None, help="PPO mini-batch size (default: YAML)")
    p.add_argument("--out", type=out_dir(), default=None, help="run folder (default: runs/<env>-<clip>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--seed", type=int, default=0, help="random seed (on --resume: the run's own)")
    p.add_argument("--checkpoint-every", type=_positive, default=10, metavar="K", help="iterations between checkpoints")
    p.add_argument("--threads", type=_threads, default=1,
                   help="torch CPU threads during the rollout (default 1: more contend with the physics threads)")
    p.add_argument("--update-threads", type=_threads, default=None,
                   help="torch CPU threads during the PPO update (default: every usable core; 1 is faster "
                   "when other jobs keep the cores busy)")
    p.add_argument("--compute-dtype", choices=("float32", "bfloat16"), default=None,
                   help="dtype the policy's layers multiply in (default: the YAML's, float32; bfloat16 about halves "
                   "the PPO update on CPUs with AMX/AVX512-BF16 and is slower elsewhere)")
    p.add_argument("--config", type=Path, default=None, help="hyper-parameter YAML (default: $RFC_GYM_PPO_CONFIG, else the source tree's "
                   "zoo_configs/ppo.yml, else the installed <prefix>/share/rfc_gym/ppo.yml)")
    p.add_argument("--eval-every", type=_non_negative, default=None, metavar="K",
                   help="evaluate from frame 0 every K iterations (default: the YAML callback's, else 5; 0: never) "
                   "into OUT/evaluations.jsonl, OUT/imitation.json and TensorBoard eval/*")
    p.add_argument("--eval-random-starts", type=_non_negative, default=0, metavar="N",
                   help="also N episodes from fixed random frames per evaluation (default 0)")
    p.add_argument("--eval-targets", default=None, metavar="CLIP|KEY=VALUE,...",
                   help="imitation thresholds: a clip of the paper (the original's numbers on it, e.g. cartwheel: 60 mm / "
                   "223 mm / 20.6 N) or root_relative_mm=..,global_mm=..,residual_force_n=.. (default: the clip's own; "
                   "any other clip: completion and 100 mm root-relative)")
    p.add_argument("--env-kwarg", type=_env_kwarg, action="append", default=[], metavar="KEY=VALUE",
                   help="extra env constructor argument (repeatable), e.g. init_noise=0.01")
    p.add_argument("--vec-env", choices=_VEC_ENV_KINDS, default="auto", help="rollout vector env (default: fast if available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="no per-iteration log table")
    p.set_defaults(func=cmd_train)

    e = subparsers.add_parser(
        "eval",
        help="evaluate a trained policy (MPJPE, rotation error, success, residual forces)",
        description="Deterministic rollouts from reference frame 0 and from random frames, with the "
        "standard motion-imitation metrics.",
    )
    e.add_argument("model", type=Path, metavar="RUN_DIR_OR_MODEL",
                   help="rfc-gym train run folder, shipped model (models/NAME), RL Zoo run folder, or a model .zip")
    e.add_argument("--clip", default=None, help="clip to imitate (default: the run's training clip)")
    e.add_argument("--episodes", type=_positive, default=5, help="episodes per start mode")
    e.add_argument("--seed", type=int, default=0, help="seed of the random start frames")
    e.add_argument("--start-frames", type=_frame_list, default=(), metavar="F1,F2,...",
                   help="also one episode from each of these reference frames, with the frame it reached "
                   "(where along the clip the policy falls)")
    e.add_argument("--env-kwarg", type=_env_kwarg, action="append", default=[], metavar="KEY=VALUE",
                   help="env constructor argument over the run's own (repeatable), e.g. anchor_root=False "
                   "to score a policy trained on the anchored reference against the captured path")
    e.add_argument("--env", choices=_TRAIN_ENV_IDS, default=None, help="env id (only for a bare model .zip)")
    e.add_argument("--vec-normalize", type=Path, default=None,
                   help="observation statistics .pkl of a bare model .zip (checked to be of the same moment)")
    e.add_argument("--no-normalize", action="store_true",
                   help="raw observations: the policy was trained without VecNormalize")
    e.add_argument("--json", action="store_true", help="print JSON instead of a table")
    e.set_defaults(func=cmd_eval)


def cmd_train(args: argparse.Namespace) -> int:
    from rfc_gym.sb3.train import TrainConfig, train  # noqa: PLC0415 - torch/SB3 only when needed
    from rfc_gym.sb3.recipe import synthesis_env_id  # noqa: PLC0415

    env_name = synthesis_env_id(args.env) if args.cvae is not None else args.env
    env_kwargs = dict(args.env_kwarg)
    # The id whose constructor gets the kwargs (a cvae_model kwarg selects the synthesis id too).
    check_env_kwargs(synthesis_env_id(args.env) if "cvae_model" in env_kwargs else env_name, env_kwargs)
    if "clip" in env_kwargs and env_kwargs["clip"] != args.clip:
        raise ValueError(
            f"--clip {args.clip} and --env-kwarg clip={env_kwargs['clip']} disagree; give the clip once, with --clip."
        )
    out = args.out or _RUNS_ROOT / f"{env_name}-{Path(str(args.clip)).stem}-s{args.seed}"
    cfg = TrainConfig(
        env_id=args.env, clip=args.clip, out_dir=out, timesteps=args.timesteps, n_envs=args.n_envs,
        n_steps=args.n_steps, batch_size=args.batch_size, seed=args.seed, checkpoint_every=args.checkpoint_every,
        resume=args.resume, threads=args.threads, update_threads=args.update_threads,
        compute_dtype=args.compute_dtype, cvae=args.cvae, eval_every=args.eval_every,
        eval_random_starts=args.eval_random_starts, eval_targets=_targets(args.eval_targets),
        config=args.config, env_kwargs=env_kwargs,
        vec_env=args.vec_env, progress_bar=not args.no_progress, verbose=0 if args.quiet else 1,
    )
    result = train(cfg)
    m = result.checkpoint.manifest
    crossed = (m.get("evaluation") or {}).get("first_crossed") or {}
    from rfc_gym.sb3.checkpoint import MILESTONE_DIR  # noqa: PLC0415

    for key, when in crossed.items():
        if when is not None:
            kept = result.run_dir / MILESTONE_DIR / f"it{when['iteration']:06d}"
            print(f"imitation target {key!r} first met at {when['samples']} samples, {when['wall_s']:.0f} s (policy: {kept})")
    print(
        f"run {result.run_dir} ({m['env_id']}): {m['num_timesteps']} samples, iteration {m['iteration']}, "
        f"checkpoint {result.run_dir / 'checkpoint.json'}"
    )
    return 0


def _targets(text: str | None) -> Any:
    if text is None:
        return None
    from rfc_gym.sb3.eval_callback import parse_targets  # noqa: PLC0415

    try:
        return parse_targets(text)
    except ValueError as exc:
        raise SystemExit(f"rfc-gym train: --eval-targets: {exc}") from None


def format_value(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def eval_table(report: dict[str, Any], title: str | None = None) -> Table:
    """A rich table: one row per metric, one column per start mode; it fits 80 columns (the model's
    path, which can be long, is not in it: :func:`eval_sources`)."""
    modes = list(report["results"])
    table = Table(title=title or f"{report['env_id']} on {report['clip']}")
    table.add_column("metric")
    for mode in modes:
        table.add_column(mode, justify="right")
    for key, label in TABLE_METRICS:
        values = [report["results"][mode]["aggregate"].get(key) for mode in modes]
        if all(v is None for v in values):
            continue
        table.add_row(label, *(format_value(v) for v in values))
    return table


def start_frames_table(report: dict[str, Any]) -> Table:
    """One row per ``--start-frames`` episode: where it started, the frame it reached, whether it
    completed the clip, its root-relative MPJPE."""
    table = Table(title=f"from given start frames ({report['clip']})")
    for name in ("start frame", "reached frame", "completed", "MPJPE root-relative (mm)"):
        table.add_column(name, justify="right")
    for ep in report["results"]["frames"]["episodes"]:
        table.add_row(str(ep["start_frame"]), str(ep["end_frame"]), "yes" if ep["completed"] else "no",
                      format_value(ep.get("mpjpe_root_relative_mm")))
    return table


def training_clip(model: Path) -> str | None:
    """The clip an ``rfc-gym train`` run folder was trained on (its manifest's ``clip``), or None
    (a bare model, or an unreadable manifest: :func:`~rfc_gym.sb3.evaluate.evaluate` reports that)."""
    try:
        clip = json.loads((Path(model) / "checkpoint.json").read_text()).get("clip")
    except (OSError, ValueError, AttributeError):
        return None
    return clip if isinstance(clip, str) else None


def eval_sources(report: dict[str, Any]) -> str:
    """Which files were evaluated: ``model: PATH`` and ``statistics: PATH`` lines."""
    stats = report.get("statistics") or "none (raw observations)"
    return f"model: {report.get('model_file') or report['model']}\nstatistics: {stats}"


def cmd_eval(args: argparse.Namespace) -> int:
    from rfc_gym.models import resolve  # noqa: PLC0415
    from rfc_gym.sb3.evaluate import evaluate, finite_or_none  # noqa: PLC0415

    trained = training_clip(args.model)
    other = args.clip is not None and trained is not None and args.clip != trained
    # The synthesis ids take every kwarg of the RFC ids and their own: names neither knows are typos.
    check_env_kwargs("RFCHumanoidSynthesis-Implicit-v0", dict(args.env_kwarg))
    try:
        report = evaluate(
            resolve(args.model), clip=args.clip, episodes=args.episodes, seed=args.seed, env_id=args.env,
            vec_normalize=args.vec_normalize, normalize=not args.no_normalize, start_frames=args.start_frames,
            env_kwargs=dict(args.env_kwarg),
        )
    except ValueError as exc:
        if other:
            raise ValueError(f"{exc} (--clip {args.clip}: this run was trained on clip {trained!r})") from exc
        raise
    report["training_clip"] = trained
    if other:
        print(
            f"rfc-gym eval: note: {args.model} was trained on clip {trained!r}; these metrics are for clip "
            f"{args.clip!r}, which the policy never saw.", file=sys.stderr,
        )
    if args.json:
        print(json.dumps(finite_or_none(report), indent=2))
    else:
        console = Console()
        title = f"{report['env_id']} on {report['clip']} ({report['model']}" + (f", trained on {trained})" if other else ")")
        if args.env_kwarg:
            title += " with " + ", ".join(f"{k}={v!r}" for k, v in args.env_kwarg)
        console.print(eval_table(report, title=title))
        if "frames" in report["results"]:
            console.print(start_frames_table(report))
        console.print(eval_sources(report), highlight=False, soft_wrap=True)
        print_first_crossings(args.model)
    return 0


def print_first_crossings(run: Path) -> None:
    """For a run folder with a periodic-evaluation summary (``imitation.json``): when each
    imitation target was first met during training (samples, training wall-clock)."""
    path = Path(run) / "imitation.json"
    if not path.is_file():
        return
    summary = json.loads(path.read_text())
    targets = summary.get("targets") or {}
    limits = ", ".join(f"{label} {targets[key]:g} {unit}" for key, label, unit in (
        ("root_relative_mm", "root-relative", "mm"), ("global_mm", "global", "mm"), ("residual_force_n", "residual", "N"))
        if targets.get(key) is not None)
    source = ("no original numbers for this clip, generic targets" if targets.get("name") == "generic"
              else f"the original's numbers on {targets.get('name')}")
    success = ", success" if targets.get("needs_success") else ""
    print(f"during training ({summary.get('evaluations')} evaluations from frame 0; {source}: {limits}{success}):")
    from rfc_gym.sb3.checkpoint import MILESTONE_DIR  # noqa: PLC0415
    from rfc_gym.sb3.eval_callback import TARGET_KEYS  # noqa: PLC0415

    crossed = summary.get("first_crossed") or {}
    for key in [k for k in TARGET_KEYS if k in crossed]:
        when = crossed[key]
        text = "not yet met" if when is None else f"first met at {when['samples']} samples, {when['wall_s'] / 60:.1f} min"
        kept = Path(run) / MILESTONE_DIR / f"it{when['iteration']:06d}" if when is not None else None
        if kept is not None and kept.is_dir():
            text += f" (policy: {kept})"
        print(f"  {key}: {text}")
