"""``rfc-gym cvae``: train the CVAE kinematic policy and sample continuations from it.

* ``rfc-gym cvae train [--clips NAME...] --out DIR [--epochs N] [--resume] [--seed S]
  [--compute-dtype auto|float32|bfloat16] [--threads N] ...``
* ``rfc-gym cvae sample --model DIR --clip NAME [--n 5] --out samples.npz [--seed S] [--start F]``

``sample`` takes the clip's ``p`` frames from ``--start`` (default: its opening frames),
draws ``--n`` continuations of ``f`` frames and writes them with the writer registered for the
output's suffix in :data:`SAMPLE_WRITERS`: ``.npz`` (the arrays), ``.rrd`` (rerun) or ``.mp4``
(each continuation in turn with the clip as its ghost; the ``video`` extra).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from rfc_gym.kinematic.samples import SampleSet, sample_continuations
from rfc_gym.viz.recording import write_samples_rrd


def write_samples_npz(path: Path, samples: SampleSet) -> None:
    """Write ``samples`` as an ``.npz`` with one array per :class:`SampleSet` field (atomic)."""
    from rfc_gym._atomic import atomic_path

    # Write through a file handle: given a path, np.savez appends ".npz" to the temp name.
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh, clip=np.array(samples.clip), start=np.array(samples.start), fps=np.array(samples.fps),
            past_qpos=samples.past_qpos, qpos=samples.qpos, future_x=samples.future_x,
            reference_qpos=samples.reference_qpos,
        )


def write_samples_mp4(path: Path, samples: SampleSet) -> None:
    """Write ``samples`` as an mp4, one continuation after the other (the ``video`` extra)."""
    from rfc_gym.viz.video import write_samples_video

    write_samples_video(samples, path)


#: Output suffix → writer.
SAMPLE_WRITERS: dict[str, Callable[[Path, SampleSet], None]] = {
    ".npz": write_samples_npz,
    ".rrd": write_samples_rrd,
    ".mp4": write_samples_mp4,
}


def write_samples(path: str | Path, samples: SampleSet) -> None:
    """Write ``samples`` with the writer for ``path``'s suffix."""
    path = Path(path)
    writer = SAMPLE_WRITERS.get(path.suffix.lower())
    if writer is None:
        raise ValueError(
            f"no sample writer for {path.name!r}; use one of the suffixes {sorted(SAMPLE_WRITERS)}"
        )
    writer(path, samples)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``cvae`` command group to the ``rfc-gym`` parser."""
    from rfc_gym.kinematic.dataset import DEFAULT_CLIPS

    group = subparsers.add_parser(
        "cvae",
        help="train / sample the CVAE kinematic policy (extended motion synthesis)",
        description="The CVAE that proposes future motion from past motion (RFC supplement).",
    )
    sub = group.add_subparsers(dest="cvae_command", required=True, metavar="SUBCOMMAND")

    t = sub.add_parser("train", help="train a CVAE on reference clips")
    t.add_argument("--clips", nargs="+", default=list(DEFAULT_CLIPS), metavar="NAME",
                   help=f"clips to train on (default: all of {', '.join(DEFAULT_CLIPS)})")
    t.add_argument("--out", required=True, help="output directory (checkpoint cvae.pt, tensorboard/)")
    t.add_argument("--epochs", type=int, default=1000, help="total epochs (default 1000)")
    t.add_argument("--resume", action="store_true", help="continue OUT/cvae.pt")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--windows-per-epoch", type=int, default=10000)
    t.add_argument("--batch-size", type=int, default=256)
    t.add_argument("--past", type=int, default=10, help="past frames p (30 Hz, default 10)")
    t.add_argument("--future", type=int, default=30, help="future frames f (30 Hz, default 30)")
    t.add_argument("--heldout-fraction", type=float, default=0.1,
                   help="tail of each clip held out for evaluation (default 0.1; 0 = none)")
    t.add_argument("--checkpoint-every", type=int, default=20, help="epochs between checkpoints")
    t.add_argument("--skeleton", default=None, help="CMU skeleton subject, e.g. 08")
    t.add_argument("--data-dir", default=None, help="extra data root searched first")
    t.add_argument("--compute-dtype", choices=["auto", "float32", "bfloat16"], default="auto",
                   help="dtype of the training step's matrix products (default auto: bfloat16 where the "
                        "CPU has native bfloat16 kernels, else float32)")
    t.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch threads while training (default: torch's own setting)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)

    s = sub.add_parser("sample", help="sample continuations of a clip's opening frames")
    s.add_argument("--model", required=True, help="training output directory or checkpoint file")
    s.add_argument("--clip", required=True, help="clip name or CMU id")
    s.add_argument("--n", type=int, default=5, help="number of samples (default 5)")
    s.add_argument("--out", required=True, help=f"output file ({', '.join(sorted(SAMPLE_WRITERS))})")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--start", type=int, default=0, help="clip frame of the first past frame")
    s.add_argument("--skeleton", default=None, help="CMU skeleton subject, e.g. 08")
    s.add_argument("--data-dir", default=None, help="extra data root searched first")
    s.set_defaults(func=cmd_sample)


def cmd_train(args: argparse.Namespace) -> int:
    from rfc_gym.kinematic.train import train_cvae

    try:
        result = train_cvae(
            args.clips, args.out, epochs=args.epochs, windows_per_epoch=args.windows_per_epoch,
            batch_size=args.batch_size, p=args.past, f=args.future, seed=args.seed,
            resume=args.resume, progress=not args.no_progress, heldout_fraction=args.heldout_fraction,
            checkpoint_every=args.checkpoint_every, skeleton=args.skeleton, data_dir=args.data_dir,
            compute_dtype=args.compute_dtype, threads=args.threads,
        )
    except FileExistsError as exc:
        print(f"rfc-gym: error: {exc}", file=sys.stderr)
        return 2
    last = result.history[-1] if result.history else {}
    print(f"trained to epoch {result.epochs_done}: {result.checkpoint}"
          + (f" (loss {last['loss']:.4g}, recon {last['recon']:.4g}, kl {last['kl']:.4g})" if last else ""))
    return 0


def cmd_sample(args: argparse.Namespace) -> int:
    from rfc_gym.kinematic.dataset import clip_state_sequences
    from rfc_gym.kinematic.train import load_cvae

    if Path(args.out).suffix.lower() not in SAMPLE_WRITERS:
        raise ValueError(f"no sample writer for {args.out!r}; use one of {sorted(SAMPLE_WRITERS)}")
    model = load_cvae(args.model)
    (seq,) = clip_state_sequences([args.clip], skeleton=args.skeleton, data_dir=args.data_dir)
    samples = sample_continuations(model, seq, n=args.n, start=args.start, seed=args.seed)
    write_samples(args.out, samples)
    print(f"wrote {args.n} continuations of {seq.name} (frames {args.start}..) to {args.out}")
    return 0
