//! The symmetric GT poses the training loss takes its minimum over: each trained object's symmetry
//! transformations in radius units, from `metrics::symmetry_transforms` (the set the evaluation scores
//! with), for the objects the config treats as symmetric, and the candidates of a batch built from them.

use super::SymmetricPoses;
use crate::bop::Dataset;
use crate::config::{DataConfig, LossConfig, SymmetricLoss};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::metrics::symmetry_transforms;
use candle_core::{Device, Tensor};

/// Each trained object's symmetry transformations (model frame, radius units), the identity first.
#[derive(Debug, Clone)]
pub struct LossSymmetries {
    transforms: Vec<Vec<Pose>>,
}

impl LossSymmetries {
    /// The transformations of `objects` (in the model's order) that `cfg` asks for: with `symmetric = auto`
    /// those of `models_info.json` for the objects that `data` treats as symmetric
    /// (`data.symmetric_objects`, else those with symmetries), continuous symmetries at `continuous_steps`
    /// rotations a turn and combined with each discrete one; with `off`, or for any other object, the
    /// identity only.
    pub fn new(dataset: &Dataset, objects: &[u32], data: &DataConfig, cfg: &LossConfig) -> Result<Self> {
        let mut transforms = Vec::with_capacity(objects.len());
        for &obj in objects {
            let info = dataset.model_info(obj)?;
            if cfg.symmetric == SymmetricLoss::Off || !info.is_symmetric() || !data.is_symmetric(obj, info) {
                transforms.push(vec![Pose::identity()]);
                continue;
            }
            let radius = dataset.radius(obj)?;
            let set = symmetry_transforms(info, cfg.continuous_steps);
            transforms.push(set.into_iter().map(|s| Pose { r: s.r, t: s.t / radius }).collect());
        }
        Ok(LossSymmetries { transforms })
    }

    /// How many GT candidates a row of the object at `obj_index` has (1 without symmetries).
    pub fn count(&self, obj_index: usize) -> usize {
        self.transforms.get(obj_index).map_or(1, Vec::len)
    }

    /// The candidates of a batch whose rows show the objects `rows[i].0` at the GT poses `rows[i].1` (radius
    /// units): each pose (R̄, t̄) composed with every transformation (S, t_s) of its object as (R̄·S, R̄·t_s + t̄),
    /// row after row, as f32 on `device`. `None` when no row has more than its GT pose.
    pub fn targets(&self, rows: &[(usize, Pose)], device: &Device) -> Result<Option<SymmetricPoses>> {
        let mut counts = Vec::with_capacity(rows.len());
        let (mut r, mut t) = (Vec::new(), Vec::new());
        for &(obj_index, gt) in rows {
            let set = self.transforms.get(obj_index).ok_or_else(|| {
                Error::argument(
                    "symmetry targets",
                    format!("object index {obj_index} of {} objects", self.transforms.len()),
                )
            })?;
            counts.push(set.len());
            for s in set {
                let pose = Pose { r: gt.r * s.r, t: gt.r * s.t + gt.t };
                r.extend(pose.r_row_major().map(|v| v as f32));
                t.extend([pose.t.x, pose.t.y, pose.t.z].map(|v| v as f32));
            }
        }
        if counts.iter().all(|&k| k == 1) {
            return Ok(None);
        }
        let c = t.len() / 3;
        Ok(Some(SymmetricPoses {
            r: Tensor::from_vec(r, (c, 3, 3), device)?,
            t: Tensor::from_vec(t, (c, 3), device)?,
            counts,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_object_left_out_of_the_symmetric_set_has_the_identity_only() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bop_tiny");
        let dataset = Dataset::open(&root).unwrap();
        let loss = LossConfig::default();
        let counts = |symmetric_objects: Option<Vec<u32>>| {
            let data = DataConfig { symmetric_objects, ..DataConfig::default() };
            let s = LossSymmetries::new(&dataset, &[1, 2], &data, &loss).unwrap();
            (s.count(0), s.count(1))
        };
        assert_eq!(
            counts(None),
            (1, 4),
            "object 2's three discrete symmetries of models_info and the identity"
        );
        assert_eq!(counts(Some(vec![2])), (1, 4));
        assert_eq!(counts(Some(vec![])), (1, 1), "object 2 left out: trained against its annotated pose");
        assert_eq!(counts(Some(vec![1])), (1, 1), "object 1 has no symmetries to take the minimum over");
    }
}
