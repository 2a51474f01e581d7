#!/usr/bin/env bash
# One prepared GPU check, a few minutes on one CUDA card (never run yet: no GPU has been lent).
#   1. Taichi CUDA, B = 64 scenes of the paper preset in one process: frames/s (benchmarks/gpu_frames.py).
#   2. A torch CUDA pretrain step (the world model on a tiny interaction file).
#   3. Every stage on --device cuda for a few steps: explore -> skeletonise -> pretrain -> finetune -> evaluate.
# Prints one JSON line per part to stdout (and to $OUT/gpu-check.jsonl when $OUT is set);
# exits non-zero on the first failure.   Usage: bash scripts/gpu-check.sh [workdir]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
W=${1:-$(mktemp -d)}
mkdir -p "$W"
LOG=${OUT:-$W}/gpu-check.jsonl
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | sed 's/^/# card: /'
emit() { echo "$1" | tee -a "$LOG"; }

# 1. Taichi CUDA frames/s with 64 scenes.
emit "$($PY benchmarks/gpu_frames.py --device "${DEVICE:-cuda}" --scenes "${SCENES:-64}" --preset "${PRESET:-paper}" --frames 2)"

# 3 (and 2). Every stage on cuda at tiny sizes (horizon 8: the scripted reference in evaluate needs 8 actions);
# pretrain is the torch CUDA step.
DEV=${DEVICE:-cuda}  # DEVICE=cpu runs the same script on the CPU (how it was checked)
T=(--device "$DEV" --set sim.horizon=8 --set sim.lqt_points=2 --set sim.surface_points=128 --quiet)
t0=$(date +%s.%N)
$PY -m softgpt_cli explore --tool rolling-pin --shape ball --episodes 2 -o "$W/x.h5" "${T[@]}"
$PY -m softgpt_cli skeletonise "$W/x.h5" -o "$W/g.h5" --epochs 1 --set skeleton.pretrain_epochs=0 "${T[@]}"
t1=$(date +%s.%N)
$PY -m softgpt_cli pretrain "$W/g.h5" -o "$W/m.pt" --set pretrain.steps=5 --set pretrain.valid_every=5 "${T[@]}"
t2=$(date +%s.%N)
emit "{\"part\": \"torch_cuda_pretrain\", \"steps\": 5, \"seconds\": $(echo "$t2 - $t1" | bc)}"
$PY -m softgpt_cli finetune --task rolling --model "$W/m.pt" --variant full --episodes 1 -o "$W/p.pt" \
    --set finetune.update_every=1 --set finetune.updates_per_interval=1 "${T[@]}"
$PY -m softgpt_cli evaluate --task rolling --policy "$W/p.pt" --episodes 1 -o "$W/results" "${T[@]}"
t3=$(date +%s.%N)
emit "{\"part\": \"stages_on_cuda\", \"ok\": true, \"seconds\": $(echo "$t3 - $t0" | bc)}"
