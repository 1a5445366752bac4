//! Issue 6, "a captured setpoint cannot be replayed to move the vehicle":
//! with the AUTHORISED ground identity, valid setpoints are published into
//! the vehicle domain; the exact bytes of earlier messages re-sent — of the
//! same session (old sequence number), and of an earlier session captured
//! more than the freshness limit ago — never are, and `LinkState` counts
//! them as `rejected_replay` / `rejected_stale`.

mod common;

use common::*;
use haptop_runtime::{now_ns, Sub};
use ipc_types::max_age::link::SETPOINT_NS;
use ipc_types::{JoystickSetpoint, LinkState};
use link::keys::{self, Role};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(20);

fn drain(sub: &mut Sub<JoystickSetpoint>, seen: &mut Vec<u64>) {
    let _ = sub.poll_each(|s| seen.push(k_of(s)));
}

#[test]
fn replayed_and_stale_setpoints_are_refused_and_counted() {
    let tmp = TempDir::new("replay");
    let keys_dir = tmp.path().join("keys");
    keys::generate(&keys_dir, VID, &[], false).unwrap();
    let vdom = Domain::new("replay_v");
    let port = free_udp_port();
    let mut uav = uav_link(&vdom, port, &keys_dir, tmp.path(), "replay");
    let node = vdom.node("replay-test");
    let mut sp_sub = Sub::<JoystickSetpoint>::new(&node).unwrap();
    let mut ls = LinkWatch::new(&node);

    let gs_creds = keys::load(&keys_dir, Role::Ground).unwrap();
    let fg = wait_for(LONG, || {
        FakeGround::connect(port, &gs_creds, Tls::Mutual, 3000).ok()
    })
    .unwrap_or_else(|| {
        panic!(
            "the authorised ground could not connect; log:\n{}",
            uav.log_text()
        )
    });
    // the vehicle syncs its clock with this session
    let t0 = now_ns();
    ls.wait(t0, LONG, |l| l.synced == 1 && l.peer_ok == 1)
        .unwrap_or_else(|| panic!("vehicle never synced; log:\n{}", uav.log_text()));
    assert!(wait_for(LONG, || fg.setpoint_matched().then_some(())).is_some());

    let mut seen: Vec<u64> = Vec::new();

    // 1. twenty valid setpoints of session A: accepted, published
    let mut captured_a: Vec<Vec<u8>> = Vec::new();
    for k in 1..=20u64 {
        captured_a.push(fg.send_setpoint(setpoint_of(k)));
        std::thread::sleep(Duration::from_millis(2));
        drain(&mut sp_sub, &mut seen);
    }
    let t1 = now_ns();
    let l = ls.wait(t1, LONG, |l| l.setpoints == 20).unwrap_or_else(|| {
        panic!(
            "the 20 valid setpoints were not all forwarded: {:?}",
            ls.latest()
        )
    });
    assert_eq!(
        (l.rejected_replay, l.rejected_stale, l.rejected_malformed),
        (0, 0, 0)
    );
    std::thread::sleep(Duration::from_millis(50));
    drain(&mut sp_sub, &mut seen);
    assert!(
        !seen.is_empty(),
        "no valid setpoint appeared in the vehicle domain"
    );
    assert!(
        seen.windows(2).all(|w| w[0] < w[1]),
        "out of order: {seen:?}"
    );
    assert!(seen.iter().all(|k| (1..=20).contains(k)));

    // 2. the exact bytes of two earlier messages of the SAME session (old
    //    sequence numbers), re-sent at once: refused as replays
    let before = seen.len();
    fg.send_raw(&captured_a[4]);
    fg.send_raw(&captured_a[11]);
    let t2 = now_ns();
    let l = ls
        .wait(t2, LONG, |l| l.rejected_replay == 2)
        .unwrap_or_else(|| panic!("replays not counted: {:?}", ls.latest()));
    assert_eq!(l.setpoints, 20, "a replay was forwarded");
    std::thread::sleep(Duration::from_millis(50));
    drain(&mut sp_sub, &mut seen);
    assert_eq!(seen.len(), before, "a replayed setpoint appeared: {seen:?}");

    // 3. the ground link "restarts" (new session B): accepted without
    //    restarting the vehicle, once the vehicle has synced with B
    fg.new_session();
    std::thread::sleep(Duration::from_millis(300));
    let mut k = 100;
    let accepted_b = wait_for(LONG, || {
        k += 1;
        fg.send_setpoint(setpoint_of(k));
        std::thread::sleep(Duration::from_millis(20));
        ls.latest().filter(|l| l.setpoints > 20)
    });
    assert!(
        accepted_b.is_some(),
        "the new session's setpoints were never accepted"
    );
    let t3 = now_ns();
    let l_b = ls.wait(t3, LONG, |_| true).unwrap();

    // 4. bytes of session A captured more than the freshness limit ago
    //    (its newest, seq 20, never replayed before): refused as stale
    assert!(now_ns() - t1 > SETPOINT_NS);
    fg.send_raw(&captured_a[19]);
    let t4 = now_ns();
    let l = ls
        .wait(t4, LONG, |l| l.rejected_stale == l_b.rejected_stale + 1)
        .unwrap_or_else(|| panic!("the stale replay was not counted: {:?}", ls.latest()));
    assert_eq!(l.setpoints, l_b.setpoints, "a stale replay was forwarded");
    assert_eq!(l.rejected_replay, l_b.rejected_replay);
    std::thread::sleep(Duration::from_millis(50));
    let n_before = seen.len();
    drain(&mut sp_sub, &mut seen);
    assert!(
        seen[n_before..].iter().all(|k| *k > 100),
        "a session-A setpoint appeared after the restart: {seen:?}"
    );
    // and session B's bytes replayed: refused as replays
    let replay_b = fg.send_setpoint(setpoint_of(999));
    std::thread::sleep(Duration::from_millis(5));
    fg.send_raw(&replay_b);
    let t5 = now_ns();
    let l = ls
        .wait(t5, LONG, |l| l.rejected_replay == l_b.rejected_replay + 1)
        .unwrap_or_else(|| panic!("session-B replay not counted: {:?}", ls.latest()));
    eprintln!(
        "replay test: forwarded {}, rejected replay {}, stale {}, malformed {}",
        l.setpoints, l.rejected_replay, l.rejected_stale, l.rejected_malformed
    );
    let l_final: LinkState = l;
    assert_eq!(l_final.rejected_malformed, 0);
    drop(fg);
    assert!(uav.stop().success(), "log:\n{}", uav.log_text());
}
