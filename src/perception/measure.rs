//! Measurement (the paper's Section 4): per-scan corridor views to every cell's Fig. 3
//! quantities, accumulated over the whole serpentine run into a [`MeasurementSet`].
//!
//! # Algorithm
//!
//! 1. **Passes.** Consecutive log records with the same `NavPhase::Corridor { index, reversed }`
//!    form one pass through corridor `index`; `Turn` records and scans without a view are
//!    skipped. A corridor may be traversed any number of times; samples of every pass are pooled.
//! 2. **Tracking (tree identity).** Within a pass the robot's pose is estimated from the trees
//!    themselves: each scan's detections are matched (same side, nearest neighbour within a gate
//!    of 35 % of the fitted spacing) to the tracks of earlier scans, and the rigid motion is the
//!    2-D Procrustes fit of the matches. This gives every detection a track, i.e. a physical
//!    tree. No odometry or ground truth is used.
//! 3. **Grid indices.** The tracks of *both* rows are ordered along the row direction (the
//!    right row's shifted by the grid's rung skew, [`Measurer::with_rung_offset`], so tree `n`
//!    of both rows falls on one rung) and grouped into rungs: tracks within half a spacing of a
//!    rung's mean are on it. The robot drives past the last rung of the corridor before it
//!    turns, so the *exit* end is always seen: the farthest rung holding a real (non-virtual)
//!    track on *either* row is rung `T - 1` (forward pass) or rung `0` (reversed pass), and
//!    every other rung is placed by counting spacings back from it (`round(gap / spacing)`, at
//!    least one), so a missing tree anywhere in a row, at its ends or in a run, leaves its site
//!    empty instead of shifting the rest. Virtual-only rungs beyond the exit rung are past the
//!    row's end and are discarded. Only a rung missing from *both* rows at a corridor's exit end
//!    cannot be told from the row's end (never in a grove whose corner trees exist and whose
//!    interior rows keep one tree of each end rung). The robot's left row is row `index` when
//!    driving forward and row `index + 1` when reversed (left and right swap, and so do the
//!    cell indices). Two pieces of one track broken when the pass frame jumped fall on the same
//!    rung and side: both are that tree.
//!
//!    **Missing trees** become virtual trees: a site of the grid that no real track of a pass
//!    stands on (none, or only perception's virtual trees), while its rung partner on the other
//!    row is known, gets a pass-frame position: perception's virtual tree if it made one, else
//!    the parallelogram completion from a neighbouring rung's mean positions
//!    (`p_n = p_m + q_n - q_m`, `m = n -+ 1`; repeated outwards through a run of missing
//!    trees). It joins, in the robot frame of each scan, every scan that sees a tree of its own
//!    or a neighbouring rung. Such a site counts as virtual (a site seen more often virtual
//!    than real is reported fictitious and removed from the map, the paper's A.2) and its
//!    samples carry the partly-hidden floor, so they only close the cells' geometry. A missing **corner** tree: the corners are surveyed grid
//!    sites, fixed in the adjustment whatever perception sees there; the site is measured like
//!    any other (a virtual tree) but is never reported fictitious: the map keeps the surveyed
//!    position.
//! 4. **Entry trees.** After a turn the robot enters the next corridor beside its first rung,
//!    which it then sees only at the edge of its field of view. The trunk candidates of the
//!    turn's scans ([`Measurer::push_turn`]) are therefore tracked *backwards* in time from the
//!    pass's first scan; candidates that continue no track but lie on one of the corridor's two
//!    rows, one or two spacings before its first tracked tree, become the entry trees.
//!    The turn's poses are rough (0.2-0.7 m along the row), so numbering (step 3) places a
//!    track by its positions in the pass's own scans, and an entry tree seen only while
//!    turning by its in-scan distance to its own row's trees seen with it (`Pass::along_row`).
//! 5. **Samples.** In every scan, each quantity whose trees are all visible is computed from the
//!    robot-frame positions (every quantity is invariant under rigid motions) and pushed into a
//!    running accumulator: Welford's mean and unbiased S^2, the sample count, and the lag-1
//!    autocovariance of consecutive samples. Angles are unwrapped against the running mean.
//!
//! # The turn angles alpha_n, beta_n (n >= 2)
//!
//! `alpha_n = hp_n - hp_{n-1}` is a turn between two consecutive segments of the left row and
//! needs the three trees `p_{n-2}, p_{n-1}, p_n`, which a cell's four corners do not contain.
//! Perception reports every tree of the corridor it sees, so the turn is measured **directly**,
//! in each scan where the three trees are visible together. Where that happens in fewer than
//! two scans (a perception that reports just the nearest cell; a single sample has no sample
//! variance) it is **derived** from the cells' interior angles, when they were observed (else
//! the single direct sample stands, with the floor as its variance): with `a_n` the interior angle of cell `n` at `p_{n-1}` (measured in-cell),
//! `alpha_n = a_n - pi + gamma_{n-1}`; likewise `beta_n = pi - b_n - vartheta_{n-1}` with `b_n`
//! the interior angle at `q_{n-1}`. The derived variance is the sum of the two variances (their
//! correlation with `gamma_{n-1}` is ignored, as the paper's independent-observation model must).
//! `alpha_1`, `beta_1` are always in-cell (`hp_0 = hq_0 = ang(q_0 - p_0)`).
//!
//! # Variances
//!
//! Consecutive scans see the same trees from nearly the same place, so their errors are strongly
//! correlated and S^2 / n would be far too optimistic. The variance of a mean is taken as
//! `S^2 / n_eff` with the AR(1) effective sample size `n_eff = n (1 - rho) / (1 + rho)`, `rho`
//! the lag-1 autocorrelation of the samples (clamped to `[0, 0.99]`). It is then floored by the
//! sensor model: a tree centre is never trusted below [`MeasureSettings::position_sigma_floor_m`]
//! per coordinate, propagated to each quantity (lengths `2 s^2`, angles
//! `s^2 (2 / L1^2 + 2 / L2^2)` for arms `L1`, `L2`). A quantity seen in a single scan gets the
//! floor. The adjustment's a-posteriori variance factor tells how good this a-priori scale is.

use super::trunks::Trunk;
use super::types::{CorridorView, DetectedTree, NavPhase, Side};
use crate::grove::{CellObs, CorridorObs, MeasurementSet, Obs, Point, TreeId, wrap_angle};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Why measurements could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// The grove shape cannot hold a corridor.
    #[error("a grove needs at least 2 rows and 2 trees per row (got {rows} x {trees_per_row})")]
    GroveShape {
        /// Rows R.
        rows: usize,
        /// Trees per row T.
        trees_per_row: usize,
    },
    /// The grove has more sites than olivar maps.
    #[error(
        "a grove of {rows} rows x {trees_per_row} trees per row exceeds the maximum of {max} trees"
    )]
    GroveTooLarge {
        /// Rows R.
        rows: usize,
        /// Trees per row T.
        trees_per_row: usize,
        /// [`crate::grove::MAX_TREES`].
        max: usize,
    },
    /// A setting is out of range.
    #[error("measurement setting `{name}` must be {expected} (got {value})")]
    Setting {
        /// Field name.
        name: &'static str,
        /// What is allowed.
        expected: &'static str,
        /// The value given.
        value: f64,
    },
    /// A log record names a corridor the grove does not have.
    #[error(
        "log record {record}: corridor {corridor} does not exist (the grove has {corridors} corridors)"
    )]
    CorridorOutOfRange {
        /// 0-based record index.
        record: usize,
        /// Corridor named by the record.
        corridor: usize,
        /// Corridors in the grove (R - 1).
        corridors: usize,
    },
    /// A detection with a non-finite coordinate.
    #[error("log record {record}: a detected tree has a non-finite position")]
    NonFinite {
        /// 0-based record index.
        record: usize,
    },
    /// The log held no corridor scans at all.
    #[error("the log holds no scans taken inside a corridor (empty or truncated log?)")]
    NoCorridorScans,
    /// The log has corridor scans, but in none of them could perception make out the two
    /// rows of trees (no trunk detected, or none where the rows should be).
    #[error(
        "none of the log's {scans} scans taken inside a corridor shows the rows of trees (no trunk detected where the rows should be): check that the LiDAR sees the trunks, and the grove's row and tree spacing (for a recorded log, from its corners file) and trunk radius"
    )]
    NoTreesDetected {
        /// Scans taken inside a corridor.
        scans: usize,
    },
    /// A corridor was never traversed.
    #[error("corridor {corridor} (between rows {corridor} and {next}) was never traversed", next = corridor + 1)]
    CorridorNotTraversed {
        /// Corridor index.
        corridor: usize,
    },
    /// Several corridors were never traversed (all of them named at once).
    #[error("{} never traversed{}", which(corridors), tail_hint(corridors, *corridors_total))]
    CorridorsNotTraversed {
        /// Corridor indices, ascending.
        corridors: Vec<usize>,
        /// Corridors in the grove (R - 1).
        corridors_total: usize,
    },
    /// A corridor was traversed but one of its quantities was never seen.
    #[error(
        "corridor {corridor}, cell {cell}: `{quantity}` was never observed (its trees were never seen together)"
    )]
    NotObserved {
        /// Corridor index.
        corridor: usize,
        /// Cell index 1..=N (0 for the base rung ell_0).
        cell: usize,
        /// Quantity name.
        quantity: &'static str,
    },
}

/// `0, 2-5, 7` for ascending indices.
fn ranges(v: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if j > i {
            format!("{}-{}", v[i], v[j])
        } else {
            v[i].to_string()
        });
        i = j + 1;
    }
    out.join(", ")
}

/// `corridor 5 was` or `corridors 1, 3-5 were`.
fn which(v: &[usize]) -> String {
    match v {
        [j] => format!("corridor {j} was"),
        _ => format!("corridors {} were", ranges(v)),
    }
}

/// When the corridors never traversed are exactly the grove's last ones, the grove's shape
/// (rows of the corners file) may be wrong rather than the log.
fn tail_hint(v: &[usize], total: usize) -> String {
    let tail = v
        .first()
        .is_some_and(|&f| f > 0 && v.iter().copied().eq(f..total));
    if tail {
        format!(
            " (the log ends after corridor {}: if the grove has {} rows, not {}, fix `rows` in the corners file)",
            v[0] - 1,
            v[0] + 1,
            total + 1
        )
    } else {
        String::new()
    }
}

