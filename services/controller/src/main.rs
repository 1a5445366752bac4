//! `haptop-controller`: the position controller (24)(18) as its own process.
//!
//! Every 5 ms (200 Hz, `ipc_types::SERVICES`): polls the trajectory setpoint
//! and the vehicle state, hands the newest of each with its age to
//! [`controller::CtrlState::step`] and publishes the `AttitudeCommand` it
//! returns (the content of MAVLink SET_ATTITUDE_TARGET). The step takes every
//! decision: the age limits (declared in ipc-types), plausibility,
//! the fallbacks of the failure table and the fault bits; this shell only
//! moves samples and bytes, and counts the step's faults in the health
//! sample.
//!
//! Provenance (docs/latency.md): the command carries the `scan_t_ns` the step
//! gives it, and `written_ns` stamped here after the serial write, so that
//! the world can measure the scan → SET_ATTITUDE_TARGET latency as
//! `written_ns − scan_t_ns`.
//!
//! # Parameters (`--config FILE`, `--print-config`)
//!
//! `[controller]`, `[autopilot]` (serial port and MAVLink link) and `[keys]
//! mavlink_signing_key_path` of the host file, over the compiled-in
//! defaults; `--autopilot PATH` and `--mavlink-key FILE` win over the file.
//!
//! # Over MAVLink (`--mavlink` or `--autopilot PATH`, `[--mavlink-key FILE]`, issue 4)
//!
//! The vehicle state comes from the autopilot's MAVLink 2 stream on the
//! serial device PATH ([`mavlink_link::Link`] through
//! [`mavlink_link::port::exchange`], reconnecting with backoff) and is
//! published as `VehicleState` (stamped with its acquisition time) for the
//! other services; each cycle's (24)/(18) target leaves as
//! `SET_ATTITUDE_TARGET` (normalised thrust `hover_thrust_norm · T/(m g)`)
//! and is also published as `AttitudeCommand` for the record, after the
//! write, with `written_ns` = CLOCK_MONOTONIC right after the port took the
//! whole frame (0 when it did not). Frames are
//! signed with the key in FILE (refused when group/world readable).
//! Link loss (no valid state for longer than `link_loss_limit_s`, 0.1 s,
//! detected by [`mavlink_link::Link::link_lost`]) goes to the step as
//! [`controller::AutopilotLink`]; the step's answer (fault bits, no target to
//! send) is carried out here. `--mavlink` uses the host file's `[autopilot]
//! device_path`. Without `--mavlink`/`--autopilot`: iceoryx2 only. With
//! `--config`, the signing key (`[keys]`) is required; without, frames are
//! signed only with `--mavlink-key`.
//!
//! Vehicle numbers: `CtrlParams::default()` (1.5 kg, T_max 26.5 N, equal to
//! `sim::vehicle::VehicleParams::flybox().ctrl_params()`) until the host
//! file (`--config`) provides the real vehicle's.

use controller::{AutopilotLink, CtrlInputs, CtrlParams, CtrlState};
use haptop_config_schema::Schema;
use haptop_runtime::ipc::step_clock_ns;
use haptop_runtime::{CycleResult, IpcNode, Pub, ServiceShell, Sub, WakeListener};
use ipc_types::{
    Aged, AttitudeCommand, TrajectorySetpoint, VehicleState, DEFAULT_VEHICLE_PREFIX,
    TRAJECTORY_MODE_CHANGED,
};
use mavlink_link::port::{exchange, PortParams, SerialLink};
use mavlink_link::{Link, LinkParams};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// The MAVLink side: the serial port, the companion link and the
/// `VehicleState` it feeds to the other services.
pub struct Mav {
    port: SerialLink,
    link: Link,
    state_out: Pub<VehicleState>,
    /// The newest state the link delivered, as the step's vehicle input.
    latest: Option<VehicleState>,
    last_seq: u64,
    sent: u64,
}

impl Mav {
    /// Opens the `VehicleState` publisher; the port opens (and reopens) in
    /// the cycle with backoff. `key`: the signing key (None: unsigned, bench).
    pub fn new(
        node: &IpcNode,
        port: PortParams,
        link: LinkParams,
        key: Option<[u8; 32]>,
    ) -> Result<Self, String> {
        let port = SerialLink::new(port)?;
        let base = mavlink_link::key::signing_base_10us(haptop_runtime::now_ns());
        Ok(Self {
            port,
            link: Link::new(link, key, base)?,
            state_out: Pub::new(node).map_err(|e| e.to_string())?,
            latest: None,
            last_seq: 0,
            sent: 0,
        })
    }

