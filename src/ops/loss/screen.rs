//! The screen of one sample's GT candidates: every candidate's GM estimated at the centres of a coarse
//! partition of the grid, in one pass over the rays, so that only the candidates that can be nearest get
//! exact sums.
//!
//! The rays are split into up to 16×16 blocks of neighbouring pixels and each ray's depth steps into up to 8
//! runs; each block is represented by its normalised mean ray and each run by its mean step, weighted by the
//! points they stand for (a midpoint rule). The estimate is biased by a few 10⁻³ of the GM, nearly the same
//! for every candidate, so it ranks candidates far better than it estimates them.

use super::DISTANCE_EPS;
use crate::ops::packed_pose::PackedPose;
use candle_core::WithDType;

/// Ray blocks along each side of the crop.
const RAY_BLOCKS: usize = 16;
/// Runs of depth steps along each ray.
const DEPTH_RUNS: usize = 8;
/// A candidate is kept when its estimate is at most (1 + `MARGIN`) times the smallest: about nine times the
/// largest ranking error measured on random poses (1.1·10⁻⁴; the test below keeps it under a quarter).
pub(super) const MARGIN: f64 = 1e-3;

/// The candidates (indices into `cands`) that can be nearest to `pred` on the rays `rays` (`[H·W·3]`, one
/// sample's): those whose estimated GM is within [`MARGIN`] of the smallest estimate, in order. With NaN
/// estimates only the first is kept, so the exact sum carries the NaN.
pub(super) fn candidates<T: WithDType>(
    rays: &[T],
    (h, w): (usize, usize),
    steps: &[f64],
    pred: &PackedPose,
    cands: &[PackedPose],
) -> Vec<usize> {
    let estimates = estimates(rays, (h, w), steps, pred, cands);
    let best = estimates.iter().copied().fold(f64::INFINITY, f64::min);
    let kept: Vec<usize> = (0..cands.len()).filter(|&k| estimates[k] <= best * (1.0 + MARGIN)).collect();
    if kept.is_empty() {
        vec![0]
    } else {
        kept
    }
}

/// Each candidate's estimated GM against `pred`, times the number of grid points.
fn estimates<T: WithDType>(
    rays: &[T],
    (h, w): (usize, usize),
    steps: &[f64],
    pred: &PackedPose,
    cands: &[PackedPose],
) -> Vec<f64> {
    let runs: Vec<(f64, f64)> = blocks(steps.len(), DEPTH_RUNS)
        .map(|(lo, hi)| (steps[lo..hi].iter().sum::<f64>() / (hi - lo) as f64, (hi - lo) as f64))
        .collect();
    let mut estimates = vec![0.0; cands.len()];
    let cols: Vec<(usize, usize)> = blocks(w, RAY_BLOCKS).collect();
    for (r0, r1) in blocks(h, RAY_BLOCKS) {
        for &(c0, c1) in &cols {
            let mut d = [0.0; 3];
            for i in r0..r1 {
                for ray in rays[3 * (i * w + c0)..3 * (i * w + c1)].chunks_exact(3) {
                    (0..3).for_each(|k| d[k] += ray[k].to_f64());
                }
            }
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let d = d.map(|v| v / norm);
            let weight = ((r1 - r0) * (c1 - c0)) as f64;
            let rd = pred.rotate_back(d);
            for (estimate, gt) in estimates.iter_mut().zip(cands) {
                let rd_gt = gt.rotate_back(d);
                let a: [f64; 3] = std::array::from_fn(|k| rd[k] - rd_gt[k]);
                let c: [f64; 3] = std::array::from_fn(|k| {
                    (pred.dist * rd[k] - pred.t_obj[k]) - (gt.dist * rd_gt[k] - gt.t_obj[k])
                });
                let mut sum = 0.0;
                for &(s, n) in &runs {
                    let e = [c[0] + s * a[0], c[1] + s * a[1], c[2] + s * a[2]];
                    sum += n * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + DISTANCE_EPS).sqrt();
                }
                *estimate += weight * sum;
            }
        }
    }
    estimates
}

