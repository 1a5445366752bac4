//! `haptop-gs-link --config FILE` and `haptop-uav-link --config FILE`: the
//! `[link]` section of the host file, each error class refused with its
//! `file:line:col` message; the flags win over the file; the ground end
//! refuses to dial a listen address.

use haptop_config_schema::testing::{assert_prints, assert_refused, run};

const GS: &str = env!("CARGO_BIN_EXE_haptop-gs-link");
const UAV: &str = env!("CARGO_BIN_EXE_haptop-uav-link");

mod gs {
    haptop_config_schema::config_binary_tests!(
        bin: super::GS,
        section: "link", key: "watchdog_ms", col: "15",
        value: "900", wrong: "\"long\"", expected: "an integer (ms)",
        out: "50", range: "[100, 600000] ms", allowed: "vehicle_id, endpoint, keys_dir, watchdog_ms",
    );
}

mod uav {
    haptop_config_schema::config_binary_tests!(
        bin: super::UAV,
        section: "link", key: "watchdog_ms", col: "15",
        value: "900", wrong: "\"long\"", expected: "an integer (ms)",
        out: "50", range: "[100, 600000] ms", allowed: "vehicle_id, endpoint, keys_dir, watchdog_ms",
    );
}

const FILE: &str = "[link]\nvehicle_id = \"hexa-2\"\nendpoint = \"quic/192.168.1.20:7447\"\nkeys_dir = \"/etc/k\"\n[haptic]\nnot_mine = 1\n";

#[test]
fn config_the_file_is_read_and_each_flag_wins_over_it() {
    for bin in [GS, UAV] {
        let r = run(bin, "file", FILE, &[]);
        assert_prints(&r, "vehicle_id = \"hexa-2\"");
        assert_prints(&r, "endpoint = \"quic/192.168.1.20:7447\"");
        assert_prints(&r, "keys_dir = \"/etc/k\"");
    }
    let r = run(
        GS,
        "flags",
        FILE,
        &[
            "--vehicle-id",
            "uav7",
            "--connect",
            "quic/10.0.0.7:7000",
            "--keys",
            "/k",
        ],
    );
    assert_prints(&r, "vehicle_id = \"uav7\"");
    assert_prints(&r, "endpoint = \"quic/10.0.0.7:7000\"");
    assert_prints(&r, "keys_dir = \"/k\"");
    let r = run(UAV, "flags", FILE, &["--listen", "quic/0.0.0.0:7000"]);
    assert_prints(&r, "endpoint = \"quic/0.0.0.0:7000\"");
    assert_prints(&r, "vehicle_id = \"hexa-2\"");
}

#[test]
fn config_strings_are_typed_and_checked_at_their_section() {
    for bin in [GS, UAV] {
        let r = run(bin, "type", "[link]\nvehicle_id = 7\n", &[]);
        assert_refused(
            &r,
            "2:14",
            "vehicle_id = 7: wrong type: expected a string (id)",
        );
        let r = run(bin, "empty", "[link]\nkeys_dir = \"\"\n", &[]);
        assert_refused(&r, "2:12", "keys_dir = \"\": must not be empty");
        let r = run(bin, "id", "[link]\nvehicle_id = \"a/b\"\n", &[]);
        assert_refused(&r, "1:2", "[link]: vehicle id \"a/b\"");
        let r = run(
            bin,
            "ep",
            "\n[link]\nendpoint = \"tcp/1.2.3.4:7447\"\n",
            &[],
        );
        assert_refused(&r, "2:2", "[link]: bad endpoint \"tcp/1.2.3.4:7447\"");
        let r = run(bin, "section", "[lnk]\nendpoint = \"x\"\n", &[]);
        assert_refused(&r, "1:2", "unknown section [lnk]; allowed sections: ");
    }
}

/// The ground end with a file that does not name the vehicle (the shipped
/// default is the vehicle's listen address): one line naming the file and
/// the fix, exit 1, before any key is read.
#[test]
fn the_ground_end_refuses_to_dial_a_listen_address() {
    let file = std::env::temp_dir().join(format!("hlink-cfg-{}.toml", std::process::id()));
    std::fs::write(&file, "[link]\nkeys_dir = \"/nonexistent\"\n").unwrap();
    let out = std::process::Command::new(GS)
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&file);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("haptop-gs-link:"))
        .collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].contains("is a listen address")
            && lines[0].contains(&file.display().to_string())
            && lines[0].contains("quic/192.168.1.20:7447"),
        "{err}"
    );
    // no --connect and no --config: a usage error naming --connect
    let out = std::process::Command::new(GS).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("--connect"));
}
