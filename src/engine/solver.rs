//! The SQP / Newton-KKT loop.
//!
//! Each iteration at `x_k`: evaluate residuals `c` and Jacobian `J` with dual numbers, refill and
//! factor the KKT matrix (see [`super::kkt`]), solve for the step `dx` and the new multiplier
//! estimate `lambda+`. Stop when `|c|_inf <= feasibility_tol` and the scaled stationarity of
//! `(x_k, lambda+)` is below `stationarity_tol`; otherwise globalise with an l1 merit function
//! `phi = objective/2 + rho |c|_1` (rho above `|lambda+|_inf`), Armijo backtracking, and a
//! second-order correction when the full step is rejected (Maratos effect).
//!
//! Scaled stationarity: for measured variable i, `|(x_i - z_i) + V_i (J^T lambda)_i| /
//! sqrt(V_i)` (the step still to take, in standard deviations); for free variable j,
//! `|(J^T lambda)_j| / (1 + |lambda|_inf)`.

use std::sync::Arc;
use std::time::Instant;

use super::kkt::{Form, Kkt, Role, Structure};
use super::linalg::SolveInfo;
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

/// Check the problem's data before solving.
fn validate(problem: &Problem) -> Result<(), Error> {
    let mut any_measured = false;
    for (index, v) in problem.vars.iter().enumerate() {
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

/// Feasibility test: row i passes when `|c_i| <= max(tol, FEAS_FLOOR * sum_j |J_ij x_j|)`, i.e.
/// the absolute tolerance, or the round-off floor of the terms of the linearised residual
/// when that is larger (coordinates of 1e6 m). For well-scaled problems it is `|c|_inf <= tol`.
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
            if c.is_nan() || c > FEAS_FLOOR * mag {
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
const AUTO_MAX_ARITY: usize = 32;

/// Tightest relative residual asked of a solve with a stale factor.
const STALE_TOL_MIN: f64 = 1e-14;

/// Loosest relative residual asked of a solve with a stale factor, for a well-conditioned
/// normal matrix (the bound is also `0.1 / cond`: the residual bounds the step's relative
/// error only up to the condition number). A fixed 1e-4 made the ill-conditioned steps of a
/// 1000-row chain (condition 4e10) no better than noise; a fixed 1e-8 over-solves the steps of
/// well-conditioned groves far from their optimum.
const STALE_TOL_MAX: f64 = 1e-4;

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

/// Relative round-off floor of the feasibility test (about 450 ulp).
const FEAS_FLOOR: f64 = 1e-13;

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

/// Scaled stationarity of `(x, lambda)`.
fn stationarity(s: &Structure, jac: &[f64], r: &[f64], lambda: &[f64]) -> f64 {
    let mut gm = vec![0.0; s.measured.len()];
    let mut gf = vec![0.0; s.free.len()];
    jt_lambda(s, jac, lambda, &mut gm, &mut gf);
    let mut st = 0.0f64;
    for im in 0..gm.len() {
        let v = s.var[im];
        st = st.max((r[im] + v * gm[im]).abs() / v.sqrt());
    }
    let ln = 1.0 + inf_norm(lambda);
    for g in &gf {
        st = st.max(g.abs() / ln);
    }
    st
}

/// Solve, reporting each iteration to `observer` (which may stop the run).
pub fn solve_with_observer<F>(
    problem: &Problem,
    settings: &Settings,
    mut observer: F,
) -> Result<Solution, Error>
where
    F: FnMut(&IterationInfo) -> ObserverAction,
{
    if problem.has_inequalities() {
        return super::qp::solve(problem, settings, observer);
    }
    let t_start = Instant::now();
    settings.validate()?;
    validate(problem)?;
    let mut tm = Timings::default();
    let s = Structure::new(problem);
    let m = s.num_rows();
    let nm = s.measured.len();
    let nf = s.free.len();
    let mut exact = settings.hessian == HessianMode::Exact;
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
    let new_kkt = |form: Form| {
        Kkt::new(&s, form).map(|mut k| {
            k.sys.set_parallel(par);
            k
        })
    };
    let new_gn = |form: Form| match new_kkt(form) {
        Err(_) if auto && form == Form::Normal => new_kkt(eliminated_form),
        r => r,
    };
    tm.setup = t_start.elapsed();
    let t = Instant::now();
    let mut kkt = if exact {
        new_kkt(Form::Full { hessian: true })?
    } else {
        let k = new_gn(gn_form)?;
        gn_form = k.form;
        k
    };
    tm.symbolic += t.elapsed();
    tm.kkt_dim = kkt.sys.dim();
    tm.kkt_nnz = kkt.sys.nnz();
    tm.factor_nnz = kkt.sys.factor_nnz();

    let mut x: Vec<f64> = problem
        .vars
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    let x0 = x.clone();
    let ev = Evaluator { problem, s: &s };
    let mut res = vec![0.0; m];
    let mut jac = vec![0.0; s.jac_ptr[s.num_blocks()]];
    let mut r = vec![0.0; nm];
    let mut lambda = vec![0.0; m];
    let mut lam_new = vec![0.0; m];
    let (mut dm, mut df) = (vec![0.0; nm], vec![0.0; nf]);
    let (mut sm, mut sf, mut sl) = (vec![0.0; nm], vec![0.0; nf], vec![0.0; m]);
    let mut hp: Vec<usize> = if exact {
        hessian_offsets(&s)
    } else {
        Vec::new()
    };
    let mut hess = vec![0.0; hp.last().copied().unwrap_or(0)];
    // Scaled stationarity at the previous iterate and the length of the step taken from it
    // (a stale factor is reused only after a full step); Auto mode: consecutive slow
    // iterations.
    let mut prev_stat = f64::INFINITY;
    let mut prev_alpha = 0.0;
    let mut slow_steps = 0;
    let mut xt = x.clone();
    let mut rt = vec![0.0; nm];
    let mut res_t = vec![0.0; m];
    let mut rho = 0.0f64;
    let mut status = Status::MaxIterations;
    let mut iterations = 0;
    let mut stat = f64::INFINITY;
    let mut factored_at_x = false;
    let mut obj;

    'outer: for k in 0..=settings.max_iterations {
        iterations = k;
        let t = Instant::now();
        if let Err(bi) = ev.jacobian(&x, &mut res, &mut jac) {
            status = Status::NonFinite {
                block: problem.blocks[bi].name.to_string(),
            };
            factored_at_x = false;
            break;
        }
        obj = objective(&s, &x, &mut r);
        if exact && let Err(bi) = ev.hessians(&x, &lambda, &mut hess, &hp) {
            status = Status::NonFinite {
                block: problem.blocks[bi].name.to_string(),
            };
            factored_at_x = false;
            break;
        }
        let mut filled = if exact {
            kkt.fill(&s, &jac, Some((&hess, &hp)))
        } else {
            kkt.fill(&s, &jac, None)
        };
        tm.assembly += t.elapsed();
        // Modified Newton: from the third iteration on, after a full step, try the previous
        // factorisation of the normal matrix (as the preconditioner of CG on the new values)
        // before refactoring. Not the second: the first step, from the initial guess, is
        // usually the longest, and the normal matrix at the initial guess preconditions the
        // later ones poorly (100 x 100 grove: 5-12 CG steps per solve with the factor of
        // iteration 0, 2-5 with that of iteration 1).
        let mut reused = false;
        if settings.reuse_factorization
            && k > 1
            && prev_alpha == 1.0
            && kkt.form == Form::Normal
            && filled.is_ok()
            && kkt.sys.refresh()
        {
            let t = Instant::now();
            // Inexact Newton: far from the solution the step needs only a few digits.
            // The residual bounds the step's relative error only up to the condition number:
            // the loosest tolerance keeps that error below 10 %.
            let cond = tm.normal_condition.unwrap_or(f64::INFINITY).max(1.0);
            let loosest = (0.1 / cond).clamp(STALE_TOL_MIN, STALE_TOL_MAX);
            let tol = (1e-4 * prev_stat).clamp(STALE_TOL_MIN, loosest);
            let st = kkt.step(
                &s,
                &jac,
                &r,
                &res,
                (&mut dm, &mut df, &mut lam_new),
                Some(tol),
            );
            tm.solve += t.elapsed();
            if let Ok(si) = st.and_then(|si| finite_step(si, &dm, &df, &lam_new)) {
                tm.refinements += si.refinements;
                tm.stale_steps += 1;
                reused = true;
            }
        }
        if !reused {
            loop {
                let t = Instant::now();
                let fr = filled.and_then(|()| kkt.sys.factor());
                // The normal matrix squares the conditioning of the reduced system: check it once
                // and leave the normal form when its solves would lose too many digits (a long
                // chain with a free end reaches 1e17). The variables of regularised pivots (a
                // datum defect: S is singular) are held fixed for the estimate: the question is
                // whether the rest is well determined.
                let fr = match fr {
                    Ok(()) if kkt.form == Form::Normal && tm.normal_condition.is_none() => {
                        let c = kkt.sys.condition_estimate_fixing_regularized();
                        tm.normal_condition = Some(c);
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
                tm.numeric += t.elapsed();
                tm.factorizations += 1;
                let t = Instant::now();
                let st = fr
                    .and_then(|()| {
                        kkt.step(&s, &jac, &r, &res, (&mut dm, &mut df, &mut lam_new), None)
                    })
                    .and_then(|si| finite_step(si, &dm, &df, &lam_new));
                tm.solve += t.elapsed();
                let reduced = matches!(kkt.form, Form::Reduced | Form::Normal);
                match st {
                    // The reduced form has a zero free block, the normal form needs each group's
                    // `Q_g` and `S` positive definite and well conditioned; when the
                    // factorisation breaks down or needs LU, switch for good: normal -> reduced
                    // (unless it fills in) -> the augmented, stable full form.
                    Err(_) if reduced => {}
                    // A numeric breakdown of the full form is a status, never an error.
                    Err(_) => {
                        status = Status::Stalled {
                            constraint_violation: inf_norm(&res),
                        };
                        factored_at_x = false;
                        break 'outer;
                    }
                    Ok(si) => {
                        tm.refinements += si.refinements;
                        tm.lu_fallbacks += usize::from(si.used_lu);
                        if !(si.used_lu && reduced) {
                            break;
                        }
                    }
                }
                // The reduced form broke down or its refinement failed: first try pivot pairs
                // (a later factorisation may regularise where the first one did not).
                if kkt.form == Form::Reduced && kkt.sys.can_pair() {
                    let t = Instant::now();
                    let paired = kkt.sys.pair_pivots();
                    tm.symbolic += t.elapsed();
                    if paired? {
                        filled = Ok(());
                        continue;
                    }
                }
                let t = Instant::now();
                gn_form = if kkt.form == Form::Normal {
                    eliminated_form
                } else {
                    Form::Full { hessian: false }
                };
                kkt = new_kkt(gn_form)?;
                tm.symbolic += t.elapsed();
                let t = Instant::now();
                filled = kkt.fill(&s, &jac, None);
                tm.assembly += t.elapsed();
            }
        }
        tm.kkt_dim = kkt.sys.dim();
        tm.kkt_nnz = kkt.sys.nnz();
        tm.factor_nnz = kkt.sys.factor_nnz();
        factored_at_x = true;
        let viol = inf_norm(&res);
        stat = stationarity(&s, &jac, &r, &lam_new);
        if !stat.is_finite() || dm.iter().chain(&df).any(|v| !v.is_finite()) {
            status = Status::Stalled {
                constraint_violation: viol,
            };
            break;
        }
        let step_norm = inf_norm(&dm).max(inf_norm(&df));
        if settings.hessian == HessianMode::Auto && !exact && s.max_arity <= AUTO_MAX_ARITY {
            slow_steps = if stat > 0.5 * prev_stat {
                slow_steps + 1
            } else {
                0
            };
        }
        if feasible(&s, &jac, &x, &res, settings.feasibility_tol)
            && stat <= settings.stationarity_tol
        {
            lambda.copy_from_slice(&lam_new);
            status = Status::Converged;
            let info = IterationInfo {
                iteration: k,
                objective: obj,
                constraint_violation: viol,
                stationarity: stat,
                step_length: 0.0,
                step_norm: 0.0,
            };
            let _ = observer(&info);
            break;
        }
        if k == settings.max_iterations {
            lambda.copy_from_slice(&lam_new);
            status = Status::MaxIterations;
            break;
        }
        // Line search on phi = obj/2 + rho |c|_1.
        let t = Instant::now();
        let lnorm = inf_norm(&lam_new);
        if rho < 1.1 * lnorm {
            rho = 2.0 * lnorm;
        }
        let c1: f64 = res.iter().map(|v| v.abs()).sum();
        let phi0 = 0.5 * obj + rho * c1;
        // Round-off of evaluating phi: relative noise of the objective, plus rho times each
        // residual's own floor (its terms' magnitudes, as in the feasibility test). Near the
        // optimum of a large problem rho |c|_1 is a sum of round-off over every row, and a
        // test without it rejects the last, tiny steps on noise alone.
        let phi_noise = PHI_NOISE * phi0.abs() + rho * FEAS_FLOOR * residual_scale(&s, &jac, &x);
        let gdx: f64 = (0..nm).map(|i| r[i] / s.var[i] * dm[i]).sum();
        let dphi = (gdx - rho * c1).min(0.0);
        let mut alpha = 1.0;
        let mut accepted = false;
        let mut tried_soc = false;
        let mut use_soc = false;
        loop {
            set_trial(&s, &x, alpha, &dm, &df, &mut xt);
            if use_soc {
                add_step(&s, &sm, &sf, &mut xt);
            }
            let ok = ev.residuals(&xt, &mut res_t).is_ok();
            if ok {
                let ot = objective(&s, &xt, &mut rt);
                let phit = 0.5 * ot + rho * res_t.iter().map(|v| v.abs()).sum::<f64>();
                // Armijo, with the round-off noise of evaluating phi allowed for: near the
                // optimum the predicted decrease falls below it, and a plain comparison then
                // rejects a good step on noise alone (the step length collapses, stationarity
                // stays just above tolerance and the run ends MaxIterations).
                if phit <= phi0 + 1e-4 * alpha * dphi + phi_noise {
                    accepted = true;
                    break;
                }
            }
            if alpha == 1.0 && !tried_soc && ok {
                // Second-order correction: min |d|_H subject to J d = -c(x + dx).
                tried_soc = true;
                let mut am = vec![0.0; nm];
                let af = vec![0.0; nf];
                let mut b: Vec<f64> = res_t.iter().map(|v| -v).collect();
                let ts = Instant::now();
                let soc = kkt.apply(&s, &jac, &mut am, &af, &mut b, &mut sm, &mut sf, &mut sl);
                if let Ok(si) = &soc {
                    tm.refinements += si.refinements;
                    tm.lu_fallbacks += usize::from(si.used_lu);
                }
                let ok_soc = soc.is_ok() && sm.iter().chain(&sf).all(|v| v.is_finite());
                tm.solve += ts.elapsed();
                if ok_soc {
                    use_soc = true;
                    continue;
                }
            }
            use_soc = false;
            alpha *= 0.5;
            if alpha < 1e-10 {
                break;
            }
        }
        tm.line_search += t.elapsed();
        if !accepted {
            lambda.copy_from_slice(&lam_new);
            status = Status::Stalled {
                constraint_violation: viol,
            };
            break;
        }
        std::mem::swap(&mut x, &mut xt);
        lambda.copy_from_slice(&lam_new);
        factored_at_x = false;
        prev_stat = stat;
        prev_alpha = alpha;
        if slow_steps >= AUTO_SLOW_STEPS && !exact {
            // Slow linear convergence of Gauss-Newton: exact Hessian from here on.
            let t = Instant::now();
            exact = true;
            hp = hessian_offsets(&s);
            hess = vec![0.0; hp.last().copied().unwrap_or(0)];
            kkt = new_kkt(Form::Full { hessian: true })?;
            tm.symbolic += t.elapsed();
            tm.hessian_switch = Some(k + 1);
        }
        let info = IterationInfo {
            iteration: k,
            objective: obj,
            constraint_violation: viol,
            stationarity: stat,
            step_length: alpha,
            step_norm: alpha * step_norm,
        };
        if observer(&info) == ObserverAction::Stop {
            status = Status::Stopped;
            iterations = k + 1;
            break;
        }
    }

    // Final residuals at x (the loop may have ended after a step).
    obj = objective(&s, &x, &mut r);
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
        // forms factor the Gram matrix of J_f's columns under the rank check.
        if let Some(k) = lin_kkt.as_mut()
            && k.form == Form::Normal
            && settings.statistics
            && k.sys.is_stale()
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
        if matches!(status, Status::Stalled { .. }) {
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

/// Offsets of the per-block `k x k` Hessians in one flat buffer (and the total at the end).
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
