//! The training configuration: a JSON schema whose defaults are the paper's settings (§4.2 and the authors'
//! config), `--set key.path=value` overrides, validation with errors that name the key, and the resolved
//! config that a run directory keeps.
//!
//! Every level rejects unknown keys, naming the full dotted path of the key.

mod limits;
mod load;

use crate::bop::{GtBox, ListFile, ModelInfo};
use crate::compat::Compat;
use crate::error::{Error, Result};
use crate::nn::resnet::Stem;
use crate::util::hash::fnv1a64;
use crate::util::json::UniqueKeys;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

pub use crate::backend::DeviceSpec;
pub use limits::{check_memory, estimate_step_bytes, step_size_keys, validation_size_keys, BatchKind};
pub use load::{default_run_dir, ConfigSource};

/// The keys that may change when a run continues: they change how it runs or logs, not its result.
pub const RESULT_NEUTRAL_KEYS: [&str; 7] = [
    "run.device",
    "run.workers",
    "run.prefetch",
    "run.dir",
    "run.log_every",
    "run.checkpoint_every_steps",
    "validation.test_split",
];

/// The whole training configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Where the training data come from and how samples are made.
    pub data: DataConfig,
    /// The cascade and its networks.
    pub model: ModelConfig,
    /// The training loss.
    pub loss: LossConfig,
    /// Adam and the learning-rate schedule.
    pub optim: OptimConfig,
    /// The held-out validation part of the training data.
    pub validation: ValidationConfig,
    /// Seed, threads, device, run directory and logging.
    pub run: RunConfig,
}

/// The training data: a BOP dataset, its real and PBR splits, the objects and the sample preparation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// The BOP dataset root (models/, the splits, camera.json).
    pub root: PathBuf,
    /// The folder of carved reference features (`obj_{id:06}.safetensors`); relative to the config file.
    pub reference_dir: PathBuf,
    /// Object ids to train on; empty = every object of the dataset.
    pub objects: Vec<u32>,
    /// The objects trained and scored as symmetric (the loss's minimum over their `models_info.json`
    /// symmetries, ADD-S and symmetry-aware RE/TE in validation and the test table); absent (left out of
    /// the file) = those `models_info.json` lists symmetries for, an empty list = none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub symmetric_objects: Option<Vec<u32>>,
    /// The real training images.
    pub real: SplitConfig,
    /// The synthetic (physically based rendering) training images.
    pub pbr: SplitConfig,
    /// Real instances per batch.
    pub n_real: usize,
    /// PBR instances per batch.
    pub n_pbr: usize,
    /// Instances whose visible fraction is below this are skipped.
    pub min_visib_fract: f64,
    /// Which GT box the noisy training box starts from.
    pub box_source: GtBox,
    /// Standard deviation of the Gaussian noise on each box corner, as a fraction of the box's w (x) or h (y).
    pub box_noise: f64,
    /// Side of the square zoom-in, as a multiple of max(w, h) of the box.
    pub crop_scale: f64,
    /// Side of the zoomed crop in pixels (128 in the paper).
    pub crop_size: usize,
    /// Photometric augmentation of the crops (off in the paper).
    pub augment: AugmentConfig,
}

/// One split of a BOP dataset used for training.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitConfig {
    /// The split folder name ("train", "test", "train_pbr", ...).
    pub split: String,
    /// Another dataset root for this split; absent = `data.root`.
    pub root: Option<PathBuf>,
    /// Image lists restricting the split to the images they name; empty = all images of the split.
    pub lists: Vec<ImageList>,
    /// Whether list entries naming a frame the split lacks are skipped with a warning (else an error).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub allow_missing_frames: bool,
}

/// An image-list file: lines `SS/IIIIII` (scene, 1-based frame) or plain 0-based image ids of `scene`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "an image list: {\"file\": \"PATH\"} with an optional \"scene\"")]
pub struct ImageList {
    /// The list file; relative to the config file's folder, or to the working folder where a `--set` gives it.
    pub file: PathBuf,
    /// The scene of a list of plain image ids (LM: the object id); unused for `SS/IIIIII` lists.
    #[serde(default)]
    pub scene: Option<u32>,
}

