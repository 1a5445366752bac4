//! Membrane (Fig. 5), F_err (12), F_m (14), the output stage (saturation by
//! norm, ramp), faults and parameter validation.

#![allow(clippy::needless_range_loop)] // per-axis loops over [f64; 3] read best indexed

mod common;

use common::*;
use haptic::{local_control_force, HapticInput, HapticLoop, HapticParams};
use haptop_core::Vector3;
use proptest::prelude::*;

/// Moves the handle radially along `u` from radius `r0` to `r1` in `n` ticks;
/// returns (radius, |F_mem|, F_mem·u) per tick.
fn radial(l: &mut HapticLoop, u: [f64; 3], r0: f64, r1: f64, n: usize) -> Vec<(f64, f64, f64)> {
    let x_d = [0.0, 0.0, -1.0];
    let v = (r1 - r0) / (n as f64 * DT);
    (0..=n)
        .map(|k| {
            let r = r0 + (r1 - r0) * k as f64 / n as f64;
            let q = [u[0] * r, u[1] * r, u[2] * r];
            let qd = [u[0] * v, u[1] * v, u[2] * v];
            let o = l.step(&input(q, qd, x_d), DT);
            let f = o.f_mem_n;
            (norm3(q), norm3(f), f[0] * u[0] + f[1] * u[1] + f[2] * u[2])
        })
        .collect()
}

/// Leaving the sphere the membrane is felt (inward, peaking at k·t = 1.5 N at
/// the shell's outer edge), then punctured (zero); coming back in it is zero
/// all the way through the shell; once back inside past the re-arm
/// hysteresis it is felt again on the next exit, but not if the handle only
/// dipped back in less than the hysteresis.
#[test]
fn membrane_is_felt_leaving_not_entering_and_rearms() {
    let p = HapticParams::default();
    let (r, t, h) = (p.r_star_m, p.mem_thickness_m, p.mem_rearm_m);
    let peak = p.mem_k_npm * t;
    let mut l = warm_loop(no_ramp(), [0.0, 0.0, -1.0]);
    let n = 1.0 / 3f64.sqrt();
    let u = [n, -n, n];

    let out1 = radial(&mut l, u, 0.015, 0.03, 1500);
    let max1 = out1.iter().map(|x| x.1).fold(0.0, f64::max);
    assert!((max1 - peak).abs() < 0.01, "peak {max1} N, expected {peak}");
    for (rad, mag, along) in &out1 {
        if *rad <= r || *rad > r + t {
            assert_eq!(*mag, 0.0, "force {mag} at r = {rad}");
        } else {
            assert!(*along < 0.0, "not inward at {rad}");
            let want = p.mem_k_npm * (rad - r);
            assert!((mag - want).abs() < 1e-9, "at {rad}: {mag} vs {want}");
        }
    }

    let out2 = radial(&mut l, u, 0.03, 0.015, 1500);
    assert!(out2.iter().all(|x| x.1 == 0.0), "felt while re-entering");

    let out3 = radial(&mut l, u, 0.015, 0.03, 1500);
    let max3 = out3.iter().map(|x| x.1).fold(0.0, f64::max);
    assert!((max3 - peak).abs() < 0.01, "not re-armed: peak {max3}");

    // Dip back in by only half the hysteresis: still punctured.
    radial(&mut l, u, 0.03, r - 0.5 * h, 1000);
    let out4 = radial(&mut l, u, r - 0.5 * h, 0.03, 1000);
    assert!(
        out4.iter().all(|x| x.1 == 0.0),
        "re-armed inside the hysteresis"
    );
    // Past the hysteresis: armed again.
    radial(&mut l, u, 0.03, r - 1.5 * h, 1000);
    let out5 = radial(&mut l, u, r - 1.5 * h, 0.03, 1000);
    assert!(out5.iter().map(|x| x.1).fold(0.0, f64::max) > 0.99 * peak);
}

/// F_err (12, sign turned: see `HapticLoop::step`) is sat(k_1 (x − x_d)):
/// a spring from the handle toward the vehicle. 0.1 m of error gives 0.4 N
/// toward the vehicle; 2 m saturates at Δ_1 = 2 N.
#[test]
fn f_err_is_the_saturated_spring_of_the_position_error() {
    let mut l = warm_loop(no_ramp(), [0.0, 0.0, -1.0]);
    let mut inp = input([0.0; 3], [0.0; 3], [0.0, 0.0, -1.0]);
    inp.x_m = [0.1, 0.0, -1.0];
    let o = l.step(&inp, DT);
    assert!((o.f_err_n[0] - 0.4).abs() < 1e-12, "{:?}", o.f_err_n);
    inp.x_m = [0.0, -2.0, -1.0];
    let o = l.step(&inp, DT);
    assert!((o.f_err_n[1] + 2.0).abs() < 1e-12, "{:?}", o.f_err_n);
}

