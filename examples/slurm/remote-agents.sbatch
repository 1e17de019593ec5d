#!/bin/bash
# One run of 240 robots over 4 nodes: the world and robots 0-59 on the first node, robots 60-239
# as remote agents, 60 per node, joined to the world over Zenoh with mutual TLS. Each node runs
# one `srun` step: task 0 is `cogswarm run --remote`, tasks 1-3 are `cogswarm agents` for their
# range. The certificates live on the shared filesystem (CERTS): ca.pem, world.pem/world.key
# whose subjectAltName names the first node's address, agent.pem/agent.key (docs/architecture.md,
# "Beyond one host"). The run's secret is drawn once here and reaches every task through the
# environment, never on a command line.
#
#   sbatch examples/slurm/remote-agents.sbatch
#SBATCH --job-name=cogswarm-remote
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=16
#SBATCH --time=01:00:00
#SBATCH --output=cogswarm-remote-%j.log
set -euo pipefail
CERTS=${CERTS:-$HOME/cogswarm-certs}
PORT=${PORT:-7447}
RUN_ID=slurm-${SLURM_JOB_ID}
OUT=${OUT:-runs/remote-${SLURM_JOB_ID}}
COGSWARM_RUN_SECRET=$(od -An -N8 -tu8 /dev/urandom | tr -d ' ')
export COGSWARM_RUN_SECRET
WORLD_NODE=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n1)
WORLD_ADDR=$(getent ahostsv4 "$WORLD_NODE" | awk 'NR == 1 { print $1 }')
TLS_WORLD=(--tls-ca "$CERTS/ca.pem" --tls-cert "$CERTS/world.pem" --tls-key "$CERTS/world.key")
TLS_AGENT=(--tls-ca "$CERTS/ca.pem" --tls-cert "$CERTS/agent.pem" --tls-key "$CERTS/agent.key")

srun --nodes=1 --ntasks=1 --nodelist="$WORLD_NODE" \
    cogswarm run --robots 240 --run-id "$RUN_ID" --remote 60-239 \
    --listen "tls/$WORLD_ADDR:$PORT" "${TLS_WORLD[@]}" --out "$OUT" &
world=$!
i=0
for node in $(scontrol show hostnames "$SLURM_JOB_NODELIST" | tail -n +2); do
    first=$((60 + 60 * i)); last=$((first + 59)); i=$((i + 1))
    srun --nodes=1 --ntasks=1 --nodelist="$node" \
        cogswarm agents --run-id "$RUN_ID" --robots "$first-$last" \
        --connect "tls/$WORLD_ADDR:$PORT" "${TLS_AGENT[@]}" \
        --log-dir "$OUT/remote-logs/$node" --checkpoint-dir "/tmp/cogswarm-ckpt-$RUN_ID" &
done
wait "$world"
wait
