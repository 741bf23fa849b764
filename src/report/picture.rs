//! Pictures: the map with true and estimated trees and error ellipses (like the paper's Fig.
//! 11a), the error histogram (Fig. 11b), the w-test plot of the standardized residuals, the
//! per-seed errors of repeated runs, and a general line plot (linear or log-log axes).
//!
//! A picture is built once as a [`Scene`] of pixel-space primitives, text included. The SVG
//! file is that scene written out; the PNG is the same SVG rendered by resvg with the DejaVu
//! Sans font embedded in the binary, so the two files show the same content and no system
//! font is needed.

use super::accuracy::Error;
use crate::grove::{Grove, TreeId, TreeMap};
use resvg::{tiny_skia, usvg};
use std::fmt::Write as _;
use std::ops::Range;
use std::path::Path;

/// RGB colour.
pub type Rgb = (u8, u8, u8);

/// Grey: true trees, grid lines' text.
pub const GREY: Rgb = (140, 140, 140);
/// Red: estimates, errors, flagged values, critical values.
pub const RED: Rgb = (200, 30, 30);
/// Blue: ellipses, bars, accepted values.
pub const BLUE: Rgb = (30, 80, 200);
/// Green: a third series.
pub const GREEN: Rgb = (20, 140, 60);
/// Orange: a fourth series.
pub const ORANGE: Rgb = (225, 120, 0);
/// Purple: a fifth series.
pub const PURPLE: Rgb = (120, 50, 160);
const BLACK: Rgb = (0, 0, 0);
const LIGHT: Rgb = (225, 225, 225);

/// Colours given to series in order by [`line_plot`] callers that have no preference.
pub const PALETTE: [Rgb; 5] = [BLUE, RED, GREEN, ORANGE, PURPLE];

#[derive(Debug, Clone)]
enum Item {
    Circle {
        c: (f64, f64),
        r: f64,
        stroke: Option<Rgb>,
        fill: Option<Rgb>,
    },
    Line {
        a: (f64, f64),
        b: (f64, f64),
        color: Rgb,
        width: f64,
        dashed: bool,
    },
    Path {
        pts: Vec<(f64, f64)>,
        color: Rgb,
        width: f64,
        closed: bool,
        dashed: bool,
    },
    Rect {
        a: (f64, f64),
        b: (f64, f64),
        fill: Option<Rgb>,
        stroke: Option<Rgb>,
    },
    Text {
        at: (f64, f64),
        text: String,
        size: f64,
        anchor: Anchor,
        bold: bool,
        vertical: bool,
    },
}

/// Horizontal anchoring of a text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Anchor {
    Start,
    Middle,
    End,
}

