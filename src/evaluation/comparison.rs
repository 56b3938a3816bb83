//! Several methods scored on the same targets, side by side: a table of their means over objects, one of
//! their pooled BOP19 average recalls, one of their BOP'24 6D detection scores, one of each object's
//! ADD(-S)@0.1d, the best of each column in bold, each method's warnings, and their mean recall curves in one
//! figure (`comparison.md`, `comparison.json`, `comparison.png`).

use super::bop24::Bop24Precisions;
use super::curves::{mean_curves, mean_detection_curves, write_curves};
use super::folder::{evaluation_names, finish_evaluation, remove_earlier_evaluation};
use super::report::{
    score_table_header, table_header, time_text, Report, Scores, UnmatchedEstimates, BOP19_COLUMNS,
    BOP24_COLUMNS, SCORE_COLUMNS,
};
use crate::bop::ModelSet;
use crate::error::{Error, Result};
use crate::util::fs::{create_dir_all, read_json, write_atomic, write_json_atomic};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Names the methods of several results files, each given as `FILE` or `NAME=FILE`: the name given, else
/// the file's stem, else (where two files share a stem, as two runs' `dprost_lm-test.csv`) the real name of
/// its folder (without a leading `.` or `-`), a dash and the stem. A value that is an existing path is a file,
/// whatever it holds; another is split at its first `=`. A NAME holding a path separator is an error (naming
/// `--estimates`) where its FILE exists; where that does not exist either, the whole value is taken as a file
/// (a path through a folder whose name holds `=`), which the caller finds missing. One file given twice
/// under one label (the same file by its real path) is an error too.
pub fn label_results_files(values: &[PathBuf]) -> Result<Vec<(String, PathBuf)>> {
    let stem = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut named: Vec<(Option<String>, PathBuf)> = Vec::with_capacity(values.len());
    for v in values {
        let split = v.to_str().and_then(|t| t.split_once('=')).filter(|_| !v.exists());
        named.push(match split {
            Some((name, file)) if !name.contains(['/', '\\']) => (Some(name.to_string()), file.into()),
            Some((name, file)) if Path::new(file).exists() => {
                return Err(Error::config(
                    "--estimates",
                    format!("'{name}={file}': a method name (NAME=FILE) cannot hold '/' or '\\'"),
                ))
            }
            _ => (None, v.clone()),
        });
    }
    let shared = |p: &Path| named.iter().filter(|(n, q)| n.is_none() && stem(q) == stem(p)).count() > 1;
    let labelled: Vec<(String, PathBuf)> = named
        .iter()
        .map(|(name, path)| {
            let label = match (name, shared(path).then(|| folder_name(path)).flatten()) {
                (Some(name), _) => name.clone(),
                (None, Some(folder)) => format!("{folder}-{}", stem(path)),
                (None, None) => stem(path),
            };
            (label, path.clone())
        })
        .collect();
    check_files_given_once(&labelled)?;
    Ok(labelled)
}

/// The name that tells a file apart from another of its stem: that of the folder it is in, by its real path
/// (so the working folder's name for a file named without one, and the named folder's for `..`), less any
/// leading `.` or `-` (a label must not start with either); `None` where no name is left (the root folder).
fn folder_name(path: &Path) -> Option<String> {
    let parent = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let real = parent.canonicalize().or_else(|_| std::path::absolute(parent)).ok()?;
    let name = real.file_name()?.to_string_lossy();
    let name = name.trim_start_matches(['.', '-']);
    (!name.is_empty()).then(|| name.to_string())
}

