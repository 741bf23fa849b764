//! The expected `[pvv]` of the global adjustment when its measurements are correlated.
//!
//! The adjustment weights every measured quantity by its own variance `Q_a` alone (a diagonal
//! weight matrix `P = Q^-1`). When the true covariance `Sigma` of the measurements has the
//! same diagonal but off-diagonal terms `Sigma_ab = rho_ab sqrt(Q_a Q_b)` (quantities of one
//! corridor's pass computed from shared trees), the corrections are still `v = -Q_vv P e` for
//! the measurement errors `e`, and
//!
//! `E[pvv] = tr(P Q_vv P Sigma) = sum_a r_a + sum_{a != b} rho_ab Q_vv,ab / sqrt(Q_a Q_b)`
//!
//! with `r_a` the redundancy numbers (summing to the degrees of freedom) and, in the global
//! problem's observation equations (measurement `a` = `f_a(trees)`, gradient `J_a`),
//! `Q_vv,ab = -J_a Q_xx J_b^T` for `a != b`. So
//!
//! `E[pvv] = dof - 2 sum_{pairs} rho_ab J_a Q_xx J_b^T / sqrt(Q_a Q_b)`,
//!
//! one term per [`Correlation`] entry, `Q_xx` the tree positions' cofactor blocks of the trees
//! the two quantities read. The variance factor is then `[pvv] / E[pvv]`.
//!
//! `[pvv]` is a sum `sum_i lambda_i chi2_1` over the eigenvalues of `P Q_vv P Sigma`, which
//! correlated measurements spread beyond 0 and 1, so its variance is `2 sum lambda_i^2`, more
//! than a chi-square variable's of `E[pvv]` degrees of freedom. Satterthwaite's approximation
//! tests it as `E[pvv] / nu chi2_nu` with `nu = E[pvv]^2 / sum lambda_i^2`; with
//! `sum lambda_i^2 / sum lambda_i` approximated by the same ratio of the correlation matrix
//! `C` itself, `tr(C^2) / tr(C) = 1 + 2 sum_{pairs} rho_ab^2 / m` (`m` measurements), `nu =
//! E[pvv] m / (m + 2 sum rho^2)` (docs/statistics.md).

use super::Error;
use super::global::{GlobalProblem, Quantity, gradient};
use super::types::{Correlation, MeasurementSet, Obs, Point};
use crate::engine::{Solution, VarId};
use std::collections::HashMap;

/// Positions along the rows one covariance window spans.
const WINDOW: usize = 5;

/// One quantity's variance and gradient with respect to the trees it reads (row-major index).
struct Term {
    var: f64,
    grad: Vec<(usize, Point)>,
}

fn obs_of(ms: &MeasurementSet, corridor: usize, cell: usize, q: Quantity) -> Option<Obs> {
    let c = ms.corridors.get(corridor)?;
    if cell == 0 {
        return (q == Quantity::Ell).then_some(c.ell0);
    }
    let x = c.cells.get(cell - 1)?;
    Some(match q {
        Quantity::Alpha => x.alpha,
        Quantity::Beta => x.beta,
        Quantity::Gamma => x.gamma,
        Quantity::Vartheta => x.vartheta,
        Quantity::Varsigma => x.varsigma,
        Quantity::D1 => x.d1,
        Quantity::D2 => x.d2,
        Quantity::Delta => x.delta,
        Quantity::Ell => x.ell,
    })
}

fn term(
    ms: &MeasurementSet,
    pos: &[Point],
    corridor: usize,
    (cell, q): (usize, Quantity),
) -> Option<Term> {
    let o = obs_of(ms, corridor, cell, q)?;
    let t = ms.trees_per_row;
    let grad = gradient(q, corridor, cell, t, pos)?
        .into_iter()
        .map(|(id, g)| (id.row * t + id.pos, g))
        .collect();
    (o.var > 0.0).then_some(Term { var: o.var, grad })
}

