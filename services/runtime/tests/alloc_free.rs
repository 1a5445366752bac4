//! "No heap allocation in any steady-state RT loop", with a counting
//! allocator (haptop-core's, per thread).
//!
//! Finding (iceoryx2 0.10.0): with the stock `ipc::Service`,
//! `Publisher::loan_uninit` — hence every publish, `send_copy` and `loan` —
//! performs exactly ONE heap allocation per sample: `SampleMutUninit::new →
//! ChunkMutSharedState::new → <SingleThreaded as ArcSyncPolicy>::new →
//! Rc::new` (48 bytes, freed again when the sample is sent). haptop's service
//! type `RtIpc` (src/rt_service.rs) serves that state from a static pool, so
//! publishing allocates nothing. `stock_ipc_service_allocates_once_per_sample`
//! keeps watching the upstream behaviour: the day it fails, iceoryx2 fixed
//! it and `RtIpc` can go back to the stock type.

use haptop_core::alloc_count::{count_allocations, CountingAllocator};
use haptop_runtime::ipc::remove_all_resources;
use haptop_runtime::{open_node, CycleResult, Pub, RtSettings, ServiceLoop, Sub};
use ipc_types::{fault, LaserScan, ServiceHealth, ServiceSpec, Side, VehicleState, MAX_BEAMS};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

struct DomainGuard(String);
impl Drop for DomainGuard {
    fn drop(&mut self) {
        let _ = remove_all_resources(&self.0);
    }
}

fn domain(test: &str) -> String {
    format!("hrt_{}_{}_", std::process::id(), test)
}

/// The haptic contract at a 20 µs period, so 10 000 cycles take well under
/// a second (cycles that overrun exercise the skip path too).
fn tiny_spec() -> ServiceSpec {
    ServiceSpec {
        name: "haptic",
        side: Side::Ground,
        period_us: 20,
        rt_priority: 0,
        cpu: 0,
        phase_us: None,
    }
}

#[test]
fn loop_machinery_with_polling_allocates_nothing_in_10000_cycles() {
    // timer, stats, both histograms, health fill every 5 ms, real iceoryx2
    // polls of a full LaserScan stream and of the health topic; the loop's
    // own health publication is what iceoryx2 charges one allocation for,
    // so it is moved out of the window here (see the next test)
    let prefix = domain("allocpoll");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("haptic", &prefix).expect("node");
    let mut scan_pub = Pub::<LaserScan>::new(&node).expect("pub");
    let mut scan_sub = Sub::<LaserScan>::new(&node).expect("sub");
    let mut lp = ServiceLoop::new(&tiny_spec(), &node, &RtSettings::none("haptic")).expect("loop");
    lp.set_health_period_ns(u64::MAX / 4); // no health publish inside the window
    let mut health = ServiceHealth::zeroed();
    let mut scan = LaserScan::zeroed();
    scan.n_ranges = MAX_BEAMS as u32;
    let mut k = 0u64;
    let mut fresh = 0u64;
    for _ in 0..200 {
        let _ = scan_pub.publish(&mut scan); // outside the counted window
        lp.cycle(&mut |_| CycleResult::OK);
    }
    let cycles_before = lp.stats().cycles();
    let n = count_allocations(|| {
        let mut i = 0u64;
        // 10 000 body runs (a `cycle` call may run several: the cycles a
        // stall skipped are caught up right after it)
        while k < 10_000 {
            lp.cycle(&mut |now| {
                k += 1;
                let _ = scan_sub.poll();
                if scan_sub.fresh(now, 10_000_000_000).is_some() {
                    fresh += 1;
                }
                CycleResult::faults(if k.is_multiple_of(7) {
                    fault::LASER_STALE
                } else {
                    0
                })
            });
            i += 1;
            if i.is_multiple_of(50) || k >= 10_000 {
                // the 5 Hz health fill: percentiles, rate, CPU time
                lp.stats().fill(&mut health, haptop_runtime::now_ns());
            }
        }
    });
    assert_eq!(n, 0, "{n} allocations in 10 000 steady-state cycles");
    let ran = lp.stats().cycles() - cycles_before;
    // At least one body run per timer tick; a machine stall adds caught-up
    // cycles (each ran the same allocation-free body).
    assert!(ran >= 10_000, "{ran}");
    assert_eq!(fresh, k);
    assert_eq!(lp.stats().input_faults(), k / 7);
    assert_eq!(health.cycles, lp.stats().cycles());
    assert!(health.wake_max_ns > 0 && health.cpu_time_ns > 0);
}

