//! Shared helpers of the end-to-end tests: build and locate the binaries,
//! give each test its own iceoryx2 domain, run `haptop`, and clean up after
//! it by pid and by domain.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// Real-time flights must not share the two cores with each other: one at a time.
pub fn flight_lock() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The workspace's target profile directory holding the binaries, built once.
pub fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let exe = std::env::current_exe().expect("test exe");
        // target/<profile>/deps/<test>
        let dir = exe
            .parent()
            .and_then(|d| d.parent())
            .expect("target dir")
            .to_path_buf();
        // HAPTOP_E2E_PREBUILT=1: test the binaries already in the target
        // directory (built by hand, e.g. `cargo build --release --bins -p …`).
        if std::env::var_os("HAPTOP_E2E_PREBUILT").is_some_and(|v| v == "1") {
            return dir;
        }
        let release = dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--workspace",
            "--bins",
            "--quiet",
            "--manifest-path",
        ])
        .arg(&manifest);
        if release {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("running cargo build");
        assert!(st.success(), "building the binaries failed");
        dir
    })
}

pub fn haptop() -> PathBuf {
    bin_dir().join("haptop")
}

/// A fresh output directory and iceoryx2 domain for one test.
pub struct Flight {
    pub out: PathBuf,
    pub domain: String,
}

impl Flight {
    pub fn new(tag: &str) -> Flight {
        let out = std::env::temp_dir().join(format!("haptop-e2e-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).expect("out dir");
        Flight {
            out,
            domain: format!("hte2e_{tag}_{}_", std::process::id()),
        }
    }

    /// The ground station's domain when the flight runs with `--link`
    /// (`haptop sim` derives it from the vehicle's).
    pub fn ground_domain(&self) -> String {
        format!("{}gs_", self.domain)
    }

    /// The `wall` scenario flown for `duration_s` instead of its 14 s (the
    /// operator's inputs unchanged, then rest), written into the flight's
    /// directory as `name`.toml; returns its path.
    pub fn wall_lasting(&self, duration_s: u32, name: &str) -> String {
        let wall = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/wall.toml"),
        )
        .unwrap();
        assert!(wall.contains("duration_s = 14.0"));
        let scen = self.out.join(format!("{name}.toml"));
        std::fs::write(
            &scen,
            wall.replace("duration_s = 14.0", &format!("duration_s = {duration_s}.0"))
                .replace("name = \"wall\"", &format!("name = \"{name}\"")),
        )
        .unwrap();
        scen.display().to_string()
    }

    /// `haptop sim SCENARIO --out … --vehicle-domain …` as a child.
    pub fn start(&self, scenario: &str, extra: &[&str]) -> Child {
        self.start_exe(&haptop(), scenario, extra)
    }

    /// The same with another `haptop` executable (whose directory holds the
    /// service binaries it starts).
    ///
    /// Without a `--link…` or `--keys` flag in `extra` the flight is
    /// `--one-domain` (both sides in the vehicle's domain, no link): the
    /// supervisor's and the devices' tests judge those parts alone;
    /// `tests/link.rs` flies the two domains over the link.
    pub fn start_exe(&self, exe: &Path, scenario: &str, extra: &[&str]) -> Child {
        let linked = extra
            .iter()
            .any(|a| a.starts_with("--link") || *a == "--keys");
        let mut cmd = Command::new(exe);
        if exe != haptop() {
            // A copied `haptop` flies the binaries next to it: under cargo
            // (CARGO set) it would otherwise rebuild the workspace in the
            // profile its directory is not named after.
            cmd.env_remove("CARGO");
        }
        cmd.args(["sim", scenario, "--quiet", "--out"])
            .arg(&self.out)
            .arg("--vehicle-domain")
            .arg(&self.domain)
            .args(if linked {
                &[][..]
            } else {
                &["--one-domain"][..]
            })
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting haptop")
    }

    /// `file` of the flight's output, or why it cannot be read as JSON.
    pub fn try_json(&self, file: &str) -> Result<serde_json::Value, String> {
        let p = self.out.join(file);
        let t = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        serde_json::from_str(&t).map_err(|e| format!("{}: {e}", p.display()))
    }

    pub fn json(&self, file: &str) -> serde_json::Value {
        self.try_json(file).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The service pids of the running flight, once the supervisor wrote them.
    pub fn wait_for_pids(&self, timeout: Duration) -> Vec<(String, u32)> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(t) = std::fs::read_to_string(self.out.join("pids.json")) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
                    if let Some(m) = v.as_object() {
                        return m
                            .iter()
                            .filter_map(|(k, v)| v.as_u64().map(|p| (k.clone(), p as u32)))
                            .collect();
                    }
                }
            }
            assert!(
                Instant::now() < end,
                "no pids.json in {}",
                self.out.display()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Flight {
    /// Whatever the test did: no process of this flight and no iceoryx2
    /// resource of its domain outlives it.
    fn drop(&mut self) {
        if let Ok(t) = std::fs::read_to_string(self.out.join("pids.json")) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
                for pid in v
                    .as_object()
                    .into_iter()
                    .flatten()
                    .filter_map(|(_, p)| p.as_u64())
                {
                    if alive(pid as u32) {
                        // SAFETY: kill(2) on a pid this test's flight started.
                        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
                    }
                }
            }
        }
        let _ = haptop_runtime::remove_all_resources(&self.domain);
        // the ground station's own domain of a flight with the link
        let _ = haptop_runtime::remove_all_resources(&self.ground_domain());
    }
}

