//! The elimination order a model's instantiation suggests to the engine: the grid's nested
//! dissection for a model whose unknowns are mostly one free family of two indices (a grove's
//! trees `x[r, k]`), found in linear time where the engine's general orderings (AMD, METIS)
//! cost more.
//!
//! The separators' widths come from the model itself: how far apart, in each index, two grid
//! members are that one constraint reads, or that constraints sharing a measured quantity
//! read (the engine's normal form joins those in one row group). Members read by many more
//! constraints than the median member (a row's anchor trees, read by every straight-row
//! equation of the row) and the model's other free unknowns are eliminated after the grid.

use crate::engine::{BlockId, Problem, VarId, VarKind};

/// Regions of at most this many sites are eliminated in row-major order.
const DISSECTION_LEAF: usize = 4;

/// Smallest grid (in members) that gets the dissection: the engine's own ordering of smaller
/// ones costs next to nothing.
pub(crate) const MIN_GRID_MEMBERS: usize = 64;

/// How many times the median member's block count a member's must exceed to be eliminated
/// last (a hub: eliminated early, it would join all its neighbours into one dense block).
pub(crate) const HUB_READS_FACTOR: usize = 3;

/// A nested dissection of the `rows x cols` grid of sites (row-major indices), in
/// elimination order: halve the region across its longer side, order each half, then the
/// separator between them: `reach.0` grid lines across the rows, `reach.1` across the columns,
/// enough when nothing joins two sites further apart than that (at least 1 each). Linear time
/// where METIS on the normal matrix's graph took most of the symbolic analysis on the largest
/// groves.
pub fn grid_dissection(rows: usize, cols: usize, reach: (usize, usize)) -> Vec<usize> {
    let mut order = Vec::with_capacity(rows * cols);
    // (row range, column range, whether it is a separator, ordered as it stands).
    let (wr, wt) = (reach.0.max(1), reach.1.max(1));
    let mut stack = vec![(0..rows, 0..cols, false)];
    while let Some((r, t, separator)) = stack.pop() {
        // The smaller separator: a line across the rows has t.len() sites per grid line.
        let rows_split = t.len() * wr <= r.len() * wt;
        let (len, w) = if rows_split {
            (r.len(), wr)
        } else {
            (t.len(), wt)
        };
        if separator || r.len() * t.len() <= DISSECTION_LEAF || len < w + 2 {
            order.extend(r.flat_map(|row| t.clone().map(move |pos| row * cols + pos)));
            continue;
        }
        // Children are popped in reverse: first half, second half, then the separator.
        let m = (len - w) / 2;
        if rows_split {
            let s = r.start + m..r.start + m + w;
            stack.push((s.clone(), t.clone(), true));
            stack.push((s.end..r.end, t.clone(), false));
            stack.push((r.start..s.start, t, false));
        } else {
            let s = t.start + m..t.start + m + w;
            stack.push((r.clone(), s.clone(), true));
            stack.push((r.clone(), s.end..t.end, false));
            stack.push((r, t.start..s.start, false));
        }
    }
    order
}

/// Disjoint sets of blocks (union by size, path halving).
struct Groups {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl Groups {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    fn root(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let up = self.parent[self.parent[a as usize] as usize];
            self.parent[a as usize] = up;
            a = up;
        }
        a
    }

    fn join(&mut self, a: u32, b: u32) {
        let (mut a, mut b) = (self.root(a), self.root(b));
        if a == b {
            return;
        }
        if self.size[a as usize] < self.size[b as usize] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
    }
}

