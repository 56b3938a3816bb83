//! The BOP reader on the bop_tiny fixture: models, PLY variants, splits, scenes, images, masks, lists.

use crate::support;

use dprost::bop::{read_detections, read_split_list, Dataset, ModelSet};
use dprost::mesh::read_ply;
use std::path::Path;

fn tiny() -> Dataset {
    Dataset::open(&support::fixture("bop_tiny")).expect("open bop_tiny")
}

#[test]
fn models_info_models_and_radius() {
    let ds = tiny();
    assert_eq!(ds.object_ids(), vec![1, 2]);
    let duck = ds.model_info(1).unwrap();
    assert!((duck.diameter - 134.4003941752571).abs() < 1e-12);
    assert!(!duck.is_symmetric());
    let block = ds.model_info(2).unwrap();
    assert_eq!(block.symmetries_discrete.len(), 3);
    assert!(block.is_symmetric());
    // golden.json: radius_max_vertex_norm and n_vertices.
    assert!((ds.radius(1).unwrap() - 69.20611150398358).abs() < 1e-5);
    assert!((ds.radius(2).unwrap() - 35.0).abs() < 1e-5);
    let m1 = ds.model(1, ModelSet::Models).unwrap();
    assert_eq!(m1.vertices.len(), 2108);
    assert_eq!(m1.faces.len(), 4212);
    assert_eq!(m1.normals.as_ref().map(Vec::len), Some(2108));
    assert_eq!(m1.colors.as_ref().map(Vec::len), Some(2108));
    assert_eq!(ds.model(2, ModelSet::Models).unwrap().vertices.len(), 822);
    // Cached: the same Arc comes back; models_eval is an identical copy read from its own folder.
    assert!(std::sync::Arc::ptr_eq(&m1, &ds.model(1, ModelSet::Models).unwrap()));
    let e1 = ds.model(1, ModelSet::ModelsEval).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&m1, &e1));
    assert_eq!(*m1, *e1);
    assert_eq!(ds.cameras().get("camera.json").map(|c| (c.width, c.height)), Some((640, 480)));
}

#[test]
fn unknown_object_is_a_clear_error() {
    let ds = tiny();
    let err = support::error_of(ds.model_info(7).unwrap_err(), "data");
    assert!(err.contains("object 7") && err.contains("models_info.json"), "{err}");
    assert!(ds.model(7, ModelSet::Models).is_err());
}

#[test]
fn a_split_is_a_folder_of_scenes_under_a_plain_name() {
    let ds = tiny();
    for name in ["..", ".", "", "/", "test/..", "nonexist"] {
        let err = support::error_of(ds.split(name).map(drop).expect_err(name), "data");
        assert!(
            err.contains(&format!("split '{name}' does not exist (splits here: [\"test\", \"train\"])")),
            "{err}"
        );
    }
    let err = support::error_of(ds.split("models").map(drop).expect_err("models"), "data");
    assert!(err.contains("split 'models' holds no scene (a folder with a numeric name"), "{err}");
}

#[test]
fn test_split_scenes_instances_and_camera() {
    let ds = tiny();
    let test = ds.split("test").unwrap();
    assert_eq!(test.name(), "test");
    assert_eq!(test.scene_ids(), &[2]);
    let inst = test.instances().unwrap();
    assert_eq!(inst.len(), 8);
    let i = &inst[1];
    assert_eq!((i.scene_id, i.im_id, i.gt_id, i.obj_id), (2, 0, 1, 2));
    assert!((i.info.as_ref().unwrap().visib_fract - 0.6139044072004965).abs() < 1e-15);
    assert!((i.pose.t.z - 659.7834663725275).abs() < 1e-12);
    assert!((i.pose.r[(0, 1)] - (-0.3377841213066698)).abs() < 1e-15);
    let scene = test.scene(2).unwrap();
    assert_eq!(scene.id(), 2);
    assert_eq!(scene.image_ids(), vec![0, 1, 2, 3]);
    let k = scene.intrinsics(3).unwrap();
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (585.0, 578.0, 330.4, 236.2));
    assert_eq!(scene.depth_scale(0).unwrap(), 1.0);
    assert!(scene.instances(9).is_err());
    assert!(test.scene(5).is_err());
    let train = ds.split("train").unwrap();
    assert_eq!(train.scene_ids(), &[1]);
    assert_eq!(train.instances().unwrap().len(), 24);
    assert_eq!(ds.targets(None).unwrap().len(), 8);
}

