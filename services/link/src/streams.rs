//! The link's streams: key expressions, message kinds and QoS, in one table.
//!
//! Key expressions are `haptop/<vehicle-id>/up/…` (ground → vehicle) and
//! `haptop/<vehicle-id>/down/…` (vehicle → ground), so several vehicles and
//! stations share one Zenoh network and the ACL can grant each identity
//! exactly one direction of one vehicle.

use crate::wire::Kind;
use zenoh::qos::Priority;

/// Longest vehicle id (bytes).
pub const MAX_VEHICLE_ID_LEN: usize = 32;

/// Direction of a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dir {
    /// Ground → vehicle.
    Up,
    /// Vehicle → ground.
    Down,
}

/// One stream of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// `up/setpoint`: every new `JoystickSetpoint` (1 kHz).
    UpSetpoint,
    /// `up/heartbeat`: the ground's heartbeat (50 Hz).
    UpHeartbeat,
    /// `down/heartbeat`: the vehicle's heartbeat (50 Hz).
    DownHeartbeat,
    /// `down/vehicle_state`: `VehicleState` (≤ 200 Hz).
    DownVehicleState,
    /// `down/trajectory_setpoint`: every new `TrajectorySetpoint` (200 Hz).
    DownTrajectory,
    /// `down/supervisor_state`: every new `SupervisorState` (50 Hz, ≤ 200 Hz).
    DownSupervisor,
    /// `down/obstacle_map`: every new `ObstacleMap`, decimated (40 Hz).
    DownMap,
}

impl Stream {
    /// Every stream.
    pub const ALL: [Stream; 7] = [
        Stream::UpSetpoint,
        Stream::UpHeartbeat,
        Stream::DownHeartbeat,
        Stream::DownVehicleState,
        Stream::DownTrajectory,
        Stream::DownSupervisor,
        Stream::DownMap,
    ];

    /// Direction.
    pub fn dir(self) -> Dir {
        match self {
            Stream::UpSetpoint | Stream::UpHeartbeat => Dir::Up,
            _ => Dir::Down,
        }
    }

    /// The message kind carried.
    pub fn kind(self) -> Kind {
        match self {
            Stream::UpSetpoint => Kind::Setpoint,
            Stream::UpHeartbeat | Stream::DownHeartbeat => Kind::Heartbeat,
            Stream::DownVehicleState => Kind::VehicleState,
            Stream::DownTrajectory => Kind::Trajectory,
            Stream::DownSupervisor => Kind::Supervisor,
            Stream::DownMap => Kind::Map,
        }
    }

    /// Key suffix after `haptop/<id>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Stream::UpSetpoint => "up/setpoint",
            Stream::UpHeartbeat => "up/heartbeat",
            Stream::DownHeartbeat => "down/heartbeat",
            Stream::DownVehicleState => "down/vehicle_state",
            Stream::DownTrajectory => "down/trajectory_setpoint",
            Stream::DownSupervisor => "down/supervisor_state",
            Stream::DownMap => "down/obstacle_map",
        }
    }

    /// The key expression `haptop/<vehicle_id>/<suffix>`.
    pub fn key(self, vehicle_id: &str) -> String {
        format!("haptop/{vehicle_id}/{}", self.suffix())
    }

    /// The stream a received key expression belongs to.
    pub fn from_key(vehicle_id: &str, key: &str) -> Option<Stream> {
        let rest = key.strip_prefix("haptop/")?.strip_prefix(vehicle_id)?;
        let rest = rest.strip_prefix('/')?;
        Stream::ALL.into_iter().find(|s| s.suffix() == rest)
    }

    /// Zenoh priority (see the crate README, "QoS"): heartbeats and
    /// setpoints `RealTime`; state, x_d and mode `DataHigh`; the map `Data`.
    pub fn priority(self) -> Priority {
        match self {
            Stream::UpSetpoint | Stream::UpHeartbeat | Stream::DownHeartbeat => Priority::RealTime,
            Stream::DownVehicleState | Stream::DownTrajectory | Stream::DownSupervisor => {
                Priority::DataHigh
            }
            Stream::DownMap => Priority::Data,
        }
    }
}

/// Default number of lanes (`haptop-gs-link --lanes`).
pub const DEFAULT_LANES: usize = 4;
/// Most lanes.
pub const MAX_LANES: usize = 8;

