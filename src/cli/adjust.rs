//! `olivar adjust`.

use std::process::ExitCode;

/// Arguments of `olivar adjust`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar adjust`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar adjust` is not implemented yet")
}
