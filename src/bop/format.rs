//! The on-disk JSON schemas of a BOP dataset, shared by the reader and by `dprost synth`'s writer.
//!
//! Maps keyed by image or object id use `BTreeMap<u32, _>`: serde_json reads and writes their keys as
//! strings ("0", "1", …) and keeps them in numeric order, as the BOP toolkit writes them.

#![allow(non_snake_case)]

use super::json_forms;
use crate::geometry::Pose;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One ground-truth instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInstance {
    /// Row-major model-to-camera rotation (read from a flat or a nested 3×3 list).
    #[serde(deserialize_with = "json_forms::cam_r_m2c")]
    pub cam_R_m2c: [f64; 9],
    /// Model-to-camera translation in mm (read from a flat or a nested 3×1 list).
    #[serde(deserialize_with = "json_forms::cam_t_m2c")]
    pub cam_t_m2c: [f64; 3],
    /// Object id (read also from an integral float, `1.0`).
    #[serde(deserialize_with = "json_forms::obj_id")]
    pub obj_id: u32,
}

/// `scene_gt.json`: image id → instances, in gt-id order.
pub type SceneGt = BTreeMap<u32, Vec<GtInstance>>;

/// One entry of `scene_gt_info.json`, parallel to the image's `scene_gt` list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInfo {
    /// Box of the whole silhouette [x, y, w, h] (w = x_max − x_min, no +1).
    #[serde(serialize_with = "integral_box")]
    pub bbox_obj: [f64; 4],
    /// Box of the visible part; [-1, -1, -1, -1] when nothing is visible.
    #[serde(serialize_with = "integral_box")]
    pub bbox_visib: [f64; 4],
    /// Pixels of the silhouette, counted on an enlarged canvas.
    pub px_count_all: u64,
    /// Silhouette pixels with a valid depth measurement.
    pub px_count_valid: u64,
    /// Visible silhouette pixels.
    pub px_count_visib: u64,
    /// px_count_visib / px_count_all.
    pub visib_fract: f64,
}

/// Which box of a [`GtInfo`] entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtBox {
    /// `bbox_obj`: the amodal box of the whole projected object.
    #[default]
    BboxObj,
    /// `bbox_visib`: the box of the visible part.
    BboxVisib,
}

impl GtInfo {
    /// The box `which` asks for, [x, y, w, h].
    pub fn bbox(&self, which: GtBox) -> [f64; 4] {
        match which {
            GtBox::BboxObj => self.bbox_obj,
            GtBox::BboxVisib => self.bbox_visib,
        }
    }
}

/// Writes a box as integers when every coordinate is whole, as the BOP toolkit does.
fn integral_box<S: serde::Serializer>(b: &[f64; 4], s: S) -> Result<S::Ok, S::Error> {
    if b.iter().all(|v| v.fract() == 0.0 && v.abs() < 1e15) {
        [b[0] as i64, b[1] as i64, b[2] as i64, b[3] as i64].serialize(s)
    } else {
        b.serialize(s)
    }
}

/// `scene_gt_info.json`: image id → per-instance info.
pub type SceneGtInfo = BTreeMap<u32, Vec<GtInfo>>;

/// One entry of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraEntry {
    /// Row-major 3×3 intrinsics (read from a flat or a nested list).
    #[serde(deserialize_with = "json_forms::cam_k")]
    pub cam_K: [f64; 9],
    /// Depth PNG value × depth_scale = millimetres; needed only where the image's depth is read
    /// (`Scene::depth_scale` names the file, image and field where it is absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<f64>,
    /// Optional world-to-camera rotation.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "json_forms::cam_r_w2c")]
    pub cam_R_w2c: Option<[f64; 9]>,
    /// Optional world-to-camera translation (mm).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "json_forms::cam_t_w2c")]
    pub cam_t_w2c: Option<[f64; 3]>,
}

/// `scene_camera.json`: image id → camera.
pub type SceneCamera = BTreeMap<u32, CameraEntry>;

/// The dataset-level `camera*.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetCamera {
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Depth PNG value × depth_scale = millimetres (dprost reads each image's from `scene_camera.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<f64>,
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Image height in pixels.
    pub height: u32,
    /// Image width in pixels.
    pub width: u32,
}

/// A continuous symmetry of `models_info.json`: rotation about `axis` through `offset` (mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContinuousSymmetry {
    /// Rotation axis in model coordinates.
    pub axis: [f64; 3],
    /// A point on the axis, in mm.
    pub offset: [f64; 3],
}

