//! The training loss of the cascade: per stage GM + λ_GD·GD (paper Eq. 5–7) or PM (the ablation), batch
//! means, summed over stages, with each stage's batch-mean rotation error beside them.

use super::{CascadeInput, CascadeOutput, PoseTarget};
use crate::bop::{Dataset, ModelSet};
use crate::config::{LossConfig, LossKind};
use crate::error::{Error, Result};
use crate::metrics::re;
use crate::ops::loss::{grid_distance, grid_matching, grid_matching_min, point_matching, point_matching_min};
use candle_core::{DType, Device, Tensor};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// The loss of one cascade stage, averaged over a batch (radius units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLoss {
    /// Grid matching (or point matching, with `loss.kind = pm`).
    pub gm: f64,
    /// Grid distance |‖t‖ − ‖t̄‖| (0 with point matching).
    pub gd: f64,
    /// The batch-mean rotation error of the stage's pose against the GT, degrees (the training RE; 0 in
    /// records written before it was logged). Where the loss had symmetric GT poses, each row's error is to the
    /// nearest of them in rotation, as the evaluation's symmetric RE (earlier versions logged
    /// the plain RE).
    #[serde(default)]
    pub re_deg: f64,
}

/// The loss of one batch.
#[derive(Debug, Clone)]
pub struct CascadeLoss {
    /// Σ over stages, a scalar to back-propagate.
    pub total: Tensor,
    /// Each stage's batch-mean terms.
    pub stages: Vec<StageLoss>,
}

impl CascadeLoss {
    /// The total as a number.
    pub fn value(&self) -> Result<f64> {
        Ok(self.total.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
    }
}

/// Up to `max_points` vertices of each object's `models/` mesh in radius units, evenly strided, as
/// [N, P, 3] with P the smallest count over the objects (for the PM loss).
pub fn model_points(
    dataset: &Dataset,
    objects: &[u32],
    max_points: usize,
    device: &Device,
) -> Result<Tensor> {
    let mut sets = Vec::with_capacity(objects.len());
    for &obj in objects {
        let mesh = dataset.model(obj, ModelSet::Models)?;
        let r = dataset.radius(obj)?;
        sets.push((mesh, r));
    }
    let p = sets.iter().map(|(m, _)| m.vertices.len()).min().unwrap_or(0).min(max_points);
    if p == 0 {
        return Err(Error::data("loss.kind = pm", "needs model vertices".to_string()));
    }
    let mut data = Vec::with_capacity(objects.len() * p * 3);
    for (mesh, r) in &sets {
        let n = mesh.vertices.len();
        for k in 0..p {
            let v = &mesh.vertices[k * n / p];
            data.extend(v.map(|c| (c as f64 / r) as f32));
        }
    }
    Ok(Tensor::from_vec(data, (objects.len(), p, 3), device)?)
}

/// The loss of `out` (the forward pass of `input`) against the GT pose `target`, or against the nearest of its
/// symmetric poses where `target` has them. `points` (`[N,P,3]`, from [`model_points`]) is needed for PM only.
pub fn cascade_loss(
    out: &CascadeOutput,
    input: &CascadeInput,
    target: &PoseTarget,
    cfg: &LossConfig,
    n_z: usize,
    points: Option<&Tensor>,
) -> Result<CascadeLoss> {
    let mut total: Option<Tensor> = None;
    let mut stages = Vec::with_capacity(out.stages.len());
    let gm_loss = cfg.kind == LossKind::Gm;
    let batch_points = match (cfg.kind, points) {
        (LossKind::Pm, Some(p)) => Some(p.index_select(&input.obj_index.to_device(p.device())?, 0)?),
        (LossKind::Pm, None) => {
            return Err(Error::argument("loss.kind = pm", "no model points given".to_string()))
        }
        _ => None,
    };
    for (r, t) in &out.stages {
        let (term, values) = match (gm_loss, &batch_points) {
            (true, _) => {
                let gm = match &target.symmetric {
                    None => grid_matching(&out.rays, r, t, &target.r, &target.t, n_z)?,
                    Some(s) => grid_matching_min(&out.rays, r, t, &s.r, &s.t, &s.counts, n_z)?,
                }
                .mean_all()?;
                let gd = grid_distance(t, &target.t)?.mean_all()?;
                let values =
                    StageLoss { gm: scalar(&gm)?, gd: scalar(&gd)?, re_deg: mean_re_deg(r, target)? };
                ((gm + (gd * cfg.lambda_gd)?)?, values)
            }
            (false, Some(pts)) => {
                let pm = match &target.symmetric {
                    None => point_matching(pts, r, t, &target.r, &target.t)?,
                    Some(s) => point_matching_min(pts, r, t, &s.r, &s.t, &s.counts)?,
                }
                .mean_all()?;
                let values = StageLoss { gm: scalar(&pm)?, gd: 0.0, re_deg: mean_re_deg(r, target)? };
                (pm, values)
            }
            (false, None) => return Err(Error::argument("loss", "neither GM nor PM is set up".to_string())),
        };
        stages.push(values);
        total = Some(match total {
            Some(acc) => (acc + term)?,
            None => term,
        });
    }
    let total = total.ok_or_else(|| Error::config("model.stages", "the cascade has no stage".to_string()))?;
    Ok(CascadeLoss { total, stages })
}

/// The batch mean of the rotation error (degrees, [`crate::metrics::re`]) of `r` `[B,3,3]` against each row's
/// GT rotation, or against the nearest in rotation of the row's symmetric GT poses where `target` has them.
fn mean_re_deg(r: &Tensor, target: &PoseTarget) -> Result<f64> {
    let est = matrices(r)?;
    let total: f64 = match &target.symmetric {
        None => est.iter().zip(&matrices(&target.r)?).map(|(e, g)| re(e, g)).sum(),
        Some(s) => {
            let candidates = matrices(&s.r)?;
            let mut start = 0;
            let mut total = 0.0;
            for (e, &k) in est.iter().zip(&s.counts) {
                total += candidates[start..start + k].iter().map(|c| re(e, c)).fold(f64::INFINITY, f64::min);
                start += k;
            }
            total
        }
    };
    Ok(total / est.len().max(1) as f64)
}

/// The rotations `[N,3,3]` of `m` as matrices.
fn matrices(m: &Tensor) -> Result<Vec<Matrix3<f64>>> {
    let rows: Vec<Vec<Vec<f64>>> = m.to_dtype(DType::F64)?.to_vec3()?;
    Ok(rows.iter().map(|m| Matrix3::from_fn(|i, j| m[i][j])).collect())
}

fn scalar(x: &Tensor) -> Result<f64> {
    Ok(x.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}
