//! The object grid on a CUDA device: one thread per grid point, consecutive threads writing consecutive
//! points (`object_grid_*` of `kernels/dprost.cu`), the same arithmetic as the CPU pass.

use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, Shape, WithDType};

/// The grid `[B,H,W,N_z,3]` of packed poses `[B,12]` on rays `[B,H,W,3]`.
pub(super) fn object_grid(
    n_z: usize,
    pose: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<(CudaStorage, Shape)> {
    let dims = rays.1.shape().dims().to_vec();
    let shape = Shape::from((dims[0], dims[1], dims[2], n_z, 3));
    let out = cuda_dispatch!(rays.0.dtype(), "grid::object_grid", |T| run::<T>(n_z, pose, rays, &dims)?);
    Ok((out, shape))
}

fn run<T: CudaDType + DeviceRepr + WithDType>(
    n_z: usize,
    pose: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
    dims: &[usize],
) -> candle_core::Result<CudaStorage> {
    let dev = &rays.0.device;
    let (p, d) = (view::<T>(pose.0, pose.1, "pose")?, view::<T>(rays.0, rays.1, "rays")?);
    let n = dims[0] * dims[1] * dims[2];
    // SAFETY: every element is written by the kernel.
    let points = n * n_z;
    let out = unsafe { dev.alloc::<T>(points * 3)? };
    let func = dev.get_or_load_custom_func(&kernel_name("object_grid", T::DTYPE)?, MODULE, PTX)?;
    let (points_n, hw, n_z) = (points as i64, (dims[1] * dims[2]) as i64, n_z as i32);
    let mut builder = func.builder();
    builder.arg(&p).arg(&d).arg(&out).arg(&points_n).arg(&hw).arg(&n_z);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(points)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}
