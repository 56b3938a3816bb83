//! Split lists, the image lists public code bases use to divide a split into train and test.

use crate::error::{Error, Result};
use std::path::Path;

/// One entry of a split list: the image it names and the line it is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitListEntry {
    /// The 1-based line number.
    pub line: usize,
    /// Scene id.
    pub scene_id: u32,
    /// 0-based image id.
    pub im_id: u32,
}

/// Reads a split list in either public form and returns its entries in file order.
///
/// - `SS/IIIIII` lines (DeepIM, DProST): scene `SS` and a **1-based** frame number, so the image id is
///   `IIIIII − 1`.
/// - Plain lines `IIIIII` (GDR-Net): **0-based** image ids of one scene, which the file does not name;
///   `plain_scene` gives it and must then be `Some`.
///
/// Blank lines are skipped. Errors name the file and line.
pub fn read_split_list(path: &Path, plain_scene: Option<u32>) -> Result<Vec<SplitListEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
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
                out.push(SplitListEntry { line: i + 1, scene_id: number(scene)?, im_id: frame - 1 });
            }
            None => {
                let im = number(line)?;
                let scene = plain_scene.ok_or_else(|| {
                    bad("a plain image id, but no scene was given for this list of plain ids")
                })?;
                out.push(SplitListEntry { line: i + 1, scene_id: scene, im_id: im });
            }
        }
    }
    Ok(out)
}
