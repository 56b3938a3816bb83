//! Checkpoints: the weights (safetensors), the optimizer state and a JSON sidecar naming both files with
//! their sizes and hashes, plus epoch, step, RNG state, metrics and the config hash.
//!
//! Files are written under fresh names (`{slot}-{step:08}.*`, each through a temporary file and a rename),
//! and the sidecar `{slot}.json` is written last, atomically: a checkpoint exists only once its sidecar
//! has landed, and a crash at any point leaves the previous checkpoint intact. Loading verifies every
//! file's size and hash, and that its header is a safetensors file's, so a truncated or corrupt checkpoint
//! is refused with an error naming the file before anything else is read.

use crate::error::{Error, Result};
use crate::model::loss::StageLoss;
use crate::util::fs;
use crate::util::rng::RngState;
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The sidecar format version this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Which checkpoint of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// The most recent state, for `--resume`.
    Last,
    /// The state with the best validation score, for evaluation.
    Best,
}

impl Slot {
    /// The slot's file-name stem.
    pub fn name(self) -> &'static str {
        match self {
            Slot::Last => "last",
            Slot::Best => "best",
        }
    }
}

/// One file of a checkpoint as its sidecar records it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileRef {
    /// File name inside the checkpoint folder.
    pub file: String,
    /// Size in bytes.
    pub bytes: u64,
    /// `content_hash` of the file, 16 hex digits.
    pub hash: String,
}

/// Where training stands when a checkpoint is written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    /// The 0-based epoch in progress (equal to the number of finished epochs when `batch` is 0).
    pub epoch: usize,
    /// Batches of `epoch` already trained on.
    pub batch: usize,
    /// Optimizer steps taken since the start of the run.
    pub step: u64,
    /// The data sampler's RNG state after the last batch trained on.
    pub rng: RngState,
    /// The running and latest metrics.
    pub metrics: RunningMetrics,
    /// The best validation score so far, if any validation ran.
    pub best_score: Option<f64>,
}

/// The metrics a checkpoint carries: the current epoch's loss sums and the latest epoch's results. Absent
/// values are left out of the JSON.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunningMetrics {
    /// Steps of the epoch in progress.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epoch_loss_steps: Option<f64>,
    /// The sum of its batch losses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epoch_loss_sum: Option<f64>,
    /// The mean batch loss of the last finished epoch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_loss: Option<f64>,
    /// The last validation's ADD(-S)@0.1d of the last stage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_add_01d: Option<f64>,
    /// The last validation's Proj2D@5px of the last stage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_proj2d_5px: Option<f64>,
    /// The loss sums of the steps since the last `metrics.jsonl` line, so that a resumed run logs the
    /// same lines as an uninterrupted one.
    #[serde(default, skip_serializing_if = "LossWindow::is_empty")]
    pub window: LossWindow,
}

/// Loss sums over the steps of one log window.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWindow {
    /// Steps in the window.
    pub steps: usize,
    /// The sum of their total losses.
    pub total: f64,
    /// The sums of each stage's terms.
    pub stages: Vec<StageLoss>,
}

impl LossWindow {
    /// Whether no step is in the window.
    pub fn is_empty(&self) -> bool {
        self.steps == 0
    }

    /// Adds one step's losses.
    pub fn push(&mut self, stages: &[StageLoss], total: f64) {
        if self.stages.len() < stages.len() {
            self.stages.resize(stages.len(), StageLoss { gm: 0.0, gd: 0.0, re_deg: 0.0 });
        }
        for (s, v) in self.stages.iter_mut().zip(stages) {
            s.gm += v.gm;
            s.gd += v.gd;
            s.re_deg += v.re_deg;
        }
        self.total += total;
        self.steps += 1;
    }

    /// The mean total loss and each stage's mean terms.
    pub fn means(&self) -> (f64, Vec<StageLoss>) {
        let n = self.steps.max(1) as f64;
        (
            self.total / n,
            self.stages
                .iter()
                .map(|s| StageLoss { gm: s.gm / n, gd: s.gd / n, re_deg: s.re_deg / n })
                .collect(),
        )
    }
}

impl RunningMetrics {
    /// Adds one batch loss to the epoch in progress.
    pub fn add_batch(&mut self, loss: f64) {
        *self.epoch_loss_sum.get_or_insert(0.0) += loss;
        *self.epoch_loss_steps.get_or_insert(0.0) += 1.0;
    }

    /// Closes the epoch: its mean batch loss becomes `train_loss` and the sums are cleared. Returns the mean.
    pub fn end_epoch(&mut self) -> f64 {
        let mean = self.epoch_loss_sum.unwrap_or(0.0) / self.epoch_loss_steps.unwrap_or(1.0).max(1.0);
        self.train_loss = Some(mean);
        (self.epoch_loss_sum, self.epoch_loss_steps) = (None, None);
        mean
    }
}

