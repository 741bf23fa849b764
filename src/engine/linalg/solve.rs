//! Solves with the factor: iterative refinement against the unregularised matrix, blocked
//! many-column solves, preconditioned CG with a stale factor, GMRES after stalled refinement,
//! and the LU fallback.

use faer::dyn_stack::{MemBuffer, StackReq};
use faer::prelude::Solve;
use faer::{Mat, MatMut};

use super::{
    ACCEPT_TOL, Error, GMRES_DIM, GMRES_RESTARTS, MAX_REFINE, REFINE_TOL, SOLVE_PAR, STALE_REFINE,
    SolveInfo, SymSystem, inf_norm,
};

impl SymSystem {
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
        let mut steps = 0;
        if !(rel.is_finite() && rel > tol) {
            // The preconditioner's solve is accurate enough already: no CG step (and no
            // second solve with the factor).
            return self.finish_stale(b, &x, rel, tol, steps);
        }
        let mut z = r.clone();
        self.ldlt_solve(MatMut::from_column_major_slice_mut(&mut z, n, 1), &mut mem);
        let mut p = z.clone();
        let mut rz = dot(&r, &z);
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
        self.finish_stale(b, &x, rel, tol, steps)
    }

    /// The end of [`SymSystem::solve_stale`]: `b <- D x` when the relative residual `rel`
    /// reached `tol`, else the error.
    fn finish_stale(
        &self,
        b: &mut [f64],
        x: &[f64],
        rel: f64,
        tol: f64,
        steps: usize,
    ) -> Result<SolveInfo, Error> {
        if rel.is_nan() || rel > tol {
            return Err(Error::Factorization(format!(
                "stale factor: preconditioned CG reached {rel:e} in {steps} steps"
            )));
        }
        for (bi, (s, xi)) in b.iter_mut().zip(self.scale.iter().zip(x)) {
            *bi = s * xi;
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
    pub(super) fn refine(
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

    /// `y = K_scaled x` (full symmetric product from the upper triangle).
    pub(super) fn matvec_scaled(&self, x: &[f64], y: &mut [f64]) {
        self.sym_matvec(&self.scaled, x, y);
    }

    /// `y = K x` with the assembled (unscaled) values.
    #[cfg(test)]
    pub(crate) fn matvec(&self, x: &[f64], y: &mut [f64]) {
        self.sym_matvec(&self.values, x, y);
    }

    /// `y = A x` for the symmetric `A` whose upper triangle holds `values` on the pattern.
    fn sym_matvec(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        for j in 0..self.dim {
            let xj = x[j];
            let mut acc = 0.0;
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = values[p];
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
    pub(super) fn gmres(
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
