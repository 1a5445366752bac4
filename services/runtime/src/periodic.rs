//! A periodic timer that sleeps to ABSOLUTE deadlines.
//!
//! `wait()` calls `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ..)` (and
//! retries on `EINTR`), so the loop's phase never drifts with its run time
//! (DESIGN.md, "Real-time rules"). It never uses the iceoryx2 WaitSet, which
//! rounds timeouts up to whole milliseconds on Linux.
//!
//! Overrun policy: when a cycle overran one or more deadlines, the timer skips
//! them and sleeps to the next deadline in the future, and reports how many
//! it skipped in [`Tick::missed`]. There is no burst catch-up: a late loop
//! never runs several cycles back to back, and the deadlines stay on the
//! original grid `t0 + k·period`.

use crate::clock::now_ns;

/// One wake-up of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tick {
    /// The absolute deadline this wake-up belongs to (CLOCK_MONOTONIC) \[ns\].
    pub deadline_ns: u64,
    /// When the thread actually woke up (CLOCK_MONOTONIC) \[ns\].
    pub wake_ns: u64,
    /// `wake_ns − deadline_ns` \[ns\] (0 if the wake-up was early, which
    /// `clock_nanosleep` does not do).
    pub wake_latency_ns: u64,
    /// Deadlines skipped before this one because the previous cycle (or the
    /// wake-up) overran them.
    pub missed: u64,
}

/// Sleeps to absolute deadlines `first + k·period`.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
}

