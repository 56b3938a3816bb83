//! Loading trained models for inference: the models of one or more runs or checkpoints, each for its own
//! objects, on one device, as one [`RefinerSet`], with the batch size checked against its bound and the
//! device's memory before any image is read.

use super::refiner_set::RefinerSet;
use super::trained::TrainedRefiner;
use crate::bop::Dataset;
use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::run::checkpoint::Slot;
use crate::run::load::{ModelSource, TrainedCascade};
use crate::util::progress::note;
use candle_core::Device;
use std::path::{Path, PathBuf};

/// The most crops one forward pass of inference takes (`--batch-size`), as `validation.batch_size` is bounded
/// for training.
pub const MAX_BATCH_SIZE: usize = 4096;

/// The flag that sets the crops per forward pass of `eval --run` and `predict`, which the batch size's errors
/// name.
pub const BATCH_SIZE_FLAG: &str = "--batch-size";

/// Refuses a batch of `crops` crops outside 1 to [`MAX_BATCH_SIZE`], naming [`BATCH_SIZE_FLAG`].
pub fn check_batch_size(crops: usize) -> Result<()> {
    if (1..=MAX_BATCH_SIZE).contains(&crops) {
        Ok(())
    } else {
        Err(Error::config(BATCH_SIZE_FLAG, format!("{crops}; expected 1 to {MAX_BATCH_SIZE}")))
    }
}

/// Where a trained model is and the files it renders with.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFiles {
    /// The run folder or checkpoint.
    pub source: ModelSource,
    /// The BOP dataset it was trained on (its `models/`, for the radii and meshes) [default: the config's
    /// `data.root`]; read by [`super::PoseEstimator::open`], while [`load_refiner_set`] takes its caller's.
    pub dataset: Option<PathBuf>,
    /// The reference features [default: the config's `data.reference_dir`].
    pub references: Option<PathBuf>,
}

impl ModelFiles {
    /// The `best` checkpoint of a run folder, with the data its config names.
    pub fn run(dir: impl AsRef<Path>) -> Self {
        Self::of(ModelSource::Run { dir: dir.as_ref().to_path_buf(), slot: Slot::Best })
    }

    /// The model of `source`, with the data its config names.
    pub fn of(source: ModelSource) -> Self {
        ModelFiles { source, dataset: None, references: None }
    }

    /// How messages name the model: its run folder or checkpoint file.
    pub fn name(&self) -> &Path {
        match &self.source {
            ModelSource::Run { dir, .. } => dir,
            ModelSource::Checkpoint { file, .. } => file,
        }
    }

    /// Its config (with `references` in place of its reference folder) and weights file.
    fn resolve(&self) -> Result<(TrainConfig, PathBuf)> {
        let (mut config, weights) = self.source.resolve()?;
        if let Some(dir) = &self.references {
            config.data.reference_dir = dir.clone();
        }
        Ok((config, weights))
    }
}

/// Why [`load_refiner_set`] failed: one model did not load (named), or the models do not go together or
/// do not fit the batch.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The model of `model` (its run folder or checkpoint file) did not load.
    #[error("loading the model of {}", model.display())]
    Model {
        /// The run folder or checkpoint file.
        model: PathBuf,
        /// Why.
        #[source]
        source: Error,
    },
    /// The batch size is out of bounds, the models overlap or crop differently, or the batch does not fit
    /// beside them on the device.
    #[error("{0}")]
    Set(#[source] Error),
}

impl From<LoadError> for Error {
    /// The error itself, without the model's name.
    fn from(e: LoadError) -> Error {
        match e {
            LoadError::Model { source, .. } | LoadError::Set(source) => source,
        }
    }
}

/// Loads the models of `files` on `device`, reading their objects from `dataset`, into one set (each model
/// refines its own objects, as LINEMOD's one run per object), after checking `batch_size` against
/// [`MAX_BATCH_SIZE`] and then that a batch of that many crops fits on `device` beside every model
/// (`RefinerSet::check_fits`); with several models, notes each one's objects.
pub fn load_refiner_set(
    files: &[ModelFiles],
    dataset: &Dataset,
    device: &Device,
    batch_size: usize,
) -> std::result::Result<RefinerSet<TrainedRefiner>, LoadError> {
    check_batch_size(batch_size).map_err(LoadError::Set)?;
    let mut resolved = Vec::with_capacity(files.len());
    for f in files {
        let (config, weights) = f.resolve().map_err(|source| named(f, source))?;
        resolved.push((f, config, weights));
    }
    let models = load_resolved(resolved, dataset, device)?;
    if models.len() > 1 {
        for (name, model) in &models {
            note(&format!("{}: objects {:?}", name.display(), model.model().objects));
        }
    }
    let set = RefinerSet::new(models).map_err(LoadError::Set)?;
    set.check_fits(batch_size, device).map_err(LoadError::Set)?;
    Ok(set)
}

/// The models of `files` on `device`, each named by its run folder or checkpoint file, and the dataset they
/// read their objects from (the first's `dataset`, else the first model's `data.root`).
pub(super) fn load_models(
    files: &[ModelFiles],
    device: &Device,
) -> Result<(Vec<(PathBuf, TrainedRefiner)>, Dataset)> {
    let resolved = files.iter().map(|f| Ok((f, f.resolve()?))).collect::<Result<Vec<_>>>()?;
    let Some((first, (config, _))) = resolved.first() else {
        return Err(Error::argument("PoseEstimator::open_set", "needs at least one model"));
    };
    let dataset = Dataset::open(first.dataset.as_ref().unwrap_or(&config.data.root))?;
    let resolved = resolved.into_iter().map(|(f, (config, weights))| (f, config, weights)).collect();
    Ok((load_resolved(resolved, &dataset, device)?, dataset))
}

/// Builds each resolved model on `device` with the objects of `dataset`, named by its run folder or
/// checkpoint file.
fn load_resolved(
    resolved: Vec<(&ModelFiles, TrainConfig, PathBuf)>,
    dataset: &Dataset,
    device: &Device,
) -> std::result::Result<Vec<(PathBuf, TrainedRefiner)>, LoadError> {
    resolved
        .into_iter()
        .map(|(f, config, weights)| {
            let model = TrainedCascade::load(config, &weights, dataset, device).map_err(|e| named(f, e))?;
            Ok((f.name().to_path_buf(), TrainedRefiner::new(model, device)))
        })
        .collect()
}

/// `source` as the error of the model of `f`.
fn named(f: &ModelFiles, source: Error) -> LoadError {
    LoadError::Model { model: f.name().to_path_buf(), source }
}
