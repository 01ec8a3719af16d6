# A lever of issue 39, tried on the GPU (benchmarks/gpu_session.sh try part): chain_precise with 30 % of step 4's
# targets drawn within 1 mm of the target region's bottom where the 4-mm distance allows (stage.target_floor_fraction;
# about 20 % of step 4's targets then lie there, against 7 % uniformly): the targets by the floor held 31-70 % of
# chain_precise's misses beyond 60 um (benchmarks/misses.py, BENCHMARKS.md session 15). Evaluation stays uniform.
# Not a shipped recipe: it becomes chain_precise if three seeds say so.
#   TRY_RECIPE=benchmarks/sweeps/chain_precise_floor.yaml bash benchmarks/gpu_session.sh OUT try:precise_floor:0
name: chain_precise_floor
chain: [stage1_sim, stage2_2d, stage3_3d, stage4_fixed_distance]
overrides:
  - stage.reward=log_progress
  - stage.reward_scale=1.0
  - stage.reward_epsilon=2.0e-5
  - ppo.lr=1.0e-3
  - ppo.gamma=0.95
  - ppo.log_std_init=-1.0
  - ppo.epochs=5
  - env.num_worlds=131072
  - ppo.rollout_steps=20
  - ppo.minibatch_size=131072
  - eval.n=1000
  - env.obs.terms=[mr_pos,target_pos,target_error,history]
  - env.obs.history=4
  - ppo.anneal_lr=true
stage_overrides:
  stage1_sim: [ppo.total_frames=26214400]
  stage2_2d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage3_3d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage4_fixed_distance: [ppo.total_frames=230686720, env.wall_contacts=false, env.num_worlds=65536,
                          ppo.minibatch_size=32768, env.start_corner_fraction=0.1, stage.target_floor_fraction=0.3]
