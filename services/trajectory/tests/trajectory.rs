//! Physical properties of the trajectory generator, Eqs. (4)(5)(6).

use proptest::prelude::*;
use trajectory::{TrajInput, TrajOutput, TrajParams, TrajectoryGenerator};

const DT: f64 = 0.005; // trajectory rate 200 Hz

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn all_finite(o: &TrajOutput) -> bool {
    let arrays = [
        o.x_d,
        o.v_d,
        o.a_d,
        o.v_ob_hat,
        o.xr_hat,
        o.xr_hat_dot,
        o.xr_hat_ddot,
    ];
    arrays.iter().flatten().all(|x| x.is_finite())
        && o.yaw_d_rad.is_finite()
        && o.yaw_rate_d_radps.is_finite()
}

fn input_at(x_r: [f64; 3]) -> TrajInput {
    TrajInput {
        x_r,
        ..Default::default()
    }
}

/// Step response of a step of `size_m` along north; returns (max overshoot
/// beyond the target [m], final error [m], whether the approach was monotone).
fn step_response(size_m: f64, t_end_s: f64) -> (f64, f64, bool) {
    let x0 = [0.0, 0.0, -1.0];
    let target = [size_m, 0.0, -1.0];
    let mut g = TrajectoryGenerator::new(TrajParams::default(), x0, 0.0);
    let mut overshoot: f64 = 0.0;
    let mut monotone = true;
    let mut prev = 0.0;
    let steps = (t_end_s / DT) as usize;
    let mut last = g.output();
    for _ in 0..steps {
        last = g.step(&input_at(target), DT);
        let x = last.x_d[0];
        overshoot = overshoot.max(x - size_m);
        if x < prev - 1e-12 {
            monotone = false;
        }
        prev = x;
    }
    (overshoot, (last.x_d[0] - size_m).abs(), monotone)
}

/// Eq. (4) with k_d = 2√k_p: a small step (linear region) does not overshoot
/// by more than 1 % and settles.
#[test]
fn small_step_is_critically_damped() {
    let (os, err, mono) = step_response(0.5, 6.0);
    assert!(os <= 0.01 * 0.5, "overshoot {os} m > 1 % of 0.5 m");
    assert!(mono, "approach not monotone");
    assert!(err < 1e-3, "not settled after 6 s: error {err} m");
}

/// A large step saturates velocity and acceleration; still no overshoot > 1 %.
#[test]
fn large_step_saturated_no_overshoot() {
    let (os, err, mono) = step_response(10.0, 12.0);
    assert!(os <= 0.01 * 10.0, "overshoot {os} m > 1 % of 10 m");
    assert!(mono, "approach not monotone");
    assert!(err < 1e-3, "not settled after 12 s: error {err} m");
}

/// The unit-DC-gain form of Eq. (5): a constant v_ob is passed unscaled
/// (the printed form would give v_ob / k_p = 0.25 v_ob).
#[test]
fn obstacle_filter_has_unit_dc_gain() {
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    let inp = TrajInput {
        x_r: [0.0, 0.0, -1.0],
        // small enough that k_ob |v_ob| stays below a_ref_max_mps2: the
        // bound on ẍ_d does not act (tests/bounded.rs tests it)
        v_ob: [-0.2, 0.1, 0.0],
        ..Default::default()
    };
    let mut o = g.output();
    // 1 s = 20 time constants of k_ob = 20 /s.
    for _ in 0..200 {
        o = g.step(&inp, DT);
    }
    assert!((o.v_ob_hat[0] + 0.2).abs() < 1e-6, "{:?}", o.v_ob_hat);
    assert!((o.v_ob_hat[1] - 0.1).abs() < 1e-6, "{:?}", o.v_ob_hat);
    // ẋ_d = ẋ̂_r + v̂_ob and x_d = x̂_r + ∫v̂_ob (Eq. (6)).
    for k in 0..3 {
        assert!((o.v_d[k] - (o.xr_hat_dot[k] + o.v_ob_hat[k])).abs() < 1e-12);
    }
    // x̂_r stayed at x_r, so x_d moved by ∫v̂_ob ≈ 0.2 m·(1 s − 1/k_ob).
    let moved = o.x_d[0] - o.xr_hat[0];
    assert!(
        (moved - (-0.2 * (1.0 - 1.0 / 20.0))).abs() < 0.002,
        "moved {moved}"
    );
}

