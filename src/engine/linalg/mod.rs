//! The only module that speaks faer: a symmetric quasi-definite sparse system with a fixed
//! pattern, and the dense LU of the reduced corridor path. By job:
//!
//! * `ordering.rs`: fill-reducing orderings, pivot pairs, the pattern, symbolic analysis;
//! * `factor.rs`: sign-regularised sparse LDL^T (numeric, per call), the LU fallback, pivots
//!   and condition estimates;
//! * `simplicial.rs`: the simplicial numeric LDL^T with its permutation and row patterns kept;
//! * `solve.rs`: iterative refinement against the unregularised matrix, blocked solves,
//!   preconditioned CG with a stale factor, GMRES;
//! * `selinv.rs`: selected inversion (entries of `K^{-1}` on the factor's pattern);
//! * `scaling.rs`: symmetric Ruiz equilibration;
//! * `dense.rs`: dense LU with partial pivoting.
//!
//! The matrix is stored as its upper triangle in compressed columns. The caller assembles
//! values through "contribution slots": [`SymSystem::new`] takes the list of `(row, col)`
//! positions (duplicates allowed, summed) in a fixed order and returns, for each, the index of
//! its nonzero in [`SymSystem::values_mut`].

mod dense;
mod factor;
mod ordering;
mod scaling;
mod selinv;
mod simplicial;
mod solve;
mod split;

use std::sync::OnceLock;

use faer::Par;
use faer::dyn_stack::{MemBuffer, StackReq};
use faer::sparse::SymbolicSparseColMat;
use faer::sparse::linalg::cholesky::SymbolicCholesky;
use faer::sparse::linalg::solvers::Lu;

pub(crate) use dense::DenseLu;
pub(crate) use ordering::Ordering;
use ordering::{
    amd_ordering, analyse, compress, is_banded, nested_dissection, paired_ordering,
    structurally_zero_pivot,
};

use super::Error;

/// Dynamic regularisation: pivots of the equilibrated matrix with the wrong sign or smaller
/// than `REG_EPS` in magnitude are replaced by `+-REG_DELTA`.
const REG_DELTA: f64 = 1e-8;
const REG_EPS: f64 = 1e-11;
/// The single-precision factorisation ([`SymSystem::factor_single`]) replaces pivots of the
/// equilibrated matrix below `SINGLE_EPS` in magnitude (or of the wrong sign) by
/// `+-SINGLE_DELTA`, and such a factor is not used. `SINGLE_EPS` is about 100 times the
/// round-off of an f32 pivot (`f32::EPSILON` = 1.2e-7), so that a singular direction cannot
/// pass for a pivot; `SINGLE_DELTA` is odd so that no genuine pivot equals it.
const SINGLE_EPS: f32 = 1e-5;
const SINGLE_DELTA: f32 = 0.826_171_9;
/// Iterative refinement: at most this many correction solves before falling back to LU.
const MAX_REFINE: usize = 10;
/// Refinement target: `|r|_inf <= REFINE_TOL * (|b|_inf + |K|_inf |x|_inf)`.
const REFINE_TOL: f64 = 1e-14;
/// Triangular solves run sequentially: they are memory-bound, and faer's parallel solve spent
/// a quarter of its time waking and parking threads on the grove's many small supernodes.
/// The numeric factorisation is sequential too unless asked otherwise
/// ([`SymSystem::set_parallel`]).
const SOLVE_PAR: Par = Par::Seq;

/// Iterations of Hager's condition estimator (each two solves, the last one). After two, the
/// estimate was within 0.3 % of the fifth on the 100 x 100 and 300 x 300 groves' normal
/// matrices and within a factor 4 on the 10^5-row chain's (1.3e17 vs 5.3e17, both far above
/// the normal form's limit); each further iteration costs two solves (2.6 s at 1000 x 1000).
const HAGER_ITERATIONS: usize = 2;

/// Solves with a stale factor (modified Newton): at most this many CG steps (or refinement
/// corrections outside [`SymSystem::solve_stale`]).
const STALE_REFINE: usize = 12;
/// Accept a refined solution that misses `REFINE_TOL` if it is within this (else use LU).
const ACCEPT_TOL: f64 = 1e-10;
/// GMRES (after stalled refinement): Krylov dimension and restarts.
const GMRES_DIM: usize = 40;
const GMRES_RESTARTS: usize = 3;

