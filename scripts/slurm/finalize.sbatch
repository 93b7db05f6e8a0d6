#!/bin/bash
# After every share: check the parts and shards, write the cache's manifest.json.
#SBATCH --job-name=prinet-finalize
#SBATCH --time=00:30:00
set -euo pipefail
data=$1 cache=$2
prinet preprocess --data "$data" --out "$cache" --profile "${PROFILE:-paper}" --finalize --no-progress
