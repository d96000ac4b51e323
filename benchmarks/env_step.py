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
  1 / 2 threads, against raw physics of the same N humanoids' states and against N
  ``gym.make`` envs stepped in a loop (seeds ``SEED + i``: the same transitions);
* ``physics threads``: N = 8 raw-physics cores stepped serially vs by 2 threads (checks that
  MuJoCo releases the GIL, i.e. that the thread pool can give ~2× on physics);
* ``--breakdown``: where ``env.step``'s time goes, per id (native, unwrapped): the calls
  ``RFCHumanoidEnv.step`` makes, in its order, each timed inside the stepping loop (so with the
  cache misses each ``mj_step`` causes; ~0.1 µs of timer per stage).

``× raw CPU`` is the same ratio in process CPU time (immune to the process being descheduled by
other load; not shown for multi-threaded rows). Each number is the median of ``--repeats``
rounds of ≥ ``--steps`` env steps (after a warm-up), the configurations measured round-robin.
Every ratio (time per env step over raw physics; vector env steps/s over the single env's,
``env.unwrapped`` Implicit native, and over N single envs in a loop) comes from paired samples:
the configurations a row is compared with are measured again right before it in each round
(``Runner.anchors``), so that the load bursts of the shared machine hit both sides alike; the
per-round ratios are then medianed. The machine's load average is printed before and after:
take numbers on a quiet machine.

Example (about 3 minutes on 2 cores with ``--repeats 15 --steps 150``)::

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


class Runner:
    """One benchmarked configuration: ``run(n)`` performs n calls of ``per`` env steps each.

    ``anchors``: the configurations this one is compared with; each is measured again right
    before every measurement of this one (paired samples a fraction of a second apart, so that
    the shared machine's load bursts hit both sides of a ratio alike).
    """

    def __init__(self, name: str, run, calls: int, per: int = 1, close=None, threaded: bool = False):
        self.name, self.run, self.calls, self.per, self.close = name, run, calls, per, close
        self.threaded = threaded
        self.times: list[float] = []  # wall-clock seconds per env step, one per round
        self.cpu: list[float] = []  # process CPU seconds per env step, one per round
        self.anchors: list[Runner] = []
        self.paired: dict[str, tuple[list[float], list[float]]] = {}  # anchor name → its paired (wall, cpu)

    def sample(self) -> tuple[float, float]:
        """(wall, process CPU) seconds per env step of one measurement."""
        t0, c0 = time.perf_counter(), time.process_time()
        self.run(self.calls)
        steps = self.calls * self.per
        return (time.perf_counter() - t0) / steps, (time.process_time() - c0) / steps

    def measure(self) -> None:
        """One round: each anchor, then this configuration."""
        for a in self.anchors:
            wall, cpu = a.sample()
            pw, pc = self.paired.setdefault(a.name, ([], []))
            pw.append(wall)
            pc.append(cpu)
        wall, cpu = self.sample()
        self.times.append(wall)
        self.cpu.append(cpu)


def raw_physics(clip: str, steps: int, reference) -> Runner:
    """mj_step(m, d, frame_skip) on the native model with zero-action controls, resetting exactly
    when and as the env does (so it integrates the very same states as ``env.step`` with zero
    actions)."""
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

    return Runner("raw physics (mj_step × frame_skip, native)", run, steps)


def raw_simulate(clip: str, controller: str, steps: int, reference) -> Runner:
    """HumanoidSim.apply_action + simulate only (with the env's resets)."""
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

    return Runner(f"raw physics, {controller} (simulate only)", run, steps)


def _zero_action_runner(name: str, env, steps: int, close=None) -> Runner:
    """Step ``env`` with zero actions, resetting at episode ends."""
    env.reset(seed=SEED)
    a = np.zeros(env.action_space.shape, dtype=np.float32)

    def run(n: int) -> None:
        for _ in range(n):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    return Runner(name, run, steps, close=close)


def env_steps(env_id: str, controller: str, wrapped: bool, clip: str, steps: int, reference) -> Runner:
    env = gym.make(env_id, clip=clip, controller=controller, reference=reference)
    target = env if wrapped else env.unwrapped
    return _zero_action_runner(f"{env_id} {controller} {'gym.make' if wrapped else 'unwrapped'}", target, steps)


def recorded_steps(env_id: str, every: int, clip: str, steps: int, reference) -> Runner:
    """``env.step`` through :class:`RerunRecorder` writing a real .rrd (recording on)."""
    import tempfile

    from rfc_gym.wrappers import RerunRecorder

    tmp = tempfile.mkdtemp(prefix="rfc_env_step_rrd_")
    env = RerunRecorder(gym.make(env_id, clip=clip, reference=reference), path=f"{tmp}/bench.rrd", every=every)
    return _zero_action_runner(f"{env_id} native + RerunRecorder every={every}", env, steps, close=env.close)