/// Safe hover: x_d frozen at x_vehicle with zero velocity, x_r ignored, but
/// v̂_ob still moves the setpoint.
#[test]
fn safe_hover_brakes_x_d_to_a_stop_and_avoidance_still_acts() {
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    // Fly toward north so the filter has velocity.
    for _ in 0..400 {
        g.step(&input_at([20.0, 0.0, -1.0]), DT);
    }
    let before = g.output();
    assert!(
        norm(before.v_d) > 1.9,
        "should be cruising: {:?}",
        before.v_d
    );

    // The vehicle tracks x_d (7 cm behind): entry keeps x_d continuous and
    // brakes it to a stop at b = safe_hover_brake, |v|²/(2 b) further on.
    let x_vehicle = [before.x_d[0] - 0.07, 0.03, -0.98];
    let mut inp = TrajInput {
        x_r: [20.0, 0.0, -1.0],
        safe_hover: true,
        x_vehicle,
        ..Default::default()
    };
    let brake = TrajParams::default().safe_hover_brake_mps2;
    assert!(brake > TrajParams::default().a_max_mps2);
    let v0 = norm(before.v_d);
    let o = g.step(&inp, DT);
    assert!(o.safe_hover);
    // held where the vehicle is, moving on at the braked filter velocity
    assert!(
        norm(sub(o.x_d, x_vehicle)) <= v0 * DT + 1e-9,
        "x_d not at the vehicle on entry: {:?} vs {x_vehicle:?}",
        o.x_d
    );
    assert!(norm(o.xr_hat_ddot) <= brake + 1e-9);
    // Operator input changes wildly: ignored.
    let mut o = o;
    let mut steps = 1;
    while norm(o.v_d) > 0.0 {
        inp.x_r = [-50.0 + steps as f64, 30.0, 5.0];
        inp.x_vehicle = [9.0, 9.0, 9.0]; // only used on entry
        o = g.step(&inp, DT);
        assert!(norm(o.xr_hat_ddot) <= brake + 1e-9, "{:?}", o.xr_hat_ddot);
        steps += 1;
        assert!(steps < 1000, "never stopped");
    }
    let stop_s = steps as f64 * DT;
    assert!(
        (stop_s - v0 / brake).abs() <= 2.0 * DT,
        "stopped after {stop_s} s, braking at safe_hover_brake takes {} s",
        v0 / brake
    );
    let run = norm(sub(o.x_d, x_vehicle));
    let ideal = v0 * v0 / (2.0 * brake);
    assert!(
        (run - ideal).abs() < v0 * 2.0 * DT,
        "braking distance {run} m, ideal {ideal} m"
    );
    let hold = o.x_d;
    for k in 0..400 {
        inp.x_r = [-50.0 + k as f64, 30.0, 5.0];
        let o = g.step(&inp, DT);
        assert!(norm(sub(o.x_d, hold)) < 1e-12);
        assert_eq!(o.v_d, [0.0; 3]);
    }
    let x_vehicle = hold;

    // A person walks up: v_ob = 0.5 m/s east, for 1 s.
    inp.v_ob = [0.0, 0.5, 0.0];
    let mut o = g.output();
    for _ in 0..200 {
        o = g.step(&inp, DT);
    }
    let moved = o.x_d[1] - x_vehicle[1];
    assert!(
        moved > 0.4 && moved < 0.5,
        "avoidance moved x_d by {moved} m east"
    );
    assert!((o.v_d[1] - 0.5).abs() < 1e-6);
    assert!(norm(o.xr_hat_dot) == 0.0);

    // Exit with the operator re-anchored at x_d: no jump, no motion.
    let x_d_exit = o.x_d;
    let exit = TrajInput {
        x_r: x_d_exit,
        ..Default::default()
    };
    let mut max_dev: f64 = 0.0;
    let mut prev = g.output();
    for _ in 0..400 {
        let o = g.step(&exit, DT);
        // Only the decaying v̂_ob (≤ 0.5 m/s / 20 /s = 2.5 cm) moves it.
        max_dev = max_dev.max(norm(sub(o.x_d, x_d_exit)));
        assert!(norm(sub(o.x_d, prev.x_d)) < 0.5 * DT + 1e-9, "jump at exit");
        prev = o;
    }
    assert!(max_dev < 0.03, "exit drifted {max_dev} m");
}

