# PPO for the RFC humanoids, RL Zoo format: one entry per registered env id. `rfc-gym train` and
# `python -m rl_zoo3.train --algo ppo --gym-packages rfc_gym -conf zoo_configs/ppo.yml` read it.
# The paper's Table 2: gamma 0.95, GAE lambda 0.95, 50 000 samples per iteration (50 envs x 1000
# steps), mini-batch 2048, 10 epochs, clip 0.2, actor lr 5e-5 and critic lr 3e-4 (value_lr_ratio 6),
# MLPs (512, 256) ReLU and a fixed action std 0.1 (RFCPolicy's defaults). The env's registered
# defaults are the recipe's settings (docs/design.md), so no entry repeats them.
# NB: floats in exponent notation need !!float (PyYAML reads a bare 5e-5 as a string).

# RFC-Implicit: the residual is free until the clip is first completed from frame 0, then its mean
# force and torque are held to a budget by multipliers that the periodic evaluation (every
# iteration) raises while the clip is tracked and lowers when tracking slips
# (rfc_gym.sb3.residual_budget); the same recipe for every clip.
RFCHumanoid-Implicit-v0: &implicit
  n_timesteps: !!float 5e6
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
  max_grad_norm: !!float 1e10   # SB3's joint clip off: RFCPolicy clips only the actor's, at 40
  ent_coef: 0.0
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_wrapper: rfc_gym.wrappers.residual_regularizer.ResidualRegularizer
  callback:
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
        every: 1
        callback_after_eval: {rfc_gym.sb3.residual_budget.ResidualBudget: {force_n: 10, torque_nm: 45}}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics  # best_model.zip's own statistics beside it

# RFC-Explicit on the root, feet and hands: 100 N of exploration on the root, 10 N on the 0.7-1.3 kg
# limbs, whose 100 N fells the body.
RFCHumanoid-Explicit-v0: &explicit
  <<: *implicit
  callback:
    - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, bodies: [lfoot, rfoot, lwrist, rwrist]}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics

# The baseline without a residual: the same PPO and env settings, nothing to regularise.
RFCHumanoid-NoResidual-v0: &noresidual
  <<: *implicit
  env_wrapper: null
  callback:
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics

# Extended motion synthesis: the humanoid tracks what a CVAE proposes (env kwarg cvae_model: an
# `rfc-gym cvae train` folder; rfc-gym train --cvae DIR); 30 s episodes, no clip to evaluate on.
RFCHumanoidSynthesis-Implicit-v0:
  <<: *implicit
  n_timesteps: !!float 2e7
  callback:
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics

RFCHumanoidSynthesis-Explicit-v0:
  <<: *explicit
  n_timesteps: !!float 2e7
  callback:
    - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, bodies: [lfoot, rfoot, lwrist, rwrist]}
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics

RFCHumanoidSynthesis-NoResidual-v0:
  <<: *noresidual
  n_timesteps: !!float 2e7
  callback:
    - rfc_gym.sb3.callbacks.RFCTensorboardCallback
    - rfc_gym.sb3.zoo_best_model.ZooBestModelStatistics
