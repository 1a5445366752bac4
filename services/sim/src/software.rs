//! The flight software of both hosts, composed in one process from exactly
//! the steps the processes run (issue 17): each service's library step, the
//! laser driver's state machine fed by the emulated Hokuyo's bytes, the link
//! ends' guards, and the supervisor's failsafe with its mode and its
//! actions. Nothing of a service is implemented again here: this module
//! only models what lies between the steps — the iceoryx2 topics (the
//! newest sample, its age), the WiFi hop, the scheduler, and the process
//! lifecycle (a kill drops a service's state, a restart builds a new one).
//!
//! # Schedule (the deployment's, `ipc_types::SERVICES`)
//!
//! Every loop wakes at multiples of its period (the runtime aligns the
//! deadlines), so at one instant the loops of one CPU run in priority order
//! and each reads what the others published before it:
//!
//! | CPU | order (priority) | period |
//! |---|---|---|
//! | ground (1) | world 85 → haptic 80 → gs-link 50 | 1, 1, 20 ms |
//! | vehicle (0) | controller 75 → trajectory 70 → avoidance 65 → laser 60 → uav-link 50 | 5, 5, 10, scan, 20 ms |
//!
//! plus the event cycles: a new scan wakes avoidance (`LASER_SCAN_READY`),
//! a mode change wakes trajectory (`SUPERVISOR_MODE_CHANGED`) and then the
//! controller (`TRAJECTORY_MODE_CHANGED`); the supervisor checks every
//! `limits::CHECK_PERIOD_NS`.
//!
//! # The WiFi hop
//!
//! The gs-link forwards the joystick setpoint at its setpoint rate and the
//! uav-link the feedback (vehicle state, x_d, mode) and the obstacle map at
//! theirs; each message arrives `link_delay_ns` later, and none while the
//! link is down (`link_loss`). The vehicle end publishes an arriving
//! setpoint stamped with its arrival, as the real one does.

use crate::hokuyo::{Emulator, EmulatorParams, LaserFault, ScanSource, N_STEPS};
use crate::laser::LaserModel;
use crate::scenario::Fault;
use crate::world::World as Obstacles;
use failsafe::{Action, Event, Failsafe, Joy, Limits, Obs};
use ipc_types::contract::limits;
use ipc_types::{
    svc, Aged, AttitudeCommand, DeviceCommand, DeviceState, JoystickSetpoint, LaserScan, LinkState,
    Mode, ObstacleMap, ObstacleVelocity, Stamped, SupervisorState, TrajectorySetpoint,
    VehicleState, SERVICES,
};
use link::step::{GsLinkInputs, GsLinkState, Received, UavLinkInputs, UavLinkState};
use link::wire::{Header, Kind, MapMsg};
use std::collections::VecDeque;

use haptop_runtime::health::HEALTH_PERIOD_NS;

/// Number of processes.
pub const N: usize = failsafe::N;
/// 1 ms \[ns\].
pub const MS_NS: u64 = 1_000_000;
/// The software clock at the first step \[ns\]: not 0, which every sample
/// type reserves for "never published".
pub const T0_NS: u64 = 1_000_000_000;

/// What lies between the steps, as the deployment has it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HopParams {
    /// One-way delay of the WiFi link \[ns\]. Default 1 ms: loopback Zenoh,
    /// as the multi-process flight measures it (`link.json`).
    pub link_delay_ns: u64,
    /// gs-link's setpoint rate \[Hz\] (`link::DEFAULT_SETPOINT_RATE_HZ`).
    pub setpoint_rate_hz: u32,
    /// uav-link's feedback rate (x, x_d, mode) \[Hz\].
    pub feedback_rate_hz: u32,
    /// uav-link's obstacle-map rate \[Hz\].
    pub map_rate_hz: u32,
    /// From the supervisor's restart action to the new process's first
    /// cycle \[ns\]: exec, iceoryx2 node and ports. Default 30 ms, what the
    /// multi-process flights measure from the restart event to the first
    /// output (minus one period).
    pub restart_delay_ns: u64,
}

impl Default for HopParams {
    fn default() -> Self {
        Self {
            link_delay_ns: MS_NS,
            setpoint_rate_hz: 200,
            feedback_rate_hz: 50,
            map_rate_hz: 20,
            restart_delay_ns: 30 * MS_NS,
        }
    }
}

/// The newest sample of a topic in one domain, as a subscriber holds it.
#[derive(Debug, Clone, Copy)]
pub struct Topic<T> {
    pub latest: Option<T>,
    seq: u64,
}

impl<T> Default for Topic<T> {
    fn default() -> Self {
        Self {
            latest: None,
            seq: 0,
        }
    }
}

