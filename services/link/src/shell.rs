//! The process shell of both link binaries: arguments, credentials, the
//! iceoryx2 ports, the Zenoh session, and the bridge loop.
//!
//! **Threads.** Zenoh runs its own runtime threads; its subscriber callback
//! stamps the arrival time, copies the payload into the bounded
//! [`RxRing`] and wakes the bridge thread (the main thread), which owns
//! every iceoryx2 port (they are not `Sync`). The bridge thread:
//! - wakes on every arrival (condition variable) and hands it at once to
//!   its side's step (`on_wire` of [`crate::step`]: decode, plausibility,
//!   guard), publishing what the step returns into this host's domain;
//! - every [`POLL_PERIOD_NS`] (1 kHz, absolute deadlines) polls its
//!   iceoryx2 inputs, runs its side's `step` on the newest of each with its
//!   age and sends what the step says (a setpoint leaves within 1 ms of its
//!   publication), records the step's fault bits in the health, sends the
//!   heartbeat at 50 Hz, publishes `LinkState` at 50 Hz and `ServiceHealth`
//!   at 5 Hz;
//! - on SIGTERM/SIGINT publishes a last health sample flagged
//!   `ServiceHealth::STOPPING`, closes the Zenoh session (the peer learns
//!   at once) and releases its ports.
//!
//! The link runs SCHED_FIFO 50, below every flight loop, pinned
//! (`ipc_types::SERVICES`), set before the Zenoh session opens so that its
//! runtime threads inherit it: priority, not an RT guarantee (Zenoh's
//! threads allocate and block). The bridge's own code allocates nothing per
//! message; Zenoh's `put` copies each payload into a buffer of its own.

use crate::config::LinkConfig;
use crate::keys::{self, Role};
use crate::monitor::{LinkMonitor, HEARTBEAT_PERIOD_NS};
use crate::ring::{RxRing, RxSlot};
use crate::step::{Downlink, GsLinkInputs, GsLinkState, UavLinkInputs, UavLinkState};
use crate::streams::{down_all, up_all, validate_vehicle_id, Dir, Stream};
use crate::wire::{self, Header, WireBuf, MAX_WIRE_BYTES};
use crate::zconfig::{self, LinkEndpoint, Side};
use haptop_config_schema::ConfigError;
use haptop_runtime::health::LoopStats;
use haptop_runtime::log::{error, info, warn};
use haptop_runtime::notify::Notifier;
use haptop_runtime::periodic::Tick;
use haptop_runtime::{now_ns, open_node, shutdown, IpcNode, Pub, Sub, HEALTH_PERIOD_NS};
use ipc_types::{
    svc, JoystickSetpoint, LinkState, ObstacleMap, ServiceHealth, SupervisorState,
    TrajectorySetpoint, VehicleState,
};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;
use zenoh::qos::{CongestionControl, Reliability};
use zenoh::Wait;

/// Poll period of the iceoryx2 inputs \[ns\] (1 kHz).
pub const POLL_PERIOD_NS: u64 = 1_000_000;
/// Period of the `LinkState` output \[ns\] (50 Hz, `ipc_types::SERVICES`).
pub const LINK_STATE_PERIOD_NS: u64 = 20_000_000;
/// Default of `--setpoint-rate-hz` (gs-link) \[Hz\].
pub const DEFAULT_SETPOINT_RATE_HZ: u32 = 200;
/// Default of `--feedback-rate-hz` (uav-link) \[Hz\].
pub const DEFAULT_FEEDBACK_RATE_HZ: u32 = 50;
/// Default of `--map-rate-hz` (uav-link) \[Hz\]: every other scan.
pub const DEFAULT_MAP_RATE_HZ: u32 = 20;

/// Smallest interval \[ns\] between two messages at `hz`, with 10 % slack so
/// that a stream at exactly `hz` is never halved by timer jitter.
pub fn min_interval_ns(hz: u32) -> u64 {
    900_000_000 / u64::from(hz.max(1))
}
/// How often the Zenoh link list is checked and reported on change \[ns\].
pub const LINK_REPORT_PERIOD_NS: u64 = 1_000_000_000;

