"""Reference vectors of the DProST authors' code for dprost's official-compatibility tests.

    python scripts/official_reference.py --authors DProST --pytorch3d pytorch3d --out tests/fixtures/official

runs the authors' data loader, reference carving and model (ResNet34, 2 stages, N_z 64, 128-px crops) on the
CPU with seeded weights (scripts/official_env.py) on synthetic data, and writes into OUT:

- `views/` and `carve.json`: 8 training views of an ellipsoid (PNG images and masks, K, poses, boxes) and
  `carve.safetensors`, the reference their ReferenceLoader carves from them at S = --ref-size;
- per case (`case_NAME.json`, `case_NAME.png`, `case_NAME.safetensors`): a frame, K, the detection boxes and,
  for each box, what their forward pass computes: K_crop, the crop and the rays at a spread of pixels, the
  pose before and after each stage, the stage-1 network output, each stage's render (values at those
  pixels, silhouettes as bits);
- `network.safetensors`: one stage network's output on a seeded input.

--seed changes the weights and the data, so held-out vectors of the same kinds come from the same script.
"""

import argparse
import json
import os
import pickle
import sys
import tempfile

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import official_env  # noqa: E402

W, H = 640, 480
OBJ = 1  # radii come from the authors' LM table: object 1 (ape), 59.5355 mm
LM_APE_RADIUS = 59.5355


def rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def render(K, R, t, axes, background):
    """The ellipsoid with semi-axes `axes` (mm) at pose (R, t) ray-cast at pixel centres: RGB u8, mask u8."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    o = -R.T @ t
    dirs = d @ R  # Rᵀd per pixel
    a = np.asarray(axes)
    oo, dd = o / a, dirs / a
    qa = (dd * dd).sum(-1)
    qb = 2 * (dd * oo).sum(-1)
    qc = (oo * oo).sum() - 1
    disc = qb * qb - 4 * qa * qc
    hit = disc > 0
    s = (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa)
    p = o + s[..., None] * dirs
    n = p / (a * a)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    stripes = 0.5 + 0.5 * np.sign(np.sin(p[..., 0] / a[0] * 7.0))
    colour = np.stack([0.35 + 0.5 * (n[..., 0] + 1) / 2, 0.25 + 0.6 * stripes, 0.3 + 0.5 * (n[..., 2] + 1) / 2], -1)
    rgb = np.where(hit[..., None], np.clip(colour, 0, 1) * 255, background).round().astype(np.uint8)
    return rgb, (hit * 255).astype(np.uint8)


def background(rng):
    blocks = rng.integers(0, 256, size=(H // 8, W // 8, 3))
    return np.kron(blocks, np.ones((8, 8, 1))).astype(np.float64) * 0.6


def box_of(mask):
    ys, xs = np.nonzero(mask)
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors", required=True, help="a checkout of the authors' repository")
    ap.add_argument("--pytorch3d", required=True, help="a checkout of pytorch3d (its transforms are used)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--ref-size", type=int, default=32)
    ap.add_argument("--pixels", type=int, default=256, help="pixels per box at which values are kept")
    args = ap.parse_args()
    official_env.setup(args.authors, args.pytorch3d)
    import torch
    from safetensors.numpy import save_file
    from data_loader.data_loaders import PoseDataset
    from data_loader.reference_loader import ReferenceLoader
    from model.model import DProST

    rng = np.random.default_rng(args.seed)
    os.makedirs(os.path.join(args.out, "views"), exist_ok=True)
    data_dir = tempfile.mkdtemp(prefix="dprost-official-")
    radius = LM_APE_RADIUS
    axes = [radius * 0.9, radius * 0.6, radius * 0.45]
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])

    # The training views and the reference their ReferenceLoader carves.
    views, train = [], []
    for i in range(8):
        R = rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-1.2, 1.2), rng.uniform(-np.pi, np.pi))
        t = np.array([rng.uniform(-60, 60), rng.uniform(-50, 50), rng.uniform(550, 800)])
        rgb, mask = render(K, R, t, axes, np.zeros((H, W, 3)))
        img, msk = f"views/view_{i}.png", f"views/view_{i}_mask.png"
        Image.fromarray(rgb).save(os.path.join(args.out, img))
        Image.fromarray(mask).save(os.path.join(args.out, msk))
        box = box_of(mask)
        RT = np.eye(4)
        RT[:3, :3], RT[:3, 3] = R, t
        px = int((mask > 0).sum())
        views.append({"image": img, "mask": msk, "R": R.flatten().tolist(), "t": t.tolist(), "bbox_obj": box})
        x, y, w, h = box
        train.append({
            "image": os.path.join(args.out, img), "mask": os.path.join(args.out, msk), "obj_id": OBJ,
            "RT": RT, "K": K, "bbox_obj": [x, y, x + w, y + h], "visib_fract": 1.0, "px_count_visib": px,
        })
    with open(os.path.join(data_dir, "train.pickle"), "wb") as f:
        pickle.dump(train, f)
    ref_dataset = PoseDataset(data_dir, [OBJ], "train", 0.5)
    loader = ReferenceLoader(ref_dataset, 8, True, [OBJ], args.ref_size, 0.5, 64, False)
    # Kept as f16, and the model reads the f16 values, so that Rust reads exactly the same volume.
    ref, ref_mask = loader.REF_DICT[OBJ].half(), loader.REF_MASK_DICT[OBJ].half()
    save_file({"rgb": np.ascontiguousarray(ref[0].numpy()), "mask": np.ascontiguousarray(ref_mask[0, 0].numpy())},
              os.path.join(args.out, "carve.safetensors"))  # (save_file writes a strided array's raw buffer)
    ref, ref_mask = ref.float(), ref_mask.float()
    with open(os.path.join(args.out, "carve.json"), "w") as f:
        json.dump({"K": K.flatten().tolist(), "radius": radius, "size": args.ref_size, "views": views}, f, indent=1)

    model = DProST(img_ratio=0.5, bbox_size=128, iteration=2, model_name="res34", N_z=64, mode="test")
    rules = official_env.seed_model(model, args.seed)
    model.eval()
    model.visualize = True

    # One stage network on a seeded input.
    x = torch.from_numpy(official_env.seeded("input", (2, 6, 128, 128), 0.5, 0.5, args.seed))
    with torch.no_grad():
        out = model.local_network["1"](x)
    save_file({"output": out.numpy()}, os.path.join(args.out, "network.safetensors"))

    cases = {
        "lm": (K, [
            None,  # the object's own box
            [560.0, 300.0, 140.0, 130.0],  # across the right edge
            [-40.0, -30.0, 110.0, 95.0],  # across the top-left corner
            [300.0, 200.0, 26.0, 22.0],  # small and far
        ]),
        "fxfy": (np.array([[500.0, 0, 318.3], [0, 620.0, 251.7], [0, 0, 1]]), [
            None,
            [20.0, 380.0, 160.0, 150.0],  # across the bottom edge
        ]),
    }
    for name, (Kc, boxes) in cases.items():
        R = rotation(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi))
        t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(600, 750)])
        rgb, mask = render(Kc, R, t, axes, background(rng))
        Image.fromarray(rgb).save(os.path.join(args.out, f"case_{name}.png"))
        Image.fromarray(mask).save(os.path.join(data_dir, f"case_{name}_mask.png"))
        boxes = [box_of(mask) if b is None else b for b in boxes]
        RT = np.eye(4)
        RT[:3, :3], RT[:3, 3] = R, t
        test = [{
            "image": os.path.join(args.out, f"case_{name}.png"),
            "mask": os.path.join(data_dir, f"case_{name}_mask.png"), "obj_id": OBJ, "RT": RT, "K": Kc,
            "bbox_test": [x, y, x + w, y + h], "visib_fract": 1.0, "px_count_visib": 1,
        } for (x, y, w, h) in boxes]
        with open(os.path.join(data_dir, "test.pickle"), "wb") as f:
            pickle.dump(test, f)
        dataset = PoseDataset(data_dir, [OBJ], "test", 0.5)
        batch = [dataset[i] for i in range(len(test))]
        stack = lambda k: torch.stack([s[k] for s in batch])
        n = len(test)
        captured = {}
        def keep(_module, _inputs, output):
            captured["out"] = output

        hook = model.local_network["1"].register_forward_hook(keep)
        with torch.no_grad():
            pred, P = model(stack("images"), ref.repeat(n, 1, 1, 1, 1), ref_mask.repeat(n, 1, 1, 1, 1),
                            stack("bboxes"), stack("Ks"), stack("RTs"), [None] * n)
        hook.remove()
        pixels = rng.integers(0, 128, size=(n, args.pixels, 2))
        gather = lambda img: np.stack([img[b][:, pixels[b, :, 0], pixels[b, :, 1]] for b in range(n)])
        # The RoIAligned ray a in the camera frame: the last depth step is s·a, in pytorch3d's x-left, y-up frame.
        grid = P["grid_crop"][:, -1].numpy() / (1 - 2 / 64) * np.array([-1.0, -1.0, 1.0], np.float32)
        rays = np.stack([grid[b][pixels[b, :, 0], pixels[b, :, 1]] for b in range(n)])
        tensors = {
            "pixels": pixels.astype(np.int32),
            "k_crop": P["K_crop"].numpy(),
            "crop": gather(P["roi_feature"].numpy()),
            "rays": rays,
            "network_stage1": captured["out"].numpy(),
        }
        for s in range(3):
            tensors[f"pose{s}"] = pred[s]["RT"].numpy()
            proj = pred[s]["proj"].numpy()
            tensors[f"render{s}"] = gather(proj)
            tensors[f"silhouette{s}"] = np.packbits(proj.sum(1) > 0, axis=-1)
        save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()},
                  os.path.join(args.out, f"case_{name}.safetensors"))
        with open(os.path.join(args.out, f"case_{name}.json"), "w") as f:
            json.dump({"K": Kc.flatten().tolist(), "boxes": boxes, "radius": radius}, f, indent=1)
    with open(os.path.join(args.out, "weights.json"), "w") as f:
        json.dump({"seed": args.seed, "backbone": "resnet34", "stages": 2, "n_z": 64, "rules": rules}, f)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
