//! Numeric helpers for block residuals, generic over the engine's scalar (f64 or dual numbers).
//!
//! num-dual 0.15's `DualNum::atan2(y, x)` differentiates `atan(y / x)`: its derivative is NaN
//! at `x = 0` (a right angle, e.g. every interior angle of a regular grove). [`atan2`] here has
//! exact, finite derivatives everywhere except the origin.

use num_dual::DualNum;

/// `atan2(y, x)` with exact derivatives of every order wherever `(x, y) != (0, 0)`.
///
/// The value is the real `f64::atan2(y.re(), x.re())` (quadrant-correct, in `(-pi, pi]`).
/// The derivatives are those of `atan(y / x)` when `|x| >= |y|` and of `-atan(x / y)`
/// otherwise, so the division is always by the larger component. Both differ from the true
/// `atan2` by a locally constant multiple of `pi/2`; the real part is replaced by the exact
/// value, so first and higher derivatives (`d/dy = x / r^2`, `d/dx = -y / r^2`) are exact.
/// At the origin (where the angle is undefined) value and derivatives are NaN.
///
/// ```
/// use num_dual::{Dual64, DualStruct};
/// use olivar::engine::func::atan2;
/// // d/dx atan2(1, x) at x = 0 is -1 (num-dual's own atan2 gives NaN here).
/// let a = atan2(Dual64::from(1.0), Dual64::from(0.0).derivative());
/// assert!((a.re() - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
/// assert!((a.eps + 1.0).abs() < 1e-15);
/// ```
pub fn atan2<D: DualNum<Primitive = f64> + Copy>(y: D, x: D) -> D {
    let (yr, xr) = (y.re(), x.re());
    let t = if xr.abs() >= yr.abs() {
        (y / x).atan()
    } else {
        -(x / y).atan()
    };
    // `t - t.re()` has a zero real part exactly, so the value is exactly `atan2`.
    t - t.re() + yr.atan2(xr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::{Dual64, DualStruct, HyperDual64};

    /// Points on both axes and in all four quadrants, including |x| = |y|.
    const POINTS: [(f64, f64); 12] = [
        (1.0, 0.0),
        (-2.0, 0.0),
        (0.0, 1.0),
        (0.0, -3.0),
        (0.3, 0.4),
        (0.7, -0.2),
        (-0.3, -0.4),
        (-1.5, 0.1),
        (1.0, 1.0),
        (-1.0, 1.0),
        (-1.0, -1.0),
        (1.0, -1.0),
    ];

    #[test]
    fn value_is_the_real_atan2() {
        for (y, x) in POINTS {
            let v: f64 = atan2(y, x);
            assert_eq!(v, y.atan2(x), "at ({y}, {x})");
            let d = atan2(Dual64::from(y).derivative(), Dual64::from(x));
            assert_eq!(d.re(), y.atan2(x), "dual value at ({y}, {x})");
        }
    }

    #[test]
    fn first_derivatives_are_finite_and_match_central_differences() {
        let h = 1e-6;
        for (y, x) in POINTS {
            let dy = atan2(Dual64::from(y).derivative(), Dual64::from(x)).eps;
            let dx = atan2(Dual64::from(y), Dual64::from(x).derivative()).eps;
            assert!(dy.is_finite() && dx.is_finite(), "at ({y}, {x})");
            // Central differences of the real atan2, the difference of angles taken modulo
            // 2 pi (at (0, x < 0) the steps straddle the branch cut at pi).
            let diff = |a: f64, b: f64| {
                let t = 2.0 * std::f64::consts::PI;
                (a - b + 0.5 * t).rem_euclid(t) - 0.5 * t
            };
            let fd_y = diff((y + h).atan2(x), (y - h).atan2(x)) / (2.0 * h);
            let fd_x = diff(y.atan2(x + h), y.atan2(x - h)) / (2.0 * h);
            assert!(
                (dy - fd_y).abs() < 1e-8,
                "d/dy at ({y}, {x}): {dy} vs {fd_y}"
            );
            assert!(
                (dx - fd_x).abs() < 1e-8,
                "d/dx at ({y}, {x}): {dx} vs {fd_x}"
            );
            // And the closed form.
            let r2 = x * x + y * y;
            assert!((dy - x / r2).abs() < 1e-15 && (dx + y / r2).abs() < 1e-15);
        }
    }

    #[test]
    fn second_derivatives_match_the_closed_form() {
        // d2/dy2 = -2xy / r^4, d2/dx2 = 2xy / r^4, d2/dxdy = (y^2 - x^2) / r^4.
        for (y, x) in POINTS {
            let r4 = (x * x + y * y).powi(2);
            let yy = atan2(
                HyperDual64::from(y).derivative1().derivative2(),
                HyperDual64::from(x),
            )
            .eps1eps2;
            let xx = atan2(
                HyperDual64::from(y),
                HyperDual64::from(x).derivative1().derivative2(),
            )
            .eps1eps2;
            let xy = atan2(
                HyperDual64::from(y).derivative1(),
                HyperDual64::from(x).derivative2(),
            )
            .eps1eps2;
            assert!((yy + 2.0 * x * y / r4).abs() < 1e-14, "yy at ({y}, {x})");
            assert!((xx - 2.0 * x * y / r4).abs() < 1e-14, "xx at ({y}, {x})");
            assert!(
                (xy - (y * y - x * x) / r4).abs() < 1e-14,
                "xy at ({y}, {x})"
            );
        }
    }

    #[test]
    fn num_dual_atan2_is_nan_at_a_right_angle() {
        // Documents why this helper exists; if num-dual fixes it, this test says so.
        let d = Dual64::from(1.0).atan2(Dual64::from(0.0).derivative());
        assert!(d.eps.is_nan());
    }
}
