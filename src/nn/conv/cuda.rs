//! The convolution on a CUDA device: dprost's im2col, col2im and channel-major kernels around cuBLAS
//! strided-batched GEMMs, laid out by `gemm_plan` (whose layout the host tests check). f32 GEMMs take TF32
//! tensor cores where [`crate::backend::allow_tf32`] allows them, as candle's f32 matmuls then do.

use super::super::kernel_geometry::KernelGeometry;
use super::super::kernels::ConvGeometry;
use super::gemm_plan::{self, GemmSpec};
use crate::backend::cuda::{cuda_dispatch, kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendStorage;
use candle_core::cuda_backend::cudarc::cublas::result::gemm_strided_batched_ex;
use candle_core::cuda_backend::cudarc::cublas::sys::{
    cublasComputeType_t, cublasGemmAlgo_t, cublasOperation_t, cudaDataType_t,
};
use candle_core::cuda_backend::cudarc::cublas::{CudaBlas, Gemm, GemmConfig, StridedBatchedConfig};
use candle_core::cuda_backend::cudarc::driver::{
    CudaSlice, CudaView, DevicePtr, DevicePtrMut, DeviceRepr, PushKernelArg, ValidAsZeroBits,
};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{CudaDevice, CudaStorage, DType, Layout, Result, WithDType};

/// The output `[B, O, Ho, Wo]` of input `x` and weight `w` `[O, C, kh, kw]`.
pub(super) fn forward(
    g: &ConvGeometry,
    o: usize,
    x: (&CudaStorage, &Layout),
    w: (&CudaStorage, &Layout),
) -> Result<CudaStorage> {
    cuda_dispatch!(x.0.dtype(), "conv2d", |T| forward_as::<T>(g, o, x, w))
}

/// The input gradient `[B, C, H, W]` from the output gradient `gy` and the weight `w`.
pub(super) fn input_grad(
    g: &ConvGeometry,
    o: usize,
    gy: (&CudaStorage, &Layout),
    w: (&CudaStorage, &Layout),
) -> Result<CudaStorage> {
    cuda_dispatch!(gy.0.dtype(), "conv2d", |T| input_grad_as::<T>(g, o, gy, w))
}

/// The weight gradient `[O, C, kh, kw]` from the input `x` and the output gradient `gy`.
pub(super) fn weight_grad(
    g: &ConvGeometry,
    o: usize,
    x: (&CudaStorage, &Layout),
    gy: (&CudaStorage, &Layout),
) -> Result<CudaStorage> {
    cuda_dispatch!(x.0.dtype(), "conv2d", |T| weight_grad_as::<T>(g, o, x, gy))
}

/// Whether the convolution has nothing to compute (its result is zeros).
fn empty(g: &ConvGeometry, o: usize) -> bool {
    g.b * o * g.l() == 0 || g.c * g.h * g.w == 0
}

fn forward_as<T: CudaDType + DeviceRepr + WithDType + ValidAsZeroBits>(
    g: &ConvGeometry,
    o: usize,
    x: (&CudaStorage, &Layout),
    w: (&CudaStorage, &Layout),
) -> Result<CudaStorage>
where
    CudaBlas: Gemm<T>,
{
    let dev = &x.0.device;
    let len = g.b * o * g.l();
    if empty(g, o) {
        return Ok(T::wrap_cuda_slice(dev.alloc_zeros::<T>(len)?, dev.clone()));
    }
    let kg = KernelGeometry::of(g)?;
    let (xv, wv) = (view::<T>(x.0, x.1, "conv2d: input")?, view::<T>(w.0, w.1, "conv2d: weight")?);
    let cols = im2col(dev, &xv, &kg)?;
    // SAFETY: the GEMM writes every element (β = 0).
    let mut y = unsafe { dev.alloc::<T>(len)? };
    gemm(dev, &gemm_plan::forward(&kg, o), &cols, &wv, &mut y)?;
    Ok(T::wrap_cuda_slice(y, dev.clone()))
}

fn input_grad_as<T: CudaDType + DeviceRepr + WithDType + ValidAsZeroBits>(
    g: &ConvGeometry,
    o: usize,
    gy: (&CudaStorage, &Layout),
    w: (&CudaStorage, &Layout),
) -> Result<CudaStorage>
where
    CudaBlas: Gemm<T>,
{
    let dev = &gy.0.device;
    let len = g.b * g.c * g.h * g.w;
    if empty(g, o) {
        return Ok(T::wrap_cuda_slice(dev.alloc_zeros::<T>(len)?, dev.clone()));
    }
    let kg = KernelGeometry::of(g)?;
    let gyv = view::<T>(gy.0, gy.1, "conv2d: output gradient")?;
    let wv = view::<T>(w.0, w.1, "conv2d: weight")?;
    // SAFETY (both): every element is written, by the GEMM (β = 0) and by col2im.
    let mut cols = unsafe { dev.alloc::<T>(kg.k() * kg.n())? };
    gemm(dev, &gemm_plan::input_grad(&kg, o), &gyv, &wv, &mut cols)?;
    let dx = unsafe { dev.alloc::<T>(len)? };
    let total = len as i64;
    let func = dev.get_or_load_custom_func(&kernel_name("col2im", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&cols).arg(&dx).arg(&total).arg(&kg);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(len)?) }.w()?;
    Ok(T::wrap_cuda_slice(dx, dev.clone()))
}

