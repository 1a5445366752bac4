//! The scenario's `[[faults]]` in a multi-process flight (issue 17): what
//! acts on processes and on the link is injected here, by the supervisor
//! that owns them; what acts on the emulated devices is injected by the
//! world process (services/sim/src/main.rs). Both at the fault's `t_s` of
//! the scenario clock, whose origin the world announces in
//! `OUT/scenario_clock.json` as soon as it starts flying.
//!
//! | kind | what the supervisor does |
//! |---|---|
//! | `kill` | SIGKILL the target's process; the failsafe sees the exit and restarts it as for any exit |
//! | `stop` | SIGSTOP it, SIGCONT after `duration_s` — unless the failsafe found it hung first and killed it (then it was restarted, and there is nothing to continue) |
//! | `link_loss` | cuts the WiFi link for `duration_s`: the `haptop netem` proxy between the two link ends (started for every flight with such a fault) drops every datagram from SIGUSR1 to SIGUSR2 |
//!
//! Targets of `kill` and `stop`: `haptic`, `laser` (the driver; none in the
//! direct hand-over), `avoidance`, `trajectory`, `controller`, and `link`:
//! the vehicle's end, `uav-link` (`fault_checks::process_of`).
//!
//! Each injection, and the end of a lasting one, is an event of
//! `events.json` (`fault-injected`, `fault-ended`, or `fault-not-injected`
//! with why); the failsafe's own events (`exited`, `hung`, `restarted`,
//! `producing`, `mode`) follow as usual, and the judge
//! ([`super::fault_checks`]) follows each fault through them.

use super::fault_checks::{process_of, Injection};
use super::EventRecord;
use crate::launch;
use sim::scenario::{Fault, Scenario};
use std::path::{Path, PathBuf};

/// Where the world announces its scenario clock (written by `haptop-sim`).
pub const CLOCK_FILE: &str = "scenario_clock.json";
/// The world's fault report (written by `haptop-sim` at the end).
pub const WORLD_FAULTS_FILE: &str = "world_faults.json";

/// The fault kinds the supervisor injects.
pub fn is_supervisors(kind: &str) -> bool {
    matches!(kind, "kill" | "stop" | "link_loss")
}

/// What this flight can inject beyond the world's devices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Support {
    /// The two sides in their own domains, joined by the link processes.
    pub link: bool,
    /// The laser on a pty with its driver process (not the direct
    /// hand-over).
    pub laser_driver: bool,
}

/// Every fault of `s` this flight cannot inject, refused with its
/// `file:line:col` (one line each), before anything starts.
pub fn refuse(s: &Scenario, sup: Support) -> Result<(), String> {
    let mut why = Vec::new();
    for f in &s.faults {
        let r = match (f.kind.as_str(), f.target.as_str()) {
            ("kill" | "stop", "link") | ("link_loss", _) if !sup.link => Some(
                "this flight has no link (--one-domain: both sides in one iceoryx2 domain, no link processes); fly without --one-domain",
            ),
            ("kill" | "stop", "laser") if !sup.laser_driver => Some(
                "this flight has no laser driver process (HAPTOP_DIRECT_DEVICES: the world hands the scans over directly)",
            ),
            ("laser_checksum", _) if !sup.laser_driver => Some(
                "the laser is not on a serial line (HAPTOP_DIRECT_DEVICES: direct hand-over): there are no SCIP frames to corrupt",
            ),
            _ => None,
        };
        if let Some(r) = r {
            why.push(f.refuse(r).to_string());
        }
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(why.join("\n"))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Pending,
    /// A lasting fault in force until `until_ns`.
    Active {
        until_ns: u64,
    },
    Done,
}

/// One fault the supervisor injects.
struct Planned {
    index: usize,
    fault: Fault,
    /// The process hit (`kill`, `stop`).
    process: Option<&'static str>,
    state: State,
    pid: u32,
    injected_ns: Option<u64>,
    ended_ns: Option<u64>,
    note: String,
}

/// A process as the supervisor sees it at a check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcView<'a> {
    pub name: &'a str,
    pub pid: u32,
    pub running: bool,
}

