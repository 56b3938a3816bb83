//! The dataset root: `models/`, `models_eval/`, `camera*.json`, split folders and target lists.

use super::format::{DatasetCamera, ImageTarget, ModelInfo, ModelsInfo, Target};
use super::models::{read_model, read_models_info_file, warn_of_doubts};
use super::split::Split;
use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::util::fs::read_json;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Which model folder a mesh comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum ModelSet {
    /// `models/`: the full-resolution models (classic papers evaluate on all their vertices); the default.
    #[default]
    #[serde(rename = "models")]
    Models,
    /// `models_eval/`: the BOP toolkit's evaluation models.
    #[serde(rename = "models_eval")]
    ModelsEval,
}

impl ModelSet {
    /// The folder name under the dataset root.
    pub fn dir_name(self) -> &'static str {
        match self {
            ModelSet::Models => "models",
            ModelSet::ModelsEval => "models_eval",
        }
    }
}

/// A BOP dataset on disk. Models and scenes are read lazily and cached; the handle is cheap to share.
#[derive(Debug)]
pub struct Dataset {
    root: PathBuf,
    models_info: ModelsInfo,
    cameras: BTreeMap<String, DatasetCamera>,
    meshes: Mutex<HashMap<(u32, ModelSet), Arc<Mesh>>>,
}

impl Dataset {
    /// Opens the dataset at `root`: reads `models/models_info.json` and every `camera*.json` at the root.
    pub fn open(root: &Path) -> Result<Dataset> {
        if !root.is_dir() {
            return Err(Error::missing(
                root.display().to_string(),
                "the dataset folder does not exist (expected a BOP dataset root with models/ and split folders)",
            ));
        }
        let info_path = root.join("models").join("models_info.json");
        if !info_path.is_file() {
            return Err(Error::missing(
                info_path.display().to_string(),
                "missing: a BOP dataset root needs models/models_info.json",
            ));
        }
        let (models_info, meshes) = read_models_info(root, ModelSet::Models)?.unwrap_or_default();
        let mut cameras = BTreeMap::new();
        let entries = std::fs::read_dir(root).map_err(|e| Error::io(root, e))?;
        for entry in entries {
            let path = entry.map_err(|e| Error::io(root, e))?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
            if path.is_file() && name.starts_with("camera") && name.ends_with(".json") {
                cameras.insert(name, read_json(&path)?);
            }
        }
        let dataset =
            Dataset { root: root.to_path_buf(), models_info, cameras, meshes: Mutex::new(HashMap::new()) };
        dataset.cache(ModelSet::Models, meshes)?;
        Ok(dataset)
    }

    /// The dataset root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The object ids of `models_info.json`, sorted.
    pub fn object_ids(&self) -> Vec<u32> {
        self.models_info.keys().copied().collect()
    }

    /// The `models_info.json` entry of `obj_id`.
    pub fn model_info(&self, obj_id: u32) -> Result<&ModelInfo> {
        self.models_info.get(&obj_id).ok_or_else(|| {
            Error::data(
                format!("object {obj_id}"),
                format!(
                    "not listed in {} (known objects: {:?})",
                    self.root.join("models").join("models_info.json").display(),
                    self.object_ids()
                ),
            )
        })
    }

    /// The `models_info.json` of `set`: the one read at opening for `models/`; `models_eval/`'s read now,
    /// `None` when the dataset has none.
    pub fn models_info_of(&self, set: ModelSet) -> Result<Option<ModelsInfo>> {
        if set == ModelSet::Models {
            return Ok(Some(self.models_info.clone()));
        }
        let Some((info, meshes)) = read_models_info(&self.root, set)? else { return Ok(None) };
        self.cache(set, meshes)?;
        Ok(Some(info))
    }

    /// The dataset-level cameras, keyed by file name (`camera.json`, `camera_primesense.json`, …).
    pub fn cameras(&self) -> &BTreeMap<String, DatasetCamera> {
        &self.cameras
    }

    /// The path of an object's PLY model in `set`.
    pub fn model_path(&self, obj_id: u32, set: ModelSet) -> PathBuf {
        self.root.join(set.dir_name()).join(format!("obj_{obj_id:06}.ply"))
    }

    /// The mesh of `obj_id` from `set`, read on first use and cached.
    pub fn model(&self, obj_id: u32, set: ModelSet) -> Result<Arc<Mesh>> {
        self.model_info(obj_id)?;
        if let Some(mesh) = self.lock_meshes().get(&(obj_id, set)) {
            return Ok(mesh.clone());
        }
        let mesh = read_model(&self.model_path(obj_id, set))?;
        self.cache(set, vec![(obj_id, mesh)])?;
        self.model(obj_id, set)
    }

