//! `replay --service avoidance`: feeds the recorded laser scans, vehicle
//! states, trajectory and joystick setpoints through the avoidance
//! algorithm and compares what it computes with the recorded
//! `ObstacleVelocity` samples, cycle by cycle.
//!
//! The avoidance service runs one cycle per recorded `ObstacleVelocity`
//! (100 Hz). Each cycle is replayed with `now` = that sample's `t_ns` and
//! the latest input of each topic the service could have seen then,
//! through the service's own per-cycle step (`avoidance::AvoidanceState::step`, which its
//! process shell runs too) with the service's freshness limits.
//!
//! Which inputs a cycle saw is known up to a few microseconds only: an
//! input is published at some instant between its `t_ns` and the
//! recorder's receive time, and the service polls its inputs during
//! `race_window` before it publishes its output. An input whose publish
//! window overlaps the cycle's poll window may or may not have been seen.
//! For such cycles every combination (per topic: the newest certain input
//! or one of the uncertain newer ones) is computed and the closest to the
//! recording is kept; its state carries on. A scan that produced an
//! `ObstacleMap` was seen exactly when that map was published. A
//! regression (a changed algorithm) moves every combination away from the
//! recording and fails; a race does not.
//!
//! Counted apart, not failed:
//! - warm-up: when the recording began while the service was already
//!   running (its first recorded output has `seq` > 1), the cycles up to
//!   `warmup` after the first scan the replay could project (the service's
//!   blind-sector memory holds scans from before the recording);
//! - not verifiable: a cycle beyond tolerance whose newest input of some
//!   topic is followed by a `seq` gap, i.e. the service may have used a
//!   sample the recorder lost between two polls.
//!
//! A restarted service (output `seq` starting again) is replayed from a
//! fresh state; outputs the recorder missed are replayed without
//! comparison at evenly spaced times.

use crate::read::{Rec, Recording};
use avoidance::{AvoidParams, AvoidanceInputs, AvoidanceState};
use ipc_types::*;
use std::collections::HashMap;

/// How the comparison is judged.
#[derive(Debug, Clone, Copy)]
pub struct ReplayOptions {
    /// Largest accepted |Δv_ob| \[m/s\].
    pub tol_mps: f64,
    /// Largest accepted |Δd_min| \[m\] (∞ must match ∞).
    pub tol_m: f64,
    /// Largest accepted |Δyaw_target| \[rad\] (NaN must match NaN).
    pub tol_rad: f64,
    /// Time before its output in which the service polls its inputs \[ns\].
    pub race_window_ns: u64,
    /// Uncompared cycles after the first projected scan of a recording
    /// that began while the service ran \[ns\].
    pub warmup_ns: u64,
    pub params: AvoidParams,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        let params = AvoidParams::default();
        Self {
            tol_mps: 1e-6,
            tol_m: 1e-6,
            tol_rad: 1e-6,
            race_window_ns: 1_000_000,
            warmup_ns: (params.blind_memory_s.max(0.0) * 1e9) as u64 + 100_000_000,
            params,
        }
    }
}

/// Outcome of a replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Recorded ObstacleVelocity samples (= service cycles seen).
    pub outputs: u64,
    /// Of those, compared.
    pub compared: u64,
    /// Skipped as warm-up.
    pub warmup: u64,
    /// Cycles the recorder missed (output seq gaps), replayed blind.
    pub missing_outputs: u64,
    /// Service restarts seen (output seq restarting).
    pub restarts: u64,
    /// Cycles with more than one candidate input set.
    pub ambiguous_cycles: u64,
    /// Inputs used: scans, vehicle states, trajectory setpoints, joystick.
    pub inputs: [u64; 4],
    pub max_dv_mps: f64,
    /// Time of the worst |Δv_ob| since the first output \[s\].
    pub max_dv_at_s: f64,
    pub max_dd_m: f64,
    pub max_dyaw_rad: f64,
    /// Cycles whose laser_ok, hold_translation, n_inside or scan_t_ns differ.
    pub flag_mismatches: u64,
    /// Cycles beyond any tolerance.
    pub failed_cycles: u64,
    /// Cycles beyond a tolerance for which an input they may have used was
    /// never recorded (lost between the recorder's polls): not verifiable,
    /// not failed.
    pub unverifiable_cycles: u64,
    /// The worst cycle beyond a tolerance: (recorded, replayed).
    pub worst: Option<(ObstacleVelocity, ObstacleVelocity)>,
    pub pass: bool,
}

