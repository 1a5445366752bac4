//! The deterministic in-process flight: the world (vehicle, autopilot,
//! laser, joystick and hand) on one fixed 1 ms step, and the flight software
//! of both hosts as [`Software`] composes it from the services' own steps,
//! with the supervisor's failsafe and the scenario's faults
//! (`crate::software` has the schedule).
//!
//! As in the multi-process flight, the world is frozen until the software
//! produces (a joystick setpoint, a trajectory setpoint and an attitude
//! command): the scenario's clock starts then.

use crate::autopilot::{Autopilot, AutopilotParams};
use crate::joystick::{DeviceParams, HandParams, Joystick};
use crate::laser::{LaserModel, LaserParams};
use crate::report::{Recorder, Row};
use crate::scenario::Scenario;
pub use crate::software::{HopParams, Software};
use crate::vehicle::{Vehicle, VehicleParams};
use avoidance::AvoidParams;
use controller::CtrlParams;
use haptic::HapticParams;
use laser::driver::DriverParams;
use trajectory::TrajParams;

/// Base step of the in-process simulation \[s\] (the haptic and LL rate).
pub const DT_S: f64 = 0.001;
/// Rate dividers against the 1 kHz base step.
pub const LASER_EVERY: u64 = 25;
pub const AVOIDANCE_EVERY: u64 = 10;
pub const TRAJECTORY_EVERY: u64 = 5;
pub const CONTROLLER_EVERY: u64 = 5;

/// Every parameter of a flight, in one place (defaults = the shipped config).
#[derive(Debug, Clone)]
pub struct FlightParams {
    pub haptic: HapticParams,
    pub trajectory: TrajParams,
    pub avoidance: AvoidParams,
    pub controller: CtrlParams,
    pub vehicle: VehicleParams,
    pub autopilot: AutopilotParams,
    pub device: DeviceParams,
    pub hand: HandParams,
    pub laser: LaserParams,
    /// The laser driver (`[laser]` of the host file).
    pub laser_driver: DriverParams,
    /// The MAVLink link's loss limit \[s\] (`[autopilot] link_loss_limit_s`).
    pub mavlink_link_loss_limit_s: f64,
    /// What lies between the processes: the WiFi hop, the restart delay.
    pub hop: HopParams,
}

impl Default for FlightParams {
    fn default() -> Self {
        let vehicle = VehicleParams::flybox();
        // The controller's plant numbers come from the vehicle: one source of truth.
        let controller = vehicle.ctrl_params();
        FlightParams {
            haptic: HapticParams::default(),
            trajectory: TrajParams::default(),
            avoidance: AvoidParams::default(),
            controller,
            autopilot: AutopilotParams::default(),
            vehicle,
            device: DeviceParams::default(),
            hand: HandParams::default(),
            laser: LaserParams::default(),
            laser_driver: DriverParams::default(),
            mavlink_link_loss_limit_s: mavlink_link::LinkParams::default().link_loss_limit_s,
            hop: HopParams::default(),
        }
    }
}

/// The simulated world: what stands in for the vehicle, its autopilot, the
/// laser, the haptic device and the operator's hand.
pub struct World {
    pub scenario: Scenario,
    pub vehicle: Vehicle,
    pub autopilot: Autopilot,
    pub laser: LaserModel,
    pub joystick: Joystick,
    pub scan_mm: [u32; avoidance::MAX_BEAMS],
    pub step: u64,
}

impl World {
    pub fn new(scenario: Scenario, p: &FlightParams) -> Self {
        let x0 = scenario.vehicle.start_m;
        let yaw0 = scenario.vehicle.yaw_deg.to_radians();
        let vehicle = Vehicle::new(p.vehicle, x0, yaw0);
        let autopilot = Autopilot::new(p.autopilot, &p.vehicle);
        let mut lp = p.laser.clone();
        lp.seed = scenario.seed;
        World {
            vehicle,
            autopilot,
            laser: LaserModel::new(lp),
            joystick: Joystick::new(p.device, p.hand),
            scan_mm: [0; avoidance::MAX_BEAMS],
            step: 0,
            scenario,
        }
    }

    /// Simulation time of the current step \[s\].
    pub fn t_s(&self) -> f64 {
        self.step as f64 * DT_S
    }

    /// True when a laser scan is due at this step.
    pub fn scan_due(&self) -> bool {
        self.step.is_multiple_of(LASER_EVERY)
    }

