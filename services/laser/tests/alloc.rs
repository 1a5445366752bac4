//! No heap allocation per scan in steady state: neither the decoder nor the
//! driver's streaming path allocates (counted with haptop-core's counting
//! allocator).

use haptop_core::alloc_count::{count_allocations, CountingAllocator};
mod common;

use common::{scan_bytes, Sensor};
use laser::codec::{Reply, ScanDecoder};
use laser::driver::{Driver, DriverParams, DriverState, Event};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

#[test]
fn decoding_a_full_scan_allocates_nothing() {
    let scans: Vec<Vec<u8>> = (0..200).map(|k| scan_bytes(1000 + 25 * k)).collect();
    let mut dec = ScanDecoder::new();
    // Warm-up.
    dec.push(&scans[0], |_| {});
    let mut n = 0u32;
    let allocs = count_allocations(|| {
        for s in &scans[1..] {
            // Odd chunking, as a serial port delivers it.
            for chunk in s.chunks(333) {
                dec.push(chunk, |r| {
                    if let Reply::Scan(sc) = r {
                        n += u32::from(sc.n_ranges == 1081);
                    }
                });
            }
        }
    });
    assert_eq!(n, 199);
    assert_eq!(allocs, 0, "allocations while decoding 199 scans");
}

#[test]
fn the_driver_streaming_path_allocates_nothing() {
    let mut drv = Driver::new(DriverParams::default());
    let mut sensor = Sensor::new();
    let mut t = 1_000_000_000u64;
    drv.step(Event::Opened, t, &mut sensor);
    for _ in 0..40 {
        t += 200_000;
        let bytes = std::mem::take(&mut sensor.pending);
        drv.step(Event::Bytes(&bytes), t, &mut sensor);
        if drv.state() == DriverState::Streaming {
            break;
        }
    }
    assert_eq!(drv.state(), DriverState::Streaming);
    let scans: Vec<Vec<u8>> = (0..400).map(|k| scan_bytes(1050 + 25 * k)).collect();
    // Warm-up scan.
    t += 25_000_000;
    drv.step(Event::Bytes(&scans[0]), t, &mut sensor);
    let allocs = count_allocations(|| {
        for s in &scans[1..] {
            t += 25_000_000;
            for chunk in s.chunks(512) {
                drv.step(Event::Bytes(chunk), t, &mut sensor);
            }
            drv.step(Event::Tick, t + 1_000_000, &mut sensor);
        }
    });
    assert_eq!(sensor.published, 400);
    assert_eq!(drv.counters().faults(), 0);
    assert_eq!(allocs, 0, "allocations while streaming 399 scans");
}

#[test]
fn the_in_process_line_allocates_nothing_while_streaming() {
    use common::Hokuyo;
    use laser::inproc::InProcessPort;
    use laser::output::DeviceHealth;
    const MS: u64 = 1_000_000;
    let mut drv = Driver::new(DriverParams::default());
    let mut port = InProcessPort::new(2 * MS);
    let mut dev = Hokuyo::new();
    let mut health = DeviceHealth::new();
    let mut t = 1_000 * MS;
    // connect and warm up
    for _ in 0..500 {
        t += MS;
        port.cycle(&mut drv, &mut dev, t);
    }
    assert_eq!(drv.state(), DriverState::Streaming);
    let before = port.published();
    let mut events = 0u64;
    let mut bits = 0u32;
    let allocs = count_allocations(|| {
        for k in 0..10_000u64 {
            t += MS;
            events += u64::from(port.cycle(&mut drv, &mut dev, t));
            if k % 200 == 0 {
                bits |= health.fault_bits(&drv, t);
            }
        }
    });
    let n = port.published() - before;
    assert!((398..=401).contains(&n), "{n} scans in 10 s");
    assert_eq!(events, n);
    assert_eq!((drv.counters().faults(), bits), (0, 0));
    assert_eq!(allocs, 0, "allocations while streaming {n} scans in memory");
}
