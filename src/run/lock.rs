//! The lock of a run folder: one process trains in a folder at a time. It is an advisory `flock` on
//! `RUN_DIR/.lock`, which the operating system releases when the process ends in any way (a crash or
//! `kill -9` included), so a stale lock never blocks the next start.

use crate::error::{Error, Result};
use crate::run::run_dir::RunDir;
use crate::util::fs;
use std::path::{Path, PathBuf};

/// A held run-folder lock; released when dropped.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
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
        let was_empty = std::fs::read_dir(dir).map_or(true, |mut entries| entries.next().is_none());
        let made = dir.ancestors().take_while(|a| !a.as_os_str().is_empty() && !a.exists()).last();
        let made = made.map(Path::to_path_buf);
        fs::create_dir_all(dir)?;
        let path = dir.join(".lock");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        if !try_lock(&file) {
            return Err(Error::checkpoint(
                dir,
                "another dprost process is training in this run folder; wait for it or set another run.dir",
            ));
        }
        Ok(RunLock { _file: file, dir: dir.to_path_buf(), was_empty, made })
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

#[cfg(unix)]
fn try_lock(file: &std::fs::File) -> bool {
    use std::os::fd::AsRawFd;
    // SAFETY: flock only reads the descriptor, which `file` keeps open for the call.
    unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) == 0 }
}

#[cfg(not(unix))]
fn try_lock(_file: &std::fs::File) -> bool {
    true
}