/// Arguments of `haptop-gs-link`. Without `--config` the `[link]` defaults
/// of [`LinkConfig`] apply; each flag wins over the file.
#[derive(clap::Parser, Debug, Clone)]
#[command(
    name = "haptop-gs-link",
    about = "Ground end of the haptop WiFi link: JoystickSetpoint up, feedback down, over Zenoh (QUIC, mTLS, ACL)"
)]
pub struct GsArgs {
    /// iceoryx2 domain (resource prefix) of the ground station.
    #[arg(long, value_name = "PREFIX", default_value = ipc_types::DEFAULT_GROUND_PREFIX)]
    pub domain: String,
    /// Vehicle id: key expressions haptop/<ID>/…, certificate names haptop-gs-<ID>, haptop-uav-<ID> [default: [link] vehicle_id, uav1].
    #[arg(long, value_name = "ID")]
    pub vehicle_id: Option<String>,
    /// The vehicle link's endpoint (or an impairing proxy's), e.g. quic/192.168.1.20:7447 [default: [link] endpoint; required without --config].
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// Directory with ca.pem, gs.pem and gs.key (key mode 0600) [default: [link] keys_dir, /etc/haptop/keys].
    #[arg(long, value_name = "DIR")]
    pub keys: Option<PathBuf>,
    /// Read [link] from the host file FILE (e.g. /etc/haptop/ground.toml); an error refuses the start with file:line:col.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the effective [link] parameters as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Most joystick setpoints sent per second, the newest each time
    /// [Hz, 1..=1000]. Over a lossy WiFi, QUIC's congestion window bounds
    /// what the link carries: fewer, fresher setpoints beat a queue.
    #[arg(long, value_name = "HZ", default_value_t = DEFAULT_SETPOINT_RATE_HZ,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub setpoint_rate_hz: u32,
    /// Zenoh sessions (QUIC connections) to the vehicle [count, 1..=8]:
    /// the setpoints go round robin over lanes 1.., heartbeats and the
    /// supervisor state on lane 0, each other feedback stream on a lane of
    /// its own, so no connection's minimum congestion window limits them
    /// on a lossy WiFi (see `streams::lanes_of`).
    #[arg(long, value_name = "N", default_value_t = crate::streams::DEFAULT_LANES as u8,
          value_parser = clap::value_parser!(u8).range(1..=crate::streams::MAX_LANES as i64))]
    pub lanes: u8,
}

/// Arguments of `haptop-uav-link`. Without `--config` the `[link]`
/// defaults of [`LinkConfig`] apply; each flag wins over the file.
#[derive(clap::Parser, Debug, Clone)]
#[command(
    name = "haptop-uav-link",
    about = "Vehicle end of the haptop WiFi link: JoystickSetpoint in (validated, replay-guarded), feedback out, over Zenoh (QUIC, mTLS, ACL)"
)]
pub struct UavArgs {
    /// iceoryx2 domain (resource prefix) of the vehicle.
    #[arg(long, value_name = "PREFIX", default_value = ipc_types::DEFAULT_VEHICLE_PREFIX)]
    pub domain: String,
    /// Vehicle id: key expressions haptop/<ID>/…, certificate names haptop-gs-<ID>, haptop-uav-<ID> [default: [link] vehicle_id, uav1].
    #[arg(long, value_name = "ID")]
    pub vehicle_id: Option<String>,
    /// Endpoint to listen on (UDP) [default: [link] endpoint, quic/0.0.0.0:7447].
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// Directory with ca.pem, uav.pem and uav.key (key mode 0600) [default: [link] keys_dir, /etc/haptop/keys].
    #[arg(long, value_name = "DIR")]
    pub keys: Option<PathBuf>,
    /// Read [link] from the host file FILE (e.g. /etc/haptop/vehicle.toml); an error refuses the start with file:line:col.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the effective [link] parameters as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Most vehicle-state, trajectory-setpoint and supervisor-state messages
    /// sent per second, each the newest [Hz, 1..=250].
    #[arg(long, value_name = "HZ", default_value_t = DEFAULT_FEEDBACK_RATE_HZ,
          value_parser = clap::value_parser!(u32).range(1..=250))]
    pub feedback_rate_hz: u32,
    /// Most obstacle maps sent per second [Hz, 1..=40].
    #[arg(long, value_name = "HZ", default_value_t = DEFAULT_MAP_RATE_HZ,
          value_parser = clap::value_parser!(u32).range(1..=40))]
    pub map_rate_hz: u32,
}

/// The effective `[link]` parameters: the defaults, overlaid by `[link]`
/// of `file`, overlaid by the flags given.
pub fn effective_config(
    file: Option<&Path>,
    vehicle_id: Option<&str>,
    endpoint: Option<&str>,
    keys: Option<&Path>,
) -> Result<LinkConfig, ConfigError> {
    let mut c = haptop_runtime::config::load(&LinkConfig::schema(), LinkConfig::default(), file)?;
    if let Some(v) = vehicle_id {
        c.vehicle_id = v.to_string();
    }
    if let Some(e) = endpoint {
        c.endpoint = e.to_string();
    }
    if let Some(k) = keys {
        c.keys_dir = k.display().to_string();
    }
    Ok(c)
}

/// What `main` does before the link starts: the configuration, or the exit
/// code (`--print-config` printed, a bad file reported).
fn configure(
    name: &str,
    file: Option<&Path>,
    vehicle_id: Option<&str>,
    endpoint: Option<&str>,
    keys: Option<&Path>,
    print_config: bool,
) -> Result<LinkConfig, ExitCode> {
    let c = effective_config(file, vehicle_id, endpoint, keys).map_err(|e| {
        eprintln!("{e}");
        ExitCode::from(1)
    })?;
    if print_config {
        return Err(haptop_runtime::config::print(
            name,
            &LinkConfig::schema(),
            &c,
            &LinkConfig::default(),
            file,
        ));
    }
    Ok(c)
}

/// A random, non-zero per-process session id (getrandom(2)).
pub fn random_session_id() -> u64 {
    loop {
        let mut b = [0u8; 8];
        // SAFETY: `b` is a valid writable buffer of 8 bytes.
        let n = unsafe { libc::getrandom(b.as_mut_ptr().cast(), b.len(), 0) };
        let v = if n == 8 {
            u64::from_le_bytes(b)
        } else {
            // getrandom unavailable: time and pid are unique enough per host
            now_ns() ^ (u64::from(std::process::id()) << 40) ^ 0x9E37_79B9_7F4A_7C15
        };
        if v != 0 {
            return v;
        }
    }
}

