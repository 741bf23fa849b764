//! The SQP / Newton-KKT loop.
//!
//! Each iteration at `x_k`: evaluate residuals `c` and Jacobian `J` with dual numbers, refill and
//! factor the KKT matrix (see [`super::kkt`]), solve for the step `dx` and the new multiplier
//! estimate `lambda+`. Stop when `|c|_inf <= feasibility_tol` and the scaled stationarity of
//! `(x_k, lambda+)` is below `stationarity_tol`; otherwise globalise with an l1 merit function
//! `phi = objective/2 + rho |c|_1` (rho above `|lambda+|_inf`), Armijo backtracking, and a
//! second-order correction at each rejected trial step length (Maratos effect).
//!
//! Scaled stationarity: for measured variable i, `|(x_i - z_i) + V_i (J^T lambda)_i| /
//! sqrt(V_i)` (the step still to take, in standard deviations); for free variable j,
//! `|(J^T lambda)_j| / (1 + |lambda|_inf)`; the largest of them divided by the problem's
//! scale (see [`stationarity`]).
//!
//! Hessians: Gauss-Newton, the exact Lagrangian Hessian, or Gauss-Newton with a secant
//! correction ([`super::secant`]). An exact or secant step that fails (its system breaks
//! down, or the line search finds no decrease along it) is replaced by the Gauss-Newton step
//! from the same point.

use std::sync::Arc;
use std::time::Instant;

use super::kkt::{Form, Kkt, Role, Structure};
use super::linalg::SolveInfo;
use super::secant::{self, Secant};
use super::solution::{Linearization, Timings};
use super::stats;
use super::{
    Error, HessianMode, IterationInfo, KktStrategy, ObserverAction, Problem, Settings, Solution,
    Status, VarKind,
};

/// Solve a problem with the given settings.
pub fn solve(problem: &Problem, settings: &Settings) -> Result<Solution, Error> {
    solve_with_observer(problem, settings, |_| ObserverAction::Continue)
}

/// The variables' part of [`validate`]: finite values and variances, magnitudes the
/// feasibility test can resolve. Returns whether any variable is measured. The inequality
/// path calls it too.
pub(super) fn validate_variables(problem: &Problem, tol: f64) -> Result<bool, Error> {
    let mut any_measured = false;
    let limit = (tol / f64::EPSILON).max(FEAS_CAP / FEAS_FLOOR);
    for (index, v) in problem.vars.iter().enumerate() {
        let value = match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        };
        if value.is_finite() && value.abs() > limit {
            return Err(Error::ValueTooLarge {
                name: v.name.to_string(),
                index,
                value,
                spacing: f64::EPSILON * value.abs(),
                tolerance: tol.max(FEAS_CAP),
                limit,
            });
        }
        match v.kind {
            VarKind::Measured { obs, var } => {
                any_measured = true;
                if !obs.is_finite() {
                    return Err(Error::NonFiniteObservation {
                        name: v.name.to_string(),
                        index,
                        value: obs,
                    });
                }
                if !(var.is_finite() && var > 0.0) {
                    return Err(Error::BadVariance {
                        name: v.name.to_string(),
                        index,
                        variance: var,
                    });
                }
            }
            VarKind::Free { init: value } | VarKind::Fixed { value } => {
                if !value.is_finite() {
                    return Err(Error::NonFiniteValue {
                        name: v.name.to_string(),
                        index,
                        value,
                    });
                }
            }
        }
    }
    Ok(any_measured)
}

/// Check the problem's data before solving: finite values and variances, magnitudes whose
/// round-off the feasibility test can absorb (see [`Error::ValueTooLarge`]), constraints that
/// read known variables, free variables that some block reads.
pub(crate) fn validate(problem: &Problem, tol: f64) -> Result<(), Error> {
    let any_measured = validate_variables(problem, tol)?;
    if problem.blocks.is_empty() {
        return Err(Error::NoConstraints);
    }
    if !any_measured {
        return Err(Error::NoMeasurements);
    }
    let mut read = vec![false; problem.vars.len()];
    for b in &problem.blocks {
        if b.vars.is_empty() || b.block.residuals() == 0 {
            return Err(Error::EmptyBlock {
                block: b.name.to_string(),
            });
        }
        for v in problem.vars_of(b) {
            if v.0 >= problem.vars.len() {
                return Err(Error::UnknownVariable {
                    block: b.name.to_string(),
                    index: v.0,
                    count: problem.vars.len(),
                });
            }
            read[v.0] = true;
        }
    }
    for (index, v) in problem.vars.iter().enumerate() {
        if matches!(v.kind, VarKind::Free { .. }) && !read[index] {
            return Err(Error::UnconstrainedFree {
                name: v.name.to_string(),
                index,
            });
        }
    }
    Ok(())
}

/// Blocks per parallel task; below two tasks' worth the evaluation runs serially.
const PAR_CHUNK: usize = 8192;

/// What an evaluation pass computes for each block.
#[derive(Clone, Copy)]
enum Pass<'a> {
    /// Residuals and Jacobian.
    Jacobian,
    /// Residuals only.
    Residuals,
    /// Hessian of `lambda^T c` (per-block offsets into the output).
    Hessian(&'a [f64], &'a [usize]),
}

/// Evaluation routines over a problem (serial or rayon-parallel over block chunks).
struct Evaluator<'a> {
    problem: &'a Problem,
    s: &'a Structure,
}

