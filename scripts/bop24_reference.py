"""Reference numbers for dprost's BOP Challenge 2024 6D detection metrics (mAP over MSSD, MSSD in mm, MSPD),
from the BOP toolkit.

    python3 -m venv /tmp/bopenv
    /tmp/bopenv/bin/pip install "numpy<2" scipy imageio pypng Pillow vispy PyOpenGL
    EGL_PLATFORM=surfaceless /tmp/bopenv/bin/python scripts/bop24_reference.py \
        [--toolkit /tmp/bop_toolkit] [--dataset tests/fixtures/bop_tiny] [--out .../bop24_map.json] [--no-write-estimates]

(the same three paths can be given as BOP_TOOLKIT_PATH, BOP_TINY_PATH and BOP24_MAP_OUT). The toolkit is
github.com/thodan/bop_toolkit, used as a source checkout. The helpers of scripts/bop_ar_reference.py (the BOP19
reference) are imported from it.

What it does:
1. Writes into the dataset (skip with --no-write-estimates) `test_targets_bop24.json` (images 0, 1 and 2 of
   scene 2; image 3 is left out on purpose) and `estimates/est_detection.csv`: estimates made from the ground
   truth (numpy seed 2024) that exercise the detection protocol: one to three estimates near each GT of images
   0..3, the best-scored one sometimes the worse one, one of object 2 composed with a discrete symmetry; far
   false positives (150-300 mm off in the image plane), some scored above true positives; a duplicate of a
   well-estimated GT; a very good top-scored estimate of the GT that step 2 makes barely visible; in image 2,
   100 extra far false positives of object 1 with low scores and one good estimate of object 2 scored below
   them all, which the toolkit's 100-estimates-per-image cut drops. No two estimates share a score. Each
   estimate near a GT is redrawn (same random stream) until its MSSD is at least 0.5 mm from every threshold
   (relative x diameter, and mm) and its MSPD at least 0.5 px from every threshold (this replaces a seed search:
   with object 2's thresholds 0.5 to 2 mm apart, few seeds would pass for some twenty estimates). The margins
   the toolkit's own errors give are recorded. Also `estimates/est_detection_ties.csv`: the same estimates with
   their scores rounded to one decimal, so that equal scores (around image 2's 100-cut too) leave the order to
   the toolkit's tie rules. With --no-write-estimates the files are kept and the script
   stops if est_detection.csv is not what the plan makes.
2. Builds a temporary copy of the dataset named 'lm' under --work (bop_ar_reference.build_lm_copy: object ids
   remapped ours->lm {1: 1, 2: 3}, lm's other ids filled with copies of object 1), adds est_detection.csv and
   test_targets_bop24.json to it, and sets visib_fract of image 1, gt_id 0 (object 2) to 0.05 in the copy's
   scene_gt_info.json, below the toolkit's visib_gt_min 0.1. The fixture itself is not patched.
3. Runs the toolkit's own scripts/eval_bop24_pose.py (one worker, its default parameters,
   --targets_filename=test_targets_bop24.json) on est_detection.csv, est_detection_ties.csv, est_ar_mixed.csv
   and est_4deg_8mm.csv.
   MSSD and MSPD need no rendering.
4. Collects into --out (bop24_map.json), per estimates file and in OUR object ids: the final scores
   (scores_bop24.json), the AP of each object at each threshold, the number of targets per object, how many
   estimates the toolkit evaluated, every (estimate, GT) error of errors_000002.json, and the smallest distance
   of an error to a threshold. As checks it recomputes every AP twice with plain numpy: from the toolkit's
   matches files, and from the toolkit's errors with its greedy matching redone here; both must agree exactly.
   Under detection_estimates.what_if it gives est_detection.csv's mAPs with one rule of the protocol changed
   (no visib patch, the low-visibility GT's estimate kept as a false positive, no 100-cut, image 3 included),
   from this script's own errors and matching, which reproduce the toolkit's mAPs.

Infinite errors are written as the string "inf".
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bop_ar_reference as bar  # noqa: E402

SCENE_ID = bar.SCENE_ID
SPLIT = bar.SPLIT
OURS_TO_LM = bar.OURS_TO_LM
LM_TO_OURS = bar.LM_TO_OURS
TARGET_IMAGES = [0, 1, 2]
TARGETS_FILE = "test_targets_bop24.json"
DETECTION_FILE = "est_detection.csv"
TIES_FILE = "est_detection_ties.csv"
ESTIMATE_FILES = [DETECTION_FILE, TIES_FILE, "est_ar_mixed.csv", "est_4deg_8mm.csv"]
VISIB_PATCH = {"scene_id": SCENE_ID, "im_id": 1, "gt_id": 0, "visib_fract": 0.05}

# The toolkit's BOP24 defaults (scripts/eval_bop24_pose.py), computed the same way it computes them.
VISIB_GT_MIN = 0.1
MAX_PER_IMAGE = 100
ERROR_TYPES = {
    "mssd": {"sign": "error=mssd_ntop=0", "ths": [float(x) for x in np.arange(0.05, 0.51, 0.05)]},
    "mssd_mm": {"sign": "error=mssd_ntop=0", "ths": [float(x) for x in range(2, 21, 2)]},
    "mspd": {"sign": "error=mspd_ntop=0", "ths": [float(x) for x in np.arange(5, 51, 5)]},
}

# Per target (im_id, obj_id): the estimates, each (kind, rotation deg, translation mm, score, extra), as in
# bop_ar_reference.MIXED_PLAN: 'perturb' is R_e = exp([w]x) R_g, t_e = t_g + d with |w| = rotation,
# |d| = translation, random directions; 'sym' first replaces the GT by R_g S_R, t_g + R_g S_t
# (S = symmetries_discrete[sym]); 'far' is a perturbation plus an offset of extra["far"] mm in a random
# direction of the camera's x-y plane. extra["role"] names what the estimate tests.
DETECTION_PLAN = {
    (0, 1): [("far", 5.0, 0.0, 0.97, {"far": 180.0, "role": "fp_above_tp"}),
             ("perturb", 0.5, 1.0, 0.92),
             ("perturb", 1.5, 2.5, 0.70, {"role": "duplicate"})],
    (0, 2): [("perturb", 12.0, 12.0, 0.88, {"role": "top_scored_but_worse"}),
             ("sym", 3.0, 7.0, 0.58, {"sym": 1}),
             ("far", 5.0, 0.0, 0.35, {"far": 220.0})],
    (1, 1): [("far", 5.0, 0.0, 0.85, {"far": 250.0, "role": "fp_above_tp"}),
             ("perturb", 20.0, 25.0, 0.80, {"role": "top_scored_but_worse"}),
             ("perturb", 8.0, 10.0, 0.1537, {"role": "tp_among_the_image_2_extras"})],
    (1, 2): [("perturb", 0.3, 0.5, 0.99, {"role": "ignored"}),
             ("far", 5.0, 0.0, 0.30, {"far": 160.0})],
    (2, 1): [("perturb", 4.0, 6.0, 0.75),
             ("far", 5.0, 0.0, 0.50, {"far": 200.0})],
    (2, 2): [("far", 5.0, 0.0, 0.60, {"far": 280.0, "role": "fp_above_tp"}),
             ("perturb", 12.0, 20.0, 0.40),
             ("perturb", 2.0, 4.0, 0.004, {"role": "cut"})],
    (3, 1): [("perturb", 1.0, 2.0, 0.95, {"role": "image_not_a_target"}),
             ("far", 5.0, 0.0, 0.90, {"far": 170.0, "role": "image_not_a_target"})],
    (3, 2): [("perturb", 1.0, 2.0, 0.96, {"role": "image_not_a_target"}),
             ("far", 5.0, 0.0, 0.42, {"far": 240.0, "role": "image_not_a_target"})],
}
# Image 2's extra false positives of object 1: 10 deg rotation, 150-300 mm off, scores 0.0501, 0.0521, ..., 0.2481.
EXTRA_FP = {"im_id": 2, "obj_id": 1, "count": 100, "rot_deg": 10.0, "far_mm": (150.0, 300.0),
            "score_first": 0.0501, "score_step": 0.002}
DETECTION_TIME = bar.MIXED_TIME
DETECTION_SEED = 2024
GEN_MARGIN = 0.5  # mm for MSSD, px for MSPD: how far from a threshold a near-GT estimate is redrawn
MAX_REDRAWS = 1000


def save_compact_json(path, content):
    """Indented JSON with lists of numbers on one line and each element of a list of dicts on its own line."""

    def dump(x, indent):
        pad = " " * indent
        if isinstance(x, dict):
            if not x:
                return "{}"
            items = [f'{pad} {json.dumps(str(k))}: {dump(v, indent + 1)}' for k, v in x.items()]
            return "{\n" + ",\n".join(items) + "\n" + pad + "}"
        if isinstance(x, list) and x and all(isinstance(e, dict) for e in x) and indent > 0:
            return "[\n" + ",\n".join(pad + " " + json.dumps(e, allow_nan=False) for e in x) + "\n" + pad + "]"
        if isinstance(x, list) and any(isinstance(e, (dict, list)) for e in x):
            return "[\n" + ",\n".join(pad + " " + dump(e, indent + 1) for e in x) + "\n" + pad + "]"
        return json.dumps(x, allow_nan=False)

    with open(path, "w") as f:
        f.write(dump(content, 0) + "\n")


# ------------------------------------------------------------------------------------------------
# 1. The targets and the detection estimates.


def threshold_margins(mssd, mspd, diameter):
    """Distance of MSSD (mm) to the relative and mm thresholds and of MSPD (px) to its thresholds."""
    out = {"mssd": None, "mssd_mm": None,
           "mspd": min(abs(mspd - th) for th in ERROR_TYPES["mspd"]["ths"])}
    if np.isfinite(mssd):
        out["mssd"] = min(abs(mssd - th * diameter) for th in ERROR_TYPES["mssd"]["ths"])
        out["mssd_mm"] = min(abs(mssd - th) for th in ERROR_TYPES["mssd_mm"]["ths"])
    return out


def own_errors(R_e, t_e, gt, pts, info, K):
    mssd, mspd = bar.numpy_mssd_mspd({"R": R_e, "t": t_e}, gt, pts, info, K)
    if np.linalg.norm(np.subtract(t_e, gt["cam_t_m2c"])) >= info["diameter"]:
        mssd = float("inf")  # the toolkit's shortcut for non-overlapping spheres
    return mssd, mspd


def draw_pose(rng, kind, rot_deg, trans_mm, extra, R_g, t_g, info):
    R_base, t_base = R_g, t_g
    if kind == "sym":
        S = np.reshape(info["symmetries_discrete"][extra["sym"]], (4, 4))
        R_base, t_base = R_g @ S[:3, :3], t_g + R_g @ S[:3, 3]
    R_e = bar.rodrigues(np.deg2rad(rot_deg) * bar.random_unit(rng)) @ R_base
    t_e = t_base + trans_mm * bar.random_unit(rng)
    if kind == "far":
        a = rng.uniform(0.0, 2.0 * np.pi)
        t_e = t_e + extra["far"] * np.array([np.cos(a), np.sin(a), 0.0])
    return R_e, t_e


def acceptable(role, errs, diameter, ref_errs):
    mssd, mspd = errs
    m = threshold_margins(mssd, mspd, diameter)
    if m["mspd"] < GEN_MARGIN:
        return False
    if np.isfinite(mssd) and min(m["mssd"], m["mssd_mm"]) < GEN_MARGIN:
        return False
    if role == "ignored":
        # matched at every threshold, so ignored at every threshold
        return (mssd < ERROR_TYPES["mssd_mm"]["ths"][0] - GEN_MARGIN
                and mssd < ERROR_TYPES["mssd"]["ths"][0] * diameter - GEN_MARGIN
                and mspd < ERROR_TYPES["mspd"]["ths"][0] - GEN_MARGIN)
    if role == "duplicate":
        # worse than the better-scored estimate of its GT in both errors, so a false positive at every threshold
        return mssd > ref_errs[0] and mspd > ref_errs[1]
    return True


def make_detection_estimates(dataset, seed=DETECTION_SEED):
    rng = np.random.default_rng(seed)
    scene = os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}")
    scene_gt = bar.load_json(os.path.join(scene, "scene_gt.json"))
    scene_camera = bar.load_json(os.path.join(scene, "scene_camera.json"))
    info = bar.load_json(os.path.join(dataset, "models_eval", "models_info.json"))
    pts = {o: bar.read_ply_vertices(os.path.join(dataset, "models_eval", f"obj_{o:06d}.ply")) for o in OURS_TO_LM}
    rows, redraws, plan_rows = [], 0, []
    for (im_id, obj_id), plan in sorted(DETECTION_PLAN.items()):
        gts = [g for g in scene_gt[str(im_id)] if g["obj_id"] == obj_id]
        assert len(gts) == 1
        gt = gts[0]
        R_g, t_g = np.reshape(gt["cam_R_m2c"], (3, 3)), np.array(gt["cam_t_m2c"], float)
        K = np.reshape(scene_camera[str(im_id)]["cam_K"], (3, 3))
        oi = info[str(obj_id)]
        specs = [tuple(e) if len(e) == 5 else tuple(e) + ({},) for e in plan]
        if (im_id, obj_id) == (EXTRA_FP["im_id"], EXTRA_FP["obj_id"]):
            for k in range(EXTRA_FP["count"]):
                specs.append(("far", EXTRA_FP["rot_deg"], 0.0,
                              round(EXTRA_FP["score_first"] + EXTRA_FP["score_step"] * k, 4),
                              {"far": float(rng.uniform(*EXTRA_FP["far_mm"])), "role": "extra_fp"}))
        prev_errs = None
        for kind, rot_deg, trans_mm, score, extra in specs:
            role = extra.get("role", "fp" if kind == "far" else "tp")
            for attempt in range(MAX_REDRAWS):
                R_e, t_e = draw_pose(rng, kind, rot_deg, trans_mm, extra, R_g, t_g, oi)
                errs = own_errors(R_e, t_e, gt, pts[obj_id], oi, K)
                if acceptable(role, errs, oi["diameter"], prev_errs):
                    break
                redraws += 1
            else:
                sys.exit(f"no acceptable draw for {(im_id, obj_id, role)}")
            if kind != "far":
                prev_errs = errs
            rows.append({"scene_id": SCENE_ID, "im_id": im_id, "obj_id": obj_id, "score": score,
                         "R": R_e, "t": t_e, "time": DETECTION_TIME[im_id]})
            plan_rows.append({"row": len(rows) - 1, "im_id": im_id, "obj_id": obj_id, "kind": kind,
                              "rot_deg": rot_deg, "trans_mm": trans_mm, "score": score, "role": role,
                              "own_mssd_mm": bar.finite_or_inf(errs[0]), "own_mspd_px": float(errs[1])})
    for o in OURS_TO_LM:
        scores = [r["score"] for r in rows if r["obj_id"] == o]
        assert len(set(scores)) == len(scores), f"tied scores for object {o}"
    for im in {r["im_id"] for r in rows}:
        scores = [r["score"] for r in rows if r["im_id"] == im]
        assert len(set(scores)) == len(scores), f"tied scores in image {im}"
    return rows, plan_rows, redraws


def tied(rows):
    """The same estimates with their scores rounded to one decimal: many equal scores, around the 100-cut of
    image 2 too, so the order the toolkit gives equals decides both the cut and the ranking."""
    return [dict(r, score=round(float(r["score"]), 1)) for r in rows]


def write_targets(dataset):
    targets = [{"im_id": im, "scene_id": SCENE_ID} for im in TARGET_IMAGES]
    with open(os.path.join(dataset, TARGETS_FILE), "w") as f:
        f.write("[\n" + ",\n".join("  " + json.dumps(t) for t in targets) + "\n]\n")


# ------------------------------------------------------------------------------------------------
# 2. The temporary 'lm' copy (bop_ar_reference's, plus the BOP24 parts).


def build_lm_copy(dataset, work):
    bar.build_lm_copy(dataset, work)
    lm = os.path.join(work, "datasets", "lm")
    shutil.copy(os.path.join(dataset, TARGETS_FILE), lm)
    for name in [DETECTION_FILE, TIES_FILE]:
        rows = bar.read_estimates(os.path.join(dataset, "estimates", name))
        for r in rows:
            r["obj_id"] = OURS_TO_LM[r["obj_id"]]
        bar.write_estimates(os.path.join(work, "results", bar.lm_name(name)), rows)

    info_path = os.path.join(lm, SPLIT, f"{SCENE_ID:06d}", "scene_gt_info.json")
    info = bar.load_json(info_path)
    info[str(VISIB_PATCH["im_id"])][VISIB_PATCH["gt_id"]]["visib_fract"] = VISIB_PATCH["visib_fract"]
    bar.save_json(info_path, info)


# ------------------------------------------------------------------------------------------------
# 3. The toolkit run.


def run_toolkit(toolkit, work):
    cmd = [sys.executable, os.path.join(toolkit, "scripts", "eval_bop24_pose.py"),
           "--result_filenames=" + ",".join(bar.lm_name(f) for f in ESTIMATE_FILES),
           "--results_path=" + os.path.join(work, "results"),
           "--eval_path=" + os.path.join(work, "eval"),
           "--targets_filename=" + TARGETS_FILE,
           "--num_workers=1"]
    log_path = os.path.join(work, "toolkit_log.txt")
    print("Running:", " ".join(cmd), "(log:", log_path + ")")
    with open(log_path, "w") as log:
        rc = subprocess.call(cmd, env=bar.toolkit_env(toolkit, work), stdout=log, stderr=subprocess.STDOUT)
    if rc != 0:
        sys.exit(f"eval_bop24_pose.py failed (rc {rc}); see {log_path}")
    with open(log_path) as f:
        lines = [ln.strip() for ln in f]
    skipped = sorted({int(ln.split("Object ")[1].split()[0]) for ln in lines if "not found in the dataset" in ln})
    warnings = sorted({ln for ln in lines if "warn" in ln.lower() and "Ignoring" not in ln
                       and "not found in the dataset" not in ln})
    ignored = [int(ln.split("Ignored ")[1].split()[0]) for ln in lines if "Ignored" in ln and "estimates." in ln]
    assert len(ignored) == 4 * len(ESTIMATE_FILES)
    return warnings, skipped, {f: ignored[4 * i:4 * i + 4] for i, f in enumerate(ESTIMATE_FILES)}


# ------------------------------------------------------------------------------------------------
# 4. Collecting the numbers.


def detection_est_ids(rows):
    """(im_id, obj_id, est_id) -> row, as eval_bop24's loading assigns est_id: inout.load_bop_results groups the
    rows by image, stably sorts each image's rows by decreasing score and keeps the first 100; est_id is then
    the index of a row among the kept rows of its (scene, image, object)."""
    by_im = {}
    for r in rows:
        by_im.setdefault((r["scene_id"], r["im_id"]), []).append(r)
    out, kept = {}, set()
    for key, im_rows in by_im.items():
        counts = {}
        for r in sorted(im_rows, key=lambda r: r["score"], reverse=True)[:MAX_PER_IMAGE]:
            n = counts.get(r["obj_id"], 0)
            out[(r["im_id"], r["obj_id"], n)] = r
            counts[r["obj_id"]] = n + 1
            kept.add(r["row"])
    return out, kept


def score_path(res_dir, error_type, th):
    return os.path.join(res_dir, ERROR_TYPES[error_type]["sign"],
                        "scores_th={:.3f}_min-visib={:.3f}.json".format(th, VISIB_GT_MIN))


def matches_path(res_dir, error_type, th):
    return os.path.join(res_dir, ERROR_TYPES[error_type]["sign"],
                        "matches_th={:.3f}_min-visib={:.3f}.json".format(th, VISIB_GT_MIN))


def coco_ap(is_tp_sorted, num_gt):
    """COCO's 101-point interpolated AP of a ranked list of detections."""
    tp = np.cumsum(is_tp_sorted)
    fp = np.cumsum(~np.asarray(is_tp_sorted, bool))
    recall = tp / num_gt
    precision = tp / np.maximum(tp + fp, 1)
    values = []
    for r in np.linspace(0.0, 1.0, 101):
        reached = precision[recall >= r]
        values.append(reached.max() if reached.size else 0.0)
    return float(np.mean(values))


