#!/usr/bin/env bash
# The solver on program goals (issue #46 item 5): CEM 32 x 4 (solve's default) on the first N test goals
# of cpu-study-2's banks, bank seeds SEEDS. A test goal depends only on its bank seed and index, so a bank of
# 1 training and N test goals holds the study's first N test goals. INIT=reader starts from the goal
# reader's program, fitted on 96 training goals of the same bank seed (the study's). Resumable (softgpt
# solve keeps each goal's solution); results copied to docs/results/solve/program/cem128[-INIT][-TAG]/seedS/.
# SET="solve.noise=0.1 ..." passes recipe keys to solve (name the setting with TAG). Usage:
#   [INIT=default|reader|plan] [SEEDS="0 1 2"] [TASKS="rolling ..."] [SET=... TAG=...] bash scripts/solve-program.sh [N=8]
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-8}
SEEDS=${SEEDS:-0 1 2}
TASKS=${TASKS:-rolling cutting gathering shaping}
INIT=${INIT:-default}
S=.venv/bin/softgpt
R=recipes/cpu-study-2.toml
TRAIN=1 NAME=cem128
if [ "$INIT" != default ]; then TRAIN=96 NAME=cem128-$INIT; fi
if [ -n "${TAG:-}" ]; then NAME=$NAME-$TAG; fi
EXTRA=()
for kv in ${SET:-}; do EXTRA+=(--set "$kv"); done
for s in $SEEDS; do
  for t in $TASKS; do
    banks=runs/solve-banks$([ "$TRAIN" = 1 ] || echo "$TRAIN")/seed$s
    $S make-goals --task "$t" --recipe $R --seed "$s" --set goals.train=$TRAIN --set goals.test="$N" -o "$banks" \
      --quiet
    $S solve --task "$t" --goals "$banks/$t.h5" --recipe $R --seed "$s" --episodes "$N" --quiet --init "$INIT" \
      --set finetune.prior=default --set finetune.goal_input=embedding "${EXTRA[@]}" -o "runs/solve/program-$NAME/seed$s/$t"
    mkdir -p "docs/results/solve/program/$NAME/seed$s"
    cp "runs/solve/program-$NAME/seed$s/$t/$t.json" "docs/results/solve/program/$NAME/seed$s/$t.json"
  done
done
