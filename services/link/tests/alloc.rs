//! The link ends' steps (`link::step`) allocate nothing per message or per
//! tick: the vehicle end's setpoint guard (typed and from bytes, accepted,
//! replayed, stale, implausible), its feedback selection with the map's
//! decimation; the ground end's setpoint selection and its feedback guards
//! with the map's expansion; the heartbeats and `LinkState`.

use haptop_core::alloc_count::{count_allocations, CountingAllocator};
use ipc_types::{
    Aged, JoystickSetpoint, LinkState, ObstacleMap, SupervisorState, TrajectorySetpoint,
    VehicleState,
};
use link::monitor::LinkMonitor;
use link::step::{Downlink, GsLinkInputs, GsLinkState, Received, UavLinkInputs, UavLinkState};
use link::wire::{self, Header, Kind, WireBuf, MAX_WIRE_BYTES};
use link::Stream;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

const MS: u64 = 1_000_000;
/// The ground clock runs this far ahead of the vehicle's.
const OFF: i64 = 3_000 * MS as i64;
const G: u64 = 0x61;
const V: u64 = 0x71;

fn g_clock(t: u64) -> u64 {
    (t as i64 + OFF) as u64
}

fn setpoint(k: u64, t: u64) -> JoystickSetpoint {
    JoystickSetpoint {
        t_ns: t,
        seq: k,
        x_r_m: [0.001 * k as f64, 0.0, -1.0],
        xd_r_mps: [0.1, 0.0, 0.0],
        q_m: [0.001, 0.0, 0.0],
        in_sphere: 1,
        device_ok: 1,
        _pad: [0; 6],
    }
}

fn vehicle_state(t: u64) -> VehicleState {
    VehicleState {
        t_ns: t,
        seq: 1,
        x_m: [0.2, 0.1, -1.0],
        v_mps: [0.0; 3],
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        omega_radps: [0.0; 3],
        failsafe: 0,
        _pad: [0; 7],
    }
}

fn trajectory(t: u64) -> TrajectorySetpoint {
    TrajectorySetpoint {
        t_ns: t,
        seq: 1,
        scan_t_ns: t - MS,
        x_d_m: [0.2, 0.1, -1.0],
        v_d_mps: [0.0; 3],
        a_d_mps2: [0.0; 3],
        v_ob_hat_mps: [0.0; 3],
        xr_hat_m: [0.2, 0.1, -1.0],
        xr_hat_dot_mps: [0.0; 3],
        yaw_d_rad: 0.0,
        yaw_rate_d_radps: 0.0,
        mode: 0,
        input_fault: 0,
        _pad: [0; 6],
    }
}

fn supervisor(t: u64) -> SupervisorState {
    SupervisorState {
        t_ns: t,
        seq: 1,
        mode: 1,
        alarm: 0,
        _pad: [0; 6],
        faults: 0,
        safe_hover_events: 0,
        mode_since_ns: t - 1_000 * MS,
    }
}

