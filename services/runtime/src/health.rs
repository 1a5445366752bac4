//! Per-loop statistics and the service's health sample.
//!
//! [`LoopStats`] holds two preallocated [`LatencyHistogram`]s (wake-up
//! latency and per-cycle run time), the deadline-miss and input-fault
//! counters and the fault bits of the current reporting interval. `record`
//! and `fill` allocate nothing, so they run inside the RT loop. A service
//! publishes the filled [`ServiceHealth`] at 5 Hz ([`HEALTH_PERIOD_NS`]).

use crate::clock::cpu_time_ns;
use crate::histogram::LatencyHistogram;
use crate::periodic::Tick;
use ipc_types::{fault, ServiceHealth};

/// Health publication period: 5 Hz \[ns\].
pub const HEALTH_PERIOD_NS: u64 = 200_000_000;

/// Timing and fault statistics of one periodic loop since its start.
#[derive(Debug, Clone)]
pub struct LoopStats {
    /// Wake-up latency (actual wake − deadline) \[ns\].
    pub wake: LatencyHistogram,
    /// Per-cycle run time (wake → end of the cycle's work) \[ns\].
    pub run: LatencyHistogram,
    service: u32,
    pid: u32,
    rt_flags: u32,
    start_ns: u64,
    cycles: u64,
    first_wake_ns: u64,
    last_wake_ns: u64,
    deadline_misses: u64,
    input_faults: u64,
    interval_fault_bits: u32,
    last_cycle_fault_bits: u32,
    /// Event cycles (woken between deadlines).
    event_cycles: u64,
}

impl LoopStats {
    /// Empty statistics for the service with index `service` (into
    /// `ipc_types::SERVICES`), its `rt_flags` (`ServiceHealth::RT_*`), started
    /// at `start_ns` (CLOCK_MONOTONIC).
    pub fn new(service: u32, rt_flags: u32, start_ns: u64) -> Self {
        Self {
            wake: LatencyHistogram::new(),
            run: LatencyHistogram::new(),
            service,
            pid: std::process::id(),
            rt_flags,
            start_ns,
            cycles: 0,
            first_wake_ns: 0,
            last_wake_ns: 0,
            deadline_misses: 0,
            input_faults: 0,
            interval_fault_bits: 0,
            last_cycle_fault_bits: 0,
            event_cycles: 0,
        }
    }

    /// Records one cycle: its wake-up, its run time \[ns\]. Deadlines the timer
    /// had to skip (`tick.missed`: the previous cycle finished after them)
    /// count as deadline misses and set `fault::DEADLINE_MISS` for the
    /// interval. No allocation.
    #[inline]
    pub fn record(&mut self, tick: &Tick, run_ns: u64) {
        if self.cycles == 0 {
            self.first_wake_ns = tick.wake_ns;
        }
        self.cycles += 1;
        self.last_wake_ns = tick.wake_ns;
        self.wake.record(tick.wake_latency_ns);
        self.run.record(run_ns);
        if tick.missed > 0 {
            self.deadline_misses += tick.missed;
            self.interval_fault_bits |= fault::DEADLINE_MISS;
        }
    }

    /// Records a caught-up cycle (one the timer had skipped, run late right
    /// after the one it served): it counts as a cycle and its run time is
    /// recorded, but not as a wake-up, because the scheduler never woke for
    /// it; the skipped deadline is already counted as a miss. No allocation.
    #[inline]
    pub fn record_catch_up(&mut self, run_ns: u64) {
        self.cycles += 1;
        self.run.record(run_ns);
    }

    /// Records an event cycle (woken by an input between deadlines,
    /// `ServiceLoop::cycle_woken`): its run time only; it is not a periodic
    /// cycle, so neither the cycle count (the rate) nor the wake-up
    /// latency changes. No allocation.
    #[inline]
    pub fn record_event(&mut self, run_ns: u64) {
        self.event_cycles += 1;
        self.run.record(run_ns);
    }

    /// Event cycles run so far.
    pub fn event_cycles(&self) -> u64 {
        self.event_cycles
    }

    /// Records the input-fault bits (`ipc_types::fault`) of one cycle: a
    /// non-zero value counts one faulty cycle. No allocation.
    #[inline]
    pub fn record_faults(&mut self, bits: u32) {
        self.last_cycle_fault_bits = bits;
        if bits != 0 {
            self.input_faults += 1;
            self.interval_fault_bits |= bits;
        }
    }

    /// Sets the RT flags (after `rt::apply`).
    pub fn set_rt_flags(&mut self, rt_flags: u32) {
        self.rt_flags = rt_flags;
    }

    /// Cycles recorded.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }
    /// Deadlines missed since start.
    pub fn deadline_misses(&self) -> u64 {
        self.deadline_misses
    }
    /// Cycles with an input fault since start.
    pub fn input_faults(&self) -> u64 {
        self.input_faults
    }
    /// Fault bits of the current reporting interval.
    pub fn interval_fault_bits(&self) -> u32 {
        self.interval_fault_bits
    }
    /// Fault bits of the last recorded cycle.
    pub fn last_cycle_fault_bits(&self) -> u32 {
        self.last_cycle_fault_bits
    }

