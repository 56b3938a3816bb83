//! The authors' released checkpoints, read without Python: a PyTorch `.pth` is a zip whose `data.pkl`
//! pickles their `Trainer`'s state (the model's `state_dict` under `state_dict`, possibly with DDP's
//! `module.` prefix, the epoch and their config). Their parameter names are mapped to dprost's, every
//! tensor's shape is checked against the network the names describe, and a run folder is written that
//! every command reads.
//!
//! Names: `local_network.{i}.` is stage i − 1; in it `model.0` is conv1 (3×3, stride 2, padding 2, with
//! bias: dprost's official stem), `model.1` bn1, `model.4` … `model.7` layer1 … layer4, and the heads
//! `rotat_fc` and `trans_fc`. `num_batches_tracked` is read and dropped.

mod symmetric;

pub use symmetric::{authors_symmetric_objects, imported_symmetric_objects};

use super::checkpoint::{write_tensors, Progress, RunningMetrics, Slot};
use super::load::check_finite;
use super::run_dir::RunDir;
use crate::compat::{Compat, OFFICIAL_IMG_RATIO};
use crate::config::{Backbone, Projector, SymmetricLoss, TrainConfig};
use crate::error::{Error, Result};
use crate::model::{resnet_config, stage_prefix};
use crate::nn::refiner::StageNet;
use crate::util::progress;
use crate::util::rng::{derived_rng, RngState};
use candle_core::pickle::{Object, PthTensors, Stack, TensorInfo};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The file that marks a run folder as made by `dprost import` from an authors' checkpoint: it evaluates,
/// and a later import may replace it, but training does not continue it.
pub const IMPORT_MARKER: &str = "import.json";

/// Whether `dir` holds a run folder that `dprost import` wrote before it marked them with [`IMPORT_MARKER`]:
/// a `config.json` whose `model.compat` is `"official"` (a config `dprost train` refuses, so no trained
/// run has one) beside a `checkpoints/` with a `best` checkpoint and no `last` one, as every import wrote.
/// Whether the folder holds anything else is the caller's to check.
pub fn is_unmarked_import(dir: &Path) -> bool {
    let config = crate::util::fs::read_json_value(&dir.join("config.json"));
    let official =
        config.ok().is_some_and(|c| c.pointer("/model/compat").and_then(|v| v.as_str()) == Some("official"));
    let checkpoints = dir.join("checkpoints");
    let sidecar = |slot: Slot| checkpoints.join(format!("{}.json", slot.name()));
    official && sidecar(Slot::Best).is_file() && !sidecar(Slot::Last).exists()
}

/// The prefix of a stage's network in the authors' names.
const STAGE: &str = "local_network.";

/// The authors' module names inside a stage and dprost's for the same parameters.
const PARTS: [(&str, &str); 8] = [
    ("model.0.", "backbone.conv1."),
    ("model.1.", "backbone.bn1."),
    ("model.4.", "backbone.layer1."),
    ("model.5.", "backbone.layer2."),
    ("model.6.", "backbone.layer3."),
    ("model.7.", "backbone.layer4."),
    ("rotat_fc.", "rot_head."),
    ("trans_fc.", "trans_head."),
];

/// dprost's name of the authors' parameter `name` (without `module.`); `None` for a name that is not one.
pub fn dprost_name(name: &str) -> Option<String> {
    let rest = name.strip_prefix(STAGE)?;
    let (stage, rest) = rest.split_once('.')?;
    let stage: usize = stage.parse().ok().filter(|&s| s >= 1)?;
    PARTS.iter().find_map(|(theirs, ours)| {
        rest.strip_prefix(theirs).map(|tail| format!("{}.{ours}{tail}", stage_prefix(stage - 1)))
    })
}

/// The authors' name of dprost's parameter `name`; `None` for a name outside the stage networks.
pub fn official_name(name: &str) -> Option<String> {
    let rest = name.strip_prefix("stage")?;
    let (stage, rest) = rest.split_once('.')?;
    let stage: usize = stage.parse().ok()?;
    PARTS.iter().find_map(|(theirs, ours)| {
        rest.strip_prefix(ours).map(|tail| format!("{STAGE}{}.{theirs}{tail}", stage + 1))
    })
}

/// What the authors' checkpoint says about how it was trained, where it says it (their `config`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OfficialSettings {
    /// `arch.args.N_z`.
    pub n_z: Option<usize>,
    /// `arch.args.bbox_size`: the crop size.
    pub crop_size: Option<usize>,
    /// `arch.args.img_ratio`.
    pub img_ratio: Option<f64>,
    /// `data_loader.args.obj_list`.
    pub objects: Option<Vec<u32>>,
    /// `data_loader.args.data_dir`.
    pub data_dir: Option<String>,
    /// `mesh_loader.args.use_mesh`.
    pub use_mesh: Option<bool>,
    /// `reference_loader.args.reference_N`.
    pub n_ref: Option<usize>,
    /// `reference_loader.args.ref_size`: the reference's side S.
    pub ref_size: Option<usize>,
    /// The checkpoint's `epoch`.
    pub epoch: Option<usize>,
}

