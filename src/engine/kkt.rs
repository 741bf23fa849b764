//! The problem's fixed structure (index maps, Jacobian layout) and the KKT systems built on it.
//!
//! Two strategies, both on the same [`SymSystem`] (sign-regularised LDL^T):
//!
//! * **Reduced** (default for Gauss-Newton). With `H = W = diag(1/V)` on the measured
//!   variables, the measured step is eliminated in closed form,
//!   `dx_m = -r - V J_m^T lambda` (`r = x_m - z`), leaving the quasi-definite system in
//!   (free, multipliers)
//!
//!   ```text
//!   [ 0     J_f^T          ] [dx_f  ]   [ 0            ]
//!   [ J_f  -J_m V J_m^T    ] [lambda] = [ -c + J_m r   ]
//!   ```
//!
//!   which, with no free variables, is the (negated) normal matrix of the classic condition
//!   adjustment. Its size is `free + rows`, but `J_m V J_m^T` couples every pair of rows that
//!   read a common measured variable, so it fills in when measured variables are read by many
//!   blocks (the "inline" formulations).
//! * **Normal** (Gauss-Newton when every group of rows sharing measured variables is small,
//!   e.g. observation equations): the multipliers are eliminated as well, leaving the
//!   positive definite normal matrix `S = J_f^T (J_m V J_m^T)^{-1} J_f` in the free variables
//!   only (see [`super::normal`]).
//! * **Full**: `[[H, J^T], [J, 0]]` in (measured, free, multipliers); `H = W` (Gauss-Newton) or
//!   `W + sum lambda_k Hess c_k` (exact Hessian, which always uses this form).
//!
//! Entries are generated in one canonical order; the slot of each entry in the compressed
//! matrix is computed once ([`SymSystem::new`]) and values are refilled per iteration.

use super::linalg::{Ordering, SolveInfo, SymSystem};
use super::normal::Groups;
use super::{Error, Problem, VarKind};

/// Not a column of the system (fixed variable).
pub(crate) const NONE: u32 = u32::MAX;

/// Which KKT form a system uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Form {
    Reduced,
    Normal,
    Full { hessian: bool },
}

/// Role of a variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Role {
    Measured(u32),
    Free(u32),
    Fixed,
}

/// Index maps and Jacobian layout of a problem.
pub(crate) struct Structure {
    pub(crate) roles: Vec<Role>,
    /// Variable ids of measured / free variables, by their index.
    pub(crate) measured: Vec<u32>,
    pub(crate) free: Vec<u32>,
    pub(crate) obs: Vec<f64>,
    pub(crate) var: Vec<f64>,
    /// Per block: offsets into `bvars`, residual rows and the flat Jacobian.
    pub(crate) var_ptr: Vec<usize>,
    pub(crate) bvars: Vec<u32>,
    pub(crate) row_ptr: Vec<usize>,
    pub(crate) jac_ptr: Vec<usize>,
    pub(crate) max_arity: usize,
    /// Transpose of the measured part of J: per measured variable, (row, jac index).
    pub(crate) mt_ptr: Vec<usize>,
    pub(crate) mt: Vec<(u32, u32)>,
    /// The caller's elimination order of the free variables, completed (see
    /// [`Problem::set_elimination_order`]): `free_order[k]` is the free index eliminated k-th.
    pub(crate) free_order: Option<Vec<usize>>,
}

impl Structure {
    pub(crate) fn new(problem: &Problem) -> Self {
        let mut roles = Vec::with_capacity(problem.vars.len());
        let (mut measured, mut free, mut obs, mut var) = (vec![], vec![], vec![], vec![]);
        for (i, v) in problem.vars.iter().enumerate() {
            roles.push(match v.kind {
                VarKind::Measured { obs: z, var: s } => {
                    measured.push(i as u32);
                    obs.push(z);
                    var.push(s);
                    Role::Measured((measured.len() - 1) as u32)
                }
                VarKind::Free { .. } => {
                    free.push(i as u32);
                    Role::Free((free.len() - 1) as u32)
                }
                VarKind::Fixed { .. } => Role::Fixed,
            });
        }
        let nb = problem.blocks.len();
        let mut var_ptr = Vec::with_capacity(nb + 1);
        let mut row_ptr = Vec::with_capacity(nb + 1);
        let mut jac_ptr = Vec::with_capacity(nb + 1);
        let mut bvars = Vec::with_capacity(problem.block_vars.len());
        var_ptr.push(0);
        row_ptr.push(0);
        jac_ptr.push(0);
        let mut max_arity = 0;
        let mut mcount = vec![0usize; measured.len() + 1];
        for b in &problem.blocks {
            let k = b.vars.len();
            let r = b.block.residuals();
            max_arity = max_arity.max(k);
            bvars.extend(problem.vars_of(b).iter().map(|v| v.0 as u32));
            var_ptr.push(bvars.len());
            row_ptr.push(row_ptr[row_ptr.len() - 1] + r);
            jac_ptr.push(jac_ptr[jac_ptr.len() - 1] + r * k);
            for v in problem.vars_of(b) {
                if let Role::Measured(im) = roles[v.0] {
                    mcount[im as usize + 1] += r;
                }
            }
        }
        for i in 0..measured.len() {
            mcount[i + 1] += mcount[i];
        }
        let mut mt = vec![(0u32, 0u32); mcount[measured.len()]];
        let mut next = mcount.clone();
        for bi in 0..nb {
            let vars = &bvars[var_ptr[bi]..var_ptr[bi + 1]];
            let k = vars.len();
            let r = row_ptr[bi + 1] - row_ptr[bi];
            for i in 0..r {
                for (j, &v) in vars.iter().enumerate() {
                    if let Role::Measured(im) = roles[v as usize] {
                        let im = im as usize;
                        mt[next[im]] = ((row_ptr[bi] + i) as u32, (jac_ptr[bi] + i * k + j) as u32);
                        next[im] += 1;
                    }
                }
            }
        }
        let free_order = problem.elimination_order.as_ref().map(|order| {
            let mut placed = vec![false; free.len()];
            let mut fwd = Vec::with_capacity(free.len());
            for v in order {
                if let Some(&Role::Free(f)) = roles.get(v.0)
                    && !placed[f as usize]
                {
                    placed[f as usize] = true;
                    fwd.push(f as usize);
                }
            }
            fwd.extend((0..free.len()).filter(|&f| !placed[f]));
            fwd
        });
        Self {
            free_order,
            roles,
            measured,
            free,
            obs,
            var,
            var_ptr,
            bvars,
            row_ptr,
            jac_ptr,
            max_arity,
            mt_ptr: mcount,
            mt,
        }
    }

