//! Measurement-set JSON and validation.
//!
//! A measurement set is the serde form of [`MeasurementSet`] (documented in docs/formats.md):
//! `rows`, `trees_per_row`, `corridors` (R - 1 of them, each `ell0` plus T - 1
//! `cells` with the nine Fig. 3 quantities, each `{mean, var, n}` in radians / metres and
//! rad^2 / m^2), and `fictitious` (grid sites `{row, pos}` where perception inserted a virtual
//! tree).
//!
//! [`validate`] checks the shape (grove at least 2 x 2, R - 1 corridors, T - 1 cells each),
//! finite means and variances, positive lengths, at least 1 sample per quantity, angles in
//! radians ([`angle_range`]: a mean outside its range, or a standard deviation above pi, is an
//! error), fictitious sites inside the grid, and **floors** variances below the sensor minimum
//! ([`VarianceFloor`]; zero and negative variances included), counting how many it floored
//! and listing the first [`FLOORED_LISTED`] of them ([`FlooredVariance`]).
//! A quantity seen in a single scan (`n = 1`) has no sample variance: measurement reports the
//! sensor model's variance for it, validation accepts it (floored like any other) and counts
//! it in [`ValidationReport::single_sample`]; `n = 0` (never seen) is an error.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::Error;
use super::global::Quantity;
use super::types::{CellObs, CornerTrees, MeasurementSet, Obs, Point};

/// Minimum variances of a reported mean (documented sensor minimum).
///
/// The default sensor is the SICK LMS-200 (design.md section 6): range noise +-5 mm uniform
/// (sigma 2.9 mm per beam) and angle noise +-0.7 mrad (sigma 0.4 mrad). Means of many strongly
/// correlated scans are not much better than one scan, so no variance may claim more than
/// sigma = 1 mm for a length or 0.1 mrad for an angle: the defaults are `1e-6` m^2 and `1e-8`
/// rad^2. Smaller (including zero or negative) variances are raised to the floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

/// How far an angle mean may lie outside its convention's range, radians (about 5.7 deg):
/// noise added to a mean that sits at a wrap boundary (synthetic noise is added after the
/// exact value was wrapped) stays inside; an angle in degrees (a right angle is 90) does not.
pub const ANGLE_TOLERANCE_RAD: f64 = 0.1;

/// The largest plausible standard deviation of an angle mean, radians: a wider one says
/// nothing about the angle (and is what a variance in deg^2 looks like).
pub const ANGLE_SIGMA_MAX_RAD: f64 = PI;

/// Largest length accepted in a measurement set, metres: every measured length (`d1`, `d2`,
/// `delta`, `ell`) spans neighbouring trees or rows, far below a kilometre.
pub const LENGTH_MAX_M: f64 = 1000.0;

/// Largest standard deviation accepted for a measured length, metres (variances above its
/// square are refused: no scan measures a tree spacing that badly).
pub const LENGTH_SIGMA_MAX_M: f64 = 100.0;

/// How many floored variances [`ValidationReport::floored_variances`] lists (the count is
/// [`ValidationReport::floored`]).
pub const FLOORED_LISTED: usize = 100;

/// The accepted range `[min, max]` of an angle quantity's mean in radians, tolerance
/// [`ANGLE_TOLERANCE_RAD`] included; `None` for a length.
///
/// - Turns `alpha`, `beta`: `(-pi, pi]` (both olivar producers wrap them so:
///   [`super::corridor_obs_exact`] and perception's measurement).
/// - `gamma`, `vartheta`, `varsigma`: `(-pi, 2 pi)`, the union of the two conventions olivar
///   writes: [`super::corridor_obs_exact`] gives `gamma`, `vartheta` counter-clockwise in
///   `[0, 2 pi)` and `varsigma` in `(-pi, pi]`; perception reports every angle's mean wrapped
///   to `(-pi, pi]` (a reflex interior angle comes out negative). The adjustment reads an
///   angle modulo 2 pi, so both are the same measurement.
pub fn angle_range(q: Quantity) -> Option<(f64, f64)> {
    let t = ANGLE_TOLERANCE_RAD;
    match q {
        Quantity::Alpha | Quantity::Beta => Some((-PI - t, PI + t)),
        Quantity::Gamma | Quantity::Vartheta | Quantity::Varsigma => Some((-PI - t, 2.0 * PI + t)),
        Quantity::D1 | Quantity::D2 | Quantity::Delta | Quantity::Ell => None,
    }
}

