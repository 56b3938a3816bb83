#!/usr/bin/env bash
# The overfit test of docs/whole-sphere.md: can the cascade learn one object's rotations from a few views of
# the whole sphere? Synthesises `dprost synth --azimuth 0,360` data with VIEWS training views per object
# (default 30) and no PBR, carves object 1's reference, trains configs/experiments/overfit.json on object 1's
# own scene only (its views, no augmentation, no box noise), and prints the training and validation RE.
#
# Usage: scripts/overfit.sh [--views N] [--set key=value ...]   (extra --set go to dprost train)
# Outputs under exp/ (git-ignored): exp/data/overfit-vN/, the run in exp/runs/overfit-vN$RUN_SUFFIX/ (replaced
# when it exists), its log beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
views=30
args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --views) views="$2"; shift 2 ;;
    --set) args+=(--set "$2"); shift 2 ;;
    *) echo "unknown argument $1 (expected --views N or --set key=value)" >&2; exit 2 ;;
  esac
done
cargo build --release --quiet
dprost=target/release/dprost
data="exp/data/overfit-v$views"
run="exp/runs/overfit-v$views${RUN_SUFFIX:-}"
if [[ ! -f "$data/dprost_synth.json" ]]; then
  nice -n 5 "$dprost" synth --out "$data" --train "$views" --test 8 --pbr 0 --azimuth 0,360 --seed 0
fi
# Object 1's own scene (scene 1) only: it also appears as an occluder in the other scenes.
for i in $(seq 1 "$views"); do printf "01/%06d\n" "$i"; done > "$data/overfit_views.txt"
if [[ ! -f "$data/references/obj_000001.safetensors" ]]; then
  nice -n 5 "$dprost" carve --dataset "$data" --obj-id 1 --split train --out "$data/references"
fi
# A fresh run each time: an earlier one of the same name is replaced.
rm -rf "$run"
mkdir -p "$(dirname "$run")"
nice -n 5 "$dprost" train --config configs/experiments/overfit.json \
  --set "data.root=../../$data" --set "data.reference_dir=../../$data/references" \
  --set "data.real.lists=[{\"file\": \"../../$data/overfit_views.txt\"}]" \
  --set "run.dir=$run" "${args[@]}" 2>&1 | tee "$run.log"
python3 scripts/re_table.py "$run"
