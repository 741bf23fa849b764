//! The paper's hand-reduced 4N+1 system for one horizontal corridor (Section 5.1, Appendix A.1).
//!
//! The full horizontal problem has the 9N+1 measured quantities of [`CorridorObs`], the base
//! heading `theta0` (the gauge: only `p_0` and `p_N` are known, so the world direction of the
//! base `p_0 -> q_0` is a free unknown) and 5N+2 constraint rows: basic `h_n`, framing `f_n`,
//! rectification `phi_n` and the 2-D alignment `g`. Its KKT system has 14N+4 equations.
//!
//! The reduction keeps `Gamma = {alpha_1..N, gamma_1..N, d1_1..N-1, ell_0..N, mu}` (4N+1
//! unknowns) and obtains every other primal and dual variable from them in closed form:
//!
//! | dependent | from | paper |
//! |---|---|---|
//! | `d1_N` | alignment, chord form `abs(p_N) = abs(P_N - P_0)` | (32), gauge-corrected |
//! | `beta_n`, `d2_n` | framing `f_n` (polar form of `q_n - q_{n-1}`) | (28) |
//! | `vartheta_n` | basic `h_n` | (26) |
//! | `varsigma_n`, `delta_n` | rectification `phi_n` | (29) |
//! | `lambda_h` | stationarity in `vartheta` | (27) |
//! | `lambda_phi` | stationarity in `varsigma`, `delta` | (30) |
//! | `lambda_g` | stationarity in `theta0`: `lambda_g = mu R(theta0) p_N / abs(p_N)` | (gauge) |
//! | `lambda_f` | stationarity in `beta`, `d2` ([`Elimination::Orthogonal`]) or in `d1`, `d2` ([`Elimination::Paper`]) | (31) |
//!
//! The 4N+1 remaining equations are the stationarity conditions in `alpha`, `gamma`, `ell`
//! and either `d1` (orthogonal elimination) or `beta` (the paper's). They are solved by
//! Newton's method; the dense Jacobian comes from num-dual dual numbers seeded in chunks of
//! [`CHUNK`] directions, and each step is a dense LU solve (the engine's `DenseLu`). The
//! derivation, each equation's correspondence to the paper and the paper's typos are in
//! `docs/reduced.md`.
//!
//! The paper's elimination of `lambda_f` solves, per cell, a 2x2 system with determinant
//! `sin(hq_i - hp_i)`: exactly zero for parallel rows. The default orthogonal elimination
//! uses the stationarity in `beta` instead, which gives `lambda_f` in the orthonormal basis
//! `(u(hq_i), J u(hq_i))` of the right row: it has no such singularity.

use num_dual::{DualNum, DualSVec64};
use std::f64::consts::PI;

use super::types::{CellObs, CorridorObs, Obs, Point};
use crate::engine::DenseLu;
use crate::geometry::wrap_angle;

/// Number of Jacobian columns seeded per dual-number pass.
pub const CHUNK: usize = 8;

/// Which stationarity equations eliminate the framing multipliers `lambda_f`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elimination {
    /// From the stationarity in `beta_i` and `d2_i`: `lambda_f` in the orthonormal frame of
    /// the right row (well conditioned for parallel rows). The stationarity in `d1` stays in
    /// the reduced system.
    Orthogonal,
    /// The paper's eq. (31): from the stationarity in `d1_i` and `d2_i`, a 2x2 system with
    /// determinant `sin(hq_i - hp_i)`. The stationarity in `beta` stays in the reduced system.
    /// Singular for parallel rows: a cell with `abs(det) < min_det` ends the solve with
    /// [`Status::Singular`].
    Paper,
}

/// Settings of the reduced Newton solver.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Maximum number of Newton iterations. Default 30.
    pub max_iter: usize,
    /// Stop when every scaled residual (in units of its variable: rad or m) is at most this.
    /// Default 1e-11.
    pub tol: f64,
    /// How `lambda_f` is eliminated. Default [`Elimination::Orthogonal`].
    pub elimination: Elimination,
    /// Smallest `abs(sin(hq_i - hp_i))` accepted by [`Elimination::Paper`]. Default 1e-8.
    pub min_det: f64,
    /// Keep a factored Jacobian while it halves the residual at each full step (simplified
    /// Newton), forming a new one only when it does not. Default true.
    pub reuse_jacobian: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            max_iter: 30,
            tol: 1e-11,
            elimination: Elimination::Orthogonal,
            min_det: 1e-8,
            reuse_jacobian: true,
        }
    }
}

impl Settings {
    /// Check the settings.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field, must, got| Err(Error::Settings(SettingsError { field, must, got }));
        if self.max_iter == 0 {
            return bad("max_iter", "at least 1", 0.0);
        }
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return bad("tol", "finite and positive", self.tol);
        }
        if !(self.min_det.is_finite() && self.min_det >= 0.0) {
            return bad("min_det", "finite and non-negative", self.min_det);
        }
        Ok(())
    }
}

/// A settings field out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} must be {must} (got {got})")]
pub struct SettingsError {
    /// The field, e.g. `tol`.
    pub field: &'static str,
    /// What it must be, e.g. `finite and positive`.
    pub must: &'static str,
    /// Its value.
    pub got: f64,
}

/// Bad input to the reduced solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// The corridor has no cells.
    #[error("the corridor has no cells (N = 0)")]
    NoCells,
    /// A measurement's mean is not finite.
    #[error("{quantity} of cell {cell} is not finite (mean {mean})")]
    NonFiniteMean {
        /// Quantity name (`alpha`, `d1`, ...).
        quantity: &'static str,
        /// Cell index 1..=N (0 for `ell0`).
        cell: usize,
        /// The offending value.
        mean: f64,
    },
    /// A measurement's variance is not finite and positive.
    #[error("{quantity} of cell {cell} has variance {var}; it must be finite and > 0")]
    BadVariance {
        /// Quantity name (`alpha`, `d1`, ...).
        quantity: &'static str,
        /// Cell index 1..=N (0 for `ell0`).
        cell: usize,
        /// The offending variance.
        var: f64,
    },
    /// The known end points are not finite or coincide.
    #[error("the known ends p_0 = {p0:?} and p_N = {pn:?} must be finite and distinct")]
    BadEnds {
        /// Known first tree of the left row.
        p0: Point,
        /// Known last tree of the left row.
        pn: Point,
    },
    /// Invalid settings.
    #[error("invalid reduced-solver settings: {0}")]
    Settings(SettingsError),
    /// [`reduced_system`] was given a point of the wrong length, or one at which the
    /// dependent variables cannot be formed.
    #[error("the reduced system cannot be formed at that point: {0}")]
    BadPoint(String),
}

