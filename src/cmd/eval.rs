//! `dprost eval`: score pose estimates (a BOP19 results CSV, or several side by side) against a dataset's
//! ground truth.

use clap::{ArgGroup, Args, ValueEnum};
use dprost::bop::ModelSet;
use dprost::evaluation::{EvalOptions, ImageSelection, TargetSelection, COMPARISON_FILES, REPORT_FILES};
use dprost::util::signal::ctrlc_flag;
use dprost::workflow::eval_estimates::{evaluate_estimates, EstimatesConfig, EstimatesOutput};
use std::path::PathBuf;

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
    /// Pose estimates to score: a BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time). Several (the
    /// flag repeated, or several files after it) compare methods, each named NAME=FILE or by the file's stem
    /// (where two stems are the same, FOLDER-STEM, FOLDER the real name of the file's folder, the working
    /// folder's for a file named without one, less a leading '.' or '-'): each one's report goes into
    /// OUT/NAME/, and comparison.md, comparison.json and comparison.png into OUT. A value that is an existing
    /// path is a file; another is split at its first '=' (a NAME cannot hold '/', start with '.' or '-', nor
    /// be a name an evaluation writes into OUT, such as report.json). One file given twice under one name
    /// is refused. A relative path is read from the working folder.
    #[arg(long, num_args = 1.., value_name = "[NAME=]FILE")]
    estimates: Vec<PathBuf>,
    /// Target instances: a file like test_targets_bop19.json (a path from the working folder, as
    /// DATASET/test_targets_bop19.json), or `all` for every GT instance
    /// [default: test_targets_bop19.json for test splits when present, else all].
    #[arg(long, value_name = "FILE|all")]
    targets: Option<String>,
    /// The images of the BOP'24 6D detection scores, every GT instance of which counts: a list like
    /// test_targets_bop24.json, or `targets` for the images of the evaluated targets [default:
    /// test_targets_bop24.json for test splits when present and --targets is not given, else `targets`].
    #[arg(long, value_name = "FILE|targets")]
    detection_images: Option<String>,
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
    /// Leave out the BOP19 VSD error and so AR (AR_MSSD and AR_MSPD stay): VSD renders the model at both
    /// poses of every estimate and reads the test depth images.
    #[arg(long)]
    skip_vsd: bool,
    /// Output folder for report.json, report.md, the recall curves recall.png and the 6D detection AP curves
    /// detection.png (and, with a trained model, the results CSV, stages.json, stages.png,
    /// stages_detection.png and pictures/).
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

/// Runs `dprost eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<super::Outcome> {
    let out = args.out.clone();
    ctrlc_flag()?.set_exit_note(move || {
        format!(
            "the evaluation into {} was stopped (an earlier evaluation's files there are left as they were, \
             unless it was moving its own in; the next evaluation there removes what it left): the same \
             command (`{}`) evaluates again",
            out.display(),
            super::command_line()
        )
    });
    let opts = EvalOptions {
        targets: match args.targets.as_deref() {
            None => TargetSelection::Default,
            Some("all") => TargetSelection::All,
            Some(file) => TargetSelection::File(PathBuf::from(file)),
        },
        detection_images: match args.detection_images.as_deref() {
            None => ImageSelection::Default,
            Some("targets") => ImageSelection::Targets,
            Some(file) => ImageSelection::File(PathBuf::from(file)),
        },
        symmetric: args.symmetric.as_deref().map(|s| parse_ids("--symmetric", s)).transpose()?,
        symmetric_source: None,
        vertices: match args.vertices {
            Vertices::Models => ModelSet::Models,
            Vertices::ModelsEval => ModelSet::ModelsEval,
        },
        objects: args.objects.clone(),
        skip_vsd: args.skip_vsd,
    };
    if args.model.is_set() {
        super::eval_run::run(&args.dataset, &args.split, &args.out, opts, &args.model)?;
        return Ok(super::Outcome::Done);
    }
    let cfg = EstimatesConfig {
        dataset: args.dataset,
        split: args.split,
        estimates: args.estimates,
        eval: opts,
        out: args.out,
    };
    let output = evaluate_estimates(&cfg)?;
    print!("{}", output.to_markdown());
    let out = |f: &str| cfg.out.join(f).display().to_string();
    match &output {
        EstimatesOutput::Report(_) => {
            println!("\nwrote {}", REPORT_FILES.map(out).join(", "));
        }
        EstimatesOutput::Comparison(comparison) => {
            let folders: Vec<String> = comparison.methods().iter().map(|m| out(&m.label)).collect();
            println!(
                "\nwrote {}; each method's report in {}",
                COMPARISON_FILES.map(out).join(", "),
                folders.join(", ")
            );
        }
    }
    Ok(super::Outcome::Done)
}
