//! `olivar bench kkt|grove`: the reduced-vs-full KKT comparison on seeded corridors and the
//! global-vs-two-stage comparison on seeded groves, as user commands (docs/kkt-bench.md):
//! a table of median times, CSV, a log-log plot (SVG and PNG) and the machine's description.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use olivar::engine;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_corridor, noisy_measurements};
use olivar::grove::{
    self, AdjustSettings, Formulation, Method, corridor, corridor_obs_flat, reduced, solve_reduced,
};
use olivar::report::picture::{Axis, PALETTE, Series, line_plot};

use super::kkt::make_out_dir;

/// Arguments of `olivar bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand, Debug, Clone)]
enum What {
    /// Reduced 4N+1 vs lifted and inline full KKT on seeded horizontal corridors.
    Kkt(KktArgs),
    /// Global vs two-stage adjustment on seeded groves.
    Grove(GroveArgs),
}

/// Arguments of `olivar bench kkt`.
#[derive(clap::Args, Debug, Clone)]
struct KktArgs {
    /// Corridor sizes N (cells), comma-separated.
    #[arg(long, default_value = "10,30,100,300,1000")]
    cells: String,
    /// Runs per method and size (fewer once a method's runs at a size took 3 s).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Seed of the synthetic corridors.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Largest N for the inline formulation (its framing blocks read 4N+3 variables).
    #[arg(long, default_value_t = 100)]
    inline_max: usize,
    /// Largest N for the reduced 4N+1 system (dense: a (4N+1)^2 Jacobian and LU).
    #[arg(long, default_value_t = 1000)]
    reduced_max: usize,
    /// Output directory (created if missing).
    #[arg(long, default_value = "olivar-bench")]
    out: PathBuf,
}

/// Arguments of `olivar bench grove`.
#[derive(clap::Args, Debug, Clone)]
struct GroveArgs {
    /// Grove sizes `RxT` (rows x trees per row), comma-separated.
    #[arg(long, default_value = "10x30,100x100,300x300")]
    sizes: String,
    /// Runs per method and size (fewer once a method's runs at a size took 3 s).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Seed of the synthetic groves and measurements.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long, default_value = "olivar-bench")]
    out: PathBuf,
}

/// Largest corridor `olivar bench kkt` accepts (the lifted solve of 3000 cells takes seconds).
const MAX_CELLS: usize = 20_000;
/// Largest grove `olivar bench grove` accepts, in trees.
const MAX_TREES: usize = 1_000_000;
/// A method stops repeating at a size once its runs there took this long in all.
const BUDGET: Duration = Duration::from_secs(3);

/// Run `olivar bench`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    match &args.what {
        What::Kkt(a) => bench_kkt(a),
        What::Grove(a) => bench_grove(a),
    }
}

/// Parse a comma-separated list of sizes with `one`, naming the option on error.
fn parse_list<T>(
    option: &str,
    text: &str,
    one: impl Fn(&str) -> Result<T, String>,
) -> anyhow::Result<Vec<T>> {
    let items: Vec<&str> = text.split(',').map(str::trim).collect();
    if items.iter().all(|s| s.is_empty()) {
        bail!("{option} is empty: give a comma-separated list");
    }
    items
        .iter()
        .enumerate()
        .map(|(i, s)| one(s).map_err(|e| anyhow::anyhow!("{option}, item {} ({s:?}): {e}", i + 1)))
        .collect()
}

fn parse_cells(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| "not a whole number of cells".to_string())?;
    if !(1..=MAX_CELLS).contains(&n) {
        return Err(format!("a corridor needs 1 to {MAX_CELLS} cells"));
    }
    Ok(n)
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (r, t) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| "expected ROWSxTREES, e.g. 100x100".to_string())?;
    let r: usize = r.trim().parse().map_err(|_| "rows is not a whole number")?;
    let t: usize = t
        .trim()
        .parse()
        .map_err(|_| "trees per row is not a whole number")?;
    if r < 2 || t < 2 {
        return Err("a grove needs at least 2 rows of 2 trees".into());
    }
    match r.checked_mul(t) {
        Some(n) if n <= MAX_TREES => Ok((r, t)),
        _ => Err(format!("more than {MAX_TREES} trees")),
    }
}

