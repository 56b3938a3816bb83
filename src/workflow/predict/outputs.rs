//! `dprost predict`'s output folder: the files a run will write, checked before any image (none writes over
//! an input or a file that predict did not write, none is blocked by a folder), and the removal of an earlier
//! run's files.

use super::inputs::{in_canonical_folder, BoxInput, ImageRef, ImageSource};
use super::{PredictConfig, PredictSummary, RESULTS_CSV, SUMMARY_JSON};
use crate::error::{Error, Result};
use crate::evaluation::{REPORT_FILES, UNFINISHED_JSON};
use crate::run::run_dir::CONFIG_JSON;
use crate::util::fs::{is_missing_or_empty, probe_writable, read_json, remove_file_if_exists, tmp_path};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The folder of the output folder that holds the pictures.
pub const PICTURES: &str = "pictures";

/// Refuses an output folder that holds another command's outputs (a training run, an evaluation, finished
/// or cut off, a `summary.json` that is not predict's), which predict's own would overwrite or mix with.
pub(super) fn check_output_folder(out: &Path) -> Result<()> {
    let refuse = |what: &str| {
        Err(Error::argument(
            format!("--out {}", out.display()),
            format!(
                "holds {what}, which predict's outputs would overwrite or mix with: choose another folder"
            ),
        ))
    };
    let others = [
        (CONFIG_JSON, "a training run"),
        (REPORT_FILES[0], "an evaluation"),
        (UNFINISHED_JSON, "an evaluation that was cut off"),
    ];
    for (file, what) in others {
        if out.join(file).exists() {
            return refuse(&format!("{what} ({file})"));
        }
    }
    let summary = out.join(SUMMARY_JSON);
    if summary.is_file() && read_json::<PredictSummary>(&summary).is_err() {
        return refuse(&format!("a {SUMMARY_JSON} that predict did not write"));
    }
    Ok(())
}

/// The per-image files the run may write into its output folder, relative to it: `NAME.json` and, with
/// pictures, `pictures/NAME.png`.
pub(super) fn planned_files(images: &[ImageRef], pictures: bool) -> Vec<String> {
    images
        .iter()
        .flat_map(|i| {
            let picture = pictures.then(|| format!("{PICTURES}/{}.png", i.name));
            std::iter::once(format!("{}.json", i.name)).chain(picture)
        })
        .collect()
}

/// The run's input files (the images, the camera, detections and list files), each canonicalised and with
/// only its folder canonicalised (a symbolic link itself), for [`is_input`].
pub(super) fn input_files(cfg: &PredictConfig, images: &[ImageRef]) -> HashSet<PathBuf> {
    let mut files: Vec<&Path> = images.iter().map(|i| i.path.as_path()).collect();
    files.push(&cfg.camera);
    if let BoxInput::Detections(path) = &cfg.boxes {
        files.push(path);
    }
    if let ImageSource::List(path) = &cfg.images {
        files.push(path);
    }
    files.iter().flat_map(|f| [std::fs::canonicalize(f).ok(), in_canonical_folder(f)]).flatten().collect()
}

/// Whether writing or removing `path` would write over or remove one of the run's `inputs` ([`input_files`]).
fn is_input(path: &Path, inputs: &HashSet<PathBuf>) -> bool {
    in_canonical_folder(path).is_some_and(|p| inputs.contains(&p))
}

