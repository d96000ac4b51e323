"""Env step speed: raw MuJoCo physics vs the single env vs the vector env, one clip, one run.

Rows (all on the same clip and humanoid, zero actions, episodes reset as the env resets them):

* ``raw physics``: what a policy step cannot avoid: ``mj_step(m, d, frame_skip)`` (frame_skip
  physics steps in one call) on the native position-actuator model with the controls a zero
  action gives (PD targets at the joint-range centres), in a bare Python loop that resets when
  and as the env does, so it integrates exactly the states ``env.step`` integrates;
* ``raw physics, stable_pd``: ``HumanoidSim.simulate()`` alone with the stable-PD controller (its
  per-substep PD solve is physics cost of that controller, not env overhead);
* ``env.step`` on ``env.unwrapped`` and through ``gym.make``'s wrappers, per id and controller;
* the vector env (``RFCHumanoidVectorEnv``, RFCHumanoid-Implicit-v0, native) for N envs and
  1 / 2 threads: env-steps per second;
* ``physics threads``: N = 8 raw-physics cores stepped serially vs by 2 threads (checks that
  MuJoCo releases the GIL, i.e. that the thread pool can give ~2× on physics).

Each number is the median of ``--repeats`` repeats of ≥ ``--steps`` env steps (after a warm-up).
Ratios are time per env step over raw physics, and vector env-steps/s over the single env's
(``env.unwrapped``, Implicit, native). The machine's load average is printed before and after:
take numbers on a quiet machine.

Example (about 2 minutes on 2 cores)::

    RFC_GYM_DATA_DIR=/work/shared/cmu_mocap python benchmarks/env_step.py --clip cartwheel
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import mujoco
import numpy as np

import rfc_gym
from rfc_gym.envs.humanoid_env import initial_state
from rfc_gym.envs.vector import RFCHumanoidVectorEnv

IDS = tuple(rfc_gym.ENV_IDS)
CONTROLLERS = ("native", "stable_pd")
VECTOR_SIZES = (1, 2, 8, 32)
VECTOR_THREADS = (1, 2)
SEED = 0


def _median_time(fn, steps: int, repeats: int) -> float:
    """Median over repeats of (seconds of fn(steps)) / steps."""
    fn(max(10, steps // 10))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(steps)
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times)


def raw_physics(clip: str, steps: int, repeats: int, reference) -> float:
    """Seconds per policy step of mj_step(m, d, frame_skip) on the native model with zero-action
    controls, resetting exactly when and as the env does (so it integrates the very same states
    as ``env.step`` with zero actions)."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip=clip, reference=reference).unwrapped
    env.reset(seed=SEED)
    sim, ref = env.sim, env.reference
    m, d = sim.model, sim.data
    ctrl = sim.target_center.copy()  # the PD targets of a zero action (target_mode="range")
    frame_skip, last, min_z = sim.options.frame_skip, ref.num_frames - 1, env._min_root_z
    state = {"frame": env.ref_index}

    def run(n: int) -> None:
        for _ in range(n):
            d.ctrl[: sim.nj] = ctrl
            mujoco.mj_step(m, d, frame_skip)  # the frame_skip steps in one C call
            state["frame"] += 1
            if state["frame"] >= last or d.qpos[2] < min_z:
                state["frame"], qpos, qvel = initial_state(ref, env.start_frame, env.init_noise, env.np_random)
                sim.set_state(qpos, qvel)

    return _median_time(run, steps, repeats)


