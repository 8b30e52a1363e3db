# The default cluster for one machine: the paper's 6 actors, 4 buffers and 6 learners plus the
# parameter owner and the evaluator (18 processes) and the Zenoh router, on loopback.
# `make run` starts it with a budget that finishes in a few minutes on 2 cores; raise
# budget.updates (the paper: 1,000,000) for a real run.
mode: cluster
run:
  name: cluster
  checkpoint_interval_updates: 1000
  log_interval_updates: 200
env:
  id: Pendulum-v1
  max_episode_steps: 200
algo:
  # Pendulum learns in thousands of updates, not a million: smaller nets and faster rates than
  # Table 2 (configs/merge.yaml keeps the paper's).
  hidden_layers: 2
  actor_lr: {start: 1.0e-3, end: 1.0e-3}
  critic_lr: {start: 1.0e-3, end: 1.0e-3}
  alpha_lr: {start: 1.0e-3, end: 1.0e-3}
  tau: 0.005
  reward_scale: 1.0
buffer:
  capacity: 200000
  min_fill: 2000
  warmup_steps: 2000
topology:
  actors: 6
  buffers: 4
  learners: 6
eval:
  interval_updates: 1000
budget:
  updates: 5000
cluster:
  listen: ["tcp/127.0.0.1:7447"]