/// How the reduced Newton iterations ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// All scaled residuals are below tolerance.
    Converged,
    /// The iteration limit was reached; the last iterate is returned.
    MaxIterations,
    /// The reduced Jacobian or an elimination is singular: use the full KKT path instead.
    Singular {
        /// What broke down, in words (which cell, which elimination).
        reason: String,
    },
    /// No step could reduce the residual (or the dependent variables could not be formed
    /// along the Newton direction): the measurements may contradict the known ends grossly.
    Stalled {
        /// Scaled residual (infinity norm) at the last iterate.
        residual: f64,
    },
    /// The 4N+1 residual met the tolerance, but a constraint of the full problem, evaluated
    /// afresh on the returned trees and adjusted quantities, misses by more than its
    /// allowance (see [`solve_reduced`]): the elimination lost accuracy. Use the KKT path.
    Inexact {
        /// Which constraint, e.g. `cell 3 delta` or `framing p_N`.
        what: String,
        /// Its violation, in its own units (rad or m).
        violation: f64,
        /// The allowance it broke, same units.
        allowance: f64,
    },
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Converged => write!(f, "converged"),
            Self::MaxIterations => write!(f, "at its iteration limit"),
            Self::Singular { reason } => write!(f, "singular: {reason}"),
            Self::Stalled { residual } => write!(f, "stalled at scaled residual {residual:.3e}"),
            Self::Inexact {
                what,
                violation,
                allowance,
            } => write!(
                f,
                "inexact: {what} misses by {violation:.3e}, above its allowance {allowance:.3e}"
            ),
        }
    }
}

/// Lagrange multipliers of the full problem recovered from the reduced solution, for the
/// Lagrangian `sum dx^2 / V + sum lambda^T c` (the paper's convention, eq. (7)).
#[derive(Debug, Clone, PartialEq)]
pub struct Multipliers {
    /// `lambda_h[n-1]` for the basic constraint
    /// `h_n = alpha_n - beta_n + gamma_n + vartheta_n - gamma_{n-1} - vartheta_{n-1}` (with
    /// `gamma_0 = pi`, `vartheta_0 = 0`).
    pub h: Vec<f64>,
    /// `f[n-1]` for the framing constraint `f_n = p_n - ell_n u(hp_n + gamma_n) - q_n`
    /// (base frame: origin `p_0`, x along `p_0 -> q_0`).
    pub f: Vec<Point>,
    /// `phi[n-1]` for the rectification constraint, written in cell n's frame (rotated by
    /// `-hp_{n-1}`): `d1_n u(alpha_n) - ell_n u(alpha_n + gamma_n) + delta_n u(varsigma_n +
    /// gamma_{n-1}) = 0`.
    pub phi: Vec<Point>,
    /// For the alignment `P_0 + R(theta0) p_N - P_N = 0` (world frame).
    pub g: Point,
}

/// The reduced solver's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// How the iterations ended.
    pub status: Status,
    /// Corrected quantities (means replaced; variances and counts as observed).
    pub adjusted: CorridorObs,
    /// Left-row trees `p_0..=p_N` in the world frame.
    pub p: Vec<Point>,
    /// Right-row trees `q_0..=q_N` in the world frame.
    pub q: Vec<Point>,
    /// World direction of the base `p_0 -> q_0` (the gauge unknown), radians.
    pub heading_rad: f64,
    /// Multipliers of the full problem.
    pub multipliers: Multipliers,
    /// Newton iterations taken.
    pub iterations: usize,
    /// Jacobians formed (and factored).
    pub jacobians: usize,
    /// Final scaled residual of the 4N+1 equations (infinity norm, rad or m).
    pub residual: f64,
    /// Smallest `abs(sin(hq_i - hp_i))` over the cells at the last iterate: the determinant
    /// of the paper's elimination (31).
    pub min_abs_sin: f64,
    /// The last iterate of the 4N+1 unknowns `Gamma` (order: [`reduced_unknown_names`]).
    pub unknowns: Vec<f64>,
}

impl Solution {
    /// The sum of weighted squared corrections `sum dx^2 / V` (the objective (1)).
    pub fn pvv(&self, obs: &CorridorObs) -> f64 {
        corridor_obs_flat(obs)
            .iter()
            .zip(corridor_obs_flat(&self.adjusted))
            .map(|(o, a)| {
                let dx = a.mean - o.mean;
                dx * dx / o.var
            })
            .sum()
    }
}

/// Every observation of a corridor in a fixed order: `ell0`, then per cell `alpha, beta,
/// gamma, vartheta, varsigma, d1, d2, delta, ell`.
pub fn corridor_obs_flat(obs: &CorridorObs) -> Vec<Obs> {
    let mut out = Vec::with_capacity(1 + 9 * obs.cells.len());
    out.push(obs.ell0);
    for c in &obs.cells {
        out.extend_from_slice(&[
            c.alpha, c.beta, c.gamma, c.vartheta, c.varsigma, c.d1, c.d2, c.delta, c.ell,
        ]);
    }
    out
}

/// Observed means and variances, one vector per quantity.
struct Data {
    n: usize,
    /// Chord `abs(P_N - P_0)`.
    chord: f64,
    alpha: Vec<(f64, f64)>,
    beta: Vec<(f64, f64)>,
    gamma: Vec<(f64, f64)>,
    vartheta: Vec<(f64, f64)>,
    varsigma: Vec<(f64, f64)>,
    d1: Vec<(f64, f64)>,
    d2: Vec<(f64, f64)>,
    delta: Vec<(f64, f64)>,
    /// `ell_0..=ell_N`.
    ell: Vec<(f64, f64)>,
}

