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
        phase_us: None,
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

/// A loop woken through an iceoryx2 event: the shell for the two tests below.
struct WokenShell {
    listener: haptop_runtime::WakeListener,
    runs: Vec<u64>,
    drained: u64,
}

impl haptop_runtime::ServiceShell for WokenShell {
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        self.runs.push(now_ns);
        CycleResult::OK
    }
    fn wake_fd(&self) -> Option<i32> {
        Some(self.listener.fd())
    }
    fn drain_wake(&mut self) -> u64 {
        let n = self.listener.drain();
        self.drained += n;
        n
    }
}

/// The event → avoidance path of docs/latency.md: a notification between
/// two deadlines runs an event cycle at once, before the deadline, without
/// counting as a periodic cycle; the periodic cycle still runs at its
/// deadline, on the spec's phase grid.
#[test]
fn a_notification_runs_an_event_cycle_before_the_deadline() {
    let prefix = domain("woken");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("avoidance", &prefix).expect("node");
    // The phase puts the first deadline 1 s from now on the 2 s grid, so
    // the notification (50 ms after the node setup) always comes long
    // before it, wherever in the grid the test starts.
    let phase_us = (haptop_runtime::now_ns() / 1_000 + 1_000_000) % 2_000_000;
    let spec = ServiceSpec {
        period_us: 2_000_000,
        phase_us: Some(phase_us),
        ..SERVICES[svc::AVOIDANCE as usize]
    };
    let ev = ipc_types::LASER_SCAN_READY;
    let mut shell = WokenShell {
        listener: haptop_runtime::WakeListener::new(&node, &ev).expect("listener"),
        runs: Vec::with_capacity(8),
        drained: 0,
    };
    let mut lp = ServiceLoop::new(&spec, &node, &RtSettings::none("avoidance")).expect("loop");
    let notifier_prefix = prefix.clone();
    let (tx, rx) = std::sync::mpsc::channel::<u64>();
    let t = std::thread::spawn(move || {
        let node = open_node("laser", &notifier_prefix).expect("node");
        let mut n = haptop_runtime::WakeNotifier::new(&node, &ev).expect("notifier");
        std::thread::sleep(std::time::Duration::from_millis(50));
        let sent = haptop_runtime::now_ns();
        assert_eq!(n.notify(), 1, "one listener");
        tx.send(sent).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(100));
    });
    let tick = lp.cycle_woken(&mut shell);
    let sent = rx.recv().unwrap();
    t.join().unwrap();
    // the deadline is on the phase grid k·2 s + phase
    assert_eq!(tick.deadline_ns % 2_000_000_000, phase_us * 1_000);
    // two body runs: the event cycle (after the notification, before the
    // deadline) and the periodic one (at or after it)
    assert_eq!(shell.runs.len(), 2, "{:?}", shell.runs);
    assert!(shell.drained >= 1);
    assert!(shell.runs[0] >= sent, "event cycle before the notification");
    assert!(
        shell.runs[0] < tick.deadline_ns,
        "the event cycle waited for the deadline"
    );
    assert!(shell.runs[1] >= tick.deadline_ns);
    assert_eq!(
        lp.stats().cycles(),
        1,
        "the event cycle is not a periodic one"
    );
    assert_eq!(lp.stats().event_cycles(), 1);
}

/// A producer that notifies without pause cannot starve the loop: at most
/// MAX_EVENT_CYCLES event cycles run per period, then it sleeps to its
/// deadline and runs its periodic cycle.
#[test]
fn a_flood_of_notifications_is_bounded_per_period() {
    let prefix = domain("flood");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("avoidance", &prefix).expect("node");
    let spec = ServiceSpec {
        period_us: 50_000,
        ..SERVICES[svc::AVOIDANCE as usize]
    };
    let ev = ipc_types::LASER_SCAN_READY;
    let mut shell = WokenShell {
        listener: haptop_runtime::WakeListener::new(&node, &ev).expect("listener"),
        runs: Vec::with_capacity(1024),
        drained: 0,
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (p2, s2) = (prefix.clone(), stop.clone());
    let t = std::thread::spawn(move || {
        let node = open_node("laser", &p2).expect("node");
        let mut n = haptop_runtime::WakeNotifier::new(&node, &ev).expect("notifier");
        while !s2.load(std::sync::atomic::Ordering::Relaxed) {
            n.notify();
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    });
    let mut lp = ServiceLoop::new(&spec, &node, &RtSettings::none("avoidance")).expect("loop");
    for _ in 0..5 {
        lp.cycle_woken(&mut shell);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    t.join().unwrap();
    assert_eq!(lp.stats().cycles(), 5 + lp.stats().deadline_misses());
    let per_period = haptop_runtime::service_loop::MAX_EVENT_CYCLES as u64;
    assert!(
        lp.stats().event_cycles() <= 5 * per_period,
        "{} event cycles in 5 periods",
        lp.stats().event_cycles()
    );
    assert!(lp.stats().event_cycles() >= 1, "never woken");
}
