#!/usr/bin/env bash
# The solver against sampling at equal cost (issue #46 item 5), on cpu-study-3's perturbed goals (bank
# seed 0, the first N test goals per task): Adam through the twin and CEM on the simulator at the
# same simulated episodes per goal, and CEM at the issue's 32 x 4, all from the default program; last,
# CEM 32 x 4 from the goal reader's program at the narrower spread (solve.noise 0.1) that won on program
# goals, and at the spread measured on the bank's training goals (solve.spread = "measured"), then with 8
# steps of Adam through the twin after it (solve.polish = 8), and the same at 8 generations (256 episodes);
# and CEM 32 x 4 at the measured spread, and from the default program, with the 8 best so far kept in each
# generation's elites (solve.keep).
# Resumable (softgpt solve keeps each goal's solution); results copied to docs/results/solve/perturbed/.
# Usage (RUNS="" runs none; the default runs all but the last three):
#   [RUNS="adam24 cem24 cem128 cem128-reader-noise0.1 cem128-reader-measured cem128-reader-measured-polish8
#          cem256-reader-measured-polish8 cem128-reader-measured-keep8 cem128-keep8"]
#   bash scripts/solve-study.sh [N=4] [TASKS="rolling ..."]
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-4}
TASKS=${TASKS:-rolling cutting gathering shaping}
RUNS=${RUNS-adam24 cem24 cem128 cem128-reader-noise0.1 cem128-reader-measured cem128-reader-measured-polish8}
S=.venv/bin/softgpt
R=recipes/cpu-study-3.toml
run() {  # NAME then --set options
  local name=$1; shift
  case " $RUNS " in *" $name "*) ;; *) return 0 ;; esac
  for t in $TASKS; do
    bank=runs/cpu-study-3/goals/$t/seed0.h5
    [ -f "$bank" ] || $S run $R --only "$t/references/0" -o runs/cpu-study-3 --quiet
    $S solve --task "$t" --goals "$bank" --recipe $R --episodes "$N" --quiet -o "runs/solve/$name/$t" "$@"
    mkdir -p "docs/results/solve/perturbed/$name"
    cp "runs/solve/$name/$t/$t.json" "docs/results/solve/perturbed/$name/$t.json"
  done
}
run adam24 --init default --set solve.method=adam --set solve.iterations=24 --set solve.lr=0.1
run cem24 --init default --set solve.method=cem --set solve.iterations=3 --set solve.samples=8 --set solve.elites=3
run cem128 --init default --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 --set solve.elites=8
run cem128-reader-noise0.1 --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 --set solve.elites=8 \
  --init reader --set solve.noise=0.1
run cem128-reader-measured --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 --set solve.elites=8 \
  --init reader --set solve.spread=measured
run cem128-reader-measured-polish8 --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 \
  --set solve.elites=8 --init reader --set solve.spread=measured --set solve.polish=8
run cem256-reader-measured-polish8 --set solve.method=cem --set solve.iterations=8 --set solve.samples=32 \
  --set solve.elites=8 --init reader --set solve.spread=measured --set solve.polish=8
run cem128-reader-measured-keep8 --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 \
  --set solve.elites=8 --init reader --set solve.spread=measured --set solve.keep=8
run cem128-keep8 --init default --set solve.method=cem --set solve.iterations=4 --set solve.samples=32 \
  --set solve.elites=8 --set solve.keep=8