    /// Exchanges bytes; a new state becomes [`Mav::latest`] and is
    /// published for the other services. Returns what the step is told of
    /// the link (lost: `link_loss_limit_s` without a valid state).
    fn receive(&mut self, now_ns: u64) -> AutopilotLink {
        exchange(&mut self.port, &mut self.link, now_ns, Instant::now());
        if self.link.link_lost(now_ns) {
            return AutopilotLink { lost: true };
        }
        if let Some(s) = self.link.state().filter(|s| s.seq != self.last_seq) {
            self.last_seq = s.seq;
            let vs = VehicleState {
                t_ns: s.t_ns.max(1),
                x_m: s.x_m,
                v_mps: s.v_mps,
                q_wxyz: s.q_wxyz,
                omega_radps: s.omega_radps,
                failsafe: s.failsafe as u8,
                ..VehicleState::zeroed()
            };
            self.latest = Some(vs);
            let mut out = vs;
            let _ = self.state_out.publish_stamped(&mut out);
        }
        AutopilotLink { lost: false }
    }

    /// Queues and writes the SET_ATTITUDE_TARGET. Returns CLOCK_MONOTONIC
    /// right after the write when the port took the whole frame, else 0
    /// (refused target, port closed or full: what is left is written by a
    /// later cycle, and a later command's stamp covers it).
    fn send(&mut self, now_ns: u64, q_d_wxyz: [f64; 4], thrust_norm: f64) -> u64 {
        let queued = self
            .link
            .send_attitude_target(now_ns, q_d_wxyz, thrust_norm);
        if queued {
            self.sent += 1;
        }
        // the new frame is the outbox's tail: written when all of it is
        let end = self.link.outbox().len();
        let n = self.port.write(Instant::now(), self.link.outbox());
        self.link.consume_outbox(n);
        if queued && end > 0 && n >= end {
            haptop_runtime::now_ns()
        } else {
            0
        }
    }
}

/// The controller process's ports and state: the per-cycle body of `main`.
pub struct ControllerShell {
    setpoint: Sub<TrajectorySetpoint>,
    /// `ipc_types::TRAJECTORY_MODE_CHANGED`: a setpoint with a new mode (a
    /// safe-hover entry) runs a cycle at once (`None`: at the next deadline).
    mode_event: Option<WakeListener>,
    vehicle: Sub<VehicleState>,
    mav: Option<Mav>,
    out: Pub<AttitudeCommand>,
    state: CtrlState,
    cmd: AttitudeCommand,
}

impl ControllerShell {
    /// Opens the ports; validates the parameters.
    pub fn new(node: &IpcNode, params: CtrlParams) -> Result<Self, String> {
        Ok(Self {
            setpoint: Sub::new(node).map_err(|e| e.to_string())?,
            mode_event: WakeListener::or_warn(node, &TRAJECTORY_MODE_CHANGED, "controller"),
            vehicle: Sub::new(node).map_err(|e| e.to_string())?,
            out: Pub::new(node).map_err(|e| e.to_string())?,
            state: CtrlState::new(params)?,
            cmd: AttitudeCommand::zeroed(),
            mav: None,
        })
    }

    /// Talks to the autopilot over MAVLink instead of taking `VehicleState`
    /// from iceoryx2.
    pub fn with_mavlink(mut self, mav: Mav) -> Self {
        self.mav = Some(mav);
        self
    }

    /// The last command published.
    pub fn last_command(&self) -> &AttitudeCommand {
        &self.cmd
    }

    /// Commands published.
    pub fn published(&self) -> u64 {
        self.out.sent()
    }
}

impl ServiceShell for ControllerShell {
    /// Polls, runs [`CtrlState::step`] on the newest samples with their ages
    /// at the step clock, sends its target over MAVLink (when it gives one),
    /// publishes its command. No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let _ = self.setpoint.poll();
        let clock = step_clock_ns(now_ns);
        let (vehicle, autopilot) = match self.mav.as_mut() {
            Some(m) => {
                let link = m.receive(now_ns);
                (Aged::at(m.latest.as_ref(), clock), Some(link))
            }
            None => {
                let _ = self.vehicle.poll();
                (self.vehicle.aged(now_ns), None)
            }
        };
        let inputs = CtrlInputs {
            setpoint: self.setpoint.aged(now_ns),
            vehicle,
            autopilot,
        };
        let out = self.state.step(&inputs, clock);
        self.cmd = out.command;
        if let (Some(m), Some(t)) = (self.mav.as_mut(), out.target) {
            self.cmd.written_ns = m.send(now_ns, t.q_d_wxyz, t.thrust_norm);
        }
        // published after the serial write, so that it carries written_ns
        let _ = self.out.publish(&mut self.cmd);
        CycleResult::faults(out.faults)
    }

    fn wake_fd(&self) -> Option<i32> {
        self.mode_event.as_ref().map(WakeListener::fd)
    }

    fn drain_wake(&mut self) -> u64 {
        self.mode_event.as_mut().map_or(0, WakeListener::drain)
    }
}

