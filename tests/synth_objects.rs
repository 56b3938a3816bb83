//! `dprost synth --objects`: a user's own objects are checked as a dataset's models are, before anything is
//! written, a box missing from `models_info.json` comes from the mesh, and what looks wrong in a model or in
//! the rendered data is warned of.

use crate::support;
use dprost::bop::{Dataset, GtInfo, GtInstance};
use dprost::mesh::{write_ply, Mesh};
use dprost::synth::objects::{model_info, ObjectSet};
use std::collections::BTreeMap;
use std::path::Path;

/// The built-in box (object 3, 142 mm across) with every vertex mapped by `f`.
fn box_mesh(f: impl Fn([f32; 3]) -> [f32; 3]) -> Mesh {
    let mut mesh = ObjectSet::builtin().meshes[&3].clone();
    mesh.vertices.iter_mut().for_each(|v| *v = f(*v));
    mesh
}

/// Writes `mesh` as object 1 into `dir` with the `models_info.json` text `info`.
fn write_object(dir: &Path, mesh: &Mesh, info: &str) {
    std::fs::create_dir_all(dir).unwrap();
    write_ply(&dir.join("obj_000001.ply"), mesh, None).unwrap();
    std::fs::write(dir.join("models_info.json"), info).unwrap();
}

/// The models_info.json text of object 1 with only `diameter`.
fn diameter_only(diameter: f64) -> String {
    format!("{{\"1\": {{\"diameter\": {diameter}}}}}")
}

/// `dprost synth --objects OBJECTS --out OUT` with a few images.
fn synth(objects: &Path, out: &Path) -> support::Ran {
    synth_with(objects, out, &["--train", "2", "--test", "2", "--pbr", "1"])
}

/// `dprost synth --objects OBJECTS --out OUT` followed by `args`.
fn synth_with(objects: &Path, out: &Path, args: &[&str]) -> support::Ran {
    let base = ["synth", "--objects", objects.to_str().unwrap(), "--out", out.to_str().unwrap()];
    support::dprost(&[&base[..], args].concat())
}

/// The built-in box as object 1 in `DIR/objs`, its models_info.json giving only its diameter: the folder
/// and the mesh.
fn box_object(dir: &Path) -> (std::path::PathBuf, Mesh) {
    let objects = dir.join("objs");
    let mesh = box_mesh(|v| v);
    write_object(&objects, &mesh, &diameter_only(model_info(&mesh).diameter));
    (objects, mesh)
}

/// The scene_gt and scene_gt_info entries of every image of `split` in `root`.
fn instances(root: &Path, split: &str) -> Vec<(GtInstance, GtInfo)> {
    let mut out = Vec::new();
    for scene in std::fs::read_dir(root.join(split)).unwrap() {
        let scene = scene.unwrap().path();
        let read = |name: &str| std::fs::read(scene.join(name)).unwrap();
        let gt: BTreeMap<u32, Vec<GtInstance>> = serde_json::from_slice(&read("scene_gt.json")).unwrap();
        let info: BTreeMap<u32, Vec<GtInfo>> = serde_json::from_slice(&read("scene_gt_info.json")).unwrap();
        for (im, list) in gt {
            out.extend(list.into_iter().zip(info[&im].clone()));
        }
    }
    out
}

#[test]
fn a_models_info_with_only_diameters_gives_finite_poses_and_a_full_models_info() {
    let dir = tempfile::tempdir().unwrap();
    let ((objects, _), out) = (box_object(dir.path()), dir.path().join("ds"));
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let written = std::fs::read_to_string(out.join("models/models_info.json")).unwrap();
    assert!(!written.contains("null"), "{written}");
    let info = Dataset::open(&out).unwrap().model_info(1).unwrap().clone();
    assert!(info.missing_box_fields().is_empty(), "{written}");
    assert!((info.min_z + 25.0).abs() < 1e-3 && (info.size_x - 110.0).abs() < 1e-3, "{written}");
    for split in ["train", "test", "train_pbr"] {
        let found = instances(&out, split);
        assert!(!found.is_empty(), "{split}");
        for (gt, gt_info) in found {
            assert!(gt.cam_R_m2c.iter().chain(&gt.cam_t_m2c).all(|v| v.is_finite()), "{split}: {gt:?}");
            assert!(gt_info.visib_fract > 0.5, "{split}: {gt_info:?}");
        }
    }
}

