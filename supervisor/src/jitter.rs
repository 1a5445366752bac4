//! `haptop jitter`: the deadline-jitter suite (issue 8).
//!
//! It flies a generated hover scenario (walls 4–6 m away: every scan has
//! returns, nothing comes within d*) through the supervisor's spawn mode for
//! `--duration` seconds, so every loop runs as its own process with its
//! production RT settings (SCHED_FIFO priority, CPU pinning, mlockall) at its
//! production period, on its real workload, while cyclictest measures the
//! platform's own limit at the same priorities and periods
//! ([`crate::reference`]). With `--load`, stress-ng (when installed) or a
//! built-in CPU + memory hog loads every core for the whole run.
//!
//! Per loop it prints wake-up p50/p99/p99.9/max, run p50/max, the deadline
//! misses and the ratio of its p99.9 to cyclictest's; writes `jitter.json`
//! and `jitter.svg` (the latency quantiles of each loop next to
//! cyclictest's) into `--out`; and exits 1 when a loop exceeds its budget
//! ([`budget_for`]), 2 on error. Budgets and platform settings:
//! `docs/jitter.md`.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Which budgets judge the run.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Budgets {
    /// The recommended absolute budgets of the vehicle's Atom on PREEMPT_RT
    /// (docs/jitter.md).
    Atom,
    /// Budgets relative to the same run's cyclictest, for development
    /// machines and CI: p99.9 ≤ [`REL_MAX_P999_VS_CYCLICTEST`] × cyclictest's,
    /// and the fraction of cycles missed ≤ [`REL_MAX_MISSES_VS_CYCLICTEST`] ×
    /// the fraction of cyclictest's wake-ups a period or more late, plus
    /// [`REL_MAX_MISS_FRACTION`].
    Relative,
}

#[derive(clap::Args, Debug)]
pub struct JitterArgs {
    /// How long to run every loop [s].
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// Load every core meanwhile (stress-ng when installed, else a built-in
    /// CPU + memory hog).
    #[arg(long)]
    pub load: bool,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Directory for jitter.json, jitter.svg, health.json and the logs.
    #[arg(long, default_value = "out/jitter")]
    pub out: PathBuf,
    /// Budgets that set the exit code.
    #[arg(long, value_enum, default_value_t = Budgets::Atom)]
    pub budgets: Budgets,
}

/// Longest run accepted \[s\] (the scenario schema's limit).
pub const MAX_DURATION_S: f64 = 600.0;
/// Shortest run that gives a p99.9 of the slowest loop (40 Hz: 200 cycles) \[s\].
pub const MIN_DURATION_S: f64 = 5.0;
/// A loop must run at least this fraction of duration / period cycles \[1\].
pub const MIN_CYCLE_FRACTION: f64 = 0.9;
/// Memory each built-in hog process keeps touching \[MiB\].
pub const HOG_MEMORY_MIB: usize = 64;

/// One loop's budget.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Budget {
    /// Wake-up latency p99.9 limit \[µs\].
    pub wake_p999_us: f64,
    /// Deadline misses allowed over the run \[count\].
    pub max_misses: u64,
}

/// The recommended Atom (PREEMPT_RT, isolated cores) budgets per loop:
/// wake-up p99.9 \[µs\] and deadline misses \[count\] (docs/jitter.md).
pub const ATOM_HAPTIC: Budget = Budget {
    wake_p999_us: 100.0,
    max_misses: 0,
};
pub const ATOM_CONTROLLER: Budget = Budget {
    wake_p999_us: 150.0,
    max_misses: 0,
};
pub const ATOM_TRAJECTORY: Budget = Budget {
    wake_p999_us: 150.0,
    max_misses: 0,
};
pub const ATOM_AVOIDANCE: Budget = Budget {
    wake_p999_us: 200.0,
    max_misses: 0,
};
/// The laser driver's "wake-up" is a scan's arrival against the previous
/// arrival plus 25 ms (services/laser/src/main.rs): the sensor's own timing
/// plus the serial read timeout (`read_timeout_ms`, 2 ms), not a timer
/// wake-up; its budget is that timeout plus 500 µs, and its ratio to
/// cyclictest is shown but means little.
pub const ATOM_LASER: Budget = Budget {
    wake_p999_us: 2_500.0,
    max_misses: 0,
};
/// Relative budgets: p99.9 over cyclictest's p99.9 in the same run \[1\].
pub const REL_MAX_P999_VS_CYCLICTEST: f64 = 2.0;
/// Relative budgets: misses over cycles allowed beyond the platform's own
/// \[1\].
pub const REL_MAX_MISS_FRACTION: f64 = 0.001;
/// Relative budgets: the loop's miss fraction over cyclictest's fraction of
/// wake-ups at least one period late \[1\].
pub const REL_MAX_MISSES_VS_CYCLICTEST: f64 = 2.0;

