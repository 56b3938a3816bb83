//! What the cascade reads and what its loss compares against, as tensors on the model's device.

use candle_core::Tensor;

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
    /// Which of the model's objects each row shows, `[B]` u32 (its reference volume).
    pub obj_index: Tensor,
    /// The rays through the crop pixels, `[B, S, S, 3]`, when the zoom-in made them (the authors' RoIAligned
    /// grid); `None`: the cascade computes unit rays from `k_crop`.
    pub rays: Option<Tensor>,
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
