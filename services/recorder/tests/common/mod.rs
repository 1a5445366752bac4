//! Shared by the recorder's integration tests: a private iceoryx2 domain,
//! the recorder binary as a child process, one publisher of every topic,
//! the official Python `mcap` reader.
#![allow(dead_code)]

use haptop_runtime::{now_ns, open_node, remove_all_resources, IpcNode, Pub};
use ipc_types::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A private domain `hrec_<pid>_<name>_`, its resources removed on drop.
pub struct Domain {
    pub prefix: String,
}

impl Domain {
    pub fn new(name: &str) -> Self {
        let prefix = format!("hrec_{}_{name}_", std::process::id());
        let _ = remove_all_resources(&prefix);
        Domain { prefix }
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
        let p = std::env::temp_dir().join(format!("hrec_{}_{name}", std::process::id()));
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

/// The recorder as a child process; SIGKILLed (by pid) on drop if still
/// running.
pub struct Recorder {
    pub child: Child,
    pub out: PathBuf,
}

pub const RECORDER: &str = env!("CARGO_BIN_EXE_haptop-recorder");

impl Recorder {
    /// Starts the recorder and waits until it has subscribed every topic.
    pub fn start(domain: &str, out: &Path, extra: &[&str]) -> Self {
        let child = Command::new(RECORDER)
            .args(["--domain", domain, "--out"])
            .arg(out)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start haptop-recorder");
        let r = Recorder {
            child,
            out: out.to_path_buf(),
        };
        let t0 = Instant::now();
        loop {
            if let Some(v) = r.index() {
                if v["subscribed_topics"].as_u64() == Some(ALL_TOPICS.len() as u64) {
                    break;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the recorder did not subscribe every topic within 20 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        r
    }

    /// The current recording.json.
    pub fn index(&self) -> Option<Value> {
        let t = std::fs::read_to_string(self.out.join("recording.json")).ok()?;
        serde_json::from_str(&t).ok()
    }

    /// The recording.json of a finished recording in `out`.
    pub fn index_at(out: &Path) -> Value {
        let t = std::fs::read_to_string(out.join("recording.json")).expect("recording.json");
        serde_json::from_str(&t).expect("recording.json is JSON")
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// SIGTERM, then waits for the exit; returns (exit ok, stdout).
    pub fn stop(mut self) -> (bool, String) {
        self.signal(libc::SIGTERM);
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().expect("wait") {
                let mut out = String::new();
                if let Some(mut s) = self.child.stdout.take() {
                    use std::io::Read;
                    let _ = s.read_to_string(&mut out);
                }
                return (st.success(), out);
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the recorder did not stop within 20 s of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGKILL, then reaps the child.
    pub fn kill(mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(self.child.id() as i32, libc::SIGKILL);
            }
            let _ = self.child.wait();
        }
    }
}

/// One publisher of every topic, and the number of samples each published.
pub struct World {
    pub joy: Pub<JoystickSetpoint>,
    pub dev: Pub<DeviceState>,
    pub cmd: Pub<DeviceCommand>,
    pub hap: Pub<HapticState>,
    pub scan: Pub<LaserScan>,
    pub veh: Pub<VehicleState>,
    pub map: Pub<ObstacleMap>,
    pub vel: Pub<ObstacleVelocity>,
    pub sp: Pub<TrajectorySetpoint>,
    pub att: Pub<AttitudeCommand>,
    pub sup: Pub<SupervisorState>,
    pub health: Pub<ServiceHealth>,
    pub link: Pub<LinkState>,
    pub node: IpcNode,
}

impl World {
    pub fn new(prefix: &str) -> Self {
        let node = open_node("world", prefix).expect("node");
        World {
            joy: Pub::new(&node).expect("pub"),
            dev: Pub::new(&node).expect("pub"),
            cmd: Pub::new(&node).expect("pub"),
            hap: Pub::new(&node).expect("pub"),
            scan: Pub::new(&node).expect("pub"),
            veh: Pub::new(&node).expect("pub"),
            map: Pub::new(&node).expect("pub"),
            vel: Pub::new(&node).expect("pub"),
            sp: Pub::new(&node).expect("pub"),
            att: Pub::new(&node).expect("pub"),
            sup: Pub::new(&node).expect("pub"),
            health: Pub::new(&node).expect("pub"),
            link: Pub::new(&node).expect("pub"),
            node,
        }
    }

    /// Publishes one sample of every topic (round `k`); every 7th round
    /// carries bad values (NaN, ±∞) that must be recorded as they are.
    pub fn round(&mut self, k: u64) {
        let x = k as f64 * 0.01;
        let bad = k % 7 == 3;
        let nan = f64::NAN;
        self.joy
            .publish(&mut JoystickSetpoint {
                x_r_m: [x, 0.0, -1.0],
                device_ok: 1,
                ..Default::default()
            })
            .expect("pub");
        self.dev
            .publish(&mut DeviceState {
                q_m: [0.001 * x, 0.0, 0.0],
                ..Default::default()
            })
            .expect("pub");
        self.cmd
            .publish(&mut DeviceCommand {
                force_n: [if bad { nan } else { 0.1 }, 0.0, 0.0],
                ..Default::default()
            })
            .expect("pub");
        self.hap
            .publish(&mut HapticState {
                f_ob_n: [x, -x, 0.0],
                contact: (k % 2) as u8,
                ..Default::default()
            })
            .expect("pub");
        let mut s = Box::new(LaserScan {
            t_ns: now_ns() - 1_000_000,
            n_ranges: MAX_BEAMS as u32,
            angle_min_rad: -135f64.to_radians(),
            angle_increment_rad: 0.25f64.to_radians(),
            sensor_t_ms: k * 25,
            ..Default::default()
        });
        for (i, r) in s.ranges_mm.iter_mut().enumerate() {
            *r = 1000 + ((i as u64 * 7919 + k * 31) % 5000) as u32;
        }
        self.scan.publish_stamped(&mut s).expect("pub");
        self.veh
            .publish(&mut VehicleState {
                x_m: [if bad { nan } else { x }, 0.0, -1.0],
                q_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            })
            .expect("pub");
        let mut m = Box::new(ObstacleMap {
            n: MAX_BEAMS as u32,
            n_valid: 0,
            ..Default::default()
        });
        for (i, p) in m.xy_m.iter_mut().enumerate() {
            *p = if i % 5 == 0 {
                [f32::NAN, f32::NAN]
            } else {
                [
                    1.0 + (i as f32 * 0.37 + k as f32).sin(),
                    (i as f32 * 0.011).cos(),
                ]
            };
        }
        self.map.publish(&mut m).expect("pub");
        self.vel
            .publish(&mut ObstacleVelocity {
                v_ob_mps: [-0.1 * x, 0.0, 0.0],
                d_min_m: if bad { f64::INFINITY } else { 1.0 + x },
                yaw_target_rad: nan,
                laser_ok: 1,
                ..Default::default()
            })
            .expect("pub");
        self.sp
            .publish(&mut TrajectorySetpoint {
                x_d_m: [x, 0.0, -1.0],
                mode: 1,
                ..Default::default()
            })
            .expect("pub");
        self.att
            .publish(&mut AttitudeCommand {
                q_d_wxyz: [1.0, 0.0, 0.0, 0.0],
                thrust_n: if bad { f64::NEG_INFINITY } else { 14.7 },
                ..Default::default()
            })
            .expect("pub");
        self.sup
            .publish(&mut SupervisorState {
                mode: 1,
                faults: k as u32,
                ..Default::default()
            })
            .expect("pub");
        self.health
            .publish(&mut ServiceHealth {
                service: 2,
                cycles: k,
                pid: 4242,
                rate_hz: 1000.0,
                ..Default::default()
            })
            .expect("pub");
        self.link
            .publish(&mut LinkState {
                side: LinkState::VEHICLE,
                peer_ok: 1,
                rx_msgs: k,
                clock_offset_ns: -(k as i64) * 1000,
                loss_ratio: if bad { nan } else { 0.1 },
                ..Default::default()
            })
            .expect("pub");
    }

    /// Samples published per topic name.
    pub fn published(&self) -> Vec<(&'static str, u64)> {
        vec![
            (JOYSTICK_SETPOINT.name, self.joy.sent()),
            (DEVICE_STATE.name, self.dev.sent()),
            (DEVICE_COMMAND.name, self.cmd.sent()),
            (HAPTIC_STATE.name, self.hap.sent()),
            (LASER_SCAN.name, self.scan.sent()),
            (VEHICLE_STATE.name, self.veh.sent()),
            (OBSTACLE_MAP.name, self.map.sent()),
            (OBSTACLE_VELOCITY.name, self.vel.sent()),
            (TRAJECTORY_SETPOINT.name, self.sp.sent()),
            (ATTITUDE_COMMAND.name, self.att.sent()),
            (SUPERVISOR_STATE.name, self.sup.sent()),
            (SERVICE_HEALTH.name, self.health.sent()),
            (LINK_STATE.name, self.link.sent()),
        ]
    }
}

/// Publishes `rounds` rounds, one every `period_ms`. A late round is not
/// caught up with a burst (as the real-time loops skip a missed deadline):
/// a burst of three samples within microseconds would overflow a 2-sample
/// subscriber buffer whatever the recorder's poll rate.
pub fn publish_rounds(w: &mut World, from: u64, rounds: u64, period_ms: u64) {
    let period = Duration::from_millis(period_ms);
    let mut next = Instant::now();
    for k in from..from + rounds {
        w.round(k);
        next += period;
        let now = Instant::now();
        match next.checked_duration_since(now) {
            Some(d) => std::thread::sleep(d),
            None => next = now + period,
        }
    }
}

/// Fails (never skips) when the official Python reader is missing.
pub fn require_python_mcap() {
    let ok = Command::new("python3")
        .args(["-c", "import mcap.reader, zstandard"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "the official Python MCAP reader is required: `pip install mcap==1.6.0` (.ci/run installs it)"
    );
}

/// The Python side: reads each file with the official `mcap` reader and
/// prints, as JSON, per file: whether it has a summary, the summary's
/// per-channel counts, and the per-topic counts of the messages it
/// iterated (each decoded as JSON and checked against its channel's
/// encoding and schema, publish_time == t_ns). `stream` = read with the
/// non-seeking reader and stop cleanly at a truncation.
pub const PY_READER: &str = r#"
import json, sys
from mcap.reader import make_reader, NonSeekingReader
from mcap.exceptions import McapError
stream = sys.argv[1] == "stream"
result = []
for path in sys.argv[2:]:
    f = open(path, "rb")
    reader = NonSeekingReader(f) if stream else make_reader(f)
    counts, problems, truncated = {}, [], None
    summary = None
    if not stream:
        summary = reader.get_summary()
    nan_nulls, infs = 0, 0
    try:
        # file order: a log-time-ordered read of a stream sorts the whole
        # file first and yields nothing when its end is cut
        for schema, channel, message in reader.iter_messages(log_time_order=not stream):
            if channel.message_encoding != "json" or schema is None or schema.encoding != "jsonschema":
                problems.append("encoding %s %s" % (channel.topic, channel.message_encoding))
            sch = json.loads(schema.data)
            d = json.loads(message.data)
            missing = [k for k in sch["required"] if k not in d]
            if missing:
                problems.append("%s missing %s" % (channel.topic, missing))
            if d["t_ns"] != message.publish_time:
                problems.append("%s publish_time %d != t_ns %d" % (channel.topic, message.publish_time, d["t_ns"]))
            if message.log_time < message.publish_time:
                problems.append("%s log_time before publish_time" % channel.topic)
            if "_inf" in d:
                infs += len(d["_inf"])
            nan_nulls += json.dumps(d).count("null")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    except Exception as e:  # a file cut short by a crash ends in EndOfFile
        truncated = "%s: %s" % (type(e).__name__, e)
    entry = {"path": path, "counts": counts, "problems": problems[:10],
             "truncated": truncated, "infs": infs, "nulls": nan_nulls}
    if summary is not None:
        entry["summary_counts"] = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        entry["summary_channels"] = sorted(ch.topic for ch in summary.channels.values())
        entry["summary_schemas"] = sorted(s.name for s in summary.schemas.values())
    result.append(entry)
print(json.dumps(result))
"#;

/// Runs [`PY_READER`] over `files`.
pub fn python_read(files: &[PathBuf], stream: bool) -> Vec<Value> {
    let out = Command::new("python3")
        .arg("-c")
        .arg(PY_READER)
        .arg(if stream { "stream" } else { "seek" })
        .args(files)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "python mcap reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("python output is JSON");
    v.as_array().expect("list").clone()
}

/// The MCAP files listed in recording.json, in order.
pub fn files_of(out: &Path, index: &Value) -> Vec<PathBuf> {
    index["files"]
        .as_array()
        .expect("files")
        .iter()
        .map(|f| out.join(f["path"].as_str().expect("path")))
        .collect()
}
