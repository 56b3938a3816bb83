//! The rasteriser against the independent renderer of `tests/fixtures/bop_tiny` (OpenGL masks at known
//! poses and intrinsics), the BOP toolkit's `scene_gt_info` numbers, and analytic cases.

use crate::support;

use dprost::bop::format::{SceneCamera, SceneGt, SceneGtInfo};
use dprost::geometry::{Intrinsics, Pose};
use dprost::mesh::{read_ply, Mesh};
use dprost::render::{render, render_depth, Light, PreparedMesh, RenderTarget};
use dprost::synth::gtinfo::instance_gt;
use dprost::util::fs::read_json;
use std::collections::BTreeMap;
use std::path::Path;

fn fixture_meshes() -> BTreeMap<u32, PreparedMesh> {
    let dir = support::fixture("bop_tiny").join("models");
    [1u32, 2]
        .into_iter()
        .map(|id| {
            let mesh = read_ply(&dir.join(format!("obj_{id:06}.ply"))).expect("fixture model");
            (id, PreparedMesh::new(&mesh).expect("prepare"))
        })
        .collect()
}

fn read_mask(path: &Path) -> Vec<bool> {
    image::open(path).expect("mask png").to_luma8().pixels().map(|p| p[0] > 127).collect()
}

fn read_depth_mm(path: &Path, scale: f64) -> Vec<f32> {
    let img = image::open(path).expect("depth png").to_luma16();
    img.pixels().map(|p| (p[0] as f64 * scale) as f32).collect()
}

/// For every instance of the fixture's train and test scenes: IoU of our mask with the OpenGL one, and
/// our `scene_gt_info` against the toolkit's.
#[test]
fn masks_and_gt_info_match_the_independent_renderer() {
    let meshes = fixture_meshes();
    let root = support::fixture("bop_tiny");
    let (mut checked, mut min_iou, mut max_visib_diff) = (0, 1.0f64, 0usize);
    for scene in ["train/000001", "test/000002"] {
        let dir = root.join(scene);
        let gt: SceneGt = read_json(&dir.join("scene_gt.json")).expect("scene_gt");
        let info: SceneGtInfo = read_json(&dir.join("scene_gt_info.json")).expect("scene_gt_info");
        let cams: SceneCamera = read_json(&dir.join("scene_camera.json")).expect("scene_camera");
        for (&im, insts) in &gt {
            let cam = &cams[&im];
            let k = Intrinsics::from_row_major(&cam.cam_K);
            let depth =
                read_depth_mm(&dir.join(format!("depth/{im:06}.png")), cam.depth_scale.expect("depth_scale"));
            for (gt_id, inst) in insts.iter().enumerate() {
                let pose = Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c);
                let ours = instance_gt(&meshes[&inst.obj_id], &pose, &k, 640, 480, &depth);
                let theirs = read_mask(&dir.join(format!("mask/{im:06}_{gt_id:06}.png")));
                let inter = ours.mask.iter().zip(&theirs).filter(|(a, b)| **a && **b).count() as f64;
                let union = ours.mask.iter().zip(&theirs).filter(|(a, b)| **a || **b).count() as f64;
                let iou = inter / union;
                assert!(iou >= 0.99, "{scene} im {im} gt {gt_id}: IoU {iou}");
                min_iou = min_iou.min(iou);
                let visib = read_mask(&dir.join(format!("mask_visib/{im:06}_{gt_id:06}.png")));
                let diff = ours.mask_visib.iter().zip(&visib).filter(|(a, b)| a != b).count();
                assert!(diff <= 3, "{scene} im {im} gt {gt_id}: {diff} mask_visib pixels differ");
                max_visib_diff = max_visib_diff.max(diff);
                let want = &info[&im][gt_id];
                let got = &ours.info;
                let near = |a: u64, b: u64| (a as i64 - b as i64).abs() <= 2;
                assert!(
                    near(got.px_count_all, want.px_count_all),
                    "{scene} {im} {gt_id}: {got:?} vs {want:?}"
                );
                assert!(
                    near(got.px_count_visib, want.px_count_visib),
                    "{scene} {im} {gt_id}: {got:?} vs {want:?}"
                );
                assert!(
                    near(got.px_count_valid, want.px_count_valid),
                    "{scene} {im} {gt_id}: {got:?} vs {want:?}"
                );
                for j in 0..4 {
                    assert!(
                        (got.bbox_obj[j] - want.bbox_obj[j]).abs() <= 1.0,
                        "{scene} {im} {gt_id} bbox_obj"
                    );
                    assert!(
                        (got.bbox_visib[j] - want.bbox_visib[j]).abs() <= 1.0,
                        "{scene} {im} {gt_id} bbox_visib"
                    );
                }
                assert!((got.visib_fract - want.visib_fract).abs() < 0.005);
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 32);
    eprintln!("32 instances: min mask IoU {min_iou:.5}, at most {max_visib_diff} mask_visib pixels differ");
}

fn quad(z: f32, half: f32) -> Mesh {
    Mesh {
        vertices: vec![[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]],
        colors: Some(vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]]),
        faces: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    }
}

