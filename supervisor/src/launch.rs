//! Process management: find (or build) the service binaries, start each
//! service as a child process, reap children with `waitpid` (so iceoryx2 sees
//! a dead process as dead), and stop them in order.

use anyhow::{bail, Context, Result};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Binary name of a service (`haptop-<name>`), as installed by deploy/.
pub fn binary_name(service: &str) -> String {
    format!("haptop-{service}")
}

/// Finds the directory holding the service binaries: the directory of the
/// running `haptop`. When run through cargo (`cargo run`, `cargo test`), the
/// workspace's binaries are built first — a no-op when they are up to date — so
/// `cargo run --release -- sim wall` works from a fresh clone.
pub fn binary_dir(needed: &[&str], quiet: bool) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the haptop executable")?;
    let dir = exe
        .parent()
        .context("the haptop executable has no parent directory")?
        .to_path_buf();
    // `target/<profile>/deps/…` for test binaries: the bins are one level up.
    let dir = if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().unwrap_or(&dir).to_path_buf()
    } else {
        dir
    };
    if let Ok(cargo) = std::env::var("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        let manifest = workspace_manifest();
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--workspace", "--bins"]);
        if release {
            cmd.arg("--release");
        }
        if let Some(m) = &manifest {
            cmd.arg("--manifest-path").arg(m);
        }
        if quiet {
            cmd.arg("--quiet");
        }
        if !quiet {
            eprintln!(
                "haptop: building the service binaries (cargo build --workspace --bins{})",
                if release { " --release" } else { "" }
            );
        }
        let st = cmd
            .status()
            .context("running cargo to build the service binaries")?;
        if !st.success() {
            bail!("building the service binaries failed ({st})");
        }
    }
    let missing: Vec<String> = needed
        .iter()
        .map(|s| binary_name(s))
        .filter(|b| !dir.join(b).is_file())
        .collect();
    if !missing.is_empty() {
        bail!(
            "service binaries missing next to {}: {} (build them with `cargo build --release --workspace --bins`, or install with deploy/install.sh)",
            exe.display(),
            missing.join(", ")
        );
    }
    Ok(dir)
}

/// The workspace's Cargo.toml, when this binary was built from a checkout.
fn workspace_manifest() -> Option<PathBuf> {
    let m = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()?
        .join("Cargo.toml");
    m.is_file().then_some(m)
}

/// A running service: a child of this supervisor, or a process adopted from
/// a predecessor supervisor that died (`haptop supervise --adopt`). An
/// adopted process is the front's child (it is the subreaper), so its exit
/// is seen through a pidfd and its status is not ours to read.
pub struct Proc {
    pub name: String,
    kind: ProcKind,
}

enum ProcKind {
    Child(Child),
    Adopted {
        pid: u32,
        pidfd: std::os::fd::OwnedFd,
    },
}

/// The status reported for an adopted process once it has exited: its real
/// status went to its parent (wait status of "killed by SIGKILL", so that it
/// never reads as a success).
fn adopted_exit_status() -> ExitStatus {
    use std::os::unix::process::ExitStatusExt;
    ExitStatus::from_raw(libc::SIGKILL)
}

impl Proc {
    pub fn pid(&self) -> u32 {
        match &self.kind {
            ProcKind::Child(c) => c.id(),
            ProcKind::Adopted { pid, .. } => *pid,
        }
    }

    /// Adopts the running process `pid` if it is a live `haptop-<name>`
    /// (checked by its command line, so a recycled pid is not adopted).
    pub fn adopt(name: &str, pid: u32) -> Option<Proc> {
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let argv0 = cmdline.split(|b| *b == 0).next()?;
        let want = binary_name(name);
        if !argv0.ends_with(want.as_bytes()) {
            return None;
        }
        // SAFETY: pidfd_open(2) takes a pid and flags and returns a new fd.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        if fd < 0 {
            return None;
        }
        // SAFETY: a fresh descriptor this function owns.
        let pidfd =
            unsafe { <std::os::fd::OwnedFd as std::os::fd::FromRawFd>::from_raw_fd(fd as i32) };
        let p = Proc {
            name: name.to_string(),
            kind: ProcKind::Adopted { pid, pidfd },
        };
        // a zombie is not alive
        (!p.adopted_exited(0)).then_some(p)
    }

    /// Adopted: whether the process has exited, waiting up to `ms`.
    fn adopted_exited(&self, ms: i32) -> bool {
        let ProcKind::Adopted { pidfd, .. } = &self.kind else {
            return false;
        };
        use std::os::fd::AsRawFd;
        let mut pfd = libc::pollfd {
            fd: pidfd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: poll(2) on one pollfd this function owns; a pidfd becomes
        // readable when its process exits.
        let n = unsafe { libc::poll(&mut pfd, 1, ms) };
        n > 0 && pfd.revents != 0
    }

    /// Whether this process was adopted from a predecessor supervisor.
    pub fn is_adopted(&self) -> bool {
        matches!(self.kind, ProcKind::Adopted { .. })
    }

    /// Waits for the exit (a child is reaped).
    pub fn wait(&mut self) -> Option<ExitStatus> {
        match &mut self.kind {
            ProcKind::Child(c) => c.wait().ok(),
            ProcKind::Adopted { .. } => {
                while !self.adopted_exited(100) {}
                Some(adopted_exit_status())
            }
        }
    }
}

