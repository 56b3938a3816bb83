//! `dprost train --config FILE [--set key=value …] [--resume RUN_DIR] [--device cpu|cuda:N]`.

use super::{count, Outcome};
use anyhow::Context;
use clap::Args;
use dprost::backend::device_named;
use dprost::config::{default_run_dir, named_by_set_flag, set_flag_for, ConfigSource, TrainConfig};
use dprost::data::SymmetricSet;
use dprost::run::run_dir::{RunDir, StageScore};
use dprost::train::{train_in, Existing, Scores, StopReason, TrainOptions, TrainSummary};
use dprost::util::signal::ctrlc_flag;
use std::path::PathBuf;

/// Arguments of `dprost train`.
#[derive(Args)]
pub struct TrainArgs {
    /// The training config (JSON, see configs/); unknown keys are errors.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Override a config key, e.g. `--set optim.lr=3e-4` (repeatable; the value is JSON, else a string).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Continue the run in RUN_DIR from its `last` checkpoint, exactly where it stopped.
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// The device: cpu or cuda:N (overrides run.device; CUDA needs a build with --features cuda).
    #[arg(long)]
    device: Option<String>,
    /// Stop with a checkpoint once the run has taken this many optimizer steps (resume to continue).
    #[arg(long, value_name = "N")]
    max_steps: Option<u64>,
}

/// Runs `dprost train`: exits 0 when the run finished or stopped at `--max-steps`, 130 after Ctrl-C.
pub fn run(args: TrainArgs) -> anyhow::Result<Outcome> {
    let mut sets = args.set.clone();
    // The device is opened once before the run folder is locked or any data read, so that one this build
    // or machine lacks is refused at once, naming where it was given.
    if let Some(d) = &args.device {
        device_named(d, "--device")?;
        sets.push(format!("run.device={d}"));
    }
    let (dir, config, existing) = match &args.resume {
        Some(dir) => {
            let config = match &args.config {
                Some(file) => TrainConfig::load(file, &sets)?,
                None => {
                    let (run, stored) = RunDir::open(dir).context("--resume")?;
                    let source = ConfigSource::Stored { config: &stored, file: &run.config_path() };
                    TrainConfig::from_source(source, &sets)?
                }
            };
            (dir.clone(), config, Existing::Continue)
        }
        None => {
            let file = args.config.as_deref().context("--config FILE is required without --resume")?;
            let config = TrainConfig::load(file, &sets)?;
            let dir = config.run.dir.clone().unwrap_or_else(|| default_run_dir(file));
            (dir, config, Existing::Refuse)
        }
    };
    if args.device.is_none() {
        let given = set_flag_for("run.device", &args.set).unwrap_or_else(|| "config key `run.device`".into());
        device_named(&config.run.device, &given)?;
    }
    let opts = TrainOptions { stop: ctrlc_flag()?, max_steps: args.max_steps, ..TrainOptions::default() };
    // What reads the config later (opening the data) names a key that a --set gave by that flag.
    let trained = train_in(&dir, &config, existing, &opts).map_err(|e| named_by_set_flag(e, &args.set))?;
    print_summary(&trained.summary, &trained.run, &config);
    Ok(if trained.summary.stopped == StopReason::Interrupted { Outcome::Interrupted } else { Outcome::Done })
}

/// Where in its epoch a run that stopped early stopped (without the epoch's length where the summary does
/// not know it); `None` for a finished run or one that stopped between epochs.
fn where_it_stopped(s: &TrainSummary) -> Option<String> {
    if s.stopped == StopReason::Finished || s.epoch_batches == 0 {
        return None;
    }
    let epoch = s.epochs_done + 1;
    Some(if s.batches_per_epoch == 0 {
        format!("stopped after step {}, batch {} of epoch {epoch}", s.steps, s.epoch_batches)
    } else if s.epoch_batches >= s.batches_per_epoch {
        format!(
            "stopped after step {}, the last batch of epoch {epoch}: its end-of-epoch work (validation, `best`) \
             runs on --resume",
            s.steps
        )
    } else {
        format!(
            "stopped after step {}, batch {} of epoch {epoch}'s {}",
            s.steps, s.epoch_batches, s.batches_per_epoch
        )
    })
}