impl<T: Stamped> Topic<T> {
    /// Publishes `s` stamped `t_ns` (`Pub::publish`: the production time).
    pub fn publish(&mut self, mut s: T, t_ns: u64) {
        self.seq += 1;
        s.stamp(t_ns, self.seq);
        self.latest = Some(s);
    }
    /// Publishes `s` with the stamp it carries (`Pub::publish_stamped`).
    pub fn publish_stamped(&mut self, mut s: T) {
        self.seq += 1;
        let t = s.t_ns();
        s.stamp(t, self.seq);
        self.latest = Some(s);
    }
    /// The newest sample with its age at `now_ns`.
    pub fn aged(&self, now_ns: u64) -> Option<Aged<'_, T>> {
        Aged::at(self.latest.as_ref(), now_ns)
    }
    pub fn t_ns(&self) -> Option<u64> {
        self.latest.as_ref().map(|s| s.t_ns())
    }
}

/// Messages on the WiFi link: each arrives `delay` after it was sent.
#[derive(Debug, Clone)]
struct Wire<T> {
    q: VecDeque<(u64, T)>,
}

impl<T: Clone> Wire<T> {
    fn new() -> Self {
        Self {
            q: VecDeque::with_capacity(64),
        }
    }
    fn send(&mut self, arrive_ns: u64, m: T) {
        if self.q.len() == self.q.capacity() {
            self.q.pop_front(); // a full socket buffer drops the oldest
        }
        self.q.push_back((arrive_ns, m));
    }
    /// The newest message that has arrived by `now_ns` (older ones are
    /// superseded, as on a latest-sample topic).
    fn recv(&mut self, now_ns: u64) -> Option<T> {
        let mut got = None;
        while self.q.front().is_some_and(|(t, _)| *t <= now_ns) {
            got = self.q.pop_front().map(|(_, m)| m);
        }
        got
    }
    fn clear(&mut self) {
        self.q.clear();
    }
}

/// The scan source of the in-process Hokuyo: the laser model ray-cast at the
/// vehicle's pose and the world's time of the scan.
#[derive(Debug, Clone)]
pub struct LiveScan {
    pub world: Obstacles,
    pub model: LaserModel,
    pub x_m: [f64; 3],
    pub q_wxyz: [f64; 4],
    pub t_s: f64,
}

impl ScanSource for LiveScan {
    fn scan(&mut self, _step0_ns: u64, _sensor_ms: u32, out_mm: &mut [u32; N_STEPS]) {
        self.model
            .scan(&self.world, self.t_s, self.x_m, self.q_wxyz, out_mm);
    }
}

/// A process's lifecycle as the in-process flight models it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Life {
    /// Runs its cycles.
    Running,
    /// SIGSTOPped until the given time \[ns\]: no cycle runs.
    Stopped { until_ns: u64 },
    /// Not running (killed, or killed while stopped).
    Dead,
    /// Started by the supervisor; its first cycle runs at the given time.
    Starting { at_ns: u64 },
}

/// One event of the in-process flight for `events.json`: an injected fault,
/// or the supervisor's.
#[derive(Debug, Clone, PartialEq)]
pub enum FlightEvent {
    /// A fault injected (`index` into [`Software::injections`]).
    Injected {
        t_ns: u64,
        index: usize,
        fault: Fault,
    },
    Supervisor(Event),
    /// A restarted process ran its first cycle.
    Started {
        t_ns: u64,
        service: usize,
    },
}

pub use crate::flight::FlightParams;

/// The vehicle domain's topics.
#[derive(Debug, Clone, Default)]
pub struct VehicleBus {
    pub scan: Topic<LaserScan>,
    pub vehicle: Topic<VehicleState>,
    pub joystick: Topic<JoystickSetpoint>,
    pub obstacle: Topic<ObstacleVelocity>,
    pub map: Topic<ObstacleMap>,
    pub setpoint: Topic<TrajectorySetpoint>,
    pub command: Topic<AttitudeCommand>,
    pub supervisor: Topic<SupervisorState>,
    pub link: Topic<LinkState>,
}

/// The ground domain's topics (the downlink's copies of the vehicle's).
#[derive(Debug, Clone, Default)]
pub struct GroundBus {
    pub device: Topic<DeviceState>,
    pub device_cmd: Topic<DeviceCommand>,
    pub joystick: Topic<JoystickSetpoint>,
    pub setpoint: Topic<TrajectorySetpoint>,
    pub vehicle: Topic<VehicleState>,
    pub map: Topic<ObstacleMap>,
    pub supervisor: Topic<SupervisorState>,
    pub link: Topic<LinkState>,
}