fn one_line_clap_error(bin: &str, e: &clap::Error) -> String {
    let text = e.render().to_string();
    let mut parts = Vec::new();
    for l in text.lines() {
        let l = l.trim();
        if l.is_empty() || l.starts_with("Usage:") {
            break;
        }
        parts.push(l.trim_start_matches("error:").trim().to_string());
    }
    format!("{bin}: {}", parts.join(" "))
}

fn parse_args<A: clap::Parser>(bin: &str) -> Result<A, ExitCode> {
    match A::try_parse() {
        Ok(a) => Ok(a),
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                return Err(ExitCode::SUCCESS);
            }
            eprintln!("{}", one_line_clap_error(bin, &e));
            Err(ExitCode::from(2))
        }
    }
}

/// `main` of `haptop-gs-link`.
pub fn gs_main() -> ExitCode {
    const BIN: &str = "haptop-gs-link";
    let a = match parse_args::<GsArgs>(BIN) {
        Ok(a) => a,
        Err(c) => return c,
    };
    let c = match configure(
        "gs-link",
        a.config.as_deref(),
        a.vehicle_id.as_deref(),
        a.connect.as_deref(),
        a.keys.as_deref(),
        a.print_config,
    ) {
        Ok(c) => c,
        Err(code) => return code,
    };
    if a.connect.is_none() && a.config.is_none() {
        eprintln!(
            "{BIN}: --connect ENDPOINT (the vehicle's, e.g. quic/192.168.1.20:{}) or --config FILE with [link] endpoint is required",
            crate::config::DEFAULT_PORT
        );
        return ExitCode::from(2);
    }
    let setup = || -> Result<Setup, String> {
        validate_vehicle_id(&c.vehicle_id)?;
        let ep = zconfig::parse_endpoint(&c.endpoint)?;
        if zconfig::is_unspecified(&ep) {
            return Err(format!(
                "endpoint {} is a listen address, not the vehicle's: set [link] endpoint{} (or --connect) to the vehicle's address, e.g. quic/192.168.1.20:{}",
                c.endpoint,
                a.config
                    .as_ref()
                    .map(|f| format!(" in {}", f.display()))
                    .unwrap_or_default(),
                crate::config::DEFAULT_PORT
            ));
        }
        let creds = keys::load(Path::new(&c.keys_dir), Role::Ground).map_err(|e| e.to_string())?;
        let config = zconfig::session_config(Side::Ground, &c.vehicle_id, &ep, &creds, true)?;
        Ok(Setup {
            side: Side::Ground,
            name: "gs-link",
            service: svc::GS_LINK,
            domain: a.domain.clone(),
            vehicle_id: c.vehicle_id.clone(),
            endpoint: ep,
            config,
            up_interval_ns: min_interval_ns(a.setpoint_rate_hz),
            feedback_interval_ns: 0,
            map_interval_ns: 0,
            lanes: usize::from(a.lanes),
        })
    };
    run(BIN, setup)
}

/// `main` of `haptop-uav-link`.
pub fn uav_main() -> ExitCode {
    const BIN: &str = "haptop-uav-link";
    let a = match parse_args::<UavArgs>(BIN) {
        Ok(a) => a,
        Err(c) => return c,
    };
    let c = match configure(
        "uav-link",
        a.config.as_deref(),
        a.vehicle_id.as_deref(),
        a.listen.as_deref(),
        a.keys.as_deref(),
        a.print_config,
    ) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let setup = || -> Result<Setup, String> {
        validate_vehicle_id(&c.vehicle_id)?;
        let ep = zconfig::parse_endpoint(&c.endpoint)?;
        let creds = keys::load(Path::new(&c.keys_dir), Role::Vehicle).map_err(|e| e.to_string())?;
        zconfig::check_listen_port(&ep)?;
        let config = zconfig::session_config(Side::Vehicle, &c.vehicle_id, &ep, &creds, true)?;
        Ok(Setup {
            side: Side::Vehicle,
            name: "uav-link",
            service: svc::UAV_LINK,
            domain: a.domain.clone(),
            vehicle_id: c.vehicle_id.clone(),
            endpoint: ep,
            config,
            up_interval_ns: 0,
            feedback_interval_ns: min_interval_ns(a.feedback_rate_hz),
            map_interval_ns: min_interval_ns(a.map_rate_hz),
            // the vehicle listens; the ground's lanes all arrive on it
            lanes: 1,
        })
    };
    run(BIN, setup)
}

struct Setup {
    side: Side,
    name: &'static str,
    service: u32,
    domain: String,
    vehicle_id: String,
    endpoint: LinkEndpoint,
    config: zenoh::Config,
    /// Smallest send intervals \[ns\]: ground setpoints; vehicle feedback, map.
    up_interval_ns: u64,
    feedback_interval_ns: u64,
    map_interval_ns: u64,
    /// Zenoh sessions to open (`streams::lanes_of`): the ground's
    /// `--lanes`, 1 on the vehicle.
    lanes: usize,
}

