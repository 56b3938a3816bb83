//! The evaluation path of a refiner, run with the oracle test refiner on the bop_tiny fixture: sample lists
//! from GT boxes and both detection formats, batched refinement, the results CSV scored by
//! `dprost eval --estimates`'s `evaluate` to the run's own report, per-stage rows, pictures, bad input.

use crate::support;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use dprost::bop::{Dataset, GtBox};
use dprost::config::{Backbone, TrainConfig};
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions, ImageSelection, Report, TargetSelection};
use dprost::geometry::crop::{crop_intrinsics, square_box};
use dprost::inference::oracle::{OracleConfig, OracleRefiner};
use dprost::inference::trained::TrainedRefiner;
use dprost::inference::{build_targets, run, BoxSource, RunOptions, RunReport, RunReportOptions};
use dprost::inference::{load_refiner_set, LoadError, ModelFiles, MAX_BATCH_SIZE};
use dprost::inference::{PoseRefiner, RefineBatch, RefinerSet};
use dprost::model::{Cascade, CascadeInput, Renderer};
use dprost::nn::resnet::Stem;
use dprost::pictures::PictureOptions;
use dprost::run::checkpoint::Slot;
use dprost::run::load::{ModelSource, TrainedCascade};
use dprost::workflow::eval_run::{evaluate_refiner, EvalRunConfig};
use dprost::Error;
use std::path::Path;

fn dataset() -> Dataset {
    Dataset::open(&support::fixture("bop_tiny")).expect("dataset")
}

fn gt_boxes(noise: f64) -> BoxSource {
    BoxSource::Gt { kind: GtBox::BboxObj, noise, seed: 7 }
}

fn config_for(boxes: BoxSource, pictures: usize) -> EvalRunConfig {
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
            model: "the oracle".into(),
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
    let result = evaluate_refiner(&refiner, &ds, &config_for(gt_boxes(0.1), 0), out.path()).expect("eval");
    let csv = out.path().join("dprost_tiny-test.csv");
    assert_eq!(result.run.csv, csv);
    let estimates = read_results_csv(&csv).expect("csv");
    assert_eq!(estimates.len(), 8, "one estimate per target instance");
    // What `dprost eval --estimates CSV` computes, with its default options.
    let rescored = evaluate(&ds, "test", &estimates, &EvalOptions::default()).expect("evaluate");
    // `dprost eval --estimates` writes the very same report.json, but for what was evaluated, which the
    // run's says as its stages.json does.
    let again = tempfile::tempdir().expect("tmp");
    rescored.write(again.path()).expect("write");
    let read = |dir: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).expect("report.json")).expect("json")
    };
    let (mut ours, theirs) = (read(out.path()), read(again.path()));
    let model = "the oracle, all stages, from GT boxes (bbox_obj) with corner noise 0.1 of w and h, seed 7";
    let said = ours.as_object_mut().expect("object").remove("model");
    assert_eq!(said, Some(serde_json::json!(model)), "report.json says what was evaluated");
    assert!(theirs.get("model").is_none(), "a results file's report names no model");
    assert_eq!(ours, theirs);
    assert_eq!(result.report, Report { model: Some(model.into()), ..rescored.clone() });
    assert_eq!(result.run.model, model, "in the words of stages.json");
    // The per-stage file ends with the final poses' row, which is the report's.
    let stages: RunReport =
        serde_json::from_slice(&std::fs::read(out.path().join("stages.json")).expect("read")).expect("json");
    assert_eq!(stages.stages.len(), 3, "initial, stage 1, stage 2");
    assert_eq!(stages.stages[2].objects.len(), 2);
    assert_eq!(result.run.stages[2].mean, rescored.mean);
    assert_eq!(result.run.stages[2].bop24_map, rescored.bop24.as_ref().map(|d| d.mean.map));
    assert_eq!(stages.timing.len(), 2);
    let md = std::fs::read_to_string(out.path().join("report.md")).expect("md");
    assert!(md.contains("## Per stage") && md.contains("| initial |") && md.contains("| stage 2 |"), "{md}");
    assert!(md.contains("![recall per stage](stages.png)"), "{md}");
    let png =
        |dir: &Path, name: &str| std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(png(out.path(), "recall.png"), png(again.path(), "recall.png"), "the same figure as eval's");
    let stages_png = image::load_from_memory(&png(out.path(), "stages.png")).expect("stages.png decodes");
    assert_eq!((stages_png.width(), stages_png.height()), (1300, 440));
    assert!(md.contains("![6D detection AP per stage](stages_detection.png)"), "{md}");
    let detection = image::load_from_memory(&png(out.path(), "stages_detection.png")).expect("decodes");
    assert_eq!((detection.width(), detection.height()), (1300, 440));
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
    let result = evaluate_refiner(&refiner, &ds, &config_for(gt_boxes(0.0), 0), out.path()).expect("eval");
    let rows = &result.run.stages;
    let re = |i: usize| rows[i].mean_re_deg.expect("estimates");
    assert!((re(1) - 12.0).abs() < 1e-3, "stage 1 RE {}", re(1));
    assert!(re(2) < 1e-2 && rows[2].mean_te_mm.expect("te") < 1e-2, "stage 2 is the GT");
    assert_eq!(rows[2].mean.add_s_or_add.d002, 100.0);
    assert_eq!(rows[2].mean.proj2d.px2, 100.0);
    // The 6D detection task counts only the model's object too: its GT poses find every instance.
    assert_eq!(rows[2].bop24_map, Some(100.0));
    assert!(re(0) > re(1), "the initial rotation (identity) is far off: {}", re(0));
    assert_eq!(result.report.objects.len(), 1, "only the model's object is scored");
}

