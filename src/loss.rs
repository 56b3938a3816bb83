//! The training losses of DProST (paper §3.5): grid matching (GM), grid distance (GD) and, as the ablation
//! baseline, point matching (PM). Each returns one value per sample `[B]`, is differentiable with respect to
//! the prediction, and detaches the ground truth. Lengths are in radius units.

use crate::custom_op::float_dispatch;
use crate::grid::{check_dims, check_float};
use crate::{Error, Result};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor, WithDType, D};
use rayon::prelude::*;

mod from_pose;
pub use from_pose::grid_matching_from_pose;

/// Added under each square root so that a zero distance has a finite gradient: ‖v‖ ≈ √(‖v‖² + ε), which
/// shifts a zero distance to 10⁻⁶ radius units and any other by less.
pub const DISTANCE_EPS: f64 = 1e-12;

/// The Euclidean norm along the last axis, √(Σ v² + `DISTANCE_EPS`).
fn smooth_norm(v: &Tensor) -> Result<Tensor> {
    Ok((v.sqr()?.sum(D::Minus1)? + DISTANCE_EPS)?.sqrt()?)
}

/// GM: the mean over grid points of ‖G_pred − G_gt‖₂ per sample (paper Eq. 5), for grids `[B, …, 3]` built on
/// the same rays (the same crop and K_crop). `gt` is detached. On the CPU this runs as one fused pass
/// (forward and backward, f64 arithmetic); elsewhere as [`grid_matching_stock`], which gives the same values.
pub fn grid_matching(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    check_grids(pred, gt)?;
    if !pred.device().is_cpu() {
        return grid_matching_stock(pred, gt);
    }
    Ok(pred.contiguous()?.apply_op2(&gt.detach().contiguous()?, FusedGridMatching)?)
}

/// GM from stock candle ops on any device (what [`grid_matching`] runs off the CPU).
pub fn grid_matching_stock(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    check_grids(pred, gt)?;
    let dist = smooth_norm(&(pred - gt.detach())?)?;
    Ok(dist.flatten_from(1)?.mean(1)?)
}

fn check_grids(pred: &Tensor, gt: &Tensor) -> Result<()> {
    if pred.dims() != gt.dims() || pred.dtype() != gt.dtype() {
        return Err(Error::invalid(
            "loss::grid_matching",
            format!(
                "predicted grid {:?} {:?} and GT grid {:?} {:?} must have the same shape and dtype",
                pred.dims(),
                pred.dtype(),
                gt.dims(),
                gt.dtype()
            ),
        ));
    }
    if pred.rank() < 2 || pred.dims().last() != Some(&3) || pred.elem_count() == 0 {
        return Err(Error::invalid(
            "loss::grid_matching: pred",
            format!("expected [B,…,3], got {:?}", pred.dims()),
        ));
    }
    check_float(pred, "loss::grid_matching: pred")
}

/// The contiguous slice of a CPU storage.
fn cpu_slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [T]> {
    crate::custom_op::contiguous(s, l, "grid matching input")
}

/// Fused GM over (pred, gt) → `[B]`; its backward runs [`GridMatchingGrad`].
struct FusedGridMatching;

impl FusedGridMatching {
    fn forward<T: WithDType>(pred: &[T], gt: &[T], b: usize) -> Vec<T> {
        let per = pred.len() / b;
        (0..b)
            .into_par_iter()
            .map(|i| {
                let (p, g) = (&pred[i * per..(i + 1) * per], &gt[i * per..(i + 1) * per]);
                let sum: f64 = p.chunks(3).zip(g.chunks(3)).map(|(p, g)| distance(p, g).0).sum();
                T::from_f64(sum / (per / 3) as f64)
            })
            .collect()
    }
}

/// ‖p − g‖ smoothed by `DISTANCE_EPS`, and the three differences.
fn distance<T: WithDType>(p: &[T], g: &[T]) -> (f64, [f64; 3]) {
    let d = [p[0].to_f64() - g[0].to_f64(), p[1].to_f64() - g[1].to_f64(), p[2].to_f64() - g[2].to_f64()];
    ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + DISTANCE_EPS).sqrt(), d)
}

impl CustomOp2 for FusedGridMatching {
    fn name(&self) -> &'static str {
        "dprost-grid-matching"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let b = l1.shape().dims()[0];
        let out = float_dispatch!(s1, "grid matching", |T| {
            Self::forward::<T>(cpu_slice(s1, l1)?, cpu_slice(s2, l2)?, b)
        });
        Ok((out, Shape::from(b)))
    }

    fn bwd(
        &self,
        pred: &Tensor,
        gt: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = pred.apply_op3_no_bwd(gt, &grad_res.contiguous()?, &GridMatchingGrad)?;
        Ok((Some(grad), None))
    }
}

/// d GM / d pred = (g_b / P)·(p − g)/‖p − g‖ over (pred, gt, grad `[B]`).
struct GridMatchingGrad;

impl GridMatchingGrad {
    fn backward<T: WithDType>(pred: &[T], gt: &[T], grad: &[T]) -> Vec<T> {
        let per = pred.len() / grad.len();
        let mut out = vec![T::zero(); pred.len()];
        out.par_chunks_mut(3).enumerate().with_min_len(1024).for_each(|(k, o)| {
            let scale = grad[3 * k / per].to_f64() / (per / 3) as f64;
            let (norm, d) = distance(&pred[3 * k..3 * k + 3], &gt[3 * k..3 * k + 3]);
            for a in 0..3 {
                o[a] = T::from_f64(scale * d[a] / norm);
            }
        });
        out
    }
}

impl CustomOp3 for GridMatchingGrad {
    fn name(&self) -> &'static str {
        "dprost-grid-matching-grad"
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
        let out = float_dispatch!(s1, "grid matching backward", |T| {
            Self::backward::<T>(cpu_slice(s1, l1)?, cpu_slice(s2, l2)?, cpu_slice(s3, l3)?)
        });
        Ok((out, l1.shape().clone()))
    }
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
