//! `haptop record`, `haptop plot` and `haptop replay`: the flight recorder
//! (services/recorder) from the front command.
//!
//! - `record` runs the recorder in the foreground (`haptop-recorder`'s
//!   library, same flags).
//! - `plot` rebuilds the flight-core report of a recording: the rows the
//!   simulator records (`sim::report::Row`) are rebuilt from the recorded
//!   VehicleState (the time base), TrajectorySetpoint, JoystickSetpoint,
//!   HapticState, DeviceState, ObstacleVelocity and AttitudeCommand
//!   samples, and the simulator's own report code draws them:
//!   `plot.svg` (Fig. 7 for a wall scenario, the Fig. 8-style top view
//!   otherwise), `timeseries.csv` and `summary.json` with the scenario's
//!   checks.
//! - `replay` re-runs a service over a recording (`recorder::replay`).

use anyhow::{anyhow, Context, Result};
use clap::Args;
use ipc_types::*;
use recorder::{Rec, Recording};
use sim::report::{Row, Summary};
use sim::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub use recorder::cli::{RecordArgs, ReplayArgs};

/// Runs the recorder until SIGTERM/SIGINT.
pub fn record(a: RecordArgs) -> ExitCode {
    recorder::cli::record_main(&a)
}

/// Re-runs a service over a recording.
pub fn replay(a: ReplayArgs) -> ExitCode {
    recorder::cli::replay_main(&a)
}

/// Redraw the flight-core figures from a recording.
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// MCAP files, or a recording directory (all its files, in order).
    #[arg(required = true)]
    pub recording: Vec<PathBuf>,
    /// Output directory for plot.svg, timeseries.csv and summary.json.
    #[arg(long, default_value = "plot")]
    pub out: PathBuf,
    /// The flown scenario (built-in name or TOML file), for its world and
    /// checks. Default: the recording's attached `*.toml` scenario, else
    /// its `scenario` metadata, else an empty world.
    #[arg(long)]
    pub scenario: Option<String>,
}

/// Where the scenario of a recording comes from.
fn scenario_of(a: &PlotArgs, rec: &Recording, first_x: [f64; 3], span_s: f64) -> Result<Scenario> {
    let load = |n: &str| Scenario::load(n).map_err(|e| anyhow!("{e}"));
    if let Some(n) = &a.scenario {
        return load(n);
    }
    for (name, _media, data) in &rec.attachments {
        if name.ends_with(".toml") {
            if let Ok(text) = std::str::from_utf8(data) {
                if let Ok(s) = Scenario::from_toml_str(text, name) {
                    return Ok(s);
                }
            }
        }
    }
    if let Some(n) = rec.metadata.get("scenario") {
        return load(n);
    }
    // an empty world: the figures without obstacles or checks
    let x = if first_x.iter().all(|v| v.is_finite()) {
        first_x
    } else {
        [0.0, 0.0, -1.0]
    };
    let text = format!(
        "name = \"recording\"\nduration_s = {}\n[vehicle]\nstart_m = [{:?}, {:?}, {:?}]\nyaw_deg = 0.0\n[checks]\nsuite = \"none\"\n",
        span_s.clamp(1.0, 600.0),
        x[0],
        x[1],
        x[2]
    );
    Scenario::from_toml_str(&text, "recording").map_err(|e| anyhow!("{e}"))
}

/// The latest sample of a topic at each row time.
struct Latest<T> {
    recs: Vec<Rec<T>>,
    i: usize,
}

impl<T: Copy + Default> Latest<T> {
    fn new(mut recs: Vec<Rec<T>>) -> Self {
        recs.sort_by_key(|r| r.publish_time);
        Latest { recs, i: 0 }
    }
    /// The newest sample stamped at or before `t_ns` (all-zero if none).
    fn at(&mut self, t_ns: u64) -> Option<T> {
        while self.i < self.recs.len() && self.recs[self.i].publish_time <= t_ns {
            self.i += 1;
        }
        self.i.checked_sub(1).map(|k| self.recs[k].sample)
    }
}

