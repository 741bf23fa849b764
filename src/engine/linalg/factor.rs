//! Numeric sign-regularised LDL^T factorisation, the LU fallback, and what the pivots say
//! (regularised and small pivots, condition estimates).

use std::sync::OnceLock;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::{LdltParams, LdltRegularization};
use faer::sparse::linalg::cholesky::{LdltRef, SymbolicCholeskyRaw};
use faer::sparse::linalg::solvers::Lu;
use faer::sparse::{SparseColMat, SparseColMatRef, Triplet};
use faer::{Conj, Mat, MatMut, Par, Side, Spec};

use super::simplicial::{Simplicial, ZeroPivot};
use super::split::Split;

use super::{
    Error, HAGER_ITERATIONS, REG_DELTA, REG_EPS, SINGLE_DELTA, SINGLE_EPS, SOLVE_PAR, SymSystem,
};

impl SymSystem {
    /// Number of regularised pivots at zero-diagonal indices.
    pub(super) fn regularized_zero_diagonal(&self, zero: &[bool]) -> usize {
        self.regularized_pivots()
            .into_iter()
            .filter(|&i| zero[i])
            .count()
    }

    /// Equilibrate and factor the current values; the first time, reorder with pivot pairs
    /// and factor again when the plain ordering breaks down or regularises too many pivots
    /// (see [`SymSystem::with_pivot_pairs`]).
    pub(crate) fn factor(&mut self) -> Result<(), Error> {
        let r = self.factor_numeric();
        if self.checked {
            return r;
        }
        self.checked = true;
        let Some(zero) = &self.zero_diagonal else {
            return r;
        };
        let repair = match &r {
            Err(_) => true,
            Ok(()) => self.regularized_zero_diagonal(zero) > 0,
        };
        if repair && self.pair_pivots()? {
            return self.factor_numeric();
        }
        r
    }

    pub(super) fn factor_numeric(&mut self) -> Result<(), Error> {
        self.numerics += 1;
        self.lu = OnceLock::new();
        self.factored = false;
        self.has_factor = false;
        self.use_double();
        self.equilibrate();
        let kept = self.simplicial.get_or_insert_with(|| {
            Simplicial::new(&self.pattern, &self.symbolic, &self.signs).map(Box::new)
        });
        if let Some(sim) = kept {
            sim.factor(
                &self.symbolic,
                &self.scaled,
                &mut self.l_vals,
                REG_DELTA,
                REG_EPS,
            )
            .map_err(|ZeroPivot(k)| {
                Error::Factorization(format!("numeric LDL^T: zero pivot at position {k}"))
            })?;
            self.factored = true;
            self.has_factor = true;
            self.stale = false;
            return Ok(());
        }
        let a = SparseColMatRef::new(self.pattern.as_ref(), &self.scaled);
        let reg = LdltRegularization {
            dynamic_regularization_signs: Some(&self.signs),
            dynamic_regularization_delta: REG_DELTA,
            dynamic_regularization_epsilon: REG_EPS,
        };
        let req = self
            .symbolic
            .factorize_numeric_ldlt_scratch::<f64>(self.par, Spec::<LdltParams, f64>::default());
        let (_, mem) = match self.factor_mem.take() {
            Some((r, m)) if r == req => self.factor_mem.insert((r, m)),
            _ => self.factor_mem.insert((req, MemBuffer::new(req))),
        };
        self.symbolic
            .factorize_numeric_ldlt(
                &mut self.l_vals,
                a,
                Side::Upper,
                reg,
                self.par,
                MemStack::new(mem),
                Spec::<LdltParams, f64>::default(),
            )
            .map_err(|e| Error::Factorization(format!("numeric LDL^T: {e:?}")))?;
        self.factored = true;
        self.has_factor = true;
        self.stale = false;
        Ok(())
    }

