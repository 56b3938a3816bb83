//! An advisory `flock` on `DIR/.lock`: one process writes into a folder at a time. The operating system
//! releases it when the process ends in any way (a crash or `kill -9` included), so a stale lock never blocks
//! the next start. A lock made [`FolderLock::removing_file`] also removes its file when released, and when
//! Ctrl-C ends the process at once ([`remove_held_lock_files`]).

use crate::error::{Error, Result};
use crate::util::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The files of the locks this process holds that are removed on release.
static REMOVED_ON_RELEASE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// A held folder lock; released when dropped.
#[derive(Debug)]
pub struct FolderLock {
    /// Held open: closing it lets go of the lock.
    _file: std::fs::File,
    path: PathBuf,
    /// Whether the release removes the file.
    remove: bool,
}

impl FolderLock {
    /// Takes the lock of `dir` (created if missing), or refuses with `busy` (a run-folder error, exit code 6)
    /// when another process holds it.
    pub fn acquire(dir: &Path, busy: &str) -> Result<Self> {
        fs::create_dir_all(dir)?;
        let path = dir.join(".lock");
        loop {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
                .map_err(|e| Error::io(&path, e))?;
            if !try_lock(&file) {
                return Err(Error::checkpoint(dir, busy));
            }
            // A process that released the lock may have removed its file after this one opened it: the lock
            // is then on a file that no other process finds, so it is taken again on the file there now.
            if names(&path, &file) {
                return Ok(FolderLock { _file: file, path, remove: false });
            }
        }
    }

    /// The lock, its file removed when it is released (before the lock is let go of), also by
    /// [`remove_held_lock_files`].
    pub fn removing_file(mut self) -> Self {
        self.remove = true;
        held().push(self.path.clone());
        self
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        if self.remove {
            held().retain(|p| p != &self.path);
            if let Err(e) = fs::remove_file_if_exists(&self.path) {
                tracing::warn!("{e}");
            }
        }
    }
}

/// Removes the files of the locks this process holds that are removed on release: for an exit that skips
/// their release (`std::process::exit`, as when Ctrl-C ends the process at once).
pub fn remove_held_lock_files() {
    for path in held().drain(..) {
        let _ = std::fs::remove_file(path);
    }
}

fn held() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    REMOVED_ON_RELEASE.lock().unwrap_or_else(|e| e.into_inner())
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

/// Whether `path` names the open `file` (the same device and inode).
#[cfg(unix)]
fn names(path: &Path, file: &std::fs::File) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(path), file.metadata()) {
        (Ok(a), Ok(b)) => (a.dev(), a.ino()) == (b.dev(), b.ino()),
        _ => false,
    }
}

#[cfg(not(unix))]
fn names(_path: &Path, _file: &std::fs::File) -> bool {
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lock_removing_its_file_holds_off_others_until_released_and_then_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let lock = FolderLock::acquire(dir.path(), "busy").unwrap().removing_file();
        let err = FolderLock::acquire(dir.path(), "busy").expect_err("a held lock is respected");
        assert!(err.to_string().contains("busy"), "{err}");
        drop(lock);
        assert!(!dir.path().join(".lock").exists(), "the release removes the file");
        let kept = FolderLock::acquire(dir.path(), "busy").expect("free again");
        drop(kept);
        assert!(dir.path().join(".lock").exists(), "a plain lock leaves its file");
    }

    #[test]
    fn a_lock_file_removed_after_it_was_opened_is_told_from_the_one_there_now() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".lock");
        let removed = std::fs::File::create(&path).unwrap();
        assert!(names(&path, &removed));
        std::fs::remove_file(&path).unwrap();
        assert!(!names(&path, &removed), "no file there");
        let now = std::fs::File::create(&path).unwrap();
        assert!(!names(&path, &removed) && names(&path, &now), "another file there");
    }
}
