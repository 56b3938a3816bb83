//! The inference entry point and `dprost predict`: `PoseEstimator::estimate` is the path `dprost eval --run`
//! takes (bit-identical poses), the camera and detection forms, per-image results, and bad input (each a
//! clear error naming the image and the field; a bad image is skipped while the others go on).

use crate::support;

use candle_core::Device;
use dprost::bop::{Dataset, GtBox};
use dprost::evaluation::TargetSelection;
use dprost::geometry::{BBox, Intrinsics};
use dprost::inference::oracle::{OracleConfig, OracleRefiner};
use dprost::inference::{
    build_targets, is_mostly_outside, run, BoxSource, EstimateOptions, ImageBatcher, ImageOptions,
    ModelFiles, ObjectBox, ObjectPose, PoseEstimator, RunOptions,
};
use dprost::run::checkpoint::Slot;
use dprost::run::load::ModelSource;
use dprost::util::signal::StopFlag;
use dprost::workflow::predict::decode::{decode, ExifOrientation};
use dprost::workflow::predict::inputs::{
    list_images, BoxInput, Boxes, Camera, Cameras, ImageRef, ImageSource,
};
use dprost::workflow::predict::{predict, ImageRecord, PredictConfig, PredictSummary, RESULTS_CSV};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

pub(crate) fn dataset() -> Dataset {
    Dataset::open(&support::fixture("bop_tiny")).expect("dataset")
}

pub(crate) fn scene_dir() -> PathBuf {
    support::fixture("bop_tiny").join("test").join("000002")
}

pub(crate) fn image(i: u32) -> PathBuf {
    scene_dir().join("rgb").join(format!("{i:06}.png"))
}

pub(crate) fn oracle(ds: &Dataset) -> OracleRefiner {
    let cfg = OracleConfig { crop_size: 16, ..OracleConfig::default() };
    OracleRefiner::new(ds, &ds.split("test").expect("split"), &[1, 2], cfg).expect("oracle")
}

/// The estimator of the oracle refiner on `ds`.
pub(crate) fn estimator(ds: &Dataset) -> PoseEstimator<OracleRefiner> {
    PoseEstimator::with_dataset(oracle(ds), ds).expect("estimator")
}

pub(crate) fn write(path: &Path, text: &str) {
    std::fs::write(path, text).expect("write");
}

fn dprost(args: &[OsString]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dprost")).args(args).output().expect("run dprost")
}

pub(crate) fn os(parts: &[&dyn AsRef<std::ffi::OsStr>]) -> Vec<OsString> {
    parts.iter().map(|p| p.as_ref().to_os_string()).collect()
}

/// `dprost predict --run ROOT --slot last` followed by `extra`.
pub(crate) fn predict_args(root: &Path, extra: &[&dyn AsRef<std::ffi::OsStr>]) -> Vec<OsString> {
    let mut args = os(&[&"predict", &"--run", &root, &"--slot", &"last"]);
    args.extend(os(extra));
    args
}

#[test]
fn predict_gives_the_poses_of_eval_run_bit_for_bit() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let dets = dir.path().join("gt_boxes.json");
    support::gt_detections(&ds, &[1, 2], &dets);
    let (a, b) = (dir.path().join("eval"), dir.path().join("predict"));
    let fixture = support::fixture("bop_tiny");
    let eval = dprost(&os(&[
        &"eval",
        &"--dataset",
        &fixture,
        &"--split",
        &"test",
        &"--out",
        &a,
        &"--run",
        &root,
        &"--slot",
        &"last",
        &"--detections",
        &dets,
        &"--pictures",
        &"0",
        &"--batch-size",
        &"3",
    ]));
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    let pred = dprost(&predict_args(
        &root,
        &[
            &"--images",
            &scene_dir().join("rgb"),
            &"--camera",
            &scene_dir().join("scene_camera.json"),
            &"--detections",
            &dets,
            &"--out",
            &b,
            &"--batch-size",
            &"3",
        ],
    ));
    assert!(pred.status.success(), "{}", String::from_utf8_lossy(&pred.stderr));
    assert!(!b.join(".lock").exists(), "predict into a new folder leaves no lock file");
    let stdout = String::from_utf8_lossy(&pred.stdout);
    assert!(
        stdout.contains("8 poses in 4 of 4 images (0 skipped)") && stdout.contains("images/s"),
        "{stdout}"
    );
    let (ours, theirs) =
        (support::csv_poses(&b.join(RESULTS_CSV)), support::csv_poses(&a.join("dprost_bop_tiny-test.csv")));
    assert_eq!(ours.len(), 8);
    assert_eq!(ours, theirs, "predict and eval --run give the same poses, to the last bit");

    // The per-image JSON: both objects, the initial pose and two stages, the final pose last.
    let rec: ImageRecord =
        serde_json::from_slice(&std::fs::read(b.join("000002_000001.json")).expect("json")).expect("record");
    assert_eq!((rec.scene_id, rec.im_id, rec.width, rec.height), (2, 1, 640, 480));
    assert_eq!(rec.objects.iter().map(|o| o.obj_id).collect::<Vec<_>>(), vec![1, 2]);
    for o in &rec.objects {
        assert_eq!(o.stages.len(), 3);
        assert_eq!((o.stages[2].r, o.stages[2].t), (o.r, o.t));
    }
    assert_eq!(rec.timing.stages.len(), 2);
    assert!(rec.timing.stages.iter().all(|s| s.network_ms > 0.0 && s.render_ms > 0.0));

    // The library entry point gives the same numbers; `load` wants the `best` checkpoint, which this run lacks.
    let files = ModelFiles {
        source: ModelSource::Run { dir: root.clone(), slot: Slot::Last },
        ..ModelFiles::run(&root)
    };
    let (est, _) = PoseEstimator::open(&files, &Device::Cpu).expect("open");
    let k = ds.split("test").expect("split").scene(2).expect("scene").intrinsics(1).expect("K");
    let rgb = image::open(image(1)).expect("png").to_rgb8();
    let boxes: Vec<ObjectBox> =
        rec.objects.iter().map(|o| ObjectBox::new(o.obj_id, BBox::from_xywh(o.bbox))).collect();
    let poses = est.estimate(&rgb, &k, &boxes).expect("estimate");
    for (p, o) in poses.iter().zip(&rec.objects) {
        assert_eq!((p.pose.r_row_major(), [p.pose.t.x, p.pose.t.y, p.pose.t.z]), (o.r, o.t));
    }
    let err = PoseEstimator::load(&root, &Device::Cpu).map(|_| ()).expect_err("no best checkpoint");
    assert!(support::error_of(err, "checkpoint").contains("no `best` checkpoint"));
}

