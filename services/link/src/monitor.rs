//! Link health: heartbeats, NTP-style clock sync, loss, jitter and setpoint
//! latency — the pure state machine behind `LinkState`. Time comes in as
//! arguments (tests drive it with a fake clock); no I/O, no allocation after
//! [`LinkMonitor::new`].
//!
//! **Heartbeats and clock sync.** Each side sends a heartbeat every
//! [`HEARTBEAT_PERIOD_NS`] (50 Hz) carrying (header) its send time t3, and
//! (body) the echo of the peer's newest heartbeat — its session id and send
//! time t1 — and how long it held it, t3 − t2. On receipt at t4 (local):
//!
//! - RTT = (t4 − t1) − (t3 − t2)
//! - offset = ((t2 − t1) + (t3 − t4)) / 2 = peer clock − local clock
//!
//! ([`ntp`]). The offset used is that of the smallest-RTT exchange in the
//! last [`SYNC_WINDOW_NS`] (2 s): its error is at most half its RTT (path
//! asymmetry), and the min filter rejects exchanges delayed by queueing or
//! retransmission. "Synced" = at least one valid exchange in the window.
//!
//! **Peer sessions.** Every message carries the sender's random session id.
//! A heartbeat of a NEW peer session (a restarted peer) is adopted only if it
//! echoes one of this side's own heartbeats sent within [`MAX_RTT_NS`]: that
//! proves it was sent just now, so a replayed old heartbeat can neither
//! reset the sync nor pass for a live peer. Adopting a new session clears
//! the offset filter (a new session may be a rebooted host with another
//! clock).
//!
//! **Peer fresh** (`peer_ok`): a valid heartbeat of the current peer session
//! — or a data message the guards accepted — within
//! [`max_age::link::PEER_NS`] (100 ms = 5 heartbeat periods). Counting
//! accepted data too keeps a 10 % lossy link from flagging a live peer lost
//! (four or five heartbeats lost in a row happen every few minutes at 10 %
//! loss; with the 1 kHz setpoint or the 200 Hz feedback stream counted,
//! never).
//!
//! **Loss** per stream (kind) from link-sequence gaps within a session;
//! `loss_ratio` over the last second in ten 100 ms buckets. **Jitter**: the
//! RFC 3550 estimator J += (|D| − J)/16 over every message of the current
//! peer session in arrival order, D the change of transit time (arrival in
//! the local clock − send time in the peer's clock; the offset cancels).
//! **Setpoint latency** (vehicle side): one-way, ground production →
//! vehicle publication through the offset, p50/p99 over the last second
//! from a fixed ring.

use crate::guard::MAPPED_FUTURE_TOLERANCE_NS;
use crate::wire::{Header, Heartbeat, Kind};
use ipc_types::{fault, max_age, LinkState};

/// Heartbeat period of each side \[ns\] (50 Hz).
pub const HEARTBEAT_PERIOD_NS: u64 = 20_000_000;
/// Window of the min-RTT offset filter \[ns\].
pub const SYNC_WINDOW_NS: u64 = 2_000_000_000;
/// A heartbeat exchange with a longer RTT (or an echo of a heartbeat sent
/// longer ago) is not used \[ns\].
pub const MAX_RTT_NS: u64 = 1_000_000_000;
/// Sequence gaps larger than this are a reset, not loss (count).
pub const MAX_SEQ_GAP: u64 = 100_000;
/// Window of `loss_ratio` and of the latency percentiles \[ns\].
pub const STATS_WINDOW_NS: u64 = 1_000_000_000;

const SYNC_SLOTS: usize = 128; // ≥ 2 s of 50 Hz heartbeats
const LOSS_BUCKETS: usize = 10;
const LOSS_BUCKET_NS: u64 = STATS_WINDOW_NS / LOSS_BUCKETS as u64;
const LATENCY_SLOTS: usize = 2048; // ≥ 1 s of 1 kHz setpoints

/// RTT and offset (peer − local) of one exchange: t1 our send (local
/// clock), t2 peer receive (peer clock), t3 peer send (peer clock), t4 our
/// receive (local clock). `None` when the stamps are inconsistent (t4 < t1,
/// t3 < t2, or the peer's hold longer than the round trip).
pub fn ntp(t1: u64, t2: u64, t3: u64, t4: u64) -> Option<(u64, i64)> {
    let round = t4.checked_sub(t1)?;
    let hold = t3.checked_sub(t2)?;
    let rtt = round.checked_sub(hold)?;
    let offset = ((t2 as i128 - t1 as i128) + (t3 as i128 - t4 as i128)).div_euclid(2);
    let offset = i64::try_from(offset).ok()?;
    Some((rtt, offset))
}

