//! GM straight from the poses on the CPU: the value of [`super::grid_matching_slow`] computed point by point
//! without building either grid, with the gradient with respect to the predicted pose.
//!
//! On one ray d the two grids differ by e_n = c + s_n·a with a = (Rᵀ − R̄ᵀ)d and
//! c = ‖t‖·Rᵀd − Rᵀt − ‖t̄‖·R̄ᵀd + R̄ᵀt̄, so every point costs a few multiply-adds and one square root. With
//! u_n = e_n/‖e_n‖ and P points per sample, GM = (1/P)·Σ‖e_n‖ and, from G = Rᵀ(p − t), p = (‖t‖ + s_n)·d:
//! - ∂GM/∂R = (1/P)·Σ (p_n − t)·u_nᵀ = (1/P)·(‖t‖·N₁ + N₂ − t·Uᵀ),
//! - ∂GM/∂t = (1/P)·(−R·U + t̂·⟨R, N₁⟩), the second term from ‖t‖,
//!
//! where U = Σ u_n, N₁ = Σ d·u_nᵀ and N₂ = Σ s_n·d·u_nᵀ. The forward pass accumulates these sums (in f64, per
//! batch element, parallel over rows) and returns them beside the value, so the backward is a scaling.
//!
//! A sample with several GT candidates is screened first (`screen`): the exact sums are accumulated, in the
//! same pass over the rows, for every candidate the screen keeps, and the smallest exact GM wins (first on
//! ties). A sample with one candidate is summed exactly as if it were alone.

use super::{screen, DISTANCE_EPS};
use crate::backend::{contiguous as slice, float_dispatch};
use crate::ops::packed_pose::{pack, steps, PackedPose, POSE};
use crate::Result;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Numbers per sample in the op's result: GM, then ∂GM/∂R (9) and ∂GM/∂t (3).
const PACKED: usize = 1 + POSE;

/// GM to the nearest GT candidate of checked inputs: `[B]`, tracked with respect to `r` and `t`.
pub(super) fn grid_matching(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    counts: &[usize],
    n_z: usize,
) -> Result<Tensor> {
    let pose_gt = pack(&r_gt.detach(), &t_gt.detach())?;
    let op = PoseGridMatching { n_z, counts: counts.to_vec() };
    let packed = pack(r, t)?.apply_op3(&pose_gt, &rays.detach().contiguous()?, op)?;
    Ok(packed.narrow(1, 0, 1)?.squeeze(1)?)
}

/// The fused op over (pose `[B,12]`, GT candidates `[C,12]`, rays `[B,H,W,3]`) → `[B,13]` (GM and its
/// gradient); sample i has `counts[i]` candidates, in order.
struct PoseGridMatching {
    n_z: usize,
    counts: Vec<usize>,
}

/// Sums over some rays of one sample: Σ‖e‖, U = Σu, N₁ = Σ d·uᵀ, N₂ = Σ s·d·uᵀ (row-major 3×3).
#[derive(Default, Clone, Copy)]
struct Sums {
    distance: f64,
    u: [f64; 3],
    n1: [f64; 9],
    n2: [f64; 9],
}

impl Sums {
    fn add(&mut self, o: &Sums) {
        self.distance += o.distance;
        for k in 0..3 {
            self.u[k] += o.u[k];
            for a in 0..3 {
                self.n1[3 * k + a] += o.n1[3 * k + a];
                self.n2[3 * k + a] += o.n2[3 * k + a];
            }
        }
    }
}