#[test]
fn bad_objects_are_refused_before_anything_is_written_naming_the_users_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = box_mesh(|v| v);
    let d = model_info(&good).diameter;
    let mut nan = good.clone();
    nan.vertices[3] = [f32::NAN; 3];
    let cloud = Mesh { faces: Vec::new(), ..good.clone() };
    let rigid_not = "[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]";
    let cases = [
        (
            "negative",
            &good,
            "{\"1\": {\"diameter\": -5}}".to_string(),
            "models_info.json",
            "object 1: diameter: must be a positive number, found -5",
        ),
        (
            "non-rigid",
            &good,
            format!("{{\"1\": {{\"diameter\": {d}, \"symmetries_discrete\": [{rigid_not}]}}}}"),
            "models_info.json",
            "object 1: symmetries_discrete[0]: ",
        ),
        (
            "nan",
            &nan,
            diameter_only(d),
            "obj_000001.ply",
            "vertex 3 is [NaN, NaN, NaN]; vertices must be finite",
        ),
        (
            "cloud",
            &cloud,
            diameter_only(d),
            "obj_000001.ply",
            "has no faces (a point cloud?): synth needs a triangle mesh",
        ),
    ];
    for (name, mesh, info, file, said) in cases {
        let (objects, out) = (dir.path().join(name), dir.path().join(format!("{name}-ds")));
        write_object(&objects, mesh, &info);
        let ran = synth(&objects, &out);
        assert_eq!(ran.code, Some(4), "{name}: {}", ran.stderr);
        let text = format!("{}: {said}", objects.join(file).display());
        assert!(ran.stderr.contains(&text), "{name}: expected {text:?} in {}", ran.stderr);
        assert!(!out.exists(), "{name}: nothing written");
    }
}

#[test]
fn a_model_in_metres_is_warned_of_at_synth_with_the_splits_that_show_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let metres = box_mesh(|v| v.map(|c| c * 0.001));
    let d = model_info(&metres).diameter;
    for (name, diameter) in [("both-in-metres", d), ("mesh-in-metres", d * 1000.0)] {
        let (objects, out) = (dir.path().join(name), dir.path().join(format!("{name}-ds")));
        write_object(&objects, &metres, &diameter_only(diameter));
        let ran = synth(&objects, &out);
        assert_eq!(ran.code, Some(0), "{name}: {}", ran.stderr);
        let ply = objects.join("obj_000001.ply").display().to_string();
        let warned = if diameter < 1.0 {
            format!("{ply}: models_info.json gives the diameter {diameter}, under 1 mm: BOP models are in mm")
        } else {
            format!("{ply}: its bounding box's diagonal is 0.1")
        };
        assert!(ran.stderr.contains(&warned), "{name}: expected {warned:?} in {}", ran.stderr);
        for split in ["train", "test", "train_pbr"] {
            let empty = format!("{split}: only 0 of ");
            assert!(ran.stderr.contains(&empty), "{name}: expected {empty:?} in {}", ran.stderr);
        }
        assert!(ran.stderr.contains("are the models in mm (BOP's unit)"), "{}", ran.stderr);
        assert!(ran.stderr.contains("(--distance, now 600–1000 mm)"), "{}", ran.stderr);
    }
}

