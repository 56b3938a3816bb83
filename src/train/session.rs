//! What a run trains with, built once: the device, the training set, the seeded cascade, Adam and the
//! validator; and [`Session`]'s writing of the `last` and `best` checkpoints and its restoring of `last`.

use super::schedule::StepSchedule;
use super::validate::Validator;
use crate::backend::memory::check_fits_on;
use crate::backend::vars_bytes;
use crate::config::{
    check_memory, estimate_step_bytes, step_size_keys, BatchKind, DataConfig, LossKind, SplitConfig,
    TrainConfig,
};
use crate::data::{check_training_images, plan_epoch, TrainingSet};
use crate::error::{Error, Result, MAX_LISTED_PROBLEMS};
use crate::model::init::seeded_var_builder;
use crate::model::loss::model_points;
use crate::model::{resnet_config, stage_prefix, Cascade, LossSymmetries, Renderer};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::pretrained::load_torchvision;
use crate::run::checkpoint::{write_varmap, Progress, RunningMetrics, Sidecar, Slot};
use crate::run::load::load_checked;
use crate::run::run_dir::RunDir;
use crate::util::memory::format_bytes;
use crate::util::progress::{note, warn_note};
use crate::util::rng::{derived_rng, RngState};
use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use std::sync::Arc;

/// Everything one run of `train` works with.
pub(super) struct Session<'a> {
    pub config: &'a TrainConfig,
    pub run: &'a RunDir,
    pub device: Device,
    pub set: Arc<TrainingSet>,
    pub data_config: Arc<DataConfig>,
    pub cascade: Cascade,
    pub points: Option<Tensor>,
    pub symmetries: LossSymmetries,
    pub adam: Adam,
    pub schedule: StepSchedule,
    pub validator: Option<Validator>,
    /// The `validation.test_split` instances, opened and checked at the start, scored when the run ends.
    pub test_set: Option<Arc<TrainingSet>>,
    varmap: VarMap,
    hash: String,
}

