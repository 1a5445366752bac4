//! Judging the injected `[[faults]]` of a flight (issue 17, item 3): each
//! fault's course — injection, the supervisor's detection, the restart, the
//! restarted process's first output, safe hover — and the checks that judge
//! it: detection time, max |x − x_d| and the clearance around the fault.
//!
//! One judge for both flight modes, on plain data: the flight hands in its
//! injections ([`Injection`]), the supervisor's events ([`Ev`], as
//! `events.json` records them) and, per fault, the figures of the recorded
//! rows over [`window_s`] ([`figures`]). No I/O, no clock. Times are on one
//! clock in nanoseconds: CLOCK_MONOTONIC in the multi-process flight, the
//! simulated clock in process; `t0_ns` is scenario time 0 on it.
//!
//! The world process, the supervisor and the in-process flight share it
//! (`sim::fault_checks`); the events come as `failsafe::record` records.
//!
//! # What is judged, per kind
//!
//! | kind | detection (the supervisor's event) | limit |
//! |---|---|---|
//! | `kill` | `exited` of the process | its hang deadline (below): a dead process is seen no later than a silent one |
//! | `stop` | `hung` of the process | its output deadline (contract), or [`CPU_STALL_MAX_NS`](ipc_types::contract::limits::CPU_STALL_MAX_NS) when no other process shares its CPU, + one check + the longest check gap not counted as a host stall |
//! | `link_loss`, `joystick_unplug` | `mode` → safe hover, from the last valid joystick setpoint | 100 ms (issue 5's link-loss budget) |
//! | `autopilot_silent` | `mode` → safe hover, from the injection | `VEHICLE_MAX_AGE_NS` + the same |
//! | `laser_silent`, `laser_checksum` | `mode` → safe hover, from the injection | `LASER_MAX_AGE_NS` + the same |
//!
//! A lasting fault shorter than its detection limit is not expected to be
//! detected: its detection is reported, not judged. A fault's events are
//! looked for from its injection on, up to the next injection that hits the
//! same process (`kill`, `stop`); its safe hover within its [`window_s`]
//! and before any later injection. A `kill` or a detected
//! `stop` must be followed by the restart and the restarted process's first
//! output within its start grace (the contract's `start_grace_ns`, after the
//! first restart delay). Every fault is judged on max |x − x_d| ≤
//! [`MAX_TRACKING_ERROR_M`] and the clearance ≥ r_u (no collision) over
//! [`window_s`]. Detection times have the host's stalls removed (the
//! supervisor's `stall` events), as the failsafe itself counts ages.

use ipc_types::contract::{limits, CONTRACTS};
use ipc_types::SERVICES;
use serde::Serialize;

/// max |x − x_d| around a fault (issue 17: "hold ≤ 10 cm", "|x − x_d| ≤
/// 10 cm") \[m\].
pub const MAX_TRACKING_ERROR_M: f64 = 0.10;
/// The judged window lasts this long after the fault ends (a `kill` ends
/// at once): the restart and the vehicle's settling fall into it \[s\].
pub const WINDOW_AFTER_S: f64 = 1.0;
/// Issue 5's link-loss budget: safe hover within this of the last valid
/// joystick setpoint \[ns\].
pub const LINK_LOSS_BUDGET_NS: u64 = 100_000_000;

/// The process a `kill` or `stop` of scenario target `target` hits. `link`
/// is the vehicle's end of the WiFi link (`uav-link`): the end that runs
/// next to the supervisor on the vehicle, and whose loss cuts the joystick
/// stream to the vehicle.
pub fn process_of(target: &str) -> Option<&'static str> {
    Some(match target {
        "haptic" => "haptic",
        "laser" => "laser",
        "avoidance" => "avoidance",
        "trajectory" => "trajectory",
        "controller" => "controller",
        "link" => "uav-link",
        _ => return None,
    })
}

/// Index of a process in `ipc_types::SERVICES`.
fn service_index(name: &str) -> Option<usize> {
    SERVICES.iter().position(|s| s.name == name)
}

