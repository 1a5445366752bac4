//! What became of each injected fault, judged from a flight's recording and
//! its supervisor events: when it was detected, when the vehicle's software
//! recovered, and how the vehicle held meanwhile. Both flight modes judge
//! their faults with this, from `events.json` records whose `t_s` is on the
//! scenario's clock.

use crate::report::{Check, Row};
use crate::scenario::Fault;
use failsafe::record::EventRecord;
use ipc_types::contract::{limits, CONTRACTS};
use ipc_types::SERVICES;
use serde::Serialize;

/// The outcome of one injected fault.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FaultOutcome {
    pub kind: String,
    pub target: String,
    /// Injection, scenario clock \[s\].
    pub t_s: f64,
    pub duration_s: f64,
    /// The supervisor event that detected it (`exited`, `hung`, `mode`).
    pub detected_by: String,
    /// From the injection to the detection \[s\] (`None`: not detected).
    pub detection_s: Option<f64>,
    /// From the injection to the recovery \[s\]: the target producing again
    /// (`kill`, `stop`), or the mode back to normal (the others).
    pub recovery_s: Option<f64>,
    /// Largest |x − x_d| from the injection to 1 s after the recovery (or
    /// the end) \[m\].
    pub max_tracking_error_m: f64,
    /// Smallest clearance of the vehicle over the same span \[m\].
    pub min_clearance_m: f64,
}

/// Processes a fault `target` names (`link`: either end).
pub fn target_services(target: &str) -> &'static [&'static str] {
    match target {
        "haptic" => &["haptic"],
        "laser" => &["laser"],
        "avoidance" => &["avoidance"],
        "trajectory" => &["trajectory"],
        "controller" => &["controller"],
        "link" => &["uav-link", "gs-link"],
        _ => &[],
    }
}

/// The detection bound of a fault \[s\]: what the issue asks of each kind.
/// - `kill`: the exit is reaped at the next check;
/// - `stop`: the output is older than `HANG_PERIODS` periods (its contract's
///   deadline), seen at the next check;
/// - loss of the operator's stream (`joystick_unplug`, `link_loss`, a killed
///   link end): safe hover within 100 ms of the last valid setpoint;
/// - `laser_*`: the scan stream older than its limit;
/// - `autopilot_silent`: the vehicle state older than its limit.
pub fn detection_bound_s(f: &Fault) -> f64 {
    let check = limits::CHECK_PERIOD_NS as f64 * 1e-9;
    let deadline = |name: &str| {
        SERVICES
            .iter()
            .position(|s| s.name == name)
            .map(|i| CONTRACTS[i].deadline_ns() as f64 * 1e-9)
            .unwrap_or(0.0)
    };
    match f.kind.as_str() {
        "kill" => 2.0 * check,
        "stop" => target_services(&f.target)
            .iter()
            .map(|n| deadline(n))
            .fold(0.0, f64::max)
            + 2.0 * check,
        "joystick_unplug" | "link_loss" => 0.1,
        "laser_checksum" | "laser_silent" => limits::LASER_MAX_AGE_NS as f64 * 1e-9 + 0.025 + 2.0 * check,
        "autopilot_silent" => limits::VEHICLE_MAX_AGE_NS as f64 * 1e-9 + 2.0 * check,
        _ => f64::INFINITY,
    }
}

/// Judges every fault of a flight. `events` on the scenario clock.
pub fn outcomes(faults: &[Fault], rows: &[Row], events: &[EventRecord]) -> Vec<FaultOutcome> {
    faults
        .iter()
        .map(|f| outcome(f, rows, events))
        .collect()
}

fn outcome(f: &Fault, rows: &[Row], events: &[EventRecord]) -> FaultOutcome {
    let t0 = f.t_s;
    let names = target_services(&f.target);
    let of_target = |e: &&EventRecord| names.contains(&e.service.as_str());
    let after = |e: &&EventRecord| e.t_s >= t0 - 1e-9;
    let (detected, recovered) = match f.kind.as_str() {
        "kill" | "stop" => {
            let kind = if f.kind == "kill" { "exited" } else { "hung" };
            let d = events
                .iter()
                .filter(after)
                .filter(of_target)
                .find(|e| e.kind == kind);
            let r = d.and_then(|d| {
                events
                    .iter()
                    .filter(|e| e.t_s >= d.t_s)
                    .filter(of_target)
                    .find(|e| e.kind == "producing")
            });
            (d, r)
        }
        _ => {
            let d = events
                .iter()
                .filter(after)
                .find(|e| e.kind == "mode" && e.mode == "safe-hover");
            let r = d.and_then(|d| {
                events
                    .iter()
                    .filter(|e| e.t_s >= d.t_s)
                    .find(|e| e.kind == "mode" && e.mode == "normal")
            });
            (d, r)
        }
    };
    let end = recovered.map(|r| r.t_s + 1.0).unwrap_or(f64::INFINITY);
    let mut max_te: f64 = 0.0;
    let mut min_c = f64::INFINITY;
    for r in rows.iter().filter(|r| r.t_s >= t0 && r.t_s <= end) {
        let d = [r.x[0] - r.x_d[0], r.x[1] - r.x_d[1], r.x[2] - r.x_d[2]];
        max_te = max_te.max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
        min_c = min_c.min(r.clearance_m);
    }
    FaultOutcome {
        kind: f.kind.clone(),
        target: f.target.clone(),
        t_s: t0,
        duration_s: f.duration_s,
        detected_by: detected.map(|e| e.kind.clone()).unwrap_or_default(),
        detection_s: detected.map(|e| e.t_s - t0),
        recovery_s: recovered.map(|e| e.t_s - t0),
        max_tracking_error_m: max_te,
        min_clearance_m: min_c,
    }
}

/// Largest |x − x_d| while a fault is handled \[m\] (issue 5 and 17).
pub const FAULT_MAX_TRACKING_ERROR_M: f64 = 0.10;

/// The checks of each fault: detected within its bound, and the vehicle
/// within `FAULT_MAX_TRACKING_ERROR_M` of its setpoint meanwhile.
pub fn checks(faults: &[Fault], out: &[FaultOutcome]) -> Vec<Check> {
    let mut c = Vec::with_capacity(2 * out.len());
    for (i, (f, o)) in faults.iter().zip(out).enumerate() {
        let name = format!("fault{i}_{}_{}", f.kind, f.target);
        let bound = detection_bound_s(f);
        let det = o.detection_s.unwrap_or(f64::INFINITY);
        c.push(Check {
            name: format!("{name}_detected_s"),
            value: round6(det),
            limit: format!("<= {}", round6(bound)),
            pass: det <= bound,
        });
        c.push(Check {
            name: format!("{name}_max_tracking_error_m"),
            value: round6(o.max_tracking_error_m),
            limit: format!("<= {FAULT_MAX_TRACKING_ERROR_M}"),
            pass: o.max_tracking_error_m <= FAULT_MAX_TRACKING_ERROR_M,
        });
    }
    c
}

fn round6(v: f64) -> f64 {
    if v.is_finite() {
        (v * 1e6).round() / 1e6
    } else {
        v
    }
}
