//! Hot restart of the VEHICLE link (crash: SIGKILL): the ground link
//! reconnects by itself and setpoints flow again; `LinkState` of the ground
//! side reports the peer lost meanwhile.

mod common;

use common::*;
use haptop_runtime::{now_ns, Pub, Sub};
use ipc_types::JoystickSetpoint;
use link::keys;
use std::time::{Duration, Instant};

#[test]
fn a_crashed_vehicle_link_is_rejoined_after_its_restart() {
    let tmp = TempDir::new("restart");
    let keys_dir = tmp.path().join("keys");
    keys::generate(&keys_dir, VID, &[], false).unwrap();
    let gdom = Domain::new("restart_g");
    let vdom = Domain::new("restart_v");
    let port = free_udp_port();
    let mut uav = uav_link(&vdom, port, &keys_dir, tmp.path(), "1");
    let mut gs = gs_link(&gdom, port, &keys_dir, tmp.path(), "1");
    let gnode = gdom.node("restart-ground");
    let vnode = vdom.node("restart-vehicle");
    let mut sp_pub = Pub::<JoystickSetpoint>::new(&gnode).unwrap();
    let mut sp_sub = Sub::<JoystickSetpoint>::new(&vnode).unwrap();
    let mut g_ls = LinkWatch::new(&gnode);

    let mut k = 0u64;
    let mut flow = |sp_pub: &mut Pub<JoystickSetpoint>, sp_sub: &mut Sub<JoystickSetpoint>| {
        let mut n = 0;
        let ok = wait_for(Duration::from_secs(30), || {
            k += 1;
            let mut s = setpoint_of(k);
            sp_pub.publish(&mut s).unwrap();
            std::thread::sleep(Duration::from_millis(1));
            n += sp_sub.poll_each(|_| {}).unwrap_or(0);
            (n >= 20).then_some(())
        });
        ok.is_some()
    };
    assert!(
        flow(&mut sp_pub, &mut sp_sub),
        "no flow; uav:\n{}\ngs:\n{}",
        uav.log_text(),
        gs.log_text()
    );

    // crash and restart the vehicle link on the same port
    uav.signal(libc::SIGKILL);
    let _ = uav.child.wait();
    let t_kill = now_ns();
    g_ls.wait(t_kill, Duration::from_secs(10), |l| l.peer_ok == 0)
        .expect("the ground never noticed the lost peer");
    let lost_after_ms = (now_ns() - t_kill) / 1_000_000;
    // the dead node's resources are reclaimed by the next node of the domain
    let mut uav2 = uav_link(&vdom, port, &keys_dir, tmp.path(), "2");
    let t0 = Instant::now();
    drop(sp_sub);
    let mut sp_sub = Sub::<JoystickSetpoint>::new(&vnode).unwrap();
    assert!(
        flow(&mut sp_pub, &mut sp_sub),
        "no flow after the restart; uav:\n{}\ngs:\n{}",
        uav2.log_text(),
        gs.log_text()
    );
    eprintln!(
        "restart: ground saw the peer lost {lost_after_ms} ms after the kill; setpoints flowed again {} ms after the restart",
        t0.elapsed().as_millis()
    );
    assert!(gs.stop().success(), "gs:\n{}", gs.log_text());
    assert!(uav2.stop().success(), "uav:\n{}", uav2.log_text());
}
