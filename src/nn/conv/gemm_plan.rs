//! The CUDA convolution's plan, built without the `cuda` feature so that the tests can check it on the host:
//! the three cuBLAS GEMMs (column-major, strided-batched)
//! of the forward pass, the input gradient and the weight gradient, over row-major buffers: the column
//! matrix `cols` `[K, B·L]` (K = C·kh·kw, L = Ho·Wo), the weight `[O, K]`, the output (gradient) `[B, O, L]`
//! and its channel-major copy `[O, B·L]`.

use super::super::kernel_geometry::KernelGeometry;

/// One cuBLAS GEMM, C = op(A)·op(B), in cuBLAS's column-major terms: op(A) is m×k,
/// op(B) k×n, C m×n, each stored with its leading dimension; run `batch` times, the i-th at element offsets
/// i·stride into A, B and C.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmSpec {
    pub trans_a: bool,
    pub trans_b: bool,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub lda: usize,
    pub ldb: usize,
    pub ldc: usize,
    pub batch: usize,
    pub stride_a: usize,
    pub stride_b: usize,
    pub stride_c: usize,
}

/// The forward GEMM, one per image: A = `cols`, B = the weight, C = the output `[B, O, L]`.
pub fn forward(g: &KernelGeometry, o: usize) -> GemmSpec {
    let (k, l, n) = (g.k(), g.l(), g.n());
    GemmSpec {
        trans_a: false,
        trans_b: false,
        m: l,
        n: o,
        k,
        lda: n,
        ldb: k,
        ldc: l,
        batch: g.b as usize,
        stride_a: l,
        stride_b: 0,
        stride_c: o * l,
    }
}

/// The input gradient's GEMM, one per image: A = the output gradient `[B, O, L]`, B = the weight, C = `cols`
/// (which col2im then sums into the input gradient).
pub fn input_grad(g: &KernelGeometry, o: usize) -> GemmSpec {
    let (k, l, n) = (g.k(), g.l(), g.n());
    GemmSpec {
        trans_a: false,
        trans_b: true,
        m: l,
        n: k,
        k: o,
        lda: l,
        ldb: k,
        ldc: n,
        batch: g.b as usize,
        stride_a: o * l,
        stride_b: 0,
        stride_c: l,
    }
}

/// The weight gradient's GEMM: A = `cols` of the input, B = the output gradient's channel-major copy
/// `[O, B·L]`, C = the weight gradient `[O, K]`.
pub fn weight_grad(g: &KernelGeometry, o: usize) -> GemmSpec {
    let (k, n) = (g.k(), g.n());
    GemmSpec {
        trans_a: true,
        trans_b: false,
        m: k,
        n: o,
        k: n,
        lda: n,
        ldb: n,
        ldc: k,
        batch: 1,
        stride_a: 0,
        stride_b: 0,
        stride_c: 0,
    }
}