impl Evaluator<'_> {
    /// Evaluate blocks `range` into `out_a` (residual rows of those blocks) and `out_b`
    /// (their Jacobian or Hessian entries). Returns the first block with a non-finite value.
    fn run_range(
        &self,
        pass: Pass<'_>,
        x: &[f64],
        range: std::ops::Range<usize>,
        out_a: &mut [f64],
        out_b: &mut [f64],
    ) -> Result<(), usize> {
        let s = self.s;
        let mut xb = vec![0.0; s.max_arity];
        let (r0, b0) = match pass {
            Pass::Hessian(_, hp) => (s.row_ptr[range.start], hp[range.start]),
            _ => (s.row_ptr[range.start], s.jac_ptr[range.start]),
        };
        for bi in range {
            let b = &self.problem.blocks[bi];
            let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
            let k = vars.len();
            for (j, &v) in vars.iter().enumerate() {
                xb[j] = x[v as usize];
            }
            let rows = s.row_ptr[bi] - r0..s.row_ptr[bi + 1] - r0;
            match pass {
                Pass::Jacobian => {
                    let r = &mut out_a[rows];
                    let jb = &mut out_b[s.jac_ptr[bi] - b0..s.jac_ptr[bi + 1] - b0];
                    b.block.jacobian(&xb[..k], r, jb);
                    if !(r.iter().all(|v| v.is_finite()) && jb.iter().all(|v| v.is_finite())) {
                        return Err(bi);
                    }
                }
                Pass::Residuals => {
                    let r = &mut out_a[rows];
                    b.block.eval_f64(&xb[..k], r);
                    if !r.iter().all(|v| v.is_finite()) {
                        return Err(bi);
                    }
                }
                Pass::Hessian(lambda, hp) => {
                    let l = &lambda[s.row_ptr[bi]..s.row_ptr[bi + 1]];
                    let h = &mut out_b[hp[bi] - b0..hp[bi + 1] - b0];
                    b.block.lagrangian_hessian(&xb[..k], l, h);
                    if !h.iter().all(|v| v.is_finite()) {
                        return Err(bi);
                    }
                }
            }
        }
        Ok(())
    }

    fn run(
        &self,
        pass: Pass<'_>,
        x: &[f64],
        out_a: &mut [f64],
        out_b: &mut [f64],
    ) -> Result<(), usize> {
        let s = self.s;
        let nb = s.num_blocks();
        if nb < 2 * PAR_CHUNK || rayon::current_num_threads() < 2 {
            return self.run_range(pass, x, 0..nb, out_a, out_b);
        }
        let bptr: &[usize] = match pass {
            Pass::Hessian(_, hp) => hp,
            _ => &s.jac_ptr,
        };
        let mut tasks = Vec::with_capacity(nb / PAR_CHUNK + 1);
        let (mut rest_a, mut rest_b) = (out_a, out_b);
        let mut start = 0;
        while start < nb {
            let end = (start + PAR_CHUNK).min(nb);
            let (a, ra) = rest_a.split_at_mut(s.row_ptr[end] - s.row_ptr[start]);
            let len_b = match pass {
                Pass::Residuals => 0,
                _ => bptr[end] - bptr[start],
            };
            let (b, rb) = rest_b.split_at_mut(len_b);
            tasks.push((start..end, a, b));
            rest_a = ra;
            rest_b = rb;
            start = end;
        }
        use rayon::prelude::*;
        tasks
            .into_par_iter()
            .map(|(range, a, b)| self.run_range(pass, x, range, a, b))
            .reduce(
                || Ok(()),
                |p, q| match (p, q) {
                    (Err(a), Err(b)) => Err(a.min(b)),
                    (Err(a), _) | (_, Err(a)) => Err(a),
                    _ => Ok(()),
                },
            )
    }

    /// Residuals and Jacobian at `x`; on a non-finite value, the offending block index.
    fn jacobian(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]) -> Result<(), usize> {
        self.run(Pass::Jacobian, x, res, jac)
    }

    /// Residuals only.
    fn residuals(&self, x: &[f64], res: &mut [f64]) -> Result<(), usize> {
        self.run(Pass::Residuals, x, res, &mut [])
    }

    /// Per-block Hessians of `lambda^T c` into `hess` at offsets `hp`.
    fn hessians(
        &self,
        x: &[f64],
        lambda: &[f64],
        hess: &mut [f64],
        hp: &[usize],
    ) -> Result<(), usize> {
        let mut dummy = vec![0.0; self.s.num_rows()];
        self.run(Pass::Hessian(lambda, hp), x, &mut dummy, hess)
    }
}

/// Feasibility test, in the rows' own units: row i passes when `|c_i| <= tol`, or, when
/// round-off makes that unreachable, `|c_i| <= min(FEAS_FLOOR * sum_j |J_ij x_j|, FEAS_CAP)`
/// (its terms' round-off floor, never above [`FEAS_CAP`]). An uncapped floor let a violated
/// row (0.36 m) pass next to a free angle of 1e15 rad; values that large are refused by
/// [`validate`].
fn feasible(s: &Structure, jac: &[f64], x: &[f64], res: &[f64], tol: f64) -> bool {
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            let c = res[s.row_ptr[bi] + i].abs();
            if c <= tol {
                continue;
            }
            let row = &jac[s.jac_ptr[bi] + i * k..s.jac_ptr[bi] + (i + 1) * k];
            let mag: f64 = row
                .iter()
                .zip(vars)
                .map(|(a, &v)| (a * x[v as usize]).abs())
                .sum();
            if c.is_nan() || c > (FEAS_FLOOR * mag).min(FEAS_CAP) {
                return false;
            }
        }
    }
    true
}

/// Sum over all rows of the magnitudes of their linearised terms, `sum_k sum_j |J_kj x_j|`:
/// the scale of the residuals' round-off.
fn residual_scale(s: &Structure, jac: &[f64], x: &[f64]) -> f64 {
    let mut total = 0.0;
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        let rows = s.row_ptr[bi + 1] - s.row_ptr[bi];
        for (a, &v) in jac[s.jac_ptr[bi]..s.jac_ptr[bi] + rows * k]
            .iter()
            .zip(vars.iter().cycle())
        {
            total += (a * x[v as usize]).abs();
        }
    }
    total
}

/// [`HessianMode::Auto`] never switches when a block reads more variables than this: the
/// exact Hessian costs `k (k + 1) / 2` hyper-dual evaluations of a block of arity `k` (an
/// inline corridor's framing blocks read up to `4N + 3`).
pub(super) const AUTO_MAX_ARITY: usize = 32;

/// Tightest relative residual asked of a solve with a stale factor.
const STALE_TOL_MIN: f64 = 1e-14;

/// Loosest relative residual asked of a solve with a stale factor, for a well-conditioned
/// normal matrix (the bound is also `0.1 / cond`: the residual bounds the step's relative
/// error only up to the condition number). A fixed 1e-4 made the ill-conditioned steps of a
/// 1000-row chain (condition 4e10) no better than noise; a fixed 1e-8 over-solves the steps of
/// well-conditioned groves far from their optimum.
const STALE_TOL_MAX: f64 = 1e-4;

/// The condition number assumed for the inexact tolerance of a step preconditioned by the
/// single-precision factor, when no estimate was made: CG converges in a few steps with it
/// only while `f32::EPSILON * cond` is well below 1 (the grove's normal matrices: 5e5 at
/// 100 x 100 trees).
const SINGLE_CONDITION: f64 = 1e6;

/// The normal form is left for the reduced (or full) one when the 1-norm condition estimate
/// of its equilibrated matrix exceeds this: its solves would keep about 4 digits.
const NORMAL_MAX_CONDITION: f64 = 1e12;

/// [`HessianMode::Auto`] switches to the exact Hessian after this many consecutive iterations
/// that each reduce the scaled stationarity by less than half, damped or not. (Counting only
/// full steps, on the reasoning that slow progress while the line search damps is
/// globalisation, left the 3000-cell lifted corridor at `MaxIterations`: its Gauss-Newton
/// steps are damped because they overshoot, which the exact Hessian cures.)
const AUTO_SLOW_STEPS: usize = 3;

/// Relative round-off noise allowed in the merit function's sufficient-decrease test.
const PHI_NOISE: f64 = 1e-13;

/// Relative round-off floor of a residual's evaluation (about 450 ulp of its terms): the
/// feasibility test's allowance beyond the tolerance (capped at [`FEAS_CAP`]) and the merit
/// function's noise allowance.
pub(crate) const FEAS_FLOOR: f64 = 1e-13;

/// The largest violation, in a row's own units, that the feasibility test ever accepts as
/// round-off (when its terms are large); values above `FEAS_CAP / FEAS_FLOOR` (1e7) are
/// refused before solving, so the cap is reachable.
pub(crate) const FEAS_CAP: f64 = 1e-6;

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Objective `sum (x - z)^2 / V` and the measured corrections `r = x_m - z`.
fn objective(s: &Structure, x: &[f64], r: &mut [f64]) -> f64 {
    let mut f = 0.0;
    for (im, &v) in s.measured.iter().enumerate() {
        r[im] = x[v as usize] - s.obs[im];
        f += r[im] * r[im] / s.var[im];
    }
    f
}

