//! One optimizer step of the cascade, checked: forward, loss, backward and Adam, where a NaN or infinite
//! render or loss stops the step before the weights change. Training runs it, and so do the benchmarks.

use crate::backend::finite_flag;
use crate::config::LossConfig;
use crate::data::BatchTensors;
use crate::error::{Error, Result};
use crate::model::loss::{cascade_loss, LossValues};
use crate::model::Cascade;
use crate::nn::adam::Adam;
use candle_core::Tensor;

/// What the loss of a step needs besides the batch: its config, the grid's depth samples and, for PM, the
/// objects' model points ([`crate::model::loss::model_points`]).
#[derive(Debug, Clone, Copy)]
pub struct StepLoss<'a> {
    /// The loss's config.
    pub config: &'a LossConfig,
    /// Depth samples per ray of the object grid.
    pub n_z: usize,
    /// `[N, P, 3]` model points, for `loss.kind = pm`.
    pub points: Option<&'a Tensor>,
}

/// One optimizer step on `batch`: the forward pass in training mode, the loss, one read from the device of
/// the loss's values and the renders' finiteness, then backward and Adam (whose update checks the gradients
/// and the updated weights). A NaN or infinite render or loss is an error before the weights change.
pub fn checked_step(
    cascade: &Cascade,
    adam: &mut Adam,
    batch: &BatchTensors,
    setup: &StepLoss,
) -> Result<LossValues> {
    let out = cascade.forward(&batch.input, true)?;
    let loss = cascade_loss(&out, &batch.input, &batch.target, setup.config, setup.n_z, setup.points)?;
    let flags = out.renders.iter().map(finite_flag).collect::<Result<Vec<_>>>()?;
    let (values, flags) = loss.read(&flags)?;
    if let Some(i) = flags.iter().position(|f| *f != 0.0) {
        let context = format!("the render of stage {}", i + 1);
        return Err(Error::non_finite(context, "holds NaN or infinite values"));
    }
    if !values.total.is_finite() {
        let stages: Vec<String> = values
            .stages
            .iter()
            .enumerate()
            .map(|(i, l)| format!("stage {}: GM {} GD {}", i + 1, l.gm, l.gd))
            .collect();
        let msg = format!("is {} ({})", values.total, stages.join(", "));
        return Err(Error::non_finite("the loss", msg));
    }
    let grads = loss.total.backward()?;
    adam.step(&grads)?;
    Ok(values)
}
