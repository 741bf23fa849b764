//! Extra data for a grove model (`olivar adjust --model M.lsq --extra E.json`): observations
//! the measurement set does not hold, such as trees surveyed by RTK GNSS or each row's known
//! azimuth, fed to the model families that read them.
//!
//! The file has an optional `gnss` list (surveyed trees, each a position with its 2 x 2
//! covariance) and the sections of a model data file (`params`, `measured`, `free`, `fixed`,
//! `data`; docs/formats.md) for any other family the model declares beyond the grove's. A
//! survey becomes the families `models/grove_gnss.lsq` declares: the parameter `G` (the
//! number of surveys), the data `gnss_row[g]`, `gnss_pos[g]` (the surveyed tree) and
//! `gnss_axis[g]` (the direction of the covariance's major axis), and the measured point
//! `gnss[g]`, the surveyed position in its error ellipse's axes (`rot(-axis, position)`), whose
//! two coordinates are uncorrelated with the ellipse's axis variances. So a correlated
//! covariance is represented exactly with the engine's diagonal weights.

use std::collections::HashMap;

use serde::Deserialize;
use serde_json::{Map, Value};

use super::Error;
use super::types::Point;
use crate::lang::{CheckedModel, FamilyValues, Inputs};

/// The families a `gnss` list fills, and the parameter that counts its entries.
pub const GNSS_FAMILIES: [&str; 4] = ["gnss", "gnss_row", "gnss_pos", "gnss_axis"];
/// The parameter giving the number of GNSS surveys.
pub const GNSS_COUNT_PARAM: &str = "G";
/// The largest standard deviation a GNSS survey may have along either axis, metres (a larger
/// one is a wrong unit or a corrupt value, and adds nothing to a grove map).
pub const GNSS_SIGMA_MAX_M: f64 = 100.0;
/// The largest coordinate of a surveyed position, metres (as for grove files).
pub const GNSS_COORDINATE_MAX_M: f64 = 1e6;

/// One tree surveyed by GNSS, in the grove's local metric frame.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GnssSurvey {
    /// Row of the surveyed tree, 0-based.
    pub row: usize,
    /// Position of the tree along its row, 0-based.
    pub pos: usize,
    /// Surveyed position `[x, y]`, metres.
    pub position: Point,
    /// Covariance of the position, `[[vxx, vxy], [vxy, vyy]]`, m^2: symmetric, positive
    /// definite.
    pub covariance: [[f64; 2]; 2],
}

impl GnssSurvey {
    /// The covariance's principal axes: the direction of the major axis (radians, counter-
    /// clockwise from x) and the variances along the major and minor axes (m^2).
    pub fn principal_axes(&self) -> (f64, [f64; 2]) {
        let [[a, b], [_, c]] = self.covariance;
        let axis = 0.5 * (2.0 * b).atan2(a - c);
        let mean = 0.5 * (a + c);
        let half = (0.25 * (a - c) * (a - c) + b * b).sqrt();
        // The minor variance from the determinant, accurate when the ellipse is thin.
        let major = mean + half;
        (axis, [major, (a * c - b * b) / major])
    }
}

/// The extra-data file's layout.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExtraFile {
    #[serde(default)]
    gnss: Vec<GnssSurvey>,
    #[serde(default)]
    params: Map<String, Value>,
    #[serde(default)]
    measured: Map<String, Value>,
    #[serde(default)]
    free: Map<String, Value>,
    #[serde(default)]
    fixed: Map<String, Value>,
    #[serde(default)]
    data: Map<String, Value>,
}

/// Extra data for a grove model, read from a JSON file and checked (covariances symmetric and
/// positive definite, finite positions); the trees are checked against the grid when the
/// problem is built.
#[derive(Debug, Clone, PartialEq)]
pub struct GroveExtra {
    file: String,
    gnss: Vec<GnssSurvey>,
    /// The data-file sections, as given.
    sections: Map<String, Value>,
}

fn extra_error(file: &str, path: impl Into<String>, message: impl Into<String>) -> Error {
    Error::Extra {
        file: file.into(),
        path: path.into(),
        message: message.into(),
    }
}

impl GroveExtra {
    /// Read and check an extra-data file; `file` names it in errors.
    pub fn from_json(file: &str, text: &str) -> Result<Self, Error> {
        let f: ExtraFile =
            crate::json::from_str(text).map_err(|e| extra_error(file, e.path, e.message))?;
        for (i, s) in f.gnss.iter().enumerate() {
            check_survey(file, i, s)?;
        }
        for key in f.params.keys() {
            if key == "R" || key == "T" || (key == GNSS_COUNT_PARAM && !f.gnss.is_empty()) {
                return Err(extra_error(
                    file,
                    format!("params.{key}"),
                    format!(
                        "`{key}` is set by the grove (R rows, T trees per row, G surveys in \"gnss\"), not by extra data"
                    ),
                ));
            }
        }
        let mut sections = Map::new();
        for (name, sec) in [
            ("params", f.params),
            ("measured", f.measured),
            ("free", f.free),
            ("fixed", f.fixed),
            ("data", f.data),
        ] {
            if !sec.is_empty() {
                sections.insert(name.into(), Value::Object(sec));
            }
        }
        Ok(Self {
            file: file.into(),
            gnss: f.gnss,
            sections,
        })
    }

