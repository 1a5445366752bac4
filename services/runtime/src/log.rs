//! Logging: `tracing` events to journald under systemd, to the terminal
//! (standard error) otherwise.
//!
//! Every haptop process calls [`init`] once, first thing in `main`. It picks
//! the sink from the environment:
//!
//! - **journald** when systemd started the process with its standard error
//!   on the journal (`JOURNAL_STREAM` names the device and inode of our
//!   stderr, `sd_journal_stream_fd`'s contract) and the journal socket
//!   accepts us. Each event becomes a native journal entry: `PRIORITY` from
//!   the level (error 3, warn 4, info 5, debug 6, trace 7), the
//!   `SYSLOG_IDENTIFIER` of the process (`haptop-laser`, `haptop-monitor`,
//!   …), and every structured field of the event as a journal field
//!   (`SERVICE=avoidance`, `DOMAIN=…`), so `journalctl -u 'haptop@*' -p warning`
//!   or `journalctl SERVICE=avoidance` finds them.
//! - **the terminal** otherwise: one line per event, `TIME LEVEL message
//!   fields`, without colour unless stderr is a terminal. In `haptop sim`
//!   each service's stderr is its log file in the run directory.
//!
//! iceoryx2's own log joins the same sink (target `iceoryx2`).
//!
//! `HAPTOP_LOG` (an `EnvFilter` directive, e.g. `debug` or
//! `info,zenoh=debug`) sets what is kept; the default is `info` for haptop and
//! `warn` for the networking libraries (Zenoh's `info` is a line per
//! connection state; targets match by prefix, so `zenoh` covers
//! `zenoh_transport`, `zenoh_link_quic`, …).
//! `HAPTOP_LOG_TARGET=stderr` or `=journald` forces a sink.
//!
//! Logging is for the edges of a process — start, configuration, faults,
//! restarts, exit — never for its real-time cycle: a journal write is a
//! blocking `sendmsg` and every event formats. The cycle counts what happens
//! in its `ServiceHealth` instead, and the shell logs the counts outside the
//! cycle.

use std::io::IsTerminal;
use std::os::unix::fs::MetadataExt;
use std::sync::OnceLock;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::EnvFilter;

pub use tracing::{debug, error, info, trace, warn};

/// The environment variable with the filter directives.
pub const LOG_ENV: &str = "HAPTOP_LOG";
/// The environment variable that forces the sink (`stderr` or `journald`).
pub const LOG_TARGET_ENV: &str = "HAPTOP_LOG_TARGET";
/// The default filter: `info`, the networking libraries at `warn`.
pub const DEFAULT_FILTER: &str =
    "info,iceoryx2=warn,zenoh=warn,quinn=warn,rustls=warn,tokio=warn,mio=warn";

/// Where the events of this process go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sink {
    /// Native journal entries (systemd).
    Journald,
    /// Lines on standard error.
    Stderr,
}

static SINK: OnceLock<Sink> = OnceLock::new();

/// iceoryx2's own log (node cleanup, config, port errors) as `tracing`
/// events with the target `iceoryx2`, so it reaches the same sink.
struct Iceoryx2ToTracing;

impl iceoryx2_log::Log for Iceoryx2ToTracing {
    fn log(
        &self,
        level: iceoryx2_log::LogLevel,
        origin: std::fmt::Arguments,
        message: std::fmt::Arguments,
    ) {
        use iceoryx2_log::LogLevel as L;
        match level {
            L::Trace => trace!(target: "iceoryx2", origin = %origin, "{message}"),
            L::Debug => debug!(target: "iceoryx2", origin = %origin, "{message}"),
            L::Info => info!(target: "iceoryx2", origin = %origin, "{message}"),
            L::Warn => warn!(target: "iceoryx2", origin = %origin, "{message}"),
            L::Error | L::Fatal => error!(target: "iceoryx2", origin = %origin, "{message}"),
        }
    }
}

static ICEORYX2_LOGGER: Iceoryx2ToTracing = Iceoryx2ToTracing;

/// The sink [`init`] chose, if it ran.
pub fn sink() -> Option<Sink> {
    SINK.get().copied()
}

