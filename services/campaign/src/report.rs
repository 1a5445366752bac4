//! What a campaign leaves in its directory: `summary.json`, `histogram.svg`,
//! `worlds.csv` and `worst/<rank>-<class>-<seed>.toml`.

use crate::{generate, refly_files, Class, Outcome, WorldError, WorldResult};
use serde::Serialize;
use sim::flight::FlightParams;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// How many worst cases get a scenario file.
pub const WORST: usize = 20;

/// Table 1's distances the campaign judges against \[m\].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Limits {
    pub r_u_m: f64,
    pub d_crit_m: f64,
    pub d_star_m: f64,
    pub v_max_mps: f64,
}

impl Limits {
    pub fn of(p: &FlightParams) -> Limits {
        Limits {
            r_u_m: p.avoidance.r_u_m,
            d_crit_m: p.avoidance.d_crit_m,
            d_star_m: p.avoidance.d_star_m,
            v_max_mps: p.trajectory.v_max_mps,
        }
    }
}

/// The figures of one class.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClassFigures {
    pub worlds: usize,
    pub collisions: usize,
    /// Worlds whose setpoint came within r_u (the paper's own guarantee).
    pub setpoint_inside_r_u: usize,
    pub min_clearance_m: f64,
    pub p50_clearance_m: f64,
    pub min_setpoint_clearance_m: f64,
    /// Seed of the class's worst world.
    pub worst_seed: u64,
}

/// One worst case.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Worst {
    pub rank: usize,
    pub index: usize,
    pub class: Class,
    pub seed: u64,
    pub min_clearance_m: f64,
    pub min_setpoint_clearance_m: f64,
    pub collision: bool,
    /// The scenario file, relative to the campaign directory.
    pub file: String,
    /// The file flown again as `haptop sim FILE --in-process` gave the same
    /// summary figures to the last digit (`null`: not reflown).
    pub refly_identical: Option<bool>,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CampaignSummary {
    pub seed: u64,
    pub worlds_requested: usize,
    /// Worlds flown.
    pub worlds: usize,
    pub interrupted: bool,
    pub collisions: usize,
    pub collision_rate: f64,
    pub setpoint_inside_r_u: usize,
    /// Worlds that could not be flown (generator bug or flight panic).
    pub errors: usize,
    pub limits: Limits,
    pub min_clearance_m: f64,
    pub min_setpoint_clearance_m: f64,
    /// Per-world least vehicle clearance: nearest-rank percentiles p0…p100.
    pub clearance_distribution_m: Distribution,
    pub setpoint_clearance_distribution_m: Distribution,
    pub classes: BTreeMap<String, ClassFigures>,
    pub wall_time_s: f64,
    pub worlds_per_s: f64,
    pub jobs: usize,
    /// Flight time summed over the worlds \[s\].
    pub flight_time_s: f64,
    /// Flight time per CPU second of flying: the in-process speed per
    /// core (× real time), whatever else the machine runs.
    pub real_time_per_core: f64,
    /// Flight time per thread-second of wall time spent flying: below
    /// `real_time_per_core` when the threads wait for a core.
    pub real_time_per_thread: f64,
    /// CPU share the flying threads got (CPU time / their wall time).
    pub cpu_share: f64,
    pub worst: Vec<Worst>,
    pub failed: Vec<WorldError>,
}

impl CampaignSummary {
    /// The figures that do not depend on the machine (timing left out):
    /// what "same seed, same result" compares.
    pub fn result_only(&self) -> CampaignSummary {
        CampaignSummary {
            wall_time_s: 0.0,
            worlds_per_s: 0.0,
            jobs: 0,
            real_time_per_core: 0.0,
            real_time_per_thread: 0.0,
            cpu_share: 0.0,
            ..self.clone()
        }
    }
}

/// Nearest-rank percentile `p` of sorted `v` (NaN for none).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let n = sorted.len();
    let k = ((p / 100.0) * n as f64).ceil() as usize;
    sorted[k.clamp(1, n) - 1]
}