/// A square facing the camera covers exactly the pixels whose centres project inside it; each pixel is
/// covered once (shared diagonal), depth is exact, and the nearer of two overlapping squares wins.
#[test]
fn analytic_square_coverage_depth_and_occlusion() {
    let k = Intrinsics { fx: 100.0, fy: 100.0, cx: 16.0, cy: 16.0 };
    let target = RenderTarget { width: 32, height: 32, k };
    // At z = 100 mm, x ∈ [−50, 50] mm maps to u ∈ [−34, 66]: clipped; use a 10 mm half-size → u ∈ [6, 26].
    let near = PreparedMesh::new(&quad(0.0, 10.0)).expect("mesh");
    let far = PreparedMesh::new(&quad(0.0, 14.0)).expect("mesh");
    let pose = |z: f64| Pose { t: nalgebra::Vector3::new(0.0, 0.0, z), ..Pose::identity() };
    let f = render_depth(&[(&near, pose(100.0), 7), (&far, pose(200.0), 9)], &target);
    for row in 0..32 {
        for col in 0..32 {
            let (u, v) = (col as f64 + 0.5, row as f64 + 0.5);
            let i = row * 32 + col;
            let in_near = (6.0..26.0).contains(&u) && (6.0..26.0).contains(&v);
            // The far square spans 14 mm · 100 / 200 = 7 px about the centre: [9, 23).
            let in_far = (9.0..23.0).contains(&u) && (9.0..23.0).contains(&v);
            let (want_id, want_z) = if in_near {
                (7, 100.0)
            } else if in_far {
                (9, 200.0)
            } else {
                (0, 0.0)
            };
            assert_eq!(f.instance[i], want_id, "pixel ({col}, {row})");
            assert!((f.depth[i] - want_z).abs() < 1e-3, "pixel ({col}, {row}): {}", f.depth[i]);
        }
    }
}

/// Perspective-correct interpolation: on a plane tilted in depth, colour at a pixel equals the colour of
/// the 3-D point its ray hits (screen-linear interpolation would not).
#[test]
fn colour_interpolation_is_perspective_correct() {
    let mesh = Mesh {
        vertices: vec![[-50.0, -50.0, 0.0], [50.0, -50.0, 100.0], [50.0, 50.0, 100.0], [-50.0, 50.0, 0.0]],
        colors: Some(vec![[0, 0, 0], [255, 0, 0], [255, 0, 0], [0, 0, 0]]),
        faces: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    };
    let prepared = PreparedMesh::new(&mesh).expect("mesh");
    let k = Intrinsics { fx: 200.0, fy: 200.0, cx: 32.0, cy: 32.0 };
    let target = RenderTarget { width: 64, height: 64, k };
    let pose = Pose { t: nalgebra::Vector3::new(0.0, 0.0, 200.0), ..Pose::identity() };
    let light = Light { ambient: [1.0; 3], diffuse: [0.0; 3], ..Light::default() };
    let frame = render(&[(&prepared, pose, 1)], &target, &light);
    let mut checked = 0;
    for col in 0..64 {
        let i = 32 * 64 + col;
        if frame.instance[i] == 0 {
            continue;
        }
        // Ray x/z = (u − cx)/fx hits the plane z_cam = 200 + (x + 50), i.e. x = 250·a/(1 − a).
        let a = (col as f64 + 0.5 - 32.0) / 200.0;
        let x = 250.0 * a / (1.0 - a);
        let want_red = (x + 50.0) / 100.0;
        let want_z = 250.0 + x;
        assert!(
            (frame.rgb[i][0] as f64 - want_red).abs() < 1e-3,
            "col {col}: {} vs {want_red}",
            frame.rgb[i][0]
        );
        assert!((frame.depth[i] as f64 - want_z).abs() < 1e-2, "col {col}");
        checked += 1;
    }
    assert!(checked > 20);
}

/// A triangle crossing the camera plane is clipped, not dropped or wrapped around: a floor plane that
/// extends behind the camera still covers the lower half of the image.
#[test]
fn near_plane_clipping_keeps_the_visible_part() {
    let mesh = quad(0.0, 5000.0);
    let prepared = PreparedMesh::new(&mesh).expect("mesh");
    // Floor 100 mm below the camera (y down): rotate the quad's normal to −y.
    let r = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    let pose = Pose { r, t: nalgebra::Vector3::new(0.0, 100.0, 0.0) };
    let k = Intrinsics { fx: 50.0, fy: 50.0, cx: 16.0, cy: 16.0 };
    let f = render_depth(&[(&prepared, pose, 1)], &RenderTarget { width: 32, height: 32, k });
    for row in 0..32 {
        for col in 0..32 {
            let v = row as f64 + 0.5 - 16.0;
            // Ray hits y = 100 at z = 100·fy/v, inside the 5 m floor when z < 5000.
            let hit = v > 0.0 && 100.0 * 50.0 / v < 5000.0;
            assert_eq!(f.instance[row * 32 + col] == 1, hit, "pixel ({col}, {row})");
            if hit {
                let z = 100.0 * 50.0 / v;
                assert!((f.depth[row * 32 + col] as f64 - z).abs() < 1e-3 * z);
            }
        }
    }
}
