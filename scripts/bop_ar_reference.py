"""Reference numbers for dprost's BOP Challenge 2019 metrics (VSD, MSSD, MSPD, AR), from the BOP toolkit.

    python3 -m venv /tmp/bopenv
    /tmp/bopenv/bin/pip install "numpy<2" scipy imageio pypng Pillow vispy PyOpenGL
    EGL_PLATFORM=surfaceless /tmp/bopenv/bin/python scripts/bop_ar_reference.py \
        [--toolkit /tmp/bop_toolkit] [--dataset tests/fixtures/bop_tiny] [--out .../bop19_ar.json] [--no-write-estimates]

(the same three paths can be given as BOP_TOOLKIT_PATH, BOP_TINY_PATH and BOP19_AR_OUT). The toolkit is
github.com/thodan/bop_toolkit, used as a source checkout (put on PYTHONPATH by this script, not installed).

What it does:
1. Writes `estimates/est_ar_mixed.csv` into the dataset (skip with --no-write-estimates): pose estimates made
   from the ground truth with fixed perturbations (numpy seed 2057) that exercise the BOP19 protocol: several
   estimates per target with the best-scored one sometimes the worse one, a target with no estimate, an
   estimate farther from its GT than the object diameter, and for object 2 a GT pose composed with one of its
   discrete symmetries.
2. Builds a temporary copy of the dataset under --work (default /tmp/bop19_ar_work) named 'lm', since the
   toolkit only accepts dataset names it knows. Object ids are remapped ours->lm {1: 1, 2: 3} in scene_gt.json,
   test_targets_bop19.json, models_info.json, the model file names and the estimate CSVs; lm's other ids
   (2, 4..15) hold copies of object 1, because the toolkit loads every lm object.
3. Runs the toolkit's own scripts/eval_bop19_pose.py (renderer vispy, one worker, its default BOP19
   parameters) on est_4deg_8mm.csv and est_ar_mixed.csv.
4. Collects into --out (bop19_ar.json), per estimates file and in OUR object ids: the final AR scores, the
   recall at every threshold (pooled and per object), the per-estimate errors from errors_000002.json
   (MSSD in mm and MSPD in px before the toolkit's normalisation; VSD for each tau), and a plain-numpy
   recomputation of MSSD/MSPD as a check of the remap. It also renders every test GT instance with the
   toolkit's vispy renderer and compares it with the dataset's masks and depth.

Offscreen rendering: the toolkit's renderer_vispy.py sets PYOPENGL_PLATFORM=egl and vispy's 'egl' app; on a
headless Mesa machine EGL also needs EGL_PLATFORM=surfaceless (this script sets it when it is unset).

This is the reference for dprost's BOP19 metrics tests; infinite errors are written as the string "inf".
"""

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np

OURS_TO_LM = {1: 1, 2: 3}
LM_TO_OURS = {lm: ours for ours, lm in OURS_TO_LM.items()}
LM_OBJ_IDS = list(range(1, 16))
LM_FILLER = 1  # our object whose model and info fill lm's unused ids
SCENE_ID = 2
SPLIT = "test"
TOOLKIT_COMMIT = "cea62d651c7e395b2e1962b9749e4e89693c6ac4"
ESTIMATE_FILES = ["est_4deg_8mm.csv", "est_ar_mixed.csv"]

# The toolkit's BOP19 defaults (scripts/eval_bop19_pose.py), computed the same way it computes them.
VSD_DELTA = 15.0
VSD_TAUS = [float(x) for x in np.arange(0.05, 0.51, 0.05)]
VSD_TH = [float(x) for x in np.arange(0.05, 0.51, 0.05)]
MSSD_TH = [float(x) for x in np.arange(0.05, 0.51, 0.05)]
MSPD_TH = [float(x) for x in np.arange(5, 51, 5)]
N_TOP = -1
VISIB_GT_MIN = -1.0
MAX_SYM_DISC_STEP = 0.01


# ------------------------------------------------------------------------------------------------
# Small helpers.


def load_json(path):
    with open(path) as f:
        return json.load(f)


