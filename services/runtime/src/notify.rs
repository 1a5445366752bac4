//! systemd notification (`Type=notify` units, see `deploy/`).
//!
//! [`Notifier::from_env`] is built when the service loop is constructed,
//! i.e. once the service's iceoryx2 ports exist: it sends `READY=1` (through
//! the `sd-notify` crate) and, when systemd set `WATCHDOG_USEC` (from the
//! unit's `WatchdogSec=`), connects one Unix datagram socket to
//! `NOTIFY_SOCKET` up front. [`Notifier::tick`] then sends `WATCHDOG=1` from
//! the loop every half watchdog interval: one `send(2)` of a constant buffer
//! on the pre-connected socket, no allocation, no lock, no formatting, never
//! blocking (the socket is non-blocking; a full queue drops the ping, which
//! is counted).
//!
//! Without `NOTIFY_SOCKET` (development, spawn mode) everything is a no-op.

use std::os::unix::net::UnixDatagram;
use std::path::Path;

/// The watchdog keep-alive datagram.
pub const WATCHDOG_MSG: &[u8] = b"WATCHDOG=1\n";

/// Parses `WATCHDOG_USEC`/`WATCHDOG_PID` values as systemd sets them and
/// returns the ping period \[ns\] (half the watchdog interval), or `None`
/// when the watchdog is off, the value is malformed or zero, or
/// `WATCHDOG_PID` names another process.
pub fn ping_period_ns(
    watchdog_usec: Option<&str>,
    watchdog_pid: Option<&str>,
    my_pid: u32,
) -> Option<u64> {
    let usec: u64 = watchdog_usec?.trim().parse().ok()?;
    if usec == 0 {
        return None;
    }
    if let Some(p) = watchdog_pid {
        let pid: u32 = p.trim().parse().ok()?;
        if pid != my_pid {
            return None;
        }
    }
    Some(usec.saturating_mul(1_000) / 2)
}

/// Connects a datagram socket to a `NOTIFY_SOCKET` address: a path, or an
/// abstract name written `@name`.
pub fn connect_notify_socket(addr: &str) -> std::io::Result<UnixDatagram> {
    let sock = UnixDatagram::unbound()?;
    if let Some(name) = addr.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        let a = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
        sock.connect_addr(&a)?;
    } else {
        sock.connect(Path::new(addr))?;
    }
    sock.set_nonblocking(true)?;
    Ok(sock)
}

/// READY=1 at construction, WATCHDOG=1 at half the watchdog interval.
#[derive(Debug, Default)]
pub struct Notifier {
    watchdog: Option<UnixDatagram>,
    period_ns: u64,
    next_ns: u64,
    sent: u64,
    errors: u64,
    ready_sent: bool,
}

impl Notifier {
    /// No notification at all.
    pub fn disabled() -> Self {
        Self::default()
    }

    /// Sends `READY=1` when `NOTIFY_SOCKET` is set and arms the watchdog when
    /// `WATCHDOG_USEC` is set; warns once on stderr if either fails (a
    /// service must not refuse to fly over its supervision channel; systemd
    /// then restarts it after `TimeoutStartSec=`/`WatchdogSec=`).
    pub fn from_env(name: &str, now_ns: u64) -> Self {
        let Some(addr) = std::env::var_os("NOTIFY_SOCKET") else {
            return Self::disabled();
        };
        let mut n = Self::disabled();
        match sd_notify::notify(&[sd_notify::NotifyState::Ready]) {
            Ok(()) => n.ready_sent = true,
            Err(e) => crate::log::warn!("{name}: sd_notify READY=1 to {addr:?} failed: {e}"),
        }
        let usec = std::env::var("WATCHDOG_USEC").ok();
        let pid = std::env::var("WATCHDOG_PID").ok();
        let Some(period_ns) = ping_period_ns(usec.as_deref(), pid.as_deref(), std::process::id())
        else {
            return n;
        };
        match connect_notify_socket(&addr.to_string_lossy()) {
            Ok(s) => {
                n.watchdog = Some(s);
                n.period_ns = period_ns;
                // First ping right away: systemd's timer runs since exec.
                n.next_ns = now_ns;
            }
            Err(e) => crate::log::warn!("{name}: watchdog socket {addr:?}: {e}; no WATCHDOG=1"),
        }
        n
    }

