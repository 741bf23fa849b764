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
//!    row's end and are discarded. A rung less than 0.75 spacing from its neighbour and seen
//!    in fewer than half as many detections (a branch or a sucker tracked for a few scans
//!    between two trees) is no tree: its tracks are discarded, so it takes no rung. Nor is a
//!    farthest rung whose best-seen track has fewer than half the detections of the next
//!    rung's (a weed beyond the row's end: the robot drives past the real exit rung). Each
//!    side of a rung keeps one tree: tracks of one side within 0.25 spacing of each other are
//!    pieces of it, and of several such groups the one a whole number of spacings from the
//!    same side's tree on the neighbouring rung is kept (a candidate beside the entry tree,
//!    seen in more turn scans than the tree, was taken for it and put the entry cell's side
//!    1.4 m short). Only a rung missing from *both* rows at a corridor's exit end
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
//! 5. **Radii.** A far trunk hit by one or two beams is fitted with the prior radius; each
//!    track's radius pooled over its detections (the echoes' information) moves its centres
//!    to it (`sampling::corrected`). A trunk too thin for any detection to fix its radius
//!    (half the prior radius at 3.7 m: two beams) takes the radius its echo counts give: a
//!    trunk of radius `r` at `d` is hit by `2 asin(r / d) / increment` beams on average.
//! 6. **Samples.** In every scan, each quantity whose trees are all visible is computed from the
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
//! Every quantity's variance is the variance of its mean as an estimate of the true quantity,
//! two parts, floored by the sensor model:
//!
//! `V = S^2 / n_eff + s_p^2 g`, at least `s^2 g`.
//!
//! - **Scan to scan.** Consecutive scans see the same trees from nearly the same place, so
//!   their errors are strongly correlated and S^2 / n would be far too optimistic: `S^2 / n_eff`
//!   with the AR(1) effective sample size `n_eff = n (1 - rho) / (1 + rho)`, `rho` the lag-1
//!   autocorrelation of the samples (clamped to `[0, 0.99]`).
//! - **Persistent over a pass.** A non-circular or leaning trunk, a sucker merged into its
//!   cluster or the tilted scan plane moves a tree's fitted centre alike in every scan of a
//!   pass, so averaging does not reduce it and `S^2` does not see it: `s_p^2` per coordinate
//!   ([`MeasureSettings::persistent_sigma_m`], by default estimated from the sides and turns
//!   two corridors both measure, `calibration.rs`; [`MeasureSummary::persistent_sigma_m`]).
//! - `g` is the quantity's **geometry factor**, the sum over its trees of the squared gradient
//!   with respect to the tree's centre (mean over its samples): 2 for a length, and
//!   `2 / L1^2 + 2 / L2^2 - 2 cos(theta) / (L1 L2)` for an angle `theta` at a vertex tree with
//!   arms `L1`, `L2` (a turn between two collinear 4 m segments: 0.375 m^-2). Independent
//!   isotropic centre errors of variance `s^2` give the quantity the variance `g s^2`.
//! - The **floor** `s^2 g` with `s` = [`MeasureSettings::position_sigma_floor_m`]
//!   ([`MeasureSettings::partial_sigma_floor_m`] for a partly hidden trunk). A quantity seen
//!   in a single scan has no `S^2` term.
//! - A quantity **no scan sees** (its trees never seen together: an entry tree seen only
//!   while turning, never with its neighbour along the row) is computed once from the pass's
//!   mean tree positions, with `s` = 0.7 m, the turn poses' error along the row that places
//!   such a tree: it closes its cell with next to no weight (a side's sigma 1 m).
//!
//! `s_p^2` is the mean-square estimate of the corridor pairs within 4 sigma of a robust
//! (median) start (`calibration.rs`).
//!
//! # Correlations
//!
//! The quantities of a pass are computed from the same tree centres (a cell's nine from four
//! trees, neighbouring cells' through their shared rung), so their errors are correlated.
//! Each quantity keeps its own variance as its weight; the correlations of every pair that
//! shares a tree go into [`MeasurementSet::correlations`] (`correlation.rs`): the persistent
//! and floor parts as centre errors common to all the pass's quantities, the scan-to-scan
//! part through the AR(1) overlap of the two quantities' sample windows, all through the
//! Gram of their gradients. The global adjustment tests its variance factor against the
//! expected `[pvv]` under them (docs/statistics.md).

mod accumulation;
mod calibration;
mod correlation;
mod errors;
mod measurer;
mod numbering;
mod sampling;
mod settings;
mod summary;
#[cfg(test)]
pub(crate) mod tests;
mod tracking;

pub use errors::Error;
pub use measurer::Measurer;
pub use settings::MeasureSettings;
pub use summary::{CorridorSummary, MeasureSummary};

use super::types::{CorridorView, NavPhase};
use crate::grove::MeasurementSet;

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