/// Cores, CPU model, olivar's version and the command line.
fn machine() -> Vec<String> {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let profile = if cfg!(debug_assertions) {
        "debug build: times are not representative"
    } else {
        "release build"
    };
    vec![
        format!("olivar {} ({profile})", env!("CARGO_PKG_VERSION")),
        format!("machine: {cores} logical cores, {cpu}"),
        format!(
            "command: olivar {}",
            std::env::args().skip(1).collect::<Vec<_>>().join(" ")
        ),
    ]
}

/// One method at one size.
struct Row {
    method: &'static str,
    size: String,
    /// The plot's abscissa (cells or trees).
    x: f64,
    times: Vec<Duration>,
    iterations: usize,
    status: String,
    /// Method-specific comparison figures.
    extra: Vec<f64>,
}

impl Row {
    fn median_ms(&self) -> f64 {
        let mut t: Vec<f64> = self.times.iter().map(|d| d.as_secs_f64() * 1e3).collect();
        t.sort_by(f64::total_cmp);
        match t.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => t[n / 2],
            n => 0.5 * (t[n / 2 - 1] + t[n / 2]),
        }
    }
    fn min_ms(&self) -> f64 {
        self.times
            .iter()
            .map(|d| d.as_secs_f64() * 1e3)
            .fold(f64::INFINITY, f64::min)
    }
}

/// Time `f` up to `repeats` times (at least once, stopping once the runs took [`BUDGET`]).
fn timed<T>(
    repeats: usize,
    bar: &ProgressBar,
    mut f: impl FnMut() -> anyhow::Result<T>,
) -> anyhow::Result<(Vec<Duration>, T)> {
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    let mut spent = Duration::ZERO;
    for k in 0..repeats {
        let t = Instant::now();
        let out = f()?;
        let dt = t.elapsed();
        times.push(dt);
        last = Some(out);
        spent += dt;
        bar.inc(1);
        if spent >= BUDGET {
            bar.inc((repeats - k - 1) as u64);
            break;
        }
    }
    match last {
        Some(v) => Ok((times, v)),
        None => bail!("no run"),
    }
}

fn progress(total: usize) -> ProgressBar {
    let bar = ProgressBar::new(total as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs {elapsed} {msg}") {
        bar.set_style(style);
    }
    bar
}

fn ensure_repeats(repeats: usize) -> anyhow::Result<()> {
    if repeats == 0 || repeats > 1000 {
        bail!("--repeats must be between 1 and 1000 (got {repeats})");
    }
    Ok(())
}

/// Write the report text, the CSV and the plot; returns the paths.
fn write_outputs(
    out: &Path,
    stem: &str,
    report: &str,
    csv_header: &[&str],
    csv_rows: &[Vec<String>],
    plot: (&str, &str, Axis, Axis, Vec<Series>),
) -> anyhow::Result<Vec<PathBuf>> {
    let txt = out.join(format!("{stem}.txt"));
    std::fs::write(&txt, report).with_context(|| format!("cannot write {}", txt.display()))?;
    let csv_path = out.join(format!("{stem}.csv"));
    let mut w = csv::Writer::from_path(&csv_path)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    w.write_record(csv_header)?;
    for r in csv_rows {
        w.write_record(r)?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    let (title, subtitle, x, y, series) = plot;
    let scene = line_plot(title, subtitle, &x, &y, &series);
    let svg = out.join(format!("{stem}.svg"));
    let png = out.join(format!("{stem}.png"));
    scene
        .write_svg(&svg)
        .with_context(|| format!("cannot write {}", svg.display()))?;
    scene
        .write_png(&png)
        .with_context(|| format!("cannot write {}", png.display()))?;
    Ok(vec![txt, csv_path, svg, png])
}

/// Log axis bounds covering `values` (positive, finite), widened to whole decades.
fn log_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (1.0, 10.0);
    }
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    (lo, hi)
}