impl Data {
    fn new(obs: &CorridorObs, chord: f64) -> Result<Self, Error> {
        let n = obs.cells.len();
        if n == 0 {
            return Err(Error::NoCells);
        }
        let check = |quantity: &'static str, cell: usize, o: Obs| {
            if !o.mean.is_finite() {
                return Err(Error::NonFiniteMean {
                    quantity,
                    cell,
                    mean: o.mean,
                });
            }
            if !(o.var.is_finite() && o.var > 0.0) {
                return Err(Error::BadVariance {
                    quantity,
                    cell,
                    var: o.var,
                });
            }
            Ok((o.mean, o.var))
        };
        let pick = |quantity: &'static str, get: fn(&CellObs) -> Obs| {
            obs.cells
                .iter()
                .enumerate()
                .map(|(i, c)| check(quantity, i + 1, get(c)))
                .collect::<Result<Vec<_>, _>>()
        };
        let mut ell = vec![check("ell", 0, obs.ell0)?];
        ell.extend(pick("ell", |c| c.ell)?);
        Ok(Self {
            n,
            chord,
            alpha: pick("alpha", |c| c.alpha)?,
            beta: pick("beta", |c| c.beta)?,
            gamma: pick("gamma", |c| c.gamma)?,
            vartheta: pick("vartheta", |c| c.vartheta)?,
            varsigma: pick("varsigma", |c| c.varsigma)?,
            d1: pick("d1", |c| c.d1)?,
            d2: pick("d2", |c| c.d2)?,
            delta: pick("delta", |c| c.delta)?,
            ell,
        })
    }

    /// Number of reduced unknowns and equations, 4N+1.
    fn dim(&self) -> usize {
        4 * self.n + 1
    }

    /// The starting point: measured values, `mu = 0`.
    fn start(&self) -> Vec<f64> {
        let n = self.n;
        let mut g = Vec::with_capacity(self.dim());
        g.push(self.ell[0].0);
        for i in 0..n {
            g.extend([self.alpha[i].0, self.gamma[i].0, self.ell[i + 1].0]);
            if i + 1 < n {
                g.push(self.d1[i].0);
            }
        }
        g.push(0.0);
        g
    }
}

/// Cell-interleaved layout of `Gamma`: `ell_0`, then per cell `i` (0-based) `alpha, gamma,
/// ell_{i+1}` and (except the last cell) `d1`, then `mu`. Interleaving keeps the columns of a
/// dual-number chunk within a few consecutive cells, so the forward recursions of the cells
/// before them carry no derivatives.
const fn slot(i: usize) -> usize {
    1 + 4 * i
}

/// Why the dependent variables could not be formed at a point.
#[derive(Debug, Clone, PartialEq)]
enum Breakdown {
    /// The chord cannot be reached by the last left segment (no real `d1_N > 0`).
    Alignment,
    /// A dependent length vanished.
    ZeroLength { what: &'static str, cell: usize },
    /// The paper's 2x2 elimination is singular.
    PaperSingular { cell: usize, det: f64 },
}

impl Breakdown {
    fn describe(&self) -> String {
        match self {
            Self::Alignment => {
                "the last left segment cannot reach the known end p_N (no real d1_N > 0)".into()
            }
            Self::ZeroLength { what, cell } => {
                format!("the dependent length {what} of cell {cell} vanished")
            }
            Self::PaperSingular { cell, det } => format!(
                "the paper's elimination (31) is singular at cell {cell}: \
                 sin(hq - hp) = {det:.3e} (parallel rows); use Elimination::Orthogonal \
                 or the full KKT path"
            ),
        }
    }
}

type V2<D> = [D; 2];

fn dot<D: DualNum<Primitive = f64> + Copy>(a: V2<D>, b: V2<D>) -> D {
    a[0] * b[0] + a[1] * b[1]
}

/// Counter-clockwise quarter turn `J v`.
fn perp<D: DualNum<Primitive = f64> + Copy>(v: V2<D>) -> V2<D> {
    [-v[1], v[0]]
}

fn add<D: DualNum<Primitive = f64> + Copy>(a: V2<D>, b: V2<D>) -> V2<D> {
    [a[0] + b[0], a[1] + b[1]]
}

fn sub<D: DualNum<Primitive = f64> + Copy>(a: V2<D>, b: V2<D>) -> V2<D> {
    [a[0] - b[0], a[1] - b[1]]
}

fn scale<D: DualNum<Primitive = f64> + Copy>(s: D, a: V2<D>) -> V2<D> {
    [a[0] * s, a[1] * s]
}

fn unit<D: DualNum<Primitive = f64> + Copy>(angle: D) -> V2<D> {
    let (s, c) = angle.sin_cos();
    [c, s]
}

/// Wrap an angle to (-pi, pi] by subtracting a constant (derivatives unchanged).
fn wrap<D: DualNum<Primitive = f64> + Copy>(a: D) -> D {
    let r = a.re();
    a - (r - wrap_angle(r))
}

/// Everything the reduction computes at one point `Gamma`.
struct Eval<D> {
    /// The 4N+1 scaled residuals.
    residual: Vec<D>,
    /// Corrected quantities.
    alpha: Vec<D>,
    beta: Vec<D>,
    gamma: Vec<D>,
    vartheta: Vec<D>,
    varsigma: Vec<D>,
    d1: Vec<D>,
    d2: Vec<D>,
    delta: Vec<D>,
    ell: Vec<D>,
    /// Tree positions in the base frame.
    p: Vec<V2<D>>,
    q: Vec<V2<D>>,
    lambda_h: Vec<D>,
    lambda_f: Vec<V2<D>>,
    lambda_phi: Vec<V2<D>>,
    /// Alignment multiplier in the base frame, `mu p_N / abs(p_N)`.
    lambda_g_base: V2<D>,
    min_abs_sin: f64,
}

/// The reduced unknowns and the dependent primal variables at one point, with the unit
/// vectors the stationarity equations reuse.
struct Primal<D> {
    alpha: Vec<D>,
    gamma: Vec<D>,
    /// `ell_0..=ell_N`.
    ell: Vec<D>,
    /// `d1_1..=d1_N` (the last from the chord).
    d1: Vec<D>,
    mu: D,
    left: LeftRow<D>,
    right: RightRow<D>,
    vartheta: Vec<D>,
    rect: Rectified<D>,
}

/// The left row from `alpha` and `d1` (base frame), closed by the chord.
struct LeftRow<D> {
    /// `p_0..=p_N`.
    p: Vec<V2<D>>,
    /// `u(hp_n)`.
    up: Vec<V2<D>>,
    /// `u(hp_n + gamma_n)`.
    uw: Vec<V2<D>>,
}

/// The right row from the framing constraints, and what it implies.
struct RightRow<D> {
    /// `q_0..=q_N`.
    q: Vec<V2<D>>,
    d2: Vec<D>,
    /// `u(hq_n)`.
    eq: Vec<V2<D>>,
    beta: Vec<D>,
}

/// `delta`, `varsigma` from the rectification constraints, and their unit vectors.
struct Rectified<D> {
    delta: Vec<D>,
    varsigma: Vec<D>,
    /// `u(alpha_n)`.
    ua: Vec<V2<D>>,
    /// `u(alpha_n + gamma_n)`.
    uag: Vec<V2<D>>,
    /// `u(varsigma_n + gamma_{n-1})`.
    ut: Vec<V2<D>>,
}

/// The multipliers recovered in closed form, and the partial sums the residuals use.
struct Duals<D> {
    lambda_h: Vec<D>,
    lambda_phi: Vec<V2<D>>,
    /// Alignment multiplier in the base frame, `mu p_N / abs(p_N)`.
    lambda_g_base: V2<D>,
    /// `eta_i = sum_{k >= i} lambda_f,k`.
    eta: Vec<V2<D>>,
    lambda_f: Vec<V2<D>>,
    /// `xi_i = sum_{k >= i} lambda_f,k . J q_k`.
    xi: Vec<D>,
    min_abs_sin: f64,
}

/// Form the dependent variables and the reduced residuals at `g` (layout: see [`slot`]).
fn eval<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    g: &[D],
    elimination: Elimination,
    min_det: f64,
) -> Result<Eval<D>, Breakdown> {
    let pr = primal(data, g)?;
    let du = duals(data, &pr, elimination, min_det)?;
    let residual = residuals(data, &pr, &du, elimination);
    Ok(Eval {
        residual,
        alpha: pr.alpha,
        beta: pr.right.beta,
        gamma: pr.gamma,
        vartheta: pr.vartheta,
        varsigma: pr.rect.varsigma,
        d1: pr.d1,
        d2: pr.right.d2,
        delta: pr.rect.delta,
        ell: pr.ell,
        p: pr.left.p,
        q: pr.right.q,
        lambda_h: du.lambda_h,
        lambda_f: du.lambda_f,
        lambda_phi: du.lambda_phi,
        lambda_g_base: du.lambda_g_base,
        min_abs_sin: du.min_abs_sin,
    })
}

