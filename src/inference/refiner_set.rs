//! Several refiners, each for its own objects, as one [`PoseRefiner`]: LINEMOD's protocol trains one model per
//! object, and its table scores the 13 together. A batch's rows go to the refiner of their object, and the
//! poses and renders come back in the batch's order.

use super::{PoseRefiner, RefineBatch, RefineOutput, StageTiming};
use crate::compat::{Compat, Conventions};
use crate::error::{Error, Result};
use crate::model::CascadeInput;
use candle_core::{Device, Tensor};
use std::path::PathBuf;

/// Refiners with disjoint objects that crop alike (size, scale, conventions), have as many stages and live on
/// one device.
pub struct RefinerSet<R> {
    members: Vec<R>,
    object_ids: Vec<u32>,
    /// For each of `object_ids`: the member that refines it and its index among that member's objects.
    route: Vec<(usize, u32)>,
}

impl<R: PoseRefiner> RefinerSet<R> {
    /// The set of `members`, each named (its run folder, say) for the errors: a member named twice, an object
    /// refined by two members, or members that crop differently, have different stage counts or devices, are
    /// refused.
    pub fn new(members: Vec<(PathBuf, R)>) -> Result<Self> {
        let Some((first_name, first)) = members.first() else {
            return Err(Error::argument("RefinerSet::new", "needs at least one refiner"));
        };
        let mut owner: Vec<(u32, usize)> = Vec::new();
        let mut route = Vec::new();
        for (m, (name, r)) in members.iter().enumerate() {
            let same = |(other, _): &(PathBuf, R)| {
                other == name
                    || std::fs::canonicalize(other)
                        .is_ok_and(|o| std::fs::canonicalize(name).is_ok_and(|n| n == o))
            };
            if members[..m].iter().any(same) {
                return Err(Error::checkpoint(name, "is given twice: give each model once"));
            }
            let differs = |what: &str, ours: String, theirs: String| {
                Error::checkpoint(
                    name,
                    format!(
                        "its {what} is {ours}, {}'s is {theirs}; models evaluated together must crop alike and \
                         have as many stages",
                        first_name.display()
                    ),
                )
            };
            if r.crop_size() != first.crop_size() {
                return Err(differs("crop size", r.crop_size().to_string(), first.crop_size().to_string()));
            }
            if r.crop_scale() != first.crop_scale() {
                return Err(differs(
                    "crop scale",
                    r.crop_scale().to_string(),
                    first.crop_scale().to_string(),
                ));
            }
            if r.stages() != first.stages() {
                return Err(differs("stage count", r.stages().to_string(), first.stages().to_string()));
            }
            if r.conventions() != first.conventions() {
                let show = |c: Conventions| {
                    let official = c == Compat::Official.conventions();
                    if official { "the authors'" } else { "dprost's" }.to_string()
                };
                return Err(differs("convention set", show(r.conventions()), show(first.conventions())));
            }
            if !r.device().same_device(first.device()) {
                return Err(differs("device", format!("{:?}", r.device()), format!("{:?}", first.device())));
            }
            for (local, &id) in r.object_ids().iter().enumerate() {
                if let Some(&(_, other)) = owner.iter().find(|(o, _)| *o == id) {
                    return Err(Error::checkpoint(
                        name,
                        format!(
                            "object {id} is also refined by {}; give each object one model",
                            members[other].0.display()
                        ),
                    ));
                }
                owner.push((id, m));
                route.push((m, local as u32));
            }
        }
        let object_ids = owner.iter().map(|&(id, _)| id).collect();
        Ok(RefinerSet { members: members.into_iter().map(|(_, r)| r).collect(), object_ids, route })
    }

    /// The members, in the order given.
    pub fn members(&self) -> &[R] {
        &self.members
    }
}

impl<R: PoseRefiner> PoseRefiner for RefinerSet<R> {
    fn crop_size(&self) -> usize {
        self.members[0].crop_size()
    }

    fn crop_scale(&self) -> f64 {
        self.members[0].crop_scale()
    }

    fn object_ids(&self) -> &[u32] {
        &self.object_ids
    }

    fn stages(&self) -> usize {
        self.members[0].stages()
    }

    fn device(&self) -> &Device {
        self.members[0].device()
    }

    fn conventions(&self) -> Conventions {
        self.members[0].conventions()
    }

