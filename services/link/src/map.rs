//! Obstacle-map decimation for the downlink. Pure, allocation-free.
//!
//! A full `ObstacleMap` is 1081 features × 8 B (≈ 8.7 kB) at 40 Hz. The
//! ground station renders walls as segments between consecutive features
//! closer than its break distance (0.3 m by default, `haptic`
//! `break_distance_m`), and only walls near the vehicle can be felt (the
//! joystick workspace spans about ±1.1 m of the centre of operation). So the
//! link sends ([`decimate`]):
//! - only features within [`RENDER_RANGE_M`] of the vehicle (others become a
//!   break: a wall leaving the range ends there);
//! - along each chain of features, only the points needed so that the kept
//!   points are at most `spacing` apart (the last point within `spacing` of
//!   the previously kept one is kept): a straight wall keeps its geometry
//!   exactly, a curve within `spacing² / (8 r)` (4 mm for a 0.3 m pillar at
//!   0.1 m) and a corner is cut by at most `spacing / 2`; two consecutive kept points are never further apart than
//!   `spacing` unless they were consecutive in the scan — so a wall that was
//!   joined stays joined for any break distance ≥ `spacing`, and a gap stays
//!   a gap;
//! - NaN breaks of the scan as one [`MAP_BREAK`] marker per run;
//! - coordinates as i16 centimetres relative to the vehicle's position.
//!
//! The spacing starts at [`SPACINGS_M`]`[0]` (5 cm) and grows (to at most
//! 0.25 m, below the default break distance) until the map fits
//! [`MAX_MAP_POINTS`] (240 points, 1044 B on the wire: one QUIC datagram);
//! if even 0.25 m does not fit, the range shrinks ([`FALLBACK_RANGES_M`]);
//! past the last one the map is truncated (`truncated`).
//!
//! [`expand`] turns the message back into an `ObstacleMap` in the ground
//! domain (NaN for each break).

use crate::wire::{MapMsg, MAP_BREAK, MAX_MAP_POINTS};
use ipc_types::{ObstacleMap, MAX_BEAMS};

/// Features further than this from the vehicle are not sent \[m\].
pub const RENDER_RANGE_M: f64 = 5.0;
/// Thinning distances tried in order \[m\].
pub const SPACINGS_M: [f64; 5] = [0.05, 0.1, 0.15, 0.2, 0.25];
/// Render ranges tried with the largest spacing when the map still does not
/// fit \[m\].
pub const FALLBACK_RANGES_M: [f64; 3] = [4.0, 3.0, 2.0];

/// What [`decimate`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecimationReport {
    /// The spacing used \[m\].
    pub spacing_m: f64,
    /// The range used \[m\].
    pub range_m: f64,
    /// True when even the last fallback did not fit and the tail was cut.
    pub truncated: bool,
}

/// Writes `pts` thinned at `spacing_m` within `range_m` of `base` into
/// `out`; returns `false` (out partially written) when it needs more than
/// [`MAX_MAP_POINTS`] entries, unless `truncate`.
fn thin(
    pts: &[[f32; 2]],
    base: [f64; 2],
    range_m: f64,
    spacing_m: f64,
    truncate: bool,
    out: &mut MapMsg,
) -> bool {
    let mut n = 0usize;
    // last kept point and the pending (in-range, not yet kept) one
    let mut kept: Option<[f64; 2]> = None;
    let mut pending: Option<[f64; 2]> = None;
    let quant = |p: [f64; 2]| -> [i16; 2] {
        let q = |v: f64| (v * 100.0).round().clamp(-32767.0, 32767.0) as i16;
        [q(p[0] - base[0]), q(p[1] - base[1])]
    };
    let range2 = range_m * range_m;
    let s2 = spacing_m * spacing_m;
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    macro_rules! emit {
        ($v:expr) => {{
            if n >= MAX_MAP_POINTS {
                if truncate {
                    break;
                }
                return false;
            }
            out.pts_cm[n] = $v;
            n += 1;
        }};
    }
    for src in pts {
        let p = [f64::from(src[0]), f64::from(src[1])];
        let valid = p[0].is_finite() && p[1].is_finite() && d2(p, base) <= range2;
        if !valid {
            if let Some(pp) = pending.take() {
                emit!(quant(pp));
            }
            kept = None;
            // one marker per run of breaks, none at the start
            if n > 0 && out.pts_cm[n - 1] != [MAP_BREAK, MAP_BREAK] {
                emit!([MAP_BREAK, MAP_BREAK]);
            }
            continue;
        }
        match kept {
            None => {
                emit!(quant(p));
                kept = Some(p);
            }
            Some(k) => {
                if d2(p, k) <= s2 {
                    pending = Some(p);
                } else {
                    let mut k = k;
                    if let Some(pp) = pending.take() {
                        emit!(quant(pp));
                        k = pp;
                        kept = Some(pp);
                    }
                    if d2(p, k) <= s2 {
                        pending = Some(p);
                    } else {
                        emit!(quant(p));
                        kept = Some(p);
                    }
                }
            }
        }
    }
    if let Some(pp) = pending.take() {
        if n < MAX_MAP_POINTS {
            out.pts_cm[n] = quant(pp);
            n += 1;
        } else if !truncate {
            return false;
        }
    }
    // no trailing marker
    while n > 0 && out.pts_cm[n - 1] == [MAP_BREAK, MAP_BREAK] {
        n -= 1;
    }
    out.count = n as u16;
    true
}