#[test]
fn initial_pose_from_exact_gt_boxes_in_millimetres() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let samples =
        build_targets(&ds, &split, &TargetSelection::Default, &[1, 2], &gt_boxes(0.0)).expect("samples");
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
        build_targets(&ds, &split, &TargetSelection::All, &[1, 2], &gt_boxes(0.1)).expect("samples");
    let output = |b: usize| {
        run(&refiner, &ds, &split, samples.clone(), &RunOptions { batch_size: b, ..RunOptions::default() })
            .expect("run")
    };
    let batched = output(3);
    assert_eq!(output(1).poses, batched.poses);
    assert_eq!(output(8).poses, batched.poses);
    // Batches span images: each image's time is its reading and cropping and its crops' share of the batches,
    // so the images' times add up to the run's.
    let images: f64 = batched.image_times.values().sum::<f64>() * 1e3;
    let whole = batched.load_ms + batched.refine_ms;
    assert!((images - whole).abs() <= 1e-9 * whole, "{images} ms over the images, {whole} ms in all");
    assert_eq!(batched.image_times.len(), batched.images());
}

#[test]
fn gt_box_noise_is_seeded() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let boxes = |noise: f64, seed: u64| {
        let src = BoxSource::Gt { kind: GtBox::BboxVisib, noise, seed };
        build_targets(&ds, &split, &TargetSelection::Default, &[1, 2], &src).expect("samples")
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
    let a = build_targets(&ds, &split, &targets, &[1], &BoxSource::Detections(coco.clone())).expect("coco");
    let b = build_targets(&ds, &split, &targets, &[1], &BoxSource::Detections(gdrn)).expect("gdrn");
    assert_eq!(a, b);
    assert_eq!(a.len(), 4);
    assert_eq!(a[0].bbox.map(|b| b.w), Some(125.0));
    assert_eq!(a[0].score, 0.9);
    assert!(a[3].bbox.is_none(), "image 3 has no detection");
    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result =
        evaluate_refiner(&refiner, &ds, &config_for(BoxSource::Detections(coco.clone()), 0), out.path())
            .expect("eval");
    assert_eq!(result.run.missing_boxes, 1);
    let obj = &result.report.objects[&1];
    assert_eq!((obj.instances, obj.estimated), (4, 3), "the missing detection is a failure");
    assert!(obj.scores.add_s_or_add.d01 <= 75.0);
    // With every detection, image 0's two detections are two samples and image 3's target has none: the
    // count is of the targets without a box, not of the samples.
    let every = BoxSource::EveryDetection { detections: coco, images: ImageSelection::Targets };
    let result = evaluate_refiner(&refiner, &ds, &config_for(every, 0), out.path()).expect("eval");
    assert_eq!((result.run.samples, result.run.missing_boxes), (4, 1));
    assert_eq!(result.report.objects[&1].estimated, 3);
    let md = std::fs::read_to_string(out.path().join("report.md")).expect("report.md");
    assert!(md.contains("4 samples; 1 targets without a box (failures)"), "{md}");
}

