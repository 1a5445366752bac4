//! Best-effort traffic really goes over QUIC datagrams.
//!
//! 1. With the links' own configurations (`mixed_rel=1`), a session has TWO
//!    Zenoh links to its peer over one QUIC connection: a reliable one on
//!    QUIC streams and a best-effort one on QUIC DATAGRAM frames (MTU 1150).
//!    Zenoh schedules every `Reliability::BestEffort` message on the
//!    best-effort link (`TransportUnicastUniversal::select`: the link whose
//!    reliability matches).
//! 2. End to end, through a UDP proxy that drops 20 % of the packets: the
//!    vehicle link sees link-sequence GAPS in the setpoint stream
//!    (`lost_msgs` > 0). A reliable stream retransmits every lost packet —
//!    it would show delays, never gaps — so the gaps prove the setpoints
//!    travel as datagrams; and setpoints keep flowing meanwhile.

mod common;

use common::*;
use haptop_runtime::{now_ns, Pub};
use ipc_types::JoystickSetpoint;
use link::keys::{self, credentials_from_pem, KeySet, Role};
use link::zconfig::{self, Side};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::qos::Reliability;
use zenoh::Wait;

#[test]
fn a_session_has_a_reliable_stream_link_and_a_best_effort_datagram_link() {
    let set = KeySet::new(VID, &[]).unwrap();
    let ca = set.ca_pem();
    let port = free_udp_port();
    let ep = zconfig::parse_endpoint(&format!("quic/127.0.0.1:{port}")).unwrap();
    let v = credentials_from_pem(Role::Vehicle, &ca, &set.vehicle);
    let g = credentials_from_pem(Role::Ground, &ca, &set.ground);
    let vs = zenoh::open(zconfig::session_config(Side::Vehicle, VID, &ep, &v, true).unwrap())
        .wait()
        .unwrap();
    let gs = zenoh::open(zconfig::session_config(Side::Ground, VID, &ep, &g, true).unwrap())
        .wait()
        .unwrap();
    let links =
        |s: &zenoh::Session| -> Vec<zenoh::session::Link> { s.info().links().wait().collect() };
    let ok = wait_for(Duration::from_secs(20), || {
        (links(&gs).len() >= 2 && links(&vs).len() >= 2).then_some(())
    });
    assert!(ok.is_some(), "links: {:?}", links(&gs));
    for (s, peer) in [(&gs, "haptop-uav-uav1"), (&vs, "haptop-gs-uav1")] {
        let l = links(s);
        for x in &l {
            eprintln!(
                "peer {peer}: {} -> {} reliability {:?} streamed {} mtu {}",
                x.src(),
                x.dst(),
                x.reliability(),
                x.is_streamed(),
                x.mtu()
            );
        }
        assert_eq!(l.len(), 2, "{l:?}");
        let reliable: Vec<_> = l
            .iter()
            .filter(|x| x.reliability() == Some(Reliability::Reliable))
            .collect();
        let best: Vec<_> = l
            .iter()
            .filter(|x| x.reliability() == Some(Reliability::BestEffort))
            .collect();
        assert_eq!((reliable.len(), best.len()), (1, 1), "{l:?}");
        assert!(
            reliable[0].is_streamed(),
            "the reliable link is not on QUIC streams"
        );
        assert!(
            !best[0].is_streamed(),
            "the best-effort link is not on QUIC datagrams"
        );
        assert_eq!(best[0].mtu(), 1150);
        assert!(link::wire::MAX_WIRE_BYTES + 100 < best[0].mtu() as usize);
        for x in &l {
            assert_eq!(x.auth_identifier(), Some(peer), "{x:?}");
            assert_eq!(x.src().protocol().as_str(), "quic");
        }
    }
    gs.close().wait().unwrap();
    vs.close().wait().unwrap();
}

