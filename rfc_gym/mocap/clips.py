"""Named motion clips, CMU ids and skeleton choice.

A *clip spec* is what a user types (``gym.make(..., clip=SPEC)``, ``rfc-gym data fetch SPEC``):

* a registry name from :data:`CLIPS`, e.g. ``"cartwheel"``;
* any CMU motion id, ``SUBJECT_TRIAL`` exactly as the CMU file names spell it: two-digit,
  zero-padded subjects below 100 (``"05_06"``, ``"90_02"``) and three-digit subjects from 100 on
  (``"124_03"``); the trial is two digits (``"05_06"``, not ``"5_6"``);
* a path to an existing ``.amc`` file;
* any of these followed by a segment in slice notation over the clip's 30 Hz frames,
  ``"90_02[66:151]"`` (frames 66 … 150; ``"cartwheel[:]"`` is the whole file).

A registry name means the *segment* the original RFC results were measured on (``"cartwheel"`` is
90_02's 30 Hz frames 66–150), sampled at the clip's capture rate; a CMU id or a path means the
whole file at :data:`CMU_FPS` unless told otherwise (``frames=``, ``capture_fps=``).

:func:`resolve_clip` turns a spec into a :class:`ClipSource`; :func:`resolve_skeleton` picks the
``.asf`` skeleton that drives it. Finding files on disk (and downloading them) is
:mod:`rfc_gym.mocap.data`'s job.
"""

from __future__ import annotations

import difflib
import os
import re
from dataclasses import dataclass, replace

import numpy as np
from pathlib import Path
from typing import Literal

from rfc_gym.mocap.data import DownloadPolicy, find_data_file, find_local_file

RewardKind = Literal["world", "local"]

#: Reward kinds: "world" is the DeepMimic-style imitation reward on world-frame poses, "local"
#: the EgoPose-style reward on heading-frame (yaw-removed) poses.
REWARD_KINDS: tuple[str, ...] = ("world", "local")


@dataclass(frozen=True)
class ClipInfo:
    """One clip of the registry.

    :ivar name: registry name, e.g. ``"cartwheel"``.
    :ivar cmu_id: CMU motion id ``SUBJECT_TRIAL``, e.g. ``"90_02"``.
    :ivar subject: CMU subject id, e.g. ``"90"`` (the performer whose ``SS.asf`` matches the clip).
    :ivar reward_kind: ``"world"`` (DeepMimic) or ``"local"`` (EgoPose), see :data:`REWARD_KINDS`.
    :ivar capture_fps: frame rate of the AMC file, Hz. CMU motions are not all 120 fps: 88_01,
        90_08 and 90_11 are 60 fps captures (read at 120 their flight phases fall at ≈ 4 g).
    :ivar segment: (first, last) 30 Hz frame indices, both inclusive, of the part the original RFC
        trained and evaluated on; frame k of the 30 Hz clip is AMC frame k · capture_fps / 30.
    """

    name: str
    cmu_id: str
    subject: str
    reward_kind: RewardKind
    capture_fps: float
    segment: tuple[int, int]

    @property
    def num_frames(self) -> int:
        """Frames (30 Hz) of the default segment."""
        return self.segment[1] - self.segment[0] + 1

    @property
    def amc_relpath(self) -> str:
        """Path of the motion file relative to a data root, e.g. ``"subjects/90/90_02.amc"``."""
        return amc_relpath(self.cmu_id)


def _clip(name: str, cmu_id: str, reward_kind: RewardKind, fps: float, first: int, last: int) -> ClipInfo:
    return ClipInfo(
        name=name, cmu_id=cmu_id, subject=cmu_id.split("_")[0], reward_kind=reward_kind,
        capture_fps=float(fps), segment=(first, last),
    )


