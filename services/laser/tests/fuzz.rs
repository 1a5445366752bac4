//! Decoder robustness: arbitrary bytes and mutated valid reply streams never
//! make the decoder panic, and every scan it yields is exactly one that was
//! encoded — a corrupted block is always rejected.
//!
//! Cases: `HAPTOP_FUZZ_CASES` (default 20 000; the 10^6 with
//! `HAPTOP_FUZZ_CASES=1000000 cargo test --release -p laser --test fuzz`).
//!
//! Each case builds a stream of 1–4 replies (scan replies mixed with QT, BM,
//! TM1 and PP replies) and applies at most one mutation to each reply: a
//! bit flip, a deleted byte, an inserted byte, a duplicated byte range, a
//! truncation, or a spliced garbage burst; one case in ten is random bytes
//! only. The stream is then fed in random chunks.
//!
//! Why the property must hold exactly (see `codec::decoder`): within one
//! reply a single change is always caught — a substitution inside a
//! checksummed line changes its mod-64 sum (the code alphabet is exactly 64
//! wide) or leaves the alphabet; insertions, deletions, duplications and
//! truncations change a line length or the line count fixed by the echo;
//! and the echo (not checksummed by SCIP) must be the command the driver
//! sent. Only two compensating substitutions in one line could pass, which
//! this fuzz deliberately does not generate (its probability is stated in
//! the decoder's docs); so a single failure here is a real bug.

use laser::codec::{self, md_command, push_param_line, push_scan_reply, Reply, ScanDecoder};
use proptest::prelude::*;

