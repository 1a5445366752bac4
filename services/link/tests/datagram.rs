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
    /// Datagrams forwarded upstream, per client address (lane).
    up: Arc<std::sync::Mutex<std::collections::HashMap<SocketAddr, u64>>>,
    threads: Arc<std::sync::Mutex<Vec<std::thread::JoinHandle<()>>>>,
}

/// Drops `per_mille` of the datagrams while `dropping`: xorshift, so a run
/// repeats.
fn lossy(x: &mut u64, dropping: &AtomicBool, per_mille: u64, dropped: &AtomicU64) -> bool {
    *x ^= *x << 13;
    *x ^= *x >> 7;
    *x ^= *x << 17;
    if dropping.load(Ordering::Relaxed) && *x % 1000 < per_mille {
        dropped.fetch_add(1, Ordering::Relaxed);
        return true;
    }
    false
}

impl LossyProxy {
    /// A UDP proxy in front of `upstream_port`. Every client address (the
    /// ground link opens one QUIC connection per lane) gets its own
    /// upstream socket, so the vehicle sees each as its own peer.
    fn start(upstream_port: u16, drop_per_mille: u64) -> LossyProxy {
        let front = UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = front.local_addr().unwrap().port();
        front
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let front = Arc::new(front);
        let stop = Arc::new(AtomicBool::new(false));
        let dropping = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let threads: Arc<std::sync::Mutex<Vec<std::thread::JoinHandle<()>>>> = Arc::default();
        let up: Arc<std::sync::Mutex<std::collections::HashMap<SocketAddr, u64>>> = Arc::default();
        let (st, dr, dd, th, upc) = (
            stop.clone(),
            dropping.clone(),
            dropped.clone(),
            threads.clone(),
            up.clone(),
        );
        let front_thread = std::thread::spawn(move || {
            let mut clients: std::collections::HashMap<SocketAddr, Arc<UdpSocket>> =
                Default::default();
            let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
            let mut buf = [0u8; 65536];
            while !st.load(Ordering::Relaxed) {
                let Ok((n, from)) = front.recv_from(&mut buf) else {
                    continue;
                };
                let back = clients
                    .entry(from)
                    .or_insert_with(|| {
                        let back = UdpSocket::bind("127.0.0.1:0").unwrap();
                        back.connect(("127.0.0.1", upstream_port)).unwrap();
                        back.set_read_timeout(Some(Duration::from_millis(50)))
                            .unwrap();
                        let back = Arc::new(back);
                        let (b, f) = (back.clone(), front.clone());
                        let (st, dr, dd) = (st.clone(), dr.clone(), dd.clone());
                        th.lock().unwrap().push(std::thread::spawn(move || {
                            let mut x: u64 = 0x2545_F491_4F6C_DD1D ^ u64::from(from.port());
                            let mut buf = [0u8; 65536];
                            while !st.load(Ordering::Relaxed) {
                                let Ok(n) = b.recv(&mut buf) else { continue };
                                if !lossy(&mut x, &dr, drop_per_mille, &dd) {
                                    let _ = f.send_to(&buf[..n], from);
                                }
                            }
                        }));
                        back
                    })
                    .clone();
                if !lossy(&mut x, &dr, drop_per_mille, &dd) && back.send(&buf[..n]).is_ok() {
                    *upc.lock().unwrap().entry(from).or_insert(0) += 1;
                }
            }
        });
        threads.lock().unwrap().push(front_thread);
        LossyProxy {
            port,
            stop,
            dropping,
            dropped,
            up,
            threads,
        }
    }
}

impl Drop for LossyProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let threads: Vec<_> = self.threads.lock().unwrap().drain(..).collect();
        for t in threads {
            let _ = t.join();
        }
    }
}

