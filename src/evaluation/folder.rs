//! An evaluation's folder: what each kind of evaluation leaves there (a single report; a comparison, its files
//! and its methods' folders; a trained model's evaluation, its results CSV, per-stage files and pictures, listed
//! in `unfinished.json` while it writes them) and the removal of an earlier evaluation's files before a new one
//! writes, so that two evaluations' files never mix, even where one was cut off. Files of the user's stay.

use super::comparison::{
    comparison_methods, COMPARISON_DETECTION_PNG, COMPARISON_JSON, COMPARISON_MD, COMPARISON_PNG,
};
use super::report::REPORT_FILES;
use crate::error::{Error, Result};
use crate::util::fs::{
    create_dir_all, read_json, remove_dir_all_if_exists, remove_file_if_exists, tmp_path, write_json_atomic,
};
use serde::{Deserialize, Serialize};
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

/// The per-stage table a trained model's evaluation writes beside its report; it names the results CSV, so
/// it is removed last.
pub const STAGES_JSON: &str = "stages.json";

/// The per-stage recall curves' file of a trained model's evaluation.
pub const STAGES_PNG: &str = "stages.png";

/// The per-stage 6D detection AP curves' file of a trained model's evaluation.
pub const STAGES_DETECTION_PNG: &str = "stages_detection.png";

/// The pictures folder of a trained model's evaluation.
pub const PICTURES_DIR: &str = "pictures";

/// The first line of the pictures folder's `index.md`, which tells a folder of ours from one of the user's.
pub const PICTURES_INDEX_TITLE: &str = "# dprost pictures";

/// The list of the files a trained model's evaluation is writing into its folder: written before the first of
/// them and removed after the last, so that the next evaluation there removes those of one cut off.
pub const UNFINISHED_JSON: &str = "unfinished.json";

/// The content of [`UNFINISHED_JSON`].
#[derive(Debug, Serialize, Deserialize)]
struct Unfinished {
    /// The names, in the folder, of the files and folders the evaluation may write.
    files: Vec<String>,
}

/// Whether `dir` is a pictures folder that an evaluation wrote (its `index.md` says so).
pub fn is_pictures_folder(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("index.md")).is_ok_and(|t| t.starts_with(PICTURES_INDEX_TITLE))
}

/// The names a trained model's evaluation writes into its folder: its results CSV `results_csv`, the report's
/// files, the per-stage files and, when it draws them, the pictures folder.
pub fn trained_evaluation_files(results_csv: &str, pictures: bool) -> Vec<String> {
    let fixed = REPORT_FILES.iter().chain(&[STAGES_JSON, STAGES_PNG, STAGES_DETECTION_PNG]);
    let files = std::iter::once(results_csv).chain(fixed.copied()).chain(pictures.then_some(PICTURES_DIR));
    files.map(str::to_string).collect()
}

/// Starts an evaluation that writes `files` into `out_dir` (made if missing): removes an earlier evaluation's
/// files there, then lists `files` in [`UNFINISHED_JSON`] before any of them is written.
pub fn begin_evaluation(out_dir: &Path, files: &[String]) -> Result<()> {
    create_dir_all(out_dir)?;
    remove_earlier_evaluation(out_dir)?;
    write_json_atomic(&out_dir.join(UNFINISHED_JSON), &Unfinished { files: files.to_vec() })
}

/// Ends an evaluation in `out_dir` once its last file is written: removes [`UNFINISHED_JSON`], its own or
/// that of an earlier one cut off, whose files are gone by then.
pub fn finish_evaluation(out_dir: &Path) -> Result<()> {
    remove_file_if_exists(&out_dir.join(UNFINISHED_JSON))
}

/// Removes what an earlier evaluation of any kind wrote into `out_dir`: the files an unfinished one lists in
/// [`UNFINISHED_JSON`], a single report's files, a comparison's files and its methods' reports (a method's
/// folder too, once nothing else is left in it), a trained model's results CSV (the one its `stages.json`
/// names), per-stage files and pictures folder. The files that name others (`stages.json`,
/// `comparison.json`) go last, so a removal cut off can be redone; the list of an unfinished evaluation stays
/// until an evaluation finishes ([`finish_evaluation`]), as the one that calls this may have written it.
pub fn remove_earlier_evaluation(out_dir: &Path) -> Result<()> {
    for name in unfinished_files(out_dir) {
        remove_listed(out_dir, &name)?;
    }
    for dir in comparison_methods(out_dir) {
        remove_files(&dir, &REPORT_FILES)?;
        if std::fs::read_dir(&dir).is_ok_and(|mut entries| entries.next().is_none()) {
            std::fs::remove_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        }
    }
    remove_files(out_dir, &REPORT_FILES)?;
    remove_files(out_dir, &[COMPARISON_MD, COMPARISON_PNG, COMPARISON_DETECTION_PNG])?;
    remove_files(out_dir, &[STAGES_PNG, STAGES_DETECTION_PNG])?;
    if let Some(csv) = trained_results_csv(out_dir) {
        remove_file_if_exists(&csv)?;
    }
    let pictures = out_dir.join(PICTURES_DIR);
    if is_pictures_folder(&pictures) {
        remove_dir_all_if_exists(&pictures)?;
    }
    remove_files(out_dir, &[STAGES_JSON, COMPARISON_JSON])
}

