# Quickstart: PPO on the simulated EAS, 384 k frames (seed 0: 535 s on 2 CPU cores shared with other jobs), visibly
# learning: mean final error on 100 held-out 4-mm targets 533 +- 251 um over seeds 0, 1, 2 (370 / 408 / 822 um)
# vs ~5 200 um untrained (BENCHMARKS.md).
# Task: reach a target 4 mm away within 20 control steps (1 s), like the paper's step 4.
# Differences from the paper's settings, for speed on a CPU (all recipe values, none baked in code):
#   progress reward d_{t-1} - d_t (potential-based shaping of -d_t), lr 1e-3, gamma 0.95, initial action
#   std e^-1, 128 worlds.
name: quickstart
seed: 0
env:
  num_worlds: 128
  device: cpu
  field_model: paper
stage:
  max_steps: 20
  target: fixed_distance
  target_distance: 0.004
  reward: progress
  reward_scale: 1000.0
  terminate_on_exit: true
  exit_penalty: 10.0
ppo:
  lr: 1.0e-3
  gamma: 0.95
  log_std_init: -1.0
  rollout_steps: 20
  minibatch_size: 640
  epochs: 10
  total_frames: 384000
eval:
  n: 100
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap_steps: 40
log:
  mcap_every: 10
