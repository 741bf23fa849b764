//! `olivar adjust`: a measurement set and the four surveyed corners to a tree map.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use olivar::grove::{
    self, AdjustSettings, Adjustment, FLOORED_LISTED, MeasurementSet, MethodResult, TreeId,
    TreeMap, ValidationReport, VarianceFloor, error_ellipse, sigmas,
};

/// Which adjustment to run.
#[derive(clap::ValueEnum, Debug, Default, Clone, Copy, PartialEq, Eq)]
pub enum MethodArg {
    /// The paper's two-stage pipeline (horizontal, vertical, fusion).
    TwoStage,
    /// One whole-grove adjustment (default).
    #[default]
    Global,
    /// Both, side by side.
    Both,
}

/// Solver of the two-stage method's stage 1.
#[derive(clap::ValueEnum, Debug, Default, Clone, Copy, PartialEq, Eq)]
pub enum Stage1SolverArg {
    /// The engine's sparse KKT solve (default): positions, covariances and w-tests.
    #[default]
    Kkt,
    /// The Appendix A.1 reduced 4N+1 system: positions and corrections only (no stage-1
    /// covariances or w-tests); falls back to kkt, with a note, when it does not converge.
    Reduced,
}

impl Stage1SolverArg {
    /// The library's choice.
    pub fn solver(self) -> grove::Stage1Solver {
        match self {
            Self::Kkt => grove::Stage1Solver::Kkt,
            Self::Reduced => grove::Stage1Solver::Reduced,
        }
    }
}

/// The stage-1 solver of `--stage1-solver`, refused with a method that has no stage 1.
pub fn stage1_solver(
    arg: Option<Stage1SolverArg>,
    method: grove::Method,
) -> anyhow::Result<grove::Stage1Solver> {
    match (arg, method) {
        (Some(_), grove::Method::Global) => anyhow::bail!(
            "--stage1-solver applies to the two-stage method (--method two-stage or both); \
             the global method has no stage 1"
        ),
        (arg, _) => Ok(arg.unwrap_or_default().solver()),
    }
}

/// How the two-stage method's stage 2 takes each corridor's four end trees.
#[derive(clap::ValueEnum, Debug, Default, Clone, Copy, PartialEq, Eq)]
pub enum Stage2EndsArg {
    /// Held at stage 1's estimates (the paper's, default); long corridors can buckle.
    #[default]
    Fixed,
    /// Observed at stage 1's estimates with stage 1's covariances (corners held).
    Measured,
}

impl Stage2EndsArg {
    /// The library's choice.
    pub fn ends(self) -> grove::Stage2Ends {
        match self {
            Self::Fixed => grove::Stage2Ends::Fixed,
            Self::Measured => grove::Stage2Ends::Measured,
        }
    }
}

/// The stage-2 end treatment of `--stage2-ends`, refused with a method that has no stage 2.
pub fn stage2_ends(
    arg: Option<Stage2EndsArg>,
    method: grove::Method,
) -> anyhow::Result<grove::Stage2Ends> {
    match (arg, method) {
        (Some(_), grove::Method::Global) => anyhow::bail!(
            "--stage2-ends applies to the two-stage method (--method two-stage or both); \
             the global method has no stage 2"
        ),
        (arg, _) => Ok(arg.unwrap_or_default().ends()),
    }
}

/// The report line saying how stage 2 took its ends (two-stage method only).
pub fn stage2_ends_text(ends: grove::Stage2Ends) -> &'static str {
    match ends {
        grove::Stage2Ends::Fixed => "fixed at stage 1's estimates (the paper's)",
        grove::Stage2Ends::Measured => {
            "measured: stage 1's estimates with their covariances (corners held)"
        }
    }
}

