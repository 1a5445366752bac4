//! Systemd mode (`haptop monitor`, the vehicle's `haptop-supervisor.service`;
//! issues 5 and 7): systemd owns the service processes (`haptop@*.service`,
//! `Restart=on-failure`); this supervisor only watches them. It runs the same
//! failsafe as spawn mode ([`crate::spawn::failsafe`]) on the same
//! observations, publishes the same `SupervisorState` (safe hover on a stale
//! joystick, link, laser or vehicle stream, or a crash loop), and carries out
//! its actions the systemd way:
//!
//! - a **hung** service (output older than its contract's deadline, or a
//!   start that never produces) is sent SIGKILL, so that systemd sees it fail
//!   and restarts it;
//! - a **restart** is systemd's: the supervisor waits for the new process
//!   (its first health sample names its pid) and adopts it through a pidfd;
//! - **exits** are seen through the pidfd of each adopted process.
//!
//! Processes are found by their health samples (`ServiceHealth::pid`), whose
//! command line must be that service's binary. `haptop status` works as in
//! spawn mode; `haptop restart` answers with the systemctl command to use.

use crate::launch::{self, Proc};
use crate::spawn::{log_event, newest, record, EventRecord};
use anyhow::{bail, Context, Result};
use failsafe::{self, Action, Failsafe};
use haptop_runtime::log::{info, warn};
use haptop_runtime::{now_ns, Pub, Sub};
use ipc_types::*;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// `haptop monitor` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct MonitorArgs {
    /// iceoryx2 domain of this host's services.
    #[arg(long, default_value = DEFAULT_VEHICLE_PREFIX)]
    pub domain: String,
    /// The services systemd runs on this host, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "laser,avoidance,trajectory,controller,uav-link"
    )]
    pub services: Vec<String>,
    /// Whether this host expects a laser stream (the vehicle does).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub laser: bool,
    /// Write events.json here when stopping.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Stop after this long [s] (tests); default: until SIGTERM/SIGINT.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

/// One watched service.
struct Watched {
    idx: usize,
    proc: Option<Proc>,
    /// The failsafe asked for a restart at this time \[ns\]: systemd is
    /// bringing it back; it counts as running (starting) until its start
    /// grace runs out.
    awaiting_since: Option<u64>,
    restarts: u32,
    last_fault: String,
}

