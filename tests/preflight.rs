//! The pre-flight of `train`, `carve` and `eval`: before any work, every image, list entry, reference
//! feature and mesh they will read is checked, and every problem is reported at once, each naming its
//! file; nothing is written before it passes.

use crate::support;

use dprost::bop::Dataset;
use dprost::config::{ImageList, Projector, TrainConfig};
use dprost::data::{check_training_images, TrainingSet};
use dprost::reference::{reference_path, ReferenceFeature};
use dprost::run::checkpoint::Slot;
use dprost::run::run_dir::RunDir;
use dprost::train::{train, TrainOptions};
use dprost::Error;
use std::path::Path;

/// The tiny training config on the dataset at `root`, object 1 only.
fn config_on(root: &Path) -> TrainConfig {
    let mut c = support::tiny_train_config();
    c.data.root = root.to_path_buf();
    c.data.objects = vec![1];
    c
}

/// The problems of an [`Error::Problems`], as text, after checking their count.
fn problems(err: &Error, expected: usize) -> Vec<String> {
    let Error::Problems { problems, total, .. } = err else {
        panic!("expected a list of problems, got {err}")
    };
    assert_eq!(*total, expected, "{err}");
    problems.iter().map(|p| p.to_string()).collect()
}

fn set_principal_point(scene: &Path, im_id: u32, cx: f64) {
    let path = scene.join("scene_camera.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json[im_id.to_string()]["cam_K"][2] = serde_json::json!(cx);
    std::fs::write(&path, json.to_string()).unwrap();
}

#[test]
fn training_preflight_reports_every_bad_image_at_once() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let scene = root.join("train/000001");
    std::fs::remove_file(scene.join("rgb/000003.png")).unwrap();
    let cut = scene.join("rgb/000005.png");
    let bytes = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    image::RgbImage::new(320, 240).save(scene.join("rgb/000007.png")).unwrap();
    set_principal_point(&scene, 9, 5000.0);
    let config = config_on(&root);
    let set = TrainingSet::open(&config.data, 0, 0.0).unwrap();
    let err = check_training_images(&set, &config.data).unwrap_err();
    let text = problems(&err, 4).join("\n");
    assert!(text.contains("rgb/000003.png") && text.contains("missing"), "{text}");
    assert!(text.contains("rgb/000005.png"), "{text}");
    assert!(
        text.contains("rgb/000007.png") && text.contains("320×240") && text.contains("640×480"),
        "{text}"
    );
    assert!(text.contains("scene_camera.json: image 9") && text.contains("principal point (5000"), "{text}");
    // train() stops with the same list before its first step: no checkpoint, no log line.
    let run = RunDir::create(&dir.path().join("run"), &config).unwrap();
    let err = train(&config, &run, false, &TrainOptions::default()).unwrap_err();
    assert_eq!(problems(&err, 4).join("\n"), text);
    assert!(run.checkpoints().load(Slot::Last).unwrap().is_none());
    assert!(run.read_metrics().unwrap().is_empty());
}

#[test]
fn split_list_entries_naming_missing_frames_are_errors_or_counted_warnings() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let list = root.join("duck_train.txt");
    std::fs::write(&list, "01/000001\n01/000050\n01/000002\n02/000001\n").unwrap();
    let mut config = config_on(&root);
    config.data.real.lists = vec![ImageList { file: list, scene: None }];
    let err = TrainingSet::open(&config.data, 0, 0.0).unwrap_err();
    let text = problems(&err, 2).join("\n");
    assert!(text.contains("duck_train.txt, line 2") && text.contains("scene 1 image 49"), "{text}");
    assert!(text.contains("duck_train.txt, line 4") && text.contains("scene 2 image 0"), "{text}");
    assert!(text.contains("data.real.allow_missing_frames"), "{text}");
    config.data.real.allow_missing_frames = true;
    let set = TrainingSet::open(&config.data, 0, 0.0).unwrap();
    let images: Vec<u32> = set.train.iter().map(|i| i.im_id).collect();
    assert_eq!(images, vec![0, 1], "the two frames the split has");
}

#[test]
fn broken_meshes_are_reported_together() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    std::fs::write(root.join("models/obj_000001.ply"), "not a ply\n").unwrap();
    std::fs::write(
        root.join("models/obj_000002.ply"),
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
         end_header\n0 0 0\nnan 1 1\n",
    )
    .unwrap();
    let mut config = config_on(&root);
    config.data.objects = vec![];
    let err = TrainingSet::open(&config.data, 0, 0.0).unwrap_err();
    let text = problems(&err, 2).join("\n");
    assert!(text.contains("obj_000001.ply") && text.contains("not a PLY file"), "{text}");
    assert!(
        text.contains("obj_000002.ply") && text.contains("vertex 1") && text.contains("finite"),
        "{text}"
    );
}

