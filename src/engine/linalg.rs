//! The only file that speaks faer: a symmetric quasi-definite sparse system with a fixed
//! pattern, symmetric Ruiz equilibration, sign-regularised sparse LDL^T (symbolic analysis once,
//! numeric factorisation per call), iterative refinement against the unregularised matrix, and
//! a sparse LU fallback when refinement stalls.
//!
//! The matrix is stored as its upper triangle in compressed columns. The caller assembles
//! values through "contribution slots": [`SymSystem::new`] takes the list of `(row, col)`
//! positions (duplicates allowed, summed) in a fixed order and returns, for each, the index of
//! its nonzero in [`SymSystem::values_mut`].

use std::sync::OnceLock;

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::ldlt::factor::{LdltParams, LdltRegularization};
use faer::perm::PermRef;
use faer::prelude::Solve;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LdltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::linalg::solvers::Lu;
use faer::sparse::{
    SparseColMat, SparseColMatRef, SymbolicSparseColMat, SymbolicSparseColMatRef, Triplet,
};
use faer::{Conj, Mat, MatMut, Par, Side, Spec};

use super::Error;

/// Dynamic regularisation: pivots of the equilibrated matrix with the wrong sign or smaller
/// than `REG_EPS` in magnitude are replaced by `+-REG_DELTA`.
const REG_DELTA: f64 = 1e-8;
const REG_EPS: f64 = 1e-11;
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

/// Fill-reducing ordering of a system's factorisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ordering {
    /// faer's approximate minimum degree.
    Amd,
    /// METIS nested dissection (better on large grid-like graphs); AMD if METIS fails, or if
    /// the matrix is banded in its natural order (see [`is_banded`]).
    NestedDissection,
}

/// A natural-order envelope of at most this many times the stored entries counts as banded.
const BANDED_ENVELOPE_RATIO: usize = 8;

/// Whether a symmetric pattern (upper triangle, CSC) is banded in its natural order: its
/// envelope `sum_j (j - min_i)` is at most [`BANDED_ENVELOPE_RATIO`] times its entries. Chains
/// (a tree row, a free-end chain) are; grids in row-major order are not (their envelope is
/// the row length per column). On banded graphs nested dissection only costs: METIS on the
/// 67 000-variable normal matrix of the 10^5-row chain took longer than its factorisation,
/// and AMD fills no more.
fn is_banded(col_ptr: &[usize], row_idx: &[usize]) -> bool {
    let envelope: usize = (0..col_ptr.len() - 1)
        .map(|j| {
            row_idx[col_ptr[j]..col_ptr[j + 1]]
                .iter()
                .min()
                .map_or(0, |&i| j - i.min(j))
        })
        .sum();
    envelope <= BANDED_ENVELOPE_RATIO * row_idx.len()
}

/// Nested-dissection ordering of the graph of a symmetric pattern (upper triangle, CSC) by
/// METIS: `(fwd, inv)` with `fwd[new] = old`. `None` when the graph has no edges, does not fit
/// METIS's 32-bit indices, or METIS reports an error.
fn nested_dissection(
    dim: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
) -> Option<(Vec<usize>, Vec<usize>)> {
    use metis_sys::{
        METIS_NOPTIONS, METIS_NodeND, METIS_SetDefaultOptions, idx_t,
        moptions_et_METIS_OPTION_NUMBERING, rstatus_et_METIS_OK,
    };
    if dim > idx_t::MAX as usize {
        return None;
    }
    let (xadj, adj) = adjacency(dim, col_ptr, row_idx);
    let nedges = xadj[dim];
    if nedges == 0 || nedges > idx_t::MAX as usize {
        return None;
    }
    let mut adjncy: Vec<idx_t> = adj.into_iter().map(|v| v as idx_t).collect();
    let mut xadj: Vec<idx_t> = xadj.into_iter().map(|d| d as idx_t).collect();
    let mut nvtxs = dim as idx_t;
    let mut options: Vec<idx_t> = vec![0; METIS_NOPTIONS as usize];
    let mut perm: Vec<idx_t> = vec![0; dim];
    let mut iperm: Vec<idx_t> = vec![0; dim];
    // METIS's random numbers come from GKlib's Mersenne twister, whose state is a C static:
    // concurrent calls would race on it (undefined behaviour, and orderings that change from
    // run to run: a lib test comparing nested dissection with AMD failed once when two tests
    // ordered at the same time). One call at a time.
    static METIS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = METIS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    // SAFETY: `options` has METIS_NOPTIONS entries; `xadj` has nvtxs + 1 entries and `adjncy`
    // xadj[nvtxs] entries with every index in 0..nvtxs (a valid symmetric graph without
    // self-loops); `perm` and `iperm` have nvtxs entries; `vwgt` may be null. METIS reads and
    // writes only these arrays (and its own global random state, held by the lock above)
    // during the call and keeps no pointer to them.
    let rc = unsafe {
        METIS_SetDefaultOptions(options.as_mut_ptr());
        options[moptions_et_METIS_OPTION_NUMBERING as usize] = 0;
        METIS_NodeND(
            &mut nvtxs,
            xadj.as_mut_ptr(),
            adjncy.as_mut_ptr(),
            std::ptr::null_mut(),
            options.as_mut_ptr(),
            perm.as_mut_ptr(),
            iperm.as_mut_ptr(),
        )
    };
    if rc != rstatus_et_METIS_OK {
        return None;
    }
    // METIS: row i of the permuted matrix is row perm[i] of the original.
    let fwd: Vec<usize> = perm.iter().map(|&v| v as usize).collect();
    let inv: Vec<usize> = iperm.iter().map(|&v| v as usize).collect();
    let mut seen = vec![false; dim];
    for (k, &o) in fwd.iter().enumerate() {
        if o >= dim || seen[o] || inv[o] != k {
            return None;
        }
        seen[o] = true;
    }
    Some((fwd, inv))
}