/// `J^T lambda` per measured / free variable.
fn jt_lambda(s: &Structure, jac: &[f64], lambda: &[f64], gm: &mut [f64], gf: &mut [f64]) {
    gm.fill(0.0);
    gf.fill(0.0);
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            let l = lambda[s.row_ptr[bi] + i];
            for (j, &v) in vars.iter().enumerate() {
                let d = jac[s.jac_ptr[bi] + i * k + j] * l;
                match s.roles[v as usize] {
                    Role::Measured(im) => gm[im as usize] += d,
                    Role::Free(f) => gf[f as usize] += d,
                    Role::Fixed => {}
                }
            }
        }
    }
}

/// IPOPT's `s_max`: multipliers averaging more than this (in absolute value) scale the
/// stationarity test down in proportion.
const S_MAX: f64 = 100.0;

/// Scaled stationarity of `(x, lambda)`: the largest residual of `grad f + J^T lambda = 0`
/// in each variable's scale (for a measured variable `|r_i / V_i + (J^T lambda)_i| sqrt(V_i)`,
/// the step still to take in standard deviations; for a free one `|(J^T lambda)_j| / (1 +
/// |lambda|_inf)`), divided by IPOPT's `s_d = max(S_MAX, |lambda|_1 / m) / S_MAX`: the
/// residual's terms grow with the multipliers, and so does its computed value's error.
fn stationarity(s: &Structure, jac: &[f64], r: &[f64], lambda: &[f64]) -> f64 {
    let mut g = (vec![0.0; s.measured.len()], vec![0.0; s.free.len()]);
    stationarity_in(s, jac, r, lambda, &mut g)
}

/// [`stationarity`] with the buffers of `J^T lambda` (measured, free) given.
fn stationarity_in(
    s: &Structure,
    jac: &[f64],
    r: &[f64],
    lambda: &[f64],
    (gm, gf): &mut (Vec<f64>, Vec<f64>),
) -> f64 {
    gm.resize(s.measured.len(), 0.0);
    gf.resize(s.free.len(), 0.0);
    jt_lambda(s, jac, lambda, gm, gf);
    let mut st = 0.0f64;
    for im in 0..gm.len() {
        let v = s.var[im];
        st = st.max((r[im] + v * gm[im]).abs() / v.sqrt());
    }
    let ln = 1.0 + inf_norm(lambda);
    for g in gf.iter() {
        st = st.max(g.abs() / ln);
    }
    let l1: f64 = lambda.iter().map(|v| v.abs()).sum();
    let s_d = (l1 / lambda.len().max(1) as f64).max(S_MAX) / S_MAX;
    st / s_d
}

/// Solve, reporting each iteration to `observer` (which may stop the run).
pub fn solve_with_observer<F>(
    problem: &Problem,
    settings: &Settings,
    observer: F,
) -> Result<Solution, Error>
where
    F: FnMut(&IterationInfo) -> ObserverAction,
{
    let sol = if problem.has_inequalities() {
        super::qp::solve(problem, settings, observer)?
    } else {
        solve_equalities(problem, settings, observer)?
    };
    super::claim::debug_check(problem, settings, &sol);
    Ok(sol)
}

/// [`solve_with_observer`] of a problem without inequalities.
fn solve_equalities<F>(
    problem: &Problem,
    settings: &Settings,
    mut observer: F,
) -> Result<Solution, Error>
where
    F: FnMut(&IterationInfo) -> ObserverAction,
{
    let t_start = Instant::now();
    settings.validate()?;
    validate(problem, settings.feasibility_tol)?;
    let s = Structure::new(problem);
    let mut sqp = Sqp::new(problem, settings, &s, t_start)?;
    let (status, iterations) = sqp.iterate(&mut observer)?;
    let end = sqp.into_end(status, iterations);
    finish(problem, settings, s, end, t_start)
}

/// Why an iteration's factorisation and step ended the run.
enum StepFailure {
    /// A status to end with (the factorisation at `x_k` is not usable).
    Status(Status),
    /// A set-up error (building another KKT form).
    Error(Error),
}

/// The SQP loop's state: the problem's structure, the KKT system and its form, the iterate
/// `x_k` with its residuals, Jacobian and multipliers, and the work buffers of the step and
/// the line search.
struct Sqp<'a> {
    problem: &'a Problem,
    settings: &'a Settings,
    s: &'a Structure,
    ev: Evaluator<'a>,
    tm: Timings,
    kkt: Kkt,
    /// The Gauss-Newton form in use, and the form without the normal one.
    gn_form: Form,
    eliminated_form: Form,
    /// Parallel factorisation.
    par: bool,
    /// Whether the exact Hessian is used.
    exact: bool,
    x: Vec<f64>,
    x0: Vec<f64>,
    res: Vec<f64>,
    jac: Vec<f64>,
    /// Measured corrections `x_m - z`.
    r: Vec<f64>,
    lambda: Vec<f64>,
    lam_new: Vec<f64>,
    dm: Vec<f64>,
    df: Vec<f64>,
    /// Second-order correction (measured, free, multipliers).
    sm: Vec<f64>,
    sf: Vec<f64>,
    sl: Vec<f64>,
    /// Exact Hessian: per-block offsets and values.
    hp: Vec<usize>,
    hess: Vec<f64>,
    /// Line-search trial point, its corrections and residuals.
    xt: Vec<f64>,
    rt: Vec<f64>,
    res_t: Vec<f64>,
    /// Scaled stationarity at the previous iterate and the length of the step taken from it
    /// (a stale factor is reused only after a full step); Auto mode: consecutive slow
    /// iterations.
    prev_stat: f64,
    prev_alpha: f64,
    slow_steps: usize,
    /// l1 merit penalty.
    rho: f64,
    obj: f64,
    stat: f64,
    /// Whether `kkt` holds a factorisation at `x` (kept for statistics).
    factored_at_x: bool,
    /// A single-precision factor failed in this solve: factor in double precision from now on.
    single_failed: bool,
    /// `J^T lambda` (measured, free) for the stationarity test, kept between iterations.
    jtl: (Vec<f64>, Vec<f64>),
    /// Secant correction of the Gauss-Newton Hessian (see [`super::secant`]): the memory,
    /// kept for [`HessianMode::QuasiNewton`], and whether the steps use it.
    secant: Option<Secant>,
    secant_on: bool,
    /// Whether the step just solved used the secant correction.
    secant_used: bool,
    /// The KKT system not in use: the Gauss-Newton one while the exact Hessian is on, the
    /// exact one after a fall-back to Gauss-Newton (kept to avoid another symbolic analysis).
    other_kkt: Option<Kkt>,
}

/// What the loop hands to [`finish`].
struct LoopEnd {
    tm: Timings,
    kkt: Kkt,
    gn_form: Form,
    eliminated_form: Form,
    par: bool,
    exact: bool,
    x: Vec<f64>,
    x0: Vec<f64>,
    res: Vec<f64>,
    jac: Vec<f64>,
    r: Vec<f64>,
    lambda: Vec<f64>,
    stat: f64,
    factored_at_x: bool,
    status: Status,
    iterations: usize,
}

