#!/usr/bin/env bash
# Remake models/ (the shipped world model and its card) from nothing (issue #36's choice, chosen on the
# seed-5 validation explorers, docs/results/worldmodel/):
# 1. the data recipe's explorers (recipes/data.toml, seed 0: 20,078 contact samples) and skeletonise;
# 2. as many contact samples again from 8 explorers started anew (seed 6, --shard I/8 at scale
#    0.35 / 8, so each shard begins with a fresh agent), merged, skeletonised with the same skeleton model;
# 3. one pretrain on both graph files (the data recipe's [pretrain]);
# 4. fresh data from explorers started anew with other seeds (2, 3 and 4 at 250 contact samples per
#    Table 1 cell, and at 60: explorers that have barely begun; none trained on);
# 5. export-model: the safetensors pairs, measured on each graph file's test split and on each fresh
#    file, and models/README.md.
# Resumable: rerun the same line after a stop. About 2 h on a quiet 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/data-steps.sh
data_until_skeletonise
pretrain_more
TESTS=(2_250 3_250 4_250 2_60 3_60 4_60)
fresh "${TESTS[@]}"
FRESH=()
for f in "${TESTS[@]}"; do FRESH+=(--fresh "runs/fresh/s$f.h5"); done
"$S" export-model runs/wm/more.pt "${FRESH[@]}" --recipe recipes/data.toml --quiet -o models
