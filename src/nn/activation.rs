//! ReLU as one custom op per direction, on the CPU and on a CUDA device (candle's stock ReLU backward takes
//! four tensor passes).

use super::kernels::Elem;
use crate::backend::{float_dispatch, Kernel};
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

#[cfg(feature = "cuda")]
mod cuda;

/// Elements per parallel work unit.
const CHUNK: usize = 1 << 15;

/// `max(x, 0)`; the gradient passes where `x > 0` (zero at 0, as in PyTorch). Stock `relu` where the op has
/// no kernel.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    match Kernel::select_with_cuda(&[x]) {
        Kernel::Fused => x.contiguous()?.apply_op1(Relu),
        Kernel::Slow => x.relu(),
    }
}

struct Relu;

impl Relu {
    fn run<T: Elem>(x: &[T]) -> Vec<T> {
        let mut y = vec![T::ZERO; x.len()];
        y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
            for (d, &v) in y.iter_mut().zip(x) {
                *d = if v > T::ZERO { v } else { T::ZERO };
            }
        });
        y
    }
}

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let out = float_dispatch!(s, "relu", |T| Self::run(T::slice(s, l, "relu")?));
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(relu_grad(res, grad)?))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s: &candle_core::CudaStorage,
        l: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::relu((s, l))
    }
}

/// The gradient of a ReLU's input from its output `y` (contiguous, on the CPU or a CUDA device) and the output
/// gradient: `grad` where `y > 0`, else 0.
pub(crate) fn relu_grad(y: &Tensor, grad: &Tensor) -> Result<Tensor> {
    y.apply_op2_no_bwd(&grad.contiguous()?, &ReluGrad)
}

/// Arguments (ReLU output, output gradient) → input gradient.
struct ReluGrad;

impl ReluGrad {
    fn run<T: Elem>(y: &[T], g: &[T]) -> Vec<T> {
        let mut out = vec![T::ZERO; g.len()];
        out.par_chunks_mut(CHUNK).zip(y.par_chunks(CHUNK).zip(g.par_chunks(CHUNK))).for_each(
            |(o, (y, g))| {
                for ((o, &y), &g) in o.iter_mut().zip(y).zip(g) {
                    *o = if y > T::ZERO { g } else { T::ZERO };
                }
            },
        );
        out
    }
}

impl CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "relu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = float_dispatch!(s1, "relu", |T| Self::run(
            T::slice(s1, l1, "relu bwd")?,
            T::slice(s2, l2, "relu bwd")?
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
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        cuda::relu_grad((s1, l1), (s2, l2))
    }
}
