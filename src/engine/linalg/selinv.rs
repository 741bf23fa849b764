//! Selected inversion of the factor: entries of `K^{-1}` on the pattern of `L`.

use faer::sparse::linalg::cholesky::SymbolicCholeskyRaw;
use faer::{Mat, Par};

use super::{REG_DELTA, SymSystem};

/// A factor's layout by supernodes for [`SymSystem::selected_inverse`]: first columns (and
/// the end), start and end of each supernode's rows below its diagonal block, the row
/// indices, and the offset of each supernode's values.
pub(super) type SupernodeLayout<'a> = (Vec<usize>, Vec<usize>, Vec<usize>, &'a [usize], Vec<usize>);

impl SymSystem {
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
}