    pub(crate) fn num_rows(&self) -> usize {
        self.row_ptr[self.row_ptr.len() - 1]
    }

    pub(crate) fn num_blocks(&self) -> usize {
        self.row_ptr.len() - 1
    }

    /// Number of entries of `J_m V J_m^T` contributions (a measure of the reduced fill).
    pub(crate) fn reduced_pairs(&self) -> usize {
        (0..self.measured.len())
            .map(|i| {
                let l = self.mt_ptr[i + 1] - self.mt_ptr[i];
                l * (l + 1) / 2
            })
            .sum()
    }

    /// Column of variable `v` in a system of the given form.
    fn col(&self, v: u32, form: Form) -> u32 {
        match (self.roles[v as usize], form) {
            (Role::Fixed, _) => NONE,
            (Role::Measured(_), Form::Reduced | Form::Normal) => NONE,
            (Role::Free(f), Form::Reduced | Form::Normal) => f,
            (Role::Measured(m), Form::Full { .. }) => m,
            (Role::Free(f), Form::Full { .. }) => self.measured.len() as u32 + f,
        }
    }
}

/// Relative residual of a solve with a stale normal-form factor outside the step (second-order
/// corrections).
const STALE_APPLY_TOL: f64 = 1e-12;

/// Normal matrices at least this large are ordered by nested dissection, smaller ones by AMD.
const ND_MIN_DIM: usize = 20_000;

fn normal_ordering(dim: usize) -> Ordering {
    if dim >= ND_MIN_DIM {
        Ordering::NestedDissection
    } else {
        Ordering::Amd
    }
}

/// A KKT system of one form over a structure.
pub(crate) struct Kkt {
    pub(crate) form: Form,
    pub(crate) sys: SymSystem,
    slots: Vec<u32>,
    /// Number of variable columns (free for Reduced; measured + free for Full).
    nv: usize,
    /// Per J entry of a non-fixed (Full) / free (Reduced) variable: its jac index.
    jac_list: Vec<u32>,
    /// Full form: per block, the (a, b) local pairs kept (Hessian and augmentation pattern).
    hess_pairs: Vec<(u32, u32, u32)>,
    /// Augmented-Lagrangian weight of the full form: `H + rho J^T J` (rhs `+ rho J^T b`), an
    /// equivalent system whose (1,1) block is positive definite for a well-posed problem, so
    /// the LDL^T is stable in any elimination order. Set by [`Kkt::fill`].
    rho: f64,
    /// Normal form: the row groups and their dense `Q_g` factors (refilled per iteration).
    groups: Option<Groups>,
    factors: Vec<f64>,
    /// The step's right-hand-side vectors (measured, rows), kept between iterations: on a
    /// large grove each is tens of megabytes, faulted in afresh when allocated per step.
    step_scratch: std::sync::Mutex<(Vec<f64>, Vec<f64>)>,
}

