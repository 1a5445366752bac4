//! Every sample type that crosses a process boundary in haptop, every service
//! name, and every service's QoS — in one place.
//!
//! Rules (DESIGN.md, "Real-time rules"):
//! - every type is `#[repr(C)]`, fixed size, `Copy` and `ZeroCopySend`, with a
//!   pinned type name (`#[type_name]`) so that independently built processes
//!   agree on it;
//! - fields are plain arrays (`[f64; 3]`), never nalgebra types;
//! - every sample carries `t_ns` (CLOCK_MONOTONIC at production) and `seq`
//!   (incremented by one per published sample, starting at 1);
//! - SI units, and the unit is in every field name.
//!
//! Frames: inertial NED (x north, y east, z down), body FRD, the joystick frame
//! world-aligned through the diagonal K_m. Quaternions are `[w, x, y, z]`,
//! body → NED.

use iceoryx2::prelude::ZeroCopySend;

mod topics;
pub use topics::*;
pub mod contract;
pub mod input;
pub use input::{accept, judge, max_age, Aged, Judged};

/// Maximum number of laser returns in one scan (UTM-30LN: steps 0..=1080).
pub const MAX_BEAMS: usize = 1081;

/// Flight mode published by the supervisor and obeyed by the trajectory
/// generator.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Waiting for the first fresh joystick stream; the vehicle holds.
    #[default]
    Startup = 0,
    /// The operator flies: x_d follows the joystick, shaped by avoidance.
    Normal = 1,
    /// x_d frozen at the current position, zero velocity, avoidance active.
    SafeHover = 2,
}

impl Mode {
    /// Decodes the wire byte; an unknown value is treated as safe hover.
    pub fn from_u8(v: u8) -> Mode {
        match v {
            0 => Mode::Startup,
            1 => Mode::Normal,
            _ => Mode::SafeHover,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Startup => "startup",
            Mode::Normal => "normal",
            Mode::SafeHover => "safe-hover",
        }
    }
}

/// The operator's reference from the ground station's haptic loop (eq. 3).
/// Producer: `haptic` at 1 kHz. Consumers: `trajectory`, `avoidance`
/// (blind-spot rule), `supervisor` (link freshness).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::JoystickSetpoint.v1")]
#[repr(C)]
pub struct JoystickSetpoint {
    /// CLOCK_MONOTONIC at production \[ns\]. In a vehicle domain fed by
    /// the WiFi link, the time it arrived there (`uav-link` refuses one
    /// produced more than 100 ms earlier).
    pub t_ns: u64,
    /// Sequence number, +1 per sample.
    pub seq: u64,
    /// Reference position x_r, NED \[m\].
    pub x_r_m: [f64; 3],
    /// Reference velocity ẋ_r, NED \[m/s\].
    pub xd_r_mps: [f64; 3],
    /// End-effector position q_m in the joystick frame \[m\].
    pub q_m: [f64; 3],
    /// 1 when the joystick is inside the position sphere: |q_m| ≤ r_* plus
    /// a 0.2 mm tolerance (`haptic::SPHERE_TOL_M`: a released handle
    /// reaches the surface only asymptotically).
    pub in_sphere: u8,
    /// 1 when the haptic device reports valid readings.
    pub device_ok: u8,
    pub _pad: [u8; 6],
}

/// What the haptic device reports (emulated by `sim`, or a real Falcon
/// driver). Producer: the device at 1 kHz. Consumer: `haptic`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::DeviceState.v1")]
#[repr(C)]
pub struct DeviceState {
    pub t_ns: u64,
    pub seq: u64,
    /// End-effector position q_m, joystick frame \[m\].
    pub q_m: [f64; 3],
    /// End-effector velocity q̇_m \[m/s\].
    pub qd_m_mps: [f64; 3],
}

/// The force the haptic loop commands on the device (F_e + F_m, eq. 13/14).
/// Producer: `haptic` at 1 kHz. Consumer: the device.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::DeviceCommand.v1")]
#[repr(C)]
pub struct DeviceCommand {
    pub t_ns: u64,
    pub seq: u64,
    /// Force on the end effector, joystick frame \[N\].
    pub force_n: [f64; 3],
}

