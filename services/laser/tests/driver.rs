//! The driver state machine against a scripted sensor: the connect
//! sequence, backoff and reopen policy, reply timeouts, PP checks, shutdown.

mod common;

use common::{scan_bytes, Sensor};
use laser::codec::{push_param_line, push_status, Reply, ScanDecoder};
use laser::driver::{
    host_freeze_ns, Driver, DriverParams, DriverState, Event, FaultKind, SensorInfo,
    HOST_FREEZE_MARGIN_NS,
};

const MS: u64 = 1_000_000;

/// Delivers the sensor's pending replies until the driver streams.
fn connect(drv: &mut Driver, s: &mut Sensor, t: &mut u64) {
    drv.step(Event::Opened, *t, s);
    for _ in 0..60 {
        *t += MS / 5;
        let bytes = std::mem::take(&mut s.pending);
        drv.step(Event::Bytes(&bytes), *t, s);
        if drv.state() == DriverState::Streaming {
            return;
        }
    }
    panic!("did not connect: {:?}", drv.state());
}

#[test]
fn full_connect_sequence_is_the_documented_one() {
    let mut drv = Driver::new(DriverParams::default());
    let mut s = Sensor::new();
    let mut t = 5_000 * MS;
    assert!(drv.wants_open(t));
    connect(&mut drv, &mut s, &mut t);
    let cmds: Vec<String> = s
        .commands
        .iter()
        .map(|c| String::from_utf8_lossy(c).into_owned())
        .collect();
    let mut want = vec!["QT", "VV", "PP", "II", "TM0"];
    want.extend(std::iter::repeat_n("TM1", 10));
    want.extend(["TM2", "BM", "MD0000108001000"]);
    assert_eq!(cmds, want);
    assert_eq!(
        drv.identity().product.as_bytes(),
        b"SOKUIKI Sensor TOP-URG UTM-30LN"
    );
    assert_eq!(drv.identity().status.as_bytes(), b"Sensor works well.");
    let info = drv.sensor_info().copied().expect("info");
    assert_eq!(info.period_ns(), 25 * MS);
    assert!((info.step_angle_rad(0.0).to_degrees() + 135.0).abs() < 1e-9);
    assert_eq!(drv.counters().time_syncs, 1);
    assert!(drv.timesync().is_synced());
}

#[test]
fn protocol_faults_back_off_doubling_then_reopen_the_port() {
    let p = DriverParams::default();
    let mut drv = Driver::new(p);
    let mut s = Sensor::new();
    let mut t = 1_000 * MS;
    connect(&mut drv, &mut s, &mut t);
    let mut backoffs = Vec::new();
    for k in 0..=p.soft_restarts_before_reopen {
        // A scan whose first data line's checksum is wrong.
        let mut bad = scan_bytes(2000 + 25 * k);
        let i = 16 + 4 + 6 + 64;
        bad[i] = if bad[i] == b'0' { b'1' } else { b'0' };
        t += 25 * MS;
        drv.step(Event::Bytes(&bad), t, &mut s);
        assert_eq!(drv.last_fault(), Some(FaultKind::Checksum));
        let t_fault = t;
        if k < p.soft_restarts_before_reopen {
            assert_eq!(
                drv.state(),
                DriverState::Backoff,
                "fault {k}: soft restart on the open port"
            );
            assert!(drv.port_open());
            // Wait out the backoff: the restart is QT, BM, MD (no re-identify).
            let n_cmds = s.commands.len();
            while drv.state() == DriverState::Backoff {
                t += MS / 4;
                drv.step(Event::Tick, t, &mut s);
            }
            backoffs.push((t - t_fault) as f64 / 1e6);
            for _ in 0..10 {
                t += MS / 5;
                let bytes = std::mem::take(&mut s.pending);
                drv.step(Event::Bytes(&bytes), t, &mut s);
            }
            assert_eq!(drv.state(), DriverState::Streaming);
            let restart: Vec<&[u8]> = s.commands[n_cmds..].iter().map(|c| &c[..]).collect();
            assert_eq!(restart, vec![&b"QT"[..], b"BM", b"MD0000108001000"]);
        } else {
            assert_eq!(
                drv.state(),
                DriverState::Closed,
                "after {k} soft restarts the port is reopened"
            );
            assert_eq!(s.closes, 1);
            assert!(!drv.wants_open(t));
            let mut w = t;
            while !drv.wants_open(w) {
                w += MS / 4;
            }
            backoffs.push((w - t_fault) as f64 / 1e6);
        }
    }
    // 25, 50, 100 ms on the port, then 200 ms before reopening [ms].
    let want = [25.0, 50.0, 100.0, 200.0];
    for (got, want) in backoffs.iter().zip(want) {
        assert!((got - want).abs() <= 0.5, "backoffs {backoffs:?}");
    }
    assert_eq!(drv.counters().checksum, 4);
    assert_eq!(drv.counters().scans_published, 0);
    // Reopened: the full sequence again, and a good scan ends the fault.
    t += 300 * MS;
    connect(&mut drv, &mut s, &mut t);
    assert_eq!(drv.counters().opens, 2);
    t += 25 * MS;
    drv.step(Event::Bytes(&scan_bytes(9000)), t, &mut s);
    assert_eq!(drv.counters().scans_published, 1);
}

