//! Shared by the link's integration tests: private iceoryx2 domains, free
//! UDP ports, the link binaries as child processes, and a scripted ground
//! station (`FakeGround`) that speaks the link protocol with any
//! credentials — the authorised ones, or a rogue's.
#![allow(dead_code)]

use haptop_runtime::{now_ns, open_node, remove_all_resources, IpcNode, Sub};
use ipc_types::*;
use link::keys::Credentials;
use link::monitor::LinkMonitor;
use link::streams::Stream;
use link::wire::{self, Header, Kind, WireBuf, MAX_WIRE_BYTES};
use link::zconfig::{self, LinkEndpoint, Side};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority, Reliability};
use zenoh::Wait;

pub const GS_LINK: &str = env!("CARGO_BIN_EXE_haptop-gs-link");
pub const UAV_LINK: &str = env!("CARGO_BIN_EXE_haptop-uav-link");
pub const VID: &str = "uav1";

/// A private domain `hlink_<pid>_<name>_`, its resources removed on drop.
pub struct Domain {
    pub prefix: String,
}

impl Domain {
    pub fn new(name: &str) -> Self {
        let prefix = format!("hlink_{}_{name}_", std::process::id());
        let _ = remove_all_resources(&prefix);
        Domain { prefix }
    }
    pub fn node(&self, name: &str) -> IpcNode {
        open_node(name, &self.prefix).expect("test node")
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        let _ = remove_all_resources(&self.prefix);
    }
}

/// A temporary directory, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("hlink_{}_{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("temp dir");
        TempDir(p)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A free UDP port on loopback (bound, then released).
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process, SIGKILLed by pid on drop if still running; its stdout
/// (Zenoh's log, with `RUST_LOG`) and stderr go to a log file.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
    pub name: String,
}

impl Proc {
    pub fn start(bin: &str, args: &[String], log: PathBuf) -> Proc {
        let f = std::fs::File::create(&log).expect("log file");
        let out = f.try_clone().expect("log file");
        let child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(f)
            .spawn()
            .unwrap_or_else(|e| panic!("start {bin}: {e}"));
        Proc {
            child,
            log,
            name: Path::new(bin)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned(),
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGTERM, then waits (≤ 20 s) for the exit.
    pub fn stop(&mut self) -> ExitStatus {
        self.signal(libc::SIGTERM);
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().expect("wait") {
                return st;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "{} did not stop within 20 s of SIGTERM; log:\n{}",
                self.name,
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGKILL);
            let _ = self.child.wait();
        }
    }
}

pub fn uav_link(dom: &Domain, port: u16, keys: &Path, log_dir: &Path, tag: &str) -> Proc {
    Proc::start(
        UAV_LINK,
        &[
            "--domain".into(),
            dom.prefix.clone(),
            "--vehicle-id".into(),
            VID.into(),
            "--listen".into(),
            format!("quic/127.0.0.1:{port}"),
            "--keys".into(),
            keys.display().to_string(),
        ],
        log_dir.join(format!("uav-link-{tag}.log")),
    )
}

pub fn gs_link(dom: &Domain, port: u16, keys: &Path, log_dir: &Path, tag: &str) -> Proc {
    Proc::start(
        GS_LINK,
        &[
            "--domain".into(),
            dom.prefix.clone(),
            "--vehicle-id".into(),
            VID.into(),
            "--connect".into(),
            format!("quic/127.0.0.1:{port}"),
            "--keys".into(),
            keys.display().to_string(),
        ],
        log_dir.join(format!("gs-link-{tag}.log")),
    )
}

/// Polls `f` every 2 ms until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if t0.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The newest `LinkState` of a domain, polled.
pub struct LinkWatch {
    sub: Sub<LinkState>,
}

impl LinkWatch {
    pub fn new(node: &IpcNode) -> Self {
        LinkWatch {
            sub: Sub::new(node).expect("LinkState sub"),
        }
    }
    pub fn latest(&mut self) -> Option<LinkState> {
        let _ = self.sub.poll();
        self.sub.latest().copied()
    }
    /// Waits for a `LinkState` produced after `after_ns` satisfying `f`.
    pub fn wait(
        &mut self,
        after_ns: u64,
        timeout: Duration,
        f: impl Fn(&LinkState) -> bool,
    ) -> Option<LinkState> {
        wait_for(timeout, || {
            self.latest().filter(|l| l.t_ns > after_ns && f(l))
        })
    }
}

/// A setpoint whose fields all derive from `k` (to check them on arrival).
pub fn setpoint_of(k: u64) -> JoystickSetpoint {
    let x = k as f64;
    JoystickSetpoint {
        x_r_m: [x * 0.001, -x * 0.002, -1.0],
        xd_r_mps: [0.5, -0.25, x * 1e-4],
        q_m: [0.001, 0.002, -0.003],
        in_sphere: (k % 2) as u8,
        device_ok: 1,
        ..JoystickSetpoint::zeroed()
    }
}

/// The `k` a setpoint made by [`setpoint_of`] carries.
pub fn k_of(s: &JoystickSetpoint) -> u64 {
    (s.x_r_m[0] * 1000.0).round() as u64
}

/// Whether `s` carries exactly the fields of `setpoint_of(k)` (stamps aside).
pub fn fields_match(s: &JoystickSetpoint, k: u64) -> bool {
    let e = setpoint_of(k);
    s.x_r_m == e.x_r_m
        && s.xd_r_mps == e.xd_r_mps
        && s.q_m == e.q_m
        && s.in_sphere == e.in_sphere
        && s.device_ok == e.device_ok
}

/// How a test client's TLS is set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tls {
    /// mTLS with the given credentials (CA + own certificate and key).
    Mutual,
    /// Trusts the CA, presents no client certificate.
    NoClientCert,
    /// No TLS configuration at all (Web PKI roots, no certificate).
    Nothing,
}

