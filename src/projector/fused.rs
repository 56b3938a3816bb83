//! The fused CPU projector: one pass per ray, nearest sample first, stopping at the first hit.
//!
//! The forward CustomOp returns one packed tensor `[B,H,W,5]` per ray: rgb (3), hit (1) and the depth index
//! (1, −1 for none), which `project` splits with `narrow`. Its backward runs two untracked CustomOps on
//! `[result | output gradient]` (10 numbers per ray): the grid gradient (each ray writes only its own hit
//! sample) and the rgb-volume gradient, a scatter that is bucketed by (volume, z-slice) so that every
//! parallel task owns one `[S,S]` plane and no two threads write one element. Arithmetic is in f64 for both
//! f32 and f64 tensors. Work is parallel over rays with rayon.

use super::{Render, Volume};
use crate::custom_op::float_dispatch;
use crate::Result;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// Numbers per ray in the packed forward result: r, g, b, hit, depth index.
pub(super) const PACKED: usize = 5;
/// Rays per rayon task.
const MIN_RAYS: usize = 64;

/// Runs the fused kernel; `ids` are validated volume indices.
pub(super) fn project(vol: &Volume, ids: &[usize], grid: &Tensor, tau: f64) -> Result<Render> {
    let op = FusedProjector { ids: ids.to_vec(), tau, count: vol.count(), size: vol.size() };
    unpack(&vol.rgb.contiguous()?.apply_op3(&vol.mask.contiguous()?, &grid.contiguous()?, op)?)
}

/// Splits a packed `[B,H,W,5]` result into a [`Render`].
pub(super) fn unpack(packed: &Tensor) -> Result<Render> {
    let rgb = packed.narrow(3, 0, 3)?.permute((0, 3, 1, 2))?.contiguous()?;
    let hit = packed.narrow(3, 3, 1)?.permute((0, 3, 1, 2))?.contiguous()?;
    let depth_index = packed.narrow(3, 4, 1)?.squeeze(3)?.to_dtype(DType::I64)?;
    Ok(Render { rgb, hit, depth_index })
}

pub(super) use crate::custom_op::contiguous as slice;

/// The trilinear footprint of one point: lower corner index and fractional offset per axis (x, y, z).
struct Footprint {
    lo: [i64; 3],
    frac: [f64; 3],
}

impl Footprint {
    fn new(g: &[f64; 3], s: usize) -> Self {
        let half = s as f64 / 2.0;
        let mut lo = [0i64; 3];
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let u = g[a] * half + half - 0.5;
            // floor without a libm call (baseline x86-64 has no rounding instruction); NaN gives 0.
            let truncated = u as i64;
            let f = truncated - ((truncated as f64) > u) as i64;
            lo[a] = f;
            frac[a] = u - f as f64;
        }
        Footprint { lo, frac }
    }

    /// Calls `f(offset, weight, d weight / d u)` for each corner inside the cube, offset into an S³ volume.
    fn corners(&self, s: usize, mut f: impl FnMut(usize, f64, [f64; 3])) {
        let s_i = s as i64;
        let inside = |i: i64| (0..s_i).contains(&i);
        for dz in 0..2 {
            let z = self.lo[2] + dz;
            if !inside(z) {
                continue;
            }
            let (wz, dwz) = axis_weight(self.frac[2], dz);
            for dy in 0..2 {
                let y = self.lo[1] + dy;
                if !inside(y) {
                    continue;
                }
                let (wy, dwy) = axis_weight(self.frac[1], dy);
                for dx in 0..2 {
                    let x = self.lo[0] + dx;
                    if !inside(x) {
                        continue;
                    }
                    let (wx, dwx) = axis_weight(self.frac[0], dx);
                    let offset = ((z * s_i + y) * s_i + x) as usize;
                    f(offset, wx * wy * wz, [dwx * wy * wz, wx * dwy * wz, wx * wy * dwz]);
                }
            }
        }
    }

    /// The interpolated value of one S³ channel.
    fn sample<T: WithDType>(&self, channel: &[T], s: usize) -> f64 {
        let mut v = 0.0;
        self.corners(s, |o, w, _| v += w * channel[o].to_f64());
        v
    }
}

/// The weight of the lower (`d` = 0) or upper corner along one axis and its derivative in u.
fn axis_weight(frac: f64, d: i64) -> (f64, f64) {
    if d == 0 {
        (1.0 - frac, -1.0)
    } else {
        (frac, 1.0)
    }
}

/// Reads grid sample `n` of a ray's `[N_z·3]` slice.
fn point<T: WithDType>(ray: &[T], n: usize) -> [f64; 3] {
    [ray[3 * n].to_f64(), ray[3 * n + 1].to_f64(), ray[3 * n + 2].to_f64()]
}

