//! The Appendix A.2 filter: from one scan's trunk candidates to the current corridor's trees.
//!
//! 1. Trunk candidates (clusters with a circle fit, [`super::detect_trunks`]).
//! 2. Split into the corridor's left and right rows by distance to the row lines predicted by
//!    the previous scan (or, at a corridor's start, lines at +-row_spacing/2 at the heading
//!    within +-0.45 rad that explains most near candidates); adjacent corridors fall outside.
//!    Fit two parallel least-squares lines, one per row (one outlier-rejection pass).
//! 3. Row heading: the lines' common direction, averaged over a window of scans.
//! 4. Project the candidates on that heading; fit eq. (33) for the phase `mu` and spacing
//!    `sigma` ([`super::fit_cosine_density`]).
//! 5. Per row and site `mu + k sigma` (between the row's first and last seen sites): the
//!    candidates within `site_tolerance * sigma`; the representative is the one nearest the
//!    site (along the row and across it). No candidate: a virtual tree on the row
//!    line at the site. Candidates away from every site (clutter) are dropped.

use super::cosine::fit_cosine_density;
use super::settings::PerceptionSettings;
use super::trunks::{Trunk, detect_trunks};
use super::{CorridorView, DetectedTree, Error, LaserScan, LogRecord, NavPhase, Side};
use crate::geometry::dot;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The current corridor's two row lines in the robot frame (x forward, y left).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RowLines {
    /// Filtered row heading (direction of travel along the rows) in the robot frame, radians.
    pub heading_rad: f64,
    /// Signed distance of the left row line from the robot along the left normal
    /// `(-sin h, cos h)`, metres (positive).
    pub left_offset_m: f64,
    /// Signed distance of the right row line along the same normal, metres (negative).
    pub right_offset_m: f64,
}

impl RowLines {
    /// Distance to the left row, D_left.
    pub fn d_left_m(&self) -> f64 {
        self.left_offset_m
    }

    /// Distance to the right row, D_right.
    pub fn d_right_m(&self) -> f64 {
        -self.right_offset_m
    }

    /// Lateral error of the Section 3.2 controller, `(D_right - D_left) / 2`: positive when the
    /// robot is left of the corridor's centre line.
    pub fn lateral_error_m(&self) -> f64 {
        (self.d_right_m() - self.d_left_m()) / 2.0
    }

    /// Heading error: the robot's heading relative to the rows (counter-clockwise positive).
    pub fn heading_error_rad(&self) -> f64 {
        -self.heading_rad
    }

    /// Corridor width D_left + D_right.
    pub fn width_m(&self) -> f64 {
        self.d_left_m() + self.d_right_m()
    }
}

/// The perception filter. Feed it every scan in order with [`Perception::process_record`]
/// (or [`Perception::process`] within one corridor).
#[derive(Debug, Clone)]
pub struct Perception {
    settings: PerceptionSettings,
    headings: VecDeque<f64>,
    lines: Option<RowLines>,
    last_stamp_s: Option<f64>,
    spacing_m: Option<f64>,
    trunks: Vec<Trunk>,
    phase: Option<NavPhase>,
}

struct Assigned {
    trunk: Trunk,
    side: Side,
    along: f64,
}

