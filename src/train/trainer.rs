//! A training run from start (or resume) to summary: epochs of steps, validation after the epochs the
//! policy names, `best` and `last` checkpoints, the loss curve, the test split scored with `best`, and
//! `summary.json`.

use super::epoch::{run_epoch, StepLog};
use super::policy::{epoch_score, is_new_best, validates_after};
use super::session::{verified_last, Session};
use super::signal::what_an_exit_keeps;
use super::validate::Validator;
use crate::backend::memory::name_sizes_on_out_of_memory;
use crate::config::{validation_size_keys, TrainConfig};
use crate::data::{SymmetricSet, TrainingSet};
use crate::error::Result;
use crate::model::loss::StageLoss;
use crate::run::checkpoint::{Progress, Sidecar, Slot};
use crate::run::load::{weights_file, TrainedCascade};
use crate::run::loss_curve::write_loss_curve;
use crate::run::run_dir::{MetricsRecord, RunDir, StageScore};
use crate::util::progress::{note, warn_note};
use crate::util::signal::StopFlag;
use candle_core::Device;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// How a run is steered from outside.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Raised (by Ctrl-C) to write a checkpoint after the current step and stop; told the run, whose
    /// `last` checkpoint a Ctrl-C that exits at once names.
    pub stop: StopFlag,
    /// Stop like Ctrl-C once this many optimizer steps (counted from the run's start) are done.
    pub max_steps: Option<u64>,
    /// Told after each optimizer step and the checkpoint it may have written.
    pub after_step: Option<StepHook>,
}

/// A function called with the number of optimizer steps taken so far, after each step.
#[derive(Clone)]
pub struct StepHook(pub Arc<dyn Fn(u64) + Send + Sync>);

impl std::fmt::Debug for StepHook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StepHook")
    }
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

/// The scores of the initial pose and of each stage.
pub type Scores = (StageScore, Vec<StageScore>);

/// What `summary.json` records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Why the run ended.
    pub stopped: StopReason,
    /// Epochs completed, their end-of-epoch work (validation, `best`, `last`) included.
    pub epochs_done: usize,
    /// Batches trained of the next epoch (the 1-based epoch `epochs_done + 1`), 0 when the run stopped between
    /// epochs. All of them (`batches_per_epoch`) when it stopped after an epoch's last batch: that epoch's
    /// end-of-epoch work then runs when the run resumes.
    #[serde(default)]
    pub epoch_batches: usize,
    /// Batches in an epoch; 0 where unknown (a summary from before the field, or that of a resume that trained
    /// nothing, built from its checkpoint).
    #[serde(default)]
    pub batches_per_epoch: usize,
    /// Optimizer steps taken since the run's start.
    pub steps: u64,
    /// Wall-clock seconds of this invocation (with the earlier one's, where this one trained no step).
    pub wall_s: f64,
    /// Training samples per second in this invocation (the earlier one's, where this one trained no step).
    pub samples_per_s: f64,
    /// Share of the training time spent waiting for batches.
    pub data_wait_share: f64,
    /// The per-stage losses of the last window `metrics.jsonl` logged.
    pub last_loss: Vec<StageLoss>,
    /// The best validation score (or −epoch loss without validation).
    pub best_score: Option<f64>,
    /// The last validation `metrics.jsonl` logged: the initial pose's scores and each stage's.
    pub last_validation: Option<Scores>,
    /// The `best` checkpoint's scores on `validation.test_split` (initial pose, each stage), if asked for.
    pub test: Option<Scores>,
    /// The trained objects that validation and the test table score as symmetric (ADD-S, symmetry-aware RE
    /// and TE) and the loss trains so (with `loss.symmetric = auto`); `None` in summaries from before it
    /// was recorded, and in that of a resume that trains nothing, built from its checkpoint.
    #[serde(default)]
    pub symmetric: Option<SymmetricSet>,
}

