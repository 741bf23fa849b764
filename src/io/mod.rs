//! File formats: scan logs, GeoJSON, CSV.

pub mod scan_log;