#[test]
fn a_crops_pose_is_the_same_bits_in_any_batch_and_batches_span_images() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let files = ModelFiles {
        source: ModelSource::Run { dir: root.clone(), slot: Slot::Last },
        ..ModelFiles::run(&root)
    };
    let (est, _) = PoseEstimator::open(&files, &Device::Cpu).expect("open");
    let split = ds.split("test").expect("split");
    let k = |i: u32| split.scene(2).expect("scene").intrinsics(i).expect("K");
    let rgb = |i: u32| image::open(image(i)).expect("png").to_rgb8();
    let boxes = |n: usize, seed: usize| -> Vec<ObjectBox> {
        (0..n)
            .map(|i| {
                let j = (i * 37 + seed * 11) % 97;
                let bbox =
                    BBox { x: 40.0 + 5.0 * j as f64, y: 30.0 + 3.0 * j as f64, w: 60.0, h: 50.0 + j as f64 };
                ObjectBox::new(1 + (i % 2) as u32, bbox)
            })
            .collect()
    };
    // 45 crops in one batch (past the 42 rows where gemm changes how it sums the heads' products) and one at
    // a time: the same poses and renders, to the last bit.
    let many = boxes(45, 0);
    let at = |batch_size: usize| {
        let opts = EstimateOptions { batch_size, visuals: true, ..EstimateOptions::default() };
        est.estimate_image(&rgb(1), &k(1), &many, &opts).expect("estimate").objects
    };
    let alone = at(1);
    assert_eq!(alone.len(), 45);
    assert_ne!(alone[0].pose, alone[2].pose, "the rows differ");
    let stages = |objects: &[ObjectPose]| objects.iter().map(|o| o.stages.clone()).collect::<Vec<_>>();
    for batch_size in [45, 7] {
        let batched = at(batch_size);
        assert_eq!(stages(&batched), stages(&alone), "batches of {batch_size}");
        assert!(batched == alone, "batches of {batch_size}: the same crops and renders");
    }

    // Batches of 4 over images of 2, 0, 3 and 1 boxes: an image comes back once its last crop is refined, in
    // order, with the poses it gets alone.
    let counts = [2, 0, 3, 1];
    let mut batcher = ImageBatcher::new(&est, 4, None).expect("batcher");
    let mut returned = Vec::new();
    for (i, &n) in counts.iter().enumerate() {
        let image = ImageOptions { label: format!("image {i}"), image_id: (2, i as u32), visuals: false };
        let prepared = est.prepare(&rgb(i as u32), &k(i as u32), &boxes(n, i), &image).expect("prepare");
        assert_eq!(prepared.len(), n);
        let done = batcher.push(i, prepared).expect("push");
        returned.push(done.iter().map(|(tag, _)| *tag).collect::<Vec<_>>());
        for (tag, got) in done {
            let opts =
                EstimateOptions { batch_size: 1, image_id: (2, tag as u32), ..EstimateOptions::default() };
            let want = est.estimate_image(&rgb(tag as u32), &k(tag as u32), &boxes(counts[tag], tag), &opts);
            assert_eq!(stages(&got.objects), stages(&want.expect("alone").objects), "image {tag}");
            assert_eq!(got.refine_ms > 0.0, counts[tag] > 0, "image {tag}: its share of the batch time");
        }
    }
    let rest: Vec<usize> = batcher.finish().expect("finish").into_iter().map(|(tag, _)| tag).collect();
    assert_eq!(returned, [vec![], vec![], vec![0, 1], vec![]], "the first batch held images 0 and 2");
    assert_eq!(rest, [2, 3], "the last, short batch");
    assert!(ImageBatcher::<_, ()>::new(&est, 0, None).is_err());
}

#[test]
fn estimate_is_the_runner_path_and_keeps_the_asked_stages() {
    let ds = dataset();
    let split = ds.split("test").expect("split");
    let refiner = oracle(&ds);
    let src = BoxSource::Gt { kind: GtBox::BboxObj, noise: 0.05, seed: 3 };
    let samples = build_targets(&ds, &split, &TargetSelection::Default, &[1, 2], &src).expect("samples");
    let output = run(&refiner, &ds, &split, samples.clone(), &RunOptions::default()).expect("run");
    let est = PoseEstimator::with_dataset(&refiner, &ds).expect("estimator");
    let k = split.scene(2).expect("scene").intrinsics(2).expect("K");
    let rgb = image::open(image(2)).expect("png").to_rgb8();
    let rows: Vec<usize> = (0..samples.len()).filter(|&i| samples[i].im_id == 2).collect();
    let boxes: Vec<ObjectBox> = rows
        .iter()
        .map(|&i| ObjectBox { obj_id: samples[i].obj_id, bbox: samples[i].bbox.expect("box"), score: 0.5 })
        .collect();
    let opts = EstimateOptions { image_id: (2, 2), ..EstimateOptions::default() };
    let got = est.estimate_image(&rgb, &k, &boxes, &opts).expect("estimate");
    assert_eq!(got.objects.len(), 2);
    for (o, &i) in got.objects.iter().zip(&rows) {
        assert_eq!(o.stages.len(), 3);
        for (stage, pose) in o.stages.iter().enumerate() {
            assert_eq!(Some(*pose), output.poses[stage][i], "sample {i} stage {stage}");
        }
        assert_eq!((o.score, o.bbox), (0.5, samples[i].bbox.expect("box")));
    }
    assert_eq!(got.stage_timings.len(), 2);
    let one = EstimateOptions { stages: Some(1), visuals: true, ..opts.clone() };
    let first = est.estimate_image(&rgb, &k, &boxes, &one).expect("one stage");
    assert_eq!(first.objects[0].stages[..], got.objects[0].stages[..2]);
    assert_eq!(first.objects[0].pose, got.objects[0].stages[1]);
    assert_eq!(first.stage_timings.len(), 1);
    let visual = first.objects[0].visual.as_ref().expect("visual");
    assert_eq!((visual.size, visual.crop.len(), visual.renders.len()), (16, 3 * 16 * 16, 1));
    assert!(est.estimate(&rgb, &k, &[]).expect("no boxes").is_empty());
    let three = EstimateOptions { stages: Some(3), ..opts };
    let err = support::error_of(est.estimate_image(&rgb, &k, &boxes, &three).expect_err("stages"), "config");
    assert!(err.contains("--stages") && err.contains("2 stages"), "{err}");
}

