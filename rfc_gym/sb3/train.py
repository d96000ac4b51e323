"""Train an RFC humanoid with SB3 PPO, the paper's way, with crash-safe checkpoints.

Hyper-parameters come from ONE file, the RL Zoo YAML ``zoo_configs/ppo.yml`` (the same file
``python -m rl_zoo3.train -conf zoo_configs/ppo.yml`` reads); callers may only override sizes
(total timesteps, ``n_envs``, ``n_steps``, ``batch_size``).

The recipe is the env id's entry of the RL Zoo YAML (:mod:`rfc_gym.sb3.recipe`), the env stack
is :mod:`rfc_gym.sb3.train_env`'s; this module runs the training loop around them.

Run folder: ``checkpoint.json`` + ``checkpoints/`` (see :mod:`rfc_gym.sb3.checkpoint`),
``tensorboard/`` (SB3 scalars + ``rfc/*`` from :class:`~rfc_gym.sb3.callbacks.RFCTensorboardCallback`
+ ``eval/*``), ``evaluations.jsonl`` and ``imitation.json`` (periodic evaluation from frame 0,
:mod:`rfc_gym.sb3.eval_callback`; the manifest copies the summary and ``train_wall_s``),
``milestones/itNNNNNN/`` (the policy of the evaluation that first met a target, in the shipped
model layout, never pruned: ``rfc-gym eval RUN/milestones/it000035``), ``run.lock`` (held for
the whole run: a second training into the folder is refused, see :mod:`rfc_gym.sb3.run_lock`).
On resume, temporary files of a killed write are removed and the TensorBoard curve is cut back
to the checkpoint's step (no step appears twice).
"""

from __future__ import annotations

import contextlib
import json
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.utils import set_random_seed

import rfc_gym
from rfc_gym.sb3.callbacks import (
    IterationTimer,
    PeriodicCheckpointCallback,
    RFCTensorboardCallback,
    SamplesProgressBar,
    TorchThreadsPerPhase,
    UnstableStepsWarning,
    resume_logger,
)
from rfc_gym.sb3.checkpoint import (
    MILESTONE_DIR,
    Checkpoint,
    CheckpointError,
    check_manifest_fields,
    read_checkpoint,
    remove_stale_temp_files,
    save_checkpoint,
    save_snapshot,
)
from rfc_gym.sb3.eval_callback import ImitationEvalCallback, ImitationTargets, RunClock
from rfc_gym.sb3.policy import RFCPolicy
from rfc_gym.sb3.recipe import ZooHyperparams, find_config, import_class, load_hyperparams
from rfc_gym.sb3.run_lock import run_lock
from rfc_gym.sb3.train_env import (
    CVAE_KWARG,
    ENV_IDS,
    REGULARIZER_WRAPPER,
    TRAIN_ENV_IDS,
    make_train_env,
    residual_action_layout,
    resolve_env,
    wrap_train_env,
)

__all__ = ["DEFAULT_EVAL_EVERY", "DEFAULT_ROLLOUT_THREADS", "TrainConfig", "TrainResult", "train"]

#: TensorBoard run name (SB3 appends _1, _2…; a resumed run continues the latest one).
TB_LOG_NAME = "PPO"
#: The run's periodic evaluation: rfc-gym train builds it with the entry's kwargs (and the run's
#: folder, clock and --eval-every).
EVAL_CALLBACK = "rfc_gym.sb3.eval_callback.ImitationEvalCallback"
#: The YAML's TensorBoard callback for RL Zoo runs; rfc-gym train builds its own (with its timer).
TB_CALLBACK = "rfc_gym.sb3.callbacks.RFCTensorboardCallback"
#: Default number of iterations between periodic evaluations (``--eval-every``) where the entry
#: does not say.
DEFAULT_EVAL_EVERY = 5
#: Torch CPU threads during the rollout. The policy runs on batches of n_envs observations there,
#: and more intra-op threads only contend with the vector env's physics threads (2 shared cores:
#: 1 838 rollout samples/s with 1 thread, 1 126 with 2). The update switches to every usable
#: core (:class:`~rfc_gym.sb3.callbacks.TorchThreadsPerPhase`; BENCHMARKS.md "Train throughput").
DEFAULT_ROLLOUT_THREADS = 1