pub fn run(a: MonitorArgs) -> Result<ExitCode> {
    haptop_runtime::log::init("haptop-monitor");
    let mut managed = [false; failsafe::N];
    let mut watched: Vec<Watched> = Vec::new();
    for name in &a.services {
        let Some((i, spec)) = service_by_name(name) else {
            bail!(
                "--services: unknown service {name:?} (known: {})",
                SERVICES
                    .iter()
                    .map(|s| s.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        if spec.side == Side::World {
            bail!("--services: {name} is the simulator, not a deployed service");
        }
        managed[i as usize] = true;
        watched.push(Watched {
            idx: i as usize,
            proc: None,
            // systemd is starting it (or it runs and its health sample,
            // 5 Hz, is on its way): starting, not down
            awaiting_since: Some(now_ns()),
            restarts: 0,
            last_fault: String::new(),
        });
    }
    let e = |e: haptop_runtime::ipc::Error| anyhow::anyhow!("{e}");
    let node = haptop_runtime::open_node("supervisor", &a.domain).map_err(e)?;
    let mut state_pub = Pub::<SupervisorState>::new(&node).map_err(e)?;
    let mut health = Sub::<ServiceHealth>::new(&node).map_err(e)?;
    let mut joy = Sub::<JoystickSetpoint>::new(&node).map_err(e)?;
    let mut laser = Sub::<LaserScan>::new(&node).map_err(e)?;
    let mut vehicle = Sub::<VehicleState>::new(&node).map_err(e)?;
    let mut avoid = Sub::<ObstacleVelocity>::new(&node).map_err(e)?;
    let mut traj = Sub::<TrajectorySetpoint>::new(&node).map_err(e)?;
    let mut ctrl = Sub::<AttitudeCommand>::new(&node).map_err(e)?;
    let mut link = Sub::<LinkState>::new(&node).map_err(e)?;
    launch::interrupt::install();

    let t0 = now_ns();
    let limits = failsafe::Limits {
        laser_expected: a.laser,
        ..failsafe::Limits::default()
    };
    let mut fs = Failsafe::new(t0, limits, managed);
    let mut state = SupervisorState {
        mode: Mode::Startup as u8,
        mode_since_ns: t0,
        ..SupervisorState::zeroed()
    };
    let _ = state_pub.publish(&mut state);
    let server = crate::control::Server::start(&crate::control::socket_path(&a.domain), &[])
        .map_err(|err| warn!("haptop monitor: warning: no status socket: {err:#}"))
        .ok();
    let mut notifier = haptop_runtime::notify::Notifier::from_env("haptop monitor", t0);
    info!(
        "haptop monitor: systemd mode in domain {:?}, watching {}",
        a.domain,
        a.services.join(", ")
    );

    let mut last: std::collections::BTreeMap<u32, ServiceHealth> = Default::default();
    let mut last_output: [Option<u64>; failsafe::N] = [None; failsafe::N];
    let mut last_link: Option<LinkState> = None;
    let mut records: Vec<EventRecord> = Vec::new();
    let mut events: Vec<failsafe::Event> = Vec::with_capacity(64);
    let period = Duration::from_nanos(contract::limits::CHECK_PERIOD_NS);
    let end = a
        .duration_s
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut next = Instant::now();
    let mut tick: u64 = 0;
    let mut newest_pid: [Option<u32>; failsafe::N] = [None; failsafe::N];
    while !launch::interrupt::requested() && end.is_none_or(|e| Instant::now() < e) {
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > period * 4 {
            next = now;
        }
        tick += 1;
        let now_t = now_ns();
        notifier.tick(now_t);
        let _ = health.poll_each(|h| {
            last.insert(h.service, *h);
            if let Some(p) = newest_pid.get_mut(h.service as usize) {
                *p = Some(h.pid);
            }
        });
        let mut obs = failsafe::Obs {
            now_ns: now_t,
            ..Default::default()
        };
        // Adopt new processes, notice exits.
        for w in watched.iter_mut() {
            let name = SERVICES[w.idx].name;
            if let Some(p) = w.proc.as_mut() {
                if let Some(st) = launch::try_reap(p) {
                    let r = EventRecord {
                        detail: format!("pid {} ({st})", p.pid()),
                        ..EventRecord::at(now_t, t0, name, "exited-seen")
                    };
                    log_event(&r);
                    records.push(r);
                    w.last_fault = "exit".into();
                    w.proc = None;
                }
            }
            if w.proc.is_none() {
                if let Some(pid) = newest_pid[w.idx] {
                    if let Some(p) = Proc::adopt(name, pid) {
                        let r = EventRecord {
                            detail: format!("pid {pid}"),
                            ..EventRecord::at(now_t, t0, name, "adopted")
                        };
                        log_event(&r);
                        records.push(r);
                        w.proc = Some(p);
                        w.awaiting_since = None;
                    }
                }
            }
            let grace = contract::CONTRACTS[w.idx].restart.start_grace_ns;
            if w.awaiting_since
                .is_some_and(|s| now_t.saturating_sub(s) > grace)
            {
                w.awaiting_since = None;
            }
            obs.procs[w.idx].running = w.proc.is_some() || w.awaiting_since.is_some();
        }
        // Streams.
        let mut joys: [Option<failsafe::Joy>; 4] = [None; 4];
        let _ = joy.poll_each(|j| {
            joys.rotate_left(1);
            joys[3] = Some(failsafe::Joy {
                t_ns: j.t_ns,
                device_ok: j.device_ok != 0,
                in_sphere: j.in_sphere != 0,
                plausible: haptop_runtime::checks::joystick_setpoint_ok(j),
            });
        });
        let joy_t = joys.iter().flatten().map(|j| j.t_ns).max();
        obs.joy = joys;
        obs.laser_t_ns = newest(&mut laser);
        obs.vehicle_t_ns = newest(&mut vehicle);
        let link_t = {
            let mut t = None;
            let _ = link.poll_each(|l| {
                if l.side == LinkState::VEHICLE {
                    t = Some(l.t_ns);
                    last_link = Some(*l);
                }
            });
            t
        };
        if managed[svc::UAV_LINK as usize] {
            obs.link_peer_ok = last_link.map(|l| l.peer_ok != 0);
        }
        let outputs: [(u32, Option<u64>); 6] = [
            (svc::HAPTIC, joy_t),
            (
                svc::LASER,
                last.get(&svc::LASER).map(|h| h.t_ns).filter(|t| *t > 0),
            ),
            (svc::AVOIDANCE, newest(&mut avoid)),
            (svc::TRAJECTORY, newest(&mut traj)),
            (svc::CONTROLLER, newest(&mut ctrl)),
            (svc::UAV_LINK, link_t),
        ];
        for (i, t) in outputs {
            obs.procs[i as usize].output_t_ns = t;
            if t.is_some() {
                last_output[i as usize] = t;
            }
        }
        events.clear();
        let v = fs.step(&obs, &mut events);
        let changed = state.mode != v.mode as u8 || state.alarm != v.alarm as u8;
        state.mode = v.mode as u8;
        state.alarm = v.alarm as u8;
        state.faults = v.faults;
        state.safe_hover_events = fs.safe_hover_events();
        state.mode_since_ns = fs.mode_since_ns();
        if changed || tick.is_multiple_of(10) {
            let _ = state_pub.publish(&mut state);
        }
        for ev in &events {
            let mut r = record(ev, t0);
            if r.kind == "mode" {
                r.published_ns = state.t_ns;
            }
            log_event(&r);
            records.push(r);
        }
        for w in watched.iter_mut() {
            match v.actions[w.idx] {
                Action::Kill => {
                    if let Some(p) = w.proc.as_ref() {
                        // systemd sees the failure and restarts the unit
                        launch::signal(p.pid(), libc::SIGKILL);
                        w.last_fault = "hung: killed for systemd to restart".into();
                    }
                }
                Action::Restart => {
                    w.restarts += 1;
                    w.awaiting_since = Some(now_t);
                }
                Action::None => {}
            }
        }
        if tick.is_multiple_of(50) {
            if let Some(srv) = server.as_ref() {
                let _ = srv.take_restart_requests();
                srv.set_status(&crate::control::StatusReport {
                    mode: fs.mode().as_str().into(),
                    mode_for_s: now_t.saturating_sub(state.mode_since_ns) as f64 * 1e-9,
                    alarm: state.alarm != 0,
                    faults: crate::control::status::fault_names(state.faults),
                    safe_hover_events: state.safe_hover_events,
                    uptime_s: now_t.saturating_sub(t0) as f64 * 1e-9,
                    supervisor_pid: std::process::id(),
                    services: watched
                        .iter()
                        .map(|w| {
                            let h = last.get(&(w.idx as u32));
                            crate::control::StatusRow {
                                name: SERVICES[w.idx].name.into(),
                                pid: w.proc.as_ref().map(|p| p.pid()).unwrap_or(0),
                                state: fs.state(w.idx).as_str().into(),
                                rate_hz: h.map(|h| h.rate_hz).unwrap_or(0.0),
                                wake_p99_us: h.map(|h| h.wake_p99_ns as f64 * 1e-3).unwrap_or(0.0),
                                deadline_misses: h.map(|h| h.deadline_misses).unwrap_or(0),
                                restarts: w.restarts,
                                last_fault: if w.last_fault.is_empty() {
                                    "-".into()
                                } else {
                                    w.last_fault.clone()
                                },
                                output_age_ms: last_output[w.idx]
                                    .map(|t| now_t.saturating_sub(t) as f64 * 1e-6)
                                    .unwrap_or(-1.0),
                            }
                        })
                        .collect(),
                    links: last_link
                        .iter()
                        .map(|l| crate::control::status::LinkRow::of(l, now_t))
                        .collect(),
                });
            }
        }
    }
    drop(server);
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let restarts: std::collections::BTreeMap<String, u32> = watched
            .iter()
            .map(|w| (SERVICES[w.idx].name.to_string(), w.restarts))
            .collect();
        crate::spawn::write_events(
            out,
            &records,
            &restarts,
            fs.safe_hover_events(),
            fs.alarm(),
            t0,
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
