# The paper's step 3 trained on the rig itself, from a policy trained in the simulation: 200-step episodes (10 s),
# 3D: targets anywhere in the ROI, ROI exit -50 and end; chain_fast's log-progress reward. One world in real time; every episode starts with the rig's
# automatic homing (the paper's PID); the coils are off while PPO updates between batches (2 episodes each).
#   microbot train rig/rig_stage3_3d --rig virtual
#   microbot train rig/rig_stage3_3d --rig /dev/ttyACM0 --cameras TOP SIDE --calibration cal.yaml
# Size: 8 000 frames (40 episodes, 20 PPO batches) ~ 7 min of rig time at 50 ms a period, homing included. The
# paper trained this step for 1e6 steps on its rig (~20-40 h with manual resets, paper-notes.md). The rig evaluation
# before and after uses the headline task (4-mm targets, 20 steps). rig/rig_chain.yaml runs it after step 1 in sim.
name: rig_stage3_3d
seed: 0
init_from: zoo:chain_fast-s0
rig:
  enabled: true
  eval_before: true
env:
  num_worlds: 1
  device: cpu
  field_model: paper
  obs_noise_std: 1.0e-5
  obs_quantum: 2.5e-5
  obs:
    terms: [mr_pos, target_pos, target_error]
stage:
  max_steps: 200
  target: uniform
  reward: log_progress
  reward_scale: 1.0
  reward_epsilon: 2.0e-5
  terminate_on_exit: true
  exit_penalty: 50.0
ppo:
  lr: 1.0e-4
  gamma: 0.95
  epochs: 10
  rollout_steps: 400
  minibatch_size: 400
  total_frames: 8000
  anneal_lr: true
  critic_warmup_frames: 51200
eval:
  n: 50
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap: false
log:
  mcap_every: 1
  checkpoint_every: 1