/// One event of the supervisor (an `events.json` record).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Ev<'a> {
    pub t_ns: u64,
    /// The process concerned ("" = supervisor-wide).
    pub service: &'a str,
    /// `exited`, `hung`, `restarted`, `producing`, `mode`, `stall`, …
    pub kind: &'a str,
    /// Mode events: the mode entered (`safe-hover`, `normal`, …).
    pub mode: &'a str,
    /// Mode events: production time of the last valid joystick setpoint.
    pub last_valid_joy_ns: u64,
    /// Producing: `t_ns` of the first output sample.
    pub first_output_ns: u64,
    /// Stall: the gap.
    pub gap_ns: u64,
}

impl<'a> From<&'a failsafe::record::EventRecord> for Ev<'a> {
    /// The judge's view of an `events.json` record.
    fn from(r: &'a failsafe::record::EventRecord) -> Self {
        Ev {
            t_ns: r.t_ns,
            service: &r.service,
            kind: &r.kind,
            mode: &r.mode,
            last_valid_joy_ns: r.last_valid_joy_ns,
            first_output_ns: r.first_output_ns,
            gap_ns: if r.kind == "stall" { r.duration_ns } else { 0 },
        }
    }
}

/// One injected fault as the flight carried it out.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Injection {
    /// Index in the scenario's `faults`.
    pub index: usize,
    pub kind: String,
    pub target: String,
    /// `file:line:col` of the fault in its scenario.
    pub at: String,
    /// Scheduled start and duration \[s\] of the scenario clock.
    pub t_s: f64,
    pub duration_s: f64,
    /// The process hit (`kill`, `stop`), else "".
    pub process: String,
    /// When it was injected (None: it could not be, see `note`).
    pub injected_ns: Option<u64>,
    /// When it ended (SIGCONT, link healed, device back; None: instantaneous
    /// or still on at the end of the flight).
    pub ended_ns: Option<u64>,
    /// What was done, or why it was not.
    pub note: String,
}

/// The figures of the recorded rows over a fault's [`window_s`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Figures {
    /// \[s\] of the scenario clock.
    pub window_s: [f64; 2],
    /// max |x − x_d| \[m\].
    pub max_tracking_error_m: f64,
    /// min distance from the vehicle's centre to an obstacle \[m\].
    pub min_clearance_m: f64,
}

/// The judged window of a fault starting at `t_s` and lasting `duration_s`,
/// in a flight of `flight_s` \[s\]: from its start to [`WINDOW_AFTER_S`]
/// after its end.
pub fn window_s(t_s: f64, duration_s: f64, flight_s: f64) -> [f64; 2] {
    [t_s, (t_s + duration_s + WINDOW_AFTER_S).min(flight_s)]
}

/// [`Figures`] over `window` from rows `(t_s, x, x_d, clearance_m)`.
pub fn figures(
    rows: impl IntoIterator<Item = (f64, [f64; 3], [f64; 3], f64)>,
    window: [f64; 2],
) -> Figures {
    let mut f = Figures {
        window_s: window,
        max_tracking_error_m: 0.0,
        min_clearance_m: f64::INFINITY,
    };
    for (t, x, x_d, c) in rows {
        if t < window[0] || t > window[1] {
            continue;
        }
        let e =
            ((x[0] - x_d[0]).powi(2) + (x[1] - x_d[1]).powi(2) + (x[2] - x_d[2]).powi(2)).sqrt();
        f.max_tracking_error_m = f.max_tracking_error_m.max(e);
        f.min_clearance_m = f.min_clearance_m.min(c);
    }
    f
}

/// One step of a fault's course: the event and how long after its
/// reference it came.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    /// The event's kind (`exited`, `hung`, `mode`, …).
    pub event: String,
    pub t_ns: u64,
    /// Scenario time \[s\].
    pub t_s: f64,
    /// After the reference (the injection; for link and joystick faults'
    /// detection, the last valid joystick setpoint) with the host's stalls
    /// removed \[ms\].
    pub after_ms: f64,
    /// The same on the wall clock \[ms\].
    pub after_wall_ms: f64,
}

/// One fault from injection to recovery.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Course {
    pub index: usize,
    pub kind: String,
    pub target: String,
    pub at: String,
    pub t_s: f64,
    pub duration_s: f64,
    pub process: String,
    pub injected_ns: Option<u64>,
    /// Scenario time of the injection \[s\].
    pub injected_t_s: Option<f64>,
    pub ended_ns: Option<u64>,
    pub note: String,
    /// The supervisor's detection.
    pub detected: Option<Step>,
    /// The detection limit \[ms\]; None: not expected (too short a fault).
    pub detection_limit_ms: Option<f64>,
    /// Restart issued, and the restarted process's first output (from the
    /// injection).
    pub restarted: Option<Step>,
    pub first_output: Option<Step>,
    /// Limit of `first_output` \[ms\] (None: no restart expected).
    pub first_output_limit_ms: Option<f64>,
    /// Safe hover entered after the injection, and left again (from the
    /// injection).
    pub safe_hover: Option<Step>,
    pub normal_again: Option<Step>,
    pub figures: Option<Figures>,
}