/// The simulator's rows, rebuilt from a recording: one per VehicleState
/// once a TrajectorySetpoint exists, each with the newest sample of the
/// other topics stamped at or before it.
pub fn rows_of(rec: &mut Recording, world: Option<&Scenario>) -> Vec<Row> {
    let mut veh = rec.samples::<VehicleState>();
    veh.sort_by_key(|r| r.publish_time);
    let mut tr = Latest::new(rec.samples::<TrajectorySetpoint>());
    let mut sp = Latest::new(rec.samples::<JoystickSetpoint>());
    let mut hs = Latest::new(rec.samples::<HapticState>());
    let mut dev = Latest::new(rec.samples::<DeviceState>());
    let mut ob = Latest::new(rec.samples::<ObstacleVelocity>());
    let mut at = Latest::new(rec.samples::<AttitudeCommand>());
    let Some(t0) = veh.first().map(|r| r.publish_time) else {
        return Vec::new();
    };
    let mut rows = Vec::with_capacity(veh.len());
    for v in &veh {
        let t = v.publish_time;
        // the time axis starts with the first vehicle state (the flight's
        // start when the recorder ran first); rows begin once x_d exists
        let t_s = (t - t0) as f64 * 1e-9;
        let Some(trs) = tr.at(t) else {
            continue;
        };
        let s = &v.sample;
        let q = haptop_core::quat_wxyz(s.q_wxyz);
        let eta = q * haptop_core::v3([0.0, 0.0, 1.0]);
        let sps = sp.at(t).unwrap_or_default();
        let hss = hs.at(t).unwrap_or_default();
        let obs = ob.at(t).unwrap_or_default();
        let q_m = dev.at(t).map(|d| d.q_m).unwrap_or(sps.q_m);
        let eta_err_deg = at
            .at(t)
            .map(|a| {
                eta.dot(&haptop_core::v3(a.eta_d))
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees()
            })
            .unwrap_or(0.0);
        let clear = |p: [f64; 3]| {
            world
                .map(|w| w.world.clearance_m([p[0], p[1]], t_s))
                .unwrap_or(f64::INFINITY)
        };
        rows.push(Row {
            t_s,
            x: s.x_m,
            v: s.v_mps,
            yaw: haptop_core::yaw_of(&q),
            x_d: trs.x_d_m,
            v_d: trs.v_d_mps,
            a_d: trs.a_d_mps2,
            yaw_d: trs.yaw_d_rad,
            x_r: sps.x_r_m,
            xd_r: sps.xd_r_mps,
            v_ob_hat: trs.v_ob_hat_mps,
            v_ob: obs.v_ob_mps,
            eta_err_deg,
            f_ob: hss.f_ob_n,
            f_err: hss.f_err_n,
            f_mem: hss.f_mem_n,
            force: hss.force_n,
            q_m,
            clearance_m: clear(s.x_m),
            sp_clearance_m: clear(trs.x_d_m),
            mode: trs.mode,
            hold: obs.hold_translation,
        });
    }
    rows
}

fn plot_dir(a: &PlotArgs, out: &Path) -> Result<ExitCode> {
    let wanted = [
        VEHICLE_STATE.name,
        TRAJECTORY_SETPOINT.name,
        JOYSTICK_SETPOINT.name,
        HAPTIC_STATE.name,
        DEVICE_STATE.name,
        OBSTACLE_VELOCITY.name,
        ATTITUDE_COMMAND.name,
    ];
    let mut rec =
        Recording::read(&a.recording, |t| wanted.contains(&t)).map_err(|e| anyhow!("{e}"))?;
    let first = rec.samples::<VehicleState>();
    let (first_x, span_s) = match (first.first(), first.last()) {
        (Some(f), Some(l)) => (
            f.sample.x_m,
            (l.publish_time.saturating_sub(f.publish_time)) as f64 * 1e-9,
        ),
        _ => {
            return Err(anyhow!(
                "the recording has no {} samples: nothing to plot",
                VEHICLE_STATE.name
            ))
        }
    };
    drop(first);
    let s = scenario_of(a, &rec, first_x, span_s)?;
    let rows = rows_of(&mut rec, Some(&s));
    for w in &rec.warnings {
        eprintln!("haptop plot: warning: {w}");
    }
    let cp = sim::check_params(&sim::flight::FlightParams::default());
    let summary = Summary::compute(&s, "recording", &rows, &cp);
    sim::report::write_outputs(out, &s, &summary, &rows, &cp)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "plotted {} rows ({:.1} s) of scenario {} from {} file(s): {} (checks: {})",
        rows.len(),
        summary.duration_s,
        s.name,
        rec.files.len(),
        out.join("plot.svg").display(),
        if summary.pass { "pass" } else { "FAIL" }
    );
    Ok(ExitCode::SUCCESS)
}