/// A checkpoint's sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// Sidecar format version.
    pub format: u32,
    /// `TrainConfig::result_hash` of the run's config.
    pub config_hash: String,
    /// Training progress.
    pub progress: Progress,
    /// The weights file (safetensors).
    pub weights: FileRef,
    /// The optimizer state file, absent for weights-only checkpoints.
    pub optimizer: Option<FileRef>,
}

/// A content hash: 64-bit FNV-1a over the file's little-endian 8-byte words (the tail zero-padded) and
/// its length, in 16 hex digits. Fast enough for multi-hundred-megabyte checkpoints.
pub fn content_hash(path: &Path) -> Result<(u64, String)> {
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut total = 0u64;
    let mut buf = vec![0u8; 1 << 20];
    let mut carry: Vec<u8> = Vec::with_capacity(8);
    loop {
        let n = file.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        total += n as u64;
        let mut data = &buf[..n];
        if !carry.is_empty() {
            let take = (8 - carry.len()).min(data.len());
            carry.extend_from_slice(&data[..take]);
            data = &data[take..];
            if carry.len() == 8 {
                h = fnv_word(h, u64::from_le_bytes(carry[..8].try_into().unwrap_or([0; 8])));
                carry.clear();
            }
        }
        let mut chunks = data.chunks_exact(8);
        for c in &mut chunks {
            h = fnv_word(h, u64::from_le_bytes(c.try_into().unwrap_or([0; 8])));
        }
        carry.extend_from_slice(chunks.remainder());
    }
    if !carry.is_empty() {
        carry.resize(8, 0);
        h = fnv_word(h, u64::from_le_bytes(carry[..8].try_into().unwrap_or([0; 8])));
    }
    h = fnv_word(h, total);
    Ok((total, format!("{h:016x}")))
}

fn fnv_word(h: u64, w: u64) -> u64 {
    (h ^ w).wrapping_mul(0x0000_0100_0000_01b3)
}

/// Checks, reading its header alone, that the checkpoint file `path` of `bytes` bytes is a safetensors file:
/// the header's length, its JSON of tensors with their dtypes, shapes and contiguous data offsets, and that
/// the data end where the file does. A file that is not is a corrupt checkpoint, naming it.
fn check_safetensors_header(path: &Path, bytes: u64) -> Result<()> {
    let corrupt = |why: String| {
        Error::checkpoint(path, format!("corrupt checkpoint file: not a safetensors file: {why}"))
    };
    if bytes < 8 {
        return Err(corrupt(format!("{bytes} bytes, fewer than its header's length")));
    }
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|e| Error::io(path, e))?;
    let n = u64::from_le_bytes(len);
    if n > bytes - 8 {
        return Err(corrupt(format!(
            "its header would take {n} bytes of the {} after its length",
            bytes - 8
        )));
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).map_err(|e| Error::io(path, e))?;
    let meta: safetensors::tensor::Metadata =
        serde_json::from_slice(&header).map_err(|e| corrupt(format!("its header: {e}")))?;
    let end = 8 + n + meta.data_len() as u64;
    if end != bytes {
        return Err(corrupt(format!(
            "its header puts the end of the tensors' data at byte {end}, the file has {bytes}"
        )));
    }
    Ok(())
}

/// Writes the variables of `varmap` to `path` as safetensors, created like every other output (candle's
/// `VarMap::save` goes through a private temporary file, readable by its owner only).
pub fn write_varmap(varmap: &candle_nn::VarMap, path: &Path) -> Result<()> {
    let vars = varmap.data().lock().map_err(|_| Error::argument("variables", "lock poisoned"))?;
    write_tensors(vars.iter().map(|(k, v)| (k, v.as_tensor())), path)
}