/// Safe hover entered at rest against a wall: the operator pushes toward it
/// (x_r beyond it) and avoidance holds the vehicle off, ẋ̂_r ≈ −v̂_ob. The
/// vehicle flies ẋ_d = ẋ̂_r + v̂_ob ≈ 0, so nothing may brake at
/// safe_hover_brake: the part of ẋ̂_r that avoidance cancels is released at
/// avoid_release, and the setpoint eases away from the wall (avoidance still
/// acts) without a jolt. Braking all of ẋ̂_r at 5 m/s² (the bug this guards
/// against) gave |ẍ_d| = 5 m/s² toward the room.
#[test]
fn safe_hover_entered_against_a_wall_releases_the_operators_push_gently() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    // The operator pushes north; avoidance answers with v_ob south that
    // grows until the setpoint stands still (a wall ~1.3 m ahead).
    let push = TrajInput {
        x_r: [0.3, 0.0, -1.0],
        ..Default::default()
    };
    let mut o = g.output();
    for _ in 0..2000 {
        let inp = TrajInput {
            x_r: [o.xr_hat[0] + 0.6, 0.0, -1.0],
            v_ob: [-o.xr_hat_dot[0], 0.0, 0.0],
            ..push
        };
        o = g.step(&inp, DT);
    }
    assert!(
        o.xr_hat_dot[0] > 0.5,
        "operator not pushing: {:?}",
        o.xr_hat_dot
    );
    assert!(norm(o.v_d) < 0.01, "not at rest: {:?}", o.v_d);
    let v_ob = o.v_ob_hat;
    let x_entry = o.x_d;
    let mut inp = TrajInput {
        x_r: [5.0, 0.0, -1.0],
        v_ob,
        safe_hover: true,
        x_vehicle: x_entry,
        ..Default::default()
    };
    let release = p.avoid_release_mps2;
    assert!(release < p.safe_hover_brake_mps2);
    let mut prev = g.output();
    for k in 0..400 {
        let o = g.step(&inp, DT);
        // no jolt: ẍ_d stays within the release rate (v_ob constant)
        assert!(
            norm(o.a_d) <= release + 1e-9,
            "step {k}: |a_d| = {} m/s^2",
            norm(o.a_d)
        );
        // never toward the wall
        assert!(
            o.v_d[0] <= 1e-12 && o.x_d[0] <= prev.x_d[0] + 1e-12,
            "step {k}: {:?}",
            o.v_d
        );
        prev = o;
    }
    // the operator's push is gone and avoidance moves the setpoint away
    assert_eq!(prev.xr_hat_dot, [0.0; 3]);
    assert!((prev.v_d[0] - v_ob[0]).abs() < 1e-9);
    assert!(prev.x_d[0] < x_entry[0] - 0.3, "{:?}", prev.x_d);
    // ... and a person walking up still pushes it sideways
    inp.v_ob = [v_ob[0], 0.5, 0.0];
    for _ in 0..200 {
        prev = g.step(&inp, DT);
    }
    assert!((prev.v_d[1] - 0.5).abs() < 1e-6);
}

