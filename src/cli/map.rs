//! `olivar map`: the main job. With no arguments: simulate the paper's 10 x 30 regular grove
//! with the default sensor, measure, adjust with both methods and print the accuracy table of
//! Section 6.1 beside the paper's figures.

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use olivar::grove::Method;
use olivar::io::{LocalFrame, read_corners};
use olivar::pipeline::{self, MapOutcome, MethodSummary, PaperRef, Report, RunFigures, Spread};
use olivar::report::{PAPER_IRREGULAR, PAPER_REGULAR};
use olivar::sim::{GrovePreset, RealismPreset, SensorPreset, SimSettings, generate_grove};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Most runs `olivar map --runs` accepts (each simulates and adjusts a whole grove).
pub const MAX_RUNS: usize = 10_000;

/// Arguments of `olivar map`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Grove preset to simulate: paper-regular (Section 6.1, default), paper-irregular
    /// (Section 6.2), traditional-olive, intensive-olive, super-intensive, vineyard.
    #[arg(long)]
    pub preset: Option<String>,
    /// Override the preset's rows.
    #[arg(long)]
    pub rows: Option<usize>,
    /// Override the preset's trees per row.
    #[arg(long)]
    pub trees: Option<usize>,
    /// Sensor: lms200 (MobileSim's SICK LMS-200, default), lms1xx, utm30lx.
    #[arg(long)]
    pub sensor: Option<String>,
    /// Seed of the first run (grove and simulation). Default 1.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of runs (seeds seed, seed+1, ...): mean and spread are reported. Default 1, at
    /// most 10000.
    #[arg(long)]
    pub runs: Option<usize>,
    /// Adjustment: two-stage (the paper's), global, or both.
    #[arg(long, default_value = "both")]
    pub method: String,
    /// Solver of the two-stage method's stage 1: kkt (default) or reduced (the Appendix A.1
    /// 4N+1 system: positions only, no stage-1 covariances or w-tests; see `olivar adjust`).
    #[arg(long, value_enum, value_name = "SOLVER")]
    pub stage1_solver: Option<super::adjust::Stage1SolverArg>,
    /// How the two-stage method's stage 2 takes each corridor's end trees: fixed (default,
    /// the paper's) or measured (stage 1's estimates with their covariances; see
    /// docs/mapping.md).
    #[arg(long, value_enum, value_name = "ENDS")]
    pub stage2_ends: Option<super::adjust::Stage2EndsArg>,
    /// Map a recorded scan log instead of simulating (needs --corners).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Map a ROS 2 bag (.mcap with sensor_msgs/LaserScan and nav_msgs/Odometry; needs
    /// --corners; see docs/bags.md).
    #[arg(long, conflicts_with = "log")]
    pub bag: Option<PathBuf>,
    /// The bag's LaserScan topic (default: the only one).
    #[arg(long, requires = "bag")]
    pub scan_topic: Option<String>,
    /// The bag's Odometry topic (default: the only one not named *ground_truth, or /odom).
    #[arg(long, requires = "bag")]
    pub odom_topic: Option<String>,
    /// Segment the run into corridor passes and turns from the odometry even when the bag
    /// (/olivar/phase) or the log carries the robot's phases.
    #[arg(long)]
    pub segment: bool,
    /// The robot's odometry for a --log without phases (JSON lines of stamp_s, x_m, y_m,
    /// heading_rad, like olivar simulate's odometry.jsonl); the run is segmented from it.
    #[arg(long, requires = "log")]
    pub odometry: Option<PathBuf>,
    /// The LiDAR's mount on the robot, "X,Y,YAW_DEG" or "X,Y,YAW_DEG,upside-down": its
    /// position forward and left of base_link (metres) and its yaw (degrees,
    /// counter-clockwise). Default for a bag: its /tf_static transform, else none.
    #[arg(long, value_name = "X,Y,YAW_DEG")]
    pub lidar_mount: Option<String>,
    /// Corner trees file (JSON, WGS84 or local; see docs/mapping.md).
    #[arg(long)]
    pub corners: Option<PathBuf>,
    /// Mean trunk radius of a recorded grove, metres (perception's prior).
    #[arg(long, default_value_t = 0.15)]
    pub trunk_radius: f64,
    /// WGS84 origin "LAT,LON" of the grove's local frame (its point (0, 0) m, not a tree), for
    /// the GeoJSON and the CSV's lat/lon: of a simulated grove (default -31.62,-68.54, where
    /// the simulator puts tree (0, 0) up to its position jitter) or of a recorded log's
    /// local-frame corners file (a WGS84 corners file carries its own frame).
    #[arg(long)]
    pub origin: Option<String>,
    /// Output directory.
    #[arg(long, default_value = "olivar-map")]
    pub out_dir: PathBuf,
    /// Write no files (print only).
    #[arg(long)]
    pub no_files: bool,
    /// Skip the per-tree covariances (no sigmas or ellipses; faster on large groves).
    #[arg(long)]
    pub no_covariances: bool,
    /// Also print the measurement set's per-quantity errors against the truth (bias, rms and
    /// rms standardised error; simulated runs).
    #[arg(long)]
    pub quality: bool,
    /// No data snooping: the global map is the adjustment of the data as given (trees failing
    /// the family-wise blunder test are still flagged).
    #[arg(long)]
    pub no_snooping: bool,
    /// Build the whole-grove (global) problem from this model file instead of the built-in
    /// models/grove.lsq (e.g. an edited copy of it; see docs/grove.md).
    #[arg(long, value_name = "M.lsq")]
    pub model: Option<PathBuf>,
    /// Build the two-stage method's corridors from these two model files, stage 1's then
    /// stage 2's, instead of the built-in models/stage1_corridor.lsq and
    /// models/stage2_corridor.lsq (see docs/grove.md).
    #[arg(long, value_name = "H.lsq,V.lsq", value_delimiter = ',')]
    pub corridor_models: Vec<PathBuf>,
    /// Extra data for the grove model (JSON: GNSS-surveyed trees, row azimuths, any family
    /// the model declares beyond the measurement set's; see docs/formats.md).
    #[arg(long, value_name = "E.json")]
    pub extra: Option<PathBuf>,
    /// Error sources of a real grove in the simulation: none (the ideal simulator), typical
    /// (default) or harsh; see docs/simulator.md.
    #[arg(long, value_name = "PRESET")]
    pub realism: Option<String>,
    /// Turn these error sources off (comma-separated: trunk-shape, lean, slope, suckers,
    /// weeds, mixed-pixels, slip, gnss), e.g. for an error budget.
    #[arg(long, value_name = "SOURCES", value_delimiter = ',')]
    pub realism_off: Vec<String>,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            preset: None,
            rows: None,
            trees: None,
            sensor: None,
            seed: None,
            runs: None,
            method: "both".into(),
            stage1_solver: None,
            stage2_ends: None,
            log: None,
            bag: None,
            scan_topic: None,
            odom_topic: None,
            segment: false,
            odometry: None,
            lidar_mount: None,
            corners: None,
            trunk_radius: 0.15,
            origin: None,
            out_dir: PathBuf::from("olivar-map"),
            no_files: false,
            no_covariances: false,
            quality: false,
            no_snooping: false,
            model: None,
            corridor_models: Vec::new(),
            extra: None,
            realism: None,
            realism_off: Vec::new(),
        }
    }
}