    /// Takes a scan at the current pose into `scan_mm`.
    pub fn take_scan(&mut self) {
        let t = self.t_s();
        let s = &self.vehicle.state;
        self.laser
            .scan(&self.scenario.world, t, s.x_m, s.q_wxyz, &mut self.scan_mm);
    }

    /// The attitude/thrust target from the position controller reaches the
    /// autopilot.
    pub fn set_attitude_target(&mut self, q_d_wxyz: [f64; 4], thrust_n: f64) {
        let t = self.t_s();
        self.autopilot.set_target(t, q_d_wxyz, thrust_n);
    }

    /// Advances the world by one base step with the device force command.
    pub fn advance(&mut self, device_force_n: [f64; 3]) {
        let t = self.t_s();
        let hand = self.scenario.hand_target_at(t);
        self.joystick.step(device_force_n, hand, DT_S);
        let rotors = self.autopilot.step(t, &self.vehicle.state, DT_S);
        let wind = self.scenario.wind_at(t);
        self.vehicle.step(rotors, wind, DT_S);
        self.step += 1;
    }
}

impl World {
    /// The autopilot's vehicle state as the world publishes it (the
    /// publisher stamps `t_ns` and `seq`).
    pub fn vehicle_sample(&self) -> ipc_types::VehicleState {
        let s = &self.vehicle.state;
        ipc_types::VehicleState {
            x_m: s.x_m,
            v_mps: s.v_mps,
            q_wxyz: s.q_wxyz,
            omega_radps: s.omega_radps,
            failsafe: self.autopilot.failsafe_active() as u8,
            ..ipc_types::VehicleState::default()
        }
    }

    /// The haptic device's state as the emulated device publishes it.
    pub fn device_sample(&self) -> ipc_types::DeviceState {
        ipc_types::DeviceState {
            q_m: self.joystick.q_m,
            qd_m_mps: self.joystick.qd_m,
            ..ipc_types::DeviceState::default()
        }
    }
}

/// Longest the world waits for the flight software to produce before its
/// scenario starts anyway \[s\] (the multi-process world waits 60 s for
/// processes to come up; in process they start in milliseconds).
pub const STARTUP_WAIT_S: f64 = 5.0;

/// One whole in-process flight: the world and the flight software
/// ([`Software`]: every service's own step, the supervisor's failsafe and
/// the injected faults).
pub struct Flight {
    pub world: World,
    pub sw: Software,
    pub rec: Recorder,
    /// Software clock when the scenario started (the world was frozen until
    /// the software produced, as the multi-process world is) \[ns\].
    pub started_ns: Option<u64>,
}

impl Flight {
    pub fn new(scenario: Scenario, p: FlightParams) -> Self {
        let world = World::new(scenario, &p);
        let sw = Software::new(p, &world);
        Flight {
            world,
            sw,
            rec: Recorder::default(),
            started_ns: None,
        }
    }

    /// Runs the whole scenario; `progress` is called with the fraction done.
    pub fn run(&mut self, mut progress: impl FnMut(f64)) {
        let n = (self.world.scenario.duration_s / DT_S).round() as u64;
        let every = (n / 20).max(1);
        self.rec.rows.reserve(n as usize);
        while self.world.step < n {
            let k = self.world.step;
            self.step();
            if k != self.world.step && k.is_multiple_of(every) {
                progress(k as f64 / n as f64);
            }
        }
        progress(1.0);
    }

    /// The flight's events as `events.json` records them, on the scenario
    /// clock: each injected fault (`fault-injected`), each supervisor event
    /// (`failsafe::record`), each restarted process's first cycle
    /// (`started`).
    pub fn event_records(&self) -> Vec<failsafe::record::EventRecord> {
        use crate::software::FlightEvent as F;
        use failsafe::record::{record, EventRecord};
        let t0 = self.started_ns.unwrap_or(crate::software::T0_NS);
        let scenario_s = |t_ns: u64| (t_ns as i64 - t0 as i64) as f64 * 1e-9;
        self.sw
            .events
            .iter()
            .map(|e| match e {
                F::Injected { t_ns, index, fault } => EventRecord {
                    t_ns: *t_ns,
                    t_s: scenario_s(*t_ns),
                    service: self.sw.injections[*index].process.clone(),
                    kind: "fault-injected".into(),
                    duration_ns: (fault.duration_s * 1e9) as u64,
                    fault_kind: fault.kind.clone(),
                    fault_target: fault.target.clone(),
                    fault_at: fault.at.clone(),
                    fault_index: Some(*index),
                    ..Default::default()
                },
                F::Supervisor(ev) => EventRecord {
                    t_s: scenario_s(ev.t_ns),
                    ..record(ev, t0)
                },
                F::Started { t_ns, service } => EventRecord {
                    t_ns: *t_ns,
                    t_s: scenario_s(*t_ns),
                    service: ipc_types::SERVICES[*service].name.into(),
                    kind: "started".into(),
                    ..Default::default()
                },
            })
            .collect()
    }

