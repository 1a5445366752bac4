//! `haptop sim --record`: a multi-process flight with the flight recorder on
//! the vehicle domain (issue 7). The recording must hold the flight's
//! topics, end cleanly when the flight ends (the recorder is stopped with
//! SIGTERM and writes its summary and index), and open in the official
//! Python `mcap` reader with exactly the counts the recorder reports.
//!
//! Not a real-time judgement: the flight's own checks are not asserted (a
//! noisy host may spoil them), only what was recorded.

use haptop_e2e::*;
use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

/// Reads every file, counts the messages per topic (each decoded as JSON),
/// prints `{topic: count}`.
const PY: &str = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps(counts))
"#;

#[test]
fn a_recorded_flight_opens_in_the_python_reader_with_the_recorders_counts() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("rec");
    let mut child = f.start("wall", &["--record"]);
    let st = wait_timeout(&mut child, Duration::from_secs(120)).expect("flight timed out");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The flight ran (its checks are not judged here).
    assert!(f.out.join("summary.json").is_file(), "{st}:\n{stderr}");

    let dir = f.out.join("recording");
    let index: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("recording.json"))
            .unwrap_or_else(|e| panic!("no recording index ({e}):\n{stderr}")),
    )
    .unwrap();
    let status = index["status"].as_str().unwrap_or_default();
    assert!(
        status.starts_with("finished"),
        "the recorder did not finish cleanly: {index}"
    );
    let reported: BTreeMap<String, u64> = index["channels"]
        .as_object()
        .expect("channels")
        .iter()
        .map(|(k, c)| (k.clone(), c["messages"].as_u64().unwrap()))
        .collect();
    let files: Vec<std::path::PathBuf> = index["files"]
        .as_array()
        .expect("files")
        .iter()
        .map(|x| dir.join(x["path"].as_str().unwrap()))
        .collect();
    assert!(!files.is_empty(), "{index}");
    let py = Command::new("python3")
        .arg("-c")
        .arg(PY)
        .args(&files)
        .output()
        .expect("python3");
    assert!(
        py.status.success(),
        "the Python mcap reader failed (`pip install mcap==1.6.0`; .ci/run installs it): {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let seen: BTreeMap<String, u64> = serde_json::from_slice(&py.stdout).unwrap();
    let nonzero: BTreeMap<String, u64> = reported
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, n)| (k.clone(), *n))
        .collect();
    eprintln!("recorded {reported:?}");
    assert_eq!(seen, nonzero, "python reader vs recorder");
    // 14 s of flight: the 200 Hz state and setpoints, the 40 Hz scans, the
    // 1 kHz joystick stream are all there (a quarter of each at least).
    for (topic, at_least) in [
        (ipc_types::VEHICLE_STATE.name, 700),
        (ipc_types::TRAJECTORY_SETPOINT.name, 700),
        (ipc_types::LASER_SCAN.name, 140),
        (ipc_types::JOYSTICK_SETPOINT.name, 3500),
    ] {
        let n = seen.get(topic).copied().unwrap_or(0);
        assert!(n >= at_least, "{topic}: {n} messages (want >= {at_least})");
    }
    // The recorder was not left behind.
    let pids: BTreeMap<String, u32> = serde_json::from_value(f.json("pids.json")).unwrap();
    let rpid = pids["recorder"];
    assert!(
        !alive(rpid),
        "the recorder (pid {rpid}) outlived the flight"
    );
    let _ = std::fs::remove_dir_all(&f.out);
}
