//! iceoryx2 wrappers through real shared memory: threads (and, for the
//! crash/cleanup tests, child processes) in a unique domain per test.

use haptop_runtime::ipc::{census, leftover_files, remove_all_resources, Error, Pub, Sub};
use haptop_runtime::{now_ns, open_node};
use ipc_types::{LaserScan, TopicOf, VehicleState, MAX_BEAMS};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn domain(test: &str) -> String {
    format!("hrt_{}_{}_", std::process::id(), test)
}

/// Removes the domain's resources even when the test fails (runs on unwind).
/// Owns a child process: kills and reaps it if it is still running when
/// the test ends (e.g. on a failed assertion). Declared after the
/// DomainGuard, so it drops first and the domain cleanup sees it dead.
struct ChildGuard(std::process::Child);
impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

struct DomainGuard(String);
impl Drop for DomainGuard {
    fn drop(&mut self) {
        let _ = remove_all_resources(&self.0);
    }
}

/// Removes everything of the domain and checks nothing is left.
fn assert_domain_clean(prefix: &str) {
    let r = remove_all_resources(prefix).expect("cleanup");
    assert!(r.left.is_empty(), "left in {prefix}: {:?}", r.left);
    let files = leftover_files(prefix);
    assert!(files.is_empty(), "files left: {files:?}");
}

fn scan_for(seq_hint: u64) -> LaserScan {
    let mut s = LaserScan::zeroed();
    s.n_ranges = MAX_BEAMS as u32;
    s.angle_min_rad = -135f64.to_radians();
    s.angle_increment_rad = 0.25f64.to_radians();
    s.sensor_t_ms = seq_hint * 25;
    for (i, r) in s.ranges_mm.iter_mut().enumerate() {
        *r = 1_000 + (i as u32) + (seq_hint as u32 % 1000);
    }
    s
}

