//! `olivar kkt`: write a problem's KKT systems (at the start and at the solution) as Matrix
//! Market files, for timing other solvers on exactly olivar's systems (docs/kkt-bench.md).
//!
//! Sources: a model file with its data, a synthetic horizontal corridor, or a measurement
//! set's stage-1 (turned horizontal) corridor. For horizontal corridors the Appendix A.1
//! reduced 4N+1 Newton system is written as well.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::ValueEnum;
use olivar::engine::{self, KktForm, KktSystem, Problem, UnknownKind};
use olivar::grove::{
    self, AdjustSettings, CorridorObs, Formulation, MeasurementSet, Point, corridor, reduced,
    reduced_system, reduced_unknown_names, solve_reduced,
};
use olivar::io::mtx;
use olivar::lang;
use olivar::model;

use super::check::{parse_param, read_source, render};
use super::solve::FormulationArg;

/// Which KKT form to write.
#[derive(clap::ValueEnum, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum FormArg {
    /// `[[W, J^T], [J, 0]]` in (measured, free, multipliers).
    #[default]
    Full,
    /// The measured block eliminated: `[[0, J_f^T], [J_f, -J_m V J_m^T]]` in (free,
    /// multipliers).
    Reduced,
    /// The multipliers eliminated as well: the normal matrix in the free variables.
    Normal,
}

/// Which stage-1 corridor of a measurement set.
#[derive(clap::ValueEnum, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum SideArg {
    /// The rows' first trees (lines 0 and 1).
    #[default]
    Bottom,
    /// The rows' last trees.
    Top,
}

/// Arguments of `olivar kkt`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {
    /// A model file (with --data).
    #[arg(long, value_name = "M.lsq", conflicts_with_all = ["measurements", "cells"])]
    pub model: Option<PathBuf>,
    /// The model's data file (JSON; see docs/formats.md).
    #[arg(long, value_name = "D.json", requires = "model")]
    pub data: Option<PathBuf>,
    /// Parameter values overriding the data file's, e.g. `--param N=30`.
    #[arg(long = "param", value_parser = parse_param, requires = "model")]
    pub params: Vec<(String, i64)>,
    /// A measurement set (with --corners and --side): its stage-1 horizontal corridor.
    #[arg(
        long,
        value_name = "M.json",
        conflicts_with = "cells",
        requires = "corners"
    )]
    pub measurements: Option<PathBuf>,
    /// The four surveyed corner trees (the corners file of `olivar map`).
    #[arg(long, value_name = "C.json", requires = "measurements")]
    pub corners: Option<PathBuf>,
    /// Which stage-1 corridor of the measurement set.
    #[arg(long, value_enum, default_value_t = SideArg::Bottom)]
    pub side: SideArg,
    /// A synthetic horizontal corridor of this many cells (seeded, as `olivar corridor`).
    #[arg(long)]
    pub cells: Option<usize>,
    /// Seed of the synthetic corridor.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Formulation (lets or corridor states lifted as free variables, or inlined).
    #[arg(long, value_enum, default_value_t = FormulationArg::Lifted)]
    pub formulation: FormulationArg,
    /// KKT form.
    #[arg(long, value_enum, default_value_t = FormArg::Full)]
    pub form: FormArg,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// A synthetic corridor's size limit (as `olivar corridor`).
const MAX_CELLS: usize = 1_000_000;
/// Largest corridor whose dense 4N+1 system is written (its file lists (4N+1)^2 entries:
/// 2000 cells, 6.4e7 entries, about 2 GB of text).
const REDUCED_MAX_CELLS: usize = 1000;