#[test]
fn stray_vertices_and_an_origin_off_the_model_are_warned_of_once_naming_the_ply() {
    use dprost::bop::models::model_doubts;
    let centred = box_mesh(|v| v);
    let d = model_info(&centred).diameter;
    assert!(model_doubts(&centred, d).is_empty(), "{:?}", model_doubts(&centred, d));
    let mut stray = centred.clone();
    stray.vertices.extend([[900.0, 900.0, 900.0], [-700.0, 0.0, 0.0]]);
    let doubts = model_doubts(&stray, d).join("\n");
    let said = "2 vertices that no face uses make its radius 1558.8 mm, 71.4 mm without them";
    assert!(doubts.contains(said) && doubts.contains("so remove them"), "{doubts}");
    assert_eq!(model_doubts(&stray, d).len(), 1, "the stray vertices alone are blamed: {doubts}");
    let off = box_mesh(|v| [v[0] + 250.0, v[1], v[2]]);
    let doubts = model_doubts(&off, d).join("\n");
    let said =
        "the centre of its bounding box is at (250.0, 0.0, 0.0) mm, 250.0 mm from the origin, with the \
                radius 308.4 mm";
    assert!(doubts.contains(said) && doubts.contains("so centre the model"), "{doubts}");
    assert_eq!(model_doubts(&off, d).len(), 1, "the size agrees with the diameter: {doubts}");

    // `train` opens the dataset twice; each model's warnings come once.
    let (dir, root) = support::copy_fixture("bop_tiny");
    let ply = root.join("models/obj_000001.ply");
    let mut mesh = dprost::mesh::read_ply(&ply).unwrap();
    mesh.vertices.push([0.0, 0.0, 400.0]);
    if let Some(normals) = &mut mesh.normals {
        normals.push([0.0, 0.0, 1.0]);
    }
    if let Some(colours) = &mut mesh.colors {
        colours.push([0, 0, 0]);
    }
    if let Some(uvs) = &mut mesh.uvs {
        uvs.push([0.0, 0.0]);
    }
    write_ply(&ply, &mesh, None).unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.data.root = root.clone();
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let said = format!("{}: 1 vertex that no face uses makes its radius 400.0 mm", ply.display());
    assert_eq!(ran.stderr.matches(&said).count(), 1, "{}", ran.stderr);
}

#[test]
fn distance_and_camera_set_the_views_and_small_or_cut_off_objects_are_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, _) = box_object(dir.path());
    let camera = dir.path().join("camera.json");
    std::fs::write(
        &camera,
        r#"{"fx": 300.0, "fy": 300.0, "cx": 160.0, "cy": 120.0, "width": 320, "height": 240}"#,
    )
    .unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let counts = ["--train", "2", "--test", "2", "--pbr", "1"];
        (synth_with(&objects, &out, &[&counts[..], extra].concat()), out)
    };
    let (ran, out) = run("near", &["--distance", "300,500", "--camera", camera.to_str().unwrap()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let marker: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dprost_synth.json")).unwrap()).unwrap();
    assert_eq!(marker["distance_mm"], serde_json::json!([300.0, 500.0]));
    assert_eq!(marker["pbr_depth_mm"], serde_json::json!([225.0, 550.0]));
    assert_eq!((marker["width"].as_u64(), marker["height"].as_u64()), (Some(320), Some(240)));
    let cam: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("camera.json")).unwrap()).unwrap();
    assert_eq!((cam["fx"].as_f64(), cam["width"].as_u64()), (Some(300.0), Some(320)));
    let rgb = image::open(out.join("train/000001/rgb/000000.png")).unwrap();
    assert_eq!((rgb.width(), rgb.height()), (320, 240));
    assert!(instances(&out, "train").iter().all(|(_, info)| info.visib_fract > 0.5));
    assert!(!ran.stderr.contains("are small") && !ran.stderr.contains("are visible"), "{}", ran.stderr);

    let (ran, _) = run("far", &["--distance", "5000,6000"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let said = "train: the objects are small in the images (the median side of their boxes is";
    assert!(ran.stderr.contains(said), "{}", ran.stderr);
    assert!(ran.stderr.contains("bring the camera closer (--distance, now 5000–6000 mm)"), "{}", ran.stderr);

    let big = box_mesh(|v| v.map(|c| c * 8.0));
    let large = dir.path().join("large");
    write_object(&large, &big, &diameter_only(model_info(&big).diameter));
    let ran = synth(&large, &dir.path().join("large-ds"));
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let said = "the objects are often cut off by the image's border (too large at 450–1100 mm, or far from \
                their origins?)";
    assert!(ran.stderr.contains(said), "{}", ran.stderr);

    for bad in ["500,300", "0,100", "a,b"] {
        let (ran, _) = run("bad", &["--distance", bad]);
        assert_eq!(ran.code, Some(2), "{bad}: {}", ran.stderr);
        assert!(ran.stderr.contains("--distance"), "{}", ran.stderr);
    }
    std::fs::write(
        &camera,
        r#"{"fx": 300.0, "fy": 300.0, "cx": 160.0, "cy": 120.0, "width": 0, "height": 240}"#,
    )
    .unwrap();
    let (ran, out) = run("bad-camera", &["--camera", camera.to_str().unwrap()]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains(&format!("--camera {}", camera.display())), "{}", ran.stderr);
    assert!(ran.stderr.contains("width/height: must be 1 to 8192 pixels"), "{}", ran.stderr);
    assert!(!out.exists());
}

/// Writes into `dir` object `id`: a 100 mm cube with MeshLab's per-face `texcoord` and `comment TextureFile
/// texture` on line 3 of its PLY.
fn textured_cube(dir: &Path, id: u32, texture: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let corners = [-50, 50];
    let mut lines: Vec<String> = [
        "ply",
        "format ascii 1.0",
        &format!("comment TextureFile {texture}"),
        "element vertex 8",
        "property float x",
        "property float y",
        "property float z",
        "element face 6",
        "property list uchar int vertex_indices",
        "property list uchar float texcoord",
        "end_header",
    ]
    .map(str::to_string)
    .to_vec();
    for x in corners {
        for y in corners {
            lines.extend(corners.map(|z| format!("{x} {y} {z}")));
        }
    }
    for f in [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]] {
        lines.push(format!("4 {} {} {} {} 8 0 0 1 0 1 1 0 1", f[0], f[1], f[2], f[3]));
    }
    std::fs::write(dir.join(format!("obj_{id:06}.ply")), lines.join("\n") + "\n").unwrap();
}

