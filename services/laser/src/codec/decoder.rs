//! The streaming SCIP 2.0 block decoder.
//!
//! [`ScanDecoder::push`] takes byte chunks cut anywhere (the serial port gives
//! whatever it has) and hands back each complete reply once its terminating
//! LF LF has arrived: a verified [`Scan`], a [`Response`] to any other
//! command, or a typed [`DecodeError`]. It never hands back a partial scan.
//!
//! # What a scan must satisfy to be yielded
//!
//! * the echo is a well-formed `MD`/`MS`/`GD`/`GS` command with all-digit
//!   fields, `start ≤ end < MAX_STEPS`, and — when the driver has set
//!   [`ScanDecoder::expect_scan_echo`] — exactly the command it sent (only a
//!   counted command's remaining-scan digits may differ, and never upwards);
//! * the status is `99` (MD/MS) or `00` (GD/GS) with a correct checksum;
//! * the timestamp line is exactly 4 code characters and a correct checksum;
//! * the data lines carry exactly `n · chars` characters, where
//!   `n = ⌈(end − start + 1)/cluster⌉` comes from the echo: every line but
//!   the last holds exactly 64, the last the rest; every line's checksum is
//!   correct and every character lies in `0x30..=0x6F`;
//! * the reply ends right there with an empty line.
//!
//! # Why a corrupted scan cannot slip through one change at a time
//!
//! The alphabet `0x30..=0x6F` is exactly 64 characters wide, and the checksum
//! is the byte sum modulo 64. Replacing one character of a line by another
//! character of the alphabet changes the sum by a non-zero amount smaller
//! than 64 in magnitude, so the checksum catches it; replacing it by anything
//! outside the alphabet is caught by the alphabet check; a corrupted checksum
//! character no longer matches. Inserted, deleted, duplicated or truncated
//! bytes change a line's length or the line count, which the echo fixes. A
//! scan with altered content is therefore only accepted after at least two
//! compensating substitutions inside one checksummed line (for random
//! substitutions, probability ≈ 1/64 given that both land in one line and in
//! the alphabet) — never after a single bit flip, insertion, deletion,
//! duplication or truncation. The echo itself carries no checksum in SCIP;
//! matching it against the command the driver sent closes that gap.

use super::{decode, is_code_char, line_ok, param_line_ok, parse_digits, TimestampUnwrapper};
use super::{BLOCK_CHARS, MAX_STEPS};

/// Longest line the decoder accepts \[bytes, checksum included\]. Scan data
/// lines are 65; echoes with a 16-character string ~32; VV/PP/II lines ~60.
pub const MAX_LINE: usize = 128;
/// Most body lines of a non-scan reply (II has 7).
pub const MAX_BODY_LINES: usize = 12;

/// Why a reply was rejected. The whole reply is dropped; nothing of it is
/// handed back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DecodeError {
    /// A line's checksum character does not match its bytes.
    Checksum,
    /// A data line shorter than the echo implies, or the reply ended (LF LF)
    /// before all its data arrived.
    Truncated,
    /// A line of the wrong form: bad echo or timestamp, a data line longer
    /// than expected, a character outside the encoding, missing terminator.
    Malformed,
    /// A scan command answered with an error status (e.g. `0E`, `50`–`97`
    /// hardware trouble).
    UnexpectedStatus([u8; 2]),
    /// A scan echo that is not the command the driver sent.
    UnexpectedEcho,
    /// A line or a reply larger than the decoder's fixed buffers.
    Overflow,
}

/// The status of a reply: two characters in SCIP 2.0; one (`scip11`) when
/// the sensor answers in SCIP 1.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// The status characters; for SCIP 1.1 only `code[0]` is meaningful.
    pub code: [u8; 2],
    /// True when the reply used SCIP 1.1's one-character status.
    pub scip11: bool,
}

impl Status {
    /// True for the SCIP 2.0 status `s`.
    pub fn is(&self, s: &[u8; 2]) -> bool {
        !self.scip11 && &self.code == s
    }
}

