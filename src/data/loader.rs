//! Batches: the seeded plan of an epoch (which instances, in which order) and the loader that prepares
//! the planned batches on worker threads ahead of the training loop, through bounded channels.
//!
//! Determinism: the plan depends only on (seed, epoch), and each sample's random draws (box noise,
//! augmentation) come from an RNG derived from (seed, epoch, batch, slot). Worker `w` prepares batches
//! w, w + W, w + 2W, … and the loader reads the workers' channels in turn, so the batches arrive in plan
//! order whatever the thread timing and whatever the number of workers.

use crate::config::DataConfig;
use crate::data::sample::{prepare, Sample};
use crate::data::set::{Source, TrainingSet};
use crate::error::{Error, Result};
use crate::util::rng::{derived_rng, RngState};
use rand::seq::SliceRandom;
use rand::Rng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const EPOCH_TAG: u64 = 0x6570_6f63;
const SAMPLE_TAG: u64 = 0x7361_6d70;
const VALIDATION_SAMPLE_TAG: u64 = 0x7661_6c73;

/// The instance list a job draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pool {
    /// `TrainingSet::train` (real).
    Train,
    /// `TrainingSet::validation` (real, held out).
    Validation,
    /// `TrainingSet::pbr`.
    Pbr,
}

/// One sample to prepare: an instance and the tags of its RNG.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Job {
    /// Which list the instance is in.
    pub pool: Pool,
    /// Its position in that list.
    pub index: usize,
    /// The tags its RNG is derived from (with the run's seed).
    pub rng_tags: Vec<u64>,
}

/// One planned batch.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPlan {
    /// The 0-based epoch.
    pub epoch: usize,
    /// The batch's position in the epoch.
    pub index: usize,
    /// The samples: real ones first, then PBR ones.
    pub jobs: Vec<Job>,
    /// The epoch sampler's RNG state after planning this batch (checked on resume).
    pub rng_after: RngState,
}

/// A prepared batch.
#[derive(Debug, Clone)]
pub struct Batch {
    /// The 0-based epoch.
    pub epoch: usize,
    /// The batch's position in the epoch.
    pub index: usize,
    /// The samples, in plan order.
    pub samples: Vec<Sample>,
    /// The epoch sampler's RNG state after this batch.
    pub rng_after: RngState,
}

/// The batches of one epoch: the training instances in a seeded random order, `n_real` per batch (the
/// last batch may be smaller), each completed by `n_pbr` PBR instances drawn uniformly from the epoch RNG.
pub fn plan_epoch(set: &TrainingSet, cfg: &DataConfig, seed: u64, epoch: usize) -> Vec<BatchPlan> {
    let mut rng = derived_rng(seed, &[EPOCH_TAG, epoch as u64]);
    let mut order: Vec<usize> = (0..set.train.len()).collect();
    order.shuffle(&mut rng);
    let mut plans = Vec::with_capacity(order.len().div_ceil(cfg.n_real));
    for (b, chunk) in order.chunks(cfg.n_real).enumerate() {
        let tags = |slot: usize| vec![SAMPLE_TAG, epoch as u64, b as u64, slot as u64];
        let mut jobs: Vec<Job> = chunk
            .iter()
            .enumerate()
            .map(|(s, &i)| Job { pool: Pool::Train, index: i, rng_tags: tags(s) })
            .collect();
        if !set.pbr.is_empty() {
            for s in 0..cfg.n_pbr {
                let index = rng.random_range(0..set.pbr.len());
                jobs.push(Job { pool: Pool::Pbr, index, rng_tags: tags(cfg.n_real + s) });
            }
        }
        plans.push(BatchPlan { epoch, index: b, jobs, rng_after: RngState::capture(&rng) });
    }
    plans
}