#[test]
fn a_box_outside_its_image_is_refused_before_any_work_naming_where_it_came_from() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let eval = |boxes: BoxSource| {
        let out = dir.path().join("out");
        let err = evaluate_refiner(&refiner, &ds, &config_for(boxes, 0), &out).expect_err("refused");
        assert!(!out.exists(), "nothing written");
        err
    };
    // A detection outside the 640×480 image contradicts the image: a data error (exit 5) naming the file,
    // as a detection of an object the dataset lacks is; one of zero area does not follow the format (exit 4).
    let outside = dir.path().join("outside.json");
    write(
        &outside,
        r#"[{"scene_id": 2, "image_id": 1, "category_id": 1, "bbox": [700, 150, 110, 95], "score": 0.8}]"#,
    );
    let err = support::error_of(eval(BoxSource::Detections(outside.clone())), "data");
    assert!(err.starts_with(&format!("{}: scene 2 image 1 object 1: bbox", outside.display())), "{err}");
    assert!(err.contains("[700, 150, 110, 95] lies outside the 640×480 image"), "{err}");
    let every = BoxSource::EveryDetection { detections: outside.clone(), images: ImageSelection::Targets };
    assert!(support::error_of(eval(every), "data").contains("outside.json"));
    let flat = dir.path().join("flat.json");
    write(
        &flat,
        r#"[{"scene_id": 2, "image_id": 1, "category_id": 1, "bbox": [240, 150, 0, 95], "score": 1}]"#,
    );
    assert!(support::error_of(eval(BoxSource::Detections(flat)), "malformed").contains("flat.json"));
    // A GT box that the box noise moves off its image names --box-noise (a bad flag value, exit 2).
    let split = ds.split("test").expect("split");
    let noise = |seed: u64| BoxSource::Gt { kind: GtBox::BboxObj, noise: 5.0, seed };
    let off_image = |seed: u64| {
        let samples =
            build_targets(&ds, &split, &TargetSelection::Default, &[1], &noise(seed)).expect("boxes");
        samples.iter().any(|s| {
            s.bbox.is_some_and(|b| b.x >= 640.0 || b.y >= 480.0 || b.x + b.w <= 0.0 || b.y + b.h <= 0.0)
        })
    };
    let noisy = noise((0..100).find(|&seed| off_image(seed)).expect("a seed that moves a box off its image"));
    let err = eval(noisy).to_string();
    assert!(err.contains("--box-noise: scene 2 image") && err.contains("moved by noise 5"), "{err}");
    assert!(err.contains("outside the 640×480 image"), "{err}");
}