/// The same equilibrium, but avoidance stops pushing at the entry (the
/// laser lost: the shell feeds v_ob = 0). Then nothing of ẋ̂_r may be kept
/// against the decaying v̂_ob, or the setpoint would run toward the wall
/// once v̂_ob is gone: all of ẋ̂_r brakes at safe_hover_brake, as in the
/// 1-D model below (x_d moves toward the wall only while the braked push
/// outlasts the decaying v̂_ob, by a few mm, and less than the model: the
/// bounded reference lags it).
#[test]
fn safe_hover_entered_against_a_wall_when_avoidance_stops_brakes_the_whole_push() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    let mut o = g.output();
    for _ in 0..2000 {
        let inp = TrajInput {
            x_r: [o.xr_hat[0] + 0.6, 0.0, -1.0],
            v_ob: [-o.xr_hat_dot[0], 0.0, 0.0],
            ..Default::default()
        };
        o = g.step(&inp, DT);
    }
    let x_entry = o.x_d;
    let inp = TrajInput {
        x_r: [5.0, 0.0, -1.0],
        v_ob: [0.0; 3],
        safe_hover: true,
        x_vehicle: x_entry,
        ..Default::default()
    };
    // the model: ẋ̂_r braked at b from the entry, v̂_ob decaying at k_ob
    let (mut v, mut vob, mut x) = (o.xr_hat_dot[0], o.v_ob_hat[0], x_entry[0]);
    let alpha = 1.0 - (-p.k_ob_per_s * DT).exp();
    let mut toward_model: f64 = 0.0;
    let mut toward: f64 = 0.0;
    for _ in 0..400 {
        let o = g.step(&inp, DT);
        v = (v - p.safe_hover_brake_mps2 * DT).max(0.0);
        vob += (0.0 - vob) * alpha;
        x += (v + vob) * DT;
        // the bounded reference (|ẍ_d| ≤ a_ref_max) lags the model's
        // ẋ̂_r + v̂_ob, which rises toward the wall at up to k_ob·v_max
        assert!(o.x_d[0] <= x + 1e-9, "x_d {} vs model {x}", o.x_d[0]);
        assert!((o.a_d[0]).abs() <= p.a_ref_max_mps2 + 1e-9);
        toward_model = toward_model.max(x - x_entry[0]);
        toward = toward.max(o.x_d[0] - x_entry[0]);
    }
    assert!(toward <= toward_model + 1e-9);
    assert!(toward < 0.01, "{toward} m toward the wall");
}

/// hold_translation brakes x̂_r within a_max to a stop in v/a_max, then holds;
/// v̂_ob still acts.
#[test]
fn safe_hover_far_from_the_vehicle_rebases_onto_it_at_rest() {
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    for _ in 0..100 {
        g.step(&input_at([5.0, 0.0, -1.0]), DT);
    }
    let x_d = g.output().x_d;
    // the vehicle is 0.5 m away from its setpoint: do not trust x_d
    let x_vehicle = [x_d[0] - 0.5, 0.0, -1.0];
    let inp = TrajInput {
        x_r: [5.0, 0.0, -1.0],
        safe_hover: true,
        x_vehicle,
        ..Default::default()
    };
    let o = g.step(&inp, DT);
    assert!(norm(sub(o.x_d, x_vehicle)) < 1e-12, "{:?}", o.x_d);
    assert_eq!(o.v_d, [0.0; 3]);
    // a NaN vehicle position on entry: freeze at x_d, at rest, flagged
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    for _ in 0..100 {
        g.step(&input_at([5.0, 0.0, -1.0]), DT);
    }
    let x_d = g.output().x_d;
    let o = g.step(
        &TrajInput {
            safe_hover: true,
            x_vehicle: [f64::NAN; 3],
            ..Default::default()
        },
        DT,
    );
    assert!(o.input_fault);
    assert!(norm(sub(o.x_d, x_d)) < 1e-12);
    assert_eq!(o.v_d, [0.0; 3]);
}

#[test]
fn hold_decelerates_within_a_max_and_holds() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    for _ in 0..600 {
        g.step(&input_at([50.0, 50.0, -1.0]), DT);
    }
    let v0 = norm(g.output().xr_hat_dot);
    assert!((v0 - p.v_max_mps).abs() < 1e-9, "cruise {v0}");
    let inp = TrajInput {
        x_r: [50.0, 50.0, -1.0],
        hold_translation: true,
        ..Default::default()
    };
    let mut t_stop = f64::NAN;
    let mut prev_v = g.output().xr_hat_dot;
    for k in 1..=400 {
        let o = g.step(&inp, DT);
        let dv = norm(sub(o.xr_hat_dot, prev_v)) / DT;
        assert!(dv <= p.a_max_mps2 * (1.0 + 1e-9), "decel {dv} > a_max");
        assert!(norm(o.xr_hat_ddot) <= p.a_max_mps2 * (1.0 + 1e-9));
        prev_v = o.xr_hat_dot;
        if t_stop.is_nan() && norm(o.xr_hat_dot) == 0.0 {
            t_stop = k as f64 * DT;
        }
    }
    let ideal = p.v_max_mps / p.a_max_mps2;
    assert!(
        (t_stop - ideal).abs() <= DT + 1e-9,
        "stopped after {t_stop} s, ideal {ideal} s"
    );
    let held = g.output().xr_hat;
    for _ in 0..100 {
        let o = g.step(&inp, DT);
        assert_eq!(o.xr_hat, held);
    }
    // v̂_ob still acts during hold.
    let push = TrajInput {
        v_ob: [-1.0, 0.0, 0.0],
        ..inp
    };
    let before = g.output().x_d;
    for _ in 0..200 {
        g.step(&push, DT);
    }
    let o = g.output();
    assert_eq!(o.xr_hat, held);
    assert!(before[0] - o.x_d[0] > 0.9, "v_ob did not act during hold");
}

