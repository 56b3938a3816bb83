//! The BOP'24 6D detection scores of `evaluate` on bop_tiny against the BOP toolkit's own run of
//! `eval_bop24_pose.py` (`bop24_map.json`, made by `scripts/bop24_reference.py`): every object's average
//! precision at every threshold of MSSD, MSPD and MSSD in mm, the mAPs, and which estimates count; the
//! images the task takes without `test_targets_bop24.json` or given another list; the AP curves of
//! `detection.png`; and MSPD's scaling to 640 px wide images, in the BOP19 scores too.

use crate::support;

use dprost::bop::Dataset;
use dprost::evaluation::{
    detection_curves, evaluate, mean_detection_curves, read_results_csv, render_curves, Bop24Report,
    DetectionAxis, EvalOptions, ImageSelection, PanelAxis, Report, TargetSelection, DETECTION_PNG,
};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn reference() -> Value {
    let text = std::fs::read_to_string(support::fixture("bop_tiny").join("bop24_map.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A copy of bop_tiny with the reference's visibility patch: one GT instance under 10 % visible.
fn patched(reference: &Value) -> (tempfile::TempDir, PathBuf) {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let patch = &reference["visib_patch"];
    let scene = root.join("test").join(format!("{:06}", patch["scene_id"].as_u64().unwrap()));
    let path = scene.join("scene_gt_info.json");
    let mut info: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let entry =
        &mut info[patch["im_id"].as_u64().unwrap().to_string()][patch["gt_id"].as_u64().unwrap() as usize];
    entry["visib_fract"] = patch["visib_fract"].clone();
    std::fs::write(&path, serde_json::to_string(&info).unwrap()).unwrap();
    (dir, root)
}

fn scored(root: &Path, file: &str) -> Report {
    scored_with(root, file, EvalOptions::default())
}

fn scored_with(root: &Path, file: &str, opts: EvalOptions) -> Report {
    let ds = Dataset::open(root).unwrap();
    let est = read_results_csv(&support::fixture("bop_tiny").join("estimates").join(file)).unwrap();
    evaluate(&ds, "test", &est, &EvalOptions { skip_vsd: true, ..opts }).unwrap()
}

fn detection(root: &Path, file: &str) -> (Bop24Report, Option<f64>) {
    let report = scored(root, file);
    (report.bop24.unwrap(), report.time_per_image_s)
}

/// Makes the test images of the dataset at `root` twice as large (RGB 1280 × 960, every intrinsic doubled):
/// each projected point lands at twice its pixel coordinates, exactly.
fn double_the_resolution(root: &Path) {
    let scene = root.join("test").join("000002");
    for entry in std::fs::read_dir(scene.join("rgb")).unwrap() {
        let path = entry.unwrap().path();
        let img = image::open(&path).unwrap();
        img.resize_exact(2 * img.width(), 2 * img.height(), image::imageops::FilterType::Nearest)
            .save(&path)
            .unwrap();
    }
    let path = scene.join("scene_camera.json");
    let mut cameras: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for camera in cameras.as_object_mut().unwrap().values_mut() {
        for i in [0, 2, 4, 5] {
            camera["cam_K"][i] = (2.0 * camera["cam_K"][i].as_f64().unwrap()).into();
        }
    }
    std::fs::write(&path, serde_json::to_string(&cameras).unwrap()).unwrap();
}

/// The reference's own recomputation of the mAP of `est_detection.csv` under the variant `name` (its errors
/// agree with the toolkit's to 1e-12).
fn what_if_map(reference: &Value, name: &str) -> f64 {
    reference["detection_estimates"]["what_if"][name]["bop24_mAP"].as_f64().unwrap()
}

fn close(ours: f64, theirs: f64, what: &str) {
    assert!((ours - theirs).abs() <= 1e-9, "{what}: dprost {ours}, BOP toolkit {theirs}");
}

#[test]
fn average_precisions_match_the_bop_toolkit() {
    let reference = reference();
    let (_dir, root) = patched(&reference);
    for file in ["est_detection.csv", "est_detection_ties.csv", "est_ar_mixed.csv", "est_4deg_8mm.csv"] {
        let theirs = &reference["results"][file];
        let (ours, time) = detection(&root, file);
        assert_eq!(ours.image_count, 3, "{file}");
        assert_eq!(ours.estimates as u64, theirs["estimates_evaluated"].as_u64().unwrap(), "{file}");
        let fin = &theirs["final_scores"];
        for (name, value) in [
            ("bop24_mAP", ours.mean.map),
            ("bop24_mAP_mssd", ours.mean.map_mssd),
            ("bop24_mAP_mspd", ours.mean.map_mspd),
            ("bop24_mAP_mssd_mm", ours.mean.map_mssd_mm),
        ] {
            close(value / 100.0, fin[name].as_f64().unwrap(), &format!("{file} {name}"));
        }
        close(time.unwrap(), fin["bop24_average_time_per_image"].as_f64().unwrap(), &format!("{file} time"));
        let counts = theirs["num_targets_per_object"].as_object().unwrap();
        assert_eq!(ours.objects.len(), counts.len(), "{file}");
        for (id, n) in counts {
            let obj = &ours.objects[&id.parse::<u32>().unwrap()];
            assert_eq!(obj.instances as u64, n.as_u64().unwrap(), "{file} object {id}");
            for (kind, curve) in
                [("mssd", &obj.ap.mssd), ("mspd", &obj.ap.mspd), ("mssd_mm", &obj.ap.mssd_mm)]
            {
                let aps = theirs["ap"][kind]["per_object"][id].as_array().unwrap();
                assert_eq!(curve.len(), aps.len());
                for (i, (o, t)) in curve.iter().zip(aps).enumerate() {
                    close(
                        o / 100.0,
                        t.as_f64().unwrap(),
                        &format!("{file} object {id} {kind} threshold #{i}"),
                    );
                }
            }
        }
    }
}

#[test]
fn the_detection_curves_are_each_objects_precisions_and_their_mean_the_maps() {
    let reference = reference();
    let (_dir, root) = patched(&reference);
    let theirs = &reference["results"]["est_detection.csv"];
    let report = scored(&root, "est_detection.csv");
    let panels = detection_curves(&report);
    assert_eq!(
        panels.iter().map(|p| p.axis).collect::<Vec<_>>(),
        DetectionAxis::ALL.map(PanelAxis::Precision)
    );
    let stages = mean_detection_curves(&[("stage 2".to_string(), &report)]);
    for ((panel, kind), (axis, map)) in panels.iter().zip(["mssd", "mspd", "mssd_mm"]).zip([
        (DetectionAxis::Mssd, "bop24_mAP_mssd"),
        (DetectionAxis::Mspd, "bop24_mAP_mspd"),
        (DetectionAxis::MssdMm, "bop24_mAP_mssd_mm"),
    ]) {
        let labels: Vec<&str> = panel.curves.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["obj 1", "obj 2*", "mean"]);
        for (curve, id) in panel.curves.iter().zip(["1", "2"]) {
            let aps = theirs["ap"][kind]["per_object"][id].as_array().unwrap();
            assert_eq!(curve.points.len(), 10);
            for ((x, y), (t, ap)) in curve.points.iter().zip(axis.thresholds().iter().zip(aps)) {
                assert_eq!(x, t);
                close(y / 100.0, ap.as_f64().unwrap(), &format!("{kind} object {id} at {t}"));
            }
        }
        let mean = &panel.curves[2];
        assert!(mean.emphasis);
        let area = mean.points.iter().map(|p| p.1).sum::<f64>() / 10.0;
        close(area / 100.0, theirs["final_scores"][map].as_f64().unwrap(), &format!("{kind} mean"));
        let stage = &stages.iter().find(|p| p.axis == PanelAxis::Precision(axis)).unwrap().curves;
        assert_eq!((stage.len(), stage[0].label.as_str(), stage[0].emphasis), (1, "stage 2", false));
        assert_eq!(stage[0].points, mean.points);
    }
    let img = render_curves("AP", &panels, 900, 400).expect("render");
    let count = |rgb: [u8; 3]| img.pixels().filter(|p| p.0 == rgb).count();
    assert!(count([31, 119, 180]) > 200 && count([214, 39, 40]) > 200, "both objects' curves drawn");
    let out = tempfile::tempdir().unwrap();
    report.write(out.path()).unwrap();
    let png = image::open(out.path().join(DETECTION_PNG)).expect("detection.png decodes");
    assert_eq!(png.width(), 1300);
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(md.contains("](detection.png)"), "{md}");
}

#[test]
fn the_estimates_that_count_are_an_images_best_hundred_of_its_objects() {
    let reference = reference();
    let (_dir, root) = patched(&reference);
    let (ours, _) = detection(&root, "est_detection.csv");
    let skipped = &reference["results"]["est_detection.csv"]["rows_not_evaluated"];
    let count = |key: &str| skipped[key].as_array().unwrap().len();
    assert_eq!((ours.beyond_limit, count("not_in_top_100_of_its_image")), (5, 5));
    assert_eq!((ours.other_images, count("image_not_a_target")), (4, 4));
    assert_eq!(ours.absent_objects, 0);
    // Object 2's instance in image 1 is hidden (visible 5 %): it is not to be found.
    assert_eq!(ours.objects[&2].hidden, 1);
    assert_eq!(ours.objects[&1].hidden, 0);
}

#[test]
fn without_the_bop24_target_list_the_task_takes_the_images_of_the_evaluated_targets() {
    let reference = reference();
    let (_dir, root) = patched(&reference);
    std::fs::remove_file(root.join("test_targets_bop24.json")).unwrap();
    let (ours, _) = detection(&root, "est_detection.csv");
    assert_eq!(ours.image_count, 4);
    assert!(ours.images.contains("evaluated targets"), "{}", ours.images);
    close(ours.mean.map / 100.0, what_if_map(&reference, "image_3_included"), "image 3 included");
    let (plain, _) = detection(&support::fixture("bop_tiny"), "est_detection.csv");
    assert_eq!(plain.objects[&2].hidden, 0);
    close(plain.mean.map / 100.0, what_if_map(&reference, "no_visib_patch"), "no visibility patch");
}

#[test]
fn the_task_takes_the_image_list_it_is_given_or_the_targets_images() {
    let reference = reference();
    let (dir, root) = patched(&reference);
    let list = dir.path().join("my_images.json");
    std::fs::rename(root.join("test_targets_bop24.json"), &list).unwrap();
    // The toolkit's list, given from elsewhere, with every GT instance as the targets: the toolkit's scores.
    let given = EvalOptions {
        targets: TargetSelection::All,
        detection_images: ImageSelection::File(list.clone()),
        ..EvalOptions::default()
    };
    let ours = scored_with(&root, "est_detection.csv", given).bop24.unwrap();
    assert_eq!(ours.image_count, 3);
    assert!(ours.images.contains("my_images.json"), "{}", ours.images);
    let fin = &reference["results"]["est_detection.csv"]["final_scores"];
    close(ours.mean.map / 100.0, fin["bop24_mAP"].as_f64().unwrap(), "the list given");
    // With the list back in its place, `Targets` takes the four images of the bop19 targets instead.
    std::fs::rename(&list, root.join("test_targets_bop24.json")).unwrap();
    let targets = EvalOptions { detection_images: ImageSelection::Targets, ..EvalOptions::default() };
    let ours = scored_with(&root, "est_detection.csv", targets).bop24.unwrap();
    assert_eq!(ours.image_count, 4);
    close(ours.mean.map / 100.0, what_if_map(&reference, "image_3_included"), "the targets' images");
}

#[test]
fn a_missing_image_list_is_an_error_naming_it_with_exit_code_3() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = support::fixture("bop_tiny");
    let est = tiny.join("estimates").join("est_detection.csv");
    let missing = dir.path().join("no_such_list.json");
    let out = dir.path().join("out");
    let ran = support::dprost(&[
        "eval",
        "--dataset",
        tiny.to_str().unwrap(),
        "--estimates",
        est.to_str().unwrap(),
        "--detection-images",
        missing.to_str().unwrap(),
        "--skip-vsd",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    assert!(ran.stderr.contains("no_such_list.json"), "{}", ran.stderr);
    assert!(!out.join("report.json").exists());
}

#[test]
fn a_bop24_target_naming_an_image_the_split_lacks_is_an_error_naming_it() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    std::fs::write(
        root.join("test_targets_bop24.json"),
        r#"[{"im_id": 0, "scene_id": 2}, {"im_id": 9, "scene_id": 2}]"#,
    )
    .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let est = read_results_csv(&root.join("estimates").join("est_detection.csv")).unwrap();
    let err = evaluate(&ds, "test", &est, &EvalOptions::default()).unwrap_err();
    let text = support::error_of(err, "data");
    assert!(text.contains("test_targets_bop24.json") && text.contains("image 9"), "{text}");
}

#[test]
fn mspd_is_scored_at_640_pixels_wide() {
    // At twice the resolution MSPD doubles; the thresholds, given for 640 px wide images, take it back
    // (× 640 / 1280), so the BOP19 and BOP'24 MSPD scores stay the same to the bit.
    let reference = reference();
    let (_dir, root) = patched(&reference);
    let (_wide_dir, wide) = patched(&reference);
    double_the_resolution(&wide);
    for file in ["est_detection.csv", "est_ar_mixed.csv"] {
        let (at_640, at_1280) = (scored(&root, file), scored(&wide, file));
        let mut compared = 0;
        for (a, b) in at_640.instances.iter().zip(&at_1280.instances) {
            if let (Some(a), Some(b)) = (&a.bop19, &b.bop19) {
                assert!((b.mspd - 2.0 * a.mspd).abs() <= 1e-9 * a.mspd, "{file}: {} vs {}", b.mspd, a.mspd);
                compared += 1;
            }
        }
        assert!(compared > 0, "{file}");
        let mspd = at_640.pooled.bop19.ar_mspd;
        assert!(mspd > 0.0 && mspd < 100.0, "{file}: AR_MSPD {mspd} tells nothing");
        assert_eq!(at_1280.pooled.bop19.ar_mspd, mspd, "{file}");
        let (a, b) = (at_640.bop24.unwrap(), at_1280.bop24.unwrap());
        assert!(a.mean.map_mspd > 0.0 && a.mean.map_mspd < 100.0, "{file}");
        assert_eq!(b.mean.map_mspd, a.mean.map_mspd, "{file}");
        assert_eq!(b.mean.map_mssd, a.mean.map_mssd, "{file}");
    }
}

#[test]
fn a_bop24_image_list_given_as_targets_is_refused_saying_what_it_is() {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    let est = read_results_csv(&root.join("estimates").join("est_detection.csv")).unwrap();
    let opts = EvalOptions {
        targets: TargetSelection::File(root.join("test_targets_bop24.json")),
        ..EvalOptions::default()
    };
    let text = support::error_of(evaluate(&ds, "test", &est, &opts).unwrap_err(), "config");
    assert!(text.contains("--targets") && text.contains("lists images"), "{text}");
}

#[test]
fn without_scene_gt_info_every_instance_counts_as_visible_and_a_warning_says_so_once_per_scene() {
    let reference = reference();
    let (dir, root) = patched(&reference);
    let hidden = |report: &Bop24Report| report.objects.values().map(|o| o.hidden).sum::<usize>();
    assert_eq!(hidden(&detection(&root, "est_detection.csv").0), 1, "the patched instance is hidden");
    let info = root.join("test").join("000002").join("scene_gt_info.json");
    std::fs::remove_file(&info).unwrap();
    assert_eq!(hidden(&detection(&root, "est_detection.csv").0), 0, "no instance is hidden without the file");
    // The CLI warns once for the scene, naming the file and what is assumed, though two files are scored.
    let est = support::fixture("bop_tiny").join("estimates").join("est_detection.csv");
    let out = dir.path().join("out");
    let (a, b) = (format!("a={}", est.display()), format!("b={}", est.display()));
    let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", &a, &b, "--skip-vsd", "--out"];
    let ran = support::dprost(&[&args[..], &[out.to_str().unwrap()]].concat());
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let warning =
        format!("{}: missing: every GT instance of scene 2 counts as fully visible", info.display());
    assert_eq!(ran.stderr.matches(&warning).count(), 1, "{}", ran.stderr);
    assert!(ran.stderr.contains("BOP'24 6D detection scores hide none"), "{}", ran.stderr);
    // Each method's report says so too, every time: report.md in words, report.json by the file.
    for method in ["a", "b"] {
        let md = std::fs::read_to_string(out.join(method).join("report.md")).unwrap();
        let said = format!(
            "- missing: `{}`: every GT instance of its scene counts as fully visible",
            info.display()
        );
        assert!(md.contains(&said) && md.contains("scores hide none"), "{md}");
        let json: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(method).join("report.json")).unwrap())
                .unwrap();
        assert_eq!(json["missing_gt_info"], serde_json::json!([info]), "{method}");
    }
    // With the file, nothing is assumed and nothing said.
    let full = scored(&support::fixture("bop_tiny"), "est_detection.csv");
    assert!(full.missing_gt_info.is_empty());
    assert!(!full.to_markdown().contains("- missing:"), "{}", full.to_markdown());
}

#[test]
fn the_tables_mean_row_shows_the_mean_and_a_total_row_the_objects_counts() {
    let report = scored(&support::fixture("bop_tiny"), "est_detection.csv");
    let d = report.bop24.as_ref().unwrap();
    let table = report.bop24_table().unwrap();
    let mean = format!("| **mean** |  |  |  | {:.1} |", d.mean.map);
    assert!(table.contains(&mean), "the mean row holds no counts:\n{table}");
    let sum = |f: fn(&dprost::evaluation::Bop24Object) -> usize| d.objects.values().map(f).sum::<usize>();
    let total = format!(
        "| total | {} | {} | {} |  |  |  |  |",
        sum(|o| o.instances),
        sum(|o| o.hidden),
        sum(|o| o.estimates)
    );
    assert!(table.contains(&total), "the counts' totals are labelled so:\n{table}");
    assert!(report.to_markdown().contains(&table));
}
