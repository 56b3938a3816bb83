//! The object grid as one CPU pass: every ray is rotated once and its N_z points written straight into the
//! output, and the backward reduces the grid gradient to ∂/∂R and ∂/∂t in one pass (f64 sums per row).
//!
//! With G_n = Rᵀ(p_n − t), p_n = (‖t‖ + s_n)·d and an upstream gradient g_n per point:
//! ∂/∂R = ‖t‖·N₁ + N₂ − t·Uᵀ and ∂/∂t = −R·U + t̂·⟨R, N₁⟩, where U = Σ g_n, N₁ = Σ d·g_nᵀ and N₂ = Σ s_n·d·g_nᵀ
//! (the last term of ∂/∂t comes from ‖t‖).

use crate::custom_op::float_dispatch;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Numbers per packed pose: R row-major (9), then t (3).
pub(super) const POSE: usize = 12;
/// Rays per rayon task.
const MIN_RAYS: usize = 64;

/// The forward op over (pose `[B,12]`, rays `[B,H,W,3]`) → `[B,H,W,N_z,3]`.
pub(super) struct FusedGrid {
    pub(super) n_z: usize,
}

/// The contiguous slice of a storage.
use crate::custom_op::contiguous as slice;

/// One sample's pose in f64: R (row-major), t, ‖t‖ and Rᵀt.
struct Pose {
    r: [f64; 9],
    t: [f64; 3],
    dist: f64,
    t_obj: [f64; 3],
}

impl Pose {
    fn all<T: WithDType>(pose: &[T]) -> Vec<Pose> {
        pose.chunks_exact(POSE)
            .map(|v| {
                let r: [f64; 9] = std::array::from_fn(|i| v[i].to_f64());
                let t = [v[9].to_f64(), v[10].to_f64(), v[11].to_f64()];
                Pose {
                    r,
                    t,
                    dist: (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt(),
                    t_obj: std::array::from_fn(|a| r[a] * t[0] + r[3 + a] * t[1] + r[6 + a] * t[2]),
                }
            })
            .collect()
    }

    /// Rᵀd.
    fn rotate_back(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        std::array::from_fn(|a| r[a] * d[0] + r[3 + a] * d[1] + r[6 + a] * d[2])
    }
}

/// The depth steps s_n in f64.
fn steps(n_z: usize) -> Vec<f64> {
    (0..n_z).map(|n| 2.0 * n as f64 / n_z as f64 - 1.0).collect()
}

fn ray<T: WithDType>(rays: &[T], i: usize) -> [f64; 3] {
    [rays[3 * i].to_f64(), rays[3 * i + 1].to_f64(), rays[3 * i + 2].to_f64()]
}

impl FusedGrid {
    fn forward<T: WithDType>(&self, pose: &[T], rays: &[T], hw: usize) -> Vec<T> {
        let poses = Pose::all(pose);
        let steps = steps(self.n_z);
        let mut out = vec![T::zero(); rays.len() * self.n_z];
        out.par_chunks_mut(3 * self.n_z).with_min_len(MIN_RAYS).enumerate().for_each(|(i, o)| {
            let p = &poses[i / hw];
            let rd = p.rotate_back(ray(rays, i));
            for (o, &s) in o.chunks_exact_mut(3).zip(&steps) {
                let depth = p.dist + s;
                for a in 0..3 {
                    o[a] = T::from_f64(depth * rd[a] - p.t_obj[a]);
                }
            }
        });
        out
    }
}

impl CustomOp2 for FusedGrid {
    fn name(&self) -> &'static str {
        "dprost-object-grid"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l2.shape().dims().to_vec();
        let hw = dims[1] * dims[2];
        let out = float_dispatch!(s1, "object grid", |T| {
            self.forward::<T>(slice(s1, l1, "pose")?, slice(s2, l2, "rays")?, hw)
        });
        Ok((out, Shape::from((dims[0], dims[1], dims[2], self.n_z, 3))))
    }

    fn bwd(
        &self,
        pose: &Tensor,
        rays: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = pose.apply_op3_no_bwd(rays, &grad_res.contiguous()?, &FusedGridGrad { n_z: self.n_z })?;
        Ok((Some(grad), None))
    }
}

/// The pose gradient `[B,12]` over (pose, rays, grid gradient `[B,H,W,N_z,3]`).
struct FusedGridGrad {
    n_z: usize,
}

/// Sums over some rays of one sample: U = Σ g, N₁ = Σ d·gᵀ, N₂ = Σ s·d·gᵀ.
#[derive(Default)]
struct Sums {
    u: [f64; 3],
    n1: [f64; 9],
    n2: [f64; 9],
}

impl FusedGridGrad {
    fn backward<T: WithDType>(&self, pose: &[T], rays: &[T], grad: &[T], dims: &[usize]) -> Vec<T> {
        let (b, h, w, n_z) = (dims[0], dims[1], dims[2], self.n_z);
        let poses = Pose::all(pose);
        let steps = steps(n_z);
        let rows: Vec<Sums> = (0..b * h)
            .into_par_iter()
            .map(|row| {
                let mut sums = Sums::default();
                for i in row * w..(row + 1) * w {
                    let d = ray(rays, i);
                    let (mut u, mut su) = ([0.0; 3], [0.0; 3]);
                    for (g, &s) in grad[i * 3 * n_z..(i + 1) * 3 * n_z].chunks_exact(3).zip(&steps) {
                        for a in 0..3 {
                            let g = g[a].to_f64();
                            u[a] += g;
                            su[a] += s * g;
                        }
                    }
                    for a in 0..3 {
                        sums.u[a] += u[a];
                        for (k, dk) in d.iter().enumerate() {
                            sums.n1[3 * k + a] += dk * u[a];
                            sums.n2[3 * k + a] += dk * su[a];
                        }
                    }
                }
                sums
            })
            .collect();
        let mut out = Vec::with_capacity(b * POSE);
        for (i, p) in poses.iter().enumerate() {
            let mut s = Sums::default();
            for r in &rows[i * h..(i + 1) * h] {
                for a in 0..3 {
                    s.u[a] += r.u[a];
                }
                for k in 0..9 {
                    s.n1[k] += r.n1[k];
                    s.n2[k] += r.n2[k];
                }
            }
            for k in 0..3 {
                for a in 0..3 {
                    out.push(p.dist * s.n1[3 * k + a] + s.n2[3 * k + a] - p.t[k] * s.u[a]);
                }
            }
            let inner: f64 = (0..9).map(|k| p.r[k] * s.n1[k]).sum();
            for k in 0..3 {
                let ru: f64 = (0..3).map(|a| p.r[3 * k + a] * s.u[a]).sum();
                out.push(-ru + p.t[k] / p.dist * inner);
            }
        }
        out.into_iter().map(T::from_f64).collect()
    }
}

impl CustomOp3 for FusedGridGrad {
    fn name(&self) -> &'static str {
        "dprost-object-grid-grad"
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
        let dims = l2.shape().dims().to_vec();
        let out = float_dispatch!(s1, "object grid backward", |T| {
            let (pose, rays) = (slice(s1, l1, "pose")?, slice(s2, l2, "rays")?);
            self.backward::<T>(pose, rays, slice(s3, l3, "gradient")?, &dims)
        });
        Ok((out, Shape::from((dims[0], POSE))))
    }
}