/// The avoidance service's own step and state (`avoidance::AvoidanceState`,
/// what its process shell runs), fed with recorded samples.
#[derive(Clone)]
struct State(AvoidanceState);

impl State {
    fn new(p: &AvoidParams) -> Self {
        State(AvoidanceState::new(*p))
    }

    /// One cycle at `now` with the latest input of each topic, each with
    /// its age: the step judges them against its own limits, as in flight.
    fn cycle(
        &mut self,
        now: u64,
        scan: Option<&LaserScan>,
        veh: Option<&VehicleState>,
        sp: Option<&TrajectorySetpoint>,
        joy: Option<&JoystickSetpoint>,
    ) -> ObstacleVelocity {
        let inputs = AvoidanceInputs {
            scan: Aged::at(scan, now),
            vehicle: Aged::at(veh, now),
            setpoint: Aged::at(sp, now),
            joystick: Aged::at(joy, now),
        };
        self.0.step(&inputs, now).vel
    }
}

/// One input stream: samples with the window in which each was published.
struct Stream<T> {
    /// (earliest, latest publish time \[ns\], sample), in recorded order.
    items: Vec<(u64, u64, T)>,
    /// Index of the newest input certainly seen (monotone).
    committed: Option<usize>,
    /// Scan pointer: first index not yet certain.
    certain_end: usize,
}

impl<T: Stamped> Stream<T> {
    fn new(recs: Vec<Rec<T>>, window: impl Fn(&Rec<T>) -> (u64, u64)) -> Self {
        Stream {
            items: recs
                .into_iter()
                .map(|r| {
                    let (lo, hi) = window(&r);
                    (lo, hi.max(lo), r.sample)
                })
                .collect(),
            committed: None,
            certain_end: 0,
        }
    }

    /// Candidates at a cycle polling in `(a, b]`: the newest certain input
    /// first, then up to `max` uncertain newer ones (the newest kept).
    fn candidates(&mut self, a: u64, b: u64, max: usize) -> Vec<Option<usize>> {
        while self.certain_end < self.items.len() && self.items[self.certain_end].1 <= a {
            self.certain_end += 1;
        }
        let certain = self.certain_end.checked_sub(1);
        let base = match (certain, self.committed) {
            (Some(c), Some(k)) => Some(c.max(k)),
            (c, k) => c.or(k),
        };
        let start = base.map_or(0, |b| b + 1);
        let mut unc: Vec<usize> = (start..self.items.len())
            .take_while(|&j| self.items[j].0 <= b)
            .collect();
        if unc.len() > max {
            unc.drain(..unc.len() - max);
        }
        let mut out = vec![base];
        out.extend(unc.into_iter().map(Some));
        out
    }

    fn get(&self, i: Option<usize>) -> Option<&T> {
        i.map(|i| &self.items[i].2)
    }

    /// Whether the publisher sent samples the recorder missed right after
    /// input `i` (so a cycle that used `i` as the newest may have seen one
    /// of those instead).
    fn gap_after(&self, i: Option<usize>) -> bool {
        match i {
            Some(i) => self
                .items
                .get(i + 1)
                .is_some_and(|n| n.2.seq() > self.items[i].2.seq() + 1),
            None => false,
        }
    }

    fn commit(&mut self, i: Option<usize>) {
        if i > self.committed {
            self.committed = i;
        }
    }
}

fn diff_f(a: f64, b: f64) -> f64 {
    if a.is_nan() && b.is_nan() || a == b {
        0.0
    } else {
        (a - b).abs()
    }
}

fn dv(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let d = [diff_f(a[0], b[0]), diff_f(a[1], b[1]), diff_f(a[2], b[2])];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if n.is_nan() {
        f64::INFINITY
    } else {
        n
    }
}

/// Differences (v_ob, d_min, yaw, flags) of a replayed cycle.
fn diffs(rec: &ObstacleVelocity, out: &ObstacleVelocity) -> (f64, f64, f64, bool) {
    // scan_t_ns is compared where recorded (0 in recordings made before
    // ObstacleVelocity v2, and 0 whenever laser_ok = 0, compared there)
    let flags = rec.laser_ok != out.laser_ok
        || rec.hold_translation != out.hold_translation
        || rec.n_inside != out.n_inside
        || (rec.scan_t_ns != 0 && rec.scan_t_ns != out.scan_t_ns);
    (
        dv(&rec.v_ob_mps, &out.v_ob_mps),
        diff_f(rec.d_min_m, out.d_min_m),
        diff_f(rec.yaw_target_rad, out.yaw_target_rad),
        flags,
    )
}

