"""``rfc-gym data``: list the clips and skeletons the package can find, fetch missing ones.

* ``rfc-gym data list [--data-dir DIR] [--json] [--check]``
* ``rfc-gym data fetch NAME... [--skeleton SS] [--data-dir DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from rfc_gym.mocap.clips import (
    CLIPS,
    DEFAULT_SKELETON,
    REFERENCE_FPS,
    ClipSource,
    asf_relpath,
    is_subject_id,
    resolve_clip,
    resolve_skeleton,
)
from rfc_gym.mocap.data import (
    OFFLINE_ENV,
    DownloadError,
    cache_root,
    data_roots,
    download_data_file,
    downloads_allowed,
    find_local_file,
)

#: Skeletons always listed besides the clips' own subjects: the two the project uses.
_LISTED_SKELETONS: tuple[str, ...] = ("01", DEFAULT_SKELETON)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``data`` command group to the ``rfc-gym`` parser."""
    group = subparsers.add_parser(
        "data",
        help="list and fetch CMU motion-capture clips",
        description="List the clips and skeletons rfc_gym can find, or download missing ones "
        "from mocap.cs.cmu.edu. Data roots, searched in order: --data-dir, $RFC_GYM_DATA_DIR, "
        f"the cache {cache_root()}.",
    )
    sub = group.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")

    p_list = sub.add_parser("list", help="show the clips and skeletons and whether they are present")
    p_list.add_argument("--data-dir", default=None, help="extra data root searched first")
    p_list.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p_list.add_argument(
        "--check",
        action="store_true",
        help="also build each present clip's reference motion and report its consistency checks",
    )
    p_list.set_defaults(func=cmd_list)

    p_fetch = sub.add_parser(
        "fetch",
        help="download missing clips (and skeletons) from mocap.cs.cmu.edu",
        description="Download each clip's .amc, its subject's .asf and the default skeleton into "
        "the cache (or --data-dir). Files already present in a data root are skipped.",
    )
    p_fetch.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"clip name ({', '.join(CLIPS)}) or CMU id such as 90_02",
    )
    p_fetch.add_argument(
        "--skeleton",
        default=None,
        metavar="SS",
        help=f"CMU subject id of the skeleton to fetch too (default {DEFAULT_SKELETON})",
    )
    p_fetch.add_argument("--data-dir", default=None, help="download here instead of the cache")
    p_fetch.set_defaults(func=cmd_fetch)

    from rfc_gym.cli.view_cmd import add_data_view  # `data view` lives with the other viewers

    add_data_view(sub)


# ----------------------------------------------------------------------------------- data list


def _clip_row(name: str, data_dir: str | None) -> tuple[dict[str, Any], ClipSource]:
    """Facts about one registry clip; reads the AMC (never downloads) to count frames."""
    source = resolve_clip(name, data_dir=data_dir)
    row: dict[str, Any] = {
        "name": source.name,
        "cmu_id": source.cmu_id,
        "subject": source.subject,
        "reward_kind": source.reward_kind,
        "present": source.amc_path is not None,
        "path": str(source.amc_path) if source.amc_path else None,
        "root": _root_of(source.amc_path, source.amc_relpath),
        "capture_fps": source.capture_fps,
        "segment": list(source.frames) if source.frames is not None else None,
        "amc_frames": None,
        "file_frames_30hz": None,
        "frames_30hz": None,
        "duration_s": None,
        "error": None,
    }
    if source.amc_path is not None:
        from rfc_gym.mocap.amc import read_amc  # lazy: parsing is only needed when files exist

        try:
            n_amc = int(read_amc(source.amc_path).num_frames)
            first, last, whole = source.segment_bounds(n_amc)
        except Exception as exc:  # a broken file (or a segment it lacks) is reported, not a crash
            row["error"] = str(exc)
        else:
            n30 = last - first + 1
            row["amc_frames"] = n_amc
            row["file_frames_30hz"] = whole
            row["frames_30hz"] = n30
            # Time from the first to the last reference frame: what a policy can track.
            row["duration_s"] = round(max(n30 - 1, 0) / REFERENCE_FPS, 3)
    return row, source


def _root_of(path: Path | None, rel: str | None) -> str | None:
    """The data root that holds ``path`` (= ``root / rel``)."""
    if path is None or rel is None:
        return None
    return str(path.parents[len(Path(rel).parts) - 1])


def _skeleton_rows(data_dir: str | None) -> list[dict[str, Any]]:
    subjects = list(dict.fromkeys([*_LISTED_SKELETONS, *(c.subject for c in CLIPS.values())]))
    rows = []
    for subject in sorted(subjects, key=int):
        rel = asf_relpath(subject)
        path = find_local_file(rel, data_dir=data_dir)
        rows.append(
            {
                "subject": subject,
                "default": subject == DEFAULT_SKELETON,
                "used_by": [c.name for c in CLIPS.values() if c.subject == subject],
                "present": path is not None,
                "path": str(path) if path else None,
                "root": _root_of(path, rel),
            }
        )
    return rows