/// Photometric augmentation of a crop; each factor is drawn uniformly from [1 − a, 1 + a].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Whether augmentation is applied at all.
    pub enabled: bool,
    /// Brightness amplitude.
    pub brightness: f64,
    /// Contrast amplitude (about the crop's mean grey).
    pub contrast: f64,
    /// Saturation amplitude (about each pixel's grey).
    pub saturation: f64,
    /// Standard deviation of additive Gaussian pixel noise, in [0, 1] intensity units.
    pub noise: f64,
}

/// The cascade of refinement stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// The backbone of each stage's pose estimator.
    pub backbone: Backbone,
    /// The first convolution of the backbone.
    pub stem: Stem,
    /// ImageNet weights as safetensors with torchvision's names; absent = random initialisation.
    pub pretrained: Option<PathBuf>,
    /// Number of cascade stages, each with its own weights.
    pub stages: usize,
    /// Depth samples per ray of the grid (N_z).
    pub n_z: usize,
    /// How the reference is rendered at the current pose.
    pub projector: Projector,
    /// Mask threshold of the projector's first hit.
    pub tau: f64,
    /// Whether the pose is detached between stages (the authors' earlier code) or not (their final code).
    pub detach_pose_between_stages: bool,
    /// The conventions of the inference path: `dprost` (left out of the file) or `official`, the authors'
    /// code's, for checkpoints imported with `dprost import --official` (evaluation only).
    #[serde(skip_serializing_if = "Compat::is_dprost")]
    pub compat: Compat,
}

/// Backbone depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backbone {
    /// ResNet34 (BasicBlock [3, 4, 6, 3]), the paper's.
    Resnet34,
    /// ResNet18 (BasicBlock [2, 2, 2, 2]), for small machines.
    Resnet18,
}

/// What each stage renders at the current pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Projector {
    /// The carved reference feature, by the projector (its fused kernel where the device has one).
    Fused,
    /// The carved reference feature, by the projector's plain-op twin (for comparisons; slower).
    #[serde(alias = "reference")]
    Plain,
    /// The mesh, rendered by the z-buffer rasteriser.
    Mesh,
}

/// The per-stage loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// Grid matching (+ grid distance) or point matching.
    pub kind: LossKind,
    /// Weight λ_GD of the grid-distance term (GM only).
    pub lambda_gd: f64,
    /// Whether a symmetric object's loss is taken against the nearest of its symmetric GT poses.
    pub symmetric: SymmetricLoss,
    /// Rotations per turn at which a continuous symmetry is sampled for the loss (360: 1°, as the
    /// evaluation samples it).
    pub continuous_steps: usize,
}

/// How the loss treats the symmetries listed in `models_info.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SymmetricLoss {
    /// The minimum over the object's symmetric GT poses (the identity and every listed symmetry): the
    /// default.
    Auto,
    /// Against the annotated GT pose only (the paper).
    Off,
}

/// Which pose loss is minimised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Grid matching plus λ_GD · grid distance (the paper's loss).
    Gm,
    /// Point matching over the model vertices (the ablation baseline).
    Pm,
}

/// Adam and the step schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Initial learning rate.
    pub lr: f64,
    /// Adam's β₁.
    pub beta1: f64,
    /// Adam's β₂.
    pub beta2: f64,
    /// Adam's ε.
    pub eps: f64,
    /// Number of epochs (passes over the real training instances).
    pub epochs: usize,
    /// Epochs at whose start the learning rate is multiplied by `lr_factor` (ascending).
    pub lr_drops: Vec<usize>,
    /// The factor applied at each drop.
    pub lr_factor: f64,
}

/// The validation part held out of the real training instances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Fraction of the real training images held out (0 = no validation, `best` follows the training loss).
    pub fraction: f64,
    /// Validate every this many epochs (and after the last).
    pub every_epochs: usize,
    /// Batch size of the validation passes.
    pub batch_size: usize,
    /// A split of `data.root` (e.g. "test") on which the `best` checkpoint is also scored when the run
    /// finishes (not when it stops early), with the validation's seeded noisy GT boxes; its images are
    /// checked at the start. Absent = none. It does not change training.
    pub test_split: Option<String>,
}

