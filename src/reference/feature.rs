//! Carved reference features on disk: a safetensors file with `rgb` [3, S, S, S] and `mask` [S, S, S]
//! (f32, index order `[z][y][x]`) and metadata naming the object, its radius, S, the chosen views, the
//! format version and, since the carving record was added, the rest of the carving's settings (`carving`,
//! see [`Carving`]). The projector and the trainer load them with [`ReferenceFeature::load`]; a file's
//! metadata alone is read by [`read_header`].

use super::record::Carving;
use crate::compat::Compat;
use crate::error::{Error, Result};
use crate::util::fs::write_safetensors_atomic;
use candle_core::{Device, Tensor};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The value of the `format` metadata key.
pub const FORMAT_NAME: &str = "dprost-reference";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// One view the feature was carved from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceView {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Ground-truth id within the image.
    pub gt_id: u32,
    /// Model-to-camera rotation, row-major (BOP's `cam_R_m2c`).
    pub rotation: [f64; 9],
    /// Model-to-camera translation in mm (BOP's `cam_t_m2c`).
    pub translation: [f64; 3],
}

/// An object's reference feature: the carved RGB and mask volumes and where they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceFeature {
    /// BOP object id.
    pub obj_id: u32,
    /// The radius r (mm) that normalises the object frame: the canvas [−1, 1]³ spans ±r.
    pub radius: f64,
    /// The side S of the volume in voxels.
    pub size: usize,
    /// Planar RGB `[3, S, S, S]`, index order `[c][z][y][x]`.
    pub rgb: Vec<f32>,
    /// Mask `[S, S, S]`, index order `[z][y][x]`.
    pub mask: Vec<f32>,
    /// The reference views, in the order they were chosen.
    pub views: Vec<ReferenceView>,
    /// The conventions it was carved under (the metadata key `compat`, left out for dprost's).
    pub compat: Compat,
}

/// What a reference file's metadata says: everything but the volumes.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceHeader {
    /// BOP object id.
    pub obj_id: u32,
    /// The radius r (mm) of the object frame.
    pub radius: f64,
    /// The side S of the volume in voxels.
    pub size: usize,
    /// The reference views, in the order they were chosen.
    pub views: Vec<ReferenceView>,
    /// The conventions it was carved under.
    pub compat: Compat,
    /// The rest of the carving's settings; `None` in a file written before they were recorded.
    pub carving: Option<Carving>,
}

/// Reads the metadata of the reference file `path` from its safetensors header alone (the volumes are not
/// read), with the errors of [`ReferenceFeature::load`] for a file that is not a reference.
pub fn read_header(path: &Path) -> Result<ReferenceHeader> {
    let bad = |msg: String| Error::malformed(path.to_path_buf(), None, msg);
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|_| bad(format!("{size} bytes: not a readable safetensors file")))?;
    let n = u64::from_le_bytes(len);
    if n > size - 8 {
        return Err(bad(format!("its header would take {n} bytes of the {} after its length", size - 8)));
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).map_err(|e| Error::io(path, e))?;
    let header: serde_json::Value = serde_json::from_slice(&header)
        .map_err(|e| bad(format!("not a readable safetensors file (truncated or corrupt?): {e}")))?;
    let meta: HashMap<String, String> = header
        .get("__metadata__")
        .map(|m| serde_json::from_value(m.clone()))
        .transpose()
        .map_err(|e| bad(format!("its metadata is not a map of strings: {e}")))?
        .unwrap_or_default();
    parse_header(path, &meta)
}

