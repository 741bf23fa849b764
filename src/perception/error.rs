//! Errors of the perception module.

/// Why a scan or a perception setting was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A scan's geometry is unusable.
    #[error("invalid scan at stamp {stamp_s} s: {why}")]
    InvalidScan {
        /// Time stamp of the scan.
        stamp_s: f64,
        /// What is wrong.
        why: String,
    },
    /// A perception setting is out of range.
    #[error("invalid perception setting `{what}`: {why}")]
    InvalidSettings {
        /// The setting's name.
        what: &'static str,
        /// Why it is rejected.
        why: String,
    },
    /// The cosine-density fit got fewer samples than it needs.
    #[error("the cosine-density fit needs at least {need} samples, got {got}")]
    TooFewSamples {
        /// Needed.
        need: usize,
        /// Given.
        got: usize,
    },
}