impl<'a> Sqp<'a> {
    /// Choose the KKT form, run its symbolic analysis and start from the observations, the
    /// free variables' initial guesses and the fixed values.
    fn new(
        problem: &'a Problem,
        settings: &'a Settings,
        s: &'a Structure,
        t_start: Instant,
    ) -> Result<Self, Error> {
        let mut tm = Timings::default();
        let m = s.num_rows();
        let nm = s.measured.len();
        let nf = s.free.len();
        let exact = settings.hessian == HessianMode::Exact;
        let jnnz = s.jac_ptr[s.num_blocks()];
        // Without the normal form: reduced unless eliminating the measured block fills it in.
        let eliminated_form = if s.reduced_pairs() <= 4 * jnnz + m {
            Form::Reduced
        } else {
            Form::Full { hessian: false }
        };
        let mut gn_form = match settings.kkt {
            KktStrategy::Reduced => Form::Reduced,
            KktStrategy::Full => Form::Full { hessian: false },
            // Auto tries the normal form first (`new_gn` falls back when it does not apply).
            KktStrategy::Normal | KktStrategy::Auto => Form::Normal,
        };
        let auto = settings.kkt == KktStrategy::Auto;
        let par = settings.parallel_factorization;
        tm.setup = t_start.elapsed();
        let t = Instant::now();
        let kkt = if exact {
            new_kkt(s, Form::Full { hessian: true }, par)?
        } else {
            let k = match new_kkt(s, gn_form, par) {
                Err(_) if auto && gn_form == Form::Normal => new_kkt(s, eliminated_form, par),
                r => r,
            }?;
            gn_form = k.form;
            k
        };
        tm.symbolic += t.elapsed();
        tm.symbolic_analyses += kkt.sys.counts().0;
        tm.kkt_dim = kkt.sys.dim();
        tm.kkt_nnz = kkt.sys.nnz();
        tm.factor_nnz = kkt.sys.factor_nnz();
        let x: Vec<f64> = problem
            .vars
            .iter()
            .map(|v| match v.kind {
                VarKind::Measured { obs, .. } => obs,
                VarKind::Free { init } => init,
                VarKind::Fixed { value } => value,
            })
            .collect();
        let hp: Vec<usize> = if exact {
            hessian_offsets(s)
        } else {
            Vec::new()
        };
        let secant_on = settings.hessian == HessianMode::QuasiNewton;
        let secant = secant_on.then(Secant::new);
        Ok(Self {
            problem,
            settings,
            s,
            ev: Evaluator { problem, s },
            tm,
            kkt,
            gn_form,
            eliminated_form,
            par,
            exact,
            x0: x.clone(),
            xt: x.clone(),
            x,
            res: vec![0.0; m],
            jac: vec![0.0; jnnz],
            r: vec![0.0; nm],
            lambda: vec![0.0; m],
            lam_new: vec![0.0; m],
            dm: vec![0.0; nm],
            df: vec![0.0; nf],
            sm: vec![0.0; nm],
            sf: vec![0.0; nf],
            sl: vec![0.0; m],
            hess: vec![0.0; hp.last().copied().unwrap_or(0)],
            hp,
            rt: vec![0.0; nm],
            res_t: vec![0.0; m],
            prev_stat: f64::INFINITY,
            prev_alpha: 0.0,
            slow_steps: 0,
            rho: 0.0,
            obj: 0.0,
            stat: f64::INFINITY,
            factored_at_x: false,
            single_failed: false,
            jtl: (Vec::new(), Vec::new()),
            secant,
            secant_on,
            secant_used: false,
            other_kkt: None,
        })
    }

    /// The iterations: returns the status the loop ended with and the iteration count.
    fn iterate<F>(&mut self, observer: &mut F) -> Result<(Status, usize), Error>
    where
        F: FnMut(&IterationInfo) -> ObserverAction,
    {
        let settings = self.settings;
        for k in 0..=settings.max_iterations {
            if let Some(status) = self.evaluate() {
                self.factored_at_x = false;
                return Ok((status, k));
            }
            let t = Instant::now();
            let filled = self.assemble();
            self.tm.assembly += t.elapsed();
            let reused = self.stale_step(k, filled.is_ok());
            if !reused {
                let mut fr = self.factor_and_step(filled);
                if matches!(fr, Err(StepFailure::Status(_))) && self.exact {
                    // The exact Hessian's system broke down (an indefinite Hessian far from
                    // the optimum): take a Gauss-Newton step from x_k instead.
                    fr = self.fall_back_to_gauss_newton().map(|_| ());
                }
                match fr {
                    Ok(()) => {}
                    Err(StepFailure::Status(status)) => {
                        self.factored_at_x = false;
                        return Ok((status, k));
                    }
                    Err(StepFailure::Error(e)) => return Err(e),
                }
            }
            self.secant_step()?;
            self.tm.kkt_dim = self.kkt.sys.dim();
            self.tm.kkt_nnz = self.kkt.sys.nnz();
            self.tm.factor_nnz = self.kkt.sys.factor_nnz();
            self.factored_at_x = true;
            let viol = inf_norm(&self.res);
            self.stat = stationarity_in(self.s, &self.jac, &self.r, &self.lam_new, &mut self.jtl);
            if !self.stat.is_finite() || self.dm.iter().chain(&self.df).any(|v| !v.is_finite()) {
                return Ok((
                    Status::Stalled {
                        constraint_violation: viol,
                    },
                    k,
                ));
            }
            let step_norm = inf_norm(&self.dm).max(inf_norm(&self.df));
            self.count_slow_step();
            if self.converged_at_x() {
                self.lambda.copy_from_slice(&self.lam_new);
                let info = IterationInfo {
                    iteration: k,
                    objective: self.obj,
                    constraint_violation: viol,
                    stationarity: self.stat,
                    step_length: 0.0,
                    step_norm: 0.0,
                    factorizations: self.tm.factorizations,
                };
                let _ = observer(&info);
                return Ok((Status::Converged, k));
            }
            if k == settings.max_iterations {
                self.lambda.copy_from_slice(&self.lam_new);
                return Ok((Status::MaxIterations, k));
            }
            let t = Instant::now();
            let mut alpha = self.line_search();
            self.tm.line_search += t.elapsed();
            if alpha.is_none() && (self.exact || self.secant_used) {
                // The exact or secant step is no descent direction of the merit function
                // (an indefinite Hessian): retry from x_k with the Gauss-Newton step, whose
                // Hessian W is positive definite.
                match self.fall_back_to_gauss_newton() {
                    Ok(true) => {
                        self.stat = stationarity_in(
                            self.s,
                            &self.jac,
                            &self.r,
                            &self.lam_new,
                            &mut self.jtl,
                        );
                        let t = Instant::now();
                        alpha = self.line_search();
                        self.tm.line_search += t.elapsed();
                    }
                    Ok(false) => {}
                    Err(StepFailure::Status(status)) => {
                        self.factored_at_x = false;
                        return Ok((status, k));
                    }
                    Err(StepFailure::Error(e)) => return Err(e),
                }
            }
            let Some(alpha) = alpha else {
                self.lambda.copy_from_slice(&self.lam_new);
                return Ok((
                    Status::Stalled {
                        constraint_violation: viol,
                    },
                    k,
                ));
            };
            self.accept_step(alpha);
            self.maybe_switch_to_exact(k)?;
            let info = IterationInfo {
                iteration: k,
                objective: self.obj,
                constraint_violation: viol,
                stationarity: self.stat,
                step_length: alpha,
                step_norm: alpha * step_norm,
                factorizations: self.tm.factorizations,
            };
            if observer(&info) == ObserverAction::Stop {
                return Ok((Status::Stopped, k + 1));
            }
        }
        Ok((Status::MaxIterations, settings.max_iterations))
    }

