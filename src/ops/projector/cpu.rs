//! The fused CPU projector: one pass per ray, nearest sample first, stopping at the first hit, with each
//! grid point G = (‖t‖ + s_n)·Rᵀd − Rᵀt computed from the ray d and the pose on the fly, so not even the grid
//! is built.
//!
//! The CustomOp returns one packed tensor `[B,H,W,5]` per ray: rgb (3), hit (1) and the depth index (1, −1 for
//! none), which [`project`] splits with `narrow`. Arithmetic is in f64 for both f32 and f64 tensors; work is
//! parallel over rays with rayon.

use super::{Projection, Render, VolumeStack};
use crate::backend::{contiguous as slice, float_dispatch};
use crate::compat::{HitRule, RayForm, VoxelCoords};
use crate::ops::packed_pose::{pack, ray, steps, PackedPose};
use crate::Result;
use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;

/// Numbers per ray in the packed result: r, g, b, hit, depth index.
const PACKED: usize = 5;
/// Rays per rayon task.
const MIN_RAYS: usize = 64;

/// Runs the fused kernel on checked inputs; `ids` are the volume indices of the samples.
pub(super) fn project(
    vol: &VolumeStack,
    ids: Vec<usize>,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    how: &Projection,
) -> Result<Render> {
    let pose = pack(&r.detach(), &t.detach())?.contiguous()?;
    let op = PoseProjector { ids, how: *how, count: vol.count(), size: vol.size(), pose, n_z };
    unpack(&vol.rgb.contiguous()?.apply_op3_no_bwd(&vol.mask.contiguous()?, &rays.contiguous()?, &op)?)
}

/// Splits a packed `[B,H,W,5]` result into a [`Render`].
fn unpack(packed: &Tensor) -> Result<Render> {
    let rgb = packed.narrow(3, 0, 3)?.permute((0, 3, 1, 2))?.contiguous()?;
    let hit = packed.narrow(3, 3, 1)?.permute((0, 3, 1, 2))?.contiguous()?;
    let depth_index = packed.narrow(3, 4, 1)?.squeeze(3)?.to_dtype(DType::I64)?;
    Ok(Render { rgb, hit, depth_index })
}

/// The trilinear footprint of one point: lower corner index and fractional offset per axis (x, y, z).
struct Footprint {
    lo: [i64; 3],
    frac: [f64; 3],
}

impl Footprint {
    fn new(g: &[f64; 3], s: usize, coords: VoxelCoords) -> Self {
        let mut lo = [0i64; 3];
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let u = coords.index(g[a], s);
            // floor without a libm call (baseline x86-64 has no rounding instruction); NaN gives 0.
            let truncated = u as i64;
            let f = truncated - ((truncated as f64) > u) as i64;
            lo[a] = f;
            frac[a] = u - f as f64;
        }
        Footprint { lo, frac }
    }

    /// Calls `f(offset, weight)` for each corner inside the cube, offset into an S³ volume.
    fn corners(&self, s: usize, mut f: impl FnMut(usize, f64)) {
        let s_i = s as i64;
        let inside = |i: i64| (0..s_i).contains(&i);
        for dz in 0..2 {
            let z = self.lo[2] + dz;
            if !inside(z) {
                continue;
            }
            let wz = axis_weight(self.frac[2], dz);
            for dy in 0..2 {
                let y = self.lo[1] + dy;
                if !inside(y) {
                    continue;
                }
                let wy = axis_weight(self.frac[1], dy);
                for dx in 0..2 {
                    let x = self.lo[0] + dx;
                    if !inside(x) {
                        continue;
                    }
                    let wx = axis_weight(self.frac[0], dx);
                    let offset = ((z * s_i + y) * s_i + x) as usize;
                    f(offset, wx * wy * wz);
                }
            }
        }
    }

    /// The interpolated value of one S³ channel.
    fn sample<T: WithDType>(&self, channel: &[T], s: usize) -> f64 {
        let mut v = 0.0;
        self.corners(s, |o, w| v += w * channel[o].to_f64());
        v
    }
}