def save_json(path, content):
    with open(path, "w") as f:
        json.dump(content, f, indent=1, allow_nan=False)
        f.write("\n")


def finite_or_inf(x):
    """JSON has no infinity: write it as the string "inf"."""
    x = float(x)
    if np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def rodrigues(w):
    """Rotation matrix exp([w]x) for a rotation vector w (radians)."""
    theta = np.linalg.norm(w)
    if theta == 0:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def random_unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def read_ply_vertices(path):
    """x, y, z of every vertex of a binary little-endian PLY (plain numpy)."""
    with open(path, "rb") as f:
        props, n_vertex, in_vertex = [], 0, False
        while True:
            line = f.readline().decode("ascii").strip()
            if line == "end_header":
                break
            words = line.split()
            if words[0] == "element":
                in_vertex = words[1] == "vertex"
                if in_vertex:
                    n_vertex = int(words[2])
            elif words[0] == "property" and in_vertex:
                props.append((words[2], {"float": "<f4", "double": "<f8", "uchar": "u1"}[words[1]]))
        data = np.frombuffer(f.read(np.dtype(props).itemsize * n_vertex), dtype=np.dtype(props))
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)


def read_estimates(path):
    """Rows of a BOP19 CSV, each with est_id = its index among the rows of its (scene, image, object),
    in file order, which is how eval_calc_errors.py numbers them."""
    rows, counts = [], {}
    with open(path) as f:
        for i, r in enumerate(csv.DictReader(f)):
            key = (int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]))
            rows.append({
                "row": i,
                "scene_id": key[0],
                "im_id": key[1],
                "obj_id": key[2],
                "est_id": counts.get(key, 0),
                "score": float(r["score"]),
                "R": [float(x) for x in r["R"].split()],
                "t": [float(x) for x in r["t"].split()],
                "time": float(r["time"]),
            })
            counts[key] = counts.get(key, 0) + 1
    return rows


def write_estimates(path, rows):
    with open(path, "w") as f:
        f.write("scene_id,im_id,obj_id,score,R,t,time\n")
        for r in rows:
            f.write("{},{},{},{!r},{},{},{!r}\n".format(
                r["scene_id"], r["im_id"], r["obj_id"], float(r["score"]),
                " ".join(repr(float(x)) for x in np.ravel(r["R"])),
                " ".join(repr(float(x)) for x in np.ravel(r["t"])),
                float(r["time"])))


# ------------------------------------------------------------------------------------------------
# 1. The mixed estimates file.

# Per target (im_id, obj_id): the estimates, each (kind, rotation deg, translation mm, score). 'perturb' is
# R_e = exp([w]x) R_g, t_e = t_g + d with |w| = rotation, |d| = translation, random directions; 'sym' first
# replaces the GT by R_g S_R, t_g + R_g S_t (S = symmetries_discrete[sym]); 'far' adds a translation of
# `far` mm along the camera x axis on top of the perturbation. Target (1, 1) has no estimate on purpose.
MIXED_PLAN = {
    (0, 1): [("perturb", 15.0, 40.0, 0.90), ("perturb", 2.0, 4.0, 0.60), ("perturb", 1.0, 2.0, 0.30)],
    (0, 2): [("sym", 1.0, 2.0, 0.80, {"sym": 2}), ("perturb", 10.0, 20.0, 0.40)],
    (1, 2): [("perturb", 3.0, 5.0, 0.70), ("perturb", 20.0, 60.0, 0.20)],
    (2, 1): [("far", 2.0, 3.0, 0.95, {"far": 250.0}), ("perturb", 1.0, 2.0, 0.10)],
    (2, 2): [("perturb", 8.0, 15.0, 0.55), ("perturb", 4.0, 6.0, 0.50), ("perturb", 12.0, 30.0, 0.45)],
    (3, 1): [("perturb", 5.0, 10.0, 0.65), ("perturb", 1.0, 1.0, 0.35)],
    (3, 2): [("sym", 4.0, 6.0, 0.75, {"sym": 0}), ("perturb", 6.0, 8.0, 0.25)],
}
MIXED_TIME = {0: 0.25, 1: 0.5, 2: 0.75, 3: 1.0}  # one running time per image, as the toolkit requires
# The seed only sets the random directions. 2057 was picked by a one-off search over seeds (not part of this
# script; seeds 2019-4119 tried) so that no evaluated estimate's error lies close to a threshold: its VSD pixel
# counts are about 6 pixels or more from every threshold (a renderer that differs on a few edge pixels gives the
# same recalls), MSSD at least 0.3 mm and MSPD at least 0.3 px (see closest_to_threshold in bop19_ar.json).
MIXED_SEED = 2057


