//! Inequality constraints: SQP with convex QP subproblems solved by Clarabel.
//!
//! A problem with inequality blocks `g(x) <= 0` or bounds `l <= x <= u` (see
//! [`Problem::add_inequality`], [`Problem::set_bounds`]) is first tried on the Newton-KKT
//! path, and solved in two phases only when that fails.
//!
//! 0. **Working set on the Newton-KKT path.** The equality-only problem is solved (the
//!    engine's own path, as if there were no inequalities). When its optimum satisfies every
//!    inequality it is returned as it is: inactive inequalities cost one evaluation of their
//!    rows. Otherwise the violated rows are made equalities and the rounds of step 2 run from
//!    there. If a round's solve is not optimal (an inconsistent working set, a free variable
//!    only an inequality determines) or the set still changes after `POLISH_ROUNDS` rounds,
//!    the answer of this step is discarded and the two phases below run.
//! 1. **Active-set identification by SQP.** At the iterate `x`, with corrections
//!    `r = x_m - z`, the step `d` solves the convex QP of the Gauss-Newton linearisation
//!
//!    ```text
//!    min  1/2 d^T W d + (W r)^T d
//!    s.t. J_c d = -c(x)          (equalities, Clarabel's zero cone)
//!         J_g d <= -g(x)         (inequalities, nonnegative cone)
//!         l - x <= d <= u - x    (bounds, nonnegative cone)
//!    ```
//!
//!    in the measured and free variables (`W = diag(1/V)`, zero on free variables). `P`, `A`
//!    are assembled as CSC matrices straight from the blocks' dense Jacobian rows (no dense
//!    matrix of the problem's size is ever formed). The step is globalised on the l1 merit
//!    function `phi = objective/2 + rho (|c|_1 + |max(g, 0)|_1 + bound violations)`, with
//!    `rho` above 1.5 times the largest QP multiplier, by Armijo backtracking. It stops when
//!    the iterate is feasible and the scaled step is below `ACTIVE_STEP_TOL`.
//! 2. **Polish with the active set as equalities.** The rows the last QP holds active
//!    (multiplier above slack) are appended to the equalities and the equality-constrained
//!    problem is solved by the engine's Newton-KKT path, from the usual starting point, to
//!    its own tolerances. Rows violated there join the active set, active rows with a
//!    negative multiplier leave it, and the polish repeats (at most `POLISH_ROUNDS` times).
//!    Its solution is returned: statistics (variance factor, redundancy numbers, w-tests,
//!    degrees of freedom) and covariances are those of the active set treated as equalities.
//!    With no row active the polished problem *is* the equality-only problem, so its answer
//!    is the same bit for bit.
//!
//! Multipliers: the Lagrangian is `objective/2 + lambda^T c + mu^T g`, so an active
//! inequality's multiplier `mu` is `>= 0` at an optimum (a bound's row is `x - u` for the
//! upper bound and `l - x` for the lower one).

use std::sync::Arc;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use num_dual::DualNum;

use super::problem::{ErasedBlock, PlacedBlock};
use super::{
    Block, Error, HessianMode, IterationInfo, ObserverAction, Problem, Settings, Solution, Status,
    Timings, VarId, VarKind,
};

/// Scaled step (standard deviations of the measured variables; `1 + |x|` relative for the
/// free ones) below which the SQP phase takes its active set as identified.
const ACTIVE_STEP_TOL: f64 = 1e-7;

/// Rounds of the polish (add violated rows, drop rows with negative multipliers).
const POLISH_ROUNDS: usize = 8;

/// Relative weight above which a row belongs to Clarabel's certificate of infeasibility.
const CERTIFICATE_TOL: f64 = 1e-6;

/// What an inequality row is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InequalityKind {
    /// A row of an inequality block `g(x) <= 0`.
    Constraint,
    /// The lower bound of a variable (row `lower - x <= 0`).
    LowerBound,
    /// The upper bound of a variable (row `x - upper <= 0`).
    UpperBound,
}

/// One inequality row at the returned iterate.
#[derive(Debug, Clone, PartialEq)]
pub struct InequalityRow {
    /// The block's name, or the bounded variable's name.
    pub name: String,
    /// Row within the block (0 for bounds).
    pub row: usize,
    /// Constraint or bound.
    pub kind: InequalityKind,
    /// The row's value `g` (`<= 0` when satisfied, `0` on the boundary).
    pub value: f64,
    /// Its multiplier `mu >= 0` (Lagrangian `objective/2 + lambda^T c + mu^T g`); 0 when
    /// inactive.
    pub multiplier: f64,
    /// Held as an equality at the solution.
    pub active: bool,
}

