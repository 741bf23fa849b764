//! The paper's two-stage pipeline (Section 5, Fig. 4): stage 1 adjusts the two extremal pairs
//! of tree lines as "turned" horizontal corridors, stage 2 adjusts every corridor vertically
//! with its four extremal trees known, and fusion averages multiple estimates.
//!
//! # Stage 1: turned corridors (`docs/turned-corridor.md` in the repository)
//!
//! The turned corridor has `M = R - 1` cells; its left row `P'_0..P'_M` is an extremal tree
//! line (trees `(m, 0)` for the bottom pair, `(R-1-m, N)` for the top pair) and its right row
//! the next line (`(m, 1)`, `(R-1-m, N-1)`). It is written in the mirrored frame
//! `X' = S X`, `S = diag(1, -1)`, so that the measured diagonal stays `P'_{m-1} Q'_m` and the
//! cells stay counter-clockwise; results are mapped back with `S`.
//!
//! **Which option.** We implement the note's first option: the turned quantities are formed
//! as sums (coefficients +-1, constants pi) of the cell quantities and treated as
//! *independent* observations, with variance the sum of the variances (interior rungs measured
//! twice as `d1` and `d2` are fused by inverse-variance weighting). The correlations this
//! ignores (e.g. `alpha'_m` and `gamma'_{m-1}` share `beta_1`) are the paper's simplification
//! too; the global adjustment has no such approximation.
//!
//! # Which solver for stage 1 ([`Stage1Solver`])
//!
//! Each stage-1 corridor is exactly the problem of the Appendix A.1 reduced system (one
//! horizontal corridor, its left row's two end trees known, the base heading free), so it can
//! be solved by the engine's sparse KKT ([`Stage1Solver::Kkt`], the default) or by
//! [`solve_reduced`] ([`Stage1Solver::Reduced`]), in the same mirrored frame: the reduced
//! solution's world rows are the mirrored frame's, mapped back with `S` like the engine's.
//! The reduced system gives the corrected quantities and the positions, nothing else: no
//! covariances, redundancy numbers or w-tests (those need the inverse of the KKT matrix,
//! which only the engine forms), so the extremal lines' trees of a reduced stage 1 have no
//! covariance. When the reduced Newton iterations end in any status but
//! [`reduced::Status::Converged`] (singular, stalled, iteration limit), or when the corridor
//! has more than [`REDUCED_MAX_CELLS`] cells (a dense Jacobian of `(4M+1)^2` doubles, twice:
//! 2.3 GB at 3000 cells), stage 1 is solved by the engine instead and [`Stage1::fallback`]
//! says why.
//!
//! # Stage 2 and fusion
//!
//! Corridor `j` is adjusted vertically with `p_0 = (j, 0)`, `q_0 = (j+1, 0)`, `p_N = (j, N)`,
//! `q_N = (j+1, N)` from stage 1. Every interior row is estimated by two corridors (as `q` of
//! corridor `j - 1` and `p` of corridor `j`); the map holds their average (covariance
//! `(C_1 + C_2) / 4`, treating the two as independent).
//!
//! [`Stage2Ends`] says how stage 2 takes the four end trees. [`Stage2Ends::Fixed`] (the
//! paper's, the default) holds them at stage 1's estimates: the extremal lines' trees are
//! stage 1's, and stage-2 covariances are conditional on the ends (their uncertainty is not
//! propagated). [`Stage2Ends::Measured`] observes them at stage 1's estimates with stage 1's
//! 2 x 2 covariances (computed for the purpose when statistics are off), the four surveyed
//! corners held: stage 2 then estimates the extremal lines' trees too, and they are fused
//! like the interior ones (the average of the two corridors' estimates, or the one
//! corridor's for the first and last rows), stage 1's estimate entering through each
//! corridor's observation of it, and stage-2 covariances include the ends' uncertainty.

use std::f64::consts::PI;

use super::corridor::{self, CorridorSolution, Formulation, SolveFn};
use super::reduced::{self, solve_reduced};
use super::types::{CellObs, CornerTrees, CorridorObs, MeasurementSet, Obs, Point};
use super::{Error, corridor::CorridorProblem};
use crate::engine::{KktStrategy, Settings, Status};