#[test]
fn every_detection_of_the_detection_tasks_images_is_refined_up_to_an_images_best_hundred() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let dir = tempfile::tempdir().expect("tmp");
    // bop_tiny's test_targets_bop24.json lists images 0–2: image 0 has 102 detections of object 1 (scores
    // 0.100 … 0.201, the best first in the file), image 1 one, image 3 one (not the task's).
    let mut list: Vec<String> = (0..102)
        .map(|i| {
            let score = 0.201 - 0.001 * i as f64;
            format!(r#"{{"scene_id": 2, "image_id": 0, "category_id": 1, "bbox": [430, 185, 125, 110], "score": {score}}}"#)
        })
        .collect();
    list.push(
        r#"{"scene_id": 2, "image_id": 1, "category_id": 1, "bbox": [240, 150, 110, 95], "score": 0.8}"#
            .into(),
    );
    list.push(
        r#"{"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [240, 150, 110, 95], "score": 0.8}"#
            .into(),
    );
    let path = dir.path().join("det.json");
    write(&path, &format!("[{}]", list.join(",\n")));
    let targets = TargetSelection::Default;
    let every = BoxSource::EveryDetection { detections: path.clone(), images: ImageSelection::Default };
    let samples = build_targets(&ds, &split, &targets, &[1], &every).expect("samples");
    assert_eq!(samples.len(), 101, "image 0's best 100 and image 1's");
    assert!(samples.iter().all(|s| s.bbox.is_some() && s.im_id <= 1));
    assert_eq!(
        samples.iter().filter(|s| s.im_id == 0).map(|s| s.score).fold(f64::INFINITY, f64::min),
        0.201 - 0.099
    );
    assert_eq!(samples[0].score, 0.201, "best score first within an image");
    // Asked for the images of the targets, the task takes image 3's detection too.
    let of_targets = BoxSource::EveryDetection { detections: path.clone(), images: ImageSelection::Targets };
    let wider = build_targets(&ds, &split, &targets, &[1], &of_targets).expect("samples");
    assert_eq!((wider.len(), wider.last().map(|s| s.im_id)), (102, Some(3)));
    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result = evaluate_refiner(&refiner, &ds, &config_for(every, 0), out.path()).expect("eval");
    let estimates = read_results_csv(&out.path().join("dprost_tiny-test.csv")).expect("csv");
    assert_eq!(estimates.len(), 101);
    // Localization keeps each target's best-scored estimate: images 2 and 3 have none.
    let obj = &result.report.objects[&1];
    assert_eq!((obj.instances, obj.estimated), (4, 2));
    let d = result.report.bop24.as_ref().expect("bop24");
    assert_eq!((d.estimates, d.beyond_limit, d.other_images), (101, 0, 0));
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
    let err = build_targets(&ds, &split, &TargetSelection::Default, &[1], &BoxSource::Detections(unknown))
        .expect_err("unknown object");
    let err = support::error_of(err, "data");
    assert!(err.contains("object 99") && err.contains("det.json"), "{err}");

    let refiner = oracle(&ds, &[1], OracleConfig { crop_size: 16, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let mut cfg = config_for(gt_boxes(0.0), 0);
    cfg.split = "val".into();
    let err =
        support::error_of(evaluate_refiner(&refiner, &ds, &cfg, out.path()).expect_err("no split"), "data");
    assert!(err.contains("split 'val' does not exist"), "{err}");

    let mut cfg = config_for(gt_boxes(0.0), 0);
    cfg.report.eval.objects = Some(vec![2]);
    let err =
        support::error_of(evaluate_refiner(&refiner, &ds, &cfg, out.path()).expect_err("object"), "config");
    assert!(err.contains("--objects") && err.contains("object 2"), "{err}");

    let mut cfg = config_for(gt_boxes(0.0), 0);
    cfg.stages = Some(3);
    let err =
        support::error_of(evaluate_refiner(&refiner, &ds, &cfg, out.path()).expect_err("stages"), "config");
    assert!(err.contains("--stages") && err.contains("2 stages"), "{err}");

    let err =
        build_targets(&ds, &split, &TargetSelection::Default, &[1], &gt_boxes(-1.0)).expect_err("noise");
    let err = support::error_of(err, "config");
    assert!(err.contains("--box-noise"), "{err}");
}

#[test]
fn pictures_show_both_contours_and_the_stage_strips() {
    let ds = dataset();
    let refiner = oracle(&ds, &[1, 2], OracleConfig { crop_size: 32, ..OracleConfig::default() });
    let out = tempfile::tempdir().expect("tmp");
    let result = evaluate_refiner(&refiner, &ds, &config_for(gt_boxes(0.05), 2), out.path()).expect("eval");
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
    // The index links the evaluation beside it.
    for link in ["[report.md](../report.md)", "(../recall.png)", "(../stages.png)"] {
        assert!(text.contains(link), "{link} in the index:\n{text}");
    }
    let img = image::open(pics.join("images/000002_000000.png")).expect("png").to_rgb8();
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    assert!(count([0, 255, 0]) > 100 && count([0, 0, 255]) > 100, "GT green and predicted blue contours");
    assert!(count(dprost::draw::object_colour(2).0) > 100, "the second object's prediction in its colour");
    let strip = image::open(pics.join("stages/000002_000000_00_obj000001.png")).expect("png").to_rgb8();
    assert_eq!((strip.width(), strip.height()), (3 * 32 + 4 * 2, 2 * 32 + 3 * 2), "crop + 2 stage renders");
}

#[test]
fn trained_refiner_is_the_cascade_and_its_csv_rescores_to_its_report() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let (config, weights) =
        ModelSource::Run { dir: root.clone(), slot: Slot::Last }.resolve().expect("checkpoint");
    let model = TrainedCascade::load(config.clone(), &weights, &ds, &Device::Cpu).expect("load");
    let stored: usize = candle_core::safetensors::load(&weights, &Device::Cpu)
        .expect("weights")
        .values()
        .map(|t| t.elem_count() * t.dtype().size_in_bytes())
        .sum();
    assert_eq!(model.resident_bytes, stored as u64, "the f32 weights (the mesh renderer holds no volume)");
    let refiner = TrainedRefiner::new(model, &Device::Cpu);
    assert_eq!(refiner.object_ids(), &[1, 2]);

    // The same batch through the training cascade (eval mode) gives the same poses.
    let mut varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let renderer = Renderer::new(&config.model, &[1, 2], &ds, &config.data.reference_dir, 32, &Device::Cpu)
        .expect("renderer");
    let cascade = Cascade::new(vb, &config.model, 32, renderer).expect("cascade");
    varmap.load(&weights).expect("weights");
    let split = ds.split("test").expect("split");
    let samples =
        build_targets(&ds, &split, &TargetSelection::Default, &[1, 2], &gt_boxes(0.1)).expect("samples");
    let k = split.scene(2).expect("scene").intrinsics(0).expect("K");
    let b = 3;
    let boxes: Vec<f32> = samples[..b]
        .iter()
        .flat_map(|s| s.bbox.map(|x| [x.x, x.y, x.w, x.h]).expect("box"))
        .map(|v| v as f32)
        .collect();
    let k_crop: Vec<f32> = samples[..b]
        .iter()
        .flat_map(|s| {
            let square = square_box(&s.bbox.expect("box"), 1.1);
            crop_intrinsics(&k, &square, 32).row_major().map(|v| v as f32)
        })
        .collect();
    let dev = Device::Cpu;
    let crops = Tensor::rand(0f32, 1f32, (b, 3, 32, 32), &dev).expect("crops");
    let k_full = Tensor::from_vec(k.row_major().map(|v| v as f32).repeat(b), (b, 3, 3), &dev).expect("k");
    let obj_index = Tensor::from_vec(vec![0u32, 1, 0], b, &dev).expect("index");
    let input = CascadeInput {
        crop: crops,
        k_crop: Tensor::from_vec(k_crop, (b, 3, 3), &dev).expect("k_crop"),
        k_full,
        bbox: Tensor::from_vec(boxes, (b, 4), &dev).expect("boxes"),
        obj_index,
        rays: None,
    };
    let ours = refiner.refine(&RefineBatch { input: input.clone(), ids: vec![] }).expect("refine");
    let theirs = cascade.forward(&input, false).expect("forward");
    assert_eq!(ours.poses.len(), 3);
    assert_eq!(ours.timings.len(), 2);
    let flat = |t: &Tensor| -> Vec<f32> { t.flatten_all().and_then(|x| x.to_vec1()).expect("values") };
    for (i, (r, t)) in theirs.stages.iter().enumerate() {
        assert_eq!(flat(&ours.poses[i + 1].0), flat(r), "stage {i} rotation");
        assert_eq!(flat(&ours.poses[i + 1].1), flat(t), "stage {i} translation");
        assert_eq!(flat(&ours.renders[i]), flat(&theirs.renders[i]), "stage {i} render");
    }
    assert_eq!(flat(&ours.poses[0].1), flat(&theirs.initial.1));

    // The whole evaluation: the CSV scores to the run's own report.
    let out = dir.path().join("eval");
    let result = evaluate_refiner(&refiner, &ds, &config_for(gt_boxes(0.1), 1), &out).expect("eval");
    let estimates = read_results_csv(&result.run.csv).expect("csv");
    assert_eq!(estimates.len(), 8);
    let rescored = evaluate(&ds, "test", &estimates, &EvalOptions::default()).expect("evaluate");
    assert_eq!(result.report, Report { model: Some(result.run.model.clone()), ..rescored });
    assert!(result.run.timing.iter().all(|t| t.network_ms > 0.0 && t.render_ms > 0.0));
}

#[test]
fn a_checkpoint_of_another_config_is_refused() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let (config, weights) =
        ModelSource::Run { dir: root.clone(), slot: Slot::Last }.resolve().expect("checkpoint");
    let refuse = |c: TrainConfig| match TrainedCascade::load(c, &weights, &ds, &Device::Cpu) {
        Ok(_) => panic!("loaded a checkpoint of another config"),
        Err(e @ Error::Checkpoint { .. }) => e.to_string(),
        Err(e) => panic!("expected a checkpoint error, got {e:?}"),
    };
    let mut stem = config.clone();
    stem.model.stem = Stem::Torchvision7x7;
    let err = refuse(stem);
    assert!(err.contains("stage0.backbone.conv1.weight") && err.contains("[64, 6, 7, 7]"), "{err}");
    let mut deeper = config.clone();
    deeper.model.backbone = Backbone::Resnet34;
    let err = refuse(deeper);
    assert!(err.contains("has no variable") && err.contains("layer1.2"), "{err}");
    let mut fewer = config.clone();
    fewer.model.stages = 1;
    let err = refuse(fewer);
    assert!(err.contains("holds variable `stage1."), "{err}");
    // --checkpoint with the sidecar finds the run's config; a stray file is refused.
    let checkpoint = |file: std::path::PathBuf| ModelSource::Checkpoint { file, config: None }.resolve();
    let (found, w) = checkpoint(root.join("checkpoints").join("last.json")).expect("sidecar");
    assert_eq!((found, w), (config, weights));
    let err = checkpoint(root.join("config.json")).map(|_| ()).expect_err("not a checkpoint");
    assert!(matches!(&err, Error::Checkpoint { msg, .. } if msg.contains("best.json")), "{err}");
}

