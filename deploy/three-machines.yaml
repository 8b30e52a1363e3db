# One run over three machines: the learning side on one host, 3 actors on each of two others.
#
#   learner-host    Zenoh router, parameter owner, evaluator, 4 buffers, 6 learners
#   actor-host-1    actors 0-2
#   actor-host-2    actors 3-5
#
# Copy this file to every host (same contents everywhere, e.g. /etc/pabal/cluster.yaml) and
# start one launcher per host, the leader (learner-host, the first node) first:
#
#   learner-host$ pabal-launch deploy/three-machines.yaml --node learner-host
#   actor-host-1$ pabal-launch deploy/three-machines.yaml --node actor-host-1
#   actor-host-2$ pabal-launch deploy/three-machines.yaml --node actor-host-2
#
# Node names are labels, not hostnames: which machine plays which node is only the --node
# flag. The leader records metrics and checkpoints in its run.dir and stops the whole run at
# the budget; the other hosts write their processes' logs to their own run.dir.
mode: cluster
run:
  name: three-machines
  threads: 1
env:
  id: pabal/OnRampMerge-v0
  kwargs:
    density: medium
topology:
  actors: 6
  buffers: 4
  learners: 6
cluster:
  nodes:
    - name: learner-host
      roles: [owner, evaluator, "buffer:*", "learner:*"]
    - name: actor-host-1
      roles: ["actor:0-2"]
    - name: actor-host-2
      roles: ["actor:3-5"]
  # The node that runs the Zenoh router (the first node when omitted).
  router_node: learner-host
  # Where the router listens, on learner-host: every interface, TCP port 7447. To expose it on
  # one network only, name that interface's address instead, e.g. "tcp/10.0.0.1:7447".
  listen: ["tcp/0.0.0.0:7447"]
  # What every process on every host (learner-host's own included) connects to: an address of
  # learner-host that all three hosts can reach. 10.0.0.1 is a placeholder; replace it, or
  # override it per run: --set 'cluster.connect=["tcp/learner-host.example:7447"]'.
  # Hostnames work as well as addresses.
  connect: ["tcp/10.0.0.1:7447"]
  # A crashed process is restarted up to 5 times, 1 s, 2 s, 4 s, ... apart.
  max_restarts: 5
  restart_backoff_s: 1.0
  heartbeat_timeout_s: 5.0
  # On SIGINT/SIGTERM the launcher waits this long for its processes (the owner's final
  # checkpoint included) before killing them.
  shutdown_timeout_s: 30.0
