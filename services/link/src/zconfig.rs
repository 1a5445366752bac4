//! The Zenoh session configuration of each side: QUIC only, TLS 1.3 with
//! mutual authentication, one configured peer, no discovery, and an
//! access-control list.
//!
//! - **Transport**: `transport/link/protocols = ["quic"]`; endpoints carry
//!   `mixed_rel=1` (added when missing), so ONE QUIC connection carries a
//!   reliable link (QUIC streams, one per priority: Zenoh's declarations
//!   and keep-alives) and a best-effort companion link over QUIC DATAGRAM
//!   frames (1150-byte batches): every link message is published
//!   `Reliability::BestEffort`, so it goes over datagrams — never
//!   retransmitted, no head-of-line blocking behind a lost packet.
//! - **Security**: `enable_mtls`, `root_ca_certificate` = the installation
//!   CA, the side's own certificate and key (`listen_*` on the vehicle,
//!   `connect_*` on the ground, given in memory as base64 after the
//!   permission check), `verify_name_on_connect = true`,
//!   `close_link_on_expiration = true`. Peer mode with multicast scouting
//!   and gossip off: the vehicle only listens, the ground only connects to
//!   the configured endpoint.
//! - **ACL** ([`acl_json`]): default deny, subjects by certificate common
//!   name.

use crate::keys::Credentials;
use crate::streams::{down_all, ground_cn, up_all, vehicle_cn};
use base64::Engine;
use serde_json::json;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::str::FromStr;
use zenoh::config::EndPoint;

/// Zenoh lease of the link session \[ms\]: a dead peer's session is closed
/// after this, and the ground side dials again (the application's own
/// heartbeats detect loss in 100 ms; the lease only decides when Zenoh
/// gives up a session and reconnects — a restarted vehicle link is rejoined
/// about one lease after its restart). Keep-alives (lease / 4) go over the
/// reliable stream, so WiFi loss does not expire a live session.
pub const LEASE_MS: u64 = 2_000;
/// First reconnect delay of the ground side \[ms\] (doubled per attempt).
pub const RETRY_INIT_MS: u64 = 250;
/// Longest reconnect delay of the ground side \[ms\].
pub const RETRY_MAX_MS: u64 = 1_000;
/// Most sessions the vehicle accepts at once: the ground station's lanes,
/// as many again while a restarted ground link's old sessions linger for
/// their lease, and two for refused attempts (a rogue peer).
pub const MAX_SESSIONS: u64 = 2 * crate::streams::MAX_LANES as u64 + 2;

/// Which side a configuration is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The ground station: connects.
    Ground,
    /// The vehicle: listens.
    Vehicle,
}

/// A checked link endpoint: `quic/<host>:<port>` with `mixed_rel=1`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkEndpoint {
    /// The endpoint as Zenoh takes it.
    pub endpoint: String,
    /// The socket address it resolves to.
    pub addr: SocketAddr,
}

/// Parses and checks an endpoint (`quic/HOST:PORT`, optional `?metadata`
/// and `#config`), adding `mixed_rel=1`. Only QUIC; `rel`, `prio` and
/// `mixed_rel=0` are refused (the link decides its reliability per
/// message); the address must resolve.
pub fn parse_endpoint(s: &str) -> Result<LinkEndpoint, String> {
    let bad = |why: &str| format!("bad endpoint {s:?}: {why}");
    let mut ep = check_endpoint_syntax(s)?;
    let address = ep.address().as_str().to_string();
    let addr = address
        .to_socket_addrs()
        .map_err(|e| bad(&format!("cannot resolve {address:?}: {e}")))?
        .next()
        .ok_or_else(|| bad(&format!("{address:?} resolves to nothing")))?;
    if addr.port() == 0 {
        return Err(bad("port 0 (give the port the other side uses)"));
    }
    ep.metadata_mut()
        .insert("mixed_rel", "1")
        .map_err(|e| bad(&e.to_string()))?;
    Ok(LinkEndpoint {
        endpoint: ep.to_string(),
        addr,
    })
}

/// The checks of [`parse_endpoint`] that need no name resolution (what
/// `haptop config check` can verify on any host): Zenoh's endpoint syntax,
/// the `quic` protocol, the allowed metadata, a `HOST:PORT` address with a
/// port in 1..=65535.
pub fn check_endpoint_syntax(s: &str) -> Result<EndPoint, String> {
    let bad = |why: &str| format!("bad endpoint {s:?}: {why}");
    let ep = EndPoint::from_str(s).map_err(|e| bad(&e.to_string()))?;
    if ep.protocol().as_str() != "quic" {
        return Err(bad(
            "only quic/HOST:PORT is supported (TLS 1.3 with datagrams; there is no unencrypted mode)",
        ));
    }
    for (k, v) in ep.metadata().iter() {
        match (k, v) {
            ("mixed_rel", "1") | ("multistream", _) => {}
            _ => return Err(bad(&format!("metadata {k}={v} is not allowed"))),
        }
    }
    let address = ep.address().as_str();
    match address.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() => match port.parse::<u16>() {
            Ok(0) => Err(bad("port 0 (give the port the other side uses)")),
            Ok(_) => Ok(ep),
            Err(_) => Err(bad(&format!("{port:?} is not a UDP port"))),
        },
        _ => Err(bad(&format!("{address:?} is not HOST:PORT"))),
    }
}

