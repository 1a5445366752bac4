//! An emulated Hokuyo UTM-30LN speaking SCIP 2.0, byte for byte.
//!
//! [`Emulator`] is a pure byte-level state machine: [`Emulator::input`]
//! takes what the host wrote and returns the sensor's replies;
//! [`Emulator::poll`] returns the streamed scan replies (one per 25 ms scan
//! while MD/MS is running). Times are host CLOCK_MONOTONIC \[ns\]; the
//! sensor's own 24-bit millisecond timer runs from them with a configurable
//! offset and drift. Ranges come from a [`ScanSource`] (normally the world
//! ray-cast of [`crate::laser::LaserModel`], which models the paper's §4.1
//! scanner: 1081 steps, 270°, 40 Hz).
//!
//! [`serve_laser`] puts the emulator on a pseudo-terminal published at a
//! symlink (`haptop emulate laser --link PATH`), so any client — haptop's
//! `laser` driver or Hokuyo's own `urg_library` — can open it as the
//! sensor's serial port.
//!
//! # Replies (SCIP 2.0 spec C-42-03320B and the UTM-30LX's behaviour)
//!
//! | command | reply |
//! |---|---|
//! | `QT` | `00`; stops MD/MS, laser off. In time-adjust mode `0E`. In SCIP 1.1 `E` |
//! | `BM` | `00`, or `02` when the laser is already on |
//! | `RS` | `00`; stops everything, leaves time-adjust mode, resets the timer |
//! | `TM0`/`TM1`/`TM2` | `00`; `TM1` adds the 4-character timer; `02` already on, `03` already off, `04` TM1 outside the mode, `01` bad code |
//! | `MDsssseeeeccinn` / `MS…` | `00` then one `99` scan reply per scan (remaining count counts down; `00` = until QT); `01`–`07` for bad fields, `0C` for a short command |
//! | `GDsssseeeecc` / `GS…` | `00` with the latest scan, `10` when the laser is off |
//! | `VV`, `PP`, `II` | identity, parameters (AMIN 0, AMAX 1080, AFRT 540, ARES 1440, SCAN 2400, DMIN 23, DMAX 60000), state |
//! | `SS` | `00`, `03` same rate, `01`/`02` bad rate (no effect on USB) |
//! | `CR`, `DB` | `04` (not on this model); `HS` `03` |
//! | `SCIP2.0` | `0E` (already SCIP 2.0); in SCIP 1.1 mode `0` and switch |
//! | anything else | `0E`; a string part over 16 characters `0G`, bad characters `0H` |
//!
//! In time-adjust mode every command but `TM` gets `0E`, as the sensor
//! refuses them (urg_library recognises the mode by QT's `0Ee`).
//!
//! # Faults ([`LaserFault`], scheduled by the scenario)
//!
//! bad checksum, truncated line, garbage burst, stall, unplug/replug (the
//! pty is closed and the symlink removed, then both are recreated; the
//! sensor itself stays powered, so it is still streaming afterwards).

use crate::laser::{LaserModel, LaserParams};
use crate::world::World;
use haptop_core::check_range;
use laser::codec::{
    self, md_command, parse_digits, push_param_line, push_scan_reply, push_simple_reply,
    push_status, push_sum_line, MAX_STEPS,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Steps of a UTM-30LN scan (0…1080).
pub const N_STEPS: usize = MAX_STEPS;

/// Where the emulator's ranges come from.
pub trait ScanSource {
    /// Fills one value per step 0…1080 \[mm\] (values below 20 are SCIP
    /// error codes) for the scan whose step 0 is at host time `step0_ns`;
    /// `sensor_ms` is the sensor timestamp the scan will carry.
    fn scan(&mut self, step0_ns: u64, sensor_ms: u32, out_mm: &mut [u32; N_STEPS]);
}

impl<F: FnMut(u64, u32, &mut [u32; N_STEPS])> ScanSource for F {
    fn scan(&mut self, step0_ns: u64, sensor_ms: u32, out_mm: &mut [u32; N_STEPS]) {
        self(step0_ns, sensor_ms, out_mm)
    }
}

/// Ranges of a scanner held at a fixed pose in a world, from the laser model
/// (what `haptop emulate laser` serves: the vehicle hovering).
#[derive(Debug, Clone)]
pub struct WorldScanSource {
    /// The world ray-cast.
    pub world: World,
    /// The UTM-30LN model (noise, range limits).
    pub model: LaserModel,
    /// Scanner position, NED \[m\].
    pub x_m: [f64; 3],
    /// Attitude body FRD → NED, `[w, x, y, z]`.
    pub q_wxyz: [f64; 4],
}

impl WorldScanSource {
    /// A level scanner 1 m above the ground (z = −1 m) at the origin.
    pub fn hovering(world: World) -> Self {
        Self {
            world,
            model: LaserModel::new(LaserParams::default()),
            x_m: [0.0, 0.0, -1.0],
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

impl ScanSource for WorldScanSource {
    fn scan(&mut self, step0_ns: u64, _sensor_ms: u32, out_mm: &mut [u32; N_STEPS]) {
        let t_s = step0_ns as f64 * 1e-9;
        self.model
            .scan(&self.world, t_s, self.x_m, self.q_wxyz, out_mm);
    }
}

/// The state the emulated sensor is in when it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    /// Powered up in SCIP 2.0, laser off (the UTM-30LN's normal start).
    #[default]
    Scip2,
    /// Answering in SCIP 1.1 (an old URG's default).
    Scip11,
    /// Left in time-adjust mode (TM0) by a previous client.
    TimeAdjust,
    /// Left streaming `MD0000108001000` by a previous client; the host
    /// attaches in the middle of a scan reply.
    Streaming,
}

/// Parameters of the emulated sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EmulatorParams {
    /// Mode at start.
    pub start_mode: StartMode,
    /// Sensor timer reading at the emulator's first call \[ms\]. Default 0.
    /// Range \[0, 2^24 − 1\] (set near 2^24 to exercise the wrap).
    pub clock_offset_ms: u32,
    /// How fast the sensor's clock runs against the host's \[ppm\]
    /// (positive: fast). Default 0. Range \[−1000, 1000\].
    pub clock_drift_ppm: f64,
    /// From a scan's step 0 to the start of its transmission \[ms\]: the
    /// 270° sweep (18.75 ms) plus processing. Default 19 ms. Range \[0, 25\].
    pub output_latency_ms: f64,
    /// Motor speed (one scan per revolution) \[rpm\]. Default 2400 (40 Hz).
    /// Range \[600, 6000\].
    pub scan_rpm: u32,
    /// Serial number in VV. Default "H1000001".
    pub serial: String,
    /// Seed of the fault generator (positions, garbage). Default 1.
    pub seed: u64,
}

impl Default for EmulatorParams {
    fn default() -> Self {
        Self {
            start_mode: StartMode::Scip2,
            clock_offset_ms: 0,
            clock_drift_ppm: 0.0,
            output_latency_ms: 19.0,
            scan_rpm: 2400,
            serial: "H1000001".to_string(),
            seed: 1,
        }
    }
}

impl EmulatorParams {
    /// Rejects non-finite and out-of-range values, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        check_range(
            "clock_offset_ms",
            f64::from(self.clock_offset_ms),
            0.0,
            f64::from(codec::MAX_4),
            "ms",
        )?;
        check_range(
            "clock_drift_ppm",
            self.clock_drift_ppm,
            -1000.0,
            1000.0,
            "ppm",
        )?;
        check_range("output_latency_ms", self.output_latency_ms, 0.0, 25.0, "ms")?;
        check_range("scan_rpm", f64::from(self.scan_rpm), 600.0, 6000.0, "rpm")?;
        if self.serial.is_empty()
            || self.serial.len() > 16
            || !self.serial.bytes().all(|b| b.is_ascii_alphanumeric())
        {
            return Err(format!(
                "serial = {:?}: must be 1 to 16 ASCII letters or digits",
                self.serial
            ));
        }
        Ok(())
    }
}