/// What happened in one solve.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct SolveInfo {
    /// Correction solves taken.
    pub(crate) refinements: usize,
    /// Whether the LU fallback was used.
    pub(crate) used_lu: bool,
    /// Final scaled relative residual.
    pub(crate) residual: f64,
}

/// A symmetric sparse system `K x = b` with a fixed pattern.
pub(crate) struct SymSystem {
    dim: usize,
    pattern: SymbolicSparseColMat<usize>,
    symbolic: SymbolicCholesky<usize>,
    signs: Vec<i8>,
    /// Values of K as assembled (upper triangle).
    values: Vec<f64>,
    /// Equilibration: the factored matrix is `D K D`.
    scale: Vec<f64>,
    /// `scale` holds an equilibration of earlier values (see [`SymSystem::equilibrate`]).
    equilibrated: bool,
    scaled: Vec<f64>,
    /// The factor's values: `l_vals` in double precision, or `l32` in single precision (see
    /// [`SymSystem::factor_single`]); the one not in use is released.
    l_vals: Vec<f64>,
    l32: Vec<f32>,
    /// The equilibrated values in single precision (input of the single-precision factor).
    scaled32: Vec<f32>,
    /// The factor is `l32`: an approximate factor, a preconditioner only.
    single: bool,
    /// The numeric factorisation's scratch, kept for the next one while its requirement
    /// (symbolic analysis, parallelism) is unchanged: a fresh one is faulted in page by page
    /// on every factorisation (0.4 GB on the 1000 x 1000 grove).
    factor_mem: Option<(StackReq, MemBuffer)>,
    /// A simplicial factor's permutation and row patterns ([`simplicial`]), kept from the
    /// first double-precision factorisation of an analysis (`None` inside when the factor
    /// is supernodal).
    simplicial: Option<Option<Box<simplicial::Simplicial>>>,
    norm_inf: f64,
    factored: bool,
    /// `l_vals` holds a factor of some earlier values (see [`SymSystem::refresh`]).
    has_factor: bool,
    /// The factor is of earlier values than the current ones.
    stale: bool,
    lu: OnceLock<Option<Lu<usize, f64>>>,
    par: Par,
    ordering: Ordering,
    /// Structurally zero diagonal entries (for pivot pairing).
    zero_diagonal: Option<Vec<bool>>,
    /// Reordered with pivot pairs; the first factorisation was checked for them.
    paired: bool,
    checked: bool,
    /// The single-precision factor split at the top separator across two threads
    /// ([`split`]): planned at the first single-precision factorisation (`None` inside when
    /// the matrix does not split), in use while `split_active`.
    split: Option<Option<Box<split::Split>>>,
    split_active: bool,
    /// Smallest dimension for the split.
    split_min_dim: usize,
    /// Symbolic analyses and numeric factorisations (both precisions) run so far.
    analyses: usize,
    numerics: usize,
}

impl SymSystem {
    /// Build the pattern from `(row, col)` contributions (each with `row <= col`, < dim) and run
    /// the symbolic analysis. Returns the system and the slot of every contribution.
    pub(crate) fn new(
        dim: usize,
        entries: &[(u32, u32)],
        signs: Vec<i8>,
        ordering: Ordering,
    ) -> Result<(Self, Vec<u32>), Error> {
        Self::with_pivot_pairs(dim, entries, signs, ordering, None)
    }

