//! SIGTERM / SIGINT → clean stop of `run_periodic`, with every iceoryx2
//! resource released; the health sample a running service publishes.
//!
//! The service runs as a child process (this test binary re-executed with
//! an environment variable), under `HAPTOP_NO_RT=1` so it does not take
//! SCHED_FIFO on the shared test machine.

use haptop_runtime::ipc::{census, leftover_files, remove_all_resources};
use haptop_runtime::{open_node, run_periodic, shutdown, CycleResult, Pub, Sub};
use ipc_types::{svc, ServiceHealth, VehicleState, SERVICES};
use std::time::{Duration, Instant};

const CHILD_ENV: &str = "HAPTOP_RT_SHUTDOWN_CHILD";
const PREFIX_ENV: &str = "HAPTOP_RT_SHUTDOWN_PREFIX";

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

fn domain(test: &str) -> String {
    format!("hrt_{}_{}_", std::process::id(), test)
}

/// Child entry point: the `controller` contract (200 Hz) publishing a
/// VehicleState every cycle, until SIGTERM/SIGINT. Exits 0 after a clean
/// stop. Does nothing in a normal test run.
#[test]
fn child_service_entry() {
    if std::env::var(CHILD_ENV).as_deref() != Ok("service") {
        return;
    }
    // SAFETY: prctl(PR_SET_PDEATHSIG) has no memory-safety preconditions.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    shutdown::install().expect("install");
    let prefix = std::env::var(PREFIX_ENV).expect("prefix");
    let spec = &SERVICES[svc::CONTROLLER as usize];
    let node = open_node(spec.name, &prefix).expect("node");
    let mut pb = Pub::<VehicleState>::new(&node).expect("pub");
    let mut v = VehicleState::zeroed();
    let t0 = Instant::now();
    run_periodic(spec, &node, move |_now| {
        let _ = pb.publish(&mut v);
        if t0.elapsed() > Duration::from_secs(20) {
            shutdown::request_shutdown(); // never outlive a broken parent
        }
        CycleResult::OK
    })
    .expect("run_periodic");
    drop(node);
    println!("HAPTOP_CHILD_CLEAN_EXIT");
}