/// restore() from the last published output continues without a jump.
#[test]
fn restore_gives_no_jump() {
    let p = TrajParams::default();
    let mut a = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    let mut inp = TrajInput {
        x_r: [8.0, -3.0, -1.5],
        v_ob: [-0.6, 0.2, 0.0],
        yaw_target_rad: 2.0,
        ..Default::default()
    };
    for _ in 0..300 {
        a.step(&inp, DT);
    }
    let last = a.output();
    assert!(norm(last.xr_hat_dot) > 1.0 && norm(last.v_ob_hat) > 0.5);

    let mut b = TrajectoryGenerator::new(p, [100.0, 100.0, 0.0], -1.0);
    b.restore(&last);
    let r = b.output();
    for k in 0..3 {
        assert!((r.x_d[k] - last.x_d[k]).abs() < 1e-12);
        assert!((r.v_d[k] - last.v_d[k]).abs() < 1e-12);
        assert!((r.a_d[k] - last.a_d[k]).abs() < 1e-12);
    }
    assert_eq!(r.yaw_d_rad, last.yaw_d_rad);
    assert!(!r.input_fault);

    // Both continue identically.
    for k in 0..400 {
        if k == 200 {
            inp.v_ob = [0.0; 3];
        }
        let oa = a.step(&inp, DT);
        let ob = b.step(&inp, DT);
        assert!(norm(sub(oa.x_d, ob.x_d)) < 1e-9, "diverged at step {k}");
        assert!(norm(sub(oa.v_d, ob.v_d)) < 1e-9);
        assert!((oa.yaw_d_rad - ob.yaw_d_rad).abs() < 1e-12);
    }

    // A corrupt sample: hold at its x_d, reported.
    let mut bad = last;
    bad.v_d[1] = f64::NAN;
    let mut c = TrajectoryGenerator::new(p, [0.0; 3], 0.0);
    c.restore(&bad);
    let o = c.output();
    assert!(o.input_fault && all_finite(&o));
    assert_eq!(o.x_d, last.x_d);
    assert_eq!(o.v_d, [0.0; 3]);
    // Completely corrupt: state unchanged.
    let mut worse = bad;
    worse.x_d[0] = f64::INFINITY;
    let mut d = TrajectoryGenerator::new(p, [1.0, 2.0, -1.0], 0.0);
    d.restore(&worse);
    let o = d.output();
    assert!(o.input_fault);
    assert_eq!(o.x_d, [1.0, 2.0, -1.0]);
}

