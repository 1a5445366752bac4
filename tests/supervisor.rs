//! Issue 5, "What must hold", with real processes in the `wall` scenario:
//! (a) link loss: kill the haptic process → safe hover out within 100 ms of
//!     the last valid setpoint, the vehicle holds within 10 cm, control
//!     resumes after the release (re-centred joystick) without a setpoint jump;
//! (b) SIGKILL each vehicle service in turn → back and producing within
//!     300 ms, no collision, the vehicle within 10 cm of its setpoint;
//! (c) SIGSTOP a service for 2 s → detected within 3 of its periods, killed
//!     and restarted, no collision;
//! (d) `haptop restart avoidance` during the approach keeps every check
//!     passing: the successor starts next to the running instance and takes
//!     over once it produces (no gap, no fault, no mode change).
//! (e) crash loop: a service whose binary dies at every start trips the
//!     restart-intensity limit; the vehicle stays in safe hover, no storm;
//! (f) no false alarm: a 60 s nominal flight has zero safe-hover events and
//!     zero restarts.
//! Every figure is taken from the supervisor's events.json (CLOCK_MONOTONIC
//! times of the topics it saw) and supervisor_trace.csv; the fault times from
//! this test's own CLOCK_MONOTONIC, the same clock.

use haptop_e2e::*;
use std::process::Command;
use std::time::{Duration, Instant};

/// (a) Link loss. The operator pushes from 0.5 s to the release at 8 s:
/// after the haptic restart the stream is back but the handle is out of
/// the sphere, so safe hover lasts until the release re-centres it.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn link_loss_means_safe_hover_then_resume_after_recentring() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-link");
    let child = f.start("wall", &[]);
    f.wait_for_pids(Duration::from_secs(120));
    let t0 = Instant::now();
    at(t0, 3.0);
    let kill_ns = mono_ns();
    signal(pid_of(&f, "haptic"), libc::SIGKILL);
    let r = finish(&f, child);
    let hover = r
        .mode_event("safe-hover", kill_ns)
        .unwrap_or_else(|| panic!("no safe hover after the kill:\n{}", r.stderr));
    let last_valid = hover["last_valid_joy_ns"].as_u64().unwrap();
    let published = hover["published_ns"].as_u64().unwrap();
    let latency = published.saturating_sub(last_valid);
    eprintln!(
        "link loss: last valid setpoint → safe-hover published {:.1} ms (kill → published {:.1} ms), faults {}",
        latency as f64 * 1e-6,
        published.saturating_sub(kill_ns) as f64 * 1e-6,
        hover["faults"]
    );
    assert!(last_valid > 0 && last_valid <= kill_ns + 5 * MS);
    assert!(latency < 100 * MS, "{} ms", latency / MS);
    let hover_t = hover["t_ns"].as_u64().unwrap();
    let resume = r
        .mode_event("normal", hover_t)
        .unwrap_or_else(|| panic!("control never resumed:\n{}", r.stderr));
    let resume_t = resume["t_ns"].as_u64().unwrap();
    // it resumes only after the release (8 s) re-centred the handle
    let kill_to_resume = (resume_t - kill_ns) as f64 * 1e-9;
    assert!(
        kill_to_resume > 4.0,
        "resumed {kill_to_resume:.2} s after the kill, before the release"
    );
    // The hold: x_d is re-based where the vehicle was and braked to a stop;
    // the vehicle, flying at ~0.6 m/s when the link died, stops past it
    // (overshoot), comes back and settles.
    let hold = r.hold("link loss", hover, resume_t);
    let settled = r.max_tracking(hover_t + 2_500 * MS, resume_t);
    eprintln!(
        "link loss: |x - x_d| after 2.5 s {:.4} m; safe hover {:.2} s",
        settled,
        (resume_t - hover_t) as f64 * 1e-9
    );
    // Issue 5: within 10 cm. Measured 8.9-9.3 cm entering at ~0.6 m/s: x_d
    // braked at safe_hover_brake_mps2 plus the autopilot's attitude lag
    // (services/sim/tests/safe_hover.rs: 9.55 cm at the worst phase in
    // process). Also require the settled hold.
    assert!(hold < 0.10, "{hold}");
    assert!(settled < 0.02, "{settled}");
    // no setpoint jump when control resumes: x_d continuous across it
    let jump = r.max_setpoint_step_around(resume_t);
    eprintln!("link loss: max x_d step around the resume {:.4} m", jump);
    assert!(jump < 0.01, "{jump}");
    let back = r
        .first("producing", "haptic", kill_ns)
        .expect("haptic back");
    eprintln!(
        "link loss: haptic producing again {:.1} ms after the kill",
        back["first_output_ns"]
            .as_u64()
            .unwrap()
            .saturating_sub(kill_ns) as f64
            * 1e-6
    );
    assert!(!r.collision());
}