    /// Refines each member's rows as one batch (in the batch's order), members in the order given.
    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput> {
        let groups = self.groups(batch)?;
        match &groups[..] {
            [] => self.members[0].refine(batch),
            [one] => {
                let obj_index = Tensor::new(one.local.as_slice(), &Device::Cpu)?;
                let input = CascadeInput { obj_index, ..batch.input.clone() };
                self.members[one.member].refine(&RefineBatch { input, ids: batch.ids.clone() })
            }
            _ => {
                let mut outputs = Vec::with_capacity(groups.len());
                for g in &groups {
                    outputs.push(self.members[g.member].refine(&sub_batch(batch, &g.rows, &g.local)?)?);
                }
                let order: Vec<u32> = groups.iter().flat_map(|g| g.rows.iter().copied()).collect();
                merge(&outputs, &order, batch.input.crop.device())
            }
        }
    }
}

/// The rows of a batch that one member refines.
struct Group {
    /// The member.
    member: usize,
    /// Its rows of the batch, in the batch's order.
    rows: Vec<u32>,
    /// Their objects' indices among the member's objects.
    local: Vec<u32>,
}

impl<R> RefinerSet<R> {
    /// The rows of `batch` of each member that has some, members in the set's order.
    fn groups(&self, batch: &RefineBatch) -> Result<Vec<Group>> {
        let mut groups: Vec<Group> = (0..self.members.len())
            .map(|member| Group { member, rows: Vec::new(), local: Vec::new() })
            .collect();
        for (row, i) in batch.input.obj_index.to_vec1::<u32>()?.into_iter().enumerate() {
            let &(m, local) = self.route.get(i as usize).ok_or_else(|| {
                Error::argument(
                    "RefinerSet::refine: obj_index",
                    format!("{i} for a set of {} objects", self.object_ids.len()),
                )
            })?;
            groups[m].rows.push(row as u32);
            groups[m].local.push(local);
        }
        groups.retain(|g| !g.rows.is_empty());
        Ok(groups)
    }
}

/// The rows `rows` of `batch`, showing the objects `local` of the member that refines them.
fn sub_batch(batch: &RefineBatch, rows: &[u32], local: &[u32]) -> Result<RefineBatch> {
    let at = Tensor::new(rows, batch.input.crop.device())?;
    let take = |t: &Tensor| t.index_select(&at, 0);
    let input = CascadeInput {
        crop: take(&batch.input.crop)?,
        k_crop: take(&batch.input.k_crop)?,
        k_full: take(&batch.input.k_full)?,
        bbox: take(&batch.input.bbox)?,
        obj_index: Tensor::new(local, &Device::Cpu)?,
        rays: batch.input.rays.as_ref().map(take).transpose()?,
    };
    let ids = rows.iter().filter_map(|&r| batch.ids.get(r as usize).copied()).collect();
    Ok(RefineBatch { input, ids })
}

/// The members' outputs as one in the batch's order, where `order[k]` is the batch row of the k-th row of the
/// members' outputs one after the other; the stage timings are summed.
fn merge(outputs: &[RefineOutput], order: &[u32], device: &Device) -> Result<RefineOutput> {
    let mut back = vec![0u32; order.len()];
    for (position, &row) in order.iter().enumerate() {
        back[row as usize] = position as u32;
    }
    let back = Tensor::new(back.as_slice(), device)?;
    let gather = |parts: Vec<&Tensor>| -> Result<Tensor> {
        let whole = Tensor::cat(&parts, 0)?;
        Ok(whole.index_select(&back.to_device(whole.device())?, 0)?)
    };
    let count = |f: fn(&RefineOutput) -> usize, what: &str| -> Result<usize> {
        let n = f(&outputs[0]);
        match outputs.iter().all(|o| f(o) == n) {
            true => Ok(n),
            false => {
                Err(Error::argument("RefinerSet::refine", format!("the members returned different {what}")))
            }
        }
    };
    let poses = (0..count(|o| o.poses.len(), "pose counts")?)
        .map(|s| {
            let r = gather(outputs.iter().map(|o| &o.poses[s].0).collect())?;
            Ok((r, gather(outputs.iter().map(|o| &o.poses[s].1).collect())?))
        })
        .collect::<Result<_>>()?;
    let renders = (0..count(|o| o.renders.len(), "render counts")?)
        .map(|s| gather(outputs.iter().map(|o| &o.renders[s]).collect()))
        .collect::<Result<_>>()?;
    let mut timings = vec![StageTiming::default(); count(|o| o.timings.len(), "timing counts")?];
    for o in outputs {
        for (sum, t) in timings.iter_mut().zip(&o.timings) {
            sum.add(t);
        }
    }
    Ok(RefineOutput { poses, renders, timings })
}
