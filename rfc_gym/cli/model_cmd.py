"""``rfc-gym model``: inspect and export the MuJoCo humanoid built from an ASF skeleton.

* ``rfc-gym model export --out humanoid.xml [--skeleton PATH_OR_ID] [--actuator position|motor]
  [--data-dir DIR]``

The MJCF is written atomically and loaded back with MuJoCo before the command reports success;
the humanoid's physical table (joints, gains, torque limits, masses, collision pairs) is printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from rfc_gym.cli.checks import out_file
from rfc_gym.mocap.clips import DEFAULT_SKELETON

#: Actuator kinds ``build_humanoid`` knows (see :func:`rfc_gym.mocap.humanoid.build_humanoid`).
ACTUATOR_KINDS: tuple[str, ...] = ("position", "motor")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``model`` command group to the ``rfc-gym`` parser."""
    group = subparsers.add_parser(
        "model",
        help="export and inspect the MuJoCo humanoid",
        description="Build the MuJoCo humanoid from a CMU ASF skeleton and export it as MJCF.",
    )
    sub = group.add_subparsers(dest="model_command", required=True, metavar="SUBCOMMAND")

    p_export = sub.add_parser(
        "export",
        help="write the humanoid as an MJCF file and print its joint / body table",
        description="Build the humanoid, write its MJCF atomically, check that MuJoCo loads it "
        "back, and print joints (axes, ranges, gains, torque limits), bodies and masses, totals "
        "and which body pairs may collide.",
    )
    p_export.add_argument("--out", required=True, type=out_file(".xml"), metavar="PATH",
                          help="MJCF file to write, e.g. humanoid.xml")
    p_export.add_argument(
        "--skeleton",
        default=None,
        metavar="PATH_OR_ID",
        help=f"ASF file or CMU subject id (default: {DEFAULT_SKELETON})",
    )
    p_export.add_argument(
        "--actuator",
        choices=ACTUATOR_KINDS,
        default="position",
        help="'position': PD servos (kp, kd) in MuJoCo; 'motor': torque motors for stable PD "
        "(default: position)",
    )
    p_export.add_argument("--data-dir", default=None, help="extra data root searched first")
    p_export.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    """``rfc-gym model export``: exit code 0 when the MJCF was written and loads back, else 1."""
    # Lazy imports: building the parser for ``rfc-gym --help`` should not load MuJoCo.
    import mujoco

    from rfc_gym._atomic import atomic_write_text
    from rfc_gym.mocap.asf import read_asf
    from rfc_gym.mocap.clips import resolve_skeleton
    from rfc_gym.mocap.humanoid import build_humanoid

    if Path(args.out).suffix.lower() != ".xml":
        raise ValueError(f"--out {args.out}: the file written is MJCF XML; name it e.g. {Path(args.out).with_suffix('.xml')}")
    skel_path = resolve_skeleton(args.skeleton, data_dir=args.data_dir)
    skeleton = read_asf(skel_path)
    hum = build_humanoid(skeleton, actuator=args.actuator)
    xml = hum.spec.to_xml()

    # Check the XML before writing it, so a file that MuJoCo cannot read never lands at --out.
    try:
        loaded = mujoco.MjModel.from_xml_string(xml)
    except Exception as exc:  # mujoco raises ValueError; anything else is as fatal
        print(f"rfc-gym model export: the generated MJCF does not load back: {exc}", file=sys.stderr)
        return 1
    if (loaded.nq, loaded.nv, loaded.nbody) != (hum.model.nq, hum.model.nv, hum.model.nbody):
        print(
            "rfc-gym model export: the MJCF loads back with different sizes "
            f"(nq {loaded.nq} vs {hum.model.nq}, nv {loaded.nv} vs {hum.model.nv}, "
            f"nbody {loaded.nbody} vs {hum.model.nbody})",
            file=sys.stderr,
        )
        return 1

    out = Path(args.out).expanduser()
    atomic_write_text(out, xml)
    print_humanoid(hum, Console())
    Console().print(
        f"wrote {escape(str(out))} (skeleton {escape(str(skel_path))}, actuator {args.actuator}); "
        "MuJoCo loads it back",
        highlight=False,
    )
    return 0


def print_humanoid(hum, console: Console) -> None:
    """Print the humanoid's joint, body, totals and collision tables."""
    from rfc_gym.mocap.humanoid import humanoid_table

    joints, bodies = humanoid_table(hum)

    # Fits 80 columns (a terminal's default, and what rich uses when stdout is not one): units go
    # in the title, the bone is the joint name's prefix, and the axis is three plain numbers.
    jt = Table(
        title=f"Joints ({len(joints)} hinges, qpos[7 + i] in this order; axis: world, rest pose; "
        "kp N·m/rad, kd N·m·s/rad, torque limit N·m; src: from the ASF or added)",
        box=box.SIMPLE_HEAD, pad_edge=False,
    )
    for col, justify in (
        ("joint", "left"), ("axis", "left"), ("range (deg)", "right"), ("src", "left"),
        ("kp", "right"), ("kd", "right"), ("limit", "right"),
    ):
        jt.add_column(col, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for j in joints:
        rng = "free" if j["range_deg"] is None else f"{j['range_deg'][0]:.0f} … {j['range_deg'][1]:.0f}"
        axis = " ".join(f"{a:+.2f}" for a in j["axis"])
        jt.add_row(
            j["joint"], axis, rng, "asf" if j["from_asf"] else "added",
            f"{j['kp']:g}", f"{j['kd']:g}", f"{j['torque_limit']:g}",
        )
    console.print(jt)

    bt = Table(title="Bodies")
    bt.add_column("body")
    bt.add_column("parent")
    bt.add_column("mass (kg)", justify="right")
    model = hum.model
    for i, row in enumerate(bodies, start=1):
        parent = int(model.body_parentid[i])
        parent_name = "world" if parent == 0 else hum.bodies[parent - 1]
        bt.add_row(row["body"], parent_name, f"{row['mass_kg']:.3f}")
    console.print(bt)

    tt = Table(title="Totals")
    tt.add_column("item")
    tt.add_column("value", justify="right")
    for item, value in (
        ("DoF (nv)", str(model.nv)),
        ("qpos size (nq)", str(model.nq)),
        ("hinges", str(hum.num_hinges)),
        ("actuators", str(model.nu)),
        ("bodies (world excluded)", str(len(hum.bodies))),
        ("geoms (ground included)", str(model.ngeom)),
        ("total mass (kg)", f"{hum.total_mass:.2f}"),
        ("timestep (s)", f"{model.opt.timestep:.6f}"),
        ("actuator", hum.actuator),
    ):
        tt.add_row(item, value)
    console.print(tt)

    ct = Table(
        title=f"Self-collision: {len(hum.collision_pairs)} body pairs may collide "
        f"({len(hum.excluded_pairs)} excluded); every body collides with the ground"
    )
    ct.add_column("body")
    ct.add_column("may collide with")
    partners: dict[str, list[str]] = {b: [] for b in hum.bodies}
    for a, b in hum.collision_pairs:
        partners[a].append(b)
    for body, others in partners.items():
        if others:
            ct.add_row(body, ", ".join(others))
    if not hum.collision_pairs:
        ct.add_row("-", "self-collision is off")
    console.print(ct)