fn sorted(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = v.collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v
}

/// Nearest-rank percentiles of the per-world least clearances \[m\].
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Distribution {
    pub p0: f64,
    pub p1: f64,
    pub p5: f64,
    pub p10: f64,
    pub p25: f64,
    pub p50: f64,
    pub p75: f64,
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub p100: f64,
}

impl Distribution {
    pub fn of(sorted: &[f64]) -> Distribution {
        let p = |q| percentile(sorted, q);
        Distribution {
            p0: p(0.0),
            p1: p(1.0),
            p5: p(5.0),
            p10: p(10.0),
            p25: p(25.0),
            p50: p(50.0),
            p75: p(75.0),
            p90: p(90.0),
            p95: p(95.0),
            p99: p(99.0),
            p100: p(100.0),
        }
    }
}

/// The worst results first (least vehicle clearance; ties by index).
pub fn worst_first(results: &[WorldResult]) -> Vec<&WorldResult> {
    let mut v: Vec<&WorldResult> = results.iter().collect();
    v.sort_by(|a, b| {
        a.min_clearance_m
            .total_cmp(&b.min_clearance_m)
            .then(a.index.cmp(&b.index))
    });
    v
}

/// The worst case's file name: `worst/<rank>-<class>-<seed>.toml`.
pub fn worst_file(rank: usize, w: &WorldResult) -> String {
    format!("worst/{rank:02}-{}-{}.toml", w.class, w.seed)
}

/// The summary of an outcome (no files written, worst cases not reflown).
pub fn summarize(o: &Outcome, limits: &Limits) -> CampaignSummary {
    let r = &o.results;
    let vc = sorted(r.iter().map(|w| w.min_clearance_m));
    let sc = sorted(r.iter().map(|w| w.min_setpoint_clearance_m));
    let collisions = r.iter().filter(|w| w.collision).count();
    let sp_in = |w: &WorldResult| w.min_setpoint_clearance_m < limits.r_u_m;
    let mut classes = BTreeMap::new();
    for c in &o.plan.classes {
        let of: Vec<&WorldResult> = r.iter().filter(|w| w.class == *c).collect();
        if of.is_empty() {
            continue;
        }
        let cv = sorted(of.iter().map(|w| w.min_clearance_m));
        let worst = worst_first(r).into_iter().find(|w| w.class == *c);
        classes.insert(
            c.name().to_string(),
            ClassFigures {
                worlds: of.len(),
                collisions: of.iter().filter(|w| w.collision).count(),
                setpoint_inside_r_u: of.iter().filter(|w| sp_in(w)).count(),
                min_clearance_m: percentile(&cv, 0.0),
                p50_clearance_m: percentile(&cv, 50.0),
                min_setpoint_clearance_m: of
                    .iter()
                    .map(|w| w.min_setpoint_clearance_m)
                    .fold(f64::INFINITY, f64::min),
                worst_seed: worst.map_or(0, |w| w.seed),
            },
        );
    }
    let flight_time_s: f64 = r.iter().map(|w| w.duration_s).sum();
    let worst = worst_first(r)
        .into_iter()
        .take(WORST)
        .enumerate()
        .map(|(k, w)| Worst {
            rank: k + 1,
            index: w.index,
            class: w.class,
            seed: w.seed,
            min_clearance_m: w.min_clearance_m,
            min_setpoint_clearance_m: w.min_setpoint_clearance_m,
            collision: w.collision,
            file: worst_file(k + 1, w),
            refly_identical: None,
        })
        .collect();
    CampaignSummary {
        seed: o.plan.seed,
        worlds_requested: o.plan.worlds,
        worlds: r.len(),
        interrupted: o.interrupted,
        collisions,
        collision_rate: if r.is_empty() {
            0.0
        } else {
            collisions as f64 / r.len() as f64
        },
        setpoint_inside_r_u: r.iter().filter(|w| sp_in(w)).count(),
        errors: o.errors.len(),
        limits: limits.clone(),
        min_clearance_m: percentile(&vc, 0.0),
        min_setpoint_clearance_m: percentile(&sc, 0.0),
        clearance_distribution_m: Distribution::of(&vc),
        setpoint_clearance_distribution_m: Distribution::of(&sc),
        classes,
        wall_time_s: o.wall_s,
        worlds_per_s: o.done() as f64 / o.wall_s.max(1e-9),
        jobs: o.jobs,
        flight_time_s,
        real_time_per_core: flight_time_s / o.cpu_s.max(1e-9),
        real_time_per_thread: flight_time_s / o.busy_s.max(1e-9),
        cpu_share: o.cpu_s / o.busy_s.max(1e-9),
        worst,
        failed: o.errors.clone(),
    }
}