fn run(bin: &str, setup: impl FnOnce() -> Result<Setup, String>) -> ExitCode {
    // journald under systemd, the terminal otherwise; Zenoh's own events at
    // `warn` unless asked for (HAPTOP_LOG=info,zenoh=debug).
    haptop_runtime::log::init(bin);
    let s = match setup() {
        Ok(s) => s,
        Err(e) => {
            // A refused configuration: one plain line, like the
            // `file:line:col` errors (systemd files it in the journal).
            eprintln!("{bin}: {e}");
            return ExitCode::from(1);
        }
    };
    if let Err(e) = shutdown::install() {
        error!("{bin}: {e}");
        return ExitCode::from(1);
    }
    let node = match open_node(s.name, &s.domain) {
        Ok(n) => n,
        Err(e) => {
            error!("{bin}: {e}");
            return ExitCode::from(1);
        }
    };
    let r = bridge(bin, s, &node);
    drop(node);
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{bin}: {e}");
            ExitCode::from(1)
        }
    }
}

/// What both sides share: the Zenoh publishers, the outputs. (The link
/// monitor belongs to each side's step state, [`crate::step`].)
struct Core {
    bin: String,
    session: u64,
    /// Per stream, its publishers: one per lane that carries it (empty:
    /// not this side's stream); a message goes on lane `seq mod len`.
    pubs: Vec<Vec<zenoh::pubsub::Publisher<'static>>>,
    seqs: [u64; Stream::ALL.len()],
    buf: WireBuf,
    link_pub: Pub<LinkState>,
    link_state: LinkState,
    send_errors: u64,
}

impl Core {
    /// Sends one message on `s`: the next link sequence number of the
    /// stream, the send time now, the body `enc` writes.
    fn send(&mut self, s: Stream, enc: impl FnOnce(&Header, &mut WireBuf) -> usize) {
        let i = stream_index(s);
        let lanes = self.pubs[i].len();
        if lanes == 0 {
            return;
        }
        self.seqs[i] += 1;
        let p = &self.pubs[i][(self.seqs[i] % lanes as u64) as usize];
        let h = Header {
            kind: s.kind(),
            session: self.session,
            seq: self.seqs[i],
            send_ns: now_ns(),
        };
        let n = enc(&h, &mut self.buf).min(MAX_WIRE_BYTES);
        if p.put(&self.buf[..n]).wait().is_err() {
            self.send_errors += 1;
        }
    }

    fn send_heartbeat(&mut self, s: Stream, monitor: &mut LinkMonitor) {
        let Some(p) = self.pubs[stream_index(s)].first() else {
            return;
        };
        let (h, hb) = monitor.next_heartbeat(now_ns());
        let n = wire::encode_heartbeat(&h, &hb, &mut self.buf);
        if p.put(&self.buf[..n]).wait().is_err() {
            self.send_errors += 1;
        }
    }

    fn publish_link_state(&mut self, monitor: &mut LinkMonitor, now: u64) {
        monitor.fill(now, &mut self.link_state);
        let _ = self.link_pub.publish(&mut self.link_state);
    }
}

fn stream_index(s: Stream) -> usize {
    Stream::ALL.iter().position(|x| *x == s).unwrap_or(0)
}

/// One side's iceoryx2 ports around its step state ([`crate::step`]).
trait SideIo {
    /// The side's link monitor (heartbeats, `LinkState`).
    fn monitor(&mut self) -> &mut LinkMonitor;
    /// Poll this host's inputs, step, send what the step says (every 1 ms);
    /// the step's fault bits.
    fn on_tick(&mut self, core: &mut Core, now: u64) -> u32;
    /// A message from the peer, as the Zenoh callback queued it.
    fn on_slot(&mut self, slot: &RxSlot);
}

