#!/bin/bash
# One share of the sequences per array task: `prinet preprocess --shard I/N` writes its shards and its part file.
#   sbatch --array=1-N preprocess.sbatch DATA CACHE N        then: prinet preprocess ... --finalize (submit.sh does)
#SBATCH --job-name=prinet-preprocess
#SBATCH --cpus-per-task=8
#SBATCH --time=02:00:00
set -euo pipefail
data=$1 cache=$2 shares=$3
prinet preprocess --data "$data" --out "$cache" --profile "${PROFILE:-paper}" --workers "$SLURM_CPUS_PER_TASK" \
    --shard "$SLURM_ARRAY_TASK_ID/$shares" --no-progress
