//! The two link processes between two iceoryx2 domains: joystick setpoints
//! published in the ground domain at 1 kHz arrive in the vehicle domain in
//! order, fields intact, `t_ns` preserved within the offset accuracy; the
//! feedback arrives in the ground domain with its stamps mapped; both
//! `LinkState`s report a live, synced link; a restarted ground link is
//! accepted without restarting the vehicle; SIGTERM ends both cleanly with a
//! `STOPPING` health sample.

mod common;

use common::*;
use haptop_runtime::{now_ns, Pub, Sub};
use ipc_types::*;
use link::keys;
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(30);
/// Same host, same clock: the mapped stamps differ from the originals only
/// by the offset estimate's error (≤ half the min RTT; sub-millisecond on
/// loopback). Generous for a loaded VM.
const STAMP_TOL_NS: i64 = 5_000_000;

fn vehicle_state(k: u64) -> VehicleState {
    VehicleState {
        x_m: [1.0 + k as f64 * 1e-3, -2.0, -1.5],
        v_mps: [0.2, 0.0, 0.0],
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        omega_radps: [0.0, 0.01, 0.0],
        ..VehicleState::zeroed()
    }
}

fn trajectory(k: u64) -> TrajectorySetpoint {
    TrajectorySetpoint {
        x_d_m: [1.1 + k as f64 * 1e-3, -2.0, -1.5],
        v_d_mps: [0.2, 0.0, 0.0],
        yaw_d_rad: 0.3,
        mode: Mode::Normal as u8,
        scan_t_ns: now_ns() - 10_000_000,
        ..TrajectorySetpoint::zeroed()
    }
}

/// A wall 1.5 m north of (1, -2), x = 2.5, y from -3 to -1, 2 cm spacing.
fn obstacle_map() -> Box<ObstacleMap> {
    let mut m = Box::new(ObstacleMap::zeroed());
    let n = 101;
    for i in 0..n {
        m.xy_m[i] = [2.5, -3.0 + 0.02 * i as f32];
    }
    m.n = n as u32;
    m.n_valid = n as u32;
    m.scan_t_ns = now_ns() - 20_000_000;
    m
}