fn series(rows: &[Row], methods: &[&'static str]) -> Vec<Series> {
    methods
        .iter()
        .enumerate()
        .map(|(i, m)| Series {
            label: (*m).to_string(),
            points: rows
                .iter()
                .filter(|r| r.method == *m)
                .map(|r| (r.x, r.median_ms()))
                .collect(),
            color: PALETTE[i % PALETTE.len()],
            dashed: false,
        })
        .collect()
}

fn bench_kkt(args: &KktArgs) -> anyhow::Result<ExitCode> {
    let cells = parse_list("--cells", &args.cells, parse_cells)?;
    ensure_repeats(args.repeats)?;
    make_out_dir(&args.out)?;
    let report = start_report();
    let runs: usize = cells
        .iter()
        .map(|&n| {
            args.repeats
                * (1 + usize::from(n <= args.reduced_max) + usize::from(n <= args.inline_max))
        })
        .sum();
    let bar = progress(runs);
    let (rows, skipped, ok) = kkt_rows(args, &cells, &bar)?;
    bar.finish_and_clear();
    let mut table = format!(
        "\nseeded horizontal corridors (seed {}), up to {} runs each, wall time\n{:<13} {:>6} {:>5} {:>12} {:>12} {:>5}  {:<10} {:>13}\n",
        args.seed,
        args.repeats,
        "method",
        "N",
        "runs",
        "median ms",
        "min ms",
        "iter",
        "status",
        "max |d| vs 4N+1"
    );
    for r in &rows {
        writeln!(
            table,
            "{:<13} {:>6} {:>5} {:>12.3} {:>12.3} {:>5}  {:<10} {:>13}",
            r.method,
            r.size,
            r.times.len(),
            r.median_ms(),
            r.min_ms(),
            r.iterations,
            r.status,
            if r.extra[0].is_nan() {
                "-".to_string()
            } else {
                format!("{:.2e}", r.extra[0])
            }
        )?;
    }
    for s in &skipped {
        writeln!(table, "skipped: {s}")?;
    }
    print!("{table}");
    finish(
        &args.out,
        "bench_kkt",
        report + &table,
        &rows,
        &["cells", "iterations", "status", "max_diff_vs_reduced"],
        |r| {
            vec![
                r.iterations.to_string(),
                r.status.clone(),
                format!("{:e}", r.extra[0]),
            ]
        },
        (
            "Horizontal corridor: reduced 4N+1 vs full KKT (median wall time)",
            "cells N",
            &["reduced 4N+1", "lifted KKT", "inline KKT"],
        ),
    )?;
    let agree = rows
        .iter()
        .all(|r| r.extra[0].is_nan() || r.extra[0] < 1e-8);
    if !agree {
        eprintln!("the full KKT corrections differ from the reduced ones by 1e-8 or more");
    }
    Ok(if ok && agree {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Time the reduced 4N+1 system and the lifted and inline KKT solves of a seeded corridor
/// of each size: the rows (the KKT ones with their largest difference from the reduced
/// corrections), the runs skipped by `--reduced-max` / `--inline-max`, and whether every
/// solve converged.
fn kkt_rows(
    args: &KktArgs,
    cells: &[usize],
    bar: &ProgressBar,
) -> anyhow::Result<(Vec<Row>, Vec<String>, bool)> {
    let settings = engine::Settings {
        statistics: false,
        rank_check: false,
        ..engine::Settings::default()
    };
    let mut rows: Vec<Row> = Vec::new();
    let mut skipped = Vec::new();
    let mut ok = true;
    for &n in cells {
        let (obs, p0, pn) = noisy_corridor(n, args.seed)
            .with_context(|| format!("generating a corridor of {n} cells"))?;
        let mut reference = None;
        if n <= args.reduced_max {
            bar.set_message(format!("reduced N = {n}"));
            let (times, sol) = timed(args.repeats, bar, || {
                Ok(solve_reduced(&obs, p0, pn, &reduced::Settings::default())?)
            })?;
            ok &= sol.status == reduced::Status::Converged;
            reference = Some(corridor_obs_flat(&sol.adjusted));
            rows.push(Row {
                method: "reduced 4N+1",
                size: n.to_string(),
                x: n as f64,
                times,
                iterations: sol.iterations,
                status: sol.status.to_string(),
                extra: vec![0.0],
            });
        } else {
            skipped.push(format!(
                "reduced 4N+1 at N = {n}: above --reduced-max {}",
                args.reduced_max
            ));
        }
        for (name, formulation) in [
            ("lifted KKT", Formulation::Lifted),
            ("inline KKT", Formulation::Inline),
        ] {
            if formulation == Formulation::Inline && n > args.inline_max {
                skipped.push(format!(
                    "inline KKT at N = {n}: above --inline-max {} (O(N^3) per iteration)",
                    args.inline_max
                ));
                continue;
            }
            bar.set_message(format!("{name} N = {n}"));
            let mut cp = corridor::horizontal(&obs, p0, pn, formulation)?;
            cp.covariances = false;
            let (times, full) = timed(args.repeats, bar, || Ok(cp.solve(&settings)?))?;
            ok &= full.solution.converged();
            let diff = reference.as_ref().map_or(f64::NAN, |r| {
                corridor_obs_flat(&full.corrected)
                    .iter()
                    .zip(r)
                    .fold(0.0f64, |m, (a, b)| m.max((a.mean - b.mean).abs()))
            });
            rows.push(Row {
                method: name,
                size: n.to_string(),
                x: n as f64,
                times,
                iterations: full.solution.iterations,
                status: full.solution.status.name().to_string(),
                extra: vec![diff],
            });
        }
    }
    Ok((rows, skipped, ok))
}

fn bench_grove(args: &GroveArgs) -> anyhow::Result<ExitCode> {
    let sizes = parse_list("--sizes", &args.sizes, parse_size)?;
    ensure_repeats(args.repeats)?;
    make_out_dir(&args.out)?;
    let report = start_report();
    let bar = progress(2 * args.repeats * sizes.len());
    let (rows, ok) = grove_rows(args, &sizes, &bar)?;
    bar.finish_and_clear();
    let mut table = format!(
        "\nseeded jittered groves (seed {}), olivar adjust without snooping, up to {} runs each, wall time\n{:<10} {:>9} {:>5} {:>12} {:>12} {:>10} {:>10} {:>17}\n",
        args.seed,
        args.repeats,
        "method",
        "size",
        "runs",
        "median ms",
        "min ms",
        "rms cm",
        "max cm",
        "max |map diff| cm"
    );
    for r in &rows {
        writeln!(
            table,
            "{:<10} {:>9} {:>5} {:>12.1} {:>12.1} {:>10.2} {:>10.2} {:>17.2}",
            r.method,
            r.size,
            r.times.len(),
            r.median_ms(),
            r.min_ms(),
            r.extra[0] * 100.0,
            r.extra[1] * 100.0,
            r.extra[2] * 100.0
        )?;
    }
    print!("{table}");
    finish(
        &args.out,
        "bench_grove",
        report + &table,
        &rows,
        &["size", "rms_error_m", "max_error_m", "max_map_difference_m"],
        |r| r.extra.iter().map(|e| format!("{e:e}")).collect(),
        (
            "Whole grove: global vs two-stage adjustment (median wall time)",
            "trees",
            &["global", "two-stage"],
        ),
    )?;
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Time the global and the two-stage adjustment of a seeded jittered grove of each size:
/// the rows (with the map's rms and largest error against the truth and the largest
/// difference between the two maps) and whether every adjustment succeeded.
fn grove_rows(
    args: &GroveArgs,
    sizes: &[(usize, usize)],
    bar: &ProgressBar,
) -> anyhow::Result<(Vec<Row>, bool)> {
    let mut rows: Vec<Row> = Vec::new();
    let mut ok = true;
    for &(r, t) in sizes {
        bar.set_message(format!("simulating {r}x{t}"));
        let g = jittered_grove(r, t, 6.0, 4.0, 0.2, args.seed);
        let ms = noisy_measurements(&g, &NoiseModel::default(), args.seed.wrapping_add(1))
            .with_context(|| format!("simulating measurements of a {r}x{t} grove"))?;
        let corners = g.corners().context("the grove has no corners")?;
        let mut maps = Vec::new();
        for (name, method) in [("global", Method::Global), ("two-stage", Method::TwoStage)] {
            bar.set_message(format!("{name} {r}x{t}"));
            let settings = AdjustSettings {
                method,
                snooping: false,
                ..AdjustSettings::default()
            };
            let result = timed(args.repeats, bar, || {
                Ok(grove::adjust(&ms, &corners, &settings)?)
            });
            let (times, adj) = match result {
                Ok(v) => v,
                Err(e) => {
                    ok = false;
                    bar.println(format!("{name} {r}x{t}: {e:#}"));
                    continue;
                }
            };
            let Some(res) = (match method {
                Method::Global => adj.global,
                _ => adj.two_stage,
            }) else {
                bail!("{name}: the adjustment returned no map");
            };
            let errs: Vec<f64> = res
                .map
                .trees
                .iter()
                .zip(&g.trees)
                .filter(|(m, _)| !m.fictitious)
                .map(|(m, tr)| (m.pos[0] - tr.pos[0]).hypot(m.pos[1] - tr.pos[1]))
                .collect();
            let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
            let max = errs.iter().fold(0.0f64, |m, e| m.max(*e));
            maps.push(res.map.clone());
            rows.push(Row {
                method: name,
                size: format!("{r}x{t}"),
                x: (r * t) as f64,
                times,
                iterations: 0,
                status: "ok".into(),
                extra: vec![rms, max, f64::NAN],
            });
        }
        if let [a, b] = &maps[..] {
            let d = a
                .trees
                .iter()
                .zip(&b.trees)
                .map(|(p, q)| (p.pos[0] - q.pos[0]).hypot(p.pos[1] - q.pos[1]))
                .fold(0.0f64, f64::max);
            let k = rows.len();
            rows[k - 1].extra[2] = d;
            rows[k - 2].extra[2] = d;
        }
    }
    Ok((rows, ok))
}

/// The machine's description, printed and returned as the report's start.
fn start_report() -> String {
    let mut report = String::new();
    for l in machine() {
        println!("{l}");
        report.push_str(&l);
        report.push('\n');
    }
    report
}

/// Write the report, the CSV (method, the size under `columns[0]`, runs, median and min ms,
/// then `columns[1..]` from `extra`) and the log-log plot of median times (`title`,
/// abscissa label, one series per method) into `out` as `stem.*`; print the paths written.
fn finish(
    out: &Path,
    stem: &str,
    report: String,
    rows: &[Row],
    columns: &[&str],
    extra: impl Fn(&Row) -> Vec<String>,
    (title, x_label, methods): (&str, &str, &[&'static str]),
) -> anyhow::Result<()> {
    let mut header = vec!["method", columns[0], "runs", "median_ms", "min_ms"];
    header.extend(&columns[1..]);
    let csv_rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let mut row = vec![
                r.method.to_string(),
                r.size.clone(),
                r.times.len().to_string(),
                format!("{:.6}", r.median_ms()),
                format!("{:.6}", r.min_ms()),
            ];
            row.extend(extra(r));
            row
        })
        .collect();
    let (xlo, xhi) = log_range(rows.iter().map(|r| r.x));
    let (ylo, yhi) = log_range(rows.iter().map(Row::median_ms));
    let subtitle = machine()[..2].join("; ");
    let written = write_outputs(
        out,
        stem,
        &report,
        &header,
        &csv_rows,
        (
            title,
            &subtitle,
            Axis::log(x_label, xlo, xhi),
            Axis::log("median time (ms)", ylo, yhi),
            series(rows, methods),
        ),
    )?;
    for w in written {
        println!("wrote {}", w.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_lists_parse_and_bad_ones_name_the_item() {
        assert_eq!(
            parse_list("--cells", "10, 30,100", parse_cells).unwrap(),
            [10, 30, 100]
        );
        let e = parse_list("--cells", "10,0", parse_cells).unwrap_err();
        assert!(e.to_string().contains("--cells, item 2 (\"0\")"), "{e}");
        assert!(parse_list("--cells", "", parse_cells).is_err());
        assert!(parse_list("--cells", "99999999", parse_cells).is_err());
        assert_eq!(
            parse_list("--sizes", "10x30,3X4", parse_size).unwrap(),
            [(10, 30), (3, 4)]
        );
        for bad in ["10", "1x30", "100000x100000", "ax3"] {
            assert!(parse_list("--sizes", bad, parse_size).is_err(), "{bad}");
        }
    }

    #[test]
    fn medians_of_odd_and_even_counts() {
        let row = |ms: &[u64]| Row {
            method: "m",
            size: String::new(),
            x: 1.0,
            times: ms.iter().map(|&m| Duration::from_millis(m)).collect(),
            iterations: 0,
            status: String::new(),
            extra: vec![],
        };
        assert_eq!(row(&[5, 1, 3]).median_ms(), 3.0);
        assert_eq!(row(&[4, 1, 3, 2]).median_ms(), 2.5);
        assert_eq!(row(&[4, 1, 3, 2]).min_ms(), 1.0);
    }
}
