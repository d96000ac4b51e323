"""Acclaim Skeleton File (ASF) reader, as the CMU Graphics Lab database writes it.

The ASF describes the skeleton in its rest pose, in the file's own units and axes:

* lengths are in ``1 / :units length`` inches (CMU: ``length 0.45``), so a value ``v`` is
  ``v / 0.45 × 0.0254`` metres — :attr:`Skeleton.length_to_m` holds that factor;
* the world is **Y-up** (CMU subjects face +z in the rest pose, left is +x);
* each bone has a unit ``direction`` (world frame, rest pose), a ``length``, and an ``axis``
  (Euler angles and their order) that defines the local frame C in which its AMC rotation is
  applied: the bone's rotation relative to its parent is C · M · C⁻¹, with M the AMC Euler
  rotation composed in the same order (for ``XYZ``: M = Rz · Ry · Rx, x applied first).

Nothing here converts axes or units: :mod:`rfc_gym.mocap.humanoid` does that, in one place.

What the reader refuses (each a :class:`~rfc_gym.mocap.errors.MocapFormatError` naming the file
and the line), so that no bad number reaches MuJoCo's compiler or a reference motion:

* numbers that are not finite (``nan``, ``inf``, ``1e400``), except the ``inf`` of an unbounded
  limit;
* a ``length`` unit outside [:data:`MIN_LENGTH_UNIT`, :data:`MAX_LENGTH_UNIT`] (CMU: 0.45), a
  mass unit ≤ 0;
* a bone length outside [:data:`MIN_BONE_LENGTH_M`, :data:`MAX_BONE_LENGTH_M`] once in metres
  (zero and negative included), a zero ``direction``;
* limits with lower > upper, a limit count different from the dof count, a dof listed twice, a
  translational or length dof (``tx ty tz l``) on a bone other than the root (no CMU skeleton has
  one, and the humanoid's bones are hinged), a root ``order`` that is not the six root dofs;
* a bone ``id`` that is not an integer, a bone named ``root`` or defined twice;
* a ``:hierarchy`` that is not a tree rooted at ``root``: a bone with two parents, ``root`` as a
  child, a cycle (named, with its line), a bone not reachable from the root.

A leading UTF-8 byte-order mark is ignored (in the AMC reader too).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rfc_gym.math3d import rot_x, rot_y, rot_z
from rfc_gym.mocap.errors import MocapFormatError

_ROTATION_DOFS = ("rx", "ry", "rz")
_VALID_DOFS = ("tx", "ty", "tz", "rx", "ry", "rz", "l")
_ROOT_DOFS = ("tx", "ty", "tz", "rx", "ry", "rz")
#: Accepted ``:units length`` values (file units per inch; CMU: 0.45). Outside this range the
#: skeleton would be microscopic or kilometres tall once in metres.
MIN_LENGTH_UNIT = 1e-3
MAX_LENGTH_UNIT = 1e3
#: Bone lengths accepted, metres. A human bone is 2–60 cm; below 1 mm MuJoCo refuses the
#: bone's capsule ("fromto points too close"), and the upper bound leaves room for other rigs.
MIN_BONE_LENGTH_M = 1e-3
MAX_BONE_LENGTH_M = 10.0
_INF_TOKENS = ("inf", "+inf", "-inf", "infinity", "+infinity", "-infinity")


@dataclass
class Bone:
    """One ASF bone, in the file's frame (Y-up) and units, angles converted to radians.

    :ivar direction: unit vector from the bone's start to its end, world frame, rest pose.
    :ivar length: bone length in file units (multiply by :attr:`Skeleton.length_to_m`).
    :ivar axis: Euler angles (rad) of the bone's local frame C, in :attr:`axis_order`.
    :ivar axis_order: order in which ``axis`` (and the AMC values) compose, e.g. ``"XYZ"``.
    :ivar dofs: the degrees of freedom present in AMC frames, in file order (``("rx", "rz")``).
    :ivar limits: (lower, upper) per dof, radians for rotations; ``None`` where unbounded.
    :ivar line: 1-based line of the bone's ``begin`` (for error messages downstream).
    """

    name: str
    id: int = -1
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis_order: str = "XYZ"
    dofs: tuple[str, ...] = ()
    limits: list[tuple[float | None, float | None]] = field(default_factory=list)
    parent: str | None = None
    children: list[str] = field(default_factory=list)
    line: int = 0

    @property
    def axis_matrix(self) -> np.ndarray:
        """C: rotation matrix of the bone's local frame (file frame, rest pose)."""
        return euler_matrix(self.axis, self.axis_order)


