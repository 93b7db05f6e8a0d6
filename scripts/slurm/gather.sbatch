#!/bin/bash
# The figures and report.md from the finished runs; exits 1 naming what is missing (nothing trains here).
#SBATCH --job-name=prinet-gather
#SBATCH --cpus-per-task=8
#SBATCH --time=02:00:00
set -euo pipefail
out=$1 cache=$2
prinet experiment "${EXPERIMENT:-all}" --profile "${PROFILE:-paper}" --cache "$cache" --out "$out" --gather --no-progress
