//! Validation on the held-out part of the training data: ADD(-S)@0.1d, Proj2D@5px and the mean rotation
//! and translation errors of the initial pose and of each stage (the metrics of `dprost::metrics`).

use crate::bop::ModelSet;
use crate::config::TrainConfig;
use crate::data::{plan_validation, BatchPlan, BatchTensors, Loader, Sample, TrainingSet};
use crate::error::Result;
use crate::geometry::Pose;
use crate::metrics::{pose_errors, ModelPoints};
use crate::model::Cascade;
use crate::run::run_dir::StageScore;
use candle_core::{Device, Tensor};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

/// Per-object evaluation data.
struct ObjectEval {
    points: ModelPoints,
    diameter: f64,
    symmetric: bool,
}

/// The validation part, its fixed batch plans and the objects' evaluation data.
pub struct Validator {
    plans: Vec<BatchPlan>,
    objects: Vec<ObjectEval>,
}

/// Sums of one pose column over the validation instances.
#[derive(Default, Clone)]
struct Tally {
    add_ok: usize,
    proj_ok: usize,
    re: f64,
    te: f64,
    n: usize,
}

impl Tally {
    fn add(&mut self, obj: &ObjectEval, est: &Pose, sample: &Sample) {
        let e = pose_errors(&obj.points, est, &sample.pose, &sample.k_full);
        let add = if obj.symmetric { e.adi } else { e.add };
        self.add_ok += usize::from(add < 0.1 * obj.diameter);
        self.proj_ok += usize::from(e.proj < 5.0);
        self.re += e.re;
        self.te += e.te;
        self.n += 1;
    }

    fn score(&self) -> StageScore {
        let n = self.n.max(1) as f64;
        StageScore {
            add_01d: self.add_ok as f64 / n,
            proj2d_5px: self.proj_ok as f64 / n,
            re_deg: self.re / n,
            te_mm: self.te / n,
        }
    }
}

/// The poses of a batch (radius units) as mm poses, one per sample.
pub fn poses_mm(r: &Tensor, t: &Tensor, samples: &[Sample]) -> Result<Vec<Pose>> {
    let rs: Vec<Vec<Vec<f32>>> = r.to_dtype(candle_core::DType::F32)?.to_vec3()?;
    let ts: Vec<Vec<f32>> = t.to_dtype(candle_core::DType::F32)?.to_vec2()?;
    Ok(samples
        .iter()
        .enumerate()
        .map(|(b, s)| Pose {
            r: Matrix3::from_fn(|i, j| rs[b][i][j] as f64),
            t: Vector3::new(ts[b][0] as f64, ts[b][1] as f64, ts[b][2] as f64) * s.radius,
        })
        .collect())
}

impl Validator {
    /// Plans the validation batches of `set` and prepares each object's vertices (`models/`), diameter and
    /// symmetry flag (symmetric = listed symmetries in models_info.json: ADD-S, else ADD).
    pub fn new(set: &TrainingSet, config: &TrainConfig) -> Result<Self> {
        let plans = plan_validation(set, config.validation.batch_size, config.run.seed);
        let mut objects = Vec::with_capacity(set.objects().len());
        for &obj in set.objects() {
            let info = set.dataset().model_info(obj)?;
            let mesh = set.dataset().model(obj, ModelSet::Models)?;
            objects.push(ObjectEval {
                points: ModelPoints::new(&mesh.vertices, &format!("object {obj}"))?,
                diameter: info.diameter,
                symmetric: info.is_symmetric(),
            });
        }
        Ok(Validator { plans, objects })
    }

    /// Whether there is anything to validate on.
    pub fn is_empty(&self) -> bool {
        self.plans.is_empty()
    }

    /// Runs the cascade in eval mode over the validation part: scores of the initial pose and of each stage.
    pub fn run(
        &self,
        cascade: &Cascade,
        set: &Arc<TrainingSet>,
        config: &TrainConfig,
        device: &Device,
    ) -> Result<(StageScore, Vec<StageScore>)> {
        let mut initial = Tally::default();
        let mut stages = vec![Tally::default(); cascade.num_stages()];
        let cfg = Arc::new(config.data.clone());
        let loader = Loader::new(
            set.clone(),
            cfg,
            config.run.seed,
            self.plans.clone(),
            false,
            config.run.workers,
            config.run.prefetch,
        );
        for batch in loader {
            let batch = batch?;
            let bt = BatchTensors::new(&batch.samples, None, device)?;
            let out = cascade.forward(&bt.input, false)?;
            let columns =
                std::iter::once((&mut initial, &out.initial)).chain(stages.iter_mut().zip(&out.stages));
            for (tally, (r, t)) in columns {
                for (est, s) in poses_mm(r, t, &batch.samples)?.iter().zip(&batch.samples) {
                    tally.add(&self.objects[s.obj_index], est, s);
                }
            }
        }
        Ok((initial.score(), stages.iter().map(Tally::score).collect()))
    }
}
