//! Replay and freshness guard: which received samples may be published.
//! Pure and allocation-free; time and the clock offset come in as
//! arguments.
//!
//! A sample (with its link header) is accepted only if, in this order:
//!
//! 1. it is not a replay: from the session of the last accepted sample, its
//!    link sequence number must be strictly greater, and its own `t_ns`
//!    strictly later (in the sender's clock) — re-sent bytes of the current
//!    session are refused whatever their age ([`Verdict::Replay`]);
//! 2. the clocks are synced with the sender's session (a valid offset from
//!    [`crate::monitor::LinkMonitor::offset_for`]), else [`Verdict::Stale`];
//! 3. both its send time (header) and its production time (`t_ns`), mapped
//!    into the local clock, are fresh: at most `max_age_ns` old (the
//!    stream's `ipc_types::max_age::link` limit) and at most
//!    [`MAPPED_FUTURE_TOLERANCE_NS`] in the future, else [`Verdict::Stale`];
//! 4. from a NEW session (a restarted peer), additionally later in the local
//!    clock than the last accepted sample ([`Verdict::Replay`] otherwise):
//!    a ground link restart is accepted without restarting the vehicle,
//!    captured bytes of an old session are refused (they are stale, or not
//!    of the synced session, or older than the newest).

use crate::monitor::to_local;
use crate::wire::Header;

/// How far in the future a time MAPPED from the peer's clock may be \[ns\]:
/// the clock-offset estimate's error (half the min RTT) plus scheduling
/// slack. Not `ipc_types::FUTURE_TOLERANCE_NS` (2 ms, for stamps of this
/// host's own clock): a mapped time carries the offset's error too.
// TODO(lead): move to ipc_types::max_age::link (a limit of the link ends'
// freshness rule, like SETPOINT_NS and FEEDBACK_NS).
pub const MAPPED_FUTURE_TOLERANCE_NS: u64 = 10_000_000;

/// The guard's judgement of one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Publish it; its times in the local clock \[ns\].
    Accept {
        /// The header's send time in the local clock \[ns\].
        send_local_ns: u64,
        /// The sample's production time (`t_ns`) in the local clock \[ns\].
        sample_local_ns: u64,
    },
    /// Replayed, out of order, or older than the newest accepted.
    Replay,
    /// Too old, from the future, or the clocks are not synced.
    Stale,
}

#[derive(Debug, Clone, Copy)]
struct Last {
    session: u64,
    seq: u64,
    sample_peer_ns: u64,
    sample_local_ns: u64,
}

/// The guard of one stream (see the module doc).
#[derive(Debug, Clone, Copy)]
pub struct ReplayGuard {
    max_age_ns: u64,
    last: Option<Last>,
}

impl ReplayGuard {
    /// A guard with the age limit `max_age_ns`.
    pub const fn new(max_age_ns: u64) -> Self {
        Self {
            max_age_ns,
            last: None,
        }
    }

    /// Judges a sample with header `h` and production time `sample_t_ns`
    /// (sender's clock) at local time `now_ns`, with `offset_ns` = sender
    /// clock − local clock for `h.session` (`None`: not synced). An
    /// accepted sample becomes the newest.
    pub fn check(
        &mut self,
        h: &Header,
        sample_t_ns: u64,
        now_ns: u64,
        offset_ns: Option<i64>,
    ) -> Verdict {
        let same_session = self.last.filter(|l| l.session == h.session);
        if let Some(l) = same_session {
            if h.seq <= l.seq || sample_t_ns <= l.sample_peer_ns {
                return Verdict::Replay;
            }
        }
        let Some(offset) = offset_ns else {
            return Verdict::Stale;
        };
        let send_local_ns = to_local(h.send_ns, offset);
        let sample_local_ns = to_local(sample_t_ns, offset);
        let horizon = now_ns.saturating_add(MAPPED_FUTURE_TOLERANCE_NS);
        for t in [send_local_ns, sample_local_ns] {
            if t > horizon || now_ns.saturating_sub(t) > self.max_age_ns || t == 0 {
                return Verdict::Stale;
            }
        }
        if same_session.is_none() {
            if let Some(l) = self.last {
                if sample_local_ns <= l.sample_local_ns {
                    return Verdict::Replay;
                }
            }
        }
        self.last = Some(Last {
            session: h.session,
            seq: h.seq,
            sample_peer_ns: sample_t_ns,
            sample_local_ns,
        });
        Verdict::Accept {
            send_local_ns,
            sample_local_ns,
        }
    }

