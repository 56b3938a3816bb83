"""Runs the DProST authors' code (github parkjaewoo0611/DProST) on the CPU with torch from PyPI, for the
reference vectors and checkpoints of dprost's official-compatibility tests.

`setup(authors, pytorch3d)` puts the authors' checkout on sys.path with the pieces it imports but these
tests do not use stubbed: pytorch3d is assembled from a pytorch3d checkout's pure-Python `transforms` and
`common` packages (the renderer, structures and ops are stubs that fail when called), bop_toolkit, cv2,
flatten_dict and tensorboard are stubs. `setup(..., renderer=True)` instead copies the checkout's whole Python
package, with its compiled extension `_C` replaced by the two constants the imports read and the mesh
rasteriser by pytorch3d's own pure-PyTorch twin `rasterize_meshes_python` (slow, so images stay small);
everything else the mesh renderer runs (cameras, interpolation on the CPU, Phong shading, blending) is
pytorch3d's real code. torchvision's ResNets are built without downloading ImageNet
weights, and `transforms.Resize` does not antialias, as torchvision 0.9 (the authors' version) did not on
tensors.

`seeded(name, shape, offset, scale, seed)` is the weight generator the Rust tests share
(tests/support/official.rs): value i = offset + scale·(2u − 1) with u the top 24 bits of
splitmix64(fnv1a64(name) ^ seed + i·golden) / 2^24.
"""

import os
import shutil
import sys
import tempfile
import types

import numpy as np

MASK64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15


def fnv1a64(text):
    h = 0xCBF29CE484222325
    for b in text.encode():
        h = ((h ^ b) * 0x100000001B3) & MASK64
    return h


def seeded(name, shape, offset, scale, seed):
    n = int(np.prod(shape)) if len(shape) else 1
    with np.errstate(over="ignore"):
        z = (np.uint64(fnv1a64(name) ^ seed) + np.arange(n, dtype=np.uint64) * np.uint64(GOLDEN))
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    u = (z >> np.uint64(40)).astype(np.float64) / float(1 << 24)
    return (offset + scale * (2.0 * u - 1.0)).astype(np.float32).reshape(shape)


def weight_rule(name, shape):
    """(offset, scale) of the seeded value of the authors' parameter `name`."""
    if name.endswith("running_var"):
        return 1.0, 0.5
    if name.endswith("running_mean"):
        return 0.0, 0.1
    if ".rotat_fc." in name or ".trans_fc." in name:
        if name.endswith("weight"):
            return 0.0, 2e-3
        return 0.0, 1e-2
    if len(shape) == 4:
        fan_in = shape[1] * shape[2] * shape[3]
        return 0.0, float(np.sqrt(3.0 / fan_in))
    if name.endswith("weight"):  # BatchNorm γ
        return 0.75, 0.25
    return 0.0, 0.1  # biases, BatchNorm β


def seed_model(model, seed):
    """Fills every parameter and BatchNorm statistic of `model` from the generator; returns the rules."""
    import torch

    rules = {}
    state = model.state_dict()
    for name, tensor in state.items():
        if name.endswith("num_batches_tracked"):
            continue
        offset, scale = weight_rule(name, tuple(tensor.shape))
        values = seeded(name, tuple(tensor.shape), offset, scale, seed)
        if name.endswith("rotat_fc.bias"):
            values = values + np.array([1, 0, 0, 0, 1, 0], np.float32)
        if name.endswith("trans_fc.bias"):
            values = values + np.array([0, 0, 1], np.float32)
        state[name] = torch.from_numpy(values)
        rules[name] = [offset, scale]
    model.load_state_dict(state)
    return rules


def _module(name, **attrs):
    m = types.ModuleType(name)
    m.__dict__.update(attrs)
    sys.modules[name] = m
    return m


def _unused(*_args, **_kwargs):
    raise RuntimeError("stubbed out: not needed by the reference vectors")


class _Unused:
    def __init__(self, *args, **kwargs):
        _unused()


def _renderer_package(root, pytorch3d):
    """Copies the whole pytorch3d package into `root` and swaps in the pure-PyTorch mesh rasteriser."""
    import inspect

    shutil.copytree(os.path.join(pytorch3d, "pytorch3d"), os.path.join(root, "pytorch3d"),
                    ignore=shutil.ignore_patterns("csrc", "implicitron"))
    with open(os.path.join(root, "pytorch3d", "_C.py"), "w") as f:
        f.write("EPS = 1e-4\nMAX_UINT = 2**32 - 1\n")
    sys.path.insert(0, root)
    import pytorch3d.renderer.mesh.rasterizer as rasterizer
    from pytorch3d.renderer.mesh.rasterize_meshes import rasterize_meshes_python

    known = set(inspect.signature(rasterize_meshes_python).parameters)

    def rasterize(meshes, **kwargs):
        kwargs = {k: v for k, v in kwargs.items() if k in known}
        kwargs["image_size"] = tuple(kwargs["image_size"])
        return rasterize_meshes_python(meshes, **kwargs)

    rasterizer.rasterize_meshes = rasterize


def setup(authors, pytorch3d, renderer=False):
    """Makes the authors' modules importable (see the module documentation)."""
    import torch
    import torchvision
    import torchvision.transforms as transforms

    root = tempfile.mkdtemp(prefix="p3d-")
    if renderer:
        _renderer_package(root, pytorch3d)
    else:
        package = os.path.join(root, "pytorch3d")
        os.makedirs(package)
        for sub in ("transforms", "common"):
            shutil.copytree(os.path.join(pytorch3d, "pytorch3d", sub), os.path.join(package, sub))
        open(os.path.join(package, "__init__.py"), "w").close()
        sys.path.insert(0, root)
        import pytorch3d.transforms  # noqa: F401  (the real, pure-Python package)

        _module("pytorch3d.structures", Pointclouds=_Unused, Meshes=_Unused, join_meshes_as_batch=_unused)
        names = [
            "RasterizationSettings", "MeshRenderer", "MeshRasterizer", "HardPhongShader", "PerspectiveCameras",
            "PointsRasterizationSettings", "PointsRenderer", "PointsRasterizer", "AlphaCompositor",
            "TexturesVertex", "Textures",
        ]
        _module("pytorch3d.renderer", look_at_view_transform=_unused, **{n: _Unused for n in names})
        _module("pytorch3d.utils", ico_sphere=_unused)
        _module("pytorch3d.ops", sample_points_from_meshes=_unused)
    _module("bop_toolkit")
    _module("bop_toolkit.bop_toolkit_lib")
    _module("bop_toolkit.bop_toolkit_lib.misc", get_symmetry_transformations=_unused, project_pts=_unused)
    _module("cv2", INTER_LINEAR=1)
    _module("flatten_dict", flatten=_unused)
    _module("torch.utils.tensorboard", SummaryWriter=object)
    _module("torch.utils.tensorboard.summary", hparams=_unused)

    plain = {name: getattr(torchvision.models, name) for name in ("resnet18", "resnet34", "resnet50")}
    for name, build in plain.items():
        setattr(torchvision.models, name, lambda pretrained=False, _b=build, **kw: _b(weights=None, **kw))
    resize = transforms.Resize

    class Resize(resize):
        def __init__(self, size, *args, **kwargs):
            kwargs.setdefault("antialias", False)
            super().__init__(size, *args, **kwargs)

    transforms.Resize = Resize
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    sys.path.insert(0, authors)
    return root