/// Where a quantity sits in the measurement-set JSON, e.g. `corridors[1].cells[2].gamma`
/// (cell 3) or `corridors[0].ell0` (`cell = 0`).
pub(crate) fn json_path(corridor: usize, cell: usize, quantity: Quantity) -> String {
    if cell == 0 {
        format!("corridors[{corridor}].ell0")
    } else {
        format!(
            "corridors[{corridor}].cells[{}].{}",
            cell - 1,
            quantity.name()
        )
    }
}

/// One variance that validation raised to the floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlooredVariance {
    /// Corridor index.
    pub corridor: usize,
    /// Cell index n (1..=N; 0 for the base rung `ell_0`).
    pub cell: usize,
    /// Which quantity.
    pub quantity: Quantity,
    /// The variance as given (rad^2 or m^2; may be zero or negative).
    pub given_var: f64,
    /// The floor it was raised to.
    pub floored_var: f64,
}

/// What validation changed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ValidationReport {
    /// Number of variances raised to the floor.
    pub floored: usize,
    /// The first [`FLOORED_LISTED`] of them, in measurement-set order (corridor, then cell).
    pub floored_variances: Vec<FlooredVariance>,
    /// Number of quantities seen in a single scan (`n = 1`), whose variance is the sensor
    /// model's (at least the floor) rather than a sample variance.
    pub single_sample: usize,
}

/// The nine quantities of a cell with their kind, in JSON order.
fn cell_quantities(c: &mut CellObs) -> [(Quantity, &mut Obs); 9] {
    [
        (Quantity::Alpha, &mut c.alpha),
        (Quantity::Beta, &mut c.beta),
        (Quantity::Gamma, &mut c.gamma),
        (Quantity::Vartheta, &mut c.vartheta),
        (Quantity::Varsigma, &mut c.varsigma),
        (Quantity::D1, &mut c.d1),
        (Quantity::D2, &mut c.d2),
        (Quantity::Delta, &mut c.delta),
        (Quantity::Ell, &mut c.ell),
    ]
}

/// Check every correlation entry: corridor and cells inside the grove (`ell` at cells
/// `0..=N`, the others at `1..=N`), two different quantities, a coefficient in [-1, 1].
fn check_correlations(ms: &MeasurementSet) -> Result<(), Error> {
    let cells = ms.trees_per_row.saturating_sub(1);
    let corridors = ms.rows.saturating_sub(1);
    for (index, c) in ms.correlations.iter().enumerate() {
        let bad = |reason: String| Err(Error::BadCorrelation { index, reason });
        if c.corridor >= corridors {
            return bad(format!(
                "corridor {} is outside the grove's {corridors} corridors",
                c.corridor
            ));
        }
        for (field, (cell, q)) in [("a", c.a), ("b", c.b)] {
            let first = usize::from(q != Quantity::Ell);
            if cell < first || cell > cells {
                return bad(format!(
                    "{field}: {}[{cell}] is not a quantity of a corridor of {cells} cells",
                    q.name()
                ));
            }
        }
        if c.a == c.b {
            return bad(format!("a and b are both {}[{}]", c.a.1.name(), c.a.0));
        }
        if !(c.rho.is_finite() && (-1.0..=1.0).contains(&c.rho)) {
            return bad(format!("rho {} is not in [-1, 1]", c.rho));
        }
    }
    Ok(())
}

