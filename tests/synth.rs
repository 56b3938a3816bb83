//! `dprost synth`: the procedural objects, the written dataset read back and checked for consistency,
//! determinism, the demo-data helper, and the command line's range flags.

use dprost::bop::{read_split_list, Dataset, ModelSet, Scene};
use dprost::geometry::{Intrinsics, Pose};
use dprost::mesh::read_ply;
use dprost::render::{render, Light, PreparedMesh, RenderTarget};
use dprost::synth::gtinfo::bbox;
use dprost::synth::objects::ObjectSet;
use dprost::synth::{ensure_demo_data, generate, in_train_list, SynthConfig};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A small, fast configuration: 160 × 120 with LM intrinsics scaled by 1/4.
fn small_config(seed: u64) -> SynthConfig {
    let k = dprost::synth::LM_INTRINSICS;
    SynthConfig {
        width: 160,
        height: 120,
        k: Intrinsics { fx: k.fx / 4.0, fy: k.fy / 4.0, cx: k.cx / 4.0, cy: k.cy / 4.0 },
        train_per_object: 2,
        test_per_object: 7,
        pbr_images: 3,
        pbr_per_scene: 2,
        seed,
        ..SynthConfig::default()
    }
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read_dir") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(root).expect("prefix").to_path_buf();
                out.insert(rel, std::fs::read(&path).expect("read"));
            }
        }
    }
    out
}

/// Asserts that two object sets hold the same meshes and infos, naming the first difference.
fn assert_same_objects(a: &ObjectSet, b: &ObjectSet, what: &str) {
    assert_eq!(a.ids(), b.ids(), "{what}: object ids");
    for (id, x) in &a.info {
        let y = &b.info[id];
        let (u, v) = (serde_json::to_value(x).expect("json"), serde_json::to_value(y).expect("json"));
        let close = x.symmetries_discrete == y.symmetries_discrete
            && x.symmetries_continuous == y.symmetries_continuous
            && [
                (x.diameter, y.diameter),
                (x.min_x, y.min_x),
                (x.min_y, y.min_y),
                (x.min_z, y.min_z),
                (x.size_x, y.size_x),
                (x.size_y, y.size_y),
                (x.size_z, y.size_z),
            ]
            .iter()
            .all(|(p, q)| (p - q).abs() <= 1e-9 * p.abs().max(1.0));
        assert!(close, "{what}: models_info of object {id} differs: {u} vs {v}");
    }
    for id in a.ids() {
        let (x, y) = (&a.meshes[&id], &b.meshes[&id]);
        assert!(x.vertices == y.vertices, "{what}: object {id} vertices differ");
        assert!(x.normals == y.normals, "{what}: object {id} normals differ");
        assert!(x.colors == y.colors, "{what}: object {id} colours differ");
        assert!(x.uvs == y.uvs, "{what}: object {id} texture coordinates differ");
        assert!(x.faces == y.faces, "{what}: object {id} faces differ");
    }
}

#[test]
fn builtin_objects_match_data_objects_and_their_sizes() {
    let builtin = ObjectSet::builtin();
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data").join("objects");
    let committed =
        ObjectSet::load(&dir).expect("data/objects (remake with `dprost synth --make-objects data/objects`)");
    assert_same_objects(
        &committed,
        &builtin,
        "data/objects (remake: `dprost synth --make-objects data/objects`)",
    );
    assert!(builtin.meshes.len() >= 4);
    for (id, info) in &builtin.info {
        assert!((60.0..=250.0).contains(&info.diameter), "object {id}: diameter {}", info.diameter);
        let mesh = &builtin.meshes[id];
        let colours: std::collections::BTreeSet<_> = mesh.colors.as_ref().expect("colours").iter().collect();
        assert!(colours.len() > 20, "object {id} has only {} distinct colours", colours.len());
        // models_info's box is the vertex bounding box.
        let pts = mesh.points_f64();
        let min_x = pts.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
        assert_eq!(min_x, info.min_x);
    }
    assert!(!builtin.info[&3].symmetries_discrete.is_empty());
    assert!(!builtin.info[&4].symmetries_continuous.is_empty());
    assert!(!builtin.info[&1].is_symmetric() && !builtin.info[&2].is_symmetric());
}