/// Run-level settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// The seed every random choice derives from.
    pub seed: u64,
    /// Data-loading worker threads (0 = load on the training thread).
    pub workers: usize,
    /// Batches each worker may prepare ahead.
    pub prefetch: usize,
    /// "cpu" or "cuda:N".
    pub device: String,
    /// The run directory; absent = `runs/<config file stem>`.
    pub dir: Option<PathBuf>,
    /// Append a metrics.jsonl line every this many steps.
    pub log_every: usize,
    /// Also write the `last` checkpoint every this many steps within an epoch (0 = only at epoch ends).
    pub checkpoint_every_steps: usize,
    /// Let f32 GEMMs on a CUDA device (the convolutions, the heads) use TF32 tensor cores, as PyTorch's
    /// convolutions do by default: meant to be faster, at about 1e-3 relative error a product. Off (left out
    /// of the file): a GPU run then gives the CPU's results up to f32 rounding. No effect on the CPU.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub tf32: bool,
}

impl DataConfig {
    /// Whether object `obj_id`, whose `models_info.json` entry is `info`, is trained and scored as
    /// symmetric: listed in `symmetric_objects` where the config gives the key, else when `info` lists
    /// symmetries.
    pub fn is_symmetric(&self, obj_id: u32, info: &ModelInfo) -> bool {
        match &self.symmetric_objects {
            Some(ids) => ids.contains(&obj_id),
            None => info.is_symmetric(),
        }
    }

    /// Where [`Self::is_symmetric`]'s set comes from, as reports name it.
    pub fn symmetric_source(&self) -> &'static str {
        match self.symmetric_objects {
            Some(_) => "data.symmetric_objects",
            None => "models_info.json symmetries",
        }
    }
}

impl SplitConfig {
    /// The image lists as the BOP reader takes them.
    pub fn list_files(&self) -> Vec<ListFile> {
        self.lists.iter().map(|l| ListFile { path: l.file.clone(), scene: l.scene }).collect()
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            root: PathBuf::from("data/lm"),
            reference_dir: PathBuf::from("references/lm"),
            objects: Vec::new(),
            symmetric_objects: None,
            real: SplitConfig { split: "train".into(), ..SplitConfig::default() },
            pbr: SplitConfig { split: "train_pbr".into(), ..SplitConfig::default() },
            n_real: 7,
            n_pbr: 7,
            min_visib_fract: 0.0,
            box_source: GtBox::BboxObj,
            box_noise: 0.1,
            crop_scale: 1.1,
            crop_size: 128,
            augment: AugmentConfig::default(),
        }
    }
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig { enabled: false, brightness: 0.2, contrast: 0.2, saturation: 0.2, noise: 0.02 }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            backbone: Backbone::Resnet34,
            stem: Stem::Official3x3,
            pretrained: None,
            stages: 2,
            n_z: 64,
            projector: Projector::Fused,
            tau: crate::ops::projector::DEFAULT_TAU,
            detach_pose_between_stages: false,
            compat: Compat::Dprost,
        }
    }
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            kind: LossKind::Gm,
            lambda_gd: 1.0,
            symmetric: SymmetricLoss::Auto,
            continuous_steps: crate::metrics::CONTINUOUS_STEPS,
        }
    }
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            epochs: 3000,
            lr_drops: vec![2000],
            lr_factor: 0.1,
        }
    }
}

impl Default for ValidationConfig {
    fn default() -> Self {
        ValidationConfig { fraction: 0.1, every_epochs: 50, batch_size: 16, test_split: None }
    }
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 0,
            workers: 2,
            prefetch: 2,
            device: "cpu".into(),
            dir: None,
            log_every: 10,
            checkpoint_every_steps: 0,
            tf32: false,
        }
    }
}

