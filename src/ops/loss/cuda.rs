//! GM from the poses on a CUDA device, in three kernels of `kernels/dprost.cu` that keep the CPU kernel's
//! order of summation: each ray's terms (`gm_rays_*`), each image row's sums (`gm_rows`), and each sample's
//! sums, value and pose gradient (`gm_finish_*`).

use crate::backend::cuda::{kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, WithDType};

/// Per-ray and per-row terms of the loss: Σ‖e‖, U (3), N₁ (9), N₂ (9).
const TERMS: usize = 22;

/// GM and its gradient `[B·13]` of packed poses `[B,12]` against packed GT poses on rays `[B,H,W,3]`.
pub(super) fn grid_matching(
    n_z: usize,
    pose: (&CudaStorage, &Layout),
    pose_gt: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    match rays.0.dtype() {
        candle_core::DType::F32 => run::<f32>(n_z, pose, pose_gt, rays),
        _ => run::<f64>(n_z, pose, pose_gt, rays),
    }
}

fn run<T: CudaDType + DeviceRepr + WithDType>(
    n_z: usize,
    pose: (&CudaStorage, &Layout),
    pose_gt: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    let dev = &rays.0.device;
    let dims = rays.1.shape().dims();
    let (b, h, w) = (dims[0], dims[1], dims[2]);
    let (p, g, d) = (
        view::<T>(pose.0, pose.1, "pose")?,
        view::<T>(pose_gt.0, pose_gt.1, "GT pose")?,
        view::<T>(rays.0, rays.1, "rays")?,
    );
    // SAFETY: every element of the three buffers is written by the kernel that fills it.
    let (terms, rows, out) = unsafe {
        (dev.alloc::<f64>(b * h * w * TERMS)?, dev.alloc::<f64>(b * h * TERMS)?, dev.alloc::<T>(b * 13)?)
    };
    let (rays_n, hw, width, rows_n, b_n, height) =
        ((b * h * w) as i64, (h * w) as i64, w as i64, (b * h) as i64, b as i64, h as i64);
    let (nz, points) = (n_z as i32, (h * w * n_z) as f64);
    let per_ray = dev.get_or_load_custom_func(&kernel_name("gm_rays", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = per_ray.builder();
    builder.arg(&p).arg(&g).arg(&d).arg(&terms).arg(&rays_n).arg(&hw).arg(&nz);
    // SAFETY (the three launches): the arguments match the kernels' signatures and the buffers their sizes.
    unsafe { builder.launch(launch_for(b * h * w)) }.w()?;
    let per_row = dev.get_or_load_custom_func("gm_rows", MODULE, PTX)?;
    let mut builder = per_row.builder();
    builder.arg(&terms).arg(&rows).arg(&rows_n).arg(&width);
    unsafe { builder.launch(launch_for(b * h)) }.w()?;
    let finish = dev.get_or_load_custom_func(&kernel_name("gm_finish", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = finish.builder();
    builder.arg(&p).arg(&rows).arg(&out).arg(&b_n).arg(&height).arg(&points);
    unsafe { builder.launch(launch_for(b)) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}
