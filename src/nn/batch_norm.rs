//! 2-D BatchNorm with PyTorch semantics (`nn.BatchNorm2d`: eps 1e-5, momentum 0.1, affine, running statistics
//! with the unbiased variance), fused into CPU custom ops for the training pass.
//!
//! Parameter names are torchvision's: `weight`, `bias`, `running_mean`, `running_var`. On other devices or
//! dtypes the training pass is composed of stock ops.

use super::kernels::Elem;
use crate::custom_op::float_dispatch;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, ModuleT, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

/// PyTorch's default epsilon.
pub const EPS: f64 = 1e-5;
/// PyTorch's default momentum of the running statistics.
pub const MOMENTUM: f64 = 0.1;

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

    /// Moves the running statistics towards the batch's (in place, so a VarMap holding them sees the change).
    fn update_running(&self, stats: &Tensor, count: usize) -> Result<()> {
        let (mean, var) = (stats.get(0)?, stats.get(1)?);
        let unbiased = (var * (count as f64 / (count.max(2) - 1) as f64))?;
        let rm = ((self.running_mean.detach() * (1.0 - MOMENTUM))? + (mean * MOMENTUM)?)?;
        let rv = ((self.running_var.detach() * (1.0 - MOMENTUM))? + (unbiased * MOMENTUM)?)?;
        self.running_mean.slice_set(&rm.to_dtype(self.running_mean.dtype())?, 0, 0)?;
        self.running_var.slice_set(&rv.to_dtype(self.running_var.dtype())?, 0, 0)
    }
}

impl ModuleT for BatchNorm2d {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        if c != self.weight.dim(0)? {
            candle_core::bail!("batch-norm: input has {c} channels, the layer {}", self.weight.dim(0)?)
        }
        let shape = (1, c, 1, 1);
        if !train {
            let scale = (self.weight.broadcast_div(&(self.running_var.detach() + EPS)?.sqrt()?))?;
            let shift = (&self.bias - (self.running_mean.detach() * &scale)?)?;
            return x.broadcast_mul(&scale.reshape(shape)?)?.broadcast_add(&shift.reshape(shape)?);
        }
        let fused = x.device().is_cpu()
            && matches!(x.dtype(), DType::F32 | DType::F64)
            && x.dtype() == self.weight.dtype()
            && x.dtype() == self.bias.dtype();
        let x = x.contiguous()?;
        if fused {
            let stats = x.apply_op2_no_bwd(&self.weight, &ChannelReduce { kind: Reduce::Stats })?;
            self.update_running(&stats, b * h * w)?;
            return x.apply_op3(&self.weight.contiguous()?, &self.bias.contiguous()?, BnTrain);
        }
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
}

/// Independent accumulators of the f64 reductions (so they vectorise instead of waiting on one sum).
const LANES: usize = 8;

/// Σ f(a, b) over pairs of two equally long slices, accumulated in f64 over [`LANES`] partial sums.
fn pair_sum<T: Elem>(a: &[T], b: &[T], f: impl Fn(f64, f64) -> f64) -> f64 {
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

/// Per-channel (mean, biased variance, 1/sqrt(var + eps)) of a contiguous NCHW buffer, accumulated in f64.
fn channel_stats<T: Elem>(x: &[T], b: usize, c: usize, hw: usize) -> Vec<(f64, f64, f64)> {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let planes = || (0..b).map(move |n| &x[(n * c + ch) * hw..][..hw]);
            let count = (b * hw) as f64;
            let mean = planes().map(|p| pair_sum(p, p, |v, _| v)).sum::<f64>() / count;
            let var = planes()
                .map(|p| {
                    pair_sum(p, p, |v, _| {
                        let d = v - mean;
                        d * d
                    })
                })
                .sum::<f64>()
                / count;
            (mean, var, 1.0 / (var + EPS).sqrt())
        })
        .collect()
}

/// What [`ChannelReduce`] computes per channel.
#[derive(Clone, Copy)]
enum Reduce {
    /// (mean, biased variance) of the input.
    Stats,
    /// (Σ dy, Σ dy·x̂) — the bias and weight gradients.
    Grads,
}

/// Per-channel reductions → `[2, C]`: arguments (x, weight) for `Stats`, (x, dy) for `Grads`.
struct ChannelReduce {
    kind: Reduce,
}

