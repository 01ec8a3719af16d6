# The paper's step 4 trained on the rig itself (its Algorithm 1, "RL agent training in EAS (steps 2-4)"), from a
# policy trained in the simulation: 20-step episodes to targets 4 mm from where homing left the MR, log-progress
# reward and ROI exit -10 and end, as chain_fast's step 4. One world in real time: every episode starts with the
# rig's automatic homing (the paper's PID); the coils are off while PPO updates between batches.
#   microbot train rig/rig_stage4_fixed_distance --rig virtual                   # a virtual rig (realistic mismatch)
#   microbot train rig/rig_stage4_fixed_distance --rig /dev/ttyACM0 --cameras TOP SIDE --calibration cal.yaml
# Size: 10 240 frames (512 episodes, 32 PPO batches of 16 episodes) ~ 12 min of rig time at 50 ms a period,
# homing included (BENCHMARKS.md, "Training on the rig"); the same on a real rig's clock.
# The critic is fitted first in the starting policy's own simulated world (no rig time): a zoo entry has none.
name: rig_stage4_fixed_distance
seed: 0
init_from: zoo:chain_fast-s0
rig:
  enabled: true
  eval_before: true
# the simulated world of the starting policy: where the fresh critic is fitted, and what the policy observes
env:
  num_worlds: 1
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
  lr: 1.0e-4
  gamma: 0.95
  epochs: 10
  rollout_steps: 320
  minibatch_size: 320
  total_frames: 10240
  anneal_lr: true
  critic_warmup_frames: 40960
eval:
  n: 50
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap: false
log:
  mcap_every: 1
  checkpoint_every: 1
