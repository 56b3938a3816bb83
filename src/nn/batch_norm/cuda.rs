//! BatchNorm on a CUDA device (`bn_*` of `kernels/dprost.cu`): the statistics and the gradient sums per part of
//! a plane (a thread for each of its 8 lanes and its remainder), then per channel, in the CPU's order of
//! summation; the normalisation with its tail and the input gradient one thread per value.

use super::super::kernels::nchw;
use super::PLANE_PARTS;
use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::driver::{DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaStorage, Layout, Result, Shape, WithDType};

/// The constants `[weight; bias; mean; biased variance]` `[4, C]` of `x` `[B, C, H, W]` in a training step.
pub(super) fn batch_constants(
    x: (&CudaStorage, &Layout),
    weight: (&CudaStorage, &Layout),
    bias: (&CudaStorage, &Layout),
) -> Result<(CudaStorage, Shape)> {
    let dims = nchw(x.1)?;
    let out = cuda_dispatch!(x.0.dtype(), "batch-norm", |T| constants::<T>(x, weight, bias, dims))?;
    Ok((out, Shape::from((4, dims.1))))
}

fn constants<T: CudaDType + DeviceRepr + WithDType>(
    x: (&CudaStorage, &Layout),
    weight: (&CudaStorage, &Layout),
    bias: (&CudaStorage, &Layout),
    (b, c, hw): (usize, usize, usize),
) -> Result<CudaStorage> {
    let dev = &x.0.device;
    let xv = view::<T>(x.0, x.1, "batch-norm: x")?;
    let (wv, bv) = (
        view::<T>(weight.0, weight.1, "batch-norm: weight")?,
        view::<T>(bias.0, bias.1, "batch-norm: bias")?,
    );
    // SAFETY (both): every element is written by the kernels.
    let partial = unsafe { dev.alloc::<f64>(2 * b * c * PLANE_PARTS)? };
    let out = unsafe { dev.alloc::<T>(4 * c)? };
    let (planes, c_i, hw_i, b_i) = ((b * c) as i64, c as i64, hw as i64, b as i64);
    let func = dev.get_or_load_custom_func(&kernel_name("bn_plane_stats", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&xv).arg(&partial).arg(&planes).arg(&c_i).arg(&hw_i);
    // SAFETY (the launches): the arguments match the kernels' signatures and the buffers their sizes.
    unsafe { builder.launch(launch_for(b * c * PLANE_PARTS)?) }.w()?;
    let func = dev.get_or_load_custom_func(&kernel_name("bn_channel_stats", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&xv).arg(&partial).arg(&wv).arg(&bv).arg(&out).arg(&b_i).arg(&c_i).arg(&hw_i);
    unsafe { builder.launch(launch_for(c)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}

/// The constants `[weight; bias; running mean; running var]` `[4, C]` of an evaluation, from those four `[C]`.
pub(super) fn running_constants(rows: [(&CudaStorage, &Layout); 4]) -> Result<(CudaStorage, Shape)> {
    let c = rows[0].1.shape().elem_count();
    let out = cuda_dispatch!(rows[0].0.dtype(), "batch-norm", |T| stack_rows::<T>(rows, c))?;
    Ok((out, Shape::from((4, c))))
}

fn stack_rows<T: CudaDType + DeviceRepr + WithDType>(
    rows: [(&CudaStorage, &Layout); 4],
    c: usize,
) -> Result<CudaStorage> {
    let dev = &rows[0].0.device;
    let names = ["weight", "bias", "running mean", "running variance"];
    let mut views = Vec::with_capacity(4);
    for ((s, l), name) in rows.into_iter().zip(names) {
        let v = view::<T>(s, l, name)?;
        if v.len() != c {
            candle_core::bail!("batch-norm: the {name} has {} values for {c} channels", v.len())
        }
        views.push(v);
    }
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(4 * c)? };
    let c_i = c as i64;
    let func = dev.get_or_load_custom_func(&kernel_name("bn_running_constants", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    for v in &views {
        builder.arg(v);
    }
    builder.arg(&out).arg(&c_i);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(c)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}

/// `bn(x)` with the `[4, C]` constants `aux`, plus `residual` where given, then a ReLU when `relu`.
pub(super) fn tail(
    x: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
    residual: Option<(&CudaStorage, &Layout)>,
    relu: bool,
) -> Result<(CudaStorage, Shape)> {
    Ok((
        cuda_dispatch!(x.0.dtype(), "batch-norm", |T| normalise::<T>(x, aux, residual, relu))?,
        x.1.shape().clone(),
    ))
}

fn normalise<T: CudaDType + DeviceRepr + WithDType>(
    x: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
    residual: Option<(&CudaStorage, &Layout)>,
    relu: bool,
) -> Result<CudaStorage> {
    let (_, c, hw) = nchw(x.1)?;
    let dev = &x.0.device;
    let (xv, av) = (view::<T>(x.0, x.1, "batch-norm: x")?, view::<T>(aux.0, aux.1, "batch-norm: constants")?);
    let rv = match residual {
        Some(r) => view::<T>(r.0, r.1, "batch-norm: residual")?,
        None => view::<T>(x.0, x.1, "batch-norm: x")?,
    };
    let n = x.1.shape().elem_count();
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(n)? };
    let (n_i, c_i, hw_i) = (n as i64, c as i64, hw as i64);
    let (has_residual, relu) = (residual.is_some() as i32, relu as i32);
    let func = dev.get_or_load_custom_func(&kernel_name("bn_tail", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&xv).arg(&av).arg(&rv).arg(&out).arg(&n_i).arg(&c_i).arg(&hw_i).arg(&has_residual).arg(&relu);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(n)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}

/// `[aux; Σ dy·x̂; Σ dy; 0; 0]` `[8, C]` of `x` and `dy` with the `[4, C]` constants `aux`.
pub(super) fn sums(
    x: (&CudaStorage, &Layout),
    dy: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
) -> Result<(CudaStorage, Shape)> {
    let dims = nchw(x.1)?;
    Ok((
        cuda_dispatch!(x.0.dtype(), "batch-norm", |T| channel_sums::<T>(x, dy, aux, dims))?,
        Shape::from((8, dims.1)),
    ))
}

fn channel_sums<T: CudaDType + DeviceRepr + WithDType>(
    x: (&CudaStorage, &Layout),
    dy: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
    (b, c, hw): (usize, usize, usize),
) -> Result<CudaStorage> {
    let dev = &x.0.device;
    let xv = view::<T>(x.0, x.1, "batch-norm: x")?;
    let gv = view::<T>(dy.0, dy.1, "batch-norm: output gradient")?;
    let av = view::<T>(aux.0, aux.1, "batch-norm: constants")?;
    // SAFETY (both): every element is written by the kernels.
    let partial = unsafe { dev.alloc::<f64>(2 * b * c * PLANE_PARTS)? };
    let out = unsafe { dev.alloc::<T>(8 * c)? };
    let (planes, c_i, hw_i, b_i) = ((b * c) as i64, c as i64, hw as i64, b as i64);
    let func = dev.get_or_load_custom_func(&kernel_name("bn_plane_sums", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&xv).arg(&gv).arg(&av).arg(&partial).arg(&planes).arg(&c_i).arg(&hw_i);
    // SAFETY (the launches): the arguments match the kernels' signatures and the buffers their sizes.
    unsafe { builder.launch(launch_for(b * c * PLANE_PARTS)?) }.w()?;
    let func = dev.get_or_load_custom_func(&kernel_name("bn_channel_sums", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&av).arg(&partial).arg(&out).arg(&b_i).arg(&c_i);
    unsafe { builder.launch(launch_for(c)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}

/// The input gradient from `x`, `dy` and the `[8, C]` constants `aux` (with the sums), through the batch
/// statistics when `batch_stats`.
pub(super) fn input_grad(
    x: (&CudaStorage, &Layout),
    dy: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
    batch_stats: bool,
) -> Result<(CudaStorage, Shape)> {
    Ok((
        cuda_dispatch!(x.0.dtype(), "batch-norm", |T| grad_of_input::<T>(x, dy, aux, batch_stats))?,
        x.1.shape().clone(),
    ))
}

fn grad_of_input<T: CudaDType + DeviceRepr + WithDType>(
    x: (&CudaStorage, &Layout),
    dy: (&CudaStorage, &Layout),
    aux: (&CudaStorage, &Layout),
    batch_stats: bool,
) -> Result<CudaStorage> {
    let (b, c, hw) = nchw(x.1)?;
    let dev = &x.0.device;
    let xv = view::<T>(x.0, x.1, "batch-norm: x")?;
    let gv = view::<T>(dy.0, dy.1, "batch-norm: output gradient")?;
    let av = view::<T>(aux.0, aux.1, "batch-norm: constants")?;
    let n = x.1.shape().elem_count();
    // SAFETY: every element is written by the kernel.
    let out = unsafe { dev.alloc::<T>(n)? };
    let (n_i, b_i, c_i, hw_i, batch) = (n as i64, b as i64, c as i64, hw as i64, batch_stats as i32);
    let func = dev.get_or_load_custom_func(&kernel_name("bn_input_grad", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&xv).arg(&gv).arg(&av).arg(&out).arg(&n_i).arg(&b_i).arg(&c_i).arg(&hw_i).arg(&batch);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(n)?) }.w()?;
    Ok(T::wrap_cuda_slice(out, dev.clone()))
}

/// Moves the running statistic `r` `[C]` in place towards row `row` of the batch's constants `[4, C]`, scaled by
/// `scale`, as the CPU's `RunningUpdate`.
pub(super) fn running_update(
    r: (&mut CudaStorage, &Layout),
    stats: (&CudaStorage, &Layout),
    row: usize,
    scale: f64,
) -> Result<()> {
    cuda_dispatch!(r.0.dtype(), "batch-norm", |T| update::<T>(r, stats, row, scale))
}

fn update<T: CudaDType + DeviceRepr + WithDType>(
    (r, lr): (&mut CudaStorage, &Layout),
    stats: (&CudaStorage, &Layout),
    row: usize,
    scale: f64,
) -> Result<()> {
    let Some((start, end)) = lr.contiguous_offsets() else {
        candle_core::bail!("batch-norm: the running statistics must be contiguous")
    };
    let c = end - start;
    let sv = view::<T>(stats.0, stats.1, "batch-norm: statistics")?;
    if sv.len() != 4 * c || row >= 4 {
        candle_core::bail!("batch-norm: row {row} of {} constants for {c} channels", sv.len())
    }
    let dev = r.device.clone();
    let func = dev.get_or_load_custom_func(&kernel_name("bn_running", T::DTYPE)?, MODULE, PTX)?;
    let mut rv = r.as_cuda_slice_mut::<T>()?.slice_mut(start..end);
    let (c_i, row_i, keep, take) = (c as i64, row as i32, 1.0 - super::MOMENTUM, super::MOMENTUM);
    let mut builder = func.builder();
    builder.arg(&mut rv).arg(&sv).arg(&c_i).arg(&row_i).arg(&scale).arg(&keep).arg(&take);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(c)?) }.w()?;
    Ok(())
}
