//! The BOP19 results CSV: `scene_id,im_id,obj_id,score,R,t,time`, R and t space-separated, t in mm.

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::util::fs::{read_text, write_atomic};
use std::fmt::Write as _;
use std::path::Path;

/// One pose estimate of a results file.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Confidence; higher is better.
    pub score: f64,
    /// Model-to-camera pose, mm.
    pub pose: Pose,
    /// Seconds spent on the image (the same for all its estimates), or −1 when unknown.
    pub time: f64,
}

const HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";
const COLUMNS: [&str; 7] = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"];

/// Reads a BOP19 results CSV (any method's). The header line is optional; when present, columns are found
/// by name, in any order (extra columns are ignored). A UTF-8 byte-order mark and blank lines are skipped;
/// a field in double quotes (as `csv.QUOTE_ALL` and `QUOTE_NONNUMERIC` write them) is read without them.
/// Errors name the file, the line and the field; R must be a rotation (orthonormal within 1e-2, det > 0).
pub fn read_results_csv(path: &Path) -> Result<Vec<Estimate>> {
    Ok(read_results_csv_lines(path)?.into_iter().map(|(_, e)| e).collect())
}

/// [`read_results_csv`], each estimate with its line in the file (1-based, the header and blank lines
/// counted, as an editor shows it).
pub fn read_results_csv_lines(path: &Path) -> Result<Vec<(usize, Estimate)>> {
    let text = read_text(path)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut columns: [usize; 7] = [0, 1, 2, 3, 4, 5, 6];
    let mut width = COLUMNS.len();
    let mut out = Vec::new();
    let mut first = true;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if std::mem::take(&mut first) && is_header(line) {
            (columns, width) = header_columns(path, i + 1, line)?;
            continue;
        }
        out.push((i + 1, parse_line(path, i + 1, line, &columns, width)?));
    }
    Ok(out)
}

/// The position of each of [`COLUMNS`] in the header line `line`, and the number of its columns.
fn header_columns(path: &Path, lineno: usize, line: &str) -> Result<([usize; 7], usize)> {
    let names: Vec<&str> = line.split(',').map(unquoted).collect();
    let mut columns = [0; 7];
    for (slot, want) in columns.iter_mut().zip(COLUMNS) {
        let mut found = names.iter().enumerate().filter(|(_, n)| **n == want).map(|(k, _)| k);
        *slot = match (found.next(), found.next()) {
            (Some(k), None) => k,
            (None, _) => {
                return Err(Error::malformed(
                    path,
                    Some(lineno),
                    format!(
                        "the header has no column `{want}` (expected the columns {HEADER}, in any order)"
                    ),
                ))
            }
            (Some(_), Some(_)) => {
                return Err(Error::malformed(
                    path,
                    Some(lineno),
                    format!("the header has the column `{want}` twice"),
                ))
            }
        };
    }
    Ok((columns, names.len()))
}

fn parse_line(
    path: &Path,
    lineno: usize,
    line: &str,
    columns: &[usize; 7],
    width: usize,
) -> Result<Estimate> {
    let err = |msg: String| Error::malformed(path, Some(lineno), msg);
    let all: Vec<&str> = line.split(',').collect();
    if all.len() != width {
        let expected = if width == COLUMNS.len() {
            format!("{width} ({HEADER})")
        } else {
            format!("{width}, as the header")
        };
        return Err(err(format!("{} comma-separated fields, expected {expected}", all.len())));
    }
    let fields: Vec<&str> = columns.iter().map(|&k| unquoted(all[k])).collect();
    let int = |k: usize, name: &str| {
        fields[k].parse::<u32>().map_err(|_| err(format!("field {name}: '{}' is not an id", fields[k])))
    };
    let numbers = |k: usize, name: &str, n: usize| -> Result<Vec<f64>> {
        let v: Vec<f64> = fields[k]
            .split_whitespace()
            .map(|s| s.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                err(format!("field {name}: '{}' holds a value that is not a finite number", fields[k]))
            })?;
        if v.len() != n {
            return Err(err(format!("field {name}: {} numbers, expected {n}", v.len())));
        }
        Ok(v)
    };
    let score = numbers(3, "score", 1)?[0];
    let r = numbers(4, "R", 9)?;
    let t = numbers(5, "t", 3)?;
    let time = numbers(6, "time", 1)?[0];
    let pose = Pose::from_bop(&r.try_into().unwrap_or([0.0; 9]), &t.try_into().unwrap_or([0.0; 3]));
    if let Some(defect) = pose.rotation_defect() {
        return Err(err(format!(
            "field R: {defect}: R must be orthonormal within 1e-2 (the largest entry of |RᵀR − I|) with det > 0; \
             re-orthonormalise it (e.g. R = U·Vᵀ of its SVD U·S·Vᵀ) or write it with more digits"
        )));
    }
    Ok(Estimate {
        scene_id: int(0, "scene_id")?,
        im_id: int(1, "im_id")?,
        obj_id: int(2, "obj_id")?,
        score,
        pose,
        time,
    })
}
/// Whether `line` is a header: its first field starts with a letter, quoted or not (a data line's with an id).
fn is_header(line: &str) -> bool {
    line.split(',').next().is_some_and(|f| unquoted(f).starts_with(|c: char| c.is_ascii_alphabetic()))
}

/// `field` trimmed and without one pair of enclosing double quotes (and the spaces inside them).
fn unquoted(field: &str) -> &str {
    let f = field.trim();
    f.strip_prefix('"').and_then(|f| f.strip_suffix('"')).map_or(f, str::trim)
}

/// Writes `estimates` as a BOP19 results CSV with a header, atomically; numbers round-trip exactly.
pub fn write_results_csv(path: &Path, estimates: &[Estimate]) -> Result<()> {
    let mut s = String::with_capacity(64 + 200 * estimates.len());
    s.push_str(HEADER);
    s.push('\n');
    for e in estimates {
        let r = e.pose.r_row_major().map(|x| x.to_string()).join(" ");
        let t = [e.pose.t.x, e.pose.t.y, e.pose.t.z].map(|x| x.to_string()).join(" ");
        let _ = writeln!(s, "{},{},{},{},{r},{t},{}", e.scene_id, e.im_id, e.obj_id, e.score, e.time);
    }
    write_atomic(path, s.as_bytes())
}
