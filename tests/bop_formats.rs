//! BOP data in the forms real datasets and converters write them: estimates of objects the dataset lacks,
//! `models_info.json` without the bounding box, nested matrices and float ids, `.tif` RGB images, and
//! models whose unit is not the dataset's.

use crate::support;

use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions};
use serde_json::Value;
use std::path::Path;

fn read(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn write(path: &Path, json: &Value) {
    std::fs::write(path, json.to_string()).unwrap();
}

#[test]
fn estimates_of_objects_the_dataset_lacks_are_counted_not_scored() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let extra = text.lines().nth(1).unwrap().replacen(",1,", ",3,", 1);
    let another = text.lines().nth(2).unwrap().replacen("2,1,1,", "2,1,4,", 1);
    let with_extra = dir.path().join("with_objects_3_4.csv");
    // The header is line 1 and the fixture's 7 estimates lines 2 to 8; a blank line 9 counts too.
    std::fs::write(&with_extra, format!("{text}\n{extra}\n{another}\n{extra}\n")).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let opts = EvalOptions { skip_vsd: true, ..EvalOptions::default() };
    let base = evaluate(&ds, "test", &read_results_csv(&csv).unwrap(), &opts).unwrap();
    let report = evaluate(&ds, "test", &read_results_csv(&with_extra).unwrap(), &opts).unwrap();
    assert_eq!(report.estimates, base.estimates + 3);
    assert_eq!(report.unmatched.no_target, base.unmatched.no_target + 3);
    assert_eq!(report.pooled, base.pooled);
    let out = dir.path().join("out");
    let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", with_extra.to_str().unwrap()];
    let ran = support::dprost(&[&args[..], &["--skip-vsd", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let (csv, info) = (with_extra.display(), root.join("models/models_info.json"));
    let three = format!(
        "{csv}: 2 estimates of object 3 (the first at line 10: scene 2 image 0), which {} does not list (its \
         objects: [1, 2]); they are not scored",
        info.display()
    );
    let four = format!("{csv}: 1 estimate of object 4 (at line 11: scene 2 image 1), which");
    for part in [three.as_str(), four.as_str(), "(its objects: [1, 2]); it is not scored"] {
        assert!(ran.stderr.contains(part), "{part}: {}", ran.stderr);
    }
}

#[test]
fn models_info_with_only_diameters_gets_its_boxes_from_the_meshes() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let original = Dataset::open(&root).unwrap();
    let info_path = root.join("models/models_info.json");
    let mut info = read(&info_path);
    for entry in info.as_object_mut().unwrap().values_mut() {
        let entry = entry.as_object_mut().unwrap();
        entry.retain(|k, _| k == "diameter" || k.starts_with("symmetries"));
    }
    write(&info_path, &info);
    let ds = Dataset::open(&root).unwrap();
    for id in [1, 2] {
        let (a, b) = (original.model_info(id).unwrap(), ds.model_info(id).unwrap());
        let (lo, hi) = ds.model(id, ModelSet::Models).unwrap().bounds();
        assert_eq!([b.min_x, b.min_y, b.min_z], lo);
        assert_eq!(b.size_x, hi[0] - lo[0]);
        for (x, y) in [(a.min_x, b.min_x), (a.size_y, b.size_y), (a.size_z, b.size_z)] {
            assert!((x - y).abs() < 1e-4, "object {id}: {x} vs {y}");
        }
        assert_eq!(a.symmetries_discrete, b.symmetries_discrete);
    }
    // Part of a box is an error naming the fields missing; no box and no mesh names both.
    info["1"]["min_x"] = serde_json::json!(-60.0);
    write(&info_path, &info);
    let err = support::error_of(Dataset::open(&root).unwrap_err(), "malformed");
    assert!(err.contains("object 1") && err.contains("lacks min_y, min_z, size_x"), "{err}");
    info["1"].as_object_mut().unwrap().remove("min_x");
    write(&info_path, &info);
    std::fs::remove_file(root.join("models/obj_000002.ply")).unwrap();
    let err = support::error_of(Dataset::open(&root).unwrap_err(), "data");
    assert!(err.contains("models_info.json: object 2") && err.contains("obj_000002.ply"), "{err}");
}

#[test]
fn nested_matrices_and_integral_float_ids_read_as_the_flat_forms() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let scene = root.join("test/000002");
    let original = Dataset::open(&root).unwrap().split("test").unwrap().instances().unwrap();
    let rows = |v: &Value, n: usize| {
        let flat: Vec<Value> = v.as_array().unwrap().clone();
        Value::Array(flat.chunks(n).map(|c| Value::Array(c.to_vec())).collect())
    };
    let mut gt = read(&scene.join("scene_gt.json"));
    for instances in gt.as_object_mut().unwrap().values_mut() {
        for g in instances.as_array_mut().unwrap() {
            g["cam_R_m2c"] = rows(&g["cam_R_m2c"], 3);
            g["cam_t_m2c"] = rows(&g["cam_t_m2c"], 1);
            g["obj_id"] = serde_json::json!(g["obj_id"].as_f64().unwrap());
        }
    }
    write(&scene.join("scene_gt.json"), &gt);
    let mut cam = read(&scene.join("scene_camera.json"));
    for entry in cam.as_object_mut().unwrap().values_mut() {
        entry["cam_K"] = rows(&entry["cam_K"], 3);
    }
    write(&scene.join("scene_camera.json"), &cam);
    let ds = Dataset::open(&root).unwrap();
    let split = ds.split("test").unwrap();
    let read_back = split.instances().unwrap();
    assert_eq!(read_back.len(), original.len());
    for (a, b) in original.iter().zip(&read_back) {
        assert_eq!((a.obj_id, a.pose.r, a.pose.t), (b.obj_id, b.pose.r, b.pose.t));
    }
    let k = split.scene(2).unwrap().intrinsics(0).unwrap();
    assert_eq!((k.fx, k.cx), (585.0, 330.4));
    // A value of another form names its field and the form expected.
    gt["0"][0]["cam_R_m2c"] = serde_json::json!([[1, 0, 0], [0, 1, 0]]);
    write(&scene.join("scene_gt.json"), &gt);
    let err = Dataset::open(&root).unwrap().split("test").unwrap().scene(2).unwrap_err().to_string();
    assert!(err.contains("image 0, field `[0].cam_R_m2c`: expected 9 numbers, row-major 3×3"), "{err}");
    gt["0"][0]["cam_R_m2c"] = rows(&serde_json::json!([1, 0, 0, 0, 1, 0, 0, 0, 1]), 3);
    gt["0"][0]["obj_id"] = serde_json::json!(1.5);
    write(&scene.join("scene_gt.json"), &gt);
    let err = Dataset::open(&root).unwrap().split("test").unwrap().scene(2).unwrap_err().to_string();
    assert!(
        err.contains("image 0, field `[0].obj_id`: expected an object id (a whole number), found 1.5"),
        "{err}"
    );
}

#[test]
fn an_rgb_image_of_another_format_is_named_with_the_formats_read() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let rgb = root.join("test/000002/rgb");
    std::fs::rename(rgb.join("000001.png"), rgb.join("000001.tif")).unwrap();
    let scene = Dataset::open(&root).unwrap().split("test").unwrap().scene(2).unwrap();
    let err = support::error_of(scene.rgb_path(1).unwrap_err(), "io");
    assert!(err.contains("000001.tif is there") && err.contains("PNG or JPEG only"), "{err}");
    let err = support::error_of(scene.rgb_path(7).unwrap_err(), "io");
    assert!(err.contains("missing (also tried .jpg, .jpeg)") && !err.contains("is there"), "{err}");
}

