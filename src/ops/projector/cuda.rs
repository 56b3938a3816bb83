//! The projector on a CUDA device: one thread per ray marching nearest first to the hit
//! (`project_*` of `kernels/dprost.cu`) under either set of conventions, the same arithmetic as the CPU kernel
//! (without its skipping of empty blocks, which never changes the result).

use super::Projection;
use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, WithDType};

/// What the kernel reads besides the op's tensors: the packed poses `[B,12]`, each sample's volume, the volume
/// size, N_z and the conventions of the projection.
pub(super) struct March<'a> {
    pub pose: (&'a CudaStorage, &'a Layout),
    pub ids: &'a [usize],
    pub size: usize,
    pub n_z: usize,
    pub how: &'a Projection,
}

/// The packed render `[B·H·W·5]` of rgb `[N,3,S,S,S]`, mask `[N,S,S,S]` along rays `[B,H,W,3]`.
pub(super) fn project(
    m: &March,
    rgb: (&CudaStorage, &Layout),
    mask: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    cuda_dispatch!(rays.0.dtype(), "projector", |T| run::<T>(m, rgb, mask, rays))
}

fn run<T: CudaDType + DeviceRepr + WithDType>(
    m: &March,
    rgb: (&CudaStorage, &Layout),
    mask: (&CudaStorage, &Layout),
    rays: (&CudaStorage, &Layout),
) -> candle_core::Result<CudaStorage> {
    let dev = &rays.0.device;
    let dims = rays.1.shape().dims();
    let (n, hw) = (dims[0] * dims[1] * dims[2], dims[1] * dims[2]);
    let ids: Vec<u32> = m.ids.iter().map(|&i| i as u32).collect();
    let ids = dev.clone_htod(&ids)?;
    let (c, k, d, p) = (
        view::<T>(rgb.0, rgb.1, "rgb")?,
        view::<T>(mask.0, mask.1, "mask")?,
        view::<T>(rays.0, rays.1, "rays")?,
        view::<T>(m.pose.0, m.pose.1, "pose")?,
    );
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(n * 5)? };
    let func = dev.get_or_load_custom_func(&kernel_name("project", T::DTYPE)?, MODULE, PTX)?;
    let (rays_n, hw, n_z, size, flags) =
        (n as i64, hw as i64, m.n_z as i32, m.size as i32, m.how.kernel_flags());
    let mut builder = func.builder();
    builder.arg(&c).arg(&k).arg(&d).arg(&p).arg(&ids).arg(&out);
    builder.arg(&rays_n).arg(&hw).arg(&n_z).arg(&size).arg(&m.how.tau).arg(&flags);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(n)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}
