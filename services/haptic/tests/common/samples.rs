//! A fake clock's inputs for [`haptic::HapticCycle::step`]: the newest
//! sample of each input as a shell's subscriber holds it, stamped as its
//! publisher would (`t_ns` given, `seq` +1 per sample).

use haptic::HapticInputs;
use ipc_types::{
    Aged, DeviceState, Mode, ObstacleMap, SupervisorState, TrajectorySetpoint, VehicleState,
};

/// 1 kHz.
pub const P_NS: u64 = 1_000_000;
/// Where the vehicle starts (and x_d stays unless a test moves it).
pub const X0: [f64; 3] = [0.0, 0.0, -1.0];

#[derive(Default)]
pub struct Samples {
    pub dev: Option<DeviceState>,
    pub veh: Option<VehicleState>,
    pub sp: Option<TrajectorySetpoint>,
    pub map: Option<Box<ObstacleMap>>,
    pub sup: Option<SupervisorState>,
    seq: u64,
}

impl Samples {
    pub fn new() -> Self {
        Self::default()
    }

    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    pub fn device(&mut self, t: u64, q: [f64; 3]) {
        self.device_v(t, q, [0.0; 3]);
    }

    pub fn device_v(&mut self, t: u64, q: [f64; 3], qd: [f64; 3]) {
        self.dev = Some(DeviceState {
            t_ns: t,
            seq: self.next_seq(),
            q_m: q,
            qd_m_mps: qd,
        });
    }

    pub fn vehicle(&mut self, t: u64, x: [f64; 3]) {
        self.veh = Some(VehicleState {
            t_ns: t,
            seq: self.next_seq(),
            x_m: x,
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..VehicleState::zeroed()
        });
    }

    pub fn setpoint(&mut self, t: u64, x_d: [f64; 3], mode: Mode) {
        self.sp = Some(TrajectorySetpoint {
            t_ns: t,
            seq: self.next_seq(),
            x_d_m: x_d,
            mode: mode as u8,
            ..TrajectorySetpoint::zeroed()
        });
    }

    pub fn supervisor(&mut self, t: u64, m: Mode) {
        self.sup = Some(SupervisorState {
            t_ns: t,
            seq: self.next_seq(),
            mode: m as u8,
            ..SupervisorState::zeroed()
        });
    }

    /// A new map: a straight wall along y at x = `x_m` \[m\], 2 m long,
    /// points every 1 cm. Reuses the map buffer (no allocation after the
    /// first).
    pub fn wall(&mut self, t: u64, x_m: f32) {
        let seq = self.next_seq();
        let m = self
            .map
            .get_or_insert_with(|| Box::new(ObstacleMap::zeroed()));
        m.t_ns = t;
        m.seq = seq;
        m.n = 201;
        m.n_valid = 201;
        for i in 0..201 {
            m.xy_m[i] = [x_m, (i as f32 - 100.0) * 0.01];
        }
    }

    /// A new map with more points than a scan has beams (implausible).
    pub fn bad_map(&mut self, t: u64) {
        self.wall(t, 1.2);
        let m = self.map.as_mut().expect("map");
        m.n = ipc_types::MAX_BEAMS as u32 + 7;
    }

    pub fn all_fresh(&mut self, t: u64, q: [f64; 3], x: [f64; 3], x_d: [f64; 3]) {
        self.device(t, q);
        self.vehicle(t, x);
        self.setpoint(t, x_d, Mode::Normal);
        self.supervisor(t, Mode::Normal);
    }

    /// The feedback and the mode, without the device.
    pub fn feedback(&mut self, t: u64, x: [f64; 3], x_d: [f64; 3]) {
        self.vehicle(t, x);
        self.setpoint(t, x_d, Mode::Normal);
        self.supervisor(t, Mode::Normal);
    }

    /// The step's inputs at the step clock `now`.
    pub fn inputs(&self, now: u64) -> HapticInputs<'_> {
        HapticInputs {
            device: Aged::at(self.dev.as_ref(), now),
            setpoint: Aged::at(self.sp.as_ref(), now),
            vehicle: Aged::at(self.veh.as_ref(), now),
            map: Aged::at(self.map.as_deref(), now),
            supervisor: Aged::at(self.sup.as_ref(), now),
        }
    }
}