/// A linear combination of observations: `constant + sum coef * obs`.
fn lin(constant: f64, terms: &[(f64, Obs)]) -> Obs {
    Obs {
        mean: constant + terms.iter().map(|(c, o)| c * o.mean).sum::<f64>(),
        var: terms.iter().map(|(c, o)| c * c * o.var).sum(),
        n: terms.iter().map(|(_, o)| o.n).min().unwrap_or(0),
    }
}

/// Inverse-variance weighted mean of two observations of the same quantity.
fn fuse(a: Obs, b: Obs) -> Obs {
    let (wa, wb) = (1.0 / a.var, 1.0 / b.var);
    Obs {
        mean: (wa * a.mean + wb * b.mean) / (wa + wb),
        var: 1.0 / (wa + wb),
        n: a.n.saturating_add(b.n),
    }
}

/// A zero-variance constant used for `gamma_0 = pi`, `vartheta_0 = 0`.
fn constant(mean: f64) -> Obs {
    Obs {
        mean,
        var: 0.0,
        n: u32::MAX,
    }
}

/// Which extremal pair of tree lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExtremalPair {
    /// Lines k = 0 and k = 1 (the rows' first trees).
    Bottom,
    /// Lines k = N and k = N - 1 (the rows' last trees).
    Top,
}

/// The turned corridor's quantities (mirrored frame) for one extremal pair (errors if the
/// set's shape is wrong).
pub fn turned_corridor(ms: &MeasurementSet, side: ExtremalPair) -> Result<CorridorObs, Error> {
    super::measurements::check_shape(ms)?;
    let r = ms.rows;
    let m_cells = r - 1;
    let c = &ms.corridors;
    let nn = ms.trees_per_row - 1;
    // cell n (1-based) of corridor j, with gamma_0 = pi and vartheta_0 = 0 for n = 0.
    let cell = |j: usize, n: usize| -> CellObs { c[j].cells[n - 1] };
    let gamma = |j: usize, n: usize| {
        if n == 0 {
            constant(PI)
        } else {
            cell(j, n).gamma
        }
    };
    let vartheta = |j: usize, n: usize| {
        if n == 0 {
            constant(0.0)
        } else {
            cell(j, n).vartheta
        }
    };
    let mut cells = Vec::with_capacity(m_cells);
    let ell_rung = |m: usize| -> Obs {
        match side {
            ExtremalPair::Bottom => {
                if m == 0 {
                    cell(0, 1).d1
                } else if m == m_cells {
                    cell(m_cells - 1, 1).d2
                } else {
                    fuse(cell(m - 1, 1).d2, cell(m, 1).d1)
                }
            }
            ExtremalPair::Top => {
                if m == 0 {
                    cell(r - 2, nn).d2
                } else if m == m_cells {
                    cell(0, nn).d1
                } else {
                    fuse(cell(r - 1 - m, nn).d1, cell(r - 2 - m, nn).d2)
                }
            }
        }
    };
    for m in 1..=m_cells {
        let co = match side {
            ExtremalPair::Bottom => {
                let j = m - 1;
                let c1 = cell(j, 1);
                let (alpha, beta) = if m == 1 {
                    (c1.alpha, lin(PI, &[(-1.0, c1.gamma)]))
                } else {
                    let pr = cell(j - 1, 1);
                    (
                        lin(0.0, &[(1.0, c1.alpha), (-1.0, pr.beta)]),
                        lin(PI, &[(-1.0, c1.gamma), (-1.0, pr.vartheta)]),
                    )
                };
                CellObs {
                    alpha,
                    beta,
                    gamma: lin(PI, &[(-1.0, c1.beta)]),
                    vartheta: c1.vartheta,
                    varsigma: lin(0.0, &[(1.0, c1.alpha), (-1.0, c1.varsigma)]),
                    d1: c[j].ell0,
                    d2: c1.ell,
                    delta: c1.delta,
                    ell: ell_rung(m),
                }
            }
            ExtremalPair::Top => {
                let j = r - 1 - m;
                let cn = cell(j, nn);
                let (alpha, beta) = if m == 1 {
                    (
                        cn.vartheta,
                        lin(0.0, &[(1.0, cn.beta), (1.0, vartheta(j, nn - 1))]),
                    )
                } else {
                    let nx = cell(j + 1, nn);
                    (
                        lin(-PI, &[(1.0, cn.vartheta), (1.0, nx.gamma)]),
                        lin(
                            -PI,
                            &[
                                (1.0, cn.beta),
                                (1.0, vartheta(j, nn - 1)),
                                (-1.0, nx.alpha),
                                (1.0, gamma(j + 1, nn - 1)),
                            ],
                        ),
                    )
                };
                CellObs {
                    alpha,
                    beta,
                    gamma: cn.gamma,
                    vartheta: lin(PI, &[(1.0, cn.alpha), (-1.0, gamma(j, nn - 1))]),
                    varsigma: lin(
                        0.0,
                        &[
                            (1.0, cn.beta),
                            (1.0, vartheta(j, nn - 1)),
                            (-1.0, cn.varsigma),
                        ],
                    ),
                    d1: cn.ell,
                    d2: if nn >= 2 {
                        cell(j, nn - 1).ell
                    } else {
                        c[j].ell0
                    },
                    delta: cn.delta,
                    ell: ell_rung(m),
                }
            }
        };
        cells.push(co);
    }
    Ok(CorridorObs {
        ell0: ell_rung(0),
        cells,
    })
}

