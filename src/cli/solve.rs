//! `olivar solve`: solve a model file against a data file and write the solution JSON.

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use olivar::engine::Settings;
use olivar::lang::{self, Formulation};
use olivar::model;

use super::check::{parse_param, read_source, render};

/// Which formulation to solve.
#[derive(clap::ValueEnum, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum FormulationArg {
    /// Lets substituted (the paper's formulation).
    Inline,
    /// Lets as free variables with defining constraints (banded KKT). The default.
    #[default]
    Lifted,
}

/// Arguments of `olivar solve`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {
    /// The model file.
    #[arg(long)]
    pub model: PathBuf,
    /// The data file (JSON; see docs/formats.md).
    #[arg(long)]
    pub data: PathBuf,
    /// Formulation.
    #[arg(long, value_enum, default_value_t = FormulationArg::Lifted)]
    pub formulation: FormulationArg,
    /// Parameter values overriding the data file's, e.g. `--param N=30`.
    #[arg(long = "param", value_parser = parse_param)]
    pub params: Vec<(String, i64)>,
    /// Where to write the solution JSON (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Run `olivar solve`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let source = read_source(&args.model)?;
    let data = std::fs::read_to_string(&args.data)
        .with_context(|| format!("cannot read data file {}", args.data.display()))?;
    let params: HashMap<String, i64> = args.params.iter().cloned().collect();
    let formulation = match args.formulation {
        FormulationArg::Inline => Formulation::Inline,
        FormulationArg::Lifted => Formulation::Lifted,
    };
    let inst = match model::instantiate_files(&source, &data, &params, formulation) {
        Ok(i) => i,
        Err(model::Error::Lang(lang::Error::Diagnostics { file, diagnostics })) => {
            eprint!("{}", render(&diagnostics));
            eprintln!("{file}: {} error(s)", diagnostics.len());
            return Ok(ExitCode::FAILURE);
        }
        Err(e) => return Err(e.into()),
    };
    let report = model::solve(&inst, &Settings::default())?;
    let json = serde_json::to_string_pretty(&report)?;
    match &args.out {
        Some(p) => {
            std::fs::write(p, json + "\n")
                .with_context(|| format!("cannot write {}", p.display()))?;
            eprintln!(
                "{}: {} after {} iterations, objective {:.6e}; wrote {}",
                source.name,
                report.status,
                report.iterations,
                report.objective,
                p.display()
            );
        }
        None => println!("{json}"),
    }
    Ok(if report.status == "converged" {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