proptest! {
    /// The total force is the sum F_err + F_ob + F_mem + F_m saturated by its
    /// norm to f_max_n with its direction kept (no ramp).
    #[test]
    fn total_force_saturates_by_norm_and_keeps_direction(
        q in [-0.045..0.045f64, -0.045..0.045f64, -0.045..0.045f64],
        qd in [-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64],
        err in [-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64],
    ) {
        let p = no_ramp();
        let x_d = [0.0, 0.0, -1.0];
        let mut l = warm_loop(p, x_d);
        l.set_obstacles(&scan([0.0, 0.0], &[([1.0, -20.0], [1.0, 20.0])]));
        let inp = HapticInput {
            q_m: q, qd_m: qd, x_d,
            x_m: [err[0], err[1], -1.0 + err[2]],
            feedback_valid: true,
        };
        let o = l.step(&inp, DT);
        let sum: Vec<f64> = (0..3)
            .map(|i| o.f_err_n[i] + o.f_ob_n[i] + o.f_mem_n[i] + o.f_m_n[i])
            .collect();
        let ns = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
        let nf = norm3(o.force_n);
        prop_assert!(nf <= p.f_max_n * (1.0 + 1e-12));
        if ns > p.f_max_n {
            prop_assert!((nf - p.f_max_n).abs() < 1e-9);
        } else {
            prop_assert!((nf - ns).abs() < 1e-12);
        }
        for i in 0..3 {
            prop_assert!((o.force_n[i] / nf - sum[i] / ns).abs() < 1e-9, "direction changed");
        }
    }

    /// (14) outside the sphere, handle at rest, no gravity compensation: F_m
    /// is −λ_2 Ψ_m, pointing straight back to the sphere with λ_2 K_v
    /// (|q| − r_*) newtons.
    #[test]
    fn local_control_pushes_back_to_the_sphere(
        q in [-0.045..0.045f64, -0.045..0.045f64, -0.045..0.045f64],
    ) {
        let p = HapticParams { device_gravity_comp_n: 0.0, ..HapticParams::default() };
        let qv = Vector3::new(q[0], q[1], q[2]);
        let f = local_control_force(&p, &qv, &Vector3::zeros());
        let n = qv.norm();
        if n <= p.r_star_m {
            prop_assert_eq!(f, Vector3::zeros());
        } else {
            let want = p.lambda2 * p.k_v[0] * (n - p.r_star_m);
            prop_assert!((f.norm() - want).abs() < 1e-12);
            prop_assert!((f.normalize() + qv / n).norm() < 1e-9);
        }
    }
}

/// (14) damping and gravity compensation inside the sphere:
/// F_m = −(λ_2/Λ_1) q̇ − device_gravity_comp_n e_3.
#[test]
fn local_control_inside_is_damping_plus_gravity_compensation() {
    let p = HapticParams::default();
    let f = local_control_force(
        &p,
        &Vector3::new(0.01, 0.0, 0.0),
        &Vector3::new(0.1, -0.2, 0.05),
    );
    let c = p.lambda2 / p.lambda1[0];
    assert!(
        (f - Vector3::new(-0.1 * c, 0.2 * c, -0.05 * c - 1.0)).norm() < 1e-12,
        "{f}"
    );
}

