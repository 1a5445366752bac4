//! What a flight leaves behind: the recorded signals, `summary.json` with the
//! scenario's checks, `timeseries.csv`, and `plot.svg` (Fig. 7 panels for the
//! wall, a Fig. 8-style top view for the others).
//!
//! Both the in-process and the multi-process flight fill a [`Recorder`] with
//! one [`Row`] per millisecond from the world's ground truth and the flight
//! software's published outputs, and call [`Summary::compute`].

use crate::scenario::Scenario;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One instant of a flight. Positions NED \[m\], velocities \[m/s\], forces \[N\].
#[derive(Debug, Clone, Copy, Default)]
pub struct Row {
    pub t_s: f64,
    /// Vehicle position x and velocity ẋ.
    pub x: [f64; 3],
    pub v: [f64; 3],
    /// Vehicle yaw \[rad\].
    pub yaw: f64,
    /// Reference trajectory x_d, ẋ_d, ẍ_d (6) and yaw reference.
    pub x_d: [f64; 3],
    pub v_d: [f64; 3],
    pub a_d: [f64; 3],
    pub yaw_d: f64,
    /// Joystick reference x_r and ẋ_r (3).
    pub x_r: [f64; 3],
    pub xd_r: [f64; 3],
    /// Filtered obstacle velocity v̂_ob (5) and raw v_ob (8).
    pub v_ob_hat: [f64; 3],
    pub v_ob: [f64; 3],
    /// Angle between η = R e3 and η_d \[deg\].
    pub eta_err_deg: f64,
    /// Haptic forces (11)(12)(Fig. 5) and the total command.
    pub f_ob: [f64; 3],
    pub f_err: [f64; 3],
    pub f_mem: [f64; 3],
    pub force: [f64; 3],
    /// Joystick end effector q_m \[m\].
    pub q_m: [f64; 3],
    /// Distance from the vehicle's centre / from x_d to the nearest surface.
    pub clearance_m: f64,
    pub sp_clearance_m: f64,
    /// Flight mode (ipc Mode as u8) and the blind-spot hold flag.
    pub mode: u8,
    pub hold: u8,
}

/// The flight's recorded rows.
#[derive(Debug, Default, Clone)]
pub struct Recorder {
    pub rows: Vec<Row>,
}

impl Recorder {
    pub fn push(&mut self, r: Row) {
        self.rows.push(r);
    }
}

/// One named check of a scenario.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Check {
    pub name: String,
    pub value: f64,
    /// Human-readable limit, e.g. "<= 0.01" or "in [4.7, 5.3]".
    pub limit: String,
    pub pass: bool,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub mode: String,
    pub duration_s: f64,
    pub min_clearance_m: f64,
    pub min_setpoint_clearance_m: f64,
    pub collision: bool,
    pub max_tracking_error_m: f64,
    pub checks: Vec<Check>,
    pub pass: bool,
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
fn norm2(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// Rounds to 1e-6 so that summaries compare byte for byte and read cleanly.
fn r6(v: f64) -> f64 {
    if v.is_finite() {
        (v * 1e6).round() / 1e6
    } else {
        v
    }
}

struct Checks<'a> {
    out: Vec<Check>,
    _s: &'a Scenario,
}

impl Checks<'_> {
    fn le(&mut self, name: &str, value: f64, max: f64) {
        self.out.push(Check {
            name: name.into(),
            value: r6(value),
            limit: format!("<= {max}"),
            pass: value <= max,
        });
    }
    fn ge(&mut self, name: &str, value: f64, min: f64) {
        self.out.push(Check {
            name: name.into(),
            value: r6(value),
            limit: format!(">= {min}"),
            pass: value >= min,
        });
    }
    fn within(&mut self, name: &str, value: f64, lo: f64, hi: f64) {
        self.out.push(Check {
            name: name.into(),
            value: r6(value),
            limit: format!("in [{lo}, {hi}]"),
            pass: value >= lo && value <= hi,
        });
    }
}

/// Table 1 values used by the checks (the checks judge the paper's numbers).
pub struct CheckParams {
    pub d_star_m: f64,
    pub d_crit_m: f64,
    pub r_u_m: f64,
    pub v_max_mps: f64,
}