    /// Keeps the meshes `meshes` of `set` read, after warning of what looks wrong in each
    /// ([`warn_of_doubts`]).
    fn cache(&self, set: ModelSet, meshes: ObjectMeshes) -> Result<()> {
        for (obj_id, mesh) in meshes {
            warn_of_doubts(&self.model_path(obj_id, set), &mesh, self.model_info(obj_id)?.diameter);
            self.lock_meshes().insert((obj_id, set), Arc::new(mesh));
        }
        Ok(())
    }

    fn lock_meshes(&self) -> std::sync::MutexGuard<'_, HashMap<(u32, ModelSet), Arc<Mesh>>> {
        self.meshes.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The object radius r = max vertex norm of the `models/` mesh, in mm (the model's normalisation).
    pub fn radius(&self, obj_id: u32) -> Result<f64> {
        Ok(self.model(obj_id, ModelSet::Models)?.radius())
    }

    /// The split folder `name` ("train", "test", "train_pbr", …); an error if it does not exist.
    pub fn split(&self, name: &str) -> Result<Split> {
        Split::open(&self.root, name)
    }

    /// The target list: `file`, or `test_targets_bop19.json` at the root when `file` is `None`; an entry with
    /// `inst_count` 0 is malformed (a target asks for at least one instance, as the toolkit's always do),
    /// named as serde names a bad field (``line 22: … field `[3].inst_count` ``).
    pub fn targets(&self, file: Option<&Path>) -> Result<Vec<Target>> {
        let path = file.map(Path::to_path_buf).unwrap_or_else(|| self.root.join("test_targets_bop19.json"));
        let targets: Vec<CountedTarget> = read_json(&path)?;
        Ok(targets.into_iter().map(Target::from).collect())
    }

    /// The images of a target list in the `test_targets_bop24.json` format (or the BOP19 one).
    pub fn image_targets(&self, file: &Path) -> Result<Vec<ImageTarget>> {
        read_json(file)
    }
}

/// A [`Target`] as read from a target list: reading one of `inst_count` 0 is an error, at that field.
#[derive(serde::Deserialize)]
struct CountedTarget {
    im_id: u32,
    #[serde(deserialize_with = "at_least_one")]
    inst_count: u32,
    obj_id: u32,
    scene_id: u32,
}

impl From<CountedTarget> for Target {
    fn from(t: CountedTarget) -> Self {
        Target { im_id: t.im_id, inst_count: t.inst_count, obj_id: t.obj_id, scene_id: t.scene_id }
    }
}

/// Reads a count of at least 1 (a target's `inst_count`).
fn at_least_one<'de, D: serde::Deserializer<'de>>(de: D) -> std::result::Result<u32, D::Error> {
    use serde::de::{Deserialize, Error as _, Unexpected};
    match u32::deserialize(de)? {
        0 => Err(D::Error::invalid_value(
            Unexpected::Unsigned(0),
            &"at least 1 (a target asks for at least 1 instance)",
        )),
        n => Ok(n),
    }
}

/// Meshes read, with their object ids.
type ObjectMeshes = Vec<(u32, Mesh)>;

/// The checked `models_info.json` of `set` under `root` (`None` when there is none), each entry without a
/// bounding box given the box of its mesh in `set`, and the meshes so read.
fn read_models_info(root: &Path, set: ModelSet) -> Result<Option<(ModelsInfo, ObjectMeshes)>> {
    let path = root.join(set.dir_name()).join("models_info.json");
    if !path.is_file() {
        return Ok(None);
    }
    let mut info = read_models_info_file(&path)?;
    let mut meshes = Vec::new();
    for (id, entry) in info.iter_mut().filter(|(_, e)| !e.missing_box_fields().is_empty()) {
        let ply = root.join(set.dir_name()).join(format!("obj_{id:06}.ply"));
        let mesh = read_model(&ply).map_err(|e| {
            Error::data(
                format!("{}: object {id}", path.display()),
                format!("no bounding box (min_*, size_*), and its mesh cannot give one: {e}"),
            )
        })?;
        let (lo, hi) = mesh.bounds();
        entry.set_box(lo, hi);
        meshes.push((*id, mesh));
    }
    Ok(Some((info, meshes)))
}
