"""CVAE training speed: milliseconds per optimizer step (forward + backward + Adam) on the
training windows of the clips (default: all eight), and the 1 000-epoch schedule it implies.

Variants, each with its own model and Adam built from the same seed, stepped in turn on the
same minibatches, so that every ratio compares steps taken under the same machine load:

* ``baseline``: the decoder as a per-frame ``nn.GRUCell`` fed ``[x_prev, h_past, z]``
  (kept here for the record; same weights and function as the model's decoder);
* ``float32``: the model's decoder (:mod:`rfc_gym.kinematic.model`), float32;
* ``bfloat16``: the model's decoder under CPU autocast, as ``train_cvae(compute_dtype="bfloat16")``.

Printed per variant: median wall ms per step, median CPU ms per step (process time, all
threads), the median over steps of the wall-time ratio to the first variant, and the
projected minutes of the 1 000-epoch schedule (``ceil(windows_per_epoch / batch_size)`` steps
per epoch, each counted as a full minibatch) from the median wall time. On a machine busy with
other work the wall times include that load; the CPU times and the ratios are less affected.
With ``--train-epochs K`` it also times K real epochs of ``train_cvae`` (window sampling,
held-out evaluation and checkpoint included).

Example::

    python benchmarks/cvae_speed.py --steps 20 --threads 1
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import tempfile
import time

import numpy as np
import torch

from rfc_gym.kinematic.dataset import DEFAULT_CLIPS, WindowSampler, clip_state_sequences, split_heldout
from rfc_gym.kinematic.model import CVAE, CVAEConfig
from rfc_gym.kinematic.train import resolve_compute_dtype, train_cvae


class BaselineCVAE(CVAE):
    """The CVAE with the decoder as a plain per-frame loop over ``nn.GRUCell``."""

    def _decode_n(self, past_n: torch.Tensor, h_past: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        cond = torch.cat([h_past, z], dim=-1)
        hid = torch.tanh(self.dec_init(cond))
        prev = past_n[:, -1]
        out = []
        for _ in range(self.config.future_frames):
            hid = self.dec_cell(torch.cat([prev, cond], dim=-1), hid)
            prev = prev + self.dec_head(hid)
            out.append(prev)
        return torch.stack(out, dim=1)


VARIANTS = {
    "baseline": (BaselineCVAE, torch.float32),
    "float32": (CVAE, torch.float32),
    "bfloat16": (CVAE, torch.bfloat16),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="+", default=list(DEFAULT_CLIPS))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--steps", type=int, default=20, help="timed steps per variant (after 2 warm-up steps)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--windows-per-epoch", type=int, default=10000)
    ap.add_argument("--epochs", type=int, default=1000, help="schedule length for the projection")
    ap.add_argument("--past", type=int, default=10)
    ap.add_argument("--future", type=int, default=30)
    ap.add_argument("--heldout-fraction", type=float, default=0.1)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's setting)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-epochs", type=int, default=0,
                    help="also time this many real train_cvae epochs per float32/bfloat16 variant")
    args = ap.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    seqs = clip_state_sequences(args.clips)
    split = split_heldout(seqs, args.past + args.future, args.heldout_fraction)
    sampler = WindowSampler(split.train, args.past, args.future)
    frames = sampler.frames()
    config = CVAEConfig(state_dim=sampler.state_dim, past_frames=args.past, future_frames=args.future)
    n_windows = args.batch_size * (args.steps + 2)
    past_np, fut_np = sampler.sample(n_windows, np.random.default_rng(args.seed))
    past, fut = torch.from_numpy(past_np), torch.from_numpy(fut_np)
    native_bf16 = resolve_compute_dtype("auto") == "bfloat16"
    try:
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}, native bfloat16: {native_bf16}, "
          f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), load average {load}")
    print(f"clips: {', '.join(sampler.names)}; {sampler.num_windows} training windows of "
          f"{args.past}+{args.future} frames, state dim {sampler.state_dim}; minibatch {args.batch_size}")

    runs = {}
    for name in args.variants:
        cls, dtype = VARIANTS[name]
        torch.manual_seed(args.seed)
        model = cls(config, mean=frames.mean(axis=0), std=frames.std(axis=0))
        model.train()
        runs[name] = {
            "model": model, "dtype": dtype, "opt": torch.optim.Adam(model.parameters(), lr=1e-3),
            "noise": torch.Generator().manual_seed(args.seed), "wall": [], "cpu": [], "loss": [],
        }

    def step(run: dict, i: int) -> None:
        sl = slice(i * args.batch_size, (i + 1) * args.batch_size)
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.autocast("cpu", dtype=run["dtype"], enabled=run["dtype"] != torch.float32):
            terms = run["model"].loss(past[sl], fut[sl], generator=run["noise"])
        run["opt"].zero_grad(set_to_none=True)
        terms["loss"].backward()
        run["opt"].step()
        run["wall"].append(time.perf_counter() - t0)
        run["cpu"].append(time.process_time() - c0)
        run["loss"].append(float(terms["loss"].detach()))

    for i in range(args.steps + 2):
        for run in runs.values():
            step(run, i)
    steps_per_epoch = math.ceil(args.windows_per_epoch / args.batch_size)
    first = next(iter(runs.values()))
    print(f"\n{args.steps} timed steps per variant (2 warm-up steps dropped), taken in turn; "
          f"projection: {steps_per_epoch} steps/epoch × {args.epochs} epochs")
    print(f"{'variant':10s} {'wall ms/step':>13s} {'cpu ms/step':>12s} {'ratio':>7s} "
          f"{'min/' + str(args.epochs) + ' ep':>11s} {'loss step 1 → last':>22s}")
    for name, run in runs.items():
        wall, cpu = run["wall"][2:], run["cpu"][2:]
        ratio = statistics.median(a / b for a, b in zip(wall, first["wall"][2:]))
        minutes = statistics.median(wall) * steps_per_epoch * args.epochs / 60.0
        print(f"{name:10s} {1e3 * statistics.median(wall):13.1f} {1e3 * statistics.median(cpu):12.1f} "
              f"{ratio:7.3f} {minutes:11.1f} {run['loss'][0]:10.2f} → {run['loss'][-1]:9.2f}")

    for name in args.variants if args.train_epochs > 0 else []:
        if name == "baseline":
            continue
        with tempfile.TemporaryDirectory(prefix="cvae_speed_") as out:
            t0, c0 = time.perf_counter(), time.process_time()
            res = train_cvae(args.clips, out, epochs=args.train_epochs, windows_per_epoch=args.windows_per_epoch,
                             batch_size=args.batch_size, p=args.past, f=args.future, seed=args.seed,
                             heldout_fraction=args.heldout_fraction, checkpoint_every=args.train_epochs,
                             progress=False, compute_dtype=name, threads=args.threads)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        per_epoch = wall / args.train_epochs
        print(f"train_cvae {name}: {args.train_epochs} epochs in {wall:.1f} s wall ({cpu:.1f} s CPU), "
              f"{per_epoch:.2f} s/epoch wall → {per_epoch * args.epochs / 60.0:.1f} min for {args.epochs} epochs; "
              f"last train loss {res.history[-1]['loss']:.2f}, held-out recon "
              f"{res.history[-1].get('heldout_recon', float('nan')):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