/// Writes an 8 × 8 PNG of one colour at `path`.
fn png(path: &Path, rgb: [u8; 3]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::RgbImage::from_pixel(8, 8, image::Rgb(rgb)).save(path).unwrap();
}

/// Every file under `root` with its bytes.
fn files_under(root: &Path) -> BTreeMap<std::path::PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(dir) = todo.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else {
                out.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

#[test]
fn a_missing_or_undecodable_texture_is_refused_before_anything_is_written_naming_the_ply_line() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, out) = (dir.path().join("objs"), dir.path().join("ds"));
    textured_cube(&objects, 1, "tex.png");
    std::fs::write(objects.join("models_info.json"), diameter_only(173.205)).unwrap();
    let texture = objects.join("tex.png");
    png(&texture, [0, 255, 0]);
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let before = files_under(&out);
    assert!(before.contains_key(&out.join("dprost_synth.json")), "a complete dataset");
    let named = format!(
        "(named by the `comment TextureFile` on line 3 of {})",
        objects.join("obj_000001.ply").display()
    );
    std::fs::remove_file(&texture).unwrap();
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    let said = format!("--objects {}: {}: No such file", objects.display(), texture.display());
    assert!(ran.stderr.contains(&said) && ran.stderr.contains(&named), "{}", ran.stderr);
    assert!(files_under(&out) == before, "the earlier dataset stays whole");
    std::fs::write(&texture, "not a png\n").unwrap();
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    let said = format!("--objects {}: {}: ", objects.display(), texture.display());
    assert!(ran.stderr.contains(&said) && ran.stderr.contains(&named), "{}", ran.stderr);
    assert!(files_under(&out) == before, "the earlier dataset stays whole");
}

#[test]
fn textures_of_one_name_in_different_folders_each_keep_their_own_in_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, out) = (dir.path().join("objs"), dir.path().join("ds"));
    let textures = [(1, "a/tex.png", [0, 255, 0]), (2, "b/tex.png", [255, 0, 0]), (3, "c.png", [0, 0, 255])];
    for (id, name, rgb) in textures {
        textured_cube(&objects, id, name);
        png(&objects.join(name), rgb);
    }
    let info =
        "{\"1\": {\"diameter\": 173.205}, \"2\": {\"diameter\": 173.205}, \"3\": {\"diameter\": 173.205}}";
    std::fs::write(objects.join("models_info.json"), info).unwrap();
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let expected = [
        (1, "obj_000001_tex.png", "a/tex.png"),
        (2, "obj_000002_tex.png", "b/tex.png"),
        (3, "c.png", "c.png"),
    ];
    for models in ["models", "models_eval"] {
        let models = out.join(models);
        for (id, copy, source) in expected {
            let ply = std::fs::read(models.join(format!("obj_{id:06}.ply"))).unwrap();
            let header = String::from_utf8_lossy(&ply[..ply.len().min(400)]).into_owned();
            assert!(header.contains(&format!("comment TextureFile {copy}\n")), "object {id}: {header}");
            let (got, want) =
                (std::fs::read(models.join(copy)).unwrap(), std::fs::read(objects.join(source)).unwrap());
            assert!(got == want, "{}: the bytes of {source}", models.join(copy).display());
        }
        let pngs = std::fs::read_dir(&models)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"));
        assert_eq!(pngs.count(), 3, "{}", models.display());
    }
    let mesh = Dataset::open(&out).unwrap().model(1, dprost::bop::ModelSet::Models).unwrap();
    assert_eq!(mesh.texture_file, Some(out.join("models/obj_000001_tex.png")));
    let copies = files_under(&out.join("models"));
    let ran = synth(&out.join("models"), &out);
    assert_eq!(ran.code, Some(0), "the dataset's own models, textures kept in memory: {}", ran.stderr);
    assert!(files_under(&out.join("models")) == copies, "the models rewritten as they were");
}