/// One verified scan. Ranges are the sensor's: millimetres, values below
/// [`super::ERROR_CODE_LIMIT_MM`] are error codes ("no return").
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// First step of the scan (from the echo).
    pub first_step: u16,
    /// Last step of the scan (from the echo).
    pub last_step: u16,
    /// Cluster count of the echo (0 and 1 both mean one step per value).
    pub cluster: u8,
    /// Scan interval digit of the echo (MD/MS only).
    pub interval: u8,
    /// Remaining-scan count of the echo (MD/MS only; 0 when continuous).
    pub remaining: u8,
    /// Characters per value: 3 (MD/GD) or 2 (MS/GS).
    pub chars: u8,
    /// The sensor's 24-bit timer at step 0 \[ms\], as sent.
    pub timestamp_raw_ms: u32,
    /// The same, unwrapped across the 2^24 ms wrap \[ms\].
    pub timestamp_ms: u64,
    /// Number of valid entries in `ranges_mm`.
    pub n_ranges: usize,
    /// Ranges \[mm\]; entries past `n_ranges` are 0.
    pub ranges_mm: [u32; MAX_STEPS],
}

impl Scan {
    fn empty() -> Self {
        Self {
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

    /// The valid ranges \[mm\].
    pub fn ranges(&self) -> &[u32] {
        &self.ranges_mm[..self.n_ranges]
    }
}

/// A reply to a command other than a scan (QT, BM, TM, VV, PP, II, …), or a
/// scan command's acknowledgement (`MD…\n00P\n\n`).
#[derive(Debug, Clone, Copy)]
pub struct Response<'a> {
    echo: &'a [u8],
    /// The reply's status.
    pub status: Status,
    body: &'a [u8],
    spans: &'a [(u16, u16)],
}

impl<'a> Response<'a> {
    /// The command echo (the first line, without LF).
    pub fn echo(&self) -> &'a [u8] {
        self.echo
    }

    /// The body lines, checksum removed (for `LABEL:value;sum` lines:
    /// `LABEL:value`).
    pub fn lines(&self) -> impl Iterator<Item = &'a [u8]> + 'a {
        let body = self.body;
        self.spans
            .iter()
            .map(move |&(a, b)| &body[usize::from(a)..usize::from(b)])
    }

    /// Number of body lines.
    pub fn n_lines(&self) -> usize {
        self.spans.len()
    }

    /// The value of a `LABEL:value` body line (VV/PP/II), e.g.
    /// `param(b"AMAX") == Some(b"1080")`.
    pub fn param(&self, label: &[u8]) -> Option<&'a [u8]> {
        self.lines().find_map(|l| {
            (l.len() > label.len() && l.starts_with(label) && l[label.len()] == b':')
                .then(|| &l[label.len() + 1..])
        })
    }
}

