#!/usr/bin/env bash
# The recipe levers of docs/whole-sphere.md (issue 17), one at a time: configs/sphere.json (seed 0,
# loss.symmetric = auto) on the whole-sphere data for the same 19,488 training samples (12 of its epochs: 2436
# steps of 8, validation every 4 epochs), with one change per lever. Each lever is one run of scripts/sphere.sh
# (data, carving, training, scoring on the test split) into runs/sphere[-p600]-lever-NAME/; then the table.
#   base        no change
#   pbr         half of each batch from 600 train_pbr images with rotations uniform over SO(3) (the paper's
#               real + PBR mix): data.n_real 4 + data.n_pbr 4, 6 epochs of 405 steps, validation every 2
#   crop64      64-px crops instead of 48
#   nz64        64 depth samples a ray instead of 32
#   mesh        the mesh projector instead of the carved reference
#   batch16     16 samples a step: 12 epochs of 102 steps
#   gd0.1 gd10  GD weight 0.1 or 10 instead of 1
#   noise0 noise0.1  box noise 0 or 0.1 instead of 0.05
#   lr3e-4      Adam lr 3·10⁻⁴ instead of 10⁻³
#   drops       lr ÷10 at epochs 8 and 11: sphere.json's drops (42 and 56 of 64) scaled to the 12 epochs, where
#               every other lever keeps the lr constant
# Usage: scripts/levers.sh LEVER... [-- more dprost train arguments, e.g. --max-steps 20 for a quick check].
# Two levers at once run best as two invocations with RAYON_NUM_THREADS=1 each: here one such run trains 15.5
# samples/s while the other does the same, against 21.6 samples/s for one run on both cores.
set -euo pipefail
cd "$(dirname "$0")/.."
levers=()
while (($#)) && [[ "$1" != "--" ]]; do levers+=("$1"); shift; done
(($#)) && shift
[[ ${#levers[@]} -gt 0 ]] || { sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 2; }
runs=()
for lever in "${levers[@]}"; do
  pbr=0
  case "$lever" in
    base) set_args=() ;;
    pbr) pbr=600; set_args=(data.n_real=4 data.n_pbr=4 optim.epochs=6 validation.every_epochs=2) ;;
    crop64) set_args=(data.crop_size=64) ;;
    nz64) set_args=(model.n_z=64) ;;
    mesh) set_args=(model.projector=mesh) ;;
    batch16) set_args=(data.n_real=16) ;;
    gd0.1) set_args=(loss.lambda_gd=0.1) ;;
    gd10) set_args=(loss.lambda_gd=10) ;;
    noise0) set_args=(data.box_noise=0) ;;
    noise0.1) set_args=(data.box_noise=0.1) ;;
    lr3e-4) set_args=(optim.lr=0.0003) ;;
    drops) set_args=("optim.lr_drops=[8,11]") ;;
    *) echo "levers.sh: unknown lever '$lever' (expected one of: base pbr crop64 nz64 mesh batch16 gd0.1 gd10 noise0 noise0.1 lr3e-4 drops)" >&2; exit 2 ;;
  esac
  sets=(--set optim.epochs=12)
  for s in "${set_args[@]}"; do sets+=(--set "$s"); done
  PBR=$pbr TAG=lever-$lever scripts/sphere.sh "${sets[@]}" "$@"
  data=sphere; [[ $pbr != 0 ]] && data+=-p$pbr
  runs+=("$lever=runs/$data-lever-$lever")
done
python3 scripts/lever_table.py "${runs[@]}"