    /// Hold the factor in double precision from now on (`l_vals` allocated, `l32` released).
    pub(super) fn use_double(&mut self) {
        self.single = false;
        self.split_active = false;
        self.l32 = Vec::new();
        self.scaled32 = Vec::new();
        if self.l_vals.len() != self.symbolic.len_val() {
            self.l_vals = vec![0.0; self.symbolic.len_val()];
        }
    }

    /// Equilibrate and factor the current values in single precision, as a preconditioner of
    /// conjugate gradients on the double-precision system ([`SymSystem::solve_stale`]): about
    /// 0.6x the time of the double-precision factorisation and half its memory (the floor
    /// program, `benches/floor.rs`). Returns false, leaving no factor, when the factorisation
    /// breaks down or has to replace a pivot: a pivot below [`SINGLE_EPS`] of the equilibrated
    /// matrix (whose entries are at most 1), or of the wrong sign, is a direction the single
    /// precision cannot resolve (a datum defect, or a condition near `1 / f32::EPSILON`).
    /// The factor counts as stale: anything that needs an exact factor (statistics, selected
    /// inversion, covariances) refactors in double precision first.
    pub(crate) fn factor_single(&mut self) -> bool {
        self.numerics += 1;
        if let Some(ok) = self.factor_split() {
            return ok;
        }
        self.lu = OnceLock::new();
        self.factored = false;
        self.has_factor = false;
        self.equilibrate();
        // Release the double-precision factor: the two together would not fit the memory a
        // large grove allows.
        self.l_vals = Vec::new();
        self.single = true;
        if self.l32.len() != self.symbolic.len_val() {
            self.l32 = vec![0.0; self.symbolic.len_val()];
        }
        self.scaled32.clear();
        self.scaled32.extend(self.scaled.iter().map(|&v| v as f32));
        let a = SparseColMatRef::new(self.pattern.as_ref(), &self.scaled32);
        let reg = LdltRegularization {
            dynamic_regularization_signs: Some(&self.signs),
            dynamic_regularization_delta: SINGLE_DELTA,
            dynamic_regularization_epsilon: SINGLE_EPS,
        };
        let req = self
            .symbolic
            .factorize_numeric_ldlt_scratch::<f32>(self.par, Spec::<LdltParams, f32>::default());
        let (_, mem) = match self.factor_mem.take() {
            Some((r, m)) if r == req => self.factor_mem.insert((r, m)),
            _ => self.factor_mem.insert((req, MemBuffer::new(req))),
        };
        let ok = self
            .symbolic
            .factorize_numeric_ldlt(
                &mut self.l32,
                a,
                Side::Upper,
                reg,
                self.par,
                MemStack::new(mem),
                Spec::<LdltParams, f32>::default(),
            )
            .is_ok();
        let clean = ok
            && self
                .pivot_positions_of_layout()
                .into_iter()
                .all(|p| self.l32[p].abs() != SINGLE_DELTA && self.l32[p].is_finite());
        if clean {
            self.factored = true;
            self.has_factor = true;
            self.stale = true;
        }
        clean
    }

    /// [`SymSystem::factor_single`] on two threads, split at the top separator
    /// ([`super::split`]), for a positive definite system of at least `split_min_dim` rows on a
    /// machine with two cores or more: `None` when the split does not apply (the caller
    /// factors the whole matrix), else whether the factorisation succeeded.
    fn factor_split(&mut self) -> Option<bool> {
        if !self.split_applies() {
            return None;
        }
        if self.split.is_none() {
            let plan = Split::plan(&self.pattern, &self.symbolic).map(Box::new);
            self.split = Some(plan);
        }
        if !matches!(self.split, Some(Some(_))) {
            return None;
        }
        self.lu = OnceLock::new();
        self.factored = false;
        self.has_factor = false;
        self.equilibrate();
        self.l_vals = Vec::new();
        self.l32 = Vec::new();
        self.scaled32 = Vec::new();
        self.single = true;
        self.split_active = false;
        let Some(Some(split)) = self.split.as_mut() else {
            return None;
        };
        let ok = split.factor(&self.scaled);
        if ok {
            self.split_active = true;
            self.factored = true;
            self.has_factor = true;
            self.stale = true;
        }
        Some(ok)
    }

