//! Adjustment statistics: rank of the constraints, degrees of freedom, variance factor and its
//! chi-square test, redundancy numbers and Baarda's w-test.
//!
//! With `Q = V` (a-priori cofactors, sigma0 = 1) and `Q_xhat` the top-left (measured) block of
//! the inverse Gauss-Newton KKT matrix, the cofactors of the corrections are
//! `Q_vv = Q - Q_xhat`; the redundancy number of measured variable i is
//! `r_i = (Q_vv P)_ii = q_vv,ii / V_i` and its standardized residual `w_i = v_i / sqrt(q_vv,ii)`.
//! All `q_xhat,ii` come from one selected inversion of a factor of the KKT matrix itself (the
//! kept one, or [`ordered_full_kkt`] when the kept one replaced pivots); only when neither
//! applies is each one KKT solve with the kept factorisation.

use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::kkt::{Form, Kkt, Role, Structure};
use super::linalg::{Ordering, SymSystem};
use super::solution::Linearization;
use super::{Error, Settings, Statistics};

/// Rows of the Jacobian (non-fixed columns) that are linearly dependent on earlier rows, by
/// modified Gram-Schmidt with re-orthogonalisation on dense rows (for small problems).
pub(crate) fn dependent_rows(s: &Structure, jac: &[f64]) -> Vec<usize> {
    let nm = s.measured.len();
    let n = nm + s.free.len();
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let mut dependent = Vec::new();
    let mut row = vec![0.0; n];
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            row.fill(0.0);
            for (j, &v) in vars.iter().enumerate() {
                let c = match s.roles[v as usize] {
                    Role::Measured(im) => im as usize,
                    Role::Free(f) => nm + f as usize,
                    Role::Fixed => continue,
                };
                row[c] += jac[s.jac_ptr[bi] + i * k + j];
            }
            let norm0 = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            for _ in 0..2 {
                for q in &basis {
                    let d: f64 = q.iter().zip(&row).map(|(a, b)| a * b).sum();
                    for (r, a) in row.iter_mut().zip(q) {
                        *r -= d * a;
                    }
                }
            }
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm <= 1e-9 * norm0.max(f64::MIN_POSITIVE) || norm0 == 0.0 {
                dependent.push(s.row_ptr[bi] + i);
            } else {
                basis.push(row.iter().map(|v| v / norm).collect());
            }
        }
    }
    dependent
}

/// Dependent rows of a large Jacobian: the Gram matrix `J C J^T` (C equilibrates the columns:
/// each column's largest entry scaled to 1) factored by [`gram_dependent`].
pub(crate) fn gram_dependent_rows(s: &Structure, jac: &[f64]) -> Result<Vec<usize>, Error> {
    let m = s.num_rows();
    let nm = s.measured.len();
    let n = nm + s.free.len();
    let col = |v: u32| match s.roles[v as usize] {
        Role::Measured(im) => Some(im as usize),
        Role::Free(f) => Some(nm + f as usize),
        Role::Fixed => None,
    };
    // Transpose of J over non-fixed columns: per column, (row, jac index).
    let mut ptr = vec![0usize; n + 1];
    for bi in 0..s.num_blocks() {
        let r = s.row_ptr[bi + 1] - s.row_ptr[bi];
        for &v in &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]] {
            if let Some(c) = col(v) {
                ptr[c + 1] += r;
            }
        }
    }
    for c in 0..n {
        ptr[c + 1] += ptr[c];
    }
    let mut t = vec![(0u32, 0u32); ptr[n]];
    let mut next = ptr.clone();
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            for (j, &v) in vars.iter().enumerate() {
                if let Some(c) = col(v) {
                    t[next[c]] = (
                        (s.row_ptr[bi] + i) as u32,
                        (s.jac_ptr[bi] + i * k + j) as u32,
                    );
                    next[c] += 1;
                }
            }
        }
    }
    let weights: Vec<f64> = (0..n)
        .map(|c| {
            let big = t[ptr[c]..ptr[c + 1]]
                .iter()
                .map(|&(_, ji)| jac[ji as usize].abs())
                .fold(0.0, f64::max);
            if big > 0.0 { 1.0 / (big * big) } else { 0.0 }
        })
        .collect();
    gram_dependent(m, &ptr, &t, &weights, jac, None)
}

