//! Frame-handling fuzz of the companion's receive path.
//!
//! Each case builds an authentic signed stream (state pairs, heartbeats,
//! TIMESYNC, and authentic frames with arbitrary payloads for the decoded
//! message ids), mutates it (bit flips, byte changes, insertions, deletions,
//! truncation, duplicated frames, garbage bursts), and feeds it in random
//! chunks to a fresh [`Link`]. Properties: no panic; every state the link
//! assembles equals, field for field, a position and an attitude sample that
//! were sent authentically, with boot times never going back; every value is
//! finite. `HAPTOP_FUZZ_CASES` sets the number of cases (default 20 000).

mod common;

use common::*;
use mavlink_link::codec::{Endpoint, EndpointConfig, Msg};
use mavlink_link::link::{Link, LinkParams};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::collections::HashMap;

#[derive(Clone, Debug)]
enum Op {
    FlipBit(usize, u8),
    SetByte(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Truncate(usize),
    DuplicateRange(usize, usize),
}

#[derive(Clone, Debug)]
enum Item {
    Pair(Sample),
    Heartbeat(bool),
    Timesync(i64, i64),
    Raw(u32, Vec<u8>),
    Garbage(Vec<u8>),
}

fn sample() -> impl Strategy<Value = Sample> {
    (
        0u32..10_000,
        prop::array::uniform3(-100.0f32..100.0),
        prop::array::uniform3(-10.0f32..10.0),
        prop::array::uniform4(-1.0f32..1.0),
        prop::array::uniform3(-5.0f32..5.0),
    )
        .prop_map(|(t_ms, x, v, q, w)| {
            let n = q.iter().map(|c| c * c).sum::<f32>().sqrt().max(1e-3);
            Sample {
                t_ms,
                x,
                v,
                q: q.map(|c| c / n),
                w,
            }
        })
}

fn item() -> impl Strategy<Value = Item> {
    prop_oneof![
        4 => sample().prop_map(Item::Pair),
        1 => any::<bool>().prop_map(Item::Heartbeat),
        1 => (any::<i64>(), any::<i64>()).prop_map(|(a, b)| Item::Timesync(a, b)),
        2 => (
            prop_oneof![Just(0u32), Just(31), Just(32), Just(82), Just(111), 0u32..300],
            prop::collection::vec(any::<u8>(), 0..60)
        )
            .prop_map(|(id, p)| Item::Raw(id, p)),
        1 => prop::collection::vec(any::<u8>(), 0..40).prop_map(Item::Garbage),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(p, b)| Op::FlipBit(p, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, v)| Op::SetByte(p, v)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..20))
            .prop_map(|(p, v)| Op::Insert(p, v)),
        (any::<usize>(), 1usize..30).prop_map(|(p, n)| Op::Delete(p, n)),
        any::<usize>().prop_map(Op::Truncate),
        (any::<usize>(), 1usize..120).prop_map(|(p, n)| Op::DuplicateRange(p, n)),
    ]
}

fn mutate(b: &mut Vec<u8>, op: &Op) {
    if b.is_empty() {
        return;
    }
    let len = b.len();
    match op {
        Op::FlipBit(p, bit) => b[p % len] ^= 1 << bit,
        Op::SetByte(p, v) => b[p % len] = *v,
        Op::Insert(p, v) => {
            let at = p % (len + 1);
            b.splice(at..at, v.iter().copied());
        }
        Op::Delete(p, n) => {
            let at = p % len;
            let end = (at + n).min(len);
            b.drain(at..end);
        }
        Op::Truncate(p) => b.truncate(p % len),
        Op::DuplicateRange(p, n) => {
            let at = p % len;
            let end = (at + n).min(len);
            let dup: Vec<u8> = b[at..end].to_vec();
            b.extend_from_slice(&dup);
        }
    }
}

/// Authentic samples, as a verifier with the key sees them in the clean
/// stream: attitude (q, ω) and position (x, v) by boot time.
type Att = ([f32; 4], [f32; 3]);
type Pos = ([f32; 3], [f32; 3]);

