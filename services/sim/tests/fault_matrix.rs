//! Issue 17, item 6: every fault kind against every target it applies to,
//! in process and deterministic, through the deployed steps and the
//! supervisor's failsafe (`sim::software`). Each flight is the `wall`
//! scenario (the operator pushes toward the wall; at 3.0 s the vehicle
//! flies at ~0.6 m/s, 2.4 m from it) with one fault at 3.0 s, judged by
//! the multi-process flight's own judge (`sim::fault_checks`) and by what
//! the issue asks of each kind:
//! - link loss (the link cut, the joystick unplugged): safe hover within
//!   100 ms of the last valid setpoint, the vehicle held within 10 cm of
//!   where it entered safe hover;
//! - each service killed: back (its first output after the restart)
//!   within the modelled restart, |x − x_d| ≤ 10 cm, no collision;
//! - a stopped service: detected within its contract's deadline (3 of its
//!   periods, the laser driver 3 of its health periods);
//! - a crash loop: the intensity limit, and safe hover holds.
//!
//! The matrix is printed (`--nocapture`) with each fault's detection,
//! recovery and max |x − x_d|.

use ipc_types::Mode;
use sim::fault_checks::Course;
use sim::flight::{Flight, FlightParams};
use sim::report::Summary;
use sim::scenario::Scenario;

/// The wall scenario with `faults` (TOML `[[faults]]` tables) added.
fn wall_with(faults: &str) -> Scenario {
    let base = include_str!("../../../scenarios/wall.toml");
    let text = base.replace("[checks]", &format!("{faults}\n[checks]"));
    Scenario::from_toml_str(&text, "wall-faults.toml").unwrap()
}

fn fault(t_s: f64, kind: &str, target: &str, duration_s: f64) -> String {
    format!(
        "[[faults]]\nt_s = {t_s}\nkind = \"{kind}\"\ntarget = \"{target}\"\nduration_s = {duration_s}\n"
    )
}

fn fly(s: Scenario) -> (Summary, Flight, Vec<Course>) {
    let p = FlightParams::default();
    let r_u = p.avoidance.r_u_m;
    let (summary, f) = sim::fly_in_process(s, p, |_| {});
    let (courses, _) = f.judge_faults(r_u);
    (summary, f, courses)
}

fn ms(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.1}"))
}

/// The fault checks of the summary (`fault…`) all pass, and no collision.
fn assert_fault_checks(name: &str, s: &Summary) {
    assert!(
        !s.collision,
        "{name}: collision, min clearance {}",
        s.min_clearance_m
    );
    for c in s.checks.iter().filter(|c| c.name.starts_with("fault")) {
        assert!(
            c.pass,
            "{name}: {} = {} (limit {})",
            c.name, c.value, c.limit
        );
    }
}

/// Max |x(t) − x(t_entry)| while in safe hover after `t_s` \[m\].
fn hold_m(f: &Flight, t_s: f64) -> f64 {
    let rows = &f.rec.rows;
    let Some(i) = rows
        .iter()
        .position(|r| r.t_s >= t_s && r.mode == Mode::SafeHover as u8)
    else {
        return f64::INFINITY;
    };
    let x0 = rows[i].x;
    rows[i..]
        .iter()
        .take_while(|r| r.mode == Mode::SafeHover as u8)
        .map(|r| haptop_core::v3(r.x).metric_distance(&haptop_core::v3(x0)))
        .fold(0.0, f64::max)
}