fn mirror(p: Point) -> Point {
    [p[0], -p[1]]
}

fn mirror_cov(c: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [[c[0][0], -c[0][1]], [-c[1][0], c[1][1]]]
}

/// Which solver adjusts the two stage-1 (turned horizontal) corridors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stage1Solver {
    /// The engine's sparse KKT solve of the corridor problem (in the pipeline's
    /// [`Formulation`]): positions, covariances of the extremal lines' trees, redundancy
    /// numbers and w-tests.
    #[default]
    Kkt,
    /// The Appendix A.1 reduced 4N+1 system ([`solve_reduced`]): positions and corrected
    /// quantities only (no covariances, redundancy numbers or w-tests for stage 1). Falls
    /// back to [`Stage1Solver::Kkt`] when its Newton iterations do not converge. Dense: it
    /// is faster than the lifted KKT only for short stage-1 corridors (groves of up to a few
    /// dozen rows), and its Jacobian takes `(4(R-1)+1)^2` doubles.
    Reduced,
}

/// The longest stage-1 corridor (cells, rows - 1) given to the dense reduced system; longer
/// ones are solved by the engine's KKT (its Jacobian and LU factor hold `2 (4M+1)^2`
/// doubles: 2.3 GB at M = 3000, where one solve took 12 minutes on the shared 2-core VM).
pub const REDUCED_MAX_CELLS: usize = 3000;

/// How stage 2 takes each corridor's four end trees `p_0, q_0, p_N, q_N` (stage 1's
/// estimates): `docs/mapping.md`, Two-stage ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stage2Ends {
    /// Held at stage 1's estimates (the paper's Section 5.2). When stage 1's lines bow, the
    /// chords between the fixed ends are shorter than the measured spacings and long
    /// corridors buckle (metres to tens of metres of lateral bow, or no convergence).
    #[default]
    Fixed,
    /// Measured: observed at stage 1's estimates with stage 1's 2 x 2 covariances (the four
    /// surveyed corners held); lifted formulation only. A stage-2 corridor that stops at the
    /// iteration limit or stalls is solved again in the full KKT form when the engine's
    /// `kkt` is `Auto`.
    Measured,
}

/// How the two-stage pipeline solves its corridors.
#[derive(Clone, Copy)]
pub(crate) struct StageOptions<'a> {
    /// Compute position covariances (KKT solves).
    pub covariances: bool,
    /// Corridor formulation of the KKT solves.
    pub formulation: Formulation,
    /// Solver of stage 1.
    pub stage1_solver: Stage1Solver,
    /// How stage 2 takes its corridors' end trees.
    pub stage2_ends: Stage2Ends,
    /// Keep each stage-2 corridor's factorisation in its solution (for covariance queries
    /// after the pipeline); `false` drops it once the trees' covariances are read (a
    /// corridor's KKT system and factor: about 6 MB for 300 cells, kept for every corridor).
    pub keep_factors: bool,
    /// Settings of the reduced solver (with [`Stage1Solver::Reduced`]).
    pub reduced: &'a reduced::Settings,
    /// Longest corridor given to the reduced solver ([`REDUCED_MAX_CELLS`]).
    pub reduced_max_cells: usize,
    /// The engine (or a test oracle).
    pub solver: SolveFn<'a>,
    /// Engine settings.
    pub engine: &'a Settings,
    /// The corridor problems' builder (the models, or a hand-written oracle).
    pub build: corridor::BuildFn<'a>,
}

