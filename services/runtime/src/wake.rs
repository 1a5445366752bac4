//! Event-driven wake-ups between a periodic loop's deadlines: iceoryx2 event
//! services (`ipc_types::EventTopic`).
//!
//! A producer whose sample a consumer should handle at once (the laser
//! driver's `LaserScan`, for avoidance) notifies a [`WakeNotifier`] right
//! after it published. The consumer's loop waits for its next absolute
//! deadline *or* its [`WakeListener`]'s file descriptor, whichever comes
//! first ([`wait_readable_until`], `ppoll` with a timeout to the deadline,
//! then `clock_nanosleep(TIMER_ABSTIME)` for the rest, so the deadline
//! itself stays absolute and is never early). On a wake-up it drains the
//! listener and runs an extra cycle, between deadlines; its periodic cycles
//! are unchanged ([`crate::ServiceLoop::cycle_woken`]).
//!
//! iceoryx2's event on Linux is a Unix datagram socket plus a counting bit
//! set in shared memory; `notify` is one non-blocking `sendto` per listener
//! and `drain` one non-blocking `recv` per pending datagram. Neither
//! allocates in steady state (`tests/alloc_free.rs`); a notifier allocates
//! once, inside iceoryx2, when the set of listeners changed (a consumer
//! restarted).

use crate::ipc::{Error, IpcNode, OPEN_RETRY_STEP_MS, OPEN_RETRY_TOTAL_MS};
use crate::now_ns;
use crate::periodic::sleep_until_ns;
use crate::rt_service::RtIpc;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
use ipc_types::EventTopic;

fn open_event(node: &IpcNode, ev: &EventTopic) -> Result<EventFactory<RtIpc>, Error> {
    let name = ServiceName::new(ev.name)
        .map_err(|e| Error::Config(format!("invalid event name {:?}: {e:?}", ev.name)))?;
    let mut waited_ms = 0;
    loop {
        match node
            .service_builder(&name)
            .event()
            .max_notifiers(ev.max_notifiers)
            .max_listeners(ev.max_listeners)
            .open_or_create()
        {
            Ok(f) => return Ok(f),
            // A concurrent create/teardown of the same service: retry a
            // little, as the pub-sub services do.
            Err(_) if waited_ms < OPEN_RETRY_TOTAL_MS => {
                std::thread::sleep(std::time::Duration::from_millis(OPEN_RETRY_STEP_MS));
                waited_ms += OPEN_RETRY_STEP_MS;
            }
            Err(e) => return Err(Error::Config(format!("event {}: {e:?}", ev.name))),
        }
    }
}

/// The port, or `None` with a warning: without the event, each sample is
/// handled at its consumer's next deadline (slower, never unsafe).
fn ok_or_warn<T>(r: Result<T, Error>, who: &str, what: &str, ev: &EventTopic) -> Option<T> {
    match r {
        Ok(port) => Some(port),
        Err(err) => {
            crate::log::warn!(
                "{who}: cannot {what} {} ({err}): each sample waits for its consumer's next deadline",
                ev.name
            );
            None
        }
    }
}

/// The producer's side of an [`EventTopic`].
pub struct WakeNotifier {
    // field order = drop order: the port before its service
    notifier: Notifier<RtIpc>,
    _service: EventFactory<RtIpc>,
    failures: u64,
}

impl core::fmt::Debug for WakeNotifier {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeNotifier")
            .field("failures", &self.failures)
            .finish()
    }
}

impl WakeNotifier {
    /// Opens (or creates) the event service and a notifier on it.
    pub fn new(node: &IpcNode, ev: &EventTopic) -> Result<Self, Error> {
        let service = open_event(node, ev)?;
        let notifier = service
            .notifier_builder()
            .create()
            .map_err(|e| Error::Config(format!("event {}: notifier: {e:?}", ev.name)))?;
        Ok(Self {
            notifier,
            _service: service,
            failures: 0,
        })
    }

    /// [`new`](Self::new), or `None` with a warning naming `who` and the
    /// event: the consumers then see each sample at their next deadline,
    /// as without the event (a degradation, never a reason not to fly).
    pub fn or_warn(node: &IpcNode, ev: &EventTopic, who: &str) -> Option<Self> {
        ok_or_warn(Self::new(node, ev), who, "notify", ev)
    }

    /// Wakes every listener. Returns how many were notified; a failure is
    /// counted ([`failures`](Self::failures)), never fatal: the consumer
    /// then handles the sample at its next deadline, as without the event.
    #[inline]
    pub fn notify(&mut self) -> usize {
        match self.notifier.notify() {
            Ok(n) => n,
            Err(_) => {
                self.failures += 1;
                0
            }
        }
    }

