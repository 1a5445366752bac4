//! The driver on `laser::inproc`'s in-memory line to a device model, as the
//! in-process flight runs it (no port, no clock, no thread): connect and
//! stream, the process's `LaserScan` sample, an unplug, a stopped shell
//! (the freeze excuse) against a silent sensor (a stall), and the health
//! sample's fault bits.

mod common;

use common::{range_mm, Hokuyo};
use ipc_types::fault;
use laser::driver::{Driver, DriverParams, DriverState};
use laser::inproc::InProcessPort;
use laser::output::DeviceHealth;

const MS: u64 = 1_000_000;
/// The process's read timeout (`PortOptions::default()`).
const READ_NS: u64 = 2 * MS;

struct Rig {
    drv: Driver,
    port: InProcessPort,
    dev: Hokuyo,
    t: u64,
    /// Scans the cycles reported (the process's LASER_SCAN_READY events).
    events: u64,
}

impl Rig {
    fn new() -> Self {
        Rig {
            drv: Driver::new(DriverParams::default()),
            port: InProcessPort::new(READ_NS),
            dev: Hokuyo::new(),
            t: 10_000 * MS,
            events: 0,
        }
    }

    /// One cycle 1 ms on.
    fn tick(&mut self) -> u32 {
        self.t += MS;
        let n = self.port.cycle(&mut self.drv, &mut self.dev, self.t);
        self.events += u64::from(n);
        n
    }

    fn run_for(&mut self, ns: u64) {
        let until = self.t + ns;
        while self.t < until {
            self.tick();
        }
    }

    /// Runs until the driver streams; returns the time it took.
    fn connect(&mut self) -> u64 {
        let t0 = self.t;
        while self.drv.state() != DriverState::Streaming {
            assert!(
                self.t - t0 < 2_000 * MS,
                "no stream: {:?}",
                self.drv.state()
            );
            self.tick();
        }
        self.t - t0
    }
}

#[test]
fn connects_streams_and_publishes_the_process_sample() {
    let mut r = Rig::new();
    assert!(r.port.latest().is_none());
    let took = r.connect();
    // QT VV PP II TM0 TM1×10 TM2 BM MD: one cycle per round trip
    assert!(
        (19 * MS..=40 * MS).contains(&took),
        "connected in {took} ns"
    );
    r.run_for(1_000 * MS);
    assert_eq!(r.drv.counters().faults(), 0);
    let n = r.port.published();
    assert!((38..=41).contains(&n), "{n} scans in 1 s at 40 Hz");
    assert_eq!(r.events, n, "every scan is an event");
    assert_eq!(r.port.tx_dropped(), 0);
    let s = *r.port.latest().expect("a scan");
    assert_eq!(s.seq, n, "the publisher's sequence");
    // the newest scan the device sent, as the process publishes it
    let (step0, ts) = r.dev.last_scan;
    assert_eq!(s.sensor_t_ms % (1 << 24), u64::from(ts));
    assert_eq!(s.n_ranges, 1081);
    for (i, &v) in s.ranges_mm.iter().enumerate() {
        assert_eq!(v, range_mm(ts, i as u32), "step {i}");
    }
    // stamped with its acquisition time (the sensor clock mapped to the
    // host by the TM1 round trips: ±2 ms of timer resolution and line
    // latency), received the device's latency later
    let err = s.t_ns as i64 - step0 as i64;
    assert!(
        err.abs() <= 3 * MS as i64,
        "acquisition stamp off by {err} ns"
    );
    let rx = u64::from(s.rx_delay_us) * 1_000;
    assert!(
        rx.abs_diff(Hokuyo::LATENCY_NS) <= 3 * MS,
        "receipt {rx} ns after the stamp"
    );
    let a = (
        s.angle_min_rad.to_degrees(),
        s.angle_increment_rad.to_degrees(),
    );
    assert!(
        (a.0 + 135.0).abs() < 1e-9 && (a.1 - 0.25).abs() < 1e-9,
        "{a:?}"
    );
}