/// The services' states: `None` while the process is not running.
pub struct States {
    pub haptic: Option<haptic::HapticCycle>,
    /// The driver and its port (the process's serial line, in memory).
    pub laser: Option<(laser::driver::Driver, laser::inproc::InProcessPort)>,
    pub avoidance: Option<avoidance::AvoidanceState>,
    pub trajectory: Option<trajectory::TrajState>,
    pub controller: Option<controller::CtrlState>,
    pub gs_link: Option<link::step::GsLinkState>,
    pub uav_link: Option<link::step::UavLinkState>,
}

/// Which samples of a topic the supervisor has seen: `ProcObs::output_t_ns`
/// is the production time of the newest output *seen this check*.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    seq: u64,
}

impl Seen {
    fn newest<T: Stamped>(&mut self, t: &Topic<T>) -> Option<u64> {
        match t.latest.as_ref() {
            Some(s) if s.seq() != self.seq => {
                self.seq = s.seq();
                Some(s.t_ns())
            }
            _ => None,
        }
    }
}

/// The flight software of both hosts, the supervisor and what lies between.
pub struct Software {
    pub p: FlightParams,
    pub hop: HopParams,
    /// The software clock (CLOCK_MONOTONIC of the processes) \[ns\].
    pub now_ns: u64,
    pub v: VehicleBus,
    pub g: GroundBus,
    pub st: States,
    pub life: [Life; N],
    emu: Emulator<LiveScan>,
    laser_health_t_ns: u64,
    // the WiFi link
    up: Wire<(Header, JoystickSetpoint)>,
    down_setpoint: Wire<(Header, TrajectorySetpoint)>,
    down_vehicle: Wire<(Header, VehicleState)>,
    down_supervisor: Wire<(Header, SupervisorState)>,
    down_map: Wire<(Header, MapMsg)>,
    /// Link sequence numbers of each stream \[up, vehicle, trajectory,
    /// supervisor, map\], and the session of each end (a restarted end is
    /// a new session, as a new process draws a new one).
    link_seq: [u64; 5],
    sessions: u64,
    gs_session: u64,
    uav_session: u64,
    link_down_until_ns: u64,
    // the supervisor
    fs: Failsafe,
    fs_events: Vec<Event>,
    sup: SupervisorState,
    sup_ticks: u64,
    seen: [Seen; N],
    seen_scan: Seen,
    joy_since_check: [Option<Joy>; 4],
    // faults
    faults: Vec<Fault>,
    next_fault: usize,
    device_silent_until_ns: u64,
    vehicle_silent_until_ns: u64,
    /// Every injected fault and every supervisor event, in order.
    pub events: Vec<FlightEvent>,
    /// Every fault injected, as the fault judge takes them.
    pub injections: Vec<crate::fault_checks::Injection>,
    /// The last output of the haptic loop (for the record).
    pub haptic_out: haptic::HapticOutput,
}

/// Index of a service in `ipc_types::SERVICES`.
const fn ix(s: u32) -> usize {
    s as usize
}

impl Software {
    pub fn new(p: FlightParams, world: &crate::flight::World) -> Self {
        let hop = p.hop;
        let source = LiveScan {
            world: world.scenario.world.clone(),
            model: world.laser.clone(),
            x_m: world.vehicle.state.x_m,
            q_wxyz: world.vehicle.state.q_wxyz,
            t_s: 0.0,
        };
        let emu = Emulator::new(
            EmulatorParams {
                seed: world.scenario.seed,
                ..EmulatorParams::default()
            },
            source,
        );
        let now_ns = T0_NS;
        let mut faults = world.scenario.faults.clone();
        faults.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        let mut sw = Software {
            hop,
            now_ns,
            v: VehicleBus::default(),
            g: GroundBus::default(),
            st: States {
                haptic: None,
                laser: None,
                avoidance: None,
                trajectory: None,
                controller: None,
                gs_link: None,
                uav_link: None,
            },
            life: [Life::Starting { at_ns: now_ns }; N],
            emu,
            laser_health_t_ns: 0,
            up: Wire::new(),
            down_setpoint: Wire::new(),
            down_vehicle: Wire::new(),
            down_supervisor: Wire::new(),
            down_map: Wire::new(),
            link_seq: [0; 5],
            sessions: 0,
            gs_session: 0,
            uav_session: 0,
            link_down_until_ns: 0,
            fs: Failsafe::new(now_ns, Limits::default(), [true; N]),
            fs_events: Vec::with_capacity(32),
            sup: SupervisorState::default(),
            sup_ticks: 0,
            seen: [Seen::default(); N],
            seen_scan: Seen::default(),
            joy_since_check: [None; 4],
            faults,
            next_fault: 0,
            device_silent_until_ns: 0,
            vehicle_silent_until_ns: 0,
            events: Vec::with_capacity(64),
            injections: Vec::new(),
            haptic_out: haptic::HapticOutput::default(),
            p,
        };
        sw.life[ix(svc::SIM)] = Life::Running;
        sw
    }

