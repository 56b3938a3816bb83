//! Validation on the held-out part of the training data: ADD(-S)@0.1d, Proj2D@5px and the mean rotation
//! and translation errors (symmetry-aware for symmetric objects, as the evaluation's) of the initial pose and
//! of each stage (the metrics of `dprost::metrics`).

use crate::bop::{ModelInfo, ModelSet};
use crate::config::TrainConfig;
use crate::data::{plan_validation, BatchPlan, BatchTensors, Loader, SymmetricSet, TrainingSet};
use crate::error::Result;
use crate::geometry::{Intrinsics, Pose};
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
    /// The evaluation data of an object with vertices `vertices` (mm) and model info `info`, scored as
    /// symmetric or not as `symmetric` says (its transformations those `info` lists: none, plain RE/TE).
    fn new(vertices: &[[f32; 3]], info: &ModelInfo, symmetric: bool, name: &str) -> Result<Self> {
        Ok(ObjectEval {
            points: ModelPoints::new(vertices, name)?,
            diameter: info.diameter,
            symmetric,
            transforms: if symmetric && info.is_symmetric() {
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
    symmetric: SymmetricSet,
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
    /// Counts the estimate `est` of an instance of `obj` at the GT pose `gt`, seen with the intrinsics `k`.
    fn add(&mut self, obj: &ObjectEval, est: &Pose, gt: &Pose, k: &Intrinsics) {
        let e = pose_errors(&obj.points, est, gt, k);
        let add = if obj.symmetric { e.adi } else { e.add };
        self.add_ok += usize::from(add < 0.1 * obj.diameter);
        self.proj_ok += usize::from(e.proj < 5.0);
        let (re, te) = obj.re_te(&e, est, gt);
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
    /// symmetry flag (symmetric = in `data.symmetric_objects`, else with symmetries in models_info.json:
    /// ADD-S and symmetric RE/TE, else ADD).
    pub fn new(set: &TrainingSet, config: &TrainConfig) -> Result<Self> {
        let plans = plan_validation(set, config.validation.batch_size, config.run.seed);
        let symmetric = set.symmetric(&config.data)?;
        let mut objects = Vec::with_capacity(set.objects().len());
        for &obj in set.objects() {
            let info = set.dataset().model_info(obj)?;
            let mesh = set.dataset().model(obj, ModelSet::Models)?;
            let name = format!("object {obj}");
            objects.push(ObjectEval::new(&mesh.vertices, info, symmetric.objects.contains(&obj), &name)?);
        }
        Ok(Validator { plans, objects, symmetric })
    }

    /// The objects scored as symmetric, and where that set comes from.
    pub fn symmetric(&self) -> &SymmetricSet {
        &self.symmetric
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
                    tally.add(&self.objects[s.obj_index], &est.scaled(s.radius), &s.pose, &s.k_full);
                }
            }
        }
        Ok((initial.score(), stages.iter().map(Tally::score).collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
            let obj = ObjectEval::new(&vertices, &info(discrete), true, "box").unwrap();
            let e = pose_errors(&obj.points, &est, &gt, &k);
            let (re, te) = obj.re_te(&e, &est, &gt);
            assert!((re - expected).abs() < 1e-6 && te.abs() < 1e-9, "RE {re}°, TE {te} mm");
        }
    }

    #[test]
    fn an_object_forced_symmetric_is_scored_by_add_s_and_one_forced_asymmetric_by_add() {
        // Points the flip about x maps onto each other, flipped: ADD-S 0 and a symmetric RE of 0°; ADD 1.08 mm
        // (over 0.1·d), RE 180°.
        let flip = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let vertices = [[1.0, 0.5, 0.2], [1.0, -0.5, -0.2], [-1.0, 0.5, 0.2], [-1.0, -0.5, -0.2]];
        let gt = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 500.0) };
        let est = Pose { r: Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)), t: gt.t };
        let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
        let score = |discrete: Vec<[f64; 16]>, symmetric: bool| {
            let obj = ObjectEval::new(&vertices, &info(discrete), symmetric, "box").unwrap();
            let mut tally = Tally::default();
            tally.add(&obj, &est, &gt, &k);
            tally.score()
        };
        let forced_off = score(vec![flip], false);
        assert_eq!(forced_off.add_01d, 0.0, "ADD: the flip moves the vertices by more than 0.1·d");
        assert!((forced_off.re_deg - 180.0).abs() < 1e-6, "plain RE {}°", forced_off.re_deg);
        let listed = score(vec![flip], true);
        assert_eq!(listed.add_01d, 1.0, "ADD-S: the flipped box covers the same points");
        assert!(listed.re_deg.abs() < 1e-6, "symmetric RE {}°", listed.re_deg);
        // Forced symmetric without symmetries in models_info: ADD-S, with the plain RE.
        let forced_on = score(Vec::new(), true);
        assert_eq!(forced_on.add_01d, 1.0, "ADD-S");
        assert!((forced_on.re_deg - 180.0).abs() < 1e-6, "plain RE {}°", forced_on.re_deg);
    }
}