#[test]
fn the_link_steps_make_zero_allocations_in_10000_ticks() {
    let t0 = 50_000 * MS;
    let mut uav = Box::new(UavLinkState::new(V, 18 * MS, 45 * MS));
    let mut gs = Box::new(GsLinkState::new(G, 4_500_000));
    let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
    let mut ls = LinkState::zeroed();
    let mut map = Box::new(ObstacleMap::zeroed());
    map.n = 400;
    map.n_valid = 400;
    for (i, p) in map.xy_m[..400].iter_mut().enumerate() {
        let a = (i as f32 * 0.6).to_radians();
        *p = [2.0 * a.cos(), 2.0 * a.sin()];
    }
    // heartbeats as bytes, both ways, so both ends sync from their monitors
    let mut g_mon = LinkMonitor::new(LinkState::GROUND, G);
    let mut v_mon = LinkMonitor::new(LinkState::VEHICLE, V);

    let mut accepted = 0u64;
    let mut downlinks = 0u64;
    let mut sent_up = 0u64;
    let mut sent_down = 0u64;
    let n = count_allocations(|| {
        for k in 1..=10_000u64 {
            let now = t0 + k * MS; // vehicle clock
            let now_g = g_clock(now);
            // ---- heartbeats every 20 ms: ground → vehicle, vehicle → ground
            if k % 20 == 0 {
                let (h, hb) = g_mon.next_heartbeat(now_g);
                let n = wire::encode_heartbeat(&h, &hb, &mut buf);
                uav.on_wire(Some(Stream::UpHeartbeat), Some(&buf[..n]), now, now);
                let (h, hb) = uav.monitor.next_heartbeat(now);
                g_mon.on_rx(&h, now_g + MS);
                g_mon.on_heartbeat(&h, &hb, now_g + MS);
                let (h, hb) = v_mon.next_heartbeat(now);
                let n = wire::encode_heartbeat(&h, &hb, &mut buf);
                gs.on_wire(Some(Stream::DownHeartbeat), Some(&buf[..n]), now_g, now_g);
                let (h, hb) = gs.monitor.next_heartbeat(now_g);
                v_mon.on_rx(&h, now + MS);
                v_mon.on_heartbeat(&h, &hb, now + MS);
            }
            // ---- ground tick: the haptic loop's newest setpoint
            let mut sp = setpoint(k, now_g - MS);
            if k % 97 == 0 {
                sp.x_r_m[0] = f64::NAN; // implausible: not sent
            }
            let out = gs.step(
                &GsLinkInputs {
                    setpoint: Aged::at(Some(&sp), now_g),
                },
                now_g,
            );
            // ---- it crosses: as bytes, and typed (a replay of the same)
            if let Some(s) = out.setpoint {
                sent_up += 1;
                let h = Header {
                    kind: Kind::Setpoint,
                    session: G,
                    seq: k,
                    send_ns: now_g,
                };
                let n = wire::encode_setpoint(&h, &s, &mut buf);
                let rx = now + 3 * MS;
                if uav
                    .on_wire(Some(Stream::UpSetpoint), Some(&buf[..n]), rx, rx)
                    .is_some()
                {
                    accepted += 1;
                }
                let r = Received {
                    header: h,
                    body: &s,
                    rx_ns: rx,
                };
                let _ = uav.on_setpoint(&r, Some(OFF), rx);
                // and a stale one (captured 200 ms ago, an old session)
                let old = Header {
                    session: G + 1,
                    send_ns: now_g - 200 * MS,
                    ..h
                };
                let s_old = setpoint(k, now_g - 200 * MS);
                let r = Received {
                    header: old,
                    body: &s_old,
                    rx_ns: rx,
                };
                let _ = uav.on_setpoint(&r, Some(OFF), rx);
            }
            // ---- vehicle tick: feedback and map
            let vs = vehicle_state(now - MS);
            let tr = trajectory(now - MS);
            let su = supervisor(now - 2 * MS);
            map.t_ns = now - 3 * MS;
            map.scan_t_ns = now - 4 * MS;
            let inp = UavLinkInputs {
                vehicle_state: Aged::at(Some(&vs), now),
                trajectory: Aged::at(Some(&tr), now),
                supervisor: Aged::at(Some(&su), now),
                map: Aged::at(Some(&*map), now),
            };
            let out = uav.step(&inp, now);
            let rx_g = now_g + 5 * MS;
            let seq = k;
            let hdr = |kind| Header {
                kind,
                session: V,
                seq,
                send_ns: now,
            };
            if let Some(v) = out.vehicle_state {
                let n = wire::encode_vehicle_state(&hdr(Kind::VehicleState), &v, &mut buf);
                if let Some(Downlink::VehicleState(_)) =
                    gs.on_wire(Some(Stream::DownVehicleState), Some(&buf[..n]), rx_g, rx_g)
                {
                    downlinks += 1;
                }
                sent_down += 1;
            }
            if let Some(t) = out.trajectory {
                let n = wire::encode_trajectory(&hdr(Kind::Trajectory), &t, &mut buf);
                if gs
                    .on_wire(Some(Stream::DownTrajectory), Some(&buf[..n]), rx_g, rx_g)
                    .is_some()
                {
                    downlinks += 1;
                }
                sent_down += 1;
            }
            if let Some(m) = out.supervisor {
                let n = wire::encode_supervisor(&hdr(Kind::Supervisor), &m, &mut buf);
                if gs
                    .on_wire(Some(Stream::DownSupervisor), Some(&buf[..n]), rx_g, rx_g)
                    .is_some()
                {
                    downlinks += 1;
                }
                sent_down += 1;
            }
            if let Some(msg) = out.map {
                let n = wire::encode_map(&hdr(Kind::Map), msg, &mut buf);
                if let Some(Downlink::Map(m)) =
                    gs.on_wire(Some(Stream::DownMap), Some(&buf[..n]), rx_g, rx_g)
                {
                    downlinks += u64::from(m.n_valid > 0);
                }
                sent_down += 1;
            }
            // ---- LinkState of both ends at 50 Hz
            if k % 20 == 0 {
                uav.monitor.fill(now, &mut ls);
                gs.monitor.fill(now_g, &mut ls);
            }
        }
    });
    assert_eq!(n, 0, "allocations in the link steps");
    // the loop did exercise the paths
    assert!(sent_up > 1_500, "{sent_up} setpoints sent up");
    assert!(accepted > 1_500, "{accepted} setpoints accepted");
    let (_, _, replay, stale, malformed, _) = uav.monitor.counters();
    assert!(replay > 1_500 && stale > 1_500, "{replay} {stale}");
    assert_eq!(malformed, 0);
    assert!(sent_down > 1_000, "{sent_down} feedback sent down");
    // all accepted but those sent before the ground had synced (40 ms)
    let (_, _, replay, stale, malformed, _) = gs.monitor.counters();
    assert_eq!((replay, malformed), (0, 0));
    assert!(stale < 20, "{stale}");
    assert_eq!(downlinks + stale, sent_down);
}
