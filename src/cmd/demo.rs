//! `dprost demo`: sample data, carving, training and evaluation in one command.

use clap::Args;
use dprost::train::signal::ctrlc_flag;
use dprost::train::TrainOptions;
use dprost::workflow::demo::{demo_config, run_demo, DemoOptions};
use std::path::PathBuf;

/// Arguments of `dprost demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Override a key of the built-in demo config, e.g. `--set optim.epochs=5` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Where the evaluation goes (results CSV, report.md, pictures/).
    #[arg(long, default_value = "runs/demo-eval")]
    out: PathBuf,
    /// Number of test images drawn.
    #[arg(long, default_value_t = 8)]
    pictures: usize,
}

/// Runs `dprost demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let config = demo_config(&args.set)?;
    let opts = DemoOptions {
        config,
        out: args.out.clone(),
        pictures: args.pictures,
        train: TrainOptions { stop: ctrlc_flag()?, ..TrainOptions::default() },
    };
    let summary = run_demo(&opts)?;
    if let Some(t) = &summary.training {
        println!("trained in {:.0} s ({} epochs, {:.1} samples/s)", t.wall_s, t.epochs_done, t.samples_per_s);
    } else {
        println!("reused the finished run in {}", summary.run_dir.display());
    }
    println!("\n{}", summary.eval.report.table());
    println!("{}", summary.eval.run.to_markdown());
    let data = summary.data.canonicalize().unwrap_or_else(|_| summary.data.clone());
    println!("data: {}", data.display());
    println!("run: {}", summary.run_dir.display());
    println!("report: {}", args.out.join("report.md").display());
    if let Some(index) = &summary.eval.pictures {
        println!("pictures: {}", index.display());
    }
    Ok(())
}