/// The haptic loop's internal state, for recording and plots.
/// Producer: `haptic` at 1 kHz.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::HapticState.v1")]
#[repr(C)]
pub struct HapticState {
    pub t_ns: u64,
    pub seq: u64,
    /// q_m \[m\].
    pub q_m: [f64; 3],
    /// God-object proxy q_p \[m\].
    pub q_proxy_m: [f64; 3],
    /// F_ob (11) \[N\].
    pub f_ob_n: [f64; 3],
    /// F_err (12) \[N\].
    pub f_err_n: [f64; 3],
    /// F_mem (Fig. 5) \[N\].
    pub f_mem_n: [f64; 3],
    /// F_m (14) \[N\].
    pub f_m_n: [f64; 3],
    /// Total commanded force \[N\].
    pub force_n: [f64; 3],
    /// Centre of operation x_c (3) \[m\].
    pub x_c_m: [f64; 3],
    /// Wall segments rendered this tick.
    pub n_segments: u32,
    /// 1 when the proxy is in contact with a wall.
    pub contact: u8,
    pub in_sphere: u8,
    /// 1 when the vehicle feedback is fresh (else F_err/F_ob fade out).
    pub feedback_ok: u8,
    pub _pad: u8,
}

/// One Hokuyo scan. Producer: `laser` (or `sim` before the serial boundary)
/// at 40 Hz. Consumers: `avoidance`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::LaserScan.v2")]
#[repr(C)]
pub struct LaserScan {
    /// Host CLOCK_MONOTONIC of the scan's *acquisition* \[ns\] (step 0 of
    /// the sweep, the sensor's time mapped to the host by TM).
    pub t_ns: u64,
    pub seq: u64,
    /// Sensor timestamp \[ms\] (24-bit counter on the UTM-30LN, unwrapped).
    pub sensor_t_ms: u64,
    /// Angle of return 0 in the sensor frame (ccw positive, 0 = forward) \[rad\].
    pub angle_min_rad: f64,
    /// Angle between consecutive returns \[rad\].
    pub angle_increment_rad: f64,
    /// Number of valid entries in `ranges_mm`.
    pub n_ranges: u32,
    /// When the host received the scan's last byte, after `t_ns` \[µs\]
    /// (the sensor's sweep and output latency plus the transfer; 0 =
    /// unknown, e.g. a scan made before the serial boundary). The host
    /// receive time is `t_ns + 1000·rx_delay_us`: the start of the scan →
    /// attitude-target latency (docs/latency.md).
    pub rx_delay_us: u32,
    /// Ranges \[mm\]; values below 20 are the sensor's error codes (no return).
    pub ranges_mm: [u32; MAX_BEAMS],
}

/// Vehicle state from the autopilot. Producer: `controller` (from MAVLink) or
/// `sim` before the serial boundary, at 200 Hz or faster. Consumers:
/// `avoidance`, `trajectory`, `controller`, `supervisor`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::VehicleState.v1")]
#[repr(C)]
pub struct VehicleState {
    pub t_ns: u64,
    pub seq: u64,
    /// Position x, NED \[m\].
    pub x_m: [f64; 3],
    /// Velocity ẋ, NED \[m/s\].
    pub v_mps: [f64; 3],
    /// Attitude, body FRD → NED, `[w, x, y, z]`.
    pub q_wxyz: [f64; 4],
    /// Body rates ω \[rad/s\].
    pub omega_radps: [f64; 3],
    /// 1 when the autopilot's offboard-loss failsafe is holding the vehicle.
    pub failsafe: u8,
    pub _pad: [u8; 7],
}

/// Projected obstacle features (§4.2) for haptic rendering. Producer:
/// `avoidance` at 40 Hz. Consumer: `haptic` (through the link).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::ObstacleMap.v1")]
#[repr(C)]
pub struct ObstacleMap {
    pub t_ns: u64,
    pub seq: u64,
    /// `t_ns` of the scan these features come from \[ns\].
    pub scan_t_ns: u64,
    /// Number of entries used in `xy_m` (scan order).
    pub n: u32,
    /// Number of valid (non-NaN) features.
    pub n_valid: u32,
    /// Inertial x-y of each feature \[m\]; NaN = no feature (breaks a wall).
    pub xy_m: [[f32; 2]; MAX_BEAMS],
}

