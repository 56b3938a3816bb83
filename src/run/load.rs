//! Loading a trained cascade: where the weights and config of a run (or of a checkpoint file) are, and the
//! model built from them with every variable checked by name and shape.

use super::checkpoint::{CheckpointDir, Slot};
use super::run_dir::RunDir;
use crate::backend::{all_finite, vars_bytes};
use crate::bop::Dataset;
use crate::config::TrainConfig;
use crate::error::{candle_message, Error, Result};
use crate::model::{Cascade, Renderer};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where a trained model comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelSource {
    /// A checkpoint slot of a run folder, with the run's `config.json`.
    Run {
        /// The run folder.
        dir: PathBuf,
        /// `best` or `last`.
        slot: Slot,
    },
    /// A checkpoint sidecar (`best.json`, `last.json`) or a weights `.safetensors` file, with `config`, or
    /// else the `config.json` of the run folder that holds the checkpoint.
    Checkpoint {
        /// The sidecar or weights file.
        file: PathBuf,
        /// The config, when the file is not inside a run folder.
        config: Option<PathBuf>,
    },
}

impl ModelSource {
    /// The config the model was trained with and its weights file.
    pub fn resolve(&self) -> Result<(TrainConfig, PathBuf)> {
        match self {
            ModelSource::Run { dir, slot } => {
                let (run, config) = RunDir::open(dir)?;
                Ok((config, weights_path(run.checkpoints(), *slot, dir)?))
            }
            ModelSource::Checkpoint { file, config } => checkpoint_file(file, config.as_deref()),
        }
    }
}

/// The weights file of checkpoint `slot`, or an error naming `owner` when it was never written.
fn weights_path(checkpoints: &CheckpointDir, slot: Slot, owner: &Path) -> Result<PathBuf> {
    let side = checkpoints.load(slot)?.ok_or_else(|| {
        let hint = match slot {
            Slot::Best => {
                " (it is written when the first epoch ends; `--slot last` takes the latest weights)"
            }
            Slot::Last => "",
        };
        Error::checkpoint(owner, format!("the run has no `{}` checkpoint yet{hint}", slot.name()))
    })?;
    Ok(checkpoints.file_path(&side.weights))
}

/// The config and weights file of `--checkpoint FILE`.
fn checkpoint_file(file: &Path, config: Option<&Path>) -> Result<(TrainConfig, PathBuf)> {
    let dir = file.parent().unwrap_or(Path::new("."));
    let name = file.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let checkpoint = name == "best.json" || name == "last.json" || name.ends_with(".safetensors");
    if checkpoint && !file.is_file() {
        return Err(Error::missing(file, "no such checkpoint file"));
    }
    let weights = match name {
        "best.json" | "last.json" => {
            let slot = if name == "best.json" { Slot::Best } else { Slot::Last };
            weights_path(&CheckpointDir::new(dir)?, slot, file)?
        }
        _ if name.ends_with(".safetensors") => file.to_path_buf(),
        _ => {
            return Err(Error::checkpoint(
                file,
                "expected a checkpoint sidecar (best.json, last.json) or a weights .safetensors file",
            ))
        }
    };
    let config = match config {
        Some(path) => TrainConfig::load(path, &[])?,
        None => {
            let run = dir.parent().ok_or_else(|| {
                Error::checkpoint(file, "cannot find the run folder above it; give --config")
            })?;
            RunDir::open(run)?.1
        }
    };
    Ok((config, weights))
}

/// A trained cascade ready to run, with the config it was built from.
pub struct TrainedCascade {
    /// The config the model was trained with.
    pub config: TrainConfig,
    /// The objects it refines; `CascadeInput::obj_index` indexes this list.
    pub objects: Vec<u32>,
    /// The network.
    pub cascade: Cascade,
    /// The weights file it was loaded from.
    pub weights: PathBuf,
    /// Bytes its weights and reference volumes hold on the device while it is loaded.
    pub resident_bytes: u64,
}

impl TrainedCascade {
    /// The model of `source` for the objects of its config (all of `dataset`'s when the config names none),
    /// rendering with the references of `config.data.reference_dir` or the meshes of `dataset`.
    pub fn open(source: &ModelSource, dataset: &Dataset, device: &Device) -> Result<Self> {
        let (config, weights) = source.resolve()?;
        Self::load(config, &weights, dataset, device)
    }

