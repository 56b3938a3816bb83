#!/usr/bin/env bash
# The overfit test of docs/whole-sphere.md: can the cascade learn one object's rotations from a few views of
# the whole sphere? Synthesises `dprost synth` data with VIEWS training views per object (default 30) over the
# azimuth range AZ (default 0,360) and no PBR, carves object 1's reference, trains
# configs/experiments/overfit.json on object 1's own scene only (its views, no augmentation, no box noise),
# prints the training and validation RE per validation, then scores the `last` checkpoint in eval mode on all
# VIEWS views of that scene (training and held-out alike).
#
# Usage: scripts/overfit.sh [--views N] [--azimuth MIN,MAX] [--set key=value ...]  (--set go to dprost train)
# Outputs under exp/ (git-ignored): the data in exp/data/overfit-vN[-aMIN,MAX]/, the run in
# exp/runs/overfit-vN[-aMIN,MAX]$RUN_SUFFIX/ (replaced when it exists), its log beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
views=30
azimuth=0,360
args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --views) views="$2"; shift 2 ;;
    --azimuth) azimuth="$2"; shift 2 ;;
    --set) args+=(--set "$2"); shift 2 ;;
    *) echo "unknown argument $1 (expected --views N, --azimuth MIN,MAX or --set key=value)" >&2; exit 2 ;;
  esac
done
cargo build --release --quiet
dprost=target/release/dprost
name="overfit-v$views"
[[ "$azimuth" == 0,360 ]] || name="$name-a$azimuth"
data="exp/data/$name"
run="exp/runs/$name${RUN_SUFFIX:-}"
if [[ ! -f "$data/dprost_synth.json" ]]; then
  nice -n 5 "$dprost" synth --out "$data" --train "$views" --test 8 --pbr 0 "--azimuth=$azimuth" --seed 0
fi
# Object 1's own scene (scene 1) only: it also appears as an occluder in the other scenes.
for i in $(seq 0 $((views - 1))); do printf "01/%06d\n" $((i + 1)); done > "$data/overfit_views.txt"
{
  printf '['
  for i in $(seq 0 $((views - 1))); do
    [[ $i -gt 0 ]] && printf ','
    printf '{"im_id": %d, "inst_count": 1, "obj_id": 1, "scene_id": 1}' "$i"
  done
  printf ']\n'
} > "$data/overfit_targets.json"
if [[ ! -f "$data/references/obj_000001.safetensors" ]]; then
  nice -n 5 "$dprost" carve --dataset "$data" --obj-id 1 --split train --out "$data/references"
fi
# A fresh run each time: an earlier one of the same name is replaced.
rm -rf "$run"
mkdir -p "$(dirname "$run")"
nice -n 5 "$dprost" train --config configs/experiments/overfit.json \
  --set "data.root=$data" --set "data.reference_dir=$data/references" \
  --set "data.real.lists=[{\"file\": \"$data/overfit_views.txt\"}]" \
  --set "run.dir=$run" "${args[@]}" 2>&1 | tee "$run.log"
echo "## RE per validation ($run)"
python3 scripts/re_table.py "$run"
echo "## The last checkpoint in eval mode on all $views views of scene 1"
nice -n 5 "$dprost" eval --run "$run" --slot last --dataset "$data" --split train \
  --targets "$data/overfit_targets.json" --gt-boxes --out "$run/eval-views" > "$run/eval-views.log" 2>&1
sed -n '/^| poses/,/^$/p' "$run/eval-views/report.md"
