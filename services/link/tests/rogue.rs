//! Issue 6, "an unauthenticated or unauthorised peer cannot inject a
//! setpoint": against a running `haptop-uav-link`, this test opens Zenoh
//! sessions of its own that speak the full ground protocol (heartbeats
//! echoing the vehicle's, so that the vehicle WOULD sync and accept, and
//! well-formed, fresh setpoints at 1 kHz on `haptop/uav1/up/setpoint`):
//!
//! - (a) no client certificate (trusting the CA): the vehicle ends the
//!   handshake ("peer sent no certificates" in its `RUST_LOG=quinn_proto=debug`
//!   log); no session;
//! - (a') no TLS configuration at all: the client itself refuses the
//!   vehicle's certificate (UnknownIssuer); no session;
//! - (b) a ground certificate with the RIGHT name (`haptop-gs-uav1`) from a
//!   DIFFERENT CA: the vehicle refuses it ("invalid peer certificate:
//!   BadSignature"); no session;
//! - (c) valid certificates of the right CA with the wrong identity — the
//!   vehicle's own (`haptop-uav-uav1`) and another vehicle's ground station
//!   (`haptop-gs-uav2`): the session connects and the vehicle's
//!   subscription is announced to it (its publisher matches), so its puts go
//!   on the wire — and the vehicle's ingress ACL drops them ("unauthorized
//!   to Put (ingress) on haptop/uav1/up/setpoint" in its
//!   `RUST_LOG=zenoh::net::routing::interceptor=trace` log): nothing reaches
//!   the link's application (`rx_msgs` unchanged) and no setpoint appears.
//!   They receive no feedback either (egress ACL).
//!
//! A positive control (the authorised identity, same harness) shows the
//! harness does inject when allowed.

mod common;

use common::*;
use haptop_runtime::{now_ns, Sub};
use ipc_types::{JoystickSetpoint, LinkState};
use link::keys::{self, credentials_from_pem, KeySet, Role};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(20);

struct Outcome {
    name: &'static str,
    connected: Option<String>,
    peers: usize,
    matched: bool,
    feedback_msgs: u64,
}

/// Runs one rogue attempt for ~0.6 s; returns what happened.
fn attempt(
    name: &'static str,
    port: u16,
    creds: &keys::Credentials,
    tls: Tls,
    sp_sub: &mut Sub<JoystickSetpoint>,
    ls: &mut LinkWatch,
) -> Outcome {
    let before: LinkState = ls.latest().expect("vehicle LinkState");
    let r = FakeGround::connect(port, creds, tls, 3000);
    let out = match r {
        Err(e) => Outcome {
            name,
            connected: Some(format!("refused: {}", e.lines().next().unwrap_or(""))),
            peers: 0,
            matched: false,
            feedback_msgs: 0,
        },
        Ok(fg) => {
            // give declarations time to arrive
            let matched = common::wait_for(Duration::from_secs(3), || {
                fg.setpoint_matched().then_some(())
            })
            .is_some();
            let t0 = Instant::now();
            let mut k = 10_000;
            while t0.elapsed() < Duration::from_millis(600) {
                k += 1;
                fg.send_setpoint(setpoint_of(k));
                std::thread::sleep(Duration::from_millis(1));
            }
            std::thread::sleep(Duration::from_millis(200));
            let o = Outcome {
                name,
                connected: None,
                peers: fg.peers(),
                matched,
                feedback_msgs: fg.down_msgs.load(std::sync::atomic::Ordering::Relaxed),
            };
            drop(fg);
            o
        }
    };
    // nothing reached the vehicle link's application, nothing was published
    let t = now_ns();
    let after = ls.wait(t, LONG, |_| true).expect("vehicle LinkState");
    let mut appeared = 0;
    let _ = sp_sub.poll_each(|_| appeared += 1);
    eprintln!(
        "rogue ({}): {} peers={} publisher_matched={} feedback_received={} | vehicle: rx_msgs {} -> {}, setpoints {} -> {}, rejected replay/stale/malformed {}/{}/{}, setpoints appeared {}",
        out.name,
        out.connected.clone().unwrap_or_else(|| "session opened".into()),
        out.peers,
        out.matched,
        out.feedback_msgs,
        before.rx_msgs,
        after.rx_msgs,
        before.setpoints,
        after.setpoints,
        after.rejected_replay,
        after.rejected_stale,
        after.rejected_malformed,
        appeared
    );
    assert_eq!(
        appeared, 0,
        "{name}: a rogue setpoint appeared in the vehicle domain"
    );
    assert_eq!(
        after.setpoints, before.setpoints,
        "{name}: a rogue setpoint was forwarded"
    );
    assert_eq!(
        after.rx_msgs, before.rx_msgs,
        "{name}: rogue messages reached the link"
    );
    assert_eq!(
        (
            after.rejected_replay,
            after.rejected_stale,
            after.rejected_malformed
        ),
        (
            before.rejected_replay,
            before.rejected_stale,
            before.rejected_malformed
        )
    );
    assert_eq!(
        after.peer_ok, 0,
        "{name}: the vehicle took a rogue for its ground station"
    );
    out
}

