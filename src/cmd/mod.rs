//! One module per subcommand; each turns its arguments into library calls.

pub mod carve;
pub mod demo;
pub mod eval;
pub mod eval_run;
pub mod import;
pub mod predict;
pub mod synth;
pub mod train;

use tracing_subscriber::EnvFilter;

/// Sets up `tracing` at the level `-v` asks for (warn by default); `RUST_LOG` overrides it.
pub fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new(format!("dprost={level},{level}")));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(dprost::util::progress::LogWriter)
        .with_target(false)
        .init();
}
