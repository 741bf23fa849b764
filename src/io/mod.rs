//! File formats: scan logs, GeoJSON, CSV.
