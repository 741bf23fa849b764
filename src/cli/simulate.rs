//! `olivar simulate`.

use std::process::ExitCode;

/// Arguments of `olivar simulate`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar simulate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar simulate` is not implemented yet")
}
