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
    let summary = f.json("summary.json");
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
    let hold = r.max_displacement(hover_t, resume_t);
    eprintln!(
        "partition: hold {:.3} m; safe hover {:.2} s",
        hold,
        (resume_t - hover_t) as f64 * 1e-9
    );
    assert!(hold < 0.15, "{hold}");
    let jump = r
        .trace
        .windows(2)
        .filter(|w| w[1].0 >= resume_t.saturating_sub(20 * MS) && w[1].0 <= resume_t + 200 * MS)
        .filter(|w| w[0].2[0].is_finite())
        .map(|w| dist(w[0].2, w[1].2))
        .fold(0.0, f64::max);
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
    let wall = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/wall.toml"),
    )
    .unwrap();
    assert!(wall.contains("duration_s = 14.0"));
    let scen = f.out.join("lossy60.toml");
    std::fs::write(
        &scen,
        wall.replace("duration_s = 14.0", "duration_s = 60.0")
            .replace("name = \"wall\"", "name = \"lossy60\""),
    )
    .unwrap();
    let child = f.start(scen.to_str().unwrap(), &["--link-impair", LOSSY]);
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
