//! A limited-memory secant correction of the Gauss-Newton Hessian, for problems whose blocks
//! are too wide for the exact Hessian.
//!
//! Gauss-Newton drops the constraints' curvature `A = sum_k lambda_k Hess c_k` from the
//! Lagrangian Hessian `W + A`. Its steps contract at the rate of the largest eigenvalue of
//! `W^{-1} A` on the constraints' tangent space, which is close to 1 when a long chain of
//! noisy measurements bends against a far, known end (an inline 300-cell corridor at
//! 0.5-degree angle noise: 50 iterations end 5.7 cm from the optimum). The slow directions
//! dominate the steps, so the secant pairs `s_j = x_{j+1} - x_j`,
//! `y_j = (J(x_{j+1}) - J(x_j))^T lambda_{j+1}` (which `A` maps `s_j` to, to first order)
//! span them. The correction is the multi-secant symmetric rank-`l` (SR1) matrix with zero
//! base, `A_l = Y M^{-1} Y^T`, `M = sym(S^T Y)`, exact on the span of the last `l` steps
//! (`A_l s_j = y_j` when `S^T Y` is symmetric, as it is for a fixed `A`); being indefinite,
//! it can lower the curvature where `A` does.
//!
//! The KKT matrix becomes `K0 + U C U^T` with `U = [Y V; 0]` (zero in the multiplier rows)
//! and `C = diag(1/mu)` from the eigen-decomposition `M = V diag(mu) V^T`; it is solved by
//! the Sherman-Morrison-Woodbury identity on the Gauss-Newton factor `K0`, `l` extra solves
//! per iteration. A step whose curvature `d^T (W + A_l) d` is not clearly positive (not a
//! descent direction of the merit function) falls back to Gauss-Newton and clears the memory.

use std::collections::VecDeque;

use nalgebra::{DMatrix, SymmetricEigen};

use super::kkt::{Kkt, Role, Structure};
use super::{DenseLu, Error};

/// Secant pairs kept.
const MEMORY: usize = 8;

/// Eigenvalues of `M` below this fraction of the largest are dropped (dependent pairs).
const EIG_DROP: f64 = 1e-10;

/// The step's curvature under the corrected Hessian must be at least this fraction of its
/// Gauss-Newton curvature `d^T W d`; otherwise the Gauss-Newton step is taken.
const MIN_CURVATURE: f64 = 1e-3;

/// The secant memory and the pair being formed.
pub(crate) struct Secant {
    /// Steps and curvature images, in (measured, free) coordinates.
    s: VecDeque<Vec<f64>>,
    y: VecDeque<Vec<f64>>,
    /// The step just taken and `J(x_k)^T lambda_{k+1}`, awaiting `J(x_{k+1})`.
    pending: Option<(Vec<f64>, Vec<f64>)>,
}