fn score(d: (f64, f64, f64, bool)) -> f64 {
    let cap = |x: f64| if x.is_finite() { x.min(1e3) } else { 1e3 };
    cap(d.0) + cap(d.1) + cap(d.2) + if d.3 { 1e4 } else { 0.0 }
}

/// Replays the avoidance service over a recording.
pub fn replay_avoidance(rec: &mut Recording, o: &ReplayOptions) -> Result<ReplayReport, String> {
    let outs = rec.samples::<ObstacleVelocity>();
    if outs.is_empty() {
        return Err(format!(
            "the recording has no {} samples to compare with",
            OBSTACLE_VELOCITY.name
        ));
    }
    let maps = rec.samples::<ObstacleMap>();
    let mut map_time: HashMap<u64, u64> = HashMap::new();
    for m in &maps {
        map_time.entry(m.sample.scan_t_ns).or_insert(m.sample.t_ns);
    }
    // published at or after its t_ns, received by the recorder at log_time
    fn window<T>(r: &Rec<T>) -> (u64, u64) {
        (r.publish_time, r.log_time)
    }
    let mut scans = Stream::new(rec.samples::<LaserScan>(), |r| {
        match map_time.get(&r.sample.t_ns) {
            Some(&m) => (m, m),
            None => window(r),
        }
    });
    let mut vehs = Stream::new(rec.samples::<VehicleState>(), window);
    let mut sps = Stream::new(rec.samples::<TrajectorySetpoint>(), window);
    let mut joys = Stream::new(rec.samples::<JoystickSetpoint>(), window);
    let mut rep = ReplayReport {
        inputs: [
            scans.items.len() as u64,
            vehs.items.len() as u64,
            sps.items.len() as u64,
            joys.items.len() as u64,
        ],
        ..Default::default()
    };
    let p = &o.params;
    let mut state = State::new(p);
    let t_first = outs[0].sample.t_ns;
    // The service ran before the recording began: warm up after its first
    // projected scan.
    let mut warm_until: Option<u64> = if outs[0].sample.seq > 1 {
        Some(u64::MAX)
    } else {
        None
    };
    let mut prev: Option<(u64, u64)> = None; // (seq, t_ns) of the previous output
    const MAX_UNCERTAIN: usize = 2;
    let mut worst_score: Option<f64> = None;

    for r in &outs {
        let out = &r.sample;
        let b = out.t_ns;
        if let Some((pseq, pt)) = prev {
            if out.seq <= pseq {
                // the service restarted: fresh state
                rep.restarts += 1;
                // (a restarted service gets each topic's newest sample as
                // history: the streams carry on)
                state = State::new(p);
                warm_until = None;
            } else if out.seq > pseq + 1 {
                // cycles the recorder missed: replayed at evenly spaced times
                let missing = out.seq - pseq - 1;
                rep.missing_outputs += missing;
                for k in 1..=missing.min(1_000) {
                    let t = pt + (b.saturating_sub(pt)) * k / (missing + 1);
                    let a = t.saturating_sub(o.race_window_ns);
                    // the natural choice: every input published before t
                    let c = [
                        *scans.candidates(a, t, 64).last().unwrap_or(&None),
                        *vehs.candidates(a, t, 64).last().unwrap_or(&None),
                        *sps.candidates(a, t, 64).last().unwrap_or(&None),
                        *joys.candidates(a, t, 64).last().unwrap_or(&None),
                    ];
                    state.cycle(
                        t,
                        scans.get(c[0]),
                        vehs.get(c[1]),
                        sps.get(c[2]),
                        joys.get(c[3]),
                    );
                    scans.commit(c[0]);
                    vehs.commit(c[1]);
                    sps.commit(c[2]);
                    joys.commit(c[3]);
                }
            }
        }
        let a = match prev {
            Some((_, pt)) => pt.max(b.saturating_sub(o.race_window_ns)),
            None => b.saturating_sub(o.race_window_ns),
        };
        prev = Some((out.seq, b));
        let cs = scans.candidates(a, b, MAX_UNCERTAIN);
        let cv = vehs.candidates(a, b, MAX_UNCERTAIN);
        let cp = sps.candidates(a, b, MAX_UNCERTAIN);
        let cj = joys.candidates(a, b, MAX_UNCERTAIN);
        let n_hyp = cs.len() * cv.len() * cp.len() * cj.len();
        if n_hyp > 1 {
            rep.ambiguous_cycles += 1;
        }
        // the natural hypothesis (every input published before the output
        // seen) first; another replaces it only when strictly closer
        let mut best: Option<(f64, [Option<usize>; 4], State, ObstacleVelocity)> = None;
        for &s in cs.iter().rev() {
            for &v in cv.iter().rev() {
                for &sp in cp.iter().rev() {
                    for &j in cj.iter().rev() {
                        let mut st = state.clone();
                        let y = st.cycle(b, scans.get(s), vehs.get(v), sps.get(sp), joys.get(j));
                        let sc = score(diffs(out, &y));
                        if best.as_ref().is_none_or(|bst| sc < bst.0) {
                            best = Some((sc, [s, v, sp, j], st, y));
                        }
                    }
                }
            }
        }
        let (_, chosen, st, y) = best.expect("at least one hypothesis");
        state = st;
        scans.commit(chosen[0]);
        vehs.commit(chosen[1]);
        sps.commit(chosen[2]);
        joys.commit(chosen[3]);

        if let Some(w) = warm_until {
            if w == u64::MAX && state.0.has_features() {
                warm_until = Some(b + o.warmup_ns);
            }
            if b < warm_until.unwrap_or(0) {
                rep.warmup += 1;
                rep.outputs += 1;
                continue;
            }
        }
        rep.outputs += 1;
        rep.compared += 1;
        let d = diffs(out, &y);
        let (ddv, ddd, ddy, flags) = d;
        if flags {
            rep.flag_mismatches += 1;
        }
        if ddv > rep.max_dv_mps {
            rep.max_dv_mps = ddv;
            rep.max_dv_at_s = b.saturating_sub(t_first) as f64 * 1e-9;
        }
        rep.max_dd_m = rep.max_dd_m.max(ddd);
        rep.max_dyaw_rad = rep.max_dyaw_rad.max(ddy);
        if ddv > o.tol_mps || ddd > o.tol_m || ddy > o.tol_rad || flags {
            let lost_input = scans.gap_after(chosen[0])
                || vehs.gap_after(chosen[1])
                || sps.gap_after(chosen[2])
                || joys.gap_after(chosen[3]);
            if lost_input {
                rep.unverifiable_cycles += 1;
            } else {
                rep.failed_cycles += 1;
                let sc = score(d);
                if worst_score.is_none_or(|w| sc > w) {
                    worst_score = Some(sc);
                    rep.worst = Some((*out, y));
                }
            }
        }
    }
    rep.pass = rep.compared > 0 && rep.failed_cycles == 0;
    Ok(rep)
}