/// (b) + (c): SIGKILL controller, trajectory, avoidance (and the laser
/// driver when it runs) in turn, then SIGSTOP the trajectory for 2 s.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn killed_or_stopped_services_are_back_within_300ms() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-kill");
    let child = f.start("wall", &[]);
    let names: Vec<String> = f
        .wait_for_pids(Duration::from_secs(120))
        .into_iter()
        .map(|p| p.0)
        .collect();
    let t0 = Instant::now();
    let mut victims = vec!["controller", "trajectory", "avoidance"];
    if names.iter().any(|n| n == "laser") {
        victims.push("laser");
    }
    let mut kills = Vec::new();
    for (k, name) in victims.iter().enumerate() {
        at(t0, 1.5 + 1.5 * k as f64);
        let pid = pid_of(&f, name);
        let t = mono_ns();
        signal(pid, libc::SIGKILL);
        kills.push((*name, t));
    }
    at(t0, 8.5);
    let stopped_pid = pid_of(&f, "trajectory");
    let stop_ns = mono_ns();
    signal(stopped_pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(2));
    signal(stopped_pid, libc::SIGCONT);
    let r = finish(&f, child);
    eprintln!("fault                         detection_ms  recovery_ms  max_|x-x_d|_m  max_displacement_m");
    for (name, t) in &kills {
        let det = r
            .first("exited", name, *t)
            .unwrap_or_else(|| panic!("{name}: exit not seen:\n{}", r.stderr));
        let back = r
            .first("producing", name, *t)
            .unwrap_or_else(|| panic!("{name}: not back:\n{}", r.stderr));
        let det_ms = det["t_ns"].as_u64().unwrap().saturating_sub(*t) as f64 * 1e-6;
        let back_t = back["first_output_ns"].as_u64().unwrap();
        let rec_ms = back_t.saturating_sub(*t) as f64 * 1e-6;
        let dev = r.max_tracking(*t, back_t + 500 * MS);
        let disp = r.max_displacement(*t, back_t);
        eprintln!("SIGKILL {name:<21} {det_ms:>12.1} {rec_ms:>12.1} {dev:>14.3} {disp:>19.3}");
        assert!(rec_ms < 300.0, "{name}: back after {rec_ms} ms");
        assert!(dev < 0.10, "{name}: {dev} m from the setpoint");
    }
    let hung = r
        .first("hung", "trajectory", stop_ns)
        .unwrap_or_else(|| panic!("SIGSTOP not detected:\n{}", r.stderr));
    let age = hung["duration_ns"].as_u64().unwrap();
    let det_ms = hung["t_ns"].as_u64().unwrap().saturating_sub(stop_ns) as f64 * 1e-6;
    let back = r
        .first("producing", "trajectory", stop_ns)
        .expect("trajectory back");
    let back_t = back["first_output_ns"].as_u64().unwrap();
    let rec_ms = back_t.saturating_sub(stop_ns) as f64 * 1e-6;
    eprintln!(
        "SIGSTOP trajectory 2 s        {det_ms:>12.1} {rec_ms:>12.1} {:>14.3} {:>19.3}   (output age at detection {:.1} ms = {:.2} periods)",
        r.max_tracking(stop_ns, back_t + 500 * MS),
        r.max_displacement(stop_ns, back_t),
        age as f64 * 1e-6,
        age as f64 / 5e6
    );
    // detected at 3 periods of the 5 ms loop (+ one 2 ms check)
    assert!(age <= 3 * 5 * MS + 2 * MS + MS, "age {age}");
    assert!(det_ms < 100.0, "{det_ms}");
    assert!(rec_ms < 300.0, "{rec_ms}");
    assert!(!r.collision(), "collision");
    let failed = r.events.iter().any(|e| e["kind"] == "intensity-exceeded");
    assert!(
        !failed,
        "one fault per service must not trip the intensity limit"
    );
}

