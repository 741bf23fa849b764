//! The simulation loop: LiDAR -> perception -> controller -> unicycle, through every corridor
//! in a serpentine (corridor 0 up, 1 down, ...), with end-of-row turns around a pivot tree.
//!
//! Navigation (what the robot knows: the scans, its commands and wheel odometry, the number of
//! corridors and the nominal spacings):
//! - **Corridor**: the Section 3.2 law on the perception's row lines. The robot keeps the
//!   farthest tree seen ahead on the side it will turn to (right after an up corridor, left
//!   after a down one), carried between scans by odometry and refreshed by fully seen trunk
//!   detections. When that tree comes abeam, no farther one has appeared and no real tree of
//!   the other row lies more than half a spacing ahead (a gap of missing trees in the pivot
//!   row, or its missing end tree, is not the row's end), the row has ended and it becomes the
//!   pivot. When the pivot is less than half a spacing ahead and the other row's farthest tree
//!   stands one rung beyond it, the pivot moves to the empty site across from that tree on the
//!   pivot row's line (a missing end tree is turned around where it would stand).
//! - **Turn**: a virtual circular corridor of radius half the measured corridor width around
//!   the pivot: lateral error `|pivot| - R` (sign by side), heading error against the circle's
//!   tangent, the same law plus the curvature feed-forward `+-v / R`. The turn ends when the
//!   odometric heading is opposite to the corridor's direction (averaged, in the odometry
//!   frame, over the scans that saw three trees ahead on each side); the robot then follows
//!   the next corridor. Near a row end, with fewer than two trees ahead on a side, the heading
//!   error is taken from that odometric corridor direction too (the local lines are poor).
//!
//! Termination: every corridor traversed (`Completed`), a trunk touched (`Collided`), no row
//! seen for `lost_timeout_s`, standing still for twice that, or a turn lasting three times its
//! expected duration (`Lost`),
//! or the simulated-time bound (`TimedOut`).

use super::lidar::{self, LidarSettings};
use super::realism::{Realism, Tilt};
use super::robot::{ControllerSettings, OdometrySettings, Pose, control};
use super::world::{Circle, ClutterSettings, World};
use super::{Error, grove_gen::validate_grove};
use crate::grove::{Grove, Point, TreeId};
use crate::perception::{
    CorridorView, LogRecord, NavPhase, Perception, PerceptionSettings, RowLines, Side,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::ops::ControlFlow;

/// Everything a run needs besides the grove and the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimSettings {
    /// The scanner. Default: MobileSim's SICK LMS-200.
    pub lidar: LidarSettings,
    /// Controller gains and robot limits.
    pub controller: ControllerSettings,
    /// Wheel odometry error.
    pub odometry: OdometrySettings,
    /// Clutter along the rows. Default none.
    pub clutter: ClutterSettings,
    /// Error sources of a real grove (trunk shapes, lean, slope, suckers, weeds, mixed
    /// pixels, wheel slip, GNSS-surveyed corners). Default [`Realism::none`].
    #[serde(default)]
    pub realism: Realism,
    /// Perception settings; `None` (default): [`PerceptionSettings::for_layout`] with the
    /// grove's nominal spacings and mean trunk radius ([`nominal_layout`]).
    pub perception: Option<PerceptionSettings>,
    /// The robot starts this far before the first rung of corridor 0, metres. Default 2.
    pub start_offset_m: f64,
    /// Give up after this long without seeing the rows, seconds. Default 3.
    pub lost_timeout_s: f64,
    /// Simulated-time bound, seconds; `None` (default): three times the serpentine's length
    /// at v_max plus 60 s.
    pub max_time_s: Option<f64>,
}

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings {
            lidar: LidarSettings::default(),
            controller: ControllerSettings::default(),
            odometry: OdometrySettings::default(),
            clutter: ClutterSettings::default(),
            realism: Realism::none(),
            perception: None,
            start_offset_m: 2.0,
            lost_timeout_s: 3.0,
            max_time_s: None,
        }
    }
}