    /// The file name given to [`GroveExtra::from_json`].
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The GNSS surveys, in file order.
    pub fn gnss(&self) -> &[GnssSurvey] {
        &self.gnss
    }

    /// The families this file provides (the GNSS families when it has surveys, and every
    /// family of its data-file sections), each with the JSON path that provides it.
    pub fn families(&self) -> Vec<(String, String)> {
        let mut out: Vec<(String, String)> = Vec::new();
        if !self.gnss.is_empty() {
            for f in GNSS_FAMILIES {
                out.push((f.into(), "gnss".into()));
            }
        }
        for (sec, v) in &self.sections {
            if sec == "params" {
                continue;
            }
            if let Value::Object(o) = v {
                for name in o.keys() {
                    out.push((name.clone(), format!("{sec}.{name}")));
                }
            }
        }
        out
    }

    /// The parameters this file sets (`G` when it has surveys, and its `params`).
    pub fn params(&self) -> Vec<(String, String)> {
        let mut out: Vec<(String, String)> = Vec::new();
        if !self.gnss.is_empty() {
            out.push((GNSS_COUNT_PARAM.into(), "gnss".into()));
        }
        if let Some(Value::Object(p)) = self.sections.get("params") {
            for k in p.keys() {
                out.push((k.clone(), format!("params.{k}")));
            }
        }
        out
    }

    /// Check that every surveyed tree is a site of a grove of `rows` rows of `trees_per_row`
    /// trees.
    pub fn check_grid(&self, rows: usize, trees_per_row: usize) -> Result<(), Error> {
        for (i, s) in self.gnss.iter().enumerate() {
            let (path, what, v, n) = if s.row >= rows {
                (format!("gnss[{i}].row"), "row", s.row, rows)
            } else if s.pos >= trees_per_row {
                (format!("gnss[{i}].pos"), "pos", s.pos, trees_per_row)
            } else {
                continue;
            };
            return Err(extra_error(
                &self.file,
                path,
                format!(
                    "tree (row {}, pos {}) is not in the grove: {what} {v} is outside 0..={} ({rows} rows of {trees_per_row} trees)",
                    s.row,
                    s.pos,
                    n.saturating_sub(1)
                ),
            ));
        }
        Ok(())
    }

    /// The model inputs this file provides for a grove of `rows` x `trees_per_row`, merged
    /// into `inputs` (which holds the grove's own).
    pub(crate) fn add_inputs(
        &self,
        model: &CheckedModel,
        rows: usize,
        trees_per_row: usize,
        inputs: &mut Inputs,
    ) -> Result<(), Error> {
        self.check_grid(rows, trees_per_row)?;
        let mut params: HashMap<String, i64> = HashMap::new();
        params.insert("R".into(), rows as i64);
        params.insert("T".into(), trees_per_row as i64);
        if !self.gnss.is_empty() {
            params.insert(GNSS_COUNT_PARAM.into(), self.gnss.len() as i64);
        }
        let text = Value::Object(self.sections.clone()).to_string();
        let parsed = crate::model::parse_data(model, &text, &params).map_err(|e| {
            let path = match &e {
                crate::model::Error::BadVariance { family, .. }
                | crate::model::Error::BadValue { family, .. }
                | crate::model::Error::WrongLength { family, .. } => self.family_path(family),
                _ => String::new(),
            };
            extra_error(
                &self.file,
                path,
                e.to_string().replacen("data file: ", "", 1),
            )
        })?;
        inputs.params.extend(parsed.params);
        inputs.held.extend(parsed.held);
        inputs.families.extend(parsed.families);
        if !self.gnss.is_empty() {
            self.add_gnss(inputs);
        }
        Ok(())
    }

    /// The JSON path of the section entry that gives `family` (`measured.azimuth`), or "".
    fn family_path(&self, family: &str) -> String {
        self.sections
            .iter()
            .find(|(_, v)| v.get(family).is_some())
            .map(|(sec, _)| format!("{sec}.{family}"))
            .unwrap_or_default()
    }

    fn add_gnss(&self, inputs: &mut Inputs) {
        let n = self.gnss.len();
        let mut gnss = FamilyValues {
            values: Vec::with_capacity(2 * n),
            variances: Vec::with_capacity(2 * n),
        };
        let (mut rows, mut pos, mut axes) = (Vec::new(), Vec::new(), Vec::new());
        for s in &self.gnss {
            let (axis, var) = s.principal_axes();
            let (sin, cos) = axis.sin_cos();
            let [x, y] = s.position;
            gnss.values.extend([cos * x + sin * y, -sin * x + cos * y]);
            gnss.variances.extend(var);
            rows.push(s.row as f64);
            pos.push(s.pos as f64);
            axes.push(axis);
        }
        let plain = |values| FamilyValues {
            values,
            variances: Vec::new(),
        };
        inputs.families.insert("gnss".into(), gnss);
        inputs.families.insert("gnss_row".into(), plain(rows));
        inputs.families.insert("gnss_pos".into(), plain(pos));
        inputs.families.insert("gnss_axis".into(), plain(axes));
    }
}

