//! The inputs of a service's step: each sample with its age, the age limits
//! every consumer judges them by (declared here once), and the one rule that
//! turns a sample into "fresh and plausible" or a fault bit.
//!
//! A step never reads a clock or an IPC port. Its shell (or the in-process
//! flight) hands it, per input, the newest sample it holds and that
//! sample's age at the step's clock ([`Aged`]); the step judges freshness
//! against [`max_age`] and plausibility with the type's check, through
//! [`accept`]. So the process and the in-process flight take exactly the
//! same decisions.

use crate::{fault, Stamped};

/// A sample stamped this far in the FUTURE of the reader's clock is still
/// accepted as fresh \[ns\]: the reader samples its clock at its wake-up
/// and a producer on another CPU may publish between that instant and the
/// poll (at most one cycle of a 1 kHz loop, plus scheduling slack).
/// Anything further ahead is from a wrong clock and is never fresh.
pub const FUTURE_TOLERANCE_NS: u64 = 2_000_000;

/// The newest sample of one input, with its age at the step's clock.
#[derive(Debug, Clone, Copy)]
pub struct Aged<'a, T> {
    pub sample: &'a T,
    /// Step clock − `t_ns` of the sample \[ns\]; negative: from the future.
    pub age_ns: i64,
}

impl<'a, T: Stamped> Aged<'a, T> {
    /// The newest sample held (`None`: none received yet) at the step clock
    /// `now_ns`.
    #[inline]
    pub fn at(sample: Option<&'a T>, now_ns: u64) -> Option<Self> {
        sample.map(|s| Aged {
            sample: s,
            age_ns: now_ns as i64 - s.t_ns() as i64,
        })
    }

    /// Fresh under `max_age_ns`: stamped (`t_ns != 0`), not further in the
    /// future than [`FUTURE_TOLERANCE_NS`], and at most `max_age_ns` old.
    #[inline]
    pub fn is_fresh(&self, max_age_ns: u64) -> bool {
        self.sample.t_ns() != 0
            && self.age_ns >= -(FUTURE_TOLERANCE_NS as i64)
            && self.age_ns <= max_age_ns as i64
    }
}

/// What a step makes of one input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judged {
    Fresh,
    /// None received, or older than its limit.
    Stale,
    /// Fresh but not plausible (non-finite, out of bounds).
    Implausible,
}

/// Judges one input: fresh under `max_age_ns` and `plausible`, else `None`.
#[inline]
pub fn judge<'a, T: Stamped>(
    input: Option<Aged<'a, T>>,
    max_age_ns: u64,
    plausible: fn(&T) -> bool,
) -> (Option<&'a T>, Judged) {
    match input {
        Some(a) if a.is_fresh(max_age_ns) => {
            if plausible(a.sample) {
                (Some(a.sample), Judged::Fresh)
            } else {
                (None, Judged::Implausible)
            }
        }
        _ => (None, Judged::Stale),
    }
}

/// The rule every step applies to every input: a fresh and plausible sample
/// is returned; a stale (or missing) one sets `stale_bit` in `faults`, an
/// implausible one [`fault::INPUT_IMPLAUSIBLE`], and gives `None`.
#[inline]
pub fn accept<'a, T: Stamped>(
    input: Option<Aged<'a, T>>,
    max_age_ns: u64,
    plausible: fn(&T) -> bool,
    stale_bit: u32,
    faults: &mut u32,
) -> Option<&'a T> {
    let (s, j) = judge(input, max_age_ns, plausible);
    match j {
        Judged::Fresh => {}
        Judged::Stale => *faults |= stale_bit,
        Judged::Implausible => *faults |= fault::INPUT_IMPLAUSIBLE,
    }
    s
}