impl SimSettings {
    /// Check every setting.
    pub fn validate(&self) -> Result<(), Error> {
        self.lidar.validate()?;
        self.controller.validate()?;
        self.clutter.validate()?;
        self.realism.validate()?;
        if let Some(p) = &self.perception {
            p.validate()?;
        }
        let bad = |what: &'static str, why: String| Err(Error::InvalidSettings { what, why });
        for (what, v) in [
            (
                "odometry.distance_fraction",
                self.odometry.distance_fraction,
            ),
            (
                "odometry.rotation_fraction",
                self.odometry.rotation_fraction,
            ),
        ] {
            if !(v.is_finite() && (0.0..0.5).contains(&v)) {
                return bad(what, format!("{v}: must be in [0, 0.5)"));
            }
        }
        if !(self.start_offset_m.is_finite() && self.start_offset_m >= 0.0) {
            return bad(
                "start_offset_m",
                format!("{}: must be >= 0", self.start_offset_m),
            );
        }
        if !(self.lost_timeout_s.is_finite() && self.lost_timeout_s > 0.0) {
            return bad(
                "lost_timeout_s",
                format!("{}: must be positive", self.lost_timeout_s),
            );
        }
        if let Some(t) = self.max_time_s
            && !(t.is_finite() && t > 0.0)
        {
            return bad("max_time_s", format!("{t}: must be positive"));
        }
        Ok(())
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum RunStatus {
    /// Every corridor was traversed.
    Completed,
    /// The robot body touched a trunk.
    Collided {
        /// When, seconds.
        at_s: f64,
        /// The trunk's grid site.
        tree: Option<TreeId>,
    },
    /// The robot lost the rows (or a turn did not finish).
    Lost {
        /// When, seconds.
        at_s: f64,
        /// What the robot was doing.
        phase: NavPhase,
    },
    /// The simulated-time bound was reached.
    TimedOut {
        /// The bound, seconds.
        at_s: f64,
    },
    /// The observer stopped the run.
    Aborted {
        /// When, seconds.
        at_s: f64,
    },
}

impl std::fmt::Display for RunStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Completed => write!(f, "completed"),
            Self::Collided { at_s, tree } => match tree {
                Some(t) => write!(
                    f,
                    "collided with the trunk of row {} tree {} at {at_s:.1} s",
                    t.row, t.pos
                ),
                None => write!(f, "collided with a trunk at {at_s:.1} s"),
            },
            Self::Lost { at_s, phase } => match phase {
                NavPhase::Corridor { index, .. } => {
                    write!(f, "lost the rows in corridor {index} at {at_s:.1} s")
                }
                NavPhase::Turn { from, to } => write!(
                    f,
                    "did not finish the turn from corridor {from} to {to} at {at_s:.1} s"
                ),
            },
            Self::TimedOut { at_s } => write!(f, "timed out at {at_s:.1} s"),
            Self::Aborted { at_s } => write!(f, "aborted by the observer at {at_s:.1} s"),
        }
    }
}

/// Summary of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// How the run ended.
    pub status: RunStatus,
    /// Corridors followed to their end.
    pub corridors_traversed: usize,
    /// Corridors of the grove (rows - 1).
    pub corridors: usize,
    /// Scans taken.
    pub scans: usize,
    /// Simulated time, seconds.
    pub duration_s: f64,
    /// Distance driven, metres.
    pub distance_m: f64,
    /// Smallest distance between the robot body and a trunk surface, metres.
    pub min_clearance_m: f64,
    /// Largest distance from the true corridor centre line while following a corridor
    /// (between its first and last rung), metres.
    pub max_lateral_error_m: f64,
    /// RMS of that distance, metres.
    pub rms_lateral_error_m: f64,
    /// Scans in corridors whose view held at least one virtual tree.
    pub scans_with_virtual_trees: usize,
}

/// A run's output kept in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// The scan log (what the robot records).
    pub records: Vec<LogRecord>,
    /// True pose at each scan.
    pub truth_poses: Vec<Pose>,
    /// The robot's dead-reckoned wheel-odometry pose at each scan.
    pub odometry: Vec<Pose>,
    /// The clutter placed in the world (truth).
    pub clutter: Vec<Circle>,
    /// Summary.
    pub report: RunReport,
}

/// Where a streaming run sends each scan.
pub trait RunSink {
    /// One scan: the record, the true pose and the odometry pose. Return `false` to stop.
    fn record(&mut self, record: LogRecord, truth: Pose, odometry: Pose) -> bool;
}

/// Progress of a run, given to the observer about once a simulated second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Corridors traversed so far.
    pub corridors_traversed: usize,
    /// Corridors in the grove.
    pub corridors: usize,
    /// Scans so far.
    pub scans: usize,
}

struct Collect {
    records: Vec<LogRecord>,
    truth: Vec<Pose>,
    odo: Vec<Pose>,
}

impl RunSink for Collect {
    fn record(&mut self, record: LogRecord, truth: Pose, odometry: Pose) -> bool {
        self.records.push(record);
        self.truth.push(truth);
        self.odo.push(odometry);
        true
    }
}

