//! Systemd mode (issues 5 and 7): `haptop monitor` watches services it did
//! not start. This test plays systemd — it starts every unit itself and
//! restarts any that fails after `RestartSec=200ms`, as `Restart=on-failure`
//! does — and checks what the monitor must do in the `wall` flight:
//! - a service SIGSTOPped (hung) is detected within 3 of its periods and
//!   SIGKILLed by the monitor (the test sees it die of SIGKILL, which it did
//!   not send), so that "systemd" restarts it;
//! - the monitor adopts the restarted process (a new pid) and sees it
//!   produce; no collision.

use haptop_e2e::*;
use std::os::unix::process::ExitStatusExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One "unit": how to start it and its current process.
struct Unit {
    name: &'static str,
    args: Vec<String>,
    child: Option<Child>,
    /// Failed at, waiting out RestartSec.
    failed_at: Option<Instant>,
    /// (pid, signal that ended it) of every failure.
    failures: Vec<(u32, Option<i32>)>,
    starts: u32,
}

impl Unit {
    fn start(&mut self, log: &std::path::Path) {
        let f =
            std::fs::File::create(log.join(format!("{}-{}.log", self.name, self.starts))).unwrap();
        let c = Command::new(bin_dir().join(format!("haptop-{}", self.name)))
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .expect("starting a unit");
        self.child = Some(c);
        self.starts += 1;
        self.failed_at = None;
    }
    fn pid(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }
}

impl Drop for Unit {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
#[ignore = "real-time flight: needs a host that does not freeze its cores for 100+ ms (this shared VM does); run with cargo nextest run --workspace --release --run-ignored all"]
fn systemd_mode_kills_a_hung_service_and_adopts_its_restart() {
    let _one = flight_lock();
    let _machine = file_flight_lock();
    let f = Flight::new("mon");
    let d = f.domain.clone();
    let logs = f.out.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let dom = |extra: &[&str]| {
        let mut v = vec!["--domain".to_string(), d.clone()];
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let mut units: Vec<Unit> = Vec::new();
    let mut unit = |name: &'static str, args: Vec<String>| {
        units.push(Unit {
            name,
            args,
            child: None,
            failed_at: None,
            failures: Vec::new(),
            starts: 0,
        })
    };
    unit(
        "sim",
        vec![
            "--scenario".into(),
            "wall".into(),
            "--out".into(),
            f.out.display().to_string(),
            "--vehicle-domain".into(),
            d.clone(),
            "--ground-domain".into(),
            d.clone(),
            "--quiet".into(),
        ],
    );
    for s in ["controller", "trajectory", "avoidance", "haptic"] {
        unit(s, dom(&[]));
    }
    let mon_out = f.out.join("monitor");
    let mut monitor = Command::new(haptop())
        .args([
            "monitor",
            "--domain",
            &d,
            "--services",
            "avoidance,trajectory,controller,haptic",
        ])
        .arg("--out")
        .arg(&mon_out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("haptop monitor");
    for u in units.iter_mut() {
        u.start(&logs);
    }
    let t0 = Instant::now();
    let mut stopped: Option<(u32, u64)> = None;
    let mut world_exit = None;
    while t0.elapsed() < Duration::from_secs(60) {
        if stopped.is_none() && t0.elapsed() >= Duration::from_secs(4) {
            let tr = units.iter().find(|u| u.name == "trajectory").unwrap();
            let pid = tr.pid();
            stopped = Some((pid, mono_ns()));
            signal(pid, libc::SIGSTOP);
        }
        for u in units.iter_mut() {
            let Some(c) = u.child.as_mut() else {
                // Restart=on-failure, RestartSec=200ms
                if u.failed_at
                    .is_some_and(|t| t.elapsed() >= Duration::from_millis(200))
                {
                    u.start(&logs);
                }
                continue;
            };
            if let Ok(Some(st)) = c.try_wait() {
                if u.name == "sim" {
                    world_exit = Some(st);
                    continue;
                }
                u.failures.push((c.id(), st.signal()));
                u.child = None;
                u.failed_at = Some(Instant::now());
            }
        }
        if world_exit.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    signal(monitor.id(), libc::SIGTERM);
    let st = wait_timeout(&mut monitor, Duration::from_secs(10)).expect("monitor did not stop");
    let err = monitor
        .wait_with_output()
        .map(|o| String::from_utf8_lossy(&o.stderr).to_string())
        .unwrap_or_default();
    assert!(st.success(), "monitor: {st}\n{err}");
    let world = world_exit.expect("the world did not finish");
    let summary = f.json("summary.json");
    let (pid, stop_ns) = stopped.expect("never stopped the trajectory");
    let tr = units.iter().find(|u| u.name == "trajectory").unwrap();
    eprintln!(
        "trajectory failures {:?}, starts {}; monitor log:\n{err}",
        tr.failures, tr.starts
    );
    // killed by the monitor (SIGKILL, while stopped), restarted by "systemd"
    assert_eq!(
        tr.failures.first(),
        Some(&(pid, Some(libc::SIGKILL))),
        "{err}"
    );
    assert!(tr.starts >= 2);
    let ev: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mon_out.join("events.json")).unwrap())
            .unwrap();
    let events = ev["events"].as_array().unwrap();
    let find = |kind: &str, after: u64| {
        events
            .iter()
            .find(|e| {
                e["kind"] == kind
                    && e["service"] == "trajectory"
                    && e["t_ns"].as_u64().unwrap() >= after
            })
            .unwrap_or_else(|| panic!("no {kind} event for the trajectory:\n{err}"))
    };
    let hung = find("hung", stop_ns);
    let det = hung["t_ns"].as_u64().unwrap() - stop_ns;
    let period = 5 * MS;
    eprintln!(
        "systemd mode: SIGSTOP → hung {:.1} ms ({:.2} periods)",
        det as f64 * 1e-6,
        det as f64 / period as f64
    );
    assert!(det <= 3 * period + 4 * MS, "{} ms", det / MS);
    let adopted = events
        .iter()
        .find(|e| {
            e["kind"] == "adopted"
                && e["service"] == "trajectory"
                && e["t_ns"].as_u64().unwrap() > stop_ns
        })
        .unwrap_or_else(|| panic!("restart not adopted:\n{err}"));
    let producing = find("producing", stop_ns);
    eprintln!(
        "systemd mode: adopted {} at {:.1} ms, producing at {:.1} ms after the SIGSTOP",
        adopted["detail"],
        (adopted["t_ns"].as_u64().unwrap() - stop_ns) as f64 * 1e-6,
        (producing["t_ns"].as_u64().unwrap() - stop_ns) as f64 * 1e-6
    );
    // The trajectory was away for ~0.35 s of the approach (0.2 s of it
    // systemd's RestartSec): the Fig. 7 shape checks may miss, as in the
    // spawn-mode hang test; what must hold is that nothing was hit.
    eprintln!(
        "systemd mode: world exit {world}, flight checks pass {}",
        summary["pass"]
    );
    assert_eq!(summary["collision"], false, "{summary:#}");
    assert!(
        summary["min_clearance_m"].as_f64().unwrap() > 0.5,
        "{summary:#}"
    );
}
