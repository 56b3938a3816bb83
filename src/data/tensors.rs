//! A batch of samples as tensors on the training device.

use crate::data::sample::Sample;
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::model::{CascadeInput, InputRow, LossSymmetries, PoseTarget};
use candle_core::{Device, Tensor};

/// A batch of B samples as the cascade's input and the GT poses its loss compares against (f32).
#[derive(Debug, Clone)]
pub struct BatchTensors {
    /// Crops, intrinsics, boxes and object indices.
    pub input: CascadeInput,
    /// GT rotations and translations in radius units.
    pub target: PoseTarget,
}

fn k_values(k: &Intrinsics) -> [f32; 9] {
    k.row_major().map(|v| v as f32)
}

/// Checks that every value a sample hands the model is finite in f32: an [`Error::NonFinite`] naming the
/// sample and the value otherwise.
fn check_finite(s: &Sample) -> Result<()> {
    let p = s.pose_radius_units();
    let small = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let values: [(&str, Vec<f32>); 5] = [
        ("K of the crop", k_values(&s.k_crop).to_vec()),
        ("K of the image", k_values(&s.k_full).to_vec()),
        ("the box", small(&[s.bbox.x, s.bbox.y, s.bbox.w, s.bbox.h])),
        ("the GT rotation", small(&p.r_row_major())),
        ("the GT translation / radius", small(&[p.t.x, p.t.y, p.t.z])),
    ];
    for (what, v) in
        std::iter::once(("the crop", s.crop.as_slice())).chain(values.iter().map(|(w, v)| (*w, v.as_slice())))
    {
        if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
            return Err(Error::non_finite(
                format!("the input of scene {} image {} gt {}", s.scene_id, s.im_id, s.gt_id),
                format!("holds {bad} in {what} (as f32)"),
            ));
        }
    }
    Ok(())
}

impl BatchTensors {
    /// Stacks `samples` (all with crops of one size) onto `device`, with the symmetric GT poses of
    /// `symmetries` in the target (none without). A value that is not finite in f32 is an
    /// [`Error::NonFinite`] naming its sample.
    pub fn new(samples: &[Sample], symmetries: Option<&LossSymmetries>, device: &Device) -> Result<Self> {
        samples.iter().try_for_each(check_finite)?;
        let b = samples.len();
        let first = samples.first().ok_or_else(|| Error::argument("batch", "has no sample".to_string()))?;
        let size = ((first.crop.len() / 3) as f64).sqrt() as usize;
        if samples.iter().any(|s| s.crop.len() != 3 * size * size) {
            return Err(Error::argument("batch", "crops of different sizes".to_string()));
        }
        let mut r_gt = Vec::with_capacity(9 * b);
        let mut t_gt = Vec::with_capacity(3 * b);
        for s in samples {
            let p = s.pose_radius_units();
            r_gt.extend(p.r_row_major().map(|v| v as f32));
            t_gt.extend([p.t.x, p.t.y, p.t.z].map(|v| v as f32));
        }
        let rows: Vec<InputRow> = samples
            .iter()
            .map(|s| InputRow {
                crop: &s.crop,
                k_crop: &s.k_crop,
                k_full: &s.k_full,
                bbox: &s.bbox,
                obj_index: s.obj_index as u32,
                rays: None,
            })
            .collect();
        let input = CascadeInput::stack(&rows, size, device)?;
        let symmetric = match symmetries {
            Some(sym) => {
                let rows: Vec<_> = samples.iter().map(|s| (s.obj_index, s.pose_radius_units())).collect();
                sym.targets(&rows, device)?
            }
            None => None,
        };
        let target = PoseTarget {
            r: Tensor::from_vec(r_gt, (b, 3, 3), device)?,
            t: Tensor::from_vec(t_gt, (b, 3), device)?,
            symmetric,
        };
        Ok(BatchTensors { input, target })
    }
}
