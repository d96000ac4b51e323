"""Cost of rerun recording per env step: the bare env vs :class:`RerunRecorder` on it.

Rows (same env, same seeded small random actions, resets included whenever an episode ends):

* ``off``: ``RerunRecorder(env, path, enabled=False)`` (the wrapper only forwards);
* ``on, every step``: everything logged at every step (the default);
* ``on, every=10``: every 10th step (plus resets and episode ends);
* ``on, every step + body transforms``: also one ``Transform3D`` per body per step
  (``log_body_transforms=True``), when the recorder has that option.

Each row is the median over ``--repeats`` runs of ``--steps`` env steps of (wall time of the
loop + closing the recording, i.e. flushing everything to the file) / steps, in ms per step.

    python benchmarks/rerun_cost.py
    python benchmarks/rerun_cost.py --steps 300 --repeats 5 --env RFCHumanoid-Explicit-v0
"""

from __future__ import annotations

import argparse
import inspect
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import rfc_gym  # noqa: F401  (registers the env ids)
from rfc_gym.wrappers.rerun_recorder import RerunRecorder

#: Steps run before timing, so lazy initialisation (static geometry, first file write) is excluded.
WARMUP_STEPS = 20
#: Random actions are uniform in [-ACTION_SCALE, ACTION_SCALE]: full-range random residual wrenches
#: (±100 N) make the simulation unstable within a few steps, which is not what a policy does.
ACTION_SCALE = 0.1


def run(env: gym.Env, path: Path, steps: int, seed: int, **recorder_kwargs: Any) -> tuple[float, int]:
    """ms per step of ``steps`` steps through a fresh recorder (close included), file bytes."""
    rng = np.random.default_rng(seed)
    shape = (WARMUP_STEPS + steps,) + env.action_space.shape
    actions = rng.uniform(-ACTION_SCALE, ACTION_SCALE, shape).astype(np.float32)
    rec = RerunRecorder(env, path, **recorder_kwargs)
    rec.reset(seed=seed)
    for a in actions[:WARMUP_STEPS]:
        _, _, term, trunc, _ = rec.step(a)
        if term or trunc:
            rec.reset()
    actions = actions[WARMUP_STEPS:]
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = rec.step(a)
        if term or trunc:
            rec.reset()
    rec.close_recording()
    elapsed = time.perf_counter() - t0
    size = path.stat().st_size if path.exists() else 0
    return 1e3 * elapsed / steps, size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="RFCHumanoid-Explicit-v0")
    parser.add_argument("--clip", default="cartwheel")
    parser.add_argument("--steps", type=int, default=300, help="timed env steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per row (the median is shown)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gym.make(args.env, clip=args.clip)
    params = inspect.signature(RerunRecorder.__init__).parameters
    rows: list[tuple[str, dict[str, Any]]] = [
        ("off (enabled=False)", {"enabled": False}),
        ("on, every step", {}),
        ("on, every=10", {"every": 10}),
    ]
    if "log_body_transforms" in params:
        rows.append(("on, every step + body transforms", {"log_body_transforms": True}))
    print(f"{args.env} on {args.clip!r}: {args.steps} steps x {args.repeats} runs, median ms per env step")
    print(f"{'mode':<36} {'ms/step':>8} {'+ms vs off':>10} {'file KiB/step':>14}")
    with tempfile.TemporaryDirectory() as tmp:
        base_ms = None
        for name, kwargs in rows:
            times, sizes = [], []
            for r in range(args.repeats):
                path = Path(tmp) / f"{len(times)}_{r}.rrd"
                ms, size = run(env, path, args.steps, args.seed + r, **kwargs)
                times.append(ms)
                sizes.append(size)
                if path.exists():
                    os.remove(path)
            ms = statistics.median(times)
            base_ms = ms if base_ms is None else base_ms
            kib = statistics.median(sizes) / 1024 / (args.steps + WARMUP_STEPS)
            print(f"{name:<36} {ms:8.2f} {ms - base_ms:10.2f} {kib:14.1f}")
    env.close()


if __name__ == "__main__":
    main()
