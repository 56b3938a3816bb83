//! 2-D BatchNorm with PyTorch semantics (`nn.BatchNorm2d`: eps 1e-5, momentum 0.1, affine, running statistics
//! with the unbiased variance), fused on the CPU with what follows it in a ResNet ([`Tail`]).
//!
//! Parameter names are torchvision's: `weight`, `bias`, `running_mean`, `running_var`. On the CPU and on a
//! CUDA device (f32/f64) one custom op normalises, adds the residual and applies the ReLU in one pass, and its
//! backward takes three passes (ReLU mask, per-channel sums, input gradient) with the statistics computed once
//! in the forward pass; the running statistics are updated in place by one op each. On other devices or
//! dtypes the same function is composed of stock ops.

use super::activation::{relu, relu_grad};
use super::kernels::{nchw, pair_sum, planes, Elem};
use crate::backend::{float_dispatch, Kernel};
use candle_core::{
    CpuStorage, CustomOp2, CustomOp3, InplaceOp2, Layout, ModuleT, Result, Shape, Storage, Tensor,
};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

#[cfg(feature = "cuda")]
mod cuda;

/// PyTorch's default epsilon.
pub const EPS: f64 = 1e-5;
/// PyTorch's default momentum of the running statistics.
pub const MOMENTUM: f64 = 0.1;
/// Partial sums a plane and a sum in the first pass of the CUDA kernels' statistics: 8 lanes and the remainder,
/// a thread each.
pub const PLANE_PARTS: usize = 9;

/// BatchNorm over the channels of `[B, C, H, W]` input.
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
}

impl BatchNorm2d {
    /// Creates (or loads) the four tensors under `vb`; new ones are weight 1, bias 0, mean 0, variance 1.
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(channels, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(channels, "bias", Init::Const(0.0))?,
            running_mean: vb.get_with_hints(channels, "running_mean", Init::Const(0.0))?,
            running_var: vb.get_with_hints(channels, "running_var", Init::Const(1.0))?,
        })
    }

    /// BatchNorm followed by `tail`, with batch statistics (and a running-statistics update) when `train`.
    pub fn forward_tail(&self, x: &Tensor, train: bool, tail: Tail) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        if c != self.weight.dim(0)? {
            candle_core::bail!("batch-norm: input has {c} channels, the layer {}", self.weight.dim(0)?)
        }
        let params = [x, &self.weight, &self.bias, &self.running_mean, &self.running_var];
        let kernel = match tail.residual() {
            Some(r) if r.dims() == x.dims() => Kernel::select_with_cuda(&[&params[..], &[r]].concat()),
            Some(_) => Kernel::Slow,
            None => Kernel::select_with_cuda(&params),
        };
        if kernel == Kernel::Slow {
            return self.forward_tail_slow(x, train, tail);
        }
        let x = x.contiguous()?;
        let aux = if train {
            let aux = x.apply_op3(&self.weight, &self.bias, BatchConstants)?;
            let unbiased = unbiased_factor(b * h * w);
            self.running_mean.inplace_op2(&aux, &RunningUpdate { row: 2, scale: 1.0 })?;
            self.running_var.inplace_op2(&aux, &RunningUpdate { row: 3, scale: unbiased })?;
            aux
        } else {
            let running =
                RunningConstants { mean: self.running_mean.detach(), var: self.running_var.detach() };
            self.weight.apply_op2(&self.bias, running)?
        };
        let op = BnTail { relu: !matches!(tail, Tail::Identity), batch_stats: train };
        match tail.residual() {
            Some(r) => x.apply_op3(&aux, &r.contiguous()?, op),
            None => x.apply_op2(&aux, op),
        }
    }

    /// [`BatchNorm2d::forward_tail`] composed of plain ops, on any device and dtype: its plain twin.
    pub fn forward_tail_slow(&self, x: &Tensor, train: bool, tail: Tail) -> Result<Tensor> {
        tail.apply(&self.forward_slow(x, train)?)
    }

    /// The layer composed of plain ops (any device and dtype).
    fn forward_slow(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let c = x.dim(1)?;
        let shape = (1, c, 1, 1);
        if !train {
            let scale = (self.weight.broadcast_div(&(self.running_var.detach() + EPS)?.sqrt()?))?;
            let shift = (&self.bias - (self.running_mean.detach() * &scale)?)?;
            return x.broadcast_mul(&scale.reshape(shape)?)?.broadcast_add(&shift.reshape(shape)?);
        }
        let (b, _, h, w) = x.dims4()?;
        let mean = x.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
        let stats = Tensor::stack(&[mean.flatten_all()?.detach(), var.flatten_all()?.detach()], 0)?;
        self.update_running(&stats, b * h * w)?;
        centred
            .broadcast_div(&(var + EPS)?.sqrt()?)?
            .broadcast_mul(&self.weight.reshape(shape)?)?
            .broadcast_add(&self.bias.reshape(shape)?)
    }

    /// Moves the running statistics towards the batch's (in place, so a VarMap holding them sees the change),
    /// with plain ops: [`RunningUpdate`]'s twin.
    fn update_running(&self, stats: &Tensor, count: usize) -> Result<()> {
        let (mean, var) = (stats.get(0)?, stats.get(1)?);
        let unbiased = (var * unbiased_factor(count))?;
        let rm = ((self.running_mean.detach() * (1.0 - MOMENTUM))? + (mean * MOMENTUM)?)?;
        let rv = ((self.running_var.detach() * (1.0 - MOMENTUM))? + (unbiased * MOMENTUM)?)?;
        self.running_mean.slice_set(&rm.to_dtype(self.running_mean.dtype())?, 0, 0)?;
        self.running_var.slice_set(&rv.to_dtype(self.running_var.dtype())?, 0, 0)
    }
}

