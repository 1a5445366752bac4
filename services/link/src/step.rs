//! The decisions of both link ends as pure steps (issue 17, item 1): what
//! the vehicle end publishes of the setpoints that arrive, what the ground
//! end publishes of the feedback that arrives, what each end sends of its
//! own host's samples, and whether the peer is fresh. No I/O, no clock
//! (time comes in as `now_ns`), no allocation after `new`: the process shell
//! ([`crate::shell`]) and the in-process flight call exactly these.
//!
//! Each end ([`UavLinkState`], [`GsLinkState`]) owns its [`LinkMonitor`]
//! (heartbeats, clock sync, loss, the counters of `LinkState`) and has two
//! kinds of entry points:
//!
//! - **per message received**, given its link header, its decoded body,
//!   its arrival time and the clock offset of its sender's session (typed:
//!   [`UavLinkState::on_setpoint`], [`GsLinkState::on_vehicle_state`], …);
//!   or given its bytes ([`UavLinkState::on_wire`], [`GsLinkState::on_wire`]:
//!   decode, heartbeats to the monitor, the offset from the monitor's clock
//!   sync). Each is judged plausible (`haptop_runtime::checks`), then by the
//!   stream's [`ReplayGuard`] (replay, age under
//!   [`max_age::link`](ipc_types::max_age::link), future, sync); what passes
//!   is returned ready to publish, what does not is counted in the monitor
//!   and returned as a [`Refused`];
//! - **per 1 kHz tick** (`step`), given the newest sample of each local
//!   input with its age ([`Aged`]): what to send now (new, fresh, at most at
//!   the stream's rate) and the fault bits (`fault::LINK_STALE` while the
//!   peer is not fresh, [`LinkMonitor::peer_ok`]).
//!
//! Every time a step outputs is in the LOCAL clock of its end, and the
//! publisher keeps it (`Pub::publish_stamped`): a setpoint is stamped with
//! its arrival (the step's `now_ns`), feedback with its production time
//! mapped into the ground clock.

use crate::guard::{ReplayGuard, Verdict};
use crate::map::{decimate, expand};
use crate::monitor::{to_local, LinkMonitor};
use crate::streams::Stream;
use crate::wire::{self, Header, MapMsg};
use haptop_runtime::checks;
use ipc_types::{
    judge, max_age, Aged, JoystickSetpoint, LinkState, ObstacleMap, Stamped, SupervisorState,
    TrajectorySetpoint, VehicleState,
};

/// A message from the peer as its end received it.
#[derive(Debug, Clone, Copy)]
pub struct Received<'a, T> {
    /// Its link header: the sender's session, the stream's link sequence
    /// number, the send time in the sender's clock.
    pub header: Header,
    /// The decoded body; its times are in the sender's clock.
    pub body: &'a T,
    /// When it arrived, local clock \[ns\].
    pub rx_ns: u64,
}

/// Why a received message was not published (each is counted in the
/// monitor, hence in `LinkState`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Not decodable, not plausible, or on a stream this end does not
    /// receive (`rejected_malformed`).
    Malformed,
    /// Replayed, out of order, or older than the newest accepted
    /// (`rejected_replay`).
    Replay,
    /// Too old, from the future, or the clocks are not synced with its
    /// sender's session (`rejected_stale`).
    Stale,
}

/// Counts the guard's verdict; the accepted sample's production time in
/// the local clock.
fn counted(monitor: &mut LinkMonitor, v: Verdict, rx_ns: u64) -> Result<u64, Refused> {
    match v {
        Verdict::Accept {
            sample_local_ns, ..
        } => {
            monitor.on_accepted(rx_ns);
            Ok(sample_local_ns)
        }
        Verdict::Replay => {
            monitor.count_replay();
            Err(Refused::Replay)
        }
        Verdict::Stale => {
            monitor.count_stale();
            Err(Refused::Stale)
        }
    }
}

/// Decodes the header of a message of `stream` (counted as malformed when
/// it does not decode) and accounts it in the monitor ([`LinkMonitor::on_rx`]).
fn header_of<'b>(
    monitor: &mut LinkMonitor,
    stream: Option<Stream>,
    bytes: Option<&'b [u8]>,
    rx_ns: u64,
) -> Option<(Stream, Header, &'b [u8])> {
    let (Some(s), Some(bytes)) = (stream, bytes) else {
        monitor.count_malformed();
        return None;
    };
    match wire::decode_header_of(bytes, s.kind()) {
        Ok((h, body)) => {
            monitor.on_rx(&h, rx_ns);
            Some((s, h, body))
        }
        Err(_) => {
            monitor.count_malformed();
            None
        }
    }
}

/// A peer heartbeat (after [`header_of`]) to the monitor.
fn heartbeat(monitor: &mut LinkMonitor, h: &Header, body: &[u8], rx_ns: u64) {
    match wire::decode_heartbeat(body) {
        Ok(hb) => {
            monitor.on_heartbeat(h, &hb, rx_ns);
        }
        Err(_) => monitor.count_malformed(),
    }
}

/// The send gate of one stream of this end's own samples: a sample goes
/// when it is news (produced after the last one sent), at least
/// `min_interval_ns` after the last one sent.
#[derive(Debug, Clone, Copy)]
struct SendGate {
    min_interval_ns: u64,
    last_sent_ns: Option<u64>,
    last_sent_t_ns: u64,
}

impl SendGate {
    const fn new(min_interval_ns: u64) -> Self {
        Self {
            min_interval_ns,
            last_sent_ns: None,
            last_sent_t_ns: 0,
        }
    }

    /// The newest sample if it is news and the stream is due. (Not yet
    /// sent: a stale one is judged again at the next due tick and stays
    /// stale; a wrong clock's future stamp cannot block the samples after
    /// it.)
    fn due<'a, T: Stamped>(&self, input: Option<Aged<'a, T>>, now_ns: u64) -> Option<Aged<'a, T>> {
        let a = input?;
        let due = self
            .last_sent_ns
            .is_none_or(|l| now_ns.saturating_sub(l) >= self.min_interval_ns);
        (due && a.sample.t_ns() > self.last_sent_t_ns).then_some(a)
    }

    fn sent(&mut self, t_ns: u64, now_ns: u64) {
        self.last_sent_ns = Some(now_ns);
        self.last_sent_t_ns = t_ns;
    }
}

// ------------------------------------------------------------- vehicle

/// The local inputs of the vehicle end's tick: the newest sample of each
/// feedback topic with its age (`Sub::aged`).
#[derive(Debug, Clone, Copy, Default)]
pub struct UavLinkInputs<'a> {
    /// `VehicleState` (also the map's render centre, whatever its age).
    pub vehicle_state: Option<Aged<'a, VehicleState>>,
    /// `TrajectorySetpoint` (x_d: the map's render centre without a vehicle
    /// state).
    pub trajectory: Option<Aged<'a, TrajectorySetpoint>>,
    /// `SupervisorState`.
    pub supervisor: Option<Aged<'a, SupervisorState>>,
    /// `ObstacleMap`.
    pub map: Option<Aged<'a, ObstacleMap>>,
}

