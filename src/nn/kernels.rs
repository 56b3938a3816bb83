//! CPU kernels shared by the custom ops: element access, im2col/col2im and a GEMM wrapper.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, DType, Layout, Result};
use gemm::Parallelism;
use rayon::prelude::*;

/// A float type the CPU kernels run on (f32 or f64).
pub(crate) trait Elem:
    Copy
    + Send
    + Sync
    + PartialOrd
    + std::ops::AddAssign
    + std::ops::Add<Output = Self>
    + std::ops::Mul<Output = Self>
    + Into<f64>
    + 'static
{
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
    /// The nearest value to `v` (the accumulation type is f64).
    fn from_f64(v: f64) -> Self;
    /// Runs `f` on a scratch buffer of `len` elements that this thread reuses from call to call (so large
    /// temporaries cost neither an allocation nor page faults); its contents on entry are unspecified.
    fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R;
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
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R {
                thread_local! {
                    static SCRATCH: std::cell::RefCell<Vec<$t>> = const { std::cell::RefCell::new(Vec::new()) };
                }
                SCRATCH.with(|buf| match buf.try_borrow_mut() {
                    Ok(mut buf) => {
                        if buf.len() < len {
                            buf.resize(len, 0.0);
                        }
                        f(&mut buf[..len])
                    }
                    // A nested call on the same thread gets a buffer of its own.
                    Err(_) => f(&mut vec![0.0; len]),
                })
            }
        }
    };
}
elem!(f32, F32, f32::NEG_INFINITY);
elem!(f64, F64, f64::NEG_INFINITY);

/// Independent accumulators of the f64 reductions (so they vectorise instead of waiting on one sum).
const LANES: usize = 8;

