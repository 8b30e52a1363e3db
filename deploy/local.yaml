# The paper's PABAL layout on one machine: 6 actors, 4 buffers and 6 learners, plus the
# parameter owner and the evaluator, each its own process, talking over Zenoh on loopback.
#
#   pabal-launch deploy/local.yaml                  # start everything, show progress
#   pabal-launch deploy/local.yaml --dry-run        # print the plan: processes and endpoints
#   pabal-launch deploy/local.yaml --resume         # continue from the last checkpoint
#
# Everything not set here is the paper's Table 2 (5 x 256 GELU networks, the cosine learning
# rates, 1,000,000 updates) or pabal/config.py's documented default. That is a long run; for a
# look at the machinery first, shorten it: --set budget.updates=2000.
mode: cluster
run:
  name: local-merge
  # 18 processes on one machine: one torch thread each, so they share the cores.
  threads: 1
env:
  # The on-ramp merge in SUMO; every actor and the evaluator runs its own libsumo.
  id: pabal/OnRampMerge-v0
  kwargs:
    density: medium
buffer:
  # Warm up on the untrained policy's actions: uniform ones leave the road within 3 steps.
  warmup_actions: policy
topology:
  actors: 6
  buffers: 4
  learners: 6
cluster:
  nodes:
    - name: local
      roles: [owner, evaluator, "buffer:*", "learner:*", "actor:*"]
  # The router listens on loopback only: nothing outside this machine can reach the run.
  # Port 7447 is Zenoh's default; pick another if a second run shares the machine.
  listen: ["tcp/127.0.0.1:7447"]
