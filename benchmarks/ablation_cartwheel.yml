# Residual exploration and regularisation on the cartwheel (BENCHMARKS.md "Ablations: cartwheel"):
# one change per variant against the recipe it names, the paper's PPO otherwise
# (zoo_configs/ppo.yml), seed 0; the kept runs' logs are benchmarks/results/NAME-s0.
#   python benchmarks/learn.py --ablation benchmarks/ablation_cartwheel.yml --only NAME --out DIR
# Each variant pins the recipe it was measured with (a base below and the env kwargs it changes),
# so it keeps its meaning when the env's defaults or zoo_configs/ppo.yml change. Results: frame 0
# at the run's last evaluation, root-relative / global MPJPE and the mean residual force; "first
# completes": the samples of the first evaluation that completes the clip from frame 0.
clip: cartwheel
timesteps: 5000000
seeds: [0]
recipes:
  # x1000 residual unit in a +-1 Box under the fixed std 0.1 (100 N of residual noise), the
  # paper's damping kd = 0.2 kp, no feedforward.
  scale1000:
    env_kwargs: {residual_scale: 1000, residual_bound: 1, kd_ratio: 0.2, feedforward: false}
    callback: &plain_callbacks
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
      - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The paper's x100 unit in a +-10 Box, kd = 0.2 kp, no feedforward; the residual wrench explores
  # with std 1.0 (100 N) to 1 M samples, annealed (geometric) to the paper's 0.1 (10 N) by 3 M.
  anneal:
    env_kwargs: {residual_scale: 100, residual_bound: 10, kd_ratio: 0.2, feedforward: false}
    callback:
      - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 1.0, end_std: 0.1, start: 1000000, end: 3000000}
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
      - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # x1000 in a +-1 Box, kd = 0.1 kp (the original code's), feedforward PD targets (the zero
  # action's targets give the reference's inverse-dynamics torques), 100 N of residual noise
  # throughout and no penalty on the mean residual.
  ff:
    env_kwargs: &ff_kwargs {residual_scale: 1000, residual_bound: 1, kd_ratio: 0.1, feedforward: true}
    callback: *plain_callbacks
  # ff until the first evaluation that completes the clip from frame 0, then the magnitude penalty
  # on the policy's mean residual, w (|F| + 0.1 |T|) per step at w 0.4 ramped in over 0.1 M
  # samples, and the residual noise 100 -> 30 N over 0.25 M.
  after_completion:
    env_kwargs: *ff_kwargs
    callback:
      - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
          every: 5
          callback_after_eval:
            - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.4, start: 0, end: 100000, torque_weight: 0.1, form: magnitude, after: completes}
            - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 0, end: 250000, after: completes}
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
variants:
  # scale1000. 3.0 M samples: completes (first at 0.75 M), 76 / 147 mm, 128.7 N.
  - name: scale1000
    env: RFCHumanoid-Implicit-v0
    base: scale1000
  # The paper's unit and exploration: x100, std 0.1 throughout (10 N of residual noise). 1.75 M:
  # does not complete (47 of 85 frames), 198 / 407 mm, 2.4 N.
  - name: paper-std
    env: RFCHumanoid-Implicit-v0
    base: anneal
    recipe:
      callback: *plain_callbacks
  # anneal. 3.0 M: completes (first at 1.0 M), 227 / 628 mm, 59.2 N.
  - name: anneal
    env: RFCHumanoid-Implicit-v0
    base: anneal
  # scale1000, then the residual noise 100 -> 10 N over 2.5-4 M. 5.0 M: completes (first at
  # 1.5 M), 72 / 170 mm, 128.7 N.
  - name: late_anneal
    env: RFCHumanoid-Implicit-v0
    base: scale1000
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.01, start: 2500000, end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # scale1000 with kd = 0.1 kp. 3.0 M: completes with success (first at 0.25 M), 39 / 163 mm,
  # 126.4 N.
  - name: kd01
    env: RFCHumanoid-Implicit-v0
    base: scale1000
    env_kwargs: {kd_ratio: 0.1}
  # RFC-Explicit under kd01's settings on the root and the four bodies that touch the ground
  # (hands, feet; 97 action dimensions instead of 241), 100 N of noise on each. 0.75 M (stopped:
  # 14-step training episodes): does not complete (59 of 85 frames), 170 / 453 mm, 23.6 N per body.
  - name: explicit5
    env: RFCHumanoid-Explicit-v0
    base: ff
    env_kwargs: {feedforward: false, residual_bodies: [root, lfoot, rfoot, lwrist, rwrist]}
  # kd01 with the penalty on the policy's mean residual (squared, w 0.1) from the start. 1.25 M:
  # completes (first at 0.75 M), 243 / 933 mm, 13.8 N.
  - name: meanreg
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # meanreg with the penalty from 1.0 M. 2.5 M: completes (first at 0.25 M), 252 / 965 mm, 13.1 N.
  - name: meanreg_late
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1, start: 1000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # meanreg with the penalty ramped in over 1.5-4 M. 3.25 M (stopped): completes (first at
  # 0.25 M), 112 / 640 mm, 33.6 N.
  - name: meanreg_ramp
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false}
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1, start: 1500000, end: 4000000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # explicit5 with 10 N of noise on the hands and feet (100 N on them fells the body). 5.0 M:
  # completes with success (first at 0.5 M), 33.6 / 157 mm, 30.5 N per body.
  - name: explicit5_limb10
    env: RFCHumanoid-Explicit-v0
    base: ff
    env_kwargs: {feedforward: false, residual_bodies: [root, lfoot, rfoot, lwrist, rwrist]}
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, start: 0, end: 0, bodies: [lfoot, rfoot, lwrist, rwrist]}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # kd01 on the reference whose root path is anchored to its supports (planted feet and hands do
  # not slide; rfc_gym.mocap.anchoring). 1.75 M (stopped): completes (first at 0.25 M), 42 / 81 mm
  # to the anchored path, 90.9 N.
  - name: anchor
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false, anchor_root: true}
  # kd01 with twice the joint action's reach (PD target = next reference angle + 1.0 rad x action,
  # 0.1 rad of exploration per joint). 1.5 M (stopped): completes (first at 0.5 M), 58 / 364 mm,
  # 80.4 N.
  - name: jointscale1
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false, reference_target_scale: 1.0}
  # kd01 with 2.0 rad per joint action unit. Not run.
  - name: jointscale2
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false, reference_target_scale: 2.0}
  # kd01's recipe for other seeds (benchmarks/results/default-s1, -s2). Over seeds 0-2 the median
  # first completion is 0.5 M, root-relative <= 60 mm 1.0 M, global <= 223 mm 1.5 M, with
  # 105-107 N at 2.0 M in each.
  - name: default
    env: RFCHumanoid-Implicit-v0
    base: ff
    env_kwargs: {feedforward: false}
  # kd01 with feedforward PD targets: ff. 2.0 M: completes with success (first at 0.25 M),
  # 35 / 140 mm, 80.5 N.
  - name: feedforward
    env: RFCHumanoid-Implicit-v0
    base: ff
  # feedforward with the squared mean-residual penalty at w 0.1 ramped in over 1.0-2.25 M. 3.0 M:
  # completes (first at 0.25 M), 48 / 358 mm, 23.4 N.
  - name: ff_meanreg_ramp
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1, start: 1000000, end: 2250000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_meanreg_ramp with the torque components' penalty at a tenth of the force's (the reference's
  # root wrench is almost all torque). 3.0 M: completes (first at 0.25 M), 44 / 270 mm, 18.2 N.
  - name: ff_forcereg_ramp
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1, start: 1000000, end: 2250000, torque_weight: 0.1}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_forcereg_ramp with the residual noise 100 -> 30 N over the same 1.0-2.25 M. 5.0 M: completes
  # with success (first at 0.25 M), 21.5 / 127 mm, 22.9 N.
  - name: ff_forcereg_quiet
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.1, start: 1000000, end: 2250000, torque_weight: 0.1}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 1000000, end: 2250000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_forcereg_quiet at w 0.3 (torque 0.033) over 0.5-1.5 M. 3.25 M: completes with success (first
  # at 0.25 M), 27.5 / 116 mm, 8.7 N; every one of the original's numbers (60 / 223 mm, 20.6 N)
  # together first at 2.25 M (30.0 / 128 mm, 12.3 N).
  - name: ff_forcereg_quiet_early3
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.3, start: 500000, end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 500000, end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # explicit5_limb10 with feedforward, ff_forcereg_quiet_early3's penalty on every residual body's
  # mean wrench and the root's noise 100 -> 30 N over 0.5-1.5 M. 3.0 M (stopped): completes with
  # success (first at 0.5 M), 28.9 / 66.2 mm, 30.3 N summed over the five bodies.
  - name: explicit5_forcereg
    env: RFCHumanoid-Explicit-v0
    base: ff
    env_kwargs: {residual_bodies: [root, lfoot, rfoot, lwrist, rwrist]}
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.3, start: 500000, end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 500000, end: 1500000, bodies: [root]}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.01, end_std: 0.01, start: 0, end: 0, bodies: [lfoot, rfoot, lwrist, rwrist]}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # after_completion (log benchmarks/results/cartwheel/after_completes-s0). 2.25 M (stopped):
  # completes (first at 0.25 M, 576 mm off the reference's path), 34.2 / 322 mm, 0.4 N; the global
  # error stays at 322-640 mm.
  - name: after_completion
    env: RFCHumanoid-Implicit-v0
    base: after_completion
  # after_completion anchored on the first success (completes with every body within 0.5 m) (log
  # benchmarks/results/cartwheel/after_success-s0). 2.0 M (stopped): success first at 1.0 M,
  # 44.5 / 346 mm, 0.5 N.
  - name: after_success
    env: RFCHumanoid-Implicit-v0
    base: after_completion
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
            every: 5
            callback_after_eval:
              - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.4, start: 0, end: 100000, torque_weight: 0.1, form: magnitude, after: succeeds}
              - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 0, end: 250000, after: succeeds}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
