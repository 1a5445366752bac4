//! The optimised SCIP decoder (issue 8: lines handled in place, checksum and
//! alphabet verified a word at a time, values decoded without per-character
//! branches) against the byte-at-a-time decoder it replaced (`old.rs`): on
//! valid, mutated and random streams in random chunks, every `feed` consumes
//! the same bytes, completes the same reply (scan, response or error kind),
//! and leaves the same counters and idle state.
//!
//! Cases: `HAPTOP_FUZZ_CASES` (default 20 000).

mod old;

use laser::codec::{self, md_command, push_param_line, push_scan_reply, Reply, ScanDecoder};
use old::{Out, RefDecoder};
use proptest::prelude::*;

fn cases() -> u32 {
    std::env::var("HAPTOP_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // splitmix64
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.next() % n
        }
    }
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.below(hi - lo + 1)
    }
}

fn random_ranges(rng: &mut Rng, n: usize, max: u32) -> Vec<u32> {
    (0..n)
        .map(|_| match rng.below(8) {
            0 => rng.below(20) as u32,
            1 => max,
            2 => 0,
            _ => 20 + rng.below(u64::from(max - 19)) as u32,
        })
        .collect()
}

/// MD/MS/GD/GS replies of any step range and cluster, 2- or 3-character.
fn scan_reply(rng: &mut Rng, full: bool) -> Vec<u8> {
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
            rng.below(3) == 0,
            start,
            (start + len - 1).min(1080),
            rng.below(4) == 0,
        )
    };
    let cluster = if rng.below(4) == 0 {
        rng.below(5) as u32
    } else {
        1
    };
    let chars = if two { 2 } else { 3 };
    let max = if two { codec::MAX_2 } else { codec::MAX_3 };
    let steps = (end - start + 1) as usize;
    let n = steps.div_ceil(cluster.max(1) as usize);
    let ranges = random_ranges(rng, n, max);
    let mut out = Vec::new();
    if gd {
        let mut echo = *b"GD000000000001";
        if two {
            echo[1] = b'S';
        }
        codec::put_digits(&mut echo[2..6], start);
        codec::put_digits(&mut echo[6..10], end);
        codec::put_digits(&mut echo[10..12], cluster);
        push_scan_reply(&mut out, &echo[..12], *b"00", ts, &ranges, chars);
    } else {
        let remaining = if rng.below(4) == 0 {
            rng.below(100) as u32
        } else {
            0
        };
        push_scan_reply(
            &mut out,
            &md_command(two, start, end, cluster, rng.below(10) as u32, remaining),
            *b"99",
            ts,
            &ranges,
            chars,
        );
    }
    out
}

