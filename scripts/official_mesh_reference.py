"""Reference renders of the DProST authors' mesh mode (`use_mesh`, their YCB-V setting) for dprost's tests.

    python scripts/official_mesh_reference.py --authors DProST --pytorch3d pytorch3d --out tests/fixtures/official/mesh

writes two small BOP-style models into OUT/models (a vertex-coloured one and a UV-textured one with its
texture PNG), loads them with the authors' `MeshesLoader` (vertices divided by the radius, the texture resized
to 1024² and read at each vertex's UV) and renders each case with the authors' `camera_update` (pytorch3d's
`MeshRenderer` with a `HardPhongShader` under its default light and material; scripts/official_env.py swaps in
pytorch3d's pure-PyTorch rasteriser) and their `/ 255`, as `meshes_visualize` does. Per case, `cases.json`
holds the object, K_crop and the pose (radius units), and `cases.safetensors` the RGB [S, S, 3] and the
silhouette [S, S] (pytorch3d's alpha), and the vertex colours their loader read from the texture;
`resize_*.png` are Pillow's bicubic resizes of that texture. Images are small (the rasteriser is a Python loop).

It also runs the authors' whole model in mesh mode (ResNet34, 2 stages, the seeded weights of
`official_reference.py`'s `weights.json`, --weights-seed) on one frame and two boxes of a 20-face model
(object 3, the radius of their LM object 1): `case_mesh.json` and `case_mesh.safetensors`, of the kinds
`official_reference.py` writes (K_crop, crop, rays, the stage-1 network output, the pose before and after
each stage), with the renders the two stages see.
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
import official_reference  # noqa: E402

SIZE = 24


def ico(level):
    """An icosphere: unit vertices and outward triangles."""
    t = (1 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(level):
        cache, nf = {}, []
        for a, b, c in f:
            m = []
            for i, j in ((a, b), (b, c), (c, a)):
                key = (min(i, j), max(i, j))
                if key not in cache:
                    p = v[i] + v[j]
                    v.append(p / np.linalg.norm(p))
                    cache[key] = len(v) - 1
                m.append(cache[key])
            nf += [[a, m[0], m[2]], [b, m[1], m[0]], [c, m[2], m[1]], m]
        f = nf
    return np.array(v), np.array(f)


def write_ply(path, pts, faces, colors=None, uv=None, texture=None):
    """An ascii BOP-style PLY: x y z [red green blue] [texture_u texture_v], `comment TextureFile`."""
    with open(path, "w") as out:
        out.write("ply\nformat ascii 1.0\n")
        if texture:
            out.write(f"comment TextureFile {texture}\n")
        out.write(f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\n")
        if colors is not None:
            out.write("property uchar red\nproperty uchar green\nproperty uchar blue\n")
        if uv is not None:
            out.write("property float texture_u\nproperty float texture_v\n")
        out.write(f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
        for i, p in enumerate(pts):
            row = [f"{x:.6f}" for x in p]
            if colors is not None:
                row += [str(int(c)) for c in colors[i]]
            if uv is not None:
                row += [f"{x:.6f}" for x in uv[i]]
            out.write(" ".join(row) + "\n")
        for a, b, c in faces:
            out.write(f"3 {a} {b} {c}\n")


def load_ply(path):
    """bop_toolkit's `inout.load_ply` for the files above: pts, faces, colors, texture_uv, texture_file."""
    lines = open(path).read().splitlines()
    end = lines.index("end_header")
    header = lines[:end]
    nv = int(next(x for x in header if x.startswith("element vertex")).split()[-1])
    props = [x.split()[-1] for x in header if x.startswith("property") and "list" not in x]
    rows = np.array([[float(x) for x in line.split()] for line in lines[end + 1:end + 1 + nv]])
    faces = np.array([[int(x) for x in line.split()[1:]] for line in lines[end + 1 + nv:]])
    model = {"pts": rows[:, :3], "faces": faces}
    if "red" in props:
        i = props.index("red")
        model["colors"] = rows[:, i:i + 3]
    if "texture_u" in props:
        i = props.index("texture_u")
        model["texture_uv"] = rows[:, i:i + 2]
    for x in header:
        if x.startswith("comment TextureFile"):
            model["texture_file"] = x.split()[-1]
    return model


