//! Whether f32 GEMMs on a CUDA device may run on TF32 tensor cores (products of 10-bit mantissas, f32 sums):
//! PyTorch's default for convolutions, off in dprost so that a GPU run gives the CPU's results up to f32
//! rounding. The switch is candle's own, for the whole process, so that candle's matmuls and dprost's
//! convolutions always agree.

/// Allows (or forbids) TF32 for every later f32 GEMM on a CUDA device.
#[cfg(feature = "cuda")]
pub fn allow_tf32(on: bool) {
    candle_core::cuda_backend::set_gemm_reduced_precision_f32(on);
}

/// Allows (or forbids) TF32 for every later f32 GEMM on a CUDA device: a build without CUDA has none.
#[cfg(not(feature = "cuda"))]
pub fn allow_tf32(_on: bool) {}

/// Whether f32 GEMMs on a CUDA device may use TF32 now.
#[cfg(feature = "cuda")]
pub fn tf32_allowed() -> bool {
    candle_core::cuda_backend::gemm_reduced_precision_f32()
}

/// Whether f32 GEMMs on a CUDA device may use TF32 now: never in a build without CUDA.
#[cfg(not(feature = "cuda"))]
pub fn tf32_allowed() -> bool {
    false
}
