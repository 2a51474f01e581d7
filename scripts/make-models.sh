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
S="${SOFTGPT:-.venv/bin/softgpt}"
R=(--recipe recipes/data.toml --quiet)
"$S" explore --all "${R[@]}" -o runs/data/data/interaction.h5
"$S" skeletonise runs/data/data/interaction.h5 "${R[@]}" -o runs/data/data/graphs.h5
SHARDS=()
for i in 0 1 2 3 4 5 6 7; do
  "$S" explore --all --scale 0.04375 --shard "$i/8" --seed 6 "${R[@]}" -o "runs/shards/shard$i.h5"
  SHARDS+=("runs/shards/shard$i.h5")
done
[ -f runs/shards/interaction.h5 ] || "$S" dataset merge "${SHARDS[@]}" -o runs/shards/interaction.h5
"$S" skeletonise runs/shards/interaction.h5 --model runs/data/data/graphs.skel.pt "${R[@]}" -o runs/shards/graphs.h5
"$S" pretrain runs/data/data/graphs.h5 runs/shards/graphs.h5 "${R[@]}" -o runs/wm/more.pt
FRESH=()
for n in 250 60; do
  for s in 2 3 4; do
    "$S" explore --all --samples "$n" --seed "$s" --envs 1 "${R[@]}" -o "runs/fresh/s${s}_${n}.h5"
    FRESH+=(--fresh "runs/fresh/s${s}_${n}.h5")
  done
done
"$S" export-model runs/wm/more.pt "${FRESH[@]}" "${R[@]}" -o models