/// Both link processes in their own domains, the ground connecting
/// through a [`LossyProxy`] that drops `drop_per_mille` once `dropping`
/// is set; returned once the vehicle link is synced with a live peer.
/// Field order is drop order: ports, nodes, processes, proxy, domains.
struct Rig {
    sp_pub: Pub<JoystickSetpoint>,
    v_ls: LinkWatch,
    _gnode: haptop_runtime::IpcNode,
    _vnode: haptop_runtime::IpcNode,
    uav: Proc,
    gs: Proc,
    proxy: LossyProxy,
    _gdom: Domain,
    _vdom: Domain,
    _tmp: TempDir,
}

fn rig(tag: &str, drop_per_mille: u64) -> Rig {
    let tmp = TempDir::new(tag);
    let keys_dir = tmp.path().join("keys");
    keys::generate(&keys_dir, VID, &[], false).unwrap();
    let gdom = Domain::new(&format!("{tag}_g"));
    let vdom = Domain::new(&format!("{tag}_v"));
    let port = free_udp_port();
    let proxy = LossyProxy::start(port, drop_per_mille);
    let uav = uav_link(&vdom, port, &keys_dir, tmp.path(), tag);
    let gs = gs_link(&gdom, proxy.port, &keys_dir, tmp.path(), tag);
    let gnode = gdom.node(&format!("{tag}-ground"));
    let vnode = vdom.node(&format!("{tag}-vehicle"));
    let sp_pub = Pub::<JoystickSetpoint>::new(&gnode).unwrap();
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
    Rig {
        sp_pub,
        v_ls,
        _gnode: gnode,
        _vnode: vnode,
        uav,
        gs,
        proxy,
        _gdom: gdom,
        _vdom: vdom,
        _tmp: tmp,
    }
}

#[test]
fn lost_packets_are_gaps_not_retransmissions() {
    // bound by reference: the rig (its domains, its log directory) lives
    // to the end of the test
    let mut r = rig("dgram", 200);
    let Rig {
        sp_pub,
        v_ls,
        uav,
        gs,
        proxy,
        ..
    } = &mut r;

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

/// The ground link's lanes (`streams::lanes_of`): with the default 4, the
/// ground opens four QUIC connections (four client addresses at the
/// proxy), lane 0 carries the heartbeats and lanes 1-3 share the 200 Hz
/// setpoints, so no connection carries more than about a third of them.
#[test]
fn the_setpoints_are_spread_over_the_ground_links_lanes() {
    // bound by reference: the rig (its domains, its log directory) lives
    // to the end of the test
    let mut r = rig("lanes", 0);
    let Rig {
        sp_pub,
        v_ls,
        uav,
        gs,
        proxy,
        ..
    } = &mut r;
    let before = v_ls.latest().unwrap();
    let counts_before = proxy.up.lock().unwrap().clone();
    let start = Instant::now();
    let mut k = 0u64;
    while start.elapsed() < Duration::from_millis(2000) {
        k += 1;
        let mut s = setpoint_of(k);
        sp_pub.publish(&mut s).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let after = v_ls
        .wait(now_ns(), Duration::from_secs(10), |_| true)
        .unwrap();
    let counts = proxy.up.lock().unwrap().clone();
    let mut per_lane: Vec<u64> = counts
        .iter()
        .map(|(a, n)| n - counts_before.get(a).copied().unwrap_or(0))
        .collect();
    per_lane.sort_unstable();
    let total: u64 = per_lane.iter().sum();
    let forwarded = after.setpoints - before.setpoints;
    eprintln!(
        "lanes: {} client addresses, up datagrams per lane {per_lane:?} (total {total}); {k} setpoints published, {forwarded} forwarded by the vehicle",
        counts.len()
    );
    assert_eq!(counts.len(), link::streams::DEFAULT_LANES, "{counts:?}");
    assert!(forwarded * 10 >= k * 9, "{forwarded} of {k} setpoints");
    // no lane carries the bulk: the busiest has less than half the datagrams
    let busiest = *per_lane.last().unwrap();
    assert!(busiest * 2 < total, "{per_lane:?}");
    // and the three setpoint lanes each carried a real share
    assert!(per_lane[1] * 6 > total, "{per_lane:?}");
    assert!(gs.stop().success());
    assert!(uav.stop().success());
}
