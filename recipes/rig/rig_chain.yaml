# The paper's method end to end: step 1 in simulation, steps 2-4 on the rig (its Algorithm 1), each stage from the
# previous stage's final weights.
#   microbot train rig/rig_chain --rig virtual
#   microbot train rig/rig_chain --rig /dev/ttyACM0 --cameras TOP SIDE --calibration cal.yaml
# Step 1 is sized for one GPU (chain_fast's: 131 072 worlds, 26 M frames, ~20 s on an H100); on a CPU give it
# fewer, e.g. `stage_overrides` below or a chain of your own. Steps 2-4 on the rig take ~7 + 7 + 12 min of rig time.
name: rig_chain
chain: [stage1_sim, rig/rig_stage2_2d, rig/rig_stage3_3d, rig/rig_stage4_fixed_distance]
overrides:
  - env.obs.terms=[mr_pos,target_pos,target_error]
stage_overrides:
  stage1_sim: [stage.reward=log_progress, stage.reward_scale=1.0, stage.reward_epsilon=2.0e-5, ppo.lr=1.0e-3,
               ppo.gamma=0.95, ppo.log_std_init=-1.0, ppo.epochs=5, env.num_worlds=131072, ppo.rollout_steps=20,
               ppo.minibatch_size=131072, ppo.anneal_lr=true, ppo.total_frames=26214400]
