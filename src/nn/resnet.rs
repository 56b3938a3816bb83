//! ResNet18/34 (BasicBlock) with torchvision's parameter names, BatchNorm in train/eval mode, and the two
//! conv1 stems (the official code's 3×3 and torchvision's 7×7); the forward pass ends with ReLU and global average pooling → `[B, 512]`.

use super::activation::relu;
use super::batch_norm::{BatchNorm2d, Tail};
use super::conv::{Conv2d, Conv2dConfig, ConvImpl};
use super::pool::max_pool2d;
use crate::{Error, Result};
use candle_core::{Module, ModuleT, Tensor};
use candle_nn::VarBuilder;

/// The first convolution of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stem {
    /// The official DProST code: a randomly initialised 3×3 conv, stride 2, padding 2, with bias.
    Official3x3,
    /// torchvision's 7×7 conv, stride 2, padding 3, no bias (initialised from pretrained RGB filters when loaded).
    Torchvision7x7,
}

/// Which ResNet to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResNetConfig {
    /// 18 (BasicBlock `[2,2,2,2]`) or 34 (`[3,4,6,3]`).
    pub depth: usize,
    /// Input channels of conv1 (6 for [render, crop]).
    pub in_channels: usize,
    /// The conv1 variant.
    pub stem: Stem,
    /// The convolution every layer runs.
    pub conv: ConvImpl,
}

impl ResNetConfig {
    /// Blocks per stage for the configured depth.
    fn blocks(&self) -> Result<[usize; 4]> {
        match self.depth {
            18 => Ok([2, 2, 2, 2]),
            34 => Ok([3, 4, 6, 3]),
            d => Err(Error::argument("backbone depth", format!("{d} is not supported; expected 18 or 34"))),
        }
    }
}

/// Width of the pooled feature vector.
pub const FEATURES: usize = 512;

fn bn(vb: VarBuilder, c: usize) -> Result<BatchNorm2d> {
    Ok(BatchNorm2d::new(vb, c)?)
}

/// torchvision's BasicBlock: two 3×3 convs with BatchNorm and a residual connection.
#[derive(Clone, Debug)]
struct BasicBlock {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
    downsample: Option<(Conv2d, BatchNorm2d)>,
}

impl BasicBlock {
    fn new(vb: VarBuilder, in_c: usize, out_c: usize, stride: usize, imp: ConvImpl) -> Result<Self> {
        let conv = |vb: VarBuilder, i: usize, k: usize, cfg: Conv2dConfig| -> Result<Conv2d> {
            Ok(Conv2d::new(vb, i, out_c, k, cfg, false)?.with_impl(imp))
        };
        let conv1 = conv(vb.pp("conv1"), in_c, 3, Conv2dConfig { stride, padding: 1 })?;
        let conv2 = conv(vb.pp("conv2"), out_c, 3, Conv2dConfig { stride: 1, padding: 1 })?;
        let downsample = if stride != 1 || in_c != out_c {
            let d = vb.pp("downsample");
            let conv = conv(d.pp("0"), in_c, 1, Conv2dConfig { stride, padding: 0 })?;
            Some((conv, bn(d.pp("1"), out_c)?))
        } else {
            None
        };
        Ok(Self { conv1, bn1: bn(vb.pp("bn1"), out_c)?, conv2, bn2: bn(vb.pp("bn2"), out_c)?, downsample })
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        let y = self.bn1.forward_tail(&self.conv1.forward(x)?, train, Tail::Relu)?;
        let identity = match &self.downsample {
            Some((conv, bn)) => bn.forward_t(&conv.forward(x)?, train)?,
            None => x.clone(),
        };
        self.bn2.forward_tail(&self.conv2.forward(&y)?, train, Tail::AddRelu(&identity))
    }
}

/// A ResNet18/34 feature extractor (no `fc`): `[B, C, H, W]` → `[B, 512]`.
#[derive(Clone, Debug)]
pub struct ResNet {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    layers: Vec<Vec<BasicBlock>>,
}

impl ResNet {
    /// Creates (or loads) the network under `vb` with torchvision's names: `conv1`, `bn1`,
    /// `layer{1..4}.{i}.{conv1,bn1,conv2,bn2}`, `layer{k}.0.downsample.{0,1}`.
    pub fn new(vb: VarBuilder, cfg: &ResNetConfig) -> Result<Self> {
        let blocks = cfg.blocks()?;
        if cfg.in_channels == 0 {
            return Err(Error::argument("backbone in_channels", "must be positive"));
        }
        let (kernel, padding, bias) = match cfg.stem {
            Stem::Official3x3 => (3, 2, true),
            Stem::Torchvision7x7 => (7, 3, false),
        };
        let stem = Conv2dConfig { stride: 2, padding };
        let conv1 = Conv2d::new(vb.pp("conv1"), cfg.in_channels, 64, kernel, stem, bias)?.with_impl(cfg.conv);
        let mut layers = Vec::with_capacity(4);
        let mut in_c = 64;
        for (k, &n) in blocks.iter().enumerate() {
            let out_c = 64 << k;
            let vl = vb.pp(format!("layer{}", k + 1));
            let layer = (0..n)
                .map(|i| {
                    let stride = if i == 0 && k > 0 { 2 } else { 1 };
                    let block_in = if i == 0 { in_c } else { out_c };
                    BasicBlock::new(vl.pp(i.to_string()), block_in, out_c, stride, cfg.conv)
                })
                .collect::<Result<Vec<_>>>()?;
            layers.push(layer);
            in_c = out_c;
        }
        Ok(Self { conv1, bn1: bn(vb.pp("bn1"), 64)?, layers })
    }

    /// The stem and the four stages, returning each stage's output (for layer-wise comparisons).
    pub fn stages_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Vec<Tensor>> {
        let mut y = self.bn1.forward_tail(&self.conv1.forward(x)?, train, Tail::Relu)?;
        y = max_pool2d(&y, 3, 2, 1)?;
        let mut out = Vec::with_capacity(4);
        for layer in &self.layers {
            for block in layer {
                y = block.forward_t(&y, train)?;
            }
            out.push(y.clone());
        }
        Ok(out)
    }
}

impl ModuleT for ResNet {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        let stages = self.stages_t(x, train)?;
        let last = stages.last().ok_or_else(|| candle_core::Error::Msg("resnet has no stage".into()))?;
        relu(last)?.mean((2, 3))
    }
}