#: The clips of the RFC paper. The acrobatics are scored with the world-frame DeepMimic reward
#: (the paper's choice for them); the ballet clips with the heading-invariant EgoPose reward.
#: Capture rates and segments are those of the original RFC release's data conversion, so our
#: numbers compare with its results.
CLIPS: dict[str, ClipInfo] = {
    c.name: c
    for c in (
        _clip("ballet1", "05_06", "local", 120, 0, 175),
        _clip("ballet2", "05_07", "local", 120, 0, 297),
        _clip("ballet3", "05_13", "local", 120, 68, 249),
        _clip("backflip", "88_01", "world", 60, 0, 100),
        _clip("cartwheel", "90_02", "world", 120, 66, 150),
        _clip("jump_kick", "90_05", "world", 120, 20, 128),
        _clip("side_flip", "90_08", "world", 60, 75, 150),
        _clip("handspring", "90_11", "world", 60, 0, 89),
    )
}

#: Default frame rate of CMU AMC files, Hz (most motions; see :attr:`ClipInfo.capture_fps`).
CMU_FPS = 120
#: Frame rate of the reference motions and of the env's control step, Hz.
REFERENCE_FPS = 30


def reference_stride(capture_fps: float, fps: float = REFERENCE_FPS) -> int:
    """AMC frames per reference frame (``capture_fps / fps``, which must be a whole number: Euler
    angles are never interpolated).

    :raises ValueError: the rates are not finite and positive, or ``fps`` does not divide
        ``capture_fps``.
    """
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and 0 < v < float("inf")
             for v in (capture_fps, fps))
    ratio = capture_fps / fps if ok else float("nan")
    stride = int(round(ratio)) if ok else 0
    if not ok or stride < 1 or abs(ratio - stride) > 1e-9:
        raise ValueError(
            f"capture fps {capture_fps!r} is not a positive whole multiple of the reference rate "
            f"{fps!r} Hz (no Euler interpolation is done); CMU motions are 120 fps (a few are 60): "
            "pass capture_fps=120, 60 or 30"
        )
    return stride


def num_reference_frames(num_amc_frames: int, capture_fps: float = CMU_FPS) -> int:
    """Reference frames (30 Hz) of a whole AMC of ``num_amc_frames`` frames at ``capture_fps``:
    AMC frames 0, s, 2s, … are kept (s = capture_fps / 30), so ``(n - 1) // s + 1`` of them (0 for
    an empty motion)."""
    if num_amc_frames <= 0:
        return 0
    return (num_amc_frames - 1) // reference_stride(capture_fps) + 1


_SEGMENT_RE = re.compile(r"^(?P<base>.*?)\[\s*(?P<start>\d*)\s*:\s*(?P<stop>\d*)\s*\]$")


def parse_segment_spec(text: str) -> tuple[str, tuple[int | None, int | None] | None]:
    """Split ``"90_02[66:151]"`` into ``("90_02", (66, 151))`` (a half-open slice of 30 Hz
    frames; either bound may be empty); text without a trailing ``[a:b]`` gives ``(text, None)``."""
    m = _SEGMENT_RE.match(text)
    if m is None:
        if text.endswith("]") and "[" in text:
            raise ValueError(
                f"clip {text!r}: a segment is written in slice notation over 30 Hz frames, e.g. "
                "'90_02[66:151]' (frames 66 to 150), '90_02[:100]' or 'cartwheel[:]' (whole file)"
            )
        return text, None
    start = int(m["start"]) if m["start"] else None
    stop = int(m["stop"]) if m["stop"] else None
    return m["base"].strip(), (start, stop)


#: Registry clips by CMU id, for the reverse look-up.
CLIPS_BY_ID: dict[str, ClipInfo] = {c.cmu_id: c for c in CLIPS.values()}

#: Skeleton (CMU subject id) used when a clip's own subject skeleton is not available. The original
#: RFC drove every clip with one fixed humanoid rather than each performer's own skeleton, and the
#: skeletons of the clips' own subjects (05, 88, 90) are not among the files shipped in
#: ``../shared``; subject 08 is (the README explains why 08 rather than 01).
DEFAULT_SKELETON = "08"