/// Unpack `g` and form every dependent primal variable: the left row, the right row, the
/// basic constraints' `vartheta` and the rectification's `delta`, `varsigma`.
fn primal<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    g: &[D],
) -> Result<Primal<D>, Breakdown> {
    let n = data.n;
    let alpha: Vec<D> = (0..n).map(|i| g[slot(i)]).collect();
    let gamma: Vec<D> = (0..n).map(|i| g[slot(i) + 1]).collect();
    let ell: Vec<D> = std::iter::once(g[0])
        .chain((0..n).map(|i| g[slot(i) + 2]))
        .collect();
    let mut d1: Vec<D> = (0..n - 1).map(|i| g[slot(i) + 3]).collect();
    let mu = g[4 * n];
    let left = left_row(data, &alpha, &gamma, &mut d1)?;
    let right = right_row(data, &left, &ell)?;
    let vartheta = basic(data, &alpha, &right.beta, &gamma);
    let rect = rectification(data, &alpha, &gamma, &ell, &d1)?;
    Ok(Primal {
        alpha,
        gamma,
        ell,
        d1,
        mu,
        left,
        right,
        vartheta,
        rect,
    })
}

/// Left row `p_0..p_N` (base frame) and headings `hp_n`; `d1_N` (pushed onto `d1`) from the
/// chord.
fn left_row<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    alpha: &[D],
    gamma: &[D],
    d1: &mut Vec<D>,
) -> Result<LeftRow<D>, Breakdown> {
    let n = data.n;
    let zero = D::from(0.0);
    let mut p: Vec<V2<D>> = Vec::with_capacity(n + 1);
    p.push([zero, zero]);
    let mut hp = zero;
    let mut up: Vec<V2<D>> = Vec::with_capacity(n);
    let mut uw: Vec<V2<D>> = Vec::with_capacity(n);
    for i in 0..n {
        hp += alpha[i];
        let u = unit(hp);
        if i + 1 == n {
            let b = dot(p[i], u);
            let disc = b * b - dot(p[i], p[i]) + data.chord * data.chord;
            if disc.re() <= 0.0 {
                return Err(Breakdown::Alignment);
            }
            let last = disc.sqrt() - b;
            if last.re() <= 0.0 {
                return Err(Breakdown::Alignment);
            }
            d1.push(last);
        }
        p.push(add(p[i], scale(d1[i], u)));
        up.push(u);
        uw.push(unit(hp + gamma[i]));
    }
    Ok(LeftRow { p, up, uw })
}

/// Right row from framing: `q_n = p_n - ell_n u(hp_n + gamma_n)`, `q_0 = (ell_0, 0)`; then
/// `d2_n`, the headings `hq_n` and `beta_n` (wrapped next to their observations).
fn right_row<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    left: &LeftRow<D>,
    ell: &[D],
) -> Result<RightRow<D>, Breakdown> {
    let n = data.n;
    let zero = D::from(0.0);
    let mut q: Vec<V2<D>> = Vec::with_capacity(n + 1);
    q.push([ell[0], zero]);
    for i in 0..n {
        q.push(sub(left.p[i + 1], scale(ell[i + 1], left.uw[i])));
    }
    let mut d2 = Vec::with_capacity(n);
    let mut eq: Vec<V2<D>> = Vec::with_capacity(n);
    let mut beta = Vec::with_capacity(n);
    let mut hq_prev = zero;
    for i in 0..n {
        let e = sub(q[i + 1], q[i]);
        let len = dot(e, e).sqrt();
        if len.re() <= 1e-12 {
            return Err(Breakdown::ZeroLength {
                what: "d2",
                cell: i + 1,
            });
        }
        let hq = e[1].atan2(e[0]);
        let z = data.beta[i].0;
        beta.push(wrap(hq - hq_prev - z) + z);
        hq_prev = hq;
        d2.push(len);
        eq.push(scale(len.recip(), e));
    }
    Ok(RightRow { q, d2, eq, beta })
}

