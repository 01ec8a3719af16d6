# The paper's curriculum steps 1-4 at CPU scale: each stage starts from the previous stage's final checkpoint, all trained with the quickstart's CPU settings (PPO with 64 x 64 networks, one torch
# thread, the log-progress reward, the observed target error as an input; see quickstart.yaml) and the camera noise
# of the stage files. 300 / 300 / 300 / 2 600 iterations of 128 worlds x 20 steps (0.77 / 0.77 / 0.77 / 6.66 M
# frames, 8.96 M in all), most of them for step 4, the task that is evaluated (1 000 held-out 4-mm targets).
# Its step-4-alone ablation at equal frames is ablation_cpu.yaml (8.96 M frames of step 4).
# Measured (the zoo's chain_cpu-s0/1/2; 2 CPU cores, two runs at a time, one core each): 59.2 / 37.0 / 48.3 um mean
# (48.2 +- 11.1 across seeds; medians 31.9 / 24.1 / 31.1 um) in 1 774 / 1 725 / 1 760 s (BENCHMARKS.md, session 11).
#   microbot train chain_cpu
name: chain_cpu
chain: [stage1_sim, stage2_2d, stage3_3d, stage4_fixed_distance]
overrides:
  - threads=1
  - env.device=cpu
  - env.num_worlds=128
  - env.obs.terms=[mr_pos,target_pos,target_error]
  - stage.reward=log_progress
  - stage.reward_scale=1.0
  - stage.reward_epsilon=2.0e-5
  - ppo.hidden=[64,64]
  - ppo.lr=1.0e-3
  - ppo.gamma=0.95
  - ppo.log_std_init=-1.0
  - ppo.epochs=10
  - ppo.rollout_steps=20
  - ppo.minibatch_size=640
  - eval.n=1000
  - log.mcap_every=50
stage_overrides:
  stage1_sim: [ppo.total_frames=768000]
  stage2_2d: [ppo.total_frames=768000]
  stage3_3d: [ppo.total_frames=768000]
  stage4_fixed_distance: [ppo.total_frames=6656000]
