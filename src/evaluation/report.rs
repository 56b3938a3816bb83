//! The evaluation report: per-object recalls, AUCs and BOP19 average recalls, their mean over objects and
//! pooled, every instance's errors, and the BOP'24 6D detection scores; written as `report.json`,
//! `report.md` and the curves `recall.png` and `detection.png`.

use super::bop19::{Bop19Errors, Bop19Hits, Bop19Recalls, Bop19Setup};
use super::bop24::{
    Bop24Object, Bop24Precisions, Bop24Report, BOP24_ESTIMATES_PER_IMAGE, BOP24_VISIB_GT_MIN,
};
use super::curves::{detection_curves, report_curves, write_curves};
use super::folder::{finish_evaluation, remove_earlier_evaluation};
use super::targets::visibility_assumed;
use crate::bop::ModelSet;
use crate::error::Result;
use crate::metrics::PoseErrors;
use crate::util::fs::{create_dir_all, write_atomic, write_json_atomic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The recall curves' file in an evaluation's folder.
pub const RECALL_PNG: &str = "recall.png";

/// The 6D detection AP curves' file in an evaluation's folder.
pub const DETECTION_PNG: &str = "detection.png";

/// The report's scores, per object and pooled, in an evaluation's folder.
pub const REPORT_JSON: &str = "report.json";

/// The report's tables in an evaluation's folder.
pub const REPORT_MD: &str = "report.md";

/// The files [`Report::write`] writes into its folder.
pub const REPORT_FILES: [&str; 4] = [REPORT_JSON, REPORT_MD, RECALL_PNG, DETECTION_PNG];

/// Recalls (%) at 0.02, 0.05 and 0.1 of the object diameter.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DiameterRecalls {
    /// Error < 0.02·d.
    #[serde(rename = "0.02")]
    pub d002: f64,
    /// Error < 0.05·d.
    #[serde(rename = "0.05")]
    pub d005: f64,
    /// Error < 0.1·d.
    #[serde(rename = "0.1")]
    pub d01: f64,
}

/// Proj2D recalls (%) at 2, 5 and 10 px.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PixelRecalls {
    /// Error < 2 px.
    #[serde(rename = "2")]
    pub px2: f64,
    /// Error < 5 px.
    #[serde(rename = "5")]
    pub px5: f64,
    /// Error < 10 px.
    #[serde(rename = "10")]
    pub px10: f64,
}

/// (RE, TE) recalls (%).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ReTeRecalls {
    /// RE < 2° and TE < 20 mm.
    #[serde(rename = "2deg_2cm")]
    pub deg2_cm2: f64,
    /// RE < 5° and TE < 50 mm.
    #[serde(rename = "5deg_5cm")]
    pub deg5_cm5: f64,
}

/// Every score of a set of instances (one object, the mean over objects, or all pooled), in percent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Scores {
    /// ADD for asymmetric objects, ADD-S for symmetric ones.
    #[serde(rename = "add(-s)")]
    pub add_s_or_add: DiameterRecalls,
    /// ADD-S for every object.
    #[serde(rename = "add-s")]
    pub add_s: DiameterRecalls,
    /// ADD for every object.
    pub add: DiameterRecalls,
    /// Proj2D.
    pub proj2d: PixelRecalls,
    /// Rotation and translation error (symmetry-aware for symmetric objects).
    pub re_te: ReTeRecalls,
    /// VOCap AUC of ADD(-S) up to 0.1 m.
    #[serde(rename = "auc_add(-s)")]
    pub auc_add_s_or_add: f64,
    /// VOCap AUC of ADD-S up to 0.1 m.
    #[serde(rename = "auc_add-s")]
    pub auc_add_s: f64,
    /// The BOP19 average recalls.
    #[serde(default)]
    pub bop19: Bop19Recalls,
}