/// Writes named tensors to `path` as safetensors, created like every other output (as [`write_varmap`]).
pub fn write_tensors<'a>(
    tensors: impl IntoIterator<Item = (&'a String, &'a candle_core::Tensor)>,
    path: &Path,
) -> Result<()> {
    let bytes = safetensors::serialize(tensors, None)
        .map_err(|e| Error::malformed(path, None, format!("cannot serialise the weights: {e}")))?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// A function that writes one checkpoint file at the path it is handed.
pub type FileWriter<'a> = &'a dyn Fn(&Path) -> Result<()>;

/// The checkpoints of one run, in one folder.
#[derive(Debug, Clone)]
pub struct CheckpointDir {
    dir: PathBuf,
}

impl CheckpointDir {
    /// The checkpoint folder `dir` (created if missing).
    pub fn new(dir: &Path) -> Result<Self> {
        fs::create_dir_all(dir)?;
        Ok(CheckpointDir { dir: dir.to_path_buf() })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// The sidecar path of `slot`.
    pub fn sidecar_path(&self, slot: Slot) -> PathBuf {
        self.dir.join(format!("{}.json", slot.name()))
    }

    /// Writes a checkpoint: `write_weights` and `write_optimizer` (if given) each write one file at the
    /// path they are handed; then the sidecar lands. Returns the sidecar. Unreferenced old files are removed.
    pub fn save(
        &self,
        slot: Slot,
        config_hash: &str,
        progress: Progress,
        write_weights: FileWriter,
        write_optimizer: Option<FileWriter>,
    ) -> Result<Sidecar> {
        let stem = format!("{}-{:08}", slot.name(), progress.step);
        let weights = self.write_file(&format!("{stem}.weights.safetensors"), write_weights)?;
        let optimizer = match write_optimizer {
            Some(w) => Some(self.write_file(&format!("{stem}.optimizer.safetensors"), w)?),
            None => None,
        };
        let sidecar = Sidecar {
            format: FORMAT_VERSION,
            config_hash: config_hash.to_string(),
            progress,
            weights,
            optimizer,
        };
        fs::write_json_atomic(&self.sidecar_path(slot), &sidecar)?;
        self.remove_unreferenced()?;
        Ok(sidecar)
    }

    fn write_file(&self, name: &str, write: &dyn Fn(&Path) -> Result<()>) -> Result<FileRef> {
        let path = self.dir.join(name);
        let tmp = fs::tmp_path(&path);
        write(&tmp)?;
        let (bytes, hash) = content_hash(&tmp)?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        Ok(FileRef { file: name.to_string(), bytes, hash })
    }

    /// Reads and verifies the sidecar of `slot`; `None` if that checkpoint was never written. A sidecar
    /// that does not parse, or files that are missing, truncated, changed or not safetensors, are
    /// [`Error::Checkpoint`]s naming the file.
    pub fn load(&self, slot: Slot) -> Result<Option<Sidecar>> {
        let path = self.sidecar_path(slot);
        if !path.exists() {
            return Ok(None);
        }
        let sidecar: Sidecar = fs::read_json(&path).map_err(Error::in_checkpoint)?;
        if sidecar.format != FORMAT_VERSION {
            return Err(Error::checkpoint(
                &path,
                format!("checkpoint format {} (this dprost reads {FORMAT_VERSION})", sidecar.format),
            ));
        }
        self.verify(&path, &sidecar.weights)?;
        if let Some(o) = &sidecar.optimizer {
            self.verify(&path, o)?;
        }
        Ok(Some(sidecar))
    }

    /// The full path of a file a sidecar names.
    pub fn file_path(&self, file: &FileRef) -> PathBuf {
        self.dir.join(&file.file)
    }

    /// Checks that `file` names a plain file of this folder (a bare name, no folder part, no link), that
    /// its size and hash are the ones `sidecar` records and that it is a safetensors file; a checkpoint that
    /// fails is corrupt or incomplete, an [`Error::Checkpoint`].
    fn verify(&self, sidecar: &Path, file: &FileRef) -> Result<()> {
        let mut parts = Path::new(&file.file).components();
        let bare = matches!((parts.next(), parts.next()), (Some(std::path::Component::Normal(_)), None));
        if !bare {
            return Err(Error::checkpoint(
                sidecar,
                format!(
                    "corrupt checkpoint: names the file `{}`; expected a file name inside {}",
                    file.file,
                    self.dir.display()
                ),
            ));
        }
        let path = self.file_path(file);
        let meta = match std::fs::symlink_metadata(&path) {
            Ok(meta) => meta,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::checkpoint(
                    &path,
                    format!(
                        "checkpoint file is missing: the checkpoint {} names is incomplete",
                        sidecar.display()
                    ),
                ))
            }
            Err(e) => return Err(Error::io(&path, e)),
        };
        if !meta.is_file() {
            return Err(Error::checkpoint(
                &path,
                format!(
                    "is not a plain file (named by {}); checkpoint files are plain files",
                    sidecar.display()
                ),
            ));
        }
        let (bytes, hash) = content_hash(&path)?;
        if bytes != file.bytes {
            return Err(Error::checkpoint(
                &path,
                format!(
                    "checkpoint file is truncated or changed: {bytes} bytes, the sidecar records {}",
                    file.bytes
                ),
            ));
        }
        if hash != file.hash {
            return Err(Error::checkpoint(
                &path,
                format!("checkpoint file is corrupt: hash {hash}, the sidecar records {}", file.hash),
            ));
        }
        check_safetensors_header(&path, bytes)
    }

    /// Removes checkpoint files that no sidecar references, and leftover temporary files.
    pub fn remove_unreferenced(&self) -> Result<()> {
        let mut keep = Vec::new();
        for slot in [Slot::Last, Slot::Best] {
            let path = self.sidecar_path(slot);
            if let Ok(s) = fs::read_json::<Sidecar>(&path) {
                keep.push(s.weights.file);
                keep.extend(s.optimizer.map(|o| o.file));
            }
        }
        let entries = std::fs::read_dir(&self.dir).map_err(|e| Error::io(&self.dir, e))?;
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            let ours =
                name.ends_with(".safetensors") || (name.contains(".safetensors.") && name.ends_with(".tmp"));
            if ours && !keep.contains(&name) {
                std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            }
        }
        Ok(())
    }
}