/// Check one survey: finite position within the coordinate bound, a symmetric positive
/// definite covariance with standard deviations within [`GNSS_SIGMA_MAX_M`].
fn check_survey(file: &str, i: usize, s: &GnssSurvey) -> Result<(), Error> {
    for (c, &v) in s.position.iter().enumerate() {
        if !(v.is_finite() && v.abs() <= GNSS_COORDINATE_MAX_M) {
            return Err(extra_error(
                file,
                format!("gnss[{i}].position[{c}]"),
                format!(
                    "{v} is not a coordinate of the grove's local frame (finite, at most {GNSS_COORDINATE_MAX_M} m from its origin)"
                ),
            ));
        }
    }
    let path = format!("gnss[{i}].covariance");
    let [[a, b], [b2, c]] = s.covariance;
    if ![a, b, b2, c].iter().all(|v| v.is_finite()) {
        return Err(extra_error(file, path, "the covariance must be finite"));
    }
    let scale = a.abs().max(c.abs()).max(f64::MIN_POSITIVE);
    if (b - b2).abs() > 1e-12 * scale {
        return Err(extra_error(
            file,
            path,
            format!(
                "the covariance is not symmetric: [0][1] = {b} but [1][0] = {b2} (a covariance has vxy = vyx)"
            ),
        ));
    }
    let (_, [major, minor]) = s.principal_axes();
    if !(a > 0.0 && c > 0.0 && minor > 0.0) {
        return Err(extra_error(
            file,
            path,
            format!(
                "the covariance [[{a}, {b}], [{b2}, {c}]] is not positive definite (its variances must be > 0 and vxy^2 < vxx vyy; its smallest eigenvalue is {minor})"
            ),
        ));
    }
    let max = GNSS_SIGMA_MAX_M * GNSS_SIGMA_MAX_M;
    if major > max {
        return Err(extra_error(
            file,
            path,
            format!(
                "a standard deviation of {:.3} m is above {GNSS_SIGMA_MAX_M} m: covariances are in m^2",
                major.sqrt()
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn survey(cov: &str) -> String {
        format!(
            r#"{{"gnss": [{{"row": 0, "pos": 1, "position": [1.0, 2.0], "covariance": {cov}}}]}}"#
        )
    }

    #[test]
    fn principal_axes_diagonalise_the_covariance() {
        let s = GnssSurvey {
            row: 0,
            pos: 0,
            position: [0.0, 0.0],
            covariance: [[4e-4, 1.5e-4], [1.5e-4, 1e-4]],
        };
        let (axis, [v1, v2]) = s.principal_axes();
        let (sn, cs) = axis.sin_cos();
        // R diag(v1, v2) R^T gives the covariance back.
        let a = cs * cs * v1 + sn * sn * v2;
        let b = sn * cs * (v1 - v2);
        let c = sn * sn * v1 + cs * cs * v2;
        for (got, want) in [(a, 4e-4), (b, 1.5e-4), (c, 1e-4)] {
            assert!((got - want).abs() < 1e-18, "{got} vs {want}");
        }
        assert!(v1 > v2 && v2 > 0.0);
    }

    #[test]
    fn a_bad_covariance_is_named_by_its_json_path() {
        for (cov, needle) in [
            ("[[1e-4, 2e-5], [3e-5, 1e-4]]", "not symmetric"),
            ("[[1e-4, 0.0], [0.0, -1e-4]]", "not positive definite"),
            ("[[1e-4, 2e-4], [2e-4, 1e-4]]", "not positive definite"),
            ("[[0.0, 0.0], [0.0, 0.0]]", "not positive definite"),
            ("[[2e4, 0.0], [0.0, 1.0]]", "above 100 m"),
        ] {
            let e = GroveExtra::from_json("e.json", &survey(cov))
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(
                e.contains("e.json") && e.contains("gnss[0].covariance") && e.contains(needle),
                "{cov}: {e}"
            );
        }
    }

    #[test]
    fn a_tree_outside_the_grid_is_named_by_its_json_path() {
        let x = GroveExtra::from_json("e.json", &survey("[[1e-4, 0.0], [0.0, 1e-4]]")).unwrap();
        assert!(x.check_grid(2, 2).is_ok());
        let e = x.check_grid(2, 1).err().unwrap().to_string();
        assert!(e.contains("e.json") && e.contains("gnss[0].pos"), "{e}");
        assert!(e.contains("outside 0..=0"), "{e}");
        let e = x.check_grid(0, 2).err().unwrap().to_string();
        assert!(e.contains("gnss[0].row"), "{e}");
    }

    #[test]
    fn unknown_keys_and_grove_params_are_refused() {
        let e = GroveExtra::from_json("e.json", r#"{"gnsss": []}"#)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("e.json") && e.contains("gnss"), "{e}");
        let e = GroveExtra::from_json("e.json", r#"{"params": {"R": 3}}"#)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("params.R"), "{e}");
    }
}