/// The height above the table (world z) of object 1's origin in image 0 of `split`'s scene 1 in `root`.
fn origin_height(root: &Path, split: &str) -> f64 {
    let scene = root.join(split).join("000001");
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(scene.join(name)).unwrap()).unwrap()
    };
    let (gt, cam) = (read("scene_gt.json"), read("scene_camera.json"));
    let t = &gt["0"][0]["cam_t_m2c"];
    let (r, tw) = (&cam["0"]["cam_R_w2c"], &cam["0"]["cam_t_w2c"]);
    let d: Vec<f64> = (0..3).map(|i| t[i].as_f64().unwrap() - tw[i].as_f64().unwrap()).collect();
    (0..3).map(|j| r[3 * j + 2].as_f64().unwrap() * d[j]).sum()
}

#[test]
fn objects_rest_on_their_lowest_used_vertex_and_a_box_that_contradicts_the_mesh_is_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    let mut mesh = box_mesh(|v| v);
    let d = model_info(&mesh).diameter;
    mesh.vertices.push([0.0, 0.0, -250.0]);
    if let Some(normals) = &mut mesh.normals {
        normals.push([0.0, 0.0, 1.0]);
    }
    if let Some(colours) = &mut mesh.colors {
        colours.push([0, 0, 0]);
    }
    let small = format!(
        "{{\"1\": {{\"diameter\": {d}, \"min_x\": -10, \"min_y\": -10, \"min_z\": -10, \"size_x\": 20, \"size_y\": 20, \"size_z\": 20}}}}"
    );
    let close = format!(
        "{{\"1\": {{\"diameter\": {d}, \"min_x\": -55.5, \"min_y\": -38, \"min_z\": -25, \"size_x\": 110.5, \"size_y\": 76, \"size_z\": 50}}}}"
    );
    for (name, info, warned) in
        [("unused", diameter_only(d), false), ("small", small, true), ("close", close, false)]
    {
        let (objects, out) = (dir.path().join(name), dir.path().join(format!("{name}-ds")));
        write_object(&objects, &mesh, &info);
        let ran = synth(&objects, &out);
        assert_eq!(ran.code, Some(0), "{name}: {}", ran.stderr);
        for split in ["train", "test"] {
            let z = origin_height(&out, split);
            assert!(
                (z - 25.0).abs() < 1e-3,
                "{name}: {split}: the box's bottom (z = -25) on the table, origin at {z}"
            );
        }
        let said = format!(
            "{}: object 1 ({}): its box min (-10.0, -10.0, -10.0) size (20.0, 20.0, 20.0) mm contradicts its \
             mesh's, min (-55.0, -38.0, -25.0) size (110.0, 76.0, 50.0) mm",
            objects.join("models_info.json").display(),
            objects.join("obj_000001.ply").display()
        );
        assert_eq!(ran.stderr.contains(&said), warned, "{name}: {said:?} in {}", ran.stderr);
        assert_eq!(ran.stderr.contains("contradicts its mesh's"), warned, "{name}: {}", ran.stderr);
    }
}