/// Check one quantity and floor its variance.
fn check_obs(
    (corridor, cell, q): (usize, usize, Quantity),
    o: &mut Obs,
    floor: &VarianceFloor,
    report: &mut ValidationReport,
) -> Result<(), Error> {
    let name = || format!("{}[{cell}]", q.name());
    if !(o.mean.is_finite() && !o.var.is_nan() && o.var != f64::INFINITY) {
        return Err(Error::NonFinite {
            corridor,
            quantity: name(),
            mean: o.mean,
            var: o.var,
        });
    }
    if o.n == 0 {
        return Err(Error::TooFewSamples {
            corridor,
            quantity: name(),
            n: o.n,
        });
    }
    let f = match angle_range(q) {
        Some((min_rad, max_rad)) => {
            if !(min_rad..=max_rad).contains(&o.mean) {
                return Err(Error::AngleOutOfRange {
                    corridor,
                    cell,
                    quantity: q,
                    path: json_path(corridor, cell, q),
                    mean: o.mean,
                    min_rad,
                    max_rad,
                });
            }
            if o.var > ANGLE_SIGMA_MAX_RAD * ANGLE_SIGMA_MAX_RAD {
                return Err(Error::AngleVarianceTooLarge {
                    corridor,
                    cell,
                    quantity: q,
                    path: json_path(corridor, cell, q),
                    var: o.var,
                });
            }
            floor.angle_var
        }
        None => {
            if o.mean <= 0.0 {
                return Err(Error::NonPositiveLength {
                    corridor,
                    quantity: name(),
                    mean: o.mean,
                });
            }
            if o.mean > LENGTH_MAX_M {
                return Err(Error::LengthTooLarge {
                    corridor,
                    cell,
                    quantity: q,
                    path: json_path(corridor, cell, q),
                    mean: o.mean,
                });
            }
            if o.var > LENGTH_SIGMA_MAX_M * LENGTH_SIGMA_MAX_M {
                return Err(Error::LengthVarianceTooLarge {
                    corridor,
                    cell,
                    quantity: q,
                    path: json_path(corridor, cell, q),
                    var: o.var,
                });
            }
            floor.length_var
        }
    };
    report.single_sample += usize::from(o.n == 1);
    if o.var < f {
        if report.floored_variances.len() < FLOORED_LISTED {
            report.floored_variances.push(FlooredVariance {
                corridor,
                cell,
                quantity: q,
                given_var: o.var,
                floored_var: f,
            });
        }
        report.floored += 1;
        o.var = f;
    }
    Ok(())
}

/// The shape checks of [`validate`] alone (grove at least 2 x 2, R - 1 corridors of T - 1
/// cells), for builders that index by grid site.
pub fn check_shape(ms: &MeasurementSet) -> Result<(), Error> {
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
    check_correlations(ms)?;
    let mut report = ValidationReport::default();
    for (j, c) in ms.corridors.iter_mut().enumerate() {
        check_obs((j, 0, Quantity::Ell), &mut c.ell0, floor, &mut report)?;
        for (k, cell) in c.cells.iter_mut().enumerate() {
            for (q, o) in cell_quantities(cell) {
                check_obs((j, k + 1, q), o, floor, &mut report)?;
            }
        }
    }
    Ok(report)
}

