//! GM straight from the poses: the value of [`super::grid_matching`] on the two object grids, computed point
//! by point on the CPU without building either grid, with the gradient with respect to the predicted pose.
//!
//! On one ray d the two grids differ by e_n = c + s_n·a with a = (Rᵀ − R̄ᵀ)d and
//! c = ‖t‖·Rᵀd − Rᵀt − ‖t̄‖·R̄ᵀd + R̄ᵀt̄, so every point costs a few multiply-adds and one square root. With
//! u_n = e_n/‖e_n‖ and P points per sample, GM = (1/P)·Σ‖e_n‖ and, from G = Rᵀ(p − t), p = (‖t‖ + s_n)·d:
//! - ∂GM/∂R = (1/P)·Σ (p_n − t)·u_nᵀ = (1/P)·(‖t‖·N₁ + N₂ − t·Uᵀ),
//! - ∂GM/∂t = (1/P)·(−R·U + t̂·⟨R, N₁⟩), the second term from ‖t‖,
//!
//! where U = Σ u_n, N₁ = Σ d·u_nᵀ and N₂ = Σ s_n·d·u_nᵀ. The forward pass accumulates these sums (in f64, per
//! batch element, parallel over rows) and returns them beside the value, so the backward is a scaling.

use super::{cpu_slice, DISTANCE_EPS};
use crate::custom_op::float_dispatch;
use crate::grid::{check_dims, check_float, depth_steps, object_grid};
use crate::{Error, Result};
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Numbers per packed pose: R row-major (9), then t (3).
const POSE: usize = 12;
/// Numbers per sample in the op's result: GM, then ∂GM/∂R (9) and ∂GM/∂t (3).
const PACKED: usize = 1 + POSE;

