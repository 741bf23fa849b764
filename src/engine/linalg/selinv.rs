//! Selected inversion of the factor: entries of `K^{-1}` on the pattern of `L`.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::{LdltParams, LdltRegularization};
use faer::sparse::SparseColMatRef;
use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
use faer::{Mat, MatMut, Par, Side, Spec};

use super::ordering::rows_after_variables;
use super::{Error, REG_DELTA, REG_EPS, SOLVE_PAR, SymSystem};

/// A factor's layout by supernodes for [`SymSystem::selected_inverse`]: first columns (and
/// the end), start and end of each supernode's rows below its diagonal block, the row
/// indices, and the offset of each supernode's values.
pub(super) type SupernodeLayout<'a> = (Vec<usize>, Vec<usize>, Vec<usize>, &'a [usize], Vec<usize>);

/// The pivot that replaces a (near) zero one in the factor [`SymSystem::selected_inverse_mut`]
/// inverts: of the equilibrated matrix's order (its entries are at most 1), so that the
/// low-rank correction adds no cancellation; odd, so that no genuine pivot is taken for one.
const SELINV_DELTA: f64 = 0.826_171_875;

/// At most this many replaced pivots are corrected (one solve and a dense `k x k` system
/// each); more leave the caller's per-column solves. Zero: the correction is not accurate to
/// round-off (a lifted corridor's redundancy numbers differed from one solve per measurement
/// by up to 3e-8), so only an unsigned refactor that replaces no pivot is inverted.
const SELINV_MAX_CORRECTED: usize = 0;

impl SymSystem {
    /// Reorder a KKT system whose first `nv` indices are variables and whose other indices
    /// are multiplier rows coupled only to variables (the full form) so that every row is
    /// eliminated after all the variables it reads ([`rows_after_variables`]), replacing the
    /// pivot pairs and any earlier ordering. With the variable block positive definite (the
    /// full form's `W + rho J^T J` of a problem without datum defect) and independent rows,
    /// every pivot then has its expected sign in exact arithmetic, so no pivot is replaced and
    /// the factor is of the matrix itself: [`SymSystem::selected_inverse`] applies. A
    /// structurally zero pivot of the other orderings (the lifted corridor's reduced form has
    /// hundreds) cannot occur. Returns false (the system unchanged) when the ordering fails;
    /// the caller refills and factors afterwards.
    pub(crate) fn order_rows_after_variables(&mut self, nv: usize) -> Result<bool, Error> {
        if nv > self.dim {
            return Ok(false);
        }
        let Some(order) =
            rows_after_variables(self.dim, nv, self.pattern.col_ptr(), self.pattern.row_idx())
        else {
            return Ok(false);
        };
        self.reanalyse(&order)?;
        // The order is final: no pivot pairing on the first factorisation.
        self.paired = true;
        self.checked = true;
        Ok(true)
    }

    /// Add `v` to the assembled entry `(i, j)` (`i <= j`); false when it is not on the
    /// pattern.
    pub(crate) fn add_to_entry(&mut self, i: usize, j: usize, v: f64) -> bool {
        let (cp, ri) = (self.pattern.col_ptr(), self.pattern.row_idx());
        match ri[cp[j]..cp[j + 1]].binary_search(&i) {
            Ok(p) => {
                self.factored = false;
                self.values[cp[j] + p] += v;
                true
            }
            Err(_) => false,
        }
    }

    /// [`SymSystem::selected_inverse`] when the step's sign-regularised factor replaced pivots
    /// (a pivot of the "wrong" sign, legitimate in an indefinite matrix, or a structurally zero
    /// one: the reduced and full KKT forms of a lifted corridor have one or two in 300 rows),
    /// which leaves a factor of another matrix. The current values are refactored without
    /// expected signs: a pivot below `REG_EPS` in magnitude becomes `+-SELINV_DELTA`, which
    /// factors `K + U C U^T` exactly (`U` the unit columns of the `k` replaced pivots, `C` their
    /// values: the originals are below `REG_EPS`). Its selected inverse is then corrected by
    /// Woodbury's identity, `K^{-1} = F^{-1} + Y (C^{-1} - U^T Y)^{-1} Y^T` with `Y = F^{-1}
    /// U` (`k` solves), and the step's factor is restored. `None` as for
    /// [`SymSystem::selected_inverse`], and for more than `SELINV_MAX_CORRECTED` replaced
    /// pivots or a singular correction (a singular matrix).
    pub(crate) fn selected_inverse_mut(
        &mut self,
        pairs: &[(usize, usize)],
    ) -> Result<Option<Vec<Option<f64>>>, Error> {
        if self.regularized_pivots().is_empty() {
            return Ok(self.selected_inverse(pairs));
        }
        if !self.factored || self.stale || self.dim == 0 {
            return Ok(None);
        }
        let z = self
            .unsigned_factor()
            .then(|| self.corrected_inverse(pairs));
        self.factor_numeric()?;
        Ok(z.flatten())
    }

