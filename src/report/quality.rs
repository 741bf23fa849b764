//! Measurement quality against a known truth: for each Fig. 3 quantity, the bias, the rms
//! error and the rms of the standardised error `(measured - true) / sigma` of the measurement
//! set, split into the *extremal* cells (cell 1, cell N and the base rung ell_0 of every
//! corridor: the quantities that touch tree lines 0 and T-1) and the interior ones.
//!
//! An honest a-priori variance gives an rms standardised error near 1; a value of 3 means the
//! variances are about 9 times too small. A bias that is large against the rms error is a
//! systematic error that averaging scans cannot remove.

use super::accuracy::Error;
use crate::geometry::wrap_angle;
use crate::grove::{Grove, MeasurementSet, Obs, Point, corridor_obs_exact};
use serde::{Deserialize, Serialize};

/// Names of the quantities, in the order of [`QuantityQuality`] rows.
pub const QUANTITY_NAMES: [&str; 9] = [
    "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell",
];

/// Error statistics of one quantity over a group of cells.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorGroup {
    /// Observations counted.
    pub count: usize,
    /// Mean error (measured - true), radians or metres.
    pub bias: f64,
    /// Root mean square error, radians or metres.
    pub rms: f64,
    /// Root mean square of the standardised error (error / a-priori sigma).
    pub rms_z: f64,
    /// Root mean square of the a-priori sigma, radians or metres.
    pub rms_sigma: f64,
}

/// One quantity's errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantityQuality {
    /// `alpha`, ..., `ell` (ell includes the base rungs ell_0).
    pub name: String,
    /// An angle (radians) or a length (metres).
    pub is_angle: bool,
    /// Cells 1 and N and the base rung of every corridor.
    pub extremal: ErrorGroup,
    /// The other cells.
    pub interior: ErrorGroup,
}

/// Per-quantity errors pooled over runs (count-weighted: bias and mean squares), in the order
/// of the first table; `None` when no run has a table or their quantities differ.
pub fn pool_quality(tables: &[&[QuantityQuality]]) -> Option<Vec<QuantityQuality>> {
    let first = tables.first()?;
    if tables.iter().any(|t| t.len() != first.len()) {
        return None;
    }
    let pool = |k: usize, g: &dyn Fn(&QuantityQuality) -> ErrorGroup| {
        let (mut n, mut e, mut e2, mut z2, mut v) = (0usize, 0.0, 0.0, 0.0, 0.0);
        for t in tables {
            let x = g(&t[k]);
            let c = x.count as f64;
            n += x.count;
            e += c * x.bias;
            e2 += c * x.rms * x.rms;
            z2 += c * x.rms_z * x.rms_z;
            v += c * x.rms_sigma * x.rms_sigma;
        }
        let d = (n as f64).max(1.0);
        ErrorGroup {
            count: n,
            bias: e / d,
            rms: (e2 / d).sqrt(),
            rms_z: (z2 / d).sqrt(),
            rms_sigma: (v / d).sqrt(),
        }
    };
    Some(
        first
            .iter()
            .enumerate()
            .map(|(k, q)| QuantityQuality {
                name: q.name.clone(),
                is_angle: q.is_angle,
                extremal: pool(k, &|q| q.extremal),
                interior: pool(k, &|q| q.interior),
            })
            .collect(),
    )
}

#[derive(Default, Clone, Copy)]
struct Sums {
    n: usize,
    e: f64,
    e2: f64,
    z2: f64,
    v: f64,
}

impl Sums {
    fn add(&mut self, err: f64, var: f64) {
        self.n += 1;
        self.e += err;
        self.e2 += err * err;
        self.z2 += err * err / var;
        self.v += var;
    }
    fn group(&self) -> ErrorGroup {
        if self.n == 0 {
            return ErrorGroup::default();
        }
        let n = self.n as f64;
        ErrorGroup {
            count: self.n,
            bias: self.e / n,
            rms: (self.e2 / n).sqrt(),
            rms_z: (self.z2 / n).sqrt(),
            rms_sigma: (self.v / n).sqrt(),
        }
    }
}

