//! CPU kernels shared by the custom ops: element access, im2col/col2im and a GEMM wrapper.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, DType, Layout, Result};
use gemm::Parallelism;
use rayon::prelude::*;

/// A float type the CPU kernels run on (f32 or f64).
pub(crate) trait Elem: Copy + Send + Sync + PartialOrd + std::ops::AddAssign + 'static {
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// Negative infinity (the padding value of a max-pool).
    const NEG_INF: Self;
    /// The candle dtype.
    const DTYPE: DType;
    /// The contiguous slice of `s` described by `l`, or an error if `s` holds another dtype or `l` is strided.
    fn slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [Self]>;
    /// Wraps a buffer as storage.
    fn storage(v: Vec<Self>) -> CpuStorage;
}

macro_rules! elem {
    ($t:ty, $variant:ident, $neg_inf:expr) => {
        impl Elem for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NEG_INF: Self = $neg_inf;
            const DTYPE: DType = DType::$variant;
            fn slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [Self]> {
                let CpuStorage::$variant(v) = s else {
                    candle_core::bail!("{op}: expected {:?} storage, got {:?}", Self::DTYPE, s.dtype())
                };
                match l.contiguous_offsets() {
                    Some((start, end)) => Ok(&v[start..end]),
                    None => candle_core::bail!("{op}: input must be contiguous"),
                }
            }
            fn storage(v: Vec<Self>) -> CpuStorage {
                CpuStorage::$variant(v)
            }
        }
    };
}
elem!(f32, F32, f32::NEG_INFINITY);
elem!(f64, F64, f64::NEG_INFINITY);

/// The geometry of a 2-D convolution (dilation 1, one group) on NCHW input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    /// Batch size.
    pub b: usize,
    /// Input channels.
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes).
    pub pad: usize,
    /// Output height.
    pub ho: usize,
    /// Output width.
    pub wo: usize,
}

impl ConvGeometry {
    /// The geometry for input `[b, c, h, w]` and kernel `kh × kw`; errors if the kernel exceeds the padded input.
    pub fn new(x: [usize; 4], kh: usize, kw: usize, stride: usize, pad: usize) -> Result<Self> {
        let [b, c, h, w] = x;
        if stride == 0 || h + 2 * pad < kh || w + 2 * pad < kw {
            candle_core::bail!("window {kh}x{kw} (stride {stride}, padding {pad}) does not fit input {h}x{w}")
        }
        let ho = (h + 2 * pad - kh) / stride + 1;
        let wo = (w + 2 * pad - kw) / stride + 1;
        Ok(Self { b, c, h, w, kh, kw, stride, pad, ho, wo })
    }

    /// Rows of the column matrix: c·kh·kw.
    pub fn k(&self) -> usize {
        self.c * self.kh * self.kw
    }

    /// Output pixels per image.
    pub fn l(&self) -> usize {
        self.ho * self.wo
    }

    /// Columns of the column matrix: b·ho·wo.
    pub fn n(&self) -> usize {
        self.b * self.l()
    }

    /// The input row read by output row `oy` at kernel row `i`, if inside the image.
    fn in_y(&self, oy: usize, i: usize) -> Option<usize> {
        (oy * self.stride + i).checked_sub(self.pad).filter(|&y| y < self.h)
    }

    /// The output columns `[lo, hi)` whose input column at kernel column `j` lies inside the image.
    fn valid_x(&self, j: usize) -> (usize, usize) {
        let s = self.stride;
        let lo = if self.pad > j { (self.pad - j).div_ceil(s) } else { 0 };
        let hi = if self.w + self.pad > j { ((self.w + self.pad - j - 1) / s + 1).min(self.wo) } else { 0 };
        (lo.min(hi), hi)
    }
}