/// `--mavlink`, `--autopilot PATH` and `--mavlink-key FILE`, taken out of
/// the argv; the rest is the common service command line.
struct DeviceArgs {
    mavlink: bool,
    autopilot: Option<String>,
    key: Option<PathBuf>,
    rest: Vec<String>,
}

const DEVICE_USAGE: &str = "       [--mavlink | --autopilot PATH] [--mavlink-key FILE]

  --mavlink           talk to the autopilot over MAVLink 2 on the host file's
                      [autopilot] device_path (default /dev/autopilot), with
                      its [autopilot] port and link parameters
  --autopilot PATH    the same on the serial device PATH: overrides
                      [autopilot] device_path (the flag wins)
  --mavlink-key FILE  sign with the 32-byte key in FILE: overrides [keys]
                      mavlink_signing_key_path. With --config the file's key
                      is required; without either, frames are unsigned (bench)
  Without --mavlink/--autopilot: the vehicle state comes over iceoryx2.";

fn split_device_args(args: impl IntoIterator<Item = String>) -> Result<DeviceArgs, String> {
    let mut d = DeviceArgs {
        mavlink: false,
        autopilot: None,
        key: None,
        rest: Vec::new(),
    };
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--mavlink" => d.mavlink = true,
            "--autopilot" => {
                d.autopilot = Some(it.next().ok_or("--autopilot needs a PATH")?);
            }
            "--mavlink-key" => {
                d.key = Some(PathBuf::from(
                    it.next().ok_or("--mavlink-key needs a FILE")?,
                ));
            }
            _ => d.rest.push(a),
        }
    }
    if d.key.is_some() && d.autopilot.is_none() && !d.mavlink {
        return Err("--mavlink-key needs --mavlink or --autopilot PATH".into());
    }
    Ok(d)
}

/// What the controller reads from the host file.
#[derive(Debug, Clone, PartialEq)]
struct ControllerConfig {
    /// `[controller]`.
    ctrl: CtrlParams,
    /// `[autopilot]`, its serial-port part.
    port: PortParams,
    /// `[autopilot]`, its MAVLink part.
    link: LinkParams,
    /// `[keys] mavlink_signing_key_path` (`[keys]` is shared).
    key_path: String,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            ctrl: CtrlParams::default(),
            port: PortParams {
                path: mavlink_link::port::DEFAULT_AUTOPILOT_PATH.into(),
                ..PortParams::default()
            },
            link: LinkParams::default(),
            key_path: mavlink_link::key::DEFAULT_KEY_PATH.into(),
        }
    }
}

fn config_schema() -> Schema<ControllerConfig> {
    Schema::<ControllerConfig>::new()
        .section(
            CtrlParams::SECTION,
            CtrlParams::PARAMS,
            |c| &c.ctrl,
            |c| &mut c.ctrl,
        )
        .section(
            PortParams::SECTION,
            PortParams::PARAMS,
            |c| &c.port,
            |c| &mut c.port,
        )
        .section(
            LinkParams::SECTION,
            LinkParams::PARAMS,
            |c| &c.link,
            |c| &mut c.link,
        )
        .section(
            "keys",
            mavlink_link::key::KEY_PARAMS,
            |c| &c.key_path,
            |c| &mut c.key_path,
        )
        .shared("keys")
        .check(CtrlParams::SECTION, |c| c.ctrl.validate())
        .check(PortParams::SECTION, |c| c.port.validate())
        .check(LinkParams::SECTION, |c| c.link.validate())
}

