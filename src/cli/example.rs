//! `olivar example`: solve the classic triangle adjustment with the engine and print the
//! solution table and the adjustment statistics.

use std::f64::consts::PI;
use std::process::ExitCode;

use num_dual::DualNum;
use olivar::engine::{Block, HessianMode, Problem, Settings, solve_with_observer};

/// Arguments of `olivar example`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct Args {
    /// Use the exact Lagrangian Hessian instead of Gauss-Newton.
    #[arg(long)]
    pub exact_hessian: bool,
    /// Add this many arc-seconds to the first observed angle (to see the w-test flag a blunder).
    #[arg(long, default_value_t = 0.0)]
    pub blunder_arcsec: f64,
}

/// The three interior angles of a plane triangle sum to pi.
struct AngleSum;

impl Block for AngleSum {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] + x[1] + x[2] - PI;
    }
}

const ARCSEC: f64 = PI / (180.0 * 3600.0);

fn dms(rad: f64) -> String {
    let total = rad.to_degrees() * 3600.0;
    let sign = if total < 0.0 { "-" } else { "" };
    let t = total.abs();
    let d = (t / 3600.0).floor();
    let m = ((t - d * 3600.0) / 60.0).floor();
    let s = t - d * 3600.0 - m * 60.0;
    format!("{sign}{d:>3.0}\u{b0} {m:02.0}' {s:05.2}\"")
}

/// Run `olivar example`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    // Observed angles (degrees, minutes, seconds) and standard deviations (arc-seconds).
    let observed = [
        ("alpha", (52.0, 18.0, 21.0), 2.0),
        ("beta", (71.0, 44.0, 47.0), 3.0),
        ("gamma", (55.0, 56.0, 40.0), 4.0),
    ];
    let mut p = Problem::new();
    let mut ids = Vec::new();
    for (k, (name, (d, m, s), sigma)) in observed.iter().enumerate() {
        let mut rad = (d + m / 60.0 + s / 3600.0) * PI / 180.0;
        if k == 0 {
            rad += args.blunder_arcsec * ARCSEC;
        }
        let sd = sigma * ARCSEC;
        ids.push(p.measured(*name, rad, sd * sd));
    }
    p.add_block("angle sum", &ids, AngleSum)?;
    let settings = Settings {
        hessian: if args.exact_hessian {
            HessianMode::Exact
        } else {
            HessianMode::GaussNewton
        },
        ..Settings::default()
    };
    let mut log = Vec::new();
    let sol = solve_with_observer(&p, &settings, |info| {
        log.push(info.clone());
        olivar::engine::ObserverAction::Continue
    })?;

    println!("Triangle adjustment: three measured angles must sum to 180 degrees.\n");
    println!("iter  objective      |c|_inf     stationarity  step");
    for i in &log {
        println!(
            "{:>4}  {:<13.6e}  {:<10.3e}  {:<12.3e}  {:.3}",
            i.iteration, i.objective, i.constraint_violation, i.stationarity, i.step_length
        );
    }
    println!(
        "\nstatus: {:?} after {} iterations\n",
        sol.status, sol.iterations
    );
    let stats = sol.statistics.as_ref();
    let cov = sol.covariance(&ids).ok();
    println!(
        "{:<6} {:>16} {:>8} {:>16} {:>10} {:>8} {:>10} {:>8}",
        "name", "observed", "sigma\"", "adjusted", "corr.\"", "sigma^\"", "redund.", "w"
    );
    for (k, id) in ids.iter().enumerate() {
        let v = &p.variables()[id.0];
        let (obs, var) = match v.kind {
            olivar::engine::VarKind::Measured { obs, var } => (obs, var),
            _ => (f64::NAN, f64::NAN),
        };
        let sig_hat = cov
            .as_ref()
            .map(|c| c[k * ids.len() + k].max(0.0).sqrt() / ARCSEC)
            .unwrap_or(f64::NAN);
        let red = stats.and_then(|s| s.redundancy[id.0]).unwrap_or(f64::NAN);
        let w = stats.and_then(|s| s.w[id.0]).unwrap_or(f64::NAN);
        println!(
            "{:<6} {:>16} {:>8.2} {:>16} {:>10.2} {:>8.2} {:>10.4} {:>8.3}",
            v.name,
            dms(obs),
            var.sqrt() / ARCSEC,
            dms(sol.value(*id)),
            sol.corrections[id.0] / ARCSEC,
            sig_hat,
            red,
            w
        );
    }
    let sum: f64 = ids.iter().map(|id| sol.value(*id)).sum();
    println!("\nsum of adjusted angles: {}", dms(sum));
    if let Some(s) = stats {
        println!("\ndegrees of freedom      r = {}", s.dof);
        println!("[pvv]                     = {:.6}", s.pvv);
        println!("variance factor  m0^2     = {:.6}", s.variance_factor);
        println!(
            "chi-square test ({:.0} %)   = [{:.4}, {:.4}] -> {}",
            settings.confidence * 100.0,
            s.chi2_interval.0,
            s.chi2_interval.1,
            if s.chi2_passed { "passed" } else { "FAILED" }
        );
        let flagged = s.flagged();
        if flagged.is_empty() {
            println!("w-test (|w| > {:.2}): no observation flagged", s.w_critical);
        } else {
            for (id, w) in flagged {
                println!(
                    "w-test (|w| > {:.2}): `{}` flagged, w = {:.2}",
                    s.w_critical,
                    p.variables()[id.0].name,
                    w
                );
            }
        }
    }
    Ok(if sol.is_optimal() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
