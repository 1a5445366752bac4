//! The UTM-30LN connect-and-stream state machine. Pure: it reacts to events
//! (port opened, bytes received, a timer tick, an I/O fault) given with the
//! host time, and acts through a [`Link`] (write bytes, publish a scan, close
//! the port). The I/O shell ([`crate::port`]) and the in-memory tests drive
//! the same [`Driver::step`].
//!
//! # Connect sequence (SCIP 2.0 spec §8; as Hokuyo's `urg_library` does it)
//!
//! 1. `QT` — stops a sensor that is already streaming; everything that
//!    arrives before the QT reply (old scans, half a scan, garbage) is
//!    drained and counted, never published. The reply tells the mode:
//!    `00` SCIP 2.0; a one-character status (`E`) SCIP 1.1 → send `SCIP2.0`
//!    and probe again; `0E` time-adjust mode → send `TM2` and probe again.
//! 2. `VV`, `PP`, `II` — identity, and the scan geometry from PP (AMIN,
//!    AMAX, AFRT, ARES, DMIN, DMAX, SCAN), never hard-coded.
//! 3. `TM0`, `TM1` × N, `TM2` — clock sync ([`crate::timesync`]).
//! 4. `BM` (laser on), then `MD{AMIN}{AMAX}{cluster}000`: continuous scanning
//!    with 3-character encoding. Each scan is verified
//!    ([`crate::codec::ScanDecoder`]) and stamped with its acquisition time.
//!
//! # Faults
//!
//! A rejected reply (checksum, truncated, malformed, unexpected status or
//! echo), a stall (no scan for `stall_periods` scan periods), a reply
//! timeout, a timestamp that does not increase, or an I/O fault (EOF, read or
//! write error, unplugged device) is counted, nothing of it is published,
//! and the driver reconnects after a backoff that doubles with each
//! consecutive failure (`backoff_initial_s` … `backoff_max_s`). Protocol
//! faults restart on the open port (`QT`, `BM`, `MD`: identity and clock
//! sync are kept); I/O faults, or `soft_restarts_before_reopen` protocol
//! faults in a row, close the port and reopen it with the full sequence.

use crate::codec::{
    self, md_command, parse_digits, DecodeError, Reply, Response, ScanDecoder, Status, MAX_STEPS,
};
use crate::timesync::{SyncReport, TimeSync, TimeSyncParams};
use haptop_config_schema as cs;
use haptop_core::check_range;

/// Where the driver's actions go: the serial port and the scan publisher.
pub trait Link {
    /// Writes `bytes` to the sensor.
    fn send(&mut self, bytes: &[u8]);
    /// Publishes one verified scan stamped with its acquisition time.
    fn publish(&mut self, scan: &StampedScan);
    /// Closes the port (the driver asks for a new one after the backoff).
    fn close(&mut self);
}

/// What happened, as the I/O shell saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event<'a> {
    /// The port was opened.
    Opened,
    /// Opening the port failed (absent device, permissions, busy).
    OpenFailed,
    /// Bytes read from the port.
    Bytes(&'a [u8]),
    /// Nothing arrived; lets the driver check its timeouts.
    Tick,
    /// EOF, a read or write error, or the device vanished.
    IoError,
    /// Stop: the driver sends `QT` (laser off) and stays closed.
    Shutdown,
}

/// Parameters of the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverParams {
    /// No complete scan for this many scan periods while streaming is a
    /// stall fault \[periods\]. Default 3 (75 ms at 40 Hz). Range \[1.5, 40\].
    pub stall_periods: f64,
    /// Longest wait for the reply to a connect-sequence command \[s\].
    /// Default 0.1 s (the sensor answers within a scan period; a QT sent to a
    /// streaming sensor waits for the scan being sent). Range \[0.02, 10\].
    pub reply_timeout_s: f64,
    /// `QT` attempts before a silent sensor is a timeout fault \[-\].
    /// Default 3. Range \[1, 20\].
    pub probe_retries: u32,
    /// TM1 round trips per clock sync \[-\]. Default 10. Range \[1, 64\].
    pub tm1_rounds: u32,
    /// First reconnect backoff \[s\]. Default 0.025 s (one scan period).
    /// Range \[0.001, 10\].
    pub backoff_initial_s: f64,
    /// Largest reconnect backoff \[s\]: also the longest wait, after a
    /// replug, before the port is tried again. Default 0.5 s. Range
    /// \[`backoff_initial_s`, 60\].
    pub backoff_max_s: f64,
    /// Consecutive protocol faults handled on the open port before the port
    /// is closed and reopened \[-\]. Default 3. Range \[0, 100\].
    pub soft_restarts_before_reopen: u32,
    /// MD cluster count: adjacent steps merged into one value \[steps\].
    /// Default 1 (every step). Range \[1, 99\].
    pub cluster: u32,
    /// Sensor-to-host time mapping.
    pub timesync: TimeSyncParams,
}

impl Default for DriverParams {
    fn default() -> Self {
        Self {
            stall_periods: 3.0,
            reply_timeout_s: 0.1,
            probe_retries: 3,
            tm1_rounds: 10,
            backoff_initial_s: 0.025,
            backoff_max_s: 0.5,
            soft_restarts_before_reopen: 3,
            cluster: 1,
            timesync: TimeSyncParams::default(),
        }
    }
}

