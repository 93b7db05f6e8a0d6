#!/bin/bash
# The whole reproduction on a Slurm cluster (docs/experiments.md, "Experiments as jobs"):
#   scripts/slurm/submit.sh DATA CACHE OUT [SHARES]
# preprocess in SHARES array tasks, finalize, write the plan, then one array job per wave of runs (each after the
# wave before), then the gathering step. Set EXPERIMENT (default all) and PROFILE (default paper) to change them.
set -euo pipefail
data=$1 cache=$2 out=$3 shares=${4:-16}
here=$(cd "$(dirname "$0")" && pwd)
exp=${EXPERIMENT:-all} profile=${PROFILE:-paper}
pre=$(sbatch --parsable --array=1-"$shares" "$here/preprocess.sbatch" "$data" "$cache" "$shares")
fin=$(sbatch --parsable --dependency=afterok:"$pre" "$here/finalize.sbatch" "$data" "$cache")
# the plan needs the finished cache: write it from a job too, then submit the waves from its output
plan="$out/plan.json"
srun --dependency=afterok:"$fin" prinet experiment "$exp" --profile "$profile" --cache "$cache" --out "$out" \
    --plan-out "$plan" --no-progress
after=""
for wave in $(python3 -c "import json,sys; print(*sorted({t['wave'] for t in json.load(open(sys.argv[1]))['tasks']}))" "$plan"); do
    read -r first last < <(python3 -c "import json,sys; w=[t['index'] for t in json.load(open(sys.argv[1]))['tasks'] if t['wave']==int(sys.argv[2])]; print(min(w), max(w))" "$plan" "$wave")
    job=$(sbatch --parsable ${after:+--dependency=afterok:$after} --array=0-$((last - first)) \
        "$here/train.sbatch" "$plan" "$first")
    echo "wave $wave: tasks $first-$last as job $job"
    after=$job
done
sbatch ${after:+--dependency=afterok:$after} "$here/gather.sbatch" "$out" "$cache"