    /// Sends `WATCHDOG=1` if due at `now_ns`. No allocation, never blocks.
    #[inline]
    pub fn tick(&mut self, now_ns: u64) {
        let Some(sock) = self.watchdog.as_ref() else {
            return;
        };
        if now_ns < self.next_ns {
            return;
        }
        match sock.send(WATCHDOG_MSG) {
            Ok(_) => self.sent += 1,
            Err(_) => self.errors += 1,
        }
        self.next_ns = now_ns.saturating_add(self.period_ns);
    }

    /// Whether `READY=1` was sent.
    pub fn ready_sent(&self) -> bool {
        self.ready_sent
    }

    /// Whether the watchdog is armed.
    pub fn watchdog_armed(&self) -> bool {
        self.watchdog.is_some()
    }

    /// Ping period \[ns\] (0 when unarmed).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// `WATCHDOG=1` datagrams sent / failed.
    pub fn pings(&self) -> (u64, u64) {
        (self.sent, self.errors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};

    // The runtime's unit-test binary counts allocations per thread (the
    // allocator only forwards to `System`).
    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    #[test]
    fn armed_tick_allocates_nothing() {
        let path = std::env::temp_dir().join(format!("haptop-notify-a-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let mut n = Notifier::disabled();
        n.watchdog = Some(connect_notify_socket(path.to_str().unwrap()).unwrap());
        n.period_ns = 10;
        let allocs = count_allocations(|| {
            for t in 0..10_000u64 {
                n.tick(t);
            }
        });
        assert_eq!(allocs, 0);
        // Every 10 ns of 10 000: 1000 due; the unread queue fills, so some
        // sends fail (counted, not blocking).
        let (sent, failed) = n.pings();
        assert_eq!(sent + failed, 1000);
        assert!(sent > 0);
        drop(rx);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn ping_period_is_half_the_watchdog_interval() {
        assert_eq!(
            ping_period_ns(Some("2000000"), None, 7),
            Some(1_000_000_000)
        );
        assert_eq!(
            ping_period_ns(Some("2000000"), Some("7"), 7),
            Some(1_000_000_000)
        );
    }

    #[test]
    fn ping_period_off_for_other_pid_zero_or_garbage() {
        assert_eq!(ping_period_ns(None, None, 7), None);
        assert_eq!(ping_period_ns(Some("0"), None, 7), None);
        assert_eq!(ping_period_ns(Some("2s"), None, 7), None);
        assert_eq!(ping_period_ns(Some("1000"), Some("8"), 7), None);
        assert_eq!(ping_period_ns(Some("1000"), Some("x"), 7), None);
    }

    #[test]
    fn tick_sends_at_the_period_and_not_between() {
        let dir = std::env::temp_dir().join(format!("haptop-notify-{}", std::process::id()));
        let _ = std::fs::remove_file(&dir);
        let rx = UnixDatagram::bind(&dir).unwrap();
        rx.set_nonblocking(true).unwrap();
        let mut n = Notifier::disabled();
        n.watchdog = Some(connect_notify_socket(dir.to_str().unwrap()).unwrap());
        n.period_ns = 100;
        n.next_ns = 1_000;
        for t in (1_000..1_350).step_by(10) {
            n.tick(t);
        }
        // Due at 1000, 1100, 1200, 1300.
        assert_eq!(n.pings(), (4, 0));
        let mut buf = [0u8; 64];
        let mut got = 0;
        while let Ok(len) = rx.recv(&mut buf) {
            assert_eq!(&buf[..len], WATCHDOG_MSG);
            got += 1;
        }
        assert_eq!(got, 4);
        let _ = std::fs::remove_file(&dir);
    }

    #[test]
    fn abstract_socket_address_connects() {
        let name = format!("haptop-notify-test-{}", std::process::id());
        use std::os::linux::net::SocketAddrExt;
        let a = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let rx = UnixDatagram::bind_addr(&a).unwrap();
        let tx = connect_notify_socket(&format!("@{name}")).unwrap();
        tx.send(b"READY=1\n").unwrap();
        let mut buf = [0u8; 16];
        let len = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\n");
    }
}
