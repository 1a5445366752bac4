//! `haptop-sim`: the simulated world as its own process.
//!
//! It runs the same [`sim::flight::World`] as the in-process flight (vehicle
//! physics, LL autopilot, laser, haptic device and hand) at 1 kHz in real
//! time, and talks to the flight software only through iceoryx2 samples:
//!
//! - publishes `DeviceState` (ground domain), `VehicleState` (1 kHz) and
//!   `LaserScan` (40 Hz) (vehicle domain);
//! - takes `DeviceCommand` (the haptic force) and `AttitudeCommand` (the
//!   position controller's target, fed to the emulated autopilot);
//! - records the flight software's published outputs next to the world's
//!   ground truth, and writes the same summary.json / timeseries.csv /
//!   plot.svg as the in-process flight when the scenario ends.
//!
//! The scenario clock starts once the flight software is producing (fresh
//! joystick setpoint, trajectory setpoint and attitude command); until then
//! the world is frozen and the autopilot holds its hover.
//!
//! # Devices on pseudo-terminals (issue 4)
//!
//! With `--laser-link PATH` the world serves an emulated Hokuyo UTM-30LN
//! ([`sim::hokuyo::Emulator`], SCIP 2.0) on a pty symlinked at PATH instead of
//! publishing `LaserScan`: its ranges are the world's laser model ray-cast at
//! the live vehicle pose, and the scenario's `[[laser_faults]]` are injected
//! into it at their flight times. `haptop-laser --device PATH` publishes the
//! scans.
//!
//! With `--autopilot-link PATH [--mavlink-key FILE]` the world serves the
//! MAVLink 2 autopilot ([`sim::mav_autopilot::MavAutopilot`]) on a pty
//! instead of publishing `VehicleState` and taking `AttitudeCommand`: the
//! emulator flies the *world's* vehicle and LL autopilot (one physics), and
//! `haptop-controller --autopilot PATH` closes the loop over MAVLink.
//!
//! Each 1 ms tick both devices are served without blocking: pty bytes in →
//! emulator → replies out. At the end, `devices.json` in the out dir records
//! each injected laser fault (host CLOCK_MONOTONIC onset and end \[ns\]),
//! every `LaserScan` the driver published (arrival, acquisition stamp, seq,
//! sensor time) and every change of the avoidance's `laser_ok`, so the
//! detection and recovery times can be measured from the topics.
//!
//! # End-to-end latency (issue 8, docs/latency.md)
//!
//! Every flight also writes `latency.json`: for each laser scan, from its
//! host acquisition stamp (`LaserScan::t_ns`) to the first
//! `SET_ATTITUDE_TARGET` reflecting it written to the serial port
//! (`AttitudeCommand::written_ns` of the first written command whose
//! `scan_t_ns` is new), p50/p99/max over the flight, with the hops in
//! between (scan arrival as the world sees it, the first `ObstacleVelocity`
//! and the first `TrajectorySetpoint` carrying the scan's stamp). Without the
//! autopilot on a pty there is no serial port: the command's publication is
//! the end point, and the report says so. The tracker ([`e2e::E2e`]) is
//! preallocated; the 1 kHz tick does not allocate for it.
//!
//! # Injected faults (issue 17, `[[faults]]`)
//!
//! The world injects the faults of the devices it emulates, at their `t_s`
//! of the scenario clock ([`WorldFaults`]):
//!
//! - `laser_checksum`: the emulated Hokuyo corrupts one line's checksum in
//!   every scan reply for `duration_s` (needs the laser on its pty: refused
//!   otherwise); `laser_silent`: the Hokuyo stalls (on the pty), or the
//!   world publishes no `LaserScan` (direct hand-over), for `duration_s`;
//! - `joystick_unplug`: the haptic device is gone for `duration_s`: no
//!   `DeviceState`, and its motors apply no force;
//! - `autopilot_silent`: the autopilot streams no state for `duration_s`
//!   (no ATTITUDE_QUATERNION / LOCAL_POSITION_NED on its pty, or no
//!   `VehicleState` in the direct hand-over); it keeps flying, taking
//!   targets and sending its HEARTBEAT.
//!
//! `kill`, `stop` and `link_loss` act on processes and on the link: the
//! supervisor injects them. So that it can, the world writes
//! `scenario_clock.json` (`t0_ns`: CLOCK_MONOTONIC of scenario time 0) as
//! soon as its scenario clock starts; at the end, `world_faults.json` holds
//! every fault with the figures of its window of the recorded rows
//! (`fault_checks::figures`) and, for its own, when each was injected and
//! ended.

use haptop_runtime::{ipc, now_ns, IpcNode, Pub, RtSettings, ServiceLoop, Sub};
use ipc_types::*;
use sim::flight::{quat, FlightParams, World, DT_S};
use sim::hokuyo::{Emulator, EmulatorParams, LaserFault, ScheduledLaserFault};
use sim::mav_autopilot::{MavAutopilot, MavAutopilotParams};
use sim::report::{Recorder, Row, Summary};
use sim::scenario::Scenario;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

// The fault judge shared with the supervisor and the in-process flight.
use sim::fault_checks;

/// How long the flight software may take to come up \[s\].
const STARTUP_TIMEOUT_S: f64 = 60.0;

const STARTUP_FRESH_NS: u64 = 100_000_000;

struct Args {
    scenario: String,
    out: PathBuf,
    vehicle_domain: String,
    ground_domain: String,
    quiet: bool,
    laser_link: Option<PathBuf>,
    autopilot_link: Option<PathBuf>,
    mavlink_key: Option<PathBuf>,
}

fn usage() -> String {
    "usage: haptop-sim --scenario NAME|FILE --out DIR [--vehicle-domain PREFIX] [--ground-domain PREFIX] [--quiet] [--laser-link PATH] [--autopilot-link PATH [--mavlink-key FILE]]".into()
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        scenario: String::new(),
        out: PathBuf::from("out"),
        vehicle_domain: DEFAULT_VEHICLE_PREFIX.into(),
        ground_domain: DEFAULT_GROUND_PREFIX.into(),
        quiet: false,
        laser_link: None,
        autopilot_link: None,
        mavlink_key: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || {
            it.next()
                .ok_or_else(|| format!("{k} needs a value; {}", usage()))
        };
        match k.as_str() {
            "--scenario" => a.scenario = val()?,
            "--out" => a.out = PathBuf::from(val()?),
            "--vehicle-domain" => a.vehicle_domain = val()?,
            "--ground-domain" => a.ground_domain = val()?,
            "--quiet" => a.quiet = true,
            "--laser-link" => a.laser_link = Some(PathBuf::from(val()?)),
            "--autopilot-link" => a.autopilot_link = Some(PathBuf::from(val()?)),
            "--mavlink-key" => a.mavlink_key = Some(PathBuf::from(val()?)),
            "-h" | "--help" => return Err(usage()),
            _ => return Err(format!("unknown argument {k:?}; {}", usage())),
        }
    }
    if a.scenario.is_empty() {
        return Err(format!("--scenario is required; {}", usage()));
    }
    if a.mavlink_key.is_some() && a.autopilot_link.is_none() {
        return Err(format!("--mavlink-key needs --autopilot-link; {}", usage()));
    }
    Ok(a)
}

/// Every port the world uses.
struct Ports {
    device_state: Pub<DeviceState>,
    /// `None` when the autopilot is on a pty (the controller publishes it).
    vehicle_state: Option<Pub<VehicleState>>,
    /// `None` when the laser is on a pty (the driver publishes it).
    laser: Option<Pub<LaserScan>>,
    /// Notified after each of those scans, as the driver does
    /// (`ipc_types::LASER_SCAN_READY`).
    laser_ready: Option<haptop_runtime::WakeNotifier>,
    /// The driver's scans, recorded when the laser is on a pty.
    laser_in: Option<Sub<LaserScan>>,
    device_cmd: Sub<DeviceCommand>,
    attitude: Sub<AttitudeCommand>,
    setpoint: Sub<JoystickSetpoint>,
    haptic: Sub<HapticState>,
    trajectory: Sub<TrajectorySetpoint>,
    obstacle: Sub<ObstacleVelocity>,
}