/// A UDP proxy `front` ⇄ `upstream` dropping a fraction of the packets
/// (both ways) while `dropping` is set.
struct LossyProxy {
    port: u16,
    stop: Arc<AtomicBool>,
    dropping: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl LossyProxy {
    fn start(upstream_port: u16, drop_per_mille: u64) -> LossyProxy {
        let front = UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = front.local_addr().unwrap().port();
        let back = UdpSocket::bind("127.0.0.1:0").unwrap();
        back.connect(("127.0.0.1", upstream_port)).unwrap();
        for s in [&front, &back] {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        let front = Arc::new(front);
        let back = Arc::new(back);
        let client: Arc<std::sync::Mutex<Option<SocketAddr>>> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let dropping = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::new();
        for dir in 0..2 {
            let (front, back, client) = (front.clone(), back.clone(), client.clone());
            let (stop, dropping, dropped) = (stop.clone(), dropping.clone(), dropped.clone());
            threads.push(std::thread::spawn(move || {
                let mut x: u64 = 0x9E37_79B9_7F4A_7C15 ^ dir;
                let mut buf = [0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let r = if dir == 0 {
                        front.recv_from(&mut buf).map(|(n, a)| {
                            *client.lock().unwrap() = Some(a);
                            n
                        })
                    } else {
                        back.recv(&mut buf)
                    };
                    let Ok(n) = r else { continue };
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    if dropping.load(Ordering::Relaxed) && x % 1000 < drop_per_mille {
                        dropped.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    if dir == 0 {
                        let _ = back.send(&buf[..n]);
                    } else if let Some(a) = *client.lock().unwrap() {
                        let _ = front.send_to(&buf[..n], a);
                    }
                }
            }));
        }
        LossyProxy {
            port,
            stop,
            dropping,
            dropped,
            threads,
        }
    }
}

impl Drop for LossyProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[test]
fn lost_packets_are_gaps_not_retransmissions() {
    let tmp = TempDir::new("dgram");
    let keys_dir = tmp.path().join("keys");
    keys::generate(&keys_dir, VID, &[], false).unwrap();
    let gdom = Domain::new("dgram_g");
    let vdom = Domain::new("dgram_v");
    let port = free_udp_port();
    let proxy = LossyProxy::start(port, 200);
    let mut uav = uav_link(&vdom, port, &keys_dir, tmp.path(), "d");
    let mut gs = gs_link(&gdom, proxy.port, &keys_dir, tmp.path(), "d");
    let gnode = gdom.node("dgram-ground");
    let vnode = vdom.node("dgram-vehicle");
    let mut sp_pub = Pub::<JoystickSetpoint>::new(&gnode).unwrap();
    let mut v_ls = LinkWatch::new(&vnode);
    v_ls.wait(now_ns(), Duration::from_secs(30), |l| {
        l.synced == 1 && l.peer_ok == 1
    })
    .unwrap_or_else(|| {
        panic!(
            "link never came up; uav:\n{}\ngs:\n{}",
            uav.log_text(),
            gs.log_text()
        )
    });

    // 20 % of the packets dropped, both ways, for 1.5 s of 1 kHz setpoints
    let before = v_ls.latest().unwrap();
    proxy.dropping.store(true, Ordering::Relaxed);
    let start = Instant::now();
    let mut k = 0u64;
    while start.elapsed() < Duration::from_millis(1500) {
        k += 1;
        let mut s = setpoint_of(k);
        sp_pub.publish(&mut s).unwrap();
        let due = start + Duration::from_micros(1000 * k);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    proxy.dropping.store(false, Ordering::Relaxed);
    let after = v_ls
        .wait(now_ns(), Duration::from_secs(10), |_| true)
        .unwrap();
    let lost = after.lost_msgs - before.lost_msgs;
    let forwarded = after.setpoints - before.setpoints;
    eprintln!(
        "datagram: proxy dropped {} packets; vehicle: {} link-sequence gaps (lost), {} setpoints forwarded of {k} published, loss ratio {:.3}",
        proxy.dropped.load(Ordering::Relaxed),
        lost,
        forwarded,
        after.loss_ratio
    );
    assert!(proxy.dropped.load(Ordering::Relaxed) > 0);
    assert!(
        lost > 0,
        "no sequence gap under 20 % packet loss: the messages were retransmitted (not datagrams)"
    );
    assert!(forwarded > 0, "no setpoint got through the lossy path");
    assert!(gs.stop().success());
    assert!(uav.stop().success());
}