/// Avoidance output: the repulsive velocity (7)(8) and the blind-spot gate.
/// Producer: `avoidance` at 100 Hz. Consumer: `trajectory`.
///
/// v2: `scan_t_ns` (provenance for the scan → attitude-target latency).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::ObstacleVelocity.v2")]
#[repr(C)]
pub struct ObstacleVelocity {
    pub t_ns: u64,
    pub seq: u64,
    /// `t_ns` (acquisition) of the `LaserScan` whose features v_ob was
    /// computed from \[ns\]; 0 when no scan was used (`laser_ok = 0`).
    pub scan_t_ns: u64,
    /// v_ob (8), NED \[m/s\].
    pub v_ob_mps: [f64; 3],
    /// Distance from x_d to the nearest feature \[m\] (inf when none).
    pub d_min_m: f64,
    /// Yaw the blind-spot rule asks for \[rad\]; NaN = no demand.
    pub yaw_target_rad: f64,
    /// Features inside d_*.
    pub n_inside: u32,
    /// 1 = hold translation (blind-spot rule §4.3).
    pub hold_translation: u8,
    /// 1 when the laser input is fresh and plausible.
    pub laser_ok: u8,
    pub _pad: [u8; 2],
}

/// The reference trajectory (6). Producer: `trajectory` at 200 Hz.
/// Consumers: `controller`, `avoidance` (x_d), `haptic` (F_err, eq. 10).
///
/// v2: `scan_t_ns` (provenance for the scan → attitude-target latency).
/// v3: `xr_hat_dot_mps` (the operator's push, which avoidance's braking
/// limit needs: once ẋ_d is bounded, `v_d − v̂_ob` is not it).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::TrajectorySetpoint.v3")]
#[repr(C)]
pub struct TrajectorySetpoint {
    pub t_ns: u64,
    pub seq: u64,
    /// `scan_t_ns` of the `ObstacleVelocity` whose v_ob this step used (the
    /// last good one while a short avoidance fault is held) \[ns\]; 0 when
    /// none was used.
    pub scan_t_ns: u64,
    /// x_d \[m\].
    pub x_d_m: [f64; 3],
    /// ẋ_d \[m/s\].
    pub v_d_mps: [f64; 3],
    /// ẍ_d \[m/s²\].
    pub a_d_mps2: [f64; 3],
    /// v̂_ob (5) \[m/s\] — kept so a restarted generator resumes without a jump.
    pub v_ob_hat_mps: [f64; 3],
    /// x̂_r (4) \[m\] — kept for restore.
    pub xr_hat_m: [f64; 3],
    /// ẋ̂_r (4) \[m/s\]: the operator's filtered push — kept for restore,
    /// and avoidance's braking limit brakes what the setpoint will fly.
    pub xr_hat_dot_mps: [f64; 3],
    /// Yaw reference \[rad\].
    pub yaw_d_rad: f64,
    /// Yaw-rate reference \[rad/s\].
    pub yaw_rate_d_radps: f64,
    /// The mode this setpoint was produced in (`Mode as u8`).
    pub mode: u8,
    /// 1 when an input was stale or implausible this cycle.
    pub input_fault: u8,
    pub _pad: [u8; 6],
}

/// Attitude/thrust target for the LL autopilot (24)(18) — the content of
/// MAVLink `SET_ATTITUDE_TARGET`. Producer: `controller` at 200 Hz.
///
/// v2: `scan_t_ns` and `written_ns` (the scan → attitude-target latency is
/// `written_ns − scan_t_ns` of the first written command with a new
/// `scan_t_ns`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::AttitudeCommand.v2")]
#[repr(C)]
pub struct AttitudeCommand {
    pub t_ns: u64,
    pub seq: u64,
    /// `scan_t_ns` of the `TrajectorySetpoint` this command was computed
    /// from (of the held one while the setpoint is stale) \[ns\]; 0 when none.
    pub scan_t_ns: u64,
    /// CLOCK_MONOTONIC right after the `SET_ATTITUDE_TARGET` frame carrying
    /// this command was written to the serial port \[ns\]; 0 when it was not
    /// (no `--autopilot`, link lost, or the port took only part of it).
    pub written_ns: u64,
    /// Desired attitude, body → NED, `[w, x, y, z]` (body z = η_d).
    pub q_d_wxyz: [f64; 4],
    /// Desired thrust direction η_d.
    pub eta_d: [f64; 3],
    /// γ (24) \[m/s²\].
    pub gamma_mps2: [f64; 3],
    /// Total thrust T = m|γ| \[N\].
    pub thrust_n: f64,
    /// Normalised thrust for SET_ATTITUDE_TARGET \[0..1\].
    pub thrust_norm: f64,
    /// 1 when the controller is holding because its input was stale.
    pub holding: u8,
    pub _pad: [u8; 7],
}