/// The basic constraints give `vartheta` (with `gamma_0 = pi`, `vartheta_0 = 0`).
fn basic<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    alpha: &[D],
    beta: &[D],
    gamma: &[D],
) -> Vec<D> {
    let mut vartheta = Vec::with_capacity(data.n);
    for i in 0..data.n {
        let (g_prev, t_prev) = if i == 0 {
            (D::from(PI), D::from(0.0))
        } else {
            (gamma[i - 1], vartheta[i - 1])
        };
        let z = data.vartheta[i].0;
        vartheta.push(wrap(beta[i] - alpha[i] - gamma[i] + g_prev + t_prev - z) + z);
    }
    vartheta
}

/// Rectification gives `delta`, `varsigma`: `delta_n u(varsigma_n + gamma_{n-1}) = r_n`.
fn rectification<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    alpha: &[D],
    gamma: &[D],
    ell: &[D],
    d1: &[D],
) -> Result<Rectified<D>, Breakdown> {
    let n = data.n;
    let mut rect = Rectified {
        delta: Vec::with_capacity(n),
        varsigma: Vec::with_capacity(n),
        ua: Vec::with_capacity(n),
        uag: Vec::with_capacity(n),
        ut: Vec::with_capacity(n),
    };
    for i in 0..n {
        let a = unit(alpha[i]);
        let ag = unit(alpha[i] + gamma[i]);
        let r = sub(scale(ell[i + 1], ag), scale(d1[i], a));
        let len = dot(r, r).sqrt();
        if len.re() <= 1e-12 {
            return Err(Breakdown::ZeroLength {
                what: "delta",
                cell: i + 1,
            });
        }
        let g_prev = if i == 0 { D::from(PI) } else { gamma[i - 1] };
        let z = data.varsigma[i].0;
        rect.varsigma.push(wrap(r[1].atan2(r[0]) - g_prev - z) + z);
        rect.delta.push(len);
        rect.ua.push(a);
        rect.uag.push(ag);
        rect.ut.push(scale(len.recip(), r));
    }
    Ok(rect)
}

/// `2 dx / V` of a measured quantity.
fn grad<D: DualNum<Primitive = f64> + Copy>(x: D, (z, v): (f64, f64)) -> D {
    (x - z) * (2.0 / v)
}

/// The multipliers in closed form: `lambda_h` (27), `lambda_phi` (30), `lambda_g` (gauge)
/// and `lambda_f` (31) by the chosen elimination.
fn duals<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    pr: &Primal<D>,
    elimination: Elimination,
    min_det: f64,
) -> Result<Duals<D>, Breakdown> {
    let n = data.n;
    let zero = D::from(0.0);
    let (LeftRow { p, up, .. }, RightRow { q, d2, eq, beta }) = (&pr.left, &pr.right);
    let Rectified {
        delta,
        varsigma,
        ua,
        ut,
        ..
    } = &pr.rect;
    let g_beta: Vec<D> = (0..n).map(|i| grad(beta[i], data.beta[i])).collect();
    let g_d1: Vec<D> = (0..n).map(|i| grad(pr.d1[i], data.d1[i])).collect();
    let g_d2: Vec<D> = (0..n).map(|i| grad(d2[i], data.d2[i])).collect();

    // lambda_h from the stationarity in vartheta (27).
    let mut lambda_h = vec![zero; n];
    let mut next = zero;
    for i in (0..n).rev() {
        next -= grad(pr.vartheta[i], data.vartheta[i]);
        lambda_h[i] = next;
    }

    // lambda_phi from the stationarity in varsigma and delta (30).
    let lambda_phi: Vec<V2<D>> = (0..n)
        .map(|i| {
            let a = grad(delta[i], data.delta[i]);
            let b = grad(varsigma[i], data.varsigma[i]) / delta[i];
            scale(-D::from(1.0), add(scale(a, ut[i]), scale(b, perp(ut[i]))))
        })
        .collect();

    // lambda_g from the stationarity in theta0: parallel to p_N.
    let lambda_g_base = scale(pr.mu * (1.0 / data.chord), p[n]);

    // eta_i = sum_{k >= i} lambda_f,k (31).
    let mut min_abs_sin = f64::INFINITY;
    let mut eta: Vec<V2<D>> = vec![[zero, zero]; n + 1];
    for i in 0..n {
        let det = up[i][0] * eq[i][1] - up[i][1] * eq[i][0];
        min_abs_sin = min_abs_sin.min(det.re().abs());
    }
    match elimination {
        Elimination::Orthogonal => {
            // Tangential part from d2, normal part from consecutive beta equations.
            let b = |i: usize| g_beta[i] - lambda_h[i];
            for i in 0..n {
                let b_next = if i + 1 < n { b(i + 1) } else { zero };
                let zeta = (b(i) - b_next) / d2[i];
                eta[i] = add(scale(g_d2[i], eq[i]), scale(zeta, perp(eq[i])));
            }
        }
        Elimination::Paper => {
            for i in 0..n {
                let det = up[i][0] * eq[i][1] - up[i][1] * eq[i][0];
                if det.re().abs() < min_det || !det.re().is_finite() {
                    return Err(Breakdown::PaperSingular {
                        cell: i + 1,
                        det: det.re(),
                    });
                }
                let v1 = -g_d1[i] - dot(lambda_g_base, up[i]) - dot(lambda_phi[i], ua[i]);
                let v2 = g_d2[i];
                eta[i] = [
                    (eq[i][1] * v1 - up[i][1] * v2) / det,
                    (up[i][0] * v2 - eq[i][0] * v1) / det,
                ];
            }
        }
    }
    let lambda_f: Vec<V2<D>> = (0..n).map(|i| sub(eta[i], eta[i + 1])).collect();

    // xi_i = sum_{k >= i} lambda_f,k . J q_k.
    let mut xi = vec![zero; n + 1];
    for i in (0..n).rev() {
        xi[i] = xi[i + 1] + dot(lambda_f[i], perp(q[i + 1]));
    }
    Ok(Duals {
        lambda_h,
        lambda_phi,
        lambda_g_base,
        eta,
        lambda_f,
        xi,
        min_abs_sin,
    })
}

