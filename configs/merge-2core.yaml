# The merge policy as trained on a 2-core machine: the distributed runtime with one actor, one
# buffer and one learner (plus the parameter owner, the evaluator and the Zenoh router; six
# processes), on loopback. Where this file differs from Table 2 it is because the budget is a
# few percent of the paper's million updates:
#   - learning rates 3e-4 held constant and tau = 0.005 (Table 2's rates, annealed over 1e6
#     updates, barely move the policy in 1e5);
#   - 5,000 warm-up steps instead of 10,000, sampled from the untrained policy (uniform random
#     actions leave the road within three steps on average; the untrained policy's, in ten);
#   - bf16 autocast on the learner, weights broadcast every 4 updates and up to 4 gradients
#     per weight version: 42.6 against 28.4 updates/s with fp32 and every-update broadcasts.
# Trains the policy with the safety reward; the other variant:
#   pabal-launch configs/merge-2core.yaml --set env.kwargs.safety_reward=false \
#       --set run.name=merge-2core-nosafe
mode: cluster
run:
  name: merge-2core-safe
  threads: 1
  checkpoint_interval_updates: 5000
  log_interval_updates: 1000
env:
  id: pabal/OnRampMerge-v0
  kwargs: {density: medium, safety_reward: true}
  eval_kwargs: {backend: traci}
algo:
  actor_lr: {start: 3.0e-4, end: 3.0e-4}
  critic_lr: {start: 3.0e-4, end: 3.0e-4}
  alpha_lr: {start: 3.0e-4, end: 3.0e-4}
  tau: 0.005
  precision: bf16
buffer:
  capacity: 1000000
  min_fill: 5000
  warmup_steps: 5000
  warmup_actions: policy
learner:
  gradients_per_version: 4
owner:
  publish_interval: 4
topology:
  actors: 1
  buffers: 1
  learners: 1
eval:
  interval_updates: 5000
budget:
  updates: 60000
cluster:
  listen: ["tcp/127.0.0.1:7461"]