/// Candidate undetermined free columns: Gram pivots at most this fraction of their
/// (equilibrated) diagonal, regularised or not. A rotation's pivot carries round-off that grows
/// with the network's extent: measured up to 2.4e-8 on a 2000-point free chain, above the
/// factorisation's 1e-11 regularisation threshold.
const FREE_CANDIDATE_PIVOT: f64 = 1e-6;

/// A candidate is undetermined when the Gram matrix is singular along its inverse-iteration
/// vector to this relative Rayleigh quotient ([`SymSystem::pivot_rayleigh`]). Measured: null
/// directions of free networks, chains and grids 2.5e-19 to 2.3e-17; the determined lifted
/// corridor's small pivot 4.6e-10 (N = 300) and 3.9e-12 (N = 1000), falling like N^-4 (so a
/// corridor of ~7000 cells would be misjudged). Pivot sizes alone overlap (that pivot is
/// 3e-9 of its diagonal at N = 1000).
const NULL_RAYLEIGH: f64 = 1e-15;

/// Free variables the constraints do not determine given the others (a datum defect: `J_f`
/// lacks full column rank): the Gram matrix `J_f^T D J_f` of the free columns factored by
/// [`gram_dependent`], with `D` equilibrating the rows (each row's largest free entry scaled
/// to 1; statistical weights `1 / (J_m V J_m^T)_ii` spread over 20+ orders of magnitude on the
/// lifted corridor, where the Gram then lost the light rows to round-off). Returns
/// free-variable indices: columns dependent on the columns eliminated before them, as many as
/// the defect; holding them fixed determines the rest.
pub(crate) fn undetermined_free(s: &Structure, jac: &[f64]) -> Result<Vec<usize>, Error> {
    let m = s.num_rows();
    let mut ptr = Vec::with_capacity(m + 1);
    let mut lists = Vec::new();
    let mut weights = Vec::with_capacity(m);
    ptr.push(0);
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            let mut big = 0.0f64;
            for (j, &v) in vars.iter().enumerate() {
                if let Role::Free(f) = s.roles[v as usize] {
                    let ji = s.jac_ptr[bi] + i * k + j;
                    big = big.max(jac[ji].abs());
                    lists.push((f, ji as u32));
                }
            }
            ptr.push(lists.len());
            weights.push(if big > 0.0 { 1.0 / (big * big) } else { 0.0 });
        }
    }
    gram_dependent(
        s.free.len(),
        &ptr,
        &lists,
        &weights,
        jac,
        Some((FREE_CANDIDATE_PIVOT, NULL_RAYLEIGH)),
    )
}

