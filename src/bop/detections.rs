//! 2-D detections in the two public forms: the BOP'22 COCO-style list and the GDR-Net/CDPN map, whose keys
//! may also be image names for images outside a BOP folder.

use crate::error::{Error, Result};
use crate::geometry::BBox;
use crate::util::fs::{parse_json, read_text};
use crate::util::json::UniqueMap;
use serde::Deserialize;
use std::collections::HashMap;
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

/// The image a detection belongs to: BOP's scene and image ids, or an image name (a map key that is not
/// `SCENE/IMAGE`).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ImageKey {
    /// Scene and image id.
    Bop {
        /// Scene id.
        scene_id: u32,
        /// Image id.
        im_id: u32,
    },
    /// A name as the file wrote it, e.g. `frame_0001.png` or `frame_0001`.
    Name(String),
}

/// A detection keyed by its image, its box not yet checked.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyedDetection {
    /// The image.
    pub image: ImageKey,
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

/// An entry of the GDR-Net/CDPN map's per-image lists (`bbox` is accepted for `bbox_est`, and a missing
/// score is 1).
#[derive(Deserialize)]
struct MapEntry {
    obj_id: u32,
    #[serde(alias = "bbox")]
    bbox_est: [f64; 4],
    #[serde(default = "one")]
    score: f64,
}

fn one() -> f64 {
    1.0
}

/// Reads detections keyed by image: a JSON list of `{scene_id, image_id, category_id, bbox, score}`
/// (BOP'22) or a map `{"KEY": [{obj_id, bbox_est, score}]}` (GDR-Net/CDPN) whose keys are `SCENE/IMAGE` or
/// image names; two map keys that spell one `SCENE/IMAGE` (`1/0` and `000001/000000`) are refused, as which
/// is meant is not clear. Boxes are returned as written.
pub fn read_keyed_detections(path: &Path) -> Result<Vec<KeyedDetection>> {
    let text = read_text(path)?;
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'[') => {
            let entries: Vec<CocoEntry> = parse_json(path, bytes)?;
            for e in entries {
                out.push(KeyedDetection {
                    image: ImageKey::Bop { scene_id: e.scene_id, im_id: e.image_id },
                    obj_id: e.category_id,
                    bbox: BBox::from_xywh(e.bbox),
                    score: e.score,
                });
            }
        }
        Some(b'{') => {
            let UniqueMap(map) = parse_json::<UniqueMap<Vec<MapEntry>>>(path, bytes)?;
            let mut spelled: HashMap<(u32, u32), String> = HashMap::new();
            for (key, entries) in map {
                let bop = key.split_once('/').and_then(|(s, i)| Some((s.parse().ok()?, i.parse().ok()?)));
                let image = match bop {
                    Some((scene_id, im_id)) => {
                        if let Some(first) = spelled.insert((scene_id, im_id), key.clone()) {
                            return Err(Error::malformed(
                                path,
                                None,
                                format!("entries `{first}` and `{key}` name the same image: keep one"),
                            ));
                        }
                        ImageKey::Bop { scene_id, im_id }
                    }
                    None => ImageKey::Name(key),
                };
                for e in entries {
                    out.push(KeyedDetection {
                        image: image.clone(),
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
    Ok(out)
}

/// Reads the detections of a BOP split (see [`read_keyed_detections`]): every map key must be
/// `SCENE/IMAGE`, and boxes with w or h ≤ 0 are errors.
pub fn read_detections(path: &Path) -> Result<Vec<Detection>> {
    let mut out = Vec::new();
    for d in read_keyed_detections(path)? {
        let (scene_id, im_id) = match d.image {
            ImageKey::Bop { scene_id, im_id } => (scene_id, im_id),
            ImageKey::Name(key) => {
                return Err(Error::malformed(
                    path,
                    None,
                    format!("key '{key}': expected 'SCENE/IMAGE' (two integers)"),
                ))
            }
        };
        if !(d.bbox.w > 0.0 && d.bbox.h > 0.0) {
            return Err(Error::malformed(
                path,
                None,
                format!(
                    "scene {scene_id} image {im_id} object {}: box [x, y, w, h] needs w, h > 0, found {:?}",
                    d.obj_id,
                    [d.bbox.x, d.bbox.y, d.bbox.w, d.bbox.h]
                ),
            ));
        }
        out.push(Detection { scene_id, im_id, obj_id: d.obj_id, bbox: d.bbox, score: d.score });
    }
    Ok(out)
}