/// Proposition 2 with eq. (14): a handle released 6 mm outside the position
/// sphere (the wall scenario's push) is driven back to the sphere's surface
/// from outside and never crosses it (two real poles); it still counts as
/// in the sphere (`in_sphere`, which ends safe hover) within 0.5 s, and
/// from then on the centre of operation drifts at under 2 cm/s.
#[test]
fn a_released_handle_returns_to_the_sphere_and_counts_as_in_it() {
    let p = HapticParams::default();
    let mut map = haptic::Mapping::new(&p, [0.0; 3]);
    let dt = 1e-3;
    let mut q = Vector3::new(p.r_star_m + 0.006, 0.0, 0.0);
    let mut qd = Vector3::zeros();
    let mut t_in = None;
    for k in 0..3000 {
        // The device's free dynamics in x (no operator, no F_e).
        let f = local_control_force(&p, &q, &qd);
        qd.x += f.x / p.device_mass_kg * dt;
        q.x += qd.x * dt;
        assert!(
            q.x > p.r_star_m,
            "crossed into the sphere at {k} ms: {}",
            q.x
        );
        let m = map.step([q.x, q.y, q.z], [qd.x, qd.y, qd.z], dt);
        if m.in_sphere && t_in.is_none() {
            t_in = Some(k as f64 * dt);
        }
        if t_in.is_some() {
            assert!(m.in_sphere, "left the sphere again at {k} ms");
            let drift = m.psi_mps[0].hypot(m.psi_mps[1]);
            assert!(drift < 0.02, "{drift} m/s at {k} ms");
        }
    }
    let t_in = t_in.expect("never counted as in the sphere");
    assert!(t_in < 0.5, "{t_in} s");
    assert!(q.x - p.r_star_m < haptic::SPHERE_TOL_M);
}

/// The ramp starts the force at exactly 0 and raises it linearly to full at
/// ramp_s = 1 s (constant F_m from a constant handle velocity).
#[test]
fn ramp_starts_the_force_at_zero() {
    let x_d = [0.0, 0.0, -1.0];
    let mut l = HapticLoop::new(HapticParams::default(), x_d);
    let inp = input([0.005, 0.0, 0.0], [0.1, 0.0, 0.0], x_d);
    let first = l.step(&inp, DT);
    assert_eq!(first.force_n, [0.0; 3]);
    assert!(
        norm3(first.f_m_n) > 1.0,
        "there is a force to ramp: {:?}",
        first.f_m_n
    );
    for k in 1..1500 {
        let o = l.step(&inp, DT);
        let ramp = (k as f64 * DT).min(1.0);
        assert!((o.ramp - ramp).abs() < 1e-9, "tick {k}: ramp {}", o.ramp);
        for i in 0..3 {
            let sum = o.f_err_n[i] + o.f_ob_n[i] + o.f_mem_n[i] + o.f_m_n[i];
            assert!((o.force_n[i] - ramp * sum).abs() < 1e-12);
        }
    }
}

/// NaN/inf inputs: zero force, x_r held, ẋ_r zero, input_fault reported and
/// counted; NaN vehicle data with feedback_valid = false is not a fault.
/// After a fault the ramp restarts from zero.
#[test]
fn bad_input_gives_zero_force_and_held_reference() {
    let x_d = [1.0, 2.0, -1.0];
    let mut l = warm_loop(no_ramp(), x_d);
    let good = input([0.03, 0.0, 0.0], [0.05, 0.0, 0.0], x_d);
    let last = l.step(&good, DT);
    assert!(norm3(last.force_n) > 0.5);
    let mut n_faults = 0;
    for bad in [
        input([f64::NAN, 0.0, 0.0], [0.0; 3], x_d),
        input([0.0; 3], [0.0, f64::INFINITY, 0.0], x_d),
        input([0.0; 3], [0.0; 3], [f64::NAN, 0.0, 0.0]),
        HapticInput {
            x_m: [0.0, f64::NEG_INFINITY, 0.0],
            ..good
        },
    ] {
        let o = l.step(&bad, DT);
        n_faults += 1;
        assert!(o.input_fault);
        assert_eq!(o.force_n, [0.0; 3]);
        assert_eq!(o.x_r, last.x_r);
        assert_eq!(o.xd_r, [0.0; 3]);
        assert_eq!(o.fault_count, n_faults);
    }
    let o = l.step(&good, f64::NAN);
    assert!(o.input_fault && o.force_n == [0.0; 3] && o.x_r == last.x_r);
    let o = l.step(&good, -1e-3);
    assert!(o.input_fault);
    // Stale feedback may carry NaN: not a fault.
    let stale = HapticInput {
        x_m: [f64::NAN; 3],
        x_d: [f64::NAN; 3],
        feedback_valid: false,
        ..good
    };
    let o = l.step(&stale, DT);
    assert!(!o.input_fault);
    assert!(o.force_n.iter().all(|f| f.is_finite()));
    // Ramp restarted by the fault (even with ramp_s = 0 params? no ramp then).
    let mut lr = warm_loop(HapticParams::default(), x_d);
    for _ in 0..1200 {
        lr.step(&good, DT);
    }
    lr.step(&input([f64::NAN; 3], [0.0; 3], x_d), DT);
    let o = lr.step(&good, DT);
    assert_eq!(o.force_n, [0.0; 3]);
    assert_eq!(o.ramp, 0.0);
}

