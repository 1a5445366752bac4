//! Mapping (3): continuity at the sphere, drift of the centre of operation,
//! re-anchoring.

#![allow(clippy::needless_range_loop)] // per-axis loops over [f64; 3] read best indexed

use haptic::{HapticParams, Mapping};
use proptest::prelude::*;

fn unit(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

fn dir() -> impl Strategy<Value = [f64; 3]> {
    [-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64]
        .prop_filter("non-degenerate", |v| {
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() > 0.1
        })
        .prop_map(unit)
}

fn params(r: f64, km: [f64; 3], kv: [f64; 3]) -> HapticParams {
    HapticParams {
        r_star_m: r,
        k_m: km,
        k_v: kv,
        ..HapticParams::default()
    }
}

proptest! {
    /// x_r just inside and just outside |q| = r_* differ by at most
    /// max(K_m)·2ε: (3) is continuous at the sphere.
    #[test]
    fn x_r_is_continuous_at_the_sphere(
        u in dir(),
        r in 0.005..0.05f64,
        eps in 1e-9..1e-4f64,
        km in [1.0..100.0f64, 1.0..100.0f64, 1.0..100.0f64],
        xc in [-50.0..50.0f64, -50.0..50.0f64, -5.0..0.0f64],
    ) {
        let p = params(r, km, [100.0; 3]);
        let mut m = Mapping::new(&p, xc);
        let qi = [u[0] * (r - eps), u[1] * (r - eps), u[2] * (r - eps)];
        let qo = [u[0] * (r + eps), u[1] * (r + eps), u[2] * (r + eps)];
        let a = m.step(qi, [0.0; 3], 0.0);
        let b = m.step(qo, [0.0; 3], 0.0);
        // Both count as in the sphere: ε is inside its tolerance.
        prop_assert!(a.in_sphere);
        prop_assert_eq!(b.in_sphere, eps <= haptic::SPHERE_TOL_M);
        let kmax = km.iter().cloned().fold(0.0, f64::max);
        let d = ((a.x_r[0] - b.x_r[0]).powi(2) + (a.x_r[1] - b.x_r[1]).powi(2)
            + (a.x_r[2] - b.x_r[2]).powi(2)).sqrt();
        prop_assert!(d <= kmax * 2.0 * eps + 1e-12, "jump {d} for eps {eps}");
    }

    /// Inside the sphere x_c does not move at all, whatever the time spent.
    #[test]
    fn x_c_does_not_drift_inside_the_sphere(
        u in dir(), frac in 0.0..1.0f64, steps in 1usize..200, dt in 1e-4..0.05f64,
        xc in [-50.0..50.0f64, -50.0..50.0f64, -5.0..0.0f64],
    ) {
        let p = HapticParams::default();
        let mut m = Mapping::new(&p, xc);
        let r = p.r_star_m * frac;
        let q = [u[0] * r, u[1] * r, u[2] * r];
        for _ in 0..steps {
            let o = m.step(q, [0.3, -0.2, 0.1], dt);
            prop_assert!(o.in_sphere);
            prop_assert_eq!(o.psi_mps, [0.0; 3]);
        }
        prop_assert_eq!(m.x_c(), xc);
    }

    /// Outside, x_c drifts along q̂ at K_v(|q| − r_*) (isotropic K_v), and per
    /// axis at K_v q (1 − r_*/|q|) in general.
    #[test]
    fn x_c_drifts_at_k_v_times_excess_outside(
        u in dir(), excess in 1e-4..0.03f64, kv in 1.0..1000.0f64,
        kva in [1.0..1000.0f64, 1.0..1000.0f64, 1.0..1000.0f64],
    ) {
        let dt = 1e-3;
        let p = params(0.02, [25.0; 3], [kv; 3]);
        let mut m = Mapping::new(&p, [0.0, 0.0, -1.0]);
        let s = p.r_star_m + excess;
        let q = [u[0] * s, u[1] * s, u[2] * s];
        let before = m.x_c();
        m.step(q, [0.0; 3], dt);
        let after = m.x_c();
        let v: Vec<f64> = (0..3).map(|i| (after[i] - before[i]) / dt).collect();
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        prop_assert!((speed - kv * excess).abs() <= 1e-9 * kv * excess.max(1e-3),
            "speed {speed} expected {}", kv * excess);
        for i in 0..3 {
            prop_assert!((v[i] / speed - u[i]).abs() < 1e-6);
        }
        // Anisotropic K_v.
        let p = params(0.02, [25.0; 3], kva);
        let mut m = Mapping::new(&p, [0.0; 3]);
        m.step(q, [0.0; 3], dt);
        let xc = m.x_c();
        for i in 0..3 {
            let want = kva[i] * q[i] * (1.0 - p.r_star_m / s) * dt;
            prop_assert!((xc[i] - want).abs() <= 1e-12 + 1e-9 * want.abs());
        }
    }

    /// After reanchor(q, x_d), x_r equals x_d to 1e-12 for that q (inside or
    /// outside the sphere), and stays there while q is held inside.
    #[test]
    fn reanchor_makes_x_r_equal_x_d(
        u in dir(), s in 0.0..0.045f64,
        xd in [-500.0..500.0f64, -500.0..500.0f64, -20.0..0.0f64],
        xc in [-50.0..50.0f64, -50.0..50.0f64, -5.0..0.0f64],
    ) {
        let p = HapticParams::default();
        let mut m = Mapping::new(&p, xc);
        let q = [u[0] * s, u[1] * s, u[2] * s];
        m.step(q, [0.0; 3], 1e-3);
        m.reanchor(q, xd);
        prop_assert_eq!(m.x_r(), xd);
        let o = m.step(q, [0.0; 3], 0.0);
        for i in 0..3 {
            prop_assert!((o.x_r[i] - xd[i]).abs() <= 1e-12, "axis {i}: {} vs {}", o.x_r[i], xd[i]);
        }
    }

    /// ẋ_r (analytic) matches the finite difference of x_r along a smooth
    /// path that crosses the sphere.
    #[test]
    fn xd_r_is_the_derivative_of_x_r(u in dir(), w in dir(), s0 in 0.0..0.04f64, speed in 0.01..0.2f64) {
        let p = HapticParams::default();
        let mut m = Mapping::new(&p, [0.0; 3]);
        let h = 1e-6;
        let q0 = [u[0] * s0, u[1] * s0, u[2] * s0];
        let qd = [w[0] * speed, w[1] * speed, w[2] * speed];
        let q1 = [q0[0] + qd[0] * h, q0[1] + qd[1] * h, q0[2] + qd[2] * h];
        let a = m.step(q0, qd, 0.0);
        let b = m.step(q1, qd, h);
        // Skip the measure-zero step across |q| = r_* where ẋ_r jumps.
        let inside = |q: [f64; 3]| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() <= p.r_star_m;
        prop_assume!(inside(q0) == inside(q1));
        for i in 0..3 {
            let fd = (b.x_r[i] - a.x_r[i]) / h;
            prop_assert!((fd - b.xd_r[i]).abs() < 1e-3 * (1.0 + b.xd_r[i].abs()),
                "axis {i}: fd {fd} vs {}", b.xd_r[i]);
        }
    }
}

#[test]
fn non_finite_input_holds_x_r() {
    let p = HapticParams::default();
    let mut m = Mapping::new(&p, [1.0, 2.0, -1.0]);
    let a = m.step([0.01, 0.0, 0.0], [0.0; 3], 1e-3);
    let b = m.step([f64::NAN, 0.0, 0.0], [0.0; 3], 1e-3);
    assert!(b.fault);
    assert_eq!(b.x_r, a.x_r);
    assert_eq!(b.xd_r, [0.0; 3]);
    let c = m.step([0.01, 0.0, 0.0], [f64::INFINITY, 0.0, 0.0], 1e-3);
    assert!(c.fault);
    let d = m.step([0.01, 0.0, 0.0], [0.0; 3], f64::NAN);
    assert!(d.fault);
    assert_eq!(m.x_c(), [1.0, 2.0, -1.0]);
    // reanchor with NaN is ignored
    m.reanchor([f64::NAN; 3], [0.0; 3]);
    assert_eq!(m.x_c(), [1.0, 2.0, -1.0]);
}

/// A stalled loop (dt = 10 s) integrates at most dt_max_s: x_c moves by at
/// most K_v·excess·0.05 s.
#[test]
fn long_dt_is_clamped() {
    let p = HapticParams::default();
    let mut m = Mapping::new(&p, [0.0; 3]);
    m.step([0.03, 0.0, 0.0], [0.0; 3], 10.0);
    let want = 100.0 * 0.01 * 0.05;
    assert!((m.x_c()[0] - want).abs() < 1e-12, "x_c {:?}", m.x_c());
}