impl Kkt {
    pub(crate) fn new(s: &Structure, form: Form) -> Result<Self, Error> {
        if form == Form::Normal {
            return Self::new_normal(s);
        }
        let m = s.num_rows();
        let nv = match form {
            Form::Reduced | Form::Normal => s.free.len(),
            Form::Full { .. } => s.measured.len() + s.free.len(),
        };
        let dim = nv + m;
        let mut entries: Vec<(u32, u32)> = Vec::new();
        for i in 0..dim {
            entries.push((i as u32, i as u32));
        }
        let mut jac_list = Vec::new();
        for bi in 0..s.num_blocks() {
            let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
            let k = vars.len();
            for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                let row = (nv + s.row_ptr[bi] + i) as u32;
                for (j, &v) in vars.iter().enumerate() {
                    let c = s.col(v, form);
                    if c != NONE {
                        entries.push((c, row));
                        jac_list.push((s.jac_ptr[bi] + i * k + j) as u32);
                    }
                }
            }
        }
        let mut hess_pairs = Vec::new();
        match form {
            Form::Normal => {}
            Form::Reduced => {
                for im in 0..s.measured.len() {
                    let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
                    for a in 0..l.len() {
                        for b in a..l.len() {
                            entries.push((nv as u32 + l[a].0, nv as u32 + l[b].0));
                        }
                    }
                }
            }
            Form::Full { .. } => {
                // Pattern of the Hessian and of the augmentation J^T J: pairs within a block.
                for bi in 0..s.num_blocks() {
                    let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
                    for a in 0..vars.len() {
                        for b in a..vars.len() {
                            let (ca, cb) = (s.col(vars[a], form), s.col(vars[b], form));
                            if ca != NONE && cb != NONE {
                                entries.push((ca.min(cb), ca.max(cb)));
                                hess_pairs.push((bi as u32, a as u32, b as u32));
                            }
                        }
                    }
                }
            }
        }
        let signs: Vec<i8> = (0..dim).map(|i| if i < nv { 1 } else { -1 }).collect();
        // Structurally zero diagonal entries, paired for elimination with a neighbour (see
        // `SymSystem::with_pivot_pairs`): the free block of the reduced form (and rows that read
        // no measured variable), the multiplier block of the full one (its (1,1) block carries
        // W, and the augmentation `rho J^T J` on the free variables).
        let zero: Vec<bool> = match form {
            Form::Reduced | Form::Normal => {
                let mut z = vec![true; dim];
                for &(r, _) in &s.mt {
                    z[nv + r as usize] = false;
                }
                z
            }
            Form::Full { .. } => (0..dim).map(|i| i >= nv).collect(),
        };
        let (sys, slots) =
            SymSystem::with_pivot_pairs(dim, &entries, signs, Ordering::Amd, Some(&zero))?;
        Ok(Self {
            form,
            sys,
            slots,
            nv,
            jac_list,
            hess_pairs,
            rho: 0.0,
            groups: None,
            factors: Vec::new(),
            step_scratch: Default::default(),
        })
    }

    /// The normal form: a positive definite system in the free variables only.
    fn new_normal(s: &Structure) -> Result<Self, Error> {
        let groups = Groups::new(s).ok_or_else(|| {
            Error::Factorization(
                "the normal KKT form needs every constraint row to read a measured variable, \
                 small groups of rows sharing measured variables, and free variables"
                    .into(),
            )
        })?;
        let nf = s.free.len();
        let (col_ptr, row_idx, slots) = groups.compressed_pattern(nf);
        let sys = SymSystem::with_pattern(
            nf,
            (col_ptr, row_idx),
            vec![1; nf],
            normal_ordering(nf),
            s.free_order.clone(),
        )?;
        let factors = vec![0.0; groups.factors_len()];
        Ok(Self {
            form: Form::Normal,
            sys,
            slots,
            nv: nf,
            jac_list: Vec::new(),
            hess_pairs: Vec::new(),
            rho: 0.0,
            groups: Some(groups),
            factors,
            step_scratch: Default::default(),
        })
    }

    /// Refill the values: Jacobian `jac`; for the exact Hessian, per-block Hessians `hess`
    /// (row-major `k x k` per block at `hess_ptr[b]`). Fails only in the normal form, when a
    /// group of rows is dependent in its measured variables at this point.
    pub(crate) fn fill(
        &mut self,
        s: &Structure,
        jac: &[f64],
        hess: Option<(&[f64], &[usize])>,
    ) -> Result<(), Error> {
        self.fill_with_rho(s, jac, hess, None)
    }

    /// [`Kkt::fill`], with the full form's augmentation weight `rho` given instead of chosen
    /// (`Some(0.0)`: the textbook `[[H, J^T], [J, 0]]`, as exported to files).
    pub(crate) fn fill_with_rho(
        &mut self,
        s: &Structure,
        jac: &[f64],
        hess: Option<(&[f64], &[usize])>,
        rho: Option<f64>,
    ) -> Result<(), Error> {
        let nv = self.nv;
        if let Some(groups) = &self.groups {
            let vals = self.sys.values_mut();
            vals.fill(0.0);
            return groups.fill(s, jac, &mut self.factors, vals, &self.slots[nv..]);
        }
        if let Form::Full { .. } = self.form {
            // rho ~ (largest weight) / (largest squared row norm of J), or 1/|J|^2 without
            // weights, so that rho J^T J is on the scale of W.
            let wmax = s.var.iter().map(|v| 1.0 / v).fold(0.0, f64::max);
            let mut jmax = 0.0f64;
            for bi in 0..s.num_blocks() {
                let k = s.var_ptr[bi + 1] - s.var_ptr[bi];
                for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                    let r = &jac[s.jac_ptr[bi] + i * k..s.jac_ptr[bi] + (i + 1) * k];
                    jmax = jmax.max(r.iter().map(|v| v * v).sum());
                }
            }
            self.rho = if s.free.is_empty() || jmax == 0.0 {
                0.0
            } else {
                wmax.max(1.0) / jmax
            };
            if let Some(rho) = rho {
                self.rho = rho;
            }
        }
        let m = s.num_rows();
        let vals = self.sys.values_mut();
        vals.fill(0.0);
        let slots = &self.slots;
        let mut e = 0usize;
        // Diagonals.
        for i in 0..nv + m {
            let v = match self.form {
                Form::Full { .. } if i < s.measured.len() => 1.0 / s.var[i],
                _ => 0.0,
            };
            vals[slots[e] as usize] += v;
            e += 1;
        }
        for &ji in &self.jac_list {
            vals[slots[e] as usize] += jac[ji as usize];
            e += 1;
        }
        match self.form {
            Form::Normal => {}
            Form::Reduced => {
                for im in 0..s.measured.len() {
                    let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
                    let v = s.var[im];
                    for a in 0..l.len() {
                        let ja = jac[l[a].1 as usize] * v;
                        for b in a..l.len() {
                            vals[slots[e] as usize] -= ja * jac[l[b].1 as usize];
                            e += 1;
                        }
                    }
                }
            }
            Form::Full { .. } => {
                let rho = self.rho;
                for &(bi, a, b) in &self.hess_pairs {
                    let bi = bi as usize;
                    let k = s.var_ptr[bi + 1] - s.var_ptr[bi];
                    let (a, b) = (a as usize, b as usize);
                    let mut v = 0.0;
                    if let Some((h, hp)) = hess {
                        v += h[hp[bi] + a * k + b];
                    }
                    let j0 = s.jac_ptr[bi];
                    for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                        v += rho * jac[j0 + i * k + a] * jac[j0 + i * k + b];
                    }
                    vals[slots[e] as usize] += v;
                    e += 1;
                }
            }
        }
        Ok(())
    }

    /// Solve for the Newton-KKT step. `r = x_m - z`, `c` residuals. Returns
    /// `(dx_m, dx_f, lambda)` in `out_m`, `out_f`, `out_l`.
    #[allow(clippy::too_many_arguments)]
    /// With `stale = Some(tol)`, the system's factor is of earlier values
    /// ([`SymSystem::refresh`]) and the solve only refines with it to the relative residual
    /// `tol`, failing rather than falling back to GMRES or LU.
    pub(crate) fn step(
        &self,
        s: &Structure,
        jac: &[f64],
        r: &[f64],
        c: &[f64],
        out: (&mut [f64], &mut [f64], &mut [f64]),
        stale: Option<f64>,
    ) -> Result<SolveInfo, Error> {
        let (out_m, out_f, out_l) = out;
        let mut kept = self.step_scratch.try_lock().ok();
        let mut fresh = (Vec::new(), Vec::new());
        let (a_m, b) = match kept.as_deref_mut() {
            Some(k) => (&mut k.0, &mut k.1),
            None => (&mut fresh.0, &mut fresh.1),
        };
        a_m.clear();
        a_m.extend(r.iter().zip(&s.var).map(|(ri, v)| -ri / v));
        b.clear();
        b.extend(c.iter().map(|v| -v));
        let a_f = vec![0.0; s.free.len()];
        self.apply_with(s, jac, a_m, &a_f, b, out_m, out_f, out_l, stale)
    }

    /// The right-hand side of the Newton-KKT step that [`Kkt::step`] solves for, in this
    /// form's unknowns (`r = x_m - z`, `c` residuals): `[-W r; 0; -c]` (full), `[0; -c + J_m
    /// r]` (reduced), `J_f^T Q^{-1} (-c + J_m r)` (normal), plus `rho J^T b` when the full
    /// form is augmented. After [`Kkt::fill`] at the same Jacobian.
    pub(crate) fn rhs(&self, s: &Structure, jac: &[f64], r: &[f64], c: &[f64]) -> Vec<f64> {
        let nm = s.measured.len();
        let nf = s.free.len();
        let a_m: Vec<f64> = (0..nm).map(|i| -r[i] / s.var[i]).collect();
        let mut b: Vec<f64> = c.iter().map(|v| -v).collect();
        let mut rhs = vec![0.0; self.sys.dim()];
        match self.form {
            Form::Normal => {
                if let Some(groups) = &self.groups {
                    subtract_jm_v(s, jac, &a_m, &mut b);
                    groups.add_jft_qinv(jac, &self.factors, &b, &mut rhs);
                }
            }
            Form::Reduced => {
                subtract_jm_v(s, jac, &a_m, &mut b);
                rhs[nf..].copy_from_slice(&b);
            }
            Form::Full { .. } => {
                rhs[..nm].copy_from_slice(&a_m);
                rhs[nm + nf..].copy_from_slice(&b);
                if self.rho != 0.0 {
                    for bi in 0..s.num_blocks() {
                        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
                        let k = vars.len();
                        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                            let bv = self.rho * b[s.row_ptr[bi] + i];
                            for (j, &v) in vars.iter().enumerate() {
                                let col = s.col(v, self.form);
                                if col != NONE {
                                    rhs[col as usize] += jac[s.jac_ptr[bi] + i * k + j] * bv;
                                }
                            }
                        }
                    }
                }
            }
        }
        rhs
    }

    /// Normal form only: columns `cols` (free-variable indices) of `S^{-1}`, which for unit
    /// right-hand sides on free variables is the free part of the inverse KKT matrix (the
    /// cofactor matrix of the free variables). Column-major `nf x cols.len()`; `None` in the
    /// other forms.
    pub(crate) fn free_inverse_columns(&self, cols: &[u32]) -> Option<Result<Vec<f64>, Error>> {
        if self.form != Form::Normal {
            return None;
        }
        let nf = self.nv;
        let mut x = vec![0.0; nf * cols.len()];
        for (k, &c) in cols.iter().enumerate() {
            x[k * nf + c as usize] = 1.0;
        }
        Some(self.sys.solve_many(&mut x, cols.len()).map(|_| x))
    }

    /// Normal form only: entries `(S^{-1})_{ab}` for pairs of free-variable indices, by
    /// selected inversion of the factor (see [`SymSystem::selected_inverse`]; `None` for a pair
    /// off the factor's pattern); `None` in the other forms or when selected inversion does
    /// not apply or the factor has more than `max_entries` entries.
    pub(crate) fn free_inverse_entries(
        &self,
        pairs: &[(usize, usize)],
        max_entries: usize,
    ) -> Option<Vec<Option<f64>>> {
        if self.form != Form::Normal || self.sys.factor_nnz() > max_entries {
            return None;
        }
        self.sys.selected_inverse(pairs)
    }

    /// The cofactors `Q_vv` of every measured variable's correction (indexed as
    /// `s.measured`), from one selected inversion of the factor: the redundancy numbers of
    /// all measurements at about the cost of a factorisation instead of one solve per
    /// measurement. In the normal form see [`Groups::correction_cofactors`]; in the reduced
    /// form (`Z` the multiplier block of its inverse) `Q_vv,i = -V_i^2 sum_rs J_ri Z_rs J_si`
    /// over the rows reading variable `i`, which lie on the factor's pattern (`J_m V J_m^T`
    /// couples them); in the full form `Q_vv,i = V_i - (K^{-1})_ii` (the augmentation
    /// `rho J^T J` leaves the measured block of the inverse unchanged). A sign-regularised
    /// factor is inverted through [`SymSystem::selected_inverse_mut`]. `None` when that fails
    /// or the factor has more than `max_entries` entries
    /// ([`crate::engine::Settings::selected_inverse_max_entries`]): the caller then solves per
    /// measurement.
    pub(crate) fn correction_cofactors(
        &mut self,
        s: &Structure,
        jac: &[f64],
        max_entries: usize,
    ) -> Option<Vec<f64>> {
        if self.sys.factor_nnz() > max_entries {
            return None;
        }
        let nm = s.measured.len();
        match self.form {
            Form::Normal => {
                let groups = self.groups.as_ref()?;
                let mut pairs = Vec::new();
                groups.pattern(&mut pairs);
                let pairs: Vec<(usize, usize)> = pairs
                    .into_iter()
                    .map(|(a, b)| (a as usize, b as usize))
                    .collect();
                let sinv: Vec<f64> = self
                    .sys
                    .selected_inverse_mut(&pairs)
                    .ok()??
                    .into_iter()
                    .collect::<Option<_>>()?;
                Some(groups.correction_cofactors(s, jac, &self.factors, &sinv))
            }
            Form::Reduced => {
                let nf = s.free.len();
                let mut pairs = Vec::with_capacity(s.reduced_pairs());
                for im in 0..nm {
                    let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
                    for a in 0..l.len() {
                        for b in a..l.len() {
                            pairs.push((nf + l[a].0 as usize, nf + l[b].0 as usize));
                        }
                    }
                }
                let z = self.sys.selected_inverse_mut(&pairs).ok()??;
                let mut e = 0usize;
                let mut qvv = vec![0.0; nm];
                for (im, q) in qvv.iter_mut().enumerate() {
                    let l = &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]];
                    let mut acc = 0.0;
                    for a in 0..l.len() {
                        let ja = jac[l[a].1 as usize];
                        for b in a..l.len() {
                            let zab = z[e]?;
                            e += 1;
                            let t = ja * zab * jac[l[b].1 as usize];
                            acc += if a == b { t } else { 2.0 * t };
                        }
                    }
                    *q = -s.var[im] * s.var[im] * acc;
                }
                Some(qvv)
            }
            Form::Full { .. } => {
                let pairs: Vec<(usize, usize)> = (0..nm).map(|i| (i, i)).collect();
                let z = self.sys.selected_inverse_mut(&pairs).ok()??;
                z.into_iter()
                    .zip(&s.var)
                    .map(|(zii, v)| zii.map(|zii| v - zii))
                    .collect()
            }
        }
    }

    /// Solve the full KKT system `[H J^T; J 0] [x; l] = [a_m; a_f; b]` (with `H = W` on the
    /// measured block in the reduced form).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn apply(
        &self,
        s: &Structure,
        jac: &[f64],
        a_m: &mut [f64],
        a_f: &[f64],
        b: &mut [f64],
        out_m: &mut [f64],
        out_f: &mut [f64],
        out_l: &mut [f64],
    ) -> Result<SolveInfo, Error> {
        self.apply_with(s, jac, a_m, a_f, b, out_m, out_f, out_l, None)
    }

    /// [`Kkt::apply`], with `stale` as in [`Kkt::step`].
    #[allow(clippy::too_many_arguments)]
    fn apply_with(
        &self,
        s: &Structure,
        jac: &[f64],
        a_m: &mut [f64],
        a_f: &[f64],
        b: &mut [f64],
        out_m: &mut [f64],
        out_f: &mut [f64],
        out_l: &mut [f64],
        stale: Option<f64>,
    ) -> Result<SolveInfo, Error> {
        // A stale or single-precision factor of the positive definite normal matrix: CG (the
        // refinement of `SymSystem::solve` would stall into GMRES and sparse LU on a large
        // grove, e.g. for a second-order correction).
        let solve = |rhs: &mut [f64]| match stale {
            Some(tol) => self.sys.solve_stale(rhs, tol),
            None if self.form == Form::Normal && self.sys.is_stale() => {
                self.sys.solve_stale(rhs, STALE_APPLY_TOL)
            }
            None => self.sys.solve(rhs, 1),
        };
        let nm = s.measured.len();
        let nf = s.free.len();
        let m = s.num_rows();
        let mut rhs = vec![0.0; self.sys.dim()];
        match self.form {
            Form::Normal => {
                let Some(groups) = &self.groups else {
                    return Err(Error::Factorization("normal form without groups".into()));
                };
                subtract_jm_v(s, jac, a_m, b);
                // S x_f = a_f + J_f^T Q^{-1} b'
                rhs.copy_from_slice(a_f);
                groups.add_jft_qinv(jac, &self.factors, b, &mut rhs);
                let info = solve(&mut rhs)?;
                out_f.copy_from_slice(&rhs);
                groups.multipliers(jac, &self.factors, out_f, b, out_l);
                dx_measured(s, jac, a_m, out_l, out_m);
                Ok(info)
            }
            Form::Reduced => {
                // rhs = [a_f; b - J_m V a_m]
                rhs[..nf].copy_from_slice(a_f);
                subtract_jm_v(s, jac, a_m, b);
                rhs[nf..].copy_from_slice(b);
                let info = solve(&mut rhs)?;
                out_f.copy_from_slice(&rhs[..nf]);
                out_l.copy_from_slice(&rhs[nf..]);
                dx_measured(s, jac, a_m, out_l, out_m);
                Ok(info)
            }
            Form::Full { .. } => {
                rhs[..nm].copy_from_slice(a_m);
                rhs[nm..nm + nf].copy_from_slice(a_f);
                rhs[nm + nf..].copy_from_slice(b);
                if self.rho != 0.0 {
                    // rhs_x += rho J^T b
                    for bi in 0..s.num_blocks() {
                        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
                        let k = vars.len();
                        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                            let bv = self.rho * b[s.row_ptr[bi] + i];
                            if bv == 0.0 {
                                continue;
                            }
                            for (j, &v) in vars.iter().enumerate() {
                                let c = s.col(v, self.form);
                                if c != NONE {
                                    rhs[c as usize] += jac[s.jac_ptr[bi] + i * k + j] * bv;
                                }
                            }
                        }
                    }
                }
                let info = solve(&mut rhs)?;
                out_m.copy_from_slice(&rhs[..nm]);
                out_f.copy_from_slice(&rhs[nm..nm + nf]);
                out_l.copy_from_slice(&rhs[nm + nf..nm + nf + m]);
                Ok(info)
            }
        }
    }
}

