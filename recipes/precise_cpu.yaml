# The paper's step 4 to tens of micrometres on a CPU: the quickstart's PPO (small networks, one torch thread, the
# log-progress reward; see quickstart.yaml) for 8.96 M frames (3 500 iterations of 128 worlds x 20 steps), with the
# camera noise of an 800-px camera on (sigma 10 um plus its 25 um pixel), evaluated on 1 000 held-out 4-mm targets
# like stage4_fixed_distance. Measured (the zoo's precise_cpu-s0/1/2, 2 shared CPU cores beside other jobs: 34-41 min
# each): 47.2 / 45.2 / 109.6 um mean, medians 26.8 / 27.0 / 25.0 um (BENCHMARKS.md, session 10). Seed 2's mean is
# held up by 15 targets in 1 000 that end 1-11 mm off, 12 of them driven out of the ROI at saturated currents from
# starts in the -x/-y corner (benchmarks/misses.py); training on without ending episodes at an ROI exit
# (stage.terminate_on_exit=false) did not help (112.7 um mean, median 61.7 um; session 11). It is also
# chain_cpu's step-4-alone ablation at equal frames.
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
  total_frames: 8960000
eval:
  n: 1000
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap_steps: 40
log:
  mcap_every: 50
