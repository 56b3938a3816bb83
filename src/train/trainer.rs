//! The training loop: epochs of seeded batches, the cascade loss, backward, Adam with the step schedule,
//! metrics.jsonl, validation choosing `best`, `last` checkpoints at epoch ends (and on request), exact
//! resume, Ctrl-C and NaN handling, a progress bar and a summary.

use crate::config::{DeviceSpec, LossKind, SplitConfig, TrainConfig};
use crate::data::{plan_epoch, BatchTensors, Loader, TrainingSet};
use crate::error::{Error, Result};
use crate::model::init::seeded_var_builder;
use crate::model::loss::{cascade_loss, model_points};
use crate::model::{stage_prefix, Cascade, Renderer};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::pretrained::load_torchvision;
use crate::train::checkpoint::{Progress, Slot};
use crate::train::rng::RngState;
use crate::train::run_dir::{MetricsRecord, RunDir, StageLoss, StageScore};
use crate::train::schedule::StepSchedule;
use crate::train::signal::StopFlag;
use crate::train::validate::Validator;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How a run is steered from outside.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Raised (by Ctrl-C) to write a checkpoint after the current step and stop.
    pub stop: StopFlag,
    /// Stop like Ctrl-C once this many optimizer steps (counted from the run's start) are done.
    pub max_steps: Option<u64>,
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// All epochs are done.
    Finished,
    /// A stop was requested (Ctrl-C).
    Interrupted,
    /// `max_steps` was reached.
    MaxSteps,
}

/// What `summary.json` records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Why the run ended.
    pub stopped: StopReason,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Optimizer steps taken since the run's start.
    pub steps: u64,
    /// Wall-clock seconds of this invocation.
    pub wall_s: f64,
    /// Training samples per second in this invocation.
    pub samples_per_s: f64,
    /// Share of the training time spent waiting for batches.
    pub data_wait_share: f64,
    /// The per-stage losses of the last logged window.
    pub last_loss: Vec<StageLoss>,
    /// The best validation score (or −epoch loss without validation).
    pub best_score: Option<f64>,
    /// The last validation: the initial pose's scores and each stage's.
    pub last_validation: Option<(StageScore, Vec<StageScore>)>,
    /// The `best` checkpoint's scores on `validation.test_split` (initial pose, each stage), if asked for.
    pub test: Option<(StageScore, Vec<StageScore>)>,
}

/// The candle device a config names.
pub fn device(spec: DeviceSpec) -> Result<Device> {
    match spec {
        DeviceSpec::Cpu => Ok(Device::Cpu),
        DeviceSpec::Cuda(n) => Device::new_cuda(n).map_err(|e| {
            Error::invalid(
                format!("device cuda:{n}"),
                format!("{e} (CUDA needs a build with --features cuda)"),
            )
        }),
    }
}

/// Loss means over the steps since the last log line.
#[derive(Default)]
struct Window {
    sums: Vec<StageLoss>,
    total: f64,
    steps: usize,
    samples: usize,
    started: Option<Instant>,
    waited: Duration,
}

impl Window {
    fn push(&mut self, stages: &[StageLoss], total: f64, samples: usize) {
        if self.sums.len() < stages.len() {
            self.sums.resize(stages.len(), StageLoss { gm: 0.0, gd: 0.0 });
        }
        for (s, v) in self.sums.iter_mut().zip(stages) {
            s.gm += v.gm;
            s.gd += v.gd;
        }
        self.total += total;
        self.steps += 1;
        self.samples += samples;
    }

    fn means(&self) -> Vec<StageLoss> {
        let n = self.steps.max(1) as f64;
        self.sums.iter().map(|s| StageLoss { gm: s.gm / n, gd: s.gd / n }).collect()
    }
}