impl ModuleT for BatchNorm2d {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_tail(x, train, Tail::Identity)
    }
}

/// What follows the normalisation in [`BatchNorm2d::forward_tail`].
#[derive(Clone, Copy, Debug)]
pub enum Tail<'a> {
    /// Nothing: plain BatchNorm.
    Identity,
    /// `relu(bn(x))`.
    Relu,
    /// `relu(bn(x) + residual)`, the end of a ResNet BasicBlock (`residual` has x's shape).
    AddRelu(&'a Tensor),
}

impl Tail<'_> {
    fn residual(&self) -> Option<&Tensor> {
        match self {
            Tail::AddRelu(r) => Some(r),
            _ => None,
        }
    }

    /// Applies the tail to a normalised tensor with stock ops.
    fn apply(&self, y: &Tensor) -> Result<Tensor> {
        match self {
            Tail::Identity => Ok(y.clone()),
            Tail::Relu => relu(y),
            Tail::AddRelu(r) => relu(&(y + *r)?),
        }
    }
}

/// n/(n − 1), from the biased variance of `n` values to the unbiased one (1 for one value).
fn unbiased_factor(n: usize) -> f64 {
    n as f64 / (n.max(2) - 1) as f64
}

/// Moves a running statistic `r` `[C]` in place towards row `row` of the batch's constants `[4, C]` scaled by
/// `scale`: r ← r·(1 − momentum) + (s·scale)·momentum in the tensor's dtype, each product rounded as the plain
/// ops round it (a scale of 1 changes no bit).
struct RunningUpdate {
    row: usize,
    scale: f64,
}

impl RunningUpdate {
    fn run<T: Elem>(&self, r: &mut [T], stats: &[T]) {
        let (keep, take, scale) =
            (T::from_f64(1.0 - MOMENTUM), T::from_f64(MOMENTUM), T::from_f64(self.scale));
        let c = r.len();
        for (r, &s) in r.iter_mut().zip(&stats[self.row * c..][..c]) {
            *r = *r * keep + (s * scale) * take;
        }
    }
}

