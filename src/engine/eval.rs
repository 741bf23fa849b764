//! Derivatives of one block by dual numbers: Jacobians with `DualSVec64<N>` (N chosen per block
//! arity, chunks of 16 seeded variables for wide blocks) and Lagrangian Hessians with
//! `HyperDual64` (one evaluation per pair of variables).
//!
//! Small blocks (at most [`STACK`] variables and residuals) use stack buffers only, so the hot
//! loop over millions of blocks does no heap allocation.

use num_dual::{DualSVec64, HyperDual64};

use super::Block;

/// Largest arity / residual count served from stack buffers.
pub(crate) const STACK: usize = 16;

/// Residuals and the row-major `r x k` Jacobian of `block` at `x` (`k = x.len()`).
pub(crate) fn jacobian<B: Block>(block: &B, x: &[f64], res: &mut [f64], jac: &mut [f64]) {
    match x.len() {
        1 => jac_chunk::<B, 1>(block, x, 0, res, jac),
        2 => jac_chunk::<B, 2>(block, x, 0, res, jac),
        3 => jac_chunk::<B, 3>(block, x, 0, res, jac),
        4 => jac_chunk::<B, 4>(block, x, 0, res, jac),
        5 => jac_chunk::<B, 5>(block, x, 0, res, jac),
        6 => jac_chunk::<B, 6>(block, x, 0, res, jac),
        7 => jac_chunk::<B, 7>(block, x, 0, res, jac),
        8 => jac_chunk::<B, 8>(block, x, 0, res, jac),
        k => {
            let mut start = 0;
            while start < k {
                jac_chunk::<B, 16>(block, x, start, res, jac);
                start += 16;
            }
        }
    }
}

/// Seed variables `start..start + N` (clipped to the arity) and write their Jacobian columns.
fn jac_chunk<B: Block, const N: usize>(
    block: &B,
    x: &[f64],
    start: usize,
    res: &mut [f64],
    jac: &mut [f64],
) {
    let k = x.len();
    let r = res.len();
    let seed = |j: usize| {
        let d = DualSVec64::<N>::from_re(x[j]);
        if j >= start && j < start + N {
            d.derivative(j - start)
        } else {
            d
        }
    };
    let mut write = |out: &[DualSVec64<N>]| {
        for (i, o) in out.iter().enumerate() {
            res[i] = o.re;
            let row = &mut jac[i * k..(i + 1) * k];
            let end = (start + N).min(k);
            match &o.eps.0 {
                Some(v) => {
                    for j in start..end {
                        row[j] = v[j - start];
                    }
                }
                None => row[start..end].fill(0.0),
            }
        }
    };
    if k <= STACK && r <= STACK {
        let zero = DualSVec64::<N>::from_re(0.0);
        let mut xb = [zero; STACK];
        for (j, xj) in xb.iter_mut().enumerate().take(k) {
            *xj = seed(j);
        }
        let mut ob = [zero; STACK];
        block.eval(&xb[..k], &mut ob[..r]);
        write(&ob[..r]);
    } else {
        let xb: Vec<DualSVec64<N>> = (0..k).map(seed).collect();
        let mut ob = vec![DualSVec64::<N>::from_re(0.0); r];
        block.eval(&xb, &mut ob);
        write(&ob);
    }
}

/// Lower-and-upper (full, row-major `k x k`) Hessian of `sum_i lambda_i c_i(x)`.
pub(crate) fn lagrangian_hessian<B: Block>(block: &B, x: &[f64], lambda: &[f64], hess: &mut [f64]) {
    let k = x.len();
    let r = lambda.len();
    let zero = HyperDual64::from_re(0.0);
    let mut xs_stack = [zero; STACK];
    let mut os_stack = [zero; STACK];
    let mut xs_heap = Vec::new();
    let mut os_heap = Vec::new();
    let (xs, os): (&mut [HyperDual64], &mut [HyperDual64]) = if k <= STACK && r <= STACK {
        (&mut xs_stack[..k], &mut os_stack[..r])
    } else {
        xs_heap.resize(k, zero);
        os_heap.resize(r, zero);
        (&mut xs_heap[..], &mut os_heap[..])
    };
    for a in 0..k {
        for b in a..k {
            for (j, xj) in xs.iter_mut().enumerate() {
                let mut d = HyperDual64::from_re(x[j]);
                if j == a {
                    d = d.derivative1();
                }
                if j == b {
                    d = d.derivative2();
                }
                *xj = d;
            }
            block.eval(xs, os);
            let h: f64 = os
                .iter()
                .zip(lambda)
                .map(|(o, l)| o.eps1eps2 * l)
                .sum::<f64>();
            hess[a * k + b] = h;
            hess[b * k + a] = h;
        }
    }
}