    /// [`SymSystem::new`] for an indefinite system some of whose diagonal entries are zero by
    /// structure (`zero_diagonal[i]`): the free variables of the reduced KKT form, the
    /// multiplier rows of the full one. A 1x1 pivot on such an entry, taken before the entries
    /// that make it nonzero, is regularised to `+-REG_DELTA`, and every such pivot perturbs the
    /// factor. On the lifted corridor (N = 1000) the full form's plain AMD ordering regularised
    /// 10 000 pivots per factorisation, iterative refinement stalled and each solve took about
    /// 17 GMRES steps; the reduced form broke down altogether (the regularised pivots cascaded
    /// to an infinite one).
    ///
    /// When the plain ordering eliminates a zero-diagonal index before all of its neighbours
    /// (its pivot is structurally zero: every factorisation would regularise it), the pivot
    /// pairs are ordered at once, before any symbolic analysis or factorisation in the plain
    /// one. Otherwise, when the first factorisation with the plain ordering breaks down or
    /// regularises a zero-diagonal pivot, the system is reordered once (see
    /// [`paired_ordering`]): each
    /// zero-diagonal index is matched with a neighbour whose diagonal is not zero, and the pair
    /// is ordered as one node and eliminated as a unit, the partner first. The zero diagonal
    /// has then received `-a^2 / d` from the partner's pivot `d`: the 2x2 pivot
    /// `[[d, a], [a, 0]]` of saddle-point factorisations, in 1x1 steps. Even a few regularised
    /// pivots poison the factor: the 10^6-row chain's reduced form had 2, its solves took 28
    /// GMRES steps and the third factorisation broke down. Pairing costs fill, so a plain
    /// ordering that regularises nothing is kept (the 10^5-row chain's reduced form factors
    /// 40 % larger paired).
    pub(crate) fn with_pivot_pairs(
        dim: usize,
        entries: &[(u32, u32)],
        signs: Vec<i8>,
        ordering: Ordering,
        zero_diagonal: Option<&[bool]>,
    ) -> Result<(Self, Vec<u32>), Error> {
        Self::build(dim, entries, signs, ordering, zero_diagonal, None)
    }

    /// [`SymSystem::new`] (`fwd` `None`) or in the caller's elimination order `fwd` (`fwd[k]`
    /// is the index eliminated k-th, a permutation of `0..dim`), on a pattern the caller
    /// compressed already: `col_ptr` and `row_idx` of the upper triangle (rows strictly
    /// ascending within each column, every diagonal entry present), e.g. the normal matrix's,
    /// built from its row groups without listing each group's contributions
    /// ([`crate::engine::normal`]).
    pub(crate) fn with_pattern(
        dim: usize,
        (col_ptr, row_idx): (Vec<usize>, Vec<usize>),
        signs: Vec<i8>,
        ordering: Ordering,
        fwd: Option<Vec<usize>>,
    ) -> Result<Self, Error> {
        let given = match fwd {
            Some(fwd) => {
                let inv = inverse_order(dim, &fwd)?;
                Some((fwd, inv))
            }
            None => None,
        };
        let ok = col_ptr.len() == dim + 1
            && col_ptr[dim] == row_idx.len()
            && (0..dim).all(|j| {
                let col = &row_idx[col_ptr[j]..col_ptr[j + 1]];
                col.last() == Some(&j) && col.windows(2).all(|w| w[0] < w[1])
            });
        if !ok {
            return Err(Error::Factorization(
                "compressed pattern: rows not ascending, out of range or a diagonal missing".into(),
            ));
        }
        Self::build_compressed(dim, col_ptr, row_idx, signs, ordering, None, given)
    }

    fn build(
        dim: usize,
        entries: &[(u32, u32)],
        signs: Vec<i8>,
        ordering: Ordering,
        zero_diagonal: Option<&[bool]>,
        given: Option<(Vec<usize>, Vec<usize>)>,
    ) -> Result<(Self, Vec<u32>), Error> {
        let (col_ptr, row_idx, slots) = compress(dim, entries);
        let sys =
            Self::build_compressed(dim, col_ptr, row_idx, signs, ordering, zero_diagonal, given)?;
        Ok((sys, slots))
    }