def models(out, rng, radius3):
    """Object 1: a bumpy ellipsoid with vertex colours; object 2: a squashed one with a UV texture; object 3:
    a vertex-coloured icosahedron stretched to an ellipsoid, of radius `radius3` mm."""
    v, f = ico(2)
    bump = 1 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1])
    pts1 = v * bump[:, None] * np.array([50.0, 35.0, 28.0]) + np.array([4.0, -3.0, 2.0])
    colors = rng.integers(30, 256, size=(len(v), 3))
    write_ply(os.path.join(out, "obj_000001.ply"), pts1, f, colors=colors)
    pts2 = v * np.array([40.0, 40.0, 22.0])
    u = 0.5 + np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi)
    w = 0.5 + np.arcsin(np.clip(v[:, 2], -1, 1)) / np.pi
    uv = np.stack([np.clip(u, 0.001, 0.999), np.clip(w, 0.001, 0.999)], 1)
    yy, xx = np.mgrid[0:2048, 0:2048]  # YCB-V's textures are 2048², which their loader shrinks to 1024²
    tex = np.stack([(xx // 3) % 256, (yy // 5) % 256, 255 * (((xx // 24) + (yy // 24)) % 2)], -1).astype(np.uint8)
    Image.fromarray(tex).save(os.path.join(out, "obj_000002.png"), optimize=True)
    write_ply(os.path.join(out, "obj_000002.ply"), pts2, f, uv=uv, texture="obj_000002.png")
    v, f = ico(0)
    pts3 = v * np.array([1.0, 0.7, 0.5])
    pts3 *= radius3 / np.linalg.norm(pts3, axis=1).max()
    write_ply(os.path.join(out, "obj_000003.ply"), pts3, f, colors=rng.integers(30, 256, size=(len(v), 3)))


def resize_references(out, texture):
    """Pillow's bicubic resizes for dprost's own resize: the texture shrunk to 1024² as their loader shrinks
    it, and an odd-sized piece of it stretched by non-integer factors."""
    img = Image.open(texture).convert("RGB")
    img.resize((1024, 1024), Image.BICUBIC).save(os.path.join(out, "resize_1024.png"))
    piece = img.crop((101, 57, 138, 80))
    piece.save(os.path.join(out, "resize_piece.png"))
    piece.resize((100, 61), Image.BICUBIC).save(os.path.join(out, "resize_piece_100x61.png"))


def rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors", required=True, help="a checkout of parkjaewoo0611/DProST")
    ap.add_argument("--pytorch3d", required=True, help="a checkout of pytorch3d (its Python package is used)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights-seed", type=int, default=1, help="the seed of official_reference.py's weights")
    ap.add_argument("--pixels", type=int, default=256, help="pixels per box at which values are kept")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    np.int = int  # the authors' loader predates NumPy 1.24
    official_env.setup(os.path.abspath(args.authors), os.path.abspath(args.pytorch3d), renderer=True)
    import torch

    official_env._module("utils.bop_toolkit")
    official_env._module("utils.bop_toolkit.bop_toolkit_lib")
    official_env._module("utils.bop_toolkit.bop_toolkit_lib.inout", load_ply=load_ply,
                         load_json=lambda p: json.load(open(p)), load_im=lambda p: np.array(Image.open(p)))
    import data_loader.mesh_loader as mesh_loader
    from utils.util import camera_update, RT_to_pytorch3d_RT

    model_dir = os.path.join(args.out, "models")
    os.makedirs(model_dir, exist_ok=True)
    models(model_dir, rng, official_reference.LM_APE_RADIUS)
    radius = {i: float(np.linalg.norm(load_ply(os.path.join(model_dir, f"obj_{i:06d}.ply"))["pts"], axis=1).max())
              for i in (1, 2, 3)}
    loader = mesh_loader.MeshesLoader.__new__(mesh_loader.MeshesLoader)
    loader.use_mesh, loader.N_pts, loader.device = True, 10, "cpu"
    loader.idx2radius, loader.MESH_DIR, loader.obj_list = radius, model_dir, [1, 2, 3]
    mesh_loader.sample_points_from_meshes = lambda mesh, n: torch.zeros(1, n, 3)
    meshes, _, _, _ = loader.load_meshes()

    cases, tensors = [], {"obj2.vertex_colors": meshes[2].textures.verts_features_packed().contiguous()}
    specs = [("centre", 1, 55.0, 55.0, 0.0, 0.0, 5.0), ("fxfy", 1, 62.0, 47.0, 1.5, -1.0, 5.5),
             ("offset", 2, 55.0, 55.0, -3.0, 2.5, 4.5), ("near", 2, 40.0, 44.0, 0.5, 0.5, 3.2),
             ("edge", 1, 55.0, 55.0, 9.0, -6.0, 5.0), ("far", 2, 90.0, 90.0, 0.0, 1.0, 11.0)]
    for name, obj, fx, fy, dx, dy, z in specs:
        k = np.array([[fx, 0, SIZE / 2 - 0.5 + dx], [0, fy, SIZE / 2 - 0.5 + dy], [0, 0, 1]])
        r = rotation(rng)
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), z])
        rt = np.eye(4)
        rt[:3, :3], rt[:3, 3] = r, t
        K = torch.tensor(k, dtype=torch.float32)[None]
        RT = RT_to_pytorch3d_RT(torch.tensor(rt, dtype=torch.float32)[None])
        renderer = camera_update(K, RT[:, :3, :3], RT[:, 3, :3], [SIZE, SIZE])
        out = renderer(meshes_world=meshes[obj])[0]
        tensors[f"{name}.rgb"] = (out[..., :3] / 255.0).contiguous()
        tensors[f"{name}.mask"] = (out[..., 3] > 0).to(torch.uint8).contiguous()
        cases.append({"name": name, "obj_id": obj, "k_crop": k.tolist(), "r": r.tolist(), "t": t.tolist()})
        print(f"{name}: {int(tensors[f'{name}.mask'].sum())} of {SIZE * SIZE} pixels hit", flush=True)
    from safetensors.torch import save_file

    save_file(tensors, os.path.join(args.out, "cases.safetensors"))
    with open(os.path.join(args.out, "cases.json"), "w") as f:
        json.dump({"size": SIZE, "radius": radius, "seed": args.seed, "cases": cases}, f, indent=1)
    resize_references(args.out, os.path.join(model_dir, "obj_000002.png"))
    cascade_case(args, rng, meshes[3], radius[3])