/// The supervisor's mode and why. Producer: `supervisor` at 50 Hz and on
/// every change. Consumers: `trajectory`, the ground station.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::SupervisorState.v1")]
#[repr(C)]
pub struct SupervisorState {
    pub t_ns: u64,
    pub seq: u64,
    /// `Mode as u8`.
    pub mode: u8,
    /// 1 = loud alarm (a service exceeded its restart intensity).
    pub alarm: u8,
    pub _pad: [u8; 6],
    /// Bit set of [`fault`] flags currently active.
    pub faults: u32,
    /// Number of safe-hover entries since start.
    pub safe_hover_events: u32,
    /// CLOCK_MONOTONIC when the current mode was entered \[ns\].
    pub mode_since_ns: u64,
}

/// Health of the ground ↔ vehicle link, as one side sees it. Producer: the
/// `link` process of each host (`gs-link` in the ground domain, `uav-link` in
/// the vehicle domain) at 50 Hz. Consumers: `supervisor`, `haptop status`,
/// the recorder.
///
/// The link's own application-level freshness (heartbeats with sequence
/// numbers and timestamps, NTP-style clock offset and round-trip time) is
/// what decides "WiFi lost"; Zenoh's session lease (10 s) is far too slow.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::LinkState.v1")]
#[repr(C)]
pub struct LinkState {
    pub t_ns: u64,
    pub seq: u64,
    /// [`LinkState::GROUND`] or [`LinkState::VEHICLE`].
    pub side: u8,
    /// 1 when the peer is heard: a valid heartbeat or an accepted data
    /// message within the link's age limit (100 ms; heartbeats alone, at
    /// 50 Hz, would read as lost every few minutes at 10 % loss).
    pub peer_ok: u8,
    /// 1 once the clock offset to the peer has been estimated (setpoints
    /// are refused before).
    pub synced: u8,
    pub _pad: [u8; 5],
    /// Local CLOCK_MONOTONIC of the newest valid message from the peer
    /// \[ns\] (0 = none yet).
    pub last_rx_ns: u64,
    /// Round-trip time of the newest heartbeat exchange \[ns\].
    pub rtt_ns: u64,
    /// Smallest round-trip time in the offset filter's window \[ns\].
    pub rtt_min_ns: u64,
    /// Estimated clock offset, peer CLOCK_MONOTONIC − local \[ns\].
    pub clock_offset_ns: i64,
    /// Inter-arrival jitter of the peer's stream (RFC 3550 estimator) \[ns\].
    pub jitter_ns: u64,
    /// Messages received from the peer (count).
    pub rx_msgs: u64,
    /// Messages the peer sent that never arrived, from sequence gaps (count).
    /// One arriving late, within 64 of its stream's newest (a reorder across
    /// lanes), is taken back out of it.
    pub lost_msgs: u64,
    /// Loss over the last second, lost / (lost + received) \[1\].
    pub loss_ratio: f64,
    /// Messages refused as replayed or out of order (count).
    pub rejected_replay: u64,
    /// Messages refused as too old, or sent before the clocks were synced (count).
    pub rejected_stale: u64,
    /// Messages refused as malformed or implausible (count).
    pub rejected_malformed: u64,
    /// Joystick setpoints forwarded: sent (ground) or published into the
    /// vehicle domain (vehicle) (count).
    pub setpoints: u64,
    /// One-way setpoint latency, ground production → vehicle publication,
    /// through the offset estimate; p50 and p99 over the last second \[ns\]
    /// (vehicle side only; 0 on the ground).
    pub setpoint_latency_p50_ns: u64,
    pub setpoint_latency_p99_ns: u64,
}

