"""Named motion clips, CMU ids and skeleton choice.

A *clip spec* is what a user types (``gym.make(..., clip=SPEC)``, ``rfc-gym data fetch SPEC``):

* a registry name from :data:`CLIPS`, e.g. ``"cartwheel"``;
* any CMU motion id, ``SUBJECT_TRIAL`` exactly as the CMU file names spell it: two-digit,
  zero-padded subjects below 100 (``"05_06"``, ``"90_02"``) and three-digit subjects from 100 on
  (``"124_03"``); the trial is two digits (``"05_06"``, not ``"5_6"``);
* a path to an existing ``.amc`` file.

:func:`resolve_clip` turns a spec into a :class:`ClipSource`; :func:`resolve_skeleton` picks the
``.asf`` skeleton that drives it. Finding files on disk (and downloading them) is
:mod:`rfc_gym.mocap.data`'s job.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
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
    """

    name: str
    cmu_id: str
    subject: str
    reward_kind: RewardKind

    @property
    def amc_relpath(self) -> str:
        """Path of the motion file relative to a data root, e.g. ``"subjects/90/90_02.amc"``."""
        return amc_relpath(self.cmu_id)


def _clip(name: str, cmu_id: str, reward_kind: RewardKind) -> ClipInfo:
    return ClipInfo(name=name, cmu_id=cmu_id, subject=cmu_id.split("_")[0], reward_kind=reward_kind)


#: The clips of the RFC paper. The acrobatics are scored with the world-frame DeepMimic reward
#: (the paper's choice for them); the ballet clips with the heading-invariant EgoPose reward.
CLIPS: dict[str, ClipInfo] = {
    c.name: c
    for c in (
        _clip("ballet1", "05_06", "local"),
        _clip("ballet2", "05_07", "local"),
        _clip("ballet3", "05_13", "local"),
        _clip("backflip", "88_01", "world"),
        _clip("cartwheel", "90_02", "world"),
        _clip("jump_kick", "90_05", "world"),
        _clip("side_flip", "90_08", "world"),
        _clip("handspring", "90_11", "world"),
    )
}

#: Frame rate of CMU AMC files, Hz.
CMU_FPS = 120
#: Frame rate of the reference motions and of the env's control step, Hz.
REFERENCE_FPS = 30
#: The reference keeps every ``CMU_FPS // REFERENCE_FPS``-th AMC frame, starting at frame 0.
REFERENCE_STRIDE = CMU_FPS // REFERENCE_FPS


def num_reference_frames(num_frames_120hz: int) -> int:
    """Reference frames (30 Hz) from an AMC of ``num_frames_120hz`` frames: frames 0, 4, 8, ...
    are kept, so ``(n - 1) // 4 + 1`` of them (0 for an empty motion)."""
    if num_frames_120hz <= 0:
        return 0
    return (num_frames_120hz - 1) // REFERENCE_STRIDE + 1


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
    """

    name: str
    cmu_id: str | None
    amc_relpath: str | None
    amc_path: Path | None
    reward_kind: RewardKind
    subject: str | None

    @property
    def in_registry(self) -> bool:
        """Whether this is one of the named clips of :data:`CLIPS`."""
        return self.name in CLIPS and CLIPS[self.name].cmu_id == self.cmu_id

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
        name=info.name if info else cmu_id,
        cmu_id=cmu_id,
        amc_relpath=rel,
        amc_path=find_local_file(rel, data_dir=data_dir),
        reward_kind=info.reward_kind if info else UNKNOWN_CLIP_REWARD_KIND,
        subject=subject,
    )


def _from_path(path: Path) -> ClipSource:
    stem = path.stem
    if is_cmu_id(stem):
        # A CMU file kept somewhere else: still the same motion, so it keeps its registry name
        # and reward kind (a reference cache keyed on content tells edited copies apart).
        info = CLIPS_BY_ID.get(stem)
        return ClipSource(
            name=info.name if info else stem,
            cmu_id=stem,
            amc_relpath=None,
            amc_path=path,
            reward_kind=info.reward_kind if info else UNKNOWN_CLIP_REWARD_KIND,
            subject=stem.split("_")[0],
        )
    return ClipSource(
        name=stem,
        cmu_id=None,
        amc_relpath=None,
        amc_path=path,
        reward_kind=UNKNOWN_CLIP_REWARD_KIND,
        subject=None,
    )


def resolve_clip(
    spec: str | os.PathLike | ClipSource, data_dir: str | os.PathLike | None = None
) -> ClipSource:
    """Resolve a clip spec (registry name, CMU id or ``.amc`` path; see the module docstring).

    Registry names are matched case-insensitively, with ``-`` read as ``_``. Nothing is
    downloaded: :attr:`ClipSource.amc_path` is set when a data root already holds the file.

    :param spec: the spec, or an already resolved :class:`ClipSource` (returned unchanged).
    :param data_dir: extra data root searched first (see :func:`rfc_gym.mocap.data.data_roots`).
    :raises ValueError: ``spec`` is none of the accepted forms; the message lists the clip names.
    :raises FileNotFoundError: ``spec`` names an ``.amc`` path that does not exist.
    """
    if isinstance(spec, ClipSource):
        return spec
    text = os.fspath(spec).strip()
    key = text.lower().replace("-", "_")
    if key in CLIPS:
        return _from_cmu_id(CLIPS[key].cmu_id, data_dir)
    if is_cmu_id(text):
        return _from_cmu_id(text, data_dir)

    path = Path(text).expanduser()
    if path.suffix.lower() == ".amc":
        if not path.is_file():
            raise FileNotFoundError(
                f"clip file {str(path)!r} does not exist (resolved: {path.resolve()}); "
                f"pass an existing .amc file or one of: {', '.join(CLIPS)}"
            )
        return _from_path(path.resolve())
    if path.is_file():
        raise ValueError(f"clip file {text!r} is not an .amc motion file; expected {_ACCEPTED_FORMS}")

    hint = ""
    loose = _LOOSE_ID_RE.match(text)
    if loose:
        subject, trial = int(loose.group(1)), int(loose.group(2))
        hint = f" (did you mean '{subject:02d}_{trial:02d}'?)"
    raise ValueError(
        f"unknown clip {text!r}{hint}. Known clips: {', '.join(CLIPS)}. "
        f"A clip is {_ACCEPTED_FORMS}."
    )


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