/// Settings of the measurement step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasureSettings {
    /// Floor on a tree centre's standard deviation per coordinate, metres (default 0.001: a
    /// mean over tens of scans of a centre fitted to several echoes of +-5 mm range noise is
    /// better than the 2.9 mm of one echo, but the pooled radius leaves about 1 mm; with this
    /// floor the global adjustment's variance factor on the paper's groves is 0.6-0.9).
    pub position_sigma_floor_m: f64,
    /// Matching gate as a fraction of the fitted tree spacing (default 0.35).
    pub gate_fraction: f64,
    /// Tree spacing used when a view carries none, metres (default 4.0).
    pub fallback_spacing_m: f64,
    /// Tracks seen in fewer scans than this are discarded as spurious (default 2).
    pub min_track_hits: usize,
    /// A tree's trunk radius, pooled over a pass's detections, re-estimates the centres of
    /// all its detections (the far ones are fitted with the prior radius) when the pooled
    /// radius is known to this standard deviation or better, metres (default 0.005).
    #[serde(default = "default_radius_sigma_max")]
    pub radius_sigma_max_m: f64,
    /// Floor on the centre's standard deviation per coordinate for a partly hidden trunk (cut
    /// by the edge of the view or a nearer object), metres (default 0.03). Such samples are
    /// used only for quantities with fewer than two clean samples; an entry tree seen only at
    /// the edge of the view while turning is 2-5 cm off.
    #[serde(default = "default_partial_sigma_floor")]
    pub partial_sigma_floor_m: f64,
}

fn default_partial_sigma_floor() -> f64 {
    0.03
}

fn default_radius_sigma_max() -> f64 {
    0.005
}

impl Default for MeasureSettings {
    fn default() -> Self {
        Self {
            position_sigma_floor_m: 0.001,
            gate_fraction: 0.35,
            fallback_spacing_m: 4.0,
            min_track_hits: 2,
            radius_sigma_max_m: default_radius_sigma_max(),
            partial_sigma_floor_m: default_partial_sigma_floor(),
        }
    }
}

impl MeasureSettings {
    /// Check every field.
    pub fn validate(&self) -> Result<(), Error> {
        let check = |name, ok: bool, expected, value| {
            if ok {
                Ok(())
            } else {
                Err(Error::Setting {
                    name,
                    expected,
                    value,
                })
            }
        };
        let s = self.position_sigma_floor_m;
        check(
            "position_sigma_floor_m",
            s.is_finite() && s > 0.0,
            "finite and > 0",
            s,
        )?;
        let g = self.gate_fraction;
        check(
            "gate_fraction",
            g.is_finite() && g > 0.0 && g < 0.5,
            "in (0, 0.5)",
            g,
        )?;
        let ps = self.partial_sigma_floor_m;
        check(
            "partial_sigma_floor_m",
            ps.is_finite() && ps > 0.0,
            "finite and > 0",
            ps,
        )?;
        let r = self.radius_sigma_max_m;
        check(
            "radius_sigma_max_m",
            r.is_finite() && r > 0.0,
            "finite and > 0",
            r,
        )?;
        let f = self.fallback_spacing_m;
        check(
            "fallback_spacing_m",
            f.is_finite() && f > 0.0,
            "finite and > 0",
            f,
        )?;
        Ok(())
    }
}

/// What happened in one corridor, for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorridorSummary {
    /// Corridor index.
    pub corridor: usize,
    /// Passes through it.
    pub passes: usize,
    /// Scans with a view.
    pub scans: usize,
    /// Distinct trees identified on its left (p, row `corridor`) row.
    pub trees_left_row: usize,
    /// Distinct trees identified on its right (q, row `corridor + 1`) row.
    pub trees_right_row: usize,
    /// Tracks discarded (spurious, beyond the row's end, or duplicates of a site).
    pub discarded_tracks: usize,
    /// Turn angles alpha_n / beta_n (n >= 2) derived from interior angles instead of measured.
    pub derived_turns: usize,
}

/// Everything measurement learned besides the [`MeasurementSet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasureSummary {
    /// One entry per corridor.
    pub corridors: Vec<CorridorSummary>,
    /// Log records skipped (turns, scans without a view).
    pub skipped_records: usize,
}

/// Quantity slots of a cell (the nine Fig. 3 quantities and two interior-angle auxiliaries).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum S {
    Alpha = 0,
    Beta,
    Gamma,
    Vartheta,
    Varsigma,
    D1,
    D2,
    Delta,
    Ell,
    /// Interior angle of cell n at p_{n-1}.
    IntP,
    /// Interior angle of cell n at q_{n-1}.
    IntQ,
}

const SLOTS: usize = 11;
const NAMES: [&str; SLOTS] = [
    "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell", "int_p", "int_q",
];

/// Running mean, unbiased S^2 (Welford) and lag-1 autocovariance.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u32,
    mean: f64,
    m2: f64,
    prev: Option<f64>,
    /// Sum of (x_k - mean)(x_{k-1} - mean) approximated with the running mean.
    lag: f64,
    floor: f64,
    is_angle: bool,
}

impl Acc {
    fn push(&mut self, x: f64, floor: f64, is_angle: bool) {
        let x = if is_angle && self.n > 0 {
            self.mean + wrap_angle(x - self.mean)
        } else {
            x
        };
        self.is_angle = is_angle;
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / f64::from(self.n);
        self.m2 += d * (x - self.mean);
        if let Some(p) = self.prev {
            self.lag += (x - self.mean) * (p - self.mean);
        }
        self.prev = Some(x);
        self.floor += floor;
    }

    /// Break the lag chain (a new scan sequence starts).
    fn cut(&mut self) {
        self.prev = None;
    }

    fn obs(&self) -> Option<Obs> {
        if self.n == 0 {
            return None;
        }
        let n = f64::from(self.n);
        let floor = self.floor / n;
        let var = if self.n >= 2 {
            let s2 = self.m2 / (n - 1.0);
            let rho = if self.m2 > 0.0 {
                (self.lag / self.m2).clamp(0.0, 0.99)
            } else {
                0.99
            };
            let n_eff = (n * (1.0 - rho) / (1.0 + rho)).max(1.0);
            (s2 / n_eff).max(floor)
        } else {
            floor
        };
        let mean = if self.is_angle {
            wrap_angle(self.mean)
        } else {
            self.mean
        };
        Some(Obs {
            mean,
            var,
            n: self.n,
        })
    }
}

/// One quantity's samples, kept apart by whether a partly hidden trunk (cut by the field of
/// view's edge or by a nearer object) took part: such centres are biased (seen at a turn, the
/// entry rung's trunk can sit at the edge of the view for tens of scans, 5 cm off). Partial
/// samples are used only when fewer than two clean ones exist.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    clean: Acc,
    partial: Acc,
}

impl Slot {
    fn push(&mut self, x: f64, floor: f64, is_angle: bool, partial: bool) {
        if partial {
            self.partial.push(x, floor, is_angle);
        } else {
            self.clean.push(x, floor, is_angle);
        }
    }

    fn cut(&mut self) {
        self.clean.cut();
        self.partial.cut();
    }

    fn obs(&self) -> Option<Obs> {
        if self.clean.n >= 2 || self.partial.n <= self.clean.n {
            self.clean.obs()
        } else {
            self.partial.obs()
        }
    }
}

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}
fn norm(v: Point) -> f64 {
    v[0].hypot(v[1])
}
fn ang(v: Point) -> f64 {
    v[1].atan2(v[0])
}
/// Counter-clockwise angle from `from` to `to` in [0, 2 pi).
fn ccw(from: Point, to: Point) -> f64 {
    (ang(to) - ang(from)).rem_euclid(2.0 * PI)
}

/// One detection of a pass: its track, robot-frame centre, and the radius it was estimated
/// with (with the echoes' information on it).
#[derive(Debug, Clone, Copy)]
struct Det {
    track: usize,
    pos: Point,
    virt: bool,
    /// Fitted radius, the echoes' information on it, the prior radius and d centre / d prior.
    radius: f64,
    info: f64,
    prior: f64,
    slope: Point,
    /// The trunk was partly hidden ([`Trunk::partial`]).
    partial: bool,
}

impl Det {
    fn new(track: usize, pos: Point, virt: bool, trunk: Option<&Trunk>) -> Self {
        let (radius, info, prior, slope, partial) =
            trunk.map_or((0.0, 0.0, 0.0, [0.0, 0.0], false), |t| {
                (
                    t.radius_m,
                    t.radius_info,
                    t.prior_radius_m,
                    t.centre_per_radius,
                    t.partial,
                )
            });
        Self {
            track,
            pos,
            virt,
            radius,
            info,
            prior,
            slope,
            partial,
        }
    }
}

/// A physical tree followed through the scans of one pass.
#[derive(Debug, Clone)]
struct Track {
    side: Side,
    /// Latest position in the pass frame.
    last: Point,
    /// Sum of pass-frame positions (for the mean).
    sum: Point,
    /// First position in the pass frame (where backward tracking into the turn starts).
    first: Point,
    hits: usize,
    virtual_hits: usize,
}

/// One buffered pass through a corridor.
#[derive(Debug, Clone)]
struct Pass {
    corridor: usize,
    reversed: bool,
    /// Per scan: every detection.
    scans: Vec<Vec<Det>>,
    tracks: Vec<Track>,
    /// Pose of the current scan in the pass frame: heading and translation.
    pose: (f64, Point),
    /// Last pose increment.
    delta: (f64, Point),
    spacing_sum: f64,
    spacing_n: usize,
    /// Trunk candidates of the turn scans just before the pass (time order).
    pre: Vec<Vec<Trunk>>,
    /// Backward-tracked detections of `pre`, like `scans`.
    pre_scans: Vec<Vec<Det>>,
    /// Pose (robot to pass frame) of every scan of `pre_scans`, then of `scans`.
    poses: Vec<(f64, Point)>,
    pre_poses: Vec<(f64, Point)>,
}

