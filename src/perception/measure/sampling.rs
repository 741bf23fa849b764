//! Samples: every quantity computable from one scan's visible trees (module docs, step 6).

use super::accumulation::{S, SLOTS, Slot};
use super::tracking::Det;
use crate::geometry::{Point, ccw, heading, norm, sub, wrap_angle};

/// A detection's centre re-estimated, to first order, with its track's pooled radius instead
/// of the prior radius it was fitted with (a far trunk hit by one or two beams has its centre
/// one prior radius beyond the bark, so a 2 cm thicker trunk puts it 2-3 cm short).
pub(super) fn corrected(d: &Det, pooled: Option<f64>) -> Point {
    match pooled {
        Some(r) if !d.virt && d.prior > 0.0 => {
            let dr = r - d.prior;
            [d.pos[0] + dr * d.slope[0], d.pos[1] + dr * d.slope[1]]
        }
        _ => d.pos,
    }
}

/// Geometry factor of a length between two tree centres: the sum over both trees of the
/// squared gradient of the length with respect to the centre, `1 + 1`.
pub(super) const LENGTH_GEOMETRY: f64 = 2.0;

/// Geometry factor of an angle at a vertex tree between the arms `u` and `v` (vectors from
/// the vertex to the two other trees): the sum over the three trees of the squared gradient
/// of the angle with respect to the centre, `2 / |u|^2 + 2 / |v|^2 - 2 u.v / (|u|^2 |v|^2)`
/// (`1 / |u|^2` and `1 / |v|^2` from the arm ends, the rest from the vertex). Independent
/// isotropic centre errors of variance `s^2` per coordinate give the angle the variance
/// `g s^2`. Arms shorter than 1 mm count as 1 mm.
pub(super) fn angle_geometry(u: Point, v: Point) -> f64 {
    let (uu, vv) = (
        (u[0] * u[0] + u[1] * u[1]).max(1e-6),
        (v[0] * v[0] + v[1] * v[1]).max(1e-6),
    );
    let uv = u[0] * v[0] + u[1] * v[1];
    (2.0 / uu + 2.0 / vv - 2.0 * uv / (uu * vv)).max(0.0)
}

/// Push every quantity computable from one scan's visible trees of a corridor.
pub(super) fn sample_scan(
    pf: &[Option<(Point, bool)>],
    qf: &[Option<(Point, bool)>],
    [s2, s2_partial]: [f64; 2],
    acc: &mut [[Slot; SLOTS]],
    ell0: &mut Slot,
    scan: u32,
) {
    // Every sample carries its geometry factor `g` (module docs, "Variances"): the floor is
    // `g s^2`, with the partly hidden trunk's larger `s^2`.
    let widen = s2_partial / s2;
    let len_floor = LENGTH_GEOMETRY;
    let hidden = |x: &[Option<(Point, bool)>], i: usize| x[i].is_some_and(|t| t.1);
    let p: Vec<Option<Point>> = pf.iter().map(|x| x.map(|t| t.0)).collect();
    let q: Vec<Option<Point>> = qf.iter().map(|x| x.map(|t| t.0)).collect();
    if let (Some(p0), Some(q0)) = (p[0], q[0]) {
        let partial = hidden(pf, 0) || hidden(qf, 0);
        let floor = if partial {
            len_floor * widen
        } else {
            len_floor
        };
        ell0.push(norm(sub(q0, p0)), s2 * floor, floor, false, partial, scan);
    }
    for n in 1..p.len() {
        let cell = &mut acc[n - 1];
        let (pa, pb, qa, qb) = (p[n - 1], p[n], q[n - 1], q[n]);
        let (hpa, hpb, hqa, hqb) = (
            hidden(pf, n - 1),
            hidden(pf, n),
            hidden(qf, n - 1),
            hidden(qf, n),
        );
        let (hp2, hq2) = if n >= 2 {
            (hidden(pf, n - 2), hidden(qf, n - 2))
        } else {
            (false, false)
        };
        let mut put = |slot: S, x: f64, geo: f64, is_angle: bool| {
            let partial = match slot {
                S::D1 => hpa || hpb,
                S::D2 => hqa || hqb,
                S::Ell => hpb || hqb,
                S::Delta => hpa || hqb,
                S::Gamma => hpa || hpb || hqb,
                S::Vartheta => hpb || hqa || hqb,
                S::Varsigma | S::IntQ => hpa || hqa || hqb,
                S::IntP => hpa || hpb || hqa,
                S::Alpha if n == 1 => hpa || hpb || hqa,
                S::Beta if n == 1 => hpa || hqa || hqb,
                S::Alpha => hp2 || hpa || hpb,
                S::Beta => hq2 || hqa || hqb,
            };
            let s2 = if partial { s2 * widen } else { s2 };
            cell[slot as usize].push(x, s2 * geo, geo, is_angle, partial, scan);
        };
        if let (Some(a), Some(b)) = (pa, pb) {
            put(S::D1, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (qa, qb) {
            put(S::D2, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (pb, qb) {
            put(S::Ell, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(a), Some(b)) = (pa, qb) {
            put(S::Delta, norm(sub(b, a)), len_floor, false);
        }
        if let (Some(pa), Some(pb), Some(qb)) = (pa, pb, qb) {
            let (u, v) = (sub(pa, pb), sub(qb, pb));
            put(S::Gamma, ccw(u, v), angle_geometry(u, v), true);
        }
        if let (Some(pb), Some(qa), Some(qb)) = (pb, qa, qb) {
            let (u, v) = (sub(pb, qb), sub(qa, qb));
            put(S::Vartheta, ccw(u, v), angle_geometry(u, v), true);
        }
        if let (Some(pa), Some(qa), Some(qb)) = (pa, qa, qb) {
            let (u, v) = (sub(qa, pa), sub(qb, pa));
            put(
                S::Varsigma,
                wrap_angle(heading(v) - heading(u)),
                angle_geometry(u, v),
                true,
            );
        }
        if let (Some(pa), Some(pb), Some(qa)) = (pa, pb, qa) {
            let (u, v) = (sub(qa, pa), sub(pb, pa));
            put(S::IntP, ccw(u, v), angle_geometry(u, v), true);
            if n == 1 {
                put(
                    S::Alpha,
                    wrap_angle(heading(v) - heading(u)),
                    angle_geometry(u, v),
                    true,
                );
            }
        }
        if let (Some(pa), Some(qa), Some(qb)) = (pa, qa, qb) {
            let (u, v) = (sub(qb, qa), sub(pa, qa));
            put(S::IntQ, ccw(u, v), angle_geometry(u, v), true);
            if n == 1 {
                let base = sub(qa, pa);
                put(
                    S::Beta,
                    wrap_angle(heading(u) - heading(base)),
                    angle_geometry(u, [-base[0], -base[1]]),
                    true,
                );
            }
        }
        if n >= 2 {
            if let (Some(a), Some(b), Some(c)) = (p[n - 2], pa, pb) {
                let (u, v) = (sub(b, a), sub(c, b));
                put(
                    S::Alpha,
                    wrap_angle(heading(v) - heading(u)),
                    angle_geometry([-u[0], -u[1]], v),
                    true,
                );
            }
            if let (Some(a), Some(b), Some(c)) = (q[n - 2], qa, qb) {
                let (u, v) = (sub(b, a), sub(c, b));
                put(
                    S::Beta,
                    wrap_angle(heading(v) - heading(u)),
                    angle_geometry([-u[0], -u[1]], v),
                    true,
                );
            }
        }
    }
}
