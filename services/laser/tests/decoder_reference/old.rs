//! The SCIP 2.0 decoder as it was before issue 8 (byte-at-a-time line
//! buffering, per-character decoding), kept as the reference the optimised
//! [`laser::codec::ScanDecoder`] is checked against (`tests/decoder_reference/main.rs`).

#![allow(dead_code)]

use laser::codec::{
    decode, is_code_char, line_ok, param_line_ok, parse_digits, DecodeError, DecoderStats, Scan,
    Status, TimestampUnwrapper, BLOCK_CHARS, MAX_STEPS,
};

/// Longest line the decoder accepts [bytes, checksum included].
pub const MAX_LINE: usize = 128;
/// Most body lines of a non-scan reply.
pub const MAX_BODY_LINES: usize = 12;

/// One reply, owned.
#[derive(Debug, Clone, PartialEq)]
pub enum Out {
    Scan(Box<Scan>),
    Response {
        echo: Vec<u8>,
        status: Status,
        lines: Vec<Vec<u8>>,
    },
    Error(DecodeError),
}

fn empty_scan() -> Scan {
    Scan {
        first_step: 0,
        last_step: 0,
        cluster: 1,
        interval: 0,
        remaining: 0,
        chars: 3,
        timestamp_raw_ms: 0,
        timestamp_ms: 0,
        n_ranges: 0,
        ranges_mm: [0; MAX_STEPS],
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// MD/MS (`continuous = true`) or GD/GS scan command, `chars` per value.
    Scan { continuous: bool, chars: u8 },
    /// VV, PP, II: `LABEL:value;sum` body lines.
    Info,
    /// Anything else: plain checksummed body lines.
    Other,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Echo,
    Status,
    Timestamp,
    Data,
    /// Expecting the terminating empty line; then yield `pending`.
    End,
    Body,
    /// Discarding until the end of the current reply (an empty line).
    Skip,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    Scan,
    Ack,
    Error(DecodeError),
}

/// The streaming SCIP 2.0 reply decoder. Fixed buffers only: after
/// construction it never allocates.
#[derive(Debug, Clone)]
pub struct RefDecoder {
    line: [u8; MAX_LINE],
    line_len: usize,
    line_overflow: bool,
    phase: Phase,
    pending: Pending,
    kind: Kind,
    echo: [u8; MAX_LINE],
    echo_len: usize,
    status: Status,
    scan: Scan,
    expected_values: usize,
    data_chars_left: usize,
    carry: [u8; 3],
    carry_len: usize,
    body: [u8; MAX_BODY_LINES * MAX_LINE],
    body_len: usize,
    spans: [(u16, u16); MAX_BODY_LINES],
    n_spans: usize,
    expect_echo: [u8; MAX_LINE],
    expect_echo_len: usize,
    unwrapper: TimestampUnwrapper,
    completed: Option<Pending>,
    stats: DecoderStats,
}

impl Default for RefDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl RefDecoder {
    /// A decoder waiting for the start of a reply.
    pub fn new() -> Self {
        Self {
            line: [0; MAX_LINE],
            line_len: 0,
            line_overflow: false,
            phase: Phase::Echo,
            pending: Pending::Ack,
            kind: Kind::Other,
            echo: [0; MAX_LINE],
            echo_len: 0,
            status: Status {
                code: [0; 2],
                scip11: false,
            },
            scan: empty_scan(),
            expected_values: 0,
            data_chars_left: 0,
            carry: [0; 3],
            carry_len: 0,
            body: [0; MAX_BODY_LINES * MAX_LINE],
            body_len: 0,
            spans: [(0, 0); MAX_BODY_LINES],
            n_spans: 0,
            expect_echo: [0; MAX_LINE],
            expect_echo_len: 0,
            unwrapper: TimestampUnwrapper::new(),
            completed: None,
            stats: DecoderStats::default(),
        }
    }

    /// Requires every scan reply's echo to be `cmd` (the MD/MS/GD/GS command
    /// the driver sent, without LF). For a counted MD/MS command the last two
    /// digits (remaining scans) may count down; for a continuous one (`00`)
    /// they must stay `00`. `None` accepts any well-formed scan echo.
    pub fn expect_scan_echo(&mut self, cmd: Option<&[u8]>) {
        match cmd {
            Some(c) if c.len() <= MAX_LINE => {
                self.expect_echo[..c.len()].copy_from_slice(c);
                self.expect_echo_len = c.len();
            }
            _ => self.expect_echo_len = 0,
        }
    }

    /// Drops any partial line or reply: the next byte starts a new reply.
    /// Keeps the statistics, the expected echo and the timestamp unwrapper.
    pub fn reset(&mut self) {
        self.completed = None;
        self.line_len = 0;
        self.line_overflow = false;
        self.phase = Phase::Echo;
    }

    /// True when no partial reply is buffered.
    pub fn is_idle(&self) -> bool {
        self.phase == Phase::Echo && self.line_len == 0 && !self.line_overflow
    }

    /// Counters since construction.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Unwraps a timestamp of the same sensor clock the scans use (e.g. a
    /// `TM1` reading), so scans and time-sync readings share one unwrapping.
    pub fn unwrap_timestamp(&mut self, raw_ms: u32) -> u64 {
        self.unwrapper.unwrap(raw_ms)
    }

    /// The unwrapper shared by scans and [`ScanDecoder::unwrap_timestamp`].
    pub fn unwrapper(&self) -> &TimestampUnwrapper {
        &self.unwrapper
    }

    /// Feeds bytes up to and including the first LF that completes a reply.
    /// Returns how many bytes were consumed and whether a reply completed;
    /// when it did, [`ScanDecoder::last_reply`] gives it until the next
    /// call. For callers that must act on a reply before decoding on.
    pub fn feed(&mut self, bytes: &[u8]) -> (usize, bool) {
        self.completed = None;
        for (i, &b) in bytes.iter().enumerate() {
            self.stats.bytes += 1;
            if b != b'\n' {
                if self.line_len < MAX_LINE {
                    self.line[self.line_len] = b;
                    self.line_len += 1;
                } else {
                    self.line_overflow = true;
                }
                continue;
            }
            let done = self.end_of_line();
            self.line_len = 0;
            self.line_overflow = false;
            if let Some(p) = done {
                match p {
                    Pending::Scan => self.stats.scans += 1,
                    Pending::Ack => self.stats.responses += 1,
                    Pending::Error(_) => self.stats.errors += 1,
                }
                self.completed = Some(p);
                return (i + 1, true);
            }
        }
        (bytes.len(), false)
    }

    /// The reply completed by the last `feed`, owned.
    pub fn last_reply(&self) -> Option<Out> {
        Some(match self.completed? {
            Pending::Scan => Out::Scan(Box::new(self.scan.clone())),
            Pending::Ack => Out::Response {
                echo: self.echo[..self.echo_len].to_vec(),
                status: self.status,
                lines: self.spans[..self.n_spans]
                    .iter()
                    .map(|&(a, b)| self.body[usize::from(a)..usize::from(b)].to_vec())
                    .collect(),
            },
            Pending::Error(e) => Out::Error(e),
        })
    }

    /// Rejects the current reply: skip to its end, then report `e`.
    fn fail(&mut self, e: DecodeError, line_was_empty: bool) -> Option<Pending> {
        if line_was_empty {
            // The empty line already ended this reply.
            self.phase = Phase::Echo;
        } else {
            self.phase = Phase::Skip;
        }
        Some(Pending::Error(e))
    }

    /// Handles one complete line (in `self.line[..self.line_len]`).
    fn end_of_line(&mut self) -> Option<Pending> {
        let n = self.line_len;
        let empty = n == 0 && !self.line_overflow;
        if self.line_overflow {
            return match self.phase {
                Phase::Skip => {
                    self.stats.skipped_bytes += (MAX_LINE + 1) as u64;
                    None
                }
                _ => self.fail(DecodeError::Overflow, false),
            };
        }
        match self.phase {
            Phase::Skip => {
                self.stats.skipped_bytes += n as u64 + 1;
                if empty {
                    self.phase = Phase::Echo;
                }
                None
            }
            Phase::Echo => {
                if empty {
                    self.stats.stray_lfs += 1;
                    return None;
                }
                self.begin_reply();
                None
            }
            Phase::Status => self.status_line(empty),
            Phase::Timestamp => self.timestamp_line(empty),
            Phase::Data => self.data_line(empty),
            Phase::End => {
                if empty {
                    self.phase = Phase::Echo;
                    if self.pending == Pending::Scan {
                        self.scan.timestamp_ms = self.unwrapper.unwrap(self.scan.timestamp_raw_ms);
                    }
                    Some(self.pending)
                } else {
                    let e = match self.pending {
                        Pending::Error(e) => e,
                        _ => DecodeError::Malformed,
                    };
                    self.fail(e, false)
                }
            }
            Phase::Body => self.body_line(empty),
        }
    }

    fn begin_reply(&mut self) {
        let n = self.line_len;
        self.echo[..n].copy_from_slice(&self.line[..n]);
        self.echo_len = n;
        self.body_len = 0;
        self.n_spans = 0;
        let second = if n >= 2 { self.line[1] } else { 0 };
        self.kind = match (self.line[0], second) {
            (b'M', b'D') => Kind::Scan {
                continuous: true,
                chars: 3,
            },
            (b'M', b'S') => Kind::Scan {
                continuous: true,
                chars: 2,
            },
            (b'G', b'D') => Kind::Scan {
                continuous: false,
                chars: 3,
            },
            (b'G', b'S') => Kind::Scan {
                continuous: false,
                chars: 2,
            },
            (b'V', b'V') | (b'P', b'P') | (b'I', b'I') if n == 2 || self.line[2] == b';' => {
                Kind::Info
            }
            _ => Kind::Other,
        };
        self.phase = Phase::Status;
    }

    /// Parses the scan parameters of the echo into `self.scan`; `false` when
    /// malformed.
    fn parse_scan_echo(&mut self, continuous: bool, chars: u8) -> bool {
        let e = &self.echo[..self.echo_len];
        let fixed = if continuous { 15 } else { 12 };
        if e.len() < fixed || (e.len() > fixed && e[fixed] != b';') {
            return false;
        }
        let (Some(start), Some(end), Some(cluster)) = (
            parse_digits(&e[2..6]),
            parse_digits(&e[6..10]),
            parse_digits(&e[10..12]),
        ) else {
            return false;
        };
        let (interval, remaining) = if continuous {
            match (parse_digits(&e[12..13]), parse_digits(&e[13..15])) {
                (Some(i), Some(r)) => (i, r),
                _ => return false,
            }
        } else {
            (0, 0)
        };
        if start > end || end as usize >= MAX_STEPS {
            return false;
        }
        let c = cluster.max(1) as usize;
        let steps = (end - start + 1) as usize;
        self.expected_values = steps.div_ceil(c);
        self.scan.first_step = start as u16;
        self.scan.last_step = end as u16;
        self.scan.cluster = cluster as u8;
        self.scan.interval = interval as u8;
        self.scan.remaining = remaining as u8;
        self.scan.chars = chars;
        true
    }

    /// True when the scan echo is the one the driver expects.
    fn echo_expected(&self, continuous: bool) -> bool {
        let k = self.expect_echo_len;
        if k == 0 {
            return true;
        }
        let got = &self.echo[..self.echo_len];
        let want = &self.expect_echo[..k];
        if got.len() != want.len() {
            return false;
        }
        if !continuous || k < 15 {
            return got == want;
        }
        // MD/MS: everything but the remaining-scan digits must match; those
        // count down from the requested number (and stay 00 when continuous).
        let (Some(r_got), Some(r_want)) = (parse_digits(&got[13..15]), parse_digits(&want[13..15]))
        else {
            return false;
        };
        got[..13] == want[..13]
            && got[15..] == want[15..]
            && (if r_want == 0 {
                r_got == 0
            } else {
                r_got < r_want
            })
    }

    fn status_line(&mut self, empty: bool) -> Option<Pending> {
        let n = self.line_len;
        let l = &self.line[..n];
        let status = match n {
            1 => Status {
                code: [l[0], b' '],
                scip11: true,
            },
            3 if line_ok(l) => Status {
                code: [l[0], l[1]],
                scip11: false,
            },
            3 => return self.fail(DecodeError::Checksum, false),
            _ => return self.fail(DecodeError::Malformed, empty),
        };
        self.status = status;
        match self.kind {
            Kind::Scan { continuous, chars } => {
                if status.scip11 || !self.parse_scan_echo(continuous, chars) {
                    return self.fail(DecodeError::Malformed, false);
                }
                if !self.echo_expected(continuous) {
                    return self.fail(DecodeError::UnexpectedEcho, false);
                }
                let data_status = if continuous { b"99" } else { b"00" };
                if status.is(data_status) {
                    self.phase = Phase::Timestamp;
                } else if continuous && status.is(b"00") {
                    // MD/MS acknowledgement: echo, 00P, LF.
                    self.pending = Pending::Ack;
                    self.phase = Phase::End;
                } else {
                    self.pending = Pending::Error(DecodeError::UnexpectedStatus(status.code));
                    self.phase = Phase::End;
                }
                None
            }
            Kind::Info | Kind::Other => {
                self.pending = Pending::Ack;
                self.phase = Phase::Body;
                None
            }
        }
    }

    fn timestamp_line(&mut self, empty: bool) -> Option<Pending> {
        let l = &self.line[..self.line_len];
        if l.len() != 5 {
            let e = if l.len() < 5 {
                DecodeError::Truncated
            } else {
                DecodeError::Malformed
            };
            return self.fail(e, empty);
        }
        if !line_ok(l) {
            return self.fail(DecodeError::Checksum, false);
        }
        let Some(ts) = decode(&l[..4]) else {
            return self.fail(DecodeError::Malformed, false);
        };
        self.scan.timestamp_raw_ms = ts;
        self.scan.n_ranges = 0;
        self.carry_len = 0;
        self.data_chars_left = self.expected_values * usize::from(self.scan.chars);
        self.phase = if self.data_chars_left == 0 {
            self.pending = Pending::Scan;
            Phase::End
        } else {
            Phase::Data
        };
        None
    }

    fn data_line(&mut self, empty: bool) -> Option<Pending> {
        let n = self.line_len;
        let want = self.data_chars_left.min(BLOCK_CHARS) + 1;
        if n != want {
            let e = if n < want {
                DecodeError::Truncated
            } else {
                DecodeError::Malformed
            };
            return self.fail(e, empty);
        }
        if !line_ok(&self.line[..n]) {
            return self.fail(DecodeError::Checksum, false);
        }
        let chars = usize::from(self.scan.chars);
        for i in 0..n - 1 {
            let c = self.line[i];
            if !is_code_char(c) {
                return self.fail(DecodeError::Malformed, false);
            }
            self.carry[self.carry_len] = c;
            self.carry_len += 1;
            if self.carry_len == chars {
                // The alphabet was checked above, so decode cannot fail here;
                // keep the guard anyway.
                let Some(v) = decode(&self.carry[..chars]) else {
                    return self.fail(DecodeError::Malformed, false);
                };
                if self.scan.n_ranges >= MAX_STEPS {
                    return self.fail(DecodeError::Overflow, false);
                }
                self.scan.ranges_mm[self.scan.n_ranges] = v;
                self.scan.n_ranges += 1;
                self.carry_len = 0;
            }
        }
        self.data_chars_left -= n - 1;
        if self.data_chars_left == 0 {
            if self.scan.n_ranges != self.expected_values || self.carry_len != 0 {
                return self.fail(DecodeError::Malformed, false);
            }
            self.scan.ranges_mm[self.scan.n_ranges..].fill(0);
            self.pending = Pending::Scan;
            self.phase = Phase::End;
        }
        None
    }

    fn body_line(&mut self, empty: bool) -> Option<Pending> {
        if empty {
            self.phase = Phase::Echo;
            return Some(Pending::Ack);
        }
        let n = self.line_len;
        let l = &self.line[..n];
        // Every accepted form keeps a prefix of the line: the whole line
        // (SCIP 1.1, no checksum), `LABEL:value` (without `;sum`), or the
        // line without its checksum character.
        let len = if self.status.scip11 {
            n
        } else if self.kind == Kind::Info {
            match param_line_ok(l) {
                Some(c) => c.len(),
                None => return self.fail(DecodeError::Checksum, false),
            }
        } else if line_ok(l) {
            n - 1
        } else {
            return self.fail(DecodeError::Checksum, false);
        };
        if self.n_spans >= MAX_BODY_LINES || self.body_len + len > self.body.len() {
            return self.fail(DecodeError::Overflow, false);
        }
        let a = self.body_len;
        self.body[a..a + len].copy_from_slice(&self.line[..len]);
        self.body_len += len;
        self.spans[self.n_spans] = (a as u16, (a + len) as u16);
        self.n_spans += 1;
        None
    }
}
