//! The `dprost` command line: a thin layer that parses arguments and calls the library.

mod cmd;

use clap::{Parser, Subcommand};

/// DProST 6D object pose estimation on BOP datasets.
#[derive(Parser)]
#[command(name = "dprost", version, about, propagate_version = true)]
struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// CPU threads for the computation [default: every core, or RAYON_NUM_THREADS]; results do not depend
    /// on it.
    #[arg(long, global = true, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job end to end on the bundled synthetic data: make it, carve, train, evaluate.
    Demo(cmd::demo::DemoArgs),
    /// Write a synthetic BOP dataset (or, with --make-objects, the procedural objects).
    Synth(cmd::synth::SynthArgs),
    /// Space-carve reference features (RGB + mask voxel volumes) of objects from posed training views.
    Carve(cmd::carve::CarveArgs),
    /// Train the DProST cascade from a config (see configs/), resumable, with checkpoints and metrics.
    Train(cmd::train::TrainArgs),
    /// Score BOP19 results CSVs (several side by side) or a trained model by ADD(-S), Proj2D and AUC.
    Eval(cmd::eval::EvalArgs),
    /// Poses of the boxed objects in your own images (a file, a folder or a list) from a trained run.
    Predict(cmd::predict::PredictArgs),
    /// Import the authors' released checkpoint (--official FILE.pth) as a run folder under their conventions.
    Import(cmd::import::ImportArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::try_parse().unwrap_or_else(|err| cmd::eval_run::with_run_only_tip(err).exit());
    dprost::util::threads::candle_ops_on_the_calling_thread();
    if let Some(n) = cli.threads {
        cmd::set_threads(n.into());
    }
    cmd::init_logging(cli.verbose);
    let result = match cli.command {
        Command::Demo(args) => cmd::demo::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Carve(args) => cmd::carve::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Import(args) => cmd::import::run(args),
        Command::Predict(args) => cmd::predict::run(args),
    };
    match result {
        Ok(outcome) => std::process::ExitCode::from(outcome.exit_code()),
        Err(err) => {
            eprintln!("error: {}", error_chain(&err));
            std::process::ExitCode::from(cmd::exit_code(&err))
        }
    }
}

/// The error and its causes on one line, skipping a cause whose text the message already contains.
fn error_chain(err: &anyhow::Error) -> String {
    let mut text = err.to_string();
    for cause in err.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}
