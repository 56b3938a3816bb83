//! One refinement stage's network: a ResNet backbone and two linear heads that start as the identity update.

use super::resnet::{ResNet, ResNetConfig, FEATURES};
use crate::Result;
use candle_core::{Module, ModuleT, Tensor};
use candle_nn::{Init, Linear, VarBuilder};

/// The rotation head's initial bias: the 6-D form (first two columns) of the identity rotation.
pub const ROT_IDENTITY: [f64; 6] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
/// The translation head's initial bias: no shift in the crop, unchanged depth.
pub const TRANS_IDENTITY: [f64; 3] = [0.0, 0.0, 1.0];

/// Backbone (`backbone.*`, torchvision names) + `rot_head` (512 → 6) + `trans_head` (512 → 3).
#[derive(Clone, Debug)]
pub struct StageNet {
    backbone: ResNet,
    rot_head: Linear,
    trans_head: Linear,
}

/// A linear head with zero weights and, when newly created, the given bias.
fn head(vb: VarBuilder, out: usize, bias: &[f64]) -> Result<Linear> {
    let fresh = !vb.contains_tensor("bias");
    let w = vb.get_with_hints((out, FEATURES), "weight", Init::Const(0.0))?;
    let b = vb.get_with_hints(out, "bias", Init::Const(0.0))?;
    if fresh {
        // The tensor shares its storage with the new variable: write the identity bias in place.
        let init = Tensor::new(bias, b.device())?.to_dtype(b.dtype())?;
        b.slice_set(&init, 0, 0)?;
    }
    Ok(Linear::new(w, Some(b)))
}

impl StageNet {
    /// Creates (or loads) the stage network under `vb`. New heads have zero weights and identity biases
    /// ([`ROT_IDENTITY`], [`TRANS_IDENTITY`]), so a new stage predicts the identity update.
    pub fn new(vb: VarBuilder, cfg: &ResNetConfig) -> Result<Self> {
        Ok(Self {
            backbone: ResNet::new(vb.pp("backbone"), cfg)?,
            rot_head: head(vb.pp("rot_head"), 6, &ROT_IDENTITY)?,
            trans_head: head(vb.pp("trans_head"), 3, &TRANS_IDENTITY)?,
        })
    }

    /// The backbone.
    pub fn backbone(&self) -> &ResNet {
        &self.backbone
    }

    /// `x [B, 6, H, W]` ([render, crop]) → (rotation 6-D `[B, 6]`, translation update `[B, 3]`).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<(Tensor, Tensor)> {
        let f = self.backbone.forward_t(x, train)?;
        Ok((in_row_chunks(&self.rot_head, &f)?, in_row_chunks(&self.trans_head, &f)?))
    }
}

/// Rows per call of a head. gemm sums a product of at most 16 × 16 outputs in its own order (one dot
/// product per output), and a larger one in another; a head's product at 1 to [`HEAD_ROWS`] rows stays in
/// the first, so a row's result is the same bits whatever batch it is in.
pub const HEAD_ROWS: usize = 32;

/// `head` applied to `f [B, 512]` [`HEAD_ROWS`] rows at a time.
fn in_row_chunks(head: &Linear, f: &Tensor) -> Result<Tensor> {
    let b = f.dim(0)?;
    if b <= HEAD_ROWS {
        return Ok(head.forward(f)?);
    }
    let chunks = (0..b)
        .step_by(HEAD_ROWS)
        .map(|start| head.forward(&f.narrow(0, start, HEAD_ROWS.min(b - start))?))
        .collect::<candle_core::Result<Vec<_>>>()?;
    Ok(Tensor::cat(&chunks, 0)?)
}