#[test]
fn rogue_peers_cannot_inject_setpoints() {
    let tmp = TempDir::new("rogue");
    let keys_dir = tmp.path().join("keys");
    // the installation's credentials (kept in memory too: its CA issues the
    // wrong-identity certificate of attempt (c2))
    let set = KeySet::new(VID, &[]).unwrap();
    set.write(&keys_dir, false).unwrap();
    // another installation's CA, with a certificate of the RIGHT name
    let other = KeySet::new(VID, &[]).unwrap();

    let vdom = Domain::new("rogue_v");
    let port = free_udp_port();
    let mut uav = uav_link(&vdom, port, &keys_dir, tmp.path(), "rogue");
    let node = vdom.node("rogue-test");
    let mut sp_sub = Sub::<JoystickSetpoint>::new(&node).unwrap();
    let mut ls = LinkWatch::new(&node);
    ls.wait(0, LONG, |_| true)
        .unwrap_or_else(|| panic!("no vehicle LinkState; log:\n{}", uav.log_text()));

    let ca = set.ca_pem();
    // (a) trusts the CA, no client certificate
    let a = attempt(
        "a: no client certificate",
        port,
        &credentials_from_pem(Role::Ground, &ca, &set.ground),
        Tls::NoClientCert,
        &mut sp_sub,
        &mut ls,
    );
    assert!(a.connected.is_some() || a.peers == 0, "(a) connected");
    // (a') no TLS configuration at all
    let a2 = attempt(
        "a': no TLS configuration",
        port,
        &credentials_from_pem(Role::Ground, &ca, &set.ground),
        Tls::Nothing,
        &mut sp_sub,
        &mut ls,
    );
    assert!(a2.connected.is_some() || a2.peers == 0, "(a') connected");
    // (b) the right CN from another CA (it trusts our CA, so only the
    //     vehicle's check of ITS certificate can stop it)
    let b = attempt(
        "b: haptop-gs-uav1 signed by another CA",
        port,
        &keys::Credentials {
            role: Role::Ground,
            ca_pem: ca.as_bytes().to_vec(),
            cert_pem: other.ground.cert_pem.as_bytes().to_vec(),
            key_pem: other.ground.key_pem.as_bytes().to_vec(),
        },
        Tls::Mutual,
        &mut sp_sub,
        &mut ls,
    );
    assert!(b.connected.is_some() || b.peers == 0, "(b) connected");
    // (c1) the right CA, the vehicle's own identity
    let c1 = attempt(
        "c1: the vehicle's own certificate haptop-uav-uav1",
        port,
        &credentials_from_pem(Role::Ground, &ca, &set.vehicle),
        Tls::Mutual,
        &mut sp_sub,
        &mut ls,
    );
    // (c2) the right CA, another vehicle's ground station
    let third = set.issue("haptop-gs-uav2", &[]).unwrap();
    let c2 = attempt(
        "c2: another vehicle's ground station haptop-gs-uav2",
        port,
        &credentials_from_pem(Role::Ground, &ca, &third),
        Tls::Mutual,
        &mut sp_sub,
        &mut ls,
    );
    for c in [&c1, &c2] {
        // it is the ACL that stopped it: the session was up and the put
        // had a route to the vehicle
        assert!(c.connected.is_none(), "{}: {:?}", c.name, c.connected);
        assert_eq!(c.peers, 1, "{}: not connected", c.name);
        assert!(
            c.matched,
            "{}: the vehicle's subscription was not announced",
            c.name
        );
        assert_eq!(
            c.feedback_msgs, 0,
            "{}: the rogue received feedback",
            c.name
        );
    }

    // positive control: the same harness with the authorised identity
    let gs = keys::load(&keys_dir, Role::Ground).unwrap();
    let fg = FakeGround::connect(port, &gs, Tls::Mutual, 3000).expect("authorised ground");
    let t = now_ns();
    ls.wait(t, LONG, |l| l.synced == 1)
        .expect("vehicle never synced with the authorised ground");
    let mut appeared = 0;
    let ok = wait_for(LONG, || {
        fg.send_setpoint(setpoint_of(1));
        let _ = sp_sub.poll_each(|_| appeared += 1);
        (appeared > 0).then_some(())
    });
    assert!(
        ok.is_some(),
        "the authorised ground could not inject either: the test proves nothing"
    );
    assert!(fg.down_msgs.load(std::sync::atomic::Ordering::Relaxed) > 0);
    eprintln!("positive control: authorised ground's setpoints appear ({appeared})");
    drop(fg);
    assert!(uav.stop().success(), "log:\n{}", uav.log_text());
}