def make_mixed_estimates(dataset, seed=MIXED_SEED):
    rng = np.random.default_rng(seed)
    scene_gt = load_json(os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}", "scene_gt.json"))
    info = load_json(os.path.join(dataset, "models_eval", "models_info.json"))
    rows = []
    for (im_id, obj_id), plan in sorted(MIXED_PLAN.items()):
        gts = [g for g in scene_gt[str(im_id)] if g["obj_id"] == obj_id]
        assert len(gts) == 1
        R_g = np.reshape(gts[0]["cam_R_m2c"], (3, 3))
        t_g = np.array(gts[0]["cam_t_m2c"], float)
        for kind, rot_deg, trans_mm, score, *extra in plan:
            extra = extra[0] if extra else {}
            R_base, t_base = R_g, t_g
            if kind == "sym":
                syms = info[str(obj_id)].get("symmetries_discrete")
                assert syms, f"object {obj_id} has no discrete symmetry"
                S = np.reshape(syms[extra["sym"]], (4, 4))
                R_base, t_base = R_g @ S[:3, :3], t_g + R_g @ S[:3, 3]
            R_e = rodrigues(np.deg2rad(rot_deg) * random_unit(rng)) @ R_base
            t_e = t_base + trans_mm * random_unit(rng)
            if kind == "far":
                t_e = t_e + np.array([extra["far"], 0.0, 0.0])
            rows.append({"scene_id": SCENE_ID, "im_id": im_id, "obj_id": obj_id, "score": score,
                         "R": R_e, "t": t_e, "time": MIXED_TIME[im_id]})
    return rows


# ------------------------------------------------------------------------------------------------
# 2. The temporary 'lm' copy.


def lm_name(est_file):
    """est_4deg_8mm.csv -> est-4deg-8mm_lm-test.csv (the toolkit splits the name at '_')."""
    return os.path.splitext(est_file)[0].replace("_", "-") + "_lm-" + SPLIT + ".csv"


def build_lm_copy(dataset, work):
    if os.path.exists(work):
        shutil.rmtree(work)
    lm = os.path.join(work, "datasets", "lm")
    scene_src = os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}")
    scene_dst = os.path.join(lm, SPLIT, f"{SCENE_ID:06d}")
    os.makedirs(scene_dst)
    shutil.copy(os.path.join(dataset, "camera.json"), lm)
    shutil.copytree(os.path.join(scene_src, "depth"), os.path.join(scene_dst, "depth"))
    for name in ["scene_camera.json", "scene_gt_info.json"]:
        shutil.copy(os.path.join(scene_src, name), scene_dst)

    scene_gt = load_json(os.path.join(scene_src, "scene_gt.json"))
    for gts in scene_gt.values():
        for g in gts:
            g["obj_id"] = OURS_TO_LM[g["obj_id"]]
    save_json(os.path.join(scene_dst, "scene_gt.json"), scene_gt)

    targets = load_json(os.path.join(dataset, "test_targets_bop19.json"))
    for t in targets:
        t["obj_id"] = OURS_TO_LM[t["obj_id"]]
    save_json(os.path.join(lm, "test_targets_bop19.json"), targets)

    models_dst = os.path.join(lm, "models_eval")
    os.makedirs(models_dst)
    info = load_json(os.path.join(dataset, "models_eval", "models_info.json"))
    info_lm = {}
    for lm_id in LM_OBJ_IDS:
        ours = LM_TO_OURS.get(lm_id, LM_FILLER)
        shutil.copy(os.path.join(dataset, "models_eval", f"obj_{ours:06d}.ply"),
                    os.path.join(models_dst, f"obj_{lm_id:06d}.ply"))
        info_lm[str(lm_id)] = info[str(ours)]
    save_json(os.path.join(models_dst, "models_info.json"), info_lm)

    results = os.path.join(work, "results")
    os.makedirs(results)
    for est_file in ESTIMATE_FILES:
        rows = read_estimates(os.path.join(dataset, "estimates", est_file))
        for r in rows:
            r["obj_id"] = OURS_TO_LM[r["obj_id"]]
        write_estimates(os.path.join(results, lm_name(est_file)), rows)
    os.makedirs(os.path.join(work, "eval"))


