//! Which implementation of an op runs on given tensors, and the helpers the fused CPU kernels share.
//!
//! Every op with a fused kernel (the method's ops in `ops`, the network's in `nn`) asks [`Kernel::select`]
//! (or [`Kernel::select_with_cuda`], for the ops that have CUDA kernels) once and runs either its CustomOp or
//! its plain-op twin, named `*_slow`, which works on any device and is what the tests pin the fused kernel to.
//! This is the one place that looks at the device: [`device()`] opens the one a config or flag names and says
//! where a fused kernel runs, [`memory`] says how much memory it has, [`driver`] whether the NVIDIA driver can
//! load the build's kernels, [`allow_tf32`] whether f32 GEMMs there may use TF32.

use candle_core::{bail, CpuStorage, DType, Layout, Tensor, Var, WithDType};

#[cfg(feature = "cuda")]
pub(crate) mod cuda;
pub mod device;
pub mod driver;
pub mod memory;
mod precision;

pub use device::{device, device_named, has_tf32, on_cuda, DeviceSpec};
pub use precision::{allow_tf32, tf32_allowed};

/// The implementation an op runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The op's fused CustomOp: on the CPU, and on a CUDA device where the op has a CUDA kernel and the build
    /// has the `cuda` feature (f32 or f64).
    Fused,
    /// The plain candle ops of the op's `*_slow` twin, on any device and dtype.
    Slow,
}

impl Kernel {
    /// For an op whose fused kernel runs on the CPU only: the fused kernel when every tensor is on the CPU and
    /// all share one dtype, f32 or f64; else the plain ops.
    pub fn select(tensors: &[&Tensor]) -> Kernel {
        Self::choose(tensors, false)
    }

    /// For an op whose fused kernel also has a CUDA version: as [`Kernel::select`], and the fused kernel on a
    /// CUDA device too when the build has the `cuda` feature.
    pub fn select_with_cuda(tensors: &[&Tensor]) -> Kernel {
        Self::choose(tensors, cfg!(feature = "cuda"))
    }

    fn choose(tensors: &[&Tensor], cuda: bool) -> Kernel {
        let Some(first) = tensors.first() else { return Kernel::Slow };
        let float = matches!(first.dtype(), DType::F32 | DType::F64);
        let same =
            tensors.iter().all(|t| t.device().same_device(first.device()) && t.dtype() == first.dtype());
        let device = first.device().is_cpu() || (cuda && on_cuda(first));
        if float && same && device {
            Kernel::Fused
        } else {
            Kernel::Slow
        }
    }
}

/// Bytes of the elements of `t`.
pub fn tensor_bytes(t: &Tensor) -> u64 {
    (t.elem_count() * t.dtype().size_in_bytes()) as u64
}

/// Bytes of the values of `vars` together.
pub fn vars_bytes<'a>(vars: impl IntoIterator<Item = &'a Var>) -> u64 {
    vars.into_iter().map(|v| tensor_bytes(v.as_tensor())).sum()
}

/// Whether every value of the float tensor `t` is finite (no NaN, no infinity), on any device.
pub fn all_finite(t: &Tensor) -> crate::Result<bool> {
    Ok(finite_flag(t)?.to_scalar::<f64>()? == 0.0)
}

/// A scalar f64 on `t`'s device, 0 when every value of `t` is finite and NaN otherwise, to read along with
/// other values: x·0 is 0 for every finite x and NaN otherwise, and so is their sum.
pub fn finite_flag(t: &Tensor) -> crate::Result<Tensor> {
    Ok(t.affine(0.0, 0.0)?.to_dtype(DType::F64)?.sum_all()?)
}

/// The contiguous slice of a CPU storage, or an error naming the argument (`what`).
pub(crate) fn contiguous<'a, T: WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&s.as_slice::<T>()?[start..end]),
        None => bail!("{what} must be contiguous"),
    }
}

/// Evaluates `$body` with the type alias `$t` bound to f32 or f64, whichever `$storage` holds, and wraps the
/// returned `Vec` as storage of that dtype; other dtypes are an error naming `$op`. The op's other arguments
/// are read with [`contiguous`], which fails on a dtype that differs from the first.
macro_rules! float_dispatch {
    ($storage:expr, $op:expr, |$t:ident| $body:expr) => {
        match $storage {
            candle_core::CpuStorage::F32(_) => {
                type $t = f32;
                candle_core::CpuStorage::F32($body)
            }
            candle_core::CpuStorage::F64(_) => {
                type $t = f64;
                candle_core::CpuStorage::F64($body)
            }
            other => candle_core::bail!(
                "{}: expected f32 or f64, got {:?}",
                $op,
                candle_core::backend::BackendStorage::dtype(other)
            ),
        }
    };
}
pub(crate) use float_dispatch;