/// One check of a fault, as `report::Check` has it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultCheck {
    pub name: String,
    pub value: f64,
    pub limit: String,
    pub pass: bool,
}

/// Time in `[a, b]` the host stood still (the supervisor's `stall` events
/// end at their `t_ns` and last `gap_ns`; one check period of each is the
/// ordinary wait, as the failsafe counts it) \[ns\].
fn stalled_ns(stalls: &[(u64, u64)], a: u64, b: u64) -> u64 {
    let mut s = 0u64;
    for &(end, gap) in stalls {
        if end > a && end <= b {
            let frozen = gap.saturating_sub(limits::CHECK_PERIOD_NS);
            s += frozen.min(end - a);
        }
    }
    s.min(b.saturating_sub(a))
}

/// The slack every detection limit has: one supervisor check, and the
/// longest gap between two checks that is not yet a host stall.
const SLACK_NS: u64 = limits::CHECK_PERIOD_NS + limits::STALL_GAP_NS;

/// Whether another process is pinned to `i`'s CPU (the failsafe then judges
/// a silent `i` hung at its deadline; alone, only after `CPU_STALL_MAX_NS`).
fn has_cpu_neighbour(i: usize) -> bool {
    let s = &SERVICES[i];
    s.rt_priority > 0
        && SERVICES
            .iter()
            .enumerate()
            .any(|(j, o)| j != i && o.rt_priority > 0 && o.cpu == s.cpu)
}

/// The detection limit of a fault \[ns\], None when it is not expected to
/// be detected (unknown process, or a lasting fault shorter than it).
pub fn detection_limit_ns(kind: &str, process: &str, duration_s: f64) -> Option<u64> {
    let dur = (duration_s.max(0.0) * 1e9) as u64;
    let lasting = |limit: u64| (dur > limit).then_some(limit);
    let hang = |i: usize| {
        let c = &CONTRACTS[i];
        let h = if has_cpu_neighbour(i) {
            c.deadline_ns()
        } else {
            c.deadline_ns().max(limits::CPU_STALL_MAX_NS)
        };
        h + SLACK_NS
    };
    match kind {
        "kill" => service_index(process).map(hang),
        "stop" => lasting(hang(service_index(process)?)),
        "link_loss" | "joystick_unplug" => lasting(LINK_LOSS_BUDGET_NS),
        "autopilot_silent" => lasting(limits::VEHICLE_MAX_AGE_NS + SLACK_NS),
        "laser_silent" | "laser_checksum" => lasting(limits::LASER_MAX_AGE_NS + SLACK_NS),
        _ => None,
    }
}

/// The limit of the restarted process's first output after the injection
/// \[ns\]: the detection limit, the first restart delay and the start grace
/// of its contract. None when no restart is expected.
pub fn first_output_limit_ns(kind: &str, process: &str, duration_s: f64) -> Option<u64> {
    if kind != "kill" && kind != "stop" {
        return None;
    }
    let i = service_index(process)?;
    let r = &CONTRACTS[i].restart;
    let det = detection_limit_ns(kind, process, duration_s)?;
    Some(det + r.first_delay_ns + r.start_grace_ns)
}

