//! The supervisor's contracts (issue 5; DESIGN.md "Failure is designed in"):
//! for each managed process its deadline (in its own periods), its
//! criticality and its restart policy, and the freshness limits of the
//! streams whose loss puts the vehicle in safe hover. The supervisor
//! (`supervisor/src/failsafe.rs`) reads nothing else.

use crate::{svc, SERVICES};

/// What the loss of a process means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criticality {
    /// Restarted; while it is down a defence-in-depth layer holds the vehicle
    /// (the controller holds x_d, the autopilot holds level). Past its restart
    /// intensity: safe hover and alarm.
    Restart,
    /// Produces the operator's joystick stream (the haptic loop): restarted
    /// like [`Criticality::Restart`], and while it is not up the link counts
    /// as lost — safe hover at once, left only through a fresh stream with the
    /// joystick re-centred.
    Link,
    /// The world (simulator): not restarted; its exit ends the flight.
    World,
}

/// Restart policy: exponential backoff and an Erlang/OTP-style intensity
/// limit (more than `max_restarts` restarts within `window_ns` → the process
/// stays down, the vehicle stays in safe hover and the alarm is raised).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestartPolicy {
    /// Delay before the first restart in a window \[ns\] (0 = at once).
    pub first_delay_ns: u64,
    /// Delay before the second restart in a window; doubled for each later one \[ns\].
    pub backoff_base_ns: u64,
    /// Longest delay \[ns\].
    pub backoff_max_ns: u64,
    /// Restarts allowed within `window_ns` (count).
    pub max_restarts: u32,
    /// Intensity window \[ns\].
    pub window_ns: u64,
    /// Time a (re)started process has to publish its first output \[ns\].
    pub start_grace_ns: u64,
}

/// One process's contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Contract {
    /// Index into [`SERVICES`].
    pub service: u32,
    /// Deadline of its output stream, in its own periods (count): no new
    /// output for this many periods = hung.
    pub deadline_periods: u32,
    pub criticality: Criticality,
    pub restart: RestartPolicy,
}

impl Contract {
    /// Loop period \[ns\].
    pub const fn period_ns(&self) -> u64 {
        SERVICES[self.service as usize].period_us * 1_000
    }
    /// Output deadline \[ns\] = `deadline_periods` periods.
    pub const fn deadline_ns(&self) -> u64 {
        self.period_ns() * self.deadline_periods as u64
    }
    pub const fn name(&self) -> &'static str {
        SERVICES[self.service as usize].name
    }
}

/// The default restart policy of a flight service.
pub const DEFAULT_RESTART: RestartPolicy = RestartPolicy {
    first_delay_ns: 0,
    backoff_base_ns: 100_000_000,
    backoff_max_ns: 2_000_000_000,
    max_restarts: 3,
    window_ns: 10_000_000_000,
    start_grace_ns: 3_000_000_000,
};

/// Hang detection: a process whose output is this many of its periods old is
/// hung (issue 5: "detected within 3 of its periods").
pub const HANG_PERIODS: u32 = 3;

/// Contracts of every process in [`SERVICES`], indexed the same way.
pub const CONTRACTS: [Contract; 8] = [
    Contract {
        service: svc::HAPTIC,
        deadline_periods: HANG_PERIODS * 5,
        criticality: Criticality::Link,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::LASER,
        // Judged by its health samples (5 Hz), not by scans: 3 health
        // periods = 24 scan periods. A sensor fault stops the scans while the
        // driver works on recovering; that is LASER_STALE, not a hang.
        deadline_periods: 24,
        criticality: Criticality::Restart,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::AVOIDANCE,
        deadline_periods: HANG_PERIODS,
        criticality: Criticality::Restart,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::TRAJECTORY,
        deadline_periods: HANG_PERIODS,
        criticality: Criticality::Restart,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::CONTROLLER,
        deadline_periods: HANG_PERIODS,
        criticality: Criticality::Restart,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::SIM,
        deadline_periods: HANG_PERIODS * 50,
        criticality: Criticality::World,
        restart: DEFAULT_RESTART,
    },
    // The two ends of the WiFi link carry the joystick stream: while either
    // is down the link is lost (safe hover), as with the haptic loop.
    Contract {
        service: svc::GS_LINK,
        deadline_periods: HANG_PERIODS * 5,
        criticality: Criticality::Link,
        restart: DEFAULT_RESTART,
    },
    Contract {
        service: svc::UAV_LINK,
        deadline_periods: HANG_PERIODS * 5,
        criticality: Criticality::Link,
        restart: DEFAULT_RESTART,
    },
];

// The link-loss budget of issue 5: limit + one check < 100 ms.
const _: () = assert!(limits::JOYSTICK_MAX_AGE_NS + limits::CHECK_PERIOD_NS < 100_000_000);

/// Freshness limits of the streams whose loss means safe hover.
pub mod limits {
    /// Joystick setpoint stream: older than this = link lost \[ns\]. With the
    /// supervisor's 2 ms check, safe hover is out < 100 ms after the last
    /// valid setpoint.
    pub const JOYSTICK_MAX_AGE_NS: u64 = 50_000_000;
    /// An invalid joystick setpoint (device stale or implausible) is
    /// forgiven once the stream has been valid again for this long \[ns\];
    /// an invalid one `JOYSTICK_MAX_AGE_NS` after the first unforgiven one is
    /// a flapping device: link lost, though valid setpoints still come.
    pub const DEVICE_STEADY_NS: u64 = 20_000_000;
    /// Leaving safe hover needs a valid joystick stream for this long \[ns\],
    /// with the handle inside the position sphere.
    pub const RESUME_FRESH_NS: u64 = 100_000_000;
    /// Laser scan stream (40 Hz) \[ns\]: 4 scan periods.
    pub const LASER_MAX_AGE_NS: u64 = 100_000_000;
    /// Vehicle state (autopilot link, 1 kHz) \[ns\]. 250 ms: a brief gap
    /// in the state stream is not a reason to take the vehicle from the
    /// operator (the controller holds meanwhile, and the autopilot's own
    /// offboard-loss failsafe holds it level after 0.5 s; PX4's offboard-loss
    /// default is 1 s). 50 ms gave false safe hovers whenever the host froze
    /// one core for longer than that.
    pub const VEHICLE_MAX_AGE_NS: u64 = 250_000_000;
    /// Supervisor check period \[ns\] (≤ 10 ms for the 100 ms link-loss budget).
    pub const CHECK_PERIOD_NS: u64 = 2_000_000;
    /// A supervisor cycle later than this after the previous one means the
    /// machine (or the supervisor) stalled; the stalled time is not counted
    /// against any stream \[ns\].
    pub const STALL_GAP_NS: u64 = 8_000_000;
    /// A process past its deadline is hung only if another process on its
    /// CPU produced meanwhile (the CPU ran); when none did, the CPU itself
    /// stalled (a hypervisor or SMI freeze) and killing would not help. Past
    /// this much silence of the whole CPU it is judged hung anyway \[ns\].
    pub const CPU_STALL_MAX_NS: u64 = 500_000_000;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contracts_index_like_services() {
        for (i, c) in CONTRACTS.iter().enumerate() {
            assert_eq!(c.service as usize, i, "{}", c.name());
            assert!(c.deadline_ns() > limits::CHECK_PERIOD_NS);
            assert!(c.restart.max_restarts >= 1);
        }
    }
}