def ap_from_matches(matches, errs, lm_obj):
    """Per-object AP from the toolkit's matches (one per GT) and its errors file (one per estimate)."""
    ignored, matched, num_gt = set(), set(), 0
    for m in matches:
        if m["obj_id"] != lm_obj:
            continue
        sig = (m["im_id"], m["est_id"])
        if m["gt_visib_fract"] >= VISIB_GT_MIN:
            num_gt += 1
            if m["est_id"] != -1:
                matched.add(sig)
        elif m["est_id"] != -1:
            ignored.add(sig)
    ests = [e for e in errs if e["obj_id"] == lm_obj and (e["im_id"], e["est_id"]) not in ignored]
    ests.sort(key=lambda e: e["score"], reverse=True)
    return coco_ap([(e["im_id"], e["est_id"]) in matched for e in ests], num_gt), num_gt


def ap_from_errors(errs, gt_visib, lm_obj, scale, th, drop_ignored=True):
    """Per-object AP with the toolkit's greedy matching redone here from its errors: per image, estimates in
    decreasing score take the not yet matched GT of lowest error / scale below th; estimates matched to a GT
    with visib_fract < 0.1 are dropped (kept as false positives if not drop_ignored) and those GTs are not
    counted. gt_visib: (im_id, gt_id) -> visib_fract for the GTs of lm_obj in the target images."""
    by_im = {}
    for e in errs:
        if e["obj_id"] == lm_obj:
            by_im.setdefault(e["im_id"], []).append(e)
    ranked = []
    for im_id, es in by_im.items():
        taken = set()
        for e in sorted(es, key=lambda e: e["score"], reverse=True):
            best, best_err = None, th
            for gt_id, v in e["errors"].items():
                if gt_id not in taken and v[0] / scale < best_err:
                    best, best_err = gt_id, v[0] / scale
            if best is not None:
                taken.add(best)
                if gt_visib[(im_id, best)] < VISIB_GT_MIN:
                    if drop_ignored:
                        continue
                    best = None
            ranked.append((e["score"], best is not None))
    ranked.sort(key=lambda x: x[0], reverse=True)
    num_gt = sum(1 for v in gt_visib.values() if v >= VISIB_GT_MIN)
    return coco_ap([x[1] for x in ranked], num_gt), num_gt


