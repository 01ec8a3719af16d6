"""Training, in the sim and on the rig: PPO's loop, the off-policy learners' loop, the per-batch records and scalars,
the learner choice and chains of stages."""