/// The header that the metadata `meta` of the file `path` describe, checked as [`ReferenceFeature::load`]
/// says.
fn parse_header(path: &Path, meta: &HashMap<String, String>) -> Result<ReferenceHeader> {
    let bad = |msg: String| Error::malformed(path.to_path_buf(), None, msg);
    let key = |name: &str| {
        meta.get(name)
            .ok_or_else(|| bad(format!("metadata key `{name}` missing; not a dprost reference feature")))
    };
    let format = key("format")?;
    if format != FORMAT_NAME {
        return Err(bad(format!("metadata `format` is `{format}`; expected `{FORMAT_NAME}`")));
    }
    let version = key("version")?;
    if version.parse::<u32>().ok() != Some(FORMAT_VERSION) {
        return Err(bad(format!(
            "format version `{version}`; this build reads version {FORMAT_VERSION} (re-run `dprost carve`)"
        )));
    }
    let number = |name: &str| -> Result<f64> {
        let v = key(name)?;
        v.parse::<f64>().map_err(|_| bad(format!("metadata `{name}` = `{v}` is not a number")))
    };
    let integer = |name: &str| -> Result<u64> {
        let v = key(name)?;
        v.parse::<u64>().map_err(|_| bad(format!("metadata `{name}` = `{v}` is not a non-negative integer")))
    };
    let obj_id =
        u32::try_from(integer("obj_id")?).map_err(|_| bad("metadata `obj_id` is too large".into()))?;
    let radius = number("radius")?;
    let size = usize::try_from(integer("size")?).map_err(|_| bad("metadata `size` is too large".into()))?;
    if size == 0 || size > 4096 {
        return Err(bad(format!("metadata `size` = {size}; expected 1 to 4096")));
    }
    let views: Vec<ReferenceView> = serde_json::from_str(key("views")?)
        .map_err(|e| bad(format!("metadata `views` is not a list of views: {e}")))?;
    let compat = match meta.get("compat").map(String::as_str) {
        None => Compat::Dprost,
        Some("official") => Compat::Official,
        Some(other) => return Err(bad(format!("metadata `compat` is `{other}`; expected `official`"))),
    };
    let carving = meta
        .get("carving")
        .map(|c| serde_json::from_str(c))
        .transpose()
        .map_err(|e| bad(format!("metadata `carving` is not a carving record: {e}")))?;
    Ok(ReferenceHeader { obj_id, radius, size, views, compat, carving })
}

/// The file of object `obj_id`'s reference feature in `dir`: `dir/obj_{id:06}.safetensors`.
pub fn reference_path(dir: &Path, obj_id: u32) -> PathBuf {
    dir.join(format!("obj_{obj_id:06}.safetensors"))
}

/// The preview image of object `obj_id`'s reference feature in `dir`: `dir/obj_{id:06}_preview.png`.
pub fn preview_path(dir: &Path, obj_id: u32) -> PathBuf {
    dir.join(format!("obj_{obj_id:06}_preview.png"))
}

/// Removes from `dir` the temporary files (`obj_*.safetensors.tmp`, `obj_*_preview.png.tmp`) that a write of
/// a reference or preview cut off left there, returning their paths; a missing `dir` holds none.
pub fn remove_stale_temps(dir: &Path) -> Result<Vec<PathBuf>> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(Vec::new()) };
    let mut removed = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let ours = name.ends_with(".safetensors.tmp") || name.ends_with("_preview.png.tmp");
        if name.starts_with("obj_") && ours && path.is_file() {
            crate::util::fs::remove_file_if_exists(&path)?;
            removed.push(path);
        }
    }
    removed.sort();
    Ok(removed)
}