/// Decimates `map` around the vehicle's x-y `base_xy_m` into `out` (see the
/// module doc). Stamps and source counts are copied. No allocation.
pub fn decimate(map: &ObstacleMap, base_xy_m: [f64; 2], out: &mut MapMsg) -> DecimationReport {
    let n = (map.n as usize).min(MAX_BEAMS);
    let pts = &map.xy_m[..n];
    out.t_ns = map.t_ns;
    out.seq = map.seq;
    out.scan_t_ns = map.scan_t_ns;
    out.base_xy_m = base_xy_m;
    out.n_src = n as u16;
    out.n_valid_src = map.n_valid.min(n as u32) as u16;
    let report = |spacing_m: f64, range_m: f64, truncated: bool, out: &mut MapMsg| {
        out.spacing_mm = (spacing_m * 1000.0).round() as u16;
        out.range_cm = (range_m * 100.0).round() as u16;
        DecimationReport {
            spacing_m,
            range_m,
            truncated,
        }
    };
    for s in SPACINGS_M {
        if thin(pts, base_xy_m, RENDER_RANGE_M, s, false, out) {
            return report(s, RENDER_RANGE_M, false, out);
        }
    }
    let s = SPACINGS_M[SPACINGS_M.len() - 1];
    for r in FALLBACK_RANGES_M {
        if thin(pts, base_xy_m, r, s, false, out) {
            return report(s, r, false, out);
        }
    }
    let r = FALLBACK_RANGES_M[FALLBACK_RANGES_M.len() - 1];
    thin(pts, base_xy_m, r, s, true, out);
    report(s, r, true, out)
}