/// What the vehicle end sends down this tick (times in the vehicle clock,
/// as produced; the ground maps them), and its fault bits.
#[derive(Debug, Clone, Copy)]
pub struct UavLinkOutputs<'a> {
    /// Send on `down/vehicle_state`.
    pub vehicle_state: Option<VehicleState>,
    /// Send on `down/trajectory_setpoint`.
    pub trajectory: Option<TrajectorySetpoint>,
    /// Send on `down/supervisor_state`.
    pub supervisor: Option<SupervisorState>,
    /// Send on `down/obstacle_map`: the newest map decimated around the
    /// vehicle ([`crate::map::decimate`]).
    pub map: Option<&'a MapMsg>,
    /// `fault::LINK_STALE` while the ground is not fresh, else 0.
    pub faults: u32,
}

/// The vehicle end (`haptop-uav-link`): the setpoint guard, the feedback
/// send gates, the link monitor (see the module doc).
#[derive(Debug, Clone)]
pub struct UavLinkState {
    /// Heartbeats, clock sync, loss and the counters of `LinkState`.
    pub monitor: LinkMonitor,
    setpoint_guard: ReplayGuard,
    state_gate: SendGate,
    traj_gate: SendGate,
    sup_gate: SendGate,
    map_gate: SendGate,
    map_msg: Box<MapMsg>,
}

impl UavLinkState {
    /// The vehicle end of a process with session id `session`, sending each
    /// feedback stream at most every `feedback_interval_ns` and the map at
    /// most every `map_interval_ns` (`shell::min_interval_ns`).
    pub fn new(session: u64, feedback_interval_ns: u64, map_interval_ns: u64) -> Self {
        Self {
            monitor: LinkMonitor::new(LinkState::VEHICLE, session),
            setpoint_guard: ReplayGuard::new(max_age::link::SETPOINT_NS),
            state_gate: SendGate::new(feedback_interval_ns),
            traj_gate: SendGate::new(feedback_interval_ns),
            sup_gate: SendGate::new(feedback_interval_ns),
            map_gate: SendGate::new(map_interval_ns),
            map_msg: Box::default(),
        }
    }

    /// A setpoint that crossed the link: `rx.body` as the ground produced
    /// it (its `t_ns` in the ground clock), `offset_ns` = ground clock −
    /// vehicle clock for `rx.header.session` (`None`: not synced), judged at
    /// `now_ns` (vehicle clock).
    ///
    /// Accepted when plausible, not a replay of the guard's newest, and its
    /// send and production times mapped into the vehicle clock are at most
    /// [`max_age::link::SETPOINT_NS`] old and not in the future
    /// ([`ReplayGuard::check`]). The setpoint to publish is stamped with
    /// its ARRIVAL, `t_ns = now_ns` (the step runs as it arrives): the
    /// supervisor's link-loss age then measures the time since the last
    /// setpoint that arrived (issue 6: safe hover within 100 ms of it); its
    /// production age is the latency the monitor records.
    pub fn on_setpoint(
        &mut self,
        rx: &Received<'_, JoystickSetpoint>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<JoystickSetpoint, Refused> {
        self.monitor.on_rx(&rx.header, rx.rx_ns);
        self.setpoint(rx, offset_ns, now_ns)
    }

    /// [`on_setpoint`](Self::on_setpoint) after the monitor accounted it.
    fn setpoint(
        &mut self,
        rx: &Received<'_, JoystickSetpoint>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<JoystickSetpoint, Refused> {
        if !checks::joystick_setpoint_ok(rx.body) {
            self.monitor.count_malformed();
            return Err(Refused::Malformed);
        }
        let v = self
            .setpoint_guard
            .check(&rx.header, rx.body.t_ns, now_ns, offset_ns);
        let produced_local_ns = counted(&mut self.monitor, v, rx.rx_ns)?;
        let mut sp = *rx.body;
        sp.t_ns = now_ns;
        sp.seq = 0; // the publisher's
        self.monitor.count_setpoint();
        self.monitor
            .record_latency(now_ns, now_ns.saturating_sub(produced_local_ns));
        Ok(sp)
    }

    /// A message of `stream` (`None`: an unknown key) as bytes (`None`:
    /// oversize), received at `rx_ns`, handled at `now_ns`: heartbeats go
    /// to the monitor, setpoints through [`on_setpoint`](Self::on_setpoint)
    /// with the monitor's offset for their session; anything else is
    /// malformed. The setpoint to publish, if any.
    pub fn on_wire(
        &mut self,
        stream: Option<Stream>,
        bytes: Option<&[u8]>,
        rx_ns: u64,
        now_ns: u64,
    ) -> Option<JoystickSetpoint> {
        let (s, h, body) = header_of(&mut self.monitor, stream, bytes, rx_ns)?;
        match s {
            Stream::UpHeartbeat => {
                heartbeat(&mut self.monitor, &h, body, rx_ns);
                None
            }
            Stream::UpSetpoint => match wire::decode_setpoint(body) {
                Ok(sp) => {
                    let off = self.monitor.offset_for(h.session, now_ns);
                    let rx = Received {
                        header: h,
                        body: &sp,
                        rx_ns,
                    };
                    self.setpoint(&rx, off, now_ns).ok()
                }
                Err(_) => {
                    self.monitor.count_malformed();
                    None
                }
            },
            _ => {
                self.monitor.count_malformed();
                None
            }
        }
    }

    /// The tick at `now_ns`: which feedback to send (each the newest, sent
    /// once, at most at its stream's rate, only while at most
    /// [`max_age::link::FEEDBACK_NS`] old; the map decimated around the
    /// vehicle's x-y, else around x_d, and not sent without either) and
    /// the fault bits.
    pub fn step(&mut self, inp: &UavLinkInputs<'_>, now_ns: u64) -> UavLinkOutputs<'_> {
        fn fresh<T: Stamped>(g: &mut SendGate, a: Option<Aged<'_, T>>, now: u64) -> Option<T> {
            let a = g.due(a, now)?;
            let s = judge(Some(a), max_age::link::FEEDBACK_NS, |_| true)
                .0
                .copied()?;
            g.sent(s.t_ns(), now);
            Some(s)
        }
        let vehicle_state = fresh(&mut self.state_gate, inp.vehicle_state, now_ns);
        let trajectory = fresh(&mut self.traj_gate, inp.trajectory, now_ns);
        let supervisor = fresh(&mut self.sup_gate, inp.supervisor, now_ns);
        let mut map = None;
        if let Some(m) = self.map_gate.due(inp.map, now_ns) {
            let base = inp
                .vehicle_state
                .map(|v| [v.sample.x_m[0], v.sample.x_m[1]])
                .or_else(|| {
                    inp.trajectory
                        .map(|t| [t.sample.x_d_m[0], t.sample.x_d_m[1]])
                })
                .filter(|b| b[0].is_finite() && b[1].is_finite());
            if let (Some(base), (Some(m), _)) =
                (base, judge(Some(m), max_age::link::FEEDBACK_NS, |_| true))
            {
                decimate(m, base, &mut self.map_msg);
                self.map_gate.sent(m.t_ns, now_ns);
                map = Some(&*self.map_msg);
            }
        }
        UavLinkOutputs {
            vehicle_state,
            trajectory,
            supervisor,
            map,
            faults: self.monitor.faults(now_ns),
        }
    }
}

// -------------------------------------------------------------- ground

/// The local input of the ground end's tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct GsLinkInputs<'a> {
    /// The newest `JoystickSetpoint` with its age.
    pub setpoint: Option<Aged<'a, JoystickSetpoint>>,
}