/// The dependent unknowns of a sparse Gram matrix `G = sum_l w_l a_l a_l^T` over `dim`
/// unknowns, one term per list `l` (`lists[ptr[l]..ptr[l + 1]]`, each entry `(unknown, jac
/// index)` with distinct unknowns, `a_l` holding `jac[jac index]` at each unknown): G's
/// sign-regularised LDL^T (AMD order, all pivots expected positive). For a positive
/// semi-definite matrix a pivot vanishes exactly when its unknown depends on those eliminated
/// before it, whatever the order, so the regularised pivots name a set of dependent unknowns
/// (ascending). The threshold is relative to G's diagonal: the factored matrix is Ruiz
/// equilibrated, which brings a semi-definite matrix's diagonal to about 1 (`|g_ij| <=
/// sqrt(g_ii g_jj)`). With `verify = Some((pivot, rayleigh))` the candidates are instead the
/// pivots at most `pivot` times their diagonal (regularised or not), each kept only if G is
/// singular along its inverse-iteration vector to the relative Rayleigh quotient `rayleigh`
/// (one solve per candidate): round-off in a null direction's pivot can exceed the
/// regularisation threshold, and a merely ill-conditioned direction's pivot can fall below it.
fn gram_dependent(
    dim: usize,
    ptr: &[usize],
    lists: &[(u32, u32)],
    weights: &[f64],
    jac: &[f64],
    verify: Option<(f64, f64)>,
) -> Result<Vec<usize>, Error> {
    let mut entries: Vec<(u32, u32)> = (0..dim as u32).map(|i| (i, i)).collect();
    for l in 0..weights.len() {
        let l = &lists[ptr[l]..ptr[l + 1]];
        for a in 0..l.len() {
            for b in a..l.len() {
                entries.push((l[a].0.min(l[b].0), l[a].0.max(l[b].0)));
            }
        }
    }
    let (mut sys, slots) = SymSystem::new(dim, &entries, vec![1; dim], Ordering::Amd)?;
    let vals = sys.values_mut();
    let mut e = dim;
    for (l, &w) in weights.iter().enumerate() {
        let l = &lists[ptr[l]..ptr[l + 1]];
        for a in 0..l.len() {
            let ja = jac[l[a].1 as usize] * w;
            for b in a..l.len() {
                vals[slots[e] as usize] += ja * jac[l[b].1 as usize];
                e += 1;
            }
        }
    }
    sys.factor()?;
    let mut dep = match verify {
        None => sys.regularized_pivots(),
        Some((pivot, rayleigh)) => {
            let cand = sys.small_pivots(pivot);
            let q = sys.pivot_rayleigh(&cand);
            cand.into_iter()
                .zip(q)
                .filter(|&(_, q)| q <= rayleigh)
                .map(|(c, _)| c)
                .collect()
        }
    };
    dep.sort_unstable();
    Ok(dep)
}

/// Dependent constraint rows: dense elimination for small Jacobians (names the later row of a
/// dependent set), the Gram factorisation otherwise.
pub(crate) fn find_dependent(s: &Structure, jac: &[f64]) -> Result<Vec<usize>, Error> {
    let m = s.num_rows();
    let n = s.measured.len() + s.free.len();
    if (m as f64) * (m as f64) * (n as f64) <= 2e8 {
        return Ok(dependent_rows(s, jac));
    }
    gram_dependent_rows(s, jac)
}

/// The weight of each row's augmentation in [`ordered_full_kkt`], relative to the largest
/// weight over the row's squared norm. Measured on a 40-cell horizontal and a 150-cell
/// vertical lifted corridor, largest error of the free block's selected inverse against
/// refined solves (relative to the entries' variances): 3e-12 and 7e-12 at 0.1, 3e-12 and
/// 2e-11 at 1, 6e-10 and 9e-9 at 100; one weight for all rows (the largest weight over the
/// largest squared row norm, as the solver's full form) 2e-7 and 2e-11: the corridor's
/// alignment rows (heading derivatives of ~160 m) then leave the others barely augmented.
const ROW_AUGMENTATION: f64 = 0.1;

