//! The cascade's forward pass, the one that training, validation, evaluation and prediction all run: rays
//! through the crop, the initial pose from the box, then per stage the render at the current pose, the
//! stage network on [render, crop] and the pose update.

use super::input::CascadeInput;
use super::renderer::Renderer;
use crate::compat::Conventions;
use crate::config::{Backbone, ModelConfig};
use crate::error::Result;
use crate::nn::conv::ConvImpl;
use crate::nn::pretrained::{IMAGENET_MEAN, IMAGENET_STD};
use crate::nn::refiner::StageNet;
use crate::nn::resnet::ResNetConfig;
use crate::ops::grid::rays;
use crate::ops::pose::{initial_translation_with, update_pose_with};
use candle_core::Tensor;
use candle_nn::VarBuilder;

/// The variable-name prefix of stage `i` (0-based): `stage{i}.backbone.conv1.weight`, … .
pub fn stage_prefix(i: usize) -> String {
    format!("stage{i}")
}

/// The ResNet a model config asks for (6 input channels: [render, crop]).
pub fn resnet_config(cfg: &ModelConfig) -> ResNetConfig {
    ResNetConfig {
        depth: match cfg.backbone {
            Backbone::Resnet34 => 34,
            Backbone::Resnet18 => 18,
        },
        in_channels: 6,
        stem: cfg.stem,
        conv: ConvImpl::Fused,
    }
}

/// The poses of a forward pass, all `[B,3,3]` / `[B,3]` in radius units.
#[derive(Debug, Clone)]
pub struct CascadeOutput {
    /// The rays through the crop pixels, `[B,S,S,3]` (unit rays, or the authors' RoIAligned grid).
    pub rays: Tensor,
    /// The initial pose: identity rotation and the box-fitted translation.
    pub initial: (Tensor, Tensor),
    /// The pose after each stage.
    pub stages: Vec<(Tensor, Tensor)>,
    /// What each stage saw of the object, `[B,3,S,S]` (detached).
    pub renders: Vec<Tensor>,
}

/// A part of the forward pass, reported to a [`CascadeObserver`] when it is done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The rays through the crop and the initial pose (before the first stage).
    Rays,
    /// A stage's render of the object at the current pose.
    Render,
    /// A stage's network and pose update.
    Network,
}

/// Watches a forward pass: told when each part of each stage is done (the rays with stage 0), e.g. to time
/// the parts.
pub trait CascadeObserver {
    /// `part` of the 0-based `stage` is done.
    fn done(&mut self, stage: usize, part: Part) -> Result<()>;
}

/// An observer that watches nothing.
struct Unobserved;

impl CascadeObserver for Unobserved {
    fn done(&mut self, _stage: usize, _part: Part) -> Result<()> {
        Ok(())
    }
}

/// The cascade of refinement stages.
pub struct Cascade {
    stages: Vec<StageNet>,
    renderer: Renderer,
    crop_size: usize,
    n_z: usize,
    detach_pose: bool,
    normalise: Option<(Tensor, Tensor)>,
    conventions: Conventions,
}

