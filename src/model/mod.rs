//! The DProST cascade (DESIGN.md "Pose estimator and update"): the initial pose from the box, then N stages
//! with separate weights, each rendering the object at the current pose, reading [render, crop] with its
//! own ResNet and updating the pose; and the per-stage training loss (DESIGN.md "Loss").

pub mod init;
pub mod loss;
pub mod renderer;

use crate::config::{Backbone, ModelConfig, Stem};
use crate::data::BatchTensors;
use crate::error::Result;
use crate::grid::rays;
use crate::nn::pretrained::{IMAGENET_MEAN, IMAGENET_STD};
use crate::nn::refiner::StageNet;
use crate::nn::resnet::{self, ResNetConfig};
use crate::pose_ops::{initial_translation, update_pose};
use candle_core::Tensor;
use candle_nn::VarBuilder;
pub use renderer::Renderer;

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
        stem: match cfg.stem {
            Stem::Official3x3 => resnet::Stem::Official3x3,
            Stem::Torchvision7x7 => resnet::Stem::Torchvision7x7,
        },
    }
}

/// The poses of a forward pass, all [B,3,3] / [B,3] in radius units.
#[derive(Debug, Clone)]
pub struct CascadeOutput {
    /// Unit rays through the crop pixels, [B,S,S,3].
    pub rays: Tensor,
    /// The initial pose: identity rotation and the box-fitted translation.
    pub initial: (Tensor, Tensor),
    /// The pose after each stage.
    pub stages: Vec<(Tensor, Tensor)>,
    /// What each stage saw of the object, [B,3,S,S] (detached).
    pub renders: Vec<Tensor>,
}

/// The cascade of refinement stages.
pub struct Cascade {
    stages: Vec<StageNet>,
    renderer: Renderer,
    crop_size: usize,
    n_z: usize,
    detach_pose: bool,
    normalise: Option<(Tensor, Tensor)>,
}

impl Cascade {
    /// Creates (or binds to the loaded variables of) `cfg.stages` stage networks under `vb`
    /// (`stage0.*`, `stage1.*`, …). Inputs are normalised with ImageNet's mean and std when
    /// `cfg.pretrained` is set.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig, crop_size: usize, renderer: Renderer) -> Result<Self> {
        let rc = resnet_config(cfg);
        let stages = (0..cfg.stages)
            .map(|i| StageNet::new(vb.pp(stage_prefix(i)), &rc))
            .collect::<Result<Vec<_>>>()?;
        let normalise = match cfg.pretrained {
            Some(_) => {
                let per = |v: [f32; 3]| -> Result<Tensor> {
                    let six: Vec<f32> = v.iter().chain(v.iter()).copied().collect();
                    Ok(Tensor::from_vec(six, (1, 6, 1, 1), vb.device())?)
                };
                Some((per(IMAGENET_MEAN)?, per(IMAGENET_STD)?))
            }
            None => None,
        };
        Ok(Cascade {
            stages,
            renderer,
            crop_size,
            n_z: cfg.n_z,
            detach_pose: cfg.detach_pose_between_stages,
            normalise,
        })
    }

    /// Number of stages.
    pub fn num_stages(&self) -> usize {
        self.stages.len()
    }

    /// The initial pose of a batch: R₀ = I and t₀ fitting the unit sphere into the box.
    pub fn initial_pose(&self, b: &BatchTensors) -> Result<(Tensor, Tensor)> {
        let n = b.bbox.dim(0)?;
        let r0 = Tensor::eye(3, b.bbox.dtype(), b.bbox.device())?
            .unsqueeze(0)?
            .broadcast_as((n, 3, 3))?
            .contiguous()?;
        Ok((r0, initial_translation(&b.bbox, &b.k_full)?))
    }

    /// Runs every stage on the batch (`train` selects BatchNorm's batch statistics and running updates).
    pub fn forward(&self, b: &BatchTensors, train: bool) -> Result<CascadeOutput> {
        let rays = rays(&b.k_crop, self.crop_size)?;
        let initial = self.initial_pose(b)?;
        let (mut r, mut t) = initial.clone();
        let mut stages = Vec::with_capacity(self.stages.len());
        let mut renders = Vec::with_capacity(self.stages.len());
        for net in &self.stages {
            let render = self.renderer.render(&b.obj_index, &rays, &b.k_crop, &r, &t, self.n_z)?;
            let mut x = Tensor::cat(&[&render, &b.crop], 1)?;
            if let Some((mean, std)) = &self.normalise {
                x = x.broadcast_sub(mean)?.broadcast_div(std)?;
            }
            let (rot6, trans) = net.forward_t(&x, train)?;
            if self.detach_pose {
                (r, t) = (r.detach(), t.detach());
            }
            (r, t) = update_pose(&r, &t, &rot6, &trans, &b.k_crop, self.crop_size)?;
            stages.push((r.clone(), t.clone()));
            renders.push(render);
        }
        Ok(CascadeOutput { rays, initial, stages, renders })
    }
}
