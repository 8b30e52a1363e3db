# The paper's training run: PABAL with 6 actors, 4 buffers and 6 learners (plus the parameter
# owner, the evaluator and the Zenoh router) on the on-ramp merge, Table 2's hyperparameters
# (the defaults in pabal/config.py) and its budget of 1,000,000 updates, evaluated as the paper
# does (best 3 of 5 deterministic episodes every 20,000 updates). Days of compute on one
# machine of many cores; on several machines, add cluster.nodes (see deploy/).
# Each update is one batch's gradients (owner.combine sync, the default; in lockstep one
# learner computes each round, learner 0 in the owner's process, and the others are spares;
# on a machine with a core per learner, owner.learners_per_round 6 splits every batch over
# all six instead). In lockstep: 2 rounds in flight learned as well as single
# mode on Pendulum but is not yet shown to on the merge env (README, "Learning parity"). The
# paper's asynchronous updates are --set owner.combine=async (the same section has why sync is
# the default).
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
owner:
  rounds_in_flight: 1
budget:
  updates: 1000000
cluster:
  listen: ["tcp/127.0.0.1:7447"]
