//! Pictures: the map with true and estimated trees and error ellipses (like the paper's Fig.
//! 11a) and the error histogram (Fig. 11b), as SVG and PNG.
//!
//! A picture is first built as a [`Scene`] of pixel-space primitives, then rendered twice: to
//! SVG by hand (with text) and to PNG with plotters' bitmap backend (shapes only: plotters
//! would need system fonts for text, so the PNG has no labels; the SVG has them).

use super::accuracy::Error;
use crate::grove::{Grove, TreeMap};
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

/// RGB colour.
type Rgb = (u8, u8, u8);

#[derive(Debug, Clone)]
enum Item {
    Circle {
        c: (f64, f64),
        r: f64,
        stroke: Rgb,
        fill: Option<Rgb>,
    },
    Line {
        a: (f64, f64),
        b: (f64, f64),
        color: Rgb,
        width: f64,
    },
    Polygon {
        pts: Vec<(f64, f64)>,
        stroke: Rgb,
    },
    Rect {
        a: (f64, f64),
        b: (f64, f64),
        fill: Rgb,
    },
    Text {
        at: (f64, f64),
        text: String,
        size: f64,
        anchor: &'static str,
    },
}

/// A picture in pixel coordinates (origin top left).
#[derive(Debug, Clone)]
pub struct Scene {
    width: u32,
    height: u32,
    items: Vec<Item>,
}

