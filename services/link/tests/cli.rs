//! Bad input makes both binaries exit non-zero at once with one clear line:
//! a private key readable by group or others (the mode and `chmod 600`), a
//! missing key file, a bad endpoint, a port in use, a missing argument, a
//! bad vehicle id.

mod common;

use common::*;
use link::keys;
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `bin args`, returns (exit code, stderr); fails after 20 s.
fn run(bin: &str, args: &[&str]) -> (i32, String) {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let log = std::env::temp_dir().join(format!("hlink_{}_cli_{n}.log", std::process::id()));
    let f = std::fs::File::create(&log).unwrap();
    let mut c = Command::new(bin)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let st = loop {
        if let Some(st) = c.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = c.kill();
            let _ = c.wait();
            panic!("{bin} {args:?} did not exit within 20 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (st.code().unwrap_or(-1), err)
}

fn one_line(err: &str) -> &str {
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "not one line: {err:?}");
    lines[0]
}

#[test]
fn a_group_or_world_readable_key_is_refused_with_the_mode_and_the_fix() {
    let tmp = TempDir::new("cli_perm");
    let k = tmp.path().join("keys");
    keys::generate(&k, VID, &[], false).unwrap();
    let kd = k.display().to_string();
    let port = free_udp_port().to_string();
    for (bin, key, ep_flag) in [
        (UAV_LINK, "uav.key", "--listen"),
        (GS_LINK, "gs.key", "--connect"),
    ] {
        let p = k.join(key);
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let ep = format!("quic/127.0.0.1:{port}");
        let (code, err) = run(bin, &["--keys", &kd, ep_flag, &ep]);
        assert_ne!(code, 0, "{bin} accepted a 0644 key");
        let l = one_line(&err);
        assert!(l.contains("0644") && l.contains("chmod 600"), "{l}");
        assert!(l.contains(&p.display().to_string()), "{l}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
}

#[test]
fn other_bad_input_is_one_clear_line_and_a_failure() {
    let tmp = TempDir::new("cli_bad");
    let k = tmp.path().join("keys");
    keys::generate(&k, VID, &[], false).unwrap();
    let kd = k.display().to_string();
    let port = free_udp_port();
    let ep = format!("quic/127.0.0.1:{port}");

    // bad endpoints
    for bad in [
        "tcp/127.0.0.1:7447",
        "quic/127.0.0.1",
        "quic/127.0.0.1:7447?rel=1",
    ] {
        let (code, err) = run(UAV_LINK, &["--keys", &kd, "--listen", bad]);
        assert_ne!(code, 0);
        assert!(one_line(&err).contains("bad endpoint"), "{err}");
        let (code, err) = run(GS_LINK, &["--keys", &kd, "--connect", bad]);
        assert_ne!(code, 0);
        assert!(one_line(&err).contains("bad endpoint"), "{err}");
    }
    // a port in use
    let s = std::net::UdpSocket::bind(("127.0.0.1", port)).unwrap();
    let (code, err) = run(UAV_LINK, &["--keys", &kd, "--listen", &ep]);
    assert_ne!(code, 0);
    assert!(one_line(&err).contains("already in use"), "{err}");
    drop(s);
    // a missing key file, a missing directory
    std::fs::remove_file(k.join("gs.key")).unwrap();
    let (code, err) = run(GS_LINK, &["--keys", &kd, "--connect", &ep]);
    assert_ne!(code, 0);
    assert!(one_line(&err).contains("gs.key"), "{err}");
    let (code, err) = run(UAV_LINK, &["--keys", "/nonexistent/keys", "--listen", &ep]);
    assert_ne!(code, 0);
    assert!(one_line(&err).contains("/nonexistent/keys"), "{err}");
    // a missing argument, an unknown one, a bad vehicle id
    let (code, err) = run(GS_LINK, &["--keys", &kd]);
    assert_eq!(code, 2);
    assert!(one_line(&err).contains("--connect"), "{err}");
    let (code, err) = run(UAV_LINK, &["--keys", &kd, "--insecure-no-tls"]);
    assert_eq!(code, 2);
    assert!(one_line(&err).contains("--insecure-no-tls"), "{err}");
    let (code, err) = run(
        UAV_LINK,
        &["--keys", &kd, "--vehicle-id", "a/b", "--listen", &ep],
    );
    assert_ne!(code, 0);
    assert!(one_line(&err).contains("vehicle id"), "{err}");
    // --help works and succeeds
    let (code, _) = run(UAV_LINK, &["--help"]);
    assert_eq!(code, 0);
}