/// Whether the endpoint's host is the unspecified address (`0.0.0.0`,
/// `[::]`): a place to listen, never one to connect to.
pub fn is_unspecified(ep: &LinkEndpoint) -> bool {
    ep.addr.ip().is_unspecified()
}

/// Fails with a clear message when the UDP port of `ep` cannot be bound
/// (in use, or not an address of this host). The socket is released at
/// once; Zenoh binds it right after.
pub fn check_listen_port(ep: &LinkEndpoint) -> Result<(), String> {
    match UdpSocket::bind(ep.addr) {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => Err(format!(
            "cannot listen on {}: UDP port {} is already in use",
            ep.endpoint,
            ep.addr.port()
        )),
        Err(e) => Err(format!("cannot listen on {}: {e}", ep.endpoint)),
    }
}

/// The ACL of one side (Zenoh `access_control`), default deny:
///
/// - vehicle: from `haptop-gs-<id>` it accepts `put` on `up/**` and the
///   ground's subscriber declarations on `down/**`; it sends `put` on
///   `down/**` only to `haptop-gs-<id>`. It announces its own `up/**`
///   subscriber to every mTLS-authenticated peer, so that a put from a
///   wrong identity really reaches it and is refused by the ingress rule
///   (tested), instead of never being routed.
/// - ground: from `haptop-uav-<id>` it accepts `put` on `down/**` and the
///   vehicle's subscriber declarations on `up/**`; it sends `put` on `up/**`
///   and its `down/**` subscriber only to `haptop-uav-<id>`.
pub fn acl_json(side: Side, vehicle_id: &str) -> serde_json::Value {
    let up = up_all(vehicle_id);
    let down = down_all(vehicle_id);
    let rule = |id: &str, flow: &str, msg: &str, key: &str| json!({"id": id, "permission": "allow", "flows": [flow], "messages": [msg], "key_exprs": [key]});
    match side {
        Side::Vehicle => json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [
                rule("up_put_in", "ingress", "put", &up),
                rule("down_sub_in", "ingress", "declare_subscriber", &down),
                rule("down_put_out", "egress", "put", &down),
                rule("up_sub_out", "egress", "declare_subscriber", &up),
            ],
            "subjects": [
                {"id": "ground", "cert_common_names": [ground_cn(vehicle_id)]},
                {"id": "authenticated"},
            ],
            "policies": [
                {"id": "ground_station", "rules": ["up_put_in", "down_sub_in", "down_put_out"], "subjects": ["ground"]},
                {"id": "announce", "rules": ["up_sub_out"], "subjects": ["authenticated"]},
            ],
        }),
        Side::Ground => json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [
                rule("down_put_in", "ingress", "put", &down),
                rule("up_sub_in", "ingress", "declare_subscriber", &up),
                rule("up_put_out", "egress", "put", &up),
                rule("down_sub_out", "egress", "declare_subscriber", &down),
            ],
            "subjects": [
                {"id": "vehicle", "cert_common_names": [vehicle_cn(vehicle_id)]},
            ],
            "policies": [
                {"id": "vehicle", "rules": ["down_put_in", "up_sub_in", "up_put_out", "down_sub_out"], "subjects": ["vehicle"]},
            ],
        }),
    }
}

fn b64(v: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(v)
}

/// The TLS section: mTLS with the CA and the side's own pair (in memory).
fn tls_json(side: Side, c: &Credentials) -> serde_json::Value {
    let mut t = json!({
        "root_ca_certificate_base64": b64(&c.ca_pem),
        "enable_mtls": true,
        "verify_name_on_connect": true,
        "close_link_on_expiration": true,
    });
    let (cert_key, key_key) = match side {
        Side::Vehicle => ("listen_certificate_base64", "listen_private_key_base64"),
        Side::Ground => ("connect_certificate_base64", "connect_private_key_base64"),
    };
    t[cert_key] = json!(b64(&c.cert_pem));
    t[key_key] = json!(b64(&c.key_pem));
    t
}

/// The whole Zenoh configuration (JSON) of one side. `acl: false` only
/// for test clients (a rogue peer has no reason to filter).
pub fn config_json(
    side: Side,
    vehicle_id: &str,
    endpoint: &LinkEndpoint,
    creds: &Credentials,
    acl: bool,
) -> serde_json::Value {
    let (listen, connect): (Vec<&str>, Vec<&str>) = match side {
        Side::Vehicle => (vec![endpoint.endpoint.as_str()], vec![]),
        Side::Ground => (vec![], vec![endpoint.endpoint.as_str()]),
    };
    let mut c = json!({
        "mode": "peer",
        "listen": {"endpoints": listen, "timeout_ms": 0, "exit_on_failure": true},
        "connect": {
            "endpoints": connect,
            "timeout_ms": -1,
            "exit_on_failure": false,
            "retry": {"period_init_ms": RETRY_INIT_MS, "period_max_ms": RETRY_MAX_MS, "period_increase_factor": 2},
        },
        "open": {"return_conditions": {"connect_scouted": false, "declares": false}},
        "scouting": {
            "multicast": {"enabled": false},
            "gossip": {"enabled": false},
        },
        "timestamping": {"enabled": false},
        "adminspace": {"enabled": false},
        "transport": {
            "unicast": {
                "lowlatency": false,
                "qos": {"enabled": true},
                "max_sessions": MAX_SESSIONS,
            },
            "link": {
                "protocols": ["quic"],
                "tx": {"lease": LEASE_MS, "keep_alive": 4},
                "tls": tls_json(side, creds),
            },
        },
    });
    if acl {
        c["access_control"] = acl_json(side, vehicle_id);
    }
    c
}