/// The validation batches: every held-out instance once, in order, `batch_size` per batch. Their box
/// noise comes from RNGs that depend only on the seed and the instance, so every validation sees the same
/// boxes.
pub fn plan_validation(set: &TrainingSet, batch_size: usize, seed: u64) -> Vec<BatchPlan> {
    let state = RngState::capture(&derived_rng(seed, &[VALIDATION_SAMPLE_TAG]));
    (0..set.validation.len())
        .collect::<Vec<_>>()
        .chunks(batch_size.max(1))
        .enumerate()
        .map(|(b, chunk)| BatchPlan {
            epoch: 0,
            index: b,
            jobs: chunk
                .iter()
                .map(|&i| Job {
                    pool: Pool::Validation,
                    index: i,
                    rng_tags: vec![VALIDATION_SAMPLE_TAG, i as u64],
                })
                .collect(),
            rng_after: state.clone(),
        })
        .collect()
}

/// Prepares the samples of `plan` (augmenting only when `train`).
pub fn make_batch(
    set: &TrainingSet,
    cfg: &DataConfig,
    seed: u64,
    plan: &BatchPlan,
    train: bool,
) -> Result<Batch> {
    let mut samples = Vec::with_capacity(plan.jobs.len());
    for job in &plan.jobs {
        let (source, list) = match job.pool {
            Pool::Train => (Source::Real, &set.train),
            Pool::Validation => (Source::Real, &set.validation),
            Pool::Pbr => (Source::Pbr, &set.pbr),
        };
        let inst = list.get(job.index).ok_or_else(|| {
            Error::argument("batch plan", format!("instance {} of {:?} does not exist", job.index, job.pool))
        })?;
        let mut rng = derived_rng(seed, &job.rng_tags);
        samples.push(prepare(set, source, inst, cfg, train, &mut rng)?);
    }
    Ok(Batch { epoch: plan.epoch, index: plan.index, samples, rng_after: plan.rng_after.clone() })
}

/// Prepares planned batches on worker threads and hands them out in plan order.
pub struct Loader {
    set: Arc<TrainingSet>,
    cfg: Arc<DataConfig>,
    seed: u64,
    train: bool,
    plans: Vec<BatchPlan>,
    receivers: Vec<Receiver<Result<Batch>>>,
    handles: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    next: usize,
    waited: Duration,
}

impl Loader {
    /// Starts `workers` threads (0 = prepare on the caller's thread), each allowed `prefetch` batches
    /// ahead, over `plans`.
    pub fn new(
        set: Arc<TrainingSet>,
        cfg: Arc<DataConfig>,
        seed: u64,
        plans: Vec<BatchPlan>,
        train: bool,
        workers: usize,
        prefetch: usize,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let workers = workers.min(plans.len());
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx) = sync_channel(prefetch.max(1));
            let mine: Vec<BatchPlan> = plans.iter().skip(w).step_by(workers).cloned().collect();
            let (set, cfg, stop) = (set.clone(), cfg.clone(), stop.clone());
            handles.push(std::thread::spawn(move || {
                for plan in &mine {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let batch = make_batch(&set, &cfg, seed, plan, train);
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        break;
                    }
                }
            }));
            receivers.push(rx);
        }
        Loader { set, cfg, seed, train, plans, receivers, handles, stop, next: 0, waited: Duration::ZERO }
    }

    /// Number of batches planned.
    pub fn len(&self) -> usize {
        self.plans.len()
    }

    /// Whether no batch is planned.
    pub fn is_empty(&self) -> bool {
        self.plans.is_empty()
    }

    /// Time the caller has spent waiting in [`Loader::next_batch`] so far.
    pub fn waited(&self) -> Duration {
        self.waited
    }

    /// The next batch in plan order; `None` after the last.
    pub fn next_batch(&mut self) -> Option<Result<Batch>> {
        if self.next >= self.plans.len() {
            return None;
        }
        let i = self.next;
        self.next += 1;
        let start = Instant::now();
        let batch = if self.receivers.is_empty() {
            make_batch(&self.set, &self.cfg, self.seed, &self.plans[i], self.train)
        } else {
            self.receivers[i % self.receivers.len()]
                .recv()
                .unwrap_or_else(|_| Err(Error::data("data loader", "a worker thread stopped".to_string())))
        };
        self.waited += start.elapsed();
        Some(batch)
    }
}

impl Iterator for Loader {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_batch()
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