/// What the ground end sends up this tick, and its fault bits.
#[derive(Debug, Clone, Copy)]
pub struct GsLinkOutputs {
    /// Send on `up/setpoint` (as produced, ground clock).
    pub setpoint: Option<JoystickSetpoint>,
    /// `fault::LINK_STALE` while the vehicle is not fresh, else 0.
    pub faults: u32,
}

/// Feedback to publish into the ground domain, every time in the ground
/// clock.
#[derive(Debug)]
pub enum Downlink<'a> {
    /// A `VehicleState`.
    VehicleState(VehicleState),
    /// A `TrajectorySetpoint` (`scan_t_ns` mapped too).
    Trajectory(TrajectorySetpoint),
    /// A `SupervisorState` (`mode_since_ns` mapped too).
    Supervisor(SupervisorState),
    /// An `ObstacleMap` rebuilt from the decimated one (`scan_t_ns` mapped
    /// too), held by the end.
    Map(&'a mut ObstacleMap),
}

const VEHICLE_STATE: usize = 0;
const TRAJECTORY: usize = 1;
const SUPERVISOR: usize = 2;
const MAP: usize = 3;

/// The ground end (`haptop-gs-link`): the setpoint send selection, a
/// replay guard per feedback stream, the link monitor (see the module doc).
#[derive(Debug, Clone)]
pub struct GsLinkState {
    /// Heartbeats, clock sync, loss and the counters of `LinkState`.
    pub monitor: LinkMonitor,
    guards: [ReplayGuard; 4],
    setpoint_interval_ns: u64,
    last_taken_t_ns: u64,
    pending: Option<JoystickSetpoint>,
    last_send_ns: Option<u64>,
    map_msg: Box<MapMsg>,
    map_out: Box<ObstacleMap>,
}

/// A non-zero stamp of the peer's clock in the local clock (0 = none stays 0).
fn map_stamp(t_peer: u64, offset: i64) -> u64 {
    if t_peer == 0 {
        0
    } else {
        to_local(t_peer, offset)
    }
}

impl GsLinkState {
    /// The ground end of a process with session id `session`, sending a
    /// setpoint at most every `setpoint_interval_ns`
    /// (`shell::min_interval_ns`).
    pub fn new(session: u64, setpoint_interval_ns: u64) -> Self {
        Self {
            monitor: LinkMonitor::new(LinkState::GROUND, session),
            guards: [ReplayGuard::new(max_age::link::FEEDBACK_NS); 4],
            setpoint_interval_ns,
            last_taken_t_ns: 0,
            pending: None,
            last_send_ns: None,
            map_msg: Box::default(),
            map_out: Box::new(ObstacleMap::zeroed()),
        }
    }

    /// The tick at `now_ns`: the newest setpoint becomes the one to send
    /// when it is news (produced after the last one taken), plausible and
    /// at most [`max_age::link::SETPOINT_SEND_NS`] old (an old sample from
    /// the topic's history is not news); it is sent at most every
    /// `setpoint_interval_ns` (fewer, fresher setpoints beat a queue).
    pub fn step(&mut self, inp: &GsLinkInputs<'_>, now_ns: u64) -> GsLinkOutputs {
        if let Some(a) = inp
            .setpoint
            .filter(|a| a.sample.t_ns > self.last_taken_t_ns)
        {
            if let (Some(s), _) = judge(
                Some(a),
                max_age::link::SETPOINT_SEND_NS,
                checks::joystick_setpoint_ok,
            ) {
                self.last_taken_t_ns = s.t_ns;
                self.pending = Some(*s);
            }
        }
        let due = self
            .last_send_ns
            .is_none_or(|l| now_ns.saturating_sub(l) >= self.setpoint_interval_ns);
        let setpoint = if due { self.pending.take() } else { None };
        if setpoint.is_some() {
            self.last_send_ns = Some(now_ns);
            self.monitor.count_setpoint();
        }
        GsLinkOutputs {
            setpoint,
            faults: self.monitor.faults(now_ns),
        }
    }

    /// Counts an implausible message.
    fn malformed(&mut self) -> Refused {
        self.monitor.count_malformed();
        Refused::Malformed
    }