/// Both-direction adjacency lists (without the diagonal) of a symmetric pattern (upper
/// triangle, CSC): `(xadj, adj)`, the neighbours of `i` being `adj[xadj[i]..xadj[i + 1]]`.
fn adjacency(dim: usize, col_ptr: &[usize], row_idx: &[usize]) -> (Vec<usize>, Vec<u32>) {
    let mut xadj = vec![0usize; dim + 1];
    for j in 0..dim {
        for &i in &row_idx[col_ptr[j]..col_ptr[j + 1]] {
            if i != j {
                xadj[i + 1] += 1;
                xadj[j + 1] += 1;
            }
        }
    }
    for i in 0..dim {
        xadj[i + 1] += xadj[i];
    }
    let mut next = xadj.clone();
    let mut adj = vec![0u32; xadj[dim]];
    for j in 0..dim {
        for &i in &row_idx[col_ptr[j]..col_ptr[j + 1]] {
            if i != j {
                adj[next[i]] = j as u32;
                next[i] += 1;
                adj[next[j]] = i as u32;
                next[j] += 1;
            }
        }
    }
    (xadj, adj)
}

/// The pivot-pair ordering of [`SymSystem::with_pivot_pairs`]: `(fwd, inv)` with
/// `fwd[new] = old`, or `None` when no zero-diagonal index has a nonzero-diagonal neighbour
/// (or the ordering of the paired graph fails; the caller then orders as usual).
fn paired_ordering(
    dim: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
    zero: &[bool],
    ordering: Ordering,
) -> Option<(Vec<usize>, Vec<usize>)> {
    const NONE: u32 = u32::MAX;
    let (xadj, adj) = adjacency(dim, col_ptr, row_idx);
    // Greedy matching, lowest-degree partner first (it has the fewest other candidates).
    let mut mate = vec![NONE; dim];
    let mut pairs = 0usize;
    for z in 0..dim {
        if !zero[z] {
            continue;
        }
        let best = adj[xadj[z]..xadj[z + 1]]
            .iter()
            .filter(|&&w| !zero[w as usize] && mate[w as usize] == NONE)
            .min_by_key(|&&w| xadj[w as usize + 1] - xadj[w as usize]);
        if let Some(&w) = best {
            mate[z] = w;
            mate[w as usize] = z as u32;
            pairs += 1;
        }
    }
    if pairs == 0 {
        return None;
    }
    // Node of the paired graph per index (a pair shares its partner's node), and the first
    // (nonzero-diagonal) member of each node.
    let mut node = vec![NONE; dim];
    let mut first = Vec::with_capacity(dim - pairs);
    for i in 0..dim {
        if node[i] != NONE {
            continue;
        }
        let k = first.len() as u32;
        node[i] = k;
        let m = mate[i];
        if m != NONE {
            node[m as usize] = k;
        }
        // The nonzero-diagonal member goes first.
        first.push(if zero[i] && m != NONE { m as usize } else { i });
    }
    let nq = first.len();
    let mut entries: Vec<(u32, u32)> = (0..nq as u32).map(|k| (k, k)).collect();
    for i in 0..dim {
        for &j in &adj[xadj[i]..xadj[i + 1]] {
            let (a, b) = (node[i], node[j as usize]);
            if a < b {
                entries.push((a, b));
            }
        }
    }
    drop(adj);
    let (qcp, qri, _) = compress(nq, &entries);
    drop(entries);
    let qorder = match ordering {
        Ordering::NestedDissection if !is_banded(&qcp, &qri) => nested_dissection(nq, &qcp, &qri),
        _ => None,
    };
    let qfwd = match qorder {
        Some((fwd, _)) => fwd,
        None => {
            let pattern = SymbolicSparseColMatRef::new_checked(nq, nq, &qcp, None, &qri);
            let mut perm = vec![0usize; nq];
            let mut perm_inv = vec![0usize; nq];
            let mut mem = MemBuffer::new(faer::sparse::linalg::amd::order_scratch::<usize>(
                nq,
                qri.len(),
            ));
            faer::sparse::linalg::amd::order(
                &mut perm,
                &mut perm_inv,
                pattern,
                faer::sparse::linalg::amd::Control::default(),
                MemStack::new(&mut mem),
            )
            .ok()?;
            perm
        }
    };
    let mut fwd = Vec::with_capacity(dim);
    for &k in &qfwd {
        let a = first[k];
        fwd.push(a);
        if mate[a] != NONE {
            fwd.push(mate[a] as usize);
        }
    }
    let mut inv = vec![0usize; dim];
    for (k, &o) in fwd.iter().enumerate() {
        inv[o] = k;
    }
    (fwd.len() == dim).then_some((fwd, inv))
}

