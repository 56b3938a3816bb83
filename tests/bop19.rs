//! The BOP19 scores of `evaluate` on bop_tiny against the BOP toolkit's own run of `eval_bop19_pose.py`
//! (`bop19_ar.json`, made by `scripts/bop_ar_reference.py`): every estimate's MSSD, MSPD and VSD, the
//! average recalls per object and pooled, and the time per image; and what happens without depth images or
//! `models_eval/`.

use crate::support;

use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions, Report};
use serde_json::Value;
use std::path::Path;

/// VSD renders the models with dprost's rasteriser, the toolkit with OpenGL (vispy): a few edge pixels of a
/// render may differ, each moving VSD by about one over the visible union's pixel count.
const VSD_TOLERANCE: f64 = 2e-3;

fn reference() -> Value {
    let text = std::fs::read_to_string(support::fixture("bop_tiny").join("bop19_ar.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn report(root: &Path, file: &str, opts: &EvalOptions) -> Report {
    let ds = Dataset::open(root).unwrap();
    let est = read_results_csv(&support::fixture("bop_tiny").join("estimates").join(file)).unwrap();
    evaluate(&ds, "test", &est, opts).unwrap()
}

fn mean(values: &Value) -> f64 {
    let flat: Vec<f64> = match values {
        Value::Array(a) if a.iter().all(Value::is_array) => {
            a.iter().flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap())).collect()
        }
        Value::Array(a) => a.iter().map(|v| v.as_f64().unwrap()).collect(),
        other => panic!("not a list: {other}"),
    };
    100.0 * flat.iter().sum::<f64>() / flat.len() as f64
}

fn close(ours: f64, theirs: f64, tolerance: f64, what: &str) {
    assert!((ours - theirs).abs() <= tolerance, "{what}: dprost {ours}, BOP toolkit {theirs}");
}

