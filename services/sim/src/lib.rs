//! The world that stands in for the real one: vehicle physics (2), the LL
//! autopilot (19)(17)(16), the Hokuyo, the haptic device (1) with an operator's
//! hand, and the world's obstacles. Plus the deterministic in-process flight
//! and the flight reports shared by both flight modes.

pub mod autopilot;
pub mod fault_checks;
pub mod flight;
pub mod hokuyo;
pub mod joystick;
pub mod laser;
pub mod mav_autopilot;
pub mod plot;
pub mod report;
pub mod scenario;
pub mod software;
pub mod vehicle;
pub mod world;

use report::{CheckParams, Summary};

/// Table 1 numbers the checks judge against, from the flight's parameters.
pub fn check_params(p: &flight::FlightParams) -> CheckParams {
    CheckParams {
        d_star_m: p.avoidance.d_star_m,
        d_crit_m: p.avoidance.d_crit_m,
        r_u_m: p.avoidance.r_u_m,
        v_max_mps: p.trajectory.v_max_mps,
    }
}

/// Flies a scenario in process and returns its summary (the scenario's
/// checks and those of its injected faults) and the flight.
pub fn fly_in_process(
    s: scenario::Scenario,
    p: flight::FlightParams,
    progress: impl FnMut(f64),
) -> (Summary, flight::Flight) {
    let cp = check_params(&p);
    let mut f = flight::Flight::new(s, p);
    f.run(progress);
    let mut summary = Summary::compute(&f.world.scenario, "in-process", &f.rec.rows, &cp);
    let (_, checks) = f.judge_faults(cp.r_u_m);
    summary.add_fault_checks(&checks);
    (summary, f)
}

/// Writes what an in-process flight leaves behind: summary.json,
/// timeseries.csv, plot.svg and events.json (the events, and each injected
/// fault's course and checks, as the multi-process flight writes them).
pub fn write_in_process_outputs(
    dir: &std::path::Path,
    f: &flight::Flight,
    summary: &Summary,
    cp: &CheckParams,
) -> std::io::Result<()> {
    report::write_outputs(dir, &f.world.scenario, summary, &f.rec.rows, cp)?;
    let (courses, checks) = f.judge_faults(cp.r_u_m);
    let j = serde_json::json!({
        "scenario_t0_ns": f.started_ns.unwrap_or(software::T0_NS),
        "safe_hover_events": f.sw.v.supervisor.latest.map_or(0, |s| s.safe_hover_events),
        "events": f.event_records(),
        "faults": courses,
        "fault_checks": checks,
    });
    let json = serde_json::to_string_pretty(&j).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("events.json"), json + "\n")
}
