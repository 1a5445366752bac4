//! Issue 6, "What must hold", with real processes: the ground station
//! (`haptic`, `gs-link`) in its own iceoryx2 domain, the vehicle in another,
//! joined only by the Zenoh link (QUIC, mTLS, ACL) — on loopback, and
//! through `haptop netem` with 10 % random loss and 20 ms ± 10 ms delay.
//! - `wall` and `hallway` pass every check, both ways;
//! - a partition is detected and safe hover commanded within 100 ms of the
//!   last setpoint that arrived (the supervisor's events.json: the
//!   production time of the last valid setpoint, mapped into the vehicle
//!   clock by the link, and the publication time of the safe-hover state);
//! - a 60 s flight with 10 % loss has zero false link-loss events.
//!
//! The setpoint latency across the link is in link.json (the vehicle link's
//! p50/p99); `haptop bench --link` compares it with a plain UDP round trip.

use haptop_e2e::*;
use std::time::{Duration, Instant};

const LOSSY: &str = "loss=0.1,delay_ms=20,jitter_ms=10";
/// The WiFi's delay without its loss: the partition test judges the
/// detection, not QUIC's congestion control (see the 60 s test).
const DELAYED: &str = "delay_ms=20,jitter_ms=10";

fn fly_linked(
    f: &Flight,
    scenario: &str,
    extra: &[&str],
) -> (serde_json::Value, serde_json::Value) {
    let mut child = f.start(scenario, extra);
    let st = wait_timeout(&mut child, Duration::from_secs(150)).expect("flight timed out");
    let out = child.wait_with_output().unwrap();
    let summary = f.try_json("summary.json").unwrap_or_else(|e| {
        panic!(
            "{scenario} {extra:?}: {e} ({st}); the supervisor's events: {:#}\nstderr:\n{}",
            f.try_json("events.json").unwrap_or_default()["events"],
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(
        st.success() && summary["pass"] == true,
        "{scenario} {extra:?} failed ({st}):\n{summary:#}\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let link = f.json("link.json");
    eprintln!("{scenario} {extra:?}: link {link}");
    (summary, link)
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn wall_and_hallway_fly_with_the_ground_station_behind_the_link() {
    fly_both(&[(None, "loopback")]);
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn wall_and_hallway_fly_through_10_percent_loss_and_20ms_delay() {
    fly_both(&[(Some(LOSSY), "lossy")]);
}

fn fly_both(links: &[(Option<&str>, &str)]) {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("ln-fly");
    for &(impair, tag) in links {
        for scenario in ["wall", "hallway"] {
            let mut extra = vec!["--link"];
            if let Some(i) = impair {
                extra.extend(["--link-impair", i]);
            }
            let (summary, link) = fly_linked(&f, scenario, &extra);
            // both ends ran and the setpoints crossed
            let pids = f.wait_for_pids(Duration::from_secs(1));
            for s in ["gs-link", "uav-link", "haptic"] {
                assert!(pids.iter().any(|(n, _)| n == s), "{s} missing: {pids:?}");
            }
            let v = &link["vehicle"];
            assert!(v["setpoints"].as_u64().unwrap() > 1000, "{link}");
            assert_eq!(v["rejected_malformed"], 0, "{link}");
            eprintln!(
                "{scenario} over the {tag} link: pass {}, setpoint latency p50 {:.2} ms p99 {:.2} ms, rtt {:.2} ms, loss {:.3}",
                summary["pass"],
                v["setpoint_latency_p50_ms"].as_f64().unwrap_or(f64::NAN),
                v["setpoint_latency_p99_ms"].as_f64().unwrap_or(f64::NAN),
                v["rtt_ms"].as_f64().unwrap_or(f64::NAN),
                v["loss_ratio_last_s"].as_f64().unwrap_or(f64::NAN),
            );
            if impair.is_some() {
                let n = f.json("netem.json");
                let up = &n["up"];
                let lost = up["lost"].as_f64().unwrap() / up["received"].as_f64().unwrap();
                assert!((lost - 0.1).abs() < 0.03, "netem up loss {lost}: {n}");
            }
        }
    }
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn partition_means_safe_hover_within_100ms_then_resume_after_recentring() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("ln-cut");
    let child = f.start("wall", &["--link-impair", DELAYED]);
    let netem = pid_of(&f, "netem");
    let t0 = Instant::now();
    at(t0, 3.0);
    let cut_ns = mono_ns();
    signal(netem, libc::SIGUSR1);
    at(t0, 5.0);
    signal(netem, libc::SIGUSR2);
    let r = finish(&f, child);
    let hover = r
        .mode_event("safe-hover", cut_ns)
        .unwrap_or_else(|| panic!("no safe hover after the partition:\n{}", r.stderr));
    let last_valid = hover["last_valid_joy_ns"].as_u64().unwrap();
    let published = hover["published_ns"].as_u64().unwrap();
    let latency = published.saturating_sub(last_valid);
    eprintln!(
        "partition: last setpoint that arrived → safe-hover published {:.1} ms; cut → published {:.1} ms; faults {}",
        latency as f64 * 1e-6,
        published.saturating_sub(cut_ns) as f64 * 1e-6,
        hover["faults"]
    );
    // the last setpoint that arrived was sent before the cut (+ the delay)
    assert!(last_valid > 0 && last_valid <= cut_ns + 40 * MS);
    assert!(latency < 100 * MS, "{} ms", latency / MS);
    let hover_t = hover["t_ns"].as_u64().unwrap();
    let resume = r
        .mode_event("normal", hover_t)
        .unwrap_or_else(|| panic!("control never resumed:\n{}", r.stderr));
    let resume_t = resume["t_ns"].as_u64().unwrap();
    let hold = r.hold("partition", hover, resume_t);
    eprintln!(
        "partition: safe hover {:.2} s",
        (resume_t - hover_t) as f64 * 1e-9
    );
    // Issue 5: within 10 cm. Measured 8.9-9.3 cm (the stop from ~0.6 m/s at
    // the autopilot's attitude limit: services/sim/tests/safe_hover.rs).
    assert!(hold < 0.10, "{hold}");
    let jump = r.max_setpoint_step_around(resume_t);
    eprintln!("partition: max x_d step around the resume {jump:.4} m");
    assert!(jump < 0.01, "{jump}");
    assert!(!r.collision());
    let n = f.json("netem.json");
    assert_eq!(n["partitions"].as_array().map(|p| p.len()), Some(1), "{n}");
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn sixty_second_lossy_flight_has_no_false_link_loss() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("ln-60s");
    let scen = f.wall_lasting(60, "lossy60");
    let child = f.start(&scen, &["--link-impair", LOSSY]);
    let r = finish_within(&f, child, Duration::from_secs(180));
    let link_events: Vec<&serde_json::Value> = r
        .events
        .iter()
        .filter(|e| e["kind"] == "mode" && e["mode"] == "safe-hover")
        .filter(|e| {
            let f = e["faults"].as_str().unwrap_or("");
            f.contains("joystick-stale") || f.contains("link-stale")
        })
        .collect();
    let other: Vec<String> = r
        .events
        .iter()
        .filter(|e| e["kind"] != "producing")
        .map(|e| format!("{} {} {}", e["kind"], e["service"], e["faults"]))
        .collect();
    let n = f.json("netem.json");
    eprintln!(
        "60 s over 10 % loss: false link-loss events {}; all events {other:?}; netem {n}; link {}",
        link_events.len(),
        f.json("link.json")
    );
    assert!(link_events.is_empty(), "false link loss:\n{}", r.stderr);
    let up = &n["up"];
    assert!(up["lost"].as_u64().unwrap() > 1000, "{n}");
}

/// Issue 5 (b) for the two ends of the link, which run in every default
/// flight (the wall scenario, flown for 20 s):
/// - SIGKILL the vehicle's end mid-approach, the operator still pushing;
/// - SIGKILL the ground's end at rest after the release;
/// - SIGKILL the vehicle's end again at rest.
///
/// Each end must be back and producing within 300 ms of its kill. Meanwhile
/// no setpoint crosses, so safe hover must be out within 100 ms of the last
/// one that did, and the vehicle holds. At rest (the handle re-centred)
/// control resumes once setpoints cross again, without a setpoint jump,
/// within 300 ms of either kill: the ground's end dials again when it
/// restarts; after the vehicle's end restarts, the ground's probe finds the
/// new peer and reopens its lanes at once, instead of waiting out the Zenoh
/// lease (`link::zconfig::LEASE_MS`, 2 s) of its sessions to the dead one.
#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn killed_link_ends_are_back_within_300ms_and_the_vehicle_holds() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("ln-kill");
    let scen = f.wall_lasting(20, "wall20");
    let child = f.start(&scen, &["--link"]);
    f.wait_for_pids(Duration::from_secs(120));
    let t0 = Instant::now();
    let mut kills = Vec::new();
    for (t, name) in [(2.5, "uav-link"), (10.0, "gs-link"), (14.0, "uav-link")] {
        at(t0, t);
        let pid = pid_of(&f, name);
        kills.push((name, t, mono_ns()));
        signal(pid, libc::SIGKILL);
    }
    let r = finish_within(&f, child, Duration::from_secs(180));
    eprintln!("fault                       detection_ms  back_ms  safe_hover_ms  resume_ms  hold_m  x_d_step_m");
    for (name, t, kill) in kills {
        let det = r
            .first("exited", name, kill)
            .unwrap_or_else(|| panic!("{name}: exit not seen:\n{}", r.stderr));
        let back = r
            .first("producing", name, kill)
            .unwrap_or_else(|| panic!("{name}: not back:\n{}", r.stderr));
        let hover = r
            .mode_event("safe-hover", kill)
            .unwrap_or_else(|| panic!("{name}: no safe hover:\n{}", r.stderr));
        let det_ms = det["t_ns"].as_u64().unwrap().saturating_sub(kill) as f64 * 1e-6;
        let back_ms = back["first_output_ns"]
            .as_u64()
            .unwrap()
            .saturating_sub(kill) as f64
            * 1e-6;
        let last_valid = hover["last_valid_joy_ns"].as_u64().unwrap();
        let hover_ms = hover["published_ns"]
            .as_u64()
            .unwrap()
            .saturating_sub(last_valid) as f64
            * 1e-6;
        let hover_t = hover["t_ns"].as_u64().unwrap();
        let resume = r
            .mode_event("normal", hover_t)
            .unwrap_or_else(|| panic!("{name}: control never resumed:\n{}", r.stderr));
        let resume_t = resume["t_ns"].as_u64().unwrap();
        let hold = r.hold(name, hover, resume_t);
        let jump = r.max_setpoint_step_around(resume_t);
        let resume_ms = resume_t.saturating_sub(kill) as f64 * 1e-6;
        eprintln!(
            "SIGKILL {name:<8} at {t:>4.1} s {det_ms:>12.1} {back_ms:>8.1} {hover_ms:>14.1} {resume_ms:>10.1} {hold:>7.3} {jump:>11.4}   (faults {})",
            hover["faults"]
        );
        assert!(last_valid > 0 && last_valid <= kill + 5 * MS, "{name}");
        assert!(back_ms < 300.0, "{name}: back after {back_ms} ms");
        assert!(
            hover_ms < 100.0,
            "{name}: safe hover {hover_ms} ms after the last setpoint"
        );
        // Issue 5: within 10 cm of where it was. Mid-approach (~0.6 m/s)
        // measured 9.2-9.8 cm: the autopilot's attitude response bounds the
        // stop (services/sim/tests/safe_hover.rs), the event path from the
        // supervisor's mode to the braking target adds ~1 ms (0.6 mm).
        assert!(hold < 0.10, "{name}: hold {hold} m");
        assert!(jump < 0.01, "{name}: x_d step {jump} m at the resume");
        if t > 8.0 {
            // At rest: the resume is the stream crossing again.
            assert!(
                resume_ms < 300.0,
                "{name}: control back after {resume_ms} ms"
            );
        }
    }
    assert!(!r.collision(), "collision");
    assert!(
        !r.events.iter().any(|e| e["kind"] == "intensity-exceeded"),
        "no link end was killed twice in a restart window:\n{}",
        r.stderr
    );
}