/// Arguments of `olivar adjust`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {
    /// Measurement set (JSON; see docs/formats.md).
    #[arg(long, value_name = "M.json")]
    pub measurements: PathBuf,
    /// The four surveyed corner trees: the corners file of `olivar map` (see
    /// docs/formats.md), whose `rows` and `trees_per_row` may be left out (the measurement set
    /// has them) and whose `crs` defaults to local metres.
    #[arg(long, value_name = "C.json")]
    pub corners: PathBuf,
    /// Adjustment method.
    #[arg(long, value_enum, default_value_t = MethodArg::Global)]
    pub method: MethodArg,
    /// Solver of the two-stage method's stage 1 (default kkt).
    #[arg(long, value_enum, value_name = "SOLVER")]
    pub stage1_solver: Option<Stage1SolverArg>,
    /// How the two-stage method's stage 2 takes each corridor's end trees (default fixed, the
    /// paper's; measured: stage 1's estimates with their covariances, see docs/mapping.md).
    #[arg(long, value_enum, value_name = "ENDS")]
    pub stage2_ends: Option<Stage2EndsArg>,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR", default_value = "olivar-adjust")]
    pub out_dir: PathBuf,
    /// No data snooping: the global map is the adjustment of the data as given (trees failing
    /// the family-wise blunder test are still flagged).
    #[arg(long)]
    pub no_snooping: bool,
    /// The bare solve: positions only (no fit, redundancy numbers, w-tests, covariances or
    /// data snooping).
    #[arg(long)]
    pub no_statistics: bool,
    /// Memory, in GB, that the selected inversion behind the redundancy numbers, w-tests and
    /// tree covariances may take (about 16 bytes per factor entry). Beyond it they are not
    /// computed and the report says why; a 1000 x 1000 grove needs about 7 GB.
    #[arg(long, value_name = "GB", default_value_t = 1.6, value_parser = statistics_memory)]
    pub statistics_memory: f64,
    /// Build the whole-grove (global) problem from this model file instead of the built-in
    /// models/grove.lsq (e.g. an edited copy of it; see docs/grove.md).
    #[arg(long, value_name = "M.lsq")]
    pub model: Option<PathBuf>,
    /// Build the two-stage method's corridors from these two model files, stage 1's turned
    /// horizontal corridor then stage 2's vertical one, instead of the built-in
    /// models/stage1_corridor.lsq and models/stage2_corridor.lsq (see docs/grove.md).
    #[arg(long, value_name = "H.lsq,V.lsq", value_delimiter = ',')]
    pub corridor_models: Vec<PathBuf>,
    /// Extra data for the grove model (JSON: GNSS-surveyed trees, row azimuths, any family
    /// the model declares beyond the measurement set's; see docs/formats.md).
    #[arg(long, value_name = "E.json")]
    pub extra: Option<PathBuf>,
}

/// Load and check the grove model of `--model` (default: the shipped models/grove.lsq) with
/// the extra data of `--extra`; `None` when neither is given.
pub fn grove_model(
    model: Option<&Path>,
    extra: Option<&Path>,
) -> anyhow::Result<Option<grove::model_path::GroveModel>> {
    if model.is_none() && extra.is_none() {
        return Ok(None);
    }
    let source = match model {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            olivar::lang::Source::new(path.to_string_lossy().replace('\\', "/"), text)
        }
        None => olivar::lang::Source::new("models/grove.lsq", grove::model_path::GROVE_MODEL),
    };
    let extra = match extra {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let name = path.to_string_lossy().replace('\\', "/");
            Some(grove::extra::GroveExtra::from_json(&name, &text)?)
        }
        None => None,
    };
    Ok(Some(grove::model_path::GroveModel::with_extra(
        &source, extra,
    )?))
}

/// Load and check the two corridor models given with `--corridor-models` (none: the built-in
/// ones), refused with a method that has no corridors.
pub fn corridor_models(
    paths: &[PathBuf],
    method: grove::Method,
) -> anyhow::Result<Option<grove::corridor_model::CorridorModels>> {
    let read = |path: &PathBuf| -> anyhow::Result<olivar::lang::Source> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Ok(olivar::lang::Source::new(
            path.to_string_lossy().replace('\\', "/"),
            text,
        ))
    };
    match (paths, method) {
        ([], _) => Ok(None),
        (_, grove::Method::Global) => anyhow::bail!(
            "--corridor-models applies to the two-stage method (--method two-stage or both); \
             the global method has no corridors (its model is --model)"
        ),
        ([h, v], _) => Ok(Some(grove::corridor_model::CorridorModels::from_sources(
            &read(h)?,
            &read(v)?,
        )?)),
        (more, _) => anyhow::bail!(
            "--corridor-models takes two files, stage 1's then stage 2's (H.lsq,V.lsq), but {} were given",
            more.len()
        ),
    }
}