impl<'a> Session<'a> {
    /// Opens the data, builds the cascade with seeded weights, Adam over its trainable variables (names
    /// sorted; BatchNorm's running statistics are not trained) and the validator.
    pub fn new(config: &'a TrainConfig, run: &'a RunDir) -> Result<Self> {
        let device = crate::backend::device(config.device()?, "run.device")?;
        crate::backend::allow_tf32(config.run.tf32);
        if config.run.tf32 && !crate::backend::has_tf32(&device) {
            note("run.tf32 has no effect on the CPU: its f32 GEMMs stay f32");
        }
        let o = &config.optim;
        let late: Vec<usize> = o.lr_drops.iter().copied().filter(|&d| d >= o.epochs).collect();
        if !late.is_empty() {
            warn_note(&format!(
                "optim.lr_drops {late:?} lie at or past optim.epochs = {} (epochs count from 0): the learning \
                 rate does not drop there",
                o.epochs
            ));
        }
        check_memory(config, |key, what, bytes| check_fits_on(&device, key, what, bytes))?;
        let seed = config.run.seed;
        let set = Arc::new(TrainingSet::open(&config.data, seed, config.validation.fraction)?);
        tracing::info!(
            "{} real instances ({} held out for validation), {} PBR, objects {:?}",
            set.train.len(),
            set.validation.len(),
            set.pbr.len(),
            set.objects()
        );
        let mut checks = vec![check_training_images(&set, &config.data)];
        let test_set = match &config.validation.test_split {
            Some(split) => {
                let sc = SplitConfig { split: split.clone(), ..SplitConfig::default() };
                let test = Arc::new(TrainingSet::open_for_evaluation(&config.data, &sc)?);
                checks.push(check_training_images(&test, &config.data));
                Some(test)
            }
            None => None,
        };
        let (mut images, mut seconds, mut failed) = (0, 0.0, Vec::new());
        for check in checks {
            match check {
                Ok(report) => (images, seconds) = (images + report.images, seconds + report.seconds),
                Err(e) => failed.push(e),
            }
        }
        if failed.is_empty() {
            note(&format!("pre-flight: {images} images checked in {seconds:.2} s"));
        }
        // The references are checked even where the images failed, so that the pre-flight reports both.
        let renderer = Renderer::new(
            &config.model,
            set.objects(),
            set.dataset(),
            &config.data.reference_dir,
            config.data.crop_size,
            &device,
        );
        let renderer = match renderer {
            Ok(renderer) if failed.is_empty() => renderer,
            Ok(_) => return Err(reported_together(failed)),
            Err(e) => return Err(reported_together(failed.into_iter().chain([e]).collect())),
        };
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, &device);
        let cascade = Cascade::new(vb, &config.model, config.data.crop_size, renderer)?;
        let points = match config.loss.kind {
            LossKind::Pm => Some(model_points(set.dataset(), set.objects(), 1000, &device)?),
            LossKind::Gm => None,
        };
        let symmetries = LossSymmetries::new(set.dataset(), set.objects(), &config.data, &config.loss)?;
        let o = &config.optim;
        let trained = trainable(&varmap)?;
        let resident = Resident {
            weights: vars_bytes(&varmap.all_vars()),
            trained: vars_bytes(trained.iter().map(|(_, v)| v)),
            references: cascade.reference_bytes(),
        };
        resident.check(config, |key, what, bytes| check_fits_on(&device, key, what, bytes))?;
        let adam = Adam::new(trained, AdamConfig { lr: o.lr, beta1: o.beta1, beta2: o.beta2, eps: o.eps })?;
        let validator = if set.validation.is_empty() {
            warn_note(&without_validation(config.validation.fraction));
            None
        } else {
            Some(Validator::new(&set, config)?)
        };
        Ok(Session {
            config,
            run,
            device,
            data_config: Arc::new(config.data.clone()),
            set,
            cascade,
            points,
            symmetries,
            adam,
            schedule: StepSchedule::from_config(o),
            validator,
            test_set,
            varmap,
            hash: config.with_absolute_paths()?.result_hash(),
        })
    }

    /// The state of a new run: the ImageNet weights loaded when the config names them, `metrics.jsonl`
    /// emptied.
    pub fn start(&self) -> Result<Progress> {
        self.run.keep_metrics_until(0, 0)?;
        if let Some(path) = &self.config.model.pretrained {
            let stem = resnet_config(&self.config.model).stem;
            for i in 0..self.config.model.stages {
                load_torchvision(&self.varmap, &format!("{}.backbone.", stage_prefix(i)), path, stem)?;
            }
        }
        Ok(Progress {
            epoch: 0,
            batch: 0,
            step: 0,
            rng: RngState::capture(&derived_rng(self.config.run.seed, &[])),
            metrics: RunningMetrics::default(),
            best_score: None,
        })
    }

    /// The state of the `last` checkpoint `side` (read by [`verified_last`]), with the weights and Adam's
    /// moments loaded; refuses a checkpoint whose batch plan no longer matches the data.
    pub fn restore(&mut self, side: Sidecar) -> Result<Progress> {
        let checkpoints = self.run.checkpoints();
        load_checked(&self.varmap, &checkpoints.file_path(&side.weights), self.config, &self.device)?;
        if let Some(opt) = &side.optimizer {
            self.adam.load(&checkpoints.file_path(opt)).map_err(Error::in_checkpoint)?;
        }
        let p = side.progress;
        if p.batch > 0 {
            let plans = plan_epoch(&self.set, &self.config.data, self.config.run.seed, p.epoch);
            if plans.get(p.batch - 1).map(|pl| &pl.rng_after) != Some(&p.rng) {
                return Err(Error::checkpoint(
                    self.run.root(),
                    "the training data changed since the checkpoint (the batch plan does not match)",
                ));
            }
        }
        self.run.keep_metrics_until(p.step, p.epoch)?;
        tracing::info!("resuming at epoch {}, batch {}, step {}", p.epoch, p.batch, p.step);
        Ok(p)
    }

    /// The number of batches in an epoch.
    pub fn batches_per_epoch(&self) -> usize {
        plan_epoch(&self.set, &self.config.data, self.config.run.seed, 0).len()
    }

    /// Writes the `last` checkpoint of `state`: weights, Adam's state and the progress.
    pub fn save_last(&self, state: &Progress) -> Result<()> {
        let weights = |p: &std::path::Path| write_varmap(&self.varmap, p);
        let optimizer = |p: &std::path::Path| self.adam.save(p);
        self.run.checkpoints().save(Slot::Last, &self.hash, state.clone(), &weights, Some(&optimizer))?;
        Ok(())
    }

    /// Writes the `best` checkpoint of `state`: the weights and the progress.
    pub fn save_best(&self, state: &Progress) -> Result<()> {
        let weights = |p: &std::path::Path| write_varmap(&self.varmap, p);
        self.run.checkpoints().save(Slot::Best, &self.hash, state.clone(), &weights, None)?;
        Ok(())
    }
}

