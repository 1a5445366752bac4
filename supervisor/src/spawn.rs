//! Spawn mode (development and the simulated flight): the supervisor starts
//! every service as its own process, publishes the flight mode, collects each
//! service's health, and stops everything cleanly when the flight ends or on
//! SIGINT/SIGTERM, leaving no process and no iceoryx2 resource behind.
//!
//! Every 2 ms it runs the failsafe ([`failsafe`]) on what it observes — its
//! children's exits (reaped), each process's newest output, the joystick,
//! laser and vehicle streams — publishes the mode (`SupervisorState`, 50 Hz
//! and at once on every change, then notifies `SUPERVISOR_MODE_CHANGED` so
//! that the trajectory generator obeys at once), and carries out the actions: SIGKILL a hung
//! process, clean up dead iceoryx2 nodes and restart. Every event goes to
//! stderr (one line) and to `out/events.json` with its CLOCK_MONOTONIC time;
//! `out/supervisor_trace.csv` holds the vehicle position (with its
//! acquisition time) and the setpoint (with its mode) at each check. The
//! status/restart socket is described in `control.rs`.
//!
//! The scenario's `[[faults]]` (issue 17): the supervisor injects `kill`,
//! `stop` and `link_loss` on the world's scenario clock (`inject`), the
//! world injects its devices' faults; a fault this flight cannot inject is
//! refused before anything starts. After the flight every fault is
//! followed through the events and judged (`fault_checks`): `events.json`
//! gets each fault's course (`faults`) and its checks (`fault_checks`),
//! which also join the scenario's in `summary.json` (and its `pass`).

// The scenario's faults this supervisor injects; the judge of every
// injected fault is the simulator's (`sim::fault_checks`), shared with the
// world process and the in-process flight.
pub(crate) use sim::fault_checks;
mod inject;

pub use inject::{refuse as refuse_faults, Support as FaultSupport};

use crate::launch::{self, Proc};
use crate::reference::{self, Reference};
use anyhow::{bail, Context, Result};
use haptop_runtime::log::{error, info, warn};
use haptop_runtime::{now_ns, Pub, Sub};
use ipc_types::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What the supervisor flies.
pub struct SpawnArgs {
    pub scenario: String,
    pub out: PathBuf,
    pub bin_dir: PathBuf,
    pub vehicle_domain: String,
    pub ground_domain: String,
    pub quiet: bool,
    /// Take over the running services of a supervisor that died (their pids
    /// from `out/pids.json`) instead of starting them: `haptop sim` restarts
    /// its supervisor this way.
    pub adopt: bool,
    /// The WiFi link between the two domains (used when they differ).
    pub link: crate::linkup::LinkArgs,
    /// Run the flight recorder on the vehicle domain (`OUT/recording/`).
    pub record: bool,
}

/// How long the recorder may take to write its last chunk, summary and
/// index after SIGTERM.
const RECORDER_GRACE: Duration = Duration::from_secs(10);

/// The flight services, in start order (the world first: it publishes the
/// device and vehicle state the others wait for; the two ends of the link
/// before the haptic loop, which waits for the vehicle's state through it).
/// The link processes run only when the two sides are in different domains.
pub const FLIGHT_SERVICES: [&str; 7] = [
    "controller",
    "trajectory",
    "avoidance",
    "uav-link",
    "gs-link",
    "haptic",
    "laser",
];

/// Whether a flight service is one end of the WiFi link.
pub fn is_link(name: &str) -> bool {
    name == "gs-link" || name == "uav-link"
}

/// Grace period for SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(3);

/// One service's row of `health.json`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct HealthRow {
    pub pid: u32,
    pub rate_hz: f64,
    pub period_us: u64,
    pub cycles: u64,
    pub wake_p50_us: f64,
    pub wake_p99_us: f64,
    pub wake_p999_us: f64,
    pub wake_max_us: f64,
    pub run_p50_us: f64,
    pub run_max_us: f64,
    pub deadline_misses: u64,
    pub input_faults: u64,
    pub cpu_time_s: f64,
    /// CPU time over the flight's wall time: share of one core.
    pub cpu_share: f64,
    pub sched_fifo: bool,
    pub mlocked: bool,
    pub pinned: bool,
    pub exit: String,
    /// cyclictest's p99.9 at this loop's period and priority \[µs\] (0 = none).
    pub reference_p999_us: f64,
    /// wake_p999_us / reference_p999_us (0 = no reference).
    pub p999_vs_reference: f64,
}