/// Symbolic analysis of `pattern` (upper triangle) in the ordering `order` (`(fwd, inv)`), or
/// faer's AMD without one.
fn analyse(
    pattern: &SymbolicSparseColMat<usize>,
    order: Option<&(Vec<usize>, Vec<usize>)>,
) -> Result<SymbolicCholesky<usize>, Error> {
    let dim = pattern.nrows();
    let order = match order {
        Some((fwd, inv)) => SymmetricOrdering::Custom(PermRef::new_checked(fwd, inv, dim)),
        None => SymmetricOrdering::Amd,
    };
    factorize_symbolic_cholesky(
        pattern.as_ref(),
        Side::Upper,
        order,
        CholeskySymbolicParams::default(),
    )
    .map_err(|e| Error::Factorization(format!("symbolic analysis: {e:?}")))
}

/// A factor's layout by supernodes for [`SymSystem::selected_inverse`]: first columns (and
/// the end), start and end of each supernode's rows below its diagonal block, the row
/// indices, and the offset of each supernode's values.
type SupernodeLayout<'a> = (Vec<usize>, Vec<usize>, Vec<usize>, &'a [usize], Vec<usize>);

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
    scaled: Vec<f64>,
    l_vals: Vec<f64>,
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
    /// When the first factorisation with the plain ordering breaks down or regularises a
    /// zero-diagonal pivot, the system is reordered once (see [`paired_ordering`]): each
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

    /// [`SymSystem::new`] in the caller's elimination order `fwd` (`fwd[k]` is the index
    /// eliminated k-th, a permutation of `0..dim`) instead of a computed one.
    pub(crate) fn with_order(
        dim: usize,
        entries: &[(u32, u32)],
        signs: Vec<i8>,
        fwd: Vec<usize>,
    ) -> Result<(Self, Vec<u32>), Error> {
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
        Self::build(dim, entries, signs, Ordering::Amd, None, Some((fwd, inv)))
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
        let nd = match ordering {
            _ if given.is_some() => given,
            Ordering::NestedDissection if !is_banded(&col_ptr, &row_idx) => {
                nested_dissection(dim, &col_ptr, &row_idx)
            }
            Ordering::NestedDissection => None,
            Ordering::Amd => None,
        };
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::<usize>::new_checked(dim, dim, col_ptr, None, row_idx);
        let symbolic = analyse(&pattern, nd.as_ref())?;
        let l_vals = vec![0.0; symbolic.len_val()];
        Ok((
            Self {
                dim,
                pattern,
                symbolic,
                signs,
                values: vec![0.0; nnz],
                scale: vec![1.0; dim],
                scaled: vec![0.0; nnz],
                l_vals,
                norm_inf: 0.0,
                factored: false,
                has_factor: false,
                stale: false,
                lu: OnceLock::new(),
                par: Par::Seq,
                ordering,
                zero_diagonal: zero_diagonal.map(<[bool]>::to_vec),
                paired: false,
                checked: false,
            },
            slots,
        ))
    }

    /// Whether the system can still be reordered with pivot pairs
    /// ([`SymSystem::with_pivot_pairs`]; not yet done, and there are zero diagonals).
    pub(crate) fn can_pair(&self) -> bool {
        !self.paired && self.zero_diagonal.is_some()
    }

    /// Reorder with pivot pairs (once; the caller refactors). Returns whether the ordering
    /// changed. For a caller whose solves with the plain ordering's factor went wrong (a
    /// refinement that needed the LU fallback) although the first factorisation looked sound.
    pub(crate) fn pair_pivots(&mut self) -> Result<bool, Error> {
        if self.paired {
            return Ok(false);
        }
        self.paired = true;
        let Some(zero) = &self.zero_diagonal else {
            return Ok(false);
        };
        let order = paired_ordering(
            self.dim,
            self.pattern.col_ptr(),
            self.pattern.row_idx(),
            zero,
            self.ordering,
        );
        let Some(order) = order else {
            return Ok(false);
        };
        self.symbolic = analyse(&self.pattern, Some(&order))?;
        self.l_vals = vec![0.0; self.symbolic.len_val()];
        self.factored = false;
        self.has_factor = false;
        self.stale = false;
        self.lu = OnceLock::new();
        Ok(true)
    }

    /// Number of regularised pivots at zero-diagonal indices.
    fn regularized_zero_diagonal(&self, zero: &[bool]) -> usize {
        self.regularized_pivots()
            .into_iter()
            .filter(|&i| zero[i])
            .count()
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
        self.l_vals.len()
    }

    /// Values to assemble into (indexed by slot). Invalidates the factorisation.
    pub(crate) fn values_mut(&mut self) -> &mut [f64] {
        self.factored = false;
        &mut self.values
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

    fn factor_numeric(&mut self) -> Result<(), Error> {
        self.lu = OnceLock::new();
        self.factored = false;
        self.has_factor = false;
        self.equilibrate();
        let a = SparseColMatRef::new(self.pattern.as_ref(), &self.scaled);
        let reg = LdltRegularization {
            dynamic_regularization_signs: Some(&self.signs),
            dynamic_regularization_delta: REG_DELTA,
            dynamic_regularization_epsilon: REG_EPS,
        };
        let mut mem =
            MemBuffer::new(self.symbolic.factorize_numeric_ldlt_scratch::<f64>(
                self.par,
                Spec::<LdltParams, f64>::default(),
            ));
        self.symbolic
            .factorize_numeric_ldlt(
                &mut self.l_vals,
                a,
                Side::Upper,
                reg,
                self.par,
                MemStack::new(&mut mem),
                Spec::<LdltParams, f64>::default(),
            )
            .map_err(|e| Error::Factorization(format!("numeric LDL^T: {e:?}")))?;
        self.factored = true;
        self.has_factor = true;
        self.stale = false;
        Ok(())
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

    /// Solve `K x = b` (one column) of a positive definite system with the (stale) factor as
    /// preconditioner, to the relative residual `tol`: fails when `STALE_REFINE` corrections do
    /// not reach it (or the matrix is not positive definite along the way), so that the caller
    /// refactors instead (no GMRES, no LU).
    ///
    /// Preconditioned conjugate gradients rather than iterative refinement (the system is
    /// symmetric positive definite, and so is the preconditioner): the 300 x 300 grove's four
    /// modified-Newton steps took 14 corrections in all against refinement's 18.
    pub(crate) fn solve_stale(&self, b: &mut [f64], tol: f64) -> Result<SolveInfo, Error> {
        if !self.factored {
            return Err(Error::Factorization("solve before factorisation".into()));
        }
        let n = self.dim;
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, SOLVE_PAR));
        let bs: Vec<f64> = (0..n).map(|i| self.scale[i] * b[i]).collect();
        let bnorm = inf_norm(&bs);
        let rel_of = |r: &[f64], x: &[f64]| {
            let denom = bnorm + self.norm_inf * inf_norm(x);
            if denom > 0.0 {
                inf_norm(r) / denom
            } else {
                0.0
            }
        };
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut x = bs.clone();
        self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut x, n, 1), &mut mem);
        let mut q = vec![0.0; n];
        self.matvec_scaled(&x, &mut q);
        let mut r: Vec<f64> = (0..n).map(|i| bs[i] - q[i]).collect();
        let mut rel = rel_of(&r, &x);
        let mut z = r.clone();
        self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), &mut mem);
        let mut p = z.clone();
        let mut rz = dot(&r, &z);
        let mut steps = 0;
        while rel.is_finite() && rel > tol && steps < STALE_REFINE {
            self.matvec_scaled(&p, &mut q);
            let pq = dot(&p, &q);
            if !(pq > 0.0 && rz > 0.0) {
                break;
            }
            let alpha = rz / pq;
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * q[i];
            }
            steps += 1;
            rel = rel_of(&r, &x);
            if rel <= tol {
                // The recursive residual drifts from the true one: confirm.
                self.matvec_scaled(&x, &mut q);
                for i in 0..n {
                    r[i] = bs[i] - q[i];
                }
                rel = rel_of(&r, &x);
                if rel <= tol {
                    break;
                }
            }
            z.copy_from_slice(&r);
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), &mut mem);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        if rel.is_nan() || rel > tol {
            return Err(Error::Factorization(format!(
                "stale factor: preconditioned CG reached {rel:e} in {steps} steps"
            )));
        }
        for i in 0..n {
            b[i] = self.scale[i] * x[i];
        }
        Ok(SolveInfo {
            refinements: steps,
            used_lu: false,
            residual: rel,
        })
    }

    /// Iterative refinement of `x` for the scaled system `K_s x = bs`, at most `max` correction
    /// solves, stopping when the relative residual reaches `tol` or stops decreasing.
    /// Returns the final relative residual and the number of corrections.
    fn refine(
        &self,
        bs: &[f64],
        x: &mut [f64],
        max: usize,
        tol: f64,
        mem: &mut MemBuffer,
    ) -> (f64, usize) {
        let n = self.dim;
        let bnorm = inf_norm(bs);
        let mut r = vec![0.0; n];
        let mut kx = vec![0.0; n];
        let mut best = f64::INFINITY;
        let mut steps = 0;
        loop {
            self.matvec_scaled(x, &mut kx);
            for i in 0..n {
                r[i] = bs[i] - kx[i];
            }
            let denom = bnorm + self.norm_inf * inf_norm(x);
            let rel = if denom > 0.0 {
                inf_norm(&r) / denom
            } else {
                0.0
            };
            if !rel.is_finite() || rel <= tol || steps >= max || rel > 0.9 * best {
                return (rel, steps);
            }
            best = rel;
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut r, n, 1), mem);
            for i in 0..n {
                x[i] += r[i];
            }
            steps += 1;
        }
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
    fn pivots(&self) -> Vec<f64> {
        self.pivot_positions()
            .into_iter()
            .map(|p| self.l_vals[p])
            .collect()
    }

    /// Where each pivot `D_kk` sits in the factor's values, in elimination order (empty before
    /// a factorisation).
    fn pivot_positions(&self) -> Vec<usize> {
        if !self.factored {
            return Vec::new();
        }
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
        if !self.factored || self.stale || self.dim == 0 {
            return None;
        }
        let n = self.dim;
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
            .any(|v| v.abs() == REG_DELTA || !v.is_finite() || *v == 0.0)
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
        let inv: Vec<usize> = match self.symbolic.perm() {
            Some(p) => p.arrays().1.to_vec(),
            None => (0..n).collect(),
        };
        Some(
            pairs
                .iter()
                .map(|&(i, j)| {
                    let (pi, pj) = (inv[i], inv[j]);
                    let v = z[pos(pi.max(pj), pi.min(pj))?];
                    Some(self.scale[i] * v * self.scale[j])
                })
                .collect(),
        )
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

    fn equilibrate(&mut self) {
        let n = self.dim;
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let d = &mut self.scale;
        d.fill(1.0);
        let mut m = vec![0.0f64; n];
        for _ in 0..4 {
            m.fill(0.0);
            for j in 0..n {
                for p in cp[j]..cp[j + 1] {
                    let i = ri[p];
                    let a = (d[i] * self.values[p] * d[j]).abs();
                    if a > m[i] {
                        m[i] = a;
                    }
                    if a > m[j] {
                        m[j] = a;
                    }
                }
            }
            for i in 0..n {
                if m[i] > 0.0 && m[i].is_finite() {
                    d[i] /= m[i].sqrt();
                }
            }
        }
        self.apply_scale();
    }

    /// `scaled = D K D` with the current scale `D`, and its infinity norm.
    fn apply_scale(&mut self) {
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let d = &self.scale;
        let mut rows = vec![0.0f64; self.dim];
        for j in 0..self.dim {
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = d[i] * self.values[p] * d[j];
                self.scaled[p] = v;
                rows[i] += v.abs();
                if i != j {
                    rows[j] += v.abs();
                }
            }
        }
        self.norm_inf = rows.iter().copied().fold(0.0, f64::max);
    }

    /// `y = K_scaled x` (full symmetric product from the upper triangle).
    fn matvec_scaled(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        for j in 0..self.dim {
            let xj = x[j];
            let mut acc = 0.0;
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = self.scaled[p];
                if i == j {
                    acc += v * xj;
                } else {
                    y[i] += v * xj;
                    acc += v * x[i];
                }
            }
            y[j] += acc;
        }
    }

    /// `y = K x` with the assembled (unscaled) values.
    #[cfg(test)]
    pub(crate) fn matvec(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        for j in 0..self.dim {
            let xj = x[j];
            let mut acc = 0.0;
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = self.values[p];
                if i == j {
                    acc += v * xj;
                } else {
                    y[i] += v * xj;
                    acc += v * x[i];
                }
            }
            y[j] += acc;
        }
    }

    fn ldlt_solve(&self, x: MatMut<'_, f64>, mem: &mut MemBuffer) {
        let ldlt = LdltRef::new(&self.symbolic, &self.l_vals);
        ldlt.solve_in_place_with_conj(Conj::No, x, SOLVE_PAR, MemStack::new(mem));
    }

    fn lu(&self) -> Option<&Lu<usize, f64>> {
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

    /// Solve `K X = B` for many columns at once (column-major `dim x ncols`): the triangular
    /// solves are blocked over the columns (the factor is streamed once per block instead of
    /// once per column), with blocked iterative refinement; a column that refinement does not
    /// bring to the target is re-solved alone by [`SymSystem::solve`] (GMRES, LU).
    pub(crate) fn solve_many(&self, b: &mut [f64], ncols: usize) -> Result<SolveInfo, Error> {
        if !self.factored {
            return Err(Error::Factorization("solve before factorisation".into()));
        }
        let n = self.dim;
        if n == 0 || ncols == 0 {
            return Ok(SolveInfo::default());
        }
        let mut mem = MemBuffer::new(
            self.symbolic
                .solve_in_place_scratch::<f64>(ncols, SOLVE_PAR),
        );
        let mut bs = vec![0.0; n * ncols];
        for c in 0..ncols {
            for i in 0..n {
                bs[c * n + i] = self.scale[i] * b[c * n + i];
            }
        }
        let mut x = bs.clone();
        self.ldlt_solve(
            MatMut::from_column_major_slice_mut(&mut x, n, ncols),
            &mut mem,
        );
        let mut info = SolveInfo::default();
        let mut kx = vec![0.0; n];
        let mut rel = vec![f64::INFINITY; ncols];
        let mut best = vec![f64::INFINITY; ncols];
        for step in 0..=MAX_REFINE {
            let mut active = Vec::new();
            let mut r = Vec::new();
            for c in 0..ncols {
                let xc = &x[c * n..(c + 1) * n];
                let bc = &bs[c * n..(c + 1) * n];
                self.matvec_scaled(xc, &mut kx);
                let mut rn = 0.0f64;
                let start = r.len();
                r.extend((0..n).map(|i| bc[i] - kx[i]));
                for v in &r[start..] {
                    rn = rn.max(v.abs());
                }
                let denom = inf_norm(bc) + self.norm_inf * inf_norm(xc);
                rel[c] = if denom > 0.0 { rn / denom } else { 0.0 };
                if rel[c].is_finite()
                    && rel[c] > REFINE_TOL
                    && rel[c] <= 0.9 * best[c]
                    && step < MAX_REFINE
                {
                    best[c] = rel[c];
                    active.push(c);
                } else {
                    r.truncate(start);
                }
            }
            if active.is_empty() {
                break;
            }
            self.ldlt_solve(
                MatMut::from_column_major_slice_mut(&mut r, n, active.len()),
                &mut mem,
            );
            info.refinements += 1;
            for (k, &c) in active.iter().enumerate() {
                for i in 0..n {
                    x[c * n + i] += r[k * n + i];
                }
            }
        }
        for c in 0..ncols {
            let col = &mut b[c * n..(c + 1) * n];
            if rel[c].is_nan() || rel[c] > ACCEPT_TOL {
                let one = self.solve(col, 1)?;
                info.used_lu |= one.used_lu;
                info.refinements += one.refinements;
                info.residual = info.residual.max(one.residual);
            } else {
                info.residual = info.residual.max(rel[c]);
                for i in 0..n {
                    col[i] = self.scale[i] * x[c * n + i];
                }
            }
        }
        Ok(info)
    }

    /// Solve `K X = B` in place for the columns of `b` (column-major, `dim x ncols`).
    pub(crate) fn solve(&self, b: &mut [f64], ncols: usize) -> Result<SolveInfo, Error> {
        if !self.factored {
            return Err(Error::Factorization("solve before factorisation".into()));
        }
        let n = self.dim;
        let mut mem = MemBuffer::new(StackReq::any_of(&[self
            .symbolic
            .solve_in_place_scratch::<f64>(1, SOLVE_PAR)]));
        let mut info = SolveInfo::default();
        let mut x = vec![0.0; n];
        let mut r = vec![0.0; n];
        let mut kx = vec![0.0; n];
        let mut bs = vec![0.0; n];
        // A stale factor needs more corrections.
        let max_refine = if self.stale { STALE_REFINE } else { MAX_REFINE };
        for c in 0..ncols {
            let col = &mut b[c * n..(c + 1) * n];
            for i in 0..n {
                bs[i] = self.scale[i] * col[i];
            }
            let bnorm = inf_norm(&bs);
            x.copy_from_slice(&bs);
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut x, n, 1), &mut mem);
            let (mut rel, mut steps) = self.refine(&bs, &mut x, max_refine, REFINE_TOL, &mut mem);
            if rel.is_finite() && rel > REFINE_TOL {
                // Refinement stalls when the regularised pivots perturb the factor too much:
                // GMRES preconditioned by the factor converges in a few more solves.
                let (xg, rel_g, it) = self.gmres(&bs, &x, bnorm, &mut mem);
                steps += it;
                if rel_g < rel {
                    x.copy_from_slice(&xg);
                    rel = rel_g;
                }
            }
            info.refinements += steps;
            if (rel.is_nan() || rel > ACCEPT_TOL)
                && let Some(lu) = self.lu()
            {
                {
                    let mut xm = Mat::<f64>::from_fn(n, 1, |i, _| bs[i]);
                    lu.solve_in_place(xm.as_mut());
                    let xl: Vec<f64> = (0..n).map(|i| xm[(i, 0)]).collect();
                    self.matvec_scaled(&xl, &mut kx);
                    for i in 0..n {
                        r[i] = bs[i] - kx[i];
                    }
                    let denom = bnorm + self.norm_inf * inf_norm(&xl);
                    let rel_lu = if denom > 0.0 {
                        inf_norm(&r) / denom
                    } else {
                        0.0
                    };
                    if rel_lu < rel || !rel.is_finite() {
                        x.copy_from_slice(&xl);
                        rel = rel_lu;
                        info.used_lu = true;
                    }
                }
            }
            info.residual = info.residual.max(rel);
            for i in 0..n {
                col[i] = self.scale[i] * x[i];
            }
        }
        Ok(info)
    }
}

