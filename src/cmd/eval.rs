//! `dprost eval`: score pose estimates (a BOP19 results CSV) against a dataset's ground truth.

use clap::{ArgGroup, Args, ValueEnum};
use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, read_results_csv, EvalOptions, Report, TargetSelection, RECALL_PNG};
use std::path::{Path, PathBuf};

/// Which models' vertices the errors use.
#[derive(Clone, Copy, ValueEnum)]
pub enum Vertices {
    /// All vertices of `models/` (the classic papers' choice).
    Models,
    /// All vertices of `models_eval/` (the BOP toolkit's choice).
    #[value(name = "models_eval")]
    ModelsEval,
}

/// Arguments of `dprost eval`. The input is one of a set of modes (the `input` group): `--estimates`, or a
/// trained model (`--run`, `--checkpoint`; see `eval_run`).
#[derive(Args)]
#[command(group(ArgGroup::new("input").required(true).args(["estimates", "run", "checkpoint"])))]
pub struct EvalArgs {
    /// BOP dataset root (with models/, models_info.json and the split folder).
    #[arg(long)]
    dataset: PathBuf,
    /// Split folder to evaluate on.
    #[arg(long, default_value = "test")]
    split: String,
    /// Pose estimates to score: a BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time).
    #[arg(long)]
    estimates: Option<PathBuf>,
    /// Target instances: a file like test_targets_bop19.json, or `all` for every GT instance
    /// [default: test_targets_bop19.json for test splits when present, else all].
    #[arg(long, value_name = "FILE|all")]
    targets: Option<String>,
    /// Symmetric objects (ADD-S in ADD(-S)), comma-separated ids or `none`
    /// [default: the objects with symmetries in models_info.json].
    #[arg(long, value_name = "IDS|none")]
    symmetric: Option<String>,
    /// Vertices the errors are computed over.
    #[arg(long, value_enum, default_value = "models")]
    vertices: Vertices,
    /// Evaluate only these objects (comma-separated ids).
    #[arg(long, value_delimiter = ',', value_name = "IDS")]
    objects: Option<Vec<u32>>,
    /// Output folder for report.json, report.md and the recall curves recall.png (and, with a trained
    /// model, the results CSV, stages.json, stages.png and pictures/).
    #[arg(long)]
    out: PathBuf,
    /// Evaluating a trained model instead of a results file.
    #[command(flatten)]
    model: Box<super::eval_run::RunArgs>,
}

/// Parses `--symmetric`: `none`, or comma-separated object ids.
fn parse_ids(flag: &str, text: &str) -> anyhow::Result<Vec<u32>> {
    if text.trim() == "none" {
        return Ok(Vec::new());
    }
    text.split(',')
        .map(|s| {
            s.trim()
                .parse::<u32>()
                .map_err(|_| dprost::Error::config(flag, format!("'{s}' is not an object id")).into())
        })
        .collect()
}

/// Reads the dataset and the estimates, evaluates, and writes the report files.
fn score_estimates(args: &EvalArgs, estimates_path: &Path, opts: &EvalOptions) -> dprost::Result<Report> {
    let dataset = Dataset::open(&args.dataset)?;
    let estimates = read_results_csv(estimates_path)?;
    tracing::info!("{} estimates from {}", estimates.len(), estimates_path.display());
    let report = evaluate(&dataset, &args.split, &estimates, opts)?;
    if report.estimates == 0 {
        tracing::warn!("{} holds no estimates: every target counts as missed", estimates_path.display());
    } else if report.unmatched_estimates == report.estimates {
        tracing::warn!(
            "none of the {} estimates of {} names a target of split '{}' (scene_id, im_id, obj_id): every \
             target counts as missed",
            report.estimates,
            estimates_path.display(),
            args.split
        );
    }
    report.write(&args.out)?;
    Ok(report)
}

/// Runs `dprost eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<super::Outcome> {
    let opts = EvalOptions {
        targets: match args.targets.as_deref() {
            None => TargetSelection::Default,
            Some("all") => TargetSelection::All,
            Some(file) => TargetSelection::File(PathBuf::from(file)),
        },
        symmetric: args.symmetric.as_deref().map(|s| parse_ids("--symmetric", s)).transpose()?,
        vertices: match args.vertices {
            Vertices::Models => ModelSet::Models,
            Vertices::ModelsEval => ModelSet::ModelsEval,
        },
        objects: args.objects.clone(),
    };
    if args.model.is_set() {
        super::eval_run::run(&args.dataset, &args.split, &args.out, opts, &args.model)?;
        return Ok(super::Outcome::Done);
    }
    let Some(estimates_path) = &args.estimates else {
        return Err(dprost::Error::config(
            "--estimates",
            "dprost eval needs an input: --estimates FILE, --run RUN_DIR or --checkpoint FILE",
        )
        .into());
    };
    // dprost errors already print their cause; converting by message keeps `{:#}` from repeating it.
    let report = score_estimates(&args, estimates_path, &opts)?;
    print!("{}", report.to_markdown());
    println!(
        "\nwrote {}, {} and {}",
        args.out.join("report.json").display(),
        args.out.join("report.md").display(),
        args.out.join(RECALL_PNG).display()
    );
    Ok(super::Outcome::Done)
}
