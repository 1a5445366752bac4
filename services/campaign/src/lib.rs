//! `haptop campaign` (issue 18, item 4): N random worlds of the documented
//! classes ([`gen`], `README.md`), each flown in process
//! ([`sim::fly_in_process`]) on J threads, judged by the vehicle's clearance
//! against r_u (Table 1: a *collision* is the vehicle's centre closer than
//! r_u to a surface) and by the setpoint's, and summed up in
//! `summary.json`, `histogram.svg`, `worlds.csv` and one scenario TOML per
//! worst case ([`report`]).
//!
//! Deterministic: world i is a function of (campaign seed, i) alone
//! ([`gen::world_seed`]), each flight of its scenario alone, and the results
//! are kept by index, so the figures do not depend on `--jobs` nor on the
//! order in which the threads finish.

pub mod gen;
pub mod report;

pub use gen::{generate, to_toml, world_seed, Class, GeneratedWorld};

use serde::Serialize;
use sim::flight::FlightParams;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Which worlds a campaign flies.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// How many.
    pub worlds: usize,
    /// The campaign seed S.
    pub seed: u64,
    /// The classes, cycled through: world i is of `classes[i % len]`.
    pub classes: Vec<Class>,
}

impl Plan {
    /// `worlds` worlds of every class.
    pub fn new(worlds: usize, seed: u64) -> Plan {
        Plan {
            worlds,
            seed,
            classes: Class::ALL.to_vec(),
        }
    }

    /// The class of world `i`.
    pub fn class_of(&self, i: usize) -> Class {
        self.classes
            .get(i % self.classes.len().max(1))
            .copied()
            .unwrap_or(Class::Pillars)
    }

    /// The seed of world `i`.
    pub fn seed_of(&self, i: usize) -> u64 {
        world_seed(self.seed, i as u64)
    }
}

/// What one flown world gave: the flight's [`sim::report::Summary`] figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldResult {
    pub index: usize,
    pub class: Class,
    pub seed: u64,
    /// The vehicle's least clearance to any surface \[m\].
    pub min_clearance_m: f64,
    /// The setpoint x_d's least clearance \[m\].
    pub min_setpoint_clearance_m: f64,
    /// `min_clearance_m < r_u`.
    pub collision: bool,
    pub max_tracking_error_m: f64,
    /// Flight time \[s\].
    pub duration_s: f64,
}

/// A world that could not be flown: a generator bug or a panic in the flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldError {
    pub index: usize,
    pub class: Class,
    pub seed: u64,
    pub message: String,
}

/// Flies the world of `class` and `seed` (index `index` of its campaign).
/// A panic in the flight is caught and returned as an error: it is a bug,
/// and the campaign reports it with the seed that reproduces it.
pub fn fly_world(
    index: usize,
    class: Class,
    seed: u64,
    params: &FlightParams,
) -> Result<WorldResult, WorldError> {
    let err = |message: String| WorldError {
        index,
        class,
        seed,
        message,
    };
    let w = generate(class, seed).map_err(err)?;
    let p = params.clone();
    let flown = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
        sim::fly_in_process(w.scenario, p, |_| {}).0
    }));
    match flown {
        Ok(s) => Ok(WorldResult {
            index,
            class,
            seed,
            min_clearance_m: s.min_clearance_m,
            min_setpoint_clearance_m: s.min_setpoint_clearance_m,
            collision: s.collision,
            max_tracking_error_m: s.max_tracking_error_m,
            duration_s: s.duration_s,
        }),
        Err(e) => {
            let what = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "a panic".into());
            Err(err(format!("the flight panicked: {what}")))
        }
    }
}

/// Where a running campaign stands (handed to the progress callback).
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    pub done: usize,
    pub total: usize,
    pub collisions: usize,
    pub errors: usize,
    /// The least vehicle clearance so far \[m\] (∞ before the first world).
    pub min_clearance_m: f64,
    pub elapsed_s: f64,
}

/// A finished (or interrupted) campaign.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub plan: Plan,
    pub jobs: usize,
    /// The flown worlds, by index.
    pub results: Vec<WorldResult>,
    /// The worlds that failed, by index.
    pub errors: Vec<WorldError>,
    /// Stopped before every world was flown.
    pub interrupted: bool,
    /// Wall time of the whole run \[s\].
    pub wall_s: f64,
    /// Wall time the threads spent flying (summed over threads) \[s\].
    pub busy_s: f64,
    /// CPU time the threads spent flying (summed over threads) \[s\]: on a
    /// loaded machine less than `busy_s`.
    pub cpu_s: f64,
}

