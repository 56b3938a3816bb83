#!/usr/bin/env python3
"""The DProST authors' own training step, timed: the baseline for dprost's cascade step on the same device.

    python3 scripts/bench_official_step.py --authors DProST --pytorch3d pytorch3d --device cuda --batch 14

runs what one iteration of their `Trainer._train_epoch` runs, with their code (github parkjaewoo0611/DProST,
made importable by scripts/official_env.py): their `DProST` model at the paper's sizes (ResNet34, 2 stages,
N_z 64, 128-px crops from 320×240 frames, a 128³ reference), in train mode, their `grid_matching_loss`
summed over the stages, backward and Adam (lr 1e-4, their config), with cuDNN deterministic and not
benchmarking, as their train.py sets it (their DistributedDataParallel wrapper is left out). Only the data
are synthetic: random frames, a ball of radius 0.9 as every sample's reference (the projector's cost does not
depend on its contents) and poses with the object 8 to 14 radii away, boxed as their loader boxes it. Prints
the median step and forward times and, on a GPU, the peak memory the step allocated. `--parts ops` times
their grid generator, projector and GM loss (forward and backward) at the same sizes instead, `step,ops` both.
"""

import argparse
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import official_env  # noqa: E402
from bench_pytorch_step import median_ms  # noqa: E402  (one warm-up call, then the median of `reps`)

# LINEMOD's intrinsics, scaled as their loader scales them for img_ratio 0.5.
K_HALF = np.array([[572.4114 / 2, 0, 325.2611 / 2], [0, 573.57043 / 2, 242.04899 / 2], [0, 0, 1]], np.float32)


def ball(size):
    """rgb [1,3,S,S,S] and mask [1,1,S,S,S] of a ball of radius 0.9, coloured by position."""
    c = -1.0 + (2 * np.arange(size) + 1) / size
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    mask = (x * x + y * y + z * z < 0.81).astype(np.float32)
    rgb = np.stack([(0.5 + 0.5 * v) * mask for v in (x, y, z)]).astype(np.float32)
    return rgb[None], mask[None, None]