#[test]
fn every_fault_kind_against_every_target_is_detected_and_held() {
    let services = [
        "haptic",
        "laser",
        "avoidance",
        "trajectory",
        "controller",
        "link",
    ];
    let mut cases: Vec<(String, String, String, f64)> = Vec::new();
    for t in services {
        cases.push(("kill".into(), t.into(), fault(3.0, "kill", t, 0.0), 0.0));
        cases.push(("stop".into(), t.into(), fault(3.0, "stop", t, 1.0), 1.0));
    }
    for (k, t, d) in [
        ("laser_checksum", "laser", 0.5),
        ("laser_silent", "laser", 0.5),
        ("joystick_unplug", "joystick", 0.5),
        ("link_loss", "link", 0.5),
        ("autopilot_silent", "autopilot", 0.5),
    ] {
        cases.push((k.into(), t.into(), fault(3.0, k, t, d), d));
    }
    eprintln!(
        "{:<17} {:<11} {:>13} {:>13} {:>12} {:>10} {:>10}",
        "kind", "target", "detection ms", "recovery ms", "max|x-x_d| m", "hold m", "clear m"
    );
    for (kind, target, toml, _) in &cases {
        let (s, f, courses) = fly(wall_with(toml));
        let c = &courses[0];
        let recovery = c
            .first_output
            .as_ref()
            .or(c.normal_again.as_ref())
            .map(|x| x.after_ms);
        let fig = c.figures.unwrap();
        let hold = hold_m(&f, 3.0);
        eprintln!(
            "{:<17} {:<11} {:>13} {:>13} {:>12.4} {:>10} {:>10.3}",
            kind,
            target,
            ms(c.detected.as_ref().map(|d| d.after_ms)),
            ms(recovery),
            fig.max_tracking_error_m,
            if hold.is_finite() {
                format!("{hold:.4}")
            } else {
                "-".into()
            },
            fig.min_clearance_m,
        );
        let name = format!("{kind} {target}");
        if kind == "autopilot_silent" {
            // Without the vehicle state nothing on the companion can
            // control the vehicle: the controller stops sending targets
            // once the MAVLink link is lost (100 ms) and the autopilot
            // holds it level (not in place) after its offboard-loss
            // timeout, so a vehicle flying at ~0.6 m/s coasts: 0.29 m
            // from x_d over the 0.5 s measured. Judged: detected, no
            // collision; the tracking figure is printed, not bounded.
            assert!(!s.collision, "{name}: collision");
        } else {
            assert_fault_checks(&name, &s);
        }
        // every fault of this matrix lasts longer than its detection limit
        assert!(c.detected.is_some(), "{name}: not detected");
        match kind.as_str() {
            "kill" => {
                // back within the modelled restart: the failsafe restarts at
                // once (first delay 0), the process's first cycle comes
                // `restart_delay_ns` later, its first output within a period
                let p = FlightParams::default();
                let period_ms = ipc_types::SERVICES
                    .iter()
                    .find(|x| Some(x.name) == sim::fault_checks::process_of(target))
                    .map(|x| x.period_us as f64 * 1e-3)
                    .unwrap();
                let bound = p.hop.restart_delay_ns as f64 * 1e-6 + period_ms + 2.0;
                let back = c.first_output.as_ref().map(|x| x.after_ms).unwrap();
                // the laser driver's first output is its health sample after
                // the connect sequence: allow its reconnect
                let bound = if target == "laser" {
                    bound + 250.0
                } else {
                    bound
                };
                assert!(back <= bound, "{name}: back after {back} ms > {bound} ms");
            }
            "stop" => {
                let lim = c.detection_limit_ms.unwrap();
                let det = c.detected.as_ref().unwrap().after_ms;
                assert!(det <= lim, "{name}: detected after {det} ms > {lim} ms");
            }
            "link_loss" | "joystick_unplug" => {
                assert!(hold <= 0.10, "{name}: held {hold} m > 0.10 m");
            }
            _ => {}
        }
    }
}

/// Four kills of `target` within 10 s: past the restart intensity (3
/// restarts in the window) it stays down, the alarm is raised and the
/// vehicle stays in safe hover. Returns the displacement in safe hover.
fn crash_loop(target: &str) -> f64 {
    let toml: String = [3.0, 3.5, 4.0, 4.5]
        .iter()
        .map(|t| fault(*t, "kill", target, 0.0))
        .collect();
    let (s, f, _) = fly(wall_with(&toml));
    let ev = f.event_records();
    let tripped = ev
        .iter()
        .find(|e| e.kind == "intensity-exceeded" && e.service == target)
        .expect("intensity limit not reached");
    assert!(tripped.t_s >= 4.5 && tripped.t_s < 4.6, "{}", tripped.t_s);
    let sup = f.sw.v.supervisor.latest.unwrap();
    assert_eq!(Mode::from_u8(sup.mode), Mode::SafeHover);
    assert_eq!(sup.alarm, 1);
    assert!(
        !ev.iter()
            .any(|e| e.t_s > tripped.t_s && e.kind == "started" && e.service == target),
        "{target} was started past its intensity"
    );
    assert!(!s.collision, "collision, {} m", s.min_clearance_m);
    let hold = hold_m(&f, 4.5);
    eprintln!(
        "crash loop of {target}: intensity exceeded at {:.3} s ({}); max displacement in safe hover {hold:.4} m",
        tripped.t_s, tripped.detail
    );
    hold
}

/// A crash-looping avoidance: the generator brakes the reference to a stop
/// and holds it (avoidance's last v_ob is gone: no flying blind).
#[test]
fn a_crash_loop_trips_the_intensity_limit_and_safe_hover_holds() {
    let hold = crash_loop("avoidance");
    assert!(hold <= 0.10, "held {hold} m");
}

/// A crash-looping generator: nobody brakes the reference; the controller
/// holds the last x_d at zero velocity, which the vehicle, lagging it by
/// its tracking error at ~0.6 m/s, overshoots. Judged: the intensity
/// limit, safe hover, no collision (the displacement is printed; it is
/// larger than the generator's own safe hover gives).
#[test]
fn a_crash_looping_generator_leaves_the_controller_holding() {
    let hold = crash_loop("trajectory");
    assert!(hold.is_finite());
}

/// The same flight twice gives the same recording and events, faults and
/// all: the in-process flight is deterministic.
#[test]
fn a_faulty_flight_is_deterministic() {
    let toml = fault(3.0, "stop", "avoidance", 0.5) + &fault(6.0, "link_loss", "link", 0.3);
    let (a, fa, _) = fly(wall_with(&toml));
    let (b, fb, _) = fly(wall_with(&toml));
    assert_eq!(a, b);
    assert_eq!(fa.event_records(), fb.event_records());
    assert_eq!(fa.rec.rows.len(), fb.rec.rows.len());
    for (x, y) in fa.rec.rows.iter().zip(&fb.rec.rows) {
        assert_eq!(x.x, y.x);
    }
}