/// Fraction of silhouette pixels whose colour differs by more than 0.15 between two renders.
fn image_difference(mesh: &PreparedMesh, a: Pose, b: Pose) -> f64 {
    let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 64.0, cy: 64.0 };
    let target = RenderTarget { width: 128, height: 128, k };
    let light = Light::default();
    let fa = render(&[(mesh, a, 1)], &target, &light);
    let fb = render(&[(mesh, b, 1)], &target, &light);
    let mut n = 0;
    let mut differ = 0;
    for i in 0..fa.rgb.len() {
        let (ha, hb) = (fa.instance[i] != 0, fb.instance[i] != 0);
        if ha || hb {
            n += 1;
            let d = (0..3).map(|c| (fa.rgb[i][c] - fb.rgb[i][c]).abs()).fold(0.0, f32::max);
            if ha != hb || d > 0.15 {
                differ += 1;
            }
        }
    }
    differ as f64 / n as f64
}

/// The recorded symmetries hold in the images (the colouring respects them), and the asymmetric
/// objects look different under the same transformations.
#[test]
fn recorded_symmetries_hold_in_the_rendered_images() {
    let set = ObjectSet::builtin();
    let prepared: BTreeMap<u32, PreparedMesh> =
        set.meshes.iter().map(|(&id, m)| (id, PreparedMesh::new(m).expect("mesh"))).collect();
    let view =
        Pose { r: *Rotation3::from_euler_angles(0.9, 0.4, 0.3).matrix(), t: Vector3::new(0.0, 0.0, 1200.0) };
    let with = |s: Matrix3<f64>| Pose { r: view.r * s, t: view.t };
    for sym in &set.info[&3].symmetries_discrete {
        let s = Matrix3::new(sym[0], sym[1], sym[2], sym[4], sym[5], sym[6], sym[8], sym[9], sym[10]);
        let d = image_difference(&prepared[&3], view, with(s));
        assert!(d < 0.03, "box under its symmetry: {d}");
        for obj in [1, 2] {
            let d = image_difference(&prepared[&obj], view, with(s));
            assert!(d > 0.2, "object {obj} under the box's symmetry should change: {d}");
        }
    }
    let spin = *Rotation3::from_axis_angle(&Vector3::z_axis(), 0.77).matrix();
    let d = image_difference(&prepared[&4], view, with(spin));
    assert!(d < 0.03, "cylinder spun about its axis: {d}");
    let d = image_difference(&prepared[&3], view, with(spin));
    assert!(d > 0.2, "box spun by 44°: {d}");
    let flip = *Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI).matrix();
    let d = image_difference(&prepared[&4], view, with(flip));
    assert!(d > 0.2, "cylinder upside down must look different: {d}");
}