/// `b -= J_m V a_m` (the measured block eliminated from the right-hand side).
fn subtract_jm_v(s: &Structure, jac: &[f64], a_m: &[f64], b: &mut [f64]) {
    for im in 0..s.measured.len() {
        let va = s.var[im] * a_m[im];
        if va != 0.0 {
            for &(row, ji) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
                b[row as usize] -= jac[ji as usize] * va;
            }
        }
    }
}

/// `dx_m = V (a_m - J_m^T lambda)`.
fn dx_measured(s: &Structure, jac: &[f64], a_m: &[f64], lambda: &[f64], out_m: &mut [f64]) {
    for im in 0..s.measured.len() {
        let mut jtl = 0.0;
        for &(row, ji) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
            jtl += jac[ji as usize] * lambda[row as usize];
        }
        out_m[im] = s.var[im] * (a_m[im] - jtl);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::Block;
    use num_dual::DualNum;
    use proptest::prelude::*;

    /// Two residuals mixing its three variables nonlinearly.
    struct Mix(f64);
    impl Block for Mix {
        fn residuals(&self) -> usize {
            2
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] * x[1] * self.0 + x[2].sin();
            out[1] = x[0] - x[2] * x[2] + x[1] * 0.5;
        }
    }

    /// Random problem: kinds per variable (0 measured, 1 free, 2 fixed), blocks of 3 vars.
    fn build(kinds: &[u8], blocks: &[[usize; 3]], x: &[f64]) -> Problem {
        let mut p = Problem::new();
        for (i, k) in kinds.iter().enumerate() {
            match k {
                0 => p.measured(format!("m{i}"), x[i], 0.5 + i as f64 * 0.1),
                1 => p.free(format!("f{i}"), x[i]),
                _ => p.fixed(format!("c{i}"), x[i]),
            };
        }
        for (bi, b) in blocks.iter().enumerate() {
            let vars: Vec<_> = b.iter().map(|&v| crate::engine::VarId(v)).collect();
            p.add_block(format!("b{bi}"), &vars, Mix(1.0 + bi as f64))
                .unwrap();
        }
        p
    }

    fn jacobian(p: &Problem, s: &Structure, x: &[f64]) -> Vec<f64> {
        let mut jac = vec![0.0; s.jac_ptr[s.num_blocks()]];
        for (bi, b) in p.blocks.iter().enumerate() {
            let xb: Vec<f64> = p.vars_of(b).iter().map(|v| x[v.0]).collect();
            let mut r = vec![0.0; 2];
            b.block
                .jacobian(&xb, &mut r, &mut jac[s.jac_ptr[bi]..s.jac_ptr[bi + 1]]);
        }
        jac
    }

    /// Dense J over (measured, free) columns.
    fn dense_j(s: &Structure, jac: &[f64]) -> Vec<Vec<f64>> {
        let nm = s.measured.len();
        let mut d = vec![vec![0.0; nm + s.free.len()]; s.num_rows()];
        for bi in 0..s.num_blocks() {
            let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
            let k = vars.len();
            for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                for (j, &v) in vars.iter().enumerate() {
                    let c = match s.roles[v as usize] {
                        Role::Measured(m) => m as usize,
                        Role::Free(f) => nm + f as usize,
                        Role::Fixed => continue,
                    };
                    d[s.row_ptr[bi] + i][c] += jac[s.jac_ptr[bi] + i * k + j];
                }
            }
        }
        d
    }

    /// Observation-type block over `[m_a, m_b, m_c, f]`: two rows, three measured variables.
    struct Obs2(f64);
    impl Block for Obs2 {
        fn residuals(&self) -> usize {
            2
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] * x[1] * self.0 + x[3].sin() + x[2];
            out[1] = x[0] - x[3] * x[3] + x[1] * 0.5 - x[2] * 0.3;
        }
    }

    /// Observation equation over `[m, n, f_a, f_b, f_c]`: `m + n = f_a f_b + f_c`.
    struct ObsFree;
    impl Block for ObsFree {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] + x[1] - x[2] * x[3] - x[4];
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// The normal form's step (multipliers eliminated group by group) equals the full
        /// form's on random problems whose blocks share measured variables in chains.
        #[test]
        fn normal_form_step_matches_full_form(
            nblocks in 2usize..7,
            shares in proptest::collection::vec(proptest::bool::ANY, 7),
            frees in proptest::collection::vec(0usize..3, 7),
            x in proptest::collection::vec(0.3f64..1.5, 40),
            rhs in proptest::collection::vec(-1.0f64..1.0, 40),
        ) {
            let mut p = Problem::new();
            let nf = 3;
            let f: Vec<_> = (0..nf).map(|i| p.free(format!("f{i}"), x[30 + i])).collect();
            let mut prev_c = None;
            let mut xi = 0;
            let mut meas = || {
                xi += 1;
                xi
            };
            for bi in 0..nblocks {
                let a = p.measured(format!("a{bi}"), x[meas()], 0.5 + 0.1 * bi as f64);
                let b = p.measured(format!("b{bi}"), x[meas()], 0.7);
                let c = match prev_c {
                    Some(c) if shares[bi] => c,
                    _ => p.measured(format!("c{bi}"), x[meas()], 0.9),
                };
                prev_c = Some(c);
                // Every free variable is read at least once.
                let fv = if bi < nf { f[bi] } else { f[frees[bi]] };
                p.add_block(format!("o{bi}"), &[a, b, c, fv], Obs2(1.0 + bi as f64)).unwrap();
            }
            let s = Structure::new(&p);
            prop_assume!(nblocks >= nf);
            let groups = Groups::new(&s);
            prop_assert!(groups.is_some());
            let mut jac = vec![0.0; s.jac_ptr[s.num_blocks()]];
            let vals: Vec<f64> = p.vars.iter().map(|v| match v.kind {
                VarKind::Measured { obs, .. } => obs,
                VarKind::Free { init } | VarKind::Fixed { value: init } => init,
            }).collect();
            for (bi, b) in p.blocks.iter().enumerate() {
                let xb: Vec<f64> = p.vars_of(b).iter().map(|v| vals[v.0]).collect();
                let mut r = vec![0.0; 2];
                b.block.jacobian(&xb, &mut r, &mut jac[s.jac_ptr[bi]..s.jac_ptr[bi + 1]]);
            }
            let (nm, m) = (s.measured.len(), s.num_rows());
            let mut out = Vec::new();
            for form in [Form::Full { hessian: false }, Form::Normal, Form::Reduced] {
                let mut k = Kkt::new(&s, form).unwrap();
                k.fill(&s, &jac, None).unwrap();
                k.sys.factor().unwrap();
                let mut a_m: Vec<f64> = rhs[..nm].to_vec();
                let a_f: Vec<f64> = rhs[nm..nm + nf].to_vec();
                let mut b: Vec<f64> = rhs[20..20 + m].to_vec();
                let (mut om, mut of, mut ol) = (vec![0.0; nm], vec![0.0; nf], vec![0.0; m]);
                k.apply(&s, &jac, &mut a_m, &a_f, &mut b, &mut om, &mut of, &mut ol).unwrap();
                out.push([om, of, ol].concat());
            }
            let scale = out[0].iter().fold(1.0f64, |a, v| a.max(v.abs()));
            for o in &out[1..] {
                for (u, v) in o.iter().zip(&out[0]) {
                    prop_assert!((u - v).abs() <= 1e-9 * scale, "{u} vs {v}");
                }
            }
        }

        /// The normal matrix's pattern built from the groups equals the compressed list of
        /// the groups' contributions, and every contribution's slot holds its row in its
        /// column.
        #[test]
        fn normal_pattern_matches_compressed_contributions(
            reads in proptest::collection::vec(proptest::sample::subsequence((0..9).collect::<Vec<_>>(), 3), 1..12),
            shares in proptest::collection::vec(proptest::bool::ANY, 12),
        ) {
            let mut p = Problem::new();
            let f: Vec<_> = (0..9).map(|i| p.free(format!("f{i}"), 1.0 + i as f64)).collect();
            let mut prev = None;
            for (bi, r) in reads.iter().enumerate() {
                // Blocks sharing a measured variable form one group of several rows.
                let m = match prev {
                    Some(m) if shares[bi] => m,
                    _ => p.measured(format!("m{bi}"), 0.5, 0.1),
                };
                prev = Some(m);
                let n = p.measured(format!("n{bi}"), 0.5, 0.2);
                p.add_block(format!("o{bi}"), &[m, n, f[r[2]], f[r[0]], f[r[1]]], ObsFree).unwrap();
            }
            let s = Structure::new(&p);
            let groups = Groups::new(&s);
            prop_assume!(groups.is_some());
            let groups = groups.unwrap();
            let nf = s.free.len();
            let (cp, ri, slots) = groups.compressed_pattern(nf);
            let mut list: Vec<(u32, u32)> = (0..nf as u32).map(|i| (i, i)).collect();
            groups.pattern(&mut list);
            let want: std::collections::BTreeSet<(u32, u32)> =
                list.iter().map(|&(r, c)| (c, r)).collect();
            let got: Vec<(u32, u32)> = (0..nf)
                .flat_map(|j| ri[cp[j]..cp[j + 1]].iter().map(move |&i| (j as u32, i as u32)))
                .collect();
            prop_assert_eq!(got, want.into_iter().collect::<Vec<_>>());
            prop_assert_eq!(slots.len(), list.len());
            for (e, &(r, c)) in list.iter().enumerate() {
                let sl = slots[e] as usize;
                prop_assert!(cp[c as usize] <= sl && sl < cp[c as usize + 1]);
                prop_assert_eq!(ri[sl], r as usize);
            }
        }

        #[test]
        fn assembly_matches_dense_reference(
            kinds in proptest::collection::vec(0u8..3, 6),
            picks in proptest::collection::vec(proptest::sample::subsequence((0..6).collect::<Vec<_>>(), 3), 1..4),
            x in proptest::collection::vec(-2.0f64..2.0, 6),
        ) {
            let blocks: Vec<[usize; 3]> = picks.iter().map(|v| [v[0], v[2], v[1]]).collect();
            let p = build(&kinds, &blocks, &x);
            let s = Structure::new(&p);
            let jac = jacobian(&p, &s, &x);
            let j = dense_j(&s, &jac);
            let (nm, nf, m) = (s.measured.len(), s.free.len(), s.num_rows());
            // Full: [[W, 0, J_m^T], [0, 0, J_f^T], [J_m, J_f, 0]].
            let mut full = Kkt::new(&s, Form::Full { hessian: false }).unwrap();
            full.fill(&s, &jac, None).unwrap();
            let d = full.sys.to_dense();
            let nv = nm + nf;
            for a in 0..nv + m {
                for b in 0..nv + m {
                    let want = if a < nv && b < nv {
                        // W + rho J^T J (the augmented-Lagrangian form).
                        let jtj: f64 = (0..m).map(|k| j[k][a] * j[k][b]).sum();
                        full.rho * jtj + if a == b && a < nm { 1.0 / s.var[a] } else { 0.0 }
                    } else if a < nv && b >= nv {
                        j[b - nv][a]
                    } else if a >= nv && b < nv {
                        j[a - nv][b]
                    } else {
                        0.0
                    };
                    prop_assert!((d[a][b] - want).abs() < 1e-12, "full ({a},{b}) {} vs {want}", d[a][b]);
                }
            }
            // Reduced: [[0, J_f^T], [J_f, -J_m V J_m^T]].
            let mut red = Kkt::new(&s, Form::Reduced).unwrap();
            red.fill(&s, &jac, None).unwrap();
            let d = red.sys.to_dense();
            for a in 0..nf + m {
                for b in 0..nf + m {
                    let want = if a < nf && b < nf {
                        0.0
                    } else if a < nf {
                        j[b - nf][nm + a]
                    } else if b < nf {
                        j[a - nf][nm + b]
                    } else {
                        -(0..nm).map(|i| j[a - nf][i] * s.var[i] * j[b - nf][i]).sum::<f64>()
                    };
                    prop_assert!((d[a][b] - want).abs() < 1e-12, "reduced ({a},{b}) {} vs {want}", d[a][b]);
                }
            }
        }
    }
}