/// The Atom budget of a loop.
pub fn budget_for(service: &str) -> Option<Budget> {
    Some(match service {
        "haptic" => ATOM_HAPTIC,
        "controller" => ATOM_CONTROLLER,
        "trajectory" => ATOM_TRAJECTORY,
        "avoidance" => ATOM_AVOIDANCE,
        "laser" => ATOM_LASER,
        _ => return None,
    })
}

/// One loop's result.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LoopRow {
    pub service: String,
    pub period_us: u64,
    pub cycles: u64,
    /// duration / period \[count\]: fewer cycles mean the loop stalled or
    /// was restarted (its statistics then cover its last instance only).
    pub expected_cycles: u64,
    pub wake_p50_us: f64,
    pub wake_p99_us: f64,
    pub wake_p999_us: f64,
    pub wake_max_us: f64,
    pub run_p50_us: f64,
    pub run_max_us: f64,
    pub deadline_misses: u64,
    pub sched_fifo: bool,
    pub mlocked: bool,
    pub pinned: bool,
    /// cyclictest's p99.9 at this period and priority \[µs\] (0 = none).
    pub cyclictest_p999_us: f64,
    /// wake_p999_us / cyclictest_p999_us (0 = no reference).
    pub p999_vs_cyclictest: f64,
    /// Fraction of cyclictest's wake-ups at this period and priority that
    /// came a period or more late \[1\] (0 = none or no reference).
    pub cyclictest_late_fraction: f64,
    /// Why the loop failed its budget; empty = within it.
    pub over_budget: String,
}

/// The suite's result (`jitter.json`).
#[derive(Debug, Clone, Serialize)]
pub struct JitterReport {
    pub duration_s: f64,
    pub load: String,
    pub budgets: String,
    pub loops: Vec<LoopRow>,
    /// cyclictest runs (period, priority, quantiles), or why none.
    pub reference: serde_json::Value,
    /// Every vehicle service together over the run, share of one core \[1\]
    /// (issue 8's target: ≤ 0.10 at nominal rates).
    pub vehicle_cpu_share: f64,
    pub pass: bool,
}

/// The generated hover scenario: the vehicle hovers 1 m up in a 10 m × 12 m
/// room (walls ≥ 4 m away), the operator holds the handle at the centre.
pub fn hover_scenario_toml(duration_s: f64) -> String {
    format!(
        "name = \"jitter-hover\"\n\
         description = \"haptop jitter: hover in a large room, every loop at its production rate\"\n\
         duration_s = {duration_s:.3}\n\
         seed = 1\n\n\
         [vehicle]\nstart_m = [0.0, 0.0, -1.0]\nyaw_deg = 0.0\n\n\
         [[world.walls]]\na_m = [5.0, -6.0]\nb_m = [5.0, 6.0]\n\n\
         [[world.walls]]\na_m = [-5.0, -6.0]\nb_m = [-5.0, 6.0]\n\n\
         [[world.walls]]\na_m = [-5.0, 6.0]\nb_m = [5.0, 6.0]\n\n\
         [[world.walls]]\na_m = [-5.0, -6.0]\nb_m = [5.0, -6.0]\n\n\
         [[operator]]\nt_s = 0.0\nhand_m = [0.0, 0.0, 0.0]\n\n\
         [checks]\nsuite = \"none\"\n"
    )
}