/// Read JSON strictly (see [`crate::json`]): the error names where in the document it
/// happened (e.g. `corridors[2].cells[4].gamma.mean: invalid type: null, expected f64 at line 1
/// column 1655`: JSON has no NaN, so a NaN written as `null` or a string is reported by its
/// quantity), a repeated key, or an unknown one with the nearest valid name.
fn from_json_at_path<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    crate::json::from_str(text).map_err(|e| e.to_string())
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
    fn tiny_zero_and_negative_variances_are_floored_and_listed() {
        let f = VarianceFloor::default();
        let mut ms = set();
        ms.corridors[0].cells[0].alpha.var = 0.0;
        ms.corridors[0].cells[0].d1.var = -3.0;
        ms.corridors[1].cells[1].varsigma.var = 1e-20;
        ms.corridors[1].ell0.var = 1e-7;
        let rep = validate(&mut ms, &f).unwrap();
        assert_eq!(rep.floored, 4);
        assert_eq!(ms.corridors[0].cells[0].alpha.var, f.angle_var);
        assert_eq!(ms.corridors[0].cells[0].d1.var, f.length_var);
        assert_eq!(ms.corridors[1].cells[1].varsigma.var, f.angle_var);
        let listed: Vec<(usize, usize, Quantity, f64, f64)> = rep
            .floored_variances
            .iter()
            .map(|v| (v.corridor, v.cell, v.quantity, v.given_var, v.floored_var))
            .collect();
        assert_eq!(
            listed,
            [
                (0, 1, Quantity::Alpha, 0.0, f.angle_var),
                (0, 1, Quantity::D1, -3.0, f.length_var),
                (1, 0, Quantity::Ell, 1e-7, f.length_var),
                (1, 2, Quantity::Varsigma, 1e-20, f.angle_var),
            ]
        );
        // Already valid sets are untouched.
        let mut ok = set();
        let rep = validate(&mut ok, &f).unwrap();
        assert_eq!((rep.floored, rep.floored_variances.len()), (0, 0));
        assert_eq!(ok, set());
    }

    #[test]
    fn the_floored_list_is_bounded_and_the_count_is_not() {
        let f = VarianceFloor::default();
        // 3 x 40 grove: 2 corridors of 1 + 9 * 39 quantities, every variance zero.
        let mut ms = exact_measurements(&regular_grove(3, 40, 6.0, 4.0), 0.0, 0.0, 20).unwrap();
        let rep = validate(&mut ms, &f).unwrap();
        assert_eq!(rep.floored, 2 * (1 + 9 * 39));
        assert_eq!(rep.floored_variances.len(), FLOORED_LISTED);
        assert_eq!(
            (
                rep.floored_variances[0].cell,
                rep.floored_variances[0].quantity
            ),
            (0, Quantity::Ell)
        );
        assert!(rep.floored_variances.iter().all(|v| v.corridor == 0));
    }

    #[test]
    fn an_angle_in_degrees_is_rejected_naming_corridor_cell_and_quantity() {
        let f = VarianceFloor::default();
        let mut ms = set();
        ms.corridors[1].cells[2].gamma.mean = 90.0;
        let e = validate(&mut ms, &f).unwrap_err();
        match &e {
            Error::AngleOutOfRange {
                corridor,
                cell,
                quantity,
                path,
                ..
            } => assert_eq!(
                (*corridor, *cell, *quantity, path.as_str()),
                (1, 3, Quantity::Gamma, "corridors[1].cells[2].gamma")
            ),
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        for part in [
            "corridor 1, cell 3, gamma",
            "corridors[1].cells[2].gamma.mean",
            "radians",
            "1.570796 rad",
        ] {
            assert!(msg.contains(part), "{part:?} not in {msg}");
        }
        // A turn in degrees, even a small one.
        let mut ms = set();
        ms.corridors[0].cells[0].alpha.mean = 90.0;
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::AngleOutOfRange {
                quantity: Quantity::Alpha,
                cell: 1,
                ..
            })
        ));
        let mut ms = set();
        ms.corridors[0].cells[1].beta.mean = -4.0;
        assert!(matches!(
            validate(&mut ms, &f),
            Err(Error::AngleOutOfRange {
                quantity: Quantity::Beta,
                ..
            })
        ));
    }

    #[test]
    fn angle_ranges_accept_both_of_olivars_conventions_up_to_the_tolerance() {
        let f = VarianceFloor::default();
        let tol = ANGLE_TOLERANCE_RAD;
        let accepted = |q: Quantity, mean: f64| {
            let mut ms = set();
            for (k, o) in cell_quantities(&mut ms.corridors[0].cells[1]) {
                if k == q {
                    o.mean = mean;
                }
            }
            validate(&mut ms, &f).is_ok()
        };
        // Turns: (-pi, pi] and the tolerance, nothing beyond.
        for q in [Quantity::Alpha, Quantity::Beta] {
            assert!(accepted(q, PI + 0.9 * tol) && accepted(q, -PI - 0.9 * tol));
            assert!(!accepted(q, PI + 1.1 * tol) && !accepted(q, -PI - 1.1 * tol));
        }
        // Interior angles: [0, 2 pi) (synthetic sets) and (-pi, pi] (perception's means).
        for q in [Quantity::Gamma, Quantity::Vartheta, Quantity::Varsigma] {
            assert!(accepted(q, 2.0 * PI + 0.9 * tol) && accepted(q, -PI - 0.9 * tol));
            assert!(!accepted(q, 2.0 * PI + 1.1 * tol) && !accepted(q, -PI - 1.1 * tol));
        }
        // Lengths have no range beyond > 0.
        let mut ms = set();
        ms.corridors[0].cells[0].d1.mean = 90.0;
        assert!(validate(&mut ms, &f).is_ok());
    }

    #[test]
    fn an_angle_variance_above_pi_squared_is_rejected() {
        let f = VarianceFloor::default();
        let mut ms = set();
        ms.corridors[0].cells[1].vartheta.var = 0.99 * PI * PI;
        assert!(validate(&mut ms, &f).is_ok());
        // A standard deviation of 4 degrees written as a variance in deg^2.
        ms.corridors[0].cells[1].vartheta.var = 4.0 * 4.0;
        let e = validate(&mut ms, &f).unwrap_err();
        assert!(
            matches!(
                e,
                Error::AngleVarianceTooLarge {
                    corridor: 0,
                    cell: 2,
                    quantity: Quantity::Vartheta,
                    ..
                }
            ),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(msg.contains("corridors[0].cells[1].vartheta.var"), "{msg}");
        assert!(msg.contains("rad^2"), "{msg}");
        // A length's variance has no such bound.
        let mut ms = set();
        ms.corridors[0].cells[1].d2.var = 16.0;
        assert!(validate(&mut ms, &f).is_ok());
    }
}
