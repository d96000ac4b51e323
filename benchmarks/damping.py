"""kd = 0.2 kp (the paper) or 0.1 kp (the original code)? Measured on what the body can do.

For each kd ratio: (1) the still frames of ``benchmarks/standing.py`` held for 10 s with its
``hold`` (PD targets = the pose, zero velocity, zero residual): frames that stand and the
largest |Δ root height|;
(2) the cartwheel from frame 0 with the joints on the reference and a root PD wrench in the
implicit residual (the controller of ``tests/mocap/test_feasible_clips.py``): steps completed and mean
|Δ joint angle| to the reference (rad) — how well the PD servos track the clip when the root is
carried; (3) zero action from frame 0 on the cartwheel: steps until the fall.

    RFC_GYM_DATA_DIR=/work/shared/cmu_mocap python benchmarks/damping.py
"""

from __future__ import annotations

import dataclasses
import math
import sys

import gymnasium as gym
import mujoco
import numpy as np

import rfc_gym  # noqa: F401  (registers the envs)
from rfc_gym.config import DEFAULT_HUMANOID
from rfc_gym.mocap.supports import STILL_SPEED, detect_supports
from standing import hold  # benchmarks/standing.py: hold a frame for 10 s, (max |Δz| m, fell at step)

G = 9.81


def steer(env, kp=2000.0, kd=200.0, kp_rot=300.0, kd_rot=40.0) -> tuple[int, float]:
    """Root PD wrench + zero joint action from frame 0: (steps, mean |joint angle − reference| rad)."""
    ref, d = env.reference, env.data
    mg = float(mujoco.mj_getTotalmass(env.model)) * G
    env.reset(seed=0, options={"start_frame": 0})
    steps, errs = 0, []
    while True:
        t = env.ref_index + 1
        force = kp * (ref.qpos[t, :3] - d.qpos[:3]) + kd * (ref.qvel[t, :3] - d.qvel[:3]) + np.array([0.0, 0.0, mg])
        err = np.zeros(3)
        mujoco.mju_subQuat(err, ref.qpos[t, 3:7], d.qpos[3:7].copy())
        rot = d.xmat[1].reshape(3, 3)
        torque = rot @ (kp_rot * err + kd_rot * (ref.qvel[t, 3:6] - d.qvel[3:6]))
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        to_heading = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        residual = np.concatenate([to_heading @ force, to_heading @ torque]) / env.residual_scale
        bound = env.action_space.high[env.num_joint_actions :]
        action = np.zeros(env.action_space.shape)
        action[env.num_joint_actions :] = np.clip(residual, -bound, bound)
        _, _, terminated, truncated, _ = env.step(action)
        steps += 1
        errs.append(float(np.abs(d.qpos[7:] - ref.qpos[env.ref_index, 7:]).mean()))
        if terminated or truncated:
            return steps, float(np.mean(errs))


def zero_action(env) -> int:
    env.reset(seed=0, options={"start_frame": 0})
    zero = np.zeros(env.action_space.shape)
    for step in range(1, env.reference.num_frames):
        _, _, terminated, truncated, _ = env.step(zero)
        if terminated or truncated:
            return step
    return env.reference.num_frames - 1


def main(clips: list[str]) -> None:
    print("| kd / kp | still frames standing (of held) | worst Δz of those standing (m) | cartwheel root-steered: steps, joint error (rad) | cartwheel zero action: steps |")
    print("|---:|---:|---:|---|---:|")
    for ratio in (0.2, 0.1):
        config = dataclasses.replace(DEFAULT_HUMANOID, kd_ratio=ratio)
        held = stands = 0
        worst = 0.0
        for clip in clips:
            env = gym.make("RFCHumanoid-Implicit-v0", clip=clip, config=config).unwrapped
            ref = env.reference
            sup = detect_supports(env.model, ref.qpos, ref.fps)
            still = [t for t in np.flatnonzero(sup["com_speed"] < STILL_SPEED) if sup["flags"]["lfoot"][t] or sup["flags"]["rfoot"][t]]
            for t in still[:: max(1, len(still) // 4)][:4]:
                dz, _ = hold(env, int(t))
                held += 1
                if dz <= 0.05:
                    stands += 1
                    worst = max(worst, dz)
        env = gym.make("RFCHumanoid-Implicit-v0", clip="cartwheel", config=config).unwrapped
        steps, err = steer(env)
        n = env.reference.num_frames - 1
        print(f"| {ratio} | {stands}/{held} | {worst:.3f} | {steps}/{n}, {err:.3f} | {zero_action(env)}/{n} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["cartwheel", "90_05", "backflip", "jump_kick", "side_flip", "handspring", "ballet2", "ballet3"])