/// Judges one loop; returns why it is over budget (empty = within).
pub fn judge(r: &LoopRow, b: Budgets) -> String {
    let mut why = Vec::new();
    match b {
        Budgets::Atom => {
            if let Some(bud) = budget_for(&r.service) {
                if r.wake_p999_us > bud.wake_p999_us {
                    why.push(format!(
                        "wake-up p99.9 {:.1} us > {:.0} us",
                        r.wake_p999_us, bud.wake_p999_us
                    ));
                }
                if r.deadline_misses > bud.max_misses {
                    why.push(format!(
                        "{} deadline misses > {}",
                        r.deadline_misses, bud.max_misses
                    ));
                }
            }
        }
        Budgets::Relative => {
            if r.cyclictest_p999_us > 0.0 && r.p999_vs_cyclictest > REL_MAX_P999_VS_CYCLICTEST {
                why.push(format!(
                    "p99.9 {:.2} x cyclictest's > {REL_MAX_P999_VS_CYCLICTEST}",
                    r.p999_vs_cyclictest
                ));
            }
            let frac =
                REL_MAX_MISS_FRACTION + REL_MAX_MISSES_VS_CYCLICTEST * r.cyclictest_late_fraction;
            let allowed = (r.cycles as f64 * frac).floor() as u64;
            if r.deadline_misses > allowed {
                why.push(format!(
                    "{} deadline misses > {allowed} ({frac:.4} of {} cycles; cyclictest late {:.4})",
                    r.deadline_misses, r.cycles, r.cyclictest_late_fraction
                ));
            }
        }
    }
    if r.cycles == 0 {
        why.push("the loop reported no cycles".into());
    } else if (r.cycles as f64) < MIN_CYCLE_FRACTION * r.expected_cycles as f64 {
        why.push(format!(
            "ran {} of {} cycles (restarted or stalled: see the supervisor's log)",
            r.cycles, r.expected_cycles
        ));
    }
    why.join("; ")
}

/// The cyclictest run of a reference (`Reference` as JSON) at the loop's
/// own period and priority (two loops share 5 ms).
fn reference_run<'a>(
    reference: &'a serde_json::Value,
    service: &str,
    period_us: u64,
) -> Option<&'a serde_json::Value> {
    let prio = ipc_types::service_by_name(service).map(|(_, s)| u64::from(s.rt_priority));
    reference["runs"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|c| c["period_us"].as_u64() == Some(period_us) && c["priority"].as_u64() == prio)
}

/// The loop rows of a `health.json` (spawn mode), judged.
pub fn loops_from_health(h: &serde_json::Value, b: Budgets, duration_s: f64) -> Vec<LoopRow> {
    let mut out = Vec::new();
    for (name, r) in h["services"].as_object().into_iter().flatten() {
        if budget_for(name).is_none() {
            continue; // the world, the supervisor
        }
        let f = |k: &str| r[k].as_f64().unwrap_or(0.0);
        let mut row = LoopRow {
            service: name.clone(),
            period_us: r["period_us"].as_u64().unwrap_or(0),
            cycles: r["cycles"].as_u64().unwrap_or(0),
            expected_cycles: match r["period_us"].as_u64() {
                Some(p) if p > 0 => (duration_s * 1e6 / p as f64) as u64,
                _ => 0,
            },
            wake_p50_us: f("wake_p50_us"),
            wake_p99_us: f("wake_p99_us"),
            wake_p999_us: f("wake_p999_us"),
            wake_max_us: f("wake_max_us"),
            run_p50_us: f("run_p50_us"),
            run_max_us: f("run_max_us"),
            deadline_misses: r["deadline_misses"].as_u64().unwrap_or(0),
            sched_fifo: r["sched_fifo"].as_bool().unwrap_or(false),
            mlocked: r["mlocked"].as_bool().unwrap_or(false),
            pinned: r["pinned"].as_bool().unwrap_or(false),
            cyclictest_p999_us: f("reference_p999_us"),
            p999_vs_cyclictest: f("p999_vs_reference"),
            cyclictest_late_fraction: 0.0,
            over_budget: String::new(),
        };
        // cyclictest at this loop's own period *and* priority.
        if let Some(c) = reference_run(&h["reference"], name, row.period_us) {
            let p999 = c["p999_us"].as_f64().unwrap_or(0.0);
            row.cyclictest_p999_us = p999;
            row.p999_vs_cyclictest = if p999 > 0.0 {
                row.wake_p999_us / p999
            } else {
                0.0
            };
            let cycles = c["cycles"].as_u64().unwrap_or(0);
            if cycles > 0 {
                row.cyclictest_late_fraction =
                    c["late_cycles"].as_u64().unwrap_or(0) as f64 / cycles as f64;
            }
        }
        row.over_budget = judge(&row, b);
        out.push(row);
    }
    // Fastest loop first.
    out.sort_by_key(|r| (r.period_us, r.service.clone()));
    out
}

