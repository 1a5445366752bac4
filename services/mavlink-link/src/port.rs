//! The thin I/O shell of the link: a serial port (`serialport` crate) that
//! works on a USB CDC-ACM or UART device (`/dev/ttyACM0`, `/dev/ttyS1`) and on
//! a pseudo-terminal, with non-blocking reads, and reconnection with
//! exponential backoff after EOF, hang-up or an I/O error.
//!
//! Nothing here allocates in the steady state; the error text of a failed
//! open or a disconnect is kept as a `String` (transition paths only).

use crate::link::Link;
use haptop_config_schema as cs;
use serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

/// Serial port parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct PortParams {
    /// Device path, e.g. `/dev/ttyACM0` or the emulator's symlink. Non-empty.
    pub path: String,
    /// Baud rate \[bit/s\]. Range \[9600, 4000000\]. Default 921600: the
    /// 200 Hz state stream needs ≈ 22 kB/s (≥ 460800 Bd with margin). A
    /// pseudo-terminal or USB CDC-ACM ignores it.
    pub baud_rate: u32,
    /// How long one read may wait for data \[s\]. Range \[0, 0.1\]. Default 0
    /// (never blocks: the controller's loop sleeps only to its deadline).
    pub read_timeout_s: f64,
    /// First reconnect delay after a failure \[s\]. Range \[0.001, 10\].
    /// Default 0.05.
    pub backoff_min_s: f64,
    /// Longest reconnect delay (the delay doubles per failed attempt) \[s\].
    /// Range \[backoff_min_s, 60\]. Default 2.0.
    pub backoff_max_s: f64,
}

impl Default for PortParams {
    fn default() -> Self {
        Self {
            path: "/dev/ttyACM0".into(),
            baud_rate: 921_600,
            read_timeout_s: 0.0,
            backoff_min_s: 0.05,
            backoff_max_s: 2.0,
        }
    }
}

/// The autopilot's udev name (`deploy/99-haptop.rules`): the device of
/// the host file's `[autopilot] device_path` by default.
pub const DEFAULT_AUTOPILOT_PATH: &str = "/dev/autopilot";

impl PortParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "autopilot";

    /// The rows of `[autopilot]`, its serial-port part; the MAVLink part is
    /// [`crate::LinkParams::PARAMS`]
    /// (`haptop_config_schema::Param`: key with unit, range, description).
    /// Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_s!("device_path", "autopilot serial device (udev name)", path),
        cs::param_u!(
            "baud_rate_bps",
            "bit/s",
            cs::cc(9600.0, 4.0e6),
            "baud rate (ignored by USB CDC-ACM)",
            u32,
            baud_rate
        ),
        cs::param_f!(
            "read_timeout_s",
            "s",
            cs::cc(0.0, 0.1),
            "longest wait of one read",
            read_timeout_s
        ),
        cs::param_f!(
            "backoff_min_s",
            "s",
            cs::cc(0.001, 10.0),
            "first reconnect delay",
            backoff_min_s
        ),
        cs::param_f!(
            "backoff_max_s",
            "s",
            cs::cc(0.001, 60.0),
            "longest reconnect delay (>= backoff_min_s)",
            backoff_max_s
        ),
    ];
}

impl PortParams {
    /// Rejects an empty path and non-finite or out-of-range values, naming
    /// the field and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        use haptop_core::check_range;
        if self.path.is_empty() {
            return Err("path is empty: allowed a device path".into());
        }
        if !(9600..=4_000_000).contains(&self.baud_rate) {
            return Err(format!(
                "baud_rate = {} is out of range: allowed [9600, 4000000]",
                self.baud_rate
            ));
        }
        check_range("read_timeout_s", self.read_timeout_s, 0.0, 0.1, "s")?;
        check_range("backoff_min_s", self.backoff_min_s, 0.001, 10.0, "s")?;
        check_range(
            "backoff_max_s",
            self.backoff_max_s,
            self.backoff_min_s,
            60.0,
            "s",
        )?;
        Ok(())
    }
}

/// What [`SerialLink::service`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortEvent {
    /// Nothing changed.
    None,
    /// The port was (re)opened: discard partial frames ([`Link::reset_port`]).
    Connected,
    /// The port was closed after an error or EOF.
    Disconnected,
}

/// Port statistics for the health sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PortStats {
    /// Successful opens.
    pub connects: u64,
    /// Closes after EOF, hang-up or an I/O error.
    pub disconnects: u64,
    /// Failed open attempts.
    pub failed_opens: u64,
    /// Bytes read.
    pub rx_bytes: u64,
    /// Bytes written.
    pub tx_bytes: u64,
}

/// A serial port that reconnects by itself.
pub struct SerialLink {
    params: PortParams,
    port: Option<TTYPort>,
    backoff: Duration,
    next_attempt: Option<Instant>,
    stats: PortStats,
    last_error: Option<String>,
    pending_event: PortEvent,
}