/// One complete reply.
#[derive(Debug, Clone, Copy)]
pub enum Reply<'a> {
    /// A verified scan.
    Scan(&'a Scan),
    /// Any other complete, checksum-verified reply.
    Response(Response<'a>),
    /// A rejected reply.
    Error(DecodeError),
}

/// Counters of the decoder since construction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Bytes pushed.
    pub bytes: u64,
    /// Verified scans yielded.
    pub scans: u64,
    /// Other replies yielded.
    pub responses: u64,
    /// Rejected replies (all kinds).
    pub errors: u64,
    /// Bytes discarded while resynchronising after an error.
    pub skipped_bytes: u64,
    /// Stray empty lines between replies (ignored).
    pub stray_lfs: u64,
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
///
/// Lines are found with a word-at-a-time LF search and handled in place in
/// the caller's bytes; only a line cut by a chunk boundary is copied into the
/// line buffer. A data line's checksum and alphabet are verified in one
/// word-at-a-time pass, and its values are then decoded without per-character
/// checks.
#[derive(Debug, Clone)]
pub struct ScanDecoder {
    /// The start of a line cut by a chunk boundary (at most `MAX_LINE`
    /// bytes; more sets `line_overflow`).
    line: [u8; MAX_LINE],
    line_len: usize,
    line_overflow: bool,
    m: Machine,
}

/// Everything of the decoder but its line buffer: the reply state machine,
/// fed one complete line at a time.
#[derive(Debug, Clone)]
struct Machine {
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

impl Default for ScanDecoder {
    fn default() -> Self {
        Self::new()
    }
}

/// `0x01` in every byte of a word.
const LO: u64 = u64::from_ne_bytes([0x01; 8]);
/// `0x80` in every byte of a word.
const HI: u64 = u64::from_ne_bytes([0x80; 8]);

/// Index of the first LF in `s`, eight bytes at a time.
#[inline]
fn find_lf(s: &[u8]) -> Option<usize> {
    let mut words = s.chunks_exact(8);
    let mut at = 0;
    for w in words.by_ref() {
        let mut b = [0u8; 8];
        b.copy_from_slice(w);
        let x = u64::from_le_bytes(b) ^ (LO * u64::from(b'\n'));
        // A zero byte of x (an LF of w) sets its high bit here; only bytes
        // above a zero byte can be flagged falsely, so the lowest flag is
        // the first LF.
        let z = x.wrapping_sub(LO) & !x & HI;
        if z != 0 {
            return Some(at + (z.trailing_zeros() / 8) as usize);
        }
        at += 8;
    }
    words
        .remainder()
        .iter()
        .position(|&c| c == b'\n')
        .map(|k| at + k)
}

/// The byte sum of `data` (up to 16 MiB) and whether every byte
/// lies in the code alphabet `0x30..=0x6F`, eight bytes at a time.
#[inline]
fn sum_and_alphabet(data: &[u8]) -> (u32, bool) {
    const LOW7: u64 = u64::from_ne_bytes([0x7F; 8]);
    const EVEN: u64 = u64::from_ne_bytes([0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0]);
    let mut words = data.chunks_exact(8);
    let mut total = 0u32;
    let mut bad = 0u64;
    // Up to 32 words per round: 16-bit lanes hold at most 32 · 2 · 255.
    loop {
        let mut lanes = 0u64;
        let mut k = 0;
        for w in words.by_ref() {
            let mut b = [0u8; 8];
            b.copy_from_slice(w);
            let w = u64::from_le_bytes(b);
            lanes += (w & EVEN) + ((w >> 8) & EVEN);
            // For c < 0x80: c + 0x50 has its high bit set iff c ≥ 0x30, and
            // c + 0x10 iff c ≥ 0x70 (neither carries into the next byte).
            let c = w & LOW7;
            bad |= w | !(c + 0x50 * LO) | (c + 0x10 * LO);
            k += 1;
            if k == 32 {
                break;
            }
        }
        total += (lanes.wrapping_mul(0x0001_0001_0001_0001) >> 48) as u32;
        if k < 32 {
            break;
        }
    }
    let mut ok = bad & HI == 0;
    for &c in words.remainder() {
        total += u32::from(c);
        ok &= is_code_char(c);
    }
    (total, ok)
}

/// The SCIP checksum character of a byte sum.
#[inline]
fn checksum_of_sum(sum: u32) -> u8 {
    (sum & 0x3F) as u8 + 0x30
}

/// Decodes whole `chars`-character values (2 or 3) of `data` into `out`,
/// in order; returns (values written, characters used). Every character
/// must already be known to lie in `0x30..=0x6F`: each value is then
/// `Σ c_k 64^(n−1−k) − Σ 0x30 · 64^(n−1−k)` (the same as merging the 6-bit
/// groups, SCIP 2.0 spec §6), with no per-character branch.
#[inline]
fn decode_values(data: &[u8], chars: usize, out: &mut [u32]) -> (usize, usize) {
    let mut n = 0;
    if chars == 3 {
        const BIAS: u32 = 0x30 * 4096 + 0x30 * 64 + 0x30;
        for (v, c) in out.iter_mut().zip(data.chunks_exact(3)) {
            *v = ((u32::from(c[0]) << 12) + (u32::from(c[1]) << 6) + u32::from(c[2]))
                .wrapping_sub(BIAS);
            n += 1;
        }
    } else {
        const BIAS: u32 = 0x30 * 64 + 0x30;
        for (v, c) in out.iter_mut().zip(data.chunks_exact(2)) {
            *v = ((u32::from(c[0]) << 6) + u32::from(c[1])).wrapping_sub(BIAS);
            n += 1;
        }
    }
    (n, n * chars)
}

impl ScanDecoder {
    /// A decoder waiting for the start of a reply.
    pub fn new() -> Self {
        Self {
            line: [0; MAX_LINE],
            line_len: 0,
            line_overflow: false,
            m: Machine {
                phase: Phase::Echo,
                pending: Pending::Ack,
                kind: Kind::Other,
                echo: [0; MAX_LINE],
                echo_len: 0,
                status: Status {
                    code: [0; 2],
                    scip11: false,
                },
                scan: Scan::empty(),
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
            },
        }
    }

    /// Requires every scan reply's echo to be `cmd` (the MD/MS/GD/GS command
    /// the driver sent, without LF). For a counted MD/MS command the last two
    /// digits (remaining scans) may count down; for a continuous one (`00`)
    /// they must stay `00`. `None` accepts any well-formed scan echo.
    pub fn expect_scan_echo(&mut self, cmd: Option<&[u8]>) {
        match cmd {
            Some(c) if c.len() <= MAX_LINE => {
                self.m.expect_echo[..c.len()].copy_from_slice(c);
                self.m.expect_echo_len = c.len();
            }
            _ => self.m.expect_echo_len = 0,
        }
    }

    /// Drops any partial line or reply: the next byte starts a new reply.
    /// Keeps the statistics, the expected echo and the timestamp unwrapper.
    pub fn reset(&mut self) {
        self.m.completed = None;
        self.line_len = 0;
        self.line_overflow = false;
        self.m.phase = Phase::Echo;
    }

    /// True when no partial reply is buffered.
    pub fn is_idle(&self) -> bool {
        self.m.phase == Phase::Echo && self.line_len == 0 && !self.line_overflow
    }

    /// Counters since construction.
    pub fn stats(&self) -> DecoderStats {
        self.m.stats
    }

    /// Unwraps a timestamp of the same sensor clock the scans use (e.g. a
    /// `TM1` reading), so scans and time-sync readings share one unwrapping.
    pub fn unwrap_timestamp(&mut self, raw_ms: u32) -> u64 {
        self.m.unwrapper.unwrap(raw_ms)
    }

    /// The unwrapper shared by scans and [`ScanDecoder::unwrap_timestamp`].
    pub fn unwrapper(&self) -> &TimestampUnwrapper {
        &self.m.unwrapper
    }

    /// Feeds `bytes` (any chunking) and calls `on_reply` for every reply
    /// completed by them, in order: the scans of the paper's §4.1 scanner
    /// that feed Eq. (7)–(8), verified. Never panics, whatever the bytes;
    /// never allocates.
    pub fn push<F: FnMut(Reply<'_>)>(&mut self, bytes: &[u8], mut on_reply: F) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let (n, done) = self.feed(rest);
            rest = &rest[n..];
            if done {
                if let Some(r) = self.last_reply() {
                    on_reply(r);
                }
            }
        }
    }

    /// Feeds bytes up to and including the first LF that completes a reply.
    /// Returns how many bytes were consumed and whether a reply completed;
    /// when it did, [`ScanDecoder::last_reply`] gives it until the next
    /// call. For callers that must act on a reply before decoding on.
    pub fn feed(&mut self, bytes: &[u8]) -> (usize, bool) {
        self.m.completed = None;
        let mut pos = 0;
        while let Some(k) = find_lf(&bytes[pos..]) {
            let seg = &bytes[pos..pos + k];
            pos += k + 1;
            let done = if self.line_len == 0 && !self.line_overflow {
                // The whole line is in `bytes`: handle it in place.
                if seg.len() > MAX_LINE {
                    self.m.end_of_line(&[], true)
                } else {
                    self.m.end_of_line(seg, false)
                }
            } else {
                self.buffer(seg);
                self.m
                    .end_of_line(&self.line[..self.line_len], self.line_overflow)
            };
            self.line_len = 0;
            self.line_overflow = false;
            if let Some(p) = done {
                match p {
                    Pending::Scan => self.m.stats.scans += 1,
                    Pending::Ack => self.m.stats.responses += 1,
                    Pending::Error(_) => self.m.stats.errors += 1,
                }
                self.m.completed = Some(p);
                self.m.stats.bytes += pos as u64;
                return (pos, true);
            }
        }
        self.buffer(&bytes[pos..]);
        self.m.stats.bytes += bytes.len() as u64;
        (bytes.len(), false)
    }

    /// Appends part of a line to the line buffer; what does not fit sets
    /// the overflow flag (the line is rejected whole at its LF).
    fn buffer(&mut self, seg: &[u8]) {
        let room = MAX_LINE - self.line_len;
        if seg.len() > room {
            self.line_overflow = true;
        }
        let k = seg.len().min(room);
        self.line[self.line_len..self.line_len + k].copy_from_slice(&seg[..k]);
        self.line_len += k;
    }

    /// The reply completed by the last [`ScanDecoder::feed`], if any.
    pub fn last_reply(&self) -> Option<Reply<'_>> {
        let m = &self.m;
        Some(match m.completed? {
            Pending::Scan => Reply::Scan(&m.scan),
            Pending::Ack => Reply::Response(Response {
                echo: &m.echo[..m.echo_len],
                status: m.status,
                body: &m.body[..m.body_len],
                spans: &m.spans[..m.n_spans],
            }),
            Pending::Error(e) => Reply::Error(e),
        })
    }
}

