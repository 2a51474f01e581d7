# The data steps of the shipped world model, sourced by scripts/make-models.sh and scripts/wm-levers.sh
# (from the repository root, with S the softgpt command). Every step resumes.
S="${S:-${SOFTGPT:-.venv/bin/softgpt}}"
mkdir -p runs/fresh runs/shards runs/wm

data_until_skeletonise() {
  # the run's stages, explore and skeletonise, without its pretrain
  "$S" explore --all --recipe recipes/data.toml --quiet -o runs/data/data/interaction.h5
  "$S" skeletonise runs/data/data/interaction.h5 --recipe recipes/data.toml --quiet -o runs/data/data/graphs.h5
}

fresh() {  # fresh SEED_SAMPLES ...
  for f in "$@"; do
    "$S" explore --all --samples "${f#*_}" --seed "${f%_*}" --recipe recipes/data.toml --envs 1 --quiet \
      -o "runs/fresh/s$f.h5"
  done
}

shards() {  # one at a time (the shards and more levers both need them): the second waits, then resumes
  (
  flock 9
  local parts=()
  for i in 0 1 2 3 4 5 6 7; do
    "$S" explore --all --scale 0.04375 --shard "$i/8" --seed 6 --recipe recipes/data.toml --quiet \
      -o "runs/shards/shard$i.h5"
    parts+=("runs/shards/shard$i.h5")
  done
  [ -f runs/shards/interaction.h5 ] || "$S" dataset merge "${parts[@]}" -o runs/shards/interaction.h5
  "$S" skeletonise runs/shards/interaction.h5 --model runs/data/data/graphs.skel.pt --recipe recipes/data.toml \
    --quiet -o runs/shards/graphs.h5
  ) 9>runs/shards/.make.lock
}

pretrain_more() {  # the shipped model's pretrain: the data run and the shards together
  shards
  "$S" pretrain runs/data/data/graphs.h5 runs/shards/graphs.h5 --recipe recipes/data.toml --quiet -o runs/wm/more.pt
}
