//! The single-precision preconditioner factored on two cores: the elimination tree's top
//! separator splits the matrix into two halves that share nothing but the separator,
//!
//! ```text
//!     [ A_11   0    A_13 ]          M_h = [ A_hh  A_h3 ]
//! K = [  0    A_22  A_23 ]                [ A_3h  A_33 ]   (h = 1, 2)
//!     [ A_31  A_32  A_33 ]
//! ```
//!
//! Each half `M_h` is factored on its own thread (`LL^T`, faer's supernodal Cholesky, in the
//! order of the whole matrix's factor, so its columns of `L_hh`, `L_3h` are those of `K`'s
//! factor), and its trailing block `L_h33` gives `T_h = L_h33 L_h33^T = A_33 - A_3h A_hh^{-1}
//! A_h3`. The separator's Schur complement is `S = T_1 + T_2 - A_33`, factored densely. Solves
//! run the halves' triangular solves in parallel with the separator's in between:
//! `L_3h y_h = -L_h33 w_h` where `[y_h; w_h]` is `M_h`'s forward solve of `[b_h; 0]`, and
//! `M_h`'s backward solve of `[y_h; L_h33^T x_3]` returns `[x_h; x_3]`.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltParams, LltRegularization};
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky, supernodal::SupernodalLltRef,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, Mat, MatMut, Par, Side, Spec};

use super::SINGLE_EPS;

/// Below this dimension the split does not pay for its threads.
pub(super) const SPLIT_MIN_DIM: usize = 10_000;
/// Largest separator factored densely (its `n^2` single-precision entries three times over).
const MAX_SEPARATOR: usize = 4096;
/// The lighter half must carry at least this fraction of the two halves' factorisation work.
const MIN_BALANCE: f64 = 0.3;

/// No dynamic regularisation: a pivot that is not positive fails the factorisation.
const NO_REGULARIZATION: LltRegularization<f32> = LltRegularization {
    dynamic_regularization_delta: 0.0,
    dynamic_regularization_epsilon: 0.0,
};

/// A diagonal entry `sqrt(d)` of an `LL^T` factor whose pivot `d` the single precision
/// resolves: finite and `d >= SINGLE_EPS` (the rule of [`super::SymSystem::factor_single`]).
fn pivot_ok(l: f32) -> bool {
    l.is_finite() && l * l >= SINGLE_EPS
}

/// Push a triple onto three lists (a fold step).
fn push3<A, B, C>(
    (mut a, mut b, mut c): (Vec<A>, Vec<B>, Vec<C>),
    (x, y, z): (A, B, C),
) -> (Vec<A>, Vec<B>, Vec<C>) {
    a.push(x);
    b.push(y);
    c.push(z);
    (a, b, c)
}

/// One half `M_h` of the split: its own columns, then the separator.
struct Half {
    /// Indices (of the whole matrix) of the half's own columns, in elimination order.
    own: Vec<usize>,
    /// Upper triangle of `M_h`, local indices.
    pattern: SymbolicSparseColMat<usize>,
    /// Per local stored entry: the index of its value in the whole matrix's.
    src: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f32>,
    l: Vec<f32>,
    mem: MemBuffer,
    /// `L_h33`, dense lower triangle (separator x separator).
    trail: Mat<f32>,
}

/// The split factor; see the module documentation.
pub(super) struct Split {
    halves: [Half; 2],
    /// Indices of the separator, in elimination order.
    sep: Vec<usize>,
    /// `A_33`'s stored entries: (separator row, separator column, value index), row <= col.
    a33: Vec<(usize, usize, usize)>,
    /// Dense lower Cholesky factor of `S`.
    l_ss: Mat<f32>,
}

/// The supernodal layout of a symbolic factor, if it is supernodal.
fn supernodal(
    s: &SymbolicCholesky<usize>,
) -> Option<&faer::sparse::linalg::cholesky::supernodal::SymbolicSupernodalCholesky<usize>> {
    match s.raw() {
        SymbolicCholeskyRaw::Supernodal(sn) => Some(sn),
        SymbolicCholeskyRaw::Simplicial(_) => None,
    }
}

