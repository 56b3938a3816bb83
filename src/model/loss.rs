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

/// The loss of one batch, on the device: the total to back-propagate and each stage's terms, which
/// [`CascadeLoss::read`] brings to the host in one transfer.
#[derive(Debug, Clone)]
pub struct CascadeLoss {
    /// Σ over stages, a scalar to back-propagate.
    pub total: Tensor,
    stages: Vec<StageTerms>,
    /// The GT rotations the training RE is measured against: the rows' own, or their symmetric poses'.
    gt_r: Tensor,
    /// How many of `gt_r` each row has (one each without symmetric poses).
    counts: Vec<usize>,
}

/// One stage's terms before they are read: GM (or PM) and GD as scalars, and the stage's rotations.
#[derive(Debug, Clone)]
struct StageTerms {
    main: Tensor,
    gd: Option<Tensor>,
    r: Tensor,
}

/// A batch's loss as numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct LossValues {
    /// The total over stages.
    pub total: f64,
    /// Each stage's batch-mean terms and training RE.
    pub stages: Vec<StageLoss>,
}

impl CascadeLoss {
    /// The total and each stage's terms and training RE, with the scalars `along` (checks the caller needs
    /// at the same time, in f64), read from the device in one transfer: on a GPU each read waits for
    /// every queued kernel.
    pub fn read(&self, along: &[Tensor]) -> Result<(LossValues, Vec<f64>)> {
        let mut parts = vec![self.total.reshape(1)?, self.gt_r.flatten_all()?];
        for s in &self.stages {
            parts.push(s.main.reshape(1)?);
            if let Some(gd) = &s.gd {
                parts.push(gd.reshape(1)?);
            }
            parts.push(s.r.flatten_all()?);
        }
        for t in along {
            parts.push(t.reshape(1)?);
        }
        let parts = parts.iter().map(|t| t.to_dtype(DType::F64)).collect::<candle_core::Result<Vec<_>>>()?;
        let all: Vec<f64> = Tensor::cat(&parts, 0)?.to_vec1()?;
        let mut rest = all.as_slice();
        let mut take = |n: usize| {
            let (head, tail) = rest.split_at(n);
            rest = tail;
            head
        };
        let total = take(1)[0];
        let gt = matrices(take(9 * self.counts.iter().sum::<usize>()));
        let rows = self.counts.len();
        let stages = self
            .stages
            .iter()
            .map(|s| {
                let gm = take(1)[0];
                let gd = if s.gd.is_some() { take(1)[0] } else { 0.0 };
                StageLoss { gm, gd, re_deg: mean_re_deg(&matrices(take(9 * rows)), &gt, &self.counts) }
            })
            .collect();
        Ok((LossValues { total, stages }, rest.to_vec()))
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
        let (term, terms) = match (gm_loss, &batch_points) {
            (true, _) => {
                let gm = match &target.symmetric {
                    None => grid_matching(&out.rays, r, t, &target.r, &target.t, n_z)?,
                    Some(s) => grid_matching_min(&out.rays, r, t, &s.r, &s.t, &s.counts, n_z)?,
                }
                .mean_all()?;
                let gd = grid_distance(t, &target.t)?.mean_all()?;
                let term = (&gm + (&gd * cfg.lambda_gd)?)?;
                (term, StageTerms { main: gm, gd: Some(gd), r: r.clone() })
            }
            (false, Some(pts)) => {
                let pm = match &target.symmetric {
                    None => point_matching(pts, r, t, &target.r, &target.t)?,
                    Some(s) => point_matching_min(pts, r, t, &s.r, &s.t, &s.counts)?,
                }
                .mean_all()?;
                (pm.clone(), StageTerms { main: pm, gd: None, r: r.clone() })
            }
            (false, None) => return Err(Error::argument("loss", "neither GM nor PM is set up".to_string())),
        };
        stages.push(terms);
        total = Some(match total {
            Some(acc) => (acc + term)?,
            None => term,
        });
    }
    let total = total.ok_or_else(|| Error::config("model.stages", "the cascade has no stage".to_string()))?;
    let (gt_r, counts) = match &target.symmetric {
        None => (target.r.clone(), vec![1; target.r.dim(0)?]),
        Some(s) => (s.r.clone(), s.counts.clone()),
    };
    Ok(CascadeLoss { total, stages, gt_r, counts })
}

/// The batch mean of the rotation error (degrees, [`crate::metrics::re`]) of each row's estimate `est` against
/// the nearest in rotation of its `counts` GT rotations in `gt`, row after row.
fn mean_re_deg(est: &[Matrix3<f64>], gt: &[Matrix3<f64>], counts: &[usize]) -> f64 {
    let mut start = 0;
    let mut total = 0.0;
    for (e, &k) in est.iter().zip(counts) {
        total += gt[start..start + k].iter().map(|c| re(e, c)).fold(f64::INFINITY, f64::min);
        start += k;
    }
    total / est.len().max(1) as f64
}

/// Row-major 3 × 3 matrices, one after another.
fn matrices(values: &[f64]) -> Vec<Matrix3<f64>> {
    values.chunks_exact(9).map(|m| Matrix3::from_fn(|i, j| m[3 * i + j])).collect()
}