/// The forward op over (rgb `[N,3,S,S,S]`, mask `[N,S,S,S]`, grid `[B,H,W,N_z,3]`).
pub(super) struct FusedProjector {
    pub(super) ids: Vec<usize>,
    pub(super) tau: f64,
    pub(super) count: usize,
    pub(super) size: usize,
}

impl FusedProjector {
    fn forward<T: WithDType>(&self, rgb: &[T], mask: &[T], grid: &[T], dims: &[usize]) -> Vec<T> {
        let (rays, n_z) = (dims[0] * dims[1] * dims[2], dims[3]);
        self.march(rgb, mask, rays, dims[1] * dims[2], n_z, |r| {
            let ray = &grid[r * n_z * 3..(r + 1) * n_z * 3];
            move |n| point(ray, n)
        })
    }

    /// The packed result `[rays·5]` of marching `rays` rays (`hw` per sample) of `n_z` steps, where
    /// `ray_points(ray)(n)` is the object-space point of step n. Steps whose footprint lies in a block of the
    /// volume with no mask value ≥ τ are skipped without sampling: their interpolated mask is below τ.
    pub(super) fn march<T: WithDType, P: Fn(usize) -> [f64; 3]>(
        &self,
        rgb: &[T],
        mask: &[T],
        rays: usize,
        hw: usize,
        n_z: usize,
        ray_points: impl Fn(usize) -> P + Sync,
    ) -> Vec<T> {
        let s = self.size;
        let voxels = s * s * s;
        let occupancy = Occupancy::new(mask, &self.ids, self.count, s, self.tau);
        let mut out = vec![T::zero(); rays * PACKED];
        out.par_chunks_mut(PACKED).with_min_len(MIN_RAYS).enumerate().for_each(|(r, o)| {
            let vol = self.ids[r / hw];
            let m = &mask[vol * voxels..(vol + 1) * voxels];
            o[4] = T::from_f64(-1.0);
            let point = ray_points(r);
            for n in 0..n_z {
                let fp = Footprint::new(&point(n), s);
                if !occupancy.may_hit(vol, &fp.lo) {
                    continue;
                }
                if fp.sample(m, s) >= self.tau {
                    for c in 0..3 {
                        let channel = &rgb[(vol * 3 + c) * voxels..(vol * 3 + c + 1) * voxels];
                        o[c] = T::from_f64(fp.sample(channel, s));
                    }
                    o[3] = T::one();
                    o[4] = T::from_f64(n as f64);
                    break;
                }
            }
        });
        out
    }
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

impl CustomOp3 for FusedProjector {
    fn name(&self) -> &'static str {
        "dprost-fused-projector"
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
        let out = float_dispatch!(s1, "fused projector", |T| {
            let (rgb, mask) = (slice(s1, l1, "rgb")?, slice(s2, l2, "mask")?);
            self.forward::<T>(rgb, mask, slice(s3, l3, "grid")?, &dims)
        });
        Ok((out, shape))
    }

    fn bwd(
        &self,
        rgb: &Tensor,
        _mask: &Tensor,
        grid: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let aux = Tensor::cat(&[res, &grad_res.contiguous()?], 3)?.contiguous()?;
        let backward = Backward { ids: self.ids.clone(), count: self.count, size: self.size };
        let grad_grid = rgb.apply_op3_no_bwd(grid, &aux, &backward)?;
        let grad_rgb = grid.apply_op2_no_bwd(&aux, &backward)?;
        Ok((Some(grad_rgb), None, Some(grad_grid)))
    }
}

/// Numbers per ray in the backward's auxiliary input: the packed result, then its gradient.
const AUX: usize = 2 * PACKED;

/// The backward ops: as a CustomOp3 over (rgb, grid, aux) the grid gradient `[B,H,W,N_z,3]`; as a CustomOp2
/// over (grid, aux) the rgb-volume gradient `[N,3,S,S,S]`.
pub(super) struct Backward {
    pub(super) ids: Vec<usize>,
    pub(super) count: usize,
    pub(super) size: usize,
}

/// One hit ray's contribution to the volume gradient.
struct HitRecord {
    vol: usize,
    footprint: Footprint,
    grad: [f64; 3],
}