# ------------------------------------------------------------------------------------------------
# 3. The toolkit run.


def toolkit_env(toolkit, work):
    env = dict(os.environ)
    env["PYTHONPATH"] = toolkit + os.pathsep + env.get("PYTHONPATH", "")
    # eval_bop19_pose.py starts its sub-scripts as plain "python": make that this interpreter.
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env["BOP_PATH"] = os.path.join(work, "datasets")
    env["BOP_NUM_WORKERS"] = "1"
    env.setdefault("EGL_PLATFORM", "surfaceless")
    return env


def run_toolkit(toolkit, work):
    cmd = [sys.executable, os.path.join(toolkit, "scripts", "eval_bop19_pose.py"),
           "--renderer_type=vispy",
           "--result_filenames=" + ",".join(lm_name(f) for f in ESTIMATE_FILES),
           "--results_path=" + os.path.join(work, "results"),
           "--eval_path=" + os.path.join(work, "eval"),
           "--targets_filename=test_targets_bop19.json",
           "--num_workers=1"]
    log_path = os.path.join(work, "toolkit_log.txt")
    print("Running:", " ".join(cmd), "(log:", log_path + ")")
    with open(log_path, "w") as log:
        rc = subprocess.call(cmd, env=toolkit_env(toolkit, work), stdout=log, stderr=subprocess.STDOUT)
    if rc != 0:
        sys.exit(f"eval_bop19_pose.py failed (rc {rc}); see {log_path}")
    with open(log_path) as f:
        warnings = sorted({ln.strip() for ln in f if "warn" in ln.lower()})
    return warnings


# ------------------------------------------------------------------------------------------------
# 4. Collecting the numbers.


def vsd_sign(tau):
    return "error=vsd_ntop={}_delta={:.3f}_tau={:.3f}".format(N_TOP, VSD_DELTA, tau)


def score_file(th):
    return "scores_th={:.3f}_min-visib={:.3f}.json".format(th, VISIB_GT_MIN)


def read_scores(path):
    s = load_json(path)
    obj_recalls = {str(LM_TO_OURS[int(k)]): v for k, v in s["obj_recalls"].items() if int(k) in LM_TO_OURS}
    return {
        "recall": s["recall"],
        "obj_recalls": obj_recalls,
        "mean_obj_recall": float(np.mean(list(obj_recalls.values()))),
        "toolkit_mean_obj_recall_over_15_lm_ids": s["mean_obj_recall"],
        "tp_count": s["tp_count"],
        "targets_count": s["targets_count"],
    }


def collect_recalls(res_dir, sign, ths):
    per_th = [read_scores(os.path.join(res_dir, sign, score_file(th))) for th in ths]
    out = {key: [s[key] for s in per_th] for key in
           ["recall", "mean_obj_recall", "toolkit_mean_obj_recall_over_15_lm_ids", "tp_count", "targets_count"]}
    out["obj_recalls"] = {o: [s["obj_recalls"][o] for s in per_th] for o in per_th[0]["obj_recalls"]}
    return out


def errors_by_key(path):
    return {(e["im_id"], e["obj_id"], e["est_id"]): e for e in load_json(path)}


