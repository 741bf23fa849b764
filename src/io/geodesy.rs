//! WGS84 <-> local tangent plane (east, north) conversion, for output only.
//!
//! The adjustment runs in a local metric frame. A [`LocalFrame`] is the tangent plane (ENU)
//! at an origin on the WGS84 ellipsoid (height 0): geodetic -> ECEF -> ENU, east and north
//! kept. The inverse puts the point back on the ellipsoid (the up coordinate is solved so that
//! the ellipsoidal height is 0), so a lat/lon -> E/N -> lat/lon round trip is exact to far below
//! a millimetre. Tangent-plane distances have no map-projection scale factor (UTM's is about
//! -370 ppm at San Juan, 11 cm over 300 m); over a grove of a few kilometres the plane departs
//! from the ellipsoid by millimetres (curvature drop d^2 / 2R: 7 mm at 300 m, vertical only).

use super::{CoordinateSite, GisError};
use crate::grove::Point;
use serde::{Deserialize, Serialize};

const A: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;

fn e2() -> f64 {
    F * (2.0 - F)
}

/// A local east-north tangent plane at a WGS84 origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalFrame {
    /// Origin latitude, degrees.
    pub origin_lat_deg: f64,
    /// Origin longitude, degrees.
    pub origin_lon_deg: f64,
}

fn ecef(lat: f64, lon: f64, h: f64) -> [f64; 3] {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    let n = A / (1.0 - e2() * sl * sl).sqrt();
    [
        (n + h) * cl * co,
        (n + h) * cl * so,
        (n * (1.0 - e2()) + h) * sl,
    ]
}

/// ECEF to geodetic (radians, metres), by fixed-point iteration on the latitude.
fn geodetic(x: [f64; 3]) -> (f64, f64, f64) {
    let lon = x[1].atan2(x[0]);
    let p = x[0].hypot(x[1]);
    let mut lat = x[2].atan2(p * (1.0 - e2()));
    let mut h = 0.0;
    for _ in 0..10 {
        let sl = lat.sin();
        let n = A / (1.0 - e2() * sl * sl).sqrt();
        h = p / lat.cos() - n;
        lat = x[2].atan2(p * (1.0 - e2() * n / (n + h)));
    }
    (lat, lon, h)
}

impl LocalFrame {
    /// A frame at the given origin; latitude within +-89 degrees, longitude within +-180.
    pub fn new(origin_lat_deg: f64, origin_lon_deg: f64) -> Result<Self, GisError> {
        check_latlon(CoordinateSite::FrameOrigin, origin_lat_deg, origin_lon_deg)?;
        if origin_lat_deg.abs() > 89.0 {
            return Err(GisError::PolarOrigin {
                lat_deg: origin_lat_deg,
            });
        }
        Ok(Self {
            origin_lat_deg,
            origin_lon_deg,
        })
    }

    fn basis(&self) -> ([f64; 3], [[f64; 3]; 3]) {
        let (lat, lon) = (
            self.origin_lat_deg.to_radians(),
            self.origin_lon_deg.to_radians(),
        );
        let (sl, cl) = lat.sin_cos();
        let (so, co) = lon.sin_cos();
        let east = [-so, co, 0.0];
        let north = [-sl * co, -sl * so, cl];
        let up = [cl * co, cl * so, sl];
        (ecef(lat, lon, 0.0), [east, north, up])
    }

    /// Local `[east, north]` metres of a WGS84 point (degrees, height 0).
    pub fn to_local(&self, lat_deg: f64, lon_deg: f64) -> Point {
        let (o, [e, n, _]) = self.basis();
        let x = ecef(lat_deg.to_radians(), lon_deg.to_radians(), 0.0);
        let d = [x[0] - o[0], x[1] - o[1], x[2] - o[2]];
        let dot = |a: [f64; 3]| a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
        [dot(e), dot(n)]
    }

    /// WGS84 `(lat, lon)` degrees of a local point, placed on the ellipsoid.
    pub fn to_wgs84(&self, p: Point) -> (f64, f64) {
        let (o, [e, n, u]) = self.basis();
        let mut up = 0.0;
        let mut out = (0.0, 0.0);
        for _ in 0..5 {
            let x = [0, 1, 2].map(|i| o[i] + p[0] * e[i] + p[1] * n[i] + up * u[i]);
            let (lat, lon, h) = geodetic(x);
            out = (lat.to_degrees(), lon.to_degrees());
            up -= h;
        }
        out
    }
}

/// Check a latitude/longitude pair (degrees).
pub(crate) fn check_latlon(site: CoordinateSite, lat: f64, lon: f64) -> Result<(), GisError> {
    if !(lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0) {
        return Err(GisError::Coordinate {
            site,
            lat_deg: lat,
            lon_deg: lon,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_to_sub_millimetre() {
        let f = LocalFrame::new(-31.62, -68.54).unwrap();
        for &(e, n) in &[
            (0.0, 0.0),
            (54.0, 116.0),
            (-700.0, 1500.0),
            (3000.0, -2500.0),
        ] {
            let (lat, lon) = f.to_wgs84([e, n]);
            let back = f.to_local(lat, lon);
            assert!(
                (back[0] - e).abs() < 1e-4 && (back[1] - n).abs() < 1e-4,
                "{back:?}"
            );
        }
        // One metre north is about 1 / 110.9 km of latitude at 31.6 S.
        let (lat, lon) = f.to_wgs84([0.0, 1.0]);
        assert!(((lat - -31.62) * 110_900.0 - 1.0).abs() < 0.01);
        assert!((lon - -68.54).abs() < 1e-12);
    }

    #[test]
    fn bad_origins_are_rejected() {
        assert!(LocalFrame::new(95.0, 0.0).is_err());
        assert!(LocalFrame::new(f64::NAN, 0.0).is_err());
        assert!(LocalFrame::new(89.5, 0.0).is_err());
    }
}