/// (d) `haptop restart avoidance` during the approach to the wall.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn operator_restart_of_avoidance_keeps_every_check() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-restart");
    // no supervisor yet: a clear error
    let o = Command::new(haptop())
        .args(["status", "--domain", &f.domain])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no supervisor answers"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let child = f.start("wall", &[]);
    f.wait_for_pids(Duration::from_secs(120));
    let old = pid_of(&f, "avoidance");
    let t0 = Instant::now();
    at(t0, 3.5);
    let st = Command::new(haptop())
        .args(["status", "--domain", &f.domain])
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&st.stdout).to_string();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    eprintln!("{table}");
    assert!(table.starts_with("mode normal"), "{table}");
    for s in ["sim", "controller", "trajectory", "avoidance", "haptic"] {
        let line = table
            .lines()
            .find(|l| l.starts_with(s))
            .unwrap_or_else(|| panic!("{s} missing:\n{table}"));
        assert!(line.contains(" up "), "{line}");
    }
    let req_ns = mono_ns();
    let o = Command::new(haptop())
        .args(["restart", "avoidance", "--domain", &f.domain])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bad = Command::new(haptop())
        .args(["restart", "nosuch", "--domain", &f.domain])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let r = finish(&f, child);
    // make before break: the successor runs next to the old instance and
    // takes over once it produces; the old one is stopped only then
    let started = r
        .first("successor-started", "avoidance", req_ns)
        .unwrap_or_else(|| panic!("no successor started:\n{}", r.stderr));
    let handover = r
        .first("handover", "avoidance", req_ns)
        .unwrap_or_else(|| panic!("no handover:\n{}", r.stderr));
    let t_hand = handover["t_ns"].as_u64().unwrap();
    eprintln!(
        "haptop restart avoidance: successor started {:.1} ms after the request, handover {:.1} ms after it",
        started["t_ns"].as_u64().unwrap().saturating_sub(req_ns) as f64 * 1e-6,
        t_hand.saturating_sub(req_ns) as f64 * 1e-6
    );
    // no gap: the avoidance output never went stale, no fault, no mode change
    for kind in ["exited", "hung", "handover-failed", "restarted"] {
        assert!(
            r.first(kind, "avoidance", req_ns).is_none(),
            "{kind} after the operator restart:\n{}",
            r.stderr
        );
    }
    assert!(
        r.mode_event("safe-hover", req_ns).is_none(),
        "safe hover after the operator restart:\n{}",
        r.stderr
    );
    assert_ne!(pid_of(&f, "avoidance"), old, "a new process");
    assert!(
        r.summary["pass"] == true,
        "checks failed after the restart:\n{:#}\n{}",
        r.summary["checks"],
        r.stderr
    );
    let restarts = f.json("events.json")["restarts"]["avoidance"].as_u64();
    assert_eq!(restarts, Some(1));
}

/// (e) Crash loop. The flight runs from a copy of the binaries; mid-flight
/// the avoidance binary is replaced by one that dies at once (an operator
/// installing a broken build), then the running avoidance is killed.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn crash_loop_trips_the_intensity_limit_and_safe_hover_holds() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-crash");
    let bins = f.out.join("bin");
    std::fs::create_dir_all(&bins).unwrap();
    for e in std::fs::read_dir(bin_dir()).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let is_bin = (name == "haptop" || name.starts_with("haptop-"))
            && !name.contains('.')
            && e.path().is_file();
        if is_bin {
            std::fs::copy(e.path(), bins.join(&name)).unwrap();
        }
    }
    let child = f.start_exe(&bins.join("haptop"), "wall", &[]);
    f.wait_for_pids(Duration::from_secs(120));
    let t0 = Instant::now();
    at(t0, 2.0);
    let broken = bins.join("haptop-avoidance");
    std::fs::remove_file(&broken).unwrap();
    std::fs::write(
        &broken,
        "#!/bin/sh\necho 'haptop-avoidance: broken build (crash-loop test)' >&2\nexit 1\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&broken, std::fs::Permissions::from_mode(0o755)).unwrap();
    let kill_ns = mono_ns();
    signal(pid_of(&f, "avoidance"), libc::SIGKILL);
    let r = finish(&f, child);
    let max = ipc_types::contract::CONTRACTS[ipc_types::svc::AVOIDANCE as usize]
        .restart
        .max_restarts as usize;
    let restarts: Vec<&serde_json::Value> = r
        .events
        .iter()
        .filter(|e| e["kind"] == "restarted" && e["service"] == "avoidance")
        .collect();
    let tripped = r
        .first("intensity-exceeded", "avoidance", kill_ns)
        .unwrap_or_else(|| panic!("intensity limit not tripped:\n{}", r.stderr));
    let trip_t = tripped["t_ns"].as_u64().unwrap();
    let hover = r
        .mode_event("safe-hover", kill_ns)
        .unwrap_or_else(|| panic!("no safe hover:\n{}", r.stderr));
    let hover_t = hover["t_ns"].as_u64().unwrap();
    let end_t = r.trace.last().map(|t| t.t).unwrap_or(hover_t);
    let disp = r.max_displacement(hover_t, end_t);
    eprintln!(
        "crash loop: {} restarts (limit {max}), intensity exceeded {:.0} ms after the kill, safe hover {:.1} ms after it, alarm {}, max displacement in safe hover {:.3} m",
        restarts.len(),
        trip_t.saturating_sub(kill_ns) as f64 * 1e-6,
        hover_t.saturating_sub(kill_ns) as f64 * 1e-6,
        f.json("events.json")["alarm"],
        disp
    );
    assert_eq!(restarts.len(), max, "restarts: no storm, exactly the limit");
    assert!(
        r.mode_event("normal", hover_t).is_none(),
        "left safe hover with avoidance down:\n{}",
        r.stderr
    );
    assert_eq!(f.json("events.json")["alarm"], true);
    assert!(!r.collision(), "collision");
    assert!(disp < 0.10, "{disp} m");
}