impl PoseGridMatching {
    /// The sums over one row of rays (`row` is `[W·3]`).
    fn row_sums<T: WithDType>(row: &[T], pred: &PackedPose, gt: &PackedPose, steps: &[f64]) -> Sums {
        let mut sums = Sums::default();
        for d in row.chunks_exact(3) {
            let d = [d[0].to_f64(), d[1].to_f64(), d[2].to_f64()];
            let (rd, rd_gt) = (pred.rotate_back(d), gt.rotate_back(d));
            let a: [f64; 3] = std::array::from_fn(|k| rd[k] - rd_gt[k]);
            let c: [f64; 3] = std::array::from_fn(|k| {
                (pred.dist * rd[k] - pred.t_obj[k]) - (gt.dist * rd_gt[k] - gt.t_obj[k])
            });
            // Σ‖e‖, Σ1/‖e‖, Σs/‖e‖ and Σs²/‖e‖ along the ray; then Σu = c·S₀ + a·S₁ and Σs·u = c·S₁ + a·S₂.
            let (mut len, mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0, 0.0);
            for &s in steps {
                let e = [c[0] + s * a[0], c[1] + s * a[1], c[2] + s * a[2]];
                let norm = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + DISTANCE_EPS).sqrt();
                let inv = 1.0 / norm;
                len += norm;
                s0 += inv;
                s1 += s * inv;
                s2 += s * s * inv;
            }
            sums.distance += len;
            for j in 0..3 {
                let u = c[j] * s0 + a[j] * s1;
                let su = c[j] * s1 + a[j] * s2;
                sums.u[j] += u;
                for (k, dk) in d.iter().enumerate() {
                    sums.n1[3 * k + j] += dk * u;
                    sums.n2[3 * k + j] += dk * su;
                }
            }
        }
        sums
    }

    fn forward<T: WithDType>(&self, pose: &[T], pose_gt: &[T], rays: &[T], dims: &[usize]) -> Vec<T> {
        let (h, w) = (dims[1], dims[2]);
        let preds = PackedPose::all(pose);
        let cands = PackedPose::all(pose_gt);
        let steps = steps(self.n_z);
        let mut first = 0;
        let mut offsets = Vec::with_capacity(self.counts.len());
        for &k in &self.counts {
            offsets.push(first);
            first += k;
        }
        // The candidates each sample sums exactly: its only one, or those the screen keeps.
        let kept: Vec<Vec<usize>> = (0..self.counts.len())
            .into_par_iter()
            .map(|i| {
                let own = &cands[offsets[i]..offsets[i] + self.counts[i]];
                let kept = match own.len() {
                    1 => vec![0],
                    _ => screen::candidates(
                        &rays[i * h * w * 3..(i + 1) * h * w * 3],
                        (h, w),
                        &steps,
                        &preds[i],
                        own,
                    ),
                };
                kept.into_iter().map(|k| offsets[i] + k).collect()
            })
            .collect();
        let rows: Vec<Vec<Sums>> = rays
            .par_chunks(w * 3)
            .enumerate()
            .map(|(row, d)| {
                let i = row / h;
                kept[i].iter().map(|&k| Self::row_sums(d, &preds[i], &cands[k], &steps)).collect()
            })
            .collect();
        let points = (h * w * self.n_z) as f64;
        let mut out = Vec::with_capacity(dims[0] * PACKED);
        for (i, pred) in preds.iter().enumerate() {
            let mut nearest: Option<Sums> = None;
            for j in 0..kept[i].len() {
                let mut s = Sums::default();
                rows[i * h..(i + 1) * h].iter().for_each(|r| s.add(&r[j]));
                if nearest.is_none_or(|n| s.distance < n.distance) {
                    nearest = Some(s);
                }
            }
            let s = nearest.unwrap_or_default();
            out.push(s.distance / points);
            // ∂GM/∂R[k][a] = (‖t‖·N₁ + N₂ − t·Uᵀ)[k][a] / P.
            for k in 0..3 {
                for a in 0..3 {
                    out.push((pred.dist * s.n1[3 * k + a] + s.n2[3 * k + a] - pred.t[k] * s.u[a]) / points);
                }
            }
            // ∂GM/∂t = (−R·U + t̂·⟨R, N₁⟩) / P.
            let inner: f64 = (0..9).map(|k| pred.r[k] * s.n1[k]).sum();
            for k in 0..3 {
                let ru: f64 = (0..3).map(|a| pred.r[3 * k + a] * s.u[a]).sum();
                out.push((-ru + pred.t[k] / pred.dist * inner) / points);
            }
        }
        out.into_iter().map(T::from_f64).collect()
    }
}

impl CustomOp3 for PoseGridMatching {
    fn name(&self) -> &'static str {
        "dprost-grid-matching"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l3.shape().dims().to_vec();
        let out = float_dispatch!(s1, "grid matching", |T| {
            let (pose, pose_gt) = (slice(s1, l1, "pose")?, slice(s2, l2, "GT candidates")?);
            self.forward::<T>(pose, pose_gt, slice(s3, l3, "rays")?, &dims)
        });
        Ok((out, Shape::from((dims[0], PACKED))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> candle_core::Result<(candle_core::CudaStorage, Shape)> {
        let out = super::cuda::grid_matching(self.n_z, &self.counts, (s1, l1), (s2, l2), (s3, l3))?;
        Ok((out, Shape::from((l3.shape().dims()[0], PACKED))))
    }

    fn bwd(
        &self,
        _pose: &Tensor,
        _pose_gt: &Tensor,
        _rays: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Only the GM column leaves `grid_matching`; the others carry its gradient.
        let grad = res.narrow(1, 1, POSE)?.broadcast_mul(&grad_res.narrow(1, 0, 1)?)?;
        Ok((Some(grad), None, None))
    }
}
