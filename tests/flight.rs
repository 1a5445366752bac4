//! One multi-process flight end to end, in the default test run (issue 17,
//! item 6): `haptop sim wall` as a user runs it — the ground station in its
//! own iceoryx2 domain behind the WiFi link, the devices on
//! pseudo-terminals — judged on what holds on a loaded 2-core CI VM:
//!
//! - each service runs as its own process (`haptop-<name>`, distinct pids);
//! - samples arrive on every topic (a subscriber of this test in both
//!   domains, for 3 s of the flight);
//! - no collision;
//! - a clean exit: the flight runs to its end, nothing crashed meanwhile
//!   (no `exited` event), every service ends with status 0 when the flight
//!   stops it, and the front's status says what the summary says;
//! - nothing is left: no process of the flight, no iceoryx2 file of either
//!   domain.
//!
//! Real time, but no wall-clock figure is asserted: the scenario's own
//! checks (timing-sensitive on a host that freezes its cores) are printed,
//! not judged. Whatever happens, the flight is stopped and its resources
//! removed ([`Front`] and [`Flight`] on drop).

use haptop_e2e::*;
use haptop_runtime::{IpcNode, Sub};
use ipc_types::*;
use std::time::{Duration, Instant};

/// Every process of a default flight.
const PROCESSES: [&str; 8] = [
    "sim",
    "controller",
    "trajectory",
    "avoidance",
    "uav-link",
    "gs-link",
    "haptic",
    "laser",
];

/// A subscriber of one topic in one domain, counting what arrives.
struct Counter {
    topic: &'static str,
    domain: &'static str,
    poll: Box<dyn FnMut() -> usize>,
    n: usize,
}

fn counter<T: TopicOf + Default + 'static>(node: &IpcNode, domain: &'static str) -> Counter {
    let mut sub = Sub::<T>::new(node).unwrap_or_else(|e| {
        panic!(
            "subscribing to {} in the {domain} domain: {e}",
            T::TOPIC.name
        )
    });
    Counter {
        topic: T::TOPIC.name,
        domain,
        poll: Box::new(move || sub.poll_each(|_| {}).unwrap_or(0)),
        n: 0,
    }
}

macro_rules! counters_of {
    ($($t:ident),*) => {
        fn counters(node: &IpcNode, domain: &'static str) -> Vec<Counter> {
            vec![$(counter::<$t>(node, domain)),*]
        }
    };
}
for_each_sample_type!(counters_of);

