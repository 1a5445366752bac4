//! `haptop bench --link`: the joystick setpoint's latency across the WiFi
//! link on loopback (issue 6), against the floor a network path cannot
//! beat, measured in the same run: a plain UDP round trip of a datagram of
//! the same size, one way = round trip / 2, with blocking reads (a socket
//! reader waits in the kernel as the link's does).
//!
//! The link path is the real one: the ground domain's `JoystickSetpoint`
//! (published here) → `haptop-gs-link` → Zenoh (QUIC datagrams, mTLS) →
//! `haptop-uav-link` → the vehicle domain's `JoystickSetpoint` (read here,
//! busy-polled). Both ends run on this machine, so one clock times both.

use anyhow::{bail, Context, Result};
use haptop_runtime::{now_ns, Pub, Sub};
use ipc_types::{JoystickSetpoint, LinkState};
use serde::Serialize;
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The measured figures.
#[derive(Debug, Clone, Serialize)]
pub struct LinkBench {
    pub setpoints_sent: u64,
    pub setpoints_received: u64,
    pub link_p50_us: f64,
    pub link_p99_us: f64,
    pub link_max_us: f64,
    /// The link's own estimate (the vehicle link's `LinkState`) at the end.
    pub link_reported_p50_us: f64,
    pub link_reported_p99_us: f64,
    pub rtt_us: f64,
    /// Plain UDP, same payload: one way = round trip / 2.
    pub udp_payload_bytes: usize,
    pub udp_p50_us: f64,
    pub udp_p99_us: f64,
    /// link p50 / udp p50.
    pub p50_vs_udp: f64,
    pub p99_vs_udp: f64,
}

fn pct(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i] as f64 * 1e-3
}