def sensitivity(plan_rows, scene_gt, gt_info, diameters):
    """bop24 mAPs of est_detection.csv with this script's numpy errors (plan_rows, our ids) and matching, under
    the toolkit's protocol and with one of its rules changed: what an implementation that misses the rule gets."""
    def maps(images, cut=True, patch=True, drop_ignored=True):
        rows = [p for p in plan_rows if p["im_id"] in images]
        if cut:
            keep = set()
            for im in images:
                ranked = sorted((p for p in rows if p["im_id"] == im), key=lambda p: p["score"], reverse=True)
                keep |= {p["row"] for p in ranked[:MAX_PER_IMAGE]}
            rows = [p for p in rows if p["row"] in keep]
        out = {}
        for t, spec in ERROR_TYPES.items():
            aps = []
            for o in sorted(OURS_TO_LM):
                gt_ids = {im: [i for i, g in enumerate(scene_gt[str(im)]) if g["obj_id"] == o] for im in images}
                errs = [{"im_id": p["im_id"], "obj_id": o, "score": p["score"],
                         "errors": {gt_ids[p["im_id"]][0]: [float(p["own_mssd_mm"] if t.startswith("mssd")
                                                                  else p["own_mspd_px"])]}}
                        for p in rows if p["obj_id"] == o]
                vis = {(im, i): gt_info[str(im)][i]["visib_fract"] for im in images for i in gt_ids[im]}
                key = (VISIB_PATCH["im_id"], VISIB_PATCH["gt_id"])
                if patch and key in vis:
                    vis[key] = VISIB_PATCH["visib_fract"]
                scale = diameters[o] if t == "mssd" else 1.0
                aps.append(np.mean([ap_from_errors(errs, vis, o, scale, th, drop_ignored)[0] for th in spec["ths"]]))
            out["bop24_mAP_" + t] = float(np.mean(aps))
        out["bop24_mAP"] = (out["bop24_mAP_mssd"] + out["bop24_mAP_mspd"]) / 2
        return out

    return {
        "what": "bop24 mAPs of est_detection.csv recomputed with this script's numpy errors and matching (its "
                "errors agree with the toolkit's to 1e-12): as the toolkit does, then with one rule changed",
        "toolkit_protocol": maps(TARGET_IMAGES),
        "no_visib_patch": maps(TARGET_IMAGES, patch=False),
        "estimate_of_low_visib_gt_kept_as_fp": maps(TARGET_IMAGES, drop_ignored=False),
        "no_100_cut": maps(TARGET_IMAGES, cut=False),
        "image_3_included": maps(TARGET_IMAGES + [3]),
    }