/// The lanes of the ground link that carry stream `s`, out of `lanes`
/// Zenoh sessions (each its own QUIC connection to the vehicle).
///
/// Why lanes: QUIC's loss-based congestion control (quinn's Cubic, which
/// Zenoh does not let us configure) reads WiFi's random loss as
/// congestion and holds each connection's window at its minimum of two
/// MTUs, and quinn sends only while a whole MTU still fits, so a connection
/// carries about one MTU (~1.4 kB) per round trip. At a 40-60 ms RTT that
/// is 24-36 kB/s per direction, less than the 200 Hz setpoints plus the
/// feedback need: the rest queues and arrives late. Each lane has its own
/// window, so the streams are spread over them:
///
/// - lane 0: both heartbeats (liveness, clock sync, RTT) and the
///   supervisor state;
/// - the setpoints: round robin over lanes 1.. (each lane gets every
///   `(lanes-1)`-th setpoint; the vehicle keeps the newest, as with
///   reordering by jitter);
/// - vehicle state, trajectory setpoint and obstacle map: one lane each,
///   `1 + k mod (lanes-1)`: the vehicle's single session routes each key
///   only to the lane that subscribed to it.
///
/// With one lane everything is on lane 0 (the vehicle side has one).
pub fn lanes_of(s: Stream, lanes: usize) -> core::ops::Range<usize> {
    let lanes = lanes.clamp(1, MAX_LANES);
    if lanes == 1 {
        return 0..1;
    }
    let one = |k: usize| {
        let l = 1 + k % (lanes - 1);
        l..l + 1
    };
    match s {
        Stream::UpHeartbeat | Stream::DownHeartbeat | Stream::DownSupervisor => 0..1,
        Stream::UpSetpoint => 1..lanes,
        Stream::DownVehicleState => one(0),
        Stream::DownTrajectory => one(1),
        Stream::DownMap => one(2),
    }
}

/// `haptop/<id>/up/**`: every ground → vehicle key.
pub fn up_all(vehicle_id: &str) -> String {
    format!("haptop/{vehicle_id}/up/**")
}

/// `haptop/<id>/down/**`: every vehicle → ground key.
pub fn down_all(vehicle_id: &str) -> String {
    format!("haptop/{vehicle_id}/down/**")
}

/// Certificate common name of the ground station of `vehicle_id`.
pub fn ground_cn(vehicle_id: &str) -> String {
    format!("haptop-gs-{vehicle_id}")
}

/// Certificate common name of the vehicle `vehicle_id`.
pub fn vehicle_cn(vehicle_id: &str) -> String {
    format!("haptop-uav-{vehicle_id}")
}

/// A vehicle id is 1 to [`MAX_VEHICLE_ID_LEN`] bytes of `[A-Za-z0-9_-]`
/// (one key-expression chunk, one certificate CN suffix).
pub fn validate_vehicle_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > MAX_VEHICLE_ID_LEN {
        return Err(format!(
            "vehicle id {id:?} must be 1 to {MAX_VEHICLE_ID_LEN} characters"
        ));
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(format!(
            "vehicle id {id:?} may only contain letters, digits, '_' and '-'"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_are_scoped_by_vehicle() {
        for s in Stream::ALL {
            let k = s.key("uav1");
            assert!(k.starts_with("haptop/uav1/"));
            assert_eq!(Stream::from_key("uav1", &k), Some(s));
            assert_eq!(Stream::from_key("uav2", &k), None);
            assert_eq!(Stream::from_key("uav", &k), None);
            let prefix = match s.dir() {
                Dir::Up => "haptop/uav1/up/",
                Dir::Down => "haptop/uav1/down/",
            };
            assert!(k.starts_with(prefix));
        }
        assert_eq!(Stream::from_key("uav1", "haptop/uav1/up/other"), None);
        assert_eq!(up_all("x"), "haptop/x/up/**");
        assert_eq!(down_all("x"), "haptop/x/down/**");
        assert_eq!(ground_cn("uav1"), "haptop-gs-uav1");
        assert_eq!(vehicle_cn("uav1"), "haptop-uav-uav1");
    }

    #[test]
    fn lanes_spread_the_setpoints_and_keep_liveness_on_lane_0() {
        // one lane: everything on it
        for s in Stream::ALL {
            assert_eq!(lanes_of(s, 1), 0..1);
            assert_eq!(lanes_of(s, 0), 0..1, "0 is taken as 1");
        }
        // four lanes: heartbeats and supervisor on 0, setpoints on 1..4,
        // one down data stream per lane
        assert_eq!(lanes_of(Stream::UpHeartbeat, 4), 0..1);
        assert_eq!(lanes_of(Stream::DownHeartbeat, 4), 0..1);
        assert_eq!(lanes_of(Stream::DownSupervisor, 4), 0..1);
        assert_eq!(lanes_of(Stream::UpSetpoint, 4), 1..4);
        assert_eq!(lanes_of(Stream::DownVehicleState, 4), 1..2);
        assert_eq!(lanes_of(Stream::DownTrajectory, 4), 2..3);
        assert_eq!(lanes_of(Stream::DownMap, 4), 3..4);
        // two lanes: all data on lane 1
        assert_eq!(lanes_of(Stream::UpSetpoint, 2), 1..2);
        assert_eq!(lanes_of(Stream::DownMap, 2), 1..2);
        // every stream has a lane, inside the range, for any count
        for n in 1..=MAX_LANES + 2 {
            for s in Stream::ALL {
                let r = lanes_of(s, n);
                assert!(!r.is_empty() && r.end <= n.clamp(1, MAX_LANES), "{s:?} {n}");
            }
        }
    }

    #[test]
    fn vehicle_ids() {
        assert!(validate_vehicle_id("uav1").is_ok());
        assert!(validate_vehicle_id("Hexa_07-b").is_ok());
        for bad in ["", "a/b", "a*", "a b", "é", &"x".repeat(33)] {
            assert!(validate_vehicle_id(bad).is_err(), "{bad:?}");
        }
    }
}
