//! `haptop bench`: the benchmarks of issue 8.
//!
//! * Compute per step (default): runs `haptop-bench-step` (crate
//!   `haptop-bench`) for the wall time per step, and the same binary under
//!   `valgrind --tool=callgrind --collect-atstart=no
//!   --toggle-collect=haptop_bench_one_step` for the instructions per step
//!   (exactly repeatable on a noisy machine), against the targets.
//! * `--ipc`: runs `haptop-bench-ipc`: one-way latency of every sample type
//!   through our `Pub`/`Sub`, raw iceoryx2, a Unix datagram socket and
//!   loopback UDP, with the ratios against the targets.
//!
//! Exit code 0 when every target is met, 1 when one is missed, 2 on error.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

/// IPC target: our per-hop p50 within this factor of raw iceoryx2's \[1\].
pub const IPC_MAX_VS_RAW: f64 = 1.5;
/// IPC target: the Unix-socket p50 of a LaserScan at least this many times
/// ours \[1\].
pub const IPC_MIN_UDS_VS_OURS_LASER: f64 = 5.0;

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Run the IPC latency benchmark instead of the compute benchmark.
    #[arg(long)]
    pub ipc: bool,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Steps per timing round (5 rounds) [steps].
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Steps run under callgrind [steps].
    #[arg(long, default_value_t = 200)]
    pub callgrind_steps: u64,
    /// IPC round trips per sample type and transport [round trips].
    #[arg(long, default_value_t = 3000)]
    pub round_trips: u64,
    /// Measure the joystick setpoint's latency across the WiFi link (both
    /// ends on loopback) against a plain UDP round trip of the same size.
    #[arg(long)]
    pub link: bool,
    /// Setpoints sent across the link, at 1 kHz [setpoints].
    #[arg(long, default_value_t = 5000)]
    pub link_setpoints: u64,
}

/// One compute row.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StepRow {
    pub step: String,
    pub ns_per_step_best: f64,
    pub ns_per_step_median: f64,
    /// Instructions per step (callgrind); None without valgrind.
    pub instructions: Option<u64>,
    pub target_instructions: Option<u64>,
    /// None when there is no target or no count.
    pub meets_target: Option<bool>,
}

/// Steps measured (names of `haptop-bench-step`).
pub const STEPS: [&str; 6] = [
    "avoidance",
    "haptic",
    "haptic-map",
    "trajectory",
    "controller",
    "scip",
];

/// Issue 8's per-step instruction targets \[instructions\].
pub fn target_for(step: &str) -> Option<u64> {
    match step {
        "avoidance" => Some(150_000),
        "haptic" => Some(100_000),
        "scip" => Some(100_000),
        "controller" => Some(10_000),
        _ => None,
    }
}

fn tool_dir() -> Result<PathBuf> {
    crate::launch::binary_dir(&["bench-step", "bench-ipc"], true)
}

fn run_json(cmd: &mut Command, what: &str) -> Result<serde_json::Value> {
    let out = cmd
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("running {what}"))?;
    if !out.status.success() {
        bail!("{what} failed ({})", out.status);
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).with_context(|| format!("{what} printed no JSON: {text:?}"))
}

