//! The evaluation path of a refiner, run with the oracle test refiner on the bop_tiny fixture: sample lists
//! from GT boxes and both detection formats, batched refinement, the results CSV scored by
//! `dprost eval --estimates`'s `evaluate` to the run's own report, per-stage rows, pictures, bad input.

mod support;

use dprost::bop::Dataset;
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions, TargetSelection};
use dprost::inference::oracle::{OracleConfig, OracleRefiner};
use dprost::inference::{
    build_samples, evaluate_refiner, run, BoxSource, EvalRunConfig, GtBoxKind, RunOptions, RunReport,
    RunReportOptions,
};
use dprost::viz::pictures::PictureOptions;
use std::path::Path;

fn dataset() -> Dataset {
    Dataset::open(&support::fixture("bop_tiny")).expect("dataset")
}

fn gt_boxes(noise: f64) -> BoxSource {
    BoxSource::Gt { kind: GtBoxKind::Obj, noise, seed: 7 }
}

fn config(boxes: BoxSource, pictures: usize) -> EvalRunConfig {
    EvalRunConfig {
        split: "test".into(),
        boxes,
        batch_size: 3,
        stages: None,
        pictures,
        picture_options: PictureOptions { thickness: 1, box3d: true },
        report: RunReportOptions {
            method: "dprost".into(),
            dataset_name: "tiny".into(),
            eval: EvalOptions::default(),
        },
    }
}

fn oracle(ds: &Dataset, objects: &[u32], cfg: OracleConfig) -> OracleRefiner {
    OracleRefiner::new(ds, &ds.split("test").expect("split"), objects, cfg).expect("oracle")
}

#[test]
fn results_csv_scores_to_the_runs_own_report() {
    let ds = dataset();
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 32, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result = evaluate_refiner(&refiner, &ds, &config(gt_boxes(0.1), 0), out.path()).expect("eval");
    let csv = out.path().join("dprost_tiny-test.csv");
    assert_eq!(result.run.csv, csv);
    let estimates = read_results_csv(&csv).expect("csv");
    assert_eq!(estimates.len(), 8, "one estimate per target instance");
    // What `dprost eval --estimates CSV` computes, with its default options.
    let rescored = evaluate(&ds, "test", &estimates, &EvalOptions::default()).expect("evaluate");
    // `dprost eval --estimates` writes the very same report.json.
    let again = tempfile::tempdir().expect("tmp");
    rescored.write(again.path()).expect("write");
    let read = |dir: &Path| std::fs::read(dir.join("report.json")).expect("report.json");
    assert_eq!(read(out.path()), read(again.path()));
    assert_eq!(result.report, rescored);
    // The per-stage file ends with the final poses' row, which is the report's.
    let stages: RunReport =
        serde_json::from_slice(&std::fs::read(out.path().join("stages.json")).expect("read")).expect("json");
    assert_eq!(stages.stages.len(), 3, "initial, stage 1, stage 2");
    assert_eq!(stages.stages[2].objects.len(), 2);
    assert_eq!(result.run.stages[2].mean, rescored.mean);
    assert_eq!(stages.timing.len(), 2);
    let md = std::fs::read_to_string(out.path().join("report.md")).expect("md");
    assert!(md.contains("## Per stage") && md.contains("| initial |") && md.contains("| stage 2 |"), "{md}");
    // Every estimate of an image carries the same positive time.
    for e in &estimates {
        let same: Vec<f64> = estimates.iter().filter(|o| o.im_id == e.im_id).map(|o| o.time).collect();
        assert!(e.time > 0.0 && same.iter().all(|&t| t == e.time));
    }
}

#[test]
fn stage_rows_follow_the_oracle_exactly() {
    // Object 1 (asymmetric): stage 1 is 12° off, stage 2 (decay 0) is the GT itself.
    let ds = dataset();
    let cfg = OracleConfig {
        rotation_deg: 12.0,
        translation: 0.05,
        decay: 0.0,
        crop_size: 24,
        ..OracleConfig::default()
    };
    let refiner = oracle(&ds, &[1], cfg);
    let out = tempfile::tempdir().expect("tmp");
    let result = evaluate_refiner(&refiner, &ds, &config(gt_boxes(0.0), 0), out.path()).expect("eval");
    let rows = &result.run.stages;
    let re = |i: usize| rows[i].mean_re_deg.expect("estimates");
    assert!((re(1) - 12.0).abs() < 1e-3, "stage 1 RE {}", re(1));
    assert!(re(2) < 1e-2 && rows[2].mean_te_mm.expect("te") < 1e-2, "stage 2 is the GT");
    assert_eq!(rows[2].mean.add_s_or_add.d002, 100.0);
    assert_eq!(rows[2].mean.proj2d.px2, 100.0);
    assert!(re(0) > re(1), "the initial rotation (identity) is far off: {}", re(0));
    assert_eq!(result.report.objects.len(), 1, "only the model's object is scored");
}