#[test]
fn a_silent_sensor_times_out_after_the_qt_retries() {
    let p = DriverParams::default();
    let mut drv = Driver::new(p);
    let mut s = Sensor::new();
    s.answering = false;
    let t0 = 10_000 * MS;
    drv.step(Event::Opened, t0, &mut s);
    let mut t = t0;
    while drv.counters().timeout == 0 && t < t0 + 2_000 * MS {
        t += MS;
        drv.step(Event::Tick, t, &mut s);
    }
    let qts = s.commands.iter().filter(|c| c.as_slice() == b"QT").count();
    assert_eq!(qts as u32, p.probe_retries);
    let waited = (t - t0) as f64 / 1e9;
    let want = f64::from(p.probe_retries) * p.reply_timeout_s;
    assert!(
        (waited - want).abs() < 0.002,
        "timed out after {waited} s, want {want} s"
    );
    assert_eq!(drv.last_fault(), Some(FaultKind::Timeout));
}

#[test]
fn a_stream_that_stops_is_a_stall_after_the_configured_periods() {
    let p = DriverParams::default();
    let (mut drv, mut s, t) = streaming_after_one_scan(p);
    assert_stalls_after(&mut drv, &mut s, t, p.stall_periods);
}

/// A driver streaming with `p`, one scan published at the returned time.
fn streaming_after_one_scan(p: DriverParams) -> (Driver, Sensor, u64) {
    let mut drv = Driver::new(p);
    let mut s = Sensor::new();
    let mut t = 1_000 * MS;
    connect(&mut drv, &mut s, &mut t);
    t += 25 * MS;
    drv.step(Event::Bytes(&scan_bytes(1050)), t, &mut s);
    assert_eq!(s.published, 1);
    (drv, s, t)
}

/// Ticks every 0.25 ms from `t`, when the last scan came, until the driver
/// leaves streaming: that must be a stall, `periods` scan periods later.
fn assert_stalls_after(drv: &mut Driver, s: &mut Sensor, mut t: u64, periods: f64) {
    let last = t;
    while drv.state() == DriverState::Streaming {
        t += MS / 4;
        drv.step(Event::Tick, t, s);
    }
    assert_eq!(drv.last_fault(), Some(FaultKind::Stall));
    let got = (t - last) as f64 / 25e6;
    assert!((got - periods).abs() < 0.02, "stall after {got} periods");
}

