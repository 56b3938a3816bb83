//! Reading a training config, from a file, from config text built into the binary or from what a run
//! folder stored, with `--set` overrides: one path for all. Relative paths inside a config file are read
//! against the file's folder (those of built-in text against the folder it stands for); paths that an
//! override gives, as typed on a command line, and `run.dir` wherever it is given, against the working
//! folder. Every path is then made absolute, so that the stored config works from any folder.

use super::{apply_override, named_by_set_flag, set_flag_for, TrainConfig};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Where a training config comes from.
#[derive(Debug, Clone, Copy)]
pub enum ConfigSource<'a> {
    /// A config file (JSON): the relative paths it holds are read against its folder.
    File(&'a Path),
    /// Config text (JSON) built into the binary, as if it were the file `name` (which errors name): the
    /// relative paths it holds are read against `base` (itself relative to the working folder, or absolute).
    Text {
        /// The JSON text.
        text: &'a str,
        /// The file it stands for, e.g. `configs/demo.json`.
        name: &'a str,
        /// The folder its relative paths are read against, e.g. `configs`.
        base: &'a Path,
    },
    /// The config a run folder stored (its paths absolute), read from the file `file` (the run's
    /// `config.json`, named by errors about keys that no override gave).
    Stored {
        /// The stored config.
        config: &'a TrainConfig,
        /// The file it was read from.
        file: &'a Path,
    },
}

/// The run folder of a config file that sets no `run.dir`: `runs/<the file's stem>` under the working
/// folder.
pub fn default_run_dir(config_file: &Path) -> PathBuf {
    PathBuf::from("runs").join(config_file.file_stem().unwrap_or_default())
}

impl TrainConfig {
    /// Reads a config file and applies `overrides`: [`TrainConfig::from_source`] of
    /// [`ConfigSource::File`].
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self> {
        Self::from_source(ConfigSource::File(path), overrides)
    }

    /// The config of `source` with `overrides` ("key.path=value", the `--set` flags) applied, its relative
    /// paths resolved (those of a file against its folder, those of text against its `base`; those an
    /// override gives, and `run.dir`, against the working folder), made absolute and validated. An error
    /// about a key that an override gave names that `--set` flag, as the user typed it; one about another
    /// key names the file.
    pub fn from_source(source: ConfigSource<'_>, overrides: &[String]) -> Result<Self> {
        const SECTIONS: &str = "expected a JSON object of config sections (data, model, loss, optim, run, …)";
        let (mut value, base, file) = match source {
            ConfigSource::File(path) => {
                let value = crate::util::fs::read_json_value(path)?;
                if !value.is_object() {
                    return Err(Error::malformed(path, None, SECTIONS));
                }
                let base = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
                (value, base, path.display().to_string())
            }
            ConfigSource::Text { text, name, base } => {
                let value: serde_json::Value =
                    serde_json::from_str(text).map_err(|e| Error::config(name, e.to_string()))?;
                if !value.is_object() {
                    return Err(Error::config(name, SECTIONS));
                }
                (value, base, name.to_string())
            }
            ConfigSource::Stored { config, file } => {
                let value = serde_json::to_value(config).map_err(|e| Error::json(file, e))?;
                (value, Path::new("."), file.display().to_string())
            }
        };
        let mut given = serde_json::Value::Object(Default::default());
        for o in overrides {
            apply_override(&mut value, o)?;
            apply_override(&mut given, o)?;
        }
        // A wrong type under a key that `--set` gave names the flag, not the file.
        let blame = |key: &str| set_flag_for(key, overrides).unwrap_or_else(|| file.clone());
        let mut config = Self::deserialize(value, blame)?;
        config.resolve_paths_given(base, &given).map_err(|e| named_by_set_flag(e, overrides))?;
        config.validate_given(overrides)?;
        Ok(config)
    }

    /// [`Self::validate`], where an error concerns a key that one of `overrides` gave, naming that `--set`
    /// flag, as the user typed it, in place of the key.
    pub fn validate_given(&self, overrides: &[String]) -> Result<()> {
        self.validate().map_err(|e| named_by_set_flag(e, overrides))
    }