/// Refuses a results file given twice under one label (`./gt.csv` and `gt.csv`: the same file by its real
/// path), naming `--estimates` and both values, rather than as two files of one name; a file that is not
/// there is left for the caller to find missing.
fn check_files_given_once(labelled: &[(String, PathBuf)]) -> Result<()> {
    let mut seen: BTreeMap<(&str, PathBuf), &Path> = BTreeMap::new();
    for (label, path) in labelled {
        let Ok(real) = path.canonicalize() else { continue };
        if let Some(first) = seen.insert((label.as_str(), real), path) {
            return Err(Error::config(
                "--estimates",
                format!(
                    "'{}' and '{}' are the same file given twice: give each results file once",
                    first.display(),
                    path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks the labels of a comparison's methods, before any is scored: each can name its folder beside the
/// comparison's files, and no two are the same (errors name `--estimates`).
pub fn check_method_labels<'a>(labels: impl IntoIterator<Item = &'a str>) -> Result<()> {
    let mut seen = BTreeSet::new();
    for label in labels {
        if let Some(why) = not_a_folder_name(label) {
            return Err(Error::config(
                "--estimates",
                format!("'{label}' cannot name a method's folder ({why}): give it another name (NAME=FILE)"),
            ));
        }
        if !seen.insert(label) {
            return Err(Error::config(
                "--estimates",
                format!(
                    "two results files are both named '{label}': give each method its own name (NAME=FILE)"
                ),
            ));
        }
    }
    Ok(())
}

/// The comparison's tables.
pub(super) const COMPARISON_MD: &str = "comparison.md";
/// Each method's label and means; it names the methods' folders, so it is written first and removed last.
pub(super) const COMPARISON_JSON: &str = "comparison.json";
/// The methods' mean recall curves.
pub(super) const COMPARISON_PNG: &str = "comparison.png";
/// The methods' mean 6D detection AP curves.
pub(super) const COMPARISON_DETECTION_PNG: &str = "comparison_detection.png";

/// The comparison's files in its folder.
pub const COMPARISON_FILES: [&str; 4] =
    [COMPARISON_MD, COMPARISON_JSON, COMPARISON_PNG, COMPARISON_DETECTION_PNG];

/// One method's reports, under its label.
#[derive(Debug, Clone, PartialEq)]
pub struct Method {
    /// The name its rows, curve and folder carry (see `label_results_files`).
    pub label: String,
    /// Its evaluation.
    pub report: Report,
}

/// Methods evaluated on the same dataset, split, targets and options.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    methods: Vec<Method>,
}

/// What `comparison.json` holds: what was evaluated, as `comparison.md`'s header says it, and the methods.
#[derive(Serialize)]
struct ComparisonSummary<'a> {
    dataset: &'a Path,
    split: &'a str,
    targets: &'a str,
    /// The images of the 6D detection scores and how many (`None` without those scores).
    detection_images: Option<&'a str>,
    detection_image_count: Option<usize>,
    symmetric_objects: &'a [u32],
    symmetric_source: &'a str,
    vertices: ModelSet,
    /// Whether VSD, and so AR, were left out; `vsd_skipped` says why.
    skip_vsd: bool,
    vsd_skipped: Option<&'a str>,
    methods: Vec<MethodSummary<'a>>,
}

/// What `comparison.json` holds of one method: its counts, means and pooled scores, BOP'24 means, each
/// object's ADD(-S)@0.1d and its warnings.
#[derive(Serialize)]
struct MethodSummary<'a> {
    label: &'a str,
    estimates: usize,
    unmatched_estimates: usize,
    unmatched: UnmatchedEstimates,
    mean: &'a Scores,
    pooled: &'a Scores,
    time_per_image_s: Option<f64>,
    bop24: Option<Bop24Summary<'a>>,
    #[serde(rename = "add(-s)_0.1d_per_object")]
    add_s_or_add_per_object: BTreeMap<u32, f64>,
    warnings: &'a [String],
}

/// A method's BOP'24 6D detection scores in `comparison.json`: the estimates ranked and the mean over
/// objects, as in its `report.json`.
#[derive(Serialize)]
struct Bop24Summary<'a> {
    estimates: usize,
    mean: &'a Bop24Precisions,
}

impl<'a> MethodSummary<'a> {
    fn of(m: &'a Method) -> Self {
        let r = &m.report;
        MethodSummary {
            label: &m.label,
            estimates: r.estimates,
            unmatched_estimates: r.unmatched_estimates,
            unmatched: r.unmatched,
            mean: &r.mean,
            pooled: &r.pooled,
            time_per_image_s: r.time_per_image_s,
            bop24: r.bop24.as_ref().map(|d| Bop24Summary { estimates: d.estimates, mean: &d.mean }),
            add_s_or_add_per_object: r
                .objects
                .iter()
                .map(|(&id, o)| (id, o.scores.add_s_or_add.d01))
                .collect(),
            warnings: &r.warnings,
        }
    }
}

impl Comparison {
    /// The comparison of `methods`: at least two, with different labels that can name a folder, scored on
    /// the same targets with the same symmetric objects and vertices.
    pub fn new(methods: Vec<Method>) -> Result<Self> {
        if methods.len() < 2 {
            return Err(Error::argument("--estimates", "a comparison needs two results files or more"));
        }
        check_method_labels(methods.iter().map(|m| m.label.as_str()))?;
        let key = |r: &Report| {
            let targets: Vec<_> =
                r.instances.iter().map(|i| (i.scene_id, i.im_id, i.gt_id, i.obj_id)).collect();
            (
                r.dataset.clone(),
                r.split.clone(),
                targets,
                r.symmetric_objects.clone(),
                r.vertices,
                r.bop19.clone(),
                r.bop24.as_ref().map(|d| (d.images.clone(), d.image_count)),
            )
        };
        let first = key(&methods[0].report);
        if let Some(other) = methods.iter().find(|m| key(&m.report) != first) {
            return Err(Error::argument(
                "--estimates",
                format!(
                    "'{}' was scored on other targets or options than '{}'",
                    other.label, methods[0].label
                ),
            ));
        }
        Ok(Comparison { methods })
    }

    /// The methods, in the order given.
    pub fn methods(&self) -> &[Method] {
        &self.methods
    }

    /// The comparison as Markdown: what was evaluated, the methods' warnings, the means over objects with
    /// their figure, the pooled BOP19 average recalls, the 6D detection mAPs with their figure and each
    /// object's ADD(-S)@0.1d.
    pub fn to_markdown(&self) -> String {
        let first = &self.methods[0].report;
        let mut s = String::new();
        let _ = writeln!(s, "# dprost comparison\n");
        let _ = writeln!(s, "- dataset: `{}`, split `{}`", first.dataset.display(), first.split);
        let _ = writeln!(s, "- targets: {}", first.targets);
        if let Some(d) = &first.bop24 {
            let _ = writeln!(s, "- 6D detection images: {}", d.images);
        }
        let sym: Vec<String> = first.symmetric_objects.iter().map(u32::to_string).collect();
        let sym = if sym.is_empty() { "none".to_string() } else { sym.join(", ") };
        let _ = writeln!(s, "- symmetric objects: {sym} (from {})\n", first.symmetric_source);
        let warned: Vec<&Method> = self.methods.iter().filter(|m| !m.report.warnings.is_empty()).collect();
        if !warned.is_empty() {
            let _ = writeln!(s, "## Warnings\n");
            for m in warned {
                for warning in &m.report.warnings {
                    let _ = writeln!(s, "- {}: {warning}", m.label);
                }
            }
            s.push('\n');
        }
        let _ = writeln!(s, "## Mean over objects\n");
        s.push_str(&score_table_header(&["method", "est.", "not scored"]));
        let best: Vec<String> = SCORE_COLUMNS
            .iter()
            .map(|c| best_text(self.methods.iter().map(|m| c.format(&m.report.mean))))
            .collect();
        for m in &self.methods {
            let estimated: usize = m.report.objects.values().map(|o| o.estimated).sum();
            let _ = write!(s, "| {} | {estimated} | {} |", m.label, m.report.unmatched_estimates);
            for (c, best) in SCORE_COLUMNS.iter().zip(&best) {
                let _ = write!(s, " {} |", bold_if(c.format(&m.report.mean), best));
            }
            s.push('\n');
        }
        let _ = writeln!(s, "\nMean recall against the threshold: ![comparison]({COMPARISON_PNG})");
        let _ = writeln!(s, "\n## BOP19 average recall, pooled over instances\n");
        let columns = BOP19_COLUMNS.iter().map(|c| c.header).chain(["time per image"]);
        s.push_str(&table_header(std::iter::once("method").chain(columns)));
        let best: Vec<String> = BOP19_COLUMNS
            .iter()
            .map(|c| best_text(self.methods.iter().map(|m| c.format(&m.report.pooled.bop19))))
            .collect();
        for m in &self.methods {
            let _ = write!(s, "| {} |", m.label);
            for (c, best) in BOP19_COLUMNS.iter().zip(&best) {
                let _ = write!(s, " {} |", bold_if(c.format(&m.report.pooled.bop19), best));
            }
            let _ = writeln!(s, " {} |", time_text(m.report.time_per_image_s));
        }
        if let Some(why) = &first.bop19.vsd_skipped {
            let _ = writeln!(s, "\nAR and AR_VSD are \"–\": VSD, and so AR, not computed: {why}.");
        }
        let detection: Option<Vec<_>> = self.methods.iter().map(|m| m.report.bop24.as_ref()).collect();
        if let Some(detection) = detection {
            let _ = writeln!(s, "\n## BOP'24 6D detection, mean over objects\n");
            let columns = BOP24_COLUMNS.iter().map(|c| c.header);
            s.push_str(&table_header(["method", "est."].into_iter().chain(columns)));
            let text = |d: &super::Bop24Report, c: &super::Bop24Column| format!("{:.1}", (c.value)(&d.mean));
            let best: Vec<String> =
                BOP24_COLUMNS.iter().map(|c| best_text(detection.iter().map(|d| text(d, c)))).collect();
            for (m, d) in self.methods.iter().zip(&detection) {
                let _ = write!(s, "| {} | {} |", m.label, d.estimates);
                for (c, best) in BOP24_COLUMNS.iter().zip(&best) {
                    let _ = write!(s, " {} |", bold_if(text(d, c), best));
                }
                s.push('\n');
            }
            let _ = writeln!(
                s,
                "\nMean average precision against the threshold: ![6D detection AP]({})",
                COMPARISON_DETECTION_PNG
            );
        }
        let _ = writeln!(s, "\n## ADD(-S)@0.1d per object\n");
        let labels = self.methods.iter().map(|m| m.label.as_str());
        s.push_str(&table_header(std::iter::once("object").chain(labels)));
        for (id, obj) in &first.objects {
            let star = if obj.symmetric { "*" } else { "" };
            let values: Vec<String> = self
                .methods
                .iter()
                .map(|m| {
                    m.report
                        .objects
                        .get(id)
                        .map_or("–".to_string(), |o| format!("{:.1}", o.scores.add_s_or_add.d01))
                })
                .collect();
            let best = best_text(values.iter().cloned());
            let _ = write!(s, "| {id}{star} |");
            for v in values {
                let _ = write!(s, " {} |", bold_if(v, &best));
            }
            s.push('\n');
        }
        let _ = writeln!(
            s,
            "\nRecalls and AUCs in %, the best of each column in bold (none where every method shows the same). \
             Not scored: estimates beyond their target's instance count or for no target (each method's report \
             says which). Each method's own report is in the folder of its name."
        );
        s
    }

    /// Writes each method's report into `out_dir/LABEL/` and the comparison files into `out_dir`, after
    /// removing an earlier evaluation's files there (`remove_earlier_evaluation`; `finish_evaluation` once
    /// written).
    pub fn write(&self, out_dir: &Path) -> Result<()> {
        create_dir_all(out_dir)?;
        remove_earlier_evaluation(out_dir)?;
        let first = &self.methods[0].report;
        let summary = ComparisonSummary {
            dataset: &first.dataset,
            split: &first.split,
            targets: &first.targets,
            detection_images: first.bop24.as_ref().map(|d| d.images.as_str()),
            detection_image_count: first.bop24.as_ref().map(|d| d.image_count),
            symmetric_objects: &first.symmetric_objects,
            symmetric_source: &first.symmetric_source,
            vertices: first.vertices,
            skip_vsd: first.bop19.vsd_skipped.is_some(),
            vsd_skipped: first.bop19.vsd_skipped.as_deref(),
            methods: self.methods.iter().map(MethodSummary::of).collect(),
        };
        write_json_atomic(&out_dir.join(COMPARISON_JSON), &summary)?;
        for m in &self.methods {
            m.report.write(&out_dir.join(&m.label))?;
        }
        let labelled: Vec<(String, &Report)> =
            self.methods.iter().map(|m| (m.label.clone(), &m.report)).collect();
        write_curves(
            &out_dir.join(COMPARISON_PNG),
            "recall per method (mean over objects)",
            &mean_curves(&labelled),
        )?;
        if self.methods.iter().all(|m| m.report.bop24.is_some()) {
            let title = "6D detection AP per method (mean over objects)";
            write_curves(&out_dir.join(COMPARISON_DETECTION_PNG), title, &mean_detection_curves(&labelled))?;
        }
        write_atomic(&out_dir.join(COMPARISON_MD), self.to_markdown().as_bytes())?;
        finish_evaluation(out_dir)
    }
}

/// The folders of the methods of the comparison in `out_dir`, as its `comparison.json` lists them (those
/// whose labels can name a folder; the list alone, as written before the file held what was evaluated, too);
/// none without one.
pub(super) fn comparison_methods(out_dir: &Path) -> Vec<PathBuf> {
    #[derive(Deserialize)]
    struct Earlier {
        label: String,
    }
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Written {
        Summary { methods: Vec<Earlier> },
        List(Vec<Earlier>),
    }
    let earlier = match read_json::<Written>(&out_dir.join(COMPARISON_JSON)) {
        Ok(Written::Summary { methods } | Written::List(methods)) => methods,
        Err(_) => Vec::new(),
    };
    earlier
        .into_iter()
        .filter(|e| not_a_folder_name(&e.label).is_none())
        .map(|e| out_dir.join(e.label))
        .collect()
}

/// Why `label` cannot name a method's folder beside the comparison's files; `None` where it can.
fn not_a_folder_name(label: &str) -> Option<&'static str> {
    if label.is_empty() {
        Some("it is empty")
    } else if label.starts_with('.') {
        Some("it starts with '.'")
    } else if label.starts_with('-') {
        Some("it starts with '-', which commands read as an option")
    } else if label.contains(['/', '\\']) {
        Some("it holds a path separator")
    } else if evaluation_names().any(|name| name.eq_ignore_ascii_case(label)) {
        Some("an evaluation writes a file or folder of that name into --out")
    } else {
        None
    }
}

