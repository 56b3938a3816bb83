#!/usr/bin/env bash
# Checks that training gives the same bits whatever L1 data cache the machine has. gemm sizes the blocks it
# sums a product's depth in from the L1 cache it reads off /sys/devices/system/cpu, so without dprost's depth
# chunks a CPU with another L1 rounds every convolution differently and a seeded run drifts apart. This
# trains the demo for 20 steps twice, the second time under a mount namespace whose /sys/devices/system/cpu
# says the L1 data cache is 32 KiB 8-way when it is not (else 48 KiB 12-way), and compares the losses and the
# checkpoint's weights byte for byte.
#
#   scripts/cache_geometry_check.sh    (from the repository root, after `cargo build --release`; needs root for
#                                       the mount namespace, and makes the demo data in data/demo if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/dprost
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
[ -f data/demo/dprost_synth.json ] || "$bin" synth --demo --out data/demo > /dev/null 2>&1
[ -d data/demo/references ] || "$bin" carve --dataset data/demo --all --out data/demo/references > /dev/null 2>&1

# A copy of the cpu folder's cache descriptions with the L1 data cache changed.
real=/sys/devices/system/cpu
fake=$work/cpu
l1_ways=$(cat $real/cpu0/cache/index0/ways_of_associativity)
if [ "$l1_ways" = 8 ]; then size=48K ways=12; else size=32K ways=8; fi
mkdir -p "$fake"
for f in online possible present kernel_max offline; do cat "$real/$f" > "$fake/$f" 2> /dev/null || true; done
for cpu in "$real"/cpu[0-9]*; do
    for index in "$cpu"/cache/index*; do
        dir=$fake/$(basename "$cpu")/cache/$(basename "$index")
        mkdir -p "$dir"
        for f in "$index"/*; do [ -f "$f" ] && cat "$f" > "$dir/$(basename "$f")" 2> /dev/null || true; done
        if [ "$(cat "$index/level")" = 1 ] && [ "$(cat "$index/type")" = Data ]; then
            echo "$size" > "$dir/size"
            echo "$ways" > "$dir/ways_of_associativity"
        fi
    done
done

train() {
    "$@" "$bin" train --config configs/demo.json --set "run.dir=$work/$name" --set run.log_every=5 --max-steps 20 \
        > "$work/$name.log" 2>&1
    python3 - "$work/$name/metrics.jsonl" << 'EOF'
import json, sys
steps = [m for m in map(json.loads, open(sys.argv[1])) if m.get("kind") == "train"]
print(", ".join(f"step {m['step']} loss {m['loss']!r}" for m in steps))
EOF
}
name=native
echo "L1 data cache $(cat $real/cpu0/cache/index0/size) $l1_ways-way: $(train)"
name=other
echo "L1 data cache $size $ways-way:  $(train unshare -m bash -c "mount --bind $fake $real && exec \"\$@\"" _)"
weights=checkpoints/last-00000020.weights.safetensors
if cmp -s "$work/native/$weights" "$work/other/$weights"; then
    echo "the same weights after 20 steps, byte for byte"
else
    echo "the weights differ after 20 steps" >&2
    exit 1
fi
