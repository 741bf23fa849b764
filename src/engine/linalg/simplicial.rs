//! The numeric simplicial LDL^T with its symbolic work done once: faer's up-looking kernel,
//! with the permutation of the matrix into the elimination order and the row patterns of the
//! factor (faer's `ereach`, one elimination-tree walk per row) computed at the first
//! factorisation and kept, instead of at every one. The arithmetic is faer's, operation for
//! operation and in the same order, so the factor is bit for bit the one
//! `SymbolicCholesky::factorize_numeric_ldlt` computes (a test checks it); it is stored in
//! faer's layout, for faer's triangular solves and the selected inversion.
//!
//! On the lifted N = 1000 corridor (simplicial, 17 003 rows) faer's numeric factorisation
//! spent about half of its instructions outside the elimination proper: permuting the matrix
//! (counts, prefix sums and a scatter per call), the `ereach` walks, and index checks.

use faer::Side;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{SymbolicCholesky, SymbolicCholeskyRaw};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};

/// What a simplicial factorisation keeps between numeric factorisations.
pub(super) struct Simplicial {
    /// The permuted upper triangle `P K P^T` in faer's (unsorted) layout: column pointers,
    /// row indices, and for each entry the index of its value in the unpermuted values.
    col_ptr: Vec<usize>,
    row_idx: Vec<u32>,
    src: Vec<u32>,
    /// The regularisation signs in the elimination order.
    signs: Vec<i8>,
    /// Per row `k` of the factor, the columns of its off-diagonal entries, in the order of
    /// faer's `ereach` (a topological order of the elimination tree).
    reach_ptr: Vec<usize>,
    reach: Vec<u32>,
    /// Scratch: the dense row being eliminated, and the fill position of each column.
    x: Vec<f64>,
    cursor: Vec<usize>,
}

/// A pivot that the factorisation could not use (zero or not finite after regularisation),
/// by its position in the elimination order.
#[derive(Debug)]
pub(super) struct ZeroPivot(pub(super) usize);

impl Simplicial {
    /// The kept symbolic work for `symbolic`, an analysis of `pattern` (upper triangle),
    /// with regularisation `signs` in the original order; `None` when the factor is
    /// supernodal or an index does not fit 32 bits.
    pub(super) fn new(
        pattern: &SymbolicSparseColMat<usize>,
        symbolic: &SymbolicCholesky<usize>,
        signs: &[i8],
    ) -> Option<Self> {
        let SymbolicCholeskyRaw::Simplicial(l) = symbolic.raw() else {
            return None;
        };
        let n = pattern.nrows();
        let nnz = pattern.row_idx().len();
        if u32::try_from(nnz).is_err() || u32::try_from(n).is_err() {
            return None;
        }
        // faer's own permutation, once, of the values' positions (exact in f64).
        let positions: Vec<f64> = (0..nnz).map(|p| p as f64).collect();
        let a = SparseColMatRef::new(pattern.as_ref(), &positions);
        let (col_ptr, row_idx, src, signs) = match symbolic.perm() {
            Some(perm) => {
                let mut val = vec![0.0f64; nnz];
                let mut cp = vec![0usize; n + 1];
                let mut ri = vec![0usize; nnz];
                let mut mem = MemBuffer::new(faer::dyn_stack::StackReq::new::<usize>(n));
                let permuted = faer::sparse::utils::permute_self_adjoint_to_unsorted(
                    &mut val,
                    &mut cp,
                    &mut ri,
                    a,
                    perm,
                    Side::Upper,
                    Side::Upper,
                    MemStack::new(&mut mem),
                );
                let (cp, ri, val) = (
                    permuted.symbolic().col_ptr().to_vec(),
                    permuted.symbolic().row_idx().to_vec(),
                    permuted.val().to_vec(),
                );
                let fwd = perm.arrays().0;
                let signs: Vec<i8> = (0..n).map(|i| signs[fwd[i]]).collect();
                (cp, ri, val, signs)
            }
            None => (
                pattern.col_ptr().to_vec(),
                pattern.row_idx().to_vec(),
                positions,
                signs.to_vec(),
            ),
        };
        if col_ptr.len() != n + 1 || col_ptr[n] != nnz || src.len() != nnz {
            return None;
        }
        let row_idx: Vec<u32> = row_idx.iter().map(|&i| i as u32).collect();
        let src: Vec<u32> = src.iter().map(|&v| v as u32).collect();
        // The elimination tree from the factor's pattern: the parent of column j is its
        // first off-diagonal row (rows ascend within a column).
        let (lp, li) = (l.col_ptr(), l.row_idx());
        let parent: Vec<usize> = (0..n)
            .map(|j| {
                if lp[j] + 1 < lp[j + 1] {
                    li[lp[j] + 1]
                } else {
                    usize::MAX
                }
            })
            .collect();
        // faer's `ereach` for every row, kept.
        let mut reach_ptr = Vec::with_capacity(n + 1);
        let mut reach: Vec<u32> = Vec::with_capacity(lp[n] - n);
        let mut visited = vec![usize::MAX; n];
        let mut stack = vec![0u32; n];
        reach_ptr.push(0);
        for k in 0..n {
            let mut top = n;
            visited[k] = k;
            for &i in &row_idx[col_ptr[k]..col_ptr[k + 1]] {
                let mut i = i as usize;
                if i >= k {
                    continue;
                }
                let mut len = 0usize;
                while visited[i] != k {
                    stack[len] = i as u32;
                    len += 1;
                    visited[i] = k;
                    i = parent[i];
                    if i >= n {
                        return None;
                    }
                }
                stack.copy_within(..len, top - len);
                top -= len;
            }
            reach.extend_from_slice(&stack[top..]);
            reach_ptr.push(reach.len());
        }
        if reach.len() + n != lp[n] {
            return None;
        }
        Some(Self {
            col_ptr,
            row_idx,
            src,
            signs,
            reach_ptr,
            reach,
            x: vec![0.0; n],
            cursor: vec![0; n],
        })
    }

