//! Launching dprost's CUDA kernels (`kernels/dprost.cu`, compiled to PTX by `build.rs` when the `cuda`
//! feature is on): the module, contiguous views of a storage, and launch shapes.

use candle_core::cuda_backend::cudarc::driver::{CudaView, LaunchConfig};
use candle_core::cuda_backend::CudaDType;
use candle_core::{CudaStorage, DType, Layout};

/// The PTX of `kernels/dprost.cu`.
pub(crate) const PTX: &str = include_str!(concat!(env!("OUT_DIR"), "/dprost.ptx"));

/// The module name the PTX is loaded under (once per device).
pub(crate) const MODULE: &str = "dprost";

/// The name of kernel `name` for tensors of `dtype`: `name_f32` or `name_f64`.
pub(crate) fn kernel_name(name: &str, dtype: DType) -> candle_core::Result<String> {
    match dtype {
        DType::F32 => Ok(format!("{name}_f32")),
        DType::F64 => Ok(format!("{name}_f64")),
        other => candle_core::bail!("{name}: expected f32 or f64, got {other:?}"),
    }
}

/// Evaluates `$body` with the type alias `$t` bound to f32 or f64, whichever `$dtype` is; another dtype is an
/// error naming `$op` (the launchers' counterpart of `float_dispatch`).
macro_rules! cuda_dispatch {
    ($dtype:expr, $op:expr, |$t:ident| $body:expr) => {
        match $dtype {
            candle_core::DType::F32 => {
                type $t = f32;
                $body
            }
            candle_core::DType::F64 => {
                type $t = f64;
                $body
            }
            other => candle_core::bail!("{}: expected f32 or f64, got {other:?}", $op),
        }
    };
}
pub(crate) use cuda_dispatch;

/// The contiguous device view of `s` as `T`, or an error naming the argument `what`.
pub(crate) fn view<'a, T: CudaDType>(
    s: &'a CudaStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<CudaView<'a, T>> {
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(s.as_cuda_slice::<T>()?.slice(start..end)),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// One thread per item, in blocks of 128; an error past the 2³¹ − 1 blocks of a launch.
pub(crate) fn launch_for(items: usize) -> candle_core::Result<LaunchConfig> {
    const BLOCK: usize = 128;
    match u32::try_from(items.div_ceil(BLOCK).max(1)) {
        Ok(blocks) if blocks < 1 << 31 => Ok(LaunchConfig {
            grid_dim: (blocks, 1, 1),
            block_dim: (BLOCK as u32, 1, 1),
            shared_mem_bytes: 0,
        }),
        _ => candle_core::bail!("{items} threads are more than one CUDA launch takes"),
    }
}