/// True while `pid` names a live (not zombie) process.
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => s
            .rsplit(')')
            .next()
            .map(|r| !r.trim_start().starts_with('Z'))
            .unwrap_or(false),
        Err(_) => false,
    }
}

/// `/proc/<pid>/comm`.
pub fn comm(pid: u32) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/comm"))
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// Waits for a child with a timeout; kills it if it overruns.
pub fn wait_timeout(child: &mut Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let end = Instant::now() + timeout;
    loop {
        if let Ok(Some(st)) = child.try_wait() {
            return Some(st);
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A check's value from a summary.
pub fn check(summary: &serde_json::Value, name: &str) -> f64 {
    summary["checks"]
        .as_array()
        .and_then(|a| a.iter().find(|c| c["name"] == name))
        .and_then(|c| c["value"].as_f64())
        .unwrap_or_else(|| panic!("no check {name} in {summary}"))
}

/// The machine-wide lock of real-time flights (`flock /tmp/haptop-flight.lock`,
/// the same lock hand-run flights take): held until the returned file drops.
pub fn file_flight_lock() -> std::fs::File {
    use std::os::fd::AsRawFd;
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open("/tmp/haptop-flight.lock")
        .expect("opening /tmp/haptop-flight.lock");
    // SAFETY: flock(2) on a descriptor this function owns.
    let rc = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) };
    assert_eq!(rc, 0, "flock /tmp/haptop-flight.lock failed");
    f
}

// --- A finished flight as the supervisor recorded it (events.json,
// supervisor_trace.csv, summary.json), for the fault tests.

pub const MS: u64 = 1_000_000;

pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a pid of this test's flight.
    unsafe { libc::kill(pid as i32, sig) };
}

pub struct Run {
    pub events: Vec<serde_json::Value>,
    pub summary: serde_json::Value,
    pub trace: Vec<TraceRow>,
    pub stderr: String,
}

/// One row of `supervisor_trace.csv` (CLOCK_MONOTONIC \[ns\]).
#[derive(Debug, Clone, Copy)]
pub struct TraceRow {
    /// The supervisor's check.
    pub t: u64,
    /// The vehicle position and its acquisition time (through TIMESYNC).
    pub x: [f64; 3],
    pub x_t: u64,
    /// The newest trajectory setpoint's x_d; the setpoints' mode and the
    /// publication time of the first one with it.
    pub x_d: [f64; 3],
    pub sp_mode: u8,
    pub sp_mode_since: u64,
    /// The mode the supervisor published.
    pub mode: u8,
}

