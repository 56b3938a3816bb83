//! An evaluation's folder: what each kind of evaluation leaves there (a single report; a comparison, its files
//! and its methods' folders; a trained model's evaluation, its results CSV, per-stage files and pictures,
//! written into a staging folder inside it and moved in once complete, listed in `unfinished.json` while they
//! are moved), the checks of the folder and of what it holds before any work, and the removal of an earlier
//! evaluation's files before a new one's take their place, so that two evaluations' files never mix, even
//! where one was cut off. Files of the user's stay.

use super::comparison::{
    comparison_methods, COMPARISON_DETECTION_PNG, COMPARISON_FILES, COMPARISON_JSON, COMPARISON_MD,
    COMPARISON_PNG,
};
use super::report::REPORT_FILES;
use crate::error::{Error, Result};
use crate::util::fs::{
    create_dir_all, probe_writable, read_json, remove_dir_all_if_exists, remove_file_if_exists, tmp_path,
    write_json_atomic,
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

/// The scores of a trained model's evaluation by the validation code (`dprost eval --as-validation`).
pub const VALIDATION_JSON: &str = "validation.json";

/// The pictures folder of a trained model's evaluation.
pub const PICTURES_DIR: &str = "pictures";

/// The pictures folder's index page, which links every picture.
pub const PICTURES_INDEX: &str = "index.md";

/// The first line of the pictures folder's [`PICTURES_INDEX`], which tells a folder of ours from one of the user's.
pub const PICTURES_INDEX_TITLE: &str = "# dprost pictures";

/// The list of the files a trained model's evaluation is moving from its staging folder into its folder:
/// written once they are all complete there, before the earlier evaluation's files are removed, and removed
/// after the last is moved, so that the next evaluation there removes those of a move cut off.
pub const UNFINISHED_JSON: &str = "unfinished.json";

/// The folder inside an evaluation's folder that a trained model's evaluation writes its files into before
/// they replace an earlier evaluation's, so that one cut off leaves the earlier one whole; the next
/// evaluation there removes one left behind.
pub const STAGING_DIR: &str = ".dprost-staging";

/// The content of [`UNFINISHED_JSON`].
#[derive(Debug, Serialize, Deserialize)]
struct Unfinished {
    /// The names, in the folder, of the files and folders the evaluation may write.
    files: Vec<String>,
}

/// Whether `dir` is a pictures folder that an evaluation wrote (its [`PICTURES_INDEX`] says so).
pub fn is_pictures_folder(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join(PICTURES_INDEX)).is_ok_and(|t| t.starts_with(PICTURES_INDEX_TITLE))
}

/// The per-stage files of a trained model's evaluation.
const STAGE_FILES: [&str; 3] = [STAGES_JSON, STAGES_PNG, STAGES_DETECTION_PNG];

/// The names in an evaluation's folder, besides a report's, a comparison's and the per-stage files, that an
/// evaluation writes there: the scores by the validation code, the pictures, the list of a move under way and
/// the staging folder.
const OTHER_NAMES: [&str; 4] = [VALIDATION_JSON, PICTURES_DIR, UNFINISHED_JSON, STAGING_DIR];

/// Every fixed name that an evaluation of any kind writes into its folder (a trained model's results CSV, named
/// by its dataset, aside): a comparison's method cannot name its folder so.
pub(super) fn evaluation_names() -> impl Iterator<Item = &'static str> {
    REPORT_FILES.into_iter().chain(COMPARISON_FILES).chain(STAGE_FILES).chain(OTHER_NAMES)
}

/// The names a trained model's evaluation writes into its folder: its results CSV `results_csv`, the report's
/// files, the per-stage files and, when it draws them, the pictures folder.
pub fn trained_evaluation_files(results_csv: &str, pictures: bool) -> Vec<String> {
    let fixed = REPORT_FILES.iter().chain(&STAGE_FILES);
    let files = std::iter::once(results_csv).chain(fixed.copied()).chain(pictures.then_some(PICTURES_DIR));
    files.map(str::to_string).collect()
}

