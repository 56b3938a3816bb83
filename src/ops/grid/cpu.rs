//! The object grid as one CPU pass: every ray is rotated once and its N_z points written straight into the
//! output (f64 arithmetic, rounded once to the tensor's dtype); the same op runs its CUDA kernel on a GPU.

use crate::backend::{contiguous as slice, float_dispatch};
use crate::ops::packed_pose::{pack, ray, steps, PackedPose};
use crate::Result;
use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Rays per rayon task.
const MIN_RAYS: usize = 64;

/// The grid of the checked inputs of [`super::object_grid`], untracked.
pub(super) fn object_grid(rays: &Tensor, r: &Tensor, t: &Tensor, n_z: usize) -> Result<Tensor> {
    Ok(pack(r, t)?.apply_op2_no_bwd(&rays.contiguous()?, &FusedGrid { n_z })?)
}

/// The op over (pose `[B,12]`, rays `[B,H,W,3]`) → `[B,H,W,N_z,3]`.
struct FusedGrid {
    n_z: usize,
}

impl FusedGrid {
    fn forward<T: WithDType>(&self, pose: &[T], rays: &[T], hw: usize) -> Vec<T> {
        let poses = PackedPose::all(pose);
        let steps = steps(self.n_z);
        let mut out = vec![T::zero(); rays.len() * self.n_z];
        out.par_chunks_mut(3 * self.n_z).with_min_len(MIN_RAYS).enumerate().for_each(|(i, o)| {
            let p = &poses[i / hw];
            let rd = p.rotate_back(ray(rays, i));
            for (o, &s) in o.chunks_exact_mut(3).zip(&steps) {
                let g = p.point(&rd, s);
                for a in 0..3 {
                    o[a] = T::from_f64(g[a]);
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

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> candle_core::Result<(candle_core::CudaStorage, Shape)> {
        super::cuda::object_grid(self.n_z, (s1, l1), (s2, l2))
    }
}
