//! Simulation: grove generator, 2-D LiDAR and the robot's corridor-following navigation.
//!
//! - [`generate_grove`] builds a seeded [`crate::grove::Grove`] from a [`GroveSpec`] or a
//!   [`GrovePreset`]; [`World`] adds clutter and buckets obstacles for ray casting.
//! - [`scan`] is the LiDAR ([`LidarSettings`], [`SensorPreset`]).
//! - [`simulate`] runs the robot through every corridor in a serpentine, controlled by the
//!   Section 3.2 law fed by [`crate::perception::Perception`] (never by the truth), and turns
//!   at each row end around a pivot tree on a virtual circular corridor.
//!
//! The simulator produces what a real robot records (a scan log with its navigation phase)
//! and, separately, the truth (poses, grove, clutter).

mod grove_gen;
mod lidar;
mod realism;
mod robot;
mod run;
mod world;

pub use grove_gen::{
    GrovePreset, GroveSpec, MAX_COORDINATE_M, MAX_TRUNK_RADIUS_M, generate_grove, validate_grove,
};
pub use lidar::{LidarSettings, Noise, SensorPreset, cast, ray_circle, scan, scan_realistic};
pub use realism::{Realism, RealismPreset, SOURCES, Tilt, TrunkShape, survey_corners, tilted_beam};
pub use robot::{ControllerSettings, OdometrySettings, Pose, control};
pub use run::{
    Progress, RunReport, RunSink, RunStatus, SimRun, SimSettings, nominal_layout, simulate,
    simulate_into,
};
pub use world::{Circle, ClutterSettings, World};

/// Why a simulation could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// The grove is impossible (zero rows, overlapping trunks, ...).
    #[error("impossible grove: `{what}`: {why}")]
    InvalidGrove {
        /// The offending field.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// A sensor, robot or run setting is out of range.
    #[error("invalid simulation setting `{what}`: {why}")]
    InvalidSettings {
        /// The offending setting.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// The perception settings were rejected.
    #[error(transparent)]
    Perception(#[from] crate::perception::Error),
}
