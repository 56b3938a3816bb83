#!/usr/bin/env bash
# The GPU check, in two halves, and the environment of a `--features cuda` build.
#
#   eval "$(scripts/gpu_check.sh env)"  sets up (once) and exports what `cargo build --features cuda` needs
#                                      on a machine without the CUDA toolkit or driver; executables built so
#                                      also run there (every CUDA call answers "no device").
#   scripts/gpu_check.sh build [DIR]   on a machine without a GPU (or with one): builds the `--features cuda`
#                                      binaries — dprost, the test executable, the ops/train_step/train_pipeline
#                                      benchmarks — stripped, as one xz archive, into DIR (default
#                                      target/gpu-check, about 15 MB) with what they need to run (this script,
#                                      the PyTorch baseline, the test fixtures, the configs), after
#                                      assembling the kernels' PTX for sm_$CUDA_COMPUTE_CAP with ptxas (the
#                                      report of each kernel's registers and spills is DIR/ptxas.txt).
#                                      With DPROST_AUTHORS and PYTORCH3D naming checkouts of the authors'
#                                      repository (github parkjaewoo0611/DProST) and of pytorch3d, their Python
#                                      sources come too (DIR/official, under 1 MB), for the authors' step.
#                                      Brings nvcc 13.0 and the CUDA 13.0 libraries from PyPI into
#                                      target/cuda-tools (once) and links against a stand-in for the driver
#                                      library (scripts/cuda_stub.py); the real libcuda.so.1 is loaded where the
#                                      driver is. DIR/built.txt records the CUDA version built for.
#   scripts/gpu_check.sh run [DIR]     on the GPU machine (no Rust toolchain or network needed), from DIR: runs
#                                      the CUDA tests, times the ops and the training steps at the paper's sizes
#                                      against the paper's RTX 2080 Ti figures and, when torch is installed,
#                                      against PyTorch on the same GPU (the same ResNet34 step, and the authors'
#                                      whole training step where DIR/official is), trains the demo for two
#                                      minutes on the GPU and evaluates it there and on the CPU (and on
#                                      the GPU in batches of 1, against the default 16 that span images),
#                                      and prints one summary table. Each stage has its own timeout and the
#                                      whole run a budget, GPU_CHECK_BUDGET seconds (default 570): stages that
#                                      would pass it are cut short or skipped, and the table is still printed.
#                                      Results go to GPU_CHECK_RESULTS (default DIR/results). It first
#                                      asks the driver which CUDA version it runs and stops at once, saying
#                                      so, when that is older than the build's.
#
# The run needs an NVIDIA driver for CUDA 13.0 or newer (driver 580 or later): the kernels, dprost's and
# candle's, are PTX of ISA 9.0, which an older driver cannot load, and the driver API is CUDA 13.0's. It needs
# the CUDA 13 cuBLAS, cuRAND and NVRTC libraries: those of a CUDA 13 toolkit, or of a PyTorch built for CUDA
# 13 (found on its own; the build links against the versions PyTorch 2.11 for CUDA 13.0 ships). The PTX
# is for compute capability CUDA_COMPUTE_CAP (default 90, an H100's) and loads on that GPU or a newer one: set
# it to the GPU's own (80 for an A100, 86 or 89 for an RTX 30 or 40, 75 for an RTX 2080 Ti) before building.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
mode=${1:-}
dir=${2:-}

# The CUDA version the build is for, as the driver API reports it (major × 1000 + minor × 10): CUDA 13.0, the
# oldest CUDA 13 driver's (580), so that the binaries run under any CUDA 13 driver.
CUDA_BUILD=13000
# The PTX ISA of that nvcc: what every kernel (dprost's and candle's) must be written in.
PTX_ISA=9.0

# "13.0" for 13000, a version as the driver API gives it.
version_name() {
    echo "$(($1 / 1000)).$(($1 % 1000 / 10))"
}