    /// The process `i` starts: a new state, as a new process builds it.
    fn start(&mut self, i: usize) {
        let now = self.now_ns;
        match i as u32 {
            svc::HAPTIC => {
                self.st.haptic = Some(haptic::HapticCycle::restore(
                    self.p.haptic,
                    self.g.vehicle.aged(now),
                ))
            }
            svc::LASER => {
                self.st.laser = Some((
                    laser::driver::Driver::new(self.p.laser_driver),
                    // the process's read timeout: its shell cycle
                    laser::inproc::InProcessPort::new(
                        laser::port::PortOptions::default().read_timeout_ms * MS_NS,
                    ),
                ))
            }
            svc::AVOIDANCE => {
                self.st.avoidance = Some(avoidance::AvoidanceState::new(self.p.avoidance))
            }
            svc::TRAJECTORY => {
                // A crashed generator's history is not delivered by iceoryx2
                // (0.10): it starts at the vehicle's position.
                self.st.trajectory = Some(trajectory::TrajState::new(self.p.trajectory))
            }
            svc::CONTROLLER => {
                self.st.controller = controller::CtrlState::new(self.p.controller).ok()
            }
            svc::GS_LINK => {
                self.sessions += 1;
                self.gs_session = self.sessions;
                self.st.gs_link = Some(GsLinkState::new(
                    self.gs_session,
                    link::shell::min_interval_ns(self.hop.setpoint_rate_hz),
                ))
            }
            svc::UAV_LINK => {
                self.sessions += 1;
                self.uav_session = self.sessions;
                self.st.uav_link = Some(UavLinkState::new(
                    self.uav_session,
                    link::shell::min_interval_ns(self.hop.feedback_rate_hz),
                    link::shell::min_interval_ns(self.hop.map_rate_hz),
                ))
            }
            _ => {}
        }
        if i != ix(svc::SIM) && now > T0_NS {
            self.events.push(FlightEvent::Started {
                t_ns: now,
                service: i,
            });
        }
    }

    /// The process `i` dies: its state is gone.
    fn kill(&mut self, i: usize) {
        match i as u32 {
            svc::HAPTIC => self.st.haptic = None,
            svc::LASER => self.st.laser = None,
            svc::AVOIDANCE => self.st.avoidance = None,
            svc::TRAJECTORY => self.st.trajectory = None,
            svc::CONTROLLER => self.st.controller = None,
            svc::GS_LINK => self.st.gs_link = None,
            svc::UAV_LINK => self.st.uav_link = None,
            _ => {}
        }
        self.life[i] = Life::Dead;
    }

    /// Whether process `i` runs a cycle now (started, not stopped).
    fn runs(&mut self, i: usize) -> bool {
        let now = self.now_ns;
        match self.life[i] {
            Life::Running => true,
            Life::Stopped { until_ns } if now >= until_ns => {
                self.life[i] = Life::Running;
                true
            }
            Life::Starting { at_ns } if now >= at_ns => {
                self.life[i] = Life::Running;
                self.start(i);
                true
            }
            _ => false,
        }
    }

    /// Injects the scenario's faults due at scenario time `t_s`.
    pub fn inject_faults(&mut self, t_s: f64) {
        while let Some(f) = self.faults.get(self.next_fault) {
            if f.t_s > t_s + 1e-9 {
                break;
            }
            let f = f.clone();
            self.next_fault += 1;
            self.inject(f);
        }
    }

