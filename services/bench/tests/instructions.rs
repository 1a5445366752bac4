//! Issue 8's instruction targets per step, counted by callgrind (exactly
//! repeatable on a noisy machine). Skipped, with a note, without valgrind.

use std::process::{Command, Stdio};

fn valgrind() -> bool {
    Command::new("valgrind")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Instructions per step of `which` over `n` calls.
fn instructions(which: &str, n: u64) -> u64 {
    let out = std::env::temp_dir().join(format!(
        "haptop-bench-test-{which}-{n}-{}.out",
        std::process::id()
    ));
    let st = Command::new("valgrind")
        .args([
            "--tool=callgrind",
            "--collect-atstart=no",
            "--toggle-collect=haptop_bench_one_step",
        ])
        .arg(format!("--callgrind-out-file={}", out.display()))
        .arg(env!("CARGO_BIN_EXE_haptop-bench-step"))
        .args(["count", which, &n.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("running valgrind");
    assert!(st.success(), "valgrind on {which}: {st}");
    let text = std::fs::read_to_string(&out).expect("callgrind output");
    let _ = std::fs::remove_file(&out);
    let ir = haptop_bench::callgrind_total_ir(&text).expect("callgrind totals");
    assert!(ir > 0, "nothing collected: haptop_bench_one_step not found");
    ir / n
}

fn check(which: &str, target: u64) {
    if !valgrind() {
        eprintln!("valgrind is not installed: {which} not counted");
        return;
    }
    let a = instructions(which, 100);
    let b = instructions(which, 200);
    eprintln!("{which}: {a} / {b} instructions per step (target {target})");
    // Steady state: the count per step does not depend on how many ran.
    assert!(a.abs_diff(b) * 50 <= a, "{which}: {a} vs {b} per step");
    assert!(
        b <= target,
        "{which}: {b} instructions per step > target {target}"
    );
}

#[test]
fn controller_step_within_10k_instructions() {
    check("controller", haptop_bench::TARGET_CONTROLLER_INSTR);
}

#[test]
fn haptic_tick_within_100k_instructions() {
    check("haptic", haptop_bench::TARGET_HAPTIC_INSTR);
}

#[test]
fn avoidance_full_scan_within_150k_instructions() {
    check("avoidance", haptop_bench::TARGET_AVOIDANCE_INSTR);
}

#[test]
fn scip_decode_within_100k_instructions() {
    check("scip", haptop_bench::TARGET_SCIP_INSTR);
}
