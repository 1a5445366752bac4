//! The supervisor's events as `events.json` records them: one record type
//! for the multi-process flight, the systemd monitor and the in-process
//! flight, so that one set of checks reads all three.

use crate::Event;
use ipc_types::SERVICES;
use serde::{Deserialize, Serialize};

/// Names of the `ipc_types::fault` bits, as `haptop status` and the events
/// show them.
pub const FAULT_NAMES: [(u32, &str); 13] = {
    use ipc_types::fault::*;
    [
        (JOYSTICK_STALE, "joystick-stale"),
        (LASER_STALE, "laser-stale"),
        (VEHICLE_STALE, "vehicle-stale"),
        (TRAJECTORY_STALE, "trajectory-stale"),
        (AVOIDANCE_STALE, "avoidance-stale"),
        (CONTROLLER_STALE, "controller-stale"),
        (SERVICE_DOWN, "service-down"),
        (INPUT_IMPLAUSIBLE, "input-implausible"),
        (DEADLINE_MISS, "deadline-miss"),
        (CRASH_LOOP, "crash-loop"),
        (SUPERVISOR_STALE, "supervisor-stale"),
        (DEVICE_STALE, "device-stale"),
        (LINK_STALE, "link-stale"),
    ]
};

/// The names of the set bits, comma-separated; `-` for none.
pub fn fault_names(bits: u32) -> String {
    let v: Vec<&str> = FAULT_NAMES
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        "-".into()
    } else {
        v.join(",")
    }
}

/// One supervisor event as recorded in `events.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct EventRecord {
    /// CLOCK_MONOTONIC \[ns\].
    pub t_ns: u64,
    /// Since the supervisor started \[s\].
    pub t_s: f64,
    /// The process concerned ("" = supervisor-wide).
    pub service: String,
    /// `mode`, `exited`, `hung`, `restart-requested`, `restarted`,
    /// `producing`, `intensity-exceeded`, `start-timeout`, `stall`,
    /// `spawn-failed`, `world-ending` (the world announced the end of its
    /// scenario); operator restarts: `successor-started`, `handover`
    /// (the successor produces, the predecessor is told to stop),
    /// `handover-failed`.
    pub kind: String,
    /// Mode entered (mode events).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub mode: String,
    /// Faults that caused it, by name.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub faults: String,
    /// Mode events: production time of the last valid joystick setpoint \[ns\].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub last_valid_joy_ns: u64,
    /// Mode events: `t_ns` of the SupervisorState sample that carried it \[ns\].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub published_ns: u64,
    /// Producing: `t_ns` of the first output sample \[ns\].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_output_ns: u64,
    /// Hung: output age; Producing: time since the fault was detected;
    /// Stall: the gap \[ns\].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub duration_ns: u64,
    /// Restart attempt in the intensity window, exit status, pid…
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub detail: String,
    /// Fault events (`fault-injected`, `fault-ended`, `fault-not-injected`):
    /// the scenario fault's kind, target, `file:line:col` and index in the
    /// scenario's `faults`.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub fault_kind: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub fault_target: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub fault_at: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault_index: Option<usize>,
}

impl EventRecord {
    /// A supervisor-side event (not from the failsafe) of `service` at `t_ns`.
    pub fn at(t_ns: u64, t0: u64, service: &str, kind: &str) -> Self {
        EventRecord {
            t_ns,
            t_s: t_ns.saturating_sub(t0) as f64 * 1e-9,
            service: service.to_string(),
            kind: kind.to_string(),
            ..Default::default()
        }
    }
}

impl EventRecord {
    /// This event with the fault fields (and detail) of `f`.
    pub fn with_fault(self, f: &EventRecord) -> Self {
        EventRecord {
            fault_kind: f.fault_kind.clone(),
            fault_target: f.fault_target.clone(),
            fault_at: f.fault_at.clone(),
            fault_index: f.fault_index,
            detail: f.detail.clone(),
            ..self
        }
    }
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

pub fn record(e: &Event, t0: u64) -> EventRecord {
    use crate::EventKind as K;
    let mut r = EventRecord {
        t_ns: e.t_ns,
        t_s: e.t_ns.saturating_sub(t0) as f64 * 1e-9,
        service: e
            .service
            .and_then(|i| SERVICES.get(i))
            .map(|s| s.name.to_string())
            .unwrap_or_default(),
        kind: String::new(),
        mode: String::new(),
        faults: String::new(),
        last_valid_joy_ns: 0,
        published_ns: 0,
        first_output_ns: 0,
        duration_ns: 0,
        detail: String::new(),
        ..Default::default()
    };
    r.kind = match e.kind {
        K::Mode {
            to,
            faults,
            last_valid_joy_ns,
            ..
        } => {
            r.mode = to.as_str().into();
            r.faults = fault_names(faults);
            r.last_valid_joy_ns = last_valid_joy_ns;
            "mode"
        }
        K::Exited => "exited",
        K::Hung { age_ns } => {
            r.duration_ns = age_ns;
            "hung"
        }
        K::RestartRequested => "restart-requested",
        K::Restarted { attempt } => {
            r.detail = format!("attempt {attempt} in the intensity window");
            "restarted"
        }
        K::Producing {
            first_output_ns,
            down_ns,
        } => {
            r.first_output_ns = first_output_ns;
            r.duration_ns = down_ns;
            "producing"
        }
        K::IntensityExceeded { restarts } => {
            r.detail = format!("{restarts} restarts in the window: stays down");
            "intensity-exceeded"
        }
        K::StartTimeout => "start-timeout",
        K::Stall { gap_ns } => {
            r.duration_ns = gap_ns;
            "stall"
        }
    }
    .into();
    r
}
