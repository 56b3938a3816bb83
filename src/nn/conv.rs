//! 2-D convolution as im2col + GEMM in a candle CustomOp, forward and backward (CPU, f32/f64).
//!
//! On other devices or dtypes [`conv2d`] falls back to candle's own `conv2d`.

use super::kernels::{col2im, im2col, matmul, ConvGeometry, Elem, MatRef};
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// When set, [`conv2d`] always calls candle's own `conv2d` (for baselines and debugging).
static FORCE_STOCK: AtomicBool = AtomicBool::new(false);

/// Makes every [`conv2d`] in the process use candle's stock convolution (`true`) or the im2col op (`false`,
/// the default). Meant for benchmarks that compare the two.
pub fn use_stock_conv(enabled: bool) {
    FORCE_STOCK.store(enabled, Ordering::Relaxed);
}

/// Stride and zero padding of a convolution (the same on both axes; dilation 1, one group).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dConfig {
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl Default for Conv2dConfig {
    fn default() -> Self {
        Self { stride: 1, padding: 0 }
    }
}

/// Convolution `x [B,C,H,W] ⋆ w [O,C,kh,kw] → [B,O,Ho,Wo]` without bias.
///
/// On the CPU in f32/f64 it runs the im2col + GEMM custom op (forward and both gradients); elsewhere it
/// calls candle's `conv2d`.
pub fn conv2d(x: &Tensor, w: &Tensor, cfg: Conv2dConfig) -> Result<Tensor> {
    let fast = !FORCE_STOCK.load(Ordering::Relaxed)
        && x.device().is_cpu()
        && matches!(x.dtype(), DType::F32 | DType::F64)
        && x.dtype() == w.dtype();
    if !fast {
        return x.conv2d(w, cfg.padding, cfg.stride, 1, 1);
    }
    x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp { cfg })
}

/// The geometry of `x ⋆ w`, checking ranks and channel counts.
fn geometry(x: &Shape, w: &Shape, cfg: Conv2dConfig) -> Result<ConvGeometry> {
    let (b, c, h, wd) = x.dims4()?;
    let (_, wc, kh, kw) = w.dims4()?;
    if wc != c {
        candle_core::bail!("conv2d: input has {c} channels, kernel expects {wc}")
    }
    ConvGeometry::new([b, c, h, wd], kh, kw, cfg.stride, cfg.padding)
}

/// The forward op: arguments (input, weight).
struct ConvOp {
    cfg: Conv2dConfig,
}

impl ConvOp {
    fn run<T: Elem>(&self, x: &[T], w: &[T], g: &ConvGeometry, o: usize) -> Vec<T> {
        let (k, n, l) = (g.k(), g.n(), g.l());
        let cols = im2col(x, g);
        let mut y = vec![T::ZERO; o * n];
        matmul(o, n, k, &mut y, MatRef { data: w, rs: k, cs: 1 }, MatRef { data: &cols, rs: n, cs: 1 });
        if g.b == 1 {
            return y;
        }
        // [O, B·L] → [B, O, L]
        let mut out = vec![T::ZERO; o * n];
        out.par_chunks_mut(l).enumerate().for_each(|(bo, dst)| {
            let (b, oc) = (bo / o, bo % o);
            dst.copy_from_slice(&y[oc * n + b * l..][..l]);
        });
        out
    }
}

impl CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        "im2col-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = geometry(l1.shape(), l2.shape(), self.cfg)?;
        let o = l2.dims()[0];
        let shape = Shape::from((g.b, o, g.ho, g.wo));
        let out = match s1.dtype() {
            DType::F32 => {
                f32::storage(self.run(f32::slice(s1, l1, "conv2d")?, f32::slice(s2, l2, "conv2d")?, &g, o))
            }
            DType::F64 => {
                f64::storage(self.run(f64::slice(s1, l1, "conv2d")?, f64::slice(s2, l2, "conv2d")?, &g, o))
            }
            dt => candle_core::bail!("conv2d: unsupported dtype {dt:?}"),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        // [B, O, Ho, Wo] → [O, B, Ho, Wo] = the row-major [O, B·L] matrix both gradients multiply with.
        let gy = grad.transpose(0, 1)?.contiguous()?;
        let g = geometry(x.shape(), w.shape(), self.cfg)?;
        let gx = if x.track_op() { Some(gy.apply_op2_no_bwd(w, &ConvInputGrad { g })?) } else { None };
        let gw = if w.track_op() { Some(x.apply_op2_no_bwd(&gy, &ConvWeightGrad { g })?) } else { None };
        Ok((gx, gw))
    }
}

