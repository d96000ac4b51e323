"""The rollout's policy call: ``RFCPolicy.forward`` vs SB3's ``ActorCriticPolicy.forward``.

Both compute actions, values and log-probabilities of the same (512, 256) × 2 RFCPolicy for a
batch of observations (RFCHumanoid-Implicit-v0's sizes: 116 observations, 58 actions), under
``torch.no_grad`` with one torch thread (``rfc-gym train``'s rollout setting). SB3's builds a
``torch.distributions.Normal`` per call; ours writes the fixed-std Gaussian out. The two are
timed alternately, ``--calls`` calls per sample, and the ratio is the median of the paired
samples.

    python benchmarks/policy_forward.py
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from rfc_gym.sb3.policy import PAPER_POLICY_LR, RFCPolicy

OBS_DIM, ACT_DIM = 116, 58  # RFCHumanoid-Implicit-v0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="16,50", help="comma-separated batch sizes (n_envs)")
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    th.set_num_threads(1)
    policy = RFCPolicy(
        spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32),
        lambda _: PAPER_POLICY_LR,
    )
    print(f"{'batch':>5s} {'SB3 forward ms':>15s} {'RFCPolicy.forward ms':>21s} {'ratio':>6s}")
    for batch in (int(b) for b in args.batches.split(",")):
        obs = th.randn(batch, OBS_DIM)
        calls = {"sb3": lambda: ActorCriticPolicy.forward(policy, obs), "ours": lambda: policy(obs)}
        times: dict[str, list[float]] = {k: [] for k in calls}
        with th.no_grad():
            for fn in calls.values():  # warm-up
                for _ in range(20):
                    fn()
            for _ in range(args.repeats):
                for key, fn in calls.items():
                    t0 = time.perf_counter()
                    for _ in range(args.calls):
                        fn()
                    times[key].append((time.perf_counter() - t0) / args.calls)
        ratio = statistics.median(o / s for o, s in zip(times["ours"], times["sb3"]))
        print(f"{batch:5d} {statistics.median(times['sb3']) * 1e3:15.3f} "
              f"{statistics.median(times['ours']) * 1e3:21.3f} {ratio:6.3f}")


if __name__ == "__main__":
    main()