    /// Connects the listeners that joined since the last call (or notify),
    /// without notifying. iceoryx2 allocates when it connects a new
    /// listener; a producer that notifies rarely and urgently (a mode
    /// change) calls this every cycle, so that the allocation happens in an
    /// ordinary cycle right after a consumer (re)started, not in the one
    /// that has to wake it. Without a change it is one atomic compare.
    #[inline]
    pub fn update_connections(&mut self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        if self.notifier.update_connections().is_err() {
            self.failures += 1;
        }
    }

    /// Notifications that failed.
    pub fn failures(&self) -> u64 {
        self.failures
    }
}

/// The consumer's side of an [`EventTopic`].
pub struct WakeListener {
    listener: Listener<RtIpc>,
    _service: EventFactory<RtIpc>,
    fd: i32,
}

impl core::fmt::Debug for WakeListener {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeListener")
            .field("fd", &self.fd)
            .finish()
    }
}

impl WakeListener {
    /// Opens (or creates) the event service and a listener on it.
    pub fn new(node: &IpcNode, ev: &EventTopic) -> Result<Self, Error> {
        let service = open_event(node, ev)?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(|e| Error::Config(format!("event {}: listener: {e:?}", ev.name)))?;
        // SAFETY: the descriptor is only polled, never closed or read
        // through here; it lives as long as `listener`, which owns it.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        Ok(Self {
            listener,
            _service: service,
            fd,
        })
    }

    /// [`new`](Self::new), or `None` with a warning naming `who` and the
    /// event: the loop then sees each sample at its next deadline, as
    /// without the event.
    pub fn or_warn(node: &IpcNode, ev: &EventTopic, who: &str) -> Option<Self> {
        ok_or_warn(Self::new(node, ev), who, "listen to", ev)
    }

    /// The descriptor that is readable while a notification is pending.
    pub fn fd(&self) -> i32 {
        self.fd
    }

    /// Takes every pending notification without blocking. Returns how many
    /// there were (0: a spurious wake-up, or an error).
    #[inline]
    pub fn drain(&mut self) -> u64 {
        self.listener.try_wait(|_| {}).unwrap_or(0)
    }
}

/// What ended a [`wait_readable_until`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// `fd` became readable before the deadline.
    Readable,
    /// The deadline passed (the thread slept to it).
    Deadline,
}

/// Sleeps until `fd` is readable or CLOCK_MONOTONIC reaches `deadline_ns`,
/// whichever is first. The timeout goes to `ppoll`; if `ppoll` returns
/// before the deadline without the descriptor being readable (its timeout
/// rounded, a signal, an error), the rest is slept with
/// `clock_nanosleep(TIMER_ABSTIME)`: [`Wake::Deadline`] is never early.
/// No allocation.
pub fn wait_readable_until(fd: i32, deadline_ns: u64) -> Wake {
    let now = now_ns();
    if now < deadline_ns && fd >= 0 {
        let left = deadline_ns - now;
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        if rc > 0 && pfd.revents & libc::POLLIN != 0 {
            return Wake::Readable;
        }
    }
    sleep_until_ns(deadline_ns);
    Wake::Deadline
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadline_without_a_descriptor_is_never_early() {
        let d = now_ns() + 3_000_000;
        assert_eq!(wait_readable_until(-1, d), Wake::Deadline);
        assert!(now_ns() >= d);
    }

    #[test]
    fn a_readable_pipe_wakes_before_the_deadline() {
        let mut p = [0i32; 2];
        // SAFETY: a fresh pipe; both ends closed below.
        assert_eq!(unsafe { libc::pipe(p.as_mut_ptr()) }, 0);
        // nothing written: the deadline ends the wait
        let d = now_ns() + 2_000_000;
        assert_eq!(wait_readable_until(p[0], d), Wake::Deadline);
        assert!(now_ns() >= d);
        // written: readable at once, long before a 60 s deadline
        // SAFETY: one byte from a valid buffer.
        assert_eq!(unsafe { libc::write(p[1], b"x".as_ptr().cast(), 1) }, 1);
        let far = now_ns() + 60_000_000_000;
        assert_eq!(wait_readable_until(p[0], far), Wake::Readable);
        assert!(now_ns() < far);
        // SAFETY: closing the two ends made above.
        unsafe {
            libc::close(p[0]);
            libc::close(p[1]);
        }
    }
}