/// `J^T lambda` in (measured, free) coordinates.
pub(crate) fn jt_lambda(s: &Structure, jac: &[f64], lambda: &[f64]) -> Vec<f64> {
    let nm = s.measured.len();
    let mut g = vec![0.0; nm + s.free.len()];
    for bi in 0..s.num_blocks() {
        let vars = &s.bvars[s.var_ptr[bi]..s.var_ptr[bi + 1]];
        let k = vars.len();
        for i in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
            let l = lambda[s.row_ptr[bi] + i];
            if l == 0.0 {
                continue;
            }
            for (j, &v) in vars.iter().enumerate() {
                let d = jac[s.jac_ptr[bi] + i * k + j] * l;
                match s.roles[v as usize] {
                    Role::Measured(im) => g[im as usize] += d,
                    Role::Free(f) => g[nm + f as usize] += d,
                    Role::Fixed => {}
                }
            }
        }
    }
    g
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl Secant {
    pub(crate) fn new() -> Self {
        Self {
            s: VecDeque::new(),
            y: VecDeque::new(),
            pending: None,
        }
    }

    /// Number of pairs held.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.s.len()
    }

    /// Forget every pair.
    pub(crate) fn clear(&mut self) {
        self.s.clear();
        self.y.clear();
        self.pending = None;
    }

    /// Record the step `x_{k+1} - x_k` (in (measured, free) coordinates) and
    /// `J(x_k)^T lambda_{k+1}`.
    pub(crate) fn begin_pair(&mut self, step: Vec<f64>, jtl_old: Vec<f64>) {
        self.pending = Some((step, jtl_old));
    }

    /// Complete the pending pair with `J(x_{k+1})^T lambda_{k+1}`. Pairs with a negligible or
    /// non-finite `s^T y` are skipped.
    pub(crate) fn end_pair(&mut self, jtl_new: &[f64]) {
        let Some((step, mut y)) = self.pending.take() else {
            return;
        };
        for (yi, n) in y.iter_mut().zip(jtl_new) {
            *yi = n - *yi;
        }
        let sy = dot(&step, &y);
        let scale = dot(&step, &step).sqrt() * dot(&y, &y).sqrt();
        if !(sy.is_finite() && scale.is_finite()) || sy.abs() <= 1e-10 * scale || scale == 0.0 {
            return;
        }
        if self.s.len() == MEMORY {
            self.s.pop_front();
            self.y.pop_front();
        }
        self.s.push_back(step);
        self.y.push_back(y);
    }

    /// Correct the Gauss-Newton step `(dm, df, lambda)` (the solution of `K0 z = rhs`) to the
    /// solution of `(K0 + U C U^T) z = rhs`. Returns `Ok(false)` (step untouched, memory
    /// cleared) when the correction is unusable or the corrected step's curvature is not
    /// clearly positive.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn correct(
        &mut self,
        kkt: &Kkt,
        st: &Structure,
        jac: &[f64],
        dm: &mut [f64],
        df: &mut [f64],
        lambda: &mut [f64],
        solves: &mut usize,
    ) -> Result<bool, Error> {
        let l = self.s.len();
        if l == 0 {
            return Ok(false);
        }
        let nm = st.measured.len();
        let nf = st.free.len();
        let m = st.num_rows();
        // M = sym(S^T Y) and its eigen-decomposition.
        let mut mm = DMatrix::<f64>::zeros(l, l);
        for i in 0..l {
            for j in 0..l {
                mm[(i, j)] = 0.5 * (dot(&self.s[i], &self.y[j]) + dot(&self.s[j], &self.y[i]));
            }
        }
        let eig = SymmetricEigen::new(mm);
        let big = eig.eigenvalues.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if !(big.is_finite() && big > 0.0) {
            self.clear();
            return Ok(false);
        }
        // Columns u_j = Y v_j with mu_j kept.
        let mut us: Vec<Vec<f64>> = Vec::new();
        let mut mu: Vec<f64> = Vec::new();
        for (j, &e) in eig.eigenvalues.iter().enumerate() {
            if e.abs() <= EIG_DROP * big {
                continue;
            }
            let mut u = vec![0.0; nm + nf];
            for (i, yi) in self.y.iter().enumerate() {
                let c = eig.eigenvectors[(i, j)];
                for (a, b) in u.iter_mut().zip(yi) {
                    *a += c * b;
                }
            }
            us.push(u);
            mu.push(e);
        }
        let p = us.len();
        if p == 0 {
            self.clear();
            return Ok(false);
        }
        // Z = K0^{-1} [U; 0].
        let mut zs: Vec<Vec<f64>> = Vec::with_capacity(p);
        for u in &us {
            let mut a_m = u[..nm].to_vec();
            let a_f = u[nm..].to_vec();
            let mut b = vec![0.0; m];
            let (mut zm, mut zf, mut zl) = (vec![0.0; nm], vec![0.0; nf], vec![0.0; m]);
            kkt.apply(st, jac, &mut a_m, &a_f, &mut b, &mut zm, &mut zf, &mut zl)?;
            *solves += 1;
            zm.extend_from_slice(&zf);
            zm.extend_from_slice(&zl);
            zs.push(zm);
        }
        // Capacitance T = diag(mu) + U^T Z_x (column-major for DenseLu), rhs U^T z0_x.
        let z0x: Vec<f64> = dm.iter().chain(df.iter()).copied().collect();
        let mut t = vec![0.0; p * p];
        for i in 0..p {
            for j in 0..p {
                t[j * p + i] = dot(&us[i], &zs[j][..nm + nf]);
            }
            t[i * p + i] += mu[i];
        }
        let rhs: Vec<f64> = us.iter().map(|u| dot(u, &z0x)).collect();
        let Some(w) = DenseLu::factor(&t, p).and_then(|lu| lu.solve(&rhs)) else {
            self.clear();
            return Ok(false);
        };
        let mut z: Vec<f64> = z0x
            .iter()
            .chain(lambda.iter())
            .copied()
            .collect::<Vec<f64>>();
        for (zj, wj) in zs.iter().zip(&w) {
            for (a, b) in z.iter_mut().zip(zj) {
                *a -= wj * b;
            }
        }
        if !z.iter().all(|v| v.is_finite()) {
            self.clear();
            return Ok(false);
        }
        // Curvature of the corrected step: d^T W d + sum_j (u_j^T d)^2 / mu_j.
        let d = &z[..nm + nf];
        let wdd: f64 = (0..nm).map(|i| d[i] * d[i] / st.var[i]).sum();
        let add: f64 = us
            .iter()
            .zip(&mu)
            .map(|(u, &e)| dot(u, d).powi(2) / e)
            .sum();
        if !(wdd + add > MIN_CURVATURE * wdd && wdd + add > 0.0) {
            self.clear();
            return Ok(false);
        }
        dm.copy_from_slice(&z[..nm]);
        df.copy_from_slice(&z[nm..nm + nf]);
        lambda.copy_from_slice(&z[nm + nf..]);
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pair_with_no_curvature_is_skipped() {
        let mut sc = Secant::new();
        sc.begin_pair(vec![1.0, 0.0], vec![0.0, 0.0]);
        sc.end_pair(&[0.0, 1.0]);
        assert_eq!(sc.len(), 0);
        sc.begin_pair(vec![1.0, 0.0], vec![0.0, 0.0]);
        sc.end_pair(&[2.0, 1.0]);
        assert_eq!(sc.len(), 1);
        assert_eq!(sc.y[0], vec![2.0, 1.0]);
    }
}
