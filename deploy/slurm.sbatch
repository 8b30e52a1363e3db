#!/usr/bin/env bash
# One PABAL run on a Slurm allocation: srun starts one launcher per allocated node, and each
# plays the cluster node named for its SLURM_NODEID.
#
#   sbatch deploy/slurm.sbatch                            # deploy/three-machines.yaml, 3 nodes
#   CLUSTER=my.yaml PABAL_NODES="lead a b c" sbatch --nodes=4 deploy/slurm.sbatch
#   PABAL_ARGS=--resume sbatch deploy/slurm.sbatch        # continue the run from its checkpoint
#
# Submit from the checkout (its .venv, or PABAL_VENV, holds pabal); relative paths, run.dir
# included, resolve against it, so use a directory that every node sees.
#SBATCH --job-name=pabal
#SBATCH --nodes=3
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=8
#SBATCH --time=24:00:00
#SBATCH --output=pabal-%j.out
# SIGINT to every launcher 5 minutes before the time limit: they stop their processes and the
# parameter owner writes a final checkpoint (resume with PABAL_ARGS=--resume).
#SBATCH --signal=INT@300
set -euo pipefail
cd "${SLURM_SUBMIT_DIR:-.}"

CLUSTER=${CLUSTER:-deploy/three-machines.yaml}
# The cluster node of each allocated node, in SLURM_NODEID order. The first allocated node runs
# the first name, which must be the cluster's router_node (the leader).
PABAL_NODES=${PABAL_NODES:-"learner-host actor-host-1 actor-host-2"}
PABAL_PORT=${PABAL_PORT:-7447}
PABAL_ARGS=${PABAL_ARGS:-}
PATH="${PABAL_VENV:-$PWD/.venv}/bin:$PATH"

read -ra names <<< "$PABAL_NODES"
if (( ${#names[@]} != SLURM_JOB_NUM_NODES )); then
  echo "PABAL_NODES names ${#names[@]} nodes; the job has $SLURM_JOB_NUM_NODES" >&2
  exit 2
fi
# The leader's router listens on every interface of the first node; every process connects to
# that node by hostname, whatever cluster.connect says in the file.
mapfile -t hosts < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
LEADER_HOST=${hosts[0]}
export CLUSTER PABAL_NODES PABAL_PORT PABAL_ARGS PATH LEADER_HOST

# Single quotes: each task expands SLURM_NODEID for itself.
# shellcheck disable=SC2016,SC2086
srun --nodes="$SLURM_JOB_NUM_NODES" --ntasks-per-node=1 bash -c '
  read -ra names <<< "$PABAL_NODES"
  exec pabal-launch "$CLUSTER" --node "${names[$SLURM_NODEID]}" \
    --set "cluster.listen=[\"tcp/0.0.0.0:$PABAL_PORT\"]" \
    --set "cluster.connect=[\"tcp/$LEADER_HOST:$PABAL_PORT\"]" $PABAL_ARGS
'