#[test]
fn errors_and_average_recalls_match_the_bop_toolkit() {
    let reference = reference();
    let root = support::fixture("bop_tiny");
    for file in ["est_4deg_8mm.csv", "est_ar_mixed.csv"] {
        let theirs = &reference["results"][file];
        let ours = report(&root, file, &EvalOptions::default());
        assert_eq!(ours.bop19.models, ModelSet::ModelsEval);
        assert_eq!(ours.bop19.vsd_skipped, None);
        // Each estimate the toolkit evaluated (the best-scoring one of its image and object) against each GT
        // instance of its object: here one per image, the instance it is matched to.
        let evaluated = theirs["estimates_evaluated"].as_array().unwrap();
        assert_eq!(evaluated.len(), ours.instances.iter().filter(|i| i.bop19.is_some()).count(), "{file}");
        for e in evaluated {
            for (gt_id, err) in e["errors"].as_object().unwrap() {
                let what = format!("{file} image {} object {} gt {gt_id}", e["im_id"], e["obj_id"]);
                let inst = ours
                    .instances
                    .iter()
                    .find(|i| i.im_id as u64 == e["im_id"].as_u64().unwrap() && i.gt_id.to_string() == *gt_id)
                    .unwrap_or_else(|| panic!("{what}: no such instance"));
                assert_eq!(inst.score, e["score"].as_f64(), "{what}");
                let b = inst.bop19.as_ref().unwrap();
                match err["mssd"].as_f64() {
                    Some(mssd) => close(b.mssd.unwrap(), mssd, 1e-9 * mssd, &format!("{what} MSSD")),
                    None => assert_eq!((err["mssd"].as_str(), b.mssd), (Some("inf"), None), "{what}"),
                }
                close(b.mspd, err["mspd"].as_f64().unwrap(), 1e-9, &format!("{what} MSPD"));
                let vsd: Vec<f64> =
                    err["vsd"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                for (tau, (o, t)) in b.vsd.as_ref().unwrap().iter().zip(&vsd).enumerate() {
                    close(*o, *t, VSD_TOLERANCE, &format!("{what} VSD τ #{tau}"));
                }
            }
        }
        // The average recalls: pooled (the toolkit's final scores), per object and their mean.
        let fin = &theirs["final_scores"];
        let pooled = ours.pooled.bop19;
        let pairs = [
            (pooled.ar.unwrap(), "bop19_average_recall"),
            (pooled.ar_vsd.unwrap(), "bop19_average_recall_vsd"),
            (pooled.ar_mssd, "bop19_average_recall_mssd"),
            (pooled.ar_mspd, "bop19_average_recall_mspd"),
        ];
        for (value, key) in pairs {
            close(value, 100.0 * fin[key].as_f64().unwrap(), 1e-9, &format!("{file} {key}"));
        }
        let time = fin["bop19_average_time_per_image"].as_f64().unwrap();
        close(ours.time_per_image_s.unwrap(), time, 1e-12, &format!("{file} time per image"));
        let recalls = &theirs["recalls"];
        for (id, obj) in &ours.objects {
            let key = id.to_string();
            let b = obj.scores.bop19;
            close(
                b.ar_vsd.unwrap(),
                mean(&recalls["vsd"]["obj_recalls"][&key]),
                1e-9,
                &format!("{file} {id} VSD"),
            );
            close(b.ar_mssd, mean(&recalls["mssd"]["obj_recalls"][&key]), 1e-9, &format!("{file} {id} MSSD"));
            close(b.ar_mspd, mean(&recalls["mspd"]["obj_recalls"][&key]), 1e-9, &format!("{file} {id} MSPD"));
        }
        close(
            ours.mean.bop19.ar_mssd,
            mean(&recalls["mssd"]["mean_obj_recall"]),
            1e-9,
            &format!("{file} mean"),
        );
        let md = ours.to_markdown();
        let row = format!("| pooled | {:.1} | {:.1} |", pooled.ar.unwrap(), pooled.ar_vsd.unwrap());
        assert!(md.contains("## BOP19 average recall") && md.contains(&row), "{md}");
    }
}

/// The report of est_4deg_8mm.csv on the dataset at `root` once `file` is removed from it, after checking
/// that VSD and AR are left out, saying `why` and naming the file, and that MSSD and MSPD stay as they were.
fn without_file(root: &Path, file: &Path, why: &str) -> Report {
    let full = report(root, "est_4deg_8mm.csv", &EvalOptions::default());
    std::fs::remove_file(file).unwrap();
    let without = report(root, "est_4deg_8mm.csv", &EvalOptions::default());
    let skipped = without.bop19.vsd_skipped.clone().expect("VSD is skipped");
    assert!(skipped.starts_with(&format!("{why} {}", file.display())), "{skipped}");
    assert_eq!((without.pooled.bop19.ar, without.pooled.bop19.ar_vsd), (None, None));
    assert_eq!(without.objects[&1].scores.bop19.ar, None);
    assert_eq!(without.pooled.bop19.ar_mssd, full.pooled.bop19.ar_mssd);
    assert_eq!(without.pooled.bop19.ar_mspd, full.pooled.bop19.ar_mspd);
    without
}

#[test]
fn without_depth_images_vsd_and_ar_are_left_out_and_named() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let missing = root.join("test").join("000002").join("depth").join("000001.png");
    // MSSD and MSPD do not need depth.
    let without = without_file(&root, &missing, "no depth image");
    assert!(without.instances.iter().all(|i| i.bop19.as_ref().is_none_or(|b| b.vsd.is_none())));
    let md = without.to_markdown();
    assert!(md.contains("| pooled | – | – | 61.2 | 70.0 |"), "{md}");
    assert!(md.contains("VSD, and so AR, not computed: no depth image"), "{md}");
    let asked = report(&root, "est_4deg_8mm.csv", &EvalOptions { skip_vsd: true, ..EvalOptions::default() });
    assert!(asked.bop19.vsd_skipped.unwrap().contains("--skip-vsd"));
    // A depth image that does not decode is an error naming it, and the way around it.
    std::fs::write(&missing, b"not a PNG").unwrap();
    let ds = Dataset::open(&root).unwrap();
    let est =
        read_results_csv(&support::fixture("bop_tiny").join("estimates").join("est_4deg_8mm.csv")).unwrap();
    let err = evaluate(&ds, "test", &est, &EvalOptions::default()).unwrap_err();
    assert_eq!(support::kind(&err), "malformed");
    let text = err.to_string();
    assert!(text.contains(&missing.display().to_string()) && text.contains("--skip-vsd"), "{text}");
}