impl LinkState {
    pub const GROUND: u8 = 0;
    pub const VEHICLE: u8 = 1;
}

/// Fault bits of [`SupervisorState::faults`] and [`ServiceHealth::last_fault`].
pub mod fault {
    pub const JOYSTICK_STALE: u32 = 1 << 0;
    pub const LASER_STALE: u32 = 1 << 1;
    pub const VEHICLE_STALE: u32 = 1 << 2;
    pub const TRAJECTORY_STALE: u32 = 1 << 3;
    pub const AVOIDANCE_STALE: u32 = 1 << 4;
    pub const CONTROLLER_STALE: u32 = 1 << 5;
    pub const SERVICE_DOWN: u32 = 1 << 6;
    pub const INPUT_IMPLAUSIBLE: u32 = 1 << 7;
    pub const DEADLINE_MISS: u32 = 1 << 8;
    pub const CRASH_LOOP: u32 = 1 << 9;
    pub const SUPERVISOR_STALE: u32 = 1 << 10;
    pub const DEVICE_STALE: u32 = 1 << 11;
    /// The ground ↔ vehicle link's heartbeat is stale (WiFi lost).
    pub const LINK_STALE: u32 = 1 << 12;
}

/// Per-service health: loop timing from the preallocated histogram and fault
/// counters. Producer: every service at 5 Hz. Consumer: `supervisor`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("haptop::ServiceHealth.v1")]
#[repr(C)]
pub struct ServiceHealth {
    pub t_ns: u64,
    pub seq: u64,
    /// Index into [`SERVICES`].
    pub service: u32,
    pub pid: u32,
    /// Loop cycles since start.
    pub cycles: u64,
    /// Achieved loop rate since start \[Hz\].
    pub rate_hz: f64,
    /// Wake-up latency (actual wake − deadline) percentiles \[ns\].
    pub wake_p50_ns: u64,
    pub wake_p99_ns: u64,
    pub wake_p999_ns: u64,
    pub wake_max_ns: u64,
    /// Per-cycle run time \[ns\].
    pub run_p50_ns: u64,
    pub run_max_ns: u64,
    /// Cycles whose work finished after the next deadline.
    pub deadline_misses: u64,
    /// Cycles in which an input was stale or implausible.
    pub input_faults: u64,
    /// [`fault`] bits seen in the last reporting interval.
    pub last_fault: u32,
    /// 1 when SCHED_FIFO, 1 << 1 mlockall, 1 << 2 pinned; 1 << 3
    /// ([`ServiceHealth::STOPPING`]) in the last sample of a process that
    /// stops on purpose.
    pub rt_flags: u32,
    /// Process CPU time used since start \[ns\].
    pub cpu_time_ns: u64,
}

impl ServiceHealth {
    pub const RT_FIFO: u32 = 1;
    pub const RT_MLOCK: u32 = 1 << 1;
    pub const RT_PINNED: u32 = 1 << 2;
    /// The process is ending on purpose (the simulated world at the end of
    /// its scenario, a service on SIGTERM): its streams stopping from now
    /// on is not a fault.
    pub const STOPPING: u32 = 1 << 3;
}

macro_rules! impl_zeroed {
    ($($t:ty),*) => {$(
        impl $t {
            /// An all-zero sample (seq 0 = "never published").
            pub fn zeroed() -> Self {
                // SAFETY: every field is an integer, float, or array thereof;
                // the all-zero bit pattern is a valid value of each.
                unsafe { core::mem::zeroed() }
            }
        }
        impl Default for $t {
            fn default() -> Self { Self::zeroed() }
        }
    )*};
}
/// Calls `$m!(Type, ...)` with every sample type, in the order of
/// [`ALL_TOPICS`] (the recorder's test checks the two agree): the one list
/// of them for code that must cover every type.
#[macro_export]
macro_rules! for_each_sample_type {
    ($m:ident) => {
        $m! {
            JoystickSetpoint,
            DeviceState,
            DeviceCommand,
            HapticState,
            LaserScan,
            VehicleState,
            ObstacleMap,
            ObstacleVelocity,
            TrajectorySetpoint,
            AttitudeCommand,
            SupervisorState,
            ServiceHealth,
            LinkState
        }
    };
}
for_each_sample_type!(impl_zeroed);

