# chain_fast's curriculum (steps 1-4, log-progress reward, target-error input, learning rate annealed over each
# stage) with what its misses and its floor asked for, all in one command (it replaces the earlier chain_precise,
# which needed a second, resumed polish run, stage4_polish.yaml, to reach 28.8 um):
# - step 4 on 65 536 worlds with 32 768-sample minibatches: twice chain_fast's PPO iterations and four times its
#   gradient steps for the same frames (the lever measured on 1x H100: 32 768 worlds gave a 15.3 um median where
#   chain_fast has 29.8, but ran 360 s);
# - the policy sees the last three observed positions (env.obs.terms: history, env.obs.history=4) beside the newest:
#   the camera's noise (sigma 10 um plus its 25 um pixel) is the floor of a policy that sees one frame;
# - 10 % of step 4's starts in the ROI's corner cubes (env.start_corner_fraction, 2 mm edge): the starts behind the
#   millimetre misses (benchmarks/misses.py: corner starts driven out of the ROI), rare among uniform starts (1.6 %);
#   evaluation's starts stay uniform.
# Measured: see BENCHMARKS.md (session 13) and the zoo's chain_precise-s0/1/2 cards.
#   microbot train chain_precise
name: chain_precise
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
# Stages 2-4 end an episode when the MR leaves the ROI, before it can reach the container's walls or the oil
# surface (tests/test_wall_contacts.py), so they train without those contacts; evaluation runs in the full scene.
stage_overrides:
  stage1_sim: [ppo.total_frames=26214400]
  stage2_2d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage3_3d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage4_fixed_distance: [ppo.total_frames=230686720, env.wall_contacts=false, env.num_worlds=65536,
                          ppo.minibatch_size=32768, env.start_corner_fraction=0.1]