fn bridge(bin: &str, s: Setup, node: &IpcNode) -> Result<(), String> {
    let e = |e: haptop_runtime::Error| e.to_string();
    let session_id = random_session_id();
    // SCHED_FIFO at the contract's priority (below every flight loop) and
    // pinned, BEFORE the Zenoh session exists: its runtime threads inherit
    // both, so the setpoint path is not starved by ordinary load, and the
    // link is judged on its CPU like the other processes.
    let rt = haptop_runtime::rt::apply(&haptop_runtime::rt::RtSettings::from_spec(
        &ipc_types::SERVICES[s.service as usize],
    ));
    let mut health_pub = Pub::<ServiceHealth>::new(node)
        .map_err(|err| warn!("{bin}: no health samples: {err}"))
        .ok();
    let link_pub = Pub::<LinkState>::new(node).map_err(e)?;
    let mut io: Box<dyn SideIo> = match s.side {
        Side::Ground => Box::new(Ground::new(node, session_id, s.up_interval_ns)?),
        Side::Vehicle => Box::new(Vehicle::new(
            node,
            session_id,
            s.feedback_interval_ns,
            s.map_interval_ns,
        )?),
    };

    let ring = Arc::new(RxRing::new());
    let mut lanes = Lanes::open(&s, &ring)?;
    let hb_stream = match s.side {
        Side::Ground => Stream::UpHeartbeat,
        Side::Vehicle => Stream::DownHeartbeat,
    };
    let mut core = Core {
        bin: bin.to_string(),
        session: session_id,
        pubs: std::mem::take(&mut lanes.pubs),
        seqs: [0; Stream::ALL.len()],
        buf: [0; MAX_WIRE_BYTES],
        link_pub,
        link_state: LinkState::zeroed(),
        send_errors: 0,
    };
    info!(
        "{bin}: {} {} (vehicle {}, domain {:?}, session {session_id:016x})",
        match s.side {
            Side::Ground => "connecting to",
            Side::Vehicle => "listening on",
        },
        s.endpoint.endpoint,
        s.vehicle_id,
        s.domain
    );

    // the loop
    let start = now_ns();
    let mut stats = LoopStats::new(s.service, rt.rt_flags(), start);
    let mut health = ServiceHealth::zeroed();
    let mut notifier = Notifier::from_env(s.name, start);
    let mut next_tick = start + POLL_PERIOD_NS;
    let mut next_hb = start;
    let mut next_ls = start + LINK_STATE_PERIOD_NS;
    let mut next_health = start + HEALTH_PERIOD_NS;
    let mut next_report = start + LINK_REPORT_PERIOD_NS / 4;
    let mut reported_links = String::new();
    let mut probe = Probe::default();
    let mut slot = RxSlot::default();
    while !shutdown::shutdown_requested() {
        while ring.pop(&mut slot) {
            io.on_slot(&slot);
        }
        let now = now_ns();
        if now >= next_tick {
            let missed = (now - next_tick) / POLL_PERIOD_NS;
            let deadline = next_tick + missed * POLL_PERIOD_NS;
            let tick = Tick {
                deadline_ns: deadline,
                wake_ns: now,
                wake_latency_ns: now - deadline,
                missed,
            };
            let faults = io.on_tick(&mut core, now);
            if now >= next_hb {
                core.send_heartbeat(hb_stream, io.monitor());
                next_hb = advance(next_hb, HEARTBEAT_PERIOD_NS, now);
            }
            if now >= next_ls {
                core.publish_link_state(io.monitor(), now);
                next_ls = advance(next_ls, LINK_STATE_PERIOD_NS, now);
            }
            if now >= next_health {
                stats.fill(&mut health, now);
                if let Some(p) = health_pub.as_mut() {
                    let _ = p.publish(&mut health);
                }
                stats.end_interval();
                next_health = advance(next_health, HEALTH_PERIOD_NS, now);
            }
            if now >= next_report {
                report_links(&core.bin, &lanes.sessions, &mut reported_links);
                next_report = advance(next_report, LINK_REPORT_PERIOD_NS, now);
            }
            if s.side == Side::Ground {
                let silent_ns = io.monitor().silent_for(now);
                redial_if_the_vehicle_restarted(
                    &s, &ring, &mut lanes, &mut core, &mut probe, silent_ns, now,
                );
            }
            notifier.tick(now);
            stats.record_faults(faults);
            stats.record(&tick, now_ns().saturating_sub(now));
            next_tick = deadline + POLL_PERIOD_NS;
        }
        let now = now_ns();
        if next_tick > now {
            ring.wait(Duration::from_nanos(next_tick - now));
        }
    }

    // deliberate stop
    let now = now_ns();
    stats.fill(&mut health, now);
    health.rt_flags |= ServiceHealth::STOPPING;
    if let Some(p) = health_pub.as_mut() {
        let _ = p.publish(&mut health);
    }
    let (rx, lost, replay, stale, malformed, setpoints) = io.monitor().counters();
    info!(
        "{bin}: stopping: received {rx}, lost {lost}, refused {replay} replayed / {stale} stale / {malformed} malformed, setpoints {setpoints}, rx ring overwrites {}, send errors {}",
        ring.overwritten(),
        core.send_errors
    );
    core.pubs.clear();
    lanes.close();
    // A probe still dialling is not waited for: its `zenoh::open` blocks
    // for the connect timeout when the vehicle's end is gone (at the end of
    // a flight it is), which held the stop past systemd's and the
    // supervisor's grace (3 s) about once in ten flights. Its session dies
    // with the process.
    drop(probe.running.take());
    drop(io);
    drop(core);
    drop(health_pub);
    Ok(())
}

/// A side's Zenoh sessions (`streams::lanes_of`) with what each carries.
struct Lanes {
    sessions: Vec<zenoh::Session>,
    subs: Vec<zenoh::pubsub::Subscriber<()>>,
    /// Per stream, its publishers (moved into [`Core::pubs`]).
    pubs: Vec<Vec<zenoh::pubsub::Publisher<'static>>>,
}