@dataclass
class TrainConfig:
    """What to train and where (see ``rfc-gym train --help``).

    :ivar timesteps: total samples of the run (None: the YAML's n_timesteps; on --resume the
        target stored in the checkpoint).
    :ivar n_envs, n_steps, batch_size: size overrides of the YAML (None: YAML / checkpoint).
    :ivar checkpoint_every: K, save after every K iterations (plus at the end).
    :ivar threads: torch CPU threads during the rollout (default :data:`DEFAULT_ROLLOUT_THREADS`);
        None: leave torch's thread count alone in both phases (and ignore ``update_threads``).
    :ivar update_threads: torch CPU threads during the PPO update (None: every usable core).
    :ivar compute_dtype: ``"float32"`` or ``"bfloat16"``: the dtype the policy's networks multiply
        in (``RFCPolicy``'s ``compute_dtype``; bfloat16 halves the update on CPUs with AMX, see
        :mod:`rfc_gym.sb3.policy`). None: the YAML's ``policy_kwargs`` (default float32); on
        ``resume`` the run's own, and a different value is refused.
    :ivar cvae: a CVAE (``rfc-gym cvae train`` output directory or its ``cvae.pt``): train the
        extended motion synthesis, i.e. ``env_id``'s synthesis id (:func:`synthesis_env_id`)
        with ``cvae_model`` = this path, resolved. On ``resume`` None means the run's own CVAE.
    :ivar eval_every: evaluate the policy from frame 0 every K iterations
        (:class:`~rfc_gym.sb3.eval_callback.ImitationEvalCallback`; also before the first and after
        the last iteration); None: the YAML entry's ``callback`` ``every``, else
        :data:`DEFAULT_EVAL_EVERY`; 0: never. Only the RFC (mocap) ids are evaluated.
    :ivar eval_random_starts: episodes from fixed random frames per evaluation, besides frame 0.
    :ivar eval_targets: imitation thresholds (an :class:`ImitationTargets`, a clip name or
        ``"root_relative_mm=…,global_mm=…,residual_force_n=…"``); None: the clip's own
        (:func:`~rfc_gym.sb3.eval_callback.targets_for_clip`).
    """

    env_id: str
    clip: str
    out_dir: Path
    timesteps: int | None = None
    n_envs: int | None = None
    n_steps: int | None = None
    batch_size: int | None = None
    seed: int = 0
    checkpoint_every: int = 10
    resume: bool = False
    threads: int | None = DEFAULT_ROLLOUT_THREADS
    update_threads: int | None = None
    compute_dtype: str | None = None
    cvae: Path | None = None
    eval_every: int | None = None
    eval_random_starts: int = 0
    eval_targets: ImitationTargets | str | None = None
    config: Path | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    vec_env: str = "auto"
    progress_bar: bool = True
    tensorboard: bool = True
    device: str = "cpu"
    verbose: int = 1
    extra_callbacks: list[BaseCallback] = field(default_factory=list)


@dataclass
class TrainResult:
    model: PPO
    run_dir: Path
    checkpoint: Checkpoint
    timer: IterationTimer