/// Counts the samples of every topic in both domains for `span`.
fn count_every_topic(vehicle: &str, ground: &str, span: Duration) -> Vec<(String, usize, usize)> {
    let vnode = haptop_runtime::open_node("e2e-watch", vehicle).expect("node (vehicle)");
    let gnode = haptop_runtime::open_node("e2e-watch", ground).expect("node (ground)");
    let mut all = counters(&vnode, "vehicle");
    all.extend(counters(&gnode, "ground"));
    let end = Instant::now() + span;
    while Instant::now() < end {
        for c in all.iter_mut() {
            c.n += (c.poll)();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let per_topic = ALL_TOPICS
        .iter()
        .map(|t| {
            let n = |d: &str| {
                all.iter()
                    .filter(|c| c.topic == t.name && c.domain == d)
                    .map(|c| c.n)
                    .sum::<usize>()
            };
            (t.name.to_string(), n("vehicle"), n("ground"))
        })
        .collect();
    // the subscribers and nodes go here, before the flight ends: the
    // supervisor then removes every service of both domains
    drop(all);
    drop(vnode);
    drop(gnode);
    per_topic
}

#[test]
fn a_multi_process_flight_end_to_end() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let started = Instant::now();
    let f = Flight::new("flight");
    // `--link`: the default two domains (`start` flies --one-domain otherwise)
    let mut front = Front::new(f.start("wall", &["--link"]));
    let ground = f.ground_domain();

    // 1. Each service its own process.
    // generous: under cargo the front first builds the binaries (a no-op
    // when they are up to date, but slow on a loaded host)
    let pids = f.wait_for_pids(Duration::from_secs(300));
    let names: Vec<&str> = pids.iter().map(|(n, _)| n.as_str()).collect();
    for p in PROCESSES {
        assert!(names.contains(&p), "{p} missing from pids.json: {names:?}");
    }
    let mut distinct: Vec<u32> = pids.iter().map(|p| p.1).collect();
    distinct.push(front.pid());
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(
        distinct.len(),
        pids.len() + 1,
        "processes share a pid: {pids:?}"
    );
    for (name, pid) in &pids {
        if !PROCESSES.contains(&name.as_str()) {
            continue; // the netem proxy is `haptop netem`
        }
        assert!(alive(*pid), "{name} (pid {pid}) is not running");
        let want: String = format!("haptop-{name}").chars().take(15).collect();
        assert_eq!(comm(*pid), want, "pid {pid} of {name}");
    }

    // 2. Samples on every topic, once the scenario clock runs.
    wait_for_file(&f.out.join("scenario_clock.json"), Duration::from_secs(90))
        .expect("the world never started its scenario clock");
    std::thread::sleep(Duration::from_millis(500));
    let counts = count_every_topic(&f.domain, &ground, Duration::from_secs(3));
    eprintln!("samples seen in 3 s (vehicle domain, ground domain):");
    for (t, v, g) in &counts {
        eprintln!("  {t:<40} {v:>6} {g:>6}");
    }
    for (t, v, g) in &counts {
        assert!(v + g >= 5, "{t}: {v} + {g} samples in 3 s");
    }

    // 3. The flight ends by itself, cleanly.
    let (st, stdout, stderr) = front
        .finish(Duration::from_secs(90))
        .expect("the flight did not end within 90 s");
    let flight_s = started.elapsed().as_secs_f64();
    eprintln!("{stdout}");
    let summary = f
        .try_json("summary.json")
        .unwrap_or_else(|e| panic!("{e} ({st}):\n{stderr}"));
    let events = f.json("events.json");
    let health = f.json("health.json");
    assert_eq!(summary["mode"], "multi-process");
    assert!(
        (summary["duration_s"].as_f64().unwrap() - 14.0).abs() < 0.01,
        "{summary}"
    );
    let pass = summary["pass"] == true;
    assert_eq!(
        st.code(),
        Some(if pass { 0 } else { 1 }),
        "the front's status {st} vs summary pass {pass}:\n{stderr}"
    );
    assert_eq!(summary["collision"], false, "{summary:#}");
    assert!(
        summary["min_clearance_m"].as_f64().unwrap() >= 0.5,
        "{summary:#}"
    );
    let ev = events["events"].as_array().unwrap();
    for bad in [
        "exited",
        "spawn-failed",
        "intensity-exceeded",
        "start-timeout",
    ] {
        let seen: Vec<&serde_json::Value> = ev.iter().filter(|e| e["kind"] == bad).collect();
        assert!(seen.is_empty(), "{bad}: {seen:?}\n{stderr}");
    }
    let hung = ev.iter().filter(|e| e["kind"] == "hung").count();
    let stalls = ev.iter().filter(|e| e["kind"] == "stall").count();
    for p in PROCESSES {
        let exit = health["services"][p]["exit"].as_str().unwrap_or("?");
        let want = if p == "sim" && !pass {
            "exit status: 1"
        } else {
            "exit status: 0"
        };
        assert_eq!(exit, want, "{p} did not end cleanly:\n{health:#}");
    }

    // 4. Nothing left behind.
    for (name, pid) in &pids {
        assert!(!alive(*pid), "{name} (pid {pid}) outlived the flight");
    }
    let out = f.out.display().to_string();
    let left: Vec<(u32, String)> = processes_mentioning(&out)
        .into_iter()
        .chain(processes_mentioning(&f.domain))
        .collect();
    assert!(left.is_empty(), "processes left: {left:?}");
    for d in [&f.domain, &ground] {
        let files = haptop_runtime::leftover_files(d);
        assert!(files.is_empty(), "iceoryx2 files of {d} left: {files:?}");
    }
    eprintln!(
        "multi-process wall: {} in {flight_s:.1} s wall time; {hung} hang(s) and {stalls} host stall(s) seen by the supervisor",
        if pass { "PASS" } else { "FAIL (not judged here)" }
    );
    let _ = std::fs::remove_dir_all(&f.out);
}