/// A cycle of the I/O shell that took longer than its read timeout by more
/// than this \[ns\] means the host froze the driver (a read returns after
/// the timeout at the latest, plus scheduling jitter of well under 1 ms).
pub const HOST_FREEZE_MARGIN_NS: u64 = 5_000_000;

/// How long the host froze the driver in a shell cycle of `cycle_ns` \[ns\]
/// (from one read's return to the next) with a read timeout of
/// `read_timeout_ns`: the excess over the timeout when it exceeds
/// [`HOST_FREEZE_MARGIN_NS`], else 0. Feed it to [`Driver::excuse`].
pub fn host_freeze_ns(cycle_ns: u64, read_timeout_ns: u64) -> u64 {
    let excess = cycle_ns.saturating_sub(read_timeout_ns);
    if excess > HOST_FREEZE_MARGIN_NS {
        excess
    } else {
        0
    }
}

/// Where the Hokuyo is found by default: its udev name
/// (`deploy/99-haptop.rules`).
pub const DEFAULT_DEVICE_PATH: &str = "/dev/hokuyo";

/// The laser's row of the `[devices]` section, which it shares with the
/// other services' devices (a `String`: the device path).
pub const DEVICE_PARAMS: &[cs::Param<String>] = &[cs::param_s!(
    "hokuyo_path",
    "Hokuyo UTM-30LN serial device (udev name)"
)];

impl DriverParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "laser";

    /// The rows of `[laser]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!(
            "stall_periods",
            "scan periods",
            cs::cc(1.5, 40.0),
            "no scan for this long while streaming is a stall",
            stall_periods
        ),
        cs::param_f!(
            "reply_timeout_s",
            "s",
            cs::cc(0.02, 10.0),
            "longest wait for a command reply",
            reply_timeout_s
        ),
        cs::param_u!(
            "probe_retries_count",
            "1",
            cs::cc(1.0, 20.0),
            "QT attempts before a silent sensor is a fault",
            u32,
            probe_retries
        ),
        cs::param_u!(
            "tm1_rounds_count",
            "1",
            cs::cc(1.0, 64.0),
            "TM1 round trips per clock sync",
            u32,
            tm1_rounds
        ),
        cs::param_f!(
            "backoff_initial_s",
            "s",
            cs::cc(0.001, 10.0),
            "first reconnect backoff",
            backoff_initial_s
        ),
        cs::param_f!(
            "backoff_max_s",
            "s",
            cs::cc(0.001, 60.0),
            "largest reconnect backoff (>= backoff_initial_s)",
            backoff_max_s
        ),
        cs::param_u!(
            "soft_restarts_before_reopen_count",
            "1",
            cs::cc(0.0, 100.0),
            "protocol faults before the port is reopened",
            u32,
            soft_restarts_before_reopen
        ),
        cs::param_u!(
            "cluster_steps",
            "steps",
            cs::cc(1.0, 99.0),
            "MD cluster count",
            u32,
            cluster
        ),
        cs::param_u!(
            "timesync_window_scans",
            "scans",
            cs::cc(4.0, 2000.0),
            "scans per arrival-envelope window of the time sync",
            u32,
            timesync.window_scans
        ),
        cs::param_u!(
            "timesync_fit_windows",
            "windows",
            cs::cc(3.0, 64.0),
            "windows in the drift/offset fit",
            u32,
            timesync.fit_windows
        ),
        cs::param_f!(
            "timesync_min_fit_span_s",
            "s",
            cs::cc(0.5, 3600.0),
            "span the fit must cover before its slope is trusted",
            timesync.min_fit_span_s
        ),
        cs::param_f!(
            "timesync_max_drift_ppm",
            "ppm",
            cs::cc(1.0, 10000.0),
            "largest believable sensor clock drift",
            timesync.max_drift_ppm
        ),
        cs::param_f!(
            "timesync_rtt_keep_ms",
            "ms",
            cs::cc(0.0, 100.0),
            "TM1 round trips within this of the fastest are kept",
            timesync.rtt_keep_ms
        ),
    ];
}

impl DriverParams {
    /// Rejects non-finite and out-of-range values, naming the field and its
    /// allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check_range("stall_periods", self.stall_periods, 1.5, 40.0, "periods")?;
        check_range("reply_timeout_s", self.reply_timeout_s, 0.02, 10.0, "s")?;
        check_range(
            "probe_retries",
            f64::from(self.probe_retries),
            1.0,
            20.0,
            "attempts",
        )?;
        check_range(
            "tm1_rounds",
            f64::from(self.tm1_rounds),
            1.0,
            64.0,
            "round trips",
        )?;
        check_range(
            "backoff_initial_s",
            self.backoff_initial_s,
            0.001,
            10.0,
            "s",
        )?;
        check_range(
            "backoff_max_s",
            self.backoff_max_s,
            self.backoff_initial_s,
            60.0,
            "s",
        )?;
        check_range(
            "soft_restarts_before_reopen",
            f64::from(self.soft_restarts_before_reopen),
            0.0,
            100.0,
            "restarts",
        )?;
        check_range("cluster", f64::from(self.cluster), 1.0, 99.0, "steps")?;
        self.timesync
            .validate()
            .map_err(|e| format!("timesync.{e}"))
    }
}

