//! The lock of a run folder: one process trains in a folder at a time (a [`FolderLock`] on
//! `RUN_DIR/.lock`, whose file goes with the lock however the command ends but by a kill), and a start
//! that fails leaves the folder as it found it.

use crate::error::{Error, Result};
use crate::run::run_dir::RunDir;
use crate::util::lock::FolderLock;
use std::path::{Path, PathBuf};

/// A held run-folder lock; released, and its file removed, when dropped (or by
/// [`crate::util::lock::remove_held_lock_files`] when Ctrl-C ends the process at once).
#[derive(Debug)]
pub struct RunLock {
    _lock: FolderLock,
    dir: PathBuf,
    /// Whether the folder was missing or empty when the lock was taken.
    was_empty: bool,
    /// The outermost folder that taking the lock created, when it created any.
    made: Option<PathBuf>,
}

impl RunLock {
    /// Takes the lock of the run folder `dir` (created if missing), or refuses when another process holds
    /// it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        // A folder that cannot be read is not taken for empty: a failed start then removes nothing there.
        let was_empty = crate::util::fs::is_missing_or_empty(dir).unwrap_or(false);
        let made = dir.ancestors().take_while(|a| !a.as_os_str().is_empty() && !a.exists()).last();
        let made = made.map(Path::to_path_buf);
        let lock = FolderLock::acquire(
            dir,
            "another dprost process is training in this run folder; wait for it or set another run.dir",
        )?
        .removing_file();
        Ok(RunLock { _lock: lock, dir: dir.to_path_buf(), was_empty, made })
    }

    /// Releases the lock and passes `result` on. When `result` is an error and the folder was empty or
    /// missing before, what the failed start left in it (lock, config, an empty checkpoints folder, nothing
    /// else) is removed first, with the folders the lock created.
    pub fn release_after<T, E>(self, result: std::result::Result<T, E>) -> std::result::Result<T, E> {
        if result.is_err() && self.was_empty {
            if let Err(e) = self.clear() {
                tracing::warn!("{e}");
            }
        }
        result
    }

    fn clear(&self) -> Result<()> {
        if !RunDir::clear_unstarted(&self.dir)? {
            return Ok(());
        }
        let Some(made) = &self.made else { return Ok(()) };
        for dir in self.dir.ancestors() {
            std::fs::remove_dir(dir).map_err(|e| Error::io(dir, e))?;
            if dir == made {
                break;
            }
        }
        Ok(())
    }
}
