# The backflip (88_01 @60 fps, 101 frames) under the recipes of issue 12 (BENCHMARKS.md "Imitation"),
# seed 0, the paper's PPO otherwise (zoo_configs/ppo.yml):
#   python benchmarks/learn.py --ablation benchmarks/ablation_backflip.yml --only NAME --out DIR
# Target 2: completes from frame 0, root-relative MPJPE <= 71 mm, mean residual <= 15.4 N, within
# 5 M samples; the no-residual baseline beside it. Logs: benchmarks/results/backflip/NAME-s0.
# Fourteenth session (2026-12-23): squared (the default recipe; run as `rfc-gym train --env
# RFCHumanoid-Implicit-v0 --clip backflip`) to 3.0 M, magnitude and magnitude_loud to 2.0 M
# (stopped: the residual near 0 and the same fall at the landing), noresidual to 3.0 M (lost with
# its machine; numbers in BENCHMARKS.md). Fifteenth session:
# ff_then_magnitude to 5 M, noresidual to 3.0 M (stopped), after_completion (the preset) to 5 M, and
# ftm_w04, ftm_w08, ftm_w04_succeeds as branches of the ff_then_magnitude run at its
# 4.0 M milestone (below); ftm_w04's callbacks are preset after_completion of zoo_configs/ppo.yml.
# Sixteenth session: noresidual resumed to 5 M; anchored_default, anchored_fast and
# anchored_compressed (one recipe for both clips, squared penalty) as branches of the
# after_completion run at its 4.0 M milestone (its first completion); after_completion with seed 1
# (as `rfc-gym train ... --preset after_completion --seed 1`, logs after_completion-s1), and ftm_w08
# with seed 1 as a branch of that run at its 4.25 M milestone (its first completion; ftm_w08-s1).
# Seventeenth session: ftm_w08 from scratch with seeds 0 and 1 (`--only ftm_w08 --seeds N`; logs
# backflip-s0 and backflip-s1, as variant backflip below, whose callbacks they are), and the backflip
# entry itself as `rfc-gym train --env RFCHumanoid-Implicit-v0 --clip backflip --seed 2` (backflip-s2).
# ff-s0 is the eleventh session's run of the ff recipe (then the default), models/backflip-implicit
# until the fifteenth session; after_completion-s0 from the fifteenth to the seventeenth.
clip: backflip
timesteps: 5000000
seeds: [0]
variants:
  # The default recipe since the twelfth session (feedforward, kd 0.1 kp, the squared penalty on the
  # mean residual at weight 0.3 and the noise 100 -> 30 N, both over 0.5-1.5 M samples), pinned.
  - name: squared
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.3, start: 500000, ramp_end: 1500000, torque_weight: 0.033}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 500000, anneal_end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The eleventh session's default: no penalty, 100 N of residual noise throughout.
  - name: ff
    env: RFCHumanoid-Implicit-v0
    preset: ff
  # The same baseline recipe without a residual (the NoResidual entry: feedforward, kd 0.1 kp).
  - name: noresidual
    env: RFCHumanoid-NoResidual-v0
  # squared with the mean penalty on the residual's length, w (|F| + 0.1 |T|) per step at w 0.15
  # (paper units), instead of 0.3 |eta|^2 (ResidualMeanPenalty form "magnitude"): a few
  # landing frames of 200-250 N cost what the same mean force spread over the clip costs, not ~20
  # times more. At 25 N its pull equals the squared form's; below, it pulls harder, above, less.
  - name: magnitude
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.15, start: 500000, ramp_end: 1500000, torque_weight: 0.1, form: magnitude}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 500000, anneal_end: 1500000}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # magnitude with the residual's exploration kept at 100 N per axis throughout (no
  # ResidualStdSchedule): a cushion of ~250 N over the 3-5 landing frames has to be found by the
  # noise, and 30 N of it changes the body's landing speed by ~0.05 m/s where ~0.4 m/s is missing.
  - name: magnitude_loud
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.15, start: 500000, ramp_end: 1500000, torque_weight: 0.1, form: magnitude}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The ff recipe until the policy first completes the clip from frame 0 (ff did at 3.75 M), then
  # magnitude's penalty and noise schedule, each over the next 0.5 M samples (after: completes,
  # rfc_gym.sb3.progress): the landing is learnt while the mean residual may grow, and the penalty
  # then charges the steady push (~80 N of the ff policy's 92 N) far more than the cushion that
  # survival needs. Not run yet.
  - name: ff_then_magnitude
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.15, start: 0, ramp_end: 500000, torque_weight: 0.1, form: magnitude, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ff_then_magnitude with a penalty strong enough for the ~1 M samples the budget leaves after the
  # first completion (4.0 M in ff_then_magnitude's run, whose penalty at w 0.15 took the residual
  # only from 104 to 71 N by 5 M): w 0.4 / 0.8 ramped in over 0.1 M samples, the noise 100 -> 30 N
  # over 0.25 M. Fifteenth session: measured as branches of ff_then_magnitude's run at its 4.0 M
  # milestone (the same policy, the first 4.0 M samples are the same recipe), BENCHMARKS.md.
  - name: ftm_w04
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.4, start: 0, ramp_end: 100000, torque_weight: 0.1, form: magnitude, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 250000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  - name: ftm_w08
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.8, start: 0, ramp_end: 100000, torque_weight: 0.1, form: magnitude, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 250000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # ftm_w04 anchored on the first evaluation that *succeeds* (completes with every body within
  # 0.5 m of the reference) instead of the first that completes: on the cartwheel the first
  # completion comes at 0.25 M samples, 576 mm off the reference's path, and a penalty from then on
  # takes the residual to ~0.5 N before the path is learnt. Measured as a branch at 4.0 M, as above.
  - name: ftm_w04_succeeds
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.4, start: 0, ramp_end: 100000, torque_weight: 0.1, form: magnitude, after: succeeds}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 250000, after: succeeds}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # Preset after_completion (ftm_w04's callbacks), trained from scratch with `rfc-gym train --env
  # RFCHumanoid-Implicit-v0 --clip backflip --preset after_completion` (fifteenth session; its
  # 5.0 M checkpoint was models/backflip-implicit until the seventeenth session).
  - name: after_completion
    env: RFCHumanoid-Implicit-v0
    preset: after_completion
  # The backflip's own entry since the seventeenth session (ftm_w08's callbacks with the eval callback
  # listed first, as under RL Zoo; the order changes nothing here: the penalty reads the evaluation
  # at the rollout's end, after it ran, and the noise schedule, which may read it one rollout late,
  # is at its start value, 100 N, at the anchor either way). Seed 0's 5.0 M checkpoint is
  # models/backflip-implicit.
  - name: backflip
    env: RFCHumanoid-Implicit-v0
    preset: backflip
  # One recipe for both clips (sixteenth session): the default's callbacks (the squared penalty on
  # the mean residual at weight 0.3, torque at 0.033, and the noise 100 -> 30 N over a 1 M-sample
  # window that opens 0.25 M samples in) with the window counted from the run's first completion
  # (after: completes) instead of from the run's start. The cartwheel's seed-0 run first completes
  # at 0.25 M samples, so there the window is the default's 0.5-1.5 M exactly; the backflip's is
  # 4.25-5.25 M. Measured as a branch of the after_completion run at its 4.0 M milestone (the
  # first completion; every after-completes recipe trains the same policy until then). Measured:
  # completes at every evaluation, but the residual only 104 -> 31.8 N by 5.0 M (target: 15.4 N).
  - name: anchored_default
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.3, start: 250000, ramp_end: 1250000, torque_weight: 0.033, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 250000, anneal_end: 1250000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # anchored_default with its window shortened to the first 0.5 M samples after the first
  # completion, so that the backflip's penalty is in full by 4.5 M of the 5 M budget. Measured:
  # completes at every evaluation, 22.4 N at 5.0 M.
  - name: anchored_fast
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.3, start: 0, ramp_end: 500000, torque_weight: 0.033, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 0, anneal_end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
  # anchored_default with its window brought forward to fit into half the samples the 5 M budget
  # leaves after the 4.0 M completion (2.5 times faster: 4.1-4.5 M) and the weight raised by the
  # same factor (0.3 x 2.5 = 0.75), so the penalty's pull summed over the ramp is the default's.
  # Measured as a branch at 4.0 M like anchored_default: falls at the landing at 4.25 and 4.75 M,
  # completes at 4.5 M (14.0 N) and 5.0 M (32.1 / 90.8 mm, 6.5 N).
  - name: anchored_compressed
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
        - rfc_gym.sb3.mean_regularizer.ResidualMeanPenalty: {weight: 0.75, start: 100000, ramp_end: 500000, torque_weight: 0.033, after: completes}
        - rfc_gym.sb3.exploration.ResidualStdSchedule: {start_std: 0.1, end_std: 0.03, anneal_start: 100000, anneal_end: 500000, after: completes}
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
