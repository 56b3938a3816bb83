//! Space carving at the paper's size: S = 128 from 8 zoomed 128×128 views (the paper: 1.21 s per object on
//! an RTX 2080 Ti). Baseline in the same run: one pass over the S³ voxels doing only the per-voxel
//! projection for 8 views (no sampling), the floor the carving itself cannot go below.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use dprost::geometry::{Intrinsics, Pose};
use dprost::reference::{carve, Interp, View};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rayon::prelude::*;
use std::hint::black_box;

const S: usize = 128;
const CROP: usize = 128;
const RADIUS: f64 = 50.0;

/// Eight views of a sphere of radius 40 mm from cameras 600 mm away, with disc masks.
fn views() -> Vec<View> {
    (0..8)
        .map(|i| {
            let r = *Rotation3::from_euler_angles(0.3 * i as f64, 0.7 * i as f64, 0.2).matrix();
            let t = Vector3::new(0.0, 0.0, 600.0);
            let f = CROP as f64 / (2.2 * 40.0 / 600.0);
            let k = Intrinsics { fx: f, fy: f, cx: CROP as f64 / 2.0, cy: CROP as f64 / 2.0 };
            let plane = CROP * CROP;
            let mask: Vec<f32> = (0..plane)
                .map(|p| {
                    let (u, v) = ((p % CROP) as f64 + 0.5 - 64.0, (p / CROP) as f64 + 0.5 - 64.0);
                    if u * u + v * v < (64.0 / 1.1f64).powi(2) {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let rgb = (0..3 * plane).map(|p| (p % 251) as f32 / 251.0).collect();
            View { rgb, mask, width: CROP, height: CROP, k, pose: Pose { r, t } }
        })
        .collect()
}

/// Projects every voxel centre into every view and sums the pixel coordinates (no image access).
fn projection_only(views: &[View]) -> f64 {
    let ps: Vec<(Matrix3<f64>, Vector3<f64>)> =
        views.iter().map(|v| (v.k.matrix() * v.pose.r, v.k.matrix() * v.pose.t / RADIUS)).collect();
    (0..S)
        .into_par_iter()
        .map(|z| {
            let mut acc = 0.0;
            for y in 0..S {
                for x in 0..S {
                    let c = |i: usize| -1.0 + (2 * i + 1) as f64 / S as f64;
                    let p = Vector3::new(c(x), c(y), c(z));
                    for (m, o) in &ps {
                        let q = m * p + o;
                        acc += q.x / q.z + q.y / q.z;
                    }
                }
            }
            acc
        })
        .sum()
}

fn main() {
    let views = views();
    println!(
        "space carving, S = {S}, {} views of {CROP}², {} rayon threads",
        views.len(),
        rayon::current_num_threads()
    );
    let base = common::measure("baseline: projection only (8 views)", 5, || {
        black_box(projection_only(&views));
    });
    let nearest = common::measure("carve S=128, 8 views, nearest", 5, || {
        black_box(carve(&views, RADIUS, S, Interp::Nearest).expect("carve"));
    });
    let bilinear = common::measure("carve S=128, 8 views, bilinear", 5, || {
        black_box(carve(&views, RADIUS, S, Interp::Bilinear).expect("carve"));
    });
    for (name, m) in [("nearest", &nearest), ("bilinear", &bilinear)] {
        println!(
            "{name}: {:.1} ms = {:.2}× the projection-only baseline, {:.3}× the paper's 1210 ms (GPU)",
            m.median_ms,
            m.median_ms / base.median_ms,
            m.median_ms / 1210.0
        );
    }
}