def collect_file(dataset, work, est_file, models_pts, models_info, scene_gt, scene_camera):
    res_dir = os.path.join(work, "eval", os.path.splitext(lm_name(est_file))[0])
    final = load_json(os.path.join(res_dir, "scores_bop19.json"))

    vsd_recalls = [collect_recalls(res_dir, vsd_sign(tau), VSD_TH) for tau in VSD_TAUS]
    recalls = {
        "vsd": {"index": "[tau index][correct_th index]",
                **{k: [r[k] for r in vsd_recalls] for k in vsd_recalls[0] if k != "obj_recalls"},
                "obj_recalls": {o: [r["obj_recalls"][o] for r in vsd_recalls]
                                for o in vsd_recalls[0]["obj_recalls"]}},
        "mssd": collect_recalls(res_dir, f"error=mssd_ntop={N_TOP}", MSSD_TH),
        "mspd": collect_recalls(res_dir, f"error=mspd_ntop={N_TOP}", MSPD_TH),
    }

    err_file = f"errors_{SCENE_ID:06d}.json"
    mssd = errors_by_key(os.path.join(res_dir, f"error=mssd_ntop={N_TOP}", err_file))
    mspd = errors_by_key(os.path.join(res_dir, f"error=mspd_ntop={N_TOP}", err_file))
    vsd = [errors_by_key(os.path.join(res_dir, vsd_sign(tau), err_file)) for tau in VSD_TAUS]
    assert set(mssd) == set(mspd) and all(set(v) == set(mssd) for v in vsd)

    rows = read_estimates(os.path.join(dataset, "estimates", est_file))
    evaluated, not_evaluated, check = [], [], {"mssd": 0.0, "mspd": 0.0, "n": 0}
    for r in rows:
        key = (r["im_id"], OURS_TO_LM[r["obj_id"]], r["est_id"])
        if key not in mssd:
            not_evaluated.append({k: r[k] for k in ["row", "scene_id", "im_id", "obj_id", "est_id", "score"]})
            continue
        assert mssd[key]["score"] == r["score"]
        entry = {k: r[k] for k in ["row", "scene_id", "im_id", "obj_id", "est_id", "score", "R", "t"]}
        entry["errors"] = {}
        for gt_key in sorted(mssd[key]["errors"], key=int):
            gt = scene_gt[str(r["im_id"])][int(gt_key)]
            assert gt["obj_id"] == r["obj_id"]
            entry["errors"][gt_key] = {
                "mssd": finite_or_inf(mssd[key]["errors"][gt_key][0]),
                "mspd": finite_or_inf(mspd[key]["errors"][gt_key][0]),
                "vsd": [finite_or_inf(v[key]["errors"][gt_key][0]) for v in vsd],
            }
            # Plain-numpy MSSD / MSPD over the models_eval vertices in our ids: a check of the remap.
            own = numpy_mssd_mspd(r, gt, models_pts[r["obj_id"]], models_info[str(r["obj_id"])],
                                  np.reshape(scene_camera[str(r["im_id"])]["cam_K"], (3, 3)))
            tk_mssd, tk_mspd = mssd[key]["errors"][gt_key][0], mspd[key]["errors"][gt_key][0]
            diam = models_info[str(r["obj_id"])]["diameter"]
            if np.linalg.norm(np.subtract(r["t"], gt["cam_t_m2c"])) >= diam:
                assert np.isinf(tk_mssd)  # the toolkit's shortcut for non-overlapping spheres
            else:
                check["mssd"] = max(check["mssd"], abs(own[0] - tk_mssd))
            check["mspd"] = max(check["mspd"], abs(own[1] - tk_mspd))
            check["n"] += 1
        evaluated.append(entry)

    return {
        "closest_to_threshold": closest_to_threshold(evaluated, models_info),
        "final_scores": {k: final[k] for k in ["bop19_average_recall_vsd", "bop19_average_recall_mssd",
                                               "bop19_average_recall_mspd", "bop19_average_recall",
                                               "bop19_average_time_per_image"]},
        "recalls": recalls,
        "estimates_evaluated": evaluated,
        "estimates_not_evaluated": not_evaluated,
        "numpy_cross_check": {"gt_pairs_compared": check["n"], "max_abs_diff_mssd_mm": check["mssd"],
                              "max_abs_diff_mspd_px": check["mspd"]},
    }


