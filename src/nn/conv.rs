//! 2-D convolution as im2col + GEMM in a candle CustomOp, forward and backward (f32/f64): on the CPU with
//! its own GEMM, on a CUDA device with cuBLAS around dprost's im2col/col2im kernels (`gemm_plan` is that plan).
//!
//! On other devices or dtypes [`conv2d`] falls back to [`conv2d_slow`], candle's own `conv2d`.

use super::conv_forward_grads::conv2d_forward_grads;
use super::kernels::{
    col2im_into, im2col_into, matmul_into, nchw, pair_sum, planes, to_batch_major, to_channel_major,
    ConvGeometry, Elem, MatMut, MatRef,
};
use crate::backend::{float_dispatch, Kernel};
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

#[cfg(feature = "cuda")]
mod cuda;
pub mod gemm_plan;

/// Which convolution a [`Conv2d`] layer runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ConvImpl {
    /// [`conv2d`]: the im2col + GEMM op where the device has it (the CPU, a CUDA device).
    #[default]
    Fused,
    /// [`conv2d_slow`]: candle's own convolution (for baselines and comparisons).
    Slow,
    /// [`conv2d_forward_grads`]: candle's convolution with both gradients as forward convolutions, for
    /// measuring against candle's own backward on a GPU.
    ForwardGrads,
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
/// On the CPU and on a CUDA device in f32/f64 it runs the im2col + GEMM custom op (forward and both
/// gradients); elsewhere [`conv2d_slow`].
pub fn conv2d(x: &Tensor, w: &Tensor, cfg: Conv2dConfig) -> Result<Tensor> {
    match Kernel::select_with_cuda(&[x, w]) {
        Kernel::Fused => x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp { cfg }),
        Kernel::Slow => conv2d_slow(x, w, cfg),
    }
}

/// [`conv2d`] by candle's own convolution, on any device.
pub fn conv2d_slow(x: &Tensor, w: &Tensor, cfg: Conv2dConfig) -> Result<Tensor> {
    x.conv2d(w, cfg.padding, cfg.stride, 1, 1)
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
    /// The geometry, the output channels and the output shape `[B, O, Ho, Wo]` of input and weight layouts.
    fn plan(&self, x: &Layout, w: &Layout) -> Result<(ConvGeometry, usize, Shape)> {
        let g = geometry(x.shape(), w.shape(), self.cfg)?;
        let o = w.dims()[0];
        Ok((g, o, Shape::from((g.b, o, g.ho, g.wo))))
    }

    /// Runs chunk by chunk ([`ConvGeometry::chunk`] images at a time), so the column matrix stays small; a
    /// one-image chunk's GEMM writes straight into the `[B, O, L]` output.
    fn run<T: Elem>(&self, x: &[T], w: &[T], g: &ConvGeometry, o: usize) -> Vec<T> {
        let (k, l, cb) = (g.k(), g.l(), g.chunk());
        if g.b * o * l == 0 || g.c * g.h * g.w == 0 {
            return vec![T::ZERO; g.b * o * l];
        }
        let mut out = vec![T::ZERO; g.b * o * l];
        let x_chunk = cb * g.c * g.h * g.w;
        with_chunk_scratch(g, o, |cols, tmp| {
            for (xc, yc) in x.chunks(x_chunk).zip(out.chunks_mut(cb * o * l)) {
                let cg = g.with_batch(yc.len() / (o * l));
                let n = cg.n();
                im2col_into(xc, &cg, cols);
                let (lhs, rhs) = (MatRef { data: w, rs: k, cs: 1 }, MatRef { data: &*cols, rs: n, cs: 1 });
                if cg.b == 1 {
                    matmul_into(o, n, k, MatMut { data: yc, rs: n, cs: 1 }, false, lhs, rhs);
                } else {
                    matmul_into(o, n, k, MatMut { data: &mut *tmp, rs: n, cs: 1 }, false, lhs, rhs);
                    to_batch_major(tmp, cg.b, o, l, yc);
                }
            }
        });
        out
    }
}

/// Runs `f` on one chunk's scratch buffers (reused per thread): the column matrix `[k, cb·L]` and, when a
/// chunk holds several images, room for a channel-major copy of its `[cb, O, L]` output or output gradient.
fn with_chunk_scratch<T: Elem>(g: &ConvGeometry, o: usize, f: impl FnOnce(&mut [T], &mut [T])) {
    let (cols, cb) = (g.k() * g.chunk() * g.l(), g.chunk());
    let reorder = if cb > 1 { o * cb * g.l() } else { 0 };
    T::with_scratch(cols + reorder, |scratch| {
        let (c, r) = scratch.split_at_mut(cols);
        f(c, r)
    });
}