    /// The guard of stream `i`; the production time in the ground clock
    /// and the offset, when accepted.
    fn judge_feedback(
        &mut self,
        i: usize,
        h: &Header,
        t_ns: u64,
        rx_ns: u64,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<(u64, i64), Refused> {
        let v = self.guards[i].check(h, t_ns, now_ns, offset_ns);
        let t_local = counted(&mut self.monitor, v, rx_ns)?;
        // accepted only with an offset (unsynced is `Stale`)
        Ok((t_local, offset_ns.unwrap_or(0)))
    }

    /// A `VehicleState` that crossed the link (`rx.body.t_ns` in the
    /// vehicle clock), `offset_ns` = vehicle clock − ground clock for
    /// `rx.header.session`, judged at `now_ns` (ground clock): accepted
    /// when plausible and by its stream's guard (age
    /// [`max_age::link::FEEDBACK_NS`]), returned with `t_ns` mapped into
    /// the ground clock.
    pub fn on_vehicle_state(
        &mut self,
        rx: &Received<'_, VehicleState>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<VehicleState, Refused> {
        self.monitor.on_rx(&rx.header, rx.rx_ns);
        self.vehicle_state(rx, offset_ns, now_ns)
    }

    fn vehicle_state(
        &mut self,
        rx: &Received<'_, VehicleState>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<VehicleState, Refused> {
        if !checks::vehicle_state_ok(rx.body) {
            return Err(self.malformed());
        }
        let (t, _) = self.judge_feedback(
            VEHICLE_STATE,
            &rx.header,
            rx.body.t_ns,
            rx.rx_ns,
            offset_ns,
            now_ns,
        )?;
        let mut v = *rx.body;
        v.t_ns = t;
        Ok(v)
    }

    /// A `TrajectorySetpoint`, as [`on_vehicle_state`](Self::on_vehicle_state);
    /// `scan_t_ns` is mapped too.
    pub fn on_trajectory(
        &mut self,
        rx: &Received<'_, TrajectorySetpoint>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<TrajectorySetpoint, Refused> {
        self.monitor.on_rx(&rx.header, rx.rx_ns);
        self.trajectory(rx, offset_ns, now_ns)
    }

    fn trajectory(
        &mut self,
        rx: &Received<'_, TrajectorySetpoint>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<TrajectorySetpoint, Refused> {
        if !checks::trajectory_setpoint_ok(rx.body) {
            return Err(self.malformed());
        }
        let (t, o) = self.judge_feedback(
            TRAJECTORY,
            &rx.header,
            rx.body.t_ns,
            rx.rx_ns,
            offset_ns,
            now_ns,
        )?;
        let mut s = *rx.body;
        s.t_ns = t;
        s.scan_t_ns = map_stamp(s.scan_t_ns, o);
        Ok(s)
    }

    /// A `SupervisorState`, as [`on_vehicle_state`](Self::on_vehicle_state)
    /// (the codec validated it); `mode_since_ns` is mapped too.
    pub fn on_supervisor(
        &mut self,
        rx: &Received<'_, SupervisorState>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<SupervisorState, Refused> {
        self.monitor.on_rx(&rx.header, rx.rx_ns);
        self.supervisor(rx, offset_ns, now_ns)
    }

    fn supervisor(
        &mut self,
        rx: &Received<'_, SupervisorState>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<SupervisorState, Refused> {
        let (t, o) = self.judge_feedback(
            SUPERVISOR,
            &rx.header,
            rx.body.t_ns,
            rx.rx_ns,
            offset_ns,
            now_ns,
        )?;
        let mut m = *rx.body;
        m.t_ns = t;
        m.mode_since_ns = map_stamp(m.mode_since_ns, o);
        Ok(m)
    }

    /// A decimated map, as [`on_vehicle_state`](Self::on_vehicle_state)
    /// (the codec validated it): rebuilt into the end's `ObstacleMap`
    /// ([`crate::map::expand`]) with `t_ns` and `scan_t_ns` mapped.
    pub fn on_map(
        &mut self,
        rx: &Received<'_, MapMsg>,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<&mut ObstacleMap, Refused> {
        self.monitor.on_rx(&rx.header, rx.rx_ns);
        *self.map_msg = *rx.body;
        self.map(&rx.header, rx.rx_ns, offset_ns, now_ns)
    }

    /// The map in `self.map_msg`.
    fn map(
        &mut self,
        h: &Header,
        rx_ns: u64,
        offset_ns: Option<i64>,
        now_ns: u64,
    ) -> Result<&mut ObstacleMap, Refused> {
        let t_peer = self.map_msg.t_ns;
        let (t, o) = self.judge_feedback(MAP, h, t_peer, rx_ns, offset_ns, now_ns)?;
        expand(&self.map_msg, &mut self.map_out);
        self.map_out.t_ns = t;
        self.map_out.scan_t_ns = map_stamp(self.map_out.scan_t_ns, o);
        Ok(&mut self.map_out)
    }

    /// A message of `stream` (`None`: an unknown key) as bytes (`None`:
    /// oversize), received at `rx_ns`, handled at `now_ns`: heartbeats go
    /// to the monitor, feedback through `on_vehicle_state`, … with the
    /// monitor's offset for its session; anything else is malformed. The
    /// feedback to publish, if any.
    pub fn on_wire(
        &mut self,
        stream: Option<Stream>,
        bytes: Option<&[u8]>,
        rx_ns: u64,
        now_ns: u64,
    ) -> Option<Downlink<'_>> {
        let (s, h, body) = header_of(&mut self.monitor, stream, bytes, rx_ns)?;
        let off = self.monitor.offset_for(h.session, now_ns);
        let malformed = |m: &mut LinkMonitor| {
            m.count_malformed();
            None
        };
        match s {
            Stream::DownHeartbeat => {
                heartbeat(&mut self.monitor, &h, body, rx_ns);
                None
            }
            Stream::DownVehicleState => match wire::decode_vehicle_state(body) {
                Ok(v) => {
                    let rx = Received {
                        header: h,
                        body: &v,
                        rx_ns,
                    };
                    self.vehicle_state(&rx, off, now_ns)
                        .ok()
                        .map(Downlink::VehicleState)
                }
                Err(_) => malformed(&mut self.monitor),
            },
            Stream::DownTrajectory => match wire::decode_trajectory(body) {
                Ok(t) => {
                    let rx = Received {
                        header: h,
                        body: &t,
                        rx_ns,
                    };
                    self.trajectory(&rx, off, now_ns)
                        .ok()
                        .map(Downlink::Trajectory)
                }
                Err(_) => malformed(&mut self.monitor),
            },
            Stream::DownSupervisor => match wire::decode_supervisor(body) {
                Ok(m) => {
                    let rx = Received {
                        header: h,
                        body: &m,
                        rx_ns,
                    };
                    self.supervisor(&rx, off, now_ns)
                        .ok()
                        .map(Downlink::Supervisor)
                }
                Err(_) => malformed(&mut self.monitor),
            },
            Stream::DownMap => {
                if wire::decode_map_into(body, &mut self.map_msg).is_err() {
                    return malformed(&mut self.monitor);
                }
                self.map(&h, rx_ns, off, now_ns).ok().map(Downlink::Map)
            }
            Stream::UpSetpoint | Stream::UpHeartbeat => malformed(&mut self.monitor),
        }
    }
}

#[cfg(test)]
mod tests {
    //! The policies of both ends on a fake clock: vehicle time `t`, ground
    //! time `t + OFF` (the ground's clock 5 s ahead), messages crossing
    //! with the delays each test models.
    use super::*;
    use crate::wire::{Kind, WireBuf, MAX_WIRE_BYTES};
    use ipc_types::fault;
    use ipc_types::max_age::link::{FEEDBACK_NS, PEER_NS, SETPOINT_NS, SETPOINT_SEND_NS};

    const MS: u64 = 1_000_000;
    const OFF: i64 = 5_000 * MS as i64;
    const T0: u64 = 100_000 * MS;
    const G: u64 = 0x6;
    const V: u64 = 0x7;

    fn g_clock(t_vehicle: u64) -> u64 {
        (t_vehicle as i64 + OFF) as u64
    }
    fn v_clock(t_ground: u64) -> u64 {
        (t_ground as i64 - OFF) as u64
    }

    /// A setpoint produced at ground time `t`.
    fn setpoint(k: u64, t: u64) -> JoystickSetpoint {
        JoystickSetpoint {
            t_ns: t,
            seq: k,
            x_r_m: [0.01 * k as f64, -1.0, -1.5],
            xd_r_mps: [0.1, 0.0, 0.0],
            q_m: [0.001, 0.002, 0.0],
            in_sphere: 1,
            device_ok: 1,
            _pad: [0; 6],
        }
    }
    fn header(kind: Kind, session: u64, seq: u64, send_ns: u64) -> Header {
        Header {
            kind,
            session,
            seq,
            send_ns,
        }
    }
    /// Setpoint `k` produced at vehicle time `t`, sent at once, arriving
    /// `delay` later: (the received message, its arrival time).
    fn sp_at(k: u64, t: u64, delay: u64) -> (Header, JoystickSetpoint, u64) {
        let h = header(Kind::Setpoint, G, k, g_clock(t));
        (h, setpoint(k, g_clock(t)), t + delay)
    }
    fn uav() -> UavLinkState {
        UavLinkState::new(V, 18 * MS, 45 * MS)
    }
    fn deliver(
        u: &mut UavLinkState,
        (h, sp, rx): (Header, JoystickSetpoint, u64),
    ) -> Result<JoystickSetpoint, Refused> {
        let r = Received {
            header: h,
            body: &sp,
            rx_ns: rx,
        };
        u.on_setpoint(&r, Some(OFF), rx)
    }
    fn counters(m: &LinkMonitor) -> (u64, u64, u64, u64) {
        let (_, _, replay, stale, malformed, setpoints) = m.counters();
        (replay, stale, malformed, setpoints)
    }

