//! The continuous 6-D rotation representation (Zhou et al., CVPR 2019) as batched candle ops.
//!
//! Convention (the one of CosyPose and of the DProST code, supplementary Eq. 11–13): the six numbers are the
//! first two *columns* of the rotation, (R₀₀, R₁₀, R₂₀, R₀₁, R₁₁, R₂₁). Gram–Schmidt: r₁ = e₁/‖e₁‖,
//! r₃ = normalise(r₁ × e₂), r₂ = r₃ × r₁, and R = `[r₁ r₂ r₃]` column by column. The identity is (1,0,0,0,1,0).

use super::check::{check_dims, check_float};
use crate::Result;
use candle_core::{Tensor, D};

/// Norms below this are clamped before dividing, so a degenerate input gives a finite (if arbitrary) result.
const MIN_NORM: f64 = 1e-12;

/// Converts 6-D vectors `x` `[B,6]` (e₁ then e₂) to rotation matrices `[B,3,3]` by Gram–Schmidt.
pub fn rot6d_to_matrix(x: &Tensor) -> Result<Tensor> {
    check_dims(x, "rotation::rot6d_to_matrix: x", "[B,6]", &[None, Some(6)])?;
    check_float(x, "rotation::rot6d_to_matrix: x")?;
    let e1 = x.narrow(1, 0, 3)?;
    let e2 = x.narrow(1, 3, 3)?;
    let r1 = normalize(&e1)?;
    let r3 = normalize(&cross(&r1, &e2)?)?;
    let r2 = cross(&r3, &r1)?;
    Ok(Tensor::stack(&[&r1, &r2, &r3], 2)?)
}

/// The 6-D representation `[B,6]` of rotation matrices `r` `[B,3,3]`: their first two columns.
pub fn matrix_to_rot6d(r: &Tensor) -> Result<Tensor> {
    check_dims(r, "rotation::matrix_to_rot6d: r", "[B,3,3]", &[None, Some(3), Some(3)])?;
    let c0 = r.narrow(2, 0, 1)?.squeeze(2)?;
    let c1 = r.narrow(2, 1, 1)?.squeeze(2)?;
    Ok(Tensor::cat(&[&c0, &c1], 1)?)
}

/// Row-wise cross product of two `[B,3]` tensors.
pub(crate) fn cross(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = |t: &Tensor, i: usize| t.narrow(1, i, 1);
    let (a0, a1, a2) = (c(a, 0)?, c(a, 1)?, c(a, 2)?);
    let (b0, b1, b2) = (c(b, 0)?, c(b, 1)?, c(b, 2)?);
    let x = ((&a1 * &b2)? - (&a2 * &b1)?)?;
    let y = ((&a2 * &b0)? - (&a0 * &b2)?)?;
    let z = ((&a0 * &b1)? - (&a1 * &b0)?)?;
    Ok(Tensor::cat(&[&x, &y, &z], 1)?)
}

/// Each row of `v` `[B,3]` divided by its norm (clamped below by `MIN_NORM`).
fn normalize(v: &Tensor) -> Result<Tensor> {
    let norm = v.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(MIN_NORM)?;
    Ok(v.broadcast_div(&norm)?)
}
