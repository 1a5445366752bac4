//! systemd notification of every `Type=notify` unit: each flight service,
//! both link binaries, the flight recorder and the supervisor in systemd
//! mode (`haptop monitor`), started the way systemd starts the unit (`NOTIFY_SOCKET`,
//! `WATCHDOG_USEC`), sends `READY=1` and then `WATCHDOG=1` at half the
//! watchdog interval, and stops cleanly on SIGTERM.

use haptop_e2e::{bin_dir, file_flight_lock, flight_lock, haptop, wait_timeout};
use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The services that run on `haptop_runtime::ServiceLoop` (the laser driver
/// runs its own loop).
const SERVICES: [&str; 4] = ["haptic", "avoidance", "trajectory", "controller"];

/// `WATCHDOG_USEC` given to the services: pings are due every 100 ms.
const WATCHDOG_USEC: u64 = 200_000;

struct Run {
    child: Child,
    sock: UnixDatagram,
    path: PathBuf,
    domain: String,
}

impl Run {
    fn start(name: &str, watchdog_pid: Option<u32>) -> Run {
        Run::start_exe(name, &format!("haptop-{name}"), &[], &[], watchdog_pid)
    }

    /// `exe pre... --domain D args...` (`D` unique to `tag`) as systemd
    /// starts it.
    fn start_exe(
        tag: &str,
        exe: &str,
        pre: &[&str],
        args: &[&str],
        watchdog_pid: Option<u32>,
    ) -> Run {
        let tag = format!("{}_{}", tag.replace('-', "_"), std::process::id());
        let path = std::env::temp_dir().join(format!("haptop-notify-{tag}.sock"));
        let _ = std::fs::remove_file(&path);
        let sock = UnixDatagram::bind(&path).expect("binding the notify socket");
        sock.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let domain = format!("htnotify_{tag}_");
        let mut cmd = Command::new(bin_dir().join(exe));
        cmd.args(pre)
            .args(["--domain", &domain])
            .args(args)
            .env("NOTIFY_SOCKET", &path)
            .env("WATCHDOG_USEC", WATCHDOG_USEC.to_string())
            // The notification path does not depend on SCHED_FIFO; keep the
            // shared cores free.
            .env("HAPTOP_NO_RT", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        match watchdog_pid {
            Some(p) => cmd.env("WATCHDOG_PID", p.to_string()),
            None => cmd.env_remove("WATCHDOG_PID"),
        };
        let child = cmd.spawn().expect("starting the service");
        Run {
            child,
            sock,
            path,
            domain,
        }
    }

    /// Datagrams received until `until` returns true or `timeout` passes,
    /// with their arrival times.
    fn collect(
        &self,
        timeout: Duration,
        until: impl Fn(&[(Instant, String)]) -> bool,
    ) -> Vec<(Instant, String)> {
        let t0 = Instant::now();
        let mut got = Vec::new();
        let mut buf = [0u8; 256];
        while t0.elapsed() < timeout && !until(&got) {
            if let Ok(n) = self.sock.recv(&mut buf) {
                got.push((
                    Instant::now(),
                    String::from_utf8_lossy(&buf[..n]).to_string(),
                ));
            }
        }
        got
    }

    /// SIGTERM, a clean exit, and the domain cleaned.
    fn stop(mut self, name: &str) {
        // SAFETY: kill(2) on the child this test started.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let st = wait_timeout(&mut self.child, Duration::from_secs(10));
        if st.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            use std::io::Read;
            let _ = e.read_to_string(&mut err);
        }
        assert!(
            st.is_some_and(|s| s.success()),
            "{name}: no clean exit on SIGTERM ({st:?}); stderr:\n{err}"
        );
        let _ = haptop_runtime::remove_all_resources(&self.domain);
        let left = haptop_runtime::leftover_files(&self.domain);
        assert!(left.is_empty(), "{name}: files left: {left:?}");
        let _ = std::fs::remove_file(&self.path);
    }
}

fn watchdogs(m: &[(Instant, String)]) -> usize {
    m.iter().filter(|(_, s)| s.trim() == "WATCHDOG=1").count()
}

/// `READY=1` first and once, then at least 4 `WATCHDOG=1`, no more often
/// than at half the watchdog interval; then a clean SIGTERM stop.
fn ready_then_periodic_watchdog(name: &str, run: Run) {
    let t0 = Instant::now();
    // Generous bounds: the VM stalls every process for up to 100 ms.
    let msgs = run.collect(Duration::from_secs(20), |m| watchdogs(m) >= 4);
    let first = msgs.first().map(|(_, s)| s.trim().to_string());
    assert_eq!(
        first.as_deref(),
        Some("READY=1"),
        "{name}: first notification {msgs:?}"
    );
    assert_eq!(
        msgs.iter().filter(|(_, s)| s.trim() == "READY=1").count(),
        1,
        "{name}: {msgs:?}"
    );
    let n = watchdogs(&msgs);
    assert!(n >= 4, "{name}: {n} WATCHDOG=1 in 20 s: {msgs:?}");
    // At half the watchdog interval, not every cycle: between the first
    // and the last ping at most one per 100 ms (+1 for the edges; a
    // stall only makes pings rarer).
    let pings: Vec<Instant> = msgs
        .iter()
        .filter(|(_, s)| s.trim() == "WATCHDOG=1")
        .map(|(t, _)| *t)
        .collect();
    let span = pings[pings.len() - 1] - pings[0];
    let max = span.as_micros() as u64 / (WATCHDOG_USEC / 2) + 2;
    assert!(
        (pings.len() as u64) <= max,
        "{name}: {} pings in {span:?}, at most {max} at half of {WATCHDOG_USEC} us",
        pings.len()
    );
    run.stop(name);
    eprintln!(
        "{name}: READY=1 then {} WATCHDOG=1 over {span:?}; whole run {:?}",
        pings.len(),
        t0.elapsed()
    );
}

#[test]
fn every_flight_service_sends_ready_then_periodic_watchdog() {
    let _l = flight_lock();
    let waited = Instant::now();
    let _f = file_flight_lock();
    eprintln!("waited {:?} for /tmp/haptop-flight.lock", waited.elapsed());
    for name in SERVICES {
        ready_then_periodic_watchdog(name, Run::start(name, None));
    }
}

/// A free UDP port on loopback (bound, read, released).
fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free UDP port")
        .port()
}

