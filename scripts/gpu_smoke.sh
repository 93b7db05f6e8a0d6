#!/usr/bin/env bash
# The GPU path of docs/reproduce.md in a few minutes, on one machine with a CUDA GPU (a cluster node, a
# workstation): a tiny simulated dataset at the paper's 224 px (7 flights of 1 s), PRI-Net of Table I trained in
# two stages for 5 steps each with bf16 mixed precision, evaluated on the GPU, and the per-device reference that
# the planner's time estimate takes (bench/model.py). It checks the path, not the numbers.
#
#   bash scripts/gpu_smoke.sh [OUT]                     # OUT default gpu-smoke; one GPU
#   DEVICES=2 STRATEGY=ddp bash scripts/gpu_smoke.sh    # Lightning's DDP over two GPUs
#   ACCELERATOR=cpu PRECISION=32-true FLIGHTS=10 DURATION=0.3 bash scripts/gpu_smoke.sh /tmp/smoke  # no GPU
set -euo pipefail
out=${1:-gpu-smoke}
accelerator=${ACCELERATOR:-gpu}
device=${DEVICE:-$([ "$accelerator" = cpu ] && echo cpu || echo cuda)}
devices=${DEVICES:-1}
strategy=${STRATEGY:-auto}
precision=${PRECISION:-bf16-mixed}
flights=${FLIGHTS:-7}
duration=${DURATION:-1.0}
here=$(cd "$(dirname "$0")/.." && pwd)

mkdir -p "$out"
sed "s/^duration_s: .*/duration_s: $duration/" "$here/src/prinet/configs/scenarios/quick.yaml" > "$out/tiny.yaml"
prinet simulate --scenario "$out/tiny.yaml" --out "$out/data" --sequences "$flights" --no-progress
prinet preprocess --data "$out/data" --out "$out/cache" --profile paper --workers 2 --no-progress
prinet train --cache "$out/cache" --model prinet --profile paper --stages auto --max-steps 5 --fusion-max-steps 5 \
    --accelerator "$accelerator" --devices "$devices" --strategy "$strategy" --precision "$precision" \
    --out "$out/run" --no-progress
prinet evaluate --run "$out/run" --device "$device" --out "$out/eval.json"
python "$here/bench/model.py" --profiles paper --variants prinet --device "$device" --reference "$out/ref.json"
echo "gpu smoke: $out/run (trained on $accelerator x $devices, $precision), $out/eval.json, $out/ref.json"
