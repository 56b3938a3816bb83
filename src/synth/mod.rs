//! Synthetic BOP datasets: procedural objects, LINEMOD-like and PBR-like scenes, and a BOP writer.
//!
//! [`generate`] writes a complete dataset:
//! - `models/`, `models_eval/` (the same meshes), `camera.json`;
//! - `train/` and `test/`: "real-like" splits with one scene per object (scene id = object id). The object
//!   stands on a wood-textured table at the world origin with up to two other objects around it as
//!   occluders (all annotated in `scene_gt.json`); views come from the upper hemisphere (elevation 15–75°)
//!   at LINEMOD-like distances, PNG images, `scene_camera.json` with the world-to-camera pose;
//! - `train_pbr/`: 3–6 objects at random poses over random backgrounds under random lights, JPEG images;
//! - `test_targets_bop19.json`: per test image, the scene's object with `inst_count` 1 (as BOP's LM list);
//! - `test_targets_bop24.json`: every test image, the images of the BOP'24 6D detection task;
//! - `split/{obj:06}_train.txt` and `split/{obj:06}_test.txt`: a 15 % / 85 % division of each object's
//!   `test` images (the Brachmann-style LINEMOD protocol), one image per line as `SS/IIIIII`: the scene id
//!   with two digits and the **1-based** image number (im_id + 1) with six, as DeepIM and DProST list them;
//!   every ⌈1/0.15⌉-th-ish image (image i is in train when ⌊0.15·(i+1)⌋ > ⌊0.15·i⌋);
//! - `dprost_synth.json`: the configuration and the version of the output ([`SYNTH_FORMAT`]), written last
//!   (a complete dataset has it).
//!
//! Every random choice comes from a `ChaCha8Rng` seeded with the configured seed on a stream per
//! (split, scene, image), so the same seed gives byte-identical files whatever the thread count.

mod encode;
pub mod gtinfo;
mod layout;
pub mod objects;
mod shapes;
mod textures;
mod writer;

use crate::bop::format::{DatasetCamera, GtInfo, ImageTarget, Target};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::mesh::Mesh;
use crate::render::{Light, PreparedMesh, Texture};
use crate::util::fs::{create_dir_all, read_json, write_atomic, write_json_atomic};
use crate::util::progress::warn_note;
use objects::ObjectSet;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use writer::{ImageFormat, ImageSpec};

/// LINEMOD's intrinsics (640 × 480).
pub const LM_INTRINSICS: Intrinsics = Intrinsics { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 };

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Camera intrinsics of every image.
    pub k: Intrinsics,
    /// Depth PNG value × depth_scale = mm.
    pub depth_scale: f64,
    /// Images per object in `train`.
    pub train_per_object: u32,
    /// Images per object in `test`.
    pub test_per_object: u32,
    /// Images in `train_pbr`.
    pub pbr_images: u32,
    /// Images per `train_pbr` scene.
    pub pbr_per_scene: u32,
    /// Occluding objects around each real-like scene's object.
    pub occluders: u32,
    /// Camera distance range of the real-like views, mm.
    pub distance_mm: [f64; 2],
    /// Camera elevation range of the real-like views above the table, degrees (within 0–90).
    pub elevation_deg: [f64; 2],
    /// Camera azimuth range of the real-like views about the scene's object, degrees from its front (+x);
    /// `[0, 360]` views it from every side, as LINEMOD does.
    pub azimuth_deg: [f64; 2],
    /// Object depth range in `train_pbr`, mm.
    pub pbr_depth_mm: [f64; 2],
    /// JPEG quality of `train_pbr` images.
    pub jpeg_quality: u8,
    /// Seed of every random choice.
    pub seed: u64,
}

impl Default for SynthConfig {
    /// LM intrinsics at 640 × 480, 50 train / 200 test images per object, 500 PBR images, seed 0.
    fn default() -> Self {
        SynthConfig {
            width: 640,
            height: 480,
            k: LM_INTRINSICS,
            depth_scale: 0.1,
            train_per_object: 50,
            test_per_object: 200,
            pbr_images: 500,
            pbr_per_scene: 100,
            occluders: 2,
            distance_mm: [600.0, 1000.0],
            elevation_deg: [15.0, 75.0],
            azimuth_deg: [0.0, 360.0],
            pbr_depth_mm: [450.0, 1100.0],
            jpeg_quality: 95,
            seed: 0,
        }
    }
}

