//! The trained cascade as a [`PoseRefiner`]: the model loaded from a run or checkpoint, run in eval mode with
//! an observer that times the rays, the render and the network of every stage.

use super::load::BATCH_SIZE_FLAG;
use super::refiner_set::RefinerSet;
use super::{PoseRefiner, RefineBatch, RefineOutput, StageTiming};
use crate::backend::memory::check_fits_on;
use crate::compat::Conventions;
use crate::config::{estimate_step_bytes, BatchKind};
use crate::error::Result;
use crate::model::{CascadeObserver, Part};
use crate::run::load::TrainedCascade;
use candle_core::Device;
use std::time::Instant;

/// A trained cascade ready for inference (BatchNorm in eval mode).
pub struct TrainedRefiner {
    model: TrainedCascade,
    device: Device,
}

impl TrainedRefiner {
    /// The refiner of a loaded model on `device` (the device it was loaded on).
    pub fn new(model: TrainedCascade, device: &Device) -> Self {
        TrainedRefiner { model, device: device.clone() }
    }

    /// The loaded model.
    pub fn model(&self) -> &TrainedCascade {
        &self.model
    }
}

impl RefinerSet<TrainedRefiner> {
    /// Refuses batches of `batch_size` crops on `device` when the largest of its members' batch estimates does
    /// not fit beside every member's weights and reference volumes, naming [`BATCH_SIZE_FLAG`] (and `--run` when
    /// there are several members).
    pub fn check_fits(&self, batch_size: usize, device: &Device) -> Result<()> {
        let models = self.members().iter().map(TrainedRefiner::model);
        let resident: u64 = models.clone().map(|m| m.resident_bytes).sum();
        let batch = models
            .map(|m| {
                estimate_step_bytes(
                    &m.config.model,
                    m.config.data.crop_size,
                    batch_size,
                    BatchKind::Inference,
                )
            })
            .max()
            .unwrap_or(0);
        let (key, held) = match self.members().len() {
            1 => (BATCH_SIZE_FLAG.to_string(), "the model's weights and references"),
            n => (
                format!("{BATCH_SIZE_FLAG}, --run ({n} runs)"),
                "the weights and references of every run's model",
            ),
        };
        check_fits_on(device, &key, &format!("a batch of {batch_size} crops beside {held}"), resident + batch)
    }
}

/// Times the parts of a forward pass, synchronising the device at each boundary.
struct StageTimer<'a> {
    device: &'a Device,
    since: Instant,
    timings: Vec<StageTiming>,
}

impl CascadeObserver for StageTimer<'_> {
    fn done(&mut self, stage: usize, part: Part) -> Result<()> {
        self.device.synchronize()?;
        let ms = self.since.elapsed().as_secs_f64() * 1e3;
        if self.timings.len() <= stage {
            self.timings.resize(stage + 1, StageTiming::default());
        }
        let timing = &mut self.timings[stage];
        match part {
            Part::Rays => timing.rays_ms += ms,
            Part::Render => timing.render_ms += ms,
            Part::Network => timing.network_ms += ms,
        }
        self.since = Instant::now();
        Ok(())
    }
}

impl PoseRefiner for TrainedRefiner {
    fn crop_size(&self) -> usize {
        self.model.config.data.crop_size
    }

    fn crop_scale(&self) -> f64 {
        self.model.config.data.crop_scale
    }

    fn object_ids(&self) -> &[u32] {
        &self.model.objects
    }

    fn stages(&self) -> usize {
        self.model.cascade.num_stages()
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn conventions(&self) -> Conventions {
        self.model.config.model.compat.conventions()
    }

    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput> {
        let mut timer = StageTimer { device: &self.device, since: Instant::now(), timings: Vec::new() };
        let out = self.model.cascade.forward_observed(&batch.input, false, &mut timer)?;
        let poses = std::iter::once(out.initial).chain(out.stages).collect();
        Ok(RefineOutput { poses, renders: out.renders, timings: timer.timings })
    }
}