/// One inequality row of the problem: an inequality block's row or one side of a bound.
#[derive(Debug, Clone, Copy)]
enum Row {
    Block { block: usize, row: usize },
    Lower { bound: usize },
    Upper { bound: usize },
}

/// A placed block with only some of its rows (an inequality block's active rows).
struct SelectRows {
    inner: Arc<dyn ErasedBlock>,
    rows: Vec<usize>,
}

impl ErasedBlock for SelectRows {
    fn residuals(&self) -> usize {
        self.rows.len()
    }
    fn eval_f64(&self, x: &[f64], out: &mut [f64]) {
        let mut all = vec![0.0; self.inner.residuals()];
        self.inner.eval_f64(x, &mut all);
        for (o, &r) in out.iter_mut().zip(&self.rows) {
            *o = all[r];
        }
    }
    fn jacobian(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]) {
        let (m, k) = (self.inner.residuals(), x.len());
        let mut all_r = vec![0.0; m];
        let mut all_j = vec![0.0; m * k];
        self.inner.jacobian(x, &mut all_r, &mut all_j);
        for (i, &r) in self.rows.iter().enumerate() {
            res[i] = all_r[r];
            jac[i * k..(i + 1) * k].copy_from_slice(&all_j[r * k..(r + 1) * k]);
        }
    }
    fn lagrangian_hessian(&self, x: &[f64], lambda: &[f64], hess: &mut [f64]) {
        let mut full = vec![0.0; self.inner.residuals()];
        for (&r, &l) in self.rows.iter().zip(lambda) {
            full[r] = l;
        }
        self.inner.lagrangian_hessian(x, &full, hess);
    }
}

/// An active bound as an equality: `x - value = 0` (upper) or `value - x = 0` (lower).
struct BoundRow {
    value: f64,
    upper: bool,
}

impl Block for BoundRow {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let d = x[0] - self.value;
        out[0] = if self.upper { d } else { -d };
    }
}

/// The problem's variables in QP order (measured, then free; fixed ones are not in the QP).
struct Layout {
    /// QP column of each variable (`None` for fixed).
    col: Vec<Option<usize>>,
    /// Variable of each QP column.
    var: Vec<usize>,
    /// Weight `1/V` of each QP column (0 for free variables).
    weight: Vec<f64>,
    /// Observation of each measured column.
    obs: Vec<f64>,
    /// Measured columns come first: `0..num_measured`.
    num_measured: usize,
}

impl Layout {
    fn new(problem: &Problem) -> Self {
        let n = problem.vars.len();
        let mut col = vec![None; n];
        let (mut var, mut weight, mut obs) = (Vec::new(), Vec::new(), Vec::new());
        for (i, v) in problem.vars.iter().enumerate() {
            if let VarKind::Measured { obs: z, var: vv } = v.kind {
                col[i] = Some(var.len());
                var.push(i);
                weight.push(1.0 / vv);
                obs.push(z);
            }
        }
        let num_measured = var.len();
        for (i, v) in problem.vars.iter().enumerate() {
            if let VarKind::Free { .. } = v.kind {
                col[i] = Some(var.len());
                var.push(i);
                weight.push(0.0);
            }
        }
        Self {
            col,
            var,
            weight,
            obs,
            num_measured,
        }
    }
}

/// Residuals and Jacobian rows of a list of placed blocks at `x`.
struct Linear {
    /// Residual of every row.
    res: Vec<f64>,
    /// Jacobian triplets (row, variable, value).
    jac: Vec<(usize, usize, f64)>,
}