#[test]
fn an_unplug_is_an_io_fault_and_the_port_reopens_after_the_backoff() {
    let mut r = Rig::new();
    r.connect();
    r.run_for(200 * MS);
    let t_un = r.t + 10 * MS;
    let t_re = t_un + 300 * MS;
    r.dev.unplug = (t_un, t_re);
    let before = r.port.published();
    let mut published_unplugged = 0;
    while r.t < t_re {
        published_unplugged += r.tick();
    }
    assert_eq!(r.drv.counters().io, 1, "one I/O fault");
    assert!(!r.port.is_open());
    assert!(r.drv.counters().open_failures >= 1, "tried while unplugged");
    // (a scan may have completed in the 10 ms before the unplug)
    assert!(r.port.published() - before <= 1 + published_unplugged as u64);
    assert!(published_unplugged <= 1);
    // replugged: open within the largest backoff, full connect sequence
    let t_back = r.t;
    r.connect();
    assert!(
        r.t - t_back <= 500 * MS + 40 * MS,
        "back in {} ms",
        (r.t - t_back) / MS
    );
    assert_eq!(r.drv.counters().opens, 2);
    assert_eq!(r.drv.counters().time_syncs, 2);
    let n = r.port.published();
    r.run_for(200 * MS);
    assert!(r.port.published() - n >= 7, "streaming again");
}

/// Streams, then the sensor says nothing for 90 ms (more than the 75 ms
/// stall limit) while the shell `frozen` (one cycle 90 ms late, a stopped
/// process) or running. Returns the driver's stall count and the health
/// bits right after.
fn silence_of_90_ms(frozen: bool) -> (u64, u32, DriverState) {
    let mut r = Rig::new();
    let mut health = DeviceHealth::new();
    r.connect();
    r.run_for(300 * MS);
    assert_eq!(health.fault_bits(&r.drv, r.t), 0, "streaming: healthy");
    // right after a scan
    while r.tick() == 0 {}
    r.dev.silent = true;
    if frozen {
        r.t += 89 * MS;
        r.tick();
    } else {
        r.run_for(90 * MS);
    }
    let out = (
        r.drv.counters().stall,
        health.fault_bits(&r.drv, r.t),
        r.drv.state(),
    );
    r.dev.silent = false;
    r.run_for(300 * MS);
    assert_eq!(r.drv.state(), DriverState::Streaming, "streams again");
    assert_eq!(health.fault_bits(&r.drv, r.t), 0, "and is healthy again");
    out
}

#[test]
fn a_stopped_shell_is_excused_and_a_silent_sensor_stalls() {
    // the shell did not run: not the sensor's silence, the stream goes on
    // (the health still says no scan came for longer than the limit)
    let (stalls, bits, state) = silence_of_90_ms(true);
    assert_eq!((stalls, state), (0, DriverState::Streaming));
    assert_eq!(bits, fault::DEVICE_STALE);
    // the shell ran and heard nothing: a stall, a restart of the stream
    let (stalls, bits, state) = silence_of_90_ms(false);
    assert_eq!(stalls, 1);
    assert_ne!(state, DriverState::Streaming);
    assert_eq!(bits, fault::DEVICE_STALE);
}

#[test]
fn a_silent_sensor_stalls_at_the_limit() {
    let mut r = Rig::new();
    r.connect();
    r.run_for(300 * MS);
    while r.tick() == 0 {}
    let t_last = r.t;
    r.dev.silent = true;
    while r.drv.counters().stall == 0 {
        assert!(r.t - t_last < 200 * MS, "no stall");
        r.tick();
    }
    let after = r.t - t_last;
    let limit = r.drv.stall_limit_ns();
    assert_eq!(limit, 75 * MS, "3 periods of the PP scan period");
    assert!(
        (limit..=limit + MS).contains(&after),
        "stalled after {after} ns"
    );
}

#[test]
fn shutdown_stops_the_sensor() {
    let mut r = Rig::new();
    r.connect();
    r.run_for(100 * MS);
    let sent = r.dev.scans_sent;
    r.port.shutdown(&mut r.drv, &mut r.dev, r.t);
    assert!(!r.port.is_open());
    assert!(!r.drv.wants_open(u64::MAX - 1), "stays closed");
    // QT reached the sensor: it streams no more
    r.run_for(200 * MS);
    assert_eq!(r.dev.scans_sent, sent);
}
