//! The correlations of a corridor's quantities, which its pass computes from shared trees
//! (module docs, "Correlations").
//!
//! Every quantity of a pass is a function of the pass's tree centres, so its error is, to
//! first order, `J_a . e` with `J_a` its gradient with respect to the centres of the trees it
//! reads and `e` their errors. Both parts of a quantity's variance come from those errors:
//!
//! - the **persistent** part `s_p^2` per coordinate, the same in every scan of the pass and
//!   independent between trees: `Cov_p(a, b) = s_p^2 G_ab` with `G_ab = sum_t J_a(t) . J_b(t)`
//!   over the trees both read (`G_aa = g_a`, the geometry factor);
//! - the **scan-to-scan** part: centre errors independent between trees but correlated from
//!   one scan to the next (AR(1), lag-1 correlation `r`), averaged by each quantity over the
//!   window of scans `A = [first, last]` that see all its trees. The mean over `A` and the
//!   mean over `B` have the covariance `sigma^2 S(A, B) / (|A| |B|)` per coordinate, with
//!   `S(A, B) = sum_{k in A, l in B} r^|k - l|`, so `Cov_s(a, b) = sqrt(s_a s_b)
//!   (G_ab / sqrt(g_a g_b)) S(A, B) / sqrt(S(A, A) S(B, B))`, `s_a` the scan-to-scan
//!   variance `S^2 / n_eff` and `r = sqrt(r_a r_b)` from the two quantities' samples. Highly
//!   autocorrelated samples (r near 1) make even partly overlapping windows share most of
//!   their error.
//!
//! `rho_ab = (Cov_s + Cov_p) / sqrt(V_a V_b)` with `V` the reported (floored) variances; the
//! floor adds independent error, which only lowers the correlation. The gradients are taken
//! at the pass's mean tree positions.

use super::accumulation::Acc;
use crate::grove::global::{Quantity, gradient};
use crate::grove::{Correlation, Point, TreeId};

/// Correlations smaller than this are left out (they change the expected `[pvv]` by less
/// than a part in 10^4 each).
const RHO_MIN: f64 = 1e-4;

/// One reported quantity of a corridor and what its correlation needs.
pub(super) struct Part {
    /// Cell index (0 for `ell_0`).
    pub(super) cell: usize,
    /// Which quantity.
    pub(super) quantity: Quantity,
    /// Its samples (`None` for a turn derived from interior angles: left uncorrelated).
    pub(super) acc: Option<Acc>,
    /// Its reported variance.
    pub(super) var: f64,
}

struct Prepared {
    cell: usize,
    quantity: Quantity,
    grad: Vec<(TreeId, Point)>,
    norm2: f64,
    scatter: f64,
    span: (u32, u32),
    lag1: f64,
    /// What the floor added to the variance (a centre error like the persistent one).
    floor: f64,
    var: f64,
}

/// `S(A, B) = sum_{k in A, l in B} r^|k - l|` for the scan windows `A`, `B` (inclusive).
fn ar_sum(a: (u32, u32), b: (u32, u32), r: f64) -> f64 {
    let r = r.clamp(0.0, 0.99);
    // sum_{d = 0}^{m - 1} r^d
    let geo = |m: u32| {
        if r == 0.0 {
            f64::from(u32::from(m > 0))
        } else {
            (1.0 - r.powf(f64::from(m))) / (1.0 - r)
        }
    };
    let len_b = b.1 - b.0 + 1;
    (a.0..=a.1)
        .map(|k| {
            if k < b.0 {
                r.powf(f64::from(b.0 - k)) * geo(len_b)
            } else if k > b.1 {
                r.powf(f64::from(k - b.1)) * geo(len_b)
            } else {
                geo(k - b.0 + 1) + r * geo(b.1 - k)
            }
        })
        .sum()
}