    fn vehicle_state(t: u64, x: [f64; 3]) -> VehicleState {
        VehicleState {
            t_ns: t,
            seq: 1,
            x_m: x,
            v_mps: [0.1, 0.0, 0.0],
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_radps: [0.0; 3],
            failsafe: 0,
            _pad: [0; 7],
        }
    }
    fn trajectory(t: u64, scan_t: u64) -> TrajectorySetpoint {
        TrajectorySetpoint {
            t_ns: t,
            seq: 1,
            scan_t_ns: scan_t,
            x_d_m: [1.0, 2.0, -1.0],
            v_d_mps: [0.0; 3],
            a_d_mps2: [0.0; 3],
            v_ob_hat_mps: [0.0; 3],
            xr_hat_m: [1.0, 2.0, -1.0],
            xr_hat_dot_mps: [0.0; 3],
            yaw_d_rad: 0.0,
            yaw_rate_d_radps: 0.0,
            mode: 0,
            input_fault: 0,
            _pad: [0; 6],
        }
    }
    fn supervisor(t: u64, since: u64) -> SupervisorState {
        SupervisorState {
            t_ns: t,
            seq: 1,
            mode: 1,
            alarm: 0,
            _pad: [0; 6],
            faults: 0,
            safe_hover_events: 0,
            mode_since_ns: since,
        }
    }
    /// A wall of 100 features along x = 2 m, stamped `t`.
    fn obstacle_map(t: u64) -> Box<ObstacleMap> {
        let mut m = Box::new(ObstacleMap::zeroed());
        m.t_ns = t;
        m.seq = 1;
        m.scan_t_ns = t - 5 * MS;
        m.n = 100;
        m.n_valid = 100;
        for (i, p) in m.xy_m[..100].iter_mut().enumerate() {
            *p = [2.0, -1.0 + 0.02 * i as f32];
        }
        m
    }

    // ------------------------------------------------------- vehicle end

    #[test]
    fn a_setpoint_is_published_stamped_with_its_arrival_and_its_latency_recorded() {
        let mut u = uav();
        let (h, sp, rx) = sp_at(1, T0, 20 * MS);
        let out = deliver(&mut u, (h, sp, rx)).unwrap();
        assert_eq!(out.t_ns, rx, "stamped with its arrival, vehicle clock");
        assert_eq!(out.seq, 0, "the publisher numbers it");
        assert_eq!(
            (out.x_r_m, out.xd_r_mps, out.q_m),
            (sp.x_r_m, sp.xd_r_mps, sp.q_m)
        );
        assert_eq!((out.in_sphere, out.device_ok), (1, 1));
        assert_eq!(counters(&u.monitor), (0, 0, 0, 1));
        // production → publication, through the offset
        assert_eq!(u.monitor.latency_percentiles(rx), (20 * MS, 20 * MS));
    }

    #[test]
    fn a_setpoint_delayed_up_to_the_limit_passes_and_a_later_one_is_stale() {
        let mut u = uav();
        assert!(deliver(&mut u, sp_at(1, T0, SETPOINT_NS)).is_ok());
        assert_eq!(
            deliver(&mut u, sp_at(2, T0 + MS, SETPOINT_NS + 1)),
            Err(Refused::Stale)
        );
        // sent late: the send time is judged too
        let (mut h, sp, _) = sp_at(3, T0 + 2 * MS, 0);
        h.send_ns = g_clock(T0 + 2 * MS - SETPOINT_NS - 1);
        let rx = T0 + 2 * MS;
        assert_eq!(deliver(&mut u, (h, sp, rx)), Err(Refused::Stale));
        assert_eq!(counters(&u.monitor), (0, 2, 0, 1));
    }

    #[test]
    fn replays_and_reordered_setpoints_are_refused_whatever_their_age() {
        let mut u = uav();
        let first = sp_at(5, T0, 10 * MS);
        assert!(deliver(&mut u, first).is_ok());
        // the same message again, at once: a replay
        let (h, sp, rx) = first;
        assert_eq!(deliver(&mut u, (h, sp, rx + MS)), Err(Refused::Replay));
        // an older one overtaken on another lane: out of order
        assert_eq!(
            deliver(&mut u, sp_at(4, T0 - MS, 12 * MS)),
            Err(Refused::Replay)
        );
        // a newer link sequence number carrying the same sample
        let (mut h6, sp6, rx6) = sp_at(6, T0 + MS, 10 * MS);
        let sp_old = JoystickSetpoint {
            t_ns: sp.t_ns,
            ..sp6
        };
        h6.seq = 6;
        assert_eq!(deliver(&mut u, (h6, sp_old, rx6)), Err(Refused::Replay));
        // and the next real one passes
        assert!(deliver(&mut u, (h6, sp6, rx6)).is_ok());
        assert_eq!(counters(&u.monitor), (3, 0, 0, 2));
    }

    #[test]
    fn future_and_unsynced_setpoints_are_stale() {
        let mut u = uav();
        // produced further ahead than the offset's error allows
        let t = T0 + crate::guard::MAPPED_FUTURE_TOLERANCE_NS + 1;
        let h = header(Kind::Setpoint, G, 1, g_clock(T0));
        assert_eq!(
            deliver(&mut u, (h, setpoint(1, g_clock(t)), T0)),
            Err(Refused::Stale)
        );
        // within the tolerance: accepted
        let t = T0 + crate::guard::MAPPED_FUTURE_TOLERANCE_NS;
        assert!(deliver(&mut u, (h, setpoint(1, g_clock(t)), T0)).is_ok());
        // not synced with the sender's session
        let (h, sp, rx) = sp_at(2, T0 + 20 * MS, MS);
        let r = Received {
            header: h,
            body: &sp,
            rx_ns: rx,
        };
        assert_eq!(u.on_setpoint(&r, None, rx), Err(Refused::Stale));
        assert_eq!(counters(&u.monitor), (0, 2, 0, 1));
    }

    #[test]
    fn an_implausible_setpoint_is_malformed_and_changes_nothing() {
        let mut u = uav();
        let (h, mut sp, rx) = sp_at(1, T0, MS);
        sp.x_r_m[1] = f64::NAN;
        assert_eq!(deliver(&mut u, (h, sp, rx)), Err(Refused::Malformed));
        sp.x_r_m[1] = 1e9;
        assert_eq!(deliver(&mut u, (h, sp, rx)), Err(Refused::Malformed));
        // the guard never saw it: seq 1 is still new
        assert!(deliver(&mut u, sp_at(1, T0, MS)).is_ok());
        assert_eq!(counters(&u.monitor), (0, 0, 2, 1));
    }