/// The quantile plot: per loop, p50/p99/p99.9/max wake-up latency on a log
/// axis, with cyclictest's at the same period as a second bar group.
pub fn svg(loops: &[LoopRow], reference: &serde_json::Value) -> String {
    let (w, row_h, left, right) = (900.0, 70.0, 150.0, 40.0);
    let h = 60.0 + row_h * loops.len() as f64 + 40.0;
    let (lo, hi) = (1.0f64, 100_000.0f64); // µs axis
    let x = |us: f64| {
        left + (w - left - right) * ((us.max(lo).min(hi)).log10() - lo.log10())
            / (hi.log10() - lo.log10())
    };
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{left}\" y=\"20\" font-size=\"14\">wake-up latency per loop (p50, p99, p99.9, max; log scale, us) vs cyclictest at the same period</text>\n"
    );
    for d in 0..=5 {
        let us = 10f64.powi(d);
        let xx = x(us);
        s += &format!(
            "<line x1=\"{xx:.1}\" y1=\"40\" x2=\"{xx:.1}\" y2=\"{:.1}\" stroke=\"#ddd\"/><text x=\"{xx:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{us}</text>\n",
            h - 30.0,
            h - 15.0
        );
    }
    let colors = ["#1f77b4", "#2ca02c", "#ff7f0e", "#d62728"];
    for (i, r) in loops.iter().enumerate() {
        let y0 = 50.0 + row_h * i as f64;
        s += &format!(
            "<text x=\"10\" y=\"{:.1}\">{} ({} us)</text>\n",
            y0 + 18.0,
            r.service,
            r.period_us
        );
        let ours = [r.wake_p50_us, r.wake_p99_us, r.wake_p999_us, r.wake_max_us];
        let cyc = reference_run(reference, &r.service, r.period_us).map(|c| {
            [
                c["p50_us"].as_f64().unwrap_or(0.0),
                c["p99_us"].as_f64().unwrap_or(0.0),
                c["p999_us"].as_f64().unwrap_or(0.0),
                c["max_us"].as_f64().unwrap_or(0.0),
            ]
        });
        for (k, (vals, label, dy)) in [(Some(ours), "loop", 0.0), (cyc, "cyclictest", 28.0)]
            .into_iter()
            .enumerate()
        {
            let Some(vals) = vals else { continue };
            let _ = k;
            s += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#555\">{label}</text>\n",
                left - 60.0,
                y0 + dy + 14.0
            );
            // Widest first so every quantile stays visible.
            for q in (0..4).rev() {
                s += &format!(
                    "<rect x=\"{left}\" y=\"{:.1}\" width=\"{:.1}\" height=\"20\" fill=\"{}\"/>\n",
                    y0 + dy,
                    (x(vals[q]) - left).max(0.5),
                    colors[q]
                );
            }
        }
    }
    let ly = h - 50.0;
    for (q, name) in ["p50", "p99", "p99.9", "max"].iter().enumerate() {
        let lx = left + 120.0 * q as f64;
        s += &format!(
            "<rect x=\"{lx}\" y=\"{ly}\" width=\"12\" height=\"12\" fill=\"{}\"/><text x=\"{:.1}\" y=\"{:.1}\">{name}</text>\n",
            colors[q],
            lx + 16.0,
            ly + 11.0
        );
    }
    s + "</svg>\n"
}

