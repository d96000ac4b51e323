"""End-to-end PPO throughput (rollout + update) for RFC-Implicit on the cartwheel, paper settings.

Compares, in the same run, the rollout backends of :func:`rfc_gym.sb3.train.make_train_env`:

* ``fast``: the RFC vector env (``rfc_gym.envs.vector``), with the YAML's ``n_envs``;
* ``subproc``: SB3 ``SubprocVecEnv`` over 2 Gymnasium envs (the generic baseline);
* ``dummy``: SB3 ``DummyVecEnv`` (optional, ``--backends``).

Each backend trains ``--iterations`` PPO iterations of ``--n-steps-total`` samples with the
YAML's hyper-parameters (regulariser, VecNormalize, RFCPolicy, 10 epochs of 2048-sample batches).
Reported per iteration (mean): rollout wall time, of which policy forward time (the policy calls
during the rollout), env time (the rest of the rollout), update time, and samples/s over
rollout + update.

    python benchmarks/train_throughput.py --iterations 3
    python benchmarks/train_throughput.py --iterations 1 --n-steps-total 10000 --backends fast,subproc
"""

from __future__ import annotations

import argparse
import functools
import time

import torch as th
from rich.console import Console
from rich.table import Table
from stable_baselines3 import PPO

from rfc_gym.sb3.callbacks import IterationTimer
from rfc_gym.sb3.train import DEFAULT_TORCH_THREADS, load_hyperparams, make_train_env, wrap_train_env

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
#: Sub-envs of the SubprocVecEnv baseline (one per core of a small machine).
SUBPROC_ENVS = 2


class ForwardTimer:
    """Wraps ``policy.forward`` (what PPO calls once per rollout step) to sum its wall time."""

    def __init__(self, policy: th.nn.Module) -> None:
        self.total_s = 0.0
        self.calls = 0
        inner = policy.forward

        @functools.wraps(inner)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.total_s += time.perf_counter() - t0
                self.calls += 1

        policy.forward = timed  # instance attribute: nn.Module.__call__ finds it first


def run_backend(kind: str, n_envs: int, iterations: int, n_steps_total: int, seed: int) -> dict[str, float]:
    n_steps = max(n_steps_total // n_envs, 1)
    hp = load_hyperparams(ENV_ID, overrides={"n_envs": n_envs, "n_steps": n_steps})
    base = make_train_env(ENV_ID, n_envs, seed, {"clip": CLIP}, kind=kind)
    venv = wrap_train_env(base, hp)
    model = PPO(hp.policy, venv, seed=seed, device="cpu", verbose=0, **hp.ppo_kwargs)
    forward = ForwardTimer(model.policy)
    timer = IterationTimer()
    t0 = time.perf_counter()
    model.learn(total_timesteps=iterations * hp.samples_per_iteration, callback=timer, progress_bar=False)
    wall = time.perf_counter() - t0
    venv.close()
    samples = sum(s for s, _, _ in timer.history)
    rollout = sum(r for _, r, _ in timer.history)
    update = sum(u for _, _, u in timer.history)
    n = max(len(timer.history), 1)
    return {
        "backend": f"{kind} ({type(base).__name__})",
        "n_envs": n_envs,
        "samples_per_iter": hp.samples_per_iteration,
        "rollout_s": rollout / n,
        "forward_s": forward.total_s / n,
        "env_s": (rollout - forward.total_s) / n,
        "update_s": update / n,
        "samples_per_s": samples / max(rollout + update, 1e-9),
        "wall_s": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--n-steps-total", type=int, default=50_000, help="samples per iteration (paper: 50 000)")
    parser.add_argument("--backends", default="fast,subproc", help="comma-separated: fast, subproc, dummy")
    parser.add_argument("--fast-envs", type=int, default=None, help="sub-envs of the fast env (default: YAML n_envs)")
    parser.add_argument("--threads", type=int, default=DEFAULT_TORCH_THREADS,
                        help=f"torch CPU threads (default {DEFAULT_TORCH_THREADS}, as rfc-gym train; 0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    yaml_envs = load_hyperparams(ENV_ID).n_envs
    rows = []
    for kind in [b.strip() for b in args.backends.split(",") if b.strip()]:
        n_envs = {"fast": args.fast_envs or yaml_envs, "subproc": SUBPROC_ENVS, "dummy": args.fast_envs or yaml_envs}[kind]
        rows.append(run_backend(kind, n_envs, args.iterations, args.n_steps_total, args.seed))
    table = Table(title=f"PPO on {ENV_ID} / {CLIP}: {args.iterations} iteration(s), torch threads {th.get_num_threads()}")
    for col in ("backend", "n_envs", "samples/iter", "rollout s", "forward s", "env s", "update s", "samples/s"):  # noqa: E501
        table.add_column(col, justify="left" if col == "backend" else "right")
    for r in rows:
        table.add_row(
            r["backend"], str(r["n_envs"]), str(r["samples_per_iter"]), f"{r['rollout_s']:.2f}",
            f"{r['forward_s']:.2f}", f"{r['env_s']:.2f}", f"{r['update_s']:.2f}", f"{r['samples_per_s']:.0f}",
        )
    Console(width=140).print(table)


if __name__ == "__main__":
    main()