impl TrainConfig {
    /// Checks ranges and consistency; errors name the key and the expected value.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, msg: String| Err(Error::config(format!("config key `{key}`"), msg));
        let d = &self.data;
        if d.n_real == 0 {
            return bad(
                "data.n_real",
                "must be at least 1: an epoch is a pass over the real instances".into(),
            );
        }
        let symmetric = d.symmetric_objects.as_deref().unwrap_or_default();
        for (key, ids) in [("data.objects", &d.objects[..]), ("data.symmetric_objects", symmetric)] {
            let mut seen = std::collections::BTreeSet::new();
            if let Some(id) = ids.iter().find(|&&id| !seen.insert(id)) {
                return bad(key, format!("object {id} is listed twice in {ids:?}: list each object once"));
            }
        }
        if d.n_pbr > 0 && d.pbr.split.is_empty() {
            return bad("data.pbr.split", "is empty while data.n_pbr > 0".into());
        }
        if d.real.split.is_empty() {
            return bad("data.real.split", "must name a split folder".into());
        }
        if !(0.0..=1.0).contains(&d.min_visib_fract) {
            return bad("data.min_visib_fract", format!("{} is not in [0, 1]", d.min_visib_fract));
        }
        if !(d.box_noise >= 0.0 && d.box_noise.is_finite()) {
            return bad("data.box_noise", format!("{} must be a finite number ≥ 0", d.box_noise));
        }
        if !(d.crop_scale >= 1.0 && d.crop_scale.is_finite()) {
            return bad("data.crop_scale", format!("{} must be ≥ 1", d.crop_scale));
        }
        if d.crop_size < 32 {
            return bad(
                "data.crop_size",
                format!("{} is below 32, the backbone's total stride", d.crop_size),
            );
        }
        let a = &d.augment;
        for (key, v) in [("brightness", a.brightness), ("contrast", a.contrast), ("saturation", a.saturation)]
        {
            if !(0.0..1.0).contains(&v) {
                return bad(&format!("data.augment.{key}"), format!("{v} is not in [0, 1)"));
            }
        }
        if !(a.noise >= 0.0 && a.noise.is_finite()) {
            return bad("data.augment.noise", format!("{} must be ≥ 0", a.noise));
        }
        let m = &self.model;
        if m.stages == 0 {
            return bad("model.stages", "must be at least 1".into());
        }
        if m.n_z < 2 {
            return bad("model.n_z", format!("{} is below 2", m.n_z));
        }
        if !(m.tau > 0.0 && m.tau <= 1.0) {
            return bad("model.tau", format!("{} is not in (0, 1]", m.tau));
        }
        if m.pretrained.is_some() && m.stem == Stem::Official3x3 {
            tracing::info!("model.pretrained with the official 3×3 stem: conv1 stays randomly initialised");
        }
        if !(self.loss.lambda_gd >= 0.0 && self.loss.lambda_gd.is_finite()) {
            return bad("loss.lambda_gd", format!("{} must be ≥ 0", self.loss.lambda_gd));
        }
        if self.loss.continuous_steps == 0 {
            return bad("loss.continuous_steps", "must be at least 1 (360 samples a turn at 1°)".into());
        }
        let o = &self.optim;
        if !(o.lr > 0.0 && o.lr.is_finite()) {
            return bad("optim.lr", format!("{} must be > 0", o.lr));
        }
        for (key, v) in [("beta1", o.beta1), ("beta2", o.beta2)] {
            if !(0.0..1.0).contains(&v) {
                return bad(&format!("optim.{key}"), format!("{v} is not in [0, 1)"));
            }
        }
        if o.eps.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return bad("optim.eps", format!("{} must be > 0", o.eps));
        }
        if o.epochs == 0 {
            return bad("optim.epochs", "must be at least 1".into());
        }
        if o.lr_drops.windows(2).any(|w| w[0] >= w[1]) {
            return bad("optim.lr_drops", format!("{:?} is not strictly ascending", o.lr_drops));
        }
        if !(o.lr_factor > 0.0 && o.lr_factor.is_finite()) {
            return bad("optim.lr_factor", format!("{} must be > 0", o.lr_factor));
        }
        let v = &self.validation;
        if !(0.0..1.0).contains(&v.fraction) {
            return bad("validation.fraction", format!("{} is not in [0, 1)", v.fraction));
        }
        if v.every_epochs == 0 {
            return bad("validation.every_epochs", "must be at least 1".into());
        }
        if v.batch_size == 0 {
            return bad("validation.batch_size", "must be at least 1".into());
        }
        let r = &self.run;
        if r.prefetch == 0 {
            return bad("run.prefetch", "must be at least 1".into());
        }
        if r.log_every == 0 {
            return bad("run.log_every", "must be at least 1".into());
        }
        DeviceSpec::parse(&r.device, "config key `run.device`")?;
        limits::check(self)
    }

    /// Refuses a config that can be evaluated but not trained: the authors' conventions
    /// (`model.compat = "official"`) are only followed by the inference path.
    pub fn check_trainable(&self) -> Result<()> {
        if self.model.compat.is_dprost() {
            return Ok(());
        }
        Err(Error::config(
            "config key `model.compat`",
            "`official` is for evaluating checkpoints imported with `dprost import --official`; training \
             follows dprost's conventions (leave the key out)",
        ))
    }

    /// The device the config names.
    pub fn device(&self) -> Result<DeviceSpec> {
        DeviceSpec::parse(&self.run.device, "config key `run.device`")
    }

    /// Batch size of a training step.
    pub fn batch_size(&self) -> usize {
        self.data.n_real + self.data.n_pbr
    }

    /// The resolved config as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// A hash of everything that determines the training result: the config with the
    /// [`RESULT_NEUTRAL_KEYS`] (device, threads, run folder, logging and checkpoint frequency, final test
    /// split) set to fixed values.
    pub fn result_hash(&self) -> String {
        let text = serde_json::to_string(&self.neutralised()).unwrap_or_default();
        format!("{:016x}", fnv1a64(text.as_bytes()))
    }

    /// The config with every key of [`RESULT_NEUTRAL_KEYS`] at a fixed value.
    fn neutralised(&self) -> TrainConfig {
        let mut c = self.clone();
        let defaults = RunConfig::default();
        c.run.device = String::new();
        c.run.workers = 0;
        c.run.prefetch = 1;
        c.run.dir = None;
        c.run.log_every = defaults.log_every;
        c.run.checkpoint_every_steps = defaults.checkpoint_every_steps;
        c.validation.test_split = None;
        c
    }

    /// Every key that changes the result, as dotted key → JSON value.
    fn result_keys(&self) -> BTreeMap<String, serde_json::Value> {
        let mut keys = BTreeMap::new();
        flatten("", &serde_json::to_value(self.neutralised()).unwrap_or_default(), &mut keys);
        keys
    }

    /// The keys that change the result and differ between `self` and `other`, each as
    /// "key: self's value → other's value" ("default" for a key left out at its default), in key order.
    pub fn result_diff(&self, other: &TrainConfig) -> Vec<String> {
        let (a, b) = (self.result_keys(), other.result_keys());
        // A key a config leaves out is at its default.
        let shown =
            |v: Option<&serde_json::Value>| v.map_or_else(|| "default".to_string(), |v| v.to_string());
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        keys.into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| format!("{k}: {} → {}", shown(a.get(k)), shown(b.get(k))))
            .collect()
    }
}