/// Stage 1 of one side: the extremal line's trees (P', left row) and the next line's (Q'),
/// unmirrored to the grove frame, with covariances.
pub struct Stage1 {
    /// Which pair.
    pub side: ExtremalPair,
    /// The turned corridor's observations (mirrored frame), as given to the adjustment.
    pub obs: CorridorObs,
    /// The engine's solution (mirrored frame): with [`Stage1Solver::Kkt`], or after the
    /// reduced system failed. `None` when the reduced system solved stage 1.
    pub kkt: Option<CorridorSolution>,
    /// The reduced system's solution (mirrored frame), when [`Stage1Solver::Reduced`] was
    /// asked for and attempted; kept after a fallback, with the status that caused it.
    pub reduced: Option<reduced::Solution>,
    /// When [`Stage1Solver::Reduced`] was asked for but the engine's KKT solve gave the
    /// positions: why, in words (the reduced system's status, or the corridor's size).
    pub fallback: Option<String>,
    /// The corrected turned quantities of the solution the positions come from.
    pub corrected: CorridorObs,
    /// P'_0..P'_M in the grove frame.
    pub line: Vec<Point>,
    /// Covariances of `line` in the grove frame (`None` where the engine gives none, e.g. the
    /// fixed first tree, and for every tree when the reduced system solved stage 1).
    pub line_cov: Vec<Option<[[f64; 2]; 2]>>,
}

impl Stage1 {
    /// The solver whose positions [`Stage1::line`] holds.
    pub fn used(&self) -> Stage1Solver {
        if self.kkt.is_some() {
            Stage1Solver::Kkt
        } else {
            Stage1Solver::Reduced
        }
    }

    /// Iterations taken: the engine's SQP iterations and the reduced system's Newton
    /// iterations (both after a fallback).
    pub fn iterations(&self) -> usize {
        self.kkt.as_ref().map_or(0, |s| s.solution.iterations)
            + self.reduced.as_ref().map_or(0, |r| r.iterations)
    }
}

/// A corridor solution is usable when it converged, or when the engine stopped (stalled or
/// at its iteration limit) at a feasible point: then the stationarity residual sits at its
/// round-off floor and the positions are valid (but the engine keeps no statistics or
/// covariances for it).
fn check(stage: &str, s: &CorridorSolution, settings: &Settings) -> Result<(), Error> {
    match &s.solution.status {
        Status::Converged => Ok(()),
        Status::Stalled { .. } | Status::MaxIterations
            if s.solution.constraint_violation <= settings.feasibility_tol =>
        {
            Ok(())
        }
        other => Err(Error::NotConverged {
            stage: stage.to_string(),
            status: other.clone(),
            fallback: None,
        }),
    }
}

/// Stage 1's turned horizontal corridor for one side with its known ends: the corridor's
/// measurements and `p_0`, `p_N` in the mirrored frame its adjustment works in (what
/// [`crate::grove::corridor::horizontal`] and [`crate::grove::solve_reduced`] take).
pub fn stage1_corridor(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    side: ExtremalPair,
) -> Result<(CorridorObs, Point, Point), Error> {
    let obs = turned_corridor(ms, side)?;
    let (a, b) = match side {
        ExtremalPair::Bottom => (corners.first_row_start, corners.last_row_start),
        ExtremalPair::Top => (corners.last_row_end, corners.first_row_end),
    };
    Ok((obs, mirror(a), mirror(b)))
}

/// Run stage 1 for one side with the engine's KKT solve.
pub fn stage1(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    side: ExtremalPair,
    formulation: Formulation,
    settings: &Settings,
) -> Result<Stage1, Error> {
    stage1_with(
        ms,
        corners,
        side,
        &StageOptions {
            covariances: true,
            formulation,
            stage1_solver: Stage1Solver::Kkt,
            stage2_ends: Stage2Ends::Fixed,
            keep_factors: true,
            reduced: &reduced::Settings::default(),
            reduced_max_cells: REDUCED_MAX_CELLS,
            solver: &crate::engine::solve,
            engine: settings,
            build: &corridor::build,
        },
    )
}