/// The full-form Gauss-Newton KKT system `[[W + J^T D J, J^T], [J, 0]]` at `jac`, with the
/// row weights `D_r = ROW_AUGMENTATION * max(1, max_i 1 / V_i) / |J_r|^2`, every row
/// eliminated after the variables it reads ([`crate::engine::linalg`]'s
/// `order_rows_after_variables`), and factored: a factor of the matrix itself, with no pivot replaced. Any `D >= 0` leaves the
/// variable block of the inverse unchanged (`K_D [x; l - D b] = K [x; l]` when `J x = b`), so
/// the selected inverse holds the measured and free blocks of `K^{-1}`: for problems whose
/// kept factor had pivots replaced (the lifted corridors' reduced form: `J_m V J_m^T` is
/// singular where two rows read one measured length). The system's `rho` is 0, so its
/// [`Kkt::apply`] is exact only for right-hand sides without a row part (`b = 0`: columns of
/// the inverse), all that statistics and covariances solve. `None` when its factor would
/// exceed `max_entries`, the factorisation fails, or it still replaces a
/// pivot (a datum defect or dependent rows).
pub(crate) fn ordered_full_kkt(s: &Structure, jac: &[f64], max_entries: usize) -> Option<Kkt> {
    let mut k = Kkt::new(s, Form::Full { hessian: false }).ok()?;
    let nm = s.measured.len();
    if !k.sys.order_rows_after_variables(nm + s.free.len()).ok()?
        || k.sys.factor_nnz() > max_entries
    {
        return None;
    }
    k.fill_with_rho(s, jac, None, Some(0.0)).ok()?;
    let wmax = s.var.iter().map(|v| 1.0 / v).fold(1.0, f64::max);
    let col = |v: u32| match s.roles[v as usize] {
        Role::Measured(i) => Some(i as usize),
        Role::Free(f) => Some(nm + f as usize),
        Role::Fixed => None,
    };
    let mut cols = Vec::with_capacity(s.max_arity);
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let n = vars.len();
        cols.clear();
        cols.extend(vars.iter().map(|&v| col(v)));
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            let r = &jac[s.jac_ptr[bi] + i * n..s.jac_ptr[bi] + (i + 1) * n];
            let norm2: f64 = r.iter().map(|v| v * v).sum();
            if norm2 == 0.0 {
                continue;
            }
            let d = ROW_AUGMENTATION * wmax / norm2;
            for a in 0..n {
                for b in 0..n {
                    let (Some(ca), Some(cb)) = (cols[a], cols[b]) else {
                        continue;
                    };
                    // Each unordered pair once, on the upper triangle.
                    if (ca < cb || (ca == cb && a <= b)) && r[a] != 0.0 && r[b] != 0.0 {
                        let scale = if ca == cb && a != b { 2.0 } else { 1.0 };
                        if !k.sys.add_to_entry(ca, cb, scale * d * r[a] * r[b]) {
                            return None;
                        }
                    }
                }
            }
        }
    }
    k.sys.factor().ok()?;
    k.sys.regularized_pivots().is_empty().then_some(k)
}

