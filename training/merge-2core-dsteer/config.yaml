mode: single
run:
  name: merge-2core-dsteer
  dir: runs
  seed: 0
  device: auto
  threads: 1
  checkpoint_interval_updates: 5000
  log_interval_updates: 1000
  keep_checkpoints: 1
  progress: false
env:
  id: pabal/OnRampMerge-v0
  kwargs:
    density: medium
    safety_reward: true
    steer_rate: 0.4
    reward_weights:
      k_dsteer: -5
  eval_kwargs:
    backend: traci
  max_episode_steps: 1000
algo:
  name: dsac
  hidden_layers: 5
  hidden_units: 256
  activation: gelu
  adam_betas:
  - 0.9
  - 0.999
  actor_lr:
    start: 0.0003
    end: 0.0003
  critic_lr:
    start: 0.0003
    end: 0.0003
  alpha_lr:
    start: 0.0003
    end: 0.0003
  gamma: 0.99
  tau: 0.005
  n_step: 5
  delay: 2
  reward_scale: 5.0
  batch_size: 256
  td_bound: 10.0
  init_alpha: 1.0
  target_entropy: null
  min_std: 0.9
  precision: fp32
buffer:
  capacity: 1000000
  min_fill: 5000
  warmup_steps: 5000
  warmup_actions: policy
  demonstrator: null
  samples_per_insert: 256.0
  ratio_tolerance: 25600.0
actor:
  chunk_size: 32
learner:
  gradients_per_version: 1
owner:
  combine: sync
  rounds_in_flight: 2
  learners_per_round: 1
  publish_interval: 1
  max_staleness: null
topology:
  actors: 6
  buffers: 4
  learners: 6
eval:
  interval_updates: 5000
  episodes: 50
  best_of: 3
  first_seed: 1000000
  target_success: 0.95
budget:
  updates: 150000
  env_steps: null
cluster:
  nodes:
  - name: local
    roles:
    - owner
    - evaluator
    - buffer:*
    - learner:*
    - actor:*
  router_node: null
  listen:
  - tcp/127.0.0.1:7447
  connect: null
  tls: null
  max_restarts: 5
  restart_backoff_s: 1.0
  heartbeat_timeout_s: 5.0
  fork_workers: true
  startup_timeout_s: 120.0
  shutdown_timeout_s: 30.0
