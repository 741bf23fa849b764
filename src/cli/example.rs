//! `olivar example`.

use std::process::ExitCode;

/// Arguments of `olivar example`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {}

/// Run `olivar example`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let _ = args;
    anyhow::bail!("`olivar example` is not implemented yet")
}
