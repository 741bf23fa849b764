//! Symmetric Ruiz equilibration of the assembled matrix.

use super::SymSystem;

/// Ruiz passes of an equilibration from `D = I`.
const RUIZ_PASSES: usize = 4;

/// The previous equilibration is kept (one more pass from it) while the largest entry of
/// every row of `D K D` with the new values stays within this factor of 1.
const RUIZ_KEEP: f64 = 2.0;

impl SymSystem {
    /// Equilibrate the current values: `D` with the largest entry of every row of `D K D` at
    /// most 1 (and near 1), then `scaled = D K D` ([`SymSystem::apply_scale`]): [`RUIZ_PASSES`]
    /// Ruiz passes from `D = I`, or a single pass from the previous `D` when that still scales
    /// every row's largest entry to within [`RUIZ_KEEP`] of 1 (the next iterate's values: each
    /// pass is a sweep over the matrix, and four took a third as long as a factorisation of
    /// the lifted N = 1000 corridor).
    pub(super) fn equilibrate(&mut self) {
        let mut m = vec![0.0f64; self.dim];
        let keep = self.equilibrated && {
            self.row_maxima(&mut m);
            m.iter()
                .all(|&v| v == 0.0 || (1.0 / RUIZ_KEEP..=RUIZ_KEEP).contains(&v))
        };
        if keep {
            self.ruiz_update(&m);
        } else {
            self.scale.fill(1.0);
            for _ in 0..RUIZ_PASSES {
                self.row_maxima(&mut m);
                self.ruiz_update(&m);
            }
        }
        self.equilibrated = true;
        self.apply_scale();
    }

    /// `m[i]`: the largest magnitude in row `i` of `D K D`.
    fn row_maxima(&self, m: &mut [f64]) {
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let d = &self.scale;
        m.fill(0.0);
        for j in 0..self.dim {
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let a = (d[i] * self.values[p] * d[j]).abs();
                if a > m[i] {
                    m[i] = a;
                }
                if a > m[j] {
                    m[j] = a;
                }
            }
        }
    }

    /// One Ruiz step: `D <- D / sqrt(m)` for the row maxima `m` (rows without a finite,
    /// nonzero maximum keep their scale).
    fn ruiz_update(&mut self, m: &[f64]) {
        for (d, &mi) in self.scale.iter_mut().zip(m) {
            if mi > 0.0 && mi.is_finite() {
                *d /= mi.sqrt();
            }
        }
    }

    /// `scaled = D K D` with the current scale `D`, and its infinity norm.
    pub(super) fn apply_scale(&mut self) {
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let d = &self.scale;
        let mut rows = vec![0.0f64; self.dim];
        for j in 0..self.dim {
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = d[i] * self.values[p] * d[j];
                self.scaled[p] = v;
                rows[i] += v.abs();
                if i != j {
                    rows[j] += v.abs();
                }
            }
        }
        self.norm_inf = rows.iter().copied().fold(0.0, f64::max);
    }
}

#[cfg(test)]
mod tests {
    use super::super::Ordering;
    use super::*;

    /// A tridiagonal quasi-definite system `[[W, J^T], [J, 0]]`-like, weights spread over
    /// six orders of magnitude, with its values times `f`.
    fn system(f: &[f64]) -> SymSystem {
        let dim = f.len();
        let mut entries = Vec::new();
        let mut vals = Vec::new();
        for k in 0..dim as u32 {
            entries.push((k, k));
            vals.push(10f64.powi(k as i32 % 7 - 3) * f[k as usize]);
            if k + 1 < dim as u32 {
                entries.push((k, k + 1));
                vals.push(0.5 * f[k as usize]);
            }
        }
        let (mut sys, slots) = SymSystem::new(dim, &entries, vec![1; dim], Ordering::Amd).unwrap();
        let v = sys.values_mut();
        for (s, x) in slots.iter().zip(&vals) {
            v[*s as usize] += x;
        }
        sys
    }

    fn largest_row_entries(sys: &SymSystem) -> Vec<f64> {
        let mut rows = vec![0.0f64; sys.dim];
        let (cp, ri) = (sys.pattern.col_ptr(), sys.pattern.row_idx());
        for j in 0..sys.dim {
            for p in cp[j]..cp[j + 1] {
                rows[ri[p]] = rows[ri[p]].max(sys.scaled[p].abs());
                rows[j] = rows[j].max(sys.scaled[p].abs());
            }
        }
        rows
    }

    #[test]
    fn later_equilibrations_start_from_the_previous_scale_while_it_fits() {
        let n = 40;
        let mut sys = system(&vec![1.0; n]);
        sys.equilibrate();
        let cold = sys.scale.clone();
        // Values of a nearby iterate: one pass from the previous scale, rows still near 1.
        let near = system(
            &(0..n)
                .map(|i| 1.0 + 0.05 * (i as f64).sin())
                .collect::<Vec<_>>(),
        );
        sys.values_mut().copy_from_slice(&near.values);
        sys.equilibrate();
        assert_ne!(sys.scale, cold, "one more Ruiz pass changes the scale");
        let mut fresh = near;
        fresh.equilibrate();
        for (a, b) in sys.scale.iter().zip(&fresh.scale) {
            assert!((a / b - 1.0).abs() < 0.1, "warm {a} vs cold {b}");
        }
        assert!(
            largest_row_entries(&sys)
                .iter()
                .all(|&m| (0.5..=1.0 + 1e-12).contains(&m))
        );
        // Values a hundred times larger in half the rows: the previous scale does not fit,
        // the equilibration starts again from D = I (the same scale as a fresh system's).
        let far_f: Vec<f64> = (0..n)
            .map(|i| if i < n / 2 { 100.0 } else { 1.0 })
            .collect();
        let far = system(&far_f);
        sys.values_mut().copy_from_slice(&far.values);
        sys.equilibrate();
        let mut fresh = far;
        fresh.equilibrate();
        assert_eq!(sys.scale, fresh.scale);
    }
}