/// A peer-clock time in the local clock, with `offset` = peer − local
/// (saturating at 0 and `u64::MAX`).
#[inline]
pub fn to_local(t_peer_ns: u64, offset_ns: i64) -> u64 {
    let v = t_peer_ns as i128 - offset_ns as i128;
    v.clamp(0, u64::MAX as i128) as u64
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct SyncSample {
    t_ns: u64,
    rtt_ns: u64,
    offset_ns: i64,
}

/// The min-RTT offset filter of one peer session.
#[derive(Debug, Clone)]
pub struct ClockSync {
    peer_session: u64,
    samples: [SyncSample; SYNC_SLOTS],
    next: usize,
    len: usize,
    last_rtt_ns: u64,
}

impl Default for ClockSync {
    fn default() -> Self {
        Self {
            peer_session: 0,
            samples: [SyncSample::default(); SYNC_SLOTS],
            next: 0,
            len: 0,
            last_rtt_ns: 0,
        }
    }
}

impl ClockSync {
    /// Forgets every sample; the filter now belongs to `peer_session`.
    pub fn reset(&mut self, peer_session: u64) {
        self.peer_session = peer_session;
        self.next = 0;
        self.len = 0;
        self.last_rtt_ns = 0;
    }

    /// The peer session the samples belong to (0 = none).
    pub fn peer_session(&self) -> u64 {
        self.peer_session
    }

    /// Adds one exchange made at local time `t_ns`.
    pub fn add(&mut self, t_ns: u64, rtt_ns: u64, offset_ns: i64) {
        self.samples[self.next] = SyncSample {
            t_ns,
            rtt_ns,
            offset_ns,
        };
        self.next = (self.next + 1) % SYNC_SLOTS;
        self.len = (self.len + 1).min(SYNC_SLOTS);
        self.last_rtt_ns = rtt_ns;
    }

    fn best(&self, now_ns: u64) -> Option<SyncSample> {
        self.samples[..self.len]
            .iter()
            .filter(|s| now_ns.saturating_sub(s.t_ns) <= SYNC_WINDOW_NS)
            .min_by_key(|s| s.rtt_ns)
            .copied()
    }

    /// (offset, RTT) of the smallest-RTT exchange within the window.
    pub fn estimate(&self, now_ns: u64) -> Option<(i64, u64)> {
        self.best(now_ns).map(|s| (s.offset_ns, s.rtt_ns))
    }

    /// RTT of the newest exchange \[ns\] (0 = none).
    pub fn last_rtt_ns(&self) -> u64 {
        self.last_rtt_ns
    }
}

/// Sequence numbers behind the newest one whose late arrival is recognised
/// (a reorder across the ground's lanes, a QUIC retransmission): the width
/// of [`StreamSeq::seen`].
pub const REORDER_WINDOW: u64 = 64;

#[derive(Debug, Clone, Copy, Default)]
struct StreamSeq {
    session: u64,
    last_seq: u64,
    /// Bit `d` set: `last_seq − d` arrived, or was never counted as lost
    /// (a gap beyond `MAX_SEQ_GAP`); bit 0 is `last_seq` itself.
    seen: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct LossBucket {
    id: u64,
    rx: u64,
    lost: u64,
}

/// What [`LinkMonitor::on_heartbeat`] made of a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatOutcome {
    /// From the current peer session, newer than the last one.
    Valid,
    /// From a new peer session, with a fresh echo: adopted, filter reset.
    NewSession,
    /// From a new peer session without a fresh echo of ours: remembered
    /// (to be echoed) but not trusted yet.
    Unproven,
    /// An old link sequence number of the current session (replayed or
    /// reordered).
    Replay,
}

/// The link-health state machine of one side (see the module doc).
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    side: u8,
    session: u64,
    /// The peer heartbeat to echo next: (session, send_ns peer clock, rx_ns local).
    echo: Option<(u64, u64, u64)>,
    sync: ClockSync,
    last_hb_seq: u64,
    last_valid_rx_ns: u64,
    streams: [StreamSeq; Kind::COUNT],
    rx_msgs: u64,
    lost_msgs: u64,
    buckets: [LossBucket; LOSS_BUCKETS],
    jitter_ns: f64,
    last_transit: Option<(u64, i128)>,
    rejected_replay: u64,
    rejected_stale: u64,
    rejected_malformed: u64,
    setpoints: u64,
    latency: [(u64, u64); LATENCY_SLOTS],
    latency_next: usize,
    latency_len: usize,
    scratch: [u64; LATENCY_SLOTS],
    hb_seq: u64,
}