impl SynthConfig {
    /// The default demo dataset: 150 train and 40 test images per object and 40 PBR images (about 800
    /// images, under a minute on two cores in release builds), the real-like views from within ±45° of each
    /// object's front at 25–65° elevation, so that a 12-minute CPU training run sees that range densely.
    pub fn demo_default() -> Self {
        SynthConfig {
            train_per_object: 150,
            test_per_object: 40,
            pbr_images: 40,
            pbr_per_scene: 50,
            elevation_deg: [25.0, 65.0],
            azimuth_deg: [-45.0, 45.0],
            ..Self::default()
        }
    }

    /// The config with the real-like views taken from `[min, max]` mm and `train_pbr`'s objects at the
    /// depths that scale with it as the defaults do (600–1000 mm give 450–1100 mm: ¾·min to 1.1·max).
    pub fn with_distance(self, [min, max]: [f64; 2]) -> Self {
        SynthConfig { distance_mm: [min, max], pbr_depth_mm: [min * 3.0 / 4.0, max * 11.0 / 10.0], ..self }
    }

    /// The config with the intrinsics and image size of `camera` (and its depth scale, if it gives one).
    pub fn with_camera(self, camera: &DatasetCamera) -> Self {
        let k = Intrinsics { fx: camera.fx, fy: camera.fy, cx: camera.cx, cy: camera.cy };
        let depth_scale = camera.depth_scale.unwrap_or(self.depth_scale);
        SynthConfig { width: camera.width, height: camera.height, k, depth_scale, ..self }
    }

    /// Whether the config makes a dataset without any image (every count 0).
    pub fn makes_no_image(&self) -> bool {
        self.train_per_object == 0 && self.test_per_object == 0 && self.pbr_images == 0
    }

    /// Refuses a config it cannot render, naming the field and what it takes.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |field: &str, msg: &str| Err(Error::config(format!("synth config: {field}"), msg.to_string()));
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            return bad("width/height", "must be 1 to 8192 pixels");
        }
        let counts = [
            ("train_per_object", self.train_per_object, MAX_PER_OBJECT),
            ("test_per_object", self.test_per_object, MAX_PER_OBJECT),
            ("pbr_images", self.pbr_images, MAX_PBR_IMAGES),
            ("pbr_per_scene", self.pbr_per_scene, 10_000),
        ];
        for (field, n, max) in counts {
            if n > max {
                return bad(field, &format!("{n} is above the bound {max}"));
            }
        }
        if self.makes_no_image() {
            return bad("train_per_object, test_per_object, pbr_images", NO_IMAGE);
        }
        if self.depth_scale.is_nan() || self.depth_scale <= 0.0 {
            return bad("depth_scale", "must be positive");
        }
        if self.pbr_per_scene == 0 {
            return bad("pbr_per_scene", "must be positive");
        }
        for (name, r) in [("distance_mm", self.distance_mm), ("pbr_depth_mm", self.pbr_depth_mm)] {
            if !(r[0] > 0.0 && r[1] > r[0]) {
                return bad(name, "needs 0 < min < max");
            }
        }
        if let Some(problem) = elevation_problem(self.elevation_deg) {
            return bad("elevation_deg", problem);
        }
        if let Some(problem) = azimuth_problem(self.azimuth_deg) {
            return bad("azimuth_deg", problem);
        }
        if !(self.k.fx > 0.0 && self.k.fy > 0.0 && self.k.cx.is_finite() && self.k.cy.is_finite()) {
            return bad("k", "focal lengths must be positive and the principal point finite");
        }
        Ok(())
    }
}

/// The most images an object in a real-like split (`train`, `test`).
pub const MAX_PER_OBJECT: u32 = 100_000;
/// The most images in `train_pbr`.
pub const MAX_PBR_IMAGES: u32 = 1_000_000;
/// Why counts that are all 0 are refused.
pub const NO_IMAGE: &str =
    "all are 0, which makes a dataset without images; give at least one a positive count";

/// What is wrong with `[min, max]` as the elevation range of the real-like views, if anything.
pub fn elevation_problem([lo, hi]: [f64; 2]) -> Option<&'static str> {
    let within = |v: f64| (0.0..=90.0).contains(&v);
    (!(within(lo) && within(hi) && lo <= hi)).then_some("needs 0 ≤ MIN ≤ MAX ≤ 90 (degrees above the table)")
}