/// Run `olivar kkt`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let form = match args.form {
        FormArg::Full => KktForm::Full,
        FormArg::Reduced => KktForm::Reduced,
        FormArg::Normal => KktForm::Normal,
    };
    let (problem, label, horizontal) = source(args)?;
    make_out_dir(&args.out)?;
    let settings = engine::Settings {
        statistics: false,
        ..engine::Settings::default()
    };
    let sol = engine::solve(&problem, &settings).context("solving the problem")?;
    println!(
        "{label}: {} after {} iterations ({} variables, {} constraint rows)",
        sol.status,
        sol.iterations,
        problem.num_vars(),
        problem.num_constraints()
    );
    if problem.has_inequalities() {
        println!(
            "note: the {} inequality rows are not part of the KKT files (equality system only)",
            problem.num_inequalities()
        );
    }
    let version = env!("CARGO_PKG_VERSION");
    let form_name = value_name(args.form);
    let header = |at: &str, sys: &KktSystem| {
        vec![
            format!("olivar {version} kkt: {label}"),
            format!(
                "{form_name} Gauss-Newton KKT form at the {at}, dimension {}; unknowns in names.csv; \
                 |c|_inf = {:e}",
                sys.dim, sys.constraint_violation
            ),
        ]
    };
    let mut written = Vec::new();
    for (at, values) in [
        ("start", engine::start_values(&problem)),
        ("solution", sol.values.clone()),
    ] {
        let sys = engine::kkt_system(&problem, &values, form)
            .with_context(|| format!("assembling the {form_name} KKT system at the {at}"))?;
        let k = args.out.join(format!("kkt_{at}.mtx"));
        mtx::write_symmetric(&k, sys.dim, &sys.upper, &header(at, &sys))?;
        let r = args.out.join(format!("rhs_{at}.mtx"));
        mtx::write_vector(&r, &sys.rhs, &header(at, &sys))?;
        println!(
            "  {at:<8} dimension {:>8}, {:>9} stored entries (lower triangle), |c|_inf {:.2e}",
            sys.dim,
            sys.upper.len(),
            sys.constraint_violation
        );
        written.extend([k, r]);
        if at == "start" {
            let n = args.out.join("names.csv");
            write_names(&n, &sys)?;
            written.push(n);
        }
    }
    if let Some((obs, p0, pn)) = horizontal {
        written.extend(write_reduced(&args.out, &obs, p0, pn, &label)?);
    }
    for w in &written {
        println!("wrote {}", w.display());
    }
    Ok(if sol.converged() {
        ExitCode::SUCCESS
    } else {
        eprintln!("the solve did not converge: the solution files hold its last iterate");
        ExitCode::FAILURE
    })
}

/// A horizontal corridor's measurements with its known ends.
type Horizontal = (CorridorObs, Point, Point);

/// The problem to export, a label for it, and the corridor for the 4N+1 system.
fn source(args: &Args) -> anyhow::Result<(Problem, String, Option<Horizontal>)> {
    let formulation = args.formulation;
    let corridor_problem = |obs: &CorridorObs, p0, pn| {
        let f = match formulation {
            FormulationArg::Lifted => Formulation::Lifted,
            FormulationArg::Inline => Formulation::Inline,
        };
        corridor::horizontal(obs, p0, pn, f).map(|cp| cp.problem)
    };
    let fname = value_name(formulation);
    if let Some(model_path) = &args.model {
        let Some(data_path) = &args.data else {
            bail!("--model needs --data");
        };
        let src = read_source(model_path)?;
        let data = std::fs::read_to_string(data_path)
            .with_context(|| format!("cannot read data file {}", data_path.display()))?;
        let params: HashMap<String, i64> = args.params.iter().cloned().collect();
        let f = match formulation {
            FormulationArg::Inline => lang::Formulation::Inline,
            FormulationArg::Lifted => lang::Formulation::Lifted,
        };
        let inst = match model::instantiate_files(&src, &data, &params, f) {
            Ok(i) => i,
            Err(model::Error::Lang(lang::Error::Diagnostics { file, diagnostics })) => {
                eprint!("{}", render(&diagnostics));
                bail!("{file}: {} error(s)", diagnostics.len());
            }
            Err(e) => return Err(e.into()),
        };
        let label = format!(
            "model {} with {} ({fname})",
            model_path.display(),
            data_path.display()
        );
        return Ok((inst.problem, label, None));
    }
    if let Some(cells) = args.cells {
        anyhow::ensure!(
            (1..=MAX_CELLS).contains(&cells),
            "--cells must be between 1 and {MAX_CELLS} (got {cells})"
        );
        let (obs, p0, pn) = grove::synth::noisy_corridor(cells, args.seed)
            .with_context(|| format!("generating a corridor of {cells} cells"))?;
        let p = corridor_problem(&obs, p0, pn)?;
        let label = format!(
            "synthetic horizontal corridor, {cells} cells, seed {} ({fname})",
            args.seed
        );
        return Ok((p, label, Some((obs, p0, pn))));
    }
    let (Some(mpath), Some(cpath)) = (&args.measurements, &args.corners) else {
        bail!("give a problem: --model M --data D, --cells N, or --measurements M --corners C");
    };
    let text =
        std::fs::read_to_string(mpath).with_context(|| format!("reading {}", mpath.display()))?;
    let mut ms =
        MeasurementSet::from_json(&text).with_context(|| format!("parsing {}", mpath.display()))?;
    let corners = olivar::io::read_corners_for(cpath, Some((ms.rows, ms.trees_per_row)))
        .with_context(|| format!("corners file {}", cpath.display()))?;
    grove::validate(&mut ms, &AdjustSettings::default().floor)
        .with_context(|| format!("measurement set {}", mpath.display()))?;
    let side = match args.side {
        SideArg::Bottom => grove::stages::ExtremalPair::Bottom,
        SideArg::Top => grove::stages::ExtremalPair::Top,
    };
    let (obs, p0, pn) = grove::stages::stage1_corridor(&ms, &corners.trees, side)
        .with_context(|| format!("the stage-1 corridor of {}", mpath.display()))?;
    let p = corridor_problem(&obs, p0, pn)?;
    let label = format!(
        "stage-1 {} corridor of {} ({} cells, {fname})",
        value_name(args.side),
        mpath.display(),
        obs.cells.len()
    );
    Ok((p, label, Some((obs, p0, pn))))
}

