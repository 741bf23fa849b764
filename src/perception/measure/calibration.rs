//! The persistent per-pass centre variance, estimated from the two corridors that see each
//! tree (module docs, "Variances").
//!
//! A tree of an interior row `j` is seen by corridor `j - 1` (as its right row `q`) and by
//! corridor `j` (as its left row `p`), from opposite sides. The side `d1_n` of corridor `j`
//! and the side `d2_n` of corridor `j - 1` are the same distance between the same two trees,
//! and so are the turns `alpha_n` of corridor `j` and `beta_n` of corridor `j - 1` (n >= 2).
//! Each pass's persistent centre errors (trunk shape, lean seen from one side, a merged
//! sucker, the scan plane's tilt) are its own, so the difference `D` of such a pair has the
//! variance `v_1 + v_2 + s_p^2 (g_1 + g_2)`: the two scan-to-scan variances and the
//! persistent centre variance `s_p^2` per coordinate times the two geometry factors.
//! `s_p^2` starts at the value at which the median of `D^2 / (v_1 + v_2 + s_p^2 (g_1 +
//! g_2))` is the median of chi-square with one degree of freedom (0.455), which the few pairs
//! a misdetected tree or a merged weed puts decimetres apart do not move, and ends at the
//! value at which the mean of that ratio over the pairs within 4 standard deviations is 1:
//! the variances must match the errors' mean square, heavy tail included, for the variance
//! factor to be 1. 0 when the scan-to-scan variances already explain the pairs.

/// Median of chi-square with one degree of freedom.
const CHI2_1_MEDIAN: f64 = 0.454_936_423_119_572_7;

/// Fewest pairs the estimate is made from (a grove of fewer than three rows has none).
pub(super) const MIN_PAIRS: usize = 8;

/// One pair of measurements of the same quantity by two corridors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Pair {
    /// Their difference (wrapped, for angles).
    pub(super) diff: f64,
    /// The sum of their scan-to-scan variances.
    pub(super) var: f64,
    /// The sum of their geometry factors.
    pub(super) geometry: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn standardised_median(pairs: &[Pair], s2: f64) -> f64 {
    median(
        pairs
            .iter()
            .map(|p| p.diff * p.diff / (p.var + s2 * p.geometry).max(f64::MIN_POSITIVE))
            .collect(),
    )
}

/// The persistent centre variance per coordinate (m^2) the pairs imply; `None` with fewer
/// than [`MIN_PAIRS`] usable pairs (finite, with a positive geometry factor).
///
/// Two steps: the robust start [`median_variance`], then the mean-square (moment) estimate
/// over the pairs within [`TRIM_SIGMAS`] standard deviations of it: `s_p^2` at which the
/// mean of `D^2 / (v + s_p^2 g)` over them is 1, the pairs re-selected at each estimate
/// (a few rounds). The median alone under-states a heavy-tailed error (a merged sucker
/// moves a centre by centimetres in a few trees): the variances must match the errors'
/// mean square for the variance factor to be 1. Pairs beyond the cut (a misdetected tree,
/// decimetres off) are left to blunder detection.
pub(super) fn persistent_variance(pairs: &[Pair]) -> Option<f64> {
    let start = median_variance(pairs)?;
    let pairs: Vec<Pair> = pairs.iter().copied().filter(usable).collect();
    let mut s2 = start;
    for _ in 0..MOMENT_ROUNDS {
        let kept: Vec<Pair> = pairs
            .iter()
            .copied()
            .filter(|p| p.diff * p.diff <= TRIM_SIGMAS * TRIM_SIGMAS * (p.var + s2 * p.geometry))
            .collect();
        if kept.len() < MIN_PAIRS {
            return Some(s2);
        }
        let next = moment_variance(&kept);
        if (next - s2).abs() <= 1e-4 * s2.max(f64::MIN_POSITIVE) {
            return Some(next);
        }
        s2 = next;
    }
    Some(s2)
}

/// Pairs beyond this many standard deviations of the robust start are left out of the
/// moment estimate.
pub(super) const TRIM_SIGMAS: f64 = 4.0;

/// Rounds of re-selecting the pairs within [`TRIM_SIGMAS`].
const MOMENT_ROUNDS: usize = 8;

fn usable(p: &Pair) -> bool {
    p.diff.is_finite() && p.var.is_finite() && p.var >= 0.0 && p.geometry > 0.0
}