/// An authors' checkpoint, read and checked.
#[derive(Debug)]
pub struct OfficialCheckpoint {
    /// The file.
    pub path: PathBuf,
    /// The weights under dprost's names, f32 on the CPU.
    pub tensors: BTreeMap<String, Tensor>,
    /// The backbone the tensors describe.
    pub backbone: Backbone,
    /// The number of cascade stages.
    pub stages: usize,
    /// Whether the names carried DDP's `module.` prefix.
    pub module_prefix: bool,
    /// What its config says.
    pub settings: OfficialSettings,
}

/// The value of `key` in a pickled dict.
fn entry<'a>(obj: &'a Object, key: &str) -> Option<&'a Object> {
    let Object::Dict(items) = obj else { return None };
    items.iter().find(|(k, _)| matches!(k, Object::Unicode(s) if s == key)).map(|(_, v)| v)
}

/// The value at a path of keys; a pickled object's state (`Build`) is looked into.
fn at<'a>(obj: &'a Object, keys: &[&str]) -> Option<&'a Object> {
    keys.iter().try_fold(obj, |o, k| match o {
        Object::Build { args, .. } => entry(args, k),
        _ => entry(o, k),
    })
}

fn int(obj: Option<&Object>) -> Option<i64> {
    match obj? {
        Object::Int(i) => Some(*i as i64),
        Object::Long(i) => Some(*i),
        _ => None,
    }
}

fn float(obj: Option<&Object>) -> Option<f64> {
    match obj? {
        Object::Float(f) => Some(*f),
        other => int(Some(other)).map(|i| i as f64),
    }
}

fn settings_of(top: &Object) -> OfficialSettings {
    let config = at(top, &["config", "_config"]);
    let get = |keys: &[&str]| config.and_then(|c| at(c, keys));
    let objects = match get(&["data_loader", "args", "obj_list"]) {
        Some(Object::List(items)) | Some(Object::Tuple(items)) => {
            items.iter().map(|o| int(Some(o)).and_then(|i| u32::try_from(i).ok())).collect()
        }
        _ => None,
    };
    OfficialSettings {
        n_z: int(get(&["arch", "args", "N_z"])).and_then(|v| usize::try_from(v).ok()),
        crop_size: int(get(&["arch", "args", "bbox_size"])).and_then(|v| usize::try_from(v).ok()),
        img_ratio: float(get(&["arch", "args", "img_ratio"])),
        objects,
        data_dir: match get(&["data_loader", "args", "data_dir"]) {
            Some(Object::Unicode(s)) => Some(s.clone()),
            _ => None,
        },
        use_mesh: match get(&["mesh_loader", "args", "use_mesh"]) {
            Some(Object::Bool(b)) => Some(*b),
            _ => None,
        },
        n_ref: int(get(&["reference_loader", "args", "reference_N"])).and_then(|v| usize::try_from(v).ok()),
        ref_size: int(get(&["reference_loader", "args", "ref_size"])).and_then(|v| usize::try_from(v).ok()),
        epoch: int(entry(top, "epoch")).and_then(|v| usize::try_from(v).ok()),
    }
}

/// The pickled object of `path`'s `data.pkl`, with the name of the zip folder that holds the tensor data.
fn read_pickle(path: &Path) -> Result<(Object, String)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let not_pth = |e: &dyn std::fmt::Display| {
        Error::malformed(
            path,
            None,
            format!("not a PyTorch checkpoint (the zip of pickles torch.save writes since 1.6): {e}"),
        )
    };
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| not_pth(&e))?;
    let name = zip
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.into_owned()))
        .find(|n| n.ends_with("data.pkl"))
        .ok_or_else(|| not_pth(&"the zip has no data.pkl"))?;
    let entry = zip.by_name(&name).map_err(|e| not_pth(&e))?;
    let mut stack = Stack::empty();
    stack
        .read_loop(&mut std::io::BufReader::new(entry))
        .map_err(|e| Error::malformed(path, None, format!("{name} does not unpickle: {e}")))?;
    let obj = stack.finalize().map_err(|e| Error::malformed(path, None, format!("{name}: {e}")))?;
    Ok((obj, name.trim_end_matches(".pkl").to_string()))
}