/// Writes a reference feature of `obj` in `dir` whose first RGB value is `first`.
fn write_reference(dir: &Path, obj: u32, radius: f64, first: f32) {
    use safetensors::tensor::{Dtype, SafeTensors, TensorView};
    let s = 4;
    let feature = ReferenceFeature {
        obj_id: obj,
        radius,
        size: s,
        rgb: vec![0.5; 3 * s * s * s],
        mask: vec![1.0; s * s * s],
        views: vec![],
        compat: dprost::compat::Compat::Dprost,
    };
    let path = reference_path(dir, obj);
    std::fs::create_dir_all(dir).unwrap();
    feature.save(&path).unwrap();
    // Patch the first RGB value in the file (save itself refuses a NaN).
    let bytes = std::fs::read(&path).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut rgb = st.tensor("rgb").unwrap().data().to_vec();
    rgb[..4].copy_from_slice(&first.to_le_bytes());
    let mask = st.tensor("mask").unwrap();
    let tensors = [
        ("rgb", TensorView::new(Dtype::F32, vec![3, s, s, s], &rgb).unwrap()),
        ("mask", TensorView::new(Dtype::F32, vec![s, s, s], mask.data()).unwrap()),
    ];
    let out = safetensors::serialize(tensors, header.metadata().clone()).unwrap();
    std::fs::write(&path, out).unwrap();
}

#[test]
fn reference_features_are_checked_before_the_first_step() {
    let dir = tempfile::tempdir().unwrap();
    let refs = dir.path().join("refs");
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    write_reference(&refs, 1, ds.radius(1).unwrap(), f32::NAN);
    let err = support::error_of(ReferenceFeature::load(&reference_path(&refs, 1)).unwrap_err(), "malformed");
    assert!(err.contains("obj_000001.safetensors") && err.contains("rgb[0][0][0][0] is NaN"), "{err}");
    let mut config = support::tiny_train_config();
    config.model.projector = Projector::Fused;
    config.data.reference_dir = refs.clone();
    let run = RunDir::create(&dir.path().join("run"), &config).unwrap();
    let err = train(&config, &run, false, &TrainOptions::default()).unwrap_err();
    let text = problems(&err, 2).join("\n");
    assert!(text.contains("obj_000001.safetensors") && text.contains("NaN"), "{text}");
    assert!(text.contains("obj_000002.safetensors") && text.contains("dprost carve"), "{text}");
    assert!(run.checkpoints().load(Slot::Last).unwrap().is_none());
    // With finite features the same run starts.
    write_reference(&refs, 1, ds.radius(1).unwrap(), 0.25);
    write_reference(&refs, 2, ds.radius(2).unwrap(), 0.25);
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    assert_eq!(train(&config, &run, false, &opts).unwrap().steps, 1);
}

#[test]
fn carve_checks_every_object_before_carving_any() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    // Image 8 holds the duck's first reference view (its largest visible silhouette).
    std::fs::remove_file(root.join("train/000001/mask/000008_000000.png")).unwrap();
    let out = dir.path().join("refs");
    let ran = support::dprost_in(
        None,
        &[
            "carve".as_ref(),
            "--dataset".as_ref(),
            root.as_os_str(),
            "--all".as_ref(),
            "--n-ref".as_ref(),
            "4".as_ref(),
            "--size".as_ref(),
            "16".as_ref(),
            "--crop-size".as_ref(),
            "32".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ],
    );
    assert_eq!(ran.code, Some(3), "a missing file: exit code 3\n{}", ran.stderr);
    assert!(
        ran.stderr.contains("mask/000008_000000.png") && ran.stderr.contains("missing"),
        "{}",
        ran.stderr
    );
    assert!(!reference_path(&out, 2).exists(), "object 2 is not carved either");
}

#[test]
fn eval_checks_every_test_image_before_refining() {
    use dprost::inference::oracle::{OracleConfig, OracleRefiner};
    use dprost::workflow::eval_run::evaluate_refiner;
    let (dir, root) = support::copy_fixture("bop_tiny");
    let scene = root.join("test/000002");
    std::fs::remove_file(scene.join("rgb/000001.png")).unwrap();
    image::RgbImage::new(64, 48).save(scene.join("rgb/000003.png")).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let cfg = OracleConfig { crop_size: 16, ..OracleConfig::default() };
    let refiner = OracleRefiner::new(&ds, &ds.split("test").unwrap(), &[1, 2], cfg).unwrap();
    let out = dir.path().join("eval");
    let err = evaluate_refiner(&refiner, &ds, &support::eval_run_config(0), &out).unwrap_err();
    let text = problems(&err, 2).join("\n");
    assert!(text.contains("rgb/000001.png") && text.contains("missing"), "{text}");
    assert!(text.contains("rgb/000003.png") && text.contains("64×48"), "{text}");
    assert!(!out.exists(), "nothing is written before the pre-flight passes");
}

