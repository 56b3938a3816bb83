//! The projector of DProST (paper §3.4): trilinear sampling of reference volumes along the object grid of
//! the current pose and a first-hit z-buffer.
//!
//! Conventions: a volume has rgb `[N,3,S,S,S]` and mask `[N,S,S,S]` in index order `[z][y][x]` (x fastest) with
//! voxel i centred at c(i) = −1 + (2i+1)/S; grid component 0 (x) indexes the last axis. Sampling is trilinear
//! with zero outside the cube (corners outside contribute nothing). Along each ray, nearest first (grid index
//! n = 0 … N_z−1), the hit is the first sample whose interpolated mask is ≥ τ; the render is the interpolated
//! rgb at that sample and 0 where no sample hits.
//!
//! Under the authors' conventions ([`Projection`] from [`crate::compat::Conventions`]) voxel i is at
//! −1 + 2i/(S − 1), the hit is the sample maximising mask_n·(N_z − 1 − n) (the first of equals; a hit where
//! that is > 0) and grid points are s_n·a + ‖t‖·a/‖a‖ on their RoIAligned rays a.
//!
//! [`project`] is what the method runs: on the CPU a fused kernel that computes each grid point from the pose
//! as it marches and stops at the first hit, so no `[B,H,W,N_z,·]` tensor exists. Its render is a value: the
//! cascade detaches it before it enters the network, as the paper does. [`project_slow`], its plain-op twin,
//! builds the grid and is differentiable with respect to the rgb volume and, through the interpolation
//! weights of the hit sample, the pose; the hit selection is piecewise constant, so the mask gets no gradient.

mod cpu;
#[cfg(feature = "cuda")]
mod cuda;
mod slow;

use super::check::{check_dims, check_float, check_like};
use super::grid::{depth_steps, object_grid_for};
use crate::backend::Kernel;
use crate::compat::{Conventions, HitRule, RayForm, VoxelCoords};
use crate::{Error, Result};
use candle_core::{DType, Tensor};

/// The default mask threshold τ of the z-buffer.
pub const DEFAULT_TAU: f64 = 0.5;

/// How the projector reads a volume along the rays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Where the voxels are.
    pub voxels: VoxelCoords,
    /// Which sample along a ray is shown.
    pub hit: HitRule,
    /// How grid points are made from the rays.
    pub rays: RayForm,
    /// The mask threshold of [`HitRule::FirstAbove`].
    pub tau: f64,
}

impl Projection {
    /// dprost's projection: voxel centres, the first sample with mask ≥ `tau`, analytic unit rays.
    pub fn dprost(tau: f64) -> Self {
        Projection {
            voxels: VoxelCoords::CellCentres,
            hit: HitRule::FirstAbove,
            rays: RayForm::Analytic,
            tau,
        }
    }

    /// The projection of `conv`, with threshold `tau` where it has one.
    pub fn of(conv: &Conventions, tau: f64) -> Self {
        Projection { voxels: conv.voxels, hit: conv.hit, rays: conv.rays, tau }
    }

    /// The convention flags the CUDA projector kernel reads: `ALIGN_CORNERS` (1), `WEIGHTED_ARGMAX` (2) and
    /// `GRID_RAYS` (4) of `kernels/dprost.cu`, or 0 for dprost's conventions.
    pub fn kernel_flags(&self) -> i32 {
        let align = (self.voxels == VoxelCoords::AlignCorners) as i32;
        let argmax = (self.hit == HitRule::WeightedArgmax) as i32;
        let grid = (self.rays == RayForm::RoiAlignedGrid) as i32;
        align | argmax << 1 | grid << 2
    }
}

/// The reference features of several objects side by side, as the projector samples them.
#[derive(Debug, Clone)]
pub struct VolumeStack {
    /// Colour, `[N,3,S,S,S]`, index order `[z][y][x]`.
    pub rgb: Tensor,
    /// Occupancy in `[0, 1]`, `[N,S,S,S]`.
    pub mask: Tensor,
}