/// A short text field of the sensor's identity, stored inline.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Text<const N: usize> {
    buf: [u8; N],
    len: usize,
}

impl<const N: usize> Text<N> {
    const EMPTY: Self = Self {
        buf: [0; N],
        len: 0,
    };

    fn set(&mut self, s: &[u8]) {
        let n = s.len().min(N);
        self.buf[..n].copy_from_slice(&s[..n]);
        self.len = n;
    }

    /// The bytes as text (non-UTF-8 bytes replaced).
    pub fn as_str(&self) -> std::borrow::Cow<'_, str> {
        String::from_utf8_lossy(&self.buf[..self.len])
    }

    /// The raw bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

impl<const N: usize> std::fmt::Debug for Text<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// The scan geometry of the sensor's `PP` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorInfo {
    /// DMIN: shortest measurable range \[mm\].
    pub dmin_mm: u32,
    /// DMAX: longest measurable range \[mm\].
    pub dmax_mm: u32,
    /// ARES: steps in 360° \[-\].
    pub ares: u32,
    /// AMIN: first measurable step.
    pub amin: u32,
    /// AMAX: last measurable step.
    pub amax: u32,
    /// AFRT: the step pointing straight ahead.
    pub afrt: u32,
    /// SCAN: motor speed \[rpm\] (one scan per revolution).
    pub scan_rpm: u32,
}

impl SensorInfo {
    /// Parses and checks a `PP` reply. The error names the field.
    pub fn from_pp(r: &Response<'_>) -> Result<Self, &'static str> {
        let get = |label: &[u8], name: &'static str| -> Result<u32, &'static str> {
            let v = r.param(label).ok_or(name)?;
            parse_digits(v).ok_or(name)
        };
        let info = Self {
            dmin_mm: get(b"DMIN", "DMIN")?,
            dmax_mm: get(b"DMAX", "DMAX")?,
            ares: get(b"ARES", "ARES")?,
            amin: get(b"AMIN", "AMIN")?,
            amax: get(b"AMAX", "AMAX")?,
            afrt: get(b"AFRT", "AFRT")?,
            scan_rpm: get(b"SCAN", "SCAN")?,
        };
        if info.ares == 0 || info.ares > 65_536 {
            return Err("ARES");
        }
        if info.amin > info.amax || info.amax as usize >= MAX_STEPS {
            return Err("AMAX");
        }
        if info.afrt < info.amin || info.afrt > info.amax {
            return Err("AFRT");
        }
        if !(60..=60_000).contains(&info.scan_rpm) {
            return Err("SCAN");
        }
        if info.dmin_mm >= info.dmax_mm {
            return Err("DMAX");
        }
        Ok(info)
    }

    /// Angle of step `step` in the sensor frame (counter-clockwise positive,
    /// 0 straight ahead) \[rad\]: `(step − AFRT)·2π/ARES`.
    pub fn step_angle_rad(&self, step: f64) -> f64 {
        (step - f64::from(self.afrt)) * std::f64::consts::TAU / f64::from(self.ares)
    }

    /// Scan period \[ns\]: 60/SCAN s.
    pub fn period_ns(&self) -> u64 {
        60_000_000_000 / u64::from(self.scan_rpm.max(1))
    }
}

/// What the sensor said about itself (VV and II).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// VV PROD, e.g. `SOKUIKI Sensor TOP-URG UTM-30LN`.
    pub product: Text<64>,
    /// VV FIRM.
    pub firmware: Text<64>,
    /// VV PROT, e.g. `SCIP 2.0`.
    pub protocol: Text<16>,
    /// VV SERI.
    pub serial: Text<32>,
    /// II STAT, e.g. `Sensor works well.`.
    pub status: Text<64>,
}

impl Identity {
    const EMPTY: Self = Self {
        product: Text::EMPTY,
        firmware: Text::EMPTY,
        protocol: Text::EMPTY,
        serial: Text::EMPTY,
        status: Text::EMPTY,
    };
}

/// One published scan.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedScan {
    /// Host CLOCK_MONOTONIC of the scan's acquisition (its step-0 time, the
    /// sensor timestamp mapped to host time) \[ns\].
    pub t_acq_ns: u64,
    /// Host CLOCK_MONOTONIC when the scan's last byte arrived \[ns\].
    pub t_rx_ns: u64,
    /// Published scans since the driver started, from 1.
    pub seq: u64,
    /// Sensor timestamp, unwrapped across the 24-bit wrap \[ms\].
    pub sensor_t_ms: u64,
    /// Angle of `ranges_mm[0]` in the sensor frame (ccw positive, 0 ahead)
    /// \[rad\].
    pub angle_min_rad: f64,
    /// Angle between consecutive entries \[rad\].
    pub angle_increment_rad: f64,
    /// Valid entries in `ranges_mm`.
    pub n_ranges: u32,
    /// Ranges \[mm\]; below 20 the sensor's error codes ("no return").
    pub ranges_mm: [u32; MAX_STEPS],
}

