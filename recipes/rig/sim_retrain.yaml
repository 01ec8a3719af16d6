# The other half of the sim-to-real loop: retrain a policy in the simulation with what `microbot sysid` fitted to
# the rig's own logs (moment, drag, coil gains, the loop's delay), then take it back to the rig.
#   microbot sysid RUN/rollouts/rig_before.mcap --out fit          # the rig's episodes (a rig run keeps its first ones)
#   microbot train rig/sim_retrain --with fit/sysid.yaml init_from=zoo:chain_fast-s0
#   microbot eval logs/sim_retrain-<time> --rig virtual            # back on the rig
# Step 4 (4-mm targets, 20 steps, chain_fast's reward) from the policy, its critic fitted first; sized for 2 CPU
# cores (128 worlds, 512 k frames: ~5 min with MuJoCo's C engine). No rig time: the rig was used only for the log.
name: sim_retrain
seed: 0
init_from: zoo:chain_fast-s0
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
  lr: 1.0e-4
  gamma: 0.95
  epochs: 10
  rollout_steps: 20
  minibatch_size: 640
  total_frames: 512000
  anneal_lr: true
  critic_warmup_frames: 51200
eval:
  n: 200
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap: false
log:
  mcap_every: 20