    /// Session of the newest accepted sample (0 = none).
    pub fn session(&self) -> u64 {
        self.last.map(|l| l.session).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::Kind;
    use ipc_types::max_age::link::SETPOINT_NS;

    const MS: u64 = 1_000_000;
    const OFF: i64 = 5_000 * MS as i64; // sender 5 s ahead

    fn h(session: u64, seq: u64, send_local: u64) -> Header {
        Header {
            kind: Kind::Setpoint,
            session,
            seq,
            send_ns: (send_local as i64 + OFF) as u64,
        }
    }
    fn peer(t_local: u64) -> u64 {
        (t_local as i64 + OFF) as u64
    }

    #[test]
    fn fresh_in_order_samples_are_accepted_with_local_times() {
        let mut g = ReplayGuard::new(SETPOINT_NS);
        let now = 100_000 * MS;
        for k in 1..=10u64 {
            let t = now + k * MS;
            let v = g.check(&h(7, k, t), peer(t - MS / 2), t + 2 * MS, Some(OFF));
            assert_eq!(
                v,
                Verdict::Accept {
                    send_local_ns: t,
                    sample_local_ns: t - MS / 2
                }
            );
        }
        assert_eq!(g.session(), 7);
    }

    #[test]
    fn same_session_replays_are_refused_whatever_their_age() {
        let mut g = ReplayGuard::new(SETPOINT_NS);
        let t = 100_000 * MS;
        assert!(matches!(
            g.check(&h(7, 5, t), peer(t), t + MS, Some(OFF)),
            Verdict::Accept { .. }
        ));
        // the exact same message again, at once and much later
        assert_eq!(
            g.check(&h(7, 5, t), peer(t), t + 2 * MS, Some(OFF)),
            Verdict::Replay
        );
        assert_eq!(
            g.check(&h(7, 5, t), peer(t), t + 10_000 * MS, None),
            Verdict::Replay
        );
        // an older sequence number
        assert_eq!(
            g.check(&h(7, 4, t), peer(t), t + 2 * MS, Some(OFF)),
            Verdict::Replay
        );
        // a newer link sequence number carrying an older (or the same) sample
        assert_eq!(
            g.check(&h(7, 6, t + MS), peer(t), t + 2 * MS, Some(OFF)),
            Verdict::Replay
        );
        // and the next real one passes
        assert!(matches!(
            g.check(&h(7, 6, t + MS), peer(t + MS), t + 2 * MS, Some(OFF)),
            Verdict::Accept { .. }
        ));
    }

    #[test]
    fn stale_future_and_unsynced_samples_are_refused() {
        let mut g = ReplayGuard::new(SETPOINT_NS);
        let now = 100_000 * MS;
        // unsynced
        assert_eq!(g.check(&h(7, 1, now), peer(now), now, None), Verdict::Stale);
        // send time too old (exactly the limit passes)
        let old = now - SETPOINT_NS - 1;
        assert_eq!(
            g.check(&h(7, 1, old), peer(now), now, Some(OFF)),
            Verdict::Stale
        );
        // production time too old, send time fresh
        assert_eq!(
            g.check(&h(7, 1, now), peer(old), now, Some(OFF)),
            Verdict::Stale
        );
        // from the future beyond the tolerance
        let fut = now + MAPPED_FUTURE_TOLERANCE_NS + 1;
        assert_eq!(
            g.check(&h(7, 1, fut), peer(now), now, Some(OFF)),
            Verdict::Stale
        );
        assert_eq!(
            g.check(&h(7, 1, now), peer(fut), now, Some(OFF)),
            Verdict::Stale
        );
        // a wrong offset makes fresh messages stale, never fresh old ones
        assert_eq!(
            g.check(&h(7, 1, now), peer(now), now, Some(OFF - 200 * MS as i64)),
            Verdict::Stale
        );
        // the limits themselves pass
        let lim = now - SETPOINT_NS;
        assert!(matches!(
            g.check(&h(7, 1, lim), peer(lim), now, Some(OFF)),
            Verdict::Accept { .. }
        ));
        // nothing refused changed the newest: seq 1 was accepted only now
        assert_eq!(
            g.check(&h(7, 1, now), peer(now), now, Some(OFF)),
            Verdict::Replay
        );
    }

    #[test]
    fn a_new_session_is_accepted_only_when_fresh_and_newer() {
        let mut g = ReplayGuard::new(SETPOINT_NS);
        let t = 100_000 * MS;
        assert!(matches!(
            g.check(&h(1, 1000, t), peer(t), t + MS, Some(OFF)),
            Verdict::Accept { .. }
        ));
        // the ground link restarts: session 2 starts again at seq 1
        let t2 = t + 500 * MS;
        assert!(matches!(
            g.check(&h(2, 1, t2), peer(t2), t2 + MS, Some(OFF)),
            Verdict::Accept { .. }
        ));
        // bytes of session 1 captured 500 ms ago: stale
        assert_eq!(
            g.check(&h(1, 1001, t), peer(t), t2 + 2 * MS, Some(OFF)),
            Verdict::Stale
        );
        // a fresh-looking message of another session whose sample is older
        // than the newest accepted: out of order
        assert_eq!(
            g.check(&h(3, 1, t2), peer(t2 - MS), t2 + 2 * MS, Some(OFF)),
            Verdict::Replay
        );
        assert_eq!(g.session(), 2);
    }
}
