//! Reference-view selection: among well-visible training instances, the largest visible mask first, then
//! farthest-point sampling on the geodesic rotation distance. Deterministic for any input order.

use crate::error::{Error, Result};
use nalgebra::Matrix3;

/// The visibility a candidate needs (strictly above): paper §3.3.
pub const MIN_VISIB_FRACT: f64 = 0.95;

/// One training instance that may serve as a reference view.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Ground-truth id (position in the image's scene_gt list).
    pub gt_id: u32,
    /// Model-to-camera rotation.
    pub rotation: Matrix3<f64>,
    /// Visible mask pixels (`px_count_visib`).
    pub px_count_visib: u64,
    /// Visible fraction (`visib_fract`).
    pub visib_fract: f64,
}

/// What sets N_ref, for the advice of the error when too few views are eligible.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NRefSetting {
    /// A setting the user can lower, named as given here (e.g. `--n-ref`): the error says to ask for at most
    /// the eligible count with it.
    Adjustable(String),
    /// A number fixed elsewhere: the error adds this text, which says what fixes it and how to go on
    /// instead (e.g. that a checkpoint was trained with that N_ref, and to give images with more views).
    Fixed(String),
}

impl Default for NRefSetting {
    /// `dprost carve`'s flag, `--n-ref`.
    fn default() -> Self {
        NRefSetting::Adjustable("--n-ref".into())
    }
}

impl Candidate {
    fn key(&self) -> (u32, u32, u32) {
        (self.scene_id, self.im_id, self.gt_id)
    }
}

/// The geodesic distance between two rotations, arccos((tr(Aᵀ·B) − 1)/2), in radians.
pub fn geodesic_distance(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let cos = ((a.transpose() * b).trace() - 1.0) / 2.0;
    cos.clamp(-1.0, 1.0).acos()
}

/// Picks `n_ref` of `candidates` (indices into it, in the order chosen).
///
/// Only candidates with visib_fract > `min_visib_fract` take part. The first is the one with the largest
/// `px_count_visib`; each next one maximises the smallest geodesic distance to those already chosen. Ties go
/// to the smallest (scene, image, gt) id, so the result does not depend on the order of `candidates`.
/// `context` (e.g. "object 5 in split train") names the object in errors: none eligible, or fewer eligible
/// than `n_ref`, are errors that give the counts, the latter with the advice `setting` gives.
pub fn select(
    candidates: &[Candidate],
    n_ref: usize,
    min_visib_fract: f64,
    context: &str,
    setting: &NRefSetting,
) -> Result<Vec<usize>> {
    if n_ref == 0 {
        return Err(Error::argument(context, "number of reference views is 0; expected at least 1"));
    }
    let mut eligible: Vec<usize> =
        (0..candidates.len()).filter(|&i| candidates[i].visib_fract > min_visib_fract).collect();
    if eligible.is_empty() {
        let best = candidates.iter().map(|c| c.visib_fract).fold(f64::NAN, f64::max);
        let seen = if candidates.is_empty() {
            "there are no instances of it".to_string()
        } else {
            format!("{} instance(s), the best visib_fract is {best:.4}", candidates.len())
        };
        return Err(Error::data(
            context,
            format!("no reference candidate with visib_fract > {min_visib_fract}: {seen}"),
        ));
    }
    if eligible.len() < n_ref {
        let advice = match setting {
            NRefSetting::Adjustable(name) => format!("; ask for at most {} ({name})", eligible.len()),
            NRefSetting::Fixed(why) => format!(": {why}"),
        };
        return Err(Error::data(
            context,
            format!(
                "only {} instance(s) with visib_fract > {min_visib_fract}, fewer than the {n_ref} reference \
                 views asked for{advice}",
                eligible.len(),
            ),
        ));
    }
    eligible.sort_by_key(|&i| candidates[i].key());
    let first = eligible
        .iter()
        .copied()
        .fold(None, |best: Option<usize>, i| match best {
            Some(b) if candidates[b].px_count_visib >= candidates[i].px_count_visib => Some(b),
            _ => Some(i),
        })
        .unwrap_or(eligible[0]);
    let mut chosen = vec![first];
    let mut nearest: Vec<f64> = eligible
        .iter()
        .map(|&i| geodesic_distance(&candidates[i].rotation, &candidates[first].rotation))
        .collect();
    while chosen.len() < n_ref {
        let mut best: Option<usize> = None;
        for (slot, &i) in eligible.iter().enumerate() {
            if chosen.contains(&i) {
                continue;
            }
            if best.is_none_or(|b| nearest[slot] > nearest[b]) {
                best = Some(slot);
            }
        }
        let Some(slot) = best else { break };
        let next = eligible[slot];
        chosen.push(next);
        for (s, &i) in eligible.iter().enumerate() {
            nearest[s] =
                nearest[s].min(geodesic_distance(&candidates[i].rotation, &candidates[next].rotation));
        }
    }
    Ok(chosen)
}
