//! GM from the poses on a CUDA device, in four kernels of `kernels/dprost.cu` that keep the CPU kernel's
//! order of summation: each ray's terms (`gm_rays_*`), each image row's sums (`gm_rows`), each GT candidate's
//! sums (`gm_candidates`), and its value and pose gradient (`gm_finish_*`); the sums take a thread per term,
//! so that a warp's loads are consecutive. Every candidate is summed exactly (no screen);
//! each sample then keeps its smallest (first on ties), as the CPU op does. The per-ray terms of as many
//! candidates as fit in [`TERMS_BUDGET`](super::candidates::TERMS_BUDGET) are made and summed at a time,
//! so a symmetric object's hundreds of candidates need no more memory than a batch of ordinary ones.

use super::candidates::{nearest_rows, owners, pass_len, PACKED, TERMS, TERMS_BUDGET};
use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use crate::ops::packed_pose::POSE;
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, WithDType};

/// GM and its gradient `[B·13]` of packed poses `[B,12]` against the nearest of their packed GT candidates
/// `[C,12]` (sample i has `counts[i]`, in order) on rays `[B,H,W,3]`.
pub(super) fn grid_matching(
    n_z: usize,
    counts: &[usize],
    pose: (&CudaStorage, &Layout),
    pose_gt: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    cuda_dispatch!(rays.0.dtype(), "grid_matching", |T| run::<T>(n_z, counts, pose, pose_gt, rays))
}

fn run<T: CudaDType + DeviceRepr + WithDType>(
    n_z: usize,
    counts: &[usize],
    pose: (&CudaStorage, &Layout),
    pose_gt: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    let dev = &rays.0.device;
    let dims = rays.1.shape().dims();
    let (samples, h, w) = (dims[0], dims[1], dims[2]);
    let owner = owners(counts);
    let b = owner.len();
    let owner_dev = dev.clone_htod(&owner)?;
    let (p, g, d) = (
        view::<T>(pose.0, pose.1, "pose")?,
        view::<T>(pose_gt.0, pose_gt.1, "GT pose")?,
        view::<T>(rays.0, rays.1, "rays")?,
    );
    let chunk = pass_len(b, h * w, TERMS_BUDGET);
    // SAFETY: every element of the four buffers is written by the kernel that fills it (the terms by each
    // pass before that pass reads them).
    let (mut terms, mut rows, mut sums, out) = unsafe {
        (
            dev.alloc::<f64>(chunk * h * w * TERMS)?,
            dev.alloc::<f64>(b * h * TERMS)?,
            dev.alloc::<f64>(b * TERMS)?,
            dev.alloc::<T>(b * PACKED)?,
        )
    };
    let (hw, width, nz) = ((h * w) as i64, w as i64, n_z as i32);
    let per_ray = dev.get_or_load_custom_func(&kernel_name("gm_rays", T::DTYPE)?, MODULE, PTX)?;
    let per_row = dev.get_or_load_custom_func("gm_rows", MODULE, PTX)?;
    for start in (0..b).step_by(chunk) {
        let n = chunk.min(b - start);
        let (g_pass, owner_pass) =
            (g.slice(start * POSE..(start + n) * POSE), owner_dev.slice(start..start + n));
        let mut rows_pass = rows.slice_mut(start * h * TERMS..(start + n) * h * TERMS);
        let (rays_n, rows_n) = ((n * h * w) as i64, (n * h) as i64);
        let mut builder = per_ray.builder();
        builder.arg(&p).arg(&g_pass).arg(&d).arg(&owner_pass).arg(&mut terms);
        builder.arg(&rays_n).arg(&hw).arg(&width).arg(&nz);
        // SAFETY (the four launches): the arguments match the kernels' signatures and the buffers their sizes.
        unsafe { builder.launch(launch_for(n * h * w)?) }.w()?;
        let mut builder = per_row.builder();
        builder.arg(&terms).arg(&mut rows_pass).arg(&rows_n).arg(&width);
        unsafe { builder.launch(launch_for(n * h * TERMS)?) }.w()?;
    }
    let (b_n, height, points) = (b as i64, h as i64, (h * w * n_z) as f64);
    let per_candidate = dev.get_or_load_custom_func("gm_candidates", MODULE, PTX)?;
    let mut builder = per_candidate.builder();
    builder.arg(&rows).arg(&mut sums).arg(&b_n).arg(&height);
    // SAFETY: as above.
    unsafe { builder.launch(launch_for(b * TERMS)?) }.w()?;
    let finish = dev.get_or_load_custom_func(&kernel_name("gm_finish", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = finish.builder();
    builder.arg(&p).arg(&owner_dev).arg(&sums).arg(&out).arg(&b_n).arg(&points);
    // SAFETY: as above.
    unsafe { builder.launch(launch_for(b)?) }.w()?;
    if b == samples {
        return Ok(T::wrap_cuda_slice(out, dev.clone()));
    }
    let all: Vec<T> = dev.clone_dtoh(&out)?;
    let nearest = nearest_rows(&all, counts);
    Ok(T::wrap_cuda_slice(dev.clone_htod(&nearest)?, dev.clone()))
}
