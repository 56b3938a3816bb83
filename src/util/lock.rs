//! An advisory `flock` on `DIR/.lock`: one process writes into a folder at a time. The operating system
//! releases it when the process ends in any way (a crash or `kill -9` included), so a stale lock never blocks
//! the next start.

use crate::error::{Error, Result};
use crate::util::fs;
use std::path::Path;

/// A held folder lock; released when dropped.
#[derive(Debug)]
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    /// Takes the lock of `dir` (created if missing), or refuses with `busy` (a run-folder error, exit code 6)
    /// when another process holds it.
    pub fn acquire(dir: &Path, busy: &str) -> Result<Self> {
        fs::create_dir_all(dir)?;
        let path = dir.join(".lock");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        if !try_lock(&file) {
            return Err(Error::checkpoint(dir, busy));
        }
        Ok(FolderLock { _file: file })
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