/// The link binaries (`haptop@uav-link`, `haptop@gs-link`): READY=1 once
/// their iceoryx2 ports and Zenoh session exist, WATCHDOG=1 from the bridge
/// loop. Each runs alone: the vehicle end listens on a free port with no
/// ground station, the ground end dials a port where nothing listens (Zenoh
/// keeps retrying in the background; the loop runs regardless).
#[test]
fn both_link_binaries_send_ready_then_periodic_watchdog() {
    let _l = flight_lock();
    let _f = file_flight_lock();
    let keys = std::env::temp_dir().join(format!("haptop-notify-keys-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&keys);
    let out = Command::new(haptop())
        .args(["keys", "--out"])
        .arg(&keys)
        .args(["--vehicle-id", "uav1"])
        .output()
        .expect("running haptop keys");
    assert!(out.status.success(), "haptop keys: {out:?}");
    let k = keys.display().to_string();
    let listen = format!("quic/127.0.0.1:{}", free_udp_port());
    let nobody = format!("quic/127.0.0.1:{}", free_udp_port());
    ready_then_periodic_watchdog(
        "uav-link",
        Run::start_exe(
            "uav-link",
            "haptop-uav-link",
            &[],
            &["--keys", &k, "--listen", &listen],
            None,
        ),
    );
    ready_then_periodic_watchdog(
        "gs-link",
        Run::start_exe(
            "gs-link",
            "haptop-gs-link",
            &[],
            &["--keys", &k, "--connect", &nobody],
            None,
        ),
    );
    let _ = std::fs::remove_dir_all(&keys);
}

/// `haptop-supervisor.service`: `haptop monitor` (systemd mode) sends
/// READY=1 once its ports exist and WATCHDOG=1 from its 2 ms check loop,
/// with none of the services it watches running.
#[test]
fn the_systemd_mode_supervisor_sends_ready_then_periodic_watchdog() {
    let _l = flight_lock();
    let _f = file_flight_lock();
    let run = Run::start_exe(
        "monitor",
        "haptop",
        &["monitor"],
        &[
            "--services",
            "laser,avoidance,trajectory,controller,uav-link",
            "--laser",
            "true",
        ],
        None,
    );
    ready_then_periodic_watchdog("haptop monitor", run);
}

/// The flight recorder (`haptop@recorder.service`): READY=1 once it polls,
/// WATCHDOG=1 from its poll loop, a clean stop on SIGTERM.
#[test]
fn the_recorder_sends_ready_then_periodic_watchdog() {
    let _l = flight_lock();
    let _f = file_flight_lock();
    let out = std::env::temp_dir().join(format!("haptop-notify-rec-{}", std::process::id()));
    let run = Run::start_exe(
        "recorder",
        "haptop-recorder",
        &[],
        &["--out", out.to_str().unwrap(), "--quiet"],
        None,
    );
    ready_then_periodic_watchdog("haptop-recorder", run);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn watchdog_for_another_pid_is_not_pinged() {
    let _l = flight_lock();
    let _f = file_flight_lock();
    // WATCHDOG_PID names another process (pid 1): READY=1 still, no ping.
    let run = Run::start("avoidance", Some(1));
    let msgs = run.collect(Duration::from_secs(5), |m| {
        m.iter().any(|(_, s)| s.trim() == "READY=1")
    });
    assert!(msgs.iter().any(|(_, s)| s.trim() == "READY=1"), "{msgs:?}");
    let later = run.collect(Duration::from_millis(800), |_| false);
    assert_eq!(watchdogs(&later), 0, "{later:?}");
    run.stop("avoidance");
}