def vector_steps(num_envs: int, threads: int, clip: str, steps: int, reference) -> Runner:
    venv = RFCHumanoidVectorEnv(num_envs, num_threads=threads, clip=clip, residual="implicit", reference=reference)
    venv.reset(seed=SEED)
    a = np.zeros(venv.action_space.shape)

    def run(n: int) -> None:
        for _ in range(n):
            venv.step(a)

    return Runner(f"vector env N={num_envs} threads={threads}", run, max(10, math.ceil(steps / num_envs)),
                  per=num_envs, close=venv.close, threaded=venv.num_threads > 1)


def single_loop_steps(num_envs: int, clip: str, steps: int, reference) -> Runner:
    """N ``gym.make`` envs stepped in a Python loop with NEXT_STEP autoreset: the same transitions
    as the vector env (Gymnasium's SyncVectorEnv cannot batch this env's ragged contact infos)."""
    envs = [gym.make("RFCHumanoid-Implicit-v0", clip=clip, reference=reference) for _ in range(num_envs)]
    for i, e in enumerate(envs):
        e.reset(seed=SEED + i)
    done = [False] * num_envs
    a = np.zeros(envs[0].action_space.shape, dtype=np.float32)

    def run(n: int) -> None:
        for _ in range(n):
            for i, e in enumerate(envs):
                if done[i]:
                    e.reset()
                    done[i] = False
                else:
                    _, _, term, trunc, _ = e.step(a)
                    done[i] = term or trunc

    return Runner(f"{num_envs} gym.make envs in a loop", run, max(10, math.ceil(steps / num_envs)), per=num_envs)


def raw_physics_n(num_envs: int, clip: str, steps: int, reference) -> Runner:
    """Raw physics (as ``raw_physics``) of N humanoids integrating the vector env's states: env i
    seeded SEED + i, NEXT_STEP autoreset (the step after an episode's end only resets)."""
    envs = [gym.make("RFCHumanoid-NoResidual-v0", clip=clip, reference=reference).unwrapped for _ in range(num_envs)]
    states = []
    for i, env in enumerate(envs):
        env.reset(seed=SEED + i)
        states.append({"env": env, "frame": env.ref_index, "done": False})
    ref = reference
    last = ref.num_frames - 1

    def run(n: int) -> None:
        for _ in range(n):
            for st in states:
                env = st["env"]
                sim = env.sim
                if st["done"]:
                    st["frame"], qpos, qvel = initial_state(ref, env.start_frame, env.init_noise, env.np_random)
                    sim.set_state(qpos, qvel)
                    st["done"] = False
                    continue
                sim.data.ctrl[: sim.nj] = sim.target_center
                mujoco.mj_step(sim.model, sim.data, sim.options.frame_skip)
                st["frame"] += 1
                st["done"] = st["frame"] >= last or sim.data.qpos[2] < env._min_root_z

    return Runner(f"raw physics, N={num_envs} humanoids (vector env's states)", run,
                  max(10, math.ceil(steps / num_envs)), per=num_envs)