/// Whether our standard error is the journal stream systemd set up:
/// `JOURNAL_STREAM=<dev>:<inode>` of fd 2 (a process whose stderr was
/// redirected after systemd started it must not log to the journal).
fn stderr_is_journal(journal_stream: Option<&str>) -> bool {
    let Some(v) = journal_stream else {
        return false;
    };
    let Some((dev, ino)) = v.split_once(':') else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    match std::fs::metadata("/proc/self/fd/2") {
        Ok(m) => m.dev() == dev && m.ino() == ino,
        Err(_) => false,
    }
}

/// The sink for this environment (see the module docs).
pub fn choose_sink(target: Option<&str>, journal_stream: Option<&str>) -> Result<Sink, String> {
    match target {
        Some("journald") => Ok(Sink::Journald),
        Some("stderr") => Ok(Sink::Stderr),
        Some(other) => Err(format!(
            "{LOG_TARGET_ENV}={other:?}: allowed values are \"stderr\" and \"journald\""
        )),
        None if stderr_is_journal(journal_stream) => Ok(Sink::Journald),
        None => Ok(Sink::Stderr),
    }
}

/// Installs the global subscriber for the process `ident` (its syslog
/// identifier, e.g. `haptop-laser`). Idempotent: a second call, or a
/// subscriber someone else installed, leaves the first one in place. Never
/// panics: a bad `HAPTOP_LOG` or an unreachable journal falls back to the
/// default filter or to stderr, and says so.
pub fn init(ident: &str) -> Sink {
    if let Some(s) = sink() {
        return s;
    }
    let mut notes: Vec<String> = Vec::new();
    let filter = match std::env::var(LOG_ENV) {
        Ok(d) if !d.trim().is_empty() => match EnvFilter::try_new(&d) {
            Ok(f) => f,
            Err(e) => {
                notes.push(format!("{LOG_ENV}={d:?} ignored: {e}"));
                EnvFilter::new(DEFAULT_FILTER)
            }
        },
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let target = std::env::var(LOG_TARGET_ENV).ok();
    let stream = std::env::var("JOURNAL_STREAM").ok();
    let mut want = match choose_sink(target.as_deref(), stream.as_deref()) {
        Ok(s) => s,
        Err(e) => {
            notes.push(e);
            Sink::Stderr
        }
    };
    let journal = if want == Sink::Journald {
        match tracing_journald::layer() {
            Ok(l) => Some(
                l.with_syslog_identifier(ident.to_string())
                    // `SERVICE=avoidance`, not tracing-journald's `F_SERVICE`.
                    .with_field_prefix(None),
            ),
            Err(e) => {
                notes.push(format!("journald unreachable ({e}); logging to stderr"));
                want = Sink::Stderr;
                None
            }
        }
    } else {
        None
    };
    let result = match journal {
        Some(j) => tracing_subscriber::registry()
            .with(filter)
            .with(j)
            .try_init(),
        None => tracing_subscriber::registry()
            .with(filter)
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(std::io::stderr().is_terminal())
                    .with_target(false),
            )
            .try_init(),
    };
    let chosen = *SINK.get_or_init(|| want);
    // Only before iceoryx2's first log call (a no-op after it): `init`
    // comes first in every main.
    iceoryx2_log::set_logger(&ICEORYX2_LOGGER);
    if result.is_ok() {
        for n in notes {
            warn!("{ident}: {n}");
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sink_follows_the_environment() {
        assert_eq!(choose_sink(None, None), Ok(Sink::Stderr));
        assert_eq!(choose_sink(Some("journald"), None), Ok(Sink::Journald));
        assert_eq!(choose_sink(Some("stderr"), Some("1:2")), Ok(Sink::Stderr));
        let e = choose_sink(Some("syslog"), None).unwrap_err();
        assert!(
            e.contains("HAPTOP_LOG_TARGET") && e.contains("journald"),
            "{e}"
        );
        // A JOURNAL_STREAM that is not our stderr (inherited by a child whose
        // stderr was redirected, or garbage) keeps the terminal.
        assert_eq!(choose_sink(None, Some("0:0")), Ok(Sink::Stderr));
        assert_eq!(choose_sink(None, Some("garbage")), Ok(Sink::Stderr));
        let m = std::fs::metadata("/proc/self/fd/2").unwrap();
        let ours = format!("{}:{}", m.dev(), m.ino());
        assert_eq!(choose_sink(None, Some(&ours)), Ok(Sink::Journald));
    }

    #[test]
    fn the_default_filter_parses() {
        EnvFilter::try_new(DEFAULT_FILTER).unwrap();
    }
}
