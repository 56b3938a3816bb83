//! Per-estimate errors on bop_tiny against golden.json (BOP toolkit pose_error.py), to 1e-4 relative.

use crate::support;

use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::read_results_csv;
use dprost::metrics::{add, adi, pose_errors, proj, re, te, ModelPoints};
use serde_json::Value;

fn golden() -> Value {
    let text = std::fs::read_to_string(support::fixture("bop_tiny").join("golden.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn assert_rel(ours: f64, theirs: f64, what: &str) {
    assert!((ours - theirs).abs() <= 1e-4 * theirs.abs(), "{what}: ours {ours}, golden {theirs}");
}

#[test]
fn per_estimate_errors_match_the_bop_toolkit() {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    let scene = ds.split("test").unwrap().scene(2).unwrap();
    let estimates = read_results_csv(&root.join("estimates").join("est_4deg_8mm.csv")).unwrap();
    assert_eq!(estimates.len(), 7);
    let g = golden();
    let per = g["estimates"]["est_4deg_8mm.csv"]["per_estimate"].as_array().unwrap();
    let mut checked = 0;
    for rec in per.iter().filter(|r| !r["missing"].as_bool().unwrap()) {
        let (im_id, gt_id, obj_id) = (
            rec["im_id"].as_u64().unwrap() as u32,
            rec["gt_id"].as_u64().unwrap() as usize,
            rec["obj_id"].as_u64().unwrap() as u32,
        );
        let gt_inst = &scene.instances(im_id).unwrap()[gt_id];
        assert_eq!(gt_inst.obj_id, obj_id);
        let gt = dprost::geometry::Pose::from_bop(&gt_inst.cam_R_m2c, &gt_inst.cam_t_m2c);
        let est = estimates.iter().find(|e| e.im_id == im_id && e.obj_id == obj_id).unwrap();
        assert_eq!(est.score, rec["score"].as_f64().unwrap());
        let mesh = ds.model(obj_id, ModelSet::Models).unwrap();
        let pts = ModelPoints::new(&mesh.vertices, "model").unwrap();
        let k = scene.intrinsics(im_id).unwrap();
        let what = |m: &str| format!("image {im_id} object {obj_id} {m}");
        let num = |key: &str| rec[key].as_f64().unwrap();
        assert_rel(add(&pts, &est.pose, &gt), num("add"), &what("add"));
        assert_rel(adi(&pts, &est.pose, &gt), num("adi"), &what("adi"));
        assert_rel(proj(&pts, &est.pose, &gt, &k), num("proj"), &what("proj"));
        assert_rel(re(&est.pose.r, &gt.r), num("re"), &what("re"));
        assert_rel(te(&est.pose.t, &gt.t), num("te"), &what("te"));
        let all = pose_errors(&pts, &est.pose, &gt, &k);
        for (ours, key) in
            [(all.add, "add"), (all.adi, "adi"), (all.proj, "proj"), (all.re, "re"), (all.te, "te")]
        {
            assert_rel(ours, num(key), &what(key));
        }
        checked += 1;
    }
    assert_eq!(checked, 7);
}

#[test]
fn models_eval_vertices_give_the_same_errors_on_this_fixture() {
    // models_eval/ is an identical copy here, so both vertex sets must agree exactly.
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let a = ModelPoints::new(&ds.model(2, ModelSet::Models).unwrap().vertices, "a").unwrap();
    let b = ModelPoints::new(&ds.model(2, ModelSet::ModelsEval).unwrap().vertices, "b").unwrap();
    let scene = ds.split("test").unwrap().scene(2).unwrap();
    let gt = &scene.instances(1).unwrap()[0];
    let gt = dprost::geometry::Pose::from_bop(&gt.cam_R_m2c, &gt.cam_t_m2c);
    let est = dprost::geometry::Pose { r: gt.r, t: gt.t + nalgebra::Vector3::new(1.0, 2.0, 3.0) };
    assert_eq!(adi(&a, &est, &gt), adi(&b, &est, &gt));
}
