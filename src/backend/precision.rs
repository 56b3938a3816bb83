//! Whether f32 GEMMs on a CUDA device may run on TF32 tensor cores (products of 10-bit mantissas, f32 sums):
//! PyTorch's default for convolutions, off in dprost so that a GPU run gives the CPU's results up to f32
//! rounding. One switch for the process, which also sets candle's own, so that candle's matmuls and dprost's
//! convolutions agree.

use std::sync::atomic::{AtomicBool, Ordering};

static TF32: AtomicBool = AtomicBool::new(false);

/// Allows (or forbids) TF32 for every later f32 GEMM on a CUDA device; the CPU has no TF32 and ignores it.
pub fn allow_tf32(on: bool) {
    TF32.store(on, Ordering::Relaxed);
    #[cfg(feature = "cuda")]
    candle_core::cuda_backend::set_gemm_reduced_precision_f32(on);
}

/// Whether f32 GEMMs on a CUDA device may use TF32 now.
pub fn tf32_allowed() -> bool {
    TF32.load(Ordering::Relaxed)
}