/// The supervisor's share of the scenario's faults.
pub struct Plan {
    list: Vec<Planned>,
    clock_file: PathBuf,
    t0_ns: Option<u64>,
    /// Faults due before this time were another supervisor's (adopted
    /// flight) \[ns\].
    not_before_ns: u64,
    /// Next time to look for the clock file \[ns\].
    next_look_ns: u64,
}

impl Plan {
    /// The supervisor's faults of `s`. `not_before_ns`: faults due before
    /// it are not injected (a supervisor that took over a running flight
    /// at that time; 0 = none).
    pub fn new(s: &Scenario, out: &Path, not_before_ns: u64) -> Plan {
        let list = s
            .faults
            .iter()
            .enumerate()
            .filter(|(_, f)| is_supervisors(&f.kind))
            .map(|(index, f)| Planned {
                index,
                fault: f.clone(),
                process: if f.kind == "link_loss" {
                    None
                } else {
                    process_of(&f.target)
                },
                state: State::Pending,
                pid: 0,
                injected_ns: None,
                ended_ns: None,
                note: String::new(),
            })
            .collect();
        Plan {
            list,
            clock_file: out.join(CLOCK_FILE),
            t0_ns: None,
            not_before_ns,
            next_look_ns: 0,
        }
    }

    /// Whether the flight needs the netem proxy (a `link_loss`).
    pub fn needs_proxy(s: &Scenario) -> bool {
        s.faults.iter().any(|f| f.kind == "link_loss")
    }

    /// Scenario time 0 on CLOCK_MONOTONIC, once the world announced it.
    pub fn t0_ns(&self) -> Option<u64> {
        self.t0_ns
    }

    /// Reads the world's clock file (every 10 ms until it is there).
    fn look(&mut self, now: u64) {
        if self.t0_ns.is_some() || now < self.next_look_ns {
            return;
        }
        self.next_look_ns = now + 10_000_000;
        self.t0_ns = read_t0(&self.clock_file);
    }

    /// Whether something is due at `now` (cheap; call [`Plan::step`] then).
    pub fn due(&mut self, now: u64) -> bool {
        if self.list.is_empty() {
            return false;
        }
        self.look(now);
        let Some(t0) = self.t0_ns else {
            return false;
        };
        self.list.iter().any(|p| match p.state {
            State::Pending => now >= t0 + secs_ns(p.fault.t_s),
            State::Active { until_ns } => now >= until_ns,
            State::Done => false,
        })
    }

    /// Injects what is due at `now` and ends what is over; `procs` are the
    /// flight's processes, `netem` the link proxy's pid. Each action is an
    /// event in `records` (`t0`: the supervisor's start, for `t_s`).
    pub fn step(
        &mut self,
        now: u64,
        procs: &[ProcView],
        netem: Option<u32>,
        t0: u64,
        records: &mut Vec<EventRecord>,
    ) {
        let Some(st0) = self.t0_ns else {
            return;
        };
        for p in self.list.iter_mut() {
            match p.state {
                State::Pending => {
                    let due = st0 + secs_ns(p.fault.t_s);
                    if now < due {
                        continue;
                    }
                    if due < self.not_before_ns {
                        p.state = State::Done;
                        p.note =
                            "due before this supervisor took the flight over: not injected by it"
                                .into();
                        records.push(p.record(now, t0, "fault-not-injected"));
                        continue;
                    }
                    inject(p, procs, netem);
                    let kind = if p.injected_ns.is_some() {
                        "fault-injected"
                    } else {
                        "fault-not-injected"
                    };
                    let t = p.injected_ns.unwrap_or(now);
                    records.push(p.record(t, t0, kind));
                }
                State::Active { until_ns } => {
                    if now < until_ns {
                        continue;
                    }
                    end(p, procs, netem);
                    records.push(p.record(p.ended_ns.unwrap_or(now), t0, "fault-ended"));
                }
                State::Done => {}
            }
        }
    }