    /// Factor the matrix with upper-triangle `values` (on the analysed pattern, original
    /// order) into `l_vals` (faer's simplicial layout of `symbolic`), with faer's sign-based
    /// dynamic regularisation: a pivot with sign `+1` at most `eps` becomes `delta`, one with
    /// sign `-1` at least `-eps` becomes `-delta`.
    pub(super) fn factor(
        &mut self,
        symbolic: &SymbolicCholesky<usize>,
        values: &[f64],
        l_vals: &mut [f64],
        delta: f64,
        eps: f64,
    ) -> Result<(), ZeroPivot> {
        let SymbolicCholeskyRaw::Simplicial(l) = symbolic.raw() else {
            return Err(ZeroPivot(0));
        };
        let (lp, li) = (l.col_ptr(), l.row_idx());
        let n = self.x.len();
        assert!(lp.len() == n + 1 && l_vals.len() == lp[n] && values.len() == self.src.len());
        let (eps, delta) = (eps.abs(), delta.abs());
        let x = &mut self.x;
        x.fill(0.0);
        self.cursor.copy_from_slice(&lp[..n]);
        for k in 0..n {
            for q in self.col_ptr[k]..self.col_ptr[k + 1] {
                x[self.row_idx[q] as usize] += values[self.src[q] as usize];
            }
            let mut d = x[k];
            x[k] = 0.0;
            for &j in &self.reach[self.reach_ptr[k]..self.reach_ptr[k + 1]] {
                let j = j as usize;
                let j_start = lp[j];
                self.cursor[j] += 1;
                let pos = self.cursor[j];
                let xj = x[j];
                x[j] = 0.0;
                let lkj = xj * l_vals[j_start].recip();
                for (&i, &lij) in li[j_start + 1..pos].iter().zip(&l_vals[j_start + 1..pos]) {
                    x[i] -= lij * xj;
                }
                d -= lkj * xj;
                l_vals[pos] = lkj;
            }
            if delta > 0.0 {
                if self.signs[k] > 0 && d <= eps {
                    d = delta;
                } else if self.signs[k] < 0 && d >= -eps {
                    d = -delta;
                }
            }
            if d == 0.0 || !d.is_finite() {
                return Err(ZeroPivot(k));
            }
            l_vals[lp[k]] = d;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::linalg::ordering::{amd_ordering, analyse, compress};
    use faer::linalg::cholesky::ldlt::factor::{LdltParams, LdltRegularization};
    use faer::{Par, Spec};

    /// faer's own numeric LDL^T of `values` on `pattern` analysed as `symbolic`.
    fn faer_ldlt(
        pattern: &SymbolicSparseColMat<usize>,
        symbolic: &SymbolicCholesky<usize>,
        values: &[f64],
        signs: &[i8],
    ) -> Vec<f64> {
        let mut l = vec![0.0; symbolic.len_val()];
        let req = symbolic
            .factorize_numeric_ldlt_scratch::<f64>(Par::Seq, Spec::<LdltParams, f64>::default());
        let mut mem = MemBuffer::new(req);
        symbolic
            .factorize_numeric_ldlt(
                &mut l,
                SparseColMatRef::new(pattern.as_ref(), values),
                Side::Upper,
                LdltRegularization {
                    dynamic_regularization_signs: Some(signs),
                    dynamic_regularization_delta: 1e-8,
                    dynamic_regularization_epsilon: 1e-11,
                },
                Par::Seq,
                MemStack::new(&mut mem),
                Spec::<LdltParams, f64>::default(),
            )
            .unwrap();
        l
    }

    #[test]
    fn kept_row_patterns_give_faers_factor_bit_for_bit() {
        // Random quasi-definite systems: `n` variables (positive diagonal) coupled along a
        // chain with random chords, and `m` rows (zero diagonal, sign -1) reading a few
        // variables each: some pivots of the rows are regularised.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut regularised = 0;
        for case in 0..40 {
            let n = 5 + (next() % 80) as usize;
            let m = 1 + (next() % 40) as usize;
            let dim = n + m;
            let mut entries: Vec<(u32, u32)> = (0..dim as u32).map(|i| (i, i)).collect();
            for i in 1..n {
                entries.push(((i - 1) as u32, i as u32));
                if next() % 3 == 0 {
                    let j = (next() % n as u64) as usize;
                    entries.push((j.min(i) as u32, j.max(i) as u32));
                }
            }
            for r in n..dim {
                for _ in 0..1 + next() % 3 {
                    entries.push(((next() % n as u64) as u32, r as u32));
                }
            }
            let (cp, ri, slots) = compress(dim, &entries);
            let nnz = ri.len();
            let pattern = SymbolicSparseColMat::<usize>::new_checked(dim, dim, cp, None, ri);
            let mut values = vec![0.0; nnz];
            for (e, &(i, j)) in slots.iter().zip(&entries) {
                values[*e as usize] += if i == j {
                    if (i as usize) < n {
                        2.0 + (next() % 7) as f64
                    } else {
                        0.0
                    }
                } else {
                    ((next() % 2000) as f64 - 1000.0) / 997.0
                };
            }
            let signs: Vec<i8> = (0..dim).map(|i| if i < n { 1 } else { -1 }).collect();
            // In AMD's order (a permutation) and in the natural one (none).
            let amd = amd_ordering(dim, pattern.col_ptr(), pattern.row_idx());
            for order in [amd.as_ref(), None] {
                let symbolic = analyse(&pattern, order).unwrap();
                let Some(mut sim) = Simplicial::new(&pattern, &symbolic, &signs) else {
                    panic!("case {case}: a small system has a simplicial factor");
                };
                let expected = faer_ldlt(&pattern, &symbolic, &values, &signs);
                let mut l = vec![f64::NAN; symbolic.len_val()];
                sim.factor(&symbolic, &values, &mut l, 1e-8, 1e-11).unwrap();
                assert!(
                    l.iter()
                        .zip(&expected)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "case {case}: the factor differs from faer's"
                );
                regularised += l.iter().filter(|v| v.abs() == 1e-8).count();
                // Refactoring new values with the kept patterns is faer's factor again.
                let scaled: Vec<f64> = values.iter().map(|v| 0.5 * v).collect();
                sim.factor(&symbolic, &scaled, &mut l, 1e-8, 1e-11).unwrap();
                let expected = faer_ldlt(&pattern, &symbolic, &scaled, &signs);
                assert!(
                    l.iter()
                        .zip(&expected)
                        .all(|(a, b)| a.to_bits() == b.to_bits())
                );
            }
        }
        assert!(regularised > 0, "no case exercised the regularisation");
    }
}