def raw_simulate(clip: str, controller: str, steps: int, repeats: int, reference) -> float:
    """Seconds per policy step of HumanoidSim.apply_action + simulate only (with the env's resets)."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip=clip, controller=controller, reference=reference).unwrapped
    env.reset(seed=SEED)
    sim = env.sim
    a = np.zeros(env.action_space.shape)

    def run(n: int) -> None:
        for _ in range(n):
            sim.apply_action(a, None)
            sim.simulate()
            env.ref_index += 1
            if env.ref_index >= env.reference.num_frames - 1 or sim.data.qpos[2] < env._min_root_z:
                env.reset()

    return _median_time(run, steps, repeats)


def env_steps(env_id: str, controller: str, wrapped: bool, clip: str, steps: int, repeats: int, reference) -> float:
    env = gym.make(env_id, clip=clip, controller=controller, reference=reference)
    target = env if wrapped else env.unwrapped
    target.reset(seed=SEED)
    a = np.zeros(env.action_space.shape, dtype=np.float32)

    def run(n: int) -> None:
        for _ in range(n):
            _, _, term, trunc, _ = target.step(a)
            if term or trunc:
                target.reset()

    return _median_time(run, steps, repeats)


def vector_steps(num_envs: int, threads: int, clip: str, steps: int, repeats: int, reference) -> float:
    """Seconds per env step (vector call time / N)."""
    venv = RFCHumanoidVectorEnv(num_envs, num_threads=threads, clip=clip, residual="implicit", reference=reference)
    venv.reset(seed=SEED)
    a = np.zeros(venv.action_space.shape)
    calls = max(10, math.ceil(steps / num_envs))

    def run(n: int) -> None:
        for _ in range(n):
            venv.step(a)

    t = _median_time(run, calls, repeats) / num_envs
    venv.close()
    return t


def physics_threads(clip: str, steps: int, repeats: int, reference, cores: int = 8) -> tuple[float, float]:
    """(serial, 2-thread) seconds per env step of raw physics on `cores` model copies."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip=clip, reference=reference).unwrapped
    ref, sim = env.reference, env.sim
    models = [copy.deepcopy(sim.model) for _ in range(cores)]
    datas = [mujoco.MjData(m) for m in models]
    starts = np.linspace(0, ref.num_frames - 40, cores).astype(int)

    def reset_all() -> None:
        for d, m, f in zip(datas, models, starts):
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = ref.qpos[f], ref.qvel[f]
            d.ctrl[: sim.nj] = sim.target_center
            mujoco.mj_forward(m, d)

    def chunk(ids) -> None:
        for i in ids:
            mujoco.mj_step(models[i], datas[i], sim.options.frame_skip)

    pool = ThreadPoolExecutor(1)
    halves = (range(0, cores // 2), range(cores // 2, cores))

    def serial(n: int) -> None:
        for _ in range(n):
            chunk(range(cores))

    def threaded(n: int) -> None:
        for _ in range(n):
            f = pool.submit(chunk, halves[1])
            chunk(halves[0])
            f.result()

    calls = max(10, math.ceil(steps / cores))
    out = []
    for fn in (serial, threaded):
        reset_all()  # both runs integrate the same 30 frames' worth of states from the same starts
        out.append(_median_time(lambda n: (reset_all(), fn(n)), min(calls, 30), repeats) / cores)
    pool.shutdown()
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clip", default="cartwheel")
    p.add_argument("--steps", type=int, default=300, help="env steps per repeat (default 300)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per number; the median is shown (default 5)")
    p.add_argument("--skip-vector", action="store_true", help="only raw physics and the single env")
    args = p.parse_args(argv)

    from rfc_gym.mocap.reference import load_reference

    load0 = os.getloadavg()[0]
    reference = load_reference(args.clip)
    steps, reps = args.steps, args.repeats
    print(f"clip {args.clip} ({reference.num_frames} frames), {steps} steps × {reps} repeats, medians; "
          f"load average before: {load0:.2f}")
    raw = raw_physics(args.clip, steps, reps, reference)
    rows: list[tuple[str, float, float | None]] = [("raw physics (mj_step × frame_skip, native)", raw, None)]
    rows.append(("raw physics, stable_pd (simulate only)", raw_simulate(args.clip, "stable_pd", steps, reps, reference), None))
    single = None
    for env_id in IDS:
        for ctrl in CONTROLLERS:
            for wrapped in (False, True):
                t = env_steps(env_id, ctrl, wrapped, args.clip, steps, reps, reference)
                if env_id == "RFCHumanoid-Implicit-v0" and ctrl == "native" and not wrapped:
                    single = t
                rows.append((f"{env_id} {ctrl} {'gym.make' if wrapped else 'unwrapped'}", t, None))
    if not args.skip_vector:
        for threads in VECTOR_THREADS:
            for n in VECTOR_SIZES:
                t = vector_steps(n, threads, args.clip, steps, reps, reference)
                rows.append((f"vector Implicit native N={n} threads={threads}", t, single / t))
        serial, threaded = physics_threads(args.clip, steps, reps, reference)
        rows.append(("physics threads: 8 cores serial", serial, None))
        rows.append(("physics threads: 8 cores, 2 threads", threaded, serial / threaded))

    print(f"\n| {'configuration':<52} | {'ms / env step':>13} | {'env steps / s':>13} | {'× raw physics':>13} | {'speed-up':>8} |")
    print(f"|{'-' * 54}|{'-' * 15}:|{'-' * 15}:|{'-' * 15}:|{'-' * 9}:|")
    for name, t, speedup in rows:
        sp = f"{speedup:.2f}×" if speedup is not None else ""
        print(f"| {name:<52} | {t * 1e3:13.3f} | {1.0 / t:13.0f} | {t / raw:13.2f} | {sp:>8} |")
    print(f"\nspeed-up: vector rows vs {IDS[0]} native unwrapped; physics threads: 2 threads vs serial. "
          f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
