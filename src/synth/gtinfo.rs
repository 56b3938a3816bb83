//! Masks and `scene_gt_info.json` entries as the BOP toolkit's `calc_gt_masks.py` and `calc_gt_info.py`
//! define them.
//!
//! - `mask`: pixels where the object rendered alone has depth > 0.
//! - `mask_visib` (toolkit's "bop19" rule): mask pixels where the scene depth is 0 or the object's rendered
//!   distance ≤ the scene distance + `delta` (15 mm); distances are z-depths times each pixel's ray length.
//! - `bbox_obj`, `px_count_all`: on a canvas three times the image size (principal point shifted by the
//!   image size), so parts cut off by the border count; boxes are [x, y, x_max − x_min, y_max − y_min].
//! - `px_count_valid`: mask pixels with non-zero scene depth; `visib_fract` = px_count_visib / px_count_all.

use crate::bop::format::GtInfo;
use crate::pose::{Intrinsics, Pose};
use crate::render::{depth_to_distance, render_depth, PreparedMesh, RenderTarget};
use nalgebra::Vector3;

/// The BOP toolkit's default visibility tolerance, mm.
pub const VISIB_DELTA_MM: f32 = 15.0;

/// Masks and info of one ground-truth instance.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceGt {
    /// Amodal silhouette in the image, row-major, true = object.
    pub mask: Vec<bool>,
    /// Visible part of the silhouette.
    pub mask_visib: Vec<bool>,
    /// The `scene_gt_info.json` entry.
    pub info: GtInfo,
}

/// Computes masks and info of one instance against the scene depth (mm, 0 = no measurement).
pub fn instance_gt(
    mesh: &PreparedMesh,
    pose: &Pose,
    k: &Intrinsics,
    width: usize,
    height: usize,
    scene_depth_mm: &[f32],
) -> InstanceGt {
    let target = RenderTarget { width, height, k: *k };
    let depth = render_depth(&[(mesh, *pose, 1)], &target).depth;
    let mask: Vec<bool> = depth.iter().map(|&z| z > 0.0).collect();
    let (px_count_all, bbox_obj) = if fully_inside(mesh, pose, k, width, height) {
        (count(&mask), bbox(&mask, width))
    } else {
        let big = RenderTarget {
            width: 3 * width,
            height: 3 * height,
            k: Intrinsics { cx: k.cx + width as f64, cy: k.cy + height as f64, ..*k },
        };
        let large: Vec<bool> =
            render_depth(&[(mesh, *pose, 1)], &big).depth.iter().map(|&z| z > 0.0).collect();
        let b = bbox(&large, 3 * width);
        let b = if b[0] < 0.0 { b } else { [b[0] - width as f64, b[1] - height as f64, b[2], b[3]] };
        (count(&large), b)
    };
    let d_model = depth_to_distance(&depth, width, k);
    let d_scene = depth_to_distance(scene_depth_mm, width, k);
    let mask_visib: Vec<bool> = (0..mask.len())
        .map(|i| mask[i] && (d_scene[i] == 0.0 || d_model[i] - d_scene[i] <= VISIB_DELTA_MM))
        .collect();
    let px_count_valid = mask.iter().zip(scene_depth_mm).filter(|(&m, &d)| m && d > 0.0).count() as u64;
    let px_count_visib = count(&mask_visib);
    let info = GtInfo {
        bbox_obj,
        bbox_visib: bbox(&mask_visib, width),
        px_count_all,
        px_count_valid,
        px_count_visib,
        visib_fract: if px_count_all > 0 { px_count_visib as f64 / px_count_all as f64 } else { 0.0 },
    };
    InstanceGt { mask, mask_visib, info }
}

/// Whether every vertex lies in front of the camera and projects inside the image, so that the
/// silhouette cannot be cut by the border.
fn fully_inside(mesh: &PreparedMesh, pose: &Pose, k: &Intrinsics, width: usize, height: usize) -> bool {
    mesh.vertices().iter().all(|v| {
        let p = pose.apply(&Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64));
        if p.z <= 0.0 {
            return false;
        }
        let q = k.project(&p);
        q.x >= 0.0 && q.y >= 0.0 && q.x <= width as f64 && q.y <= height as f64
    })
}

fn count(mask: &[bool]) -> u64 {
    mask.iter().filter(|&&m| m).count() as u64
}

/// [x, y, x_max − x_min, y_max − y_min] of the true pixels, or [-1, -1, -1, -1] when there are none.
pub fn bbox(mask: &[bool], width: usize) -> [f64; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        let (x, y) = (i % width, i / width);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if x0 == usize::MAX {
        [-1.0; 4]
    } else {
        [x0 as f64, y0 as f64, (x1 - x0) as f64, (y1 - y0) as f64]
    }
}
