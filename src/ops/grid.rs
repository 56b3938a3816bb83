//! The grid generator of DProST (paper §3.2): rays through the crop's pixel centres and the object-space
//! grid along them.
//!
//! Rays pass through crop-pixel centres: d(i, j) = normalise(K_crop⁻¹ · `[j + 0.5, i + 0.5, 1]`ᵀ). Along each
//! ray the depth steps s_n = 2n/N_z − 1 (n = 0 … N_z−1, nearest first) are pushed by the distance ‖t‖, so the
//! camera-space point is p = (‖t‖ + s_n)·d, and the object-space grid is G_obj = Rᵀ(p − t). Lengths are in
//! radius units. The loss and the projector compute grid points on the fly from the pose; [`object_grid`]
//! materialises the grid for whoever wants to look at it.

use super::check::{check_dims, check_float, check_like};
use crate::backend::Kernel;
use crate::compat::RayForm;
use crate::{Error, Result};
use candle_core::{DType, Device, Tensor, D};

mod cpu;
#[cfg(feature = "cuda")]
mod cuda;

/// Unit ray directions through the centres of a `size`×`size` crop with intrinsics `k_crop` `[B,3,3]`.
///
/// Returns `[B, size, size, 3]` (row i, column j), in the dtype and on the device of `k_crop`. The inverse of
/// K is the upper-triangular one, so a skew entry `K[0,1]` is honoured; the last row must be (0, 0, 1).
pub fn rays(k_crop: &Tensor, size: usize) -> Result<Tensor> {
    let dims = check_dims(k_crop, "grid::rays: k_crop", "[B,3,3]", &[None, Some(3), Some(3)])?;
    check_float(k_crop, "grid::rays: k_crop")?;
    if size == 0 {
        return Err(Error::argument("grid::rays: size", "the crop size must be at least 1"));
    }
    let b = dims[0];
    let entry = |r: usize, c: usize| -> Result<Tensor> { Ok(k_crop.narrow(1, r, 1)?.narrow(2, c, 1)?) };
    let (fx, skew, cx, fy, cy) = (entry(0, 0)?, entry(0, 1)?, entry(0, 2)?, entry(1, 1)?, entry(1, 2)?);
    let centres = pixel_centres(size, k_crop.dtype(), k_crop.device())?;
    // y' = (v − cy)/fy over rows, x' = (u − cx − skew·y')/fx over rows and columns.
    let y = centres.reshape((1, size, 1))?.broadcast_sub(&cy)?.broadcast_div(&fy)?; // [B,H,1]
    let x = centres
        .reshape((1, 1, size))?
        .broadcast_sub(&cx)?
        .broadcast_sub(&y.broadcast_mul(&skew)?)?
        .broadcast_div(&fx)?; // [B,H,W]
    let shape = (b, size, size);
    let y = y.broadcast_as(shape)?.contiguous()?;
    let z = Tensor::ones(shape, k_crop.dtype(), k_crop.device())?;
    let d = Tensor::stack(&[&x, &y, &z], 3)?;
    let norm = d.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
    Ok(d.broadcast_div(&norm)?)
}

/// The pixel-centre coordinates 0.5, 1.5, …, size − 0.5.
fn pixel_centres(size: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    Ok(Tensor::arange(0u32, size as u32, device)?.to_dtype(dtype)?.affine(1.0, 0.5)?)
}

/// The depth steps s_n = 2n/N_z − 1, n = 0 … N_z−1 (paper Eq. 2), nearest first: `[N_z]`.
pub fn depth_steps(n_z: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    if n_z == 0 {
        return Err(Error::argument(
            "grid::depth_steps: n_z",
            "the number of depth steps must be at least 1",
        ));
    }
    Ok(Tensor::arange(0u32, n_z as u32, device)?.to_dtype(dtype)?.affine(2.0 / n_z as f64, -1.0)?)
}

/// The object-space grid G_obj = Rᵀ((‖t‖ + s_n)·d − t) for rays `rays` `[B,H,W,3]`, rotation `r` `[B,3,3]`
/// (model → camera) and translation `t` `[B,3]` in radius units, with `n_z` depth steps: `[B, H, W, N_z, 3]`.
///
/// The slab `[‖t‖ − 1, ‖t‖ + 1 − 2/N_z]` along each ray contains every entry point of the unit sphere, so the
/// visible surface is always sampled. On the CPU this is one fused pass (f64 arithmetic, the result rounded
/// once); elsewhere [`object_grid_slow`]. The grid is a value, not tracked: the method differentiates the
/// loss from the poses directly; [`object_grid_slow`] is differentiable with respect to `rays`, `r` and `t`.
pub fn object_grid(rays: &Tensor, r: &Tensor, t: &Tensor, n_z: usize) -> Result<Tensor> {
    check_grid_inputs(rays, r, t, n_z)?;
    match Kernel::select_with_cuda(&[rays, r, t]) {
        Kernel::Fused => cpu::object_grid(rays, r, t, n_z),
        Kernel::Slow => Ok(object_grid_slow(rays, r, t, n_z)?.detach()),
    }
}