/// Statistics at the optimum. `corrections[i]` is `x_m - z` per measured variable; `rank` is
/// the rank of the constraints and `free_rank` the number of free variables they determine
/// (all of them, less a datum defect).
pub(crate) fn statistics(
    lin: &Linearization,
    corrections: &[f64],
    (rank, free_rank): (usize, usize),
    settings: &Settings,
    num_vars: usize,
) -> Result<Statistics, Error> {
    let s = &lin.structure;
    let nf = s.free.len();
    let pvv: f64 = corrections.iter().zip(&s.var).map(|(v, q)| v * v / q).sum();
    let dof = rank.saturating_sub(free_rank);
    let (variance_factor, chi2_interval, chi2_passed) = if dof > 0 {
        let vf = pvv / dof as f64;
        let alpha = 1.0 - settings.confidence;
        match ChiSquared::new(dof as f64) {
            Ok(chi) => {
                let lo = chi.inverse_cdf(alpha / 2.0) / dof as f64;
                let hi = chi.inverse_cdf(1.0 - alpha / 2.0) / dof as f64;
                (vf, (lo, hi), vf >= lo && vf <= hi)
            }
            Err(_) => (vf, (f64::NAN, f64::NAN), false),
        }
    } else {
        (f64::NAN, (f64::NAN, f64::NAN), false)
    };
    let mut redundancy = vec![None; num_vars];
    let mut w = vec![None; num_vars];
    let entries = lin.factor_entries().unwrap_or(0);
    let too_large = entries > settings.selected_inverse_max_entries;
    let reason = || {
        format!(
            "redundancy numbers and w-tests not computed: {} measured variables, more than \
             redundancy_limit = {} to solve for one by one, and {}",
            s.measured.len(),
            settings.redundancy_limit,
            if too_large {
                super::solution::factor_too_large(entries, settings.selected_inverse_max_entries)
            } else {
                "a factor whose selected inversion failed (a replaced pivot)".to_string()
            }
        )
    };
    let mut computed = false;
    // One selected inversion of the kept factor; a failure there (a regularised pivot, a
    // factor too large to invert) leaves the per-measurement path below.
    let cofactors = (!too_large)
        .then(|| lin.inverse_kkt().ok())
        .flatten()
        .and_then(|mut k| k.correction_cofactors(s, &lin.jac, lin.max_selected));
    if let Some(qvv) = cofactors {
        computed = true;
        for (im, &vid) in s.measured.iter().enumerate() {
            let v = s.var[im];
            let qvv = qvv[im].max(0.0);
            let ri = qvv / v;
            redundancy[vid as usize] = Some(ri);
            if ri > 1e-10 {
                w[vid as usize] = Some(corrections[im] / qvv.sqrt());
            }
        }
    } else if s.measured.len() <= settings.redundancy_limit {
        computed = true;
        let mut om = vec![0.0; s.measured.len()];
        let mut of = vec![0.0; nf];
        for (im, &vid) in s.measured.iter().enumerate() {
            lin.inverse_column(Role::Measured(im as u32), &mut om, &mut of)?;
            let v = s.var[im];
            let qvv = (v - om[im]).max(0.0);
            let ri = qvv / v;
            redundancy[vid as usize] = Some(ri);
            if ri > 1e-10 {
                w[vid as usize] = Some(corrections[im] / qvv.sqrt());
            }
        }
    }
    Ok(Statistics {
        dof,
        pvv,
        variance_factor,
        chi2_interval,
        chi2_passed,
        redundancy,
        w,
        w_critical: settings.w_critical,
        not_computed: (!computed && !s.measured.is_empty()).then(reason),
    })
}

#[cfg(test)]
mod tests {
    use crate::engine::kkt::{Form, Kkt};
    use crate::engine::solution::Linearization;
    use crate::engine::{KktStrategy, Settings, Solution, solve};
    use crate::grove::synth::{
        NoiseModel, jittered_grove, noisy_corridor_with, noisy_measurements,
    };
    use crate::grove::{CorridorSolution, Formulation, corridor, stages};

    use super::Role;

    /// The per-measurement path as it stood before the ordered full form: the reduced form
    /// factored as the solver keeps it (sign-regularised, pivots replaced), one refined solve
    /// per unit right-hand side. Returns the factor's replaced pivots and the system.
    fn reduced_reference(lin: &Linearization) -> (usize, Kkt) {
        let s = &lin.structure;
        let mut k = Kkt::new(s, Form::Reduced).unwrap();
        k.fill(s, &lin.jac, None).unwrap();
        k.sys.factor().unwrap();
        (k.sys.regularized_pivots().len(), k)
    }

    /// Column of the inverse's `(measured, free)` block at `role` by one solve with `k`.
    fn column(lin: &Linearization, k: &Kkt, role: Role) -> (Vec<f64>, Vec<f64>) {
        let s = &lin.structure;
        let (nm, nf, m) = (s.measured.len(), s.free.len(), s.num_rows());
        let (mut a_m, mut a_f) = (vec![0.0; nm], vec![0.0; nf]);
        match role {
            Role::Measured(i) => a_m[i as usize] = 1.0,
            Role::Free(f) => a_f[f as usize] = 1.0,
            Role::Fixed => unreachable!(),
        }
        let (mut om, mut of, mut ol) = (vec![0.0; nm], vec![0.0; nf], vec![0.0; m]);
        let mut b = vec![0.0; m];
        k.apply(
            s, &lin.jac, &mut a_m, &a_f, &mut b, &mut om, &mut of, &mut ol,
        )
        .unwrap();
        (om, of)
    }

