"""Training data for the CVAE: state sequences of reference clips, cut into windows of
``past_frames + future_frames`` consecutive frames (30 Hz, states of
:mod:`rfc_gym.kinematic.state`).

* :func:`clip_state_sequences` turns clips (registry names, or your own ``qpos``/``qvel``
  arrays) into :class:`StateSequence` objects;
* :func:`split_heldout` reserves the tail of each long-enough clip for evaluation;
* :class:`WindowSampler` draws windows uniformly over all valid window starts of all its
  sequences (so a long clip contributes proportionally more windows), from a seeded
  ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import numpy as np

from rfc_gym.kinematic.state import qpos_qvel_to_states

__all__ = [
    "DEFAULT_CLIPS",
    "StateSequence",
    "ClipArrays",
    "ClipSpec",
    "clip_state_sequences",
    "split_heldout",
    "DataSplit",
    "WindowSampler",
]


def _default_clips() -> tuple[str, ...]:
    from rfc_gym.mocap.clips import CLIPS

    return tuple(CLIPS)


#: All clips of the RFC paper's registry (ballet1..3, backflip, cartwheel, jump_kick,
#: side_flip, handspring), the default training set.
DEFAULT_CLIPS: tuple[str, ...] = _default_clips()

#: ``(qpos (T, nq), qvel (T, nv))`` of one clip, at 30 Hz.
ClipArrays = tuple[np.ndarray, np.ndarray]
#: Clips to train on: registry names (loaded with ``load_reference``) or name → arrays.
ClipSpec = Union[Sequence[str], Mapping[str, ClipArrays], None]


@dataclass(frozen=True)
class StateSequence:
    """One clip as states: ``x (T, D)`` plus the ``qpos (T, nq)`` it came from (world frame,
    needed to place generated continuations back in the world)."""

    name: str
    x: np.ndarray
    qpos: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.x)

    @property
    def nq(self) -> int:
        return self.qpos.shape[1]


def clip_state_sequences(
    clips: ClipSpec = None,
    skeleton: str | None = None,
    data_dir: str | os.PathLike | None = None,
) -> list[StateSequence]:
    """State sequences of ``clips`` (default :data:`DEFAULT_CLIPS`).

    :param clips: registry names / clip specs, loaded with
        ``rfc_gym.mocap.reference.load_reference(name, skeleton, data_dir)``; or a mapping
        name → ``(qpos, qvel)`` arrays at 30 Hz.
    """
    if clips is None:
        clips = DEFAULT_CLIPS
    if isinstance(clips, Mapping):
        arrays = {str(k): (np.asarray(v[0], float), np.asarray(v[1], float)) for k, v in clips.items()}
    else:
        if isinstance(clips, str):
            clips = [clips]
        from rfc_gym.mocap.reference import load_reference

        arrays = {}
        for name in clips:
            ref = load_reference(name, skeleton=skeleton, data_dir=data_dir)
            arrays[ref.clip_name if getattr(ref, "clip_name", None) else name] = (ref.qpos, ref.qvel)
    if not arrays:
        raise ValueError("no clips given; name at least one clip")
    seqs = [StateSequence(n, qpos_qvel_to_states(q, v), np.asarray(q, float)) for n, (q, v) in arrays.items()]
    dims = {s.x.shape[1] for s in seqs}
    if len(dims) != 1:
        raise ValueError(
            f"clips have different state sizes {sorted(dims)}: all clips must use the same humanoid"
        )
    return seqs


@dataclass(frozen=True)
class DataSplit:
    """Training and held-out sequences. ``heldout`` holds clip tails; ``whole_train`` names
    the clips too short to spare a tail (they are used for training only)."""

    train: list[StateSequence]
    heldout: list[StateSequence]
    whole_train: list[str]


def split_heldout(seqs: Sequence[StateSequence], window: int, heldout_fraction: float) -> DataSplit:
    """Hold out the last ``max(window, ceil(heldout_fraction·T))`` frames of each clip for
    evaluation, when the clip keeps at least one full window for training; shorter clips go
    wholly to training. Train and held-out segments do not overlap, so no held-out frame is
    ever seen in training. ``heldout_fraction = 0`` keeps everything for training."""
    if not 0.0 <= heldout_fraction < 1.0:
        raise ValueError(f"heldout_fraction must be in [0, 1), got {heldout_fraction}")
    train, held, whole = [], [], []
    for s in seqs:
        n_held = max(window, math.ceil(heldout_fraction * s.num_frames)) if heldout_fraction > 0 else 0
        if n_held and s.num_frames - n_held >= window:
            cut = s.num_frames - n_held
            train.append(StateSequence(s.name, s.x[:cut], s.qpos[:cut]))
            held.append(StateSequence(s.name, s.x[cut:], s.qpos[cut:]))
        else:
            train.append(s)
            if n_held:
                whole.append(s.name)
    return DataSplit(train, held, whole)


class WindowSampler:
    """Windows of ``past_frames + future_frames`` consecutive frames from ``seqs``.

    Sequences shorter than a window contribute nothing (an error if all are)."""

    def __init__(self, seqs: Sequence[StateSequence], past_frames: int, future_frames: int):
        self.past_frames = int(past_frames)
        self.future_frames = int(future_frames)
        self.window = self.past_frames + self.future_frames
        usable = [s for s in seqs if s.num_frames >= self.window]
        if not usable:
            lengths = {s.name: s.num_frames for s in seqs}
            raise ValueError(
                f"no clip has a full window of {self.window} frames (clip lengths: {lengths}); "
                f"use shorter past/future lengths or longer clips"
            )
        self.names = [s.name for s in usable]
        self._frames = np.concatenate([s.x for s in usable], axis=0).astype(np.float32)
        lengths = np.array([s.num_frames for s in usable])
        self._offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self._counts = lengths - self.window + 1  # valid starts per clip
        self._cum = np.cumsum(self._counts)

    @property
    def num_windows(self) -> int:
        return int(self._cum[-1])

    @property
    def state_dim(self) -> int:
        return self._frames.shape[1]

    def frames(self) -> np.ndarray:
        """All frames of the usable sequences, ``(N, D)`` float32 (for normalisation stats)."""
        return self._frames

    def _gather(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        clip = np.searchsorted(self._cum, flat, side="right")
        start = flat - np.concatenate([[0], self._cum[:-1]])[clip] + self._offsets[clip]
        win = self._frames[start[:, None] + np.arange(self.window)[None, :]]
        return win[:, : self.past_frames], win[:, self.past_frames :]

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` windows drawn uniformly (with replacement) over all window starts.

        :returns: ``past (n, p, D)`` and ``future (n, f, D)``, float32."""
        return self._gather(rng.integers(0, self.num_windows, size=int(n)))

    def all_windows(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Every ``stride``-th window start of the flattened list (deterministic evaluation)."""
        return self._gather(np.arange(0, self.num_windows, int(stride)))
