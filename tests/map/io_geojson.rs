#![allow(clippy::unwrap_used, missing_docs)]
//! GeoJSON export: valid RFC 7946 through the geojson crate, WGS84 round trip to millimetres.

use olivar::grove::{MappedTree, TreeId, TreeMap};
use olivar::io::{LocalFrame, csv_rows, write_csv, write_geojson};

/// A 3 x 4 map whose trees reach `far` metres from the frame's origin (east and north, and
/// negative ones).
fn map_reaching(far: f64) -> TreeMap {
    let mut trees = Vec::new();
    for row in 0..3 {
        for pos in 0..4 {
            let east = 6.0 * row as f64 + far * (row as f64 - 1.0);
            let north = 4.0 * pos as f64 + far * (pos as f64 - 1.5) / 1.5;
            trees.push(MappedTree {
                id: TreeId { row, pos },
                pos: [east + 0.0123, north - 0.0456],
                cov: Some([[1e-4, 2e-5], [2e-5, 4e-4]]),
                estimates: 1,
                fictitious: row == 1 && pos == 2,
                flagged: false,
            });
        }
    }
    TreeMap {
        rows: 3,
        trees_per_row: 4,
        trees,
    }
}

fn map() -> TreeMap {
    map_reaching(0.0)
}

#[test]
fn geojson_is_valid_rfc7946_and_round_trips_to_millimetres() {
    let dir = std::env::temp_dir().join(format!("olivar-io-geojson-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("map.geojson");
    let frame = LocalFrame::new(-31.62, -68.54).unwrap();
    // Trees up to 5 km from the origin: the tangent-plane conversion must stay exact there.
    let m = map_reaching(5000.0);
    assert!(m.trees.iter().any(|t| t.pos[0].hypot(t.pos[1]) > 7000.0));
    write_geojson(&path, &m, &frame).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let gj: geojson::GeoJson = text.parse().unwrap();
    let geojson::GeoJson::FeatureCollection(fc) = gj else {
        panic!("not a FeatureCollection")
    };
    // The fictitious tree (1, 2) is not exported.
    assert_eq!(fc.features.len(), 11);
    assert!(!text.contains("\"1-2\""));
    for f in &fc.features {
        let g = f.geometry.as_ref().unwrap();
        let geojson::GeometryValue::Point { coordinates } = &g.value else {
            panic!("not a point")
        };
        let (lon, lat) = (coordinates[0], coordinates[1]);
        // RFC 7946: longitude first, WGS84 degrees.
        assert!((-69.0..-68.0).contains(&lon) && (-32.0..-31.0).contains(&lat));
        let id = f.property("tree_id").unwrap().as_str().unwrap().to_string();
        let (r, p) = id.split_once('-').unwrap();
        let t = &m.trees[r.parse::<usize>().unwrap() * 4 + p.parse::<usize>().unwrap()];
        let back = frame.to_local(lat, lon);
        // 7 decimals: within about 6 mm of the estimate.
        assert!(
            (back[0] - t.pos[0]).abs() < 0.006 && (back[1] - t.pos[1]).abs() < 0.006,
            "{id}: {back:?} vs {:?}",
            t.pos
        );
        assert!(f.property("ellipse_a_m").unwrap().as_f64().unwrap() > 0.0);
    }
    // Full precision conversion round-trips to far below a millimetre.
    for t in &m.trees {
        let (lat, lon) = frame.to_wgs84(t.pos);
        let b = frame.to_local(lat, lon);
        assert!((b[0] - t.pos[0]).abs() < 1e-3 && (b[1] - t.pos[1]).abs() < 1e-3);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn csv_has_one_row_per_real_tree_with_latlon() {
    let dir = std::env::temp_dir().join(format!("olivar-io-csv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frame = LocalFrame::new(45.0, 7.0).unwrap();
    let m = map();
    let path = dir.join("map.csv");
    write_csv(&path, &m, Some(&frame)).unwrap();
    let mut rd = csv::Reader::from_path(&path).unwrap();
    let headers = rd.headers().unwrap().clone();
    assert_eq!(&headers[0], "tree_id");
    assert!(headers.iter().any(|h| h == "lat") && headers.iter().any(|h| h == "sigma_e_m"));
    assert_eq!(rd.records().count(), 11);
    let local = csv_rows(&m, None);
    assert!(local.iter().all(|r| r.lat.is_none() && r.lon.is_none()));
    assert!((local[0].sigma_e_m.unwrap() - 0.01).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).ok();
}
