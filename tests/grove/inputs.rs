//! Inputs of the CLI tests written to a temporary directory.
#![allow(clippy::unwrap_used)]

/// A fresh temporary directory `olivar-grove-{name}-{pid}` holding `m.json` (the measurement
/// set) and `c.json` (the corners), the inputs of `olivar adjust`.
pub(crate) fn input_dir(
    name: &str,
    ms: &olivar::grove::MeasurementSet,
    corners: &olivar::grove::CornerTrees,
) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("olivar-grove-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("m.json"), ms.to_json().unwrap()).unwrap();
    std::fs::write(d.join("c.json"), serde_json::to_string(corners).unwrap()).unwrap();
    d
}