/// Starts a trained model's evaluation into `out_dir` (made if missing): makes its [`STAGING_DIR`] afresh
/// (one left by an evaluation cut off removed first) and returns it, for the evaluation to write its files
/// into. An earlier evaluation's files in `out_dir` stay until [`publish_evaluation`].
pub fn begin_evaluation(out_dir: &Path) -> Result<PathBuf> {
    create_dir_all(out_dir)?;
    let staging = out_dir.join(STAGING_DIR);
    remove_dir_all_if_exists(&staging)?;
    create_dir_all(&staging)?;
    Ok(staging)
}

/// Ends a trained model's evaluation whose `files` are all written in the staging folder of `out_dir`
/// ([`begin_evaluation`]): removes an earlier evaluation's files (those an earlier list names too), lists
/// `files` in [`UNFINISHED_JSON`], moves them into `out_dir` (renames in one file system), then removes the
/// staging folder and the list.
pub fn publish_evaluation(out_dir: &Path, files: &[String]) -> Result<()> {
    let staging = out_dir.join(STAGING_DIR);
    remove_earlier_files(out_dir)?;
    write_json_atomic(&out_dir.join(UNFINISHED_JSON), &Unfinished { files: files.to_vec() })?;
    for name in files {
        let (from, to) = (staging.join(name), out_dir.join(name));
        if from.exists() {
            std::fs::rename(&from, &to).map_err(|e| Error::io(&to, e))?;
        }
    }
    remove_dir_all_if_exists(&staging)?;
    finish_evaluation(out_dir)
}

/// Ends an evaluation in `out_dir` once its last file is in place: removes [`UNFINISHED_JSON`], its own or
/// that of an earlier one cut off, whose files are gone by then.
pub fn finish_evaluation(out_dir: &Path) -> Result<()> {
    remove_file_if_exists(&out_dir.join(UNFINISHED_JSON))
}

/// Removes what an earlier evaluation of any kind left in `out_dir`: the staging folder of one cut off, the
/// files an unfinished move lists in [`UNFINISHED_JSON`], a single report's files, a comparison's files and
/// its methods' reports, a trained model's results CSV, per-stage files, pictures folder and
/// `validation.json` (see `remove_earlier_files`).
pub fn remove_earlier_evaluation(out_dir: &Path) -> Result<()> {
    remove_dir_all_if_exists(&out_dir.join(STAGING_DIR))?;
    remove_earlier_files(out_dir)
}