/// The largest of `values` as shown (numbers; "–" is none), or "" when there is none or every value shows
/// the same.
fn best_text(values: impl Iterator<Item = String>) -> String {
    let numbers: Vec<(f64, String)> = values.filter_map(|v| v.parse::<f64>().ok().map(|x| (x, v))).collect();
    if numbers.windows(2).all(|w| w[0].1 == w[1].1) {
        return String::new();
    }
    numbers.into_iter().max_by(|a, b| a.0.total_cmp(&b.0)).map_or(String::new(), |(_, v)| v)
}

/// `value` in bold when it shows the best value.
fn bold_if(value: String, best: &str) -> String {
    if !best.is_empty() && value == best {
        format!("**{value}**")
    } else {
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_are_named_by_the_name_given_their_stem_or_their_folder_and_stem() {
        let dir = tempfile::tempdir().unwrap();
        let odd = dir.path().join("a=b.csv");
        std::fs::write(&odd, "").unwrap();
        let values: Vec<PathBuf> = [
            "ours=runs/x/dprost_lm-test.csv",
            "runs/a/dprost_lm-test.csv",
            "runs/b/dprost_lm-test.csv",
            "gdrnet_lm-test.csv",
        ]
        .iter()
        .map(PathBuf::from)
        .chain([odd.clone()])
        .collect();
        let labels: Vec<(String, PathBuf)> = label_results_files(&values).unwrap();
        let names: Vec<&str> = labels.iter().map(|(l, _)| l.as_str()).collect();
        assert_eq!(names, ["ours", "a-dprost_lm-test", "b-dprost_lm-test", "gdrnet_lm-test", "a=b"]);
        assert_eq!(labels[0].1, PathBuf::from("runs/x/dprost_lm-test.csv"));
        assert_eq!(labels[4].1, odd, "an existing file whose name holds '=' is a file");
    }

    #[test]
    fn a_shared_stem_takes_its_folders_real_name_never_starting_with_a_dot_or_dash() {
        let dir = tempfile::tempdir().unwrap();
        let top = dir.path().join(".top");
        for sub in ["-dash/x", "plain"] {
            std::fs::create_dir_all(top.join(sub)).unwrap();
        }
        let files = [top.join("gt.csv"), top.join("-dash/gt.csv"), top.join("plain/gt.csv")];
        for f in &files {
            std::fs::write(f, "").unwrap();
        }
        let values = [files[0].clone(), top.join("-dash/x/../gt.csv"), files[2].clone()];
        let labels = label_results_files(&values).unwrap();
        let names: Vec<&str> = labels.iter().map(|(l, _)| l.as_str()).collect();
        assert_eq!(names, ["top-gt", "dash-gt", "plain-gt"], "'..' is the folder it names");
        assert!(check_method_labels(names).is_ok());
    }

    #[test]
    fn one_file_given_twice_is_refused_as_such() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("gt.csv");
        std::fs::write(&file, "").unwrap();
        let twice = [file.clone(), dir.path().join(".").join("gt.csv")];
        let text = label_results_files(&twice).unwrap_err().to_string();
        assert!(text.contains("--estimates") && text.contains("the same file given twice"), "{text}");
        assert!(!text.contains("both named"), "{text}");
        let a = PathBuf::from(format!("a={}", file.display()));
        let text = label_results_files(&[a.clone(), a.clone()]).unwrap_err().to_string();
        assert!(text.contains("the same file given twice"), "under one name: {text}");
        let names = label_results_files(&[a, file.clone()]).unwrap();
        assert_eq!((names[0].0.as_str(), names[1].0.as_str()), ("a", "gt"), "under two names it is compared");
        let err = check_method_labels(["-gt", "b"]).unwrap_err().to_string();
        assert!(err.contains("starts with '-'"), "{err}");
    }
}