/// The tensors of a pickled `state_dict`, by name (entries that are not tensors, such as `_metadata`,
/// are skipped).
fn tensor_infos(state: &Object, dir: &str, path: &Path) -> Result<Vec<TensorInfo>> {
    let Object::Dict(items) = state else {
        return Err(Error::checkpoint(path, "its `state_dict` is not a dict of tensors"));
    };
    let mut out = Vec::with_capacity(items.len());
    for (name, value) in items {
        let info = value
            .clone()
            .into_tensor_info(name.clone(), Path::new(dir))
            .map_err(|e| Error::checkpoint(path, format!("tensor {name:?} cannot be read: {e}")))?;
        out.extend(info);
    }
    Ok(out)
}

/// Blocks per layer of stage 1, from the names `model.{4..7}.{j}.` (`None` when a layer has no block).
fn blocks_per_layer(names: &[String]) -> [usize; 4] {
    let mut blocks = [0usize; 4];
    for name in names {
        for (k, count) in blocks.iter_mut().enumerate() {
            let prefix = format!("{STAGE}1.model.{}.", k + 4);
            if let Some(j) =
                name.strip_prefix(&prefix).and_then(|r| r.split('.').next()?.parse::<usize>().ok())
            {
                *count = (*count).max(j + 1);
            }
        }
    }
    blocks
}

/// Reads and checks an authors' checkpoint: every tensor must be one of the cascade of ResNet18/34 stage
/// networks its names describe, with that network's shape, and every tensor of that network must be there.
/// Errors name the file and the tensor.
pub fn read_official(path: &Path) -> Result<OfficialCheckpoint> {
    let (top, dir) = read_pickle(path)?;
    let (state, key) = match entry(&top, "state_dict") {
        Some(state) => (state, Some("state_dict")),
        None => (&top, None),
    };
    let infos = tensor_infos(state, &dir, path)?;
    if infos.is_empty() {
        return Err(Error::checkpoint(path, "holds no tensors: not a model checkpoint"));
    }
    let module_prefix = infos.iter().all(|i| i.name.starts_with("module."));
    let strip = |name: &str| -> String {
        if module_prefix {
            name.trim_start_matches("module.").to_string()
        } else {
            name.to_string()
        }
    };
    let names: Vec<String> = infos.iter().map(|i| strip(&i.name)).collect();
    if let Some(name) = names.iter().find(|n| n.contains(".conv3.")) {
        return Err(Error::checkpoint(
            path,
            format!("tensor `{name}` is a Bottleneck block's: a ResNet50 stage network; dprost has ResNet18 and 34"),
        ));
    }
    let blocks = blocks_per_layer(&names);
    let backbone = match blocks {
        [2, 2, 2, 2] => Backbone::Resnet18,
        [3, 4, 6, 3] => Backbone::Resnet34,
        other => {
            return Err(Error::checkpoint(
                path,
                format!(
                "stage 1 (`{STAGE}1.model.4` … `model.7`) has {other:?} blocks per layer: not the ResNet18 \
                     [2, 2, 2, 2] or ResNet34 [3, 4, 6, 3] of the authors' DProST"
            ),
            ))
        }
    };
    let mut stages = 0;
    for name in &names {
        if name.ends_with("num_batches_tracked") {
            continue;
        }
        let ours = dprost_name(name).ok_or_else(|| {
            Error::checkpoint(path, format!("tensor `{name}` is not a parameter of the authors' DProST"))
        })?;
        let stage: usize =
            ours.trim_start_matches("stage").split('.').next().and_then(|s| s.parse().ok()).unwrap_or(0);
        stages = stages.max(stage + 1);
    }
    let mut config = TrainConfig::default();
    config.model.backbone = backbone;
    config.model.stages = stages;
    let expected = expected_shapes(&config)?;
    let mut by_name: BTreeMap<String, &TensorInfo> = BTreeMap::new();
    for (info, name) in infos.iter().zip(&names) {
        if let Some(ours) = dprost_name(name).filter(|_| !name.ends_with("num_batches_tracked")) {
            let want = expected.get(&ours).ok_or_else(|| {
                Error::checkpoint(
                    path,
                    format!("tensor `{name}` is not part of a {backbone:?} stage network"),
                )
            })?;
            let got = info.layout.dims();
            if got != want.as_slice() {
                return Err(Error::checkpoint(
                    path,
                    format!(
                        "tensor `{name}` has shape {got:?}; the authors' {backbone:?} network has {want:?}"
                    ),
                ));
            }
            by_name.insert(ours, info);
        }
    }
    if let Some(missing) = expected.keys().find(|k| !by_name.contains_key(*k)) {
        let theirs = official_name(missing).unwrap_or_else(|| missing.clone());
        return Err(Error::checkpoint(
            path,
            format!("tensor `{theirs}` is missing: the {stages}-stage {backbone:?} cascade needs it"),
        ));
    }
    let pth = PthTensors::new(path, key).map_err(|e| Error::malformed(path, None, e.to_string()))?;
    let mut tensors = BTreeMap::new();
    let bar = progress::bar(by_name.len() as u64, "read");
    for (ours, info) in by_name {
        let tensor = pth
            .get(&info.name)
            .map_err(|e| Error::malformed(path, None, format!("tensor `{}` cannot be read: {e}", info.name)))?
            .ok_or_else(|| Error::malformed(path, None, format!("tensor `{}` has no data", info.name)))?
            .to_dtype(DType::F32)?;
        check_finite(path, &info.name, &tensor)?;
        tensors.insert(ours, tensor);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(OfficialCheckpoint {
        path: path.to_path_buf(),
        tensors,
        backbone,
        stages,
        module_prefix,
        settings: settings_of(&top),
    })
}

/// Every variable of the cascade `config` describes, with its shape.
fn expected_shapes(config: &TrainConfig) -> Result<BTreeMap<String, Vec<usize>>> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let rc = resnet_config(&config.model);
    for i in 0..config.model.stages {
        StageNet::new(vb.pp(stage_prefix(i)), &rc)?;
    }
    let vars = varmap.data().lock().map_err(|_| Error::argument("model variables", "lock poisoned"))?;
    Ok(vars.iter().map(|(k, v)| (k.clone(), v.dims().to_vec())).collect())
}