# Brings nvcc 13.0 and the CUDA 13.0 libraries from PyPI into target/cuda-tools (once), makes the link-time
# libraries (unversioned names, a stand-in for the driver) and exports what cargo and cudarc read. cudarc takes
# its CUDA version from nvcc, and the kernels' PTX ISA follows nvcc's, so nvcc decides which drivers can run the
# build; cuBLAS, cuRAND and NVRTC are those PyTorch 2.11 for CUDA 13.0 ships.
tools() {
    local root tools cu link cudarc
    root=$(cd "$here/.." && pwd)
    tools=$root/target/cuda-tools
    if [ ! -e "$tools/venv/ok-$CUDA_BUILD" ]; then
        rm -rf "$tools/venv"
        python3 -m venv "$tools/venv"
        "$tools/venv/bin/pip" install --quiet "nvidia-cuda-nvcc==13.0.88" "nvidia-cuda-runtime==13.0.96" \
            "nvidia-cuda-cccl==13.0.85" "nvidia-nvvm==13.0.88" "nvidia-cuda-crt==13.0.88" \
            "nvidia-cuda-nvrtc==13.0.88" "nvidia-cublas==13.1.0.3" "nvidia-curand==10.4.0.35"
        touch "$tools/venv/ok-$CUDA_BUILD"
        # The CUDA folder's path is the same for every version, so cargo would keep kernels and bindings
        # built by another nvcc.
        (cd "$root" && cargo clean --quiet -p candle-kernels -p cudarc -p dprost &&
            cargo clean --quiet --release -p candle-kernels -p cudarc -p dprost)
    fi
    cu=$(echo "$tools"/venv/lib/python3*/site-packages/nvidia/cu13)
    link=$tools/link
    mkdir -p "$link/lib/stubs" "$link/lib64" "$tools/runtime"
    for lib in cublas cublasLt curand nvrtc cudart; do
        ln -sf "$(ls "$cu"/lib/lib$lib.so.* | head -1)" "$link/lib64/lib$lib.so"
    done
    (cd "$root" && cargo fetch --quiet)
    cudarc=$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/cudarc-0.19.* | head -1)
    python3 "$here/cuda_stub.py" "$cudarc/src/driver/sys/mod.rs" "$link/cuda_stub.c" > /dev/null
    gcc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$link/lib/stubs/libcuda.so" "$link/cuda_stub.c"
    ln -sf "$link/lib/stubs/libcuda.so" "$tools/runtime/libcuda.so.1"
    export CUDA_HOME=$cu CUDA_PATH=$link PATH=$cu/bin:$PATH CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-90}
    # Where no driver is, the stand-in answers every CUDA call with "no device" (the CUDA tests skip).
    export GPU_CHECK_LD_LIBRARY_PATH=$tools/runtime:$cu/lib
}