/// Trait every sample type implements so generic code can read stamps.
pub trait Stamped: Copy + core::fmt::Debug + ZeroCopySend + 'static {
    fn t_ns(&self) -> u64;
    fn seq(&self) -> u64;
    fn stamp(&mut self, t_ns: u64, seq: u64);
}

macro_rules! impl_stamped {
    ($($t:ty),*) => {$(
        impl Stamped for $t {
            #[inline] fn t_ns(&self) -> u64 { self.t_ns }
            #[inline] fn seq(&self) -> u64 { self.seq }
            #[inline] fn stamp(&mut self, t_ns: u64, seq: u64) { self.t_ns = t_ns; self.seq = seq; }
        }
    )*};
}
for_each_sample_type!(impl_stamped);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_are_pinned_and_unique() {
        let names = unsafe {
            [
                JoystickSetpoint::type_name(),
                DeviceState::type_name(),
                DeviceCommand::type_name(),
                HapticState::type_name(),
                LaserScan::type_name(),
                VehicleState::type_name(),
                ObstacleMap::type_name(),
                ObstacleVelocity::type_name(),
                TrajectorySetpoint::type_name(),
                AttitudeCommand::type_name(),
                SupervisorState::type_name(),
                ServiceHealth::type_name(),
                LinkState::type_name(),
            ]
        };
        for (i, a) in names.iter().enumerate() {
            assert!(a.starts_with("haptop::"), "{a}");
            for b in &names[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn mode_round_trips_and_unknown_is_safe() {
        for m in [Mode::Startup, Mode::Normal, Mode::SafeHover] {
            assert_eq!(Mode::from_u8(m as u8), m);
        }
        assert_eq!(Mode::from_u8(200), Mode::SafeHover);
    }

    #[test]
    fn sizes_are_fixed() {
        // The wire layout is part of the contract: a change here is a new type version.
        assert_eq!(core::mem::size_of::<JoystickSetpoint>(), 96);
        assert_eq!(core::mem::size_of::<LaserScan>(), 48 + 4 * MAX_BEAMS + 4);
        assert_eq!(core::mem::size_of::<VehicleState>(), 128);
        assert_eq!(core::mem::size_of::<ObstacleVelocity>(), 72);
        assert_eq!(core::mem::size_of::<TrajectorySetpoint>(), 192);
        assert_eq!(core::mem::size_of::<AttitudeCommand>(), 136);
    }

    #[test]
    fn provenance_stamps_follow_the_header() {
        // v2 types: the stamps sit right after (t_ns, seq), as in ObstacleMap,
        // and the padding stays at the end (no implicit padding inside).
        use core::mem::offset_of;
        assert_eq!(offset_of!(ObstacleMap, scan_t_ns), 16);
        assert_eq!(offset_of!(ObstacleVelocity, scan_t_ns), 16);
        assert_eq!(offset_of!(TrajectorySetpoint, scan_t_ns), 16);
        assert_eq!(offset_of!(AttitudeCommand, scan_t_ns), 16);
        assert_eq!(offset_of!(AttitudeCommand, written_ns), 24);
        assert_eq!(offset_of!(ObstacleVelocity, _pad) + 2, 72);
        assert_eq!(offset_of!(TrajectorySetpoint, _pad) + 6, 192);
        assert_eq!(offset_of!(AttitudeCommand, _pad) + 7, 136);
        let z = AttitudeCommand::zeroed();
        assert_eq!((z.scan_t_ns, z.written_ns), (0, 0));
        assert_eq!(ObstacleVelocity::default().scan_t_ns, 0);
        assert_eq!(TrajectorySetpoint::default().scan_t_ns, 0);
    }

    #[test]
    fn changed_types_carry_a_new_version() {
        let v = unsafe {
            [
                (ObstacleVelocity::type_name(), ".v2"),
                (TrajectorySetpoint::type_name(), ".v3"),
                (AttitudeCommand::type_name(), ".v2"),
            ]
        };
        for (n, version) in v {
            assert!(n.ends_with(version), "{n}");
        }
    }
}