/// Stale vehicle feedback fades F_err (and F_ob) out linearly over
/// feedback_fade_s = 0.2 s instead of freezing them; valid feedback fades
/// them back in.
#[test]
fn stale_feedback_fades_f_err_out() {
    let x_d = [0.0, 0.0, -1.0];
    let mut l = warm_loop(no_ramp(), x_d);
    let mut inp = input([0.0; 3], [0.0; 3], x_d);
    inp.x_m = [1.0, 0.0, -1.0]; // 1 m error: saturated 2 N
    let o = l.step(&inp, DT);
    assert!((o.f_err_n[0] - 2.0).abs() < 1e-12);
    inp.feedback_valid = false;
    inp.x_m = [f64::NAN; 3];
    let mut half = 0.0;
    let mut o = o;
    for k in 1..=300 {
        o = l.step(&inp, DT);
        if k == 100 {
            half = o.f_err_n[0];
        }
    }
    assert!(
        (half - 1.0).abs() < 0.02,
        "after 0.1 s F_err = {half}, expected 1 N"
    );
    assert_eq!(o.f_err_n, [0.0; 3]);
    assert_eq!(o.feedback_fade, 0.0);
    inp.feedback_valid = true;
    inp.x_m = [1.0, 0.0, -1.0];
    for _ in 0..300 {
        o = l.step(&inp, DT);
    }
    assert!((o.f_err_n[0] - 2.0).abs() < 1e-12);
}

#[test]
fn params_validate() {
    assert_eq!(HapticParams::default().validate(), Ok(()));
    let cases: Vec<(HapticParams, &str)> = vec![
        (
            HapticParams {
                r_star_m: f64::NAN,
                ..Default::default()
            },
            "r_star_m",
        ),
        (
            HapticParams {
                k_m: [25.0, -1.0, 25.0],
                ..Default::default()
            },
            "k_m[1]",
        ),
        (
            HapticParams {
                k_v: [100.0, 100.0, f64::INFINITY],
                ..Default::default()
            },
            "k_v[2]",
        ),
        (
            HapticParams {
                k_ob_npm: 0.0,
                ..Default::default()
            },
            "k_ob_npm",
        ),
        (
            HapticParams {
                delta_ob_n: 100.0,
                ..Default::default()
            },
            "delta_ob_n",
        ),
        (
            HapticParams {
                mem_rearm_m: 0.02,
                ..Default::default()
            },
            "mem_rearm_m",
        ),
        (
            HapticParams {
                lambda2: -0.1,
                ..Default::default()
            },
            "lambda2",
        ),
        (
            HapticParams {
                lambda1: [0.001; 3],
                ..Default::default()
            },
            "lambda1[0]",
        ),
        (
            HapticParams {
                f_max_n: f64::NAN,
                ..Default::default()
            },
            "f_max_n",
        ),
        (
            HapticParams {
                ramp_s: -1.0,
                ..Default::default()
            },
            "ramp_s",
        ),
        (
            HapticParams {
                break_distance_m: 0.0,
                ..Default::default()
            },
            "break_distance_m",
        ),
    ];
    for (p, field) in cases {
        let e = p.validate().expect_err(field);
        assert!(e.contains(field), "message {e:?} does not name {field}");
        assert!(e.contains("range"), "message {e:?} has no range");
    }
}

/// Even with parameters that fail validate (NaN gains), no NaN reaches the
/// device: zero force and input_fault. try_new refuses them.
#[test]
fn invalid_params_never_emit_nan() {
    let p = HapticParams {
        k_ob_npm: f64::NAN,
        lambda2: f64::NAN,
        ..HapticParams::default()
    };
    assert!(HapticLoop::try_new(p, [0.0; 3]).is_err());
    assert!(HapticLoop::try_new(HapticParams::default(), [f64::NAN; 3]).is_err());
    let mut l = HapticLoop::new(p, [0.0, 0.0, -1.0]);
    for k in 0..100 {
        let o = l.step(
            &input(
                [0.0003 * k as f64, 0.0, 0.0],
                [0.3, 0.0, 0.0],
                [0.0, 0.0, -1.0],
            ),
            DT,
        );
        assert!(
            o.force_n.iter().all(|f| f.is_finite()),
            "tick {k}: {:?}",
            o.force_n
        );
        if k > 0 {
            assert!(o.input_fault && o.force_n == [0.0; 3]);
        }
    }
}
