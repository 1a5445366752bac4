//! `haptop-laser --config FILE`: `[laser]` and `[devices] hokuyo_path` of
//! the host file, each error class refused with its `file:line:col`
//! message; `--device` wins over the file.

use haptop_config_schema::testing::{assert_prints, assert_refused, run};

const BIN: &str = env!("CARGO_BIN_EXE_haptop-laser");

haptop_config_schema::config_binary_tests!(
    bin: BIN,
    section: "laser", key: "cluster_steps", col: "17",
    value: "2", wrong: "2.5", expected: "an integer (steps)",
    out: "100", range: "[1, 99] steps", allowed: "stall_periods, reply_timeout_s",
);

#[test]
fn config_the_device_comes_from_the_file_and_the_flag_wins() {
    // [devices] is shared: the haptic's key there is not the laser's business.
    let text = "[devices]\nhokuyo_path = \"/dev/ttyACM3\"\nhaptic_device_path = \"/dev/x\"\n";
    assert_prints(
        &run(BIN, "dev", text, &[]),
        "hokuyo_path = \"/dev/ttyACM3\"",
    );
    let r = run(BIN, "flag", text, &["--device", "/dev/ttyACM9"]);
    assert_prints(&r, "hokuyo_path = \"/dev/ttyACM9\"");
    let r = run(BIN, "devtype", "[devices]\nhokuyo_path = 3\n", &[]);
    assert_refused(
        &r,
        "2:15",
        "hokuyo_path = 3: wrong type: expected a string (path)",
    );
}
