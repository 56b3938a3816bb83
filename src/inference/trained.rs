//! The trained cascade as a [`PoseRefiner`]: its config from a run directory, its weights from a checkpoint
//! (checked name by name and shape by shape against the config's model), and a forward pass that times the
//! grid generator, the projector and the network of every stage.
//!
//! The forward pass is the training cascade's (`dprost::model::Cascade::forward` in eval mode), written out
//! stage by stage so that each part can be timed; a test checks that both give the same poses.

use super::{PoseRefiner, RefineBatch, RefineOutput, StageTiming};
use crate::bop::Dataset;
use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::grid::{object_grid, rays};
use crate::model::{resnet_config, stage_prefix, Renderer};
use crate::nn::pretrained::{IMAGENET_MEAN, IMAGENET_STD};
use crate::nn::refiner::StageNet;
use crate::pose_ops::{initial_translation, update_pose};
use crate::projector::project;
use crate::train::checkpoint::{CheckpointDir, Slot};
use crate::train::run_dir::RunDir;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A trained cascade ready for inference (BatchNorm in eval mode).
pub struct TrainedRefiner {
    config: TrainConfig,
    objects: Vec<u32>,
    stages: Vec<StageNet>,
    renderer: Renderer,
    normalise: Option<(Tensor, Tensor)>,
    weights: PathBuf,
    device: Device,
}

/// Where the checkpoint of a run is: its `best` or `last` slot.
pub fn run_checkpoint(run_dir: &Path, slot: Slot) -> Result<(TrainConfig, PathBuf)> {
    let (run, config) = RunDir::open(run_dir)?;
    let side = run.checkpoints().load(slot)?.ok_or_else(|| {
        Error::invalid(
            run_dir.display().to_string(),
            format!("the run has no `{}` checkpoint yet", slot.name()),
        )
    })?;
    Ok((config, run.checkpoints().file_path(&side.weights)))
}

/// The weights file and config of `--checkpoint FILE`: a sidecar (`best.json` / `last.json` in a run's
/// `checkpoints/`) or a weights `.safetensors` file. The config is `config` when given, else the
/// `config.json` of the run that holds the checkpoint.
pub fn checkpoint_file(file: &Path, config: Option<&Path>) -> Result<(TrainConfig, PathBuf)> {
    let dir = file.parent().unwrap_or(Path::new("."));
    let name = file.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let weights = match name {
        "best.json" | "last.json" => {
            let slot = if name == "best.json" { Slot::Best } else { Slot::Last };
            let checkpoints = CheckpointDir::new(dir)?;
            let side = checkpoints.load(slot)?.ok_or_else(|| {
                Error::invalid(file.display().to_string(), "the checkpoint sidecar does not exist")
            })?;
            checkpoints.file_path(&side.weights)
        }
        _ if name.ends_with(".safetensors") => {
            if !file.is_file() {
                return Err(Error::invalid(file.display().to_string(), "the weights file does not exist"));
            }
            file.to_path_buf()
        }
        _ => {
            return Err(Error::invalid(
                file.display().to_string(),
                "expected a checkpoint sidecar (best.json, last.json) or a weights .safetensors file",
            ))
        }
    };
    let config = match config {
        Some(path) => TrainConfig::load(path, &[])?,
        None => {
            let run = dir.parent().ok_or_else(|| {
                Error::invalid(
                    file.display().to_string(),
                    "cannot find the run folder above it; give --config",
                )
            })?;
            RunDir::open(run)?.1
        }
    };
    Ok((config, weights))
}

impl TrainedRefiner {
    /// Builds the model `config` describes on `device`, renders with the references of
    /// `config.data.reference_dir` (or the meshes of `dataset`), and loads `weights`. Every variable of the
    /// model must be in the file with the same shape, and the file may hold no other variable: a checkpoint
    /// of a different config is refused naming the first variable that differs.
    pub fn load(config: TrainConfig, weights: &Path, dataset: &Dataset, device: &Device) -> Result<Self> {
        let objects =
            if config.data.objects.is_empty() { dataset.object_ids() } else { config.data.objects.clone() };
        let renderer = Renderer::new(&config.model, &objects, dataset, &config.data.reference_dir, device)?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let rc = resnet_config(&config.model);
        let stages = (0..config.model.stages)
            .map(|i| StageNet::new(vb.pp(stage_prefix(i)), &rc))
            .collect::<Result<Vec<_>>>()?;
        load_checked(&varmap, weights, &config, device)?;
        let normalise = match config.model.pretrained {
            Some(_) => {
                let per = |v: [f32; 3]| -> Result<Tensor> {
                    let six: Vec<f32> = v.iter().chain(v.iter()).copied().collect();
                    Ok(Tensor::from_vec(six, (1, 6, 1, 1), device)?)
                };
                Some((per(IMAGENET_MEAN)?, per(IMAGENET_STD)?))
            }
            None => None,
        };
        Ok(TrainedRefiner {
            config,
            objects,
            stages,
            renderer,
            normalise,
            weights: weights.to_path_buf(),
            device: device.clone(),
        })
    }