/// Nominal layout of a grove as the robot would be told it: mean row spacing, mean tree
/// spacing and mean trunk radius.
pub fn nominal_layout(grove: &Grove) -> (f64, f64, f64) {
    let t = grove.trees_per_row;
    let at = |r: usize, p: usize| grove.trees[r * t + p].pos;
    use crate::geometry::dist;
    let (mut rs, mut nr) = (0.0, 0);
    let (mut ts, mut nt) = (0.0, 0);
    for r in 0..grove.rows {
        for p in 0..t {
            if r + 1 < grove.rows {
                rs += dist(at(r, p), at(r + 1, p));
                nr += 1;
            }
            if p + 1 < t {
                ts += dist(at(r, p), at(r, p + 1));
                nt += 1;
            }
        }
    }
    let present: Vec<f64> = grove
        .trees
        .iter()
        .filter(|t| !t.missing)
        .map(|t| t.radius_m)
        .collect();
    let radius = present.iter().sum::<f64>() / present.len().max(1) as f64;
    (rs / nr.max(1) as f64, ts / nt.max(1) as f64, radius)
}

/// Simulate a run through every corridor of `grove`, keeping everything in memory.
pub fn simulate(grove: &Grove, settings: &SimSettings, seed: u64) -> Result<SimRun, Error> {
    let mut sink = Collect {
        records: Vec::new(),
        truth: Vec::new(),
        odo: Vec::new(),
    };
    let (report, clutter) = simulate_into(grove, settings, seed, &mut sink, &mut |_| true)?;
    Ok(SimRun {
        records: sink.records,
        truth_poses: sink.truth,
        odometry: sink.odo,
        clutter,
        report,
    })
}

enum Mode {
    Corridor {
        index: usize,
        reversed: bool,
    },
    Turn {
        from: usize,
        to: usize,
        /// +1: left turn (pivot on the left), -1: right turn.
        dir: f64,
        radius: f64,
        turned: f64,
        /// Odometric heading that ends the turn (opposite to the corridor left), if known.
        target: Option<f64>,
        elapsed: f64,
        expected: f64,
    },
}