impl Perception {
    /// A filter with validated settings.
    pub fn new(settings: PerceptionSettings) -> Result<Perception, Error> {
        settings.validate()?;
        Ok(Perception {
            settings,
            headings: VecDeque::new(),
            lines: None,
            last_stamp_s: None,
            spacing_m: None,
            trunks: Vec::new(),
            phase: None,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &PerceptionSettings {
        &self.settings
    }

    /// Forget the corridor (call when entering a new one).
    pub fn reset(&mut self) {
        self.headings.clear();
        self.lines = None;
        self.last_stamp_s = None;
        self.spacing_m = None;
    }

    /// The row lines of the last successful [`Perception::process`].
    pub fn rows(&self) -> Option<RowLines> {
        self.lines
    }

    /// The trunk candidates of the last processed scan (robot frame).
    pub fn trunks(&self) -> &[Trunk] {
        &self.trunks
    }

    /// Process one log record as the robot does: the filter resets whenever the logged
    /// navigation phase changes, and turns give no corridor view (their trunk candidates are
    /// still available from [`Perception::trunks`]).
    pub fn process_record(&mut self, record: &LogRecord) -> Result<Option<CorridorView>, Error> {
        if self.phase != Some(record.phase) {
            self.reset();
            self.phase = Some(record.phase);
        }
        match record.phase {
            NavPhase::Corridor { .. } => self.process(&record.scan),
            NavPhase::Turn { .. } => {
                self.trunks = detect_trunks(&record.scan, &self.settings)?;
                Ok(None)
            }
        }
    }

    /// Process one scan taken in a corridor: the corridor's trees in the robot frame, or
    /// `None` when the rows cannot be made out.
    pub fn process(&mut self, scan: &LaserScan) -> Result<Option<CorridorView>, Error> {
        self.trunks = detect_trunks(scan, &self.settings)?;
        // A stale prior (no view for a second) is dropped.
        if self
            .last_stamp_s
            .is_some_and(|t| !(scan.stamp_s - t).is_finite() || (scan.stamp_s - t).abs() > 1.0)
        {
            self.reset();
        }
        let tol = self.settings.row_tolerance * self.settings.row_spacing_m;
        let Some(raw) = self.fit_rows(tol) else {
            self.lines = None;
            self.headings.clear();
            return Ok(None);
        };
        let heading = self.filter_heading(raw.heading_rad);
        let lines = RowLines {
            heading_rad: heading,
            ..raw
        };
        let assigned = self.split(lines, self.settings.view_range_m, tol);
        let (mu, sigma) = self.fit_spacing(&assigned);
        let mut trees = Vec::new();
        for side in [Side::Left, Side::Right] {
            trees.extend(self.trees_at_sites(&assigned, lines, side, mu, sigma));
        }
        trees.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        self.lines = Some(lines);
        self.last_stamp_s = Some(scan.stamp_s);
        Ok(Some(CorridorView {
            stamp_s: scan.stamp_s,
            trees,
            row_heading_rad: heading,
            spacing_m: sigma,
        }))
    }

    /// Step 2: the unfiltered row lines of this scan's trunks, assigned against the
    /// previous scan's lines or `entry_lines`, refitted and assigned again
    /// within `tol` of the fit; `None` when the rows cannot be fitted.
    fn fit_rows(&self, tol: f64) -> Option<RowLines> {
        let s = &self.settings;
        let near_entry = 2.5 * s.tree_spacing_m + 0.5 * s.row_spacing_m;
        // Pass 1: assign against the prior (near trunks only when starting afresh).
        let (prior, near) = match self.lines {
            Some(lines) => (lines, s.view_range_m),
            None => (self.entry_lines(near_entry, tol), near_entry),
        };
        let first = self.split(prior, near, 1.2 * tol);
        let lines1 = self.fit_lines(&first, prior)?;
        // Pass 2: reassign everything in view against the fitted lines.
        let second = self.split(lines1, s.view_range_m, tol);
        self.fit_lines(&second, lines1)
    }

    /// Entering a corridor: rows at +-row_spacing/2; a few headings are tried (the robot may
    /// enter at an angle) and the one that explains most trunks within `near` on both sides
    /// is kept.
    fn entry_lines(&self, near: f64, tol: f64) -> RowLines {
        let half = self.settings.row_spacing_m / 2.0;
        let at = |h: f64| RowLines {
            heading_rad: h,
            left_offset_m: half,
            right_offset_m: -half,
        };
        let mut best: Option<(usize, RowLines)> = None;
        for h in [0.0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45] {
            let cand = at(h);
            let a = self.split(cand, near, 1.2 * tol);
            let l = a.iter().filter(|x| x.side == Side::Left).count();
            let r = a.len() - l;
            let score = l.min(r) * 1000 + a.len();
            if best.is_none_or(|b| score > b.0) {
                best = Some((score, cand));
            }
        }
        best.map_or(at(0.0), |b| b.1)
    }

    /// Step 3: the row heading `raw_rad` averaged over the last `heading_window` scans (a
    /// jump of more than 0.2 rad from the mean restarts the window).
    fn filter_heading(&mut self, raw_rad: f64) -> f64 {
        let mean = |h: &VecDeque<f64>| h.iter().sum::<f64>() / h.len().max(1) as f64;
        if !self.headings.is_empty() && (raw_rad - mean(&self.headings)).abs() > 0.2 {
            self.headings.clear();
        }
        self.headings.push_back(raw_rad);
        while self.headings.len() > self.settings.heading_window {
            self.headings.pop_front();
        }
        mean(&self.headings)
    }

    /// Step 4: phase `mu` and spacing `sigma` of eq. (33) on the candidates' projections,
    /// the spacing bracketed around `tree_spacing_m` and kept for the next scan's start.
    fn fit_spacing(&mut self, assigned: &[Assigned]) -> (f64, f64) {
        let s = &self.settings;
        let xs: Vec<f64> = assigned.iter().map(|a| a.along).collect();
        let sigma0 = self.spacing_m.unwrap_or(s.tree_spacing_m);
        let (mu, sigma) = match fit_cosine_density(&xs, sigma0, 1.05) {
            Ok(fit) => {
                let sigma = fit.sigma.clamp(
                    s.tree_spacing_m / s.spacing_bracket,
                    s.tree_spacing_m * s.spacing_bracket,
                );
                (fit.mu, sigma)
            }
            Err(_) => (xs.first().copied().unwrap_or(0.0), sigma0),
        };
        self.spacing_m = Some(sigma);
        (mu, sigma)
    }

    /// Step 5 on one row: a tree per site `mu + k sigma` in view between the row's first
    /// and last seen sites, the plausible candidate nearest the site or a virtual tree on
    /// the row line.
    fn trees_at_sites(
        &self,
        assigned: &[Assigned],
        lines: RowLines,
        side: Side,
        mu: f64,
        sigma: f64,
    ) -> Vec<DetectedTree> {
        let s = &self.settings;
        let u = [lines.heading_rad.cos(), lines.heading_rad.sin()];
        let nrm = [-u[1], u[0]];
        let offset = match side {
            Side::Left => lines.left_offset_m,
            Side::Right => lines.right_offset_m,
        };
        let mine: Vec<&Assigned> = assigned.iter().filter(|a| a.side == side).collect();
        let site_of = |x: f64| ((x - mu) / sigma).round() as i64;
        let (Some(kmin), Some(kmax)) = (
            mine.iter().map(|a| site_of(a.along)).min(),
            mine.iter().map(|a| site_of(a.along)).max(),
        ) else {
            return Vec::new();
        };
        let mut trees = Vec::new();
        for k in kmin..=kmax {
            let site = mu + k as f64 * sigma;
            // Only sites in view: beyond it a candidate near the site is more likely
            // clutter next to an unseen tree.
            if !(-0.25 * sigma..=s.view_range_m).contains(&site) {
                continue;
            }
            let best = mine
                .iter()
                .filter(|a| (a.along - site).abs() <= s.site_tolerance * sigma)
                .filter(|a| plausible(&a.trunk, s))
                .min_by(|a, b| {
                    let off = |x: &&&Assigned| {
                        let lat = dot(x.trunk.centre, nrm) - offset;
                        (x.along - site).hypot(lat)
                    };
                    off(a).total_cmp(&off(b))
                });
            trees.push(match best {
                Some(a) => DetectedTree {
                    pos: a.trunk.centre,
                    side,
                    virtual_tree: false,
                    trunk: Some(a.trunk),
                },
                None => DetectedTree {
                    pos: [site * u[0] + offset * nrm[0], site * u[1] + offset * nrm[1]],
                    side,
                    virtual_tree: true,
                    trunk: None,
                },
            });
        }
        trees
    }

    /// Candidates within `range` ahead assigned to the left or right row of `lines`.
    fn split(&self, lines: RowLines, range: f64, tol: f64) -> Vec<Assigned> {
        let u = [lines.heading_rad.cos(), lines.heading_rad.sin()];
        let nrm = [-u[1], u[0]];
        self.trunks
            .iter()
            .filter_map(|t| {
                let along = dot(t.centre, u);
                if !(-0.5..=range).contains(&along) {
                    return None;
                }
                let lat = dot(t.centre, nrm);
                let side = if (lat - lines.left_offset_m).abs() <= tol {
                    Side::Left
                } else if (lat - lines.right_offset_m).abs() <= tol {
                    Side::Right
                } else {
                    return None;
                };
                Some(Assigned {
                    trunk: *t,
                    side,
                    along,
                })
            })
            .collect()
    }

    /// Two parallel row lines `l = a_side + b s` fitted jointly to the assigned candidates
    /// (one slope, two offsets; one pass drops residuals above 3 rms), in the robot frame. With
    /// a single candidate per row the slope is the prior's; a missing row is put at the prior's
    /// width from the other.
    fn fit_lines(&self, assigned: &[Assigned], prior: RowLines) -> Option<RowLines> {
        let u = [prior.heading_rad.cos(), prior.heading_rad.sin()];
        let nrm = [-u[1], u[0]];
        let floor = 0.05 * self.settings.row_spacing_m;
        let pts: Vec<(f64, f64, bool)> = assigned
            .iter()
            .map(|a| {
                (
                    dot(a.trunk.centre, u),
                    dot(a.trunk.centre, nrm),
                    a.side == Side::Left,
                )
            })
            .collect();
        let solve =
            |keep: &dyn Fn(&(f64, f64, bool)) -> bool| -> Option<(f64, Option<f64>, Option<f64>)> {
                // Centre s per side, then b = sum (s - s_side)(l - l_side) / sum (s - s_side)^2.
                let mut side_stats = [(0usize, 0.0, 0.0); 2];
                for p in pts.iter().filter(|p| keep(p)) {
                    let k = usize::from(!p.2);
                    side_stats[k].0 += 1;
                    side_stats[k].1 += p.0;
                    side_stats[k].2 += p.1;
                }
                let means: Vec<Option<(f64, f64)>> = side_stats
                    .iter()
                    .map(|&(n, ss, sl)| (n > 0).then(|| (ss / n as f64, sl / n as f64)))
                    .collect();
                let (mut sxy, mut sxx) = (0.0, 0.0);
                for p in pts.iter().filter(|p| keep(p)) {
                    if let Some((ms, ml)) = means[usize::from(!p.2)] {
                        sxy += (p.0 - ms) * (p.1 - ml);
                        sxx += (p.0 - ms) * (p.0 - ms);
                    }
                }
                if means.iter().all(|m| m.is_none()) {
                    return None;
                }
                let b = if sxx > 1.0 { sxy / sxx } else { 0.0 };
                let offset = |m: Option<(f64, f64)>| m.map(|(ms, ml)| ml - b * ms);
                Some((b, offset(means[0]), offset(means[1])))
            };
        let (b, al, ar) = solve(&|_| true)?;
        let resid = |p: &(f64, f64, bool)| {
            let a = if p.2 { al } else { ar };
            a.map_or(0.0, |a| p.1 - a - b * p.0)
        };
        let rms = (pts.iter().map(|p| resid(p).powi(2)).sum::<f64>() / pts.len() as f64).sqrt();
        let cut = 3.0 * rms.max(floor);
        let (b, al, ar) = solve(&|p| resid(p).abs() <= cut).unwrap_or((b, al, ar));
        let slope = b.atan();
        let c = slope.cos();
        let width = prior.left_offset_m - prior.right_offset_m;
        let (left, right) = match (al.map(|a| a * c), ar.map(|a| a * c)) {
            (Some(l), Some(r)) => (l, r),
            (Some(l), None) => (l, l - width),
            (None, Some(r)) => (r + width, r),
            (None, None) => return None,
        };
        (left > right).then_some(RowLines {
            heading_rad: prior.heading_rad + slope,
            left_offset_m: left,
            right_offset_m: right,
        })
    }
}

/// A candidate is a plausible trunk unless its arc is well covered (>= 4 echoes, so the
/// fitted radius is trustworthy) and it is much thinner than the prior (a post, a stem).
fn plausible(t: &Trunk, s: &PerceptionSettings) -> bool {
    !(t.beams >= 4 && t.radius_m < 0.4 * s.trunk_radius_m)
}