impl Outcome {
    /// Worlds flown or failed.
    pub fn done(&self) -> usize {
        self.results.len() + self.errors.len()
    }
}

/// CPU time of the calling thread \[ns\] (`CLOCK_THREAD_CPUTIME_ID`; 0 if
/// the clock cannot be read).
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime(2) writes the timespec it is given.
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The number of cores (the default for `--jobs`).
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs `f(i)` for every `i < n` on `jobs` threads (an atomic work index),
/// until `stop()` is true; returns what was done, by index.
fn par_map<T: Send>(
    n: usize,
    jobs: usize,
    stop: &(dyn Fn() -> bool + Sync),
    f: &(dyn Fn(usize) -> T + Sync),
    on_tick: &mut dyn FnMut(&[Option<T>], usize),
) -> Vec<Option<T>> {
    let next = AtomicUsize::new(0);
    let running = AtomicUsize::new(jobs.max(1));
    let out: Mutex<Vec<Option<T>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1) {
            sc.spawn(|| {
                loop {
                    if stop() {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= n {
                        break;
                    }
                    let r = f(i);
                    if let Ok(mut o) = out.lock() {
                        o[i] = Some(r);
                    }
                }
                running.fetch_sub(1, Ordering::SeqCst);
            });
        }
        loop {
            let live = running.load(Ordering::SeqCst);
            if let Ok(o) = out.lock() {
                on_tick(&o, live);
            }
            if live == 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    out.into_inner().unwrap_or_default()
}

/// Flies the plan's worlds on `jobs` threads (0 = [`default_jobs`]) with the
/// flight parameters `params`. `stop` is asked before each world: once true,
/// no new world starts, the ones in flight finish, and the outcome is
/// `interrupted`. `progress` is called on the calling thread about every
/// 100 ms and once at the end.
pub fn run(
    plan: &Plan,
    jobs: usize,
    params: &FlightParams,
    stop: &(dyn Fn() -> bool + Sync),
    progress: &mut dyn FnMut(&Progress),
) -> Outcome {
    let jobs = if jobs == 0 { default_jobs() } else { jobs };
    let t0 = Instant::now();
    let busy_ns = AtomicU64::new(0);
    let cpu_ns = AtomicU64::new(0);
    let fly = |i: usize| {
        let (t, c) = (Instant::now(), thread_cpu_ns());
        let r = fly_world(i, plan.class_of(i), plan.seed_of(i), params);
        busy_ns.fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        cpu_ns.fetch_add(thread_cpu_ns().saturating_sub(c), Ordering::Relaxed);
        r
    };
    let mut tick = |o: &[Option<Result<WorldResult, WorldError>>], _live: usize| {
        let mut p = Progress {
            done: 0,
            total: plan.worlds,
            collisions: 0,
            errors: 0,
            min_clearance_m: f64::INFINITY,
            elapsed_s: t0.elapsed().as_secs_f64(),
        };
        for r in o.iter().flatten() {
            p.done += 1;
            match r {
                Ok(w) => {
                    p.collisions += usize::from(w.collision);
                    p.min_clearance_m = p.min_clearance_m.min(w.min_clearance_m);
                }
                Err(_) => p.errors += 1,
            }
        }
        progress(&p);
    };
    let done = par_map(plan.worlds, jobs, stop, &fly, &mut tick);
    let mut results = Vec::new();
    let mut errors = Vec::new();
    let mut missing = false;
    for r in done {
        match r {
            Some(Ok(w)) => results.push(w),
            Some(Err(e)) => errors.push(e),
            None => missing = true,
        }
    }
    Outcome {
        plan: plan.clone(),
        jobs,
        results,
        errors,
        interrupted: missing,
        wall_s: t0.elapsed().as_secs_f64(),
        busy_s: busy_ns.load(Ordering::Relaxed) as f64 * 1e-9,
        cpu_s: cpu_ns.load(Ordering::Relaxed) as f64 * 1e-9,
    }
}

/// Flies the scenario files `paths` again exactly as `haptop sim FILE
/// --in-process` does (load, default parameters), on `jobs` threads; each
/// result is the flight's summary or why the file did not load.
pub fn refly_files(
    paths: &[std::path::PathBuf],
    jobs: usize,
    params: &FlightParams,
) -> Vec<Result<sim::report::Summary, String>> {
    let f = |i: usize| {
        let path = paths[i].to_string_lossy();
        let s = sim::scenario::Scenario::load(&path).map_err(|e| e.to_string())?;
        Ok(sim::fly_in_process(s, params.clone(), |_| {}).0)
    };
    par_map(paths.len(), jobs, &|| false, &f, &mut |_, _| {})
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err("not flown".into())))
        .collect()
}