def collect_file(dataset, work, est_file, lm_scene_gt, lm_gt_info, diameters_lm):
    res_dir = os.path.join(work, "eval", os.path.splitext(bar.lm_name(est_file))[0])
    final = bar.load_json(os.path.join(res_dir, "scores_bop24.json"))
    rows = bar.read_estimates(os.path.join(dataset, "estimates", est_file))
    id_to_row, kept = detection_est_ids([dict(r, obj_id=OURS_TO_LM[r["obj_id"]]) for r in rows])

    err_file = f"errors_{SCENE_ID:06d}.json"
    errs = {t: bar.load_json(os.path.join(res_dir, ERROR_TYPES[t]["sign"], err_file)) for t in ["mssd", "mspd"]}
    for e in errs["mssd"] + errs["mspd"]:
        e["errors"] = {int(k): v for k, v in e["errors"].items()}
    mspd_by_key = {(e["im_id"], e["obj_id"], e["est_id"]): e for e in errs["mspd"]}
    assert len(mspd_by_key) == len(errs["mssd"])

    pair_errors, evaluated_rows = [], set()
    for e in errs["mssd"]:
        key = (e["im_id"], e["obj_id"], e["est_id"])
        r = id_to_row[key]
        assert r["score"] == e["score"] and key in mspd_by_key
        evaluated_rows.add(r["row"])
        for gt_id in sorted(e["errors"]):
            assert lm_scene_gt[str(e["im_id"])][gt_id]["obj_id"] == e["obj_id"]
            mssd, mspd = e["errors"][gt_id][0], mspd_by_key[key]["errors"][gt_id][0]
            pair_errors.append({"row": r["row"], "im_id": e["im_id"], "obj_id": LM_TO_OURS[e["obj_id"]],
                                "est_id": e["est_id"], "score": e["score"], "gt_id": gt_id,
                                "mssd_mm": bar.finite_or_inf(mssd), "mspd_px": bar.finite_or_inf(mspd)})

    not_evaluated = {"not_in_top_100_of_its_image": [], "image_not_a_target": []}
    for r in rows:
        if r["row"] in evaluated_rows:
            continue
        if r["im_id"] not in TARGET_IMAGES:
            not_evaluated["image_not_a_target"].append(r["row"])
        else:
            assert r["row"] not in kept
            not_evaluated["not_in_top_100_of_its_image"].append(r["row"])

    closest = {t: None for t in ERROR_TYPES}
    for p in pair_errors:
        m = threshold_margins(float(p["mssd_mm"]), float(p["mspd_px"]),
                              diameters_lm[OURS_TO_LM[p["obj_id"]]])
        for t, v in m.items():
            if v is not None and (closest[t] is None or v < closest[t]["margin"]):
                closest[t] = {"margin": v, "row": p["row"], "im_id": p["im_id"], "obj_id": p["obj_id"]}

    gt_visib = {}
    for im in TARGET_IMAGES:
        for gt_id, g in enumerate(lm_scene_gt[str(im)]):
            gt_visib[(im, gt_id)] = lm_gt_info[str(im)][gt_id]["visib_fract"]

    ap, num_targets, check = {}, None, {"max_abs_diff_from_matches": 0.0, "max_abs_diff_from_errors": 0.0,
                                        "aps_compared": 0}
    for t, spec in ERROR_TYPES.items():
        per_obj = {str(o): [] for o in sorted(OURS_TO_LM)}
        err_list = errs["mssd" if t.startswith("mssd") else "mspd"]
        for th in spec["ths"]:
            s = bar.load_json(score_path(res_dir, t, th))
            matches = bar.load_json(matches_path(res_dir, t, th))
            nt = {str(LM_TO_OURS[int(k)]): v for k, v in s["num_targets_per_object"].items() if int(k) in LM_TO_OURS}
            assert all(v == 0 for k, v in s["num_targets_per_object"].items() if int(k) not in LM_TO_OURS)
            assert num_targets is None or nt == num_targets
            num_targets = nt
            for o in sorted(OURS_TO_LM):
                lm_obj = OURS_TO_LM[o]
                tk = s["scores"][str(lm_obj)]
                per_obj[str(o)].append(tk)
                own_m, n_m = ap_from_matches(matches, err_list, lm_obj)
                obj_visib = {k: v for k, v in gt_visib.items() if lm_scene_gt[str(k[0])][k[1]]["obj_id"] == lm_obj}
                own_e, n_e = ap_from_errors(err_list, obj_visib, lm_obj,
                                            diameters_lm[lm_obj] if t == "mssd" else 1.0, th)
                assert n_m == n_e == nt[str(o)]
                check["max_abs_diff_from_matches"] = max(check["max_abs_diff_from_matches"], abs(own_m - tk))
                check["max_abs_diff_from_errors"] = max(check["max_abs_diff_from_errors"], abs(own_e - tk))
                check["aps_compared"] += 1
        ap[t] = {"thresholds": spec["ths"], "per_object": per_obj}
    check["mAP_from_per_object_ap"] = {
        t: float(np.mean([np.mean(v) for o, v in ap[t]["per_object"].items() if num_targets[o] > 0]))
        for t in ap}
    assert check["max_abs_diff_from_matches"] == 0.0 and check["max_abs_diff_from_errors"] == 0.0, check
    for t, key in [("mssd", "bop24_mAP_mssd"), ("mssd_mm", "bop24_mAP_mssd_mm"), ("mspd", "bop24_mAP_mspd")]:
        assert abs(check["mAP_from_per_object_ap"][t] - final[key]) < 1e-12

    return {
        "final_scores": final,
        "ap": ap,
        "num_targets_per_object": num_targets,
        "estimates_in_file": len(rows),
        "estimates_evaluated": len(errs["mssd"]),
        "rows_not_evaluated": not_evaluated,
        "closest_to_threshold": closest,
        "numpy_cross_check": check,
        "pair_errors": pair_errors,
    }


