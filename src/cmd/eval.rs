//! `dprost eval`: score pose estimates (issue 2), later also trained models (issue 6).

use clap::Args;

/// Arguments of `dprost eval`.
#[derive(Args)]
pub struct EvalArgs {}

/// Runs `dprost eval`.
pub fn run(_args: EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("dprost eval is being written")
}