/// Compare a measurement set with the true grove it measured.
pub fn measurement_quality(
    ms: &MeasurementSet,
    truth: &Grove,
) -> Result<Vec<QuantityQuality>, Error> {
    if truth.rows != ms.rows || truth.trees_per_row != ms.trees_per_row {
        return Err(Error::Shape {
            map_rows: ms.rows,
            map_trees: ms.trees_per_row,
            rows: truth.rows,
            trees: truth.trees_per_row,
        });
    }
    let t = ms.trees_per_row;
    let row = |r: usize| -> Vec<Point> {
        truth.trees[r * t..(r + 1) * t]
            .iter()
            .map(|x| x.pos)
            .collect()
    };
    // sums[quantity][extremal?]
    let mut sums = [[Sums::default(); 2]; 9];
    for (j, c) in ms.corridors.iter().enumerate() {
        let exact =
            corridor_obs_exact(&row(j), &row(j + 1), 1.0, 1.0).map_err(|e| Error::Truth {
                corridor: j,
                message: e.to_string(),
            })?;
        let mut add = |k: usize, ext: bool, m: &Obs, x: &Obs, angle: bool| {
            let d = m.mean - x.mean;
            let err = if angle { wrap_angle(d) } else { d };
            sums[k][usize::from(ext)].add(err, m.var);
        };
        add(8, true, &c.ell0, &exact.ell0, false);
        let last = c.cells.len();
        for (i, (m, x)) in c.cells.iter().zip(&exact.cells).enumerate() {
            let ext = i == 0 || i + 1 == last;
            let (mut m, mut x) = (*m, *x);
            for (k, (a, b)) in m
                .quantities_mut()
                .into_iter()
                .zip(x.quantities_mut())
                .enumerate()
            {
                add(k, ext, a, b, k < 5);
            }
        }
    }
    Ok(QUANTITY_NAMES
        .iter()
        .zip(sums)
        .enumerate()
        .map(|(k, (name, s))| QuantityQuality {
            name: (*name).into(),
            is_angle: k < 5,
            extremal: s[1].group(),
            interior: s[0].group(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooled_quality_weights_runs_by_count() {
        let g = |count, bias: f64, rms: f64| ErrorGroup {
            count,
            bias,
            rms,
            rms_z: rms * 10.0,
            rms_sigma: 0.1,
        };
        let q = |e: ErrorGroup| QuantityQuality {
            name: "d1".into(),
            is_angle: false,
            extremal: e,
            interior: e,
        };
        let a = [q(g(1, 1.0, 1.0))];
        let b = [q(g(3, 0.0, 3.0f64.sqrt()))];
        let p = pool_quality(&[&a, &b]).unwrap();
        // bias (1 * 1 + 3 * 0) / 4, rms sqrt((1 + 3 * 3) / 4).
        assert_eq!(p[0].extremal.count, 4);
        assert!((p[0].extremal.bias - 0.25).abs() < 1e-15);
        assert!((p[0].interior.rms - 2.5f64.sqrt()).abs() < 1e-15);
        assert!(pool_quality(&[]).is_none());
    }
    use crate::grove::{Tree, TreeId};

    fn grove(rows: usize, trees: usize, shift: f64) -> Grove {
        let mut out = Vec::new();
        for r in 0..rows {
            for p in 0..trees {
                // A mild irregularity so no quantity is trivially zero.
                let x = 6.0 * r as f64 + 0.1 * ((r * 7 + p * 3) % 5) as f64 + shift;
                let y = 4.0 * p as f64 + 0.05 * ((r * 3 + p) % 4) as f64;
                out.push(Tree {
                    id: TreeId { row: r, pos: p },
                    pos: [x, y],
                    radius_m: 0.15,
                    missing: false,
                });
            }
        }
        Grove {
            rows,
            trees_per_row: trees,
            trees: out,
        }
    }

    fn exact_set(g: &Grove, var: f64) -> MeasurementSet {
        let t = g.trees_per_row;
        let row = |r: usize| -> Vec<Point> {
            g.trees[r * t..(r + 1) * t].iter().map(|x| x.pos).collect()
        };
        MeasurementSet {
            rows: g.rows,
            trees_per_row: t,
            corridors: (0..g.rows - 1)
                .map(|j| corridor_obs_exact(&row(j), &row(j + 1), var, var).unwrap())
                .collect(),
            fictitious: vec![],
            correlations: Vec::new(),
        }
    }

    #[test]
    fn exact_measurements_have_zero_error_and_known_offsets_are_seen() {
        let g = grove(3, 5, 0.0);
        let mut ms = exact_set(&g, 1e-4);
        let q = measurement_quality(&ms, &g).unwrap();
        assert_eq!(q.len(), 9);
        for row in &q {
            assert!(
                row.extremal.rms < 1e-12 && row.interior.rms < 1e-12,
                "{}",
                row.name
            );
        }
        // 2 corridors x (cells 1, 4 and ell_0) extremal; cells 2, 3 interior.
        assert_eq!(q[8].extremal.count, 6);
        assert_eq!(q[8].interior.count, 4);
        assert_eq!(q[0].extremal.count, 4);
        // Every d1 measured 1 cm long with sigma 1 cm: bias 1 cm, rms z 1.
        for c in &mut ms.corridors {
            for cell in &mut c.cells {
                cell.d1.mean += 0.01;
            }
        }
        let q = measurement_quality(&ms, &g).unwrap();
        let d1 = &q[5];
        assert!((d1.extremal.bias - 0.01).abs() < 1e-12);
        assert!((d1.interior.rms - 0.01).abs() < 1e-12);
        assert!((d1.interior.rms_z - 1.0).abs() < 1e-9);
        assert!((d1.interior.rms_sigma - 0.01).abs() < 1e-12);
    }

    #[test]
    fn a_grove_of_another_shape_is_an_error() {
        let g = grove(3, 5, 0.0);
        let ms = exact_set(&grove(3, 4, 0.0), 1e-4);
        assert!(matches!(
            measurement_quality(&ms, &g),
            Err(Error::Shape { .. })
        ));
    }
}