fn parse_method(s: &str) -> anyhow::Result<Method> {
    Ok(match s {
        "two-stage" => Method::TwoStage,
        "global" => Method::Global,
        "both" => Method::Both,
        _ => bail!("unknown --method `{s}` (two-stage, global or both)"),
    })
}

fn parse_origin(s: &str) -> anyhow::Result<LocalFrame> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lat, lon] = parts.as_slice() else {
        bail!("--origin must be LAT,LON in degrees (got `{s}`)");
    };
    let lat: f64 = lat
        .parse()
        .with_context(|| format!("--origin latitude `{lat}`"))?;
    let lon: f64 = lon
        .parse()
        .with_context(|| format!("--origin longitude `{lon}`"))?;
    Ok(LocalFrame::new(lat, lon)?)
}

fn cm(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.2}"))
}

fn spread(s: Option<Spread>, runs: usize) -> String {
    match s {
        None => "-".into(),
        Some(s) if runs > 1 => format!("{:.2} +- {:.2}", s.mean, s.std),
        Some(s) => format!("{:.2}", s.mean),
    }
}

fn print_table(paper: Option<&PaperRef>, summary: &[MethodSummary], runs: usize) {
    let w = if runs > 1 { 16 } else { 9 };
    println!();
    println!(
        "{:<22} {:>w$} {:>w$}   {:>w$} {:>w$}",
        "position error (cm)", "extremal", "", "all trees", ""
    );
    println!(
        "{:<22} {:>w$} {:>w$}   {:>w$} {:>w$}",
        "", "mean", "max", "mean", "max"
    );
    if let Some(p) = paper {
        println!(
            "{:<22} {:>w$} {:>w$}   {:>w$} {:>w$}",
            "paper",
            cm(p.extremal_mean_cm),
            cm(p.extremal_max_cm),
            format!("{:.2}", p.all_mean_cm),
            format!("{:.2}", p.all_max_cm)
        );
    }
    for m in summary {
        println!(
            "{:<22} {:>w$} {:>w$}   {:>w$} {:>w$}",
            m.method,
            spread(m.extremal_mean_cm, runs),
            spread(m.extremal_max_cm, runs),
            spread(m.all_mean_cm, runs),
            spread(m.all_max_cm, runs)
        );
    }
    for m in summary {
        let v = m.variance_factor;
        if runs > 1 {
            println!(
                "{} variance factor {:.3} +- {:.3} (min {:.3}, max {:.3}), chi-square passed in {} of {}",
                m.method, v.mean, v.std, v.min, v.max, m.chi2_passed, m.runs
            );
        }
    }
    if runs > 1 {
        println!("(mean +- standard deviation over {runs} runs)");
    }
    println!("corner trees are surveyed (fixed) and not counted; extremal = tree lines 0 and T-1");
}