fn rot(th: f64, v: Point) -> Point {
    let (s, c) = th.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn compose(a: (f64, Point), b: (f64, Point)) -> (f64, Point) {
    let t = rot(a.0, b.1);
    (a.0 + b.0, [a.1[0] + t[0], a.1[1] + t[1]])
}

fn apply(pose: (f64, Point), v: Point) -> Point {
    let r = rot(pose.0, v);
    [r[0] + pose.1[0], r[1] + pose.1[1]]
}

/// Rigid motion (heading, translation) with `R a_i + t ~ b_i` in least squares.
pub(crate) fn procrustes(pairs: &[(Point, Point)]) -> Option<(f64, Point)> {
    if pairs.len() < 2 {
        return None;
    }
    let k = pairs.len() as f64;
    let (mut ca, mut cb) = ([0.0; 2], [0.0; 2]);
    for (a, b) in pairs {
        ca = [ca[0] + a[0] / k, ca[1] + a[1] / k];
        cb = [cb[0] + b[0] / k, cb[1] + b[1] / k];
    }
    let (mut sd, mut sc) = (0.0, 0.0);
    for (a, b) in pairs {
        let (u, v) = (sub(*a, ca), sub(*b, cb));
        sd += u[0] * v[0] + u[1] * v[1];
        sc += u[0] * v[1] - u[1] * v[0];
    }
    if sd == 0.0 && sc == 0.0 {
        return None;
    }
    let th = sc.atan2(sd);
    let r = rot(th, ca);
    Some((th, [cb[0] - r[0], cb[1] - r[1]]))
}

impl Pass {
    fn new(corridor: usize, reversed: bool) -> Self {
        Self {
            corridor,
            reversed,
            scans: Vec::new(),
            tracks: Vec::new(),
            pose: (0.0, [0.0, 0.0]),
            delta: (0.0, [0.0, 0.0]),
            spacing_sum: 0.0,
            spacing_n: 0,
            pre: Vec::new(),
            pre_scans: Vec::new(),
            poses: Vec::new(),
            pre_poses: Vec::new(),
        }
    }

    /// Follow the corridor's tracks backwards in time through the preceding turn's trunk
    /// candidates: the robot ends its turn beside the corridor's entry rung, which it then sees
    /// only from behind its field of view, so the entry trees are measured during the turn.
    /// Unmatched candidates on one of the corridor's rows, just before its first tracked tree,
    /// start new tracks (the entry trees).
    fn extend_back(&mut self, fallback_spacing: f64, gate_fraction: f64) {
        if self.pre.is_empty() || self.tracks.is_empty() {
            return;
        }
        let spacing = self.spacing(fallback_spacing);
        let gate = gate_fraction * spacing;
        // Lateral offset and first along-position of each row in the pass frame.
        let side_info = |side: Side| -> Option<(f64, f64)> {
            let ts: Vec<&Track> = self
                .tracks
                .iter()
                .filter(|t| t.side == side && t.hits >= 2)
                .collect();
            if ts.is_empty() {
                return None;
            }
            // The row's first tracked tree gives its lateral offset near the entry (the pass
            // frame drifts over a long corridor, so a mean over the row would not).
            let first = ts.iter().min_by(|a, b| a.first[0].total_cmp(&b.first[0]))?;
            Some((first.first[1], first.first[0]))
        };
        let info = [side_info(Side::Left), side_info(Side::Right)];
        let mut back: Vec<Point> = self.tracks.iter().map(|t| t.first).collect();
        let mut pose = (0.0, [0.0, 0.0]);
        let mut delta = (0.0, [0.0, 0.0]);
        let pre = std::mem::take(&mut self.pre);
        for det in pre.iter().rev() {
            let mut cur = compose(pose, delta);
            let match_all = |pose: (f64, Point), back: &[Point]| -> Vec<Option<usize>> {
                let mut cand: Vec<(f64, usize, usize)> = Vec::new();
                for (i, d) in det.iter().enumerate() {
                    let w = apply(pose, d.centre);
                    for (k, b) in back.iter().enumerate() {
                        let dist = norm(sub(w, *b));
                        if dist < gate {
                            cand.push((dist, i, k));
                        }
                    }
                }
                cand.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut out = vec![None; det.len()];
                let mut used = vec![false; back.len()];
                for (_, i, k) in cand {
                    if out[i].is_none() && !used[k] {
                        out[i] = Some(k);
                        used[k] = true;
                    }
                }
                out
            };
            let mut matches = match_all(cur, &back);
            for _ in 0..2 {
                let pairs: Vec<(Point, Point)> = matches
                    .iter()
                    .enumerate()
                    .filter_map(|(i, m)| m.map(|k| (det[i].centre, back[k])))
                    .collect();
                match procrustes(&pairs) {
                    Some(p) => cur = p,
                    None => break,
                }
                matches = match_all(cur, &back);
            }
            let dt = rot(-pose.0, sub(cur.1, pose.1));
            delta = (cur.0 - pose.0, dt);
            pose = cur;
            let mut rec = Vec::new();
            for (i, d) in det.iter().enumerate() {
                let w = apply(pose, d.centre);
                let k = match matches[i] {
                    Some(k) => k,
                    None => {
                        // A new entry tree: on one of the rows, before its first tree.
                        let mut found = None;
                        for (side, inf) in [Side::Left, Side::Right].into_iter().zip(info) {
                            let Some((lat, along)) = inf else { continue };
                            if (w[1] - lat).abs() < 0.25 * lat.abs()
                                && w[0] < along - 0.5 * spacing
                                && w[0] > along - 2.5 * spacing
                            {
                                found = Some(side);
                            }
                        }
                        let Some(side) = found else { continue };
                        self.tracks.push(Track {
                            side,
                            last: w,
                            first: w,
                            sum: [0.0, 0.0],
                            hits: 0,
                            virtual_hits: 0,
                        });
                        back.push(w);
                        self.tracks.len() - 1
                    }
                };
                back[k] = w;
                let t = &mut self.tracks[k];
                t.sum = [t.sum[0] + w[0], t.sum[1] + w[1]];
                t.hits += 1;
                rec.push(Det::new(k, d.centre, false, Some(d)));
            }
            self.pre_scans.push(rec);
            self.pre_poses.push(pose);
        }
    }

    /// Every track's trunk radius pooled over its detections (weights: the echoes' radius
    /// information), when it is known to `sigma_max` or better.
    fn pooled_radii(&self, sigma_max: f64) -> Vec<Option<f64>> {
        let mut sums = vec![(0.0, 0.0); self.tracks.len()];
        for d in self.pre_scans.iter().chain(&self.scans).flatten() {
            if !d.virt && d.info > 0.0 && d.radius > 0.0 {
                let s = &mut sums[d.track];
                s.0 += d.info * d.radius;
                s.1 += d.info;
            }
        }
        let min_info = 1.0 / (sigma_max * sigma_max);
        sums.into_iter()
            .map(|(wr, w)| (w >= min_info).then(|| wr / w))
            .collect()
    }

    fn spacing(&self, fallback: f64) -> f64 {
        if self.spacing_n > 0 {
            self.spacing_sum / self.spacing_n as f64
        } else {
            fallback
        }
    }

    /// Greedy one-to-one nearest matching of detections (pass frame) to tracks.
    fn match_all(&self, det: &[DetectedTree], pose: (f64, Point), gate: f64) -> Vec<Option<usize>> {
        let mut cand: Vec<(f64, usize, usize)> = Vec::new();
        for (i, d) in det.iter().enumerate() {
            let w = apply(pose, d.pos);
            for (k, t) in self.tracks.iter().enumerate() {
                if t.side != d.side {
                    continue;
                }
                let dist = norm(sub(w, t.last));
                if dist < gate {
                    cand.push((dist, i, k));
                }
            }
        }
        cand.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut out = vec![None; det.len()];
        let mut used = vec![false; self.tracks.len()];
        for (_, i, k) in cand {
            if out[i].is_none() && !used[k] {
                out[i] = Some(k);
                used[k] = true;
            }
        }
        out
    }

    fn push(&mut self, view: &CorridorView, fallback_spacing: f64, gate_fraction: f64) {
        if view.spacing_m.is_finite() && view.spacing_m > 0.0 {
            self.spacing_sum += view.spacing_m;
            self.spacing_n += 1;
        }
        let gate = gate_fraction * self.spacing(fallback_spacing);
        let det = &view.trees;
        let predicted = compose(self.pose, self.delta);
        let mut pose = predicted;
        let mut matches = self.match_all(det, pose, gate);
        for _ in 0..2 {
            let pairs: Vec<(Point, Point)> = matches
                .iter()
                .enumerate()
                .filter_map(|(i, m)| m.map(|k| (det[i].pos, self.tracks[k].last)))
                .collect();
            match procrustes(&pairs) {
                Some(p) => pose = p,
                None => break,
            }
            matches = self.match_all(det, pose, gate);
        }
        // Pose increment relative to the previous scan, for the next prediction.
        let inv_prev_th = -self.pose.0;
        let dt = rot(inv_prev_th, sub(pose.1, self.pose.1));
        self.delta = (pose.0 - self.pose.0, dt);
        self.pose = pose;
        let mut rec = Vec::with_capacity(det.len());
        for (i, d) in det.iter().enumerate() {
            let w = apply(pose, d.pos);
            let k = match matches[i] {
                Some(k) => k,
                None => {
                    self.tracks.push(Track {
                        side: d.side,
                        last: w,
                        first: w,
                        sum: [0.0, 0.0],
                        hits: 0,
                        virtual_hits: 0,
                    });
                    self.tracks.len() - 1
                }
            };
            let t = &mut self.tracks[k];
            t.last = w;
            t.sum = [t.sum[0] + w[0], t.sum[1] + w[1]];
            t.hits += 1;
            if d.virtual_tree {
                t.virtual_hits += 1;
            }
            rec.push(Det::new(k, d.pos, d.virtual_tree, d.trunk.as_ref()));
        }
        self.scans.push(rec);
        self.poses.push(pose);
    }

    /// Every track's coordinate along `travel` (pass frame), for numbering.
    ///
    /// From the pass's own scans when the track has any: the poses of the turn's scans
    /// (tracked backwards from the pass's first scan) are rough, a vineyard's entry trees came
    /// out 0.2-0.7 m off along the row while their positions within each turn scan are good
    /// to centimetres, and one such tree was numbered a rung too far. A track seen only while
    /// turning (an entry tree) is placed from the trees of its own row seen with it in each
    /// turn scan that the pass itself placed: their along-row coordinate plus the in-scan
    /// distance between the two (trees of one row are collinear), signed by the turn pose,
    /// the median over all such pairs. The turn pose's heading error, which shifts the two
    /// rows along in opposite directions, then only decides the sign.
    /// A track with neither keeps its mean position.
    fn along_row(&self, travel: Point) -> Vec<f64> {
        let along_of = |w: Point| w[0] * travel[0] + w[1] * travel[1];
        let n = self.tracks.len();
        let mut sums = vec![(0.0, 0usize); n];
        for (scan, pose) in self.scans.iter().zip(&self.poses) {
            for d in scan {
                let e = &mut sums[d.track];
                e.0 += along_of(apply(*pose, d.pos));
                e.1 += 1;
            }
        }
        let in_pass: Vec<Option<f64>> = sums
            .iter()
            .map(|&(s, c)| (c > 0).then(|| s / c as f64))
            .collect();
        let mut from_turn: Vec<Vec<f64>> = vec![Vec::new(); n];
        for (scan, pose) in self.pre_scans.iter().zip(&self.pre_poses) {
            for d in scan.iter().filter(|d| in_pass[d.track].is_none()) {
                let side = self.tracks[d.track].side;
                for r in scan {
                    if let Some(sr) = in_pass[r.track]
                        && self.tracks[r.track].side == side
                    {
                        // Trees of one row are collinear: their in-scan distance is their
                        // along-row distance whatever the pose's heading; it gives the sign.
                        let v = sub(d.pos, r.pos);
                        let sign = along_of(rot(pose.0, v)).signum();
                        from_turn[d.track].push(sr + sign * norm(v));
                    }
                }
            }
        }
        (0..n)
            .map(|k| {
                if let Some(s) = in_pass[k] {
                    return s;
                }
                let v = &mut from_turn[k];
                if v.is_empty() {
                    let t = &self.tracks[k];
                    return along_of([t.sum[0] / t.hits as f64, t.sum[1] / t.hits as f64]);
                }
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            })
            .collect()
    }

    /// Grid position along the row of every track (None: discarded), and the discard count.
    ///
    /// Both rows are indexed together, rung by rung (module docs, step 3): `rung_offset` is
    /// how far the right row's tree `n` lies ahead of the left row's tree `n` along the travel
    /// direction (0 for a rectangular grid; a skewed grid's rungs are oblique).
    fn assign(
        &self,
        trees_per_row: usize,
        min_hits: usize,
        fallback: f64,
        rung_offset: f64,
    ) -> (Vec<Option<usize>>, usize) {
        let spacing = self.spacing(fallback);
        let mut out = vec![None; self.tracks.len()];
        // Travel direction in the pass frame: from the first pose's origin to the last pose.
        let travel = {
            let t = self.pose.1;
            if norm(t) > 1e-9 {
                [t[0] / norm(t), t[1] / norm(t)]
            } else {
                rot(self.pose.0, [1.0, 0.0])
            }
        };
        let along = self.along_row(travel);
        // Every kept track of both rows at its along-row coordinate, the right row's shifted
        // onto the left row's rungs.
        let mut items: Vec<(f64, usize)> = self
            .tracks
            .iter()
            .enumerate()
            .filter(|(_, t)| t.hits >= min_hits)
            .map(|(k, t)| {
                let s = along[k];
                let shift = if t.side == Side::Right {
                    rung_offset
                } else {
                    0.0
                };
                (s - shift, k)
            })
            .collect();
        // Farthest along travel first.
        items.sort_by(|a, b| b.0.total_cmp(&a.0));
        // Rungs: tracks within half a spacing of a rung's mean are on it (two pieces of one
        // track broken when the pass frame jumped are on the same rung and side, so both are
        // that tree). Each rung records its steps back from the farthest rung.
        let real = |k: usize| self.tracks[k].virtual_hits * 2 < self.tracks[k].hits;
        let mut rungs: Vec<(f64, usize, bool, Vec<usize>)> = Vec::new();
        for &(s, k) in &items {
            match rungs.last_mut() {
                Some((mean, _, any_real, members)) if *mean - s < 0.5 * spacing => {
                    let n = members.len() as f64;
                    *mean = (*mean * n + s) / (n + 1.0);
                    *any_real |= real(k);
                    members.push(k);
                }
                _ => {
                    let steps = rungs.last().map_or(0, |(mean, steps, _, _)| {
                        steps + (((mean - s) / spacing).round() as usize).max(1)
                    });
                    rungs.push((s, steps, real(k), vec![k]));
                }
            }
        }
        // The exit rung is the farthest with a real tree on either row (the robot drives past
        // it before turning); virtual-only rungs beyond it are past the row's end.
        if let Some(exit) = rungs.iter().position(|r| r.2) {
            let base = rungs[exit].1;
            for (_, steps, _, members) in &rungs[exit..] {
                let back = steps - base;
                if back >= trees_per_row {
                    break;
                }
                let pos = if self.reversed {
                    back
                } else {
                    trees_per_row - 1 - back
                };
                for &k in members {
                    out[k] = Some(pos);
                }
            }
        }
        let kept = out.iter().filter(|o| o.is_some()).count();
        (out, self.tracks.len() - kept)
    }
}

/// Accumulates the Fig. 3 quantities of every cell over a whole log.
#[derive(Debug, Clone)]
pub struct Measurer {
    rows: usize,
    trees_per_row: usize,
    settings: MeasureSettings,
    /// `acc[corridor][cell n-1][slot]`.
    acc: Vec<Vec<[Slot; SLOTS]>>,
    /// `ell0[corridor]`.
    ell0: Vec<Slot>,
    /// Per site: (real detections, virtual detections).
    seen: Vec<(usize, usize)>,
    summaries: Vec<CorridorSummary>,
    pass: Option<Pass>,
    /// Trunk candidates of the current turn's scans.
    turn: Vec<Vec<Trunk>>,
    records: usize,
    skipped: usize,
    /// Records taken inside a corridor (with a view or not).
    corridor_records: usize,
    /// Along-row offset of a corridor's right-row tree `n` ahead of its left-row tree `n`.
    rung_offset_m: f64,
}

impl Measurer {
    /// A measurer for a grove of `rows x trees_per_row` grid sites.
    pub fn new(
        rows: usize,
        trees_per_row: usize,
        settings: MeasureSettings,
    ) -> Result<Self, Error> {
        if rows < 2 || trees_per_row < 2 {
            return Err(Error::GroveShape {
                rows,
                trees_per_row,
            });
        }
        if crate::grove::grove_size(rows, trees_per_row).is_none() {
            return Err(Error::GroveTooLarge {
                rows,
                trees_per_row,
                max: crate::grove::MAX_TREES,
            });
        }
        settings.validate()?;
        let corridors = rows - 1;
        let cells = trees_per_row - 1;
        Ok(Self {
            rows,
            trees_per_row,
            settings,
            acc: vec![vec![[Slot::default(); SLOTS]; cells]; corridors],
            ell0: vec![Slot::default(); corridors],
            seen: vec![(0, 0); rows * trees_per_row],
            summaries: (0..corridors)
                .map(|corridor| CorridorSummary {
                    corridor,
                    passes: 0,
                    scans: 0,
                    trees_left_row: 0,
                    trees_right_row: 0,
                    discarded_tracks: 0,
                    derived_turns: 0,
                })
                .collect(),
            pass: None,
            turn: Vec::new(),
            records: 0,
            skipped: 0,
            corridor_records: 0,
            rung_offset_m: 0.0,
        })
    }

    /// The grid's rung skew: how far, along the direction of travel, a corridor's right-row
    /// tree `n` stands ahead of its left-row tree `n`, metres (default 0, a rectangular grid).
    /// For rows along `u` (tree 0 to T-1) and the rung vector `w` from a row's tree `n` to the
    /// next row's, it is `w . u` in both directions of travel; [`crate::report`] derives it
    /// from the surveyed corners. Trees are indexed rung by rung across both rows (module
    /// docs, step 3), so an oblique rung must be known.
    pub fn with_rung_offset(mut self, offset_m: f64) -> Self {
        if offset_m.is_finite() {
            self.rung_offset_m = offset_m;
        }
        self
    }

    /// Feed one log record: the robot's phase and perception's view of the scan (if any).
    pub fn push(&mut self, phase: NavPhase, view: Option<&CorridorView>) -> Result<(), Error> {
        let record = self.records;
        self.records += 1;
        let NavPhase::Corridor { index, reversed } = phase else {
            self.flush();
            self.skipped += 1;
            return Ok(());
        };
        // Corridor `index` lies between rows `index` and `index + 1` (no `+ 1`: a logged index
        // near `usize::MAX` must not overflow).
        if index >= self.rows.saturating_sub(1) {
            return Err(Error::CorridorOutOfRange {
                record,
                corridor: index,
                corridors: self.rows.saturating_sub(1),
            });
        }
        self.corridor_records += 1;
        let same = self
            .pass
            .as_ref()
            .is_some_and(|p| p.corridor == index && p.reversed == reversed);
        if !same {
            self.flush();
            let mut pass = Pass::new(index, reversed);
            pass.pre = std::mem::take(&mut self.turn);
            self.pass = Some(pass);
        }
        let Some(view) = view else {
            self.skipped += 1;
            return Ok(());
        };
        if view
            .trees
            .iter()
            .any(|t| !t.pos[0].is_finite() || !t.pos[1].is_finite())
        {
            return Err(Error::NonFinite { record });
        }
        let (fallback, gate) = (
            self.settings.fallback_spacing_m,
            self.settings.gate_fraction,
        );
        if let Some(p) = self.pass.as_mut() {
            p.push(view, fallback, gate);
        }
        Ok(())
    }

    /// Feed the trunk candidates (robot frame, trunk centres) of a scan taken while turning
    /// between corridors: they let the next corridor's entry trees be measured (see
    /// [`Measurer`]'s module docs). Turn scans without this call are simply skipped.
    pub fn push_turn(&mut self, trunks: &[Trunk]) -> Result<(), Error> {
        let record = self.records;
        self.records += 1;
        self.flush();
        self.skipped += 1;
        if trunks
            .iter()
            .any(|t| !t.centre[0].is_finite() || !t.centre[1].is_finite())
        {
            return Err(Error::NonFinite { record });
        }
        self.turn.push(trunks.to_vec());
        Ok(())
    }

    /// Process the buffered pass.
    fn flush(&mut self) {
        let Some(mut pass) = self.pass.take() else {
            return;
        };
        if pass.scans.is_empty() {
            return;
        }
        pass.extend_back(
            self.settings.fallback_spacing_m,
            self.settings.gate_fraction,
        );
        let t = self.trees_per_row;
        let (along, discarded) = pass.assign(
            t,
            self.settings.min_track_hits,
            self.settings.fallback_spacing_m,
            self.rung_offset_m,
        );
        let j = pass.corridor;
        let (left_row, right_row) = if pass.reversed {
            (j + 1, j)
        } else {
            (j, j + 1)
        };
        // Track -> (is p row, position along).
        let site: Vec<Option<(bool, usize)>> = pass
            .tracks
            .iter()
            .zip(&along)
            .map(|(tr, a)| {
                a.map(|pos| {
                    let row = if tr.side == Side::Left {
                        left_row
                    } else {
                        right_row
                    };
                    (row == j, pos)
                })
            })
            .collect();
        let summary = &mut self.summaries[j];
        summary.passes += 1;
        summary.scans += pass.scans.len();
        summary.discarded_tracks += discarded;
        summary.trees_left_row = summary
            .trees_left_row
            .max(site.iter().flatten().filter(|s| s.0).count());
        summary.trees_right_row = summary
            .trees_right_row
            .max(site.iter().flatten().filter(|s| !s.0).count());
        let s2 = self.settings.position_sigma_floor_m.powi(2);
        let s2_partial = self.settings.partial_sigma_floor_m.powi(2).max(s2);
        let mut p: Vec<Option<(Point, bool, usize)>> = vec![None; t];
        let mut q: Vec<Option<(Point, bool, usize)>> = vec![None; t];
        let mut pp: Vec<Option<(Point, bool)>> = vec![None; t];
        let mut qq: Vec<Option<(Point, bool)>> = vec![None; t];
        let radius = pass.pooled_radii(self.settings.radius_sigma_max_m);
        // Sites no real track of this pass stands on (missing trees, which perception replaces
        // by virtual ones only between seen trees of a row and within its view, so never at a
        // row's end): `absent[0]` row j, `absent[1]` row j + 1. Their pass-frame positions:
        // perception's virtual tree when there is one, else completed from the neighbouring
        // rungs' mean positions (module docs, step 3).
        let mut absent = [vec![true; t], vec![true; t]];
        type Site = Option<(Point, bool, usize)>;
        let (mut mean_p, mut mean_q): (Vec<Site>, Vec<Site>) = (vec![None; t], vec![None; t]);
        for (k, s) in site.iter().enumerate() {
            let tr = &pass.tracks[k];
            let Some((is_p, n)) = *s else { continue };
            if tr.virtual_hits * 2 < tr.hits {
                absent[usize::from(!is_p)][n] = false;
            }
            let m = [tr.sum[0] / tr.hits as f64, tr.sum[1] / tr.hits as f64];
            let slot = if is_p { &mut mean_p[n] } else { &mut mean_q[n] };
            if slot.is_none_or(|(_, _, h)| tr.hits > h) {
                *slot = Some((m, false, tr.hits));
            }
        }
        complete_rungs(&mut mean_p, &mut mean_q, &[vec![true; t], vec![true; t]]);
        let poses: Vec<(f64, Point)> = pass.pre_poses.iter().chain(&pass.poses).copied().collect();
        for (scan, pose) in pass.pre_scans.iter().chain(&pass.scans).zip(&poses) {
            p.iter_mut().for_each(|x| *x = None);
            q.iter_mut().for_each(|x| *x = None);
            for d in scan {
                let (k, virt) = (d.track, d.virt);
                let pos = corrected(d, radius[k]);
                if let Some((is_p, n)) = site[k] {
                    let row = if is_p { j } else { j + 1 };
                    let seen = &mut self.seen[row * t + n];
                    if virt {
                        seen.1 += 1;
                    } else {
                        seen.0 += 1;
                    }
                    // Two pieces of one broken track seen in the same scan: keep the longer.
                    let hits = pass.tracks[k].hits;
                    let slot = if is_p { &mut p[n] } else { &mut q[n] };
                    if slot.is_none_or(|(_, _, h)| hits > h) {
                        *slot = Some((pos, d.partial, hits));
                    }
                }
            }
            // Only beside trees seen in this scan: the virtual tree takes part in the samples
            // of its own cells, and is counted where it would have been seen.
            let near: [Vec<bool>; 2] = [&p, &q].map(|x| {
                (0..t)
                    .map(|n| {
                        (n.saturating_sub(1)..(n + 2).min(t)).any(|m| x[m].is_some_and(|d| d.2 > 0))
                    })
                    .collect()
            });
            for (is_p, n) in [true, false]
                .into_iter()
                .flat_map(|b| (0..t).map(move |n| (b, n)))
            {
                if !(near[0][n] || near[1][n]) {
                    continue;
                }
                let (slot, mean) = if is_p {
                    (&mut p[n], mean_p[n])
                } else {
                    (&mut q[n], mean_q[n])
                };
                if !absent[usize::from(!is_p)][n] || slot.is_some() {
                    continue;
                }
                let Some((w, _, _)) = mean else { continue };
                // Pass frame to this scan's robot frame.
                let v = rot(-pose.0, sub(w, pose.1));
                *slot = Some((v, true, 0));
                let row = if is_p { j } else { j + 1 };
                self.seen[row * t + n].1 += 1;
            }
            for (out, inp) in pp.iter_mut().zip(&p).chain(qq.iter_mut().zip(&q)) {
                *out = inp.map(|x| (x.0, x.1));
            }
            sample_scan(
                &pp,
                &qq,
                [s2, s2_partial],
                &mut self.acc[j],
                &mut self.ell0[j],
            );
        }
        for cell in self.acc[j].iter_mut() {
            cell.iter_mut().for_each(Slot::cut);
        }
        self.ell0[j].cut();
    }

    /// Finish: every corridor's [`CorridorObs`], the fictitious sites, and a summary.
    pub fn finish(mut self) -> Result<(MeasurementSet, MeasureSummary), Error> {
        self.flush();
        if self.summaries.iter().all(|s| s.scans == 0) {
            return Err(if self.corridor_records == 0 {
                Error::NoCorridorScans
            } else {
                Error::NoTreesDetected {
                    scans: self.corridor_records,
                }
            });
        }
        let never: Vec<usize> = (0..self.rows - 1)
            .filter(|&j| self.summaries[j].scans == 0)
            .collect();
        match never.as_slice() {
            [] => {}
            [j] if tail_hint(&never, self.rows - 1).is_empty() => {
                return Err(Error::CorridorNotTraversed { corridor: *j });
            }
            _ => {
                return Err(Error::CorridorsNotTraversed {
                    corridors: never,
                    corridors_total: self.rows - 1,
                });
            }
        }
        let mut corridors = Vec::with_capacity(self.rows - 1);
        for (j, cells) in self.acc.iter().enumerate() {
            let missing = |cell, slot: usize| Error::NotObserved {
                corridor: j,
                cell,
                quantity: NAMES[slot],
            };
            let ell0 = self.ell0[j].obs().ok_or(Error::NotObserved {
                corridor: j,
                cell: 0,
                quantity: "ell",
            })?;
            let mut out: Vec<CellObs> = Vec::with_capacity(cells.len());
            for (i, acc) in cells.iter().enumerate() {
                let n = i + 1;
                let get = |slot: S| acc[slot as usize].obs().ok_or(missing(n, slot as usize));
                let turn = |slot: S| -> Result<(Obs, bool), Error> {
                    match acc[slot as usize].obs() {
                        Some(o) if o.n >= 2 || n == 1 => Ok((o, false)),
                        direct => {
                            // Derive from interior angles (see the module docs).
                            let derived = if n >= 2 {
                                let prev = &out[i - 1];
                                let (int, base, sign) = if slot == S::Alpha {
                                    (acc[S::IntP as usize].obs(), prev.gamma, 1.0)
                                } else {
                                    (acc[S::IntQ as usize].obs(), prev.vartheta, -1.0)
                                };
                                int.map(|a| Obs {
                                    mean: wrap_angle(sign * (a.mean - PI + base.mean)),
                                    var: a.var + base.var,
                                    n: a.n.min(base.n),
                                })
                            } else {
                                None
                            };
                            match (derived, direct) {
                                (Some(d), _) => Ok((d, true)),
                                (None, Some(o)) => Ok((o, false)),
                                (None, None) => Err(missing(n, slot as usize)),
                            }
                        }
                    }
                };
                let (alpha, da) = turn(S::Alpha)?;
                let (beta, db) = turn(S::Beta)?;
                self.summaries[j].derived_turns += usize::from(da) + usize::from(db);
                out.push(CellObs {
                    alpha,
                    beta,
                    gamma: get(S::Gamma)?,
                    vartheta: get(S::Vartheta)?,
                    varsigma: get(S::Varsigma)?,
                    d1: get(S::D1)?,
                    d2: get(S::D2)?,
                    delta: get(S::Delta)?,
                    ell: get(S::Ell)?,
                });
            }
            corridors.push(CorridorObs { ell0, cells: out });
        }
        let t = self.trees_per_row;
        let r = self.rows;
        // A corner site is surveyed: it stays in the map even if no trunk stands there.
        let corner =
            |id: &TreeId| (id.row == 0 || id.row == r - 1) && (id.pos == 0 || id.pos == t - 1);
        let fictitious = self
            .seen
            .iter()
            .enumerate()
            .filter(|(_, (real, virt))| virt > real)
            .map(|(i, _)| TreeId {
                row: i / t,
                pos: i % t,
            })
            .filter(|id| !corner(id))
            .collect();
        Ok((
            MeasurementSet {
                rows: self.rows,
                trees_per_row: t,
                corridors,
                fictitious,
            },
            MeasureSummary {
                corridors: self.summaries,
                skipped_records: self.skipped,
            },
        ))
    }
}

/// Virtual positions for the absent sites of a pass (module docs, step 3): every site `n` of
/// one row that is empty (and allowed by `absent`) whose partner `n` on the other row is known
/// gets the parallelogram completion from a neighbouring rung `m = n -+ 1` known on both rows,
/// `x_n = x_m + (y_n - y_m)` (averaged over both neighbours), repeated so a run of missing
/// trees is filled outwards. Returns the sites filled, `(is row j, n)`.
#[allow(clippy::type_complexity)]
fn complete_rungs(
    p: &mut [Option<(Point, bool, usize)>],
    q: &mut [Option<(Point, bool, usize)>],
    absent: &[Vec<bool>; 2],
) -> Vec<(bool, usize)> {
    let t = p.len();
    let mut filled = Vec::new();
    loop {
        let mut new: Vec<(bool, usize, Point)> = Vec::new();
        for n in 0..t {
            for is_p in [true, false] {
                let (me, other): (&[Option<(Point, bool, usize)>], &[_]) =
                    if is_p { (p, q) } else { (q, p) };
                if !absent[usize::from(!is_p)][n] || me[n].is_some() {
                    continue;
                }
                let Some((o, _, _)) = other[n] else { continue };
                let (mut sum, mut k) = ([0.0, 0.0], 0.0);
                for m in [n.wrapping_sub(1), n + 1] {
                    if let (Some(Some((a, _, _))), Some(Some((b, _, _)))) =
                        (me.get(m), other.get(m))
                    {
                        sum = [sum[0] + a[0] + o[0] - b[0], sum[1] + a[1] + o[1] - b[1]];
                        k += 1.0;
                    }
                }
                if k > 0.0 {
                    new.push((is_p, n, [sum[0] / k, sum[1] / k]));
                }
            }
        }
        if new.is_empty() {
            return filled;
        }
        for (is_p, n, x) in new {
            let me = if is_p { &mut *p } else { &mut *q };
            me[n] = Some((x, true, 0));
            filled.push((is_p, n));
        }
    }
}

/// A detection's centre re-estimated, to first order, with its track's pooled radius instead
/// of the prior radius it was fitted with (a far trunk hit by one or two beams has its centre
/// one prior radius beyond the bark, so a 2 cm thicker trunk puts it 2-3 cm short).
fn corrected(d: &Det, pooled: Option<f64>) -> Point {
    match pooled {
        Some(r) if !d.virt && d.prior > 0.0 => {
            let dr = r - d.prior;
            [d.pos[0] + dr * d.slope[0], d.pos[1] + dr * d.slope[1]]
        }
        _ => d.pos,
    }
}

/// Push every quantity computable from one scan's visible trees of a corridor.
fn sample_scan(
    pf: &[Option<(Point, bool)>],
    qf: &[Option<(Point, bool)>],
    [s2, s2_partial]: [f64; 2],
    acc: &mut [[Slot; SLOTS]],
    ell0: &mut Slot,
) {
    // Floors are proportional to the centre variance: a partly hidden trunk's is larger.
    let widen = s2_partial / s2;
    let len_floor = 2.0 * s2;
    let ang_floor = |l1: f64, l2: f64| s2 * (2.0 / (l1 * l1).max(1e-6) + 2.0 / (l2 * l2).max(1e-6));
    let hidden = |x: &[Option<(Point, bool)>], i: usize| x[i].is_some_and(|t| t.1);
    let p: Vec<Option<Point>> = pf.iter().map(|x| x.map(|t| t.0)).collect();
    let q: Vec<Option<Point>> = qf.iter().map(|x| x.map(|t| t.0)).collect();
    if let (Some(p0), Some(q0)) = (p[0], q[0]) {
        let partial = hidden(pf, 0) || hidden(qf, 0);
        let floor = if partial {
            len_floor * widen
        } else {
            len_floor
        };
        ell0.push(norm(sub(q0, p0)), floor, false, partial);
    }
    for n in 1..p.len() {
        let cell = &mut acc[n - 1];
        let (pa, pb, qa, qb) = (p[n - 1], p[n], q[n - 1], q[n]);
        let (hpa, hpb, hqa, hqb) = (
            hidden(pf, n - 1),
            hidden(pf, n),
            hidden(qf, n - 1),
            hidden(qf, n),
        );
        let (hp2, hq2) = if n >= 2 {
            (hidden(pf, n - 2), hidden(qf, n - 2))
        } else {
            (false, false)
        };
        let mut put = |slot: S, x: f64, floor: f64, is_angle: bool| {
            let partial = match slot {
                S::D1 => hpa || hpb,
                S::D2 => hqa || hqb,
                S::Ell => hpb || hqb,
                S::Delta => hpa || hqb,
                S::Gamma => hpa || hpb || hqb,
                S::Vartheta => hpb || hqa || hqb,
                S::Varsigma | S::IntQ => hpa || hqa || hqb,
                S::IntP => hpa || hpb || hqa,
                S::Alpha if n == 1 => hpa || hpb || hqa,
                S::Beta if n == 1 => hpa || hqa || hqb,
                S::Alpha => hp2 || hpa || hpb,
                S::Beta => hq2 || hqa || hqb,
            };
            let floor = if partial { floor * widen } else { floor };
            cell[slot as usize].push(x, floor, is_angle, partial);
        };
        if let (Some(a), Some(b)) = (pa, pb) {
            put(S::D1, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (qa, qb) {
            put(S::D2, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (pb, qb) {
            put(S::Ell, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (pa, qb) {
            put(S::Delta, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(pa), Some(pb), Some(qb)) = (pa, pb, qb) {
            let (u, v) = (sub(pa, pb), sub(qb, pb));
            put(S::Gamma, ccw(u, v), ang_floor(norm(u), norm(v)), true);
        }
        if let (Some(pb), Some(qa), Some(qb)) = (pb, qa, qb) {
            let (u, v) = (sub(pb, qb), sub(qa, qb));
            put(S::Vartheta, ccw(u, v), ang_floor(norm(u), norm(v)), true);
        }
        if let (Some(pa), Some(qa), Some(qb)) = (pa, qa, qb) {
            let (u, v) = (sub(qa, pa), sub(qb, pa));
            put(
                S::Varsigma,
                wrap_angle(ang(v) - ang(u)),
                ang_floor(norm(u), norm(v)),
                true,
            );
        }
        if let (Some(pa), Some(pb), Some(qa)) = (pa, pb, qa) {
            let (u, v) = (sub(qa, pa), sub(pb, pa));
            put(S::IntP, ccw(u, v), ang_floor(norm(u), norm(v)), true);
            if n == 1 {
                put(
                    S::Alpha,
                    wrap_angle(ang(v) - ang(u)),
                    ang_floor(norm(u), norm(v)),
                    true,
                );
            }
        }
        if let (Some(pa), Some(qa), Some(qb)) = (pa, qa, qb) {
            let (u, v) = (sub(qb, qa), sub(pa, qa));
            put(S::IntQ, ccw(u, v), ang_floor(norm(u), norm(v)), true);
            if n == 1 {
                let base = sub(qa, pa);
                put(
                    S::Beta,
                    wrap_angle(ang(u) - ang(base)),
                    ang_floor(norm(u), norm(base)),
                    true,
                );
            }
        }
        if n >= 2 {
            if let (Some(a), Some(b), Some(c)) = (p[n - 2], pa, pb) {
                let (u, v) = (sub(b, a), sub(c, b));
                put(
                    S::Alpha,
                    wrap_angle(ang(v) - ang(u)),
                    ang_floor(norm(u), norm(v)),
                    true,
                );
            }
            if let (Some(a), Some(b), Some(c)) = (q[n - 2], qa, qb) {
                let (u, v) = (sub(b, a), sub(c, b));
                put(
                    S::Beta,
                    wrap_angle(ang(v) - ang(u)),
                    ang_floor(norm(u), norm(v)),
                    true,
                );
            }
        }
    }
}

/// Measure a whole log: `(phase, view)` pairs in log order.
pub fn measure_log<'a, I>(
    rows: usize,
    trees_per_row: usize,
    settings: &MeasureSettings,
    records: I,
) -> Result<(MeasurementSet, MeasureSummary), Error>
where
    I: IntoIterator<Item = (NavPhase, Option<&'a CorridorView>)>,
{
    let mut m = Measurer::new(rows, trees_per_row, settings.clone())?;
    for (phase, view) in records {
        m.push(phase, view)?;
    }
    m.finish()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::grove::corridor_obs_exact;

    /// An entry tree seen only while turning, through turn poses with a 14 degree heading
    /// error: its mean pass-frame position is over a fifth of a spacing off along the row (a
    /// vineyard's was 0.7 m, over half a spacing, and went on the next rung), while
    /// `along_row` places it from its row's trees seen with it to a centimetre.
    #[test]
    fn an_entry_tree_is_placed_from_its_row_not_from_the_turn_poses() {
        let spacing = 1.2;
        // Travel along +x; left row at y = 1.2, right row at y = -1.2; sites x = k * spacing.
        let tree = |side: Side, k: usize| {
            let y = if side == Side::Left { 1.2 } else { -1.2 };
            [k as f64 * spacing, y]
        };
        let mut pass = Pass::new(0, false);
        // Tracks 0..6: left then right, sites 1..=3; track 6: the right row's entry tree, site 0.
        let mut sites = Vec::new();
        for side in [Side::Left, Side::Right] {
            for k in 1..=3 {
                sites.push((side, k));
            }
        }
        sites.push((Side::Right, 0));
        for &(side, _) in &sites {
            pass.tracks.push(Track {
                side,
                last: [0.0; 2],
                sum: [0.0; 2],
                first: [0.0; 2],
                hits: 0,
                virtual_hits: 0,
            });
        }
        let record = |pass: &mut Pass, turn: bool, truth: (f64, Point), est: (f64, Point)| {
            let mut scan = Vec::new();
            for (k, &(side, site)) in sites.iter().enumerate() {
                if !turn && k == 6 {
                    continue;
                }
                // Robot-frame detection from the true pose; pass frame from the estimated one.
                let w = tree(side, site);
                let d = rot(-truth.0, sub(w, truth.1));
                let t = &mut pass.tracks[k];
                let e = apply(est, d);
                t.sum = [t.sum[0] + e[0], t.sum[1] + e[1]];
                t.hits += 1;
                scan.push(Det::new(k, d, false, None));
            }
            if turn {
                pass.pre_scans.push(scan);
                pass.pre_poses.push(est);
            } else {
                pass.scans.push(scan);
                pass.poses.push(est);
            }
        };
        for i in 0..5 {
            let x = -1.0 + 0.1 * i as f64;
            record(&mut pass, true, (0.0, [x, 0.0]), (0.25, [x, 0.0]));
        }
        for i in 0..10 {
            let at = (0.0, [0.2 * i as f64, 0.0]);
            record(&mut pass, false, at, at);
        }
        let along = pass.along_row([1.0, 0.0]);
        let t = &pass.tracks[6];
        let naive = t.sum[0] / t.hits as f64;
        assert!(
            naive.abs() > 0.2 * spacing,
            "the turn poses must mislead: {naive}"
        );
        assert!(along[6].abs() < 0.01, "entry tree along {}", along[6]);
        for (k, &(side, site)) in sites.iter().enumerate().take(6) {
            assert!(
                (along[k] - tree(side, site)[0]).abs() < 1e-9,
                "track {k}: {}",
                along[k]
            );
        }
    }

    /// Small deterministic noise in [-1, 1).
    fn noise(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// Tree positions of a rows x trees grid (row spacing 6 m along x, tree spacing 4 m along y),
    /// optionally displaced.
    pub(crate) fn grid(rows: usize, trees: usize, displace: f64, seed: u64) -> Vec<Vec<Point>> {
        let mut s = seed;
        (0..rows)
            .map(|r| {
                (0..trees)
                    .map(|t| {
                        [
                            6.0 * r as f64 + displace * noise(&mut s),
                            4.0 * t as f64 + displace * noise(&mut s),
                        ]
                    })
                    .collect()
            })
            .collect()
    }

    /// A serpentine run: views every 0.1 m along each corridor's centre line.
    pub(crate) fn views(
        g: &[Vec<Point>],
        noise_m: f64,
        seed: u64,
        skip: &[usize],
        virt: &[(usize, usize)],
    ) -> Vec<(NavPhase, Option<CorridorView>)> {
        views_without(g, noise_m, seed, skip, virt, &[])
    }

    /// [`views`] of a grove whose sites `gone` (row, pos) hold no tree (and no virtual one).
    pub(crate) fn views_without(
        g: &[Vec<Point>],
        noise_m: f64,
        seed: u64,
        skip: &[usize],
        virt: &[(usize, usize)],
        gone: &[(usize, usize)],
    ) -> Vec<(NavPhase, Option<CorridorView>)> {
        let mut s = seed;
        let rows = g.len();
        let t = g[0].len();
        let mut out = Vec::new();
        for j in 0..rows - 1 {
            if skip.contains(&j) {
                continue;
            }
            let reversed = j % 2 == 1;
            let len = 4.0 * (t - 1) as f64;
            let steps = ((len + 4.0) / 0.1) as usize;
            for k in 0..=steps {
                let y = if reversed {
                    len + 2.0 - 0.1 * k as f64
                } else {
                    -2.0 + 0.1 * k as f64
                };
                let x = 6.0 * j as f64 + 3.0 + 0.1 * (0.3 * y).sin();
                let th = if reversed { -PI / 2.0 } else { PI / 2.0 } + 0.02 * (0.2 * y).cos();
                let mut trees = Vec::new();
                for row in [j, j + 1] {
                    for (tn, tp) in g[row].iter().enumerate() {
                        if gone.contains(&(row, tn)) {
                            continue;
                        }
                        let d = [tp[0] - x, tp[1] - y];
                        let r = rot(-th, d);
                        if r[0] > 0.05 && norm(r) < 20.0 {
                            trees.push(DetectedTree {
                                pos: [
                                    r[0] + noise_m * noise(&mut s),
                                    r[1] + noise_m * noise(&mut s),
                                ],
                                side: if r[1] > 0.0 { Side::Left } else { Side::Right },
                                virtual_tree: virt.contains(&(row, tn)),
                                trunk: None,
                            });
                        }
                    }
                }
                trees.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
                out.push((
                    NavPhase::Corridor { index: j, reversed },
                    Some(CorridorView {
                        stamp_s: out.len() as f64 * 0.1,
                        trees,
                        row_heading_rad: 0.0,
                        spacing_m: 4.0,
                    }),
                ));
            }
            out.push((NavPhase::Turn { from: j, to: j + 1 }, None));
        }
        out
    }

    fn run(
        g: &[Vec<Point>],
        v: &[(NavPhase, Option<CorridorView>)],
    ) -> Result<(MeasurementSet, MeasureSummary), Error> {
        measure_log(
            g.len(),
            g[0].len(),
            &MeasureSettings::default(),
            v.iter().map(|(p, v)| (*p, v.as_ref())),
        )
    }

    fn assert_close(set: &MeasurementSet, g: &[Vec<Point>], tol_len: f64, tol_ang: f64) {
        for (j, c) in set.corridors.iter().enumerate() {
            let exact = corridor_obs_exact(&g[j], &g[j + 1], 1.0, 1.0).unwrap();
            assert!(
                (c.ell0.mean - exact.ell0.mean).abs() < tol_len,
                "corridor {j} ell0: {} vs {}",
                c.ell0.mean,
                exact.ell0.mean
            );
            for (n, (a, b)) in c.cells.iter().zip(&exact.cells).enumerate() {
                let pairs = [
                    (a.alpha, b.alpha, tol_ang, "alpha"),
                    (a.beta, b.beta, tol_ang, "beta"),
                    (a.gamma, b.gamma, tol_ang, "gamma"),
                    (a.vartheta, b.vartheta, tol_ang, "vartheta"),
                    (a.varsigma, b.varsigma, tol_ang, "varsigma"),
                    (a.d1, b.d1, tol_len, "d1"),
                    (a.d2, b.d2, tol_len, "d2"),
                    (a.delta, b.delta, tol_len, "delta"),
                    (a.ell, b.ell, tol_len, "ell"),
                ];
                for (x, y, tol, name) in pairs {
                    assert!(
                        wrap_angle(x.mean - y.mean).abs() < tol,
                        "corridor {j} cell {} {name}: {} vs {}",
                        n + 1,
                        x.mean,
                        y.mean
                    );
                    assert!(x.var > 0.0 && x.var.is_finite());
                }
            }
        }
    }

    #[test]
    fn exact_views_give_exact_quantities_both_directions() {
        let g = grid(4, 6, 0.3, 7);
        let v = views(&g, 0.0, 1, &[], &[]);
        let (set, summary) = run(&g, &v).unwrap();
        assert_eq!(set.corridors.len(), 3);
        assert!(set.fictitious.is_empty());
        assert_close(&set, &g, 1e-9, 1e-9);
        for s in &summary.corridors {
            assert_eq!((s.trees_left_row, s.trees_right_row), (6, 6));
            assert_eq!(s.derived_turns, 0);
        }
    }

    #[test]
    fn noisy_views_average_towards_truth_with_floored_variances() {
        let g = grid(3, 8, 0.2, 3);
        let v = views(&g, 0.01, 5, &[], &[]);
        let (set, _) = run(&g, &v).unwrap();
        assert_close(&set, &g, 0.005, 0.003);
        let floor = 2.0 * 0.001f64.powi(2);
        for c in &set.corridors {
            for cell in &c.cells {
                assert!(cell.d1.var >= floor * (1.0 - 1e-12));
                assert!(cell.d1.n > 10);
            }
        }
    }

    /// Give every detection a trunk of true radius `r_true`: near ones (within `near` m) fit
    /// it exactly with high radius information and a centre independent of the prior, far ones
    /// use the prior radius 0.15 m, so their centres sit `r_true - 0.15` short along the
    /// bearing (as one-beam centres do).
    fn with_trunks(v: &mut [(NavPhase, Option<CorridorView>)], r_true: f64, near: f64) {
        for view in v.iter_mut().filter_map(|(_, v)| v.as_mut()) {
            for t in view.trees.iter_mut() {
                let len = norm(t.pos);
                let u = [t.pos[0] / len, t.pos[1] / len];
                let (radius, info, centre) = if len < near {
                    (r_true, 1e6, t.pos)
                } else {
                    let short = r_true - 0.15;
                    (
                        0.15,
                        0.0,
                        [t.pos[0] - short * u[0], t.pos[1] - short * u[1]],
                    )
                };
                t.pos = centre;
                t.trunk = Some(Trunk {
                    centre,
                    radius_m: radius,
                    radius_info: info,
                    prior_radius_m: 0.15,
                    // The echoes fix a near trunk's radius: its centre ignores the prior.
                    centre_per_radius: if len < near { [0.0, 0.0] } else { u },
                    beams: if len < near { 6 } else { 1 },
                    partial: false,
                });
            }
        }
    }

    #[test]
    fn pooled_trunk_radius_removes_the_prior_radius_bias() {
        let g = grid(3, 6, 0.2, 9);
        let mut v = views(&g, 0.0, 1, &[], &[]);
        with_trunks(&mut v, 0.18, 4.5);
        let (set, _) = run(&g, &v).unwrap();
        assert_close(&set, &g, 1e-9, 1e-9);
        // Without enough radius information the far centres stay 3 cm short and the
        // quantities are biased.
        let mut v = views(&g, 0.0, 1, &[], &[]);
        with_trunks(&mut v, 0.18, 0.0);
        let (set, _) = run(&g, &v).unwrap();
        let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
        let worst = set.corridors[0]
            .cells
            .iter()
            .zip(&exact.cells)
            .map(|(a, b)| (a.d1.mean - b.d1.mean).abs())
            .fold(0.0, f64::max);
        assert!(worst > 1e-3, "d1 error {worst}");
    }

    /// Mark tree `n` of the left row of corridor 0 partly hidden and 5 cm off in every view
    /// where `hide(robot-frame position)` holds.
    fn hide_tree(
        v: &mut [(NavPhase, Option<CorridorView>)],
        g: &[Vec<Point>],
        n: usize,
        hide: impl Fn(Point) -> bool,
    ) {
        for (k, view) in v.iter_mut().enumerate() {
            let (NavPhase::Corridor { index: 0, .. }, Some(view)) = (view.0, view.1.as_mut())
            else {
                continue;
            };
            let y = -2.0 + 0.1 * k as f64;
            for t in view.trees.iter_mut().filter(|t| t.side == Side::Left) {
                // Robot-frame position of the true tree n (see `views`).
                let x = 3.0 + 0.1 * (0.3 * y).sin();
                let th = PI / 2.0 + 0.02 * (0.2 * y).cos();
                let want = rot(-th, [g[0][n][0] - x, g[0][n][1] - y]);
                if norm(sub(t.pos, want)) < 1e-9 && hide(t.pos) {
                    t.pos[0] += 0.05;
                    t.trunk = Some(Trunk {
                        centre: t.pos,
                        radius_m: 0.15,
                        radius_info: 0.0,
                        prior_radius_m: 0.15,
                        centre_per_radius: [0.0, 0.0],
                        beams: 2,
                        partial: true,
                    });
                }
            }
        }
    }

    #[test]
    fn partly_hidden_trunks_are_used_only_when_nothing_else_sees_the_tree() {
        let g = grid(2, 6, 0.0, 1);
        // Hidden at the edge of the view (beside the robot) only: the clean views alone give
        // the truth.
        let mut v = views(&g, 0.0, 1, &[], &[]);
        hide_tree(&mut v, &g, 3, |p| p[0] < 1.0);
        let (set, _) = run(&g, &v).unwrap();
        assert_close(&set, &g, 1e-9, 1e-9);
        // Hidden in every view: its quantities are biased, and their variances say so.
        let mut v = views(&g, 0.0, 1, &[], &[]);
        hide_tree(&mut v, &g, 3, |_| true);
        let (set, _) = run(&g, &v).unwrap();
        let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
        let (m, x) = (&set.corridors[0].cells[2], &exact.cells[2]);
        assert!(
            (m.d1.mean - x.d1.mean).abs() > 0.01,
            "{} vs {}",
            m.d1.mean,
            x.d1.mean
        );
        assert!(
            m.d1.var >= 2.0 * 0.03f64.powi(2) * (1.0 - 1e-12),
            "var {}",
            m.d1.var
        );
        // Quantities without that tree keep the clean floor.
        assert!(set.corridors[0].cells[0].d1.var < 1e-4);
    }

    #[test]
    fn derived_turns_match_direct_ones() {
        // Keep only the nearest four trees of each scan (the paper's perception).
        let g = grid(3, 6, 0.3, 11);
        let mut v = views(&g, 0.0, 1, &[], &[]);
        for (_, view) in v.iter_mut() {
            if let Some(view) = view {
                for side in [Side::Left, Side::Right] {
                    let mut k = 0;
                    view.trees.retain(|t| {
                        if t.side != side {
                            return true;
                        }
                        k += 1;
                        k <= 2
                    });
                }
            }
        }
        let (set, summary) = run(&g, &v).unwrap();
        assert!(summary.corridors.iter().all(|s| s.derived_turns > 0));
        assert_close(&set, &g, 1e-9, 1e-9);
    }

    #[test]
    fn never_traversed_corridor_is_named() {
        let g = grid(4, 5, 0.0, 1);
        let v = views(&g, 0.0, 1, &[1], &[]);
        assert_eq!(
            run(&g, &v).unwrap_err(),
            Error::CorridorNotTraversed { corridor: 1 }
        );
    }

    #[test]
    fn welford_mean_and_s2_match_a_two_pass_computation() {
        let mut state = 42;
        // Large offset, small spread: where a naive sum of squares loses digits.
        let xs: Vec<f64> = (0..500).map(|_| 1e4 + 0.01 * noise(&mut state)).collect();
        let mut acc = Acc::default();
        for &x in &xs {
            acc.push(x, 0.0, false);
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let s2 = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        assert_eq!(acc.n, 500);
        assert!((acc.mean - mean).abs() < 1e-10, "{} vs {mean}", acc.mean);
        let s2_welford = acc.m2 / (n - 1.0);
        assert!((s2_welford - s2).abs() < 1e-9 * s2, "{s2_welford} vs {s2}");
        // Angles across +-pi are unwrapped against the running mean.
        let mut acc = Acc::default();
        let angles = [PI - 0.01, -PI + 0.01, PI - 0.02, -PI + 0.02];
        for a in angles {
            acc.push(a, 0.0, true);
        }
        let o = acc.obs().unwrap();
        assert!(wrap_angle(o.mean - PI).abs() < 1e-12, "{}", o.mean);
        let unwrapped = [PI - 0.01, PI + 0.01, PI - 0.02, PI + 0.02];
        let m = unwrapped.iter().sum::<f64>() / 4.0;
        let s2 = unwrapped.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 3.0;
        assert!(
            (acc.m2 / 3.0 - s2).abs() < 1e-15,
            "{} vs {s2}",
            acc.m2 / 3.0
        );
    }

    #[test]
    fn every_corridor_never_traversed_is_named_at_once() {
        let g = grid(7, 5, 0.0, 1);
        let v = views(&g, 0.0, 1, &[1, 3, 4, 5], &[]);
        let e = run(&g, &v).unwrap_err();
        assert_eq!(e.to_string(), "corridors 1, 3-5 were never traversed");
        // The last corridors only: perhaps the corners file's rows are too many.
        let v = views(&g, 0.0, 1, &[5], &[]);
        let e = run(&g, &v).unwrap_err().to_string();
        assert!(
            e.starts_with("corridor 5 was never traversed (the log ends after corridor 4: if the grove has 6 rows, not 7"),
            "{e}"
        );
    }

    #[test]
    fn empty_log_and_bad_corridor_are_errors() {
        let g = grid(3, 5, 0.0, 1);
        assert_eq!(run(&g, &[]).unwrap_err(), Error::NoCorridorScans);
        let bad = vec![(
            NavPhase::Corridor {
                index: 5,
                reversed: false,
            },
            None,
        )];
        assert!(matches!(
            run(&g, &bad).unwrap_err(),
            Error::CorridorOutOfRange { corridor: 5, .. }
        ));
        assert!(Measurer::new(1, 5, MeasureSettings::default()).is_err());
    }

    #[test]
    fn a_complete_log_without_trees_says_so() {
        // Both corridors driven, perception never made out the rows: not an empty log.
        let g = grid(3, 5, 0.0, 1);
        let blind: Vec<_> = (0..2)
            .flat_map(|index| {
                (0..10).map(move |_| {
                    (
                        NavPhase::Corridor {
                            index,
                            reversed: false,
                        },
                        None,
                    )
                })
            })
            .collect();
        let e = run(&g, &blind).unwrap_err();
        assert_eq!(e, Error::NoTreesDetected { scans: 20 });
        let text = e.to_string();
        assert!(
            text.contains("20 scans taken inside a corridor") && !text.contains("truncated"),
            "{text}"
        );
    }

    #[test]
    fn missing_trees_at_row_ends_and_in_runs_become_fictitious_sites() {
        // Ends of interior rows (entry and exit of both directions), and a run of two.
        let g = grid(4, 7, 0.1, 5);
        let gone = [(1, 0), (2, 6), (1, 3), (1, 4)];
        let v = views_without(&g, 0.0, 1, &[], &[], &gone);
        let (set, summary) = run(&g, &v).unwrap();
        let mut want: Vec<TreeId> = gone.iter().map(|&(row, pos)| TreeId { row, pos }).collect();
        want.sort();
        let mut got = set.fictitious.clone();
        got.sort();
        assert_eq!(got, want);
        // The real trees are indexed right: cells without a missing tree are exact.
        let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
        let c = &set.corridors[0];
        for n in [2, 6] {
            let (a, b) = (&c.cells[n - 1], &exact.cells[n - 1]);
            assert!((a.d1.mean - b.d1.mean).abs() < 1e-9, "cell {n}");
            assert!((a.gamma.mean - b.gamma.mean).abs() < 1e-9, "cell {n}");
        }
        let exact = corridor_obs_exact(&g[2], &g[3], 1.0, 1.0).unwrap();
        for (a, b) in set.corridors[2].cells.iter().zip(&exact.cells).take(5) {
            assert!((a.ell.mean - b.ell.mean).abs() < 1e-9);
        }
        assert!(summary.corridors.iter().all(|s| s.passes == 1));
    }

    #[test]
    fn a_missing_corner_tree_is_not_fictitious() {
        let g = grid(3, 5, 0.0, 1);
        let v = views_without(&g, 0.0, 1, &[], &[], &[(0, 4)]);
        let (set, _) = run(&g, &v).unwrap();
        assert!(set.fictitious.is_empty(), "{:?}", set.fictitious);
    }

    #[test]
    fn virtual_trees_become_fictitious_sites() {
        let g = grid(3, 6, 0.1, 1);
        let v = views(&g, 0.0, 1, &[], &[(1, 3), (2, 2)]);
        let (set, _) = run(&g, &v).unwrap();
        assert_eq!(
            set.fictitious,
            vec![TreeId { row: 1, pos: 3 }, TreeId { row: 2, pos: 2 }]
        );
        // Their (virtual) positions still give the cells' quantities.
        assert_close(&set, &g, 1e-9, 1e-9);
    }
}
