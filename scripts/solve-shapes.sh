#!/usr/bin/env bash
# The solver on imported shapes (issue #46 item 5): datasets/shapes/{star,cross,column}.obj as rolling
# goals of cpu-study-3's bank (seed 0), Adam and CEM at the same simulated episodes, beside the default
# program and random actions; results copied to docs/results/solve/shapes/. Resumable.
set -euo pipefail
cd "$(dirname "$0")/.."
S=.venv/bin/softgpt
R=recipes/cpu-study-3.toml
TASK=${TASK:-rolling}
bank=runs/cpu-study-3/goals/$TASK/seed0.h5
for shape in star cross column; do
  for m in "adam24 --set solve.method=adam --set solve.iterations=24" \
           "cem24 --set solve.method=cem --set solve.iterations=3 --set solve.samples=8 --set solve.elites=3"; do
    name=${m%% *}; sets=${m#* }
    # shellcheck disable=SC2086
    $S solve --task "$TASK" --goals "$bank" --recipe $R --goal "datasets/shapes/$shape.obj" --quiet \
      -o "runs/solve/shapes/$name/$shape" $sets
    mkdir -p "docs/results/solve/shapes/$name"
    cp "runs/solve/shapes/$name/$shape/$TASK.json" "docs/results/solve/shapes/$name/${shape}_$TASK.json"
  done
done