impl Summary {
    /// Computes the summary and the scenario's checks from a recording.
    pub fn compute(s: &Scenario, mode: &str, rows: &[Row], cp: &CheckParams) -> Summary {
        let mut min_c = f64::INFINITY;
        let mut min_sc = f64::INFINITY;
        let mut max_te: f64 = 0.0;
        for r in rows {
            min_c = min_c.min(r.clearance_m);
            min_sc = min_sc.min(r.sp_clearance_m);
            max_te = max_te.max(norm(sub(r.x, r.x_d)));
        }
        let collision = min_c < cp.r_u_m;
        let mut c = Checks {
            out: Vec::new(),
            _s: s,
        };
        c.ge("min_clearance_m", min_c, cp.r_u_m);
        let release = s.release_time_s();
        match s.checks.suite.as_str() {
            "wall" => wall_checks(&mut c, rows, cp, release),
            "hallway" => hallway_checks(&mut c, s, rows, cp, release),
            "moving-person" => {
                let x0 = rows.first().map(|r| r.x).unwrap_or_default();
                let backed = rows.iter().map(|r| norm2(sub(r.x, x0))).fold(0.0, f64::max);
                c.ge("max_retreat_m", backed, 0.3);
            }
            "gust" => {
                let (a, b) = s.wind_window_s();
                let f = rows
                    .iter()
                    .filter(|r| r.t_s >= a && r.t_s <= b + 1.0)
                    .map(|r| norm(r.f_err))
                    .fold(0.0, f64::max);
                c.ge("max_f_err_during_gust_n", f, GUST_F_ERR_MIN_N);
            }
            "reverse" => {
                let mut worst: f64 = 0.0;
                for r in rows {
                    if norm2(r.v) > 0.05 {
                        let bearing = r.v[1].atan2(r.v[0]);
                        let e = haptop_core::wrap_pi(bearing - r.yaw).abs().to_degrees();
                        worst = worst.max(e);
                    }
                }
                c.le("max_velocity_bearing_off_heading_deg", worst, 90.0);
                let moved = rows
                    .last()
                    .map(|r| norm2(sub(r.x, rows[0].x)))
                    .unwrap_or(0.0);
                c.ge("distance_flown_m", moved, 0.5);
            }
            "corner" => {
                c.ge("min_setpoint_clearance_m", min_sc, cp.d_crit_m - 0.1);
            }
            _ => {}
        }
        let pass = !collision && c.out.iter().all(|k| k.pass);
        Summary {
            scenario: s.name.clone(),
            mode: mode.into(),
            duration_s: r6(rows.last().map(|r| r.t_s).unwrap_or(0.0)),
            min_clearance_m: r6(min_c),
            min_setpoint_clearance_m: r6(min_sc),
            collision,
            max_tracking_error_m: r6(max_te),
            checks: c.out,
            pass,
        }
    }

    /// Adds the checks of the injected faults (`crate::fault_checks`):
    /// the flight passes only if they pass too.
    pub fn add_fault_checks(&mut self, checks: &[crate::fault_checks::FaultCheck]) {
        for c in checks {
            self.checks.push(Check {
                name: c.name.clone(),
                value: c.value,
                limit: c.limit.clone(),
                pass: c.pass,
            });
            self.pass &= c.pass;
        }
    }

    pub fn check(&self, name: &str) -> Option<&Check> {
        self.checks.iter().find(|c| c.name == name)
    }
}

/// The operator must feel a gust: |F_err| at least this during it \[N\].
pub const GUST_F_ERR_MIN_N: f64 = 0.3;