fn cases() -> u32 {
    std::env::var("HAPTOP_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

use haptop_core::splitmix::SplitMix;
struct Rng(u64);

impl haptop_core::splitmix::SplitMix for Rng {
    fn state(&mut self) -> &mut u64 {
        &mut self.0
    }
}

/// What an encoded scan was.
#[derive(Debug, Clone, PartialEq)]
struct Encoded {
    ts: u32,
    first: u16,
    last: u16,
    cluster: u8,
    chars: u8,
    ranges: Vec<u32>,
}

fn random_ranges(rng: &mut Rng, n: usize, max: u32) -> Vec<u32> {
    (0..n)
        .map(|_| match rng.below(8) {
            0 => rng.below(20) as u32,
            1 => max,
            _ => 20 + rng.below(u64::from(max - 19)) as u32,
        })
        .collect()
}

/// A scan reply. With `full`, the driver's own continuous full-range MD.
fn scan_reply(rng: &mut Rng, full: bool) -> (Vec<u8>, Encoded) {
    let ts = rng.below(1 << 24) as u32;
    let (two, start, end, gd) = if full {
        (false, 0, 1080, false)
    } else {
        let start = rng.below(1081) as u32;
        let len = if rng.below(4) == 0 {
            1 + rng.below(1081)
        } else {
            1 + rng.below(200)
        } as u32;
        (
            rng.below(4) == 0,
            start,
            (start + len - 1).min(1080),
            rng.below(4) == 0,
        )
    };
    let chars = if two { 2 } else { 3 };
    let max = if two { codec::MAX_2 } else { codec::MAX_3 };
    let n = (end - start + 1) as usize;
    let ranges = random_ranges(rng, n, max);
    let mut out = Vec::new();
    if gd {
        // GS for the 2-character encoding: 2-character data behind a GD
        // echo is a reply no sensor sends, and one flipped echo digit can
        // make it consistent (the echo has no checksum), e.g. end 0577 →
        // 0567 turns 30 2-character values into 20 3-character ones.
        let mut echo = *b"GD000000000001";
        if two {
            echo[1] = b'S';
        }
        codec::put_digits(&mut echo[2..6], start);
        codec::put_digits(&mut echo[6..10], end);
        push_scan_reply(&mut out, &echo[..12], *b"00", ts, &ranges, chars);
    } else {
        push_scan_reply(
            &mut out,
            &md_command(two, start, end, 1, 0, 0),
            *b"99",
            ts,
            &ranges,
            chars,
        );
    }
    let e = Encoded {
        ts,
        first: start as u16,
        last: end as u16,
        cluster: 1,
        chars: chars as u8,
        ranges,
    };
    (out, e)
}

fn other_reply(rng: &mut Rng) -> Vec<u8> {
    let mut out = Vec::new();
    match rng.below(5) {
        0 => out.extend_from_slice(b"QT\n00P\n\n"),
        1 => out.extend_from_slice(b"BM\n02R\n\n"),
        2 => out.extend_from_slice(b"MD0000108001000\n00P\n\n"),
        3 => {
            out.extend_from_slice(b"TM1\n00P\n");
            codec::push_sum_line(&mut out, &codec::encode4(rng.below(1 << 24) as u32));
            out.push(b'\n');
        }
        _ => {
            out.extend_from_slice(b"PP\n00P\n");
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
                push_param_line(&mut out, l.as_bytes());
            }
            out.push(b'\n');
        }
    }
    out
}

/// One random mutation of `b` (never a no-op on a non-empty block).
fn mutate(rng: &mut Rng, b: &mut Vec<u8>) {
    if b.is_empty() {
        return;
    }
    let n = b.len() as u64;
    match rng.below(6) {
        0 => {
            let i = rng.below(n) as usize;
            b[i] ^= 1 << rng.below(8);
        }
        1 => {
            b.remove(rng.below(n) as usize);
        }
        2 => {
            let i = rng.below(n + 1) as usize;
            let c = match rng.below(3) {
                0 => b'\n',
                1 => 0x30 + rng.below(64) as u8,
                _ => rng.below(256) as u8,
            };
            b.insert(i, c);
        }
        3 => {
            let i = rng.below(n) as usize;
            let len = rng.range(1, (n - i as u64).min(200)) as usize;
            let dup: Vec<u8> = b[i..i + len].to_vec();
            let at = rng.below(b.len() as u64 + 1) as usize;
            b.splice(at..at, dup);
        }
        4 => {
            let i = rng.below(n) as usize;
            b.truncate(i);
        }
        _ => {
            let at = rng.below(n + 1) as usize;
            let len = rng.range(1, 64) as usize;
            let g: Vec<u8> = (0..len).map(|_| rng.below(256) as u8).collect();
            b.splice(at..at, g);
        }
    }
}

fn random_bytes(rng: &mut Rng) -> Vec<u8> {
    let len = rng.below(3000) as usize;
    (0..len)
        .map(|_| match rng.below(10) {
            0 | 1 => b'\n',
            2..=6 => 0x30 + rng.below(64) as u8,
            _ => rng.below(256) as u8,
        })
        .collect()
}

/// Runs one case; `Err` describes a violation.
fn run_case(seed: u64) -> Result<(u32, u32), String> {
    let mut rng = Rng(seed);
    // Mode A: the driver's configuration (expected echo, full scans).
    let expect = rng.below(2) == 0;
    let mut stream = Vec::new();
    let mut encoded = Vec::new();
    let mut mutated_blocks = 0u32;
    if rng.below(10) == 0 {
        stream = random_bytes(&mut rng);
    } else {
        for _ in 0..rng.range(1, 4) {
            let mut block = if rng.below(3) == 0 {
                other_reply(&mut rng)
            } else {
                let (b, e) = scan_reply(&mut rng, expect);
                encoded.push(e);
                b
            };
            if rng.below(10) < 7 {
                mutate(&mut rng, &mut block);
                mutated_blocks += 1;
            }
            stream.extend_from_slice(&block);
        }
    }
    let mut dec = ScanDecoder::new();
    if expect {
        dec.expect_scan_echo(Some(&md_command(false, 0, 1080, 1, 0, 0)));
    }
    let mut violations = Vec::new();
    let mut yielded = 0u32;
    let mut rest = &stream[..];
    while !rest.is_empty() {
        let k = (rng.range(1, 1500) as usize).min(rest.len());
        dec.push(&rest[..k], |r| {
            if let Reply::Scan(s) = r {
                yielded += 1;
                let got = Encoded {
                    ts: s.timestamp_raw_ms,
                    first: s.first_step,
                    last: s.last_step,
                    cluster: s.cluster,
                    chars: s.chars,
                    ranges: s.ranges().to_vec(),
                };
                // With the expected echo set (the driver's way) every field
                // must match. Without it, the echo's cluster, interval and
                // remaining digits are unverifiable by SCIP (no checksum) and
                // carry no data: only the data and step range are compared.
                let matches = if expect {
                    s.interval == 0 && s.remaining == 0 && encoded.contains(&got)
                } else {
                    encoded.iter().any(|e| {
                        e.ts == got.ts && e.first == got.first && e.last == got.last && e.chars == got.chars && e.ranges == got.ranges
                    })
                };
                if !matches {
                    violations.push(format!(
                        "yielded a scan that was never encoded: ts {} steps {}..{} cluster {} interval {} remaining {} n {}",
                        got.ts, got.first, got.last, got.cluster, s.interval, s.remaining, got.ranges.len()
                    ));
                }
            }
        });
        rest = &rest[k..];
    }
    match violations.first() {
        Some(v) => Err(format!("seed {seed:#x}: {v}")),
        None => Ok((yielded, mutated_blocks)),
    }
}

#[test]
fn never_panics_and_never_yields_a_scan_that_was_not_encoded() {
    let n = cases();
    let t0 = std::time::Instant::now();
    let total_scans = std::cell::Cell::new(0u64);
    let total_mutations = std::cell::Cell::new(0u64);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let result = runner.run(&any::<u64>(), |seed| {
        let (s, m) = run_case(seed).map_err(TestCaseError::fail)?;
        total_scans.set(total_scans.get() + u64::from(s));
        total_mutations.set(total_mutations.get() + u64::from(m));
        Ok(())
    });
    eprintln!(
        "fuzz: {n} cases, {} mutated replies, {} scans yielded (all encoded), {:.2} s",
        total_mutations.get(),
        total_scans.get(),
        t0.elapsed().as_secs_f64()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
    assert!(
        total_scans.get() > u64::from(n) / 4,
        "the fuzz must exercise valid scans too"
    );
}

#[test]
fn every_single_mutation_of_a_full_scan_is_rejected_or_harmless() {
    // Exhaustive over positions for bit flips of one full MD reply: not one
    // of the 8 × ~3400 flips may yield an altered scan.
    let mut rng = Rng(42);
    let (bytes, enc) = scan_reply(&mut rng, true);
    let md = md_command(false, 0, 1080, 1, 0, 0);
    let mut accepted = 0;
    for i in 0..bytes.len() {
        for bit in 0..8 {
            let mut b = bytes.clone();
            b[i] ^= 1 << bit;
            let mut dec = ScanDecoder::new();
            dec.expect_scan_echo(Some(&md));
            dec.push(&b, |r| {
                if let Reply::Scan(s) = r {
                    assert!(
                        s.ranges() == &enc.ranges[..] && s.timestamp_raw_ms == enc.ts,
                        "flip {i}:{bit} passed"
                    );
                    accepted += 1;
                }
            });
        }
    }
    assert_eq!(accepted, 0, "every flip of a scan reply is detected");
}
