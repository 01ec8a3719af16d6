"""Navigation with a policy: following trajectories, static and dynamic A*/D* Lite navigation, and the rollout log they
share."""