    fn build_compressed(
        dim: usize,
        col_ptr: Vec<usize>,
        row_idx: Vec<usize>,
        signs: Vec<i8>,
        ordering: Ordering,
        zero_diagonal: Option<&[bool]>,
        given: Option<(Vec<usize>, Vec<usize>)>,
    ) -> Result<Self, Error> {
        let nd = match ordering {
            _ if given.is_some() => given,
            Ordering::NestedDissection if !is_banded(&col_ptr, &row_idx) => {
                nested_dissection(dim, &col_ptr, &row_idx)
            }
            Ordering::NestedDissection => None,
            Ordering::Amd => None,
        };
        let mut paired = false;
        let nd = match zero_diagonal {
            Some(zero) => {
                let plain = nd.or_else(|| amd_ordering(dim, &col_ptr, &row_idx));
                match plain {
                    Some(o) if structurally_zero_pivot(&col_ptr, &row_idx, zero, &o.1) => {
                        paired = true;
                        paired_ordering(dim, &col_ptr, &row_idx, zero, ordering).or(Some(o))
                    }
                    other => other,
                }
            }
            None => nd,
        };
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::<usize>::new_checked(dim, dim, col_ptr, None, row_idx);
        let symbolic = analyse(&pattern, nd.as_ref())?;
        Ok(Self {
            dim,
            pattern,
            symbolic,
            signs,
            values: vec![0.0; nnz],
            scale: vec![1.0; dim],
            equilibrated: false,
            scaled: vec![0.0; nnz],
            l_vals: Vec::new(),
            l32: Vec::new(),
            scaled32: Vec::new(),
            single: false,
            factor_mem: None,
            simplicial: None,
            norm_inf: 0.0,
            factored: false,
            has_factor: false,
            stale: false,
            lu: OnceLock::new(),
            par: Par::Seq,
            ordering,
            zero_diagonal: zero_diagonal.map(<[bool]>::to_vec),
            paired,
            checked: false,
            split: None,
            split_active: false,
            split_min_dim: split::SPLIT_MIN_DIM,
            analyses: 1,
            numerics: 0,
        })
    }

    /// Run the numeric factorisation with faer's global parallelism (rayon) instead of
    /// sequentially (the default; see [`crate::engine::Settings::parallel_factorization`]).
    pub(crate) fn set_parallel(&mut self, parallel: bool) {
        self.par = if parallel {
            faer::get_global_parallelism()
        } else {
            Par::Seq
        };
    }

    /// Dimension.
    pub(crate) fn dim(&self) -> usize {
        self.dim
    }

    /// Number of stored (upper-triangle) nonzeros of K.
    pub(crate) fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Number of stored nonzeros of the factor L.
    pub(crate) fn factor_nnz(&self) -> usize {
        self.symbolic.len_val()
    }

    /// Symbolic analyses (the first one and any reordering with pivot pairs) and numeric
    /// factorisations (both precisions) of this system so far.
    pub(crate) fn counts(&self) -> (usize, usize) {
        (self.analyses, self.numerics)
    }

    /// Values to assemble into (indexed by slot). Invalidates the factorisation.
    pub(crate) fn values_mut(&mut self) -> &mut [f64] {
        self.factored = false;
        &mut self.values
    }
}

impl SymSystem {
    /// The assembled values as `(row, col, value)` with `row <= col` (upper triangle, every
    /// stored entry, explicit zeros included), column by column.
    pub(crate) fn upper_entries(&self) -> Vec<(usize, usize, f64)> {
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let mut out = Vec::with_capacity(self.values.len());
        for j in 0..self.dim {
            for p in cp[j]..cp[j + 1] {
                out.push((ri[p], j, self.values[p]));
            }
        }
        out
    }
}

#[cfg(test)]
impl SymSystem {
    /// Dense symmetric matrix of the assembled values (tests).
    pub(crate) fn to_dense(&self) -> Vec<Vec<f64>> {
        let mut d = vec![vec![0.0; self.dim]; self.dim];
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        for j in 0..self.dim {
            for p in cp[j]..cp[j + 1] {
                d[ri[p]][j] = self.values[p];
                d[j][ri[p]] = self.values[p];
            }
        }
        d
    }
}