/// Run `olivar adjust`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&args.measurements)
        .with_context(|| format!("reading {}", args.measurements.display()))?;
    let ms = MeasurementSet::from_json(&text)
        .with_context(|| format!("parsing {}", args.measurements.display()))?;
    // The corners file is read by the same reader as `olivar map`'s, with the same checks
    // (coincident, out-of-order or degree-valued corners, a shape that does not fit), the
    // grove's shape taken from the measurement set.
    let corners = olivar::io::read_corners_for(&args.corners, Some((ms.rows, ms.trees_per_row)))
        .with_context(|| format!("corners file {}", args.corners.display()))?;
    // Measurements first (a bad value is the measurement set's fault, not the corners'),
    // then the corners against what the scans measured along the grove's edges.
    let mut checked = ms.clone();
    grove::validate(&mut checked, &AdjustSettings::default().floor)
        .with_context(|| format!("measurement set {}", args.measurements.display()))?;
    olivar::grove::check_corners(
        &checked,
        &corners.trees,
        olivar::pipeline::Settings::default().corner_tolerance,
    )
    .with_context(|| {
        format!(
            "the corners {} do not fit the measurements {}",
            args.corners.display(),
            args.measurements.display()
        )
    })?;
    let corners = corners.trees;
    let method = match args.method {
        MethodArg::TwoStage => grove::Method::TwoStage,
        MethodArg::Global => grove::Method::Global,
        MethodArg::Both => grove::Method::Both,
    };
    let defaults = AdjustSettings::default();
    let settings = AdjustSettings {
        method,
        stage1_solver: stage1_solver(args.stage1_solver, method)?,
        stage2_ends: stage2_ends(args.stage2_ends, method)?,
        snooping: !args.no_snooping && !args.no_statistics,
        covariances: !args.no_statistics,
        engine: olivar::engine::Settings {
            statistics: !args.no_statistics,
            selected_inverse_max_entries: selected_inverse_entries(args.statistics_memory),
            ..defaults.engine.clone()
        },
        model: grove_model(args.model.as_deref(), args.extra.as_deref())?,
        corridor_models: corridor_models(&args.corridor_models, method)?,
        ..defaults
    };
    let adj = grove::adjust(&ms, &corners, &settings).with_context(|| {
        format!(
            "adjusting {} with the corners {}",
            args.measurements.display(),
            args.corners.display()
        )
    })?;
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("creating {}", args.out_dir.display()))?;
    for res in [&adj.two_stage, &adj.global].into_iter().flatten() {
        let stem = stem(res);
        write(
            &args.out_dir.join(format!("map_{stem}.json")),
            &serde_json::to_string_pretty(&res.map)?,
        )?;
        write(
            &args.out_dir.join(format!("map_{stem}.csv")),
            &map_csv(&res.map),
        )?;
        write(
            &args.out_dir.join(format!("residuals_{stem}.csv")),
            &residuals_csv(res),
        )?;
    }
    let report = report(&adj);
    write(&args.out_dir.join("report.txt"), &report)?;
    write(
        &args.out_dir.join("report.json"),
        &serde_json::to_string_pretty(&JsonReport::of(&adj, args))?,
    )?;
    print!("{report}");
    println!("wrote {}", args.out_dir.display());
    Ok(ExitCode::SUCCESS)
}

fn stem(res: &MethodResult) -> &'static str {
    match res.method {
        grove::Method::TwoStage => "two_stage",
        _ => "global",
    }
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Every measurement's correction, redundancy number and standardized residual as CSV
/// (empty fields where the engine computed no statistics); `flagged` for the measurements
/// whose |w| passed the critical value.
pub fn residuals_csv(res: &MethodResult) -> String {
    let mut s = String::from("measurement,correction,redundancy,w,flagged\n");
    let flagged: std::collections::HashSet<&str> =
        res.flagged.iter().map(|f| f.label.as_str()).collect();
    for r in &res.residuals {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
        let flagged = flagged.contains(r.label.as_str());
        let _ = writeln!(
            s,
            "{},{:.9},{},{},{flagged}",
            r.label,
            r.correction,
            opt(r.redundancy),
            opt(r.w)
        );
    }
    s
}