    /// Refactor the current (equilibrated) values without expected signs, replacing pivots
    /// below `REG_EPS` in magnitude by `+-SELINV_DELTA`. Whether it succeeded.
    fn unsigned_factor(&mut self) -> bool {
        self.lu = std::sync::OnceLock::new();
        let a = SparseColMatRef::new(self.pattern.as_ref(), &self.scaled);
        let reg = LdltRegularization {
            dynamic_regularization_signs: None,
            dynamic_regularization_delta: SELINV_DELTA,
            dynamic_regularization_epsilon: REG_EPS,
        };
        let mut mem =
            MemBuffer::new(self.symbolic.factorize_numeric_ldlt_scratch::<f64>(
                self.par,
                Spec::<LdltParams, f64>::default(),
            ));
        let done = self
            .symbolic
            .factorize_numeric_ldlt(
                &mut self.l_vals,
                a,
                Side::Upper,
                reg,
                self.par,
                MemStack::new(&mut mem),
                Spec::<LdltParams, f64>::default(),
            )
            .is_ok();
        self.factored = done;
        self.has_factor = done;
        done
    }

    /// The selected inverse of the unsigned factor `F = K + U C U^T` corrected to `K^{-1}`
    /// (see [`SymSystem::selected_inverse_mut`]).
    fn corrected_inverse(&self, pairs: &[(usize, usize)]) -> Option<Vec<Option<f64>>> {
        let n = self.dim;
        let fwd: Option<Vec<usize>> = self.symbolic.perm().map(|p| p.arrays().0.to_vec());
        let (orig, c): (Vec<usize>, Vec<f64>) = self
            .pivots()
            .into_iter()
            .enumerate()
            .filter(|(_, d)| d.abs() == SELINV_DELTA)
            .map(|(k, d)| (fwd.as_ref().map_or(k, |f| f[k]), d))
            .unzip();
        let k = orig.len();
        if k > SELINV_MAX_CORRECTED {
            return None;
        }
        let f_inv = self.selected_inverse_of_factor(pairs, None)?;
        if k == 0 {
            return Some(f_inv);
        }
        // Y = F^{-1} U in the equilibrated coordinates, column-major n x k.
        let mut y = vec![0.0; n * k];
        for (a, &i) in orig.iter().enumerate() {
            y[a * n + i] = 1.0;
        }
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(k, SOLVE_PAR));
        self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut y, n, k), &mut mem);
        // M = (C^{-1} - U^T Y)^{-1}.
        let g = Mat::<f64>::from_fn(k, k, |a, b| {
            let cinv = if a == b { 1.0 / c[a] } else { 0.0 };
            cinv - 0.5 * (y[b * n + orig[a]] + y[a * n + orig[b]])
        });
        let m = faer::linalg::solvers::DenseSolveCore::inverse(&g.partial_piv_lu());
        if (0..k).any(|a| (0..k).any(|b| !m[(a, b)].is_finite())) {
            return None;
        }
        Some(
            pairs
                .iter()
                .zip(f_inv)
                .map(|(&(i, j), fij)| {
                    let mut corr = 0.0;
                    for a in 0..k {
                        for b in 0..k {
                            corr += y[a * n + i] * m[(a, b)] * y[b * n + j];
                        }
                    }
                    fij.map(|fij| fij + self.scale[i] * corr * self.scale[j])
                })
                .collect(),
        )
    }

    /// Entries `(K^{-1})_{ij}` for the requested `(i, j)` (original indices) by selected
    /// inversion of the factor (the Takahashi recurrences, by supernodes): every entry of
    /// `K^{-1}` on the pattern of `L` is computed, from the last supernode to the first, at
    /// about the cost of one numeric factorisation, instead of one triangular solve per
    /// column. An entry is `None` when its pair is not on the pattern of `L`; the whole result
    /// (the caller then solves for columns) when the factor is stale, a pivot was regularised
    /// (the factor is then of a perturbed matrix) or the factor's row indices are not sorted.
    ///
    /// With supernode columns `C` and rows below them `R`, `L = [L_CC; L_RC]`, the pivots
    /// `D_C`, `G = L_RC L_CC^{-1}` and `Z = K^{-1}` of the permuted, equilibrated matrix:
    /// `Z_RC = -Z_RR G` and `Z_CC = L_CC^{-T} D_C^{-1} L_CC^{-1} - G^T Z_RC`, with `Z_RR`
    /// gathered from later supernodes (`R` is a clique of the filled graph, so all of it lies
    /// on the pattern).
    pub(crate) fn selected_inverse(&self, pairs: &[(usize, usize)]) -> Option<Vec<Option<f64>>> {
        self.selected_inverse_of_factor(pairs, Some(REG_DELTA))
    }

    /// [`SymSystem::selected_inverse`] of the factor as it is, refusing a factor with a pivot
    /// of magnitude `refused` (a replaced pivot), zero or not finite.
    fn selected_inverse_of_factor(
        &self,
        pairs: &[(usize, usize)],
        refused: Option<f64>,
    ) -> Option<Vec<Option<f64>>> {
        if !self.factored || self.stale || self.dim == 0 {
            return None;
        }
        let n = self.dim;
        if let SymbolicCholeskyRaw::Simplicial(sym) = self.symbolic.raw() {
            return self.selected_inverse_simplicial(sym.col_ptr(), sym.row_idx(), pairs, refused);
        }
        // Per supernode (a simplicial factor: per column): its first column, its rows below
        // the diagonal block `rows[start..end]` and the offset of its values (column-major,
        // leading dimension = columns + rows below).
        let (begin, start, end, rows, vbase): SupernodeLayout<'_> = match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(sym) => {
                let (cp, ri) = (sym.col_ptr(), sym.row_idx());
                // Each column lists its diagonal first.
                if (0..n).any(|j| ri.get(cp[j]) != Some(&j)) {
                    return None;
                }
                (
                    (0..=n).collect(),
                    (0..n).map(|j| cp[j] + 1).collect(),
                    cp[1..=n].to_vec(),
                    ri,
                    cp[..n].to_vec(),
                )
            }
            SymbolicCholeskyRaw::Supernodal(sym) => {
                let ns = sym.n_supernodes();
                let mut begin = sym.supernode_begin().to_vec();
                begin.push(sym.supernode_end()[ns - 1]);
                let cr = sym.col_ptr_for_row_idx();
                (
                    begin,
                    cr[..ns].to_vec(),
                    cr[1..=ns].to_vec(),
                    sym.row_idx(),
                    sym.col_ptr_for_val()[..ns].to_vec(),
                )
            }
        };
        let ns = begin.len() - 1;
        let off = |s: usize| &rows[start[s]..end[s]];
        if (0..ns).any(|s| !off(s).is_sorted_by(|a, b| a < b)) {
            return None;
        }
        let d = self.pivots();
        if d.iter()
            .any(|v| Some(v.abs()) == refused || !v.is_finite() || *v == 0.0)
        {
            return None;
        }
        let mut sn_of = vec![0u32; n];
        for sn in 0..ns {
            for c in begin[sn]..begin[sn + 1] {
                sn_of[c] = sn as u32;
            }
        }
        // Position of entry (r, c), r >= c (permuted), in the factor's values.
        let pos = |r: usize, c: usize| -> Option<usize> {
            let sn = sn_of[c] as usize;
            let (b, e) = (begin[sn], begin[sn + 1]);
            let o = off(sn);
            let nrows = (e - b) + o.len();
            let rp = if r < e {
                r - b
            } else {
                (e - b) + o.binary_search(&r).ok()?
            };
            Some(vbase[sn] + (c - b) * nrows + rp)
        };
        let l = &self.l_vals;
        let mut z = vec![0.0; l.len()];
        for sn in (0..ns).rev() {
            let (b, e) = (begin[sn], begin[sn + 1]);
            let nc = e - b;
            let r = off(sn);
            let nr = r.len();
            let nrows = nc + nr;
            let base = vbase[sn];
            // Z_RR from later supernodes.
            let mut zrr = Mat::<f64>::zeros(nr, nr);
            for a in 0..nr {
                for c in a..nr {
                    let v = z[pos(r[c], r[a])?];
                    zrr[(a, c)] = v;
                    zrr[(c, a)] = v;
                }
            }
            // L_CC^{-1} (unit lower) by forward substitution, column by column.
            let mut linv = Mat::<f64>::zeros(nc, nc);
            for j in 0..nc {
                linv[(j, j)] = 1.0;
                for i in j + 1..nc {
                    let mut acc = 0.0;
                    for k in j..i {
                        acc -= l[base + k * nrows + i] * linv[(k, j)];
                    }
                    linv[(i, j)] = acc;
                }
            }
            let lrc = Mat::<f64>::from_fn(nr, nc, |i, j| l[base + j * nrows + nc + i]);
            let mut g = Mat::<f64>::zeros(nr, nc);
            faer::linalg::matmul::matmul(&mut g, faer::Accum::Replace, &lrc, &linv, 1.0, Par::Seq);
            let mut zrc = Mat::<f64>::zeros(nr, nc);
            faer::linalg::matmul::matmul(&mut zrc, faer::Accum::Replace, &zrr, &g, -1.0, Par::Seq);
            // Z_CC = Linv^T D^{-1} Linv - G^T Z_RC.
            let dl = Mat::<f64>::from_fn(nc, nc, |i, j| linv[(i, j)] / d[b + i]);
            let mut zcc = Mat::<f64>::zeros(nc, nc);
            faer::linalg::matmul::matmul(
                &mut zcc,
                faer::Accum::Replace,
                linv.transpose(),
                &dl,
                1.0,
                Par::Seq,
            );
            faer::linalg::matmul::matmul(
                &mut zcc,
                faer::Accum::Add,
                g.transpose(),
                &zrc,
                -1.0,
                Par::Seq,
            );
            for j in 0..nc {
                for i in j..nc {
                    z[base + j * nrows + i] = zcc[(i, j)];
                }
                for i in 0..nr {
                    z[base + j * nrows + nc + i] = zrc[(i, j)];
                }
            }
        }
        Some(self.pick_pairs(pairs, n, |r, c| pos(r, c).map(|p| z[p])))
    }

    /// The inverse's entries at `pairs` (the system's indices) from `at(r, c)`, its entry at
    /// the factor's row `r >= c`, column `c` (`None` off the pattern), unscaled.
    fn pick_pairs(
        &self,
        pairs: &[(usize, usize)],
        n: usize,
        at: impl Fn(usize, usize) -> Option<f64>,
    ) -> Vec<Option<f64>> {
        let inv: Vec<usize> = match self.symbolic.perm() {
            Some(p) => p.arrays().1.to_vec(),
            None => (0..n).collect(),
        };
        pairs
            .iter()
            .map(|&(i, j)| {
                let (pi, pj) = (inv[i], inv[j]);
                let v = at(pi.max(pj), pi.min(pj))?;
                Some(self.scale[i] * v * self.scale[j])
            })
            .collect()
    }

    /// [`SymSystem::selected_inverse_of_factor`] of a simplicial factor (column `j` holds its
    /// pivot, then `L_Rj` at its rows `R` below the diagonal, ascending): `Z_Rj = -Z_RR L_Rj`
    /// and `Z_jj = 1 / d_j - L_Rj^T Z_Rj`, from the last column to the first. `Z_RR` is read
    /// by walking each column `r` of `R` alongside `R` (its rows include every later member
    /// of `R`: a clique of the filled graph), without a search per entry.
    fn selected_inverse_simplicial(
        &self,
        cp: &[usize],
        ri: &[usize],
        pairs: &[(usize, usize)],
        refused: Option<f64>,
    ) -> Option<Vec<Option<f64>>> {
        let n = self.dim;
        let l = &self.l_vals;
        // Each column lists its diagonal first, then ascending rows.
        if (0..n)
            .any(|j| ri.get(cp[j]) != Some(&j) || !ri[cp[j]..cp[j + 1]].is_sorted_by(|a, b| a < b))
        {
            return None;
        }
        if (0..n).any(|j| {
            let d = l[cp[j]];
            Some(d.abs()) == refused || !d.is_finite() || d == 0.0
        }) {
            return None;
        }
        let mut z = vec![0.0; l.len()];
        let mut y: Vec<f64> = Vec::new();
        for j in (0..n).rev() {
            let (lo, hi) = (cp[j] + 1, cp[j + 1]);
            let r = &ri[lo..hi];
            let lr = &l[lo..hi];
            y.clear();
            y.resize(r.len(), 0.0);
            // y = Z_RR L_Rj: column r[a] of Z holds Z(r[c], r[a]) for c >= a.
            for (a, &ra) in r.iter().enumerate() {
                let (clo, chi) = (cp[ra], cp[ra + 1]);
                let mut c = a;
                for p in clo..chi {
                    let row = ri[p];
                    while c < r.len() && r[c] < row {
                        c += 1;
                    }
                    if c == r.len() {
                        break;
                    }
                    if r[c] == row {
                        let v = z[p];
                        y[a] += v * lr[c];
                        if c != a {
                            y[c] += v * lr[a];
                        }
                    }
                }
            }
            let mut diag = 1.0 / l[cp[j]];
            for (a, ya) in y.iter().enumerate() {
                z[lo + a] = -ya;
                diag += lr[a] * ya;
            }
            z[cp[j]] = diag;
        }
        Some(self.pick_pairs(pairs, n, |r, c| {
            let p = ri[cp[c]..cp[c + 1]].binary_search(&r).ok()?;
            Some(z[cp[c] + p])
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Ordering, SymSystem};

    /// A full-form KKT system `[[W + J^T J, J^T], [J, 0]]`: 30 measured variables (weights
    /// `1 + i / 10`), 10 free ones (no weight) and 25 rows, row `r` reading free `r % 10` and
    /// measured `r` and `r + 5` (free `f` is read by rows `f`, `f + 10`, `f + 20`: `J_f` has
    /// full column rank; every row has its own measured variable: the rows are independent).
    fn full_form() -> (SymSystem, usize, usize) {
        let (nm, nf, m) = (30usize, 10usize, 25usize);
        let nv = nm + nf;
        let rows: Vec<Vec<(usize, f64)>> = (0..m)
            .map(|r| {
                vec![
                    (nm + r % nf, 1.0 + (r as f64).sin()),
                    (r, 0.5 + 0.1 * r as f64),
                    (r + 5, -0.7 + (0.3 * r as f64).cos()),
                ]
            })
            .collect();
        let mut entries = Vec::new();
        let mut vals = Vec::new();
        for i in 0..nv + m {
            entries.push((i as u32, i as u32));
            vals.push(if i < nm { 1.0 + i as f64 / 10.0 } else { 0.0 });
        }
        for (r, row) in rows.iter().enumerate() {
            for &(a, ja) in row {
                entries.push((a as u32, (nv + r) as u32));
                vals.push(ja);
                for &(b, jb) in row {
                    if a <= b {
                        entries.push((a as u32, b as u32));
                        vals.push(if a == b { ja * ja } else { ja * jb });
                    }
                }
            }
        }
        let signs = (0..nv + m).map(|i| if i < nv { 1 } else { -1 }).collect();
        let (mut sys, slots) = SymSystem::new(nv + m, &entries, signs, Ordering::Amd).unwrap();
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(&vals) {
            v[*s as usize] += x;
        }
        (sys, nv, m)
    }

    #[test]
    fn rows_after_their_variables_factor_without_replaced_pivots() {
        let (mut sys, nv, m) = full_form();
        assert!(sys.order_rows_after_variables(nv).unwrap());
        // Every row is eliminated after each variable it reads.
        let inv = sys.symbolic.perm().unwrap().arrays().1.to_vec();
        let (cp, ri) = (sys.pattern.col_ptr(), sys.pattern.row_idx());
        for r in nv..nv + m {
            for &i in &ri[cp[r]..cp[r + 1]] {
                if i < nv {
                    assert!(inv[r] > inv[i], "row {r} before variable {i}");
                }
            }
        }
        sys.factor().unwrap();
        assert!(sys.regularized_pivots().is_empty());
        // Its selected inverse is the inverse: the variables' diagonal and couplings against
        // one solve per column.
        let dim = nv + m;
        let pairs: Vec<(usize, usize)> =
            (0..nv).map(|i| (i, i)).chain([(5, 30), (0, 30)]).collect();
        let z = sys
            .selected_inverse(&pairs)
            .expect("a factor of the matrix itself");
        for (&(i, j), zij) in pairs.iter().zip(&z) {
            let zij = zij.expect("a pair on the pattern");
            let mut e = vec![0.0; dim];
            e[j] = 1.0;
            sys.solve(&mut e, 1).unwrap();
            assert!(
                (zij - e[i]).abs() <= 1e-12 * e[j].abs().max(1.0),
                "({i}, {j}): {zij} vs {}",
                e[i]
            );
        }
        // An entry added on the pattern counts; one off it is refused.
        assert!(sys.add_to_entry(0, 0, 1.0));
        assert!(!sys.add_to_entry(0, 1, 1.0));
    }
}