def closest_to_threshold(evaluated, models_info):
    """The smallest |error - threshold| over the evaluated estimates, per error type (finite errors only):
    MSSD in mm (threshold x diameter), MSPD in px, VSD in VSD units."""
    out = {"mssd_mm": None, "mspd_px": None, "vsd": None}

    def update(key, value, where):
        if out[key] is None or value < out[key]["margin"]:
            out[key] = {"margin": value, "im_id": where[0], "obj_id": where[1], "gt_id": int(where[2])}

    for e in evaluated:
        for gt_key, err in e["errors"].items():
            where = (e["im_id"], e["obj_id"], gt_key)
            diam = models_info[str(e["obj_id"])]["diameter"]
            if err["mssd"] != "inf":
                update("mssd_mm", min(abs(err["mssd"] - th * diam) for th in MSSD_TH), where)
            update("mspd_px", min(abs(err["mspd"] - th) for th in MSPD_TH), where)
            update("vsd", min(abs(v - th) for v in err["vsd"] for th in VSD_TH), where)
    return out


def numpy_mssd_mspd(est, gt, pts, info, K):
    R_e, t_e = np.reshape(est["R"], (3, 3)), np.array(est["t"])
    R_g, t_g = np.reshape(gt["cam_R_m2c"], (3, 3)), np.array(gt["cam_t_m2c"])
    syms = [np.eye(4)] + [np.reshape(s, (4, 4)) for s in info.get("symmetries_discrete", [])]

    def project(P):
        p = P @ K.T
        return p[:, :2] / p[:, 2:]

    P_e = pts @ R_e.T + t_e
    d3, d2 = [], []
    for S in syms:
        P_g = pts @ (R_g @ S[:3, :3]).T + (R_g @ S[:3, 3] + t_g)
        d3.append(np.linalg.norm(P_e - P_g, axis=1).max())
        d2.append(np.linalg.norm(project(P_e) - project(P_g), axis=1).max())
    return min(d3), min(d2)


def render_check(toolkit, dataset, scene_gt, scene_camera):
    """Render each test GT instance with the toolkit's vispy renderer (our models_eval, our ids) and compare
    with the dataset's mask (full silhouette) and, where the instance is the front one, its depth."""
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    sys.path.insert(0, toolkit)
    from bop_toolkit_lib import inout
    from bop_toolkit_lib.rendering import renderer

    scene = os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}")
    camera = load_json(os.path.join(dataset, "camera.json"))
    ren = renderer.create_renderer(camera["width"], camera["height"], "vispy", mode="depth")
    for obj_id in OURS_TO_LM:
        ren.add_object(obj_id, os.path.join(dataset, "models_eval", f"obj_{obj_id:06d}.ply"))
    out = []
    for im_key in sorted(scene_gt, key=int):
        im_id = int(im_key)
        K = np.reshape(scene_camera[im_key]["cam_K"], (3, 3))
        depth = inout.load_depth(os.path.join(scene, "depth", f"{im_id:06d}.png")) * scene_camera[im_key][
            "depth_scale"]
        for gt_id, gt in enumerate(scene_gt[im_key]):
            d = ren.render_object(gt["obj_id"], np.reshape(gt["cam_R_m2c"], (3, 3)),
                                  np.reshape(gt["cam_t_m2c"], (3, 1)), K[0, 0], K[1, 1], K[0, 2], K[1, 2])["depth"]
            mask = inout.load_im(os.path.join(scene, "mask", f"{im_id:06d}_{gt_id:06d}.png")) > 0
            visib = inout.load_im(os.path.join(scene, "mask_visib", f"{im_id:06d}_{gt_id:06d}.png")) > 0
            front = (d > 0) & (depth > 0) & visib
            out.append({
                "im_id": im_id, "gt_id": gt_id, "obj_id": gt["obj_id"],
                "mask_pixels": int(mask.sum()),
                "render_pixels": int((d > 0).sum()),
                "pixels_render_vs_mask_differ": int(((d > 0) != mask).sum()),
                "front_pixels_compared": int(front.sum()),
                "max_abs_depth_diff_mm": float(np.abs(d[front] - depth[front]).max()),
            })
    return out