#[test]
fn laser_scan_round_trip_between_threads() {
    let prefix = domain("roundtrip");
    let _guard = DomainGuard(prefix.clone());
    let stop = Arc::new(AtomicBool::new(false));
    let p = prefix.clone();
    let stop_pub = stop.clone();
    let producer = std::thread::spawn(move || {
        let node = open_node("laser", &p).expect("node");
        let mut pb = Pub::<LaserScan>::new(&node).expect("pub");
        let mut k = 0u64;
        while !stop_pub.load(Ordering::SeqCst) && k < 20_000 {
            k += 1;
            let mut s = scan_for(k);
            pb.publish(&mut s).expect("publish");
            assert_eq!(s.seq, k, "publish stamps seq");
            std::thread::sleep(Duration::from_micros(500));
        }
        k
    });
    let node = open_node("avoidance", &prefix).expect("node");
    let mut sub = Sub::<LaserScan>::new(&node).expect("sub");
    let mut last_seq = 0;
    let mut got = 0;
    let t0 = Instant::now();
    while got < 50 && t0.elapsed() < Duration::from_secs(10) {
        if sub.poll().expect("poll") {
            let now = now_ns();
            let s = *sub.latest().expect("latest after a new sample");
            assert!(
                s.seq > last_seq,
                "seq must increase: {} after {last_seq}",
                s.seq
            );
            last_seq = s.seq;
            // the content is intact, the stamp is recent and not in the future
            assert_eq!(s.ranges_mm, scan_for(s.seq).ranges_mm);
            assert_eq!(s.sensor_t_ms, s.seq * 25);
            assert!(
                s.t_ns <= now && now - s.t_ns < 1_000_000_000,
                "t_ns {} now {now}",
                s.t_ns
            );
            assert!(sub.fresh(now, 1_000_000_000).is_some());
            got += 1;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    stop.store(true, Ordering::SeqCst);
    let sent = producer.join().expect("producer");
    assert_eq!(got, 50, "received {got} scans of {sent}");
    drop(sub);
    drop(node);
    assert_domain_clean(&prefix);
}

#[test]
fn late_subscriber_receives_the_history() {
    let prefix = domain("history");
    let _guard = DomainGuard(prefix.clone());
    let node_pub = open_node("trajectory", &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node_pub).expect("pub");
    for k in 1..=3 {
        let mut v = VehicleState::zeroed();
        v.x_m = [k as f64, 0.0, -1.0];
        pb.publish(&mut v).expect("publish");
    }
    // a brand-new subscriber (another thread, its own node), after the fact
    let p = prefix.clone();
    let sub_thread = std::thread::spawn(move || {
        let node = open_node("restarted", &p).expect("node");
        let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
        let had = sub.wait_for_sample(2_000);
        (had, sub.latest().copied())
    });
    // iceoryx2 0.10: an IDLE publisher does not hand its history over by
    // itself; it does so on its next send or connection update
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        !sub_thread.is_finished(),
        "history arrived from an idle publisher"
    );
    let t0 = Instant::now();
    while !sub_thread.is_finished() && t0.elapsed() < Duration::from_secs(3) {
        pb.update_connections().expect("update");
        std::thread::sleep(Duration::from_millis(1));
    }
    let (had, latest) = sub_thread.join().expect("sub thread");
    assert!(had, "history not delivered");
    let v = latest.expect("sample");
    // history = 1: the newest sample, unchanged
    assert_eq!(v.seq, 3);
    assert_eq!(v.x_m, [3.0, 0.0, -1.0]);
    drop(pb);
    drop(node_pub);
    assert_domain_clean(&prefix);
}

#[test]
fn fresh_rejects_old_and_future_samples() {
    let prefix = domain("fresh");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("t", &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
    let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
    assert!(sub.latest().is_none());
    assert!(
        sub.fresh(now_ns(), u64::MAX).is_none(),
        "nothing received: not fresh"
    );

    // acquired 100 ms ago (publish_stamped keeps the acquisition time)
    let mut v = VehicleState::zeroed();
    v.t_ns = now_ns() - 100_000_000;
    pb.publish_stamped(&mut v).expect("publish");
    assert!(sub.poll().expect("poll"));
    let now = now_ns();
    assert!(sub.latest().is_some());
    assert!(
        sub.fresh(now, 50_000_000).is_none(),
        "100 ms old, limit 50 ms"
    );
    assert!(
        sub.fresh(now, 200_000_000).is_some(),
        "100 ms old, limit 200 ms"
    );
    let age = sub.age_ns(now).expect("age");
    assert!((100_000_000..200_000_000).contains(&age), "age {age}");

    // stamped 50 ms in the future: never fresh
    let mut f = VehicleState::zeroed();
    f.t_ns = now_ns() + 50_000_000;
    pb.publish_stamped(&mut f).expect("publish");
    assert!(sub.poll().expect("poll"));
    assert!(
        sub.fresh(now_ns(), u64::MAX).is_none(),
        "future sample accepted"
    );

    // publish() stamps now: fresh under 20 ms
    let mut g = VehicleState::zeroed();
    g.t_ns = 12345; // ignored by publish()
    pb.publish(&mut g).expect("publish");
    assert!(sub.poll().expect("poll"));
    assert!(sub.fresh(now_ns(), 20_000_000).is_some());
    // and it goes stale by itself: no new sample for 30 ms
    std::thread::sleep(Duration::from_millis(30));
    assert!(!sub.poll().expect("poll"));
    assert!(
        sub.fresh(now_ns(), 20_000_000).is_none(),
        "stale returned as fresh"
    );
    drop((pb, sub));
    drop(node);
    assert_domain_clean(&prefix);
}

#[test]
fn publisher_dropped_while_samples_are_loaned_does_not_panic_the_subscriber() {
    let prefix = domain("dropped");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("consumer", &prefix).expect("node");
    let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
    // a raw iceoryx2 subscriber that keeps a received sample borrowed
    let svc = node
        .service_builder(&VehicleState::TOPIC.name.try_into().expect("name"))
        .publish_subscribe::<VehicleState>()
        .history_size(VehicleState::TOPIC.history)
        .subscriber_max_buffer_size(VehicleState::TOPIC.buffer)
        .max_publishers(VehicleState::TOPIC.max_publishers)
        .max_subscribers(VehicleState::TOPIC.max_subscribers)
        .open_or_create()
        .expect("service");
    let raw_sub = svc.subscriber_builder().create().expect("raw sub");

    let (to_main, from_producer) = std::sync::mpsc::channel::<()>();
    let (to_producer, from_main) = std::sync::mpsc::channel::<()>();
    let p = prefix.clone();
    let producer = std::thread::spawn(move || {
        let node = open_node("producer", &p).expect("node");
        let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
        let raw = node
            .service_builder(&VehicleState::TOPIC.name.try_into().expect("name"))
            .publish_subscribe::<VehicleState>()
            .open()
            .expect("open");
        let raw_pub = raw.publisher_builder().create().expect("second publisher");
        let own_loan = raw_pub.loan_uninit().expect("loan");
        let mut v = VehicleState::zeroed();
        v.x_m = [1.0, 2.0, -1.0];
        pb.publish(&mut v).expect("publish");
        to_main.send(()).expect("signal");
        from_main.recv().expect("wait");
        // both publishers go away while the consumer still borrows a sample
        // and while the producer itself still holds a loan
        drop(pb);
        drop(raw_pub);
        drop(own_loan);
        drop(raw);
        drop(node);
    });
    from_producer.recv().expect("published");
    let borrowed = loop {
        if let Some(s) = raw_sub.receive().expect("receive") {
            break s;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    assert!(sub.poll().expect("poll"));
    to_producer.send(()).expect("go");
    producer.join().expect("the producer must not panic");

    // the borrowed sample is still readable after its publisher is gone
    assert_eq!(borrowed.payload().x_m, [1.0, 2.0, -1.0]);
    assert_eq!(sub.latest().expect("latest").x_m, [1.0, 2.0, -1.0]);
    // polling a topic whose publishers died: no error, no panic, nothing new
    for _ in 0..10 {
        assert!(!sub.poll().expect("poll after the publisher died"));
    }
    drop(borrowed);
    assert!(!sub.poll().expect("poll"));

    // a restarted publisher is received again, seq from 1
    let mut pb2 = Pub::<VehicleState>::new(&node).expect("restarted pub");
    let mut v = VehicleState::zeroed();
    v.x_m = [5.0, 0.0, -1.0];
    pb2.publish(&mut v).expect("publish");
    assert!(sub.poll().expect("poll"));
    let l = sub.latest().expect("latest");
    assert_eq!((l.seq, l.x_m), (1, [5.0, 0.0, -1.0]));

    // a sample sent just before its (already connected) publisher goes away
    // is still delivered: the subscriber keeps the segment mapped
    let mut v = VehicleState::zeroed();
    v.x_m = [9.0, 0.0, -1.0];
    pb2.publish(&mut v).expect("publish");
    drop(pb2);
    assert!(
        sub.poll().expect("poll"),
        "last sample of a dropped publisher lost"
    );
    assert_eq!(sub.latest().expect("latest").x_m, [9.0, 0.0, -1.0]);

    drop((raw_sub, svc, sub));
    drop(node);
    assert_domain_clean(&prefix);
}

#[test]
fn poll_each_sees_every_publisher_of_a_shared_topic() {
    // the health topic: many services publish, the supervisor needs each
    let prefix = domain("polleach");
    let _guard = DomainGuard(prefix.clone());
    let a = open_node("a", &prefix).expect("node");
    let b = open_node("b", &prefix).expect("node");
    let mut pa = Pub::<ipc_types::ServiceHealth>::new(&a).expect("pub a");
    let mut pb = Pub::<ipc_types::ServiceHealth>::new(&b).expect("pub b");
    let sup = open_node("supervisor", &prefix).expect("node");
    let mut sub = Sub::<ipc_types::ServiceHealth>::new(&sup).expect("sub");
    let _ = sub.poll(); // connect
    for k in 0..3 {
        let mut h = ipc_types::ServiceHealth::zeroed();
        h.service = 2;
        h.cycles = k;
        pa.publish(&mut h).expect("publish");
        h.service = 4;
        pb.publish(&mut h).expect("publish");
    }
    let mut seen = Vec::new();
    let n = sub
        .poll_each(|h| seen.push((h.service, h.cycles)))
        .expect("poll_each");
    assert_eq!(n, 6);
    seen.sort();
    assert_eq!(seen, vec![(2, 0), (2, 1), (2, 2), (4, 0), (4, 1), (4, 2)]);
    // `poll` would have kept only one of them
    assert_eq!(sub.latest().map(|h| h.cycles), Some(2));
    drop((pa, pb, sub));
    drop((a, b, sup));
    assert_domain_clean(&prefix);
}

#[test]
fn mismatching_qos_is_reported_not_panicked() {
    let prefix = domain("qos");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("other_build", &prefix).expect("node");
    // someone created the topic with ONE publisher and no history
    let _svc = node
        .service_builder(&VehicleState::TOPIC.name.try_into().expect("name"))
        .publish_subscribe::<VehicleState>()
        .max_publishers(1)
        .history_size(0)
        .create()
        .expect("service");
    let e = Pub::<VehicleState>::new(&node).expect_err("QoS mismatch must fail");
    assert!(matches!(e, Error::Service { topic, .. } if topic == VehicleState::TOPIC.name));
    let msg = e.to_string();
    assert!(msg.contains(VehicleState::TOPIC.name), "{msg}");
    assert!(msg.contains("QoS"), "{msg}");
    let e = Sub::<VehicleState>::new(&node).expect_err("also for subscribers");
    assert!(matches!(e, Error::Service { .. }));
    drop(_svc);
    drop(node);
    assert_domain_clean(&prefix);
}

#[test]
fn a_third_publisher_on_a_two_publisher_topic_is_an_error() {
    let prefix = domain("maxpub");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("p", &prefix).expect("node");
    let a = Pub::<VehicleState>::new(&node).expect("1st");
    let b = Pub::<VehicleState>::new(&node).expect("2nd (restart slot)");
    let e = Pub::<VehicleState>::new(&node).expect_err("3rd");
    assert!(matches!(e, Error::Publisher { .. }), "{e}");
    drop((a, b));
    drop(node);
    assert_domain_clean(&prefix);
}

// ---------------------------------------------------------------- processes

const CHILD_ENV: &str = "HAPTOP_RT_TEST_CHILD";
const PREFIX_ENV: &str = "HAPTOP_RT_TEST_PREFIX";

/// Child-process entry point (does nothing in a normal test run): opens a
/// node and a publisher, says "ready", and publishes until killed.
#[test]
fn child_publisher_entry() {
    if std::env::var(CHILD_ENV).as_deref() != Ok("publisher") {
        return;
    }
    // die with the parent test, whatever happens to it
    // SAFETY: prctl(PR_SET_PDEATHSIG) has no memory-safety preconditions.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    let prefix = std::env::var(PREFIX_ENV).expect("prefix");
    let node = open_node("crasher", &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
    let mut v = VehicleState::zeroed();
    pb.publish(&mut v).expect("publish");
    println!("HAPTOP_CHILD_READY");
    use std::io::Write;
    std::io::stdout().flush().expect("flush");
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) {
        pb.publish(&mut v).expect("publish");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn spawn_child(mode: &str, test: &str, prefix: &str) -> std::process::Child {
    std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--exact", test, "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, mode)
        .env(PREFIX_ENV, prefix)
        .env("HAPTOP_NO_RT", "1")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn child")
}

fn wait_ready(child: &mut std::process::Child) {
    use std::io::BufRead;
    let out = child.stdout.take().expect("stdout");
    let mut lines = std::io::BufReader::new(out).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.contains("HAPTOP_CHILD_READY") => return,
            Some(Ok(_)) => continue,
            _ => panic!("child exited before ready"),
        }
    }
}

#[test]
fn killed_process_leaves_a_dead_node_that_cleanup_removes() {
    let prefix = domain("crash");
    let _guard = DomainGuard(prefix.clone());
    let mut child = ChildGuard(spawn_child("publisher", "child_publisher_entry", &prefix));
    wait_ready(&mut child.0);
    let node = open_node("survivor", &prefix).expect("node");
    let mut sub = Sub::<VehicleState>::new(&node).expect("sub");
    assert!(sub.wait_for_sample(2_000), "child publishes");
    // SIGKILL: no chance to clean up; reap it so it is really gone
    child.0.kill().expect("kill");
    child.0.wait().expect("reap");
    let c = census(&prefix).expect("census");
    assert_eq!(c.dead_nodes(), 1, "{c:?}");
    assert_eq!(c.alive_nodes(), 1, "{c:?}");
    assert!(c.nodes.iter().any(|n| n.name == "crasher" && !n.alive));
    // the survivor keeps working (no panic, no error) after the crash
    let _ = sub.poll().expect("poll after crash");
    assert_eq!(
        haptop_runtime::cleanup_dead_nodes(&prefix).expect("cleanup"),
        1
    );
    let c = census(&prefix).expect("census");
    assert_eq!(c.dead_nodes(), 0, "{c:?}");
    // iceoryx2 0.10: a restarted service cannot restore from the history of
    // its dead predecessor: the publisher process hands history over, and
    // opening the service cleans the dead node up anyway
    let mut late = Sub::<VehicleState>::new(&node).expect("late sub");
    assert!(
        !late.wait_for_sample(200),
        "history of a dead publisher arrived"
    );
    drop(late);
    // the topic slot of the dead publisher is free again: two new publishers fit
    let a = Pub::<VehicleState>::new(&node).expect("restart 1");
    let b = Pub::<VehicleState>::new(&node).expect("restart 2");
    drop((a, b, sub));
    drop(node);
    assert_domain_clean(&prefix);
}

#[test]
fn killed_process_resources_are_all_removed_at_the_end_of_a_flight() {
    // nobody survives the crash: remove_all_resources must still leave nothing
    let prefix = domain("wipe");
    let _guard = DomainGuard(prefix.clone());
    let mut child = ChildGuard(spawn_child("publisher", "child_publisher_entry", &prefix));
    wait_ready(&mut child.0);
    child.0.kill().expect("kill");
    child.0.wait().expect("reap");
    let before = census(&prefix).expect("census");
    assert_eq!(before.dead_nodes(), 1, "{before:?}");
    assert!(!before.services.is_empty(), "{before:?}");
    assert!(!leftover_files(&prefix).is_empty(), "the crash left files");
    let r = remove_all_resources(&prefix).expect("wipe");
    assert_eq!(r.dead_nodes_removed, 1);
    assert!(r.left.is_empty(), "{r:?}");
    assert!(
        leftover_files(&prefix).is_empty(),
        "{:?}",
        leftover_files(&prefix)
    );
}

/// An age is judged against the time the cycle was due: a cycle that runs
/// late (the whole machine stalled) accepts what its lateness explains, and
/// nothing older; a dead producer still trips the limit.
#[test]
fn freshness_allows_the_cycles_own_lateness_and_no_more() {
    use haptop_runtime::ipc::{is_fresh, set_cycle_lateness_ns};
    let ms = 1_000_000u64;
    let now = 1_000 * ms;
    set_cycle_lateness_ns(0);
    assert!(is_fresh(now - 40 * ms, now, 50 * ms));
    assert!(!is_fresh(now - 90 * ms, now, 50 * ms));
    // This cycle woke 60 ms late: the producer froze with it.
    set_cycle_lateness_ns(60 * ms);
    assert!(is_fresh(now - 90 * ms, now, 50 * ms));
    // A producer dead for longer than limit + lateness is stale.
    assert!(!is_fresh(now - 200 * ms, now, 50 * ms));
    // Never stamped, or from the future, is never fresh.
    assert!(!is_fresh(0, now, 50 * ms));
    assert!(!is_fresh(now + 10 * ms, now, 50 * ms));
    set_cycle_lateness_ns(0);
}

/// `Sub` holds the newest sample in the publisher's memory (zero-copy): the
/// held sample never changes under the reader however much the publisher
/// publishes meanwhile, the publisher never runs out of chunks because of
/// it, and each poll hands over the newest sample whole.
#[test]
fn a_held_sample_is_the_newest_whole_and_untouched_by_later_publishing() {
    let prefix = domain("held");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("held", &prefix).expect("node");
    let mut publ = Pub::<LaserScan>::new(&node).expect("pub");
    let mut sub = Sub::<LaserScan>::new(&node).expect("sub");
    let mut last_published = 0;
    for round in 0..200u64 {
        // publish 1 to 40 scans between polls (more than the pool holds)
        for k in 0..1 + round % 40 {
            let hint = round * 100 + k;
            let mut s = scan_for(hint);
            publ.publish(&mut s)
                .expect("publish never runs out of chunks");
            last_published = hint;
        }
        assert!(sub.poll().expect("poll"));
        // in place: the sample is not inside the Sub (a copy would be)
        let at = sub.latest().expect("latest") as *const LaserScan as usize;
        let own = &sub as *const Sub<LaserScan> as usize;
        assert!(
            at + std::mem::size_of::<LaserScan>() <= own
                || at >= own + std::mem::size_of::<Sub<LaserScan>>(),
            "the newest sample was copied into the Sub"
        );
        let held = *sub.latest().expect("latest");
        let want = scan_for(last_published);
        assert_eq!(held.sensor_t_ms, want.sensor_t_ms, "round {round}");
        assert_eq!(held.ranges_mm, want.ranges_mm, "round {round}");
        // the publisher goes on; the held sample is not overwritten
        for k in 0..30 {
            let mut s = scan_for(1_000_000 + k);
            publ.publish(&mut s)
                .expect("publish while a sample is held");
        }
        let still = sub.latest().expect("still held");
        assert_eq!(still.ranges_mm, held.ranges_mm, "round {round}");
        assert_eq!(still.seq, held.seq);
        // drain those too, so the next round starts from its own scans
        assert!(sub.poll().expect("poll"));
        assert_eq!(sub.latest().expect("latest").sensor_t_ms, 1_000_029 * 25);
    }
    drop((publ, sub));
    drop(node);
    assert_domain_clean(&prefix);
}