/// The 4N+1 scaled residuals: the stationarity in `alpha` (10), in `d1` (20) or `beta` (11),
/// in `gamma` (12)-(13) and in `ell` (18)-(19).
fn residuals<D: DualNum<Primitive = f64> + Copy>(
    data: &Data,
    pr: &Primal<D>,
    du: &Duals<D>,
    elimination: Elimination,
) -> Vec<D> {
    let n = data.n;
    let zero = D::from(0.0);
    let (alpha, gamma, ell, d1) = (&pr.alpha, &pr.gamma, &pr.ell, &pr.d1);
    let (LeftRow { p, up, uw }, RightRow { d2, eq, beta, .. }) = (&pr.left, &pr.right);
    let Rectified {
        delta, ua, uag, ut, ..
    } = &pr.rect;
    let Duals {
        lambda_h,
        lambda_phi,
        lambda_g_base,
        eta,
        lambda_f,
        xi,
        ..
    } = du;
    let lambda_g_base = *lambda_g_base;
    let half = |v: f64| v * 0.5;
    let mut residual = Vec::with_capacity(data.dim());
    // Stationarity in alpha_i (10).
    for i in 0..n {
        let (z, v) = data.alpha[i];
        let chain = xi[i] - dot(eta[i], perp(p[i]));
        let align = dot(lambda_g_base, perp(sub(p[n], p[i])));
        let rect = dot(
            lambda_phi[i],
            perp(sub(scale(d1[i], ua[i]), scale(ell[i + 1], uag[i]))),
        );
        residual.push(alpha[i] - z + (lambda_h[i] + chain + align + rect) * half(v));
    }
    // Stationarity in d1_i (20) or in beta_i (11).
    match elimination {
        Elimination::Orthogonal => {
            for i in 0..n {
                let (z, v) = data.d1[i];
                let s = dot(add(eta[i], lambda_g_base), up[i]) + dot(lambda_phi[i], ua[i]);
                residual.push(d1[i] - z + s * half(v));
            }
        }
        Elimination::Paper => {
            let mut tail = zero; // sum_{k >= i} d2_k eta_k . J u(hq_k)
            let mut rows = vec![zero; n];
            for i in (0..n).rev() {
                tail += d2[i] * dot(eta[i], perp(eq[i]));
                let (z, v) = data.beta[i];
                rows[i] = beta[i] - z + (-lambda_h[i] - tail) * half(v);
            }
            residual.extend(rows);
        }
    }
    // Stationarity in gamma_i (12)-(13).
    for i in 0..n {
        let (z, v) = data.gamma[i];
        let mut s = lambda_h[i]
            - dot(lambda_f[i], perp(uw[i])) * ell[i + 1]
            - dot(lambda_phi[i], perp(uag[i])) * ell[i + 1];
        if i + 1 < n {
            s = s - lambda_h[i + 1] + dot(lambda_phi[i + 1], perp(ut[i + 1])) * delta[i + 1];
        }
        residual.push(gamma[i] - z + s * half(v));
    }
    // Stationarity in ell_0 (18) and ell_i (19).
    {
        let (z, v) = data.ell[0];
        residual.push(ell[0] - z - eta[0][0] * half(v));
    }
    for i in 0..n {
        let (z, v) = data.ell[i + 1];
        let s = dot(lambda_f[i], uw[i]) + dot(lambda_phi[i], uag[i]);
        residual.push(ell[i + 1] - z - s * half(v));
    }
    residual
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(
        0.0,
        |m, x| if x.is_nan() { f64::NAN } else { m.max(x.abs()) },
    )
}

/// Dense Jacobian of the reduced residuals at `g`, column-major into `jac`, by chunks of
/// [`CHUNK`] dual-number directions.
fn jacobian(
    data: &Data,
    g: &[f64],
    elimination: Elimination,
    min_det: f64,
    jac: &mut [f64],
) -> Result<(), Breakdown> {
    let dim = g.len();
    let mut start = 0;
    while start < dim {
        let width = CHUNK.min(dim - start);
        let x: Vec<DualSVec64<CHUNK>> = g
            .iter()
            .enumerate()
            .map(|(j, &v)| {
                let d = DualSVec64::<CHUNK>::from_re(v);
                if j >= start && j < start + width {
                    d.derivative(j - start)
                } else {
                    d
                }
            })
            .collect();
        let e = eval(data, &x, elimination, min_det)?;
        for (row, r) in e.residual.iter().enumerate() {
            if let Some(m) = r.eps.0.as_ref() {
                for k in 0..width {
                    jac[(start + k) * dim + row] = m[k];
                }
            } else {
                for k in 0..width {
                    jac[(start + k) * dim + row] = 0.0;
                }
            }
        }
        start += width;
    }
    Ok(())
}