/// Evaluate `blocks` (residuals, and Jacobians when `with_jac`); the first non-finite block
/// is returned as its index.
fn linearize(
    problem: &Problem,
    blocks: &[PlacedBlock],
    x: &[f64],
    with_jac: bool,
) -> Result<Linear, usize> {
    let mut res = Vec::new();
    let mut jac = Vec::new();
    let mut xb = Vec::new();
    let mut rb = Vec::new();
    let mut jb = Vec::new();
    for (bi, b) in blocks.iter().enumerate() {
        let vars = problem.vars_of(b);
        xb.clear();
        xb.extend(vars.iter().map(|v| x[v.0]));
        let (m, k) = (b.block.residuals(), vars.len());
        rb.clear();
        rb.resize(m, 0.0);
        if with_jac {
            jb.clear();
            jb.resize(m * k, 0.0);
            b.block.jacobian(&xb, &mut rb, &mut jb);
            if !jb.iter().all(|v| v.is_finite()) {
                return Err(bi);
            }
            for i in 0..m {
                for (j, v) in vars.iter().enumerate() {
                    let a = jb[i * k + j];
                    if a != 0.0 {
                        jac.push((res.len() + i, v.0, a));
                    }
                }
            }
        } else {
            b.block.eval_f64(&xb, &mut rb);
        }
        if !rb.iter().all(|v| v.is_finite()) {
            return Err(bi);
        }
        res.extend_from_slice(&rb);
    }
    Ok(Linear { res, jac })
}

/// The inequality rows of a problem (blocks' rows, then each bound's finite sides).
fn inequality_rows(problem: &Problem) -> Vec<Row> {
    let mut rows = Vec::new();
    for (block, b) in problem.inequalities.iter().enumerate() {
        for row in 0..b.block.residuals() {
            rows.push(Row::Block { block, row });
        }
    }
    for (bound, b) in problem.bounds.iter().enumerate() {
        if b.lower > f64::NEG_INFINITY {
            rows.push(Row::Lower { bound });
        }
        if b.upper < f64::INFINITY {
            rows.push(Row::Upper { bound });
        }
    }
    rows
}

/// Everything evaluated at one iterate.
struct Point {
    /// Equality residuals and Jacobian.
    eq: Linear,
    /// Inequality values `g` per row of [`inequality_rows`] (bounds included).
    ineq: Vec<f64>,
    /// Jacobian triplets of the inequality blocks' rows (row of [`inequality_rows`]).
    ineq_jac: Vec<(usize, usize, f64)>,
    /// Objective `sum r^2 / V`.
    objective: f64,
}

impl Point {
    /// `|c|_1 + |max(g, 0)|_1`.
    fn violation_l1(&self) -> f64 {
        self.eq.res.iter().map(|c| c.abs()).sum::<f64>()
            + self.ineq.iter().map(|g| g.max(0.0)).sum::<f64>()
    }
    /// `max(|c|_inf, max(g, 0))`.
    fn violation_inf(&self) -> f64 {
        self.eq
            .res
            .iter()
            .map(|c| c.abs())
            .chain(self.ineq.iter().map(|g| g.max(0.0)))
            .fold(0.0, f64::max)
    }
}

/// Evaluate at `x`: `Err` names the block with a non-finite value.
fn evaluate(
    problem: &Problem,
    lay: &Layout,
    rows: &[Row],
    x: &[f64],
    with_jac: bool,
) -> Result<Point, String> {
    let eq = linearize(problem, &problem.blocks, x, with_jac)
        .map_err(|bi| problem.blocks[bi].name.to_string())?;
    let ig = linearize(problem, &problem.inequalities, x, with_jac)
        .map_err(|bi| problem.inequalities[bi].name.to_string())?;
    let mut ineq = ig.res;
    for r in rows.iter().skip(ineq.len()) {
        ineq.push(match *r {
            Row::Lower { bound } => {
                let b = problem.bounds[bound];
                b.lower - x[b.var.0]
            }
            Row::Upper { bound } => {
                let b = problem.bounds[bound];
                x[b.var.0] - b.upper
            }
            Row::Block { .. } => 0.0,
        });
    }
    let objective = (0..lay.num_measured)
        .map(|c| {
            let r = x[lay.var[c]] - lay.obs[c];
            r * r * lay.weight[c]
        })
        .sum();
    Ok(Point {
        eq,
        ineq,
        ineq_jac: ig.jac,
        objective,
    })
}

/// The name of an inequality row as reported in [`Status::Infeasible`] and [`InequalityRow`].
fn row_label(problem: &Problem, row: Row) -> (String, usize, InequalityKind) {
    match row {
        Row::Block { block, row } => (
            problem.inequalities[block].name.to_string(),
            row,
            InequalityKind::Constraint,
        ),
        Row::Lower { bound } => (
            problem.vars[problem.bounds[bound].var.0].name.to_string(),
            0,
            InequalityKind::LowerBound,
        ),
        Row::Upper { bound } => (
            problem.vars[problem.bounds[bound].var.0].name.to_string(),
            0,
            InequalityKind::UpperBound,
        ),
    }
}