/// `eval --estimates est_4deg_8mm.csv` of the dataset at `root` into a fresh folder, with VSD.
fn cli_eval(root: &Path) -> support::Ran {
    let out = tempfile::tempdir().unwrap();
    let est = support::fixture("bop_tiny").join("estimates").join("est_4deg_8mm.csv");
    let (root, est) = (root.to_str().unwrap(), est.to_str().unwrap());
    support::dprost(&["eval", "--dataset", root, "--estimates", est, "--out", out.path().to_str().unwrap()])
}

#[test]
fn without_an_rgb_image_vsd_and_ar_are_left_out_as_without_its_depth_image() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let rgb = root.join("test").join("000002").join("rgb").join("000001.png");
    without_file(&root, &rgb, "no RGB image, whose size its depth image must have:");
    // The CLI says so and ends well (exit 0), as without the depth image.
    let ran = cli_eval(&root);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("VSD, and so AR, not computed: no RGB image"), "{}", ran.stdout);
    // An RGB image in a format dprost does not read is named as there, and how to convert it.
    let tif = rgb.with_extension("tif");
    std::fs::write(&tif, b"II*\0").unwrap();
    let ran = cli_eval(&root);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(
        ran.stdout.contains("000001.tif is there, but RGB images are read as PNG or JPEG only"),
        "{}",
        ran.stdout
    );
    std::fs::remove_file(&tif).unwrap();
    // An RGB image that is there but does not decode is an error naming it, not the depth image (exit 4).
    std::fs::write(&rgb, b"not a PNG").unwrap();
    let ran = cli_eval(&root);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    assert!(ran.stderr.contains(&rgb.display().to_string()), "{}", ran.stderr);
    assert!(!ran.stderr.contains("depth/000001.png") && ran.stderr.contains("--skip-vsd"), "{}", ran.stderr);
}

#[test]
fn an_8_bit_depth_image_is_refused_naming_it_and_the_16_bit_form() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let depth = root.join("test").join("000002").join("depth").join("000001.png");
    image::open(&depth).unwrap().to_luma8().save(&depth).unwrap();
    let ran = cli_eval(&root);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    let err = &ran.stderr;
    assert!(err.contains(&format!("{}: a BOP depth image is a 16-bit grey PNG", depth.display())), "{err}");
    assert!(err.contains("depth_scale") && err.contains("found L8") && err.contains("--skip-vsd"), "{err}");
}

#[test]
fn without_models_eval_the_bop19_errors_use_models() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let with_eval = report(&root, "est_ar_mixed.csv", &EvalOptions::default());
    // bop_tiny's models_eval/ is a copy of models/: the same scores from either.
    std::fs::remove_dir_all(root.join("models_eval")).unwrap();
    let without = report(&root, "est_ar_mixed.csv", &EvalOptions::default());
    assert_eq!((with_eval.bop19.models, without.bop19.models), (ModelSet::ModelsEval, ModelSet::Models));
    assert_eq!(without.pooled.bop19, with_eval.pooled.bop19);
    assert!(without.to_markdown().contains("Errors over `models/`"));
}

#[test]
fn cli_prints_the_bop19_table_and_skips_vsd_on_request() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let estimates = root.join("estimates").join("est_ar_mixed.csv");
    let (root_s, est_s, out_s) =
        (root.to_str().unwrap(), estimates.to_str().unwrap(), dir.path().to_str().unwrap());
    let ran =
        support::dprost(&["eval", "--dataset", root_s, "--estimates", est_s, "--skip-vsd", "--out", out_s]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("| pooled | – | – | 52.5 | 56.2 |"), "{}", ran.stdout);
    assert!(ran.stdout.contains("skipped on request (--skip-vsd)"), "{}", ran.stdout);
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(json["pooled"]["bop19"]["ar_mssd"].as_f64(), Some(52.5));
    assert!(json["pooled"]["bop19"]["ar"].is_null());
    assert_eq!(json["bop19"]["models"], "models_eval");
}
