# Learning check: Pendulum-v1 in single-process mode with the paper's networks
# (5 x 256 GELU). Pendulum learns in thousands of steps, so the rates are SAC's usual
# 3e-4 rather than Table 2's million-iteration schedule. Goal: evaluation return >= -200
# within 20,000 env steps (bench/pendulum_check.py).
mode: single
run:
  name: pendulum
  seed: 0
  checkpoint_interval_updates: 5000
  log_interval_updates: 500
env:
  id: Pendulum-v1
  max_episode_steps: 200
algo:
  actor_lr: {start: 3.0e-4, end: 3.0e-4}
  critic_lr: {start: 3.0e-4, end: 3.0e-4}
  alpha_lr: {start: 3.0e-4, end: 3.0e-4}
  tau: 0.005
  reward_scale: 1.0
buffer:
  capacity: 100000
  min_fill: 1000
  warmup_steps: 1000
eval:
  interval_updates: 1000
  episodes: 5
  best_of: 3
budget:
  updates: 1000000
  env_steps: 20000
