//! Bad input as a new user would give it: each case is a clear error naming the file, line or field.

use crate::support;

use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions, TargetSelection};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A private copy of bop_tiny (without the large train split) that a test may break.
fn tiny_copy() -> (tempfile::TempDir, PathBuf) {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap();
            if path.is_dir() {
                if name != "train" {
                    copy(&path, &to.join(name));
                }
            } else {
                std::fs::copy(&path, to.join(name)).unwrap();
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("bop_tiny");
    copy(&support::fixture("bop_tiny"), &root);
    (dir, root)
}

fn estimates(root: &Path) -> Vec<dprost::evaluation::Estimate> {
    read_results_csv(&root.join("estimates").join("est_4deg_8mm.csv")).unwrap()
}

#[test]
fn dataset_that_does_not_exist() {
    let err = support::error_of(Dataset::open(Path::new("/no/such/dataset")).unwrap_err(), "io");
    assert!(err.contains("/no/such/dataset") && err.contains("does not exist"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let err = support::error_of(Dataset::open(dir.path()).unwrap_err(), "io");
    assert!(err.contains("models_info.json"), "{err}");
}

#[test]
fn missing_split_and_missing_scene_gt() {
    let (_dir, root) = tiny_copy();
    let ds = Dataset::open(&root).unwrap();
    let err = support::error_of(ds.split("val").unwrap_err(), "data");
    assert!(err.contains("split 'val' does not exist") && err.contains("test"), "{err}");
    std::fs::remove_file(root.join("test/000002/scene_gt.json")).unwrap();
    let err = support::error_of(ds.split("test").unwrap().scene(2).unwrap_err(), "io");
    assert!(err.contains("000002/scene_gt.json") && err.contains("missing"), "{err}");
    let err = support::error_of(
        evaluate(&ds, "test", &estimates(&root), &EvalOptions::default()).unwrap_err(),
        "io",
    );
    assert!(err.contains("scene_gt.json"), "{err}");
}

#[test]
fn ground_truth_that_is_no_pose_in_front_of_the_camera_names_the_image_and_instance() {
    let (_dir, root) = tiny_copy();
    let path = root.join("test/000002/scene_gt.json");
    let mut gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let im = gt.as_object().unwrap().keys().next().unwrap().clone();
    let r = &mut gt[&im][0]["cam_R_m2c"];
    let scaled: Vec<f64> = r.as_array().unwrap().iter().map(|v| 2.0 * v.as_f64().unwrap()).collect();
    *r = serde_json::json!(scaled);
    std::fs::write(&path, serde_json::to_string(&gt).unwrap()).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let err = support::error_of(ds.split("test").unwrap().scene(2).unwrap_err(), "malformed");
    let named = format!("image {im}, instance 0 (object ");
    assert!(err.contains("000002/scene_gt.json") && err.contains(&named), "{err}");
    assert!(err.contains("cam_R_m2c: not a rotation matrix") && err.contains("det = 8.0000"), "{err}");
    gt[&im][0]["cam_R_m2c"] = serde_json::json!([1, 0, 0, 0, 1, 0, 0, 0, 1]);
    gt[&im][0]["cam_t_m2c"] = serde_json::json!([0, 0, -500]);
    std::fs::write(&path, serde_json::to_string(&gt).unwrap()).unwrap();
    let err = support::error_of(ds.split("test").unwrap().scene(2).unwrap_err(), "malformed");
    assert!(err.contains(&named) && err.contains("z = -500 mm") && err.contains("not in front"), "{err}");
    gt[&im][0]["cam_t_m2c"] = serde_json::json!([0, 0, 500]);
    std::fs::write(&path, serde_json::to_string(&gt).unwrap()).unwrap();
    let info_path = root.join("test/000002/scene_gt_info.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    info[&im][0]["visib_fract"] = serde_json::json!(1.5);
    std::fs::write(&info_path, serde_json::to_string(&info).unwrap()).unwrap();
    let err = support::error_of(ds.split("test").unwrap().scene(2).unwrap_err(), "malformed");
    assert!(err.contains("scene_gt_info.json") && err.contains("visib_fract: 1.5 is not in [0, 1]"), "{err}");
}

#[test]
fn scene_files_that_contradict_scene_gt_are_data_errors_naming_the_file_and_image() {
    type Change = dyn Fn(&mut serde_json::Value);
    let (dir, root) = tiny_copy();
    let scene = root.join("test/000002");
    let edit = |file: &str, change: &Change| {
        let path = scene.join(file);
        let saved = std::fs::read_to_string(&path).unwrap();
        let mut json: serde_json::Value = serde_json::from_str(&saved).unwrap();
        change(&mut json);
        std::fs::write(&path, json.to_string()).unwrap();
        saved
    };
    let opened = || Dataset::open(&root).unwrap().split("test").unwrap().scene(2).map(drop);
    let cases: [(&str, &Change, &str); 3] = [
        (
            "scene_gt_info.json",
            &|j| drop(j["1"].as_array_mut().unwrap().pop()),
            "scene_gt_info.json: image 1: 1 entries, but scene_gt.json lists 2 instances",
        ),
        (
            "scene_gt_info.json",
            &|j| drop(j.as_object_mut().unwrap().remove("2")),
            "scene_gt_info.json: image 2: 0 entries, but scene_gt.json lists 2 instances",
        ),
        (
            "scene_camera.json",
            &|j| drop(j.as_object_mut().unwrap().remove("3")),
            "scene_camera.json: image 3: no entry, but scene_gt.json has the image",
        ),
    ];
    let estimates = root.join("estimates/est_4deg_8mm.csv");
    let out = dir.path().join("eval");
    for (file, change, expected) in cases {
        let saved = edit(file, change);
        let err = support::error_of(opened().unwrap_err(), "data");
        assert!(err.contains(expected), "{err}");
        let (root_s, est_s, out_s) =
            (root.to_str().unwrap(), estimates.to_str().unwrap(), out.to_str().unwrap());
        let ran = support::dprost(&[
            "eval",
            "--dataset",
            root_s,
            "--estimates",
            est_s,
            "--skip-vsd",
            "--out",
            out_s,
        ]);
        assert_eq!(ran.code, Some(5), "{}", ran.stderr);
        assert!(ran.stderr.contains(expected), "{}", ran.stderr);
        std::fs::write(scene.join(file), saved).unwrap();
    }
    opened().unwrap();
}

#[test]
fn malformed_json_names_file_and_line() {
    let (_dir, root) = tiny_copy();
    let path = root.join("test/000002/scene_gt_info.json");
    let text = std::fs::read_to_string(&path).unwrap();
    // Break line 3: drop the colon after its key.
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[2] = lines[2].replacen("\":", "\"", 1);
    std::fs::write(&path, lines.join("\n")).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let err = support::error_of(ds.split("test").unwrap().scene(2).unwrap_err(), "malformed");
    assert!(err.contains("scene_gt_info.json") && err.contains("line 3"), "{err}");
    // A schema error (a string where a number belongs) also names the line.
    let info = root.join("models/models_info.json");
    std::fs::write(&info, "{\n  \"1\": {\"diameter\": \"big\"}\n}").unwrap();
    let err = support::error_of(Dataset::open(&root).unwrap_err(), "malformed");
    assert!(err.contains("models_info.json") && err.contains("line 2"), "{err}");
}

#[test]
fn symmetries_that_are_not_rigid_name_the_object_and_the_entry() {
    let (_dir, root) = tiny_copy();
    let path = root.join("models/models_info.json");
    let good: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let cases = [
        ("symmetries_discrete", serde_json::json!([[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]])),
        ("symmetries_discrete", serde_json::json!([[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]])),
        ("symmetries_continuous", serde_json::json!([{"axis": [0, 0, 0], "offset": [0, 0, 0]}])),
    ];
    for (key, value) in cases {
        let mut info = good.clone();
        info["1"][key] = value;
        std::fs::write(&path, serde_json::to_string(&info).unwrap()).unwrap();
        let err = support::error_of(Dataset::open(&root).unwrap_err(), "malformed");
        assert!(err.contains("models_info.json") && err.contains(&format!("object 1: {key}[0]")), "{err}");
    }
}

#[test]
fn malformed_csv_lines_name_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let good =
        std::fs::read_to_string(support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv")).unwrap();
    let line2 = good.lines().nth(1).unwrap().to_string();
    let cases = [
        ("2,0,1,0.5,1 0 0 0 1 0 0 0 1,1 2,0.1", "field t: 2 numbers, expected 3"),
        ("2,0,1,0.5,1 0 0 0 1 0 0 0 x,1 2 3,0.1", "field R"),
        ("2,0,1,0.5,2 0 0 0 1 0 0 0 1,1 2 3,0.1", "not a rotation matrix"),
        ("2,zero,1,0.5,1 0 0 0 1 0 0 0 1,1 2 3,0.1", "field im_id"),
        ("2,0,1,0.5,1 0 0 0 1 0 0 0 1,1 2 3", "6 comma-separated fields, expected 7"),
        ("2,0,1,nan,1 0 0 0 1 0 0 0 1,1 2 3,0.1", "field score"),
    ];
    for (bad, expected) in cases {
        let path = dir.path().join("bad.csv");
        std::fs::write(&path, format!("scene_id,im_id,obj_id,score,R,t,time\n{line2}\n{bad}\n")).unwrap();
        let err = support::error_of(read_results_csv(&path).unwrap_err(), "malformed");
        assert!(err.contains("bad.csv, line 3") && err.contains(expected), "{bad}: {err}");
    }
    let path = dir.path().join("latin1.csv");
    std::fs::write(
        &path,
        [format!("scene_id,im_id,obj_id,score,R,t,time\n{line2}\n").as_bytes(), b"2,\xe9"].concat(),
    )
    .unwrap();
    let err = support::error_of(read_results_csv(&path).unwrap_err(), "malformed");
    assert!(err.contains("latin1.csv, line 3") && err.contains("not UTF-8"), "{err}");
}

#[test]
fn ply_with_unknown_property_type_fails_the_evaluation() {
    let (_dir, root) = tiny_copy();
    std::fs::write(
        root.join("models/obj_000002.ply"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty half z\nend_header\n0 0 0\n",
    )
    .unwrap();
    let ds = Dataset::open(&root).unwrap();
    assert!(ds.model(1, ModelSet::Models).is_ok());
    let err = support::error_of(
        evaluate(&ds, "test", &estimates(&root), &EvalOptions::default()).unwrap_err(),
        "malformed",
    );
    assert!(err.contains("obj_000002.ply") && err.contains("line 6") && err.contains("'half'"), "{err}");
}

#[test]
fn object_absent_from_models_info() {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    // An estimate of an object the dataset lacks is left unscored, as the BOP toolkit does
    // (bop_formats::estimates_of_objects_the_dataset_lacks_are_counted_not_scored).
    let mut est = estimates(&root);
    est[0].obj_id = 99;
    let report = evaluate(&ds, "test", &est, &EvalOptions::default()).unwrap();
    assert_eq!(report.unmatched.no_target, 1);
    let only = EvalOptions { objects: Some(vec![1, 42]), ..EvalOptions::default() };
    let err = support::error_of(evaluate(&ds, "test", &estimates(&root), &only).unwrap_err(), "config");
    assert!(err.contains("--objects") && err.contains("object 42"), "{err}");
    let sym = EvalOptions { symmetric: Some(vec![10, 11]), ..EvalOptions::default() };
    let err = support::error_of(evaluate(&ds, "test", &estimates(&root), &sym).unwrap_err(), "config");
    assert!(err.contains("--symmetric") && err.contains("object 10"), "{err}");
    // A GT instance of an unknown object: remove object 2 from models_info.json.
    let (_dir, copy) = tiny_copy();
    let info = copy.join("models/models_info.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("2");
    std::fs::write(&info, json.to_string()).unwrap();
    let ds = Dataset::open(&copy).unwrap();
    let err = support::error_of(
        evaluate(&ds, "test", &estimates(&root)[..1], &EvalOptions::default()).unwrap_err(),
        "data",
    );
    assert!(err.contains("object 2") && err.contains("models_info.json"), "{err}");
}

#[test]
fn a_mask_depth_or_rgb_image_whose_size_contradicts_its_image_or_camera_is_a_data_error() {
    use dprost::bop::check::{check_images, ImageCheck};
    let (dir, root) = tiny_copy();
    let scene_dir = root.join("test/000002");
    let rgb = |im: u32| scene_dir.join(format!("rgb/{im:06}.png")).display().to_string();
    // A depth image of another size than its RGB image: eval exits 5, naming both files and sizes.
    let depth = scene_dir.join("depth/000001.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(320, 240).save(&depth).unwrap();
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let out = dir.path().join("eval");
    let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", csv.to_str().unwrap(), "--out"];
    let ran = support::dprost(&[&args[..], &[out.to_str().unwrap()]].concat());
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    let said = format!("{}: size 320×240 differs from the image's 640×480 ({})", depth.display(), rgb(1));
    assert!(ran.stderr.contains(&said) && ran.stderr.contains("--skip-vsd"), "{}", ran.stderr);
    // A mask of another size than its RGB image, read or checked.
    let mask = scene_dir.join("mask_visib/000001_000000.png");
    image::GrayImage::new(320, 240).save(&mask).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let split = ds.split("test").unwrap();
    let scene = split.scene(2).unwrap();
    let err = support::error_of(scene.mask(1, 0, true).unwrap_err(), "data");
    let said = format!("{}: size 320×240 differs from the image's 640×480 ({})", mask.display(), rgb(1));
    assert!(err.contains(&said), "{err}");
    let checked = |im_id: u32| {
        let mut problems =
            check_images(&ds, &split, &[ImageCheck { scene_id: 2, im_id, masks: vec![(0, true)] }]);
        assert_eq!(problems.len(), 1, "{problems:?}");
        support::error_of(problems.remove(0), "data")
    };
    assert!(checked(1).contains(&said), "{}", checked(1));
    assert!(scene.mask(1, 0, false).is_ok());
    let err = support::error_of(scene.mask(1, 5, true).unwrap_err(), "io");
    assert!(err.contains("000001_000005.png") && err.contains("missing"), "{err}");
    // An RGB image of another size than camera.json's and its split's other images' (checked alone, its
    // size is the split's, and its cam_K's principal point is outside it).
    image::RgbImage::new(64, 48).save(scene_dir.join("rgb/000003.png")).unwrap();
    assert!(checked(3).contains("principal point (330.4, 236.2) lies outside the 64×48 image"));
    let images: Vec<ImageCheck> =
        (0..4).map(|im_id| ImageCheck { scene_id: 2, im_id, masks: vec![] }).collect();
    let problems = check_images(&ds, &split, &images);
    assert_eq!(problems.len(), 1, "{problems:?}");
    let said = format!(
        "{}: size 64×48 differs from the split's own size 640×480 (3 of the 4 checked images of 'test') and \
         from every root camera file's width×height (camera.json: 640×480)",
        rgb(3)
    );
    assert!(problems[0].to_string().contains(&said), "{}", problems[0]);
}

#[test]
fn an_image_cut_off_anywhere_is_malformed_not_missing() {
    let (_dir, root) = tiny_copy();
    let mask = root.join("test/000002/mask_visib/000001_000000.png");
    let whole = std::fs::read(&mask).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let split = ds.split("test").unwrap();
    // Cut within the signature, within the header and within the data: each a file that breaks its format
    // (exit 4), where the decoder met the end of the file early (an I/O error of kind UnexpectedEof).
    for cut in [0, 5, 33, whole.len() / 2] {
        std::fs::write(&mask, &whole[..cut]).unwrap();
        let err = split.scene(2).unwrap().mask(1, 0, true).map(drop).expect_err("cut off");
        let said = support::error_of(err, "malformed");
        assert!(said.starts_with(&mask.display().to_string()) && said.contains("cut off"), "{cut}: {said}");
    }
}

#[test]
fn bad_targets() {
    let (_dir, root) = tiny_copy();
    let ds = Dataset::open(&root).unwrap();
    let file = root.join("my_targets.json");
    std::fs::write(&file, r#"[{"im_id": 7, "inst_count": 1, "obj_id": 1, "scene_id": 2}]"#).unwrap();
    let opts = EvalOptions { targets: TargetSelection::File(file), ..EvalOptions::default() };
    let err = support::error_of(evaluate(&ds, "test", &estimates(&root), &opts).unwrap_err(), "data");
    assert!(err.contains("my_targets.json") && err.contains("image 7"), "{err}");
}

fn dprost(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dprost")).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.success(), stderr)
}

#[test]
fn cli_reports_bad_input_with_a_non_zero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let (ok, err) = dprost(&["eval", "--dataset", "/no/such/dataset", "--estimates", "x.csv", "--out", out]);
    assert!(!ok && err.contains("error:") && err.contains("/no/such/dataset"), "{err}");
    let csv = dir.path().join("r.csv");
    std::fs::write(&csv, "scene_id,im_id,obj_id,score,R,t,time\n2,0,1,0.5,1 0 0,1 2 3,0.1\n").unwrap();
    let root = support::fixture("bop_tiny");
    let args =
        ["eval", "--dataset", root.to_str().unwrap(), "--estimates", csv.to_str().unwrap(), "--out", out];
    let (ok, err) = dprost(&args);
    assert!(!ok && err.contains("r.csv, line 2") && err.contains("field R"), "{err}");
    let (ok, err) = dprost(&["eval", "--dataset", root.to_str().unwrap(), "--out", out]);
    assert!(!ok && err.contains("--estimates"), "{err}");
    let (ok, err) = dprost(&[&["--threads", "0"][..], &args].concat());
    assert!(!ok && err.contains("--threads") && !err.contains("r.csv"), "refused before any work: {err}");
    let (ok, err) = dprost(&[
        "eval",
        "--run",
        out,
        "--dataset",
        root.to_str().unwrap(),
        "--out",
        out,
        "--gt-boxes",
        "--every-detection",
    ]);
    assert!(!ok && err.contains("--every-detection") && err.contains("--gt-boxes"), "not ignored: {err}");
}

#[test]
fn cli_warns_when_no_estimate_names_a_target() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let root = support::fixture("bop_tiny");
    let csv = dir.path().join("r.csv");
    let eval = |rows: &str| {
        std::fs::write(&csv, format!("scene_id,im_id,obj_id,score,R,t,time\n{rows}")).unwrap();
        let args = [&root, &csv, &out].map(|p| p.to_str().unwrap().to_string());
        let (ok, err) = dprost(&["eval", "--dataset", &args[0], "--estimates", &args[1], "--out", &args[2]]);
        assert!(ok, "{err}");
        err
    };
    let err = eval("99,0,1,0.5,1 0 0 0 1 0 0 0 1,1 2 3,0.1\n");
    assert!(err.contains("r.csv: none of its 1 estimates names a target of split 'test'"), "{err}");
    let err = eval("");
    assert!(err.contains("r.csv: the file holds no estimates"), "{err}");
    // In a batch job's log (stderr not a terminal) a warning is a log line, in the form every other has.
    let line = err.lines().find(|l| l.contains("holds no estimates")).unwrap_or_default();
    assert!(line.starts_with('[') && line.contains(" s] warning: "), "{line}");
    assert!(!err.contains("WARN"), "{err}");
}

#[test]
fn a_targets_file_with_no_target_or_a_target_of_no_instance_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let eval = |targets: &Path| {
        eval_skip_vsd(&support::fixture("bop_tiny"), &["--targets", targets.to_str().unwrap()], &out)
    };
    // An empty list names nothing to score (exit 5), and nothing is written.
    let empty = dir.path().join("empty.json");
    std::fs::write(&empty, "[]").unwrap();
    let ran = eval(&empty);
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    let said = format!("{}: lists no target, so there is nothing to score", empty.display());
    assert!(ran.stderr.contains(&said) && ran.stderr.contains("--targets all"), "{}", ran.stderr);
    assert!(!out.join("report.json").exists());
    // A target of 0 instances is malformed (exit 4), named as serde names a bad field (its line, the entry's
    // 0-based `[i]`); alone too.
    let zero = dir.path().join("zero.json");
    let entry = |inst_count: u32, im_id: u32| {
        format!(r#"{{"im_id": {im_id}, "inst_count": {inst_count}, "obj_id": 1, "scene_id": 2}}"#)
    };
    for list in [format!("[{},\n{}\n]", entry(1, 0), entry(0, 1)), format!("[{}]", entry(0, 1))] {
        std::fs::write(&zero, &list).unwrap();
        let ran = eval(&zero);
        assert_eq!(ran.code, Some(4), "{}", ran.stderr);
        let (line, place) = if list.contains("\"inst_count\": 1") { (2, 1) } else { (1, 0) };
        let said = format!(
            "{}, line {line}: bad JSON content: field `[{place}].inst_count`: invalid value: integer `0`, \
             expected at least 1 (a target asks for at least 1 instance)",
            zero.display()
        );
        assert!(ran.stderr.contains(&said), "{}", ran.stderr);
    }
    // A count serde refuses names the entry the same way.
    std::fs::write(
        &zero,
        format!("[{},\n{}\n]", entry(1, 0), r#"{"im_id": 1, "inst_count": -1, "obj_id": 1, "scene_id": 2}"#),
    )
    .unwrap();
    let ran = eval(&zero);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    assert!(ran.stderr.contains("line 2: bad JSON content: field `[1].inst_count`"), "{}", ran.stderr);
}

#[test]
fn a_bop24_mean_over_no_object_is_not_negative_zero() {
    // Every instance under 10 % visible: the 6D detection task has nothing to find, so no object is scored.
    let (dir, root) = tiny_copy();
    let info = root.join("test/000002/scene_gt_info.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    for inst in json.as_object_mut().unwrap().values_mut().flat_map(|v| v.as_array_mut().unwrap()) {
        inst["visib_fract"] = serde_json::json!(0.05);
    }
    std::fs::write(&info, json.to_string()).unwrap();
    let out = dir.path().join("eval");
    let ran = eval_skip_vsd(&root, &[], &out);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["bop24"]["objects"], serde_json::json!({}), "{report}");
    for file in ["report.md", "report.json"] {
        let text = std::fs::read_to_string(out.join(file)).unwrap();
        assert!(!text.contains("-0.0"), "{file}: {text}");
    }
}

/// `dprost eval --skip-vsd` of the dataset's `est_4deg_8mm.csv` on the dataset `root` into `out`, with the
/// flags `extra`.
fn eval_skip_vsd(root: &Path, extra: &[&str], out: &Path) -> support::Ran {
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let (root, csv, out) = (root.to_str().unwrap(), csv.to_str().unwrap(), out.to_str().unwrap());
    let args = ["eval", "--dataset", root, "--estimates", csv, "--skip-vsd", "--out", out];
    support::dprost(&[&args[..], extra].concat())
}