impl Ports {
    fn open(v: &IpcNode, g: &IpcNode, laser_pty: bool, ap_pty: bool) -> Result<Ports, ipc::Error> {
        Ok(Ports {
            device_state: Pub::new(g)?,
            vehicle_state: if ap_pty { None } else { Some(Pub::new(v)?) },
            laser: if laser_pty { None } else { Some(Pub::new(v)?) },
            laser_ready: if laser_pty {
                None
            } else {
                Some(haptop_runtime::WakeNotifier::new(v, &LASER_SCAN_READY)?)
            },
            laser_in: if laser_pty { Some(Sub::new(v)?) } else { None },
            device_cmd: Sub::new(g)?,
            attitude: Sub::new(v)?,
            setpoint: Sub::new(g)?,
            haptic: Sub::new(g)?,
            trajectory: Sub::new(v)?,
            obstacle: Sub::new(v)?,
        })
    }

    /// Polls every input; the three streams that carry a scan's provenance
    /// go sample by sample through the latency tracker (`record`: while the
    /// scenario clock runs).
    fn poll(&mut self, lat: &mut e2e::E2e, record: bool) {
        // A failed receive is counted inside Sub; the last good sample stays.
        let _ = self.device_cmd.poll();
        let _ = self.obstacle.poll_each(|o| lat.obstacle(o));
        let _ = self.trajectory.poll_each(|s| lat.setpoint(s));
        let _ = self.attitude.poll_each(|a| lat.command(a, record));
        let _ = self.setpoint.poll();
        let _ = self.haptic.poll();
    }
}