fn mean_standardised(pairs: &[Pair], s2: f64) -> f64 {
    pairs
        .iter()
        .map(|p| p.diff * p.diff / (p.var + s2 * p.geometry).max(f64::MIN_POSITIVE))
        .sum::<f64>()
        / pairs.len() as f64
}

/// `s2 >= 0` at which the mean of `D^2 / (v + s2 g)` is 1 (0 when it is already at most 1).
fn moment_variance(pairs: &[Pair]) -> f64 {
    if mean_standardised(pairs, 0.0) <= 1.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1e-8f64);
    while mean_standardised(pairs, hi) > 1.0 {
        lo = hi;
        hi *= 4.0;
        if hi > 1e4 {
            return hi;
        }
    }
    for _ in 0..80 {
        let mid = if lo > 0.0 { (lo * hi).sqrt() } else { 0.5 * hi };
        if mean_standardised(pairs, mid) > 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-6 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The robust start: `s_p^2` at which the median of `D^2 / (v + s_p^2 g)` is the median of
/// chi-square with one degree of freedom.
fn median_variance(pairs: &[Pair]) -> Option<f64> {
    let pairs: Vec<Pair> = pairs.iter().copied().filter(usable).collect();
    if pairs.len() < MIN_PAIRS {
        return None;
    }
    if standardised_median(&pairs, 0.0) <= CHI2_1_MEDIAN {
        return Some(0.0);
    }
    // The standardised median falls as s2 grows: bracket, then bisect on a log scale.
    let (mut lo, mut hi) = (0.0f64, 1e-8f64);
    while standardised_median(&pairs, hi) > CHI2_1_MEDIAN {
        lo = hi;
        hi *= 4.0;
        if hi > 1e4 {
            return Some(hi);
        }
    }
    for _ in 0..80 {
        let mid = if lo > 0.0 { (lo * hi).sqrt() } else { 0.5 * hi };
        if standardised_median(&pairs, mid) > CHI2_1_MEDIAN {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-6 * hi {
            break;
        }
    }
    Some(0.5 * (lo + hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(state: &mut u64) -> f64 {
        // Box-Muller on a small LCG: enough for a test of a median.
        let mut u = || {
            *state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }

    #[test]
    fn persistent_variance_recovers_the_simulated_one_despite_outliers() {
        let mut s = 11u64;
        let sp2 = 0.01f64.powi(2);
        let mut pairs: Vec<Pair> = (0..2000)
            .map(|k| {
                let var = if k % 2 == 0 { 1e-6 } else { 4e-6 };
                let geometry = if k % 3 == 0 { 4.0 } else { 0.3 };
                Pair {
                    diff: (var + sp2 * geometry).sqrt() * normal(&mut s),
                    var,
                    geometry,
                }
            })
            .collect();
        // 5 % gross disagreements (a misdetected tree): the median ignores them.
        for p in pairs.iter_mut().step_by(20) {
            p.diff = 0.5;
        }
        // The median of a sample with 5 % of gross errors sits at the clean sample's 52.6 %
        // quantile: about 6 % high in sigma, plus the sampling error of a median of 2000.
        let start = median_variance(&pairs).unwrap();
        assert!(
            (start.sqrt() / 0.01 - 1.06).abs() < 0.08,
            "{}",
            start.sqrt()
        );
        // The moment estimate within 4 sigma leaves the gross ones out: unbiased.
        let est = persistent_variance(&pairs).unwrap();
        assert!((est.sqrt() / 0.01 - 1.0).abs() < 0.05, "{}", est.sqrt());
        // A heavy tail within the cut (10 % of the pairs twice as wide) raises the mean
        // square by 30 %: the moment estimate follows it (sigma sqrt(1.3) = 1.14 times).
        let mut heavy = pairs.clone();
        for p in heavy.iter_mut().skip(1).step_by(10) {
            p.diff *= 2.0;
        }
        let e = persistent_variance(&heavy).unwrap();
        assert!((e.sqrt() / 0.0114 - 1.0).abs() < 0.05, "{}", e.sqrt());
        // Without a persistent part the estimate is (near) zero.
        let clean: Vec<Pair> = (0..2000)
            .map(|_| Pair {
                diff: 2e-3 * normal(&mut s),
                var: 4e-6,
                geometry: 4.0,
            })
            .collect();
        assert!(persistent_variance(&clean).unwrap() < 2.5e-7);
        assert_eq!(persistent_variance(&clean[..MIN_PAIRS - 1]), None);
    }
}