/// Fig. 7 checks (issue 2, "wall").
fn wall_checks(c: &mut Checks, rows: &[Row], cp: &CheckParams, release: Option<f64>) {
    let release = release.unwrap_or(f64::INFINITY);
    let cross = rows.iter().find(|r| r.sp_clearance_m < cp.d_star_m);
    let t_cross = cross.map(|r| r.t_s).unwrap_or(f64::NAN);
    c.within("t_cross_d_star_s", t_cross, 4.7, 5.3);
    // While pushed after the crossing, the setpoint's distance never grows by more than 1 cm.
    let mut best = f64::INFINITY;
    let mut growth: f64 = 0.0;
    for r in rows.iter().filter(|r| r.t_s >= t_cross && r.t_s < release) {
        best = best.min(r.sp_clearance_m);
        growth = growth.max(r.sp_clearance_m - best);
    }
    c.le("push_distance_growth_m", growth, 0.01);
    let rest_speed = rows
        .iter()
        .filter(|r| r.t_s >= 7.0 && r.t_s < release)
        .map(|r| norm(r.v_d))
        .fold(0.0, f64::max);
    c.le("max_setpoint_speed_7s_to_release_mps", rest_speed, 0.02);
    let rest = rows
        .iter()
        .rev()
        .find(|r| r.t_s < release)
        .map(|r| r.sp_clearance_m)
        .unwrap_or(f64::NAN);
    // The paper reports d_crit; pushed slower than v_max it rests where χ(d) equals the push.
    c.within("rest_distance_m", rest, cp.d_crit_m - 0.02, cp.d_star_m);
    // After the release the setpoint returns to d_* ± 5 cm within 3 s (and stays).
    let settled = rows
        .iter()
        .filter(|r| r.t_s >= release)
        .rev()
        .take_while(|r| (r.sp_clearance_m - cp.d_star_m).abs() <= 0.05)
        .last()
        .map(|r| r.t_s - release)
        .unwrap_or(f64::INFINITY);
    c.le("return_to_d_star_after_release_s", settled, 3.0);
    // The vehicle never passes its setpoint toward the wall by more than 5 cm.
    let pass_by = rows
        .iter()
        .map(|r| r.sp_clearance_m - r.clearance_m)
        .fold(f64::NEG_INFINITY, f64::max);
    c.le("vehicle_passes_setpoint_m", pass_by, 0.05);
}

/// Fig. 8 checks (issue 2, "hallway").
fn hallway_checks(
    c: &mut Checks,
    s: &Scenario,
    rows: &[Row],
    cp: &CheckParams,
    release: Option<f64>,
) {
    let release = release.unwrap_or(f64::INFINITY);
    let (entry_x, exit_x, axis_y) = s.hallway_entry();
    // Inside: past the opening and short of the far end (leaving it, the
    // walls behind push the setpoint out; that is not "along the hallway").
    let inside = |r: &Row| r.x_d[0] > entry_x + 0.5 && r.x_d[0] < exit_x - 0.5;
    let entered = rows.iter().any(inside);
    c.ge("entered_hallway", if entered { 1.0 } else { 0.0 }, 1.0);
    let vmax_inside = rows
        .iter()
        .filter(|r| inside(r) && r.t_s < release)
        .map(|r| r.v_d[0])
        .fold(0.0, f64::max);
    c.ge(
        "max_speed_along_hallway_mps",
        vmax_inside,
        0.9 * cp.v_max_mps,
    );
    let off_axis = rows
        .iter()
        .filter(|r| inside(r))
        .map(|r| (r.x_d[1] - axis_y).abs())
        .fold(0.0, f64::max);
    c.le("max_setpoint_off_axis_inside_m", off_axis, 0.25);
    let end = rows.last().copied().unwrap_or_default();
    c.le("final_setpoint_speed_mps", norm(end.v_d), 0.02);
    c.le("final_vehicle_speed_mps", norm(end.v), 0.05);
}

/// `timeseries.csv` columns, in order.
pub const CSV_HEADER: &str = "t_s,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,yaw_rad,x_d_m,y_d_m,z_d_m,vx_d_mps,vy_d_mps,vz_d_mps,ax_d_mps2,ay_d_mps2,az_d_mps2,yaw_d_rad,x_r_m,y_r_m,z_r_m,vx_r_mps,vy_r_mps,vz_r_mps,vx_ob_hat_mps,vy_ob_hat_mps,vx_ob_mps,vy_ob_mps,eta_err_deg,f_ob_x_n,f_ob_y_n,f_ob_z_n,f_err_x_n,f_err_y_n,f_err_z_n,f_mem_x_n,f_mem_y_n,f_mem_z_n,f_x_n,f_y_n,f_z_n,q_m_x_m,q_m_y_m,q_m_z_m,clearance_m,setpoint_clearance_m,mode,hold";

