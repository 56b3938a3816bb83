//! The authors' mesh mode against their renderer: `scripts/official_mesh_reference.py` rendered the models in
//! `tests/fixtures/official/mesh/models` (one vertex-coloured, one UV-textured) through their `MeshesLoader`
//! and `camera_update` (pytorch3d's `HardPhongShader`) at known K_crop and poses, centred, off-centre, across
//! the crop's edge, near and far, and with fx ≠ fy.

use crate::support::official::{self, tensors};
use dprost::geometry::{Intrinsics, Pose};
use dprost::mesh::read_ply;
use dprost::render::{render_phong, Phong, PreparedMesh, RenderTarget};
use nalgebra::{Matrix3, Vector3};

fn cases() -> serde_json::Value {
    let path = official::dir().join("mesh/cases.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("cases.json")).expect("parse")
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    let flat = |x: &serde_json::Value| -> Vec<f64> {
        match x.as_array() {
            Some(a) => a.iter().map(|y| y.as_f64().expect("number")).collect(),
            None => vec![x.as_f64().expect("number")],
        }
    };
    v.as_array().expect("array").iter().flat_map(flat).collect()
}

/// Every case: the silhouette's IoU with pytorch3d's is at least 0.99 (1.0 is measured), and every pixel's
/// RGB is within 1e-4 of theirs, the background (their white / 255) included.
#[test]
fn phong_renders_match_the_authors_renderer() {
    let spec = cases();
    let size = spec["size"].as_u64().expect("size") as usize;
    let t = tensors("mesh/cases.safetensors");
    let models = official::dir().join("mesh/models");
    for case in spec["cases"].as_array().expect("cases") {
        let name = case["name"].as_str().expect("name");
        let obj = case["obj_id"].as_u64().expect("obj_id");
        let radius = spec["radius"][obj.to_string()].as_f64().expect("radius");
        let mesh = read_ply(&models.join(format!("obj_{obj:06}.ply"))).expect("model");
        let prepared = PreparedMesh::official(&mesh).expect("prepare");
        let k = numbers(&case["k_crop"]);
        let r = numbers(&case["r"]);
        let tr = numbers(&case["t"]);
        let pose = Pose { r: Matrix3::from_row_slice(&r), t: Vector3::new(tr[0], tr[1], tr[2]) * radius };
        let target = RenderTarget {
            width: size,
            height: size,
            k: Intrinsics { fx: k[0], fy: k[4], cx: k[2], cy: k[5] },
        };
        let frame = render_phong(&(&prepared, pose, 1), &target, &Phong::official(radius));
        let want_rgb: Vec<f32> =
            t[&format!("{name}.rgb")].flatten_all().and_then(|v| v.to_vec1()).expect("rgb");
        let want_mask: Vec<u8> =
            t[&format!("{name}.mask")].flatten_all().and_then(|v| v.to_vec1()).expect("mask");
        let (mut both, mut either, mut worst) = (0usize, 0usize, 0f32);
        for i in 0..size * size {
            let (ours, theirs) = (frame.instance[i] != 0, want_mask[i] != 0);
            both += (ours && theirs) as usize;
            either += (ours || theirs) as usize;
            if ours == theirs {
                for c in 0..3 {
                    worst = worst.max((frame.rgb[i][c] - want_rgb[3 * i + c]).abs());
                }
            }
        }
        let iou = both as f64 / either as f64;
        println!("{name}: IoU {iou:.4} ({both}/{either}), largest RGB difference {worst:.2e}");
        assert!(iou >= 0.99, "{name}: silhouette IoU {iou}");
        assert!(worst <= 1e-4, "{name}: RGB differs by {worst}");
    }
}

/// The textured model's vertex colours are the ones their loader reads from the texture shrunk from 2048² to
/// 1024² by Pillow's bicubic resize, to the level.
#[test]
fn texture_colours_are_the_authors_loader_s() {
    let mesh = read_ply(&official::dir().join("mesh/models/obj_000002.ply")).expect("model");
    let ours = PreparedMesh::official(&mesh).expect("prepare");
    let theirs: Vec<f32> = tensors("mesh/cases.safetensors")["obj2.vertex_colors"]
        .flatten_all()
        .and_then(|v| v.to_vec1())
        .expect("colours");
    let ours: Vec<f32> = ours.vertex_colors().iter().flatten().map(|c| c * 255.0).collect();
    assert_eq!(ours.len(), theirs.len());
    let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "vertex colours differ by {worst} levels");
}