pub fn finish(f: &Flight, child: std::process::Child) -> Run {
    finish_within(f, child, Duration::from_secs(60))
}

pub fn finish_within(f: &Flight, mut child: std::process::Child, limit: Duration) -> Run {
    let st = wait_timeout(&mut child, limit).expect("flight timed out");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        f.out.join("events.json").is_file(),
        "no events.json ({st}):\n{stderr}"
    );
    let ev = f.json("events.json");
    let trace = std::fs::read_to_string(f.out.join("supervisor_trace.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let n = |i: usize| v[i].parse::<f64>().unwrap_or(f64::NAN);
            let u = |i: usize| v[i].parse::<u64>().unwrap();
            TraceRow {
                t: u(0),
                x: [n(1), n(2), n(3)],
                x_d: [n(4), n(5), n(6)],
                mode: v[7].parse().unwrap(),
                x_t: u(8),
                sp_mode: v[9].parse().unwrap(),
                sp_mode_since: u(10),
            }
        })
        .collect();
    Run {
        events: ev["events"].as_array().cloned().unwrap_or_default(),
        summary: f.json("summary.json"),
        trace,
        stderr,
    }
}

impl Run {
    pub fn first(&self, kind: &str, service: &str, after_ns: u64) -> Option<&serde_json::Value> {
        self.events.iter().find(|e| {
            e["kind"] == kind && e["service"] == service && e["t_ns"].as_u64().unwrap() >= after_ns
        })
    }
    pub fn mode_event(&self, mode: &str, after_ns: u64) -> Option<&serde_json::Value> {
        self.events.iter().find(|e| {
            e["kind"] == "mode" && e["mode"] == mode && e["t_ns"].as_u64().unwrap() >= after_ns
        })
    }
    /// Max |x − x_d| in [a, b].
    pub fn max_tracking(&self, a: u64, b: u64) -> f64 {
        self.trace
            .iter()
            .filter(|r| r.t >= a && r.t <= b && r.x_d[0].is_finite())
            .map(|r| dist(r.x, r.x_d))
            .fold(0.0, f64::max)
    }
    /// The vehicle samples in the trace, once each, in acquisition order.
    fn vehicle_samples(&self) -> Vec<(u64, [f64; 3])> {
        let mut v: Vec<(u64, [f64; 3])> = self.trace.iter().map(|r| (r.x_t, r.x)).collect();
        v.sort_by_key(|s| s.0);
        v.dedup_by_key(|s| s.0);
        v
    }
    /// Where the vehicle was at `t` \[ns\]: interpolated between the two
    /// vehicle samples acquired around it (by their own acquisition time,
    /// not by when the supervisor saw them, which is a few ms later).
    /// When they are more than 20 ms (four telemetry periods) apart, or
    /// none came after `t`, the newest sample before `t` if it is at most
    /// 10 ms older than `t`: a telemetry gap (killing the controller, which
    /// bridges MAVLink, makes one) is not interpolated across. None when
    /// there is no sample that close.
    pub fn position_at(&self, t: u64) -> Option<[f64; 3]> {
        let v = self.vehicle_samples();
        let before = |i: usize| {
            let (t0, x0) = v[i];
            (t.saturating_sub(t0) <= 10 * MS).then_some(x0)
        };
        let Some(i) = v.iter().position(|s| s.0 >= t) else {
            return before(v.len().checked_sub(1)?);
        };
        if i == 0 || v[i].0 == t {
            return Some(v[i].1);
        }
        let (t0, x0) = v[i - 1];
        let (t1, x1) = v[i];
        if t1 - t0 > 20 * MS {
            return before(i - 1);
        }
        let f = (t - t0) as f64 / (t1 - t0) as f64;
        Some([0, 1, 2].map(|k| x0[k] + f * (x1[k] - x0[k])))
    }
    /// Max |x(t) − x(a)| over the vehicle samples acquired in [a, b] and
    /// the first one after `b`, with x(a) from [`Run::position_at`]: how far
    /// the vehicle went from where it was at `a`. The sample after `b`
    /// covers a window without telemetry (a killed controller bridges no
    /// MAVLink until it is back at `b`): it says where the vehicle got to.
    pub fn max_displacement(&self, a: u64, b: u64) -> f64 {
        let Some(x0) = self.position_at(a) else {
            return f64::NAN;
        };
        let v = self.vehicle_samples();
        let after = v.iter().find(|s| s.0 > b);
        v.iter()
            .filter(|s| s.0 >= a && s.0 <= b)
            .chain(after)
            .map(|s| dist(s.1, x0))
            .fold(0.0, f64::max)
    }
    /// The same with x(a) taken as the supervisor's newest sample at its
    /// check at `a` (older by the telemetry's age), as up to session 7.
    pub fn max_displacement_from_check(&self, a: u64, b: u64) -> f64 {
        let Some(x0) = self.trace.iter().find(|r| r.t >= a).map(|r| r.x) else {
            return f64::NAN;
        };
        self.trace
            .iter()
            .filter(|r| r.t >= a && r.t <= b)
            .map(|r| dist(r.x, x0))
            .fold(0.0, f64::max)
    }
    /// How long after `t` \[ns\] the trajectory generator published its
    /// first safe-hover setpoint \[ms\] (None: none in the trace).
    pub fn setpoint_safe_hover_after_ms(&self, t: u64) -> Option<f64> {
        self.trace
            .iter()
            .find(|r| r.sp_mode_since >= t && r.sp_mode == ipc_types::Mode::SafeHover as u8)
            .map(|r| (r.sp_mode_since - t) as f64 * 1e-6)
    }
    /// The safe-hover hold of issue 5 from the mode event `hover` to
    /// `resume_t`, printed under `label` with how it came about: max
    /// displacement from where the vehicle was at the event, the same from
    /// the supervisor's (older) sample at that check, and how long after
    /// the supervisor published the mode the trajectory generator's first
    /// safe-hover setpoint was out. Returns the first.
    pub fn hold(&self, label: &str, hover: &serde_json::Value, resume_t: u64) -> f64 {
        let hover_t = hover["t_ns"].as_u64().unwrap();
        let published = hover["published_ns"].as_u64().unwrap();
        let hold = self.max_displacement(hover_t, resume_t);
        eprintln!(
            "{label}: hold {hold:.4} m from the position at safe-hover entry ({:.4} m from the sample the supervisor had then); safe-hover setpoint {:.1} ms after the mode was published",
            self.max_displacement_from_check(hover_t, resume_t),
            self.setpoint_safe_hover_after_ms(published).unwrap_or(f64::NAN),
        );
        hold
    }
    /// Largest step of x_d between consecutive trace rows from 20 ms
    /// before to 200 ms after `resume_t` (a resume from safe hover must not
    /// make the setpoint jump).
    pub fn max_setpoint_step_around(&self, resume_t: u64) -> f64 {
        self.trace
            .windows(2)
            .filter(|w| w[1].t >= resume_t.saturating_sub(20 * MS) && w[1].t <= resume_t + 200 * MS)
            .filter(|w| w[0].x_d[0].is_finite())
            .map(|w| dist(w[0].x_d, w[1].x_d))
            .fold(0.0, f64::max)
    }
    pub fn collision(&self) -> bool {
        self.summary["collision"] == true
    }
}

pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

pub fn pid_of(f: &Flight, name: &str) -> u32 {
    f.wait_for_pids(Duration::from_secs(30))
        .into_iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("no {name} in pids.json"))
        .1
}

/// Sleeps until `t` after `t0`.
pub fn at(t0: Instant, s: f64) {
    let due = t0 + Duration::from_secs_f64(s);
    let now = Instant::now();
    if due > now {
        std::thread::sleep(due - now);
    }
}

// --- Cleanup of a flight whatever the test did, and what it leaves behind.

/// The front `haptop sim` child of a test: if the test ends (or panics)
/// while it still runs, it is stopped with everything it started — SIGINT
/// first (the front stops the flight in order), then SIGKILL to the front
/// and every process below it, by pid. Declare it after the [`Flight`] so
/// that it drops first: [`Flight`]'s drop then removes what is left of the
/// flight's iceoryx2 domains.
pub struct Front {
    pub child: Option<Child>,
}

impl Front {
    pub fn new(child: Child) -> Front {
        Front { child: Some(child) }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Waits for the front with a timeout; then its output. None: it did
    /// not end in time (it is then stopped as on drop).
    pub fn finish(
        &mut self,
        limit: Duration,
    ) -> Option<(std::process::ExitStatus, String, String)> {
        let mut child = self.child.take()?;
        match wait_timeout_keep(&mut child, limit) {
            Some(_) => {
                let out = child.wait_with_output().ok()?;
                Some((
                    out.status,
                    String::from_utf8_lossy(&out.stdout).into_owned(),
                    String::from_utf8_lossy(&out.stderr).into_owned(),
                ))
            }
            None => {
                self.child = Some(child);
                None
            }
        }
    }
}

impl Drop for Front {
    fn drop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        let front = child.id();
        signal(front, libc::SIGINT);
        if wait_timeout_keep(&mut child, Duration::from_secs(20)).is_some() {
            return;
        }
        for pid in descendants(front) {
            signal(pid, libc::SIGKILL);
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Waits up to `limit` for `child` to exit, without killing it.
fn wait_timeout_keep(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let end = Instant::now() + limit;
    loop {
        if let Ok(Some(st)) = child.try_wait() {
            return Some(st);
        }
        if Instant::now() > end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The parent pid of `pid` (None: gone).
pub fn ppid(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.get(stat.rfind(')')? + 2..)?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Every live process below `pid` (children, theirs, …).
pub fn descendants(pid: u32) -> Vec<u32> {
    let all: Vec<(u32, u32)> = std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p: u32 = e.file_name().to_str()?.parse().ok()?;
            Some((p, ppid(p)?))
        })
        .collect();
    let mut out = Vec::new();
    let mut frontier = vec![pid];
    while let Some(p) = frontier.pop() {
        for &(c, pp) in &all {
            if pp == p && !out.contains(&c) {
                out.push(c);
                frontier.push(c);
            }
        }
    }
    out
}

/// Live processes whose command line contains `needle` (`pid`, command
/// line with spaces), this test's own process excepted.
pub fn processes_mentioning(needle: &str) -> Vec<(u32, String)> {
    let me = std::process::id();
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p: u32 = e.file_name().to_str()?.parse().ok()?;
            if p == me || !alive(p) {
                return None;
            }
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            cmd.contains(needle).then_some((p, cmd))
        })
        .collect()
}

/// Waits until `path` exists (None: not within `limit`).
pub fn wait_for_file(path: &Path, limit: Duration) -> Option<()> {
    let end = Instant::now() + limit;
    while !path.exists() {
        if Instant::now() > end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(())
}

/// The `wall` scenario with `faults` (TOML `[[faults]]` tables) appended,
/// written into the flight's directory as `name`.toml; returns its path.
pub fn wall_with_faults(f: &Flight, name: &str, faults: &str) -> String {
    let wall = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/wall.toml"),
    )
    .unwrap();
    let scen = f.out.join(format!("{name}.toml"));
    std::fs::write(
        &scen,
        wall.replace("name = \"wall\"", &format!("name = \"{name}\"")) + "\n" + faults,
    )
    .unwrap();
    scen.display().to_string()
}