fn is_no_data(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl SerialLink {
    /// Validates the parameters; the first open happens in
    /// [`SerialLink::service`] (a missing device is not an error, it is
    /// retried).
    pub fn new(params: PortParams) -> Result<Self, String> {
        params.validate()?;
        let backoff = Duration::from_secs_f64(params.backoff_min_s);
        Ok(Self {
            params,
            port: None,
            backoff,
            next_attempt: None,
            stats: PortStats::default(),
            last_error: None,
            pending_event: PortEvent::None,
        })
    }

    fn open_port(&self) -> Result<TTYPort, String> {
        let timeout = Duration::from_secs_f64(self.params.read_timeout_s);
        let port = serialport::new(&self.params.path, self.params.baud_rate)
            .timeout(timeout)
            .open_native()
            .map_err(|e| format!("{}: {e}", self.params.path))?;
        // O_NONBLOCK: a write never blocks the loop (partial writes are
        // kept in the outbox), reads return at once after poll.
        let fd = port.as_raw_fd();
        // SAFETY: fcntl on a descriptor owned by `port`.
        unsafe {
            let fl = libc::fcntl(fd, libc::F_GETFL);
            if fl >= 0 {
                libc::fcntl(fd, libc::F_SETFL, fl | libc::O_NONBLOCK);
            }
        }
        let _ = port.clear(serialport::ClearBuffer::Input);
        Ok(port)
    }

    fn fail(&mut self, now: Instant, why: String) {
        if self.port.take().is_some() {
            self.stats.disconnects += 1;
            self.pending_event = PortEvent::Disconnected;
        }
        self.last_error = Some(why);
        self.next_attempt = Some(now + self.backoff);
        let max = Duration::from_secs_f64(self.params.backoff_max_s);
        self.backoff = (self.backoff * 2).min(max);
    }

    /// Opens the port when it is closed and the backoff delay has passed;
    /// reports connection changes (also those found by read and write).
    pub fn service(&mut self, now: Instant) -> PortEvent {
        if self.port.is_none() && self.next_attempt.is_none_or(|t| now >= t) {
            match self.open_port() {
                Ok(p) => {
                    self.port = Some(p);
                    self.stats.connects += 1;
                    self.backoff = Duration::from_secs_f64(self.params.backoff_min_s);
                    self.next_attempt = None;
                    self.pending_event = PortEvent::Connected;
                }
                Err(e) => {
                    self.stats.failed_opens += 1;
                    self.fail(now, e);
                }
            }
        }
        std::mem::replace(&mut self.pending_event, PortEvent::None)
    }

    /// True while the port is open.
    pub fn is_connected(&self) -> bool {
        self.port.is_some()
    }

    /// Statistics.
    pub fn stats(&self) -> PortStats {
        self.stats
    }

    /// The last open or I/O error, if any.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// Reads what is available (waiting at most `read_timeout_s`). Returns 0
    /// when nothing came or the port is closed; EOF, hang-up and I/O errors
    /// close the port and schedule a reconnect.
    pub fn read(&mut self, now: Instant, buf: &mut [u8]) -> usize {
        let Some(port) = self.port.as_mut() else {
            return 0;
        };
        match port.read(buf) {
            Ok(0) => {
                let why = format!("{}: end of file (device gone)", self.params.path);
                self.fail(now, why);
                0
            }
            Ok(n) => {
                self.stats.rx_bytes += n as u64;
                n
            }
            Err(e) if is_no_data(&e) => 0,
            Err(e) => {
                let why = format!("{}: read: {e}", self.params.path);
                self.fail(now, why);
                0
            }
        }
    }

    /// Writes as much of `bytes` as the port takes now; returns the count.
    pub fn write(&mut self, now: Instant, bytes: &[u8]) -> usize {
        if bytes.is_empty() {
            return 0;
        }
        let Some(port) = self.port.as_mut() else {
            return 0;
        };
        match port.write(bytes) {
            Ok(n) => {
                self.stats.tx_bytes += n as u64;
                n
            }
            Err(e) if is_no_data(&e) => 0,
            Err(e) => {
                let why = format!("{}: write: {e}", self.params.path);
                self.fail(now, why);
                0
            }
        }
    }
}

/// One I/O cycle of the companion: reconnect if due, read everything
/// available into `link` (at most 16 reads of 512 bytes), queue what is due
/// ([`Link::poll`]) and write the outbox. `now_ns` is the host monotonic
/// time the link uses, `now` the same instant for the backoff. Returns the
/// number of new vehicle states. While the port is closed the outbox is
/// discarded (stale targets must not be delivered late).
pub fn exchange(port: &mut SerialLink, link: &mut Link, now_ns: u64, now: Instant) -> u32 {
    match port.service(now) {
        PortEvent::Connected | PortEvent::Disconnected => link.reset_port(),
        PortEvent::None => {}
    }
    let mut buf = [0u8; 512];
    let mut states = 0;
    for _ in 0..16 {
        let n = port.read(now, &mut buf);
        if n == 0 {
            break;
        }
        states += link.receive(now_ns, &buf[..n]);
    }
    link.poll(now_ns);
    if port.is_connected() {
        let n = port.write(now, link.outbox());
        link.consume_outbox(n);
    } else {
        link.reset_port();
    }
    states
}