/// Removes the files an earlier evaluation of any kind wrote into `out_dir`: those an unfinished move lists
/// in [`UNFINISHED_JSON`], a single report's files, a comparison's files and its methods' reports (a
/// method's folder too, once nothing else is left in it), a trained model's results CSV (the one its
/// `stages.json` names), per-stage files and pictures folder, and the scores of one by the validation code. The files that name others (`stages.json`,
/// `comparison.json`) go last, so a removal cut off can be redone; the list of an unfinished evaluation stays
/// until an evaluation finishes ([`finish_evaluation`]), as the one that calls this may have written it.
fn remove_earlier_files(out_dir: &Path) -> Result<()> {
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
    remove_files(out_dir, &[STAGES_PNG, STAGES_DETECTION_PNG, VALIDATION_JSON])?;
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

/// Checks with a probe file ([`probe_writable`]) that this process can write into the folder `dir`
/// (`--out`).
fn check_writable(dir: &Path) -> Result<()> {
    probe_writable(dir).map_err(|e| out_error(dir, "cannot be written", e))
}

/// Checks, before any work, the entries of `out_dir` (which [`check_out_dir`] accepted) that an evaluation
/// writes or removes: no name of `files`, the files it writes, is a folder; and each folder it writes into or
/// removes that exists there (`folders`, each with what goes there; [`STAGING_DIR`], an earlier
/// comparison's method folders and a pictures folder of ours) is a folder that this process can write into,
/// each folder inside it too where it is removed whole (the staging folder, pictures of ours: the removal of
/// their files needs that). Else an [`Error::Io`] naming the entry and what was expected (exit code 3), as a
/// write or removal would fail after all the work.
pub fn check_out_entries(out_dir: &Path, files: &[&str], folders: &[(String, String)]) -> Result<()> {
    for name in files {
        let path = out_dir.join(name);
        if path.is_dir() {
            let msg =
                "is a folder where the evaluation writes a file of that name: move it, or choose another \
                       --out";
            return Err(Error::io(&path, std::io::Error::new(ErrorKind::IsADirectory, msg)));
        }
    }
    let mut checked: Vec<(PathBuf, String)> =
        folders.iter().map(|(name, what)| (out_dir.join(name), what.clone())).collect();
    checked.push((out_dir.join(STAGING_DIR), "a staging folder of dprost's, which it removes".into()));
    let earlier = comparison_methods(out_dir).into_iter().filter(|d| std::fs::symlink_metadata(d).is_ok());
    checked.extend(earlier.map(|d| (d, "an earlier comparison's method report, which it removes".into())));
    let pictures = out_dir.join(PICTURES_DIR);
    if is_pictures_folder(&pictures) && !checked.iter().any(|(dir, _)| *dir == pictures) {
        checked.push((pictures.clone(), "earlier pictures of dprost's, which it removes".into()));
    }
    let staging = out_dir.join(STAGING_DIR);
    checked.iter().try_for_each(|(dir, what)| {
        let whole = *dir == staging || (*dir == pictures && is_pictures_folder(dir));
        check_out_folder(dir, what, whole)
    })
}

/// Checks that `dir`, where an evaluation's `what` goes, is absent or a folder that this process can write
/// into, as is each folder inside it when `whole`.
fn check_out_folder(dir: &Path, what: &str, whole: bool) -> Result<()> {
    let meta = match std::fs::symlink_metadata(dir) {
        Err(e) if e.kind() == ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(entry_error(dir, what, "cannot be read", e)),
        Ok(meta) => meta,
    };
    if !dir.is_dir() {
        let kind = if meta.is_file() { "a file" } else { "not a folder" };
        let msg = format!(
            "is {kind}, where the evaluation expects a folder ({what}): move it, or choose another --out"
        );
        return Err(Error::io(dir, std::io::Error::new(ErrorKind::NotADirectory, msg)));
    }
    probe_writable(dir).map_err(|e| entry_error(dir, what, "cannot be written", e))?;
    if !whole {
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(|e| entry_error(dir, what, "cannot be read", e))?;
    for entry in entries {
        let path = entry.map_err(|e| entry_error(dir, what, "cannot be read", e))?.path();
        if std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir()) {
            check_out_folder(&path, what, true)?;
        }
    }
    Ok(())
}

/// The I/O error `e` of the folder `at` inside `--out`, where an evaluation's `what` goes, saying what cannot
/// be done (exit code 3).
fn entry_error(at: &Path, what: &str, how: &str, e: std::io::Error) -> Error {
    let msg = format!(
        "{how} ({e}): the evaluation needs this folder ({what}) to be one that this process can write into"
    );
    Error::io(at, std::io::Error::new(e.kind(), msg))
}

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
/// evaluation there: the results CSV of a trained model's evaluation (finished, cut off while moving its files
/// in and listed in [`UNFINISHED_JSON`], or left in its [`STAGING_DIR`]), scored again into its own folder.
pub fn check_inputs_kept(out_dir: &Path, inputs: &[PathBuf]) -> Result<()> {
    let listed = unfinished_files(out_dir).into_iter().map(|name| out_dir.join(name));
    let earlier: Vec<PathBuf> = trained_results_csv(out_dir)
        .into_iter()
        .chain(listed)
        .filter_map(|p| p.canonicalize().ok())
        .collect();
    let staging = out_dir.join(STAGING_DIR).canonicalize().ok();
    let removed = |p: &PathBuf| earlier.contains(p) || staging.as_ref().is_some_and(|s| p.starts_with(s));
    match inputs.iter().find(|p| p.canonicalize().is_ok_and(|p| removed(&p))) {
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