/// One object's scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectReport {
    /// GT target instances of the object.
    pub instances: usize,
    /// Instances that got an estimate.
    pub estimated: usize,
    /// Whether ADD(-S) used ADD-S for it.
    pub symmetric: bool,
    /// Diameter from models_info.json, mm.
    pub diameter: f64,
    /// The scores.
    #[serde(flatten)]
    pub scores: Scores,
}

/// One evaluated GT instance and the estimate matched to it, if any.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceResult {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// GT id in the image.
    pub gt_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Score of the matched estimate; `None` when the instance has none (a failure).
    pub score: Option<f64>,
    /// The toolkit errors of the matched estimate (RE, TE plain, not symmetry-aware).
    pub errors: Option<PoseErrors>,
    /// The ADD(-S) error, mm.
    pub ad: Option<f64>,
    /// RE (degrees) and TE (mm) as the (RE, TE) recalls use them (symmetry-aware for symmetric objects).
    pub re_te: Option<(f64, f64)>,
    /// The BOP19 errors of the matched estimate.
    #[serde(default)]
    pub bop19: Option<Bop19Errors>,
    /// At how many of each BOP19 error's thresholds an estimate matched the instance (BOP19 matches afresh
    /// at each threshold, so the estimate may differ from the one above where an image holds several).
    #[serde(default)]
    pub bop19_hits: Bop19Hits,
}

/// The estimates that no GT target instance takes, by why, as the BOP toolkit leaves them out of the BOP19
/// scores (the 6D detection scores count estimates of their own way, see [`Bop24Report`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct UnmatchedEstimates {
    /// The lower-scored estimates of an image's object beyond its target's instance count (an exact
    /// duplicate of an estimate among them).
    pub beyond_instance_count: usize,
    /// Estimates of an image of the split for an object, or in an image, with no evaluated target.
    pub no_target: usize,
    /// Estimates for scenes or images the split lacks.
    pub not_in_split: usize,
}

impl UnmatchedEstimates {
    /// Their sum.
    pub fn total(&self) -> usize {
        self.beyond_instance_count + self.no_target + self.not_in_split
    }

    /// Each non-zero count with what it counts, joined by commas ("" when all are zero).
    pub fn describe(&self) -> String {
        let kinds = [
            (
                self.beyond_instance_count,
                "beyond their target's instance count (the lower-scored are not scored, as in the BOP toolkit)",
            ),
            (self.no_target, "for an object or image with no target"),
            (self.not_in_split, "for scenes or images the split lacks"),
        ];
        let parts: Vec<String> =
            kinds.iter().filter(|(n, _)| *n > 0).map(|(n, what)| format!("{n} {what}")).collect();
        parts.join(", ")
    }
}

/// How long the scored estimates' translations are against their targets' GT: a results file whose `t` is in
/// metres, not BOP's millimetres, scores about 0, which this tells from a file of poor estimates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TranslationScale {
    /// The median |t| of the scored estimates, as the file gives it (mm in BOP's units).
    pub estimates_median: f64,
    /// The median |t| of the GT instances of the images' objects they are scored against, mm.
    pub gt_median_mm: f64,
}

impl TranslationScale {
    /// The estimates' median |t| under this fraction of the GT's looks like metres: a few bad estimates do
    /// not move a median, and metres give 1/1000.
    pub const METRES_BELOW: f64 = 0.01;

    /// What to warn of when the estimates' translations look like metres, else `None`.
    pub fn metres_warning(&self) -> Option<String> {
        (self.estimates_median < Self::METRES_BELOW * self.gt_median_mm).then(|| {
            format!(
                "the t column looks like metres: BOP's is in mm (the median |t| of the scored estimates is {:.4}, \
                 that of their GT {:.1} mm), so every translation is far off",
                self.estimates_median, self.gt_median_mm
            )
        })
    }
}

