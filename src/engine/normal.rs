//! The normal form of the Gauss-Newton KKT system (the Gauss-Helmert normal equations).
//!
//! Group the constraint rows into the connected components of "reads a common measured
//! variable". Then `Q = J_m V J_m^T` is block diagonal with one small dense block `Q_g` per
//! group, and the multipliers can be eliminated too: from the reduced system
//!
//! ```text
//! [ 0    J_f^T ] [dx_f  ]   [ a_f ]
//! [ J_f  -Q    ] [lambda] = [ b'  ]        (b' = b - J_m V a_m)
//! ```
//!
//! `lambda = Q^{-1} (J_f dx_f - b')` and `S dx_f = a_f + J_f^T Q^{-1} b'` with the normal matrix
//! `S = J_f^T Q^{-1} J_f = sum_g J_{f,g}^T Q_g^{-1} J_{f,g}`, symmetric positive definite when
//! the free variables are determined. `S` has one row per free variable and the sparsity of
//! "free variables read by a common group": for the usual observation equations
//! (`z_i - f_i(free) = 0`, each measurement in one row) every group is one row and `S` is the
//! classic normal matrix `A^T P A` of the Gauss-Markov model, a quarter or less of the reduced
//! system's size on a grove. Each `Q_g` is factored densely (Cholesky) per iteration.
//!
//! The form applies when every row reads a measured variable, no group has more than
//! [`MAX_GROUP_ROWS`] rows and `S` is not much denser than `J`; otherwise the solver uses the
//! reduced or the full form.

use super::Error;
use super::kkt::{Role, Structure};

/// Largest group (rows sharing measured variables) the normal form accepts.
pub(crate) const MAX_GROUP_ROWS: usize = 32;
/// The normal form is not used when `S` would have more than this many entries per Jacobian
/// nonzero (the groups read many free variables: S fills in).
const MAX_FILL_PER_JNZ: usize = 8;
/// A pivot of a group's Cholesky factor below this fraction of its diagonal entry means the
/// group's rows are (numerically) dependent in their measured variables.
const PIVOT_REL: f64 = 1e-13;

/// The row groups of a structure and their free-variable and measured-variable sets.
pub(crate) struct Groups {
    /// Rows of group g: `rows[ptr[g]..ptr[g + 1]]` (ascending).
    ptr: Vec<usize>,
    rows: Vec<u32>,
    /// Per global row: its index within its group.
    local: Vec<u32>,
    /// Free columns read by group g (ascending): `fcols[fptr[g]..fptr[g + 1]]`.
    fptr: Vec<usize>,
    fcols: Vec<u32>,
    /// Free Jacobian entries of group g: `(local row, local free column, jac index)`.
    eptr: Vec<usize>,
    fent: Vec<(u32, u32, u32)>,
    /// Measured variables read by group g.
    mptr: Vec<usize>,
    mvars: Vec<u32>,
    /// Offsets of each group's `n x n` dense factor in [`Groups::factors`].
    qptr: Vec<usize>,
    max_rows: usize,
    max_cols: usize,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[parent[i as usize] as usize];
        parent[i as usize] = p;
        i = p;
    }
    i
}