/// Human-readable name of a stage-1 side, as in errors and labels.
pub(crate) fn stage1_name(side: ExtremalPair) -> &'static str {
    match side {
        ExtremalPair::Bottom => "stage-1 bottom",
        ExtremalPair::Top => "stage-1 top",
    }
}

pub(crate) fn stage1_with(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    side: ExtremalPair,
    opts: &StageOptions<'_>,
) -> Result<Stage1, Error> {
    let obs = turned_corridor(ms, side)?;
    let (a, b) = match side {
        ExtremalPair::Bottom => (corners.first_row_start, corners.last_row_start),
        ExtremalPair::Top => (corners.last_row_end, corners.first_row_end),
    };
    let (p0, pn) = (mirror(a), mirror(b));
    let name = stage1_name(side);
    let cells = obs.cells.len();
    let (reduced, fallback) = match opts.stage1_solver {
        Stage1Solver::Kkt => (None, None),
        Stage1Solver::Reduced if cells > opts.reduced_max_cells => {
            let gib = 2.0 * ((4 * cells + 1) as f64).powi(2) * 8.0 / f64::from(1u32 << 30);
            let why = format!(
                "not attempted: {cells} cells, above its limit of {} \
                 (the dense Jacobian and its factor would take {gib:.1} GiB)",
                opts.reduced_max_cells
            );
            (None, Some(why))
        }
        Stage1Solver::Reduced => {
            let r = solve_reduced(&obs, p0, pn, opts.reduced).map_err(|source| Error::Reduced {
                stage: name.to_string(),
                source,
            })?;
            if r.status == reduced::Status::Converged {
                // Same frame as the engine's solution: the mirrored one, mapped back with S.
                let line = r.p.iter().map(|p| mirror(*p)).collect();
                return Ok(Stage1 {
                    side,
                    corrected: r.adjusted.clone(),
                    obs,
                    kkt: None,
                    line,
                    line_cov: vec![None; r.p.len()],
                    reduced: Some(r),
                    fallback: None,
                });
            }
            let why = r.status.to_string();
            (Some(r), Some(why))
        }
    };
    let mut cp: CorridorProblem = (opts.build)(
        &obs,
        corridor::CorridorKind::Horizontal { p0, pn },
        opts.formulation,
    )?;
    cp.covariances = opts.covariances;
    let sol = cp.solve_with(opts.solver, opts.engine)?;
    check(name, &sol, opts.engine).map_err(|e| match (e, &fallback) {
        (Error::NotConverged { stage, status, .. }, Some(why)) => Error::NotConverged {
            stage,
            status,
            fallback: Some(why.clone()),
        },
        (e, _) => e,
    })?;
    let line = sol.p.iter().map(|p| mirror(*p)).collect();
    let line_cov = sol.p_cov.iter().map(|c| c.map(mirror_cov)).collect();
    Ok(Stage1 {
        side,
        obs,
        corrected: sol.corrected.clone(),
        kkt: Some(sol),
        reduced,
        fallback,
        line,
        line_cov,
    })
}

/// The result of the two-stage pipeline.
pub struct TwoStage {
    /// Stage 1, bottom then top.
    pub stage1: [Stage1; 2],
    /// Stage 2, one per corridor.
    pub stage2: Vec<CorridorSolution>,
    /// Fused positions, row-major.
    pub pos: Vec<Point>,
    /// Fused covariances, row-major.
    pub cov: Vec<Option<[[f64; 2]; 2]>>,
    /// Number of estimates fused per site.
    pub estimates: Vec<usize>,
    /// How stage 2 took its corridors' end trees.
    pub stage2_ends: Stage2Ends,
}

/// Run the whole two-stage pipeline (validated measurement set), stage 1 by the engine's
/// KKT solve.
pub fn two_stage(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    formulation: Formulation,
    settings: &Settings,
) -> Result<TwoStage, Error> {
    two_stage_ends(ms, corners, formulation, Stage2Ends::Fixed, settings)
}