/// Checks, before any image, every file the run writes into `out` (the per-image files `planned`, the summary
/// and the results CSV), so that no write destroys a file or fails after the work: none may be one of the
/// run's `inputs` ([`input_files`]), nor an existing file that no earlier predict there wrote (its summary
/// does not list it), each a bad `--out` (exit code 2); none may be a folder, and `pictures/`, where it exists,
/// must be a folder this process can write into, else an [`Error::Io`] naming it (exit code 3).
pub(super) fn check_planned_outputs(out: &Path, planned: &[String], inputs: &HashSet<PathBuf>) -> Result<()> {
    let summary = out.join(SUMMARY_JSON);
    let earlier = summary.is_file().then(|| read_json::<PredictSummary>(&summary).ok()).flatten();
    let ours = |name: &str| {
        earlier.as_ref().is_some_and(|e| name == RESULTS_CSV || e.written.iter().any(|w| w == name))
    };
    let refuse = |path: &Path, why: &str| {
        Err(Error::argument(
            format!("--out {}", out.display()),
            format!("{} {why}: move it, or choose another --out", path.display()),
        ))
    };
    let in_the_way = |path: &Path, kind, msg: &str| Err(Error::io(path, std::io::Error::new(kind, msg)));
    for name in planned.iter().map(String::as_str).chain([SUMMARY_JSON, RESULTS_CSV]) {
        let path = out.join(name);
        if is_input(&path, inputs) {
            return refuse(&path, "is one of this run's inputs, which predict would write over");
        }
        let tmp = tmp_path(&path);
        if tmp.is_dir() {
            let msg =
                "is a folder where predict writes a file's temporary copy before renaming it into place: \
                       move it, or choose another --out";
            return in_the_way(&tmp, std::io::ErrorKind::IsADirectory, msg);
        }
        if std::fs::symlink_metadata(&path).is_err() {
            continue;
        }
        if path.is_dir() {
            let msg =
                "is a folder where predict writes a file of that name: move it, or choose another --out";
            return in_the_way(&path, std::io::ErrorKind::IsADirectory, msg);
        }
        if name != SUMMARY_JSON && !ours(name) {
            return refuse(
                &path,
                &format!(
                    "exists, and no earlier predict into the folder wrote it (no {SUMMARY_JSON} there lists it), \
                     so predict would write over a file of yours"
                ),
            );
        }
    }
    let pictures = out.join(PICTURES);
    let drawn = planned.iter().any(|p| p.starts_with(&format!("{PICTURES}/")));
    if drawn && std::fs::symlink_metadata(&pictures).is_ok() {
        if !pictures.is_dir() {
            let msg = "is not a folder, where predict writes its pictures: move it, or choose another --out";
            return in_the_way(&pictures, std::io::ErrorKind::NotADirectory, msg);
        }
        probe_writable(&pictures).map_err(|e| {
            let msg = format!("cannot be written ({e}): predict writes its pictures into this folder");
            Error::io(&pictures, std::io::Error::new(e.kind(), msg))
        })?;
    }
    Ok(())
}

/// Removes the per-image files and the results CSV that an earlier run of `predict` wrote into `out` (its
/// `summary.json` lists them, also when that run was interrupted), and the temporary files of those and of the
/// summary and CSV that a run cut off mid-write left, so that the outputs of two runs never mix; none of the
/// run's `inputs` ([`input_files`]) is removed; a `pictures/` folder left empty is removed too.
pub(super) fn remove_earlier_outputs(out: &Path, inputs: &HashSet<PathBuf>) -> Result<()> {
    let remove = |path: &Path| if is_input(path, inputs) { Ok(()) } else { remove_file_if_exists(path) };
    for name in [SUMMARY_JSON, RESULTS_CSV] {
        remove(&tmp_path(&out.join(name)))?;
    }
    let summary = out.join(SUMMARY_JSON);
    let Ok(earlier) = read_json::<PredictSummary>(&summary) else {
        return Ok(());
    };
    remove(&out.join(RESULTS_CSV))?;
    // Only names of the two forms predict writes: `NAME.json` and `pictures/NAME.png`.
    let plain = |name: &str| !name.is_empty() && !name.contains(['/', '\\']) && name != ".." && name != ".";
    let ours = |name: &str| match name.strip_prefix(&format!("{PICTURES}/")) {
        Some(png) => plain(png) && png.ends_with(".png"),
        None => plain(name) && name.ends_with(".json") && name != SUMMARY_JSON,
    };
    let files: Vec<PathBuf> = earlier.written.iter().filter(|name| ours(name)).map(|n| out.join(n)).collect();
    for path in &files {
        remove(path)?;
        remove(&tmp_path(path))?;
    }
    // A folder of pictures the removal emptied goes too (a run with pictures makes it again).
    let pictures = out.join(PICTURES);
    let a_folder = std::fs::symlink_metadata(&pictures).is_ok_and(|m| m.is_dir());
    if a_folder && files.iter().any(|f| f.starts_with(&pictures)) && is_missing_or_empty(&pictures)? {
        std::fs::remove_dir(&pictures).map_err(|e| Error::io(&pictures, e))?;
    }
    if !files.is_empty() {
        tracing::info!(
            "removed the {} per-image files of the earlier predict run in {}",
            files.len(),
            out.display()
        );
    }
    Ok(())
}
