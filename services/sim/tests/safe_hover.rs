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

use sim::flight::{Flight, FlightParams};
use sim::scenario::Scenario;

/// Max |x(t) − x(t_entry)| over the `hold_s` after safe hover at `t_entry_s`,
/// and the speed at entry.
fn hold_after(t_entry_s: f64, hold_s: f64) -> (f64, f64) {
    let s = Scenario::load("wall").unwrap();
    let mut f = Flight::new(s, FlightParams::default());
    while f.world.t_s() < t_entry_s {
        f.step();
    }
    f.sw.safe_hover = true;
    let x0 = f.world.vehicle.state.x_m;
    let v = f.world.vehicle.state.v_mps;
    let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let mut max: f64 = 0.0;
    while f.world.t_s() < t_entry_s + hold_s {
        f.step();
        let x = f.world.vehicle.state.x_m;
        let d = ((x[0] - x0[0]).powi(2) + (x[1] - x0[1]).powi(2) + (x[2] - x0[2]).powi(2)).sqrt();
        max = max.max(d);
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
    assert!(worst.0 < 0.0975, "{worst:?}");
}
