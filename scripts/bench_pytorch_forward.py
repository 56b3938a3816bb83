#!/usr/bin/env python3
"""PyTorch baseline for `cargo bench --bench predict`: the stage network's eval-mode forward on the CPU.

The network is `bench_pytorch_step.py`'s StageNet (ResNet18 or ResNet34 with a 6-channel conv1 and DProST's two
heads) in eval mode under `torch.no_grad()`, on random 6×SIZE×SIZE input, one line per batch size:

    python3 scripts/bench_pytorch_forward.py --threads 1 --depth 34 --size 128 --batches 1,4
"""

import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_pytorch_step import StageNet, median_ms  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--depth", type=int, choices=[18, 34], default=34)
    p.add_argument("--stem", choices=["official3x3", "torchvision7x7"], default="official3x3")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--batches", default="1,4")
    p.add_argument("--reps", type=int, default=10)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = StageNet(a.stem, a.depth).eval()
    print(f"PyTorch {torch.__version__}, {a.threads} threads, ResNet{a.depth} StageNet ({a.stem}), 6×{a.size}×{a.size}")
    with torch.no_grad():
        for b in (int(s) for s in a.batches.split(",")):
            x = torch.rand(b, 6, a.size, a.size)
            print(f"forward batch {b}: {median_ms(lambda: net(x), a.reps):.2f} ms")


if __name__ == "__main__":
    main()