/// The chunk of the output gradient `[cb, O, L]` as the `[O, cb·L]` matrix the gradients multiply with:
/// the slice itself for one image, else a copy into `buf`.
fn channel_major<'a, T: Elem>(gy: &'a [T], cg: &ConvGeometry, o: usize, buf: &'a mut [T]) -> &'a [T] {
    if cg.b == 1 {
        return gy;
    }
    to_channel_major(gy, cg.b, o, cg.l(), buf);
    buf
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
        let (g, o, shape) = self.plan(l1, l2)?;
        let out = float_dispatch!(s1, "conv2d", |T| self.run(
            T::slice(s1, l1, "conv2d")?,
            T::slice(s2, l2, "conv2d")?,
            &g,
            o
        ));
        Ok((out, shape))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (g, o, shape) = self.plan(l1, l2)?;
        Ok((cuda::forward(&g, o, (s1, l1), (s2, l2))?, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let gy = grad.contiguous()?;
        let g = geometry(x.shape(), w.shape(), self.cfg)?;
        let gx = if x.track_op() { Some(gy.apply_op2_no_bwd(w, &ConvInputGrad { g })?) } else { None };
        let gw = if w.track_op() { Some(x.apply_op2_no_bwd(&gy, &ConvWeightGrad { g })?) } else { None };
        Ok((gx, gw))
    }
}

/// The input gradient: arguments (output gradient `[B, O, Ho, Wo]`, weight) → `[B, C, H, W]`.
struct ConvInputGrad {
    g: ConvGeometry,
}

impl ConvInputGrad {
    /// The output channels (of the weight layout) and the input gradient's shape `[B, C, H, W]`.
    fn plan(&self, w: &Layout) -> (usize, Shape) {
        let g = &self.g;
        (w.dims()[0], Shape::from((g.b, g.c, g.h, g.w)))
    }

    fn run<T: Elem>(&self, gy: &[T], w: &[T], o: usize) -> Vec<T> {
        let g = &self.g;
        let (k, l, cb) = (g.k(), g.l(), g.chunk());
        if g.b * o * l == 0 || g.c * g.h * g.w == 0 {
            return vec![T::ZERO; g.b * g.c * g.h * g.w];
        }
        let mut dx = vec![T::ZERO; g.b * g.c * g.h * g.w];
        with_chunk_scratch(g, o, |cols, buf| {
            for (gc, xc) in gy.chunks(cb * o * l).zip(dx.chunks_mut(cb * g.c * g.h * g.w)) {
                let cg = g.with_batch(gc.len() / (o * l));
                let n = cg.n();
                let gm = channel_major(gc, &cg, o, buf);
                let (lhs, rhs) = (MatRef { data: w, rs: 1, cs: k }, MatRef { data: gm, rs: n, cs: 1 });
                matmul_into(k, n, o, MatMut { data: &mut *cols, rs: n, cs: 1 }, false, lhs, rhs);
                col2im_into(cols, &cg, xc);
            }
        });
        dx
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
        let (o, shape) = self.plan(l2);
        let out = float_dispatch!(s1, "conv2d", |T| self.run(
            T::slice(s1, l1, "conv2d bwd")?,
            T::slice(s2, l2, "conv2d bwd")?,
            o,
        ));
        Ok((out, shape))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (o, shape) = self.plan(l2);
        Ok((cuda::input_grad(&self.g, o, (s1, l1), (s2, l2))?, shape))
    }
}

/// The weight gradient: arguments (input, output gradient `[B, O, Ho, Wo]`) → `[O, C, kh, kw]`.
struct ConvWeightGrad {
    g: ConvGeometry,
}

/// The most output channels for which [`ConvWeightGrad`] sums the weight gradient column-major (`[k, O]` in
/// memory, then transposed). gemm multiplies a row-major product transposed, packing its left operand, here
/// the column matrix (c·kh·kw rows); column-major, it packs the output gradient (O rows) instead and leaves the
/// column matrix as it is while the product has at most this many rows (gemm's right-operand packing
/// threshold, 2 tiles of 64 rows with its AVX-512 kernels). The sums are the same either way; on 2 cores this
/// made the backward of ResNet34's layer-1 and layer-2 convolutions 20–40 % faster.
const GEMM_UNPACKED_ROWS: usize = 128;

impl ConvWeightGrad {
    /// The output channels (of the output gradient's layout) and the weight gradient's shape `[O, C, kh, kw]`.
    fn plan(&self, gy: &Layout) -> (usize, Shape) {
        let (g, o) = (&self.g, gy.dims()[1]);
        (o, Shape::from((o, g.c, g.kh, g.kw)))
    }

    fn run<T: Elem>(&self, x: &[T], gy: &[T], o: usize) -> Vec<T> {
        let g = &self.g;
        let (k, l, cb) = (g.k(), g.l(), g.chunk());
        if g.b * o * l == 0 || g.c * g.h * g.w == 0 {
            return vec![T::ZERO; o * k];
        }
        // Column-major only where the column matrix is the larger operand (k > O; not a 1×1 kernel's).
        let column_major = o < k && o <= GEMM_UNPACKED_ROWS;
        let (rs, cs) = if column_major { (1, o) } else { (k, 1) };
        let mut gw = vec![T::ZERO; o * k];
        with_chunk_scratch(g, o, |cols, buf| {
            let chunks = x.chunks(cb * g.c * g.h * g.w).zip(gy.chunks(cb * o * l));
            for (i, (xc, gc)) in chunks.enumerate() {
                let cg = g.with_batch(gc.len() / (o * l));
                let n = cg.n();
                im2col_into(xc, &cg, cols);
                let gm = channel_major(gc, &cg, o, buf);
                let (lhs, rhs) = (MatRef { data: gm, rs: n, cs: 1 }, MatRef { data: &*cols, rs: 1, cs: n });
                matmul_into(o, k, n, MatMut { data: &mut gw, rs, cs }, i > 0, lhs, rhs);
            }
        });
        if column_major {
            let gw_t = gw;
            gw = vec![T::ZERO; o * k];
            gw.par_chunks_mut(k).enumerate().for_each(|(oc, row)| {
                for (r, v) in row.iter_mut().enumerate() {
                    *v = gw_t[r * o + oc];
                }
            });
        }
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
        let (o, shape) = self.plan(l2);
        let out = float_dispatch!(s1, "conv2d", |T| self.run(
            T::slice(s1, l1, "conv2d bwd")?,
            T::slice(s2, l2, "conv2d bwd")?,
            o,
        ));
        Ok((out, shape))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (o, shape) = self.plan(l2);
        Ok((cuda::weight_grad(&self.g, o, (s1, l1), (s2, l2))?, shape))
    }
}

/// A 2-D convolution layer with torchvision's parameter names `weight` `[O, C, k, k]` and optional `bias` `[O]`.
#[derive(Clone, Debug)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: Conv2dConfig,
    imp: ConvImpl,
}