@dataclass
class Skeleton:
    """A parsed ASF file. ``bones`` includes ``"root"`` and keeps file order."""

    path: Path
    name: str
    length_to_m: float
    angle_unit: str
    mass_unit: float
    root_order: tuple[str, ...]
    root_axis_order: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict[str, Bone]

    def children(self, name: str) -> list[str]:
        return self.bones[name].children

    def depth_first(self) -> list[str]:
        """Bone names in depth-first order from the root (parents before children).

        :raises ValueError: the bones do not form a tree (a bone reached twice: a cycle or two
            parents). :func:`parse_asf` refuses such files; this guards hand-built skeletons.
        """
        order: list[str] = []
        seen: set[str] = set()
        stack = ["root"]
        while stack:
            name = stack.pop()
            if name in seen:
                raise ValueError(f"skeleton {self.path}: bone {name!r} is reached twice from the root (a cycle)")
            seen.add(name)
            order.append(name)
            stack.extend(reversed(self.bones[name].children))
        return order

    def rest_offsets_m(self) -> dict[str, np.ndarray]:
        """Each bone's start → end vector in metres, file frame (Y-up), rest pose."""
        return {
            n: b.direction * b.length * self.length_to_m for n, b in self.bones.items() if n != "root"
        }


def euler_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrix of Euler angles (rad) applied in ``order`` (``"XYZ"`` → Rz·Ry·Rx)."""
    mats = {"X": rot_x, "Y": rot_y, "Z": rot_z}
    out = np.eye(3)
    for ax, ang in zip(order.upper(), angles):
        out = mats[ax](ang) @ out
    return out


class _Lines:
    """Iterator over (line number, tokens) that skips blanks and ``#`` comments."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.items = []
        for i, raw in enumerate(text.splitlines(), start=1):
            s = raw.split("#", 1)[0].strip()
            if s:
                self.items.append((i, s))
        self.pos = 0

    def peek(self):
        return self.items[self.pos] if self.pos < len(self.items) else (None, None)

    def next(self):
        item = self.peek()
        self.pos += 1
        return item

    def error(self, line: int, problem: str) -> MocapFormatError:
        return MocapFormatError(self.path, line, problem)


def _floats(lines: _Lines, lineno: int, tokens: list[str], n: int | None = None, what: str = "") -> list[float]:
    """``tokens`` as finite floats (``n`` of them when given); else an error at ``lineno``."""
    try:
        vals = [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not is_float(t))
        raise lines.error(lineno, f"non-numeric value {bad!r} in {what or 'numeric field'}") from None
    if n is not None and len(vals) != n:
        raise lines.error(lineno, f"{what} needs {n} numbers, got {len(vals)}")
    for t, v in zip(tokens, vals):
        if not math.isfinite(v):
            raise lines.error(lineno, f"{what or 'numeric field'} value {t!r} is not a finite number")
    return vals


