//! `model.compat = "official"` against the authors' code: the vectors `scripts/official_reference.py` made
//! by running it (their data loader, reference carving and model, seeded weights) on every case in
//! `tests/fixtures/official/` — the crop, K_crop, the rays, the initial pose, the stage-1 network output,
//! the pose after each stage and each stage's render, for boxes inside the image, across its edges, small
//! and far, and fx ≠ fy — and the carved reference.

use crate::support::official::{self, tensors, values, Weights};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use dprost::compat::{CarveGrid, CarvedColour, Compat, MeshShading};
use dprost::config::{Backbone, ModelConfig};
use dprost::geometry::zoom::zoom;
use dprost::geometry::{BBox, Intrinsics, Pose};
use dprost::mesh::read_ply;
use dprost::model::{resnet_config, Cascade, CascadeInput, Renderer};
use dprost::nn::refiner::StageNet;
use dprost::ops::projector::{Projection, VolumeStack};
use dprost::reference::{carve_with, Interp, View};
use dprost::render::PreparedMesh;
use nalgebra::{Matrix3, Vector3};

/// The authors' model of the fixtures: ResNet34, 2 stages, N_z 64, under their conventions.
fn model_config() -> ModelConfig {
    ModelConfig {
        backbone: Backbone::Resnet34,
        stages: 2,
        n_z: 64,
        compat: Compat::Official,
        ..ModelConfig::default()
    }
}

/// The reference the authors carved (`carve.safetensors`, f16 values read as f32) as a volume stack.
fn authors_volume() -> VolumeStack {
    let t = tensors("carve.safetensors");
    let f32 = |name: &str| t[name].to_dtype(DType::F32).and_then(|v| v.unsqueeze(0)).expect("volume");
    VolumeStack::new(f32("rgb"), f32("mask")).expect("volume")
}

fn json(file: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(official::dir().join(file)).expect("json")).expect("parse")
}

fn intrinsics(v: &serde_json::Value) -> Intrinsics {
    let k: Vec<f64> = v.as_array().expect("K").iter().map(|x| x.as_f64().expect("number")).collect();
    Intrinsics { fx: k[0], fy: k[4], cx: k[2], cy: k[5] }
}

/// The names of the cases in the fixture folder (`case_NAME.json`).
fn cases() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(official::dir())
        .expect("fixtures")
        .filter_map(|e| {
            let name = e.ok()?.file_name().to_string_lossy().to_string();
            Some(name.strip_prefix("case_")?.strip_suffix(".json")?.to_string())
        })
        .collect();
    names.sort();
    assert!(names.len() >= 2, "the fixtures have cases: {names:?}");
    names
}

fn assert_close(what: &str, ours: &[f64], theirs: &[f64], tol: f64) -> f64 {
    assert_eq!(ours.len(), theirs.len(), "{what}: lengths");
    let worst = ours.iter().zip(theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst <= tol, "{what}: largest difference {worst:e} > {tol:e}");
    println!("{what}: largest difference {worst:.2e}");
    worst
}

/// Intersection over union of two silhouettes.
fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// The seeded cascade of the fixtures with `renderer`, and its stage-1 network on the same weights.
fn seeded_cascade(renderer: Renderer) -> (Cascade, StageNet) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let cfg = model_config();
    let cascade = Cascade::new(vb.clone(), &cfg, 128, renderer).expect("cascade");
    let stage1 = StageNet::new(vb.pp("stage0"), &resnet_config(&cfg)).expect("stage net");
    Weights::load().fill(&varmap);
    (cascade, stage1)
}

#[test]
fn every_case_matches_the_authors_forward_pass() {
    let conv = Compat::Official.conventions();
    let renderer =
        Renderer::Volume { volume: authors_volume(), slow: false, projection: Projection::of(&conv, 0.5) };
    let (cascade, stage1) = seeded_cascade(renderer);
    for case in cases() {
        check_forward_pass(&cascade, &stage1, &format!("case_{case}"), 3, 0.0);
    }
}

