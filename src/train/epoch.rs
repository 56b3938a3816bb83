//! One epoch of training: seeded batches from the loader, the cascade loss, backward and Adam, log lines to
//! `metrics.jsonl` and the progress bar, and the `last` checkpoints the policy asks for within the epoch.

use super::policy::CheckpointPolicy;
use super::session::Session;
use super::trainer::{StopReason, TrainOptions};
use crate::data::{plan_epoch, BatchTensors, Loader};
use crate::error::{Error, Result};
use crate::model::loss::{cascade_loss, StageLoss};
use crate::run::checkpoint::{Progress, Slot};
use crate::run::run_dir::MetricsRecord;
use indicatif::ProgressBar;
use std::time::{Duration, Instant};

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
            self.sums.resize(stages.len(), StageLoss { gm: 0.0, gd: 0.0, re_deg: 0.0 });
        }
        for (s, v) in self.sums.iter_mut().zip(stages) {
            s.gm += v.gm;
            s.gd += v.gd;
            s.re_deg += v.re_deg;
        }
        self.total += total;
        self.steps += 1;
        self.samples += samples;
    }

    fn means(&self) -> Vec<StageLoss> {
        let n = self.steps.max(1) as f64;
        self.sums.iter().map(|s| StageLoss { gm: s.gm / n, gd: s.gd / n, re_deg: s.re_deg / n }).collect()
    }
}

/// What the steps of a run have done so far in this invocation: the log window, throughput and the last
/// logged losses.
pub(super) struct StepLog {
    window: Window,
    bar: ProgressBar,
    /// Samples trained on.
    pub samples: usize,
    /// Time spent in epochs (loading included).
    pub train_time: Duration,
    /// Time of that spent waiting for batches.
    pub waited: Duration,
    /// The per-stage losses of the last logged window.
    pub last_loss: Vec<StageLoss>,
}

impl StepLog {
    /// A log that counts progress on `bar`.
    pub fn new(bar: ProgressBar) -> Self {
        StepLog {
            window: Window { started: Some(Instant::now()), ..Window::default() },
            bar,
            samples: 0,
            train_time: Duration::ZERO,
            waited: Duration::ZERO,
            last_loss: Vec::new(),
        }
    }

    /// The last logged losses, or the current window's when nothing was logged yet.
    pub fn final_loss(&self) -> Vec<StageLoss> {
        if self.last_loss.is_empty() {
            self.window.means()
        } else {
            self.last_loss.clone()
        }
    }

    /// The progress bar.
    pub fn bar(&self) -> &ProgressBar {
        &self.bar
    }
}

/// Trains the rest of epoch `state.epoch`, from batch `state.batch`. Returns why the run stops when it stops
/// inside the epoch (after writing `last`, unless `max_steps` was already reached before the first batch).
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
    log.window.waited = Duration::ZERO;
    let started = Instant::now();
    let mut stop = None;
    loop {
        if opts.max_steps.is_some_and(|m| state.step >= m) {
            stop = Some(StopReason::MaxSteps);
            break;
        }
        let Some(batch) = loader.next_batch() else { break };
        let batch = batch?;
        let bt = BatchTensors::new(&batch.samples, &s.device)?;
        let out = s.cascade.forward(&bt.input, true)?;
        let loss =
            cascade_loss(&out, &bt.input, &bt.target, &config.loss, config.model.n_z, s.points.as_ref())?;
        let value = loss.value()?;
        if !value.is_finite() {
            let ids: Vec<String> =
                batch.samples.iter().map(|x| format!("{}/{}/{}", x.scene_id, x.im_id, x.gt_id)).collect();
            let kept = match s.run.checkpoints().load(Slot::Last) {
                Ok(Some(side)) => format!("the last good checkpoint (step {}) is kept", side.progress.step),
                _ => "no checkpoint had been written yet".to_string(),
            };
            return Err(Error::data(
                format!("training, epoch {}, step {}", state.epoch, state.step + 1),
                format!("the loss is {value} (batch of scene/image/gt {}); stopping: {kept}", ids.join(" ")),
            ));
        }
        let grads = loss.total.backward()?;
        s.adam.step(&grads)?;
        state.step += 1;
        state.batch = batch.index + 1;
        state.rng = batch.rng_after.clone();
        state.metrics.add_batch(value);
        log.window.push(&loss.stages, value, batch.samples.len());
        log.samples += batch.samples.len();
        log.bar.inc(1);
        if state.step % config.run.log_every as u64 == 0 {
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

/// Appends the window's means to `metrics.jsonl`, shows them on the bar and starts a new window.
fn write_log_line(s: &Session, state: &Progress, log: &mut StepLog, loader: &Loader) -> Result<()> {
    let w = &log.window;
    let elapsed = w.started.map(|t| t.elapsed()).unwrap_or_default().as_secs_f64().max(1e-9);
    let waited = loader.waited().saturating_sub(w.waited);
    let mean = w.total / w.steps.max(1) as f64;
    log.last_loss = w.means();
    s.run.append_metrics(&MetricsRecord::Train {
        epoch: state.epoch,
        step: state.step,
        lr: s.adam.lr(),
        loss: mean,
        stages: log.last_loss.clone(),
        samples_per_s: w.samples as f64 / elapsed,
        data_wait: (waited.as_secs_f64() / elapsed).min(1.0),
    })?;
    log.bar.set_message(format!(
        "epoch {}/{} loss {:.4} {:.1} samples/s",
        state.epoch + 1,
        s.config.optim.epochs,
        mean,
        w.samples as f64 / elapsed
    ));
    log.window = Window { started: Some(Instant::now()), waited: loader.waited(), ..Window::default() };
    Ok(())
}