/// What is wrong with `[min, max]` as the azimuth range of the real-like views, if anything.
pub fn azimuth_problem([lo, hi]: [f64; 2]) -> Option<&'static str> {
    (!(lo.is_finite() && hi.is_finite() && lo <= hi && hi - lo <= 360.0))
        .then_some("needs MIN ≤ MAX spanning at most 360 (degrees from the object's front)")
}

/// What is wrong with `[min, max]` as the camera distance range of the real-like views, if anything.
pub fn distance_problem([lo, hi]: [f64; 2]) -> Option<&'static str> {
    (!(lo > 0.0 && hi > lo && hi.is_finite())).then_some("needs 0 < MIN < MAX (mm from the object)")
}

/// Below this median box side (pixels) in a split, its objects are warned of as too small to learn from.
pub const SMALL_BOX_PX: f64 = 32.0;
/// Below this share of its instances visible (visib_fract ≥ 0.1), a split is warned of as nearly empty.
pub const VISIBLE_SHARE: f64 = 0.1;
/// Below this mean visib_fract in a split, its objects are warned of as cut off.
pub const CUT_OFF_VISIB: f64 = 0.7;

/// What looks wrong in the instances `infos` that `split` got: nearly none visible, objects too small, or
/// mostly cut off, each naming the likely causes and `--distance`.
fn view_doubts(split: &str, infos: &[GtInfo], cfg: &SynthConfig) -> Option<String> {
    let [lo, hi] = cfg.distance_mm;
    let distance = format!("--distance, now {lo}–{hi} mm");
    if infos.is_empty() {
        return None;
    }
    let visible = infos.iter().filter(|i| i.visib_fract >= 0.1).count();
    if (visible as f64) < VISIBLE_SHARE * infos.len() as f64 {
        return Some(format!(
            "{split}: only {visible} of {} instances are visible (visib_fract ≥ 0.1): are the models in mm \
             (BOP's unit) and centred on their origins, and does the camera's distance suit their size \
             ({distance})?",
            infos.len()
        ));
    }
    let mut sides: Vec<f64> =
        infos.iter().filter(|i| i.px_count_all > 0).map(|i| i.bbox_obj[2].max(i.bbox_obj[3])).collect();
    sides.sort_by(f64::total_cmp);
    let median = sides[sides.len() / 2];
    if median < SMALL_BOX_PX {
        return Some(format!(
            "{split}: the objects are small in the images (the median side of their boxes is {median} px, under \
             {SMALL_BOX_PX}): bring the camera closer ({distance})"
        ));
    }
    let mean = infos.iter().map(|i| i.visib_fract).sum::<f64>() / infos.len() as f64;
    (mean < CUT_OFF_VISIB).then(|| {
        let (depths, follow) = if split == "train_pbr" {
            let [near, far] = cfg.pbr_depth_mm;
            (format!("{near}–{far}"), "; train_pbr's depths follow it")
        } else {
            (format!("{lo}–{hi}"), "")
        };
        format!(
            "{split}: the mean visib_fract is {mean:.3}: the objects are often cut off by the image's border \
             (too large at {depths} mm, or far from their origins?): move the camera farther ({distance}{follow}) \
             or centre the models"
        )
    })
}

/// What [`generate`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Images per split.
    pub images: BTreeMap<String, usize>,
    /// Annotated instances per split.
    pub instances: BTreeMap<String, usize>,
    /// Mean visib_fract per split.
    pub mean_visib_fract: BTreeMap<String, f64>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (split, n) in &self.images {
            if *n == 0 {
                writeln!(f, "{split:>10}: {n:>6} images")?;
                continue;
            }
            let inst = self.instances.get(split).copied().unwrap_or(0);
            let v = self.mean_visib_fract.get(split).copied().unwrap_or(0.0);
            writeln!(f, "{split:>10}: {n:>6} images, {inst:>6} instances, mean visib_fract {v:.3}")?;
        }
        Ok(())
    }
}