/// Their mesh mode (`use_mesh`) on `mesh/case_mesh`: each stage sees the mesh rendered by pytorch3d's Phong
/// shader (background 1/255).
#[test]
fn the_mesh_mode_case_matches_the_authors_forward_pass() {
    let meta = json("mesh/case_mesh.json");
    assert_eq!(meta["weights_seed"], json("weights.json")["seed"], "the same seeded weights");
    let obj = meta["obj_id"].as_u64().expect("obj_id");
    let mesh = read_ply(&official::dir().join(format!("mesh/models/obj_{obj:06}.ply"))).expect("model");
    let radius = meta["radius"].as_f64().expect("radius");
    assert!((mesh.radius() - radius).abs() < 1e-3 * radius, "their radius is the mesh's");
    let renderer = Renderer::Mesh {
        meshes: vec![PreparedMesh::official(&mesh).expect("prepare")],
        radii: vec![radius],
        shading: MeshShading::Pytorch3dPhong,
    };
    let (cascade, stage1) = seeded_cascade(renderer);
    check_forward_pass(&cascade, &stage1, "mesh/case_mesh", 2, 1.0 / 255.0);
}

/// Compares the cascade on fixture `stem` (`.json`, `.png`, `.safetensors`) with the authors' forward pass:
/// K_crop, crop, rays, the poses, the stage-1 network output, and the first `renders` renders (a pixel is in
/// the silhouette where some channel differs from `background`).
fn check_forward_pass(cascade: &Cascade, stage1: &StageNet, stem: &str, renders: usize, background: f32) {
    let conv = Compat::Official.conventions();
    let meta = json(&format!("{stem}.json"));
    let want = tensors(&format!("{stem}.safetensors"));
    let rgb = image::open(official::dir().join(format!("{stem}.png"))).expect("png").to_rgb8();
    let k = intrinsics(&meta["K"]);
    let boxes: Vec<BBox> = meta["boxes"]
        .as_array()
        .expect("boxes")
        .iter()
        .map(|b| {
            let v: Vec<f64> = b.as_array().expect("box").iter().map(|x| x.as_f64().expect("n")).collect();
            BBox { x: v[0], y: v[1], w: v[2], h: v[3] }
        })
        .collect();
    let n = boxes.len();
    let zooms: Vec<_> = boxes.iter().map(|b| zoom(&conv, &rgb, None, &k, b, 1.1, 128)).collect();
    let pixels: Vec<i64> = values(&want["pixels"]).into_iter().map(|v| v as i64).collect();
    let at = |b: usize, planar: &[f32], channels: usize| -> Vec<f64> {
        let mut out = Vec::new();
        for c in 0..channels {
            for p in 0..pixels.len() / (2 * n) {
                let (row, col) =
                    (pixels[(b * pixels.len() / n) + 2 * p], pixels[(b * pixels.len() / n) + 2 * p + 1]);
                out.push(planar[c * 128 * 128 + row as usize * 128 + col as usize] as f64);
            }
        }
        out
    };
    let k_crop_want = values(&want["k_crop"]);
    let crop_want = values(&want["crop"]);
    let rays_want = values(&want["rays"]);
    let per = crop_want.len() / n;
    for (b, z) in zooms.iter().enumerate() {
        let what = |w: &str| format!("{stem}, box {b}: {w}");
        let kc = z.k_crop.row_major();
        // f32 rounding of theirs: relative 1e-6 of focal lengths in the thousands.
        let relative: Vec<f64> =
            kc.iter().zip(&k_crop_want[9 * b..9 * b + 9]).map(|(a, t)| (a - t) / t.abs().max(1.0)).collect();
        assert_close(&what("K_crop (relative)"), &relative, &[0.0; 9], 1e-5);
        assert_close(&what("crop"), &at(b, &z.crop, 3), &crop_want[per * b..per * (b + 1)], 1e-5);
        let rays = z.rays.as_ref().expect("official rays");
        let ours: Vec<f64> = (0..per / 3)
            .flat_map(|p| {
                let base = b * pixels.len() / n + 2 * p;
                let i = pixels[base] as usize * 128 + pixels[base + 1] as usize;
                (0..3).map(move |c| rays[3 * i + c] as f64)
            })
            .collect();
        assert_close(&what("rays"), &ours, &rays_want[per * b..per * (b + 1)], 1e-5);
    }
    let dev = Device::Cpu;
    let stack = |f: &dyn Fn(&dprost::geometry::zoom::Zoom) -> Vec<f32>, shape: &[usize]| {
        Tensor::from_vec(zooms.iter().flat_map(f).collect::<Vec<f32>>(), shape, &dev).expect("tensor")
    };
    let k3 = |k: &Intrinsics| k.row_major().map(|v| v as f32).to_vec();
    let input = CascadeInput {
        crop: stack(&|z| z.crop.clone(), &[n, 3, 128, 128]),
        k_crop: stack(&|z| k3(&z.k_crop), &[n, 3, 3]),
        k_full: stack(&|z| k3(&z.frame_k), &[n, 3, 3]),
        bbox: stack(
            &|z| [z.frame_bbox.x, z.frame_bbox.y, z.frame_bbox.w, z.frame_bbox.h].map(|v| v as f32).to_vec(),
            &[n, 4],
        ),
        obj_index: Tensor::zeros(n, DType::U32, &dev).expect("index"),
        rays: Some(stack(&|z| z.rays.clone().expect("rays"), &[n, 128, 128, 3])),
    };
    let out = cascade.forward(&input, false).expect("forward");
    let poses: Vec<(Tensor, Tensor)> =
        std::iter::once(out.initial.clone()).chain(out.stages.clone()).collect();
    for (s, (r, t)) in poses.iter().enumerate() {
        let theirs = values(&want[&format!("pose{s}")]);
        let (r, t) = (values(r), values(t));
        for b in 0..n {
            let m = &theirs[16 * b..16 * b + 16];
            let what = format!("{stem}, box {b}, pose {s}");
            let their_r: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| m[4 * i + j])).collect();
            assert_close(&format!("{what} R"), &r[9 * b..9 * b + 9], &their_r, 1e-4);
            assert_close(&format!("{what} t"), &t[3 * b..3 * b + 3], &[m[3], m[7], m[11]], 1e-4);
        }
    }
    // Stage 1's network output on [render, crop].
    let x = Tensor::cat(&[&out.renders[0], &input.crop], 1).expect("input");
    let (rot6, trans) = stage1.forward_t(&x, false).expect("stage 1");
    let ours: Vec<f64> = values(&Tensor::cat(&[&rot6, &trans], 1).expect("cat"));
    assert_close(&format!("{stem}: stage-1 network output"), &ours, &values(&want["network_stage1"]), 1e-4);
    // Each stage's render: values at the pixels and the silhouette.
    let renders: Vec<Tensor> = out
        .renders
        .iter()
        .cloned()
        .chain(std::iter::once(final_render(cascade, &input, &out)))
        .take(renders)
        .collect();
    for (s, render) in renders.iter().enumerate() {
        let theirs = values(&want[&format!("render{s}")]);
        let bits = values(&want[&format!("silhouette{s}")]);
        let all = values(render);
        for b in 0..n {
            let planar: Vec<f32> =
                all[b * 3 * 128 * 128..(b + 1) * 3 * 128 * 128].iter().map(|&v| v as f32).collect();
            let ours_sil: Vec<bool> =
                (0..128 * 128).map(|i| (0..3).any(|c| planar[c * 128 * 128 + i] != background)).collect();
            let their_sil: Vec<bool> = (0..128 * 128)
                .map(|i| (bits[(b * 128 * 128 + i) / 8] as u8 >> (7 - i % 8)) & 1 == 1)
                .collect();
            let score = iou(&ours_sil, &their_sil);
            assert!(score >= 0.99, "{stem}, box {b}, render {s}: silhouette IoU {score}");
            println!("{stem}, box {b}, render {s}: silhouette IoU {score:.4}");
            let ours = at(b, &planar, 3);
            let mismatched = ours
                .iter()
                .zip(&theirs[per * b..per * (b + 1)])
                .filter(|(a, t)| (*a - *t).abs() > 1e-3)
                .count();
            assert!(
                mismatched * 100 <= ours.len(),
                "{stem}, box {b}, render {s}: {mismatched} of {} values differ",
                ours.len()
            );
        }
    }
}