    /// Injects one fault now (what a scenario's `[[faults]]` entry does at
    /// its `t_s`): a process killed or stopped, a device silenced, the
    /// link cut. `kill` and `stop` of `link` hit the vehicle's end, as in
    /// the multi-process flight (`fault_checks::process_of`).
    pub fn inject(&mut self, f: Fault) {
        let now = self.now_ns;
        let until = now + (f.duration_s * 1e9).round() as u64;
        let process = crate::fault_checks::process_of(&f.target)
            .filter(|_| matches!(f.kind.as_str(), "kill" | "stop"))
            .and_then(|n| SERVICES.iter().position(|s| s.name == n));
        if let Some(i) = process {
            match f.kind.as_str() {
                "kill" => self.kill(i),
                _ if self.life[i] == Life::Running => {
                    self.life[i] = Life::Stopped { until_ns: until }
                }
                _ => {}
            }
        }
        let lasting = f.kind != "kill";
        self.injections.push(crate::fault_checks::Injection {
            index: self.injections.len(),
            kind: f.kind.clone(),
            target: f.target.clone(),
            at: f.at.clone(),
            t_s: f.t_s,
            duration_s: f.duration_s,
            process: process.map_or("", |i| SERVICES[i].name).to_string(),
            injected_ns: Some(now),
            ended_ns: lasting.then_some(until),
            note: "injected in process".into(),
        });
        match f.kind.as_str() {
            "laser_checksum" => {
                // every scan of the span has a bad line
                let scans = (f.duration_s * 40.0).ceil().max(1.0) as u32;
                self.emu.inject(LaserFault::BadChecksum { scans }, now);
            }
            "laser_silent" => self.emu.inject(
                LaserFault::Stall {
                    duration_s: f.duration_s,
                },
                now,
            ),
            "joystick_unplug" => self.device_silent_until_ns = until,
            "link_loss" => {
                self.link_down_until_ns = until;
                self.up.clear();
                self.down_setpoint.clear();
                self.down_vehicle.clear();
                self.down_supervisor.clear();
                self.down_map.clear();
            }
            "autopilot_silent" => self.vehicle_silent_until_ns = until,
            _ => {}
        }
        self.events.push(FlightEvent::Injected {
            t_ns: now,
            index: self.injections.len() - 1,
            fault: f,
        });
    }

    fn link_up(&self) -> bool {
        self.now_ns >= self.link_down_until_ns
    }

    /// One millisecond of the flight software at `self.now_ns`, after the
    /// world published its device and vehicle samples (`world_publish`).
    /// Returns the attitude target for the autopilot, if one was sent.
    pub fn step(&mut self, t_world_s: f64) -> Option<([f64; 4], f64)> {
        let now = self.now_ns;
        let k = (now - T0_NS) / MS_NS;
        let every = |period_us: u64| k.is_multiple_of(period_us / 1_000);
        let period = |s: u32| SERVICES[ix(s)].period_us;

        // ---- ground CPU: haptic 1 kHz, gs-link
        if self.runs(ix(svc::GS_LINK)) {
            self.gs_link_receive(now);
        }
        if self.runs(ix(svc::HAPTIC)) {
            if let Some(h) = self.st.haptic.as_mut() {
                let inp = haptic::HapticInputs {
                    device: self.g.device.aged(now),
                    setpoint: self.g.setpoint.aged(now),
                    vehicle: self.g.vehicle.aged(now),
                    map: self.g.map.aged(now),
                    supervisor: self.g.supervisor.aged(now),
                };
                let o = h.step(&inp, now);
                self.haptic_out = o.out;
                self.g.device_cmd.publish(o.command, now);
                if let Some(j) = o.joystick {
                    self.g.joystick.publish(j, now);
                }
            }
        }
        if self.runs(ix(svc::GS_LINK)) {
            self.gs_link_send(now, k);
        } else {
            self.gs_link_drop(now);
        }

        // ---- vehicle CPU, in priority order
        let uav_runs = self.runs(ix(svc::UAV_LINK));
        if uav_runs {
            self.uav_link_receive(now);
        } else {
            let _ = self.up.recv(now); // nobody listens: lost
        }
        let mut target = None;
        if every(period(svc::CONTROLLER)) {
            target = self.controller_cycle(now);
        }
        if every(period(svc::TRAJECTORY))
            && self.trajectory_cycle(now, trajectory::Cycle::Periodic { due_ns: now })
        {
            // a mode change wakes the controller at once
            if let Some(t) = self.controller_cycle(now) {
                target = Some(t);
            }
        }
        if every(period(svc::AVOIDANCE)) {
            self.avoidance_cycle(now);
        }
        if self.laser_cycle(now, t_world_s) {
            // LASER_SCAN_READY: avoidance projects the scan at once
            self.avoidance_cycle(now);
        }
        if uav_runs {
            self.uav_link_send(now, k);
        }

        // ---- the supervisor
        if (now - T0_NS).is_multiple_of(limits::CHECK_PERIOD_NS) && self.supervise(now) {
            // SUPERVISOR_MODE_CHANGED wakes the generator, which wakes the controller
            if self.trajectory_cycle(now, trajectory::Cycle::Event) {
                if let Some(t) = self.controller_cycle(now) {
                    target = Some(t);
                }
            }
        }
        target
    }

    fn controller_cycle(&mut self, now: u64) -> Option<([f64; 4], f64)> {
        if !self.runs(ix(svc::CONTROLLER)) {
            return None;
        }
        let lost = {
            // the MAVLink link's loss detection: no valid state for this long
            let limit = (self.p.mavlink_link_loss_limit_s * 1e9) as u64;
            self.v
                .vehicle
                .t_ns()
                .is_none_or(|t| now.saturating_sub(t) > limit)
        };
        let c = self.st.controller.as_mut()?;
        let inp = controller::CtrlInputs {
            setpoint: self.v.setpoint.aged(now),
            vehicle: self.v.vehicle.aged(now),
            autopilot: Some(controller::AutopilotLink { lost }),
        };
        let o = c.step(&inp, now);
        self.v.command.publish(o.command, now);
        // over MAVLink a lost link sends no target (the autopilot's
        // offboard-loss timer then holds it level)
        match (o.target, lost) {
            (Some(t), false) => Some((t.q_d_wxyz, t.thrust_n)),
            _ => None,
        }
    }

