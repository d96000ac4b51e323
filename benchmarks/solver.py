"""Constraint solver: time per policy step and agreement of MuJoCo's PGS, Newton and CG.

Why this exists: ``HumanoidConfig.solver`` defaults to PGS instead of MuJoCo's default Newton.
All three solve the same convex soft-contact problem, so the choice should change the physics
only at the solvers' tolerance, and it is made for speed. This benchmark shows both halves.

States: two sets of MuJoCo integration states (``mj_getState(..., mjSTATE_INTEGRATION)``,
which include the solver's warm start), each replayed from the same state by every solver:

* ``training``: RFCHumanoid-Implicit-v0 on the clip with random-frame starts and Gaussian actions
  of std 0.1 (what an early PPO rollout sees: few contacts, mostly the feet);
* ``lying``: the same humanoid left to fall and lie on the floor with its PD targets held
  (6–10 contacts: the contact-heavy end).

For each set and solver: the median over ``--repeats`` rounds of the mean time of one policy
step (``mj_step`` × frame_skip in one call) over all states; the median over rounds of the ratio
to Newton (within a round every state is stepped by every solver in turn, so a load burst of the
shared machine hits all of them); and the largest and median |Δqpos| (m or rad) after one policy
step from the same state against Newton.

    RFC_GYM_DATA_DIR=/work/shared/cmu_mocap python benchmarks/solver.py --clip cartwheel [--options]

``--options`` adds rows for the default PGS model with one more MuJoCo option changed
(midphase off, dense constraint Jacobians, the explicit Euler integrator instead of
implicitfast), with their time relative to PGS ("x PGS").
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np

import rfc_gym  # noqa: F401  (registers the env ids)
from rfc_gym.mocap.humanoid import SOLVERS
from rfc_gym.sb3.policy import PAPER_ACTION_STD

STATE = mujoco.mjtState.mjSTATE_INTEGRATION
ENV_ID = "RFCHumanoid-Implicit-v0"


def _state(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    s = np.empty(mujoco.mj_stateSize(m, STATE))
    mujoco.mj_getState(m, d, s, STATE)
    return s


def training_states(clip: str, count: int, seed: int) -> tuple[mujoco.MjModel, list[np.ndarray]]:
    env = gym.make(ENV_ID, clip=clip).unwrapped
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    states = []
    while len(states) < count:
        _, _, term, trunc, _ = env.step(rng.normal(0.0, PAPER_ACTION_STD, env.action_space.shape))
        states.append(_state(env.sim.model, env.sim.data))
        if term or trunc:
            env.reset()
    return env.sim.model, states


def lying_states(clip: str, count: int, seed: int) -> list[np.ndarray]:
    env = gym.make(ENV_ID, clip=clip).unwrapped
    env.reset(seed=seed)
    m, d = env.sim.model, env.sim.data
    for _ in range(60):  # 2 s: it falls and comes to rest
        mujoco.mj_step(m, d, env.sim.options.frame_skip)
    states = []
    for _ in range(count):
        mujoco.mj_step(m, d, env.sim.options.frame_skip)
        states.append(_state(m, d))
    return states


def replay_interleaved(models: dict[str, mujoco.MjModel], states: list[np.ndarray], frame_skip: int) -> dict[str, float]:
    """Mean seconds per policy step of each model over ``states``. Every state is stepped by
    every model in turn (the order rotating from state to state) before the next state, so that
    the shared machine's load changes hit all solvers alike."""
    names = list(models)
    datas = {n: mujoco.MjData(models[n]) for n in names}
    total = dict.fromkeys(names, 0.0)
    for k, s in enumerate(states):
        for j in range(len(names)):
            n = names[(k + j) % len(names)]
            m, d = models[n], datas[n]
            mujoco.mj_setState(m, d, s, STATE)
            t0 = time.perf_counter()
            mujoco.mj_step(m, d, frame_skip)
            total[n] += time.perf_counter() - t0
    return {n: t / len(states) for n, t in total.items()}


def end_states(m: mujoco.MjModel, states: list[np.ndarray], frame_skip: int) -> np.ndarray:
    d = mujoco.MjData(m)
    out = []
    for s in states:
        mujoco.mj_setState(m, d, s, STATE)
        mujoco.mj_step(m, d, frame_skip)
        out.append(d.qpos.copy())
    return np.array(out)


#: ``--options``: the default PGS model with one more MuJoCo option changed, to see which of them
#: could make the physics cheaper and whether they change it (name → function editing ``opt``).
OPTION_VARIANTS = {
    "pgs+nomidphase": lambda opt: setattr(opt, "disableflags", opt.disableflags | mujoco.mjtDisableBit.mjDSBL_MIDPHASE),
    "pgs+dense": lambda opt: setattr(opt, "jacobian", mujoco.mjtJacobian.mjJAC_DENSE),
    "pgs+euler": lambda opt: setattr(opt, "integrator", mujoco.mjtIntegrator.mjINT_EULER),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clip", default="cartwheel")
    parser.add_argument("--states", type=int, default=400, help="states per set")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--options", action="store_true",
                        help=f"also time the PGS model with other MuJoCo options: {', '.join(OPTION_VARIANTS)}")
    args = parser.parse_args()

    base, train = training_states(args.clip, args.states, args.seed)
    sets = {"training": train, "lying": lying_states(args.clip, args.states, args.seed)}
    frame_skip = gym.make(ENV_ID, clip=args.clip).unwrapped.sim.options.frame_skip
    models = {}
    for name, solver in SOLVERS.items():
        m = copy.deepcopy(base)
        m.opt.solver = solver
        models[name] = m
    if args.options:
        for name, edit in OPTION_VARIANTS.items():
            m = copy.deepcopy(models["pgs"])
            edit(m.opt)
            models[name] = m
    print(f"{ENV_ID} / {args.clip}: {args.states} states per set, {args.repeats} rounds, "
          f"frame_skip {frame_skip}; load before {os.getloadavg()[0]:.2f}")
    print(f"{'states':9s} {'solver':15s} {'ms/step':>8s} {'x Newton':>9s} {'x PGS':>6s} {'max |dqpos|':>12s} {'median |dqpos|':>15s}")
    for set_name, states in sets.items():
        times: dict[str, list[float]] = {n: [] for n in models}
        for _ in range(args.repeats):
            for n, t in replay_interleaved(models, states, frame_skip).items():
                times[n].append(t)
        ref = end_states(models["newton"], states, frame_skip)
        for n, m in models.items():
            dev = np.abs(end_states(m, states, frame_skip) - ref).max(axis=1)
            ratio = statistics.median(t / b for t, b in zip(times[n], times["newton"]))
            ratio_pgs = statistics.median(t / b for t, b in zip(times[n], times["pgs"]))
            print(f"{set_name:9s} {n:15s} {statistics.median(times[n]) * 1e3:8.3f} {ratio:9.3f} {ratio_pgs:6.3f} "
                  f"{dev.max():12.2e} {np.median(dev):15.2e}")
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
