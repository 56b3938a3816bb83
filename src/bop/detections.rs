//! 2-D detections in the two public forms: the BOP'22 COCO-style list and the GDR-Net/CDPN map.

use crate::error::{Error, Result};
use crate::geometry::BBox;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One detected object: its image, object id, box [x, y, w, h] in pixels, and confidence.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// The box in full-image pixels.
    pub bbox: BBox,
    /// Detector confidence.
    pub score: f64,
}

/// An entry of the BOP'22 COCO-style list.
#[derive(Deserialize)]
struct CocoEntry {
    scene_id: u32,
    image_id: u32,
    category_id: u32,
    bbox: [f64; 4],
    score: f64,
}

/// An entry of the GDR-Net/CDPN map's per-image lists.
#[derive(Deserialize)]
struct MapEntry {
    obj_id: u32,
    bbox_est: [f64; 4],
    score: f64,
}

/// Reads detections: a JSON list of `{scene_id, image_id, category_id, bbox, score}` (BOP'22) or a map
/// `{"SCENE/IM": [{obj_id, bbox_est, score}]}` (GDR-Net/CDPN). Boxes with w or h ≤ 0 are errors.
pub fn read_detections(path: &Path) -> Result<Vec<Detection>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let json = |source| Error::json(path.to_path_buf(), source);
    let mut out = Vec::new();
    match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'[') => {
            let entries: Vec<CocoEntry> = serde_json::from_slice(&bytes).map_err(json)?;
            for e in entries {
                out.push(Detection {
                    scene_id: e.scene_id,
                    im_id: e.image_id,
                    obj_id: e.category_id,
                    bbox: BBox::from_xywh(e.bbox),
                    score: e.score,
                });
            }
        }
        Some(b'{') => {
            let map: BTreeMap<String, Vec<MapEntry>> = serde_json::from_slice(&bytes).map_err(json)?;
            for (key, entries) in map {
                let parsed = key.split_once('/').and_then(|(s, i)| Some((s.parse().ok()?, i.parse().ok()?)));
                let (scene_id, im_id) = parsed.ok_or_else(|| {
                    Error::malformed(
                        path,
                        None,
                        format!("key '{key}': expected 'SCENE/IMAGE' (two integers)"),
                    )
                })?;
                for e in entries {
                    out.push(Detection {
                        scene_id,
                        im_id,
                        obj_id: e.obj_id,
                        bbox: BBox::from_xywh(e.bbox_est),
                        score: e.score,
                    });
                }
            }
        }
        _ => {
            return Err(Error::malformed(
                path,
                Some(1),
                "expected a JSON list (BOP'22 detections) or an object keyed by 'SCENE/IMAGE' (GDR-Net)",
            ))
        }
    }
    if let Some(d) = out.iter().find(|d| !(d.bbox.w > 0.0 && d.bbox.h > 0.0)) {
        return Err(Error::malformed(
            path,
            None,
            format!(
                "scene {} image {} object {}: box [x, y, w, h] needs w, h > 0, found {:?}",
                d.scene_id,
                d.im_id,
                d.obj_id,
                [d.bbox.x, d.bbox.y, d.bbox.w, d.bbox.h]
            ),
        ));
    }
    Ok(out)
}