fn block_row_label(b: &PlacedBlock, row: usize) -> String {
    if b.block.residuals() > 1 {
        format!("{} (row {row})", b.name)
    } else {
        b.name.to_string()
    }
}

/// The outcome of one QP.
enum QpOutcome {
    /// Step (per QP column) and multipliers (equality rows, then inequality rows).
    Step(Vec<f64>, Vec<f64>, Vec<f64>),
    /// Names of the rows of the certificate of infeasibility.
    Infeasible(Vec<String>),
    /// Clarabel did not solve it (iteration limit, numerical trouble, unbounded).
    Failed,
}

/// Solve the QP subproblem at `pt` (see the module docs).
fn qp_step(
    problem: &Problem,
    lay: &Layout,
    rows: &[Row],
    x: &[f64],
    pt: &Point,
) -> Result<QpOutcome, Error> {
    let n = lay.var.len();
    let me = pt.eq.res.len();
    let mi = rows.len();
    // P = diag(W): upper triangle, measured columns only.
    let pi: Vec<usize> = (0..lay.num_measured).collect();
    let pv: Vec<f64> = lay.weight[..lay.num_measured].to_vec();
    let p = CscMatrix::new_from_triplets(n, n, pi.clone(), pi, pv);
    let mut q = vec![0.0; n];
    for c in 0..lay.num_measured {
        q[c] = (x[lay.var[c]] - lay.obs[c]) * lay.weight[c];
    }
    let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
    let mut push = |i: usize, var: usize, a: f64| {
        if let Some(c) = lay.col[var] {
            ai.push(i);
            aj.push(c);
            av.push(a);
        }
    };
    for &(i, v, a) in &pt.eq.jac {
        push(i, v, a);
    }
    for &(i, v, a) in &pt.ineq_jac {
        push(me + i, v, a);
    }
    for (i, r) in rows.iter().enumerate() {
        match *r {
            Row::Lower { bound } => push(me + i, problem.bounds[bound].var.0, -1.0),
            Row::Upper { bound } => push(me + i, problem.bounds[bound].var.0, 1.0),
            Row::Block { .. } => {}
        }
    }
    let a = CscMatrix::new_from_triplets(me + mi, n, ai, aj, av);
    let b: Vec<f64> = pt
        .eq
        .res
        .iter()
        .chain(&pt.ineq)
        .map(|v| -v)
        .collect::<Vec<_>>();
    let mut cones = Vec::new();
    if me > 0 {
        cones.push(SupportedConeT::ZeroConeT(me));
    }
    if mi > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(mi));
    }
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .max_iter(200)
        .tol_gap_abs(1e-11)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-11)
        .build()
        .map_err(|e| Error::Factorization(format!("QP settings: {e}")))?;
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
        .map_err(|e| Error::Factorization(format!("QP set-up: {e}")))?;
    solver.solve();
    let sol = &solver.solution;
    Ok(match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            // A row is active when its multiplier exceeds its slack (interior-point
            // complementarity); inactive rows get multiplier 0.
            let mu = sol.z[me..]
                .iter()
                .zip(&sol.s[me..])
                .map(|(&z, &sl)| if z > sl { z } else { 0.0 })
                .collect();
            QpOutcome::Step(sol.x.clone(), sol.z[..me].to_vec(), mu)
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            let zmax = sol.z.iter().fold(0.0f64, |m, z| m.max(z.abs()));
            let mut names = Vec::new();
            for (i, z) in sol.z.iter().enumerate() {
                if zmax > 0.0 && z.abs() > CERTIFICATE_TOL * zmax {
                    names.push(if i < me {
                        let bi = eq_block_of_row(problem, i);
                        let start: usize = problem.blocks[..bi]
                            .iter()
                            .map(|b| b.block.residuals())
                            .sum();
                        block_row_label(&problem.blocks[bi], i - start)
                    } else {
                        match rows[i - me] {
                            Row::Block { block, row } => {
                                block_row_label(&problem.inequalities[block], row)
                            }
                            r @ Row::Lower { .. } => {
                                format!("lower bound of {}", row_label(problem, r).0)
                            }
                            r @ Row::Upper { .. } => {
                                format!("upper bound of {}", row_label(problem, r).0)
                            }
                        }
                    });
                }
            }
            QpOutcome::Infeasible(names)
        }
        _ => QpOutcome::Failed,
    })
}

