//! Service (topic) names, QoS, and the table of haptop's processes.
//!
//! This module is the one source of truth for every name that two processes
//! must agree on.

use crate::*;
use iceoryx2::prelude::SemanticString;

/// An iceoryx2 publish-subscribe service and its QoS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// iceoryx2 service name.
    pub name: &'static str,
    /// Samples a late-joining subscriber receives (publisher history). A
    /// restarted service restores its state from this (DESIGN.md).
    pub history: usize,
    /// Subscriber buffer; the oldest sample is overwritten on overflow.
    pub buffer: usize,
    /// Publishers: 2 so a restarted publisher can attach while the dead one's
    /// port is being reclaimed.
    pub max_publishers: usize,
    pub max_subscribers: usize,
}

const fn topic(name: &'static str, buffer: usize) -> Topic {
    Topic {
        name,
        history: 1,
        buffer,
        max_publishers: 2,
        max_subscribers: 8,
    }
}

/// A sample type's topic.
pub trait TopicOf: Stamped {
    const TOPIC: Topic;
}

/// Every process publishes its health on one topic (two ports each, so a
/// restarted process can attach while its dead port is reclaimed).
const MAX_HEALTH_PUBLISHERS: usize = 2 * (SERVICES.len() + 1);

macro_rules! topics {
    ($($t:ty => $c:ident = $name:literal, buffer $b:literal $(, publishers $p:expr)?;)*) => {
        $(
            #[doc = concat!("Topic of [`", stringify!($t), "`].")]
            pub const $c: Topic = Topic {
                $(max_publishers: $p,)?
                ..topic($name, $b)
            };
            impl TopicOf for $t { const TOPIC: Topic = $c; }
        )*
        /// Every topic, for the recorder and for resource cleanup.
        pub const ALL_TOPICS: &[Topic] = &[$($c),*];
    };
}

topics! {
    JoystickSetpoint => JOYSTICK_SETPOINT = "haptop/joystick/setpoint", buffer 2;
    DeviceState => DEVICE_STATE = "haptop/device/state", buffer 2;
    DeviceCommand => DEVICE_COMMAND = "haptop/device/command", buffer 2;
    HapticState => HAPTIC_STATE = "haptop/haptic/state", buffer 2;
    LaserScan => LASER_SCAN = "haptop/laser/scan", buffer 2;
    VehicleState => VEHICLE_STATE = "haptop/vehicle/state", buffer 2;
    ObstacleMap => OBSTACLE_MAP = "haptop/avoidance/obstacle_map", buffer 2;
    ObstacleVelocity => OBSTACLE_VELOCITY = "haptop/avoidance/obstacle_velocity", buffer 2;
    TrajectorySetpoint => TRAJECTORY_SETPOINT = "haptop/trajectory/setpoint", buffer 2;
    AttitudeCommand => ATTITUDE_COMMAND = "haptop/controller/attitude", buffer 2;
    SupervisorState => SUPERVISOR_STATE = "haptop/supervisor/state", buffer 2;
    ServiceHealth => SERVICE_HEALTH = "haptop/health", buffer 32, publishers MAX_HEALTH_PUBLISHERS;
    LinkState => LINK_STATE = "haptop/link/state", buffer 2;
}

/// Which host a process belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// Ground station: iceoryx2 domain from `domains.ground_prefix`.
    Ground,
    /// Vehicle (the Atom computer): `domains.vehicle_prefix`.
    Vehicle,
    /// The simulated world (stands in for devices on both sides).
    World,
}

/// A haptop process and its default real-time contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Process name, binary name (`haptop-<name>`) and systemd instance name.
    pub name: &'static str,
    pub side: Side,
    /// Loop period \[µs\] (0 = event-driven).
    pub period_us: u64,
    /// SCHED_FIFO priority (1..=99; haptic highest). 0 = SCHED_OTHER.
    pub rt_priority: u8,
    /// CPU to pin the loop to.
    pub cpu: usize,
    /// Phase of the loop's deadlines on the CLOCK_MONOTONIC grid \[µs\]:
    /// `Some(φ)` puts every deadline at `k·period_us + φ`, so loops of one
    /// period keep a fixed order across processes, whenever each started (the
    /// controller [`CONTROLLER_PHASE_US`] after the trajectory, so it uses
    /// the setpoint of the same 5 ms slot); `None`: the first deadline is one
    /// period after the process started.
    pub phase_us: Option<u64>,
}