/// The result of `evaluate`: what was evaluated, how, and the scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// What was evaluated, where a trained model's evaluation wrote the report: the model, the stages and
    /// the boxes, as its `stages.json` says it (`None` for a results file scored as it is).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Dataset root.
    pub dataset: PathBuf,
    /// Split name.
    pub split: String,
    /// Where the GT instances came from.
    pub targets: String,
    /// Which models' vertices the errors use.
    pub vertices: ModelSet,
    /// Objects scored with ADD-S in ADD(-S) (and symmetry-aware RE/TE).
    pub symmetric_objects: Vec<u32>,
    /// Where that list came from ("models_info.json symmetries", "--symmetric" or "the run's
    /// data.symmetric_objects").
    pub symmetric_source: String,
    /// How the BOP19 errors were computed.
    pub bop19: Bop19Setup,
    /// The BOP'24 6D detection scores (`None` in reports from before they existed).
    #[serde(default)]
    pub bop24: Option<Bop24Report>,
    /// Estimates given.
    pub estimates: usize,
    /// Estimates that matched no evaluated GT instance: the sum of `unmatched`'s counts.
    pub unmatched_estimates: usize,
    /// Why those estimates were not scored, by kind (all zero in reports from before it existed).
    #[serde(default)]
    pub unmatched: UnmatchedEstimates,
    /// The median translation length of the scored estimates and of their targets' GT (`None` without a
    /// scored estimate, or in reports from before it existed).
    #[serde(default)]
    pub translation_scale: Option<TranslationScale>,
    /// The `scene_gt_info.json` files that the scenes of the evaluated instances lack: every GT instance
    /// there counts as fully visible, for the BOP'24 hidden instances and a target's most visible instances
    /// (empty in reports from before it existed).
    #[serde(default)]
    pub missing_gt_info: Vec<PathBuf>,
    /// The mean over images of their estimates' time, s, as the BOP toolkit reports it; `None` where the
    /// file gives no time (−1) or an image's estimates give different ones.
    #[serde(default)]
    pub time_per_image_s: Option<f64>,
    /// What changes how the scores of the results file must be read (its translations look like metres,
    /// estimates of objects `models_info.json` lacks, different times within an image, no estimate that
    /// names a target), in the words the console says it (empty in reports from before it existed).
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Per-object scores, keyed by object id.
    pub objects: BTreeMap<u32, ObjectReport>,
    /// Plain mean of the per-object scores.
    pub mean: Scores,
    /// Scores over all instances pooled (the AUCs as YCB-V papers report them).
    pub pooled: Scores,
    /// Every evaluated GT instance.
    pub instances: Vec<InstanceResult>,
}

impl Report {
    /// Writes `report.json`, `report.md`, the recall curves `recall.png` and the 6D detection AP curves
    /// `detection.png` into `out_dir` (created if needed), atomically, after removing an earlier evaluation's
    /// files there (`remove_earlier_evaluation`; `finish_evaluation` once written).
    pub fn write(&self, out_dir: &Path) -> Result<()> {
        create_dir_all(out_dir)?;
        remove_earlier_evaluation(out_dir)?;
        self.write_files(out_dir)?;
        finish_evaluation(out_dir)
    }

    /// The files of [`Report::write`], into a folder already cleared of an earlier evaluation.
    pub(crate) fn write_files(&self, out_dir: &Path) -> Result<()> {
        write_json_atomic(&out_dir.join(REPORT_JSON), self)?;
        write_curves(&out_dir.join(RECALL_PNG), "recall per object", &report_curves(self))?;
        if self.bop24.is_some() {
            write_curves(
                &out_dir.join(DETECTION_PNG),
                "6D detection AP per object",
                &detection_curves(self),
            )?;
        }
        write_atomic(&out_dir.join(REPORT_MD), self.to_markdown().as_bytes())
    }