#[test]
fn initial_pose_from_exact_gt_boxes_in_millimetres() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let samples =
        build_samples(&ds, &split, &TargetSelection::Default, &[1, 2], &gt_boxes(0.0)).expect("samples");
    let output = run(&refiner, &ds, &split, samples, &RunOptions { batch_size: 5, ..RunOptions::default() })
        .expect("run");
    let k = split.scene(2).expect("scene").intrinsics(0).expect("K");
    for (s, pose) in output.samples.iter().zip(&output.poses[0]) {
        let b = s.bbox.expect("gt box");
        let r = ds.radius(s.obj_id).expect("radius");
        let pose = pose.expect("refined");
        // t_z = r·(fx/w + fy/h); the box centre back-projects onto the pose's ray.
        let tz = r * (k.fx / b.w + k.fy / b.h);
        assert!((pose.t.z - tz).abs() < 1e-3 * tz, "{} vs {tz}", pose.t.z);
        let uv = k.project(&pose.t);
        let (cx, cy) = b.center();
        assert!((uv.x - cx).abs() < 1e-3 && (uv.y - cy).abs() < 1e-3);
        assert_eq!(pose.r, nalgebra::Matrix3::identity());
    }
    // Exact GT boxes are bbox_obj of scene_gt_info.json.
    assert_eq!(output.samples[0].bbox.map(|b| [b.x, b.y, b.w, b.h]), Some([434.0, 189.0, 120.0, 103.0]));
}

#[test]
fn batch_size_does_not_change_the_poses() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let samples =
        build_samples(&ds, &split, &TargetSelection::All, &[1, 2], &gt_boxes(0.1)).expect("samples");
    let poses = |b: usize| {
        run(&refiner, &ds, &split, samples.clone(), &RunOptions { batch_size: b, ..RunOptions::default() })
            .expect("run")
            .poses
    };
    assert_eq!(poses(1), poses(8));
}

#[test]
fn gt_box_noise_is_seeded() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let boxes = |noise: f64, seed: u64| {
        let src = BoxSource::Gt { kind: GtBoxKind::Visib, noise, seed };
        build_samples(&ds, &split, &TargetSelection::Default, &[1, 2], &src).expect("samples")
    };
    assert_eq!(boxes(0.1, 3), boxes(0.1, 3));
    assert_ne!(boxes(0.1, 3), boxes(0.1, 4));
    let exact = boxes(0.0, 3);
    let noisy = boxes(0.1, 3);
    let gt_visib =
        ds.split("test").expect("split").scene(2).expect("scene").gt_info(0).expect("info")[0].bbox_visib;
    assert_eq!(exact[0].bbox.map(|b| [b.x, b.y, b.w, b.h]), Some(gt_visib));
    let (a, b) = (exact[0].bbox.expect("box"), noisy[0].bbox.expect("box"));
    assert!((a.x - b.x).abs() < 0.5 * a.w && (a.x - b.x).abs() > 0.0);
}

fn write(path: &Path, text: &str) {
    std::fs::write(path, text).expect("write");
}

