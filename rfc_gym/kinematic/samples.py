"""Sampled continuations of a clip window from the CVAE kinematic policy (NumPy; torch only to sample).

:class:`SampleSet` is what ``rfc-gym cvae sample`` writes (``.npz`` by
:func:`rfc_gym.cli.cvae_cmd.write_samples_npz`, ``.rrd`` by
:func:`rfc_gym.viz.recording.write_samples_rrd`); it lives here, below both, so the CLI modules
do not import each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfc_gym.mocap.clips import REFERENCE_FPS

__all__ = ["SampleSet", "sample_continuations"]


@dataclass(frozen=True)
class SampleSet:
    """Sampled continuations of one clip window (world frame, 30 Hz).

    :ivar clip: clip name.
    :ivar start: clip frame of the first past frame.
    :ivar fps: frame rate, Hz.
    :ivar past_qpos: ``(p, nq)`` the observed clip frames.
    :ivar qpos: ``(n, p + f, nq)`` each sample: the observed frames then its continuation.
    :ivar future_x: ``(n, f, D)`` decoded states of the continuations.
    :ivar reference_qpos: ``(k, nq)`` the clip's own frames over the same span (``k ≤ p + f``
        where the clip ends sooner).
    """

    clip: str
    start: int
    fps: float
    past_qpos: np.ndarray
    qpos: np.ndarray
    future_x: np.ndarray
    reference_qpos: np.ndarray


def sample_continuations(model, seq, n: int, start: int = 0, seed: int = 0) -> SampleSet:
    """``n`` continuations from ``model`` (a :class:`~rfc_gym.kinematic.model.CVAE`) of the
    ``p`` frames of ``seq`` (a :class:`~rfc_gym.kinematic.dataset.StateSequence`) from
    ``start``; ``z`` drawn from a torch generator seeded with ``seed``."""
    import torch

    from rfc_gym.kinematic.state import continuation_to_qpos

    p, f = model.config.past_frames, model.config.future_frames
    if seq.x.shape[1] != model.config.state_dim:
        raise ValueError(
            f"clip {seq.name!r} has states of size {seq.x.shape[1]} but the model expects "
            f"{model.config.state_dim}: use the skeleton the model was trained with"
        )
    if start < 0 or start + p > seq.num_frames:
        raise ValueError(
            f"--start {start} needs {p} past frames but clip {seq.name!r} has {seq.num_frames} "
            f"frames; use a start in [0, {seq.num_frames - p}]"
        )
    if n < 1:
        raise ValueError(f"--n must be ≥ 1, got {n}")
    past = torch.as_tensor(seq.x[start : start + p], dtype=torch.float32)
    gen = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        fut = model.sample(past[None].expand(n, -1, -1).contiguous(), generator=gen).double().numpy()
    dt = 1.0 / REFERENCE_FPS
    last = start + p - 1
    past_qpos = seq.qpos[start : start + p]
    cont = np.stack([continuation_to_qpos(seq.qpos[last], seq.x[last], fx, dt) for fx in fut])
    qpos = np.concatenate([np.broadcast_to(past_qpos, (n,) + past_qpos.shape), cont], axis=1)
    return SampleSet(
        clip=seq.name, start=int(start), fps=float(REFERENCE_FPS), past_qpos=past_qpos,
        qpos=qpos, future_x=fut, reference_qpos=seq.qpos[start : start + p + f],
    )
