# PPO hyper-parameters of the RFC paper (Yuan & Kitani 2020, supplement Table 2), RL Zoo format.
#
# This file is the ONE source of hyper-parameters for both training paths:
#   python -m rl_zoo3.train --algo ppo --env RFCHumanoid-Implicit-v0 --gym-packages rfc_gym \
#       -conf zoo_configs/ppo.yml --env-kwargs clip:"'cartwheel'" residual_scale:1000 residual_bound:1 kd_ratio:0.1 feedforward:True
#   rfc-gym train --env RFCHumanoid-Implicit-v0 --clip cartwheel      (reads this file; its CLI
#       flags only override sizes: --timesteps, --n-envs, --n-steps, --batch-size)
# (a pip install without the source tree puts a copy in <prefix>/share/rfc_gym/ppo.yml).
#
# Paper values: gamma 0.95, GAE lambda 0.95, 50 000 samples per iteration (n_envs x n_steps =
# 50 x 1000), mini-batch 2048, 10 epochs, clip 0.2, 2000 iterations (n_timesteps = 2000 x 50 000
# = 1e8), actor lr 5e-5 and critic lr 3e-4 (RFCPolicy: critic lr = value_lr_ratio x learning_rate),
# fixed action std 0.1 (RFCPolicy default; on RFC-Implicit's wrench dims that is 100 N, see its
# env_kwargs), actor/critic MLPs (512, 256) ReLU (RFCPolicy default).
# Observations are normalised with running statistics, rewards are not.
# n_envs = 50 (the paper does not fix the split of its 50 000 samples): the fast vector env
# (rfc-gym train) steps 50 humanoids per policy call on its physics threads, which gave 1 700
# rollout samples/s against 1 420 with 16 envs on 2 cores (larger policy batches, 3x fewer SB3
# steps; BENCHMARKS.md "Train throughput"); 1000 steps per env still cover 5 cartwheels (196
# frames). RL Zoo steps the 50 envs in one process with DummyVecEnv.
# On CPUs with AMX / AVX512-BF16, policy_kwargs "dict(value_lr_ratio=6.0, compute_dtype='bfloat16')"
# (or rfc-gym train --compute-dtype bfloat16) makes the policy's layers multiply in bfloat16,
# about halving the PPO update; float32, the default, is the paper's setting.
# Gradient clipping as the original RFC: only the actor's (policy network's) gradient norm is
# clipped, at 40 (RFCPolicy's actor_max_grad_norm, inside its optimizer step; the critic's is
# never clipped). SB3's own max_grad_norm clips actor and critic TOGETHER (default 0.5, which
# here scales every gradient by ~0.035), so it is set to 1e10, far above any gradient norm of
# this policy: torch's clip_grad_norm_ then multiplies each gradient by exactly 1.
# Recipe presets: an entry named <ENV_ID>-<PRESET> (e.g. RFCHumanoid-Implicit-v0-fast) is a second
# recipe for that env, in the same RL Zoo format (env_kwargs, policy_kwargs, n_envs, n_steps,
# batch_size, learning_rate, n_epochs, normalize, ...; `<<: *rfc_ppo` then the keys it changes).
# `rfc-gym train --preset fast` trains with it; without --preset the paper's <ENV_ID> entry is
# used (or the clip's own, see below). The entry's env_kwargs reach the env (the CLI's --clip / --env-kwarg on top) and are stored
# in the run's manifest, from which `rfc-gym eval RUN` rebuilds the same env. RL Zoo reads only the
# entry named exactly like --env: to train a preset there, copy it into a file of its own under
# the env id (-conf that file). A preset named like a clip is that clip's own recipe: rfc-gym train
# uses it for the clip when no --preset is given (--preset none: <ENV_ID> all the same).
# Presets defined here: backflip (the backflip's own: after_completion at w 0.8),
# after_completion, ff (the eleventh session's default), scale1000 (the seventh's) and anneal
# (the fifth's), each measured in BENCHMARKS.md.
# Periodic evaluation (frame 0, completion, MPJPE, residual; OUT/evaluations.jsonl): rfc-gym
# train runs it every 5 iterations (--eval-every); RL Zoo runs it from the entry's callback list
# below (it reads the env id and clip from the training env; evaluations.jsonl goes to the
# TensorBoard run folder, or to log_dir: DIR given among its kwargs).
# callback: RL Zoo adds the project's TensorBoard callback, so a Zoo run (with --tensorboard-log DIR)
# logs the same rfc/* scalars as rfc-gym train: every reward term (rfc/reward_pose, ...,
# rfc/reward_residual), rfc/residual_force_n, rfc/residual_torque_nm, rfc/episode_length,
# rfc/unstable_rate. (rfc-gym train adds that callback itself and ignores this key.)
# Hyperparameter search: RL Zoo's -optimize samples its own network sizes (net_arch tiny / small /
# medium, tanh / relu) and drops policy_kwargs unless rfc_gym.sb3.zoo_sampler is imported:
#   python -m rl_zoo3.train --algo ppo --env RFCHumanoid-Implicit-v0 \
#       --gym-packages rfc_gym rfc_gym.sb3.zoo_sampler -conf zoo_configs/ppo.yml \
#       --env-kwargs clip:"'cartwheel'" residual_scale:1000 residual_bound:1 kd_ratio:0.1 feedforward:True \
#       -optimize --n-trials 20 -n 2000000
# keeps RFCPolicy's (512, 256) ReLU actor / critic and value_lr_ratio and samples the rest.
# NB: floats in exponent notation need !!float (PyYAML reads a bare 5e-5 as a string).