/// Σ f(a, b) over pairs of two equally long slices, accumulated in f64 over [`LANES`] partial sums.
pub(crate) fn pair_sum<T: Elem>(a: &[T], b: &[T], f: impl Fn(f64, f64) -> f64) -> f64 {
    let mut acc = [0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(&x, &y)| f(x.into(), y.into())).sum();
    for (xa, xb) in ca.zip(cb) {
        for ((s, &x), &y) in acc.iter_mut().zip(xa).zip(xb) {
            *s += f(x.into(), y.into());
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// The planes of channel `ch` in a contiguous `[b, c, hw]` buffer.
pub(crate) fn planes<T>(x: &[T], ch: usize, (b, c, hw): (usize, usize, usize)) -> impl Iterator<Item = &[T]> {
    (0..b).map(move |n| &x[(n * c + ch) * hw..][..hw])
}

/// `(batch, channels, height·width)` of a 4-D layout.
pub(crate) fn nchw(l: &Layout) -> Result<(usize, usize, usize)> {
    let (b, c, h, w) = l.shape().dims4()?;
    Ok((b, c, h * w))
}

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

/// Minimum columns (images × output pixels) of one chunk's column matrix: enough for an efficient GEMM,
/// small enough that the chunk's buffers stay a few MiB.
const MIN_CHUNK_COLS: usize = 1024;

impl ConvGeometry {
    /// Images per chunk: the fewest whose column matrix has at least [`MIN_CHUNK_COLS`] columns (at most `b`).
    pub fn chunk(&self) -> usize {
        MIN_CHUNK_COLS.div_ceil(self.l().max(1)).clamp(1, self.b.max(1))
    }

    /// The same convolution over `b` images (one chunk).
    pub fn with_batch(&self, b: usize) -> Self {
        Self { b, ..*self }
    }
}

/// Writes the column matrix `[c·kh·kw, b·ho·wo]` of a contiguous NCHW input (row `(c, i, j)`, column
/// `(b, oy, ox)`) into `cols`, every element (zeros where the window lies in the padding).
pub(crate) fn im2col_into<T: Elem>(x: &[T], g: &ConvGeometry, cols: &mut [T]) {
    let (n, l, hw) = (g.n(), g.l(), g.h * g.w);
    cols[..g.k() * n].par_chunks_mut(n).enumerate().for_each(|(r, row)| {
        let (c, i, j) = (r / (g.kh * g.kw), (r / g.kw) % g.kh, r % g.kw);
        let (lo, hi) = g.valid_x(j);
        for b in 0..g.b {
            let plane = &x[(b * g.c + c) * hw..][..hw];
            if g.stride == 1 && g.ho == g.h && g.wo == g.w {
                shifted_plane(plane, g, i, j, (lo, hi), &mut row[b * l..][..l]);
                continue;
            }
            for oy in 0..g.ho {
                let dst = &mut row[b * l + oy * g.wo..][..g.wo];
                let Some(iy) = g.in_y(oy, i) else {
                    dst.fill(T::ZERO);
                    continue;
                };
                let src = &plane[iy * g.w..][..g.w];
                dst[..lo].fill(T::ZERO);
                dst[hi..].fill(T::ZERO);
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
}

/// One image's row `(c, i, j)` of the column matrix of a stride-1 "same" convolution: the input plane shifted
/// by (i − pad, j − pad), with zeros where the shift leaves the image. One contiguous copy, then the rows and
/// columns that came from outside the image are zeroed (much faster than a copy per output row).
fn shifted_plane<T: Elem>(
    plane: &[T],
    g: &ConvGeometry,
    i: usize,
    j: usize,
    cols: (usize, usize),
    dst: &mut [T],
) {
    let (h, w, hw) = (g.h, g.w, g.h * g.w);
    let shift = (i * w + j) as isize - (g.pad * w + g.pad) as isize;
    let first = (-shift).clamp(0, hw as isize) as usize;
    let last = (hw as isize - shift).clamp(first as isize, hw as isize) as usize;
    dst[..first].fill(T::ZERO);
    if first < last {
        let src = (first as isize + shift) as usize..(last as isize + shift) as usize;
        dst[first..last].copy_from_slice(&plane[src]);
    }
    dst[last..].fill(T::ZERO);
    // Output rows whose input row lies outside the image: oy + i < pad or oy + i ≥ h + pad.
    let rows_above = g.pad.saturating_sub(i).min(h);
    let rows_below = (i + h).saturating_sub(h + g.pad).min(h);
    dst[..rows_above * w].fill(T::ZERO);
    dst[(h - rows_below) * w..].fill(T::ZERO);
    let (lo, hi) = cols;
    if lo > 0 || hi < w {
        for row in dst.chunks_mut(w) {
            row[..lo].fill(T::ZERO);
            row[hi..].fill(T::ZERO);
        }
    }
}

/// The adjoint of [`im2col_into`]: sums a column matrix into the contiguous NCHW tensor `x` `[b, c, h, w]`
/// (which it overwrites).
pub(crate) fn col2im_into<T: Elem>(cols: &[T], g: &ConvGeometry, x: &mut [T]) {
    let (n, l, hw) = (g.n(), g.l(), g.h * g.w);
    x[..g.b * g.c * hw].par_chunks_mut(hw).enumerate().for_each(|(bc, plane)| {
        plane.fill(T::ZERO);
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

/// A strided output matrix: element `(r, c)` is at `data[r·rs + c·cs]`.
pub(crate) struct MatMut<'a, T> {
    /// The backing buffer.
    pub data: &'a mut [T],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

/// `dst[m, n] = lhs[m, k] · rhs[k, n]`, or `dst += lhs · rhs` when `accumulate`, on all of rayon's threads.
/// Each output element is summed in the same order on any number of threads and on any machine with the same
/// SIMD kernels (see [`GEMM_KC_MIN`]; gemm picks AVX-512 ones where the CPU has them): the results are the
/// same bits.
pub(crate) fn matmul_into<T: Elem>(
    m: usize,
    n: usize,
    k: usize,
    dst: MatMut<T>,
    accumulate: bool,
    lhs: MatRef<T>,
    rhs: MatRef<T>,
) {
    let fits = |len: usize, rows: usize, cols: usize, rs: usize, cs: usize| {
        rows == 0 || cols == 0 || len > (rows - 1) * rs + (cols - 1) * cs
    };
    assert!(fits(dst.data.len(), m, n, dst.rs, dst.cs), "matmul: dst too small");
    assert!(k == 0 || fits(lhs.data.len(), m, k, lhs.rs, lhs.cs), "matmul: lhs too small");
    assert!(k == 0 || fits(rhs.data.len(), k, n, rhs.rs, rhs.cs), "matmul: rhs too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                for c in 0..n {
                    dst.data[r * dst.rs + c * dst.cs] = T::ZERO;
                }
            }
        }
        return;
    }
    if m == 1 || n == 1 {
        return matmul_widened((m, n, k), dst, accumulate, lhs, rhs);
    }
    // rayon's own count: the parts below run on its pool, and candle's `get_num_threads` reads /proc/cpuinfo
    // at every call (62 µs here, against a batch-1 forward's 36 GEMMs of about 1 ms each).
    let threads = rayon::current_num_threads();
    let gemm_on = |part: Part, par: Parallelism| {
        for (k0, k1) in depth_chunks(k) {
            let read_dst = accumulate || k0 > 0;
            // SAFETY: the asserts keep every index of the whole product inside lhs, rhs and dst, a part only
            // narrows the rows or the columns and a depth chunk the inner dimension, parts write disjoint
            // elements of `dst` (which is borrowed mutably, so nothing else aliases it), and gemm computes
            // dst = alpha·dst + beta·lhs·rhs, reading dst only when `read_dst`.
            unsafe {
                gemm::gemm(
                    part.m,
                    part.n,
                    k1 - k0,
                    (dst.data.as_ptr() as *mut T).add(part.dst),
                    dst.cs as isize,
                    dst.rs as isize,
                    read_dst,
                    lhs.data.as_ptr().add(part.lhs + k0 * lhs.cs),
                    lhs.cs as isize,
                    lhs.rs as isize,
                    rhs.data.as_ptr().add(part.rhs + k0 * rhs.rs),
                    rhs.cs as isize,
                    rhs.rs as isize,
                    if read_dst { T::ONE } else { T::ZERO },
                    T::ONE,
                    false,
                    false,
                    false,
                    par,
                );
            }
        }
    };
    let whole = Part { m, n, dst: 0, lhs: 0, rhs: 0 };
    if threads <= 1 {
        return gemm_on(whole, Parallelism::None);
    }
    if m.saturating_mul(n).saturating_mul(k) > SPLIT_MAX_WORK {
        return gemm_on(whole, Parallelism::Rayon(threads));
    }
    let (along_n, step, parts) = split_plan(m, n, threads);
    let len = if along_n { n } else { m };
    (0..parts).into_par_iter().for_each(|i| {
        let start = i * step;
        let size = if i + 1 == parts { len - start } else { step };
        let part = if along_n {
            Part { m, n: size, dst: start * dst.cs, lhs: 0, rhs: start * rhs.cs }
        } else {
            Part { m: size, n, dst: start * dst.rs, lhs: start * lhs.rs, rhs: 0 }
        };
        gemm_on(part, Parallelism::None);
    });
}

/// [`matmul_into`] of a product with one row or one column, as the product with that row (of lhs) or column
/// (of rhs) twice, in row-major copies; the other operand is read as it is. gemm computes a one-row or
/// one-column product as a matrix–vector product, which sums in another order than a row or column of a wider
/// product does, so a one-image batch whose layer has one output pixel would differ in its last bits from the
/// same image in a larger batch.
fn matmul_widened<T: Elem>(
    (m, n, k): (usize, usize, usize),
    dst: MatMut<T>,
    acc: bool,
    lhs: MatRef<T>,
    rhs: MatRef<T>,
) {
    let (m2, n2) = (if m == 1 { 2 } else { m }, if n == 1 { 2 } else { n });
    let filled = |rows: usize, cols: usize, at: &dyn Fn(usize, usize) -> T| -> Vec<T> {
        (0..rows).flat_map(|r| (0..cols).map(move |c| (r, c))).map(|(r, c)| at(r, c)).collect()
    };
    let wide_lhs = (m == 1).then(|| filled(2, k, &|_, p| lhs.data[p * lhs.cs]));
    let wide_rhs = (n == 1).then(|| filled(k, 2, &|p, _| rhs.data[p * rhs.rs]));
    let at_dst = |r: usize, c: usize| r.min(m - 1) * dst.rs + c.min(n - 1) * dst.cs;
    let mut wide_dst =
        if acc { filled(m2, n2, &|r, c| dst.data[at_dst(r, c)]) } else { vec![T::ZERO; m2 * n2] };
    let lhs = wide_lhs.as_deref().map_or(lhs, |data| MatRef { data, rs: k, cs: 1 });
    let rhs = wide_rhs.as_deref().map_or(rhs, |data| MatRef { data, rs: 2, cs: 1 });
    matmul_into(m2, n2, k, MatMut { data: &mut wide_dst, rs: n2, cs: 1 }, acc, lhs, rhs);
    for r in 0..m {
        for c in 0..n {
            dst.data[at_dst(r, c)] = wide_dst[r * n2 + c];
        }
    }
}

/// How [`matmul_into`] splits an `m` × `n` product among `threads`: along the columns (else the rows), the
/// part length and the number of parts, the last taking the rest. Along the columns when they are at least 4
/// times the rows, else the rows, where the parts stay on the whole's side of gemm's small-product bound;
/// else along the other side, keeping the side over the bound whole.
fn split_plan(m: usize, n: usize, threads: usize) -> (bool, usize, usize) {
    let small = |rows: usize, cols: usize| rows <= GEMM_SMALL && cols <= GEMM_SMALL;
    let plan = |along_n: bool| {
        let len = if along_n { n } else { m };
        let step = len.div_ceil(threads).next_multiple_of(SPLIT_ALIGN).min(len);
        let mut parts = len.div_ceil(step);
        if parts > 1 && len - (parts - 1) * step < SPLIT_ALIGN {
            parts -= 1;
        }
        let shortest = step.min(len - (parts - 1) * step);
        let kept = if along_n { m } else { n };
        (along_n, step, parts, small(m, n) || !small(kept, shortest))
    };
    let (along_n, step, parts, same_side) = plan(n >= 4 * m);
    if same_side {
        (along_n, step, parts)
    } else {
        let (along_n, step, parts, _) = plan(!along_n);
        (along_n, step, parts)
    }
}

/// GEMMs of at most this many multiply-adds are split by hand into one single-threaded GEMM per thread, along
/// the output's rows or (when it is at least 4 times wider than tall) its columns: at batch 1 the network's
/// GEMMs are small, and there gemm's own threading costs up to a quarter more time. A part never crosses gemm's
/// small-product bound [`GEMM_SMALL`] (below it gemm sizes its blocks another way), nor is narrower than
/// [`SPLIT_ALIGN`]; with the depth chunks of [`depth_chunks`], each output element is summed in the same
/// order on any number of threads: the results are the same bits.
const SPLIT_MAX_WORK: usize = 1 << 27;

/// gemm's smallest depth block. It sums a product's inner dimension block by block, in blocks sized from the
/// L1 cache it reads off the machine (512 or more, balanced: a 48 KiB 12-way L1 gives depth 4608 five blocks
/// of 922, a 32 KiB 8-way one nine of 512), so the same product rounds differently on another CPU. Given depth
/// chunks of at most this many, it sums each in one block, on every machine.
const GEMM_KC_MIN: usize = 512;

/// The depth chunks `[start, end)` [`matmul_into`] hands gemm one after another: as few as keep each within
/// [`GEMM_KC_MIN`], of balanced sizes (a product's whole depth when it is that shallow).
fn depth_chunks(k: usize) -> impl Iterator<Item = (usize, usize)> {
    let chunks = k.div_ceil(GEMM_KC_MIN);
    let size = k.div_ceil(chunks.max(1));
    (0..chunks).map(move |i| (i * size, ((i + 1) * size).min(k)))
}

/// gemm's small-product bound: at most this many rows and columns.
const GEMM_SMALL: usize = 64;

/// The parts of a split GEMM start at multiples of this many rows or columns (whole micro-kernel tiles).
const SPLIT_ALIGN: usize = 16;

/// One part of a split GEMM: its rows and columns and the element offsets of its corner in dst, lhs and rhs.
#[derive(Clone, Copy)]
struct Part {
    m: usize,
    n: usize,
    dst: usize,
    lhs: usize,
    rhs: usize,
}

/// Copies `[b, o, l]` (batch-major) into `[o, b·l]` (channel-major).
pub(crate) fn to_channel_major<T: Elem>(src: &[T], b: usize, o: usize, l: usize, dst: &mut [T]) {
    let n = b * l;
    dst[..o * n].par_chunks_mut(n).enumerate().for_each(|(oc, row)| {
        for (bi, d) in row.chunks_mut(l).enumerate() {
            d.copy_from_slice(&src[(bi * o + oc) * l..][..l]);
        }
    });
}

/// Copies `[o, b·l]` (channel-major) into `[b, o, l]` (batch-major).
pub(crate) fn to_batch_major<T: Elem>(src: &[T], b: usize, o: usize, l: usize, dst: &mut [T]) {
    let n = b * l;
    dst[..o * n].par_chunks_mut(l).enumerate().for_each(|(bo, d)| {
        let (bi, oc) = (bo / o, bo % o);
        d.copy_from_slice(&src[oc * n + bi * l..][..l]);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_chunks_cover_the_depth_in_balanced_chunks_gemm_sums_whole() {
        for k in [1, 27, 511, 512, 513, 576, 1024, 1152, 2304, 4096, 4608, 9999] {
            let chunks: Vec<(usize, usize)> = depth_chunks(k).collect();
            assert_eq!(chunks.len(), k.div_ceil(GEMM_KC_MIN), "k = {k}: as few as fit");
            assert_eq!((chunks[0].0, chunks.last().unwrap().1), (0, k), "k = {k}");
            assert!(chunks.windows(2).all(|w| w[0].1 == w[1].0), "k = {k}: contiguous");
            let sizes: Vec<usize> = chunks.iter().map(|(a, b)| b - a).collect();
            assert!(sizes.iter().all(|s| (1..=GEMM_KC_MIN).contains(s)), "k = {k}: {sizes:?}");
            assert!(
                sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= chunks.len(),
                "k = {k}: {sizes:?}"
            );
        }
        assert_eq!(depth_chunks(0).count(), 0);
        assert_eq!(depth_chunks(4608).collect::<Vec<_>>()[1], (512, 1024));
        assert_eq!(depth_chunks(576).collect::<Vec<_>>(), [(0, 288), (288, 576)]);
    }

    #[test]
    fn a_one_row_or_one_column_product_is_the_same_bits_as_that_row_or_column_of_a_wider_one() {
        let values = |len: usize, seed: usize| -> Vec<f32> {
            (0..len).map(|i| (((i * 7919 + seed * 104729) % 1999) as f32 / 999.5 - 1.0) * 0.37).collect()
        };
        // (rows, columns) of the wide product and of the narrow one taken from its corner; depth 4608 and
        // 27 (one chunk, and one product of at most 16 × 16 outputs).
        let cases = [(4608, (512, 3), (512, 1)), (27, (3, 64), (1, 64)), (4608, (3, 3), (1, 1))];
        for (k, (mw, nw), (m1, n1)) in cases {
            let (lhs, rhs, init) = (values(mw * k, 1), values(k * nw, 2), values(mw * nw, 3));
            for accumulate in [false, true] {
                // The corner m × n of the product of lhs [mw, k] and rhs [k, nw], from contiguous copies.
                let product = |m: usize, n: usize| -> Vec<u32> {
                    let mut dst: Vec<f32> = (0..m * n).map(|i| init[(i / n) * nw + i % n]).collect();
                    let rhs: Vec<f32> = (0..k * n).map(|i| rhs[(i / n) * nw + i % n]).collect();
                    matmul_into(
                        m,
                        n,
                        k,
                        MatMut { data: &mut dst, rs: n, cs: 1 },
                        accumulate,
                        MatRef { data: &lhs, rs: k, cs: 1 },
                        MatRef { data: &rhs, rs: n, cs: 1 },
                    );
                    dst.iter().map(|v| v.to_bits()).collect()
                };
                let wide = product(mw, nw);
                let corner: Vec<u32> = (0..m1 * n1).map(|i| wide[(i / n1) * nw + i % n1]).collect();
                assert_eq!(
                    product(m1, n1),
                    corner,
                    "{m1} × {n1} of {mw} × {nw}, depth {k}, accumulate {accumulate}"
                );
            }
        }
    }

    #[test]
    fn split_parts_cover_the_product_and_stay_on_the_wholes_side_of_gemms_small_bound() {
        let small = |rows: usize, cols: usize| rows <= GEMM_SMALL && cols <= GEMM_SMALL;
        for m in (1..300).step_by(7) {
            for n in (1..300).step_by(5) {
                for threads in 2..9 {
                    let (along_n, step, parts) = split_plan(m, n, threads);
                    let (len, kept) = if along_n { (n, m) } else { (m, n) };
                    let sizes: Vec<usize> =
                        (0..parts).map(|i| if i + 1 == parts { len - i * step } else { step }).collect();
                    assert_eq!(sizes.iter().sum::<usize>(), len, "{m}×{n}, {threads} threads");
                    for &size in &sizes {
                        assert!(parts == 1 || size >= SPLIT_ALIGN, "{m}×{n}, {threads} threads: {sizes:?}");
                        assert_eq!(small(kept, size), small(m, n), "{m}×{n}, {threads} threads: {sizes:?}");
                    }
                }
            }
        }
    }
}
