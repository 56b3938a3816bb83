//! 2-D convolution whose gradients are forward convolutions. The value is candle's `conv2d`. The input
//! gradient convolves the zero-dilated output gradient with the flipped, transposed kernel, instead of
//! candle's `conv_transpose2d`, which is a direct kernel without tiling on CUDA. The weight gradient is
//! candle's own formula. Every step is a stock op, so a GPU runs it as im2col + GEMM
//! (`ConvImpl::ForwardGrads`, measured against candle's backward by the `train_step` benchmark).

use super::conv::Conv2dConfig;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

/// `x [B,C,H,W] ⋆ w [O,C,kh,kw] → [B,O,Ho,Wo]` without bias, differentiable in `x` and `w` through forward
/// convolutions only.
pub fn conv2d_forward_grads(x: &Tensor, w: &Tensor, cfg: Conv2dConfig) -> Result<Tensor> {
    let y = x.detach().conv2d(&w.detach(), cfg.padding, cfg.stride, 1, 1)?;
    x.apply_op3(w, &y, ForwardGrads { cfg })
}

/// Passes the value `y` through and gives (x, w) their gradients.
struct ForwardGrads {
    cfg: Conv2dConfig,
}

/// The whole of a fresh contiguous `storage`, or an error.
fn whole<S: BackendStorage>(storage: &S, layout: &Layout) -> Result<(S, Shape)> {
    if !layout.is_contiguous() || layout.start_offset() != 0 {
        candle_core::bail!("conv2d_forward_grads: the value must be a fresh contiguous tensor")
    }
    Ok((storage.try_clone(layout)?, layout.shape().clone()))
}

impl CustomOp3 for ForwardGrads {
    fn name(&self) -> &'static str {
        "conv2d-forward-grads"
    }

    fn cpu_fwd(
        &self,
        _: &CpuStorage,
        _: &Layout,
        _: &CpuStorage,
        _: &Layout,
        y: &CpuStorage,
        l: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        whole(y, l)
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        _: &candle_core::CudaStorage,
        _: &Layout,
        _: &candle_core::CudaStorage,
        _: &Layout,
        y: &candle_core::CudaStorage,
        l: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        whole(y, l)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (_, _, h, wd) = x.dims4()?;
        Ok((Some(input_grad(grad, w, self.cfg, (h, wd))?), Some(weight_grad(x, grad, w, self.cfg)?), None))
    }
}

/// ∂L/∂x `[B,C,H,W]` of the output gradient `g [B,O,Ho,Wo]`: the dilated gradient, padded by k − 1 − p on
/// the near side and what makes the output H × W on the far side, convolved with the kernel flipped in both
/// axes and transposed to `[C,O,kh,kw]`.
fn input_grad(g: &Tensor, w: &Tensor, cfg: Conv2dConfig, (h, wd): (usize, usize)) -> Result<Tensor> {
    let (_, _, kh, kw) = w.dims4()?;
    let (s, p) = (cfg.stride, cfg.padding as isize);
    let g = dilate(&dilate(g, 2, s)?, 3, s)?;
    let far = |len: usize, dilated: usize, k: usize| {
        (len + k - 1) as isize - dilated as isize - (k as isize - 1 - p)
    };
    let g = pad_signed(&g, 2, kh as isize - 1 - p, far(h, g.dim(2)?, kh))?;
    let g = pad_signed(&g, 3, kw as isize - 1 - p, far(wd, g.dim(3)?, kw))?;
    let kernel = w.transpose(0, 1)?.contiguous()?.flip(&[2, 3])?;
    g.conv2d(&kernel, 0, 1, 1, 1)
}

/// ∂L/∂w `[O,C,kh,kw]`: candle's own formula, the input (channels as the batch) convolved with the output
/// gradient at dilation `stride`, cut to the kernel's size.
fn weight_grad(x: &Tensor, g: &Tensor, w: &Tensor, cfg: Conv2dConfig) -> Result<Tensor> {
    let (_, _, kh, kw) = w.dims4()?;
    let full = x.transpose(0, 1)?.conv2d(&g.transpose(0, 1)?.contiguous()?, cfg.padding, 1, cfg.stride, 1)?;
    full.transpose(0, 1)?.narrow(2, 0, kh)?.narrow(3, 0, kw)?.contiguous()
}

/// `t` with `step − 1` zeros between neighbours along `dim`: n → (n − 1)·step + 1.
fn dilate(t: &Tensor, dim: usize, step: usize) -> Result<Tensor> {
    let n = t.dim(dim)?;
    if step == 1 || n == 0 {
        return Ok(t.clone());
    }
    let mut zeros = t.dims().to_vec();
    zeros.insert(dim + 1, step - 1);
    let spread =
        Tensor::cat(&[&t.unsqueeze(dim + 1)?, &Tensor::zeros(zeros, t.dtype(), t.device())?], dim + 1)?;
    let mut merged = t.dims().to_vec();
    merged[dim] = n * step;
    spread.reshape(merged)?.narrow(dim, 0, (n - 1) * step + 1)
}

/// `t` padded with zeros along `dim` by `near` and `far` elements, where a negative count cuts instead.
fn pad_signed(t: &Tensor, dim: usize, near: isize, far: isize) -> Result<Tensor> {
    let t = t.pad_with_zeros(dim, near.max(0) as usize, far.max(0) as usize)?;
    let (cut_near, cut_far) = ((-near).max(0) as usize, (-far).max(0) as usize);
    let len = t.dim(dim)?;
    if cut_near + cut_far > len {
        candle_core::bail!("conv2d_forward_grads: cannot cut {cut_near} + {cut_far} of {len}")
    }
    t.narrow(dim, cut_near, len - cut_near - cut_far)
}