/// A built-in hog: one forked process per core, each spinning on arithmetic
/// while sweeping [`HOG_MEMORY_MIB`] MiB, until `secs` pass. Forked while
/// this process has one thread, before the flight starts.
fn start_hogs(secs: f64) -> Result<Vec<libc::pid_t>> {
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut pids = Vec::new();
    for _ in 0..n {
        // SAFETY: fork in a single-threaded process; the child only computes
        // and touches its own memory, then _exits.
        let pid = unsafe { libc::fork() };
        if pid < 0 {
            bail!("fork failed: {}", std::io::Error::last_os_error());
        }
        if pid == 0 {
            let end = std::time::Instant::now() + std::time::Duration::from_secs_f64(secs);
            let mut mem = vec![1u8; HOG_MEMORY_MIB << 20];
            let mut acc = 1u64;
            while std::time::Instant::now() < end {
                for i in (0..mem.len()).step_by(64) {
                    mem[i] = mem[i].wrapping_add(acc as u8);
                    acc = acc.wrapping_mul(6364136223846793005).wrapping_add(1);
                }
            }
            std::hint::black_box(acc);
            unsafe { libc::_exit(0) };
        }
        pids.push(pid);
    }
    Ok(pids)
}

enum Load {
    None,
    StressNg(std::process::Child),
    Hogs(Vec<libc::pid_t>),
}

fn start_load(on: bool, secs: f64) -> Result<(Load, String)> {
    if !on {
        return Ok((Load::None, "none".into()));
    }
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    let r = std::process::Command::new("stress-ng")
        .args(["--cpu", &n.to_string(), "--vm", "1"])
        .arg(format!("--vm-bytes={HOG_MEMORY_MIB}M"))
        .arg(format!("--timeout={}s", secs.ceil() as u64))
        .arg("--quiet")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn();
    match r {
        Ok(c) => Ok((
            Load::StressNg(c),
            format!("stress-ng --cpu {n} --vm 1 --vm-bytes {HOG_MEMORY_MIB}M"),
        )),
        Err(_) => Ok((
            Load::Hogs(start_hogs(secs)?),
            format!("built-in hog: {n} processes, CPU + {HOG_MEMORY_MIB} MiB sweep each (stress-ng not installed)"),
        )),
    }
}

fn stop_load(l: Load) {
    match l {
        Load::None => {}
        Load::StressNg(mut c) => {
            crate::launch::signal(c.id(), libc::SIGINT);
            let _ = c.wait();
        }
        Load::Hogs(pids) => {
            for p in pids {
                // SAFETY: our own children.
                unsafe {
                    libc::kill(p, libc::SIGKILL);
                    libc::waitpid(p, std::ptr::null_mut(), 0);
                }
            }
        }
    }
}

fn print_table(rep: &JitterReport, note: &str) {
    println!(
        "jitter: {:.0} s, load: {}, budgets: {}",
        rep.duration_s, rep.load, rep.budgets
    );
    println!(
        "  {:<11} {:>7} {:>7} {:>8} {:>8} {:>9} {:>9} {:>8} {:>8} {:>6} {:>8}  budget",
        "loop",
        "period",
        "cycles",
        "p50 us",
        "p99 us",
        "p99.9 us",
        "max us",
        "run p50",
        "run max",
        "miss",
        "vs cyc"
    );
    for r in &rep.loops {
        println!(
            "  {:<11} {:>7} {:>7} {:>8.1} {:>8.1} {:>9.1} {:>9.1} {:>8.1} {:>8.1} {:>6} {:>8}  {}",
            r.service,
            r.period_us,
            r.cycles,
            r.wake_p50_us,
            r.wake_p99_us,
            r.wake_p999_us,
            r.wake_max_us,
            r.run_p50_us,
            r.run_max_us,
            r.deadline_misses,
            if r.cyclictest_p999_us > 0.0 {
                format!("{:.2}", r.p999_vs_cyclictest)
            } else {
                "-".into()
            },
            if r.over_budget.is_empty() {
                "ok".to_string()
            } else {
                format!("OVER: {}", r.over_budget)
            }
        );
        if !(r.sched_fifo && r.mlocked && r.pinned) {
            println!(
                "  {:<11} warning: not at production RT settings (fifo {}, mlock {}, pinned {})",
                "", r.sched_fifo, r.mlocked, r.pinned
            );
        }
    }
    for c in rep.reference["runs"].as_array().into_iter().flatten() {
        println!(
            "  cyclictest  period {:>6} us prio {:>2} cpu {:>2}: p50 {:>6.1} p99 {:>7.1} p99.9 {:>7.1} max {:>8.1} us, {} of {} wake-ups >= 1 period late",
            c["period_us"],
            c["priority"],
            c["cpu"].as_u64().map_or("-".to_string(), |n| n.to_string()),
            c["p50_us"].as_f64().unwrap_or(0.0),
            c["p99_us"].as_f64().unwrap_or(0.0),
            c["p999_us"].as_f64().unwrap_or(0.0),
            c["max_us"].as_f64().unwrap_or(0.0),
            c["late_cycles"],
            c["cycles"]
        );
    }
    if !note.is_empty() {
        println!("  reference: {note}");
    }
    println!(
        "  vehicle services together: {:.1} % of one core",
        100.0 * rep.vehicle_cpu_share
    );
    println!("  {}", if rep.pass { "PASS" } else { "FAIL" });
}

