# The backflip (88_01 @60 fps, 101 frames; BENCHMARKS.md "Ablations: backflip"), the paper's PPO
# otherwise (zoo_configs/ppo.yml), seed 0 unless said; logs in benchmarks/results/backflip/NAME-sN.
#   python benchmarks/learn.py --ablation benchmarks/ablation_backflip.yml --only NAME --out DIR
# The original's numbers: completes from frame 0 at root-relative MPJPE <= 71 mm on a mean residual
# force <= 15.4 N, here within 5 M samples. Each variant pins the recipe it was measured with (a
# base below), so it keeps its meaning when the env's defaults or zoo_configs/ppo.yml change.
# Variants that differ only after the first completion are measured as branches: resumed from
# another variant's run at its 4.0 M milestone (its first completion; model, optimizer state and
# statistics). Results: frame 0 at the run's last evaluation, root-relative / global MPJPE and the
# mean residual force.
clip: backflip
timesteps: 5000000
seeds: [0]
recipes:
  # x1000 residual unit in a +-1 Box, kd = 0.1 kp, feedforward PD targets, 100 N of residual noise
  # throughout and no penalty on the mean residual.
  ff:
    env_kwargs: &ff_kwargs {residual_scale: 1000, residual_bound: 1, kd_ratio: 0.1, feedforward: true}
    callback:
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
      - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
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
            - &landing_noise
              rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 0, end: 250000, after: completes}
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # after_completion at twice the penalty's weight (w 0.8).
  backflip:
    env_kwargs: *ff_kwargs
    callback:
      - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
          every: 5
          callback_after_eval:
            - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.8, start: 0, end: 100000, torque_weight: 0.1, form: magnitude, after: completes}
            - *landing_noise
      - rfc_gym.sb3.callbacks.RFCTensorboardCallback
variants:
  # ff with the squared mean-residual penalty at w 0.3 (torque 0.033) and the noise 100 -> 30 N,
  # both over 0.5-1.5 M samples. 3.0 M: falls at the landing (43 of 101 frames), 24.1 / 48.4 mm,
  # 4.6 N.
  - name: squared
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.3, start: 500000, end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 500000, end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff. 3.75 M: completes (first at 3.75 M), 30 / 362 mm, 91.8 N.
  - name: ff
    env: RFCHumanoid-Implicit-v0
    base: ff
  # RFC-NoResidual under the same PPO, kd = 0.1 kp and feedforward. 5.0 M: falls at the landing
  # (43 of 101 frames), 35.6 / 101.1 mm.
  - name: noresidual
    env: RFCHumanoid-NoResidual-v0
    env_kwargs: {kd_ratio: 0.1, feedforward: true}
  # squared with the magnitude penalty w (|F| + 0.1 |T|) at w 0.15 instead of 0.3 |eta|^2 (a few
  # landing frames of 200-250 N cost what the same mean spread over the clip costs). 2.0 M
  # (stopped): falls at the landing (44 of 101 frames), 22.8 / 68.3 mm, 1.3 N.
  - name: magnitude
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.15, start: 500000, end: 1500000, torque_weight: 0.1, form: magnitude}
        - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 500000, end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # magnitude with 100 N of residual noise throughout. 2.0 M (stopped): falls at the landing (43 of
  # 101 frames), 39.9 / 67.0 mm, 0.6 N.
  - name: magnitude_loud
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.15, start: 500000, end: 1500000, torque_weight: 0.1, form: magnitude}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff until the first completion, then magnitude's penalty (w 0.15) and noise schedule, each over
  # the next 0.5 M samples. 5.0 M: completes (first at 4.0 M), 37.5 / 135 mm, 71.2 N.
  - name: ff_then_magnitude
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
            every: 5
            callback_after_eval:
              - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.15, start: 0, end: 500000, torque_weight: 0.1, form: magnitude, after: completes}
              - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 0, end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # after_completion as a branch of ff_then_magnitude's run. 5.0 M: completes with success,
  # 30.8 / 165 mm, 1.9 N.
  - name: ftm_w04
    env: RFCHumanoid-Implicit-v0
    base: after_completion
  # backflip as a branch of ff_then_magnitude's run (seed 1: of after_completion's seed-1 run at its
  # 4.25 M first completion). 5.0 M: completes, 29.5 / 243 mm, 0.3 N.
  - name: ftm_w08
    env: RFCHumanoid-Implicit-v0
    base: backflip
  # ftm_w04 anchored on the first success (completes with every body within 0.5 m) instead of the
  # first completion, as a branch of ff_then_magnitude's run. 5.0 M: completes, 31.8 / 153 mm,
  # 14.5 N.
  - name: ftm_w04_succeeds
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
  # after_completion from scratch, seeds 0 and 1. 5.0 M: completes with success (first at 4.0 /
  # 4.25 M), 28.5 / 195 mm with 3.3 N and 34.0 / 191 mm with 16.8 N.
  - name: after_completion
    env: RFCHumanoid-Implicit-v0
    base: after_completion
  # backflip from scratch, seeds 0, 1 and 2 (seed 0 is models/backflip-implicit). Completes at
  # root-relative <= 71 mm on <= 15.4 N first at 4.75 / 4.5 / 4.5 M; 5.0 M: 31.6 / 204, 41.3 / 163
  # and 37.6 / 270 mm, 0.3 N each.
  - name: backflip
    env: RFCHumanoid-Implicit-v0
    base: backflip
  # squared's schedules with their 1 M window counted from the first completion (0.25-1.25 M after
  # it), as a branch of after_completion's run. 5.0 M: completes, 34.2 / 169 mm, 31.8 N.
  - name: anchored_default
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
            every: 5
            callback_after_eval:
              - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.3, start: 250000, end: 1250000, torque_weight: 0.033, after: completes}
              - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 250000, end: 1250000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # anchored_default with the window 0-0.5 M after the first completion (branch). 5.0 M: completes,
  # 44.2 / 117 mm, 22.4 N.
  - name: anchored_fast
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
            every: 5
            callback_after_eval:
              - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.3, start: 0, end: 500000, torque_weight: 0.033, after: completes}
              - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 0, end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # anchored_default 2.5 times faster (0.1-0.5 M after the first completion) at 2.5 times the
  # weight (0.75) (branch). 5.0 M: completes, 32.1 / 90.8 mm, 6.5 N; falls at the landing at two of
  # its four evaluations after 4.0 M.
  - name: anchored_compressed
    env: RFCHumanoid-Implicit-v0
    base: ff
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback:
            every: 5
            callback_after_eval:
              - rfc_gym.sb3.schedules.ResidualMeanPenalty: {weight: 0.75, start: 100000, end: 500000, torque_weight: 0.033, after: completes}
              - rfc_gym.sb3.schedules.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, start: 100000, end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
