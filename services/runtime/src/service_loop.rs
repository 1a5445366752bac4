//! The periodic service loop every flight service's `main` runs.
//!
//! [`run_periodic`] installs the shutdown handler (if `main` has not), opens
//! the `ServiceHealth` publisher, applies the RT settings of the service's
//! [`ServiceSpec`] (after the ports are open, see `rt`), then until SIGTERM
//! or SIGINT: sleeps to the next absolute deadline, runs the body with the
//! wake-up time, records wake-up latency and run time, and publishes the
//! health sample at 5 Hz. On shutdown it publishes a last health sample and
//! returns; the body (which owns the service's ports) is dropped there, so
//! every iceoryx2 port is released cleanly, and `main` drops the node.
//!
//! Inside the loop: no allocation, no lock, no formatting, no blocking call
//! other than the sleep and non-blocking iceoryx2 publish/receive (proved by
//! `tests/alloc_free.rs`). A failed health publish is counted
//! ([`ServiceLoop::health_errors`]), never fatal.

use crate::cli::ServiceShell;
use crate::clock::now_ns;
use crate::health::{LoopStats, HEALTH_PERIOD_NS};
use crate::ipc::{Error, IpcNode, Pub};
use crate::notify::Notifier;
use crate::periodic::{first_aligned_deadline, sleep_until_ns, PeriodicTimer, Tick};
use crate::rt::{self, RtSettings, RtStatus};
use crate::shutdown;
use crate::wake::{wait_readable_until, Wake};
use ipc_types::{service_by_name, ServiceHealth, ServiceSpec};

/// After a stall, the skipped deadlines of at most this span \[ns\] are run
/// late; older ones are dropped (and still counted as misses). 100 ms is
/// 100 haptic cycles or 20 trajectory cycles: a few milliseconds of work.
pub const MAX_CATCH_UP_NS: u64 = 100_000_000;

/// Event cycles ([`ServiceLoop::cycle_woken`]) allowed between two
/// deadlines.
pub const MAX_EVENT_CYCLES: u32 = 4;

/// What one cycle of a service body reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleResult {
    /// `ipc_types::fault` bits of the inputs that were stale or implausible
    /// this cycle (0 = all inputs fine). A non-zero value counts one faulty
    /// cycle in the health sample.
    pub fault_bits: u32,
}

impl CycleResult {
    /// All inputs fresh and plausible.
    pub const OK: CycleResult = CycleResult { fault_bits: 0 };

    /// A cycle with these fault bits.
    pub const fn faults(fault_bits: u32) -> Self {
        Self { fault_bits }
    }
}

/// The loop machinery, one step at a time (what [`run_periodic`] drives;
/// tests drive it directly).
pub struct ServiceLoop {
    timer: PeriodicTimer,
    stats: LoopStats,
    /// `None` when the health topic could not be joined (warned once).
    health_pub: Option<Pub<ServiceHealth>>,
    health: ServiceHealth,
    health_period_ns: u64,
    next_health_ns: u64,
    health_errors: u64,
    rt: RtStatus,
    /// systemd `READY=1` (sent in `new`) and `WATCHDOG=1` (from `cycle`).
    notifier: Notifier,
}

impl core::fmt::Debug for ServiceLoop {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServiceLoop")
            .field("period_ns", &self.timer.period_ns())
            .field("cycles", &self.stats.cycles())
            .field("rt", &self.rt)
            .finish()
    }
}

impl ServiceLoop {
    /// Opens the health publisher, applies `settings`, and starts the timer
    /// at the spec's period (first deadline one period from now, or the next
    /// point of the spec's phase grid, `ServiceSpec::phase_us`). An
    /// event-driven spec (`period_us == 0`) is an error. If the health topic
    /// cannot be joined (e.g. its `max_publishers` is exhausted), the loop
    /// warns once on stderr and runs without health samples: a flight
    /// service must not refuse to fly over its telemetry.
    pub fn new(spec: &ServiceSpec, node: &IpcNode, settings: &RtSettings) -> Result<Self, Error> {
        if spec.period_us == 0 {
            return Err(Error::Config(format!(
                "{}: period_us = 0 (event-driven) cannot run a periodic loop",
                spec.name
            )));
        }
        let service = service_by_name(spec.name)
            .map(|(i, _)| i)
            .unwrap_or(u32::MAX);
        let health_pub = match Pub::<ServiceHealth>::new(node) {
            Ok(p) => Some(p),
            Err(e) => {
                crate::log::warn!("{}: no health samples: {e}", spec.name);
                None
            }
        };
        let rt = rt::apply(settings);
        let start = now_ns();
        let period_ns = spec.period_us.saturating_mul(1_000);
        let first_deadline = match spec.phase_us {
            Some(phase_us) => first_aligned_deadline(start, period_ns, phase_us * 1_000),
            None => start + period_ns,
        };
        // The ports exist (the body owning them is built before the loop):
        // tell systemd we are ready, and arm the watchdog.
        let notifier = Notifier::from_env(spec.name, start);
        Ok(Self {
            timer: PeriodicTimer::starting_at(period_ns, first_deadline),
            stats: LoopStats::new(service, rt.rt_flags(), start),
            health_pub,
            health: ServiceHealth::zeroed(),
            health_period_ns: HEALTH_PERIOD_NS,
            next_health_ns: start + HEALTH_PERIOD_NS,
            health_errors: 0,
            rt,
            notifier,
        })
    }