@contextlib.contextmanager
def _quiet_truncated_batch() -> Iterator[None]:
    """Silence SB3's warning that the last mini-batch of an epoch is truncated: the paper's
    mini-batch of 2048 does not divide its 50 000 samples, so each epoch ends with one of 848,
    as the original's did."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size", category=UserWarning)
        yield


def _json_safe(value: Any) -> Any:
    return json.loads(json.dumps(value, default=repr))


def _check_resume_sizes(cfg: TrainConfig, manifest: dict[str, Any], path: Path) -> None:
    for key, asked in (("n_envs", cfg.n_envs), ("n_steps", cfg.n_steps), ("batch_size", cfg.batch_size)):
        if asked is not None and int(asked) != int(manifest[key]):
            raise CheckpointError(
                f"checkpoint {path} was trained with {key}={manifest[key]}, --resume asks for {asked}: "
                f"an exact continuation needs the same size. Drop --{key.replace('_', '-')} or start a new "
                "run (another --out)."
            )


def phase_threads_callback(cfg: TrainConfig) -> TorchThreadsPerPhase | None:
    """The per-phase torch thread switch of ``cfg`` (None when ``cfg.threads`` is None)."""
    if cfg.threads is None:
        return None
    return TorchThreadsPerPhase(rollout_threads=int(cfg.threads), update_threads=cfg.update_threads)


def eval_callback(
    cfg: TrainConfig, hp: ZooHyperparams, env_id: str, env_kwargs: dict[str, Any], run_dir: Path, seed: int,
    clock: RunClock,
) -> ImitationEvalCallback | None:
    """The periodic frame-0 evaluation of a run (None: off, or a synthesis id, whose episodes
    follow CVAE motion for 30 s rather than a clip)."""
    # The YAML's callback entry (RL Zoo form) may set every / random_starts / targets / seed /
    # evaluate_at_start / callback_after_eval; the run fixes the env, the folder and the clock
    # itself; flags win.
    yaml_kwargs = {
        k: v for k, v in (hp.callback_kwargs(EVAL_CALLBACK) or {}).items()
        if k not in ("env_id", "env_kwargs", "log_dir", "clock")
    }
    every = int(yaml_kwargs.pop("every", DEFAULT_EVAL_EVERY))
    if cfg.eval_every is not None:
        every = int(cfg.eval_every)
    if every < 0:
        raise ValueError(f"eval_every must be >= 0 iterations (0: no evaluation), got {every}.")
    if env_id not in ENV_IDS:
        return None
    if every == 0:
        if yaml_kwargs.get("callback_after_eval") is not None:
            raise ValueError(
                f"the recipe {hp.entry} acts on its evaluations (callback_after_eval "
                f"{yaml_kwargs['callback_after_eval']}), so it needs them: drop --eval-every 0."
            )
        return None
    kwargs: dict[str, Any] = {"seed": seed, "verbose": 0, **yaml_kwargs}
    if cfg.eval_targets is not None:
        kwargs["targets"] = cfg.eval_targets
    if cfg.eval_random_starts:
        kwargs["random_starts"] = int(cfg.eval_random_starts)
    return ImitationEvalCallback(
        every=int(every), env_id=env_id, env_kwargs=env_kwargs, log_dir=run_dir, clock=clock, **kwargs
    )


def train(cfg: TrainConfig) -> TrainResult:
    """Train (or resume) one run; returns the model and the final checkpoint.

    The run folder's lock (:func:`rfc_gym.sb3.run_lock.run_lock`) is held throughout.
    """
    clock = RunClock()  # the run's wall-clock starts here (env construction included)
    if cfg.env_id not in TRAIN_ENV_IDS:
        raise ValueError(f"unknown env id {cfg.env_id!r}; valid: {', '.join(TRAIN_ENV_IDS)}.")
    if "clip" in cfg.env_kwargs and cfg.env_kwargs["clip"] != cfg.clip:
        raise ValueError(
            f"two clips: clip={cfg.clip!r} and the env kwarg clip={cfg.env_kwargs['clip']!r}; give it once (--clip)."
        )
    if cfg.resume and not Path(cfg.out_dir).is_dir():
        read_checkpoint(cfg.out_dir)  # raises "no checkpoint in …" without creating the folder
    with run_lock(cfg.out_dir):
        return _train_locked(cfg, clock)


def _train_locked(cfg: TrainConfig, clock: RunClock) -> TrainResult:
    threads_cb = phase_threads_callback(cfg)
    if cfg.threads is not None:
        th.set_num_threads(int(cfg.threads))  # env construction and the first rollout
    run_dir = Path(cfg.out_dir)
    ckpt: Checkpoint | None = None
    cvae = cfg.cvae
    if cfg.resume:
        ckpt = read_checkpoint(run_dir)
        remove_stale_temp_files(run_dir)  # left by a kill during a write; we hold the lock
        if cvae is None and CVAE_KWARG not in cfg.env_kwargs:
            cvae = ckpt.manifest.get("cvae")  # the run's own CVAE (an absolute path)
        clock.offset_s = float(ckpt.manifest.get("train_wall_s") or 0.0)
    env_id, env_kwargs = resolve_env(cfg.env_id, cvae, {**cfg.env_kwargs, "clip": cfg.clip})
    cvae_path = env_kwargs.get(CVAE_KWARG) if isinstance(env_kwargs.get(CVAE_KWARG), str) else None
    if ckpt is not None:
        manifest_path = run_dir / "checkpoint.json"
        check_manifest_fields(ckpt.manifest, {"env_id": env_id, "clip": cfg.clip, "cvae": cvae_path}, manifest_path)
        _check_resume_sizes(cfg, ckpt.manifest, manifest_path)
        sizes = {k: ckpt.manifest[k] for k in ("n_envs", "n_steps", "batch_size")}
        target = int(cfg.timesteps) if cfg.timesteps is not None else int(ckpt.manifest["total_timesteps"])
        seed = int(ckpt.manifest["seed"])
    else:
        if (run_dir / "checkpoint.json").exists():
            raise CheckpointError(
                f"{run_dir} already holds a run ({run_dir / 'checkpoint.json'}). Add --resume to continue "
                "it, or choose another --out."
            )
        sizes = {"n_envs": cfg.n_envs, "n_steps": cfg.n_steps, "batch_size": cfg.batch_size}
        target = None if cfg.timesteps is None else int(cfg.timesteps)
        seed = int(cfg.seed)
    hp = load_hyperparams(env_id, cfg.config, {**sizes, "n_timesteps": target})
    per_iteration = hp.samples_per_iteration
    if hp.n_timesteps % per_iteration:
        # SB3 always finishes the iteration it started: say so instead of running more silently.
        rounded = -(-hp.n_timesteps // per_iteration) * per_iteration
        print(f"note: {hp.n_timesteps} samples is not a whole number of iterations of {per_iteration} "
              f"(n_envs {hp.n_envs} x n_steps {hp.ppo_kwargs['n_steps']}); training {rounded}.", file=sys.stderr)
        hp.n_timesteps = rounded
    if cfg.verbose >= 1:
        print(f"recipe: {hp.entry} of {find_config(cfg.config)}", file=sys.stderr)
    if env_id.endswith("NoResidual-v0") and any(n == REGULARIZER_WRAPPER for n, _ in hp.wrappers):
        raise ValueError(
            f"the YAML entry {hp.entry} applies {REGULARIZER_WRAPPER} to {env_id}, which has no residual; "
            "set env_wrapper: null."
        )
    # The YAML entry's env_kwargs, then the caller's (--env-kwarg, --clip) on top; the manifest
    # stores the merged dict, which rfc-gym eval rebuilds the env from.
    env_kwargs = {**hp.env_kwargs, **env_kwargs}
    if ckpt is not None:
        check_manifest_fields(ckpt.manifest, {"env_kwargs": _json_safe(env_kwargs)}, run_dir / "checkpoint.json")
    # A resumed run reseeds with seed + samples done, so it does not replay the random start
    # frames (and sampling noise) of the run's beginning; a fresh run uses the seed itself.
    run_seed = seed + (ckpt.num_timesteps if ckpt is not None else 0)
    set_random_seed(run_seed)

    base = make_train_env(env_id, hp.n_envs, run_seed, env_kwargs, kind=cfg.vec_env)
    obs_shape = list(base.observation_space.shape or ())
    action_shape = list(base.action_space.shape or ())
    if ckpt is not None:
        for key, now in (("obs_shape", obs_shape), ("action_shape", action_shape)):
            if list(ckpt.manifest[key]) != now:
                base.close()
                raise CheckpointError(
                    f"checkpoint {run_dir / 'checkpoint.json'} was made for {key}={ckpt.manifest[key]} but "
                    f"{env_id} with clip {cfg.clip!r} now has {key}={now} (the env changed). Start a "
                    "new run (another --out) without --resume."
                )
    venv = wrap_train_env(base, hp, ckpt.vec_normalize_path if ckpt is not None else None)
    tb_dir = str(run_dir / "tensorboard") if cfg.tensorboard else None
    if ckpt is not None:
        try:
            with _quiet_truncated_batch():
                model = PPO.load(ckpt.model_path, env=venv, device=cfg.device)
        except Exception as exc:  # noqa: BLE001 - a zip with the right hash but unusable content
            venv.close()
            raise CheckpointError(
                f"model file {ckpt.model_path} cannot be loaded ({type(exc).__name__}: {exc}); it is damaged. "
                "Use an earlier checkpoint or start a new run (another --out)."
            ) from exc
        model.set_random_seed(run_seed)
        model.tensorboard_log = tb_dir
        model.verbose = cfg.verbose
        if tb_dir is not None:
            # Cut the curve back to the checkpoint: a killed run may have logged steps after it.
            model.set_logger(resume_logger(tb_dir, TB_LOG_NAME, cfg.verbose, ckpt.num_timesteps))
    else:
        ppo_kwargs = dict(hp.ppo_kwargs)
        if cfg.compute_dtype is not None:
            if not (isinstance(hp.policy, type) and issubclass(hp.policy, RFCPolicy)):
                venv.close()
                raise ValueError(
                    f"--compute-dtype needs the YAML's policy to be rfc_gym.sb3.policy.RFCPolicy, got {hp.policy!r}."
                )
            ppo_kwargs["policy_kwargs"] = {**(ppo_kwargs.get("policy_kwargs") or {}), "compute_dtype": cfg.compute_dtype}
        with _quiet_truncated_batch():
            model = PPO(hp.policy, venv, seed=seed, device=cfg.device, tensorboard_log=tb_dir, verbose=cfg.verbose, **ppo_kwargs)
    # Policies other than RFCPolicy (a YAML may name SB3's own) multiply in float32.
    compute_dtype = getattr(model.policy, "compute_dtype", "float32")
    if cfg.compute_dtype is not None and cfg.compute_dtype != compute_dtype:  # only on resume
        venv.close()
        raise CheckpointError(
            f"{run_dir} was trained with compute_dtype={compute_dtype}; --resume cannot switch it to "
            f"{cfg.compute_dtype} (the policy would change). Drop --compute-dtype or start a new run."
        )

    meta = {
        "env_id": env_id,
        "clip": cfg.clip,
        "cvae": cvae_path,
        "env_kwargs": _json_safe(env_kwargs),
        "seed": seed,
        "n_envs": hp.n_envs,
        "n_steps": int(hp.ppo_kwargs["n_steps"]),
        "batch_size": int(model.batch_size),
        "samples_per_iteration": hp.samples_per_iteration,
        "total_timesteps": hp.n_timesteps,
        "obs_shape": obs_shape,
        "action_shape": action_shape,
        "hyperparams": _json_safe(hp.raw),
        "hyperparams_entry": hp.entry,
        "vec_env": type(base).__name__,
        "compute_dtype": compute_dtype,
        "rfc_gym_version": rfc_gym.__version__,
    }

    evaluation = eval_callback(cfg, hp, env_id, env_kwargs, run_dir, seed, clock)

    def run_meta(m: PPO) -> dict[str, Any]:
        return {**meta, "train_wall_s": clock(), "evaluation": evaluation.summary() if evaluation else None}

    def save(m: PPO, iteration: int) -> None:
        save_checkpoint(run_dir, m, m.get_vec_normalize_env(), iteration, run_meta(m))

    def keep_milestone(m: PPO, targets: list[str], record: dict[str, Any]) -> None:
        # Periodic checkpoints are pruned; the policy that first met a target is kept for good.
        iteration = int(record["iteration"])
        save_snapshot(run_dir / MILESTONE_DIR / f"it{iteration:06d}", m, m.get_vec_normalize_env(),
                      {**run_meta(m), "iteration": iteration, "milestone": targets, "milestone_eval": record})

    if evaluation is not None:
        evaluation.on_first_crossing = keep_milestone

    timer = IterationTimer()
    checkpoints = PeriodicCheckpointCallback(save, cfg.checkpoint_every, hp.samples_per_iteration)
    tb = RFCTensorboardCallback(timer, residual=residual_action_layout(base, env_kwargs))
    # The evaluation runs before the checkpoint at the same rollout start, so the manifest holds it.
    unstable = UnstableStepsWarning(hint=f"env kwargs {_json_safe(env_kwargs)}")
    # The entry's other callbacks, built as RL Zoo builds them (any importable SB3 callback).
    recipe = [import_class(name, "callback")(**kwargs) for name, kwargs in hp.callbacks if name not in (EVAL_CALLBACK, TB_CALLBACK)]
    # At each rollout start the evaluation (and what acts on it) and the checkpoint come first,
    # so the checkpoint's manifest holds the evaluation of the policy it saves.
    callbacks = CallbackList(
        [cb for cb in (threads_cb, timer, evaluation, checkpoints) if cb is not None]
        + recipe
        + [tb, unstable]
        + ([SamplesProgressBar()] if cfg.progress_bar else [])
        + list(cfg.extra_callbacks)
    )
    remaining = hp.n_timesteps - model.num_timesteps
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                reset_num_timesteps=ckpt is None,
                tb_log_name=TB_LOG_NAME,
            )
        final_iteration = model.num_timesteps // hp.samples_per_iteration
        if ckpt is None or final_iteration != ckpt.iteration:
            save(model, final_iteration)
    finally:
        venv.close()
    return TrainResult(model=model, run_dir=run_dir, checkpoint=read_checkpoint(run_dir), timer=timer)