/// Adds every leaf of `value` to `out` under its dotted key (arrays are leaves).
fn flatten(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, v, out);
            }
        }
        leaf => {
            out.insert(prefix.to_string(), leaf.clone());
        }
    }
}

/// `e`, where it is a config or data error about a config key that one of `overrides` gave, naming that
/// `--set` flag in place of the key (other errors as they are): also for what reads the config later.
pub fn named_by_set_flag(e: Error, overrides: &[String]) -> Error {
    let flag = |key: String| {
        let given = key.strip_prefix("config key `").and_then(|k| k.strip_suffix('`'));
        given.and_then(|k| set_flag_for(k, overrides)).unwrap_or(key)
    };
    match e {
        Error::Config { key, msg } => Error::Config { key: flag(key), msg },
        Error::Data { context, msg } => Error::Data { context: flag(context), msg },
        e => e,
    }
}

/// The `--set` flag among `overrides` ("key.path=value") that gave the dotted `key` (the last naming it or
/// a section above it), as the user typed it: `--set key.path=value`.
pub fn set_flag_for(key: &str, overrides: &[String]) -> Option<String> {
    let given = |o: &&String| {
        let k = o.split_once('=').map_or(o.as_str(), |(k, _)| k.trim());
        key.strip_prefix(k).is_some_and(|rest| rest.is_empty() || rest.starts_with(['.', '[']))
    };
    overrides.iter().rev().find(given).map(|o| format!("--set {o}"))
}

