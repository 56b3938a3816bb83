//! The training losses of DProST (paper §3.5): grid matching (GM), grid distance (GD) and, as the ablation
//! baseline, point matching (PM). Each returns one value per sample [B], is differentiable with respect to
//! the prediction, and detaches the ground truth. Lengths are in radius units.

use crate::grid::{check_dims, check_float};
use crate::{Error, Result};
use candle_core::{Tensor, D};

/// Added under each square root so that a zero distance has a finite gradient: ‖v‖ ≈ √(‖v‖² + ε), which
/// shifts a zero distance to 10⁻⁶ radius units and any other by less.
pub const DISTANCE_EPS: f64 = 1e-12;

/// The Euclidean norm along the last axis, √(Σ v² + `DISTANCE_EPS`).
fn smooth_norm(v: &Tensor) -> Result<Tensor> {
    Ok((v.sqr()?.sum(D::Minus1)? + DISTANCE_EPS)?.sqrt()?)
}

/// GM: the mean over grid points of ‖G_pred − G_gt‖₂ per sample (paper Eq. 5), for grids [B, …, 3] built on
/// the same rays (the same crop and K_crop). `gt` is detached.
pub fn grid_matching(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    if pred.dims() != gt.dims() {
        return Err(Error::invalid(
            "loss::grid_matching",
            format!("predicted grid {:?} and GT grid {:?} must have the same shape", pred.dims(), gt.dims()),
        ));
    }
    if pred.rank() < 2 || pred.dims().last() != Some(&3) {
        return Err(Error::invalid(
            "loss::grid_matching: pred",
            format!("expected [B,…,3], got {:?}", pred.dims()),
        ));
    }
    check_float(pred, "loss::grid_matching: pred")?;
    let dist = smooth_norm(&(pred - gt.detach())?)?;
    Ok(dist.flatten_from(1)?.mean(1)?)
}

/// GD: |‖t‖ − ‖t̄‖| per sample (paper Eq. 6) for translations `t`, `t_gt` [B,3]. `t_gt` is detached.
pub fn grid_distance(t: &Tensor, t_gt: &Tensor) -> Result<Tensor> {
    let dims = check_dims(t, "loss::grid_distance: t", "[B,3]", &[None, Some(3)])?;
    check_dims(t_gt, "loss::grid_distance: t_gt", "[B,3] like t", &[Some(dims[0]), Some(3)])?;
    check_float(t, "loss::grid_distance: t")?;
    let norm = smooth_norm(t)?;
    let norm_gt = smooth_norm(&t_gt.detach())?;
    Ok((norm - norm_gt)?.abs()?)
}

/// PM: the mean over model points of ‖(R p + t) − (R̄ p + t̄)‖₂ in camera space per sample, for `points`
/// [B,P,3] (one point set per sample) or [P,3] (shared), rotations [B,3,3] and translations [B,3].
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