/// A host freeze that the shell measured (the driver did not run) is not
/// the sensor's silence: the stall comes `stall_periods` of the driver's
/// own running time after the last scan, the freeze added. Two freezes of
/// 56 and 63 ms in a 60 s flight made a stall fault, a stream restart and
/// a false safe hover before.
#[test]
fn a_host_freeze_is_not_counted_as_a_stall() {
    let p = DriverParams::default();
    let (mut drv, mut s, mut t) = streaming_after_one_scan(p);
    let last = t;
    // 10 ms of ticks, then the host freezes the driver for 56 ms, it
    // runs 6 ms, and freezes 63 ms: 135 ms after the last scan, more than
    // the 75 ms stall limit in real time
    let timeout = 2 * MS;
    let mut prev = t;
    for (run_ms, freeze_ms) in [(10u64, 56u64), (6, 63)] {
        for _ in 0..run_ms / 2 {
            t += timeout;
            assert_eq!(host_freeze_ns(t - prev, timeout), 0);
            prev = t;
            drv.step(Event::Tick, t, &mut s);
        }
        t += freeze_ms * MS;
        let frozen = host_freeze_ns(t - prev, timeout);
        assert_eq!(frozen, freeze_ms * MS - timeout);
        prev = t;
        drv.excuse(frozen);
        drv.step(Event::Tick, t, &mut s);
        assert_eq!(drv.state(), DriverState::Streaming, "stall at a freeze");
    }
    // the next scan is simply taken
    t += 3 * MS;
    drv.step(Event::Bytes(&scan_bytes(1075)), t, &mut s);
    assert_eq!(s.published, 2);
    assert!(t - last > 100 * MS);
    // a sensor that is silent while the driver runs still stalls on time
    assert_stalls_after(&mut drv, &mut s, t, p.stall_periods);
}

#[test]
fn host_freeze_is_the_excess_of_a_cycle_over_the_read_timeout() {
    let timeout = 2 * MS;
    assert_eq!(host_freeze_ns(0, timeout), 0);
    assert_eq!(host_freeze_ns(timeout, timeout), 0);
    assert_eq!(host_freeze_ns(timeout + HOST_FREEZE_MARGIN_NS, timeout), 0);
    assert_eq!(
        host_freeze_ns(timeout + HOST_FREEZE_MARGIN_NS + 1, timeout),
        HOST_FREEZE_MARGIN_NS + 1
    );
    assert_eq!(host_freeze_ns(62 * MS, timeout), 60 * MS);
    // a slower configured read timeout is no freeze
    assert_eq!(host_freeze_ns(50 * MS, 50 * MS), 0);
}

#[test]
fn a_timestamp_that_does_not_increase_is_a_fault() {
    let mut drv = Driver::new(DriverParams::default());
    let mut s = Sensor::new();
    let mut t = 1_000 * MS;
    connect(&mut drv, &mut s, &mut t);
    for ts in [1050, 1075, 1075] {
        t += 25 * MS;
        drv.step(Event::Bytes(&scan_bytes(ts)), t, &mut s);
    }
    assert_eq!(s.published, 2);
    assert_eq!(drv.last_fault(), Some(FaultKind::ClockJump));
}

#[test]
fn io_errors_close_and_shutdown_turns_the_laser_off() {
    let mut drv = Driver::new(DriverParams::default());
    let mut s = Sensor::new();
    let mut t = 1_000 * MS;
    connect(&mut drv, &mut s, &mut t);
    drv.step(Event::IoError, t, &mut s);
    assert_eq!(drv.state(), DriverState::Closed);
    assert_eq!(s.closes, 1);
    assert_eq!(drv.counters().io, 1);
    // The path is gone: open failures back off too.
    t += 30 * MS;
    assert!(drv.wants_open(t));
    drv.step(Event::OpenFailed, t, &mut s);
    assert!(!drv.wants_open(t + 10 * MS));
    t += 100 * MS;
    connect(&mut drv, &mut s, &mut t);
    assert_eq!(
        drv.counters().time_syncs,
        2,
        "a reopened port gets the full sequence"
    );
    let n = s.commands.len();
    drv.step(Event::Shutdown, t, &mut s);
    assert_eq!(&s.commands[n..], &[b"QT".to_vec()]);
    assert!(!drv.port_open());
    assert!(!drv.wants_open(u64::MAX - 1));
}