impl InplaceOp2 for RunningUpdate {
    fn name(&self) -> &'static str {
        "batch-norm-running-update"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let Some((start, end)) = l1.contiguous_offsets() else {
            candle_core::bail!("batch-norm: the running statistics must be contiguous")
        };
        match s1 {
            CpuStorage::F32(r) => self.run(&mut r[start..end], f32::slice(s2, l2, "batch-norm")?),
            CpuStorage::F64(r) => self.run(&mut r[start..end], f64::slice(s2, l2, "batch-norm")?),
            _ => candle_core::bail!("batch-norm: expected f32 or f64 running statistics"),
        }
        Ok(())
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &mut candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<()> {
        cuda::running_update((s1, l1), (s2, l2), self.row, self.scale)
    }
}

/// The constants of an evaluation's normaliser: (weight, bias) → `[weight; bias; running mean; running var]` as
/// `[4, C]`, the running statistics read from the op where it runs (no gradient goes to them); rows 0 and 1
/// pass their gradients to the weight and the bias.
struct RunningConstants {
    mean: Tensor,
    var: Tensor,
}

impl CustomOp2 for RunningConstants {
    fn name(&self) -> &'static str {
        "batch-norm-running-constants"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (mean, lm) = self.mean.storage_and_layout();
        let (var, lv) = self.var.storage_and_layout();
        let (Storage::Cpu(mean), Storage::Cpu(var)) = (&*mean, &*var) else {
            candle_core::bail!("batch-norm: the running statistics are not on the weight's device")
        };
        let c = l1.shape().elem_count();
        let out = float_dispatch!(s1, "batch-norm", |T| [
            T::slice(s1, l1, "batch-norm weight")?,
            T::slice(s2, l2, "batch-norm bias")?,
            T::slice(mean, lm, "batch-norm running mean")?,
            T::slice(var, lv, "batch-norm running variance")?,
        ]
        .concat());
        Ok((out, Shape::from((4, c))))
    }

    fn bwd(
        &self,
        _w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((Some(grad.get(0)?), Some(grad.get(1)?)))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (mean, lm) = self.mean.storage_and_layout();
        let (var, lv) = self.var.storage_and_layout();
        let (Storage::Cuda(mean), Storage::Cuda(var)) = (&*mean, &*var) else {
            candle_core::bail!("batch-norm: the running statistics are not on the weight's device")
        };
        cuda::running_constants([(s1, l1), (s2, l2), (mean, lm), (var, lv)])
    }
}

/// The constants of a training step's normaliser: (x, weight, bias) → `[weight; bias; mean; biased variance]`
/// as `[4, C]`, the statistics in one pass accumulated in f64 about the channel's first value (so the variance
/// keeps its precision when the mean is large). Rows 0 and 1 pass their gradients to the weight and the bias;
/// x gets none here, as the input gradient goes through the statistics itself ([`BnInputGrad`]).
struct BatchConstants;

impl BatchConstants {
    fn run<T: Elem>(x: &[T], weight: &[T], bias: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let (b, c, hw) = dims;
        let count = (b * hw) as f64;
        let stats: Vec<(f64, f64)> = (0..c)
            .into_par_iter()
            .map(|ch| {
                let shift: f64 =
                    planes(x, ch, dims).next().and_then(|p| p.first()).map_or(0.0, |&v| v.into());
                let (mut s, mut ss) = (0.0, 0.0);
                for p in planes(x, ch, dims) {
                    s += pair_sum(p, p, |v, _| v - shift);
                    ss += pair_sum(p, p, |v, _| (v - shift) * (v - shift));
                }
                let mean = s / count;
                (shift + mean, (ss / count - mean * mean).max(0.0))
            })
            .collect();
        let (mean, var) = (stats.iter().map(|s| T::from_f64(s.0)), stats.iter().map(|s| T::from_f64(s.1)));
        weight.iter().chain(bias).copied().chain(mean).chain(var).collect()
    }
}

impl CustomOp3 for BatchConstants {
    fn name(&self) -> &'static str {
        "batch-norm-constants"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l1)?;
        let out = float_dispatch!(s1, "batch-norm", |T| Self::run(
            T::slice(s1, l1, "batch-norm")?,
            T::slice(s2, l2, "batch-norm weight")?,
            T::slice(s3, l3, "batch-norm bias")?,
            dims
        ));
        Ok((out, Shape::from((4, dims.1))))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _weight: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        Ok((None, Some(grad.get(0)?), Some(grad.get(1)?)))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::batch_constants((s1, l1), (s2, l2), (s3, l3))
    }
}