/// The controller's phase after the trajectory generator's \[µs\]: more
/// than the trajectory's wake-up latency plus run time (≈ 0.15 ms at p99
/// on the 2-core test VM), so the controller's cycle sees the setpoint the
/// trajectory published in the same slot (docs/latency.md).
pub const CONTROLLER_PHASE_US: u64 = 500;

/// Index of each process in [`SERVICES`] (carried in `ServiceHealth::service`).
pub mod svc {
    pub const HAPTIC: u32 = 0;
    pub const LASER: u32 = 1;
    pub const AVOIDANCE: u32 = 2;
    pub const TRAJECTORY: u32 = 3;
    pub const CONTROLLER: u32 = 4;
    pub const SIM: u32 = 5;
    pub const GS_LINK: u32 = 6;
    pub const UAV_LINK: u32 = 7;
}

/// Every managed process. Rates (justified in the services' READMEs):
/// haptic 1 kHz (paper §4.4); the laser driver follows the sensor's 40 Hz;
/// avoidance 100 Hz, so v_ob follows x_d between scans; trajectory and
/// controller 200 Hz, 5× below the 1 kHz LL autopilot for time-scale
/// separation and well above the position loop's ~1 Hz bandwidth.
///
/// The two `link` processes (binaries `haptop-gs-link`, `haptop-uav-link`)
/// bridge the ground and vehicle domains over Zenoh; their period is that of
/// their `LinkState` output. They run SCHED_FIFO 50, below every flight
/// loop, pinned with the side's loops; Zenoh's runtime threads inherit it.
/// That is priority, not an RT guarantee: Zenoh allocates and blocks.
pub const SERVICES: [ServiceSpec; 8] = [
    ServiceSpec {
        name: "haptic",
        side: Side::Ground,
        period_us: 1_000,
        rt_priority: 80,
        cpu: 1,
        phase_us: None,
    },
    ServiceSpec {
        name: "laser",
        side: Side::Vehicle,
        period_us: 25_000,
        rt_priority: 60,
        cpu: 0,
        phase_us: None,
    },
    ServiceSpec {
        name: "avoidance",
        side: Side::Vehicle,
        period_us: 10_000,
        rt_priority: 65,
        cpu: 0,
        phase_us: None,
    },
    ServiceSpec {
        name: "trajectory",
        side: Side::Vehicle,
        period_us: 5_000,
        rt_priority: 70,
        cpu: 0,
        phase_us: Some(0),
    },
    ServiceSpec {
        name: "controller",
        side: Side::Vehicle,
        period_us: 5_000,
        rt_priority: 75,
        cpu: 0,
        phase_us: Some(CONTROLLER_PHASE_US),
    },
    ServiceSpec {
        name: "sim",
        side: Side::World,
        period_us: 1_000,
        rt_priority: 85,
        cpu: 1,
        phase_us: None,
    },
    ServiceSpec {
        name: "gs-link",
        side: Side::Ground,
        period_us: 20_000,
        rt_priority: 50,
        cpu: 1,
        phase_us: None,
    },
    ServiceSpec {
        name: "uav-link",
        side: Side::Vehicle,
        period_us: 20_000,
        rt_priority: 50,
        cpu: 0,
        phase_us: None,
    },
];

/// Looks a service up by name.
pub fn service_by_name(name: &str) -> Option<(u32, &'static ServiceSpec)> {
    SERVICES
        .iter()
        .enumerate()
        .find(|(_, s)| s.name == name)
        .map(|(i, s)| (i as u32, s))
}

/// Default iceoryx2 domain prefixes (a prefix of every iceoryx2 resource).
pub const DEFAULT_VEHICLE_PREFIX: &str = "haptop_uav_";
pub const DEFAULT_GROUND_PREFIX: &str = "haptop_gs_";