impl Lanes {
    /// Opens the side's sessions and declares its subscribers (into `ring`)
    /// and publishers.
    fn open(s: &Setup, ring: &Arc<RxRing>) -> Result<Lanes, String> {
        let lanes = s.lanes.clamp(1, crate::streams::MAX_LANES);
        let mut sessions = Vec::with_capacity(lanes);
        for lane in 0..lanes {
            let z = zenoh::open(s.config.clone()).wait().map_err(|err| {
                format!(
                    "cannot open the Zenoh session (lane {lane} of {lanes}) on {}: {err}",
                    s.endpoint.endpoint
                )
            })?;
            sessions.push(z);
        }
        let (sub_key, mine): (String, &[Stream]) = match s.side {
            Side::Ground => (
                down_all(&s.vehicle_id),
                &[Stream::UpSetpoint, Stream::UpHeartbeat],
            ),
            Side::Vehicle => (
                up_all(&s.vehicle_id),
                &[
                    Stream::DownHeartbeat,
                    Stream::DownVehicleState,
                    Stream::DownTrajectory,
                    Stream::DownSupervisor,
                    Stream::DownMap,
                ],
            ),
        };
        // What arrives: the vehicle takes every up key on its one session;
        // the ground subscribes each down stream on the lane(s) that carry
        // it, so the vehicle routes it there only.
        let subscribe = |session: &zenoh::Session, key: String| {
            let ring = ring.clone();
            let vid = s.vehicle_id.clone();
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let rx = now_ns();
                    let stream = Stream::from_key(&vid, sample.key_expr().as_str())
                        .map(|st| stream_index(st) as u8)
                        .unwrap_or(u8::MAX);
                    let p = sample.payload();
                    ring.push_with(stream, rx, p.len(), |buf| {
                        let mut r = p.reader();
                        let mut n = 0;
                        while n < buf.len() {
                            match r.read(&mut buf[n..]) {
                                Ok(0) | Err(_) => break,
                                Ok(k) => n += k,
                            }
                        }
                        n
                    });
                })
                .wait()
                .map_err(|err| format!("cannot subscribe {key}: {err}"))
        };
        let mut subs = Vec::new();
        match s.side {
            Side::Vehicle => subs.push(subscribe(&sessions[0], sub_key.clone())?),
            Side::Ground if lanes == 1 => subs.push(subscribe(&sessions[0], sub_key.clone())?),
            Side::Ground => {
                for st in Stream::ALL.into_iter().filter(|st| st.dir() == Dir::Down) {
                    for lane in crate::streams::lanes_of(st, lanes) {
                        subs.push(subscribe(&sessions[lane], st.key(&s.vehicle_id))?);
                    }
                }
            }
        }
        let mut pubs: Vec<Vec<zenoh::pubsub::Publisher<'static>>> =
            (0..Stream::ALL.len()).map(|_| Vec::new()).collect();
        for st in mine {
            for lane in crate::streams::lanes_of(*st, lanes) {
                let p = sessions[lane]
                    .declare_publisher(st.key(&s.vehicle_id))
                    .congestion_control(CongestionControl::Drop)
                    .priority(st.priority())
                    .express(true)
                    .reliability(Reliability::BestEffort)
                    .wait()
                    .map_err(|err| {
                        format!(
                            "cannot declare the publisher of {} on lane {lane}: {err}",
                            st.key(&s.vehicle_id)
                        )
                    })?;
                pubs[stream_index(*st)].push(p);
            }
        }
        Ok(Lanes {
            sessions,
            subs,
            pubs,
        })
    }

    /// The Zenoh ids of the peers the sessions are joined to now.
    fn peers(&self) -> Vec<zenoh::session::ZenohId> {
        self.sessions
            .iter()
            .flat_map(|z| z.info().peers_zid().wait())
            .collect()
    }

    /// Undeclares everything and closes the sessions.
    fn close(&mut self) {
        self.subs.clear();
        self.pubs.clear();
        for z in self.sessions.drain(..) {
            let _ = z.close().wait();
        }
    }
}

/// The ground's check for a restarted vehicle link: a session opened on the
/// side while the vehicle is silent, which reports the peer it reached
/// (none within [`PROBE_WAIT`]: the WiFi is down, nothing to do).
#[derive(Default)]
struct Probe {
    running: Option<std::thread::JoinHandle<Vec<zenoh::session::ZenohId>>>,
    next_ns: u64,
}

/// The vehicle silent this long \[ns\] (no valid heartbeat or message:
/// three heartbeats and the feedback streams between them) starts a probe.
/// Before the link's own loss limit (`max_age::link::PEER_NS`, 100 ms) on
/// purpose: a probe that finds the same peer changes nothing, so an early
/// one costs a handshake, and a late one costs the operator time.
pub const PROBE_AFTER_NS: u64 = 3 * HEARTBEAT_PERIOD_NS;
/// Probes at most this often \[ns\] while the vehicle stays silent.
pub const PROBE_PERIOD_NS: u64 = 250_000_000;
/// How long a probe waits for its session to reach a peer.
const PROBE_WAIT: Duration = Duration::from_millis(200);