/// NaN/inf in x_r, v_ob, dt: no NaN out, fault reported, translation held.
#[test]
fn nan_input_gives_no_nan_output() {
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.3);
    for _ in 0..300 {
        g.step(&input_at([10.0, 0.0, -1.0]), DT);
    }
    let nan_inputs = [
        TrajInput {
            x_r: [f64::NAN, 0.0, -1.0],
            ..Default::default()
        },
        TrajInput {
            x_r: [10.0, 0.0, -1.0],
            xd_r: [0.0, f64::INFINITY, 0.0],
            ..Default::default()
        },
        TrajInput {
            x_r: [10.0, 0.0, -1.0],
            v_ob: [f64::NAN, f64::NAN, 0.0],
            ..Default::default()
        },
        TrajInput {
            x_r: [1e300, 0.0, -1.0],
            ..Default::default()
        },
        TrajInput {
            x_r: [10.0, 0.0, -1.0],
            yaw_target_rad: f64::NEG_INFINITY,
            ..Default::default()
        },
        TrajInput {
            x_r: [10.0, 0.0, -1.0],
            safe_hover: true,
            x_vehicle: [f64::NAN; 3],
            ..Default::default()
        },
    ];
    for (i, inp) in nan_inputs.iter().enumerate() {
        let mut h = g.clone();
        let before = h.output();
        let v0 = norm(before.xr_hat_dot);
        for j in 0..50 {
            let o = h.step(inp, DT);
            assert!(all_finite(&o), "case {i}: {o:?}");
            // x_vehicle is only read on the safe-hover entry step.
            if i != 5 || j == 0 {
                assert!(o.input_fault, "case {i}: fault not reported");
            }
            // Never speeds up on a bad input.
            assert!(norm(o.xr_hat_dot) <= v0 + 1e-12, "case {i}");
        }
        if i == 5 {
            // Frozen at the last x_d instead of a NaN vehicle position.
            assert!(norm(sub(h.output().x_d, before.x_d)) < 1e-12);
        }
    }
    for dt in [f64::NAN, 0.0, -0.005, f64::INFINITY] {
        let mut h = g.clone();
        let before = h.output();
        let o = h.step(&input_at([10.0, 0.0, -1.0]), dt);
        assert!(o.input_fault && all_finite(&o));
        assert_eq!(o.x_d, before.x_d, "dt = {dt} moved the setpoint");
    }
    // Recovery: the next good input clears the flag.
    let o = g.step(&input_at([10.0, 0.0, -1.0]), DT);
    assert!(!o.input_fault);
}

/// Yaw reference: rate-limited, the short way across ±π, NaN target = keep.
#[test]
fn yaw_is_rate_limited_the_short_way() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0; 3], 3.0);
    let inp = TrajInput {
        yaw_target_rad: -3.0, // 0.283 rad away through ±π
        ..Default::default()
    };
    let mut o = g.output();
    let mut prev = o.yaw_d_rad;
    for _ in 0..200 {
        o = g.step(&inp, DT);
        let d = haptop_core::wrap_pi(o.yaw_d_rad - prev);
        assert!(d >= 0.0, "turned the long way");
        assert!(d <= p.yaw_rate_max_radps * DT + 1e-12);
        assert!(o.yaw_rate_d_radps.abs() <= p.yaw_rate_max_radps + 1e-12);
        prev = o.yaw_d_rad;
    }
    assert!((o.yaw_d_rad + 3.0).abs() < 1e-9, "yaw {}", o.yaw_d_rad);
    assert_eq!(o.yaw_rate_d_radps, 0.0);
    // Reaching 0.283 rad at 0.8 rad/s takes ≥ 0.35 s.
    let mut h = TrajectoryGenerator::new(p, [0.0; 3], 3.0);
    for _ in 0..60 {
        h.step(&inp, DT);
    }
    assert!(
        (haptop_core::wrap_pi(h.output().yaw_d_rad - 3.0) - 0.3 * 0.8).abs() < 1e-9,
        "after 0.3 s the yaw moved exactly 0.24 rad"
    );
    // NaN target keeps the reference.
    let keep = TrajInput::default();
    let y = g.output().yaw_d_rad;
    let o = g.step(&keep, DT);
    assert_eq!(o.yaw_d_rad, y);
    assert!(!o.input_fault);
}

fn arb_params() -> impl Strategy<Value = TrajParams> {
    (
        0.2..10.0f64,
        0.2..20.0f64,
        0.1..100.0f64,
        1.0..200.0f64,
        0.2..20.0f64,
        0.05..50.0f64,
    )
        .prop_map(|(v, a, kp, kob, brake, release)| TrajParams {
            v_max_mps: v,
            a_max_mps2: a,
            k_p_per_s2: kp,
            k_ob_per_s: kob,
            yaw_rate_max_radps: 0.8,
            safe_hover_brake_mps2: brake,
            avoid_release_mps2: release,
            a_ref_max_mps2: 50.0,
        })
}

#[derive(Debug, Clone)]
struct Seg {
    x_r: [f64; 3],
    v_ob: [f64; 3],
    hold: bool,
    safe: bool,
    dt_s: f64,
    steps: usize,
}