    /// Returns whether the setpoint's mode changed.
    fn trajectory_cycle(&mut self, now: u64, kind: trajectory::Cycle) -> bool {
        if !self.runs(ix(svc::TRAJECTORY)) {
            return false;
        }
        let Some(t) = self.st.trajectory.as_mut() else {
            return false;
        };
        let inp = trajectory::TrajInputs {
            joystick: self.v.joystick.aged(now),
            avoidance: self.v.obstacle.aged(now),
            vehicle: self.v.vehicle.aged(now),
            supervisor: self.v.supervisor.aged(now),
        };
        let o = t.step(&inp, now, kind);
        if let Some(sp) = o.setpoint {
            self.v.setpoint.publish(sp, now);
        }
        o.mode_changed
    }

    fn avoidance_cycle(&mut self, now: u64) {
        if !self.runs(ix(svc::AVOIDANCE)) {
            return;
        }
        let Some(a) = self.st.avoidance.as_mut() else {
            return;
        };
        let inp = avoidance::AvoidanceInputs {
            scan: self.v.scan.aged(now),
            vehicle: self.v.vehicle.aged(now),
            setpoint: self.v.setpoint.aged(now),
            joystick: self.v.joystick.aged(now),
        };
        let o = a.step(&inp, now);
        let map = o.map.copied();
        self.v.obstacle.publish(o.vel, now);
        if let Some(m) = map {
            self.v.map.publish(m, now);
        }
    }

    /// The laser driver's shell cycle: the driver and the emulated Hokuyo
    /// across their in-memory serial line (`laser::inproc`, the same
    /// decisions as the process's port loop); returns whether a scan was
    /// published (its `LASER_SCAN_READY` wakes avoidance).
    fn laser_cycle(&mut self, now: u64, t_world_s: f64) -> bool {
        let runs = self.runs(ix(svc::LASER));
        self.emu.source_mut().t_s = t_world_s;
        let Some((d, port)) = self.st.laser.as_mut().filter(|_| runs) else {
            // nobody reads the line: what the sensor sends is lost
            let _ = self.emu.poll(now);
            return false;
        };
        let n = port.cycle(d, &mut self.emu, now);
        // its health sample (5 Hz) is the supervisor's evidence that it runs
        if now.saturating_sub(self.laser_health_t_ns) >= HEALTH_PERIOD_NS {
            self.laser_health_t_ns = now;
        }
        match port.latest() {
            Some(scan) if n > 0 => {
                self.v.scan.publish_stamped(*scan);
                true
            }
            _ => false,
        }
    }
}

impl<S: ScanSource> laser::inproc::Device for Emulator<S> {
    fn input(&mut self, bytes: &[u8], t_ns: u64) -> &[u8] {
        Emulator::input(self, bytes, t_ns)
    }
    fn poll(&mut self, t_ns: u64) -> &[u8] {
        Emulator::poll(self, t_ns)
    }
    fn connected(&self, t_ns: u64) -> bool {
        self.link_up(t_ns)
    }
}

