# Fine-tuning on the rig with an off-policy learner (issue 40): TD3+BC (TorchRL's TD3BCLoss) from a policy trained
# in the simulation, RLPD-style. Before any rig time, the starting policy's own transitions in its nominal simulation
# fill a prior buffer and the fresh, layer-normed critics are pretrained on them (the actor held fixed); on the rig,
# one 20-step episode per batch (homing first), the coils off while the learner takes its gradient steps (utd per
# frame), every minibatch half prior, half rig. The policy also sees its last two commands (the `actions` term:
# the currents still acting through the loop's delay); the starting policy's weights for them start at 0, so it
# begins as it was trained. The critics learn the rig alone for the first 3 000 frames (150 episodes); then the
# actor moves, at a tenth of the critics' rate, held to the actions it has taken by a strong cloning term and to
# its starting weights by an L2-SP anchor (without it the error doubled at the actor's first step).
#   microbot train rig/rig_offpolicy --rig virtual                                    # a virtual rig (realistic)
#   microbot train rig/rig_offpolicy --rig /dev/ttyACM0 --cameras TOP SIDE --calibration cal.yaml
# Size: 18 000 frames (900 episodes): ~24 min of rig time at 50 ms a period with homing (measured: 8 500 frames
# in 11.2 min); the issue's 15 minutes end near frame 11 400. Measured on the virtual rig and on a fast proxy of
# it, this recipe holds the starting policy's error but does not yet lower it (BENCHMARKS.md, session 14).
name: rig_offpolicy
seed: 0
init_from: zoo:chain_fast-s0
algo: td3bc
threads: 1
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
    terms: [mr_pos, target_pos, target_error, actions]
    action_history: 2
stage:
  max_steps: 20
  target: fixed_distance
  target_distance: 0.004
  reward: log_progress
  reward_scale: 1.0
  reward_epsilon: 2.0e-5
  terminate_on_exit: true
  exit_penalty: 10.0
offpolicy:
  lr: 3.0e-4
  actor_lr: 3.0e-5
  actor_start_frames: 3000
  actor_anchor: 3.0
  gamma: 0.95
  batch_size: 256
  utd: 1
  buffer_size: 100000
  init_random_frames: 0
  steps_per_batch: 20
  total_frames: 18000
  critic_layer_norm: true
  exploration_noise: 0.02
  policy_noise: 0.1
  noise_clip: 0.2
  policy_delay: 2
  bc_alpha: 0.1
  prior_frames: 20000
  prior_worlds: 32
  prior_fraction: 0.5
  critic_pretrain_steps: 3000
eval:
  n: 50
  target: fixed_distance
  distance: 0.004
  steps: 20
  heatmap: false
log:
  mcap_every: 1
  checkpoint_every: 5
