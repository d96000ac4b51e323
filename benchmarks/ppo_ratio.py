"""Where PPO's probability ratio moves: one PPO iteration from a run's checkpoint, its per-sample
log-ratio split by action-dimension group.

    python benchmarks/ppo_ratio.py RUN [--seed 123] [--actor-lr 2.5e-5]

For RFCPolicy's diagonal Gaussian with a fixed std σ, the log-ratio of a sample a after an update
that moves the mean μ → μ' is a sum over action dimensions,

    log r = Σ_d [(a_d − μ_d)² − (a_d − μ'_d)²] / (2 σ_d²),

so each group of dimensions (joints; Implicit: root force, root torque; Explicit: contact points,
forces, torques) has its own share. The script loads RUN's model and observation statistics,
collects one rollout of the YAML's size (50 000 samples) with the run's env, runs SB3's PPO update
on it (10 epochs), and prints, for the whole action and for each group: the std over samples of
its log-ratio, the fraction of samples whose ratio it alone moves by more than the clip range
(0.2), and the mean per-dimension step |μ' − μ| / σ. ``--actor-lr`` runs the update with another
actor learning rate (the critic's stays at the run's). Nothing is saved; the run is not changed.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch as th


def groups_of(mode: str, num_joints: int, action_dim: int) -> dict[str, np.ndarray]:
    """Index arrays of the action's dimension groups (the env's layout, rfc_gym.envs.residual)."""
    groups = {"joints": np.arange(num_joints)}
    rest = np.arange(num_joints, action_dim)
    if mode == "implicit":
        groups |= {"root force": rest[:3], "root torque": rest[3:6]}
    elif mode == "explicit":
        k = (rest - num_joints) % 9  # per body: contact point 3, force 3, torque 3
        groups |= {"contact points": rest[k < 3], "forces": rest[(k >= 3) & (k < 6)], "torques": rest[k >= 6]}
    return groups


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="an rfc-gym train run folder")
    parser.add_argument("--seed", type=int, default=123, help="seed of the rollout's envs")
    parser.add_argument("--actor-lr", type=float, default=None, help="actor learning rate of the update "
                        "(default: the run's; the critic keeps its own)")
    args = parser.parse_args(argv)

    from stable_baselines3 import PPO

    from rfc_gym.sb3.checkpoint import read_checkpoint
    from rfc_gym.sb3.recipe import load_hyperparams
    from rfc_gym.sb3.train_env import make_train_env, wrap_train_env
    from rfc_gym.sb3.vec_regularizer import residual_layout

    ckpt = read_checkpoint(args.run)
    m = ckpt.manifest
    hp = load_hyperparams(m["env_id"])
    base = make_train_env(m["env_id"], hp.n_envs, args.seed, m["env_kwargs"])
    venv = wrap_train_env(base, hp, ckpt.vec_normalize_path)
    model = PPO.load(ckpt.model_path, env=venv, device="cpu", verbose=0)
    if args.actor_lr is not None:
        # RFCPolicy's critic group runs at its lr scale x the schedule's lr: keep the critic's lr.
        from rfc_gym.sb3.policy import CRITIC_GROUP, LR_SCALE_KEY

        for group in model.policy.optimizer.param_groups:
            if group.get("name") == CRITIC_GROUP:
                group[LR_SCALE_KEY] *= model.lr_schedule(1.0) / args.actor_lr
        model.learning_rate = args.actor_lr
        model._setup_lr_schedule()
    before = copy.deepcopy(model.policy)
    model.learn(total_timesteps=1, reset_num_timesteps=False)  # one rollout + one PPO update

    buf = model.rollout_buffer
    obs = th.as_tensor(buf.observations.reshape(-1, *model.observation_space.shape))
    act = buf.actions.reshape(len(obs), -1)
    with th.no_grad():
        mu0 = before.get_distribution(obs).distribution.mean.numpy()
        mu1 = model.policy.get_distribution(obs).distribution.mean.numpy()
    std = np.exp(model.policy.log_std.detach().numpy())
    terms = ((act - mu0) ** 2 - (act - mu1) ** 2) / (2 * std**2)
    mode, num_joints, _ = residual_layout(venv)
    clip = float(model.clip_range(1.0))

    print(f"{m['env_id']} on {m['clip']}, {args.run} at {m['num_timesteps']} samples: one PPO iteration "
          f"({len(obs)} samples, clip range {clip}, actor lr {model.lr_schedule(1.0):g})")
    print("| dimensions | count | std of log-ratio | samples with \\|r − 1\\| > clip | mean \\|Δμ\\| / σ per dimension |")
    print("|---|---:|---:|---:|---:|")
    rows = {"all": np.arange(act.shape[1]), **groups_of(mode, num_joints, act.shape[1])}
    for name, ix in rows.items():
        log_r = terms[:, ix].sum(axis=1)
        step = np.abs(mu1[:, ix] - mu0[:, ix]) / std[ix]
        print(f"| {name} | {len(ix)} | {log_r.std():.3f} | {(np.abs(np.exp(log_r) - 1) > clip).mean():.3f} | {step.mean():.4f} |")
    venv.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
