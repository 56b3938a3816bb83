#!/usr/bin/env python3
"""Independent NumPy reference for tests/nn_resnet.rs (the network-parity test).

It rebuilds the StageNet of src/nn/ (ResNet18 backbone with torchvision's layout + two linear heads) in plain
NumPy, float64, with a different convolution algorithm (a sum over kernel offsets of shifted, strided input
slices instead of im2col + GEMM), fills every parameter with the same closed-form deterministic values as the
Rust test, runs one training-mode forward pass (batch statistics, running-statistics update with momentum 0.1
and the unbiased variance, as PyTorch) followed by one eval-mode pass, and prints the numbers that the test
asserts.

Usage (not run in CI; needs only numpy):
    python3 -m venv /tmp/venv && /tmp/venv/bin/pip install numpy
    /tmp/venv/bin/python scripts/nn_parity_reference.py
"""
import numpy as np


def value(j, tag):
    """The deterministic pseudo-random value of element j of the tensor with index `tag` (in sorted names)."""
    return np.sin(0.7 * j + 1.3 * tag + 0.5) * np.cos(0.013 * j + 2.1 * tag)


def param_specs(stem, in_ch=6, blocks=(2, 2, 2, 2)):
    """(name, shape, kind) for every tensor of StageNet, torchvision names under `backbone.`."""
    specs = []

    def conv(name, o, i, k, bias=False):
        specs.append((name + ".weight", (o, i, k, k), "conv"))
        if bias:
            specs.append((name + ".bias", (o,), "conv_bias"))

    def bn(name, c):
        for p, kind in (("weight", "bn_w"), ("bias", "bn_b"), ("running_mean", "bn_m"), ("running_var", "bn_v")):
            specs.append((f"{name}.{p}", (c,), kind))

    if stem == "official":
        conv("backbone.conv1", 64, in_ch, 3, bias=True)
    else:
        conv("backbone.conv1", 64, in_ch, 7)
    bn("backbone.bn1", 64)
    cin = 64
    for k, n in enumerate(blocks):
        cout = 64 << k
        for i in range(n):
            p = f"backbone.layer{k + 1}.{i}"
            conv(p + ".conv1", cout, cin if i == 0 else cout, 3)
            bn(p + ".bn1", cout)
            conv(p + ".conv2", cout, cout, 3)
            bn(p + ".bn2", cout)
            if i == 0 and (k > 0 or cin != cout):
                conv(p + ".downsample.0", cout, cin, 1)
                bn(p + ".downsample.1", cout)
        cin = cout
    specs += [("rot_head.weight", (6, 512), "head_w"), ("rot_head.bias", (6,), "head_b"),
              ("trans_head.weight", (3, 512), "head_w"), ("trans_head.bias", (3,), "head_b")]
    return specs


def make_params(specs):
    tags = {name: t for t, name in enumerate(sorted(n for n, _, _ in specs))}
    params = {}
    for name, shape, kind in specs:
        n = int(np.prod(shape))
        v = value(np.arange(n, dtype=np.float64), tags[name])
        fan_in = n // shape[0]
        scale = {
            "conv": np.sqrt(2.0 / fan_in) * np.sqrt(2.0),
            "conv_bias": 0.1,
            "head_w": 0.05,
        }.get(kind)
        if kind == "bn_w":
            x = 1.0 + 0.2 * v
        elif kind in ("bn_b", "bn_m"):
            x = 0.1 * v
        elif kind == "bn_v":
            x = 1.0 + 0.5 * np.abs(v)
        elif kind == "head_b":
            x = 0.1 * v
        else:
            x = scale * v
        params[name] = x.reshape(shape)
    return params


def conv2d(x, w, stride, pad):
    b, c, h, wd = x.shape
    o, _, kh, kw = w.shape
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    ho = (h + 2 * pad - kh) // stride + 1
    wo = (wd + 2 * pad - kw) // stride + 1
    y = np.zeros((b, o, ho, wo))
    for i in range(kh):
        for j in range(kw):
            patch = xp[:, :, i:i + stride * (ho - 1) + 1:stride, j:j + stride * (wo - 1) + 1:stride]
            y += np.einsum("bchw,oc->bohw", patch, w[:, :, i, j])
    return y


