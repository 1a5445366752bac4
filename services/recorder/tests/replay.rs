//! (d) Replay: a short deterministic avoidance sequence is recorded (inputs
//! published, and the avoidance output computed independently with the
//! avoidance library the way its shell does for a static wall); `replay
//! --service avoidance` reproduces the recorded output, and fails when the
//! recorded output is tampered with or the algorithm changes.

mod common;

use avoidance::{AvoidParams, Features, ScanGeometry, MAX_BEAMS};
use common::*;
use haptop_runtime::{now_ns, open_node, Pub};
use ipc_types::*;
use recorder::replay::{replay_avoidance, ReplayOptions};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const X0: [f64; 3] = [0.0, 0.0, -1.0];
const Q0: [f64; 4] = [1.0, 0.0, 0.0, 0.0];
/// A wall this far north of the vehicle \[m\].
const WALL_M: f64 = 1.2;
const CYCLE_MS: u64 = 20;

/// A UTM-30LN scan of the wall: beams within ±60° of forward hit it.
fn wall_scan(t_ns: u64) -> Box<LaserScan> {
    let mut s = Box::new(LaserScan {
        t_ns,
        n_ranges: MAX_BEAMS as u32,
        angle_min_rad: -135f64.to_radians(),
        angle_increment_rad: 0.25f64.to_radians(),
        ..LaserScan::zeroed()
    });
    for i in 0..MAX_BEAMS {
        let a = s.angle_min_rad + i as f64 * s.angle_increment_rad;
        s.ranges_mm[i] = if a.abs() < 60f64.to_radians() {
            (WALL_M / a.cos() * 1000.0).round() as u32
        } else {
            0
        };
    }
    s
}

/// Records the sequence; returns the outputs and maps published.
fn record_sequence(d: &Domain, out: &Path) -> (u64, u64) {
    let rec = Recorder::start(&d.prefix, out, &["--quiet"]);
    let node = open_node("world", &d.prefix).expect("node");
    let mut scan_pub: Pub<LaserScan> = Pub::new(&node).expect("pub");
    let mut veh_pub: Pub<VehicleState> = Pub::new(&node).expect("pub");
    let mut sp_pub: Pub<TrajectorySetpoint> = Pub::new(&node).expect("pub");
    let mut joy_pub: Pub<JoystickSetpoint> = Pub::new(&node).expect("pub");
    let mut vel_pub: Pub<ObstacleVelocity> = Pub::new(&node).expect("pub");
    let mut map_pub: Pub<ObstacleMap> = Pub::new(&node).expect("pub");
    let p = AvoidParams::default();
    let mut features = Box::new(Features::new());
    let mut have = false;
    let mut latest: Option<(u64, bool)> = None; // (scan t_ns, projected)
    let mut next = Instant::now();
    let mut stale_cycles = 0;
    for k in 0..90u64 {
        // the setpoint approaches the wall, then backs off
        let x = if k < 60 {
            0.01 * k as f64
        } else {
            0.6 - 0.01 * (k - 60) as f64
        };
        let x_d = [x, 0.0, -1.0];
        veh_pub
            .publish(&mut VehicleState {
                x_m: X0,
                q_wxyz: Q0,
                ..VehicleState::zeroed()
            })
            .expect("pub");
        sp_pub
            .publish(&mut TrajectorySetpoint {
                x_d_m: x_d,
                xr_hat_m: x_d,
                mode: 1,
                ..TrajectorySetpoint::zeroed()
            })
            .expect("pub");
        joy_pub
            .publish(&mut JoystickSetpoint {
                x_r_m: x_d,
                device_ok: 1,
                in_sphere: 1,
                ..JoystickSetpoint::zeroed()
            })
            .expect("pub");
        // a scan every 2nd cycle (40 Hz), none for cycles 50..60 (stale)
        if k % 2 == 0 && !(50..60).contains(&k) {
            let mut s = wall_scan(now_ns() - 3_000_000);
            scan_pub.publish_stamped(&mut s).expect("pub");
            latest = Some((s.t_ns, false));
        }
        // the avoidance output, computed the way the shell does for this
        // world (static pose, no blind-sector feature, no displacement)
        let now = now_ns();
        let mut laser_ok = false;
        if let Some((t, projected)) = latest {
            if now - t <= 75_000_000 {
                if !projected {
                    let st = avoidance::project_scan(
                        &wall_scan(t).ranges_mm,
                        &geom(),
                        X0,
                        Q0,
                        &p,
                        &mut features,
                    );
                    assert!(!st.scan_fault);
                    have = true;
                    latest = Some((t, true));
                    let mut m = Box::new(ObstacleMap {
                        scan_t_ns: t,
                        n: features.n as u32,
                        n_valid: features.n_valid as u32,
                        ..ObstacleMap::zeroed()
                    });
                    for (dst, src) in m.xy_m.iter_mut().zip(features.xy_m.iter()) {
                        *dst = [src[0] as f32, src[1] as f32];
                    }
                    map_pub.publish(&mut m).expect("pub");
                }
                laser_ok = have;
            } else {
                stale_cycles += 1;
            }
        }
        let (v_ob, n_inside, d_min) = if laser_ok {
            let vo = avoidance::v_ob(&features, x_d, &p);
            // the braking limit after (8) (issue 18), from the vehicle's
            // position, on a push of zero (these setpoints' ẋ̂_r)
            let v_ob = avoidance::apply_brake_limit(
                &features,
                &avoidance::BlindMemory::EMPTY,
                X0,
                [0.0; 3],
                vo.v_ob,
                &p,
            );
            (v_ob, vo.n_inside, vo.d_min_m)
        } else {
            ([0.0; 3], 0, f64::INFINITY)
        };
        vel_pub
            .publish(&mut ObstacleVelocity {
                scan_t_ns: if laser_ok {
                    latest.map_or(0, |l| l.0)
                } else {
                    0
                },
                v_ob_mps: v_ob,
                d_min_m: d_min,
                yaw_target_rad: f64::NAN,
                n_inside,
                laser_ok: laser_ok as u8,
                ..ObstacleVelocity::zeroed()
            })
            .expect("pub");
        next += Duration::from_millis(CYCLE_MS);
        if let Some(w) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
    }
    assert!(stale_cycles >= 5, "the stale phase happened");
    std::thread::sleep(Duration::from_millis(100));
    let (ok, stdout) = rec.stop();
    assert!(ok, "{stdout}");
    (vel_pub.sent(), map_pub.sent())
}

