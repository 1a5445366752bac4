//! `haptop-bench-ipc [n]`: one-way latency of every sample type, in one run,
//! over six transports, each a ping-pong between two threads that
//! busy-poll (the floor of each transport, no wake-up cost) unless named
//! blocking:
//!
//! * `haptop`: our `Pub<T>`/`Sub<T>` (haptop-runtime), ping in one iceoryx2
//!   domain and pong in another (a topic has one type and one name);
//! * `iceoryx2`: the bare iceoryx2 publish-subscribe API with the same
//!   payload type and default QoS (the floor);
//! * `uds`: a Unix-domain datagram socket pair, non-blocking (busy-polled:
//!   the floor of the socket itself);
//! * `udp`: two loopback UDP sockets, non-blocking;
//! * `uds-blocking`, `udp-blocking`: the same with blocking reads, as a
//!   socket middleware waits (the wake-up of the blocked reader included);
//!
//! with a payload of `size_of::<T>()` bytes, the pinging thread on CPU 0 and
//! the echo on CPU 1. Every sender produces the whole payload each time (a
//! zero-copy sender writes it into its loan; a socket sender's kernel copies
//! it). A zero-copy receiver reads the stamp where the sample lies, as our
//! `Sub` hands it to a service; a socket receiver gets the payload copied
//! into its buffer, which is how a socket delivers it. One-way = round trip
//! / 2.
//! Prints one JSON document: per type and transport p50/p99 \[ns\].

use haptop_bench::quantile;
use haptop_runtime::{now_ns, Pub, Sub};
use iceoryx2::prelude::*;
use ipc_types::*;
use serde::Serialize;
use std::io::ErrorKind;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

/// Round trips measured per (type, transport), after the warm-up.
const DEFAULT_N: usize = 3000;
const WARMUP: usize = 200;
/// A ping not answered within this is sent again (and not measured) \[ms\].
const RESEND_MS: u64 = 50;
/// A whole run of one transport gives up after this \[s\].
const GIVE_UP_S: u64 = 60;

#[derive(Serialize)]
struct Row {
    sample: &'static str,
    payload_bytes: usize,
    transport: &'static str,
    n: usize,
    p50_ns: f64,
    p99_ns: f64,
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (quantile(&v, 0.5), quantile(&v, 0.99))
}

type Ping = Box<dyn FnMut(u64) -> Result<(), String>>;
type PollPong = Box<dyn FnMut() -> Result<Option<u64>, String>>;

/// CPU of the pinging thread; the echo thread runs on [`ECHO_CPU`], so every
/// transport is measured across the same two cores (the haptic loop and the
/// vehicle services also sit on different cores).
const PING_CPU: usize = 0;
const ECHO_CPU: usize = 1;