    /// Builds the model `config` describes on `device` and loads `weights`. Every variable of the model must
    /// be in the file with the same shape, and the file may hold no other variable: a checkpoint of a
    /// different config is refused naming the first variable that differs.
    pub fn load(config: TrainConfig, weights: &Path, dataset: &Dataset, device: &Device) -> Result<Self> {
        let objects =
            if config.data.objects.is_empty() { dataset.object_ids() } else { config.data.objects.clone() };
        let renderer = Renderer::new(
            &config.model,
            &objects,
            dataset,
            &config.data.reference_dir,
            config.data.crop_size,
            device,
        )?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let cascade = Cascade::new(vb, &config.model, config.data.crop_size, renderer)?;
        load_checked(&varmap, weights, &config, device)?;
        let resident_bytes = vars_bytes(&varmap.all_vars()) + cascade.reference_bytes();
        Ok(TrainedCascade { config, objects, cascade, weights: weights.to_path_buf(), resident_bytes })
    }
}

/// Loads `path` into the variables of `varmap`, refusing missing, extra or differently shaped variables, and
/// values that are not finite or BatchNorm variances below 0 (a corrupt checkpoint).
pub(crate) fn load_checked(
    varmap: &VarMap,
    path: &Path,
    config: &TrainConfig,
    device: &Device,
) -> Result<()> {
    let file = read_weights(path)?;
    let model = format!(
        "the config's model ({:?}, {:?} stem, {} stages)",
        config.model.backbone, config.model.stem, config.model.stages
    );
    let vars = varmap.data().lock().map_err(|_| Error::argument("model variables", "lock poisoned"))?;
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for name in names {
        let var = &vars[name];
        let t = file.get(name).ok_or_else(|| {
            Error::checkpoint(
                path,
                format!("has no variable `{name}` that {model} needs: a checkpoint of a different config?"),
            )
        })?;
        if t.dims() != var.dims() {
            return Err(Error::checkpoint(
                path,
                format!(
                    "variable `{name}` has shape {:?}, {model} needs {:?}: a checkpoint of a different config",
                    t.dims(),
                    var.dims()
                ),
            ));
        }
        let t = t.to_dtype(DType::F32)?;
        check_finite(path, name, &t)?;
        if name.ends_with("running_var") && t.flatten_all()?.min(0)?.to_scalar::<f32>()? < 0.0 {
            let msg = format!("corrupt checkpoint: BatchNorm variance `{name}` holds a negative value");
            return Err(Error::checkpoint(path, msg));
        }
        var.set(&t.to_device(device)?)?;
    }
    if let Some(name) = file.keys().find(|k| !vars.contains_key(*k)) {
        let extra = file.keys().filter(|k| !vars.contains_key(*k)).count();
        return Err(Error::checkpoint(
            path,
            format!("holds variable `{name}` (and {} more) that {model} does not have", extra - 1),
        ));
    }
    Ok(())
}

/// Refuses the tensor `name` of the checkpoint `path` when a value of it is NaN or infinite: a corrupt
/// checkpoint, whose poses would not be finite either.
pub(crate) fn check_finite(path: &Path, name: &str, tensor: &Tensor) -> Result<()> {
    if all_finite(tensor)? {
        return Ok(());
    }
    let values = tensor.flatten_all()?.to_vec1::<f32>()?;
    let Some(at) = values.iter().position(|v| !v.is_finite()) else { return Ok(()) };
    let count = values.iter().filter(|v| !v.is_finite()).count();
    Err(Error::checkpoint(
        path,
        format!(
            "corrupt checkpoint: tensor `{name}` holds {count} value(s) that are not finite (the first: {}, at \
             index {at}); every weight must be a finite number",
            values[at]
        ),
    ))
}

/// Every tensor of a checkpoint's weights file, by name, on the CPU; a file that is not safetensors is a
/// corrupt checkpoint.
fn read_weights(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let map = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| Error::malformed(path, None, candle_message(&e)).in_checkpoint())?;
    Ok(map.into_iter().collect())
}

/// The weights file of a run's checkpoint `slot`.
pub fn weights_file(run: &RunDir, slot: Slot) -> Result<PathBuf> {
    weights_path(run.checkpoints(), slot, run.root())
}

/// The weights of a run's checkpoint `slot` as a name → tensor map (for comparisons and inspection).
pub fn checkpoint_weights(run: &RunDir, slot: Slot) -> Result<BTreeMap<String, Tensor>> {
    read_weights(&weights_file(run, slot)?)
}