    /// The report as Markdown: what was evaluated, then the per-object table like the paper's Tables 1–3.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let sym: Vec<String> = self.symmetric_objects.iter().map(u32::to_string).collect();
        let _ = writeln!(s, "# dprost evaluation\n");
        let _ = writeln!(s, "- dataset: `{}`, split `{}`", self.dataset.display(), self.split);
        let _ = writeln!(s, "- targets: {}", self.targets);
        let _ = writeln!(s, "- vertices: all of `{}/`", self.vertices.dir_name());
        let _ = writeln!(
            s,
            "- symmetric objects (ADD-S in ADD(-S), symmetry-aware RE/TE), from {}: {}",
            self.symmetric_source,
            if sym.is_empty() { "none".to_string() } else { sym.join(", ") }
        );
        if !self.missing_gt_info.is_empty() {
            let files: Vec<String> =
                self.missing_gt_info.iter().map(|f| format!("`{}`", f.display())).collect();
            let _ = writeln!(
                s,
                "- missing: {}: every GT instance of its scene {}",
                files.join(", "),
                visibility_assumed()
            );
        }
        let unmatched = match self.unmatched_estimates {
            0 => "all scored".to_string(),
            n if n == self.unmatched.total() => format!("{n} not scored: {}", self.unmatched.describe()),
            n => format!("{n} not scored"),
        };
        let _ = writeln!(
            s,
            "- estimates: {} given, {unmatched}; time per image: {}\n",
            self.estimates,
            time_text(self.time_per_image_s)
        );
        if !self.warnings.is_empty() {
            let _ = writeln!(s, "## Warnings\n");
            for warning in &self.warnings {
                let _ = writeln!(s, "- {warning}");
            }
            s.push('\n');
        }
        let _ = writeln!(s, "## Per object\n");
        s.push_str(&self.table());
        let _ = writeln!(
            s,
            "\nRecalls and AUCs in %. `*` marks symmetric objects. (RE, TE): RE < 2° and TE < 2 cm, RE < 5° and \
             TE < 5 cm. AUC: VOCap rule up to 0.1 m. A missing estimate counts as a failure."
        );
        let _ = writeln!(s, "\nRecall against the threshold, per object: ![recall curves]({RECALL_PNG})");
        let _ = writeln!(s, "\n## BOP19 average recall\n");
        s.push_str(&self.bop19_table());
        let _ = writeln!(
            s,
            "\nIn %: each error's recall averaged over the BOP Challenge 2019 thresholds, every estimate matched \
             afresh at each one (VSD: δ = {} mm, τ and threshold 0.05 to 0.5; MSSD: 0.05 to 0.5 of the \
             diameter; MSPD: 5 to 50 px at 640 px wide); AR is their mean. The BOP leaderboard's number is the \
             pooled row. Errors over `{}/` (vertices, meshes, diameters, symmetries).",
            self.bop19.vsd_delta_mm,
            self.bop19.models.dir_name()
        );
        if let Some(why) = &self.bop19.vsd_skipped {
            let _ = writeln!(s, "\nVSD, and so AR, not computed: {why}.");
        }
        if let Some(d) = &self.bop24 {
            let _ = writeln!(s, "\n## BOP'24 6D detection\n");
            s.push_str(&self.bop24_table().unwrap_or_default());
            let _ = writeln!(
                s,
                "\nIn %: each object's average precision (COCO's 101-point rule) over its estimates ranked by \
                 score, averaged over the thresholds (MSSD 0.05 to 0.5 of the diameter, MSPD 5 to 50 px at 640 \
                 px wide, MSSD 2 to 20 mm), then over the objects; mAP is the mean of mAP_MSSD and mAP_MSPD, the \
                 BOP'24 leaderboard's number (mAP_MSSD alone is BOP'25's). Images: {}. Every GT instance there \
                 counts; those under {} % visible are \"hidden\" (none in a scene without `scene_gt_info.json`): \
                 an estimate matched to one is left out. \
                 Per image the {} best-scored estimates count ({} dropped); estimates of other images ({}) and \
                 of objects their image does not hold ({}) are left out, as the BOP toolkit leaves them. Errors \
                 over `{}/`.",
                d.images,
                100.0 * BOP24_VISIB_GT_MIN,
                BOP24_ESTIMATES_PER_IMAGE,
                d.beyond_limit,
                d.other_images,
                d.absent_objects,
                d.models.dir_name()
            );
            let _ = writeln!(
                s,
                "\nAverage precision at each threshold, per object: ![6D detection AP]({DETECTION_PNG})"
            );
        }
        s
    }

    /// The BOP19 average recalls per object, with the mean over objects and the pooled row (Markdown).
    pub fn bop19_table(&self) -> String {
        let mut s = table_header(std::iter::once("object").chain(BOP19_COLUMNS.iter().map(|c| c.header)));
        let mut row = |name: &str, r: &Bop19Recalls| {
            let _ = write!(s, "| {name} |");
            for c in &BOP19_COLUMNS {
                let _ = write!(s, " {} |", c.format(r));
            }
            s.push('\n');
        };
        for (id, o) in &self.objects {
            row(&format!("{id}{}", if o.symmetric { "*" } else { "" }), &o.scores.bop19);
        }
        row("**mean**", &self.mean.bop19);
        row("pooled", &self.pooled.bop19);
        s
    }

    /// The BOP'24 6D detection scores per object, their mean over objects, and the objects' counts in total
    /// (Markdown); `None` in an old report.
    pub fn bop24_table(&self) -> Option<String> {
        let d = self.bop24.as_ref()?;
        let mut s = table_header(
            ["object", "inst.", "hidden", "est."].into_iter().chain(BOP24_COLUMNS.iter().map(|c| c.header)),
        );
        let mut row = |name: &str, counts: [String; 3], p: Option<&Bop24Precisions>| {
            let _ = write!(s, "| {name} | {} | {} | {} |", counts[0], counts[1], counts[2]);
            for c in &BOP24_COLUMNS {
                let _ = write!(s, " {} |", p.map_or(String::new(), |p| format!("{:.1}", (c.value)(p))));
            }
            s.push('\n');
        };
        for (id, o) in &d.objects {
            let counts = [o.instances.to_string(), o.hidden.to_string(), o.estimates.to_string()];
            row(&id.to_string(), counts, Some(&o.precisions));
        }
        let total = |f: fn(&Bop24Object) -> usize| d.objects.values().map(f).sum::<usize>().to_string();
        row("**mean**", Default::default(), Some(&d.mean));
        row("total", [total(|o| o.instances), total(|o| o.hidden), total(|o| o.estimates)], None);
        Some(s)
    }

    /// The per-object table alone (Markdown), with the mean over objects and the pooled row.
    pub fn table(&self) -> String {
        let mut s = score_table_header(&["object", "inst.", "est."]);
        let row = |s: &mut String, name: &str, inst: String, est: String, sc: &Scores| {
            let _ = write!(s, "| {name} | {inst} | {est} |");
            for c in &SCORE_COLUMNS {
                let _ = write!(s, " {} |", c.format(sc));
            }
            s.push('\n');
        };
        for (id, o) in &self.objects {
            let name = format!("{id}{}", if o.symmetric { "*" } else { "" });
            row(&mut s, &name, o.instances.to_string(), o.estimated.to_string(), &o.scores);
        }
        let inst: usize = self.objects.values().map(|o| o.instances).sum();
        let est: usize = self.objects.values().map(|o| o.estimated).sum();
        row(&mut s, "**mean**", String::new(), String::new(), &self.mean);
        row(&mut s, "pooled", inst.to_string(), est.to_string(), &self.pooled);
        s
    }
}