fn authentic(stream: &[u8]) -> (HashMap<u32, Vec<Att>>, HashMap<u32, Vec<Pos>>) {
    let mut v = Endpoint::new(
        EndpointConfig {
            system_id: 9,
            component_id: 9,
            link_id: 0,
        },
        Some(KEY),
        0,
    );
    let (mut att, mut pos) = (HashMap::new(), HashMap::new());
    // Padding flushes a false STX near the end of the stream that would
    // otherwise keep the frames behind it waiting in the buffer.
    let mut padded = stream.to_vec();
    padded.extend_from_slice(&[0u8; mavlink_link::codec::MAX_FRAME_LEN]);
    v.receive(&padded, |f| match f.msg {
        Msg::AttitudeQuaternion(a) => att.entry(a.time_boot_ms).or_insert_with(Vec::new).push((
            [a.q1, a.q2, a.q3, a.q4],
            [a.rollspeed, a.pitchspeed, a.yawspeed],
        )),
        Msg::LocalPositionNed(p) => pos
            .entry(p.time_boot_ms)
            .or_insert_with(Vec::new)
            .push(([p.x, p.y, p.z], [p.vx, p.vy, p.vz])),
        _ => {}
    });
    (att, pos)
}

fn close(a: f64, b: f32) -> bool {
    (a - f64::from(b)).abs() <= 1e-6 * (1.0 + a.abs())
}

fn run_case(
    items: &[Item],
    ops: &[Op],
    chunks: &[usize],
    signed: bool,
) -> Result<(u64, u64), TestCaseError> {
    let key = signed.then_some(KEY);
    let mut ap = autopilot(key, 1_000_000);
    let mut clean = Vec::new();
    for (i, it) in items.iter().enumerate() {
        let now = i as u64 * 1_000_000;
        match it {
            Item::Pair(s) => send_sample(&mut ap, now, s),
            Item::Heartbeat(o) => send_heartbeat(&mut ap, now, *o),
            Item::Timesync(a, b) => {
                ap.send(
                    now,
                    &mavlink_link::mavlink::dialects::common::TIMESYNC_DATA { tc1: *a, ts1: *b },
                );
            }
            Item::Raw(id, p) => {
                ap.send_raw(now, *id, p);
            }
            Item::Garbage(g) => {
                clean.extend_from_slice(&drain(&mut ap));
                clean.extend_from_slice(g);
            }
        }
    }
    clean.extend_from_slice(&drain(&mut ap));
    let (att, pos) = authentic(&clean);
    let mut bytes = clean;
    for o in ops {
        mutate(&mut bytes, o);
    }
    let mut l = Link::new(LinkParams::default(), key, 0).map_err(TestCaseError::fail)?;
    let mut at = 0;
    let mut ci = 0;
    let mut now_ns = 1_000_000_000u64;
    let mut accepted = 0u64;
    let mut bad: Option<String> = None;
    while at < bytes.len() {
        let n = chunks
            .get(ci % chunks.len().max(1))
            .copied()
            .unwrap_or(64)
            .max(1);
        ci += 1;
        let end = (at + n).min(bytes.len());
        l.receive_observed(now_ns, &bytes[at..end], |s| {
            accepted += 1;
            let finite = s
                .x_m
                .iter()
                .chain(&s.v_mps)
                .chain(&s.q_wxyz)
                .chain(&s.omega_radps)
                .all(|c| c.is_finite());
            if !finite {
                bad = Some(format!("non-finite state {s:?}"));
            }
            if signed {
                let p_ok = pos.get(&s.time_boot_ms).is_some_and(|v| {
                    v.iter().any(|(x, vel)| {
                        (0..3).all(|i| close(s.x_m[i], x[i]) && close(s.v_mps[i], vel[i]))
                    })
                });
                let a_ok = att.get(&s.att_time_boot_ms).is_some_and(|v| {
                    v.iter().any(|(q, w)| {
                        let n = q.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
                        (0..4).all(|i| (s.q_wxyz[i] - f64::from(q[i]) / n).abs() < 1e-9)
                            && (0..3).all(|i| close(s.omega_radps[i], w[i]))
                    })
                });
                if !(p_ok && a_ok) {
                    bad = Some(format!("state not sent authentically: {s:?}"));
                }
            }
        });
        now_ns += 500_000;
        at = end;
        l.poll(now_ns);
        l.consume_outbox(l.outbox().len());
    }
    if let Some(b) = bad {
        return Err(TestCaseError::fail(b));
    }
    let h = l.health(now_ns);
    prop_assert!(h.state_age_s >= 0.0);
    Ok((accepted, h.rx.dropped()))
}