struct Kids(Vec<Child>);
impl Drop for Kids {
    fn drop(&mut self) {
        for c in &mut self.0 {
            crate::launch::signal(c.id(), libc::SIGTERM);
        }
        let end = Instant::now() + Duration::from_secs(3);
        for c in &mut self.0 {
            while Instant::now() < end {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The UDP floor: `n` blocking round trips of `len`-byte datagrams between
/// two sockets of this process on loopback (an echo thread).
fn udp_floor(n: u64, len: usize) -> Result<Vec<u64>> {
    let a = UdpSocket::bind("127.0.0.1:0")?;
    let b = UdpSocket::bind("127.0.0.1:0")?;
    a.connect(b.local_addr()?)?;
    b.connect(a.local_addr()?)?;
    a.set_read_timeout(Some(Duration::from_secs(1)))?;
    b.set_read_timeout(Some(Duration::from_millis(200)))?;
    let echo = std::thread::spawn(move || {
        let mut buf = vec![0u8; 2048];
        let mut served = 0u64;
        while served < n {
            match b.recv(&mut buf) {
                Ok(k) => {
                    let _ = b.send(&buf[..k]);
                    served += 1;
                }
                Err(_) => break,
            }
        }
    });
    let msg = vec![0x5au8; len];
    let mut buf = vec![0u8; 2048];
    let mut one_way = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let t = now_ns();
        a.send(&msg)?;
        if a.recv(&mut buf).is_err() {
            break;
        }
        one_way.push((now_ns() - t) / 2);
    }
    let _ = echo.join();
    Ok(one_way)
}

/// Runs both link ends on loopback and measures `n` setpoints at 1 kHz.
pub fn run(bin_dir: &Path, n: u64) -> Result<LinkBench> {
    let tag = format!("hbl_{}_", std::process::id());
    let (gd, vd) = (format!("{tag}gs_"), format!("{tag}uav_"));
    let tmp = std::env::temp_dir().join(format!("haptop-bench-link-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    let keys = tmp.join("keys");
    link::keys::generate(&keys, crate::linkup::SIM_VEHICLE_ID, &[], false)
        .map_err(|e| anyhow::anyhow!("generating link credentials: {e}"))?;
    let port = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
    let result = (|| -> Result<LinkBench> {
        let e = |e: haptop_runtime::ipc::Error| anyhow::anyhow!("{e}");
        let gnode = haptop_runtime::open_node("bench", &gd).map_err(e)?;
        let vnode = haptop_runtime::open_node("bench", &vd).map_err(e)?;
        let mut tx = Pub::<JoystickSetpoint>::new(&gnode).map_err(e)?;
        let mut rx = Sub::<JoystickSetpoint>::new(&vnode).map_err(e)?;
        let mut ls = Sub::<LinkState>::new(&vnode).map_err(e)?;
        let spawn = |bin: &str, args: Vec<String>| -> Result<Child> {
            Command::new(bin_dir.join(bin))
                .args(args)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .with_context(|| format!("starting {bin}"))
        };
        let common = |d: &str| {
            vec![
                "--domain".to_string(),
                d.to_string(),
                "--vehicle-id".into(),
                crate::linkup::SIM_VEHICLE_ID.into(),
                "--keys".into(),
                keys.display().to_string(),
            ]
        };
        let mut uav = common(&vd);
        uav.extend(["--listen".into(), format!("quic/127.0.0.1:{port}")]);
        let mut gs = common(&gd);
        gs.extend(["--connect".into(), format!("quic/127.0.0.1:{port}")]);
        let _kids = Kids(vec![
            spawn("haptop-uav-link", uav)?,
            spawn("haptop-gs-link", gs)?,
        ]);
        // wait for the link to be up and synced, setpoints flowing
        let end = Instant::now() + Duration::from_secs(20);
        let mut last_state: Option<LinkState> = None;
        let mut seq_warm = 0u64;
        loop {
            let mut s = JoystickSetpoint {
                device_ok: 1,
                in_sphere: 1,
                ..JoystickSetpoint::zeroed()
            };
            seq_warm += 1;
            s.x_r_m = [-(seq_warm as f64), 0.0, -1.0];
            let _ = tx.publish(&mut s);
            let _ = ls.poll_each(|l| last_state = Some(*l));
            let mut got = false;
            let _ = rx.poll_each(|_| got = true);
            if got && last_state.is_some_and(|l| l.synced != 0 && l.peer_ok != 0) {
                break;
            }
            if Instant::now() > end {
                bail!("the link did not come up within 20 s (last state {last_state:?})");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // n setpoints at 1 kHz; x_r[0] carries the index, sent_ns its time
        let mut sent_ns = vec![0u64; n as usize];
        let mut lat: Vec<u64> = Vec::with_capacity(n as usize);
        let mut next = Instant::now();
        let mut k = 0u64;
        let drain_until = |rx: &mut Sub<JoystickSetpoint>, sent: &[u64], lat: &mut Vec<u64>| {
            let _ = rx.poll_each(|s| {
                let i = s.x_r_m[0];
                if i >= 0.0 && (i as usize) < sent.len() && sent[i as usize] > 0 {
                    lat.push(now_ns().saturating_sub(sent[i as usize]));
                }
            });
        };
        while k < n {
            if Instant::now() >= next {
                let mut s = JoystickSetpoint {
                    device_ok: 1,
                    in_sphere: 1,
                    ..JoystickSetpoint::zeroed()
                };
                s.x_r_m = [k as f64, 0.0, -1.0];
                sent_ns[k as usize] = now_ns();
                let _ = tx.publish(&mut s);
                k += 1;
                next += Duration::from_millis(1);
            }
            drain_until(&mut rx, &sent_ns, &mut lat);
            std::hint::spin_loop();
        }
        let end = Instant::now() + Duration::from_millis(300);
        while Instant::now() < end {
            drain_until(&mut rx, &sent_ns, &mut lat);
        }
        let _ = ls.poll_each(|l| last_state = Some(*l));
        let received = lat.len() as u64;
        let (p50, p99, max) = (pct(&mut lat, 0.5), pct(&mut lat, 0.99), pct(&mut lat, 1.0));
        let l = last_state.unwrap_or_default();
        let payload = link::wire::HEADER_LEN + link::wire::SETPOINT_BODY;
        let mut udp = udp_floor(n, payload)?;
        let (u50, u99) = (pct(&mut udp, 0.5), pct(&mut udp, 0.99));
        Ok(LinkBench {
            setpoints_sent: n,
            setpoints_received: received,
            link_p50_us: p50,
            link_p99_us: p99,
            link_max_us: max,
            link_reported_p50_us: l.setpoint_latency_p50_ns as f64 * 1e-3,
            link_reported_p99_us: l.setpoint_latency_p99_ns as f64 * 1e-3,
            rtt_us: l.rtt_ns as f64 * 1e-3,
            udp_payload_bytes: payload,
            udp_p50_us: u50,
            udp_p99_us: u99,
            p50_vs_udp: p50 / u50,
            p99_vs_udp: p99 / u99,
        })
    })();
    for d in [&gd, &vd] {
        let _ = haptop_runtime::remove_all_resources(d);
    }
    let _ = std::fs::remove_dir_all(&tmp);
    result
}

/// Prints the figures as a table.
pub fn print(b: &LinkBench) {
    println!(
        "joystick setpoint across the link on loopback (ground domain -> gs-link -> Zenoh QUIC/mTLS -> uav-link -> vehicle domain), {} sent at 1 kHz, {} received",
        b.setpoints_sent, b.setpoints_received
    );
    println!(
        "  link      p50 {:8.1} us  p99 {:8.1} us  max {:8.1} us   (the link's own estimate: p50 {:.1} us, p99 {:.1} us; heartbeat rtt {:.1} us)",
        b.link_p50_us,
        b.link_p99_us,
        b.link_max_us,
        b.link_reported_p50_us,
        b.link_reported_p99_us,
        b.rtt_us
    );
    println!(
        "  plain UDP p50 {:8.1} us  p99 {:8.1} us   (same {} B payload, blocking round trip / 2: the floor)",
        b.udp_p50_us, b.udp_p99_us, b.udp_payload_bytes
    );
    println!(
        "  link / UDP: p50 {:.1} x, p99 {:.1} x",
        b.p50_vs_udp, b.p99_vs_udp
    );
}
