# The paper's step 4 to tens of micrometres on a CPU: the quickstart's PPO (small networks, one torch thread, the
# log-progress reward; see quickstart.yaml) for 4.48 M frames (1 750 iterations of 128 worlds x 20 steps) with the
# learning rate annealed linearly from 1e-3 to 0, the camera noise of an 800-px camera on (sigma 10 um plus its
# 25 um pixel), evaluated on 1 000 held-out 4-mm targets like stage4_fixed_distance. Measured (the zoo's
# precise_cpu-s0/1/2, BENCHMARKS.md session 12; 2 CPU cores, two runs at a time, one core each): 42.9 / 35.1 / 33.9 um
# mean (37.3 +- 4.9 across seeds), medians 33.5 / 25.7 / 24.8 um, no target ending 1 mm off, in 875-950 s each.
# Why annealing: at a constant 1e-3 the training error stops falling after ~2 M frames and wanders (seed 2 ended
# at 225 um of training error after 47 um at 2.7 M frames); 8.96 M frames at a constant rate (now ablation_cpu.yaml)
# gave 47.2 / 45.2 / 109.6 um, seed 2 with 15 misses of 1-11 mm. A larger exit penalty (stage.exit_penalty=50 with
# the annealing) made it worse: 112.7 um on seed 2.
#   microbot train precise_cpu
name: precise_cpu
seed: 0
threads: 1
env:
  num_worlds: 128
  device: cpu
  field_model: paper
  obs_noise_std: 1.0e-5
  obs_quantum: 2.5e-5
  obs:
    terms: [mr_pos, target_pos, target_error]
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
  hidden: [64, 64]
  rollout_steps: 20
  minibatch_size: 640
  epochs: 10
  anneal_lr: true
  total_frames: 4480000
eval:
  n: 1000
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap_steps: 40
log:
  mcap_every: 50