    /// Residuals, Jacobian and objective at `x_k` (and the Lagrangian's Hessians with the
    /// exact Hessian); `Some(status)` ends the run on a non-finite value.
    fn evaluate(&mut self) -> Option<Status> {
        let t = Instant::now();
        let non_finite = |bi: usize| Status::NonFinite {
            block: self.problem.blocks[bi].name.to_string(),
        };
        if let Err(bi) = self.ev.jacobian(&self.x, &mut self.res, &mut self.jac) {
            return Some(non_finite(bi));
        }
        self.obj = objective(self.s, &self.x, &mut self.r);
        if let Some(sc) = self.secant.as_mut() {
            sc.end_pair(&secant::jt_lambda(self.s, &self.jac, &self.lambda));
        }
        if self.exact
            && let Err(bi) = self
                .ev
                .hessians(&self.x, &self.lambda, &mut self.hess, &self.hp)
        {
            return Some(non_finite(bi));
        }
        self.tm.assembly += t.elapsed();
        None
    }

    /// Refill the KKT values at `x_k`.
    fn assemble(&mut self) -> Result<(), Error> {
        if self.exact {
            self.kkt
                .fill(self.s, &self.jac, Some((&self.hess, &self.hp)))
        } else {
            self.kkt.fill(self.s, &self.jac, None)
        }
    }

    /// Modified Newton in the normal form: solve the step by conjugate gradients on the
    /// double-precision matrix, preconditioned by a factor that is not of it exactly. From the
    /// third iteration on, after a full step, the previous factor (of either precision) is
    /// tried first. Not from the second: the first step, from the initial guess, is usually
    /// the longest, and the normal matrix at the initial guess preconditions the later ones
    /// poorly (100 x 100 grove: 5-12 CG steps per solve with the factor of iteration 0, 2-5
    /// with that of iteration 1). Otherwise, or when that CG does not converge, a fresh
    /// single-precision factor of the current matrix ([`SymSystem::factor_single`]), unless
    /// one failed before in this solve (a replaced pivot, or CG not converging with it: the
    /// matrix is too ill-conditioned for single precision, and stays so). Returns whether the
    /// step was solved so; if not, [`Sqp::factor_and_step`] factors in double precision.
    ///
    /// [`SymSystem::factor_single`]: super::linalg::SymSystem::factor_single
    fn stale_step(&mut self, k: usize, filled: bool) -> bool {
        if !(self.settings.reuse_factorization
            && !self.secant_on
            && self.kkt.form == Form::Normal
            && filled)
        {
            return false;
        }
        let tol = self.inexact_tolerance();
        if k > 1 && self.prev_alpha == 1.0 && self.kkt.sys.refresh() && self.iterative_step(tol) {
            self.tm.stale_steps += 1;
            return true;
        }
        if self.single_failed {
            return false;
        }
        let t = Instant::now();
        self.kkt.sys.set_split(self.settings.split_factorization);
        self.tm.symbolic += t.elapsed();
        let t = Instant::now();
        let clean = self.kkt.sys.factor_single();
        self.tm.numeric += t.elapsed();
        self.tm.factorizations += 1;
        self.tm.single_factorizations += 1;
        self.tm.split_factorizations += usize::from(self.kkt.sys.split_separator().is_some());
        if clean && self.iterative_step(tol) {
            return true;
        }
        self.single_failed = true;
        false
    }

    /// The relative residual asked of an iterative (modified-Newton) step. Inexact Newton:
    /// far from the solution the step needs only a few digits (`1e-4` times the previous
    /// stationarity), to round-off at the end. The residual bounds the step's relative error
    /// only up to the condition number, so the loosest tolerance is `0.1 / cond`: with the
    /// estimate of the double-precision factor when there is one, else [`SINGLE_CONDITION`],
    /// the conditioning up to which the single-precision factor preconditions CG to
    /// convergence.
    fn inexact_tolerance(&self) -> f64 {
        let cond = self
            .tm
            .normal_condition
            .unwrap_or(SINGLE_CONDITION)
            .max(1.0);
        let loosest = (0.1 / cond).clamp(STALE_TOL_MIN, STALE_TOL_MAX);
        (1e-4 * self.prev_stat).clamp(STALE_TOL_MIN, loosest)
    }

    /// Solve the step from `x_k` by CG with the system's current (stale or single-precision)
    /// factor to the relative residual `tol`. Whether it converged.
    fn iterative_step(&mut self, tol: f64) -> bool {
        let t = Instant::now();
        let st = self.kkt.step(
            self.s,
            &self.jac,
            &self.r,
            &self.res,
            (&mut self.dm, &mut self.df, &mut self.lam_new),
            Some(tol),
        );
        self.tm.solve += t.elapsed();
        match st.and_then(|si| finite_step(si, &self.dm, &self.df, &self.lam_new)) {
            Ok(si) => {
                self.tm.refinements += si.refinements;
                true
            }
            Err(_) => false,
        }
    }

    /// Factor the KKT matrix at `x_k` and solve for the step and the new multipliers. When
    /// the normal or reduced form breaks down (or its solve needs LU), pivot pairs are tried
    /// and then the next form for good: normal -> reduced (unless it fills in) -> the
    /// augmented, stable full form.
    fn factor_and_step(&mut self, mut filled: Result<(), Error>) -> Result<(), StepFailure> {
        let s = self.s;
        loop {
            let t = Instant::now();
            let (analyses, numerics) = self.kkt.sys.counts();
            let fr = filled.and_then(|()| self.kkt.sys.factor());
            let (analyses_now, numerics_now) = self.kkt.sys.counts();
            self.tm.symbolic_analyses += analyses_now - analyses;
            self.tm.factorizations += numerics_now - numerics;
            // The normal matrix squares the conditioning of the reduced system: check it once
            // and leave the normal form when its solves would lose too many digits (a long
            // chain with a free end reaches 1e17). The variables of regularised pivots (a
            // datum defect: S is singular) are held fixed for the estimate: the question is
            // whether the rest is well determined.
            let fr = match fr {
                Ok(()) if self.kkt.form == Form::Normal && self.tm.normal_condition.is_none() => {
                    let c = self.kkt.sys.condition_estimate_fixing_regularized();
                    self.tm.normal_condition = Some(c);
                    if c > NORMAL_MAX_CONDITION {
                        Err(Error::Factorization(format!(
                            "normal matrix condition estimate {c:e}"
                        )))
                    } else {
                        Ok(())
                    }
                }
                other => other,
            };
            self.tm.numeric += t.elapsed();
            let t = Instant::now();
            let st = fr
                .and_then(|()| {
                    self.kkt.step(
                        s,
                        &self.jac,
                        &self.r,
                        &self.res,
                        (&mut self.dm, &mut self.df, &mut self.lam_new),
                        None,
                    )
                })
                .and_then(|si| finite_step(si, &self.dm, &self.df, &self.lam_new));
            self.tm.solve += t.elapsed();
            let reduced = matches!(self.kkt.form, Form::Reduced | Form::Normal);
            match st {
                // The reduced form has a zero free block, the normal form needs each group's
                // `Q_g` and `S` positive definite and well conditioned: switch below.
                Err(_) if reduced => {}
                // A numeric breakdown of the full form is a status, never an error.
                Err(_) => {
                    return Err(StepFailure::Status(Status::Stalled {
                        constraint_violation: inf_norm(&self.res),
                    }));
                }
                Ok(si) => {
                    self.tm.refinements += si.refinements;
                    self.tm.lu_fallbacks += usize::from(si.used_lu);
                    if !(si.used_lu && reduced) {
                        return Ok(());
                    }
                }
            }
            // The reduced form broke down or its refinement failed: first try pivot pairs
            // (a later factorisation may regularise where the first one did not).
            if self.kkt.form == Form::Reduced && self.kkt.sys.can_pair() {
                let t = Instant::now();
                let paired = self.kkt.sys.pair_pivots();
                self.tm.symbolic += t.elapsed();
                self.tm.symbolic_analyses += usize::from(matches!(paired, Ok(true)));
                if paired.map_err(StepFailure::Error)? {
                    filled = Ok(());
                    continue;
                }
            }
            let t = Instant::now();
            self.gn_form = if self.kkt.form == Form::Normal {
                self.eliminated_form
            } else {
                Form::Full { hessian: false }
            };
            self.kkt = new_kkt(s, self.gn_form, self.par).map_err(StepFailure::Error)?;
            self.tm.symbolic += t.elapsed();
            self.tm.symbolic_analyses += self.kkt.sys.counts().0;
            let t = Instant::now();
            filled = self.kkt.fill(s, &self.jac, None);
            self.tm.assembly += t.elapsed();
        }
    }