RFCHumanoid-Implicit-v0: &rfc_ppo
  n_timesteps: !!float 1e8
  policy: 'rfc_gym.sb3.policy.RFCPolicy'
  policy_kwargs: "dict(value_lr_ratio=6.0, actor_max_grad_norm=40.0)"
  learning_rate: !!float 5e-5
  n_envs: 50
  n_steps: 1000
  batch_size: 2048
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  max_grad_norm: !!float 1e10   # SB3's joint clip off; RFCPolicy clips the actor at 40
  ent_coef: 0.0
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_wrapper: rfc_gym.wrappers.residual_regularizer.ResidualRegularizer
  # The residual in a x1000 unit in a +-1 Box (the same +-1000 N range as the env's default x100
  # in +-10), so the fixed std 0.1 explores +-100 N per axis; with the paper's 10 N of noise the
  # cartwheel had not completed by 1.75 M samples. Joint damping kd = 0.1 kp, the original code's
  # (the paper and the env default: 0.2 kp). Measured (BENCHMARKS.md, "Imitation", eighth
  # session): with kd 0.1 the cartwheel completes from frame 0 after 0.25 M samples and tracks at
  # root-relative 58 mm after 1.0 M (kd 0.2: 0.75 M, and 244 mm at 1.5 M), and the backflip flips
  # (360 deg, 79 mm at 5 M), where under kd 0.2 it crouched and stood up again. It leans on the
  # residual: ~100 N against the original's 15-21 N.
  # Feedforward PD targets (feedforward: true, eleventh session): the zero joint action's target
  # makes each servo give the reference's inverse-dynamics torque instead of dragging behind it
  # (at kd = 0.1 kp the servo at the next frame's angle resists a joint moving at q' with about
  # 0.083 kp q'). Measured on the cartwheel (seed 0, BENCHMARKS.md "Eleventh session"): root-
  # relative <= 60 mm after 0.5 M samples instead of 1.0 M, global <= 223 mm and success after
  # 1.0 M instead of 1.5-2.0 M; at 2.0 M 34.5 / 140 mm with 80.5 N, against 43-45 / 169-176 mm with
  # 105-107 N without it. On the backflip it flies as high as the reference (root-relative 30 mm
  # against 79 mm) but first completes at 3.75 M samples (without it: 1.75 M).
  # RL Zoo: --env-kwargs REPLACES this mapping, so give these four with the clip there.
  env_kwargs: {residual_scale: 1000, residual_bound: 1, kd_ratio: 0.1, feedforward: true}
  # The residual is made small once the tracking is learnt (twelfth session, BENCHMARKS.md): from
  # 0.5 M samples, ramped in by 1.5 M, each PPO update also penalises the policy's MEAN residual
  # (ResidualMeanPenalty; the 100 N of exploration noise saturates the sampled r_reg) at weight
  # 0.3, with the torque components at 0.033 of it (the cartwheel's reference needs almost no root
  # force once root torque is allowed: inverse dynamics 1.4 N with 74 N.m), and over the same
  # window the residual's exploration noise falls from 100 N to 30 N per axis (ResidualStdSchedule,
  # geometric), which would otherwise scatter the body by ~0.5 m/s over a cartwheel. Cartwheel,
  # seed 0 (models/cartwheel-implicit): completes and root-relative <= 60 mm at 0.25 M samples, and
  # every threshold of target 1 at 2.25 M (31 min): 30.0 / 128 mm with 12.3 N (the original:
  # 60 / 223 mm, 20.6 N). At weight 0.1 over 1.0-2.25 M (variant ff_forcereg_quiet) the tracking
  # held but the residual came down slowly (22.9 N at 5.0 M); with the noise kept at 100 N
  # (ff_forcereg_ramp) the global error rose to 258-381 mm; without either (the eleventh session's
  # default, preset ff) 34.5 / 140 mm with 80.5 N at 2.0 M. The backflip under this recipe flies
  # on 4-7 N and falls at the landing in every evaluation to 3.0 M (fourteenth session): its
  # recipe is its own entry (below: after_completion at twice the weight).
  callback:
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
        every: 1
        callback_after_eval: {rfc_gym.sb3.residual_budget.ResidualBudget: {force_n: 10, torque_nm: 45}}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback

# The backflip's recipe (fifteenth session, BENCHMARKS.md): the residual is free until the run's
# first evaluation that completes the clip from frame 0 (after: completes; the schedules find the
# run's ImitationEvalCallback, in rfc-gym train and under RL Zoo, where it is listed first so it
# evaluates before they read it). Then each PPO update also penalises the LENGTH of
# the policy's mean residual, w (|F| + 0.1 |T|) per step in the paper's units at w 0.4, ramped in
# over 0.1 M samples (ResidualMeanPenalty form magnitude: the landing's few frames of ~250 N cost
# what the same mean spread over the clip costs, where the squared form makes them ~20 times
# dearer), and the residual's noise falls from 100 N to 30 N per axis over 0.25 M. The backflip's
# landing (a 4 g stop the joints' torque limits cannot make) is found only while the mean
# residual may grow to ~100 N; the default's penalty from a fixed 0.5 M samples holds it down
# until the budget runs out. Seed 0 (models/backflip-implicit until the seventeenth session):
# completes at 4.0 M samples (32 min),
# meets target 2 first at 4.75 M (38 min; root-relative 33.2 mm, 10.8 N), at 5.0 M 28.5 mm with
# 3.3 N (the original: 71 mm, 15.4 N); seed 1 (sixteenth session) completes first at 4.25 M and
# has 16.8 N left at 5.0 M (34.0 mm, success): the 1 M samples after a first completion at ~4 M
# are this recipe's margin. On the cartwheel the first completion comes at 0.25 M, 576 mm off
# the reference's path, and the penalty from then on holds the global error at 322-640 mm to
# 2.25 M samples (target 1: 223 mm), so it is not the env's default; nor did the default's squared
# penalty, anchored on the first completion, bring the backflip's residual under 15.4 N within the
# 1 M samples left (sixteenth session: 31.8 N over 4.25-5.25 M, 22.4 N over 4.0-4.5 M; at weight
# 0.75 over 4.1-4.5 M it fell at the landing in two of four evaluations):
#   rfc-gym train --env RFCHumanoid-Implicit-v0 --clip backflip --preset after_completion --timesteps 5000000
RFCHumanoid-Implicit-v0-after_completion: &after_completion
  <<: *rfc_ppo
  callback:
    - &landing_eval {rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}}
    - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.4, start: 0, ramp_end: 100000, torque_weight: 0.1, form: magnitude, after: completes}
    - &landing_noise {rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 250000, after: completes}}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback

# The eleventh session's default: feedforward, kd = 0.1 kp, 100 N of residual noise throughout and
# no penalty on the mean residual; models/backflip-implicit until the fifteenth session was
# trained with it:
#   rfc-gym train --env RFCHumanoid-Implicit-v0 --clip backflip --preset ff --timesteps 5000000
RFCHumanoid-Implicit-v0-ff:
  <<: *rfc_ppo
  callback: &plain_callbacks
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}

