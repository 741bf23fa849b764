//! Dense LU with partial pivoting, computed and applied sequentially (for small dense systems:
//! the reduced 4N+1 corridor path, where faer's default global parallelism spends more time
//! waking threads than computing).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::lu::partial_pivoting::factor::{lu_in_place, lu_in_place_scratch};
use faer::linalg::lu::partial_pivoting::solve::{solve_in_place_scratch, solve_in_place_with_conj};
use faer::perm::PermRef;
use faer::{Conj, Mat, Par};

/// A dense LU factorisation with partial pivoting of a square matrix.
pub(crate) struct DenseLu {
    lu: Mat<f64>,
    perm: Vec<usize>,
    perm_inv: Vec<usize>,
}

impl DenseLu {
    /// Factor the `n x n` matrix stored column-major in `a` (`a[col * n + row]`); `None` when
    /// it is singular to working precision (a pivot below `1e-14` times the largest) or not
    /// finite, or when `a` does not hold `n * n` entries.
    pub(crate) fn factor(a: &[f64], n: usize) -> Option<Self> {
        if n.checked_mul(n) != Some(a.len()) {
            return None;
        }
        let mut lu = Mat::<f64>::from_fn(n, n, |i, j| a[j * n + i]);
        let mut perm = vec![0usize; n];
        let mut perm_inv = vec![0usize; n];
        let par = Par::Seq;
        let mut mem = MemBuffer::new(lu_in_place_scratch::<usize, f64>(
            n,
            n,
            par,
            Default::default(),
        ));
        lu_in_place(
            lu.as_mut(),
            &mut perm,
            &mut perm_inv,
            par,
            MemStack::new(&mut mem),
            Default::default(),
        );
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for i in 0..n {
            let d = lu[(i, i)].abs();
            lo = lo.min(d);
            hi = hi.max(d);
        }
        if !(lo.is_finite() && hi.is_finite()) || lo <= hi * 1e-14 {
            return None;
        }
        Some(Self { lu, perm, perm_inv })
    }

    /// Solve `A x = b`; `None` when `b` has the wrong length or the solution is not finite.
    pub(crate) fn solve(&self, b: &[f64]) -> Option<Vec<f64>> {
        let dim = self.perm.len();
        if b.len() != dim {
            return None;
        }
        let par = Par::Seq;
        let mut rhs = Mat::<f64>::from_fn(dim, 1, |i, _| b[i]);
        let mut mem = MemBuffer::new(solve_in_place_scratch::<usize, f64>(dim, 1, par));
        // The packed factor: the unit lower and the upper triangular solves each read only
        // their own triangle.
        let perm = PermRef::new_checked(&self.perm, &self.perm_inv, dim);
        let lu = self.lu.as_ref();
        solve_in_place_with_conj(
            lu,
            lu,
            perm,
            Conj::No,
            rhs.as_mut(),
            par,
            MemStack::new(&mut mem),
        );
        let x: Vec<f64> = (0..dim).map(|i| rhs[(i, 0)]).collect();
        x.iter().all(|s| s.is_finite()).then_some(x)
    }
}

#[cfg(test)]
mod tests {
    use super::DenseLu;

    #[test]
    fn dense_lu_solves_a_pivoting_system_and_refuses_a_singular_one() {
        // [[0, 1], [2, 3]] (column-major) needs a row exchange.
        let a = [0.0, 2.0, 1.0, 3.0];
        let lu = DenseLu::factor(&a, 2).expect("regular");
        let x = lu.solve(&[1.0, 5.0]).expect("finite");
        // 0 x0 + 1 x1 = 1, 2 x0 + 3 x1 = 5 -> x1 = 1, x0 = 1.
        assert!(
            (x[0] - 1.0).abs() < 1e-15 && (x[1] - 1.0).abs() < 1e-15,
            "{x:?}"
        );
        assert!(DenseLu::factor(&[1.0, 2.0, 2.0, 4.0], 2).is_none());
        assert!(DenseLu::factor(&[1.0, 2.0, 3.0], 2).is_none());
        assert!(lu.solve(&[1.0]).is_none());
    }
}