/// Checks one scene, read through the project's BOP reader: image ids, masks against scene_gt_info, depth
/// against the GT poses, and bbox_obj against the projected model vertices.
fn check_scene(scene: &Scene, set: &ObjectSet, cfg: &SynthConfig, n_images: u32) -> usize {
    let ids: Vec<u32> = (0..n_images).collect();
    assert_eq!(scene.image_ids(), ids);
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let mut instances = 0;
    for im in ids {
        let k = scene.intrinsics(im).expect("intrinsics");
        assert_eq!(k, cfg.k);
        assert_eq!(scene.depth_scale(im).expect("depth_scale"), cfg.depth_scale);
        let rgb = scene.rgb(im).expect("rgb");
        assert_eq!((rgb.width(), rgb.height()), (cfg.width, cfg.height));
        let depth: Vec<f64> = scene.depth_mm(im).expect("depth").pixels().map(|p| p[0] as f64).collect();
        let gts = scene.instances(im).expect("scene_gt");
        let infos = scene.gt_info(im).expect("scene_gt_info");
        assert_eq!(gts.len(), infos.len());
        for (gt_id, (inst, gi)) in gts.iter().zip(infos).enumerate() {
            let as_bool = |m: image::GrayImage| m.pixels().map(|p| p[0] == 255).collect::<Vec<bool>>();
            let mask = as_bool(scene.mask(im, gt_id as u32, false).expect("mask"));
            let visib = as_bool(scene.mask(im, gt_id as u32, true).expect("mask_visib"));
            let count = |m: &[bool]| m.iter().filter(|&&x| x).count() as u64;
            assert!(visib.iter().zip(&mask).all(|(v, m)| !v || *m), "mask_visib ⊄ mask");
            assert_eq!(count(&visib), gi.px_count_visib);
            assert_eq!(bbox(&visib, w), gi.bbox_visib);
            let valid = mask.iter().zip(&depth).filter(|(m, d)| **m && **d > 0.0).count() as u64;
            assert_eq!(valid, gi.px_count_valid);
            if gi.px_count_all > 0 {
                assert!((gi.visib_fract - gi.px_count_visib as f64 / gi.px_count_all as f64).abs() < 1e-12);
            }
            // bbox_obj against the projected vertices, independent of the rasteriser: the silhouette lies
            // inside the vertices' hull, so its pixel-centre box lies inside [u_min, u_max] × [v_min, v_max],
            // and reaches to within 2 px of it (thin wedges at extreme vertices may miss pixel centres).
            let pose = Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c);
            let uv: Vec<_> =
                set.meshes[&inst.obj_id].points_f64().iter().map(|p| k.project(&pose.apply(p))).collect();
            let lo = |f: fn(&nalgebra::Vector2<f64>) -> f64| uv.iter().map(f).fold(f64::INFINITY, f64::min);
            let hi =
                |f: fn(&nalgebra::Vector2<f64>) -> f64| uv.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
            let (u0, u1, v0, v1) = (lo(|q| q.x), hi(|q| q.x), lo(|q| q.y), hi(|q| q.y));
            let b = gi.bbox_obj;
            let (x0, y0, x1, y1) = (b[0], b[1], b[0] + b[2], b[1] + b[3]);
            let (px0, py0, px1, py1) =
                ((u0 - 0.5).ceil(), (v0 - 0.5).ceil(), (u1 - 0.5).floor(), (v1 - 0.5).floor());
            assert!(
                x0 >= px0 && y0 >= py0 && x1 <= px1 && y1 <= py1,
                "bbox_obj {b:?} outside the projected vertices"
            );
            assert!(
                x0 - px0 <= 2.0 && y0 - py0 <= 2.0 && px1 - x1 <= 2.0 && py1 - y1 <= 2.0,
                "bbox_obj {b:?} vs projected [{px0}, {py0}] – [{px1}, {py1}]"
            );
            let inside = u0 >= 0.0 && v0 >= 0.0 && u1 <= w as f64 && v1 <= h as f64;
            if inside {
                assert_eq!(count(&mask), gi.px_count_all);
                assert_eq!(bbox(&mask, w), gi.bbox_obj);
            } else {
                assert!(gi.px_count_all >= count(&mask));
            }
            // Visible pixels carry the object's own depth: within the radius of the object's centre depth.
            let r = set.meshes[&inst.obj_id].radius();
            for (i, _) in visib.iter().enumerate().filter(|(_, v)| **v) {
                let d = depth[i];
                assert!(
                    d == 0.0 || (d - pose.t.z).abs() <= r + 1.0,
                    "visible depth {d} vs centre {}",
                    pose.t.z
                );
            }
            instances += 1;
        }
    }
    instances
}