/// Trains `config` in `run` (resuming from its `last` checkpoint when `resume`).
pub fn train(config: &TrainConfig, run: &RunDir, resume: bool, opts: &TrainOptions) -> Result<TrainSummary> {
    let started = Instant::now();
    let device = device(config.device()?)?;
    let seed = config.run.seed;
    let set = Arc::new(TrainingSet::open(&config.data, seed, config.validation.fraction)?);
    tracing::info!(
        "{} real instances ({} held out for validation), {} PBR, objects {:?}",
        set.train.len(),
        set.validation.len(),
        set.pbr.len(),
        set.objects()
    );
    let varmap = VarMap::new();
    let renderer =
        Renderer::new(&config.model, set.objects(), set.dataset(), &config.data.reference_dir, &device)?;
    let cascade = Cascade::new(
        seeded_var_builder(&varmap, seed, &device),
        &config.model,
        config.data.crop_size,
        renderer,
    )?;
    let points = match config.loss.kind {
        LossKind::Pm => Some(model_points(set.dataset(), set.objects(), 1000, &device)?),
        LossKind::Gm => None,
    };
    let mut vars: Vec<(String, candle_core::Var)> = lock(&varmap)?
        .iter()
        .filter(|(name, _)| !name.ends_with("running_mean") && !name.ends_with("running_var"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let o = &config.optim;
    let mut adam = Adam::new(vars, AdamConfig { lr: o.lr, beta1: o.beta1, beta2: o.beta2, eps: o.eps })?;
    let hash = config.result_hash();
    let (mut epoch, mut skip, mut step, mut best, mut carried) =
        (0usize, 0usize, 0u64, None, BTreeMap::new());
    if resume {
        let side = run.checkpoints().load(Slot::Last)?.ok_or_else(|| {
            Error::invalid(run.root().display().to_string(), "has no checkpoint to resume from".to_string())
        })?;
        if side.config_hash != hash {
            return Err(Error::invalid(
                run.checkpoints().sidecar_path(Slot::Last).display().to_string(),
                format!("was written by another config (hash {} vs {hash})", side.config_hash),
            ));
        }
        let mut vm = varmap.clone();
        vm.load(run.checkpoints().file_path(&side.weights))?;
        if let Some(opt) = &side.optimizer {
            adam.load(&run.checkpoints().file_path(opt))?;
        }
        let p = side.progress;
        (epoch, skip, step, best, carried) = (p.epoch, p.batch, p.step, p.best_score, p.metrics);
        if skip > 0 {
            let plans = plan_epoch(&set, &config.data, seed, epoch);
            if plans.get(skip - 1).map(|pl| &pl.rng_after) != Some(&p.rng) {
                return Err(Error::invalid(
                    run.root().display().to_string(),
                    "the training data changed since the checkpoint (the batch plan does not match)"
                        .to_string(),
                ));
            }
        }
        run.truncate_metrics_after(step)?;
        tracing::info!("resuming at epoch {epoch}, batch {skip}, step {step}");
    } else if let Some(path) = &config.model.pretrained {
        for i in 0..config.model.stages {
            load_torchvision(&varmap, &format!("{}.backbone.", stage_prefix(i)), path, cascade_stem(config))?;
        }
    }
    let validator = if set.validation.is_empty() { None } else { Some(Validator::new(&set, config)?) };
    let schedule = StepSchedule::from_config(o);
    let data_cfg = Arc::new(config.data.clone());
    let per_epoch = plan_epoch(&set, &config.data, seed, 0).len();
    let total = (o.epochs.saturating_sub(epoch) * per_epoch).saturating_sub(skip) as u64;
    let bar = crate::progress::bar(total, "train");
    let mut window = Window { started: Some(Instant::now()), ..Window::default() };
    let (mut trained_samples, mut train_time, mut waited_total) = (0usize, Duration::ZERO, Duration::ZERO);
    let mut last_loss = Vec::new();
    let mut last_validation = None;
    let mut rng_state = RngState::capture(&crate::train::rng::derived_rng(seed, &[]));
    let save_last = |epoch: usize,
                     batch: usize,
                     step: u64,
                     rng: &RngState,
                     best: Option<f64>,
                     metrics: &BTreeMap<String, f64>,
                     adam: &Adam| {
        let progress =
            Progress { epoch, batch, step, rng: rng.clone(), metrics: metrics.clone(), best_score: best };
        let weights = |p: &std::path::Path| varmap.save(p).map_err(Error::from);
        let optimizer = |p: &std::path::Path| adam.save(p);
        run.checkpoints().save(Slot::Last, &hash, progress, &weights, Some(&optimizer))
    };
    let mut stopped = StopReason::Finished;
    'epochs: while epoch < o.epochs {
        adam.set_lr(schedule.lr_at(epoch));
        let plans: Vec<_> = plan_epoch(&set, &config.data, seed, epoch).into_iter().skip(skip).collect();
        let mut loader = Loader::new(
            set.clone(),
            data_cfg.clone(),
            seed,
            plans,
            true,
            config.run.workers,
            config.run.prefetch,
        );
        window.waited = Duration::ZERO;
        let step_start = Instant::now();
        loop {
            if opts.max_steps.is_some_and(|m| step >= m) {
                stopped = StopReason::MaxSteps;
                break 'epochs;
            }
            let Some(batch) = loader.next_batch() else { break };
            let batch = batch?;
            let bt = BatchTensors::new(&batch.samples, &device)?;
            let out = cascade.forward(&bt, true)?;
            let loss = cascade_loss(&out, &bt, &config.loss, config.model.n_z, points.as_ref())?;
            let value = loss.value()?;
            if !value.is_finite() {
                let ids: Vec<String> =
                    batch.samples.iter().map(|s| format!("{}/{}/{}", s.scene_id, s.im_id, s.gt_id)).collect();
                let kept = match run.checkpoints().load(Slot::Last) {
                    Ok(Some(s)) => format!("the last good checkpoint (step {}) is kept", s.progress.step),
                    _ => "no checkpoint had been written yet".to_string(),
                };
                return Err(Error::invalid(
                    format!("training, epoch {epoch}, step {}", step + 1),
                    format!(
                        "the loss is {value} (batch of scene/image/gt {}); stopping: {kept}",
                        ids.join(" ")
                    ),
                ));
            }
            let grads = loss.total.backward()?;
            adam.step(&grads)?;
            step += 1;
            skip = batch.index + 1;
            rng_state = batch.rng_after.clone();
            *carried.entry("epoch_loss_sum".into()).or_insert(0.0) += value;
            *carried.entry("epoch_loss_steps".into()).or_insert(0.0) += 1.0;
            window.push(&loss.stages, value, batch.samples.len());
            trained_samples += batch.samples.len();
            bar.inc(1);
            if step % config.run.log_every as u64 == 0 {
                let elapsed = window.started.map(|s| s.elapsed()).unwrap_or_default().as_secs_f64().max(1e-9);
                let waited = loader.waited().saturating_sub(window.waited);
                last_loss = window.means();
                run.append_metrics(&MetricsRecord::Train {
                    epoch,
                    step,
                    lr: adam.lr(),
                    loss: window.total / window.steps.max(1) as f64,
                    stages: last_loss.clone(),
                    samples_per_s: window.samples as f64 / elapsed,
                    data_wait: (waited.as_secs_f64() / elapsed).min(1.0),
                })?;
                bar.set_message(format!(
                    "epoch {}/{} loss {:.4} {:.1} samples/s",
                    epoch + 1,
                    o.epochs,
                    window.total / window.steps.max(1) as f64,
                    window.samples as f64 / elapsed
                ));
                window =
                    Window { started: Some(Instant::now()), waited: loader.waited(), ..Window::default() };
            }
            let stop = if opts.stop.is_set() {
                Some(StopReason::Interrupted)
            } else if opts.max_steps.is_some_and(|m| step >= m) {
                Some(StopReason::MaxSteps)
            } else {
                None
            };
            let periodic =
                config.run.checkpoint_every_steps > 0 && step % config.run.checkpoint_every_steps as u64 == 0;
            if stop.is_some() || periodic {
                save_last(epoch, skip, step, &rng_state, best, &carried, &adam)?;
            }
            if let Some(reason) = stop {
                stopped = reason;
                train_time += step_start.elapsed();
                waited_total += loader.waited();
                break 'epochs;
            }
        }
        train_time += step_start.elapsed();
        waited_total += loader.waited();
        drop(loader);
        let epoch_loss = carried.get("epoch_loss_sum").copied().unwrap_or(0.0)
            / carried.get("epoch_loss_steps").copied().unwrap_or(1.0).max(1.0);
        carried.insert("train_loss".into(), epoch_loss);
        carried.remove("epoch_loss_sum");
        carried.remove("epoch_loss_steps");
        let validate_now = (epoch + 1) % config.validation.every_epochs == 0 || epoch + 1 == o.epochs;
        let score = match (&validator, validate_now) {
            (Some(v), true) => {
                let (initial, stages) = v.run(&cascade, &set, config, &device)?;
                let last = stages.last().cloned().unwrap_or_else(|| initial.clone());
                let score = last.add_01d + last.proj2d_5px;
                tracing::info!(
                    "epoch {}: validation ADD(-S)@0.1d {:.3} Proj2D@5px {:.3} RE {:.2}° TE {:.1} mm (initial {:.3} {:.3} {:.2}° {:.1} mm)",
                    epoch + 1, last.add_01d, last.proj2d_5px, last.re_deg, last.te_mm,
                    initial.add_01d, initial.proj2d_5px, initial.re_deg, initial.te_mm
                );
                run.append_metrics(&MetricsRecord::Validation {
                    epoch,
                    step,
                    initial: initial.clone(),
                    stages: stages.clone(),
                    score,
                })?;
                carried.insert("val_add_01d".into(), last.add_01d);
                carried.insert("val_proj2d_5px".into(), last.proj2d_5px);
                last_validation = Some((initial, stages));
                Some(score)
            }
            (None, _) => Some(-epoch_loss),
            (Some(_), false) => None,
        };
        if let Some(score) = score {
            if best.is_none_or(|b| score > b) {
                best = Some(score);
                let progress = Progress {
                    epoch: epoch + 1,
                    batch: 0,
                    step,
                    rng: rng_state.clone(),
                    metrics: carried.clone(),
                    best_score: best,
                };
                let weights = |p: &std::path::Path| varmap.save(p).map_err(Error::from);
                run.checkpoints().save(Slot::Best, &hash, progress, &weights, None)?;
            }
        }
        epoch += 1;
        skip = 0;
        save_last(epoch, 0, step, &rng_state, best, &carried, &adam)?;
        if validate_now {
            crate::plot::write_loss_curve(&run.read_metrics()?, &run.plot_path())?;
        }
    }
    bar.finish_and_clear();
    crate::plot::write_loss_curve(&run.read_metrics()?, &run.plot_path())?;
    let test = match &config.validation.test_split {
        Some(split) => {
            let sc = SplitConfig { split: split.clone(), root: None, lists: Vec::new() };
            let test_set = Arc::new(TrainingSet::open_for_evaluation(&config.data, &sc)?);
            let best_cascade = load_cascade(config, &test_set, run, Slot::Best, &device)?;
            let scores = Validator::new(&test_set, config)?.run(&best_cascade, &test_set, config, &device)?;
            tracing::info!(
                "{} instances of split {split} scored with the best checkpoint",
                test_set.validation.len()
            );
            Some(scores)
        }
        None => None,
    };
    let train_s = train_time.as_secs_f64().max(1e-9);
    let summary = TrainSummary {
        stopped,
        epochs_done: epoch,
        steps: step,
        wall_s: started.elapsed().as_secs_f64(),
        samples_per_s: trained_samples as f64 / train_s,
        data_wait_share: waited_total.as_secs_f64() / train_s,
        last_loss: if last_loss.is_empty() { window.means() } else { last_loss },
        best_score: best,
        last_validation,
        test,
    };
    crate::fsutil::write_json_atomic(&run.summary_path(), &summary)?;
    Ok(summary)
}

fn cascade_stem(config: &TrainConfig) -> crate::nn::resnet::Stem {
    crate::model::resnet_config(&config.model).stem
}

fn lock(
    varmap: &VarMap,
) -> Result<std::sync::MutexGuard<'_, std::collections::HashMap<String, candle_core::Var>>> {
    varmap.data().lock().map_err(|_| Error::invalid("variables", "lock poisoned".to_string()))
}