impl Cascade {
    /// Creates (or binds to the loaded variables of) `cfg.stages` stage networks under `vb`
    /// (`stage0.*`, `stage1.*`, …). Inputs are normalised with ImageNet's mean and std when
    /// `cfg.pretrained` is set and the conventions (`cfg.compat`) do so.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig, crop_size: usize, renderer: Renderer) -> Result<Self> {
        Self::with_conv(vb, cfg, crop_size, renderer, ConvImpl::Fused)
    }

    /// As [`Cascade::new`], with the stage networks' convolutions run by `conv` (the benchmarks compare them).
    pub fn with_conv(
        vb: VarBuilder,
        cfg: &ModelConfig,
        crop_size: usize,
        renderer: Renderer,
        conv: ConvImpl,
    ) -> Result<Self> {
        let conventions = cfg.compat.conventions();
        let rc = ResNetConfig { conv, ..resnet_config(cfg) };
        let stages = (0..cfg.stages)
            .map(|i| StageNet::new(vb.pp(stage_prefix(i)), &rc))
            .collect::<Result<Vec<_>>>()?;
        let normalise = match cfg.pretrained {
            Some(_) if conventions.normalise_pretrained => {
                let per = |v: [f32; 3]| -> Result<Tensor> {
                    let six: Vec<f32> = v.iter().chain(v.iter()).copied().collect();
                    Ok(Tensor::from_vec(six, (1, 6, 1, 1), vb.device())?)
                };
                Some((per(IMAGENET_MEAN)?, per(IMAGENET_STD)?))
            }
            _ => None,
        };
        Ok(Cascade {
            stages,
            renderer,
            crop_size,
            n_z: cfg.n_z,
            detach_pose: cfg.detach_pose_between_stages,
            normalise,
            conventions,
        })
    }

    /// Bytes its renderer's reference volumes hold on the device (0 with the mesh renderer).
    pub fn reference_bytes(&self) -> u64 {
        self.renderer.resident_bytes()
    }

    /// Number of stages.
    pub fn num_stages(&self) -> usize {
        self.stages.len()
    }

    /// The side of the square crops it reads, in pixels.
    pub fn crop_size(&self) -> usize {
        self.crop_size
    }

    /// The initial pose of a batch: R₀ = I and t₀ fitting the unit sphere into the box (its extent as the
    /// conventions say).
    pub fn initial_pose(&self, input: &CascadeInput) -> Result<(Tensor, Tensor)> {
        let n = input.bbox.dim(0)?;
        let r0 = Tensor::eye(3, input.bbox.dtype(), input.bbox.device())?
            .unsqueeze(0)?
            .broadcast_as((n, 3, 3))?
            .contiguous()?;
        Ok((r0, initial_translation_with(&input.bbox, &input.k_full, self.conventions.box_extent)?))
    }

    /// The render of each row's object at the pose (`r` `[B,3,3]`, `t` `[B,3]`) along `rays`, as a stage sees
    /// it: `[B, 3, S, S]`, detached.
    pub fn render(&self, input: &CascadeInput, rays: &Tensor, r: &Tensor, t: &Tensor) -> Result<Tensor> {
        self.renderer.render(&input.obj_index, rays, &input.k_crop, r, t, self.n_z)
    }

    /// Runs every stage on the batch (`train` selects BatchNorm's batch statistics and running updates).
    pub fn forward(&self, input: &CascadeInput, train: bool) -> Result<CascadeOutput> {
        self.forward_observed(input, train, &mut Unobserved)
    }

    /// [`Cascade::forward`], telling `observer` as each part of each stage is done.
    pub fn forward_observed(
        &self,
        input: &CascadeInput,
        train: bool,
        observer: &mut dyn CascadeObserver,
    ) -> Result<CascadeOutput> {
        let rays = match &input.rays {
            Some(given) => given.clone(),
            None => rays(&input.k_crop, self.crop_size)?,
        };
        let initial = self.initial_pose(input)?;
        observer.done(0, Part::Rays)?;
        let (mut r, mut t) = initial.clone();
        let mut stages = Vec::with_capacity(self.stages.len());
        let mut renders = Vec::with_capacity(self.stages.len());
        for (i, net) in self.stages.iter().enumerate() {
            let render = self.render(input, &rays, &r, &t)?;
            observer.done(i, Part::Render)?;
            let mut x = Tensor::cat(&[&render, &input.crop], 1)?;
            if let Some((mean, std)) = &self.normalise {
                x = x.broadcast_sub(mean)?.broadcast_div(std)?;
            }
            let (rot6, trans) = net.forward_t(&x, train)?;
            if self.detach_pose {
                (r, t) = (r.detach(), t.detach());
            }
            let scale = self.conventions.translation;
            (r, t) = update_pose_with(&r, &t, &rot6, &trans, &input.k_crop, self.crop_size, scale)?;
            observer.done(i, Part::Network)?;
            stages.push((r.clone(), t.clone()));
            renders.push(render);
        }
        Ok(CascadeOutput { rays, initial, stages, renders })
    }
}