fn print_run(o: &MapOutcome) {
    print!("{}", run_text(o));
    if let Some(s) = &o.suspect_corner {
        eprintln!("warning: {s}");
    }
}

/// One run's report: the simulated run, measurement, variance floors, and per method the
/// fit ([pvv], dof, variance factor with its chi-square interval), blunder tests and data
/// snooping, as `olivar adjust` prints them. Printed, and written as report.txt.
fn run_text(o: &MapOutcome) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    if let Some(r) = &o.sim_report {
        let _ = writeln!(
            s,
            "simulated run: {:?}, {} scans, {:.0} s simulated, {:.0} m driven, min clearance {:.2} m, max lateral error {:.2} m",
            r.status, r.scans, r.duration_s, r.distance_m, r.min_clearance_m, r.max_lateral_error_m
        );
    }
    let derived: usize = o
        .measure_summary
        .corridors
        .iter()
        .map(|c| c.derived_turns)
        .sum();
    let _ = writeln!(
        s,
        "measurement: {} corridors, {} cells each, {} turn angles derived from interior angles, dead-reckoning corner misclosure {:.2} m",
        o.measurements.corridors.len(),
        o.measurements.trees_per_row - 1,
        derived,
        o.adjustment.misclosure_m
    );
    let m = &o.measure_summary;
    let _ = writeln!(
        s,
        "persistent per-pass centre error added to every variance: {:.1} mm per coordinate ({})",
        1e3 * m.persistent_sigma_m,
        if m.persistent_pairs > 0 {
            format!(
                "estimated from {} sides and turns two corridors both measured",
                m.persistent_pairs
            )
        } else {
            "given, or no tree seen by two corridors".into()
        }
    );
    super::adjust::floored_lines(&mut s, &o.adjustment.validation, &o.adjustment.floor);
    for f in o.figures() {
        let _ = writeln!(
            s,
            "{:<9}: variance factor {:.3} (chi-square {}), {} iterations, {} flagged measurements, {:.3} s",
            f.method,
            f.variance_factor,
            if f.chi2_passed { "passed" } else { "failed" },
            f.iterations,
            f.flagged_measurements,
            f.seconds
        );
    }
    let methods = [
        ("two-stage", &o.adjustment.two_stage),
        ("global", &o.adjustment.global),
    ];
    for (name, res) in methods {
        if let Some(res) = res {
            let _ = writeln!(s, "[{name}]");
            super::adjust::method_lines(&mut s, res);
        }
    }
    for f in &o.failures {
        let _ = writeln!(
            s,
            "{:<9}: FAILED (the other map stands): {}",
            f.method, f.error
        );
    }
    if let Some(c) = &o.suspect_corner {
        let _ = writeln!(s, "suspect corner: {c}");
    }
    if !o.removed.is_empty() {
        let ids: Vec<String> = o
            .removed
            .iter()
            .map(|t| format!("{}-{}", t.row, t.pos))
            .collect();
        let _ = writeln!(s, "missing trees removed from the map: {}", ids.join(", "));
        let sites = o.measurements.rows * o.measurements.trees_per_row;
        if 2 * o.removed.len() > sites {
            let _ = writeln!(
                s,
                "warning: {} of the {sites} grid sites have no tree; if the rows hold fewer than {} trees, `trees_per_row` (of the corners file, for a recorded log) is too large",
                o.removed.len(),
                o.measurements.trees_per_row
            );
        }
    }
    let t = o.timings;
    let _ = writeln!(
        s,
        "time: simulate {:.2} s, perception {:.2} s, measure {:.2} s, adjust {:.2} s",
        t.simulate_s, t.perception_s, t.measure_s, t.adjust_s
    );
    s
}