/// Checks, before any work, that `out_dir` (`--out`) is a folder or can be made one (neither it nor a folder
/// above it is a file: a bad flag) and that this process can write into it (else an [`Error::Io`] naming
/// `--out`, as a write would fail after all the work). A folder that this check makes to be sure is removed
/// again, so a refused or failed evaluation leaves none behind.
pub fn check_out_dir(out_dir: &Path) -> Result<()> {
    let mut missing = Vec::new();
    for at in out_dir.ancestors().filter(|a| !a.as_os_str().is_empty()) {
        match std::fs::metadata(at) {
            Ok(meta) if meta.is_dir() => break,
            Ok(_) => {
                let what = if at == out_dir {
                    "is a file".to_string()
                } else {
                    format!("lies in the file {}", at.display())
                };
                return Err(Error::config(
                    "--out",
                    format!(
                        "{} {what}, not a folder: give a folder (made if missing) for the evaluation's files",
                        out_dir.display()
                    ),
                ));
            }
            Err(e) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::NotADirectory) => missing.push(at),
            Err(e) => return Err(out_error(at, "cannot be read", e)),
        }
    }
    if missing.is_empty() {
        return check_writable(out_dir);
    }
    let made = std::fs::create_dir_all(out_dir).map_err(|e| out_error(out_dir, "cannot be made", e));
    for dir in &missing {
        if dir.is_dir() {
            std::fs::remove_dir(dir).map_err(|e| Error::io(*dir, e))?;
        }
    }
    made
}

/// Writes and removes a probe file in the folder `dir` (`--out`), the one sure test that files can be
/// written there (permissions, ACLs, a read-only file system); a probe left by a process killed in between
/// is overwritten by the next.
fn check_writable(dir: &Path) -> Result<()> {
    let probe = dir.join(WRITE_PROBE);
    std::fs::write(&probe, b"").map_err(|e| out_error(dir, "cannot be written", e))?;
    remove_file_if_exists(&probe)
}

/// The probe file of [`check_writable`].
const WRITE_PROBE: &str = ".dprost-write-probe.tmp";

/// The I/O error `e` of the folder `at` of `--out`, saying what cannot be done (exit code 3).
fn out_error(at: &Path, what: &str, e: std::io::Error) -> Error {
    let msg = format!("{what} ({e}): --out needs a folder that this process can write into");
    Error::io(at, std::io::Error::new(e.kind(), msg))
}

/// Checks that `name`, the value of `flag`, can name a file or folder inside an evaluation's folder (`what`
/// says which): not empty, not `.` or `..`, without a path separator.
pub fn check_plain_name(flag: &str, what: &str, name: &str) -> Result<()> {
    match not_plain(name) {
        None => Ok(()),
        Some(why) => Err(Error::config(
            flag,
            format!("'{name}' cannot name {what}: {why}; expected a plain file name"),
        )),
    }
}

/// Why `name` cannot name an entry of a folder (see [`check_plain_name`]); `None` where it can.
fn not_plain(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        Some("it is empty")
    } else if name == "." || name == ".." {
        Some("it names a folder")
    } else if name.contains(['/', '\\']) {
        Some("it holds a path separator")
    } else {
        None
    }
}

/// Refuses an evaluation into `out_dir` that would remove one of its own `inputs` with the earlier
/// evaluation there: the results CSV of a trained model's evaluation (finished, or cut off and listed in
/// [`UNFINISHED_JSON`]), scored again into its own folder.
pub fn check_inputs_kept(out_dir: &Path, inputs: &[PathBuf]) -> Result<()> {
    let listed = unfinished_files(out_dir).into_iter().map(|name| out_dir.join(name));
    let earlier: Vec<PathBuf> = trained_results_csv(out_dir)
        .into_iter()
        .chain(listed)
        .filter_map(|p| p.canonicalize().ok())
        .collect();
    match inputs.iter().find(|p| p.canonicalize().is_ok_and(|p| earlier.contains(&p))) {
        None => Ok(()),
        Some(input) => Err(Error::config(
            "--out",
            format!(
                "{} holds a trained model's evaluation whose results file {} is an input here: writing \
                 there would remove that file with the evaluation; write into another folder",
                out_dir.display(),
                input.display()
            ),
        )),
    }
}

/// The names that the [`UNFINISHED_JSON`] of `out_dir` lists, those that can name an entry of the folder
/// other than the list itself (none without one).
fn unfinished_files(out_dir: &Path) -> Vec<String> {
    let listed = read_json::<Unfinished>(&out_dir.join(UNFINISHED_JSON)).map_or(Vec::new(), |u| u.files);
    let plain = |name: &String| not_plain(name).is_none() && name != UNFINISHED_JSON;
    listed.into_iter().filter(plain).collect()
}

/// Removes the entry `name` that an unfinished evaluation listed in `out_dir`: a file, with the temporary
/// sibling its atomic write makes; for the pictures folder, the fresh one it was being drawn into (the
/// pictures folder itself goes where it is one of ours, as every earlier evaluation's). A folder of another
/// name stays.
fn remove_listed(out_dir: &Path, name: &str) -> Result<()> {
    let path = out_dir.join(name);
    if name == PICTURES_DIR {
        return remove_dir_all_if_exists(&tmp_path(&path));
    }
    for file in [tmp_path(&path), path] {
        if !file.is_dir() {
            remove_file_if_exists(&file)?;
        }
    }
    Ok(())
}

/// The results CSV of the trained model's evaluation in `out_dir`, as its `stages.json` names it (the file
/// name, in `out_dir`); `None` without one.
fn trained_results_csv(out_dir: &Path) -> Option<PathBuf> {
    #[derive(Deserialize)]
    struct Stages {
        csv: PathBuf,
    }
    let stages: Stages = read_json(&out_dir.join(STAGES_JSON)).ok()?;
    let name = stages.csv.file_name()?;
    Path::new(name).extension().is_some_and(|e| e == "csv").then(|| out_dir.join(name))
}

/// Removes the files `names` of `dir` that exist.
fn remove_files(dir: &Path, names: &[&str]) -> Result<()> {
    names.iter().try_for_each(|name| remove_file_if_exists(&dir.join(name)))
}