/// Pins the calling thread to `cpu` (best effort: with one CPU both share it).
fn pin(cpu: usize) {
    // SAFETY: a plain cpu_set_t on the stack for the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        let _ = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The pinging side: sends stamp `t`, waits for the pong carrying `t`.
fn ping_pong(n: usize, mut ping: Ping, mut poll: PollPong) -> Result<Vec<f64>, String> {
    let mut out = Vec::with_capacity(n);
    let deadline = Instant::now() + Duration::from_secs(GIVE_UP_S);
    let mut i = 0;
    while out.len() < n {
        let t = now_ns().max(1);
        ping(t)?;
        let resend_at = t + RESEND_MS * 1_000_000;
        let mut lost = false;
        loop {
            match poll()? {
                Some(got) if got == t => break,
                Some(_) => {}
                None => {
                    if now_ns() > resend_at {
                        lost = true;
                        break;
                    }
                    std::hint::spin_loop();
                }
            }
        }
        if Instant::now() > deadline {
            return Err(format!("gave up after {} of {n} round trips", out.len()));
        }
        if !lost {
            i += 1;
            if i > WARMUP {
                out.push((now_ns() - t) as f64 / 2.0);
            }
        }
    }
    Ok(out)
}

fn err<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> String {
    move |e| format!("{what}: {e:?}")
}

/// Our Pub/Sub: ping in domain `a`, pong in domain `b`.
fn ours<T: TopicOf + Default + Send>(n: usize, a: &str, b: &str) -> Result<Vec<f64>, String> {
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let bar = Arc::new(Barrier::new(2));
    let (a2, b2, stop2, bar2) = (a.to_string(), b.to_string(), stop.clone(), bar.clone());
    let echo = std::thread::spawn(move || -> Result<(), String> {
        pin(ECHO_CPU);
        let na = haptop_runtime::open_node("bench_echo", &a2).map_err(|e| e.to_string())?;
        let nb = haptop_runtime::open_node("bench_echo", &b2).map_err(|e| e.to_string())?;
        let mut sub = Sub::<T>::new(&na).map_err(|e| e.to_string())?;
        let mut publ = Pub::<T>::new(&nb).map_err(|e| e.to_string())?;
        let mut reply = T::default();
        bar2.wait();
        let mut last = 0;
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            if sub.poll().map_err(|e| e.to_string())? {
                let t = sub.latest().map_or(0, |s| s.t_ns());
                if t != last {
                    last = t;
                    reply.stamp(t, 0);
                    publ.publish_stamped(&mut reply)
                        .map_err(|e| e.to_string())?;
                }
            } else {
                std::hint::spin_loop();
            }
        }
        Ok(())
    });
    let na = haptop_runtime::open_node("bench_ping", a).map_err(|e| e.to_string())?;
    let nb = haptop_runtime::open_node("bench_ping", b).map_err(|e| e.to_string())?;
    let mut publ = Pub::<T>::new(&na).map_err(|e| e.to_string())?;
    let mut sub = Sub::<T>::new(&nb).map_err(|e| e.to_string())?;
    bar.wait();
    let mut sample = T::default();
    let r = ping_pong(
        n,
        Box::new(move |t| {
            sample.stamp(t, 0);
            publ.publish_stamped(&mut sample).map_err(|e| e.to_string())
        }),
        Box::new(move || {
            Ok(if sub.poll().map_err(|e| e.to_string())? {
                sub.latest().map(|s| s.t_ns())
            } else {
                None
            })
        }),
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    echo.join()
        .map_err(|_| "echo thread panicked".to_string())??;
    r
}

/// The bare iceoryx2 API, same payload type, default QoS.
fn raw<T: TopicOf + Default + Send>(n: usize, domain: &str) -> Result<Vec<f64>, String> {
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let bar = Arc::new(Barrier::new(2));
    let (d2, stop2, bar2) = (domain.to_string(), stop.clone(), bar.clone());
    let open = |d: &str, name: &str| -> Result<_, String> {
        let cfg = domain_config(d)?;
        let node = NodeBuilder::new()
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(err("node"))?;
        let sn = ServiceName::new(name).map_err(err("service name"))?;
        let svc = node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .open_or_create()
            .map_err(err("service"))?;
        Ok((node, svc))
    };
    let echo = std::thread::spawn(move || -> Result<(), String> {
        pin(ECHO_CPU);
        let (_n1, ping_svc) = open(&d2, "bench/raw/ping")?;
        let (_n2, pong_svc) = open(&d2, "bench/raw/pong")?;
        let sub = ping_svc.subscriber_builder().create().map_err(err("sub"))?;
        let publ = pong_svc.publisher_builder().create().map_err(err("pub"))?;
        bar2.wait();
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            match sub.receive().map_err(err("receive"))? {
                Some(s) => {
                    let mut out = T::default();
                    out.stamp(s.payload().t_ns(), 0);
                    drop(s);
                    let l = publ.loan_uninit().map_err(err("loan"))?;
                    l.write_payload(out).send().map_err(err("send"))?;
                }
                None => std::hint::spin_loop(),
            }
        }
        Ok(())
    });
    let (_n1, ping_svc) = open(domain, "bench/raw/ping")?;
    let (_n2, pong_svc) = open(domain, "bench/raw/pong")?;
    let publ = ping_svc.publisher_builder().create().map_err(err("pub"))?;
    let sub = pong_svc.subscriber_builder().create().map_err(err("sub"))?;
    bar.wait();
    let r = ping_pong(
        n,
        Box::new(move |t| {
            let mut s = T::default();
            s.stamp(t, 0);
            let l = publ.loan_uninit().map_err(err("loan"))?;
            l.write_payload(s).send().map_err(err("send"))?;
            Ok(())
        }),
        Box::new(move || {
            let mut last = None;
            while let Some(s) = sub.receive().map_err(err("receive"))? {
                last = Some(s.payload().t_ns());
            }
            Ok(last)
        }),
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    echo.join()
        .map_err(|_| "echo thread panicked".to_string())??;
    r
}

/// A non-blocking datagram transport.
trait Dgram: Send + 'static {
    fn send_b(&self, b: &[u8]) -> std::io::Result<usize>;
    fn recv_b(&self, b: &mut [u8]) -> std::io::Result<usize>;
}
impl Dgram for std::os::unix::net::UnixDatagram {
    fn send_b(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    fn recv_b(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}
impl Dgram for std::net::UdpSocket {
    fn send_b(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    fn recv_b(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}

fn try_recv(s: &dyn Dgram, buf: &mut [u8]) -> Result<Option<u64>, String> {
    match s.recv_b(buf) {
        Ok(k) if k >= 8 => Ok(Some(u64::from_ne_bytes(buf[..8].try_into().unwrap()))),
        Ok(k) => Err(format!("short datagram of {k} bytes")),
        Err(e) if idle(&e) => Ok(None),
        Err(e) => Err(format!("recv: {e}")),
    }
}

/// No datagram yet: non-blocking `WouldBlock`, or a blocking read timing out.
fn idle(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

fn sockets<S: Dgram>(n: usize, size: usize, mine: S, echo_end: S) -> Result<Vec<f64>, String> {
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let echo = std::thread::spawn(move || -> Result<(), String> {
        pin(ECHO_CPU);
        let mut buf = vec![0u8; size.max(8)];
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            match echo_end.recv_b(&mut buf) {
                Ok(k) => {
                    echo_end
                        .send_b(&buf[..k])
                        .map_err(|e| format!("send: {e}"))?;
                }
                Err(e) if idle(&e) => std::hint::spin_loop(),
                Err(e) => return Err(format!("recv: {e}")),
            }
        }
        Ok(())
    });
    let mine = Arc::new(mine);
    let m2 = mine.clone();
    let mut out = vec![0u8; size.max(8)];
    let mut inb = vec![0u8; size.max(8)];
    let r = ping_pong(
        n,
        Box::new(move |t| {
            out[..8].copy_from_slice(&t.to_ne_bytes());
            mine.send_b(&out)
                .map(|_| ())
                .map_err(|e| format!("send: {e}"))
        }),
        Box::new(move || try_recv(&*m2, &mut inb)),
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    echo.join()
        .map_err(|_| "echo thread panicked".to_string())??;
    r
}

/// Read timeout of the blocking socket variants (to notice the end) \[ms\].
const BLOCK_TIMEOUT_MS: u64 = 20;

fn uds(n: usize, size: usize, blocking: bool) -> Result<Vec<f64>, String> {
    let (a, b) = std::os::unix::net::UnixDatagram::pair().map_err(|e| e.to_string())?;
    for s in [&a, &b] {
        if blocking {
            s.set_read_timeout(Some(Duration::from_millis(BLOCK_TIMEOUT_MS)))
                .map_err(|e| e.to_string())?;
        } else {
            s.set_nonblocking(true).map_err(|e| e.to_string())?;
        }
    }
    sockets(n, size, a, b)
}

fn udp(n: usize, size: usize, blocking: bool) -> Result<Vec<f64>, String> {
    let a = std::net::UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
    let b = std::net::UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
    a.connect(b.local_addr().map_err(|e| e.to_string())?)
        .map_err(|e| e.to_string())?;
    b.connect(a.local_addr().map_err(|e| e.to_string())?)
        .map_err(|e| e.to_string())?;
    for s in [&a, &b] {
        if blocking {
            s.set_read_timeout(Some(Duration::from_millis(BLOCK_TIMEOUT_MS)))
                .map_err(|e| e.to_string())?;
        } else {
            s.set_nonblocking(true).map_err(|e| e.to_string())?;
        }
    }
    sockets(n, size, a, b)
}

fn measure<T: TopicOf + Default + Send>(
    name: &'static str,
    n: usize,
    tag: &str,
    rows: &mut Vec<Row>,
) -> Result<(), String> {
    let size = std::mem::size_of::<T>();
    let (da, db, dr) = (format!("{tag}a_"), format!("{tag}b_"), format!("{tag}r_"));
    let runs: [(&'static str, Result<Vec<f64>, String>); 6] = [
        ("haptop", ours::<T>(n, &da, &db)),
        ("iceoryx2", raw::<T>(n, &dr)),
        ("uds", uds(n, size, false)),
        ("udp", udp(n, size, false)),
        ("uds-blocking", uds(n, size, true)),
        ("udp-blocking", udp(n, size, true)),
    ];
    for d in [&da, &db, &dr] {
        let _ = haptop_runtime::remove_all_resources(d);
    }
    for (transport, r) in runs {
        let v = r.map_err(|e| format!("{name} over {transport}: {e}"))?;
        let (p50, p99) = stats(v);
        rows.push(Row {
            sample: name,
            payload_bytes: size,
            transport,
            n,
            p50_ns: p50,
            p99_ns: p99,
        });
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    let n = match std::env::args().nth(1).map(|s| s.parse::<usize>()) {
        None => DEFAULT_N,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("haptop-bench-ipc: usage: haptop-bench-ipc [round trips per run, > 0]");
            return std::process::ExitCode::from(2);
        }
    };
    pin(PING_CPU);
    let tag = format!("hbench{}_", std::process::id());
    let mut rows = Vec::new();
    let r = (|| -> Result<(), String> {
        measure::<JoystickSetpoint>("JoystickSetpoint", n, &tag, &mut rows)?;
        measure::<DeviceState>("DeviceState", n, &tag, &mut rows)?;
        measure::<DeviceCommand>("DeviceCommand", n, &tag, &mut rows)?;
        measure::<HapticState>("HapticState", n, &tag, &mut rows)?;
        measure::<LaserScan>("LaserScan", n, &tag, &mut rows)?;
        measure::<VehicleState>("VehicleState", n, &tag, &mut rows)?;
        measure::<ObstacleMap>("ObstacleMap", n, &tag, &mut rows)?;
        measure::<ObstacleVelocity>("ObstacleVelocity", n, &tag, &mut rows)?;
        measure::<TrajectorySetpoint>("TrajectorySetpoint", n, &tag, &mut rows)?;
        measure::<AttitudeCommand>("AttitudeCommand", n, &tag, &mut rows)?;
        measure::<SupervisorState>("SupervisorState", n, &tag, &mut rows)?;
        measure::<ServiceHealth>("ServiceHealth", n, &tag, &mut rows)?;
        Ok(())
    })();
    match r {
        Ok(()) => {
            println!(
                "{}",
                serde_json::to_string_pretty(
                    &serde_json::json!({ "round_trips": n, "rows": rows })
                )
                .unwrap_or_default()
            );
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("haptop-bench-ipc: error: {e}");
            std::process::ExitCode::from(1)
        }
    }
}
