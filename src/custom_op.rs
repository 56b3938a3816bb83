//! Helpers shared by the fused CPU CustomOps (grid, projector, losses).

use candle_core::{bail, CpuStorage, Layout, WithDType};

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