    #[test]
    fn the_ground_is_fresh_while_setpoints_arrive_and_stale_past_its_limit() {
        let mut u = uav();
        let inp = UavLinkInputs::default();
        assert_eq!(u.step(&inp, T0).faults, fault::LINK_STALE, "never heard");
        let (_, _, rx) = sp_at(1, T0, 20 * MS);
        assert!(deliver(&mut u, sp_at(1, T0, 20 * MS)).is_ok());
        assert_eq!(u.step(&inp, rx).faults, 0);
        assert_eq!(u.step(&inp, rx + PEER_NS).faults, 0);
        assert_eq!(u.step(&inp, rx + PEER_NS + 1).faults, fault::LINK_STALE);
        // a refused setpoint proves nothing
        let later = rx + 2 * PEER_NS;
        assert!(deliver(&mut u, sp_at(2, later - SETPOINT_NS - MS, SETPOINT_NS + MS)).is_err());
        assert_eq!(u.step(&inp, later).faults, fault::LINK_STALE);
    }

    /// The vehicle end and a ground monitor exchange heartbeats as bytes
    /// (3 ms each way) until the vehicle is synced; returns the vehicle
    /// time after the exchange.
    fn sync(u: &mut UavLinkState, g: &mut LinkMonitor, t: u64) -> u64 {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let d = 3 * MS;
        // ground → vehicle (nothing to echo yet), vehicle → ground, ground → vehicle
        let (h, hb) = g.next_heartbeat(g_clock(t));
        let n = wire::encode_heartbeat(&h, &hb, &mut buf);
        assert!(u
            .on_wire(Some(Stream::UpHeartbeat), Some(&buf[..n]), t + d, t + d)
            .is_none());
        let (h, hb) = u.monitor.next_heartbeat(t + 2 * d);
        let rx = g_clock(t + 3 * d);
        g.on_rx(&h, rx);
        g.on_heartbeat(&h, &hb, rx);
        let (h, hb) = g.next_heartbeat(g_clock(t + 4 * d));
        let n = wire::encode_heartbeat(&h, &hb, &mut buf);
        let now = t + 5 * d;
        assert!(u
            .on_wire(Some(Stream::UpHeartbeat), Some(&buf[..n]), now, now)
            .is_none());
        assert_eq!(u.monitor.offset_for(G, now), Some(OFF));
        now
    }

    #[test]
    fn setpoint_bytes_pass_after_the_clock_sync_and_junk_is_counted_malformed() {
        let mut u = uav();
        let mut g = LinkMonitor::new(LinkState::GROUND, G);
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        // before the sync: stale
        let h = header(Kind::Setpoint, G, 1, g_clock(T0));
        let n = wire::encode_setpoint(&h, &setpoint(1, g_clock(T0)), &mut buf);
        assert!(u
            .on_wire(Some(Stream::UpSetpoint), Some(&buf[..n]), T0 + MS, T0 + MS)
            .is_none());
        assert_eq!(counters(&u.monitor), (0, 1, 0, 0));

        let now = sync(&mut u, &mut g, T0 + 2 * MS);
        let h = header(Kind::Setpoint, G, 2, g_clock(now));
        let sp = setpoint(2, g_clock(now - MS));
        let n = wire::encode_setpoint(&h, &sp, &mut buf);
        let rx = now + 20 * MS;
        let out = u
            .on_wire(Some(Stream::UpSetpoint), Some(&buf[..n]), rx, rx + 10_000)
            .expect("a synced, fresh setpoint is published");
        assert_eq!(out.t_ns, rx + 10_000);
        assert_eq!(out.x_r_m, sp.x_r_m);
        // the same bytes again: a replay
        assert!(u
            .on_wire(Some(Stream::UpSetpoint), Some(&buf[..n]), rx + MS, rx + MS)
            .is_none());
        assert_eq!(counters(&u.monitor), (1, 1, 0, 1));
        // junk: unknown stream, oversize, truncated, a stream the vehicle
        // does not receive, a kind that does not match its stream
        let bad: [(Option<Stream>, Option<&[u8]>); 5] = [
            (None, Some(&buf[..n])),
            (Some(Stream::UpSetpoint), None),
            (Some(Stream::UpSetpoint), Some(&buf[..n - 1])),
            (Some(Stream::DownVehicleState), Some(&buf[..n])),
            (Some(Stream::UpHeartbeat), Some(&buf[..n])),
        ];
        for (s, b) in bad {
            assert!(u.on_wire(s, b, rx + MS, rx + MS).is_none());
        }
        assert_eq!(counters(&u.monitor), (1, 1, 5, 1));
    }

    #[test]
    fn feedback_is_sent_once_when_new_fresh_and_due() {
        let mut u = uav();
        let tick = |u: &mut UavLinkState, v: &VehicleState, now: u64| {
            let inp = UavLinkInputs {
                vehicle_state: Aged::at(Some(v), now),
                ..Default::default()
            };
            u.step(&inp, now).vehicle_state
        };
        // produced at 200 Hz, polled at 1 kHz, sent at most every 18 ms
        let mut sent = Vec::new();
        for ms in 0..100u64 {
            let now = T0 + ms * MS;
            let produced = T0 + (ms / 5) * 5 * MS;
            let v = vehicle_state(produced, [ms as f64 * 0.01, 0.0, -1.0]);
            if let Some(s) = tick(&mut u, &v, now) {
                assert_eq!(s.t_ns, produced, "the newest, as produced");
                sent.push(now);
            }
        }
        assert_eq!(sent.first(), Some(&T0), "the first at once");
        assert!(sent.windows(2).all(|w| w[1] - w[0] >= 18 * MS));
        assert!(sent.len() >= 5, "{sent:?}");
        // the same sample is not sent twice
        let v = vehicle_state(T0 + 200 * MS, [0.0; 3]);
        assert!(tick(&mut u, &v, T0 + 200 * MS).is_some());
        assert!(tick(&mut u, &v, T0 + 300 * MS).is_none());
        // older than its limit, or from the future: not sent
        let mut u = uav();
        let now = T0;
        let old = vehicle_state(now - FEEDBACK_NS - 1, [0.0; 3]);
        assert!(tick(&mut u, &old, now).is_none());
        let fut = vehicle_state(now + ipc_types::input::FUTURE_TOLERANCE_NS + 1, [0.0; 3]);
        assert!(tick(&mut u, &fut, now).is_none());
        // the limit itself passes, and a future stamp did not block it
        let lim = vehicle_state(now + MS - FEEDBACK_NS, [0.0; 3]);
        assert!(tick(&mut u, &lim, now + MS).is_some());
    }

