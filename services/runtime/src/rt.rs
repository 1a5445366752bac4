//! Real-time setup of the calling thread: SCHED_FIFO at the service's
//! priority (thread-priority), CPU pinning (core_affinity),
//! `mlockall(MCL_CURRENT | MCL_FUTURE)` and a prefaulted stack.
//!
//! Every step the OS refuses prints ONE clear warning to stderr, e.g.
//!
//! ```text
//! haptic: SCHED_FIFO priority 80 refused (EPERM): running SCHED_OTHER; set LimitRTPRIO or run as root
//! ```
//!
//! and the service runs on without it; [`RtStatus`] records what took effect
//! and becomes the `rt_flags` of the service's health sample.
//!
//! `HAPTOP_NO_RT=1` (also `true`/`yes`) skips SCHED_FIFO and pinning — for
//! tests and development on a shared machine, where FIFO loops pinned to the
//! same CPUs as the test harness would starve it. Memory locking and stack
//! prefaulting still happen.
//!
//! Call [`apply`] AFTER the service has opened its iceoryx2 ports: with
//! `MCL_FUTURE`, later mappings are locked too and, without privileges, fail
//! once they exceed `RLIMIT_MEMLOCK`.

use ipc_types::{ServiceHealth, ServiceSpec};
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// Environment variable that skips SCHED_FIFO and CPU pinning.
pub const NO_RT_ENV: &str = "HAPTOP_NO_RT";

/// Default stack prefault \[bytes\]: far more than any loop body uses, far less
/// than the 2 MiB of a spawned thread's stack (8 MiB for `main`).
pub const DEFAULT_PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// What to ask of the OS for one service's loop thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSettings {
    /// Service name, for the warnings.
    pub name: &'static str,
    /// SCHED_FIFO priority 1..=99; 0 = stay SCHED_OTHER (no warning).
    pub priority: u8,
    /// CPU to pin to; `None` = do not pin.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// Stack bytes to touch before the loop starts (0 = none).
    pub prefault_stack_bytes: usize,
}

/// True when `HAPTOP_NO_RT` is set to `1`, `true` or `yes`.
pub fn no_rt_requested() -> bool {
    match std::env::var(NO_RT_ENV) {
        Ok(v) => matches!(v.trim(), "1" | "true" | "yes" | "TRUE" | "YES"),
        Err(_) => false,
    }
}

impl RtSettings {
    /// The service's contract from the process table, with `HAPTOP_NO_RT`
    /// honoured.
    pub fn from_spec(spec: &ServiceSpec) -> Self {
        Self::from_spec_with(spec, no_rt_requested())
    }

    /// The service's contract; `no_rt` drops SCHED_FIFO and pinning.
    pub fn from_spec_with(spec: &ServiceSpec, no_rt: bool) -> Self {
        Self {
            name: spec.name,
            priority: if no_rt { 0 } else { spec.rt_priority },
            cpu: if no_rt { None } else { Some(spec.cpu) },
            lock_memory: true,
            prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
        }
    }

    /// Nothing real-time at all (unit tests).
    pub fn none(name: &'static str) -> Self {
        Self {
            name,
            priority: 0,
            cpu: None,
            lock_memory: false,
            prefault_stack_bytes: 0,
        }
    }
}

/// What [`apply`] achieved.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtStatus {
    /// The thread runs SCHED_FIFO at the requested priority.
    pub fifo: bool,
    /// The thread is pinned to the requested CPU.
    pub pinned: bool,
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// Stack bytes prefaulted.
    pub stack_prefaulted_bytes: usize,
    /// One line per refused step (each was also printed to stderr).
    pub warnings: Vec<String>,
}

impl RtStatus {
    /// `ServiceHealth::rt_flags`: RT_FIFO | RT_MLOCK | RT_PINNED.
    pub fn rt_flags(&self) -> u32 {
        let mut f = 0;
        if self.fifo {
            f |= ServiceHealth::RT_FIFO;
        }
        if self.memory_locked {
            f |= ServiceHealth::RT_MLOCK;
        }
        if self.pinned {
            f |= ServiceHealth::RT_PINNED;
        }
        f
    }
}

/// Symbolic name of an errno value, for the warnings.
pub fn errno_name(e: i32) -> &'static str {
    match e {
        libc::EPERM => "EPERM",
        libc::EINVAL => "EINVAL",
        libc::ENOMEM => "ENOMEM",
        libc::EAGAIN => "EAGAIN",
        libc::ESRCH => "ESRCH",
        libc::EFAULT => "EFAULT",
        libc::ENOSYS => "ENOSYS",
        _ => "errno",
    }
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

fn warn(status: &mut RtStatus, msg: String) {
    crate::log::warn!("{msg}");
    status.warnings.push(msg);
}

/// Sets SCHED_FIFO at `priority` for the calling thread.
fn set_fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority)
        .map_err(|_| "priority out of range 1..=99".to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(code) => errno_name(code).to_string(),
        thread_priority::Error::PriorityNotInRange(r) => {
            format!("priority out of range {}..={}", r.start(), r.end())
        }
        other => other.to_string(),
    })
}