#[test]
fn loop_with_real_publishing_allocates_nothing_in_10000_cycles() {
    // the full machinery of a service: timer, stats, health fill AND
    // publication at 200 Hz, a full LaserScan published and polled every
    // cycle, health polled
    let prefix = domain("allocloop");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("haptic", &prefix).expect("node");
    let mut scan_pub = Pub::<LaserScan>::new(&node).expect("pub");
    let mut scan_sub = Sub::<LaserScan>::new(&node).expect("sub");
    let mut health_sub = Sub::<ServiceHealth>::new(&node).expect("health sub");
    let mut lp = ServiceLoop::new(&tiny_spec(), &node, &RtSettings::none("haptic")).expect("loop");
    lp.set_health_period_ns(5_000_000);

    let mut scan = LaserScan::zeroed();
    scan.n_ranges = MAX_BEAMS as u32;
    let mut k = 0u64;
    let mut received = 0u64;
    let mut health_seen = 0u64;
    let mut body = |now: u64| {
        k += 1;
        scan.ranges_mm[(k % MAX_BEAMS as u64) as usize] = k as u32;
        let _ = scan_pub.publish(&mut scan);
        if scan_sub.poll().unwrap_or(false) {
            received += 1;
        }
        assert!(scan_sub.fresh(now, 1_000_000_000).is_some());
        if health_sub.poll().unwrap_or(false) {
            health_seen += 1;
        }
        CycleResult::faults(if k.is_multiple_of(7) {
            fault::LASER_STALE
        } else {
            0
        })
    };
    for _ in 0..200 {
        lp.cycle(&mut body);
    }
    let health_before = lp.health_published();
    let cycles_before = lp.stats().cycles();
    let fallbacks_before = haptop_runtime::rt_service::pool_fallbacks();
    let n = count_allocations(|| {
        // until 10 000 body runs (a `cycle` call also runs the cycles a
        // stall skipped, right after it)
        while lp.stats().cycles() - cycles_before < 10_000 {
            lp.cycle(&mut body);
        }
    });
    let health_in_window = lp.health_published() - health_before;
    assert!(
        health_in_window >= 5,
        "only {health_in_window} health samples"
    );
    assert_eq!(
        n, 0,
        "{n} heap allocations in 10 000 publishing cycles ({health_in_window} health samples)"
    );
    assert_eq!(
        haptop_runtime::rt_service::pool_fallbacks(),
        fallbacks_before
    );
    assert!(health_seen >= 5);
    assert_eq!(received, lp.stats().cycles());
    assert_eq!(lp.health_errors(), 0);
    let h = health_sub.latest().expect("health");
    assert_eq!(h.service, ipc_types::svc::HAPTIC);
    assert!(h.cycles > 10_000, "{}", h.cycles);
    assert!(h.rate_hz > 0.0);
}

