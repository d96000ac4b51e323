# Residual exploration on the cartwheel (BENCHMARKS.md "Imitation"): one change per variant, the
# paper's PPO otherwise (zoo_configs/ppo.yml), seed 0.
#   python benchmarks/learn.py --ablation benchmarks/ablation_cartwheel.yml --out DIR
# Measured runs (2026-12-15): scale1000 5 M samples, paper-std 1.75 M, anneal 3 M (stopped for time),
# late_anneal 5 M (sixth session; one more variant, the same with the mean's gain scaled with the
# std, ran at commit 43b3b02 and did not shrink the residual, BENCHMARKS.md), strong_reg 5 M
# (seventh session), kd01_scale_curriculum 3.3 M (eighth session, stopped for time; its first
# 1.5 M samples are kd01's, which is the default recipe since then); ninth session (2026-12-21):
# meanreg 1.25 M and meanreg_ramp 3.25 M (stopped), explicit5 0.75 M (stopped: 14-step
# episodes), explicit5_limb10 (the RFC-Explicit entry of zoo_configs/ppo.yml since then).
# Tenth session (2026-12-21): explicit5_limb10 resumed to 5 M, anchor 1.75 M and jointscale1
# 1.5 M (stopped: no change in the residual), meanreg_late. scale_curriculum, jointscale2 not run.
# Eleventh session (2026-12-22): feedforward 2 M, ff_meanreg_ramp 3 M. Twelfth session
# (2026-12-22): ff_forcereg_ramp 3 M, ff_forcereg_quiet 5 M, ff_forcereg_quiet_early3 3.25 M (the
# default recipe since then: it met every threshold of target 1 at 2.25 M samples). Thirteenth
# session: explicit5_forcereg (defined; run in the seventeenth to 3.0 M, stopped for time). Fifteenth
# session: after_completion, after_success (as rfc-gym train runs).
# The Implicit entry of zoo_configs/ppo.yml has changed under these variants (feedforward from the
# eleventh session, the mean-residual penalty and noise schedule from the twelfth), so each
# variant measured before names the recipe it was measured with: preset ff (the eleventh
# session's default: the entry without the penalty and schedule), plus feedforward: false for those
# measured before feedforward (the entry as of commit ab44776). A run folder started under an
# older form of a variant's recipe is refused by benchmarks/learn.py (its ppo.yml differs).
clip: cartwheel
timesteps: 5000000
seeds: [0]
variants:
  # The shipped policy's recipe and (seventh session on) the default: x1000 unit in a +-1 Box, std
  # 0.1 everywhere (100 N of residual noise).
  - name: scale1000
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
  # The paper's unit and exploration: x100 in a +-10 Box, std 0.1 everywhere (10 N of residual noise).
  - name: paper-std
    env: RFCHumanoid-Implicit-v0
    preset: anneal
    recipe:
      callback:
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The fifth and sixth sessions' default: x100 in a +-10 Box, residual std 1.0 (100 N) to 1 M
  # samples, annealed to 0.1 by 3 M.
  - name: anneal
    env: RFCHumanoid-Implicit-v0
    preset: anneal
  # scale1000 to 2.5 M samples, then the residual std 0.1 -> 0.01 (100 N -> 10 N) by 4 M.
  - name: late_anneal
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
    recipe:
      callback:
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.01, anneal_start: 2500000, anneal_end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # scale1000 to 1.5 M samples (where late_anneal first completed the clip), then over 1.5-3 M the
  # residual std 0.1 -> 0.01 and the regulariser's weight w_reg 0.1 -> 1.0 (linear), held to 5 M.
  - name: strong_reg
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
    recipe:
      callback:
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.01, anneal_start: 1500000, anneal_end: 3000000}
        - rfc_gym.sb3.regularizer_schedule.RegularizerWeightSchedule: {start_w: 0.1, end_w: 1.0, ramp_start: 1500000, ramp_end: 3000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # scale1000 with kd = 0.1 kp (the original code's joint damping) instead of the paper's 0.2:
  # the default recipe since the eighth session.
  - name: kd01
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
    env_kwargs: {kd_ratio: 0.1}
  # RFC-Explicit with the default recipe's 100 N of exploration (x1000 unit in a +-1 Box, std 0.1)
  # on five bodies only: the root and the four that touch the ground in a cartwheel (hands, feet).
  # 52 + 5 x 9 = 97 action dims instead of 241 (see benchmarks/ppo_ratio.py for why that matters);
  # kd = 0.1 kp from the Explicit entry.
  - name: explicit5
    env: RFCHumanoid-Explicit-v0
    env_kwargs: {residual_scale: 1000, residual_bound: 1, residual_bodies: [root, lfoot, rfoot, lwrist, rwrist]}
  # The default recipe to 1.5 M samples (the clip first completes at ~0.75-1.5 M), then the
  # residual's unit 1000 -> 50 N per action unit (geometric) over 1.5-4 M, held to 5 M: the range
  # shrinks under the policy (rfc_gym.sb3.residual_scale_schedule), the std stays 0.1 action units.
  - name: scale_curriculum
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
    recipe:
      callback:
        - rfc_gym.sb3.residual_scale_schedule.ResidualScaleSchedule: {end_scale: 50, ramp_start: 1500000, ramp_end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # scale_curriculum with kd = 0.1 kp (the eighth session's backflip: kd 0.1 kp is what lets the
  # body rotate through the flip).
  - name: kd01_scale_curriculum
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
    env_kwargs: {kd_ratio: 0.1}
    recipe:
      callback:
        - rfc_gym.sb3.residual_scale_schedule.ResidualScaleSchedule: {end_scale: 50, ramp_start: 1500000, ramp_end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  - name: meanreg
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  - name: meanreg_late
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1, start: 1000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  - name: meanreg_ramp
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1, start: 1500000, ramp_end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  - name: explicit5_limb10
    env: RFCHumanoid-Explicit-v0
    env_kwargs: {residual_scale: 1000, residual_bound: 1, residual_bodies: [root, lfoot, rfoot, lwrist, rwrist], feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, anneal_start: 0, anneal_end: 0, bodies: [lfoot, rfoot, lwrist, rwrist]}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The default recipe on the reference whose root path is anchored to its supports (planted feet
  # and hands do not slide; rfc_gym.mocap.anchoring): the pose relative to the root is unchanged.
  - name: anchor
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false, anchor_root: true}
  # The default recipe with twice the joint action's reach: PD target = next reference angle +
  # 1.0 rad x action, so the fixed std 0.1 explores 0.1 rad per joint (the original's a_scale is 1
  # or 5 rad per unit, i.e. 0.1-0.5 rad of exploration; ours was 0.05 rad).
  - name: jointscale1
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false, reference_target_scale: 1.0}
  - name: jointscale2
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false, reference_target_scale: 2.0}
  # The tenth session's default recipe (kd = 0.1 kp, no feedforward), for other seeds' time to
  # imitation (benchmarks/results/default-s1, -s2).
  - name: default
    env: RFCHumanoid-Implicit-v0
    preset: ff
    env_kwargs: {feedforward: false}
  # The default recipe with feedforward PD targets (eleventh session): the zero action's target
  # makes each servo give the reference's inverse-dynamics torque instead of dragging behind it
  # (rfc_gym.envs.control.feedforward_targets). Zero action from frame 0: root-relative error at
  # frame 10 13 mm against 42 mm, 60 steps before the fall against 53.
  - name: feedforward
    env: RFCHumanoid-Implicit-v0
    preset: ff
  # feedforward, then the regulariser on the policy's mean residual at the paper's weight, ramped
  # in over 1.0-2.25 M samples (by 1.0 M feedforward tracks at root-relative 37 mm / global 207 mm
  # with 53 N): whether the joints, now given the reference's torques, can take over.
  - name: ff_meanreg_ramp
    env: RFCHumanoid-Implicit-v0
    env_kwargs: {feedforward: true}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1, start: 1000000, ramp_end: 2250000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_meanreg_ramp with the torque components' penalty at a tenth of the force's: the reference's
  # root wrench is almost all angular (inverse dynamics with a cheap root torque: 1.4 N / 74 N.m,
  # against 35 N / 44 N.m at equal cost), so the policy may take its help as torque and leave the
  # linear momentum to the floor (twelfth session).
  - name: ff_forcereg_ramp
    env: RFCHumanoid-Implicit-v0
    env_kwargs: {feedforward: true}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1, start: 1000000, ramp_end: 2250000, torque_weight: 0.1}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_forcereg_ramp with the residual's exploration noise annealed while the penalty comes in
  # (100 N -> 30 N per axis over the same 1.0-2.25 M samples): 100 N of random force per step
  # scatters the body by ~0.5 m/s over a cartwheel, which only the residual can correct; under the
  # penalty that correction is what the policy gives up.
  - name: ff_forcereg_quiet
    env: RFCHumanoid-Implicit-v0
    env_kwargs: {feedforward: true}
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.1, start: 1000000, ramp_end: 2250000, torque_weight: 0.1}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 1000000, anneal_end: 2250000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_forcereg_quiet with three times the penalty's
  # weight (the torque's effective weight kept at 0.01) and both schedules half a million samples
  # earlier and shorter (0.5-1.5 M): whether the residual reaches the original's 20.6 N with the
  # tracking within 3-3.5 M samples.
  - name: ff_forcereg_quiet_early3
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.3, start: 500000, ramp_end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 500000, anneal_end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # RFC-Explicit (the entry of zoo_configs/ppo.yml: five bodies, feedforward, 10 N of noise on the
  # hands and feet) under the Implicit default's residual schedule: the mean-residual penalty
  # (w 0.3 ramped in over 0.5-1.5 M samples, torques at 0.033) on every residual body's wrench,
  # and the root's noise 100 N -> 30 N over the same window (the limbs keep 10 N).
  - name: explicit5_forcereg
    env: RFCHumanoid-Explicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.3, start: 500000, ramp_end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 500000, anneal_end: 1500000, bodies: [root]}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, anneal_start: 0, anneal_end: 0, bodies: [lfoot, rfoot, lwrist, rwrist]}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The backflip's recipe (preset after_completion, fifteenth session): no penalty until the first
  # completion from frame 0, then the magnitude penalty at w 0.4 and the noise 100 -> 30 N. Run as
  # `rfc-gym train` with these callbacks as the Implicit entry (benchmarks/results/cartwheel/
  # after_completes-s0, stopped at 2.25 M): the global error stayed at 322-640 mm.
  - name: after_completion
    env: RFCHumanoid-Implicit-v0
    preset: after_completion
  # The same anchored on the first success (completes, every body within 0.5 m), as run
  # (benchmarks/results/cartwheel/after_success-s0, stopped at 2.0 M): success at 1.0 M, then
  # 0.5 N and 346-514 mm.
  - name: after_success
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.4, start: 0, ramp_end: 100000, torque_weight: 0.1, form: magnitude, after: succeeds}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 250000, after: succeeds}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
