//! The pre-flight's cost: the header check of every image a training run reads, on the demo data (its 600
//! training images; `dprost synth --demo` makes them in data/demo) and on a BOP-sized listing (50,000
//! PBR-like JPEG images in 50 scenes of 1,000, as LM's `train_pbr`). Baselines in the same run: decoding
//! every demo image in full (what the header check avoids), and one `stat` per file of the listing (the
//! floor of any check that looks at every file).

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use dprost::bop::check::{check_images, ImageCheck};
use dprost::bop::Dataset;
use dprost::data::{check_training_images, TrainingSet};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::Path;

const SCENES: u32 = 50;
const PER_SCENE: u32 = 1000;

/// Writes a BOP dataset of one object whose `train_pbr` split holds SCENES × PER_SCENE copies of one
/// 640×480 JPEG, with their scene JSON files.
fn write_listing(root: &Path) {
    let json = |path: &Path, value: serde_json::Value| {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, value.to_string()).unwrap();
    };
    json(
        &root.join("camera.json"),
        serde_json::json!({"cx": 325.3, "cy": 242.0, "depth_scale": 1.0, "fx": 572.4, "fy": 573.6,
                           "height": 480, "width": 640}),
    );
    let info = serde_json::json!({"diameter": 100.0, "min_x": -50.0, "min_y": -50.0, "min_z": -50.0,
                                  "size_x": 100.0, "size_y": 100.0, "size_z": 100.0});
    json(&root.join("models/models_info.json"), serde_json::json!({ "1": info }));
    let image =
        image::RgbImage::from_fn(640, 480, |x, y| image::Rgb([(x % 256) as u8, (y % 256) as u8, 128]));
    let mut jpeg = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg).unwrap();
    let k = [572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0];
    for scene in 0..SCENES {
        let dir = root.join(format!("train_pbr/{scene:06}"));
        std::fs::create_dir_all(dir.join("rgb")).unwrap();
        let (mut gt, mut cam) = (BTreeMap::new(), BTreeMap::new());
        for im in 0..PER_SCENE {
            std::fs::write(dir.join(format!("rgb/{im:06}.jpg")), &jpeg).unwrap();
            let pose = serde_json::json!({"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 800],
                                          "obj_id": 1});
            gt.insert(im.to_string(), serde_json::json!([pose]));
            cam.insert(im.to_string(), serde_json::json!({"cam_K": k, "depth_scale": 1.0}));
        }
        json(&dir.join("scene_gt.json"), serde_json::to_value(gt).unwrap());
        json(&dir.join("scene_camera.json"), serde_json::to_value(cam).unwrap());
    }
}

fn demo() {
    let config = match dprost::workflow::demo::demo_config(&[]) {
        Ok(c) if c.data.root.join("dprost_synth.json").is_file() => c,
        _ => {
            println!("demo data: skipped (run `dprost synth --demo` in this folder first)");
            return;
        }
    };
    let set = TrainingSet::open(&config.data, config.run.seed, config.validation.fraction).unwrap();
    let report = check_training_images(&set, &config.data).unwrap();
    let name = format!("pre-flight: the demo's {} training images", report.images);
    let check = common::measure(&name, 5, || {
        black_box(check_training_images(&set, &config.data).unwrap());
    });
    let split = set.split(dprost::data::Source::Real).unwrap();
    let mut images: Vec<(u32, u32)> =
        set.train.iter().chain(&set.validation).map(|i| (i.scene_id, i.im_id)).collect();
    images.sort_unstable();
    images.dedup();
    let decode = common::measure("baseline: decoding each of them in full", 1, || {
        for &(scene, im) in &images {
            black_box(split.scene(scene).unwrap().rgb(im).unwrap());
        }
    });
    println!("  the header check takes {:.1} % of a full decode", 100.0 * check.median_ms / decode.median_ms);
}

fn listing() {
    let dir = tempfile::tempdir().unwrap();
    write_listing(dir.path());
    let dataset = Dataset::open(dir.path()).unwrap();
    let split = dataset.split("train_pbr").unwrap();
    let images: Vec<ImageCheck> = (0..SCENES)
        .flat_map(|scene_id| {
            (0..PER_SCENE).map(move |im_id| ImageCheck { scene_id, im_id, masks: Vec::new() })
        })
        .collect();
    assert!(check_images(&dataset, &split, &images).is_empty());
    let name = format!("pre-flight: a BOP-sized listing of {} images", images.len());
    let check = common::measure(&name, 3, || {
        black_box(check_images(&dataset, &split, &images));
    });
    let stat = common::measure("baseline: one stat per file", 3, || {
        for i in &images {
            let path = dir.path().join(format!("train_pbr/{:06}/rgb/{:06}.jpg", i.scene_id, i.im_id));
            black_box(std::fs::metadata(path).unwrap());
        }
    });
    println!(
        "  {:.1} µs per image, {:.1}× the stat-only floor",
        1e3 * check.median_ms / images.len() as f64,
        check.median_ms / stat.median_ms
    );
}

fn main() {
    demo();
    listing();
}