/// What synth writes reads back through `dprost::bop`, and its masks, depth, boxes and counts agree with
/// each other.
#[test]
fn written_dataset_reads_back_consistently() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = small_config(3);
    let set = ObjectSet::builtin();
    let summary = generate(tmp.path(), &set, &cfg).expect("generate");
    let root = tmp.path();
    assert_same_objects(&ObjectSet::load(&root.join("models")).expect("models"), &set, "models/");
    assert_same_objects(
        &ObjectSet::load(&root.join("models_eval")).expect("models_eval"),
        &set,
        "models_eval/",
    );
    let ds = Dataset::open(root).expect("open dataset");
    assert_eq!(ds.object_ids(), set.ids());
    for id in set.ids() {
        assert_eq!(ds.model(id, ModelSet::Models).expect("model").faces, set.meshes[&id].faces);
        assert!((ds.radius(id).expect("radius") - set.meshes[&id].radius()).abs() < 1e-9);
        assert_eq!(ds.model_info(id).expect("info").is_symmetric(), set.info[&id].is_symmetric());
    }
    let cam = &ds.cameras()["camera.json"];
    assert_eq!((cam.width, cam.height, cam.fx), (160, 120, cfg.k.fx));
    let mut n = 0;
    for (name, per) in [("train", cfg.train_per_object), ("test", cfg.test_per_object)] {
        let split = ds.split(name).expect("split");
        assert_eq!(split.scene_ids(), set.ids().as_slice());
        for obj in set.ids() {
            let scene = split.scene(obj).expect("scene");
            n += check_scene(&scene, &set, &cfg, per);
            for im in scene.image_ids() {
                let inst = scene.instances(im).expect("instances");
                assert!(inst[0].obj_id == obj && inst.len() == 3, "scene {obj}: object first, 2 occluders");
            }
        }
        assert_eq!(split.instances().expect("instances").len(), 3 * 4 * per as usize);
    }
    let pbr = ds.split("train_pbr").expect("train_pbr");
    assert_eq!(pbr.scene_ids(), &[0, 1]);
    n += check_scene(&pbr.scene(0).expect("scene"), &set, &cfg, 2);
    n += check_scene(&pbr.scene(1).expect("scene"), &set, &cfg, 1);
    assert_eq!(n, summary.instances.values().sum::<usize>());
    let targets = ds.targets(None).expect("targets");
    assert_eq!(targets.len(), 4 * 7);
    assert!(targets.iter().all(|t| t.obj_id == t.scene_id && t.inst_count == 1 && t.im_id < 7));
    // The 6D detection task's images: every test image, scene by scene, the images of those targets.
    let images = ds.image_targets(&root.join("test_targets_bop24.json")).expect("bop24 targets");
    let of_targets: Vec<(u32, u32)> = targets.iter().map(|t| (t.scene_id, t.im_id)).collect();
    assert_eq!(images.iter().map(|i| (i.scene_id, i.im_id)).collect::<Vec<_>>(), of_targets);
    for obj in set.ids() {
        let read = |name: String| -> Vec<(u32, u32)> {
            let entries = read_split_list(&root.join("split").join(name), None).expect("split list");
            entries.iter().map(|e| (e.scene_id, e.im_id(0))).collect()
        };
        let train = read(format!("{obj:06}_train.txt"));
        let test = read(format!("{obj:06}_test.txt"));
        let mut all: Vec<(u32, u32)> = train.iter().chain(&test).copied().collect();
        all.sort();
        assert_eq!(all, (0..7).map(|im| (obj, im)).collect::<Vec<_>>(), "lists cover the test images once");
        assert_eq!(train, vec![(obj, 6)], "15 % of 7 images: the 7th (1-based line {obj:02}/000007)");
    }
    let text = std::fs::read_to_string(root.join("split/000001_train.txt")).expect("list");
    assert_eq!(text, "01/000007\n");
    let n_train = (0..1000).filter(|&i| in_train_list(i)).count();
    assert_eq!(n_train, 150);
}