/// The cascade of `config` with the weights of a run's checkpoint `slot`, for the objects of `set`.
pub fn load_cascade(
    config: &TrainConfig,
    set: &TrainingSet,
    run: &RunDir,
    slot: Slot,
    device: &Device,
) -> Result<Cascade> {
    let side = run.checkpoints().load(slot)?.ok_or_else(|| {
        Error::invalid(run.root().display().to_string(), format!("has no `{}` checkpoint", slot.name()))
    })?;
    let mut varmap = VarMap::new();
    let renderer =
        Renderer::new(&config.model, set.objects(), set.dataset(), &config.data.reference_dir, device)?;
    let cascade = Cascade::new(
        seeded_var_builder(&varmap, config.run.seed, device),
        &config.model,
        config.data.crop_size,
        renderer,
    )?;
    varmap.load(run.checkpoints().file_path(&side.weights))?;
    Ok(cascade)
}

/// The weights of a run's checkpoint as a name → tensor map (for comparisons and inspection).
pub fn checkpoint_weights(run: &RunDir, slot: Slot) -> Result<BTreeMap<String, Tensor>> {
    let side = run.checkpoints().load(slot)?.ok_or_else(|| {
        Error::invalid(run.root().display().to_string(), format!("has no `{}` checkpoint", slot.name()))
    })?;
    let path = run.checkpoints().file_path(&side.weights);
    let map = candle_core::safetensors::load(&path, &Device::Cpu)
        .map_err(|e| Error::Safetensors { path: path.clone(), msg: e.to_string() })?;
    Ok(map.into_iter().collect())
}