/// `n` items split into min(`parts`, n) contiguous blocks of nearly equal size, as (start, end).
fn blocks(n: usize, parts: usize) -> impl Iterator<Item = (usize, usize)> {
    let m = parts.min(n);
    (0..m).map(move |b| (b * n / m, (b + 1) * n / m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::packed_pose::steps;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    type Mat = [f64; 9];

    fn mul(a: &Mat, b: &Mat) -> Mat {
        std::array::from_fn(|i| (0..3).map(|k| a[3 * (i / 3) + k] * b[3 * k + i % 3]).sum())
    }

    /// The rotation by `angle` about the unit `axis` (Rodrigues), row-major.
    fn rotation(axis: [f64; 3], angle: f64) -> Mat {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let [x, y, z] = axis.map(|v| v / n);
        let (s, c) = angle.sin_cos();
        let v = 1.0 - c;
        [
            c + x * x * v,
            x * y * v - z * s,
            x * z * v + y * s,
            y * x * v + z * s,
            c + y * y * v,
            y * z * v - x * s,
            z * x * v - y * s,
            z * y * v + x * s,
            c + z * z * v,
        ]
    }

    fn pose(r: Mat, t: [f64; 3]) -> PackedPose {
        PackedPose::new(&std::array::from_fn::<f64, 12, _>(|i| if i < 9 { r[i] } else { t[i - 9] }))
    }

    /// The exact GM of `pred` against `gt` on `rays`, point by point.
    fn exact(rays: &[f64], steps: &[f64], pred: &PackedPose, gt: &PackedPose) -> f64 {
        let mut sum = 0.0;
        for d in rays.chunks_exact(3) {
            let d = [d[0], d[1], d[2]];
            let (p, g) = (pred.rotate_back(d), gt.rotate_back(d));
            for &s in steps {
                let (a, b) = (pred.point(&p, s), gt.point(&g, s));
                sum += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            }
        }
        sum
    }

    #[test]
    fn the_screen_ranks_the_nearest_candidate_well_inside_its_margin() {
        // Cylinders (36 turns about z) at random GT poses, predictions anywhere from near a turn to random:
        // how much worse than the best estimate the estimate of the exactly nearest candidate can be.
        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let (size, n_z) = (48, 32);
        let steps = steps(n_z);
        let mut worst: f64 = 0.0;
        for trial in 0..60 {
            let mut g = |a: f64| rng.random_range(-a..a);
            let t_gt = [g(0.4), g(0.4), 6.0 + g(2.0).abs()];
            let f = 0.45 * size as f64 * t_gt[2];
            let c = [size as f64 / 2.0 - f * t_gt[0] / t_gt[2], size as f64 / 2.0 - f * t_gt[1] / t_gt[2]];
            let mut rays = Vec::with_capacity(size * size * 3);
            for i in 0..size {
                for j in 0..size {
                    let v = [(j as f64 + 0.5 - c[0]) / f, (i as f64 + 0.5 - c[1]) / f, 1.0];
                    let n = (v[0] * v[0] + v[1] * v[1] + 1.0).sqrt();
                    rays.extend(v.map(|x| x / n));
                }
            }
            let r_gt = rotation([g(1.0), g(1.0), g(1.0)], g(3.0));
            let cands: Vec<PackedPose> = (0..36)
                .map(|k| pose(mul(&r_gt, &rotation([0.0, 0.0, 1.0], k as f64 * 10f64.to_radians())), t_gt))
                .collect();
            let (r, dt) = match trial % 3 {
                0 => (mul(&rotation([g(1.0), g(1.0), 1.0], 5f64.to_radians()), &cands[trial % 36].r), 0.05),
                1 => (mul(&rotation([g(1.0), g(1.0), 1.0], 40f64.to_radians()), &cands[trial % 36].r), 0.1),
                _ => (rotation([g(1.0), g(1.0), g(1.0)], g(3.0)), 0.5),
            };
            let pred = pose(r, [t_gt[0] + g(dt), t_gt[1] + g(dt), t_gt[2] * (1.0 + g(dt))]);
            let estimates = estimates(&rays, (size, size), &steps, &pred, &cands);
            let exact: Vec<f64> = cands.iter().map(|c| exact(&rays, &steps, &pred, c)).collect();
            let nearest = (0..36).fold(0, |b, k| if exact[k] < exact[b] { k } else { b });
            let best = estimates.iter().copied().fold(f64::INFINITY, f64::min);
            worst = worst.max(estimates[nearest] / best - 1.0);
            let relative = estimates[nearest] / exact[nearest] - 1.0;
            assert!(relative.abs() < 1e-2, "trial {trial}: the estimate is off by {relative:.2e}");
            assert!(candidates(&rays, (size, size), &steps, &pred, &cands).contains(&nearest));
        }
        assert!(worst < MARGIN / 4.0, "the nearest candidate's estimate is {worst:.2e} above the best");
    }
}
