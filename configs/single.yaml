# Single-process mode on Pendulum-v1: one actor, buffer, learner, parameter owner and
# evaluator in one process. Finishes in a few minutes on 2 CPU cores.
mode: single
run:
  name: single-pendulum
  seed: 0
  checkpoint_interval_updates: 2000
  log_interval_updates: 500
env:
  id: Pendulum-v1
  max_episode_steps: 200
algo:
  # Pendulum learns in thousands of steps, not a million: faster rates than Table 2.
  hidden_layers: 2
  actor_lr: {start: 1.0e-3, end: 1.0e-3}
  critic_lr: {start: 1.0e-3, end: 1.0e-3}
  alpha_lr: {start: 1.0e-3, end: 1.0e-3}
  tau: 0.005
  reward_scale: 1.0
buffer:
  capacity: 100000
  min_fill: 1000
  warmup_steps: 1000
eval:
  interval_updates: 2000
  episodes: 5
  best_of: 3
budget:
  updates: 1000000
  env_steps: 10000