    /// Changes the health publication period \[ns\] (default 200 ms = 5 Hz).
    pub fn set_health_period_ns(&mut self, period_ns: u64) {
        self.health_period_ns = period_ns.max(1);
        self.next_health_ns = now_ns() + self.health_period_ns;
    }

    /// One cycle: sleep to the next deadline, `body(wake_ns)`, record, and
    /// publish health when due. No allocation.
    ///
    /// Deadlines the timer had to skip (the process was stalled, or the
    /// previous cycle overran) are not lost: up to [`MAX_CATCH_UP_NS`] worth
    /// of them run right after this cycle, back to back, each recorded with
    /// its own (late) wake-up. So the loop's time integrals (a fixed-step
    /// filter, the drift of the centre of operation (3)) and its average
    /// rate follow real time after a stall; the misses stay counted.
    #[inline]
    pub fn cycle<F: FnMut(u64) -> CycleResult>(&mut self, body: &mut F) -> Tick {
        let tick = self.timer.wait();
        self.after_wake(body, tick)
    }

    /// Everything of a cycle after its wake-up: the body, the watchdog, the
    /// catch-up of skipped deadlines.
    #[inline]
    fn after_wake<F: FnMut(u64) -> CycleResult>(&mut self, body: &mut F, tick: Tick) -> Tick {
        self.run_one(body, &tick, false);
        self.notifier.tick(tick.wake_ns);
        let period = self.timer.period_ns().max(1);
        let max_catch_up = (MAX_CATCH_UP_NS / period).max(1);
        let catch_up = tick.missed.min(max_catch_up);
        for k in 0..catch_up {
            // The k-th skipped deadline, counted back from the one just served.
            let deadline_ns = tick
                .deadline_ns
                .saturating_sub(period.saturating_mul(tick.missed - k));
            let wake_ns = now_ns();
            let late = Tick {
                deadline_ns,
                wake_ns,
                wake_latency_ns: wake_ns.saturating_sub(deadline_ns),
                missed: 0,
            };
            self.run_one(body, &late, true);
        }
        tick
    }

    /// [`cycle`](Self::cycle) of `shell`, but the wait for the deadline also
    /// ends when the shell's [`ServiceShell::wake_fd`] becomes readable (an
    /// iceoryx2 event: [`crate::wake`]). Then [`ServiceShell::drain_wake`]
    /// takes the pending notifications and, if there were any,
    /// `shell.cycle(now)` runs at once, between deadlines: an *event
    /// cycle*. Its run time and faults are recorded; it is not a periodic
    /// cycle (no wake-up latency, not in the rate). At most
    /// [`MAX_EVENT_CYCLES`] event cycles run per period; past that, the loop
    /// sleeps to its deadline (a flooding producer cannot starve it). Then
    /// the periodic cycle runs as in `cycle`. Without a wake descriptor this
    /// is `cycle`. No allocation.
    #[inline]
    pub fn cycle_woken<S: ServiceShell>(&mut self, shell: &mut S) -> Tick {
        let Some(fd) = shell.wake_fd() else {
            return self.cycle(&mut |now| shell.cycle(now));
        };
        let (deadline, missed) = self.timer.plan();
        let mut events = 0;
        let mut reached = false;
        while events < MAX_EVENT_CYCLES {
            match wait_readable_until(fd, deadline) {
                Wake::Deadline => {
                    reached = true;
                    break;
                }
                Wake::Readable => {
                    events += 1;
                    if shell.drain_wake() == 0 {
                        continue;
                    }
                    let t = now_ns();
                    crate::ipc::set_cycle_lateness_ns(0);
                    let r = shell.cycle(t);
                    self.stats.record_faults(r.fault_bits);
                    self.stats.record_event(now_ns().saturating_sub(t));
                }
            }
        }
        if !reached {
            sleep_until_ns(deadline);
        }
        let tick = self.timer.served(deadline, missed);
        self.after_wake(&mut |now| shell.cycle(now), tick)
    }

