#!/usr/bin/env bash
# Remake models/ (the shipped world model and its card) from nothing: the data recipe
# (explore, skeletonise, pretrain at seed 0), fresh data from an explorer started anew with
# another seed (250 contact samples per Table 1 cell, never trained on), then export-model,
# which writes the safetensors pairs, measures them on both and writes models/README.md.
# Resumable: rerun the same line after a stop. About 1.5 h on a quiet 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
SOFTGPT="${SOFTGPT:-.venv/bin/softgpt}"
"$SOFTGPT" run recipes/data.toml -o runs/data
"$SOFTGPT" explore --all --samples 250 --seed 1 --recipe recipes/data.toml -o runs/fresh/interaction.h5
"$SOFTGPT" export-model runs/data/models/softgpt.pt --fresh runs/fresh/interaction.h5 --recipe recipes/data.toml \
    -o models
