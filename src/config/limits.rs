//! Upper bounds of the config's sizes and an up-front estimate of a step's memory, so that a size that
//! cannot run is refused naming its key instead of aborting on an allocation or running without end.

use super::{ModelConfig, Projector, TrainConfig};
use crate::error::{Error, Result};
use crate::util::memory::check_fits;

/// Whether a pass keeps its activations for a backward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchKind {
    /// A training step: forward, backward and update.
    Training,
    /// A forward pass without gradients (validation, evaluation).
    Inference,
}

/// Estimated bytes of the largest tensors of one cascade pass over `batch` crops of `crop_size` pixels:
/// per sample and stage, about 300·S² activations of the network kept for the backward pass (60·S² without
/// one) and, with the plain-op projector (`model.projector = "plain"`), 7·N_z·S² values of its object grid and
/// samples, which the fused kernel and the mesh renderer do not build; 4 bytes each. At the paper's sizes
/// this is 525 MiB against a measured peak of 572 MiB on the CPU (`cargo bench --bench train_pipeline`).
pub fn estimate_step_bytes(model: &ModelConfig, crop_size: usize, batch: usize, kind: BatchKind) -> u64 {
    let network = match kind {
        BatchKind::Training => 300,
        BatchKind::Inference => 60,
    };
    let grid = match model.projector {
        Projector::Plain => 7 * model.n_z as u128,
        Projector::Fused | Projector::Mesh => 0,
    };
    let per_pixel = network + grid;
    let bytes = 4 * batch as u128 * model.stages as u128 * (crop_size as u128).pow(2) * per_pixel;
    u64::try_from(bytes).unwrap_or(u64::MAX)
}

/// Checks the hard bounds of the config's sizes, then the memory a training step and a validation batch
/// need against the machine's.
pub(super) fn check(c: &TrainConfig) -> Result<()> {
    let bounds: [(&str, usize, usize); 9] = [
        ("data.crop_size", c.data.crop_size, 2048),
        ("data.n_real", c.data.n_real, 4096),
        ("data.n_pbr", c.data.n_pbr, 4096),
        ("model.n_z", c.model.n_z, 4096),
        ("model.stages", c.model.stages, 32),
        ("optim.epochs", c.optim.epochs, 10_000_000),
        ("validation.batch_size", c.validation.batch_size, 4096),
        ("run.workers", c.run.workers, 256),
        ("run.prefetch", c.run.prefetch, 64),
    ];
    for (key, value, max) in bounds {
        if value > max {
            return Err(Error::config(
                format!("config key `{key}`"),
                format!("{value} is above the bound {max}"),
            ));
        }
    }
    check_memory(c, check_fits)
}

/// Checks the memory a training step and a validation batch of `c` need with `fits(key, what, bytes)`: the
/// machine's memory when the config is read ([`crate::util::memory::check_fits`]), the device's when the run
/// opens it.
pub fn check_memory(c: &TrainConfig, fits: impl Fn(&str, &str, u64) -> Result<()>) -> Result<()> {
    let step = estimate_step_bytes(&c.model, c.data.crop_size, c.batch_size(), BatchKind::Training);
    fits(&step_size_keys(c), "a training step", step)?;
    let val = estimate_step_bytes(&c.model, c.data.crop_size, c.validation.batch_size, BatchKind::Inference);
    fits(&validation_size_keys(c), "a validation batch", val)
}

/// The config keys that set the memory of a training step of `c`, with their values, for messages.
pub fn step_size_keys(c: &TrainConfig) -> String {
    format!("{}, data.n_real + data.n_pbr ({})", model_size_keys(c), c.batch_size())
}

/// The config keys that set the memory of a validation batch of `c`, with their values, for messages.
pub fn validation_size_keys(c: &TrainConfig) -> String {
    format!("{}, validation.batch_size ({})", model_size_keys(c), c.validation.batch_size)
}

fn model_size_keys(c: &TrainConfig) -> String {
    format!(
        "config keys data.crop_size ({}), model.n_z ({}), model.stages ({})",
        c.data.crop_size, c.model.n_z, c.model.stages
    )
}