/// One column of the 6D detection table: its header and the precision (%) it shows.
pub struct Bop24Column {
    /// The column's header.
    pub header: &'static str,
    /// The value it shows.
    pub value: fn(&Bop24Precisions) -> f64,
}

/// The columns of the 6D detection table, in its order.
pub const BOP24_COLUMNS: [Bop24Column; 4] = [
    Bop24Column { header: "mAP", value: |p| p.map },
    Bop24Column { header: "mAP_MSSD", value: |p| p.map_mssd },
    Bop24Column { header: "mAP_MSPD", value: |p| p.map_mspd },
    Bop24Column { header: "mAP_MSSD mm", value: |p| p.map_mssd_mm },
];

/// The header and rule lines of a Markdown table with `columns`, the first left-aligned, the rest right.
pub(super) fn table_header<'a>(columns: impl IntoIterator<Item = &'a str>) -> String {
    let mut header = String::from("|");
    let mut rule = String::from("|");
    for (i, name) in columns.into_iter().enumerate() {
        let _ = write!(header, " {name} |");
        rule.push_str(if i == 0 { "---|" } else { "--:|" });
    }
    format!("{header}\n{rule}\n")
}

/// The header of a table with the columns `lead` followed by every score column.
pub(super) fn score_table_header(lead: &[&str]) -> String {
    table_header(lead.iter().copied().chain(SCORE_COLUMNS.iter().map(|c| c.header)))
}