fn main() -> ExitCode {
    use haptop_runtime::log::{error, info};
    let name = "controller";
    let dev = match split_device_args(std::env::args().skip(1)) {
        Ok(d) => d,
        Err(e) => {
            eprintln!(
                "haptop-{name}: {e}\n{}\n{DEVICE_USAGE}",
                haptop_runtime::cli::usage(name, DEFAULT_VEHICLE_PREFIX)
            );
            return ExitCode::from(2);
        }
    };
    let args = match haptop_runtime::cli::parse_service_args(name, DEFAULT_VEHICLE_PREFIX, dev.rest)
    {
        Ok(a) => a,
        Err(e) => {
            eprintln!("haptop-{name}: {e}\n{DEVICE_USAGE}");
            return ExitCode::from(2);
        }
    };
    let schema = config_schema();
    let defaults = ControllerConfig::default();
    let file = args.config.as_deref();
    let mut cfg = match haptop_runtime::config::load_or_exit(&schema, defaults.clone(), file) {
        Ok(c) => c,
        Err(code) => return code,
    };

    // The flags win over the file.
    if let Some(p) = &dev.autopilot {
        cfg.port.path = p.clone();
    }
    if let Some(k) = &dev.key {
        cfg.key_path = k.display().to_string();
    }
    if args.print_config {
        return haptop_runtime::config::print(name, &schema, &cfg, &defaults, file);
    }
    if !dev.mavlink && dev.autopilot.is_none() {
        let ctrl = cfg.ctrl;
        return haptop_runtime::run_service(name, &args.domain, |node| {
            ControllerShell::new(node, ctrl)
        });
    }
    // service_main's steps with the MAVLink link added.
    haptop_runtime::log::init("haptop-controller");
    let signed = dev.key.is_some() || args.config.is_some();
    let key = if signed {
        match mavlink_link::key::load_key(std::path::Path::new(&cfg.key_path)) {
            Ok(k) => Some(k),
            Err(e) => {
                error!("haptop-{name}: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        None
    };
    let Some((_, spec)) = ipc_types::service_by_name(name) else {
        error!("haptop-{name}: not in ipc_types::SERVICES");
        return ExitCode::from(1);
    };
    if let Err(e) = haptop_runtime::shutdown::install() {
        error!("haptop-{name}: {e}");
        return ExitCode::from(1);
    }
    let node = match haptop_runtime::open_node(name, &args.domain) {
        Ok(n) => n,
        Err(e) => {
            error!("haptop-{name}: {e}");
            return ExitCode::from(1);
        }
    };
    let device = cfg.port.path.clone();
    let mut shell = match Mav::new(&node, cfg.port, cfg.link, key)
        .and_then(|m| Ok(ControllerShell::new(&node, cfg.ctrl)?.with_mavlink(m)))
    {
        Ok(s) => s,
        Err(e) => {
            error!("haptop-{name}: {e}");
            return ExitCode::from(1);
        }
    };
    info!(
        "haptop-{name}: autopilot over MAVLink 2 on {device} ({})",
        if signed { "signed" } else { "unsigned" }
    );
    let r = haptop_runtime::run_periodic(spec, &node, |now| shell.cycle(now));
    if let Some(m) = shell.mav.as_ref() {
        let h = m.link.health(haptop_runtime::now_ns());
        info!(
            "haptop-{name}: stopped: {} targets sent, {} states, rx {:?}, {} port connects",
            m.sent,
            h.states,
            h.rx,
            m.port.stats().connects
        );
    }
    drop(node);
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("haptop-{name}: {e}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::{AttitudeTarget, CtrlInput};
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};
    use haptop_runtime::{now_ns, open_node, remove_all_resources};
    use ipc_types::fault;

    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    struct DomainGuard(String);
    impl Drop for DomainGuard {
        fn drop(&mut self) {
            let _ = remove_all_resources(&self.0);
        }
    }

    /// The shell plus the test's side of the ports, in a unique domain.
    struct Rig {
        shell: ControllerShell,
        sp: Pub<TrajectorySetpoint>,
        vs: Pub<VehicleState>,
        cmd: Sub<AttitudeCommand>,
        _nodes: (IpcNode, IpcNode),
        _guard: DomainGuard,
    }

    fn rig(test: &str) -> Rig {
        let prefix = format!("hctl_{}_{}_", std::process::id(), test);
        let guard = DomainGuard(prefix.clone());
        let node = open_node("controller", &prefix).expect("node");
        let world = open_node("world", &prefix).expect("node");
        Rig {
            shell: ControllerShell::new(&node, CtrlParams::default()).expect("shell"),
            sp: Pub::new(&world).expect("pub"),
            vs: Pub::new(&world).expect("pub"),
            cmd: Sub::new(&world).expect("sub"),
            _nodes: (node, world),
            _guard: guard,
        }
    }

    fn vehicle(x: [f64; 3], t_ns: u64) -> VehicleState {
        VehicleState {
            t_ns,
            x_m: x,
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..VehicleState::zeroed()
        }
    }

    fn setpoint(x_d: [f64; 3], v_d: [f64; 3], t_ns: u64) -> TrajectorySetpoint {
        TrajectorySetpoint {
            t_ns,
            x_d_m: x_d,
            v_d_mps: v_d,
            a_d_mps2: [0.1, 0.0, 0.0],
            yaw_d_rad: 0.3,
            ..TrajectorySetpoint::zeroed()
        }
    }

    /// What the pure controller gives for the same numbers.
    fn expected(
        x: [f64; 3],
        x_d: [f64; 3],
        v_d: [f64; 3],
        a_d: [f64; 3],
        yaw: f64,
    ) -> AttitudeTarget {
        controller::step(
            &CtrlParams::default(),
            &CtrlInput {
                x_m: x,
                v_mps: [0.0; 3],
                x_d_m: x_d,
                v_d_mps: v_d,
                a_d_mps2: a_d,
                yaw_d_rad: yaw,
            },
        )
    }

    fn received(r: &mut Rig) -> AttitudeCommand {
        assert!(r.cmd.poll().expect("poll"), "no command published");
        *r.cmd.latest().expect("cmd")
    }

    /// What a `CtrlState` of its own gives for the same samples at `now`.
    fn stepped(
        st: &mut CtrlState,
        sp: &TrajectorySetpoint,
        vs: &VehicleState,
        now: u64,
    ) -> controller::CtrlOutputs {
        let inp = CtrlInputs {
            setpoint: Aged::at(Some(sp), now),
            vehicle: Aged::at(Some(vs), now),
            autopilot: None,
        };
        st.step(&inp, now)
    }

    fn assert_same(c: &AttitudeCommand, want: &AttitudeCommand) {
        // t_ns and seq are the publisher's; nothing written without a port
        let strip = |c: &AttitudeCommand| AttitudeCommand {
            t_ns: 0,
            seq: 0,
            ..*c
        };
        assert_eq!(strip(c), *want);
        assert_ne!((c.t_ns, c.seq), (0, 0));
    }

    /// The plumbing (the policy itself is `controller::CtrlState`'s, tested
    /// there): the shell hands the step the newest samples it holds with
    /// their ages, publishes the step's command and returns its fault bits.
    #[test]
    fn the_shell_publishes_the_steps_command_for_the_samples_it_holds() {
        let mut r = rig("plumb");
        let mut st = CtrlState::new(CtrlParams::default()).expect("state");
        let now = now_ns();
        let x = [0.0, 0.0, -1.0];
        let mut vs = vehicle(x, now - 2_000_000);
        let mut sp = TrajectorySetpoint {
            scan_t_ns: now - 30_000_000,
            ..setpoint([1.0, 0.5, -1.2], [0.2, 0.0, 0.0], now - 3_000_000)
        };
        r.vs.publish_stamped(&mut vs).expect("pub");
        r.sp.publish_stamped(&mut sp).expect("pub");
        let res = r.shell.cycle(now);
        let want = stepped(&mut st, &sp, &vs, now);
        assert_eq!((res.fault_bits, want.faults), (0, 0));
        let c = received(&mut r);
        assert_same(&c, &want.command);
        assert_eq!((c.holding, c.scan_t_ns), (0, sp.scan_t_ns));
        assert_eq!(r.shell.last_command(), &c);
        // 60 ms later the same setpoint is still the newest held: the shell
        // passes its age, the step holds
        let later = now + 60_000_000;
        let mut vs = vehicle(x, later - 1_000_000);
        r.vs.publish_stamped(&mut vs).expect("pub");
        let res = r.shell.cycle(later);
        let want = stepped(&mut st, &sp, &vs, later);
        assert_eq!(res.fault_bits, fault::TRAJECTORY_STALE);
        assert_eq!(want.faults, res.fault_bits);
        let c = received(&mut r);
        assert_same(&c, &want.command);
        assert_eq!(c.holding, 1);
        // an implausible state over IPC
        let mut vs = vehicle([f64::NAN, 0.0, -1.0], later);
        r.vs.publish_stamped(&mut vs).expect("pub");
        r.sp.publish_stamped(&mut sp).expect("pub");
        let res = r.shell.cycle(later);
        let want = stepped(&mut st, &sp, &vs, later);
        assert_eq!(res.fault_bits, want.faults);
        assert_ne!(res.fault_bits & fault::INPUT_IMPLAUSIBLE, 0);
        assert_same(&received(&mut r), &want.command);
        assert_eq!(r.shell.published(), 3);
    }

    /// Issue 5 (the hold within 10 cm): a setpoint with a new mode (the
    /// safe-hover entry) is acted on at once, between two deadlines, when
    /// the trajectory generator notifies `TRAJECTORY_MODE_CHANGED`. The
    /// loop's period here is 2 s, so a command for the new setpoint before
    /// the deadline can only come from the event cycle.
    #[test]
    fn a_setpoint_mode_event_sends_the_new_command_before_the_next_deadline() {
        let mut r = rig("modeev");
        assert!(
            r.shell.wake_fd().is_some(),
            "joined the setpoint mode event"
        );
        let phase_us = (now_ns() / 1_000 + 1_000_000) % 2_000_000;
        let spec = ipc_types::ServiceSpec {
            period_us: 2_000_000,
            phase_us: Some(phase_us),
            ..ipc_types::SERVICES[ipc_types::svc::CONTROLLER as usize]
        };
        let mut lp = haptop_runtime::ServiceLoop::new(
            &spec,
            &r._nodes.0,
            &haptop_runtime::RtSettings::none("controller"),
        )
        .expect("loop");
        let prefix = format!("hctl_{}_modeev_", std::process::id());
        let (tx, rx) = std::sync::mpsc::channel::<u64>();
        let x_hover = [0.3, 0.0, -1.0];
        let producer = std::thread::spawn(move || {
            let node = open_node("trajectory", &prefix).expect("node");
            let mut sp = Pub::<TrajectorySetpoint>::new(&node).expect("pub");
            let mut vs = Pub::<VehicleState>::new(&node).expect("pub");
            let mut ev =
                haptop_runtime::WakeNotifier::new(&node, &TRAJECTORY_MODE_CHANGED).expect("ev");
            std::thread::sleep(std::time::Duration::from_millis(50));
            vs.publish(&mut vehicle([0.0, 0.0, -1.0], 0)).expect("pub");
            let mut s = setpoint(x_hover, [0.0; 3], 0);
            s.mode = ipc_types::Mode::SafeHover as u8;
            sp.publish(&mut s).expect("pub");
            let sent = now_ns();
            assert_eq!(ev.notify(), 1, "one listener: the controller");
            tx.send(sent).expect("send");
            std::thread::sleep(std::time::Duration::from_millis(100));
        });
        let tick = lp.cycle_woken(&mut r.shell);
        let sent = rx.recv().expect("sent");
        producer.join().expect("producer");
        assert_eq!(lp.stats().event_cycles(), 1);
        // the first command: computed from the safe-hover setpoint, after the
        // notification and before the deadline
        let mut first = None;
        let n = r.cmd.poll_each(|c| {
            first.get_or_insert(*c);
        });
        assert_eq!(
            n.expect("poll"),
            2,
            "the event cycle's and the periodic one's"
        );
        let c = first.expect("a command");
        let e = expected([0.0, 0.0, -1.0], x_hover, [0.0; 3], [0.1, 0.0, 0.0], 0.3);
        assert_eq!(c.q_d_wxyz, e.q_d_wxyz);
        assert!(
            c.t_ns >= sent && c.t_ns < tick.deadline_ns,
            "{} {sent} {}",
            c.t_ns,
            tick.deadline_ns
        );
    }

    #[test]
    fn over_mavlink_the_command_is_stamped_when_its_frame_was_written() {
        let prefix = format!("hctl_{}_written_", std::process::id());
        let _guard = DomainGuard(prefix.clone());
        let node = open_node("controller", &prefix).expect("node");
        let world = open_node("world", &prefix).expect("node");
        let mut sp = Pub::<TrajectorySetpoint>::new(&world).expect("pub");
        let mut cmd = Sub::<AttitudeCommand>::new(&world).expect("sub");
        let pty = mavlink_link::pty::Pty::open().expect("pty");
        let dev = pty.slave_path().display().to_string();
        let port = PortParams {
            path: dev.clone(),
            ..PortParams::default()
        };
        let mav = Mav::new(&node, port, LinkParams::default(), None).expect("mav");
        let mut shell = ControllerShell::new(&node, CtrlParams::default())
            .expect("shell")
            .with_mavlink(mav);
        let cfg = |c| mavlink_link::EndpointConfig {
            system_id: 1,
            component_id: c,
            link_id: 0,
        };
        let mut ap = FakeAutopilot {
            pty,
            ep: mavlink_link::Endpoint::new(cfg(1), None, 0),
            rx: mavlink_link::Endpoint::new(cfg(2), None, 0),
            targets: 0,
        };
        // no autopilot state yet: nothing is written, written_ns = 0
        let t = now_ns();
        shell.cycle(t);
        assert!(cmd.poll().expect("poll"));
        assert_eq!(cmd.latest().expect("cmd").written_ns, 0);
        let mut stamped = 0;
        for k in 0..40u32 {
            ap.stream(1000 + 5 * k);
            std::thread::sleep(std::time::Duration::from_millis(1));
            let t = now_ns();
            let scan = t - 30_000_000;
            sp.publish_stamped(&mut TrajectorySetpoint {
                scan_t_ns: scan,
                ..setpoint([0.0, 0.0, -1.0], [0.0; 3], t)
            })
            .expect("pub");
            let res = shell.cycle(t);
            let after = now_ns();
            ap.drain();
            assert!(cmd.poll().expect("poll"));
            let c = *cmd.latest().expect("cmd");
            if res.fault_bits & fault::VEHICLE_STALE == 0 {
                assert_eq!(c.scan_t_ns, scan);
            }
            if res.fault_bits & fault::DEVICE_STALE == 0 {
                // written within this cycle, published after the write
                assert!(c.written_ns >= t && c.written_ns <= after, "{c:?}");
                assert!(c.written_ns <= c.t_ns, "{c:?}");
                stamped += 1;
            } else {
                assert_eq!(c.written_ns, 0);
            }
            std::thread::sleep(std::time::Duration::from_millis(4));
        }
        assert!(stamped >= 30, "only {stamped} of 40 commands written");
        assert!(ap.targets >= 30, "{} targets received", ap.targets);
    }

    #[test]
    fn ten_thousand_cycles_allocate_nothing_on_the_heap() {
        let mut r = rig("alloc");
        let t0 = now_ns();
        // warm-up: connections in both directions
        for k in 0..20u64 {
            let t = t0 + k * 5_000_000;
            r.vs.publish_stamped(&mut vehicle([0.0, 0.0, -1.0], t))
                .expect("pub");
            r.sp.publish_stamped(&mut setpoint([0.1, 0.0, -1.0], [0.0; 3], t))
                .expect("pub");
            r.shell.cycle(t);
            let _ = r.cmd.poll();
        }
        let before = r.shell.published();
        let mut n = 0;
        let mut faults = 0;
        for k in 20..10_020u64 {
            let t = t0 + k * 5_000_000;
            // fresh, stale and NaN inputs in turn
            match k % 4 {
                0 => {}
                1 => {
                    r.vs.publish_stamped(&mut vehicle([0.0, 0.0, -1.0], t))
                        .expect("pub");
                }
                2 => {
                    r.vs.publish_stamped(&mut vehicle([0.0, 0.0, -1.0], t))
                        .expect("pub");
                    r.sp.publish_stamped(&mut setpoint([0.1, 0.0, -1.0], [0.0; 3], t))
                        .expect("pub");
                }
                _ => {
                    r.vs.publish_stamped(&mut vehicle([f64::NAN, 0.0, -1.0], t))
                        .expect("pub");
                }
            }
            n += count_allocations(|| {
                if r.shell.cycle(t).fault_bits != 0 {
                    faults += 1;
                }
            });
            let _ = r.cmd.poll();
        }
        let published = r.shell.published() - before;
        assert_eq!(published, 10_000);
        // every NaN cycle and the one after it (that NaN sample is still the
        // latest), except the very first, whose latest sample is warm-up's
        assert_eq!(faults, 4_999, "stale/NaN cycles seen: {faults}");
        assert_eq!(n, 0, "{n} heap allocations ({published} samples published)");
    }

    /// An autopilot stand-in on a pty: streams signed ATTITUDE_QUATERNION +
    /// LOCAL_POSITION_NED frames, counts the SET_ATTITUDE_TARGETs it gets.
    struct FakeAutopilot {
        pty: mavlink_link::pty::Pty,
        ep: mavlink_link::Endpoint,
        rx: mavlink_link::Endpoint,
        targets: u64,
    }

    impl FakeAutopilot {
        fn stream(&mut self, t_ms: u32) {
            use mavlink_link::mavlink::dialects::common::{
                ATTITUDE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA,
            };
            let now = u64::from(t_ms) * 1_000_000;
            self.ep.send(
                now,
                &ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: t_ms,
                    q1: 1.0,
                    ..Default::default()
                },
            );
            self.ep.send(
                now,
                &LOCAL_POSITION_NED_DATA {
                    time_boot_ms: t_ms,
                    z: -1.0,
                    ..Default::default()
                },
            );
            let n = self.pty.write(self.ep.outbox()).unwrap_or(0);
            self.ep.consume_outbox(n);
        }

        fn drain(&mut self) {
            let mut buf = [0u8; 1024];
            while let Ok(n @ 1..) = self.pty.read(&mut buf) {
                let mut rest = &buf[..n];
                while !rest.is_empty() {
                    let k = self.rx.push(rest);
                    rest = &rest[k..];
                    while let Some(f) = self.rx.next_frame() {
                        if matches!(f.msg, mavlink_link::Msg::SetAttitudeTarget(_)) {
                            self.targets += 1;
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn over_mavlink_link_loss_is_a_fault_and_stops_the_targets() {
        const KEY: [u8; 32] = [7; 32];
        let prefix = format!("hctl_{}_mav_", std::process::id());
        let _guard = DomainGuard(prefix.clone());
        let node = open_node("controller", &prefix).expect("node");
        let world = open_node("world", &prefix).expect("node");
        let mut vs_sub = Sub::<VehicleState>::new(&world).expect("sub");
        let pty = mavlink_link::pty::Pty::open().expect("pty");
        let dev = pty.slave_path().display().to_string();
        let port = PortParams {
            path: dev.clone(),
            ..PortParams::default()
        };
        let mav = Mav::new(&node, port, LinkParams::default(), Some(KEY)).expect("mav");
        let mut shell = ControllerShell::new(&node, CtrlParams::default())
            .expect("shell")
            .with_mavlink(mav);
        let cfg = |c| mavlink_link::EndpointConfig {
            system_id: 1,
            component_id: c,
            link_id: 0,
        };
        // Signing timestamps follow the wall clock (replays are refused).
        let base = mavlink_link::key::signing_base_10us(0);
        let mut ap = FakeAutopilot {
            pty,
            ep: mavlink_link::Endpoint::new(cfg(1), Some(KEY), base),
            rx: mavlink_link::Endpoint::new(cfg(2), Some(KEY), base),
            targets: 0,
        };
        let period = std::time::Duration::from_millis(5);
        // 1. No autopilot yet: link lost, nothing sent.
        for _ in 0..10 {
            let r = shell.cycle(now_ns());
            assert_ne!(r.fault_bits & fault::DEVICE_STALE, 0);
            std::thread::sleep(period);
        }
        ap.drain();
        assert_eq!(ap.targets, 0, "targets sent with no autopilot state");
        // 2. The autopilot streams: no link fault, a target per cycle, and
        //    the state is published for the other services.
        let mut ok = 0;
        for k in 0..60u32 {
            ap.stream(1000 + 5 * k);
            std::thread::sleep(std::time::Duration::from_millis(1));
            if shell.cycle(now_ns()).fault_bits & fault::DEVICE_STALE == 0 {
                ok += 1;
            }
            ap.drain();
            std::thread::sleep(period);
        }
        assert!(ok >= 50, "link up in only {ok} of 60 cycles");
        assert!(ap.targets >= 45, "{} targets received", ap.targets);
        assert!(vs_sub.poll().expect("poll"), "no VehicleState published");
        let v = *vs_sub.latest().expect("state");
        assert_eq!(v.x_m, [0.0, 0.0, -1.0]);
        // 3. The stream stops: after the 0.1 s limit, fault and no targets.
        let t_stop = std::time::Instant::now();
        let mut lost_after = None;
        while t_stop.elapsed() < std::time::Duration::from_millis(400) {
            let r = shell.cycle(now_ns());
            if r.fault_bits & fault::DEVICE_STALE != 0 && lost_after.is_none() {
                lost_after = Some(t_stop.elapsed());
                ap.drain();
                ap.targets = 0;
            }
            std::thread::sleep(period);
        }
        let lost_after = lost_after.expect("link loss never reported");
        assert!(
            lost_after >= std::time::Duration::from_millis(90),
            "link loss after {lost_after:?}, before the 0.1 s limit"
        );
        ap.drain();
        assert_eq!(ap.targets, 0, "targets sent after the link was lost");
    }

    #[test]
    fn threaded_process_shell_detects_a_trajectory_that_stops() {
        // the shell on its own thread at its real 200 Hz, the world on this one
        let prefix = format!("hctl_{}_thread_", std::process::id());
        let _guard = DomainGuard(prefix.clone());
        let p = prefix.clone();
        let (tx, rx) = std::sync::mpsc::channel();
        let h = std::thread::spawn(move || {
            let node = open_node("controller", &p).expect("node");
            let mut shell = ControllerShell::new(&node, CtrlParams::default()).expect("shell");
            tx.send(()).expect("ready");
            let spec = &ipc_types::SERVICES[ipc_types::svc::CONTROLLER as usize];
            let stats = haptop_runtime::run_periodic_with(
                spec,
                &node,
                &haptop_runtime::RtSettings::none("controller"),
                Some(120), // 0.6 s
                |now| shell.cycle(now),
            )
            .expect("loop");
            stats.input_faults()
        });
        rx.recv().expect("ready");
        let world = open_node("world", &prefix).expect("node");
        let mut vs = Pub::<VehicleState>::new(&world).expect("pub");
        let mut sp = Pub::<TrajectorySetpoint>::new(&world).expect("pub");
        let mut cmd = Sub::<AttitudeCommand>::new(&world).expect("sub");
        let t0 = std::time::Instant::now();
        let mut saw_tracking = false;
        let mut saw_holding_after_stop = false;
        while !h.is_finished() {
            let stop = t0.elapsed() > std::time::Duration::from_millis(250);
            vs.publish(&mut vehicle([0.0, 0.0, -1.0], 0)).expect("pub");
            if !stop {
                sp.publish(&mut setpoint([0.5, 0.0, -1.0], [0.0; 3], 0))
                    .expect("pub");
            }
            if cmd.poll().expect("poll") {
                let c = cmd.latest().expect("cmd");
                if !stop && c.holding == 0 {
                    saw_tracking = true;
                }
                if t0.elapsed() > std::time::Duration::from_millis(400) && c.holding == 1 {
                    saw_holding_after_stop = true;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let faults = h.join().expect("shell thread");
        assert!(saw_tracking, "never tracked a fresh setpoint");
        assert!(saw_holding_after_stop, "kept using a stale setpoint");
        assert!(faults > 10, "faults counted: {faults}");
    }
}