    /// Allow [`SymSystem::factor_single`] to split (the default) or not; when allowed and
    /// the system qualifies, plan the split now (its symbolic analyses) rather than in the
    /// first factorisation.
    pub(crate) fn set_split(&mut self, split: bool) {
        self.split_min_dim = if split {
            self.split_min_dim.min(super::split::SPLIT_MIN_DIM)
        } else {
            usize::MAX
        };
        if self.split_applies() && self.split.is_none() {
            let plan = Split::plan(&self.pattern, &self.symbolic).map(Box::new);
            self.split = Some(plan);
        }
    }

    /// Whether the split may be used: a positive definite system of at least
    /// `split_min_dim` rows, factored sequentially, on a machine with two cores or more.
    fn split_applies(&self) -> bool {
        let cores = std::thread::available_parallelism().map_or(1, usize::from);
        self.dim >= self.split_min_dim
            && cores >= 2
            && self.par == Par::Seq
            && self.signs.iter().all(|&s| s > 0)
    }

    /// The separator's dimension when the single-precision factor in use is split.
    pub(crate) fn split_separator(&self) -> Option<usize> {
        match &self.split {
            Some(Some(sp)) if self.split_active && self.has_factor => Some(sp.separator_len()),
            _ => None,
        }
    }

    /// Whether the factor is the single-precision one ([`SymSystem::factor_single`]).
    #[cfg(test)]
    pub(crate) fn is_single(&self) -> bool {
        self.has_factor && self.single
    }

    /// Keep the last factor for the current values (a modified-Newton step): the values are
    /// scaled with the last equilibration and [`SymSystem::solve_stale`] iterates on them with
    /// the old factor as preconditioner. Returns false (and changes nothing) when there is no earlier factor.
    pub(crate) fn refresh(&mut self) -> bool {
        if !self.has_factor {
            return false;
        }
        self.lu = OnceLock::new();
        self.apply_scale();
        self.factored = true;
        self.stale = true;
        true
    }

    /// Whether the factor is of earlier values (after [`SymSystem::refresh`]).
    pub(crate) fn is_stale(&self) -> bool {
        self.stale
    }

