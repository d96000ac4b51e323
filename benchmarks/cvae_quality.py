"""CVAE quality check: train (or load) a CVAE, then score it on held-out clip tails.

Prints one table. Errors are on the held-out windows' future frames, in two units:
``norm RMSE`` = root-mean-square error over frames and state dims of the normalised state
(each dim divided by the training std, so every dim counts alike), and ``joint MAE`` = mean
absolute hinge-angle error in radians. Rows:

* ``zero-velocity``: every future frame repeats the last past frame;
* ``constant-velocity``: the last past frame-to-frame change in state is extrapolated;
* ``cvae posterior``: ``z = μ_e`` of the encoder given the true future (reconstruction);
* ``cvae prior sample``: one ``z ~ N(0, I)``; ``cvae best of K``: the closest of K samples.

``diversity`` = mean pairwise normalised RMS distance between the K samples drawn from one past
(0 for the deterministic baselines).

Example (a few minutes at most on a laptop CPU)::

    python benchmarks/cvae_quality.py --epochs 5 --windows-per-epoch 2000
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from rfc_gym.kinematic.dataset import DEFAULT_CLIPS, WindowSampler, clip_state_sequences, split_heldout
from rfc_gym.kinematic.state import state_structure
from rfc_gym.kinematic.train import load_cvae, train_cvae


def _errors(pred: np.ndarray, true: np.ndarray, std: np.ndarray, joints: slice) -> tuple[float, float]:
    rmse = float(np.sqrt(np.mean(((pred - true) / std) ** 2)))
    return rmse, float(np.mean(np.abs(pred[..., joints] - true[..., joints])))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="+", default=list(DEFAULT_CLIPS))
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--windows-per-epoch", type=int, default=2000)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--past", type=int, default=10)
    ap.add_argument("--future", type=int, default=30)
    ap.add_argument("--heldout-fraction", type=float, default=0.2)
    ap.add_argument("--samples", type=int, default=10, help="K samples per past for best-of-K / diversity")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="evaluate this trained output dir instead of training")
    ap.add_argument("--out", default=None, help="training output dir (default: a temporary dir)")
    args = ap.parse_args(argv)

    if args.model:
        model = load_cvae(args.model)
        p, f = model.config.past_frames, model.config.future_frames
    else:
        out = Path(args.out or tempfile.mkdtemp(prefix="cvae_quality_"))
        res = train_cvae(
            args.clips, out, epochs=args.epochs, windows_per_epoch=args.windows_per_epoch,
            batch_size=args.batch_size, p=args.past, f=args.future, seed=args.seed,
            heldout_fraction=args.heldout_fraction, checkpoint_every=max(1, args.epochs),
        )
        model, p, f = res.model, args.past, args.future
        print(f"trained {args.epochs} epochs -> {res.checkpoint}")
    model.eval()

    seqs = clip_state_sequences(args.clips)
    split = split_heldout(seqs, p + f, args.heldout_fraction)
    if not split.heldout:
        raise SystemExit("no clip is long enough for a held-out tail; lower --past/--future")
    past, fut = WindowSampler(split.heldout, p, f).all_windows()
    n = len(past)
    std = model.std.numpy().astype(np.float64)
    layout = state_structure(seqs[0].nq, seqs[0].nq - 1)
    joints = layout["joint_pos"]

    last = past[:, -1:]
    zero_vel = np.repeat(last, f, axis=1)
    # Constant velocity: pose-like dims (height, rot6d, hinge angles) continue their last
    # frame-to-frame change; the velocity dims stay at their last value.
    step = np.zeros_like(last)
    for name in ("root_height", "root_rot6d", "joint_pos"):
        sl = layout[name]
        step[..., sl] = past[:, -1:, sl] - past[:, -2:-1, sl]
    const_vel = last + step * np.arange(1, f + 1)[None, :, None]

    gen = torch.Generator().manual_seed(args.seed)
    with torch.no_grad():
        pt, ft = torch.from_numpy(past), torch.from_numpy(fut)
        mu, _ = model.encode(pt, ft)
        posterior = model.decode(pt, mu).numpy()
        k = args.samples
        samples = model.sample(pt.repeat_interleave(k, dim=0), generator=gen).numpy().reshape(n, k, f, -1)

    per_sample = np.sqrt(np.mean(((samples - fut[:, None]) / std) ** 2, axis=(2, 3)))  # (n, k)
    best = samples[np.arange(n), per_sample.argmin(axis=1)]
    norm = samples / std
    iu = np.triu_indices(k, 1)
    pair = np.sqrt(np.mean((norm[:, iu[0]] - norm[:, iu[1]]) ** 2, axis=(2, 3)))  # (n, pairs)

    rows = [
        ("zero-velocity", zero_vel, 0.0),
        ("constant-velocity", const_vel, 0.0),
        ("cvae posterior", posterior, 0.0),
        ("cvae prior sample", samples[:, 0], float(pair.mean())),
        (f"cvae best of {k}", best, float(pair.mean())),
    ]
    print(f"\nheld-out windows: {n} (clips {', '.join(s.name for s in split.heldout)}), p={p}, f={f}")
    print(f"{'method':<22}{'norm RMSE':>11}{'joint MAE (rad)':>17}{'diversity':>11}")
    for name, pred, div in rows:
        rmse, mae = _errors(pred, fut, std, joints)
        print(f"{name:<22}{rmse:>11.4f}{mae:>17.4f}{div:>11.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