impl Software {
    /// One check of the supervisor: observations from the topics and the
    /// processes' lives, the failsafe's step, the mode published, the
    /// actions carried out. Returns whether the mode changed.
    fn supervise(&mut self, now: u64) -> bool {
        let mut obs = Obs {
            now_ns: now,
            ..Default::default()
        };
        obs.joy = std::mem::take(&mut self.joy_since_check);
        obs.laser_t_ns = self.seen_scan.newest(&self.v.scan);
        obs.vehicle_t_ns = self.v.vehicle.t_ns();
        obs.link_peer_ok = self.v.link.latest.map(|l| l.peer_ok != 0);
        let laser_health = (self.laser_health_t_ns > 0).then_some(self.laser_health_t_ns);
        let outputs: [(u32, Option<u64>); N] = [
            (
                svc::HAPTIC,
                self.seen[ix(svc::HAPTIC)].newest(&self.g.joystick),
            ),
            // the driver is judged by its health samples, not by its scans
            (svc::LASER, laser_health),
            (
                svc::AVOIDANCE,
                self.seen[ix(svc::AVOIDANCE)].newest(&self.v.obstacle),
            ),
            (
                svc::TRAJECTORY,
                self.seen[ix(svc::TRAJECTORY)].newest(&self.v.setpoint),
            ),
            (
                svc::CONTROLLER,
                self.seen[ix(svc::CONTROLLER)].newest(&self.v.command),
            ),
            (svc::SIM, obs.vehicle_t_ns),
            (
                svc::GS_LINK,
                self.seen[ix(svc::GS_LINK)].newest(&self.g.link),
            ),
            (
                svc::UAV_LINK,
                self.seen[ix(svc::UAV_LINK)].newest(&self.v.link),
            ),
        ];
        obs.procs[ix(svc::SIM)].alive_t_ns = self.g.device.t_ns();
        for (i, t) in outputs {
            obs.procs[ix(i)].output_t_ns = t;
        }
        for (i, l) in self.life.iter().enumerate() {
            obs.procs[i].running = *l != Life::Dead;
        }
        self.fs_events.clear();
        let v = self.fs.step(&obs, &mut self.fs_events);
        for e in &self.fs_events {
            self.events.push(FlightEvent::Supervisor(*e));
        }
        let changed = self.sup.mode != v.mode as u8;
        let publish =
            changed || self.sup.alarm != v.alarm as u8 || self.sup_ticks.is_multiple_of(10);
        self.sup_ticks += 1;
        self.sup.mode = v.mode as u8;
        self.sup.alarm = v.alarm as u8;
        self.sup.faults = v.faults;
        self.sup.safe_hover_events = self.fs.safe_hover_events();
        self.sup.mode_since_ns = self.fs.mode_since_ns();
        if publish {
            let s = self.sup;
            self.v.supervisor.publish(s, now);
            self.sup = self.v.supervisor.latest.unwrap_or(s);
        }
        for (i, a) in v.actions.iter().enumerate() {
            match a {
                Action::None => {}
                Action::Kill => self.kill(i),
                Action::Restart => {
                    self.life[i] = Life::Starting {
                        at_ns: now + self.hop.restart_delay_ns,
                    }
                }
            }
        }
        changed
    }

    /// The world's devices publish: the haptic device's state (ground) and
    /// the autopilot's vehicle state (vehicle), unless a fault silences them.
    pub fn world_publish(&mut self, dev: DeviceState, veh: VehicleState) {
        let now = self.now_ns;
        // the scanner rides on the vehicle
        let src = self.emu.source_mut();
        src.x_m = veh.x_m;
        src.q_wxyz = veh.q_wxyz;
        if now >= self.device_silent_until_ns {
            self.g.device.publish(dev, now);
        }
        if now >= self.vehicle_silent_until_ns {
            self.v.vehicle.publish(veh, now);
        }
    }

    /// The force the device applies: the newest command while it is at most
    /// `max_age::device::COMMAND_NS` old, else none (its watchdog).
    pub fn device_force_n(&self) -> [f64; 3] {
        match self.g.device_cmd.aged(self.now_ns) {
            Some(a) if a.is_fresh(ipc_types::max_age::device::COMMAND_NS) => a.sample.force_n,
            _ => [0.0; 3],
        }
    }

    /// The supervisor's mode as published.
    pub fn mode(&self) -> Mode {
        Mode::from_u8(self.v.supervisor.latest.map_or(0, |s| s.mode))
    }

    /// Whether the flight software is producing what the world waits for
    /// before its scenario starts: a joystick setpoint, a trajectory
    /// setpoint and an attitude command, each fresh.
    pub fn producing(&self) -> bool {
        let fresh =
            |t: Option<u64>| t.is_some_and(|t| self.now_ns.saturating_sub(t) <= 100 * MS_NS);
        fresh(self.v.joystick.t_ns())
            && fresh(self.v.setpoint.t_ns())
            && fresh(self.v.command.t_ns())
    }
}

/// The link ends: each message crosses the modelled WiFi with its link
/// header, and each end judges what arrives with its own step
/// (`link::step`). Both hosts share one clock here: the offset is 0.
impl Software {
    fn header(&mut self, stream: usize, kind: Kind, session: u64) -> Header {
        self.link_seq[stream] += 1;
        Header {
            kind,
            session,
            seq: self.link_seq[stream],
            send_ns: self.now_ns,
        }
    }

    fn arrive_ns(&self) -> Option<u64> {
        self.link_up()
            .then_some(self.now_ns + self.hop.link_delay_ns)
    }