    /// Estimate of the 1-norm condition number of the equilibrated matrix (what the factor
    /// solves): `|K|_1` exactly, `|K^{-1}|_1` by Hager's estimator ([`HAGER_ITERATIONS`]
    /// iterations: three solves with the factor; a lower bound, usually within a factor 3).
    /// Infinite without a factor.
    pub(crate) fn condition_estimate(&self) -> f64 {
        let n = self.dim;
        if !self.factored || n == 0 {
            return f64::INFINITY;
        }
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let mut colsum = vec![0.0f64; n];
        for j in 0..n {
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let a = self.scaled[p].abs();
                colsum[j] += a;
                if i != j {
                    colsum[i] += a;
                }
            }
        }
        let knorm = colsum.iter().copied().fold(0.0, f64::max);
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, SOLVE_PAR));
        let mut x = vec![1.0 / n as f64; n];
        let mut est = 0.0f64;
        let mut last_j = usize::MAX;
        for it in 0..HAGER_ITERATIONS {
            let mut y = x.clone();
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut y, n, 1), &mut mem);
            let y1: f64 = y.iter().map(|v| v.abs()).sum();
            if !y1.is_finite() {
                return f64::INFINITY;
            }
            est = est.max(y1);
            if it + 1 == HAGER_ITERATIONS {
                break;
            }
            let mut z: Vec<f64> = y
                .iter()
                .map(|v| if *v >= 0.0 { 1.0 } else { -1.0 })
                .collect();
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), &mut mem);
            let (mut j, mut zmax) = (0, 0.0f64);
            for (i, v) in z.iter().enumerate() {
                if v.abs() > zmax {
                    zmax = v.abs();
                    j = i;
                }
            }
            let ztx: f64 = z.iter().zip(&x).map(|(a, b)| a * b).sum();
            if zmax <= ztx || j == last_j {
                break;
            }
            last_j = j;
            x.fill(0.0);
            x[j] = 1.0;
        }
        knorm * est
    }

    /// The pivots `D_kk` in elimination order (empty before a factorisation).
    pub(super) fn pivots(&self) -> Vec<f64> {
        self.pivot_positions()
            .into_iter()
            .map(|p| self.l_vals[p])
            .collect()
    }

    /// Where each pivot `D_kk` sits in the factor's values, in elimination order (empty before
    /// a factorisation).
    pub(super) fn pivot_positions(&self) -> Vec<usize> {
        if !self.factored || self.single {
            return Vec::new();
        }
        self.pivot_positions_of_layout()
    }

    /// Where each pivot sits in a factor's values, in elimination order.
    fn pivot_positions_of_layout(&self) -> Vec<usize> {
        let mut d = Vec::with_capacity(self.dim);
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(sym) => {
                let cp = sym.col_ptr();
                for k in 0..self.dim {
                    d.push(cp[k]);
                }
            }
            SymbolicCholeskyRaw::Supernodal(sym) => {
                let cp = sym.col_ptr_for_val();
                let begin = sym.supernode_begin();
                let end = sym.supernode_end();
                for sn in 0..sym.n_supernodes() {
                    let ncols = end[sn] - begin[sn];
                    let nrows = (cp[sn + 1] - cp[sn]) / ncols.max(1);
                    for j in 0..ncols {
                        d.push(cp[sn] + j * nrows + j);
                    }
                }
            }
        }
        d
    }

    /// Original indices of the pivots that were regularised or are at most `rel` times their
    /// diagonal entry in the equilibrated matrix.
    pub(crate) fn small_pivots(&self, rel: f64) -> Vec<usize> {
        let d = self.pivots();
        let fwd: Option<Vec<usize>> = self.symbolic.perm().map(|p| p.arrays().0.to_vec());
        let (cp, ri) = (self.pattern.col_ptr(), self.pattern.row_idx());
        (0..d.len())
            .filter_map(|k| {
                let orig = fwd.as_ref().map_or(k, |f| f[k]);
                if d[k].abs() == REG_DELTA {
                    return Some(orig);
                }
                let diag = (cp[orig]..cp[orig + 1])
                    .find(|&p| ri[p] == orig)
                    .map_or(0.0, |p| self.scaled[p]);
                (d[k].abs() <= rel * diag.abs()).then_some(orig)
            })
            .collect()
    }

    /// For each original index `i`: the Rayleigh quotient `|x^T K x| / (x^T x |K|_inf)` of
    /// `x = (L D L^T)^{-1} e_i` in the equilibrated matrix (one solve with the factor each).
    /// Inverse iteration from `e_i`: when `i`'s pivot is small, `x` is dominated by the
    /// direction the factorisation found nearly singular there, and the quotient says how
    /// singular `K` really is along it: round-off (~1e-16) for a null direction, at least
    /// `1 / cond` for a merely ill-conditioned one.
    pub(crate) fn pivot_rayleigh(&self, idx: &[usize]) -> Vec<f64> {
        let n = self.dim;
        if !self.factored || n == 0 {
            return vec![f64::NAN; idx.len()];
        }
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, SOLVE_PAR));
        let mut y = vec![0.0; n];
        idx.iter()
            .map(|&i| {
                let mut x = vec![0.0; n];
                x[i] = 1.0;
                self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut x, n, 1), &mut mem);
                self.matvec_scaled(&x, &mut y);
                let xx: f64 = x.iter().map(|v| v * v).sum();
                let xy: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
                (xy / xx).abs() / self.norm_inf
            })
            .collect()
    }

    /// [`SymSystem::condition_estimate`] with the variables of the regularised pivots held
    /// fixed (their `D^{-1}` entries taken as 0 for the estimate only): the conditioning of
    /// what the factorisation determines. On a positive semi-definite matrix (the normal form)
    /// the regularised pivots are its singular directions, whose `1 / REG_DELTA` would
    /// otherwise dominate the estimate. Equal to the plain estimate when no pivot was
    /// regularised; the factor is unchanged afterwards.
    pub(crate) fn condition_estimate_fixing_regularized(&mut self) -> f64 {
        let held: Vec<(usize, f64)> = self
            .pivot_positions()
            .into_iter()
            .map(|p| (p, self.l_vals[p]))
            .filter(|(_, d)| d.abs() == REG_DELTA)
            .collect();
        for &(p, _) in &held {
            self.l_vals[p] = f64::INFINITY;
        }
        let c = self.condition_estimate();
        for &(p, d) in &held {
            self.l_vals[p] = d;
        }
        c
    }

    /// Original indices of the pivots the factorisation had to regularise (their D entry is
    /// exactly `+-REG_DELTA`): for the multiplier rows, constraints dependent on earlier ones
    /// in the elimination order.
    pub(crate) fn regularized_pivots(&self) -> Vec<usize> {
        let d = self.pivots();
        let fwd: Option<Vec<usize>> = self.symbolic.perm().map(|p| p.arrays().0.to_vec());
        d.iter()
            .enumerate()
            .filter(|(_, v)| v.abs() == REG_DELTA)
            .map(|(k, _)| fwd.as_ref().map_or(k, |f| f[k]))
            .collect()
    }

    /// `x <- (L D L^T)^{-1} x` with the factor, in its precision (a single-precision factor
    /// solves a rounded copy of `x`).
    pub(super) fn ldlt_solve(&self, mut x: MatMut<'_, f64>, mem: &mut MemBuffer) {
        if self.split_active
            && let Some(Some(sp)) = &self.split
        {
            let mut col = vec![0.0; x.nrows()];
            for j in 0..x.ncols() {
                for (i, c) in col.iter_mut().enumerate() {
                    *c = x[(i, j)];
                }
                sp.solve(&mut col);
                for (i, c) in col.iter().enumerate() {
                    x[(i, j)] = *c;
                }
            }
            return;
        }
        if self.single {
            let (n, k) = (x.nrows(), x.ncols());
            let mut y = Mat::<f32>::from_fn(n, k, |i, j| x[(i, j)] as f32);
            LdltRef::new(&self.symbolic, &self.l32).solve_in_place_with_conj(
                Conj::No,
                y.as_mut(),
                SOLVE_PAR,
                MemStack::new(mem),
            );
            for j in 0..k {
                for i in 0..n {
                    x[(i, j)] = f64::from(y[(i, j)]);
                }
            }
            return;
        }
        let ldlt = LdltRef::new(&self.symbolic, &self.l_vals);
        ldlt.solve_in_place_with_conj(Conj::No, x, SOLVE_PAR, MemStack::new(mem));
    }

    pub(super) fn lu(&self) -> Option<&Lu<usize, f64>> {
        self.lu
            .get_or_init(|| {
                let cp = self.pattern.col_ptr();
                let ri = self.pattern.row_idx();
                let mut t = Vec::with_capacity(2 * self.scaled.len());
                for j in 0..self.dim {
                    for p in cp[j]..cp[j + 1] {
                        let i = ri[p];
                        t.push(Triplet::new(i, j, self.scaled[p]));
                        if i != j {
                            t.push(Triplet::new(j, i, self.scaled[p]));
                        }
                    }
                }
                let full =
                    SparseColMat::<usize, f64>::try_new_from_triplets(self.dim, self.dim, &t)
                        .ok()?;
                full.sp_lu().ok()
            })
            .as_ref()
    }
}
