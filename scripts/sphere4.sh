#!/usr/bin/env bash
# The issue's setting at twice the demo's budget (docs/whole-sphere.md): `dprost synth --azimuth 0,360` data of
# the four built-in objects (50 training views each, the synth default; no PBR), all four carved, and
# configs/experiments/sphere4-demo16.json (the demo's config for 16 epochs, lr ÷10 at 14); prints the training
# and validation RE. Extra arguments go to dprost train (e.g. --set optim.epochs=8).
# Outputs under exp/ (git-ignored): exp/data/sphere4/, the run in exp/runs/sphere4-demo16/ (replaced).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
dprost=target/release/dprost
data=exp/data/sphere4
run=exp/runs/sphere4-demo16
if [[ ! -f "$data/dprost_synth.json" ]]; then
  nice -n 5 "$dprost" synth --out "$data" --test 8 --pbr 0 --azimuth 0,360 --seed 0
fi
if [[ ! -d "$data/references" ]]; then
  nice -n 5 "$dprost" carve --dataset "$data" --all --split train --out "$data/references"
fi
rm -rf "$run"
mkdir -p "$(dirname "$run")"
nice -n 5 "$dprost" train --config configs/experiments/sphere4-demo16.json "$@" 2>&1 | tee "$run.log"
python3 scripts/re_table.py "$run"
