#!/usr/bin/env bash
# The experiment of docs/symmetric-loss.md: the demo config trained with loss.symmetric = auto and off, seeds 0
# and 1, one run after another, each evaluated on the demo test split (GT boxes with the demo's 5 % noise, the
# same boxes for every run); then the per-object table of stage-2 ADD(-S)@0.1d, ADD-S@0.1d and symmetric RE.
# Usage: scripts/symmetric_loss_experiment.sh [OUT] (default exp/). A finished run is reused, an unfinished one
# resumed, so the script can be run again after an interruption. Needs the demo data (`dprost demo` or
# `dprost synth` makes them) and python3 for the table.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-exp}
bin=${DPROST:-target/release/dprost}
[ -n "${DPROST:-}" ] || cargo build --release --quiet
mkdir -p "$out"
for seed in 0 1; do
  for mode in auto off; do
    run="$out/$mode-s$seed"
    if grep -qs '"stopped": "finished"' "$run/summary.json"; then
      echo "$run: finished, reused"
    elif [ -f "$run/config.json" ]; then
      "$bin" train --resume "$run" > "$run.log" 2>&1
    else
      "$bin" train --config configs/demo.json --set "loss.symmetric=$mode" --set "run.seed=$seed" \
        --set "run.dir=$run" > "$run.log" 2>&1
    fi
    "$bin" eval --run "$run" --dataset data/demo --split test --gt-boxes --box-noise 0.05 --seed 0 \
      --out "$out/eval-$mode-s$seed" > "$out/eval-$mode-s$seed.log" 2>&1
  done
done
python3 scripts/per_object_table.py "auto-s0=$out/eval-auto-s0" "off-s0=$out/eval-off-s0" \
  "auto-s1=$out/eval-auto-s1" "off-s1=$out/eval-off-s1"