fn dprost(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dprost")).args(args).output().expect("run dprost")
}

#[test]
fn cli_eval_of_a_run_rescores_with_eval_estimates_and_refuses_another_config() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let fixture = support::fixture("bop_tiny");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let os = |s: &str| std::ffi::OsString::from(s);
    let common = |out: &Path| {
        vec![
            os("eval"),
            os("--dataset"),
            fixture.clone().into(),
            os("--split"),
            os("test"),
            os("--out"),
            out.into(),
        ]
    };
    let mut args = common(&a);
    args.extend([
        os("--run"),
        root.clone().into(),
        os("--slot"),
        os("last"),
        os("--gt-boxes"),
        os("--box-noise"),
        os("0.1"),
    ]);
    args.extend([os("--pictures"), os("1")]);
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|s| s.as_os_str()).collect();
    let run = dprost(&refs);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("## Per stage") && stdout.contains("pictures:"), "{stdout}");
    let csv = a.join("dprost_bop_tiny-test.csv");
    let mut args = common(&b);
    args.extend([os("--estimates"), csv.into()]);
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|s| s.as_os_str()).collect();
    let score = dprost(&refs);
    assert!(score.status.success(), "{}", String::from_utf8_lossy(&score.stderr));
    let read = |d: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("report.json")).expect("report.json")).expect("json")
    };
    let (mut ours, theirs) = (read(&a), read(&b));
    let model = format!("the run {} (the last checkpoint), all stages, from GT boxes (bbox_obj) with corner noise 0.1 of w and h, seed 0", root.display());
    assert_eq!(ours.as_object_mut().expect("object").remove("model"), Some(serde_json::json!(model)));
    assert_eq!(ours, theirs, "eval --estimates of the run's CSV gives the run's report");

    // A checkpoint with the config of another model: a clear error, exit code 6.
    let mut other = support::tiny_model_config();
    other.model.stem = Stem::Torchvision7x7;
    let other_path = dir.path().join("other.json");
    std::fs::write(&other_path, other.to_json()).expect("write config");
    let mut args = common(&dir.path().join("c"));
    args.extend([
        os("--checkpoint"),
        root.join("checkpoints").join("last.json").into(),
        os("--config"),
        other_path.into(),
    ]);
    args.push(os("--gt-boxes"));
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|s| s.as_os_str()).collect();
    let bad = dprost(&refs);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(6));
    assert!(err.contains("conv1.weight") && err.contains("different config"), "{err}");
}