/// The equality block holding global equality row `row`.
fn eq_block_of_row(problem: &Problem, row: usize) -> usize {
    let mut acc = 0;
    for (bi, b) in problem.blocks.iter().enumerate() {
        acc += b.block.residuals();
        if row < acc {
            return bi;
        }
    }
    problem.blocks.len().saturating_sub(1)
}

/// A solution from the SQP phase alone (infeasible, stopped, not converged).
#[allow(clippy::too_many_arguments)]
fn phase_solution(
    problem: &Problem,
    status: Status,
    x: Vec<f64>,
    x0: &[f64],
    iterations: usize,
    pt: Option<&Point>,
    lambda: Vec<f64>,
    t_start: Instant,
) -> Solution {
    let mut block_offsets = vec![0];
    for b in &problem.blocks {
        block_offsets.push(block_offsets.last().copied().unwrap_or(0) + b.block.residuals());
    }
    let m = block_offsets.last().copied().unwrap_or(0);
    let lambda = if lambda.len() == m {
        lambda
    } else {
        vec![0.0; m]
    };
    let rows = inequality_rows(problem);
    let inequalities = match pt {
        Some(pt) => rows
            .iter()
            .zip(&pt.ineq)
            .map(|(&r, &g)| {
                let (name, row, kind) = row_label(problem, r);
                InequalityRow {
                    name,
                    row,
                    kind,
                    value: g,
                    multiplier: 0.0,
                    active: false,
                }
            })
            .collect(),
        None => Vec::new(),
    };
    let timings = Timings {
        total: t_start.elapsed(),
        ..Timings::default()
    };
    Solution {
        status,
        corrections: x.iter().zip(x0).map(|(a, b)| a - b).collect(),
        objective: pt.map_or(f64::NAN, |p| p.objective),
        iterations,
        constraint_violation: pt.map_or(f64::NAN, |p| p.violation_inf()),
        stationarity: f64::NAN,
        statistics: None,
        multipliers: lambda,
        block_offsets,
        timings,
        optimal: false,
        dependent: Vec::new(),
        linearization: None,
        inequalities,
        values: x,
    }
}

/// Solve a problem with inequalities (see the module docs).
pub(crate) fn solve<F>(
    problem: &Problem,
    settings: &Settings,
    mut observer: F,
) -> Result<Solution, Error>
where
    F: FnMut(&IterationInfo) -> ObserverAction,
{
    let t_start = Instant::now();
    settings.validate()?;
    if !super::solver::validate_variables(problem, settings.feasibility_tol)? {
        return Err(Error::NoMeasurements);
    }
    let lay = Layout::new(problem);
    let rows = inequality_rows(problem);
    let x0: Vec<f64> = problem
        .vars
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    // Newton-KKT path first: the equality-only optimum, then working-set rounds; the
    // Clarabel SQP runs only when these fail (see the module docs).
    let mut active = vec![false; rows.len()];
    if let Some(sol) = polish(
        problem,
        settings,
        &lay,
        &rows,
        &mut active,
        0,
        &x0,
        t_start,
        Polish::Start,
        &mut observer,
    )? {
        return Ok(sol);
    }
    let sqp = Sqp {
        problem,
        settings,
        lay: &lay,
        rows: &rows,
        x0: &x0,
        t_start,
    };
    let (mut active, iterations) = match sqp.run(&mut observer)? {
        SqpEnd::Active { active, iterations } => (active, iterations),
        SqpEnd::Done(sol) => return Ok(*sol),
    };
    let sol = polish(
        problem,
        settings,
        &lay,
        &rows,
        &mut active,
        iterations,
        &x0,
        t_start,
        Polish::AfterSqp,
        &mut observer,
    )?;
    sol.ok_or_else(|| Error::Factorization("inequality polish: no round was run".into()))
}

/// The SQP phase (step 1 of the module docs) and what it reads.
struct Sqp<'a> {
    problem: &'a Problem,
    settings: &'a Settings,
    lay: &'a Layout,
    rows: &'a [Row],
    /// The starting point (observations, initial values, fixed values).
    x0: &'a [f64],
    t_start: Instant,
}

/// How the SQP phase ended.
enum SqpEnd {
    /// The active set is identified (per row of [`inequality_rows`]) after `iterations`.
    Active {
        active: Vec<bool>,
        iterations: usize,
    },
    /// The solve ends here (infeasible, stalled, not finite, stopped, iteration limit).
    Done(Box<Solution>),
}

