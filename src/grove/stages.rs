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
//! # Stage 2 and fusion
//!
//! Corridor `j` is adjusted vertically with `p_0 = (j, 0)`, `q_0 = (j+1, 0)`, `p_N = (j, N)`,
//! `q_N = (j+1, N)` from stage 1. Every interior row is estimated by two corridors (as `q` of
//! corridor `j - 1` and `p` of corridor `j`); the map holds their average (covariance
//! `(C_1 + C_2) / 4`, treating the two as independent). Stage-2 covariances are conditional
//! on the stage-1 ends (their uncertainty is not propagated).

use std::f64::consts::PI;

use super::corridor::{self, CorridorSolution, Formulation, SolveFn};
use super::types::{CellObs, CornerTrees, CorridorObs, MeasurementSet, Obs, Point};
use super::{Error, corridor::CorridorProblem};
use crate::engine::{Settings, Status};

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
pub enum Side {
    /// Lines k = 0 and k = 1 (the rows' first trees).
    Bottom,
    /// Lines k = N and k = N - 1 (the rows' last trees).
    Top,
}

/// The turned corridor's quantities (mirrored frame) for one extremal pair (errors if the
/// set's shape is wrong).
pub fn turned_corridor(ms: &MeasurementSet, side: Side) -> Result<CorridorObs, Error> {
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
            Side::Bottom => {
                if m == 0 {
                    cell(0, 1).d1
                } else if m == m_cells {
                    cell(m_cells - 1, 1).d2
                } else {
                    fuse(cell(m - 1, 1).d2, cell(m, 1).d1)
                }
            }
            Side::Top => {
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
            Side::Bottom => {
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
            Side::Top => {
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

/// Stage 1 of one side: the extremal line's trees (P', left row) and the next line's (Q'),
/// unmirrored to the grove frame, with covariances.
pub struct Stage1 {
    /// Which pair.
    pub side: Side,
    /// The turned corridor's solution (mirrored frame).
    pub solution: CorridorSolution,
    /// P'_0..P'_M in the grove frame.
    pub line: Vec<Point>,
    /// Covariances of `line` in the grove frame.
    pub line_cov: Vec<Option<[[f64; 2]; 2]>>,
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
            status: format!("{other:?}"),
        }),
    }
}

/// Run stage 1 for one side.
pub fn stage1(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    side: Side,
    formulation: Formulation,
    settings: &Settings,
) -> Result<Stage1, Error> {
    stage1_with(
        true,
        ms,
        corners,
        side,
        formulation,
        &crate::engine::solve,
        settings,
    )
}

pub(crate) fn stage1_with(
    covariances: bool,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    side: Side,
    formulation: Formulation,
    solver: SolveFn<'_>,
    settings: &Settings,
) -> Result<Stage1, Error> {
    let obs = turned_corridor(ms, side)?;
    let (a, b) = match side {
        Side::Bottom => (corners.first_row_start, corners.last_row_start),
        Side::Top => (corners.last_row_end, corners.first_row_end),
    };
    let mut cp: CorridorProblem = corridor::horizontal(&obs, mirror(a), mirror(b), formulation)?;
    cp.covariances = covariances;
    let sol = cp.solve_with(solver, settings)?;
    let name = match side {
        Side::Bottom => "stage-1 bottom",
        Side::Top => "stage-1 top",
    };
    check(name, &sol, settings)?;
    let line = sol.p.iter().map(|p| mirror(*p)).collect();
    let line_cov = sol.p_cov.iter().map(|c| c.map(mirror_cov)).collect();
    Ok(Stage1 {
        side,
        solution: sol,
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
}

/// Run the whole two-stage pipeline (validated measurement set).
pub fn two_stage(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    formulation: Formulation,
    settings: &Settings,
) -> Result<TwoStage, Error> {
    two_stage_with(
        true,
        ms,
        corners,
        formulation,
        &crate::engine::solve,
        settings,
    )
}

pub(crate) fn two_stage_with(
    covariances: bool,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    formulation: Formulation,
    solver: SolveFn<'_>,
    settings: &Settings,
) -> Result<TwoStage, Error> {
    super::measurements::check_shape(ms)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    let nn = t - 1;
    let bottom = stage1_with(
        covariances,
        ms,
        corners,
        Side::Bottom,
        formulation,
        solver,
        settings,
    )?;
    let top = stage1_with(
        covariances,
        ms,
        corners,
        Side::Top,
        formulation,
        solver,
        settings,
    )?;
    // Known extremal trees: bottom line (j, 0) = P'_j, top line (j, N) = P'_{R-1-j}.
    let b = |j: usize| bottom.line[j];
    let tp = |j: usize| top.line[r - 1 - j];
    let mut sum = vec![[0.0, 0.0]; r * t];
    let mut cov_sum: Vec<Option<[[f64; 2]; 2]>> = vec![Some([[0.0; 2]; 2]); r * t];
    let mut count = vec![0usize; r * t];
    let mut stage2 = Vec::with_capacity(r - 1);
    for (j, c) in ms.corridors.iter().enumerate() {
        let mut cp = corridor::vertical(c, [b(j), b(j + 1), tp(j), tp(j + 1)], formulation)?;
        cp.covariances = covariances;
        let s = cp.solve_with(solver, settings)?;
        check(&format!("stage-2 corridor {j}"), &s, settings)?;
        for k in 1..nn {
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
    // Extremal lines from stage 1.
    for j in 0..r {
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
        let d = crate::grove::wrap_angle(a.mean - b.mean);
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
            for side in [Side::Bottom, Side::Top] {
                let (p, q): (Vec<Point>, Vec<Point>) = (0..r)
                    .map(|m| match side {
                        Side::Bottom => (at(m, 0), at(m, 1)),
                        Side::Top => (at(r - 1 - m, nn), at(r - 1 - m, nn - 1)),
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

    #[test]
    fn turned_variances_add() {
        let g = jittered_grove(4, 5, 6.0, 4.0, 0.2, 9);
        let ms = exact_measurements(&g, 1e-6, 1e-4, 10).unwrap();
        let b = turned_corridor(&ms, Side::Bottom).unwrap();
        assert!((b.cells[1].alpha.var - 2e-6).abs() < 1e-18);
        assert!((b.cells[0].alpha.var - 1e-6).abs() < 1e-18);
        assert!((b.cells[1].ell.var - 5e-5).abs() < 1e-15);
        assert!((b.cells[2].beta.var - 2e-6).abs() < 1e-18);
    }
}
