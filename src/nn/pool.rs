//! 2-D max-pooling with padding and a correct backward (a custom op on the CPU and on a CUDA device, f32/f64;
//! stock ops elsewhere).

use super::kernels::{ConvGeometry, Elem};
use crate::backend::{float_dispatch, Kernel};
use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

#[cfg(feature = "cuda")]
mod cuda;

/// Max-pool `x [B,C,H,W]` with a square `kernel`, `stride` and implicit −∞ `padding` (PyTorch's
/// `max_pool2d`, `ceil_mode=False`). The gradient goes to the first maximum of each window in row-major
/// order, as in PyTorch.
///
/// Where it has no kernel (other devices or dtypes) it is composed of stock ops: pad with the input
/// minimum, strided views and `maximum` (whose gradient candle splits on ties).
pub fn max_pool2d(x: &Tensor, kernel: usize, stride: usize, padding: usize) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    if kernel == 0 || 2 * padding > kernel {
        candle_core::bail!("max_pool2d: padding {padding} must be at most half of kernel {kernel}")
    }
    let g = ConvGeometry::new([b, c, h, w], kernel, kernel, stride, padding)?;
    match Kernel::select_with_cuda(&[x]) {
        Kernel::Fused => x.contiguous()?.apply_op1(MaxPool { g }),
        Kernel::Slow => slow(x, &g),
    }
}

/// The same pool composed of plain tensor ops: the fallback off the CPU, public for comparison.
pub fn max_pool2d_slow(x: &Tensor, kernel: usize, stride: usize, padding: usize) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    slow(x, &ConvGeometry::new([b, c, h, w], kernel, kernel, stride, padding)?)
}

fn slow(x: &Tensor, g: &ConvGeometry) -> Result<Tensor> {
    let low = x.flatten_all()?.min(0)?.to_dtype(DType::F64)?.to_scalar::<f64>()? - 1.0;
    let mut padded = x.clone();
    if g.pad > 0 {
        let fill = |dim: usize, len: usize, t: &Tensor| -> Result<Tensor> {
            let mut dims = t.dims().to_vec();
            dims[dim] = len;
            let side = Tensor::full(low, dims, t.device())?.to_dtype(t.dtype())?;
            Tensor::cat(&[&side, t, &side], dim)
        };
        padded = fill(3, g.pad, &fill(2, g.pad, &padded)?)?;
    }
    let mut out: Option<Tensor> = None;
    for i in 0..g.kh {
        for j in 0..g.kw {
            let rows = padded.narrow(2, i, (g.ho - 1) * g.stride + 1)?;
            let win = rows.narrow(3, j, (g.wo - 1) * g.stride + 1)?;
            let win = strided(&strided(&win, 2, g.stride, g.ho)?, 3, g.stride, g.wo)?;
            out = Some(match out {
                None => win,
                Some(m) => m.maximum(&win)?,
            });
        }
    }
    out.ok_or_else(|| candle_core::Error::Msg("max_pool2d: empty kernel".into()))
}

/// Every `step`-th of `count` elements along `dim` (index_select keeps the gradient exact).
fn strided(t: &Tensor, dim: usize, step: usize, count: usize) -> Result<Tensor> {
    if step == 1 {
        return Ok(t.clone());
    }
    let idx: Vec<u32> = (0..count as u32).map(|i| i * step as u32).collect();
    t.contiguous()?.index_select(&Tensor::new(idx, t.device())?, dim)
}

/// The flat index (within one plane) and value of the first maximum of output cell `(oy, ox)`.
fn argmax<T: Elem>(plane: &[T], g: &ConvGeometry, oy: usize, ox: usize) -> Option<(usize, T)> {
    // The window's rows or columns, clipped to the image: [start − pad, start − pad + k) ∩ [0, n).
    let span = |o: usize, k: usize, n: usize| {
        let start = o * g.stride;
        (start.saturating_sub(g.pad), (start + k).saturating_sub(g.pad).min(n))
    };
    let ((y0, y1), (x0, x1)) = (span(oy, g.kh, g.h), span(ox, g.kw, g.w));
    let mut best: Option<(usize, T)> = None;
    for iy in y0..y1 {
        let row = &plane[iy * g.w..][..g.w];
        for (ix, &v) in row.iter().enumerate().take(x1).skip(x0) {
            // A larger value or a NaN replaces the current maximum, as in PyTorch.
            #[allow(clippy::eq_op)]
            let nan = v != v;
            if best.is_none_or(|(_, m)| v > m || nan) {
                best = Some((iy * g.w + ix, v));
            }
        }
    }
    best
}

/// The forward op.
struct MaxPool {
    g: ConvGeometry,
}

impl MaxPool {
    fn run<T: Elem>(&self, x: &[T]) -> Vec<T> {
        let g = &self.g;
        let (hw, l) = (g.h * g.w, g.l());
        let mut out = vec![T::NEG_INF; g.b * g.c * l];
        out.par_chunks_mut(l).enumerate().for_each(|(p, dst)| {
            let plane = &x[p * hw..][..hw];
            for oy in 0..g.ho {
                for ox in 0..g.wo {
                    if let Some((_, v)) = argmax(plane, g, oy, ox) {
                        dst[oy * g.wo + ox] = v;
                    }
                }
            }
        });
        out
    }
}

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "max-pool2d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let shape = Shape::from((g.b, g.c, g.ho, g.wo));
        let out = float_dispatch!(s, "max_pool2d", |T| self.run(T::slice(s, l, "max_pool2d")?));
        Ok((out, shape))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(x.apply_op2_no_bwd(&grad.contiguous()?, &MaxPoolGrad { g: self.g })?))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s: &candle_core::CudaStorage,
        l: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::max_pool(&self.g, (s, l))
    }
}

/// The backward op: arguments (input, output gradient) → input gradient.
struct MaxPoolGrad {
    g: ConvGeometry,
}

impl MaxPoolGrad {
    fn run<T: Elem>(&self, x: &[T], gy: &[T]) -> Vec<T> {
        let g = &self.g;
        let (hw, l) = (g.h * g.w, g.l());
        let mut gx = vec![T::ZERO; x.len()];
        gx.par_chunks_mut(hw).enumerate().for_each(|(p, dst)| {
            let plane = &x[p * hw..][..hw];
            let grad = &gy[p * l..][..l];
            for oy in 0..g.ho {
                for ox in 0..g.wo {
                    if let Some((at, _)) = argmax(plane, g, oy, ox) {
                        dst[at] += grad[oy * g.wo + ox];
                    }
                }
            }
        });
        gx
    }
}

impl CustomOp2 for MaxPoolGrad {
    fn name(&self) -> &'static str {
        "max-pool2d-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = float_dispatch!(s1, "max_pool2d bwd", |T| {
            self.run(T::slice(s1, l1, "max_pool2d bwd")?, T::slice(s2, l2, "max_pool2d bwd")?)
        });
        Ok((out, l1.shape().clone()))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::max_pool_grad(&self.g, (s1, l1), (s2, l2))
    }
}