/// Starts `dir/haptop-<name> args…` in its own process group, so that a
/// terminal's Ctrl-C reaches the supervisor, which then stops the services in
/// order, rather than every process at once.
pub fn spawn(dir: &Path, name: &str, args: &[String], log: Option<&Path>) -> Result<Proc> {
    let bin = dir.join(binary_name(name));
    let mut cmd = Command::new(&bin);
    cmd.args(args).stdin(Stdio::null()).process_group(0);
    if let Some(log) = log {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("opening {}", log.display()))?;
        cmd.stdout(f.try_clone()?).stderr(f);
    }
    let child = cmd
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    Ok(Proc {
        name: name.to_string(),
        kind: ProcKind::Child(child),
    })
}

/// Sends `sig` to a process (ignoring a process that is already gone).
pub fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) with a pid we started; no memory is touched.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// Reaps `p` if it has exited.
pub fn try_reap(p: &mut Proc) -> Option<ExitStatus> {
    match &mut p.kind {
        ProcKind::Child(c) => c.try_wait().ok().flatten(),
        ProcKind::Adopted { .. } => p.adopted_exited(0).then(adopted_exit_status),
    }
}

/// Stops every process: SIGTERM, then SIGKILL after `grace`; reaps all.
/// Returns each one's exit status.
pub fn stop_all(procs: &mut [Proc], grace: Duration) -> Vec<(String, Option<ExitStatus>)> {
    for p in procs.iter_mut() {
        if try_reap(p).is_none() {
            signal(p.pid(), libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + grace;
    let mut out: Vec<(String, Option<ExitStatus>)> =
        procs.iter().map(|p| (p.name.clone(), None)).collect();
    loop {
        let mut all = true;
        for (i, p) in procs.iter_mut().enumerate() {
            if out[i].1.is_none() {
                out[i].1 = try_reap(p);
                all &= out[i].1.is_some();
            }
        }
        if all {
            return out;
        }
        if Instant::now() >= deadline {
            for (i, p) in procs.iter_mut().enumerate() {
                if out[i].1.is_none() {
                    signal(p.pid(), libc::SIGKILL);
                    out[i].1 = p.wait();
                }
            }
            return out;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Process CPU time (user + system) of a live process from /proc \[ns\].
pub fn proc_cpu_time_ns(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which is in parentheses and may contain spaces.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    // SAFETY: sysconf has no memory-safety preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as u64 } else { 100 };
    Some((utime + stime) * 1_000_000_000 / hz)
}

/// Front-process signal flag (SIGINT/SIGTERM), for an orderly stop.
pub mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};
    static FLAG: AtomicBool = AtomicBool::new(false);

    extern "C" fn on_signal(_: libc::c_int) {
        FLAG.store(true, Ordering::SeqCst);
    }

    /// Installs the handler for SIGINT and SIGTERM.
    pub fn install() {
        // SAFETY: the handler only stores to an atomic (async-signal-safe).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
            libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
        }
    }

    pub fn requested() -> bool {
        FLAG.load(Ordering::SeqCst)
    }
}

/// Restarts of the supervisor the front allows within [`SUPERVISOR_WINDOW`]
/// before it gives up and stops the flight.
pub const SUPERVISOR_MAX_RESTARTS: usize = 3;
pub const SUPERVISOR_WINDOW: Duration = Duration::from_secs(60);

/// One event of the front's watch over its supervisor
/// (`out/front_events.json`).
#[derive(serde::Serialize)]
struct FrontEvent {
    /// CLOCK_MONOTONIC \[ns\].
    t_ns: u64,
    /// `supervisor-died`, `supervisor-restarted`, `supervisor-given-up`.
    kind: &'static str,
    pid: u32,
    detail: String,
}

/// The front's watch over the supervisor (spawn mode). The front is the
/// child subreaper, so the services of a supervisor that dies are
/// re-parented to it (and reaped by it), not to init. A supervisor that dies
/// of a signal or a panic is restarted with `--adopt`: it takes over the
/// running services (pids.json) without touching the flight, up to
/// [`SUPERVISOR_MAX_RESTARTS`] times in [`SUPERVISOR_WINDOW`]. Ctrl-C is
/// forwarded as SIGTERM. Returns the supervisor's final status and whether
/// the flight was interrupted. At the end no process the front inherited is
/// left running.
pub fn supervise_supervisor(
    cmd: &mut Command,
    out: &Path,
    quiet: bool,
) -> Result<(ExitStatus, bool)> {
    use std::os::unix::process::ExitStatusExt;
    // SAFETY: prctl(2) with integer arguments only.
    if unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) } != 0 {
        eprintln!("haptop: warning: cannot become the child subreaper; a supervisor that dies cannot be replaced");
    }
    let mut pid = cmd.spawn().context("starting the supervisor")?.id();
    let mut events: Vec<FrontEvent> = Vec::new();
    let mut restarts: Vec<Instant> = Vec::new();
    let mut forwarded = false;
    let mut adopt_flag = false;
    let status = 'watch: loop {
        // reap every child that ended: the supervisor, or an inherited orphan
        loop {
            let mut st: libc::c_int = 0;
            // SAFETY: waitpid(2) writes the status it is given.
            let r = unsafe { libc::waitpid(-1, &mut st, libc::WNOHANG) };
            if r <= 0 {
                break;
            }
            if r as u32 != pid {
                continue;
            }
            let status = ExitStatus::from_raw(st);
            let died = status.signal().is_some() || status.code() == Some(101);
            if forwarded || !died {
                break 'watch status;
            }
            let now = Instant::now();
            events.push(FrontEvent {
                t_ns: haptop_runtime::now_ns(),
                kind: "supervisor-died",
                pid,
                detail: status.to_string(),
            });
            restarts.retain(|t| now.duration_since(*t) < SUPERVISOR_WINDOW);
            if restarts.len() >= SUPERVISOR_MAX_RESTARTS {
                eprintln!(
                    "haptop: ALARM: the supervisor died {} times within {} s; stopping the flight",
                    restarts.len() + 1,
                    SUPERVISOR_WINDOW.as_secs()
                );
                events.push(FrontEvent {
                    t_ns: haptop_runtime::now_ns(),
                    kind: "supervisor-given-up",
                    pid,
                    detail: String::new(),
                });
                break 'watch status;
            }
            restarts.push(now);
            if !adopt_flag {
                cmd.arg("--adopt");
                adopt_flag = true;
            }
            match cmd.spawn() {
                Ok(c) => {
                    let old = pid;
                    pid = c.id();
                    events.push(FrontEvent {
                        t_ns: haptop_runtime::now_ns(),
                        kind: "supervisor-restarted",
                        pid,
                        detail: format!("pid {old} died ({status}); pid {pid} adopts the services"),
                    });
                    if !quiet {
                        eprintln!("haptop: supervisor pid {old} died ({status}); restarted as pid {pid}, adopting the running services");
                    }
                }
                Err(e) => {
                    eprintln!("haptop: ALARM: cannot restart the supervisor: {e}");
                    break 'watch status;
                }
            }
        }
        if crate::launch::interrupt::requested() && !forwarded {
            signal(pid, libc::SIGTERM);
            forwarded = true;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    if !events.is_empty() {
        let _ = std::fs::write(
            out.join("front_events.json"),
            serde_json::to_string_pretty(&events).unwrap_or_default() + "\n",
        );
    }
    stop_inherited(Duration::from_secs(3));
    Ok((status, forwarded))
}

/// Stops and reaps every process still parented to this one (what a dead
/// supervisor left behind: services, cyclictest).
fn stop_inherited(grace: Duration) {
    let me = std::process::id();
    let children = || -> Vec<u32> {
        let Ok(dir) = std::fs::read_dir("/proc") else {
            return Vec::new();
        };
        dir.flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
            .filter(|pid| {
                std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .ok()
                    .and_then(|s| {
                        let rest = s.get(s.rfind(')')? + 2..)?.to_string();
                        rest.split_whitespace().nth(1)?.parse::<u32>().ok()
                    })
                    == Some(me)
            })
            .collect()
    };
    let reap = || loop {
        let mut st: libc::c_int = 0;
        // SAFETY: waitpid(2) writes the status it is given.
        if unsafe { libc::waitpid(-1, &mut st, libc::WNOHANG) } <= 0 {
            break;
        }
    };
    reap();
    let left = children();
    if left.is_empty() {
        return;
    }
    for p in &left {
        signal(*p, libc::SIGTERM);
    }
    let end = Instant::now() + grace;
    while Instant::now() < end && !children().is_empty() {
        reap();
        std::thread::sleep(Duration::from_millis(10));
    }
    for p in children() {
        signal(p, libc::SIGKILL);
    }
    std::thread::sleep(Duration::from_millis(20));
    reap();
    // an inherited cyclictest (a dead supervisor's reference run) that had
    // to be killed leaves its shared-memory statistics behind
    for p in left {
        crate::reference::remove_shm_of(p);
    }
}