/// The course of each injected fault through the events (in time order),
/// with the figures of its window (`figures[k]` for `injections[k]`; None:
/// no rows).
pub fn courses(
    injections: &[Injection],
    events: &[Ev],
    figures: &[Option<Figures>],
    t0_ns: u64,
) -> Vec<Course> {
    let stalls: Vec<(u64, u64)> = events
        .iter()
        .filter(|e| e.kind == "stall")
        .map(|e| (e.t_ns, e.gap_ns))
        .collect();
    let scen = |t: u64| (t as f64 - t0_ns as f64) * 1e-9;
    let step = |e: &Ev, t: u64, from: u64| Step {
        event: e.kind.to_string(),
        t_ns: t,
        t_s: scen(t),
        after_ms: (t.saturating_sub(from) - stalled_ns(&stalls, from, t)) as f64 * 1e-6,
        after_wall_ms: t.saturating_sub(from) as f64 * 1e-6,
    };
    let first = |from: u64, until: u64, pred: &dyn Fn(&Ev) -> bool| -> Option<Ev> {
        events
            .iter()
            .find(|e| e.t_ns >= from && e.t_ns < until && pred(e))
            .copied()
    };
    // the next injection after `t` (of process `p` when given)
    let next_after = |t: u64, p: Option<&str>| {
        injections
            .iter()
            .filter(|o| p.is_none_or(|p| o.process == p))
            .filter_map(|o| o.injected_ns)
            .filter(|&o| o > t)
            .min()
            .unwrap_or(u64::MAX)
    };
    injections
        .iter()
        .enumerate()
        .map(|(k, inj)| {
            let p = inj.process.as_str();
            let mut c = Course {
                index: inj.index,
                kind: inj.kind.clone(),
                target: inj.target.clone(),
                at: inj.at.clone(),
                t_s: inj.t_s,
                duration_s: inj.duration_s,
                process: inj.process.clone(),
                injected_ns: inj.injected_ns,
                injected_t_s: inj.injected_ns.map(scen),
                ended_ns: inj.ended_ns,
                note: inj.note.clone(),
                detected: None,
                detection_limit_ms: detection_limit_ns(&inj.kind, p, inj.duration_s)
                    .map(|n| n as f64 * 1e-6),
                restarted: None,
                first_output: None,
                first_output_limit_ms: first_output_limit_ns(&inj.kind, p, inj.duration_s)
                    .map(|n| n as f64 * 1e-6),
                safe_hover: None,
                normal_again: None,
                figures: figures.get(k).copied().flatten(),
            };
            let Some(t) = inj.injected_ns else {
                return c;
            };
            let end = inj.ended_ns.unwrap_or(t).max(t);
            let hover_until = next_after(t, None).min(
                end.saturating_add((WINDOW_AFTER_S * 1e9) as u64)
                    .saturating_add(1),
            );
            let hover = first(t, hover_until, &|e| {
                e.kind == "mode" && e.mode == "safe-hover"
            });
            if let Some(h) = hover {
                c.safe_hover = Some(step(&h, h.t_ns, t));
                let n = first(h.t_ns, u64::MAX, &|e| {
                    e.kind == "mode" && e.mode == "normal"
                });
                if let Some(n) = n {
                    c.normal_again = Some(step(&n, n.t_ns, t));
                }
            }
            match inj.kind.as_str() {
                "kill" | "stop" => {
                    let until = next_after(t, Some(p));
                    let det = first(t, until, &|e| {
                        e.service == p && matches!(e.kind, "exited" | "hung" | "start-timeout")
                    });
                    if let Some(d) = det {
                        c.detected = Some(step(&d, d.t_ns, t));
                        let r = first(d.t_ns, until, &|e| e.service == p && e.kind == "restarted");
                        if let Some(r) = r {
                            c.restarted = Some(step(&r, r.t_ns, t));
                            if let Some(o) =
                                first(r.t_ns, until, &|e| e.service == p && e.kind == "producing")
                            {
                                let at = if o.first_output_ns > 0 {
                                    o.first_output_ns
                                } else {
                                    o.t_ns
                                };
                                c.first_output = Some(step(&o, at, t));
                            }
                        }
                    }
                }
                "link_loss" | "joystick_unplug" => {
                    if let Some(h) = hover {
                        // issue 5: from the last valid setpoint
                        let from = if h.last_valid_joy_ns > 0 {
                            h.last_valid_joy_ns.min(h.t_ns)
                        } else {
                            t
                        };
                        c.detected = Some(step(&h, h.t_ns, from));
                    }
                }
                _ => {
                    if let Some(h) = hover {
                        c.detected = Some(step(&h, h.t_ns, t));
                    }
                }
            }
            c
        })
        .collect()
}

/// Rounds to 1e-6, as the flight's other checks.
fn r6(v: f64) -> f64 {
    if v.is_finite() {
        (v * 1e6).round() / 1e6
    } else {
        v
    }
}