fn valgrind_present() -> bool {
    Command::new("valgrind")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Parses the total Ir (`summary:`/`totals:`) of a callgrind output file.
pub fn callgrind_total_ir(text: &str) -> Option<u64> {
    text.lines()
        .rev()
        .filter_map(|l| {
            l.strip_prefix("summary:")
                .or_else(|| l.strip_prefix("totals:"))
        })
        .find_map(|r| r.split_whitespace().next()?.parse().ok())
}

/// Instructions per step of `step`, under callgrind.
fn instructions(bin: &Path, step: &str, n: u64, tmp: &Path) -> Result<u64> {
    let out = tmp.join(format!("callgrind.{step}.out"));
    let st = Command::new("valgrind")
        .args([
            "--tool=callgrind",
            "--collect-atstart=no",
            "--toggle-collect=haptop_bench_one_step",
        ])
        .arg(format!("--callgrind-out-file={}", out.display()))
        .arg(bin)
        .args(["count", step, &n.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .context("running valgrind")?;
    if !st.success() {
        bail!("valgrind on {step} failed ({st})");
    }
    let text =
        std::fs::read_to_string(&out).with_context(|| format!("reading {}", out.display()))?;
    let ir =
        callgrind_total_ir(&text).with_context(|| format!("{}: no totals line", out.display()))?;
    if ir == 0 {
        bail!("callgrind collected nothing for {step}: symbol haptop_bench_one_step not found?");
    }
    Ok(ir / n.max(1))
}

/// Runs the compute benchmark.
pub fn compute(a: &BenchArgs) -> Result<(Vec<StepRow>, String)> {
    let dir = tool_dir()?;
    let bin = dir.join("haptop-bench-step");
    let have_vg = valgrind_present();
    let note = if have_vg {
        String::new()
    } else {
        "valgrind is not installed: no instruction counts".to_string()
    };
    let tmp = std::env::temp_dir().join(format!("haptop-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let mut rows = Vec::new();
    for step in STEPS {
        let t = run_json(
            Command::new(&bin).args(["time", step, &a.steps.to_string()]),
            "haptop-bench-step",
        )?;
        let ir = if have_vg {
            Some(instructions(&bin, step, a.callgrind_steps, &tmp)?)
        } else {
            None
        };
        let target = target_for(step);
        rows.push(StepRow {
            step: step.to_string(),
            ns_per_step_best: t["ns_per_step_best"].as_f64().unwrap_or(f64::NAN),
            ns_per_step_median: t["ns_per_step_median"].as_f64().unwrap_or(f64::NAN),
            instructions: ir,
            target_instructions: target,
            meets_target: match (ir, target) {
                (Some(i), Some(t)) => Some(i <= t),
                _ => None,
            },
        });
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok((rows, note))
}

/// One sample type's IPC verdict.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct IpcRatio {
    pub sample: String,
    pub payload_bytes: u64,
    pub haptop_p50_ns: f64,
    pub haptop_p99_ns: f64,
    pub iceoryx2_p50_ns: f64,
    /// Busy-polled (non-blocking) Unix datagram socket: the socket's floor.
    pub uds_p50_ns: f64,
    pub udp_p50_ns: f64,
    /// Blocking reads, as a socket middleware waits (bimodal on a VM: a
    /// reader woken across cores pays the IPI and idle exit).
    pub uds_blocking_p50_ns: f64,
    pub udp_blocking_p50_ns: f64,
    /// haptop p50 / raw iceoryx2 p50 (target ≤ [`IPC_MAX_VS_RAW`]).
    pub vs_raw: f64,
    /// Busy-polled UDS p50 / haptop p50 (target ≥
    /// [`IPC_MIN_UDS_VS_OURS_LASER`] for LaserScan).
    pub uds_vs_ours: f64,
    /// Blocking UDS p50 / haptop p50 (shown, not judged).
    pub uds_blocking_vs_ours: f64,
    pub meets_target: bool,
}

/// Ratios from `haptop-bench-ipc`'s rows.
pub fn ipc_ratios(rows: &[serde_json::Value]) -> Vec<IpcRatio> {
    let mut names: Vec<&str> = rows.iter().filter_map(|r| r["sample"].as_str()).collect();
    names.dedup();
    names
        .into_iter()
        .map(|s| {
            let get = |t: &str, k: &str| {
                rows.iter()
                    .find(|r| r["sample"] == s && r["transport"] == t)
                    .and_then(|r| r[k].as_f64())
                    .unwrap_or(f64::NAN)
            };
            let ours = get("haptop", "p50_ns");
            let raw = get("iceoryx2", "p50_ns");
            let uds = get("uds", "p50_ns");
            let uds_b = get("uds-blocking", "p50_ns");
            let vs_raw = ours / raw;
            // Judged on the busy-polled socket (its floor): the stricter of
            // the two, and not bimodal like a blocked reader's wake-up.
            let uds_vs_ours = uds / ours;
            let mut ok = vs_raw <= IPC_MAX_VS_RAW;
            if s == "LaserScan" {
                ok &= uds_vs_ours >= IPC_MIN_UDS_VS_OURS_LASER;
            }
            IpcRatio {
                sample: s.to_string(),
                payload_bytes: rows
                    .iter()
                    .find(|r| r["sample"] == s)
                    .and_then(|r| r["payload_bytes"].as_u64())
                    .unwrap_or(0),
                haptop_p50_ns: ours,
                haptop_p99_ns: get("haptop", "p99_ns"),
                iceoryx2_p50_ns: raw,
                uds_p50_ns: uds,
                udp_p50_ns: get("udp", "p50_ns"),
                uds_blocking_p50_ns: uds_b,
                udp_blocking_p50_ns: get("udp-blocking", "p50_ns"),
                vs_raw,
                uds_vs_ours,
                uds_blocking_vs_ours: uds_b / ours,
                meets_target: ok,
            }
        })
        .collect()
}

pub fn run(a: BenchArgs) -> Result<ExitCode> {
    if a.steps == 0 || a.callgrind_steps == 0 || a.round_trips == 0 {
        bail!("--steps, --callgrind-steps and --round-trips must be > 0");
    }
    if a.link {
        if a.link_setpoints == 0 {
            bail!("--link-setpoints must be > 0");
        }
        let bin_dir = crate::launch::binary_dir(&["gs-link", "uav-link"], true)?;
        let b = crate::linkbench::run(&bin_dir, a.link_setpoints)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&b)?);
        } else {
            crate::linkbench::print(&b);
        }
        return Ok(if b.setpoints_received > 0 {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        });
    }
    if a.ipc {
        let dir = tool_dir()?;
        let v = run_json(
            Command::new(dir.join("haptop-bench-ipc")).arg(a.round_trips.to_string()),
            "haptop-bench-ipc",
        )?;
        let rows = v["rows"].as_array().cloned().unwrap_or_default();
        let ratios = ipc_ratios(&rows);
        let ok = !ratios.is_empty() && ratios.iter().all(|r| r.meets_target);
        if a.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "round_trips": a.round_trips,
                    "rows": rows,
                    "ratios": ratios,
                    "targets": {"max_vs_raw": IPC_MAX_VS_RAW, "min_uds_vs_ours_laser_scan": IPC_MIN_UDS_VS_OURS_LASER},
                }))?
            );
        } else {
            println!(
                "one-way latency (round trip / 2), p50 [us]; {} round trips each; polled = busy-polled non-blocking, blk = blocking reads",
                a.round_trips
            );
            println!(
                "  {:<19} {:>6} {:>7} {:>7} {:>8} {:>7} {:>7} {:>7} {:>7} {:>6} {:>8} {:>8}  ok",
                "sample",
                "bytes",
                "haptop",
                "p99",
                "iceoryx2",
                "uds",
                "udp",
                "uds blk",
                "udp blk",
                "/raw",
                "pol/ours",
                "blk/ours"
            );
            for r in &ratios {
                println!(
                    "  {:<19} {:>6} {:>7.2} {:>7.2} {:>8.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>6.2} {:>8.2} {:>8.2}  {}",
                    r.sample,
                    r.payload_bytes,
                    r.haptop_p50_ns / 1e3,
                    r.haptop_p99_ns / 1e3,
                    r.iceoryx2_p50_ns / 1e3,
                    r.uds_p50_ns / 1e3,
                    r.udp_p50_ns / 1e3,
                    r.uds_blocking_p50_ns / 1e3,
                    r.udp_blocking_p50_ns / 1e3,
                    r.vs_raw,
                    r.uds_vs_ours,
                    r.uds_blocking_vs_ours,
                    if r.meets_target { "yes" } else { "MISSED" }
                );
            }
            println!(
                "  targets: haptop <= {IPC_MAX_VS_RAW} x raw iceoryx2; LaserScan busy-polled uds >= {IPC_MIN_UDS_VS_OURS_LASER} x haptop"
            );
        }
        return Ok(if ok {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        });
    }
    let (rows, note) = compute(&a)?;
    let ok = rows.iter().all(|r| r.meets_target != Some(false));
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "steps_per_round": a.steps,
                "callgrind_steps": a.callgrind_steps,
                "note": note,
                "rows": rows,
            }))?
        );
    } else {
        println!(
            "  {:<11} {:>10} {:>10} {:>12} {:>10}  ok",
            "step", "best ns", "median ns", "instr/step", "target"
        );
        for r in &rows {
            println!(
                "  {:<11} {:>10.1} {:>10.1} {:>12} {:>10}  {}",
                r.step,
                r.ns_per_step_best,
                r.ns_per_step_median,
                r.instructions.map(|i| i.to_string()).unwrap_or("-".into()),
                r.target_instructions
                    .map(|i| i.to_string())
                    .unwrap_or("-".into()),
                match r.meets_target {
                    Some(true) => "yes",
                    Some(false) => "MISSED",
                    None => "-",
                }
            );
        }
        if !note.is_empty() {
            println!("  note: {note}");
        }
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn callgrind_totals_and_targets() {
        assert_eq!(
            callgrind_total_ir("events: Ir\nsummary: 42\ntotals: 42\n"),
            Some(42)
        );
        assert_eq!(callgrind_total_ir("events: Ir\n"), None);
        assert_eq!(target_for("controller"), Some(10_000));
        assert_eq!(target_for("trajectory"), None);
    }

    #[test]
    fn ipc_ratio_verdicts() {
        let row = |s: &str, t: &str, p50: f64| serde_json::json!({"sample": s, "transport": t, "payload_bytes": 4376, "p50_ns": p50, "p99_ns": p50 * 2.0});
        let rows = vec![
            row("LaserScan", "haptop", 1000.0),
            row("LaserScan", "iceoryx2", 800.0),
            row("LaserScan", "uds", 6000.0),
            row("LaserScan", "udp", 9000.0),
            row("LaserScan", "uds-blocking", 2000.0),
            row("LaserScan", "udp-blocking", 9000.0),
            row("VehicleState", "haptop", 1000.0),
            row("VehicleState", "iceoryx2", 500.0),
            row("VehicleState", "uds", 2000.0),
            row("VehicleState", "udp", 3000.0),
        ];
        // A LaserScan whose busy-polled UDS figure is under 5x ours misses.
        let mut slow = rows.clone();
        slow[2] = row("LaserScan", "uds", 4000.0);
        assert!(!ipc_ratios(&slow)[0].meets_target);
        let r = ipc_ratios(&rows);
        assert_eq!(r.len(), 2);
        assert!((r[0].vs_raw - 1.25).abs() < 1e-12 && r[0].meets_target);
        assert!((r[0].uds_vs_ours - 6.0).abs() < 1e-12);
        assert!((r[0].uds_blocking_vs_ours - 2.0).abs() < 1e-12);
        // 2x raw: missed.
        assert!(!r[1].meets_target);
    }
}
