//! ReLU and its gradient on a CUDA device, one thread per value (`relu_*`, `relu_grad_*` of
//! `kernels/dprost.cu`).

use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, Result, Shape, WithDType};

/// `max(x, 0)`.
pub(super) fn relu(x: (&CudaStorage, &Layout)) -> Result<(CudaStorage, Shape)> {
    let out = cuda_dispatch!(x.0.dtype(), "relu", |T| run::<T>("relu", &[x])?);
    Ok((out, x.1.shape().clone()))
}

/// The input gradient from the output `y` and the output gradient `g`: `g` where `y > 0`, else 0.
pub(super) fn relu_grad(
    y: (&CudaStorage, &Layout),
    g: (&CudaStorage, &Layout),
) -> Result<(CudaStorage, Shape)> {
    let out = cuda_dispatch!(y.0.dtype(), "relu", |T| run::<T>("relu_grad", &[y, g])?);
    Ok((out, y.1.shape().clone()))
}

/// Kernel `name` over the equally long `inputs`, writing one output value per input value.
fn run<T: CudaDType + DeviceRepr + WithDType>(
    name: &str,
    inputs: &[(&CudaStorage, &Layout)],
) -> Result<CudaStorage> {
    let dev = &inputs[0].0.device;
    let n = inputs[0].1.shape().elem_count();
    let views = inputs.iter().map(|(s, l)| view::<T>(s, l, name)).collect::<Result<Vec<_>>>()?;
    if views.iter().any(|v| v.len() != n) {
        candle_core::bail!("{name}: the arguments' sizes differ")
    }
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(n)? };
    let n_i = n as i64;
    let func = dev.get_or_load_custom_func(&kernel_name(name, T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    for v in &views {
        builder.arg(v);
    }
    builder.arg(&out).arg(&n_i);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(n)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}
