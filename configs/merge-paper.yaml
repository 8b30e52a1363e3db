# The paper's training run: PABAL with 6 actors, 4 buffers and 6 learners (plus the parameter
# owner, the evaluator and the Zenoh router) on the on-ramp merge, Table 2's hyperparameters
# (the defaults in pabal/config.py) and its budget of 1,000,000 updates, evaluated as the paper
# does (best 3 of 5 deterministic episodes every 20,000 updates). Days of compute on one
# machine of many cores; on several machines, add cluster.nodes (see deploy/).
# The learners' gradients are averaged into one update per version (owner.combine sync, the
# default); the paper's asynchronous updates are --set owner.combine=async (README, "Learning
# parity", has why sync is the default).
# The variant without r_safe:
#   pabal-launch configs/merge-paper.yaml --set env.kwargs.safety_reward=false \
#       --set run.name=merge-paper-nosafe
mode: cluster
run:
  name: merge-paper-safe
  threads: 1
env:
  id: pabal/OnRampMerge-v0
  kwargs: {density: medium, safety_reward: true}
  eval_kwargs: {backend: traci}
buffer:
  warmup_actions: policy
topology:
  actors: 6
  buffers: 4
  learners: 6
budget:
  updates: 1000000
cluster:
  listen: ["tcp/127.0.0.1:7447"]