#: Reward kind for clips outside the registry. The EgoPose ("local") reward compares poses in the
#: heading frame, so it does not care which way the performer faces or where on the floor they
#: stand; that suits an arbitrary motion, whereas the world-frame reward assumes the clip was
#: chosen and aligned for it.
UNKNOWN_CLIP_REWARD_KIND: RewardKind = "local"

# CMU subjects: "01".."99" (two digits, zero padded) or "100".."999"; trials: two digits.
_SUBJECT_PATTERN = r"(?:\d{2}|[1-9]\d{2})"
_SUBJECT_RE = re.compile(rf"^{_SUBJECT_PATTERN}$")
_CMU_ID_RE = re.compile(rf"^({_SUBJECT_PATTERN})_(\d{{2}})$")
_LOOSE_ID_RE = re.compile(r"^(\d{1,3})_(\d{1,3})$")  # only to suggest the properly padded form

_ACCEPTED_FORMS = (
    "a registry name, a CMU motion id SUBJECT_TRIAL as in the CMU file names (e.g. '05_06', "
    "'90_02', '124_03': two-digit zero-padded subjects below 100, three digits from 100; "
    "two-digit trial), or a path to an existing .amc file"
)


def amc_relpath(cmu_id: str) -> str:
    """Relative path of CMU motion ``cmu_id`` in a data root: ``subjects/SS/SS_TT.amc``."""
    subject = _parse_cmu_id(cmu_id)[0]
    return f"subjects/{subject}/{cmu_id}.amc"


def asf_relpath(subject: str) -> str:
    """Relative path of CMU subject ``subject``'s skeleton in a data root: ``subjects/SS/SS.asf``."""
    return f"subjects/{subject}/{subject}.asf"


def is_cmu_id(text: str) -> bool:
    """Whether ``text`` is a CMU motion id as spelled in the CMU file names (``"90_02"``)."""
    return _CMU_ID_RE.match(text) is not None


def is_subject_id(text: str) -> bool:
    """Whether ``text`` is a CMU subject id as spelled in the CMU file names (``"08"``, ``"124"``)."""
    return _SUBJECT_RE.match(text) is not None


def _parse_cmu_id(cmu_id: str) -> tuple[str, str]:
    m = _CMU_ID_RE.match(cmu_id)
    if m is None:
        raise ValueError(f"{cmu_id!r} is not a CMU motion id; expected {_ACCEPTED_FORMS}")
    return m.group(1), m.group(2)