/// The column matrix `[c·kh·kw, b·ho·wo]` of a contiguous NCHW input (row `(c, i, j)`, column `(b, oy, ox)`).
pub(crate) fn im2col<T: Elem>(x: &[T], g: &ConvGeometry) -> Vec<T> {
    let (n, l, hw) = (g.n(), g.l(), g.h * g.w);
    let mut cols = vec![T::ZERO; g.k() * n];
    cols.par_chunks_mut(n).enumerate().for_each(|(r, row)| {
        let (c, i, j) = (r / (g.kh * g.kw), (r / g.kw) % g.kh, r % g.kw);
        let (lo, hi) = g.valid_x(j);
        for b in 0..g.b {
            let plane = &x[(b * g.c + c) * hw..][..hw];
            for oy in 0..g.ho {
                let Some(iy) = g.in_y(oy, i) else { continue };
                let src = &plane[iy * g.w..][..g.w];
                let dst = &mut row[b * l + oy * g.wo..][..g.wo];
                if g.stride == 1 {
                    dst[lo..hi].copy_from_slice(&src[lo + j - g.pad..hi + j - g.pad]);
                } else {
                    for (ox, d) in dst.iter_mut().enumerate().take(hi).skip(lo) {
                        *d = src[ox * g.stride + j - g.pad];
                    }
                }
            }
        }
    });
    cols
}

/// The adjoint of [`im2col`]: sums a column matrix back into a contiguous NCHW tensor `[b, c, h, w]`.
pub(crate) fn col2im<T: Elem>(cols: &[T], g: &ConvGeometry) -> Vec<T> {
    let (n, l, hw) = (g.n(), g.l(), g.h * g.w);
    let mut x = vec![T::ZERO; g.b * g.c * hw];
    x.par_chunks_mut(hw).enumerate().for_each(|(bc, plane)| {
        let (b, c) = (bc / g.c, bc % g.c);
        for i in 0..g.kh {
            for j in 0..g.kw {
                let r = (c * g.kh + i) * g.kw + j;
                let row = &cols[r * n + b * l..][..l];
                let (lo, hi) = g.valid_x(j);
                for oy in 0..g.ho {
                    let Some(iy) = g.in_y(oy, i) else { continue };
                    let src = &row[oy * g.wo..][..g.wo];
                    let dst = &mut plane[iy * g.w..][..g.w];
                    if g.stride == 1 {
                        for (d, &s) in dst[lo + j - g.pad..hi + j - g.pad].iter_mut().zip(&src[lo..hi]) {
                            *d += s;
                        }
                    } else {
                        for (ox, &s) in src.iter().enumerate().take(hi).skip(lo) {
                            dst[ox * g.stride + j - g.pad] += s;
                        }
                    }
                }
            }
        }
    });
    x
}

/// A strided read-only matrix operand: element `(r, c)` is at `ptr[r·rs + c·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct MatRef<'a, T> {
    /// The backing buffer.
    pub data: &'a [T],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

/// `dst[m, n] = lhs[m, k] · rhs[k, n]` with a row-major contiguous `dst`, on all of rayon's threads.
pub(crate) fn matmul<T: Elem>(m: usize, n: usize, k: usize, dst: &mut [T], lhs: MatRef<T>, rhs: MatRef<T>) {
    assert!(dst.len() >= m * n, "matmul: destination too small");
    assert!(
        m == 0 || k == 0 || lhs.data.len() > (m - 1) * lhs.rs + (k - 1) * lhs.cs,
        "matmul: lhs too small"
    );
    assert!(
        n == 0 || k == 0 || rhs.data.len() > (k - 1) * rhs.rs + (n - 1) * rhs.cs,
        "matmul: rhs too small"
    );
    let threads = candle_core::utils::get_num_threads();
    let par = if threads > 1 { Parallelism::Rayon(threads) } else { Parallelism::None };
    // SAFETY: the asserts above keep every index gemm touches inside the three buffers; dst does not alias them.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            T::ZERO,
            T::ONE,
            false,
            false,
            false,
            par,
        )
    }
}
