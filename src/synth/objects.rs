//! The procedural objects (`data/objects/`) and object sets read from or written to a BOP `models/` folder.
//!
//! | id | name | size (mm) | symmetry |
//! |---|---|---|---|
//! | 1 | irregular compound of ellipsoids, a box and a peg | ≈ 150 | none |
//! | 2 | L-shaped "drill": barrel, chuck and handle | ≈ 190 | none |
//! | 3 | box 110 × 76 × 50 | 142 | three 180° rotations (colours depend on the face axis and \|x\|, \|y\|, \|z\| only) |
//! | 4 | cylinder r 35, h 110 | 130 | continuous about z (colours depend on z and the radius only, and differ between the two ends) |

use super::shapes::{MeshBuilder, Place};
use crate::bop::format::{ContinuousSymmetry, ModelInfo, ModelsInfo};
use crate::bop::models::{box_mismatch, read_model, read_models_info_file, warn_of_doubts};
use crate::error::{Error, Result};
use crate::mesh::{write_ply, Mesh};
use crate::util::fs;
use crate::util::progress::warn_note;
use nalgebra::Vector3;
use std::collections::{BTreeMap, BTreeSet};
use std::f64::consts::PI;
use std::path::Path;

/// Objects with their `models_info.json` entries, keyed by object id.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSet {
    /// Meshes by object id.
    pub meshes: BTreeMap<u32, Mesh>,
    /// models_info entries by object id.
    pub info: ModelsInfo,
    /// The bytes of each textured object's image, read (and checked to decode) when the set was loaded, so
    /// that writing and rendering do not read the file again (it may lie in the `--out` being replaced).
    pub textures: BTreeMap<u32, Vec<u8>>,
}

/// Path of an object's PLY inside a models folder: `obj_{id:06}.ply`.
pub fn model_path(dir: &Path, obj_id: u32) -> std::path::PathBuf {
    dir.join(format!("obj_{obj_id:06}.ply"))
}

impl ObjectSet {
    /// The four built-in procedural objects (deterministic; the same as `data/objects/`).
    pub fn builtin() -> Self {
        let mut meshes = BTreeMap::new();
        meshes.insert(1, compound());
        meshes.insert(2, drill());
        meshes.insert(3, sym_box());
        meshes.insert(4, cylinder());
        let mut info = BTreeMap::new();
        for (&id, mesh) in &meshes {
            let mut mi = model_info(mesh);
            match id {
                3 => mi.symmetries_discrete = box_symmetries(),
                4 => {
                    mi.symmetries_continuous =
                        vec![ContinuousSymmetry { axis: [0.0, 0.0, 1.0], offset: [0.0, 0.0, 0.0] }]
                }
                _ => {}
            }
            info.insert(id, mi);
        }
        ObjectSet { meshes, info, textures: BTreeMap::new() }
    }

    /// Reads `models_info.json` and every `obj_{id:06}.ply` it lists from `dir`, with the checks of a
    /// dataset's models (positive diameters, rigid symmetries, finite vertices), triangles in every mesh and
    /// a texture image that decodes for every `comment TextureFile`, warning of what looks wrong
    /// ([`warn_of_doubts`], a given box that contradicts the mesh, PLYs that `models_info.json` does not
    /// list); an entry without a bounding box gets its mesh's.
    pub fn load(dir: &Path) -> Result<Self> {
        let info_path = dir.join("models_info.json");
        let mut info = read_models_info_file(&info_path)?;
        if info.is_empty() {
            return Err(Error::malformed(info_path, None, "lists no objects"));
        }
        let (mut meshes, mut textures) = (BTreeMap::new(), BTreeMap::new());
        for (&id, entry) in info.iter_mut() {
            let path = model_path(dir, id);
            let mesh = read_model(&path)?;
            if mesh.faces.is_empty() {
                return Err(Error::malformed(
                    path,
                    None,
                    "has no faces (a point cloud?): synth needs a triangle mesh",
                ));
            }
            if let Some(bytes) = mesh.read_texture()? {
                mesh.decode_texture(&bytes)?;
                textures.insert(id, bytes);
            }
            if !entry.missing_box_fields().is_empty() {
                let (lo, hi) = mesh.bounds();
                entry.set_box(lo, hi);
            } else if let Some(why) = box_mismatch(&mesh, entry) {
                warn_note(&format!("{}: object {id} ({}): {why}", info_path.display(), path.display()));
            }
            warn_of_doubts(&path, &mesh, entry.diameter);
            meshes.insert(id, mesh);
        }
        warn_of_unlisted(dir, &info)?;
        Ok(ObjectSet { meshes, info, textures })
    }