impl ChannelReduce {
    fn run<T: Elem + FromF64>(&self, x: &[T], other: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let (b, c, hw) = dims;
        let stats = channel_stats(x, b, c, hw);
        let mut out = vec![T::ZERO; 2 * c];
        match self.kind {
            Reduce::Stats => {
                for (ch, &(mean, var, _)) in stats.iter().enumerate() {
                    out[ch] = T::from_f64(mean);
                    out[c + ch] = T::from_f64(var);
                }
            }
            Reduce::Grads => {
                let sums: Vec<(f64, f64)> = (0..c)
                    .into_par_iter()
                    .map(|ch| {
                        let (mean, _, inv) = stats[ch];
                        let (mut s, mut sx) = (0.0, 0.0);
                        for n in 0..b {
                            let off = (n * c + ch) * hw;
                            let (xp, gp) = (&x[off..off + hw], &other[off..off + hw]);
                            s += pair_sum(gp, gp, |g, _| g);
                            sx += pair_sum(xp, gp, |xv, g| g * (xv - mean));
                        }
                        (s, sx * inv)
                    })
                    .collect();
                for (ch, (s, sx)) in sums.into_iter().enumerate() {
                    out[ch] = T::from_f64(s);
                    out[c + ch] = T::from_f64(sx);
                }
            }
        }
        out
    }
}

/// Conversion from f64 (the accumulation type).
trait FromF64 {
    fn from_f64(v: f64) -> Self;
}
impl FromF64 for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl FromF64 for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
}

fn nchw(l: &Layout) -> Result<(usize, usize, usize)> {
    let (b, c, h, w) = l.shape().dims4()?;
    Ok((b, c, h * w))
}

impl CustomOp2 for ChannelReduce {
    fn name(&self) -> &'static str {
        "batch-norm-reduce"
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
            dims,
        ));
        Ok((out, Shape::from((2, dims.1))))
    }
}

/// The fused training forward: arguments (x, weight, bias) → normalised, scaled and shifted x.
struct BnTrain;

impl BnTrain {
    fn run<T: Elem + FromF64>(x: &[T], w: &[T], bias: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let (b, c, hw) = dims;
        let stats = channel_stats(x, b, c, hw);
        let mut y = vec![T::ZERO; x.len()];
        y.par_chunks_mut(hw).enumerate().for_each(|(p, dst)| {
            let ch = p % c;
            let (mean, _, inv) = stats[ch];
            let scale = inv * w[ch].into();
            let shift = bias[ch].into() - mean * scale;
            let (scale, shift) = (T::from_f64(scale), T::from_f64(shift));
            for (d, &v) in dst.iter_mut().zip(&x[p * hw..][..hw]) {
                *d = v * scale + shift;
            }
        });
        y
    }
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train"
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
            T::slice(s2, l2, "batch-norm")?,
            T::slice(s3, l3, "batch-norm")?,
            dims,
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let sums = x.apply_op2_no_bwd(&grad, &ChannelReduce { kind: Reduce::Grads })?;
        let gx = if x.track_op() {
            Some(x.apply_op3_no_bwd(&grad, &Tensor::cat(&[&w.unsqueeze(0)?, &sums], 0)?, &BnInputGrad)?)
        } else {
            None
        };
        Ok((gx, Some(sums.get(1)?), Some(sums.get(0)?)))
    }
}

/// The input gradient: arguments (x, dy, [weight; Σdy; Σdy·x̂] as `[3, C]`) →
/// dx = w·inv/N · (N·dy − Σdy − x̂·Σdy·x̂).
struct BnInputGrad;

impl BnInputGrad {
    fn run<T: Elem + FromF64>(x: &[T], dy: &[T], aux: &[T], dims: (usize, usize, usize)) -> Vec<T> {
        let (b, c, hw) = dims;
        let stats = channel_stats(x, b, c, hw);
        let count = (b * hw) as f64;
        let mut dx = vec![T::ZERO; x.len()];
        dx.par_chunks_mut(hw).enumerate().for_each(|(p, dst)| {
            let ch = p % c;
            let (mean, _, inv) = stats[ch];
            let (w, s, sx): (f64, f64, f64) = (aux[ch].into(), aux[c + ch].into(), aux[2 * c + ch].into());
            let k = w * inv;
            for ((d, &xv), &g) in dst.iter_mut().zip(&x[p * hw..][..hw]).zip(&dy[p * hw..][..hw]) {
                let xhat = (xv.into() - mean) * inv;
                *d = T::from_f64(k * (g.into() - s / count - xhat * sx / count));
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
        let out = float_dispatch!(s1, "batch-norm", |T| Self::run(
            T::slice(s1, l1, "batch-norm bwd")?,
            T::slice(s2, l2, "batch-norm bwd")?,
            T::slice(s3, l3, "batch-norm bwd")?,
            dims,
        ));
        Ok((out, l1.shape().clone()))
    }
}
