//! The status table the supervisor serves to `haptop status`: one row per
//! process (pid, state, rate, p99 wake-up latency, deadline misses, restarts,
//! last fault) and the current mode. Pure data and rendering.

use serde::{Deserialize, Serialize};

/// One process.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusRow {
    pub name: String,
    pub pid: u32,
    /// `up`, `starting`, `killing`, `down`, `failed`, `unmanaged`.
    pub state: String,
    /// Achieved loop rate \[Hz\] (from its health samples).
    pub rate_hz: f64,
    /// Wake-up latency p99 \[µs\].
    pub wake_p99_us: f64,
    /// Deadline misses since its (re)start (count).
    pub deadline_misses: u64,
    /// Restarts in this flight (count).
    pub restarts: u32,
    /// Last fault: what the supervisor saw, else the service's own fault bits.
    pub last_fault: String,
    /// Age of its newest output \[ms\] (-1 = none yet).
    pub output_age_ms: f64,
}

/// The whole answer of `status`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// `startup`, `normal`, `safe-hover`.
    pub mode: String,
    /// Time in the current mode \[s\].
    pub mode_for_s: f64,
    pub alarm: bool,
    /// Active fault flags, by name.
    pub faults: String,
    pub safe_hover_events: u32,
    /// Supervisor uptime \[s\].
    pub uptime_s: f64,
    pub supervisor_pid: u32,
    pub services: Vec<StatusRow>,
    /// The WiFi link, as each end sees it (empty without a link).
    #[serde(default)]
    pub links: Vec<LinkRow>,
}

/// One end of the ground ↔ vehicle link (from its `LinkState`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkRow {
    /// `ground` or `vehicle`.
    pub side: String,
    pub peer_ok: bool,
    pub synced: bool,
    /// Round-trip time \[ms\].
    pub rtt_ms: f64,
    /// Loss over the last second \[%\].
    pub loss_pct: f64,
    /// Inter-arrival jitter \[ms\].
    pub jitter_ms: f64,
    /// Peer clock − local clock \[µs\].
    pub offset_us: f64,
    /// Messages refused: replayed, stale, malformed (count).
    pub rejected: [u64; 3],
    /// Setpoint one-way latency p50 / p99 \[ms\] (vehicle side).
    pub setpoint_p50_ms: f64,
    pub setpoint_p99_ms: f64,
    /// Age of its newest health sample \[ms\].
    pub age_ms: f64,
}

impl LinkRow {
    /// The row of a `LinkState` sample seen at `now_ns`.
    pub fn of(l: &ipc_types::LinkState, now_ns: u64) -> LinkRow {
        LinkRow {
            side: if l.side == ipc_types::LinkState::VEHICLE {
                "vehicle"
            } else {
                "ground"
            }
            .into(),
            peer_ok: l.peer_ok != 0,
            synced: l.synced != 0,
            rtt_ms: l.rtt_ns as f64 * 1e-6,
            loss_pct: l.loss_ratio * 100.0,
            jitter_ms: l.jitter_ns as f64 * 1e-6,
            offset_us: l.clock_offset_ns as f64 * 1e-3,
            rejected: [l.rejected_replay, l.rejected_stale, l.rejected_malformed],
            setpoint_p50_ms: l.setpoint_latency_p50_ns as f64 * 1e-6,
            setpoint_p99_ms: l.setpoint_latency_p99_ns as f64 * 1e-6,
            age_ms: now_ns.saturating_sub(l.t_ns) as f64 * 1e-6,
        }
    }
}

/// Names of the set bits of an `ipc_types::fault` set ("-" when none).
pub use failsafe::record::fault_names;

/// The table as `haptop status` prints it.
pub fn render(r: &StatusReport) -> String {
    let mut s = format!(
        "mode {}{} for {:.1} s · faults {} · safe-hover events {} · supervisor pid {} up {:.1} s\n",
        r.mode,
        if r.alarm { " · ALARM" } else { "" },
        r.mode_for_s,
        r.faults,
        r.safe_hover_events,
        r.supervisor_pid,
        r.uptime_s
    );
    s.push_str(&format!(
        "{:<11} {:>8} {:<9} {:>9} {:>9} {:>7} {:>8} {:>9}  {}\n",
        "service",
        "pid",
        "state",
        "rate_Hz",
        "p99_us",
        "misses",
        "restarts",
        "out_ms",
        "last fault"
    ));
    for row in &r.services {
        s.push_str(&format!(
            "{:<11} {:>8} {:<9} {:>9.1} {:>9.1} {:>7} {:>8} {:>9}  {}\n",
            row.name,
            row.pid,
            row.state,
            row.rate_hz,
            row.wake_p99_us,
            row.deadline_misses,
            row.restarts,
            if row.output_age_ms < 0.0 {
                "-".to_string()
            } else {
                format!("{:.1}", row.output_age_ms)
            },
            row.last_fault
        ));
    }
    for l in &r.links {
        s.push_str(&format!(
            "link {:<7} peer {} · synced {} · rtt {:.2} ms · loss {:.1} % · jitter {:.2} ms · offset {:.1} us · setpoint p50 {:.2} / p99 {:.2} ms · refused replay {} stale {} malformed {} · age {:.0} ms\n",
            l.side,
            if l.peer_ok { "ok" } else { "LOST" },
            if l.synced { "yes" } else { "no" },
            l.rtt_ms,
            l.loss_pct,
            l.jitter_ms,
            l.offset_us,
            l.setpoint_p50_ms,
            l.setpoint_p99_ms,
            l.rejected[0],
            l.rejected[1],
            l.rejected[2],
            l.age_ms
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_names_lists_each_bit() {
        assert_eq!(fault_names(0), "-");
        assert_eq!(
            fault_names(ipc_types::fault::JOYSTICK_STALE | ipc_types::fault::CRASH_LOOP),
            "joystick-stale,crash-loop"
        );
    }

    #[test]
    fn render_has_one_line_per_service_and_the_mode() {
        let r = StatusReport {
            mode: "safe-hover".into(),
            alarm: true,
            faults: "crash-loop".into(),
            services: vec![
                StatusRow {
                    name: "avoidance".into(),
                    pid: 42,
                    state: "failed".into(),
                    restarts: 3,
                    output_age_ms: -1.0,
                    ..Default::default()
                },
                StatusRow {
                    name: "trajectory".into(),
                    pid: 43,
                    state: "up".into(),
                    rate_hz: 200.0,
                    output_age_ms: 1.5,
                    ..Default::default()
                },
            ],
            ..Default::default()
        };
        let t = render(&r);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("mode safe-hover · ALARM"));
        assert!(lines[2].contains("avoidance") && lines[2].contains("failed"));
        assert!(lines[3].contains("200.0") && lines[3].contains("1.5"));
        // round trip through the wire format
        let j = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<StatusReport>(&j).unwrap(), r);
    }
}