fn run_child_and_signal(test: &str, sig: libc::c_int) {
    let prefix = domain(test);
    let _guard = DomainGuard(prefix.clone());
    let child = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args([
            "--exact",
            "child_service_entry",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, "service")
        .env(PREFIX_ENV, &prefix)
        .env("HAPTOP_NO_RT", "1")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut child = ChildGuard(child);
    let node = open_node("observer", &prefix).expect("node");
    let mut state = Sub::<VehicleState>::new(&node).expect("sub");
    let mut health = Sub::<ServiceHealth>::new(&node).expect("health sub");
    let mut health_samples = Vec::new();
    let t0 = Instant::now();
    // watch the service for 0.7 s: its data at 200 Hz, its health at 5 Hz
    while t0.elapsed() < Duration::from_millis(700) {
        let _ = state.poll();
        if health.poll().expect("poll") {
            health_samples.push(*health.latest().expect("health"));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(
        state.received() > 50,
        "service did not run: {}",
        state.received()
    );
    assert!(
        health_samples.len() >= 2,
        "{} health samples in 0.7 s",
        health_samples.len()
    );
    let h = health_samples.last().expect("health");
    assert_eq!(h.service, svc::CONTROLLER);
    assert_eq!(h.pid, child.0.id());
    assert_eq!(
        h.rt_flags & ServiceHealth::RT_FIFO,
        0,
        "HAPTOP_NO_RT=1 honoured"
    );
    // achieved rate: the loop catches up to 20 cycles a stall skipped right
    // after it (ServiceLoop::cycle), so the rate stays near the nominal
    // 200 Hz unless one stall is longer than 100 ms (this shared host has
    // frozen a SCHED_OTHER process for that long several times in 0.7 s);
    // never above it, and never far below it (a broken timer would be)
    assert!(
        (100.0..=204.0).contains(&h.rate_hz),
        "rate {} Hz with {} misses in {} cycles",
        h.rate_hz,
        h.deadline_misses,
        h.cycles
    );
    assert!(h.rate_hz > 100.0, "rate {} Hz", h.rate_hz);
    assert!(
        h.cycles > 40 && h.wake_max_ns > 0 && h.cpu_time_ns > 0,
        "{h:?}"
    );
    assert!(h.wake_p50_ns <= h.wake_p99_ns && h.wake_p99_ns <= h.wake_p999_ns);
    assert!(h.wake_p999_ns <= h.wake_max_ns);
    assert!(health_samples.windows(2).all(|w| w[1].cycles > w[0].cycles));

    // the signal: a clean exit within 1 s
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.0.id() as i32, sig) }, 0);
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(1),
            "no exit 1 s after the signal"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(status.success(), "child exit status {status:?}");
    let mut out = String::new();
    use std::io::Read;
    child
        .0
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut out)
        .expect("read");
    assert!(out.contains("HAPTOP_CHILD_CLEAN_EXIT"), "{out}");
    // the child released its node itself: no dead node to clean up
    let c = census(&prefix).expect("census");
    assert_eq!(c.dead_nodes(), 0, "{c:?}");
    assert_eq!(c.alive_nodes(), 1, "only the observer: {c:?}");
    assert!(
        !c.nodes.iter().any(|n| n.name == "controller"),
        "controller node left: {c:?}"
    );
    drop((state, health));
    drop(node);
    // once the observer is gone too, iceoryx2 removed every service itself;
    // only the domain's persistent node counter segment remains
    let c = census(&prefix).expect("census");
    assert!(c.is_empty(), "{c:?}");
    let files = leftover_files(&prefix);
    assert!(
        files.len() == 1 && files[0].to_string_lossy().ends_with(".global_mgmt"),
        "{files:?}"
    );
    let r = remove_all_resources(&prefix).expect("cleanup");
    assert_eq!(r.global_segments_removed, 1);
    assert!(leftover_files(&prefix).is_empty());
}

#[test]
fn sigterm_stops_the_loop_and_releases_every_resource() {
    run_child_and_signal("sigterm", libc::SIGTERM);
}

#[test]
fn sigint_stops_the_loop_and_releases_every_resource() {
    run_child_and_signal("sigint", libc::SIGINT);
}

#[test]
fn our_handler_wins_over_iceoryx2s_lazy_one() {
    // (in-process; this binary's other tests run their services in children)
    shutdown::install().expect("install");
    assert!(shutdown::installed());
    // iceoryx2 installs its own SIGINT/SIGTERM handler lazily, e.g. the first
    // time a node with default signal handling waits (also when zeroing
    // shared memory on some platforms): provoke exactly that
    let prefix = domain("inproc");
    let _guard = DomainGuard(prefix.clone());
    let node = open_node("x", &prefix).expect("node");
    let _p = Pub::<VehicleState>::new(&node).expect("pub");
    let config = ipc_types::domain_config(&prefix).expect("config");
    let iox_node = iceoryx2::prelude::NodeBuilder::new()
        .config(&config)
        .create::<iceoryx2::prelude::ipc::Service>()
        .expect("iceoryx2 node with default signal handling");
    let _ = iox_node.wait(Duration::ZERO);
    assert!(!shutdown::shutdown_requested());
    // SAFETY: raise(2) delivers SIGINT to this thread; our handler only
    // stores an atomic.
    assert_eq!(unsafe { libc::raise(libc::SIGINT) }, 0);
    assert!(
        shutdown::shutdown_requested(),
        "SIGINT did not reach our handler"
    );
    assert_eq!(shutdown::last_signal(), libc::SIGINT);
    shutdown::clear_shutdown_request();
    assert_eq!(unsafe { libc::raise(libc::SIGTERM) }, 0);
    assert!(shutdown::shutdown_requested());
    assert_eq!(shutdown::last_signal(), libc::SIGTERM);
    shutdown::clear_shutdown_request();
}