/// The input gradient: arguments (output gradient as `[O, B, Ho, Wo]`, weight) → `[B, C, H, W]`.
struct ConvInputGrad {
    g: ConvGeometry,
}

impl ConvInputGrad {
    fn run<T: Elem>(&self, gy: &[T], w: &[T], o: usize) -> Vec<T> {
        let (k, n) = (self.g.k(), self.g.n());
        let mut cols = vec![T::ZERO; k * n];
        matmul(k, n, o, &mut cols, MatRef { data: w, rs: 1, cs: k }, MatRef { data: gy, rs: n, cs: 1 });
        col2im(&cols, &self.g)
    }
}

impl CustomOp2 for ConvInputGrad {
    fn name(&self) -> &'static str {
        "im2col-conv2d-input-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.g;
        let o = l2.dims()[0];
        let shape = Shape::from((g.b, g.c, g.h, g.w));
        let out = match s1.dtype() {
            DType::F32 => f32::storage(self.run(
                f32::slice(s1, l1, "conv2d bwd")?,
                f32::slice(s2, l2, "conv2d bwd")?,
                o,
            )),
            DType::F64 => f64::storage(self.run(
                f64::slice(s1, l1, "conv2d bwd")?,
                f64::slice(s2, l2, "conv2d bwd")?,
                o,
            )),
            dt => candle_core::bail!("conv2d: unsupported dtype {dt:?}"),
        };
        Ok((out, shape))
    }
}

/// The weight gradient: arguments (input, output gradient as `[O, B, Ho, Wo]`) → `[O, C, kh, kw]`.
struct ConvWeightGrad {
    g: ConvGeometry,
}

impl ConvWeightGrad {
    fn run<T: Elem>(&self, x: &[T], gy: &[T], o: usize) -> Vec<T> {
        let (k, n) = (self.g.k(), self.g.n());
        let cols = im2col(x, &self.g);
        let mut gw = vec![T::ZERO; o * k];
        matmul(o, k, n, &mut gw, MatRef { data: gy, rs: n, cs: 1 }, MatRef { data: &cols, rs: 1, cs: n });
        gw
    }
}

impl CustomOp2 for ConvWeightGrad {
    fn name(&self) -> &'static str {
        "im2col-conv2d-weight-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.g;
        let o = l2.dims()[0];
        let shape = Shape::from((o, g.c, g.kh, g.kw));
        let out = match s1.dtype() {
            DType::F32 => f32::storage(self.run(
                f32::slice(s1, l1, "conv2d bwd")?,
                f32::slice(s2, l2, "conv2d bwd")?,
                o,
            )),
            DType::F64 => f64::storage(self.run(
                f64::slice(s1, l1, "conv2d bwd")?,
                f64::slice(s2, l2, "conv2d bwd")?,
                o,
            )),
            dt => candle_core::bail!("conv2d: unsupported dtype {dt:?}"),
        };
        Ok((out, shape))
    }
}

/// A 2-D convolution layer with torchvision's parameter names `weight` `[O, C, k, k]` and optional `bias` `[O]`.
#[derive(Clone, Debug)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: Conv2dConfig,
}

impl Conv2d {
    /// A layer from existing tensors.
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, cfg: Conv2dConfig) -> Self {
        Self { weight, bias, cfg }
    }

    /// Creates (or loads) `weight` and, if `bias`, `bias` under `vb`. New weights use torchvision's ResNet init
    /// (Kaiming normal, fan-out, ReLU gain); a new bias is uniform in ±1/√fan_in, as in PyTorch.
    pub fn new(
        vb: VarBuilder,
        in_c: usize,
        out_c: usize,
        kernel: usize,
        cfg: Conv2dConfig,
        bias: bool,
    ) -> Result<Self> {
        let init = Init::Kaiming {
            dist: candle_nn::init::NormalOrUniform::Normal,
            fan: candle_nn::init::FanInOut::FanOut,
            non_linearity: candle_nn::init::NonLinearity::ReLU,
        };
        let weight = vb.get_with_hints((out_c, in_c, kernel, kernel), "weight", init)?;
        let bias = if bias {
            let bound = 1.0 / ((in_c * kernel * kernel) as f64).sqrt();
            Some(vb.get_with_hints(out_c, "bias", Init::Uniform { lo: -bound, up: bound })?)
        } else {
            None
        };
        Ok(Self { weight, bias, cfg })
    }

    /// The kernel `[O, C, k, k]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `[O]`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Stride and padding.
    pub fn config(&self) -> Conv2dConfig {
        self.cfg
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = conv2d(x, &self.weight, self.cfg)?;
        match &self.bias {
            Some(b) => y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?),
            None => Ok(y),
        }
    }
}