/// (f) No false alarm over a 60 s nominal flight: the wall scenario flown
/// for 60 s (approach, stop at the wall, release, rest).
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn sixty_second_nominal_flight_has_no_false_alarm() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-60s");
    let scen = f.wall_lasting(60, "nominal60");
    let child = f.start(&scen, &[]);
    let r = finish_within(&f, child, Duration::from_secs(150));
    let ev = f.json("events.json");
    let hovers: Vec<&serde_json::Value> = r
        .events
        .iter()
        .filter(|e| e["kind"] == "mode" && e["mode"] == "safe-hover")
        .collect();
    let restarts = ev["restarts"]
        .as_object()
        .map(|m| m.values().filter_map(|v| v.as_u64()).sum::<u64>())
        .unwrap_or(u64::MAX);
    let faults: Vec<String> = r
        .events
        .iter()
        .filter(|e| e["kind"] != "mode" && e["kind"] != "producing")
        .map(|e| format!("{} {}", e["kind"], e["service"]))
        .collect();
    eprintln!(
        "60 s nominal flight: safe-hover events {}, restarts {restarts}, other events {faults:?}, collision {}",
        hovers.len(),
        r.collision()
    );
    assert!(
        hovers.is_empty(),
        "safe hover in a nominal flight:\n{}",
        r.stderr
    );
    assert_eq!(restarts, 0, "restarts in a nominal flight:\n{}", r.stderr);
    assert_eq!(ev["safe_hover_events"], 0);
    assert!(!r.collision());
}

/// The supervisor's pid: the front's child running `haptop supervise`.
fn supervisor_pid(front: u32) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        let ppid: u32 = stat
            .get(stat.rfind(')')? + 2..)?
            .split_whitespace()
            .nth(1)?
            .parse()
            .ok()?;
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        (ppid == front && cmd.split(|b| *b == 0).any(|a| a == b"supervise")).then_some(pid)
    })
}

/// (b') The supervisor itself SIGKILLed mid-approach: the front (a child
/// subreaper) restarts it with `--adopt`; it takes over the running
/// services without restarting any, stays in the flight's mode, and every
/// check of the scenario passes.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn killed_supervisor_is_replaced_and_adopts_the_running_world() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("sv-self");
    let child = f.start("wall", &[]);
    let before = f.wait_for_pids(Duration::from_secs(120));
    let t0 = Instant::now();
    at(t0, 3.0);
    let sup = supervisor_pid(child.id()).expect("no supervisor process");
    let kill_ns = mono_ns();
    signal(sup, libc::SIGKILL);
    let r = finish(&f, child);
    let front = f.json("front_events.json");
    let ev = front.as_array().expect("front events");
    let died = ev
        .iter()
        .find(|e| e["kind"] == "supervisor-died")
        .expect("death not seen");
    let restarted = ev
        .iter()
        .find(|e| e["kind"] == "supervisor-restarted")
        .expect("not restarted");
    assert_ne!(restarted["pid"].as_u64(), Some(sup as u64));
    let adopted = r
        .events
        .iter()
        .find(|e| e["kind"] == "adopted")
        .unwrap_or_else(|| panic!("no adoption:\n{}", r.stderr));
    let det_ms = died["t_ns"].as_u64().unwrap().saturating_sub(kill_ns) as f64 * 1e-6;
    let rec_ms = adopted["t_ns"].as_u64().unwrap().saturating_sub(kill_ns) as f64 * 1e-6;
    eprintln!(
        "SIGKILL supervisor: death seen {det_ms:.1} ms, new supervisor publishing (adopted, mode {}) {rec_ms:.1} ms after the kill; {}; max |x - x_d| over the flight {:.3} m",
        adopted["mode"], adopted["detail"], r.summary["max_tracking_error_m"]
    );
    assert_eq!(adopted["mode"], "normal");
    assert!(rec_ms < 300.0, "{rec_ms} ms");
    // nothing restarted: the same processes fly on
    let after = f.wait_for_pids(Duration::from_secs(1));
    assert_eq!(before, after, "services changed");
    assert!(
        !r.events
            .iter()
            .any(|e| e["kind"] == "restarted" || (e["kind"] == "mode" && e["mode"] == "safe-hover")),
        "the takeover disturbed the flight:\n{}",
        r.stderr
    );
    assert!(r.summary["max_tracking_error_m"].as_f64().unwrap() < 0.10);
    assert!(
        r.summary["pass"] == true,
        "checks failed:\n{:#}\n{}",
        r.summary["checks"],
        r.stderr
    );
}