    /// Writes the PLYs (with their texture images, if any, each under the name [`ObjectSet::texture_names`]
    /// gives it) and `models_info.json` into `dir` (created if needed).
    pub fn write(&self, dir: &Path) -> Result<()> {
        fs::create_dir_all(dir)?;
        let names = self.texture_names();
        for (&id, mesh) in &self.meshes {
            let texture = match (&mesh.texture_file, names.get(&id)) {
                (Some(src), Some(name)) => {
                    let bytes = match self.textures.get(&id) {
                        Some(bytes) => bytes.clone(),
                        None => std::fs::read(src).map_err(|e| mesh.texture_read_error(e))?,
                    };
                    fs::write_atomic(&dir.join(name), &bytes)?;
                    Some(name.as_str())
                }
                (Some(src), None) => {
                    return Err(Error::data(
                        format!("object {id}"),
                        format!("texture path {} has no file name", src.display()),
                    ))
                }
                (None, _) => None,
            };
            write_ply(&model_path(dir, id), mesh, texture)?;
        }
        fs::write_json_atomic(&dir.join("models_info.json"), &self.info)
    }

    /// The file name of each textured object's image in a models folder: its own where no other image has
    /// it, else prefixed with the object's PLY stem (`obj_000001_tex.png`), so that two images never share a
    /// name (objects that name the same image file share its name where it is unique).
    pub fn texture_names(&self) -> BTreeMap<u32, String> {
        let textured: Vec<(u32, &Path, String)> = self
            .meshes
            .iter()
            .filter_map(|(&id, m)| {
                let src = m.texture_file.as_deref()?;
                Some((id, src, src.file_name()?.to_string_lossy().into_owned()))
            })
            .collect();
        let mut sources: BTreeMap<&str, BTreeSet<&Path>> = BTreeMap::new();
        for (_, src, name) in &textured {
            sources.entry(name.as_str()).or_default().insert(src);
        }
        let unique = |name: &str| sources[name].len() == 1;
        let mut taken: BTreeSet<String> =
            textured.iter().filter(|(_, _, n)| unique(n)).map(|(_, _, n)| n.clone()).collect();
        let mut names = BTreeMap::new();
        for (id, _, name) in &textured {
            if unique(name) {
                names.insert(*id, name.clone());
                continue;
            }
            let mut renamed = format!("obj_{id:06}_{name}");
            while taken.contains(&renamed) {
                renamed = format!("obj_{id:06}_{renamed}");
            }
            taken.insert(renamed.clone());
            names.insert(*id, renamed);
        }
        names
    }

    /// The files [`ObjectSet::write`] writes into `dir`: each PLY, its texture image, `models_info.json`.
    pub fn files(&self, dir: &Path) -> Vec<std::path::PathBuf> {
        let textures = self.texture_names().into_values().collect::<BTreeSet<_>>();
        let models = self.meshes.keys().map(|&id| model_path(dir, id));
        models.chain(textures.iter().map(|n| dir.join(n))).chain([dir.join("models_info.json")]).collect()
    }

    /// Object ids in increasing order.
    pub fn ids(&self) -> Vec<u32> {
        self.meshes.keys().copied().collect()
    }
}

/// Warns of the `obj_NNNNNN.ply` files in `dir` whose ids `info` does not list (synth leaves them out),
/// naming them.
fn warn_of_unlisted(dir: &Path, info: &ModelsInfo) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut unlisted = Vec::new();
    for entry in entries {
        let name = entry.map_err(|e| Error::io(dir, e))?.file_name().to_string_lossy().into_owned();
        let id = name.strip_prefix("obj_").and_then(|r| r.strip_suffix(".ply"));
        let id = id.filter(|d| d.len() == 6 && d.bytes().all(|b| b.is_ascii_digit()));
        if id.and_then(|d| d.parse::<u32>().ok()).is_some_and(|id| !info.contains_key(&id)) {
            unlisted.push(name);
        }
    }
    if !unlisted.is_empty() {
        unlisted.sort();
        let one = unlisted.len() == 1;
        warn_note(&format!(
            "{}: {} {} not listed in models_info.json, so synth leaves {them} out (give {each} an entry with its \
             diameter to use {them})",
            dir.display(),
            unlisted.join(", "),
            if one { "is" } else { "are" },
            them = if one { "it" } else { "them" },
            each = if one { "it" } else { "each" },
        ));
    }
    Ok(())
}

/// Computes diameter (largest vertex-pair distance), bounding box minimum and size of a mesh, in mm.
pub fn model_info(mesh: &Mesh) -> ModelInfo {
    let pts = mesh.points_f64();
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for p in &pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let mut d2: f64 = 0.0;
    for (i, p) in pts.iter().enumerate() {
        for q in &pts[i + 1..] {
            d2 = d2.max((p - q).norm_squared());
        }
    }
    let size = hi - lo;
    ModelInfo {
        diameter: d2.sqrt(),
        min_x: lo.x,
        min_y: lo.y,
        min_z: lo.z,
        size_x: size.x,
        size_y: size.y,
        size_z: size.z,
        symmetries_discrete: Vec::new(),
        symmetries_continuous: Vec::new(),
    }
}

fn wave(x: f64) -> f64 {
    0.5 + 0.5 * x.sin()
}