#[test]
fn the_demo_config_is_built_in_and_points_at_the_demo_data() {
    let config = dprost::workflow::demo::demo_config(&["optim.epochs=2".to_string()]).expect("demo config");
    assert_eq!(config.optim.epochs, 2);
    let root = config.data.root.canonicalize().ok();
    let demo = dprost::synth::default_demo_dir();
    assert_eq!(config.data.root.file_name(), demo.file_name());
    if let (Some(root), Ok(demo)) = (root, demo.canonicalize()) {
        assert_eq!(root, demo);
    }
    let err = dprost::workflow::demo::demo_config(&["optim.nope=1".to_string()]).expect_err("unknown key");
    let err = support::error_of(err, "config");
    assert!(err.contains("nope"), "{err}");
}

#[test]
fn a_set_of_per_object_refiners_evaluates_as_one_refiner_of_all_objects() {
    let ds = dataset();
    let cfg = OracleConfig { crop_size: 32, ..OracleConfig::default() };
    let whole = oracle(&ds, &[2, 1], cfg);
    let members =
        vec![("runs/two".into(), oracle(&ds, &[2], cfg)), ("runs/one".into(), oracle(&ds, &[1], cfg))];
    let set = RefinerSet::new(members).expect("set");
    assert_eq!(set.object_ids(), &[2, 1]);
    // Each test image holds both objects, so every batch of 3 mixes the two members' rows, object 1's first:
    // the members' outputs come back in another order than the batch's.
    let (a, b) = (tempfile::tempdir().expect("tmp"), tempfile::tempdir().expect("tmp"));
    let ours = evaluate_refiner(&set, &ds, &config_for(gt_boxes(0.1), 2), b.path()).expect("set");
    let theirs = evaluate_refiner(&whole, &ds, &config_for(gt_boxes(0.1), 2), a.path()).expect("whole");
    // The same report but for the time per image, each run's own wall-clock time.
    let untimed = |r: &Report| Report { time_per_image_s: None, ..r.clone() };
    assert_eq!(untimed(&ours.report), untimed(&theirs.report));
    let csv = |d: &Path| support::csv_poses(&d.join("dprost_tiny-test.csv"));
    assert_eq!(csv(b.path()), csv(a.path()), "the same poses to the last bit");
    assert_eq!(ours.run.stages, theirs.run.stages);
    let pictures = |d: &Path| {
        let (mut files, mut stack) = (Vec::new(), vec![d.join("pictures")]);
        while let Some(dir) = stack.pop() {
            for p in std::fs::read_dir(dir).expect("pictures").map(|e| e.expect("entry").path()) {
                match p.is_dir() {
                    true => stack.push(p),
                    false => files.push((
                        p.strip_prefix(d).expect("inside").to_owned(),
                        std::fs::read(&p).expect("read"),
                    )),
                }
            }
        }
        files.sort();
        files
    };
    assert!(pictures(a.path()).len() > 2);
    assert_eq!(pictures(b.path()), pictures(a.path()), "the renders come back in the batch's order");

    // An object refined twice, or members that crop differently, are refused naming the runs.
    let twice =
        vec![("runs/one".into(), oracle(&ds, &[1, 2], cfg)), ("runs/two".into(), oracle(&ds, &[2], cfg))];
    let err = RefinerSet::new(twice).map(|_| ()).expect_err("object 2 twice");
    let msg = support::error_of(err, "checkpoint");
    assert!(msg.contains("runs/two") && msg.contains("object 2 is also refined by runs/one"), "{msg}");
    let other = OracleConfig { crop_size: 64, ..cfg };
    let apart =
        vec![("runs/one".into(), oracle(&ds, &[1], cfg)), ("runs/two".into(), oracle(&ds, &[2], other))];
    let msg = support::error_of(RefinerSet::new(apart).map(|_| ()).expect_err("crop sizes"), "checkpoint");
    assert!(msg.contains("runs/two") && msg.contains("crop size is 64, runs/one's is 32"), "{msg}");
    // A model under the authors' conventions with one under dprost's: refused, naming both conventions.
    let (plain, official) = (oracle(&ds, &[1], cfg), AsOfficial(oracle(&ds, &[2], cfg)));
    let mixed: Vec<(std::path::PathBuf, &dyn PoseRefiner)> =
        vec![("runs/one".into(), &plain), ("runs/two".into(), &official)];
    let msg = support::error_of(RefinerSet::new(mixed).map(|_| ()).expect_err("conventions"), "checkpoint");
    assert!(msg.contains("convention set is the authors', runs/one's is dprost's"), "{msg}");
    let deeper = OracleConfig { stages: 3, ..cfg };
    let apart =
        vec![("runs/one".into(), oracle(&ds, &[1], cfg)), ("runs/two".into(), oracle(&ds, &[2], deeper))];
    let msg = support::error_of(RefinerSet::new(apart).map(|_| ()).expect_err("stages"), "checkpoint");
    assert!(msg.contains("stage count is 3"), "{msg}");
}