const CONFIG_FILE: &str = "dprost_synth.json";
/// Written first and removed last by [`generate`]: a folder with it holds a cut-off synth output.
const PARTIAL_FILE: &str = "dprost_synth.partial";
/// The folders and files [`generate`] writes.
const OUTPUTS: [&str; 9] = [
    "train",
    "test",
    "train_pbr",
    "split",
    "models",
    "models_eval",
    "camera.json",
    "test_targets_bop19.json",
    "test_targets_bop24.json",
];

/// The version of what [`generate`] writes for a configuration, raised whenever that output changes, so that
/// [`ensure_demo_data`] remakes a dataset an older dprost wrote (2: `test_targets_bop24.json`).
pub const SYNTH_FORMAT: u32 = 2;

/// `dprost_synth.json`: what made the dataset.
#[derive(Serialize, Deserialize)]
struct Marker {
    /// [`SYNTH_FORMAT`] of the dprost that wrote it (absent before version 2).
    format: u32,
    #[serde(flatten)]
    config: SynthConfig,
}

/// Split codes in the random stream id.
const STREAM_LAYOUT: u64 = 1;
const STREAM_TRAIN: u64 = 2;
const STREAM_TEST: u64 = 3;
const STREAM_PBR: u64 = 4;

fn rng(seed: u64, split: u64, scene: u32, im: u32) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream((split << 56) | ((scene as u64) << 28) | im as u64);
    r
}

/// Refuses what [`generate`] cannot make a dataset of: a config that [`SynthConfig::validate`] refuses, no
/// objects, or real-like views from a distance at or below an object's radius (of the vertices that its faces
/// use), where the camera would stand inside or touching it.
pub fn check_inputs(objects: &ObjectSet, cfg: &SynthConfig) -> Result<()> {
    cfg.validate()?;
    let radii = objects.meshes.iter().map(|(&id, m)| (id, crate::bop::models::drawn_vertices(m).radius()));
    let Some((id, radius)) = radii.max_by(|a, b| a.1.total_cmp(&b.1)) else {
        return Err(Error::argument("synth objects", "no objects to place"));
    };
    let [min, max] = cfg.distance_mm;
    if min <= radius {
        return Err(Error::config(
            "--distance",
            format!(
                "MIN {min} mm (now {min}–{max} mm) is not beyond object {id}'s radius {radius:.1} mm: the camera \
                 would stand inside or touching it; give a MIN above {radius:.1} mm"
            ),
        ));
    }
    Ok(())
}

/// What is wrong with the intrinsics of `camera` (a `--camera` file) for its own image size, naming the
/// field: focal lengths that are not positive, a principal point that is not finite or lies outside the image
/// (as train's pre-flight refuses it). A size out of range is left to [`SynthConfig::validate`].
pub fn camera_fault(camera: &DatasetCamera) -> Option<String> {
    for (field, f) in [("fx", camera.fx), ("fy", camera.fy)] {
        if !(f.is_finite() && f > 0.0) {
            return Some(format!("{field}: the focal length must be a positive number of pixels, found {f}"));
        }
    }
    let k = Intrinsics { fx: camera.fx, fy: camera.fy, cx: camera.cx, cy: camera.cy };
    let (w, h) = (camera.width, camera.height);
    if w == 0 || h == 0 || k.centre_inside((w, h)) {
        return None;
    }
    let field = if k.cx > 0.0 && k.cx < w as f64 { "cy" } else { "cx" };
    Some(format!(
        "{field}: the principal point ({}, {}) lies outside the {w}×{h} image (0 < cx < {w}, 0 < cy < {h}, in \
         pixels from its top-left corner): is it the camera of another image size?",
        k.cx, k.cy
    ))
}

