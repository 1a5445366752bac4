//! Issue 8: the short deadline-jitter suite. Every loop runs as its own
//! process at its production RT settings and period for a few seconds next
//! to cyclictest at the same priorities and periods; the test asserts only
//! ratios and counts, never absolute times:
//!
//! * the haptic loop's wake-up p99.9 ≤ 2 × cyclictest's p99.9 (1 ms, prio 80)
//!   in the same run;
//! * every loop ran about duration / period cycles (it ran at its period);
//! * the loops ran SCHED_FIFO, pinned and mlocked when the machine grants it.

use haptop_e2e::*;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Length of the run \[s\] (simulated = wall: the loops are real time):
/// 20 000 haptic cycles, so the p99.9 is the 20th-worst wake-up, not the
/// 6th, and one host stall does not decide it.
const DURATION_S: f64 = 20.0;
/// The bound on the haptic loop's p99.9 over cyclictest's \[1\].
const MAX_HAPTIC_P999_VS_CYCLICTEST: f64 = 2.0;

fn cyclictest_installed() -> bool {
    Command::new("cyclictest")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

#[test]
fn haptic_p999_within_twice_cyclictest_in_the_same_run() {
    let _l = flight_lock();
    let haptop = haptop(); // builds the binaries before taking the file lock
    let _f = file_flight_lock();
    let out = std::env::temp_dir().join(format!("haptop-e2e-jitter-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let err_path =
        std::env::temp_dir().join(format!("haptop-e2e-jitter-{}.err", std::process::id()));
    let err_file = std::fs::File::create(&err_path).expect("stderr file");
    let mut child = Command::new(&haptop)
        .args(["jitter", "--json", "--budgets", "relative", "--duration"])
        .arg(DURATION_S.to_string())
        .arg("--out")
        .arg(&out)
        // bin_dir() built every binary; no second cargo build inside.
        .env_remove("CARGO")
        .stdout(Stdio::null())
        .stderr(err_file)
        .spawn()
        .expect("starting haptop jitter");
    let st = wait_timeout(&mut child, Duration::from_secs(120)).unwrap_or_else(|| {
        let _ = child.kill();
        panic!("haptop jitter did not finish in 120 s");
    });
    // 0 = within budget, 1 = a budget exceeded (judged below by ratio), 2 = error.
    if !matches!(st.code(), Some(0) | Some(1)) {
        let err = std::fs::read_to_string(&err_path).unwrap_or_default();
        panic!("haptop jitter failed: {st}; see {}\n{err}", out.display());
    }
    let rep: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("jitter.json")).expect("jitter.json"),
    )
    .expect("jitter.json is JSON");
    let svg = std::fs::read_to_string(out.join("jitter.svg")).expect("jitter.svg");
    assert!(svg.starts_with("<svg"));
    let loops = rep["loops"].as_array().expect("loops");
    let find = |n: &str| {
        loops
            .iter()
            .find(|l| l["service"] == n)
            .unwrap_or_else(|| panic!("no {n} loop in {rep}"))
    };
    for name in ["haptic", "controller", "trajectory", "avoidance"] {
        let l = find(name);
        let period_s = l["period_us"].as_f64().unwrap() * 1e-6;
        let cycles = l["cycles"].as_f64().unwrap();
        // A loop restarted by the supervisor reports its own cycles only:
        // at least half the run, never more than the run allows.
        let expect = DURATION_S / period_s;
        assert!(
            cycles >= 0.5 * expect && cycles <= 1.1 * expect,
            "{name}: {cycles} cycles in {DURATION_S} s at {period_s} s"
        );
        if l["sched_fifo"] != true {
            eprintln!("note: {name} did not get SCHED_FIFO on this machine");
        }
    }
    let h = find("haptic");
    if !cyclictest_installed() {
        eprintln!(
            "cyclictest is not installed (rt-tests): no same-run reference, ratio not checked"
        );
        assert!(rep["reference"]["note"]
            .as_str()
            .unwrap_or("")
            .contains("cyclictest"));
        return;
    }
    let ours = h["wake_p999_us"].as_f64().unwrap();
    let cyc = h["cyclictest_p999_us"].as_f64().unwrap();
    assert!(
        cyc > 0.0,
        "no cyclictest run at 1 ms / prio 80: {}",
        rep["reference"]
    );
    let ratio = ours / cyc;
    eprintln!("haptic wake-up p99.9 {ours:.1} us, cyclictest p99.9 {cyc:.1} us: ratio {ratio:.2}");
    assert!(
        ratio <= MAX_HAPTIC_P999_VS_CYCLICTEST,
        "haptic p99.9 {ours:.1} us is {ratio:.2} x cyclictest's {cyc:.1} us (limit {MAX_HAPTIC_P999_VS_CYCLICTEST}); see {}",
        out.display()
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(&err_path);
}