/// Applies one "key.path=value" override to a config's JSON; the value is parsed as JSON, falling back to a
/// string. Keys that the schema does not have are rejected naming the key.
pub fn apply_override(config: &mut serde_json::Value, text: &str) -> Result<()> {
    let ctx = format!("--set {text}");
    let (key, raw) =
        text.split_once('=').ok_or_else(|| Error::config(&ctx, "expected key.path=value".to_string()))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(Error::config(&ctx, format!("`{key}` is not a dotted key path")));
    }
    // Keys left out of files at their defaults are keys all the same.
    let mut full = TrainConfig::default();
    full.model.compat = Compat::Official;
    full.data.symmetric_objects = Some(Vec::new());
    full.data.real.allow_missing_frames = true;
    full.data.pbr.allow_missing_frames = true;
    full.run.tf32 = true;
    let schema = serde_json::to_value(full).unwrap_or_default();
    let mut known = &schema;
    let mut so_far = Vec::new();
    for part in key.split('.') {
        so_far.push(part);
        known = known.get(part).ok_or_else(|| {
            let here = so_far[..so_far.len() - 1].join(".");
            let options = known
                .as_object()
                .map(|m| m.keys().cloned().collect::<Vec<_>>().join(", "))
                .unwrap_or_else(|| format!("none: `{here}` is not a section"));
            Error::config(
                &ctx,
                format!("unknown config key `{}` (known keys here: {options})", so_far.join(".")),
            )
        })?;
    }
    let value = match serde_json::from_str::<serde_json::Value>(raw) {
        Ok(_) => serde_json::from_str::<UniqueKeys>(raw).map_err(|e| Error::config(&ctx, e.to_string()))?.0,
        Err(_) if looks_numeric(raw) => {
            return Err(Error::config(
                &ctx,
                format!(
                "`{}` is not a number JSON can hold: expected a JSON number (no leading `+` or `.`, within \
                 ±1.8e308)",
                raw.trim()
            ),
            ))
        }
        Err(_) => serde_json::Value::String(raw.to_string()),
    };
    let mut node = config;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let map = match node {
            serde_json::Value::Object(map) => map,
            _ => return Err(Error::config(&ctx, format!("`{}` is not a section", parts[..i].join(".")))),
        };
        if i + 1 == parts.len() {
            merge(map.entry(part.to_string()).or_insert(serde_json::Value::Null), value);
            return Ok(());
        }
        node = map.entry(part.to_string()).or_insert_with(|| serde_json::Value::Object(Default::default()));
    }
    Ok(())
}

/// Whether `raw`, which is not JSON, is written as a number (as `1e400`, past f64's range, or `+5` are).
fn looks_numeric(raw: &str) -> bool {
    let raw = raw.trim();
    raw.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '+' || c == '.')
        && raw.parse::<f64>().is_ok()
}

/// Sets `target` to `value`, key by key where both are objects (a section set with `--set optim={...}`
/// keeps the keys it does not name), else whole.
fn merge(target: &mut serde_json::Value, value: serde_json::Value) {
    match (target, value) {
        (serde_json::Value::Object(old), serde_json::Value::Object(new)) => {
            for (key, v) in new {
                merge(old.entry(key).or_insert(serde_json::Value::Null), v);
            }
        }
        (target, value) => *target = value,
    }
}
