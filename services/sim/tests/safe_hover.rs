//! Issue 5, "Link loss … the vehicle holds within 10 cm", as physics: the
//! in-process closed loop (the same trajectory, controller, autopilot and
//! vehicle models as the multi-process flight) enters safe hover at every
//! phase of the wall scenario's approach (every 50 ms from 1 s to 5 s, up
//! to 0.62 m/s, before the wall is within d*: inside d* avoidance still
//! acts in safe hover and pushes the vehicle back out to d*, on purpose),
//! and the vehicle must stay within 10 cm of where it was.
//!
//! Measured: 9.55 cm at worst (entry at 1.7 s, 0.613 m/s) with the default
//! `safe_hover_brake_mps2` = 5 m/s². The stop is bounded by the autopilot's
//! attitude response, not by the setpoint: braking x_d at 3, 4.8, 5, 5.5,
//! 6 and 6.6 m/s² gave 10.2, 9.57, 9.55, 9.54, 9.8 and 10.5 cm (see the
//! parameter's doc). The multi-process flights add the command path (the
//! supervisor's mode reaches the trajectory generator and the controller
//! through iceoryx2 events, about 1 ms) and the telemetry's age: measured
//! 8.9-9.75 cm there (tests/link.rs, tests/supervisor.rs).
//!
//! Inside d*, the second test: safe hover entered while avoidance holds the
//! vehicle off the wall against the operator's push must not jolt it.

use ipc_types::Mode;
use sim::flight::{Flight, FlightParams};
use sim::scenario::{Fault, Scenario};

/// |a − b| \[m\].
fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    haptop_core::v3(a).metric_distance(&haptop_core::v3(b))
}

/// The `wall` flight with the WiFi link cut at `t_cut_s` for good, flown
/// until the supervisor's safe hover reaches the vehicle (the real path:
/// the uav-link stops publishing setpoints, the supervisor declares the
/// link lost after `JOYSTICK_MAX_AGE_NS`, the generator and the controller
/// are woken by the mode events), and the vehicle's speed then \[m/s\].
fn safe_hover_at(t_cut_s: f64) -> (Flight, f64) {
    let s = Scenario::load("wall").unwrap();
    let mut f = Flight::new(s, FlightParams::default());
    while f.world.t_s() < t_cut_s {
        f.step();
    }
    f.sw.inject(Fault {
        t_s: t_cut_s,
        kind: "link_loss".into(),
        target: "link".into(),
        duration_s: 60.0,
        at: "safe_hover.rs".into(),
    });
    while f.sw.mode() != Mode::SafeHover {
        f.step();
        assert!(f.world.t_s() < t_cut_s + 0.1, "no safe hover within 100 ms");
    }
    let speed = haptop_core::v3(f.world.vehicle.state.v_mps).norm();
    (f, speed)
}

/// Max |x(t) − x(t_entry)| over the `hold_s` after safe hover entered for a
/// link cut at `t_cut_s`, and the speed at entry.
fn hold_after(t_cut_s: f64, hold_s: f64) -> (f64, f64) {
    let (mut f, speed) = safe_hover_at(t_cut_s);
    let x0 = f.world.vehicle.state.x_m;
    let t0 = f.world.t_s();
    let mut max: f64 = 0.0;
    while f.world.t_s() < t0 + hold_s {
        f.step();
        max = max.max(dist(f.world.vehicle.state.x_m, x0));
    }
    (max, speed)
}

#[test]
fn safe_hover_holds_within_10cm_at_every_phase_of_the_approach() {
    let mut worst: (f64, f64, f64) = (0.0, 0.0, 0.0);
    for k in 0..81 {
        let t = 1.0 + 0.05 * k as f64;
        let (d, v) = hold_after(t, 4.0);
        eprintln!("safe hover at t = {t:.1} s, speed {v:.3} m/s: max displacement {d:.4} m");
        if d > worst.0 {
            worst = (d, t, v);
        }
    }
    eprintln!(
        "worst hold {:.4} m (entry at {:.1} s, {:.3} m/s)",
        worst.0, worst.1, worst.2
    );
    assert!(worst.0 < 0.10, "{worst:?}");
}