impl Sqp<'_> {
    /// Iterate QP steps with an l1 merit line search until the iterate is feasible and the
    /// scaled step small.
    fn run(
        &self,
        observer: &mut dyn FnMut(&IterationInfo) -> ObserverAction,
    ) -> Result<SqpEnd, Error> {
        let (problem, lay, rows) = (self.problem, self.lay, self.rows);
        let mut x = self.x0.to_vec();
        let mut rho = 0.0f64;
        let mut pt = match evaluate(problem, lay, rows, &x, true) {
            Ok(p) => p,
            Err(block) => return Ok(self.end(Status::NonFinite { block }, x, 0, None, Vec::new())),
        };
        let mut last_lambda = Vec::new();
        for k in 0..self.settings.max_iterations {
            let (d, lambda, mu) = match qp_step(problem, lay, rows, &x, &pt)? {
                QpOutcome::Step(d, l, mu) => (d, l, mu),
                QpOutcome::Infeasible(constraints) => {
                    let st = Status::Infeasible { constraints };
                    return Ok(self.end(st, x, k, Some(&pt), last_lambda));
                }
                QpOutcome::Failed => {
                    let st = Status::Stalled {
                        constraint_violation: pt.violation_inf(),
                    };
                    return Ok(self.end(st, x, k, Some(&pt), last_lambda));
                }
            };
            last_lambda = lambda.clone();
            let step_scaled = d
                .iter()
                .enumerate()
                .map(|(c, dc)| {
                    if c < lay.num_measured {
                        dc.abs() * lay.weight[c].sqrt()
                    } else {
                        dc.abs() / (1.0 + x[lay.var[c]].abs())
                    }
                })
                .fold(0.0, f64::max);
            let viol = pt.violation_inf();
            if viol <= self.settings.feasibility_tol && step_scaled <= ACTIVE_STEP_TOL {
                let active = mu.iter().map(|&m| m > 0.0).collect();
                return Ok(SqpEnd::Active {
                    active,
                    iterations: k,
                });
            }
            let mult_max = lambda.iter().chain(&mu).fold(0.0f64, |m, v| m.max(v.abs()));
            rho = rho.max(1.5 * mult_max + 1e-8);
            let Some((xt, alpha)) = self.line_search(&x, &d, &pt, rho) else {
                let st = Status::Stalled {
                    constraint_violation: viol,
                };
                return Ok(self.end(st, x, k, Some(&pt), last_lambda));
            };
            x = xt;
            pt = match evaluate(problem, lay, rows, &x, true) {
                Ok(p) => p,
                Err(block) => {
                    let st = Status::NonFinite { block };
                    return Ok(self.end(st, x, k + 1, None, last_lambda));
                }
            };
            let info = IterationInfo {
                iteration: k + 1,
                objective: pt.objective,
                constraint_violation: pt.violation_inf(),
                stationarity: step_scaled,
                step_length: alpha,
                step_norm: d.iter().fold(0.0f64, |m, v| m.max(v.abs())) * alpha,
                // The QP subproblems are factored inside clarabel, not counted here.
                factorizations: 0,
            };
            if observer(&info) == ObserverAction::Stop {
                return Ok(self.end(Status::Stopped, x, k + 1, Some(&pt), last_lambda));
            }
        }
        let max = self.settings.max_iterations;
        Ok(self.end(Status::MaxIterations, x, max, Some(&pt), last_lambda))
    }

    /// Armijo backtracking on the l1 merit function `objective/2 + rho violation_l1` along
    /// the step `d` (per QP column) from `x`: the accepted point and step length, or `None`
    /// when 40 halvings find no decrease.
    fn line_search(&self, x: &[f64], d: &[f64], pt: &Point, rho: f64) -> Option<(Vec<f64>, f64)> {
        let lay = self.lay;
        let phi = |p: &Point| 0.5 * p.objective + rho * p.violation_l1();
        let grad_d: f64 = (0..lay.num_measured)
            .map(|c| (x[lay.var[c]] - lay.obs[c]) * lay.weight[c] * d[c])
            .sum();
        let dir = (grad_d - rho * pt.violation_l1()).min(0.0);
        let phi0 = phi(pt);
        let mut alpha = 1.0;
        let mut xt = x.to_vec();
        for _ in 0..40 {
            xt.copy_from_slice(x);
            for (c, &v) in lay.var.iter().enumerate() {
                xt[v] += alpha * d[c];
            }
            if let Ok(p) = evaluate(self.problem, lay, self.rows, &xt, false) {
                let noise = 1e-13 * (1.0 + phi0.abs());
                if phi(&p) <= phi0 + 1e-4 * alpha * dir + noise {
                    return Some((xt, alpha));
                }
            }
            alpha *= 0.5;
        }
        None
    }

    /// End the solve in the SQP phase with `status` at `x`.
    fn end(
        &self,
        status: Status,
        x: Vec<f64>,
        iterations: usize,
        pt: Option<&Point>,
        lambda: Vec<f64>,
    ) -> SqpEnd {
        SqpEnd::Done(Box::new(phase_solution(
            self.problem,
            status,
            x,
            self.x0,
            iterations,
            pt,
            lambda,
            self.t_start,
        )))
    }
}

