//! The LiDAR's mounting on the robot: where the scanner's frame sits in the robot's body
//! frame (`base_link`: x forward, y left, z up; REP 103), planar part.
//!
//! Perception works in the body frame: every trunk found in a scan is moved from the
//! scanner's frame into it ([`Mount::to_body`]), so a scanner mounted ahead of the axle, to
//! one side, yawed, or upside down gives the same trees as one at the robot's centre. A
//! mount is planar: a translation, a yaw and whether the scanner is upside down (rolled or
//! pitched by half a turn, which mirrors its scan); [`Mount::from_transform`] reduces a 3-D
//! transform (a ROS `/tf_static` entry) to one and refuses a tilted scanner.

use crate::grove::Point;
use serde::{Deserialize, Serialize};

/// Largest tilt of the scan plane from level (or from upside down) accepted by
/// [`Mount::from_transform`], radians (10 degrees).
pub const MAX_MOUNT_TILT_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// Where the LiDAR sits in the robot's body frame. Default: at the origin, level, looking
/// forward (the simulator's scanner).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Mount {
    /// The scanner's origin, forward of the body frame's, metres. Default 0.
    pub x_m: f64,
    /// The scanner's origin, to the left, metres. Default 0.
    pub y_m: f64,
    /// Yaw of the scanner's x axis from the body's x axis, counter-clockwise seen from
    /// above, radians. Default 0.
    pub yaw_rad: f64,
    /// The scanner is mounted upside down: its scan, counter-clockwise in its own frame,
    /// turns clockwise seen from above. Default false.
    pub upside_down: bool,
}

impl Mount {
    /// True for the default mount (nothing to transform).
    pub fn is_identity(&self) -> bool {
        *self == Mount::default()
    }

    /// A direction in the scanner's frame, in the body frame (no translation).
    pub fn rotate(&self, v: Point) -> Point {
        let y = if self.upside_down { -v[1] } else { v[1] };
        let (s, c) = self.yaw_rad.sin_cos();
        [c * v[0] - s * y, s * v[0] + c * y]
    }

    /// A point in the scanner's frame, in the body frame.
    pub fn to_body(&self, p: Point) -> Point {
        let r = self.rotate(p);
        [r[0] + self.x_m, r[1] + self.y_m]
    }

    /// `Err` names the field that is not finite.
    pub fn validate(&self) -> Result<(), String> {
        for (what, v) in [
            ("x_m", self.x_m),
            ("y_m", self.y_m),
            ("yaw_rad", self.yaw_rad),
        ] {
            if !v.is_finite() {
                return Err(format!("mount {what} = {v} is not finite"));
            }
        }
        Ok(())
    }

    /// The planar mount of a 3-D transform from the body frame to the scanner's frame:
    /// `translation` (x, y, z) metres and the unit quaternion `rotation` (x, y, z, w), as in
    /// `geometry_msgs/Transform`. The height is dropped; the scanner's z axis must be within
    /// [`MAX_MOUNT_TILT_RAD`] of the body's z axis (level) or of its opposite (upside
    /// down), else `Err` says by how much it is tilted.
    pub fn from_transform(translation: [f64; 3], rotation: [f64; 4]) -> Result<Mount, String> {
        let [x, y, z, w] = rotation;
        let norm = (x * x + y * y + z * z + w * w).sqrt();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-3)
            || translation.iter().any(|v| !v.is_finite())
        {
            return Err(format!(
                "translation {translation:?} m, rotation {rotation:?}: need finite values and a \
                 unit quaternion (norm {norm})"
            ));
        }
        let (x, y, z, w) = (x / norm, y / norm, z / norm, w / norm);
        // Rotation matrix columns: the scanner's x and z axes in the body frame.
        let ex = [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + z * w),
            2.0 * (x * z - y * w),
        ];
        let ez_z = 1.0 - 2.0 * (x * x + y * y);
        let tilt = ez_z.abs().clamp(0.0, 1.0).acos();
        if tilt > MAX_MOUNT_TILT_RAD {
            return Err(format!(
                "the scanner's axis is tilted {:.1} deg from vertical (at most {:.0} deg: a 2-D \
                 scan must lie close to the horizontal plane)",
                tilt.to_degrees(),
                MAX_MOUNT_TILT_RAD.to_degrees()
            ));
        }
        Ok(Mount {
            x_m: translation[0],
            y_m: translation[1],
            yaw_rad: ex[1].atan2(ex[0]),
            upside_down: ez_z < 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::f64::consts::PI;

    fn close(a: Point, b: Point) -> bool {
        (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12
    }

    #[test]
    fn a_yawed_offset_mount_moves_points_into_the_body_frame() {
        let m = Mount {
            x_m: 0.4,
            y_m: -0.1,
            yaw_rad: PI / 2.0,
            upside_down: false,
        };
        // The scanner's forward axis points to the robot's left.
        assert!(close(m.to_body([1.0, 0.0]), [0.4, 0.9]));
        assert!(close(m.rotate([0.0, 1.0]), [-1.0, 0.0]));
        let flipped = Mount {
            upside_down: true,
            ..Mount::default()
        };
        assert!(close(flipped.to_body([2.0, 1.0]), [2.0, -1.0]));
        assert!(Mount::default().is_identity() && !m.is_identity());
    }

    #[test]
    fn transforms_reduce_to_planar_mounts_and_tilted_ones_are_refused() {
        // Yaw 30 deg about z.
        let h = (PI / 12.0).sin_cos();
        let m = Mount::from_transform([0.3, 0.05, 0.6], [0.0, 0.0, h.0, h.1]).unwrap();
        assert!((m.yaw_rad - PI / 6.0).abs() < 1e-12 && !m.upside_down);
        assert_eq!((m.x_m, m.y_m), (0.3, 0.05));
        // Rolled by pi (upside down), then yawed 90 deg: q = q_z(90) * q_x(180).
        let (s, c) = (PI / 4.0).sin_cos();
        let q = [c, s, 0.0, 0.0]; // (x, y, z, w) of q_z(pi/2) * q_x(pi)
        let m = Mount::from_transform([0.0; 3], q).unwrap();
        assert!(
            m.upside_down && (m.yaw_rad - PI / 2.0).abs() < 1e-12,
            "{m:?}"
        );
        // A point ahead of the flipped, yawed scanner and one to its left.
        assert!(close(m.to_body([1.0, 0.0]), [0.0, 1.0]));
        assert!(close(m.to_body([0.0, 1.0]), [1.0, 0.0]));
        // Pitched 30 deg down: refused, naming the tilt.
        let p = (PI / 12.0).sin_cos();
        let e = Mount::from_transform([0.0; 3], [0.0, p.0, 0.0, p.1]).unwrap_err();
        assert!(e.contains("tilted 30.0 deg"), "{e}");
        let e = Mount::from_transform([0.0; 3], [0.0, 0.0, 0.0, 2.0]).unwrap_err();
        assert!(e.contains("unit quaternion"), "{e}");
    }
}