/// One recorded instant: ground truth plus the latest published outputs.
fn row(t_s: f64, w: &World, p: &Ports) -> Row {
    let s = &w.vehicle.state;
    let q = quat(s.q_wxyz);
    let eta = q * nalgebra::Vector3::z();
    let sp = p.setpoint.latest().copied().unwrap_or_default();
    let tr = p.trajectory.latest().copied().unwrap_or_default();
    let hs = p.haptic.latest().copied().unwrap_or_default();
    let ob = p.obstacle.latest().copied().unwrap_or_default();
    let at = p.attitude.latest().copied();
    let eta_err_deg = at
        .map(|a| {
            eta.dot(&haptop_core::v3(a.eta_d))
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
        .unwrap_or(0.0);
    Row {
        t_s,
        x: s.x_m,
        v: s.v_mps,
        yaw: haptop_core::yaw_of(&q),
        x_d: tr.x_d_m,
        v_d: tr.v_d_mps,
        a_d: tr.a_d_mps2,
        yaw_d: tr.yaw_d_rad,
        x_r: sp.x_r_m,
        xd_r: sp.xd_r_mps,
        v_ob_hat: tr.v_ob_hat_mps,
        v_ob: ob.v_ob_mps,
        eta_err_deg,
        f_ob: hs.f_ob_n,
        f_err: hs.f_err_n,
        f_mem: hs.f_mem_n,
        force: hs.force_n,
        q_m: w.joystick.q_m,
        clearance_m: w.scenario.world.clearance_m([s.x_m[0], s.x_m[1]], t_s),
        sp_clearance_m: w
            .scenario
            .world
            .clearance_m([tr.x_d_m[0], tr.x_d_m[1]], t_s),
        mode: tr.mode,
        hold: ob.hold_translation,
    }
}

use sim::software::LiveScan;

/// What the sensor's USB side buffers while nobody reads \[bytes\].
const LASER_MAX_PENDING: usize = 16 * 1024;
/// Records kept for devices.json (preallocated; more are counted, not kept).
const MAX_RECORDS: usize = 64 * 1024;

/// One injected laser fault, host CLOCK_MONOTONIC times \[ns\].
#[derive(Clone, Copy)]
struct FaultEvent {
    fault: ScheduledLaserFault,
    onset_ns: u64,
    end_ns: u64,
}

/// One `LaserScan` the driver published, as the world received it.
#[derive(Clone, Copy)]
struct ScanRec {
    rx_ns: u64,
    t_ns: u64,
    seq: u64,
    sensor_t_ms: u64,
}

/// The emulated UTM-30LN on its pty.
struct LaserDev {
    link: PathBuf,
    emu: Emulator<LiveScan>,
    /// The emulated sensor's motor speed (one scan per revolution) \[rpm\].
    scan_rpm: u32,
    pty: Option<laser::pty::Pty>,
    pending: VecDeque<u8>,
    buf: [u8; 1024],
    schedule: Vec<ScheduledLaserFault>,
    next_fault: usize,
    events: Vec<FaultEvent>,
    scans: Vec<ScanRec>,
    ok_changes: Vec<(u64, u8)>,
    last_ok: Option<u8>,
    records_dropped: u64,
    bytes_dropped: u64,
    plugs: u64,
}

impl LaserDev {
    fn new(link: &Path, w: &World) -> Result<Self, String> {
        let source = LiveScan {
            world: w.scenario.world.clone(),
            model: w.laser.clone(),
            x_m: w.vehicle.state.x_m,
            q_wxyz: w.vehicle.state.q_wxyz,
            t_s: 0.0,
        };
        let params = EmulatorParams::default();
        let mut d = LaserDev {
            link: link.to_path_buf(),
            scan_rpm: params.scan_rpm,
            emu: Emulator::new(params, source),
            pty: None,
            pending: VecDeque::with_capacity(4 * LASER_MAX_PENDING),
            buf: [0; 1024],
            schedule: w.scenario.laser_faults.clone(),
            next_fault: 0,
            events: Vec::with_capacity(w.scenario.laser_faults.len()),
            scans: Vec::with_capacity(MAX_RECORDS),
            ok_changes: Vec::with_capacity(MAX_RECORDS),
            last_ok: None,
            records_dropped: 0,
            bytes_dropped: 0,
            plugs: 0,
        };
        d.plug()
            .map_err(|e| format!("laser pty at {}: {e}", link.display()))?;
        Ok(d)
    }

    fn plug(&mut self) -> std::io::Result<()> {
        let mut p = laser::pty::Pty::open()?;
        p.link(&self.link)?;
        self.pty = Some(p);
        self.plugs += 1;
        Ok(())
    }

    /// Injects the faults due at flight time `t_s`.
    fn inject_due(&mut self, t_s: f64, now: u64) {
        while let Some(f) = self.schedule.get(self.next_fault).copied() {
            if f.at_s > t_s + 1e-9 {
                break;
            }
            self.next_fault += 1;
            self.emu.inject(f.fault, now);
            let dur = match f.fault {
                LaserFault::Stall { duration_s } | LaserFault::Unplug { duration_s } => {
                    (duration_s * 1e9) as u64
                }
                _ => 0,
            };
            if self.events.len() < self.events.capacity() {
                self.events.push(FaultEvent {
                    fault: f,
                    onset_ns: now,
                    end_ns: now + dur,
                });
            }
        }
    }

    /// One non-blocking exchange at host time `now`. Errors of the pty
    /// count as an unplugged line (recreated at the next tick).
    fn serve(&mut self, now: u64, x_m: [f64; 3], q_wxyz: [f64; 4], t_s: f64) {
        let s = self.emu.source_mut();
        s.x_m = x_m;
        s.q_wxyz = q_wxyz;
        s.t_s = t_s;
        if !self.emu.link_up(now) {
            if self.pty.take().is_some() {
                self.pending.clear();
                let _ = std::fs::remove_file(&self.link);
            }
            let _ = self.emu.poll(now);
            return;
        }
        if self.pty.is_none() && self.plug().is_err() {
            let _ = self.emu.poll(now);
            return;
        }
        let Some(p) = self.pty.as_mut() else {
            return;
        };
        let n = match p.read(&mut self.buf, 0) {
            Ok(n) => n,
            Err(_) => {
                self.pty = None;
                return;
            }
        };
        if n > 0 {
            let r = self.emu.input(&self.buf[..n], now);
            self.pending.extend(r.iter().copied());
        }
        let r = self.emu.poll(now);
        self.pending.extend(r.iter().copied());
        if self.pending.len() > LASER_MAX_PENDING {
            self.bytes_dropped += self.pending.len() as u64;
            self.pending.clear();
        }
        while !self.pending.is_empty() {
            let (a, _) = self.pending.as_slices();
            match p.write(a) {
                Ok(0) => break,
                Ok(w) => {
                    self.pending.drain(..w);
                }
                Err(_) => {
                    self.pty = None;
                    break;
                }
            }
        }
    }

    /// Records the driver's scans (also their arrival, for the latency
    /// tracker) and the avoidance's laser_ok.
    fn record(
        &mut self,
        now: u64,
        laser_in: &mut Sub<LaserScan>,
        ob: Option<&ObstacleVelocity>,
        lat: &mut e2e::E2e,
    ) {
        let (scans, dropped) = (&mut self.scans, &mut self.records_dropped);
        let seen_ns = now_ns();
        let _ = laser_in.poll_each(|s| {
            // the driver's own receipt stamp; without it, when this 1 kHz
            // poll saw the scan (an upper bound)
            let rx_ns = if s.rx_delay_us != 0 {
                s.t_ns + u64::from(s.rx_delay_us) * 1_000
            } else {
                seen_ns
            };
            lat.scan_arrived(s.t_ns, rx_ns);
            if scans.len() < scans.capacity() {
                scans.push(ScanRec {
                    rx_ns: now,
                    t_ns: s.t_ns,
                    seq: s.seq,
                    sensor_t_ms: s.sensor_t_ms,
                });
            } else {
                *dropped += 1;
            }
        });
        if let Some(o) = ob {
            if self.last_ok != Some(o.laser_ok) {
                self.last_ok = Some(o.laser_ok);
                if self.ok_changes.len() < self.ok_changes.capacity() {
                    self.ok_changes.push((o.t_ns, o.laser_ok));
                } else {
                    self.records_dropped += 1;
                }
            }
        }
    }

    fn report(&self) -> serde_json::Value {
        let st = self.emu.stats();
        serde_json::json!({
            "link": self.link.display().to_string(),
            "scan_period_ns": 25_000_000u64,
            "faults": self.events.iter().map(|e| serde_json::json!({
                "at_s": e.fault.at_s,
                "fault": serde_json::to_value(e.fault.fault).unwrap_or_default(),
                "onset_ns": e.onset_ns,
                "end_ns": e.end_ns,
            })).collect::<Vec<_>>(),
            "scans": self.scans.iter().map(|s| [s.rx_ns, s.t_ns, s.seq, s.sensor_t_ms]).collect::<Vec<_>>(),
            "scans_columns": ["rx_ns", "t_ns", "seq", "sensor_t_ms"],
            "laser_ok_changes": self.ok_changes.iter().map(|c| [c.0, u64::from(c.1)]).collect::<Vec<_>>(),
            "records_dropped": self.records_dropped,
            "bytes_dropped": self.bytes_dropped,
            "plugs": self.plugs,
            "emulator": {
                "commands": st.commands,
                "error_replies": st.error_replies,
                "scans": st.scans,
                "scans_corrupted": st.scans_corrupted,
                "scans_lost": st.scans_lost,
                "faults": st.faults,
            },
        })
    }
}

impl Drop for LaserDev {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

/// The emulated MAVLink autopilot on its pty, flying the world's vehicle.
struct AutopilotDev {
    link: PathBuf,
    pty: mavlink_link::pty::Pty,
    mav: MavAutopilot,
    buf: [u8; 1024],
    /// Ticks since the emulator booted (its `time_boot_ms` clock).
    boot_ticks: u64,
    discarded_bytes: u64,
}

impl AutopilotDev {
    fn new(link: &Path, key: Option<&Path>, w: &World, p: &FlightParams) -> Result<Self, String> {
        let key = match key {
            Some(k) => Some(mavlink_link::key::load_key(k).map_err(|e| e.to_string())?),
            None => None,
        };
        let mav = MavAutopilot::new(
            MavAutopilotParams::default(),
            p.vehicle,
            p.autopilot,
            w.vehicle.state.x_m,
            w.scenario.vehicle.yaw_deg.to_radians(),
            key,
            mavlink_link::key::signing_base_10us(0),
        )?;
        let pty = mavlink_link::pty::Pty::open_linked(link)
            .map_err(|e| format!("autopilot pty at {}: {e}", link.display()))?;
        Ok(Self {
            link: link.to_path_buf(),
            pty,
            mav,
            buf: [0; 1024],
            boot_ticks: 0,
            discarded_bytes: 0,
        })
    }

    fn boot_s(&self) -> f64 {
        self.boot_ticks as f64 * DT_S
    }

    /// Reads what the companion wrote (targets reach the world's autopilot).
    fn receive(&mut self, w: &mut World) {
        let t = self.boot_s();
        let Self { pty, mav, buf, .. } = self;
        mav.with_physics(&mut w.vehicle, &mut w.autopilot, |m| loop {
            match pty.read(buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => m.receive(t, &buf[..n]),
            }
        });
    }

    /// One base step of the world's LL autopilot and vehicle (flying), or
    /// only the boot clock and the state stream (frozen).
    fn step(&mut self, w: &mut World, flying: bool, wind_mps: [f64; 3]) {
        let t = self.boot_s();
        self.mav
            .with_physics(&mut w.vehicle, &mut w.autopilot, |m| {
                if flying {
                    m.step(t, DT_S, wind_mps);
                } else {
                    m.stream_at(t + DT_S);
                }
            });
        self.boot_ticks += 1;
    }

    fn send(&mut self) {
        while !self.mav.outbox().is_empty() {
            match self.pty.write(self.mav.outbox()) {
                Ok(n) if n > 0 => self.mav.consume_outbox(n),
                Ok(_) => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    // Nobody reads the line: drop what is queued, like a UART.
                    self.discarded_bytes += self.mav.outbox().len() as u64;
                    self.pty.discard_unread();
                    self.mav.clear_outbox();
                }
            }
        }
    }

    fn report(&self) -> serde_json::Value {
        let rx = self.mav.rx_counters();
        let c = self.mav.counters();
        serde_json::json!({
            "link": self.link.display().to_string(),
            "targets_accepted": c.targets_accepted,
            "targets_rejected": c.targets_rejected,
            "timesync_answered": c.timesync_answered,
            "companion_heartbeats": c.heartbeats,
            "rx": format!("{rx:?}"),
            "tx_dropped": self.mav.tx_dropped(),
            "discarded_bytes": self.discarded_bytes,
            "boot_s": self.boot_s(),
        })
    }
}

impl Drop for AutopilotDev {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

/// The world's devices on pseudo-terminals (none: the direct iceoryx2 path).
#[derive(Default)]
struct Devices {
    laser: Option<LaserDev>,
    autopilot: Option<AutopilotDev>,
}

/// A scenario fault of a device the world emulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DeviceFault {
    LaserChecksum,
    LaserSilent,
    JoystickUnplug,
    AutopilotSilent,
}

impl DeviceFault {
    fn of(kind: &str) -> Option<Self> {
        Some(match kind {
            "laser_checksum" => Self::LaserChecksum,
            "laser_silent" => Self::LaserSilent,
            "joystick_unplug" => Self::JoystickUnplug,
            "autopilot_silent" => Self::AutopilotSilent,
            _ => return None,
        })
    }
}

/// One device fault of the scenario and when it acted (host
/// CLOCK_MONOTONIC \[ns\]; 0 = not yet).
#[derive(Debug, Clone, Copy)]
struct WorldFault {
    /// Index in the scenario's `faults`.
    index: usize,
    fault: DeviceFault,
    /// Scenario time it starts and ends \[s\].
    t_s: f64,
    end_s: f64,
    injected_ns: u64,
    ended_ns: u64,
}

/// What the active device faults silence this tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Silenced {
    /// No `DeviceState`, no force on the end effector.
    joystick: bool,
    /// No `VehicleState` (direct hand-over; on the pty the emulator itself
    /// stops its stream).
    vehicle_state: bool,
    /// No `LaserScan` (direct hand-over; on the pty the Hokuyo stalls).
    laser: bool,
}

/// The scenario's device faults, injected at their scenario times
/// (preallocated: the tick does not allocate).
struct WorldFaults {
    list: Vec<WorldFault>,
}

impl WorldFaults {
    /// The device faults of `s`; refuses one this world cannot inject
    /// (`laser_checksum` without the laser on a pty: no SCIP frames).
    fn new(s: &Scenario, laser_pty: bool) -> Result<Self, String> {
        let mut list = Vec::with_capacity(s.faults.len());
        for (index, f) in s.faults.iter().enumerate() {
            let Some(fault) = DeviceFault::of(&f.kind) else {
                continue; // kill, stop, link_loss: the supervisor's
            };
            if fault == DeviceFault::LaserChecksum && !laser_pty {
                return Err(f
                    .refuse(
                        "the laser is not on a serial line (direct hand-over, HAPTOP_DIRECT_DEVICES): there are no SCIP frames to corrupt",
                    )
                    .to_string());
            }
            list.push(WorldFault {
                index,
                fault,
                t_s: f.t_s,
                end_s: f.t_s + f.duration_s,
                injected_ns: 0,
                ended_ns: 0,
            });
        }
        Ok(Self { list })
    }

    /// Starts and ends the faults due at scenario time `t_s` (the tick woken
    /// at `now`) and says what they silence. No allocation.
    fn update(&mut self, t_s: f64, now: u64, dev: &mut Devices) -> Silenced {
        let mut off = Silenced::default();
        for f in self.list.iter_mut() {
            if f.injected_ns == 0 && t_s + 1e-9 >= f.t_s {
                f.injected_ns = now.max(1);
                let dur = f.end_s - f.t_s;
                match f.fault {
                    DeviceFault::LaserChecksum | DeviceFault::LaserSilent => {
                        if let Some(l) = dev.laser.as_mut() {
                            let kind = if f.fault == DeviceFault::LaserChecksum {
                                "laser_checksum"
                            } else {
                                "laser_silent"
                            };
                            if let Some(lf) = LaserFault::of_scenario(kind, dur, l.scan_rpm) {
                                l.emu.inject(lf, now);
                            }
                        }
                    }
                    DeviceFault::AutopilotSilent => {
                        if let Some(ap) = dev.autopilot.as_mut() {
                            ap.mav.set_state_silent(true);
                        }
                    }
                    DeviceFault::JoystickUnplug => {}
                }
            }
            if f.injected_ns == 0 || f.ended_ns != 0 {
                continue;
            }
            if t_s + 1e-9 >= f.end_s {
                f.ended_ns = now.max(1);
                if f.fault == DeviceFault::AutopilotSilent {
                    if let Some(ap) = dev.autopilot.as_mut() {
                        ap.mav.set_state_silent(false);
                    }
                }
                continue;
            }
            match f.fault {
                DeviceFault::JoystickUnplug => off.joystick = true,
                DeviceFault::AutopilotSilent => off.vehicle_state = dev.autopilot.is_none(),
                DeviceFault::LaserSilent => off.laser = dev.laser.is_none(),
                DeviceFault::LaserChecksum => {}
            }
        }
        off
    }
}

/// `world_faults.json`: the scenario clock's origin and every fault of the
/// scenario with the figures of its window of the recorded rows; for the
/// world's own, when each was injected and ended.
fn world_faults_report(
    s: &Scenario,
    t0_ns: Option<u64>,
    faults: &WorldFaults,
    rows: &[Row],
    dev: &Devices,
) -> serde_json::Value {
    let flight_s = rows.len() as f64 * DT_S;
    let ns = |v: u64| (v != 0).then_some(v);
    let list: Vec<serde_json::Value> = s
        .faults
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let w = fault_checks::window_s(f.t_s, f.duration_s, flight_s);
            let fig = fault_checks::figures(
                rows.iter().map(|r| (r.t_s, r.x, r.x_d, r.clearance_m)),
                w,
            );
            let mine = faults.list.iter().find(|wf| wf.index == i);
            let note = match mine.map(|m| m.fault) {
                Some(DeviceFault::LaserChecksum) => {
                    "the emulated Hokuyo corrupts one line's checksum in every scan reply"
                }
                Some(DeviceFault::LaserSilent) if dev.laser.is_some() => {
                    "the emulated Hokuyo stalls (no output, input ignored)"
                }
                Some(DeviceFault::LaserSilent) => "the world publishes no LaserScan",
                Some(DeviceFault::JoystickUnplug) => {
                    "the emulated haptic device publishes no DeviceState and applies no force"
                }
                Some(DeviceFault::AutopilotSilent) if dev.autopilot.is_some() => {
                    "the emulated autopilot streams no ATTITUDE_QUATERNION / LOCAL_POSITION_NED (it keeps flying and sending HEARTBEAT)"
                }
                Some(DeviceFault::AutopilotSilent) => "the world publishes no VehicleState",
                None => "",
            };
            serde_json::json!({
                "index": i,
                "kind": f.kind,
                "target": f.target,
                "at": f.at,
                "t_s": f.t_s,
                "duration_s": f.duration_s,
                "by": if mine.is_some() { "world" } else { "supervisor" },
                "injected_ns": mine.and_then(|m| ns(m.injected_ns)),
                "ended_ns": mine.and_then(|m| ns(m.ended_ns)),
                "note": note,
                "figures": fig,
            })
        })
        .collect();
    serde_json::json!({
        "t0_ns": t0_ns,
        "flight_s": flight_s,
        "autopilot_states_suppressed": dev.autopilot.as_ref().map(|a| a.mav.states_suppressed()),
        "faults": list,
    })
}

