//! Grid generator: geometry at the GT pose, depth-slab coverage, boxes off the image, gradients in R and t.

use crate::support;
use support::values;

use candle_core::{DType, Device, Tensor};
use dprost::ops::grid::{depth_steps, object_grid, object_grid_slow, rays};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Crop intrinsics [fx, fy, cx, cy, skew]: an ordinary crop, one of a box far off the image's left/top
/// edge (principal point far outside the crop), and one with a small skew.
const CROPS: [[f64; 5]; 3] =
    [[512.0, 515.0, 40.0, 30.0, 0.0], [300.0, 290.0, 250.0, -180.0, 0.0], [700.0, 680.0, -20.0, 70.0, 1.5]];

fn k_tensor(crops: &[[f64; 5]]) -> Tensor {
    let v: Vec<f64> =
        crops.iter().flat_map(|&[fx, fy, cx, cy, s]| [fx, s, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]).collect();
    Tensor::from_vec(v, (crops.len(), 3, 3), &Device::Cpu).unwrap()
}

fn random_pose(rng: &mut ChaCha8Rng) -> (Matrix3<f64>, Vector3<f64>) {
    let axis =
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    let r = Rotation3::from_scaled_axis(axis * 2.0).into_inner();
    let t =
        Vector3::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(6.0..12.0));
    (r, t)
}

fn pose_tensors(poses: &[(Matrix3<f64>, Vector3<f64>)]) -> (Tensor, Tensor) {
    let r: Vec<f64> = poses.iter().flat_map(|(r, _)| r.transpose().as_slice().to_vec()).collect(); // row-major
    let t: Vec<f64> = poses.iter().flat_map(|(_, t)| t.as_slice().to_vec()).collect();
    let b = poses.len();
    (
        Tensor::from_vec(r, (b, 3, 3), &Device::Cpu).unwrap(),
        Tensor::from_vec(t, (b, 3), &Device::Cpu).unwrap(),
    )
}

#[test]
fn gt_pose_projects_every_grid_point_to_its_pixel_centre() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let poses: Vec<_> = (0..CROPS.len()).map(|_| random_pose(&mut rng)).collect();
    let (r, t) = pose_tensors(&poses);
    let (size, n_z) = (6, 5);
    let g = values(&object_grid(&rays(&k_tensor(&CROPS), size).unwrap(), &r, &t, n_z).unwrap());
    for (b, ((rot, tr), &[fx, fy, cx, cy, skew])) in poses.iter().zip(&CROPS).enumerate() {
        for i in 0..size {
            for j in 0..size {
                for n in 0..n_z {
                    let o = (((b * size + i) * size + j) * n_z + n) * 3;
                    let x = rot * Vector3::new(g[o], g[o + 1], g[o + 2]) + tr;
                    let u = (fx * x.x + skew * x.y) / x.z + cx;
                    let v = fy * x.y / x.z + cy;
                    assert!((u - (j as f64 + 0.5)).abs() < 1e-9, "b {b} ({i},{j},{n}): u = {u}");
                    assert!((v - (i as f64 + 0.5)).abs() < 1e-9, "b {b} ({i},{j},{n}): v = {v}");
                    // The point lies at distance ‖t‖ + s_n from the camera.
                    let s_n = 2.0 * n as f64 / n_z as f64 - 1.0;
                    assert!((x.norm() - (tr.norm() + s_n)).abs() < 1e-9);
                }
            }
        }
    }
}

