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
//! * **Full**: `[[H, J^T], [J, 0]]` in (measured, free, multipliers); `H = W` (Gauss-Newton) or
//!   `W + sum lambda_k Hess c_k` (exact Hessian, which always uses this form).
//!
//! Entries are generated in one canonical order; the slot of each entry in the compressed
//! matrix is computed once ([`SymSystem::new`]) and values are refilled per iteration.

use super::linalg::{SolveInfo, SymSystem};
use super::{Error, Problem, VarKind};

/// Not a column of the system (fixed variable).
pub(crate) const NONE: u32 = u32::MAX;

/// Which KKT form a system uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Form {
    Reduced,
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
        let mut bvars = Vec::new();
        var_ptr.push(0);
        row_ptr.push(0);
        jac_ptr.push(0);
        let mut max_arity = 0;
        let mut mcount = vec![0usize; measured.len() + 1];
        for b in &problem.blocks {
            let k = b.vars.len();
            let r = b.block.residuals();
            max_arity = max_arity.max(k);
            bvars.extend(b.vars.iter().map(|v| v.0 as u32));
            var_ptr.push(bvars.len());
            row_ptr.push(row_ptr[row_ptr.len() - 1] + r);
            jac_ptr.push(jac_ptr[jac_ptr.len() - 1] + r * k);
            for v in &b.vars {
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
        Self {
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
            (Role::Measured(_), Form::Reduced) => NONE,
            (Role::Free(f), Form::Reduced) => f,
            (Role::Measured(m), Form::Full { .. }) => m,
            (Role::Free(f), Form::Full { .. }) => self.measured.len() as u32 + f,
        }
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
}

impl Kkt {
    pub(crate) fn new(s: &Structure, form: Form) -> Result<Self, Error> {
        let m = s.num_rows();
        let nv = match form {
            Form::Reduced => s.free.len(),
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
        let (sys, slots) = SymSystem::new(dim, &entries, signs)?;
        Ok(Self {
            form,
            sys,
            slots,
            nv,
            jac_list,
            hess_pairs,
            rho: 0.0,
        })
    }

    /// Refill the values: Jacobian `jac`; for the exact Hessian, per-block Hessians `hess`
    /// (row-major `k x k` per block at `hess_ptr[b]`).
    pub(crate) fn fill(&mut self, s: &Structure, jac: &[f64], hess: Option<(&[f64], &[usize])>) {
        let nv = self.nv;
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
    }

    /// Solve for the Newton-KKT step. `r = x_m - z`, `c` residuals. Returns
    /// `(dx_m, dx_f, lambda)` in `out_m`, `out_f`, `out_l`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn step(
        &self,
        s: &Structure,
        jac: &[f64],
        r: &[f64],
        c: &[f64],
        out_m: &mut [f64],
        out_f: &mut [f64],
        out_l: &mut [f64],
    ) -> Result<SolveInfo, Error> {
        let nm = s.measured.len();
        let mut a_m: Vec<f64> = (0..nm).map(|i| -r[i] / s.var[i]).collect();
        let a_f = vec![0.0; s.free.len()];
        let mut b: Vec<f64> = c.iter().map(|v| -v).collect();
        let info = self.apply(s, jac, &mut a_m, &a_f, &mut b, out_m, out_f, out_l)?;
        a_m.clear();
        Ok(info)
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
        let nm = s.measured.len();
        let nf = s.free.len();
        let m = s.num_rows();
        let mut rhs = vec![0.0; self.sys.dim()];
        match self.form {
            Form::Reduced => {
                // rhs = [a_f; b - J_m V a_m]
                rhs[..nf].copy_from_slice(a_f);
                for im in 0..nm {
                    let va = s.var[im] * a_m[im];
                    if va != 0.0 {
                        for &(row, ji) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
                            b[row as usize] -= jac[ji as usize] * va;
                        }
                    }
                }
                rhs[nf..].copy_from_slice(b);
                let info = self.sys.solve(&mut rhs, 1)?;
                out_f.copy_from_slice(&rhs[..nf]);
                out_l.copy_from_slice(&rhs[nf..]);
                // dx_m = V (a_m - J_m^T lambda)
                for im in 0..nm {
                    let mut jtl = 0.0;
                    for &(row, ji) in &s.mt[s.mt_ptr[im]..s.mt_ptr[im + 1]] {
                        jtl += jac[ji as usize] * out_l[row as usize];
                    }
                    out_m[im] = s.var[im] * (a_m[im] - jtl);
                }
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
                let info = self.sys.solve(&mut rhs, 1)?;
                out_m.copy_from_slice(&rhs[..nm]);
                out_f.copy_from_slice(&rhs[nm..nm + nf]);
                out_l.copy_from_slice(&rhs[nm + nf..nm + nf + m]);
                Ok(info)
            }
        }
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
            let xb: Vec<f64> = b.vars.iter().map(|v| x[v.0]).collect();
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

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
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
            full.fill(&s, &jac, None);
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
            red.fill(&s, &jac, None);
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
