//! haptop's real-time runtime: what every service process runs in.
//!
//! - [`clock`]: CLOCK_MONOTONIC `now_ns`, process CPU time.
//! - [`rt`]: SCHED_FIFO, CPU pinning, `mlockall`, stack prefault; one warning
//!   per refused step; `HAPTOP_NO_RT=1`.
//! - [`periodic`]: absolute-deadline timer (`clock_nanosleep` TIMER_ABSTIME),
//!   overrun = skip to the next future deadline, counted.
//! - [`histogram`]: preallocated latency histogram (1 µs to 2 ms, log to 1 s).
//! - [`health`]: per-loop statistics → `ServiceHealth`.
//! - [`shutdown`]: SIGTERM/SIGINT → an atomic flag.
//! - [`ipc`]: iceoryx2 node, `Pub<T>`, `Sub<T>` with age-checked `fresh()`,
//!   dead-node and whole-domain cleanup.
//! - [`service_loop`]: `run_periodic`, the loop every service main uses.
//! - [`cli`]: `service_main`, the whole `main` of a periodic service.
//! - [`config`]: its parameters from the host file (`--config FILE`).
//! - [`notify`]: systemd `READY=1` / allocation-free `WATCHDOG=1`.
//! - [`checks`]: plausibility checks of input samples.
//! - [`log`]: `tracing` to journald under systemd, to the terminal otherwise.
//! - [`wake`]: iceoryx2 events that wake a loop between its deadlines.
//!
//! Nothing on the per-cycle path allocates, locks, formats or blocks (other
//! than the loop's own sleep and non-blocking IPC); see the README and
//! `tests/alloc_free.rs`.

pub mod checks;
pub mod cli;
pub mod clock;
pub mod config;
pub mod health;
pub mod histogram;
pub mod ipc;
pub mod log;
pub mod notify;
pub mod periodic;
pub mod rt;
pub mod rt_service;
pub mod service_loop;
pub mod shutdown;
pub mod wake;

pub use cli::{run_service, service_main, ServiceArgs, ServiceShell};
pub use clock::{cpu_time_ns, now_ns};
pub use health::{LoopStats, HEALTH_PERIOD_NS};
pub use histogram::LatencyHistogram;
pub use ipc::{
    census, cleanup_dead_nodes, is_fresh, leftover_files, open_node, remove_all_resources, Census,
    CleanupReport, Error, IpcNode, NodeInfo, Pub, Sub, FUTURE_TOLERANCE_NS,
};
pub use periodic::{PeriodicTimer, Tick};
pub use rt::{apply, RtSettings, RtStatus, NO_RT_ENV};
pub use rt_service::RtIpc;
pub use service_loop::{run_periodic, run_periodic_with, run_shell, CycleResult, ServiceLoop};
pub use shutdown::shutdown_requested;
pub use wake::{WakeListener, WakeNotifier};
