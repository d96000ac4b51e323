"""Extended motion synthesis benchmark (outside CI): CVAE quality, then a short PPO run of the
humanoid tracking CVAE-proposed motion (:class:`rfc_gym.wrappers.KinematicPolicyTargets`).

Parts (``--parts``, default all):

* ``quality``: (a) held-out reconstruction error of the CVAE against the zero-velocity and
  constant-velocity baselines and (b) diversity (mean pairwise normalised RMS distance between
  ``--samples`` continuations of the same past), by running ``benchmarks/cvae_quality.py
  --model`` (evaluate with the ``--heldout-fraction`` the CVAE was trained with, so the windows
  are really unseen);
* ``synthesis``: (c) survival time (seconds until the humanoid falls, capped at the horizon) of
  deterministic policies on ``RFCHumanoidSynthesis-Implicit``: zero action, the untrained PPO
  policy, then the policy after ``--timesteps`` of PPO (RFCPolicy, the PPO hyper-parameters of
  the ``RFCHumanoid-Implicit-v0`` entry of ``zoo_configs/ppo.yml``, sizes overridden by
  ``--n-envs / --n-steps / --batch-size``), compared with the start clip's length.

Example (what BENCHMARKS.md reports)::

    rfc-gym cvae train --clips cartwheel jump_kick --epochs 20 --windows-per-epoch 2000 \\
        --heldout-fraction 0.2 --out runs/cvae20
    python benchmarks/synthesis.py --model runs/cvae20 --clips cartwheel jump_kick \\
        --heldout-fraction 0.2 --clip cartwheel --timesteps 100000
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
import torch

#: Environment steps per second (the reference rate).
FPS = 30.0


def run_quality(args: argparse.Namespace) -> None:
    path = Path(__file__).with_name("cvae_quality.py")
    spec = importlib.util.spec_from_file_location("cvae_quality", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main([
        "--model", str(args.model), "--clips", *args.clips, "--heldout-fraction", str(args.heldout_fraction),
        "--samples", str(args.samples), "--seed", str(args.seed),
    ])


def _make_venv(args: argparse.Namespace, n_envs: int, seed: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from rfc_gym.wrappers.kinematic_targets import make_synthesis_env
    from rfc_gym.wrappers.residual_regularizer import ResidualRegularizer

    def thunk():
        return ResidualRegularizer(make_synthesis_env(args.model, residual="implicit", clip=args.clip, horizon=args.horizon))

    venv = VecMonitor(DummyVecEnv([thunk for _ in range(n_envs)]))
    venv.seed(seed)
    return venv


def survival(act, args: argparse.Namespace, normalize=None) -> np.ndarray:
    """Episode lengths (s) of ``act(obs) -> action`` over ``--eval-episodes`` episodes (seeds
    1000, 1001, ...; start frames drawn by the env), capped at the horizon."""
    from rfc_gym.wrappers.kinematic_targets import make_synthesis_env

    env = make_synthesis_env(args.model, residual="implicit", clip=args.clip, horizon=args.horizon)
    out = []
    for ep in range(args.eval_episodes):
        obs, _ = env.reset(seed=1000 + ep)
        steps, done = 0, False
        while not done:
            o = normalize.normalize_obs(obs[None])[0] if normalize is not None else obs
            obs, _, term, trunc, _ = env.step(act(o))
            steps += 1
            done = term or trunc
        out.append(steps / FPS)
    return np.array(out)


def clip_survival(args: argparse.Namespace) -> np.ndarray:
    """Context: zero-action episode lengths (s) on the plain mocap env of ``--clip`` (episodes
    end at a fall or at the clip's end), same seeds as :func:`survival`."""
    import gymnasium as gym

    import rfc_gym  # noqa: F401 - registers the ids

    env = gym.make("RFCHumanoid-Implicit-v0", clip=args.clip, reward="local")
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    out = []
    for ep in range(args.eval_episodes):
        env.reset(seed=1000 + ep)
        steps, done = 0, False
        while not done:
            _, _, term, trunc, _ = env.step(zero)
            steps += 1
            done = term or trunc
        out.append(steps / FPS)
    return np.array(out)


def _summary(name: str, s: np.ndarray, horizon_s: float) -> str:
    return (f"{name:<26}{s.mean():>8.2f}{np.median(s):>8.2f}{s.min():>7.2f}{s.max():>7.2f}"
            f"{(s >= horizon_s - 1e-9).mean():>10.0%}")


def run_synthesis(args: argparse.Namespace) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from rfc_gym.mocap.reference import load_reference
    from rfc_gym.sb3.recipe import load_hyperparams

    clip = load_reference(args.clip)
    horizon_s = args.horizon / FPS
    hp = load_hyperparams(
        "RFCHumanoid-Implicit-v0", args.config,
        {"n_envs": args.n_envs, "n_steps": args.n_steps, "batch_size": args.batch_size, "n_timesteps": max(1, args.timesteps)},
    )
    venv = _make_venv(args, hp.n_envs, args.seed)
    venv = VecNormalize(venv, **(hp.normalize_kwargs or {"norm_obs": True, "norm_reward": False}))
    model = PPO(hp.policy, venv, seed=args.seed, device="cpu", verbose=0, **hp.ppo_kwargs)
    zero = np.zeros(venv.action_space.shape, dtype=np.float32)
    rows = [("zero action", survival(lambda o: zero, args))]

    def policy(o):
        return model.predict(o, deterministic=True)[0]

    rows.append(("PPO, untrained", survival(policy, args, venv)))
    t0 = time.perf_counter()
    if args.timesteps > 0:  # --timesteps 0: only the baselines
        model.learn(total_timesteps=hp.n_timesteps)
        venv.training = False
        rows.append((f"PPO, {model.num_timesteps} samples", survival(policy, args, venv)))
    train_s = max(time.perf_counter() - t0, 1e-9)
    ep_len = [e["l"] / FPS for e in (model.ep_info_buffer or [])] or [float("nan")]
    print(f"\nclip {clip.clip_name}: {clip.num_frames} frames = {clip.duration:.2f} s; horizon {args.horizon} steps = "
          f"{horizon_s:.0f} s; {args.eval_episodes} eval episodes (deterministic policy)")
    print(f"PPO: {model.num_timesteps} samples in {train_s:.0f} s ({model.num_timesteps / train_s:.0f} samples/s), "
          f"n_envs {hp.n_envs}, n_steps {hp.ppo_kwargs['n_steps']}, batch {hp.ppo_kwargs['batch_size']}, "
          f"torch threads {torch.get_num_threads()}; last training episodes: mean length {np.mean(ep_len):.2f} s")
    print(f"{'policy':<26}{'mean s':>8}{'median':>8}{'min':>7}{'max':>7}{'reach 30s':>10}")
    for name, s in rows:
        print(_summary(name, s, horizon_s))
    print(_summary("zero action, mocap env", clip_survival(args), horizon_s) + "  (ends at fall or clip end)")
    print(f"{'(clip length)':<26}{clip.duration:>8.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="CVAE: output dir of 'rfc-gym cvae train' or its cvae.pt")
    ap.add_argument("--parts", nargs="+", choices=("quality", "synthesis"), default=["quality", "synthesis"])
    ap.add_argument("--clips", nargs="+", default=["cartwheel", "jump_kick"], help="quality: clips the CVAE was trained on")
    ap.add_argument("--heldout-fraction", type=float, default=0.2, help="quality: as used in training")
    ap.add_argument("--samples", type=int, default=10, help="quality: samples per past for diversity")
    ap.add_argument("--clip", default="cartwheel", help="synthesis: start clip")
    ap.add_argument("--horizon", type=int, default=900, help="synthesis: episode length, steps")
    ap.add_argument("--timesteps", type=int, default=100_000)
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--n-steps", type=int, default=1250)
    ap.add_argument("--batch-size", type=int, default=2000)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    ap.add_argument("--config", default=None, help="PPO YAML (default zoo_configs/ppo.yml)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if "quality" in args.parts:
        run_quality(args)
    if "synthesis" in args.parts:
        run_synthesis(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