/// GM (paper Eq. 5) between the object grids of the predicted pose (`r` `[B,3,3]`, `t` `[B,3]`) and the GT pose
/// (`r_gt`, `t_gt`, detached) on `rays` `[B,H,W,3]` with `n_z` depth steps: `[B]`, equal to
/// `grid_matching(&object_grid(rays, r, t, n_z)?, &object_grid(rays, r_gt, t_gt, n_z)?)`.
///
/// On the CPU no grid is built: a fused op evaluates every point on the fly (f64 arithmetic) and its backward
/// gives the gradients with respect to `r` and `t` (the norm ‖t‖ that pushes the depth slab included); `rays`
/// get no gradient. On other devices it runs the grid-based path above.
pub fn grid_matching_from_pose(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<Tensor> {
    const WHAT: &str = "loss::grid_matching_from_pose";
    let dims = check_dims(rays, &format!("{WHAT}: rays"), "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    let pose_shape = "[B,3,3] with the batch of rays";
    check_dims(r, &format!("{WHAT}: r"), pose_shape, &[Some(b), Some(3), Some(3)])?;
    check_dims(r_gt, &format!("{WHAT}: r_gt"), pose_shape, &[Some(b), Some(3), Some(3)])?;
    check_dims(t, &format!("{WHAT}: t"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_dims(t_gt, &format!("{WHAT}: t_gt"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_float(rays, &format!("{WHAT}: rays"))?;
    for (x, name) in [(r, "r"), (t, "t"), (r_gt, "r_gt"), (t_gt, "t_gt")] {
        if x.dtype() != rays.dtype() || !x.device().same_device(rays.device()) {
            return Err(Error::invalid(
                format!("{WHAT}: {name}"),
                format!("expected the dtype {:?} and device of rays", rays.dtype()),
            ));
        }
    }
    if dims[1] * dims[2] == 0 {
        return Err(Error::invalid(format!("{WHAT}: rays"), format!("no rays in {dims:?}")));
    }
    // Validates n_z as the grid path does.
    depth_steps(n_z, rays.dtype(), rays.device())?;
    if !rays.device().is_cpu() {
        let gt = object_grid(rays, &r_gt.detach(), &t_gt.detach(), n_z)?;
        return super::grid_matching(&object_grid(rays, r, t, n_z)?, &gt);
    }
    let pack = |r: &Tensor, t: &Tensor| -> Result<Tensor> { Ok(Tensor::cat(&[&r.reshape((b, 9))?, t], 1)?) };
    let pose = pack(r, t)?;
    let pose_gt = pack(&r_gt.detach(), &t_gt.detach())?;
    let packed = pose.apply_op3(&pose_gt, &rays.detach().contiguous()?, PoseGridMatching { n_z })?;
    Ok(packed.narrow(1, 0, 1)?.squeeze(1)?)
}

/// The fused op over (pose `[B,12]`, GT pose `[B,12]`, rays `[B,H,W,3]`) → `[B,13]` (GM and its gradient).
struct PoseGridMatching {
    n_z: usize,
}

/// A 3×3 matrix from a row-major slice.
fn matrix(v: &[f64]) -> [[f64; 3]; 3] {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// Rᵀ·v.
fn rotate_back(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (k, row) in r.iter().enumerate() {
        for a in 0..3 {
            out[a] += row[a] * v[k];
        }
    }
    out
}

/// The per-sample terms of one pose: R, t, ‖t‖ and Rᵀt.
struct PoseTerms {
    r: [[f64; 3]; 3],
    t: [f64; 3],
    dist: f64,
    t_obj: [f64; 3],
}

impl PoseTerms {
    fn new(v: &[f64]) -> Self {
        let r = matrix(&v[..9]);
        let t = [v[9], v[10], v[11]];
        let dist = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
        PoseTerms { r, t, dist, t_obj: rotate_back(&r, t) }
    }
}

/// Sums over some rays of one sample: Σ‖e‖, U = Σu, N₁ = Σ d·uᵀ, N₂ = Σ s·d·uᵀ.
#[derive(Default, Clone, Copy)]
struct Sums {
    distance: f64,
    u: [f64; 3],
    n1: [[f64; 3]; 3],
    n2: [[f64; 3]; 3],
}

impl Sums {
    fn add(&mut self, o: &Sums) {
        self.distance += o.distance;
        for k in 0..3 {
            self.u[k] += o.u[k];
            for a in 0..3 {
                self.n1[k][a] += o.n1[k][a];
                self.n2[k][a] += o.n2[k][a];
            }
        }
    }
}

impl PoseGridMatching {
    /// The sums over one row of rays (`row` is `[W·3]`).
    fn row_sums<T: WithDType>(row: &[T], pred: &PoseTerms, gt: &PoseTerms, steps: &[f64]) -> Sums {
        let mut sums = Sums::default();
        for d in row.chunks_exact(3) {
            let d = [d[0].to_f64(), d[1].to_f64(), d[2].to_f64()];
            let (rd, rd_gt) = (rotate_back(&pred.r, d), rotate_back(&gt.r, d));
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
                    sums.n1[k][j] += dk * u;
                    sums.n2[k][j] += dk * su;
                }
            }
        }
        sums
    }

    fn forward<T: WithDType>(&self, pose: &[T], pose_gt: &[T], rays: &[T], dims: &[usize]) -> Vec<T> {
        let (b, h, w) = (dims[0], dims[1], dims[2]);
        let to_f64 = |v: &[T]| -> Vec<f64> { v.iter().map(|x| x.to_f64()).collect() };
        let (pose, pose_gt) = (to_f64(pose), to_f64(pose_gt));
        let terms: Vec<(PoseTerms, PoseTerms)> = (0..b)
            .map(|i| {
                let range = i * POSE..(i + 1) * POSE;
                (PoseTerms::new(&pose[range.clone()]), PoseTerms::new(&pose_gt[range]))
            })
            .collect();
        let steps: Vec<f64> = (0..self.n_z).map(|n| 2.0 * n as f64 / self.n_z as f64 - 1.0).collect();
        let rows: Vec<Sums> = rays
            .par_chunks(w * 3)
            .enumerate()
            .map(|(row, d)| {
                let (pred, gt) = &terms[row / h];
                Self::row_sums(d, pred, gt, &steps)
            })
            .collect();
        let points = (h * w * self.n_z) as f64;
        let mut out = Vec::with_capacity(b * PACKED);
        for (i, (pred, _)) in terms.iter().enumerate() {
            let mut s = Sums::default();
            rows[i * h..(i + 1) * h].iter().for_each(|r| s.add(r));
            out.push(s.distance / points);
            // ∂GM/∂R[k][a] = (‖t‖·N₁ + N₂ − t·Uᵀ)[k][a] / P.
            for k in 0..3 {
                for a in 0..3 {
                    out.push((pred.dist * s.n1[k][a] + s.n2[k][a] - pred.t[k] * s.u[a]) / points);
                }
            }
            // ∂GM/∂t = (−R·U + t̂·⟨R, N₁⟩) / P.
            let inner: f64 = (0..3)
                .flat_map(|k| (0..3).map(move |a| (k, a)))
                .map(|(k, a)| pred.r[k][a] * s.n1[k][a])
                .sum();
            for k in 0..3 {
                let ru: f64 = (0..3).map(|a| pred.r[k][a] * s.u[a]).sum();
                out.push((-ru + pred.t[k] / pred.dist * inner) / points);
            }
        }
        out.into_iter().map(T::from_f64).collect()
    }
}

impl CustomOp3 for PoseGridMatching {
    fn name(&self) -> &'static str {
        "dprost-grid-matching-from-pose"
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
        let out = float_dispatch!(s1, "grid matching from pose", |T| {
            self.forward::<T>(cpu_slice(s1, l1)?, cpu_slice(s2, l2)?, cpu_slice(s3, l3)?, &dims)
        });
        Ok((out, Shape::from((dims[0], PACKED))))
    }

    fn bwd(
        &self,
        _pose: &Tensor,
        _pose_gt: &Tensor,
        _rays: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Only the GM column leaves `grid_matching_from_pose`; the others carry its gradient.
        let grad = res.narrow(1, 1, POSE)?.broadcast_mul(&grad_res.narrow(1, 0, 1)?)?;
        Ok((Some(grad), None, None))
    }
}
