#!/usr/bin/env bash
# Remake models/ (the shipped world model and its card) from nothing: the data recipe
# (explore, skeletonise, pretrain at seed 0), fresh data from explorers started anew with other
# seeds (2, 3 and 4 at 250 contact samples per Table 1 cell, and at 60: explorers that have barely
# begun; none trained on, issue #36), then export-model, which writes the safetensors pairs,
# measures them on the test split and on each fresh file and writes models/README.md.
# Resumable: rerun the same line after a stop. About 2 h on a quiet 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
SOFTGPT="${SOFTGPT:-.venv/bin/softgpt}"
"$SOFTGPT" run recipes/data.toml -o runs/data
FRESH=()
for n in 250 60; do
  for s in 2 3 4; do
    "$SOFTGPT" explore --all --samples "$n" --seed "$s" --recipe recipes/data.toml -o "runs/fresh/s${s}_${n}.h5"
    FRESH+=(--fresh "runs/fresh/s${s}_${n}.h5")
  done
done
"$SOFTGPT" export-model runs/data/models/softgpt.pt "${FRESH[@]}" --recipe recipes/data.toml -o models