@dataclass(frozen=True)
class ClipSource:
    """A resolved clip spec: which motion, where it lives, how it is scored.

    :ivar name: registry name (``"cartwheel"``), else the CMU id (``"124_03"``), else the file
        name stem of an explicit path.
    :ivar cmu_id: CMU motion id, or ``None`` for an explicit path whose stem is not a CMU id.
    :ivar amc_relpath: path relative to a data root (``"subjects/90/90_02.amc"``), or ``None`` for
        an explicit path.
    :ivar amc_path: the ``.amc`` file when known: the explicit path, or the first data root holding
        ``amc_relpath`` when the clip was resolved (``None`` if no root held it then; use
        :meth:`find_amc` to locate or download it).
    :ivar reward_kind: the registry's reward kind; :data:`UNKNOWN_CLIP_REWARD_KIND` otherwise.
    :ivar subject: CMU subject id (``"90"``), or ``None`` when the clip is a file with a non-CMU
        name (then the skeleton falls back to :data:`DEFAULT_SKELETON`).
    :ivar capture_fps: frame rate of the AMC file, Hz (the registry's, else :data:`CMU_FPS`, or
        what the caller said).
    :ivar frames: ``(first, last)`` 30 Hz frames (inclusive) of the file to use; ``None`` = the
        whole file; ``last`` may be ``None`` ("to the end"). Checked against the file when the
        reference is built.
    """

    name: str
    cmu_id: str | None
    amc_relpath: str | None
    amc_path: Path | None
    reward_kind: RewardKind
    subject: str | None
    capture_fps: float = CMU_FPS
    frames: tuple[int, int | None] | None = None

    def segment_bounds(self, num_amc_frames: int) -> tuple[int, int, int]:
        """``(first, last, total)``: the segment's first and last 30 Hz frames (inclusive) in a file
        of ``num_amc_frames`` AMC frames at :attr:`capture_fps`, and the file's 30 Hz frame count.

        :raises ValueError: the segment is outside the file; names the clip, its frame count and
            the allowed range.
        """
        total = num_reference_frames(num_amc_frames, self.capture_fps)
        first, last = self.frames if self.frames is not None else (0, None)
        last = total - 1 if last is None else last
        if not (0 <= first < last <= total - 1):
            raise ValueError(
                f"clip {self.name!r}: frames ({first}, {last}) are outside the file, which has {total} "
                f"frames at {REFERENCE_FPS} Hz ({num_amc_frames} AMC frames at {self.capture_fps:g} fps); "
                f"choose 0 ≤ first < last ≤ {total - 1}"
            )
        return first, last, total

    def find_amc(
        self, data_dir: str | os.PathLike | None = None, download: DownloadPolicy = None
    ) -> Path:
        """The ``.amc`` file: :attr:`amc_path` if it still exists, else looked up in the data roots
        and downloaded if allowed (see :func:`rfc_gym.mocap.data.find_data_file`).

        :raises DataNotFoundError: the file is nowhere and could not be downloaded.
        """
        if self.amc_path is not None and (self.amc_relpath is None or self.amc_path.is_file()):
            return self.amc_path
        assert self.amc_relpath is not None
        return find_data_file(self.amc_relpath, data_dir=data_dir, download=download)


def _from_cmu_id(cmu_id: str, data_dir: str | os.PathLike | None) -> ClipSource:
    subject, _ = _parse_cmu_id(cmu_id)
    info = CLIPS_BY_ID.get(cmu_id)
    rel = amc_relpath(cmu_id)
    return ClipSource(
        name=cmu_id,
        cmu_id=cmu_id,
        amc_relpath=rel,
        amc_path=find_local_file(rel, data_dir=data_dir),
        reward_kind=info.reward_kind if info else UNKNOWN_CLIP_REWARD_KIND,
        subject=subject,
        # A registry motion keeps its known capture rate even when asked for by id or path.
        capture_fps=info.capture_fps if info else CMU_FPS,
    )


def _from_path(path: Path) -> ClipSource:
    stem = path.stem
    if is_cmu_id(stem):
        # A CMU file kept somewhere else: still the same motion, so it keeps its reward kind and
        # capture rate (a reference cache keyed on content tells edited copies apart).
        info = CLIPS_BY_ID.get(stem)
        return ClipSource(
            name=stem,
            cmu_id=stem,
            amc_relpath=None,
            amc_path=path,
            reward_kind=info.reward_kind if info else UNKNOWN_CLIP_REWARD_KIND,
            subject=stem.split("_")[0],
            capture_fps=info.capture_fps if info else CMU_FPS,
        )
    return ClipSource(
        name=stem,
        cmu_id=None,
        amc_relpath=None,
        amc_path=path,
        reward_kind=UNKNOWN_CLIP_REWARD_KIND,
        subject=None,
    )


def _segment_name(base: str, frames: tuple[int, int | None] | None) -> str:
    if frames is None:
        return base
    stop = "" if frames[1] is None else str(frames[1] + 1)
    return f"{base}[{frames[0]}:{stop}]"