/// Per-channel constants of the normaliser, read from the `[4 or more, C]` auxiliary tensor
/// (weight, bias, mean, biased variance, …).
#[derive(Clone, Copy)]
struct Channel {
    weight: f64,
    mean: f64,
    inv: f64,
    shift: f64,
}

impl Channel {
    fn read<T: Elem>(aux: &[T], c: usize, ch: usize) -> Self {
        let (weight, bias): (f64, f64) = (aux[ch].into(), aux[c + ch].into());
        let (mean, var): (f64, f64) = (aux[2 * c + ch].into(), aux[3 * c + ch].into());
        let inv = 1.0 / (var + EPS).sqrt();
        Self { weight, mean, inv, shift: bias - mean * inv * weight }
    }
}

/// The fused forward: arguments (x, `[weight; bias; mean; var]` as `[4, C]`[, residual]) →
/// `bn(x) [+ residual]`, then a ReLU when `relu`. `batch_stats` says whether the statistics are the batch's
/// (training: the input gradient then flows through them too) or the running ones.
#[derive(Clone, Copy)]
struct BnTail {
    relu: bool,
    batch_stats: bool,
}

impl BnTail {
    fn run<T: Elem>(&self, x: &[T], aux: &[T], r: Option<&[T]>, dims: (usize, usize, usize)) -> Vec<T> {
        let (_, c, hw) = dims;
        let mut y = vec![T::ZERO; x.len()];
        y.par_chunks_mut(hw).enumerate().for_each(|(p, dst)| {
            let k = Channel::read(aux, c, p % c);
            let (scale, shift) = (T::from_f64(k.inv * k.weight), T::from_f64(k.shift));
            let src = &x[p * hw..][..hw];
            match r {
                Some(r) => {
                    for ((d, &v), &rv) in dst.iter_mut().zip(src).zip(&r[p * hw..][..hw]) {
                        *d = v * scale + shift + rv;
                    }
                }
                None => {
                    for (d, &v) in dst.iter_mut().zip(src) {
                        *d = v * scale + shift;
                    }
                }
            }
            // A second pass over the plane while it is in cache (folding it into the loops above measured slower).
            if self.relu {
                for d in dst.iter_mut() {
                    *d = if *d > T::ZERO { *d } else { T::ZERO };
                }
            }
        });
        y
    }

    /// The gradients of x, of the `[4, C]` auxiliary tensor (weight and bias rows; the statistics rows are
    /// constants) and of the residual, from the output `y` and its gradient.
    fn grads(&self, x: &Tensor, aux: &Tensor, y: &Tensor, grad: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let g = if self.relu { relu_grad(y, grad)? } else { grad.contiguous()? };
        let sums = x.apply_op3_no_bwd(&g, aux, &BnSums)?;
        let gx = x.apply_op3_no_bwd(&g, &sums, &BnInputGrad { batch_stats: self.batch_stats })?;
        Ok((gx, sums.narrow(0, 4, 4)?, g))
    }
}

impl CustomOp2 for BnTail {
    fn name(&self) -> &'static str {
        "batch-norm-tail"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l1)?;
        let out = float_dispatch!(s1, "batch-norm", |T| self.run(
            T::slice(s1, l1, "batch-norm")?,
            T::slice(s2, l2, "batch-norm")?,
            None,
            dims,
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        aux: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (gx, gaux, _) = self.grads(x, aux, res, grad)?;
        Ok((Some(gx), Some(gaux)))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::tail((s1, l1), (s2, l2), None, self.relu)
    }
}

impl CustomOp3 for BnTail {
    fn name(&self) -> &'static str {
        "batch-norm-add-relu"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l1)?;
        let out = float_dispatch!(s1, "batch-norm", |T| self.run(
            T::slice(s1, l1, "batch-norm")?,
            T::slice(s2, l2, "batch-norm")?,
            Some(T::slice(s3, l3, "batch-norm")?),
            dims,
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        aux: &Tensor,
        _r: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gaux, gr) = self.grads(x, aux, res, grad)?;
        Ok((Some(gx), Some(gaux), Some(gr)))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::tail((s1, l1), (s2, l2), Some((s3, l3)), self.relu)
    }
}