    /// A solution's redundancy numbers and w-tests against the reference path (1e-9
    /// absolute). Returns the reduced factor's replaced pivots and the measurements checked.
    fn compare_statistics(sol: &Solution) -> (usize, usize) {
        assert!(sol.converged(), "{:?}", sol.status);
        let lin = sol.linearization.as_ref().unwrap();
        let s = &lin.structure;
        let st = sol.statistics.as_ref().unwrap();
        let (replaced, k) = reduced_reference(lin);
        for (im, &vid) in s.measured.iter().enumerate() {
            let (om, _) = column(lin, &k, Role::Measured(im as u32));
            let v = s.var[im];
            let qvv = (v - om[im]).max(0.0);
            let r_ref = qvv / v;
            let r = st.redundancy[vid as usize].expect("a redundancy number");
            assert!((r - r_ref).abs() <= 1e-9, "measured {im}: r {r} vs {r_ref}");
            if r_ref > 1e-6 {
                let w_ref = sol.corrections[vid as usize] / qvv.sqrt();
                let w = st.w[vid as usize].expect("a w-test");
                assert!((w - w_ref).abs() <= 1e-9, "measured {im}: w {w} vs {w_ref}");
            }
        }
        // The statistics came from a clean factor of the matrix itself, which was kept.
        let k = lin.kkt().unwrap();
        assert!(k.sys.regularized_pivots().is_empty(), "{:?}", k.form);
        (replaced, s.measured.len())
    }

    /// A corridor's tree covariances (with the heading when it has one) against one
    /// reference solve per variable, 1e-9 relative to the set's largest entry; and a vertical
    /// corridor's outer-frame covariances, the local ones rotated.
    fn compare_covariances(cp: &corridor::CorridorProblem, c: &CorridorSolution) -> usize {
        let sol = &c.solution;
        let lin = sol.linearization.as_ref().unwrap();
        let s = &lin.structure;
        let (_, k) = reduced_reference(lin);
        let mut checked = 0;
        for (vars, cov) in cp
            .p_vars
            .iter()
            .zip(&c.p_cov)
            .chain(cp.q_vars.iter().zip(&c.q_cov))
        {
            let Some(vars) = vars.filter(|v| matches!(s.roles[v[0].0], Role::Free(_))) else {
                assert!(cov.is_none());
                continue;
            };
            let mut set = vars.to_vec();
            set.extend(cp.heading);
            let n = set.len();
            let mut reference = vec![0.0; n * n];
            for (a, va) in set.iter().enumerate() {
                let (_, of) = column(lin, &k, s.roles[va.0]);
                for (b, vb) in set.iter().enumerate() {
                    let Role::Free(f) = s.roles[vb.0] else {
                        unreachable!()
                    };
                    reference[a * n + b] = of[f as usize];
                }
            }
            let got = &sol.covariances(std::slice::from_ref(&set)).unwrap()[0];
            let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (x, y) in got.iter().zip(&reference) {
                assert!(
                    (x - y).abs() <= 1e-9 * scale,
                    "{set:?}: {got:?} vs {reference:?}"
                );
            }
            let cov = cov.expect("a free tree's covariance");
            if cp.heading.is_none() {
                let (sn, cs) = c.base_heading.sin_cos();
                let rot = [[cs, -sn], [sn, cs]];
                let want = corridor::propagate(&rot, &reference);
                for a in 0..2 {
                    for b in 0..2 {
                        let (x, y) = (cov[a][b], want[a][b]);
                        assert!((x - y).abs() <= 1e-9 * scale, "{cov:?} vs {want:?}");
                    }
                }
            }
            checked += 1;
        }
        checked
    }