impl Split {
    /// Plan the split of the matrix with upper-triangle `pattern` whose symbolic factor
    /// (in its elimination order) is `symbolic`: `None` when its elimination tree does not branch below a separator of at most [`MAX_SEPARATOR`]
    /// columns, or the two halves are unbalanced.
    pub(super) fn plan(
        pattern: &SymbolicSparseColMat<usize>,
        symbolic: &SymbolicCholesky<usize>,
    ) -> Option<Split> {
        let n = pattern.nrows();
        let fwd: Vec<usize> = match symbolic.perm() {
            Some(p) => p.arrays().0.to_vec(),
            None => (0..n).collect(),
        };
        // The factor's nodes (supernodes, or columns of a simplicial factor) in elimination
        // order, children first: their columns and their rows below the diagonal block.
        let (begin, end, below_rows): (Vec<usize>, Vec<usize>, Vec<&[usize]>) = match symbolic.raw()
        {
            SymbolicCholeskyRaw::Supernodal(sn) => (0..sn.n_supernodes())
                .map(|s| {
                    let p = sn.col_ptr_for_row_idx()[s];
                    (
                        sn.supernode_begin()[s],
                        sn.supernode_end()[s],
                        &sn.row_idx()[p..p + sn.nnz_per_super()[s]],
                    )
                })
                .fold((Vec::new(), Vec::new(), Vec::new()), push3),
            SymbolicCholeskyRaw::Simplicial(sm) => (0..n)
                .map(|j| {
                    let col = &sm.row_idx()[sm.col_ptr()[j]..sm.col_ptr()[j + 1]];
                    let k = col.partition_point(|&i| i <= j);
                    (j, j + 1, &col[k..])
                })
                .fold((Vec::new(), Vec::new(), Vec::new()), push3),
        };
        let nsup = begin.len();
        let mut col_sup = vec![0usize; n];
        for s in 0..nsup {
            col_sup[begin[s]..end[s]].fill(s);
        }
        // The elimination tree of the nodes: a node's parent holds its first row below the
        // diagonal block.
        let rows_of = |s: usize| below_rows[s];
        let parent: Vec<Option<usize>> = (0..nsup)
            .map(|s| rows_of(s).first().map(|&r| col_sup[r]))
            .collect();
        let mut work = vec![0.0f64; nsup];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); nsup];
        for s in 0..nsup {
            let (c, r) = ((end[s] - begin[s]) as f64, rows_of(s).len() as f64);
            work[s] += c * (c + r) * (c + r);
            if let Some(p) = parent[s] {
                work[p] += work[s];
                children[p].push(s);
            }
        }
        // Down the chain from the root while it does not branch: the separator.
        let roots: Vec<usize> = (0..nsup).filter(|&s| parent[s].is_none()).collect();
        let mut chain = Vec::new();
        let mut below = roots;
        while below.len() == 1 {
            let s = below[0];
            chain.push(s);
            below = children[s].clone();
        }
        if below.is_empty() {
            return None;
        }
        // The subtrees into two groups, heaviest first onto the lighter group.
        below.sort_by(|&a, &b| work[b].total_cmp(&work[a]));
        let mut groups: [(f64, Vec<usize>); 2] = [(0.0, Vec::new()), (0.0, Vec::new())];
        for s in below {
            let g = usize::from(groups[1].0 < groups[0].0);
            groups[g].0 += work[s];
            groups[g].1.push(s);
        }
        let total = groups[0].0 + groups[1].0;
        if !(total > 0.0 && groups[0].0.min(groups[1].0) >= MIN_BALANCE * total) {
            return None;
        }
        // The columns of the nodes `tops` (and of their subtrees if `subtrees`), as indices of
        // the matrix in elimination order.
        let columns = |tops: &[usize], subtrees: bool| {
            let mut cols = Vec::new();
            let mut stack = tops.to_vec();
            while let Some(s) = stack.pop() {
                cols.extend(begin[s]..end[s]);
                if subtrees {
                    stack.extend(&children[s]);
                }
            }
            cols.sort_unstable();
            cols.into_iter().map(|k| fwd[k]).collect::<Vec<usize>>()
        };
        let sep = columns(&chain, false);
        if sep.len() > MAX_SEPARATOR {
            return None;
        }
        let mut local_sep = vec![usize::MAX; n];
        for (k, &i) in sep.iter().enumerate() {
            local_sep[i] = k;
        }
        let cp = pattern.col_ptr();
        let ri = pattern.row_idx();
        let mut a33 = Vec::new();
        for j in 0..n {
            for (p, &i) in ri.iter().enumerate().take(cp[j + 1]).skip(cp[j]) {
                let (a, b) = (local_sep[i], local_sep[j]);
                if a != usize::MAX && b != usize::MAX {
                    a33.push((a.min(b), a.max(b), p));
                }
            }
        }
        let [(_, g0), (_, g1)] = groups;
        // The halves' patterns and symbolic analyses, one per thread.
        let (own0, own1) = (columns(&g0, true), columns(&g1, true));
        let (h0, h1) = std::thread::scope(|sc| {
            let t = sc.spawn(|| Half::new(pattern, own0, &sep));
            let h1 = Half::new(pattern, own1, &sep);
            (t.join().ok().flatten(), h1)
        });
        let (h0, h1) = (h0?, h1?);
        let ns = sep.len();
        Some(Split {
            halves: [h0, h1],
            sep,
            a33,
            l_ss: Mat::zeros(ns, ns),
        })
    }

    /// The first half's first column (a test hook).
    #[cfg(test)]
    pub(super) fn first_own(&self) -> usize {
        self.halves[0].own[0]
    }

    /// Dimension of the separator.
    pub(super) fn separator_len(&self) -> usize {
        self.sep.len()
    }

    /// Factor the current (equilibrated) values `scaled` in single precision. False when a
    /// pivot of either half or of the separator is not positive and above [`SINGLE_EPS`].
    pub(super) fn factor(&mut self, scaled: &[f64]) -> bool {
        let ns = self.sep.len();
        let [h0, h1] = &mut self.halves;
        let (ok0, ok1) = std::thread::scope(|sc| {
            let t = sc.spawn(|| h0.factor(scaled, ns));
            let ok1 = h1.factor(scaled, ns);
            (t.join().unwrap_or(false), ok1)
        });
        if !(ok0 && ok1) {
            return false;
        }
        // S = T_1 + T_2 - A_33 (lower triangle).
        let mut s = Mat::<f32>::zeros(ns, ns);
        for h in &self.halves {
            faer::linalg::matmul::triangular::matmul(
                s.as_mut(),
                faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                faer::Accum::Add,
                h.trail.as_ref(),
                faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                h.trail.transpose(),
                faer::linalg::matmul::triangular::BlockStructure::TriangularUpper,
                1.0f32,
                Par::Seq,
            );
        }
        for &(a, b, p) in &self.a33 {
            s[(b, a)] -= scaled[p] as f32;
        }
        let mut mem = MemBuffer::new(
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f32>(
                ns,
                Par::Seq,
                Spec::<LltParams, f32>::default(),
            ),
        );
        let r = faer::linalg::cholesky::llt::factor::cholesky_in_place(
            s.as_mut(),
            NO_REGULARIZATION,
            Par::Seq,
            MemStack::new(&mut mem),
            Spec::<LltParams, f32>::default(),
        );
        if r.is_err() || !(0..ns).all(|k| pivot_ok(s[(k, k)])) {
            return false;
        }
        self.l_ss = s;
        true
    }

    /// `x <- K^{-1} x` with the split factor (single precision inside).
    pub(super) fn solve(&self, x: &mut [f64]) {
        let ns = self.sep.len();
        let [h0, h1] = &self.halves;
        // Forward: each half's y_h, and L_3h y_h.
        let (mut v0, mut v1) = (h0.gather(x, ns), h1.gather(x, ns));
        let (t0, t1) = std::thread::scope(|sc| {
            let t = sc.spawn(|| h0.forward(&mut v0, ns));
            let t1 = h1.forward(&mut v1, ns);
            (t.join(), t1)
        });
        let Ok(t0) = t0 else {
            x.fill(f64::NAN);
            return;
        };
        // The separator: L_ss L_ss^T x_3 = b_3 - L_31 y_1 - L_32 y_2.
        let mut r = Mat::<f32>::from_fn(ns, 1, |k, _| x[self.sep[k]] as f32 - t0[k] - t1[k]);
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            self.l_ss.as_ref(),
            r.as_mut(),
            Par::Seq,
        );
        faer::linalg::triangular_solve::solve_upper_triangular_in_place(
            self.l_ss.transpose(),
            r.as_mut(),
            Par::Seq,
        );
        let x3: Vec<f32> = (0..ns).map(|k| r[(k, 0)]).collect();
        // Backward: each half's x_h.
        let done = std::thread::scope(|sc| {
            let t = sc.spawn(|| h0.backward(&mut v0, &x3));
            h1.backward(&mut v1, &x3);
            t.join().is_ok()
        });
        if !done {
            x.fill(f64::NAN);
            return;
        }
        for (h, v) in [(h0, &v0), (h1, &v1)] {
            for (k, &i) in h.own.iter().enumerate() {
                x[i] = f64::from(v[k]);
            }
        }
        for (k, &i) in self.sep.iter().enumerate() {
            x[i] = f64::from(x3[k]);
        }
    }
}

