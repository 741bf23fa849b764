//! Fill-reducing orderings (METIS nested dissection, faer AMD, pivot pairs for zero
//! diagonals), the compressed pattern and the symbolic analysis.

use faer::Side;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SymbolicSparseColMat, SymbolicSparseColMatRef};

use super::{Error, SymSystem};
use std::sync::OnceLock;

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
pub(super) const BANDED_ENVELOPE_RATIO: usize = 8;

/// Whether a symmetric pattern (upper triangle, CSC) is banded in its natural order: its
/// envelope `sum_j (j - min_i)` is at most [`BANDED_ENVELOPE_RATIO`] times its entries. Chains
/// (a tree row, a free-end chain) are; grids in row-major order are not (their envelope is
/// the row length per column). On banded graphs nested dissection only costs: METIS on the
/// 67 000-variable normal matrix of the 10^5-row chain took longer than its factorisation,
/// and AMD fills no more.
pub(super) fn is_banded(col_ptr: &[usize], row_idx: &[usize]) -> bool {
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
pub(super) fn nested_dissection(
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
pub(super) fn adjacency(
    dim: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
) -> (Vec<usize>, Vec<u32>) {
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
pub(super) fn paired_ordering(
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
        None => amd_ordering(nq, &qcp, &qri)?.0,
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

/// faer's approximate minimum degree ordering of a symmetric pattern (upper triangle, CSC):
/// `(fwd, inv)` with `fwd[new] = old`, or `None` when AMD fails.
pub(super) fn amd_ordering(
    dim: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
) -> Option<(Vec<usize>, Vec<usize>)> {
    let pattern = SymbolicSparseColMatRef::new_checked(dim, dim, col_ptr, None, row_idx);
    let mut fwd = vec![0usize; dim];
    let mut inv = vec![0usize; dim];
    let mut mem = MemBuffer::new(faer::sparse::linalg::amd::order_scratch::<usize>(
        dim,
        row_idx.len(),
    ));
    faer::sparse::linalg::amd::order(
        &mut fwd,
        &mut inv,
        pattern,
        faer::sparse::linalg::amd::Control::default(),
        MemStack::new(&mut mem),
    )
    .ok()?;
    Some((fwd, inv))
}

/// Whether the elimination order `inv` (`inv[old]` = position) eliminates some zero-diagonal
/// index (`zero[i]`) of a symmetric pattern (upper triangle, CSC) before every one of its
/// neighbours: its row of the factor is then empty, so its pivot is the zero diagonal itself,
/// and every factorisation regularises it.
pub(super) fn structurally_zero_pivot(
    col_ptr: &[usize],
    row_idx: &[usize],
    zero: &[bool],
    inv: &[usize],
) -> bool {
    let dim = col_ptr.len() - 1;
    // Earliest position of a neighbour of each index.
    let mut earliest = vec![usize::MAX; dim];
    for j in 0..dim {
        for &i in &row_idx[col_ptr[j]..col_ptr[j + 1]] {
            if i != j {
                earliest[i] = earliest[i].min(inv[j]);
                earliest[j] = earliest[j].min(inv[i]);
            }
        }
    }
    (0..dim).any(|i| zero[i] && earliest[i] > inv[i])
}

/// Symbolic analysis of `pattern` (upper triangle) in the ordering `order` (`(fwd, inv)`), or
/// faer's AMD without one.
pub(super) fn analyse(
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

impl SymSystem {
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
        self.reanalyse(&order)?;
        Ok(true)
    }

    /// Analyse the pattern again in the elimination order `order` (`(fwd, inv)`), dropping
    /// every factor of the old one (both precisions, the split, the LU, the scratch).
    pub(super) fn reanalyse(&mut self, order: &(Vec<usize>, Vec<usize>)) -> Result<(), Error> {
        self.symbolic = analyse(&self.pattern, Some(order))?;
        self.analyses += 1;
        self.l_vals = Vec::new();
        self.l32 = Vec::new();
        self.single = false;
        self.split = None;
        self.split_active = false;
        self.factor_mem = None;
        self.simplicial = None;
        self.factored = false;
        self.has_factor = false;
        self.stale = false;
        self.lu = OnceLock::new();
        Ok(())
    }
}

/// Compressed upper-triangle pattern of `(row, col)` entries: `(col_ptr, row_idx, slot)`.
pub(super) fn compress(dim: usize, entries: &[(u32, u32)]) -> (Vec<usize>, Vec<usize>, Vec<u32>) {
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

/// An elimination order of a KKT pattern (upper triangle, CSC) whose first `nv` indices are
/// variables and the rest multiplier rows coupled only to variables: faer's AMD on the
/// variable block, each row placed right after the last of its variables (rows reading no
/// variable last). `(fwd, inv)` with `fwd[new] = old`; `None` when AMD fails.
///
/// When the variable block is positive definite and the rows are independent, every leading
/// principal submatrix in this order is a KKT matrix of the same kind (a row joins only once
/// all it reads is in), so every pivot of the LDL^T is nonzero with the expected sign: the
/// variables' positive, the rows' negative (see [`SymSystem::order_rows_after_variables`]).
pub(super) fn rows_after_variables(
    dim: usize,
    nv: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
) -> Option<(Vec<usize>, Vec<usize>)> {
    let xnnz = col_ptr[nv];
    let mut xfwd = vec![0usize; nv];
    let mut xinv = vec![0usize; nv];
    if nv > 0 {
        let xpattern =
            SymbolicSparseColMatRef::new_checked(nv, nv, &col_ptr[..=nv], None, &row_idx[..xnnz]);
        let mut mem = MemBuffer::new(faer::sparse::linalg::amd::order_scratch::<usize>(nv, xnnz));
        faer::sparse::linalg::amd::order(
            &mut xfwd,
            &mut xinv,
            xpattern,
            faer::sparse::linalg::amd::Control::default(),
            MemStack::new(&mut mem),
        )
        .ok()?;
    }
    // Per row: how many of its variables are still to be placed; per variable: its rows.
    let mut pending = vec![0usize; dim - nv];
    let mut ptr = vec![0usize; nv + 1];
    for r in nv..dim {
        for &i in &row_idx[col_ptr[r]..col_ptr[r + 1]] {
            if i < nv {
                pending[r - nv] += 1;
                ptr[i + 1] += 1;
            }
        }
    }
    let unread: Vec<usize> = (nv..dim).filter(|&r| pending[r - nv] == 0).collect();
    for i in 0..nv {
        ptr[i + 1] += ptr[i];
    }
    let mut rows_of = vec![0usize; ptr[nv]];
    let mut next = ptr.clone();
    for r in nv..dim {
        for &i in &row_idx[col_ptr[r]..col_ptr[r + 1]] {
            if i < nv {
                rows_of[next[i]] = r;
                next[i] += 1;
            }
        }
    }
    let mut fwd = Vec::with_capacity(dim);
    for &x in &xfwd {
        fwd.push(x);
        for &r in &rows_of[ptr[x]..ptr[x + 1]] {
            pending[r - nv] -= 1;
            if pending[r - nv] == 0 {
                fwd.push(r);
            }
        }
    }
    fwd.extend(unread);
    let mut inv = vec![usize::MAX; dim];
    for (k, &o) in fwd.iter().enumerate() {
        inv[o] = k;
    }
    (fwd.len() == dim && inv.iter().all(|&k| k < dim)).then_some((fwd, inv))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zero_pivot_before_all_its_neighbours_is_structurally_zero() {
        // [[d, a, 0], [a, 0, b], [0, b, e]]: index 1 has a zero diagonal.
        let (col_ptr, row_idx, _) = compress(3, &[(0, 0), (1, 1), (2, 2), (0, 1), (1, 2)]);
        let zero = [false, true, false];
        let inv = |fwd: [usize; 3]| {
            let mut inv = [0; 3];
            for (k, &o) in fwd.iter().enumerate() {
                inv[o] = k;
            }
            inv
        };
        assert!(!structurally_zero_pivot(
            &col_ptr,
            &row_idx,
            &zero,
            &inv([0, 1, 2])
        ));
        assert!(!structurally_zero_pivot(
            &col_ptr,
            &row_idx,
            &zero,
            &inv([2, 1, 0])
        ));
        assert!(structurally_zero_pivot(
            &col_ptr,
            &row_idx,
            &zero,
            &inv([1, 0, 2])
        ));
        // Without neighbours the zero diagonal is always its own pivot.
        let (cp, ri, _) = compress(2, &[(0, 0), (1, 1)]);
        assert!(structurally_zero_pivot(&cp, &ri, &[false, true], &[0, 1]));
    }
}