#[test]
fn images_depth_and_masks_agree_with_gt_info() {
    let ds = tiny();
    let scene = ds.split("test").unwrap().scene(2).unwrap();
    for im_id in scene.image_ids() {
        let rgb = scene.rgb(im_id).unwrap();
        assert_eq!(rgb.dimensions(), (640, 480));
        let depth = scene.depth_mm(im_id).unwrap();
        let infos = scene.gt_info(im_id).unwrap();
        let mut any_visible = vec![false; 640 * 480];
        for (gt_id, info) in infos.iter().enumerate() {
            let visib = scene.mask(im_id, gt_id as u32, true).unwrap();
            let full = scene.mask(im_id, gt_id as u32, false).unwrap();
            assert!(visib.pixels().all(|p| p[0] == 0 || p[0] == 255));
            let n_visib = visib.pixels().filter(|p| p[0] > 0).count() as u64;
            assert_eq!(n_visib, info.px_count_visib, "image {im_id} gt {gt_id}");
            // The visible mask lies inside the full silhouette.
            assert!(visib.pixels().zip(full.pixels()).all(|(v, f)| v[0] == 0 || f[0] > 0));
            for (i, p) in visib.pixels().enumerate() {
                any_visible[i] |= p[0] > 0;
            }
        }
        // Depth is positive exactly on the visible objects (the fixture's depth has no background).
        for (i, d) in depth.pixels().enumerate() {
            assert_eq!(d[0] > 0.0, any_visible[i], "image {im_id} pixel {i}");
        }
    }
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn ascii_ply_with_normals_colours_uv_and_texture() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\nformat ascii 1.0\ncomment TextureFile tex.png\nelement vertex 4\n\
        property float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float texture_u\nproperty float texture_v\n\
        element face 1\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0 0 0 1 255 0 0 0 0\n3 0 0 0 0 1 0 255 0 1 0\n0 4 0 0 0 1 0 0 255 0 1\n0 0 12 0 0 1 9 9 9 1 1\n4 0 1 2 3\n";
    let mesh = read_ply(&write(dir.path(), "m.ply", text)).unwrap();
    assert_eq!(mesh.vertices, vec![[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 12.0]]);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3]]); // the quad is fanned
    assert_eq!(mesh.colors.as_ref().unwrap()[1], [0, 255, 0]);
    assert_eq!(mesh.uvs.as_ref().unwrap()[2], [0.0, 1.0]);
    assert_eq!(mesh.normals.as_ref().unwrap()[3], [0.0, 0.0, 1.0]);
    assert_eq!(mesh.texture_file.as_deref(), Some(dir.path().join("tex.png").as_path()));
    assert_eq!(mesh.radius(), 12.0);
}

#[test]
fn binary_ply_matches_its_ascii_twin() {
    let dir = tempfile::tempdir().unwrap();
    let verts: [[f32; 3]; 3] = [[1.5, -2.0, 0.25], [0.0, 3.0, -1.0], [7.0, 0.5, 2.0]];
    let mut bin =
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
        property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
            .to_vec();
    for v in &verts {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    bin.push(3);
    for i in [2i32, 0, 1] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let path = dir.path().join("b.ply");
    std::fs::write(&path, bin).unwrap();
    let mesh = read_ply(&path).unwrap();
    assert_eq!(mesh.vertices, verts.to_vec());
    assert_eq!(mesh.faces, vec![[2, 0, 1]]);
    assert!(mesh.normals.is_none() && mesh.colors.is_none() && mesh.uvs.is_none());
}

#[test]
fn ply_with_unknown_property_type_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty quad z\nend_header\n0 0 0\n";
    let path = write(dir.path(), "bad.ply", text);
    let err = support::error_of(read_ply(&path).unwrap_err(), "malformed");
    assert!(err.contains("bad.ply") && err.contains("line 6") && err.contains("quad"), "{err}");
}

#[test]
fn split_lists_in_both_forms() {
    let dir = tempfile::tempdir().unwrap();
    let deepim = write(dir.path(), "ape_test.txt", "01/000001\n01/000010\n\n02/000003\n");
    let pairs = |path: &Path, scene| -> Vec<(usize, u32, u32)> {
        read_split_list(path, scene).unwrap().iter().map(|e| (e.line, e.scene_id, e.im_id(0))).collect()
    };
    assert_eq!(pairs(&deepim, None), vec![(1, 1, 0), (2, 1, 9), (4, 2, 2)], "line, scene, image");
    let gdr = write(dir.path(), "ape.txt", "0\n000009\n12\n");
    assert_eq!(pairs(&gdr, Some(1)), vec![(1, 1, 0), (2, 1, 9), (3, 1, 12)]);
    let err = support::error_of(read_split_list(&gdr, None).unwrap_err(), "malformed");
    assert!(err.contains("ape.txt") && err.contains("line 1"), "{err}");
    let zero = write(dir.path(), "zero.txt", "01/000002\n01/000000\n");
    assert!(support::error_of(read_split_list(&zero, None).unwrap_err(), "malformed").contains("line 2"));
    let junk = write(dir.path(), "junk.txt", "01/000002\n01/x\n");
    assert!(support::error_of(read_split_list(&junk, None).unwrap_err(), "malformed").contains("line 2"));
}