def _check_frames(frames, spec: str) -> tuple[int, int | None] | None:
    if frames is None:
        return None
    try:
        first, last = frames
    except (TypeError, ValueError):
        raise ValueError(
            f"frames for clip {spec!r} must be (first, last) 30 Hz frame indices, both inclusive, "
            f"e.g. (66, 150); got {frames!r}"
        ) from None
    for v in (first, last):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
            raise ValueError(
                f"frames for clip {spec!r} must be non-negative integers (first, last), both "
                f"inclusive, e.g. (66, 150); got {frames!r}"
            )
    if last is not None and last <= first:
        raise ValueError(f"frames for clip {spec!r}: last ({last}) must be greater than first ({first}); need ≥ 2 frames")
    return int(first), None if last is None else int(last)


def _close_names(key: str) -> list[str]:
    """Registry names a mistyped ``key`` probably meant: close spellings (``cartweel``), the
    name without its underscore (``jumpkick``) or a prefix of several (``ballet``)."""
    squashed = {n.replace("_", ""): n for n in CLIPS}
    if key.replace("_", "") in squashed:
        return [squashed[key.replace("_", "")]]
    prefixed = [n for n in CLIPS if key and n.startswith(key)]
    if prefixed:
        return prefixed
    return difflib.get_close_matches(key, list(CLIPS), n=2, cutoff=0.7)


def resolve_clip(
    spec: str | os.PathLike | ClipSource,
    data_dir: str | os.PathLike | None = None,
    *,
    frames: tuple[int, int | None] | None = None,
    capture_fps: float | None = None,
) -> ClipSource:
    """Resolve a clip spec (registry name, CMU id or ``.amc`` path, optionally ``[a:b]``; see the
    module docstring).

    Registry names are matched case-insensitively, with ``-`` read as ``_``, and mean their
    default segment. Nothing is downloaded: :attr:`ClipSource.amc_path` is set when a data root
    already holds the file.

    :param spec: the spec, or an already resolved :class:`ClipSource` (returned unchanged unless
        ``frames`` or ``capture_fps`` are given).
    :param data_dir: extra data root searched first (see :func:`rfc_gym.mocap.data.data_roots`).
    :param frames: ``(first, last)`` 30 Hz frames, both inclusive, overriding the segment of the
        spec (``None``: the spec's own, i.e. the registry segment or the whole file).
    :param capture_fps: the AMC's frame rate (Hz) for files the registry does not know (a
        registry motion's own rate is used otherwise); must be a multiple of 30.
    :raises ValueError: ``spec`` is none of the accepted forms (the message lists the clip
        names), or ``frames`` / ``capture_fps`` are malformed.
    :raises FileNotFoundError: ``spec`` names an ``.amc`` path that does not exist.
    """
    if capture_fps is not None:
        reference_stride(capture_fps)  # validates it
    if isinstance(spec, ClipSource):
        source = spec
        if frames is None and capture_fps is None:
            return source
        return _with_segment(source, source.name.split("[")[0], frames if frames is not None else source.frames, capture_fps)
    raw = os.fspath(spec).strip()
    text, sliced = (raw, None) if Path(raw).expanduser().is_file() else parse_segment_spec(raw)
    if frames is None and sliced is not None:
        start, stop = sliced
        if stop is not None and stop - (start or 0) < 2:
            raise ValueError(f"clip {raw!r}: the segment [{start or ''}:{stop}] has fewer than 2 frames")
        frames = (start or 0, None if stop is None else stop - 1)
        if frames == (0, None):
            frames = ()  # "[:]": the whole file, explicitly
    key = text.lower().replace("-", "_")
    if key in CLIPS:
        info = CLIPS[key]
        source = _from_cmu_id(info.cmu_id, data_dir)
        if frames is None:
            return _with_segment(source, info.name, info.segment, capture_fps, registry_default=True)
        return _with_segment(source, info.name if frames != () else info.cmu_id, frames, capture_fps)
    if is_cmu_id(text):
        return _with_segment(_from_cmu_id(text, data_dir), text, frames, capture_fps)

    path = Path(text).expanduser()
    if path.suffix.lower() == ".amc":
        if not path.is_file():
            raise FileNotFoundError(
                f"clip file {str(path)!r} does not exist (resolved: {path.resolve()}); "
                f"pass an existing .amc file or one of: {', '.join(CLIPS)}"
            )
        source = _from_path(path.resolve())
        return _with_segment(source, source.name, frames, capture_fps)
    if path.is_file():
        raise ValueError(f"clip file {text!r} is not an .amc motion file; expected {_ACCEPTED_FORMS}")

    hint = ""
    loose = _LOOSE_ID_RE.match(text)
    if loose:
        padded = f"{int(loose.group(1)):02d}_{int(loose.group(2)):02d}"
        # Suggested only when padding gives another, well-formed id ("999_999" has no such form).
        hint = f" (did you mean '{padded}'?)" if padded != text and is_cmu_id(padded) else ""
    else:
        close = _close_names(key)
        if close:
            hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)"
    raise ValueError(
        f"unknown clip {text!r}{hint}. Known clips: {', '.join(CLIPS)}. "
        f"A clip is {_ACCEPTED_FORMS}."
    )


