//! `olivar map`.

use std::process::ExitCode;

/// Arguments of `olivar map`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar map`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar map` is not implemented yet")
}