/// The files of `run` that hold something, for the summary's last line, with when `metrics.jsonl` starts
/// when it has no line yet.
fn what_it_wrote(run: &RunDir, log_every: usize) -> String {
    let metrics = std::fs::metadata(run.metrics_path()).is_ok_and(|m| m.len() > 0);
    let files: Vec<&str> = [
        (run.has_checkpoint(), "checkpoints"),
        (metrics, "metrics.jsonl"),
        (run.plot_path().is_file(), "loss.png"),
        (run.summary_path().is_file(), "summary.json"),
    ]
    .into_iter()
    .filter_map(|(held, name)| held.then_some(name))
    .collect();
    let listed = match files.split_last() {
        Some((last, [])) => last.to_string(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => "nothing".to_string(),
    };
    let note = if metrics {
        String::new()
    } else {
        format!(" (metrics.jsonl and loss.png start at step {log_every}, run.log_every)")
    };
    format!("{listed} in {}{note}", run.root().display())
}

fn print_summary(s: &TrainSummary, run: &RunDir, config: &TrainConfig) {
    let settings = &config.run;
    let kept = if run.has_checkpoint() {
        format!("checkpoint at step {}; continue with --resume", s.steps)
    } else {
        "no checkpoint yet: the same command starts the run again".to_string()
    };
    let how = match s.stopped {
        StopReason::Finished => "finished".to_string(),
        StopReason::Interrupted => format!("interrupted ({kept})"),
        StopReason::MaxSteps => format!("stopped at --max-steps ({kept})"),
    };
    let epochs = count(s.epochs_done as u64, "epoch");
    let epochs = if s.stopped == StopReason::Finished { epochs } else { format!("{epochs} done") };
    println!("training {how}: {epochs}, {}, {:.0} s", count(s.steps, "step"), s.wall_s);
    if let Some(line) = where_it_stopped(s) {
        println!("{line}");
    }
    println!(
        "throughput {:.2} samples/s, {:.1} % of it waiting for data",
        s.samples_per_s,
        100.0 * s.data_wait_share
    );
    if let Some(hint) = dprost::train::data_wait_hint(s.data_wait_share, settings.workers) {
        println!("{hint}");
    }
    for (i, l) in s.last_loss.iter().enumerate() {
        println!("stage {} loss: GM {:.4} GD {:.4}", i + 1, l.gm, l.gd);
    }
    if let Some(scores) = &s.last_validation {
        print_scores("validation", scores);
    }
    if let Some(scores) = &s.test {
        print_scores("test (best)", scores);
    }
    if let Some(set) = s.symmetric.as_ref().filter(|_| s.last_validation.is_some() || s.test.is_some()) {
        print_symmetric(set);
    }
    if let (Some(_), Some(split)) = (&s.test, &config.validation.test_split) {
        println!(
            "the test table again: dprost eval --run {} --slot best --dataset {} --split {split} --as-validation \
             --out {}-test",
            run.root().display(),
            config.data.root.display(),
            run.root().display()
        );
    }
    println!("{}", what_it_wrote(run, settings.log_every));
}

/// Prints which objects the validation code's tables scored as symmetric, and where that set comes from.
pub(super) fn print_symmetric(set: &SymmetricSet) {
    let ids: Vec<String> = set.objects.iter().map(u32::to_string).collect();
    let ids = if ids.is_empty() { "none".to_string() } else { ids.join(", ") };
    println!("symmetric objects (ADD-S, symmetry-aware RE and TE), from {}: {ids}", set.source);
}

/// Prints the validation code's `scores` (the initial pose's, then each stage's) as a table headed `title`.
pub(super) fn print_scores(title: &str, (initial, stages): &Scores) {
    println!("{title:<11} {:>11} {:>10} {:>9} {:>9}", "ADD(-S)@.1d", "Proj2D@5px", "RE (deg)", "TE (mm)");
    let row = |name: String, v: &StageScore| {
        println!(
            "{name:<11} {:>10.1}% {:>9.1}% {:>9.2} {:>9.1}",
            100.0 * v.add_01d,
            100.0 * v.proj2d_5px,
            v.re_deg,
            v.te_mm
        )
    };
    row("initial".into(), initial);
    for (i, v) in stages.iter().enumerate() {
        row(format!("stage {}", i + 1), v);
    }
}