    /// Achieved loop rate \[Hz\]: cycles per second between the first and the
    /// last wake-up (exact for a periodic loop); before two cycles, cycles
    /// per second since `start_ns`.
    pub fn rate_hz(&self, now_ns: u64) -> f64 {
        if self.cycles >= 2 && self.last_wake_ns > self.first_wake_ns {
            (self.cycles - 1) as f64 * 1e9 / (self.last_wake_ns - self.first_wake_ns) as f64
        } else if now_ns > self.start_ns {
            self.cycles as f64 * 1e9 / (now_ns - self.start_ns) as f64
        } else {
            0.0
        }
    }

    /// Writes everything except `t_ns`/`seq` (the publisher stamps those)
    /// into `h`: rate since start, wake p50/p99/p99.9/max, run p50/max,
    /// misses, faults, the interval's fault bits, CPU time, pid, rt_flags.
    /// No allocation.
    pub fn fill(&self, h: &mut ServiceHealth, now_ns: u64) {
        h.service = self.service;
        h.pid = self.pid;
        h.cycles = self.cycles;
        h.rate_hz = self.rate_hz(now_ns);
        h.wake_p50_ns = self.wake.percentile(50.0);
        h.wake_p99_ns = self.wake.percentile(99.0);
        h.wake_p999_ns = self.wake.percentile(99.9);
        h.wake_max_ns = self.wake.max();
        h.run_p50_ns = self.run.percentile(50.0);
        h.run_max_ns = self.run.max();
        h.deadline_misses = self.deadline_misses;
        h.input_faults = self.input_faults;
        h.last_fault = self.interval_fault_bits;
        h.rt_flags = self.rt_flags;
        h.cpu_time_ns = cpu_time_ns();
    }

    /// Starts a new reporting interval (clears the interval's fault bits).
    pub fn end_interval(&mut self) {
        self.interval_fault_bits = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(deadline_ns: u64, latency_ns: u64, missed: u64) -> Tick {
        Tick {
            deadline_ns,
            wake_ns: deadline_ns + latency_ns,
            wake_latency_ns: latency_ns,
            missed,
        }
    }

    #[test]
    fn rate_misses_and_percentiles_are_reported() {
        let mut s = LoopStats::new(3, ServiceHealth::RT_FIFO, 0);
        // 1001 cycles at exactly 1 kHz, latency 10 µs except one of 300 µs
        for k in 0..1001u64 {
            let lat = if k == 500 { 300_000 } else { 10_000 };
            s.record(&tick(1_000_000 + k * 1_000_000, lat, 0), 50_000);
        }
        // two deadlines skipped once
        s.record(&tick(1_000_000 + 1003 * 1_000_000, 10_000, 2), 50_000);
        s.record_faults(0);
        s.record_faults(fault::LASER_STALE);
        s.record_faults(fault::INPUT_IMPLAUSIBLE);
        let mut h = ServiceHealth::zeroed();
        s.fill(&mut h, 2_000_000_000);
        assert_eq!(h.service, 3);
        assert_eq!(h.pid, std::process::id());
        assert_eq!(h.cycles, 1002);
        // 1001 intervals over 1003 ms (two deadlines skipped) ≈ 998 Hz
        assert!((h.rate_hz - 1001.0 / 1.003).abs() < 0.01, "{}", h.rate_hz);
        assert!((10_000..=11_000).contains(&h.wake_p50_ns));
        assert!((10_000..=11_000).contains(&h.wake_p99_ns));
        assert!((10_000..=11_000).contains(&h.wake_p999_ns));
        assert_eq!(h.wake_max_ns, 300_000);
        assert_eq!(h.run_p50_ns, 50_000);
        assert_eq!(h.deadline_misses, 2);
        assert_eq!(h.input_faults, 2);
        assert_eq!(
            h.last_fault,
            fault::LASER_STALE | fault::INPUT_IMPLAUSIBLE | fault::DEADLINE_MISS
        );
        assert_eq!(h.rt_flags, ServiceHealth::RT_FIFO);
        assert!(h.cpu_time_ns > 0);
        // a new interval forgets the bits, not the counters
        s.end_interval();
        s.fill(&mut h, 2_000_000_000);
        assert_eq!(h.last_fault, 0);
        assert_eq!(h.input_faults, 2);
    }

    #[test]
    fn rate_before_two_cycles_uses_start_time() {
        let mut s = LoopStats::new(0, 0, 1_000_000_000);
        assert_eq!(s.rate_hz(1_000_000_000), 0.0);
        s.record(&tick(1_001_000_000, 0, 0), 1);
        // one cycle in 0.5 s
        assert!((s.rate_hz(1_500_000_000) - 2.0).abs() < 1e-9);
    }
}
