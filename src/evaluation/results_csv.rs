//! The BOP19 results CSV: `scene_id,im_id,obj_id,score,R,t,time`, R and t space-separated, t in mm.

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::util::fs::write_atomic;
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

/// Reads a BOP19 results CSV (any method's). The header line is optional; blank lines are skipped.
/// Errors name the file, the line and the field; R must be a rotation (orthonormal within 1e-2, det > 0).
pub fn read_results_csv(path: &Path) -> Result<Vec<Estimate>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.starts_with("scene_id")) {
            continue;
        }
        out.push(parse_line(path, i + 1, line)?);
    }
    Ok(out)
}

fn parse_line(path: &Path, lineno: usize, line: &str) -> Result<Estimate> {
    let err = |msg: String| Error::malformed(path, Some(lineno), msg);
    let fields: Vec<&str> = line.split(',').collect();
    if fields.len() != 7 {
        return Err(err(format!("{} comma-separated fields, expected 7 ({HEADER})", fields.len())));
    }
    let int = |k: usize, name: &str| {
        fields[k]
            .trim()
            .parse::<u32>()
            .map_err(|_| err(format!("field {name}: '{}' is not an id", fields[k].trim())))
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
    let ortho = (pose.r.transpose() * pose.r - nalgebra::Matrix3::identity()).abs().max();
    if ortho > 1e-2 || pose.r.determinant() <= 0.0 {
        return Err(err(format!(
            "field R: not a rotation matrix (|RᵀR − I| = {ortho:.3e}, det = {:.4})",
            pose.r.determinant()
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