/// The grid dissection of `problem` for a grid family of `rows x cols` members, row-major,
/// `sites[s]` the engine variables of member `s` (empty for a held member), as
/// [`Problem::set_elimination_order`] takes it: the members' free variables in the grid's
/// dissection order, hubs after them, and `(rows_reach, cols_reach)`, the separators' widths.
/// `None` when the grid is too small ([`MIN_GRID_MEMBERS`]), holds less than half of the
/// problem's free variables, or when what the constraints join spans half the grid in either
/// index (no separator would split it).
pub(crate) fn grid_order(
    problem: &Problem,
    rows: usize,
    cols: usize,
    sites: &[Vec<VarId>],
) -> Option<(Vec<VarId>, (usize, usize))> {
    const NONE: u32 = u32::MAX;
    if rows < 2 || cols < 2 || rows * cols < MIN_GRID_MEMBERS || sites.len() != rows * cols {
        return None;
    }
    let vars = problem.variables();
    let is_free = |v: VarId| matches!(vars.get(v.0).map(|x| x.kind), Some(VarKind::Free { .. }));
    let mut site_of = vec![NONE; vars.len()];
    let mut grid_free = 0usize;
    for (s, ids) in sites.iter().enumerate() {
        for &v in ids {
            if is_free(v) && site_of[v.0] == NONE {
                site_of[v.0] = s as u32;
                grid_free += 1;
            }
        }
    }
    let all_free = vars
        .iter()
        .filter(|v| matches!(v.kind, VarKind::Free { .. }))
        .count();
    if 2 * grid_free < all_free || grid_free == 0 {
        return None;
    }
    // Blocks reading each member; hubs read by over HUB_READS_FACTOR times the median's.
    let nb = problem.num_blocks();
    let block = |b: usize| problem.block_vars(BlockId(b)).unwrap_or_default();
    let mut reads = vec![0usize; sites.len()];
    for b in 0..nb {
        let mut last = NONE;
        for v in block(b) {
            let s = site_of[v.0];
            // A block reads a member's coordinates together; count the member once.
            if s != NONE && s != last {
                reads[s as usize] += 1;
                last = s;
            }
        }
    }
    let mut sorted: Vec<usize> = reads
        .iter()
        .zip(sites)
        .filter(|(_, ids)| ids.iter().any(|&v| site_of[v.0] != NONE))
        .map(|(&r, _)| r)
        .collect();
    sorted.sort_unstable();
    let hub = HUB_READS_FACTOR * sorted.get(sorted.len() / 2).copied().unwrap_or(0).max(1);
    let is_hub = |s: u32| reads[s as usize] > hub;
    // Row groups: blocks that share a measured variable.
    let mut groups = Groups::new(nb);
    let mut first = vec![NONE; vars.len()];
    for b in 0..nb {
        for v in block(b) {
            if matches!(vars[v.0].kind, VarKind::Measured { .. }) {
                match first[v.0] {
                    NONE => first[v.0] = b as u32,
                    a => groups.join(a, b as u32),
                }
            }
        }
    }
    drop(first);
    // Each group's extent in (row, column) over the members it reads, hubs left out.
    let mut extent = vec![[NONE, 0, NONE, 0]; nb];
    for b in 0..nb {
        let g = groups.root(b as u32) as usize;
        for v in block(b) {
            let s = site_of[v.0];
            if s == NONE || is_hub(s) {
                continue;
            }
            let (r, c) = (s / cols as u32, s % cols as u32);
            let e = &mut extent[g];
            if e[0] == NONE {
                *e = [r, r, c, c];
            } else {
                *e = [e[0].min(r), e[1].max(r), e[2].min(c), e[3].max(c)];
            }
        }
    }
    let (mut reach_r, mut reach_c) = (0usize, 0usize);
    for e in extent.iter().filter(|e| e[0] != NONE) {
        reach_r = reach_r.max((e[1] - e[0]) as usize);
        reach_c = reach_c.max((e[3] - e[2]) as usize);
    }
    if 2 * reach_r >= rows || 2 * reach_c >= cols {
        return None;
    }
    let reach = (reach_r.max(1), reach_c.max(1));
    let (mut order, mut hubs) = (Vec::with_capacity(grid_free), Vec::new());
    for s in grid_dissection(rows, cols, reach) {
        let free = sites[s]
            .iter()
            .copied()
            .filter(|v| site_of[v.0] == s as u32);
        if is_hub(s as u32) {
            hubs.extend(free);
        } else {
            order.extend(free);
        }
    }
    order.append(&mut hubs);
    Some((order, reach))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::Block;
    use num_dual::DualNum;

    /// `sum x = 0`.
    struct Sum;
    impl Block for Sum {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x.iter().fold(D::from(0.0), |a, b| a + *b);
        }
    }

    /// A `rows x cols` grid of free points; per member `(r, k)` with `k + 3 < cols` one block
    /// reading it, member `(r, k + 3)` and a measured variable of its own; one pair of blocks
    /// sharing a measured variable and reading members two rows apart; `gauge`: a free
    /// unknown outside the grid read by one block of every row.
    fn grid_problem(rows: usize, cols: usize) -> (Problem, Vec<Vec<VarId>>, VarId) {
        let mut p = Problem::new();
        let sites: Vec<Vec<VarId>> = (0..rows * cols)
            .map(|s| {
                vec![
                    p.free(format!("x{s}.x"), 0.0),
                    p.free(format!("x{s}.y"), 0.0),
                ]
            })
            .collect();
        let gauge = p.free("gauge", 0.0);
        for r in 0..rows {
            for k in 0..cols.saturating_sub(3) {
                let m = p.measured(format!("m{r},{k}"), 0.0, 1.0);
                let (a, b) = (&sites[r * cols + k], &sites[r * cols + k + 3]);
                let mut vars = vec![a[0], a[1], b[0], b[1], m];
                if k == 0 {
                    vars.push(gauge);
                }
                p.add_block(format!("b{r},{k}"), &vars, Sum).unwrap();
            }
        }
        let shared = p.measured("shared", 0.0, 1.0);
        let (a, b) = (&sites[0], &sites[2 * cols]);
        p.add_block("upper", &[a[0], shared], Sum).unwrap();
        p.add_block("lower", &[b[1], shared], Sum).unwrap();
        (p, sites, gauge)
    }

    #[test]
    fn the_reach_comes_from_blocks_and_shared_measurements() {
        let (rows, cols) = (8, 10);
        let (p, sites, gauge) = grid_problem(rows, cols);
        let (order, reach) = grid_order(&p, rows, cols, &sites).unwrap();
        // Three columns apart in one block; two rows apart through the shared measurement.
        assert_eq!(reach, (2, 3));
        // Every grid coordinate once, the gauge left for the engine to eliminate last.
        assert_eq!(order.len(), 2 * rows * cols);
        assert!(!order.contains(&gauge));
        let dissected: Vec<VarId> = grid_dissection(rows, cols, (2, 3))
            .into_iter()
            .flat_map(|s| sites[s].clone())
            .collect();
        assert_eq!(order, dissected);
    }

    #[test]
    fn small_or_unsplittable_grids_get_no_order() {
        // 7 x 9 = 63 members: below MIN_GRID_MEMBERS.
        let (p, sites, _) = grid_problem(7, 9);
        assert!(grid_order(&p, 7, 9, &sites).is_none());
        // Blocks three columns apart on a grid of 6 columns: no separator splits them.
        let (p, sites, _) = grid_problem(12, 6);
        assert!(grid_order(&p, 12, 6, &sites).is_none());
        // A grid holding less than half of the free variables.
        let (mut p, sites, _) = grid_problem(8, 10);
        for k in 0..200 {
            p.free(format!("other{k}"), 0.0);
        }
        assert!(grid_order(&p, 8, 10, &sites).is_none());
    }

    #[test]
    fn grid_dissection_orders_every_site_once() {
        for (r, t) in [(1, 1), (1, 7), (2, 2), (5, 3), (13, 40), (64, 9)] {
            let order = grid_dissection(r, t, (1, 2));
            let mut seen = vec![false; r * t];
            for &s in &order {
                assert!(!seen[s], "{r} x {t}: site {s} twice");
                seen[s] = true;
            }
            assert!(seen.iter().all(|&v| v), "{r} x {t}: a site left out");
        }
    }
}
