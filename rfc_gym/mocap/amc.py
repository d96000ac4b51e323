"""Acclaim Motion Capture (AMC) reader.

An AMC file holds numbered frames (CMU: 120 Hz); each frame lists ``bone v1 v2 ...`` lines with
one value per dof of that bone, in the ASF's dof order. Values are raw: root translations in the
ASF's length units, rotations in degrees when the header says ``:DEGREES`` (else radians). The
conversion to metres, radians and MuJoCo coordinates happens in :mod:`rfc_gym.mocap.reference`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfc_gym.mocap.asf import is_float
from rfc_gym.mocap.errors import MocapFormatError

CMU_FRAME_RATE_HZ = 120.0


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

    @property
    def bone_names(self) -> list[str]:
        return list(self.values)


def read_amc(path: str | os.PathLike, skeleton=None) -> AMCMotion:
    """Parse an AMC file.

    :param skeleton: optional :class:`~rfc_gym.mocap.asf.Skeleton`; when given, every bone must
        exist in it and carry exactly as many values as it has dofs.
    :raises MocapFormatError: naming the file and line of the first problem.
    """
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise FileNotFoundError(f"cannot read AMC motion {path}: {exc}") from exc
    return parse_amc(text, path, skeleton)


def parse_amc(text: str, path: str | os.PathLike = "<string>", skeleton=None) -> AMCMotion:
    path = Path(path)
    degrees = False
    frames: list[int] = []
    # Per frame, the raw lines (bone -> (lineno, tokens)), parsed into arrays at the end.
    per_frame: list[dict[str, tuple[int, list[str]]]] = []
    frame_lines: list[int] = []
    current: dict[str, tuple[int, list[str]]] | None = None
    for lineno, raw in enumerate(text.splitlines(), start=1):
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
        if len(tok) == 1 and tok[0].isdigit():
            current = {}
            per_frame.append(current)
            frames.append(int(tok[0]))
            frame_lines.append(lineno)
            continue
        if current is None:
            raise MocapFormatError(path, lineno, f"bone data {tok[0]!r} before the first frame number")
        if tok[0] in current:
            raise MocapFormatError(path, lineno, f"bone {tok[0]!r} appears twice in frame {frames[-1]}")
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
                values[b][fi] = [float(t) for t in toks]
            except ValueError:
                bad = next(t for t in toks if not is_float(t))
                raise MocapFormatError(path, ln, f"non-numeric value {bad!r} for bone {b!r}") from None
    return AMCMotion(path=path, values=values, degrees=degrees, frame_numbers=np.array(frames))