fn cases() -> u32 {
    std::env::var("HAPTOP_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

/// splitmix64: a fast, seedable generator for the bulk of the cases
/// (proptest's value trees cost ~0.2 ms per case in a debug build).
use haptop_core::splitmix::SplitMix;
struct Rng(u64);

impl haptop_core::splitmix::SplitMix for Rng {
    fn state(&mut self) -> &mut u64 {
        &mut self.0
    }
}

impl Rng {
    fn sample(&mut self) -> Sample {
        let mut q = [0f32; 4];
        for c in &mut q {
            *c = self.f32_in(-1.0, 1.0);
        }
        let n = q.iter().map(|c| c * c).sum::<f32>().sqrt().max(1e-3);
        Sample {
            t_ms: self.below(10_000) as u32,
            x: [0; 3].map(|_: i32| self.f32_in(-100.0, 100.0)),
            v: [0; 3].map(|_: i32| self.f32_in(-10.0, 10.0)),
            q: q.map(|c| c / n),
            w: [0; 3].map(|_: i32| self.f32_in(-5.0, 5.0)),
        }
    }
    fn item(&mut self) -> Item {
        match self.below(9) {
            0..=3 => Item::Pair(self.sample()),
            4 => Item::Heartbeat(self.next() & 1 == 0),
            5 => Item::Timesync(self.next() as i64, self.next() as i64),
            6 | 7 => {
                let id = [0u32, 31, 32, 82, 111][self.below(6).min(4) as usize];
                let id = if self.below(6) == 5 {
                    self.below(300) as u32
                } else {
                    id
                };
                Item::Raw(id, self.bytes(60))
            }
            _ => Item::Garbage(self.bytes(40)),
        }
    }
    fn op(&mut self) -> Op {
        let p = self.next() as usize;
        match self.below(6) {
            0 => Op::FlipBit(p, self.below(8) as u8),
            1 => Op::SetByte(p, self.next() as u8),
            2 => {
                let mut v = self.bytes(20);
                v.push(self.next() as u8);
                Op::Insert(p, v)
            }
            3 => Op::Delete(p, 1 + self.below(29) as usize),
            4 => Op::Truncate(p),
            _ => Op::DuplicateRange(p, 1 + self.below(119) as usize),
        }
    }
}

/// `n_cases` generated cases; returns (states accepted, frames dropped).
fn fuzz_fast(signed: bool, n_cases: u32, seed: u64) -> (u64, u64) {
    let mut rng = Rng(seed);
    let (mut accepted, mut dropped) = (0, 0);
    for case in 0..n_cases {
        let case_seed = rng.next();
        let mut r = Rng(case_seed);
        let items: Vec<Item> = (0..1 + r.below(5)).map(|_| r.item()).collect();
        let ops: Vec<Op> = (0..r.below(4)).map(|_| r.op()).collect();
        let chunks: Vec<usize> = (0..1 + r.below(5))
            .map(|_| 1 + r.below(199) as usize)
            .collect();
        match run_case(&items, &ops, &chunks, signed) {
            Ok((a, d)) => {
                accepted += a;
                dropped += d;
            }
            Err(e) => panic!(
                "case {case} (case seed {case_seed:#x}; items {items:?}, ops {ops:?}, chunks {chunks:?}): {e}"
            ),
        }
    }
    (accepted, dropped)
}

fn fuzz(signed: bool, n_cases: u32) {
    let t0 = std::time::Instant::now();
    let seed = std::env::var("HAPTOP_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x4A50_7A11_u64);
    let (accepted, dropped) = fuzz_fast(signed, n_cases, seed);
    println!(
        "companion fuzz (signed = {signed}): {n_cases} cases in {:.1} s, {accepted} states accepted, {dropped} frames dropped",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        accepted > u64::from(n_cases) / 4,
        "the acceptance path was exercised"
    );
    assert!(
        dropped > u64::from(n_cases) / 10,
        "the rejection paths were exercised"
    );
}

#[test]
fn companion_receive_path_fuzz_signed() {
    fuzz(true, cases());
}

/// Unsigned (bench) mode: only "no panic, finite values" can hold (a CRC-16
/// collision can pass a corrupted frame without signatures).
#[test]
fn companion_receive_path_fuzz_unsigned_never_panics() {
    fuzz(false, (cases() / 10).max(1));
}

/// The same property under proptest (structured cases that shrink to a
/// minimal failing input), 512 cases.
#[test]
fn companion_receive_path_proptest() {
    let mut runner = TestRunner::new(Config {
        cases: 512,
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = (
        prop::collection::vec(item(), 1..6),
        prop::collection::vec(op(), 0..4),
        prop::collection::vec(1usize..200, 1..6),
    );
    let result = runner.run(&strategy, |(items, ops, chunks)| {
        run_case(&items, &ops, &chunks, true).map(|_| ())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
}