/// One object's entry in `models_info.json`.
///
/// Only `diameter` (and the symmetries) is required, as in the BOP toolkit's evaluation; the bounding box
/// (`min_*`, `size_*`, used to draw `--box3d`) may be absent, and [`Dataset`](super::Dataset) then computes it
/// from the mesh when it reads the file (until then its fields read as NaN, which JSON cannot hold).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Largest distance between two vertices, mm.
    pub diameter: f64,
    /// Bounding box minimum x.
    #[serde(default = "absent")]
    pub min_x: f64,
    /// Bounding box minimum y.
    #[serde(default = "absent")]
    pub min_y: f64,
    /// Bounding box minimum z.
    #[serde(default = "absent")]
    pub min_z: f64,
    /// Bounding box size x.
    #[serde(default = "absent")]
    pub size_x: f64,
    /// Bounding box size y.
    #[serde(default = "absent")]
    pub size_y: f64,
    /// Bounding box size z.
    #[serde(default = "absent")]
    pub size_z: f64,
    /// Discrete symmetries, each a row-major 4×4 with translation in mm (read from flat or nested lists).
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "json_forms::symmetries_discrete"
    )]
    pub symmetries_discrete: Vec<[f64; 16]>,
    /// Continuous symmetries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub symmetries_continuous: Vec<ContinuousSymmetry>,
}

/// The value of a bounding-box field that the file does not give.
fn absent() -> f64 {
    f64::NAN
}

impl ModelInfo {
    /// The names of the bounding-box fields the entry lacks (empty when it has the box).
    pub fn missing_box_fields(&self) -> Vec<&'static str> {
        let fields = [
            ("min_x", self.min_x),
            ("min_y", self.min_y),
            ("min_z", self.min_z),
            ("size_x", self.size_x),
            ("size_y", self.size_y),
            ("size_z", self.size_z),
        ];
        fields.iter().filter(|(_, v)| v.is_nan()).map(|(name, _)| *name).collect()
    }

    /// Sets the bounding box to the one from `lo` to `hi` (mm).
    pub fn set_box(&mut self, lo: [f64; 3], hi: [f64; 3]) {
        [self.min_x, self.min_y, self.min_z] = lo;
        [self.size_x, self.size_y, self.size_z] = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    }

    /// Whether the object has any symmetry recorded.
    pub fn is_symmetric(&self) -> bool {
        !self.symmetries_discrete.is_empty() || !self.symmetries_continuous.is_empty()
    }

    /// Why the entry cannot be used, naming its field: a diameter that is not positive, a discrete
    /// symmetry that is not a rigid 4×4 (a rotation, finite translation, last row 0 0 0 1), or a continuous
    /// one with a zero or non-finite axis or offset.
    pub fn defect(&self) -> Option<String> {
        if !(self.diameter.is_finite() && self.diameter > 0.0) {
            return Some(format!("diameter: must be a positive number, found {}", self.diameter));
        }
        let missing = self.missing_box_fields();
        if !missing.is_empty() && missing.len() < 6 {
            return Some(format!(
                "the bounding box lacks {}: give all of min_x, min_y, min_z, size_x, size_y, size_z or none \
                 (then it is computed from the mesh)",
                missing.join(", ")
            ));
        }
        for (k, m) in self.symmetries_discrete.iter().enumerate() {
            let pose = Pose::from_row_major_4x4(m);
            if let Some(why) = pose.rotation_defect() {
                return Some(format!("symmetries_discrete[{k}]: {why}"));
            }
            if m[12..] != [0.0, 0.0, 0.0, 1.0] || !pose.t.iter().all(|v| v.is_finite()) {
                return Some(format!(
                    "symmetries_discrete[{k}]: not a rigid transform (last row 0 0 0 1, finite translation)"
                ));
            }
        }
        for (k, s) in self.symmetries_continuous.iter().enumerate() {
            let norm = s.axis.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm.is_finite() && norm > 0.0 && s.offset.iter().all(|v| v.is_finite())) {
                return Some(format!(
                    "symmetries_continuous[{k}]: axis {:?}, offset {:?}: expected a non-zero axis and \
                     finite numbers",
                    s.axis, s.offset
                ));
            }
        }
        None
    }
}

/// `models_info.json`: object id → info.
pub type ModelsInfo = BTreeMap<u32, ModelInfo>;

/// One entry of `test_targets_bop19.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Target {
    /// Image id.
    pub im_id: u32,
    /// Number of instances of the object to find in the image.
    pub inst_count: u32,
    /// Object id.
    pub obj_id: u32,
    /// Scene id.
    pub scene_id: u32,
}

/// One entry of `test_targets_bop24.json`: an image whose GT instances all count in the 6D detection task
/// (a `test_targets_bop19.json` entry reads as its image too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageTarget {
    /// Image id.
    pub im_id: u32,
    /// Scene id.
    pub scene_id: u32,
}
