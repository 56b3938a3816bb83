//! `dprost demo`: sample data, carving, training and evaluation in one command.

use super::Outcome;
use clap::Args;
use dprost::evaluation::REPORT_MD;
use dprost::synth::default_demo_dir;
use dprost::train::{StopReason, TrainOptions};
use dprost::util::fs::absolute;
use dprost::util::signal::ctrlc_flag;
use dprost::workflow::demo::{
    default_demo_eval_dir, default_demo_run_dir, demo_config, run_demo, DemoOptions,
};
use std::path::PathBuf;

/// Arguments of `dprost demo`. Every folder is relative to the working folder.
#[derive(Args)]
pub struct DemoArgs {
    /// Override a key of the built-in demo config, e.g. `--set optim.epochs=5` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// The demo dataset (made there when missing; its references go to DIR/references).
    #[arg(long, value_name = "DIR", default_value_os_t = default_demo_dir())]
    data: PathBuf,
    /// The training run folder (one demo at a time trains in it).
    #[arg(long, value_name = "DIR", default_value_os_t = default_demo_run_dir())]
    run_dir: PathBuf,
    /// Where the evaluation goes (results CSV, report.md, recall and 6D detection AP curves, pictures/).
    #[arg(long, value_name = "DIR", default_value_os_t = default_demo_eval_dir())]
    out: PathBuf,
    /// Number of test images drawn.
    #[arg(long, default_value_t = 8)]
    pictures: usize,
    /// Crops per forward pass of the evaluation (1 to 4096; a smaller one fits a GPU that runs out of
    /// memory).
    #[arg(long, default_value_t = 16)]
    batch_size: usize,
    /// The device that trains and evaluates: cpu or cuda:N (overrides run.device; CUDA needs a build with
    /// --features cuda).
    #[arg(long)]
    device: Option<String>,
}

/// A `--set` override of a path key, quoted as a JSON string.
fn path_override(key: &str, path: &std::path::Path) -> anyhow::Result<String> {
    Ok(format!("{key}={}", serde_json::to_string(&absolute(path)?)?))
}

/// Runs `dprost demo`: exits 0 when it evaluated, 130 when Ctrl-C stopped the training (saying that the same
/// command, flags included, continues it).
pub fn run(args: DemoArgs) -> anyhow::Result<Outcome> {
    let mut sets = vec![
        path_override("data.root", &args.data)?,
        path_override("data.reference_dir", &args.data.join("references"))?,
        path_override("run.dir", &args.run_dir)?,
    ];
    sets.extend(args.set.iter().cloned());
    if let Some(d) = &args.device {
        // Opened here first, so that an error names the flag given rather than the config key it sets.
        dprost::backend::device_named(d, "--device")?;
        sets.push(format!("run.device={d}"));
    }
    let config = demo_config(&sets)?;
    let epochs = config.optim.epochs;
    let opts = DemoOptions {
        config,
        out: args.out.clone(),
        pictures: args.pictures,
        batch_size: args.batch_size,
        train: TrainOptions { stop: ctrlc_flag()?, ..TrainOptions::default() },
        command: super::command_line(),
    };
    let summary = run_demo(&opts)?;
    match &summary.training {
        Some(t) if t.stopped == StopReason::Finished => {
            println!(
                "trained in {:.0} s ({} epochs, {:.1} samples/s)",
                t.wall_s, t.epochs_done, t.samples_per_s
            )
        }
        Some(t) => println!(
            "training stopped by Ctrl-C after step {} ({} of {epochs} epochs done, {:.0} s in this run); the \
             checkpoint is kept in {}: the same command (`{}`) continues it",
            t.steps,
            t.epochs_done,
            t.wall_s,
            summary.run_dir.display(),
            opts.command
        ),
        None => println!("reused the finished run in {}", summary.run_dir.display()),
    }
    let Some(eval) = &summary.eval else {
        return Ok(Outcome::Interrupted);
    };
    println!("\n{}", eval.report.table());
    println!("BOP19 average recall (%):\n\n{}", eval.report.bop19_table());
    if let Some(table) = eval.report.bop24_table() {
        println!("BOP'24 6D detection, mean average precision (%):\n\n{table}");
    }
    println!("{}", eval.run.to_markdown());
    println!("data: {}", summary.data.display());
    println!("run: {}", summary.run_dir.display());
    println!("report: {}", args.out.join(REPORT_MD).display());
    super::eval_run::print_curve_files(&args.out);
    if let Some(index) = &eval.pictures {
        println!("pictures: {}", index.display());
    }
    Ok(Outcome::Done)
}