impl LinkMonitor {
    /// A monitor for `side` (`LinkState::GROUND` / `VEHICLE`) of a process
    /// whose session id is `session`.
    pub fn new(side: u8, session: u64) -> Self {
        Self {
            side,
            session,
            echo: None,
            sync: ClockSync::default(),
            last_hb_seq: 0,
            last_valid_rx_ns: 0,
            streams: [StreamSeq::default(); Kind::COUNT],
            rx_msgs: 0,
            lost_msgs: 0,
            buckets: [LossBucket::default(); LOSS_BUCKETS],
            jitter_ns: 0.0,
            last_transit: None,
            rejected_replay: 0,
            rejected_stale: 0,
            rejected_malformed: 0,
            setpoints: 0,
            latency: [(0, 0); LATENCY_SLOTS],
            latency_next: 0,
            latency_len: 0,
            scratch: [0; LATENCY_SLOTS],
            hb_seq: 0,
        }
    }

    /// This process's session id.
    pub fn session(&self) -> u64 {
        self.session
    }

    /// The heartbeat to send at `now_ns`: its header (next heartbeat link
    /// sequence number, send time `now_ns`) and body (echo of the newest
    /// peer heartbeat and how long it was held).
    pub fn next_heartbeat(&mut self, now_ns: u64) -> (Header, Heartbeat) {
        self.hb_seq += 1;
        let h = Header {
            kind: Kind::Heartbeat,
            session: self.session,
            seq: self.hb_seq,
            send_ns: now_ns,
        };
        let hb = match self.echo {
            Some((s, t, rx)) => Heartbeat {
                echo_session: s,
                echo_send_ns: t,
                hold_ns: now_ns.saturating_sub(rx),
            },
            None => Heartbeat::default(),
        };
        (h, hb)
    }

    fn bucket(&mut self, now_ns: u64) -> &mut LossBucket {
        let id = now_ns / LOSS_BUCKET_NS;
        let b = &mut self.buckets[(id % LOSS_BUCKETS as u64) as usize];
        if b.id != id {
            *b = LossBucket { id, rx: 0, lost: 0 };
        }
        b
    }

    /// Accounts one message from the peer whose header decoded, received at
    /// `rx_ns`: count, sequence gaps of its stream (loss) and, for the
    /// current peer session, jitter. Call it for every such message, before
    /// the guards judge it.
    ///
    /// A gap counts its messages as lost; one of them arriving later, within
    /// [`REORDER_WINDOW`] of the newest, takes its loss back (it did
    /// arrive: reordered, e.g. across the ground's lanes), from the total
    /// and from the current second's ratio. A duplicate changes nothing.
    /// The guards still refuse the late message as out of order.
    pub fn on_rx(&mut self, h: &Header, rx_ns: u64) {
        self.rx_msgs += 1;
        let mut lost = 0;
        let mut found = 0;
        let st = &mut self.streams[h.kind.index()];
        if st.session != h.session {
            *st = StreamSeq {
                session: h.session,
                last_seq: h.seq,
                seen: 1,
            };
        } else if h.seq > st.last_seq {
            let gap = h.seq - st.last_seq - 1;
            let shift = gap + 1;
            let shifted = if shift >= REORDER_WINDOW {
                0
            } else {
                st.seen << shift
            };
            if gap <= MAX_SEQ_GAP {
                lost = gap;
                st.seen = shifted | 1;
            } else {
                // a reset, not loss: nothing in the gap may be taken back
                st.seen = u64::MAX;
            }
            st.last_seq = h.seq;
        } else {
            let d = st.last_seq - h.seq;
            if d < REORDER_WINDOW && st.seen & (1 << d) == 0 {
                st.seen |= 1 << d;
                found = 1;
            }
        }
        self.lost_msgs = (self.lost_msgs + lost).saturating_sub(found);
        let b = self.bucket(rx_ns);
        b.rx += 1;
        b.lost = (b.lost + lost).saturating_sub(found);
        if h.session == self.sync.peer_session() {
            let transit = rx_ns as i128 - h.send_ns as i128;
            if let Some((s, prev)) = self.last_transit {
                if s == h.session {
                    let d = (transit - prev).unsigned_abs() as f64;
                    self.jitter_ns += (d - self.jitter_ns) / 16.0;
                }
            }
            self.last_transit = Some((h.session, transit));
        }
    }

