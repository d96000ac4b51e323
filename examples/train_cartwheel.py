"""Train RFC-Implicit to imitate the CMU cartwheel (90_02) with PPO, top to bottom in one file.

This is the recipe ``rfc-gym train --env RFCHumanoid-Implicit-v0 --clip cartwheel`` trains (the
YAML entry's PPO, its evaluation every iteration and the residual budget acting on it), minus the
periodic checkpoints, milestones and resume, written out so every piece is visible:

    python examples/train_cartwheel.py                 # small budget (~minutes on a laptop)
    python examples/train_cartwheel.py --paper         # the paper's 1e8 samples (days)
    rfc-gym eval runs/example_cartwheel                # the run it writes, like any rfc-gym run

It writes an ``rfc-gym train`` run folder with :func:`rfc_gym.sb3.checkpoint.save_checkpoint`:
``model.zip`` and ``vecnormalize.pkl`` (SB3's usual pair), the numbered checkpoint they copy,
and ``checkpoint.json`` naming them with their hashes. Only public API is used.

The hyper-parameters are read from zoo_configs/ppo.yml (the RL Zoo file, the project's single
source of them) and used by name below; only the budget and sizes change with the flags.
Needs the CMU files: set RFC_GYM_DATA_DIR (see ``rfc-gym data list``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml
from rich.console import Console
from rich.table import Table
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from rfc_gym.sb3.callbacks import IterationTimer, RFCTensorboardCallback, TorchThreadsPerPhase
from rfc_gym.sb3.checkpoint import save_checkpoint
from rfc_gym.sb3.eval_callback import ImitationEvalCallback
from rfc_gym.sb3.evaluate import evaluate
from rfc_gym.sb3.policy import RFCPolicy
from rfc_gym.sb3.recipe import find_config, parse_expression
from rfc_gym.sb3.train_env import make_train_env
from rfc_gym.sb3.vec_regularizer import VecResidualRegularizer

ENV_ID = "RFCHumanoid-Implicit-v0"
CLIP = "cartwheel"
# Small default budget: 20 iterations of 50 envs × 100 steps = 100 000 samples, in mini-batches of
# 200 (25 per epoch, as the paper's 50 000 / 2048 ≈ 24).
SMALL = {"timesteps": 100_000, "n_envs": 50, "n_steps": 100, "batch_size": 200}

# ---------------------------------------------------------------- arguments
parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--paper", action="store_true", help="the paper's budget: 2000 iterations × 50 000 samples")
parser.add_argument("--timesteps", type=int, default=None, help="override the total samples")
parser.add_argument("--n-envs", type=int, default=None, help="override the number of humanoids per iteration")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--out", type=Path, default=Path("runs/example_cartwheel"))
parser.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads in the rollout (1: more contend with the physics threads); "
                    "the update uses every core")
args = parser.parse_args()

# ---------------------------------------------------------------- hyper-parameters (from the YAML)
hp = yaml.safe_load(find_config().read_text())[ENV_ID]
n_envs = args.n_envs or (hp["n_envs"] if args.paper else SMALL["n_envs"])
n_steps = hp["n_steps"] if args.paper else SMALL["n_steps"]
timesteps = args.timesteps or (int(float(hp["n_timesteps"])) if args.paper else SMALL["timesteps"])
batch_size = min(hp["batch_size"] if args.paper else SMALL["batch_size"], n_envs * n_steps)
set_random_seed(args.seed)

# ---------------------------------------------------------------- environment stack
# The registered defaults are the recipe's settings (the residual's x1000 unit in a +-1 Box,
# kd = 0.1 kp, feedforward PD targets): only the clip is given.
env_kwargs = {"clip": CLIP}
env = make_train_env(ENV_ID, n_envs=n_envs, seed=args.seed, env_kwargs=env_kwargs)  # fast vector env
env = VecResidualRegularizer(env)  # reward += w_reg · exp(−k_r ‖η_r‖²)   (RFC-Implicit)
env = VecMonitor(env)  # episode return / length for the logs
env = VecNormalize(env, norm_obs=True, norm_reward=False, gamma=hp["gamma"])  # running obs statistics

# ---------------------------------------------------------------- PPO with the paper's policy
model = PPO(
    RFCPolicy,  # separate (512, 256) ReLU actor / critic, fixed std 0.1
    env,
    learning_rate=hp["learning_rate"],  # actor lr 5e-5
    policy_kwargs=parse_expression(hp["policy_kwargs"], "policy_kwargs"),  # critic lr 6 × 5e-5; actor grad clip 40
    n_steps=n_steps,
    batch_size=batch_size,
    n_epochs=hp["n_epochs"],
    gamma=hp["gamma"],
    gae_lambda=hp["gae_lambda"],
    clip_range=hp["clip_range"],
    max_grad_norm=hp["max_grad_norm"],  # SB3's joint clip off: RFCPolicy clips the actor's norm at 40
    ent_coef=hp["ent_coef"],
    seed=args.seed,
    device="cpu",
    tensorboard_log=str(args.out / "tensorboard"),
    verbose=1,
)
print(f"{ENV_ID} on {CLIP}: {timesteps} samples, {n_envs} envs × {n_steps} steps per iteration")

# ---------------------------------------------------------------- train
timer = IterationTimer()
# torch: --threads threads while the envs step (more would fight the physics threads for the
# cores), every core during the update (the envs are idle then).
threads = TorchThreadsPerPhase(rollout_threads=args.threads)
# The entry's evaluation from frame 0 (every iteration), with the residual budget as its child: it
# sets the penalty on the policy's mean residual and the residual's noise from the evaluations.
args.out.mkdir(parents=True, exist_ok=True)  # evaluations.jsonl goes there from the start
EVAL = "rfc_gym.sb3.eval_callback.ImitationEvalCallback"
evaluation_kwargs = next(item[EVAL] for item in hp["callback"] if isinstance(item, dict) and EVAL in item)
evaluation = ImitationEvalCallback(env_id=ENV_ID, env_kwargs=env_kwargs, log_dir=args.out, **evaluation_kwargs)
model.learn(total_timesteps=timesteps, callback=[threads, timer, evaluation, RFCTensorboardCallback(timer)],
            progress_bar=True)

# ---------------------------------------------------------------- save (atomically) and evaluate
# An rfc-gym run folder: files written atomically, the manifest last (so a crash leaves the
# previous complete run or this one), model and statistics of the same moment together.
iteration = model.num_timesteps // (n_envs * n_steps)
save_checkpoint(args.out, model, env, iteration, {
    "env_id": ENV_ID, "clip": CLIP, "env_kwargs": env_kwargs, "seed": args.seed,
    "n_envs": n_envs, "n_steps": n_steps, "batch_size": model.batch_size,
    "samples_per_iteration": n_envs * n_steps, "total_timesteps": timesteps,
    "obs_shape": list(env.observation_space.shape), "action_shape": list(env.action_space.shape),
})
env.close()
print(f"wrote {args.out}/model.zip, {args.out}/vecnormalize.pkl and {args.out}/checkpoint.json")

# Deterministic rollouts from frame 0 and from random frames, with the model and the statistics
# read back from the run (exactly what `rfc-gym eval RUN` does).
report = evaluate(args.out, episodes=3, seed=args.seed)
table = Table(title=f"{ENV_ID} on {CLIP}, {timesteps} samples")
table.add_column("metric")
for mode in report["results"]:
    table.add_column(mode, justify="right")
for key in ("mpjpe_global_mm", "rotation_error_rad", "success_rate", "completion", "residual_force_mean_n", "return"):
    table.add_row(key, *(f"{report['results'][m]['aggregate'][key]:.4g}" for m in report["results"]))
Console().print(table)
