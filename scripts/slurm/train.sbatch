#!/bin/bash
# One run of a plan per array task: task index = FIRST + SLURM_ARRAY_TASK_ID (submit.sh passes the wave's FIRST;
# a plan numbers its runs wave by wave). A run already finished is reused; a run another task holds is refused.
#SBATCH --job-name=prinet-run
#SBATCH --gpus=1
#SBATCH --cpus-per-task=8
#SBATCH --time=12:00:00
set -euo pipefail
plan=$1 first=$2
prinet experiment run --plan "$plan" --index $((first + SLURM_ARRAY_TASK_ID)) --accelerator gpu --devices 1 \
    --precision bf16-mixed --no-progress