/// The same seed gives byte-identical files, also with a different thread count; another seed does not.
#[test]
fn same_seed_gives_identical_bytes() {
    let set = ObjectSet::builtin();
    let cfg = SynthConfig { train_per_object: 1, test_per_object: 1, pbr_images: 2, ..small_config(11) };
    let (a, b, c) = (
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
    );
    generate(a.path(), &set, &cfg).expect("generate a");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    pool.install(|| generate(b.path(), &set, &cfg)).expect("generate b");
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (path, bytes) in &fa {
        assert!(bytes == &fb[path], "{} differs between runs", path.display());
    }
    generate(c.path(), &set, &SynthConfig { seed: 12, ..cfg.clone() }).expect("generate c");
    let fc = files(c.path());
    let rgb = Path::new("test/000001/rgb/000000.png");
    assert_ne!(fa[rgb], fc[rgb]);
}

/// ensure_demo_data makes the set once, keeps a complete one, and remakes it for another configuration.
#[test]
fn demo_data_is_made_when_missing_and_kept_when_complete() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("demo");
    let cfg = SynthConfig { train_per_object: 1, test_per_object: 1, pbr_images: 1, ..small_config(0) };
    ensure_demo_data(&dir, &cfg, "--out").expect("make");
    let rgb = dir.join("test/000001/rgb/000000.png");
    std::fs::write(&rgb, b"sentinel").expect("write");
    ensure_demo_data(&dir, &cfg, "--out").expect("keep");
    assert_eq!(std::fs::read(&rgb).expect("read"), b"sentinel", "a complete set must not be rewritten");
    // A set an older dprost made (its marker without this version's format) is remade too.
    let marker = dir.join("dprost_synth.json");
    let mut written: serde_json::Value = serde_json::from_slice(&std::fs::read(&marker).unwrap()).unwrap();
    assert_eq!(written["format"], dprost::synth::SYNTH_FORMAT);
    written.as_object_mut().unwrap().remove("format");
    std::fs::write(&marker, serde_json::to_vec(&written).unwrap()).unwrap();
    ensure_demo_data(&dir, &cfg, "--out").expect("remake an old one");
    assert_ne!(std::fs::read(&rgb).expect("read"), b"sentinel", "an older version's set is remade");
    std::fs::write(&rgb, b"sentinel").expect("write");
    let bigger = SynthConfig { test_per_object: 2, ..cfg };
    ensure_demo_data(&dir, &bigger, "--out").expect("remake");
    assert_ne!(std::fs::read(&rgb).expect("read"), b"sentinel");
    assert!(dir.join("test/000001/rgb/000001.png").exists());
    let mesh = read_ply(&dir.join("models/obj_000001.ply")).expect("model");
    assert!(!mesh.faces.is_empty());
}

/// The camera's azimuth about the object's front (+x) and elevation above its base (xy) plane, degrees,
/// from a model-to-camera pose: the camera centre in the model frame is −Rᵀt.
fn view_angles(pose: &Pose) -> (f64, f64) {
    let c = -(pose.r.transpose() * pose.t);
    (c.y.atan2(c.x).to_degrees(), (c.z / c.norm()).asin().to_degrees())
}