/// `health.json`.
#[derive(Debug, Clone, Serialize)]
pub struct HealthReport {
    pub flight_wall_s: f64,
    pub services: BTreeMap<String, HealthRow>,
    /// The machine's own limit in the same run (cyclictest at each loop's
    /// priority and period), or why there is none.
    pub reference: Reference,
    /// Every vehicle service together, share of one core.
    pub vehicle_cpu_share: f64,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn row_from(h: &ServiceHealth, pid: u32, wall_s: f64) -> HealthRow {
    let name = SERVICES
        .get(h.service as usize)
        .map(|s| s.period_us)
        .unwrap_or(0);
    let cpu = h.cpu_time_ns as f64 * 1e-9;
    HealthRow {
        pid,
        rate_hz: h.rate_hz,
        period_us: name,
        cycles: h.cycles,
        wake_p50_us: us(h.wake_p50_ns),
        wake_p99_us: us(h.wake_p99_ns),
        wake_p999_us: us(h.wake_p999_ns),
        wake_max_us: us(h.wake_max_ns),
        run_p50_us: us(h.run_p50_ns),
        run_max_us: us(h.run_max_ns),
        deadline_misses: h.deadline_misses,
        input_faults: h.input_faults,
        cpu_time_s: cpu,
        cpu_share: if wall_s > 0.0 { cpu / wall_s } else { 0.0 },
        sched_fifo: h.rt_flags & ServiceHealth::RT_FIFO != 0,
        mlocked: h.rt_flags & ServiceHealth::RT_MLOCK != 0,
        pinned: h.rt_flags & ServiceHealth::RT_PINNED != 0,
        exit: String::new(),
        reference_p999_us: 0.0,
        p999_vs_reference: 0.0,
    }
}

/// Refuses to start over a flight that is still running in the same
/// domains, and removes what a crashed earlier run left behind.
fn claim_domains(domains: &[&str]) -> Result<()> {
    for d in domains {
        let c = haptop_runtime::census(d).map_err(|e| anyhow::anyhow!("{e}"))?;
        if c.alive_nodes() > 0 {
            bail!(
                "another haptop flight is running in iceoryx2 domain {d:?} ({} live nodes); stop it first",
                c.alive_nodes()
            );
        }
        haptop_runtime::remove_all_resources(d).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

fn domain_args(a: &SpawnArgs, side: Side) -> Vec<String> {
    let d = match side {
        Side::Ground => &a.ground_domain,
        _ => &a.vehicle_domain,
    };
    vec!["--domain".into(), d.clone()]
}

/// Flies the scenario with every service as its own process. Returns the
/// world's exit code (0 = the flight's checks passed).
pub fn run(a: &SpawnArgs) -> Result<i32> {
    haptop_runtime::log::init("haptop-supervisor");
    let domains: Vec<&str> = if a.vehicle_domain == a.ground_domain {
        vec![&a.vehicle_domain]
    } else {
        vec![&a.vehicle_domain, &a.ground_domain]
    };
    if !a.adopt {
        claim_domains(&domains)?;
    }
    std::fs::create_dir_all(a.out.join("logs"))
        .with_context(|| format!("creating {}", a.out.display()))?;
    launch::interrupt::install();

    let result = fly(a);
    // Whatever happened, leave nothing behind.
    for d in &domains {
        if let Err(e) = haptop_runtime::remove_all_resources(d) {
            warn!("haptop: warning: cleaning iceoryx2 domain {d:?}: {e}");
        }
    }
    result
}

/// Newest `t_ns` of the samples a subscriber received this check.
pub(crate) fn newest<T: TopicOf + Default>(sub: &mut Sub<T>) -> Option<u64> {
    let mut t: Option<u64> = None;
    let _ = sub.poll_each(|s| {
        let ts = s.t_ns();
        t = Some(t.map_or(ts, |o: u64| o.max(ts)));
    });
    t
}

pub(crate) use failsafe::record::{record, EventRecord};

pub(crate) fn log_event(r: &EventRecord) {
    let mut line = format!("haptop: supervisor t={:.3}s {}", r.t_s, r.kind);
    if !r.service.is_empty() {
        line += &format!(" {}", r.service);
    }
    if !r.mode.is_empty() {
        line += &format!(" → {} (faults {})", r.mode, r.faults);
    }
    if r.duration_ns > 0 {
        line += &format!(" {:.1} ms", r.duration_ns as f64 * 1e-6);
    }
    if !r.fault_kind.is_empty() {
        line += &format!(
            " [{} of {} at {}]",
            r.fault_kind, r.fault_target, r.fault_at
        );
    }
    if !r.detail.is_empty() {
        line += &format!(" ({})", r.detail);
    }
    // Journal fields: `journalctl SUPERVISOR_EVENT=hung SERVICE=avoidance`.
    let (kind, service, mode) = (r.kind.as_str(), r.service.as_str(), r.mode.as_str());
    match kind {
        "intensity-exceeded" | "spawn-failed" | "start-timeout" | "fault-not-injected" => {
            error!(supervisor_event = kind, service, mode, "{line}")
        }
        "exited" | "hung" | "stall" => warn!(supervisor_event = kind, service, mode, "{line}"),
        "mode" if mode != "normal" => warn!(supervisor_event = kind, service, mode, "{line}"),
        _ => info!(supervisor_event = kind, service, mode, "{line}"),
    }
}

/// A process slot: how to (re)start it and its current child.
struct Slot {
    idx: usize,
    args: Vec<String>,
    log: Option<PathBuf>,
    domain: String,
    proc: Proc,
    running: bool,
    restarts: u32,
    last_fault: String,
    /// An operator restart in progress: the new instance, started next to
    /// the running one, and when \[CLOCK_MONOTONIC ns\].
    successor: Option<(Proc, u64)>,
}

/// How long a successor may take to publish its first health sample before
/// the operator restart falls back to kill-and-restart \[ns\].
const HANDOVER_TIMEOUT_NS: u64 = 3_000_000_000;

/// A predecessor told to stop after a handover: SIGTERM, SIGKILL after
/// [`STOP_GRACE`], reaped by the check loop.
struct Retiring {
    proc: Proc,
    since: Instant,
    killed: bool,
}

fn fly(a: &SpawnArgs) -> Result<i32> {
    let e = |e: haptop_runtime::ipc::Error| anyhow::anyhow!("{e}");
    let split = a.ground_domain != a.vehicle_domain;
    // The scenario's faults: refused before anything starts when this flight
    // cannot inject them (the front refuses them too, earlier).
    let scenario =
        sim::scenario::Scenario::load(&a.scenario).map_err(|e| anyhow::anyhow!("{e}"))?;
    inject::refuse(
        &scenario,
        FaultSupport {
            link: split,
            laser_driver: !crate::devices::service_args("laser", &a.out).is_empty(),
        },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    if !a.adopt {
        // the world announces its clock anew; a stale one must not pass
        for f in [inject::CLOCK_FILE, inject::WORLD_FAULTS_FILE] {
            let _ = std::fs::remove_file(a.out.join(f));
        }
    }
    let vnode = haptop_runtime::open_node("supervisor", &a.vehicle_domain).map_err(e)?;
    let gnode = haptop_runtime::open_node("supervisor", &a.ground_domain).map_err(e)?;
    let mut state_pub = Pub::<SupervisorState>::new(&vnode).map_err(e)?;
    // Wakes the trajectory generator on a mode change (safe hover at once,
    // not at its next deadline); without it the mode still arrives there
    // within one 5 ms period.
    let mut mode_changed =
        haptop_runtime::WakeNotifier::or_warn(&vnode, &SUPERVISOR_MODE_CHANGED, "haptop");
    let mut vhealth = Sub::<ServiceHealth>::new(&vnode).map_err(e)?;
    let mut ghealth = if split {
        Some(Sub::<ServiceHealth>::new(&gnode).map_err(e)?)
    } else {
        None
    };
    // The streams the failsafe watches: the joystick as the vehicle sees it,
    // the laser, the vehicle state, and each process's output.
    let mut joy_v = Sub::<JoystickSetpoint>::new(&vnode).map_err(e)?;
    let mut joy_g = if split {
        Some(Sub::<JoystickSetpoint>::new(&gnode).map_err(e)?)
    } else {
        None
    };
    let mut laser_sub = Sub::<LaserScan>::new(&vnode).map_err(e)?;
    let mut vehicle_sub = Sub::<VehicleState>::new(&vnode).map_err(e)?;
    let mut avoid_sub = Sub::<ObstacleVelocity>::new(&vnode).map_err(e)?;
    let mut traj_sub = Sub::<TrajectorySetpoint>::new(&vnode).map_err(e)?;
    let mut ctrl_sub = Sub::<AttitudeCommand>::new(&vnode).map_err(e)?;
    // The world's own 1 kHz stream (the haptic device it emulates): proof
    // that its CPU runs, for telling a frozen core from a hung process.
    let mut world_device_sub = Sub::<DeviceState>::new(&gnode).map_err(e)?;
    // The link's health, each side in its own domain.
    let mut vlink_sub = Sub::<LinkState>::new(&vnode).map_err(e)?;
    let mut glink_sub = if split {
        Some(Sub::<LinkState>::new(&gnode).map_err(e)?)
    } else {
        None
    };
    let mut last_link: [Option<LinkState>; 2] = [None, None];
    // A `link_loss` cuts the link at the netem proxy between its two ends.
    let mut link_plan = if split {
        Some(crate::linkup::Plan::start(
            &a.link,
            &a.out,
            a.adopt,
            inject::Plan::needs_proxy(&scenario),
        )?)
    } else {
        None
    };

    let t0 = now_ns();
    // Adopting: the flight's mode is what the trajectory obeys now (its
    // setpoints carry it; they come every 5 ms). Nothing heard → safe hover.
    let adopt_mode = if a.adopt {
        let end = Instant::now() + Duration::from_millis(50);
        let mut mode = None;
        while mode.is_none() && Instant::now() < end {
            let _ = traj_sub.poll_each(|sp| mode = Some(Mode::from_u8(sp.mode)));
            std::thread::sleep(Duration::from_millis(1));
        }
        Some(mode.unwrap_or(Mode::SafeHover))
    } else {
        None
    };
    let mut state = SupervisorState {
        mode: adopt_mode.unwrap_or(Mode::Startup) as u8,
        mode_since_ns: t0,
        ..SupervisorState::zeroed()
    };
    let _ = state_pub.publish(&mut state);
    let adopted_ns = now_ns();
    let previous_pids: BTreeMap<String, u32> = if a.adopt {
        std::fs::read_to_string(a.out.join("pids.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    } else {
        BTreeMap::new()
    };
    // Adopt the live process of a service, else start it.
    let mut adoption: Vec<String> = Vec::new();
    let mut obtain = |name: &str, args: &[String], log: Option<&Path>| -> Result<Proc> {
        if a.adopt {
            if let Some(p) = previous_pids
                .get(name)
                .and_then(|pid| Proc::adopt(name, *pid))
            {
                adoption.push(format!("{name} pid {} adopted", p.pid()));
                return Ok(p);
            }
            if name == "sim" {
                bail!("the world process is gone: the flight is over");
            }
            let p = launch::spawn(&a.bin_dir, name, args, log)?;
            adoption.push(format!("{name} was gone: started as pid {}", p.pid()));
            return Ok(p);
        }
        launch::spawn(&a.bin_dir, name, args, log)
    };

    let logs = a.out.join("logs");
    let world_args = {
        let mut v = vec![
            "--scenario".to_string(),
            a.scenario.clone(),
            "--out".into(),
            a.out.display().to_string(),
            "--vehicle-domain".into(),
            a.vehicle_domain.clone(),
            "--ground-domain".into(),
            a.ground_domain.clone(),
        ];
        if a.quiet {
            v.push("--quiet".into());
        }
        v.extend(crate::devices::world_args(&a.out));
        v
    };
    let started = Instant::now();
    let mut slots: Vec<Slot> = Vec::new();
    let mut spawn_all = |slots: &mut Vec<Slot>| -> Result<()> {
        slots.push(Slot {
            idx: svc::SIM as usize,
            proc: obtain("sim", &world_args, None)?,
            args: world_args.clone(),
            log: None,
            domain: a.vehicle_domain.clone(),
            running: true,
            restarts: 0,
            last_fault: String::new(),
            successor: None,
        });
        for name in FLIGHT_SERVICES {
            let Some((idx, spec)) = service_by_name(name) else {
                continue;
            };
            let dev = crate::devices::service_args(name, &a.out);
            if name == "laser" && dev.is_empty() {
                // No serial device: the world hands its scans over directly.
                continue;
            }
            let mut args = domain_args(a, spec.side);
            if is_link(name) {
                match link_plan.as_ref() {
                    Some(p) => args.extend(p.service_args(name)),
                    None => continue, // one domain: no link
                }
            }
            args.extend(dev);
            let log = logs.join(format!("{name}.log"));
            slots.push(Slot {
                idx: idx as usize,
                proc: obtain(name, &args, Some(&log))?,
                args,
                log: Some(log),
                domain: match spec.side {
                    Side::Ground => a.ground_domain.clone(),
                    _ => a.vehicle_domain.clone(),
                },
                running: true,
                restarts: 0,
                last_fault: String::new(),
                successor: None,
            });
        }
        Ok(())
    };
    if let Err(err) = spawn_all(&mut slots) {
        let mut procs: Vec<Proc> = slots.into_iter().map(|s| s.proc).collect();
        launch::stop_all(&mut procs, STOP_GRACE);
        return Err(err);
    }
    let mut pids: BTreeMap<String, u32> = slots
        .iter()
        .map(|s| (SERVICES[s.idx].name.to_string(), s.proc.pid()))
        .collect();
    // The impairment proxy is not a flight service, but tests signal it.
    if let Some(pid) = link_plan.as_ref().and_then(|p| p.netem_pid()) {
        pids.insert("netem".into(), pid);
    }
    // The flight recorder (`--record`): not a flight service either (not
    // supervised, not restarted); it is stopped with the flight. An adopted
    // flight keeps the recorder its first supervisor started.
    let mut recorder: Option<Proc> = None;
    if a.record {
        let old = std::fs::read_to_string(a.out.join("pids.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<BTreeMap<String, u32>>(&t).ok())
            .and_then(|m| m.get("recorder").copied());
        recorder = match (a.adopt, old) {
            (true, Some(pid)) => Proc::adopt("recorder", pid),
            _ => {
                let dir = a.out.join("recording");
                let _ = std::fs::remove_dir_all(&dir);
                let args: Vec<String> = vec![
                    "--domain".into(),
                    a.vehicle_domain.clone(),
                    "--out".into(),
                    dir.display().to_string(),
                    "--quiet".into(),
                    "--meta".into(),
                    format!("scenario={}", a.scenario),
                ];
                let log = a.out.join("logs").join("recorder.log");
                Some(launch::spawn(&a.bin_dir, "recorder", &args, Some(&log))?)
            }
        };
        if let Some(r) = &recorder {
            pids.insert("recorder".into(), r.pid());
        }
    }
    let write_pids = |pids: &BTreeMap<String, u32>| -> Result<()> {
        std::fs::write(
            a.out.join("pids.json"),
            serde_json::to_string_pretty(pids)? + "\n",
        )?;
        Ok(())
    };
    write_pids(&pids)?;

    let mut managed = [false; failsafe::N];
    for s in &slots {
        managed[s.idx] = true;
    }
    let restartable: Vec<&str> = slots
        .iter()
        .filter(|s| s.idx != svc::SIM as usize)
        .map(|s| SERVICES[s.idx].name)
        .collect();
    // The operator's channel; a flight still flies without it.
    let server = match crate::control::Server::start(
        &crate::control::socket_path(&a.vehicle_domain),
        &restartable,
    ) {
        Ok(s) => {
            if !a.quiet {
                info!(
                    "haptop: supervisor answers `haptop status`/`haptop restart` on {}",
                    s.path().display()
                );
            }
            Some(s)
        }
        Err(err) => {
            warn!("haptop: warning: no status/restart socket: {err:#}");
            None
        }
    };
    let limits = failsafe::Limits {
        // The laser stream is there whether the world hands it over or the
        // driver reads the (emulated) sensor.
        laser_expected: true,
        ..failsafe::Limits::default()
    };
    let mut fs = match adopt_mode {
        Some(m) => failsafe::Failsafe::adopt(t0, limits, managed, m),
        None => failsafe::Failsafe::new(t0, limits, managed),
    };

    // The machine's reference, in the same run, for the flight's length.
    let duration_s = scenario.duration_s;
    let mut cyclic = reference::start(duration_s + 5.0);
    // The scenario's process and link faults, on the world's clock; a
    // supervisor that takes a flight over leaves the earlier ones alone.
    let mut faults = inject::Plan::new(&scenario, &a.out, if a.adopt { adopted_ns } else { 0 });
    let netem_pid = link_plan
        .as_ref()
        .and_then(|p| p.netem_pid())
        .or_else(|| previous_pids.get("netem").copied());
    let mut views: Vec<(String, u32, bool)> = Vec::with_capacity(slots.len());

    let mut last: BTreeMap<u32, ServiceHealth> = BTreeMap::new();
    let mut exits: BTreeMap<String, String> = BTreeMap::new();
    let mut events: Vec<failsafe::Event> = Vec::with_capacity(64);
    let mut records: Vec<EventRecord> = Vec::new();
    if let Some(m) = adopt_mode {
        let r = EventRecord {
            mode: m.as_str().into(),
            duration_ns: adopted_ns.saturating_sub(t0),
            detail: adoption.join("; "),
            ..EventRecord::at(adopted_ns, t0, "", "adopted")
        };
        log_event(&r);
        records.push(r);
    }
    let mut trace: Vec<TraceRow> = Vec::with_capacity(((duration_s + 10.0) * 500.0) as usize);
    let mut last_output: [Option<u64>; failsafe::N] = [None; failsafe::N];
    let mut last_vehicle: Option<VehicleState> = None;
    let mut last_x_d = [f64::NAN; 3];
    // the mode of the setpoints, and the t_ns of the first one with it
    let mut sp_mode = (Mode::Startup as u8, 0u64);
    let mut world_code: Option<i32> = None;
    let mut interrupted = false;
    let period = Duration::from_nanos(ipc_types::contract::limits::CHECK_PERIOD_NS);
    let mut next = Instant::now();
    let mut tick: u64 = 0;
    let mut retiring: Vec<Retiring> = Vec::new();
    let mut world_ending = false;
    // (service, pid) of the health samples of this check: a successor is
    // producing once its own health sample arrives
    let mut health_pids: Vec<(u32, u32)> = Vec::with_capacity(64);
    loop {
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > period * 4 {
            next = now; // stalled: no burst of catch-up checks
        }
        tick += 1;
        health_pids.clear();
        let mut world_health_t: Option<u64> = None;
        let _ = vhealth.poll_each(|h| {
            last.insert(h.service, *h);
            health_pids.push((h.service, h.pid));
            if h.service == svc::SIM {
                world_health_t = Some(h.t_ns);
            }
        });
        if let Some(g) = ghealth.as_mut() {
            let _ = g.poll_each(|h| {
                last.insert(h.service, *h);
                health_pids.push((h.service, h.pid));
            });
        }
        let now_t = now_ns();
        let mut obs = failsafe::Obs {
            now_ns: now_t,
            ..Default::default()
        };
        // Joystick: the newest few samples, oldest first.
        let mut joys: [Option<failsafe::Joy>; 4] = [None; 4];
        let mut joy_newest: Option<u64> = None;
        let _ = joy_v.poll_each(|j| {
            joys.rotate_left(1);
            joys[3] = Some(failsafe::Joy {
                t_ns: j.t_ns,
                device_ok: j.device_ok != 0,
                in_sphere: j.in_sphere != 0,
                plausible: haptop_runtime::checks::joystick_setpoint_ok(j),
            });
            joy_newest = Some(joy_newest.map_or(j.t_ns, |o| o.max(j.t_ns)));
        });
        obs.joy = joys;
        obs.laser_t_ns = newest(&mut laser_sub);
        let _ = vehicle_sub.poll_each(|v| {
            if last_vehicle.is_none_or(|l| v.t_ns >= l.t_ns) {
                last_vehicle = Some(*v);
            }
        });
        obs.vehicle_t_ns = last_vehicle.map(|v| v.t_ns);
        let mut link_newest = |sub: &mut Sub<LinkState>, side: usize| {
            let mut t: Option<u64> = None;
            let _ = sub.poll_each(|l| {
                if t.is_none_or(|o| l.t_ns >= o) {
                    t = Some(l.t_ns);
                    last_link[side] = Some(*l);
                }
            });
            t
        };
        let uav_link_t = link_newest(&mut vlink_sub, 1);
        let gs_link_t = glink_sub.as_mut().and_then(|g| link_newest(g, 0));
        if split {
            obs.link_peer_ok = last_link[1].map(|l| l.peer_ok != 0);
        }
        let outputs: [(u32, Option<u64>); failsafe::N] = [
            (
                svc::HAPTIC,
                match joy_g.as_mut() {
                    Some(g) => newest(g),
                    None => joy_newest,
                },
            ),
            // The laser driver is alive while its loop publishes health; its
            // scans stopping is a laser fault (LASER_STALE, safe hover), not a
            // hung process: killing the driver would stop its own recovery.
            (
                svc::LASER,
                last.get(&svc::LASER).map(|h| h.t_ns).filter(|t| *t > 0),
            ),
            (svc::AVOIDANCE, newest(&mut avoid_sub)),
            (svc::TRAJECTORY, {
                let mut t: Option<u64> = None;
                let _ = traj_sub.poll_each(|sp| {
                    if t.is_none_or(|o| sp.t_ns >= o) {
                        t = Some(sp.t_ns);
                        last_x_d = sp.x_d_m;
                    }
                    if sp.mode != sp_mode.0 {
                        sp_mode = (sp.mode, sp.t_ns);
                    }
                });
                t
            }),
            (svc::CONTROLLER, newest(&mut ctrl_sub)),
            (svc::SIM, obs.vehicle_t_ns),
            (svc::GS_LINK, gs_link_t),
            (svc::UAV_LINK, uav_link_t),
        ];
        // the world's device stream, and its health (which goes on while a
        // `joystick_unplug` silences the device)
        obs.procs[svc::SIM as usize].alive_t_ns =
            match (newest(&mut world_device_sub), world_health_t) {
                (Some(d), Some(h)) => Some(d.max(h)),
                (d, h) => d.or(h),
            };
        for (i, t) in outputs {
            obs.procs[i as usize].output_t_ns = t;
            if t.is_some() {
                last_output[i as usize] = t;
            }
        }
        // Exits (reap).
        for s in slots.iter_mut() {
            if s.running {
                if let Some(st) = launch::try_reap(&mut s.proc) {
                    s.running = false;
                    let name = SERVICES[s.idx].name;
                    exits.insert(name.to_string(), st.to_string());
                    s.last_fault = format!("exit: {st}");
                    if s.idx == svc::SIM as usize {
                        world_code = Some(if s.proc.is_adopted() {
                            // its status went to its parent: judge by its summary
                            let pass = std::fs::read_to_string(a.out.join("summary.json"))
                                .ok()
                                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                                .is_some_and(|v| v["pass"] == true);
                            i32::from(!pass)
                        } else {
                            st.code().unwrap_or(2)
                        });
                    } else if world_code.is_none() {
                        warn!(
                            "haptop: service {name} (pid {}) exited ({st}); see {}",
                            s.proc.pid(),
                            s.log
                                .as_ref()
                                .map(|l| l.display().to_string())
                                .unwrap_or_default()
                        );
                    }
                }
            }
            obs.procs[s.idx].running = s.running;
        }
        if world_code.is_some() {
            break;
        }
        if let Some(srv) = server.as_ref() {
            for name in srv.take_restart_requests() {
                let Some((i, _)) = service_by_name(&name) else {
                    continue;
                };
                // Make before break: a running service gets its successor
                // next to it (every topic allows a second publisher) and is
                // stopped only once the successor produces, so its consumers
                // never see a gap. A service that is down is restarted by
                // the failsafe as usual.
                match slots.iter_mut().find(|s| s.idx == i as usize) {
                    Some(s) if s.running && s.successor.is_none() => {
                        let mut r = EventRecord {
                            detail: format!("operator; pid {} keeps running", s.proc.pid()),
                            ..EventRecord::at(now_t, t0, &name, "restart-requested")
                        };
                        log_event(&r);
                        records.push(r.clone());
                        match launch::spawn(&a.bin_dir, &name, &s.args, s.log.as_deref()) {
                            Ok(p) => {
                                r.kind = "successor-started".into();
                                r.detail = format!("pid {}", p.pid());
                                log_event(&r);
                                records.push(r);
                                s.successor = Some((p, now_t));
                            }
                            Err(err) => {
                                r.kind = "handover-failed".into();
                                r.detail = format!("{err:#}; kill and restart instead");
                                log_event(&r);
                                records.push(r);
                                obs.procs[i as usize].restart_requested = true;
                            }
                        }
                    }
                    Some(s) if s.successor.is_some() => {} // already under way
                    _ => obs.procs[i as usize].restart_requested = true,
                }
            }
        }
        // Successors: producing → hand over; dead or too slow → fall back.
        for s in slots.iter_mut() {
            let Some((succ, since)) = s.successor.as_mut() else {
                continue;
            };
            let name = SERVICES[s.idx].name;
            let pid = succ.pid();
            let base = EventRecord::at(now_t, t0, name, "");
            let produced = health_pids
                .iter()
                .any(|&(svc_i, p)| svc_i as usize == s.idx && p == pid);
            let exited = launch::try_reap(succ);
            if produced && exited.is_none() && s.running {
                let r = EventRecord {
                    kind: "handover".into(),
                    duration_ns: now_t.saturating_sub(*since),
                    detail: format!("pid {} → pid {pid}", s.proc.pid()),
                    ..base
                };
                log_event(&r);
                records.push(r);
                let Some((succ, _)) = s.successor.take() else {
                    continue;
                };
                let old = std::mem::replace(&mut s.proc, succ);
                launch::signal(old.pid(), libc::SIGTERM);
                retiring.push(Retiring {
                    proc: old,
                    since: Instant::now(),
                    killed: false,
                });
                s.restarts += 1;
                pids.insert(name.to_string(), pid);
                let _ = write_pids(&pids);
            } else if exited.is_some() || now_t.saturating_sub(*since) > HANDOVER_TIMEOUT_NS {
                let r = EventRecord {
                    kind: "handover-failed".into(),
                    detail: match exited {
                        Some(st) => format!("successor pid {pid} exited ({st})"),
                        None => format!("successor pid {pid} produced nothing in 3 s"),
                    },
                    ..base
                };
                log_event(&r);
                records.push(r);
                let Some((mut succ, _)) = s.successor.take() else {
                    continue;
                };
                if exited.is_none() {
                    launch::signal(pid, libc::SIGKILL);
                    let _ = succ.wait();
                }
                // the running instance stays; its own faults are handled as usual
            }
        }
        retiring.retain_mut(|r| {
            if launch::try_reap(&mut r.proc).is_some() {
                return false;
            }
            if !r.killed && r.since.elapsed() > STOP_GRACE {
                launch::signal(r.proc.pid(), libc::SIGKILL);
                r.killed = true;
            }
            true
        });

        // The world announced the end of its scenario: from here on the
        // devices it emulates go silent on purpose; wait for its exit
        // without judging anything.
        if !world_ending
            && last
                .get(&svc::SIM)
                .is_some_and(|h| h.rt_flags & ServiceHealth::STOPPING != 0)
        {
            world_ending = true;
            let r = EventRecord::at(now_t, t0, "sim", "world-ending");
            log_event(&r);
            records.push(r);
        }
        if world_ending {
            if launch::interrupt::requested() {
                interrupted = true;
                break;
            }
            continue;
        }
        events.clear();
        let v = fs.step(&obs, &mut events);
        let new_mode = state.mode != v.mode as u8;
        let changed = new_mode || state.alarm != v.alarm as u8;
        state.mode = v.mode as u8;
        state.alarm = v.alarm as u8;
        state.faults = v.faults;
        state.safe_hover_events = fs.safe_hover_events();
        state.mode_since_ns = fs.mode_since_ns();
        // 50 Hz, and at once on every change.
        if changed || tick.is_multiple_of(10) {
            let _ = state_pub.publish(&mut state);
        }
        if let Some(n) = mode_changed.as_mut() {
            if new_mode {
                n.notify();
            } else {
                // a (re)started trajectory generator is connected here,
                // not in the notification that has to wake it
                n.update_connections();
            }
        }
        for ev in &events {
            let mut r = record(ev, t0);
            if r.kind == "mode" {
                r.published_ns = state.t_ns;
            }
            if let Some(i) = ev.service {
                if matches!(
                    ev.kind,
                    failsafe::EventKind::Hung { .. }
                        | failsafe::EventKind::StartTimeout
                        | failsafe::EventKind::IntensityExceeded { .. }
                ) {
                    if let Some(s) = slots.iter_mut().find(|s| s.idx == i) {
                        s.last_fault = r.kind.clone();
                    }
                }
            }
            log_event(&r);
            records.push(r);
        }
        for s in slots.iter_mut() {
            match v.actions[s.idx] {
                failsafe::Action::None => {}
                failsafe::Action::Kill => {
                    if s.running {
                        launch::signal(s.proc.pid(), libc::SIGKILL);
                    }
                }
                failsafe::Action::Restart => {
                    let name = SERVICES[s.idx].name;
                    // The dead process's iceoryx2 resources, so the new one
                    // can attach (its node creation would do it too).
                    if let Err(err) = haptop_runtime::cleanup_dead_nodes(&s.domain) {
                        warn!("haptop: warning: cleaning dead nodes of {name}: {err}");
                    }
                    match launch::spawn(&a.bin_dir, name, &s.args, s.log.as_deref()) {
                        Ok(p) => {
                            s.proc = p;
                            s.running = true;
                            s.restarts += 1;
                            pids.insert(name.to_string(), s.proc.pid());
                            let _ = write_pids(&pids);
                            info!("haptop: restarted {name} as pid {}", s.proc.pid());
                        }
                        Err(err) => {
                            // Seen as an exit at the next check: backoff, intensity.
                            error!("haptop: restarting {name} failed: {err:#}");
                            let r = EventRecord {
                                kind: "spawn-failed".into(),
                                service: name.into(),
                                detail: format!("{err:#}"),
                                ..record(
                                    &failsafe::Event {
                                        t_ns: now_t,
                                        service: Some(s.idx),
                                        kind: failsafe::EventKind::StartTimeout,
                                    },
                                    t0,
                                )
                            };
                            records.push(r);
                        }
                    }
                }
            }
        }
        if faults.due(now_t) {
            views.clear();
            views.extend(
                slots
                    .iter()
                    .map(|s| (SERVICES[s.idx].name.to_string(), s.proc.pid(), s.running)),
            );
            let procs: Vec<inject::ProcView> = views
                .iter()
                .map(|(n, pid, running)| inject::ProcView {
                    name: n,
                    pid: *pid,
                    running: *running,
                })
                .collect();
            let n = records.len();
            faults.step(now_ns(), &procs, netem_pid, t0, &mut records);
            for r in &records[n..] {
                log_event(r);
            }
        }
        if let Some(vs) = last_vehicle {
            if trace.len() < trace.capacity() {
                trace.push(TraceRow {
                    t_ns: now_t,
                    x_t_ns: vs.t_ns,
                    x_m: vs.x_m,
                    x_d_m: last_x_d,
                    sp_mode: sp_mode.0,
                    sp_mode_since_ns: sp_mode.1,
                    mode: state.mode,
                });
            }
        }
        if tick.is_multiple_of(50) {
            if let Some(srv) = server.as_ref() {
                let mut report = status_report(&slots, &fs, &state, &last, &last_output, now_t, t0);
                report.links = last_link
                    .iter()
                    .flatten()
                    .map(|l| crate::control::status::LinkRow::of(l, now_t))
                    .collect();
                srv.set_status(&report);
            }
        }
        if launch::interrupt::requested() {
            interrupted = true;
            info!("haptop: interrupted; stopping every service");
            break;
        }
    }
    drop(server);
    // A process stopped past the end gets its SIGCONT (so that it can stop);
    // a fault never due is recorded as such.
    {
        let views: Vec<(String, u32, bool)> = slots
            .iter()
            .map(|s| (SERVICES[s.idx].name.to_string(), s.proc.pid(), s.running))
            .collect();
        let procs: Vec<inject::ProcView> = views
            .iter()
            .map(|(n, pid, running)| inject::ProcView {
                name: n,
                pid: *pid,
                running: *running,
            })
            .collect();
        let n = records.len();
        faults.finish(&procs, netem_pid, t0, &mut records);
        for r in &records[n..] {
            log_event(r);
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    // Last health samples before the services stop.
    let _ = vhealth.poll_each(|h| {
        last.insert(h.service, *h);
    });
    if let Some(g) = ghealth.as_mut() {
        let _ = g.poll_each(|h| {
            last.insert(h.service, *h);
        });
    }
    let cpu: BTreeMap<String, Option<u64>> = slots
        .iter()
        .map(|s| {
            (
                SERVICES[s.idx].name.to_string(),
                launch::proc_cpu_time_ns(s.proc.pid()),
            )
        })
        .collect();
    let restarts: BTreeMap<String, u32> = slots
        .iter()
        .map(|s| (SERVICES[s.idx].name.to_string(), s.restarts))
        .collect();
    let mut procs: Vec<Proc> = Vec::with_capacity(slots.len() + retiring.len());
    for s in slots {
        procs.push(s.proc);
        if let Some((p, _)) = s.successor {
            procs.push(p);
        }
    }
    // a predecessor still retiring: reaped here, its status is not the service's
    let mut old: Vec<Proc> = retiring.into_iter().map(|r| r.proc).collect();
    let _ = launch::stop_all(&mut old, STOP_GRACE);
    // the last instance's status (a restarted service's crash is in the
    // events); a reaped process gives its status again
    for (name, st) in launch::stop_all(&mut procs, STOP_GRACE) {
        exits.insert(
            name,
            st.map(|s| s.to_string())
                .unwrap_or_else(|| "unknown".into()),
        );
    }
    // an adopted flight's reference started late: stop it with the flight
    let reference = reference::finish(&mut cyclic, interrupted || a.adopt);
    write_health(&a.out, &last, &pids, &exits, &cpu, wall_s, reference)?;
    // The faults: the world's injections join the supervisor's, each is
    // followed through the events and judged; the checks join the
    // scenario's in summary.json.
    let judged = judge_faults(&a.out, &scenario, &faults, &mut records, t0);
    write_events_with(
        &a.out,
        &records,
        &restarts,
        fs.safe_hover_events(),
        fs.alarm(),
        t0,
        judged.as_ref().map(|j| j.json.clone()),
    )?;
    let faults_failed = judged.as_ref().is_some_and(|j| !j.pass);
    write_trace(&a.out, &trace)?;
    if let Some(mut p) = link_plan.take() {
        p.stop();
        write_link(&a.out, &last_link)?;
    }
    if let Some(r) = recorder.take() {
        // SIGTERM: the recorder writes its last chunk and its index.
        let st = launch::stop_all(&mut [r], RECORDER_GRACE);
        if !st.iter().all(|(_, s)| s.is_some_and(|s| s.success())) {
            warn!("haptop: the recorder did not finish cleanly ({st:?}); see logs/recorder.log");
        }
    }
    if interrupted {
        return Ok(130);
    }
    Ok(match world_code {
        // the scenario's checks passed, a fault's did not
        Some(0) if faults_failed => 1,
        Some(c) => c,
        None => 2,
    })
}

/// The outcome of the flight's faults.
struct Judged {
    /// `events.json`'s `faults` (each course) and `fault_checks`.
    json: serde_json::Value,
    /// Every fault check passed.
    pass: bool,
}

/// Follows each fault of the flight through the events and judges it
/// ([`fault_checks`]): the world's injections (`world_faults.json`, with
/// the figures of every fault's window of the recorded rows) are added to
/// `records` as events; the checks are appended to `summary.json`'s, and
/// its `pass` is theirs too. None when the scenario has no faults.
fn judge_faults(
    out: &Path,
    scenario: &sim::scenario::Scenario,
    plan: &inject::Plan,
    records: &mut Vec<EventRecord>,
    t0: u64,
) -> Option<Judged> {
    if scenario.faults.is_empty() {
        return None;
    }
    let world: serde_json::Value = std::fs::read_to_string(out.join(inject::WORLD_FAULTS_FILE))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let wf = |i: usize| {
        world["faults"]
            .as_array()
            .and_then(|a| a.iter().find(|f| f["index"].as_u64() == Some(i as u64)))
    };
    let mut injections = plan.injections();
    for (i, f) in scenario.faults.iter().enumerate() {
        if inject::is_supervisors(&f.kind) {
            continue;
        }
        let w = wf(i);
        let injected_ns = w.and_then(|w| w["injected_ns"].as_u64());
        let ended_ns = w.and_then(|w| w["ended_ns"].as_u64());
        let note = match w {
            Some(w) => w["note"].as_str().unwrap_or("").to_string(),
            None => "the world reported nothing of it".to_string(),
        };
        let base = EventRecord {
            fault_kind: f.kind.clone(),
            fault_target: f.target.clone(),
            fault_at: f.at.clone(),
            fault_index: Some(i),
            detail: note.clone(),
            ..Default::default()
        };
        match injected_ns {
            Some(t) => records.push(EventRecord {
                duration_ns: (f.duration_s * 1e9) as u64,
                ..EventRecord::at(t, t0, "sim", "fault-injected").with_fault(&base)
            }),
            None => records.push(
                EventRecord::at(haptop_runtime::now_ns(), t0, "sim", "fault-not-injected")
                    .with_fault(&base),
            ),
        }
        if let Some(t) = ended_ns {
            records.push(EventRecord::at(t, t0, "sim", "fault-ended").with_fault(&base));
        }
        injections.push(fault_checks::Injection {
            index: i,
            kind: f.kind.clone(),
            target: f.target.clone(),
            at: f.at.clone(),
            t_s: f.t_s,
            duration_s: f.duration_s,
            process: String::new(),
            injected_ns,
            ended_ns,
            note,
        });
    }
    injections.sort_by_key(|i| i.index);
    records.sort_by_key(|r| r.t_ns);
    let figures: Vec<Option<fault_checks::Figures>> = injections
        .iter()
        .map(|i| {
            let f = &wf(i.index)?["figures"];
            let w = f["window_s"].as_array()?;
            Some(fault_checks::Figures {
                window_s: [w.first()?.as_f64()?, w.get(1)?.as_f64()?],
                max_tracking_error_m: f["max_tracking_error_m"].as_f64()?,
                min_clearance_m: f["min_clearance_m"].as_f64()?,
            })
        })
        .collect();
    let events: Vec<fault_checks::Ev> = records.iter().map(fault_checks::Ev::from).collect();
    let st0 = plan
        .t0_ns()
        .or_else(|| inject::read_t0(&out.join(inject::CLOCK_FILE)))
        .or_else(|| world["t0_ns"].as_u64())
        .unwrap_or(0);
    let courses = fault_checks::courses(&injections, &events, &figures, st0);
    let r_u = sim::check_params(&sim::flight::FlightParams::default()).r_u_m;
    let checks = fault_checks::checks(&courses, r_u);
    let pass = checks.iter().all(|c| c.pass);
    for c in &courses {
        info!("haptop: {}", course_line(c));
    }
    // summary.json: the scenario's checks and the faults'
    let path = out.join("summary.json");
    if let Some(mut s) = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    {
        if let Some(a) = s["checks"].as_array_mut() {
            a.extend(checks.iter().filter_map(|c| serde_json::to_value(c).ok()));
        }
        let before = s["pass"].as_bool().unwrap_or(false);
        s["pass"] = serde_json::Value::Bool(before && pass);
        if let Ok(t) = serde_json::to_string_pretty(&s) {
            if let Err(e) = std::fs::write(&path, t + "\n") {
                warn!(
                    "haptop: warning: adding the fault checks to {}: {e}",
                    path.display()
                );
            }
        }
    }
    Some(Judged {
        json: serde_json::json!({
            "scenario_t0_ns": st0,
            "faults": courses,
            "fault_checks": checks,
        }),
        pass,
    })
}

/// One line of a fault's course for the log.
fn course_line(c: &fault_checks::Course) -> String {
    let step = |s: &Option<fault_checks::Step>, named: bool| {
        s.as_ref()
            .map(|s| {
                if named {
                    format!("({}) +{:.1} ms", s.event, s.after_ms)
                } else {
                    format!("+{:.1} ms", s.after_ms)
                }
            })
            .unwrap_or_else(|| "-".into())
    };
    format!(
        "fault {} {} of {} at t={:.3}s ({}): detected {}, restarted {}, first output {}, safe hover {}; max |x-x_d| {} m, min clearance {} m",
        c.index,
        c.kind,
        c.target,
        c.injected_t_s.unwrap_or(f64::NAN),
        c.at,
        step(&c.detected, true),
        step(&c.restarted, false),
        step(&c.first_output, false),
        step(&c.safe_hover, false),
        c.figures
            .map(|f| format!("{:.3}", f.max_tracking_error_m))
            .unwrap_or_else(|| "-".into()),
        c.figures
            .map(|f| format!("{:.3}", f.min_clearance_m))
            .unwrap_or_else(|| "-".into()),
    )
}

#[allow(clippy::too_many_arguments)]
fn status_report(
    slots: &[Slot],
    fs: &failsafe::Failsafe,
    state: &SupervisorState,
    last: &BTreeMap<u32, ServiceHealth>,
    last_output: &[Option<u64>; failsafe::N],
    now: u64,
    t0: u64,
) -> crate::control::StatusReport {
    use crate::control::status::fault_names;
    let services = slots
        .iter()
        .map(|s| {
            let h = last.get(&(s.idx as u32)).filter(|h| h.pid == s.proc.pid());
            crate::control::StatusRow {
                name: SERVICES[s.idx].name.to_string(),
                pid: s.proc.pid(),
                state: fs.state(s.idx).as_str().to_string(),
                rate_hz: h.map(|h| h.rate_hz).unwrap_or(0.0),
                wake_p99_us: h.map(|h| us(h.wake_p99_ns)).unwrap_or(0.0),
                deadline_misses: h.map(|h| h.deadline_misses).unwrap_or(0),
                restarts: s.restarts,
                last_fault: if !s.last_fault.is_empty() {
                    s.last_fault.clone()
                } else {
                    h.map(|h| fault_names(h.last_fault))
                        .unwrap_or_else(|| "-".into())
                },
                output_age_ms: last_output[s.idx]
                    .map(|t| now.saturating_sub(t) as f64 * 1e-6)
                    .unwrap_or(-1.0),
            }
        })
        .collect();
    crate::control::StatusReport {
        mode: fs.mode().as_str().into(),
        mode_for_s: now.saturating_sub(state.mode_since_ns) as f64 * 1e-9,
        alarm: state.alarm != 0,
        faults: fault_names(state.faults),
        safe_hover_events: state.safe_hover_events,
        uptime_s: now.saturating_sub(t0) as f64 * 1e-9,
        supervisor_pid: std::process::id(),
        services,
        links: Vec::new(),
    }
}

/// `link.json`: the last link-health sample of each side.
fn write_link(out: &Path, last: &[Option<LinkState>; 2]) -> Result<()> {
    let side = |l: &Option<LinkState>| {
        l.map(|l| {
            serde_json::json!({
                "peer_ok": l.peer_ok != 0,
                "synced": l.synced != 0,
                "rtt_ms": l.rtt_ns as f64 * 1e-6,
                "rtt_min_ms": l.rtt_min_ns as f64 * 1e-6,
                "clock_offset_us": l.clock_offset_ns as f64 * 1e-3,
                "jitter_ms": l.jitter_ns as f64 * 1e-6,
                "rx_msgs": l.rx_msgs,
                "lost_msgs": l.lost_msgs,
                "loss_ratio_last_s": l.loss_ratio,
                "rejected_replay": l.rejected_replay,
                "rejected_stale": l.rejected_stale,
                "rejected_malformed": l.rejected_malformed,
                "setpoints": l.setpoints,
                "setpoint_latency_p50_ms": l.setpoint_latency_p50_ns as f64 * 1e-6,
                "setpoint_latency_p99_ms": l.setpoint_latency_p99_ns as f64 * 1e-6,
            })
        })
        .unwrap_or(serde_json::Value::Null)
    };
    let j = serde_json::json!({"ground": side(&last[0]), "vehicle": side(&last[1])});
    std::fs::write(
        out.join("link.json"),
        serde_json::to_string_pretty(&j)?
            + "
",
    )?;
    Ok(())
}

/// `events.json`: every supervisor event with its CLOCK_MONOTONIC time.
pub(crate) fn write_events(
    out: &Path,
    records: &[EventRecord],
    restarts: &BTreeMap<String, u32>,
    safe_hover_events: u32,
    alarm: bool,
    t0: u64,
) -> Result<()> {
    write_events_with(out, records, restarts, safe_hover_events, alarm, t0, None)
}

/// [`write_events`] with the flight's judged faults (`faults`: each fault's
/// course; `fault_checks`; `scenario_t0_ns`), when it had any.
pub(crate) fn write_events_with(
    out: &Path,
    records: &[EventRecord],
    restarts: &BTreeMap<String, u32>,
    safe_hover_events: u32,
    alarm: bool,
    t0: u64,
    faults: Option<serde_json::Value>,
) -> Result<()> {
    let mut j = serde_json::json!({
        "supervisor_start_ns": t0,
        "safe_hover_events": safe_hover_events,
        "alarm": alarm,
        "restarts": restarts,
        "events": records,
    });
    if let Some(serde_json::Value::Object(f)) = faults {
        for (k, v) in f {
            j[k] = v;
        }
    }
    std::fs::write(
        out.join("events.json"),
        serde_json::to_string_pretty(&j)? + "\n",
    )?;
    Ok(())
}

/// One row of `supervisor_trace.csv`: what the supervisor saw at one check
/// (CLOCK_MONOTONIC \[ns\] throughout, for fault timing).
struct TraceRow {
    /// The check.
    t_ns: u64,
    /// Acquisition time of the vehicle state (its MAVLink `time_boot_ms`
    /// through TIMESYNC): where the vehicle was at `x_t_ns`, not at `t_ns`.
    x_t_ns: u64,
    x_m: [f64; 3],
    x_d_m: [f64; 3],
    /// The trajectory setpoints' mode (`ipc_types::Mode`) and the
    /// publication time of the first setpoint with it (a supervisor check
    /// may see several setpoints at once).
    sp_mode: u8,
    sp_mode_since_ns: u64,
    /// The mode the supervisor published.
    mode: u8,
}

/// `supervisor_trace.csv`: the vehicle position and setpoint x_d the
/// supervisor saw at each check, with their own times and modes.
fn write_trace(out: &Path, trace: &[TraceRow]) -> Result<()> {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(trace.len() * 96 + 64);
    s.push_str("t_ns,x_m,y_m,z_m,x_d_m,y_d_m,z_d_m,mode,x_t_ns,sp_mode,sp_mode_since_ns\n");
    for r in trace {
        let (x, xd) = (r.x_m, r.x_d_m);
        let _ = writeln!(
            s,
            "{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{},{}",
            r.t_ns,
            x[0],
            x[1],
            x[2],
            xd[0],
            xd[1],
            xd[2],
            r.mode,
            r.x_t_ns,
            r.sp_mode,
            r.sp_mode_since_ns
        );
    }
    std::fs::write(out.join("supervisor_trace.csv"), s)?;
    Ok(())
}

fn write_health(
    out: &Path,
    last: &BTreeMap<u32, ServiceHealth>,
    pids: &BTreeMap<String, u32>,
    exits: &BTreeMap<String, String>,
    cpu: &BTreeMap<String, Option<u64>>,
    wall_s: f64,
    reference: Reference,
) -> Result<()> {
    let mut services = BTreeMap::new();
    let mut vehicle_cpu = 0.0;
    for (idx, h) in last {
        let Some(spec) = SERVICES.get(*idx as usize) else {
            continue;
        };
        let pid = pids.get(spec.name).copied().unwrap_or(h.pid);
        let mut row = row_from(h, pid, wall_s);
        // /proc is the authority for CPU time (it counts the whole process).
        if let Some(Some(ns)) = cpu.get(spec.name) {
            row.cpu_time_s = *ns as f64 * 1e-9;
            row.cpu_share = row.cpu_time_s / wall_s.max(1e-9);
        }
        row.exit = exits.get(spec.name).cloned().unwrap_or_default();
        if let Some(r) = reference.for_loop(spec.period_us, spec.rt_priority) {
            row.reference_p999_us = r.p999_us;
            if r.p999_us > 0.0 {
                row.p999_vs_reference = row.wake_p999_us / r.p999_us;
            }
        }
        if spec.side == Side::Vehicle {
            vehicle_cpu += row.cpu_share;
        }
        services.insert(spec.name.to_string(), row);
    }
    let report = HealthReport {
        flight_wall_s: wall_s,
        services,
        reference,
        vehicle_cpu_share: vehicle_cpu,
    };
    std::fs::write(
        out.join("health.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    Ok(())
}