impl Conv2d {
    /// A layer from existing tensors.
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, cfg: Conv2dConfig) -> Self {
        Self { weight, bias, cfg, imp: ConvImpl::Fused }
    }

    /// The layer running convolution `imp`.
    pub fn with_impl(self, imp: ConvImpl) -> Self {
        Self { imp, ..self }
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
        Ok(Self { weight, bias, cfg, imp: ConvImpl::Fused })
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
        let y = match self.imp {
            ConvImpl::Fused => conv2d(x, &self.weight, self.cfg)?,
            ConvImpl::Slow => conv2d_slow(x, &self.weight, self.cfg)?,
            ConvImpl::ForwardGrads => conv2d_forward_grads(x, &self.weight, self.cfg)?,
        };
        match &self.bias {
            Some(b) => add_channel_bias(&y, b),
            None => Ok(y),
        }
    }
}

/// `y [B, C, H, W] + b [C]` per channel. On the CPU (f32/f64) a custom op whose bias gradient is one pass of
/// per-channel sums (candle's broadcast-add backward, a strided reduction, took about 2.5 % of a ResNet34 step
/// in a profile).
fn add_channel_bias(y: &Tensor, b: &Tensor) -> Result<Tensor> {
    match Kernel::select(&[y, b]) {
        Kernel::Fused => y.contiguous()?.apply_op2(&b.contiguous()?, ChannelBias),
        Kernel::Slow => y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?),
    }
}

/// Arguments (y `[B, C, H, W]`, bias `[C]`) → y + bias per channel.
struct ChannelBias;

impl ChannelBias {
    fn run<T: Elem>(y: &[T], b: &[T], hw: usize) -> Vec<T> {
        let mut out = vec![T::ZERO; y.len()];
        out.par_chunks_mut(hw.max(1)).zip(y.par_chunks(hw.max(1))).enumerate().for_each(|(p, (o, y))| {
            let bias = b[p % b.len()];
            for (o, &v) in o.iter_mut().zip(y) {
                *o = v + bias;
            }
        });
        out
    }
}

impl CustomOp2 for ChannelBias {
    fn name(&self) -> &'static str {
        "channel-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, c, h, w) = l1.shape().dims4()?;
        if l2.shape().elem_count() != c {
            candle_core::bail!("conv bias: {} values for {c} channels", l2.shape().elem_count())
        }
        let out = float_dispatch!(s1, "conv2d bias", |T| Self::run(
            T::slice(s1, l1, "conv2d bias")?,
            T::slice(s2, l2, "conv2d bias")?,
            h * w
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        _y: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let gb = if b.track_op() { Some(grad.contiguous()?.apply_op1_no_bwd(&ChannelSum)?) } else { None };
        Ok((Some(grad.clone()), gb))
    }
}

/// Per-channel sums of `[B, C, H, W]` → `[C]`, accumulated in f64.
struct ChannelSum;

impl ChannelSum {
    fn run<T: Elem>(g: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        (0..dims.1)
            .into_par_iter()
            .map(|ch| T::from_f64(planes(g, ch, dims).map(|p| pair_sum(p, p, |v, _| v)).sum()))
            .collect()
    }
}

impl CustomOp1 for ChannelSum {
    fn name(&self) -> &'static str {
        "channel-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l)?;
        let out = float_dispatch!(s, "conv2d bias", |T| Self::run(T::slice(s, l, "conv2d bias bwd")?, dims));
        Ok((out, Shape::from(dims.1)))
    }
}