/// The header of a worst-case file (TOML comments: the flight ignores them).
fn worst_header(w: &Worst, s: &CampaignSummary) -> String {
    format!(
        "# haptop campaign --seed {} world {} (class {}, seed {}): worst case {} of {} worlds.\n\
         # Vehicle clearance {} m, setpoint clearance {} m (r_u = {} m): {}.\n\
         # Fly it again: haptop sim <this file> --in-process\n",
        s.seed,
        w.index,
        w.class,
        w.seed,
        w.rank,
        s.worlds,
        w.min_clearance_m,
        w.min_setpoint_clearance_m,
        s.limits.r_u_m,
        if w.collision { "COLLISION" } else { "clear" }
    )
}

/// `worlds.csv`: one line per flown world.
pub fn worlds_csv(o: &Outcome) -> String {
    let mut s = String::from(
        "index,class,seed,min_clearance_m,min_setpoint_clearance_m,collision,max_tracking_error_m,duration_s\n",
    );
    for w in &o.results {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{}",
            w.index,
            w.class,
            w.seed,
            w.min_clearance_m,
            w.min_setpoint_clearance_m,
            w.collision,
            w.max_tracking_error_m,
            w.duration_s
        );
    }
    s
}

/// Writes every output into `dir`. With `refly`, each worst-case file is
/// flown again from disk (as `haptop sim FILE --in-process` does, on
/// `jobs` threads) and its figures compared with the campaign's.
pub fn write(
    dir: &Path,
    o: &Outcome,
    params: &FlightParams,
    refly: bool,
    jobs: usize,
) -> Result<CampaignSummary, String> {
    let io = |what: &Path, e: std::io::Error| format!("{}: {e}", what.display());
    let limits = Limits::of(params);
    let mut s = summarize(o, &limits);
    let worst_dir = dir.join("worst");
    std::fs::create_dir_all(&worst_dir).map_err(|e| io(&worst_dir, e))?;
    // A file from an earlier campaign must not pass for one of this one.
    if let Ok(rd) = std::fs::read_dir(&worst_dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "toml") {
                std::fs::remove_file(&p).map_err(|e| io(&p, e))?;
            }
        }
    }
    let mut paths: Vec<PathBuf> = Vec::new();
    for w in &s.worst {
        let g = generate(w.class, w.seed)?;
        let path = dir.join(&w.file);
        let text = worst_header(w, &s) + &g.toml;
        std::fs::write(&path, text).map_err(|e| io(&path, e))?;
        paths.push(path);
    }
    if refly {
        let by_index: BTreeMap<usize, &WorldResult> =
            o.results.iter().map(|w| (w.index, w)).collect();
        let again = refly_files(&paths, jobs, params);
        for (w, a) in s.worst.iter_mut().zip(again) {
            let orig = by_index.get(&w.index);
            w.refly_identical = Some(match (a, orig) {
                (Ok(a), Some(b)) => {
                    a.min_clearance_m == b.min_clearance_m
                        && a.min_setpoint_clearance_m == b.min_setpoint_clearance_m
                        && a.collision == b.collision
                        && a.max_tracking_error_m == b.max_tracking_error_m
                        && a.duration_s == b.duration_s
                }
                _ => false,
            });
        }
    }
    let json = serde_json::to_string_pretty(&s).map_err(|e| e.to_string())? + "\n";
    let p = dir.join("summary.json");
    std::fs::write(&p, json).map_err(|e| io(&p, e))?;
    let p = dir.join("histogram.svg");
    std::fs::write(&p, histogram_svg(o, &s)).map_err(|e| io(&p, e))?;
    let p = dir.join("worlds.csv");
    std::fs::write(&p, worlds_csv(o)).map_err(|e| io(&p, e))?;
    Ok(s)
}