fn arb_seg() -> impl Strategy<Value = Seg> {
    (
        prop::array::uniform3(-100.0..100.0f64),
        prop::array::uniform3(-3.0..3.0f64),
        prop::bool::weighted(0.15),
        prop::bool::weighted(0.1),
        prop::sample::select(vec![0.001, 0.005, 0.01, 0.05, 0.2]),
        1usize..150,
    )
        .prop_map(|(x_r, v_ob, hold, safe, dt_s, steps)| Seg {
            x_r,
            v_ob,
            hold,
            safe,
            dt_s,
            steps,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Eq. (4): |ẋ̂_r| ≤ v_max and |ẍ̂_r| ≤ a_max at every step (in safe
    /// hover ≤ safe_hover_brake), for any parameter set, reference jumps,
    /// mode changes and step sizes; outputs stay finite.
    #[test]
    fn saturations_hold(p in arb_params(), segs in prop::collection::vec(arb_seg(), 1..12)) {
        let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
        for s in &segs {
            let inp = TrajInput {
                x_r: s.x_r,
                v_ob: s.v_ob,
                hold_translation: s.hold,
                safe_hover: s.safe,
                x_vehicle: [s.x_r[0] * 0.5, 1.0, -1.0],
                ..Default::default()
            };
            let mut prev = g.output().xr_hat_dot;
            for _ in 0..s.steps {
                let o = g.step(&inp, s.dt_s);
                prop_assert!(all_finite(&o));
                prop_assert!(norm(o.xr_hat_dot) <= p.v_max_mps * (1.0 + 1e-12),
                    "|v| = {} > {}", norm(o.xr_hat_dot), p.v_max_mps);
                let a_lim = if s.safe { p.safe_hover_brake_mps2 } else { p.a_max_mps2 };
                prop_assert!(norm(o.xr_hat_ddot) <= a_lim * (1.0 + 1e-9),
                    "|a| = {} > {}", norm(o.xr_hat_ddot), a_lim);
                // The realised change of ẋ̂_r is what is reported (an entry
                // that starts at rest resets ẋ̂_r first).
                let dt = s.dt_s.min(trajectory::MAX_DT_S);
                let a = norm(sub(o.xr_hat_dot, prev)) / dt;
                if !s.safe {
                    prop_assert!(a <= p.a_max_mps2 * (1.0 + 1e-9) + 1e-9);
                } else {
                    prop_assert!((a - norm(o.xr_hat_ddot)).abs() <= 1e-6 * (1.0 + a) || norm(o.xr_hat_dot) == 0.0);
                }
                prev = o.xr_hat_dot;
            }
        }
    }
}

/// The reference is read at the cycle's own time: forward and backward
/// first-order hold, bounded, and a no-op for a fresh sample.
#[test]
fn reference_at_holds_to_the_cycle_time() {
    use trajectory::{reference_at, MAX_REFERENCE_EXTRAPOLATION_S};
    let ms = 1_000_000u64;
    let x = [1.0, 2.0, -1.0];
    let v = [0.5, -1.0, 0.0];
    let vmax = 2.0;
    assert_eq!(reference_at(x, v, 100 * ms, 100 * ms, vmax), x);
    let a = reference_at(x, v, 100 * ms, 120 * ms, vmax);
    assert!((a[0] - 1.01).abs() < 1e-12 && (a[1] - 1.98).abs() < 1e-12);
    // The sample is newer than the cycle being caught up: hold backwards.
    let b = reference_at(x, v, 120 * ms, 100 * ms, vmax);
    assert!((b[0] - 0.99).abs() < 1e-12);
    // Bounded in time...
    let c = reference_at(x, v, 0, 10_000 * ms, vmax);
    assert!((c[0] - (1.0 + 0.5 * MAX_REFERENCE_EXTRAPOLATION_S)).abs() < 1e-12);
    // ...and in rate: a 13 m/s grab spike moves the reference at most v_max·dt.
    let d = reference_at(x, [13.0, 0.0, 0.0], 0, 40 * ms, vmax);
    assert!((d[0] - (1.0 + vmax * 0.04)).abs() < 1e-12, "{d:?}");
    // Garbage rate: unchanged.
    assert_eq!(reference_at(x, [f64::NAN, 0.0, 0.0], 0, 50 * ms, vmax), x);
}