    /// The ordered full form's selected inverse gives the redundancy numbers, w-tests and
    /// tree covariances of the reduced form's per-measurement solves: on a small two-stage
    /// grove, a 40-cell horizontal corridor (free heading) and a 150-cell stage-2 corridor
    /// whose reduced factor replaces many pivots.
    #[test]
    fn ordered_full_form_matches_the_per_measurement_solves() {
        let settings = crate::grove::grove_engine_settings();
        let grove = jittered_grove(3, 12, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        let ts = stages::two_stage(&ms, &corners, Formulation::Lifted, &settings).unwrap();
        let mut measured = 0;
        for c in ts
            .stage1
            .iter()
            .filter_map(|s1| s1.kkt.as_ref())
            .chain(&ts.stage2)
        {
            measured += compare_statistics(&c.solution).1;
        }
        assert_eq!(measured, 2 * (9 * 2 + 1) + 2 * 7 * 11);

        let (obs, p0, pn) = noisy_corridor_with(40, 3, 0.3, 0.5f64.to_radians(), 0.02).unwrap();
        let cp = corridor::horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
        let c = cp.solve(&settings).unwrap();
        compare_statistics(&c.solution);
        assert_eq!(compare_covariances(&cp, &c), 2 * 40);

        let n = 150;
        let grove = jittered_grove(2, n + 1, 6.0, 4.0, 0.2, 4);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 5).unwrap();
        let at = |row, pos| grove.tree(crate::grove::TreeId { row, pos }).unwrap().pos;
        let kind = corridor::CorridorKind::Vertical {
            p0: at(0, 0),
            q0: at(1, 0),
            pn: at(0, n),
            qn: at(1, n),
        };
        let cp = corridor::build(&ms.corridors[0], kind, Formulation::Lifted).unwrap();
        let c = cp.solve(&settings).unwrap();
        let (replaced, checked) = compare_statistics(&c.solution);
        assert_eq!(checked, 7 * n);
        assert!(replaced > n / 2, "{replaced} replaced pivots");
        assert_eq!(compare_covariances(&cp, &c), 2 * (n - 1));
    }

    /// Every form's selected inversion gives the redundancy numbers that one KKT solve per
    /// measurement gives, on noisy corridors in both formulations (lifted: reduced and full
    /// forms; inline: its wide blocks make the full form the one to check).
    #[test]
    fn selected_inversion_matches_one_solve_per_measurement() {
        let (obs, p0, pn) = noisy_corridor_with(12, 3, 0.3, 0.5f64.to_radians(), 0.02).unwrap();
        let mut checked = 0;
        for formulation in [Formulation::Lifted, Formulation::Inline] {
            let cp = corridor::horizontal(&obs, p0, pn, formulation).unwrap();
            for kkt in [KktStrategy::Full, KktStrategy::Reduced] {
                let settings = Settings {
                    kkt,
                    ..Settings::default()
                };
                let sol = solve(&cp.problem, &settings).unwrap();
                assert!(sol.converged(), "{formulation:?} {kkt:?}: {:?}", sol.status);
                let lin = sol.linearization.as_ref().unwrap();
                let s = &lin.structure;
                let Some(selected) =
                    lin.kkt()
                        .unwrap()
                        .correction_cofactors(s, &lin.jac, lin.max_selected)
                else {
                    // Only a factor with replaced pivots leaves the per-measurement solves.
                    assert!(
                        !lin.kkt().unwrap().sys.regularized_pivots().is_empty(),
                        "{formulation:?} {kkt:?}: no selected inverse of a clean factor"
                    );
                    continue;
                };
                let (mut om, mut of) = (vec![0.0; s.measured.len()], vec![0.0; s.free.len()]);
                for (im, q) in selected.iter().enumerate() {
                    lin.inverse_column(Role::Measured(im as u32), &mut om, &mut of)
                        .unwrap();
                    let v = s.var[im];
                    let reference = v - om[im];
                    // Redundancy numbers agree to 1e-9 (relative to the variance).
                    assert!(
                        (q - reference).abs() <= 1e-9 * v,
                        "{formulation:?} {kkt:?} measured {im}: {q} vs {reference} (V = {v})"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 2 * 12 * 9, "{checked}");
    }
}