/// The map as CSV: one line per grid site.
pub fn map_csv(map: &TreeMap) -> String {
    let mut s = String::from(
        "row,pos,x_m,y_m,sigma_x_m,sigma_y_m,semi_major_m,semi_minor_m,orientation_deg,estimates,fictitious,flagged\n",
    );
    for t in &map.trees {
        let (sx, sy, a, b, o) = match t.cov {
            Some(c) => {
                let (sx, sy) = sigmas(c);
                let e = error_ellipse(c);
                (
                    format!("{sx:.6}"),
                    format!("{sy:.6}"),
                    format!("{:.6}", e.semi_major_m),
                    format!("{:.6}", e.semi_minor_m),
                    format!("{:.3}", e.orientation_rad.to_degrees()),
                )
            }
            None => Default::default(),
        };
        let _ = writeln!(
            s,
            "{},{},{:.6},{:.6},{sx},{sy},{a},{b},{o},{},{},{}",
            t.id.row, t.id.pos, t.pos[0], t.pos[1], t.estimates, t.fictitious, t.flagged
        );
    }
    s
}

fn report(adj: &Adjustment) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "olivar adjust report");
    floored_lines(&mut s, &adj.validation, &adj.floor);
    let _ = writeln!(
        s,
        "corner misclosure of dead reckoning: {:.3} m",
        adj.misclosure_m
    );
    for res in [&adj.two_stage, &adj.global].into_iter().flatten() {
        let _ = writeln!(s, "\n[{}]", stem(res));
        method_lines(&mut s, res);
    }
    if let Some(d) = MapDistance::of(adj) {
        let _ = writeln!(
            s,
            "\ntwo-stage vs global: mean distance {:.4} m, max {:.4} m",
            d.mean_m, d.max_m
        );
    }
    s
}

/// The report lines of one method: fit, precision, blunder tests and data snooping.
pub fn method_lines(s: &mut String, res: &MethodResult) {
    let snooped = res.final_fit.is_some();
    let _ = writeln!(s, "  computed: {}", computed_figures(res));
    if res.computed.fit {
        let _ = writeln!(
            s,
            "  {}[pvv] {:.4}  dof {}{}  variance factor {:.4}  chi-square interval [{:.4}, {:.4}]: {}",
            if snooped {
                "adjustment of the data as given: "
            } else {
                ""
            },
            res.pvv,
            res.dof,
            expected_text(res.expected_pvv, res.dof),
            res.variance_factor,
            res.chi2_interval.0,
            res.chi2_interval.1,
            if res.chi2_passed { "passed" } else { "FAILED" }
        );
    }
    let _ = writeln!(
        s,
        "  iterations {}  time {:.3} s",
        res.iterations, res.seconds
    );
    if let Some(ends) = res.stage2_ends {
        let _ = writeln!(s, "  stage-2 ends: {}", stage2_ends_text(ends));
    }
    for note in res.stage1.iter().filter_map(grove::Stage1Report::note) {
        let _ = writeln!(s, "  note: {note}");
    }
    let sig: Vec<f64> = res
        .map
        .trees
        .iter()
        .filter_map(|t| t.cov.map(|c| error_ellipse(c).semi_major_m))
        .collect();
    if !sig.is_empty() {
        let mean = sig.iter().sum::<f64>() / sig.len() as f64;
        let max = sig.iter().copied().fold(0.0, f64::max);
        let _ = writeln!(
            s,
            "  error ellipse semi-major axis: mean {:.4} m, max {:.4} m",
            mean, max
        );
    }
    let flagged_trees: Vec<String> = res
        .map
        .trees
        .iter()
        .filter(|t| t.flagged)
        .map(|t| format!("({}, {})", t.id.row, t.id.pos))
        .collect();
    for why in &res.not_computed {
        let hint = if why.contains("selected_inverse_max_entries") {
            " (raise --statistics-memory to compute them)"
        } else {
            ""
        };
        let _ = writeln!(s, "  {why}{hint}");
    }
    if res.w_tested == 0 {
        let _ = writeln!(
            s,
            "  w-tests not computed ({}): blunders not searched",
            if res.computed.fit {
                "the problem is too large for them"
            } else {
                "statistics off"
            }
        );
    } else {
        let _ = writeln!(
            s,
            "  measurements beyond Baarda's per-measurement w-test: {} of {} tested (about 0.1 % \
             by chance)",
            res.flagged.len(),
            res.w_tested,
        );
        let _ = writeln!(
            s,
            "  trees blamed (family-wise critical |w| {:.2}): {}",
            res.blame_critical_w,
            if flagged_trees.is_empty() {
                "none".to_string()
            } else {
                flagged_trees.join(" ")
            }
        );
    }
    for f in res.flagged.iter().take(10) {
        let _ = writeln!(s, "    {}  w = {:.2}", f.label, f.w);
    }
    if let Some(fit) = &res.final_fit {
        let _ = writeln!(
            s,
            "  data snooping down-weighted {} measurements (variance x 1e6):",
            res.downweighted.len()
        );
        for d in &res.downweighted {
            let _ = writeln!(
                s,
                "    round {}: {}  w = {:.2}  (tree ({}, {}))",
                d.round, d.label, d.w, d.tree.row, d.tree.pos
            );
        }
        let _ = writeln!(
            s,
            "  final adjustment (the map's): [pvv] {:.4} (before {:.4})  dof {}{}  variance factor \
             {:.4}  chi-square interval [{:.4}, {:.4}]: {}",
            fit.pvv,
            res.pvv,
            fit.dof,
            expected_text(fit.expected_pvv, fit.dof),
            fit.variance_factor,
            fit.chi2_interval.0,
            fit.chi2_interval.1,
            if fit.chi2_passed { "passed" } else { "FAILED" }
        );
        let _ = writeln!(
            s,
            "  residuals and w above (and residuals_*.csv) are the adjustment of the data as given"
        );
    }
}