#[test]
fn garbage_and_half_replies_while_probing_are_drained() {
    let mut drv = Driver::new(DriverParams::default());
    let mut s = Sensor::new();
    let t = 1_000 * MS;
    drv.step(Event::Opened, t, &mut s);
    // Before the QT reply: the tail of a scan, a whole scan, noise.
    let whole = scan_bytes(700);
    let mut stale = whole[1000..].to_vec();
    stale.extend_from_slice(&whole);
    stale.extend_from_slice(&[0xFF, 0x00, b'\n', b'x', b'\n', b'\n']);
    stale.extend(std::mem::take(&mut s.pending));
    drv.step(Event::Bytes(&stale), t + MS, &mut s);
    assert_eq!(drv.state(), DriverState::Identifying);
    let c = drv.counters();
    assert_eq!(c.faults(), 0);
    assert_eq!(c.scans_drained, 1);
    assert!(c.errors_drained >= 1);
    assert_eq!(c.scans_published, 0);
}

#[test]
fn params_and_pp_replies_are_validated() {
    assert!(DriverParams::default().validate().is_ok());
    let bad = [
        (
            DriverParams {
                stall_periods: 1.0,
                ..Default::default()
            },
            "stall_periods",
        ),
        (
            DriverParams {
                reply_timeout_s: f64::NAN,
                ..Default::default()
            },
            "reply_timeout_s",
        ),
        (
            DriverParams {
                probe_retries: 0,
                ..Default::default()
            },
            "probe_retries",
        ),
        (
            DriverParams {
                tm1_rounds: 65,
                ..Default::default()
            },
            "tm1_rounds",
        ),
        (
            DriverParams {
                backoff_initial_s: 0.0,
                ..Default::default()
            },
            "backoff_initial_s",
        ),
        (
            DriverParams {
                backoff_max_s: 0.01,
                ..Default::default()
            },
            "backoff_max_s",
        ),
        (
            DriverParams {
                cluster: 0,
                ..Default::default()
            },
            "cluster",
        ),
    ];
    for (p, field) in bad {
        let e = p.validate().unwrap_err();
        assert!(e.starts_with(field), "{e}");
        assert!(e.contains("must be in"), "{e}");
    }
    let pp = |fields: &[&str]| -> Result<SensorInfo, &'static str> {
        let mut b = b"PP\n".to_vec();
        push_status(&mut b, *b"00");
        for f in fields {
            push_param_line(&mut b, f.as_bytes());
        }
        b.push(b'\n');
        let mut dec = ScanDecoder::new();
        let mut out = Err("no reply");
        dec.push(&b, |r| {
            if let Reply::Response(r) = r {
                out = SensorInfo::from_pp(&r);
            }
        });
        out
    };
    let good = [
        "DMIN:23",
        "DMAX:60000",
        "ARES:1440",
        "AMIN:0",
        "AMAX:1080",
        "AFRT:540",
        "SCAN:2400",
    ];
    assert!(pp(&good).is_ok());
    let with = |i: usize, v: &'static str| {
        let mut f = good.to_vec();
        f[i] = v;
        pp(&f)
    };
    assert_eq!(with(4, "AMAX:1081"), Err("AMAX"));
    assert_eq!(with(5, "AFRT:1090"), Err("AFRT"));
    assert_eq!(with(2, "ARES:0"), Err("ARES"));
    assert_eq!(with(6, "SCAN:x"), Err("SCAN"));
    assert_eq!(pp(&good[..6]), Err("SCAN"));
}