/// A fault the scenario can inject into the laser link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LaserFault {
    /// The next `scans` scan replies each get one data line whose checksum
    /// character is wrong.
    BadChecksum {
        #[serde(default = "one")]
        scans: u32,
    },
    /// The next `scans` scan replies each lose bytes from inside one data
    /// line (the line is short, its LF stays).
    TruncatedLine {
        #[serde(default = "one")]
        scans: u32,
    },
    /// `bytes` random bytes spliced into the next scan reply.
    GarbageBurst {
        #[serde(default = "sixty_four")]
        bytes: u32,
    },
    /// The sensor stops answering (no output, input ignored) for
    /// `duration_s`, then carries on.
    Stall { duration_s: f64 },
    /// The USB link goes away for `duration_s`: the pty is closed and its
    /// symlink removed, then recreated. The sensor keeps its state.
    Unplug { duration_s: f64 },
}

impl LaserFault {
    /// The emulator's fault for a scenario `[[faults]]` entry of `kind`
    /// lasting `duration_s` on a sensor scanning at `scan_rpm`:
    /// `laser_checksum` corrupts one line's checksum in every scan reply of
    /// the duration (`ceil(duration / scan period)` scans, at least one),
    /// `laser_silent` stalls the sensor (no output, input ignored) for the
    /// duration. None for any other kind.
    pub fn of_scenario(kind: &str, duration_s: f64, scan_rpm: u32) -> Option<LaserFault> {
        let d = if duration_s.is_finite() {
            duration_s.max(0.0)
        } else {
            0.0
        };
        match kind {
            "laser_checksum" => {
                let period_s = 60.0 / f64::from(scan_rpm.max(1));
                let scans = (d / period_s - 1e-9).ceil().clamp(1.0, f64::from(u32::MAX));
                Some(LaserFault::BadChecksum {
                    scans: scans as u32,
                })
            }
            "laser_silent" => Some(LaserFault::Stall { duration_s: d }),
            _ => None,
        }
    }
}

fn one() -> u32 {
    1
}
fn sixty_four() -> u32 {
    64
}

/// A fault at a time of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScheduledLaserFault {
    /// When, from the emulator's first call \[s\].
    pub at_s: f64,
    /// What.
    #[serde(flatten)]
    pub fault: LaserFault,
}

/// Counters of the emulator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Command lines received.
    pub commands: u64,
    /// Replies with an error status.
    pub error_replies: u64,
    /// Scan replies produced (sent or lost to a stall/unplug).
    pub scans: u64,
    /// Scan replies corrupted by an injected fault.
    pub scans_corrupted: u64,
    /// Scan replies not sent (stalled or unplugged).
    pub scans_lost: u64,
    /// Faults applied.
    pub faults: u64,
}

/// One emitted scan, as the emulator's log keeps it (for tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EmittedScan {
    /// The sensor timestamp it carried \[ms, 24-bit\].
    pub sensor_ms: u32,
    /// Host time of its step 0 \[ns\].
    pub step0_ns: u64,
    /// True when a fault corrupted it (or it was lost).
    pub corrupted: bool,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    cmd: [u8; 15],
    tag: [u8; 17],
    tag_len: usize,
    start: usize,
    end: usize,
    cluster: usize,
    interval: u32,
    chars: usize,
    /// Scans still to send; `None`: until QT.
    left: Option<u32>,
    skip: u32,
    /// First scan index this stream may send.
    first_k: u64,
}

/// The emulated UTM-30LN.
pub struct Emulator<S: ScanSource> {
    p: EmulatorParams,
    source: S,
    t0_ns: Option<u64>,
    period_ns: f64,
    scip11: bool,
    time_adjust: bool,
    laser_on: bool,
    stream: Option<Stream>,
    /// Host time of scan 0's step 0.
    next_k: u64,
    timer_base_ms: f64,
    bitrate: u32,
    line: Vec<u8>,
    out: Vec<u8>,
    scan_buf: [u32; N_STEPS],
    values: Vec<u32>,
    last_scan: Option<(u32, [u32; N_STEPS])>,
    schedule: Vec<ScheduledLaserFault>,
    bad_checksum: u32,
    truncate: u32,
    garbage: u32,
    cut_first_reply: bool,
    stall_until_ns: u64,
    unplug_until_ns: u64,
    rng: SmallRng,
    stats: EmulatorStats,
    log: VecDeque<EmittedScan>,
    log_cap: usize,
}

impl<S: ScanSource> Emulator<S> {
    /// A sensor in `p.start_mode`. Invalid parameters fall back to the
    /// defaults (call [`EmulatorParams::validate`] first to reject them).
    pub fn new(p: EmulatorParams, source: S) -> Self {
        let p = if p.validate().is_ok() {
            p
        } else {
            EmulatorParams::default()
        };
        let mut e = Self {
            period_ns: 60e9 / f64::from(p.scan_rpm) / (1.0 + p.clock_drift_ppm * 1e-6),
            rng: SmallRng::seed_from_u64(p.seed),
            timer_base_ms: f64::from(p.clock_offset_ms),
            p,
            source,
            t0_ns: None,
            scip11: false,
            time_adjust: false,
            laser_on: false,
            stream: None,
            next_k: 0,
            bitrate: 115_200,
            line: Vec::with_capacity(256),
            out: Vec::with_capacity(2 * codec::MAX_SCAN_REPLY_BYTES),
            scan_buf: [0; N_STEPS],
            values: Vec::with_capacity(N_STEPS),
            last_scan: None,
            schedule: Vec::new(),
            bad_checksum: 0,
            truncate: 0,
            garbage: 0,
            cut_first_reply: false,
            stall_until_ns: 0,
            unplug_until_ns: 0,
            stats: EmulatorStats::default(),
            log: VecDeque::new(),
            log_cap: 0,
        };
        match e.p.start_mode {
            StartMode::Scip2 => {}
            StartMode::Scip11 => e.scip11 = true,
            StartMode::TimeAdjust => e.time_adjust = true,
            StartMode::Streaming => {
                e.laser_on = true;
                e.cut_first_reply = true;
                e.stream = Some(Stream {
                    cmd: md_command(false, 0, 1080, 1, 0, 0),
                    tag: [0; 17],
                    tag_len: 0,
                    start: 0,
                    end: 1080,
                    cluster: 1,
                    interval: 0,
                    chars: 3,
                    left: None,
                    skip: 0,
                    first_k: 0,
                });
            }
        }
        e
    }

    /// Schedules faults (times from the emulator's first call).
    pub fn schedule(&mut self, faults: &[ScheduledLaserFault]) {
        self.schedule.extend_from_slice(faults);
        self.schedule.sort_by(|a, b| b.at_s.total_cmp(&a.at_s));
    }

    /// Applies a fault now.
    pub fn inject(&mut self, fault: LaserFault, t_ns: u64) {
        self.stats.faults += 1;
        match fault {
            LaserFault::BadChecksum { scans } => self.bad_checksum += scans.max(1),
            LaserFault::TruncatedLine { scans } => self.truncate += scans.max(1),
            LaserFault::GarbageBurst { bytes } => self.garbage += bytes.max(1),
            LaserFault::Stall { duration_s } => {
                self.stall_until_ns = t_ns.saturating_add(secs_ns(duration_s));
            }
            LaserFault::Unplug { duration_s } => {
                self.unplug_until_ns = t_ns.saturating_add(secs_ns(duration_s));
            }
        }
    }

    /// The scan source (the world process moves it with the live vehicle
    /// pose before each [`Emulator::poll`]).
    pub fn source_mut(&mut self) -> &mut S {
        &mut self.source
    }

    /// Keeps the last `cap` emitted scans in [`Emulator::log`].
    pub fn keep_log(&mut self, cap: usize) {
        self.log_cap = cap;
        self.log.reserve(cap);
    }

    /// The emitted-scan log (see [`Emulator::keep_log`]).
    pub fn log(&self) -> &VecDeque<EmittedScan> {
        &self.log
    }

    /// Counters.
    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// True unless an unplug fault is in force at `t_ns`.
    pub fn link_up(&self, t_ns: u64) -> bool {
        t_ns >= self.unplug_until_ns
    }

    /// True while a stall fault is in force at `t_ns`.
    pub fn stalled(&self, t_ns: u64) -> bool {
        t_ns < self.stall_until_ns
    }

    /// True while MD/MS streaming is on.
    pub fn streaming(&self) -> bool {
        self.stream.is_some()
    }

    /// The sensor's 24-bit timer reading at host time `t_ns` \[ms\].
    pub fn timer_ms(&mut self, t_ns: u64) -> u32 {
        let t0 = self.origin(t_ns);
        let el_ms = t_ns.saturating_sub(t0) as f64 * 1e-6 * (1.0 + self.p.clock_drift_ppm * 1e-6);
        let v = (self.timer_base_ms + el_ms).floor();
        (v.rem_euclid(f64::from(1u32 << 24))) as u32
    }

