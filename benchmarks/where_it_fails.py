"""Where along its clip a policy leaves the reference: one deterministic episode from frame 0.

    python benchmarks/where_it_fails.py RUN_OR_MODEL [--every 8]

Every ``--every`` frames: the body farthest from its reference position and how far (m), the
root's horizontal offset and height offset from the reference root (m), and the heading error
(the root's yaw against the reference root's, degrees). Then the episode's root-relative MPJPE
as ``rfc-gym eval`` reports it (world orientation, the measure the original's numbers use) and
with each frame's heading error turned away first, and the first frame any body is more than
the success threshold (0.5 m) off. A policy whose error is mostly heading turns about the vertical
axis (which a heading-frame reward does not see); one whose root is far off in x-y has left the
world path (which success counts). The heading is the yaw of the root's x axis, which a flip
turns through the vertical: read the heading columns on clips that stay upright (the ballet).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import rfc_gym  # noqa: F401 - registers the ids
from rfc_gym.math3d import heading_yaw, quat_rotate, yaw_quat
from rfc_gym.metrics import SUCCESS_THRESHOLD_M, root_relative_mpjpe
from rfc_gym.sb3.evaluate import rollout_episode
from rfc_gym.sb3.loading import load_policy


def heading_error_deg(sim_root_quat: np.ndarray, ref_root_quat: np.ndarray) -> np.ndarray:
    """(T,) yaw of the simulated root minus the reference root's (both (T, 4), MuJoCo's w, x, y, z),
    wrapped to (−180, 180] degrees."""
    d = heading_yaw(sim_root_quat) - heading_yaw(ref_root_quat)
    return np.degrees(np.angle(np.exp(1j * d)))


def heading_aligned(sim_pos: np.ndarray, yaw_error_deg: np.ndarray) -> np.ndarray:
    """Body positions (T, nb, 3) world m, turned about each frame's root (body 0) by −(heading
    error) about world +z."""
    root = sim_pos[:, :1]
    return root + quat_rotate(yaw_quat(-np.radians(yaw_error_deg))[:, None, :], sim_pos - root)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policy", help="an rfc-gym train run, a shipped model folder or name, a model .zip")
    parser.add_argument("--every", type=int, default=8, help="print every N frames (default 8)")
    args = parser.parse_args(argv)

    from rfc_gym.models import resolve

    policy = load_policy(resolve(args.policy))
    env = gym.make(policy.env_id, **{**policy.env_kwargs, "clip": policy.clip})
    record = rollout_episode(env, policy.act, start_frame=0)
    names = [env.unwrapped.sim.model.body(i + 1).name for i in range(record.sim_pos.shape[1])]
    env.close()

    error = np.linalg.norm(record.sim_pos - record.ref_pos, axis=-1)  # (T, nb) m
    offset = record.sim_pos[:, 0] - record.ref_pos[:, 0]
    yaw = heading_error_deg(record.sim_quat[:, 0], record.ref_quat[:, 0])
    print(f"{policy.source}: {policy.clip}, {len(error)} frames of {record.clip_frames}, "
          f"{'completes' if record.completed else 'falls'}")
    print("frame  worst body     error m  root x-y m  root dz m  heading error deg")
    for t in range(0, len(error), max(1, args.every)):
        j = int(error[t].argmax())
        print(f"{int(record.ref_index[t]):5d}  {names[j]:12s}  {error[t, j]:7.2f}  {np.linalg.norm(offset[t, :2]):10.2f}"
              f"  {offset[t, 2]:+9.2f}  {yaw[t]:+17.0f}")
    over = np.flatnonzero(error.max(axis=1) > SUCCESS_THRESHOLD_M)
    print(f"root-relative MPJPE: {root_relative_mpjpe(record.sim_pos, record.ref_pos):.1f} mm (world orientation), "
          f"{root_relative_mpjpe(heading_aligned(record.sim_pos, yaw), record.ref_pos):.1f} mm (heading error removed)")
    print(f"|heading error|: median {np.median(np.abs(yaw)):.0f} deg, max {np.abs(yaw).max():.0f} deg")
    print("every body within 0.5 m throughout" if over.size == 0 else
          f"first frame with a body over 0.5 m: {int(record.ref_index[over[0]])} ({names[int(error[over[0]].argmax())]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