/// Where a polish starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Polish {
    /// From the equality-only problem (no row active): `None` unless it ends optimal with
    /// a verified active set, so that the caller falls back to the SQP phase.
    Start,
    /// From the SQP phase's active set: its outcome is the solve's, whatever it is.
    AfterSqp,
}

/// Phase 2 (see the module docs).
#[allow(clippy::too_many_arguments)]
fn polish(
    problem: &Problem,
    settings: &Settings,
    lay: &Layout,
    rows: &[Row],
    active: &mut [bool],
    qp_iterations: usize,
    x0: &[f64],
    t_start: Instant,
    mode: Polish,
    observer: &mut dyn FnMut(&IterationInfo) -> ObserverAction,
) -> Result<Option<Solution>, Error> {
    let nb = problem.blocks.len();
    let m_eq: usize = problem.blocks.iter().map(|b| b.block.residuals()).sum();
    let mut iterations = qp_iterations;
    let mut warm: Option<Vec<f64>> = None;
    let max_arity = problem
        .blocks
        .iter()
        .chain(&problem.inequalities)
        .map(|b| problem.vars_of(b).len())
        .max()
        .unwrap_or(0);
    let active_settings =
        if settings.hessian == HessianMode::Auto && max_arity <= super::solver::AUTO_MAX_ARITY {
            Settings {
                hessian: HessianMode::Exact,
                ..settings.clone()
            }
        } else {
            settings.clone()
        };
    for round in 0..POLISH_ROUNDS {
        let (mut aug, placed_rows) = with_active_rows(problem, rows, active)?;
        // A later round starts its free variables at the previous round's optimum.
        if let Some(w) = &warm {
            for (v, &value) in aug.vars.iter_mut().zip(w) {
                if let VarKind::Free { init } = &mut v.kind {
                    *init = value;
                }
            }
        }
        let mut sol = if aug.blocks.is_empty() {
            // Nothing constrains the measured variables: they keep their observations.
            let x = x0.to_vec();
            let pt = evaluate(problem, lay, rows, &x, false).map_err(|b| {
                Error::Factorization(format!("block `{b}` is not finite at the start"))
            })?;
            let mut s = phase_solution(
                problem,
                Status::Converged,
                x,
                x0,
                qp_iterations,
                Some(&pt),
                Vec::new(),
                t_start,
            );
            s.optimal = true;
            s.stationarity = 0.0;
            s
        } else {
            // With rows held active, `Auto` takes the exact Hessian from the start (where it
            // would switch to it): Gauss-Newton is slow at an active row's curvature.
            let st = if placed_rows.is_empty() {
                settings
            } else {
                &active_settings
            };
            super::solver::solve_with_observer(&aug, st, &mut *observer)?
        };
        iterations += sol.iterations;
        if warm.is_some() {
            // Corrections of free variables are from the problem's own start.
            for (c, (x, z)) in sol.corrections.iter_mut().zip(sol.values.iter().zip(x0)) {
                *c = x - z;
            }
        }
        if matches!(sol.status, Status::Stopped) || (!sol.is_optimal() && mode == Polish::AfterSqp)
        {
            sol.iterations = iterations;
            sol.inequalities = report(problem, rows, &sol, &placed_rows, None)?;
            return Ok(Some(sol));
        }
        if !sol.is_optimal() {
            return Ok(None);
        }
        // Multipliers of the placed active rows, in the order of `placed_rows`.
        let mu: Vec<f64> = sol.multipliers[sol.block_offsets[nb]..].to_vec();
        let pt = evaluate(problem, lay, rows, &sol.values, false)
            .map_err(|b| Error::Factorization(format!("block `{b}` is not finite")))?;
        let mu_scale = 1.0 + mu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut changed = false;
        for (i, &g) in pt.ineq.iter().enumerate() {
            if !active[i] && g > settings.feasibility_tol {
                active[i] = true;
                changed = true;
            }
        }
        for (&i, &m) in placed_rows.iter().zip(&mu) {
            if m < -1e-8 * mu_scale {
                active[i] = false;
                changed = true;
            }
        }
        warm = Some(sol.values.clone());
        if changed && round + 1 == POLISH_ROUNDS && mode == Polish::Start {
            return Ok(None);
        }
        if !changed || round + 1 == POLISH_ROUNDS {
            sol.iterations = iterations;
            sol.inequalities = report(problem, rows, &sol, &placed_rows, Some(&pt))?;
            sol.multipliers.truncate(m_eq);
            sol.block_offsets.truncate(nb + 1);
            if changed {
                sol.status = Status::MaxIterations;
                sol.optimal = false;
                sol.statistics = None;
            }
            sol.timings.total = t_start.elapsed();
            return Ok(Some(sol));
        }
    }
    Ok(None)
}

