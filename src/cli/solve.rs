//! `olivar solve`: solve a model file against a data file and write the solution JSON.

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use olivar::engine::{HessianMode, IterationInfo, ObserverAction, Settings};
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

/// Which Hessian the Newton-KKT steps use.
#[derive(clap::ValueEnum, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum HessianArg {
    /// Gauss-Newton, switching to the exact Hessian when it converges slowly (the default).
    #[default]
    Auto,
    /// Gauss-Newton throughout.
    GaussNewton,
    /// The exact Lagrangian Hessian throughout.
    Exact,
    /// Gauss-Newton with a limited-memory secant (quasi-Newton) correction throughout.
    QuasiNewton,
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
    /// Maximum SQP iterations (engine default 50).
    #[arg(long)]
    pub max_iterations: Option<usize>,
    /// Tolerance on the scaled stationarity (engine default 1e-8).
    #[arg(long)]
    pub tolerance: Option<f64>,
    /// Tolerance on the constraint residuals, in the rows' units (engine default 1e-10).
    #[arg(long)]
    pub feasibility_tolerance: Option<f64>,
    /// Hessian of the Newton-KKT steps.
    #[arg(long, value_enum, default_value_t = HessianArg::Auto)]
    pub hessian: HessianArg,
    /// Print the iteration log to standard error (iteration, objective, violation,
    /// stationarity, step, factorisations).
    #[arg(long)]
    pub log: bool,
    /// Skip the statistics (variance factor, redundancy numbers, w-tests): the bare solve.
    #[arg(long)]
    pub no_statistics: bool,
    /// Memory, in GB, that the selected inversion behind the redundancy numbers and w-tests
    /// may take (about 16 bytes per factor entry); beyond it they are not computed and the
    /// report says why.
    #[arg(long, value_name = "GB", default_value_t = 1.6,
          value_parser = super::adjust::statistics_memory)]
    pub statistics_memory: f64,
}

impl Args {
    /// The engine settings these arguments ask for (validated by the engine).
    pub fn settings(&self) -> Settings {
        let d = Settings::default();
        Settings {
            max_iterations: self.max_iterations.unwrap_or(d.max_iterations),
            stationarity_tol: self.tolerance.unwrap_or(d.stationarity_tol),
            feasibility_tol: self.feasibility_tolerance.unwrap_or(d.feasibility_tol),
            hessian: match self.hessian {
                HessianArg::Auto => HessianMode::Auto,
                HessianArg::GaussNewton => HessianMode::GaussNewton,
                HessianArg::Exact => HessianMode::Exact,
                HessianArg::QuasiNewton => HessianMode::QuasiNewton,
            },
            statistics: !self.no_statistics,
            selected_inverse_max_entries: super::adjust::selected_inverse_entries(
                self.statistics_memory,
            ),
            ..d
        }
    }
}

/// One line of the iteration log.
fn log_line(i: &IterationInfo) -> String {
    format!(
        "{:>4}  {:>13.6e}  {:>10.3e}  {:>10.3e}  {:>8.2e}  {:>10.3e}  {:>5}",
        i.iteration,
        i.objective,
        i.constraint_violation,
        i.stationarity,
        i.step_length,
        i.step_norm,
        i.factorizations
    )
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
    let settings = args.settings();
    if args.log {
        eprintln!(
            "{:>4}  {:>13}  {:>10}  {:>10}  {:>8}  {:>10}  {:>5}",
            "iter", "objective", "violation", "stationary", "alpha", "step", "facts"
        );
    }
    let log = args.log;
    let report = model::solve_with_observer(&inst, &settings, |i| {
        if log {
            eprintln!("{}", log_line(i));
        }
        ObserverAction::Continue
    })?;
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
    if let Some(why) = report
        .statistics
        .as_ref()
        .and_then(|s| s.not_computed.as_ref())
    {
        let hint = if why.contains("selected_inverse_max_entries") {
            " (raise --statistics-memory to compute them)"
        } else {
            ""
        };
        eprintln!("{}: {why}{hint}", source.name);
    }
    if let Some(detail) = &report.status_detail {
        eprintln!("{}: {}: {detail}", source.name, report.status);
    }
    Ok(if report.status == olivar::model::ReportStatus::Converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
