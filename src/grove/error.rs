//! Errors of the grove adjustment: malformed measurement sets, bad known trees, engine set-up.

use super::TreeId;
use super::corners::{ExtremalLine, SuspectCorner};
use super::geometry::CorridorGeometryError;

/// Why a grove (or corridor) adjustment could not be set up or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A grove model file does not check, or does not fit the measurement set.
    #[error("grove model {file}: {message}")]
    Model {
        /// The model file.
        file: String,
        /// What is wrong (rendered diagnostics, or the mismatch with the measurement set).
        message: String,
    },
    /// An extra-data file (`--extra`) is malformed or does not fit the grove or the model.
    #[error("extra data {file}: {}{message}", if path.is_empty() { String::new() } else { format!("{path}: ") })]
    Extra {
        /// The extra-data file.
        file: String,
        /// JSON path of the offending value (empty for the file as a whole).
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A corridor has no cells.
    #[error("a corridor needs at least one cell")]
    EmptyCorridor,
    /// A known (surveyed or stage-1) tree position is NaN or infinite.
    #[error("a known tree position is not finite")]
    NonFiniteKnown,
    /// The known trees of a corridor's base coincide, so its frame is undefined.
    #[error("the known base trees of a corridor coincide; the corridor frame is undefined")]
    DegenerateKnown,
    /// The grove is too small to adjust.
    #[error(
        "a grove needs at least 2 rows and 2 trees per row to be adjusted (got {rows} x {trees_per_row})"
    )]
    GroveTooSmall {
        /// Rows R.
        rows: usize,
        /// Trees per row T.
        trees_per_row: usize,
    },
    /// The number of corridors does not match the grove's rows.
    #[error("a grove of {rows} rows has {expected} corridors, but the measurement set has {found}")]
    CorridorCount {
        /// Rows R.
        rows: usize,
        /// R - 1.
        expected: usize,
        /// Corridors in the set.
        found: usize,
    },
    /// A corridor has the wrong number of cells (a missing cell).
    #[error("corridor {corridor} has {found} cells, but {expected} are needed (trees per row - 1)")]
    CellCount {
        /// Corridor index.
        corridor: usize,
        /// T - 1.
        expected: usize,
        /// Cells in the set.
        found: usize,
    },
    /// A quantity's mean or variance is NaN or infinite.
    #[error("corridor {corridor}, {quantity}: mean {mean} / variance {var} is not finite")]
    NonFinite {
        /// Corridor index.
        corridor: usize,
        /// Quantity, e.g. `alpha[3]`.
        quantity: String,
        /// The mean.
        mean: f64,
        /// The variance.
        var: f64,
    },
    /// A quantity was never observed (`n = 0`).
    #[error(
        "corridor {corridor}, {quantity}: {n} samples; a quantity must be observed at least once"
    )]
    TooFewSamples {
        /// Corridor index.
        corridor: usize,
        /// Quantity, e.g. `d1[4]`.
        quantity: String,
        /// Sample count.
        n: u32,
    },
    /// A length is not positive.
    #[error("corridor {corridor}, {quantity}: length {mean} m must be > 0")]
    NonPositiveLength {
        /// Corridor index.
        corridor: usize,
        /// Quantity.
        quantity: String,
        /// The mean.
        mean: f64,
    },
    /// An angle's mean lies outside the accepted range (see [`super::angle_range`]): most
    /// likely given in degrees.
    #[error(
        "corridor {corridor}, cell {cell}, {q} ({path}.mean): {mean} is outside the range of \
         an angle in radians, [{min_rad:.4}, {max_rad:.4}]; angles must be radians \
         ({mean} degrees would be {rad:.6} rad)",
        q = .quantity.name(),
        rad = .mean.to_radians()
    )]
    AngleOutOfRange {
        /// Corridor index.
        corridor: usize,
        /// Cell index n (1-based).
        cell: usize,
        /// Which angle.
        quantity: super::global::Quantity,
        /// Where it is in the measurement-set JSON, e.g. `corridors[1].cells[2].gamma`.
        path: String,
        /// The mean as given.
        mean: f64,
        /// Smallest accepted mean, radians (tolerance included).
        min_rad: f64,
        /// Largest accepted mean, radians (tolerance included).
        max_rad: f64,
    },
    /// An angle's variance is implausibly large (standard deviation above pi).
    #[error(
        "corridor {corridor}, cell {cell}, {q} ({path}.var): variance {var} rad^2 is a \
         standard deviation of {sigma:.4} rad, more than pi; angle variances must be rad^2 \
         (a variance in deg^2 is 3283 times too large)",
        q = .quantity.name(),
        sigma = .var.sqrt()
    )]
    AngleVarianceTooLarge {
        /// Corridor index.
        corridor: usize,
        /// Cell index n (1-based).
        cell: usize,
        /// Which angle.
        quantity: super::global::Quantity,
        /// Where it is in the measurement-set JSON.
        path: String,
        /// The variance as given.
        var: f64,
    },
    /// A length is beyond any distance between neighbouring trees (most likely the wrong
    /// unit, or a corrupt value).
    #[error(
        "corridor {corridor}, cell {cell}, {q} ({path}.mean): {mean} m is beyond the largest \
         plausible distance between neighbouring trees ({max} m); lengths must be metres",
        q = .quantity.name(),
        max = super::measurements::LENGTH_MAX_M
    )]
    LengthTooLarge {
        /// Corridor index.
        corridor: usize,
        /// Cell index n (0 for the base rung `ell_0`).
        cell: usize,
        /// Which length.
        quantity: super::global::Quantity,
        /// Where it is in the measurement-set JSON.
        path: String,
        /// The mean as given.
        mean: f64,
    },
    /// A length's variance is implausibly large (a standard deviation beyond
    /// [`super::measurements::LENGTH_SIGMA_MAX_M`]).
    #[error(
        "corridor {corridor}, cell {cell}, {q} ({path}.var): variance {var} m^2 (a standard \
         deviation of {sigma:.3e} m) is beyond the largest plausible, {max} m; variances are \
         m^2",
        q = .quantity.name(),
        sigma = .var.sqrt(),
        max = super::measurements::LENGTH_SIGMA_MAX_M
    )]
    LengthVarianceTooLarge {
        /// Corridor index.
        corridor: usize,
        /// Cell index n (0 for the base rung `ell_0`).
        cell: usize,
        /// Which length.
        quantity: super::global::Quantity,
        /// Where it is in the measurement-set JSON.
        path: String,
        /// The variance as given.
        var: f64,
    },
    /// A fictitious tree lies outside the grid.
    #[error("fictitious tree (row {}, pos {}) lies outside the grid", .0.row, .0.pos)]
    FictitiousOutside(TreeId),

    /// A correlation entry names a quantity outside the grove or has a coefficient outside
    /// [-1, 1].
    #[error("correlations[{index}]: {reason}")]
    BadCorrelation {
        /// Position in `correlations`.
        index: usize,
        /// What is wrong, naming the field.
        reason: String,
    },
    /// The surveyed corners contradict the measurements grossly: a surveyed corner lies far
    /// from its dead-reckoned position.
    #[error(
        "the surveyed corners contradict the measurements: dead-reckoned corner misclosure {misclosure_m:.3} m (tolerance {tolerance_m:.3} m)"
    )]
    CornerMisclosure {
        /// The largest distance between a surveyed corner and its dead-reckoned position,
        /// metres.
        misclosure_m: f64,
        /// Allowed, metres.
        tolerance_m: f64,
    },
    /// The surveyed corners are much farther apart (or closer) along an extremal line than
    /// the measurements put them ([`super::check_corners`]).
    #[error(
        "{line}: the surveyed corners are {surveyed_m:.2} m apart but the scans measure {scanned_m:.2} m along the line (corners far from the scanned grove, or the wrong grove?){}",
        suspect.as_ref().map_or(String::new(), |s| format!("; {s}"))
    )]
    CornersOffLine {
        /// The line.
        line: ExtremalLine,
        /// Distance between its two surveyed corners, metres.
        surveyed_m: f64,
        /// Sum of its measured segments, metres.
        scanned_m: f64,
        /// The corner that disagrees with the other three, if one does.
        suspect: Option<SuspectCorner>,
    },
    /// An adjustment did not converge.
    #[error(
        "the {stage} adjustment did not converge: {status}{}",
        fallback.as_ref().map_or(String::new(), |r| format!(" (the KKT fallback; the reduced 4N+1 system: {r})"))
    )]
    NotConverged {
        /// Which adjustment (e.g. `stage 1 bottom`, `corridor 3`, `global`).
        stage: String,
        /// How the engine's iterations ended.
        status: crate::engine::Status,
        /// When the engine solved a stage 1 in place of the reduced 4N+1 solver: why, as
        /// [`super::stages::Stage1::fallback`] says it.
        fallback: Option<String>,
    },
    /// A measured end tree of a stage-2 corridor (`Stage2Ends::Measured`) has no usable
    /// covariance.
    #[error("{tree}: {reason}")]
    EndTree {
        /// Which end tree, e.g. `stage-2 corridor 3, q_0 (stage-1 bottom tree 4)`.
        tree: String,
        /// What is wrong with its covariance.
        reason: String,
    },
    /// A settings value is out of range.
    #[error("invalid grove setting `{field}`: {reason}")]
    InvalidSettings {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Reading or writing a measurement set as JSON failed.
    #[error("measurement set JSON: {0}")]
    Json(String),
    /// Reading the corner trees as JSON failed.
    #[error("corner trees JSON: {0}")]
    CornersJson(String),
    /// The reduced 4N+1 solver refused a stage-1 corridor's input.
    #[error("{stage}: the reduced 4N+1 solver refused the corridor: {source}")]
    Reduced {
        /// Which stage (`stage-1 bottom` or `stage-1 top`).
        stage: String,
        /// Its error.
        source: super::reduced::Error,
    },
    /// The engine refused the problem.
    #[error(transparent)]
    Engine(#[from] crate::engine::Error),
    /// Exact quantities could not be computed from a grove.
    #[error(transparent)]
    Geometry(#[from] CorridorGeometryError),
}
