//! A scripted UTM-30LN for the driver tests: it answers each command the
//! driver sends with the sensor's reply, queued in `pending`.

#![allow(dead_code)]

use laser::codec::{self, md_command, push_param_line, push_scan_reply};
use laser::driver::{Link, StampedScan};

/// A full-range MD scan reply with deterministic ranges.
pub fn scan_bytes(ts: u32) -> Vec<u8> {
    let values: Vec<u32> = (0..1081).map(|i| range_mm(ts, i)).collect();
    let mut out = Vec::new();
    push_scan_reply(
        &mut out,
        &md_command(false, 0, 1080, 1, 0, 0),
        *b"99",
        ts,
        &values,
        3,
    );
    out
}

/// The scripted sensor.
pub struct Sensor {
    /// Reply bytes not yet given to the driver.
    pub pending: Vec<u8>,
    /// Scans the driver published.
    pub published: u64,
    /// The sensor timer for TM1 \[ms\].
    pub t_ms: u32,
    /// Commands received, in order.
    pub commands: Vec<Vec<u8>>,
    /// Times the driver closed the port.
    pub closes: u32,
    /// When false the sensor says nothing.
    pub answering: bool,
}

impl Sensor {
    pub fn new() -> Self {
        Self {
            pending: Vec::with_capacity(1 << 16),
            published: 0,
            t_ms: 1000,
            commands: Vec::with_capacity(256),
            closes: 0,
            answering: true,
        }
    }
}

/// Appends the sensor's reply to the command line `cmd` (without its LF)
/// with the sensor timer at `t_ms`: echo, status `00`, the data lines of
/// VV, PP, II and TM1, and the blank line.
pub fn reply_to(cmd: &[u8], t_ms: u32, out: &mut Vec<u8>) {
    out.extend_from_slice(cmd);
    out.push(b'\n');
    codec::push_status(out, *b"00");
    match cmd {
        b"VV" => {
            for l in [
                "VEND:Hokuyo Automatic Co.,Ltd.",
                "PROD:SOKUIKI Sensor TOP-URG UTM-30LN",
                "FIRM:1",
                "PROT:SCIP 2.0",
                "SERI:H1",
            ] {
                push_param_line(out, l.as_bytes());
            }
        }
        b"PP" => {
            for l in [
                "MODL:UTM-30LN",
                "DMIN:23",
                "DMAX:60000",
                "ARES:1440",
                "AMIN:0",
                "AMAX:1080",
                "AFRT:540",
                "SCAN:2400",
            ] {
                push_param_line(out, l.as_bytes());
            }
        }
        b"II" => push_param_line(out, b"STAT:Sensor works well."),
        b"TM1" => codec::push_sum_line(out, &codec::encode4(t_ms)),
        _ => {}
    }
    out.push(b'\n');
}

impl Link for Sensor {
    fn send(&mut self, bytes: &[u8]) {
        let cmd = bytes.strip_suffix(b"\n").unwrap_or(bytes);
        if self.commands.len() < self.commands.capacity() {
            self.commands.push(cmd.to_vec());
        }
        if !self.answering {
            return;
        }
        reply_to(cmd, self.t_ms, &mut self.pending);
    }
    fn publish(&mut self, _scan: &StampedScan) {
        self.published += 1;
    }
    fn close(&mut self) {
        self.closes += 1;
    }
}

/// The deterministic range of step `i` in the scan stamped `ts` \[mm\]
/// (what [`scan_bytes`] encodes).
pub fn range_mm(ts: u32, i: u32) -> u32 {
    20 + (i * 7 + ts) % 30_000
}

/// A UTM-30LN on a serial line for `laser::inproc`: answers each command
/// line as [`Sensor`] does, and once `MD` is acknowledged sends a scan
/// every 25 ms, `LATENCY_NS` after its step 0, stamped with its timer
/// (`t / 1 ms + 1000`), until `QT`. Unplugged in `[unplug.0, unplug.1)`
/// (it stays powered: it streams on, unheard); `silent` stops its output.
/// No allocation after `new` while nothing falls far behind.
pub struct Hokuyo {
    out: Vec<u8>,
    values: Vec<u32>,
    /// Host time of scan 0's step 0 of the running stream.
    stream_t0_ns: Option<u64>,
    next_k: u64,
    pub unplug: (u64, u64),
    pub silent: bool,
    /// Scans sent (heard or not).
    pub scans_sent: u64,
    /// (step 0 host time, timer stamp) of the last scan sent.
    pub last_scan: (u64, u32),
}

impl Hokuyo {
    pub const PERIOD_NS: u64 = 25_000_000;
    pub const LATENCY_NS: u64 = 19_000_000;

    pub fn new() -> Self {
        Self {
            out: Vec::with_capacity(1 << 15),
            values: Vec::with_capacity(1081),
            stream_t0_ns: None,
            next_k: 0,
            unplug: (u64::MAX, u64::MAX),
            silent: false,
            scans_sent: 0,
            last_scan: (0, 0),
        }
    }

    pub fn timer_ms(t_ns: u64) -> u32 {
        (t_ns / 1_000_000) as u32 + 1000
    }
}

impl laser::inproc::Device for Hokuyo {
    fn input(&mut self, bytes: &[u8], t_ns: u64) -> &[u8] {
        self.out.clear();
        if !self.connected(t_ns) {
            return &self.out;
        }
        for cmd in bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
            reply_to(cmd, Self::timer_ms(t_ns), &mut self.out);
            if cmd == b"QT" {
                self.stream_t0_ns = None;
            } else if cmd.starts_with(b"MD") {
                self.stream_t0_ns = Some(t_ns + 1_000_000);
                self.next_k = 0;
            }
        }
        &self.out
    }

    fn poll(&mut self, t_ns: u64) -> &[u8] {
        self.out.clear();
        let Some(t0) = self.stream_t0_ns else {
            return &self.out;
        };
        let due = |k: u64| t0 + k * Self::PERIOD_NS + Self::LATENCY_NS <= t_ns;
        while due(self.next_k + 4) {
            self.next_k += 1;
        }
        while due(self.next_k) {
            let step0 = t0 + self.next_k * Self::PERIOD_NS;
            self.next_k += 1;
            let ts = Self::timer_ms(step0);
            self.scans_sent += 1;
            self.last_scan = (step0, ts);
            if self.silent || !self.connected(step0 + Self::LATENCY_NS) {
                continue;
            }
            self.values.clear();
            self.values.extend((0..1081).map(|i| range_mm(ts, i)));
            push_scan_reply(
                &mut self.out,
                &md_command(false, 0, 1080, 1, 0, 0),
                *b"99",
                ts,
                &self.values,
                3,
            );
        }
        &self.out
    }

    fn connected(&self, t_ns: u64) -> bool {
        !(self.unplug.0..self.unplug.1).contains(&t_ns)
    }
}