/// `E[pvv]` and the Satterthwaite degrees of freedom `nu` of a converged global adjustment of
/// `ms` with `dof` degrees of freedom, at the adjusted tree positions `pos` (row-major),
/// under the correlations `ms.correlations` (module docs). `(dof, dof)` when there are none;
/// an error when the tree covariances cannot be computed.
pub(crate) fn expected_pvv(
    gp: &GlobalProblem,
    sol: &Solution,
    ms: &MeasurementSet,
    pos: &[Point],
    dof: usize,
) -> Result<(f64, f64), Error> {
    let mut pairs: Vec<(&Correlation, Term, Term)> = Vec::new();
    for c in &ms.correlations {
        if c.rho == 0.0 {
            continue;
        }
        if let (Some(a), Some(b)) = (
            term(ms, pos, c.corridor, c.a),
            term(ms, pos, c.corridor, c.b),
        ) {
            pairs.push((c, a, b));
        }
    }
    if pairs.is_empty() {
        return Ok((dof as f64, dof as f64));
    }
    // One covariance set per window of free trees: the corridor's two rows at the positions
    // `hi - WINDOW + 1 ..= hi`, `hi` the farthest position a pair reads (a pair of quantities
    // sharing a tree spans at most five positions); a pair reaching further gets the set of
    // its own trees.
    let t = ms.trees_per_row;
    let free = |i: usize| !gp.is_corner.get(i).copied().unwrap_or(true);
    let mut sets: Vec<Vec<usize>> = Vec::new();
    let mut index: HashMap<Vec<usize>, usize> = HashMap::new();
    let mut of_pair = Vec::with_capacity(pairs.len());
    for (c, a, b) in &pairs {
        let reads: Vec<usize> = a.grad.iter().chain(&b.grad).map(|g| g.0).collect();
        let hi = reads.iter().map(|&i| i % t).max().unwrap_or(0);
        let lo = (hi + 1).saturating_sub(WINDOW);
        let rows = c.corridor..=c.corridor + 1;
        let in_window = reads
            .iter()
            .all(|&i| rows.contains(&(i / t)) && (lo..=hi).contains(&(i % t)));
        let mut trees: Vec<usize> = if in_window {
            rows.flat_map(|r| (lo..=hi).map(move |k| r * t + k))
                .filter(|&i| free(i))
                .collect()
        } else {
            reads.into_iter().filter(|&i| free(i)).collect()
        };
        trees.sort_unstable();
        trees.dedup();
        let k = *index.entry(trees.clone()).or_insert_with(|| {
            sets.push(trees);
            sets.len() - 1
        });
        of_pair.push(k);
    }
    let var_sets: Vec<Vec<VarId>> = sets
        .iter()
        .map(|s| s.iter().flat_map(|&t| gp.tree_vars[t]).collect())
        .collect();
    let covs = sol.covariances(&var_sets)?;
    let mut correction = 0.0;
    let mut rho2 = 0.0;
    for ((c, a, b), k) in pairs.iter().zip(of_pair) {
        rho2 += c.rho * c.rho;
        let (set, cov) = (&sets[k], &covs[k]);
        let dim = 2 * set.len();
        let at = |t: usize| set.binary_search(&t).ok();
        let mut jqj = 0.0;
        for &(s, ga) in &a.grad {
            let Some(i) = at(s) else { continue };
            for &(t, gb) in &b.grad {
                let Some(l) = at(t) else { continue };
                for (u, gu) in ga.iter().enumerate() {
                    for (w, gw) in gb.iter().enumerate() {
                        jqj += gu * cov[(2 * i + u) * dim + 2 * l + w] * gw;
                    }
                }
            }
        }
        correction += 2.0 * c.rho * jqj / (a.var * b.var).sqrt();
    }
    let expected = dof as f64 - correction;
    let m = gp.measurements.len() as f64;
    Ok((expected, expected * m / (m + 2.0 * rho2)))
}