#[test]
fn a_camera_with_its_principal_point_outside_the_image_or_a_bad_focal_length_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, _) = box_object(dir.path());
    let camera = dir.path().join("cam.json");
    let out = dir.path().join("ds");
    let cases = [
        ((600, 600, 1600, 120), "cx: the principal point (1600, 120) lies outside the 320×240 image"),
        ((600, 600, 160, 240), "cy: the principal point (160, 240) lies outside the 320×240 image"),
        ((600, 600, 0, 120), "cx: the principal point (0, 120) lies outside the 320×240 image"),
        ((-600, 600, 160, 120), "fx: the focal length must be a positive number of pixels, found -600"),
        ((600, 0, 160, 120), "fy: the focal length must be a positive number of pixels, found 0"),
    ];
    for ((fx, fy, cx, cy), said) in cases {
        let json = format!(
            "{{\"fx\": {fx}, \"fy\": {fy}, \"cx\": {cx}, \"cy\": {cy}, \"width\": 320, \"height\": 240}}"
        );
        std::fs::write(&camera, json).unwrap();
        let ran = synth_with(
            &objects,
            &out,
            &["--camera", camera.to_str().unwrap(), "--train", "1", "--test", "0", "--pbr", "0"],
        );
        assert_eq!(ran.code, Some(4), "{said}: {}", ran.stderr);
        let said = format!("--camera {0}: {0}: {said}", camera.display());
        assert!(ran.stderr.contains(&said), "expected {said:?} in {}", ran.stderr);
        assert!(!out.exists(), "nothing written");
    }
}

#[test]
fn a_distance_within_an_objects_radius_is_refused_and_cut_off_real_like_splits_are_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, _) = box_object(dir.path());
    let run = |name: &str, distance: &str| {
        let out = dir.path().join(name);
        (
            synth_with(
                &objects,
                &out,
                &["--train", "3", "--test", "3", "--pbr", "0", "--distance", distance],
            ),
            out,
        )
    };
    for distance in ["50,60", "71,100"] {
        let (ran, out) = run("inside", distance);
        assert_eq!(ran.code, Some(2), "{distance}: {}", ran.stderr);
        let said = "is not beyond object 1's radius 71.4 mm: the camera would stand inside or touching it";
        assert!(ran.stderr.contains("--distance: MIN ") && ran.stderr.contains(said), "{}", ran.stderr);
        assert!(!out.exists(), "nothing written");
    }
    let (ran, _) = run("close", "80,90");
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    for split in ["train", "test"] {
        let said = format!("{split}: the mean visib_fract is ");
        assert!(ran.stderr.contains(&said), "expected {said:?} in {}", ran.stderr);
    }
    assert!(ran.stderr.contains("(too large at 80–90 mm, or far from their origins?)"), "{}", ran.stderr);
}

#[test]
fn an_unlisted_ply_is_warned_of_and_a_negative_distance_gets_the_range_message() {
    let dir = tempfile::tempdir().unwrap();
    let (objects, mesh) = box_object(dir.path());
    write_ply(&objects.join("obj_000002.ply"), &mesh, None).unwrap();
    write_ply(&objects.join("obj_2.ply"), &mesh, None).unwrap();
    let out = dir.path().join("ds");
    let ran = synth(&objects, &out);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let said = format!(
        "{}: obj_000002.ply is not listed in models_info.json, so synth leaves it out",
        objects.display()
    );
    assert!(ran.stderr.contains(&said), "expected {said:?} in {}", ran.stderr);
    assert!(!ran.stderr.contains("obj_2.ply"), "{}", ran.stderr);
    assert!(!out.join("models/obj_000002.ply").exists());
    for (flag, value, said) in
        [("--distance", "-10,100", "needs 0 < MIN < MAX (mm from the object)"), ("--azimuth", "-30,-10", "")]
    {
        let out = dir.path().join(format!("ds{flag}"));
        let ran = synth_with(&objects, &out, &[flag, value, "--train", "1", "--test", "0", "--pbr", "0"]);
        if said.is_empty() {
            assert_eq!(ran.code, Some(0), "{flag} {value}: {}", ran.stderr);
        } else {
            assert_eq!(ran.code, Some(2), "{flag} {value}: {}", ran.stderr);
            assert!(ran.stderr.contains(said) && ran.stderr.contains(flag), "{}", ran.stderr);
        }
    }
}