def valid_gts(im_key, gts, scene_gt_info, targets):
    """Which GT instances count (eval_calc_scores.py with visib_gt_min = -1): for each target object of the
    image, its inst_count most visible instances."""
    to_add = {t["obj_id"]: t["inst_count"] for t in targets
              if t["scene_id"] == SCENE_ID and t["im_id"] == int(im_key)}
    valid = [False] * len(gts)
    for i in sorted(range(len(gts)), key=lambda i: scene_gt_info[im_key][i]["visib_fract"], reverse=True):
        if to_add.get(gts[i]["obj_id"], 0) > 0:
            valid[i] = True
            to_add[gts[i]["obj_id"]] -= 1
    return valid


def reference_arguments(doc, out_env, work, keep_help):
    """The command line both reference scripts take: --toolkit, --dataset, --out, --work and
    --no-write-estimates; returns (args, dataset, toolkit) with the two paths made absolute."""
    here = os.path.dirname(os.path.abspath(__file__))
    fixture = os.path.join(here, "..", "tests", "fixtures", "bop_tiny")
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--toolkit", default=os.environ.get("BOP_TOOLKIT_PATH", "/tmp/bop_toolkit"))
    ap.add_argument("--dataset", default=os.environ.get("BOP_TINY_PATH", fixture))
    ap.add_argument("--out", default=os.environ.get(out_env))
    ap.add_argument("--work", default=work, help="scratch folder (deleted and rebuilt)")
    ap.add_argument("--no-write-estimates", action="store_true", help=keep_help)
    args = ap.parse_args()
    return args, os.path.abspath(args.dataset), os.path.abspath(args.toolkit)