#[test]
fn detections_in_both_forms() {
    let dir = tempfile::tempdir().unwrap();
    let coco = write(
        dir.path(),
        "coco.json",
        r#"[{"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [10.5, 20, 30, 40], "score": 0.9, "time": 0.1}]"#,
    );
    let d = read_detections(&coco).unwrap();
    assert_eq!(d.len(), 1);
    assert_eq!((d[0].scene_id, d[0].im_id, d[0].obj_id, d[0].score), (2, 3, 1, 0.9));
    assert_eq!((d[0].bbox.x, d[0].bbox.y, d[0].bbox.w, d[0].bbox.h), (10.5, 20.0, 30.0, 40.0));
    let gdr = write(
        dir.path(),
        "gdr.json",
        r#"{"2/3": [{"obj_id": 1, "bbox_est": [1, 2, 3, 4], "score": 0.5}, {"obj_id": 2, "bbox_est": [5, 6, 7, 8], "score": 0.25}]}"#,
    );
    let d = read_detections(&gdr).unwrap();
    assert_eq!(d.len(), 2);
    assert_eq!((d[1].scene_id, d[1].im_id, d[1].obj_id, d[1].bbox.w), (2, 3, 2, 7.0));
    let twice =
        write(dir.path(), "t.json", r#"{"2/3": [], "2/3": [{"obj_id": 1, "bbox_est": [1, 2, 3, 4]}]}"#);
    let err = support::error_of(read_detections(&twice).unwrap_err(), "malformed");
    assert!(err.contains("t.json") && err.contains("key \"2/3\" is given twice"), "{err}");
    let bad_key = write(dir.path(), "k.json", r#"{"23": [{"obj_id": 1, "bbox_est": [1, 2, 3, 4]}]}"#);
    assert!(support::error_of(read_detections(&bad_key).unwrap_err(), "malformed").contains("'23'"));
    let malformed = write(dir.path(), "m.json", "[\n{\"scene_id\": 2,\n \"image_id\": }\n]");
    let err = support::error_of(read_detections(&malformed).unwrap_err(), "malformed");
    assert!(err.contains("m.json, line 3: malformed JSON: "), "a syntax error is malformed JSON: {err}");
    let empty_box = write(
        dir.path(),
        "e.json",
        r#"[{"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [1, 2, 0, 4], "score": 0.9}]"#,
    );
    assert!(support::error_of(read_detections(&empty_box).unwrap_err(), "malformed").contains("w, h > 0"));
}

#[test]
fn an_entry_of_a_json_map_by_id_that_does_not_follow_its_schema_is_named_by_its_id_and_field() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    // Each case edits one file once, checks the error of opening the train scene, and restores the file.
    let case = |file: &str, from: &str, to: &str, expected: &str| {
        let path = root.join(file);
        let saved = std::fs::read_to_string(&path).unwrap();
        assert!(saved.contains(from), "{from}");
        std::fs::write(&path, saved.replacen(from, to, 1)).unwrap();
        let opened = Dataset::open(&root).and_then(|ds| ds.split("train")?.scene(1).map(drop));
        let err = support::error_of(opened.unwrap_err(), "malformed");
        let said = format!("{}, {expected}", path.display());
        assert!(err.contains(&said), "{said}\n{err}");
        // The line is said once, before the message; serde's own "at line … column …" is not repeated.
        assert!(!err.contains(" column "), "{err}");
        std::fs::write(&path, saved).unwrap();
    };
    let info = "models/models_info.json";
    case(info, "\"diameter\": 70.0, ", "", "line 3: bad JSON content: object 2: missing field `diameter`");
    case(
        info,
        "\"diameter\": 70.0",
        "\"diameter\": \"70 mm\"",
        "line 3: bad JSON content: object 2, field `diameter`: invalid type: string \"70 mm\", expected a number",
    );
    case(info, "\"2\": {", "\"two\": {", "line 3: bad JSON content: key \"two\": expected object id");
    case(info, "\"2\": {", "\"01\": {", "line 3: bad JSON content: object 1 is given twice (key \"01\")");
    let gt = "train/000001/scene_gt.json";
    case(
        gt,
        "\"obj_id\": 1}",
        "\"obj_id\": \"duck\"}",
        "line 2: bad JSON content: image 0, field `[0].obj_id`: expected an object id (a whole number), found \"duck\"",
    );
    case(
        gt,
        "\"cam_t_m2c\": [3.2195922386230147,",
        "\"cam_t_m2c\": [\"3.2\",",
        "line 2: bad JSON content: image 0, field `[0].cam_t_m2c`: expected 3 numbers, x y z in mm (a flat list or a \
         nested one), found [\"3.2\",",
    );
    let camera = "train/000001/scene_camera.json";
    case(
        camera,
        "[585.0, 0.0, 330.4, 0.0, 578.0, 236.2, 0.0, 0.0, 1.0]",
        "[585.0, 578.0, 330.4, 236.2]",
        "line 2: bad JSON content: image 0, field `cam_K`: expected 9 numbers, row-major 3×3 [fx, 0, cx, 0, fy, cy, \
         0, 0, 1] (a flat list or a nested one), found [585.0,578.0,330.4,236.2]",
    );
    case(
        camera,
        "\"depth_scale\": 1.0",
        "\"depth_scale\": \"1\"",
        "line 2: bad JSON content: image 0, field `depth_scale`: invalid type: string \"1\", expected a number",
    );
    // A file on one line (as `json.dump` without indent writes it) has its entry and field named all the same.
    let path = root.join(camera);
    let saved = std::fs::read_to_string(&path).unwrap();
    let one_line: serde_json::Value =
        serde_json::from_str(&saved.replacen("\"depth_scale\": 1.0", "\"depth_scale\": \"1\"", 1)).unwrap();
    std::fs::write(&path, one_line.to_string()).unwrap();
    let opened = Dataset::open(&root).and_then(|ds| ds.split("train")?.scene(1).map(drop));
    let err = support::error_of(opened.unwrap_err(), "malformed");
    let said = format!("{}, line 1: bad JSON content: image 0, field `depth_scale`: invalid", path.display());
    assert!(err.contains(&said) && !err.contains(" column "), "{err}");
    // The command line says it once, without serde's own position after it.
    let info = root.join("models/models_info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, text.replacen("\"diameter\": 70.0", "\"diameter\": null", 1)).unwrap();
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let out = root.join("out");
    let ran = support::dprost(&[
        "eval",
        "--dataset",
        root.to_str().unwrap(),
        "--estimates",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let said = format!(
        "error: {}, line 3: bad JSON content: object 2, field `diameter`: invalid type: null, expected a number\n",
        info.display()
    );
    assert_eq!((ran.code, ran.stderr.contains(&said)), (Some(4), true), "{said}\n{}", ran.stderr);
}

#[test]
fn a_detection_that_does_not_follow_its_schema_is_named_by_its_place_in_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.json");
    let entry = r#"{"scene_id": 2, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3, 4], "score": 0.9}"#;
    let bad = entry.replace("0.9", "\"high\"");
    std::fs::write(&path, format!("[\n{entry},\n{bad}\n]")).unwrap();
    let err = support::error_of(read_detections(&path).unwrap_err(), "malformed");
    let said = format!(
        "{}, line 3: bad JSON content: field `[1].score`: invalid type: string \"high\", expected a number",
        path.display()
    );
    assert!(err.contains(&said) && !err.contains(" column "), "{said}\n{err}");
}

#[test]
fn a_missing_depth_scale_is_an_error_only_where_depth_is_read() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let strip = |file: &str, field: &str| {
        let path = root.join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(field), "{file}");
        std::fs::write(&path, text.replace(field, "")).unwrap();
    };
    strip("camera.json", "  \"depth_scale\": 1.0,\n");
    strip("train/000001/scene_camera.json", ", \"depth_scale\": 1.0");
    strip("test/000002/scene_camera.json", ", \"depth_scale\": 1.0");
    // Opening the data, its cameras and the training pre-flight need no depth.
    let mut config = support::tiny_train_config();
    config.data.root = root.clone();
    let set = dprost::data::TrainingSet::open(&config.data, 0, 0.0).unwrap();
    dprost::data::check_training_images(&set, &config.data).unwrap();
    let scene = Dataset::open(&root).unwrap().split("test").unwrap().scene(2).unwrap();
    assert_eq!(scene.intrinsics(0).unwrap().fx, 585.0);
    let err = support::error_of(scene.depth_mm(0).unwrap_err(), "malformed");
    let expected =
        "test/000002/scene_camera.json: image 0: no depth_scale: reading depth/000000.png needs it";
    assert!(err.contains(expected), "{err}");
    // eval scores without VSD as before; VSD, which reads the depth images, names the field.
    let estimates = root.join("estimates/est_ar_mixed.csv");
    let out = dir.path().join("eval");
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--dataset", root.to_str().unwrap(), "--estimates"];
        args.extend([estimates.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        args.extend(extra);
        support::dprost(&args)
    };
    let ran = eval(&["--skip-vsd"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("| pooled | – | – | 52.5 | 56.2 |"), "{}", ran.stdout);
    let ran = eval(&[]);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    assert!(
        ran.stderr.contains("scene_camera.json: image ") && ran.stderr.contains("no depth_scale"),
        "{}",
        ran.stderr
    );
}

/// A copy of bop_tiny's test scene as split `numbered_from_1`, its image ids shifted by one, as BOP numbers
/// YCB-V's images (their frame numbers); only the JSON files, which give a scene its image ids.
fn with_a_split_numbered_from_1(root: &Path) {
    let (from, to) = (root.join("test/000002"), root.join("numbered_from_1/000002"));
    std::fs::create_dir_all(&to).unwrap();
    for name in ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"] {
        let text = std::fs::read_to_string(from.join(name)).unwrap();
        let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
        let shifted: serde_json::Map<String, serde_json::Value> =
            map.into_iter().map(|(k, v)| ((k.parse::<u32>().unwrap() + 1).to_string(), v)).collect();
        std::fs::write(to.join(name), serde_json::to_string(&shifted).unwrap()).unwrap();
    }
}