impl SymSystem {
    /// Right-preconditioned restarted GMRES on the equilibrated system from `x0`, with the
    /// regularised factor as preconditioner. Returns `(x, relative residual, solves)`.
    fn gmres(
        &self,
        bs: &[f64],
        x0: &[f64],
        bnorm: f64,
        mem: &mut MemBuffer,
    ) -> (Vec<f64>, f64, usize) {
        let n = self.dim;
        let mut x = x0.to_vec();
        let mut kx = vec![0.0; n];
        let mut solves = 0;
        let rel_of = |x: &[f64], kx: &mut Vec<f64>| {
            self.matvec_scaled(x, kx);
            let r: Vec<f64> = (0..n).map(|i| bs[i] - kx[i]).collect();
            let denom = bnorm + self.norm_inf * inf_norm(x);
            let rel = if denom > 0.0 {
                inf_norm(&r) / denom
            } else {
                0.0
            };
            (r, rel)
        };
        let (mut r, mut rel) = rel_of(&x, &mut kx);
        for _restart in 0..GMRES_RESTARTS {
            if !rel.is_finite() || rel <= REFINE_TOL {
                break;
            }
            let beta = r.iter().map(|v| v * v).sum::<f64>().sqrt();
            if beta == 0.0 {
                break;
            }
            let mut v: Vec<Vec<f64>> = vec![r.iter().map(|a| a / beta).collect()];
            let mut h: Vec<Vec<f64>> = Vec::new();
            let (mut cs, mut sn): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
            let mut g = vec![beta];
            let mut z = vec![0.0; n];
            let mut w = vec![0.0; n];
            for j in 0..GMRES_DIM {
                z.copy_from_slice(&v[j]);
                self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), mem);
                solves += 1;
                self.matvec_scaled(&z, &mut w);
                let mut hj = vec![0.0; j + 2];
                for (i, vi) in v.iter().enumerate() {
                    let d: f64 = vi.iter().zip(&w).map(|(a, b)| a * b).sum();
                    hj[i] = d;
                    for k in 0..n {
                        w[k] -= d * vi[k];
                    }
                }
                let wn = w.iter().map(|a| a * a).sum::<f64>().sqrt();
                hj[j + 1] = wn;
                for i in 0..j {
                    let t = cs[i] * hj[i] + sn[i] * hj[i + 1];
                    hj[i + 1] = -sn[i] * hj[i] + cs[i] * hj[i + 1];
                    hj[i] = t;
                }
                let d = hj[j].hypot(hj[j + 1]);
                let (c, s) = if d == 0.0 {
                    (1.0, 0.0)
                } else {
                    (hj[j] / d, hj[j + 1] / d)
                };
                hj[j] = d;
                hj[j + 1] = 0.0;
                cs.push(c);
                sn.push(s);
                let gj = g[j];
                g[j] = c * gj;
                g.push(-s * gj);
                h.push(hj);
                let done =
                    g[j + 1].abs() <= 0.1 * REFINE_TOL * (bnorm + self.norm_inf * inf_norm(&x));
                if wn == 0.0 || done || j + 1 == GMRES_DIM {
                    break;
                }
                v.push(w.iter().map(|a| a / wn).collect());
            }
            // Back substitution and update x += M^-1 V y.
            let kdim = h.len();
            let mut y = vec![0.0; kdim];
            for i in (0..kdim).rev() {
                let mut t = g[i];
                for k in i + 1..kdim {
                    t -= h[k][i] * y[k];
                }
                y[i] = if h[i][i] != 0.0 { t / h[i][i] } else { 0.0 };
            }
            z.fill(0.0);
            for (k, yk) in y.iter().enumerate() {
                for i in 0..n {
                    z[i] += yk * v[k][i];
                }
            }
            self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), mem);
            solves += 1;
            let xn: Vec<f64> = (0..n).map(|i| x[i] + z[i]).collect();
            let (rn, reln) = rel_of(&xn, &mut kx);
            if reln.is_nan() || reln >= rel {
                break;
            }
            x = xn;
            r = rn;
            rel = reln;
        }
        (x, rel, solves)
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

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Compressed upper-triangle pattern of `(row, col)` entries: `(col_ptr, row_idx, slot)`.
fn compress(dim: usize, entries: &[(u32, u32)]) -> (Vec<usize>, Vec<usize>, Vec<u32>) {
    let mut count = vec![0usize; dim + 1];
    for &(_, c) in entries {
        count[c as usize + 1] += 1;
    }
    for j in 0..dim {
        count[j + 1] += count[j];
    }
    let mut order = vec![0u32; entries.len()];
    let mut next = count.clone();
    for (e, &(_, c)) in entries.iter().enumerate() {
        order[next[c as usize]] = e as u32;
        next[c as usize] += 1;
    }
    let mut col_ptr = vec![0usize; dim + 1];
    let mut row_idx = Vec::with_capacity(entries.len());
    let mut slots = vec![0u32; entries.len()];
    for j in 0..dim {
        let seg = &mut order[count[j]..count[j + 1]];
        seg.sort_unstable_by_key(|&e| entries[e as usize].0);
        let mut last = u32::MAX;
        for &e in seg.iter() {
            let r = entries[e as usize].0;
            if r != last {
                row_idx.push(r as usize);
                last = r;
            }
            slots[e as usize] = (row_idx.len() - 1) as u32;
        }
        col_ptr[j + 1] = row_idx.len();
    }
    (col_ptr, row_idx, slots)
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn stale_factor_preconditions_cg_on_new_values_and_refuses_indefinite_ones() {
        let n = 30;
        let (mut sys, _, _) = grid(n, Ordering::Amd);
        sys.factor().unwrap();
        let dim = n * n;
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