    /// Each injected fault's course through the events and its checks
    /// (`crate::fault_checks`, the multi-process flight's judge).
    pub fn judge_faults(
        &self,
        r_u_m: f64,
    ) -> (
        Vec<crate::fault_checks::Course>,
        Vec<crate::fault_checks::FaultCheck>,
    ) {
        use crate::fault_checks as fc;
        let records = self.event_records();
        let events: Vec<fc::Ev> = records.iter().map(fc::Ev::from).collect();
        let rows = &self.rec.rows;
        let flight_s = rows.last().map_or(0.0, |r| r.t_s);
        let figures: Vec<Option<fc::Figures>> = self
            .sw
            .injections
            .iter()
            .map(|i| {
                let w = fc::window_s(i.t_s, i.duration_s, flight_s);
                Some(fc::figures(
                    rows.iter().map(|r| (r.t_s, r.x, r.x_d, r.clearance_m)),
                    w,
                ))
            })
            .collect();
        let t0 = self.started_ns.unwrap_or(crate::software::T0_NS);
        let courses = fc::courses(&self.sw.injections, &events, &figures, t0);
        let checks = fc::checks(&courses, r_u_m);
        (courses, checks)
    }

    /// One 1 ms step of the whole closed loop.
    pub fn step(&mut self) {
        let t = self.world.t_s();
        let started = self.started_ns.is_some();
        if started {
            self.sw.inject_faults(t);
        }
        self.sw
            .world_publish(self.world.device_sample(), self.world.vehicle_sample());
        if let Some((q, thrust)) = self.sw.step(t) {
            self.world.set_attitude_target(q, thrust);
        }
        if !started
            && (self.sw.producing()
                || (self.sw.now_ns - crate::software::T0_NS) as f64 * 1e-9 >= STARTUP_WAIT_S)
        {
            self.started_ns = Some(self.sw.now_ns);
        }
        if self.started_ns.is_some() {
            let row = Row::capture(t, &self.world, &self.sw);
            self.rec.push(row);
            let force = self.sw.device_force_n();
            self.world.advance(force);
        }
        self.sw.now_ns += crate::software::MS_NS;
    }
}

pub use haptop_core::quat_wxyz as quat;

impl Row {
    /// This instant of the in-process flight: the world's truth and the
    /// newest published samples.
    pub fn capture(t_s: f64, w: &World, sw: &Software) -> Row {
        let s = &w.vehicle.state;
        let q = quat(s.q_wxyz);
        let eta = q * nalgebra::Vector3::z();
        let eta_err_deg = match &sw.v.command.latest {
            Some(a) => {
                let ed = haptop_core::v3(a.eta_d);
                eta.dot(&ed).clamp(-1.0, 1.0).acos().to_degrees()
            }
            None => 0.0,
        };
        let h = &sw.haptic_out;
        let o = sw.v.setpoint.latest.unwrap_or_default();
        let ob = sw.v.obstacle.latest.unwrap_or_default();
        Row {
            t_s,
            x: s.x_m,
            v: s.v_mps,
            yaw: haptop_core::yaw_of(&q),
            x_d: o.x_d_m,
            v_d: o.v_d_mps,
            a_d: o.a_d_mps2,
            yaw_d: o.yaw_d_rad,
            x_r: h.x_r,
            xd_r: h.xd_r,
            v_ob_hat: o.v_ob_hat_mps,
            v_ob: ob.v_ob_mps,
            eta_err_deg,
            f_ob: h.f_ob_n,
            f_err: h.f_err_n,
            f_mem: h.f_mem_n,
            force: h.force_n,
            q_m: w.joystick.q_m,
            clearance_m: w.scenario.world.clearance_m([s.x_m[0], s.x_m[1]], t_s),
            sp_clearance_m: w.scenario.world.clearance_m([o.x_d_m[0], o.x_d_m[1]], t_s),
            mode: sw.mode() as u8,
            hold: ob.hold_translation,
        }
    }
}