impl Machine {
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

    /// Handles one complete line `l` (without its LF; with `overflow`, a
    /// line longer than [`MAX_LINE`] whose bytes are not kept).
    fn end_of_line(&mut self, l: &[u8], overflow: bool) -> Option<Pending> {
        let n = l.len();
        if overflow {
            return match self.phase {
                Phase::Skip => {
                    self.stats.skipped_bytes += (MAX_LINE + 1) as u64;
                    None
                }
                _ => self.fail(DecodeError::Overflow, false),
            };
        }
        let empty = n == 0;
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
                self.begin_reply(l);
                None
            }
            Phase::Status => self.status_line(l),
            Phase::Timestamp => self.timestamp_line(l),
            Phase::Data => self.data_line(l),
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
            Phase::Body => self.body_line(l),
        }
    }

    /// The echo line `l` (not empty) starts a reply.
    fn begin_reply(&mut self, l: &[u8]) {
        let n = l.len();
        self.echo[..n].copy_from_slice(l);
        self.echo_len = n;
        self.body_len = 0;
        self.n_spans = 0;
        let second = if n >= 2 { l[1] } else { 0 };
        self.kind = match (l[0], second) {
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
            (b'V', b'V') | (b'P', b'P') | (b'I', b'I') if n == 2 || l[2] == b';' => Kind::Info,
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

    fn status_line(&mut self, l: &[u8]) -> Option<Pending> {
        let n = l.len();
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
            _ => return self.fail(DecodeError::Malformed, n == 0),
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

    fn timestamp_line(&mut self, l: &[u8]) -> Option<Pending> {
        if l.len() != 5 {
            let e = if l.len() < 5 {
                DecodeError::Truncated
            } else {
                DecodeError::Malformed
            };
            return self.fail(e, l.is_empty());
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

    /// One data block line: exactly `min(left, 64)` data characters and the
    /// checksum. The checksum and the alphabet are verified first, in one
    /// pass (a wrong checksum is reported as [`DecodeError::Checksum`] even
    /// when a character is also outside the alphabet); only then are the
    /// values decoded, each completing the one a previous line began.
    fn data_line(&mut self, l: &[u8]) -> Option<Pending> {
        let n = l.len();
        let want = self.data_chars_left.min(BLOCK_CHARS) + 1;
        if n != want {
            let e = if n < want {
                DecodeError::Truncated
            } else {
                DecodeError::Malformed
            };
            return self.fail(e, n == 0);
        }
        let (data, sum) = l.split_at(n - 1);
        let (total, alphabet_ok) = sum_and_alphabet(data);
        if checksum_of_sum(total) != sum[0] {
            return self.fail(DecodeError::Checksum, false);
        }
        if !alphabet_ok {
            return self.fail(DecodeError::Malformed, false);
        }
        let chars = usize::from(self.scan.chars);
        let mut data = data;
        // Complete the value a previous line began (the alphabet of the
        // carried characters was checked on their line).
        if self.carry_len > 0 {
            let k = (chars - self.carry_len).min(data.len());
            self.carry[self.carry_len..self.carry_len + k].copy_from_slice(&data[..k]);
            self.carry_len += k;
            data = &data[k..];
            if self.carry_len == chars {
                let carry = self.carry;
                if !self.push_values(&carry[..chars], chars) {
                    return self.fail(DecodeError::Overflow, false);
                }
                self.carry_len = 0;
            }
        }
        let whole = data.len() - data.len() % chars;
        if !self.push_values(&data[..whole], chars) {
            return self.fail(DecodeError::Overflow, false);
        }
        let tail = &data[whole..];
        if !tail.is_empty() {
            // Only a value straddling the line break is left over; the
            // carry was empty (or completed) above.
            self.carry[self.carry_len..self.carry_len + tail.len()].copy_from_slice(tail);
            self.carry_len += tail.len();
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

    /// Appends the values of `data` (whole values of verified characters)
    /// to the scan; `false` when they do not fit in [`MAX_STEPS`].
    #[inline]
    fn push_values(&mut self, data: &[u8], chars: usize) -> bool {
        let at = self.scan.n_ranges;
        let Some(out) = self.scan.ranges_mm.get_mut(at..) else {
            return false;
        };
        let (written, used) = decode_values(data, chars, out);
        self.scan.n_ranges = at + written;
        used == data.len()
    }

    fn body_line(&mut self, l: &[u8]) -> Option<Pending> {
        if l.is_empty() {
            self.phase = Phase::Echo;
            return Some(Pending::Ack);
        }
        let n = l.len();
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
        self.body[a..a + len].copy_from_slice(&l[..len]);
        self.body_len += len;
        self.spans[self.n_spans] = (a as u16, (a + len) as u16);
        self.n_spans += 1;
        None
    }
}

#[cfg(test)]
mod tests {
    use super::super::*;
    use super::*;

    fn collect(dec: &mut ScanDecoder, bytes: &[u8]) -> Vec<String> {
        let mut out = Vec::new();
        dec.push(bytes, |r| {
            out.push(match r {
                Reply::Scan(s) => format!("scan {} {}", s.n_ranges, s.timestamp_ms),
                Reply::Response(r) => format!(
                    "resp {} {}{} {}",
                    String::from_utf8_lossy(r.echo()),
                    r.status.code[0] as char,
                    r.status.code[1] as char,
                    r.n_lines()
                ),
                Reply::Error(e) => format!("err {e:?}"),
            })
        });
        out
    }

    fn scan_bytes(ts: u32, values: &[u32]) -> Vec<u8> {
        let mut v = Vec::new();
        push_scan_reply(
            &mut v,
            &md_command(false, 0, (values.len() - 1) as u32, 1, 0, 0),
            *b"99",
            ts,
            values,
            3,
        );
        v
    }

    /// The word-at-a-time helpers agree with the plain byte loops: every
    /// byte value at every position of a word, lengths 0 to 300, and lines
    /// of one value repeated (the largest lane sums).
    #[test]
    fn word_at_a_time_helpers_match_the_byte_loops() {
        let plain_sum = |d: &[u8]| d.iter().map(|&c| u32::from(c)).sum::<u32>();
        let plain_ok = |d: &[u8]| d.iter().all(|&c| is_code_char(c));
        let mut x = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for len in 0..=300usize {
            for _ in 0..8 {
                let mut d: Vec<u8> = (0..len).map(|_| 0x30 + (next() % 64) as u8).collect();
                if next() % 2 == 0 && len > 0 {
                    let i = (next() % len as u64) as usize;
                    d[i] = (next() % 256) as u8;
                }
                assert_eq!(sum_and_alphabet(&d), (plain_sum(&d), plain_ok(&d)), "{d:?}");
                assert_eq!(find_lf(&d), d.iter().position(|&c| c == b'\n'), "{d:?}");
            }
        }
        for c in 0..=255u8 {
            for len in [1usize, 7, 8, 9, 16, 17, 64, 65, 256, 300] {
                for at in [0, len / 2, len - 1] {
                    let mut d = vec![b'0'; len];
                    d[at] = c;
                    assert_eq!(
                        sum_and_alphabet(&d),
                        (plain_sum(&d), plain_ok(&d)),
                        "{c} at {at}/{len}"
                    );
                    assert_eq!(find_lf(&d), d.iter().position(|&b| b == b'\n'));
                    // Two LFs: the first one is found.
                    if at + 1 < len {
                        d[at + 1] = b'\n';
                        assert_eq!(find_lf(&d), d.iter().position(|&b| b == b'\n'));
                    }
                }
                let d = vec![c; len];
                assert_eq!(sum_and_alphabet(&d), (plain_sum(&d), plain_ok(&d)));
            }
        }
        // Value decoding: every 2-character value and a sweep of 3-character
        // ones, against `decode`.
        let mut out = [0u32; 4];
        for v in 0..=MAX_2 {
            let e = encode2(v);
            assert_eq!(decode_values(&e, 2, &mut out), (1, 2));
            assert_eq!(out[0], v);
        }
        for v in (0..=MAX_3).step_by(7).chain([MAX_3]) {
            let e = encode3(v);
            let two = [e[0], e[1], e[2], e[0], e[1], e[2], b'0'];
            assert_eq!(decode_values(&two, 3, &mut out), (2, 6));
            assert_eq!((out[0], out[1]), (v, decode(&e).unwrap()));
        }
        // No room: nothing is written past the buffer.
        assert_eq!(decode_values(b"000000", 3, &mut out[..1]), (1, 3));
    }

    #[test]
    fn decodes_a_scan_fed_one_byte_at_a_time() {
        let values: Vec<u32> = (0..1081).map(|i| (i * 37) % 60000).collect();
        let bytes = scan_bytes(4242, &values);
        let mut dec = ScanDecoder::new();
        let mut got = None;
        for b in &bytes {
            dec.push(std::slice::from_ref(b), |r| {
                if let Reply::Scan(s) = r {
                    got = Some(s.clone());
                }
            });
        }
        let s = got.expect("one scan");
        assert_eq!(s.ranges(), &values[..]);
        assert_eq!(s.timestamp_raw_ms, 4242);
        assert_eq!((s.first_step, s.last_step), (0, 1080));
        assert!(dec.is_idle());
    }

    #[test]
    fn info_reply_params_and_scip11_status() {
        let mut bytes = b"PP\n00P\n".to_vec();
        for l in ["MODL:UTM-30LN", "DMIN:23", "AMAX:1080"] {
            push_param_line(&mut bytes, l.as_bytes());
        }
        bytes.push(b'\n');
        let mut dec = ScanDecoder::new();
        let mut amax = None;
        dec.push(&bytes, |r| {
            if let Reply::Response(r) = r {
                amax = r.param(b"AMAX").map(|v| v.to_vec());
                assert!(r.status.is(b"00"));
            }
        });
        assert_eq!(amax.as_deref(), Some(&b"1080"[..]));
        assert_eq!(collect(&mut dec, b"QT\nE\n\n"), vec!["resp QT E  0"]);
        assert_eq!(collect(&mut dec, b"QT\n0Ee\n\n"), vec!["resp QT 0E 0"]);
    }

    #[test]
    fn rejects_and_resynchronises() {
        let values: Vec<u32> = (0..1081).collect();
        let good = scan_bytes(7, &values);
        // Checksum: corrupt one data line's checksum character.
        let mut bad = good.clone();
        let pos = 16 + 4 + 6 + 64; // checksum of data line 0
        bad[pos] = if bad[pos] == b'0' { b'1' } else { b'0' };
        let mut dec = ScanDecoder::new();
        let mut stream = bad.clone();
        stream.extend_from_slice(&good);
        assert_eq!(
            collect(&mut dec, &stream),
            vec!["err Checksum".to_string(), "scan 1081 7".into()]
        );
        // Truncated: the reply ends early.
        let mut cut = good[..good.len() - 100].to_vec();
        cut.extend_from_slice(b"\n\n");
        let r = collect(&mut dec, &cut);
        assert_eq!(r.len(), 1);
        assert!(r[0].starts_with("err"), "{r:?}");
        // An MD with an error status.
        assert_eq!(
            collect(&mut dec, b"MD0000108001000\n0Ee\n\n"),
            vec!["err UnexpectedStatus([48, 69])"]
        );
        // Echo mismatch once the driver set the command it sent.
        dec.expect_scan_echo(Some(b"MD0000108001000"));
        let other = scan_bytes(9, &values[..100]);
        assert_eq!(collect(&mut dec, &other), vec!["err UnexpectedEcho"]);
        assert_eq!(collect(&mut dec, &good), vec!["scan 1081 7"]);
        // Garbage without LF overflows the line buffer, then resyncs.
        let mut g = vec![0xAAu8; 500];
        g.extend_from_slice(b"\n\n");
        g.extend_from_slice(&good);
        assert_eq!(
            collect(&mut dec, &g),
            vec!["err Overflow".to_string(), "scan 1081 7".into()]
        );
    }
}