/// The failed checks of a pre-flight as one error: a single one as it is, several as one list of every
/// problem they found (each check's own list flattened into it).
fn reported_together(failed: Vec<Error>) -> Error {
    let failed = match <[Error; 1]>::try_from(failed) {
        Ok([one]) => return one,
        Err(several) => several,
    };
    let (mut problems, mut total) = (Vec::new(), 0);
    for e in failed {
        match e {
            Error::Problems { problems: listed, total: found, .. } => {
                total += found;
                problems.extend(listed);
            }
            one => {
                total += 1;
                problems.push(one);
            }
        }
    }
    problems.truncate(MAX_LISTED_PROBLEMS);
    Error::Problems { what: "the pre-flight".into(), problems, total }
}

/// What a run without validation instances (with `validation.fraction` = `fraction`) ranks `best` by, and
/// how to rank it by validation.
fn without_validation(fraction: f64) -> String {
    let why = if fraction == 0.0 {
        "validation.fraction = 0 holds out no image".to_string()
    } else {
        format!("validation.fraction = {fraction} holds out no image (the real training data have one)")
    };
    format!(
        "{why}: `best` is the epoch with the lowest mean training loss (no validation runs); set \
         validation.fraction (e.g. 0.1, over at least two images) to choose `best` by validation ADD(-S)@0.1d \
         + Proj2D@5px"
    )
}

/// The `last` checkpoint of `run` with its files' sizes and hashes verified, and written by `config`: checked
/// before the data are opened, so that a resume from a corrupt, incomplete or foreign checkpoint fails at once.
pub(super) fn verified_last(run: &RunDir, config: &TrainConfig) -> Result<Sidecar> {
    let checkpoints = run.checkpoints();
    let side = checkpoints
        .load(Slot::Last)?
        .ok_or_else(|| Error::checkpoint(run.root(), "has no checkpoint to resume from"))?;
    let hash = config.with_absolute_paths()?.result_hash();
    if side.config_hash != hash {
        return Err(Error::checkpoint(
            checkpoints.sidecar_path(Slot::Last),
            format!("was written by another config (hash {} vs {hash})", side.config_hash),
        ));
    }
    Ok(side)
}

/// The trainable variables of `varmap`, sorted by name (BatchNorm's running statistics left out).
fn trainable(varmap: &VarMap) -> Result<Vec<(String, Var)>> {
    let data = varmap.data().lock().map_err(|_| Error::argument("variables", "lock poisoned"))?;
    let mut vars: Vec<(String, Var)> = data
        .iter()
        .filter(|(name, _)| !name.ends_with("running_mean") && !name.ends_with("running_var"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(vars)
}

/// Bytes a run holds for its whole length besides a step's activations.
struct Resident {
    /// Every variable of the cascade (BatchNorm's running statistics included).
    weights: u64,
    /// The trained variables, which also have a gradient and Adam's two moments.
    trained: u64,
    /// The stacked reference volumes (0 with the mesh renderer).
    references: u64,
}

impl Resident {
    /// Logs the memory of a training step and of what the run holds, and checks their sum with
    /// `fits(key, what, bytes)` (against the device's memory: [`check_fits_on`]).
    fn check(&self, config: &TrainConfig, fits: impl Fn(&str, &str, u64) -> Result<()>) -> Result<()> {
        let state = 3 * self.trained;
        let step = estimate_step_bytes(
            &config.model,
            config.data.crop_size,
            config.batch_size(),
            BatchKind::Training,
        );
        note(&format!(
            "memory: a step needs about {} (estimated) beside {} of weights, {} of their gradients and Adam's \
             moments and {} of reference volumes",
            format_bytes(step),
            format_bytes(self.weights),
            format_bytes(state),
            format_bytes(self.references)
        ));
        let what =
            "a training step beside the weights, their gradients, Adam's moments and the reference volumes";
        fits(&step_size_keys(config), what, step + self.weights + state + self.references)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::memory::check_fits_within;

    #[test]
    fn a_step_is_checked_beside_the_weights_three_copies_of_the_trained_ones_and_the_references() {
        let config = TrainConfig::default();
        let step = estimate_step_bytes(
            &config.model,
            config.data.crop_size,
            config.batch_size(),
            BatchKind::Training,
        );
        let resident = Resident { weights: 1000, trained: 900, references: 50 };
        let total = step + 1000 + 3 * 900 + 50;
        let fits = |total| {
            move |key: &str, what: &str, bytes| check_fits_within(key, what, bytes, Some(total), "a GPU")
        };
        resident.check(&config, fits(total)).expect("exactly the sum fits");
        let err = resident.check(&config, fits(total - 1)).expect_err("a byte less does not").to_string();
        assert!(err.contains(&step_size_keys(&config)) && err.contains("beside the weights"), "{err}");
    }
}
