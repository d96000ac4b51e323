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
        """Bone names in depth-first order from the root (parents before children)."""
        order: list[str] = []
        stack = ["root"]
        while stack:
            name = stack.pop()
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
    try:
        vals = [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not is_float(t))
        raise lines.error(lineno, f"non-numeric value {bad!r} in {what or 'numeric field'}") from None
    if n is not None and len(vals) != n:
        raise lines.error(lineno, f"{what} needs {n} numbers, got {len(vals)}")
    return vals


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
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise FileNotFoundError(f"cannot read ASF skeleton {path}: {exc}") from exc
    return parse_asf(text, path)


def parse_asf(text: str, path: str | os.PathLike = "<string>") -> Skeleton:
    """Parse ASF ``text``; ``path`` is only used in error messages."""
    path = Path(path)
    lines = _Lines(path, text)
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
                    if length_value <= 0:
                        raise lines.error(ln, "length unit must be positive")
                elif tok[0] == "mass":
                    mass_unit = _floats(lines, ln, tok[1:], 1, "mass unit")[0]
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
                    bad = [t for t in root_order if t not in _VALID_DOFS]
                    if bad or len(root_order) != 6:
                        raise lines.error(ln, f"root order must list 6 of {_VALID_DOFS}, got {tok[1:]}")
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
    for bone, body in raw_bones:
        _fill_bone(lines, bone, body, to_rad)
        if bone.name in bones:
            raise lines.error(bone.line, f"bone {bone.name!r} defined twice")
        bones[bone.name] = bone

    if hierarchy is None:
        raise MocapFormatError(path, 0, "missing ':hierarchy' section (bones are not connected)")
    for ln, tok in hierarchy:
        parent, kids = tok[0], tok[1:]
        if parent not in bones:
            raise lines.error(ln, f"hierarchy names unknown bone {parent!r}")
        for kid in kids:
            if kid not in bones:
                raise lines.error(ln, f"hierarchy names unknown bone {kid!r}")
            if bones[kid].parent is not None:
                raise lines.error(ln, f"bone {kid!r} has two parents")
            bones[kid].parent = parent
            bones[parent].children.append(kid)
    orphans = [n for n, b in bones.items() if n != "root" and b.parent is None]
    if orphans:
        first = bones[orphans[0]].line
        raise lines.error(first, f"bones not in ':hierarchy': {', '.join(orphans)}")

    root.axis_order = root_axis
    return Skeleton(
        path=path,
        name=name,
        length_to_m=0.0254 / length_value,
        angle_unit=angle_unit,
        mass_unit=mass_unit,
        root_order=root_order,
        root_axis_order=root_axis,
        root_position=root_pos,
        root_orientation=root_ori * to_rad,
        bones=bones,
    )


def _axis_order(lines: _Lines, ln: int, tok: str) -> str:
    order = tok.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise lines.error(ln, f"axis order must be a permutation of XYZ, got {tok!r}")
    return order


def _fill_bone(lines: _Lines, bone: Bone, body: list[tuple[int, list[str]]], to_rad: float) -> None:
    i = 0
    seen_dir = seen_len = False
    while i < len(body):
        ln, tok = body[i]
        k = tok[0].lower()
        if k == "id":
            bone.id = int(_floats(lines, ln, tok[1:], 1, "id")[0])
        elif k == "name":
            if len(tok) != 2:
                raise lines.error(ln, "bone 'name' needs exactly one word")
            bone.name = tok[1]
        elif k == "direction":
            d = np.array(_floats(lines, ln, tok[1:], 3, "direction"))
            n = np.linalg.norm(d)
            # Bones of zero length may carry a zero direction; keep them as is.
            bone.direction = d / n if n > 0 else d
            seen_dir = True
        elif k == "length":
            bone.length = _floats(lines, ln, tok[1:], 1, "length")[0]
            seen_len = True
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
                    text = " ".join(t for l, t in toks if l == pair_ln)
                    raise lines.error(pair_ln, f"malformed limits {text!r}; expected '(lo hi)' per dof")
                lim = []
                for tln, t in toks[j + 1 : j + 3]:
                    if t.lower() in ("inf", "-inf", "+inf"):
                        lim.append(None)
                    else:
                        lim.append(_floats(lines, tln, [t], 1, "limits")[0])
                limits.append(tuple(lim))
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
    if not (seen_dir and seen_len):
        raise lines.error(bone.line, f"bone {bone.name!r} needs both 'direction' and 'length'")
    if bone.dofs and not bone.limits:
        bone.limits = [(None, None)] * len(bone.dofs)