    #[inline]
    fn run_one<F: FnMut(u64) -> CycleResult>(&mut self, body: &mut F, tick: &Tick, catch_up: bool) {
        crate::ipc::set_cycle_lateness_ns(tick.wake_latency_ns);
        let r = body(tick.wake_ns);
        self.stats.record_faults(r.fault_bits);
        let mut end = now_ns();
        if end >= self.next_health_ns {
            self.publish_health(end);
            while self.next_health_ns <= end {
                self.next_health_ns += self.health_period_ns;
            }
            end = now_ns();
        }
        let run_ns = end.saturating_sub(tick.wake_ns);
        if catch_up {
            self.stats.record_catch_up(run_ns);
        } else {
            self.stats.record(tick, run_ns);
        }
    }

    /// Fills and publishes the health sample now, and starts a new
    /// reporting interval. No allocation.
    pub fn publish_health(&mut self, now_ns: u64) {
        self.stats.fill(&mut self.health, now_ns);
        self.send_health();
        self.stats.end_interval();
    }

    /// The last health sample of a process that stops on purpose: marked
    /// [`ServiceHealth::STOPPING`], so that the supervisor does not take the
    /// end of its streams for a fault.
    pub fn publish_final_health(&mut self, now_ns: u64) {
        self.stats.fill(&mut self.health, now_ns);
        self.health.rt_flags |= ServiceHealth::STOPPING;
        self.send_health();
    }

    fn send_health(&mut self) {
        match self.health_pub.as_mut() {
            Some(p) => {
                if p.publish(&mut self.health).is_err() {
                    self.health_errors += 1;
                }
            }
            None => self.health_errors += 1,
        }
    }

    /// Statistics so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// What the RT setup achieved.
    pub fn rt_status(&self) -> &RtStatus {
        &self.rt
    }

    /// The last health sample published.
    pub fn last_health(&self) -> &ServiceHealth {
        &self.health
    }

    /// Health samples published.
    pub fn health_published(&self) -> u64 {
        self.health_pub.as_ref().map(|p| p.sent()).unwrap_or(0)
    }

    /// Whether health samples are being published.
    pub fn has_health(&self) -> bool {
        self.health_pub.is_some()
    }

    /// The systemd notifier (READY=1 / WATCHDOG=1).
    pub fn notifier(&self) -> &Notifier {
        &self.notifier
    }

    /// Health publications that failed.
    pub fn health_errors(&self) -> u64 {
        self.health_errors
    }
}

/// Runs `body` every `spec.period_us` until SIGTERM/SIGINT, with the RT
/// settings of `spec` (`HAPTOP_NO_RT` honoured). See the module doc.
/// Returns `Err` only when the setup fails (shutdown handler, period).
pub fn run_periodic<F: FnMut(u64) -> CycleResult>(
    spec: &ServiceSpec,
    node: &IpcNode,
    body: F,
) -> Result<(), Error> {
    run_periodic_with(spec, node, &RtSettings::from_spec(spec), None, body).map(|_| ())
}

/// [`run_periodic`] for a [`ServiceShell`]: every cycle through
/// [`ServiceLoop::cycle_woken`], so a shell with a wake descriptor also runs
/// event cycles between its deadlines.
pub fn run_shell<S: ServiceShell>(
    spec: &ServiceSpec,
    node: &IpcNode,
    mut shell: S,
) -> Result<(), Error> {
    if !shutdown::installed() {
        shutdown::install().map_err(Error::Config)?;
    }
    let mut lp = ServiceLoop::new(spec, node, &RtSettings::from_spec(spec))?;
    while !shutdown::shutdown_requested() {
        lp.cycle_woken(&mut shell);
    }
    lp.publish_health(now_ns());
    drop(lp);
    drop(shell); // the service's ports, before the caller drops the node
    Ok(())
}

/// [`run_periodic`] with explicit RT settings and an optional cycle limit
/// (tests, benchmarks). Returns the loop's final statistics.
pub fn run_periodic_with<F: FnMut(u64) -> CycleResult>(
    spec: &ServiceSpec,
    node: &IpcNode,
    settings: &RtSettings,
    max_cycles: Option<u64>,
    mut body: F,
) -> Result<LoopStats, Error> {
    if !shutdown::installed() {
        shutdown::install().map_err(Error::Config)?;
    }
    let mut lp = ServiceLoop::new(spec, node, settings)?;
    let limit = max_cycles.unwrap_or(u64::MAX);
    while !shutdown::shutdown_requested() && lp.stats().cycles() < limit {
        lp.cycle(&mut body);
    }
    lp.publish_health(now_ns());
    let stats = lp.stats().clone();
    drop(lp);
    drop(body); // the service's ports, before the caller drops the node
    Ok(stats)
}
