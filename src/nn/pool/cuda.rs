//! Max-pooling and its input gradient on a CUDA device (`max_pool_*`, `max_pool_grad_*` of
//! `kernels/dprost.cu`): one thread per output value, and one per input value that sums, in output order, the
//! gradients of the windows whose first maximum it is, as the CPU op does.

use super::super::kernel_geometry::KernelGeometry;
use super::super::kernels::ConvGeometry;
use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, Result, Shape, WithDType};

// SAFETY: a plain C struct of ten i32, as the kernels declare `Window`.
unsafe impl DeviceRepr for KernelGeometry {}

/// The pooled `[B, C, Ho, Wo]` of `x`.
pub(super) fn max_pool(g: &ConvGeometry, x: (&CudaStorage, &Layout)) -> Result<(CudaStorage, Shape)> {
    let cells = g.b * g.c * g.ho * g.wo;
    let out = cuda_dispatch!(x.0.dtype(), "max_pool2d", |T| run::<T>("max_pool", g, &[x], cells)?);
    Ok((out, Shape::from((g.b, g.c, g.ho, g.wo))))
}

/// The input gradient `[B, C, H, W]` from `x` and the output gradient `gy`.
pub(super) fn max_pool_grad(
    g: &ConvGeometry,
    x: (&CudaStorage, &Layout),
    gy: (&CudaStorage, &Layout),
) -> Result<(CudaStorage, Shape)> {
    let inputs = g.b * g.c * g.h * g.w;
    let out = cuda_dispatch!(x.0.dtype(), "max_pool2d", |T| run::<T>("max_pool_grad", g, &[x, gy], inputs)?);
    Ok((out, x.1.shape().clone()))
}

/// Kernel `name` over `inputs`, one thread per value of its `len` outputs.
fn run<T: CudaDType + DeviceRepr + WithDType>(
    name: &str,
    g: &ConvGeometry,
    inputs: &[(&CudaStorage, &Layout)],
    len: usize,
) -> Result<CudaStorage> {
    let dev = &inputs[0].0.device;
    let views = inputs.iter().map(|(s, l)| view::<T>(s, l, "max_pool2d")).collect::<Result<Vec<_>>>()?;
    let pool = KernelGeometry::of(g)?;
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(len)? };
    let len_i = len as i64;
    let func = dev.get_or_load_custom_func(&kernel_name(name, T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    for v in &views {
        builder.arg(v);
    }
    builder.arg(&out).arg(&len_i).arg(&pool);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(len)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}
