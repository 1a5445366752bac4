//! `haptop netem`, the link's impairment proxy (issue 6, "Fault
//! injection"), as a real process between a UDP client and an echo server
//! in this test: the loss it reports is the loss asked for, no datagram
//! passes before its delay minus jitter, a partition (SIGUSR1) passes
//! nothing and is healed by SIGUSR2, and its report records both.

use haptop_e2e::*;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Sends `n` numbered datagrams through the proxy and collects the echoes
/// for `wait` after the last; returns (echoes, smallest round trip).
fn exchange(c: &UdpSocket, n: u32, wait: Duration) -> (u32, Duration) {
    let t0 = Instant::now();
    let mut sent_at = Vec::with_capacity(n as usize);
    let mut got = 0;
    let mut min_rtt = Duration::MAX;
    let mut buf = [0u8; 64];
    let mut drain = |got: &mut u32, min_rtt: &mut Duration, sent_at: &[Instant]| {
        while let Ok(len) = c.recv(&mut buf) {
            if len >= 4 {
                let i = u32::from_le_bytes(buf[..4].try_into().unwrap()) as usize;
                if let Some(t) = sent_at.get(i) {
                    *got += 1;
                    *min_rtt = (*min_rtt).min(t.elapsed());
                }
            }
        }
    };
    for i in 0..n {
        let mut msg = [0u8; 48];
        msg[..4].copy_from_slice(&i.to_le_bytes());
        sent_at.push(Instant::now());
        c.send(&msg).unwrap();
        // At most ~20 000 datagrams/s: faster bursts overflow the echo
        // server's and this socket's receive buffers (~200 datagrams of
        // 48 B each) whenever the host is slow to run these threads, and
        // the echoes would count loss the proxy did not cause.
        if i % 10 == 0 {
            drain(&mut got, &mut min_rtt, &sent_at);
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    let end = Instant::now() + wait;
    while Instant::now() < end {
        drain(&mut got, &mut min_rtt, &sent_at);
        std::thread::sleep(Duration::from_millis(1));
    }
    let _ = t0;
    (got, min_rtt)
}

/// A UDP echo server on loopback, on a thread, until dropped.
struct EchoServer {
    addr: std::net::SocketAddr,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl EchoServer {
    fn start() -> EchoServer {
        let echo = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = echo.local_addr().unwrap();
        echo.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop2 = stop.clone();
        let thread = Some(std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok((len, from)) = echo.recv_from(&mut buf) {
                    let _ = echo.send_to(&buf[..len], from);
                }
            }
        }));
        EchoServer { addr, stop, thread }
    }
}