def read_text_file(path: Path, what: str) -> str:
    """The text of an ASF/AMC file (UTF-8, undecodable bytes replaced, a leading byte-order mark
    dropped: both readers treat a BOM alike)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except IsADirectoryError as exc:
        raise FileNotFoundError(f"cannot read {what} {path}: it is a directory, not a file") from exc
    except OSError as exc:
        raise FileNotFoundError(f"cannot read {what} {path}: {exc}") from exc
    return strip_bom(text)


def strip_bom(text: str) -> str:
    """``text`` without a leading U+FEFF byte-order mark."""
    return text[1:] if text.startswith("\ufeff") else text


def is_float(t: str) -> bool:
    """Whether ``t`` parses as a float (for error messages that name the bad token)."""
    try:
        float(t)
        return True
    except ValueError:
        return False


def read_asf(path: str | os.PathLike) -> Skeleton:
    """Parse an ASF file. Raises :class:`MocapFormatError` (file and line) on malformed input."""
    path = Path(path)
    return parse_asf(read_text_file(path, "ASF skeleton"), path)


def parse_asf(text: str, path: str | os.PathLike = "<string>") -> Skeleton:
    """Parse ASF ``text``; ``path`` is only used in error messages."""
    path = Path(path)
    lines = _Lines(path, strip_bom(text))
    if not lines.items:
        raise MocapFormatError(path, 0, "empty ASF file (no keywords found)")

    name = path.stem
    length_value, angle_unit, mass_unit = 1.0, "deg", 1.0
    root = Bone(name="root", dofs=("tx", "ty", "tz", "rx", "ry", "rz"))
    root_order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis = "XYZ"
    root_pos = np.zeros(3)
    root_ori = np.zeros(3)
    raw_bones: list[tuple[Bone, list[tuple[int, list[str]]]]] = []
    hierarchy: list[tuple[int, list[str]]] | None = None

    while lines.peek()[0] is not None:
        lineno, s = lines.next()
        if not s.startswith(":"):
            # Free text inside :documentation and similar sections.
            continue
        key, *rest = s.split()
        key = key.lower()
        if key == ":name" and rest:
            name = rest[0]
        elif key == ":units":
            while lines.peek()[1] is not None and not lines.peek()[1].startswith(":"):
                ln, us = lines.next()
                tok = us.split()
                if len(tok) != 2:
                    raise lines.error(ln, f"unit line needs 'name value', got {us!r}")
                if tok[0] == "length":
                    length_value = _floats(lines, ln, tok[1:], 1, "length unit")[0]
                    if not MIN_LENGTH_UNIT <= length_value <= MAX_LENGTH_UNIT:
                        raise lines.error(
                            ln, f"length unit {tok[1]} is outside [{MIN_LENGTH_UNIT:g}, {MAX_LENGTH_UNIT:g}] "
                            "(file units per inch; CMU files use 0.45)"
                        )
                elif tok[0] == "mass":
                    mass_unit = _floats(lines, ln, tok[1:], 1, "mass unit")[0]
                    if mass_unit <= 0:
                        raise lines.error(ln, f"mass unit must be > 0, got {tok[1]}")
                elif tok[0] == "angle":
                    if tok[1].lower() not in ("deg", "rad"):
                        raise lines.error(ln, f"angle unit must be 'deg' or 'rad', got {tok[1]!r}")
                    angle_unit = tok[1].lower()
        elif key == ":root":
            while lines.peek()[1] is not None and not lines.peek()[1].startswith(":"):
                ln, rs = lines.next()
                tok = rs.split()
                k = tok[0].lower()
                if k == "order":
                    root_order = tuple(t.lower() for t in tok[1:])
                    if sorted(root_order) != sorted(_ROOT_DOFS):
                        raise lines.error(
                            ln, f"root order must list each of {' '.join(d.upper() for d in _ROOT_DOFS)} once "
                            f"(in any order), got {' '.join(tok[1:]) or '(nothing)'}"
                        )
                elif k == "axis":
                    root_axis = _axis_order(lines, ln, tok[1] if len(tok) > 1 else "")
                elif k == "position":
                    root_pos = np.array(_floats(lines, ln, tok[1:], 3, "root position"))
                elif k == "orientation":
                    root_ori = np.array(_floats(lines, ln, tok[1:], 3, "root orientation"))
        elif key == ":bonedata":
            while lines.peek()[1] is not None and not lines.peek()[1].startswith(":"):
                ln, bs = lines.next()
                if bs.split()[0].lower() != "begin":
                    raise lines.error(ln, f"expected 'begin' of a bone, got {bs!r}")
                body: list[tuple[int, list[str]]] = []
                while True:
                    ln2, bs2 = lines.next()
                    if ln2 is None or bs2.startswith(":"):
                        raise lines.error(ln, "bone block opened here has no 'end'")
                    if bs2.split()[0].lower() == "end":
                        break
                    body.append((ln2, bs2.split()))
                raw_bones.append((Bone(name="", line=ln), body))
        elif key == ":hierarchy":
            hierarchy = []
            ln, hs = lines.next()
            if hs is None or hs.split()[0].lower() != "begin":
                raise lines.error(ln or lineno, "':hierarchy' must be followed by 'begin'")
            while True:
                ln, hs = lines.next()
                if ln is None or hs.startswith(":"):
                    raise lines.error(lineno, "':hierarchy' has no 'end'")
                if hs.split()[0].lower() == "end":
                    break
                hierarchy.append((ln, hs.split()))

    to_rad = math.pi / 180.0 if angle_unit == "deg" else 1.0
    bones: dict[str, Bone] = {"root": root}
    length_to_m = 0.0254 / length_value
    ids: dict[int, str] = {}
    for bone, body in raw_bones:
        _fill_bone(lines, bone, body, to_rad, length_to_m)
        if bone.name == "root":
            raise lines.error(bone.line, "a bone may not be named 'root' (the ':root' section defines it)")
        if bone.name in bones:
            raise lines.error(bone.line, f"bone {bone.name!r} defined twice (first at line {bones[bone.name].line})")
        if bone.id in ids:
            raise lines.error(bone.line, f"bone {bone.name!r} has id {bone.id}, already used by bone {ids[bone.id]!r}")
        if bone.id >= 0:
            ids[bone.id] = bone.name
        bones[bone.name] = bone

    if hierarchy is None:
        raise MocapFormatError(path, 0, "missing ':hierarchy' section (bones are not connected)")
    parent_line: dict[str, int] = {}
    for ln, tok in hierarchy:
        parent, kids = tok[0], tok[1:]
        if parent not in bones:
            raise lines.error(ln, f"hierarchy names unknown bone {parent!r}")
        for kid in kids:
            if kid not in bones:
                raise lines.error(ln, f"hierarchy names unknown bone {kid!r}")
            if kid == "root":
                raise lines.error(ln, f"'root' is listed as a child of {parent!r}; the root has no parent")
            if kid == parent:
                raise lines.error(ln, f"bone {kid!r} is listed as its own child (a cycle)")
            if bones[kid].parent is not None:
                raise lines.error(
                    ln, f"bone {kid!r} has two parents: {bones[kid].parent!r} (line {parent_line[kid]}) and {parent!r}"
                )
            bones[kid].parent = parent
            parent_line[kid] = ln
            bones[parent].children.append(kid)
    orphans = [n for n, b in bones.items() if n != "root" and b.parent is None]
    if orphans:
        first = bones[orphans[0]].line
        raise lines.error(first, f"bones not in ':hierarchy': {', '.join(orphans)}")
    _check_tree(lines, bones, parent_line)

    root.axis_order = root_axis
    return Skeleton(
        path=path,
        name=name,
        length_to_m=length_to_m,
        angle_unit=angle_unit,
        mass_unit=mass_unit,
        root_order=root_order,
        root_axis_order=root_axis,
        root_position=root_pos,
        root_orientation=root_ori * to_rad,
        bones=bones,
    )


def _check_tree(lines: _Lines, bones: dict[str, Bone], parent_line: dict[str, int]) -> None:
    """Every bone reachable from ``root`` (each has one parent, so the graph is then a tree).

    A bone that is not reachable sits on a parent chain that never reaches the root, i.e. one
    that loops: the error names that cycle and the hierarchy line closing it. Iterative, and
    each bone is visited once, so no input can make it loop.
    """
    reached: set[str] = set()
    stack = ["root"]
    while stack:
        name = stack.pop()
        if name not in reached:
            reached.add(name)
            stack.extend(bones[name].children)
    unreachable = [n for n in bones if n not in reached]
    if not unreachable:
        return
    # Follow parents from the first unreachable bone until a bone repeats: that is the cycle.
    chain: list[str] = []
    name: str | None = unreachable[0]
    while name is not None and name not in chain:
        chain.append(name)
        name = bones[name].parent
    cycle = chain[chain.index(name):] if name is not None else chain
    ln = max(parent_line.get(n, 0) for n in cycle)
    loop = " → ".join(list(reversed(cycle)) + [cycle[-1]])
    raise lines.error(
        ln, f"':hierarchy' has a cycle {loop} that never reaches 'root'; unreachable bones: {', '.join(unreachable)}"
    )


def _axis_order(lines: _Lines, ln: int, tok: str) -> str:
    order = tok.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise lines.error(ln, f"axis order must be a permutation of XYZ, got {tok!r}")
    return order


def _fill_bone(
    lines: _Lines, bone: Bone, body: list[tuple[int, list[str]]], to_rad: float, length_to_m: float
) -> None:
    i = 0
    seen: dict[str, int] = {}  # key → line, for keys that may appear once
    while i < len(body):
        ln, tok = body[i]
        k = tok[0].lower()
        if k in ("id", "name", "direction", "length", "axis", "dof", "limits"):
            if k in seen:
                raise lines.error(ln, f"bone {bone.name or '(unnamed)'!r} has a second {k!r} line (first at line {seen[k]})")
            seen[k] = ln
        if k == "id":
            if len(tok) != 2 or not tok[1].lstrip("+-").isdigit() or int(tok[1]) < 0:
                raise lines.error(ln, f"bone 'id' needs one non-negative integer, got {' '.join(tok[1:]) or '(nothing)'!r}")
            bone.id = int(tok[1])
        elif k == "name":
            if len(tok) != 2:
                raise lines.error(ln, "bone 'name' needs exactly one word")
            bone.name = tok[1]
        elif k == "direction":
            d = np.array(_floats(lines, ln, tok[1:], 3, "direction"))
            # Scale by the largest component first: the norm of (1e300, 1e300, 0) would overflow.
            big = float(np.abs(d).max())
            if big == 0.0:
                raise lines.error(ln, f"bone {bone.name or '(unnamed)'!r} has a zero direction; it needs a non-zero unit vector")
            d = d / big
            bone.direction = d / np.linalg.norm(d)
        elif k == "length":
            bone.length = _floats(lines, ln, tok[1:], 1, "length")[0]
            metres = bone.length * length_to_m
            if not MIN_BONE_LENGTH_M <= metres <= MAX_BONE_LENGTH_M:
                raise lines.error(
                    ln, f"bone {bone.name or '(unnamed)'!r} length {tok[1]} ({metres:.3g} m) must be between "
                    f"{MIN_BONE_LENGTH_M:g} m and {MAX_BONE_LENGTH_M:g} m"
                )
        elif k == "axis":
            if len(tok) != 5:
                raise lines.error(ln, "bone 'axis' needs three angles and an order, e.g. 'axis 0 0 20 XYZ'")
            bone.axis = np.array(_floats(lines, ln, tok[1:4], 3, "axis")) * to_rad
            bone.axis_order = _axis_order(lines, ln, tok[4])
        elif k == "dof":
            dofs = tuple(t.lower() for t in tok[1:])
            bad = [t for t in dofs if t not in _VALID_DOFS]
            if bad or not dofs:
                raise lines.error(ln, f"unknown dof {bad[0] if bad else '(none)'!r}; valid: {' '.join(_VALID_DOFS)}")
            repeated = sorted({d for d in dofs if dofs.count(d) > 1})
            if repeated:
                raise lines.error(ln, f"dof {', '.join(repeated)} listed twice in {' '.join(tok[1:])!r}")
            moving = [d for d in dofs if d not in _ROTATION_DOFS]
            if moving:
                raise lines.error(
                    ln, f"bone {bone.name or '(unnamed)'!r} has translational/length dof {', '.join(moving)}; only the "
                    "root translates (CMU skeletons give other bones rx ry rz only, and the humanoid hinges them)"
                )
            bone.dofs = dofs
        elif k == "limits":
            # One "(lo hi)" pair per dof; the pairs may span several lines. Each token keeps its
            # line number so an error points at the line of the faulty pair.
            toks: list[tuple[int, str]] = [(ln, t) for t in " ".join(tok[1:]).replace("(", " ( ").replace(")", " ) ").split()]
            last_ln = ln
            while sum(t == "(" for _, t in toks) < len(bone.dofs) and i + 1 < len(body) and body[i + 1][1][0].startswith("("):
                i += 1
                last_ln = body[i][0]
                toks += [(last_ln, t) for t in " ".join(body[i][1]).replace("(", " ( ").replace(")", " ) ").split()]
            limits = []
            j = 0
            while j < len(toks):
                pair_ln = toks[j][0]
                if toks[j][1] != "(" or j + 3 >= len(toks) or toks[j + 3][1] != ")":
                    text = " ".join(t for ln, t in toks if ln == pair_ln)
                    raise lines.error(pair_ln, f"malformed limits {text!r}; expected '(lo hi)' per dof")
                lim = []
                for tln, t in toks[j + 1 : j + 3]:
                    if t.lower() in _INF_TOKENS:
                        lim.append(float(t))  # an unbounded side (only ±inf is a legal non-finite)
                    else:
                        lim.append(_floats(lines, tln, [t], 1, "limits")[0])
                lo, hi = lim
                if not lo <= hi or lo == math.inf or hi == -math.inf:
                    raise lines.error(pair_ln, f"limits ({toks[j + 1][1]} {toks[j + 2][1]}): the lower limit must be ≤ the upper one")
                limits.append((None if lo == -math.inf else lo, None if hi == math.inf else hi))
                j += 4
            if len(limits) != len(bone.dofs):
                raise lines.error(last_ln, f"bone {bone.name!r} has {len(bone.dofs)} dofs but {len(limits)} limits")
            for d, (lo, hi) in zip(bone.dofs, limits):
                scale = to_rad if d in _ROTATION_DOFS else 1.0
                bone.limits.append((None if lo is None else lo * scale, None if hi is None else hi * scale))
        # Other keys (bodymass, cofmass, ...) are legal Acclaim but unused here.
        i += 1
    if not bone.name:
        raise lines.error(bone.line, "bone block has no 'name'")
    if "direction" not in seen or "length" not in seen:
        raise lines.error(bone.line, f"bone {bone.name!r} needs both 'direction' and 'length'")
    if "limits" in seen and "dof" in seen and seen["limits"] < seen["dof"]:
        raise lines.error(seen["limits"], f"bone {bone.name!r}: 'limits' must come after 'dof'")
    if bone.dofs and not bone.limits:
        bone.limits = [(None, None)] * len(bone.dofs)