def max_pool(x, k, s, p):
    b, c, h, w = x.shape
    xp = np.pad(x, ((0, 0), (0, 0), (p, p), (p, p)), constant_values=-np.inf)
    ho = (h + 2 * p - k) // s + 1
    wo = (w + 2 * p - k) // s + 1
    y = np.full((b, c, ho, wo), -np.inf)
    for i in range(k):
        for j in range(k):
            y = np.maximum(y, xp[:, :, i:i + s * (ho - 1) + 1:s, j:j + s * (wo - 1) + 1:s])
    return y


def batch_norm(x, P, name, train):
    w, b = P[name + ".weight"], P[name + ".bias"]
    if train:
        mean = x.mean(axis=(0, 2, 3))
        var = x.var(axis=(0, 2, 3))
        n = x.shape[0] * x.shape[2] * x.shape[3]
        P[name + ".running_mean"] = 0.9 * P[name + ".running_mean"] + 0.1 * mean
        P[name + ".running_var"] = 0.9 * P[name + ".running_var"] + 0.1 * var * n / (n - 1)
    else:
        mean, var = P[name + ".running_mean"], P[name + ".running_var"]
    sh = (1, -1, 1, 1)
    return (x - mean.reshape(sh)) / np.sqrt(var.reshape(sh) + 1e-5) * w.reshape(sh) + b.reshape(sh)


def relu(x):
    return np.maximum(x, 0.0)


def forward(x, P, stem, train, blocks=(2, 2, 2, 2)):
    if stem == "official":
        y = conv2d(x, P["backbone.conv1.weight"], 2, 2) + P["backbone.conv1.bias"].reshape(1, -1, 1, 1)
    else:
        y = conv2d(x, P["backbone.conv1.weight"], 2, 3)
    y = max_pool(relu(batch_norm(y, P, "backbone.bn1", train)), 3, 2, 1)
    stages = []
    for k, n in enumerate(blocks):
        for i in range(n):
            p = f"backbone.layer{k + 1}.{i}"
            stride = 2 if (i == 0 and k > 0) else 1
            z = relu(batch_norm(conv2d(y, P[p + ".conv1.weight"], stride, 1), P, p + ".bn1", train))
            z = batch_norm(conv2d(z, P[p + ".conv2.weight"], 1, 1), P, p + ".bn2", train)
            if p + ".downsample.0.weight" in P:
                y = batch_norm(conv2d(y, P[p + ".downsample.0.weight"], stride, 0), P, p + ".downsample.1", train)
            y = relu(z + y)
        stages.append(y)
    f = relu(y).mean(axis=(2, 3))
    rot = f @ P["rot_head.weight"].T + P["rot_head.bias"]
    trans = f @ P["trans_head.weight"].T + P["trans_head.bias"]
    return stages, rot, trans


def fmt(a):
    return "[" + ", ".join(f"{v:.12e}" for v in np.ravel(a)) + "]"


def main():
    for stem in ("official", "torchvision"):
        P = make_params(param_specs(stem))
        j = np.arange(2 * 6 * 32 * 32, dtype=np.float64)
        x = (0.5 + 0.5 * np.sin(0.37 * j)).reshape(2, 6, 32, 32)
        print(f"// stem {stem}")
        for train in (True, False):
            stages, rot, trans = forward(x, P, stem, train)
            mode = "train" if train else "eval"
            print(f"{mode} stage sums: {fmt([s.sum() for s in stages])}")
            print(f"{mode} stage sums of squares: {fmt([(s * s).sum() for s in stages])}")
            print(f"{mode} rot: {fmt(rot)}")
            print(f"{mode} trans: {fmt(trans)}")
            if train:
                print(f"running_mean bn1: {fmt(P['backbone.bn1.running_mean'][:4])}")
                print(f"running_var layer4.1.bn2: {fmt(P['backbone.layer4.1.bn2.running_var'][:4])}")


if __name__ == "__main__":
    main()