/// Where the next deadline is when the loop asks for it at `now_ns`: if the
/// planned deadline `next_ns` is already past, skip to the first deadline of
/// the grid `next_ns + k·period_ns` that lies strictly in the future.
/// Returns `(deadline_ns, missed)`.
#[inline]
pub fn next_future_deadline(next_ns: u64, now_ns: u64, period_ns: u64) -> (u64, u64) {
    let period_ns = period_ns.max(1);
    if now_ns <= next_ns {
        return (next_ns, 0);
    }
    let missed = (now_ns - next_ns) / period_ns + 1;
    (
        next_ns.saturating_add(missed.saturating_mul(period_ns)),
        missed,
    )
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC with `TIMER_ABSTIME`,
/// retrying on `EINTR`. Returns early only on an error other than `EINTR`
/// (impossible with a valid timespec).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be
        // null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// The first deadline strictly after `now_ns` on the grid
/// `k·period_ns + phase_ns` of CLOCK_MONOTONIC (`ServiceSpec::phase_us`):
/// loops of one period in different processes then keep a fixed order,
/// whenever each of them started. `phase_ns` is taken modulo the period.
#[inline]
pub fn first_aligned_deadline(now_ns: u64, period_ns: u64, phase_ns: u64) -> u64 {
    let period_ns = period_ns.max(1);
    let phase_ns = phase_ns % period_ns;
    let base = now_ns - now_ns % period_ns + phase_ns;
    if base > now_ns {
        base
    } else {
        base + period_ns
    }
}

impl PeriodicTimer {
    /// A timer whose first deadline is one period from now. A zero period is
    /// raised to 1 ns.
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        Self::starting_at(period_ns, now_ns().saturating_add(period_ns))
    }

    /// A timer whose first deadline is `first_deadline_ns` (CLOCK_MONOTONIC).
    pub fn starting_at(period_ns: u64, first_deadline_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: first_deadline_ns,
        }
    }

    /// The period \[ns\].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next `wait()` will sleep to, if it is not already past.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Sleeps to the next absolute deadline and reports the wake-up. If that
    /// deadline is already past, skips to the next future one and counts the
    /// skipped deadlines in `missed`. No allocation, no lock.
    pub fn wait(&mut self) -> Tick {
        let (deadline_ns, missed) = self.plan();
        sleep_until_ns(deadline_ns);
        self.served(deadline_ns, missed)
    }

    /// The first half of [`wait`](Self::wait), for a caller that sleeps
    /// its own way (waking early for events, `ServiceLoop::cycle_woken`):
    /// the deadline the next wake-up serves and the deadlines skipped to
    /// reach it, decided *before* the sleep (a deadline reached by the sleep
    /// is served, not missed).
    #[inline]
    pub fn plan(&self) -> (u64, u64) {
        next_future_deadline(self.next_ns, now_ns(), self.period_ns)
    }

    /// The second half of [`wait`](Self::wait): the caller has slept to
    /// `deadline_ns` (from [`plan`](Self::plan)); records the wake-up and
    /// moves to the next deadline.
    #[inline]
    pub fn served(&mut self, deadline_ns: u64, missed: u64) -> Tick {
        let wake_ns = now_ns();
        self.next_ns = deadline_ns.saturating_add(self.period_ns);
        Tick {
            deadline_ns,
            wake_ns,
            wake_latency_ns: wake_ns.saturating_sub(deadline_ns),
            missed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skip_arithmetic_keeps_the_grid() {
        // not late: sleep to the planned deadline
        assert_eq!(next_future_deadline(1_000, 900, 100), (1_000, 0));
        assert_eq!(next_future_deadline(1_000, 1_000, 100), (1_000, 0));
        // 1 ns late: that deadline is missed, the next one is 100 ns later
        assert_eq!(next_future_deadline(1_000, 1_001, 100), (1_100, 1));
        // 3.5 periods late: 4 deadlines (1000, 1100, 1200, 1300) missed
        assert_eq!(next_future_deadline(1_000, 1_350, 100), (1_400, 4));
        // exactly on a later grid point: that one is past too (strictly future)
        assert_eq!(next_future_deadline(1_000, 1_200, 100), (1_300, 3));
        // zero period does not divide by zero
        assert_eq!(next_future_deadline(10, 20, 0), (21, 11));
    }

    #[test]
    fn aligned_deadlines_sit_on_the_phase_grid() {
        // 5 ms grid, phase 0.5 ms
        let (p, ph) = (5_000_000, 500_000);
        assert_eq!(first_aligned_deadline(0, p, ph), 500_000);
        assert_eq!(first_aligned_deadline(499_999, p, ph), 500_000);
        // on the grid point itself: strictly after
        assert_eq!(first_aligned_deadline(500_000, p, ph), 5_500_000);
        assert_eq!(first_aligned_deadline(4_999_999, p, ph), 5_500_000);
        assert_eq!(
            first_aligned_deadline(12_345_678_901, p, ph),
            12_345_500_000 + p
        );
        // phase 0, and a phase beyond the period folds back
        assert_eq!(first_aligned_deadline(7_000_000, p, 0), 10_000_000);
        assert_eq!(first_aligned_deadline(7_000_000, p, p + 1_000), 10_001_000);
        // two loops started at different times land on the same grid
        let a = first_aligned_deadline(1_234_567, p, ph);
        let b = first_aligned_deadline(98_765_432, p, ph);
        assert_eq!((b - a) % p, 0);
        assert_eq!(first_aligned_deadline(10, 0, 0), 11);
    }

    #[test]
    fn deadlines_are_absolute_and_evenly_spaced() {
        let period = 2_000_000; // 2 ms
        let mut t = PeriodicTimer::new(period);
        let first = t.wait();
        let mut prev = first;
        let mut missed = 0;
        for _ in 0..50 {
            let k = t.wait();
            missed += k.missed;
            // each deadline is on the grid first + n·period
            assert_eq!((k.deadline_ns - first.deadline_ns) % period, 0);
            assert!(k.deadline_ns > prev.deadline_ns);
            assert!(k.wake_ns >= k.deadline_ns, "woke before the deadline");
            prev = k;
        }
        // the grid position accounts for every skipped deadline: no drift
        assert_eq!(
            prev.deadline_ns,
            first.deadline_ns + (50 + missed) * period,
            "deadline drifted"
        );
        // 50 periods of 2 ms took at least 100 ms of wall clock
        assert!(prev.wake_ns - first.deadline_ns >= 50 * period);
    }

    #[test]
    fn overrun_skips_to_the_next_future_deadline_without_burst() {
        let period = 2_000_000; // 2 ms
        let mut t = PeriodicTimer::new(period);
        let a = t.wait();
        // the cycle overruns: busy until 3.5 periods after its deadline
        while now_ns() < a.deadline_ns + 7_000_000 {
            std::hint::spin_loop();
        }
        let b = t.wait();
        // deadlines a+2, a+4, a+6 ms are past: skipped (more if this thread
        // was preempted after the busy loop on a loaded box)
        assert!(b.missed >= 3, "missed {}", b.missed);
        assert_eq!(b.deadline_ns, a.deadline_ns + (b.missed + 1) * period);
        // no burst catch-up: the next wake-up is a full period later
        let c = t.wait();
        assert_eq!(c.deadline_ns, b.deadline_ns + (c.missed + 1) * period);
        assert!(c.wake_ns >= b.deadline_ns + period);
    }
}
