# Single-process DSAC on the on-ramp merge env with the paper's hyperparameters (Table 2).
# The evaluator's env uses TraCI, since libsumo runs one simulation per process.
# For the paper's budget use the cluster (deploy/local.yaml); this file is for one process.
mode: single
run:
  name: merge-single
  checkpoint_interval_updates: 10000
  log_interval_updates: 1000
env:
  id: pabal/OnRampMerge-v0
  kwargs: {density: medium, safety_reward: true}
  eval_kwargs: {backend: traci}
buffer:
  # Warm up on the untrained policy's actions: uniform ones leave the road within 3 steps.
  warmup_actions: policy
eval:
  interval_updates: 20000
budget:
  updates: 1000000
