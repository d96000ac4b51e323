"""Acclaim Motion Capture (AMC) reader.

An AMC file holds numbered frames (CMU: 120 Hz); each frame lists ``bone v1 v2 ...`` lines with
one value per dof of that bone, in the ASF's dof order. Values are raw: root translations in the
ASF's length units, rotations in degrees when the header says ``:DEGREES`` (else radians). The
conversion to metres, radians and MuJoCo coordinates happens in :mod:`rfc_gym.mocap.reference`.

What the reader refuses (a :class:`~rfc_gym.mocap.errors.MocapFormatError` naming the file and
the line): a value that is not a finite number or exceeds :data:`MAX_ABS_VALUE` in magnitude; a
frame-number line that is not a positive integer (``-2``, ``2.0``), or frame numbers that do not
count up by one from the first; a bone twice in one frame, an unknown bone, a wrong value count;
an incomplete frame; no ``root`` data; and, when a skeleton is given, a skeleton bone with dofs
that no frame mentions (it would otherwise be silently held at zero angles). A leading UTF-8
byte-order mark is ignored, as in the ASF reader.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfc_gym.mocap.asf import is_float, read_text_file, strip_bom
from rfc_gym.mocap.errors import MocapFormatError

CMU_FRAME_RATE_HZ = 120.0
#: Largest accepted |value| (file length units or degrees/radians). CMU values stay under ~10³
#: (root translations of a few metres, rotations of a few turns); 10⁵ is ~5.6 km or ~280 turns,
#: far beyond any capture, and keeps every later product (× 30 Hz, squares) finite.
MAX_ABS_VALUE = 1e5


@dataclass
class AMCMotion:
    """A parsed AMC file.

    :ivar values: bone name → array (num_frames, num_dofs) of raw values (see module docstring).
    :ivar degrees: True when rotations are in degrees (``:DEGREES``), False for radians.
    :ivar frame_rate: frames per second of the file (CMU: 120).
    :ivar frame_numbers: the frame numbers as written (CMU: 1, 2, ...).
    """

    path: Path
    values: dict[str, np.ndarray]
    degrees: bool
    frame_numbers: np.ndarray
    frame_rate: float = CMU_FRAME_RATE_HZ

    @property
    def num_frames(self) -> int:
        return len(self.frame_numbers)


def read_amc(path: str | os.PathLike, skeleton=None) -> AMCMotion:
    """Parse an AMC file.

    :param skeleton: optional :class:`~rfc_gym.mocap.asf.Skeleton`; when given, every bone must
        exist in it and carry exactly as many values as it has dofs.
    :raises MocapFormatError: naming the file and line of the first problem.
    """
    path = Path(path)
    return parse_amc(read_text_file(path, "AMC motion"), path, skeleton)


def parse_amc(text: str, path: str | os.PathLike = "<string>", skeleton=None) -> AMCMotion:
    """Parse AMC ``text``; ``path`` is only used in error messages (see :func:`read_amc`)."""
    path = Path(path)
    degrees = False
    frames: list[int] = []
    # Per frame, the raw lines (bone -> (lineno, tokens)), parsed into arrays at the end.
    per_frame: list[dict[str, tuple[int, list[str]]]] = []
    frame_lines: list[int] = []
    current: dict[str, tuple[int, list[str]]] | None = None
    for lineno, raw in enumerate(strip_bom(text).splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            kw = s.split()[0].upper()
            if kw == ":DEGREES":
                degrees = True
            elif kw == ":RADIANS":
                degrees = False
            continue
        tok = s.split()
        if len(tok) == 1 and (is_float(tok[0]) or tok[0].lstrip("+-").isdigit()):
            # A line holding one number is a frame number: a positive integer, one more than the last.
            if not tok[0].isdigit() or int(tok[0]) < 1:
                raise MocapFormatError(path, lineno, f"frame number {tok[0]!r} is not a positive integer")
            number = int(tok[0])
            if frames and number != frames[-1] + 1:
                raise MocapFormatError(
                    path, lineno, f"frame number {number} follows frame {frames[-1]} (line {frame_lines[-1]}); "
                    "frames must be numbered consecutively"
                )
            current = {}
            per_frame.append(current)
            frames.append(number)
            frame_lines.append(lineno)
            continue
        if current is None:
            raise MocapFormatError(path, lineno, f"bone data {tok[0]!r} before the first frame number")
        if tok[0] in current:
            raise MocapFormatError(
                path, lineno, f"bone {tok[0]!r} appears twice in frame {frames[-1]} (first at line {current[tok[0]][0]})"
            )
        current[tok[0]] = (lineno, tok[1:])

    if not per_frame:
        raise MocapFormatError(path, 0, "empty AMC file: no frames found")

    # The first frame defines the bone set and value counts (or the skeleton does).
    if skeleton is not None:
        expected = {n: len(b.dofs) for n, b in skeleton.bones.items() if b.dofs}
    else:
        expected = {b: len(v[1]) for b, v in per_frame[0].items()}
    names = list(per_frame[0])
    for b in names:
        if b not in expected:
            known = ", ".join(sorted(expected))
            raise MocapFormatError(path, per_frame[0][b][0], f"unknown bone {b!r} (skeleton bones with dofs: {known})")
    # Every bone must come with data: a bone no frame mentions would silently keep zero angles.
    required = list(expected) if skeleton is not None else ["root"]
    absent = [b for b in required if b not in per_frame[0]]
    if absent:
        where = f"skeleton {skeleton.path}" if skeleton is not None else "the motion"
        raise MocapFormatError(
            path, frame_lines[0], f"frame {frames[0]} has no data for bone(s) {', '.join(absent)} of {where}; "
            "every frame must list every bone with dofs (and 'root')"
        )

    values = {b: np.empty((len(per_frame), expected[b])) for b in names}
    for fi, frame in enumerate(per_frame):
        if len(frame) != len(names) or any(b not in frame for b in names):
            missing = [b for b in names if b not in frame]
            extra = [b for b in frame if b not in values]
            if extra:
                ln = frame[extra[0]][0]
                raise MocapFormatError(path, ln, f"unknown bone {extra[0]!r} in frame {frames[fi]}")
            # A truncated last frame ends mid-way: point at its last line (or its number line).
            last_ln = max((v[0] for v in frame.values()), default=frame_lines[fi])
            raise MocapFormatError(
                path, last_ln, f"frame {frames[fi]} is incomplete: missing bones {', '.join(missing)}"
            )
        for b in names:
            ln, toks = frame[b]
            if len(toks) != expected[b]:
                raise MocapFormatError(
                    path, ln, f"bone {b!r} needs {expected[b]} values, got {len(toks)}"
                )
            try:
                row = [float(t) for t in toks]
            except ValueError:
                bad = next(t for t in toks if not is_float(t))
                raise MocapFormatError(path, ln, f"non-numeric value {bad!r} for bone {b!r}") from None
            values[b][fi] = row
    # Range check on the arrays (one pass each); the first offending line in file order is reported.
    bad_lines = []
    for b in names:
        bad = ~(np.abs(values[b]) <= MAX_ABS_VALUE)  # also True for nan
        if bad.any():
            fi, col = np.argwhere(bad)[0]
            bad_lines.append((per_frame[fi][b][0], b, per_frame[fi][b][1][col]))
    if bad_lines:
        ln, b, t = min(bad_lines)
        raise MocapFormatError(path, ln, f"value {t!r} for bone {b!r} is not a finite number of magnitude ≤ {MAX_ABS_VALUE:g}")
    return AMCMotion(path=path, values=values, degrees=degrees, frame_numbers=np.array(frames))