fn other_reply(rng: &mut Rng) -> Vec<u8> {
    let mut out = Vec::new();
    match rng.below(9) {
        0 => out.extend_from_slice(b"QT\n00P\n\n"),
        1 => out.extend_from_slice(b"BM\n02R\n\n"),
        2 => out.extend_from_slice(b"MD0000108001000\n00P\n\n"),
        3 => out.extend_from_slice(b"MD0000108001000\n0Ee\n\n"),
        4 => out.extend_from_slice(b"QT\nE\n\n"),
        5 => {
            out.extend_from_slice(b"TM1\n00P\n");
            codec::push_sum_line(&mut out, &codec::encode4(rng.below(1 << 24) as u32));
            out.push(b'\n');
        }
        6 => {
            // A VV/II-like reply with many lines (beyond the body capacity
            // sometimes).
            out.extend_from_slice(if rng.below(2) == 0 {
                b"VV\n00P\n"
            } else {
                b"II;x\n00P\n"
            });
            for k in 0..rng.below(16) {
                let l = format!("L{k}:{}", "v".repeat(rng.below(120) as usize));
                push_param_line(&mut out, l.as_bytes());
            }
            out.push(b'\n');
        }
        7 => {
            // Lines at and beyond the line buffer's capacity.
            let len = rng.range(120, 140) as usize;
            out.extend_from_slice(b"XX\n00P\n");
            let data: Vec<u8> = (0..len - 1).map(|k| 0x30 + (k % 64) as u8).collect();
            codec::push_sum_line(&mut out, &data);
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

/// One random mutation of `b`.
fn mutate(rng: &mut Rng, b: &mut Vec<u8>) {
    if b.is_empty() {
        return;
    }
    let n = b.len() as u64;
    match rng.below(8) {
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
        5 => {
            // Two compensating substitutions in one line: a changed scan
            // the checksum cannot see (both decoders must agree on it).
            let i = rng.below(n) as usize;
            let j = (i + 1 + rng.below(10) as usize).min(b.len() - 1);
            let (x, y) = (b[i], b[j]);
            if (0x31..=0x6F).contains(&x) && (0x30..=0x6E).contains(&y) {
                b[i] = x - 1;
                b[j] = y + 1;
            }
        }
        6 => {
            // A character just outside the alphabet.
            let i = rng.below(n) as usize;
            b[i] = [0x2F, 0x70, 0x7F, 0x80, 0xAF, 0xB0, 0xEF, 0xF0, 0xFF, 0x00]
                [rng.below(10) as usize];
        }
        _ => {
            let at = rng.below(n + 1) as usize;
            let len = rng.range(1, 300) as usize;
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

fn owned(r: Reply<'_>) -> Out {
    match r {
        Reply::Scan(s) => Out::Scan(Box::new(s.clone())),
        Reply::Response(r) => Out::Response {
            echo: r.echo().to_vec(),
            status: r.status,
            lines: r.lines().map(|l| l.to_vec()).collect(),
        },
        Reply::Error(e) => Out::Error(e),
    }
}

/// Runs one case; `Err` describes the first difference.
fn run_case(seed: u64) -> Result<u32, String> {
    let mut rng = Rng(seed);
    let expect = rng.below(2) == 0;
    let mut stream = Vec::new();
    if rng.below(10) == 0 {
        stream = random_bytes(&mut rng);
    } else {
        for _ in 0..rng.range(1, 5) {
            let mut block = if rng.below(3) == 0 {
                other_reply(&mut rng)
            } else {
                let full = expect && rng.below(4) != 0;
                scan_reply(&mut rng, full)
            };
            for _ in 0..rng.below(3) {
                if rng.below(10) < 6 {
                    mutate(&mut rng, &mut block);
                }
            }
            if rng.below(8) == 0 {
                stream.extend_from_slice(b"\n\n");
            }
            stream.extend_from_slice(&block);
        }
    }
    let mut new = Box::new(ScanDecoder::new());
    let mut old = Box::new(RefDecoder::new());
    if expect {
        let md = md_command(false, 0, 1080, 1, 0, 0);
        new.expect_scan_echo(Some(&md));
        old.expect_scan_echo(Some(&md));
    }
    let chunking = rng.below(4);
    let mut rest = &stream[..];
    let mut replies = 0u32;
    while !rest.is_empty() {
        let k = match chunking {
            0 => 1,
            1 => rest.len(),
            _ => rng.range(1, 1500) as usize,
        }
        .min(rest.len());
        let mut chunk = &rest[..k];
        while !chunk.is_empty() {
            let a = new.feed(chunk);
            let b = old.feed(chunk);
            if a != b {
                return Err(format!("seed {seed:#x}: feed {a:?} != reference {b:?}"));
            }
            let (ra, rb) = (new.last_reply().map(owned), old.last_reply());
            if ra != rb {
                return Err(format!("seed {seed:#x}: reply {ra:?} != reference {rb:?}"));
            }
            replies += u32::from(a.1);
            chunk = &chunk[a.0..];
            if new.stats() != old.stats() || new.is_idle() != old.is_idle() {
                return Err(format!(
                    "seed {seed:#x}: stats {:?} idle {} != reference {:?} idle {}",
                    new.stats(),
                    new.is_idle(),
                    old.stats(),
                    old.is_idle()
                ));
            }
        }
        if rng.below(200) == 0 {
            new.reset();
            old.reset();
        }
        rest = &rest[k..];
    }
    if new.unwrapper() != old.unwrapper() {
        return Err(format!("seed {seed:#x}: unwrapper differs"));
    }
    Ok(replies)
}

#[test]
fn agrees_with_the_byte_at_a_time_decoder() {
    let n = cases();
    let total = std::cell::Cell::new(0u64);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let result = runner.run(&any::<u64>(), |seed| {
        let r = run_case(seed).map_err(TestCaseError::fail)?;
        total.set(total.get() + u64::from(r));
        Ok(())
    });
    eprintln!(
        "decoder reference: {n} cases, {} replies compared",
        total.get()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}

/// Every single-bit flip and every one-byte deletion of a full MD reply
/// and of a 2-character MS reply gives the same result in both decoders.
#[test]
fn every_flip_and_deletion_agrees() {
    let mut rng = Rng(7);
    let md = scan_reply(&mut rng, true);
    let mut ms = Vec::new();
    push_scan_reply(
        &mut ms,
        &md_command(true, 0, 1080, 1, 0, 0),
        *b"99",
        12345,
        &random_ranges(&mut rng, 1081, codec::MAX_2),
        2,
    );
    for bytes in [md, ms] {
        let run = |b: &[u8]| -> Result<(), String> {
            let mut new = Box::new(ScanDecoder::new());
            let mut old = Box::new(RefDecoder::new());
            let mut rest = b;
            while !rest.is_empty() {
                let a = new.feed(rest);
                let r = old.feed(rest);
                if a != r || new.last_reply().map(owned) != old.last_reply() {
                    return Err(format!("feed {a:?} vs {r:?}"));
                }
                rest = &rest[a.0..];
            }
            if new.stats() != old.stats() {
                return Err("stats".into());
            }
            Ok(())
        };
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[i] ^= 1 << bit;
                run(&b).unwrap_or_else(|e| panic!("flip {i}:{bit}: {e}"));
            }
            let mut b = bytes.clone();
            b.remove(i);
            run(&b).unwrap_or_else(|e| panic!("deletion {i}: {e}"));
        }
    }
}
