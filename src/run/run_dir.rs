//! The run directory: the resolved config, `metrics.jsonl`, the checkpoints and the loss curve.
//!
//! ```text
//! RUN_DIR/config.json          the resolved config, with absolute paths (the run works from any folder)
//! RUN_DIR/metrics.jsonl        one JSON record per logged step and per validation
//! RUN_DIR/checkpoints/         last.json, best.json and the files they name (see `checkpoint`)
//! RUN_DIR/loss.png             the loss and validation curves, redrawn at every validation and at the end
//! RUN_DIR/summary.json         written when the run ends
//! RUN_DIR/.lock                held while a process works in the folder (`run::lock`)
//! RUN_DIR/import.json          only in a run folder `dprost import` made (`run::official::IMPORT_MARKER`)
//! ```

use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::model::loss::StageLoss;
use crate::run::checkpoint::{CheckpointDir, Slot};
use crate::util::fs::{self, listed_names, names_in};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The resolved config's file in a run folder.
pub const CONFIG_JSON: &str = "config.json";

/// The pose quality of one cascade stage on the validation part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageScore {
    /// Fraction of instances with ADD(-S) below 0.1 d.
    pub add_01d: f64,
    /// Fraction of instances with Proj2D below 5 px.
    pub proj2d_5px: f64,
    /// Mean rotation error in degrees.
    pub re_deg: f64,
    /// Mean translation error in millimetres.
    pub te_mm: f64,
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MetricsRecord {
    /// A logged training step: each stage's loss and rotation error, averaged over the steps of the log
    /// window that ends with it.
    Train {
        /// 0-based epoch.
        epoch: usize,
        /// Optimizer steps taken so far (this one included).
        step: u64,
        /// The learning rate of this step.
        lr: f64,
        /// The total loss Σ_i (GM_i + λ_GD·GD_i).
        loss: f64,
        /// Per-stage losses and training RE.
        stages: Vec<StageLoss>,
        /// Training throughput since the previous logged step.
        samples_per_s: f64,
        /// Share of that time spent waiting for data.
        data_wait: f64,
    },
    /// A validation pass.
    Validation {
        /// The epoch after which it ran (0-based).
        epoch: usize,
        /// Optimizer steps taken so far.
        step: u64,
        /// Scores of the initial pose (from the box).
        initial: StageScore,
        /// Scores after each stage.
        stages: Vec<StageScore>,
        /// The score `best` is chosen by: the last stage's ADD(-S)@0.1d + Proj2D@5px.
        score: f64,
    },
}

/// Whether `score` makes a new `best`: strictly above the best so far, or the first score (the training
/// loop's rule, and the loss curve's mark of `best`).
pub fn is_new_best(best: Option<f64>, score: f64) -> bool {
    best.is_none_or(|b| score > b)
}

impl MetricsRecord {
    /// The step the record was written at.
    pub fn step(&self) -> u64 {
        match self {
            MetricsRecord::Train { step, .. } | MetricsRecord::Validation { step, .. } => *step,
        }
    }
}

/// The error for `root`, which holds no `config.json`: missing, a file, or a folder of something else.
fn not_a_run(root: &Path) -> Error {
    let meta = match std::fs::metadata(root) {
        Ok(meta) => meta,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Error::missing(root, "no such run folder")
        }
        Err(e) => return Error::io(root, e),
    };
    if !meta.is_dir() {
        let hint = match (root.file_name(), root.parent()) {
            (Some(name), Some(parent)) if name == CONFIG_JSON => {
                format!(": give the folder that holds it, {}", parent.display())
            }
            _ => String::new(),
        };
        return Error::checkpoint(root, format!("is a file, not a run folder{hint}"));
    }
    let mut names = names_in(root).unwrap_or_default();
    names.sort();
    let runs: Vec<String> =
        names.iter().filter(|n| root.join(n).join(CONFIG_JSON).is_file()).cloned().collect();
    let holds = match (names.is_empty(), runs.is_empty()) {
        (true, _) => "it is empty".to_string(),
        (false, false) => format!("it holds the run folders {}", listed_names(&runs)),
        (false, true) => format!("it holds {}", listed_names(&names)),
    };
    Error::checkpoint(root, format!("is not a run folder (no config.json): {holds}"))
}

/// An open run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
    checkpoints: CheckpointDir,
}

impl RunDir {
    /// Starts a new run in `root`, writing the resolved config with absolute paths. Refuses a folder that
    /// already holds a run (resume it with `--resume`, or choose another `run.dir`).
    pub fn create(root: &Path, config: &TrainConfig) -> Result<Self> {
        if root.join(CONFIG_JSON).exists() {
            return Err(Error::checkpoint(
                root.display().to_string(),
                "already holds a run (config.json): resume it with --resume, or set another run.dir"
                    .to_string(),
            ));
        }
        fs::create_dir_all(root)?;
        Self::write_config(root, config)?;
        Self::at(root)
    }

    /// Starts the run in `root` again from nothing: for a run folder that never wrote a checkpoint (a run
    /// that failed or was killed before its first one). The config is replaced and the logs, loss curve,
    /// summary and stray checkpoint files of the earlier try are removed. A folder with a `best` checkpoint
    /// but no `last` one is refused, as starting again would lose `best`.
    pub fn restart(root: &Path, config: &TrainConfig) -> Result<Self> {
        let run = Self::at(root)?;
        if run.has_checkpoint() {
            return Err(Error::checkpoint(root, "has a checkpoint: resume it with --resume instead"));
        }
        if run.checkpoints.sidecar_path(Slot::Best).exists() {
            return Err(Error::checkpoint(
                root,
                "holds a `best` checkpoint but no `last` one, so it can be neither continued nor started \
                 again without losing `best`; set another run.dir",
            ));
        }
        for path in [run.metrics_path(), run.plot_path(), run.summary_path()] {
            fs::remove_file_if_exists(&path)?;
        }
        run.checkpoints.remove_unreferenced()?;
        Self::write_config(root, config)?;
        Ok(run)
    }