/// Every age limit, per consumer and input \[ns\]. One name, one limit: a
/// consumer's limit on a topic is named by both, so two consumers that need
/// different limits on the same topic cannot be confused.
pub mod max_age {
    /// Avoidance (100 Hz).
    pub mod avoidance {
        /// A laser scan, by its acquisition time: 3 periods of the 40 Hz scanner.
        pub const LASER_SCAN_NS: u64 = 75_000_000;
        /// The vehicle state (pose for the projection): 4 periods of a 200 Hz producer.
        pub const VEHICLE_NS: u64 = 20_000_000;
        /// The trajectory setpoint (x_d, x̂_r).
        pub const TRAJECTORY_NS: u64 = 50_000_000;
        /// The joystick setpoint (blind-spot rule).
        pub const JOYSTICK_NS: u64 = 50_000_000;
    }
    /// Trajectory generator (200 Hz).
    pub mod trajectory {
        /// The joystick setpoint: 50 periods of the 1 kHz haptic loop, room
        /// for WiFi jitter (DESIGN.md: setpoint 50 ms).
        pub const JOYSTICK_NS: u64 = 50_000_000;
        /// The avoidance output: 3 periods of its 100 Hz loop.
        pub const AVOIDANCE_NS: u64 = 30_000_000;
        /// The vehicle state: 4 periods of a 200 Hz producer.
        pub const VEHICLE_NS: u64 = 20_000_000;
        /// The supervisor state: 5 periods of its 50 Hz output.
        pub const SUPERVISOR_NS: u64 = 100_000_000;
    }
    /// Position controller (200 Hz).
    pub mod controller {
        /// The trajectory setpoint: 10 periods of its 200 Hz producer.
        pub const TRAJECTORY_NS: u64 = 50_000_000;
        /// The vehicle state: 4 periods of a 200 Hz producer (the autopilot
        /// link publishes at 1 kHz). Not the supervisor's
        /// [`super::supervisor::VEHICLE_NS`]: the controller must not fly on
        /// a stale pose, the supervisor must not take the vehicle from the
        /// operator for a short gap.
        pub const VEHICLE_NS: u64 = 20_000_000;
    }
    /// Haptic loop (1 kHz, ground station).
    pub mod haptic {
        /// The device state: 20 periods of the 1 kHz device. An unplugged
        /// device is declared within 20 ms (the supervisor then has the rest
        /// of its 100 ms link-loss budget); 5 ms declared a healthy device
        /// unplugged whenever the host froze its core for longer.
        pub const DEVICE_NS: u64 = 20_000_000;
        /// The vehicle feedback, x and x_d. It crosses the WiFi link: 20 ms ±
        /// 10 ms of delay, sent at 50 Hz, so 150 ms is the delay plus five
        /// lost messages.
        pub const FEEDBACK_NS: u64 = 150_000_000;
        /// The obstacle map: the link's 20 Hz map plus its delay and two lost
        /// maps (walls are rendered, not avoided, here).
        pub const OBSTACLE_MAP_NS: u64 = 200_000_000;
        /// The supervisor state: 5 periods of its 50 Hz output.
        pub const SUPERVISOR_NS: u64 = 100_000_000;
    }
    /// The WiFi link's ends.
    pub mod link {
        /// A joystick setpoint at the vehicle end, send and production time
        /// mapped into the vehicle clock. Twice the supervisor's link-loss
        /// limit: a late setpoint is still published with its true (mapped)
        /// production time and the supervisor judges its age; only older
        /// ones are refused, as replays of the past.
        pub const SETPOINT_NS: u64 = 100_000_000;
        /// Feedback at the ground end.
        pub const FEEDBACK_NS: u64 = 100_000_000;
        /// The ground sends a joystick setpoint only while it is at most this
        /// old (the supervisor's link-loss limit): an old sample from the
        /// topic's history is not news.
        pub const SETPOINT_SEND_NS: u64 = 50_000_000;
        /// The peer is fresh while its newest valid heartbeat (or accepted
        /// data message) is at most this old.
        pub const PEER_NS: u64 = 100_000_000;
    }
    /// The emulated haptic device (the world): it applies the last force
    /// command for this long, then goes limp, as a real device's watchdog does.
    pub mod device {
        pub const COMMAND_NS: u64 = 100_000_000;
    }
    /// The supervisor: the streams whose loss means safe hover.
    pub mod supervisor {
        pub use crate::contract::limits::{
            JOYSTICK_MAX_AGE_NS as JOYSTICK_NS, LASER_MAX_AGE_NS as LASER_NS,
            VEHICLE_MAX_AGE_NS as VEHICLE_NS,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::VehicleState;

    fn v(t_ns: u64) -> VehicleState {
        VehicleState {
            t_ns,
            seq: 1,
            ..Default::default()
        }
    }

    #[test]
    fn ages_are_judged_against_the_limit_and_the_future_tolerance() {
        let s = v(1_000_000_000);
        let at = |now| Aged::at(Some(&s), now).unwrap();
        assert!(at(1_000_000_000).is_fresh(20));
        assert!(at(1_020_000_000).is_fresh(20_000_000));
        assert!(!at(1_020_000_001).is_fresh(20_000_000));
        assert!(at(1_000_000_000 - FUTURE_TOLERANCE_NS).is_fresh(1));
        assert!(!at(1_000_000_000 - FUTURE_TOLERANCE_NS - 1).is_fresh(1));
        let never = v(0);
        assert!(!Aged::at(Some(&never), 5).unwrap().is_fresh(u64::MAX / 2));
        assert!(Aged::<VehicleState>::at(None, 5).is_none());
    }

    #[test]
    fn accept_sets_the_stale_bit_or_implausible_and_nothing_when_fine() {
        let s = v(100);
        let mut f = 0;
        assert!(accept(
            Aged::at(Some(&s), 100),
            10,
            |_| true,
            fault::VEHICLE_STALE,
            &mut f
        )
        .is_some());
        assert_eq!(f, 0);
        assert!(accept(
            Aged::at(Some(&s), 200),
            10,
            |_| true,
            fault::VEHICLE_STALE,
            &mut f
        )
        .is_none());
        assert_eq!(f, fault::VEHICLE_STALE);
        let mut f = 0;
        assert!(accept(
            Aged::at(Some(&s), 100),
            10,
            |_| false,
            fault::VEHICLE_STALE,
            &mut f
        )
        .is_none());
        assert_eq!(f, fault::INPUT_IMPLAUSIBLE);
        let mut f = 0;
        assert!(accept::<VehicleState>(None, 10, |_| true, fault::LASER_STALE, &mut f).is_none());
        assert_eq!(f, fault::LASER_STALE);
    }
}