    /// [`HessianMode::Auto`]: count consecutive iterations that reduce the scaled
    /// stationarity by less than half.
    fn count_slow_step(&mut self) {
        if self.settings.hessian == HessianMode::Auto
            && !self.exact
            && self.s.max_arity <= AUTO_MAX_ARITY
        {
            self.slow_steps = if self.stat > 0.5 * self.prev_stat {
                self.slow_steps + 1
            } else {
                0
            };
        }
    }

    /// The convergence test at `x_k` with the multipliers of the step from it.
    fn converged_at_x(&self) -> bool {
        feasible(
            self.s,
            &self.jac,
            &self.x,
            &self.res,
            self.settings.feasibility_tol,
        ) && self.stat <= self.settings.stationarity_tol
    }

    /// Armijo backtracking on the l1 merit function `phi = obj/2 + rho |c|_1`, with a
    /// second-order correction at each step length whose plain trial point is rejected.
    /// Leaves the accepted point in `xt` and returns its step length, or `None` when no step
    /// length is accepted.
    fn line_search(&mut self) -> Option<f64> {
        let s = self.s;
        let nm = s.measured.len();
        let nf = s.free.len();
        let lnorm = inf_norm(&self.lam_new);
        if self.rho < 1.1 * lnorm {
            self.rho = 2.0 * lnorm;
        }
        let rho = self.rho;
        let c1: f64 = self.res.iter().map(|v| v.abs()).sum();
        let phi0 = 0.5 * self.obj + rho * c1;
        // Round-off of evaluating phi: relative noise of the objective, plus rho times each
        // residual's own floor (its terms' magnitudes, as in the feasibility test). Near the
        // optimum of a large problem rho |c|_1 is a sum of round-off over every row, and a
        // test without it rejects the last, tiny steps on noise alone.
        let phi_noise =
            PHI_NOISE * phi0.abs() + rho * FEAS_FLOOR * residual_scale(s, &self.jac, &self.x);
        let gdx: f64 = (0..nm).map(|i| self.r[i] / s.var[i] * self.dm[i]).sum();
        let dphi = (gdx - rho * c1).min(0.0);
        let mut alpha = 1.0;
        let mut tried_soc = false;
        let mut use_soc = false;
        loop {
            set_trial(s, &self.x, alpha, &self.dm, &self.df, &mut self.xt);
            if use_soc {
                add_step(s, &self.sm, &self.sf, &mut self.xt);
            }
            let ok = self.ev.residuals(&self.xt, &mut self.res_t).is_ok();
            if ok {
                let ot = objective(s, &self.xt, &mut self.rt);
                let phit = 0.5 * ot + rho * self.res_t.iter().map(|v| v.abs()).sum::<f64>();
                // Armijo, with the round-off noise of evaluating phi allowed for: near the
                // optimum the predicted decrease falls below it, and a plain comparison then
                // rejects a good step on noise alone (the step length collapses, stationarity
                // stays just above tolerance and the run ends MaxIterations).
                if phit <= phi0 + 1e-4 * alpha * dphi + phi_noise {
                    return Some(alpha);
                }
            }
            if !tried_soc && ok {
                // Second-order correction: min |d|_H subject to J d = -c(x + alpha dx), at
                // every trial step length, not only the full step: on a long curved chain
                // (a 300-cell corridor at 0.5-degree noise) the tangent step leaves the
                // constraints quadratically at every length, and without the correction the
                // search settles on alpha = 1/32 for dozens of iterations.
                tried_soc = true;
                let mut am = vec![0.0; nm];
                let af = vec![0.0; nf];
                let mut b: Vec<f64> = self.res_t.iter().map(|v| -v).collect();
                let ts = Instant::now();
                let soc = self.kkt.apply(
                    s,
                    &self.jac,
                    &mut am,
                    &af,
                    &mut b,
                    &mut self.sm,
                    &mut self.sf,
                    &mut self.sl,
                );
                if let Ok(si) = &soc {
                    self.tm.refinements += si.refinements;
                    self.tm.lu_fallbacks += usize::from(si.used_lu);
                }
                let ok_soc = soc.is_ok() && self.sm.iter().chain(&self.sf).all(|v| v.is_finite());
                self.tm.solve += ts.elapsed();
                if ok_soc {
                    use_soc = true;
                    continue;
                }
            }
            use_soc = false;
            tried_soc = false;
            alpha *= 0.5;
            if alpha < 1e-10 {
                return None;
            }
        }
    }

    /// With the secant correction on, correct the Gauss-Newton step just solved (falling
    /// back to it when the correction is unusable).
    fn secant_step(&mut self) -> Result<(), Error> {
        if !self.secant_on {
            return Ok(());
        }
        let Some(sc) = self.secant.as_mut() else {
            return Ok(());
        };
        let t = Instant::now();
        let mut solves = 0;
        let used = sc.correct(
            &self.kkt,
            self.s,
            &self.jac,
            &mut self.dm,
            &mut self.df,
            &mut self.lam_new,
            &mut solves,
        );
        self.tm.solve += t.elapsed();
        self.tm.secant_solves += solves;
        // A failed solve leaves the Gauss-Newton step (the factor is usable: it just solved).
        self.secant_used = matches!(used, Ok(true));
        if self.secant_used {
            self.tm.secant_steps += 1;
        }
        Ok(())
    }