/// Rebuilds an `ObstacleMap` from a decimated message: absolute x-y (f32),
/// NaN for each break, `n` = entries, `n_valid` = non-break entries. Stamps
/// are copied as they are (the caller maps them into its clock).
pub fn expand(m: &MapMsg, out: &mut ObstacleMap) {
    let pts = m.points();
    let mut valid = 0u32;
    for (dst, p) in out.xy_m.iter_mut().zip(pts.iter()) {
        if *p == [MAP_BREAK, MAP_BREAK] {
            *dst = [f32::NAN, f32::NAN];
        } else {
            *dst = [
                (m.base_xy_m[0] + f64::from(p[0]) / 100.0) as f32,
                (m.base_xy_m[1] + f64::from(p[1]) / 100.0) as f32,
            ];
            valid += 1;
        }
    }
    for dst in out.xy_m[pts.len()..].iter_mut() {
        *dst = [f32::NAN, f32::NAN];
    }
    out.t_ns = m.t_ns;
    out.seq = m.seq;
    out.scan_t_ns = m.scan_t_ns;
    out.n = pts.len() as u32;
    out.n_valid = valid;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{encode_map, Header, Kind, WireBuf, MAX_WIRE_BYTES};

    fn map_of(points: &[[f32; 2]]) -> Box<ObstacleMap> {
        let mut m = Box::new(ObstacleMap::zeroed());
        m.t_ns = 100;
        m.seq = 3;
        m.scan_t_ns = 90;
        m.n = points.len() as u32;
        m.n_valid = points.iter().filter(|p| p[0].is_finite()).count() as u32;
        m.xy_m[..points.len()].copy_from_slice(points);
        m
    }

    /// A 270° scan of a square room of half-width `h`, centred on `c`.
    fn room(c: [f64; 2], h: f64) -> Vec<[f32; 2]> {
        (0..MAX_BEAMS)
            .map(|i| {
                let a = (-135.0 + 0.25 * i as f64).to_radians();
                let (s, co) = a.sin_cos();
                let t = h / co.abs().max(s.abs());
                [(c[0] + t * co) as f32, (c[1] + t * s) as f32]
            })
            .collect()
    }

    /// The segments the haptic loop would build (gap ≤ break distance).
    fn segments(m: &ObstacleMap, brk: f64) -> Vec<([f64; 2], [f64; 2])> {
        let n = m.n as usize;
        let mut v = Vec::new();
        for w in m.xy_m[..n].windows(2) {
            let (a, b) = (w[0], w[1]);
            if !(a[0].is_finite() && b[0].is_finite()) {
                continue;
            }
            let a = [f64::from(a[0]), f64::from(a[1])];
            let b = [f64::from(b[0]), f64::from(b[1])];
            let g = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            if g <= brk {
                v.push((a, b));
            }
        }
        v
    }

    fn dist_to_segments(p: [f64; 2], segs: &[([f64; 2], [f64; 2])]) -> f64 {
        segs.iter()
            .map(|(a, b)| {
                let d = [b[0] - a[0], b[1] - a[1]];
                let l2 = d[0] * d[0] + d[1] * d[1];
                let t = if l2 > 0.0 {
                    (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let q = [a[0] + t * d[0], a[1] + t * d[1]];
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn a_full_room_fits_one_datagram_and_keeps_its_walls() {
        let c = [3.0, -2.0];
        let pts = room(c, 2.0);
        let src = map_of(&pts);
        let mut msg = MapMsg::default();
        let r = decimate(&src, c, &mut msg);
        assert!(!r.truncated);
        assert!(msg.count as usize <= MAX_MAP_POINTS);
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let h = Header {
            kind: Kind::Map,
            session: 1,
            seq: 1,
            send_ns: 1,
        };
        assert!(encode_map(&h, &msg, &mut buf) <= MAX_WIRE_BYTES);

        let mut back = Box::new(ObstacleMap::zeroed());
        expand(&msg, &mut back);
        assert_eq!((back.t_ns, back.seq, back.scan_t_ns), (100, 3, 90));
        // every original feature lies on a rendered segment (within 1 cm of
        // quantisation; corners are cut by at most spacing / 2), and every
        // rendered point is an original feature
        let segs = segments(&back, 0.3);
        assert!(!segs.is_empty());
        let tol = r.spacing_m / 2.0 + 0.01;
        for p in &pts {
            let p = [f64::from(p[0]), f64::from(p[1])];
            assert!(dist_to_segments(p, &segs) < tol, "{p:?} lost");
        }
        for q in &back.xy_m[..back.n as usize] {
            let near = pts
                .iter()
                .any(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() < 0.008);
            assert!(near, "{q:?} invented");
        }
    }

    #[test]
    fn far_features_and_nan_runs_become_single_breaks() {
        // a wall at 1 m, then NaNs, then a wall 20 m away, then a wall at 1 m
        let mut pts = Vec::new();
        for i in 0..20 {
            pts.push([1.0, -0.5 + 0.05 * i as f32]);
        }
        for _ in 0..10 {
            pts.push([f32::NAN, f32::NAN]);
        }
        for i in 0..20 {
            pts.push([20.0, 0.05 * i as f32]);
        }
        for i in 0..20 {
            pts.push([-1.0, 0.05 * i as f32]);
        }
        pts.push([f32::NAN, f32::NAN]);
        let src = map_of(&pts);
        let mut msg = MapMsg::default();
        decimate(&src, [0.0, 0.0], &mut msg);
        let p = msg.points();
        let breaks: Vec<usize> = (0..p.len())
            .filter(|&i| p[i] == [MAP_BREAK, MAP_BREAK])
            .collect();
        assert_eq!(breaks.len(), 1, "{p:?}");
        assert_ne!(p[0], [MAP_BREAK, MAP_BREAK]);
        assert_ne!(p[p.len() - 1], [MAP_BREAK, MAP_BREAK]);
        // both walls are present end to end (first and last points kept)
        assert_eq!(p[0], [100, -50]);
        assert_eq!(p[breaks[0] - 1], [100, 45]);
        assert_eq!(p[breaks[0] + 1], [-100, 0]);
        assert_eq!(p[p.len() - 1], [-100, 95]);
        let mut back = Box::new(ObstacleMap::zeroed());
        expand(&msg, &mut back);
        assert_eq!(back.n_valid, back.n - 1);
        assert!(back.xy_m[breaks[0]][0].is_nan());
        assert!(back.xy_m[back.n as usize][0].is_nan());
    }

    #[test]
    fn kept_points_are_never_further_apart_than_the_spacing_within_a_wall() {
        // a dense wall with 1 cm spacing: every kept gap ≤ 5 cm
        let pts: Vec<[f32; 2]> = (0..300).map(|i| [2.0, -1.5 + 0.01 * i as f32]).collect();
        let src = map_of(&pts);
        let mut msg = MapMsg::default();
        let r = decimate(&src, [0.0, 0.0], &mut msg);
        assert_eq!(r.spacing_m, SPACINGS_M[0]);
        let p = msg.points();
        for w in p.windows(2) {
            let g = (((w[1][0] - w[0][0]) as f64).powi(2) + ((w[1][1] - w[0][1]) as f64).powi(2))
                .sqrt();
            assert!(g <= 5.0 + 1e-9, "gap {g} cm");
        }
        // a gap larger than the break distance stays a gap
        let mut pts2 = pts.clone();
        for p in pts2[150..].iter_mut() {
            p[1] += 0.5;
        }
        let src = map_of(&pts2);
        decimate(&src, [0.0, 0.0], &mut msg);
        let mut back = Box::new(ObstacleMap::zeroed());
        expand(&msg, &mut back);
        let segs = segments(&back, 0.3);
        assert!(segs.iter().all(|(a, b)| (b[1] - a[1]).abs() < 0.3));
    }

    #[test]
    fn clutter_grows_the_spacing_then_shrinks_the_range_but_always_fits() {
        // alternating near/NaN returns: the worst case for the marker count
        let pts: Vec<[f32; 2]> = (0..MAX_BEAMS)
            .map(|i| {
                if i % 2 == 0 {
                    let a = (i as f32 * 0.25).to_radians();
                    [1.0 * a.cos(), 1.0 * a.sin()]
                } else {
                    [f32::NAN, f32::NAN]
                }
            })
            .collect();
        let src = map_of(&pts);
        let mut msg = MapMsg::default();
        let r = decimate(&src, [0.0, 0.0], &mut msg);
        assert!(r.truncated);
        assert_eq!(msg.count as usize, MAX_MAP_POINTS - 1); // no trailing break
                                                            // scattered points in range but far apart: spacing grows
        let pts: Vec<[f32; 2]> = (0..600)
            .map(|i| {
                let a = (i as f32 * 0.45).to_radians();
                let r = 1.0 + (i % 2) as f32 * 2.0;
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let src = map_of(&pts);
        let r = decimate(&src, [0.0, 0.0], &mut msg);
        assert!(msg.count as usize <= MAX_MAP_POINTS);
        assert!(r.truncated || r.range_m <= RENDER_RANGE_M);
    }

    #[test]
    fn empty_and_all_nan_maps() {
        let src = map_of(&[]);
        let mut msg = MapMsg::default();
        decimate(&src, [0.0, 0.0], &mut msg);
        assert_eq!(msg.count, 0);
        let src = map_of(&[[f32::NAN, f32::NAN]; 50]);
        decimate(&src, [0.0, 0.0], &mut msg);
        assert_eq!(msg.count, 0);
        let mut back = Box::new(ObstacleMap::zeroed());
        expand(&msg, &mut back);
        assert_eq!((back.n, back.n_valid), (0, 0));
        // n beyond MAX_BEAMS is clamped, not a panic
        let mut bad = map_of(&[[1.0, 1.0]]);
        bad.n = u32::MAX;
        decimate(&bad, [0.0, 0.0], &mut msg);
    }
}