    /// Judges a peer heartbeat received at `rx_ns` (after [`on_rx`](Self::on_rx)).
    ///
    /// The heartbeat echoed next is the newest of the current peer session;
    /// one of another session only while no peer session is adopted (a new
    /// peer proves itself by echoing OUR heartbeats, so it never needs ours
    /// to echo it first; a replayed old heartbeat cannot displace the live
    /// peer's echo).
    pub fn on_heartbeat(&mut self, h: &Header, hb: &Heartbeat, rx_ns: u64) -> HeartbeatOutcome {
        let current = h.session == self.sync.peer_session();
        if current && h.seq <= self.last_hb_seq {
            self.rejected_replay += 1;
            return HeartbeatOutcome::Replay;
        }
        // an exchange: it echoes one of OUR heartbeats, sent not long ago
        let sample = if hb.echo_session == self.session
            && hb.echo_send_ns != 0
            && rx_ns.saturating_sub(hb.echo_send_ns) <= MAX_RTT_NS
        {
            ntp(
                hb.echo_send_ns,
                h.send_ns.saturating_sub(hb.hold_ns),
                h.send_ns,
                rx_ns,
            )
            .filter(|(rtt, _)| *rtt <= MAX_RTT_NS && hb.hold_ns <= MAX_RTT_NS)
        } else {
            None
        };
        let outcome = if current {
            HeartbeatOutcome::Valid
        } else if sample.is_some() {
            self.sync.reset(h.session);
            self.last_transit = None;
            HeartbeatOutcome::NewSession
        } else {
            if self.sync.peer_session() == 0 {
                self.echo = Some((h.session, h.send_ns, rx_ns));
            }
            return HeartbeatOutcome::Unproven;
        };
        self.echo = Some((h.session, h.send_ns, rx_ns));
        self.last_hb_seq = h.seq;
        if let Some((rtt, off)) = sample {
            self.sync.add(rx_ns, rtt, off);
        }
        self.last_valid_rx_ns = self.last_valid_rx_ns.max(rx_ns);
        outcome
    }

    /// The offset (peer − local) \[ns\] to map times of the peer session
    /// `session` at `now_ns`; `None` when that session is not the synced
    /// one or no exchange is in the window.
    pub fn offset_for(&self, session: u64, now_ns: u64) -> Option<i64> {
        if session != 0 && session == self.sync.peer_session() {
            self.sync.estimate(now_ns).map(|(o, _)| o)
        } else {
            None
        }
    }

    /// Whether the clocks are synced at `now_ns`.
    pub fn synced(&self, now_ns: u64) -> bool {
        self.sync.peer_session() != 0 && self.sync.estimate(now_ns).is_some()
    }

    /// Whether the peer is fresh at `now_ns`: its newest valid heartbeat
    /// or accepted data message arrived at most
    /// [`max_age::link::PEER_NS`] ago (see the module doc). The arrival
    /// stamps come from the transport's threads, so one may be a little
    /// after `now_ns`: up to [`MAPPED_FUTURE_TOLERANCE_NS`].
    pub fn peer_ok(&self, now_ns: u64) -> bool {
        self.last_valid_rx_ns != 0
            && self.last_valid_rx_ns <= now_ns.saturating_add(MAPPED_FUTURE_TOLERANCE_NS)
            && now_ns.saturating_sub(self.last_valid_rx_ns) <= max_age::link::PEER_NS
    }

    /// The fault bits of this link end at `now_ns`: `fault::LINK_STALE`
    /// while the peer is not fresh ([`peer_ok`](Self::peer_ok)), else 0.
    pub fn faults(&self, now_ns: u64) -> u32 {
        if self.peer_ok(now_ns) {
            0
        } else {
            fault::LINK_STALE
        }
    }

    /// How long the peer has been silent at `now_ns` \[ns\]: since its last
    /// valid heartbeat or accepted message; 0 before the first (a peer
    /// never heard is not one that went silent).
    pub fn silent_for(&self, now_ns: u64) -> u64 {
        if self.last_valid_rx_ns == 0 {
            0
        } else {
            now_ns.saturating_sub(self.last_valid_rx_ns)
        }
    }

    /// A data message the guards accepted, received at `rx_ns`: proves the
    /// peer alive.
    pub fn on_accepted(&mut self, rx_ns: u64) {
        self.last_valid_rx_ns = self.last_valid_rx_ns.max(rx_ns);
    }