def _with_segment(
    source: ClipSource, base: str, frames, capture_fps: float | None, registry_default: bool = False
) -> ClipSource:
    frames = None if frames == () else _check_frames(frames, base)
    fps = source.capture_fps if capture_fps is None else float(capture_fps)
    name = base if registry_default else _segment_name(base, frames)
    return replace(source, name=name, frames=frames, capture_fps=fps)


def resolve_skeleton(
    spec: str | os.PathLike | int | None = None,
    clip: str | os.PathLike | ClipSource | None = None,
    data_dir: str | os.PathLike | None = None,
    download: DownloadPolicy = None,
) -> Path:
    """Choose the ``.asf`` skeleton file that drives a clip.

    * ``spec`` a path to an ``.asf`` file: that file.
    * ``spec`` a CMU subject id (``"08"``, ``"124"``; an int is zero padded): ``subjects/SS/SS.asf``
      from the data roots, downloaded if allowed.
    * ``spec`` ``None``: the clip's own subject skeleton if a data root (or, for an explicit
      ``.amc`` path, the file's own folder) already holds it, else :data:`DEFAULT_SKELETON`.
      Note that this choice therefore depends on which files are present: fetching ``90.asf``
      switches the subject-90 clips from the 08 humanoid to subject 90's own skeleton. Pass
      ``spec`` explicitly when the humanoid must not change (e.g. to reuse a trained policy).

    :param clip: the clip (spec or :class:`ClipSource`); only used when ``spec`` is ``None``.
    :param data_dir: extra data root searched first.
    :param download: download policy for a missing skeleton (see
        :func:`rfc_gym.mocap.data.find_data_file`).
    :raises ValueError: ``spec`` is neither an ``.asf`` path nor a subject id.
    :raises DataNotFoundError: the skeleton is nowhere and could not be downloaded.
    """
    if spec is None:
        subject = DEFAULT_SKELETON
        if clip is not None:
            source = resolve_clip(clip, data_dir=data_dir)
            if source.subject is not None:
                own = find_local_file(asf_relpath(source.subject), data_dir=data_dir)
                if own is None and source.amc_path is not None:
                    sibling = source.amc_path.parent / f"{source.subject}.asf"
                    own = sibling if sibling.is_file() else None
                if own is not None:
                    return own
        return find_data_file(asf_relpath(subject), data_dir=data_dir, download=download)

    if isinstance(spec, int):
        spec = f"{spec:02d}"
    text = os.fspath(spec).strip()
    if is_subject_id(text):
        return find_data_file(asf_relpath(text), data_dir=data_dir, download=download)
    path = Path(text).expanduser()
    if path.suffix.lower() == ".asf":
        if not path.is_file():
            raise FileNotFoundError(f"skeleton file {str(path)!r} does not exist ({path.resolve()})")
        return path.resolve()
    raise ValueError(
        f"unknown skeleton {text!r}: expected a path to an .asf file or a CMU subject id as in "
        f"the CMU file names ('08', '124'); the default is {DEFAULT_SKELETON!r}"
    )
