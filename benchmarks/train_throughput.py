"""End-to-end PPO throughput (rollout + update) for RFC-Implicit on the cartwheel, paper settings.

Every row trains ``--iterations`` PPO iterations of ``--samples`` (paper: 50 000) samples through
``rfc-gym train``'s own code (:func:`rfc_gym.sb3.train.train`: the YAML's hyper-parameters,
regulariser, VecMonitor, VecNormalize, RFCPolicy, 10 epochs of 2048-sample mini-batches, the
TensorBoard-scalar and checkpoint callbacks; checkpoints go to a temporary folder). A row is
``KIND:N_ENVS[:ROLLOUT_THREADS/UPDATE_THREADS][:FLAG]...``:

* ``KIND``: ``fast`` (the RFC vector env, ``rfc_gym.envs.vector``), ``subproc`` (SB3
  ``SubprocVecEnv`` over Gymnasium envs) or ``dummy`` (SB3 ``DummyVecEnv``);
* ``N_ENVS``: sub-envs (n_steps = samples / N_ENVS);
* torch threads during the rollout / during the update (default ``1/0``; 0 = every usable core,
  as ``rfc-gym train``). ``1/1`` is the former default (one thread throughout);
* flags that rebuild an earlier default for a before/after row in the same run: ``newton``
  (MuJoCo's Newton constraint solver instead of the default PGS, ``HumanoidConfig.solver``) and
  ``sb3fwd`` (SB3's own ``ActorCriticPolicy.forward`` in the rollout instead of
  ``RFCPolicy.forward``); and the opt-in ``bf16`` (``--compute-dtype bfloat16``: the policy's
  layers multiply in bfloat16).

Reported per iteration (means over the iterations): rollout wall time, split into the policy
forward (the policy calls of the rollout), the base vector env's ``step_wait`` (physics, rewards,
observations; for SubprocVecEnv the wait for the workers) and the rest (SB3's buffer, VecNormalize,
the regulariser, VecMonitor, callbacks); the update; and samples / (rollout + update) seconds.
"rollout CPU use" is this process's CPU time during the rollouts over (cores × their wall time);
1 minus it is the share of core time the rollout left idle (serial Python, waits for the GIL);
"—" for SubprocVecEnv, whose live workers' CPU time the parent cannot see. "other procs" is the
CPU time the rest of the machine used while the row ran (all CPUs' busy time from /proc/stat
minus this process's and its children's): near 0 means the timing is clean.

    flock /tmp/rfc_bench.lock python benchmarks/train_throughput.py              # the BENCHMARKS.md table
    python benchmarks/train_throughput.py --iterations 1 --samples 10000 --rows fast:16,fast:50
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import tempfile
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from rfc_gym.config import DEFAULT_HUMANOID
from rfc_gym.sb3.callbacks import usable_cores
from rfc_gym.sb3.train import DEFAULT_ROLLOUT_THREADS, TrainConfig, train
from rfc_gym.sb3.recipe import load_hyperparams

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
#: The paper's samples per iteration.
PAPER_SAMPLES = 50_000
#: Default rows: the default of the previous round (Newton solver, SB3's policy forward), the
#: current default (50 envs, 1 torch thread in the rollout, every core in the update, PGS, the
#: written-out forward), the same with bfloat16 matrix products (opt-in) and SB3's
#: SubprocVecEnv over 2 Gymnasium envs (one per core here).
DEFAULT_ROWS = "fast:50:1/0:newton:sb3fwd,fast:50,fast:50:bf16,subproc:2"
ROW_FLAGS = ("newton", "sb3fwd", "bf16")


@dataclass(frozen=True)
class Row:
    kind: str
    n_envs: int
    rollout_threads: int
    update_threads: int  # 0: every usable core
    flags: tuple[str, ...] = ()

    @classmethod
    def parse(cls, text: str) -> Row:
        parts = text.strip().split(":")
        flags = tuple(p for p in parts[2:] if p in ROW_FLAGS)
        rest = [p for p in parts[2:] if p not in ROW_FLAGS]
        if len(parts) < 2 or len(rest) > 1 or parts[0] not in ("fast", "subproc", "dummy"):
            raise argparse.ArgumentTypeError(
                f"row {text!r}: expected KIND:N_ENVS[:R/U][:FLAG]..., KIND fast|subproc|dummy, FLAG {'|'.join(ROW_FLAGS)}"
            )
        rollout, update = (rest[0].split("/") if rest else (str(DEFAULT_ROLLOUT_THREADS), "0"))
        return cls(parts[0], int(parts[1]), int(rollout), int(update), flags)

    @property
    def label(self) -> str:
        update = self.update_threads or usable_cores()
        flags = "".join(f", {f}" for f in self.flags)
        return f"{self.kind} {self.n_envs} envs, torch {self.rollout_threads}/{update}{flags}"


def machine_busy_s() -> float:
    """CPU seconds all CPUs have been busy since boot (/proc/stat; NaN where there is none)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return math.nan
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def own_cpu_s() -> float:
    """CPU seconds of this process and its finished children (SubprocVecEnv workers, once joined)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _timed(owner: Any, name: str, acc: list[float]) -> None:
    """Replace ``owner.name`` (a bound method) by a wrapper adding its wall time to ``acc[0]``."""
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            acc[0] += time.perf_counter() - t0

    setattr(owner, name, timed)  # instance attribute: found before the class's method


class PhaseTimers(BaseCallback):
    """Installs timers on the policy's ``forward`` (what PPO calls once per rollout step; the
    update calls ``evaluate_actions``) and on the base vector env's ``step_wait``.

    :param sb3_forward: first put SB3's ``ActorCriticPolicy.forward`` in place of the policy's own.
    """

    def __init__(self, sb3_forward: bool = False) -> None:
        super().__init__()
        self.forward_s = [0.0]
        self.env_s = [0.0]
        self.sb3_forward = sb3_forward
        # This process's CPU seconds and wall seconds summed over the rollouts (SB3's
        # rollout-start / rollout-end callbacks bracket collect_rollouts).
        self.rollout_cpu_s = 0.0
        self.rollout_wall_s = 0.0
        self._start = (0.0, 0.0)

    def _on_training_start(self) -> None:
        if self.sb3_forward:
            policy = self.model.policy
            policy.forward = types.MethodType(ActorCriticPolicy.forward, policy)
        _timed(self.model.policy, "forward", self.forward_s)
        venv: VecEnv = self.model.get_env()
        while isinstance(venv, VecEnvWrapper):
            venv = venv.venv
        _timed(venv, "step_wait", self.env_s)

    def _on_rollout_start(self) -> None:
        self._start = (own_cpu_s(), time.perf_counter())

    def _on_rollout_end(self) -> None:
        cpu0, wall0 = self._start
        self.rollout_cpu_s += own_cpu_s() - cpu0
        self.rollout_wall_s += time.perf_counter() - wall0

    def _on_step(self) -> bool:
        return True


def run_row(row: Row, iterations: int, samples: int, seed: int) -> dict[str, Any]:
    if samples % row.n_envs:
        raise SystemExit(f"--samples {samples} is not a multiple of {row.n_envs} envs (row {row.label}).")
    timers = PhaseTimers(sb3_forward="sb3fwd" in row.flags)
    env_kwargs = {"config": dataclasses.replace(DEFAULT_HUMANOID, solver="newton")} if "newton" in row.flags else {}
    busy0, own0 = machine_busy_s(), own_cpu_s()
    with tempfile.TemporaryDirectory(prefix="rfc_bench_") as tmp:
        cfg = TrainConfig(
            env_id=ENV_ID, clip=CLIP, out_dir=Path(tmp) / "run", timesteps=iterations * samples,
            n_envs=row.n_envs, n_steps=samples // row.n_envs, seed=seed, checkpoint_every=10**6,
            threads=row.rollout_threads, update_threads=row.update_threads or None, vec_env=row.kind,
            progress_bar=False, tensorboard=False, verbose=0, extra_callbacks=[timers], env_kwargs=env_kwargs,
            compute_dtype="bfloat16" if "bf16" in row.flags else None,
        )
        result = train(cfg)
    others = (machine_busy_s() - busy0) - (own_cpu_s() - own0)
    history = result.timer.history
    n = max(len(history), 1)
    done = sum(s for s, _, _ in history)
    rollout = sum(r for _, r, _ in history)
    update = sum(u for _, _, u in history)
    forward, env = timers.forward_s[0], timers.env_s[0]
    return {
        "label": row.label,
        "vec_env": result.checkpoint.manifest["vec_env"],
        "iterations": len(history),
        "rollout_s": rollout / n,
        "forward_s": forward / n,
        "env_s": env / n,
        "other_s": (rollout - forward - env) / n,
        "update_s": update / n,
        "rollout_per_s": done / max(rollout, 1e-9),
        "samples_per_s": done / max(rollout + update, 1e-9),
        "others_cpu_s": others,
        # Share of the machine's cores this process kept busy during the rollouts; SubprocVecEnv's
        # workers are live children whose CPU time os.times() does not see, hence None.
        "rollout_cpu_use": (timers.rollout_cpu_s / (usable_cores() * timers.rollout_wall_s)
                            if row.kind != "subproc" and timers.rollout_wall_s > 0 else None),
        "history": history,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=2, help="PPO iterations per row (default 2)")
    parser.add_argument("--samples", "--n-steps-total", type=int, default=PAPER_SAMPLES,
                        help="samples per iteration (paper: 50 000)")
    parser.add_argument("--rows", type=lambda s: [Row.parse(r) for r in s.split(",") if r.strip()],
                        default=[Row.parse(r) for r in DEFAULT_ROWS.split(",")],
                        help=f"comma-separated KIND:N_ENVS[:R/U] (default {DEFAULT_ROWS})")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    hp = load_hyperparams(ENV_ID)
    load = os.getloadavg()
    results = [run_row(row, args.iterations, args.samples, args.seed) for row in args.rows]
    table = Table(
        title=f"PPO {ENV_ID} / {CLIP}: {args.iterations} iteration(s) x {args.samples} samples, "
        f"batch {hp.ppo_kwargs['batch_size']}, {hp.ppo_kwargs['n_epochs']} epochs; {usable_cores()} cores, "
        f"load before {load[0]:.2f}"
    )
    columns = ("config", "vec env", "rollout s", "policy fwd s", "env step s", "other s", "update s",
               "rollout samples/s", "samples/s", "rollout CPU use", "other procs CPU s")
    for col in columns:
        table.add_column(col, justify="left" if col in ("config", "vec env") else "right")
    for r in results:
        table.add_row(
            r["label"], r["vec_env"], f"{r['rollout_s']:.2f}", f"{r['forward_s']:.2f}", f"{r['env_s']:.2f}",
            f"{r['other_s']:.2f}", f"{r['update_s']:.2f}", f"{r['rollout_per_s']:.0f}", f"{r['samples_per_s']:.0f}",
            "—" if r["rollout_cpu_use"] is None else f"{r['rollout_cpu_use']:.2f}", f"{r['others_cpu_s']:.1f}",
        )
    Console(width=200).print(table)
    for r in results:
        per_iter = ", ".join(f"{s / max(ro, 1e-9):.0f}" for s, ro, _ in r["history"])
        print(f"{r['label']}: rollout samples/s per iteration {per_iter}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