    /// Counts a message refused as replayed or out of order.
    pub fn count_replay(&mut self) {
        self.rejected_replay += 1;
    }
    /// Counts a message refused as too old, from the future, or unsynced.
    pub fn count_stale(&mut self) {
        self.rejected_stale += 1;
    }
    /// Counts a message refused as malformed or implausible.
    pub fn count_malformed(&mut self) {
        self.rejected_malformed += 1;
    }
    /// Counts one setpoint forwarded.
    pub fn count_setpoint(&mut self) {
        self.setpoints += 1;
    }

    /// Records the one-way latency of a setpoint published at `now_ns`.
    pub fn record_latency(&mut self, now_ns: u64, latency_ns: u64) {
        self.latency[self.latency_next] = (now_ns, latency_ns);
        self.latency_next = (self.latency_next + 1) % LATENCY_SLOTS;
        self.latency_len = (self.latency_len + 1).min(LATENCY_SLOTS);
    }

    /// (p50, p99) of the latencies recorded in the last second \[ns\]
    /// ((0, 0) when none). No allocation.
    pub fn latency_percentiles(&mut self, now_ns: u64) -> (u64, u64) {
        let mut n = 0;
        for &(t, l) in &self.latency[..self.latency_len] {
            if now_ns.saturating_sub(t) <= STATS_WINDOW_NS && t <= now_ns {
                self.scratch[n] = l;
                n += 1;
            }
        }
        if n == 0 {
            return (0, 0);
        }
        let v = &mut self.scratch[..n];
        let rank = |p: f64| (((p / 100.0) * n as f64).ceil() as usize).clamp(1, n) - 1;
        let (i50, i99) = (rank(50.0), rank(99.0));
        let p99 = *v.select_nth_unstable(i99).1;
        // after the first selection, [..i99] holds the smaller values
        let p50 = if i50 < i99 {
            *v[..i99].select_nth_unstable(i50).1
        } else {
            p99
        };
        (p50, p99)
    }

    /// Loss over the last second, lost / (lost + received) \[1\].
    pub fn loss_ratio(&self, now_ns: u64) -> f64 {
        let id = now_ns / LOSS_BUCKET_NS;
        let (mut rx, mut lost) = (0u64, 0u64);
        for b in &self.buckets {
            if b.id <= id && id - b.id < LOSS_BUCKETS as u64 && (b.rx | b.lost) != 0 {
                rx += b.rx;
                lost += b.lost;
            }
        }
        if rx + lost == 0 {
            0.0
        } else {
            lost as f64 / (rx + lost) as f64
        }
    }

    /// Counters: (received, lost, rejected replay, rejected stale,
    /// rejected malformed, setpoints).
    pub fn counters(&self) -> (u64, u64, u64, u64, u64, u64) {
        (
            self.rx_msgs,
            self.lost_msgs,
            self.rejected_replay,
            self.rejected_stale,
            self.rejected_malformed,
            self.setpoints,
        )
    }

