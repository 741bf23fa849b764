//! Perception settings: what the robot knows beforehand (nominal spacings, trunk size, sensor
//! noise) and the filter's tolerances.

use super::Error;
use super::mount::Mount;
use serde::{Deserialize, Serialize};

/// Settings of [`super::Perception`]; build them with [`PerceptionSettings::for_layout`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PerceptionSettings {
    /// Nominal distance between rows (the robot's prior), metres. Default 6.
    pub row_spacing_m: f64,
    /// Nominal distance between trees along a row (prior of the eq. 33 spacing), metres.
    /// Default 4.
    pub tree_spacing_m: f64,
    /// Prior trunk radius, metres. Default 0.15.
    pub trunk_radius_m: f64,
    /// Spread of the prior trunk radius, metres. Default 0.03.
    pub trunk_radius_sigma_m: f64,
    /// Largest plausible trunk radius (wider clusters are not trunks), metres. Default 0.5.
    pub max_trunk_radius_m: f64,
    /// Range error of one echo (standard deviation), metres. Default 0.003.
    pub range_sigma_m: f64,
    /// Largest gap between consecutive echoes of one trunk, metres. Default 0.15.
    pub segment_gap_m: f64,
    /// Trees are reported up to this distance ahead along the rows, metres. Default 20.
    pub view_range_m: f64,
    /// A trunk belongs to a row when within this fraction of the row spacing of the row's
    /// line. Default 0.25.
    pub row_tolerance: f64,
    /// A trunk belongs to a site when within this fraction of the spacing of it. Default 0.3.
    pub site_tolerance: f64,
    /// Scans averaged by the row-heading filter (1 = no filtering). Default 3.
    pub heading_window: usize,
    /// The eq. 33 spacing is kept within [prior / bracket, prior * bracket]. Default 1.3.
    pub spacing_bracket: f64,
    /// Where the LiDAR sits on the robot (trunks are moved into the body frame). Default:
    /// at the body frame's origin, level, looking forward.
    #[serde(default)]
    pub mount: Mount,
}

impl Default for PerceptionSettings {
    fn default() -> Self {
        PerceptionSettings {
            row_spacing_m: 6.0,
            tree_spacing_m: 4.0,
            trunk_radius_m: 0.15,
            trunk_radius_sigma_m: 0.03,
            max_trunk_radius_m: 0.5,
            range_sigma_m: 0.003,
            segment_gap_m: 0.15,
            view_range_m: 20.0,
            row_tolerance: 0.25,
            site_tolerance: 0.3,
            heading_window: 3,
            spacing_bracket: 1.3,
            mount: Mount::default(),
        }
    }
}

impl PerceptionSettings {
    /// Settings for a layout of the given nominal row and tree spacing and trunk radius; the
    /// view range is three tree spacings, at least 8 m, at most 10 m (farther trunks get one
    /// or two beams of a 1 deg scanner and their centres are poor) unless 2.2 spacings need
    /// more.
    pub fn for_layout(row_spacing_m: f64, tree_spacing_m: f64, trunk_radius_m: f64) -> Self {
        PerceptionSettings {
            row_spacing_m,
            tree_spacing_m,
            trunk_radius_m,
            trunk_radius_sigma_m: 0.2 * trunk_radius_m,
            max_trunk_radius_m: (3.0 * trunk_radius_m).max(0.1),
            segment_gap_m: (trunk_radius_m).clamp(0.05, 0.15),
            view_range_m: (3.0 * tree_spacing_m)
                .clamp(8.0, 10.0)
                .max(2.2 * tree_spacing_m),
            ..PerceptionSettings::default()
        }
    }

    /// Check every field's range.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |what: &'static str, v: f64, why: &str| {
            Err(Error::InvalidSettings {
                what,
                why: format!("{v}: {why}"),
            })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        for (what, v) in [
            ("row_spacing_m", self.row_spacing_m),
            ("tree_spacing_m", self.tree_spacing_m),
            ("trunk_radius_m", self.trunk_radius_m),
            ("trunk_radius_sigma_m", self.trunk_radius_sigma_m),
            ("range_sigma_m", self.range_sigma_m),
            ("segment_gap_m", self.segment_gap_m),
            ("view_range_m", self.view_range_m),
        ] {
            if !pos(v) {
                return bad(what, v, "must be positive and finite");
            }
        }
        if !(self.max_trunk_radius_m.is_finite() && self.max_trunk_radius_m > self.trunk_radius_m) {
            return bad(
                "max_trunk_radius_m",
                self.max_trunk_radius_m,
                "must exceed trunk_radius_m",
            );
        }
        if !(self.row_tolerance > 0.0 && self.row_tolerance < 0.5) {
            return bad("row_tolerance", self.row_tolerance, "must be in (0, 0.5)");
        }
        if !(self.site_tolerance > 0.0 && self.site_tolerance < 0.5) {
            return bad("site_tolerance", self.site_tolerance, "must be in (0, 0.5)");
        }
        if !(1..=100).contains(&self.heading_window) {
            return bad(
                "heading_window",
                self.heading_window as f64,
                "must be in 1..=100",
            );
        }
        if !(self.spacing_bracket.is_finite()
            && self.spacing_bracket > 1.0
            && self.spacing_bracket < 2.0)
        {
            return bad("spacing_bracket", self.spacing_bracket, "must be in (1, 2)");
        }
        self.mount
            .validate()
            .map_err(|why| Error::InvalidSettings { what: "mount", why })?;
        Ok(())
    }
}