/// Create the output directory, with an error naming it.
pub(crate) fn make_out_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the output directory {}", dir.display()))?;
    let probe = dir.join(".olivar-write-test");
    std::fs::write(&probe, b"")
        .with_context(|| format!("the output directory {} is not writable", dir.display()))?;
    std::fs::remove_file(&probe).ok();
    Ok(())
}

/// `names.csv`: one line per unknown (1-based index as in the .mtx files).
fn write_names(path: &Path, sys: &KktSystem) -> anyhow::Result<()> {
    let mut w =
        csv::Writer::from_path(path).with_context(|| format!("cannot write {}", path.display()))?;
    w.write_record(["index", "kind", "name", "row"])?;
    for (i, u) in sys.unknowns.iter().enumerate() {
        let kind = match u.kind {
            UnknownKind::Measured => "measured",
            UnknownKind::Free => "free",
            UnknownKind::Multiplier => "multiplier",
        };
        w.write_record([
            (i + 1).to_string(),
            kind.to_string(),
            u.name.clone(),
            u.row.to_string(),
        ])?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The Appendix A.1 reduced 4N+1 system at the start and at its solution.
fn write_reduced(
    dir: &Path,
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    label: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    let cells = obs.cells.len();
    if cells > REDUCED_MAX_CELLS {
        println!(
            "reduced 4N+1 system not written: {cells} cells, above {REDUCED_MAX_CELLS} \
             (its dense file would list {} entries)",
            (4 * cells + 1).pow(2)
        );
        return Ok(Vec::new());
    }
    let settings = reduced::Settings::default();
    let sol = solve_reduced(obs, p0, pn, &settings)?;
    println!(
        "reduced 4N+1: {} after {} iterations",
        sol.status, sol.iterations
    );
    let version = env!("CARGO_PKG_VERSION");
    let mut out = Vec::new();
    for (at, point) in [("start", None), ("solution", Some(&sol.unknowns[..]))] {
        let sys = reduced_system(obs, p0, pn, &settings, point)?;
        let comments = vec![
            format!("olivar {version} kkt: {label}"),
            format!(
                "Appendix A.1 reduced Newton system (Jacobian of the 4N+1 stationarity residuals, \
                 unsymmetric) at the {at}; unknowns in reduced4n1_names.csv; residual {:e}",
                sys.residual
            ),
        ];
        let n = sys.dim;
        let entries: Vec<(usize, usize, f64)> = (0..n)
            .flat_map(|j| (0..n).map(move |i| (i, j)))
            .map(|(i, j)| (i, j, sys.jacobian[j * n + i]))
            .filter(|e| e.2 != 0.0)
            .collect();
        let k = dir.join(format!("reduced4n1_{at}.mtx"));
        mtx::write_general(&k, (n, n), &entries, &comments)?;
        let r = dir.join(format!("reduced4n1_rhs_{at}.mtx"));
        mtx::write_vector(&r, &sys.rhs, &comments)?;
        println!(
            "  {at:<8} dimension {n:>8}, {:>9} stored entries (general), residual {:.2e}",
            entries.len(),
            sys.residual
        );
        out.extend([k, r]);
    }
    let names = dir.join("reduced4n1_names.csv");
    let mut w = csv::Writer::from_path(&names)
        .with_context(|| format!("cannot write {}", names.display()))?;
    w.write_record(["index", "name"])?;
    for (i, name) in reduced_unknown_names(cells).iter().enumerate() {
        w.write_record([(i + 1).to_string(), name.clone()])?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", names.display()))?;
    out.push(names);
    Ok(out)
}

/// A flag value's name as the command line spells it (`full`, `lifted`, ...).
fn value_name(v: impl ValueEnum) -> String {
    v.to_possible_value()
        .map_or_else(String::new, |p| p.get_name().to_string())
}
