#!/usr/bin/env python3
"""PyTorch baseline for `cargo bench --bench train_step`: one ResNet34 training step on the CPU.

The network is the one the Rust benchmark builds: torchvision's ResNet34 layout (BasicBlock [3, 4, 6, 3]) with a
6-channel conv1, ReLU and global average pooling after layer4, and DProST's two heads (6 + 3 outputs from 512).
`--stem official3x3` uses the official DProST conv1 (3×3, stride 2, padding 2, with bias), `torchvision7x7`
torchvision's (7×7, stride 2, padding 3, no bias). The loss is the sum of squares of both heads, the optimiser
Adam (lr 1e-4). On a GPU it times the network in FP32 and then with TF32 convolutions and matmuls (PyTorch's
default for convolutions), those lines prefixed "TF32 ". Only torch is needed (no torchvision):

    python3 scripts/bench_pytorch_step.py --threads 2 --batches 8,14 --stem official3x3
"""

import argparse
import statistics
import time

import torch
from torch import nn


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


BLOCKS = {18: [2, 2, 2, 2], 34: [3, 4, 6, 3]}


class StageNet(nn.Module):
    def __init__(self, stem, depth=34):
        super().__init__()
        if stem == "official3x3":
            self.conv1 = nn.Conv2d(6, 64, 3, 2, 2, bias=True)
        else:
            self.conv1 = nn.Conv2d(6, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        layers, cin = [], 64
        for k, n in enumerate(BLOCKS[depth]):
            cout = 64 << k
            blocks = [BasicBlock(cin if i == 0 else cout, cout, 2 if i == 0 and k > 0 else 1) for i in range(n)]
            layers.append(nn.Sequential(*blocks))
            cin = cout
        self.layers = nn.Sequential(*layers)
        self.rot = nn.Linear(512, 6)
        self.trans = nn.Linear(512, 3)

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = nn.functional.max_pool2d(y, 3, 2, 1)
        y = torch.relu(self.layers(y)).mean((2, 3))
        return self.rot(y), self.trans(y)


def median_ms(f, reps):
    f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batches", default="8,14")
    p.add_argument("--stem", choices=["official3x3", "torchvision7x7"], default="official3x3")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--device", default="cpu", help="cpu or cuda (the GPU check times the same network there)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    dev = torch.device(a.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    net = StageNet(a.stem).to(dev).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    print(f"PyTorch {torch.__version__} on {dev}, {a.threads} threads, ResNet34 StageNet ({a.stem}), 6×{a.size}×{a.size}")
    # On a GPU: FP32 first (dprost's default; the lines the benchmarks read), then TF32, PyTorch's default for
    # convolutions, with the lines prefixed "TF32 ".
    for tf32 in [False, True] if dev.type == "cuda" else [None]:
        if tf32 is not None:
            torch.backends.cudnn.allow_tf32 = tf32
            torch.backends.cuda.matmul.allow_tf32 = tf32
        time_network(net, opt, dev, sync, a, "TF32 " if tf32 else "")


def time_network(net, opt, dev, sync, a, prefix):
    with torch.no_grad():
        net.eval()
        x1 = torch.rand(1, 6, a.size, a.size, device=dev)
        print(f"{prefix}eval batch 1: {median_ms(lambda: (net(x1), sync()), 2 * a.reps):.1f} ms")
        net.train()
    for b in (int(s) for s in a.batches.split(",")):
        x = torch.rand(b, 6, a.size, a.size, device=dev)

        def loss():
            r, t = net(x)
            return r.pow(2).sum() + t.pow(2).sum()

        def step():
            opt.zero_grad(set_to_none=True)
            loss().backward()
            opt.step()
            sync()

        fwd = median_ms(lambda: (loss(), sync()), a.reps)
        ms = median_ms(step, a.reps)
        print(f"{prefix}batch {b}: {b * 1e3 / ms:.2f} samples/s; step {ms:.0f} ms, forward {fwd:.0f} ms")

if __name__ == "__main__":
    main()