/// Result of [`check_jacobian`]: dual-number Jacobian against central differences.
#[derive(Debug, Clone, PartialEq)]
pub struct JacobianCheck {
    /// Largest absolute difference between the two Jacobians.
    pub max_abs_err: f64,
    /// Largest difference relative to `max(1, |dual entry|)`.
    pub max_rel_err: f64,
    /// Residuals at `x`.
    pub residuals: Vec<f64>,
    /// Dual-number Jacobian, row-major `residuals x vars`.
    pub jacobian: Vec<f64>,
    /// Central-difference Jacobian, row-major.
    pub finite_difference: Vec<f64>,
}

/// Compare a block's dual-number Jacobian at `x` with central differences of step `h`
/// (relative: the step for variable j is `h * max(1, |x_j|)`).
///
/// Use it on your own blocks in tests: `max_rel_err` should be around `h^2` for smooth blocks.
pub fn check_jacobian<B: Block>(block: &B, x: &[f64], h: f64) -> JacobianCheck {
    let k = x.len();
    let r = block.residuals();
    let mut residuals = vec![0.0; r];
    let mut jac = vec![0.0; r * k];
    jacobian(block, x, &mut residuals, &mut jac);
    let mut fd = vec![0.0; r * k];
    let mut xp = x.to_vec();
    let mut plus = vec![0.0; r];
    let mut minus = vec![0.0; r];
    for j in 0..k {
        let step = h * x[j].abs().max(1.0);
        xp[j] = x[j] + step;
        block.eval(&xp, &mut plus);
        xp[j] = x[j] - step;
        block.eval(&xp, &mut minus);
        xp[j] = x[j];
        for i in 0..r {
            fd[i * k + j] = (plus[i] - minus[i]) / (2.0 * step);
        }
    }
    let mut max_abs_err = 0.0f64;
    let mut max_rel_err = 0.0f64;
    for (a, b) in jac.iter().zip(&fd) {
        let e = (a - b).abs();
        let e = if e.is_nan() { f64::INFINITY } else { e };
        max_abs_err = max_abs_err.max(e);
        max_rel_err = max_rel_err.max(e / a.abs().max(1.0));
    }
    JacobianCheck {
        max_abs_err,
        max_rel_err,
        residuals,
        jacobian: jac,
        finite_difference: fd,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::DualNum;

    struct Poly;
    impl Block for Poly {
        fn residuals(&self) -> usize {
            2
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            let mut s = D::from(0.0);
            let mut p = D::from(1.0);
            for (j, xj) in x.iter().enumerate() {
                s += *xj * *xj * ((j + 1) as f64);
                p *= xj.sin() + 2.0;
            }
            out[0] = s;
            out[1] = p;
        }
    }

    #[test]
    fn jacobian_matches_closed_form_for_all_arities() {
        for k in [1usize, 3, 8, 9, 16, 17, 40] {
            let x: Vec<f64> = (0..k).map(|j| 0.1 * j as f64 - 0.7).collect();
            let mut res = vec![0.0; 2];
            let mut jac = vec![0.0; 2 * k];
            jacobian(&Poly, &x, &mut res, &mut jac);
            let p: f64 = x.iter().map(|v| v.sin() + 2.0).product();
            for j in 0..k {
                let d0 = 2.0 * x[j] * (j + 1) as f64;
                let d1 = p / (x[j].sin() + 2.0) * x[j].cos();
                assert!((jac[j] - d0).abs() < 1e-12, "k={k} j={j}");
                assert!(
                    (jac[k + j] - d1).abs() < 1e-12 * p.abs().max(1.0),
                    "k={k} j={j}"
                );
            }
            assert!((res[1] - p).abs() < 1e-12 * p.abs());
        }
    }

    #[test]
    fn hessian_matches_closed_form() {
        let x = [0.3, -0.2, 1.1];
        let lambda = [2.0, 0.0];
        let mut h = vec![0.0; 9];
        lagrangian_hessian(&Poly, &x, &lambda, &mut h);
        for a in 0..3 {
            for b in 0..3 {
                let want = if a == b {
                    2.0 * 2.0 * (a + 1) as f64
                } else {
                    0.0
                };
                assert!((h[a * 3 + b] - want).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn checker_agrees_on_smooth_block() {
        let c = check_jacobian(&Poly, &[0.1, 0.2, -0.3, 0.4, 1.5], 1e-6);
        assert!(c.max_rel_err < 1e-7, "{c:?}");
    }
}