/// The inequality rows at the solution.
fn report(
    problem: &Problem,
    rows: &[Row],
    sol: &Solution,
    placed_rows: &[usize],
    pt: Option<&Point>,
) -> Result<Vec<InequalityRow>, Error> {
    let nb = problem.blocks.len();
    let owned;
    let pt = match pt {
        Some(p) => p,
        None => {
            let lay = Layout::new(problem);
            owned = evaluate(problem, &lay, rows, &sol.values, false)
                .map_err(|b| Error::Factorization(format!("block `{b}` is not finite")))?;
            &owned
        }
    };
    let mut mult = vec![0.0; rows.len()];
    let mut act = vec![false; rows.len()];
    let base = sol.block_offsets.get(nb).copied().unwrap_or(0);
    for (j, &i) in placed_rows.iter().enumerate() {
        act[i] = true;
        mult[i] = sol.multipliers.get(base + j).copied().unwrap_or(f64::NAN);
    }
    Ok(rows
        .iter()
        .enumerate()
        .map(|(i, &r)| {
            let (name, row, kind) = row_label(problem, r);
            InequalityRow {
                name,
                row,
                kind,
                value: pt.ineq[i],
                multiplier: mult[i],
                active: act[i],
            }
        })
        .collect())
}

/// The equality problem: `problem`'s equalities plus the active rows, one block per
/// inequality block with active rows and one per active bound side. Returns it and, for
/// each appended row in order, its index in `rows`.
fn with_active_rows(
    problem: &Problem,
    rows: &[Row],
    active: &[bool],
) -> Result<(Problem, Vec<usize>), Error> {
    let mut aug = Problem {
        vars: problem.vars.clone(),
        blocks: problem.blocks.clone(),
        block_vars: problem.block_vars.clone(),
        elimination_order: problem.elimination_order.clone(),
        inequalities: Vec::new(),
        bounds: Vec::new(),
    };
    let mut placed = Vec::new();
    let mut i = 0;
    while i < rows.len() {
        match rows[i] {
            Row::Block { block, .. } => {
                let b = &problem.inequalities[block];
                let m = b.block.residuals();
                let sel: Vec<usize> = (0..m).filter(|&r| active[i + r]).collect();
                if !sel.is_empty() {
                    let vars: Vec<VarId> = problem.vars_of(b).to_vec();
                    placed.extend(sel.iter().map(|r| i + r));
                    let inner = b.block.clone();
                    let block: Arc<dyn ErasedBlock> = Arc::new(SelectRows { inner, rows: sel });
                    aug.place(b.name.clone(), &vars, block)?;
                }
                i += m;
            }
            Row::Lower { bound } | Row::Upper { bound } => {
                if active[i] {
                    let bd = problem.bounds[bound];
                    let upper = matches!(rows[i], Row::Upper { .. });
                    let value = if upper { bd.upper } else { bd.lower };
                    let side = if upper { "upper" } else { "lower" };
                    let name = format!("{side} bound of {}", problem.vars[bd.var.0].name);
                    placed.push(i);
                    let block: Arc<dyn ErasedBlock> = Arc::new(BoundRow { value, upper });
                    aug.place(name.into(), &[bd.var], block)?;
                }
                i += 1;
            }
        }
    }
    Ok((aug, placed))
}