/// Where the run of an imported checkpoint finds its data.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportTarget {
    /// The BOP dataset root.
    pub dataset: PathBuf,
    /// The objects it refines; empty = the checkpoint's `obj_list`.
    pub objects: Vec<u32>,
    /// The folder of the official-convention reference features.
    pub reference_dir: PathBuf,
}

impl OfficialCheckpoint {
    /// The config of a run of this checkpoint under the authors' conventions (`model.compat = "official"`):
    /// its backbone and stages, the official 3×3 stem, N_z and the crop size of its config (else the
    /// paper's), the carved reference (the mesh projector for a `use_mesh` checkpoint), the loss they
    /// trained with (`loss.symmetric = off`), and the data of `target`.
    pub fn config(&self, target: &ImportTarget) -> Result<TrainConfig> {
        let s = &self.settings;
        if let Some(ratio) = s.img_ratio.filter(|r| (r - OFFICIAL_IMG_RATIO).abs() > 1e-12) {
            return Err(Error::checkpoint(
                &self.path,
                format!("was trained with img_ratio {ratio}; dprost follows the authors' default {OFFICIAL_IMG_RATIO}"),
            ));
        }
        let mut config = TrainConfig::default();
        config.model.backbone = self.backbone;
        config.model.stages = self.stages;
        config.model.compat = Compat::Official;
        config.model.projector = if self.uses_mesh() { Projector::Mesh } else { Projector::Fused };
        config.loss.symmetric = SymmetricLoss::Off;
        config.model.n_z = s.n_z.unwrap_or(config.model.n_z);
        config.data.crop_size = s.crop_size.unwrap_or(config.data.crop_size);
        config.data.root = target.dataset.clone();
        config.data.reference_dir = target.reference_dir.clone();
        if let Some(trained) = &s.objects {
            let untrained: Vec<u32> =
                target.objects.iter().copied().filter(|id| !trained.contains(id)).collect();
            if !untrained.is_empty() {
                return Err(Error::data(
                    format!("{}: data_loader.args.obj_list", self.path.display()),
                    format!(
                        "the checkpoint was trained on objects {trained:?} only; --obj-id/--objects asks for \
                         {untrained:?}, which it was not trained on: pick among {trained:?}"
                    ),
                ));
            }
        }
        config.data.objects = if target.objects.is_empty() {
            s.objects.clone().unwrap_or_default()
        } else {
            target.objects.clone()
        };
        config.validate()?;
        Ok(config)
    }

    /// Whether it was trained with `use_mesh` (their YCB-V setting): each stage sees the mesh rendered by
    /// pytorch3d, not the carved reference.
    pub fn uses_mesh(&self) -> bool {
        self.settings.use_mesh == Some(true)
    }

    /// Writes a new run folder `out` with `config` and this checkpoint's weights as its `best` checkpoint
    /// (a weights-only checkpoint at step 0, the epoch the authors' file records).
    pub fn write_run(&self, config: &TrainConfig, out: &Path) -> Result<RunDir> {
        let run = RunDir::create(out, config)?;
        let progress = Progress {
            epoch: self.settings.epoch.unwrap_or(0),
            batch: 0,
            step: 0,
            rng: RngState::capture(&derived_rng(config.run.seed, &[])),
            metrics: RunningMetrics::default(),
            best_score: None,
        };
        let write = |p: &Path| write_tensors(self.tensors.iter(), p);
        run.checkpoints().save(Slot::Best, &config.result_hash(), progress, &write, None)?;
        Ok(run)
    }
}