/// [`config_json`] as a `zenoh::Config`.
pub fn session_config(
    side: Side,
    vehicle_id: &str,
    endpoint: &LinkEndpoint,
    creds: &Credentials,
    acl: bool,
) -> Result<zenoh::Config, String> {
    let j = config_json(side, vehicle_id, endpoint, creds, acl);
    zenoh::Config::from_json5(&j.to_string()).map_err(|e| format!("zenoh configuration: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::{credentials_from_pem, KeySet, Role};

    #[test]
    fn endpoints_are_checked_and_get_mixed_reliability() {
        let e = parse_endpoint("quic/127.0.0.1:7447").unwrap();
        assert_eq!(e.endpoint, "quic/127.0.0.1:7447?mixed_rel=1");
        assert_eq!(e.addr.port(), 7447);
        let e = parse_endpoint("quic/127.0.0.1:7447?mixed_rel=1").unwrap();
        assert_eq!(e.endpoint, "quic/127.0.0.1:7447?mixed_rel=1");
        assert!(parse_endpoint("quic/localhost:9000").is_ok());
        for bad in [
            "tcp/127.0.0.1:7447",
            "udp/127.0.0.1:7447",
            "quic/127.0.0.1",
            "quic/127.0.0.1:99999",
            "127.0.0.1:7447",
            "quic/127.0.0.1:7447?rel=1",
            "quic/127.0.0.1:7447?mixed_rel=0",
            "quic/no.such.host.invalid:7447",
            "",
        ] {
            let r = parse_endpoint(bad);
            assert!(r.is_err(), "{bad:?} accepted: {r:?}");
            assert!(r.unwrap_err().starts_with("bad endpoint"));
        }
    }

    #[test]
    fn the_syntax_check_needs_no_resolution() {
        // a name this host cannot resolve passes the syntax check only
        assert!(check_endpoint_syntax("quic/no.such.host.invalid:7447").is_ok());
        assert!(check_endpoint_syntax("quic/[::]:7447").is_ok());
        for bad in [
            "tcp/127.0.0.1:7447",
            "quic/127.0.0.1",
            "quic/127.0.0.1:99999",
            "quic/127.0.0.1:0",
            "quic/:7447",
            "quic/127.0.0.1:7447?rel=1",
            "",
        ] {
            let r = check_endpoint_syntax(bad);
            assert!(r.is_err(), "{bad:?} accepted");
            assert!(r.unwrap_err().starts_with("bad endpoint"));
        }
        assert!(is_unspecified(
            &parse_endpoint("quic/0.0.0.0:7447").unwrap()
        ));
        assert!(!is_unspecified(
            &parse_endpoint("quic/127.0.0.1:7447").unwrap()
        ));
    }

    #[test]
    fn a_bound_port_is_reported_in_use() {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = s.local_addr().unwrap().port();
        let e = parse_endpoint(&format!("quic/127.0.0.1:{port}")).unwrap();
        let msg = check_listen_port(&e).unwrap_err();
        assert!(msg.contains("already in use"), "{msg}");
        drop(s);
        assert!(check_listen_port(&e).is_ok());
    }

    #[test]
    fn configs_parse_for_both_sides() {
        let ks = KeySet::new("uav1", &[]).unwrap();
        let ep = parse_endpoint("quic/127.0.0.1:7447").unwrap();
        let g = credentials_from_pem(Role::Ground, &ks.ca_pem(), &ks.ground);
        let v = credentials_from_pem(Role::Vehicle, &ks.ca_pem(), &ks.vehicle);
        session_config(Side::Ground, "uav1", &ep, &g, true).expect("ground config");
        session_config(Side::Vehicle, "uav1", &ep, &v, true).expect("vehicle config");
        let j = config_json(Side::Vehicle, "uav1", &ep, &v, true);
        assert_eq!(j["transport"]["link"]["protocols"], json!(["quic"]));
        assert_eq!(j["scouting"]["multicast"]["enabled"], json!(false));
        assert_eq!(j["transport"]["link"]["tls"]["enable_mtls"], json!(true));
        assert_eq!(j["access_control"]["default_permission"], json!("deny"));
        assert_eq!(
            j["access_control"]["subjects"][0]["cert_common_names"],
            json!(["haptop-gs-uav1"])
        );
    }
}
