"""netcatch.training: the JAX flight model, SE(3) controller and (later) task, baselines and PPO."""