/// The driver's state, for the health sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverState {
    /// No port; the shell opens one when [`Driver::wants_open`] says so.
    Closed,
    /// Port open, protocol fault: waiting out the backoff.
    Backoff,
    /// `QT` sent: stopping and draining the sensor, finding its mode.
    Probing,
    /// `SCIP2.0` sent (the sensor answered in SCIP 1.1).
    SwitchingToScip2,
    /// `TM2` sent (the sensor was left in time-adjust mode).
    LeavingTimeAdjust,
    /// `VV`, `PP`, `II`.
    Identifying,
    /// `TM0`, `TM1` × N, `TM2`.
    TimeSync,
    /// `BM` sent.
    LaserOn,
    /// `MD` sent, waiting for its acknowledgement.
    StartingStream,
    /// Scans arrive and are published.
    Streaming,
}

impl DriverState {
    /// A stable small number for the health sample.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// The kinds of fault the driver counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// A line's checksum did not match.
    Checksum,
    /// A truncated line or reply.
    Truncated,
    /// A malformed line or reply.
    Malformed,
    /// A reply with an unexpected status.
    UnexpectedStatus,
    /// A scan echo that is not the command sent.
    UnexpectedEcho,
    /// A line or reply beyond the decoder's buffers.
    Overflow,
    /// No scan for `stall_periods` periods while streaming.
    Stall,
    /// No reply to a connect-sequence command.
    Timeout,
    /// A scan timestamp that did not increase.
    ClockJump,
    /// A PP reply with missing or implausible fields.
    BadParams,
    /// EOF, read/write error, device gone.
    Io,
}

impl From<DecodeError> for FaultKind {
    fn from(e: DecodeError) -> Self {
        match e {
            DecodeError::Checksum => Self::Checksum,
            DecodeError::Truncated => Self::Truncated,
            DecodeError::Malformed => Self::Malformed,
            DecodeError::UnexpectedStatus(_) => Self::UnexpectedStatus,
            DecodeError::UnexpectedEcho => Self::UnexpectedEcho,
            DecodeError::Overflow => Self::Overflow,
        }
    }
}

/// Counters since the driver started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverCounters {
    /// Scans published.
    pub scans_published: u64,
    /// Verified scans received while not streaming (drained), not published.
    pub scans_drained: u64,
    /// Rejected replies seen while draining (not faults: expected there).
    pub errors_drained: u64,
    /// Well-formed replies that answered nothing the driver asked.
    pub replies_ignored: u64,
    /// Faults by kind.
    pub checksum: u64,
    pub truncated: u64,
    pub malformed: u64,
    pub unexpected_status: u64,
    pub unexpected_echo: u64,
    pub overflow: u64,
    pub stall: u64,
    pub timeout: u64,
    pub clock_jump: u64,
    pub bad_params: u64,
    pub io: u64,
    /// Failed attempts to open the port.
    pub open_failures: u64,
    /// Successful port opens.
    pub opens: u64,
    /// Connect sequences started (after an open or a protocol fault).
    pub handshakes: u64,
    /// Clock syncs completed.
    pub time_syncs: u64,
}

impl DriverCounters {
    /// All faults, every kind.
    pub fn faults(&self) -> u64 {
        self.checksum
            + self.truncated
            + self.malformed
            + self.unexpected_status
            + self.unexpected_echo
            + self.overflow
            + self.stall
            + self.timeout
            + self.clock_jump
            + self.bad_params
            + self.io
    }

    fn bump(&mut self, k: FaultKind) {
        let c = match k {
            FaultKind::Checksum => &mut self.checksum,
            FaultKind::Truncated => &mut self.truncated,
            FaultKind::Malformed => &mut self.malformed,
            FaultKind::UnexpectedStatus => &mut self.unexpected_status,
            FaultKind::UnexpectedEcho => &mut self.unexpected_echo,
            FaultKind::Overflow => &mut self.overflow,
            FaultKind::Stall => &mut self.stall,
            FaultKind::Timeout => &mut self.timeout,
            FaultKind::ClockJump => &mut self.clock_jump,
            FaultKind::BadParams => &mut self.bad_params,
            FaultKind::Io => &mut self.io,
        };
        *c += 1;
    }
}

/// The command the driver waits for a reply to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cmd {
    Qt,
    Scip2,
    LeaveTm,
    Vv,
    Pp,
    Ii,
    Tm0,
    Tm1,
    Tm2,
    Bm,
    Md,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Closed { retry_at_ns: u64 },
    Backoff { until_ns: u64 },
    Await { cmd: Cmd, deadline_ns: u64 },
    Streaming { stall_at_ns: u64 },
}

/// What one completed reply meant, copied out of the decoder.
#[derive(Debug, Clone, Copy)]
enum Digest {
    Scan,
    Reply {
        echo_matches: bool,
        status: Status,
        tm1_raw: Option<u32>,
    },
    Error(DecodeError),
}