/// Trains `config` in `run` (resuming from its `last` checkpoint when `resume`).
pub fn train(config: &TrainConfig, run: &RunDir, resume: bool, opts: &TrainOptions) -> Result<TrainSummary> {
    config.check_trainable()?;
    let kept = run.clone();
    opts.stop.set_default_exit_note(move || what_an_exit_keeps(Some(&kept)));
    let started = Instant::now();
    let last = if resume { Some(verified_last(run, config)?) } else { None };
    if let (Some(side), Some(max)) = (&last, opts.max_steps) {
        if side.progress.step >= max {
            return Ok(untrained(run, side, max));
        }
    }
    let mut session = Session::new(config, run)?;
    let mut state = match last {
        Some(side) => session.restore(side)?,
        None => session.start()?,
    };
    let (epochs, per_epoch) = (config.optim.epochs, session.batches_per_epoch());
    let total = (epochs.saturating_sub(state.epoch) * per_epoch).saturating_sub(state.batch) as u64;
    let mut log = StepLog::new(crate::util::progress::quiet_bar(total, "train"));
    if !crate::util::progress::is_terminal() {
        log.bar().println(&format!(
            "{total} steps to go: epochs {} to {epochs} of {per_epoch} batches, from step {}",
            state.epoch + 1,
            state.step
        ));
    }
    let mut last_validation = None;
    let mut stopped = StopReason::Finished;
    let watch = opts.stop.watch();
    while state.epoch < epochs {
        if let Some(reason) = run_epoch(&mut session, &mut state, opts, &mut log)? {
            stopped = reason;
            break;
        }
        if let Some(scores) = end_epoch(&session, &mut state, &log)? {
            last_validation = Some(scores);
        }
    }
    drop(watch);
    log.bar().set_message(format!(
        "step {} epoch {}/{epochs}",
        state.step,
        state.epoch.min(epochs.saturating_sub(1)) + 1
    ));
    log.bar().finish_and_clear();
    let records = run.read_metrics()?;
    if !records.is_empty() {
        write_loss_curve(&records, &run.plot_path())?;
    }
    let test = match (&session.test_set, stopped) {
        (Some(set), StopReason::Finished) => Some(score_test_split(config, run, set, &session)?),
        _ => None,
    };
    let train_s = log.train_time.as_secs_f64().max(1e-9);
    // A process that trained no step (a resume at the end) keeps the throughput the run's earlier one
    // measured; the losses and validation come from metrics.jsonl, the same however the run was cut.
    let earlier =
        crate::util::fs::read_json::<TrainSummary>(&run.summary_path()).ok().filter(|_| log.samples == 0);
    let (samples_per_s, data_wait_share) = match &earlier {
        Some(e) => (e.samples_per_s, e.data_wait_share),
        None => (log.samples as f64 / train_s, log.waited.as_secs_f64() / train_s),
    };
    let summary = TrainSummary {
        stopped,
        epochs_done: state.epoch,
        epoch_batches: state.batch,
        batches_per_epoch: per_epoch,
        steps: state.step,
        wall_s: started.elapsed().as_secs_f64() + earlier.map_or(0.0, |e| e.wall_s),
        samples_per_s,
        data_wait_share,
        last_loss: last_logged_loss(&records).unwrap_or_else(|| state.metrics.window.means().1),
        best_score: state.best_score,
        last_validation: last_validation.or_else(|| last_logged_validation(&records)),
        test,
        symmetric: Some(session.set.symmetric(&config.data)?),
    };
    crate::util::fs::write_json_atomic(&run.summary_path(), &summary)?;
    Ok(summary)
}

/// The per-stage losses of the last training window `metrics.jsonl` logged.
fn last_logged_loss(records: &[MetricsRecord]) -> Option<Vec<StageLoss>> {
    records.iter().rev().find_map(|r| match r {
        MetricsRecord::Train { stages, .. } => Some(stages.clone()),
        MetricsRecord::Validation { .. } => None,
    })
}

/// The scores of the last validation `metrics.jsonl` logged.
fn last_logged_validation(records: &[MetricsRecord]) -> Option<Scores> {
    records.iter().rev().find_map(|r| match r {
        MetricsRecord::Validation { initial, stages, .. } => Some((initial.clone(), stages.clone())),
        MetricsRecord::Train { .. } => None,
    })
}

/// The summary of a resumed run whose `last` checkpoint `side` is at or past `max_steps`: it trains nothing
/// and writes nothing, so its `summary.json` stays as it is and is returned when it records that checkpoint's
/// step; else the checkpoint's progress, with no time spent (its `batches_per_epoch` unknown, 0).
fn untrained(run: &RunDir, side: &Sidecar, max_steps: u64) -> TrainSummary {
    let p = &side.progress;
    warn_note(&format!(
        "the last checkpoint is at step {}, at or past --max-steps {max_steps}: nothing to train; the run's \
         files, summary.json too, are left as they are",
        p.step
    ));
    match crate::util::fs::read_json::<TrainSummary>(&run.summary_path()) {
        Ok(stored) if stored.steps == p.step => stored,
        _ => TrainSummary {
            stopped: StopReason::MaxSteps,
            epochs_done: p.epoch,
            epoch_batches: p.batch,
            batches_per_epoch: 0,
            steps: p.step,
            wall_s: 0.0,
            samples_per_s: 0.0,
            data_wait_share: 0.0,
            last_loss: p.metrics.window.means().1,
            best_score: p.best_score,
            last_validation: None,
            test: None,
            symmetric: None,
        },
    }
}

