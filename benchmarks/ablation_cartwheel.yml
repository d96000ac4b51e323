# Residual exploration on the cartwheel (BENCHMARKS.md "Imitation"): one change per variant, the
# paper's PPO otherwise (zoo_configs/ppo.yml), seed 0.
#   python benchmarks/learn.py --ablation benchmarks/ablation_cartwheel.yml --out DIR
# Measured runs (2026-12-15): scale1000 5 M samples, paper-std 1.75 M, anneal 3 M (stopped for time).
clip: cartwheel
timesteps: 5000000
seeds: [0]
variants:
  # The shipped policy's recipe: x1000 unit in a +-1 Box, std 0.1 everywhere (100 N of residual noise).
  - name: scale1000
    env: RFCHumanoid-Implicit-v0
    preset: scale1000
  # The paper's unit and exploration: x100 in a +-10 Box, std 0.1 everywhere (10 N of residual noise).
  - name: paper-std
    env: RFCHumanoid-Implicit-v0
    recipe:
      callback:
        - rfc_gym.sb3.callbacks.RFCTensorboardCallback
        - rfc_gym.sb3.eval_callback.ImitationEvalCallback: {every: 5}
  # The default: x100 in a +-10 Box, residual std 1.0 (100 N) to 1 M samples, annealed to 0.1 by 3 M.
  - name: anneal
    env: RFCHumanoid-Implicit-v0