#[test]
fn real_like_views_stay_within_the_configured_range() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = SynthConfig {
        train_per_object: 12,
        test_per_object: 1,
        pbr_images: 0,
        azimuth_deg: [-30.0, 10.0],
        elevation_deg: [40.0, 50.0],
        ..small_config(5)
    };
    generate(tmp.path(), &ObjectSet::builtin(), &cfg).expect("generate");
    let split = Dataset::open(tmp.path()).expect("open").split("train").expect("train");
    let (mut az_min, mut az_max) = (f64::MAX, f64::MIN);
    for obj in split.scene_ids().to_vec() {
        let scene = split.scene(obj).expect("scene");
        for im in scene.image_ids() {
            for (i, inst) in scene.instances(im).expect("instances").iter().enumerate() {
                let (az, el) = view_angles(&Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c));
                // The aim jitter (~10 mm at ≥ 600 mm) moves the angles by about a degree; occluders face the

                let (slack_az, slack_el) = if i == 0 { (2.0, 2.0) } else { (40.0, 20.0) };
                assert!(
                    (-30.0 - slack_az..=10.0 + slack_az).contains(&az),
                    "scene {obj} image {im} instance {i}: azimuth {az:.1}°"
                );
                assert!(
                    (40.0 - slack_el..=50.0 + slack_el).contains(&el),
                    "scene {obj} image {im} instance {i}: elevation {el:.1}°"
                );
                if i == 0 {
                    (az_min, az_max) = (az_min.min(az), az_max.max(az));
                }
            }
        }
    }
    assert!(az_max - az_min > 25.0, "views span only {az_min:.1}°..{az_max:.1}°");
    let bad = SynthConfig { azimuth_deg: [10.0, -10.0], ..small_config(5) };
    let err = generate(&tmp.path().join("bad"), &ObjectSet::builtin(), &bad).expect_err("reversed range");
    assert!(err.to_string().contains("azimuth_deg"), "{err}");
}