    /// The flight is over: ends every fault still in force (a process
    /// stopped past the end gets its SIGCONT, so that it can stop).
    pub fn finish(
        &mut self,
        procs: &[ProcView],
        netem: Option<u32>,
        t0: u64,
        records: &mut Vec<EventRecord>,
    ) {
        for p in self.list.iter_mut() {
            if let State::Active { .. } = p.state {
                end(p, procs, netem);
                p.note += " (at the end of the flight)";
                let t = p.ended_ns.unwrap_or_else(haptop_runtime::now_ns);
                records.push(p.record(t, t0, "fault-ended"));
            } else if p.state == State::Pending {
                p.state = State::Done;
                p.note = if self.t0_ns.is_none() {
                    "the world never announced its scenario clock".into()
                } else {
                    "the flight ended before it was due".into()
                };
                records.push(p.record(haptop_runtime::now_ns(), t0, "fault-not-injected"));
            }
        }
    }

    /// What was injected, for the judge.
    pub fn injections(&self) -> Vec<Injection> {
        self.list
            .iter()
            .map(|p| Injection {
                index: p.index,
                kind: p.fault.kind.clone(),
                target: p.fault.target.clone(),
                at: p.fault.at.clone(),
                t_s: p.fault.t_s,
                duration_s: p.fault.duration_s,
                process: p.process.unwrap_or("").to_string(),
                injected_ns: p.injected_ns,
                ended_ns: p.ended_ns,
                note: p.note.clone(),
            })
            .collect()
    }
}

impl Planned {
    fn record(&self, t_ns: u64, t0: u64, kind: &str) -> EventRecord {
        EventRecord {
            fault_kind: self.fault.kind.clone(),
            fault_target: self.fault.target.clone(),
            fault_at: self.fault.at.clone(),
            fault_index: Some(self.index),
            detail: self.note.clone(),
            duration_ns: if kind == "fault-injected" {
                secs_ns(self.fault.duration_s)
            } else {
                0
            },
            ..EventRecord::at(
                t_ns,
                t0,
                self.process.unwrap_or(if self.fault.kind == "link_loss" {
                    "link"
                } else {
                    ""
                }),
                kind,
            )
        }
    }
}

fn secs_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9) as u64
    } else {
        0
    }
}

/// `t0_ns` of the world's clock file, once it is complete.
pub fn read_t0(path: &Path) -> Option<u64> {
    let t = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&t).ok()?;
    v["t0_ns"].as_u64().filter(|t| *t > 0)
}

fn inject(p: &mut Planned, procs: &[ProcView], netem: Option<u32>) {
    let kind = p.fault.kind.as_str();
    match kind {
        "kill" | "stop" => {
            let name = p.process.unwrap_or("");
            match procs.iter().find(|v| v.name == name) {
                Some(v) if v.running => {
                    let sig = if kind == "kill" {
                        libc::SIGKILL
                    } else {
                        libc::SIGSTOP
                    };
                    launch::signal(v.pid, sig);
                    let t = haptop_runtime::now_ns();
                    p.pid = v.pid;
                    p.injected_ns = Some(t);
                    if kind == "kill" {
                        p.note = format!("SIGKILL to {name} pid {}", v.pid);
                        p.state = State::Done;
                    } else {
                        p.note = format!(
                            "SIGSTOP to {name} pid {}, SIGCONT after {} s",
                            v.pid, p.fault.duration_s
                        );
                        p.state = State::Active {
                            until_ns: t + secs_ns(p.fault.duration_s),
                        };
                    }
                }
                Some(v) => {
                    p.note = format!("{name} (pid {}) was not running at the time", v.pid);
                    p.state = State::Done;
                }
                None => {
                    p.note = format!("no {name} process in this flight");
                    p.state = State::Done;
                }
            }
        }
        "link_loss" => match netem {
            Some(pid) => {
                launch::signal(pid, libc::SIGUSR1);
                let t = haptop_runtime::now_ns();
                p.pid = pid;
                p.injected_ns = Some(t);
                p.note = format!(
                    "the netem proxy (pid {pid}) drops every datagram for {} s",
                    p.fault.duration_s
                );
                p.state = State::Active {
                    until_ns: t + secs_ns(p.fault.duration_s),
                };
            }
            None => {
                p.note = "no link proxy in this flight".into();
                p.state = State::Done;
            }
        },
        _ => p.state = State::Done,
    }
}