/// Distance from `p` to the centre line of corridor `j` when `p` projects inside it.
fn centre_line_error(grove: &Grove, j: usize, p: Point) -> Option<f64> {
    let t = grove.trees_per_row;
    let mid = |n: usize| {
        let a = grove.trees[j * t + n].pos;
        let b = grove.trees[(j + 1) * t + n].pos;
        [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
    };
    let mut best: Option<f64> = None;
    for n in 0..t - 1 {
        let (a, b) = (mid(n), mid(n + 1));
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        if len2 <= 0.0 {
            continue;
        }
        let s = ((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2;
        if (0.0..=1.0).contains(&s) {
            let e = (p[0] - a[0] - s * d[0]).hypot(p[1] - a[1] - s * d[1]);
            if best.is_none_or(|b| e < b) {
                best = Some(e);
            }
        }
    }
    best
}

/// Motion over `dt` at `(v, w)` in the robot frame: `(dx, dy, dtheta)`.
fn arc(v: f64, w: f64, dt: f64) -> (f64, f64, f64) {
    let th = w * dt;
    if th.abs() < 1e-9 {
        (v * dt, 0.0, th)
    } else {
        (v / w * th.sin(), v / w * (1.0 - th.cos()), th)
    }
}

/// Express a world-fixed point, given in the old robot frame, in the frame after `motion`.
fn carry(p: Point, (dx, dy, th): (f64, f64, f64)) -> Point {
    crate::geometry::Rigid::new(th, [dx, dy]).to_local(p)
}

/// Simulate a run, streaming every scan to `sink`; `observer` sees progress and may stop the
/// run by returning `false`. Returns the report and the clutter placed.
pub fn simulate_into(
    grove: &Grove,
    settings: &SimSettings,
    seed: u64,
    sink: &mut dyn RunSink,
    observer: &mut dyn FnMut(&Progress) -> bool,
) -> Result<(RunReport, Vec<Circle>), Error> {
    validate_grove(grove)?;
    settings.validate()?;
    let mut run = Run::new(grove, settings, seed)?;
    let clutter: Vec<Circle> = run
        .world
        .circles()
        .iter()
        .filter(|c| !c.trunk)
        .copied()
        .collect();
    let status = loop {
        if let ControlFlow::Break(status) = run.tick(sink, observer)? {
            break status;
        }
    };
    Ok((run.report(status), clutter))
}

/// A run in progress: the course (fixed), the robot's senses and state, and the tallies.
struct Run<'a> {
    grove: &'a Grove,
    settings: &'a SimSettings,
    world: World,
    perception: Perception,
    rng: ChaCha8Rng,
    tilt: Tilt,
    /// Whether any realism source is on (scans then go through the tilt and realism model).
    realistic: bool,
    /// Scan period, seconds.
    dt: f64,
    corridors: usize,
    /// Nominal row and tree spacings, metres.
    row_m: f64,
    tree_m: f64,
    /// Simulated-time bound, seconds.
    max_time: f64,
    /// True pose `[x, y, heading]`.
    pose: [f64; 3],
    /// Dead-reckoned wheel-odometry pose.
    odo: [f64; 3],
    mode: Mode,
    /// Speed after the acceleration limits, m/s.
    v_now: f64,
    time: f64,
    ticks: u64,
    lost_for: f64,
    stalled_for: f64,
    /// Sums of the sine and cosine of the corridor's odometric direction, and their count.
    corridor_dir: (f64, f64, usize),
    /// The tree (or empty end site) to turn around, in the robot frame.
    pivot: Option<Point>,
    /// Sum and count of the measured corridor widths in this corridor.
    width_sum: (f64, usize),
    next_progress: f64,
    tally: Tally,
}

/// What the report counts.
struct Tally {
    scans: usize,
    distance: f64,
    traversed: usize,
    min_clear: f64,
    max_lat: f64,
    lat2: f64,
    nlat: usize,
    virtual_scans: usize,
}

/// A tick's decision.
struct Command {
    v: f64,
    w: f64,
    /// A real tree of the other row lies more than half a spacing ahead: the pivot row's
    /// apparent end is a gap.
    other_row_continues: bool,
}

impl<'a> Run<'a> {
    /// Set the world up and put the robot on corridor 0's centre line, `start_offset_m`
    /// before its first rung.
    fn new(grove: &'a Grove, settings: &'a SimSettings, seed: u64) -> Result<Self, Error> {
        let (row_m, tree_m, radius_m) = nominal_layout(grove);
        let psettings = settings
            .perception
            .clone()
            .unwrap_or_else(|| PerceptionSettings::for_layout(row_m, tree_m, radius_m));
        let perception = Perception::new(psettings)?;
        let world = World::with_realism(grove, &settings.clutter, &settings.realism, seed)?;
        let corridors = grove.rows - 1;
        let t = grove.trees_per_row;
        let row_len = (0..grove.rows)
            .map(|r| {
                let (a, b) = (grove.trees[r * t].pos, grove.trees[r * t + t - 1].pos);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(0.0, f64::max);
        let path_len = corridors as f64 * (row_len + PI * row_m / 2.0) + settings.start_offset_m;
        let max_time = settings
            .max_time_s
            .unwrap_or(3.0 * path_len / settings.controller.v_max_mps + 60.0);
        let mid = |n: usize| {
            let (a, b) = (grove.trees[n].pos, grove.trees[t + n].pos);
            [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
        };
        let (m0, m1) = (mid(0), mid(1));
        let heading0 = (m1[1] - m0[1]).atan2(m1[0] - m0[0]);
        let pose = [
            m0[0] - settings.start_offset_m * heading0.cos(),
            m0[1] - settings.start_offset_m * heading0.sin(),
            heading0,
        ];
        Ok(Run {
            grove,
            settings,
            world,
            perception,
            rng: ChaCha8Rng::seed_from_u64(seed),
            tilt: Tilt::default(),
            realistic: !settings.realism.is_none(),
            dt: 1.0 / settings.lidar.rate_hz,
            corridors,
            row_m,
            tree_m,
            max_time,
            pose,
            odo: pose,
            mode: Mode::Corridor {
                index: 0,
                reversed: false,
            },
            v_now: 0.0,
            time: 0.0,
            ticks: 0,
            lost_for: 0.0,
            stalled_for: 0.0,
            corridor_dir: (0.0, 0.0, 0),
            pivot: None,
            width_sum: (0.0, 0),
            next_progress: 0.0,
            tally: Tally {
                scans: 0,
                distance: 0.0,
                traversed: 0,
                min_clear: f64::INFINITY,
                max_lat: 0.0,
                lat2: 0.0,
                nlat: 0,
                virtual_scans: 0,
            },
        })
    }

    /// One scan period: check the truth, sense, decide, act, then update the robot's
    /// bookkeeping. `Break` ends the run with its status.
    fn tick(
        &mut self,
        sink: &mut dyn RunSink,
        observer: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<ControlFlow<RunStatus>, Error> {
        if let ControlFlow::Break(status) = self.truth_checks(observer) {
            return Ok(ControlFlow::Break(status));
        }
        let phase = match self.mode {
            Mode::Corridor { index, reversed } => NavPhase::Corridor { index, reversed },
            Mode::Turn { from, to, .. } => NavPhase::Turn { from, to },
        };
        let Some(view) = self.sense(phase, sink)? else {
            return Ok(ControlFlow::Break(RunStatus::Aborted { at_s: self.time }));
        };
        let cmd = match self.decide(view, phase) {
            ControlFlow::Continue(cmd) => cmd,
            ControlFlow::Break(status) => return Ok(ControlFlow::Break(status)),
        };
        let odo_motion = match self.act(&cmd, phase) {
            ControlFlow::Continue(m) => m,
            ControlFlow::Break(status) => return Ok(ControlFlow::Break(status)),
        };
        self.carry_pivot(odo_motion);
        Ok(self.advance(odo_motion, cmd.other_row_continues))
    }

    /// Truth checks at the current pose (collision, lateral error, time bound) and the
    /// observer's progress call.
    fn truth_checks(
        &mut self,
        observer: &mut dyn FnMut(&Progress) -> bool,
    ) -> ControlFlow<RunStatus> {
        let (time, grove) = (self.time, self.grove);
        let p = [self.pose[0], self.pose[1]];
        if let Some(c) = self.world.clearance(p, 2.0 * self.row_m.max(self.tree_m)) {
            let clear = c - self.settings.controller.body_radius_m;
            self.tally.min_clear = self.tally.min_clear.min(clear);
            if clear < 0.0 {
                let tree = grove
                    .trees
                    .iter()
                    .filter(|tr| !tr.missing)
                    .min_by(|a, b| {
                        let da = (a.pos[0] - p[0]).hypot(a.pos[1] - p[1]);
                        let db = (b.pos[0] - p[0]).hypot(b.pos[1] - p[1]);
                        da.total_cmp(&db)
                    })
                    .map(|tr| tr.id);
                return ControlFlow::Break(RunStatus::Collided { at_s: time, tree });
            }
        }
        if let Mode::Corridor { index, .. } = self.mode
            && let Some(e) = centre_line_error(grove, index, p)
        {
            self.tally.max_lat = self.tally.max_lat.max(e);
            self.tally.lat2 += e * e;
            self.tally.nlat += 1;
        }
        if time > self.max_time {
            return ControlFlow::Break(RunStatus::TimedOut { at_s: time });
        }
        if time >= self.next_progress {
            self.next_progress += 1.0;
            let prog = Progress {
                sim_time_s: time,
                corridors_traversed: self.tally.traversed,
                corridors: self.corridors,
                scans: self.tally.scans,
            };
            if !observer(&prog) {
                return ControlFlow::Break(RunStatus::Aborted { at_s: time });
            }
        }
        ControlFlow::Continue(())
    }

    /// Scan, hand the record to the perception and to `sink`. `None` when the sink stops the
    /// run; otherwise the perception's corridor view (if it has one).
    fn sense(
        &mut self,
        phase: NavPhase,
        sink: &mut dyn RunSink,
    ) -> Result<Option<Option<CorridorView>>, Error> {
        let (settings, time, pose) = (self.settings, self.time, self.pose);
        let scan = if self.realistic {
            self.tilt.set_heading(&settings.realism, pose[2]);
            self.tilt.step(&settings.realism, self.dt, &mut self.rng);
            lidar::scan_realistic(
                &settings.lidar,
                &self.world,
                pose,
                time,
                &self.tilt,
                &settings.realism,
                &mut self.rng,
            )
        } else {
            lidar::scan(&settings.lidar, &self.world, pose, time, &mut self.rng)
        };
        let record = LogRecord { scan, phase };
        let view = self.perception.process_record(&record)?;
        let truth = Pose {
            stamp_s: time,
            x_m: pose[0],
            y_m: pose[1],
            heading_rad: pose[2],
        };
        let odo_pose = Pose {
            stamp_s: time,
            x_m: self.odo[0],
            y_m: self.odo[1],
            heading_rad: self.odo[2],
        };
        self.tally.scans += 1;
        Ok(sink.record(record, truth, odo_pose).then_some(view))
    }

    /// The command of this tick: the corridor law on the row lines, or the turn around the
    /// pivot.
    fn decide(
        &mut self,
        view: Option<CorridorView>,
        phase: NavPhase,
    ) -> ControlFlow<RunStatus, Command> {
        match self.mode {
            Mode::Corridor { .. } => self.follow_corridor(view, phase),
            Mode::Turn { .. } => self.follow_turn(phase),
        }
    }

    /// The turn: the corridor law on a virtual circular corridor around the pivot, plus the
    /// curvature feed-forward. A turn lasting three times its expected duration is lost.
    fn follow_turn(&mut self, phase: NavPhase) -> ControlFlow<RunStatus, Command> {
        let lost = RunStatus::Lost {
            at_s: self.time,
            phase,
        };
        let Mode::Turn {
            dir,
            radius,
            elapsed,
            expected,
            ..
        } = &mut self.mode
        else {
            return ControlFlow::Break(lost);
        };
        let ctl = &self.settings.controller;
        *elapsed += self.dt;
        if *elapsed > 3.0 * *expected {
            return ControlFlow::Break(lost);
        }
        let Some(pv) = self.pivot else {
            return ControlFlow::Break(lost);
        };
        let rho = pv[0].hypot(pv[1]);
        let (x_err, tangent) = if *dir < 0.0 {
            (rho - *radius, [-pv[1] / rho, pv[0] / rho])
        } else {
            (*radius - rho, [pv[1] / rho, -pv[0] / rho])
        };
        let phi = -tangent[1].atan2(tangent[0]);
        let v_cap = 0.8 * ctl.w_max_radps * *radius;
        let (v, w) = control(ctl, x_err, phi, v_cap);
        ControlFlow::Continue(Command {
            v,
            w: (w + *dir * v / *radius).clamp(-ctl.w_max_radps, ctl.w_max_radps),
            other_row_continues: false,
        })
    }

    /// The corridor law on the perception's row lines; without them the robot slows down
    /// and, after `lost_timeout_s`, is lost.
    fn follow_corridor(
        &mut self,
        view: Option<CorridorView>,
        phase: NavPhase,
    ) -> ControlFlow<RunStatus, Command> {
        let reversed = matches!(self.mode, Mode::Corridor { reversed: true, .. });
        let pivot_side = if reversed { Side::Left } else { Side::Right };
        let (Some(view), Some(lines)) = (view, self.perception.rows()) else {
            self.lost_for += self.dt;
            if self.lost_for > self.settings.lost_timeout_s {
                return ControlFlow::Break(RunStatus::Lost {
                    at_s: self.time,
                    phase,
                });
            }
            return ControlFlow::Continue(Command {
                v: self.v_now * 0.5,
                w: 0.0,
                other_row_continues: false,
            });
        };
        self.lost_for = 0.0;
        if view.trees.iter().any(|tr| tr.virtual_tree) {
            self.tally.virtual_scans += 1;
        }
        // Corridor direction in the odometry frame, from scans that see at least three trees
        // ahead on each side.
        let ahead = |side: Side| {
            view.trees
                .iter()
                .filter(|tr| tr.side == side && !tr.virtual_tree && tr.pos[0] > 0.0)
                .count()
        };
        let (l_ahead, r_ahead) = (ahead(Side::Left), ahead(Side::Right));
        let odo = self.odo;
        let dir = &mut self.corridor_dir;
        if l_ahead >= 3 && r_ahead >= 3 {
            let th = odo[2] + lines.heading_rad;
            dir.0 += th.sin();
            dir.1 += th.cos();
            dir.2 += 1;
        }
        // Near the row end (fewer than two trees ahead on a side) the local lines are poor:
        // hold the corridor direction by odometry.
        let phi = if (l_ahead >= 2 && r_ahead >= 2) || dir.2 == 0 {
            lines.heading_error_rad()
        } else {
            crate::geometry::wrap_angle(odo[2] - dir.0.atan2(dir.1))
        };
        self.width_sum.0 += lines.width_m();
        self.width_sum.1 += 1;
        let spacing = view.spacing_m;
        // A gap in the pivot row (missing trees) is not its end while the other row goes on
        // ahead.
        let other_row_continues = view
            .trees
            .iter()
            .any(|tr| tr.side != pivot_side && !tr.virtual_tree && tr.pos[0] > 0.5 * spacing);
        self.update_pivot(&view, &lines, pivot_side);
        let (v, w) = control(
            &self.settings.controller,
            lines.lateral_error_m(),
            phi,
            f64::MAX,
        );
        ControlFlow::Continue(Command {
            v,
            w,
            other_row_continues,
        })
    }

    /// Keep the farthest tree seen on the pivot side as the pivot; move it to the empty site
    /// across from the other row's farthest tree when the pivot row's end tree is missing.
    fn update_pivot(&mut self, view: &CorridorView, lines: &RowLines, pivot_side: Side) {
        let spacing = view.spacing_m;
        let farthest = view
            .trees
            .iter()
            .filter(|tr| tr.side == pivot_side && !tr.virtual_tree)
            .max_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        match (self.pivot, farthest) {
            (None, Some(f)) => self.pivot = Some(f.pos),
            (Some(pv), Some(f)) if f.pos[0] > pv[0] + 0.5 * spacing => self.pivot = Some(f.pos),
            _ => {}
        }
        // The pivot row's end tree is missing while the other row's is seen: pivot on the
        // empty site (the other row's farthest tree carried across the corridor onto the
        // pivot row's line), not on the last tree a spacing behind.
        let other_far = view
            .trees
            .iter()
            .filter(|tr| tr.side != pivot_side && !tr.virtual_tree)
            .max_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        if let (Some(pv), Some(o)) = (self.pivot, other_far)
            && pv[0] <= 0.5 * spacing
            && o.pos[0] > pv[0] + 0.5 * spacing
            && o.pos[0] < pv[0] + 1.5 * spacing
        {
            let h = lines.heading_rad;
            let (u, nrm) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
            let along = o.pos[0] * u[0] + o.pos[1] * u[1];
            let offset = match pivot_side {
                Side::Left => lines.left_offset_m,
                Side::Right => lines.right_offset_m,
            };
            self.pivot = Some([
                along * u[0] + offset * nrm[0],
                along * u[1] + offset * nrm[1],
            ]);
        }
    }

    /// Acceleration limits, the true motion (with wheel slip in turns) and the odometry's
    /// noisy version of it. Returns the odometric motion; a robot that stands still is lost.
    fn act(&mut self, cmd: &Command, phase: NavPhase) -> ControlFlow<RunStatus, (f64, f64, f64)> {
        let (settings, dt) = (self.settings, self.dt);
        let ctl = &settings.controller;
        let v = if cmd.v > self.v_now {
            cmd.v.min(self.v_now + ctl.accel_mps2 * dt)
        } else {
            cmd.v.max(self.v_now - ctl.decel_mps2 * dt)
        };
        self.v_now = v;
        let w = cmd.w;
        // A robot that stands still (after its start-up) is stuck.
        if v < 0.02 && self.time > 2.0 {
            self.stalled_for += dt;
            if self.stalled_for > 2.0 * settings.lost_timeout_s {
                return ControlFlow::Break(RunStatus::Lost {
                    at_s: self.time,
                    phase,
                });
            }
        } else {
            self.stalled_for = 0.0;
        }
        // Wheel slip while turning at a row end: the body turns less than the wheels say
        // (odometry below integrates the commanded motion).
        let slip = match self.mode {
            Mode::Turn { .. } => settings.realism.turn_slip,
            Mode::Corridor { .. } => 0.0,
        };
        let (dx, dy, dth) = arc(v, w * (1.0 - slip), dt);
        let pose = self.pose;
        let (s0, c0) = pose[2].sin_cos();
        self.pose = [
            pose[0] + c0 * dx - s0 * dy,
            pose[1] + s0 * dx + c0 * dy,
            crate::geometry::wrap_angle(pose[2] + dth),
        ];
        self.tally.distance += v * dt;
        let ed: f64 = self.rng.random_range(-1.0..=1.0) * settings.odometry.distance_fraction;
        let er: f64 = self.rng.random_range(-1.0..=1.0) * settings.odometry.rotation_fraction;
        let odo_motion = arc(v * (1.0 + ed), w * (1.0 + er), dt);
        let odo = self.odo;
        let (so, co) = odo[2].sin_cos();
        self.odo = [
            odo[0] + co * odo_motion.0 - so * odo_motion.1,
            odo[1] + so * odo_motion.0 + co * odo_motion.1,
            crate::geometry::wrap_angle(odo[2] + odo_motion.2),
        ];
        self.ticks += 1;
        self.time = self.ticks as f64 / settings.lidar.rate_hz;
        ControlFlow::Continue(odo_motion)
    }

    /// Carry the pivot into the new robot frame by odometry, refreshed by a fully seen trunk
    /// near the prediction.
    fn carry_pivot(&mut self, odo_motion: (f64, f64, f64)) {
        let Some(pv) = self.pivot else {
            return;
        };
        let mut q = carry(pv, odo_motion);
        let refresh = self
            .perception
            .trunks()
            .iter()
            .filter(|tr| !tr.partial)
            .map(|tr| carry(tr.centre, odo_motion))
            .filter(|c| (c[0] - q[0]).hypot(c[1] - q[1]) < 0.4)
            .min_by(|a, b| {
                let da = (a[0] - q[0]).hypot(a[1] - q[1]);
                let db = (b[0] - q[0]).hypot(b[1] - q[1]);
                da.total_cmp(&db)
            });
        if let Some(c) = refresh {
            q = c;
        }
        self.pivot = Some(q);
    }

    /// End a corridor once the pivot is abeam (the last one ends the run), or a turn once the
    /// odometric heading is opposite to the corridor left.
    fn advance(
        &mut self,
        odo_motion: (f64, f64, f64),
        other_row_continues: bool,
    ) -> ControlFlow<RunStatus> {
        match &mut self.mode {
            Mode::Corridor { index, reversed } => {
                if let Some(pv) = self.pivot
                    && pv[0] <= 0.0
                    && !other_row_continues
                {
                    let (index, reversed) = (*index, *reversed);
                    return self.start_turn(index, reversed);
                }
            }
            Mode::Turn {
                to,
                dir,
                turned,
                target,
                ..
            } => {
                *turned += odo_motion.2;
                let done = match *target {
                    Some(h) => {
                        *dir * *turned >= PI / 2.0
                            && *dir * crate::geometry::wrap_angle(h - self.odo[2]) <= 0.0
                    }
                    None => *dir * *turned >= PI,
                };
                if done {
                    let to = *to;
                    self.mode = Mode::Corridor {
                        index: to,
                        reversed: to % 2 == 1,
                    };
                    self.pivot = None;
                    self.lost_for = 0.0;
                    self.corridor_dir = (0.0, 0.0, 0);
                }
            }
        }
        ControlFlow::Continue(())
    }

    /// Corridor `index` is traversed: turn around the pivot into the next one, on a circle of
    /// half the measured corridor width.
    fn start_turn(&mut self, index: usize, reversed: bool) -> ControlFlow<RunStatus> {
        self.tally.traversed += 1;
        if index + 1 >= self.corridors {
            return ControlFlow::Break(RunStatus::Completed);
        }
        let ctl = &self.settings.controller;
        let radius = if self.width_sum.1 > 0 {
            self.width_sum.0 / self.width_sum.1 as f64 / 2.0
        } else {
            self.row_m / 2.0
        };
        let dir = if reversed { 1.0 } else { -1.0 };
        // Turn until the odometric heading is opposite to the corridor's.
        let cd = self.corridor_dir;
        let target = (cd.2 > 0).then(|| cd.0.atan2(cd.1) + PI);
        let expected = PI * radius / ctl.v_max_mps.min(0.8 * ctl.w_max_radps * radius);
        self.mode = Mode::Turn {
            from: index,
            to: index + 1,
            dir,
            radius,
            turned: 0.0,
            target,
            elapsed: 0.0,
            expected,
        };
        self.width_sum = (0.0, 0);
        ControlFlow::Continue(())
    }

    /// The run's summary once it ended with `status`.
    fn report(&self, status: RunStatus) -> RunReport {
        let t = &self.tally;
        RunReport {
            status,
            corridors_traversed: t.traversed,
            corridors: self.corridors,
            scans: t.scans,
            duration_s: self.time,
            distance_m: t.distance,
            min_clearance_m: t.min_clear,
            max_lateral_error_m: t.max_lat,
            rms_lateral_error_m: if t.nlat > 0 {
                (t.lat2 / t.nlat as f64).sqrt()
            } else {
                0.0
            },
            scans_with_virtual_trees: t.virtual_scans,
        }
    }
}

#[cfg(test)]
mod status_tests {
    use super::RunStatus;
    use crate::grove::TreeId;
    use crate::perception::NavPhase;

    #[test]
    fn run_statuses_read_as_sentences() {
        let c = RunStatus::Collided {
            at_s: 12.34,
            tree: Some(TreeId { row: 2, pos: 5 }),
        };
        assert_eq!(
            c.to_string(),
            "collided with the trunk of row 2 tree 5 at 12.3 s"
        );
        let l = RunStatus::Lost {
            at_s: 3.0,
            phase: NavPhase::Turn { from: 1, to: 2 },
        };
        assert_eq!(
            l.to_string(),
            "did not finish the turn from corridor 1 to 2 at 3.0 s"
        );
    }
}