    fn origin(&mut self, t_ns: u64) -> u64 {
        *self.t0_ns.get_or_insert(t_ns)
    }

    /// Host time of scan `k`'s step 0 \[ns\].
    fn step0_ns(&self, k: u64) -> u64 {
        self.t0_ns.unwrap_or(0) + (k as f64 * self.period_ns) as u64
    }

    fn apply_schedule(&mut self, t_ns: u64) {
        let t0 = self.origin(t_ns);
        while let Some(f) = self.schedule.last().copied() {
            let at = t0.saturating_add(secs_ns(f.at_s));
            if at > t_ns {
                break;
            }
            self.schedule.pop();
            self.inject(f.fault, at);
        }
    }

    /// The host wrote `bytes` at `t_ns`: returns the sensor's replies
    /// (valid until the next call). Commands end at LF or CR; empty lines
    /// are ignored. While stalled or unplugged the input is lost.
    pub fn input(&mut self, bytes: &[u8], t_ns: u64) -> &[u8] {
        self.out.clear();
        self.apply_schedule(t_ns);
        if self.stalled(t_ns) || !self.link_up(t_ns) {
            return &self.out;
        }
        for &b in bytes {
            if b == b'\n' || b == b'\r' {
                if !self.line.is_empty() {
                    let line = std::mem::take(&mut self.line);
                    self.command(&line, t_ns);
                    self.line = line;
                    self.line.clear();
                }
            } else if self.line.len() < 256 {
                self.line.push(b);
            }
        }
        &self.out
    }

    /// Advances to `t_ns`: returns the scan replies due by then (valid until
    /// the next call), one per scan while MD/MS runs.
    pub fn poll(&mut self, t_ns: u64) -> &[u8] {
        self.out.clear();
        self.apply_schedule(t_ns);
        let lat = (self.p.output_latency_ms * 1e6) as u64;
        let due = |k: u64, e: &Self| e.step0_ns(k).saturating_add(lat) <= t_ns;
        // A caller far behind skips to the last few scans.
        while due(self.next_k + 4, self) {
            self.next_k += 1;
        }
        while due(self.next_k, self) {
            let k = self.next_k;
            self.next_k += 1;
            let step0 = self.step0_ns(k);
            let ts = self.timer_ms(step0);
            let emit_at = step0 + lat;
            let lost = self.stalled(emit_at) || !self.link_up(emit_at);
            self.source.scan(step0, ts, &mut self.scan_buf);
            self.last_scan = Some((ts, self.scan_buf));
            let Some(mut s) = self.stream else { continue };
            if k < s.first_k {
                continue;
            }
            if s.skip > 0 {
                s.skip -= 1;
                self.stream = Some(s);
                continue;
            }
            s.skip = s.interval;
            let remaining = match s.left {
                None => 0,
                Some(n) => n.saturating_sub(1),
            };
            s.left = s.left.map(|n| n.saturating_sub(1));
            let done = s.left == Some(0);
            self.stream = if done { None } else { Some(s) };
            if done {
                self.laser_on = false;
            }
            self.stats.scans += 1;
            if lost {
                self.stats.scans_lost += 1;
                self.log_scan(ts, step0, true);
                continue;
            }
            let start = self.out.len();
            let mut echo = [0u8; 32];
            echo[..15].copy_from_slice(&s.cmd);
            codec::put_digits(&mut echo[13..15], remaining);
            let mut n = 15;
            if s.tag_len > 0 {
                echo[n] = b';';
                echo[n + 1..n + 1 + s.tag_len].copy_from_slice(&s.tag[..s.tag_len]);
                n += 1 + s.tag_len;
            }
            self.fill_values(&s);
            push_scan_reply(&mut self.out, &echo[..n], *b"99", ts, &self.values, s.chars);
            let corrupted = self.corrupt(start);
            if self.cut_first_reply {
                // Attach mid-stream: the host sees the tail of this reply.
                self.cut_first_reply = false;
                let len = self.out.len() - start;
                let cut = self.rng.gen_range(1..len);
                self.out.drain(start..start + cut);
            }
            self.log_scan(ts, step0, corrupted);
        }
        if self.garbage > 0 && self.stream.is_none() && self.link_up(t_ns) && !self.stalled(t_ns) {
            for _ in 0..std::mem::take(&mut self.garbage) {
                let b: u8 = self.rng.gen();
                self.out.push(b);
            }
        }
        if self.stalled(t_ns) || !self.link_up(t_ns) {
            self.out.clear();
        }
        &self.out
    }

    fn log_scan(&mut self, sensor_ms: u32, step0_ns: u64, corrupted: bool) {
        if self.log_cap == 0 {
            return;
        }
        if self.log.len() == self.log_cap {
            self.log.pop_front();
        }
        self.log.push_back(EmittedScan {
            sensor_ms,
            step0_ns,
            corrupted,
        });
    }

    /// Values of the stream's steps from the last source scan, clustered:
    /// the smallest non-error value of each cluster (an error code when the
    /// whole cluster is errors), clamped for 2-character encoding.
    fn fill_values(&mut self, s: &Stream) {
        fill_cluster_values(
            &self.scan_buf,
            s.start,
            s.end,
            s.cluster,
            s.chars,
            &mut self.values,
        );
    }

    /// Applies pending corruption faults to the scan reply at `out[start..]`.
    fn corrupt(&mut self, start: usize) -> bool {
        let mut corrupted = false;
        // Data lines start after echo, status and timestamp lines.
        let line_starts = |out: &[u8]| -> Vec<usize> {
            let mut v = Vec::new();
            let mut nl = 0;
            for (i, &b) in out.iter().enumerate() {
                if b == b'\n' {
                    nl += 1;
                    if nl >= 3 && i + 1 < out.len() && out[i + 1] != b'\n' {
                        v.push(i + 1);
                    }
                }
            }
            v
        };
        if self.bad_checksum > 0 {
            self.bad_checksum -= 1;
            let starts = line_starts(&self.out[start..]);
            if let Some(&ls) = starts.get(self.rng.gen_range(0..starts.len().max(1))) {
                let a = start + ls;
                let lf = a + self.out[a..].iter().position(|&b| b == b'\n').unwrap_or(0);
                if lf > a {
                    let c = &mut self.out[lf - 1];
                    *c = 0x30 + ((*c - 0x30 + 1) & 0x3F);
                    corrupted = true;
                }
            }
        }
        if self.truncate > 0 {
            self.truncate -= 1;
            let starts = line_starts(&self.out[start..]);
            if let Some(&ls) = starts.get(self.rng.gen_range(0..starts.len().max(1))) {
                let a = start + ls;
                let len = self.out[a..].iter().position(|&b| b == b'\n').unwrap_or(0);
                if len > 2 {
                    let k = self.rng.gen_range(1..len - 1);
                    let at = a + self.rng.gen_range(0..len - k);
                    self.out.drain(at..at + k);
                    corrupted = true;
                }
            }
        }
        if self.garbage > 0 {
            let n = std::mem::take(&mut self.garbage) as usize;
            let len = self.out.len() - start;
            let at = start + self.rng.gen_range(1..len.max(2));
            let at = at.min(self.out.len());
            let burst: Vec<u8> = (0..n).map(|_| self.rng.gen()).collect();
            self.out.splice(at..at, burst);
            corrupted = true;
        }
        if corrupted {
            self.stats.scans_corrupted += 1;
        }
        corrupted
    }

    fn reply(&mut self, echo: &[u8], status: [u8; 2]) {
        if &status != b"00" && &status != b"99" {
            self.stats.error_replies += 1;
        }
        push_simple_reply(&mut self.out, echo, status);
    }

    fn info_reply(&mut self, echo: &[u8], lines: &[&[u8]]) {
        self.out.extend_from_slice(echo);
        self.out.push(b'\n');
        push_status(&mut self.out, *b"00");
        for l in lines {
            push_param_line(&mut self.out, l);
        }
        self.out.push(b'\n');
    }

