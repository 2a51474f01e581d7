#!/usr/bin/env bash
# Issue #36's levers for the shipped world model, each measured on the same fresh explorers
# (docs/results/worldmodel/): one line that a later session reruns to continue after a stop.
#
#   bash scripts/wm-levers.sh [retrained|d4|valid|shards|more ...]     # default: all five
#
# 1. the data run (recipes/data.toml, seed 0) up to its skeletonise; the data run is not bit-identical
#    run to run (its learner thread), so the baseline is retrained on this draw (lever "retrained",
#    the shipped model's recipe) and the shipped model is measured beside it;
# 2. fresh explorers started anew: seed 5 at 250 contact samples per cell (validation: the lever is
#    chosen there, never on the test sets), seeds 2, 3, 4 at 250 and at 60 (test);
# 3. the levers, each a 15,000-step pretrain on 1 thread (WM_JOBS at a time, default 2), beside the
#    test explorers:
#    retrained  the shipped model's recipe on this data run;
#    d4      pretrain.augment = "d4" (dough and tool turned and mirrored together);
#    valid   early stopping on the seed-5 explorers (--valid), skeletonised with the run's model;
#    shards  the same volume from 8 explorers started anew (explore --shard I/8 at scale 0.35 / 8,
#            seed 6), merged, skeletonised with the run's skeleton model;
#    more    the data run and the shards together (twice the volume): the shipped model since 2026-12-24;
# 4. benchmarks/world_model_fresh.py: each model (and the shipped one) on the validation set, the
#    six test sets and the data run's test split, into docs/results/worldmodel/fresh.jsonl.
# Every step resumes; all five took 2 h 10 min on this 2-core machine (2026-12-24), mostly beside each other.
set -euo pipefail
cd "$(dirname "$0")/.."
S="${SOFTGPT:-.venv/bin/softgpt}"
P="${PYTHON:-.venv/bin/python}"
LEVERS=("${@:-retrained d4 valid shards more}")
JOBS="${WM_JOBS:-2}"
read -r -a LEVERS <<< "${LEVERS[*]}"

. scripts/data-steps.sh  # data_until_skeletonise, fresh, shards, pretrain_more: shared with make-models.sh

pretrain_lever() {
  case "$1" in
    retrained) "$S" pretrain runs/data/data/graphs.h5 --recipe recipes/data.toml --quiet -o runs/wm/retrained.pt ;;
    d4) "$S" pretrain runs/data/data/graphs.h5 --recipe recipes/data.toml --set pretrain.augment=d4 --quiet \
          -o runs/wm/d4.pt ;;
    valid) "$S" skeletonise runs/fresh/s5_250.h5 --model runs/data/data/graphs.skel.pt --recipe recipes/data.toml \
             --quiet -o runs/fresh/g_s5_250.h5
           "$S" pretrain runs/data/data/graphs.h5 --recipe recipes/data.toml --valid runs/fresh/g_s5_250.h5 --quiet \
             -o runs/wm/valid.pt ;;
    shards) shards
            "$S" pretrain runs/shards/graphs.h5 --recipe recipes/data.toml --quiet -o runs/wm/shards.pt ;;
    more) pretrain_more ;;
    *) echo "unknown lever $1 (retrained, d4, valid, shards or more)" >&2; exit 2 ;;
  esac
}

measure() {  # LABEL=PATH on validation, the test sets, and the data run's test split
  local sets=()
  for f in s2_250 s3_250 s4_250 s2_60 s3_60 s4_60; do sets+=(--data "runs/fresh/$f.h5"); done
  "$P" benchmarks/world_model_fresh.py --model "$1" --data runs/fresh/s5_250.h5 --out docs/results/worldmodel/fresh.jsonl
  "$P" benchmarks/world_model_fresh.py --model "$1" "${sets[@]}" --out docs/results/worldmodel/fresh.jsonl
  "$P" benchmarks/world_model_fresh.py --model "$1" --data runs/data/data/graphs.h5 --split test \
    --out docs/results/worldmodel/fresh.jsonl
}

# the data run beside the validation explorers; then the levers beside the test explorers
data_until_skeletonise & d=$!
fresh 5_250
wait "$d"
fresh 2_250 3_250 4_250 2_60 3_60 4_60 & f=$!
pids=()
for l in "${LEVERS[@]}"; do
  while [ "$(jobs -rp | wc -l)" -gt "$JOBS" ]; do sleep 20; done
  pretrain_lever "$l" & pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
wait "$f"
measure shipped=shipped
for l in "${LEVERS[@]}"; do measure "$l=runs/wm/$l.pt"; done
"$P" benchmarks/world_model_fresh.py --report docs/results/worldmodel/fresh.jsonl