/// `haptop plot`.
pub fn plot(a: PlotArgs) -> Result<ExitCode> {
    let out = a.out.clone();
    plot_dir(&a, &out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use recorder::sink::{Sink, SinkOptions};

    #[test]
    fn latest_is_the_newest_sample_at_or_before_a_time() {
        let r = |t, v| Rec {
            log_time: 0,
            publish_time: t,
            sample: v,
        };
        let mut l = Latest::new(vec![r(20, 2u32), r(10, 1u32)]);
        assert_eq!(l.at(5), None);
        assert_eq!(l.at(10), Some(1));
        assert_eq!(l.at(19), Some(1));
        assert_eq!(l.at(25), Some(2));
    }

    /// A recording written by the recorder's sink (no IPC needed): the
    /// vehicle and its setpoint approach the Fig. 7 wall; `plot` draws
    /// Fig. 7 from it with the simulator's report code.
    #[test]
    fn a_recorded_wall_approach_is_plotted_as_fig7() {
        let dir = std::env::temp_dir().join(format!("haptop_plot_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let rec_dir = dir.join("rec");
        let mut sink = Sink::new(SinkOptions {
            out_dir: rec_dir.clone(),
            chunk_kib: 256,
            chunk_ms: 1000,
            rotate_mib: 0.0,
            rotate_s: 0,
            zstd_level: 1,
            metadata: [("scenario".to_string(), "wall".to_string())].into(),
            attachments: vec![],
        })
        .unwrap();
        let ti = |name: &str| ALL_TOPICS.iter().position(|t| t.name == name).unwrap();
        let t0 = 1_000_000_000u64;
        for k in 0..3000u64 {
            let t = t0 + k * 1_000_000;
            let x = -3.0 + 0.8 * (k as f64 / 3000.0).min(1.0) * 2.0;
            let v = VehicleState {
                t_ns: t,
                seq: k + 1,
                x_m: [x - 0.02, 0.0, -1.0],
                v_mps: [0.5, 0.0, 0.0],
                q_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..VehicleState::zeroed()
            };
            sink.write(ti(VEHICLE_STATE.name), t + 1000, t, &v);
            if k % 5 == 0 {
                let s = TrajectorySetpoint {
                    t_ns: t,
                    seq: k / 5 + 1,
                    x_d_m: [x, 0.0, -1.0],
                    v_d_mps: [0.5, 0.0, 0.0],
                    mode: 1,
                    ..TrajectorySetpoint::zeroed()
                };
                sink.write(ti(TRAJECTORY_SETPOINT.name), t + 1000, t, &s);
            }
        }
        sink.finish("finished");
        let out = dir.join("plot");
        let a = PlotArgs {
            recording: vec![rec_dir.clone()],
            out: out.clone(),
            scenario: None,
        };
        assert_eq!(plot(a).unwrap(), ExitCode::SUCCESS);
        let svg = std::fs::read_to_string(out.join("plot.svg")).unwrap();
        assert!(
            svg.contains("paper Fig. 7"),
            "the wall scenario from the metadata"
        );
        let csv = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + 300, "every 10th of 3000 rows");
        assert!(csv
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("0.000000,-3.020000"));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["scenario"], "wall");
        assert_eq!(summary["mode"], "recording");
        // 1 m from the wall at x = 1 m at the end: the clearance is the world's
        assert!((summary["min_setpoint_clearance_m"].as_f64().unwrap() - 2.4).abs() < 0.01);
        // without metadata or --scenario: an empty world, the top view
        let a = PlotArgs {
            recording: vec![rec_dir],
            out: out.clone(),
            scenario: Some("hallway".into()),
        };
        plot(a).unwrap();
        let svg = std::fs::read_to_string(out.join("plot.svg")).unwrap();
        assert!(svg.contains("top view"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