impl Backward {
    fn grid_grad<T: WithDType>(&self, rgb: &[T], grid: &[T], aux: &[T], dims: &[usize]) -> Vec<T> {
        let (hw, n_z, s) = (dims[1] * dims[2], dims[3], self.size);
        let voxels = s * s * s;
        let half = s as f64 / 2.0;
        let mut out = vec![T::zero(); dims[0] * hw * n_z * 3];
        out.par_chunks_mut(n_z * 3).with_min_len(MIN_RAYS).enumerate().for_each(|(r, o)| {
            let a = &aux[r * AUX..(r + 1) * AUX];
            if a[3].to_f64() < 0.5 {
                return;
            }
            let n = a[4].to_f64() as usize;
            let vol = self.ids[r / hw];
            let fp = Footprint::new(&point(&grid[r * n_z * 3..(r + 1) * n_z * 3], n), s);
            let mut g = [0.0; 3];
            for c in 0..3 {
                let go = a[PACKED + c].to_f64();
                let channel = &rgb[(vol * 3 + c) * voxels..(vol * 3 + c + 1) * voxels];
                fp.corners(s, |off, _, dw| {
                    let v = go * channel[off].to_f64();
                    for k in 0..3 {
                        g[k] += v * dw[k];
                    }
                });
            }
            for k in 0..3 {
                o[3 * n + k] = T::from_f64(g[k] * half);
            }
        });
        out
    }

    fn volume_grad<T: WithDType>(&self, grid: &[T], aux: &[T], dims: &[usize]) -> Vec<T> {
        let (rays, n_z) = (dims[0] * dims[1] * dims[2], dims[3]);
        self.volume_grad_at(aux, rays, dims[1] * dims[2], |r, n| {
            point(&grid[r * n_z * 3..(r + 1) * n_z * 3], n)
        })
    }

    /// The rgb-volume gradient `[N,3,S,S,S]` from the backward's auxiliary input `aux` `[rays·10]` of `rays`
    /// rays (`hw` per sample), where `point(ray, n)` is the object-space point of step n.
    pub(super) fn volume_grad_at<T: WithDType>(
        &self,
        aux: &[T],
        rays: usize,
        hw: usize,
        point: impl Fn(usize, usize) -> [f64; 3],
    ) -> Vec<T> {
        let s = self.size;
        // Hit records bucketed by (volume, lower z corner + 1), lower z in −1 … S−1, by a counting sort.
        let buckets_per_vol = s + 1;
        let mut records = Vec::new();
        for r in 0..rays {
            let a = &aux[r * AUX..(r + 1) * AUX];
            if a[3].to_f64() < 0.5 {
                continue;
            }
            let n = a[4].to_f64() as usize;
            let footprint = Footprint::new(&point(r, n), s);
            if footprint.lo[2] < -1 || footprint.lo[2] >= s as i64 {
                continue;
            }
            let grad = [a[PACKED].to_f64(), a[PACKED + 1].to_f64(), a[PACKED + 2].to_f64()];
            records.push(HitRecord { vol: self.ids[r / hw], footprint, grad });
        }
        let key = |h: &HitRecord| h.vol * buckets_per_vol + (h.footprint.lo[2] + 1) as usize;
        let mut start = vec![0usize; self.count * buckets_per_vol + 1];
        for h in &records {
            start[key(h) + 1] += 1;
        }
        for i in 1..start.len() {
            start[i] += start[i - 1];
        }
        let mut order = vec![0usize; records.len()];
        let mut fill = start.clone();
        for (i, h) in records.iter().enumerate() {
            order[fill[key(h)]] = i;
            fill[key(h)] += 1;
        }
        let plane = s * s;
        let mut out = vec![T::zero(); self.count * 3 * s * plane];
        out.par_chunks_mut(plane).enumerate().for_each(|(p, o)| {
            let (vol, c, z) = (p / (3 * s), (p / s) % 3, p % s);
            for dz in 0..2usize {
                // Records whose corner dz lies on slice z have lower z corner z − dz, bucket z − dz + 1.
                let bucket = vol * buckets_per_vol + z + 1 - dz;
                for &i in &order[start[bucket]..start[bucket + 1]] {
                    let h = &records[i];
                    let go = h.grad[c];
                    h.footprint.corners(s, |off, w, _| {
                        let (oz, rest) = (off / plane, off % plane);
                        if oz == z {
                            o[rest] += T::from_f64(go * w);
                        }
                    });
                }
            }
        });
        out
    }
}

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "dprost-fused-projector-grid-grad"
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
        let dims = l2.shape().dims().to_vec();
        let out = float_dispatch!(s1, "fused projector backward", |T| {
            let (rgb, grid) = (slice(s1, l1, "rgb")?, slice(s2, l2, "grid")?);
            self.grid_grad::<T>(rgb, grid, slice(s3, l3, "gradient")?, &dims)
        });
        Ok((out, Shape::from(dims)))
    }
}

impl CustomOp2 for Backward {
    fn name(&self) -> &'static str {
        "dprost-fused-projector-volume-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l1.shape().dims().to_vec();
        let out = float_dispatch!(s1, "fused projector backward", |T| {
            self.volume_grad::<T>(slice(s1, l1, "grid")?, slice(s2, l2, "gradient")?, &dims)
        });
        let s = self.size;
        Ok((out, Shape::from((self.count, 3, s, s, s))))
    }
}