/// A refiner that says it crops under the authors' conventions.
struct AsOfficial(OracleRefiner);

impl PoseRefiner for AsOfficial {
    fn crop_size(&self) -> usize {
        self.0.crop_size()
    }

    fn crop_scale(&self) -> f64 {
        self.0.crop_scale()
    }

    fn object_ids(&self) -> &[u32] {
        self.0.object_ids()
    }

    fn stages(&self) -> usize {
        self.0.stages()
    }

    fn device(&self) -> &Device {
        self.0.device()
    }

    fn conventions(&self) -> dprost::compat::Conventions {
        dprost::compat::Compat::Official.conventions()
    }

    fn refine(&self, batch: &RefineBatch) -> dprost::Result<dprost::inference::RefineOutput> {
        self.0.refine(batch)
    }
}

#[test]
fn eval_of_a_run_warns_once_of_detections_under_2_px_as_normalised_boxes_are() {
    let dir = tempfile::tempdir().expect("tmp");
    let run = support::tiny_run(dir.path());
    let fixture = support::fixture("bop_tiny");
    let pixels = dir.path().join("pixels.json");
    support::gt_detections(&dataset(), &[1, 2], &pixels);
    let mut list: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&pixels).unwrap()).unwrap();
    for d in &mut list {
        let b: Vec<f64> = d["bbox"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        d["bbox"] = serde_json::json!([b[0] / 640.0, b[1] / 480.0, b[2] / 640.0, b[3] / 480.0]);
    }
    let normalised = dir.path().join("normalised.json");
    std::fs::write(&normalised, serde_json::to_string(&list).unwrap()).unwrap();
    let eval = |detections: &Path, out: &str| {
        let out = dir.path().join(out);
        let args = ["eval", "--dataset", fixture.to_str().unwrap(), "--run", run.to_str().unwrap()];
        let more = ["--slot", "last", "--skip-vsd", "--pictures", "0", "--out", out.to_str().unwrap()];
        support::dprost(&[&args[..], &more, &["--detections", detections.to_str().unwrap()]].concat())
    };
    let ran = eval(&normalised, "normalised");
    assert_eq!(ran.code, Some(0), "the boxes are refined all the same: {}", ran.stderr);
    let said = format!("{}: the detection of scene 2 image 0 object 1 is a box of", normalised.display());
    assert!(ran.stderr.contains(&said), "{}", ran.stderr);
    assert_eq!(ran.stderr.matches("normalised to [0, 1]").count(), 1, "said once: {}", ran.stderr);
    let ran = eval(&pixels, "pixels");
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(!ran.stderr.contains("normalised to [0, 1]"), "{}", ran.stderr);
}

