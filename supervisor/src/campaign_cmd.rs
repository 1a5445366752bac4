//! `haptop campaign --worlds N --seed S [--jobs J] --out DIR` (issue 18,
//! item 4): N random worlds of the documented classes
//! (services/campaign/README.md), each flown in process on J threads, with
//! a progress bar; Ctrl-C stops starting new worlds and keeps what is done.
//!
//! Exit code: 0 when no world had a collision (the vehicle within r_u of a
//! surface), 1 when any had (the summary says where), 130 when interrupted
//! before all were flown without a collision so far, 2 on an error (a world
//! that could not be flown, a worst-case file that did not fly again the
//! same, or the outputs not written).

use anyhow::{bail, Result};
use campaign::{report, Class, Plan, Progress};
use sim::flight::FlightParams;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct CampaignArgs {
    /// How many random worlds to fly.
    #[arg(long, default_value_t = 100)]
    pub worlds: usize,
    /// Campaign seed: world i's seed is the i-th splitmix64 output of it,
    /// so the same seed flies the same worlds with any --jobs.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Threads flying worlds [default: the number of cores].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Directory for summary.json, histogram.svg, worlds.csv and
    /// worst/<rank>-<class>-<seed>.toml.
    #[arg(long, default_value = "campaign")]
    pub out: PathBuf,
    /// Only these classes (comma separated or repeated): pillars,
    /// wall-poles, corridor, door, dead-end, u-trap, people, wind
    /// [default: all, world i of the (i mod count)-th].
    #[arg(long = "class", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Do not fly the worst-case files again to prove they reproduce.
    #[arg(long)]
    pub no_refly: bool,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The plan the arguments ask for.
pub fn plan(a: &CampaignArgs) -> Result<Plan> {
    if a.worlds == 0 {
        bail!("--worlds must be at least 1");
    }
    let mut p = Plan::new(a.worlds, a.seed);
    if !a.classes.is_empty() {
        p.classes = a
            .classes
            .iter()
            .map(|n| {
                Class::from_name(n.trim()).ok_or_else(|| {
                    anyhow::anyhow!(
                        "--class {n:?}: not a class; expected one of {}",
                        Class::names()
                    )
                })
            })
            .collect::<Result<_>>()?;
    }
    Ok(p)
}

/// The progress line: `[####    ]  123/200 worlds  2 collisions …`.
fn progress_line(p: &Progress) -> String {
    let f = p.done as f64 / p.total.max(1) as f64;
    let n = (f * 30.0).round() as usize;
    let rate = p.done as f64 / p.elapsed_s.max(1e-9);
    let eta = if p.done > 0 {
        format!("{:.0} s", (p.total - p.done) as f64 / rate.max(1e-9))
    } else {
        "-".into()
    };
    let min = if p.min_clearance_m.is_finite() {
        format!("{:.3} m", p.min_clearance_m)
    } else {
        "-".into()
    };
    format!(
        "campaign [{:<30}] {:>6}/{} worlds  {} collisions  min clearance {min}  {rate:.1} worlds/s  ETA {eta}{}",
        "#".repeat(n.min(30)),
        p.done,
        p.total,
        p.collisions,
        if p.errors > 0 {
            format!("  {} ERRORS", p.errors)
        } else {
            String::new()
        }
    )
}

pub fn run(a: CampaignArgs) -> Result<ExitCode> {
    let plan = plan(&a)?;
    let jobs = a.jobs.unwrap_or_else(campaign::default_jobs).max(1);
    let params = FlightParams::default();
    std::fs::create_dir_all(&a.out)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", a.out.display()))?;
    crate::launch::interrupt::install();
    let tty = std::io::stderr().is_terminal();
    let mut last_draw = std::time::Instant::now();
    let mut last_done = usize::MAX;
    let mut draw = |p: &Progress| {
        if a.quiet || p.done == last_done {
            return;
        }
        // on a terminal a live bar; into a log a line every 10 s
        if tty {
            eprint!("\r{}", progress_line(p));
        } else if last_draw.elapsed().as_secs_f64() >= 10.0 || p.done == p.total {
            eprintln!("{}", progress_line(p));
            last_draw = std::time::Instant::now();
        }
        last_done = p.done;
        let _ = std::io::stderr().flush();
    };
    if !a.quiet {
        eprintln!(
            "haptop: campaign of {} worlds (seed {}, classes {}) on {jobs} threads; Ctrl-C stops and keeps what is done",
            plan.worlds,
            plan.seed,
            plan.classes
                .iter()
                .map(|c| c.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let stop = crate::launch::interrupt::requested;
    let outcome = campaign::run(&plan, jobs, &params, &stop, &mut draw);
    if !a.quiet && tty {
        eprintln!();
    }
    if outcome.interrupted && !a.quiet {
        eprintln!(
            "haptop: interrupted after {} of {} worlds; writing what is done",
            outcome.done(),
            plan.worlds
        );
    }
    let refly = !a.no_refly && !outcome.interrupted;
    let s =
        report::write(&a.out, &outcome, &params, refly, jobs).map_err(|e| anyhow::anyhow!(e))?;
    print_summary(&s, &a.out);
    if !s.failed.is_empty() {
        for e in &s.failed {
            eprintln!(
                "haptop: world {} ({}, seed {}) was not flown: {}",
                e.index, e.class, e.seed, e.message
            );
        }
        bail!(
            "{} worlds could not be flown (see {})",
            s.failed.len(),
            a.out.join("summary.json").display()
        );
    }
    let bad: Vec<&report::Worst> = s
        .worst
        .iter()
        .filter(|w| w.refly_identical == Some(false))
        .collect();
    if !bad.is_empty() {
        bail!(
            "{} worst-case files did not fly again the same (first: {}); the in-process flight is not deterministic",
            bad.len(),
            a.out.join(&bad[0].file).display()
        );
    }
    Ok(if s.collisions > 0 {
        ExitCode::from(1)
    } else if s.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// The summary on stdout (a closed pipe, as `| head`, is no error).
fn print_summary(s: &report::CampaignSummary, out: &std::path::Path) {
    let mut o = std::io::stdout().lock();
    let _ = writeln!(
        o,
        "campaign seed {}: {} worlds{} in {:.1} s ({:.2} worlds/s on {} threads; {:.0}x real time per core, the threads got {:.0} % of a core each)",
        s.seed,
        s.worlds,
        if s.interrupted {
            format!(" of {} (INTERRUPTED)", s.worlds_requested)
        } else {
            String::new()
        },
        s.wall_time_s,
        s.worlds_per_s,
        s.jobs,
        s.real_time_per_core,
        100.0 * s.cpu_share
    );
    let _ = writeln!(
        o,
        "  collisions {} of {} (vehicle clearance < r_u = {} m); setpoint within r_u in {}",
        s.collisions, s.worlds, s.limits.r_u_m, s.setpoint_inside_r_u
    );
    let d = &s.clearance_distribution_m;
    let sd = &s.setpoint_clearance_distribution_m;
    let _ = writeln!(
        o,
        "  vehicle clearance  min {:.3}  p1 {:.3}  p5 {:.3}  p50 {:.3} m",
        d.p0, d.p1, d.p5, d.p50
    );
    let _ = writeln!(
        o,
        "  setpoint clearance min {:.3}  p1 {:.3}  p5 {:.3}  p50 {:.3} m",
        sd.p0, sd.p1, sd.p5, sd.p50
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>6} {:>10} {:>12} {:>9} {:>12}",
        "class", "worlds", "collisions", "min clear m", "p50 m", "min x_d m"
    );
    for (name, c) in &s.classes {
        let _ = writeln!(
            o,
            "  {:<11} {:>6} {:>10} {:>12.3} {:>9.3} {:>12.3}",
            name,
            c.worlds,
            c.collisions,
            c.min_clearance_m,
            c.p50_clearance_m,
            c.min_setpoint_clearance_m
        );
    }
    for w in s.worst.iter().take(5) {
        let _ = writeln!(
            o,
            "  worst {:>2}: {:.3} m ({}{}) {}",
            w.rank,
            w.min_clearance_m,
            w.class,
            if w.collision { ", collision" } else { "" },
            out.join(&w.file).display()
        );
    }
    if let Some(w) = s.worst.first() {
        let _ = writeln!(
            o,
            "  fly one again: haptop sim {} --in-process",
            out.join(&w.file).display()
        );
    }
    let _ = writeln!(o, "summary: {}", out.join("summary.json").display());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(worlds: usize, out: PathBuf) -> CampaignArgs {
        CampaignArgs {
            worlds,
            seed: 5,
            jobs: Some(2),
            out,
            classes: vec!["u-trap".into(), "corridor".into()],
            no_refly: false,
            quiet: true,
        }
    }

    #[test]
    fn classes_are_named_and_a_bad_one_says_which_exist() {
        let dir = std::env::temp_dir();
        let p = plan(&args(3, dir.clone())).unwrap();
        assert_eq!(p.classes, vec![Class::UTrap, Class::Corridor]);
        let mut a = args(3, dir.clone());
        a.classes = vec!["pilars".into()];
        let e = plan(&a).unwrap_err().to_string();
        assert!(e.contains("\"pilars\"") && e.contains("wall-poles"), "{e}");
        let e = plan(&args(0, dir)).unwrap_err().to_string();
        assert!(e.contains("--worlds"), "{e}");
    }

    /// A worst-case file flown by `haptop sim FILE --in-process` (the very
    /// function that command runs) writes the campaign's figures to the
    /// last digit into its summary.json.
    #[test]
    fn a_worst_case_file_flies_again_through_haptop_sim() {
        let dir = std::env::temp_dir().join(format!("haptop-campaign-cmd-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let code = run(args(2, dir.clone())).unwrap();
        let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        let s: serde_json::Value = serde_json::from_str(&text).unwrap();
        let collisions = s["collisions"].as_u64().unwrap();
        assert_eq!(code == ExitCode::SUCCESS, collisions == 0);
        let worst = &s["worst"][0];
        assert_eq!(worst["refly_identical"], serde_json::Value::Bool(true));
        let file = dir.join(worst["file"].as_str().unwrap());
        let sc = sim::scenario::Scenario::load(file.to_str().unwrap()).unwrap();
        let out = dir.join("refly");
        crate::sim_in_process(sc, &out, true).unwrap();
        let again: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        // the numbers as written, digit for digit
        for (k, w) in [
            ("min_clearance_m", "min_clearance_m"),
            ("min_setpoint_clearance_m", "min_setpoint_clearance_m"),
        ] {
            assert_eq!(again[k].to_string(), worst[w].to_string(), "{k}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