/// Writes a complete BOP dataset for `objects` into `out` (see the module docs).
pub fn generate(out: &Path, objects: &ObjectSet, cfg: &SynthConfig) -> Result<Summary> {
    check_inputs(objects, cfg)?;
    let meshes = prepare_meshes(objects)?;
    create_dir_all(out)?;
    write_atomic(&out.join(PARTIAL_FILE), b"dprost synth is writing this dataset\n")?;
    crate::util::fs::remove_file_if_exists(&out.join(CONFIG_FILE))?;
    objects.write(&out.join("models"))?;
    objects.write(&out.join("models_eval"))?;
    write_json_atomic(
        &out.join("camera.json"),
        &DatasetCamera {
            cx: cfg.k.cx,
            cy: cfg.k.cy,
            depth_scale: Some(cfg.depth_scale),
            fx: cfg.k.fx,
            fy: cfg.k.fy,
            height: cfg.height,
            width: cfg.width,
        },
    )?;
    let ids = objects.ids();
    let total =
        (cfg.train_per_object + cfg.test_per_object) as u64 * ids.len() as u64 + cfg.pbr_images as u64;
    let bar = crate::util::progress::bar(total, "synth");
    let mut summary =
        Summary { images: BTreeMap::new(), instances: BTreeMap::new(), mean_visib_fract: BTreeMap::new() };
    let png = ImageFormat {
        width: cfg.width,
        height: cfg.height,
        depth_scale: cfg.depth_scale,
        jpeg_quality: None,
    };
    for (split, stream, n) in
        [("train", STREAM_TRAIN, cfg.train_per_object), ("test", STREAM_TEST, cfg.test_per_object)]
    {
        let mut infos = Vec::new();
        for &obj in &ids {
            let spec = real_like_scene(objects, cfg, obj, stream)?;
            let dir = out.join(split).join(format!("{obj:06}"));
            infos.extend(writer::write_scene(&dir, (0..n).collect(), &spec, &meshes, &png, &bar)?);
        }
        record(&mut summary, split, n as usize * ids.len(), &infos);
        if let Some(doubt) = view_doubts(split, &infos, cfg) {
            warn_note(&doubt);
        }
    }
    let jpg = ImageFormat { jpeg_quality: Some(cfg.jpeg_quality), ..png };
    let mut infos = Vec::new();
    let n_scenes = cfg.pbr_images.div_ceil(cfg.pbr_per_scene);
    for scene in 0..n_scenes {
        let first = scene * cfg.pbr_per_scene;
        let images = (0..cfg.pbr_per_scene.min(cfg.pbr_images - first)).collect();
        let spec = |im| pbr_image(objects, cfg, scene, im);
        let dir = out.join("train_pbr").join(format!("{scene:06}"));
        infos.extend(writer::write_scene(&dir, images, &spec, &meshes, &jpg, &bar)?);
    }
    record(&mut summary, "train_pbr", cfg.pbr_images as usize, &infos);
    if let Some(doubt) = view_doubts("train_pbr", &infos, cfg) {
        warn_note(&doubt);
    }
    bar.finish_and_clear();
    write_targets(out, &ids, cfg.test_per_object)?;
    write_split_lists(&out.join("split"), &ids, cfg.test_per_object)?;
    write_json_atomic(&out.join(CONFIG_FILE), &Marker { format: SYNTH_FORMAT, config: cfg.clone() })?;
    crate::util::fs::remove_file_if_exists(&out.join(PARTIAL_FILE))?;
    Ok(summary)
}

/// The meshes of `objects` ready to render, each textured one with the image bytes the set holds (read when
/// it was loaded) or else its file's.
fn prepare_meshes(objects: &ObjectSet) -> Result<BTreeMap<u32, PreparedMesh>> {
    let prepare = |id: u32, mesh: &Mesh| match objects.textures.get(&id) {
        Some(bytes) if mesh.has_uvs() => {
            let image = mesh.decode_texture(bytes)?.to_rgb8();
            PreparedMesh::with_texture(mesh, Texture::from_rgb(&image))
        }
        _ => PreparedMesh::new(mesh),
    };
    objects.meshes.iter().map(|(&id, m)| Ok((id, prepare(id, m)?))).collect()
}

/// Whether `dir` holds what [`generate`] writes, finished or cut off.
fn is_synth_output(dir: &Path) -> bool {
    dir.join(CONFIG_FILE).is_file() || dir.join(PARTIAL_FILE).is_file()
}

/// Removes from `out` what [`generate`] writes there (its folders whole, its files), so that old and new
/// images never mix; other files stay.
fn remove_outputs(out: &Path) -> Result<()> {
    for name in OUTPUTS.iter().chain(&[CONFIG_FILE, PARTIAL_FILE]) {
        let p = out.join(name);
        if p.is_dir() {
            crate::util::fs::remove_dir_all_if_exists(&p)?;
        } else {
            crate::util::fs::remove_file_if_exists(&p)?;
        }
    }
    if out.join("references").exists() {
        warn_note(&format!("{}: the reference features there were carved from the old data", out.display()));
    }
    Ok(())
}