impl Groups {
    /// The groups of `s`, or `None` when the normal form does not apply (a row reads no
    /// measured variable, a group is too large, no free variables, or `S` would fill in).
    pub(crate) fn new(s: &Structure) -> Option<Self> {
        let m = s.num_rows();
        let nb = s.num_blocks();
        if s.free.is_empty() || m == 0 {
            return None;
        }
        let mut parent: Vec<u32> = (0..m as u32).collect();
        let mut has_measured = vec![false; m];
        for im in 0..s.measured.len() {
            let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
            let Some(&(r0, _)) = l.first() else {
                continue;
            };
            for &(r, _) in l {
                has_measured[r as usize] = true;
                let (a, b) = (find(&mut parent, r0), find(&mut parent, r));
                if a != b {
                    parent[a.max(b) as usize] = a.min(b);
                }
            }
        }
        if !has_measured.iter().all(|&h| h) {
            return None;
        }
        // Group ids in order of first row; rows of a block share a group (every row of a block
        // lists the block's measured variables).
        let mut gid = vec![u32::MAX; m];
        let mut of_root = vec![u32::MAX; m];
        let mut count = Vec::new();
        for r in 0..m {
            let root = find(&mut parent, r as u32) as usize;
            if of_root[root] == u32::MAX {
                of_root[root] = count.len() as u32;
                count.push(0usize);
            }
            gid[r] = of_root[root];
            count[gid[r] as usize] += 1;
        }
        let ng = count.len();
        let max_rows = count.iter().copied().max().unwrap_or(0);
        if max_rows > MAX_GROUP_ROWS {
            return None;
        }
        let mut ptr = vec![0usize; ng + 1];
        for g in 0..ng {
            ptr[g + 1] = ptr[g] + count[g];
        }
        let mut next = ptr.clone();
        let mut rows = vec![0u32; m];
        let mut local = vec![0u32; m];
        for r in 0..m {
            let g = gid[r] as usize;
            local[r] = (next[g] - ptr[g]) as u32;
            rows[next[g]] = r as u32;
            next[g] += 1;
        }
        // Blocks per group (a block's first row decides).
        let mut bcount = vec![0usize; ng + 1];
        for bi in 0..nb {
            if s.row_ptr[bi + 1] > s.row_ptr[bi] {
                bcount[gid[s.row_ptr[bi]] as usize + 1] += 1;
            }
        }
        for g in 0..ng {
            bcount[g + 1] += bcount[g];
        }
        let mut bnext = bcount.clone();
        let mut gblocks = vec![0u32; bcount[ng]];
        for bi in 0..nb {
            if s.row_ptr[bi + 1] > s.row_ptr[bi] {
                let g = gid[s.row_ptr[bi]] as usize;
                gblocks[bnext[g]] = bi as u32;
                bnext[g] += 1;
            }
        }
        // Sized up front (the Jacobian's entry count bounds each list): growing them by
        // doubling copied and faulted in several GB on the largest groves.
        let jnnz = s.jac_ptr[nb];
        let with = |n: usize| {
            let mut v = Vec::with_capacity(n);
            v.push(0usize);
            v
        };
        let (mut fptr, mut fcols) = (with(ng + 1), Vec::with_capacity(jnnz));
        let (mut eptr, mut fent) = (with(ng + 1), Vec::with_capacity(jnnz));
        let (mut mptr, mut mvars) = (with(ng + 1), Vec::with_capacity(jnnz));
        let mut qptr = with(ng + 1);
        let mut max_cols = 0;
        let mut pairs = 0usize;
        let mut cols: Vec<u32> = Vec::new();
        for g in 0..ng {
            cols.clear();
            let start_m = mvars.len();
            for &bi in &gblocks[bcount[g]..bcount[g + 1]] {
                let bi = bi as usize;
                for &v in &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]] {
                    match s.roles[v as usize] {
                        Role::Free(f) => cols.push(f),
                        Role::Measured(im) => mvars.push(im),
                        Role::Fixed => {}
                    }
                }
            }
            cols.sort_unstable();
            cols.dedup();
            mvars[start_m..].sort_unstable();
            let mut w = start_m;
            for i in start_m..mvars.len() {
                if i == start_m || mvars[i] != mvars[w - 1] {
                    mvars[w] = mvars[i];
                    w += 1;
                }
            }
            mvars.truncate(w);
            for &bi in &gblocks[bcount[g]..bcount[g + 1]] {
                let bi = bi as usize;
                let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
                let k = vars.len();
                for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                    let lr = local[s.row_ptr[bi] + i];
                    for (j, &v) in vars.iter().enumerate() {
                        if let Role::Free(f) = s.roles[v as usize] {
                            let lc = cols.partition_point(|&c| c < f) as u32;
                            fent.push((lr, lc, (s.jac_ptr[bi] + i * k + j) as u32));
                        }
                    }
                }
            }
            let n = count[g];
            if mvars.len() - start_m < n {
                // Fewer measured variables than rows: Q_g is singular.
                return None;
            }
            max_cols = max_cols.max(cols.len());
            pairs += cols.len() * (cols.len() + 1) / 2;
            fcols.extend_from_slice(&cols);
            fptr.push(fcols.len());
            eptr.push(fent.len());
            mptr.push(mvars.len());
            qptr.push(qptr[g] + n * n);
        }
        if pairs > MAX_FILL_PER_JNZ * jnnz + s.free.len() {
            return None;
        }
        Some(Self {
            ptr,
            rows,
            local,
            fptr,
            fcols,
            eptr,
            fent,
            mptr,
            mvars,
            qptr,
            max_rows,
            max_cols,
        })
    }

    /// Number of groups.
    pub(crate) fn count(&self) -> usize {
        self.ptr.len() - 1
    }

    /// Size of the buffer of all group factors.
    pub(crate) fn factors_len(&self) -> usize {
        self.qptr[self.count()]
    }

    /// The pattern of `S`: `(row, col)` with `row <= col` per group pair, in the order
    /// [`Groups::fill`] produces values.
    pub(crate) fn pattern(&self, out: &mut Vec<(u32, u32)>) {
        out.reserve(
            (0..self.count())
                .map(|g| {
                    let n = self.fptr[g + 1] - self.fptr[g];
                    n * (n + 1) / 2
                })
                .sum(),
        );
        for g in 0..self.count() {
            let cols = &self.fcols[self.fptr[g]..self.fptr[g + 1]];
            for a in 0..cols.len() {
                for &cb in &cols[a..] {
                    out.push((cols[a], cb));
                }
            }
        }
    }

    /// The pattern of `S` over `nf` free variables, compressed (upper triangle, rows ascending
    /// in each column, every diagonal present) with the slot of every contribution in the
    /// order `[(0, 0), ..., (nf - 1, nf - 1)]` followed by [`Groups::pattern`]'s: what
    /// compressing that list gives, built without it. Column `j` holds the free variables
    /// `<= j` of the groups that read `j` (found through a transpose of the groups' columns,
    /// deduplicated with a marker), and a group's slots come from one merge of its columns
    /// with each of their row lists. On the 1000 x 1000 grove the list had 147 M
    /// contributions (1.2 GB) whose sort took most of the symbolic analysis.
    pub(crate) fn compressed_pattern(&self, nf: usize) -> (Vec<usize>, Vec<usize>, Vec<u32>) {
        let ng = self.count();
        // Groups reading each free variable.
        let mut gptr = vec![0usize; nf + 1];
        for &c in &self.fcols {
            gptr[c as usize + 1] += 1;
        }
        for j in 0..nf {
            gptr[j + 1] += gptr[j];
        }
        let mut next = gptr.clone();
        let mut gof = vec![0u32; self.fcols.len()];
        for g in 0..ng {
            for &c in &self.fcols[self.fptr[g]..self.fptr[g + 1]] {
                gof[next[c as usize]] = g as u32;
                next[c as usize] += 1;
            }
        }
        drop(next);
        let mut col_ptr = Vec::with_capacity(nf + 1);
        col_ptr.push(0usize);
        let mut row_idx: Vec<usize> = Vec::with_capacity(2 * self.fcols.len() + nf);
        let mut mark = vec![u32::MAX; nf];
        for j in 0..nf {
            let start = row_idx.len();
            mark[j] = j as u32;
            row_idx.push(j);
            for &g in &gof[gptr[j]..gptr[j + 1]] {
                let g = g as usize;
                for &c in &self.fcols[self.fptr[g]..self.fptr[g + 1]] {
                    if c as usize >= j {
                        break;
                    }
                    if mark[c as usize] != j as u32 {
                        mark[c as usize] = j as u32;
                        row_idx.push(c as usize);
                    }
                }
            }
            row_idx[start..].sort_unstable();
            col_ptr.push(row_idx.len());
        }
        drop((gptr, gof, mark));
        let pairs: usize = (0..ng)
            .map(|g| {
                let n = self.fptr[g + 1] - self.fptr[g];
                n * (n + 1) / 2
            })
            .sum();
        let mut slots = vec![0u32; nf + pairs];
        for j in 0..nf {
            slots[j] = (col_ptr[j + 1] - 1) as u32;
        }
        let mut base = nf;
        for g in 0..ng {
            let cols = &self.fcols[self.fptr[g]..self.fptr[g + 1]];
            let nc = cols.len();
            for (b, &cb) in cols.iter().enumerate() {
                // Rows cols[0..=b] of column cb, both lists ascending.
                let mut p = col_ptr[cb as usize];
                for (a, &ca) in cols[..=b].iter().enumerate() {
                    while row_idx[p] < ca as usize {
                        p += 1;
                    }
                    // Pair (a, b) sits at offset sum_{a' < a} (nc - a') + (b - a).
                    slots[base + a * nc - a * a.saturating_sub(1) / 2 + b - a] = p as u32;
                }
            }
            base += nc * (nc + 1) / 2;
        }
        (col_ptr, row_idx, slots)
    }

    /// Factor every `Q_g = J_m,g V J_m,g^T` into `factors` (dense lower Cholesky, row-major)
    /// and add `S_g = J_f,g^T Q_g^{-1} J_f,g` to `vals` through `slots` (one per pattern entry,
    /// in [`Groups::pattern`] order). Fails when a group's rows are dependent in their
    /// measured variables (e.g. a row whose measured derivatives all vanish).
    pub(crate) fn fill(
        &self,
        s: &Structure,
        jac: &[f64],
        factors: &mut [f64],
        vals: &mut [f64],
        slots: &[u32],
    ) -> Result<(), Error> {
        let mut y = vec![0.0; self.max_rows * self.max_cols];
        let mut e = 0usize;
        for g in 0..self.count() {
            let n = self.ptr[g + 1] - self.ptr[g];
            let nc = self.fptr[g + 1] - self.fptr[g];
            if n == 1 {
                // One row (an observation equation): Q_g is the scalar sum of J_m^2 V and S_g
                // the outer product of the free row over it.
                let mut q = 0.0;
                for &im in &self.mvars[self.mptr[g]..self.mptr[g + 1]] {
                    let im = im as usize;
                    for &(_, ja) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
                        let j = jac[ja as usize];
                        q += j * j * s.var[im];
                    }
                }
                if !(q.is_finite() && q > 0.0) {
                    return Err(self.dependent_row(g, 0));
                }
                factors[self.qptr[g]] = q.sqrt();
                let y = &mut y[..nc];
                y.fill(0.0);
                for &(_, lc, ji) in &self.fent[self.eptr[g]..self.eptr[g + 1]] {
                    y[lc as usize] += jac[ji as usize];
                }
                let inv = 1.0 / q;
                for a in 0..nc {
                    let ya = y[a] * inv;
                    for &yb in &y[a..nc] {
                        vals[slots[e] as usize] += ya * yb;
                        e += 1;
                    }
                }
                continue;
            }
            let q = &mut factors[self.qptr[g]..self.qptr[g + 1]];
            q.fill(0.0);
            for &im in &self.mvars[self.mptr[g]..self.mptr[g + 1]] {
                let im = im as usize;
                let v = s.var[im];
                let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
                for &(ra, ja) in l {
                    let la = self.local[ra as usize] as usize;
                    let jv = jac[ja as usize] * v;
                    for &(rb, jb) in l {
                        let lb = self.local[rb as usize] as usize;
                        if lb <= la {
                            q[la * n + lb] += jv * jac[jb as usize];
                        }
                    }
                }
            }
            cholesky(q, n).map_err(|k| self.dependent_row(g, k))?;
            let y = &mut y[..n * nc];
            self.lower_solve_free(g, q, jac, y);
            for a in 0..nc {
                for b in a..nc {
                    let mut acc = 0.0;
                    for r in 0..n {
                        acc += y[r * nc + a] * y[r * nc + b];
                    }
                    vals[slots[e] as usize] += acc;
                    e += 1;
                }
            }
        }
        Ok(())
    }

    /// `Y = L_g^{-1} J_f,g` into `y` (`n x nc`, row-major) for group `g`, with `l` the group's
    /// Cholesky factor `L_g`.
    fn lower_solve_free(&self, g: usize, l: &[f64], jac: &[f64], y: &mut [f64]) {
        let n = self.ptr[g + 1] - self.ptr[g];
        let nc = self.fptr[g + 1] - self.fptr[g];
        y.fill(0.0);
        for &(lr, lc, ji) in &self.fent[self.eptr[g]..self.eptr[g + 1]] {
            y[lr as usize * nc + lc as usize] += jac[ji as usize];
        }
        lower_solve(l, n, nc, y);
    }

    /// The error for row `k` of group `g` dependent on the group's earlier rows in its
    /// measured variables.
    fn dependent_row(&self, g: usize, k: usize) -> Error {
        let row = self.rows[self.ptr[g] + k];
        Error::Factorization(format!(
            "normal form: constraint row {row} is dependent in its measured variables"
        ))
    }

    /// The cofactors `Q_vv` of the corrections of every measured variable (indexed as
    /// `s.measured`): `Q_vv,i = V_i - (Q_xx)_ii`, from `sinv`, the entries of `S^{-1}` on
    /// [`Groups::pattern`] (in its order). With `u = V_i J_m,g e_i` over the rows of the
    /// group `g` reading `i`, `w = L_g^{-1} u` (`Q_g = L_g L_g^T`) and `t = Y_g^T w`
    /// (`Y_g = L_g^{-1} J_f,g`), the KKT system's inverse gives
    /// `Q_vv,i = |w|^2 - t^T (S^{-1})_gg t`: the group's own reduction minus what the free
    /// variables absorb. Measured variables read by no row get 0.
    pub(crate) fn correction_cofactors(
        &self,
        s: &Structure,
        jac: &[f64],
        factors: &[f64],
        sinv: &[f64],
    ) -> Vec<f64> {
        let mut qvv = vec![0.0; s.measured.len()];
        let mut y = vec![0.0; self.max_rows * self.max_cols];
        let mut si = vec![0.0; self.max_cols * self.max_cols];
        let (mut w, mut t) = (vec![0.0; self.max_rows], vec![0.0; self.max_cols]);
        let mut e = 0usize;
        for g in 0..self.count() {
            let n = self.ptr[g + 1] - self.ptr[g];
            let nc = self.fptr[g + 1] - self.fptr[g];
            let l = &factors[self.qptr[g]..self.qptr[g + 1]];
            let y = &mut y[..n * nc];
            self.lower_solve_free(g, l, jac, y);
            // The group's block of S^{-1}, symmetric.
            let si = &mut si[..nc * nc];
            for a in 0..nc {
                for b in a..nc {
                    si[a * nc + b] = sinv[e];
                    si[b * nc + a] = sinv[e];
                    e += 1;
                }
            }
            for &im in &self.mvars[self.mptr[g]..self.mptr[g + 1]] {
                let im = im as usize;
                let w = &mut w[..n];
                w.fill(0.0);
                for &(row, ja) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
                    w[self.local[row as usize] as usize] += s.var[im] * jac[ja as usize];
                }
                lower_solve(l, n, 1, w);
                let t = &mut t[..nc];
                for (c, tc) in t.iter_mut().enumerate() {
                    *tc = (0..n).map(|r| y[r * nc + c] * w[r]).sum();
                }
                let absorbed: f64 = (0..nc)
                    .map(|a| t[a] * (0..nc).map(|b| si[a * nc + b] * t[b]).sum::<f64>())
                    .sum();
                qvv[im] = w.iter().map(|v| v * v).sum::<f64>() - absorbed;
            }
        }
        qvv
    }

    /// `rhs_f += J_f^T Q^{-1} b` (group by group).
    pub(crate) fn add_jft_qinv(&self, jac: &[f64], factors: &[f64], b: &[f64], rhs_f: &mut [f64]) {
        let mut t = vec![0.0; self.max_rows];
        for g in 0..self.count() {
            let rows = &self.rows[self.ptr[g]..self.ptr[g + 1]];
            let n = rows.len();
            if rows.iter().all(|&r| b[r as usize] == 0.0) {
                // Unit right-hand sides (redundancy numbers, covariances) touch one group.
                continue;
            }
            for (i, &r) in rows.iter().enumerate() {
                t[i] = b[r as usize];
            }
            cholesky_solve(&factors[self.qptr[g]..self.qptr[g + 1]], n, &mut t[..n]);
            let cols = &self.fcols[self.fptr[g]..self.fptr[g + 1]];
            for &(lr, lc, ji) in &self.fent[self.eptr[g]..self.eptr[g + 1]] {
                rhs_f[cols[lc as usize] as usize] += jac[ji as usize] * t[lr as usize];
            }
        }
    }

    /// `lambda = Q^{-1} (J_f x_f - b)` (group by group).
    pub(crate) fn multipliers(
        &self,
        jac: &[f64],
        factors: &[f64],
        x_f: &[f64],
        b: &[f64],
        lambda: &mut [f64],
    ) {
        let mut t = vec![0.0; self.max_rows];
        for g in 0..self.count() {
            let rows = &self.rows[self.ptr[g]..self.ptr[g + 1]];
            let n = rows.len();
            for (i, &r) in rows.iter().enumerate() {
                t[i] = -b[r as usize];
            }
            let cols = &self.fcols[self.fptr[g]..self.fptr[g + 1]];
            for &(lr, lc, ji) in &self.fent[self.eptr[g]..self.eptr[g + 1]] {
                t[lr as usize] += jac[ji as usize] * x_f[cols[lc as usize] as usize];
            }
            cholesky_solve(&factors[self.qptr[g]..self.qptr[g + 1]], n, &mut t[..n]);
            for (i, &r) in rows.iter().enumerate() {
                lambda[r as usize] = t[i];
            }
        }
    }
}