#[test]
fn bad_boxes_and_cameras_are_argument_errors_naming_the_field() {
    let ds = dataset();
    let est = estimator(&ds);
    let rgb = image::RgbImage::new(64, 48);
    let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 32.0, cy: 24.0 };
    let b = |obj_id: u32, x: f64, y: f64, w: f64, h: f64| ObjectBox::new(obj_id, BBox { x, y, w, h });
    let opts = EstimateOptions { label: "frame.png".into(), ..EstimateOptions::default() };
    let check = |k: &Intrinsics, boxes: &[ObjectBox], what: &str, msg: &str| {
        let err = est.estimate_image(&rgb, k, boxes, &opts).map(|_| ()).expect_err(what);
        support::assert_argument_error(&err, what, msg);
        assert!(err.to_string().contains("frame.png"), "{err}");
    };
    check(
        &k,
        &[b(1, 1.0, 1.0, 10.0, 10.0), b(1, 5.0, 5.0, 0.0, 8.0)],
        "detection 1 (object 1): bbox",
        "w, h > 0",
    );
    check(&k, &[b(2, 64.0, 10.0, 10.0, 10.0)], "detection 0 (object 2): bbox", "outside the 64×48 image");
    check(&k, &[b(1, -20.0, 10.0, 20.0, 10.0)], "bbox", "outside");
    check(&k, &[b(1, f64::NAN, 10.0, 20.0, 10.0)], "bbox", "finite");
    check(&k, &[b(7, 1.0, 1.0, 10.0, 10.0)], "detection 0 (object 7): obj_id", "not one the model refines");
    check(&Intrinsics { fx: 0.0, ..k }, &[], "frame.png: camera fx", "> 0");
    check(&Intrinsics { cy: f64::INFINITY, ..k }, &[], "camera cy", "finite");
    // A box partly outside the image is refined (black outside).
    let gt = EstimateOptions { image_id: (2, 0), ..opts.clone() };
    let partly = est.estimate_image(&rgb, &k, &[b(1, -5.0, -5.0, 20.0, 20.0)], &gt).expect("partly inside");
    assert_eq!(partly.objects.len(), 1);
}

