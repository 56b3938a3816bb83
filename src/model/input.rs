//! What the cascade reads and what its loss compares against, as tensors on the model's device.

use crate::error::Result;
use crate::geometry::{BBox, Intrinsics};
use candle_core::{Device, Tensor};

/// One batch of zoom-in crops for the cascade (f32 unless said otherwise).
#[derive(Debug, Clone)]
pub struct CascadeInput {
    /// The crops, `[B, 3, S, S]` in [0, 1].
    pub crop: Tensor,
    /// The crops' intrinsics K_crop, `[B, 3, 3]`.
    pub k_crop: Tensor,
    /// The intrinsics K of the frames the crops were taken from, `[B, 3, 3]`: the full images (or, under the
    /// authors' conventions, the resized ones).
    pub k_full: Tensor,
    /// The boxes the crops were zoomed from, `[B, 4]` as x, y, w, h in those frames' pixels (not squared).
    pub bbox: Tensor,
    /// Which of the model's objects each row shows, `[B]` u32 (its reference volume), on the CPU whatever the
    /// device of the rest: the renderer reads it on the host, which costs a GPU no round trip.
    pub obj_index: Tensor,
    /// The rays through the crop pixels, `[B, S, S, 3]`, when the zoom-in made them (the authors' RoIAligned
    /// grid); `None`: the cascade computes unit rays from `k_crop`.
    pub rays: Option<Tensor>,
}

/// One row of a [`CascadeInput`] before stacking.
#[derive(Debug, Clone, Copy)]
pub struct InputRow<'a> {
    /// The crop, planar `[3, S, S]`.
    pub crop: &'a [f32],
    /// Its intrinsics K_crop.
    pub k_crop: &'a Intrinsics,
    /// The intrinsics of the frame it was taken from.
    pub k_full: &'a Intrinsics,
    /// The (unsquared) box in that frame's pixels.
    pub bbox: &'a BBox,
    /// Which of the model's objects it shows.
    pub obj_index: u32,
    /// The rays through its pixels `[S, S, 3]`, when the zoom-in made them.
    pub rays: Option<&'a [f32]>,
}

impl CascadeInput {
    /// Stacks `rows` (crops of `size`×`size` pixels) onto `device` (the object indices onto the CPU); the rays
    /// are kept when every row has them.
    pub fn stack(rows: &[InputRow], size: usize, device: &Device) -> Result<Self> {
        let b = rows.len();
        let k3 = |k: &Intrinsics| k.row_major().map(|v| v as f32);
        let crops: Vec<f32> = rows.iter().flat_map(|r| r.crop.iter().copied()).collect();
        let k_crop: Vec<f32> = rows.iter().flat_map(|r| k3(r.k_crop)).collect();
        let k_full: Vec<f32> = rows.iter().flat_map(|r| k3(r.k_full)).collect();
        let bbox: Vec<f32> =
            rows.iter().flat_map(|r| [r.bbox.x, r.bbox.y, r.bbox.w, r.bbox.h]).map(|v| v as f32).collect();
        let obj_index: Vec<u32> = rows.iter().map(|r| r.obj_index).collect();
        let rays = match rows.iter().map(|r| r.rays).collect::<Option<Vec<&[f32]>>>() {
            Some(rays) if !rays.is_empty() => {
                Some(Tensor::from_vec(rays.concat(), (b, size, size, 3), device)?)
            }
            _ => None,
        };
        Ok(CascadeInput {
            crop: Tensor::from_vec(crops, (b, 3, size, size), device)?,
            k_crop: Tensor::from_vec(k_crop, (b, 3, 3), device)?,
            k_full: Tensor::from_vec(k_full, (b, 3, 3), device)?,
            bbox: Tensor::from_vec(bbox, (b, 4), device)?,
            obj_index: Tensor::from_vec(obj_index, b, &Device::Cpu)?,
            rays,
        })
    }
}

/// The ground-truth pose of each row of a [`CascadeInput`], in radius units.
#[derive(Debug, Clone)]
pub struct PoseTarget {
    /// Rotations, `[B, 3, 3]`.
    pub r: Tensor,
    /// Translations divided by the object's radius, `[B, 3]`.
    pub t: Tensor,
    /// The rows' symmetric GT poses, of which the loss takes the nearest; `None` when every row has only its
    /// GT pose.
    pub symmetric: Option<SymmetricPoses>,
}

/// Every row's GT pose composed with each symmetry of its object (the identity first), row after row.
#[derive(Debug, Clone)]
pub struct SymmetricPoses {
    /// Rotations, `[C, 3, 3]` with C the sum of `counts`.
    pub r: Tensor,
    /// Translations in radius units, `[C, 3]`.
    pub t: Tensor,
    /// How many poses each row has.
    pub counts: Vec<usize>,
}