/// Writes `text` to `path` through a temporary file (a reader never sees
/// half of it).
fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// Where the world announces its scenario clock for the supervisor.
const CLOCK_FILE: &str = "scenario_clock.json";
/// The world's fault report.
const FAULTS_FILE: &str = "world_faults.json";

/// The world process's state between ticks.
struct SimProc {
    world: World,
    ports: Ports,
    rec: Recorder,
    scan: LaserScan,
    n_steps: u64,
    last_att_seq: u64,
    flying: bool,
    start_ns: u64,
    failure: Option<String>,
    dev: Devices,
    lat: e2e::E2e,
    faults: WorldFaults,
    /// CLOCK_MONOTONIC of scenario time 0 (the first flying tick's wake).
    t0_ns: Option<u64>,
}

impl SimProc {
    fn done(&self) -> bool {
        self.rec.rows.len() as u64 >= self.n_steps
    }

    /// One 1 ms tick. No allocation once flying (the recorder was reserved).
    fn tick(&mut self, wake_ns: u64) -> haptop_runtime::CycleResult {
        let p = &mut self.ports;
        let recording = self.flying && (self.rec.rows.len() as u64) < self.n_steps;
        p.poll(&mut self.lat, recording);
        if let (Some(l), Some(li)) = (self.dev.laser.as_mut(), p.laser_in.as_mut()) {
            // at the tick's start: the scans' arrival is seen as early as
            // the 1 kHz poll can
            l.record(wake_ns, li, p.obstacle.latest(), &mut self.lat);
        }
        if let Some(ap) = self.dev.autopilot.as_mut() {
            ap.receive(&mut self.world);
        }
        if !self.flying {
            let fresh = p.setpoint.fresh(wake_ns, STARTUP_FRESH_NS).is_some()
                && p.trajectory.fresh(wake_ns, STARTUP_FRESH_NS).is_some()
                && p.attitude.fresh(wake_ns, STARTUP_FRESH_NS).is_some();
            if fresh {
                self.flying = true;
                self.t0_ns = Some(wake_ns);
                eprintln!(
                    "haptop-sim: flight software is up; flying {}",
                    self.world.scenario.name
                );
            } else if wake_ns.saturating_sub(self.start_ns) as f64 * 1e-9 > STARTUP_TIMEOUT_S {
                self.failure = Some(format!(
                    "the flight software did not come up within {STARTUP_TIMEOUT_S} s (seen: joystick setpoint {}, trajectory {}, attitude {})",
                    p.setpoint.latest().is_some(),
                    p.trajectory.latest().is_some(),
                    p.attitude.latest().is_some()
                ));
            }
        }
        let done = self.rec.rows.len() as u64 >= self.n_steps;
        let mut off = Silenced::default();
        if self.flying && !done {
            off = self.faults.update(self.world.t_s(), wake_ns, &mut self.dev);
            let w = &mut self.world;
            if self.dev.autopilot.is_none() {
                if let Some(a) = p.attitude.latest() {
                    if a.seq != self.last_att_seq {
                        self.last_att_seq = a.seq;
                        w.set_attitude_target(a.q_d_wxyz, a.thrust_n);
                    }
                }
            }
            // an unplugged device applies no force
            let force = p
                .device_cmd
                .fresh(wake_ns, ipc_types::max_age::device::COMMAND_NS)
                .filter(|_| !off.joystick)
                .map(|c| c.force_n)
                .unwrap_or([0.0; 3]);
            let t = w.t_s();
            if let Some(laser) = p.laser.as_mut() {
                if w.scan_due() {
                    w.take_scan();
                    let n = self.scan.n_ranges as usize;
                    self.scan.ranges_mm[..n].copy_from_slice(&w.scan_mm[..n]);
                    self.scan.sensor_t_ms = (t * 1000.0).round() as u64;
                    self.scan.t_ns = 0;
                    if !off.laser && laser.publish(&mut self.scan).is_ok() {
                        if let Some(r) = p.laser_ready.as_mut() {
                            r.notify();
                        }
                        // the direct hand-over: acquired = published
                        self.lat.scan_arrived(self.scan.t_ns, self.scan.t_ns);
                    }
                }
            }
            if let Some(l) = self.dev.laser.as_mut() {
                l.inject_due(t, wake_ns);
            }
            self.rec.push(row(t, w, p));
            match self.dev.autopilot.as_mut() {
                None => w.advance(force),
                Some(ap) => {
                    // World::advance with the LL autopilot and the vehicle
                    // stepped by the MAVLink emulator (the same objects).
                    let hand = w.scenario.hand_target_at(t);
                    w.joystick.step(force, hand, DT_S);
                    let wind = w.scenario.wind_at(t);
                    ap.step(w, true, wind);
                    w.step += 1;
                }
            }
        } else if let Some(ap) = self.dev.autopilot.as_mut() {
            ap.step(&mut self.world, false, [0.0; 3]);
        }
        if let Some(ap) = self.dev.autopilot.as_mut() {
            ap.send();
        }
        if let Some(l) = self.dev.laser.as_mut() {
            let s = &self.world.vehicle.state;
            l.serve(wake_ns, s.x_m, s.q_wxyz, self.world.t_s());
        }
        if let Some(vp) = p.vehicle_state.as_mut().filter(|_| !off.vehicle_state) {
            let mut vs = self.world.vehicle_sample();
            let _ = vp.publish(&mut vs);
        }
        if !off.joystick {
            let mut ds = DeviceState {
                q_m: self.world.joystick.q_m,
                qd_m_mps: self.world.joystick.qd_m,
                ..DeviceState::zeroed()
            };
            let _ = p.device_state.publish(&mut ds);
        }
        haptop_runtime::CycleResult::OK
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("haptop-sim: {e}");
            return ExitCode::from(2);
        }
    };
    match run(args) {
        Ok(pass) => {
            if pass {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("haptop-sim: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> Result<bool, String> {
    let scenario = Scenario::load(&args.scenario).map_err(|e| e.to_string())?;
    let params = FlightParams::default();
    let cp = sim::check_params(&params);
    let world = World::new(scenario, &params);
    // refused before anything starts: file:line:col of the fault
    let faults = WorldFaults::new(&world.scenario, args.laser_link.is_some())?;
    if !world.scenario.laser_faults.is_empty() && args.laser_link.is_none() {
        eprintln!(
            "haptop-sim: warning: the scenario's laser_faults need --laser-link (the laser on a pty); not injected"
        );
    }
    let mut dev = Devices::default();
    if let Some(l) = &args.laser_link {
        dev.laser = Some(LaserDev::new(l, &world)?);
    }
    if let Some(l) = &args.autopilot_link {
        dev.autopilot = Some(AutopilotDev::new(
            l,
            args.mavlink_key.as_deref(),
            &world,
            &params,
        )?);
    }
    let vnode =
        haptop_runtime::open_node("sim", &args.vehicle_domain).map_err(|e| e.to_string())?;
    let gnode = haptop_runtime::open_node("sim", &args.ground_domain).map_err(|e| e.to_string())?;
    let ports = Ports::open(&vnode, &gnode, dev.laser.is_some(), dev.autopilot.is_some())
        .map_err(|e| e.to_string())?;
    let spec = &SERVICES[svc::SIM as usize];
    let mut lp =
        ServiceLoop::new(spec, &vnode, &RtSettings::from_spec(spec)).map_err(|e| e.to_string())?;

    let n_steps = (world.scenario.duration_s / DT_S).round() as u64;
    let mut rec = Recorder::default();
    rec.rows.reserve(n_steps as usize + 16);
    let scan = LaserScan {
        angle_min_rad: world.laser.params().angle_min_rad,
        angle_increment_rad: world.laser.params().angle_increment_rad,
        n_ranges: world.laser.params().n_beams.min(MAX_BEAMS) as u32,
        ..LaserScan::zeroed()
    };
    // a stale report must not pass for this flight's
    for f in [e2e::FILE, CLOCK_FILE, FAULTS_FILE] {
        let _ = std::fs::remove_file(args.out.join(f));
    }
    // 40 Hz scans over the flight, with room for a faster scanner
    let lat = e2e::E2e::new(
        (world.scenario.duration_s * 80.0) as usize + 64,
        dev.autopilot.is_none(),
    );
    let mut st = SimProc {
        world,
        ports,
        rec,
        scan,
        n_steps,
        last_att_seq: 0,
        flying: false,
        start_ns: now_ns(),
        failure: None,
        dev,
        lat,
        faults,
        t0_ns: None,
    };
    let mut next_progress_s = 0.0;
    let mut clock_written = false;
    while !haptop_runtime::shutdown_requested() && st.failure.is_none() && !st.done() {
        // The loop replays skipped deadlines, so the world keeps real time.
        lp.cycle(&mut |w| st.tick(w));
        if let (Some(t0), false) = (st.t0_ns, clock_written) {
            // between ticks, once: the supervisor injects kill, stop and
            // link_loss on this clock
            clock_written = true;
            let j = serde_json::json!({"t0_ns": t0, "scenario": st.world.scenario.name});
            let path = args.out.join(CLOCK_FILE);
            if let Err(e) = write_atomic(&path, &(j.to_string() + "\n")) {
                eprintln!("haptop-sim: writing {}: {e}", path.display());
            }
        }
        let t = st.rec.rows.len() as f64 * DT_S;
        if !args.quiet && st.flying && t >= next_progress_s {
            eprintln!("haptop-sim: t = {t:5.1} / {:.1} s", n_steps as f64 * DT_S);
            next_progress_s += 1.0;
        }
    }
    let SimProc {
        world,
        rec,
        failure,
        dev,
        lat,
        faults,
        t0_ns,
        ..
    } = st;
    // the scenario is over: tell the supervisor before the (long) writing of
    // the outputs, during which the devices are silent on purpose
    lp.publish_final_health(now_ns());
    drop(lp);
    if dev.laser.is_some() || dev.autopilot.is_some() {
        let j = serde_json::json!({
            "laser": dev.laser.as_ref().map(|l| l.report()),
            "autopilot": dev.autopilot.as_ref().map(|a| a.report()),
        });
        let path = args.out.join("devices.json");
        let text = serde_json::to_string_pretty(&j).unwrap_or_default() + "\n";
        if let Err(e) = std::fs::create_dir_all(&args.out).and_then(|_| std::fs::write(&path, text))
        {
            eprintln!("haptop-sim: writing {}: {e}", path.display());
        }
    }
    if !world.scenario.faults.is_empty() {
        let j = world_faults_report(&world.scenario, t0_ns, &faults, &rec.rows, &dev);
        let path = args.out.join(FAULTS_FILE);
        let text = serde_json::to_string_pretty(&j).unwrap_or_default() + "\n";
        if let Err(e) = std::fs::create_dir_all(&args.out).and_then(|_| write_atomic(&path, &text))
        {
            eprintln!("haptop-sim: writing {}: {e}", path.display());
        }
    }
    drop(dev);
    if failure.is_none() {
        let r = lat.report();
        eprintln!("haptop-sim: {}", e2e::summary_line(&r));
        let path = args.out.join(e2e::FILE);
        let text = serde_json::to_string_pretty(&r).unwrap_or_default() + "\n";
        if let Err(e) = std::fs::create_dir_all(&args.out).and_then(|_| std::fs::write(&path, text))
        {
            eprintln!("haptop-sim: writing {}: {e}", path.display());
        }
    }
    if let Some(f) = failure {
        return Err(f);
    }
    if (rec.rows.len() as u64) < n_steps {
        return Err(format!(
            "stopped after {:.1} of {:.1} s",
            rec.rows.len() as f64 * DT_S,
            n_steps as f64 * DT_S
        ));
    }
    let summary = Summary::compute(&world.scenario, "multi-process", &rec.rows, &cp);
    sim::report::write_outputs(&args.out, &world.scenario, &summary, &rec.rows, &cp)
        .map_err(|e| format!("writing {}: {e}", args.out.display()))?;
    Ok(summary.pass)
}

/// The scan → SET_ATTITUDE_TARGET latency (issue 8, "End to end").
///
/// Each hop's producer copies the provenance stamp of its input: avoidance
/// puts the scan's `t_ns` in `ObstacleVelocity::scan_t_ns`, trajectory copies
/// it into `TrajectorySetpoint::scan_t_ns`, the controller into
/// `AttitudeCommand::scan_t_ns` and stamps `written_ns` after the serial
/// write. The world sees every sample of the three streams (`poll_each`)
/// and keeps, per stream, the first sample that carried each new stamp; the
/// first command with a new stamp closes the scan's record. Everything is
/// preallocated: no allocation per sample.
mod e2e {
    use ipc_types::{AttitudeCommand, ObstacleVelocity, TrajectorySetpoint, SERVICES};

    /// The report's file name in the out dir.
    pub const FILE: &str = "latency.json";
    /// Scans remembered per stream (a scan's chain takes ≲ 2 scan periods).
    const RING: usize = 32;

    /// The target of issue 8: one controller period + 1 ms \[ns\].
    pub fn target_ns() -> u64 {
        let c = &SERVICES[ipc_types::svc::CONTROLLER as usize];
        c.period_us * 1_000 + 1_000_000
    }

    /// For each new provenance stamp of one stream, when it first appeared.
    #[derive(Clone, Copy)]
    pub struct FirstSeen {
        ring: [(u64, u64); RING],
        next: usize,
        newest: u64,
    }

    impl FirstSeen {
        pub const fn new() -> Self {
            Self {
                ring: [(0, 0); RING],
                next: 0,
                newest: 0,
            }
        }

        /// A sample stamped `scan` at `t`; only a stamp newer than every
        /// earlier one is a first appearance.
        #[inline]
        pub fn see(&mut self, scan: u64, t: u64) {
            if scan != 0 && scan > self.newest {
                self.newest = scan;
                self.ring[self.next] = (scan, t);
                self.next = (self.next + 1) % RING;
            }
        }

        /// When `scan` first appeared (0: not seen, or forgotten).
        #[inline]
        pub fn get(&self, scan: u64) -> u64 {
            self.ring
                .iter()
                .find(|e| e.0 == scan)
                .map(|e| e.1)
                .unwrap_or(0)
        }
    }

    /// One scan's way to the autopilot \[ns, CLOCK_MONOTONIC; 0 = unknown\].
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
    pub struct Record {
        /// Acquisition (`LaserScan::t_ns`, step 0 of the sweep).
        pub scan_t_ns: u64,
        /// When the world saw the scan on iceoryx2 (≤ 1 tick after the
        /// driver published it; = `scan_t_ns` in the direct hand-over).
        pub arrival_ns: u64,
        /// First `ObstacleVelocity` carrying it (its `t_ns`).
        pub avoidance_ns: u64,
        /// First `TrajectorySetpoint` carrying it (its `t_ns`).
        pub setpoint_ns: u64,
        /// The command's publication (`AttitudeCommand::t_ns`).
        pub command_ns: u64,
        /// End point: `written_ns`, or `command_ns` without a serial port.
        pub end_ns: u64,
    }

    pub struct E2e {
        /// No serial port: the command's publication is the end point.
        direct: bool,
        arrival: FirstSeen,
        avoidance: FirstSeen,
        setpoint: FirstSeen,
        last_cmd_seq: u64,
        newest_cmd_scan: u64,
        /// A scan whose first command was not written yet.
        pending: u64,
        pending_late: bool,
        records: Vec<Record>,
        /// Scans whose first command may have been lost (a gap in the
        /// command's `seq`: the subscriber buffer overflowed).
        hidden: u64,
        /// Scans whose first command was not written but a later one was.
        late_written: u64,
        /// Scans no command of which was written before a newer scan's.
        never_written: u64,
        /// Records beyond the preallocated capacity.
        dropped: u64,
        /// Commands seen.
        commands: u64,
    }

    impl E2e {
        pub fn new(capacity: usize, direct: bool) -> Self {
            Self {
                direct,
                arrival: FirstSeen::new(),
                avoidance: FirstSeen::new(),
                setpoint: FirstSeen::new(),
                last_cmd_seq: 0,
                newest_cmd_scan: 0,
                pending: 0,
                pending_late: false,
                records: Vec::with_capacity(capacity),
                hidden: 0,
                late_written: 0,
                never_written: 0,
                dropped: 0,
                commands: 0,
            }
        }

        #[cfg(test)]
        pub fn records(&self) -> &[Record] {
            &self.records
        }

        #[inline]
        pub fn scan_arrived(&mut self, scan_t_ns: u64, rx_ns: u64) {
            self.arrival.see(scan_t_ns, rx_ns);
        }

        #[inline]
        pub fn obstacle(&mut self, o: &ObstacleVelocity) {
            self.avoidance.see(o.scan_t_ns, o.t_ns);
        }

        #[inline]
        pub fn setpoint(&mut self, s: &TrajectorySetpoint) {
            self.setpoint.see(s.scan_t_ns, s.t_ns);
        }

        /// One command, in arrival order. `record`: keep the result (the
        /// scenario clock runs); otherwise only follow the stream.
        pub fn command(&mut self, c: &AttitudeCommand, record: bool) {
            self.commands += 1;
            let gap = self.last_cmd_seq != 0 && c.seq != self.last_cmd_seq + 1;
            self.last_cmd_seq = c.seq;
            let scan = c.scan_t_ns;
            if scan == 0 {
                return;
            }
            if scan > self.newest_cmd_scan {
                // the first command reflecting a new scan
                self.newest_cmd_scan = scan;
                if self.pending != 0 && record {
                    self.never_written += 1;
                }
                self.pending = 0;
                if gap {
                    // the first one may have been in the gap: no honest record
                    if record {
                        self.hidden += 1;
                    }
                    return;
                }
                self.pending = scan;
                self.pending_late = false;
            }
            if self.pending != scan {
                return;
            }
            let end_ns = if c.written_ns != 0 {
                c.written_ns
            } else if self.direct {
                c.t_ns
            } else {
                // not written (port full, link lost): the first written
                // command reflecting this scan closes it
                self.pending_late = true;
                return;
            };
            self.pending = 0;
            if !record {
                return;
            }
            if self.pending_late {
                self.late_written += 1;
            }
            let avoidance_ns = self.avoidance.get(scan);
            // seen at the world's 1 kHz poll, so possibly after avoidance
            // used it: capped by that use (causality)
            let mut arrival_ns = self.arrival.get(scan);
            if avoidance_ns != 0 && arrival_ns > avoidance_ns {
                arrival_ns = avoidance_ns;
            }
            let r = Record {
                scan_t_ns: scan,
                arrival_ns,
                avoidance_ns,
                setpoint_ns: self.setpoint.get(scan),
                command_ns: c.t_ns,
                end_ns,
            };
            if self.records.len() < self.records.capacity() {
                self.records.push(r);
            } else {
                self.dropped += 1;
            }
        }

        /// The flight's figures (after the loop: allocates).
        pub fn report(&self) -> serde_json::Value {
            let hop = |f: fn(&Record) -> (u64, u64)| {
                stats(
                    self.records
                        .iter()
                        .map(f)
                        .filter(|(a, b)| *a != 0 && *b != 0)
                        .map(|(a, b)| b as i64 - a as i64)
                        .collect(),
                )
            };
            // Judged from the host's receipt of the scan: what software
            // can act on. From the acquisition stamp, the sensor's own sweep
            // and output latency (~19-21 ms on a UTM-30LN) come first.
            let total = hop(|r| (r.arrival_ns, r.end_ns));
            let acquisition = hop(|r| (r.scan_t_ns, r.end_ns));
            let target = target_ns();
            let p99 = total["p99_ns"].as_i64();
            serde_json::json!({
                "what": "laser scan received by the host (LaserScan.t_ns + rx_delay_us, the driver's receipt of its last byte) -> the first SET_ATTITUDE_TARGET reflecting it written to the serial port",
                "from_acquisition": acquisition,
                "from_acquisition_note": "the same end point from the scan's acquisition stamp (LaserScan.t_ns, step 0 of the sweep): adds the sensor's sweep and output latency",
                "end_point": if self.direct {
                    "AttitudeCommand publication (direct iceoryx2 hand-over: no serial port)"
                } else {
                    "serial write (AttitudeCommand.written_ns)"
                },
                "target_ns": target,
                "target": "p99 <= one controller period + 1 ms",
                "pass": p99.map(|p| p <= target as i64),
                "count": total["count"],
                "p50_ns": total["p50_ns"],
                "p99_ns": total["p99_ns"],
                "max_ns": total["max_ns"],
                "min_ns": total["min_ns"],
                "mean_ns": total["mean_ns"],
                "hops": {
                    "acquisition_to_avoidance": hop(|r| (r.scan_t_ns, r.avoidance_ns)),
                    "acquisition_to_arrival": hop(|r| (r.scan_t_ns, r.arrival_ns)),
                    "arrival_to_avoidance": hop(|r| (r.arrival_ns, r.avoidance_ns)),
                    "avoidance_to_setpoint": hop(|r| (r.avoidance_ns, r.setpoint_ns)),
                    "setpoint_to_end": hop(|r| (r.setpoint_ns, r.end_ns)),
                    "arrival_to_end": hop(|r| (r.arrival_ns, r.end_ns)),
                },
                "hops_note": "arrival = the driver's receipt of the scan (LaserScan.t_ns + rx_delay_us; without rx_delay_us: when the world's 1 kHz poll saw the LaserScan, capped by the first avoidance output using it); avoidance/setpoint = t_ns of the first ObstacleVelocity/TrajectorySetpoint carrying the scan's stamp; end = written_ns (the serial write; the command is published right after it, at command_ns)",
                "commands_seen": self.commands,
                "skipped": {
                    "hidden_by_seq_gap": self.hidden,
                    "never_written": self.never_written,
                    "records_dropped": self.dropped,
                },
                "late_written": self.late_written,
                "records_columns": ["scan_t_ns", "arrival_ns", "avoidance_ns", "setpoint_ns", "command_ns", "end_ns"],
                "records": self.records.iter().map(|r| [r.scan_t_ns, r.arrival_ns, r.avoidance_ns, r.setpoint_ns, r.command_ns, r.end_ns]).collect::<Vec<_>>(),
            })
        }
    }

    /// count, min, mean, p50, p99 (nearest rank), max of `v` \[ns\].
    pub fn stats(mut v: Vec<i64>) -> serde_json::Value {
        if v.is_empty() {
            return serde_json::json!({"count": 0, "min_ns": null, "mean_ns": null, "p50_ns": null, "p99_ns": null, "max_ns": null});
        }
        v.sort_unstable();
        let n = v.len();
        let rank = |p: f64| v[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        let mean = v.iter().map(|x| *x as f64).sum::<f64>() / n as f64;
        serde_json::json!({
            "count": n,
            "min_ns": v[0],
            "mean_ns": mean.round() as i64,
            "p50_ns": rank(0.50),
            "p99_ns": rank(0.99),
            "max_ns": v[n - 1],
        })
    }

    /// One line for the log and the printed summary.
    pub fn summary_line(r: &serde_json::Value) -> String {
        let ms = |k: &str| {
            r[k].as_i64()
                .map(|v| format!("{:.2}", v as f64 * 1e-6))
                .unwrap_or_else(|| "-".into())
        };
        let acq = |k: &str| {
            r["from_acquisition"][k]
                .as_i64()
                .map(|v| format!("{:.2}", v as f64 * 1e-6))
                .unwrap_or_else(|| "-".into())
        };
        format!(
            "scan received -> SET_ATTITUDE_TARGET ({}): n {} p50 {} ms p99 {} ms max {} ms (target p99 <= {:.1} ms: {}); from acquisition p50 {} ms p99 {} ms",
            if r["end_point"].as_str().unwrap_or("").starts_with("serial") {
                "serial write"
            } else {
                "publication, no serial"
            },
            r["count"],
            ms("p50_ns"),
            ms("p99_ns"),
            ms("max_ns"),
            r["target_ns"].as_u64().unwrap_or(0) as f64 * 1e-6,
            match r["pass"].as_bool() {
                Some(true) => "met",
                Some(false) => "MISSED",
                None => "no data",
            },
            acq("p50_ns"),
            acq("p99_ns"),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::e2e::*;
    use ipc_types::{AttitudeCommand, ObstacleVelocity, TrajectorySetpoint};

    fn cmd(seq: u64, scan: u64, t: u64, written: u64) -> AttitudeCommand {
        AttitudeCommand {
            seq,
            t_ns: t,
            scan_t_ns: scan,
            written_ns: written,
            ..AttitudeCommand::zeroed()
        }
    }

    #[test]
    fn the_first_written_command_with_a_new_scan_closes_it_with_every_hop() {
        let mut e = E2e::new(8, false);
        let ms = 1_000_000u64;
        let s1 = 100 * ms;
        e.scan_arrived(s1, s1 + 20 * ms);
        e.obstacle(&ObstacleVelocity {
            t_ns: s1 + 24 * ms,
            scan_t_ns: s1,
            ..Default::default()
        });
        // a later avoidance output of the same scan is not its first
        e.obstacle(&ObstacleVelocity {
            t_ns: s1 + 34 * ms,
            scan_t_ns: s1,
            ..Default::default()
        });
        e.setpoint(&TrajectorySetpoint {
            t_ns: s1 + 26 * ms,
            scan_t_ns: s1,
            ..Default::default()
        });
        e.command(&cmd(1, 0, s1, 0), true); // before any scan
        e.command(&cmd(2, s1, s1 + 28 * ms, s1 + 28 * ms - 10_000), true);
        e.command(&cmd(3, s1, s1 + 33 * ms, s1 + 33 * ms), true); // not first
        assert_eq!(
            e.records(),
            &[Record {
                scan_t_ns: s1,
                arrival_ns: s1 + 20 * ms,
                avoidance_ns: s1 + 24 * ms,
                setpoint_ns: s1 + 26 * ms,
                command_ns: s1 + 28 * ms,
                end_ns: s1 + 28 * ms - 10_000,
            }]
        );
        // not written first: the next written one closes it (counted late)
        let s2 = s1 + 25 * ms;
        e.command(&cmd(4, s2, s2 + 30 * ms, 0), true);
        e.command(&cmd(5, s2, s2 + 35 * ms, s2 + 35 * ms), true);
        assert_eq!(e.records()[1].end_ns, s2 + 35 * ms);
        // a gap in seq before a new scan: its first command may be lost
        let s3 = s2 + 25 * ms;
        e.command(&cmd(8, s3, s3 + 30 * ms, s3 + 30 * ms), true);
        assert_eq!(e.records().len(), 2);
        // an older stamp again (a held setpoint) is not a new scan
        e.command(&cmd(9, s2, s3 + 35 * ms, s3 + 35 * ms), true);
        assert_eq!(e.records().len(), 2);
        let r = e.report();
        // judged from the receipt: only s1's arrival is known (7.99 ms)
        assert_eq!(r["count"], 1);
        assert_eq!(r["max_ns"], (8 * ms - 10_000) as i64);
        // from the acquisition stamp: both scans, the later one 35 ms
        assert_eq!(r["from_acquisition"]["count"], 2);
        assert_eq!(r["from_acquisition"]["max_ns"], 35 * ms as i64);
        assert_eq!(r["late_written"], 1);
        assert_eq!(r["skipped"]["hidden_by_seq_gap"], 1);
        assert_eq!(r["hops"]["arrival_to_avoidance"]["count"], 1);
        assert_eq!(r["hops"]["arrival_to_avoidance"]["p50_ns"], 4 * ms as i64);
        assert_eq!(r["pass"], false);
        assert!(summary_line(&r).contains("MISSED"), "{}", summary_line(&r));
    }

    #[test]
    fn without_a_serial_port_the_publication_is_the_end_point() {
        let mut e = E2e::new(1, true);
        e.command(&cmd(1, 10, 15, 0), true);
        assert_eq!(e.records()[0].end_ns, 15);
        // full: counted, not kept (no allocation in the loop)
        e.command(&cmd(2, 20, 25, 0), true);
        assert_eq!(e.records().len(), 1);
        assert_eq!(e.report()["skipped"]["records_dropped"], 1);
        // outside the scenario clock: followed, not recorded
        let mut e = E2e::new(4, true);
        e.command(&cmd(1, 10, 15, 0), false);
        e.command(&cmd(2, 10, 20, 0), true);
        assert!(e.records().is_empty());
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let s = stats((1..=100).collect());
        assert_eq!(
            (s["p50_ns"].as_i64(), s["p99_ns"].as_i64()),
            (Some(50), Some(99))
        );
        assert_eq!(s["max_ns"], 100);
        assert_eq!(stats(vec![])["count"], 0);
    }
}

#[cfg(test)]
mod fault_tests {
    //! The world's device faults: what each silences and when, on the
    //! emulated devices' ptys and in the direct hand-over, without
    //! allocating in the tick.

    use super::*;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};

    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    const FAULTS: &str = concat!(
        "\n[[faults]]\nt_s = 1.0\nkind = \"joystick_unplug\"\ntarget = \"joystick\"\nduration_s = 0.5\n",
        "\n[[faults]]\nt_s = 2.0\nkind = \"autopilot_silent\"\ntarget = \"autopilot\"\nduration_s = 0.5\n",
        "\n[[faults]]\nt_s = 3.0\nkind = \"laser_silent\"\ntarget = \"laser\"\nduration_s = 0.5\n",
        "\n[[faults]]\nt_s = 4.0\nkind = \"laser_checksum\"\ntarget = \"laser\"\nduration_s = 0.5\n",
        "\n[[faults]]\nt_s = 5.0\nkind = \"kill\"\ntarget = \"avoidance\"\n",
    );

    fn scenario() -> Scenario {
        let wall = Scenario::builtin_text("wall").unwrap();
        Scenario::from_toml_str(&format!("{wall}{FAULTS}"), "t.toml").unwrap()
    }

    /// 6 s of ticks at 1 kHz: per tick, what is silenced.
    fn run(faults: &mut WorldFaults, dev: &mut Devices) -> Vec<Silenced> {
        let mut out = Vec::with_capacity(6000);
        let n = count_allocations(|| {
            for k in 0..6000u64 {
                let t = k as f64 * DT_S;
                let off = faults.update(t, 1_000_000_000 + k * 1_000_000, dev);
                out.push(off);
            }
        });
        assert_eq!(n, 0, "the device faults allocated in the tick");
        out
    }

    fn spans(out: &[Silenced], f: impl Fn(&Silenced) -> bool) -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = Vec::new();
        for (k, o) in out.iter().enumerate() {
            let t = k as f64 * DT_S;
            if f(o) {
                match v.last_mut() {
                    Some(s) if (t - s.1 - DT_S).abs() < 1e-9 => s.1 = t,
                    _ => v.push((t, t)),
                }
            }
        }
        v
    }

    #[test]
    fn direct_hand_over_silences_the_device_the_state_and_the_scans() {
        let s = scenario();
        // laser_checksum needs the laser on a pty: refused at its line
        let e = WorldFaults::new(&s, false).err().unwrap();
        assert!(
            e.starts_with("t.toml:") && e.contains("no SCIP frames"),
            "{e}"
        );
        let wall = Scenario::builtin_text("wall").unwrap();
        let no_sum = FAULTS.replace("laser_checksum", "laser_silent");
        let s = Scenario::from_toml_str(&format!("{wall}{no_sum}"), "t.toml").unwrap();
        let mut faults = WorldFaults::new(&s, false).unwrap();
        // kill is the supervisor's
        assert_eq!(faults.list.len(), 4);
        let mut dev = Devices::default();
        let out = run(&mut faults, &mut dev);
        let close = |a: &[(f64, f64)], b: &[(f64, f64)]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x.0 - y.0).abs() < 1e-9 && (x.1 - y.1).abs() < 1e-9)
        };
        let j = spans(&out, |o| o.joystick);
        assert!(close(&j, &[(1.0, 1.499)]), "{j:?}");
        let v = spans(&out, |o| o.vehicle_state);
        assert!(close(&v, &[(2.0, 2.499)]), "{v:?}");
        let l = spans(&out, |o| o.laser);
        assert!(close(&l, &[(3.0, 3.499), (4.0, 4.499)]), "{l:?}");
        for f in &faults.list {
            assert_eq!(f.injected_ns, 1_000_000_000 + (f.t_s * 1e9).round() as u64);
            assert_eq!(f.ended_ns - f.injected_ns, 500_000_000, "{f:?}");
        }
    }

    #[test]
    fn on_the_ptys_the_emulators_carry_the_faults() {
        let dir = std::env::temp_dir().join(format!("haptop-wfaults-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s = scenario();
        let params = FlightParams::default();
        let w = World::new(s.clone(), &params);
        let mut dev = Devices {
            laser: Some(LaserDev::new(&dir.join("laser"), &w).unwrap()),
            autopilot: Some(AutopilotDev::new(&dir.join("ap"), None, &w, &params).unwrap()),
        };
        let mut faults = WorldFaults::new(&s, true).unwrap();
        let mut silent_at = Vec::new();
        let mut n_alloc = 0;
        for k in 0..6000u64 {
            let t = k as f64 * DT_S;
            let now = 1_000_000_000 + k * 1_000_000;
            let mut off = Silenced::default();
            n_alloc += count_allocations(|| off = faults.update(t, now, &mut dev));
            // the ptys' own: no direct-path silencing but the device's
            assert!(!off.laser && !off.vehicle_state, "{t}: {off:?}");
            let ap = dev.autopilot.as_ref().unwrap();
            if ap.mav.state_silent() {
                silent_at.push(t);
            }
            let emu = &dev.laser.as_ref().unwrap().emu;
            if (3.0..3.5).contains(&t) {
                assert!(emu.stalled(now), "{t}: the Hokuyo is not stalled");
            } else {
                assert!(!emu.stalled(now), "{t}: the Hokuyo is stalled");
            }
        }
        assert_eq!(n_alloc, 0);
        assert!(
            (silent_at.first().copied().unwrap() - 2.0).abs() < 1e-9
                && (silent_at.last().copied().unwrap() - 2.499).abs() < 1e-9
                && silent_at.len() == 500,
            "{} ticks from {:?}",
            silent_at.len(),
            silent_at.first()
        );
        // stall + 20 scans of bad checksums injected into the emulator
        assert_eq!(dev.laser.as_ref().unwrap().emu.stats().faults, 2);
        let r = world_faults_report(&s, Some(1_000_000_000), &faults, &[], &dev);
        assert_eq!(r["faults"].as_array().unwrap().len(), 5);
        assert_eq!(r["faults"][4]["by"], "supervisor");
        assert_eq!(r["faults"][3]["by"], "world");
        assert!(r["faults"][3]["note"]
            .as_str()
            .unwrap()
            .contains("checksum"));
        drop(dev);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
