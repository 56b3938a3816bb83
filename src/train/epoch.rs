//! One epoch of training: seeded batches from the loader, the cascade loss, backward and Adam, log lines to
//! `metrics.jsonl` and the progress bar, and the `last` checkpoints the policy asks for within the epoch.
//! A NaN or infinite value anywhere in a step (its inputs, renders, losses, gradients or updated weights)
//! stops the run before anything of that step is saved.

use super::data_wait::data_wait_hint;
use super::policy::CheckpointPolicy;
use super::session::Session;
use super::step::{checked_step, StepLoss};
use super::trainer::{StopReason, TrainOptions};
use crate::backend::memory::name_sizes_on_out_of_memory;
use crate::config::step_size_keys;
use crate::data::{plan_epoch, Batch, BatchTensors, Loader};
use crate::error::{Error, Result};
use crate::model::loss::LossValues;
use crate::run::checkpoint::{Progress, Slot};
use crate::run::run_dir::MetricsRecord;
use crate::util::progress::Bar;
use std::time::{Duration, Instant};

/// What the steps of a run have done so far in this invocation: throughput, the timing of the log window
/// and the last logged losses (the window's loss sums travel in the checkpoint's progress).
pub(super) struct StepLog {
    bar: Bar,
    window_started: Instant,
    window_waited: Duration,
    window_samples: usize,
    /// Samples trained on.
    pub samples: usize,
    /// Time spent in epochs (loading included).
    pub train_time: Duration,
    /// Time of that spent waiting for batches.
    pub waited: Duration,
    /// Log windows written in this invocation.
    windows: usize,
    /// Whether the data-wait hint was given.
    hinted: bool,
}

impl StepLog {
    /// A log that counts progress on `bar`.
    pub fn new(bar: Bar) -> Self {
        StepLog {
            bar,
            window_started: Instant::now(),
            window_waited: Duration::ZERO,
            window_samples: 0,
            samples: 0,
            train_time: Duration::ZERO,
            waited: Duration::ZERO,
            windows: 0,
            hinted: false,
        }
    }

    /// The progress bar.
    pub fn bar(&self) -> &Bar {
        &self.bar
    }
}

/// Trains the rest of epoch `state.epoch`, from batch `state.batch`. Returns why the run stops when it stops
/// inside the epoch (after writing `last`, unless no step was taken since the last checkpoint).
pub(super) fn run_epoch(
    s: &mut Session,
    state: &mut Progress,
    opts: &TrainOptions,
    log: &mut StepLog,
) -> Result<Option<StopReason>> {
    let (config, seed) = (s.config, s.config.run.seed);
    let policy = CheckpointPolicy::from_config(config);
    s.adam.set_lr(s.schedule.lr_at(state.epoch));
    let plans = plan_epoch(&s.set, &config.data, seed, state.epoch).into_iter().skip(state.batch).collect();
    let mut loader = Loader::new(
        s.set.clone(),
        s.data_config.clone(),
        seed,
        plans,
        true,
        config.run.workers,
        config.run.prefetch,
    );
    log.window_waited = Duration::ZERO;
    let started = Instant::now();
    let mut stop = None;
    loop {
        if opts.max_steps.is_some_and(|m| state.step >= m) {
            stop = Some(StopReason::MaxSteps);
            break;
        }
        if opts.stop.is_set() {
            stop = Some(StopReason::Interrupted);
            break;
        }
        let Some(batch) = loader.next_batch() else { break };
        let batch = batch?;
        let LossValues { total: value, stages } =
            step(s, &batch).map_err(|e| stopped_at(s, state, &batch, e))?;
        state.step += 1;
        state.batch = batch.index + 1;
        state.rng = batch.rng_after.clone();
        state.metrics.add_batch(value);
        state.metrics.window.push(&stages, value);
        log.window_samples += batch.samples.len();
        log.samples += batch.samples.len();
        log.bar.inc(1);
        if state.step.is_multiple_of(config.run.log_every as u64) {
            write_log_line(s, state, log, &loader)?;
        }
        let stopping = if opts.stop.is_set() {
            Some(StopReason::Interrupted)
        } else if opts.max_steps.is_some_and(|m| state.step >= m) {
            Some(StopReason::MaxSteps)
        } else {
            None
        };
        if policy.after_step(state.step, stopping.is_some()) {
            s.save_last(state)?;
        }
        if let Some(hook) = &opts.after_step {
            (hook.0)(state.step);
        }
        if stopping.is_some() {
            stop = stopping;
            break;
        }
    }
    log.train_time += started.elapsed();
    log.waited += loader.waited();
    Ok(stop)
}

/// One checked optimizer step on `batch`.
fn step(s: &mut Session, batch: &Batch) -> Result<LossValues> {
    let bt = BatchTensors::new(&batch.samples, Some(&s.symmetries), &s.device)?;
    let loss = StepLoss { config: &s.config.loss, n_z: s.config.model.n_z, points: s.points.as_ref() };
    checked_step(&s.cascade, &mut s.adam, &bt, &loss)
}

/// A non-finite value in a step becomes the error that stops the run, naming the step, the batch's samples
/// and the checkpoint that is kept; a failed allocation on the device names the config keys of the step's
/// size; other errors pass unchanged.
fn stopped_at(s: &Session, state: &Progress, batch: &Batch, err: Error) -> Error {
    let what = format!("training step {}", state.step + 1);
    let err = name_sizes_on_out_of_memory(err, &s.device, &step_size_keys(s.config), &what);
    let Error::NonFinite { context, msg } = err else { return err };
    let ids: Vec<String> =
        batch.samples.iter().map(|x| format!("{}/{}/{}", x.scene_id, x.im_id, x.gt_id)).collect();
    let kept = match s.run.checkpoints().load(Slot::Last) {
        Ok(Some(side)) => format!("the last good checkpoint (step {}) is kept", side.progress.step),
        _ => "no checkpoint had been written yet".to_string(),
    };
    Error::non_finite(
        format!("training, epoch {}, step {}", state.epoch, state.step + 1),
        format!("{context} {msg} (batch of scene/image/gt {}); stopping: {kept}", ids.join(" ")),
    )
}

/// Appends the window's means to `metrics.jsonl`, shows them on the bar and starts a new window.
fn write_log_line(s: &Session, state: &mut Progress, log: &mut StepLog, loader: &Loader) -> Result<()> {
    let elapsed = log.window_started.elapsed().as_secs_f64().max(1e-9);
    let waited = loader.waited().saturating_sub(log.window_waited);
    let (mean, stages) = state.metrics.window.means();
    let samples_per_s = log.window_samples as f64 / elapsed;
    let data_wait = (waited.as_secs_f64() / elapsed).min(1.0);
    s.run.append_metrics(&MetricsRecord::Train {
        epoch: state.epoch,
        step: state.step,
        lr: s.adam.lr(),
        loss: mean,
        stages,
        samples_per_s,
        data_wait,
    })?;
    // The first window waits for the loader to fill; later ones show whether it keeps up.
    if log.windows > 0 && !log.hinted {
        if let Some(hint) = data_wait_hint(data_wait, s.config.run.workers) {
            crate::util::progress::warn_note(&format!("step {}: {hint}", state.step));
            log.hinted = true;
        }
    }
    log.windows += 1;
    log.bar.status(format!(
        "step {} epoch {}/{} loss {mean:.4} {samples_per_s:.1} samples/s",
        state.step,
        state.epoch + 1,
        s.config.optim.epochs
    ));
    state.metrics.window = Default::default();
    log.window_started = Instant::now();
    log.window_waited = loader.waited();
    log.window_samples = 0;
    Ok(())
}