/// Touches `bytes` of stack below the caller, page by page, so that the
/// loop never takes a page fault on its stack.
#[inline(never)]
fn prefault_stack(bytes: usize) -> usize {
    const CHUNK: usize = 16 * 1024;
    #[inline(never)]
    fn touch(remaining: usize) -> usize {
        let mut buf = [0u8; CHUNK];
        let mut i = 0;
        while i < CHUNK {
            // SAFETY: in bounds; volatile so the stores are not elided.
            unsafe { core::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
            i += 4096;
        }
        core::hint::black_box(&buf);
        if remaining > CHUNK {
            CHUNK + touch(remaining - CHUNK)
        } else {
            CHUNK
        }
    }
    if bytes == 0 {
        0
    } else {
        touch(bytes)
    }
}

/// Applies `s` to the calling thread (see the module doc). Never fails: a
/// refused step is warned about once on stderr, recorded in
/// [`RtStatus::warnings`], and skipped.
pub fn apply(s: &RtSettings) -> RtStatus {
    let mut st = RtStatus::default();
    let name = s.name;
    if no_rt_requested() {
        crate::log::warn!("{name}: {NO_RT_ENV}=1: SCHED_FIFO and CPU pinning skipped");
    }

    if s.priority > 0 {
        match set_fifo(s.priority) {
            Ok(()) => st.fifo = true,
            Err(why) => warn(
                &mut st,
                format!(
                    "{name}: SCHED_FIFO priority {} refused ({why}): running SCHED_OTHER; set LimitRTPRIO or run as root",
                    s.priority
                ),
            ),
        }
    }

    if let Some(cpu) = s.cpu {
        let cores = core_affinity::get_core_ids().unwrap_or_default();
        if let Some(core) = cores.iter().copied().find(|c| c.id == cpu) {
            if core_affinity::set_for_current(core) {
                st.pinned = true;
            } else {
                warn(
                    &mut st,
                    format!(
                        "{name}: pinning to CPU {cpu} refused ({}): running unpinned; check the cgroup's cpuset",
                        errno_name(last_errno())
                    ),
                );
            }
        } else {
            warn(
                &mut st,
                format!(
                    "{name}: pinning to CPU {cpu} refused (CPU not available, {} usable): running unpinned",
                    cores.len()
                ),
            );
        }
    }

    if s.lock_memory {
        // SAFETY: mlockall has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            st.memory_locked = true;
        } else {
            warn(
                &mut st,
                format!(
                    "{name}: mlockall(MCL_CURRENT|MCL_FUTURE) refused ({}): memory may be paged out; set LimitMEMLOCK=infinity or run as root",
                    errno_name(last_errno())
                ),
            );
        }
    }

    st.stack_prefaulted_bytes = prefault_stack(s.prefault_stack_bytes);
    st
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{svc, SERVICES};

    #[test]
    fn settings_follow_the_process_table() {
        let spec = &SERVICES[svc::HAPTIC as usize];
        let s = RtSettings::from_spec_with(spec, false);
        assert_eq!(s.name, "haptic");
        assert_eq!(s.priority, spec.rt_priority);
        assert_eq!(s.cpu, Some(spec.cpu));
        assert!(s.lock_memory);
        let n = RtSettings::from_spec_with(spec, true);
        assert_eq!(n.priority, 0);
        assert_eq!(n.cpu, None);
    }

    #[test]
    fn refused_steps_warn_once_each_and_run_on() {
        // run in a scratch thread so the harness thread keeps its policy
        let st = std::thread::spawn(|| {
            apply(&RtSettings {
                name: "testsvc",
                priority: 120, // no OS accepts SCHED_FIFO 120
                cpu: Some(100_000),
                lock_memory: false,
                prefault_stack_bytes: 64 * 1024,
            })
        })
        .join()
        .expect("apply must not panic");
        assert!(!st.fifo);
        assert!(!st.pinned);
        assert!(!st.memory_locked);
        assert_eq!(st.rt_flags(), 0);
        assert_eq!(st.warnings.len(), 2, "{:?}", st.warnings);
        assert!(st.warnings[0].starts_with("testsvc: SCHED_FIFO priority 120 refused ("));
        assert!(st.warnings[0].contains("running SCHED_OTHER"));
        assert!(st.warnings[1].starts_with("testsvc: pinning to CPU 100000 refused"));
        assert!(st.stack_prefaulted_bytes >= 64 * 1024);
    }

    #[test]
    fn nothing_requested_nothing_warned() {
        let st = std::thread::spawn(|| apply(&RtSettings::none("quiet")))
            .join()
            .expect("no panic");
        assert_eq!(st, RtStatus::default());
    }

    #[test]
    fn pinning_to_an_existing_cpu_works_in_a_scratch_thread() {
        let st = std::thread::spawn(|| {
            apply(&RtSettings {
                cpu: Some(0),
                ..RtSettings::none("pin")
            })
        })
        .join()
        .expect("no panic");
        // CPU 0 exists everywhere; the cgroup may still forbid it
        assert!(st.pinned || st.warnings.len() == 1);
        assert_eq!(st.rt_flags() & ServiceHealth::RT_PINNED != 0, st.pinned);
    }

    #[test]
    fn flags_map_to_health_bits() {
        let st = RtStatus {
            fifo: true,
            pinned: true,
            memory_locked: true,
            ..Default::default()
        };
        assert_eq!(
            st.rt_flags(),
            ServiceHealth::RT_FIFO | ServiceHealth::RT_MLOCK | ServiceHealth::RT_PINNED
        );
    }
}