/// Ground side: the vehicle's link restarted (a new process, a new Zenoh
/// id) while our sessions still hold the dead one's, which Zenoh keeps for
/// its lease (`zconfig::LEASE_MS`, 2 s) before redialling. When the vehicle
/// is silent a probe session dials; if it reaches a peer none of our lanes
/// is joined to, the lanes are reopened at once. In a partition the probe
/// reaches nothing and the lanes are kept; after a host stall the probe
/// reaches the same peer and is dropped.
fn redial_if_the_vehicle_restarted(
    s: &Setup,
    ring: &Arc<RxRing>,
    lanes: &mut Lanes,
    core: &mut Core,
    probe: &mut Probe,
    silent_ns: u64,
    now: u64,
) {
    if let Some(h) = probe.running.take_if(|h| h.is_finished()) {
        let reached = h.join().unwrap_or_default();
        let ours = lanes.peers();
        if let Some(new) = reached.iter().find(|z| !ours.contains(z)) {
            info!(
                "{}: the vehicle link restarted (peer {new}, our lanes on {ours:?}): reopening the lanes",
                core.bin
            );
            // Keep one (empty) publisher list per stream: `Core::send`
            // indexes them.
            for p in core.pubs.iter_mut() {
                p.clear();
            }
            lanes.close();
            match Lanes::open(s, ring) {
                Ok(mut l) => {
                    core.pubs = std::mem::take(&mut l.pubs);
                    *lanes = l;
                }
                Err(e) => warn!("{}: reopening the lanes: {e}", core.bin),
            }
        }
        return;
    }
    let silent = silent_ns >= PROBE_AFTER_NS;
    if !silent || probe.running.is_some() || now < probe.next_ns {
        return;
    }
    probe.next_ns = now + PROBE_PERIOD_NS;
    let config = s.config.clone();
    probe.running = std::thread::Builder::new()
        .name("link-probe".into())
        .spawn(move || {
            let Ok(z) = zenoh::open(config).wait() else {
                return Vec::new();
            };
            let end = std::time::Instant::now() + PROBE_WAIT;
            let mut peers = Vec::new();
            while peers.is_empty() && std::time::Instant::now() < end {
                std::thread::sleep(Duration::from_millis(1));
                peers = z.info().peers_zid().wait().collect();
            }
            let _ = z.close().wait();
            peers
        })
        .map_err(|e| warn!("{}: no probe thread: {e}", core.bin))
        .ok();
}

fn advance(next: u64, period: u64, now: u64) -> u64 {
    let mut n = next + period;
    if n <= now {
        n = now + period;
    }
    n
}

/// Prints the session's Zenoh links when they change (connection,
/// reconnection): which is reliable/streamed and which is the best-effort
/// QUIC datagram companion.
fn report_links(bin: &str, sessions: &[zenoh::Session], last: &mut String) {
    let mut parts: Vec<String> = sessions
        .iter()
        .flat_map(|z| z.info().links().wait())
        .map(|l: zenoh::session::Link| {
            format!(
                "{} -> {} [{}, {}, mtu {}, peer {}]",
                l.src(),
                l.dst(),
                match l.reliability() {
                    Some(Reliability::BestEffort) => "best-effort",
                    Some(Reliability::Reliable) => "reliable",
                    None => "unknown reliability",
                },
                if l.is_streamed() {
                    "QUIC streams"
                } else {
                    "QUIC datagrams"
                },
                l.mtu(),
                l.auth_identifier().unwrap_or("?"),
            )
        })
        .collect();
    parts.sort();
    let now = if parts.is_empty() {
        "no peer".to_string()
    } else {
        parts.join("; ")
    };
    if *last != now {
        info!("{bin}: links: {now}");
        *last = now;
    }
}

// ------------------------------------------------------------- vehicle

struct Vehicle {
    end: Box<UavLinkState>,
    setpoint_pub: Pub<JoystickSetpoint>,
    state: Sub<VehicleState>,
    traj: Sub<TrajectorySetpoint>,
    sup: Sub<SupervisorState>,
    map: Sub<ObstacleMap>,
}

impl Vehicle {
    fn new(
        node: &IpcNode,
        session: u64,
        feedback_interval_ns: u64,
        map_interval_ns: u64,
    ) -> Result<Self, String> {
        let e = |e: haptop_runtime::Error| e.to_string();
        Ok(Self {
            end: Box::new(UavLinkState::new(
                session,
                feedback_interval_ns,
                map_interval_ns,
            )),
            setpoint_pub: Pub::new(node).map_err(e)?,
            state: Sub::new(node).map_err(e)?,
            traj: Sub::new(node).map_err(e)?,
            sup: Sub::new(node).map_err(e)?,
            map: Sub::new(node).map_err(e)?,
        })
    }
}

impl SideIo for Vehicle {
    fn monitor(&mut self) -> &mut LinkMonitor {
        &mut self.end.monitor
    }

    fn on_tick(&mut self, core: &mut Core, now: u64) -> u32 {
        let _ = self.state.poll();
        let _ = self.traj.poll();
        let _ = self.sup.poll();
        let _ = self.map.poll();
        let inp = UavLinkInputs {
            vehicle_state: self.state.aged(now),
            trajectory: self.traj.aged(now),
            supervisor: self.sup.aged(now),
            map: self.map.aged(now),
        };
        let out = self.end.step(&inp, now);
        if let Some(v) = out.vehicle_state {
            core.send(Stream::DownVehicleState, |h, b| {
                wire::encode_vehicle_state(h, &v, b)
            });
        }
        if let Some(t) = out.trajectory {
            core.send(Stream::DownTrajectory, |h, b| {
                wire::encode_trajectory(h, &t, b)
            });
        }
        if let Some(m) = out.supervisor {
            core.send(Stream::DownSupervisor, |h, b| {
                wire::encode_supervisor(h, &m, b)
            });
        }
        if let Some(msg) = out.map {
            core.send(Stream::DownMap, |h, b| wire::encode_map(h, msg, b));
        }
        out.faults
    }

