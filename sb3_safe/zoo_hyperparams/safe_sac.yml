# SafeSAC (sb3_safe) on the simulated Minitaur with this project's training settings: those of
# `python -m train.train --tasks 1 --algo safe_sac` (one forward policy), 2 gradient steps per control step.
# tests/test_zoo.py checks that they agree with train.train's.
MinitaurReal-v0:
  n_timesteps: 60000
  policy: 'MlpPolicy'
  learning_starts: 1000
  batch_size: 256
  buffer_size: 60000
  train_freq: 1
  gradient_steps: 2
  policy_kwargs: "dict(net_arch=[256, 256])"
  env_kwargs:
    terrain: flat
    workspace: large
    task: forward
    reward_scale: 20.0
    drift_weight: 1.0
    boundary_margin: 0.2
    boundary_stopping_s: 0.3
    edge_halt_s: 1.0
    edge_tolerance_m: 0.01
    band_tolerance_m: 0.005
    edge_walk_in_s: 4.0
    edge_walk_in_m: 0.05
    edge_walk_in_widens: false
    episode_duration_s: 2.5
