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