/// The checks of every course; `r_u_m` is the vehicle's radius (Table 1):
/// a clearance below it is a collision.
pub fn checks(courses: &[Course], r_u_m: f64) -> Vec<FaultCheck> {
    let mut out = Vec::new();
    for c in courses {
        let name = |what: &str| format!("fault{}_{}_{}_{what}", c.index, c.kind, c.target);
        let Some(_) = c.injected_ns else {
            out.push(FaultCheck {
                name: name("injected"),
                value: 0.0,
                limit: format!(">= 1 ({})", c.note),
                pass: false,
            });
            continue;
        };
        if let Some(lim) = c.detection_limit_ms {
            let v = c.detected.as_ref().map_or(f64::INFINITY, |d| d.after_ms);
            out.push(FaultCheck {
                name: name("detection_ms"),
                value: r6(v),
                limit: format!("<= {lim}"),
                pass: v <= lim,
            });
        }
        if let Some(lim) = c.first_output_limit_ms {
            // judged where a restart is expected: every kill, a detected stop
            if c.kind == "kill" || c.detection_limit_ms.is_some() {
                let v = c
                    .first_output
                    .as_ref()
                    .map_or(f64::INFINITY, |d| d.after_ms);
                out.push(FaultCheck {
                    name: name("first_output_ms"),
                    value: r6(v),
                    limit: format!("<= {lim}"),
                    pass: v <= lim,
                });
            }
        }
        let (err, clear) = c.figures.map_or((f64::INFINITY, f64::NEG_INFINITY), |f| {
            (f.max_tracking_error_m, f.min_clearance_m)
        });
        out.push(FaultCheck {
            name: name("max_tracking_error_m"),
            value: r6(err),
            limit: format!("<= {MAX_TRACKING_ERROR_M}"),
            pass: err <= MAX_TRACKING_ERROR_M,
        });
        out.push(FaultCheck {
            name: name("min_clearance_m"),
            value: r6(clear),
            limit: format!(">= {r_u_m}"),
            pass: clear >= r_u_m,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn inj(kind: &str, target: &str, t_ns: u64, duration_s: f64) -> Injection {
        Injection {
            index: 0,
            kind: kind.into(),
            target: target.into(),
            at: "f.toml:3:8".into(),
            t_s: t_ns as f64 * 1e-9,
            duration_s,
            process: process_of(target).unwrap_or("").into(),
            injected_ns: Some(t_ns),
            ended_ns: None,
            note: String::new(),
        }
    }

    fn ev<'a>(t_ns: u64, service: &'a str, kind: &'a str) -> Ev<'a> {
        Ev {
            t_ns,
            service,
            kind,
            ..Ev::default()
        }
    }

    fn fig(err: f64, clear: f64) -> Option<Figures> {
        Some(Figures {
            window_s: [0.0, 1.0],
            max_tracking_error_m: err,
            min_clearance_m: clear,
        })
    }

    #[test]
    fn a_kill_is_followed_through_exit_restart_and_first_output() {
        let t = 6_000 * MS;
        let events = [
            ev(t - 5 * MS, "avoidance", "producing"), // before: not this fault's
            ev(t + 2 * MS, "avoidance", "exited"),
            ev(t + 2 * MS, "avoidance", "restarted"),
            Ev {
                first_output_ns: t + 150 * MS,
                ..ev(t + 152 * MS, "avoidance", "producing")
            },
        ];
        let c = courses(
            &[inj("kill", "avoidance", t, 0.0)],
            &events,
            &[fig(0.03, 0.9)],
            0,
        );
        let c0 = &c[0];
        assert_eq!(c0.detected.as_ref().unwrap().event, "exited");
        assert!((c0.detected.as_ref().unwrap().after_ms - 2.0).abs() < 1e-9);
        assert!((c0.first_output.as_ref().unwrap().after_ms - 150.0).abs() < 1e-9);
        assert_eq!(c0.injected_t_s, Some(6.0));
        let k = checks(&c, 0.5);
        let names: Vec<&str> = k.iter().map(|k| k.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "fault0_kill_avoidance_detection_ms",
                "fault0_kill_avoidance_first_output_ms",
                "fault0_kill_avoidance_max_tracking_error_m",
                "fault0_kill_avoidance_min_clearance_m"
            ]
        );
        assert!(k.iter().all(|k| k.pass), "{k:?}");
        // a collision and a large excursion fail
        let c = courses(
            &[inj("kill", "avoidance", t, 0.0)],
            &events,
            &[fig(0.2, 0.4)],
            0,
        );
        let k = checks(&c, 0.5);
        assert!(!k[2].pass && !k[3].pass, "{k:?}");
    }

    #[test]
    fn a_missing_detection_or_restart_fails_and_a_late_one_too() {
        let t = 1_000 * MS;
        let c = courses(
            &[inj("kill", "trajectory", t, 0.0)],
            &[],
            &[fig(0.0, 1.0)],
            0,
        );
        let k = checks(&c, 0.5);
        assert!(!k[0].pass && k[0].value.is_infinite(), "{k:?}");
        assert!(!k[1].pass, "{k:?}");
        // 30 ms to see the exit: past the trajectory's hang deadline (3
        // periods of 5 ms, one check and the stall threshold: 25 ms)
        assert_eq!(detection_limit_ns("kill", "trajectory", 0.0), Some(25 * MS));
        let events = [ev(t + 30 * MS, "trajectory", "exited")];
        let k = checks(
            &courses(
                &[inj("kill", "trajectory", t, 0.0)],
                &events,
                &[fig(0.0, 1.0)],
                0,
            ),
            0.5,
        );
        assert!(!k[0].pass, "{k:?}");
        // unless the host stood still for 25 ms of it (a `stall` event)
        let events = [
            Ev {
                gap_ns: 27 * MS,
                ..ev(t + 28 * MS, "", "stall")
            },
            ev(t + 30 * MS, "trajectory", "exited"),
        ];
        let c = courses(
            &[inj("kill", "trajectory", t, 0.0)],
            &events,
            &[fig(0.0, 1.0)],
            0,
        );
        let d = c[0].detected.as_ref().unwrap();
        assert!((d.after_ms - 5.0).abs() < 1e-9, "{d:?}");
        assert!((d.after_wall_ms - 30.0).abs() < 1e-9, "{d:?}");
        assert!(checks(&c, 0.5)[0].pass);
        // a later fault's events are not this one's
        let mut second = inj("kill", "trajectory", t + 20 * MS, 0.0);
        second.index = 1;
        let c = courses(
            &[inj("kill", "trajectory", t, 0.0), second],
            &[ev(t + 30 * MS, "trajectory", "exited")],
            &[fig(0.0, 1.0), fig(0.0, 1.0)],
            0,
        );
        assert!(c[0].detected.is_none(), "{:?}", c[0]);
        assert!(c[1].detected.is_some(), "{:?}", c[1]);
    }

    #[test]
    fn a_fault_that_could_not_be_injected_fails_its_check() {
        let mut i = inj("kill", "laser", 1_000 * MS, 0.0);
        i.injected_ns = None;
        i.note = "laser was not running".into();
        let k = checks(&courses(&[i], &[], &[None], 0), 0.5);
        assert_eq!(k.len(), 1);
        assert_eq!(k[0].name, "fault0_kill_laser_injected");
        assert!(!k[0].pass && k[0].limit.contains("not running"), "{k:?}");
    }

    #[test]
    fn a_stop_is_judged_at_the_deadline_and_only_when_it_lasts_past_it() {
        // trajectory: 3 periods of 5 ms
        let lim = detection_limit_ns("stop", "trajectory", 2.0).unwrap();
        assert_eq!(lim, 15 * MS + SLACK_NS);
        assert_eq!(detection_limit_ns("stop", "trajectory", 0.010), None);
        // the laser driver is judged by its 5 Hz health: 24 scan periods
        assert_eq!(
            detection_limit_ns("stop", "laser", 2.0),
            Some(600 * MS + SLACK_NS)
        );
        let t = 8_500 * MS;
        let events = [
            ev(t + 14 * MS, "trajectory", "hung"),
            ev(t + 20 * MS, "trajectory", "restarted"),
            Ev {
                first_output_ns: t + 120 * MS,
                ..ev(t + 121 * MS, "trajectory", "producing")
            },
        ];
        let c = courses(
            &[inj("stop", "trajectory", t, 2.0)],
            &events,
            &[fig(0.01, 1.0)],
            0,
        );
        assert_eq!(c[0].detected.as_ref().unwrap().event, "hung");
        let k = checks(&c, 0.5);
        assert!(k.iter().all(|k| k.pass), "{k:?}");
        // too short to be a hang: neither detection nor restart judged
        let k = checks(
            &courses(
                &[inj("stop", "trajectory", t, 0.005)],
                &[],
                &[fig(0.01, 1.0)],
                0,
            ),
            0.5,
        );
        assert_eq!(k.len(), 2, "{k:?}");
    }

    #[test]
    fn link_loss_is_judged_from_the_last_valid_setpoint() {
        let t = 5_000 * MS;
        let hover = Ev {
            mode: "safe-hover",
            last_valid_joy_ns: t - MS,
            ..ev(t + 60 * MS, "", "mode")
        };
        let normal = Ev {
            mode: "normal",
            ..ev(t + 2_500 * MS, "", "mode")
        };
        let c = courses(
            &[inj("link_loss", "link", t, 1.0)],
            &[hover, normal],
            &[fig(0.05, 1.0)],
            0,
        );
        let d = c[0].detected.as_ref().unwrap();
        assert!((d.after_ms - 61.0).abs() < 1e-9, "{d:?}");
        assert!((c[0].normal_again.as_ref().unwrap().after_ms - 2500.0).abs() < 1e-9);
        let k = checks(&c, 0.5);
        assert_eq!(k[0].name, "fault0_link_loss_link_detection_ms");
        assert!(k.iter().all(|k| k.pass), "{k:?}");
        // later than 100 ms after the last valid setpoint fails
        let late = Ev {
            t_ns: t + 120 * MS,
            ..hover
        };
        let k = checks(
            &courses(
                &[inj("link_loss", "link", t, 1.0)],
                &[late],
                &[fig(0.05, 1.0)],
                0,
            ),
            0.5,
        );
        assert!(!k[0].pass, "{k:?}");
        // a 50 ms partition is not expected to be noticed
        assert_eq!(detection_limit_ns("link_loss", "", 0.05), None);
    }

    #[test]
    fn device_faults_are_detected_as_safe_hover_within_the_stream_age() {
        assert_eq!(
            detection_limit_ns("laser_silent", "", 1.0),
            Some(limits::LASER_MAX_AGE_NS + SLACK_NS)
        );
        assert_eq!(
            detection_limit_ns("autopilot_silent", "", 1.0),
            Some(limits::VEHICLE_MAX_AGE_NS + SLACK_NS)
        );
        assert_eq!(detection_limit_ns("autopilot_silent", "", 0.1), None);
        let t = 3_000 * MS;
        let hover = Ev {
            mode: "safe-hover",
            ..ev(t + 90 * MS, "", "mode")
        };
        let c = courses(
            &[inj("laser_silent", "laser", t, 1.0)],
            &[hover],
            &[fig(0.0, 1.0)],
            0,
        );
        assert!(checks(&c, 0.5)[0].pass);
        assert_eq!(c[0].first_output_limit_ms, None);
        // a safe hover past the fault's window is another story
        let mut i = inj("laser_silent", "laser", t, 1.0);
        i.ended_ns = Some(t + 1_000 * MS);
        let late = Ev {
            mode: "safe-hover",
            ..ev(t + 2_100 * MS, "", "mode")
        };
        let c = courses(&[i], &[late], &[fig(0.0, 1.0)], 0);
        assert!(
            c[0].safe_hover.is_none() && c[0].detected.is_none(),
            "{:?}",
            c[0]
        );
        assert!(!checks(&c, 0.5)[0].pass);
    }

    #[test]
    fn the_window_and_its_figures() {
        assert_eq!(window_s(6.0, 0.0, 14.0), [6.0, 7.0]);
        assert_eq!(window_s(13.5, 2.0, 14.0), [13.5, 14.0]);
        let rows = (0..100).map(|k| {
            let t = k as f64 * 0.1;
            let err = if (6.0..=7.0).contains(&t) { 0.05 } else { 0.5 };
            (t, [err, 0.0, 0.0], [0.0; 3], 2.0 - t * 0.1)
        });
        let f = figures(rows, [6.0, 7.0]);
        assert!((f.max_tracking_error_m - 0.05).abs() < 1e-12, "{f:?}");
        assert!((f.min_clearance_m - 1.3).abs() < 1e-9, "{f:?}");
        assert_eq!(process_of("link"), Some("uav-link"));
        assert_eq!(process_of("joystick"), None);
    }
}
