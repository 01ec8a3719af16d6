# 40 more iterations of a stage 4 on 131 072 worlds, resumed with its optimiser state (--resume keeps Adam's moments):
# the same settings, the learning rate annealed linearly to 0 over the run's 160 iterations (so it restarts at a
# quarter of 1e-3 at iteration 120 and falls to 0). Made for the earlier chain_precise (constant learning rate,
# 120 iterations; BENCHMARKS.md session 4: 55.2 -> 28.8 +- 82.5 um, median 20.6 um, 1x H100), which the one-command
# chain_precise.yaml has replaced; kept for those rows. It resumes a run whose policy sees
# [mr_pos, target_pos, target_error] (chain_fast's inputs):
#   cp -r logs/fast/4-stage4_fixed_distance logs/polish    # keep the chain's own result
#   microbot train stage4_polish --resume logs/polish
name: stage4_polish
env:
  num_worlds: 131072
  device: auto
  field_model: paper
  obs_noise_std: 1.0e-5
  obs_quantum: 2.5e-5
  obs:
    terms: [mr_pos, target_pos, target_error]
  wall_contacts: false
stage:
  max_steps: 20
  target: fixed_distance
  target_distance: 0.004
  reward: log_progress
  reward_scale: 1.0
  reward_epsilon: 2.0e-5
  terminate_on_exit: true
  exit_penalty: 10.0
ppo:
  lr: 1.0e-3
  gamma: 0.95
  log_std_init: -1.0
  epochs: 5
  rollout_steps: 20
  minibatch_size: 131072
  total_frames: 419430400
  anneal_lr: true
eval:
  n: 1000
  target: fixed_distance
  distance: 0.004
  steps: 20