#[test]
fn loading_models_checks_the_batch_bound_before_any_model_and_names_the_model_that_fails() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let missing = dir.path().join("no_run");
    let files = [ModelFiles::run(&missing)];
    for crops in [0, MAX_BATCH_SIZE + 1] {
        match load_refiner_set(&files, &ds, &Device::Cpu, crops) {
            Err(LoadError::Set(e)) => {
                let msg = support::error_of(e, "config");
                assert_eq!(msg, format!("--batch-size: {crops}; expected 1 to 4096"));
            }
            other => panic!("batch of {crops}: expected the bound, got {:?}", other.map(|_| ())),
        }
    }
    let err = load_refiner_set(&files, &ds, &Device::Cpu, 16).map(|_| ()).expect_err("no run there");
    assert!(matches!(&err, LoadError::Model { model, .. } if *model == missing), "{err:?}");
    assert_eq!(err.to_string(), format!("loading the model of {}", missing.display()));
    // As a library error it is the model's own, so its kind (and the exit code) is kept.
    let inner = Error::from(err);
    assert!(inner.to_string().contains("no_run"), "{inner}");
    assert_ne!(support::kind(&inner), "config", "{inner}");
}

#[test]
fn loading_models_gives_one_set_on_the_device_and_refuses_models_that_overlap() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let file = ModelFiles::of(ModelSource::Run { dir: root.clone(), slot: Slot::Last });
    let set = load_refiner_set(std::slice::from_ref(&file), &ds, &Device::Cpu, MAX_BATCH_SIZE).expect("load");
    assert_eq!(set.object_ids(), &[1, 2]);
    assert_eq!(set.members().len(), 1);
    // The same run twice is refused as given twice, naming the run.
    let twice = [file.clone(), file];
    match load_refiner_set(&twice, &ds, &Device::Cpu, 16) {
        Err(LoadError::Set(e)) => {
            let msg = support::error_of(e, "checkpoint");
            let said = format!("{}: is given twice: give each model once", root.display());
            assert!(msg.contains(&said), "{msg}");
        }
        other => panic!("expected the overlap refused, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn cli_eval_of_a_run_bounds_the_batch_and_names_the_model_that_does_not_load() {
    let dir = tempfile::tempdir().expect("tmp");
    let fixture = support::fixture("bop_tiny");
    let missing = dir.path().join("no_run");
    let eval = |batch: &str| {
        let out = dir.path().join("out");
        let args = ["eval", "--dataset", fixture.to_str().unwrap(), "--run", missing.to_str().unwrap()];
        let more = ["--gt-boxes", "--pictures", "0", "--out", out.to_str().unwrap(), "--batch-size", batch];
        support::dprost(&[&args[..], &more].concat())
    };
    let ran = eval("4097");
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("--batch-size: 4097; expected 1 to 4096"), "{}", ran.stderr);
    let ran = eval("16");
    assert!(ran.stderr.contains(&format!("loading the model of {}: ", missing.display())), "{}", ran.stderr);
    let direct =
        ModelSource::Run { dir: missing.clone(), slot: Slot::Best }.resolve().map(|_| ()).unwrap_err();
    let code = match support::kind(&direct) {
        "io" => 3,
        "checkpoint" => 6,
        other => panic!("a missing run folder is an {other} error: {direct}"),
    };
    assert_eq!(ran.code, Some(code), "the exit code of the model's own error: {}", ran.stderr);
}