impl VolumeStack {
    /// Builds a volume after checking that `rgb` is `[N,3,S,S,S]` and `mask` `[N,S,S,S]` of one float dtype.
    pub fn new(rgb: Tensor, mask: Tensor) -> Result<Self> {
        let v = VolumeStack { rgb, mask };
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
        let dims =
            check_dims(&self.mask, "projector::VolumeStack: mask", "[N,S,S,S]", &[None, None, None, None])?;
        let (n, s) = (dims[0], dims[1]);
        if dims[2] != s || dims[3] != s || n == 0 || s == 0 {
            return Err(Error::argument(
                "projector::VolumeStack: mask",
                format!("expected [N,S,S,S] with N, S ≥ 1, got {dims:?}"),
            ));
        }
        let pattern = format!("[{n},3,{s},{s},{s}] to match the mask");
        check_dims(
            &self.rgb,
            "projector::VolumeStack: rgb",
            &pattern,
            &[Some(n), Some(3), Some(s), Some(s), Some(s)],
        )?;
        check_float(&self.mask, "projector::VolumeStack: mask")?;
        if self.rgb.dtype() != self.mask.dtype() || !self.rgb.device().same_device(self.mask.device()) {
            return Err(Error::argument(
                "projector::VolumeStack",
                "rgb and mask must share dtype and device",
            ));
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

impl Render {
    /// The render with every tensor detached from the graph.
    fn detach(self) -> Render {
        Render { rgb: self.rgb.detach(), hit: self.hit.detach(), depth_index: self.depth_index.detach() }
    }
}

/// Renders `vol` along the object grid of the pose `r` `[B,3,3]`, `t` `[B,3]` (radius units) on `rays`
/// `[B,H,W,3]` with `n_z` depth steps; sample b uses volume `index[b]` (`index` is `[B]` of an integer dtype,
/// read on the host: on the CPU it costs a GPU no round trip) and `tau` is the mask threshold of the z-buffer.
///
/// On the CPU the fused kernel computes each grid point in f64 as it marches; elsewhere [`project_slow`].
/// The render is not tracked by autograd. Errors name the argument for wrong shapes, dtypes, devices or an
/// index out of range.
pub fn project(
    vol: &VolumeStack,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    tau: f64,
) -> Result<Render> {
    project_with(vol, index, rays, r, t, n_z, &Projection::dprost(tau))
}

/// [`project`] under the conventions of `how` (dprost's or the authors').
pub fn project_with(
    vol: &VolumeStack,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    how: &Projection,
) -> Result<Render> {
    let ids = check_inputs(vol, index, rays, r, t, n_z)?;
    match Kernel::select_with_cuda(&[&vol.rgb, &vol.mask, rays, r, t]) {
        Kernel::Fused => cpu::project(vol, ids, rays, r, t, n_z, how),
        Kernel::Slow => Ok(project_slow_with(vol, index, rays, r, t, n_z, how)?.detach()),
    }
}

/// [`project`] from plain candle ops on any device: the object grid, trilinear gathers of every grid sample
/// and a z-buffer by a minimum over depth. Differentiable with respect to the rgb volume, `r` and `t`.
pub fn project_slow(
    vol: &VolumeStack,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    tau: f64,
) -> Result<Render> {
    project_slow_with(vol, index, rays, r, t, n_z, &Projection::dprost(tau))
}

/// [`project_slow`] under the conventions of `how`.
pub fn project_slow_with(
    vol: &VolumeStack,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    how: &Projection,
) -> Result<Render> {
    let ids = check_inputs(vol, index, rays, r, t, n_z)?;
    slow::project(vol, &ids, &object_grid_for(how.rays, rays, r, t, n_z)?, how)
}

/// Checks the arguments of [`project`]; returns the volume index of each sample.
fn check_inputs(
    vol: &VolumeStack,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
) -> Result<Vec<usize>> {
    const WHAT: &str = "projector::project";
    vol.validate()?;
    let dims = check_dims(rays, &format!("{WHAT}: rays"), "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    check_dims(r, &format!("{WHAT}: r"), "[B,3,3] with the batch of rays", &[Some(b), Some(3), Some(3)])?;
    check_dims(t, &format!("{WHAT}: t"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    check_like(&vol.mask, WHAT, &[(rays, "rays"), (r, "r"), (t, "t")])?;
    depth_steps(n_z, rays.dtype(), rays.device())?;
    volume_ids(index, b, vol.count(), &format!("{WHAT}: index"))
}

/// Checks `index` (`[B]`, an integer dtype, each entry below `n`) and returns its entries.
fn volume_ids(index: &Tensor, b: usize, n: usize, what: &str) -> Result<Vec<usize>> {
    check_dims(index, what, "[B] with the batch of rays", &[Some(b)])?;
    if !matches!(index.dtype(), DType::U8 | DType::U32 | DType::I64) {
        return Err(Error::argument(what, format!("expected an integer dtype, got {:?}", index.dtype())));
    }
    let ids: Vec<i64> = index.to_dtype(DType::I64)?.to_vec1()?;
    if let Some(bad) = ids.iter().find(|&&i| i < 0 || i as usize >= n) {
        return Err(Error::argument(what, format!("volume index {bad} out of range for {n} volumes")));
    }
    Ok(ids.into_iter().map(|i| i as usize).collect())
}
