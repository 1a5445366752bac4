//! `run_periodic_with` / `ServiceLoop` end to end in one process.

use haptop_runtime::ipc::remove_all_resources;
use haptop_runtime::{open_node, run_periodic_with, CycleResult, RtSettings, ServiceLoop, Sub};
use ipc_types::{fault, svc, ServiceHealth, ServiceSpec, Side, SERVICES, SERVICE_HEALTH};

struct DomainGuard(String);
impl Drop for DomainGuard {
    fn drop(&mut self) {
        let _ = remove_all_resources(&self.0);
    }
}

fn domain(test: &str) -> String {
    format!("hrt_{}_{}_", std::process::id(), test)
}

#[test]
fn run_periodic_with_counts_cycles_faults_and_publishes_health() {
    let prefix = domain("runloop");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("avoidance", &prefix).expect("node");
    let mut health = Sub::<ServiceHealth>::new(&node).expect("sub");
    let spec = ServiceSpec {
        period_us: 1_000,
        ..SERVICES[svc::AVOIDANCE as usize]
    };
    let mut k = 0u32;
    let stats = run_periodic_with(
        &spec,
        &node,
        &RtSettings::none("avoidance"),
        Some(300),
        |_now| {
            k += 1;
            // a live observer (the supervisor) polls while the loop runs
            let _ = health.poll();
            CycleResult::faults(if k > 290 { fault::LASER_STALE } else { 0 })
        },
    )
    .expect("loop");
    // the limit is checked between `cycle` calls, and one call may also run
    // caught-up cycles: at least 300, at most 20 more
    let n = stats.cycles();
    assert!((300..=320).contains(&n), "{n} cycles");
    assert_eq!(stats.input_faults(), n - 290);
    // 300 cycles of 1 ms: at 5 Hz one periodic health sample, then the last
    // one at shutdown, delivered although its publisher is gone by now
    assert!(health.poll().expect("poll"));
    assert!(health.received() >= 2, "{}", health.received());
    let h = health.latest().expect("health");
    assert_eq!(h.service, svc::AVOIDANCE);
    assert_eq!(h.cycles, n);
    assert_eq!(h.input_faults, n - 290);
    assert_ne!(h.last_fault & fault::LASER_STALE, 0);
    // Skipped deadlines are caught up, so the achieved rate is the grid's
    // (never above it); only a host freeze beyond the catch-up limit
    // (100 ms, which this shared host does produce) lowers it.
    assert!(
        h.rate_hz > 500.0 && h.rate_hz < 1010.0,
        "rate {} Hz",
        h.rate_hz
    );
    assert!(
        h.wake_p50_ns < 1_000_000,
        "p50 wake latency {} ns",
        h.wake_p50_ns
    );
}

#[test]
fn an_event_driven_spec_cannot_run_periodically() {
    let prefix = domain("event");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("laser", &prefix).expect("node");
    let spec = ServiceSpec {
        period_us: 0,
        ..SERVICES[svc::LASER as usize]
    };
    let e = ServiceLoop::new(&spec, &node, &RtSettings::none("laser")).expect_err("period 0");
    assert!(e.to_string().contains("period_us = 0"), "{e}");
}

#[test]
fn every_flight_service_of_one_host_gets_a_health_publisher_or_runs_without() {
    // Four vehicle-side loops share one domain (avoidance, trajectory,
    // controller, laser) plus the sim: the health topic needs at least that
    // many publishers. A loop that cannot get one still runs.
    let prefix = domain("healthslots");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("host", &prefix).expect("node");
    let mk = |name: &'static str| ServiceSpec {
        name,
        side: Side::Vehicle,
        period_us: 1_000,
        rt_priority: 0,
        cpu: 0,
    };
    let loops: Vec<ServiceLoop> = ["avoidance", "trajectory", "controller", "laser"]
        .into_iter()
        .map(|n| ServiceLoop::new(&mk(n), &node, &RtSettings::none(n)).expect("loop"))
        .collect();
    let with_health = loops.iter().filter(|l| l.has_health()).count();
    assert_eq!(
        with_health,
        SERVICE_HEALTH.max_publishers.min(4),
        "health publishers limited by ipc-types' SERVICE_HEALTH.max_publishers = {}",
        SERVICE_HEALTH.max_publishers
    );
    for mut l in loops {
        let mut n = 0;
        for _ in 0..3 {
            l.cycle(&mut |_| {
                n += 1;
                CycleResult::OK
            });
        }
        // At least 3 (more when a loop caught up the deadlines it slept through
        // while the others ran).
        assert!(n >= 3, "every loop runs, health or not: {n}");
    }
}

/// A stall costs no cycles: the skipped deadlines run right after it, back
/// to back, so time integrals and the average rate follow real time.
#[test]
fn a_stall_is_caught_up_not_skipped() {
    let prefix = domain("catchup");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("haptic", &prefix).expect("node");
    let spec = ServiceSpec {
        period_us: 1_000,
        ..SERVICES[svc::HAPTIC as usize]
    };
    let mut wakes: Vec<u64> = Vec::with_capacity(64);
    let mut k = 0u32;
    let stats = run_periodic_with(&spec, &node, &RtSettings::none("haptic"), Some(40), |now| {
        k += 1;
        wakes.push(now);
        if k == 5 {
            std::thread::sleep(std::time::Duration::from_millis(12));
        }
        CycleResult::OK
    })
    .expect("loop");
    assert_eq!(stats.cycles(), 40);
    assert!(
        stats.deadline_misses() >= 10,
        "misses {}",
        stats.deadline_misses()
    );
    // After the stall the skipped deadlines ran back to back: of the next 12
    // gaps between body runs, most are far shorter than a period (a machine
    // hiccup may still split the burst).
    let back_to_back = wakes[5..18]
        .windows(2)
        .filter(|w| w[1] - w[0] < 500_000)
        .count();
    assert!(
        back_to_back >= 8,
        "only {back_to_back} caught-up cycles: {:?}",
        &wakes[..20]
    );
}
