//! Grid indices: every track of a pass placed on a rung of the grid, and virtual positions
//! for the absent sites (module docs, step 3).

use super::tracking::Pass;
use crate::geometry::{Point, norm, rotate, sub};
use crate::perception::types::Side;

impl Pass {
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
    pub(super) fn along_row(&self, travel: Point) -> Vec<f64> {
        let along_of = |w: Point| w[0] * travel[0] + w[1] * travel[1];
        let n = self.tracks.len();
        let mut sums = vec![(0.0, 0usize); n];
        for (scan, pose) in self.scans.iter().zip(&self.poses) {
            for d in scan {
                let e = &mut sums[d.track];
                e.0 += along_of(pose.apply(d.pos));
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
                        let sign = along_of(rotate(pose.heading, v)).signum();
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
    pub(super) fn assign(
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
            let t = self.pose.translation;
            if norm(t) > 1e-9 {
                [t[0] / norm(t), t[1] / norm(t)]
            } else {
                rotate(self.pose.heading, [1.0, 0.0])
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
        // that tree).
        let real = |k: usize| self.tracks[k].virtual_hits * 2 < self.tracks[k].hits;
        let mut rungs: Vec<(f64, Vec<usize>)> = Vec::new();
        for &(s, k) in &items {
            match rungs.last_mut() {
                Some((mean, members)) if *mean - s < 0.5 * spacing => {
                    let n = members.len() as f64;
                    *mean = (*mean * n + s) / (n + 1.0);
                    members.push(k);
                }
                _ => rungs.push((s, vec![k])),
            }
        }
        prune_spurious_rungs(&mut rungs, spacing, |k| self.tracks[k].hits);
        prune_beyond_exit(&mut rungs, |k| self.tracks[k].hits);
        let shifted: Vec<f64> = {
            let mut v = vec![0.0; self.tracks.len()];
            for &(s, k) in &items {
                v[k] = s;
            }
            v
        };
        keep_one_tree_per_side(
            &mut rungs,
            spacing,
            |k| shifted[k],
            |k| self.tracks[k].side,
            |k| self.tracks[k].hits,
        );
        // Each rung's steps back from the farthest rung.
        let mut steps = 0;
        let rungs: Vec<(usize, bool, Vec<usize>)> = rungs
            .iter()
            .enumerate()
            .map(|(i, (mean, members))| {
                if i > 0 {
                    steps += (((rungs[i - 1].0 - mean) / spacing).round() as usize).max(1);
                }
                (steps, members.iter().any(|&k| real(k)), members.clone())
            })
            .collect();
        // The exit rung is the farthest with a real tree on either row (the robot drives past
        // it before turning); virtual-only rungs beyond it are past the row's end.
        if let Some(exit) = rungs.iter().position(|r| r.1) {
            let base = rungs[exit].0;
            for (steps, _, members) in &rungs[exit..] {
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

/// Drop the spurious rungs of a pass (module docs, step 3): two rungs less than 0.75 spacing
/// apart cannot both be trees of the grid (each would be more than an eighth of a spacing off
/// its site), so the one seen far less (fewer than half the other's detections, e.g. a branch
/// or a sucker tracked in two or three scans between two trees seen in a hundred) is dropped
/// with its tracks, instead of taking a rung and shifting the numbering of every rung behind
/// it by one. Rungs seen about as often are both kept. `rungs` runs farthest first, `(mean
/// along-row coordinate, tracks)`.
fn prune_spurious_rungs(
    rungs: &mut Vec<(f64, Vec<usize>)>,
    spacing: f64,
    hits: impl Fn(usize) -> usize,
) {
    let support = |r: &(f64, Vec<usize>)| r.1.iter().map(|&k| hits(k)).sum::<usize>();
    let mut i = 0;
    while i + 1 < rungs.len() {
        let (a, b) = (support(&rungs[i]), support(&rungs[i + 1]));
        if rungs[i].0 - rungs[i + 1].0 < 0.75 * spacing && 2 * a.min(b) < a.max(b) {
            rungs.remove(if a < b { i } else { i + 1 });
            i = i.saturating_sub(1);
        } else {
            i += 1;
        }
    }
}

/// Drop the rungs beyond the row's end (module docs, step 3): the robot drives past the exit
/// rung before it turns, so each of its trees is seen about as long as the trees of the rung
/// before it. While the farthest rung's best-seen track has fewer than half the detections of
/// the next rung's best-seen track (a weed or a sucker beyond the row's end, seen in a dozen
/// scans), it is dropped with its tracks instead of becoming rung `T - 1` and shifting the
/// numbering of the whole pass by one. `rungs` runs farthest first.
fn prune_beyond_exit(rungs: &mut Vec<(f64, Vec<usize>)>, hits: impl Fn(usize) -> usize) {
    let best = |r: &(f64, Vec<usize>)| r.1.iter().map(|&k| hits(k)).max().unwrap_or(0);
    while rungs.len() >= 2 && 2 * best(&rungs[0]) < best(&rungs[1]) {
        rungs.remove(0);
    }
}

/// Tracks of one side of a rung within this fraction of a spacing of each other (along the
/// row) are pieces of one tree: two pieces of a track broken where the pass frame jumped lie
/// up to 0.64 m apart on the default grove's 4 m spacing (seen on seed 16), a candidate taken
/// for the entry tree 1.5-2.6 m from it.
const PIECES_OF_ONE_TREE: f64 = 0.25;

/// Keep one tree on each side of each rung (module docs, step 3). A rung gathers the tracks
/// within half a spacing of its running mean, so a weed or a branch tracked for a few scans
/// between two rungs, or a turn scan's candidate placed beside the entry tree, can join a
/// rung on the same side as its tree, metres from it; the measurement then takes it for the
/// tree in every scan where the tree itself is not seen (seed 6 of the default run: the
/// entry rung's left side held the tree and, 1.5 m from it, a candidate seen in more turn
/// scans, and the entry cell's side came out 1.4 m short). The tracks of one side are
/// grouped (pieces of one tree lie within [`PIECES_OF_ONE_TREE`] spacing of each other);
/// when there are several groups, the one whose distance from the same side's tree on the
/// neighbouring rung nearer the exit (already checked; the next one for the exit rung) is
/// closest to a whole number of spacings is the tree, the most-seen group when that side of
/// the neighbour is empty; the other groups are dropped with their tracks. The rung's mean is
/// then that of the tracks kept. `rungs` runs farthest first, `(mean along-row coordinate,
/// tracks)`; `along` gives each track's coordinate on the left row's rungs.
fn keep_one_tree_per_side(
    rungs: &mut [(f64, Vec<usize>)],
    spacing: f64,
    along: impl Fn(usize) -> f64,
    side: impl Fn(usize) -> Side,
    hits: impl Fn(usize) -> usize,
) {
    // The along-row coordinate of a side's most-seen track of a rung.
    let best_on = |members: &[usize], s: Side| -> Option<f64> {
        members
            .iter()
            .filter(|&&k| side(k) == s)
            .max_by_key(|&&k| hits(k))
            .map(|&k| along(k))
    };
    for i in 0..rungs.len() {
        for s in [Side::Left, Side::Right] {
            let mut mine: Vec<usize> = rungs[i]
                .1
                .iter()
                .copied()
                .filter(|&k| side(k) == s)
                .collect();
            if mine.len() < 2 {
                continue;
            }
            mine.sort_by(|&a, &b| along(a).total_cmp(&along(b)));
            let mut groups: Vec<Vec<usize>> = Vec::new();
            for &k in &mine {
                match groups.last_mut() {
                    Some(g) if along(k) - along(g[g.len() - 1]) < PIECES_OF_ONE_TREE * spacing => {
                        g.push(k);
                    }
                    _ => groups.push(vec![k]),
                }
            }
            if groups.len() < 2 {
                continue;
            }
            let neighbour = if i > 0 { i - 1 } else { 1 };
            let reference = rungs.get(neighbour).and_then(|r| best_on(&r.1, s));
            let support = |g: &[usize]| g.iter().map(|&k| hits(k)).sum::<usize>();
            let at = |g: &[usize]| along(*g.iter().max_by_key(|&&k| hits(k)).unwrap_or(&g[0]));
            let keep = match reference {
                Some(r) => {
                    let off = |g: &[usize]| {
                        let gap = (r - at(g)).abs() / spacing;
                        (gap - gap.round().max(1.0)).abs()
                    };
                    (0..groups.len()).min_by(|&a, &b| off(&groups[a]).total_cmp(&off(&groups[b])))
                }
                None => (0..groups.len()).max_by_key(|&g| support(&groups[g])),
            }
            .unwrap_or(0);
            let drop: Vec<usize> = groups
                .iter()
                .enumerate()
                .filter(|&(g, _)| g != keep)
                .flat_map(|(_, g)| g.iter().copied())
                .collect();
            rungs[i].1.retain(|k| !drop.contains(k));
        }
        let members = &rungs[i].1;
        if !members.is_empty() {
            rungs[i].0 = members.iter().map(|&k| along(k)).sum::<f64>() / members.len() as f64;
        }
    }
}

/// Virtual positions for the absent sites of a pass (module docs, step 3): every site `n` of
/// one row that is empty (and allowed by `absent`) whose partner `n` on the other row is known
/// gets the parallelogram completion from a neighbouring rung `m = n -+ 1` known on both rows,
/// `x_n = x_m + (y_n - y_m)` (averaged over both neighbours), repeated so a run of missing
/// trees is filled outwards. Returns the sites filled, `(is row j, n)`.
#[allow(clippy::type_complexity)]
pub(super) fn complete_rungs(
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

#[cfg(test)]
mod tests {
    use super::prune_beyond_exit;

    /// Seed 17 of the default run: a weed 3.2 m beyond the right row's last tree, tracked in
    /// 13 scans, took rung `T - 1` and shifted the whole pass by one (a cell never observed).
    #[test]
    fn a_rung_seen_briefly_beyond_the_exit_is_dropped_but_a_one_sided_exit_rung_is_kept() {
        let hits = [13, 100, 66, 104, 102];
        let h = |k: usize| hits[k];
        let mut rungs = vec![(120.6, vec![0]), (117.5, vec![1, 2]), (113.5, vec![3, 4])];
        prune_beyond_exit(&mut rungs, h);
        assert_eq!(rungs.len(), 2);
        assert_eq!(rungs[0].1, vec![1, 2]);
        // An exit rung with one tree (the other row's is missing) is seen as long as its
        // neighbours' trees: kept.
        let mut rungs = vec![(117.5, vec![2]), (113.5, vec![3, 4])];
        prune_beyond_exit(&mut rungs, h);
        assert_eq!(rungs.len(), 2);
    }
}
