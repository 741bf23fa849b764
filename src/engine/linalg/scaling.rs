//! Symmetric Ruiz equilibration of the assembled matrix.

use super::SymSystem;

impl SymSystem {
    pub(super) fn equilibrate(&mut self) {
        let n = self.dim;
        let cp = self.pattern.col_ptr();
        let ri = self.pattern.row_idx();
        let d = &mut self.scale;
        d.fill(1.0);
        let mut m = vec![0.0f64; n];
        for _ in 0..4 {
            m.fill(0.0);
            for j in 0..n {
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
            for i in 0..n {
                if m[i] > 0.0 && m[i].is_finite() {
                    d[i] /= m[i].sqrt();
                }
            }
        }
        self.apply_scale();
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
