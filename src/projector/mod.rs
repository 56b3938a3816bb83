//! The projector of DProST (paper §3.4, DESIGN.md "Projector"): trilinear sampling of reference volumes
//! along the object-space grid and a first-hit z-buffer.
//!
//! Conventions: a volume has rgb `[N,3,S,S,S]` and mask `[N,S,S,S]` in index order `[z][y][x]` (x fastest) with
//! voxel i centred at c(i) = −1 + (2i+1)/S; grid component 0 (x) indexes the last axis. Sampling is trilinear
//! with zero outside the cube (corners outside contribute nothing). Along each ray, nearest first (grid index
//! n = 0 … N_z−1), the hit is the first sample whose interpolated mask is ≥ τ; the render is the interpolated
//! rgb at that sample and 0 where no sample hits.
//!
//! The render is differentiable with respect to the rgb volume and the grid (through the interpolation
//! weights of the hit sample). The hit selection is piecewise constant, so the mask gets no gradient.
//! Two implementations agree to rounding: [`ProjectorKind::Reference`] from stock candle ops (any device) and
//! [`ProjectorKind::Fused`], a CPU kernel that stops at the first hit and never builds a `[B,H,W,N_z,·]` tensor.

mod from_pose;
mod fused;
mod reference;

pub use from_pose::project_from_pose;

use crate::grid::{check_dims, check_float};
use crate::{Error, Result};
use candle_core::{DType, Tensor};

/// The default mask threshold τ of the z-buffer.
pub const DEFAULT_TAU: f64 = 0.5;

/// Which implementation [`project`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ProjectorKind {
    /// The fused CPU kernel (a candle CustomOp with its own backward). On a non-CPU device `project`
    /// falls back to [`ProjectorKind::Reference`], which gives the same result.
    #[default]
    Fused,
    /// Plain candle ops: trilinear gathers of every grid sample and a z-buffer by a minimum over depth.
    Reference,
}

/// Reference volumes: several objects' features side by side.
#[derive(Debug, Clone)]
pub struct Volume {
    /// Colour, `[N,3,S,S,S]`, index order `[z][y][x]`.
    pub rgb: Tensor,
    /// Occupancy in `[0, 1]`, `[N,S,S,S]`.
    pub mask: Tensor,
}

impl Volume {
    /// Builds a volume after checking that `rgb` is `[N,3,S,S,S]` and `mask` `[N,S,S,S]` of one float dtype.
    pub fn new(rgb: Tensor, mask: Tensor) -> Result<Self> {
        let v = Volume { rgb, mask };
        v.validate()?;
        Ok(v)
    }

    /// The number N of volumes.
    pub fn count(&self) -> usize {
        self.mask.dims().first().copied().unwrap_or(0)
    }

    /// The side S of each volume.
    pub fn size(&self) -> usize {
        self.mask.dims().get(1).copied().unwrap_or(0)
    }

    fn validate(&self) -> Result<()> {
        let dims = check_dims(&self.mask, "projector::Volume: mask", "[N,S,S,S]", &[None, None, None, None])?;
        let (n, s) = (dims[0], dims[1]);
        if dims[2] != s || dims[3] != s || n == 0 || s == 0 {
            return Err(Error::invalid(
                "projector::Volume: mask",
                format!("expected [N,S,S,S] with N, S ≥ 1, got {dims:?}"),
            ));
        }
        let pattern = format!("[{n},3,{s},{s},{s}] to match the mask");
        check_dims(
            &self.rgb,
            "projector::Volume: rgb",
            &pattern,
            &[Some(n), Some(3), Some(s), Some(s), Some(s)],
        )?;
        check_float(&self.mask, "projector::Volume: mask")?;
        if self.rgb.dtype() != self.mask.dtype() || !self.rgb.device().same_device(self.mask.device()) {
            return Err(Error::invalid("projector::Volume", "rgb and mask must share dtype and device"));
        }
        Ok(())
    }
}

/// The output of [`project`].
#[derive(Debug, Clone)]
pub struct Render {
    /// The first-hit colour, `[B,3,H,W]`; 0 where the ray has no hit.
    pub rgb: Tensor,
    /// 1 where the ray hits, else 0, `[B,1,H,W]` in the grid's dtype.
    pub hit: Tensor,
    /// The depth index n of the hit sample, `[B,H,W]` i64; −1 where the ray has no hit.
    pub depth_index: Tensor,
}

/// Renders `vol` along `grid` `[B,H,W,N_z,3]` (object space, from [`crate::grid::object_grid`]); sample b
/// uses volume `index[b]` (`index` is `[B]` of an integer dtype). `tau` is the mask threshold of the z-buffer.
///
/// Errors name the argument for wrong shapes, dtypes, devices or an index out of range.
pub fn project(vol: &Volume, index: &Tensor, grid: &Tensor, tau: f64, kind: ProjectorKind) -> Result<Render> {
    vol.validate()?;
    let dims =
        check_dims(grid, "projector::project: grid", "[B,H,W,N_z,3]", &[None, None, None, None, Some(3)])?;
    if grid.dtype() != vol.mask.dtype() || !grid.device().same_device(vol.mask.device()) {
        return Err(Error::invalid(
            "projector::project: grid",
            "grid and volume must share dtype and device",
        ));
    }
    let ids = volume_ids(index, dims[0], vol.count(), "projector::project: index")?;
    match kind {
        ProjectorKind::Fused if grid.device().is_cpu() => fused::project(vol, &ids, grid, tau),
        ProjectorKind::Fused => {
            tracing::debug!(
                "fused projector is CPU-only; using the reference projector on {:?}",
                grid.device()
            );
            reference::project(vol, &ids, grid, tau)
        }
        ProjectorKind::Reference => reference::project(vol, &ids, grid, tau),
    }
}

/// Checks `index` (`[B]`, an integer dtype, each entry below `n`) and returns its entries.
fn volume_ids(index: &Tensor, b: usize, n: usize, what: &str) -> Result<Vec<usize>> {
    check_dims(index, what, "[B] with the grid's batch", &[Some(b)])?;
    if !matches!(index.dtype(), DType::U8 | DType::U32 | DType::I64) {
        return Err(Error::invalid(what, format!("expected an integer dtype, got {:?}", index.dtype())));
    }
    let ids: Vec<i64> = index.to_dtype(DType::I64)?.to_vec1()?;
    if let Some(bad) = ids.iter().find(|&&i| i < 0 || i as usize >= n) {
        return Err(Error::invalid(what, format!("volume index {bad} out of range for {n} volumes")));
    }
    Ok(ids.into_iter().map(|i| i as usize).collect())
}