/// Checks the arguments of [`object_grid`]; returns the batch size.
fn check_grid_inputs(rays: &Tensor, r: &Tensor, t: &Tensor, n_z: usize) -> Result<usize> {
    let dims = check_dims(rays, "grid::object_grid: rays", "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    check_dims(r, "grid::object_grid: r", "[B,3,3] with the batch of rays", &[Some(b), Some(3), Some(3)])?;
    check_dims(t, "grid::object_grid: t", "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_float(rays, "grid::object_grid: rays")?;
    check_like(rays, "grid::object_grid", &[(r, "r"), (t, "t")])?;
    depth_steps(n_z, rays.dtype(), rays.device())?;
    Ok(b)
}

/// [`object_grid`] from plain candle ops on any device, differentiable with respect to `rays`, `r` and `t`.
pub fn object_grid_slow(rays: &Tensor, r: &Tensor, t: &Tensor, n_z: usize) -> Result<Tensor> {
    let b = check_grid_inputs(rays, r, t, n_z)?;
    let (h, w) = (rays.dim(1)?, rays.dim(2)?);
    let steps = depth_steps(n_z, rays.dtype(), rays.device())?;
    let dist = t.sqr()?.sum_keepdim(1)?.sqrt()?;
    let depth = dist.broadcast_add(&steps.unsqueeze(0)?)?; // [B,Z]

    // Row vectors: (Rᵀ d)ᵀ = dᵀ R, so one small matmul per batch rotates every ray ([B,HW,3]) and t.
    let rotated = rays.reshape((b, h * w, 3))?.matmul(r)?;
    let t_obj = t.unsqueeze(1)?.matmul(r)?;

    // G[b, ray, n, :] = depth[b,n]·rotated[b,ray,:] − t_obj[b,:] as one GEMM per batch that writes the big
    // tensor once: [rotated | 1] [B,HW,4] times M [B,4,N_z·3], with M[k, 3n+a] = depth[b,n]·δ(k,a) for
    // k < 3 and M[3, 3n+a] = −t_obj[b,a]. Its backward is two GEMMs as well.
    let eye = Tensor::eye(3, rays.dtype(), rays.device())?.reshape((1, 3, 1, 3))?;
    let scale = depth.reshape((b, 1, n_z, 1))?.broadcast_mul(&eye)?.reshape((b, 3, n_z * 3))?;
    let shift = t_obj.neg()?.unsqueeze(2)?.broadcast_as((b, 1, n_z, 3))?.reshape((b, 1, n_z * 3))?;
    let m = Tensor::cat(&[&scale, &shift], 1)?; // [B,4,N_z·3]
    let ones = Tensor::ones((b, h * w, 1), rays.dtype(), rays.device())?;
    let homogeneous = Tensor::cat(&[&rotated, &ones], 2)?; // [B,HW,4]
    let grid = homogeneous.matmul(&m)?.reshape((b, h, w, n_z, 3))?;
    Ok(grid)
}

/// The object-space grid `[B, H, W, N_z, 3]` of rays made the `form` way, from plain candle ops:
/// [`object_grid_slow`] for unit rays, or for the authors' RoIAligned rays a (neither unit nor non-zero
/// everywhere) G = Rᵀ(s_n·a + ‖t‖·â − t) with â = a/max(‖a‖, 10⁻¹²) (their `grid_pushing`).
pub fn object_grid_for(form: RayForm, rays: &Tensor, r: &Tensor, t: &Tensor, n_z: usize) -> Result<Tensor> {
    if form == RayForm::Analytic {
        return object_grid_slow(rays, r, t, n_z);
    }
    let b = check_grid_inputs(rays, r, t, n_z)?;
    let (h, w) = (rays.dim(1)?, rays.dim(2)?);
    let steps = depth_steps(n_z, rays.dtype(), rays.device())?.reshape((1, 1, n_z, 1))?;
    let a = rays.reshape((b, h * w, 3))?;
    let unit = a.broadcast_div(&a.sqr()?.sum_keepdim(2)?.sqrt()?.maximum(1e-12)?)?;
    let dist = t.sqr()?.sum_keepdim(1)?.sqrt()?.unsqueeze(2)?; // [B,1,1]
                                                               // Row vectors: (Rᵀv)ᵀ = vᵀR.
    let base = unit.matmul(r)?.broadcast_mul(&dist)?.broadcast_sub(&t.unsqueeze(1)?.matmul(r)?)?;
    let along = a.matmul(r)?.unsqueeze(2)?.broadcast_mul(&steps)?; // [B,HW,N_z,3]
    Ok(along.broadcast_add(&base.unsqueeze(2)?)?.reshape((b, h, w, n_z, 3))?)
}