/// One score column of the report's tables: its header, the value it shows and its decimals.
pub struct ScoreColumn {
    /// The column's header.
    pub header: &'static str,
    /// The value (%) it shows of a set of scores.
    pub value: fn(&Scores) -> f64,
    /// Decimals shown.
    pub decimals: usize,
}

impl ScoreColumn {
    /// The value of `scores`, formatted as the tables show it.
    pub fn format(&self, scores: &Scores) -> String {
        format!("{:.*}", self.decimals, (self.value)(scores))
    }
}

/// The score columns of the per-object table, in its order.
pub const SCORE_COLUMNS: [ScoreColumn; 11] = [
    ScoreColumn { header: "ADD(-S) 0.02d", value: |s| s.add_s_or_add.d002, decimals: 1 },
    ScoreColumn { header: "0.05d", value: |s| s.add_s_or_add.d005, decimals: 1 },
    ScoreColumn { header: "0.1d", value: |s| s.add_s_or_add.d01, decimals: 1 },
    ScoreColumn { header: "ADD-S 0.1d", value: |s| s.add_s.d01, decimals: 1 },
    ScoreColumn { header: "Proj2D 2px", value: |s| s.proj2d.px2, decimals: 1 },
    ScoreColumn { header: "5px", value: |s| s.proj2d.px5, decimals: 1 },
    ScoreColumn { header: "10px", value: |s| s.proj2d.px10, decimals: 1 },
    ScoreColumn { header: "2°,2cm", value: |s| s.re_te.deg2_cm2, decimals: 1 },
    ScoreColumn { header: "5°,5cm", value: |s| s.re_te.deg5_cm5, decimals: 1 },
    ScoreColumn { header: "AUC ADD(-S)", value: |s| s.auc_add_s_or_add, decimals: 2 },
    ScoreColumn { header: "AUC ADD-S", value: |s| s.auc_add_s, decimals: 2 },
];

/// One column of the BOP19 table: its header and the recall (%) it shows, if computed.
pub struct Bop19Column {
    /// The column's header.
    pub header: &'static str,
    /// The value it shows of a set of recalls.
    pub value: fn(&Bop19Recalls) -> Option<f64>,
}

impl Bop19Column {
    /// The value of `recalls` with one decimal, or "–" where it was not computed.
    pub fn format(&self, recalls: &Bop19Recalls) -> String {
        (self.value)(recalls).map_or("–".to_string(), |v| format!("{v:.1}"))
    }
}

/// The columns of the BOP19 table, in its order.
pub const BOP19_COLUMNS: [Bop19Column; 4] = [
    Bop19Column { header: "AR", value: |r| r.ar },
    Bop19Column { header: "AR_VSD", value: |r| r.ar_vsd },
    Bop19Column { header: "AR_MSSD", value: |r| Some(r.ar_mssd) },
    Bop19Column { header: "AR_MSPD", value: |r| Some(r.ar_mspd) },
];

/// A time per image as the reports show it: seconds with 3 decimals, or "–" where the file gave none.
pub(super) fn time_text(time_s: Option<f64>) -> String {
    time_s.map_or("–".to_string(), |t| format!("{t:.3} s"))
}