    /// Fills every field of `out` except `t_ns`/`seq` (the publisher stamps
    /// those). No allocation.
    pub fn fill(&mut self, now_ns: u64, out: &mut LinkState) {
        let est = if self.sync.peer_session() != 0 {
            self.sync.estimate(now_ns)
        } else {
            None
        };
        let (p50, p99) = self.latency_percentiles(now_ns);
        out.side = self.side;
        out.peer_ok = self.peer_ok(now_ns) as u8;
        out.synced = est.is_some() as u8;
        out._pad = [0; 5];
        out.last_rx_ns = self.last_valid_rx_ns;
        out.rtt_ns = self.sync.last_rtt_ns();
        out.rtt_min_ns = est.map(|(_, r)| r).unwrap_or(0);
        out.clock_offset_ns = est.map(|(o, _)| o).unwrap_or(0);
        out.jitter_ns = self.jitter_ns as u64;
        out.rx_msgs = self.rx_msgs;
        out.lost_msgs = self.lost_msgs;
        out.loss_ratio = self.loss_ratio(now_ns);
        out.rejected_replay = self.rejected_replay;
        out.rejected_stale = self.rejected_stale;
        out.rejected_malformed = self.rejected_malformed;
        out.setpoints = self.setpoints;
        out.setpoint_latency_p50_ns = p50;
        out.setpoint_latency_p99_ns = p99;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::max_age::link::PEER_NS;

    const MS: u64 = 1_000_000;

    /// Two monitors exchanging heartbeats over a fake network: the peer's
    /// clock runs `offset` ahead, each direction takes its own delay.
    struct Pair {
        a: LinkMonitor,
        b: LinkMonitor,
        offset: i64,
    }

    impl Pair {
        fn new(offset: i64) -> Self {
            Pair {
                a: LinkMonitor::new(LinkState::VEHICLE, 0xA),
                b: LinkMonitor::new(LinkState::GROUND, 0xB),
                offset,
            }
        }
        fn b_clock(&self, t_a: u64) -> u64 {
            (t_a as i64 + self.offset) as u64
        }
        /// a sends at `t` (a's clock), b receives `d` later.
        fn a_to_b(&mut self, t: u64, d: u64) -> HeartbeatOutcome {
            let (h, hb) = self.a.next_heartbeat(t);
            let rx = self.b_clock(t + d);
            self.b.on_rx(&h, rx);
            self.b.on_heartbeat(&h, &hb, rx)
        }
        /// b sends at a-time `t`, a receives `d` later.
        fn b_to_a(&mut self, t: u64, d: u64) -> HeartbeatOutcome {
            let tb = self.b_clock(t);
            let (h, hb) = self.b.next_heartbeat(tb);
            self.a.on_rx(&h, t + d);
            self.a.on_heartbeat(&h, &hb, t + d)
        }
    }

    #[test]
    fn ntp_formula() {
        // peer 1000 ahead, 10 each way, held 5
        let (t1, t2, t3, t4) = (100, 100 + 10 + 1000, 100 + 15 + 1000, 100 + 25);
        assert_eq!(ntp(t1, t2, t3, t4), Some((20, 1000)));
        // peer behind
        assert_eq!(ntp(5000, 4010, 4015, 5025), Some((20, -1000)));
        // inconsistent stamps
        assert_eq!(ntp(10, 0, 0, 5), None);
        assert_eq!(ntp(0, 10, 5, 20), None);
        assert_eq!(ntp(0, 0, 100, 20), None); // held longer than the round trip
        assert_eq!(to_local(1000, 300), 700);
        assert_eq!(to_local(100, 300), 0);
        assert_eq!(to_local(u64::MAX, -5), u64::MAX);
    }

    #[test]
    fn syncs_after_one_exchange_with_the_right_offset() {
        let off = 123_456_789_i64;
        let mut p = Pair::new(off);
        let t0 = 10_000 * MS;
        assert!(!p.a.synced(t0));
        // b has heard nothing yet: its heartbeat proves nothing
        assert_eq!(p.b_to_a(t0, 3 * MS), HeartbeatOutcome::Unproven);
        assert!(!p.a.peer_ok(t0 + 3 * MS));
        // a → b (echoing b's: b adopts a), b → a (echoing a's: a adopts b);
        // symmetric 3 ms paths
        assert_eq!(p.a.silent_for(t0 + 5 * MS), 0, "never heard: not silent");
        assert_eq!(p.a_to_b(t0 + 5 * MS, 3 * MS), HeartbeatOutcome::NewSession);
        assert_eq!(p.b_to_a(t0 + 10 * MS, 3 * MS), HeartbeatOutcome::NewSession);
        let now = t0 + 13 * MS;
        assert_eq!(p.a.silent_for(now), 0, "heard just now");
        assert_eq!(p.a.silent_for(now + 150 * MS), 150 * MS);
        assert!(p.a.synced(now));
        assert!(p.a.peer_ok(now));
        assert_eq!(p.a.offset_for(0xB, now), Some(off));
        assert_eq!(p.a.offset_for(0xC, now), None);
        let mut ls = LinkState::zeroed();
        p.a.fill(now, &mut ls);
        assert_eq!((ls.side, ls.peer_ok, ls.synced), (LinkState::VEHICLE, 1, 1));
        assert_eq!(ls.rtt_ns, 6 * MS);
        assert_eq!(ls.rtt_min_ns, 6 * MS);
        assert_eq!(ls.clock_offset_ns, off);
        // and b the other way round
        assert_eq!(p.a_to_b(t0 + 20 * MS, 3 * MS), HeartbeatOutcome::Valid);
        assert_eq!(p.b.offset_for(0xA, p.b_clock(t0 + 23 * MS)), Some(-off));
        // peer freshness: 100 ms later than the last heartbeat → stale
        assert!(p.a.peer_ok(now + PEER_NS - 3 * MS));
        assert!(!p.a.peer_ok(now + PEER_NS + 1));
    }

    #[test]
    fn the_min_rtt_exchange_wins_and_ages_out() {
        let off = -50 * MS as i64;
        let mut p = Pair::new(off);
        let mut t = 5_000 * MS;
        // asymmetric, congested exchanges (offset error = asymmetry / 2),
        // and one clean one
        p.a_to_b(t, 2 * MS);
        t += 20 * MS;
        p.b_to_a(t, 2 * MS);
        for (up, down) in [(30, 2), (2, 30), (1, 1), (40, 10), (9, 1)] {
            t += 20 * MS;
            p.a_to_b(t, up * MS);
            t += 20 * MS;
            p.b_to_a(t, down * MS);
        }
        let now = t + 5 * MS;
        // the exchange with 1 ms each way has RTT ≈ 2 ms plus the hold
        // mismatch; its offset is exact
        let (o, rtt) = p.a.sync.estimate(now).unwrap();
        assert!(rtt <= 4 * MS, "rtt {rtt}");
        assert!((o - off).abs() <= (rtt / 2) as i64, "offset {o} vs {off}");
        // no exchange for more than the window: not synced any more
        assert!(!p.a.synced(now + SYNC_WINDOW_NS + 30 * MS));
    }

    #[test]
    fn replayed_and_old_heartbeats_cannot_reset_the_sync() {
        let mut p = Pair::new(7 * MS as i64);
        let t0 = 1_000 * MS;
        p.a_to_b(t0, MS);
        let tb = p.b_clock(t0 + 5 * MS);
        let (h_old, hb_old) = p.b.next_heartbeat(tb);
        p.a.on_rx(&h_old, t0 + 6 * MS);
        assert_eq!(
            p.a.on_heartbeat(&h_old, &hb_old, t0 + 6 * MS),
            HeartbeatOutcome::NewSession
        );
        p.b_to_a(t0 + 25 * MS, MS);
        // the same bytes again: replay
        assert_eq!(
            p.a.on_heartbeat(&h_old, &hb_old, t0 + 30 * MS),
            HeartbeatOutcome::Replay
        );
        // a heartbeat of ANOTHER session echoing an old heartbeat of ours
        // (captured long ago): not adopted
        let fake_h = Header {
            session: 0xEE,
            seq: 99,
            ..h_old
        };
        let stale_echo = Heartbeat {
            echo_session: 0xA,
            echo_send_ns: t0,
            hold_ns: 0,
        };
        let t_late = t0 + MAX_RTT_NS + 10 * MS;
        assert_eq!(
            p.a.on_heartbeat(&fake_h, &stale_echo, t_late),
            HeartbeatOutcome::Unproven
        );
        assert_eq!(p.a.sync.peer_session(), 0xB);
        // echoing another session of ours: not adopted either
        let other = Heartbeat {
            echo_session: 0x1234,
            ..stale_echo
        };
        assert_eq!(
            p.a.on_heartbeat(&fake_h, &other, t0 + 40 * MS),
            HeartbeatOutcome::Unproven
        );
        assert_eq!(p.a.counters().2, 1);
    }

    #[test]
    fn a_restarted_peer_is_adopted_after_one_exchange() {
        let mut p = Pair::new(0);
        let t0 = 1_000 * MS;
        p.a_to_b(t0, MS);
        p.b_to_a(t0 + 10 * MS, MS);
        assert_eq!(p.a.sync.peer_session(), 0xB);
        // b restarts with session 0xC
        p.b = LinkMonitor::new(LinkState::GROUND, 0xC);
        assert_eq!(p.b_to_a(t0 + 30 * MS, MS), HeartbeatOutcome::Unproven);
        // until then the old session's offset still maps old-session stamps
        assert!(p.a.offset_for(0xB, t0 + 31 * MS).is_some());
        assert!(p.a.offset_for(0xC, t0 + 31 * MS).is_none());
        p.a_to_b(t0 + 40 * MS, MS);
        assert_eq!(p.b_to_a(t0 + 50 * MS, MS), HeartbeatOutcome::NewSession);
        assert!(p.a.offset_for(0xC, t0 + 51 * MS).is_some());
        assert!(p.a.offset_for(0xB, t0 + 51 * MS).is_none());
    }

    fn hdr(kind: Kind, session: u64, seq: u64, send_ns: u64) -> Header {
        Header {
            kind,
            session,
            seq,
            send_ns,
        }
    }

    #[test]
    fn loss_from_sequence_gaps_per_stream() {
        let mut m = LinkMonitor::new(LinkState::VEHICLE, 1);
        let t = 10_000 * MS;
        // setpoints 1..=10 with 3 and 7 missing; heartbeats 1, 2 interleaved
        for s in [1, 2, 4, 5, 6, 8, 9, 10] {
            m.on_rx(&hdr(Kind::Setpoint, 9, s, t), t + s * MS);
        }
        m.on_rx(&hdr(Kind::Heartbeat, 9, 1, t), t + 3 * MS);
        m.on_rx(&hdr(Kind::Heartbeat, 9, 2, t), t + 20 * MS);
        // a reordered (late) message is not a gap, and takes its loss back
        m.on_rx(&hdr(Kind::Setpoint, 9, 7, t), t + 21 * MS);
        let (rx, lost, ..) = m.counters();
        assert_eq!((rx, lost), (11, 1));
        let r = m.loss_ratio(t + 30 * MS);
        assert!((r - 1.0 / 12.0).abs() < 1e-12, "{r}");
        // a duplicate of it, or of one never lost, changes nothing
        m.on_rx(&hdr(Kind::Setpoint, 9, 7, t), t + 22 * MS);
        m.on_rx(&hdr(Kind::Setpoint, 9, 9, t), t + 22 * MS);
        assert_eq!(m.counters().1, 1);
        // beyond the reorder window a late message is not recognised
        m.on_rx(
            &hdr(Kind::Setpoint, 9, 10 + REORDER_WINDOW + 2, t),
            t + 23 * MS,
        );
        assert_eq!(m.counters().1, 1 + REORDER_WINDOW + 1);
        m.on_rx(&hdr(Kind::Setpoint, 9, 3, t), t + 24 * MS);
        assert_eq!(m.counters().1, 1 + REORDER_WINDOW + 1);
        // the oldest one within it is
        let newest = 10 + REORDER_WINDOW + 2;
        m.on_rx(
            &hdr(Kind::Setpoint, 9, newest - (REORDER_WINDOW - 1), t),
            t + 25 * MS,
        );
        assert_eq!(m.counters().1, REORDER_WINDOW + 1);
        let lost_before = m.counters().1;
        // a new session restarts the numbering without loss
        m.on_rx(&hdr(Kind::Setpoint, 10, 500, t), t + 40 * MS);
        // a huge jump is a reset, not loss
        m.on_rx(
            &hdr(Kind::Setpoint, 10, 500 + MAX_SEQ_GAP + 2, t),
            t + 41 * MS,
        );
        assert_eq!(m.counters().1, lost_before);
        // and nothing in that gap can be taken back later
        m.on_rx(
            &hdr(Kind::Setpoint, 10, 500 + MAX_SEQ_GAP + 1, t),
            t + 42 * MS,
        );
        assert_eq!(m.counters().1, lost_before);
        // the ratio forgets after a second
        assert_eq!(
            m.loss_ratio(t + 41 * MS + STATS_WINDOW_NS + LOSS_BUCKET_NS),
            0.0
        );
    }

    #[test]
    fn rfc3550_jitter() {
        let mut p = Pair::new(0);
        let t0 = 1_000 * MS;
        p.a_to_b(t0, MS);
        p.b_to_a(t0 + 5 * MS, MS);
        let m = &mut p.a;
        // constant transit: no jitter
        for k in 0..100u64 {
            let send = t0 + 10 * MS + k * MS;
            m.on_rx(&hdr(Kind::Setpoint, 0xB, k + 1, send), send + 2 * MS);
        }
        assert!(m.jitter_ns < 1.0, "{}", m.jitter_ns);
        // transit alternating 2 ms / 4 ms: |D| = 2 ms → J → 2 ms
        for k in 100..1100u64 {
            let send = t0 + 10 * MS + k * MS;
            let d = if k % 2 == 0 { 2 * MS } else { 4 * MS };
            m.on_rx(&hdr(Kind::Setpoint, 0xB, k + 1, send), send + d);
        }
        let mut ls = LinkState::zeroed();
        m.fill(t0 + 1200 * MS, &mut ls);
        assert!((ls.jitter_ns as f64 - 2e6).abs() < 1e4, "{}", ls.jitter_ns);
    }

    #[test]
    fn latency_percentiles_over_the_last_second() {
        let mut m = LinkMonitor::new(LinkState::VEHICLE, 1);
        assert_eq!(m.latency_percentiles(5_000 * MS), (0, 0));
        let t0 = 10_000 * MS;
        // 1000 samples in the last second: 1..=1000 µs
        for k in 0..1000u64 {
            m.record_latency(t0 + k * MS, (k + 1) * 1000);
        }
        let now = t0 + 999 * MS;
        assert_eq!(m.latency_percentiles(now), (500_000, 990_000));
        // older than a second: forgotten
        let later = t0 + 1500 * MS;
        let (p50, p99) = m.latency_percentiles(later);
        assert_eq!((p50, p99), (750_000, 995_000));
        // the ring wraps without panicking
        for k in 0..5000u64 {
            m.record_latency(later + k, 7);
        }
        assert_eq!(m.latency_percentiles(later + 5000), (7, 7));
    }
}