#[test]
fn cameras_in_every_form_and_a_missing_field_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let k = Intrinsics { fx: 585.0, fy: 578.0, cx: 330.4, cy: 236.2 };
    let img = ImageRef::new(image(1));
    assert_eq!((img.bop, img.name.as_str()), (Some((2, 1)), "000002_000001"));
    assert_eq!(img.keys, vec!["000001.png", "000001", "1", "2/1"]);
    let plain = Cameras::read(&support::fixture("bop_tiny").join("camera.json")).expect("camera.json");
    assert_eq!(plain.get(&img).expect("k"), Camera { k, size: Some((640, 480)) }, "with its size");
    let entry = dir.path().join("entry.json");
    write(&entry, r#"{"cam_K": [585.0, 0, 330.4, 0, 578.0, 236.2, 0, 0, 1], "depth_scale": 1}"#);
    assert_eq!(Cameras::read(&entry).expect("entry").get(&img).expect("k"), Camera { k, size: None });
    let scene = Cameras::read(&scene_dir().join("scene_camera.json")).expect("scene_camera.json");
    let want = dataset().split("test").expect("split").scene(2).expect("scene").intrinsics(1).expect("K");
    assert_eq!(scene.get(&img).expect("k").k, want);

    let named = dir.path().join("named.json");
    write(&named, r#"{"a.png": {"fx": 1, "fy": 2, "cx": 3, "cy": 4}, "b": {"fx": 1, "fy": 2, "cx": 3}}"#);
    let cams = Cameras::read(&named).expect("named");
    let a = cams.get(&ImageRef::new(dir.path().join("a.png"))).expect("a");
    assert_eq!(a.k, Intrinsics { fx: 1.0, fy: 2.0, cx: 3.0, cy: 4.0 });
    let err = support::error_of(
        cams.get(&ImageRef::new(dir.path().join("b.jpg"))).expect_err("no cy"),
        "malformed",
    );
    assert!(
        err.contains("named.json") && err.contains("b.jpg") && err.contains("missing field `cy`"),
        "{err}"
    );
    let err =
        support::error_of(cams.get(&ImageRef::new(dir.path().join("c.png"))).expect_err("none"), "data");
    assert!(err.contains("c.png") && err.contains("no entry"), "{err}");

    let missing = dir.path().join("missing.json");
    write(&missing, r#"{"fx": 1, "fy": 2, "cx": 3}"#);
    let err = support::error_of(Cameras::read(&missing).expect_err("no cy"), "malformed");
    assert!(err.contains("missing.json") && err.contains("missing field `cy`"), "{err}");
    let bad_k = dir.path().join("bad_k.json");
    write(&bad_k, r#"{"cam_K": [1, 2, 3]}"#);
    let err = support::error_of(Cameras::read(&bad_k).expect_err("cam_K"), "malformed");
    assert!(err.contains("cam_K"), "{err}");
}

#[test]
fn camera_values_are_checked_keys_may_be_zero_padded_and_a_byte_order_mark_is_read() {
    let dir = tempfile::tempdir().expect("tmp");
    let img = ImageRef::new(image(1));
    let k = Intrinsics { fx: 585.0, fy: 578.0, cx: 330.4, cy: 236.2 };
    let read = |name: &str, text: &str| {
        let path = dir.path().join(name);
        write(&path, text);
        Cameras::read(&path)
    };
    let err = support::error_of(
        read("neg.json", r#"{"fx": -1, "fy": 2, "cx": 3, "cy": 4}"#).expect_err("fx"),
        "malformed",
    );
    assert!(err.contains("neg.json") && err.contains("fx: expected a finite number > 0, found -1"), "{err}");
    let both = r#""fx": 585.0, "fy": 578.0, "cx": 330.4, "cy": 236.2, "cam_K": [585.0, 0, 330.4, 0, 578.0, 236.2, 0, 0, 1]"#;
    assert_eq!(read("both.json", &format!("{{{both}}}")).expect("agree").get(&img).expect("k").k, k);
    let err = read(
        "disagree.json",
        r#"{"fx": 572.4, "fy": 2, "cx": 3, "cy": 4, "cam_K": [1, 0, 1, 0, 1, 1, 0, 0, 1]}"#,
    );
    assert!(support::error_of(err.expect_err("disagree"), "malformed").contains("disagree"));
    let entry = r#"{"cam_K": [585.0, 0, 330.4, 0, 578.0, 236.2, 0, 0, 1]}"#;
    let padded = read("padded.json", &format!(r#"{{"000002/000001": {entry}}}"#)).expect("padded");
    assert_eq!(padded.get(&img).expect("SCENE/IMAGE zero-padded").k, k);
    let err = read("twice.json", &format!(r#"{{"1": {entry}, "000001": {entry}}}"#)).expect_err("twice");
    assert!(support::error_of(err, "malformed").contains("entries `000001` and `1` name the same image"));
    let err = read("same.json", &format!(r#"{{"1": {entry}, "1": {entry}}}"#)).expect_err("same key");
    assert!(support::error_of(err, "malformed").contains("key \"1\" is given twice"));
    let bom = read("bom.json", &format!("\u{feff}{entry}")).expect("a byte order mark");
    assert_eq!(bom.get(&img).expect("k").k, k);
}

#[test]
fn detections_keyed_by_image_name_or_bop_ids_in_eval_order() {
    let dir = tempfile::tempdir().expect("tmp");
    let map = dir.path().join("det.json");
    write(
        &map,
        r#"{"frame_7.png": [{"obj_id": 2, "bbox": [1, 2, 3, 4]}, {"obj_id": 1, "bbox_est": [5, 6, 7, 8], "score": 0.2},
                            {"obj_id": 1, "bbox": [9, 9, 9, 9], "score": 0.7}],
            "2/1": [{"obj_id": 1, "bbox_est": [10, 20, 30, 40], "score": 0.9}]}"#,
    );
    let boxes = Boxes::read(&BoxInput::Detections(map)).expect("read");
    let got = boxes.get(&ImageRef::new(dir.path().join("frame_7.png")));
    let summary: Vec<(usize, u32, f64)> = got.iter().map(|(i, b)| (*i, b.obj_id, b.score)).collect();
    assert_eq!(
        summary,
        vec![(2, 1, 0.7), (1, 1, 0.2), (0, 2, 1.0)],
        "by object, then by score; each its place"
    );
    assert_eq!(got[2].1.bbox, BBox { x: 1.0, y: 2.0, w: 3.0, h: 4.0 });
    let bop = boxes.get(&ImageRef::new(image(1)));
    assert_eq!(bop.iter().map(|(_, b)| b.bbox.w).collect::<Vec<_>>(), vec![30.0]);
    assert!(boxes.get(&ImageRef::new(image(0))).is_empty());
    // `eval` still needs SCENE/IMAGE keys.
    let err = dprost::bop::read_detections(&dir.path().join("det.json")).expect_err("names");
    assert!(support::error_of(err, "malformed").contains("'frame_7.png'"));
}

#[test]
fn image_folders_and_lists() {
    let dir = tempfile::tempdir().expect("tmp");
    for name in ["b.png", "a.JPG", "notes.txt", "c.jpeg"] {
        write(&dir.path().join(name), "x");
    }
    let names =
        |s: ImageSource| list_images(&s).expect("images").into_iter().map(|i| i.name).collect::<Vec<_>>();
    assert_eq!(names(ImageSource::Dir(dir.path().to_path_buf())), vec!["a", "b", "c"]);
    let list = dir.path().join("list.txt");
    write(&list, "# frames\nc.jpeg\n\n  b.png\n");
    let images = list_images(&ImageSource::List(list)).expect("list");
    assert_eq!(images[0].path, dir.path().join("c.jpeg"));
    assert_eq!(images.len(), 2);
    std::fs::create_dir(dir.path().join("sub")).expect("mkdir");
    write(&dir.path().join("sub/b.png"), "x");
    let dup = dir.path().join("dup.txt");
    write(&dup, "b.png\nsub/b.png\n");
    let err = support::error_of(list_images(&ImageSource::List(dup)).expect_err("duplicate"), "data");
    assert!(err.contains("`b.json`") && err.contains("distinct names"), "{err}");
    let empty = tempfile::tempdir().expect("tmp");
    let err = list_images(&ImageSource::Dir(empty.path().to_path_buf())).expect_err("empty");
    assert!(support::error_of(err, "data").contains("no images"));
    // A missing --image, --images or --list names the flag.
    let none = dir.path().join("none");
    for (source, flag) in [
        (ImageSource::File(none.clone()), "--image"),
        (ImageSource::Dir(none.clone()), "--images"),
        (ImageSource::List(none.clone()), "--list"),
    ] {
        let err = support::error_of(list_images(&source).expect_err(flag), "io");
        assert_eq!(err, format!("{}: does not exist (given to {flag})", none.display()));
    }
    let err = list_images(&ImageSource::File(dir.path().to_path_buf())).expect_err("a folder");
    assert!(support::error_of(err, "argument").contains("is a folder: --images"));
    let bom = dir.path().join("bom.txt");
    write(&bom, "\u{feff}b.png\n");
    assert_eq!(list_images(&ImageSource::List(bom)).expect("bom")[0].path, dir.path().join("b.png"));
    // A listed image that does not exist is refused up front, as a missing --image is, naming the list and
    // its line (blank and comment lines count); several are refused at once.
    let gone = dir.path().join("gone.txt");
    write(&gone, "# frames\n\nb.png\n  gone.png\n");
    let err = support::error_of(list_images(&ImageSource::List(gone.clone())).expect_err("gone"), "io");
    let want = format!(
        "{}: does not exist (--list {}, line 4)",
        dir.path().join("gone.png").display(),
        gone.display()
    );
    assert_eq!(err, want);
    let two = dir.path().join("two.txt");
    write(&two, "x.png\nb.png\n# y.png\nsub/y.png\n");
    let err = list_images(&ImageSource::List(two.clone())).expect_err("two");
    assert_eq!(support::kind(&err), "problems");
    let dprost::Error::Problems { problems, .. } = &err else { unreachable!() };
    assert!(problems.iter().all(|p| support::kind(p) == "io"), "{err}");
    let err = err.to_string();
    assert!(err.starts_with(&format!("--list {}: 2 problems", two.display())), "{err}");
    assert!(err.contains("x.png: does not exist") && err.contains("line 1)"), "{err}");
    assert!(err.contains(&format!("{}: does not exist", dir.path().join("sub/y.png").display())), "{err}");
    assert!(err.contains("line 4)") && !err.contains("line 2)"), "{err}");
    std::fs::create_dir_all(dir.path().join("frames.png")).unwrap();
    let folder = dir.path().join("folder.txt");
    write(
        &folder,
        "b.png
frames.png
",
    );
    let err = support::error_of(list_images(&ImageSource::List(folder.clone())).expect_err("folder"), "io");
    let want = format!("frames.png: is a folder, not an image (--list {}, line 2)", folder.display());
    assert!(err.ends_with(&want), "{err}");
}

/// A folder `000002/rgb` with test images 0 and 1 of the fixture and a corrupt `000002.png`.
pub(crate) fn frames(dir: &Path) -> PathBuf {
    let frames = dir.join("000002").join("rgb");
    std::fs::create_dir_all(&frames).expect("mkdir");
    for i in 0..2 {
        std::fs::copy(image(i), frames.join(format!("{i:06}.png"))).expect("copy");
    }
    write(&frames.join("000002.png"), "not a png");
    frames
}

/// The box of object 1 in the fixture's scene-2 images, for every image.
pub(crate) fn object_1_box() -> BoxInput {
    BoxInput::Boxes(vec![ObjectBox::new(1, BBox { x: 434.0, y: 189.0, w: 120.0, h: 103.0 })])
}

pub(crate) fn config(images: ImageSource, camera: PathBuf, boxes: BoxInput, out: PathBuf) -> PredictConfig {
    PredictConfig {
        images,
        camera,
        boxes,
        out,
        stages: None,
        pictures: false,
        batch_size: 16,
        exif_orientation: ExifOrientation::Ignore,
        stop: StopFlag::new(),
    }
}

#[test]
fn one_bad_image_is_skipped_and_the_others_go_on() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let frames = frames(dir.path());
    // Per-image cameras (by stem, image id and file name): image 1's lacks cy; image 2 does not decode.
    let cams = dir.path().join("cams.json");
    let k = r#""fx": 585.0, "fy": 578.0, "cx": 330.4"#;
    write(
        &cams,
        &format!(r#"{{"000000": {{{k}, "cy": 236.2}}, "1": {{{k}}}, "000002.png": {{{k}, "cy": 1}}}}"#),
    );
    let boxes = object_1_box();
    let out = dir.path().join("out");
    let summary = predict(&est, &ds, &config(ImageSource::Dir(frames.clone()), cams, boxes, out.clone()))
        .expect("predict");
    assert_eq!((summary.images, summary.done, summary.objects), (3, 1, 1));
    let why: Vec<(String, &str)> = summary
        .skipped
        .iter()
        .map(|s| (s.image.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string(), s.error.as_str()))
        .collect();
    assert_eq!(why[0].0, "000001.png");
    assert!(
        why[0].1.contains("cams.json") && why[0].1.contains("000001.png") && why[0].1.contains("`cy`"),
        "{why:?}"
    );
    assert_eq!(why[1].0, "000002.png");
    assert!(why[1].1.contains("000002.png"), "{why:?}");
    assert!(out.join("000002_000000.json").is_file() && !out.join("000002_000001.json").exists());
    let written: PredictSummary =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("json");
    assert_eq!(written, summary);
    assert_eq!(support::csv_poses(&out.join(RESULTS_CSV)).len(), 1);

    // A detection outside its image skips the image; one of an object the model did not train is left out,
    // and the image's others refined.
    let det = dir.path().join("det.json");
    write(
        &det,
        r#"{"2/0": [{"obj_id": 1, "bbox": [700, 10, 30, 30]}],
            "000001": [{"obj_id": 5, "bbox": [1, 2, 30, 40]}, {"obj_id": 1, "bbox": [434, 189, 120, 103]}]}"#,
    );
    let camera = support::fixture("bop_tiny").join("camera.json");
    let list = dir.path().join("list.txt");
    write(&list, "000002/rgb/000000.png\n000002/rgb/000001.png\n");
    let cfg =
        config(ImageSource::List(list), camera.clone(), BoxInput::Detections(det), dir.path().join("o2"));
    let summary = predict(&est, &ds, &cfg).expect("predict");
    assert_eq!((summary.done, summary.objects), (1, 1));
    assert_eq!(summary.left_out, std::collections::BTreeMap::from([(5, 1)]));
    let errors: Vec<&str> = summary.skipped.iter().map(|s| s.error.as_str()).collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(
        errors[0].contains("000000.png: detection 0 (object 1): bbox") && errors[0].contains("outside"),
        "{errors:?}"
    );

    // Errors that concern every image stop before any: a --camera or --detections file that does not exist
    // (named with its flag), a --box of zero area, too many stages.
    let gone = dir.path().join("gone.json");
    let with_camera =
        config(ImageSource::File(image(0)), gone.clone(), object_1_box(), dir.path().join("o3"));
    let with_detections = config(
        ImageSource::File(image(0)),
        camera.clone(),
        BoxInput::Detections(gone.clone()),
        dir.path().join("o3"),
    );
    for (cfg, flag) in [(with_camera, "--camera"), (with_detections, "--detections")] {
        let err = support::error_of(predict(&est, &ds, &cfg).expect_err(flag), "io");
        assert_eq!(err, format!("{}: does not exist (given to {flag})", gone.display()));
    }
    let zero = BoxInput::Boxes(vec![ObjectBox::new(1, BBox { x: 1.0, y: 2.0, w: 0.0, h: 5.0 })]);
    let cfg = config(ImageSource::File(image(0)), camera.clone(), zero, dir.path().join("o3"));
    let err = predict(&est, &ds, &cfg).expect_err("zero area");
    support::assert_argument_error(&err, "--box 1:1,2,0,5: bbox", "w, h > 0");
    assert!(!dir.path().join("o3").exists(), "nothing written");
    let mut cfg = config(ImageSource::File(image(0)), camera, BoxInput::Boxes(vec![]), dir.path().join("o4"));
    cfg.stages = Some(3);
    assert!(support::error_of(predict(&est, &ds, &cfg).expect_err("stages"), "config").contains("--stages"));
}

/// Writes `rgb` as a JPEG whose EXIF orientation tag is `exif` (an APP1 segment after the start marker).
fn jpeg_with_orientation(rgb: &image::RgbImage, exif: u16, path: &Path) {
    let mut jpeg = Vec::new();
    image::DynamicImage::ImageRgb8(rgb.clone())
        .write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
        .expect("encode");
    // "Exif\0\0", a big-endian TIFF header, one IFD entry: tag 0x0112 (orientation), SHORT, count 1.
    let mut app1 = b"Exif\0\0MM\0\x2a\0\0\0\x08\0\x01\x01\x12\0\x03\0\0\0\x01".to_vec();
    app1.extend(exif.to_be_bytes());
    app1.extend([0, 0, 0, 0, 0, 0]);
    let mut file = jpeg[..2].to_vec();
    file.extend([0xff, 0xe1]);
    file.extend(((app1.len() + 2) as u16).to_be_bytes());
    file.extend(app1);
    file.extend(&jpeg[2..]);
    std::fs::write(path, file).expect("write");
}

#[test]
fn an_exif_orientation_is_ignored_unless_asked_and_said_once() {
    let dir = tempfile::tempdir().expect("tmp");
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).expect("mkdir");
    let rgb = image::open(image(0)).expect("png").to_rgb8();
    let frame = frames.join("a.jpg");
    jpeg_with_orientation(&rgb, 6, &frame);
    jpeg_with_orientation(&rgb, 6, &frames.join("b.jpg"));
    let stored = decode(&frame, ExifOrientation::Ignore).expect("decode");
    assert_eq!((stored.exif, stored.rgb.dimensions()), (6, (640, 480)));
    assert_eq!(stored.rgb, image::open(&frame).expect("jpeg").to_rgb8(), "the stored pixels");
    let upright = decode(&frame, ExifOrientation::Apply).expect("decode");
    assert_eq!((upright.exif, upright.rgb.dimensions()), (6, (480, 640)));
    assert_eq!(upright.rgb, image::imageops::rotate90(&stored.rgb), "turned 90° clockwise");
    let plain = decode(&image(0), ExifOrientation::Apply).expect("png");
    assert_eq!((plain.exif, plain.rgb), (1, rgb));

    let root = support::tiny_run(dir.path());
    let stored_camera = support::fixture("bop_tiny").join("camera.json");
    // Upright, the camera turns with the image: a camera.json for 640×480 images does not fit it.
    let turned = dir.path().join("turned.json");
    write(&turned, r#"{"fx": 578.0, "fy": 585.0, "cx": 243.8, "cy": 330.4, "width": 480, "height": 640}"#);
    let run = |camera: &Path, extra: &[&str], out: &str| {
        let out = dir.path().join(out);
        let mut args = predict_args(&root, &[&"--images", &frames, &"--camera", &camera, &"--out", &out]);
        args.extend(extra.iter().map(OsString::from));
        let ran = dprost(&args);
        let stderr = String::from_utf8_lossy(&ran.stderr).into_owned();
        let rec: Option<ImageRecord> =
            std::fs::read(out.join("a.json")).ok().map(|b| serde_json::from_slice(&b).expect("record"));
        (ran.status.code(), stderr, rec)
    };
    let (code, stderr, rec) = run(&stored_camera, &["--box", "1:434,189,120,103"], "stored");
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(stderr.matches("EXIF orientation tag").count(), 1, "said once for both images: {stderr}");
    assert!(stderr.contains("a.jpg") && stderr.contains("turn it 90° clockwise"), "{stderr}");
    assert!(stderr.contains("--exif-orientation apply"), "{stderr}");
    let rec = rec.expect("a.json");
    assert_eq!((rec.exif_orientation, rec.upright, rec.width, rec.height), (6, false, 640, 480));
    // Upright, the box of the same object is turned with the image: (x, y) → (480 − y − h, x).
    let upright = ["--box", "1:188,434,103,120", "--exif-orientation", "apply"];
    let (code, stderr, _) = run(&stored_camera, &upright, "sideways");
    assert_eq!(code, Some(5), "no image done: {stderr}");
    assert!(stderr.contains("640×480 images, this one is 480×640") && stderr.contains("EXIF"), "{stderr}");
    let (code, stderr, rec) = run(&turned, &upright, "upright");
    assert_eq!(code, Some(0), "{stderr}");
    assert!(!stderr.contains("EXIF orientation tag"), "{stderr}");
    let rec = rec.expect("a.json");
    assert_eq!((rec.exif_orientation, rec.upright, rec.width, rec.height), (6, true, 480, 640));
}

#[test]
fn a_camera_for_another_image_size_skips_the_image_and_a_centre_outside_or_a_suspect_box_is_said_once() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let frames = frames(dir.path());
    let boxes = object_1_box();
    // A BOP camera.json of the same camera at twice the resolution.
    let big = dir.path().join("big.json");
    write(&big, r#"{"fx": 1170.0, "fy": 1156.0, "cx": 660.8, "cy": 472.4, "width": 1280, "height": 960}"#);
    let out = dir.path().join("big");
    let summary = predict(&est, &ds, &config(ImageSource::Dir(frames.clone()), big, boxes.clone(), out))
        .expect("predict");
    assert_eq!((summary.images, summary.done), (3, 0));
    let error = &summary.skipped[0].error;
    assert!(error.contains("big.json") && error.contains("1280×960 images, this one is 640×480"), "{error}");
    assert!(error.contains("scale fx and cx by 0.5, fy and cy by 0.5"), "{error}");

    // Without a size, the same camera's principal point lies outside the 640×480 images: said once, and the
    // images are done.
    let root = support::tiny_run(dir.path());
    let loose = dir.path().join("loose.json");
    write(&loose, r#"{"fx": 1170.0, "fy": 1156.0, "cx": 660.8, "cy": 472.4}"#);
    let run = |camera: &Path, bbox: &str, out: &str| {
        let mut args = predict_args(&root, &[&"--images", &frames, &"--camera", &camera]);
        args.extend(os(&[&"--box", &bbox, &"--out", &dir.path().join(out)]));
        let ran = dprost(&args);
        (ran.status.code(), String::from_utf8_lossy(&ran.stderr).into_owned())
    };
    let (code, stderr) = run(&loose, "1:434,189,120,103", "loose");
    assert_eq!(code, Some(8), "two done, one does not decode: {stderr}");
    assert_eq!(stderr.matches("principal point").count(), 1, "said once for both images: {stderr}");
    assert!(stderr.contains("(660.8, 472.4)") && stderr.contains("000000.png"), "{stderr}");
    let camera = support::fixture("bop_tiny").join("camera.json");
    let (_, stderr) = run(&camera, "1:434,189,120,103", "fits");
    let suspect = ["principal point", "normalised", "of its area inside"];
    assert!(suspect.iter().all(|s| !stderr.contains(s)), "{stderr}");
    // So is a box of under 2 px, as every box in normalised coordinates is; the images are done.
    let (code, stderr) = run(&camera, "1:0.68,0.39,0.19,0.21", "normalised");
    assert_eq!(code, Some(8), "two done, one does not decode: {stderr}");
    assert_eq!(stderr.matches("normalised to [0, 1]").count(), 1, "said once for both images: {stderr}");
    assert!(stderr.contains("detection 0 (object 1)") && stderr.contains("0.19×0.21 px"), "{stderr}");
    assert!(!stderr.contains("of its area inside"), "a tiny box inside its image: {stderr}");
    // So is a box with less than half its area inside its image, here (x1, y1, x2, y2) read as (x, y, w, h).
    let (code, stderr) = run(&camera, "1:434,189,554,292", "corners");
    assert_eq!(code, Some(8), "two done, one does not decode: {stderr}");
    assert_eq!(stderr.matches("of its area inside").count(), 1, "said once for both images: {stderr}");
    assert!(stderr.contains("detection 0 (object 1) of") && stderr.contains("000000.png"), "{stderr}");
    let said = "[434, 189, 554, 292] with only 37.1% of its area inside the 640×480 image";
    assert!(stderr.contains(said), "{said} in {stderr}");
    // The rule: less than half of the area inside; a box far larger than its image is.
    let half = BBox { x: -60.0, y: 0.0, w: 120.0, h: 10.0 };
    assert!(!is_mostly_outside(&half, (640, 480)), "half inside");
    assert!(is_mostly_outside(&BBox { x: -61.0, ..half }, (640, 480)), "just under half inside");
    let large = BBox { x: -10.0, y: -10.0, w: 1000.0, h: 1000.0 };
    assert!(is_mostly_outside(&large, (640, 480)), "far larger than the image");

    // A size that is not one stops the run, naming the field.
    for (camera, field) in [
        (r#""width": 640"#, "missing field `height`"),
        (r#""width": 640, "height": 0"#, "height: expected a whole number of pixels > 0, found 0"),
        (r#""width": 640.5, "height": 480"#, "width: expected a whole number"),
    ] {
        let path = dir.path().join("bad.json");
        write(&path, &format!(r#"{{"fx": 585.0, "fy": 578.0, "cx": 330.4, "cy": 236.2, {camera}}}"#));
        let cfg = config(ImageSource::Dir(frames.clone()), path, boxes.clone(), dir.path().join("bad"));
        let err = predict(&est, &ds, &cfg).expect_err(field);
        assert!(err.to_string().contains("bad.json") && err.to_string().contains(field), "{err}");
        assert!(!dir.path().join("bad").exists(), "nothing written");
    }
}

#[test]
fn a_second_run_into_the_same_folder_replaces_the_first_runs_files() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let frames = frames(dir.path());
    let camera = support::fixture("bop_tiny").join("camera.json");
    let boxes = object_1_box();
    let out = dir.path().join("out");
    // A folder that holds only the `.lock` that a killed run left (no process holds it): it blocks nothing.
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join(".lock"), "").expect("stale lock");
    let mut first = config(ImageSource::Dir(frames), camera.clone(), boxes.clone(), out.clone());
    first.pictures = true;
    let summary = predict(&est, &ds, &first).expect("first");
    assert!(!out.join(".lock").exists(), "the lock's file goes with the lock");
    let written = [
        "pictures/000002_000000.png",
        "000002_000000.json",
        "pictures/000002_000001.png",
        "000002_000001.json",
    ];
    assert_eq!(summary.written, written, "the two good images of three");
    let names = |d: &Path| {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert!(names(&out).contains(&"000002_000001.json".to_string()));
    // One image into the same folder: the first run's per-image files go, the rest is rewritten.
    let second = config(ImageSource::File(image(0)), camera, boxes, out.clone());
    let summary = predict(&est, &ds, &second).expect("second");
    assert_eq!(summary.written, ["000002_000000.json"]);
    assert_eq!(
        names(&out),
        ["000002_000000.json", "results_bop19.csv", "summary.json"],
        "the first run's pictures are gone, with the folder they leave empty"
    );
    // Files of the user's own stay, also where a summary names them in another form than predict writes.
    std::fs::write(out.join("notes.txt"), "mine").expect("write");
    std::fs::write(dir.path().join("outside.json"), "{}").expect("write");
    let mut listed: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("json");
    listed["written"] = serde_json::json!([
        "000002_000000.json",
        "notes.txt",
        "../outside.json",
        "pictures/../x.png",
        "summary.json"
    ]);
    std::fs::write(out.join("summary.json"), listed.to_string()).expect("write");
    predict(&est, &ds, &second).expect("third");
    assert!(out.join("notes.txt").is_file() && dir.path().join("outside.json").is_file());
}

#[test]
fn cli_reports_a_corrupt_image_with_its_exit_code_and_draws_the_others() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let frames = frames(dir.path());
    let out = dir.path().join("out");
    let camera = support::fixture("bop_tiny").join("camera.json");
    let args = |camera: &Path, out: &Path| {
        let boxes =
            [&"--box" as &dyn AsRef<std::ffi::OsStr>, &"1:434,189,120,103", &"--box", &"2:417,204,40,58"];
        let mut args = predict_args(&root, &[&"--images", &frames, &"--camera", &camera, &"--out", &out]);
        args.extend(os(&boxes));
        args.push("--pictures".into());
        args
    };
    let run = dprost(&args(&camera, &out));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(8), "{stderr}");
    assert!(stderr.contains("skipped") && stderr.contains("000002.png"), "{stderr}");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("4 poses in 2 of 3 images (1 skipped)"), "{stdout}");
    let picture = image::open(out.join("pictures").join("000002_000000.png")).expect("png").to_rgb8();
    assert!(picture.pixels().filter(|p| p.0 == [0, 0, 255]).count() > 50, "blue contours drawn");
    let second = dprost::draw::object_colour(2).0;
    assert!(picture.pixels().filter(|p| p.0 == second).count() > 50, "object 2 in a colour of its own");
    assert!(!out.join("pictures").join("000002_000002.png").exists());

    let bad = dir.path().join("bad_camera.json");
    write(&bad, r#"{"fx": 585.0, "fy": 578.0, "cy": 236.2}"#);
    let run = dprost(&args(&bad, &dir.path().join("o2")));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("bad_camera.json") && stderr.contains("missing field `cx`"), "{stderr}");
    let one_image = |extra: &[&str]| {
        let mut args = predict_args(&root, &[&"--image", &image(0), &"--camera", &camera, &"--out", &out]);
        args.extend(extra.iter().map(OsString::from));
        dprost(&args)
    };
    assert_eq!(one_image(&[]).status.code(), Some(2), "boxes are required");
    let run = one_image(&["--box", "1:5,5,0,3"]);
    assert_eq!(run.status.code(), Some(2), "a box of zero area is a bad flag value");
    assert!(String::from_utf8_lossy(&run.stderr).contains("w, h > 0"));
    let run = one_image(&["--box", "1:5,5,10"]);
    assert!(String::from_utf8_lossy(&run.stderr).contains("OBJ:x,y,w,h"));
    // A listed image that does not exist stops the run before any image, as a missing --image does: exit 3.
    let list = dir.path().join("list.txt");
    write(&list, &format!("{}\n\n# next\n{}\n", image(0).display(), frames.join("none.png").display()));
    let run = dprost(&predict_args(
        &root,
        &[
            &"--list",
            &list,
            &"--camera",
            &camera,
            &"--box",
            &"1:434,189,120,103",
            &"--out",
            &dir.path().join("o3"),
        ],
    ));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(3), "{stderr}");
    let said = format!("none.png: does not exist (--list {}, line 4)", list.display());
    assert!(stderr.contains(&said), "{said} in {stderr}");
    assert!(!dir.path().join("o3").exists(), "nothing written");
    // So does a --camera or --detections file that does not exist, naming the flag.
    let gone = dir.path().join("gone.json");
    let run = dprost(&predict_args(
        &root,
        &[&"--image", &image(0), &"--camera", &gone, &"--box", &"1:434,189,120,103", &"--out", &out],
    ));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("gone.json: does not exist (given to --camera)"), "{stderr}");
    let run = one_image(&["--detections", gone.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("gone.json: does not exist (given to --detections)"), "{stderr}");
    let elsewhere = dir.path().join("elsewhere.json");
    write(&elsewhere, r#"{"other.png": [{"obj_id": 1, "bbox": [5, 5, 10, 10]}]}"#);
    let run = one_image(&["--detections", elsewhere.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("no detection of") && stderr.contains("names one of the 1 images"), "{stderr}");
    // The help states the codes seen above.
    let help = String::from_utf8_lossy(&dprost(&os(&[&"help", &"predict"])).stdout).into_owned();
    assert!(
        help.contains("8 when some images or detections were skipped") && help.contains("4 a malformed"),
        "{help}"
    );
}

/// A run of [`support::tiny_model_config`] for `object` alone, trained one step into `dir/obj_N`.
fn one_object_run(dir: &Path, object: u32) -> PathBuf {
    let mut config = support::tiny_model_config();
    config.data.objects = vec![object];
    support::one_step_run(&dir.join(format!("obj_{object}")), &config)
}

#[test]
fn runs_of_different_objects_evaluate_and_predict_together() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let (one, two) = (one_object_run(dir.path(), 1), one_object_run(dir.path(), 2));
    let fixture = support::fixture("bop_tiny");
    let eval = |runs: &[&PathBuf], out: &Path| {
        let mut args =
            os(&[&"eval", &"--dataset", &fixture, &"--split", &"test", &"--out", &out, &"--gt-boxes"]);
        for run in runs {
            args.extend(os(&[&"--run", run]));
        }
        args.extend(os(&[&"--slot", &"last", &"--pictures", &"0", &"--batch-size", &"3"]));
        dprost(&args)
    };
    let (both, alone1, alone2) = (dir.path().join("both"), dir.path().join("one"), dir.path().join("two"));
    for (runs, out) in [(&[&one, &two][..], &both), (&[&one][..], &alone1), (&[&two][..], &alone2)] {
        let done = eval(runs, out);
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert!(done.status.success(), "{stderr}");
        let said = stderr.contains("obj_1: objects [1]") && stderr.contains("obj_2: objects [2]");
        assert_eq!(
            said,
            runs.len() == 2,
            "which run refines which objects, when there are several: {stderr}"
        );
    }
    // One report over both objects, each pose the one its own run gives alone.
    let csv = |d: &Path| support::csv_poses(&d.join("dprost_bop_tiny-test.csv"));
    let mut apart = [csv(&alone1), csv(&alone2)].concat();
    apart.sort();
    assert_eq!(csv(&both).len(), 8);
    assert_eq!(csv(&both), apart, "each run refines its own object's targets");
    let report = std::fs::read_to_string(both.join("report.md")).expect("report.md");
    assert!(report.contains("| 1 |") && report.contains("| 2 |"), "{report}");

    // predict with both runs (one flag, two folders) gives the same poses for the same boxes, in batches of
    // another size.
    let dets = dir.path().join("gt_boxes.json");
    support::gt_detections(&ds, &[1, 2], &dets);
    let predicted = dir.path().join("predict");
    let mut args = os(&[&"predict", &"--run", &one, &two, &"--slot", &"last"]);
    args.extend(os(&[
        &"--images",
        &scene_dir().join("rgb"),
        &"--camera",
        &scene_dir().join("scene_camera.json"),
    ]));
    args.extend(os(&[&"--detections", &dets, &"--out", &predicted, &"--batch-size", &"5"]));
    let pred = dprost(&args);
    assert!(pred.status.success(), "{}", String::from_utf8_lossy(&pred.stderr));
    assert_eq!(support::csv_poses(&predicted.join(RESULTS_CSV)), csv(&both));

    // A batch above the bound is refused before any model loads (naming the flag, nothing written); one
    // within it but beyond the machine's memory beside both models (no machine has a terabyte of it) is
    // refused, naming both flags, by the check predict makes before any image.
    let huge = dir.path().join("huge");
    let last = args.len() - 3;
    args[last] = huge.clone().into();
    *args.last_mut().unwrap() = "4097".into();
    args[3] = dir.path().join("no-such-run").into();
    let refused = dprost(&args);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--batch-size: 4097; expected 1 to 4096"), "before the missing run: {stderr}");
    assert!(!huge.exists(), "nothing written");
    let last_of = |dir: &PathBuf| ModelFiles::of(ModelSource::Run { dir: dir.clone(), slot: Slot::Last });
    let files = [last_of(&one), last_of(&two)];
    let (estimator, _) = PoseEstimator::open_set(&files, &Device::Cpu).expect("both runs");
    let err = estimator.refiner().check_fits(1_000_000_000_000, &Device::Cpu).unwrap_err().to_string();
    assert!(err.contains("--batch-size, --run (2 runs)"), "{err}");
    assert!(
        err.contains("crops beside the weights and references of every run's model needs about"),
        "{err}"
    );

    // An object two runs both refine is refused, naming the runs, exit code 6.
    let twice = eval(&[&one, &one], &dir.path().join("twice"));
    let stderr = String::from_utf8_lossy(&twice.stderr);
    assert_eq!(twice.status.code(), Some(6), "{stderr}");
    assert!(stderr.contains("obj_1: is given twice: give each model once"), "{stderr}");

    // Detections that name no target are said to be so: every target then counts as missed.
    let none = dir.path().join("elsewhere.json");
    write(&none, r#"[{"scene_id": 77, "image_id": 0, "category_id": 1, "bbox": [1, 2, 3, 4], "score": 1}]"#);
    let out = dir.path().join("elsewhere");
    let args = os(&[&"eval", &"--dataset", &fixture, &"--out", &out, &"--run", &one, &"--slot", &"last"]);
    let done = dprost(&[args, os(&[&"--pictures", &"0", &"--detections", &none])].concat());
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    assert!(stderr.contains("none of the 1 detections of") && stderr.contains("split 'test'"), "{stderr}");
}