    fn command(&mut self, line: &[u8], t_ns: u64) {
        self.stats.commands += 1;
        let echo = line;
        let (base, tag) = match line.iter().position(|&b| b == b';') {
            Some(i) => (&line[..i], &line[i + 1..]),
            None => (line, &line[line.len()..]),
        };
        if self.scip11 {
            if base == b"SCIP2.0" {
                self.scip11 = false;
                self.laser_on = false;
                self.out.extend_from_slice(echo);
                self.out.extend_from_slice(b"\n0\n\n");
            } else {
                // SCIP 1.1 answers what it does not know with status 'E'.
                self.stats.error_replies += 1;
                self.out.extend_from_slice(echo);
                self.out.extend_from_slice(b"\nE\n\n");
            }
            return;
        }
        if tag.len() > 16 {
            return self.reply(echo, *b"0G");
        }
        if !tag
            .iter()
            .all(|&c| c.is_ascii_alphanumeric() || b" ._+@".contains(&c))
        {
            return self.reply(echo, *b"0H");
        }
        if base.len() < 2 {
            return self.reply(echo, *b"0E");
        }
        let cmd = [base[0], base[1]];
        if self.time_adjust && &cmd != b"TM" {
            return self.reply(echo, *b"0E");
        }
        match &cmd {
            b"QT" if base.len() == 2 => {
                self.stream = None;
                self.laser_on = false;
                self.reply(echo, *b"00");
            }
            b"BM" if base.len() == 2 => {
                if self.laser_on {
                    self.reply(echo, *b"02");
                } else {
                    self.laser_on = true;
                    self.reply(echo, *b"00");
                }
            }
            b"RS" if base.len() == 2 => {
                self.stream = None;
                self.laser_on = false;
                self.time_adjust = false;
                self.bitrate = 115_200;
                let now = self.timer_ms(t_ns);
                self.timer_base_ms -= f64::from(now);
                self.reply(echo, *b"00");
            }
            b"TM" => self.tm(echo, base, t_ns),
            b"MD" | b"MS" => self.md(echo, base, tag, t_ns),
            b"GD" | b"GS" => self.gd(echo, base, t_ns),
            b"VV" if base.len() == 2 => {
                let seri = format!("SERI:{}", self.p.serial);
                self.info_reply(
                    echo,
                    &[
                        b"VEND:Hokuyo Automatic Co.,Ltd.",
                        b"PROD:SOKUIKI Sensor TOP-URG UTM-30LN",
                        b"FIRM:1.19.01(16/Nov./2011)",
                        b"PROT:SCIP 2.0",
                        seri.as_bytes(),
                    ],
                );
            }
            b"PP" if base.len() == 2 => {
                let scan = format!("SCAN:{}", self.p.scan_rpm);
                self.info_reply(
                    echo,
                    &[
                        b"MODL:UTM-30LN",
                        b"DMIN:23",
                        b"DMAX:60000",
                        b"ARES:1440",
                        b"AMIN:0",
                        b"AMAX:1080",
                        b"AFRT:540",
                        scan.as_bytes(),
                    ],
                );
            }
            b"II" if base.len() == 2 => {
                let lasr: &[u8] = if self.laser_on {
                    b"LASR:ON"
                } else {
                    b"LASR:OFF"
                };
                let scsp = format!("SCSP:Initial({}[rpm])", self.p.scan_rpm);
                let time = format!("TIME:{:06X}", self.timer_ms(t_ns));
                self.info_reply(
                    echo,
                    &[
                        b"MODL:UTM-30LN(Hokuyo Automatic Co.,Ltd.)",
                        lasr,
                        scsp.as_bytes(),
                        b"MESM:Measuring by Normal Mode",
                        b"SBPS:USB Full Speed(12[Mbps])",
                        time.as_bytes(),
                        b"STAT:Sensor works well.",
                    ],
                );
            }
            b"SS" => {
                let status = match base.get(2..) {
                    Some(d) if d.len() == 6 => match parse_digits(d) {
                        None => *b"01",
                        Some(r)
                            if ![19_200, 38_400, 57_600, 115_200, 250_000, 500_000, 750_000]
                                .contains(&r) =>
                        {
                            *b"02"
                        }
                        Some(r) if r == self.bitrate => *b"03",
                        Some(r) => {
                            self.bitrate = r;
                            *b"00"
                        }
                    },
                    _ => *b"0C",
                };
                self.reply(echo, status);
            }
            b"CR" | b"DB" => self.reply(echo, *b"04"),
            b"HS" => self.reply(echo, *b"03"),
            _ => self.reply(echo, *b"0E"),
        }
    }

    fn tm(&mut self, echo: &[u8], base: &[u8], t_ns: u64) {
        if base.len() != 3 {
            return self.reply(echo, *b"0C");
        }
        match base[2] {
            b'0' => {
                if self.time_adjust {
                    self.reply(echo, *b"02");
                } else {
                    self.time_adjust = true;
                    self.stream = None;
                    self.laser_on = false;
                    self.reply(echo, *b"00");
                }
            }
            b'1' => {
                if !self.time_adjust {
                    return self.reply(echo, *b"04");
                }
                let ts = self.timer_ms(t_ns);
                self.out.extend_from_slice(echo);
                self.out.push(b'\n');
                push_status(&mut self.out, *b"00");
                push_sum_line(&mut self.out, &codec::encode4(ts));
                self.out.push(b'\n');
            }
            b'2' => {
                if self.time_adjust {
                    self.time_adjust = false;
                    self.reply(echo, *b"00");
                } else {
                    self.reply(echo, *b"03");
                }
            }
            _ => self.reply(echo, *b"01"),
        }
    }

    fn md(&mut self, echo: &[u8], base: &[u8], tag: &[u8], t_ns: u64) {
        if base.len() != 15 {
            return self.reply(echo, *b"0C");
        }
        let f = |a: usize, b: usize| parse_digits(&base[a..b]);
        let status = match (f(2, 6), f(6, 10), f(10, 12), f(12, 13), f(13, 15)) {
            (None, ..) => *b"01",
            (_, None, ..) => *b"02",
            (_, _, None, ..) => *b"03",
            (_, Some(e), ..) if e as usize >= N_STEPS => *b"04",
            (Some(s), Some(e), ..) if e < s => *b"05",
            (_, _, _, None, _) => *b"06",
            (_, _, _, _, None) => *b"07",
            (Some(s), Some(e), Some(c), Some(i), Some(n)) => {
                let mut cmd = [0u8; 15];
                cmd.copy_from_slice(base);
                let mut t = [0u8; 17];
                t[..tag.len()].copy_from_slice(tag);
                // The first scan sent is the first one acquired after the
                // command (its step 0 is later than now).
                let t0 = self.origin(t_ns);
                let k_now = (t_ns.saturating_sub(t0) as f64 / self.period_ns).floor() as u64 + 1;
                self.stream = Some(Stream {
                    cmd,
                    tag: t,
                    tag_len: tag.len(),
                    start: s as usize,
                    end: e as usize,
                    cluster: c.max(1) as usize,
                    interval: i,
                    chars: if base[1] == b'S' { 2 } else { 3 },
                    left: (n > 0).then_some(n),
                    skip: 0,
                    first_k: k_now.max(self.next_k),
                });
                self.laser_on = true;
                *b"00"
            }
        };
        self.reply(echo, status);
    }

    fn gd(&mut self, echo: &[u8], base: &[u8], _t_ns: u64) {
        if base.len() != 12 {
            return self.reply(echo, *b"0C");
        }
        let f = |a: usize, b: usize| parse_digits(&base[a..b]);
        let (s, e, c) = match (f(2, 6), f(6, 10), f(10, 12)) {
            (None, ..) => return self.reply(echo, *b"01"),
            (_, None, _) => return self.reply(echo, *b"02"),
            (_, _, None) => return self.reply(echo, *b"03"),
            (_, Some(e), _) if e as usize >= N_STEPS => return self.reply(echo, *b"04"),
            (Some(s), Some(e), _) if e < s => return self.reply(echo, *b"05"),
            (Some(s), Some(e), Some(c)) => (s as usize, e as usize, c.max(1) as usize),
        };
        if !self.laser_on {
            return self.reply(echo, *b"10");
        }
        let Some((ts, buf)) = self.last_scan else {
            return self.reply(echo, *b"10");
        };
        let chars = if base[1] == b'S' { 2 } else { 3 };
        fill_cluster_values(&buf, s, e, c, chars, &mut self.values);
        push_scan_reply(&mut self.out, echo, *b"00", ts, &self.values, chars);
    }
}

