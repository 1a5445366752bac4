//! Issue 4, "What must hold", with real processes and both devices on
//! pseudo-terminals:
//! - the multi-process `wall` and `hallway` flights pass with the Hokuyo
//!   (SCIP 2.0) and the autopilot (signed MAVLink 2) on ptys, driven by the
//!   unchanged flight binaries (`haptop-laser` among the processes);
//! - each laser fault scheduled from the scenario (bad checksum, truncated
//!   line, garbage burst, stall, unplug/replug) is detected, the avoidance
//!   stops trusting the laser (laser_ok = 0) within 3 scan periods of its
//!   onset unless the driver's drop left no scan older than 3 periods, and
//!   the driver recovers by itself: measured from the recorded topics
//!   (`devices.json`: every LaserScan the driver published and every change
//!   of laser_ok in ObstacleVelocity), in scan periods, printed as a table.

use haptop_e2e::*;
use serde_json::Value;
use std::os::unix::fs::PermissionsExt;
use std::time::Duration;

/// UTM-30LN scan period \[ns\].
const SCAN_NS: f64 = 25e6;

/// Flies `scenario`; `must_pass`: its checks too (else only a clean run:
/// exit 0 or 1, "checks failed", with every output written).
fn fly(f: &Flight, scenario: &str, must_pass: bool) -> (Value, Vec<String>) {
    // Flight::start's command, without CARGO in the environment: the
    // binaries were built once by bin_dir(); a rebuild by `haptop` itself
    // (other sources changing meanwhile) would eat into the flight's start.
    let mut child = std::process::Command::new(haptop())
        .args(["sim", scenario, "--quiet", "--one-domain", "--out"])
        .arg(&f.out)
        .arg("--vehicle-domain")
        .arg(&f.domain)
        .env_remove("CARGO")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starting haptop");
    let pids = f.wait_for_pids(Duration::from_secs(60));
    let st = wait_timeout(&mut child, Duration::from_secs(150)).expect("flight timed out");
    let out = child.wait_with_output().unwrap();
    let summary = f.json("summary.json");
    let names = pids.into_iter().map(|p| p.0).collect();
    assert!(
        st.success() || (!must_pass && st.code() == Some(1)),
        "{scenario} over ptys failed ({st}):\n{summary:#}\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (summary, names)
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a u64: {v}"))
}

/// The flight ran both devices over ptys, signed, end to end.
fn check_devices(f: &Flight, scenario: &str, names: &[String], duration_s: f64) -> Value {
    for s in [
        "sim",
        "laser",
        "controller",
        "avoidance",
        "trajectory",
        "haptic",
    ] {
        assert!(names.iter().any(|n| n == s), "{s} missing from {names:?}");
    }
    let key = f.out.join("dev/mavlink.key");
    let mode = std::fs::metadata(&key)
        .unwrap_or_else(|e| panic!("{}: {e}", key.display()))
        .permissions()
        .mode();
    assert_eq!(mode & 0o077, 0, "key readable by others: {mode:o}");
    let d = f.json("devices.json");
    let ap = &d["autopilot"];
    let targets = u(&ap["targets_accepted"]);
    // 200 Hz targets over the flight, all through the signed link.
    assert!(
        targets as f64 > 0.8 * 200.0 * duration_s,
        "{scenario}: {targets} SET_ATTITUDE_TARGETs accepted: {ap:#}"
    );
    let rx = ap["rx"].as_str().unwrap_or_default();
    assert!(
        rx.contains("unsigned: 0,") && rx.contains("bad_signature: 0,"),
        "{rx}"
    );
    let scans = d["laser"]["scans"].as_array().expect("scans").len();
    assert!(
        scans as f64 > 0.8 * 40.0 * duration_s,
        "{scenario}: {scans} scans published by haptop-laser"
    );
    d
}

/// One row of the fault table.
struct Measured {
    kind: String,
    scans_missing: i64,
    detect_periods: Option<f64>,
    recover_periods: f64,
    ok_back_periods: Option<f64>,
    /// The supervisor killed and restarted the driver during this fault.
    supervisor_restart: bool,
}

fn measure(laser: &Value, events: &Value) -> Vec<Measured> {
    let laser_hung: Vec<u64> = events["events"]
        .as_array()
        .map(|v| v.as_slice())
        .unwrap_or_default()
        .iter()
        .filter(|e| e["kind"] == "hung" && e["service"] == "laser")
        .filter_map(|e| e["t_ns"].as_u64())
        .collect();
    let scans: Vec<[u64; 4]> = laser["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let a = r.as_array().unwrap();
            [u(&a[0]), u(&a[1]), u(&a[2]), u(&a[3])]
        })
        .collect();
    let changes: Vec<(u64, u64)> = laser["laser_ok_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (u(&c[0]), u(&c[1])))
        .collect();
    let faults = laser["faults"].as_array().expect("faults");
    let mut rows = Vec::new();
    for (i, fv) in faults.iter().enumerate() {
        let kind = fv["fault"]["kind"].as_str().unwrap().to_string();
        let onset = u(&fv["onset_ns"]);
        let end = u(&fv["end_ns"]);
        let next = faults
            .get(i + 1)
            .map(|n| u(&n["onset_ns"]))
            .unwrap_or(u64::MAX);
        let before = scans
            .iter()
            .rev()
            .find(|s| s[0] <= onset)
            .unwrap_or_else(|| panic!("{kind}: no scan before the fault"));
        let after = scans
            .iter()
            .find(|s| s[0] > end.max(onset))
            .unwrap_or_else(|| panic!("{kind}: the driver never published again"));
        // Scans the driver did not publish (acquisition stamps 25 ms apart).
        let scans_missing = ((after[1] as f64 - before[1] as f64) / SCAN_NS).round() as i64 - 1;
        let drop = changes
            .iter()
            .find(|c| c.1 == 0 && c.0 >= onset && c.0 < next)
            .map(|c| c.0);
        let detect_periods = drop.map(|t| (t as f64 - onset as f64) / SCAN_NS);
        let back_from = drop.unwrap_or(onset).max(end);
        let ok_back = changes
            .iter()
            .find(|c| c.1 == 1 && c.0 > back_from && c.0 < next)
            .map(|c| c.0);
        rows.push(Measured {
            supervisor_restart: laser_hung.iter().any(|&t| t >= onset && t < next),
            kind,
            scans_missing,
            detect_periods,
            recover_periods: (after[0] as f64 - end as f64) / SCAN_NS,
            ok_back_periods: ok_back.map(|t| (t as f64 - end as f64) / SCAN_NS),
        });
    }
    rows
}

/// The wall scenario with every laser fault scheduled, written into `dir`.
fn fault_scenario(dir: &std::path::Path) -> std::path::PathBuf {
    let wall = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/wall.toml");
    // Faults 5.5 s apart, so that any 10 s window (the supervisor's restart
    // intensity window, 3 restarts) holds at most two of them, should the
    // supervisor restart the driver, with room for one machine stall.
    let text = std::fs::read_to_string(&wall).expect("wall.toml");
    assert!(text.contains("duration_s = 14.0"), "wall.toml changed");
    let mut text = text.replace("duration_s = 14.0", "duration_s = 25.0");
    text.push_str(
        r#"
[[laser_faults]]
at_s = 1.0
kind = "bad_checksum"

[[laser_faults]]
at_s = 6.5
kind = "truncated_line"

[[laser_faults]]
at_s = 12.0
kind = "garbage_burst"
bytes = 64

[[laser_faults]]
at_s = 17.5
kind = "stall"
duration_s = 0.3

[[laser_faults]]
at_s = 23.0
kind = "unplug"
duration_s = 0.5
"#,
    );
    let p = dir.join("wall-laser-faults.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn flights_over_pseudo_terminals() {
    let _one_at_a_time = flight_lock();
    let _machine = file_flight_lock();

    // (a) wall and hallway, both devices on ptys: every check passes.
    for scenario in ["wall", "hallway"] {
        let f = Flight::new(&format!("dev{scenario}"));
        let (summary, names) = fly(&f, scenario, true);
        assert_eq!(summary["mode"], "multi-process");
        assert!(
            summary["pass"] == true,
            "{scenario} over ptys: checks failed:\n{summary:#}"
        );
        let dur = summary["duration_s"].as_f64().unwrap_or(10.0);
        let d = check_devices(&f, scenario, &names, dur);
        let l = &d["laser"];
        println!(
            "{scenario} over ptys: PASS; {} scans published, {} targets accepted, laser_ok changes {}",
            l["scans"].as_array().unwrap().len(),
            d["autopilot"]["targets_accepted"],
            l["laser_ok_changes"].as_array().unwrap().len()
        );
    }

    // (b) every laser fault, scheduled from the scenario, during a flight.
    let f = Flight::new("devfaults");
    let scen = fault_scenario(&f.out);
    let (summary, names) = fly(&f, scen.to_str().unwrap(), false);
    let dur = summary["duration_s"].as_f64().unwrap_or(14.0);
    let d = check_devices(&f, "wall with laser faults", &names, dur);
    let laser = &d["laser"];
    let events = std::fs::read_to_string(f.out.join("events.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let rows = measure(laser, &events);
    let kinds: Vec<&str> = rows.iter().map(|r| r.kind.as_str()).collect();
    assert_eq!(
        kinds,
        [
            "bad_checksum",
            "truncated_line",
            "garbage_burst",
            "stall",
            "unplug"
        ],
        "every scheduled fault was injected"
    );
    println!(
        "{:<15} {:>13} {:>22} {:>24} {:>24} {:>19}",
        "fault",
        "scans missing",
        "laser_ok=0 after [T]",
        "next scan after end [T]",
        "laser_ok=1 after end [T]",
        "supervisor restart"
    );
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
    for r in &rows {
        println!(
            "{:<15} {:>13} {:>22} {:>24.2} {:>24} {:>19}",
            r.kind,
            r.scans_missing,
            fmt(r.detect_periods),
            r.recover_periods,
            fmt(r.ok_back_periods),
            if r.supervisor_restart { "yes" } else { "no" }
        );
    }
    println!(
        "(T = 25 ms scan period; fault summary pass = {})",
        summary["pass"]
    );
    let emu = &laser["emulator"];
    assert!(
        u(&emu["scans_corrupted"]) >= 3,
        "emulator corrupted scans: {emu}"
    );
    assert!(u(&laser["plugs"]) >= 2, "the unplug replugged the pty");
    for r in &rows {
        // Detected: the faulty scan never reached the avoidance.
        assert!(
            r.scans_missing >= 1,
            "{}: no scan missing, a corrupt scan was published",
            r.kind
        );
        match r.detect_periods {
            // Distrust within 3 scan periods of the onset.
            Some(p) => assert!(
                p <= 3.0,
                "{}: laser_ok = 0 only after {p:.2} periods",
                r.kind
            ),
            // No distrust: then no scan older than 3 periods was in use.
            None => assert!(
                r.scans_missing <= 1,
                "{}: {} scans missing but laser_ok stayed 1",
                r.kind,
                r.scans_missing
            ),
        }
        // The driver recovers by itself (the supervisor never restarted
        // it: a sensor fault is a stale laser, not a hung driver), and the
        // laser is trusted again.
        assert!(
            !r.supervisor_restart,
            "{}: the supervisor restarted the driver",
            r.kind
        );
        assert!(
            r.recover_periods <= 200.0,
            "{}: first scan {:.1} periods after the fault",
            r.kind,
            r.recover_periods
        );
        if r.detect_periods.is_some() {
            assert!(
                r.ok_back_periods.is_some(),
                "{}: laser_ok never came back",
                r.kind
            );
        }
    }
    for r in rows
        .iter()
        .filter(|r| r.kind == "stall" || r.kind == "unplug")
    {
        assert!(
            r.detect_periods.is_some(),
            "{}: a long outage must drop laser_ok",
            r.kind
        );
    }
}
