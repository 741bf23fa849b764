//! Measurement-set JSON and validation.
//!
//! A measurement set is the serde form of [`MeasurementSet`] (documented in the README, grove
//! section): `rows`, `trees_per_row`, `corridors` (R - 1 of them, each `ell0` plus T - 1
//! `cells` with the nine Fig. 3 quantities, each `{mean, var, n}` in radians / metres and
//! rad^2 / m^2), and `fictitious` (grid sites `{row, pos}` where perception inserted a virtual
//! tree).
//!
//! [`validate`] checks the shape (grove at least 2 x 2, R - 1 corridors, T - 1 cells each),
//! finite means and variances, positive lengths, at least 1 sample per quantity, fictitious
//! sites inside the grid, and **floors** variances below the sensor minimum
//! ([`VarianceFloor`]; zero and negative variances included), counting how many it floored.
//! A quantity seen in a single scan (`n = 1`) has no sample variance: measurement reports the
//! sensor model's variance for it, validation accepts it (floored like any other) and counts
//! it in [`ValidationReport::single_sample`]; `n = 0` (never seen) is an error.

use super::Error;
use super::synth::for_each_obs;
use super::types::{CornerTrees, MeasurementSet, Point};

/// Minimum variances of a reported mean (documented sensor minimum).
///
/// The default sensor is the SICK LMS-200 (design.md section 6): range noise +-5 mm uniform
/// (sigma 2.9 mm per beam) and angle noise +-0.7 mrad (sigma 0.4 mrad). Means of many strongly
/// correlated scans are not much better than one scan, so no variance may claim more than
/// sigma = 1 mm for a length or 0.1 mrad for an angle: the defaults are `1e-6` m^2 and `1e-8`
/// rad^2. Smaller (including zero or negative) variances are raised to the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarianceFloor {
    /// Minimum variance of an angle, rad^2. Default 1e-8 (sigma 0.1 mrad).
    pub angle_var: f64,
    /// Minimum variance of a length, m^2. Default 1e-6 (sigma 1 mm).
    pub length_var: f64,
}

impl Default for VarianceFloor {
    fn default() -> Self {
        Self {
            angle_var: 1e-8,
            length_var: 1e-6,
        }
    }
}

/// What validation changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValidationReport {
    /// Number of variances raised to the floor.
    pub floored: usize,
    /// Number of quantities seen in a single scan (`n = 1`), whose variance is the sensor
    /// model's (at least the floor) rather than a sample variance.
    pub single_sample: usize,
}

fn quantity_names(n_cells: usize) -> Vec<String> {
    let mut v = vec!["ell[0]".to_string()];
    for n in 1..=n_cells {
        for q in [
            "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell",
        ] {
            v.push(format!("{q}[{n}]"));
        }
    }
    v
}

/// The shape checks of [`validate`] alone (grove at least 2 x 2, R - 1 corridors of T - 1
/// cells), for builders that index by grid site.
pub(crate) fn check_shape(ms: &MeasurementSet) -> Result<(), Error> {
    let (r, t) = (ms.rows, ms.trees_per_row);
    if r < 2 || t < 2 {
        return Err(Error::GroveTooSmall {
            rows: r,
            trees_per_row: t,
        });
    }
    if ms.corridors.len() != r - 1 {
        return Err(Error::CorridorCount {
            rows: r,
            expected: r - 1,
            found: ms.corridors.len(),
        });
    }
    for (j, c) in ms.corridors.iter().enumerate() {
        if c.cells.len() != t - 1 {
            return Err(Error::CellCount {
                corridor: j,
                expected: t - 1,
                found: c.cells.len(),
            });
        }
    }
    Ok(())
}

/// Validate a measurement set in place (flooring variances); see the module docs.
pub fn validate(ms: &mut MeasurementSet, floor: &VarianceFloor) -> Result<ValidationReport, Error> {
    if !(floor.angle_var.is_finite()
        && floor.angle_var > 0.0
        && floor.length_var.is_finite()
        && floor.length_var > 0.0)
    {
        return Err(Error::InvalidSettings {
            field: "variance_floor",
            reason: "both floors must be finite and > 0".into(),
        });
    }
    check_shape(ms)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    for id in &ms.fictitious {
        if id.row >= r || id.pos >= t {
            return Err(Error::FictitiousOutside(*id));
        }
    }
    let mut report = ValidationReport::default();
    for (j, c) in ms.corridors.iter_mut().enumerate() {
        let names = quantity_names(c.cells.len());
        let mut k = 0usize;
        let mut err = None;
        for_each_obs(c, |o, angle| {
            let name = || names.get(k).cloned().unwrap_or_default();
            if err.is_none() {
                if !(o.mean.is_finite() && !o.var.is_nan() && o.var != f64::INFINITY) {
                    err = Some(Error::NonFinite {
                        corridor: j,
                        quantity: name(),
                        mean: o.mean,
                        var: o.var,
                    });
                } else if o.n == 0 {
                    err = Some(Error::TooFewSamples {
                        corridor: j,
                        quantity: name(),
                        n: o.n,
                    });
                } else if !angle && o.mean <= 0.0 {
                    err = Some(Error::NonPositiveLength {
                        corridor: j,
                        quantity: name(),
                        mean: o.mean,
                    });
                } else {
                    report.single_sample += usize::from(o.n == 1);
                    let f = if angle {
                        floor.angle_var
                    } else {
                        floor.length_var
                    };
                    if o.var < f {
                        o.var = f;
                        report.floored += 1;
                    }
                }
            }
            k += 1;
        });
        if let Some(e) = err {
            return Err(e);
        }
    }
    Ok(report)
}