#[test]
fn a_model_in_metres_where_models_info_is_in_mm_is_warned_of() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let ply = root.join("models/obj_000001.ply");
    let mut mesh = dprost::mesh::read_ply(&ply).unwrap();
    let diameter = Dataset::open(&root).unwrap().model_info(1).unwrap().diameter;
    assert_eq!(dprost::bop::scale_mismatch(&mesh, diameter), None);
    mesh.vertices.iter_mut().for_each(|v| *v = v.map(|c| c * 0.001));
    let said = dprost::bop::scale_mismatch(&mesh, diameter).unwrap();
    assert!(said.contains("diameter 134.4") && said.contains("in metres"), "{said}");
    dprost::mesh::write_ply(&ply, &mesh, None).unwrap();
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let out = dir.path().join("out");
    let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", csv.to_str().unwrap()];
    let ran = support::dprost(&[&args[..], &["--skip-vsd", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stderr.contains("obj_000001.ply: its bounding box's diagonal is 0.1"), "{}", ran.stderr);
    assert!(!ran.stderr.contains("obj_000002.ply: its"), "{}", ran.stderr);
}

#[test]
fn a_rotation_printed_with_two_decimals_is_refused_naming_the_tolerance_and_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let text =
        std::fs::read_to_string(support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv")).unwrap();
    let mut rounded = vec![text.lines().next().unwrap().to_string()];
    for line in text.lines().skip(1) {
        let mut fields: Vec<String> = line.split(',').map(str::to_string).collect();
        for k in [4, 5] {
            let values: Vec<String> =
                fields[k].split_whitespace().map(|v| format!("{:.2}", v.parse::<f64>().unwrap())).collect();
            fields[k] = values.join(" ");
        }
        rounded.push(fields.join(","));
    }
    let path = dir.path().join("round2.csv");
    std::fs::write(&path, rounded.join("\n")).unwrap();
    let err = support::error_of(read_results_csv(&path).unwrap_err(), "malformed");
    for part in ["round2.csv, line", "field R: not a rotation matrix", "within 1e-2", "re-orthonormalise"] {
        assert!(err.contains(part), "{part}: {err}");
    }
}