/// The inverse of the elimination order `fwd` (a permutation of `0..dim`, `fwd[k]` eliminated
/// k-th), or an error naming its first bad entry.
fn inverse_order(dim: usize, fwd: &[usize]) -> Result<Vec<usize>, Error> {
    let mut inv = vec![usize::MAX; dim];
    for (k, &o) in fwd.iter().enumerate() {
        match inv.get_mut(o) {
            Some(slot) if *slot == usize::MAX => *slot = k,
            _ => {
                return Err(Error::Factorization(format!(
                    "elimination order: entry {k} ({o}) is out of range or repeated"
                )));
            }
        }
    }
    if fwd.len() != dim {
        return Err(Error::Factorization(format!(
            "elimination order has {} entries for a system of dimension {dim}",
            fwd.len()
        )));
    }
    Ok(inv)
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;

    #[test]
    fn quasi_definite_solve_matches_dense() {
        // [[2, 0, 1], [0, 0, 1], [1, 1, -0]] : x = K^-1 b.
        let entries = [(0u32, 0u32), (1, 1), (2, 2), (0, 2), (1, 2), (0, 0)];
        let (mut sys, slots) = SymSystem::new(3, &entries, vec![1, 1, -1], Ordering::Amd).unwrap();
        let vals = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(vals) {
            v[*s as usize] += x;
        }
        sys.factor().unwrap();
        let mut b = vec![1.0, 2.0, 3.0];
        let info = sys.solve(&mut b, 1).unwrap();
        let mut kx = vec![0.0; 3];
        sys.matvec(&b, &mut kx);
        for (a, e) in kx.iter().zip([1.0, 2.0, 3.0]) {
            assert!((a - e).abs() < 1e-12, "{kx:?} {info:?}");
        }
    }

    /// 5-point Laplacian plus identity on an `n x n` grid, with the exact solution of `K x = b`
    /// for `x_i = sin(i)`.
    fn grid(n: usize, ordering: Ordering) -> (SymSystem, Vec<f64>, Vec<f64>) {
        let dim = n * n;
        let mut entries = Vec::new();
        let mut vals = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let k = (j * n + i) as u32;
                entries.push((k, k));
                vals.push(5.0);
                if i + 1 < n {
                    entries.push((k, k + 1));
                    vals.push(-1.0);
                }
                if j + 1 < n {
                    entries.push((k, k + n as u32));
                    vals.push(-1.0);
                }
            }
        }
        let (mut sys, slots) = SymSystem::new(dim, &entries, vec![1; dim], ordering).unwrap();
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(&vals) {
            v[*s as usize] += x;
        }
        let x: Vec<f64> = (0..dim).map(|i| (i as f64).sin()).collect();
        let mut b = vec![0.0; dim];
        sys.matvec(&x, &mut b);
        (sys, x, b)
    }

    /// The grid's Laplacian without its identity (a free membrane: singular, its translation
    /// a null direction): each diagonal entry of the `n x n` grid of [`grid`] set to its
    /// number of neighbours.
    fn free_membrane(sys: &mut SymSystem, n: usize) {
        let dim = n * n;
        let cp = sys.pattern.col_ptr().to_vec();
        let ri = sys.pattern.row_idx().to_vec();
        let v = sys.values_mut();
        for j in 0..dim {
            if let Some(p) = (cp[j]..cp[j + 1]).find(|&p| ri[p] == j) {
                let neighbours = [j % n > 0, j % n + 1 < n, j >= n, j + n < dim];
                v[p] = neighbours.iter().filter(|&&b| b).count() as f64;
            }
        }
    }

    #[test]
    fn stale_factor_preconditions_cg_on_new_values_and_refuses_indefinite_ones() {
        let n = 30;
        let (mut sys, x0, b0) = grid(n, Ordering::Amd);
        sys.factor().unwrap();
        let dim = n * n;
        // The factor of the very values: its first solve is accurate already, no CG step.
        assert!(sys.refresh());
        let mut y = b0.clone();
        let info = sys.solve_stale(&mut y, 1e-12).unwrap();
        assert_eq!(info.refinements, 0, "{info:?}");
        assert!(y.iter().zip(&x0).all(|(a, e)| (a - e).abs() < 1e-10));
        // New values, as after a Newton step: the diagonal 5 % larger, the couplings 3 % smaller.
        let old: Vec<f64> = sys.values.clone();
        let cp = sys.pattern.col_ptr().to_vec();
        let ri = sys.pattern.row_idx().to_vec();
        let set = |sys: &mut SymSystem, diag: f64, off: f64| {
            let v = sys.values_mut();
            for j in 0..dim {
                for p in cp[j]..cp[j + 1] {
                    v[p] = old[p] * if ri[p] == j { diag } else { off };
                }
            }
        };
        set(&mut sys, 1.05, 0.97);
        assert!(sys.refresh() && sys.is_stale());
        let x: Vec<f64> = (0..dim).map(|i| (0.3 * i as f64).cos()).collect();
        let mut b = vec![0.0; dim];
        sys.matvec(&x, &mut b);
        let info = sys.solve_stale(&mut b, 1e-12).unwrap();
        assert!(info.residual <= 1e-12 && info.refinements <= STALE_REFINE);
        let err = b
            .iter()
            .zip(&x)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(
            err < 1e-9,
            "error {err:e} after {} CG steps",
            info.refinements
        );
        // An indefinite matrix (diagonal flipped): CG must not report success.
        set(&mut sys, -1.0, 1.0);
        assert!(sys.refresh());
        let mut b2 = vec![1.0; dim];
        assert!(sys.solve_stale(&mut b2, 1e-12).is_err());
    }

    #[test]
    fn single_precision_factor_preconditions_cg_to_round_off_and_refuses_singular_matrices() {
        let n = 30;
        let (mut sys, x, b) = grid(n, Ordering::Amd);
        assert!(sys.factor_single());
        assert!(sys.is_single() && sys.is_stale());
        // Nothing that needs an exact factor reads it.
        assert!(sys.regularized_pivots().is_empty());
        assert!(sys.selected_inverse(&[(0, 0)]).is_none());
        let mut y = b.clone();
        let info = sys.solve_stale(&mut y, 1e-14).unwrap();
        assert!(info.residual <= 1e-14, "{info:?}");
        assert!(
            (1..=STALE_REFINE).contains(&info.refinements),
            "{} CG steps",
            info.refinements
        );
        let err = y
            .iter()
            .zip(&x)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-12, "error {err:e}");
        // A double-precision factorisation takes over, and releases the single one.
        sys.factor().unwrap();
        assert!(!sys.is_single() && !sys.is_stale());
        assert!(sys.l32.is_empty());
        // The Laplacian without its identity (a free membrane): singular, its translation
        // a null direction. The single-precision factor refuses it instead of passing a pivot
        // of round-off for a genuine one.
        free_membrane(&mut sys, n);
        assert!(!sys.factor_single());
        assert!(!sys.is_single());
    }

    #[test]
    fn split_single_factor_matches_the_whole_one_and_preconditions_cg_to_round_off() {
        // Large enough for a supernodal factor (a 70 x 70 grid's is simplicial).
        let n = 150;
        let (mut whole, x, b) = grid(n, Ordering::NestedDissection);
        let (mut sys, _, _) = grid(n, Ordering::NestedDissection);
        sys.split_min_dim = 0;
        whole.split_min_dim = usize::MAX;
        assert!(whole.factor_single() && whole.split_separator().is_none());
        assert!(sys.factor_single());
        let ns = sys
            .split_separator()
            .expect("a nested-dissection grid splits");
        // A separator of the grid: one grid line, give or take the ordering's choice.
        assert!((n / 2..=3 * n).contains(&ns), "separator of {ns} columns");
        // The split preconditioner applies the same factor (to single precision).
        let dim = n * n;
        let mut mem = MemBuffer::new(StackReq::empty());
        let (mut p, mut q) = (b.clone(), b.clone());
        sys.ldlt_solve(
            faer::MatMut::from_column_major_slice_mut(&mut p, dim, 1),
            &mut mem,
        );
        let mut mem = MemBuffer::new(whole.symbolic.solve_in_place_scratch::<f64>(1, SOLVE_PAR));
        whole.ldlt_solve(
            faer::MatMut::from_column_major_slice_mut(&mut q, dim, 1),
            &mut mem,
        );
        let scale = inf_norm(&q);
        let diff = p
            .iter()
            .zip(&q)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(
            diff <= 1e-5 * scale,
            "split vs whole preconditioner: {diff:e} of {scale:e}"
        );
        // CG with it reaches round-off.
        let mut y = b.clone();
        let info = sys.solve_stale(&mut y, 1e-14).unwrap();
        assert!(
            info.residual <= 1e-14 && info.refinements <= STALE_REFINE,
            "{info:?}"
        );
        let err = y
            .iter()
            .zip(&x)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-12, "error {err:e}");
        // An exact factorisation takes over and the split is no longer in use.
        sys.factor().unwrap();
        assert!(sys.split_separator().is_none() && !sys.is_single());
        // The free membrane (singular: its f32 pivots say so only up to the grid's
        // condition, about 2e3 here), and the matrix with one diagonal entry negative in
        // the first half (indefinite): the split decides as the whole factor does, and
        // refuses the indefinite one.
        free_membrane(&mut sys, n);
        free_membrane(&mut whole, n);
        assert_eq!(sys.factor_single(), whole.factor_single());
        let first = {
            let Some(Some(sp)) = &sys.split else {
                unreachable!()
            };
            sp.first_own()
        };
        for m in [&mut sys, &mut whole] {
            let cp = m.pattern.col_ptr().to_vec();
            let ri = m.pattern.row_idx().to_vec();
            let p = (cp[first]..cp[first + 1])
                .find(|&p| ri[p] == first)
                .unwrap();
            m.values_mut()[p] = -4.0;
        }
        assert!(!whole.factor_single());
        assert!(!sys.factor_single());
        assert!(sys.split_separator().is_none());
    }

    /// Reduced-form-like saddle point: `n` free variables (zero diagonal) and `n + 1` rows,
    /// row 0 reading free 0 and row k reading frees k - 1 and k (row n reads free n - 1 only),
    /// with `-Q` on the row block. Nonsingular: `J` has full column rank.
    fn saddle(n: usize, pairs: bool) -> (SymSystem, Vec<bool>) {
        let dim = 2 * n + 1;
        let mut entries: Vec<(u32, u32)> = (0..dim as u32).map(|i| (i, i)).collect();
        let mut vals = vec![0.0; dim];
        for k in 0..=n {
            vals[n + k] = -1.0;
        }
        // Consecutive rows share a measured variable: Q is tridiagonal (and positive
        // definite), so rows have more neighbours than free variables and a minimum-degree
        // ordering takes the free variables first.
        for k in 0..n {
            entries.push(((n + k) as u32, (n + k + 1) as u32));
            vals.push(-0.3);
        }
        for k in 0..=n {
            let row = (n + k) as u32;
            for f in [k.wrapping_sub(1), k] {
                if f < n {
                    entries.push((f as u32, row));
                    vals.push(1.0 + 0.1 * (f + k) as f64);
                }
            }
        }
        let zero: Vec<bool> = (0..dim).map(|i| i < n).collect();
        let signs: Vec<i8> = (0..dim).map(|i| if i < n { 1 } else { -1 }).collect();
        let (mut sys, slots) = SymSystem::with_pivot_pairs(
            dim,
            &entries,
            signs,
            Ordering::Amd,
            pairs.then_some(zero.as_slice()),
        )
        .unwrap();
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(&vals) {
            v[*s as usize] += x;
        }
        (sys, zero)
    }

    #[test]
    fn pivot_pairs_keep_zero_diagonal_pivots_from_regularisation() {
        let n = 200;
        // The plain ordering eliminates free variables before their rows.
        let (mut plain, zero) = saddle(n, false);
        plain.factor().unwrap();
        assert!(plain.regularized_zero_diagonal(&zero) > 0);
        // With the mask, the first factorisation notices and reorders with pivot pairs.
        let (mut sys, zero) = saddle(n, true);
        sys.factor().unwrap();
        assert!(!sys.can_pair(), "the system was not reordered");
        assert_eq!(sys.regularized_zero_diagonal(&zero), 0);
        let dim = 2 * n + 1;
        let x: Vec<f64> = (0..dim).map(|i| (0.7 * i as f64).sin()).collect();
        let mut b = vec![0.0; dim];
        sys.matvec(&x, &mut b);
        let info = sys.solve(&mut b, 1).unwrap();
        let err = b
            .iter()
            .zip(&x)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-10, "error {err:e}");
        assert!(info.refinements <= 2 && !info.used_lu, "{info:?}");
    }

    /// SPD system like a grove's normal matrix: an `n x n` grid of nodes with 2 unknowns each,
    /// every unknown coupled to those of the nodes in its 3 x 3 neighbourhood.
    fn block_grid(n: usize, ordering: Ordering) -> SymSystem {
        let dim = 2 * n * n;
        let mut entries = Vec::new();
        let mut vals = Vec::new();
        for a in 0..dim {
            let (node, ca) = (a / 2, a % 2);
            let (ia, ja) = (node % n, node / n);
            // Neighbours lie within one grid row (2n + 3 unknowns) ahead.
            for b in a..dim.min(a + 2 * n + 4) {
                let (nb, cb) = (b / 2, b % 2);
                let (ib, jb) = (nb % n, nb / n);
                if ib.abs_diff(ia) <= 1 && jb.abs_diff(ja) <= 1 {
                    entries.push((a as u32, b as u32));
                    vals.push(if a == b {
                        20.0 + (a % 7) as f64
                    } else {
                        -0.5 - 0.1 * (ca + cb) as f64
                    });
                }
            }
        }
        let (mut sys, slots) = SymSystem::new(dim, &entries, vec![1; dim], ordering).unwrap();
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(&vals) {
            v[*s as usize] += x;
        }
        sys
    }

    #[test]
    fn selected_inverse_matches_solves_for_unit_columns() {
        // A small system (simplicial factor) and a grove-like one (supernodal).
        for (n, ordering) in [(6, Ordering::Amd), (70, Ordering::NestedDissection)] {
            let mut sys = block_grid(n, ordering);
            sys.factor().unwrap();
            let supernodal = matches!(sys.symbolic.raw(), SymbolicCholeskyRaw::Supernodal(_));
            assert_eq!(supernodal, n == 70, "layout of the {n} x {n} grid");
            let dim = 2 * n * n;
            let mut pairs = Vec::new();
            for c in (0..dim).step_by(dim / 23) {
                // A node's two unknowns and its neighbour along the row: all on the pattern.
                let c = c & !1;
                pairs.extend([(c, c), (c + 1, c), (c, c + 1), (c + 1, c + 1)]);
                if c + 2 < dim {
                    pairs.push((c, c + 2));
                }
            }
            let z = sys
                .selected_inverse(&pairs)
                .expect("a fresh, unregularised factor");
            for (&(i, j), zij) in pairs.iter().zip(&z) {
                let zij = zij.expect("a pair on the pattern");
                let mut e = vec![0.0; dim];
                e[j] = 1.0;
                sys.solve(&mut e, 1).unwrap();
                assert!(
                    (zij - e[i]).abs() < 1e-12 * e[j].abs(),
                    "({i}, {j}): {zij} vs {}",
                    e[i]
                );
            }
        }
    }

    #[test]
    fn nested_dissection_orders_a_grid_with_less_fill_than_amd() {
        let n = 100;
        let (mut amd, _, _) = grid(n, Ordering::Amd);
        let (mut nd, x, mut b) = grid(n, Ordering::NestedDissection);
        amd.factor().unwrap();
        nd.factor().unwrap();
        assert!(
            nd.factor_nnz() < amd.factor_nnz(),
            "nested dissection {} vs AMD {}",
            nd.factor_nnz(),
            amd.factor_nnz()
        );
        nd.solve(&mut b, 1).unwrap();
        for (u, v) in b.iter().zip(&x) {
            assert!((u - v).abs() < 1e-12);
        }
    }

    /// Upper-triangle CSC pattern of a symmetric matrix from `(row, col)` pairs (row <= col).
    fn pattern(dim: usize, entries: &[(u32, u32)]) -> (Vec<usize>, Vec<usize>) {
        let (col_ptr, row_idx, _) = compress(dim, entries);
        (col_ptr, row_idx)
    }

    #[test]
    fn chains_are_banded_and_grids_are_not() {
        // A chain of 2-D points, each coupled to its two predecessors (a tree row).
        let n = 5000;
        let mut chain = Vec::new();
        for k in 0..n as u32 {
            for d in 0..6u32 {
                if d <= k {
                    chain.push((k - d, k));
                }
            }
        }
        let (cp, ri) = pattern(n, &chain);
        assert!(is_banded(&cp, &ri));
        // The same chain numbered from both ends towards the middle is not banded.
        let mut zig = vec![0u32; n];
        for (k, z) in zig.iter_mut().enumerate() {
            *z = if k % 2 == 0 { k / 2 } else { n - 1 - k / 2 } as u32;
        }
        let shuffled: Vec<(u32, u32)> = chain
            .iter()
            .map(|&(i, j)| {
                let (a, b) = (zig[i as usize], zig[j as usize]);
                (a.min(b), a.max(b))
            })
            .collect();
        let (cp, ri) = pattern(n, &shuffled);
        assert!(!is_banded(&cp, &ri));
        // A 100 x 100 grid in row-major order.
        let g = 100u32;
        let mut grid_e = Vec::new();
        for k in 0..g * g {
            grid_e.push((k, k));
            if k % g + 1 < g {
                grid_e.push((k, k + 1));
            }
            if k + g < g * g {
                grid_e.push((k, k + g));
            }
        }
        let (cp, ri) = pattern((g * g) as usize, &grid_e);
        assert!(!is_banded(&cp, &ri));
    }
}
