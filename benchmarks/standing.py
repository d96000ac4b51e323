"""Can the humanoid hold the frames where the performer stood still?

For every clip: the frames whose whole-body COM moves slower than 0.1 m/s with a foot in support
(``rfc_gym.mocap.supports``), up to four spread over the clip; each is held for 10 s (300 policy
steps) with PD targets = that pose, zero velocity and zero residual. Printed: the frame, its COM
speed (m/s), the largest |Δ root height| (m) and the first step at which it exceeded 5 cm (a
fall), or "stands".

    RFC_GYM_DATA_DIR=/work/shared/cmu_mocap python benchmarks/standing.py [CLIP ...]
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np

import rfc_gym  # noqa: F401  (registers the env ids)
from rfc_gym.mocap.clips import CLIPS
from rfc_gym.mocap.supports import STILL_SPEED, detect_supports

STEPS = 300


def hold(env, frame: int) -> tuple[float, int | None]:
    """(largest |Δ root z| m, first step beyond 5 cm or None) holding reference frame ``frame``."""
    q0 = env.reference.qpos[frame].copy()
    env.reset(seed=0)
    env.sim.set_state(q0, np.zeros(env.model.nv))
    zero = np.zeros(env.action_space.shape)
    worst, fell = 0.0, None
    for step in range(STEPS):
        env.sim.apply_action(zero, q0[7:])
        env.sim.simulate()
        dz = abs(float(env.data.qpos[2]) - float(q0[2]))
        worst = max(worst, dz)
        if dz > 0.05 and fell is None:
            fell = step
    return worst, fell


def main(clips: list[str]) -> None:
    print("| clip | still frames with a foot down | held (frame: COM m/s → max Δz m, fell at step) |")
    print("|---|---:|---|")
    for clip in clips:
        env = gym.make("RFCHumanoid-Implicit-v0", clip=clip, target_mode="reference").unwrapped
        ref = env.reference
        sup = detect_supports(env.model, ref.qpos, ref.fps)
        still = [t for t in np.flatnonzero(sup["com_speed"] < STILL_SPEED)
                 if sup["flags"]["lfoot"][t] or sup["flags"]["rfoot"][t]]
        cells = []
        for t in still[:: max(1, len(still) // 4)][:4]:
            worst, fell = hold(env, int(t))
            cells.append(f"{t}: {sup['com_speed'][t]:.2f} → {worst:.3f}, " + ("stands" if fell is None else f"fell at {fell}"))
        print(f"| {clip} | {len(still)} | {'; '.join(cells) or '-'} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["cartwheel", "90_05", *[c for c in CLIPS if c != "cartwheel"]])