    /// gs-link's tick: the setpoint to send up, and its link health.
    fn gs_link_send(&mut self, now: u64, k: u64) {
        let Some(gs) = self.st.gs_link.as_mut() else {
            return;
        };
        let out = gs.step(
            &GsLinkInputs {
                setpoint: self.g.joystick.aged(now),
            },
            now,
        );
        if k.is_multiple_of(SERVICES[ix(svc::GS_LINK)].period_us / 1_000) {
            let mut ls = LinkState::default();
            gs.monitor.fill(now, &mut ls);
            self.g.link.publish(ls, now);
        }
        if let (Some(sp), Some(at)) = (out.setpoint, self.arrive_ns()) {
            let h = self.header(0, Kind::Setpoint, self.gs_session);
            self.up.send(at, (h, sp));
        }
    }

    /// gs-link receives the feedback that arrived and publishes it.
    fn gs_link_receive(&mut self, now: u64) {
        let Some(gs) = self.st.gs_link.as_mut() else {
            return;
        };
        if let Some((h, v)) = self.down_vehicle.recv(now) {
            if let Ok(v) = gs.on_vehicle_state(
                &Received {
                    header: h,
                    body: &v,
                    rx_ns: now,
                },
                Some(0),
                now,
            ) {
                self.g.vehicle.publish_stamped(v);
            }
        }
        if let Some((h, t)) = self.down_setpoint.recv(now) {
            if let Ok(t) = gs.on_trajectory(
                &Received {
                    header: h,
                    body: &t,
                    rx_ns: now,
                },
                Some(0),
                now,
            ) {
                self.g.setpoint.publish_stamped(t);
            }
        }
        if let Some((h, s)) = self.down_supervisor.recv(now) {
            if let Ok(s) = gs.on_supervisor(
                &Received {
                    header: h,
                    body: &s,
                    rx_ns: now,
                },
                Some(0),
                now,
            ) {
                self.g.supervisor.publish_stamped(s);
            }
        }
        if let Some((h, m)) = self.down_map.recv(now) {
            if let Ok(m) = gs.on_map(
                &Received {
                    header: h,
                    body: &m,
                    rx_ns: now,
                },
                Some(0),
                now,
            ) {
                let m = *m;
                self.g.map.publish_stamped(m);
            }
        }
    }

    /// A ground end that does not run loses what arrives.
    fn gs_link_drop(&mut self, now: u64) {
        let _ = self.down_vehicle.recv(now);
        let _ = self.down_setpoint.recv(now);
        let _ = self.down_supervisor.recv(now);
        let _ = self.down_map.recv(now);
    }

    /// uav-link receives the setpoints that arrived and publishes them
    /// stamped with their arrival.
    fn uav_link_receive(&mut self, now: u64) {
        let Some(uav) = self.st.uav_link.as_mut() else {
            return;
        };
        if let Some((h, sp)) = self.up.recv(now) {
            let rx = Received {
                header: h,
                body: &sp,
                rx_ns: now,
            };
            if let Ok(sp) = uav.on_setpoint(&rx, Some(0), now) {
                self.v.joystick.publish_stamped(sp);
                self.joy_since_check.rotate_left(1);
                self.joy_since_check[3] = Some(Joy {
                    t_ns: sp.t_ns,
                    device_ok: sp.device_ok != 0,
                    in_sphere: sp.in_sphere != 0,
                    plausible: haptop_runtime::checks::joystick_setpoint_ok(&sp),
                });
            }
        }
    }

    /// uav-link's tick: the feedback and the map to send down, and its link
    /// health.
    fn uav_link_send(&mut self, now: u64, k: u64) {
        let Some(uav) = self.st.uav_link.as_mut() else {
            return;
        };
        let out = uav.step(
            &UavLinkInputs {
                vehicle_state: self.v.vehicle.aged(now),
                trajectory: self.v.setpoint.aged(now),
                supervisor: self.v.supervisor.aged(now),
                map: self.v.map.aged(now),
            },
            now,
        );
        let (vs, tr, su, map) = (
            out.vehicle_state,
            out.trajectory,
            out.supervisor,
            out.map.copied(),
        );
        if k.is_multiple_of(SERVICES[ix(svc::UAV_LINK)].period_us / 1_000) {
            let mut ls = LinkState::default();
            uav.monitor.fill(now, &mut ls);
            self.v.link.publish(ls, now);
        }
        let Some(at) = self.arrive_ns() else {
            return;
        };
        let s = self.uav_session;
        if let Some(v) = vs {
            let h = self.header(1, Kind::VehicleState, s);
            self.down_vehicle.send(at, (h, v));
        }
        if let Some(t) = tr {
            let h = self.header(2, Kind::Trajectory, s);
            self.down_setpoint.send(at, (h, t));
        }
        if let Some(x) = su {
            let h = self.header(3, Kind::Supervisor, s);
            self.down_supervisor.send(at, (h, x));
        }
        if let Some(m) = map {
            let h = self.header(4, Kind::Map, s);
            self.down_map.send(at, (h, m));
        }
    }
}