impl Anchor {
    fn svg(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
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

fn paint(c: Option<Rgb>) -> String {
    c.map_or_else(|| "none".to_string(), hex)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The one font of every picture: DejaVu Sans (regular and bold), embedded.
struct EmbeddedFont;

impl usvg::FontResolver for EmbeddedFont {
    fn select_font(&self, font: &usvg::Font) -> Option<usvg::FontKey> {
        Some(usvg::FontKey(u64::from(font.weight() >= 600)))
    }

    fn select_fallback(
        &self,
        _: char,
        _: &usvg::Font,
        _: &[usvg::FontKey],
    ) -> Option<usvg::FontKey> {
        None
    }

    fn load(&self, key: usvg::FontKey) -> Option<usvg::FontData> {
        let data = if key.0 == 1 {
            dejavu::sans::bold()
        } else {
            dejavu::sans::regular()
        };
        Some(usvg::FontData::new(data, 0))
    }
}

/// Largest side of a picture, pixels (the PNG's buffer is sized from it).
const MAX_SIDE: u32 = 8192;

impl Scene {
    fn new(width: f64, height: f64) -> Self {
        let side = |v: f64| (v.ceil().max(1.0) as u32).min(MAX_SIDE);
        Scene {
            width: side(width),
            height: side(height),
            items: Vec::new(),
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Every text of the picture, in drawing order.
    pub fn texts(&self) -> impl Iterator<Item = &str> {
        self.items.iter().filter_map(|i| match i {
            Item::Text { text, .. } => Some(text.as_str()),
            _ => None,
        })
    }

    fn text(&mut self, at: (f64, f64), text: impl Into<String>, size: f64, anchor: Anchor) {
        self.items.push(Item::Text {
            at,
            text: text.into(),
            size,
            anchor,
            bold: false,
            vertical: false,
        });
    }

    fn title(&mut self, at: (f64, f64), text: impl Into<String>) {
        self.items.push(Item::Text {
            at,
            text: text.into(),
            size: 17.0,
            anchor: Anchor::Start,
            bold: true,
            vertical: false,
        });
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), color: Rgb, width: f64, dashed: bool) {
        self.items.push(Item::Line {
            a,
            b,
            color,
            width,
            dashed,
        });
    }

    /// The SVG document.
    pub fn to_svg(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, sans-serif">"#,
            w = self.width,
            h = self.height
        );
        let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let dash = |d: bool| if d { r#" stroke-dasharray="6 4""# } else { "" };
        for it in &self.items {
            let _ = match it {
                Item::Circle { c, r, stroke, fill } => writeln!(
                    s,
                    r#"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" stroke="{}" fill="{}"/>"#,
                    c.0,
                    c.1,
                    r,
                    paint(*stroke),
                    paint(*fill)
                ),
                Item::Line {
                    a,
                    b,
                    color,
                    width,
                    dashed,
                } => writeln!(
                    s,
                    r#"<line x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}" stroke="{}" stroke-width="{width}"{}/>"#,
                    a.0,
                    a.1,
                    b.0,
                    b.1,
                    hex(*color),
                    dash(*dashed)
                ),
                Item::Path {
                    pts,
                    color,
                    width,
                    closed,
                    dashed,
                } => {
                    let p: Vec<String> = pts
                        .iter()
                        .map(|p| format!("{:.2},{:.2}", p.0, p.1))
                        .collect();
                    writeln!(
                        s,
                        r#"<{} points="{}" stroke="{}" stroke-width="{width}" fill="none"{}/>"#,
                        if *closed { "polygon" } else { "polyline" },
                        p.join(" "),
                        hex(*color),
                        dash(*dashed)
                    )
                }
                Item::Rect { a, b, fill, stroke } => writeln!(
                    s,
                    r#"<rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="{}" stroke="{}"/>"#,
                    a.0.min(b.0),
                    a.1.min(b.1),
                    (b.0 - a.0).abs(),
                    (b.1 - a.1).abs(),
                    paint(*fill),
                    paint(*stroke)
                ),
                Item::Text {
                    at,
                    text,
                    size,
                    anchor,
                    bold,
                    vertical,
                } => {
                    let weight = if *bold { r#" font-weight="bold""# } else { "" };
                    let rotate = if *vertical {
                        format!(r#" transform="rotate(-90 {:.2} {:.2})""#, at.0, at.1)
                    } else {
                        String::new()
                    };
                    writeln!(
                        s,
                        r#"<text x="{:.2}" y="{:.2}" font-size="{size}" text-anchor="{}"{weight}{rotate}>{}</text>"#,
                        at.0,
                        at.1,
                        anchor.svg(),
                        esc(text)
                    )
                }
            };
        }
        s.push_str("</svg>\n");
        s
    }

    /// The PNG file's bytes: [`Scene::to_svg`] rendered with the embedded font.
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        let opt = usvg::Options {
            font_family: "DejaVu Sans".into(),
            ..Default::default()
        };
        let resolvers = usvg::Resolvers {
            font: &EmbeddedFont,
            ..Default::default()
        };
        let tree = usvg::Tree::from_str(&self.to_svg(), &opt, &resolvers)
            .map_err(|e| format!("the picture's SVG did not parse: {e}"))?;
        let mut pixmap = tiny_skia::Pixmap::new(self.width, self.height).ok_or_else(|| {
            format!(
                "a {} x {} pixel picture cannot be allocated",
                self.width, self.height
            )
        })?;
        resvg::render(
            &tree,
            tiny_skia::Transform::identity(),
            &mut pixmap.as_mut(),
        );
        pixmap.encode_png().map_err(|e| e.to_string())
    }

    /// Render to a PNG file (the same content as the SVG).
    pub fn write_png(&self, path: &Path) -> Result<(), Error> {
        let err = |message: String| Error::Picture {
            path: path.display().to_string(),
            message,
        };
        let bytes = self.to_png().map_err(err)?;
        std::fs::write(path, bytes).map_err(|e| err(e.to_string()))
    }

    /// Write the SVG to a file.
    pub fn write_svg(&self, path: &Path) -> Result<(), Error> {
        std::fs::write(path, self.to_svg()).map_err(|e| Error::Picture {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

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

/// Decimals that print every multiple of `step` exactly (`0.25` -> 2, `5` -> 0).
fn decimals(step: f64) -> usize {
    (0..=9)
        .find(|&d| {
            let s = step * 10f64.powi(d);
            (s - s.round()).abs() < 1e-6 * s.abs().max(1.0)
        })
        .unwrap_or(9) as usize
}

/// `v` printed with `d` decimals, without a negative zero.
fn label(v: f64, d: usize) -> String {
    let s = format!("{v:.d$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// Ticks of a linear axis over `[lo, hi]`: about `target` multiples of a nice step, with
/// their labels (as many decimals as the step needs, the same for all).
pub fn linear_ticks(lo: f64, hi: f64, target: usize) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let step = nice((hi - lo) / target.max(1) as f64);
    let d = decimals(step);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            (v, label(v, d))
        })
        .collect()
}

/// Ticks of a log10 axis over `[lo, hi]` (both > 0): the powers of ten inside, labelled
/// (`0.01`, `1`, `1000`, `1e6`); when fewer than two fall inside, also 2 and 5 times them.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
        return Vec::new();
    }
    let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let fmt = |v: f64, e: i32| {
        if (-3..0).contains(&e) {
            label(v, (-e) as usize)
        } else if (0..6).contains(&e) {
            label(v, 0)
        } else {
            let m = v / 10f64.powi(e);
            if (m - 1.0).abs() < 1e-9 {
                format!("1e{e}")
            } else {
                format!("{}e{e}", label(m, 0))
            }
        }
    };
    let inside = |v: f64| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9);
    let decades: Vec<(f64, String)> = (a..=b)
        .map(|e| (10f64.powi(e), e))
        .filter(|(v, _)| inside(*v))
        .map(|(v, e)| (v, fmt(v, e)))
        .collect();
    if decades.len() >= 2 {
        return decades;
    }
    let mut v: Vec<(f64, String)> = (a..=b)
        .flat_map(|e| [1.0, 2.0, 5.0].map(|m| (m * 10f64.powi(e), e)))
        .filter(|(v, _)| inside(*v))
        .map(|(v, e)| (v, fmt(v, e)))
        .collect();
    v.dedup_by(|x, y| x.1 == y.1);
    v
}

/// One axis of a plot: its label (with the unit) and range; log10 when `log`.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Label, with the unit in parentheses.
    pub label: String,
    /// Lower end of the range (> 0 when `log`).
    pub lo: f64,
    /// Upper end of the range.
    pub hi: f64,
    /// Logarithmic (base 10).
    pub log: bool,
    /// Ticks at whole numbers only (a linear axis of counts or seeds).
    pub integer: bool,
}

impl Axis {
    /// A linear axis.
    pub fn linear(label: impl Into<String>, lo: f64, hi: f64) -> Self {
        Axis {
            label: label.into(),
            lo,
            hi,
            log: false,
            integer: false,
        }
    }

    /// A linear axis with ticks at whole numbers only.
    pub fn integer(label: impl Into<String>, lo: f64, hi: f64) -> Self {
        Axis {
            integer: true,
            ..Axis::linear(label, lo, hi)
        }
    }

    /// A log10 axis.
    pub fn log(label: impl Into<String>, lo: f64, hi: f64) -> Self {
        Axis {
            label: label.into(),
            lo,
            hi,
            log: true,
            integer: false,
        }
    }

    /// The range made usable: finite, non-empty, positive when logarithmic.
    fn sane(&self) -> Axis {
        let mut a = self.clone();
        if a.log {
            if !(a.lo.is_finite() && a.lo > 0.0) {
                a.lo = if a.hi.is_finite() && a.hi > 0.0 {
                    a.hi / 10.0
                } else {
                    1.0
                };
            }
            if !(a.hi.is_finite() && a.hi > a.lo) {
                a.hi = a.lo * 10.0;
            }
        } else {
            if !a.lo.is_finite() {
                a.lo = 0.0;
            }
            if !(a.hi.is_finite() && a.hi > a.lo) {
                a.hi = a.lo + 1.0;
            }
        }
        a
    }

    fn t(&self, v: f64) -> f64 {
        if self.log {
            (v.max(f64::MIN_POSITIVE).log10() - self.lo.log10())
                / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    fn ticks(&self, target: usize) -> Vec<(f64, String)> {
        if self.log {
            log_ticks(self.lo, self.hi)
        } else if self.integer {
            let step = nice((self.hi - self.lo) / target.max(1) as f64)
                .max(1.0)
                .round();
            let (a, b) = (
                (self.lo / step).ceil() as i64,
                (self.hi / step).floor() as i64,
            );
            (a..=b)
                .map(|k| {
                    let v = k as f64 * step;
                    (v, label(v, 0))
                })
                .collect()
        } else {
            linear_ticks(self.lo, self.hi, target)
        }
    }
}

/// A plot frame: the pixel rectangle of the data area and its two axes.
struct Frame {
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    x: Axis,
    y: Axis,
}

impl Frame {
    fn new(left: f64, top: f64, width: f64, height: f64, x: &Axis, y: &Axis) -> Self {
        Frame {
            left,
            top,
            width,
            height,
            x: x.sane(),
            y: y.sane(),
        }
    }

    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.left + self.x.t(x) * self.width,
            self.top + (1.0 - self.y.t(y)) * self.height,
        )
    }

    fn bottom(&self) -> f64 {
        self.top + self.height
    }

    /// Grid lines, the box, ticks with labels and both axis labels.
    fn draw(&self, s: &mut Scene) {
        let (l, t, r, b) = (self.left, self.top, self.left + self.width, self.bottom());
        let xt = self.x.ticks(((self.width / 90.0) as usize).clamp(2, 10));
        let yt = self.y.ticks(((self.height / 60.0) as usize).clamp(2, 8));
        for (v, text) in &xt {
            let (x, _) = self.px(*v, self.y.lo);
            s.line((x, t), (x, b), LIGHT, 1.0, false);
            s.line((x, b), (x, b + 5.0), BLACK, 1.0, false);
            s.text((x, b + 18.0), text.clone(), 12.0, Anchor::Middle);
        }
        for (v, text) in &yt {
            let (_, y) = self.px(self.x.lo, *v);
            s.line((l, y), (r, y), LIGHT, 1.0, false);
            s.line((l - 5.0, y), (l, y), BLACK, 1.0, false);
            s.text((l - 8.0, y + 4.0), text.clone(), 12.0, Anchor::End);
        }
        s.items.push(Item::Rect {
            a: (l, t),
            b: (r, b),
            fill: None,
            stroke: Some(BLACK),
        });
        s.text(
            (l + self.width / 2.0, b + 38.0),
            self.x.label.clone(),
            13.0,
            Anchor::Middle,
        );
        s.items.push(Item::Text {
            at: (l - 52.0, t + self.height / 2.0),
            text: self.y.label.clone(),
            size: 13.0,
            anchor: Anchor::Middle,
            bold: false,
            vertical: true,
        });
    }
}

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy)]
enum Mark {
    Ring(Rgb),
    Dot(Rgb),
    Line(Rgb, bool),
    Ellipse(Rgb),
}

/// A legend, one entry per line from `(x, y)` (the first line's baseline); returns the
/// baseline below the last entry.
fn legend(s: &mut Scene, x: f64, y: f64, entries: &[(Mark, String)]) -> f64 {
    let mut y = y;
    for (mark, text) in entries {
        let c = (x + 10.0, y - 4.0);
        match *mark {
            Mark::Ring(col) => s.items.push(Item::Circle {
                c,
                r: 5.0,
                stroke: Some(col),
                fill: None,
            }),
            Mark::Dot(col) => s.items.push(Item::Circle {
                c,
                r: 3.0,
                stroke: None,
                fill: Some(col),
            }),
            Mark::Line(col, dashed) => {
                s.line((x, c.1), (x + 20.0, c.1), col, 2.0, dashed);
            }
            Mark::Ellipse(col) => s.items.push(Item::Path {
                pts: (0..24)
                    .map(|i| {
                        let a = i as f64 * std::f64::consts::PI / 12.0;
                        (c.0 + 9.0 * a.cos(), c.1 + 4.5 * a.sin())
                    })
                    .collect(),
                color: col,
                width: 1.0,
                closed: true,
                dashed: false,
            }),
        }
        s.text((x + 28.0, y), text.clone(), 12.0, Anchor::Start);
        y += 18.0;
    }
    y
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

/// Chi-square quantile of a 2-D error ellipse at 95 %: `sqrt(-2 ln 0.05)`.
const ELLIPSE_95: f64 = 2.447_746_830_680_816;

/// The map picture: true trees (grey rings), estimates (red dots), error vectors (red lines)
/// and 95 % error ellipses (blue), both exaggerated by `exaggeration`; axes in metres of the
/// local frame, a scale bar, and a legend that states the exaggeration.
pub fn map_scene(truth: Option<&Grove>, map: &TreeMap, exaggeration: f64, title: &str) -> Scene {
    let placed = map.trees.iter().filter(|t| !t.fictitious).count();
    let subtitle = format!(
        "{placed} trees, {} rows x {} per row; local frame",
        map.rows, map.trees_per_row
    );
    map_scene_of(truth, map, exaggeration, title, &subtitle, &|_| true)
}

/// Whether the whole map picture of [`map_scene`] draws trees `spacing_m` apart closer than
/// 25 pixels, too close to read their ellipses and error vectors: then a
/// [`map_detail_scene`] should go with it.
pub fn map_wants_detail(map: &TreeMap, spacing_m: f64) -> bool {
    let Some((x0, x1, y0, y1)) = finite_bounds(map.trees.iter().map(|t| t.pos)) else {
        return false;
    };
    if !(spacing_m.is_finite() && spacing_m > 0.0) {
        return false;
    }
    // As in `map_scene_of`: the longer side, padded, spans `MAP_SIDE_PX`.
    let long = (x1 - x0).max(y1 - y0) + 2.0 * map_pad(x1 - x0, y1 - y0);
    spacing_m * MAP_SIDE_PX / long < 25.0
}

/// Pixels the longer side of a map picture's frame spans.
const MAP_SIDE_PX: f64 = 900.0;

/// The margin a map picture leaves around the trees' extent `w x h` (metres).
fn map_pad(w: f64, h: f64) -> f64 {
    0.05 * w.max(h).max(1.0)
}

/// `(x0, x1, y0, y1)` spanned by the finite points; `None` when there is none.
fn finite_bounds(pts: impl Iterator<Item = [f64; 2]>) -> Option<(f64, f64, f64, f64)> {
    pts.filter(|p| p[0].is_finite() && p[1].is_finite())
        .fold(None, |b, p| {
            let (x0, x1, y0, y1) = b.unwrap_or((p[0], p[0], p[1], p[1]));
            Some((x0.min(p[0]), x1.max(p[0]), y0.min(p[1]), y1.max(p[1])))
        })
}

/// Rows and positions along the row of the [`map_detail_scene`] window: `size x size` grid
/// sites (clipped to the grove) centred on the placed tree with the largest error against
/// `truth` (without truth: the largest 95 % ellipse), and that tree. `None` for an empty map.
pub fn detail_window(
    truth: Option<&Grove>,
    map: &TreeMap,
    size: usize,
) -> Option<(Range<usize>, Range<usize>, TreeId)> {
    let badness = |m: &crate::grove::MappedTree| -> f64 {
        let v = match truth.and_then(|g| g.tree(m.id)) {
            Some(t) => (m.pos[0] - t.pos[0]).hypot(m.pos[1] - t.pos[1]),
            None => m
                .cov
                .and_then(crate::io::ellipse)
                .map_or(0.0, |e| e.semi_major_m),
        };
        if v.is_finite() { v } else { 0.0 }
    };
    let worst = map
        .trees
        .iter()
        .filter(|m| !m.fictitious)
        .max_by(|a, b| badness(a).total_cmp(&badness(b)))?;
    let clip = |c: usize, n: usize| {
        let size = size.clamp(1, n.max(1));
        let lo = c.saturating_sub(size / 2).min(n.saturating_sub(size));
        lo..lo + size
    };
    Some((
        clip(worst.id.row, map.rows),
        clip(worst.id.pos, map.trees_per_row),
        worst.id,
    ))
}

/// A detail of the map picture: the grid sites in `rows x pos` only (0-based, half-open), drawn
/// as [`map_scene`] draws the whole map, for groves whose full picture is too small to show
/// ellipses and error vectors. `worst` is named in the subtitle.
pub fn map_detail_scene(
    truth: Option<&Grove>,
    map: &TreeMap,
    exaggeration: f64,
    title: &str,
    (rows, pos, worst): (Range<usize>, Range<usize>, TreeId),
) -> Scene {
    let what = if truth.is_some() {
        "largest error"
    } else {
        "largest ellipse"
    };
    let subtitle = format!(
        "rows {}-{} x trees {}-{} of {} x {}, around row {} tree {} ({what})",
        rows.start,
        rows.end.saturating_sub(1),
        pos.start,
        pos.end.saturating_sub(1),
        map.rows,
        map.trees_per_row,
        worst.row,
        worst.pos
    );
    let keep = move |id: TreeId| rows.contains(&id.row) && pos.contains(&id.pos);
    map_scene_of(truth, map, exaggeration, title, &subtitle, &keep)
}

fn map_scene_of(
    truth: Option<&Grove>,
    map: &TreeMap,
    exaggeration: f64,
    title: &str,
    subtitle: &str,
    keep: &dyn Fn(TreeId) -> bool,
) -> Scene {
    let mut pts: Vec<[f64; 2]> = map
        .trees
        .iter()
        .filter(|t| keep(t.id))
        .map(|t| t.pos)
        .collect();
    if let Some(g) = truth {
        pts.extend(g.trees.iter().filter(|t| keep(t.id)).map(|t| t.pos));
    }
    let (x0, x1, y0, y1) = finite_bounds(pts.iter().copied()).unwrap_or((0.0, 1.0, 0.0, 1.0));
    // Equal scales on both axes; the short side padded to at least a quarter of the long one.
    let pad = map_pad(x1 - x0, y1 - y0);
    let (mut x0, mut x1, mut y0, mut y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let long = (x1 - x0).max(y1 - y0);
    if x1 - x0 < long / 4.0 {
        let c = 0.5 * (x0 + x1);
        (x0, x1) = (c - long / 8.0, c + long / 8.0);
    }
    if y1 - y0 < long / 4.0 {
        let c = 0.5 * (y0 + y1);
        (y0, y1) = (c - long / 8.0, c + long / 8.0);
    }
    let scale = MAP_SIDE_PX / long;
    let (pw, ph) = ((x1 - x0) * scale, (y1 - y0) * scale);
    let (left, top) = (80.0, 60.0);
    let width = (left + pw + 30.0).max(560.0);
    let legend_rows = 2.0 + if truth.is_some() { 2.0 } else { 0.0 };
    let height = top + ph + 60.0 + 18.0 * legend_rows + 20.0;
    let mut s = Scene::new(width, height);
    s.title((left, 28.0), title);
    s.text((left, 46.0), subtitle, 12.0, Anchor::Start);
    let f = Frame::new(
        left,
        top,
        pw,
        ph,
        &Axis::linear("x (m)", x0, x1),
        &Axis::linear("y (m)", y0, y1),
    );
    f.draw(&mut s);
    let to = |p: [f64; 2]| f.px(p[0], p[1]);
    if let Some(g) = truth {
        for t in g.trees.iter().filter(|t| !t.missing && keep(t.id)) {
            s.items.push(Item::Circle {
                c: to(t.pos),
                r: (t.radius_m * scale).max(3.0),
                stroke: Some(GREY),
                fill: None,
            });
        }
    }
    for m in map.trees.iter().filter(|t| !t.fictitious && keep(t.id)) {
        if let Some(tr) = truth.and_then(|g| g.tree(m.id)) {
            let e = [m.pos[0] - tr.pos[0], m.pos[1] - tr.pos[1]];
            let tip = [
                tr.pos[0] + exaggeration * e[0],
                tr.pos[1] + exaggeration * e[1],
            ];
            s.line(to(tr.pos), to(tip), RED, 1.5, false);
        }
        if let Some(el) = m.cov.and_then(crate::io::ellipse) {
            let k = ELLIPSE_95 * exaggeration;
            let (sn, cs) = el.orientation_rad.sin_cos();
            let pts = (0..36)
                .map(|i| {
                    let t = i as f64 * std::f64::consts::PI / 18.0;
                    let (u, v) = (k * el.semi_major_m * t.cos(), k * el.semi_minor_m * t.sin());
                    to([m.pos[0] + cs * u - sn * v, m.pos[1] + sn * u + cs * v])
                })
                .collect();
            s.items.push(Item::Path {
                pts,
                color: BLUE,
                width: 1.0,
                closed: true,
                dashed: false,
            });
        }
        s.items.push(Item::Circle {
            c: to(m.pos),
            r: 1.8,
            stroke: None,
            fill: Some(RED),
        });
    }
    // Scale bar, bottom left inside the frame: a nice length near a fifth of the width.
    let bar_m = nice((x1 - x0) / 5.0);
    let (bx, by) = (left + 12.0, top + ph - 14.0);
    s.items.push(Item::Rect {
        a: (bx - 4.0, by - 18.0),
        b: (bx + bar_m * scale + 4.0, by + 6.0),
        fill: Some((255, 255, 255)),
        stroke: None,
    });
    s.line((bx, by), (bx + bar_m * scale, by), BLACK, 3.0, false);
    s.line((bx, by - 5.0), (bx, by + 3.0), BLACK, 1.0, false);
    let bx1 = bx + bar_m * scale;
    s.line((bx1, by - 5.0), (bx1, by + 3.0), BLACK, 1.0, false);
    s.text(
        (bx + bar_m * scale / 2.0, by - 7.0),
        format!("{} m", label(bar_m, decimals(bar_m))),
        12.0,
        Anchor::Middle,
    );
    // Legend below the axis label.
    let x_str = label(exaggeration, decimals(exaggeration));
    let cm_on_map = exaggeration / 100.0;
    let mut entries = Vec::new();
    if truth.is_some() {
        entries.push((Mark::Ring(GREY), "true trunk (to scale)".to_string()));
    }
    entries.push((Mark::Dot(RED), "estimated trunk centre".to_string()));
    if truth.is_some() {
        entries.push((
            Mark::Line(RED, false),
            format!(
                "error vector, drawn x{x_str} (1 cm of error = {} m on the map)",
                label(cm_on_map, decimals(cm_on_map))
            ),
        ));
    }
    if map
        .trees
        .iter()
        .any(|m| !m.fictitious && keep(m.id) && m.cov.is_some())
    {
        entries.push((
            Mark::Ellipse(BLUE),
            format!("95 % error ellipse, drawn x{x_str}"),
        ));
    }
    legend(&mut s, left, top + ph + 62.0, &entries);
    s
}

/// The error histogram: counts of tree errors per bin of `bin_cm` centimetres, with the
/// number of trees, their mean and largest error in the subtitle.
pub fn histogram_scene(errors_m: &[f64], bin_cm: f64, title: &str) -> Scene {
    let bin_cm = if bin_cm.is_finite() && bin_cm > 0.0 {
        bin_cm
    } else {
        histogram_bin_cm(errors_m)
    };
    let errs: Vec<f64> = errors_m.iter().copied().filter(|e| e.is_finite()).collect();
    let max_cm = errs.iter().copied().fold(0.0, f64::max) * 100.0;
    let bins = ((max_cm / bin_cm).floor() as usize + 1).clamp(1, 1000);
    let mut counts = vec![0usize; bins];
    for e in &errs {
        let b = ((e * 100.0 / bin_cm).floor().max(0.0) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let cmax = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let (w, h) = (800.0, 470.0);
    let (left, top) = (80.0, 70.0);
    let (pw, ph) = (w - left - 30.0, h - top - 60.0);
    let mut s = Scene::new(w, h);
    s.title((left, 28.0), title);
    let mean = if errs.is_empty() {
        0.0
    } else {
        errs.iter().sum::<f64>() / errs.len() as f64 * 100.0
    };
    s.text(
        (left, 48.0),
        format!(
            "{} trees; mean {:.2} cm, max {:.2} cm; bins of {} cm",
            errs.len(),
            mean,
            max_cm,
            label(bin_cm, decimals(bin_cm))
        ),
        12.0,
        Anchor::Start,
    );
    let f = Frame::new(
        left,
        top,
        pw,
        ph,
        &Axis::linear("position error (cm)", 0.0, bins as f64 * bin_cm),
        &Axis::linear("trees", 0.0, cmax * 1.05),
    );
    f.draw(&mut s);
    for (i, &c) in counts.iter().enumerate() {
        if c > 0 {
            let a = f.px(i as f64 * bin_cm, c as f64);
            let b = f.px((i + 1) as f64 * bin_cm, 0.0);
            s.items.push(Item::Rect {
                a: (a.0 + 1.0, a.1),
                b: (b.0 - 1.0, b.1),
                fill: Some(BLUE),
                stroke: None,
            });
        }
    }
    s
}

/// The w-test plot: each measurement's standardized residual `w` (in the order given), with
/// Baarda's per-measurement critical value `+-per_test` (dashed orange) and, when given, the
/// family-wise critical value `+-family` that trees are blamed on (dashed red); values beyond
/// the per-measurement one are orange, beyond the family-wise one red.
pub fn wtest_scene(w: &[f64], per_test: f64, family: Option<f64>, title: &str) -> Scene {
    let family = family.filter(|f| f.is_finite() && *f > 0.0);
    let (wd, h) = (900.0, 538.0);
    let (left, top) = (80.0, 70.0);
    let (pw, ph) = (wd - left - 30.0, h - top - 60.0 - 5.0 * 18.0);
    let mut s = Scene::new(wd, h);
    s.title((left, 28.0), title);
    let finite: Vec<(usize, f64)> = w
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .collect();
    let count = |c: f64| finite.iter().filter(|(_, v)| v.abs() > c).count();
    let mut sub = format!(
        "{} measurements tested; {} beyond the per-measurement value",
        finite.len(),
        count(per_test)
    );
    if let Some(f) = family {
        let _ = write!(sub, ", {} beyond the family-wise value", count(f));
    }
    s.text((left, 48.0), sub, 12.0, Anchor::Start);
    let wmax = finite
        .iter()
        .map(|(_, v)| v.abs())
        .fold(per_test.max(family.unwrap_or(0.0)) * 1.2, f64::max)
        .max(1.0);
    let n = w.len().max(1) as f64;
    let f = Frame::new(
        left,
        top,
        pw,
        ph,
        &Axis::linear("measurement (in measurement-set order)", 0.0, n),
        &Axis::linear("w (standardized residual)", -wmax, wmax),
    );
    f.draw(&mut s);
    let beyond_family = |v: f64| family.is_some_and(|c| v.abs() > c);
    for &(i, v) in &finite {
        let color = if beyond_family(v) {
            RED
        } else if v.abs() > per_test {
            ORANGE
        } else {
            BLUE
        };
        s.items.push(Item::Circle {
            c: f.px(i as f64 + 0.5, v),
            r: if color == BLUE { 1.5 } else { 2.5 },
            stroke: None,
            fill: Some(color),
        });
    }
    let mut entries = vec![(Mark::Dot(BLUE), "within the critical values".to_string())];
    let beyond_test = finite
        .iter()
        .any(|&(_, v)| v.abs() > per_test && !beyond_family(v));
    if beyond_test {
        let text = "beyond the per-measurement value".to_string();
        entries.push((Mark::Dot(ORANGE), text));
    }
    if finite.iter().any(|&(_, v)| beyond_family(v)) {
        entries.push((Mark::Dot(RED), "beyond the family-wise value".to_string()));
    }
    let mut hline = |c: f64, color: Rgb, text: String| {
        if c.is_finite() && c > 0.0 {
            for v in [c, -c] {
                s.line(f.px(0.0, v), f.px(n, v), color, 1.5, true);
            }
            entries.push((Mark::Line(color, true), text));
        }
    };
    hline(
        per_test,
        ORANGE,
        format!("per-measurement critical value +-{per_test:.2} (Baarda, alpha = 0.1 % per test)"),
    );
    if let Some(c) = family {
        hline(
            c,
            RED,
            format!("family-wise critical value +-{c:.2}: trees are blamed beyond it"),
        );
    }
    legend(&mut s, left, f.bottom() + 62.0, &entries);
    s
}

/// One method's per-seed figures for [`seeds_scene`]: its name and `(seed, mean_cm, max_cm)`
/// for each run.
pub type SeedErrors = (String, Vec<(u64, f64, f64)>);

/// One series of a [`line_plot`].
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points `(x, y)` in data units, joined in order; non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: Rgb,
    /// Dashed line.
    pub dashed: bool,
}

/// A line plot of `series` on two axes (linear or log10), with markers at the points and a
/// legend below; `subtitle` is a line under the title (empty for none).
pub fn line_plot(title: &str, subtitle: &str, x: &Axis, y: &Axis, series: &[Series]) -> Scene {
    let (w, ph) = (800.0, 380.0);
    let (left, top) = (80.0, 70.0);
    let pw = w - left - 30.0;
    let h = top + ph + 62.0 + 18.0 * series.len() as f64 + 10.0;
    let mut s = Scene::new(w, h);
    s.title((left, 28.0), title);
    if !subtitle.is_empty() {
        s.text((left, 48.0), subtitle, 12.0, Anchor::Start);
    }
    let f = Frame::new(left, top, pw, ph, x, y);
    f.draw(&mut s);
    let ok = |&(a, b): &(f64, f64)| {
        a.is_finite() && b.is_finite() && (!f.x.log || a > 0.0) && (!f.y.log || b > 0.0)
    };
    for se in series {
        let pts: Vec<(f64, f64)> = se
            .points
            .iter()
            .filter(|p| ok(p))
            .map(|&(a, b)| f.px(a, b))
            .collect();
        if pts.len() > 1 {
            s.items.push(Item::Path {
                pts: pts.clone(),
                color: se.color,
                width: 2.0,
                closed: false,
                dashed: se.dashed,
            });
        }
        for c in pts {
            s.items.push(Item::Circle {
                c,
                r: 3.0,
                stroke: None,
                fill: Some(se.color),
            });
        }
    }
    let entries: Vec<(Mark, String)> = series
        .iter()
        .map(|se| (Mark::Line(se.color, se.dashed), se.label.clone()))
        .collect();
    legend(&mut s, left, f.bottom() + 62.0, &entries);
    s
}

/// Per-seed errors of repeated runs: for each method, the mean (solid) and largest (dashed)
/// tree error in centimetres against the seed, one [`SeedErrors`] per method.
pub fn seeds_scene(title: &str, methods: &[SeedErrors]) -> Scene {
    let seeds: Vec<u64> = methods
        .iter()
        .flat_map(|(_, v)| v.iter().map(|r| r.0))
        .collect();
    let (smin, smax) = (
        seeds.iter().copied().min().unwrap_or(0) as f64,
        seeds.iter().copied().max().unwrap_or(1) as f64,
    );
    let ymax = methods
        .iter()
        .flat_map(|(_, v)| v.iter().map(|r| r.2.max(r.1)))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let mut series = Vec::new();
    for (k, (name, runs)) in methods.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        series.push(Series {
            label: format!("{name}: mean error"),
            points: runs.iter().map(|r| (r.0 as f64, r.1)).collect(),
            color,
            dashed: false,
        });
        series.push(Series {
            label: format!("{name}: largest error"),
            points: runs.iter().map(|r| (r.0 as f64, r.2)).collect(),
            color,
            dashed: true,
        });
    }
    let pad = if smax > smin { 0.0 } else { 1.0 };
    line_plot(
        title,
        &format!("{} runs", seeds.len() / methods.len().max(1)),
        &Axis::integer("seed", smin - pad - 0.25, smax + pad + 0.25),
        &Axis::linear("tree position error (cm)", 0.0, (ymax * 1.1).max(0.1)),
        &series,
    )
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
        let errs: Vec<f64> = (0..100).map(|k| 0.0001 * k as f64).collect();
        let b = histogram_bin_cm(&errs);
        assert_eq!(b, 0.05);
        let bins = (0.99 / b).floor() as usize + 1;
        assert!((10..=25).contains(&bins), "{bins}");
        assert_eq!(histogram_bin_cm(&[0.3]), 2.0);
    }

    #[test]
    fn histogram_counts_every_error() {
        let errs = [0.001, 0.004, 0.006, 0.011, 0.019];
        let s = histogram_scene(&errs, 0.5, "t");
        let bars = s
            .items
            .iter()
            .filter(|i| matches!(i, Item::Rect { fill: Some(_), .. }))
            .count();
        // Bins of 0.5 cm: [0, 0.5): 2, [0.5, 1): 1, [1, 1.5): 1, [1.5, 2): 1.
        assert_eq!(bars, 4);
        let svg = s.to_svg();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("position error (cm)"));
        assert!(svg.contains("5 trees; mean 0.82 cm, max 1.90 cm"), "{svg}");
    }

    #[test]
    fn tick_labels_are_rounded_and_evenly_spaced() {
        // The old axis printed 0.30000000000000004.
        let t = linear_ticks(0.0, 0.95, 4);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["0.00", "0.25", "0.50", "0.75"]);
        let t = linear_ticks(-3.7, 3.7, 6);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["-3", "-2", "-1", "0", "1", "2", "3"]);
        let t = linear_ticks(0.0, 1.0, 4);
        assert_eq!(t[1].1, "0.25");
        assert!(linear_ticks(1.0, 1.0, 4).is_empty());
        assert!(linear_ticks(0.0, f64::NAN, 4).is_empty());
        let t = log_ticks(0.004, 2000.0);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["0.01", "0.1", "1", "10", "100", "1000"]);
        let t = log_ticks(3.0, 60.0);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["5", "10", "20", "50"]);
        let seeds = Axis::integer("seed", 0.75, 3.25).ticks(8);
        let labels: Vec<&str> = seeds.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["1", "2", "3"]);
        let seeds = Axis::integer("seed", 0.0, 100.0).ticks(8);
        assert!(seeds.iter().all(|(v, _)| v.fract() == 0.0), "{seeds:?}");
        let t = log_ticks(1e5, 1e8);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["100000", "1e6", "1e7", "1e8"]);
    }

    /// Dark pixels (text, lines, marks) in the PNG inside the pixel box `[x0, x1) x [y0, y1)`.
    fn dark_pixels(png: &[u8], (x0, y0, x1, y1): (u32, u32, u32, u32)) -> usize {
        let pm = tiny_skia::Pixmap::decode_png(png).expect("a PNG");
        let mut n = 0;
        for y in y0..y1.min(pm.height()) {
            for x in x0..x1.min(pm.width()) {
                let p = pm.pixel(x, y).expect("inside");
                if (p.red() as u32 + p.green() as u32 + p.blue() as u32) < 300 {
                    n += 1;
                }
            }
        }
        n
    }

    #[test]
    fn png_shows_the_text_of_the_svg() {
        let s = line_plot(
            "Title in bold",
            "",
            &Axis::log("cells", 10.0, 1000.0),
            &Axis::log("time (s)", 1e-4, 10.0),
            &[Series {
                label: "reduced".into(),
                points: vec![(10.0, 2e-4), (100.0, 1e-2), (1000.0, 5.0)],
                color: BLUE,
                dashed: false,
            }],
        );
        let png = s.to_png().expect("renders");
        // The title's box holds glyphs; the same box of a scene without the text is empty.
        let title_box = (80, 10, 300, 34);
        assert!(dark_pixels(&png, title_box) > 100);
        let mut bare = s.clone();
        bare.items.retain(|i| !matches!(i, Item::Text { .. }));
        assert_eq!(dark_pixels(&bare.to_png().expect("renders"), title_box), 0);
        let texts: Vec<&str> = s.texts().collect();
        for t in [
            "Title in bold",
            "cells",
            "time (s)",
            "reduced",
            "0.001",
            "1000",
        ] {
            assert!(texts.contains(&t), "{t} missing from {texts:?}");
        }
    }

    #[test]
    fn the_seed_plot_shows_its_text_in_svg_and_png() {
        let methods: Vec<SeedErrors> = vec![
            (
                "global".into(),
                vec![(1, 0.2, 0.6), (2, 0.3, 0.8), (3, 0.25, 0.7)],
            ),
            (
                "two-stage".into(),
                vec![(1, 1.1, 4.0), (2, 1.3, 4.4), (3, 0.9, 3.8)],
            ),
        ];
        let s = seeds_scene("paper-regular: errors per seed", &methods);
        let texts: Vec<&str> = s.texts().collect();
        for t in [
            "paper-regular: errors per seed",
            "3 runs",
            "seed",
            "tree position error (cm)",
            "global: mean error",
            "global: largest error",
            "two-stage: mean error",
            "two-stage: largest error",
            "1",
            "2",
            "3",
        ] {
            assert!(texts.contains(&t), "{t} missing from {texts:?}");
        }
        let png = s.to_png().expect("renders");
        let title_box = (80, 10, 300, 34);
        assert!(dark_pixels(&png, title_box) > 100);
        let mut bare = s.clone();
        bare.items.retain(|i| !matches!(i, Item::Text { .. }));
        assert_eq!(dark_pixels(&bare.to_png().expect("renders"), title_box), 0);
    }

    #[test]
    fn the_wtest_legend_names_the_marks_it_draws() {
        let legend_of = |w: &[f64]| -> Vec<String> {
            let s = wtest_scene(w, 3.29, Some(4.25), "w");
            s.texts().map(str::to_string).collect()
        };
        let within = "within the critical values".to_string();
        let test = "beyond the per-measurement value".to_string();
        let family = "beyond the family-wise value".to_string();
        let texts = legend_of(&[0.5, -1.0, 2.0]);
        assert!(texts.contains(&within) && !texts.contains(&test) && !texts.contains(&family));
        let texts = legend_of(&[0.5, -3.5, 2.0]);
        assert!(
            texts.contains(&test) && !texts.contains(&family),
            "{texts:?}"
        );
        let texts = legend_of(&[0.5, 5.0, 2.0]);
        assert!(
            !texts.contains(&test) && texts.contains(&family),
            "{texts:?}"
        );
        let s = wtest_scene(&[0.5, -3.5, 5.0], 3.29, Some(4.25), "w");
        let png = s.to_png().expect("renders");
        // The legend's last row (the fifth) sits inside the picture.
        assert!(dark_pixels(&png, (80, 500, 400, 538)) > 50);
    }

    /// A 40 x 40 grid 6 m apart with one tree 5 cm off its truth.
    fn grid(rows: usize, per_row: usize, bad: TreeId) -> (Grove, TreeMap) {
        use crate::grove::{MappedTree, Tree};
        let mut truth = Vec::new();
        let mut mapped = Vec::new();
        for row in 0..rows {
            for pos in 0..per_row {
                let id = TreeId { row, pos };
                let p = [6.0 * pos as f64, 6.0 * row as f64];
                truth.push(Tree {
                    id,
                    pos: p,
                    radius_m: 0.15,
                    missing: false,
                });
                let off = if id == bad { 0.05 } else { 0.001 };
                mapped.push(MappedTree {
                    id,
                    pos: [p[0] + off, p[1]],
                    cov: Some([[1e-4, 0.0], [0.0, 1e-4]]),
                    estimates: 1,
                    fictitious: false,
                    flagged: false,
                });
            }
        }
        let g = Grove {
            rows,
            trees_per_row: per_row,
            trees: truth,
        };
        let m = TreeMap {
            rows,
            trees_per_row: per_row,
            trees: mapped,
        };
        (g, m)
    }

    #[test]
    fn a_large_map_gets_a_detail_around_its_worst_tree() {
        let bad = TreeId { row: 20, pos: 3 };
        let (g, m) = grid(40, 40, bad);
        // 40 trees 6 m apart over 900 pixels: about 20 pixels per spacing.
        assert!(map_wants_detail(&m, 6.0));
        let (small_g, small_m) = grid(4, 8, TreeId { row: 1, pos: 1 });
        assert!(!map_wants_detail(&small_m, 6.0));
        let (rows, pos, worst) = detail_window(Some(&g), &m, 7).expect("a window");
        assert_eq!((rows.clone(), pos.clone(), worst), (17..24, 0..7, bad));
        let s = map_detail_scene(Some(&g), &m, 10.0, "detail", (rows, pos, worst));
        let texts: Vec<&str> = s.texts().collect();
        let sub = "rows 17-23 x trees 0-6 of 40 x 40, around row 20 tree 3 (largest error)";
        assert!(texts.contains(&sub), "{texts:?}");
        for t in ["x (m)", "y (m)", "estimated trunk centre"] {
            assert!(texts.contains(&t), "{t} missing from {texts:?}");
        }
        let png = s.to_png().expect("renders");
        assert!(
            dark_pixels(&png, (80, 10, 300, 34)) > 100,
            "no title in the PNG"
        );
        // The window's 49 true rings, 49 estimates and 49 ellipses, besides the legend's
        // marks (counted on the whole map of the small 4 x 8 grid).
        let count = |s: &Scene| {
            let circles = s
                .items
                .iter()
                .filter(|i| matches!(i, Item::Circle { .. }))
                .count();
            let ellipses = s
                .items
                .iter()
                .filter(|i| matches!(i, Item::Path { closed: true, .. }))
                .count();
            (circles, ellipses)
        };
        let (c_small, e_small) = count(&map_scene(Some(&small_g), &small_m, 10.0, "whole"));
        let (c, e) = count(&s);
        assert_eq!(c - 2 * 49, c_small - 2 * 32);
        assert_eq!(e - 49, e_small - 32);
        assert!(c_small >= 2 * 32 && e_small >= 32);
    }
}
