//! ReLU and its gradient on a CUDA device, one thread per value (`relu_*`, `relu_grad_*` of
//! `kernels/dprost.cu`).

use crate::backend::cuda::{kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, DType, Layout, Result, Shape, WithDType};

/// `max(x, 0)`.
pub(super) fn relu(x: (&CudaStorage, &Layout)) -> Result<(CudaStorage, Shape)> {
    let out = match x.0.dtype() {
        DType::F32 => run::<f32>("relu", &[x])?,
        DType::F64 => run::<f64>("relu", &[x])?,
        other => candle_core::bail!("relu: expected f32 or f64, got {other:?}"),
    };
    Ok((out, x.1.shape().clone()))
}

/// The input gradient from the output `y` and the output gradient `g`: `g` where `y > 0`, else 0.
pub(super) fn relu_grad(
    y: (&CudaStorage, &Layout),
    g: (&CudaStorage, &Layout),
) -> Result<(CudaStorage, Shape)> {
    let out = match y.0.dtype() {
        DType::F32 => run::<f32>("relu_grad", &[y, g])?,
        DType::F64 => run::<f64>("relu_grad", &[y, g])?,
        other => candle_core::bail!("relu: expected f32 or f64, got {other:?}"),
    };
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
