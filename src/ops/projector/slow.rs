//! The projector from stock candle ops, for any device.
//!
//! Occupancy: the mask is sampled trilinearly at every grid point (on the detached grid: the selection has
//! no gradient), and the first hit along a ray is min_n(n if mask ≥ τ else N_z). The hit point is gathered
//! from the (tracked) grid and the rgb volume is sampled there, so gradients reach the volume through
//! `index_select` (whose backward is `index_add`) and the grid through the fractional weights.

use super::{Projection, Render, VolumeStack};
use crate::compat::{HitRule, VoxelCoords};
use crate::Result;
use candle_core::{DType, Tensor};

/// See the module documentation; `ids` are validated volume indices, one per sample.
pub(super) fn project(vol: &VolumeStack, ids: &[usize], grid: &Tensor, how: &Projection) -> Result<Render> {
    let (b, h, w, n_z, _) = grid.dims5()?;
    let (n, s) = (vol.count(), vol.size());
    let (dtype, device) = (grid.dtype(), grid.device());
    let voxels = s * s * s;
    let base: Vec<i64> = ids.iter().map(|&i| (i * voxels) as i64).collect();
    let base = Tensor::from_vec(base, (b, 1, 1), device)?;

    let mask_flat = vol.mask.detach().reshape((n * voxels, 1))?;
    let points = grid.detach().reshape((b, h * w * n_z, 3))?;
    let mask = trilinear(&mask_flat, &base, &points, s, how.voxels)?.reshape((b, h, w, n_z))?;
    let steps = Tensor::arange(0u32, n_z as u32, device)?.to_dtype(dtype)?.broadcast_as((b, h, w, n_z))?;
    let (first, hit) = match how.hit {
        HitRule::FirstAbove => {
            let none = Tensor::full(n_z as f64, (b, h, w, n_z), device)?.to_dtype(dtype)?;
            let key = mask.ge(how.tau)?.where_cond(&steps.contiguous()?, &none)?;
            let first = key.min_keepdim(3)?; // [B,H,W,1]: depth index, or N_z for no hit
            let hit = first.lt(n_z as f64)?.to_dtype(dtype)?;
            (first, hit)
        }
        HitRule::WeightedArgmax => {
            // mask_n·(N_z − 1 − n); argmax returns the first of equal values.
            let key = mask.broadcast_mul(&steps.affine(-1.0, (n_z - 1) as f64)?)?;
            let first = key.argmax_keepdim(3)?.to_dtype(dtype)?;
            let hit = key.max_keepdim(3)?.gt(0.0)?.to_dtype(dtype)?;
            (first, hit)
        }
    };
    let select = first.clamp(0.0, (n_z - 1) as f64)?.to_dtype(DType::U32)?;
    let select = select.unsqueeze(4)?.broadcast_as((b, h, w, 1, 3))?.contiguous()?;
    let hit_points = grid.gather(&select, 3)?.reshape((b, h * w, 3))?;

    let rgb_flat = vol.rgb.permute((0, 2, 3, 4, 1))?.reshape((n * voxels, 3))?;
    let colour = trilinear(&rgb_flat, &base, &hit_points, s, how.voxels)?
        .broadcast_mul(&hit.reshape((b, h * w, 1))?)?;
    let rgb = colour.reshape((b, h, w, 3))?.permute((0, 3, 1, 2))?.contiguous()?;
    // first·hit + hit − 1 is the depth index for a hit and −1 otherwise.
    let depth_index = ((first * &hit)? + (&hit - 1.0)?)?.squeeze(3)?.to_dtype(DType::I64)?;
    Ok(Render { rgb, hit: hit.reshape((b, 1, h, w))?, depth_index })
}

/// Trilinear samples `[B,P,C]` of `values` `[N·S³, C]` (voxel-major, `[z][y][x]`) at `points` `[B,P,3]` in `[-1,1]`³
/// coordinates, voxel i at `coords`; sample b reads the volume that starts at row `base[b]` (`[B,1,1]` i64).
/// Corners outside the cube contribute zero.
fn trilinear(
    values: &Tensor,
    base: &Tensor,
    points: &Tensor,
    s: usize,
    coords: VoxelCoords,
) -> Result<Tensor> {
    let (b, p, _) = points.dims3()?;
    let c = values.dim(1)?;
    let half = s as f64 / 2.0;
    // The continuous voxel index: voxel i's coordinate ↦ i.
    let u = match coords {
        VoxelCoords::CellCentres => points.affine(half, half - 0.5)?,
        VoxelCoords::AlignCorners => points.affine((s - 1) as f64 / 2.0, (s - 1) as f64 / 2.0)?,
    };
    let lo = u.floor()?;
    let frac = (&u - &lo)?;
    // Per axis (x, y, z): the two corner indices, clamped into the volume, and their weights times validity.
    let mut index = Vec::with_capacity(3);
    let mut weight = Vec::with_capacity(3);
    for axis in 0..3 {
        let lo_a = lo.narrow(2, axis, 1)?;
        let frac_a = frac.narrow(2, axis, 1)?;
        let hi_a = (&lo_a + 1.0)?;
        let valid = |i: &Tensor| -> Result<Tensor> {
            Ok((i.ge(0.0)?.to_dtype(u.dtype())? * i.le((s - 1) as f64)?.to_dtype(u.dtype())?)?)
        };
        let w_lo = (frac_a.affine(-1.0, 1.0)? * valid(&lo_a)?)?;
        let w_hi = (&frac_a * valid(&hi_a)?)?;
        let clamp =
            |i: &Tensor| -> Result<Tensor> { Ok(i.clamp(0.0, (s - 1) as f64)?.to_dtype(DType::I64)?) };
        index.push([clamp(&lo_a)?, clamp(&hi_a)?]);
        weight.push([w_lo, w_hi]);
    }
    let mut acc = Tensor::zeros((b, p, c), values.dtype(), values.device())?;
    for dz in 0..2 {
        for dy in 0..2 {
            let row = base.broadcast_add(
                &(index[2][dz].affine((s * s) as f64, 0.0)? + index[1][dy].affine(s as f64, 0.0)?)?,
            )?;
            let w_zy = (&weight[2][dz] * &weight[1][dy])?;
            for dx in 0..2 {
                let flat = (&row + &index[0][dx])?.flatten_all()?;
                let term = values
                    .index_select(&flat, 0)?
                    .reshape((b, p, c))?
                    .broadcast_mul(&(&w_zy * &weight[0][dx])?)?;
                acc = (acc + term)?;
            }
        }
    }
    Ok(acc)
}