/// The driver. Fixed-size state: it never allocates after [`Driver::new`].
#[derive(Debug, Clone)]
pub struct Driver {
    p: DriverParams,
    decoder: ScanDecoder,
    ts: TimeSync,
    phase: Phase,
    sent: [u8; 32],
    sent_len: usize,
    t_sent_ns: u64,
    probe_tries: u32,
    mode_switches: u32,
    tm1_done: u32,
    need_full: bool,
    info: Option<SensorInfo>,
    identity: Identity,
    pending_info: Option<SensorInfo>,
    md: [u8; 15],
    consecutive_failures: u32,
    soft_failures: u32,
    last_sensor_ms: Option<u64>,
    last_fault: Option<FaultKind>,
    last_sync: Option<SyncReport>,
    last_publish_ns: u64,
    out: StampedScan,
    counters: DriverCounters,
}

impl Driver {
    /// A driver with no port yet ([`Driver::wants_open`] is true at once).
    /// Invalid parameters are replaced by the defaults; call
    /// [`DriverParams::validate`] first to reject them.
    pub fn new(p: DriverParams) -> Self {
        let p = if p.validate().is_ok() {
            p
        } else {
            DriverParams::default()
        };
        Self {
            p,
            decoder: ScanDecoder::new(),
            ts: TimeSync::new(p.timesync),
            phase: Phase::Closed { retry_at_ns: 0 },
            sent: [0; 32],
            sent_len: 0,
            t_sent_ns: 0,
            probe_tries: 0,
            mode_switches: 0,
            tm1_done: 0,
            need_full: true,
            info: None,
            identity: Identity::EMPTY,
            pending_info: None,
            md: [0; 15],
            consecutive_failures: 0,
            soft_failures: 0,
            last_sensor_ms: None,
            last_fault: None,
            last_sync: None,
            last_publish_ns: 0,
            out: StampedScan {
                t_acq_ns: 0,
                t_rx_ns: 0,
                seq: 0,
                sensor_t_ms: 0,
                angle_min_rad: 0.0,
                angle_increment_rad: 0.0,
                n_ranges: 0,
                ranges_mm: [0; MAX_STEPS],
            },
            counters: DriverCounters::default(),
        }
    }