def cascade_case(args, rng, mesh, radius):
    """The authors' model in mesh mode on one frame and two boxes (see the module documentation)."""
    import torch
    from safetensors.numpy import save_file
    from pytorch3d.structures import join_meshes_as_batch
    from data_loader.data_loaders import PoseDataset
    from model.model import DProST

    W, H = official_reference.W, official_reference.H
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    R = official_reference.rotation(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi))
    t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(600, 750)])
    axes = [radius * 0.9, radius * 0.6, radius * 0.45]
    rgb, mask = official_reference.render(K, R, t, axes, official_reference.background(rng))
    data_dir = tempfile.mkdtemp(prefix="dprost-official-mesh-")
    Image.fromarray(rgb).save(os.path.join(args.out, "case_mesh.png"))
    Image.fromarray(mask).save(os.path.join(data_dir, "mask.png"))
    boxes = [official_reference.box_of(mask), [560.0, 300.0, 140.0, 130.0]]
    RT = np.eye(4)
    RT[:3, :3], RT[:3, 3] = R, t
    test = [{"image": os.path.join(args.out, "case_mesh.png"), "mask": os.path.join(data_dir, "mask.png"),
             "obj_id": official_reference.OBJ, "RT": RT, "K": K, "bbox_test": [x, y, x + w, y + h],
             "visib_fract": 1.0, "px_count_visib": 1} for (x, y, w, h) in boxes]
    with open(os.path.join(data_dir, "test.pickle"), "wb") as f:
        pickle.dump(test, f)
    dataset = PoseDataset(data_dir, [official_reference.OBJ], "test", 0.5)
    batch = [dataset[i] for i in range(len(test))]
    stack = lambda k: torch.stack([b[k] for b in batch])
    n = len(test)
    model = DProST(img_ratio=0.5, bbox_size=128, iteration=2, model_name="res34", N_z=64, mode="test")
    official_env.seed_model(model, args.weights_seed)
    model.eval()
    captured = {}
    hook = model.local_network["1"].register_forward_hook(lambda _m, _i, out: captured.update(out=out))
    with torch.no_grad():
        pred, P = model(stack("images"), None, None, stack("bboxes"), stack("Ks"), stack("RTs"),
                        join_meshes_as_batch([mesh] * n))
    hook.remove()
    pixels = rng.integers(0, 128, size=(n, args.pixels, 2))
    gather = lambda img: np.stack([img[b][:, pixels[b, :, 0], pixels[b, :, 1]] for b in range(n)])
    grid = P["grid_crop"][:, -1].numpy() / (1 - 2 / 64) * np.array([-1.0, -1.0, 1.0], np.float32)
    tensors = {
        "pixels": pixels.astype(np.int32),
        "k_crop": P["K_crop"].numpy(),
        "crop": gather(P["roi_feature"].numpy()),
        "rays": np.stack([grid[b][pixels[b, :, 0], pixels[b, :, 1]] for b in range(n)]),
        "network_stage1": captured["out"].numpy(),
    }
    for s in range(3):
        tensors[f"pose{s}"] = pred[s]["RT"].numpy()
    for s in range(2):
        proj = pred[s]["proj"].numpy()
        tensors[f"render{s}"] = gather(proj)
        tensors[f"silhouette{s}"] = np.packbits((np.abs(proj - 1 / 255).sum(1) > 0), axis=-1)
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, os.path.join(args.out, "case_mesh.safetensors"))
    with open(os.path.join(args.out, "case_mesh.json"), "w") as f:
        json.dump({"K": K.flatten().tolist(), "boxes": boxes, "radius": radius, "obj_id": 3,
                   "weights_seed": args.weights_seed}, f, indent=1)
    print("case mesh: poses", [pred[s]["RT"][:, :3, 3].tolist() for s in range(3)], flush=True)


if __name__ == "__main__":
    main()