/// Forward substitution `Y <- L^{-1} Y` in place, `L` the lower triangle of the row-major
/// `n x n` matrix `l`, `Y` row-major `n x m`.
fn lower_solve(l: &[f64], n: usize, m: usize, y: &mut [f64]) {
    for r in 0..n {
        for k in 0..r {
            let lrk = l[r * n + k];
            if lrk != 0.0 {
                for c in 0..m {
                    y[r * m + c] -= lrk * y[k * m + c];
                }
            }
        }
        let d = l[r * n + r];
        for c in 0..m {
            y[r * m + c] /= d;
        }
    }
}

/// In-place dense Cholesky `A = L L^T` of the lower triangle of the row-major `n x n` matrix
/// `a`. On a non-positive (or relatively tiny, or non-finite) pivot, the index of its row.
fn cholesky(a: &mut [f64], n: usize) -> Result<(), usize> {
    for j in 0..n {
        let diag = a[j * n + j];
        let mut d = diag;
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d.is_finite() && d > PIVOT_REL * diag.abs() && d > 0.0) {
            return Err(j);
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
    }
    Ok(())
}

/// Solve `L L^T x = b` in place with the factor from [`cholesky`].
fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    if n == 1 {
        b[0] /= l[0] * l[0];
        return;
    }
    for i in 0..n {
        let mut v = b[i];
        for k in 0..i {
            v -= l[i * n + k] * b[k];
        }
        b[i] = v / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for k in i + 1..n {
            v -= l[k * n + i] * b[k];
        }
        b[i] = v / l[i * n + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_cholesky_solves_and_rejects_singular() {
        // A = [[4, 2, 0], [2, 5, 1], [0, 1, 3]] (lower triangle used).
        let a = [4.0, 0.0, 0.0, 2.0, 5.0, 0.0, 0.0, 1.0, 3.0];
        let mut l = a;
        cholesky(&mut l, 3).unwrap();
        let x_true = [1.0, -2.0, 0.5];
        let full = [[4.0, 2.0, 0.0], [2.0, 5.0, 1.0], [0.0, 1.0, 3.0]];
        let mut b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| full[i][j] * x_true[j]).sum())
            .collect();
        cholesky_solve(&l, 3, &mut b);
        for i in 0..3 {
            assert!((b[i] - x_true[i]).abs() < 1e-14);
        }
        // Rank one: the second pivot vanishes.
        let mut s = [1.0, 0.0, 2.0, 4.0];
        assert_eq!(cholesky(&mut s, 2), Err(1));
        let mut z = [0.0];
        assert_eq!(cholesky(&mut z, 1), Err(0));
    }
}