def main():
    args, dataset, toolkit = bar.reference_arguments(
        __doc__, "BOP24_MAP_OUT", "/tmp/bop24_map_work",
        "keep the existing est_detection.csv, est_detection_ties.csv and test_targets_bop24.json")
    out_path = args.out or os.path.join(dataset, "bop24_map.json")

    rows, plan_rows, redraws = make_detection_estimates(dataset)
    est_path = os.path.join(dataset, "estimates", DETECTION_FILE)
    if not args.no_write_estimates:
        write_targets(dataset)
        bar.write_estimates(est_path, rows)
        bar.write_estimates(os.path.join(dataset, "estimates", TIES_FILE), tied(rows))
    else:
        on_disk = bar.read_estimates(est_path)
        same = len(on_disk) == len(rows) and all(
            a["score"] == b["score"] and np.array_equal(a["R"], np.ravel(b["R"])) and np.array_equal(a["t"], b["t"])
            for a, b in zip(on_disk, rows))
        if not same:
            sys.exit(f"{est_path} is not what DETECTION_PLAN makes; rerun without --no-write-estimates")

    build_lm_copy(dataset, args.work)
    warnings, skipped, ignored_log = run_toolkit(toolkit, args.work)

    lm_scene = os.path.join(args.work, "datasets", "lm", SPLIT, f"{SCENE_ID:06d}")
    lm_scene_gt = bar.load_json(os.path.join(lm_scene, "scene_gt.json"))
    lm_gt_info = bar.load_json(os.path.join(lm_scene, "scene_gt_info.json"))
    models_info = bar.load_json(os.path.join(dataset, "models_eval", "models_info.json"))
    diameters_lm = {OURS_TO_LM[int(o)]: v["diameter"] for o, v in models_info.items()}

    results = {f: collect_file(dataset, args.work, f, lm_scene_gt, lm_gt_info, diameters_lm)
               for f in ESTIMATE_FILES}
    scene_gt = bar.load_json(os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}", "scene_gt.json"))
    gt_info = bar.load_json(os.path.join(dataset, SPLIT, f"{SCENE_ID:06d}", "scene_gt_info.json"))
    what_if = sensitivity(plan_rows, scene_gt, gt_info, {int(o): v["diameter"] for o, v in models_info.items()})
    tk = {k: v for k, v in results[DETECTION_FILE]["final_scores"].items() if k.startswith("bop24_mAP")}
    assert all(abs(what_if["toolkit_protocol"][k] - v) < 1e-12 for k, v in tk.items()), (what_if, tk)

    report = {
        "description": "BOP Challenge 2024 6D detection scores (mAP over MSSD, MSSD in mm and MSPD) computed by "
                       "the official BOP toolkit on this dataset with targets test_targets_bop24.json (images "
                       "0, 1, 2 of scene 2), for each estimates file. Object ids are this dataset's. Made by "
                       "scripts/bop24_reference.py.",
        "toolkit_commit": bar.TOOLKIT_COMMIT,
        "how": {
            "command": "scripts/eval_bop24_pose.py --num_workers=1 --targets_filename=test_targets_bop24.json "
                       "(which runs eval_calc_errors.py with --eval_mode=detection --n_top=0 --visib_gt_min=0.1 "
                       "and eval_calc_scores.py per threshold), on a copy of this dataset named 'lm' (object "
                       "ids ours->lm {1: 1, 2: 3}, lm's other ids copies of object 1, no GT, left out here)",
            "visib_patch": "in the copy only, scene_gt_info.json of image 1, gt_id 0 (object 2) has visib_fract "
                           "0.05 (this folder's value: 0.487)",
            "est_id": "eval_bop24 loads the CSV with inout.load_bop_results(max_num_estimates_per_image=100): "
                      "per image (scene_id, im_id) the rows are stably sorted by decreasing score and the first "
                      "100 kept (over all objects of the image); est_id is the index of a row among the kept "
                      "rows of its (scene, image, object), i.e. its rank by score there, not its file order",
            "evaluated": "only images of the targets file are evaluated, and in them only estimates of objects "
                         "with a GT in the image (any visib_fract); every such estimate is compared with every "
                         "GT of its object in the image",
            "errors": "mssd in mm, mspd in px as in errors_000002.json; mssd is inf when |t_e - t_g| >= "
                      "diameter. For mssd the toolkit divides by the diameter and compares with 0.05..0.5; for "
                      "mssd_mm (--normalized_by_diameter=[]) it compares the mm value with 2..20; mspd is "
                      "multiplied by 640 / image width (1 here). Correct means error < threshold (strict)",
            "matching": "per threshold, image and object: estimates in decreasing score each take the not yet "
                        "matched GT of lowest error below the threshold (every GT takes part, whatever its "
                        "visib_fract)",
            "ap": "per object and threshold: GTs with visib_fract >= 0.1 are the targets; estimates matched to a "
                  "GT with visib_fract < 0.1 are dropped (neither TP nor FP); the rest, sorted by decreasing "
                  "score over all images, are TP if matched and FP otherwise; precision/recall cumulated; AP = "
                  "mean over recall r in 0, 0.01, ..., 1 of the highest precision at recall >= r (0 if none), "
                  "score.calc_ap. mAP of an error type = mean over objects with targets of the mean AP over its "
                  "10 thresholds; bop24_mAP = mean(mssd, mspd); bop25_mAP = mssd; bop25_mAP_mm = mssd_mm",
            "average_time": "bop24_average_time_per_image is the mean of the per-image times of all images in "
                            "the CSV after the 100-cut, image 3 included although it is not a target",
            "toolkit_warnings": warnings,
            "toolkit_skipped_lm_ids": "the toolkit warned 'Object N not found in the dataset' and left out of "
                                      "the mAP the lm ids without targets: " + ", ".join(map(str, skipped)),
            "toolkit_log_ignored_estimates": "per estimates file, the 'Ignored N estimates.' counts that "
                                             "inout.load_bop_results logged (eval_bop24_pose.py, then the "
                                             "errors of mssd, mssd_mm, mspd): "
                                             + json.dumps(ignored_log),
        },
        "visib_patch": VISIB_PATCH,
        "images": TARGET_IMAGES,
        "parameters": {
            "visib_gt_min": VISIB_GT_MIN,
            "max_num_estimates_per_image": MAX_PER_IMAGE,
            "n_top": 0,
            "max_sym_disc_step": 0.01,
            "thresholds": {t: v["ths"] for t, v in ERROR_TYPES.items()},
            "note": "thresholds are the toolkit's np.arange values, passed to its scripts as str(float) (e.g. "
                    "0.15000000000000002)",
        },
        "diameters_mm": {o: models_info[o]["diameter"] for o in sorted(models_info)},
        "detection_estimates": {
            "file": "estimates/" + DETECTION_FILE,
            "seed": DETECTION_SEED,
            "redraws": redraws,
            "generation_margin": GEN_MARGIN,
            "rows": plan_rows,
            "rows_format": "one per CSV data row: the plan entry it came from; own_mssd_mm / own_mspd_px are this "
                           "script's numpy errors against the GT it was made from",
            "what_if": what_if,
        },
        "results": results,
    }
    save_compact_json(out_path, report)
    for f, r in results.items():
        print(f, json.dumps(r["final_scores"]), "evaluated", r["estimates_evaluated"], "of", r["estimates_in_file"])
        print("  closest", json.dumps({t: v and round(v["margin"], 3) for t, v in r["closest_to_threshold"].items()}))
        print("  check", json.dumps(r["numpy_cross_check"]))
    print("Wrote", out_path, os.path.getsize(out_path), "bytes")


if __name__ == "__main__":
    main()