#[test]
fn a_frame_number_is_the_scenes_first_image_counted_from_1_however_the_split_numbers_its_images() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    with_a_split_numbered_from_1(&root);
    let ds = Dataset::open(&root).unwrap();
    let list = write(&root, "frames.txt", "02/000001\n02/000004\n");
    let lists = [dprost::bop::ListFile { path: list.clone(), scene: None }];
    let images = |split: &str| {
        let mut v: Vec<(u32, u32)> =
            dprost::bop::listed_images(&ds.split(split).unwrap(), &lists, "--list", None)
                .unwrap()
                .into_iter()
                .collect();
        v.sort();
        v
    };
    assert_eq!(images("test"), vec![(2, 0), (2, 3)], "LINEMOD's numbering: frame f is image f − 1");
    assert_eq!(images("numbered_from_1"), vec![(2, 1), (2, 4)], "YCB-V's: frame f is image f");
    let past = write(&root, "past.txt", "02/000005\n");
    let lists = [dprost::bop::ListFile { path: past, scene: None }];
    for (split, image) in [("test", 4), ("numbered_from_1", 5)] {
        let err = dprost::bop::listed_images(&ds.split(split).unwrap(), &lists, "--list", None).unwrap_err();
        let text = support::error_of(err, "data");
        assert!(text.contains(&format!("image {image} (frame 5)")) && text.contains("past.txt"), "{text}");
    }
}

#[test]
fn masks_stored_as_0_1_or_16_bit_read_as_the_same_0_255_mask() {
    let (_tmp, root) = support::copy_fixture("bop_tiny");
    let original = tiny().split("train").unwrap().scene(1).unwrap().mask(0, 0, false).unwrap();
    assert!(original.pixels().any(|p| p[0] == 255));
    let path = root.join("train/000001/mask/000000_000000.png");
    let ones = image::GrayImage::from_fn(original.width(), original.height(), |x, y| {
        image::Luma([u8::from(original.get_pixel(x, y)[0] > 0)])
    });
    let sixteen = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
        original.width(),
        original.height(),
        |x, y| image::Luma([u16::from(original.get_pixel(x, y)[0] > 0)]),
    );
    for (what, write) in [
        ("0/1 8-bit", Box::new(|| ones.save(&path).unwrap()) as Box<dyn Fn()>),
        ("0/1 16-bit", Box::new(|| sixteen.save(&path).unwrap())),
    ] {
        write();
        let ds = Dataset::open(&root).unwrap();
        let read = ds.split("train").unwrap().scene(1).unwrap().mask(0, 0, false).unwrap();
        assert_eq!(read, original, "{what}");
    }
}