    /// Whether the run folder `root` has a `last` checkpoint sidecar (its config is not read).
    pub fn holds_checkpoint(root: &Path) -> Result<bool> {
        Ok(Self::at(root)?.has_checkpoint())
    }

    /// Empties the folder `root` when it holds only what a start that failed before training leaves: the
    /// lock, the config and an empty `checkpoints/`. Returns whether it did; a folder holding anything
    /// else is left as it is.
    pub fn clear_unstarted(root: &Path) -> Result<bool> {
        let entries = names_in(root)?;
        let unstarted = entries.iter().all(|name| match name.as_str() {
            ".lock" | CONFIG_JSON => root.join(name).is_file(),
            "checkpoints" => names_in(&root.join(name)).is_ok_and(|e| e.is_empty()),
            _ => false,
        });
        if !unstarted {
            return Ok(false);
        }
        for name in &entries {
            let path = root.join(name);
            if path.is_dir() { std::fs::remove_dir(&path) } else { std::fs::remove_file(&path) }
                .map_err(|e| Error::io(&path, e))?;
        }
        Ok(true)
    }

    fn write_config(root: &Path, config: &TrainConfig) -> Result<()> {
        let config = config.with_absolute_paths()?;
        fs::write_atomic(&root.join(CONFIG_JSON), format!("{}\n", config.to_json()).as_bytes())
    }

    /// Opens an existing run for `--resume`: its folder and its resolved config. A folder that does not
    /// exist is an [`Error::Io`] of kind `NotFound`; a file, or a folder without `config.json`, is an
    /// [`Error::Checkpoint`] that says what it is.
    pub fn open(root: &Path) -> Result<(Self, TrainConfig)> {
        let path = root.join(CONFIG_JSON);
        if !path.is_file() {
            return Err(not_a_run(root));
        }
        let value: serde_json::Value = fs::read_json(&path)?;
        let config = TrainConfig::from_stored_value(value, &path.display().to_string())?;
        config.validate()?;
        Ok((Self::at(root)?, config))
    }

    fn at(root: &Path) -> Result<Self> {
        Ok(RunDir { root: root.to_path_buf(), checkpoints: CheckpointDir::new(&root.join("checkpoints"))? })
    }

    /// The run folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The checkpoints of the run.
    pub fn checkpoints(&self) -> &CheckpointDir {
        &self.checkpoints
    }

    /// Whether the run has a `last` checkpoint sidecar (written or not, verified or not).
    pub fn has_checkpoint(&self) -> bool {
        self.checkpoints.sidecar_path(Slot::Last).exists()
    }

    /// `config.json`, the resolved config.
    pub fn config_path(&self) -> PathBuf {
        self.root.join(CONFIG_JSON)
    }

    /// `metrics.jsonl`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// The loss-curve PNG.
    pub fn plot_path(&self) -> PathBuf {
        self.root.join("loss.png")
    }

    /// `summary.json`.
    pub fn summary_path(&self) -> PathBuf {
        self.root.join("summary.json")
    }

    /// Appends one record as a line of `metrics.jsonl`.
    pub fn append_metrics(&self, record: &MetricsRecord) -> Result<()> {
        let path = self.metrics_path();
        let mut line = serde_json::to_vec(record).map_err(|source| Error::json(path.clone(), source))?;
        line.push(b'\n');
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        file.write_all(&line).map_err(|e| Error::io(&path, e))
    }

    /// Reads `metrics.jsonl` (empty if absent). A cut-off last line (a run killed while writing) is skipped;
    /// a malformed line elsewhere is an error naming its line.
    pub fn read_metrics(&self) -> Result<Vec<MetricsRecord>> {
        let path = self.metrics_path();
        if !path.exists() {
            return Ok(Vec::new());
        }
        let text = fs::read_text(&path)?;
        let lines: Vec<&str> = text.lines().collect();
        let complete = text.ends_with('\n');
        let mut out = Vec::with_capacity(lines.len());
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str(line) {
                Ok(r) => out.push(r),
                Err(_) if i + 1 == lines.len() && !complete => {
                    tracing::warn!("{}: skipping a cut-off last line", path.display());
                }
                Err(e) => return Err(Error::malformed(&path, Some(i + 1), e.to_string())),
            }
        }
        Ok(out)
    }

    /// Keeps only what was logged before a checkpoint at `step` with `epochs_done` finished epochs: the
    /// training lines up to `step` (inclusive) and the validations of the finished epochs. A resumed run
    /// drops what a killed run logged after its last checkpoint, so that the file reads as one uninterrupted
    /// run; a run started again keeps nothing.
    pub fn keep_metrics_until(&self, step: u64, epochs_done: usize) -> Result<()> {
        if !self.metrics_path().exists() {
            return Ok(());
        }
        let records = self.read_metrics()?;
        let kept = |r: &&MetricsRecord| match r {
            MetricsRecord::Train { step: s, .. } => *s <= step,
            MetricsRecord::Validation { epoch, .. } => *epoch < epochs_done,
        };
        let mut bytes = Vec::new();
        for r in records.iter().filter(kept) {
            let path = self.metrics_path();
            bytes.extend(serde_json::to_vec(r).map_err(|source| Error::json(path, source))?);
            bytes.push(b'\n');
        }
        fs::write_atomic(&self.metrics_path(), &bytes)
    }
}