#[test]
fn detections_in_both_formats_and_missing_ones_are_failures() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let dir = tempfile::tempdir().expect("tmp");
    // Object 1 in images 0–2 (image 0 twice: the higher score wins); image 3 has no detection.
    let coco = dir.path().join("coco.json");
    write(
        &coco,
        r#"[{"scene_id": 2, "image_id": 0, "category_id": 1, "bbox": [430, 185, 125, 110], "score": 0.9},
            {"scene_id": 2, "image_id": 0, "category_id": 1, "bbox": [10, 10, 20, 20], "score": 0.3},
            {"scene_id": 2, "image_id": 1, "category_id": 1, "bbox": [240, 150, 110, 95], "score": 0.8},
            {"scene_id": 2, "image_id": 2, "category_id": 1, "bbox": [280, 80, 140, 170], "score": 0.7}]"#,
    );
    let gdrn = dir.path().join("gdrn.json");
    write(
        &gdrn,
        r#"{"2/0": [{"obj_id": 1, "bbox_est": [10, 10, 20, 20], "score": 0.3},
                    {"obj_id": 1, "bbox_est": [430, 185, 125, 110], "score": 0.9}],
            "2/1": [{"obj_id": 1, "bbox_est": [240, 150, 110, 95], "score": 0.8}],
            "2/2": [{"obj_id": 1, "bbox_est": [280, 80, 140, 170], "score": 0.7}]}"#,
    );
    let targets = TargetSelection::Default;
    let a = build_samples(&ds, &split, &targets, &[1], &BoxSource::Detections(coco.clone())).expect("coco");
    let b = build_samples(&ds, &split, &targets, &[1], &BoxSource::Detections(gdrn)).expect("gdrn");
    assert_eq!(a, b);
    assert_eq!(a.len(), 4);
    assert_eq!(a[0].bbox.map(|b| b.w), Some(125.0));
    assert_eq!(a[0].score, 0.9);
    assert!(a[3].bbox.is_none(), "image 3 has no detection");
    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result =
        evaluate_refiner(&refiner, &ds, &config(BoxSource::Detections(coco), 0), out.path()).expect("eval");
    assert_eq!(result.run.missing_boxes, 1);
    let obj = &result.report.objects[&1];
    assert_eq!((obj.instances, obj.estimated), (4, 3), "the missing detection is a failure");
    assert!(obj.scores.add_s_or_add.d01 <= 75.0);
}

#[test]
fn bad_input_is_a_clear_error() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let dir = tempfile::tempdir().expect("tmp");
    let unknown = dir.path().join("det.json");
    write(
        &unknown,
        r#"[{"scene_id": 2, "image_id": 0, "category_id": 99, "bbox": [1, 2, 30, 40], "score": 1}]"#,
    );
    let err = build_samples(&ds, &split, &TargetSelection::Default, &[1], &BoxSource::Detections(unknown))
        .expect_err("unknown object")
        .to_string();
    assert!(err.contains("object 99") && err.contains("det.json"), "{err}");

    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let mut cfg = config(gt_boxes(0.0), 0);
    cfg.split = "val".into();
    let err = evaluate_refiner(&refiner, &ds, &cfg, out.path()).expect_err("no split").to_string();
    assert!(err.contains("split 'val' does not exist"), "{err}");

    let mut cfg = config(gt_boxes(0.0), 0);
    cfg.stages = Some(3);
    let err = evaluate_refiner(&refiner, &ds, &cfg, out.path()).expect_err("stages").to_string();
    assert!(err.contains("--stages") && err.contains("2 stages"), "{err}");

    let err = build_samples(&ds, &split, &TargetSelection::Default, &[1], &gt_boxes(-1.0))
        .expect_err("noise")
        .to_string();
    assert!(err.contains("--box-noise"), "{err}");
}

#[test]
fn pictures_show_both_contours_and_the_stage_strips() {
    let ds = dataset();
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 32, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result = evaluate_refiner(&refiner, &ds, &config(gt_boxes(0.05), 2), out.path()).expect("eval");
    let index = result.pictures.expect("pictures");
    let text = std::fs::read_to_string(&index).expect("index");
    let pics = out.path().join("pictures");
    let images: Vec<_> = std::fs::read_dir(pics.join("images")).expect("images").collect();
    let strips: Vec<_> = std::fs::read_dir(pics.join("stages")).expect("stages").collect();
    assert_eq!(images.len(), 2, "two images drawn");
    assert_eq!(strips.len(), 4, "two objects in each");
    for name in ["images/000002_000000.png", "stages/000002_000000_00_obj000001.png"] {
        assert!(text.contains(name), "{name} in the index");
    }
    let img = image::open(pics.join("images/000002_000000.png")).expect("png").to_rgb8();
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    assert!(count([0, 255, 0]) > 100 && count([0, 0, 255]) > 100, "GT green and predicted blue contours");
    let strip = image::open(pics.join("stages/000002_000000_00_obj000001.png")).expect("png").to_rgb8();
    assert_eq!((strip.width(), strip.height()), (3 * 32 + 4 * 2, 2 * 32 + 3 * 2), "crop + 2 stage renders");
}
