//! Running per-quantity statistics: Welford's mean and S^2, lag-1 autocovariance, and the
//! split of clean from partly hidden samples.

use crate::geometry::wrap_angle;
use crate::grove::Obs;

/// Quantity slots of a cell (the nine Fig. 3 quantities and two interior-angle auxiliaries).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum S {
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

pub(super) const SLOTS: usize = 11;
pub(super) const NAMES: [&str; SLOTS] = [
    "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell", "int_p", "int_q",
];

/// Running mean, unbiased S^2 (Welford) and lag-1 autocovariance.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Acc {
    pub(super) n: u32,
    pub(super) mean: f64,
    pub(super) m2: f64,
    pub(super) prev: Option<f64>,
    /// Sum of (x_k - mean)(x_{k-1} - mean) approximated with the running mean.
    pub(super) lag: f64,
    pub(super) floor: f64,
    /// Sum of the samples' geometry factors (`sampling::angle_geometry`).
    pub(super) geo: f64,
    pub(super) is_angle: bool,
    /// The first and last scan (the measurer's running scan number) with a sample.
    pub(super) first_scan: u32,
    pub(super) last_scan: u32,
}

impl Acc {
    pub(super) fn push(&mut self, x: f64, floor: f64, geo: f64, is_angle: bool, scan: u32) {
        if self.n == 0 {
            self.first_scan = scan;
        }
        self.last_scan = scan;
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
        self.geo += geo;
    }

    /// Mean geometry factor of the samples (0 without samples).
    pub(super) fn geometry(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.geo / f64::from(self.n)
        }
    }

    /// Break the lag chain (a new scan sequence starts).
    pub(super) fn cut(&mut self) {
        self.prev = None;
    }

    /// The scan-to-scan part of the mean's variance, `S^2 / n_eff` (0 for fewer than two
    /// samples).
    pub(super) fn scatter(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = f64::from(self.n);
        let s2 = self.m2 / (n - 1.0);
        let rho = self.lag1();
        let n_eff = (n * (1.0 - rho) / (1.0 + rho)).max(1.0);
        s2 / n_eff
    }

    /// The lag-1 autocorrelation of consecutive samples, clamped to `[0, 0.99]` (0.99 when
    /// the samples do not vary).
    pub(super) fn lag1(&self) -> f64 {
        if self.m2 > 0.0 {
            (self.lag / self.m2).clamp(0.0, 0.99)
        } else {
            0.99
        }
    }

    /// The scans from the first to the last sample, inclusive (0 without samples).
    pub(super) fn span(&self) -> (u32, u32) {
        (self.first_scan, self.last_scan)
    }

    /// The mean and its variance: the scan-to-scan part `S^2 / n_eff` plus the persistent
    /// part `persistent_var * g` (`persistent_var` the per-pass centre variance per coordinate,
    /// `g` the mean geometry factor), floored by the sensor model.
    pub(super) fn obs(&self, persistent_var: f64) -> Option<Obs> {
        if self.n == 0 {
            return None;
        }
        let n = f64::from(self.n);
        let floor = self.floor / n;
        let scatter = self.scatter();
        let var = (scatter + persistent_var * self.geometry()).max(floor);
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
pub(super) struct Slot {
    pub(super) clean: Acc,
    pub(super) partial: Acc,
}

impl Slot {
    pub(super) fn push(
        &mut self,
        x: f64,
        floor: f64,
        geo: f64,
        is_angle: bool,
        partial: bool,
        scan: u32,
    ) {
        if partial {
            self.partial.push(x, floor, geo, is_angle, scan);
        } else {
            self.clean.push(x, floor, geo, is_angle, scan);
        }
    }

    pub(super) fn cut(&mut self) {
        self.clean.cut();
        self.partial.cut();
    }

    /// The samples used: the clean ones unless fewer than two exist and more partial ones do.
    pub(super) fn used(&self) -> &Acc {
        if self.clean.n >= 2 || self.partial.n <= self.clean.n {
            &self.clean
        } else {
            &self.partial
        }
    }

    /// The quantity's mean and variance ([`Acc::obs`]).
    pub(super) fn obs(&self, persistent_var: f64) -> Option<Obs> {
        self.used().obs(persistent_var)
    }

    /// Mean geometry factor of the samples used.
    pub(super) fn geometry(&self) -> f64 {
        self.used().geometry()
    }
}