impl Drop for EchoServer {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A fresh scratch directory for one test's proxy, and its report path.
fn scratch(tag: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("haptop-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let report = dir.join("netem.json");
    (dir, report)
}

/// `haptop netem` from a free loopback port to `forward` with the given
/// impairment flags, writing its report to `report`; returns the proxy and
/// its port.
fn start_proxy(
    forward: std::net::SocketAddr,
    impair: &[&str],
    report: &std::path::Path,
) -> (std::process::Child, u16) {
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let proxy = Command::new(haptop())
        .args([
            "netem",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--forward",
        ])
        .arg(forward.to_string())
        .args(impair)
        .arg("--report")
        .arg(report)
        .stdin(Stdio::null())
        .spawn()
        .expect("haptop netem");
    (proxy, port)
}

/// SIGTERMs the proxy, which must exit 0 with its final report; returns it.
fn stop_and_report(proxy: &mut std::process::Child, report: &std::path::Path) -> serde_json::Value {
    signal(proxy.id(), libc::SIGTERM);
    let st = wait_timeout(proxy, Duration::from_secs(5)).expect("netem did not stop");
    assert!(st.success(), "{st}");
    serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap()
}

#[test]
fn netem_loses_delays_and_partitions_as_asked() {
    let echo = EchoServer::start();
    let (dir, report) = scratch("netem");
    let (mut proxy, port) = start_proxy(
        echo.addr,
        &[
            "--loss",
            "0.3",
            "--delay-ms",
            "5",
            "--jitter-ms",
            "2",
            "--seed",
            "11",
        ],
        &report,
    );
    let pid = proxy.id();
    // a failed assertion below must not leave the proxy running
    let _reap = ReapOnDrop(pid as i32);
    std::thread::sleep(Duration::from_millis(300));
    // The proxy stands for the WiFi: SCHED_FIFO above every haptop loop,
    // so a busy host does not add delay the impairment did not ask for.
    // SAFETY: plain syscalls on the child's pid.
    let (policy, prio) = unsafe {
        let mut p = libc::sched_param { sched_priority: 0 };
        (
            libc::sched_getscheduler(pid as i32),
            if libc::sched_getparam(pid as i32, &mut p) == 0 {
                p.sched_priority
            } else {
                -1
            },
        )
    };
    // (root may set SCHED_FIFO; anyone else gets the proxy's warning)
    // SAFETY: geteuid has no preconditions.
    if std::env::var("HAPTOP_NO_RT").is_err() && unsafe { libc::geteuid() } == 0 {
        assert_eq!(
            (policy, prio),
            (libc::SCHED_FIFO, 90),
            "the proxy is not SCHED_FIFO 90"
        );
    }
    let c = UdpSocket::bind("127.0.0.1:0").unwrap();
    c.connect(("127.0.0.1", port)).unwrap();
    c.set_nonblocking(true).unwrap();

    // (1) loss and delay
    let n = 4000;
    let (got, min_rtt) = exchange(&c, n, Duration::from_millis(500));
    let through = got as f64 / n as f64;
    eprintln!(
        "netem: {got}/{n} echoes ({through:.3}, expected 0.7² = 0.49), min round trip {min_rtt:?}"
    );
    assert!((through - 0.49).abs() < 0.05, "{through}");
    // each direction holds a datagram ≥ delay − jitter = 3 ms
    assert!(min_rtt >= Duration::from_millis(6), "{min_rtt:?}");

    // (2) partition by signal: nothing passes; healed: traffic again
    signal(pid, libc::SIGUSR1);
    std::thread::sleep(Duration::from_millis(100));
    let (cut, _) = exchange(&c, 500, Duration::from_millis(300));
    assert_eq!(cut, 0, "datagrams crossed a partition");
    signal(pid, libc::SIGUSR2);
    std::thread::sleep(Duration::from_millis(100));
    let (healed, _) = exchange(&c, 500, Duration::from_millis(300));
    assert!(healed > 150, "{healed}/500 after the partition healed");

    // (3) SIGTERM: exits 0 with a final report
    let r = stop_and_report(&mut proxy, &report);
    eprintln!("netem report: {r}");
    let up_loss = r["up"]["lost"].as_f64().unwrap()
        / (r["up"]["received"].as_f64().unwrap() - r["up"]["partitioned"].as_f64().unwrap());
    assert!((up_loss - 0.3).abs() < 0.04, "{up_loss}");
    assert!(r["up"]["partitioned"].as_u64().unwrap() >= 500);
    let parts = r["partitions"].as_array().unwrap();
    assert_eq!(parts.len(), 1, "{r}");
    let (a, b) = (
        parts[0]["start_ns"].as_u64().unwrap(),
        parts[0]["end_ns"].as_u64().unwrap(),
    );
    assert!(b > a);
    drop(echo);
    let _ = std::fs::remove_dir_all(dir);
}

/// A Zenoh peer redials from a new port after every expired session, so
/// the proxy must not run out of client slots: with all 16 taken, a new
/// address is dropped while the others are live, and takes the slot of
/// one silent for a second.
#[test]
fn netem_gives_an_idle_clients_slot_to_a_new_address() {
    let echo = EchoServer::start();
    let (dir, report) = scratch("netem-slots");
    let (mut proxy, port) = start_proxy(echo.addr, &[], &report);
    let _reap = ReapOnDrop(proxy.id() as i32);
    std::thread::sleep(Duration::from_millis(300));
    let client = || {
        let c = UdpSocket::bind("127.0.0.1:0").unwrap();
        c.connect(("127.0.0.1", port)).unwrap();
        c.set_nonblocking(true).unwrap();
        c
    };
    let first: Vec<UdpSocket> = (0..16).map(|_| client()).collect();
    for (i, c) in first.iter().enumerate() {
        let (got, _) = exchange(c, 5, Duration::from_millis(50));
        assert!(got >= 4, "client {i}: {got}/5 echoes");
    }
    let late = client();
    let (got, _) = exchange(&late, 5, Duration::from_millis(100));
    assert_eq!(got, 0, "a 17th address was served while 16 were live");
    std::thread::sleep(Duration::from_millis(1_200));
    let (got, _) = exchange(&late, 5, Duration::from_millis(100));
    assert!(got >= 4, "{got}/5 echoes once a slot was idle");
    let r = stop_and_report(&mut proxy, &report);
    assert_eq!(r["clients"], 16, "{r}");
    drop(echo);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn netem_refuses_bad_arguments_clearly() {
    for (args, why) in [
        (vec!["--loss", "1.5"], "outside [0, 1]"),
        (vec!["--delay-ms", "-3"], ""),
        (vec!["--partition", "5"], "START_S+DURATION_S"),
    ] {
        let out = Command::new(haptop())
            .args([
                "netem",
                "--listen",
                "127.0.0.1:0",
                "--forward",
                "127.0.0.1:9",
            ])
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains(why), "{args:?}: {e}");
    }
}

/// Kills and reaps the child `pid` if it is still running when dropped
/// (a panicking test); once the test reaped it, `waitpid` finds no such
/// child and nothing is signalled (an unreaped pid cannot be reused).
struct ReapOnDrop(i32);

impl Drop for ReapOnDrop {
    fn drop(&mut self) {
        // SAFETY: plain syscalls on our own child's pid.
        unsafe {
            let mut st = 0;
            if libc::waitpid(self.0, &mut st, libc::WNOHANG) == 0 {
                libc::kill(self.0, libc::SIGKILL);
                libc::waitpid(self.0, &mut st, 0);
            }
        }
    }
}