#[test]
fn cli_takes_a_negative_azimuth_after_a_space() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["synth", "--out", out.to_str().unwrap(), "--train", "1", "--test", "1", "--pbr", "0"])
        .args(["--azimuth", "-45,45"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let written: SynthConfig =
        serde_json::from_slice(&std::fs::read(out.join("dprost_synth.json")).unwrap()).unwrap();
    assert_eq!(written.azimuth_deg, [-45.0, 45.0]);
}

#[test]
fn a_bad_flag_value_is_refused_naming_the_flag_and_what_it_takes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let file = dir.path().join("file.txt");
    std::fs::write(&file, "mine").unwrap();
    let (out, file) = (out.to_str().unwrap(), file.to_str().unwrap());
    let missing = dir.path().join("none");
    for (args, says) in [
        (vec!["--azimuth", "0,400"], "'--azimuth <AZIMUTH>': needs MIN ≤ MAX spanning at most 360"),
        (vec!["--azimuth", "10,-10"], "'--azimuth <AZIMUTH>': needs MIN ≤ MAX"),
        (vec!["--elevation", "-5,10"], "'--elevation <ELEVATION>': needs 0 ≤ MIN ≤ MAX ≤ 90"),
        (vec!["--elevation", "20"], "'--elevation <ELEVATION>': expected MIN,MAX"),
        (vec!["--train", "200000"], "'--train <TRAIN>': 200000 is above the bound 100000"),
        (vec!["--test", "-1"], "'--test <TEST>': \"-1\" is not a count of images"),
        (vec!["--pbr", "2000000"], "'--pbr <PBR>': 2000000 is above the bound 1000000"),
        (vec!["--objects", missing.to_str().unwrap()], "--objects "),
    ] {
        let ran = synth(&[&["--out", out], &args[..]].concat());
        assert!(ran.code == Some(2) || ran.code == Some(3), "{args:?}: {}", ran.stderr);
        assert!(ran.stderr.contains(says), "{args:?}: {}", ran.stderr);
        assert!(!ran.stderr.contains("synth config") && !ran.stderr.contains("_deg"), "{}", ran.stderr);
    }
    let ran = synth(&["--out", file, "--train", "1", "--test", "0", "--pbr", "0"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains(&format!("--out: {file} is a file, not a folder")), "{}", ran.stderr);
    assert!(!std::path::Path::new(out).exists(), "nothing made");
}

/// `dprost synth ARGS`.
fn synth(args: &[&str]) -> crate::support::Ran {
    crate::support::dprost(&[&["synth"], args].concat())
}

#[test]
fn make_objects_refuses_to_replace_a_users_files_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("obj_000001.ply");
    std::fs::write(&ply, "mine").unwrap();
    let ran = synth(&["--make-objects", dir.path().to_str().unwrap()]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    let text = format!(
        "--make-objects: {} already exists: choose a new or empty folder, or pass --force to replace it",
        ply.display()
    );
    assert!(ran.stderr.contains(&text), "{}", ran.stderr);
    assert_eq!(std::fs::read_to_string(&ply).unwrap(), "mine");
    assert!(!dir.path().join("models_info.json").exists(), "nothing written");
    for flag in [["--seed", "3"], ["--train", "2"], ["--azimuth", "0,90"]] {
        let ran = synth(&["--make-objects", dir.path().to_str().unwrap(), flag[0], flag[1]]);
        assert_eq!(ran.code, Some(2), "{}", ran.stderr);
        assert!(ran.stderr.contains("cannot be used with") && ran.stderr.contains(flag[0]), "{}", ran.stderr);
    }
    let ran = synth(&["--make-objects", dir.path().to_str().unwrap(), "--force"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert_eq!(ObjectSet::load(dir.path()).unwrap().ids(), [1, 2, 3, 4]);
}

#[test]
fn force_into_a_bop_dataset_leaves_one_that_agrees_with_itself() {
    let (_dir, root) = crate::support::copy_fixture("bop_tiny");
    let ran =
        synth(&["--out", root.to_str().unwrap(), "--train", "1", "--test", "2", "--pbr", "1", "--force"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.object_ids(), [1, 2, 3, 4], "the fixture's models are replaced");
    for (split, images) in [("train", 1), ("test", 2), ("train_pbr", 1)] {
        for scene in std::fs::read_dir(root.join(split)).unwrap() {
            let scene = scene.unwrap().path();
            let gt: BTreeMap<String, serde_json::Value> =
                serde_json::from_slice(&std::fs::read(scene.join("scene_gt.json")).unwrap()).unwrap();
            assert_eq!(gt.len(), images, "{}", scene.display());
            for sub in ["rgb", "depth"] {
                assert_eq!(
                    std::fs::read_dir(scene.join(sub)).unwrap().count(),
                    images,
                    "{}/{sub}",
                    scene.display()
                );
            }
            let masks = std::fs::read_dir(scene.join("mask")).unwrap().count();
            let instances: usize = gt.values().map(|v| v.as_array().unwrap().len()).sum();
            assert_eq!(masks, instances, "{}: a mask per instance, no old one", scene.display());
        }
    }
    assert!(
        root.join("README.md").is_file() && root.join("estimates").is_dir(),
        "files synth does not write stay"
    );
}

#[test]
fn counts_that_make_a_dataset_without_images_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let ran = synth(&["--out", out.to_str().unwrap(), "--train", "0", "--test", "0", "--pbr", "0"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(
        ran.stderr.contains("error: --train, --test, --pbr: all are 0, which makes a dataset without images"),
        "{}",
        ran.stderr
    );
    assert!(!out.exists());
    let ran = synth(&["--out", out.to_str().unwrap(), "--train", "0", "--test", "1", "--pbr", "0"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(
        ran.stdout.contains(" train:      0 images\n") && !ran.stdout.contains("visib_fract 0.000"),
        "{}",
        ran.stdout
    );
    let warned = "with 1 test images an object (--test), the 15 % training lists";
    assert!(ran.stderr.contains(warned) && ran.stderr.contains("--test 7 or more"), "{}", ran.stderr);
    let ran = synth(&["--out", out.to_str().unwrap(), "--train", "0", "--test", "7", "--pbr", "0"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(!ran.stderr.contains("training lists"), "{}", ran.stderr);
    let list = std::fs::read_to_string(out.join("split/000001_train.txt")).unwrap();
    assert_eq!(list, "01/000007\n", "--test 7 gives each training list one image");
}
