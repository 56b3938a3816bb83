//! The run folder of an import is made beside `--out` (`.NAME.import-partial`, locked) and renamed onto it
//! once complete, so that a cut-off import never leaves a run behind, and the next one removes what it left.

use crate::error::{Error, Result};
use crate::run::official::is_unmarked_import;
use crate::run::run_dir::CONFIG_JSON;
use crate::util::fs;
use crate::util::fs::listed_names;
use crate::util::lock::FolderLock;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The file that marks a folder as an import's run folder: a later import into it may replace it.
pub const MARKER: &str = crate::run::official::IMPORT_MARKER;

/// What an import's run folder holds, besides the lock.
const IMPORT_ENTRIES: [&str; 3] = [CONFIG_JSON, "checkpoints", MARKER];

/// One thing an unfinished import made.
#[derive(Debug, Clone, PartialEq)]
enum Leftover {
    /// A file, or a folder with everything in it.
    Whole(PathBuf),
    /// A folder the import created, removed only while it is empty.
    IfEmpty(PathBuf),
}

/// What an import has made that is not finished yet: removed when the import fails ([`Leftovers::remove`]),
/// and before the Ctrl-C handler's exit at once ([`Leftovers::remove_then`]) when it is stopped.
#[derive(Debug, Clone, Default)]
pub struct Leftovers(Arc<Mutex<Vec<Leftover>>>);

impl Leftovers {
    fn push(&self, leftover: Leftover) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(leftover);
    }

    /// Records a file or folder that is removed, with what is in it, unless the import forgets it.
    pub(crate) fn push_whole(&self, path: PathBuf) {
        self.push(Leftover::Whole(path));
    }

    /// Records a folder made by the import that is removed if it is still empty.
    pub(crate) fn push_if_empty(&self, dir: PathBuf) {
        self.push(Leftover::IfEmpty(dir));
    }

    /// Forgets `path`: it is finished (or gone).
    pub(crate) fn forget(&self, path: &Path) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).retain(|l| match l {
            Leftover::Whole(p) | Leftover::IfEmpty(p) => p != path,
        });
    }

    /// Removes what was recorded, the latest first, as well as it can (each failure is logged).
    pub fn remove(&self) {
        remove_all(&mut self.0.lock().unwrap_or_else(|e| e.into_inner()));
    }

    /// Removes what was recorded, then runs `exit` (a Ctrl-C handler's exit) still holding the record, so
    /// that the import, whose errors pass through [`Leftovers::remove`], cannot report a failure that the
    /// removal caused.
    pub fn remove_then(&self, exit: impl FnOnce()) {
        let mut leftovers = self.0.lock().unwrap_or_else(|e| e.into_inner());
        remove_all(&mut leftovers);
        exit();
    }
}

fn remove_all(leftovers: &mut Vec<Leftover>) {
    for leftover in std::mem::take(leftovers).iter().rev() {
        let removed = match leftover {
            Leftover::Whole(p) if p.is_dir() => fs::remove_dir_all_if_exists(p),
            Leftover::Whole(p) => fs::remove_file_if_exists(p),
            Leftover::IfEmpty(p) => {
                let _ = std::fs::remove_dir(p);
                Ok(())
            }
        };
        if let Err(e) = removed {
            tracing::warn!("{e}");
        }
    }
}

/// The locked folder beside `--out` where the run folder is made.
#[derive(Debug)]
pub struct Staging {
    out: PathBuf,
    dir: PathBuf,
    old: PathBuf,
    _lock: FolderLock,
}

impl Staging {
    /// Checks `out` (missing, empty, or an earlier import's run folder) and opens its staging folder, after
    /// removing what a cut-off import left there; `leftovers` records what it makes.
    pub fn open(out: &Path, leftovers: &Leftovers) -> Result<Self> {
        let out = fs::absolute(out)?;
        let (Some(parent), Some(name)) = (out.parent(), out.file_name()) else {
            return Err(Error::config(
                "--out",
                format!("{}: expected a path that ends in a folder name", out.display()),
            ));
        };
        check_out(&out)?;
        let missing: Vec<PathBuf> =
            parent.ancestors().take_while(|a| !a.exists()).map(Path::to_path_buf).collect();
        for dir in missing.iter().rev() {
            leftovers.push_if_empty(dir.clone());
        }
        let name = name.to_string_lossy();
        let dir = parent.join(format!(".{name}.import-partial"));
        let old = parent.join(format!(".{name}.import-old"));
        let busy = format!("another dprost import is writing {}; wait for it to finish", out.display());
        let lock = FolderLock::acquire(&dir, &busy)?.removing_file();
        leftovers.push_whole(dir.clone());
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let path = entry.map_err(|e| Error::io(&dir, e))?.path();
            if path.file_name().is_some_and(|n| n != ".lock") {
                let stale = if path.is_dir() {
                    fs::remove_dir_all_if_exists(&path)
                } else {
                    fs::remove_file_if_exists(&path)
                };
                stale?;
            }
        }
        fs::remove_dir_all_if_exists(&old)?;
        Ok(Staging { out, dir, old, _lock: lock })
    }

    /// The folder the run is made in.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Renames the finished run folder onto `--out`, replacing an earlier import's there.
    pub fn install(self) -> Result<()> {
        let earlier = check_out(&self.out)?;
        if earlier {
            std::fs::rename(&self.out, &self.old).map_err(|e| Error::io(&self.out, e))?;
        } else if self.out.exists() {
            std::fs::remove_dir(&self.out).map_err(|e| Error::io(&self.out, e))?;
        }
        std::fs::rename(&self.dir, &self.out).map_err(|e| Error::io(&self.out, e))?;
        fs::remove_file_if_exists(&self.out.join(".lock"))?;
        fs::remove_dir_all_if_exists(&self.old)
    }
}

/// Whether `out` holds an earlier import's run folder (`false`: it is missing or empty): one marked with
/// [`MARKER`], or one written before imports were marked ([`is_unmarked_import`]), holding nothing else;
/// any other folder or file is refused, naming `--out`.
fn check_out(out: &Path) -> Result<bool> {
    let entries = match std::fs::read_dir(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(_) if out.is_file() => {
            return Err(Error::config(
                "--out",
                format!(
                    "{} is a file; expected a new or empty folder, or an earlier import's run folder",
                    out.display()
                ),
            ))
        }
        Err(e) => return Err(Error::io(out, e)),
        Ok(entries) => entries,
    };
    let mut names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names.retain(|n| n != ".lock");
    let others: Vec<String> =
        names.iter().filter(|n| !IMPORT_ENTRIES.contains(&n.as_str())).cloned().collect();
    if names.is_empty() {
        return Ok(false);
    }
    if others.is_empty() && (names.iter().any(|n| n == MARKER) || is_unmarked_import(out)) {
        return Ok(true);
    }
    let what = if names.iter().any(|n| n == MARKER) {
        "an earlier import's run folder with other files"
    } else {
        "not an earlier import's run folder"
    };
    Err(Error::config(
        "--out",
        format!(
            "{} is not empty and is {what} (it holds {}): give a new or empty folder, or remove it",
            out.display(),
            listed_names(if others.is_empty() { &names } else { &others })
        ),
    ))
}