/// [`two_stage`] with the stage-2 end treatment `ends`.
pub fn two_stage_ends(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    formulation: Formulation,
    ends: Stage2Ends,
    settings: &Settings,
) -> Result<TwoStage, Error> {
    two_stage_with(
        ms,
        corners,
        &StageOptions {
            covariances: true,
            formulation,
            stage1_solver: Stage1Solver::Kkt,
            stage2_ends: ends,
            keep_factors: true,
            reduced: &reduced::Settings::default(),
            reduced_max_cells: REDUCED_MAX_CELLS,
            solver: &crate::engine::solve,
            engine: settings,
            build: &corridor::build,
        },
    )
}

pub(crate) fn two_stage_with(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    opts: &StageOptions<'_>,
) -> Result<TwoStage, Error> {
    super::measurements::check_shape(ms)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    let nn = t - 1;
    let measured = opts.stage2_ends == Stage2Ends::Measured;
    if measured && opts.stage1_solver == Stage1Solver::Reduced {
        return Err(Error::InvalidSettings {
            field: "stage2_ends",
            reason: "measured stage-2 ends need stage 1's covariances, which the reduced \
                     4N+1 solver does not give; solve stage 1 by the KKT system"
                .into(),
        });
    }
    // Measured ends weigh stage 1's estimates by their covariances: computed even when the
    // caller asked for no statistics.
    let s1_opts = StageOptions {
        covariances: opts.covariances || measured,
        ..*opts
    };
    let bottom = stage1_with(ms, corners, ExtremalPair::Bottom, &s1_opts)?;
    let top = stage1_with(ms, corners, ExtremalPair::Top, &s1_opts)?;
    // Extremal trees: bottom line (j, 0) = P'_j, top line (j, N) = P'_{R-1-j}.
    let b = |j: usize| bottom.line[j];
    let tp = |j: usize| top.line[r - 1 - j];
    // Stage 1's covariance of an extremal tree, `None` for the surveyed corners (rows 0 and
    // R - 1): those stay known.
    let end_cov = |row: usize, line: &Stage1, at: usize, end: &str, j: usize| {
        if row == 0 || row == r - 1 {
            return Ok(None);
        }
        match line.line_cov[at] {
            Some(c) => Ok(Some(c)),
            None => Err(Error::EndTree {
                tree: format!(
                    "stage-2 corridor {j}, {end} ({} tree {at})",
                    stage1_name(line.side)
                ),
                reason: "stage 1 gave it no covariance (its solve did not converge to the \
                         optimum), so it cannot be a measured end"
                    .into(),
            }),
        }
    };
    let k_range = if measured { 0..t } else { 1..nn };
    // Measured ends mix the ends' along-row variances (up to hundreds of m^2) with the
    // cells' (1e-6): the engine's KKT solves then sometimes leave a row at 1e-10 m, just
    // above the tolerance, at the optimum, and iterate there until the limit (1000 x 1000
    // corridor 130 in the reduced form; 300 x 300 corridor 37 in the full one). Such a
    // corridor is solved again in the other form (corridor 130: 6 iterations in the full).
    let retry = match (measured, opts.engine.kkt) {
        (true, KktStrategy::Auto) => Some(Settings {
            kkt: KktStrategy::Full,
            ..opts.engine.clone()
        }),
        _ => None,
    };
    let mut sum = vec![[0.0, 0.0]; r * t];
    let mut cov_sum: Vec<Option<[[f64; 2]; 2]>> = vec![Some([[0.0; 2]; 2]); r * t];
    let mut count = vec![0usize; r * t];
    let mut stage2 = Vec::with_capacity(r - 1);
    for (j, c) in ms.corridors.iter().enumerate() {
        let kind = if measured {
            corridor::CorridorKind::VerticalMeasured {
                ends: [b(j), b(j + 1), tp(j), tp(j + 1)],
                covs: [
                    end_cov(j, &bottom, j, "p_0", j)?,
                    end_cov(j + 1, &bottom, j + 1, "q_0", j)?,
                    end_cov(j, &top, r - 1 - j, "p_N", j)?,
                    end_cov(j + 1, &top, r - 2 - j, "q_N", j)?,
                ],
            }
        } else {
            corridor::CorridorKind::Vertical {
                p0: b(j),
                q0: b(j + 1),
                pn: tp(j),
                qn: tp(j + 1),
            }
        };
        let mut cp = (opts.build)(c, kind, opts.formulation).map_err(|e| match e {
            Error::EndTree { tree, reason } => Error::EndTree {
                tree: format!("stage-2 corridor {j}: {tree}"),
                reason,
            },
            e => e,
        })?;
        cp.covariances = opts.covariances;
        let mut s = cp.solve_with(opts.solver, opts.engine)?;
        let stopped = matches!(
            s.solution.status,
            Status::MaxIterations | Status::Stalled { .. }
        );
        if let (true, Some(full)) = (stopped, &retry) {
            let mut again = cp.solve_with(opts.solver, full)?;
            if again.solution.converged() {
                // Iterations count both solves.
                again.solution.iterations += s.solution.iterations;
                s = again;
            }
        }
        check(&format!("stage-2 corridor {j}"), &s, opts.engine)?;
        if !opts.keep_factors {
            s.solution.linearization = None;
        }
        for k in k_range.clone() {
            for (row, x, cv) in [(j, s.p[k], s.p_cov[k]), (j + 1, s.q[k], s.q_cov[k])] {
                let i = row * t + k;
                sum[i] = [sum[i][0] + x[0], sum[i][1] + x[1]];
                count[i] += 1;
                cov_sum[i] = match (cov_sum[i], cv) {
                    (Some(a), Some(b)) => Some([
                        [a[0][0] + b[0][0], a[0][1] + b[0][1]],
                        [a[1][0] + b[1][0], a[1][1] + b[1][1]],
                    ]),
                    _ => None,
                };
            }
        }
        stage2.push(s);
    }
    let mut pos = vec![[f64::NAN; 2]; r * t];
    let mut cov = vec![None; r * t];
    for i in 0..r * t {
        let k = count[i];
        if k > 0 {
            let kf = k as f64;
            pos[i] = [sum[i][0] / kf, sum[i][1] / kf];
            cov[i] = cov_sum[i].map(|c| {
                let s = 1.0 / (kf * kf);
                [[c[0][0] * s, c[0][1] * s], [c[1][0] * s, c[1][1] * s]]
            });
        }
    }
    // Extremal lines from stage 1 (fixed ends; measured: the surveyed corners only).
    for j in 0..r {
        if measured && j != 0 && j != r - 1 {
            continue;
        }
        pos[j * t] = b(j);
        cov[j * t] = bottom.line_cov[j];
        count[j * t] = 1;
        pos[j * t + nn] = tp(j);
        cov[j * t + nn] = top.line_cov[r - 1 - j];
        count[j * t + nn] = 1;
    }
    Ok(TwoStage {
        stage1: [bottom, top],
        stage2,
        pos,
        cov,
        estimates: count,
        stage2_ends: opts.stage2_ends,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::corridor_obs_exact;
    use crate::grove::synth::{exact_measurements, jittered_grove};
    use crate::grove::types::TreeId;

    #[test]
    fn fusing_weights_by_inverse_variance_and_saturates_the_sample_count() {
        let a = Obs {
            mean: 1.0,
            var: 1.0,
            n: u32::MAX,
        };
        let b = Obs {
            mean: 4.0,
            var: 2.0,
            n: 7,
        };
        let f = fuse(a, b);
        assert!((f.mean - 2.0).abs() < 1e-15, "{}", f.mean);
        assert!((f.var - 2.0 / 3.0).abs() < 1e-15, "{}", f.var);
        assert_eq!(f.n, u32::MAX);
    }

    fn close(a: &Obs, b: &Obs, what: &str) {
        let d = crate::geometry::wrap_angle(a.mean - b.mean);
        assert!(d.abs() < 1e-12, "{what}: {} vs {}", a.mean, b.mean);
    }

    /// The turned quantities equal those computed directly from the mirrored lines.
    #[test]
    fn turned_corridors_match_mirrored_geometry() {
        for (r, t, seed) in [(5, 7, 1), (2, 4, 2), (5, 2, 3), (3, 3, 4)] {
            let g = jittered_grove(r, t, 6.0, 4.0, 0.4, seed);
            let ms = exact_measurements(&g, 1e-6, 1e-4, 10).unwrap();
            let at = |row: usize, pos: usize| mirror(g.tree(TreeId { row, pos }).unwrap().pos);
            let nn = t - 1;
            for side in [ExtremalPair::Bottom, ExtremalPair::Top] {
                let (p, q): (Vec<Point>, Vec<Point>) = (0..r)
                    .map(|m| match side {
                        ExtremalPair::Bottom => (at(m, 0), at(m, 1)),
                        ExtremalPair::Top => (at(r - 1 - m, nn), at(r - 1 - m, nn - 1)),
                    })
                    .unzip();
                let direct = corridor_obs_exact(&p, &q, 1.0, 1.0).unwrap();
                let turned = turned_corridor(&ms, side).unwrap();
                close(&turned.ell0, &direct.ell0, "ell0");
                for (m, (a, b)) in turned.cells.iter().zip(&direct.cells).enumerate() {
                    let w = format!("{r}x{t} {side:?} cell {}", m + 1);
                    close(&a.alpha, &b.alpha, &format!("{w} alpha"));
                    close(&a.beta, &b.beta, &format!("{w} beta"));
                    close(&a.gamma, &b.gamma, &format!("{w} gamma"));
                    close(&a.vartheta, &b.vartheta, &format!("{w} vartheta"));
                    close(&a.varsigma, &b.varsigma, &format!("{w} varsigma"));
                    close(&a.d1, &b.d1, &format!("{w} d1"));
                    close(&a.d2, &b.d2, &format!("{w} d2"));
                    close(&a.delta, &b.delta, &format!("{w} delta"));
                    close(&a.ell, &b.ell, &format!("{w} ell"));
                }
            }
        }
    }

    fn options<'a>(
        reduced: &'a reduced::Settings,
        max_cells: usize,
        engine: &'a Settings,
    ) -> StageOptions<'a> {
        StageOptions {
            covariances: false,
            formulation: Formulation::Lifted,
            stage1_solver: Stage1Solver::Reduced,
            stage2_ends: Stage2Ends::Fixed,
            keep_factors: true,
            reduced,
            reduced_max_cells: max_cells,
            solver: &crate::engine::solve,
            engine,
            build: &corridor::build,
        }
    }

    /// The reduced and the KKT stage 1 agree; a corridor above the size limit is not given to
    /// the reduced system, and the fallback says why.
    #[test]
    fn reduced_stage1_matches_kkt_and_long_corridors_fall_back() {
        let g = jittered_grove(6, 4, 6.0, 4.0, 0.3, 5);
        let ms = crate::grove::synth::noisy_measurements(&g, &Default::default(), 3).unwrap();
        let corners = g.corners().unwrap();
        let engine = crate::grove::grove_engine_settings();
        let reduced = reduced::Settings::default();
        for side in [ExtremalPair::Bottom, ExtremalPair::Top] {
            let kkt = stage1(&ms, &corners, side, Formulation::Lifted, &engine).unwrap();
            let red = stage1_with(&ms, &corners, side, &options(&reduced, 5, &engine)).unwrap();
            assert_eq!(
                (red.used(), red.fallback.as_deref()),
                (Stage1Solver::Reduced, None)
            );
            assert!(red.kkt.is_none() && red.line_cov.iter().all(Option::is_none));
            for (a, b) in kkt.line.iter().zip(&red.line) {
                assert!(
                    (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-8,
                    "{side:?} {a:?} {b:?}"
                );
            }
            let long = stage1_with(&ms, &corners, side, &options(&reduced, 4, &engine)).unwrap();
            assert_eq!(long.used(), Stage1Solver::Kkt);
            assert!(long.reduced.is_none());
            let why = long.fallback.unwrap();
            assert!(
                why.starts_with("not attempted: 5 cells, above its limit of 4"),
                "{why}"
            );
            for (a, b) in kkt.line.iter().zip(&long.line) {
                assert!(
                    (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-12,
                    "{side:?} {a:?} {b:?}"
                );
            }
        }
    }

    #[test]
    fn turned_variances_add() {
        let g = jittered_grove(4, 5, 6.0, 4.0, 0.2, 9);
        let ms = exact_measurements(&g, 1e-6, 1e-4, 10).unwrap();
        let b = turned_corridor(&ms, ExtremalPair::Bottom).unwrap();
        assert!((b.cells[1].alpha.var - 2e-6).abs() < 1e-18);
        assert!((b.cells[0].alpha.var - 1e-6).abs() < 1e-18);
        assert!((b.cells[1].ell.var - 5e-5).abs() < 1e-15);
        assert!((b.cells[2].beta.var - 2e-6).abs() < 1e-18);
    }
}