#[test]
fn publishing_and_receiving_allocate_nothing_whatever_the_payload() {
    let prefix = domain("allocpub");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("trajectory", &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
    let mut big = Pub::<LaserScan>::new(&node).expect("pub");
    let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
    let mut v = VehicleState::zeroed();
    let mut s = LaserScan::zeroed();
    for _ in 0..10 {
        pb.publish(&mut v).expect("publish");
        big.publish(&mut s).expect("publish");
        sub.poll().expect("poll");
    }
    let before = sub.received();
    assert_eq!(
        count_allocations(|| for _ in 0..1000 {
            let _ = pb.publish(&mut v);
            let _ = big.publish(&mut s);
            let _ = sub.poll();
        }),
        0
    );
    assert!(sub.received() >= before + 1000);
}

/// The upstream behaviour `RtIpc` works around, measured on the stock
/// `ipc::Service` with raw iceoryx2 calls.
#[test]
fn stock_ipc_service_allocates_once_per_sample() {
    use iceoryx2::prelude::*;
    let prefix = domain("allocstock");
    let _guard = DomainGuard(prefix.clone());
    let config = haptop_runtime::ipc::config_for(&prefix).expect("config");
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .expect("node");
    let service = node
        .service_builder(&ServiceName::new("haptop/test/stock").unwrap())
        .publish_subscribe::<u64>()
        .open_or_create()
        .expect("service");
    let publisher = service.publisher_builder().create().expect("pub");
    let subscriber = service.subscriber_builder().create().expect("sub");
    for i in 0..10u64 {
        publisher.send_copy(i).expect("send");
        while subscriber.receive().expect("recv").is_some() {}
    }
    let n = count_allocations(|| {
        for i in 0..1000u64 {
            let _ = publisher.send_copy(i);
        }
    });
    assert_eq!(n, 1000, "iceoryx2's stock ipc::Service: one Rc per sample");
}

/// Connecting to a NEW peer allocates (iceoryx2 maps its segments); the
/// steady state returns to the per-sample figure right after.
#[test]
fn new_connections_allocate_then_steady_state_returns() {
    let prefix = domain("allocconn");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("trajectory", &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
    let mut v = VehicleState::zeroed();
    for _ in 0..10 {
        pb.publish(&mut v).expect("publish");
    }
    let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
    let first_publish_to_new_sub = count_allocations(|| {
        let _ = pb.publish(&mut v);
    });
    let first_poll = count_allocations(|| {
        let _ = sub.poll();
    });
    let steady = count_allocations(|| {
        for _ in 0..1000 {
            let _ = pb.publish(&mut v);
            let _ = sub.poll();
        }
    });
    assert_eq!(steady, 0, "steady state after connecting allocates nothing");
    let mut pb2 = Pub::<VehicleState>::new(&node).expect("pub2");
    let first_publish_of_new_pub = count_allocations(|| {
        let _ = pb2.publish(&mut v);
    });
    let first_poll_with_new_pub = count_allocations(|| {
        let _ = sub.poll();
    });
    let steady2 = count_allocations(|| {
        for _ in 0..1000 {
            let _ = pb2.publish(&mut v);
            let _ = sub.poll();
        }
    });
    assert_eq!(steady2, 0, "steady state after a publisher joined");
    assert!(
        first_publish_to_new_sub > 1,
        "connecting is where iceoryx2 allocates"
    );
    assert!(
        first_poll_with_new_pub > 0,
        "so is mapping a new publisher's segment"
    );
    eprintln!(
        "iceoryx2 0.10 allocations: first publish to a new subscriber {first_publish_to_new_sub}, \
         subscriber's first poll {first_poll}, new publisher's first publish \
         {first_publish_of_new_pub}, first poll with a new publisher {first_poll_with_new_pub}"
    );
    assert!(sub.received() >= 2000);
}

/// The scan-ready path of docs/latency.md: the producer publishes and
/// notifies, the consumer's loop wakes on the event, drains it and runs an
/// event cycle, then its periodic cycle. 2 000 rounds, no allocation.
#[test]
fn woken_loop_with_notify_and_drain_allocates_nothing() {
    struct Shell {
        listener: haptop_runtime::WakeListener,
        scan: Sub<LaserScan>,
        runs: u64,
    }
    impl haptop_runtime::ServiceShell for Shell {
        fn cycle(&mut self, _now: u64) -> CycleResult {
            self.runs += 1;
            let _ = self.scan.poll();
            CycleResult::OK
        }
        fn wake_fd(&self) -> Option<i32> {
            Some(self.listener.fd())
        }
        fn drain_wake(&mut self) -> u64 {
            self.listener.drain()
        }
    }
    let prefix = domain("allocwake");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("avoidance", &prefix).expect("node");
    let ev = ipc_types::LASER_SCAN_READY;
    let mut notifier = haptop_runtime::WakeNotifier::new(&node, &ev).expect("notifier");
    let mut scan_pub = Pub::<LaserScan>::new(&node).expect("pub");
    let mut shell = Shell {
        listener: haptop_runtime::WakeListener::new(&node, &ev).expect("listener"),
        scan: Sub::new(&node).expect("sub"),
        runs: 0,
    };
    let spec = ServiceSpec {
        period_us: 200,
        ..tiny_spec()
    };
    let mut lp = ServiceLoop::new(&spec, &node, &RtSettings::none("avoidance")).expect("loop");
    lp.set_health_period_ns(u64::MAX / 4);
    let mut scan = LaserScan::zeroed();
    for _ in 0..50 {
        let _ = scan_pub.publish(&mut scan);
        notifier.notify();
        lp.cycle_woken(&mut shell);
    }
    let events_before = lp.stats().event_cycles();
    let n = count_allocations(|| {
        for _ in 0..2_000 {
            let _ = scan_pub.publish(&mut scan);
            notifier.notify();
            lp.cycle_woken(&mut shell);
        }
    });
    assert_eq!(n, 0, "{n} allocations in 2 000 notify/wake rounds");
    // every notification before a deadline woke an event cycle
    let events = lp.stats().event_cycles() - events_before;
    assert!(events >= 1_000, "only {events} event cycles of 2 000");
    assert_eq!(notifier.failures(), 0);
}