/// Deserialize JSON, an error naming where in the document it happened (e.g.
/// `corridors[2].cells[4].gamma.mean: invalid type: null, expected f64 at line 1 column 1655`:
/// JSON has no NaN, so a NaN written as `null` or a string is reported by its quantity).
fn from_json_at_path<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." {
            inner.to_string()
        } else {
            format!("{path}: {inner}")
        }
    })?;
    de.end().map_err(|e| e.to_string())?;
    Ok(value)
}

impl MeasurementSet {
    /// Parse a measurement set from JSON (not yet validated; see [`validate`]).
    pub fn from_json(text: &str) -> Result<Self, Error> {
        from_json_at_path(text).map_err(Error::Json)
    }

    /// Write a measurement set as pretty JSON.
    pub fn to_json(&self) -> Result<String, Error> {
        serde_json::to_string_pretty(self).map_err(|e| Error::Json(e.to_string()))
    }
}

impl CornerTrees {
    /// Parse the four corners from JSON
    /// (`{"first_row_start": [x, y], "first_row_end": ..., "last_row_start": ...,
    /// "last_row_end": ...}`, metres in the local frame).
    pub fn from_json(text: &str) -> Result<Self, Error> {
        let c: CornerTrees = from_json_at_path(text).map_err(Error::CornersJson)?;
        let all: [Point; 4] = [
            c.first_row_start,
            c.first_row_end,
            c.last_row_start,
            c.last_row_end,
        ];
        if all.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(Error::NonFiniteKnown);
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::synth::{exact_measurements, regular_grove};
    use crate::grove::types::TreeId;

    fn set() -> MeasurementSet {
        exact_measurements(&regular_grove(3, 4, 6.0, 4.0), 1e-6, 1e-4, 20).unwrap()
    }

    #[test]
    fn json_round_trip() {
        let ms = set();
        let back = MeasurementSet::from_json(&ms.to_json().unwrap()).unwrap();
        assert_eq!(ms, back);
        assert!(matches!(
            MeasurementSet::from_json("{\"rows\": 2}"),
            Err(Error::Json(_))
        ));
    }

    #[test]
    fn bad_sets_are_rejected_with_the_place_named() {
        let f = VarianceFloor::default();
        let mut ms = set();
        ms.corridors[1].cells.pop();
        assert_eq!(
            validate(&mut ms, &f),
            Err(Error::CellCount {
                corridor: 1,
                expected: 3,
                found: 2
            })
        );
        let mut ms = set();
        ms.corridors.pop();
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::CorridorCount { .. })
        ));
        let mut ms = set();
        ms.corridors[0].cells[2].gamma.mean = f64::NAN;
        match validate(&mut ms, &f) {
            Err(Error::NonFinite {
                corridor, quantity, ..
            }) => {
                assert_eq!((corridor, quantity.as_str()), (0, "gamma[3]"));
            }
            other => panic!("{other:?}"),
        }
        let mut ms = set();
        ms.corridors[1].cells[0].d2.n = 0;
        match validate(&mut ms, &f) {
            Err(Error::TooFewSamples { quantity, .. }) => assert_eq!(quantity, "d2[1]"),
            other => panic!("{other:?}"),
        }
        // A single sample is accepted with its (floored) sensor-model variance and counted.
        let mut ms = set();
        ms.corridors[1].cells[0].d2.n = 1;
        ms.corridors[1].cells[0].d2.var = 0.0;
        ms.corridors[0].cells[1].beta.n = 1;
        let report = validate(&mut ms, &f).unwrap();
        assert_eq!(report.single_sample, 2);
        assert_eq!(ms.corridors[1].cells[0].d2.var, f.length_var);
        let mut ms = set();
        ms.corridors[0].ell0.mean = -1.0;
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::NonPositiveLength { .. })
        ));
        let mut ms = set();
        ms.fictitious.push(TreeId { row: 3, pos: 0 });
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::FictitiousOutside(_))
        ));
        let mut ms = set();
        ms.rows = 1;
        ms.corridors.clear();
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::GroveTooSmall { .. })
        ));
    }

    #[test]
    fn tiny_zero_and_negative_variances_are_floored() {
        let f = VarianceFloor::default();
        let mut ms = set();
        ms.corridors[0].cells[0].alpha.var = 0.0;
        ms.corridors[0].cells[0].d1.var = -3.0;
        ms.corridors[1].cells[1].varsigma.var = 1e-20;
        let rep = validate(&mut ms, &f).unwrap();
        assert_eq!(rep.floored, 3);
        assert_eq!(ms.corridors[0].cells[0].alpha.var, f.angle_var);
        assert_eq!(ms.corridors[0].cells[0].d1.var, f.length_var);
        assert_eq!(ms.corridors[1].cells[1].varsigma.var, f.angle_var);
        // Already valid sets are untouched.
        let mut ok = set();
        assert_eq!(validate(&mut ok, &f).unwrap().floored, 0);
        assert_eq!(ok, set());
    }
}
