//! The measurer: passes buffered from the log, numbered, sampled and accumulated per cell.

use super::accumulation::{NAMES, S, SLOTS, Slot};
use super::calibration::{Pair, persistent_variance};
use super::correlation::{Part, corridor_correlations};
use super::errors::tail_hint;
use super::numbering::complete_rungs;
use super::sampling::{corrected, sample_scan};
use super::tracking::Pass;
use super::{CorridorSummary, Error, MeasureSettings, MeasureSummary};
use crate::geometry::{Rigid, wrap_angle};
use crate::grove::global::Quantity;
use crate::grove::{CellObs, CorridorObs, MeasurementSet, Obs, Point, TreeId};
use crate::perception::trunks::Trunk;
use crate::perception::types::{CorridorView, NavPhase, Side};
use std::f64::consts::PI;

/// Standard deviation per coordinate, metres, of a tree's mean position in its pass's frame,
/// when a quantity is taken from those means because no scan saw its trees together (an entry
/// tree seen only while turning, never with its neighbour along the row): the turn's poses,
/// which place such a tree, are 0.2-0.7 m off along the row ([`Pass::along_row`]), so the
/// largest of these. The quantity then closes its cell's geometry with next to no weight
/// (a side's sigma is 1 m).
const ROUGH_SIGMA_M: f64 = 0.7;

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
    /// Like `acc` and `ell0`, one sample per pass from the pass's mean tree positions: used
    /// only for a quantity never seen in a scan ([`ROUGH_SIGMA_M`]).
    rough: Vec<Vec<[Slot; SLOTS]>>,
    rough_ell0: Vec<Slot>,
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
    /// Scans sampled so far (numbers every scan, for the quantities' sample windows).
    scans: u32,
    /// Per corridor, its last pass's mean tree positions (pass frame): row p, then row q.
    sites: Vec<Vec<Option<Point>>>,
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
            rough: vec![vec![[Slot::default(); SLOTS]; cells]; corridors],
            rough_ell0: vec![Slot::default(); corridors],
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
            scans: 0,
            sites: vec![vec![None; 2 * trees_per_row]; corridors],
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
        {
            // One sample of every quantity from the mean positions, for the quantities no
            // scan sees (their trees never seen together).
            let as_rough = |m: &Site| m.map(|x| (x.0, true));
            let rp: Vec<Option<(Point, bool)>> = mean_p.iter().map(as_rough).collect();
            let rq: Vec<Option<(Point, bool)>> = mean_q.iter().map(as_rough).collect();
            let r2 = ROUGH_SIGMA_M * ROUGH_SIGMA_M;
            sample_scan(
                &rp,
                &rq,
                [r2, r2],
                &mut self.rough[j],
                &mut self.rough_ell0[j],
                self.scans,
            );
            self.scans = self.scans.saturating_add(1);
        }
        self.sites[j] = mean_p
            .iter()
            .chain(&mean_q)
            .map(|m| m.map(|x| x.0))
            .collect();
        let poses: Vec<Rigid> = pass.pre_poses.iter().chain(&pass.poses).copied().collect();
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
                let v = pose.to_local(w);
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
                self.scans,
            );
            self.scans = self.scans.saturating_add(1);
        }
        for cell in self.acc[j].iter_mut() {
            cell.iter_mut().for_each(Slot::cut);
        }
        self.ell0[j].cut();
    }

    /// The persistent per-pass centre variance per coordinate (m^2) and the number of
    /// corridor pairs it was estimated from: the setting when given, else the estimate from
    /// the sides and turns two corridors both measured ([`calibration`]); 0 when there are
    /// too few pairs (a grove of two rows).
    fn persistent_variance(&self) -> (f64, usize) {
        if let Some(s) = self.settings.persistent_sigma_m {
            return (s * s, 0);
        }
        let mut pairs = Vec::new();
        let mut add = |a: &Slot, b: &Slot, angle: bool| {
            if let (Some(x), Some(y)) = (a.obs(0.0), b.obs(0.0))
                && x.n >= 2
                && y.n >= 2
            {
                let d = x.mean - y.mean;
                pairs.push(Pair {
                    diff: if angle { wrap_angle(d) } else { d },
                    var: x.var + y.var,
                    geometry: a.geometry() + b.geometry(),
                });
            }
        };
        // Row j is corridor j's left row p and corridor j - 1's right row q.
        for j in 1..self.acc.len() {
            for (mine, theirs) in self.acc[j].iter().zip(&self.acc[j - 1]) {
                add(&mine[S::D1 as usize], &theirs[S::D2 as usize], false);
            }
            for (mine, theirs) in self.acc[j].iter().zip(&self.acc[j - 1]).skip(1) {
                add(&mine[S::Alpha as usize], &theirs[S::Beta as usize], true);
            }
        }
        let n = pairs.len();
        match persistent_variance(&pairs) {
            Some(v) => (v, n),
            None => (0.0, n),
        }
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
        let (persistent_var, persistent_pairs) = self.persistent_variance();
        let pv = persistent_var;
        let mut corridors = Vec::with_capacity(self.rows - 1);
        let mut correlations = Vec::new();
        for (j, cells) in self.acc.iter().enumerate() {
            let missing = |cell, slot: usize| Error::NotObserved {
                corridor: j,
                cell,
                quantity: NAMES[slot],
            };
            let rough = &self.rough[j];
            let ell0 = self.ell0[j]
                .obs(pv)
                .or_else(|| self.rough_ell0[j].obs(pv))
                .ok_or(Error::NotObserved {
                    corridor: j,
                    cell: 0,
                    quantity: "ell",
                })?;
            let mut out: Vec<CellObs> = Vec::with_capacity(cells.len());
            let mut parts = vec![Part {
                cell: 0,
                quantity: Quantity::Ell,
                acc: Some(*self.ell0[j].used()),
                var: ell0.var,
            }];
            for (i, acc) in cells.iter().enumerate() {
                let n = i + 1;
                let from_means = |slot: S| rough[i][slot as usize].obs(pv);
                let get = |slot: S| {
                    acc[slot as usize]
                        .obs(pv)
                        .or_else(|| from_means(slot))
                        .ok_or(missing(n, slot as usize))
                };
                let turn = |slot: S| -> Result<(Obs, bool), Error> {
                    match acc[slot as usize].obs(pv) {
                        Some(o) if o.n >= 2 || n == 1 => Ok((o, false)),
                        direct => {
                            // Derive from interior angles (see the module docs).
                            let derived = if n >= 2 {
                                let prev = &out[i - 1];
                                let (int, base, sign) = if slot == S::Alpha {
                                    (acc[S::IntP as usize].obs(pv), prev.gamma, 1.0)
                                } else {
                                    (acc[S::IntQ as usize].obs(pv), prev.vartheta, -1.0)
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
                                (None, None) => from_means(slot)
                                    .map(|o| (o, false))
                                    .ok_or(missing(n, slot as usize)),
                            }
                        }
                    }
                };
                let (alpha, da) = turn(S::Alpha)?;
                let (beta, db) = turn(S::Beta)?;
                self.summaries[j].derived_turns += usize::from(da) + usize::from(db);
                let cell = CellObs {
                    alpha,
                    beta,
                    gamma: get(S::Gamma)?,
                    vartheta: get(S::Vartheta)?,
                    varsigma: get(S::Varsigma)?,
                    d1: get(S::D1)?,
                    d2: get(S::D2)?,
                    delta: get(S::Delta)?,
                    ell: get(S::Ell)?,
                };
                for (quantity, slot, obs, derived) in [
                    (Quantity::Alpha, S::Alpha, cell.alpha, da),
                    (Quantity::Beta, S::Beta, cell.beta, db),
                    (Quantity::Gamma, S::Gamma, cell.gamma, false),
                    (Quantity::Vartheta, S::Vartheta, cell.vartheta, false),
                    (Quantity::Varsigma, S::Varsigma, cell.varsigma, false),
                    (Quantity::D1, S::D1, cell.d1, false),
                    (Quantity::D2, S::D2, cell.d2, false),
                    (Quantity::Delta, S::Delta, cell.delta, false),
                    (Quantity::Ell, S::Ell, cell.ell, false),
                ] {
                    parts.push(Part {
                        cell: n,
                        quantity,
                        acc: (!derived).then(|| *acc[slot as usize].used()),
                        var: obs.var,
                    });
                }
                out.push(cell);
            }
            correlations.extend(corridor_correlations(
                j,
                &parts,
                &self.sites[j],
                self.trees_per_row,
                pv,
            ));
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
                correlations,
            },
            MeasureSummary {
                corridors: self.summaries,
                persistent_sigma_m: persistent_var.sqrt(),
                persistent_pairs,
                skipped_records: self.skipped,
            },
        ))
    }
}