/// The weight of the lower (`d` = 0) or upper corner along one axis.
fn axis_weight(frac: f64, d: i64) -> f64 {
    if d == 0 {
        1.0 - frac
    } else {
        frac
    }
}

/// The op over (rgb `[N,3,S,S,S]`, mask `[N,S,S,S]`, rays `[B,H,W,3]`) → packed `[B,H,W,5]`, with the packed
/// poses `[B,12]` on the rays' device, read where the op runs (on a CUDA device by the kernel, so the poses
/// never travel to the host).
struct PoseProjector {
    ids: Vec<usize>,
    how: Projection,
    count: usize,
    size: usize,
    pose: Tensor,
    n_z: usize,
}

impl PoseProjector {
    /// The packed result `[rays·5]`. Steps whose footprint lies in a block of the volume with no mask value
    /// that can count (≥ τ for the first hit, > 0 for the weighted argmax) are skipped without sampling.
    fn forward<T: WithDType>(
        &self,
        poses: &[PackedPose],
        rgb: &[T],
        mask: &[T],
        rays: &[T],
        dims: &[usize],
    ) -> Vec<T> {
        let (hw, s) = (dims[1] * dims[2], self.size);
        let voxels = s * s * s;
        let steps = steps(self.n_z);
        let threshold = match self.how.hit {
            HitRule::FirstAbove => self.how.tau,
            HitRule::WeightedArgmax => f64::MIN_POSITIVE,
        };
        let occupancy = Occupancy::new(mask, &self.ids, self.count, s, threshold);
        let coords = self.how.voxels;
        let mut out = vec![T::zero(); dims[0] * hw * PACKED];
        out.par_chunks_mut(PACKED).with_min_len(MIN_RAYS).enumerate().for_each(|(i, o)| {
            let (pose, vol) = (&poses[i / hw], self.ids[i / hw]);
            let m = &mask[vol * voxels..(vol + 1) * voxels];
            o[4] = T::from_f64(-1.0);
            let d = ray(rays, i);
            let rd = pose.rotate_back(d);
            let rhat = match self.how.rays {
                RayForm::Analytic => rd,
                RayForm::RoiAlignedGrid => pose.rotate_back(unit(d)),
            };
            let point = |step: f64| match self.how.rays {
                RayForm::Analytic => pose.point(&rd, step),
                RayForm::RoiAlignedGrid => pose.point_on_grid(&rd, &rhat, step),
            };
            let hit = match self.how.hit {
                HitRule::FirstAbove => steps.iter().enumerate().find_map(|(n, &step)| {
                    let fp = Footprint::new(&point(step), s, coords);
                    (occupancy.may_hit(vol, &fp.lo) && fp.sample(m, s) >= self.how.tau).then_some((n, fp))
                }),
                HitRule::WeightedArgmax => {
                    let mut best: Option<(usize, Footprint, f64)> = None;
                    for (n, &step) in steps.iter().enumerate() {
                        let fp = Footprint::new(&point(step), s, coords);
                        if !occupancy.may_hit(vol, &fp.lo) {
                            continue;
                        }
                        let value = fp.sample(m, s) * (self.n_z - 1 - n) as f64;
                        if value > best.as_ref().map_or(0.0, |b| b.2) {
                            best = Some((n, fp, value));
                        }
                    }
                    best.map(|(n, fp, _)| (n, fp))
                }
            };
            if let Some((n, fp)) = hit {
                for c in 0..3 {
                    let channel = &rgb[(vol * 3 + c) * voxels..(vol * 3 + c + 1) * voxels];
                    o[c] = T::from_f64(fp.sample(channel, s));
                }
                o[3] = T::one();
                o[4] = T::from_f64(n as f64);
            }
        });
        out
    }
}

/// `v` divided by its norm, 0 for a zero vector (`F.normalize` with ε = 10⁻¹²).
fn unit(v: [f64; 3]) -> [f64; 3] {
    let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    v.map(|x| x / norm)
}

/// Side of the blocks of [`Occupancy`], in voxels.
const BLOCK: usize = 8;