/// Parse `--statistics-memory`: a finite number of GB above 0.
pub fn statistics_memory(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(gb) if gb.is_finite() && gb > 0.0 => Ok(gb),
        _ => Err(format!(
            "'{s}' is not a memory size in GB above 0 (e.g. 1.6 or 8)"
        )),
    }
}

/// The factor entries a selected inversion within `gb` GB may have (16 bytes each: the
/// double-precision factor and the inverse on its pattern).
pub fn selected_inverse_entries(gb: f64) -> usize {
    (gb * 1e9 / 16.0) as usize
}

/// The figures of a method's result beyond positions, in words: which were computed and for
/// how many measurements or trees.
pub fn computed_figures(res: &MethodResult) -> String {
    if !res.computed.fit && res.w_tested == 0 && res.map.trees.iter().all(|t| t.cov.is_none()) {
        return "positions and corrections only (statistics off)".into();
    }
    let mut parts = vec!["positions and corrections".to_string()];
    if res.computed.fit {
        parts.push("fit ([pvv], variance factor, chi-square test)".into());
    }
    if res.w_tested > 0 {
        parts.push(format!(
            "redundancy numbers and w-tests ({} of {} measurements)",
            res.w_tested,
            res.residuals.len()
        ));
    }
    let with_cov = res.map.trees.iter().filter(|t| t.cov.is_some()).count();
    if with_cov > 0 {
        parts.push(format!(
            "covariances ({with_cov} of {} trees)",
            res.map.trees.len()
        ));
    }
    if res.computed.snooping {
        parts.push("data snooping".into());
    }
    parts.join(", ")
}

/// How many floored variances the printed report lists (report.json has
/// [`FLOORED_LISTED`]).
const FLOORED_PRINTED: usize = 10;

/// The variance-floor lines of a report.
pub fn floored_lines(s: &mut String, v: &ValidationReport, floor: &VarianceFloor) {
    let _ = writeln!(
        s,
        "variance floors: angles {:e} rad^2 (sigma {:.3} mrad), lengths {:e} m^2 (sigma {:.2} mm)",
        floor.angle_var,
        1e3 * floor.angle_var.sqrt(),
        floor.length_var,
        1e3 * floor.length_var.sqrt()
    );
    let _ = writeln!(
        s,
        "variances floored to the sensor minimum: {}{}",
        v.floored,
        if v.floored > 0 {
            format!(
                " (report.json lists the first {}: corridor, cell, quantity, given and floored variance)",
                FLOORED_LISTED.min(v.floored)
            )
        } else {
            String::new()
        }
    );
    for f in v.floored_variances.iter().take(FLOORED_PRINTED) {
        let unit = if f.quantity.is_angle() {
            "rad^2"
        } else {
            "m^2"
        };
        let _ = writeln!(
            s,
            "  corridor {}, cell {}, {}: {:e} -> {:e} {unit}",
            f.corridor,
            f.cell,
            f.quantity.name(),
            f.given_var,
            f.floored_var
        );
    }
    if v.floored > FLOORED_PRINTED {
        let _ = writeln!(s, "  ... and {} more", v.floored - FLOORED_PRINTED);
    }
}

/// The distance between the two methods' maps, metres.
#[derive(serde::Serialize)]
struct MapDistance {
    mean_m: f64,
    max_m: f64,
}