fn write_run_text(o: &MapOutcome, dir: &std::path::Path) -> anyhow::Result<()> {
    let p = dir.join("report.txt");
    std::fs::write(&p, run_text(o)).with_context(|| format!("writing {}", p.display()))
}

/// Per-quantity measurement errors, pooled over runs (counts-weighted).
fn print_quality(runs: &[RunFigures]) {
    let Some(pooled) = pipeline::pooled_quality(runs) else {
        return;
    };
    println!();
    println!(
        "measurement vs truth (mm, mrad)   extremal cells: bias    rms  sigma  rms z   interior: bias    rms  sigma  rms z"
    );
    for q in &pooled {
        let (ext, int) = (q.extremal, q.interior);
        let u = 1000.0;
        println!(
            "{:<33} {:>6.2} {:>6.2} {:>6.2} {:>6.2}   {:>14.2} {:>6.2} {:>6.2} {:>6.2}",
            q.name,
            u * ext.bias,
            u * ext.rms,
            u * ext.rms_sigma,
            ext.rms_z,
            u * int.bias,
            u * int.rms,
            u * int.rms_sigma,
            int.rms_z
        );
    }
}

/// Run `olivar map`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let mut settings = pipeline::Settings::default();
    settings.adjust.method = parse_method(&args.method)?;
    settings.adjust.stage1_solver =
        super::adjust::stage1_solver(args.stage1_solver, settings.adjust.method)?;
    settings.adjust.stage2_ends =
        super::adjust::stage2_ends(args.stage2_ends, settings.adjust.method)?;
    settings.adjust.covariances = !args.no_covariances;
    settings.adjust.snooping = !args.no_snooping;
    settings.adjust.model =
        super::adjust::grove_model(args.model.as_deref(), args.extra.as_deref())?;
    settings.adjust.corridor_models =
        super::adjust::corridor_models(&args.corridor_models, settings.adjust.method)?;
    // measurements.json is written as soon as measurement succeeds, so a failing corner check
    // or adjustment still leaves it (a later success rewrites it with the first run's).
    if !args.no_files {
        settings.measurements_dir = Some(args.out_dir.clone());
    }
    if let Some(log) = args.log.as_ref().or(args.bag.as_ref()) {
        let given: Vec<&str> = [
            ("--preset", args.preset.is_some()),
            ("--rows", args.rows.is_some()),
            ("--trees", args.trees.is_some()),
            ("--sensor", args.sensor.is_some()),
            ("--seed", args.seed.is_some()),
            ("--runs", args.runs.is_some()),
            ("--quality", args.quality),
            ("--realism", args.realism.is_some()),
            ("--realism-off", !args.realism_off.is_empty()),
        ]
        .into_iter()
        .filter_map(|(name, on)| on.then_some(name))
        .collect();
        if !given.is_empty() {
            bail!(
                "{} only apply to a simulated grove, not to --log or --bag (the grove's shape comes from --corners)",
                given.join(", ")
            );
        }
        return run_log(args, log, &settings);
    }
    let job = SimJob::of(args)?;
    println!(
        "olivar map: {} grove of {} rows x {} trees, sensor {}, realism {}{}, {} run(s) from seed {}",
        job.preset.name(),
        job.spec.rows,
        job.spec.trees_per_row,
        job.sensor.name(),
        job.realism.name(),
        job.without,
        job.runs,
        job.seed0
    );
    let collected = job.collect(&settings);
    if job.runs == 1
        && let Some(f) = collected.failed.first()
    {
        bail!("run with seed {}: {}", f.seed, f.error);
    }
    for f in &collected.failed {
        eprintln!(
            "warning: run with seed {} failed (left out of the summary): {}",
            f.seed, f.error
        );
    }
    if collected.runs.is_empty() {
        bail!("all {} runs failed", job.runs);
    }
    let pipeline::Runs {
        runs,
        seeds,
        failed,
        first,
    } = collected;
    if let Some(o) = &first {
        if job.runs > 1 {
            println!("first run (seed {}):", job.seed0);
        }
        print_run(o);
    }
    if args.quality {
        print_quality(&runs);
    }
    let summary = pipeline::summarize(&runs);
    let pooled_measurement_quality = pipeline::pooled_quality(&runs);
    print_table(job.paper.as_ref(), &summary, job.runs);
    let report = Report {
        source: format!(
            "simulated {} ({} x {}), realism {}{}",
            job.preset.name(),
            job.spec.rows,
            job.spec.trees_per_row,
            job.realism.name(),
            job.without
        ),
        seeds,
        paper: job.paper.clone(),
        runs,
        summary,
        failed_runs: failed,
        pooled_measurement_quality,
    };
    if let (false, Some(o)) = (args.no_files, &first) {
        job.write_files(o, &report, &args.out_dir)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// A simulated `olivar map`: the grove, sensor and realism of the flags, and the seeds.
struct SimJob {
    preset: GrovePreset,
    spec: olivar::sim::GroveSpec,
    sensor: SensorPreset,
    realism: RealismPreset,
    /// ` without SOURCE, ...` for `--realism-off`, else empty.
    without: String,
    sim_settings: SimSettings,
    /// The geographic frame of the simulated grove (`--origin`).
    frame: LocalFrame,
    /// The paper's figures, for its own grove at its own size.
    paper: Option<PaperRef>,
    /// Number of runs and the first seed.
    runs: usize,
    seed0: u64,
}

impl SimJob {
    /// The job of the flags, each checked.
    fn of(args: &Args) -> anyhow::Result<Self> {
        let runs = args.runs.unwrap_or(1);
        let seed0 = args.seed.unwrap_or(1);
        if runs == 0 || runs > MAX_RUNS {
            bail!(
                "--runs {runs}: must be between 1 and {MAX_RUNS} (each run simulates and adjusts a whole grove)"
            );
        }
        // Seeds are seed, seed + 1, ..., seed + runs - 1: refuse a range that would wrap.
        if seed0.checked_add(runs as u64 - 1).is_none() {
            bail!(
                "--seed {seed0} with --runs {runs}: the run seeds would pass the largest seed {} (use a smaller --seed)",
                u64::MAX
            );
        }
        if args.corners.is_some() {
            bail!("--corners needs --log or --bag (a simulated grove knows its corners)");
        }
        for (flag, on) in [
            ("--lidar-mount", args.lidar_mount.is_some()),
            ("--segment", args.segment),
        ] {
            if on {
                bail!(
                    "{flag} applies to a recorded run (--log or --bag), not to a simulated grove"
                );
            }
        }
        let preset_name = args.preset.as_deref().unwrap_or("paper-regular");
        let preset = GrovePreset::from_name(preset_name).with_context(|| {
            let names: Vec<&str> = GrovePreset::ALL.iter().map(|p| p.name()).collect();
            format!(
                "unknown --preset `{}` (one of {})",
                preset_name,
                names.join(", ")
            )
        })?;
        let sensor_name = args.sensor.as_deref().unwrap_or("lms200");
        let sensor = SensorPreset::from_name(sensor_name).with_context(|| {
            format!("unknown --sensor `{sensor_name}` (lms200, lms1xx, utm30lx)")
        })?;
        let frame = parse_origin(args.origin.as_deref().unwrap_or("-31.62,-68.54"))?;
        let mut spec = preset.spec();
        if let Some(r) = args.rows {
            spec.rows = r;
        }
        if let Some(t) = args.trees {
            spec.trees_per_row = t;
        }
        let realism_name = args.realism.as_deref().unwrap_or("typical");
        let realism = RealismPreset::from_name(realism_name).with_context(|| {
            format!("unknown --realism `{realism_name}` (one of none, typical, harsh)")
        })?;
        let mut realism_settings = realism.settings();
        for source in &args.realism_off {
            realism_settings
                .turn_off(source.trim())
                .with_context(|| format!("--realism-off {source}"))?;
        }
        let sim_settings = SimSettings {
            lidar: sensor.settings(),
            realism: realism_settings,
            ..SimSettings::default()
        };
        let resized = args.rows.is_some() || args.trees.is_some();
        let paper = match preset {
            GrovePreset::PaperRegular if !resized => Some(PaperRef::of(&PAPER_REGULAR)),
            GrovePreset::PaperIrregular if !resized => Some(PaperRef::of(&PAPER_IRREGULAR)),
            _ => None,
        };
        let without = if args.realism_off.is_empty() {
            String::new()
        } else {
            format!(" without {}", args.realism_off.join(", "))
        };
        Ok(Self {
            preset,
            spec,
            sensor,
            realism,
            without,
            sim_settings,
            frame,
            paper,
            runs,
            seed0,
        })
    }

    /// Simulate and map every seed (a progress bar for several runs).
    fn collect(&self, settings: &pipeline::Settings) -> pipeline::Runs {
        let bar = (self.runs > 1).then(|| {
            let b = ProgressBar::new(self.runs as u64);
            if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs {elapsed}") {
                b.set_style(style);
            }
            b
        });
        let seeds = (0..self.runs as u64).map(|k| self.seed0 + k);
        let collected = pipeline::collect_runs(seeds, |seed| {
            let r = generate_grove(&self.spec, seed)
                .map_err(pipeline::Error::from)
                .and_then(|grove| {
                    let frame = Some(self.frame);
                    pipeline::simulate_and_map(&grove, &self.sim_settings, seed, frame, settings)
                });
            if let Some(b) = &bar {
                b.inc(1);
            }
            r
        });
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        collected
    }

    /// Write the first run's map files and pictures, the per-seed plot (several runs),
    /// `report.json` and `report.txt` into `dir`, and say so.
    fn write_files(&self, first: &MapOutcome, report: &Report, dir: &Path) -> anyhow::Result<()> {
        let title = format!("{} seed {}", self.preset.name(), self.seed0);
        let mut files = pipeline::write_outputs(first, dir, &title)?;
        if self.runs > 1 {
            let title = format!("{}: errors per seed", self.preset.name());
            files.extend(pipeline::write_seed_plot(&report.runs, dir, &title)?);
        }
        pipeline::write_report(report, dir)?;
        write_run_text(first, dir)?;
        println!(
            "wrote {}, report.txt (first run) and report.json to {}",
            files.join(", "),
            dir.display()
        );
        Ok(())
    }
}