impl Half {
    /// `M_h` of the whole matrix's upper-triangle `pattern`, with own columns `own` (in
    /// elimination order) and the separator `sep`; its symbolic factor in that order.
    fn new(pattern: &SymbolicSparseColMat<usize>, own: Vec<usize>, sep: &[usize]) -> Option<Half> {
        let n = pattern.nrows();
        let m = own.len() + sep.len();
        let mut local = vec![usize::MAX; n];
        for (k, &i) in own.iter().chain(sep).enumerate() {
            local[i] = k;
        }
        let cp = pattern.col_ptr();
        let ri = pattern.row_idx();
        // Count, then place, the entries by local column (upper: local row <= local column).
        let mut count = vec![0usize; m + 1];
        let each = |f: &mut dyn FnMut(usize, usize, usize)| {
            for j in 0..n {
                let lj = local[j];
                if lj == usize::MAX {
                    continue;
                }
                for (p, &i) in ri.iter().enumerate().take(cp[j + 1]).skip(cp[j]) {
                    let li = local[i];
                    if li != usize::MAX {
                        f(li.min(lj), li.max(lj), p);
                    }
                }
            }
        };
        each(&mut |_, c, _| count[c + 1] += 1);
        for c in 0..m {
            count[c + 1] += count[c];
        }
        let nnz = count[m];
        let mut next = count.clone();
        let mut entries = vec![(0usize, 0usize); nnz];
        each(&mut |r, c, p| {
            entries[next[c]] = (r, p);
            next[c] += 1;
        });
        for c in 0..m {
            entries[count[c]..count[c + 1]].sort_unstable_by_key(|e| e.0);
        }
        let (rows, src): (Vec<usize>, Vec<usize>) = entries.into_iter().unzip();
        let pattern = SymbolicSparseColMat::<usize>::new_checked(m, m, count, None, rows);
        let id: Vec<usize> = (0..m).collect();
        let symbolic = factorize_symbolic_cholesky(
            pattern.as_ref(),
            Side::Upper,
            SymmetricOrdering::Custom(PermRef::new_checked(&id, &id, m)),
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .ok()?;
        supernodal(&symbolic)?;
        let req = symbolic
            .factorize_numeric_llt_scratch::<f32>(Par::Seq, Spec::default())
            .or(symbolic.solve_in_place_scratch::<f32>(1, Par::Seq));
        Some(Half {
            own,
            pattern,
            src,
            values: Vec::new(),
            l: Vec::new(),
            mem: MemBuffer::new(req),
            trail: Mat::zeros(0, 0),
            symbolic,
        })
    }

    fn factor(&mut self, scaled: &[f64], ns: usize) -> bool {
        self.values.clear();
        self.values
            .extend(self.src.iter().map(|&p| scaled[p] as f32));
        if self.l.len() != self.symbolic.len_val() {
            self.l = vec![0.0; self.symbolic.len_val()];
        }
        let a = SparseColMatRef::new(self.pattern.as_ref(), &self.values);
        let r = self.symbolic.factorize_numeric_llt(
            &mut self.l,
            a,
            Side::Upper,
            NO_REGULARIZATION,
            Par::Seq,
            MemStack::new(&mut self.mem),
            Spec::<LltParams, f32>::default(),
        );
        if r.is_err() {
            return false;
        }
        let Some(sn) = supernodal(&self.symbolic) else {
            return false;
        };
        let no = self.own.len();
        self.trail = Mat::zeros(ns, ns);
        let llt = SupernodalLltRef::new(sn, &self.l);
        for s in 0..sn.n_supernodes() {
            let node = llt.supernode(s);
            let (b, e) = (sn.supernode_begin()[s], sn.supernode_end()[s]);
            let ls = node.val();
            for c in 0..e - b {
                if !pivot_ok(ls[(c, c)]) {
                    return false;
                }
            }
            if e <= no {
                continue;
            }
            let pat = node.pattern();
            for j in b.max(no)..e {
                let c = j - b;
                for r in c..e - b {
                    self.trail[(b + r - no, j - no)] = ls[(r, c)];
                }
                for (k, &row) in pat.iter().enumerate() {
                    self.trail[(row - no, j - no)] = ls[(e - b + k, c)];
                }
            }
        }
        true
    }

    /// `[b_h; 0]` in local order.
    fn gather(&self, x: &[f64], ns: usize) -> Vec<f32> {
        let mut v: Vec<f32> = self.own.iter().map(|&i| x[i] as f32).collect();
        v.resize(self.own.len() + ns, 0.0);
        v
    }

    /// Forward solve of `v = [b_h; 0]` into `[y_h; w_h]`; returns `L_3h y_h = -L_h33 w_h`.
    fn forward(&self, v: &mut [f32], ns: usize) -> Vec<f32> {
        let Some(sn) = supernodal(&self.symbolic) else {
            return vec![f32::NAN; ns];
        };
        let m = v.len();
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f32>(1, Par::Seq));
        SupernodalLltRef::new(sn, &self.l).l_solve_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(v, m, 1),
            Par::Seq,
            MemStack::new(&mut mem),
        );
        let w = &v[self.own.len()..];
        (0..ns)
            .map(|a| -(0..=a).map(|b| self.trail[(a, b)] * w[b]).sum::<f32>())
            .collect()
    }

    /// Backward solve of `[y_h; L_h33^T x_3]` (the forward result `v` with its separator part
    /// replaced) into `[x_h; x_3]`.
    fn backward(&self, v: &mut [f32], x3: &[f32]) {
        let Some(sn) = supernodal(&self.symbolic) else {
            v.fill(f32::NAN);
            return;
        };
        let no = self.own.len();
        let ns = x3.len();
        for b in 0..ns {
            v[no + b] = (b..ns).map(|a| self.trail[(a, b)] * x3[a]).sum();
        }
        let m = v.len();
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f32>(1, Par::Seq));
        SupernodalLltRef::new(sn, &self.l).l_transpose_solve_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(v, m, 1),
            Par::Seq,
            MemStack::new(&mut mem),
        );
    }
}

impl std::fmt::Debug for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Split")
            .field(
                "halves",
                &[self.halves[0].own.len(), self.halves[1].own.len()],
            )
            .field("separator", &self.sep.len())
            .finish()
    }
}