    fn on_slot(&mut self, slot: &RxSlot) {
        let stream = Stream::ALL.get(slot.stream as usize).copied();
        if let Some(mut sp) = self
            .end
            .on_wire(stream, slot.payload(), slot.rx_ns, now_ns())
        {
            let _ = self.setpoint_pub.publish_stamped(&mut sp);
        }
    }
}

// -------------------------------------------------------------- ground

struct Ground {
    end: Box<GsLinkState>,
    setpoint: Sub<JoystickSetpoint>,
    state_pub: Pub<VehicleState>,
    traj_pub: Pub<TrajectorySetpoint>,
    sup_pub: Pub<SupervisorState>,
    map_pub: Pub<ObstacleMap>,
}

impl Ground {
    fn new(node: &IpcNode, session: u64, up_interval_ns: u64) -> Result<Self, String> {
        let e = |e: haptop_runtime::Error| e.to_string();
        Ok(Self {
            end: Box::new(GsLinkState::new(session, up_interval_ns)),
            setpoint: Sub::new(node).map_err(e)?,
            state_pub: Pub::new(node).map_err(e)?,
            traj_pub: Pub::new(node).map_err(e)?,
            sup_pub: Pub::new(node).map_err(e)?,
            map_pub: Pub::new(node).map_err(e)?,
        })
    }
}

impl SideIo for Ground {
    fn monitor(&mut self) -> &mut LinkMonitor {
        &mut self.end.monitor
    }

    fn on_tick(&mut self, core: &mut Core, now: u64) -> u32 {
        let _ = self.setpoint.poll();
        let inp = GsLinkInputs {
            setpoint: self.setpoint.aged(now),
        };
        let out = self.end.step(&inp, now);
        if let Some(s) = out.setpoint {
            core.send(Stream::UpSetpoint, |h, b| wire::encode_setpoint(h, &s, b));
        }
        out.faults
    }

    fn on_slot(&mut self, slot: &RxSlot) {
        let stream = Stream::ALL.get(slot.stream as usize).copied();
        match self
            .end
            .on_wire(stream, slot.payload(), slot.rx_ns, now_ns())
        {
            Some(Downlink::VehicleState(mut v)) => {
                let _ = self.state_pub.publish_stamped(&mut v);
            }
            Some(Downlink::Trajectory(mut t)) => {
                let _ = self.traj_pub.publish_stamped(&mut t);
            }
            Some(Downlink::Supervisor(mut m)) => {
                let _ = self.sup_pub.publish_stamped(&mut m);
            }
            Some(Downlink::Map(m)) => {
                let _ = self.map_pub.publish_stamped(m);
            }
            None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn session_ids_are_random_and_non_zero() {
        let a = random_session_id();
        let b = random_session_id();
        assert_ne!(a, 0);
        assert_ne!(a, b);
    }

    #[test]
    fn arguments_and_defaults() {
        let g = GsArgs::try_parse_from([
            "haptop-gs-link",
            "--connect",
            "quic/127.0.0.1:7447",
            "--keys",
            "/k",
        ])
        .unwrap();
        assert_eq!(g.domain, ipc_types::DEFAULT_GROUND_PREFIX);
        assert_eq!(g.vehicle_id, None);
        let u = UavArgs::try_parse_from(["haptop-uav-link", "--keys", "/k"]).unwrap();
        assert_eq!(u.domain, ipc_types::DEFAULT_VEHICLE_PREFIX);
        // the defaults are [link]'s, the flags win over them
        let c = effective_config(None, None, u.listen.as_deref(), u.keys.as_deref()).unwrap();
        assert_eq!(c.endpoint, "quic/0.0.0.0:7447");
        assert_eq!(c.vehicle_id, "uav1");
        assert_eq!(c.keys_dir, "/k");
        let c = effective_config(None, None, None, None).unwrap();
        assert_eq!(c.keys_dir, "/etc/haptop/keys");
        // there is no unauthenticated mode
        assert!(UavArgs::try_parse_from(["x", "--keys", "/k", "--insecure-no-tls"]).is_err());
        let e =
            GsArgs::try_parse_from(["haptop-gs-link", "--keys", "/k", "--connect"]).unwrap_err();
        let line = one_line_clap_error("haptop-gs-link", &e);
        assert!(!line.contains('\n'));
        assert!(line.contains("--connect"), "{line}");
        // rates: defaults, ranges, and the send interval they give
        assert_eq!(g.setpoint_rate_hz, DEFAULT_SETPOINT_RATE_HZ);
        assert_eq!(u.feedback_rate_hz, DEFAULT_FEEDBACK_RATE_HZ);
        assert_eq!(u.map_rate_hz, DEFAULT_MAP_RATE_HZ);
        let base = [
            "haptop-gs-link",
            "--connect",
            "quic/127.0.0.1:7447",
            "--keys",
            "/k",
        ];
        for bad in ["0", "1001", "x"] {
            let mut v = base.to_vec();
            v.extend(["--setpoint-rate-hz", bad]);
            assert!(GsArgs::try_parse_from(v).is_err(), "{bad}");
        }
        assert!(UavArgs::try_parse_from(["x", "--keys", "/k", "--map-rate-hz", "41"]).is_err());
        // 200 Hz → at least 4.5 ms apart: a 5 ms stream is never halved
        assert_eq!(min_interval_ns(200), 4_500_000);
        assert!(min_interval_ns(1000) < 1_000_000);
    }
}
