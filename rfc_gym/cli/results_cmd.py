"""``rfc-gym results``: the table of the shipped policies beside the original RFC's numbers.

* ``rfc-gym results [--models DIR]`` prints, in markdown, one row per shipped model folder
  (``models/<clip>-<variant>/manifest.json``): its frame-0 deterministic evaluation (the
  manifest's ``rfc-gym eval --json`` report), the samples it was trained on, the training time to
  its run's first completion and first evaluation meeting the must-targets, and the original's
  numbers on the same clip, then a row for each of the original's eight clips that no shipped
  model imitates yet. The README's results table is this command's output.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

#: The original RFC's mean residual torque on each clip (N·m, from frame 0, its checkpoints after
#: ~50 M samples). Its humanoid weighs 304 N, ours 578 N, so the table compares ours with the
#: original's scaled by :data:`WEIGHT_RATIO`.
ORIGINAL_TORQUE_NM: dict[str, float] = {
    "ballet1": 31.7, "ballet2": 20.9, "ballet3": 26.6, "backflip": 25.6, "cartwheel": 24.3,
    "jump_kick": 24.8, "side_flip": 24.1, "handspring": 24.0,
}
#: Our humanoid's weight over the original's (578 N / 304 N).
WEIGHT_RATIO = 578.0 / 304.0
#: Marker lines around the table in README.md.
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
_HEADER = (
    "| model | root-rel. mm | global mm | force N | torque N·m | success | samples | to completion | to must "
    "| orig. root-rel. | orig. global | orig. force | orig. torque × 1.9 |"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``results`` command to the ``rfc-gym`` parser."""
    p = subparsers.add_parser(
        "results",
        help="print the shipped policies' results beside the original RFC's (markdown)",
        description="One row per shipped model folder: frame-0 root-relative and global MPJPE, mean residual "
        "force and torque, success, samples and training time to the first completion and to the must-targets, "
        "beside the original RFC's numbers on the clip.",
    )
    p.add_argument("--models", type=Path, default=None, metavar="DIR",
                   help="folder of model folders (default: $RFC_GYM_MODELS_DIR or the source tree's models/)")
    p.set_defaults(func=cmd_results)


def _number(value: Any, digits: int = 1) -> str:
    return f"{float(value):.{digits}f}" if isinstance(value, (int, float)) and math.isfinite(value) else "—"


def _crossing(evaluation: dict[str, Any], key: str) -> str:
    first = (evaluation.get("first_crossed") or {}).get(key) if isinstance(evaluation, dict) else None
    if not first or first.get("samples") is None:
        return "—"
    minutes = f", {first['wall_s'] / 60:.0f} min" if isinstance(first.get("wall_s"), (int, float)) else ""
    return f"{first['samples'] / 1e6:.2f} M{minutes}"


def table_row(name: str, manifest: dict[str, Any]) -> str:
    """The markdown row of one shipped model (``name``: its folder)."""
    from rfc_gym.sb3.eval_callback import CLIP_TARGETS  # noqa: PLC0415

    frame0 = manifest["eval"]["results"]["frame0"]["aggregate"]
    clip = str(manifest.get("clip"))
    residual = not str(manifest.get("env_id", "")).endswith("NoResidual-v0")
    completed = frame0.get("completed_rate") == 1.0
    target = CLIP_TARGETS.get(clip)
    success = "yes" if frame0.get("success_rate") == 1.0 else "no"
    if success == "no" and target is not None and not target.needs_success:
        success = "no (not asked)"  # the heading-frame reward's clips: success is no target there
    ours = [
        _number(frame0.get("mpjpe_root_relative_mm")), _number(frame0.get("mpjpe_global_mm")),
        _number(frame0.get("residual_force_total_n")) if residual else "—",
        _number(frame0.get("residual_torque_mean_nm")) if residual else "—",
        success if completed else f"falls at frame {_number(frame0.get('num_frames'), 0)}",
        f"{manifest['num_timesteps'] / 1e6:.2f} M",
        _crossing(manifest.get("evaluation") or {}, "completes"),
        _crossing(manifest.get("evaluation") or {}, "must"),
    ]
    return "| " + " | ".join([name, *ours, *_original_cells(clip)]) + " |"


def _original_cells(clip: str) -> list[str]:
    """The original's root-relative and global MPJPE (mm), force (N) and torque × weight ratio
    (N·m, its own in brackets) on ``clip``; dashes for a clip outside its eight."""
    from rfc_gym.sb3.eval_callback import CLIP_TARGETS  # noqa: PLC0415

    target, torque = CLIP_TARGETS.get(clip), ORIGINAL_TORQUE_NM.get(clip)
    if target is None:
        return ["—"] * 4
    return [_number(target.root_relative_mm, 0), _number(target.global_mm, 0), _number(target.residual_force_n),
            f"{torque * WEIGHT_RATIO:.0f} ({torque})" if torque is not None else "—"]


def missing_row(clip: str) -> str:
    """The row of one of the original's clips that no shipped model imitates: its numbers alone."""
    return "| " + " | ".join([f"{clip}: no model yet", *["—"] * 8, *_original_cells(clip)]) + " |"


def results_table(models: Path) -> str:
    """The markdown table of every model folder under ``models`` (sorted by folder name), then a
    row for each of the original's clips that none of them imitates."""
    rows, clips = [], set()
    for manifest_path in sorted(models.glob("*/manifest.json")):
        try:
            manifest = json.loads(manifest_path.read_text())
            rows.append(table_row(manifest_path.parent.name, manifest))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{manifest_path} has no usable evaluation report ({exc!r}); re-package the model.") from exc
        if not str(manifest.get("env_id", "")).endswith("NoResidual-v0"):
            clips.add(manifest.get("clip"))
    if not rows:
        raise ValueError(f"no shipped models under {models} (folders with a manifest.json).")
    rows += [missing_row(clip) for clip in ORIGINAL_TORQUE_NM if clip not in clips]
    separator = "|" + "---|" * (_HEADER.count("|") - 1)
    return "\n".join([_HEADER, separator, *rows])


def cmd_results(args: argparse.Namespace) -> int:
    from rfc_gym.models import models_dir  # noqa: PLC0415

    print(results_table(args.models if args.models is not None else models_dir()))
    return 0
