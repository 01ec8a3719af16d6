# chain_cpu's step 4 alone at equal frames (the curriculum ablation at CPU scale; REPRODUCTION.md's ablation_cpu row):
# step 4 with chain_cpu's PPO settings (the quickstart's: small networks, one torch thread, the log-progress reward,
# a constant learning rate) for all 8.96 M of the chain's frames (3 500 iterations of 128 worlds x 20 steps), with
# the camera noise of an 800-px camera on (sigma 10 um plus its 25 um pixel), evaluated on the chain's 1 000 held-out
# 4-mm targets. Until session 12 this was precise_cpu.yaml; the zoo's ablation_cpu-s0/1/2 were trained as
# precise_cpu with these settings (2 shared CPU cores beside other jobs: 34-41 min each): 47.2 / 45.2 / 109.6 um
# mean, medians 26.8 / 27.0 / 25.0 um (BENCHMARKS.md, sessions 10-11). Seed 2's mean is held up by 15 targets in
# 1 000 that end 1-11 mm off, 12 of them driven out of the ROI from starts in the -x/-y corner (benchmarks/misses.py).
# precise_cpu.yaml now anneals the learning rate over half these frames, which removed those misses.
#   microbot train ablation_cpu
name: ablation_cpu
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
