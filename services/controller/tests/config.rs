//! `haptop-controller --config FILE`: `[controller]`, `[autopilot]` and
//! `[keys]` of the host file, each error class refused with its
//! `file:line:col` message; `--autopilot` wins over the file.

use haptop_config_schema::testing::{assert_prints, assert_refused, run};

const BIN: &str = env!("CARGO_BIN_EXE_haptop-controller");

haptop_config_schema::config_binary_tests!(
    bin: BIN,
    section: "controller", key: "tilt_max_deg", col: "16",
    value: "30.0", wrong: "\"steep\"", expected: "a float (deg)",
    out: "90.0", range: "(0, 80] deg", allowed: "mass_kg, k_p_per_s2, k_d_per_s",
);

#[test]
fn config_the_autopilot_link_comes_from_the_file_and_the_flags_win() {
    let text =
        "[autopilot]\ndevice_path = \"/dev/ttyUSB2\"\nbaud_rate_bps = 57600\nsystem_id_num = 2\n";
    let r = run(BIN, "ap", text, &[]);
    for line in [
        "device_path = \"/dev/ttyUSB2\"",
        "baud_rate_bps = 57600",
        "system_id_num = 2",
    ] {
        assert_prints(&r, line);
    }
    let r = run(
        BIN,
        "apflag",
        text,
        &["--autopilot", "/dev/pts/7", "--mavlink-key", "/k"],
    );
    assert_prints(&r, "device_path = \"/dev/pts/7\"");
    assert_prints(&r, "mavlink_signing_key_path = \"/k\"");
    assert_prints(&r, "baud_rate_bps = 57600");
    let r = run(BIN, "baud", "[autopilot]\nbaud_rate_bps = 300\n", &[]);
    assert_refused(
        &r,
        "2:17",
        "baud_rate_bps = 300: must be in [9600, 4000000] bit/s",
    );
}
