# robust.yaml at CPU scale: precise_cpu's step 4 (the quickstart's PPO, 4.48 M frames, learning rate annealed to 0,
# camera noise on) with the loop's delays and the MR's and coils' spread randomised per world at every reset, and
# the policy's last three actions and last three observed positions among its inputs:
# action latency 0-2 whole control periods plus 0-1 more (0 to 3 periods), MR moment x 0.65-1.1, drag x 0.9-1.7,
# each coil's field gain x 0.9-1.1. Its card's evaluation runs with the randomisation (see robust.yaml); measured
# figures in BENCHMARKS.md and the zoo's robust_cpu-s0/1/2 cards.
#   microbot train robust_cpu
name: robust_cpu
seed: 0
threads: 1
env:
  num_worlds: 128
  device: cpu
  field_model: paper
  obs_noise_std: 1.0e-5
  obs_quantum: 2.5e-5
  max_latency: 2
  start_corner_fraction: 0.1
  obs:
    terms: [mr_pos, target_pos, target_error, history, actions]
    history: 4
    action_history: 3
randomize:
  latency: [0, 2]
  action_delay: [0.0, 1.0]
  moment: [0.65, 1.1]
  drag_scale: [0.9, 1.7]
  field_gain: [0.9, 1.1]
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
