//! Validation on the held-out part of the training data: ADD(-S)@0.1d, Proj2D@5px and the mean rotation
//! and translation errors (symmetry-aware for symmetric objects, as the evaluation's) of the initial pose and
//! of each stage (the metrics of `dprost::metrics`).

use crate::bop::{ModelInfo, ModelSet};
use crate::config::TrainConfig;
use crate::data::{plan_validation, BatchPlan, BatchTensors, Loader, Sample, TrainingSet};
use crate::error::Result;
use crate::geometry::Pose;
use crate::metrics::{
    pose_errors, symmetric_re_te, symmetry_transforms, ModelPoints, PoseErrors, CONTINUOUS_STEPS,
};
use crate::model::Cascade;
use crate::run::run_dir::StageScore;
use candle_core::Device;
use std::sync::Arc;

/// Per-object evaluation data.
struct ObjectEval {
    points: ModelPoints,
    diameter: f64,
    symmetric: bool,
    /// The object's symmetry transformations (mm), empty without symmetries.
    transforms: Vec<Pose>,
}

impl ObjectEval {
    /// The evaluation data of an object with vertices `vertices` (mm) and model info `info`.
    fn new(vertices: &[[f32; 3]], info: &ModelInfo, name: &str) -> Result<Self> {
        Ok(ObjectEval {
            points: ModelPoints::new(vertices, name)?,
            diameter: info.diameter,
            symmetric: info.is_symmetric(),
            transforms: if info.is_symmetric() {
                symmetry_transforms(info, CONTINUOUS_STEPS)
            } else {
                Vec::new()
            },
        })
    }

    /// RE (°) and TE (mm) of `est` against `gt` (`e` their plain errors): against the symmetric equivalent
    /// of `gt` nearest in rotation for a symmetric object.
    fn re_te(&self, e: &PoseErrors, est: &Pose, gt: &Pose) -> (f64, f64) {
        if self.transforms.is_empty() {
            (e.re, e.te)
        } else {
            symmetric_re_te(est, gt, &self.transforms)
        }
    }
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
        let (re, te) = obj.re_te(&e, est, &sample.pose);
        self.re += re;
        self.te += te;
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

impl Validator {
    /// Plans the validation batches of `set` and prepares each object's vertices (`models/`), diameter and
    /// symmetry flag (symmetric = listed symmetries in models_info.json: ADD-S and symmetric RE/TE, else ADD).
    pub fn new(set: &TrainingSet, config: &TrainConfig) -> Result<Self> {
        let plans = plan_validation(set, config.validation.batch_size, config.run.seed);
        let mut objects = Vec::with_capacity(set.objects().len());
        for &obj in set.objects() {
            let info = set.dataset().model_info(obj)?;
            let mesh = set.dataset().model(obj, ModelSet::Models)?;
            objects.push(ObjectEval::new(&mesh.vertices, info, &format!("object {obj}"))?);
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
            let tallies = std::iter::once(&mut initial).chain(stages.iter_mut());
            for (tally, poses) in tallies.zip(out.read_poses()?) {
                for (est, s) in poses.iter().zip(&batch.samples) {
                    tally.add(&self.objects[s.obj_index], &est.scaled(s.radius), s);
                }
            }
        }
        Ok((initial.score(), stages.iter().map(Tally::score).collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Intrinsics;
    use nalgebra::{Matrix3, Vector3};

    /// A 2 mm cube's model info with the symmetries `discrete`.
    fn info(discrete: Vec<[f64; 16]>) -> ModelInfo {
        let box_info = serde_json::json!({
            "diameter": 2.0, "min_x": -1.0, "min_y": -1.0, "min_z": -1.0, "size_x": 2.0, "size_y": 2.0,
            "size_z": 2.0, "symmetries_discrete": discrete,
        });
        serde_json::from_value(box_info).unwrap()
    }

    #[test]
    fn a_symmetric_object_at_a_symmetric_pose_has_zero_re_and_te() {
        // A box flipped 180° about its x axis: RE 180° against the annotated pose, 0 against its flip.
        let flip = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let vertices = [[1.0, 0.5, 0.2], [-1.0, -0.5, -0.2], [1.0, -0.5, 0.2], [-1.0, 0.5, -0.2]];
        let gt = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 500.0) };
        let est = Pose { r: Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)), t: gt.t };
        let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
        for (discrete, expected) in [(vec![flip], 0.0), (Vec::new(), 180.0)] {
            let obj = ObjectEval::new(&vertices, &info(discrete), "box").unwrap();
            let e = pose_errors(&obj.points, &est, &gt, &k);
            let (re, te) = obj.re_te(&e, &est, &gt);
            assert!((re - expected).abs() < 1e-6 && te.abs() < 1e-9, "RE {re}°, TE {te} mm");
        }
    }
}