fn run_log(
    args: &Args,
    log: &std::path::Path,
    settings: &pipeline::Settings,
) -> anyhow::Result<ExitCode> {
    let flag = if args.bag.is_some() { "--bag" } else { "--log" };
    let Some(cpath) = &args.corners else {
        bail!("{flag} needs --corners C.json (the four surveyed corner trees)");
    };
    let mut corners = read_corners(cpath)?;
    if let Some(origin) = &args.origin {
        if corners.frame.is_some() {
            bail!(
                "--origin applies to a local-frame corners file; {} is in WGS84 and carries its own frame",
                cpath.display()
            );
        }
        corners.frame = Some(parse_origin(origin)?);
    }
    let mut perception = pipeline::perception_for_corners(&corners, args.trunk_radius);
    if let Some(m) = &args.lidar_mount {
        perception.mount = parse_mount(m)?;
    }
    let r = args.trunk_radius;
    let closest = perception.tree_spacing_m.min(perception.row_spacing_m);
    // With the default radius (a plausible trunk) the spacings are what is wrong: they come
    // from the corners file, so that is what the message blames.
    if r == Args::default().trunk_radius && (4.0 * r >= closest || closest.is_nan()) {
        bail!(
            "the corners file {} puts neighbouring rows {:.2} m and neighbouring trees {:.2} m \
             apart ({} rows of {} trees between its corners), too close for trunks of {r} m \
             radius (the --trunk-radius default): check its corner coordinates, `rows` and \
             `trees_per_row`",
            cpath.display(),
            perception.row_spacing_m,
            perception.tree_spacing_m,
            corners.rows,
            corners.trees_per_row
        );
    }
    if !(r.is_finite() && r > 0.0 && 4.0 * r < closest) {
        bail!(
            "--trunk-radius {r} m: must be positive and below a quarter of the closest spacing \
             of the grove in {} ({closest:.2} m between trees)",
            cpath.display()
        );
    }
    perception
        .validate()
        .with_context(|| format!("perception settings from {}", cpath.display()))?;
    let o = if args.bag.is_some() {
        let bag_settings = olivar::io::bag::BagSettings {
            scan_topic: args.scan_topic.clone(),
            odom_topic: args.odom_topic.clone(),
            use_phase_topic: !args.segment,
            use_tf_static: args.lidar_mount.is_none(),
            ..Default::default()
        };
        let m = pipeline::map_bag(log, &corners, &perception, settings, &bag_settings)
            .with_context(|| format!("mapping {}", log.display()))?;
        for w in &m.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "olivar map: {} ({} scans on {}, odometry {}, phases from the {}), {} rows x {} trees",
            log.display(),
            m.scans,
            m.selection.scan,
            m.selection.odom.as_deref().unwrap_or("none"),
            m.phases,
            corners.rows,
            corners.trees_per_row
        );
        if !m.mount.is_identity() {
            println!(
                "LiDAR mount from {}: {}",
                m.mount_source,
                show_mount(&m.mount)
            );
        }
        m.outcome
    } else {
        let log_settings = pipeline::LogSettings {
            odometry: args.odometry.clone(),
            segment: args.segment,
        };
        let m = pipeline::map_scan_log(log, &corners, &perception, settings, &log_settings)
            .with_context(|| format!("mapping {}", log.display()))?;
        for w in &m.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "olivar map: {} ({} records, phases from the {}), {} rows x {} trees",
            log.display(),
            m.records,
            m.phases,
            corners.rows,
            corners.trees_per_row
        );
        if !perception.mount.is_identity() {
            println!("LiDAR mount: {}", show_mount(&perception.mount));
        }
        m.outcome
    };
    print_run(&o);
    let runs = vec![RunFigures::of(&o, None)];
    let summary = pipeline::summarize(&runs);
    let report = Report {
        source: log.display().to_string(),
        seeds: vec![],
        paper: None,
        runs,
        summary,
        failed_runs: vec![],
        pooled_measurement_quality: None,
    };
    if !args.no_files {
        let files = pipeline::write_outputs(&o, &args.out_dir, &log.display().to_string())?;
        pipeline::write_report(&report, &args.out_dir)?;
        write_run_text(&o, &args.out_dir)?;
        if o.corners.frame.is_none() {
            println!(
                "map.geojson not written: the corners are in a local frame; give --origin LAT,LON (the WGS84 position of the frame's point (0, 0))"
            );
        }
        println!(
            "wrote {}, report.txt and report.json to {}",
            files.join(", "),
            args.out_dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn show_mount(m: &olivar::perception::Mount) -> String {
    format!(
        "{:.3} m forward, {:.3} m left, yaw {:.2} deg{}",
        m.x_m,
        m.y_m,
        m.yaw_rad.to_degrees(),
        if m.upside_down { ", upside down" } else { "" }
    )
}

/// `X,Y,YAW_DEG[,upside-down]`.
fn parse_mount(text: &str) -> anyhow::Result<olivar::perception::Mount> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let bad = || {
        anyhow::anyhow!(
            "--lidar-mount {text:?}: expected X,Y,YAW_DEG or X,Y,YAW_DEG,upside-down (metres \
             forward and left of base_link, degrees counter-clockwise), e.g. 0.3,0,0"
        )
    };
    let (nums, flag) = match parts.as_slice() {
        [x, y, yaw] => ([*x, *y, *yaw], false),
        [x, y, yaw, "upside-down"] => ([*x, *y, *yaw], true),
        _ => return Err(bad()),
    };
    let mut v = [0.0; 3];
    for (slot, t) in v.iter_mut().zip(nums) {
        *slot = t
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(bad)?;
    }
    Ok(olivar::perception::Mount {
        x_m: v[0],
        y_m: v[1],
        yaw_rad: v[2].to_radians(),
        upside_down: flag,
    })
}
