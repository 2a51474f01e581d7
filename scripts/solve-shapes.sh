#!/usr/bin/env bash
# The solver on imported shapes (issue #46 item 5): datasets/shapes/{star,cross,column}.obj as rolling
# goals of cpu-study-3's bank (seed 0): Adam and CEM at the same simulated episodes, CEM at 32 x 4 from the
# default program and from the zero-shot planner's actions (--init plan; then with 8 Adam steps after it,
# and at 8 generations), beside the default program and random actions; results copied to docs/results/solve/shapes/. Then what the solver must beat on the same
# shapes (BESIDE=1): the zero-shot planner and cpu-study-3's rolling policies (those runs/cpu-study-3 keeps),
# into docs/results/solve/shapes-beside/. Resumable. Usage:
#   [RUNS="adam24 cem24 cem128 cem128-plan cem128-plan-polish8 cem256-plan" (RUNS="" runs none)]
#   [SHAPES="star cross column"] [BESIDE=1] bash scripts/solve-shapes.sh
set -euo pipefail
cd "$(dirname "$0")/.."
S=.venv/bin/softgpt
R=recipes/cpu-study-3.toml
TASK=${TASK:-rolling}
RUNS=${RUNS-adam24 cem24 cem128 cem128-plan cem128-plan-polish8 cem256-plan}
SHAPES=${SHAPES:-star cross column}
bank=runs/cpu-study-3/goals/$TASK/seed0.h5
[ -f "$bank" ] || $S run $R --only "$TASK/references/0" -o runs/cpu-study-3 --quiet
for shape in $SHAPES; do
  for m in "adam24 --init default --set solve.method=adam --set solve.iterations=24" \
           "cem24 --init default --set solve.method=cem --set solve.iterations=3 --set solve.samples=8 --set solve.elites=3" \
           "cem128 --init default --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 --set solve.elites=8" \
           "cem128-plan --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 --set solve.elites=8 \
              --init plan" \
           "cem128-plan-polish8 --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 \
              --set solve.elites=8 --set solve.polish=8 --init plan" \
           "cem256-plan --set solve.method=cem --set solve.iterations=8 --set solve.samples=32 --set solve.elites=8 \
              --init plan"; do
    name=${m%% *}; sets=${m#* }
    case " $RUNS " in *" $name "*) ;; *) continue ;; esac
    # shellcheck disable=SC2086
    $S solve --task "$TASK" --goals "$bank" --recipe $R --goal "datasets/shapes/$shape.obj" --quiet \
      -o "runs/solve/shapes/$name/$shape" $sets
    mkdir -p "docs/results/solve/shapes/$name"
    cp "runs/solve/shapes/$name/$shape/$TASK.json" "docs/results/solve/shapes/$name/${shape}_$TASK.json"
  done
done
[ "${BESIDE:-0}" = 1 ] || exit 0
out=docs/results/solve/shapes-beside
for shape in $SHAPES; do
  $S plan --task "$TASK" --goals "$bank" --recipe $R --goal "datasets/shapes/$shape.obj" --quiet \
    -o "runs/solve/shapes/planner/$shape"
  mkdir -p "$out/planner"
  cp "runs/solve/shapes/planner/$shape/$TASK.json" "$out/planner/${shape}_$TASK.json"
done
imported=runs/solve/shapes/bank  # the bank with the three shapes as its imported test goals, in SHAPES' order
if [ ! -f "$imported/$TASK.h5" ]; then
  mkdir -p "$imported" && cp "$bank" "$imported/$TASK.h5.part" && mv "$imported/$TASK.h5.part" "$imported/$TASK.h5"
  $S make-goals --task "$TASK" --recipe $R $(for s in $SHAPES; do echo --from datasets/shapes/$s.obj; done) \
    -o "$imported" --quiet
fi
for policy in runs/cpu-study-3/finetune/$TASK/*/seed*/policy.pt; do
  part=$(basename "$(dirname "$(dirname "$policy")")")_$(basename "$(dirname "$policy")")
  $S evaluate --task "$TASK" --policy "$policy" --recipe $R --goals "$imported/$TASK.h5" --imported --quiet \
    -o "runs/solve/shapes/policy/$part"
  mkdir -p "$out/policy"
  cp "runs/solve/shapes/policy/$part/$TASK.json" "$out/policy/${part}_$TASK.json"
done