def poses_and_boxes(rng, batch):
    """Poses [B,4,4] in radius units and their boxes [B,4] (x1, y1, x2, y2) in the 320×240 frame."""
    rts, boxes = [], []
    for _ in range(batch):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        q *= np.sign(np.linalg.det(q))
        t = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(8.0, 14.0)])
        rt = np.eye(4)
        rt[:3, :3], rt[:3, 3] = q, t
        u, v = (K_HALF[0, 0] * t[0] / t[2] + K_HALF[0, 2], K_HALF[1, 1] * t[1] / t[2] + K_HALF[1, 2])
        half = K_HALF[0, 0] / t[2]
        rts.append(rt)
        boxes.append([u - half, v - half, u + half, v + half])
    return np.array(rts, np.float32), np.array(boxes, np.float32)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--authors", required=True, help="a checkout of the authors' repository")
    p.add_argument("--pytorch3d", required=True, help="a checkout of pytorch3d (its transforms are used)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--batch", type=int, default=14)
    p.add_argument("--ref-size", type=int, default=128)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--threads", type=int, default=2, help="CPU threads (on the CPU)")
    p.add_argument("--parts", default="step", help="what to time: step, ops or step,ops")
    a = p.parse_args()
    warnings.filterwarnings("ignore")  # their code's deprecated calls, each warned of once a run
    official_env.setup(a.authors, a.pytorch3d)
    import torch
    from model.loss import grid_matching_loss
    from model.model import DProST

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    # As their train.py sets them.
    torch.backends.cudnn.deterministic = True
    torch.backends.cudnn.benchmark = False
    dev = torch.device(a.device)
    cuda = dev.type == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    model = DProST(img_ratio=0.5, bbox_size=128, iteration=2, model_name="res34", N_z=64, mode="train", device=dev)
    model = model.to(dev).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=0)

    rng = np.random.default_rng(0)
    rts, boxes = poses_and_boxes(rng, a.batch)
    rgb, mask = ball(a.ref_size)
    b = a.batch
    images = torch.rand(b, 3, 240, 320, device=dev)
    ref = torch.from_numpy(rgb).to(dev).expand(b, -1, -1, -1, -1).contiguous()
    ref_mask = torch.from_numpy(mask).to(dev).expand(b, -1, -1, -1, -1).contiguous()
    bboxes, rts = torch.from_numpy(boxes).to(dev), torch.from_numpy(rts).to(dev)
    ks = torch.from_numpy(K_HALF).to(dev).expand(b, -1, -1).contiguous()
    meshes = [None] * b

    def forward_loss():
        output, P = model(images, ref, ref_mask, bboxes, ks, rts, meshes)
        loss = 0
        for idx in list(output.keys())[1:]:
            loss += grid_matching_loss(rts, output[idx], **P)
        return loss

    def step():
        optimizer.zero_grad()
        loss = forward_loss()
        loss.backward()
        optimizer.step()
        sync()
        return loss.item()

    name = torch.cuda.get_device_name(dev) if cuda else f"CPU, {a.threads} threads"
    print(f"PyTorch {torch.__version__} on {name}: the authors' DProST (ResNet34, 2 stages, N_z 64, 128-px "
          f"crops, {a.ref_size}³ reference)")
    parts = a.parts.split(",")
    if "step" in parts:
        first = step()
        if cuda:
            torch.cuda.reset_peak_memory_stats(dev)
        ms = median_ms(step, a.reps)
        with torch.no_grad():
            fwd = median_ms(lambda: (forward_loss(), sync()), a.reps)
        print(f"authors' step, batch {b}: median {ms:.2f} ms ({b * 1e3 / ms:.1f} samples/s), forward + loss "
              f"without gradient {fwd:.2f} ms; first loss {first:.4f}")
        if cuda:
            peak = torch.cuda.max_memory_allocated(dev) / 2**30
            print(f"authors' step, batch {b}: peak GPU memory {peak:.2f} GiB")
    if "ops" in parts:
        with torch.no_grad():
            output, P = model(images, ref, ref_mask, bboxes, ks, rts, meshes)
        time_ops(torch, P, output[0]["RT"], rts, (ks, b, a.reps), sync, grid_matching_loss)


def time_ops(torch, P, rt, gt_rt, sizes, sync, grid_matching_loss):
    """Their grid generator, projector and GM loss at the batch's sizes, as dprost's ops bench times its own."""
    from utils.util import grid_cropping, grid_forming, grid_pushing, grid_transformation, obj_visualize

    ks, b, reps = sizes

    def object_grid(pose):
        cam_grid, dist = grid_pushing(pose, P["grid_crop"])
        return {"grid": grid_transformation(cam_grid, pose), "dist": dist}

    def grid_rays():
        grid_cropping(grid_forming(ks, 240, 320, 64), P["bboxes_crop"], P["bbox_size"])
        sync()

    def grid_generator():
        object_grid(rt)
        sync()

    def gm_loss():
        with torch.no_grad():
            gt = object_grid(gt_rt)
        pred = object_grid(rt.clone().requires_grad_())
        grid_matching_loss(None, pred, gt["grid"], gt["dist"]).backward()
        sync()

    with torch.no_grad():
        rays_ms = median_ms(grid_rays, reps)
        grid_ms = median_ms(grid_generator, reps)
        proj_ms = median_ms(lambda: (obj_visualize(rt, **P), sync()), reps)
    gm_ms = median_ms(gm_loss, reps)
    print(f"authors' grid forming and RoIAlign cropping (once a forward), batch {b}: median {rays_ms:.3f} ms")
    print(f"authors' grid generator (push and transform, each stage), batch {b}: median {grid_ms:.3f} ms")
    print(f"authors' projector (push, transform, 2 grid_samples, z-buffer), batch {b}: median {proj_ms:.3f} ms")
    print(f"authors' GM loss fwd + bwd from the poses (both grids pushed and transformed), batch {b}: "
          f"median {gm_ms:.3f} ms")


if __name__ == "__main__":
    main()
