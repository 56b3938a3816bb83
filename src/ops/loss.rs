//! The training losses of DProST (paper §3.5): grid matching (GM), grid distance (GD) and, as the ablation
//! baseline, point matching (PM). Each returns one value per sample `[B]`, is differentiable with respect to
//! the prediction, and detaches the ground truth. Lengths are in radius units.

use super::check::{check_dims, check_float, check_like};
use super::grid::{depth_steps, object_grid_slow};
use crate::backend::Kernel;
use crate::{Error, Result};
use candle_core::{Tensor, D};

mod cpu;
#[cfg(feature = "cuda")]
mod cuda;

/// Added under each square root so that a zero distance has a finite gradient: ‖v‖ ≈ √(‖v‖² + ε), which
/// shifts a zero distance to 10⁻⁶ radius units and any other by less.
pub const DISTANCE_EPS: f64 = 1e-12;

/// The Euclidean norm along the last axis, √(Σ v² + `DISTANCE_EPS`).
fn smooth_norm(v: &Tensor) -> Result<Tensor> {
    Ok((v.sqr()?.sum(D::Minus1)? + DISTANCE_EPS)?.sqrt()?)
}

/// GM (paper Eq. 5): the mean over grid points of ‖G_pred − G_gt‖₂ between the object grids of the predicted
/// pose (`r` `[B,3,3]`, `t` `[B,3]`) and the GT pose (`r_gt`, `t_gt`, detached) on the same `rays` `[B,H,W,3]`
/// with `n_z` depth steps: `[B]`, differentiable with respect to `r` and `t` (the norm ‖t‖ that pushes the
/// depth slab included); `rays` get no gradient.
///
/// On the CPU no grid is built: a fused op evaluates every point on the fly in f64 and returns the pose
/// gradient beside the value. Elsewhere it runs [`grid_matching_slow`].
pub fn grid_matching(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<Tensor> {
    check_grid_matching(rays, r, t, r_gt, t_gt, n_z)?;
    match Kernel::select_with_cuda(&[rays, r, t, r_gt, t_gt]) {
        Kernel::Fused => cpu::grid_matching(rays, r, t, r_gt, t_gt, n_z),
        Kernel::Slow => grid_matching_slow(rays, r, t, r_gt, t_gt, n_z),
    }
}

/// [`grid_matching`] from plain candle ops on any device: both object grids, their point distances and the
/// mean.
pub fn grid_matching_slow(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<Tensor> {
    check_grid_matching(rays, r, t, r_gt, t_gt, n_z)?;
    let rays = rays.detach();
    let gt = object_grid_slow(&rays, &r_gt.detach(), &t_gt.detach(), n_z)?;
    let pred = object_grid_slow(&rays, r, t, n_z)?;
    Ok(smooth_norm(&(pred - gt)?)?.flatten_from(1)?.mean(1)?)
}

/// Checks the arguments of [`grid_matching`].
fn check_grid_matching(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<()> {
    const WHAT: &str = "loss::grid_matching";
    let dims = check_dims(rays, &format!("{WHAT}: rays"), "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    let pose_shape = "[B,3,3] with the batch of rays";
    check_dims(r, &format!("{WHAT}: r"), pose_shape, &[Some(b), Some(3), Some(3)])?;
    check_dims(r_gt, &format!("{WHAT}: r_gt"), pose_shape, &[Some(b), Some(3), Some(3)])?;
    check_dims(t, &format!("{WHAT}: t"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_dims(t_gt, &format!("{WHAT}: t_gt"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_float(rays, &format!("{WHAT}: rays"))?;
    check_like(rays, WHAT, &[(r, "r"), (t, "t"), (r_gt, "r_gt"), (t_gt, "t_gt")])?;
    if dims[1] * dims[2] == 0 {
        return Err(Error::argument(format!("{WHAT}: rays"), format!("no rays in {dims:?}")));
    }
    depth_steps(n_z, rays.dtype(), rays.device())?;
    Ok(())
}

/// GD: |‖t‖ − ‖t̄‖| per sample (paper Eq. 6) for translations `t`, `t_gt` `[B,3]`. `t_gt` is detached.
pub fn grid_distance(t: &Tensor, t_gt: &Tensor) -> Result<Tensor> {
    let dims = check_dims(t, "loss::grid_distance: t", "[B,3]", &[None, Some(3)])?;
    check_dims(t_gt, "loss::grid_distance: t_gt", "[B,3] like t", &[Some(dims[0]), Some(3)])?;
    check_float(t, "loss::grid_distance: t")?;
    let norm = smooth_norm(t)?;
    let norm_gt = smooth_norm(&t_gt.detach())?;
    Ok((norm - norm_gt)?.abs()?)
}

/// PM: the mean over model points of ‖(R p + t) − (R̄ p + t̄)‖₂ in camera space per sample, for `points`
/// `[B,P,3]` (one point set per sample) or `[P,3]` (shared), rotations `[B,3,3]` and translations `[B,3]`.
/// The ground-truth pose is detached.
pub fn point_matching(
    points: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
) -> Result<Tensor> {
    let dims = check_dims(r, "loss::point_matching: r", "[B,3,3]", &[None, Some(3), Some(3)])?;
    let b = dims[0];
    check_dims(t, "loss::point_matching: t", "[B,3]", &[Some(b), Some(3)])?;
    check_dims(r_gt, "loss::point_matching: r_gt", "[B,3,3]", &[Some(b), Some(3), Some(3)])?;
    check_dims(t_gt, "loss::point_matching: t_gt", "[B,3]", &[Some(b), Some(3)])?;
    check_float(points, "loss::point_matching: points")?;
    let points = match points.rank() {
        2 => {
            check_dims(points, "loss::point_matching: points", "[P,3]", &[None, Some(3)])?;
            points.unsqueeze(0)?.broadcast_as((b, points.dim(0)?, 3))?.contiguous()?
        }
        _ => {
            check_dims(
                points,
                "loss::point_matching: points",
                "[B,P,3] or [P,3]",
                &[Some(b), None, Some(3)],
            )?;
            points.clone()
        }
    };
    let transform = |r: &Tensor, t: &Tensor| -> Result<Tensor> {
        Ok(points.matmul(&r.transpose(1, 2)?)?.broadcast_add(&t.unsqueeze(1)?)?)
    };
    let pred = transform(r, t)?;
    let gt = transform(&r_gt.detach(), &t_gt.detach())?;
    Ok(smooth_norm(&(pred - gt)?)?.mean(1)?)
}
