//! Test helpers shared by the haptic integration tests.
#![allow(dead_code)]

use haptic::{HapticInput, HapticLoop, HapticOutput, HapticParams};

pub mod samples;

pub const DT: f64 = 1e-3;

/// A Hokuyo-like 1081-beam, 270° scan from `origin` (world x-y) against
/// `walls` (world segments); no return (NaN) beyond 30 m.
pub fn scan(origin: [f64; 2], walls: &[([f64; 2], [f64; 2])]) -> Vec<[f64; 2]> {
    (0..1081)
        .map(|i| {
            let th = (-135.0 + 0.25 * i as f64).to_radians();
            let d = [th.cos(), th.sin()];
            let mut best = f64::INFINITY;
            for (a, b) in walls {
                let e = [b[0] - a[0], b[1] - a[1]];
                // origin + r d = a + s e
                let det = d[0] * (-e[1]) - d[1] * (-e[0]);
                if det.abs() < 1e-15 {
                    continue;
                }
                let w = [a[0] - origin[0], a[1] - origin[1]];
                let r = (w[0] * (-e[1]) - w[1] * (-e[0])) / det;
                let s = (d[0] * w[1] - d[1] * w[0]) / det;
                if r > 0.0 && (0.0..=1.0).contains(&s) && r < best {
                    best = r;
                }
            }
            if best <= 30.0 {
                [origin[0] + best * d[0], origin[1] + best * d[1]]
            } else {
                [f64::NAN, f64::NAN]
            }
        })
        .collect()
}

/// Features densely sampled along each segment (every `step_m`), with a NaN
/// between segments so that they are not joined.
pub fn sampled(walls: &[([f64; 2], [f64; 2])], step_m: f64) -> Vec<[f64; 2]> {
    let mut v = Vec::new();
    for (a, b) in walls {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = (len / step_m).ceil().max(1.0) as usize;
        for k in 0..=n {
            let s = k as f64 / n as f64;
            v.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]);
        }
        v.push([f64::NAN, f64::NAN]);
    }
    v
}

pub fn input(q: [f64; 3], qd: [f64; 3], x_d: [f64; 3]) -> HapticInput {
    HapticInput {
        q_m: q,
        qd_m: qd,
        x_m: x_d,
        x_d,
        feedback_valid: true,
    }
}

/// A loop with no ramp, already faded in (0.3 s of still, valid feedback).
pub fn warm_loop(p: HapticParams, x_d: [f64; 3]) -> HapticLoop {
    let mut l = HapticLoop::new(p, x_d);
    for _ in 0..300 {
        l.step(&input([0.0; 3], [0.0; 3], x_d), DT);
    }
    l
}

pub fn norm2(a: [f64; 2]) -> f64 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

pub fn norm3(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Angle between two planar vectors \[deg\].
pub fn angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let c = (a[0] * b[0] + a[1] * b[1]) / (norm2(a) * norm2(b));
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

pub fn no_ramp() -> HapticParams {
    HapticParams {
        ramp_s: 0.0,
        ..HapticParams::default()
    }
}

pub fn step_to(l: &mut HapticLoop, q: [f64; 3], x_d: [f64; 3]) -> HapticOutput {
    l.step(&input(q, [0.0; 3], x_d), DT)
}