fn fill_cluster_values(
    buf: &[u32; N_STEPS],
    start: usize,
    end: usize,
    cluster: usize,
    chars: usize,
    out: &mut Vec<u32>,
) {
    out.clear();
    let max = if chars == 2 {
        codec::MAX_2
    } else {
        codec::MAX_3
    };
    let mut i = start;
    while i <= end {
        let j = (i + cluster - 1).min(end);
        let cl = &buf[i..=j];
        let v = cl
            .iter()
            .copied()
            .filter(|&v| !codec::is_no_return(v))
            .min()
            .unwrap_or(cl[0]);
        out.push(v.min(max));
        i = j + 1;
    }
}

fn secs_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9).min(u64::MAX as f64 / 2.0) as u64
    } else {
        0
    }
}

/// Options of [`serve_laser_with`].
#[derive(Debug, Clone, Default)]
pub struct ServeOptions {
    /// The sensor.
    pub params: EmulatorParams,
    /// Faults to inject (times from the start of serving).
    pub faults: Vec<ScheduledLaserFault>,
}

/// What [`serve_laser_with`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeStats {
    /// Emulator counters.
    pub emulator: EmulatorStats,
    /// Bytes dropped because no client read them (the sensor's USB buffer).
    pub bytes_dropped: u64,
    /// Times the pty was (re)created.
    pub plugs: u64,
}

/// Serves an emulated UTM-30LN on a new pseudo-terminal symlinked at
/// `link` until `stop` is set (what `haptop emulate laser --link PATH`
/// runs). The symlink is removed on return.
pub fn serve_laser<S: ScanSource>(link: &Path, source: S, stop: &AtomicBool) -> io::Result<()> {
    serve_laser_with(link, source, &ServeOptions::default(), stop).map(|_| ())
}