#[test]
fn setpoints_and_feedback_cross_between_the_domains() {
    let tmp = TempDir::new("cross");
    let keys_dir = tmp.path().join("keys");
    keys::generate(&keys_dir, VID, &[], false).unwrap();
    let gdom = Domain::new("cross_g");
    let vdom = Domain::new("cross_v");
    let port = free_udp_port();
    let mut uav = uav_link(&vdom, port, &keys_dir, tmp.path(), "1");
    let mut gs = gs_link(&gdom, port, &keys_dir, tmp.path(), "1");

    let gnode = gdom.node("cross-ground");
    let vnode = vdom.node("cross-vehicle");
    let mut sp_pub = Pub::<JoystickSetpoint>::new(&gnode).unwrap();
    let mut sp_sub = Sub::<JoystickSetpoint>::new(&vnode).unwrap();
    let mut vs_pub = Pub::<VehicleState>::new(&vnode).unwrap();
    let mut tr_pub = Pub::<TrajectorySetpoint>::new(&vnode).unwrap();
    let mut su_pub = Pub::<SupervisorState>::new(&vnode).unwrap();
    let mut map_pub = Pub::<ObstacleMap>::new(&vnode).unwrap();
    let mut vs_sub = Sub::<VehicleState>::new(&gnode).unwrap();
    let mut tr_sub = Sub::<TrajectorySetpoint>::new(&gnode).unwrap();
    let mut su_sub = Sub::<SupervisorState>::new(&gnode).unwrap();
    let mut map_sub = Sub::<ObstacleMap>::new(&gnode).unwrap();
    let mut health_sub = Sub::<ServiceHealth>::new(&gnode).unwrap();
    let mut g_ls = LinkWatch::new(&gnode);
    let mut v_ls = LinkWatch::new(&vnode);

    // both ends up and synced
    let t0 = now_ns();
    let ok = wait_for(LONG, || {
        let g = g_ls.latest()?;
        let v = v_ls.latest()?;
        (g.t_ns > t0 && g.peer_ok == 1 && g.synced == 1 && v.peer_ok == 1 && v.synced == 1)
            .then_some(())
    });
    assert!(
        ok.is_some(),
        "link never came up: ground {:?} vehicle {:?}\nuav log:\n{}\ngs log:\n{}",
        g_ls.latest(),
        v_ls.latest(),
        uav.log_text(),
        gs.log_text()
    );

    // ~1 s at 1 kHz; feedback at its rates
    let mut sent_t: Vec<u64> = vec![0];
    let mut got: Vec<JoystickSetpoint> = Vec::new();
    let mut feedback = [0usize; 4];
    let mut sup = SupervisorState {
        mode: Mode::Normal as u8,
        faults: 0,
        mode_since_ns: now_ns() - 1_000_000_000,
        ..SupervisorState::zeroed()
    };
    let map = obstacle_map();
    let mut map = map;
    let start = Instant::now();
    let mut last_vs: Option<VehicleState> = None;
    let mut last_vs_sent: Option<VehicleState> = None;
    let mut last_map: Option<Box<ObstacleMap>> = None;
    let mut last_tr: Option<(TrajectorySetpoint, TrajectorySetpoint)> = None;
    let mut tr_sent: Vec<TrajectorySetpoint> = Vec::new();
    let mut last_su: Option<SupervisorState> = None;
    for k in 1..=1000u64 {
        let mut s = setpoint_of(k);
        sp_pub.publish(&mut s).unwrap();
        sent_t.push(s.t_ns);
        if k % 5 == 0 {
            let mut v = vehicle_state(k);
            vs_pub.publish(&mut v).unwrap();
            last_vs_sent = Some(v);
            let mut t = trajectory(k);
            tr_pub.publish(&mut t).unwrap();
            tr_sent.push(t);
        }
        if k % 20 == 0 {
            su_pub.publish(&mut sup).unwrap();
        }
        if k % 25 == 0 {
            map.scan_t_ns = now_ns() - 20_000_000;
            map_pub.publish(&mut map).unwrap();
        }
        let _ = sp_sub.poll_each(|s| got.push(*s));
        feedback[0] += vs_sub.poll_each(|v| last_vs = Some(*v)).unwrap_or(0);
        feedback[1] += tr_sub
            .poll_each(|t| {
                if let Some(orig) = tr_sent.iter().find(|o| o.x_d_m == t.x_d_m) {
                    last_tr = Some((*orig, *t));
                }
            })
            .unwrap_or(0);
        feedback[2] += su_sub.poll_each(|s| last_su = Some(*s)).unwrap_or(0);
        feedback[3] += map_sub
            .poll_each(|m| last_map = Some(Box::new(*m)))
            .unwrap_or(0);
        // pace at 1 kHz on absolute time
        let due = start + Duration::from_micros(1000 * k);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    // let the tail arrive
    let end = Instant::now();
    while end.elapsed() < Duration::from_millis(200) {
        let _ = sp_sub.poll_each(|s| got.push(*s));
        std::thread::sleep(Duration::from_millis(1));
    }

    // setpoints: in order, fields intact, stamped on arrival (never before
    // their production, never more than the guard's limit after it)
    let ks: Vec<u64> = got.iter().map(k_of).collect();
    // Counts, not rates: every iceoryx2 subscriber buffer here (the
    // gs-link's and this test's) holds 2 samples, so a host that
    // deschedules a process for more than 2 ms overwrites some; the bulk
    // must arrive.
    // gs-link sends the newest at most at 200 Hz (--setpoint-rate-hz):
    // about 200 of the 1000 in this second
    assert!(
        got.len() >= 100 && got.len() <= 230,
        "{} of 1000 setpoints arrived",
        got.len()
    );
    assert!(ks.windows(2).all(|w| w[0] < w[1]), "out of order");
    for s in &got {
        let k = k_of(s);
        assert!((1..=1000).contains(&k));
        assert!(fields_match(s, k), "fields changed: {s:?}");
        let d = s.t_ns as i64 - sent_t[k as usize] as i64;
        assert!(
            d >= -STAMP_TOL_NS && d <= ipc_types::max_age::link::SETPOINT_NS as i64,
            "t_ns of #{k} is {d} ns after its production"
        );
    }
    let seqs: Vec<u64> = got.iter().map(|s| s.seq).collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]));

    // feedback arrived, stamps mapped, content intact
    assert!(
        feedback.iter().all(|n| *n > 0),
        "feedback counts {feedback:?}"
    );
    let v = last_vs.unwrap();
    let vsent = last_vs_sent.unwrap();
    assert_eq!(v.q_wxyz, vsent.q_wxyz);
    assert!((v.t_ns as i64 - now_ns() as i64).abs() < 2_000_000_000);
    let (orig, t) = last_tr.unwrap();
    assert_eq!(
        (t.x_d_m, t.v_d_mps, t.yaw_d_rad, t.mode),
        (orig.x_d_m, orig.v_d_mps, orig.yaw_d_rad, orig.mode)
    );
    assert!((t.t_ns as i64 - orig.t_ns as i64).abs() <= STAMP_TOL_NS);
    assert!((t.scan_t_ns as i64 - orig.scan_t_ns as i64).abs() <= STAMP_TOL_NS);
    let s = last_su.unwrap();
    assert_eq!(s.mode, Mode::Normal as u8);
    assert!((s.mode_since_ns as i64 - sup.mode_since_ns as i64).abs() <= STAMP_TOL_NS);
    let m = last_map.unwrap();
    assert!(m.n >= 2 && m.n_valid == m.n, "map {} / {}", m.n, m.n_valid);
    for p in &m.xy_m[..m.n as usize] {
        assert!(
            (p[0] - 2.5).abs() < 0.011 && (-3.011..=-0.989).contains(&p[1]),
            "{p:?}"
        );
    }
    // both wall ends are kept
    assert!((m.xy_m[0][1] + 3.0).abs() < 0.011);
    assert!((m.xy_m[m.n as usize - 1][1] + 1.0).abs() < 0.011);

    // link health on both sides
    let t1 = now_ns();
    let g = g_ls.wait(t1, LONG, |_| true).unwrap();
    let v = v_ls.wait(t1, LONG, |_| true).unwrap();
    for l in [&g, &v] {
        assert_eq!((l.peer_ok, l.synced), (1, 1), "{l:?}");
        assert!(l.rtt_ns > 0 && l.rtt_ns < 1_000_000_000, "{l:?}");
        assert!(l.rtt_min_ns > 0 && l.rtt_min_ns <= 200_000_000, "{l:?}");
        assert!(l.clock_offset_ns.abs() < STAMP_TOL_NS, "{l:?}");
        assert!(l.rx_msgs > 0);
        assert_eq!((l.rejected_replay, l.rejected_malformed), (0, 0), "{l:?}");
    }
    assert_eq!(g.side, LinkState::GROUND);
    assert_eq!(v.side, LinkState::VEHICLE);
    // at most 200 Hz (--setpoint-rate-hz) for about a second
    assert!(
        (100..=230).contains(&g.setpoints),
        "ground sent {}",
        g.setpoints
    );
    assert!(
        v.setpoints * 2 >= g.setpoints,
        "vehicle forwarded {} of {}",
        v.setpoints,
        g.setpoints
    );
    assert!(v.setpoint_latency_p50_ns > 0);
    assert!(v.setpoint_latency_p99_ns >= v.setpoint_latency_p50_ns);
    eprintln!(
        "cross: {} of 1000 seen; ground sent {}, vehicle forwarded {}, latency p50 {} µs p99 {} µs, rtt {} µs (min {}), offset {} ns, jitter {} µs, lost {}",
        got.len(),
        g.setpoints,
        v.setpoints,
        v.setpoint_latency_p50_ns / 1000,
        v.setpoint_latency_p99_ns / 1000,
        v.rtt_ns / 1000,
        v.rtt_min_ns / 1000,
        v.clock_offset_ns,
        v.jitter_ns / 1000,
        v.lost_msgs
    );

    // the ground link restarts (SIGTERM: a STOPPING health sample); the
    // vehicle accepts the new session without a restart of its own
    let st = gs.stop();
    assert!(st.success(), "gs-link exit {st:?}; log:\n{}", gs.log_text());
    let mut stopping = false;
    let _ = health_sub.poll_each(|h| {
        if h.service == svc::GS_LINK && h.rt_flags & ServiceHealth::STOPPING != 0 {
            stopping = true;
        }
    });
    assert!(stopping, "no STOPPING health sample from gs-link");
    let before = v_ls.latest().unwrap().setpoints;
    let mut gs2 = gs_link(&gdom, port, &keys_dir, tmp.path(), "2");
    let mut k = 5000;
    let mut got2 = 0;
    let ok = wait_for(LONG, || {
        k += 1;
        let mut s = setpoint_of(k);
        sp_pub.publish(&mut s).unwrap();
        let _ = sp_sub.poll_each(|s| {
            if k_of(s) > 5000 {
                got2 += 1;
            }
        });
        std::thread::sleep(Duration::from_millis(1));
        (got2 > 50).then_some(())
    });
    assert!(
        ok.is_some(),
        "no setpoint after the ground link restart; gs log:\n{}\nuav log:\n{}",
        gs2.log_text(),
        uav.log_text()
    );
    let after = v_ls.wait(now_ns(), LONG, |_| true).unwrap();
    assert!(after.setpoints > before);
    assert_eq!(after.peer_ok, 1);

    let st = gs2.stop();
    assert!(
        st.success(),
        "gs-link exit {st:?}; log:\n{}",
        gs2.log_text()
    );
    let st = uav.stop();
    assert!(
        st.success(),
        "uav-link exit {st:?}; log:\n{}",
        uav.log_text()
    );
    let log = uav.log_text();
    assert!(log.contains("QUIC datagrams"), "uav log:\n{log}");
    eprintln!("uav-link log:\n{log}");
}