/// The render at the last stage's pose (the authors' code renders it for its pictures).
fn final_render(cascade: &Cascade, input: &CascadeInput, out: &dprost::model::CascadeOutput) -> Tensor {
    let (r, t) = out.stages.last().expect("stages");
    cascade.render(input, &out.rays, r, t).expect("render")
}

#[test]
fn one_stage_network_matches_the_authors_on_a_seeded_input() {
    let weights = Weights::load();
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = StageNet::new(vb.pp("stage0"), &resnet_config(&model_config())).expect("net");
    weights.fill(&varmap);
    let x = official::seeded("input", 2 * 6 * 128 * 128, 0.5, 0.5, weights.seed);
    let x = Tensor::from_vec(x, (2, 6, 128, 128), &Device::Cpu).expect("input");
    let (rot6, trans) = net.forward_t(&x, false).expect("forward");
    let ours = values(&Tensor::cat(&[&rot6, &trans], 1).expect("cat"));
    let theirs = values(&tensors("network.safetensors")["output"]);
    assert_close("network output", &ours, &theirs, 1e-4);
}

#[test]
fn official_carving_matches_the_authors_reference() {
    let meta = json("carve.json");
    let k = intrinsics(&meta["K"]);
    let radius = meta["radius"].as_f64().expect("radius");
    let size = meta["size"].as_u64().expect("size") as usize;
    let conv = Compat::Official.conventions();
    let views: Vec<View> = meta["views"]
        .as_array()
        .expect("views")
        .iter()
        .map(|v| {
            let open =
                |key: &str| image::open(official::dir().join(v[key].as_str().expect("path"))).expect("png");
            let num = |key: &str| -> Vec<f64> {
                v[key].as_array().expect(key).iter().map(|x| x.as_f64().expect("n")).collect()
            };
            let (r, t, b) = (num("R"), num("t"), num("bbox_obj"));
            let pose = Pose { r: Matrix3::from_row_slice(&r), t: Vector3::new(t[0], t[1], t[2]) };
            let bbox = BBox { x: b[0], y: b[1], w: b[2], h: b[3] };
            View::zoomed_with(
                &conv,
                &open("image").to_rgb8(),
                &open("mask").to_luma8(),
                &bbox,
                &k,
                pose,
                size,
            )
        })
        .collect();
    let ours = carve_with(&views, radius, size, Interp::Bilinear, CarveGrid::LowerCorners, CarvedColour::Sum)
        .expect("carve");
    let theirs = tensors("carve.safetensors");
    let (mask, rgb) = (values(&theirs["mask"]), values(&theirs["rgb"]));
    let a: Vec<bool> = ours.mask.iter().map(|&m| m >= 0.5).collect();
    let b: Vec<bool> = mask.iter().map(|&m| m >= 0.5).collect();
    let score = iou(&a, &b);
    assert!(score >= 0.99, "carved mask IoU {score}");
    println!("carved mask IoU {score:.4}");
    assert!(a.iter().filter(|&&x| x).count() > 1000, "the reference is not empty");
    // f16 storage: values agree to its precision.
    let ours_rgb: Vec<f64> = ours.rgb.iter().map(|&v| v as f64).collect();
    assert_close("carved mask", &ours.mask.iter().map(|&v| v as f64).collect::<Vec<_>>(), &mask, 2e-3);
    assert_close("carved rgb (summed over 8 views)", &ours_rgb, &rgb, 1e-2);
}