/// The correlation of the means over the scan windows `a` and `b` of an AR(1) series with
/// lag-1 correlation `r`: `S(A, B) / sqrt(S(A, A) S(B, B))`.
fn overlap(a: (u32, u32), b: (u32, u32), r: f64) -> f64 {
    if a.1 < a.0 || b.1 < b.0 {
        return 0.0;
    }
    ar_sum(a, b, r) / (ar_sum(a, a, r) * ar_sum(b, b, r)).sqrt()
}

/// The correlations of corridor `corridor`'s quantities `parts`, given the pass's mean tree
/// positions `sites` (`2 T` entries: the corridor's left row p, then its right row q, `None`
/// where a site was never placed) and the persistent centre variance `persistent_var`.
pub(super) fn corridor_correlations(
    corridor: usize,
    parts: &[Part],
    sites: &[Option<Point>],
    trees_per_row: usize,
    persistent_var: f64,
) -> Vec<Correlation> {
    let pos: Vec<Point> = sites.iter().map(|s| s.unwrap_or([f64::NAN; 2])).collect();
    let prepared: Vec<Prepared> = parts
        .iter()
        .filter_map(|p| {
            let acc = p.acc?;
            let grad = gradient(p.quantity, 0, p.cell, trees_per_row, &pos)?;
            let norm2: f64 = grad.iter().map(|(_, g)| g[0] * g[0] + g[1] * g[1]).sum();
            (norm2.is_finite() && norm2 > 0.0 && p.var > 0.0).then_some(Prepared {
                cell: p.cell,
                quantity: p.quantity,
                grad,
                norm2,
                scatter: acc.scatter(),
                span: acc.span(),
                lag1: acc.lag1(),
                floor: (p.var - acc.scatter() - persistent_var * acc.geometry()).max(0.0),
                var: p.var,
            })
        })
        .collect();
    let mut out = Vec::new();
    for (i, a) in prepared.iter().enumerate() {
        for b in &prepared[i + 1..] {
            // Quantities of cells more than two apart read no common tree.
            if b.cell > a.cell + 2 || a.cell > b.cell + 2 {
                continue;
            }
            let mut gram = 0.0;
            let mut shared = false;
            for (ta, ga) in &a.grad {
                for (tb, gb) in &b.grad {
                    if ta == tb {
                        shared = true;
                        gram += ga[0] * gb[0] + ga[1] * gb[1];
                    }
                }
            }
            if !shared {
                continue;
            }
            let unit = gram / (a.norm2 * b.norm2).sqrt();
            let scan = (a.scatter * b.scatter).sqrt()
                * unit
                * overlap(a.span, b.span, (a.lag1 * b.lag1).sqrt());
            let floor = (a.floor * b.floor).sqrt() * unit;
            let rho =
                ((scan + persistent_var * gram + floor) / (a.var * b.var).sqrt()).clamp(-1.0, 1.0);
            if rho.is_finite() && rho.abs() >= RHO_MIN {
                out.push(Correlation {
                    corridor,
                    a: (a.cell, a.quantity),
                    b: (b.cell, b.quantity),
                    rho,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_windows_overlap_as_their_common_scans() {
        // Independent scans: the common scans over the geometric mean of the windows.
        assert!((overlap((0, 9), (0, 9), 0.0) - 1.0).abs() < 1e-12);
        assert!((overlap((0, 9), (5, 14), 0.0) - 0.5).abs() < 1e-12);
        assert_eq!(overlap((0, 4), (5, 9), 0.0), 0.0);
        assert!((overlap((0, 3), (0, 15), 0.0) - 4.0 / 8.0).abs() < 1e-12);
        // The double sum against a direct one.
        let r: f64 = 0.8;
        let direct: f64 = (2..=7u32)
            .flat_map(|k| (5..=11u32).map(move |l| r.powi((k as i32 - l as i32).abs())))
            .sum();
        assert!((ar_sum((2, 7), (5, 11), r) - direct).abs() < 1e-12);
        // Strongly correlated scans: disjoint windows still share much of their error.
        assert!(overlap((0, 4), (5, 9), 0.99) > 0.9);
        assert!(overlap((0, 9), (5, 14), 0.9) > overlap((0, 9), (5, 14), 0.0));
    }
}