/// Closes epoch `state.epoch`: its training loss, validation when the policy says so, a new `best` when
/// the score improves, then `last` at the start of the next epoch and the loss curve after a validation.
/// Returns the validation's scores when it ran.
fn end_epoch(s: &Session, state: &mut Progress, log: &StepLog) -> Result<Option<Scores>> {
    let (config, epoch) = (s.config, state.epoch);
    let epoch_loss = state.metrics.end_epoch();
    let validate_now = validates_after(epoch, config.validation.every_epochs, config.optim.epochs);
    let validation = match (&s.validator, validate_now) {
        (Some(v), true) => Some(validate(s, v, state)?),
        _ => None,
    };
    let mut line = format!(
        "epoch {}/{} done at step {}: mean loss {epoch_loss:.4}",
        epoch + 1,
        config.optim.epochs,
        state.step
    );
    if let Some((initial, stages)) = &validation {
        let last = stages.last().unwrap_or(initial);
        line.push_str(&format!(
            ", validation ADD(-S)@0.1d {:.3} Proj2D@5px {:.3} RE {:.2}° TE {:.1} mm",
            last.add_01d, last.proj2d_5px, last.re_deg, last.te_mm
        ));
    }
    log.bar().println(&line);
    let last = validation.as_ref().map(|(initial, stages)| stages.last().unwrap_or(initial));
    if let Some(score) = epoch_score(last, s.validator.is_some(), epoch_loss) {
        if is_new_best(state.best_score, score) {
            state.best_score = Some(score);
            s.save_best(&Progress { epoch: epoch + 1, batch: 0, ..state.clone() })?;
        }
    }
    state.epoch += 1;
    state.batch = 0;
    s.save_last(state)?;
    if validate_now {
        write_loss_curve(&s.run.read_metrics()?, &s.run.plot_path())?;
    }
    Ok(validation)
}

/// Validates after `state.epoch`, logs and records the scores.
fn validate(s: &Session, v: &Validator, state: &mut Progress) -> Result<Scores> {
    let (initial, stages) = v.run(&s.cascade, &s.set, s.config, &s.device).map_err(|e| {
        name_sizes_on_out_of_memory(e, &s.device, &validation_size_keys(s.config), "validation")
    })?;
    let last = stages.last().cloned().unwrap_or_else(|| initial.clone());
    tracing::info!(
        "epoch {}: validation ADD(-S)@0.1d {:.3} Proj2D@5px {:.3} RE {:.2}° TE {:.1} mm (initial {:.3} {:.3} {:.2}° {:.1} mm)",
        state.epoch + 1, last.add_01d, last.proj2d_5px, last.re_deg, last.te_mm,
        initial.add_01d, initial.proj2d_5px, initial.re_deg, initial.te_mm
    );
    s.run.append_metrics(&MetricsRecord::Validation {
        epoch: state.epoch,
        step: state.step,
        initial: initial.clone(),
        stages: stages.clone(),
        score: last.add_01d + last.proj2d_5px,
    })?;
    state.metrics.val_add_01d = Some(last.add_01d);
    state.metrics.val_proj2d_5px = Some(last.proj2d_5px);
    Ok((initial, stages))
}

/// The `best` checkpoint scored on the `validation.test_split` instances the session opened, with the
/// validation code, every instance in the validation role ([`score_as_validation`]).
fn score_test_split(
    config: &TrainConfig,
    run: &RunDir,
    test_set: &Arc<TrainingSet>,
    s: &Session,
) -> Result<Scores> {
    note(&format!("scoring the best checkpoint on {} test instances", test_set.validation.len()));
    score_as_validation(config, &weights_file(run, Slot::Best)?, test_set, &s.device)
}

/// The checkpoint `weights` of a run of `config` scored on the instances of `set` (a split opened by
/// `TrainingSet::open_for_evaluation`, every instance in the validation role) by the validation code: the
/// scores of the initial pose and of each stage that the end of training gives its `validation.test_split`
/// and `dprost eval --as-validation` reproduces.
pub fn score_as_validation(
    config: &TrainConfig,
    weights: &Path,
    set: &Arc<TrainingSet>,
    device: &Device,
) -> Result<Scores> {
    let model = TrainedCascade::load(config.clone(), weights, set.dataset(), device)?;
    Validator::new(set, config)?.run(&model.cascade, set, config, device).map_err(|e| {
        name_sizes_on_out_of_memory(e, device, &validation_size_keys(config), "scoring the test split")
    })
}