/// Link cut at `t_cut_s`, then `hold_s` of safe hover: (max |x − x_d|, max
/// |z − z_entry|, speed at entry, avoidance distance d_min at entry, the
/// smallest d_min during the hold, d_min at the end).
fn wall_entry(t_cut_s: f64, hold_s: f64) -> (f64, f64, f64, f64, f64, f64) {
    let (mut f, speed) = safe_hover_at(t_cut_s);
    let d_min = |f: &Flight| f.sw.v.obstacle.latest.map_or(f64::INFINITY, |o| o.d_min_m);
    let x_d = |f: &Flight| f.sw.v.setpoint.latest.map_or([f64::NAN; 3], |s| s.x_d_m);
    let z0 = f.world.vehicle.state.x_m[2];
    let d0 = d_min(&f);
    let t0 = f.world.t_s();
    let (mut dev, mut dz, mut d_low): (f64, f64, f64) = (0.0, 0.0, d0);
    while f.world.t_s() < t0 + hold_s {
        f.step();
        let x = f.world.vehicle.state.x_m;
        dev = dev.max(dist(x, x_d(&f)));
        dz = dz.max((x[2] - z0).abs());
        d_low = d_low.min(d_min(&f));
    }
    (dev, dz, speed, d0, d_low, d_min(&f))
}

/// The operator pushes toward the wall and avoidance holds the vehicle at
/// d_min ≈ 1.26 m, `ẋ̂_r ≈ +0.59` m/s against `v̂_ob ≈ −0.58` m/s (from
/// 5.5 s on). Safe hover there once braked all of `ẋ̂_r` at 5 m/s²: a
/// 5 m/s² jolt away from the wall, 8.3-10.0 cm from the setpoint and 6-7 cm
/// of height lost in process (10.4 cm and 10.7 cm in a multi-process
/// flight). Now only the flown velocity is braked and the cancelled push
/// is released at `avoid_release_mps2`. Measured: from rest (entries from
/// 5.5 s) at most 1.9 cm from the setpoint and 1.3 cm of height; over the
/// whole transition (entries every 50 ms from 5.0 s, still at 0.58 m/s) at
/// most 9.2 cm from the setpoint (entry at 5.10 s, 0.52 m/s, braking and
/// then reversing; braking all of `ẋ̂_r` gave up to 10.0 cm at 5.42 s).
#[test]
fn safe_hover_against_the_wall_eases_out_without_a_jolt() {
    let mut worst_moving: f64 = 0.0;
    for k in 0..51 {
        let t = 5.0 + 0.05 * k as f64;
        let (dev, dz, v, d0, d_low, d_end) = wall_entry(t, 4.0);
        eprintln!(
            "entry {t:.2} s at {v:.3} m/s, d_min {d0:.3} m: max |x - x_d| {dev:.4} m, \
             max |dz| {dz:.4} m, d_min {d_low:.3}..{d_end:.3} m"
        );
        assert!(dev < 0.10, "entry {t:.2} s: {dev} m from the setpoint");
        // a moving entry still stops toward the wall (at most 2.5 cm
        // measured); avoidance then moves it out to d*
        assert!(d_low > d0 - 0.04, "entry {t:.2} s: d_min {d_low} < {d0}");
        assert!(d_end > 1.45, "entry {t:.2} s: still at d_min {d_end} m");
        if t >= 5.5 {
            assert!(v < 0.1, "entry {t:.2} s: not at rest ({v} m/s)");
            // Regressed by the bounded reference of issue 18 (|ẋ_d| ≤
            // v_max, |ẍ_d| ≤ a_ref, the braking limit): from rest the entry
            // now steps ẍ_d from +2.9 to −5 m/s² within 20 ms, and the
            // vehicle rises up to 4.3 cm and is up to 4.4 cm from x_d
            // (1.9 cm and 1.3 cm before). Bounded here at what it is, so
            // that it cannot grow unseen; a rate bound on ẍ_d that does
            // not cost clearance elsewhere is still to be designed.
            assert!(
                dev < 0.05,
                "entry {t:.2} s: jolt, {dev} m from the setpoint"
            );
            assert!(dz < 0.05, "entry {t:.2} s: {dz} m of height lost");
            // from rest nothing pushes it toward the wall: d_min (of x_d,
            // from the scans) moves only by their noise, ±1.3 cm measured
            assert!(d_low > d0 - 0.02, "entry {t:.2} s: d_min {d_low} < {d0}");
        } else {
            worst_moving = worst_moving.max(dev);
        }
    }
    eprintln!("worst |x - x_d| while still moving: {worst_moving:.4} m");
}