/// Whether `out` is missing or empty; an I/O error names it, and a file there `flag`, the command's flag of
/// `out`.
fn is_missing_or_empty(out: &Path, flag: &str) -> Result<bool> {
    if out.exists() && !out.is_dir() {
        return Err(Error::config(
            flag,
            format!("{} is a file, not a folder: give a new or empty folder for the dataset", out.display()),
        ));
    }
    crate::util::fs::is_missing_or_empty(out)
}

/// Makes `out` ready for [`generate`]: a missing or empty folder is used as it is; from the output of an
/// earlier `generate` (finished or cut off), and with `force` from any other folder, what `generate` writes
/// (`train/`, `test/`, `train_pbr/`, `split/`, `models/`, `models_eval/`, `camera.json`, the target lists)
/// is removed first, so that the new dataset does not contradict itself; any other non-empty folder is
/// refused.
pub fn prepare_output(out: &Path, force: bool) -> Result<()> {
    if is_missing_or_empty(out, "--out")? {
        return Ok(());
    }
    if is_synth_output(out) || force {
        return remove_outputs(out);
    }
    Err(Error::config(
        "--out",
        format!(
            "{} is not empty and holds no dprost synth output (no {CONFIG_FILE}): choose a new or empty \
             folder, or pass --force to replace what synth writes there (train/, test/, train_pbr/, split/, \
             models/, models_eval/, camera.json, test_targets_*.json)",
            out.display()
        ),
    ))
}

fn record(summary: &mut Summary, split: &str, images: usize, infos: &[GtInfo]) {
    let mean = if infos.is_empty() {
        0.0
    } else {
        infos.iter().map(|i| i.visib_fract).sum::<f64>() / infos.len() as f64
    };
    summary.images.insert(split.to_string(), images);
    summary.instances.insert(split.to_string(), infos.len());
    summary.mean_visib_fract.insert(split.to_string(), mean);
}

/// The table: a 2 m square at z = 0 with a wood texture repeated every 250 mm.
fn table_mesh(texture: Texture) -> Result<PreparedMesh> {
    let (h, reps) = (1000.0, 8.0);
    let mesh = Mesh {
        vertices: vec![[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]],
        normals: Some(vec![[0.0, 0.0, 1.0]; 4]),
        uvs: Some(vec![[0.0, 0.0], [reps, 0.0], [reps, reps], [0.0, reps]]),
        faces: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    };
    PreparedMesh::with_texture(&mesh, texture)
}

/// The layout of object `obj`'s real-like scene, and the description of its image `im` from it.
fn real_like_scene<'a>(
    objects: &'a ObjectSet,
    cfg: &'a SynthConfig,
    obj: u32,
    stream: u64,
) -> Result<impl Fn(u32) -> ImageSpec + Sync + 'a> {
    let mut lr = rng(cfg.seed, STREAM_LAYOUT, obj, 0);
    let scene = layout::table_layout(&mut lr, objects, obj, cfg.occluders as usize);
    let table = Arc::new(table_mesh(Texture::from_rgb(&textures::table_texture(&mut lr, 256)))?);
    let (look_at, front) = (scene.objects[0].1.t, scene.objects[0].1.r.column(0).into_owned());
    let views = layout::ViewRange {
        elevation_deg: cfg.elevation_deg,
        azimuth_deg: cfg.azimuth_deg,
        front_deg: front.y.atan2(front.x).to_degrees(),
        distance_mm: cfg.distance_mm,
    };
    Ok(move |im| {
        let mut r = rng(cfg.seed, stream, obj, im);
        let w2c = layout::hemisphere_camera(&mut r, look_at, &views);
        let light_cam = (w2c.r * scene.light_dir).cast::<f32>();
        ImageSpec {
            objects: scene.objects.iter().map(|(id, m2w)| (*id, layout::compose(&w2c, m2w))).collect(),
            scenery: vec![(table.clone(), w2c)],
            k: cfg.k,
            light: Light { direction: light_cam.into(), ..Light::default() },
            background: textures::background(&mut r, cfg.width, cfg.height),
            w2c: Some(w2c),
        }
    })
}

