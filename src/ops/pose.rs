//! Batched pose arithmetic of DProST as candle ops: the initial translation from a box (supplementary
//! Eq. 8–10) and the disentangled pose update of the cascade (supplementary Eq. 5–7).
//!
//! All translations are in radius units (the object's bounding sphere has radius 1, diameter d = 2).

use super::check::{check_dims, check_float};
use super::rotation::rot6d_to_matrix;
use crate::compat::{BoxExtent, TranslationScale};
use crate::Result;
use candle_core::Tensor;

/// The element K[row, col] of every intrinsics matrix in `k` `[B,3,3]`, as `[B,1]`.
fn k_entry(k: &Tensor, row: usize, col: usize) -> Result<Tensor> {
    Ok(k.narrow(1, row, 1)?.narrow(2, col, 1)?.squeeze(2)?)
}

/// The initial translation t₀ `[B,3]` that fits the unit sphere into each box `bbox` `[B,4]` = (x, y, w, h) in
/// full-image pixels, given the full-image intrinsics `k` `[B,3,3]` (supplementary Eq. 8–10 with d = 2):
/// t_z = fx/w + fy/h, t_x = (c_x − p_x)·t_z/fx, t_y = (c_y − p_y)·t_z/fy, with (c_x, c_y) the box centre and
/// (p_x, p_y) the principal point. A box that runs off the image needs no special case.
pub fn initial_translation(bbox: &Tensor, k: &Tensor) -> Result<Tensor> {
    initial_translation_with(bbox, k, BoxExtent::Exact)
}

/// [`initial_translation`] with the depth fitted to the box extent `extent` says: w and h, or w + 1 and
/// h + 1 (the authors' `RT_from_boxes`).
pub fn initial_translation_with(bbox: &Tensor, k: &Tensor, extent: BoxExtent) -> Result<Tensor> {
    let dims = check_dims(bbox, "ops::pose::initial_translation: bbox", "[B,4]", &[None, Some(4)])?;
    check_dims(
        k,
        "ops::pose::initial_translation: k",
        "[B,3,3] with the batch of boxes",
        &[Some(dims[0]), Some(3), Some(3)],
    )?;
    check_float(bbox, "ops::pose::initial_translation: bbox")?;
    let c = |i: usize| bbox.narrow(1, i, 1);
    let (x, y, w, h) = (c(0)?, c(1)?, c(2)?, c(3)?);
    let centre_x = (&x + (&w * 0.5)?)?;
    let centre_y = (&y + (&h * 0.5)?)?;
    let (fx, fy, px, py) = (k_entry(k, 0, 0)?, k_entry(k, 1, 1)?, k_entry(k, 0, 2)?, k_entry(k, 1, 2)?);
    let (w, h) = match extent {
        BoxExtent::Exact => (w, h),
        BoxExtent::PlusOne => ((w + 1.0)?, (h + 1.0)?),
    };
    let tz = ((&fx / &w)? + (&fy / &h)?)?;
    let tx = ((centre_x - px)? * (&tz / &fx)?)?;
    let ty = ((centre_y - py)? * (&tz / &fy)?)?;
    Ok(Tensor::cat(&[&tx, &ty, &tz], 1)?)
}

/// One cascade update of the pose (`r` `[B,3,3]`, `t` `[B,3]`) by the network outputs `rot6` `[B,6]` and
/// `trans` `[B,3]` = (o_x, o_y, o_z), for crops of `crop_size` pixels with intrinsics `k_crop` `[B,3,3]`.
///
/// R_i = ΔR·R_{i−1} with ΔR = rot6d_to_matrix(rot6) (applied on the left, in the camera frame);
/// v_x = crop_size·o_x and v_y = crop_size·o_y are crop pixels, v_z = o_z; z_i = v_z·z_{i−1},
/// x_i/z_i = x_{i−1}/z_{i−1} + v_x/fx', y_i/z_i = y_{i−1}/z_{i−1} + v_y/fy' (fx', fy' of K_crop). So the
/// projected centre moves by (v_x, v_y) crop pixels, and (1,0,0,0,1,0), (0,0,1) is the identity update.
/// Returns (R_i, t_i), differentiable with respect to every input.
pub fn update_pose(
    r: &Tensor,
    t: &Tensor,
    rot6: &Tensor,
    trans: &Tensor,
    k_crop: &Tensor,
    crop_size: usize,
) -> Result<(Tensor, Tensor)> {
    update_pose_with(r, t, rot6, trans, k_crop, crop_size, TranslationScale::Crop)
}

/// [`update_pose`] with the x/y outputs scaled as `scale` says: by the crop size, or by fixed pixel counts
/// (the authors' 320 × 240).
pub fn update_pose_with(
    r: &Tensor,
    t: &Tensor,
    rot6: &Tensor,
    trans: &Tensor,
    k_crop: &Tensor,
    crop_size: usize,
    scale: TranslationScale,
) -> Result<(Tensor, Tensor)> {
    let dims = check_dims(r, "ops::pose::update_pose: r", "[B,3,3]", &[None, Some(3), Some(3)])?;
    let b = Some(dims[0]);
    check_dims(t, "ops::pose::update_pose: t", "[B,3]", &[b, Some(3)])?;
    check_dims(rot6, "ops::pose::update_pose: rot6", "[B,6]", &[b, Some(6)])?;
    check_dims(trans, "ops::pose::update_pose: trans", "[B,3]", &[b, Some(3)])?;
    check_dims(k_crop, "ops::pose::update_pose: k_crop", "[B,3,3]", &[b, Some(3), Some(3)])?;
    let delta = rot6d_to_matrix(rot6)?;
    let r_new = delta.matmul(r)?;
    let o = |i: usize| trans.narrow(1, i, 1);
    let (sx, sy) = match scale {
        TranslationScale::Crop => (crop_size as f64, crop_size as f64),
        TranslationScale::Pixels { x, y } => (x, y),
    };
    let (vx, vy, vz) = ((o(0)? * sx)?, (o(1)? * sy)?, o(2)?);
    let c = |i: usize| t.narrow(1, i, 1);
    let (x, y, z) = (c(0)?, c(1)?, c(2)?);
    let (fx, fy) = (k_entry(k_crop, 0, 0)?, k_entry(k_crop, 1, 1)?);
    let z_new = (&vz * &z)?;
    let x_new = (((&x / &z)? + (&vx / &fx)?)? * &z_new)?;
    let y_new = (((&y / &z)? + (&vy / &fy)?)? * &z_new)?;
    Ok((r_new, Tensor::cat(&[&x_new, &y_new, &z_new], 1)?))
}