    /// The config the model was built from.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The weights file it was loaded from.
    pub fn weights(&self) -> &Path {
        &self.weights
    }

    fn elapsed_ms(&self, start: Instant) -> Result<f64> {
        self.device.synchronize()?;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    }
}

/// Loads `path` into the variables of `varmap`, refusing missing, extra or differently shaped variables.
fn load_checked(varmap: &VarMap, path: &Path, config: &TrainConfig, device: &Device) -> Result<()> {
    let file = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| Error::Safetensors { path: path.to_path_buf(), msg: e.to_string() })?;
    let model = format!(
        "the config's model ({:?}, {:?} stem, {} stages)",
        config.model.backbone, config.model.stem, config.model.stages
    );
    let vars = varmap.data().lock().map_err(|_| Error::invalid("model variables", "lock poisoned"))?;
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for name in names {
        let var = &vars[name];
        let t = file.get(name).ok_or_else(|| {
            Error::invalid(
                path.display().to_string(),
                format!("has no variable `{name}` that {model} needs: a checkpoint of a different config?"),
            )
        })?;
        if t.dims() != var.dims() {
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "variable `{name}` has shape {:?}, {model} needs {:?}: a checkpoint of a different config",
                    t.dims(),
                    var.dims()
                ),
            ));
        }
        var.set(&t.to_dtype(DType::F32)?.to_device(device)?)?;
    }
    let mut extra: Vec<&String> = file.keys().filter(|k| !vars.contains_key(*k)).collect();
    extra.sort();
    if let Some(name) = extra.first() {
        return Err(Error::invalid(
            path.display().to_string(),
            format!("holds variable `{name}` (and {} more) that {model} does not have", extra.len() - 1),
        ));
    }
    Ok(())
}

impl PoseRefiner for TrainedRefiner {
    fn crop_size(&self) -> usize {
        self.config.data.crop_size
    }

    fn crop_scale(&self) -> f64 {
        self.config.data.crop_scale
    }

    fn object_ids(&self) -> &[u32] {
        &self.objects
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput> {
        let n = batch.crops.dim(0)?;
        let size = self.crop_size();
        let n_z = self.config.model.n_z;
        let start = Instant::now();
        let rays = rays(&batch.k_crop, size)?;
        let rays_ms = self.elapsed_ms(start)?;
        let r0 =
            Tensor::eye(3, DType::F32, &self.device)?.unsqueeze(0)?.broadcast_as((n, 3, 3))?.contiguous()?;
        let (mut r, mut t) = (r0, initial_translation(&batch.boxes, &batch.k_full)?);
        let mut poses = vec![(r.clone(), t.clone())];
        let mut renders = Vec::with_capacity(self.stages.len());
        let mut timings = Vec::with_capacity(self.stages.len());
        for (i, net) in self.stages.iter().enumerate() {
            let mut timing =
                StageTiming { grid_ms: if i == 0 { rays_ms } else { 0.0 }, ..StageTiming::default() };
            let render = match &self.renderer {
                Renderer::Volume { volume, kind, tau } => {
                    let start = Instant::now();
                    let grid = object_grid(&rays, &r, &t, n_z)?;
                    timing.grid_ms += self.elapsed_ms(start)?;
                    let start = Instant::now();
                    let render = project(volume, &batch.obj_index, &grid, *tau, *kind)?.rgb;
                    timing.projector_ms = self.elapsed_ms(start)?;
                    render
                }
                Renderer::Mesh { .. } => {
                    let start = Instant::now();
                    let render = self.renderer.render(&batch.obj_index, &rays, &batch.k_crop, &r, &t, n_z)?;
                    timing.projector_ms = self.elapsed_ms(start)?;
                    render
                }
            };
            let start = Instant::now();
            let mut x = Tensor::cat(&[&render, &batch.crops], 1)?;
            if let Some((mean, std)) = &self.normalise {
                x = x.broadcast_sub(mean)?.broadcast_div(std)?;
            }
            let (rot6, trans) = net.forward_t(&x, false)?;
            (r, t) = update_pose(&r, &t, &rot6, &trans, &batch.k_crop, size)?;
            timing.network_ms = self.elapsed_ms(start)?;
            poses.push((r.clone(), t.clone()));
            renders.push(render);
            timings.push(timing);
        }
        Ok(RefineOutput { poses, renders, timings })
    }
}
