//! The run folder's lock goes with the command however it ends (but by a kill): a Ctrl-C outside the
//! training loop, which exits at once, removes `RUN_DIR/.lock` too, while a live process's lock still keeps
//! a second run out.

use crate::support;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Sends SIGINT to `child`.
fn interrupt(child: &Child) {
    // SAFETY: kill only sends a signal to the child, whose id is valid until it is waited for.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
}

/// Waits until `path` exists, failing if `child` ends first or it takes over a minute.
fn wait_for(path: &Path, child: &mut Child) {
    let start = Instant::now();
    while !path.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before {} was made", path.display());
        assert!(start.elapsed() < Duration::from_secs(60), "no {} after a minute", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_ctrl_c_while_the_data_open_removes_the_lock_that_held_off_a_second_run() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    // A pipe that nobody writes holds the run at reading the object's mesh, before its first step.
    let mesh = root.join("models/obj_000001.ply");
    std::fs::remove_file(&mesh).unwrap();
    assert!(Command::new("mkfifo").arg(&mesh).status().expect("mkfifo").success());
    let run = dir.path().join("run");
    let mut c = support::tiny_run_config(&run);
    c.data.root = root.clone();
    let config = support::write_config(dir.path(), "c.json", &c);
    let mut child = Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["train", "--config"])
        .arg(&config)
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dprost");
    wait_for(&run.join("config.json"), &mut child);
    let lock = run.join(".lock");
    assert!(lock.exists());

    let second = support::dprost(&["train", "--resume", run.to_str().unwrap()]);
    assert_eq!(second.code, Some(6), "the live process's lock is respected: {}", second.stderr);
    assert!(
        second.stderr.contains("another dprost process is training in this run folder"),
        "{}",
        second.stderr
    );

    interrupt(&child);
    let done = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("Ctrl-C: exiting at once"), "{stderr}");
    assert!(!lock.exists(), "the exit at once removed the lock file: {stderr}");

    std::fs::remove_file(&mesh).unwrap();
    std::fs::copy(support::fixture("bop_tiny").join("models/obj_000001.ply"), &mesh).unwrap();
    let again = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(again.code, Some(0), "the same command starts the run: {}", again.stderr);
}

#[test]
fn a_run_that_fails_removes_its_lock_file_and_keeps_its_checkpoint() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let run = dir.path().join("run");
    let mut c = support::tiny_run_config(&run);
    c.data.root = root.clone();
    let config = support::write_config(dir.path(), "c.json", &c);
    let first = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(first.code, Some(0), "{}", first.stderr);
    assert!(!run.join(".lock").exists(), "a run that stops at --max-steps removes its lock file");
    // The pre-flight of the resumed run finds an image gone: the run stays as it was, the lock file goes.
    std::fs::remove_file(root.join("train/000001/rgb/000004.png")).unwrap();
    let failed = support::dprost(&["train", "--resume", run.to_str().unwrap()]);
    assert_eq!(failed.code, Some(3), "{}", failed.stderr);
    assert!(run.join("checkpoints/last.json").exists(), "{}", failed.stderr);
    assert!(!run.join(".lock").exists(), "{}", failed.stderr);
}
