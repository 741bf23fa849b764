//! The robot: unicycle kinematics, simulated wheel odometry and the Section 3.2 corridor
//! controller (Carelli and Oliveira Freire, 2003).
//!
//! With the lateral error `x` (positive left of the centre line) and heading error `phi`
//! (positive counter-clockwise from the corridor direction), the error kinematics are
//! `x' = v sin(phi)`, `phi' = w`, and the control law is
//! `v = (v_max - k |x|) cos(phi)`, `w = -k_phi phi - k_x x v sin(phi) / phi`, with the
//! saturating gains `k_phi = k1 / (a1 + |phi|)`, `k_x = k2 / (a2 + |x|)`. With constant gains
//! `V = k_x x^2 / 2 + phi^2 / 2` gives `V' = -k_phi phi^2 <= 0`. Linearised at speed `v`:
//! `x'' + k_phi x' + k_x v^2 x = 0`; the defaults (k1 = 0.45, a1 = 0.5, k2 = 0.25, a2 = 1)
//! give a natural frequency of 0.5 rad/s at 1 m/s and damping 0.9.
//! (The paper writes `x = (D_i - D_d) / 2` with its own sign convention; ours is
//! `(D_right - D_left) / 2` so that the law as printed is stable.)

use super::Error;
use serde::{Deserialize, Serialize};

/// A robot pose at a time stamp (world frame = grove frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Time, seconds.
    pub stamp_s: f64,
    /// Position x, metres.
    pub x_m: f64,
    /// Position y, metres.
    pub y_m: f64,
    /// Heading (counter-clockwise from +x), radians.
    pub heading_rad: f64,
}

/// Gains and limits of the Section 3.2 controller and of the robot (Pioneer 3-DX-like).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSettings {
    /// Maximum forward speed v_max, m/s. Default 1.0 (Pioneer 3-DX).
    pub v_max_mps: f64,
    /// Speed reduction per metre of lateral error, k, 1/s. Default 0.5.
    pub k_speed: f64,
    /// Heading gain numerator k1, rad/s. Default 0.45.
    pub k1: f64,
    /// Heading gain saturation a1, rad. Default 0.5.
    pub a1: f64,
    /// Lateral gain numerator k2, 1/s^2 per (m/s)... (w = -k_x x v ...). Default 0.25.
    pub k2: f64,
    /// Lateral gain saturation a2, metres. Default 1.0.
    pub a2: f64,
    /// Largest turn rate, rad/s. Default 1.0.
    pub w_max_radps: f64,
    /// Largest acceleration, m/s^2. Default 0.3 (MobileSim p3dx).
    pub accel_mps2: f64,
    /// Largest deceleration, m/s^2. Default 0.6.
    pub decel_mps2: f64,
    /// Robot body radius for collision checks, metres. Default 0.26.
    pub body_radius_m: f64,
}

impl Default for ControllerSettings {
    fn default() -> Self {
        ControllerSettings {
            v_max_mps: 1.0,
            k_speed: 0.5,
            k1: 0.45,
            a1: 0.5,
            k2: 0.25,
            a2: 1.0,
            w_max_radps: 1.0,
            accel_mps2: 0.3,
            decel_mps2: 0.6,
            body_radius_m: 0.26,
        }
    }
}

impl ControllerSettings {
    /// Check every field is positive and finite (v_max at most 10 m/s).
    pub fn validate(&self) -> Result<(), Error> {
        for (what, v) in [
            ("controller.v_max_mps", self.v_max_mps),
            ("controller.k1", self.k1),
            ("controller.a1", self.a1),
            ("controller.k2", self.k2),
            ("controller.a2", self.a2),
            ("controller.w_max_radps", self.w_max_radps),
            ("controller.accel_mps2", self.accel_mps2),
            ("controller.decel_mps2", self.decel_mps2),
            ("controller.body_radius_m", self.body_radius_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidSettings {
                    what,
                    why: format!("{v}: must be positive and finite"),
                });
            }
        }
        if self.v_max_mps > 10.0 {
            return Err(Error::InvalidSettings {
                what: "controller.v_max_mps",
                why: format!("{} m/s: at most 10 m/s", self.v_max_mps),
            });
        }
        if !(self.k_speed.is_finite() && self.k_speed >= 0.0) {
            return Err(Error::InvalidSettings {
                what: "controller.k_speed",
                why: format!("{}: must be >= 0", self.k_speed),
            });
        }
        Ok(())
    }
}

/// Wheel-odometry error (MobileSim's model): each step's distance and rotation are scaled by
/// `1 + e` with `e` uniform in `[-fraction, fraction]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometrySettings {
    /// Distance error fraction (m/m). Default 0.0075.
    pub distance_fraction: f64,
    /// Rotation error fraction (rad/rad). Default 0.0075.
    pub rotation_fraction: f64,
}

impl Default for OdometrySettings {
    fn default() -> Self {
        OdometrySettings {
            distance_fraction: 0.0075,
            rotation_fraction: 0.0075,
        }
    }
}

/// The Section 3.2 control law: `(v, w)` from the lateral error `x` (m, positive left of the
/// centre line) and heading error `phi` (rad), capped by `v_cap` and `w_max`.
pub fn control(c: &ControllerSettings, x: f64, phi: f64, v_cap: f64) -> (f64, f64) {
    let v = ((c.v_max_mps - c.k_speed * x.abs()) * phi.cos()).clamp(0.0, v_cap.min(c.v_max_mps));
    let k_phi = c.k1 / (c.a1 + phi.abs());
    let k_x = c.k2 / (c.a2 + x.abs());
    let sinc = if phi.abs() < 1e-9 {
        1.0
    } else {
        phi.sin() / phi
    };
    let w = -k_phi * phi - k_x * x * v * sinc;
    (v, w.clamp(-c.w_max_radps, c.w_max_radps))
}