struct FgInner {
    monitor: LinkMonitor,
    sp_seq: u64,
    hb_seen: u64,
}

/// A scripted ground station: a Zenoh peer connecting to the vehicle link
/// with the given credentials, sending heartbeats at 50 Hz (echoing the
/// vehicle's, so the vehicle can sync its clock) and setpoints on demand.
pub struct FakeGround {
    pub session: zenoh::Session,
    inner: Arc<Mutex<FgInner>>,
    sp_pub: zenoh::pubsub::Publisher<'static>,
    hb_pub: Arc<zenoh::pubsub::Publisher<'static>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    pub down_msgs: Arc<AtomicU64>,
}

impl FakeGround {
    /// Connects (waiting at most `connect_timeout_ms`; `Err` when no
    /// session could be opened).
    pub fn connect(
        port: u16,
        creds: &Credentials,
        tls: Tls,
        connect_timeout_ms: i64,
    ) -> Result<FakeGround, String> {
        let ep: LinkEndpoint = zconfig::parse_endpoint(&format!("quic/127.0.0.1:{port}")).unwrap();
        let mut j = zconfig::config_json(Side::Ground, VID, &ep, creds, false);
        j["connect"]["timeout_ms"] = serde_json::json!(connect_timeout_ms);
        j["connect"]["exit_on_failure"] = serde_json::json!(true);
        match tls {
            Tls::Mutual => {}
            Tls::NoClientCert => {
                let t = j["transport"]["link"]["tls"].as_object_mut().unwrap();
                t.remove("connect_certificate_base64");
                t.remove("connect_private_key_base64");
                t.insert("enable_mtls".into(), serde_json::json!(false));
            }
            Tls::Nothing => {
                j["transport"]["link"]
                    .as_object_mut()
                    .unwrap()
                    .remove("tls");
            }
        }
        let config = zenoh::Config::from_json5(&j.to_string()).map_err(|e| e.to_string())?;
        let session = zenoh::open(config).wait().map_err(|e| e.to_string())?;
        let session_id = link::shell::random_session_id();
        let inner = Arc::new(Mutex::new(FgInner {
            monitor: LinkMonitor::new(LinkState::GROUND, session_id),
            sp_seq: 0,
            hb_seen: 0,
        }));
        let down_msgs = Arc::new(AtomicU64::new(0));
        let sub = {
            let inner = inner.clone();
            let down = down_msgs.clone();
            session
                .declare_subscriber(link::down_all(VID))
                .callback(move |sample| {
                    let rx = now_ns();
                    down.fetch_add(1, Ordering::Relaxed);
                    if Stream::from_key(VID, sample.key_expr().as_str())
                        != Some(Stream::DownHeartbeat)
                    {
                        return;
                    }
                    let bytes = sample.payload().to_bytes();
                    if let Ok((h, body)) = wire::decode_header_of(&bytes, Kind::Heartbeat) {
                        if let Ok(hb) = wire::decode_heartbeat(body) {
                            let mut g = inner.lock().unwrap();
                            g.monitor.on_rx(&h, rx);
                            g.monitor.on_heartbeat(&h, &hb, rx);
                            g.hb_seen += 1;
                        }
                    }
                })
                .wait()
                .map_err(|e| e.to_string())?
        };
        let decl = |s: Stream| {
            session
                .declare_publisher(s.key(VID))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::RealTime)
                .express(true)
                .reliability(Reliability::BestEffort)
                .wait()
                .map_err(|e| e.to_string())
        };
        let sp_pub = decl(Stream::UpSetpoint)?;
        let hb_pub = Arc::new(decl(Stream::UpHeartbeat)?);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let inner = inner.clone();
            let stop = stop.clone();
            let hb_pub = hb_pub.clone();
            std::thread::spawn(move || {
                let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
                while !stop.load(Ordering::Relaxed) {
                    let n = {
                        let mut g = inner.lock().unwrap();
                        let (h, hb) = g.monitor.next_heartbeat(now_ns());
                        wire::encode_heartbeat(&h, &hb, &mut buf)
                    };
                    let _ = hb_pub.put(&buf[..n]).wait();
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        Ok(FakeGround {
            session,
            inner,
            sp_pub,
            hb_pub,
            stop,
            thread: Some(thread),
            _sub: sub,
            down_msgs,
        })
    }

    /// Peers this session is connected to.
    pub fn peers(&self) -> usize {
        self.session.info().peers_zid().wait().count()
    }

    /// Whether the setpoint publisher has a matching subscriber (the
    /// vehicle's `up/**`): then a put really goes on the wire.
    pub fn setpoint_matched(&self) -> bool {
        self.sp_pub
            .matching_status()
            .wait()
            .map(|m| m.matching())
            .unwrap_or(false)
    }

    /// Vehicle heartbeats received.
    pub fn heartbeats_seen(&self) -> u64 {
        self.inner.lock().unwrap().hb_seen
    }

    /// Encodes `sp` (stamped now) with the next link sequence number of the
    /// current session, sends it, and returns the exact bytes sent.
    pub fn send_setpoint(&self, mut sp: JoystickSetpoint) -> Vec<u8> {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let n = {
            let mut g = self.inner.lock().unwrap();
            g.sp_seq += 1;
            let now = now_ns();
            sp.t_ns = now;
            sp.seq = g.sp_seq;
            let h = Header {
                kind: Kind::Setpoint,
                session: g.monitor.session(),
                seq: g.sp_seq,
                send_ns: now,
            };
            wire::encode_setpoint(&h, &sp, &mut buf)
        };
        self.send_raw(&buf[..n]);
        buf[..n].to_vec()
    }

    /// Sends `bytes` as they are on the setpoint key.
    pub fn send_raw(&self, bytes: &[u8]) {
        self.sp_pub.put(bytes).wait().expect("put");
    }

    /// Continues as a restarted ground link: a new session id, sequence
    /// numbers from 1, a fresh monitor (same Zenoh session).
    pub fn new_session(&self) -> u64 {
        let mut g = self.inner.lock().unwrap();
        let id = link::shell::random_session_id();
        g.monitor = LinkMonitor::new(LinkState::GROUND, id);
        g.sp_seq = 0;
        id
    }

    pub fn session_id(&self) -> u64 {
        self.inner.lock().unwrap().monitor.session()
    }

    /// Whether this side's own clock sync with the vehicle is established.
    pub fn synced(&self) -> bool {
        self.inner.lock().unwrap().monitor.synced(now_ns())
    }
}

impl Drop for FakeGround {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}
