#!/usr/bin/env bash
# The whole-sphere config (docs/whole-sphere.md, section 4): data of the demo's sizes with views from all
# around (`dprost synth --azimuth 0,360`), all four objects carved, configs/sphere.json trained, then the
# `best` and `last` checkpoints scored on the test split from noisy GT boxes (as the demo scores). Prints
# the RE per validation and both reports' summaries. Extra arguments go to dprost train (e.g.
# --set optim.epochs=16). ELEVATION=MIN,MAX, VIEWS=N (training views per object) and PBR=N (train_pbr images,
# rotations uniform over SO(3); the real-like views stay byte-identical) change the data from the demo's 25,65,
# 150 and 0; the data and run folders then carry them in their names. TAG=NAME appends -NAME to
# the run folder's name only (e.g. TAG=off with --set loss.symmetric=off, the paper's loss), so variants on
# the same data keep their own runs.
# Outputs: data/sphere[-eMIN,MAX][-vN][-pN]/ (kept), runs/sphere[…][-TAG]/ (replaced), runs/sphere[…][-TAG]-eval-{best,last}/.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
dprost=target/release/dprost
elevation=${ELEVATION:-25,65}
views=${VIEWS:-150}
pbr=${PBR:-0}
suffix=""
[[ "$elevation" != "25,65" ]] && suffix+="-e$elevation"
[[ "$views" != "150" ]] && suffix+="-v$views"
[[ "$pbr" != "0" ]] && suffix+="-p$pbr"
data=data/sphere$suffix
run=runs/sphere$suffix${TAG:+-$TAG}
if [[ ! -f "$data/dprost_synth.json" ]]; then
  "$dprost" synth --out "$data" --train "$views" --test 40 --pbr "$pbr" --elevation "$elevation" --azimuth 0,360 --seed 0
fi
if [[ ! -f "$data/references/obj_000004.safetensors" ]]; then
  "$dprost" carve --dataset "$data" --all --split train --out "$data/references"
fi
rm -rf "$run"
mkdir -p "$(dirname "$run")"
"$dprost" train --config configs/sphere.json --set "data.root=$data" --set "data.reference_dir=$data/references" \
  --set "run.dir=$run" "$@" 2>&1 | tee "$run.log"
echo "## RE per validation ($run)"
python3 scripts/re_table.py "$run"
for slot in best last; do
  [[ -f "$run/checkpoints/$slot.json" ]] || continue
  echo "## The $slot checkpoint on the test split"
  "$dprost" eval --run "$run" --slot "$slot" --dataset "$data" --split test --gt-boxes --box-noise 0.05 \
    --out "$run-eval-$slot" > "$run-eval-$slot.log" 2>&1
  sed -n '/^| poses/,/^$/p' "$run-eval-$slot/report.md"
done