    /// Builds a config from JSON, reporting unknown keys and wrong types with their dotted path.
    pub fn from_value(value: serde_json::Value, context: &str) -> Result<Self> {
        Self::deserialize(value, |_| context.to_string())
    }

    /// Builds a config from JSON; an error names `context(key)` and the dotted key it is under.
    fn deserialize(value: serde_json::Value, context: impl Fn(&str) -> String) -> Result<Self> {
        serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            Error::config(format!("{}: key `{path}`", context(&path)), inner.to_string())
        })
    }

    /// Builds the config a run folder stored, as that run trained: a config from before `loss.symmetric`
    /// existed trained against the annotated pose, so the key reads as `off` there, not as today's default.
    pub fn from_stored_value(mut value: serde_json::Value, context: &str) -> Result<Self> {
        if let Some(loss) = value.get_mut("loss").and_then(serde_json::Value::as_object_mut) {
            loss.entry("symmetric").or_insert_with(|| serde_json::json!("off"));
        }
        Self::from_value(value, context)
    }

    /// Resolves every relative data path of the config against `base` (the config file's folder) and
    /// `run.dir` against the working folder, all made absolute, so that the stored config works from any
    /// folder.
    pub fn resolve_paths(&mut self, base: &Path) -> Result<()> {
        self.resolve_paths_given(base, &serde_json::Value::Null)
    }

    /// [`Self::resolve_paths`], but a path under a key that `given` (the JSON the overrides alone make)
    /// holds is read against the working folder.
    fn resolve_paths_given(&mut self, base: &Path, given: &serde_json::Value) -> Result<()> {
        let base = crate::util::fs::absolute(base)?;
        let typed = |key: &str| given.pointer(&format!("/{}", key.replace('.', "/"))).is_some();
        self.map_data_paths(&mut |key, p| {
            if p.is_relative() && !typed(key) {
                base.join(p)
            } else {
                p.to_path_buf()
            }
        });
        self.with_absolute_paths_in_place()
    }

    /// The config with every path made absolute against the working folder.
    pub fn with_absolute_paths(&self) -> Result<Self> {
        let mut c = self.clone();
        c.with_absolute_paths_in_place()?;
        Ok(c)
    }

    fn with_absolute_paths_in_place(&mut self) -> Result<()> {
        let mut failed = None;
        let mut absolute = |p: &Path| {
            crate::util::fs::absolute(p).unwrap_or_else(|e| {
                failed = Some(e);
                p.to_path_buf()
            })
        };
        self.map_data_paths(&mut |_, p| absolute(p));
        if let Some(dir) = self.run.dir.as_mut() {
            if dir.as_os_str().is_empty() {
                return Err(Error::config(
                    "config key `run.dir`",
                    "is empty: name the run folder, or leave the key out for runs/<config file name>",
                ));
            }
            *dir = absolute(dir);
        }
        failed.map_or(Ok(()), Err)
    }

    /// Applies `f(key, path)` to every non-empty data path of the config (dataset roots, references, lists,
    /// weights), `key` naming the config key it is under (`data.real.lists` for each list's file).
    fn map_data_paths(&mut self, f: &mut dyn FnMut(&str, &Path) -> PathBuf) {
        let mut fix = |key: &str, p: &mut PathBuf| {
            if !p.as_os_str().is_empty() {
                *p = f(key, p);
            }
        };
        fix("data.root", &mut self.data.root);
        fix("data.reference_dir", &mut self.data.reference_dir);
        for (name, split) in [("real", &mut self.data.real), ("pbr", &mut self.data.pbr)] {
            if let Some(r) = split.root.as_mut() {
                fix(&format!("data.{name}.root"), r);
            }
            let lists = format!("data.{name}.lists");
            split.lists.iter_mut().for_each(|l| fix(&lists, &mut l.file));
        }
        if let Some(p) = self.model.pretrained.as_mut() {
            fix("model.pretrained", p);
        }
    }
}
