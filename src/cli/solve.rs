//! `olivar solve`.

use std::process::ExitCode;

/// Arguments of `olivar solve`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar solve`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar solve` is not implemented yet")
}
