#!/bin/bash
# The paper's sweep as a Slurm job array. Each array task runs one shard of the sweep (every 8th
# trial): cogswarm reads its shard from SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and
# SLURM_ARRAY_TASK_COUNT, so the command names no shard. Every task writes into the same directory on
# the cluster's shared filesystem (trial directories are disjoint and written atomically); a job
# that starts once the whole array has succeeded writes the report:
#
#   jid=$(sbatch --parsable examples/slurm/sweep.sbatch)
#   sbatch --dependency=afterok:$jid --wrap "cogswarm report runs/sweep-paper"
#
# Re-submitting the same array resumes: complete trials are skipped.
#SBATCH --job-name=cogswarm-sweep
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --mem=2G
#SBATCH --time=01:00:00
#SBATCH --output=cogswarm-sweep-%A_%a.log
set -euo pipefail
SWEEP_DIR=${SWEEP_DIR:-runs/sweep-paper}
srun cogswarm sweep sweeps/paper.toml --engine inproc --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$SWEEP_DIR"