/// [`serve_laser`] with parameters and scheduled faults.
pub fn serve_laser_with<S: ScanSource>(
    link: &Path,
    source: S,
    opts: &ServeOptions,
    stop: &AtomicBool,
) -> io::Result<ServeStats> {
    opts.params
        .validate()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
    let mut emu = Emulator::new(opts.params.clone(), source);
    emu.schedule(&opts.faults);
    let mut stats = ServeStats::default();
    let mut pty: Option<laser::pty::Pty> = None;
    let mut pending: VecDeque<u8> = VecDeque::with_capacity(1 << 16);
    let mut buf = [0u8; 1024];
    /// What the sensor's USB side buffers while nobody reads \[bytes\].
    const MAX_PENDING: usize = 16 * 1024;
    while !stop.load(Ordering::Relaxed) {
        let now = laser::port::monotonic_ns();
        if !emu.link_up(now) {
            if pty.take().is_some() {
                pending.clear();
            }
            let _ = emu.poll(now);
            std::thread::sleep(std::time::Duration::from_millis(1));
            continue;
        }
        let p = match pty.as_mut() {
            Some(p) => p,
            None => {
                let mut p = laser::pty::Pty::open()?;
                p.link(link)?;
                stats.plugs += 1;
                pty.insert(p)
            }
        };
        let n = p.read(&mut buf, 1)?;
        let now = laser::port::monotonic_ns();
        if n > 0 {
            pending.extend(emu.input(&buf[..n], now));
        }
        pending.extend(emu.poll(now));
        if pending.len() > MAX_PENDING {
            stats.bytes_dropped += pending.len() as u64;
            pending.clear();
        }
        while !pending.is_empty() {
            let (a, _) = pending.as_slices();
            let w = p.write(a)?;
            if w == 0 {
                break;
            }
            pending.drain(..w);
        }
    }
    stats.emulator = emu.stats();
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use laser::codec::{Reply, ScanDecoder};
    use laser::driver::{Driver, DriverParams, DriverState, Event, Link, StampedScan};
    use std::collections::VecDeque;

    /// The test scans: a deterministic function of the sensor timestamp, so
    /// any published scan can be checked against what was encoded. Includes
    /// error codes (1…5) and the largest range (60 000 mm).
    fn expected_mm(sensor_ms: u32, i: usize) -> u32 {
        let mut h = u64::from(sensor_ms).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 29;
        h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 32;
        match h % 61 {
            0 => (h % 5 + 1) as u32,
            1 => 60_000,
            _ => 23 + (h % 59_977) as u32,
        }
    }

    fn test_source(_: u64, sensor_ms: u32, out: &mut [u32; N_STEPS]) {
        for (i, v) in out.iter_mut().enumerate() {
            *v = expected_mm(sensor_ms, i);
        }
    }

    type TestEmu = Emulator<fn(u64, u32, &mut [u32; N_STEPS])>;

    fn emu(p: EmulatorParams) -> TestEmu {
        Emulator::new(p, test_source as fn(u64, u32, &mut [u32; N_STEPS]))
    }

    fn ask(e: &mut TestEmu, cmd: &str, t_ns: u64) -> String {
        String::from_utf8_lossy(e.input(cmd.as_bytes(), t_ns)).into_owned()
    }

    #[test]
    fn answers_commands_as_the_sensor_does() {
        let mut e = emu(EmulatorParams::default());
        assert_eq!(ask(&mut e, "QT\n", 0), "QT\n00P\n\n");
        assert_eq!(ask(&mut e, "\n", 0), "", "empty lines are ignored");
        assert_eq!(ask(&mut e, "BM\n", 0), "BM\n00P\n\n");
        assert_eq!(ask(&mut e, "BM\n", 0), "BM\n02R\n\n");
        assert_eq!(ask(&mut e, "BM;tag1\n", 0), "BM;tag1\n02R\n\n");
        assert_eq!(ask(&mut e, "XX\n", 0), "XX\n0Ee\n\n");
        assert_eq!(ask(&mut e, "SCIP2.0\n", 0), "SCIP2.0\n0Ee\n\n");
        assert_eq!(
            ask(&mut e, "BM;abcdefghijklmnopq\n", 0),
            "BM;abcdefghijklmnopq\n0Gg\n\n"
        );
        assert_eq!(ask(&mut e, "TM1\n", 0), "TM1\n04T\n\n");
        assert_eq!(ask(&mut e, "TM2\n", 0), "TM2\n03S\n\n");
        assert_eq!(
            ask(&mut e, "MD0000108101000\n", 0),
            "MD0000108101000\n04T\n\n"
        );
        assert_eq!(
            ask(&mut e, "MD0100000001000\n", 0),
            "MD0100000001000\n05U\n\n"
        );
        assert_eq!(
            ask(&mut e, "MDx000108001000\n", 0),
            "MDx000108001000\n01Q\n\n"
        );
        assert_eq!(ask(&mut e, "MD00001080\n", 0), "MD00001080\n0Cc\n\n");
        assert_eq!(ask(&mut e, "CR01\n", 0), "CR01\n04T\n\n");
        assert_eq!(ask(&mut e, "SS115200\n", 0), "SS115200\n03S\n\n");
        assert_eq!(ask(&mut e, "SS019200\n", 0), "SS019200\n00P\n\n");
        assert_eq!(
            ask(&mut e, "PP\n", 0),
            "PP\n00P\nMODL:UTM-30LN;6\nDMIN:23;7\nDMAX:60000;J\nARES:1440;^\nAMIN:0;?\nAMAX:1080;Z\nAFRT:540;0\nSCAN:2400;U\n\n"
        );
        let vv = ask(&mut e, "VV\n", 0);
        assert!(
            vv.starts_with("VV\n00P\nVEND:Hokuyo Automatic Co.,Ltd.;[\n"),
            "{vv}"
        );
        assert!(
            vv.contains("PROT:SCIP 2.0;N\n") && vv.ends_with("\n\n"),
            "{vv}"
        );
        let ii = ask(&mut e, "II\n", 0);
        assert!(
            ii.contains("LASR:ON;") && ii.contains("STAT:Sensor works well.;8\n"),
            "{ii}"
        );
        // Time-adjust mode: TM1 gives the timer, everything else 0E.
        assert_eq!(ask(&mut e, "TM0\n", 1_000_000_000), "TM0\n00P\n\n");
        assert_eq!(ask(&mut e, "TM0\n", 1_000_000_000), "TM0\n02R\n\n");
        assert_eq!(ask(&mut e, "QT\n", 1_000_000_000), "QT\n0Ee\n\n");
        let tm1 = ask(&mut e, "TM1\n", 1_000_000_000);
        let lines: Vec<&str> = tm1.split('\n').collect();
        assert_eq!(&lines[..2], &["TM1", "00P"]);
        assert!(codec::line_ok(lines[2].as_bytes()));
        assert_eq!(
            codec::decode(&lines[2].as_bytes()[..4]),
            Some(1000),
            "1 s after the first call"
        );
        assert_eq!(ask(&mut e, "TM2\n", 1_000_000_000), "TM2\n00P\n\n");
        // RS resets the timer.
        assert_eq!(ask(&mut e, "RS\n", 2_000_000_000), "RS\n00P\n\n");
        assert_eq!(e.timer_ms(2_005_000_000), 5);
        // CR LF terminators work too.
        assert_eq!(ask(&mut e, "QT\r\n", 2_000_000_000), "QT\n00P\n\n");
    }

    #[test]
    fn faults_and_params_read_from_a_scenario_file() {
        #[derive(Deserialize)]
        struct Scenario {
            laser: EmulatorParams,
            laser_faults: Vec<ScheduledLaserFault>,
        }
        let s: Scenario = toml::from_str(
            r#"
            [laser]
            start_mode = "streaming"
            clock_drift_ppm = 40.0
            [[laser_faults]]
            at_s = 2.0
            kind = "bad_checksum"
            [[laser_faults]]
            at_s = 3.0
            kind = "garbage_burst"
            bytes = 200
            [[laser_faults]]
            at_s = 4.5
            kind = "unplug"
            duration_s = 0.5
            "#,
        )
        .expect("scenario parses");
        assert_eq!(s.laser.start_mode, StartMode::Streaming);
        assert_eq!(s.laser.scan_rpm, 2400, "unset fields keep their defaults");
        assert!(s.laser.validate().is_ok());
        assert_eq!(
            s.laser_faults,
            vec![
                ScheduledLaserFault {
                    at_s: 2.0,
                    fault: LaserFault::BadChecksum { scans: 1 }
                },
                ScheduledLaserFault {
                    at_s: 3.0,
                    fault: LaserFault::GarbageBurst { bytes: 200 }
                },
                ScheduledLaserFault {
                    at_s: 4.5,
                    fault: LaserFault::Unplug { duration_s: 0.5 }
                },
            ]
        );
        let bad = EmulatorParams {
            clock_drift_ppm: f64::NAN,
            ..EmulatorParams::default()
        };
        assert!(bad.validate().unwrap_err().starts_with("clock_drift_ppm"));
        let bad = EmulatorParams {
            serial: "bad serial!".into(),
            ..EmulatorParams::default()
        };
        assert!(bad.validate().unwrap_err().starts_with("serial"));
    }

    #[test]
    fn scip11_and_time_adjust_start_states() {
        let mut e = emu(EmulatorParams {
            start_mode: StartMode::Scip11,
            ..EmulatorParams::default()
        });
        assert_eq!(ask(&mut e, "QT\n", 0), "QT\nE\n\n");
        assert_eq!(ask(&mut e, "SCIP2.0\n", 0), "SCIP2.0\n0\n\n");
        assert_eq!(ask(&mut e, "QT\n", 0), "QT\n00P\n\n");
        let mut e = emu(EmulatorParams {
            start_mode: StartMode::TimeAdjust,
            ..EmulatorParams::default()
        });
        assert_eq!(ask(&mut e, "QT\n", 0), "QT\n0Ee\n\n");
        assert_eq!(ask(&mut e, "TM2\n", 0), "TM2\n00P\n\n");
        assert_eq!(ask(&mut e, "QT\n", 0), "QT\n00P\n\n");
    }

    #[test]
    fn md_streams_a_scan_every_25_ms_with_remaining_counts() {
        let mut e = emu(EmulatorParams::default());
        e.keep_log(16);
        assert_eq!(
            ask(&mut e, "MD0000108001003\n", 1_000_000),
            "MD0000108001003\n00P\n\n"
        );
        let mut dec = ScanDecoder::new();
        let mut got = Vec::new();
        let mut t = 1_000_000;
        while t < 200_000_000 {
            t += 1_000_000;
            let out = e.poll(t).to_vec();
            dec.push(&out, |r| match r {
                Reply::Scan(s) => {
                    got.push((t, s.remaining, s.timestamp_raw_ms, s.ranges().to_vec()))
                }
                other => panic!("unexpected {other:?}"),
            });
        }
        assert_eq!(got.len(), 3, "three scans, then the sensor stops");
        assert_eq!(got.iter().map(|g| g.1).collect::<Vec<_>>(), vec![2, 1, 0]);
        for (_, _, ts, ranges) in &got {
            assert_eq!(ranges.len(), 1081);
            assert!(ranges
                .iter()
                .enumerate()
                .all(|(i, &v)| v == expected_mm(*ts, i)));
        }
        // 25 ms apart, both in sensor time and in arrival.
        assert_eq!(got[1].2 - got[0].2, 25);
        assert_eq!(got[2].0 - got[1].0, 25_000_000);
        // Step 0 is 19 ms (output latency) before the reply.
        let log = e.log();
        assert_eq!(got[0].0 - log[0].step0_ns, 19_000_000);
        // Clustered, 2-character, counted.
        ask(&mut e, "MS0010002003101\n", t);
        let mut n = 0;
        for k in 1..60 {
            let out = e.poll(t + k * 1_000_000).to_vec();
            dec.push(&out, |r| {
                if let Reply::Scan(s) = r {
                    n += 1;
                    // Steps 10…20 in clusters of 3: 10–12, 13–15, 16–18, 19–20.
                    assert_eq!(s.n_ranges, 4);
                    for (j, &v) in s.ranges().iter().enumerate() {
                        let cl: Vec<u32> = (10 + 3 * j..=(12 + 3 * j).min(20))
                            .map(|i| expected_mm(s.timestamp_raw_ms, i))
                            .collect();
                        let want = cl
                            .iter()
                            .copied()
                            .filter(|&x| x >= 20)
                            .min()
                            .unwrap_or(cl[0])
                            .min(4095);
                        assert_eq!(v, want);
                    }
                }
            });
        }
        assert_eq!(n, 1);
    }

    // ---- driver + emulator over an in-memory byte pipe ----------------------

    struct Pipe {
        to_emu: VecDeque<(u64, Vec<u8>)>,
        published: Vec<StampedScan>,
        closed: bool,
        now: u64,
        rng: SmallRng,
    }

    impl Link for Pipe {
        fn send(&mut self, bytes: &[u8]) {
            let at = self.now + self.rng.gen_range(100_000..300_000);
            self.to_emu.push_back((at, bytes.to_vec()));
        }
        fn publish(&mut self, scan: &StampedScan) {
            self.published.push(scan.clone());
        }
        fn close(&mut self) {
            self.closed = true;
        }
    }

    struct Harness {
        emu: TestEmu,
        drv: Driver,
        pipe: Pipe,
        to_drv: VecDeque<(u64, Vec<u8>)>,
        port_open: bool,
        t: u64,
        last_out: Vec<u8>,
        bad: u64,
        worst_stamp_ns: u64,
        pub_times: Vec<u64>,
    }

    const DT: u64 = 250_000;
    const PERIOD: f64 = 25e6;

    impl Harness {
        fn new(p: EmulatorParams, seed: u64) -> Self {
            let mut emu = emu(p);
            emu.keep_log(4096);
            Self {
                emu,
                drv: Driver::new(DriverParams::default()),
                pipe: Pipe {
                    to_emu: VecDeque::new(),
                    published: Vec::new(),
                    closed: false,
                    now: 0,
                    rng: SmallRng::seed_from_u64(seed),
                },
                to_drv: VecDeque::new(),
                port_open: false,
                t: 0,
                last_out: Vec::new(),
                bad: 0,
                worst_stamp_ns: 0,
                pub_times: Vec::new(),
            }
        }

        fn queue_to_drv(&mut self, bytes: &[u8], t: u64) {
            let mut at = self.to_drv.back().map_or(t, |b| b.0.max(t))
                + self.pipe.rng.gen_range(100_000..300_000);
            let mut rest = bytes;
            while !rest.is_empty() {
                let n = self.pipe.rng.gen_range(1..=rest.len().min(700));
                self.to_drv.push_back((at, rest[..n].to_vec()));
                rest = &rest[n..];
                at += self.pipe.rng.gen_range(0..20_000);
            }
        }

        /// Runs until `until_ns` (the driver may be held closed before
        /// `open_after_ns`).
        fn run(&mut self, until_ns: u64, open_after_ns: u64) {
            while self.t < until_ns {
                self.t += DT;
                let t = self.t;
                self.pipe.now = t;
                let link_up = self.emu.link_up(t);
                if self.port_open && !link_up {
                    self.port_open = false;
                    self.to_drv.clear();
                    self.pipe.to_emu.clear();
                    self.drv.step(Event::IoError, t, &mut self.pipe);
                    self.pipe.closed = false;
                }
                if !self.port_open && t >= open_after_ns && self.drv.wants_open(t) {
                    if link_up {
                        self.port_open = true;
                        // Whatever the sensor was sending is in the buffer.
                        if self.emu.streaming() && !self.last_out.is_empty() {
                            let cut = self.pipe.rng.gen_range(0..self.last_out.len());
                            let tail = self.last_out[cut..].to_vec();
                            self.queue_to_drv(&tail, t);
                        }
                        self.drv.step(Event::Opened, t, &mut self.pipe);
                    } else {
                        self.drv.step(Event::OpenFailed, t, &mut self.pipe);
                    }
                }
                while self.pipe.to_emu.front().is_some_and(|m| m.0 <= t) {
                    let Some((at, bytes)) = self.pipe.to_emu.pop_front() else {
                        break;
                    };
                    let out = self.emu.input(&bytes, at).to_vec();
                    self.queue_to_drv(&out, at);
                }
                let out = self.emu.poll(t).to_vec();
                if !out.is_empty() {
                    self.last_out = out.clone();
                    if self.port_open {
                        self.queue_to_drv(&out, t);
                    }
                }
                while self.to_drv.front().is_some_and(|m| m.0 <= t) {
                    let Some((at, bytes)) = self.to_drv.pop_front() else {
                        break;
                    };
                    if self.port_open {
                        self.pipe.now = at;
                        self.drv.step(Event::Bytes(&bytes), at, &mut self.pipe);
                    }
                }
                self.pipe.now = t;
                self.drv.step(Event::Tick, t, &mut self.pipe);
                if self.pipe.closed {
                    self.pipe.closed = false;
                    self.port_open = false;
                    self.to_drv.clear();
                    self.pipe.to_emu.clear();
                }
                self.check_published();
            }
        }

        /// Every published scan must be exactly one the emulator encoded,
        /// stamped within 1 ms of its step-0 time.
        fn check_published(&mut self) {
            for s in self.pipe.published.drain(..) {
                let raw = (s.sensor_t_ms & 0xFF_FFFF) as u32;
                let ok =
                    s.n_ranges == 1081 && (0..1081).all(|i| s.ranges_mm[i] == expected_mm(raw, i));
                let logged = self
                    .emu
                    .log()
                    .iter()
                    .rev()
                    .find(|e| e.sensor_ms == raw)
                    .copied();
                match logged {
                    Some(e) if ok && !e.corrupted => {
                        let err = s.t_acq_ns.abs_diff(e.step0_ns);
                        self.worst_stamp_ns = self.worst_stamp_ns.max(err);
                    }
                    _ => self.bad += 1,
                }
                self.pub_times.push(s.t_rx_ns);
            }
        }
    }

    fn secs(s: f64) -> u64 {
        (s * 1e9) as u64
    }

    #[test]
    fn connects_from_every_awkward_start_state() {
        let modes = [
            StartMode::Scip2,
            StartMode::Scip11,
            StartMode::TimeAdjust,
            StartMode::Streaming,
        ];
        for (i, mode) in modes.into_iter().enumerate() {
            let p = EmulatorParams {
                start_mode: mode,
                // 0.7 s before the 24-bit timer wraps, and a fast clock.
                clock_offset_ms: (1 << 24) - 700,
                clock_drift_ppm: 80.0,
                seed: i as u64 + 1,
                ..EmulatorParams::default()
            };
            let mut h = Harness::new(p, 7 + i as u64);
            let open_at = if mode == StartMode::Streaming {
                60_000_000
            } else {
                0
            };
            h.run(secs(1.5), open_at);
            let c = *h.drv.counters();
            assert_eq!(
                h.bad, 0,
                "{mode:?}: a published scan differs from the encoded one"
            );
            assert_eq!(c.faults(), 0, "{mode:?}: {c:?}");
            assert_eq!(h.drv.state(), DriverState::Streaming, "{mode:?}");
            assert!(
                c.scans_published >= 50,
                "{mode:?}: {} scans",
                c.scans_published
            );
            assert!(
                h.worst_stamp_ns < 1_000_000,
                "{mode:?}: stamp error {} ns",
                h.worst_stamp_ns
            );
            if mode == StartMode::Streaming {
                assert!(c.scans_drained + c.errors_drained > 0, "{c:?}");
            }
            let info = h.drv.sensor_info().copied().expect("PP parsed");
            assert_eq!(
                (info.amin, info.amax, info.afrt, info.ares, info.scan_rpm),
                (0, 1080, 540, 1440, 2400)
            );
            assert_eq!(h.drv.identity().protocol.as_bytes(), b"SCIP 2.0");
            assert!(
                h.drv.decoder().unwrapper().wraps() >= 1,
                "the timer wrapped during the run"
            );
            let first = h.pub_times[0] - open_at;
            eprintln!(
                "start {mode:?}: first scan {:.1} periods after open, {} scans, worst stamp error {:.3} ms, drained {}+{}",
                first as f64 / PERIOD,
                c.scans_published,
                h.worst_stamp_ns as f64 / 1e6,
                c.scans_drained,
                c.errors_drained
            );
            assert!(first < secs(0.1), "{mode:?}: connected after {first} ns");
        }
    }

    #[test]
    fn published_scan_geometry_comes_from_pp() {
        let mut h = Harness::new(EmulatorParams::default(), 5);
        let mut last = None;
        h.drv = Driver::new(DriverParams::default());
        h.run(secs(0.3), 0);
        // Re-run one scan's publication through a capturing link.
        struct Cap(Option<StampedScan>);
        impl Link for Cap {
            fn send(&mut self, _: &[u8]) {}
            fn publish(&mut self, s: &StampedScan) {
                self.0 = Some(s.clone());
            }
            fn close(&mut self) {}
        }
        let mut cap = Cap(None);
        let out = h.emu.poll(h.t + secs(0.03)).to_vec();
        h.drv.step(Event::Bytes(&out), h.t + secs(0.03), &mut cap);
        if let Some(s) = cap.0.take() {
            last = Some(s);
        }
        let s = last.expect("a scan");
        assert!(
            (s.angle_min_rad.to_degrees() + 135.0).abs() < 1e-9,
            "{}",
            s.angle_min_rad
        );
        assert!((s.angle_increment_rad.to_degrees() - 0.25).abs() < 1e-12);
        assert_eq!(s.n_ranges, 1081);
    }

    #[test]
    fn each_injected_fault_is_detected_no_bad_scan_published_and_recovered() {
        let cases = [
            ("bad checksum", LaserFault::BadChecksum { scans: 1 }, 0.0),
            (
                "truncated line",
                LaserFault::TruncatedLine { scans: 1 },
                0.0,
            ),
            ("garbage burst", LaserFault::GarbageBurst { bytes: 64 }, 0.0),
            ("stall 0.2 s", LaserFault::Stall { duration_s: 0.2 }, 0.2),
            ("unplug 0.3 s", LaserFault::Unplug { duration_s: 0.3 }, 0.3),
        ];
        for (k, (name, fault, dur)) in cases.into_iter().enumerate() {
            let mut h = Harness::new(EmulatorParams::default(), 100 + k as u64);
            h.run(secs(1.0), 0);
            assert_eq!(h.drv.state(), DriverState::Streaming);
            let c0 = *h.drv.counters();
            let t_f = h.t;
            h.emu.inject(fault, t_f);
            let mut t_detect = None;
            while h.t < t_f + secs(1.0) {
                let t = h.t + DT;
                h.run(t, 0);
                if h.drv.counters().faults() > c0.faults() {
                    t_detect = Some(h.t);
                    break;
                }
            }
            let t_detect = t_detect.unwrap_or_else(|| panic!("{name}: not detected"));
            let t_end = (t_f + secs(dur)).max(t_detect);
            h.run(t_end + secs(2.0), 0);
            let c = *h.drv.counters();
            let t_rec = h
                .pub_times
                .iter()
                .copied()
                .find(|&t| t > t_end)
                .unwrap_or_else(|| panic!("{name}: no recovery"));
            let after = h.pub_times.iter().filter(|&&t| t > t_end).count();
            let detect_p = (t_detect - t_f) as f64 / PERIOD;
            let recover_p = (t_rec - t_end) as f64 / PERIOD;
            eprintln!("fault {name:15}: detected {detect_p:.2} periods after injection, recovered {recover_p:.2} periods after it ended; {c:?}");
            assert_eq!(h.bad, 0, "{name}: a corrupted scan was published");
            assert!(
                h.emu.stats().scans_corrupted + h.emu.stats().scans_lost >= 1,
                "{name}: the fault did act"
            );
            assert!(after >= 70, "{name}: only {after} scans after recovery");
            assert_eq!(h.drv.state(), DriverState::Streaming, "{name}");
            match fault {
                LaserFault::Stall { .. } => {
                    assert!(c.stall > c0.stall);
                    assert!(detect_p <= 4.0, "{name}: {detect_p}");
                }
                LaserFault::Unplug { .. } => {
                    assert!(c.io > c0.io);
                    assert!(detect_p <= 0.1, "{name}: {detect_p}");
                }
                _ => {
                    let protocol = c.checksum + c.truncated + c.malformed + c.overflow;
                    let protocol0 = c0.checksum + c0.truncated + c0.malformed + c0.overflow;
                    assert!(protocol > protocol0, "{name}: {c:?}");
                    assert!(detect_p <= 2.0, "{name}: {detect_p}");
                }
            }
            assert!(
                recover_p <= 25.0,
                "{name}: recovery took {recover_p} periods"
            );
        }
    }

    /// The scenario's `laser_checksum` and `laser_silent` (issue 17): no
    /// scan reaches the driver's output for the fault's duration (every
    /// reply is corrupted, or none comes), none of them corrupted, and the
    /// stream is back after it.
    #[test]
    fn scenario_laser_faults_silence_the_driver_for_their_duration() {
        assert_eq!(
            LaserFault::of_scenario("laser_checksum", 0.5, 2400),
            Some(LaserFault::BadChecksum { scans: 20 })
        );
        assert_eq!(
            LaserFault::of_scenario("laser_checksum", 0.001, 2400),
            Some(LaserFault::BadChecksum { scans: 1 })
        );
        assert_eq!(
            LaserFault::of_scenario("laser_silent", 0.5, 2400),
            Some(LaserFault::Stall { duration_s: 0.5 })
        );
        assert_eq!(LaserFault::of_scenario("kill", 0.5, 2400), None);
        for (k, kind) in ["laser_checksum", "laser_silent"].into_iter().enumerate() {
            let mut h = Harness::new(EmulatorParams::default(), 300 + k as u64);
            h.run(secs(1.0), 0);
            assert_eq!(h.drv.state(), DriverState::Streaming, "{kind}");
            let t_f = h.t;
            let fault = LaserFault::of_scenario(kind, 0.5, 2400).unwrap();
            h.emu.inject(fault, t_f);
            h.run(t_f + secs(3.0), 0);
            // the scan in flight at the injection may still arrive
            let during = h
                .pub_times
                .iter()
                .filter(|&&t| t > t_f + secs(0.05) && t < t_f + secs(0.5))
                .count();
            let back = h.pub_times.iter().copied().find(|&t| t >= t_f + secs(0.5));
            let back_s = back.map(|t| (t - t_f) as f64 * 1e-9);
            eprintln!("{kind} 0.5 s: {during} scans published during it, stream back {back_s:?} s after the injection");
            assert_eq!(during, 0, "{kind}");
            assert_eq!(h.bad, 0, "{kind}: a corrupted scan was published");
            assert!(
                back_s.is_some_and(|b| b < 2.5),
                "{kind}: not back: {back_s:?}"
            );
        }
    }

    #[test]
    fn acquisition_stamps_track_offset_and_drift_within_1_ms() {
        let p = EmulatorParams {
            clock_offset_ms: (1 << 24) - 10_000,
            clock_drift_ppm: 200.0,
            ..EmulatorParams::default()
        };
        let mut h = Harness::new(p, 11);
        // 40 s at 200 ppm: 8 ms of drift if it were not tracked.
        h.run(secs(40.0), 0);
        assert_eq!(h.bad, 0);
        assert_eq!(h.drv.counters().faults(), 0);
        assert!(h.pub_times.len() > 1500, "{}", h.pub_times.len());
        let drift = h.drv.timesync().drift_ppm();
        eprintln!("timesync over the pipe: worst stamp error {:.3} ms, drift estimate {drift:.1} ppm (true 200)", h.worst_stamp_ns as f64 / 1e6);
        assert!(
            h.worst_stamp_ns < 1_000_000,
            "worst stamp error {} ns",
            h.worst_stamp_ns
        );
        assert!((drift - 200.0).abs() < 10.0, "drift {drift}");
    }

    #[test]
    fn driver_streams_from_the_emulator_over_a_real_pty() {
        use laser::port::{monotonic_ns, run, PortHooks, PortOptions};
        use std::sync::{Arc, Mutex};
        let dir = std::env::temp_dir().join(format!("haptop-hokuyo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let link = dir.join("ttyUTM");
        let stop = Arc::new(AtomicBool::new(false));
        let opts = ServeOptions {
            params: EmulatorParams {
                start_mode: StartMode::Streaming,
                ..EmulatorParams::default()
            },
            faults: vec![ScheduledLaserFault {
                at_s: 0.8,
                fault: LaserFault::Unplug { duration_s: 0.3 },
            }],
        };
        let (l2, s2) = (link.clone(), stop.clone());
        let server = std::thread::spawn(move || {
            serve_laser_with(
                &l2,
                test_source as fn(u64, u32, &mut [u32; N_STEPS]),
                &opts,
                &s2,
            )
        });
        for _ in 0..200 {
            if link.exists() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(link.exists(), "the emulator published its pty");
        // Let it stream into the pty buffer before the driver attaches.
        std::thread::sleep(std::time::Duration::from_millis(100));
        #[derive(Default)]
        struct Hooks {
            scans: Vec<(u64, u64, bool)>,
        }
        impl PortHooks for Hooks {
            fn on_scan(&mut self, s: &StampedScan) {
                let raw = (s.sensor_t_ms & 0xFF_FFFF) as u32;
                let ok =
                    s.n_ranges == 1081 && (0..1081).all(|i| s.ranges_mm[i] == expected_mm(raw, i));
                self.scans.push((s.t_rx_ns, s.t_acq_ns, ok));
            }
        }
        let result = Arc::new(Mutex::new((Hooks::default(), None)));
        // The client stops first, so the server's pty outlives it.
        let stop_client = Arc::new(AtomicBool::new(false));
        let (l3, s3, r3) = (link.clone(), stop_client.clone(), result.clone());
        let client = std::thread::spawn(move || {
            let mut drv = Driver::new(DriverParams::default());
            let mut hooks = Hooks::default();
            run(
                &l3,
                &mut drv,
                PortOptions::default(),
                monotonic_ns,
                || s3.load(Ordering::Relaxed),
                &mut hooks,
            );
            if let Ok(mut r) = r3.lock() {
                *r = (hooks, Some(*drv.counters()));
            }
        });
        std::thread::sleep(std::time::Duration::from_millis(2000));
        stop_client.store(true, Ordering::Relaxed);
        client.join().expect("client thread");
        stop.store(true, Ordering::Relaxed);
        let stats = server.join().expect("server thread").expect("served");
        let (hooks, counters) = std::mem::take(&mut *result.lock().expect("lock"));
        let c = counters.expect("driver counters");
        let n = hooks.scans.len();
        let bad = hooks.scans.iter().filter(|s| !s.2).count();
        eprintln!("real pty: {n} scans, {bad} bad, counters {c:?}, server {stats:?}");
        assert_eq!(bad, 0);
        assert_eq!(c.io, 1, "the unplug was seen, once: {c:?}");
        assert_eq!(stats.plugs, 2, "the pty was recreated after the unplug");
        // ~2 s of which ~0.3 s unplugged and two connects: some 50 scans when
        // the host runs the threads on time (a freeze of the emulator's
        // thread costs scans and shows as `stall`); a driver that does not
        // stream gets none.
        assert!(n >= 25, "{n} scans");
        let t_unplug_end = hooks.scans.iter().map(|s| s.0).max().unwrap_or(0);
        assert!(
            hooks.scans.iter().any(|s| s.0 > t_unplug_end - 200_000_000),
            "scans resumed after the replug"
        );
        assert!(!link.exists(), "the link is removed on stop");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
