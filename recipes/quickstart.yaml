# Quickstart: PPO on the simulated EAS, 512 k frames, visibly learning. On MuJoCo's C engine (env.backend auto on a
# CPU), 2 quiet CPU cores: seed 0 in 269 s, 225 +- 134 um on 100 held-out 4-mm targets vs ~5 200 um untrained
# (three seeds: BENCHMARKS.md, "CPU quickstart"; the zoo's quickstart-s0/1/2 are these runs).
# Task: reach a target 4 mm away within 20 control steps (1 s), like the paper's step 4.
# Differences from the paper's settings, for speed on a CPU (all recipe values, none baked in code):
#   progress reward d_{t-1} - d_t (potential-based shaping of -d_t), lr 1e-3, gamma 0.95, initial action
#   std e^-1, 128 worlds; the policy also sees the observed target error (env.obs.terms: target_error).
name: quickstart
seed: 0
env:
  num_worlds: 128
  device: cpu
  field_model: paper
  obs:
    terms: [mr_pos, target_pos, target_error]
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
  total_frames: 512000
eval:
  n: 100
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap_steps: 40
log:
  mcap_every: 10