def main():
    args, dataset, toolkit = reference_arguments(__doc__, "BOP19_AR_OUT", "/tmp/bop19_ar_work",
                                                 "keep the existing est_ar_mixed.csv")
    out_path = args.out or os.path.join(dataset, "bop19_ar.json")

    if not args.no_write_estimates:
        write_estimates(os.path.join(dataset, "estimates", "est_ar_mixed.csv"), make_mixed_estimates(dataset))

    build_lm_copy(dataset, args.work)
    warnings = run_toolkit(toolkit, args.work)

    scene = os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}")
    scene_gt = load_json(os.path.join(scene, "scene_gt.json"))
    scene_gt_info = load_json(os.path.join(scene, "scene_gt_info.json"))
    scene_camera = load_json(os.path.join(scene, "scene_camera.json"))
    models_info = load_json(os.path.join(dataset, "models_eval", "models_info.json"))
    models_pts = {o: read_ply_vertices(os.path.join(dataset, "models_eval", f"obj_{o:06d}.ply")) for o in OURS_TO_LM}

    results = {f: collect_file(dataset, args.work, f, models_pts, models_info, scene_gt, scene_camera)
               for f in ESTIMATE_FILES}

    targets = load_json(os.path.join(dataset, "test_targets_bop19.json"))
    gt_instances = {im: [{"gt_id": i, "obj_id": g["obj_id"], "visib_fract": scene_gt_info[im][i]["visib_fract"],
                          "valid": v} for i, (g, v) in enumerate(zip(gts, valid_gts(im, gts, scene_gt_info, targets)))]
                    for im, gts in sorted(scene_gt.items(), key=lambda kv: int(kv[0]))}

    report = {
        "description": "BOP Challenge 2019 metrics (VSD, MSSD, MSPD, their average recalls and AR) computed by the "
                       "official BOP toolkit on this dataset, for each estimates file. Object ids are this "
                       "dataset's. Made by scripts/bop_ar_reference.py.",
        "how": {
            "toolkit": "github.com/thodan/bop_toolkit commit " + TOOLKIT_COMMIT,
            "command": "scripts/eval_bop19_pose.py --renderer_type=vispy --num_workers=1 (which runs "
                       "eval_calc_errors.py and eval_calc_scores.py), on the CPU, vispy 'egl' app on Mesa "
                       "(EGL_PLATFORM=surfaceless, PYOPENGL_PLATFORM=egl)",
            "dataset_copy": "the scripts only accept dataset names they know, so they ran on a temporary copy "
                            "named 'lm' (split test, scene 2) with object ids remapped ours->lm {1: 1, 2: 3} in "
                            "scene_gt.json, test_targets_bop19.json, models_eval/models_info.json, the model file "
                            "names and the estimate CSVs (file est_X.csv as est-X_lm-test.csv); lm's other ids "
                            "(2, 4..15) held copies of object 1. All ids here are mapped back.",
            "lm_quirk": "the toolkit's per-object recalls cover all 15 lm ids, the unused ones with 0 targets and "
                        "recall 0, so its own mean_obj_recall is the sum over our 2 objects / 15; it is kept as "
                        "toolkit_mean_obj_recall_over_15_lm_ids, and mean_obj_recall here is the mean over our 2 "
                        "objects. The pooled `recall` and the final scores are unaffected.",
            "errors": "mssd in mm and mspd in px as in errors_000002.json, before eval_calc_scores.py divides mssd "
                      "by the diameter and multiplies mspd by 640 / image width (1 here). The toolkit sets mssd to "
                      "inf when |t_e - t_g| >= diameter, and vsd to 1.0 for every tau when the bounding-sphere "
                      "projections do not overlap; inf is written as the string \"inf\". Only the top "
                      "inst_count (= 1) estimates by score of each (image, object) target are evaluated "
                      "(n_top = -1); est_id is the index of an estimate among the CSV rows of its "
                      "(scene, image, object), in file order; row is its 0-based data row in the CSV. errors are "
                      "keyed by gt_id, the index in the image's scene_gt list (see gt_instances).",
            "matching": "an estimate is correct at threshold th when its error < th (strict); recall = correct "
                        "valid GT / valid GT, pooled over all targets; a target without an estimate counts as "
                        "missed. AR_VSD = mean over the 10 taus x 10 thresholds, AR_MSSD, AR_MSPD = mean over 10 "
                        "thresholds, AR = mean of the three.",
            "toolkit_warnings": warnings,
        },
        "parameters": {
            "vsd_delta_mm": VSD_DELTA,
            "vsd_taus": VSD_TAUS,
            "vsd_normalized_by_diameter": True,
            "vsd_cost": "step",
            "vsd_visib_mode": "bop19",
            "vsd_correct_th": VSD_TH,
            "mssd_correct_th_fraction_of_diameter": MSSD_TH,
            "mspd_correct_th_px_at_640_wide": MSPD_TH,
            "max_sym_disc_step": MAX_SYM_DISC_STEP,
            "n_top": N_TOP,
            "visib_gt_min": VISIB_GT_MIN,
            "note": "thresholds and taus are the toolkit's np.arange values, passed to its scripts as str(float) "
                    "(e.g. 0.15000000000000002)",
        },
        "scene_id": SCENE_ID,
        "diameters_mm": {o: models_info[o]["diameter"] for o in sorted(models_info)},
        "image_width": load_json(os.path.join(dataset, "camera.json"))["width"],
        "gt_instances": gt_instances,
        "mixed_estimates": {"file": "estimates/est_ar_mixed.csv", "seed": MIXED_SEED,
                            "plan": {f"{im},{obj}": [list(e[:4]) + ([e[4]] if len(e) > 4 else []) for e in plan]
                                     for (im, obj), plan in sorted(MIXED_PLAN.items())},
                            "plan_format": "'im_id,obj_id': [kind, rotation deg, translation mm, score, extra]; "
                                           "target 1,1 has no estimate"},
        "results": results,
        "render_vs_dataset": {
            "what": "each test GT instance rendered (depth) with the toolkit's vispy renderer from models_eval; "
                    "pixels_render_vs_mask_differ counts (render > 0) != (mask/{im}_{gt}.png > 0); "
                    "max_abs_depth_diff_mm is over pixels where render > 0, the dataset depth > 0 and "
                    "mask_visib > 0 (the dataset depth PNG holds whole mm)",
            "instances": render_check(toolkit, dataset, scene_gt, scene_camera),
        },
    }
    save_json(out_path, report)
    for f, r in results.items():
        print(f, json.dumps(r["final_scores"]), json.dumps(r["numpy_cross_check"]))
    print("Wrote", out_path)


if __name__ == "__main__":
    main()