    /// The host did not run the driver for `frozen_ns` \[ns\] (a freeze the
    /// I/O shell measured, see [`host_freeze_ns`]): the running stall and
    /// reply deadlines move on by it, so the sensor's silence while the
    /// driver itself could not listen is not counted against the sensor.
    ///
    /// Without this, a host freeze of two to three scan periods (this VM
    /// freezes every process for 10–100 ms at times) turned into a stall
    /// fault and a restart of the stream: in a 60 s flight two freezes of
    /// 56 and 63 ms left no scan for 190 ms, and the supervisor, which
    /// removes the freezes from every age, still saw the laser stale.
    pub fn excuse(&mut self, frozen_ns: u64) {
        match &mut self.phase {
            Phase::Streaming { stall_at_ns } => {
                *stall_at_ns = stall_at_ns.saturating_add(frozen_ns);
            }
            Phase::Await { deadline_ns, .. } => {
                *deadline_ns = deadline_ns.saturating_add(frozen_ns);
            }
            Phase::Closed { .. } | Phase::Backoff { .. } => {}
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &DriverParams {
        &self.p
    }

    /// True when the port is closed and its backoff has elapsed: the shell
    /// should try to open it now and report [`Event::Opened`] or
    /// [`Event::OpenFailed`].
    pub fn wants_open(&self, now_ns: u64) -> bool {
        matches!(self.phase, Phase::Closed { retry_at_ns } if now_ns >= retry_at_ns)
    }

    /// True while the driver holds the port open.
    pub fn port_open(&self) -> bool {
        !matches!(self.phase, Phase::Closed { .. })
    }

    /// The state, for the health sample.
    pub fn state(&self) -> DriverState {
        match self.phase {
            Phase::Closed { .. } => DriverState::Closed,
            Phase::Backoff { .. } => DriverState::Backoff,
            Phase::Streaming { .. } => DriverState::Streaming,
            Phase::Await { cmd, .. } => match cmd {
                Cmd::Qt => DriverState::Probing,
                Cmd::Scip2 => DriverState::SwitchingToScip2,
                Cmd::LeaveTm => DriverState::LeavingTimeAdjust,
                Cmd::Vv | Cmd::Pp | Cmd::Ii => DriverState::Identifying,
                Cmd::Tm0 | Cmd::Tm1 | Cmd::Tm2 => DriverState::TimeSync,
                Cmd::Bm => DriverState::LaserOn,
                Cmd::Md => DriverState::StartingStream,
            },
        }
    }

    /// Counters since start.
    pub fn counters(&self) -> &DriverCounters {
        &self.counters
    }

    /// The last fault, if any.
    pub fn last_fault(&self) -> Option<FaultKind> {
        self.last_fault
    }

    /// The scan geometry from the last PP reply.
    pub fn sensor_info(&self) -> Option<&SensorInfo> {
        self.info.as_ref()
    }

    /// What the sensor said about itself.
    pub fn identity(&self) -> &Identity {
        &self.identity
    }

    /// The last clock sync's report.
    pub fn last_sync(&self) -> Option<&SyncReport> {
        self.last_sync.as_ref()
    }

    /// The time mapping.
    pub fn timesync(&self) -> &TimeSync {
        &self.ts
    }

    /// The decoder (for its statistics).
    pub fn decoder(&self) -> &ScanDecoder {
        &self.decoder
    }

    /// Host time of the last published scan's arrival \[ns\] (0: none yet).
    pub fn last_publish_ns(&self) -> u64 {
        self.last_publish_ns
    }

    /// The stall limit \[ns\]: no complete scan for this long while
    /// streaming is a stall fault (`stall_periods` periods of the sensor's
    /// PP scan period, 25 ms before the first PP).
    pub fn stall_limit_ns(&self) -> u64 {
        self.stall_ns()
    }

    /// The driver's one step: reacts to `ev` at host time `now_ns`
    /// (CLOCK_MONOTONIC) and acts through `link`, publishing the verified,
    /// acquisition-stamped scans (paper §4.1) that feed Eq. (7)–(8) and
    /// (10)–(13). Never panics, whatever the bytes or the order of events;
    /// allocation-free.
    pub fn step(&mut self, ev: Event<'_>, now_ns: u64, link: &mut impl Link) {
        match ev {
            Event::Opened => {
                self.counters.opens += 1;
                self.decoder.reset();
                self.need_full = true;
                self.soft_failures = 0;
                self.begin_handshake(now_ns, link);
            }
            Event::OpenFailed => {
                self.counters.open_failures += 1;
                self.consecutive_failures = self.consecutive_failures.saturating_add(1);
                self.phase = Phase::Closed {
                    retry_at_ns: now_ns.saturating_add(self.backoff_ns()),
                };
            }
            Event::Bytes(bytes) => {
                if !self.port_open() {
                    return;
                }
                let mut rest = bytes;
                while !rest.is_empty() && self.port_open() {
                    let (n, done) = self.decoder.feed(rest);
                    rest = &rest[n..];
                    if done {
                        let d = self.digest();
                        self.on_reply(d, now_ns, link);
                    }
                }
                self.on_tick(now_ns, link);
            }
            Event::Tick => self.on_tick(now_ns, link),
            Event::IoError => {
                if self.port_open() {
                    self.fault(FaultKind::Io, now_ns, link);
                }
            }
            Event::Shutdown => {
                if self.port_open() {
                    link.send(b"QT\n");
                    link.close();
                }
                self.phase = Phase::Closed {
                    retry_at_ns: u64::MAX,
                };
            }
        }
    }

    /// Copies what the driver needs out of the decoder's last reply (and the
    /// scan into the output buffer), so the decoder's borrow ends here.
    fn digest(&mut self) -> Digest {
        match self.decoder.last_reply() {
            None => Digest::Error(DecodeError::Malformed),
            Some(Reply::Error(e)) => Digest::Error(e),
            Some(Reply::Scan(s)) => {
                let n = s.n_ranges.min(MAX_STEPS);
                self.out.ranges_mm[..n].copy_from_slice(&s.ranges_mm[..n]);
                self.out.ranges_mm[n..].fill(0);
                self.out.n_ranges = n as u32;
                self.out.sensor_t_ms = s.timestamp_ms;
                if let Some(info) = &self.info {
                    let c = f64::from(s.cluster.max(1));
                    let first = f64::from(s.first_step) + (c - 1.0) / 2.0;
                    self.out.angle_min_rad = info.step_angle_rad(first);
                    self.out.angle_increment_rad = info.step_angle_rad(f64::from(info.afrt) + c);
                }
                Digest::Scan
            }
            Some(Reply::Response(r)) => {
                let echo_matches = r.echo() == &self.sent[..self.sent_len];
                let mut tm1_raw = None;
                if echo_matches {
                    match self.awaiting() {
                        Some(Cmd::Tm1) => {
                            tm1_raw = r
                                .lines()
                                .next()
                                .filter(|l| l.len() == 4)
                                .and_then(codec::decode);
                        }
                        Some(Cmd::Pp) if r.status.is(b"00") => {
                            self.pending_info = SensorInfo::from_pp(&r).ok();
                        }
                        Some(Cmd::Vv) if r.status.is(b"00") => {
                            let id = &mut self.identity;
                            if let Some(v) = r.param(b"PROD") {
                                id.product.set(v);
                            }
                            if let Some(v) = r.param(b"FIRM") {
                                id.firmware.set(v);
                            }
                            if let Some(v) = r.param(b"PROT") {
                                id.protocol.set(v);
                            }
                            if let Some(v) = r.param(b"SERI") {
                                id.serial.set(v);
                            }
                        }
                        Some(Cmd::Ii) if r.status.is(b"00") => {
                            if let Some(v) = r.param(b"STAT") {
                                self.identity.status.set(v);
                            }
                        }
                        _ => {}
                    }
                }
                Digest::Reply {
                    echo_matches,
                    status: r.status,
                    tm1_raw,
                }
            }
        }
    }

    fn awaiting(&self) -> Option<Cmd> {
        match self.phase {
            Phase::Await { cmd, .. } => Some(cmd),
            _ => None,
        }
    }

    fn backoff_ns(&self) -> u64 {
        let k = self.consecutive_failures.saturating_sub(1).min(30);
        let b = self.p.backoff_initial_s * f64::from(1u32 << k.min(20));
        (b.min(self.p.backoff_max_s) * 1e9) as u64
    }

    fn stall_ns(&self) -> u64 {
        let period = self.info.map_or(25_000_000, |i| i.period_ns());
        (self.p.stall_periods * period as f64) as u64
    }

    fn send_cmd(&mut self, cmd: Cmd, text: &[u8], now_ns: u64, link: &mut impl Link) {
        let n = text.len().min(self.sent.len() - 1);
        self.sent[..n].copy_from_slice(&text[..n]);
        self.sent_len = n;
        let mut buf = [0u8; 32];
        buf[..n].copy_from_slice(&text[..n]);
        buf[n] = b'\n';
        link.send(&buf[..=n]);
        self.t_sent_ns = now_ns;
        self.phase = Phase::Await {
            cmd,
            deadline_ns: now_ns.saturating_add((self.p.reply_timeout_s * 1e9) as u64),
        };
    }

    fn begin_handshake(&mut self, now_ns: u64, link: &mut impl Link) {
        self.counters.handshakes += 1;
        self.probe_tries = 1;
        self.mode_switches = 0;
        self.decoder.expect_scan_echo(None);
        self.send_cmd(Cmd::Qt, b"QT", now_ns, link);
    }

    fn on_tick(&mut self, now_ns: u64, link: &mut impl Link) {
        match self.phase {
            Phase::Closed { .. } => {}
            Phase::Backoff { until_ns } => {
                if now_ns >= until_ns {
                    self.decoder.reset();
                    self.begin_handshake(now_ns, link);
                }
            }
            Phase::Await { cmd, deadline_ns } => {
                if now_ns >= deadline_ns {
                    if cmd == Cmd::Qt && self.probe_tries < self.p.probe_retries {
                        self.probe_tries += 1;
                        self.decoder.reset();
                        self.send_cmd(Cmd::Qt, b"QT", now_ns, link);
                    } else {
                        self.fault(FaultKind::Timeout, now_ns, link);
                    }
                }
            }
            Phase::Streaming { stall_at_ns } => {
                if now_ns >= stall_at_ns {
                    self.fault(FaultKind::Stall, now_ns, link);
                }
            }
        }
    }

    fn on_reply(&mut self, d: Digest, now_ns: u64, link: &mut impl Link) {
        match self.phase {
            Phase::Closed { .. } | Phase::Backoff { .. } => match d {
                Digest::Scan => self.counters.scans_drained += 1,
                Digest::Error(_) => self.counters.errors_drained += 1,
                Digest::Reply { .. } => self.counters.replies_ignored += 1,
            },
            Phase::Streaming { .. } => match d {
                Digest::Scan => self.on_scan(now_ns, link),
                Digest::Error(e) => self.fault(e.into(), now_ns, link),
                Digest::Reply { .. } => self.counters.replies_ignored += 1,
            },
            Phase::Await { cmd, .. } => match d {
                Digest::Scan => self.counters.scans_drained += 1,
                // While stopping a streaming sensor, half scans and noise are
                // expected: drain them. Elsewhere a bad reply is a fault.
                Digest::Error(_) if cmd == Cmd::Qt => self.counters.errors_drained += 1,
                Digest::Error(e) => self.fault(e.into(), now_ns, link),
                Digest::Reply {
                    echo_matches: false,
                    ..
                } => self.counters.replies_ignored += 1,
                Digest::Reply {
                    echo_matches: true,
                    status,
                    tm1_raw,
                } => self.on_answer(cmd, status, tm1_raw, now_ns, link),
            },
        }
    }

    fn after_probe(&mut self, now_ns: u64, link: &mut impl Link) {
        if self.need_full || self.info.is_none() || !self.ts.is_synced() {
            self.send_cmd(Cmd::Vv, b"VV", now_ns, link);
        } else {
            self.send_cmd(Cmd::Bm, b"BM", now_ns, link);
        }
    }

    fn on_answer(
        &mut self,
        cmd: Cmd,
        status: Status,
        tm1_raw: Option<u32>,
        now_ns: u64,
        link: &mut impl Link,
    ) {
        let ok = |s: &[u8; 2]| status.is(s);
        match cmd {
            Cmd::Qt => {
                if status.scip11 && self.mode_switches < 2 {
                    self.mode_switches += 1;
                    self.send_cmd(Cmd::Scip2, b"SCIP2.0", now_ns, link);
                } else if ok(b"00") {
                    self.after_probe(now_ns, link);
                } else if ok(b"0E") && self.mode_switches < 2 {
                    // QT is refused only in time-adjust mode (urg_library's
                    // reading of "0Ee").
                    self.mode_switches += 1;
                    self.send_cmd(Cmd::LeaveTm, b"TM2", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Scip2 => {
                // "0" (SCIP 1.1: switched), "00", or "0E" (already SCIP 2.0).
                if (status.scip11 && status.code[0] == b'0') || ok(b"00") || ok(b"0E") {
                    self.send_cmd(Cmd::Qt, b"QT", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::LeaveTm => {
                if ok(b"00") || ok(b"03") {
                    self.send_cmd(Cmd::Qt, b"QT", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Vv => {
                if ok(b"00") {
                    self.send_cmd(Cmd::Pp, b"PP", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Pp => {
                if !ok(b"00") {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                } else if let Some(info) = self.pending_info.take() {
                    if self.info.is_some_and(|old| old != info) {
                        // Another sensor: its clock is another clock.
                        self.ts.forget_history();
                    }
                    self.info = Some(info);
                    let c = self.p.cluster;
                    self.md = md_command(false, info.amin, info.amax, c, 0, 0);
                    self.send_cmd(Cmd::Ii, b"II", now_ns, link);
                } else {
                    self.fault(FaultKind::BadParams, now_ns, link);
                }
            }
            Cmd::Ii => {
                if ok(b"00") {
                    self.send_cmd(Cmd::Tm0, b"TM0", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Tm0 => {
                if ok(b"00") || ok(b"02") {
                    self.ts.begin_sync();
                    self.tm1_done = 0;
                    self.send_cmd(Cmd::Tm1, b"TM1", now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Tm1 => match tm1_raw {
                Some(raw) if ok(b"00") => {
                    let s = self.decoder.unwrap_timestamp(raw);
                    self.ts.add_round_trip(self.t_sent_ns, now_ns, s);
                    self.tm1_done += 1;
                    if self.tm1_done < self.p.tm1_rounds {
                        self.send_cmd(Cmd::Tm1, b"TM1", now_ns, link);
                    } else {
                        self.send_cmd(Cmd::Tm2, b"TM2", now_ns, link);
                    }
                }
                Some(_) => self.fault(FaultKind::UnexpectedStatus, now_ns, link),
                None if ok(b"00") => self.fault(FaultKind::Malformed, now_ns, link),
                None => self.fault(FaultKind::UnexpectedStatus, now_ns, link),
            },
            Cmd::Tm2 => {
                if ok(b"00") || ok(b"03") {
                    match self.ts.finish_sync() {
                        Ok(rep) => {
                            self.counters.time_syncs += 1;
                            self.last_sync = Some(rep);
                            self.need_full = false;
                            self.send_cmd(Cmd::Bm, b"BM", now_ns, link);
                        }
                        Err(_) => self.fault(FaultKind::Timeout, now_ns, link),
                    }
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Bm => {
                if ok(b"00") || ok(b"02") {
                    let md = self.md;
                    self.send_cmd(Cmd::Md, &md, now_ns, link);
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
            Cmd::Md => {
                if ok(b"00") {
                    let md = self.md;
                    self.decoder.expect_scan_echo(Some(&md));
                    self.last_sensor_ms = None;
                    self.phase = Phase::Streaming {
                        stall_at_ns: now_ns.saturating_add(self.stall_ns()),
                    };
                } else {
                    self.fault(FaultKind::UnexpectedStatus, now_ns, link);
                }
            }
        }
    }

    fn on_scan(&mut self, now_ns: u64, link: &mut impl Link) {
        let s = self.out.sensor_t_ms;
        if self.last_sensor_ms.is_some_and(|last| s <= last) {
            if self.decoder.unwrapper().backward_steps() > 0 {
                // The sensor's timer went back (reset): resync from scratch.
                self.ts.forget_history();
                self.need_full = true;
            }
            self.fault(FaultKind::ClockJump, now_ns, link);
            return;
        }
        self.last_sensor_ms = Some(s);
        self.ts.on_scan_arrival(s, now_ns);
        let Some(t_acq) = self.ts.to_host_ns(s) else {
            self.need_full = true;
            self.fault(FaultKind::ClockJump, now_ns, link);
            return;
        };
        self.counters.scans_published += 1;
        self.out.seq = self.counters.scans_published;
        self.out.t_acq_ns = t_acq;
        self.out.t_rx_ns = now_ns;
        self.last_publish_ns = now_ns;
        self.consecutive_failures = 0;
        self.soft_failures = 0;
        self.phase = Phase::Streaming {
            stall_at_ns: now_ns.saturating_add(self.stall_ns()),
        };
        link.publish(&self.out);
    }

    fn fault(&mut self, kind: FaultKind, now_ns: u64, link: &mut impl Link) {
        self.counters.bump(kind);
        self.last_fault = Some(kind);
        // After a rejected reply the decoder is already skipping to that
        // reply's end; resetting it would misread the rest as new replies.
        // After a stall, a timeout or an I/O fault any partial reply is stale.
        if matches!(kind, FaultKind::Io | FaultKind::Stall | FaultKind::Timeout) {
            self.decoder.reset();
        }
        self.decoder.expect_scan_echo(None);
        self.consecutive_failures = self.consecutive_failures.saturating_add(1);
        let until = now_ns.saturating_add(self.backoff_ns());
        if kind == FaultKind::Io || self.soft_failures >= self.p.soft_restarts_before_reopen {
            link.close();
            self.need_full = true;
            self.soft_failures = 0;
            self.phase = Phase::Closed { retry_at_ns: until };
        } else {
            self.soft_failures += 1;
            self.phase = Phase::Backoff { until_ns: until };
        }
    }
}