#[test]
fn jpeg_headers_are_read_without_decoding_and_cut_files_are_found() {
    use dprost::bop::check::header_size;
    let dir = tempfile::tempdir().unwrap();
    let image = image::RgbImage::from_fn(37, 23, |x, y| image::Rgb([x as u8 * 6, y as u8 * 9, 99]));
    let mut jpeg = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg).unwrap();
    // An APP1 segment of 5,000 bytes before the frame header, as cameras write EXIF.
    let mut with_app = jpeg[..2].to_vec();
    with_app.extend([0xFF, 0xE1, 0x13, 0x8A]);
    with_app.extend(vec![7u8; 5000]);
    with_app.extend(&jpeg[2..]);
    let path = dir.path().join("a.jpg");
    std::fs::write(&path, &with_app).unwrap();
    assert_eq!(header_size(&path).unwrap(), (37, 23));
    assert_eq!(image::image_dimensions(&path).unwrap(), (37, 23), "the image crate agrees");
    std::fs::write(&path, &with_app[..with_app.len() - 40]).unwrap();
    let err = support::error_of(header_size(&path).unwrap_err(), "malformed");
    assert!(err.contains("a.jpg") && err.contains("cut off"), "{err}");
    std::fs::write(&path, &with_app[..3000]).unwrap();
    let err = support::error_of(header_size(&path).unwrap_err(), "malformed");
    assert!(err.contains("cut off before its frame header"), "{err}");
    std::fs::write(&path, b"GIF89a not a jpeg").unwrap();
    let err = support::error_of(header_size(&path).unwrap_err(), "malformed");
    assert!(err.contains("SOI marker"), "{err}");
}

/// Makes bop_tiny's training split T-LESS-like: every image (and mask) cropped to `side`×`side` at (120, 40),
/// `cam_K` shifted with it, and the root `camera.json` replaced by a 720×540 `camera_primesense.json`.
fn tless_like_training(root: &Path, side: u32) {
    let scene = root.join("train/000001");
    for folder in ["rgb", "mask", "mask_visib"] {
        for entry in std::fs::read_dir(scene.join(folder)).unwrap() {
            let path = entry.unwrap().path();
            let img = image::open(&path).unwrap();
            img.crop_imm(120, 40, side, side).save(&path).unwrap();
        }
    }
    let path = scene.join("scene_camera.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for entry in json.as_object_mut().unwrap().values_mut() {
        let k = entry["cam_K"].as_array_mut().unwrap();
        k[2] = serde_json::json!(k[2].as_f64().unwrap() - 120.0);
        k[5] = serde_json::json!(k[5].as_f64().unwrap() - 40.0);
    }
    std::fs::write(&path, json.to_string()).unwrap();
    let path = scene.join("scene_gt_info.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for info in json.as_object_mut().unwrap().values_mut().flat_map(|v| v.as_array_mut().unwrap()) {
        for key in ["bbox_obj", "bbox_visib"] {
            let b = info[key].as_array_mut().unwrap();
            b[0] = serde_json::json!(b[0].as_f64().unwrap() - 120.0);
            b[1] = serde_json::json!(b[1].as_f64().unwrap() - 40.0);
        }
    }
    std::fs::write(&path, json.to_string()).unwrap();
    let mut camera: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("camera.json")).unwrap()).unwrap();
    camera["width"] = serde_json::json!(720);
    camera["height"] = serde_json::json!(540);
    std::fs::remove_file(root.join("camera.json")).unwrap();
    std::fs::write(root.join("camera_primesense.json"), camera.to_string()).unwrap();
}

#[test]
fn a_split_whose_images_share_a_size_other_than_the_camera_files_passes_as_t_less_training_does() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    tless_like_training(&root, 400);
    let config = config_on(&root);
    let set = TrainingSet::open(&config.data, 0, 0.0).unwrap();
    check_training_images(&set, &config.data).unwrap();
    let out = root.join("refs");
    let ran = support::dprost(&[
        "carve",
        "--dataset",
        root.to_str().unwrap(),
        "--obj-id",
        "1",
        "--split",
        "train",
        "--out",
        out.to_str().unwrap(),
        "--size",
        "16",
        "--crop-size",
        "32",
    ]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);

    // One image of yet another size mixes the split's sizes: it is refused, naming the camera file.
    let odd = root.join("train/000001/rgb/000007.png");
    image::open(&odd).unwrap().crop_imm(0, 0, 300, 300).save(&odd).unwrap();
    let err = check_training_images(&set, &config.data).unwrap_err();
    let text = err.to_string();
    for part in
        ["rgb/000007.png", "300×300", "camera_primesense.json: 720×540", "own size 400×400 (11 of the 12"]
    {
        assert!(text.contains(part), "{part}: {text}");
    }
}