fn to_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl ReferenceFeature {
    /// Checks that the volumes have the lengths S implies, hold finite values only, the mask keeps at least one
    /// voxel, and the radius is positive.
    fn check(&self, path: &Path) -> Result<()> {
        let bad = |msg: String| Err(Error::malformed(path.to_path_buf(), None, msg));
        let n = self.size.pow(3);
        if self.size == 0 {
            return bad("volume size S = 0; expected at least 1".into());
        }
        if self.rgb.len() != 3 * n || self.mask.len() != n {
            return bad(format!(
                "rgb has {} values and mask {}; S = {} needs {} and {}",
                self.rgb.len(),
                self.mask.len(),
                self.size,
                3 * n,
                n
            ));
        }
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return bad(format!("radius {} mm; expected a positive number", self.radius));
        }
        for (name, values) in [("rgb", &self.rgb), ("mask", &self.mask)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                let (c, rest) = (i / n, i % n);
                let (z, y, x) =
                    (rest / (self.size * self.size), rest / self.size % self.size, rest % self.size);
                let at =
                    if name == "rgb" { format!("[{c}][{z}][{y}][{x}]") } else { format!("[{z}][{y}][{x}]") };
                return bad(format!(
                    "{name}{at} is {}; a reference feature holds finite values only",
                    values[i]
                ));
            }
        }
        if self.mask.iter().all(|&m| m < 0.5) {
            return Err(Error::data(
                path.display().to_string(),
                format!(
                    "object {}'s reference holds no voxel of the object (every mask value below 0.5): it was \
                     carved from masks that are empty where the object is; carve it again (`dprost carve`)",
                    self.obj_id
                ),
            ));
        }
        Ok(())
    }

    /// Writes the feature to `path` as safetensors with metadata, atomically, without a carving record (as
    /// files were written before the record was added); [`super::Carved::save`] writes one.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.save_with(path, None)
    }

    /// Writes the feature to `path` as safetensors with metadata, `carving` among them where given,
    /// atomically.
    pub fn save_with(&self, path: &Path, carving: Option<&Carving>) -> Result<()> {
        self.check(path)?;
        let st_err = |e: &dyn std::fmt::Display| Error::malformed(path.to_path_buf(), None, e.to_string());
        let s = self.size;
        let rgb = to_bytes(&self.rgb);
        let mask = to_bytes(&self.mask);
        let views = serde_json::to_string(&self.views).map_err(|e| st_err(&e))?;
        let mut metadata = HashMap::from([
            ("format".to_string(), FORMAT_NAME.to_string()),
            ("version".to_string(), FORMAT_VERSION.to_string()),
            ("obj_id".to_string(), self.obj_id.to_string()),
            ("radius".to_string(), self.radius.to_string()),
            ("size".to_string(), s.to_string()),
            ("layout".to_string(), "zyx".to_string()),
            ("views".to_string(), views),
        ]);
        if self.compat == Compat::Official {
            metadata.insert("compat".to_string(), "official".to_string());
        }
        if let Some(carving) = carving {
            metadata.insert("carving".to_string(), serde_json::to_string(carving).map_err(|e| st_err(&e))?);
        }
        let tensors = [
            ("rgb", TensorView::new(Dtype::F32, vec![3, s, s, s], &rgb).map_err(|e| st_err(&e))?),
            ("mask", TensorView::new(Dtype::F32, vec![s, s, s], &mask).map_err(|e| st_err(&e))?),
        ];
        let bytes = safetensors::serialize(tensors, Some(metadata)).map_err(|e| st_err(&e))?;
        write_safetensors_atomic(path, &bytes)
    }

    /// Reads a feature written by [`ReferenceFeature::save`].
    ///
    /// Errors name the file and say what is wrong: not a safetensors file or truncated, not a dprost
    /// reference, another format version, a missing or malformed metadata key, a missing tensor, or a
    /// tensor of the wrong dtype or shape.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let bad = |msg: String| Error::malformed(path.to_path_buf(), None, msg);
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(format!("not a readable safetensors file (truncated or corrupt?): {e}")))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let ReferenceHeader { obj_id, radius, size, views, compat, .. } =
            parse_header(path, &header.metadata().clone().unwrap_or_default())?;
        let tensor = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let view = st.tensor(name).map_err(|_| bad(format!("tensor `{name}` missing")))?;
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!("tensor `{name}` has dtype {:?}; expected F32", view.dtype())));
            }
            if view.shape() != shape {
                return Err(bad(format!(
                    "tensor `{name}` has shape {:?}; expected {shape:?} for size {size}",
                    view.shape()
                )));
            }
            Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        };
        let rgb = tensor("rgb", &[3, size, size, size])?;
        let mask = tensor("mask", &[size, size, size])?;
        let feature = ReferenceFeature { obj_id, radius, size, rgb, mask, views, compat };
        feature.check(path)?;
        Ok(feature)
    }

    /// The volumes as f32 tensors on `device`: rgb `[3, S, S, S]` and mask `[S, S, S]`.
    pub fn tensors(&self, device: &Device) -> Result<(Tensor, Tensor)> {
        let s = self.size;
        let rgb = Tensor::from_slice(&self.rgb, (3, s, s, s), device)?;
        let mask = Tensor::from_slice(&self.mask, (s, s, s), device)?;
        Ok((rgb, mask))
    }
}