/// The gradient sums with the constants they need: (x, dy, `[4, C]` aux) → `[aux; Σ dy·x̂; Σ dy; 0; 0]` as
/// `[8, C]`, what [`BnInputGrad`] reads (rows 0–5) and, in rows 4–7, the gradient of aux (weight, bias,
/// nothing for the statistics), so that neither needs a copy.
struct BnSums;

impl BnSums {
    fn run<T: Elem>(x: &[T], dy: &[T], aux: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let c = dims.1;
        let sums: Vec<(f64, f64)> = (0..c)
            .into_par_iter()
            .map(|ch| {
                let k = Channel::read(aux, c, ch);
                let (mut s, mut sx) = (0.0, 0.0);
                for (xp, gp) in planes(x, ch, dims).zip(planes(dy, ch, dims)) {
                    s += pair_sum(gp, gp, |g, _| g);
                    sx += pair_sum(xp, gp, |xv, g| g * (xv - k.mean));
                }
                (s, sx * k.inv)
            })
            .collect();
        let (sx, s) = (sums.iter().map(|s| T::from_f64(s.1)), sums.iter().map(|s| T::from_f64(s.0)));
        aux[..4 * c].iter().copied().chain(sx).chain(s).chain(std::iter::repeat_n(T::ZERO, 2 * c)).collect()
    }
}

impl CustomOp3 for BnSums {
    fn name(&self) -> &'static str {
        "batch-norm-sums"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l1)?;
        let out = float_dispatch!(s1, "batch-norm", |T| Self::run(
            T::slice(s1, l1, "batch-norm bwd")?,
            T::slice(s2, l2, "batch-norm bwd")?,
            T::slice(s3, l3, "batch-norm bwd")?,
            dims,
        ));
        Ok((out, Shape::from((8, dims.1))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::sums((s1, l1), (s2, l2), (s3, l3))
    }
}

/// The input gradient: arguments (x, dy, `[weight; bias; mean; var; Σdy·x̂; Σdy; …]` as `[6 or more, C]`) →
/// dx = w·inv/N · (N·dy − Σdy − x̂·Σdy·x̂) with batch statistics, w·inv·dy with running ones.
struct BnInputGrad {
    batch_stats: bool,
}

impl BnInputGrad {
    fn run<T: Elem>(&self, x: &[T], dy: &[T], aux: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let (b, c, hw) = dims;
        let count = (b * hw) as f64;
        let mut dx = vec![T::ZERO; x.len()];
        dx.par_chunks_mut(hw).enumerate().for_each(|(p, dst)| {
            let ch = p % c;
            let k = Channel::read(aux, c, ch);
            let scale = k.weight * k.inv;
            let src = dy[p * hw..][..hw].iter().zip(&x[p * hw..][..hw]);
            if self.batch_stats {
                let (sx, s): (f64, f64) = (aux[4 * c + ch].into(), aux[5 * c + ch].into());
                for (d, (&g, &xv)) in dst.iter_mut().zip(src) {
                    let xhat = (xv.into() - k.mean) * k.inv;
                    *d = T::from_f64(scale * (g.into() - s / count - xhat * sx / count));
                }
            } else {
                let scale = T::from_f64(scale);
                for (d, (&g, _)) in dst.iter_mut().zip(src) {
                    *d = g * scale;
                }
            }
        });
        dx
    }
}

impl CustomOp3 for BnInputGrad {
    fn name(&self) -> &'static str {
        "batch-norm-input-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = nchw(l1)?;
        let out = float_dispatch!(s1, "batch-norm", |T| self.run(
            T::slice(s1, l1, "batch-norm bwd")?,
            T::slice(s2, l2, "batch-norm bwd")?,
            T::slice(s3, l3, "batch-norm bwd")?,
            dims,
        ));
        Ok((out, l1.shape().clone()))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::input_grad((s1, l1), (s2, l2), (s3, l3), self.batch_stats)
    }
}
