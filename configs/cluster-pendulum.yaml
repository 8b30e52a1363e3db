# A small cluster on Pendulum-v1: 2 actors, 1 buffer, 2 learners, the parameter owner and the
# evaluator, each its own process, over Zenoh on loopback. For trying cluster mode quickly.
mode: cluster
run:
  name: cluster-pendulum
  checkpoint_interval_updates: 1000
  log_interval_updates: 200
env:
  id: Pendulum-v1
  max_episode_steps: 200
algo:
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
topology:
  actors: 2
  buffers: 1
  learners: 2
eval:
  interval_updates: 1000
budget:
  updates: 3000
cluster:
  listen: ["tcp/127.0.0.1:7447"]