// ---------------------------------------------------------------------------
// The histogram, plain SVG as services/sim/src/plot.rs draws.

const W: f64 = 900.0;
const H: f64 = 440.0;
const ML: f64 = 70.0;
const MR: f64 = 30.0;
const MT: f64 = 60.0;
const MB: f64 = 60.0;
/// Bin width \[m\].
pub const BIN_M: f64 = 0.05;
/// Clearances beyond this fall into the last bin \[m\].
pub const HIST_MAX_M: f64 = 4.0;

fn text(svg: &mut String, x: f64, y: f64, s: &str, size: u32, color: &str) {
    let _ = writeln!(
        svg,
        "<text x=\"{x:.1}\" y=\"{y:.1}\" font-family=\"sans-serif\" font-size=\"{size}\" fill=\"{color}\">{s}</text>"
    );
}

fn counts(v: impl Iterator<Item = f64>, lo: f64, n: usize) -> Vec<usize> {
    let mut c = vec![0; n];
    for x in v {
        let k = if x.is_finite() {
            (((x - lo) / BIN_M).floor().max(0.0) as usize).min(n - 1)
        } else {
            n - 1
        };
        c[k] += 1;
    }
    c
}

/// The histogram of the per-world least vehicle clearance (bars; red below
/// r_u) with the setpoint's (outline), r_u and d_crit marked.
pub fn histogram_svg(o: &Outcome, s: &CampaignSummary) -> String {
    let vals = || o.results.iter().map(|w| w.min_clearance_m);
    let svals = || o.results.iter().map(|w| w.min_setpoint_clearance_m);
    let lowest = vals()
        .chain(svals())
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::min);
    let highest = vals()
        .chain(svals())
        .filter(|v| v.is_finite())
        .fold(s.limits.d_star_m, f64::max)
        .min(HIST_MAX_M);
    let lo = (lowest / BIN_M).floor() * BIN_M;
    let n = (((highest - lo) / BIN_M).ceil() as usize + 1).max(2);
    let hi = lo + n as f64 * BIN_M;
    let cv = counts(vals(), lo, n);
    let cs = counts(svals(), lo, n);
    // a multiple of 4: whole counts on the four grid lines
    let top = (cv
        .iter()
        .chain(cs.iter())
        .copied()
        .max()
        .unwrap_or(1)
        .max(1))
    .div_ceil(4) as f64
        * 4.0;
    let px = |x: f64| ML + (x - lo) / (hi - lo) * (W - ML - MR);
    let py = |c: f64| H - MB - c / top * (H - MT - MB);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>"
    );
    text(
        &mut svg,
        ML,
        24.0,
        &format!(
            "haptop campaign --seed {}: {} worlds{}, {} collisions (vehicle clearance &lt; r_u = {} m)",
            s.seed,
            s.worlds,
            if s.interrupted { " (interrupted)" } else { "" },
            s.collisions,
            s.limits.r_u_m
        ),
        15,
        "#000",
    );
    text(
        &mut svg,
        ML,
        44.0,
        &format!(
            "least clearance per world: vehicle (bars) min {:.3} m, p1 {:.3} m, p50 {:.3} m; setpoint (outline) min {:.3} m",
            s.min_clearance_m,
            s.clearance_distribution_m.p1,
            s.clearance_distribution_m.p50,
            s.min_setpoint_clearance_m
        ),
        12,
        "#333",
    );
    // axes and count grid
    let _ = writeln!(
        svg,
        "<rect x=\"{ML}\" y=\"{MT}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#444\"/>",
        W - ML - MR,
        H - MT - MB
    );
    for i in 0..=4 {
        let c = top * i as f64 / 4.0;
        let y = py(c);
        let _ = writeln!(
            svg,
            "<line x1=\"{ML}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>",
            W - MR
        );
        text(&mut svg, 20.0, y + 4.0, &format!("{c:.0}"), 11, "#333");
    }
    text(&mut svg, 8.0, MT - 8.0, "worlds", 11, "#333");
    let mut x = (lo / 0.5).ceil() * 0.5;
    while x <= hi + 1e-9 {
        let label = if x >= HIST_MAX_M - 1e-9 && highest >= HIST_MAX_M {
            format!("&gt;= {x:.1}")
        } else {
            format!("{x:.1}")
        };
        text(&mut svg, px(x) - 8.0, H - MB + 16.0, &label, 11, "#333");
        x += 0.5;
    }
    text(
        &mut svg,
        W - MR - 260.0,
        H - 14.0,
        "least clearance to any surface in the world [m]",
        11,
        "#333",
    );
    // vehicle bars
    for (k, c) in cv.iter().enumerate() {
        if *c == 0 {
            continue;
        }
        let x0 = lo + k as f64 * BIN_M;
        let color = if x0 + BIN_M <= s.limits.r_u_m + 1e-12 {
            "#d62728"
        } else if x0 < s.limits.r_u_m {
            "#ff7f0e"
        } else {
            "#1f77b4"
        };
        let _ = writeln!(
            svg,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{color}\" fill-opacity=\"0.8\"/>",
            px(x0) + 0.5,
            py(*c as f64),
            (px(x0 + BIN_M) - px(x0) - 1.0).max(0.5),
            py(0.0) - py(*c as f64)
        );
    }
    // setpoint outline (a step line)
    svg.push_str("<polyline fill=\"none\" stroke=\"#2ca02c\" stroke-width=\"1.6\" points=\"");
    for (k, c) in cs.iter().enumerate() {
        let x0 = lo + k as f64 * BIN_M;
        let y = py(*c as f64);
        let _ = write!(svg, "{:.1},{y:.1} {:.1},{y:.1} ", px(x0), px(x0 + BIN_M));
    }
    svg.push_str("\"/>\n");
    // r_u and d_crit
    for (v, name, color) in [
        (s.limits.r_u_m, "r_u", "#d62728"),
        (s.limits.d_crit_m, "d_crit", "#777"),
    ] {
        let x = px(v);
        let _ = writeln!(
            svg,
            "<line x1=\"{x:.1}\" y1=\"{MT}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"{color}\" stroke-width=\"1.6\" stroke-dasharray=\"6,4\"/>",
            H - MB
        );
        text(
            &mut svg,
            x + 4.0,
            MT + 14.0,
            &format!("{name} = {v} m"),
            12,
            color,
        );
    }
    // legend
    let lx = W - MR - 190.0;
    for (i, (name, color)) in [
        ("vehicle, collision", "#d62728"),
        ("vehicle, clear", "#1f77b4"),
        ("setpoint x_d", "#2ca02c"),
    ]
    .iter()
    .enumerate()
    {
        let y = MT + 36.0 + 16.0 * i as f64;
        let _ = writeln!(
            svg,
            "<rect x=\"{lx}\" y=\"{:.1}\" width=\"14\" height=\"10\" fill=\"{color}\"/>",
            y - 9.0
        );
        text(&mut svg, lx + 20.0, y, name, 12, "#000");
    }
    svg.push_str("</svg>\n");
    svg
}
