//! Issue 17, item 5: in-process and multi-process agree. Every shipped
//! scenario is flown both ways — in process (the deployed steps composed
//! deterministically, `sim::software`) and with every service its own
//! SCHED_FIFO process, the ground station behind the Zenoh link, the
//! devices on pseudo-terminals — and every check of the two summaries is
//! compared within a stated tolerance:
//!
//! |multi-process − in-process| ≤ max(`REL` · |in-process|, the check's
//! absolute tolerance by unit: [`abs_tolerance`]).
//!
//! The tolerances cover what a real-time run on a shared 2-core VM adds:
//! wake-up jitter, the host's core freezes (10–280 ms seen), Zenoh's
//! loopback latency and the link's sampling phase. The table is printed
//! (`--nocapture`).

use haptop_e2e::*;
use std::time::Duration;

/// Relative tolerance of every check.
const REL: f64 = 0.15;

/// Absolute tolerance of a check by the unit its name ends in.
fn abs_tolerance(name: &str) -> f64 {
    if name.ends_with("_s") {
        0.3
    } else if name.ends_with("_mps") {
        0.15
    } else if name.ends_with("_deg") {
        15.0
    } else if name.ends_with("_n") {
        0.2
    } else {
        // metres, and the 0/1 flags (entered_hallway)
        0.06
    }
}

fn checks(s: &serde_json::Value) -> Vec<(String, f64)> {
    s["checks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["name"].as_str().unwrap().to_string(),
                c["value"].as_f64().unwrap_or(f64::INFINITY),
            )
        })
        .collect()
}

#[test]
#[ignore = "real time: six multi-process flights, ~3 min; `cargo nextest run --release -p haptop-e2e --run-ignored all -E 'test(agree)'`"]
fn every_shipped_scenario_agrees_in_process_and_multi_process() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let mut bad = Vec::new();
    for name in [
        "wall",
        "hallway",
        "corner",
        "moving-person",
        "gust",
        "reverse",
    ] {
        let p = sim::flight::FlightParams::default();
        let s = sim::scenario::Scenario::load(name).unwrap();
        let (ip, _) = sim::fly_in_process(s, p, |_| {});
        let ip = serde_json::to_value(&ip).unwrap();
        let f = Flight::new(&format!("agree-{name}"));
        let child = f.start(name, &["--link"]);
        let run = finish_within(&f, child, Duration::from_secs(180));
        let mp = &run.summary;
        eprintln!("{name}:");
        eprintln!(
            "  {:<44} {:>12} {:>12} {:>10}",
            "check", "in-process", "multi-proc", "tolerance"
        );
        for ((n, a), (m, b)) in checks(&ip).into_iter().zip(checks(mp)) {
            assert_eq!(n, m, "{name}: the two summaries list different checks");
            let tol = (REL * a.abs()).max(abs_tolerance(&n));
            let ok = (a - b).abs() <= tol || (a.is_infinite() && a == b);
            eprintln!(
                "  {} {:<42} {:>12.4} {:>12.4} {:>10.4}",
                if ok { "ok  " } else { "DIFF" },
                n,
                a,
                b,
                tol
            );
            if !ok {
                bad.push(format!(
                    "{name}: {n} in-process {a} multi-process {b} (tolerance {tol})"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}