    /// Replace the step from `x_k` by the Gauss-Newton one, after the exact or secant step
    /// failed (its system broke down, or the line search found no decrease along it). With
    /// the exact Hessian, the Gauss-Newton system is refilled and factored at `x_k`
    /// ([`HessianMode::Auto`] then stays with Gauss-Newton until it is slow again;
    /// [`HessianMode::Exact`] returns to the exact Hessian at the next iteration); a secant
    /// step is re-solved with the same factor and the secant memory is cleared. Returns
    /// whether a Gauss-Newton step was solved.
    fn fall_back_to_gauss_newton(&mut self) -> Result<bool, StepFailure> {
        let s = self.s;
        self.tm.gauss_newton_fallbacks += 1;
        if self.secant_used {
            self.secant_used = false;
            if let Some(sc) = self.secant.as_mut() {
                sc.clear();
            }
            let t = Instant::now();
            let st = self
                .kkt
                .step(
                    s,
                    &self.jac,
                    &self.r,
                    &self.res,
                    (&mut self.dm, &mut self.df, &mut self.lam_new),
                    None,
                )
                .and_then(|si| finite_step(si, &self.dm, &self.df, &self.lam_new));
            self.tm.solve += t.elapsed();
            return Ok(st.is_ok());
        }
        if !self.exact {
            return Ok(false);
        }
        let t = Instant::now();
        let gn = match self.other_kkt.take() {
            Some(k) if !matches!(k.form, Form::Full { hessian: true }) => k,
            _ => {
                let k = match new_kkt(s, self.gn_form, self.par) {
                    Err(_) if self.gn_form == Form::Normal => {
                        new_kkt(s, self.eliminated_form, self.par)
                    }
                    r => r,
                }
                .map_err(StepFailure::Error)?;
                self.tm.symbolic_analyses += k.sys.counts().0;
                k
            }
        };
        self.gn_form = gn.form;
        self.tm.symbolic += t.elapsed();
        self.other_kkt = Some(std::mem::replace(&mut self.kkt, gn));
        self.exact = false;
        self.slow_steps = 0;
        let t = Instant::now();
        let filled = self.assemble();
        self.tm.assembly += t.elapsed();
        self.factor_and_step(filled)?;
        Ok(true)
    }

    /// Move to the line search's point and take the step's multipliers.
    fn accept_step(&mut self, alpha: f64) {
        if self.secant_used
            && alpha < 1.0
            && let Some(sc) = self.secant.as_mut()
        {
            // A secant step the line search had to shorten: its pairs, from iterates far
            // apart, no longer describe the curvature here. Start afresh.
            sc.clear();
        }
        if let Some(sc) = self.secant.as_mut() {
            let s = self.s;
            let step: Vec<f64> = s
                .measured
                .iter()
                .chain(&s.free)
                .map(|&v| self.xt[v as usize] - self.x[v as usize])
                .collect();
            sc.begin_pair(step, secant::jt_lambda(s, &self.jac, &self.lam_new));
        }
        std::mem::swap(&mut self.x, &mut self.xt);
        self.lambda.copy_from_slice(&self.lam_new);
        self.factored_at_x = false;
        self.prev_stat = self.stat;
        self.prev_alpha = alpha;
    }

    /// Slow linear convergence of Gauss-Newton ([`HessianMode::Auto`]): exact Hessian from
    /// the next iteration on.
    fn maybe_switch_to_exact(&mut self, k: usize) -> Result<(), Error> {
        let forced = self.settings.hessian == HessianMode::Exact;
        if !forced && self.slow_steps < AUTO_SLOW_STEPS || self.exact || self.secant_on {
            return Ok(());
        }
        let t = Instant::now();
        self.exact = true;
        if self.hp.is_empty() {
            self.hp = hessian_offsets(self.s);
            self.hess = vec![0.0; self.hp.last().copied().unwrap_or(0)];
        }
        let ex = match self.other_kkt.take() {
            Some(k) if matches!(k.form, Form::Full { hessian: true }) => k,
            _ => {
                let k = new_kkt(self.s, Form::Full { hessian: true }, self.par)?;
                self.tm.symbolic_analyses += k.sys.counts().0;
                k
            }
        };
        self.other_kkt = Some(std::mem::replace(&mut self.kkt, ex));
        self.tm.symbolic += t.elapsed();
        if !forced && self.tm.hessian_switch.is_none() {
            self.tm.hessian_switch = Some(k + 1);
        }
        Ok(())
    }

    fn into_end(self, status: Status, iterations: usize) -> LoopEnd {
        LoopEnd {
            tm: self.tm,
            kkt: self.kkt,
            gn_form: self.gn_form,
            eliminated_form: self.eliminated_form,
            par: self.par,
            exact: self.exact,
            x: self.x,
            x0: self.x0,
            res: self.res,
            jac: self.jac,
            r: self.r,
            lambda: self.lambda,
            stat: self.stat,
            factored_at_x: self.factored_at_x,
            status,
            iterations,
        }
    }
}

/// A KKT system of `form` with `parallel` factorisation (symbolic analysis done).
fn new_kkt(s: &Structure, form: Form, parallel: bool) -> Result<Kkt, Error> {
    Kkt::new(s, form).map(|mut k| {
        k.sys.set_parallel(parallel);
        k
    })
}

