//! The pose arithmetic the fused CPU kernels share: a pose packed as 12 numbers (R row-major, then t), the
//! terms every grid point needs, and the depth steps, all in f64.

use crate::Result;
use candle_core::{Tensor, WithDType};

/// Numbers per packed pose: R row-major (9), then t (3).
pub(crate) const POSE: usize = 12;

/// `r` `[B,3,3]` and `t` `[B,3]` packed as `[B,12]`.
pub(crate) fn pack(r: &Tensor, t: &Tensor) -> Result<Tensor> {
    Ok(Tensor::cat(&[&r.reshape((r.dim(0)?, 9))?, t], 1)?)
}

/// One sample's pose: R (row-major), t, ‖t‖ and Rᵀt.
#[derive(Debug, Clone)]
pub(crate) struct PackedPose {
    /// R, row-major.
    pub r: [f64; 9],
    /// t.
    pub t: [f64; 3],
    /// ‖t‖, the distance that pushes the depth slab.
    pub dist: f64,
    /// Rᵀt.
    pub t_obj: [f64; 3],
}

impl PackedPose {
    /// The pose of 12 packed numbers.
    pub fn new(v: &[f64]) -> Self {
        let r: [f64; 9] = std::array::from_fn(|i| v[i]);
        let t = [v[9], v[10], v[11]];
        let dist = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
        let mut pose = PackedPose { r, t, dist, t_obj: [0.0; 3] };
        pose.t_obj = pose.rotate_back(t);
        pose
    }

    /// Every pose of a packed `[B·12]` slice.
    pub fn all<T: WithDType>(packed: &[T]) -> Vec<Self> {
        packed
            .chunks_exact(POSE)
            .map(|v| Self::new(&std::array::from_fn::<f64, POSE, _>(|i| v[i].to_f64())))
            .collect()
    }

    /// Rᵀv.
    pub fn rotate_back(&self, v: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (row, &vk) in self.r.chunks_exact(3).zip(&v) {
            for (o, &rka) in out.iter_mut().zip(row) {
                *o += rka * vk;
            }
        }
        out
    }

    /// The object-space grid point (‖t‖ + s)·Rᵀd − Rᵀt of depth step `s` on the ray with Rᵀd = `rd`.
    pub fn point(&self, rd: &[f64; 3], s: f64) -> [f64; 3] {
        let depth = self.dist + s;
        std::array::from_fn(|a| depth * rd[a] - self.t_obj[a])
    }

    /// The object-space point s·Rᵀa + ‖t‖·Rᵀâ − Rᵀt of depth step `s` on one of the authors' RoIAligned rays a,
    /// with Rᵀa = `ra` and Rᵀ(a/‖a‖) = `rhat`.
    pub fn point_on_grid(&self, ra: &[f64; 3], rhat: &[f64; 3], s: f64) -> [f64; 3] {
        std::array::from_fn(|a| s * ra[a] + self.dist * rhat[a] - self.t_obj[a])
    }
}

/// The depth steps s_n = 2n/N_z − 1, n = 0 … N_z−1, nearest first.
pub(crate) fn steps(n_z: usize) -> Vec<f64> {
    (0..n_z).map(|n| 2.0 * n as f64 / n_z as f64 - 1.0).collect()
}

/// Ray `i` of a `[…,3]` slice in f64.
pub(crate) fn ray<T: WithDType>(rays: &[T], i: usize) -> [f64; 3] {
    [rays[3 * i].to_f64(), rays[3 * i + 1].to_f64(), rays[3 * i + 2].to_f64()]
}