fn compound() -> Mesh {
    let col = |p: Vector3<f64>| [wave(p.x / 18.0), wave(p.y / 14.0 + 1.0), wave(p.z / 11.0 + 2.0)];
    let mut b = MeshBuilder::default();
    b.ellipsoid(Vector3::new(55.0, 38.0, 30.0), 28, Place::at(0.0, 0.0, 0.0), &col);
    b.ellipsoid(
        Vector3::new(24.0, 20.0, 30.0),
        20,
        Place::at(42.0, 22.0, 26.0).rotated(Vector3::new(1.0, 0.5, 0.0), 0.6),
        &col,
    );
    b.cuboid(
        Vector3::new(18.0, 12.0, 9.0),
        8,
        Place::at(-44.0, -24.0, -8.0).rotated(Vector3::new(0.2, 0.3, 1.0), 0.7),
        &|p| [1.0 - wave(p.y / 6.0), 0.2, wave(p.x / 7.0)],
    );
    b.cylinder(
        8.0,
        22.0,
        24,
        8,
        Place::at(-10.0, 30.0, 30.0).rotated(Vector3::new(1.0, 0.0, 0.0), -0.5),
        &|p| [0.95, wave(p.z / 4.0), 0.1],
    );
    b.build_centred()
}

fn drill() -> Mesh {
    let mut b = MeshBuilder::default();
    let barrel = Place::at(10.0, 0.0, 60.0).rotated(Vector3::y(), PI / 2.0);
    b.cylinder(24.0, 60.0, 48, 24, barrel, &|p| {
        let stripe = if ((p.x + 70.0) / 20.0).floor() as i64 % 2 == 0 { 1.0 } else { 0.55 };
        [0.95 * stripe, 0.45 * stripe + 0.1 * wave(p.y / 6.0), 0.08]
    });
    b.cylinder(11.0, 16.0, 32, 8, Place::at(84.0, 0.0, 60.0).rotated(Vector3::y(), PI / 2.0), &|p| {
        [0.6, 0.6, 0.65 + 0.3 * wave(p.x / 3.0)]
    });
    b.cuboid(
        Vector3::new(18.0, 16.0, 50.0),
        14,
        Place::at(-28.0, 0.0, 10.0).rotated(Vector3::y(), -0.25),
        &|p| [0.15 + 0.7 * wave(p.z / 12.0), 0.12, 0.15 + 0.7 * wave(p.y / 8.0 + p.x / 9.0)],
    );
    b.cuboid(Vector3::new(26.0, 19.0, 8.0), 8, Place::at(-40.0, 0.0, -42.0), &|p| {
        [0.1, 0.4 + 0.5 * wave(p.x / 6.0), 0.2]
    });
    b.build_centred()
}

fn sym_box() -> Mesh {
    let h = Vector3::new(55.0, 38.0, 25.0);
    let col = move |p: Vector3<f64>| {
        let a = p.abs();
        if (a.x - h.x).abs() < 1e-6 {
            let s = wave(a.y / 5.0);
            [0.9, 0.2 + 0.6 * s, 0.1]
        } else if (a.y - h.y).abs() < 1e-6 {
            let s = wave(a.x / 7.0) * wave(a.z / 4.0);
            [0.1, 0.5 + 0.4 * s, 0.9 - 0.6 * s]
        } else {
            let ring = wave((a.x * a.x / 4.0 + a.y * a.y).sqrt() / 4.0);
            [0.95 - 0.6 * ring, 0.9, 0.2 + 0.7 * ring]
        }
    };
    let mut b = MeshBuilder::default();
    b.cuboid(h, 24, Place::at(0.0, 0.0, 0.0), &col);
    b.build_centred()
}

fn cylinder() -> Mesh {
    let (r, h) = (35.0, 55.0);
    let col = move |p: Vector3<f64>| {
        let rad = (p.x * p.x + p.y * p.y).sqrt();
        if (p.z - h).abs() < 1e-6 {
            let ring = wave(rad / 3.0);
            [0.95, 0.85 * ring + 0.1, 0.1]
        } else if (p.z + h).abs() < 1e-6 {
            [0.25, 0.25, 0.3 + 0.4 * wave(rad / 5.0)]
        } else {
            let v = (p.z + h) / (2.0 * h);
            match (v * 6.0) as usize {
                0 => [0.85, 0.1, 0.1],
                1 | 2 => [0.95, 0.95, 0.95],
                3 => [0.1, 0.2, 0.9],
                _ => [0.2, 0.8 * v, 0.3],
            }
        }
    };
    let mut b = MeshBuilder::default();
    b.cylinder(r, h, 96, 36, Place::at(0.0, 0.0, 0.0), &col);
    b.build_centred()
}

fn box_symmetries() -> Vec<[f64; 16]> {
    let rot = |sx: f64, sy: f64, sz: f64| {
        [sx, 0.0, 0.0, 0.0, 0.0, sy, 0.0, 0.0, 0.0, 0.0, sz, 0.0, 0.0, 0.0, 0.0, 1.0]
    };
    vec![rot(1.0, -1.0, -1.0), rot(-1.0, 1.0, -1.0), rot(-1.0, -1.0, 1.0)]
}
