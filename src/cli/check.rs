//! `olivar check`.

use std::process::ExitCode;

/// Arguments of `olivar check`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar check`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar check` is not implemented yet")
}