impl ReplayReport {
    /// Human-readable summary.
    pub fn text(&self, o: &ReplayOptions) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "replay avoidance: {} recorded outputs, {} compared, {} warm-up, {} missed by the recorder, {} restarts",
            self.outputs, self.compared, self.warmup, self.missing_outputs, self.restarts
        );
        let _ = writeln!(
            s,
            "  inputs: {} scans, {} vehicle states, {} trajectory setpoints, {} joystick setpoints; {} cycles with uncertain inputs",
            self.inputs[0], self.inputs[1], self.inputs[2], self.inputs[3], self.ambiguous_cycles
        );
        let _ = writeln!(
            s,
            "  max |dv_ob| {:.3e} m/s (tolerance {:.1e}) at t = {:.3} s; max |dd_min| {:.3e} m (tol {:.1e}); max |dyaw_target| {:.3e} rad (tol {:.1e})",
            self.max_dv_mps, o.tol_mps, self.max_dv_at_s, self.max_dd_m, o.tol_m, self.max_dyaw_rad, o.tol_rad
        );
        let _ = writeln!(
            s,
            "  cycles with laser_ok/hold/n_inside/scan_t_ns mismatch: {}; cycles beyond tolerance: {}; not verifiable (an input lost by the recorder): {}",
            self.flag_mismatches, self.failed_cycles, self.unverifiable_cycles
        );
        if let Some((r, y)) = &self.worst {
            {
                let _ = writeln!(
                    s,
                    "  worst cycle (seq {}): recorded v_ob {:?} d_min {} n {} ok {} hold {}; replayed v_ob {:?} d_min {} n {} ok {} hold {}",
                    r.seq, r.v_ob_mps, r.d_min_m, r.n_inside, r.laser_ok, r.hold_translation,
                    y.v_ob_mps, y.d_min_m, y.n_inside, y.laser_ok, y.hold_translation
                );
            }
        }
        let _ = writeln!(s, "replay: {}", if self.pass { "PASS" } else { "FAIL" });
        s
    }
}