/// Solve the horizontal adjustment of one corridor by the reduced 4N+1 system.
///
/// `obs` holds the corridor's measurements; `p0` and `pn` are the known first and last trees
/// of its left row (world frame). The base heading is a free unknown (see the module docs).
/// Errors are for bad input; numerical trouble is reported in [`Solution::status`]
/// (with the last iterate).
pub fn solve_reduced(
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    settings: &Settings,
) -> Result<Solution, Error> {
    settings.validate()?;
    let chord = (pn[0] - p0[0]).hypot(pn[1] - p0[1]);
    if !(chord.is_finite() && chord > 0.0) {
        return Err(Error::BadEnds { p0, pn });
    }
    let data = Data::new(obs, chord)?;
    let dim = data.dim();
    let (elim, min_det) = (settings.elimination, settings.min_det);

    let mut x = data.start();
    let mut status = Status::MaxIterations;
    let mut iterations = 0;
    let mut current = match eval::<f64>(&data, &x, elim, min_det) {
        Ok(e) => e,
        Err(b) => {
            // Even the measured values cannot form the dependent variables.
            return Ok(singular_start(obs, p0, pn, &data, b));
        }
    };
    let mut norm = inf_norm(&current.residual);
    let mut jac = vec![0.0; dim * dim];
    let mut lu: Option<DenseLu> = None;
    let mut fresh = false; // whether `lu` factors the Jacobian at the current iterate
    let mut jacobians = 0;
    loop {
        if norm <= settings.tol {
            status = Status::Converged;
            break;
        }
        if iterations >= settings.max_iter {
            break;
        }
        if lu.is_none() {
            if let Err(b) = jacobian(&data, &x, elim, min_det, &mut jac) {
                status = Status::Singular {
                    reason: b.describe(),
                };
                break;
            }
            jacobians += 1;
            lu = DenseLu::factor(&jac, dim);
            fresh = true;
        }
        let Some(step) = lu.as_ref().and_then(|f| f.solve(&neg(&current.residual))) else {
            status = Status::Singular {
                reason: "the reduced Jacobian is numerically singular".into(),
            };
            break;
        };
        // A reused (older) Jacobian must contract the residual by half at the full step;
        // otherwise refresh it. A fresh one gets a backtracking line search.
        let trial: Vec<f64> = x.iter().zip(&step).map(|(a, s)| a + s).collect();
        let full = eval::<f64>(&data, &trial, elim, min_det)
            .ok()
            .map(|e| (inf_norm(&e.residual), e))
            .filter(|(nn, _)| nn.is_finite());
        if !fresh {
            match full {
                Some((nn, e)) if nn <= 0.5 * norm => {
                    iterations += 1;
                    x = trial;
                    current = e;
                    norm = nn;
                }
                _ => lu = None,
            }
            continue;
        }
        iterations += 1;
        let mut accepted = full
            .filter(|(nn, _)| *nn < norm * (1.0 - 1e-4))
            .map(|(nn, e)| (trial, e, nn));
        let mut t = 0.5;
        for _ in 0..30 {
            if accepted.is_some() {
                break;
            }
            let trial: Vec<f64> = x.iter().zip(&step).map(|(a, s)| a + t * s).collect();
            if let Ok(e) = eval::<f64>(&data, &trial, elim, min_det) {
                let nn = inf_norm(&e.residual);
                if nn.is_finite() && nn < norm * (1.0 - 1e-4 * t) {
                    accepted = Some((trial, e, nn));
                }
            }
            t *= 0.5;
        }
        match accepted {
            Some((trial, e, nn)) => {
                x = trial;
                current = e;
                norm = nn;
                fresh = false;
                if !settings.reuse_jacobian {
                    lu = None;
                }
            }
            None => {
                status = Status::Stalled { residual: norm };
                break;
            }
        }
    }
    let mut sol = assemble(obs, p0, pn, &data, current, status, iterations, norm);
    sol.jacobians = jacobians;
    if sol.status == Status::Converged
        && let Some((what, violation, allowance)) = broken_claim(&sol, p0, pn, settings.tol)
    {
        sol.status = Status::Inexact {
            what,
            violation,
            allowance,
        };
    }
    sol.unknowns = x;
    Ok(sol)
}

/// The first constraint of the full horizontal problem that `sol` breaks, evaluated afresh:
/// every adjusted quantity against the same quantity recomputed from the returned trees
/// (basic, framing, rectification and alignment hold exactly when they agree), and the known
/// ends `p_0`, `p_N`. Each holds to `max(tol, 1e-10)` in its own units, or to the round-off
/// allowance `min(1e-13 m / s, 1e-6)`, with `m` the largest coordinate and `s` the shortest
/// side for angles (`s = 1` for lengths). Returns `(what, violation, allowance)`.
fn broken_claim(sol: &Solution, p0: Point, pn: Point, tol: f64) -> Option<(String, f64, f64)> {
    let floor = tol.max(1e-10);
    let mag = sol
        .p
        .iter()
        .chain(&sol.q)
        .flat_map(|v| [v[0].abs(), v[1].abs()])
        .fold(1.0_f64, f64::max);
    let exact = match super::geometry::corridor_obs_exact(&sol.p, &sol.q, 1.0, 1.0) {
        Ok(e) => e,
        Err(e) => return Some((format!("the returned trees ({e})"), f64::INFINITY, floor)),
    };
    let names = [
        "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell",
    ];
    let is_angle = |k: usize| k > 0 && (k - 1) % 9 < 5;
    let want = corridor_obs_flat(&exact);
    let shortest = want
        .iter()
        .enumerate()
        .filter(|(k, _)| !is_angle(*k))
        .map(|(_, o)| o.mean)
        .fold(f64::INFINITY, f64::min)
        .max(f64::MIN_POSITIVE);
    let allow_len = floor.max((1e-13 * mag).min(1e-6));
    let allow_ang = floor.max((1e-13 * mag / shortest).min(1e-6));
    let got = corridor_obs_flat(&sol.adjusted);
    for (k, (a, b)) in got.iter().zip(&want).enumerate() {
        let (miss, allow) = if is_angle(k) {
            (wrap_angle(a.mean - b.mean).abs(), allow_ang)
        } else {
            ((a.mean - b.mean).abs(), allow_len)
        };
        if miss.is_nan() || miss > allow {
            let what = if k == 0 {
                "ell_0".to_string()
            } else {
                format!("cell {} {}", (k - 1) / 9 + 1, names[(k - 1) % 9])
            };
            return Some((what, miss, allow));
        }
    }
    let ends = [("p_0", sol.p.first(), p0), ("p_N", sol.p.last(), pn)];
    for (name, got, want) in ends {
        let miss = got.map_or(f64::INFINITY, |g| (g[0] - want[0]).hypot(g[1] - want[1]));
        if miss.is_nan() || miss > allow_len {
            return Some((format!("framing {name}"), miss, allow_len));
        }
    }
    None
}

/// The reduced 4N+1 Newton system of one horizontal corridor at a point.
#[derive(Debug, Clone, PartialEq)]
pub struct System {
    /// Dimension 4N+1.
    pub dim: usize,
    /// The Jacobian of the 4N+1 scaled stationarity residuals, column-major `dim x dim`
    /// (dense and unsymmetric).
    pub jacobian: Vec<f64>,
    /// The Newton step's right-hand side, minus the residuals.
    pub rhs: Vec<f64>,
    /// The residuals' infinity norm (rad or m).
    pub residual: f64,
}

/// Names of the 4N+1 unknowns `Gamma` in their order: `ell[0]`, then per cell `n` `alpha[n]`,
/// `gamma[n]`, `ell[n]` and (except the last cell) `d1[n]`, then `mu` (the alignment's scaled
/// multiplier).
pub fn reduced_unknown_names(cells: usize) -> Vec<String> {
    let mut out = Vec::with_capacity(4 * cells + 1);
    out.push("ell[0]".to_string());
    for n in 1..=cells {
        out.extend([
            format!("alpha[{n}]"),
            format!("gamma[{n}]"),
            format!("ell[{n}]"),
        ]);
        if n < cells {
            out.push(format!("d1[{n}]"));
        }
    }
    out.push("mu".to_string());
    out
}