#[test]
fn rays_are_unit_vectors_and_finite_for_a_box_off_the_image() {
    let d = values(&rays(&k_tensor(&CROPS), 7).unwrap());
    for c in d.chunks(3) {
        assert!(c.iter().all(|v| v.is_finite()));
        assert!(((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt() - 1.0).abs() < 1e-12);
        assert!(c[2] > 0.0, "rays point forward");
    }
}

#[test]
fn depth_slab_covers_the_unit_sphere() {
    let steps = values(&depth_steps(64, DType::F64, &Device::Cpu).unwrap());
    assert_eq!(steps.first(), Some(&-1.0));
    assert!((steps[63] - (1.0 - 2.0 / 64.0)).abs() < 1e-15);
    // A crop that sees the whole sphere: every ray that meets the sphere enters it inside the slab, and the
    // first sample of every ray lies outside the sphere.
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pose = random_pose(&mut rng);
    let (r, t) = pose_tensors(&[pose]);
    let size = 16;
    let tz = pose.1.z;
    let f = 0.5 * size as f64 * tz / 1.2; // the sphere spans ~80 % of the crop
    let c = 0.5 * size as f64;
    let k = k_tensor(&[[f, f, c - f * pose.1.x / tz, c - f * pose.1.y / tz, 0.0]]);
    let d = rays(&k, size).unwrap();
    let n_z = 32;
    let g = values(&object_grid(&d, &r, &t, n_z).unwrap());
    let dirs = values(&d);
    let dist = pose.1.norm();
    let mut met = 0;
    for (ray, dir) in dirs.chunks(3).enumerate() {
        let dir = Vector3::new(dir[0], dir[1], dir[2]);
        let first = &g[ray * n_z * 3..ray * n_z * 3 + 3];
        assert!((first[0] * first[0] + first[1] * first[1] + first[2] * first[2]).sqrt() >= 1.0 - 1e-12);
        let along = dir.dot(&pose.1);
        let disc = along * along - dist * dist + 1.0;
        if disc >= 0.0 {
            met += 1;
            let entry = along - disc.sqrt();
            assert!(entry >= dist - 1.0 - 1e-12 && entry <= dist + 1.0 - 2.0 / n_z as f64, "entry {entry}");
            // Some sample of this ray lies inside the sphere or within one step of its surface.
            let nearest = (0..n_z)
                .map(|n| {
                    let p = &g[(ray * n_z + n) * 3..(ray * n_z + n) * 3 + 3];
                    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(nearest <= 1.0 + 2.0 / n_z as f64);
        }
    }
    assert!(met > size * size / 2, "the sphere covers most of the crop ({met} rays)");
}

#[test]
fn f32_grid_matches_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let poses: Vec<_> = (0..CROPS.len()).map(|_| random_pose(&mut rng)).collect();
    let (r, t) = pose_tensors(&poses);
    let k = k_tensor(&CROPS);
    let g64 = values(&object_grid(&rays(&k, 8).unwrap(), &r, &t, 16).unwrap());
    let to32 = |x: &Tensor| x.to_dtype(DType::F32).unwrap();
    let g32 = object_grid(&rays(&to32(&k), 8).unwrap(), &to32(&r), &to32(&t), 16).unwrap();
    assert_eq!(g32.dtype(), DType::F32);
    let g32 = values(&g32);
    let worst = g64.iter().zip(&g32).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-5, "f32 deviates by {worst}");
}

#[test]
fn grid_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let poses: Vec<_> = (0..2).map(|_| random_pose(&mut rng)).collect();
    let (r, t) = pose_tensors(&poses);
    let d = rays(&k_tensor(&CROPS[..2]), 3).unwrap();
    let n_z = 4;
    let weights: Vec<f64> = (0..2 * 9 * n_z * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w = Tensor::from_vec(weights, (2, 3, 3, n_z, 3), &Device::Cpu).unwrap();
    let wrt_r = |x: &Tensor| object_grid_slow(&d, x, &t, n_z).map_err(candle_core::Error::wrap)?.mul(&w);
    support::assert_gradient(&wrt_r, &r, 1e-6, 1e-6, 1e-8);
    let wrt_t = |x: &Tensor| object_grid_slow(&d, &r, x, n_z).map_err(candle_core::Error::wrap)?.mul(&w);
    support::assert_gradient(&wrt_t, &t, 1e-6, 1e-6, 1e-8);
}

#[test]
fn wrong_shapes_are_clear_errors() {
    let d = rays(&k_tensor(&CROPS), 4).unwrap();
    let r = Tensor::zeros((3, 3), DType::F64, &Device::Cpu).unwrap();
    let t = Tensor::zeros((3, 3), DType::F64, &Device::Cpu).unwrap();
    support::assert_argument_error(&object_grid(&d, &r, &t, 8).unwrap_err(), "object_grid: r", "[B,3,3]");
    let k = Tensor::zeros((2, 3), DType::F64, &Device::Cpu).unwrap();
    support::assert_argument_error(&rays(&k, 4).unwrap_err(), "k_crop", "[B,3,3]");
    support::assert_argument_error(
        &depth_steps(0, DType::F64, &Device::Cpu).unwrap_err(),
        "n_z",
        "at least 1",
    );
}

#[test]
fn fused_and_slow_grids_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let poses: Vec<_> = (0..CROPS.len()).map(|_| random_pose(&mut rng)).collect();
    let (r, t) = pose_tensors(&poses);
    let d = rays(&k_tensor(&CROPS), 5).unwrap();
    let n_z = 6;
    let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let fused = values(&object_grid(&d, &r, &t, n_z).unwrap());
    let slow = values(&object_grid_slow(&d, &r, &t, n_z).unwrap());
    assert!(worst(&fused, &slow) < 1e-12);
    // The fused grid is a value; its twin carries the gradient.
    let w = Tensor::ones((CROPS.len(), 5, 5, n_z, 3), DType::F64, &Device::Cpu).unwrap();
    let grad = |f: fn(&Tensor, &Tensor, &Tensor, usize) -> dprost::Result<Tensor>| {
        values(&support::autograd(&|x| f(&d, &r, x, n_z).map_err(candle_core::Error::wrap)?.mul(&w), &t))
    };
    assert!(grad(object_grid).iter().all(|&g| g == 0.0));
    assert!(grad(object_grid_slow).iter().any(|&g| g.abs() > 1e-3));
    // f32 through the fused path.
    let to32 = |x: &Tensor| x.to_dtype(DType::F32).unwrap();
    let f32_grid = values(&object_grid(&to32(&d), &to32(&r), &to32(&t), n_z).unwrap());
    assert!(worst(&f32_grid, &slow) < 1e-5);
    support::assert_argument_error(
        &object_grid(&d, &to32(&r), &t, n_z).unwrap_err(),
        "object_grid: r",
        "dtype",
    );
}