pub fn run(a: JitterArgs) -> Result<ExitCode> {
    if !(a.duration.is_finite() && (MIN_DURATION_S..=MAX_DURATION_S).contains(&a.duration)) {
        bail!(
            "--duration {} s: must be in [{MIN_DURATION_S}, {MAX_DURATION_S}] s",
            a.duration
        );
    }
    let mut needed = vec!["sim"];
    needed.extend(
        crate::spawn::FLIGHT_SERVICES
            .iter()
            .filter(|n| **n != "laser" && !crate::spawn::is_link(n)),
    );
    let bin_dir = crate::launch::binary_dir(&needed, true)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for f in ["health.json", "jitter.json", "jitter.svg", "summary.json"] {
        let _ = std::fs::remove_file(a.out.join(f));
    }
    let scenario = a.out.join("jitter-hover.toml");
    std::fs::write(&scenario, hover_scenario_toml(a.duration))
        .with_context(|| format!("writing {}", scenario.display()))?;
    let domain = format!("haptop_jitter_{}_", std::process::id());
    // Write back what earlier work left dirty (a build just before, say)
    // now, so its disk interrupts do not land in the measurement.
    // SAFETY: sync(2) takes no arguments and cannot fail.
    unsafe { libc::sync() };
    // The load outlives the flight's start-up and shutdown.
    let (load, load_desc) = start_load(a.load, a.duration + 10.0)?;
    let r = crate::spawn::run(&crate::spawn::SpawnArgs {
        scenario: scenario.display().to_string(),
        out: a.out.clone(),
        bin_dir,
        vehicle_domain: domain.clone(),
        ground_domain: domain,
        quiet: true,
        adopt: false,
        link: Default::default(),
        record: false,
    });
    stop_load(load);
    let code = r?;
    if code == 130 {
        eprintln!("haptop: jitter run interrupted");
        return Ok(ExitCode::from(130));
    }
    let hpath = a.out.join("health.json");
    let h: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&hpath).with_context(|| format!("reading {}", hpath.display()))?,
    )
    .with_context(|| format!("parsing {}", hpath.display()))?;
    let loops = loops_from_health(&h, a.budgets, a.duration);
    if loops.is_empty() {
        bail!("{}: no loop reported its health", hpath.display());
    }
    let pass = code == 0 && loops.iter().all(|r| r.over_budget.is_empty());
    let rep = JitterReport {
        duration_s: a.duration,
        load: load_desc,
        budgets: format!("{:?}", a.budgets).to_lowercase(),
        loops,
        reference: h["reference"].clone(),
        vehicle_cpu_share: h["vehicle_cpu_share"].as_f64().unwrap_or(f64::NAN),
        pass,
    };
    write(
        &a.out.join("jitter.json"),
        &(serde_json::to_string_pretty(&rep)? + "\n"),
    )?;
    write(&a.out.join("jitter.svg"), &svg(&rep.loops, &rep.reference))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print_table(&rep, h["reference"]["note"].as_str().unwrap_or(""));
        if code != 0 {
            println!(
                "  the hover flight itself failed (world exit {code}); see {}",
                a.out.join("logs").display()
            );
        }
        println!("  wrote {}", a.out.join("jitter.json").display());
    }
    Ok(if pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn write(p: &Path, s: &str) -> Result<()> {
    std::fs::write(p, s).with_context(|| format!("writing {}", p.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(service: &str, p999: f64, cyc: f64, misses: u64, cycles: u64) -> LoopRow {
        LoopRow {
            service: service.into(),
            period_us: 1000,
            cycles,
            expected_cycles: cycles,
            wake_p50_us: 5.0,
            wake_p99_us: 10.0,
            wake_p999_us: p999,
            wake_max_us: p999 * 2.0,
            run_p50_us: 3.0,
            run_max_us: 9.0,
            deadline_misses: misses,
            sched_fifo: true,
            mlocked: true,
            pinned: true,
            cyclictest_p999_us: cyc,
            p999_vs_cyclictest: if cyc > 0.0 { p999 / cyc } else { 0.0 },
            cyclictest_late_fraction: 0.0,
            over_budget: String::new(),
        }
    }

    #[test]
    fn atom_budget_is_100us_and_zero_misses_for_haptic() {
        assert!(judge(&row("haptic", 99.0, 0.0, 0, 1000), Budgets::Atom).is_empty());
        assert!(judge(&row("haptic", 101.0, 0.0, 0, 1000), Budgets::Atom).contains("p99.9"));
        assert!(judge(&row("haptic", 50.0, 0.0, 1, 1000), Budgets::Atom).contains("misses"));
    }

    #[test]
    fn relative_budget_is_a_ratio_to_cyclictest() {
        assert!(judge(&row("haptic", 190.0, 100.0, 1, 1000), Budgets::Relative).is_empty());
        assert!(!judge(&row("haptic", 210.0, 100.0, 0, 1000), Budgets::Relative).is_empty());
        assert!(!judge(&row("haptic", 10.0, 100.0, 2, 1000), Budgets::Relative).is_empty());
        assert!(!judge(&row("haptic", 10.0, 100.0, 0, 0), Budgets::Relative).is_empty());
        // A restarted loop (its last instance ran 39 of 6000 cycles) fails.
        let mut r = row("controller", 10.0, 100.0, 0, 39);
        r.expected_cycles = 6000;
        assert!(judge(&r, Budgets::Relative).contains("39 of 6000"));
        // A platform that itself woke 1 % of cycles a period late allows
        // 2 % + 0.1 % misses.
        let mut r = row("controller", 10.0, 100.0, 21, 1000);
        r.cyclictest_late_fraction = 0.01;
        assert!(judge(&r, Budgets::Relative).is_empty());
        r.deadline_misses = 22;
        assert!(judge(&r, Budgets::Relative).contains("misses"));
    }

    #[test]
    fn hover_scenario_is_valid_and_lasts_the_duration() {
        let s = sim::scenario::Scenario::from_toml_str(&hover_scenario_toml(12.5), "gen").unwrap();
        assert_eq!(s.duration_s, 12.5);
        assert_eq!(s.checks.suite, "none");
    }

    #[test]
    fn health_rows_and_plot() {
        let h = serde_json::json!({
            "services": {
                "sim": {"period_us": 1000, "cycles": 10},
                "haptic": {"period_us": 1000, "cycles": 5000, "wake_p999_us": 80.0, "deadline_misses": 0,
                           "reference_p999_us": 50.0, "p999_vs_reference": 1.6},
                "controller": {"period_us": 5000, "cycles": 1000, "wake_p999_us": 300.0, "deadline_misses": 0}
            },
            "reference": {"runs": [
                {"period_us": 1000, "priority": 80, "cycles": 1000, "late_cycles": 10, "p50_us": 3.0, "p99_us": 9.0, "p999_us": 50.0, "max_us": 200.0},
                {"period_us": 5000, "priority": 70, "cycles": 100, "p999_us": 1000.0},
                {"period_us": 5000, "priority": 75, "cycles": 100, "p999_us": 100.0}
            ]}
        });
        let l = loops_from_health(&h, Budgets::Atom, 5.0);
        assert_eq!(l.len(), 2);
        assert_eq!(l[0].service, "haptic");
        assert!(l[0].over_budget.is_empty());
        assert!(l[1].over_budget.contains("p99.9"));
        assert!((l[0].cyclictest_late_fraction - 0.01).abs() < 1e-12);
        // The controller (priority 75) is compared with cyclictest at 75.
        assert_eq!(l[1].cyclictest_p999_us, 100.0);
        assert!((l[1].p999_vs_cyclictest - 3.0).abs() < 1e-12);
        let s = svg(&l, &h["reference"]);
        assert!(s.starts_with("<svg") && s.contains("haptic") && s.contains("cyclictest"));
    }
}