fn weight_grad_as<T: CudaDType + DeviceRepr + WithDType + ValidAsZeroBits>(
    g: &ConvGeometry,
    o: usize,
    x: (&CudaStorage, &Layout),
    gy: (&CudaStorage, &Layout),
) -> Result<CudaStorage>
where
    CudaBlas: Gemm<T>,
{
    let dev = &x.0.device;
    let len = o * g.k();
    if empty(g, o) {
        return Ok(T::wrap_cuda_slice(dev.alloc_zeros::<T>(len)?, dev.clone()));
    }
    let kg = KernelGeometry::of(g)?;
    let xv = view::<T>(x.0, x.1, "conv2d: input")?;
    let gyv = view::<T>(gy.0, gy.1, "conv2d: output gradient")?;
    let cols = im2col(dev, &xv, &kg)?;
    let n = kg.n();
    // SAFETY (both): every element is written, by the copy and by the GEMM (β = 0).
    let channel_major = unsafe { dev.alloc::<T>(o * n)? };
    let (total, b, o_i, l) = ((o * n) as i64, g.b as i64, o as i64, g.l() as i64);
    let func = dev.get_or_load_custom_func(&kernel_name("to_channel_major", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(&gyv).arg(&channel_major).arg(&total).arg(&b).arg(&o_i).arg(&l);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(o * n)?) }.w()?;
    let mut gw = unsafe { dev.alloc::<T>(len)? };
    gemm(dev, &gemm_plan::weight_grad(&kg, o), &cols, &channel_major, &mut gw)?;
    Ok(T::wrap_cuda_slice(gw, dev.clone()))
}

/// The column matrix `[C·kh·kw, B·L]` of the input `x`.
fn im2col<T: CudaDType + DeviceRepr + WithDType>(
    dev: &CudaDevice,
    x: &CudaView<T>,
    kg: &KernelGeometry,
) -> Result<CudaSlice<T>> {
    let len = kg.k() * kg.n();
    // SAFETY: every element is written by the kernel.
    let cols = unsafe { dev.alloc::<T>(len)? };
    let total = len as i64;
    let func = dev.get_or_load_custom_func(&kernel_name("im2col", T::DTYPE)?, MODULE, PTX)?;
    let mut builder = func.builder();
    builder.arg(x).arg(&cols).arg(&total).arg(kg);
    // SAFETY: the arguments match the kernel's signature and the buffers their sizes.
    unsafe { builder.launch(launch_for(len)?) }.w()?;
    Ok(cols)
}

/// Runs the planned GEMM `spec` (α = 1, β = 0) on the device's cuBLAS handle.
fn gemm<T: WithDType, A: DevicePtr<T>, B: DevicePtr<T>, C: DevicePtrMut<T>>(
    dev: &CudaDevice,
    spec: &GemmSpec,
    a: &A,
    b: &B,
    c: &mut C,
) -> Result<()>
where
    CudaBlas: Gemm<T>,
{
    let int = |v: usize| {
        i32::try_from(v).map_err(|_| candle_core::Error::Msg(format!("conv2d: GEMM size {v} is too large")))
    };
    let op = |t: bool| if t { cublasOperation_t::CUBLAS_OP_T } else { cublasOperation_t::CUBLAS_OP_N };
    let cfg = StridedBatchedConfig {
        gemm: GemmConfig {
            transa: op(spec.trans_a),
            transb: op(spec.trans_b),
            m: int(spec.m)?,
            n: int(spec.n)?,
            k: int(spec.k)?,
            alpha: T::from_f64(1.0),
            lda: int(spec.lda)?,
            ldb: int(spec.ldb)?,
            beta: T::from_f64(0.0),
            ldc: int(spec.ldc)?,
        },
        batch_size: int(spec.batch)?,
        stride_a: spec.stride_a as i64,
        stride_b: spec.stride_b as i64,
        stride_c: spec.stride_c as i64,
    };
    if T::DTYPE == DType::F32 && crate::backend::tf32_allowed() {
        // SAFETY: as below; the operands are f32.
        return unsafe { gemm_tf32(dev, &cfg, a, b, c) };
    }
    // SAFETY: the plan's operands fit the buffers (`gemm_plan`, checked on the host by the tests).
    unsafe { dev.cublas_handle().gemm_strided_batched(cfg, a, b, c) }.w()
}

/// The f32 GEMM `cfg` (α = 1, β = 0) on TF32 tensor cores, as candle runs its f32 matmuls when reduced
/// precision is allowed.
///
/// # Safety
/// The operands are f32 and fit `cfg`.
unsafe fn gemm_tf32<T, A: DevicePtr<T>, B: DevicePtr<T>, C: DevicePtrMut<T>>(
    dev: &CudaDevice,
    cfg: &StridedBatchedConfig<T>,
    a: &A,
    b: &B,
    c: &mut C,
) -> Result<()> {
    let (stream, blas) = (dev.cuda_stream(), dev.cublas_handle());
    let (pa, _ga) = a.device_ptr(&stream);
    let (pb, _gb) = b.device_ptr(&stream);
    let (pc, _gc) = c.device_ptr_mut(&stream);
    let (alpha, beta) = (1f32, 0f32);
    let g = &cfg.gemm;
    let f32_type = cudaDataType_t::CUDA_R_32F;
    gemm_strided_batched_ex(
        *blas.handle(),
        g.transa,
        g.transb,
        g.m,
        g.n,
        g.k,
        (&alpha as *const f32).cast(),
        pa as *const _,
        f32_type,
        g.lda,
        cfg.stride_a,
        pb as *const _,
        f32_type,
        g.ldb,
        cfg.stride_b,
        (&beta as *const f32).cast(),
        pc as *mut _,
        f32_type,
        g.ldc,
        cfg.stride_c,
        cfg.batch_size,
        cublasComputeType_t::CUBLAS_COMPUTE_32F_FAST_TF32,
        cublasGemmAlgo_t::CUBLAS_GEMM_DEFAULT_TENSOR_OP,
    )
    .w()
}