/// An iceoryx2 config whose resources all carry `prefix` (an iceoryx2 domain).
pub fn domain_config(prefix: &str) -> Result<iceoryx2::config::Config, String> {
    let mut c = iceoryx2::config::Config::global_config().clone();
    c.global.prefix = iceoryx2::prelude::FileName::new(prefix.as_bytes())
        .map_err(|e| format!("invalid iceoryx2 domain prefix {prefix:?}: {e:?}"))?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_unique() {
        for (i, a) in ALL_TOPICS.iter().enumerate() {
            for b in &ALL_TOPICS[i + 1..] {
                assert_ne!(a.name, b.name);
            }
        }
    }

    #[test]
    fn health_topic_takes_every_process() {
        assert!(SERVICE_HEALTH.max_publishers >= 2 * (SERVICES.len() + 1));
        assert_eq!(JOYSTICK_SETPOINT.max_publishers, 2);
    }

    #[test]
    fn service_indices_match_table() {
        assert_eq!(service_by_name("haptic").unwrap().0, svc::HAPTIC);
        assert_eq!(service_by_name("laser").unwrap().0, svc::LASER);
        assert_eq!(service_by_name("avoidance").unwrap().0, svc::AVOIDANCE);
        assert_eq!(service_by_name("trajectory").unwrap().0, svc::TRAJECTORY);
        assert_eq!(service_by_name("controller").unwrap().0, svc::CONTROLLER);
        assert_eq!(service_by_name("sim").unwrap().0, svc::SIM);
        assert!(service_by_name("nope").is_none());
    }

    #[test]
    fn haptic_has_the_highest_flight_priority() {
        let h = SERVICES[svc::HAPTIC as usize].rt_priority;
        for s in SERVICES.iter().filter(|s| s.side != Side::World) {
            assert!(s.rt_priority <= h);
        }
    }

    #[test]
    fn domain_prefix_is_applied() {
        let c = domain_config("haptop_test_").unwrap();
        assert_eq!(c.global.prefix.as_bytes(), b"haptop_test_");
        assert!(domain_config("bad/prefix").is_err());
    }
}

/// An iceoryx2 event service: a producer wakes the loops of its consumers
/// when a sample they wait for is out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventTopic {
    /// iceoryx2 service name.
    pub name: &'static str,
    /// Notifiers: 2 so a restarted producer can attach while the dead one's
    /// port is being reclaimed.
    pub max_notifiers: usize,
    /// Listeners: a restarted consumer and its make-before-break successor
    /// (`haptop restart`) overlap.
    pub max_listeners: usize,
}

/// The laser driver notifies it right after it published a `LaserScan`;
/// avoidance's loop wakes on it and projects the scan at once instead of at
/// its next 10 ms deadline (docs/latency.md).
pub const LASER_SCAN_READY: EventTopic = EventTopic {
    name: "haptop/laser/scan_ready",
    max_notifiers: 2,
    max_listeners: 4,
};

/// The supervisor notifies it right after it published a `SupervisorState`
/// whose mode changed; the trajectory generator's loop wakes on it and
/// enters (or leaves) safe hover at once instead of at its next 5 ms
/// deadline. At 0.6 m/s each millisecond of that path is 0.6 mm more of
/// the safe-hover stop (issue 5: the hold within 10 cm).
pub const SUPERVISOR_MODE_CHANGED: EventTopic = EventTopic {
    name: "haptop/supervisor/mode_changed",
    max_notifiers: 2,
    max_listeners: 4,
};

/// The trajectory generator notifies it right after it published a
/// `TrajectorySetpoint` whose mode differs from the one before (safe-hover
/// entry or exit, whoever asked for it); the controller's loop wakes on it
/// and sends the braking SET_ATTITUDE_TARGET at once.
pub const TRAJECTORY_MODE_CHANGED: EventTopic = EventTopic {
    name: "haptop/trajectory/mode_changed",
    max_notifiers: 2,
    max_listeners: 4,
};

/// Every event service, for resource cleanup.
pub const ALL_EVENTS: &[EventTopic] = &[
    LASER_SCAN_READY,
    SUPERVISOR_MODE_CHANGED,
    TRAJECTORY_MODE_CHANGED,
];