def cmd_list(args: argparse.Namespace) -> int:
    """``rfc-gym data list``: exit code 0, or 1 when a present file fails to parse or a check fails."""
    roots = [str(r) for r in data_roots(args.data_dir)]
    clip_rows, sources = zip(*(_clip_row(name, args.data_dir) for name in CLIPS))
    skel_rows = _skeleton_rows(args.data_dir)
    status = 1 if any(r["error"] for r in clip_rows) else 0

    checks: dict[str, Any] | None = None
    if args.check:
        checks, check_status = _run_checks(sources, args.data_dir)
        status = max(status, check_status)

    if args.json:
        payload: dict[str, Any] = {
            "data_roots": roots,
            "default_skeleton": DEFAULT_SKELETON,
            "clips": list(clip_rows),
            "skeletons": skel_rows,
        }
        if checks is not None:
            payload["checks"] = checks
        print(json.dumps(payload, indent=2, default=str))
        return status

    console = Console()
    console.print("Data roots (searched in this order):")
    for root in roots:
        console.print(f"  {escape(root)}", highlight=False)

    table = Table(title=f"Clips: the original RFC segments, frames at {REFERENCE_FPS} Hz", box=box.SIMPLE_HEAD, pad_edge=False)
    for col, justify in (
        ("name", "left"),
        ("CMU id", "left"),
        ("fps", "right"),
        ("segment", "right"),
        ("frames", "right"),
        ("s", "right"),
        ("reward", "left"),
        ("present", "left"),
    ):
        table.add_column(col, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for r in clip_rows:
        frames = str(r["frames_30hz"]) if r["frames_30hz"] is not None else "-"
        duration = f"{r['duration_s']:.2f}" if r["duration_s"] is not None else "-"
        segment = f"{r['segment'][0]}–{r['segment'][1]}" if r["segment"] else "all"
        present = "yes" if r["present"] else "no"
        if r["error"]:
            frames, present = "unreadable", "broken"
        table.add_row(
            r["name"], r["cmu_id"], f"{r['capture_fps']:g}", segment, frames, duration, r["reward_kind"], present,
        )
    console.print(table)
    # Locations below the table rather than in a column: a path would not fit 80 columns.
    for root in dict.fromkeys(r["root"] for r in clip_rows if r["root"]):
        names = ", ".join(r["name"] for r in clip_rows if r["root"] == root)
        console.print(f"  found in {escape(root)}: {names}", highlight=False, soft_wrap=True)
    for r in clip_rows:
        if r["error"]:
            console.print(f"  {r['name']}: {escape(str(r['path']))}: {escape(r['error'])}", highlight=False, soft_wrap=True)

    skel = Table(title=f"Skeletons (default {DEFAULT_SKELETON})", box=box.SIMPLE_HEAD, pad_edge=False)
    for col in ("subject", "used by", "present"):
        skel.add_column(col, overflow="fold")
    for r in skel_rows:
        label = r["subject"] + (" (default)" if r["default"] else "")
        skel.add_row(label, ", ".join(r["used_by"]) or "-", "yes" if r["present"] else "no")
    console.print(skel)
    for r in skel_rows:
        if r["path"]:
            console.print(f"  {r['subject']}: {escape(r['path'])}", highlight=False, soft_wrap=True)

    if not all(r["present"] for r in clip_rows):
        console.print("Missing clips: run `rfc-gym data fetch NAME` or set RFC_GYM_DATA_DIR.")
    if checks is not None:
        _print_checks(console, checks)
    return status


# --------------------------------------------------------------------- data list --check
# The defects of the raw data and their repair (rfc_gym.mocap.reference.check_clip), per clip.

# check_clip key → column header (two tables, so that each fits 80 columns).
_CHECK_TABLES = {
    "Angles, spikes and flips": {
        "frames_30hz": "frames",
        "angles_out_of_range": "angles\nout of\nrange",
        "fixed_by_equivalent": "fixed\nby\nequiv.",
        "clipped": "clip-\nped",
        "max_clip_deg": "max\nclip\n(deg)",
        "spikes_repaired": "spikes\nfixed",
        "flips_repaired": "flips\nfixed",
        "max_hinge_speed_rad_s": "max\nhinge\nrad/s",
    },
    "Floor, balance and free fall": {
        "flight_accelerations": "flight COM\nacc. (m/s²)",
        "support_sole_height_max_m": "sole\nheight\nmax (m)",
        "support_sole_tilt_max_deg": "sole\ntilt\nmax (°)",
        "still_com_offset_max_m": "still COM\noff soles\n(m)",
        "penetration_max_m": "floor\npen.\n(m)",
        "lifted_frames": "lifted\nframes",
    },
}


def _cell(key: str, value: Any) -> str:
    if key == "flight_accelerations":
        return "no flight" if not value else ", ".join(f"{v:.1f}" for v in value)
    return str(value)


def _run_checks(sources: tuple[ClipSource, ...], data_dir: str | None) -> tuple[dict[str, Any], int]:
    from rfc_gym.mocap.reference import check_clip  # lazy: pulls in MuJoCo

    results: dict[str, Any] = {}
    status = 0
    for source in sources:
        if source.amc_path is None:
            results[source.name] = {"skipped": "amc file not present"}
            continue
        try:
            skeleton = resolve_skeleton(None, clip=source, data_dir=data_dir, download=False)
            results[source.name] = check_clip(source, skeleton)
        except Exception as exc:  # one failing clip must not hide the others' reports
            results[source.name] = {"error": f"{type(exc).__name__}: {exc}"}
            status = 1
    return results, status


def _print_checks(console: Console, checks: dict[str, Any]) -> None:
    for title, columns in _CHECK_TABLES.items():
        table = Table(title=f"{title} (rfc_gym/mocap/reference.py)", box=box.SIMPLE_HEAD, pad_edge=False)
        table.add_column("clip")
        for header in columns.values():
            table.add_column(header, justify="right")
        for name, report in checks.items():
            if "error" in report or "skipped" in report:
                table.add_row(escape(name), escape(str(report.get("error") or report.get("skipped"))))
                continue
            table.add_row(escape(name), *(escape(_cell(k, report.get(k, ""))) for k in columns))
        console.print(table)
    for name, report in checks.items():
        if report.get("free_fall_warning"):
            console.print(
                f"warning: {name}: a flight phase falls at {_cell('flight_accelerations', report['flight_accelerations'])}"
                " m/s², far from −9.81: is the capture rate right? (capture_fps=, 'data list' shows it)"
            )
    console.print(
        "Angles outside a joint's range are replaced by an equivalent Euler triple inside it where "
        "one exists, else clipped; one-frame glitches are interpolated away and flips that stay undone; the clip is placed on "
        "its supports and retargeted (flat soles, balance where the performer stood still); what "
        "still penetrates the floor is lifted by a smooth bump."
    )


# ---------------------------------------------------------------------------------- data fetch


def _fetch_plan(names: list[str], skeleton: str | None) -> list[str]:
    """Relative paths to fetch, in order, without duplicates."""
    rels: list[str] = []
    for name in names:
        source = resolve_clip(name)
        if source.amc_relpath is None:
            raise ValueError(
                f"{name!r} is a local file, there is nothing to fetch; give a clip name "
                f"({', '.join(CLIPS)}) or a CMU id such as 90_02"
            )
        rels.append(source.amc_relpath)
        if source.subject is not None:
            rels.append(asf_relpath(source.subject))
    subject = skeleton if skeleton is not None else DEFAULT_SKELETON
    if not is_subject_id(subject):
        raise ValueError(
            f"--skeleton {subject!r} is not a CMU subject id; use the two- or three-digit form of "
            f"the CMU file names, e.g. {DEFAULT_SKELETON!r} or '124'"
        )
    rels.append(asf_relpath(subject))
    return list(dict.fromkeys(rels))


def cmd_fetch(args: argparse.Namespace) -> int:
    """``rfc-gym data fetch``: exit code 0 when every file is present afterwards, else 1."""
    if not args.names and args.skeleton is None:
        print("rfc-gym data fetch: give at least one clip NAME or --skeleton SS", file=sys.stderr)
        return 1
    try:
        rels = _fetch_plan(args.names, args.skeleton)
    except (ValueError, FileNotFoundError) as exc:
        print(f"rfc-gym data fetch: {exc}", file=sys.stderr)
        return 1

    dest_root = Path(args.data_dir).expanduser() if args.data_dir else cache_root()
    failures = 0
    for rel in rels:
        local = find_local_file(rel, data_dir=args.data_dir)
        if local is not None:
            print(f"present  {rel}  ({local})")
            continue
        if not downloads_allowed(None):
            print(
                f"failed   {rel}: downloads are disabled by {OFFLINE_ENV}="
                f"{os.environ.get(OFFLINE_ENV)}; unset it to fetch",
                file=sys.stderr,
            )
            failures += 1
            continue
        try:
            path = download_data_file(rel, dest_root=dest_root)
        except (DownloadError, OSError) as exc:
            print(f"failed   {rel}: {exc}", file=sys.stderr)
            failures += 1
            continue
        print(f"fetched  {rel}  ({path}, {path.stat().st_size} bytes)")
    if failures:
        print(
            f"rfc-gym data fetch: {failures} of {len(rels)} file(s) could not be fetched. Check the "
            f"internet connection, or copy the files (CMU layout subjects/SS/...) into {dest_root} "
            "or a folder named in RFC_GYM_DATA_DIR.",
            file=sys.stderr,
        )
        return 1
    return 0
