# Quickstart: PPO on the simulated EAS, tuned for a CPU (MuJoCo's C engine: env.backend auto on a CPU). Task: reach a
# target 4 mm away within 20 control steps (1 s), like the paper's step 4; evaluation on 100 held-out 4-mm targets.
# 1.536 M frames (600 PPO iterations of 128 worlds x 20 steps), about what 300 s of one CPU core collects and learns
# from. Measured on 2 shared, loaded CPU cores (BENCHMARKS.md, "Learners at equal CPU time"): after 300 s of CPU time
# (1.45-1.54 M frames) 40.8 / 32.0 / 35.5 um for seeds 0 / 1 / 2, against ~5 200 um untrained; after 150 s 80 / 61 /
# 84 um. 1.28 M frames ended with one 5-10 mm miss in 100 targets on seeds 1 and 2 (means 87 / 152 um, medians 21 /
# 38 um). The zoo's quickstart-s0/1/2 are this recipe's runs (README, "Trained policies"). What makes it fast on a CPU (all recipe values, none baked in code):
#   - small networks (64 x 64 actor and critic): a gradient step costs a tenth of the paper's 128-256-256-128 nets';
#   - threads: 1 (torch's intra-op threads): two OpenMP threads on two cores that also step the simulator thrash;
#     one thread learned 4.4x the frames per CPU second here;
#   - the log-progress reward r_t = ln((d_{t-1} + eps) / (d_t + eps)) (potential-based shaping: halving the error is
#     worth the same near the target as far from it) instead of the linear progress d_{t-1} - d_t: 41 vs 199 um;
#   - lr 1e-3, gamma 0.95, initial action std e^-1, a constant learning rate (annealing it to 0 ended at 65 um).
# The policy also sees the observed target error (env.obs.terms: target_error). Off-policy learners (algo: sac, td3,
# crossq, redq) learned less in the same CPU time (benchmarks/cpu_learners.py).
name: quickstart
seed: 0
threads: 1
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
  total_frames: 1536000
eval:
  n: 100
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap_steps: 40
log:
  mcap_every: 10