/// The UTM-30LN geometry, as the shell builds it from the scan's header.
fn geom() -> ScanGeometry {
    ScanGeometry {
        n: MAX_BEAMS,
        angle_min_rad: -135f64.to_radians(),
        angle_increment_rad: 0.25f64.to_radians(),
    }
}

/// Copies `src` to `dst`, adding `dv` to v_ob_mps[0] of the ObstacleVelocity
/// with sequence `seq`.
fn tamper(src: &Path, dst: &Path, seq: u64, dv: f64) {
    let bytes = std::fs::read(src).expect("read");
    let mut w = mcap::Writer::new(std::fs::File::create(dst).expect("create")).expect("writer");
    let mut hit = false;
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let mut m = m.expect("message");
        if m.channel.topic == OBSTACLE_VELOCITY.name {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if v["seq"] == seq {
                let x = v["v_ob_mps"][0].as_f64().unwrap();
                v["v_ob_mps"][0] = serde_json::json!(x + dv);
                m.data = serde_json::to_vec(&v).unwrap().into();
                hit = true;
            }
        }
        w.write(&m).expect("write");
    }
    w.finish().expect("finish");
    assert!(hit, "no ObstacleVelocity seq {seq}");
}

fn replay_cli(files: &[PathBuf]) -> (Option<i32>, String) {
    let out = Command::new(RECORDER)
        .arg("replay")
        .args(files)
        .args(["--service", "avoidance"])
        .output()
        .expect("run replay");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn replay_reproduces_the_recorded_avoidance_and_fails_when_tampered() {
    let d = Domain::new("replay");
    let tmp = TempDir::new("replay");
    let out = tmp.path().join("rec");
    let (outputs, maps) = record_sequence(&d, &out);
    let index = Recorder::index_at(&out);
    let files = files_of(&out, &index);

    // the library: every cycle compared, identical to the recorded output
    let want = |_: &str| true;
    let mut rec = recorder::Recording::read(std::slice::from_ref(&out), want).expect("read");
    let o = ReplayOptions::default();
    let rep = replay_avoidance(&mut rec, &o).expect("replay");
    println!("{}", rep.text(&o));
    // The recorder is not real-time: on a host that freezes it for longer
    // than its 2-sample buffers cover it loses samples, and says so (a seq
    // gap). Every published output is recorded or reported missing.
    assert_eq!(
        rep.outputs + rep.missing_outputs,
        outputs,
        "outputs recorded or reported lost"
    );
    assert!(
        rep.missing_outputs * 10 <= outputs,
        "the recorder lost {} of {outputs} outputs",
        rep.missing_outputs
    );
    assert_eq!(
        rep.compared, rep.outputs,
        "the service started in the recording: no warm-up"
    );
    assert!(
        rep.inputs[0] <= maps && rep.inputs[0] * 10 >= maps * 9,
        "scans projected {} of {maps}",
        rep.inputs[0]
    );
    assert_eq!(rep.flag_mismatches, 0);
    assert_eq!(rep.failed_cycles, 0);
    assert_eq!(rep.max_dv_mps, 0.0, "bit-identical v_ob");
    assert!(rep.pass);

    // the command: exit 0, the maximum difference printed
    let (code, text) = replay_cli(&files);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("max |dv_ob| 0.000e0 m/s"), "{text}");
    assert!(text.contains("replay: PASS"), "{text}");

    // a recorded output moved by 1 cm/s: the replay fails, exit 1
    let bad = tmp.path().join("tampered.mcap");
    tamper(&files[0], &bad, 30, 0.01);
    let (code, text) = replay_cli(std::slice::from_ref(&bad));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("cycles beyond tolerance: 1"), "{text}");
    assert!(text.contains("replay: FAIL"), "{text}");
    // ... and within a looser tolerance it passes
    let out2 = Command::new(RECORDER)
        .arg("replay")
        .arg(&bad)
        .args(["--service", "avoidance", "--tol-mps", "0.02"])
        .output()
        .unwrap();
    assert_eq!(out2.status.code(), Some(0));

    // a changed algorithm (d* 1.4 m instead of 1.5) is caught as well
    let mut rec = recorder::Recording::read(&files, want).expect("read");
    let mut o2 = ReplayOptions::default();
    o2.params.d_star_m = 1.4;
    let rep = replay_avoidance(&mut rec, &o2).expect("replay");
    assert!(!rep.pass, "{}", rep.text(&o2));
    assert!(rep.max_dv_mps > 0.01, "{}", rep.text(&o2));

    // nothing to compare: exit 2
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (code, text) = replay_cli(&[empty]);
    assert_eq!(code, Some(2), "{text}");
}