fn hex(c: Rgb) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl Scene {
    /// The SVG document.
    pub fn to_svg(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif">"#,
            w = self.width,
            h = self.height
        );
        let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
        for it in &self.items {
            let _ = match it {
                Item::Circle { c, r, stroke, fill } => writeln!(
                    s,
                    r#"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" stroke="{}" fill="{}"/>"#,
                    c.0,
                    c.1,
                    r,
                    hex(*stroke),
                    fill.map_or("none".to_string(), hex)
                ),
                Item::Line { a, b, color, width } => writeln!(
                    s,
                    r#"<line x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}" stroke="{}" stroke-width="{width}"/>"#,
                    a.0,
                    a.1,
                    b.0,
                    b.1,
                    hex(*color)
                ),
                Item::Polygon { pts, stroke } => {
                    let p: Vec<String> = pts
                        .iter()
                        .map(|p| format!("{:.2},{:.2}", p.0, p.1))
                        .collect();
                    writeln!(
                        s,
                        r#"<polygon points="{}" stroke="{}" fill="none"/>"#,
                        p.join(" "),
                        hex(*stroke)
                    )
                }
                Item::Rect { a, b, fill } => writeln!(
                    s,
                    r#"<rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="{}"/>"#,
                    a.0.min(b.0),
                    a.1.min(b.1),
                    (b.0 - a.0).abs(),
                    (b.1 - a.1).abs(),
                    hex(*fill)
                ),
                Item::Text {
                    at,
                    text,
                    size,
                    anchor,
                } => writeln!(
                    s,
                    r#"<text x="{:.2}" y="{:.2}" font-size="{size}" text-anchor="{anchor}">{}</text>"#,
                    at.0,
                    at.1,
                    esc(text)
                ),
            };
        }
        s.push_str("</svg>\n");
        s
    }

    /// Render to a PNG file (shapes only).
    pub fn write_png(&self, path: &Path) -> Result<(), Error> {
        let err = |e: &dyn std::fmt::Display| Error::Picture {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let root = BitMapBackend::new(path, (self.width, self.height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let col = |c: Rgb| RGBColor(c.0, c.1, c.2);
        let px = |p: (f64, f64)| (p.0.round() as i32, p.1.round() as i32);
        for it in &self.items {
            let r = match it {
                Item::Circle { c, r, stroke, fill } => {
                    let rad = r.round().max(1.0) as i32;
                    if let Some(f) = fill {
                        root.draw(&Circle::new(px(*c), rad, col(*f).filled()))
                            .map_err(|e| err(&e))?;
                    }
                    root.draw(&Circle::new(px(*c), rad, col(*stroke)))
                }
                Item::Line { a, b, color, width } => root.draw(&PathElement::new(
                    vec![px(*a), px(*b)],
                    col(*color).stroke_width(width.round().max(1.0) as u32),
                )),
                Item::Polygon { pts, stroke } => {
                    let mut v: Vec<(i32, i32)> = pts.iter().map(|p| px(*p)).collect();
                    if let Some(&f) = v.first() {
                        v.push(f);
                    }
                    root.draw(&PathElement::new(v, col(*stroke)))
                }
                Item::Rect { a, b, fill } => {
                    root.draw(&Rectangle::new([px(*a), px(*b)], col(*fill).filled()))
                }
                Item::Text { .. } => Ok(()),
            };
            r.map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))
    }

    /// Write the SVG to a file.
    pub fn write_svg(&self, path: &Path) -> Result<(), Error> {
        std::fs::write(path, self.to_svg()).map_err(|e| Error::Picture {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

const GREY: Rgb = (150, 150, 150);
const RED: Rgb = (200, 30, 30);
const BLUE: Rgb = (30, 80, 200);
const BLACK_: Rgb = (0, 0, 0);

/// `x` rounded to a "nice" number 1, 2, 2.5 or 5 times a power of ten (at least `x`'s
/// order of magnitude; 1 for a non-positive or non-finite `x`).
fn nice(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    let k = [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .min_by(|a, b| (a - m).abs().total_cmp(&(b - m).abs()))
        .unwrap_or(1.0);
    k * p
}

/// The exaggeration of error vectors and ellipses in [`map_scene`], chosen from the data: the
/// 95th percentile of `lengths_m` (error vector lengths and 95 % ellipse semi-major axes)
/// drawn at 20 % of the tree spacing, rounded to a nice number (at least 1).
pub fn map_exaggeration(lengths_m: &[f64], spacing_m: f64) -> f64 {
    let mut v: Vec<f64> = lengths_m
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    if v.is_empty() || !(spacing_m.is_finite() && spacing_m > 0.0) {
        return 1.0;
    }
    v.sort_by(f64::total_cmp);
    let p95 = v[((v.len() - 1) as f64 * 0.95).round() as usize];
    nice(0.2 * spacing_m / p95).max(1.0)
}

/// The bin width of [`histogram_scene`] chosen from the data, centimetres: about 15 bins from
/// 0 to the largest error, rounded to a nice width.
pub fn histogram_bin_cm(errors_m: &[f64]) -> f64 {
    let max_cm = errors_m
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max)
        * 100.0;
    if max_cm <= 0.0 {
        return 0.5;
    }
    nice(max_cm / 15.0)
}

/// The map picture: true trees (grey circles), estimates (red dots), error vectors (red lines)
/// and 95 % error ellipses (blue), both exaggerated by `exaggeration`.
pub fn map_scene(truth: Option<&Grove>, map: &TreeMap, exaggeration: f64, title: &str) -> Scene {
    let mut pts: Vec<[f64; 2]> = map.trees.iter().map(|t| t.pos).collect();
    if let Some(g) = truth {
        pts.extend(g.trees.iter().map(|t| t.pos));
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in pts.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1.0);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let long = 900.0;
    let scale = long / (x1 - x0).max(y1 - y0);
    let top = 50.0;
    let (w, h) = ((x1 - x0) * scale, (y1 - y0) * scale);
    let to = |p: [f64; 2]| ((p[0] - x0) * scale + 10.0, top + (y1 - p[1]) * scale);
    let mut items = vec![
        Item::Text {
            at: (10.0, 20.0),
            text: title.to_string(),
            size: 16.0,
            anchor: "start",
        },
        Item::Text {
            at: (10.0, 40.0),
            text: format!(
                "grey: true trees; red: estimates and error vectors; blue: 95 % error ellipses; errors and ellipses x{exaggeration}"
            ),
            size: 12.0,
            anchor: "start",
        },
    ];
    if let Some(g) = truth {
        for t in g.trees.iter().filter(|t| !t.missing) {
            items.push(Item::Circle {
                c: to(t.pos),
                r: (t.radius_m * scale).max(3.0),
                stroke: GREY,
                fill: None,
            });
        }
    }
    for m in map.trees.iter().filter(|t| !t.fictitious) {
        if let Some(tr) = truth.and_then(|g| g.tree(m.id)) {
            let e = [m.pos[0] - tr.pos[0], m.pos[1] - tr.pos[1]];
            let tip = [
                tr.pos[0] + exaggeration * e[0],
                tr.pos[1] + exaggeration * e[1],
            ];
            items.push(Item::Line {
                a: to(tr.pos),
                b: to(tip),
                color: RED,
                width: 1.5,
            });
        }
        if let Some(el) = m.cov.and_then(crate::io::ellipse) {
            let k = 2.448 * exaggeration;
            let (s, c) = el.orientation_rad.sin_cos();
            let poly = (0..36)
                .map(|i| {
                    let t = i as f64 * std::f64::consts::PI / 18.0;
                    let (u, v) = (k * el.semi_major_m * t.cos(), k * el.semi_minor_m * t.sin());
                    to([m.pos[0] + c * u - s * v, m.pos[1] + s * u + c * v])
                })
                .collect();
            items.push(Item::Polygon {
                pts: poly,
                stroke: BLUE,
            });
        }
        items.push(Item::Circle {
            c: to(m.pos),
            r: 1.5,
            stroke: RED,
            fill: Some(RED),
        });
    }
    Scene {
        width: (w + 20.0).ceil() as u32,
        height: (h + top + 10.0).ceil() as u32,
        items,
    }
}

/// The error histogram: counts of tree errors per bin of `bin_cm` centimetres.
pub fn histogram_scene(errors_m: &[f64], bin_cm: f64, title: &str) -> Scene {
    let (w, h) = (800.0, 450.0);
    let (left, right, top, bottom) = (60.0, 20.0, 50.0, 50.0);
    let max_cm = errors_m.iter().copied().fold(0.0, f64::max) * 100.0;
    let bins = ((max_cm / bin_cm).floor() as usize + 1).max(1);
    let mut counts = vec![0usize; bins];
    for e in errors_m {
        let b = ((e * 100.0 / bin_cm).floor().max(0.0) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let cmax = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let (pw, ph) = (w - left - right, h - top - bottom);
    let bw = pw / bins as f64;
    let mut items = vec![
        Item::Text {
            at: (left, 25.0),
            text: title.to_string(),
            size: 16.0,
            anchor: "start",
        },
        Item::Line {
            a: (left, top + ph),
            b: (left + pw, top + ph),
            color: BLACK_,
            width: 1.0,
        },
        Item::Line {
            a: (left, top),
            b: (left, top + ph),
            color: BLACK_,
            width: 1.0,
        },
        Item::Text {
            at: (left + pw / 2.0, h - 10.0),
            text: "position error (cm)".into(),
            size: 13.0,
            anchor: "middle",
        },
        Item::Text {
            at: (15.0, top - 10.0),
            text: "trees".into(),
            size: 13.0,
            anchor: "start",
        },
        Item::Text {
            at: (left - 5.0, top + 5.0),
            text: format!("{cmax}"),
            size: 11.0,
            anchor: "end",
        },
        Item::Text {
            at: (left - 5.0, top + ph),
            text: "0".into(),
            size: 11.0,
            anchor: "end",
        },
    ];
    let label_every = (bins / 10).max(1);
    for (i, &c) in counts.iter().enumerate() {
        let x = left + i as f64 * bw;
        let y = top + ph - ph * c as f64 / cmax;
        if c > 0 {
            items.push(Item::Rect {
                a: (x + 1.0, y),
                b: (x + bw - 1.0, top + ph),
                fill: BLUE,
            });
        }
        if i % label_every == 0 {
            items.push(Item::Text {
                at: (x, top + ph + 16.0),
                text: format!("{}", i as f64 * bin_cm),
                size: 11.0,
                anchor: "middle",
            });
        }
    }
    // The last edge.
    items.push(Item::Text {
        at: (left + bins as f64 * bw, top + ph + 16.0),
        text: format!("{}", bins as f64 * bin_cm),
        size: 11.0,
        anchor: "middle",
    });
    Scene {
        width: w as u32,
        height: h as u32,
        items,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exaggeration_puts_the_95th_percentile_at_a_fifth_of_the_spacing() {
        // Errors of 1-10 mm on a 4 m grid: the 95th percentile (~1 cm) drawn at 0.8 m.
        let lengths: Vec<f64> = (1..=20).map(|k| 0.0005 * k as f64).collect();
        let x = map_exaggeration(&lengths, 4.0);
        assert_eq!(x, 100.0);
        let p95 = 0.0095;
        assert!((0.1..0.4).contains(&(x * p95 / 4.0)), "{}", x * p95 / 4.0);
        // Huge errors are never shrunk; no data gives 1.
        assert_eq!(map_exaggeration(&[10.0], 4.0), 1.0);
        assert_eq!(map_exaggeration(&[], 4.0), 1.0);
    }

    #[test]
    fn histogram_bins_follow_the_range() {
        // Default-run errors of 0-1 cm: 0.5 cm bins made 2 bars; now ~15 bins.
        let errs: Vec<f64> = (0..100).map(|k| 0.0001 * k as f64).collect();
        let b = histogram_bin_cm(&errs);
        assert_eq!(b, 0.05);
        let bins = (0.99 / b).floor() as usize + 1;
        assert!((10..=25).contains(&bins), "{bins}");
        assert_eq!(histogram_bin_cm(&[0.3]), 2.0);
        // The last edge is labelled.
        let svg = histogram_scene(&errs, b, "t").to_svg();
        assert!(svg.contains(">1<"), "{svg}");
    }

    #[test]
    fn histogram_counts_every_error() {
        let errs = [0.001, 0.004, 0.006, 0.011, 0.019];
        let s = histogram_scene(&errs, 0.5, "t");
        let bars = s
            .items
            .iter()
            .filter(|i| matches!(i, Item::Rect { .. }))
            .count();
        // Bins of 0.5 cm: [0, 0.5): 2, [0.5, 1): 1, [1, 1.5): 1, [1.5, 2): 1.
        assert_eq!(bars, 4);
        let svg = s.to_svg();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("position error (cm)"));
    }
}
