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
use crate::geometry::{Intrinsics, Pose};
use crate::render::{render_depth, PreparedMesh, RenderTarget};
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
    let (px_count_all, bbox_obj) = match projected_extent(mesh, pose, k) {
        Some((x0, y0, x1, y1)) if x0 >= 0.0 && y0 >= 0.0 && x1 <= width as f64 && y1 <= height as f64 => {
            (count(&mask), bbox(&mask, width))
        }
        extent => large_canvas_silhouette(mesh, pose, k, width, height, extent),
    };
    let mask_visib: Vec<bool> = (0..mask.len())
        .map(|i| {
            // (d_model − d_scene) with both distances = z · ray length, as `depth_im_to_dist_im_fast`.
            let (x, y) = (((i % width) as f64 - k.cx) / k.fx, ((i / width) as f64 - k.cy) / k.fy);
            let ray = (1.0 + x * x + y * y).sqrt();
            mask[i]
                && (scene_depth_mm[i] == 0.0
                    || ((depth[i] as f64 - scene_depth_mm[i] as f64) * ray) as f32 <= VISIB_DELTA_MM)
        })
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

/// The extent [x_min, y_min, x_max, y_max] of the projected vertices, or `None` if a vertex is not in
/// front of the camera. The silhouette lies inside it.
fn projected_extent(mesh: &PreparedMesh, pose: &Pose, k: &Intrinsics) -> Option<(f64, f64, f64, f64)> {
    let mut e = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for v in mesh.vertices() {
        let p = pose.apply(&Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64));
        if p.z <= 0.0 {
            return None;
        }
        let q = k.project(&p);
        e = (e.0.min(q.x), e.1.min(q.y), e.2.max(q.x), e.3.max(q.y));
    }
    Some(e)
}

/// Pixel count and box of the silhouette on the toolkit's canvas three times the image size (image at
/// its centre), rendering only the part of that canvas the projected vertices can reach.
fn large_canvas_silhouette(
    mesh: &PreparedMesh,
    pose: &Pose,
    k: &Intrinsics,
    width: usize,
    height: usize,
    extent: Option<(f64, f64, f64, f64)>,
) -> (u64, [f64; 4]) {
    let (w, h) = (width as f64, height as f64);
    let (x0, y0, x1, y1) = match extent {
        Some((a, b, c, d)) => (
            a.floor().clamp(-w, 2.0 * w),
            b.floor().clamp(-h, 2.0 * h),
            (c.ceil() + 1.0).clamp(-w, 2.0 * w),
            (d.ceil() + 1.0).clamp(-h, 2.0 * h),
        ),
        None => (-w, -h, 2.0 * w, 2.0 * h),
    };
    let (cw, ch) = ((x1 - x0) as usize, (y1 - y0) as usize);
    if cw == 0 || ch == 0 {
        return (0, [-1.0; 4]);
    }
    let canvas = RenderTarget { width: cw, height: ch, k: Intrinsics { cx: k.cx - x0, cy: k.cy - y0, ..*k } };
    let sil: Vec<bool> = render_depth(&[(mesh, *pose, 1)], &canvas).depth.iter().map(|&z| z > 0.0).collect();
    let b = bbox(&sil, cw);
    let b = if b[0] < 0.0 { b } else { [b[0] + x0, b[1] + y0, b[2], b[3]] };
    (count(&sil), b)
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
