//! The evaluation of pose estimates read from BOP19 results files (`dprost eval --estimates`): one file
//! scored into a report, or several side by side into a comparison, with every check of the inputs and the
//! output folder made before any work.

use crate::bop::Dataset;
use crate::error::{Error, Result};
use crate::evaluation::{
    check_inputs_kept, check_method_labels, check_out_dir, check_out_entries, evaluate, label_results_files,
    read_results_csv_lines, unknown_object_warnings, Comparison, Estimate, EvalOptions, ImageSelection,
    Method, Report, TargetSelection, COMPARISON_FILES, REPORT_FILES,
};
use crate::util::progress::{note, scope};
use std::path::{Path, PathBuf};

/// What [`evaluate_estimates`] scores and where it writes.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatesConfig {
    /// The BOP dataset root.
    pub dataset: PathBuf,
    /// The split folder scored.
    pub split: String,
    /// The results files, each `[NAME=]FILE` (see `evaluation::label_results_files`); several are compared.
    pub estimates: Vec<PathBuf>,
    /// How the estimates are scored.
    pub eval: EvalOptions,
    /// The output folder.
    pub out: PathBuf,
}

/// What [`evaluate_estimates`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub enum EstimatesOutput {
    /// The report of one results file (the files of `REPORT_FILES` in the output folder).
    Report(Box<Report>),
    /// The methods of several, side by side (the files of `COMPARISON_FILES`, each method's report in a
    /// folder named by its label).
    Comparison(Comparison),
}

impl EstimatesOutput {
    /// The report's or the comparison's tables, as `report.md` or `comparison.md` hold them.
    pub fn to_markdown(&self) -> String {
        match self {
            EstimatesOutput::Report(report) => report.to_markdown(),
            EstimatesOutput::Comparison(comparison) => comparison.to_markdown(),
        }
    }
}

/// Scores the estimates of `cfg` on its split and writes the report (one file) or the comparison (several)
/// into `cfg.out`. Before any work it checks the methods' labels, the output folder, the entries in it that
/// it writes or removes and that no input file is among them; then opens the dataset and checks that each
/// input file is there.
pub fn evaluate_estimates(cfg: &EstimatesConfig) -> Result<EstimatesOutput> {
    if cfg.estimates.is_empty() {
        return Err(Error::config(
            "--estimates",
            "dprost eval needs an input: --estimates FILE, --run RUN_DIR or --checkpoint FILE",
        ));
    }
    let mut methods = label_results_files(&cfg.estimates)?;
    let compared = methods.len() > 1;
    if compared {
        check_method_labels(methods.iter().map(|(label, _)| label.as_str()))?;
    }
    check_out_dir(&cfg.out)?;
    let folders: Vec<(String, String)> = if compared {
        methods.iter().map(|(label, _)| (label.clone(), format!("method {label}'s report"))).collect()
    } else {
        Vec::new()
    };
    let files = if compared { &COMPARISON_FILES[..] } else { &REPORT_FILES[..] };
    check_out_entries(&cfg.out, files, &folders)?;
    let inputs: Vec<PathBuf> = methods.iter().map(|(_, path)| path.clone()).collect();
    check_inputs_kept(&cfg.out, &inputs)?;
    let dataset = Dataset::open(&cfg.dataset)?;
    for (_, path) in &methods {
        check_input_file("--estimates", path, &cfg.dataset)?;
    }
    if let TargetSelection::File(path) = &cfg.eval.targets {
        check_input_file("--targets", path, &cfg.dataset)?;
    }
    if let ImageSelection::File(path) = &cfg.eval.detection_images {
        check_input_file("--detection-images", path, &cfg.dataset)?;
    }
    if !compared {
        let (_, estimates_path) = methods.remove(0);
        let report = score_estimates(&dataset, cfg, &estimates_path)?;
        report.write(&cfg.out)?;
        return Ok(EstimatesOutput::Report(Box::new(report)));
    }
    let (count, mut scored) = (methods.len(), Vec::with_capacity(methods.len()));
    for (i, (label, path)) in methods.into_iter().enumerate() {
        note(&format!("scoring method {label} ({} of {count}): {}", i + 1, path.display()));
        let _scope = scope(&label);
        scored.push(Method { label, report: score_estimates(&dataset, cfg, &path)? });
    }
    let comparison = Comparison::new(scored)?;
    comparison.write(&cfg.out)?;
    Ok(EstimatesOutput::Comparison(comparison))
}

/// Checks, before any work, that the input file `path` that `flag` names is there: else an I/O error naming
/// the flag, saying that a relative path is read from the working folder and, where `dataset` holds a file of
/// that path (as the BOP toolkit's targets files are named in the dataset folder), suggesting it.
fn check_input_file(flag: &str, path: &Path, dataset: &Path) -> Result<()> {
    if std::fs::symlink_metadata(path).is_ok() {
        return Ok(());
    }
    let mut msg = format!("{flag} names no such file");
    if path.is_relative() {
        let cwd =
            std::env::current_dir().map_or("the working folder".to_string(), |d| d.display().to_string());
        msg.push_str(&format!(" (a relative path is read from the working folder, {cwd})"));
        let there = dataset.join(path);
        if there.exists() {
            msg.push_str(&format!("; did you mean {}?", there.display()));
        }
    }
    Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, msg)))
}

/// Reads the estimates of one file and evaluates them, the warnings of the file (those of `evaluate` after
/// those of the objects `models_info.json` lacks) kept in the report and said on the console, naming the file;
/// notes how many estimates are not scored otherwise.
fn score_estimates(dataset: &Dataset, cfg: &EstimatesConfig, estimates_path: &Path) -> Result<Report> {
    let numbered = read_results_csv_lines(estimates_path)?;
    tracing::info!("{} estimates from {}", numbered.len(), estimates_path.display());
    let unknown = unknown_object_warnings(dataset, &numbered);
    let estimates: Vec<Estimate> = numbered.into_iter().map(|(_, e)| e).collect();
    let mut report = evaluate(dataset, &cfg.split, &estimates, &cfg.eval)?;
    report.warnings.splice(0..0, unknown);
    for warning in &report.warnings {
        tracing::warn!("{}: {warning}", estimates_path.display());
    }
    if report.unmatched_estimates > 0 && report.unmatched_estimates < report.estimates {
        tracing::info!(
            "{} of the {} estimates of {} are not scored: {}",
            report.unmatched_estimates,
            report.estimates,
            estimates_path.display(),
            report.unmatched.describe()
        );
    }
    Ok(report)
}
