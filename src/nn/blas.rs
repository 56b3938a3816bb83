//! The GEMM of the conv kernels through Intel MKL's CBLAS (`--features mkl`), about twice the gemm crate's
//! throughput on this project's CPU. The library comes from `intel-mkl-src` (candle's `mkl` feature), which
//! links the MKL found under `MKLROOT` (README: "Faster training on x86 with MKL").

use super::kernels::{Elem, MatMut, MatRef};
use candle_core::DType;
use std::os::raw::c_int;

const ROW_MAJOR: c_int = 101;
const NO_TRANS: c_int = 111;
const TRANS: c_int = 112;

/// Declares CBLAS's `?gemm` for element type `$t`.
macro_rules! declare_gemm {
    ($name:ident, $t:ty) => {
        fn $name(
            layout: c_int,
            transa: c_int,
            transb: c_int,
            m: c_int,
            n: c_int,
            k: c_int,
            alpha: $t,
            a: *const $t,
            lda: c_int,
            b: *const $t,
            ldb: c_int,
            beta: $t,
            c: *mut $t,
            ldc: c_int,
        );
    };
}

extern "C" {
    declare_gemm!(cblas_sgemm, f32);
    declare_gemm!(cblas_dgemm, f64);
}

/// A row-major operand of `rows × cols` as (transpose flag, leading dimension), if one stride is 1.
fn operand(rows: usize, cols: usize, rs: usize, cs: usize) -> Option<(c_int, c_int)> {
    let ld = |v: usize| c_int::try_from(v.max(1)).ok();
    if cs == 1 && rs >= cols {
        Some((NO_TRANS, ld(rs)?))
    } else if rs == 1 && cs >= rows {
        Some((TRANS, ld(cs)?))
    } else {
        None
    }
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs`) through CBLAS; false (nothing done) when a layout or size is one
/// CBLAS cannot express, so the caller falls back to the gemm crate. Sizes are checked by the caller.
pub(crate) fn gemm<T: Elem>(
    (m, n, k): (usize, usize, usize),
    dst: &mut MatMut<T>,
    accumulate: bool,
    lhs: &MatRef<T>,
    rhs: &MatRef<T>,
) -> bool {
    let dims = (c_int::try_from(m), c_int::try_from(n), c_int::try_from(k));
    let (Ok(mi), Ok(ni), Ok(ki)) = dims else { return false };
    let (Some((ta, lda)), Some((tb, ldb))) = (operand(m, k, lhs.rs, lhs.cs), operand(k, n, rhs.rs, rhs.cs))
    else {
        return false;
    };
    if dst.cs != 1 || dst.rs < n {
        return false;
    }
    let Ok(ldc) = c_int::try_from(dst.rs) else { return false };
    // SAFETY: `T::DTYPE` names T's concrete type (Elem is implemented for f32 and f64 only), so the pointer
    // casts are identities; the caller asserted that every element CBLAS touches lies inside the slices.
    let (a, b, c) = (lhs.data.as_ptr(), rhs.data.as_ptr(), dst.data.as_mut_ptr());
    macro_rules! call {
        ($gemm:ident) => {
            let beta = if accumulate { 1.0 } else { 0.0 };
            $gemm(ROW_MAJOR, ta, tb, mi, ni, ki, 1.0, a.cast(), lda, b.cast(), ldb, beta, c.cast(), ldc)
        };
    }
    unsafe {
        match T::DTYPE {
            DType::F32 => call!(cblas_sgemm),
            DType::F64 => call!(cblas_dgemm),
            _ => return false,
        }
    }
    true
}