/// After the loop: the final residuals and stationarity at `x`, the optimality claim, and at
/// an optimum the linearisation kept for covariances, the rank and datum checks and the
/// statistics.
fn finish(
    problem: &Problem,
    settings: &Settings,
    s: Structure,
    end: LoopEnd,
    t_start: Instant,
) -> Result<Solution, Error> {
    let LoopEnd {
        mut tm,
        kkt,
        gn_form,
        eliminated_form,
        par,
        exact,
        x,
        x0,
        mut res,
        mut jac,
        mut r,
        lambda,
        mut stat,
        factored_at_x,
        mut status,
        iterations,
    } = end;
    let m = s.num_rows();
    let ev = Evaluator { problem, s: &s };
    // Final residuals at x (the loop may have ended after a step).
    let obj = objective(&s, &x, &mut r);
    let viol = match ev.residuals(&x, &mut res) {
        Ok(()) => inf_norm(&res),
        Err(bi) => {
            status = Status::NonFinite {
                block: problem.blocks[bi].name.to_string(),
            };
            f64::NAN
        }
    };
    if !factored_at_x {
        stat = f64::NAN;
        if ev.jacobian(&x, &mut res, &mut jac).is_ok() {
            stat = stationarity(&s, &jac, &r, &lambda);
        }
    }
    let optimal = stat <= settings.stationarity_tol
        && (viol <= settings.feasibility_tol
            || factored_at_x && feasible(&s, &jac, &x, &res, settings.feasibility_tol));

    // Linearisation at the optimum (Gauss-Newton) for statistics and covariances.
    let mut linearization = None;
    let mut statistics = None;
    let mut dependent = Vec::new();
    if optimal {
        let t = Instant::now();
        // After the exact Hessian, the Gauss-Newton system is built here when the statistics
        // or the normal form's datum check need it, else by the first covariance query
        // (`Linearization::kkt`). A stale factor (modified Newton) is refactored by the first
        // solve that needs it.
        let mut lin_kkt = if !exact {
            Some(kkt)
        } else if settings.statistics || gn_form == Form::Normal {
            let (g, n) = gauss_newton_kkt(&s, &jac, (gn_form, eliminated_form, par))?;
            tm.factorizations += n;
            Some(g)
        } else {
            None
        };
        let dep = if settings.rank_check {
            stats::find_dependent(&s, &jac)?
        } else {
            Vec::new()
        };
        let rank = m - dep.len();
        dependent = dep.iter().map(|&row| row_name(problem, &s, row)).collect();
        // Datum defect: free columns of J dependent on the others. The normal form's matrix
        // `S = J_f^T Q^{-1} J_f` is singular exactly then and its regularised pivots name them
        // at no cost (a stale modified-Newton factor is refactored first when the statistics
        // will need it anyway, else its pivots, of an earlier iterate, are used); the other
        // forms factor the Gram matrix of J_f's columns under the rank check. Not when the
        // statistics will compute no redundancy numbers anyway (a factor too large to invert
        // selectively, too many measurements to solve for one by one): a double-precision
        // factor of the largest groves is several GB.
        if let Some(k) = lin_kkt.as_mut()
            && k.form == Form::Normal
            && settings.statistics
            && k.sys.is_stale()
            && (k.sys.factor_nnz() <= settings.selected_inverse_max_entries
                || s.measured.len() <= settings.redundancy_limit)
        {
            k.sys.factor()?;
            tm.factorizations += 1;
        }
        let td = Instant::now();
        let undetermined = if let Some(k) = lin_kkt.as_ref().filter(|k| k.form == Form::Normal) {
            k.sys.regularized_pivots()
        } else if settings.rank_check {
            stats::undetermined_free(&s, &jac)?
        } else {
            Vec::new()
        };
        tm.datum_check = td.elapsed();
        let free_names: Vec<String> = undetermined
            .iter()
            .map(|&f| problem.vars[s.free[f] as usize].name.to_string())
            .collect();
        let free_rank = s.free.len() - undetermined.len();
        let kept = std::sync::OnceLock::new();
        if let Some(k) = lin_kkt {
            let _ = kept.set(std::sync::Mutex::new(k));
        }
        let lin = Linearization {
            structure: s,
            kkt: kept,
            gn_form: (gn_form, eliminated_form, par),
            jac,
            max_selected: settings.selected_inverse_max_entries,
        };
        if settings.statistics {
            statistics = Some(stats::statistics(
                &lin,
                &r,
                (rank, free_rank),
                settings,
                problem.vars.len(),
            )?);
        }
        tm.statistics = t.elapsed();
        linearization = Some(Arc::new(lin));
        if !dependent.is_empty() && status == Status::Converged {
            status = Status::RankDeficient {
                dependent: dependent.clone(),
            };
        }
        // An undetermined estimate outranks dependent (but consistent) constraints.
        if !free_names.is_empty()
            && matches!(status, Status::Converged | Status::RankDeficient { .. })
        {
            status = Status::Underdetermined { free: free_names };
        }
    } else if settings.rank_check
        && matches!(status, Status::Stalled { .. } | Status::MaxIterations)
        && let Ok(d) = stats::find_dependent(&s, &jac)
        && !d.is_empty()
    {
        dependent = d.iter().map(|&row| row_name(problem, &s, row)).collect();
        // Dependent rows and violated constraints: contradictory. Dependent rows at a
        // feasible point that stalled: merely dependent (not the optimum).
        if viol.is_nan() || viol > settings.feasibility_tol {
            status = Status::Inconsistent {
                dependent: dependent.clone(),
                constraint_violation: viol,
            };
        } else if matches!(status, Status::Stalled { .. }) {
            status = Status::RankDeficient {
                dependent: dependent.clone(),
            };
        }
    }
    if let Status::Stalled {
        constraint_violation,
    } = &mut status
    {
        *constraint_violation = viol;
    }

    let corrections: Vec<f64> = x.iter().zip(&x0).map(|(a, b)| a - b).collect();
    let block_offsets: Vec<usize> = {
        let mut v = Vec::with_capacity(problem.blocks.len() + 1);
        let mut acc = 0;
        v.push(0);
        for b in &problem.blocks {
            acc += b.block.residuals();
            v.push(acc);
        }
        v
    };
    tm.total = t_start.elapsed();
    Ok(Solution {
        status,
        values: x,
        corrections,
        objective: obj,
        iterations,
        constraint_violation: viol,
        stationarity: stat,
        statistics,
        multipliers: lambda,
        block_offsets,
        timings: tm,
        optimal,
        dependent,
        linearization,
        inequalities: Vec::new(),
    })
}

/// A solve whose step or multipliers are not finite failed, even when the factorisation
/// reported none: a pivot the regularisation let through as (near) zero. Seen on a stage-1
/// corridor of a 5 x 10 grove, whose reduced form's third factorisation gave an infinite step;
/// taken as a breakdown, the solver pairs pivots or moves to the full form instead of ending
/// `Stalled`.
fn finite_step(si: SolveInfo, dm: &[f64], df: &[f64], lambda: &[f64]) -> Result<SolveInfo, Error> {
    if dm.iter().chain(df).chain(lambda).all(|v| v.is_finite()) {
        Ok(si)
    } else {
        Err(Error::Factorization("the step is not finite".into()))
    }
}

/// Offsets of the per-block `k x k` Hessians in one flat buffer (and the total at the end).
fn hessian_offsets(s: &Structure) -> Vec<usize> {
    let mut acc = 0;
    let mut v = Vec::with_capacity(s.num_blocks() + 1);
    for bi in 0..s.num_blocks() {
        v.push(acc);
        let k = s.var_ptr[bi + 1] - s.var_ptr[bi];
        acc += k * k;
    }
    v.push(acc);
    v
}

/// Block name and row within the block of a global constraint row.
fn row_name(problem: &Problem, s: &Structure, row: usize) -> (String, usize) {
    let bi = s.row_ptr.partition_point(|&p| p <= row) - 1;
    (problem.blocks[bi].name.to_string(), row - s.row_ptr[bi])
}

fn set_trial(s: &Structure, x: &[f64], alpha: f64, dm: &[f64], df: &[f64], xt: &mut [f64]) {
    xt.copy_from_slice(x);
    for (im, &v) in s.measured.iter().enumerate() {
        xt[v as usize] += alpha * dm[im];
    }
    for (f, &v) in s.free.iter().enumerate() {
        xt[v as usize] += alpha * df[f];
    }
}

fn add_step(s: &Structure, dm: &[f64], df: &[f64], xt: &mut [f64]) {
    for (im, &v) in s.measured.iter().enumerate() {
        xt[v as usize] += dm[im];
    }
    for (f, &v) in s.free.iter().enumerate() {
        xt[v as usize] += df[f];
    }
}

/// The Gauss-Newton KKT system of `form` (`fallback` when `form` is the normal form and does
/// not apply) at the Jacobian `jac`, factored (in the full form if that fails), with
/// `parallel` factorisation. Returns it and the number of factorisations run.
pub(crate) fn gauss_newton_kkt(
    s: &Structure,
    jac: &[f64],
    (form, fallback, parallel): (Form, Form, bool),
) -> Result<(Kkt, usize), Error> {
    let build = |form: Form| {
        Kkt::new(s, form).map(|mut k| {
            k.sys.set_parallel(parallel);
            k
        })
    };
    let mut g = match build(form) {
        Ok(g) => g,
        Err(_) if form == Form::Normal => build(fallback)?,
        Err(e) => return Err(e),
    };
    if g.fill(s, jac, None).and_then(|()| g.sys.factor()).is_ok() {
        return Ok((g, 1));
    }
    let mut g = build(Form::Full { hessian: false })?;
    g.fill(s, jac, None)?;
    g.sys.factor()?;
    Ok((g, 2))
}