/// The reduced Newton system `jacobian * step = rhs` at `at` (4N+1 values in the order of
/// [`reduced_unknown_names`], e.g. [`Solution::unknowns`]), or at the solver's start
/// (the measured values, `mu = 0`) when `at` is `None`.
pub fn reduced_system(
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    settings: &Settings,
    at: Option<&[f64]>,
) -> Result<System, Error> {
    settings.validate()?;
    let chord = (pn[0] - p0[0]).hypot(pn[1] - p0[1]);
    if !(chord.is_finite() && chord > 0.0) {
        return Err(Error::BadEnds { p0, pn });
    }
    let data = Data::new(obs, chord)?;
    let dim = data.dim();
    let x = match at {
        None => data.start(),
        Some(g) if g.len() == dim && g.iter().all(|v| v.is_finite()) => g.to_vec(),
        Some(g) => {
            return Err(Error::BadPoint(format!(
                "{} values (all finite) are needed for {} cells, got {}",
                dim,
                data.n,
                g.len()
            )));
        }
    };
    let (elim, min_det) = (settings.elimination, settings.min_det);
    let e = eval::<f64>(&data, &x, elim, min_det).map_err(|b| Error::BadPoint(b.describe()))?;
    let mut jac = vec![0.0; dim * dim];
    jacobian(&data, &x, elim, min_det, &mut jac).map_err(|b| Error::BadPoint(b.describe()))?;
    Ok(System {
        dim,
        jacobian: jac,
        residual: inf_norm(&e.residual),
        rhs: neg(&e.residual),
    })
}

/// `-v`: the right-hand side of the Newton step `jac * step = -residual`.
fn neg(v: &[f64]) -> Vec<f64> {
    v.iter().map(|a| -a).collect()
}

fn singular_start(obs: &CorridorObs, p0: Point, pn: Point, data: &Data, b: Breakdown) -> Solution {
    let _ = (pn, data);
    let n = obs.cells.len();
    Solution {
        status: Status::Singular {
            reason: format!("at the measured values: {}", b.describe()),
        },
        adjusted: obs.clone(),
        p: vec![p0; n + 1],
        q: vec![p0; n + 1],
        heading_rad: f64::NAN,
        multipliers: Multipliers {
            h: vec![0.0; n],
            f: vec![[0.0; 2]; n],
            phi: vec![[0.0; 2]; n],
            g: [0.0; 2],
        },
        iterations: 0,
        jacobians: 0,
        residual: f64::NAN,
        min_abs_sin: f64::NAN,
        unknowns: data.start(),
    }
}

#[allow(clippy::too_many_arguments)]
fn assemble(
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    data: &Data,
    e: Eval<f64>,
    status: Status,
    iterations: usize,
    residual: f64,
) -> Solution {
    let n = data.n;
    let pn_base = e.p[n];
    let heading = wrap_angle((pn[1] - p0[1]).atan2(pn[0] - p0[0]) - pn_base[1].atan2(pn_base[0]));
    let (s, c) = heading.sin_cos();
    let world = |v: [f64; 2]| [p0[0] + c * v[0] - s * v[1], p0[1] + s * v[0] + c * v[1]];
    let rot = |v: [f64; 2]| [c * v[0] - s * v[1], s * v[0] + c * v[1]];
    let with = |o: Obs, mean: f64| Obs { mean, ..o };
    let cells = obs
        .cells
        .iter()
        .enumerate()
        .map(|(i, c)| CellObs {
            alpha: with(c.alpha, e.alpha[i]),
            beta: with(c.beta, e.beta[i]),
            gamma: with(c.gamma, e.gamma[i]),
            vartheta: with(c.vartheta, e.vartheta[i]),
            varsigma: with(c.varsigma, e.varsigma[i]),
            d1: with(c.d1, e.d1[i]),
            d2: with(c.d2, e.d2[i]),
            delta: with(c.delta, e.delta[i]),
            ell: with(c.ell, e.ell[i + 1]),
        })
        .collect();
    Solution {
        status,
        adjusted: CorridorObs {
            ell0: with(obs.ell0, e.ell[0]),
            cells,
        },
        p: e.p.iter().map(|&v| world(v)).collect(),
        q: e.q.iter().map(|&v| world(v)).collect(),
        heading_rad: heading,
        multipliers: Multipliers {
            h: e.lambda_h,
            f: e.lambda_f,
            phi: e.lambda_phi,
            g: rot(e.lambda_g_base),
        },
        iterations,
        jacobians: 0,
        residual,
        min_abs_sin: e.min_abs_sin,
        unknowns: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::grove::synth::noisy_corridor;

    #[test]
    fn the_claim_check_passes_a_converged_corridor_and_catches_a_broken_one() {
        let (obs, p0, pn) = noisy_corridor(12, 7).unwrap();
        let settings = Settings::default();
        let sol = solve_reduced(&obs, p0, pn, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged, "{sol:?}");
        assert_eq!(broken_claim(&sol, p0, pn, settings.tol), None);

        // A diagonal off by a micrometre breaks the rectification of cell 3.
        let mut bad = sol.clone();
        bad.adjusted.cells[2].delta.mean += 1e-6;
        let (what, miss, allow) = broken_claim(&bad, p0, pn, settings.tol).unwrap();
        assert_eq!(what, "cell 3 delta");
        assert!((miss - 1e-6).abs() < 1e-9 && allow < 1e-6, "{miss} {allow}");

        // An angle off by 2 pi is the same angle; off by 1e-7 rad it is not.
        let mut turned = sol.clone();
        turned.adjusted.cells[0].gamma.mean += 2.0 * PI;
        assert_eq!(broken_claim(&turned, p0, pn, settings.tol), None);
        turned.adjusted.cells[0].gamma.mean += 1e-7;
        assert_eq!(
            broken_claim(&turned, p0, pn, settings.tol).map(|b| b.0),
            Some("cell 1 gamma".to_string())
        );

        // The known last tree moved: the framing end breaks.
        let far = [pn[0] + 1e-3, pn[1]];
        assert_eq!(
            broken_claim(&sol, p0, far, settings.tol).map(|b| b.0),
            Some("framing p_N".to_string())
        );
    }
}