fn pbr_image(objects: &ObjectSet, cfg: &SynthConfig, scene: u32, im: u32) -> ImageSpec {
    let mut r = rng(cfg.seed, STREAM_PBR, scene, im);
    let placed = layout::pbr_instances(&mut r, objects, &cfg.k, (cfg.width, cfg.height), cfg.pbr_depth_mm);
    ImageSpec {
        objects: placed,
        scenery: Vec::new(),
        k: cfg.k,
        light: layout::random_light(&mut r),
        background: textures::background(&mut r, cfg.width, cfg.height),
        w2c: None,
    }
}

/// Writes the target lists: `test_targets_bop19.json` (each test image's own object) and
/// `test_targets_bop24.json` (every test image), scene by scene.
fn write_targets(out: &Path, ids: &[u32], per_object: u32) -> Result<()> {
    let targets: Vec<Target> = ids
        .iter()
        .flat_map(|&obj| {
            (0..per_object).map(move |im| Target { im_id: im, inst_count: 1, obj_id: obj, scene_id: obj })
        })
        .collect();
    write_json_atomic(&out.join("test_targets_bop19.json"), &targets)?;
    let images: Vec<ImageTarget> =
        targets.iter().map(|t| ImageTarget { im_id: t.im_id, scene_id: t.scene_id }).collect();
    write_json_atomic(&out.join("test_targets_bop24.json"), &images)
}

/// Whether image `i` of a scene belongs to the 15 % training part of the split lists.
pub fn in_train_list(i: u32) -> bool {
    (0.15 * (i + 1) as f64).floor() > (0.15 * i as f64).floor()
}

fn write_split_lists(dir: &Path, ids: &[u32], per_object: u32) -> Result<()> {
    create_dir_all(dir)?;
    if per_object > 0 && !(0..per_object).any(in_train_list) {
        let fewest = (0..).find(|&i| in_train_list(i)).map_or(0, |i| i + 1);
        warn_note(&format!(
            "with {per_object} test images an object (--test), the 15 % training lists {}/*_train.txt name no \
             image, and a training config that uses them is refused: --test {fewest} or more gives each one",
            dir.display()
        ));
    }
    for &obj in ids {
        let (mut train, mut test) = (String::new(), String::new());
        for im in 0..per_object {
            let line = format!("{obj:02}/{:06}\n", im + 1);
            if in_train_list(im) { &mut train } else { &mut test }.push_str(&line);
        }
        write_atomic(&dir.join(format!("{obj:06}_train.txt")), train.as_bytes())?;
        write_atomic(&dir.join(format!("{obj:06}_test.txt")), test.as_bytes())?;
    }
    Ok(())
}

/// Makes the demo dataset in `dir` with the built-in objects unless a complete one with the same
/// configuration and [`SYNTH_FORMAT`] is already there (its `dprost_synth.json` is written last); otherwise
/// the old output and the references carved from it are removed and everything is regenerated. A non-empty
/// folder that holds no synth output is refused, naming `flag`, the command's flag of `dir`. Returns `dir`.
pub fn ensure_demo_data(dir: &Path, cfg: &SynthConfig, flag: &str) -> Result<PathBuf> {
    let marker = dir.join(CONFIG_FILE);
    let current = |m: Marker| m.format == SYNTH_FORMAT && &m.config == cfg;
    if marker.exists() && read_json::<Marker>(&marker).is_ok_and(current) {
        return Ok(dir.to_path_buf());
    }
    if !is_missing_or_empty(dir, flag)? && !is_synth_output(dir) {
        return Err(Error::config(
            flag,
            format!(
                "{} is not empty and holds no dprost synth output (no {CONFIG_FILE}): the demo makes its own \
                 data there, so give a new or empty folder, or one an earlier demo made (to train on a BOP \
                 dataset of your own, use `dprost train`)",
                dir.display()
            ),
        ));
    }
    let references = dir.join("references");
    if is_synth_output(dir) && references.exists() {
        std::fs::remove_dir_all(&references).map_err(|e| Error::io(&references, e))?;
    }
    prepare_output(dir, false)?;
    tracing::info!("making the demo dataset in {}", dir.display());
    let summary = generate(dir, &ObjectSet::builtin(), cfg)?;
    tracing::info!("demo dataset:\n{summary}");
    Ok(dir.to_path_buf())
}

/// The default demo location, `data/demo` under the working folder (git-ignored in the source tree).
pub fn default_demo_dir() -> PathBuf {
    PathBuf::from("data").join("demo")
}