# The seventh session's default: 100 N of residual noise throughout, the paper's damping
# kd = 0.2 kp and no feedforward, under which the sixth and seventh sessions' runs were measured:
#   rfc-gym train --env RFCHumanoid-Implicit-v0 --clip cartwheel --preset scale1000 --timesteps 5000000
RFCHumanoid-Implicit-v0-scale1000:
  <<: *rfc_ppo
  env_kwargs: {residual_scale: 1000, residual_bound: 1}
  callback: *plain_callbacks

# The fifth session's default: the env's x100 unit, the residual wrench exploring with std 1.0
# (100 N) for 1 M samples, then annealed to the paper's 0.1 (10 N) by 3 M (rfc_gym.sb3.exploration;
# joints keep 0.1 throughout). Cartwheel at 3 M: completes, root-relative 227 mm, 59 N.
RFCHumanoid-Implicit-v0-anneal:
  <<: *rfc_ppo
  env_kwargs: {}
  callback:
    - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 1.0, end_std: 0.1, anneal_start: 1000000, anneal_end: 3000000}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}

RFCHumanoid-Explicit-v0:
  <<: *rfc_ppo
  # Residual wrenches on five bodies (root, feet, hands: 97 action dimensions, not 241), x1000 in
  # a +-1 Box like the Implicit entry, and the same joint damping (kd = 0.1 kp). The root explores
  # with the fixed std 0.1 (100 N, as Implicit's); the 0.7-1.3 kg hands and feet with 0.01
  # (10 N), because 100 N of noise on them fells the body: measured on the cartwheel (ninth
  # session), training episodes stayed at 14 steps over 0.75 M samples with 100 N on all five,
  # and grew to 39 by then with 10 N on the limbs, completing from frame 0 after 0.5 M samples.
  env_kwargs: {residual_scale: 1000, residual_bound: 1, residual_bodies: [root, lfoot, rfoot, lwrist, rwrist], kd_ratio: 0.1, feedforward: true}
  callback:
    - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, anneal_start: 0, anneal_end: 0, bodies: [lfoot, rfoot, lwrist, rwrist]}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}

RFCHumanoid-NoResidual-v0:
  <<: *rfc_ppo
  # No residual force, so nothing to regularise and no residual unit to choose; the same joint
  # damping and feedforward targets as the Implicit entry, so the baseline differs only by the
  # residual (no residual, so no penalty or noise schedule for it either).
  env_wrapper: null
  env_kwargs: {kd_ratio: 0.1, feedforward: true}
  callback: *plain_callbacks

# Extended motion synthesis (RFC supplement): the humanoid tracks motion that the CVAE kinematic
# policy proposes from the humanoid's own past (rfc_gym.wrappers.kinematic_targets; 30 s episodes).
# Same PPO hyper-parameters as the Implicit entry; 3000 iterations x 50 000 samples. Needs a CVAE
# trained with `rfc-gym cvae train --out DIR`; `rfc-gym train --env RFCHumanoid-Implicit-v0
# --clip cartwheel --cvae DIR` trains this id (in a DummyVecEnv: the fast vector env does not
# batch the CVAE wrapper). RFCHumanoidSynthesis-Explicit-v0 / -NoResidual-v0 have no entry here:
# rfc-gym train then uses the entry of the RFC id with the same residual mode (Explicit /
# NoResidual above: the same PPO, the right regulariser or none, 2000 iterations); add an entry
# to change that (RL Zoo needs one to train those ids).
#   python -m rl_zoo3.train --algo ppo --env RFCHumanoidSynthesis-Implicit-v0 \
#       --gym-packages rfc_gym -conf zoo_configs/ppo.yml \
#       --env-kwargs cvae_model:"'DIR'" clip:"'cartwheel'" residual_scale:1000 residual_bound:1 kd_ratio:0.1 feedforward:True
RFCHumanoidSynthesis-Implicit-v0:
  <<: *rfc_ppo
  # (the residual's penalty and noise schedule of the Implicit entry are not measured on synthesis)
  callback: *plain_callbacks
  n_timesteps: !!float 1.5e8