build() {
    local root
    root=$(cd "$here/.." && pwd)
    dir=${dir:-$root/target/gpu-check}
    tools
    cd "$root"
    cargo build --release --features cuda
    local tests benches
    tests=$(cargo test --release --features cuda --no-run --message-format=json 2> /dev/null |
        python3 -c 'import json,sys; [print(m["executable"]) for m in map(json.loads, sys.stdin) if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "integration"]')
    benches=$(cargo bench --features cuda --no-run --message-format=json --bench ops --bench train_step --bench train_pipeline 2> /dev/null |
        python3 -c 'import json,sys; [print(m["target"]["name"], m["executable"]) for m in map(json.loads, sys.stdin) if m.get("reason") == "compiler-artifact" and m.get("executable") and "bench" in m["target"]["kind"]]')
    rm -rf "$dir"
    mkdir -p "$dir/bin" "$dir/tests/fixtures"
    # The driver compiles the kernels' PTX when it first loads them; assembling it here finds what would fail
    # there, and reports each kernel's registers and spills.
    local ptx stale
    ptx=$(ls -t target/release/build/dprost-*/out/dprost.ptx | head -1)
    stale=$(grep -L "^\.version $PTX_ISA\$" "$ptx" "$(ls -td target/release/build/candle-kernels-*/out | head -1)"/*.ptx || true)
    if [ -n "$stale" ]; then
        echo "PTX not of ISA $PTX_ISA (built by another nvcc; cargo clean --release -p candle-kernels -p cudarc -p dprost):" >&2
        echo "$stale" >&2
        return 1
    fi
    ptxas -arch="sm_$CUDA_COMPUTE_CAP" -v "$ptx" -o /dev/null 2> "$dir/ptxas.txt" || {
        cat "$dir/ptxas.txt" >&2
        echo "ptxas could not assemble $ptx for sm_$CUDA_COMPUTE_CAP" >&2
        return 1
    }
    cp target/release/dprost "$dir/bin/dprost"
    cp "$tests" "$dir/bin/integration"
    while read -r name exe; do cp "$exe" "$dir/bin/$name"; done <<< "$benches"
    strip "$dir"/bin/*
    # Each executable embeds candle's PTX (about 50 MB); one xz stream stores it once (about 10 MB in all).
    tar -C "$dir" -cf - bin | xz -T0 -6 --lzma2=dict=192MiB > "$dir/bin.tar.xz"
    rm -rf "$dir/bin"
    printf 'CUDA %s (nvcc %s), PTX ISA %s for sm_%s\n' "$(version_name $CUDA_BUILD)" "$(nvcc --version | grep -o 'V[0-9][0-9.]*' | tail -1)" \
        "$PTX_ISA" "$CUDA_COMPUTE_CAP" > "$dir/built.txt"
    cp "$here/gpu_check.sh" "$here/bench_pytorch_step.py" "$dir/"
    if [ -n "${DPROST_AUTHORS:-}" ] && [ -n "${PYTORCH3D:-}" ]; then
        mkdir -p "$dir/official/DProST" "$dir/official/pytorch3d/pytorch3d"
        cp -r "$DPROST_AUTHORS"/base "$DPROST_AUTHORS"/logger "$DPROST_AUTHORS"/model "$DPROST_AUTHORS"/utils \
            "$dir/official/DProST/"
        cp -r "$PYTORCH3D"/pytorch3d/transforms "$PYTORCH3D"/pytorch3d/common "$dir/official/pytorch3d/pytorch3d/"
        cp "$here/official_env.py" "$here/bench_official_step.py" "$dir/"
    else
        echo "DPROST_AUTHORS and PYTORCH3D are not both set: the run will not time the authors' training step" >&2
    fi
    cp -r tests/fixtures/bop_tiny "$dir/tests/fixtures/"
    cp -r configs data/objects "$dir/" 2> /dev/null || true
    mkdir -p "$dir/data" && mv "$dir/objects" "$dir/data/objects"
    echo "built into $dir ($(du -sh "$dir" | cut -f1) in all); on the GPU machine: $dir/gpu_check.sh run $dir"
}

# Seconds the next stage may take: at most $1, and no more than what is left of the run's budget
# (GPU_CHECK_BUDGET seconds from the start, default 570); fails when less than 20 s are left.
limit() {
    local left=$((deadline - SECONDS))
    if [ "$left" -lt 20 ]; then
        echo "skipped: the run's budget of ${GPU_CHECK_BUDGET:-570} s is spent" >&2
        return 1
    fi
    echo $((left < $1 ? left : $1))
}

# Whether the driver runs CUDA $CUDA_BUILD or newer (its PTX JIT reads no newer ISA than its own); says why
# not, before the run spends any time. Where the driver cannot be asked, the run goes on and its tests tell.
driver_supports() {
    local v
    v=$(python3 -c 'import ctypes; v = ctypes.c_int(); assert ctypes.CDLL("libcuda.so.1").cuDriverGetVersion(ctypes.byref(v)) == 0; print(v.value)' 2> /dev/null) || {
        echo "could not ask libcuda.so.1 for the driver's CUDA version; going on" >&2
        return 0
    }
    echo "driver's CUDA version: $(version_name "$v"); built for $(cat built.txt 2> /dev/null || version_name $CUDA_BUILD)"
    if [ "$v" -lt "$CUDA_BUILD" ]; then
        echo "this driver runs CUDA $(version_name "$v"), older than the build's $(version_name $CUDA_BUILD): update the driver" >&2
        return 1
    fi
}

run() {
    dir=${dir:-$here}
    cd "$dir"
    deadline=$((SECONDS + ${GPU_CHECK_BUDGET:-570}))
    [ -d bin ] || python3 -c 'import tarfile; tarfile.open("bin.tar.xz").extractall()'
    local out=${GPU_CHECK_RESULTS:-$dir/results}
    mkdir -p "$out"
    # cuBLAS, cuRAND and NVRTC: a CUDA toolkit's, else those of the installed PyTorch.
    local torch_libs
    torch_libs=$(python3 -c 'import os, glob, torch; base = os.path.dirname(os.path.dirname(torch.__file__)); print(":".join(glob.glob(base + "/nvidia/*/lib") + glob.glob(base + "/nvidia/cu13/lib")))' 2> /dev/null || true)
    export LD_LIBRARY_PATH=${CUDA_HOME:+$CUDA_HOME/lib64:}${torch_libs}:${LD_LIBRARY_PATH:-}
    export DPROST_REPO=$dir
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$out/gpu.txt" || true
    driver_supports || return 1
    local status=0 t
    echo "== CUDA tests"
    # --nocapture shows a test's "skipped: …" line, which the summary reports.
    t=$(limit 300) && timeout "$t" bin/integration cuda:: --test-threads 1 --nocapture 2>&1 | tee "$out/tests.txt" || status=1
    if grep -q "skipped: " "$out/tests.txt" 2> /dev/null; then status=1; fi
    echo "== ops at the paper's sizes (fused CUDA kernels vs their plain-op twins on the GPU)"
    t=$(limit 240) && DPROST_BENCH_DEVICE=cuda:0 timeout "$t" bin/ops 2>&1 | tee "$out/ops.txt" || status=1
    echo "== ResNet34 training step and the cascade's"
    nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 100 > "$out/memory.txt" 2> /dev/null &
    local watch=$!
    t=$(limit 240) && DPROST_BENCH_DEVICE=cuda:0 TRAIN_STEP_BATCHES=14 timeout "$t" bin/train_step 2>&1 |
        tee "$out/train_step.txt" || status=1
    t=$(limit 240) && DPROST_BENCH_DEVICE=cuda:0 timeout "$t" bin/train_pipeline 2>&1 | tee "$out/train_pipeline.txt" || status=1
    kill "$watch" 2> /dev/null || true
    if python3 -c 'import torch; assert torch.cuda.is_available()' 2> /dev/null; then
        echo "== PyTorch on the same GPU"
        t=$(limit 240) && timeout "$t" python3 bench_pytorch_step.py --device cuda --batches 14 2>&1 | tee "$out/pytorch.txt" || status=1
        if [ -d official ]; then
            # A baseline: where their code fails, the summary says so, and dprost's checks stand.
            echo "== the authors' DProST training step and ops on the same GPU"
            t=$(limit 240) && timeout "$t" python3 bench_official_step.py --authors official/DProST \
                --pytorch3d official/pytorch3d --device cuda --batch 14 --reps 10 --parts step,ops 2>&1 |
                tee "$out/official.txt" || true
        fi
    fi
    echo "== two minutes of demo training on the GPU"
    t=$(limit 300) && timeout "$t" bin/dprost synth --demo --out data/demo > "$out/synth.txt" 2>&1 || status=1
    t=$(limit 120) && timeout "$t" bin/dprost carve --dataset data/demo --all --out data/demo/references > "$out/carve.txt" 2>&1 || status=1
    t=$(limit 120) && timeout -s INT "$t" bin/dprost train --config configs/demo.json --set run.dir=runs/gpu-demo \
        --device cuda:0 > "$out/demo.txt" 2>&1 || true
    cp runs/gpu-demo/metrics.jsonl "$out/demo_metrics.jsonl" 2> /dev/null || true
    echo "== that checkpoint evaluated on the demo test split on the GPU and on the CPU (and on the GPU in batches of 1)"
    local d
    for d in cuda cpu cuda1; do
        t=$(limit 120) && timeout "$t" bin/dprost eval --run runs/gpu-demo --slot last --dataset data/demo --split test \
            --gt-boxes --pictures 0 --device "$([ $d = cpu ] && echo cpu || echo cuda:0)" \
            --batch-size "$([ $d = cuda1 ] && echo 1 || echo 16)" \
            --out "runs/gpu-demo-eval-$d" > "$out/eval_$d.txt" 2>&1 || status=1
        cp "runs/gpu-demo-eval-$d/report.json" "$out/report_$d.json" 2> /dev/null || true
        cp "runs/gpu-demo-eval-$d/stages.json" "$out/stages_$d.json" 2> /dev/null || true
        cp "runs/gpu-demo-eval-$d/dprost_demo-test.csv" "$out/poses_$d.csv" 2> /dev/null || true
    done
    summary "$out"
    return $status
}

summary() {
    local out=$1
    python3 - "$out" << 'EOF'
import re, sys, pathlib
out = pathlib.Path(sys.argv[1])
def read(name):
    p = out / name
    return p.read_text() if p.exists() else ""
def median(text, label):
    m = re.search(re.escape(label) + r"\s+median\s+([\d.]+) ms", text)
    return float(m.group(1)) if m else None
ops, step, pipe, torch = read("ops.txt"), read("train_step.txt"), read("train_pipeline.txt"), read("pytorch.txt")
official = read("official.txt")
tests = read("tests.txt")
skips = re.findall(r"skipped: (.*)", tests)
result = (re.findall(r"test result: .*", tests) or ["not run"])[-1]
if skips:
    result = f"{len(skips)} skipped ({skips[0]}), so nothing was checked"
def their_ms(label):
    m = re.search(re.escape(label) + r"[^:]*, batch 14: median ([\d.]+) ms", official)
    return float(m.group(1)) if m else None
def theirs(label):
    ms = their_ms(label)
    return f"authors' code here {ms:.2f} ms" if ms is not None else ""
def torch_eval_ms(prefix):
    m = re.search(r"^" + prefix + r"eval batch 1: ([\d.]+) ms", torch, re.M)
    return f"PyTorch here {float(m.group(1)):.2f} ms" + (" with TF32" if prefix else "") if m else ""
torch_eval, torch_eval_tf32 = torch_eval_ms(""), torch_eval_ms("TF32 ")
cascade = median(pipe, "training step: fwd + loss + bwd + Adam")
cascade_fg = median(pipe, "training step, conv gradients as forward convs: fwd + loss + bwd + Adam")
rows = [
    ("CUDA tests", result, ""),
    ("grid generator (fused)", median(ops, "grid generator (rays + grid), fused kernel"),
     ", ".join(filter(None, ["paper 0.22 ms", theirs("authors' grid generator")]))),
    ("projector (fused)", median(ops, "projector forward, fused from the pose (no grid)"),
     ", ".join(filter(None, ["paper 2.06 ms", theirs("authors' projector")]))),
    ("GM loss fwd + bwd (fused)", median(ops, "GM loss fwd + bwd, fused from the poses (no grid)"),
     theirs("authors' GM loss")),
    ("pose estimator (a ResNet34 stage's forward, batch 1)", median(step, "eval batch 1 (im2col conv)"),
     ", ".join(filter(None, ["paper 3.86 ms", torch_eval]))),
    ("pose estimator with TF32 GEMMs (run.tf32)", median(step, "eval batch 1 (im2col conv, TF32 GEMMs)"),
     torch_eval_tf32),
    ("ResNet34 step, batch 14", median(step, "batch 14: training step (im2col conv + Adam)"), ""),
    ("ResNet34 step, batch 14, TF32 GEMMs (run.tf32)",
     median(step, "batch 14: training step (im2col conv + Adam, TF32 GEMMs)"), "against the first ResNet34 row"),
    ("ResNet34 step, batch 14, conv gradients as forward convs",
     median(step, "batch 14: training step (conv gradients as forward convs + Adam)"), "against the first ResNet34 row"),
    ("ResNet34 step, batch 14, candle's conv2d + AdamW",
     median(step, "batch 14: training step (stock conv2d + AdamW)"), "against the first ResNet34 row"),
    ("cascade step, batch 14", cascade, ""),
    ("cascade step, batch 14, conv gradients as forward convs", cascade_fg, "against the row above"),
]
mem = [int(x) for x in read("memory.txt").split() if x.strip().isdigit()]
print("\n| check | value | reference |\n|---|--:|---|")
for name, value, ref in rows:
    shown = f"{value:.2f} ms" if isinstance(value, float) else (value if value is not None else "missing")
    print(f"| {name} | {shown} | {ref} |")
for k in (36, 360):
    ms = median(ops, f"symmetric GM fwd + bwd, K = {k}, anywhere")
    ratio = re.search(rf"K = {k}, anywhere: ([\d.]+)× the time of K = 1", ops)
    if ms is not None and ratio:
        print(f"| symmetric GM fwd + bwd, K = {k} (fused) | {ms:.2f} ms, {ratio.group(1)}× K = 1 | |")
for line in ops.splitlines():
    if " vs plain ops" in line and ": " in line:
        name, value = line.split(": ", 1)
        method_op = any(name.startswith(f"fused {op} ") for op in ("grid", "GM", "projector"))
        target = "at least 5×" if method_op else "a network layer: no target"
        if name.startswith("fused grid "):
            # The grid is the op's output: its plain twin writes it once too (one GEMM), so both are bound by
            # that write; the ops that matter, the projector and GM, build no grid.
            target += " (its plain twin also writes the grid once, in one GEMM)"
        print(f"| {name} | {value} | {target} |")
for line in torch.splitlines():
    if "samples/s" in line:
        print(f"| PyTorch {line.strip()} | | same GPU |")
their_step = their_ms("authors' step")
if their_step is not None:
    ratio = f", dprost {their_step / cascade:.2f}× their speed" if cascade else ""
    if cascade_fg:
        ratio += f" ({their_step / cascade_fg:.2f}× with conv gradients as forward convs)"
    print(f"| the authors' PyTorch training step, batch 14 | {their_step:.2f} ms{ratio} | same GPU |")
    their_peak = re.search(r"peak GPU memory ([\d.]+) GiB", official)
    if their_peak:
        print(f"| peak GPU memory of the authors' step | {their_peak.group(1)} GiB | |")
elif official.strip():
    print(f"| the authors' PyTorch training step, batch 14 | not measured: {official.strip().splitlines()[-1][:80]} | same GPU |")
if mem:
    print(f"| peak GPU memory in the step benchmarks | {max(mem) / 1024:.2f} GiB | below 12 GiB |")
import json
metrics = [json.loads(l) for l in read("demo_metrics.jsonl").splitlines() if l.strip()]
trained = [m for m in metrics if m.get("kind") == "train"]
if trained:
    last = trained[-1]
    print(f"| demo training (2 min) | {last['step']} steps, loss {last['loss']:.4f}, {last['samples_per_s']:.1f} samples/s | |")
else:
    print("| demo training (2 min) | no logged step | |")
def add_s(device):
    text = read(f"report_{device}.json")
    return json.loads(text)["mean"]["add(-s)"]["0.1"] if text else None
on_gpu, on_cpu = add_s("cuda"), add_s("cpu")
if on_gpu is not None and on_cpu is not None:
    print(f"| demo test split, ADD(-S)@0.1d of that checkpoint | {on_gpu:.2f} % on the GPU, {on_cpu:.2f} % on the CPU | within a point |")
else:
    print(f"| demo test split, ADD(-S)@0.1d of that checkpoint | not evaluated on {'the GPU' if on_gpu is None else 'the CPU'} | within a point |")
def refine_ms(run):
    text = read(f"stages_{run}.json")
    return f"{json.loads(text)['refine_ms_per_image']:.2f} ms" if text else "not measured"
print(f"| demo test split, refinement an image (one target each) | GPU {refine_ms('cuda')} in batches of 16, "
      f"{refine_ms('cuda1')} of 1; CPU {refine_ms('cpu')} in batches of 16 | |")
def poses(run):
    rows = [r.split(",") for r in read(f"poses_{run}.csv").splitlines()[1:] if r.strip()]
    return {tuple(f[:3]): [float(v) for v in f"{f[4]} {f[5]}".split()] for f in rows}
def differ(a, b, what):
    pa, pb = poses(a), poses(b)
    if not pa or pa.keys() != pb.keys():
        return print(f"| demo test split, poses {what} | not compared | |")
    dr = max(abs(x - y) for k in pa for x, y in zip(pa[k][:9], pb[k][:9]))
    dt = max(abs(x - y) for k in pa for x, y in zip(pa[k][9:], pb[k][9:]))
    print(f"| demo test split, poses {what} | largest difference: {dr:.2e} in R, {dt:.2e} mm in t | float rounding |")
differ("cuda", "cpu", "on the GPU against the CPU")
differ("cuda", "cuda1", "on the GPU, batches of 16 against 1")
EOF
}

case "$mode" in
    env)
        tools > /dev/null
        echo "export CUDA_HOME=$CUDA_HOME CUDA_PATH=$CUDA_PATH PATH=$PATH CUDA_COMPUTE_CAP=$CUDA_COMPUTE_CAP"
        echo "export LD_LIBRARY_PATH=$GPU_CHECK_LD_LIBRARY_PATH:\${LD_LIBRARY_PATH:-}"
        ;;
    build) build ;;
    run) run ;;
    *) echo "usage: $0 env | build [DIR] | run [DIR]" >&2; exit 2 ;;
esac