/// Per volume and block of lower footprint corners, whether any mask value the footprint can read is ≥ τ.
///
/// Block k along an axis holds the lower corners lo ∈ [8k − 1, 8k + 6], whose trilinear corners lie in
/// [8k − 1, 8k + 7]. A footprint whose corners inside the cube are all below τ (> 0) interpolates to a
/// value below τ (the weights are ≥ 0 and sum to at most 1), so such a step cannot hit. For τ ≤ 0 every
/// step is sampled.
struct Occupancy {
    size: usize,
    blocks: usize,
    /// `None` when nothing may be skipped (τ ≤ 0); else `[N][kz][ky][kx]` flags.
    flags: Option<Vec<bool>>,
}

impl Occupancy {
    fn new<T: WithDType>(mask: &[T], ids: &[usize], count: usize, s: usize, tau: f64) -> Self {
        let blocks = (s + 1).div_ceil(BLOCK);
        if tau.is_nan() || tau <= 0.0 {
            return Occupancy { size: s, blocks, flags: None };
        }
        let mut used = vec![false; count];
        ids.iter().for_each(|&i| used[i] = true);
        let voxels = s * s * s;
        let range = |k: usize| (k * BLOCK).saturating_sub(1)..(k * BLOCK + BLOCK).min(s);
        let mut flags = vec![false; count * blocks * blocks * blocks];
        flags.par_chunks_mut(blocks * blocks).enumerate().for_each(|(p, plane)| {
            let (vol, kz) = (p / blocks, p % blocks);
            if !used[vol] {
                return;
            }
            let m = &mask[vol * voxels..(vol + 1) * voxels];
            for (i, flag) in plane.iter_mut().enumerate() {
                let (ky, kx) = (i / blocks, i % blocks);
                *flag = range(kz)
                    .any(|z| range(ky).any(|y| range(kx).any(|x| m[(z * s + y) * s + x].to_f64() >= tau)));
            }
        });
        Occupancy { size: s, blocks, flags: Some(flags) }
    }

    /// Whether a footprint with lower corner `lo` (x, y, z) in volume `vol` can reach a mask value ≥ τ.
    fn may_hit(&self, vol: usize, lo: &[i64; 3]) -> bool {
        let Some(flags) = &self.flags else { return true };
        let mut index = vol;
        for a in (0..3).rev() {
            if lo[a] < -1 || lo[a] >= self.size as i64 {
                return false;
            }
            index = index * self.blocks + (lo[a] + 1) as usize / BLOCK;
        }
        flags[index]
    }
}

impl CustomOp3 for PoseProjector {
    fn name(&self) -> &'static str {
        "dprost-projector"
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
        let dims = l3.shape().dims().to_vec();
        let shape = Shape::from((dims[0], dims[1], dims[2], PACKED));
        let (pose, pose_layout) = self.pose.storage_and_layout();
        let Storage::Cpu(pose) = &*pose else { bail!("projector: the poses are not on the rays' device") };
        let out = float_dispatch!(s1, "projector", |T| {
            let poses = PackedPose::all(slice::<T>(pose, pose_layout, "pose")?);
            let (rgb, mask) = (slice(s1, l1, "rgb")?, slice(s2, l2, "mask")?);
            self.forward::<T>(&poses, rgb, mask, slice(s3, l3, "rays")?, &dims)
        });
        Ok((out, shape))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> candle_core::Result<(candle_core::CudaStorage, Shape)> {
        let dims = l3.shape().dims();
        let shape = Shape::from((dims[0], dims[1], dims[2], PACKED));
        let (pose, pose_layout) = self.pose.storage_and_layout();
        let Storage::Cuda(pose) = &*pose else { bail!("projector: the poses are not on the rays' device") };
        let march = super::cuda::March {
            pose: (pose, pose_layout),
            ids: &self.ids,
            size: self.size,
            n_z: self.n_z,
            how: &self.how,
        };
        Ok((super::cuda::project(&march, (s1, l1), (s2, l2), (s3, l3))?, shape))
    }
}