def physics_threads(clip: str, steps: int, reference, cores: int = 8) -> tuple[Runner, Runner]:
    """Raw physics on `cores` model copies, serial and with 2 threads (same start states each call)."""
    env = gym.make("RFCHumanoid-NoResidual-v0", clip=clip, reference=reference).unwrapped
    ref, sim = env.reference, env.sim
    models = [copy.deepcopy(sim.model) for _ in range(cores)]
    datas = [mujoco.MjData(m) for m in models]
    starts = np.linspace(0, ref.num_frames - 40, cores).astype(int)
    pool = ThreadPoolExecutor(1)
    halves = (range(0, cores // 2), range(cores // 2, cores))
    calls = min(30, max(10, math.ceil(steps / cores)))  # ≤ 30 policy steps from the start states

    def reset_all() -> None:
        for d, m, f in zip(datas, models, starts):
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = ref.qpos[f], ref.qvel[f]
            d.ctrl[: sim.nj] = sim.target_center
            mujoco.mj_forward(m, d)

    def chunk(ids) -> None:
        for i in ids:
            mujoco.mj_step(models[i], datas[i], sim.options.frame_skip)

    def serial(n: int) -> None:
        reset_all()
        for _ in range(n):
            chunk(range(cores))

    def threaded(n: int) -> None:
        reset_all()
        for _ in range(n):
            f = pool.submit(chunk, halves[1])
            chunk(halves[0])
            f.result()

    return (Runner(f"physics threads: {cores} cores, serial", serial, calls, per=cores),
            Runner(f"physics threads: {cores} cores, 2 threads", threaded, calls, per=cores, close=pool.shutdown,
                   threaded=True))


def step_breakdown(env_id: str, clip: str, steps: int, reference) -> tuple[dict[str, float], float]:
    """µs per env step of each stage of ``RFCHumanoidEnv.step`` (the same calls in the same order,
    zero actions, with the env's resets), and the measured ``env.step`` of the same env for
    comparison. Keep in step with ``RFCHumanoidEnv.step``."""
    env = gym.make(env_id, clip=clip, reference=reference).unwrapped
    env.reset(seed=SEED)
    sim = env.sim
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    pc = time.perf_counter_ns
    names = ("check action", "apply action", "simulate: checks", "simulate: mj_step", "residual info", "contacts",
             "info dict", "refresh (mj_kinematics, mj_comPos)", "reward", "reward info", "observation", "termination, copies")
    acc = dict.fromkeys(names, 0)
    for it in range(steps + steps // 10):
        if it == steps // 10:  # warm-up done
            acc = dict.fromkeys(names, 0)
        t0 = pc()
        action = env._check_action(a)
        t1 = pc()
        nxt = env.ref_index + 1
        sim.apply_action(action, env.reference.qpos[nxt, 7:])
        t2 = pc()
        w0 = sim._warning_count()
        t3 = pc()
        mujoco.mj_step(sim.model, sim.data, sim.options.frame_skip)
        t4 = pc()
        ok = sim._warning_count() == w0 and math.isfinite(np.add.reduce(sim._qpos) + np.add.reduce(sim._qvel))
        t5 = pc()
        residual = sim.residual_state()
        t6 = pc()
        contact_pos, contact_force, contact_normal = sim.contacts()
        t7 = pc()
        env.ref_index = nxt
        truncated = nxt >= env.reference.num_frames - 1
        info = {"frame": nxt, "unstable": not ok, "residual_force": residual.force, "residual_torque": residual.torque,
                "residual_point": residual.point, "contact_pos": contact_pos, "contact_force": contact_force,
                "contact_normal_force": contact_normal, "joint_torque": sim.joint_torque()}
        t8 = pc()
        sim.refresh()
        t9 = pc()
        total, terms = env._reward_arrays()
        t10 = pc()
        info.update(zip(env._reward_info_keys, terms[0].tolist()))
        t11 = pc()
        obs = env._observation()
        env._last_obs = obs
        t12 = pc()
        terminated = bool(sim._qpos[2] < env._min_root_z)
        obs.copy(), total.item()
        t13 = pc()
        for k, dt in zip(names, (t1 - t0, t2 - t1, t3 - t2 + t5 - t4, t4 - t3, t6 - t5, t7 - t6, t8 - t7, t9 - t8,
                                 t10 - t9, t11 - t10, t12 - t11, t13 - t12)):
            acc[k] += dt
        if terminated or truncated or not ok:
            env.reset()
    per = {k: v / steps / 1e3 for k, v in acc.items()}
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return per, (time.perf_counter() - t0) / steps * 1e6


def print_breakdown(clip: str, steps: int, reference) -> None:
    rows = {env_id: step_breakdown(env_id, clip, steps, reference) for env_id in IDS}
    short = {env_id: env_id.split("-")[1] for env_id in IDS}
    print(f"\nWhere env.step's time goes (µs per step, native, unwrapped, {steps} steps, timed inside the loop):\n")
    print(f"| {'stage':<36} | " + " | ".join(f"{short[e]:>10}" for e in IDS) + " |")
    print(f"|{'-' * 38}|" + "|".join(f"{'-' * 11}:" for _ in IDS) + "|")
    names = next(iter(rows.values()))[0]
    for k in names:
        print(f"| {k:<36} | " + " | ".join(f"{rows[e][0][k]:10.1f}" for e in IDS) + " |")
    over = {e: sum(v for k, v in rows[e][0].items() if k != "simulate: mj_step") for e in IDS}
    print(f"| {'overhead (all but mj_step)':<36} | " + " | ".join(f"{over[e]:10.1f}" for e in IDS) + " |")
    print(f"| {'env.step, measured':<36} | " + " | ".join(f"{rows[e][1]:10.1f}" for e in IDS) + " |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clip", default="cartwheel")
    p.add_argument("--steps", type=int, default=300, help="env steps per repeat (default 300)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per number; the median is shown (default 5)")
    p.add_argument("--skip-vector", action="store_true", help="only raw physics and the single env")
    p.add_argument("--breakdown", action="store_true", help="also time each stage of env.step (after the tables)")
    args = p.parse_args(argv)

    from rfc_gym.mocap.reference import load_reference

    load0 = os.getloadavg()[0]
    reference = load_reference(args.clip)
    steps = args.steps
    raw = raw_physics(args.clip, steps, reference)
    runners = [raw, raw_simulate(args.clip, "stable_pd", steps, reference)]
    single = {}
    for env_id in IDS:
        for ctrl in CONTROLLERS:
            for wrapped in (False, True):
                runners.append(env_steps(env_id, ctrl, wrapped, args.clip, steps, reference))
                single[(env_id, ctrl, wrapped)] = runners[-1]
    for every in (1, 10):  # the cost of recording (issue: "cost per step with recording on")
        runners.append(recorded_steps(IDS[1], every, args.clip, steps, reference))
        single[("rerun", every)] = runners[-1]
    base = single[(IDS[0], "native", False)]
    for r in runners[1:]:
        r.anchors = [raw]
    groups = []
    if not args.skip_vector:
        for n in VECTOR_SIZES:
            raw_n, sync_n = raw_physics_n(n, args.clip, steps, reference), single_loop_steps(n, args.clip, steps, reference)
            vecs = [vector_steps(n, t, args.clip, steps, reference) for t in VECTOR_THREADS]
            sync_n.anchors = [raw_n, base]
            for v in vecs:
                v.anchors = [raw_n, base, sync_n]
            groups.append((raw_n, sync_n, vecs))
            runners += [raw_n, sync_n] + vecs
        serial, threaded = physics_threads(args.clip, steps, reference)
        threaded.anchors = [serial]
        runners += [serial, threaded]
    print(f"clip {args.clip} ({reference.num_frames} frames), {len(runners)} configurations, {args.repeats} repeats "
          f"of ≥ {steps} env steps each, interleaved; load average before: {load0:.2f}")
    for r in runners:  # warm-up (first-call checks, caches)
        r.run(max(2, r.calls // 10))
    # Round-robin repeats, every ratio from paired samples (Runner.anchors), then medianed.
    for _ in range(args.repeats):
        for r in runners:
            r.measure()

    def ratio(a: Runner, b: Runner, cpu: bool = False) -> float:
        """Median over rounds of time(a) / time(b), from the samples paired with the later-measured one."""
        k = 1 if cpu else 0
        if b.name in a.paired:
            xs, ys = (a.cpu, a.paired[b.name][k]) if cpu else (a.times, a.paired[b.name][k])
        else:  # a is b's anchor
            xs, ys = b.paired[a.name][k], (b.cpu if cpu else b.times)
        return statistics.median(x / y for x, y in zip(xs, ys))

    def row(name: str, r: Runner, over: Runner, speedups: str = "") -> None:
        t = statistics.median(r.times)
        cpu = "—" if r.threaded else f"{ratio(r, over, cpu=True):.2f}"
        print(f"| {name:<56} | {t * 1e3:8.3f} | {1.0 / t:8.0f} | {ratio(r, over):8.2f} | {cpu:>8} | {speedups:>17} |")

    head = (f"| {'configuration':<56} | {'ms/step':>8} | {'steps/s':>8} | {'× raw':>8} | {'× raw CPU':>8} "
            f"| {'speed-up':>17} |")
    rule = f"|{'-' * 58}|{'-' * 9}:|{'-' * 9}:|{'-' * 9}:|{'-' * 10}:|{'-' * 18}:|"
    print("\nSingle env (ms per env step, wall clock; × raw = over raw physics of the same states, wall clock / "
          "process CPU time):\n")
    print(head)
    print(rule)
    print(f"| {raw.name:<56} | {statistics.median(raw.times) * 1e3:8.3f} | {1.0 / statistics.median(raw.times):8.0f} | "
          f"{1.0:8.2f} | {1.0:8.2f} | {'':>17} |")
    for r in runners[1 : 2 + len(single)]:
        row(r.name, r, raw)
    if groups:
        print("\nVector env, RFCHumanoid-Implicit-v0 native (per env step; × raw = over raw physics of the same N "
              "humanoids' states; speed-up in env steps/s over the single env / over N single envs in a loop):\n")
        print(head)
        print(rule)
        for raw_n, sync_n, vecs in groups:
            print(f"| {raw_n.name:<56} | {statistics.median(raw_n.times) * 1e3:8.3f} | "
                  f"{1.0 / statistics.median(raw_n.times):8.0f} | {1.0:8.2f} | {1.0:8.2f} | {'':>17} |")
            row(sync_n.name, sync_n, raw_n, f"{ratio(base, sync_n):.2f}× / 1.00×")
            for v in vecs:
                row(v.name, v, raw_n, f"{ratio(base, v):.2f}× / {ratio(sync_n, v):.2f}×")
        serial, threaded = runners[-2], runners[-1]
        print(f"\nPhysics threads (raw physics of 8 humanoids per call): serial {statistics.median(serial.times) * 1e3:.3f} "
              f"ms/step, 2 threads {statistics.median(threaded.times) * 1e3:.3f} ms/step: {ratio(serial, threaded):.2f}× "
              "(the most 2 threads can give on this machine now)")
    for r in runners:
        if r.close is not None:
            r.close()
    if args.breakdown:
        print_breakdown(args.clip, 10 * steps, reference)
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