fn end(p: &mut Planned, procs: &[ProcView], netem: Option<u32>) {
    p.state = State::Done;
    let t = haptop_runtime::now_ns();
    match p.fault.kind.as_str() {
        "stop" => {
            let name = p.process.unwrap_or("");
            let same = procs
                .iter()
                .any(|v| v.name == name && v.pid == p.pid && v.running);
            if same {
                launch::signal(p.pid, libc::SIGCONT);
                p.note = format!("SIGCONT to {name} pid {}", p.pid);
            } else {
                p.note = format!(
                    "{name} pid {} is gone (killed by the supervisor as hung, and restarted): no SIGCONT",
                    p.pid
                );
            }
            p.ended_ns = Some(t);
        }
        "link_loss" => {
            if let Some(pid) = netem.filter(|n| *n == p.pid) {
                launch::signal(pid, libc::SIGUSR2);
                p.note = format!("the netem proxy (pid {pid}) forwards again");
            } else {
                p.note = "the netem proxy is gone".into();
            }
            p.ended_ns = Some(t);
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(faults: &str) -> Result<Scenario, String> {
        let wall = include_str!("../../../scenarios/wall.toml");
        Scenario::from_toml_str(&format!("{wall}\n{faults}"), "my.toml").map_err(|e| e.to_string())
    }

    const FULL: Support = Support {
        link: true,
        laser_driver: true,
    };

    #[test]
    fn what_a_flight_cannot_inject_is_refused_at_its_line() {
        let s = scenario(
            "[[faults]]\nt_s = 3.0\nkind = \"link_loss\"\ntarget = \"link\"\nduration_s = 1.0\n\n[[faults]]\nt_s = 4.0\nkind = \"kill\"\ntarget = \"avoidance\"\n",
        )
        .unwrap();
        assert_eq!(refuse(&s, FULL), Ok(()));
        let e = refuse(
            &s,
            Support {
                link: false,
                laser_driver: true,
            },
        )
        .unwrap_err();
        // one line, the fault's kind's position in the file
        let line = s.faults[0].at.clone();
        assert!(line.starts_with("my.toml:"), "{line}");
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(
            e.starts_with(&format!("{line}: fault `link_loss` on `link`")),
            "{e}"
        );
        assert!(e.contains("--one-domain"), "{e}");
    }

    #[test]
    fn each_unsupported_fault_is_named_and_nothing_is_dropped() {
        let s = scenario(concat!(
            "[[faults]]\nt_s = 1.0\nkind = \"kill\"\ntarget = \"link\"\n\n",
            "[[faults]]\nt_s = 2.0\nkind = \"stop\"\ntarget = \"laser\"\nduration_s = 0.5\n\n",
            "[[faults]]\nt_s = 3.0\nkind = \"laser_checksum\"\ntarget = \"laser\"\nduration_s = 0.5\n\n",
            "[[faults]]\nt_s = 4.0\nkind = \"laser_silent\"\ntarget = \"laser\"\nduration_s = 0.5\n\n",
            "[[faults]]\nt_s = 5.0\nkind = \"joystick_unplug\"\ntarget = \"joystick\"\nduration_s = 0.5\n\n",
            "[[faults]]\nt_s = 6.0\nkind = \"autopilot_silent\"\ntarget = \"autopilot\"\nduration_s = 0.5\n",
        ))
        .unwrap();
        let none = Support {
            link: false,
            laser_driver: false,
        };
        let e = refuse(&s, none).unwrap_err();
        let lines: Vec<&str> = e.lines().collect();
        assert_eq!(lines.len(), 3, "{e}");
        for (l, f) in lines.iter().zip(&s.faults[..3]) {
            assert!(l.starts_with(&f.at), "{l} vs {}", f.at);
        }
        assert!(lines[1].contains("no laser driver process"), "{e}");
        assert!(lines[2].contains("no SCIP frames"), "{e}");
        // laser_silent, joystick_unplug, autopilot_silent: every mode
        assert_eq!(refuse(&s, FULL), Ok(()));
    }

    #[test]
    fn the_plan_injects_on_the_worlds_clock_and_ends_a_stop_with_sigcont_only_if_it_lives() {
        let dir = std::env::temp_dir().join(format!("haptop-inject-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let _ = std::fs::remove_file(dir.join(CLOCK_FILE));
        let s = scenario(concat!(
            "[[faults]]\nt_s = 0.5\nkind = \"stop\"\ntarget = \"trajectory\"\nduration_s = 0.2\n\n",
            "[[faults]]\nt_s = 0.6\nkind = \"kill\"\ntarget = \"controller\"\n\n",
            "[[faults]]\nt_s = 0.7\nkind = \"laser_silent\"\ntarget = \"laser\"\nduration_s = 0.5\n",
        ))
        .unwrap();
        let mut plan = Plan::new(&s, &dir, 0);
        // the world's fault is not the supervisor's
        assert_eq!(plan.injections().len(), 2);
        assert!(!Plan::needs_proxy(&s));
        let mut rec = Vec::new();
        // no clock yet: nothing is due, however late
        assert!(!plan.due(u64::MAX / 2));
        std::fs::write(dir.join(CLOCK_FILE), "{\"t0_ns\": 1000000000}\n").unwrap();
        let t0 = 1_000_000_000u64;
        // a real process to stop: a child sleeping
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        let procs = [ProcView {
            name: "trajectory",
            pid,
            running: true,
        }];
        plan.next_look_ns = 0;
        assert!(!plan.due(t0 + 400_000_000));
        assert!(plan.due(t0 + 500_000_000));
        plan.step(t0 + 500_000_000, &procs, None, 0, &mut rec);
        // stopped (state T in /proc)
        std::thread::sleep(std::time::Duration::from_millis(50));
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        let state = stat
            .rsplit(')')
            .next()
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap();
        assert_eq!(state, "T", "{stat}");
        // the kill finds no controller: recorded, not dropped
        plan.step(t0 + 600_000_000, &procs, None, 0, &mut rec);
        let kinds: Vec<(&str, &str)> = rec
            .iter()
            .map(|r| (r.kind.as_str(), r.service.as_str()))
            .collect();
        assert_eq!(
            kinds,
            [
                ("fault-injected", "trajectory"),
                ("fault-not-injected", "controller")
            ]
        );
        assert!(
            rec[1].detail.contains("no controller process"),
            "{:?}",
            rec[1]
        );
        assert_eq!(rec[0].fault_at, s.faults[0].at);
        // the SIGCONT comes duration_s after the real injection time
        let inj = plan.injections();
        let until = inj[0].injected_ns.unwrap() + 200_000_000;
        assert!(plan.due(until));
        plan.step(until, &procs, None, 0, &mut rec);
        std::thread::sleep(std::time::Duration::from_millis(50));
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        let state = stat
            .rsplit(')')
            .next()
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap();
        assert_eq!(state, "S", "{stat}");
        assert_eq!(rec[2].kind, "fault-ended");
        assert!(rec[2].detail.contains("SIGCONT"), "{:?}", rec[2]);
        let inj = plan.injections();
        assert!(inj[0].ended_ns.is_some() && inj[1].injected_ns.is_none());
        assert_eq!(inj[0].process, "trajectory");
        let _ = child.kill();
        let _ = child.wait();
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_stopped_process_the_supervisor_killed_gets_no_sigcont() {
        let s = scenario(
            "[[faults]]\nt_s = 0.0\nkind = \"stop\"\ntarget = \"link\"\nduration_s = 1.0\n",
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("haptop-inject2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut plan = Plan::new(&s, &dir, 0);
        plan.t0_ns = Some(10);
        let mut rec = Vec::new();
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let old = child.id();
        plan.step(
            10,
            &[ProcView {
                name: "uav-link",
                pid: old,
                running: true,
            }],
            None,
            0,
            &mut rec,
        );
        let _ = child.kill();
        let _ = child.wait();
        // restarted as another pid; the flight ends while the stop lasts
        plan.finish(
            &[ProcView {
                name: "uav-link",
                pid: old + 1_000_000,
                running: true,
            }],
            None,
            0,
            &mut rec,
        );
        assert_eq!(rec.len(), 2);
        assert_eq!(rec[0].service, "uav-link");
        assert!(rec[1].detail.contains("no SIGCONT"), "{:?}", rec[1]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