/// Writes `timeseries.csv` at `every`-th row (1 = every millisecond).
pub fn write_csv(path: &Path, rows: &[Row], every: usize) -> std::io::Result<()> {
    let mut s = String::with_capacity(rows.len() / every.max(1) * 400 + 1000);
    s.push_str(CSV_HEADER);
    s.push('\n');
    for r in rows.iter().step_by(every.max(1)) {
        let v = [
            r.t_s,
            r.x[0],
            r.x[1],
            r.x[2],
            r.v[0],
            r.v[1],
            r.v[2],
            r.yaw,
            r.x_d[0],
            r.x_d[1],
            r.x_d[2],
            r.v_d[0],
            r.v_d[1],
            r.v_d[2],
            r.a_d[0],
            r.a_d[1],
            r.a_d[2],
            r.yaw_d,
            r.x_r[0],
            r.x_r[1],
            r.x_r[2],
            r.xd_r[0],
            r.xd_r[1],
            r.xd_r[2],
            r.v_ob_hat[0],
            r.v_ob_hat[1],
            r.v_ob[0],
            r.v_ob[1],
            r.eta_err_deg,
            r.f_ob[0],
            r.f_ob[1],
            r.f_ob[2],
            r.f_err[0],
            r.f_err[1],
            r.f_err[2],
            r.f_mem[0],
            r.f_mem[1],
            r.f_mem[2],
            r.force[0],
            r.force[1],
            r.force[2],
            r.q_m[0],
            r.q_m[1],
            r.q_m[2],
            r.clearance_m,
            r.sp_clearance_m,
        ];
        for (i, x) in v.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            let _ = write!(s, "{:.6}", x);
        }
        let _ = writeln!(s, ",{},{}", r.mode, r.hold);
    }
    std::fs::write(path, s)
}

/// Writes summary.json, timeseries.csv (100 Hz) and plot.svg into `dir`.
pub fn write_outputs(
    dir: &Path,
    s: &Scenario,
    summary: &Summary,
    rows: &[Row],
    cp: &CheckParams,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let json = serde_json::to_string_pretty(summary).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("summary.json"), json + "\n")?;
    write_csv(&dir.join("timeseries.csv"), rows, 10)?;
    let svg = if s.checks.suite == "wall" {
        crate::plot::fig7(s, rows, cp)
    } else {
        crate::plot::top_view(s, rows)
    };
    std::fs::write(dir.join("plot.svg"), svg)
}

/// Facts about a scenario that the checks and plots need, derived from its
/// script and world (not restated in the file).
impl Scenario {
    /// First time the operator lets go.
    pub fn release_time_s(&self) -> Option<f64> {
        self.operator.iter().find(|e| e.release).map(|e| e.t_s)
    }

    /// The span of the wind gusts \[s\] (start of the first, end of the last).
    pub fn wind_window_s(&self) -> (f64, f64) {
        let a = self
            .wind
            .iter()
            .map(|g| g.start_s)
            .fold(f64::INFINITY, f64::min);
        let b = self
            .wind
            .iter()
            .map(|g| g.end_s)
            .fold(f64::NEG_INFINITY, f64::max);
        if a.is_finite() && b.is_finite() {
            (a, b)
        } else {
            (0.0, 0.0)
        }
    }

    /// x of the first wall that runs along y (the Fig. 7 wall).
    pub fn wall_x_m(&self) -> Option<f64> {
        self.world
            .walls
            .iter()
            .find(|w| (w.a_m[0] - w.b_m[0]).abs() < 1e-9)
            .map(|w| w.a_m[0])
    }

    /// The hallway of Fig. 8: the pair of walls along x that are 1–2.5 m
    /// apart. Returns (x where it begins, x where it ends, y of its axis).
    pub fn hallway_entry(&self) -> (f64, f64, f64) {
        let along_x: Vec<_> = self
            .world
            .walls
            .iter()
            .filter(|w| (w.a_m[1] - w.b_m[1]).abs() < 1e-9)
            .collect();
        let mut best = (f64::INFINITY, f64::INFINITY, 0.0);
        for (i, a) in along_x.iter().enumerate() {
            for b in &along_x[i + 1..] {
                let gap = (a.a_m[1] - b.a_m[1]).abs();
                if (1.0..=2.5).contains(&gap) {
                    let start = a.a_m[0].min(a.b_m[0]).max(b.a_m[0].min(b.b_m[0]));
                    let end = a.a_m[0].max(a.b_m[0]).min(b.a_m[0].max(b.b_m[0]));
                    if start < best.0 {
                        best = (start, end, 0.5 * (a.a_m[1] + b.a_m[1]));
                    }
                }
            }
        }
        best
    }
}
