//! Split lists, the image lists public code bases use to divide a split into train and test.

use super::Split;
use crate::error::{Error, Result};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// One entry of a split list: the image it names and the line it is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitListEntry {
    /// The 1-based line number.
    pub line: usize,
    /// Scene id.
    pub scene_id: u32,
    /// The image, as the line names it.
    pub image: ListedImage,
}

/// How a list line names its image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ListedImage {
    /// The 1-based frame number of an `SS/IIIIII` line: the scene's first image is frame 1.
    Frame(u32),
    /// A plain image id.
    Id(u32),
}

impl SplitListEntry {
    /// The image id the entry names in a scene whose image ids start at `first` (0 as BOP numbers LINEMOD's
    /// images, 1 as it numbers YCB-V's, which keep their frame numbers): frame f is image f − 1 + `first`.
    pub fn im_id(&self, first: u32) -> u32 {
        match self.image {
            ListedImage::Frame(f) => f - 1 + first,
            ListedImage::Id(id) => id,
        }
    }
}

/// Reads a split list in either public form and returns its entries in file order.
///
/// - `SS/IIIIII` lines (DeepIM, DProST, PoseCNN): scene `SS` and a **1-based** frame number, the scene's
///   first image being frame 1 ([`SplitListEntry::im_id`]: image `IIIIII − 1` in a scene numbered from 0,
///   as BOP's LINEMOD, image `IIIIII` in one numbered from 1, as BOP's YCB-V). With `plain_scene` given, such a line must name that scene: one of another scene is an
///   error, as the scene given and the line's contradict each other.
/// - Plain lines `IIIIII` (GDR-Net): **0-based** image ids of one scene, which the file does not name;
///   `plain_scene` gives it and must then be `Some`.
///
/// Blank lines are skipped. Errors name the file and line; a file without an entry (empty, or blank lines
/// only) is an error too, since it would select no image.
pub fn read_split_list(path: &Path, plain_scene: Option<u32>) -> Result<Vec<SplitListEntry>> {
    let text = crate::util::fs::read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let bad = |what: &str| {
            Error::malformed(
                path,
                Some(i + 1),
                format!("'{line}': {what} (expected 'SS/IIIIII' or a plain image id)"),
            )
        };
        let number = |s: &str| s.trim().parse::<u32>().map_err(|_| bad("not a non-negative integer"));
        match line.split_once('/') {
            Some((scene, frame)) => {
                let frame = number(frame)?;
                if frame == 0 {
                    return Err(bad("frame numbers in 'SS/IIIIII' lists are 1-based, found 0"));
                }
                let scene_id = number(scene)?;
                if let Some(given) = plain_scene.filter(|&s| s != scene_id) {
                    return Err(Error::malformed(
                        path,
                        Some(i + 1),
                        format!(
                            "'{line}' names scene {scene_id}, but the list is given for scene {given} \
                             (`--list {given}=FILE`, or `\"scene\": {given}` in a config), a form for plain \
                             image ids: give the list without a scene to use the scene each line names"
                        ),
                    ));
                }
                out.push(SplitListEntry { line: i + 1, scene_id, image: ListedImage::Frame(frame) });
            }
            None => {
                let im = number(line)?;
                let scene = plain_scene.ok_or_else(|| {
                    bad("a plain image id, but no scene was given for this list of plain ids")
                })?;
                out.push(SplitListEntry { line: i + 1, scene_id: scene, image: ListedImage::Id(im) });
            }
        }
    }
    if out.is_empty() {
        return Err(Error::malformed(
            path,
            None,
            "the list is empty: it names no image (expected 'SS/IIIIII' lines or plain image ids)",
        ));
    }
    Ok(out)
}

/// An image-list file and the scene of its plain ids (`None` for `SS/IIIIII` lists).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListFile {
    /// The list file.
    pub path: PathBuf,
    /// The scene of a list of plain image ids.
    pub scene: Option<u32>,
}

impl std::str::FromStr for ListFile {
    type Err = Error;

    /// Parses a command-line list: `FILE` for an `SS/IIIIII` list, `SCENE=FILE` for plain ids of one scene.
    fn from_str(arg: &str) -> Result<Self> {
        match arg.split_once('=') {
            Some((scene, file)) if !scene.is_empty() && scene.bytes().all(|b| b.is_ascii_digit()) => {
                let scene = scene.parse().map_err(|_| {
                    Error::argument("--list", format!("'{arg}': scene {scene} is not a scene id"))
                })?;
                Ok(ListFile { path: PathBuf::from(file), scene: Some(scene) })
            }
            _ if arg.is_empty() => {
                Err(Error::argument("--list", "an empty file name; expected [SCENE=]FILE"))
            }
            _ => Ok(ListFile { path: PathBuf::from(arg), scene: None }),
        }
    }
}

/// The `(scene, image)` pairs that `lists` name, checked against the images of `split`. An entry naming an
/// image the split lacks is an error naming the file and line (all of them at once), or, when
/// `allow_missing` is `Some(true)`, skipped with one warning. `key` names the setting in messages; `None`
/// says that it has no `allow_missing_frames` switch to suggest.
pub fn listed_images(
    split: &Split,
    lists: &[ListFile],
    key: &str,
    allow_missing: Option<bool>,
) -> Result<HashSet<(u32, u32)>> {
    let hint = match allow_missing {
        Some(_) => format!(" ({key}.allow_missing_frames = true skips such entries with a warning)"),
        None => String::new(),
    };
    let mut present = HashSet::new();
    let mut first_id = HashMap::new();
    for &id in split.scene_ids() {
        let images = split.scene(id)?.image_ids();
        first_id.insert(id, if images.is_empty() || images.contains(&0) { 0 } else { 1 });
        present.extend(images.into_iter().map(|im| (id, im)));
    }
    let (mut set, mut missing, mut entries) = (HashSet::new(), Vec::new(), 0);
    for list in lists {
        for e in read_split_list(&list.path, list.scene)? {
            entries += 1;
            let im_id = e.im_id(first_id.get(&e.scene_id).copied().unwrap_or(0));
            if !present.contains(&(e.scene_id, im_id)) {
                let frame = match e.image {
                    ListedImage::Frame(f) => format!(" (frame {f})"),
                    ListedImage::Id(_) => String::new(),
                };
                missing.push(Error::data(
                    format!("{}, line {}", list.path.display(), e.line),
                    format!(
                        "names scene {} image {im_id}{frame}, which split '{}' does not have{hint}",
                        e.scene_id,
                        split.name()
                    ),
                ));
            }
            set.insert((e.scene_id, im_id));
        }
    }
    if allow_missing == Some(true) && !missing.is_empty() {
        tracing::warn!(
            "{key}: {} of {entries} image-list entries name frames that split '{}' does not have; skipped \
             ({key}.allow_missing_frames). The first: {}",
            missing.len(),
            split.name(),
            missing[0]
        );
    } else {
        Error::check_all(format!("the image lists of {key}"), missing)?;
    }
    Ok(set)
}
