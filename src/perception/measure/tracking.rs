//! Tracking within a pass: detections matched to tracks, the pass frame's pose from a
//! Procrustes fit, and backward tracking into the preceding turn (module docs, steps 2 and 4).

use crate::geometry::{Point, Rigid, norm, procrustes, sub};
use crate::perception::trunks::Trunk;
use crate::perception::types::{CorridorView, DetectedTree, Side};

/// One detection of a pass: its track, robot-frame centre, and the radius it was estimated
/// with (with the echoes' information on it).
#[derive(Debug, Clone, Copy)]
pub(super) struct Det {
    pub(super) track: usize,
    pub(super) pos: Point,
    pub(super) virt: bool,
    /// Fitted radius, the echoes' information on it, the prior radius and d centre / d prior.
    pub(super) radius: f64,
    pub(super) info: f64,
    pub(super) prior: f64,
    pub(super) slope: Point,
    /// The trunk was partly hidden ([`Trunk::partial`]).
    pub(super) partial: bool,
    /// Echoes and the scan's beam increment ([`Trunk::beams`], [`Trunk::beam_increment_rad`]).
    pub(super) beams: usize,
    pub(super) increment: f64,
}

impl Det {
    pub(super) fn new(track: usize, pos: Point, virt: bool, trunk: Option<&Trunk>) -> Self {
        let (radius, info, prior, slope, partial, beams, increment) =
            trunk.map_or((0.0, 0.0, 0.0, [0.0, 0.0], false, 0, 0.0), |t| {
                (
                    t.radius_m,
                    t.radius_info,
                    t.prior_radius_m,
                    t.centre_per_radius,
                    t.partial,
                    t.beams,
                    t.beam_increment_rad,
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
            beams,
            increment,
        }
    }
}

/// A physical tree followed through the scans of one pass.
#[derive(Debug, Clone)]
pub(super) struct Track {
    pub(super) side: Side,
    /// Latest position in the pass frame.
    pub(super) last: Point,
    /// Sum of pass-frame positions (for the mean).
    pub(super) sum: Point,
    /// First position in the pass frame (where backward tracking into the turn starts).
    pub(super) first: Point,
    pub(super) hits: usize,
    pub(super) virtual_hits: usize,
}

/// One buffered pass through a corridor.
#[derive(Debug, Clone)]
pub(super) struct Pass {
    pub(super) corridor: usize,
    pub(super) reversed: bool,
    /// Per scan: every detection.
    pub(super) scans: Vec<Vec<Det>>,
    pub(super) tracks: Vec<Track>,
    /// Pose of the current scan in the pass frame: heading and translation.
    pub(super) pose: Rigid,
    /// Last pose increment.
    pub(super) delta: Rigid,
    pub(super) spacing_sum: f64,
    pub(super) spacing_n: usize,
    /// Trunk candidates of the turn scans just before the pass (time order).
    pub(super) pre: Vec<Vec<Trunk>>,
    /// Backward-tracked detections of `pre`, like `scans`.
    pub(super) pre_scans: Vec<Vec<Det>>,
    /// Pose (robot to pass frame) of every scan of `pre_scans`, then of `scans`.
    pub(super) poses: Vec<Rigid>,
    pub(super) pre_poses: Vec<Rigid>,
}

impl Pass {
    pub(super) fn new(corridor: usize, reversed: bool) -> Self {
        Self {
            corridor,
            reversed,
            scans: Vec::new(),
            tracks: Vec::new(),
            pose: Rigid::default(),
            delta: Rigid::default(),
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
    pub(super) fn extend_back(&mut self, fallback_spacing: f64, gate_fraction: f64) {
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
        let mut pose = Rigid::default();
        let mut delta = Rigid::default();
        let pre = std::mem::take(&mut self.pre);
        for det in pre.iter().rev() {
            let mut cur = pose.compose(delta);
            let match_all = |pose: Rigid, back: &[Point]| -> Vec<Option<usize>> {
                let mut cand: Vec<(f64, usize, usize)> = Vec::new();
                for (i, d) in det.iter().enumerate() {
                    let w = pose.apply(d.centre);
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
            let dt = pose.to_local(cur.translation);
            delta = Rigid::new(cur.heading - pose.heading, dt);
            pose = cur;
            let mut rec = Vec::new();
            for (i, d) in det.iter().enumerate() {
                let w = pose.apply(d.centre);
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
    /// information), when it is known to `sigma_max` or better; else, for a trunk too thin
    /// for its echoes to fix its radius, the radius its echo counts give ([`counted_radius`]),
    /// when that is known to `sigma_max`.
    pub(super) fn pooled_radii(&self, sigma_max: f64) -> Vec<Option<f64>> {
        let mut sums = vec![(0.0, 0.0); self.tracks.len()];
        let mut counts: Vec<Vec<(usize, f64, f64, f64)>> = vec![Vec::new(); self.tracks.len()];
        for d in self.pre_scans.iter().chain(&self.scans).flatten() {
            if !d.virt && d.info > 0.0 && d.radius > 0.0 {
                let s = &mut sums[d.track];
                s.0 += d.info * d.radius;
                s.1 += d.info;
            }
            if !d.virt && !d.partial && d.increment > 0.0 && d.prior > 0.0 {
                counts[d.track].push((d.beams, norm(d.pos), d.increment, d.prior));
            }
        }
        let min_info = 1.0 / (sigma_max * sigma_max);
        sums.into_iter()
            .zip(&counts)
            .map(|((wr, w), c)| {
                if w >= min_info {
                    Some(wr / w)
                } else {
                    counted_radius(c, sigma_max)
                }
            })
            .collect()
    }

    pub(super) fn spacing(&self, fallback: f64) -> f64 {
        if self.spacing_n > 0 {
            self.spacing_sum / self.spacing_n as f64
        } else {
            fallback
        }
    }

    /// Greedy one-to-one nearest matching of detections (pass frame) to tracks.
    pub(super) fn match_all(
        &self,
        det: &[DetectedTree],
        pose: Rigid,
        gate: f64,
    ) -> Vec<Option<usize>> {
        let mut cand: Vec<(f64, usize, usize)> = Vec::new();
        for (i, d) in det.iter().enumerate() {
            let w = pose.apply(d.pos);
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

    pub(super) fn push(&mut self, view: &CorridorView, fallback_spacing: f64, gate_fraction: f64) {
        if view.spacing_m.is_finite() && view.spacing_m > 0.0 {
            self.spacing_sum += view.spacing_m;
            self.spacing_n += 1;
        }
        let gate = gate_fraction * self.spacing(fallback_spacing);
        let det = &view.trees;
        let predicted = self.pose.compose(self.delta);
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
        let dt = self.pose.to_local(pose.translation);
        self.delta = Rigid::new(pose.heading - self.pose.heading, dt);
        self.pose = pose;
        let mut rec = Vec::with_capacity(det.len());
        for (i, d) in det.iter().enumerate() {
            let w = pose.apply(d.pos);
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
}

/// A trunk's radius from how many beams hit it: a trunk of radius `r` whose centre is `d`
/// away is hit by `2 asin(r / d) / increment` beams on average over the beams' phase (a beam
/// hits iff its bearing is within `asin(r / d)` of the centre's). `detections` holds
/// `(beams, d, increment, prior radius)` of a track's whole, real detections. Only those are
/// used where no trunk between half and twice the prior radius can be missed by every beam
/// (the count is never 0, so seen detections are not a biased sample) and where
/// perception's clutter test cannot act (a trunk of the prior radius would get fewer than
/// three beams: `perception::trunks` drops nearer clusters with fewer than half of those).
/// The radius solves `sum beams = sum 2 asin(r / d) / increment` (bisection); its standard
/// deviation is the counts' scatter about the model over the slope of the model. `None`
/// with fewer than 8 such detections or a standard deviation above `sigma_max`.
pub(super) fn counted_radius(detections: &[(usize, f64, f64, f64)], sigma_max: f64) -> Option<f64> {
    let expected = |r: f64, d: f64, inc: f64| 2.0 * (r / d).min(1.0).asin() / inc;
    let used: Vec<(f64, f64, f64, f64)> = detections
        .iter()
        .filter(|&&(_, d, inc, prior)| {
            d > 2.0 * prior && expected(prior, d, inc) < 3.0 && expected(0.5 * prior, d, inc) >= 1.0
        })
        .map(|&(b, d, inc, prior)| (b as f64, d, inc, prior))
        .collect();
    if used.len() < 8 {
        return None;
    }
    let hits: f64 = used.iter().map(|u| u.0).sum();
    let model = |r: f64| used.iter().map(|u| expected(r, u.1, u.2)).sum::<f64>();
    let prior = used[0].3;
    let (mut lo, mut hi) = (0.2 * prior, 3.0 * prior);
    if model(lo) > hits || model(hi) < hits {
        return None;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if model(mid) < hits {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let r = 0.5 * (lo + hi);
    let n = used.len() as f64;
    let scatter = used
        .iter()
        .map(|u| (u.0 - expected(r, u.1, u.2)).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    // d expected / d r per detection, averaged.
    let slope = used
        .iter()
        .map(|u| 2.0 / (u.2 * (u.1 * u.1 - r * r).max(1e-12).sqrt()))
        .sum::<f64>()
        / n;
    let sigma = (scatter / n).sqrt() / slope;
    (sigma <= sigma_max).then_some(r)
}
