//! The training losses of DProST (paper §3.5): grid matching (GM), grid distance (GD) and, as the ablation
//! baseline, point matching (PM). Each returns one value per sample `[B]`, is differentiable with respect to
//! the prediction, and detaches the ground truth. Lengths are in radius units.

use super::check::{check_dims, check_float, check_like};
use super::grid::{depth_steps, object_grid_slow};
use crate::backend::Kernel;
use crate::{Error, Result};
use candle_core::{DType, Tensor, D};

pub mod candidates;
mod cpu;
#[cfg(feature = "cuda")]
mod cuda;
mod screen;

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
/// depth slab included); `rays` get no gradient. It is [`grid_matching_min`] with one GT pose per sample.
pub fn grid_matching(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<Tensor> {
    grid_matching_min(rays, r, t, r_gt, t_gt, &one_each(rays), n_z)
}

/// GM against the nearest of each sample's GT candidates: sample i has `counts[i]` of them, row after row in
/// `r_gt` `[C,3,3]` and `t_gt` `[C,3]` (C = Σ counts; a symmetric object's equivalent GT poses). Returns the
/// smallest GM of each sample, `[B]`; the gradient flows through the candidate that gives it. A sample with
/// one candidate gets exactly the value and gradient of [`grid_matching`].
///
/// No grid is built on the CPU or a CUDA device: a fused op evaluates every point on the fly in f64 and
/// returns the pose gradient beside the value. On the CPU it screens a sample's candidates on a coarse grid
/// first and sums exactly only those that can be nearest; on a GPU it sums every candidate exactly, in passes
/// that bound the memory of the per-ray terms. Elsewhere it runs [`grid_matching_min_slow`].
pub fn grid_matching_min(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    counts: &[usize],
    n_z: usize,
) -> Result<Tensor> {
    check_grid_matching(rays, r, t, r_gt, t_gt, counts, n_z)?;
    match Kernel::select_with_cuda(&[rays, r, t, r_gt, t_gt]) {
        Kernel::Fused => cpu::grid_matching(rays, r, t, r_gt, t_gt, counts, n_z),
        Kernel::Slow => grid_matching_min_slow(rays, r, t, r_gt, t_gt, counts, n_z),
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
    grid_matching_min_slow(rays, r, t, r_gt, t_gt, &one_each(rays), n_z)
}

/// [`grid_matching_min`] from plain candle ops on any device: the GM of every candidate without gradient (B
/// candidates at a time, so no more memory than one GM of the batch), each sample's smallest, and the GM of
/// that candidate with gradient.
pub fn grid_matching_min_slow(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    counts: &[usize],
    n_z: usize,
) -> Result<Tensor> {
    check_grid_matching(rays, r, t, r_gt, t_gt, counts, n_z)?;
    let rays = rays.detach();
    let (r_near, t_near) = nearest(counts, r_gt, t_gt, |rows, r_c, t_c| {
        let pick = |x: &Tensor| x.detach().index_select(rows, 0);
        grids_distance(&pick(&rays)?, &pick(r)?, &pick(t)?, r_c, t_c, n_z)
    })?;
    grids_distance(&rays, r, t, &r_near, &t_near, n_z)
}

/// The mean point distance between the object grids of (`r`, `t`) and of the detached (`r_gt`, `t_gt`).
fn grids_distance(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    n_z: usize,
) -> Result<Tensor> {
    let gt = object_grid_slow(rays, &r_gt.detach(), &t_gt.detach(), n_z)?;
    let pred = object_grid_slow(rays, r, t, n_z)?;
    Ok(smooth_norm(&(pred - gt)?)?.flatten_from(1)?.mean(1)?)
}

/// One GT candidate for each of the batch of `rays`.
fn one_each(rays: &Tensor) -> Vec<usize> {
    vec![1; rays.dims().first().copied().unwrap_or(0)]
}

/// Each sample's nearest GT candidate as `[B,3,3]` and `[B,3]`: the candidates themselves when every sample
/// has one, else the one with the smallest `loss`, first on ties. `loss(rows, r_c, t_c)` gives the loss of the
/// candidates `r_c`, `t_c` against the predictions of the samples `rows` (u32), without gradient; it is
/// called on at most B candidates at a time.
fn nearest(
    counts: &[usize],
    r_gt: &Tensor,
    t_gt: &Tensor,
    loss: impl Fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>,
) -> Result<(Tensor, Tensor)> {
    if counts.iter().all(|&k| k == 1) {
        return Ok((r_gt.clone(), t_gt.clone()));
    }
    let owners = candidates::owners(counts);
    let mut losses = Vec::with_capacity(owners.len());
    for (n, rows) in owners.chunks(counts.len()).enumerate() {
        let (start, len) = (n * counts.len(), rows.len());
        let rows = Tensor::new(rows, r_gt.device())?;
        let value = loss(&rows, &r_gt.narrow(0, start, len)?, &t_gt.narrow(0, start, len)?)?;
        losses.extend(value.to_dtype(DType::F64)?.to_vec1::<f64>()?);
    }
    let mut chosen = Vec::with_capacity(counts.len());
    let mut start = 0;
    for &k in counts {
        let best = (start..start + k).fold(start, |best, c| if losses[c] < losses[best] { c } else { best });
        chosen.push(best as u32);
        start += k;
    }
    let chosen = Tensor::new(chosen, r_gt.device())?;
    Ok((r_gt.index_select(&chosen, 0)?, t_gt.index_select(&chosen, 0)?))
}

/// Checks the arguments of [`grid_matching_min`].
fn check_grid_matching(
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    counts: &[usize],
    n_z: usize,
) -> Result<()> {
    const WHAT: &str = "loss::grid_matching";
    let dims = check_dims(rays, &format!("{WHAT}: rays"), "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    let pose_shape = "[B,3,3] with the batch of rays";
    check_dims(r, &format!("{WHAT}: r"), pose_shape, &[Some(b), Some(3), Some(3)])?;
    check_dims(t, &format!("{WHAT}: t"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    let c = check_candidates(counts, b, WHAT)?;
    let (gt_r, gt_t) = if c == b {
        (pose_shape.to_string(), "[B,3] with the batch of rays".to_string())
    } else {
        (format!("[{c},3,3], the sum of the counts"), format!("[{c},3], the sum of the counts"))
    };
    check_dims(r_gt, &format!("{WHAT}: r_gt"), &gt_r, &[Some(c), Some(3), Some(3)])?;
    check_dims(t_gt, &format!("{WHAT}: t_gt"), &gt_t, &[Some(c), Some(3)])?;
    check_float(rays, &format!("{WHAT}: rays"))?;
    check_like(rays, WHAT, &[(r, "r"), (t, "t"), (r_gt, "r_gt"), (t_gt, "t_gt")])?;
    if dims[1] * dims[2] == 0 {
        return Err(Error::argument(format!("{WHAT}: rays"), format!("no rays in {dims:?}")));
    }
    depth_steps(n_z, rays.dtype(), rays.device())?;
    Ok(())
}

/// Checks that there are `b` candidate counts, each at least 1; returns their sum.
fn check_candidates(counts: &[usize], b: usize, what: &str) -> Result<usize> {
    if counts.len() != b || counts.contains(&0) {
        return Err(Error::argument(
            format!("{what}: counts"),
            format!("expected one count ≥ 1 for each of the {b} samples, got {counts:?}"),
        ));
    }
    Ok(counts.iter().sum())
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

/// PM against the nearest of each sample's GT candidates (`counts`, `r_gt` `[C,3,3]` and `t_gt` `[C,3]` as in
/// [`grid_matching_min`]): the smallest PM of each sample, `[B]`, with the gradient through the candidate that
/// gives it.
pub fn point_matching_min(
    points: &Tensor,
    r: &Tensor,
    t: &Tensor,
    r_gt: &Tensor,
    t_gt: &Tensor,
    counts: &[usize],
) -> Result<Tensor> {
    let dims = check_dims(r, "loss::point_matching: r", "[B,3,3]", &[None, Some(3), Some(3)])?;
    check_dims(t, "loss::point_matching: t", "[B,3]", &[Some(dims[0]), Some(3)])?;
    let c = check_candidates(counts, dims[0], "loss::point_matching")?;
    check_dims(
        r_gt,
        "loss::point_matching: r_gt",
        "[C,3,3], the sum of the counts",
        &[Some(c), Some(3), Some(3)],
    )?;
    check_dims(t_gt, "loss::point_matching: t_gt", "[C,3], the sum of the counts", &[Some(c), Some(3)])?;
    let (r_near, t_near) = nearest(counts, r_gt, t_gt, |rows, r_c, t_c| {
        let pick = |x: &Tensor| x.detach().index_select(rows, 0);
        let points = if points.rank() == 3 { pick(points)? } else { points.clone() };
        point_matching(&points, &pick(r)?, &pick(t)?, r_c, t_c)
    })?;
    point_matching(points, r, t, &r_near, &t_near)
}
