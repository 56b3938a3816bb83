//! A split folder (`train`, `test`, `train_pbr`, …) and its scenes.

use super::format::GtInfo;
use super::scene::Scene;
use crate::error::{Error, Result};
use crate::geometry::Pose;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// One split of a dataset: the scene folders under `root/name`, read lazily and cached.
#[derive(Debug)]
pub struct Split {
    name: String,
    dir: PathBuf,
    scene_ids: Vec<u32>,
    scenes: Mutex<HashMap<u32, Arc<Scene>>>,
}

/// One ground-truth instance of one image, with its location in the split.
#[derive(Debug, Clone)]
pub struct InstanceRef {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Position of the instance in the image's `scene_gt.json` list.
    pub gt_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Model-to-camera pose, mm.
    pub pose: Pose,
    /// The instance's `scene_gt_info.json` entry, when the file exists.
    pub info: Option<GtInfo>,
}

/// Whether `dir` is a folder holding a scene folder (a numeric name), as a split does.
fn has_scene_folder(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.filter_map(|e| e.ok())
            .any(|e| e.path().is_dir() && e.file_name().to_str().is_some_and(|n| n.parse::<u32>().is_ok()))
    })
}

impl Split {
    /// Opens `root/name`; its scenes are the sub-folders with numeric names. A name that is not a plain
    /// folder name (empty, `.`, `..`, or with a path separator) names no split, nor does a folder without a
    /// scene.
    pub(crate) fn open(root: &Path, name: &str) -> Result<Split> {
        let dir = root.join(name);
        let plain = !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\']);
        if plain && dir.is_dir() && !has_scene_folder(&dir) {
            return Err(Error::data(
                dir.display().to_string(),
                format!("split '{name}' holds no scene (a folder with a numeric name, as 000001)"),
            ));
        }
        if !plain || !dir.is_dir() {
            let mut known: Vec<String> = std::fs::read_dir(root)
                .map(|rd| {
                    rd.filter_map(|e| e.ok())
                        .filter(|e| has_scene_folder(&e.path()))
                        .filter_map(|e| e.file_name().to_str().map(str::to_string))
                        .collect()
                })
                .unwrap_or_default();
            known.sort();
            return Err(Error::data(
                dir.display().to_string(),
                format!("split '{name}' does not exist (splits here: {known:?})"),
            ));
        }
        let mut scene_ids = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            if entry.path().is_dir() {
                if let Some(id) = entry.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) {
                    scene_ids.push(id);
                }
            }
        }
        scene_ids.sort_unstable();
        Ok(Split { name: name.to_string(), dir, scene_ids, scenes: Mutex::new(HashMap::new()) })
    }

    /// The split's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The split folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The scene ids, sorted.
    pub fn scene_ids(&self) -> &[u32] {
        &self.scene_ids
    }

    /// Scene `scene_id`, whose JSON files are read on first use and cached.
    pub fn scene(&self, scene_id: u32) -> Result<Arc<Scene>> {
        let mut scenes = self.scenes.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(scene) = scenes.get(&scene_id) {
            return Ok(scene.clone());
        }
        if self.scene_ids.binary_search(&scene_id).is_err() {
            return Err(Error::data(
                format!("{}: scene {scene_id}", self.dir.display()),
                format!("no folder {scene_id:06} in split '{}' (scenes: {:?})", self.name, self.scene_ids),
            ));
        }
        let scene = Arc::new(Scene::open(&self.dir.join(format!("{scene_id:06}")), scene_id)?);
        scenes.insert(scene_id, scene.clone());
        Ok(scene)
    }

    /// Every GT instance of every image of every scene, in scene, image and gt-id order. Every scene is
    /// read before an error is returned, so that the problems of all of them are reported at once.
    pub fn instances(&self) -> Result<Vec<InstanceRef>> {
        let mut problems = Vec::new();
        let scenes: Vec<Arc<Scene>> = self
            .scene_ids
            .iter()
            .filter_map(|&id| self.scene(id).map_err(|e| problems.push(e)).ok())
            .collect();
        Error::check_all(format!("the scenes of {}", self.dir.display()), problems)?;
        let mut out = Vec::new();
        for scene in scenes {
            let scene_id = scene.id();
            for im_id in scene.image_ids() {
                let infos = scene.gt_info(im_id).ok();
                for (gt_id, gt) in scene.instances(im_id)?.iter().enumerate() {
                    out.push(InstanceRef {
                        scene_id,
                        im_id,
                        gt_id: gt_id as u32,
                        obj_id: gt.obj_id,
                        pose: Pose::from_bop(&gt.cam_R_m2c, &gt.cam_t_m2c),
                        info: infos.and_then(|i| i.get(gt_id)).cloned(),
                    });
                }
            }
        }
        Ok(out)
    }
}
