# chain_precise for a rig nobody tuned it for: step 4 trains with the loop's delays and the MR's and coils' spread
# randomised per world at every reset, over what real rigs have, and the policy sees what it needs to act on a
# delay -- its last three actions (env.obs.terms: actions) beside the observed positions:
# - action latency 0-2 whole control periods plus a further 0-1 period (randomize.latency, randomize.action_delay):
#   0 to 3 periods in all (the realistic virtual rig's camera delay, dead time and coil lag come to ~0.9 period;
#   microbot sysid fitted 1.8 periods on a slower plant);
# - the MR's moment x 0.65-1.1, drag x 0.9-1.7, each coil's field gain x 0.9-1.1 (a cut magnet's remanence, a
#   rough body near walls, driver gains).
# Steps 1-3 are chain_precise's, undisturbed; step 4 keeps the walls' contacts (a randomised MR may reach them within
# a step: tests/test_wall_contacts.py). A run trained with randomisation is evaluated with it (its card); its error at
# zero delay and the nominal plant is `microbot eval RUN` with the randomize ranges set to null. Compare it on the virtual rig's plants with
# `microbot reproduce --only rig_plants`; measured figures in BENCHMARKS.md and the zoo's robust-s0/1/2 cards.
#   microbot train robust
name: robust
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
  - env.obs.terms=[mr_pos,target_pos,target_error,history,actions]
  - env.obs.history=4
  - env.obs.action_history=3
  - env.max_latency=2
  - ppo.anneal_lr=true
stage_overrides:
  stage1_sim: [ppo.total_frames=26214400]
  stage2_2d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage3_3d: [ppo.total_frames=26214400, env.wall_contacts=false]
  stage4_fixed_distance: [ppo.total_frames=230686720, env.num_worlds=65536,
                          ppo.minibatch_size=32768, env.start_corner_fraction=0.1,
                          "randomize.latency=[0,2]", "randomize.action_delay=[0.0,1.0]",
                          "randomize.moment=[0.65,1.1]", "randomize.drag_scale=[0.9,1.7]",
                          "randomize.field_gain=[0.9,1.1]"]