impl MapDistance {
    fn of(adj: &Adjustment) -> Option<Self> {
        let (a, b) = (adj.two_stage.as_ref()?, adj.global.as_ref()?);
        let d: Vec<f64> = a
            .map
            .trees
            .iter()
            .zip(&b.map.trees)
            .map(|(x, y)| (x.pos[0] - y.pos[0]).hypot(x.pos[1] - y.pos[1]))
            .collect();
        Some(Self {
            mean_m: d.iter().sum::<f64>() / d.len().max(1) as f64,
            max_m: d.iter().copied().fold(0.0, f64::max),
        })
    }
}

/// `  expected [pvv] E (correlated measurements)` when the variance factor divides by the
/// expected `[pvv]` of correlated measurements rather than the dof; empty otherwise.
fn expected_text(expected: f64, dof: usize) -> String {
    if expected.is_finite() && expected != dof as f64 {
        format!("  expected [pvv] {expected:.1} (correlated measurements)")
    } else {
        String::new()
    }
}

/// One method's figures in report.json.
#[derive(serde::Serialize)]
struct JsonMethod {
    method: &'static str,
    /// Of the adjustment of the data as given.
    pvv: f64,
    dof: usize,
    /// What the variance factor divides `pvv` by: `dof`, or the expected `[pvv]` of
    /// correlated measurements.
    expected_pvv: f64,
    variance_factor: f64,
    chi2_interval: (f64, f64),
    chi2_passed: bool,
    iterations: usize,
    seconds: f64,
    w_tested: usize,
    failed_w_test: usize,
    blame_critical_w: f64,
    flagged_trees: Vec<TreeId>,
    downweighted: Vec<grove::DownWeighted>,
    /// The final adjustment's fit, when snooping down-weighted measurements.
    final_fit: Option<grove::Fit>,
    /// Which adjustment residuals_*.csv holds.
    residuals_of: &'static str,
    /// Which optional figures were computed (the printed report's "computed" line).
    computed: grove::Computed,
    /// Trees with a covariance in the map.
    trees_with_covariance: usize,
    /// Why figures asked for were not computed (the problem too large for them).
    not_computed: Vec<String>,
    /// Two-stage method: `fixed` or `measured` (how stage 2 took its corridors' end trees).
    #[serde(skip_serializing_if = "Option::is_none")]
    stage2_ends: Option<&'static str>,
}

/// `report.json`: the printed report's figures, with the floored variances listed.
#[derive(serde::Serialize)]
struct JsonReport<'a> {
    measurements: String,
    corners: String,
    validation: &'a ValidationReport,
    variance_floor: VarianceFloor,
    misclosure_m: f64,
    methods: Vec<JsonMethod>,
    two_stage_vs_global: Option<MapDistance>,
}

impl<'a> JsonReport<'a> {
    fn of(adj: &'a Adjustment, args: &Args) -> Self {
        let methods = [&adj.two_stage, &adj.global]
            .into_iter()
            .flatten()
            .map(|res| JsonMethod {
                method: stem(res),
                pvv: res.pvv,
                dof: res.dof,
                expected_pvv: res.expected_pvv,
                variance_factor: res.variance_factor,
                chi2_interval: res.chi2_interval,
                chi2_passed: res.chi2_passed,
                iterations: res.iterations,
                seconds: res.seconds,
                w_tested: res.w_tested,
                failed_w_test: res.flagged.len(),
                blame_critical_w: res.blame_critical_w,
                flagged_trees: res
                    .map
                    .trees
                    .iter()
                    .filter(|t| t.flagged)
                    .map(|t| t.id)
                    .collect(),
                downweighted: res.downweighted.clone(),
                final_fit: res.final_fit,
                residuals_of: "data as given",
                computed: res.computed,
                trees_with_covariance: res.map.trees.iter().filter(|t| t.cov.is_some()).count(),
                not_computed: res.not_computed.clone(),
                stage2_ends: res.stage2_ends.map(|e| match e {
                    grove::Stage2Ends::Fixed => "fixed",
                    grove::Stage2Ends::Measured => "measured",
                }),
            })
            .collect();
        Self {
            measurements: args.measurements.display().to_string(),
            corners: args.corners.display().to_string(),
            validation: &adj.validation,
            variance_floor: adj.floor,
            misclosure_m: adj.misclosure_m,
            methods,
            two_stage_vs_global: MapDistance::of(adj),
        }
    }
}