    #[test]
    fn the_map_is_decimated_around_the_vehicle_else_around_x_d_and_never_without_either() {
        let mut u = uav();
        let m = obstacle_map(T0);
        let tr = trajectory(T0, 0);
        let v = vehicle_state(T0, [0.5, 0.25, -1.0]);
        // neither a vehicle state nor a trajectory: no map
        let inp = UavLinkInputs {
            map: Aged::at(Some(&*m), T0),
            ..Default::default()
        };
        assert!(u.step(&inp, T0).map.is_none());
        // a trajectory only: around x_d (the next map; this one was taken)
        let m2 = obstacle_map(T0 + 25 * MS);
        let inp = UavLinkInputs {
            map: Aged::at(Some(&*m2), T0 + 25 * MS),
            trajectory: Aged::at(Some(&tr), T0 + 25 * MS),
            ..Default::default()
        };
        let out = u.step(&inp, T0 + 25 * MS);
        let msg = out.map.expect("a map around x_d");
        assert_eq!(msg.base_xy_m, [1.0, 2.0]);
        assert_eq!(msg.t_ns, T0 + 25 * MS);
        assert!(msg.count > 0);
        // the vehicle's x-y wins, at the map's rate (45 ms here)
        let m3 = obstacle_map(T0 + 50 * MS);
        let inp = UavLinkInputs {
            map: Aged::at(Some(&*m3), T0 + 50 * MS),
            vehicle_state: Aged::at(Some(&v), T0 + 50 * MS),
            trajectory: Aged::at(Some(&tr), T0 + 50 * MS),
            ..Default::default()
        };
        assert!(u.step(&inp, T0 + 50 * MS).map.is_none(), "not due yet");
        let out = u.step(&inp, T0 + 70 * MS);
        assert_eq!(out.map.expect("due").base_xy_m, [0.5, 0.25]);
        // a stale map is not sent
        let m4 = obstacle_map(T0 + 200 * MS);
        let late = T0 + 200 * MS + FEEDBACK_NS + 1;
        let inp = UavLinkInputs {
            map: Aged::at(Some(&*m4), late),
            vehicle_state: Aged::at(Some(&v), late),
            ..Default::default()
        };
        assert!(u.step(&inp, late).map.is_none());
    }

    // -------------------------------------------------------- ground end

    fn gs() -> GsLinkState {
        GsLinkState::new(G, 4_500_000)
    }
    fn send(g: &mut GsLinkState, s: &JoystickSetpoint, now: u64) -> Option<JoystickSetpoint> {
        let inp = GsLinkInputs {
            setpoint: Aged::at(Some(s), now),
        };
        g.step(&inp, now).setpoint
    }

    #[test]
    fn the_ground_sends_the_newest_fresh_setpoint_at_most_at_its_rate() {
        let mut g = gs();
        let t = g_clock(T0);
        // the first at once
        assert_eq!(send(&mut g, &setpoint(1, t), t).map(|s| s.seq), Some(1));
        // the next ones within 4.5 ms are held, the newest replacing the
        // older, and go when due
        assert!(send(&mut g, &setpoint(2, t + MS), t + MS).is_none());
        assert!(send(&mut g, &setpoint(3, t + 2 * MS), t + 2 * MS).is_none());
        // an implausible newest does not replace the pending one
        let mut bad = setpoint(4, t + 3 * MS);
        bad.q_m[0] = f64::INFINITY;
        assert!(send(&mut g, &bad, t + 3 * MS).is_none());
        let out = send(&mut g, &bad, t + 4_500_000).expect("due");
        assert_eq!(out.seq, 3, "the newest plausible");
        assert_eq!(out.t_ns, t + 2 * MS, "as produced, ground clock");
        // the same sample is not sent again
        let s5 = setpoint(5, t + 10 * MS);
        assert!(send(&mut g, &s5, t + 10 * MS).is_some());
        assert!(send(&mut g, &s5, t + 20 * MS).is_none());
        // an old sample (the topic's history) is not news
        let mut g = gs();
        let now = t + 500 * MS;
        assert!(send(&mut g, &setpoint(1, now - SETPOINT_SEND_NS - 1), now).is_none());
        assert!(send(&mut g, &setpoint(2, now - SETPOINT_SEND_NS), now).is_some());
        let fut = setpoint(3, now + 5 * MS + ipc_types::input::FUTURE_TOLERANCE_NS + 1);
        assert!(
            send(&mut g, &fut, now + 5 * MS).is_none(),
            "from the future"
        );
        assert_eq!(counters(&g.monitor).3, 1, "setpoints sent");
    }

    /// Feedback produced at vehicle time `t`, sent at once, arriving `d`
    /// later (ground clock).
    fn fb_header(kind: Kind, seq: u64, t: u64) -> Header {
        header(kind, V, seq, t)
    }

    #[test]
    fn feedback_is_published_in_the_ground_clock() {
        let mut g = gs();
        let t = T0;
        let rx = g_clock(t + 20 * MS);
        let off = Some(-OFF); // vehicle − ground
        let v = vehicle_state(t, [1.0, 2.0, -1.0]);
        let r = Received {
            header: fb_header(Kind::VehicleState, 1, t),
            body: &v,
            rx_ns: rx,
        };
        let out = g.on_vehicle_state(&r, off, rx).unwrap();
        assert_eq!(out.t_ns, g_clock(t));
        assert_eq!(out.x_m, v.x_m);
        // scan_t_ns mapped; 0 (none) stays 0
        let tr = trajectory(t, t - 7 * MS);
        let r = Received {
            header: fb_header(Kind::Trajectory, 1, t),
            body: &tr,
            rx_ns: rx,
        };
        let out = g.on_trajectory(&r, off, rx).unwrap();
        assert_eq!((out.t_ns, out.scan_t_ns), (g_clock(t), g_clock(t - 7 * MS)));
        let tr0 = trajectory(t + MS, 0);
        let r = Received {
            header: fb_header(Kind::Trajectory, 2, t + MS),
            body: &tr0,
            rx_ns: rx,
        };
        assert_eq!(g.on_trajectory(&r, off, rx).unwrap().scan_t_ns, 0);
        // mode_since_ns mapped
        let m = supervisor(t, t - 3_000 * MS);
        let r = Received {
            header: fb_header(Kind::Supervisor, 1, t),
            body: &m,
            rx_ns: rx,
        };
        let out = g.on_supervisor(&r, off, rx).unwrap();
        assert_eq!(
            (out.t_ns, out.mode_since_ns),
            (g_clock(t), g_clock(t - 3_000 * MS))
        );
        // the map rebuilt around its base, stamps mapped
        let mut u = uav();
        let src = obstacle_map(t);
        let vs = vehicle_state(t, [0.0, 0.0, -1.0]);
        let inp = UavLinkInputs {
            map: Aged::at(Some(&*src), t),
            vehicle_state: Aged::at(Some(&vs), t),
            ..Default::default()
        };
        let msg = *u.step(&inp, t).map.unwrap();
        let r = Received {
            header: fb_header(Kind::Map, 1, t),
            body: &msg,
            rx_ns: rx,
        };
        let out = g.on_map(&r, off, rx).unwrap();
        assert_eq!((out.t_ns, out.scan_t_ns), (g_clock(t), g_clock(t - 5 * MS)));
        assert_eq!(out.n_valid, u32::from(msg.count));
        assert!((out.xy_m[0][0] - 2.0).abs() < 0.01 && (out.xy_m[0][1] + 1.0).abs() < 0.01);
        assert_eq!(counters(&g.monitor), (0, 0, 0, 0));
    }

    #[test]
    fn stale_replayed_implausible_and_unsynced_feedback_is_refused() {
        let mut g = gs();
        let t = T0;
        let off = Some(-OFF); // vehicle − ground
        let at = |v: &VehicleState, seq: u64, rx: u64| -> (Header, VehicleState, u64) {
            (fb_header(Kind::VehicleState, seq, v.t_ns), *v, rx)
        };
        let mut judge = |(h, v, rx): (Header, VehicleState, u64), off| {
            let r = Received {
                header: h,
                body: &v,
                rx_ns: rx,
            };
            g.on_vehicle_state(&r, off, rx).map(|_| ())
        };
        let v = vehicle_state(t, [0.0; 3]);
        assert_eq!(judge(at(&v, 1, g_clock(t + FEEDBACK_NS)), off), Ok(()));
        assert_eq!(
            judge(at(&v, 1, g_clock(t + FEEDBACK_NS)), off),
            Err(Refused::Replay)
        );
        let v2 = vehicle_state(t + MS, [0.0; 3]);
        assert_eq!(
            judge(at(&v2, 2, g_clock(t + MS + FEEDBACK_NS + 1)), off),
            Err(Refused::Stale)
        );
        assert_eq!(
            judge(at(&v2, 2, g_clock(t + 2 * MS)), None),
            Err(Refused::Stale)
        );
        let mut bad = v2;
        bad.q_wxyz = [0.0; 4];
        assert_eq!(
            judge(at(&bad, 2, g_clock(t + 2 * MS)), off),
            Err(Refused::Malformed)
        );
        assert_eq!(judge(at(&v2, 2, g_clock(t + 2 * MS)), off), Ok(()));
        // each stream has its own guard: seq 1 of the trajectory is new
        let tr = trajectory(t, 0);
        let r = Received {
            header: fb_header(Kind::Trajectory, 1, t),
            body: &tr,
            rx_ns: g_clock(t + 3 * MS),
        };
        assert!(g.on_trajectory(&r, off, g_clock(t + 3 * MS)).is_ok());
        assert_eq!(counters(&g.monitor), (1, 2, 1, 0));
    }

    #[test]
    fn the_ground_end_decodes_feedback_bytes_and_refuses_what_it_does_not_receive() {
        let mut g = gs();
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        // the ground syncs from a vehicle monitor
        let mut vm = LinkMonitor::new(LinkState::VEHICLE, V);
        let d = 2 * MS;
        let t = T0;
        let (h, hb) = vm.next_heartbeat(t);
        let n = wire::encode_heartbeat(&h, &hb, &mut buf);
        let rx = g_clock(t + d);
        assert!(g
            .on_wire(Some(Stream::DownHeartbeat), Some(&buf[..n]), rx, rx)
            .is_none());
        let (h, hb) = g.monitor.next_heartbeat(g_clock(t + 2 * d));
        vm.on_rx(&h, t + 3 * d);
        vm.on_heartbeat(&h, &hb, t + 3 * d);
        let (h, hb) = vm.next_heartbeat(t + 4 * d);
        let n = wire::encode_heartbeat(&h, &hb, &mut buf);
        let rx = g_clock(t + 5 * d);
        assert!(g
            .on_wire(Some(Stream::DownHeartbeat), Some(&buf[..n]), rx, rx)
            .is_none());
        assert_eq!(g.monitor.offset_for(V, rx), Some(-OFF));

        let now = t + 6 * d;
        let v = vehicle_state(now, [0.0; 3]);
        let n = wire::encode_vehicle_state(&fb_header(Kind::VehicleState, 1, now), &v, &mut buf);
        let rx = g_clock(now + 20 * MS);
        match g.on_wire(Some(Stream::DownVehicleState), Some(&buf[..n]), rx, rx) {
            Some(Downlink::VehicleState(out)) => assert_eq!(out.t_ns, g_clock(now)),
            other => panic!("{other:?}"),
        }
        // a setpoint (the ground's own direction) is malformed here
        let n = wire::encode_setpoint(
            &header(Kind::Setpoint, V, 1, now),
            &setpoint(1, now),
            &mut buf,
        );
        assert!(g
            .on_wire(Some(Stream::UpSetpoint), Some(&buf[..n]), rx, rx)
            .is_none());
        assert_eq!(counters(&g.monitor), (0, 0, 1, 0));
        assert_eq!(
            g.step(&GsLinkInputs::default(), rx).faults,
            0,
            "the vehicle is fresh"
        );
        assert_eq!(
            g.step(&GsLinkInputs::default(), rx + PEER_NS + 1).faults,
            fault::LINK_STALE
        );
    }

    #[test]
    fn over_a_modelled_link_the_vehicle_publishes_each_setpoint_at_its_arrival() {
        // ground haptic loop at 1 kHz → gs-link (200 Hz) → 20 ms (28 ms) →
        // uav-link, as the in-process flight composes them; then the link
        // is cut
        let mut g = gs();
        let mut u = uav();
        let mut in_flight: Vec<(u64, Header, JoystickSetpoint)> = Vec::new();
        let mut published: Vec<JoystickSetpoint> = Vec::new();
        let mut seq = 0;
        let mut sent_before_cut = 0u64;
        let cut = T0 + 500 * MS;
        for ms in 0..700u64 {
            let now_v = T0 + ms * MS;
            let now_g = g_clock(now_v);
            let s = setpoint(ms + 1, now_g);
            if let Some(out) = send(&mut g, &s, now_g) {
                seq += 1;
                let h = header(Kind::Setpoint, G, seq, now_g);
                // every tenth held 8 ms more: overtaken by the next one
                let delay = 20 * MS + if seq % 10 == 0 { 8 * MS } else { 0 };
                if now_v < cut {
                    in_flight.push((now_v + delay, h, out));
                    sent_before_cut += 1;
                }
            }
            in_flight.sort_by_key(|m| m.0);
            while in_flight.first().is_some_and(|m| m.0 <= now_v) {
                let (rx, h, body) = in_flight.remove(0);
                let r = Received {
                    header: h,
                    body: &body,
                    rx_ns: rx,
                };
                if let Ok(p) = u.on_setpoint(&r, Some(OFF), now_v) {
                    assert!(p.t_ns == now_v && v_clock(body.t_ns) < p.t_ns);
                    published.push(p);
                }
            }
            let f = u.step(&UavLinkInputs::default(), now_v).faults;
            let last = published.last().map(|p| p.t_ns).unwrap_or(0);
            let expect_stale = last == 0 || now_v > last + PEER_NS;
            assert_eq!(f == fault::LINK_STALE, expect_stale, "at {ms} ms");
        }
        // 200 Hz for 500 ms; each overtaken one refused as out of order
        // (but the last, which nothing overtook)
        assert_eq!(sent_before_cut, 100);
        assert!(published.windows(2).all(|w| w[0].x_r_m[0] < w[1].x_r_m[0]));
        let (replay, stale, malformed, n) = counters(&u.monitor);
        assert_eq!((replay, stale, malformed), (9, 0, 0));
        assert_eq!(n as usize, published.len());
        assert_eq!(published.len(), 91);
    }
}
