//! The thin I/O shell: runs a [`Driver`] on a serial device (`/dev/ttyACM0`
//! on the vehicle, a pty symlink in simulation) with the `serialport` crate.
//!
//! Each cycle reads with a short timeout (`read_timeout_ms`, default 2 ms),
//! gives the bytes — stamped with the host clock right after the read
//! returned — to [`Driver::step`], and writes what the driver asks. EOF, a
//! read or write error, or a device that vanished become
//! [`Event::IoError`]; the port is dropped and reopened when the driver's
//! backoff says so, so a path that disappears and reappears (unplug, pty
//! recreated) is picked up again. On stop the driver sends `QT`.
//!
//! This is the only part of the crate that does I/O or reads a clock.

use crate::driver::{host_freeze_ns, Driver, Event, Link, StampedScan};
use std::io::{Read, Write};
use std::path::Path;
use std::time::Duration;

/// CLOCK_MONOTONIC \[ns\]: the time base of every `t_ns` in haptop (the
/// runtime's clock, re-exported for the shell's callers and the emulator).
pub use haptop_runtime::now_ns as monotonic_ns;

/// Options of the shell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortOptions {
    /// Bit rate set on the port \[bit/s\]. Ignored by USB CDC-ACM and ptys.
    /// Default 115 200.
    pub baud: u32,
    /// Read timeout per cycle \[ms\]: bounds the latency of timeouts and
    /// stall detection. Default 2 ms. Range 1…50.
    pub read_timeout_ms: u64,
}

impl Default for PortOptions {
    fn default() -> Self {
        Self {
            baud: 115_200,
            read_timeout_ms: 2,
        }
    }
}

/// What the shell reports back to its owner (the process main or a test).
pub trait PortHooks {
    /// A verified, stamped scan to publish.
    fn on_scan(&mut self, scan: &StampedScan);
    /// Called once per cycle with the driver (health reporting).
    fn on_cycle(&mut self, _driver: &Driver, _now_ns: u64) {}
}

struct ShellLink<'a, H: PortHooks> {
    port: &'a mut Option<serialport::TTYPort>,
    hooks: &'a mut H,
    failed: bool,
}

impl<H: PortHooks> Link for ShellLink<'_, H> {
    fn send(&mut self, bytes: &[u8]) {
        if let Some(p) = self.port.as_mut() {
            if p.write_all(bytes).is_err() {
                self.failed = true;
            }
        }
    }
    fn publish(&mut self, scan: &StampedScan) {
        self.hooks.on_scan(scan);
    }
    fn close(&mut self) {
        *self.port = None;
    }
}

/// Runs `driver` on `device` until `stop()` returns true (checked once per
/// cycle, i.e. every `read_timeout_ms` at most), then sends `QT` and closes
/// the port. `clock` gives CLOCK_MONOTONIC \[ns\] (normally
/// [`monotonic_ns`]).
pub fn run<H: PortHooks>(
    device: &Path,
    driver: &mut Driver,
    opts: PortOptions,
    clock: impl Fn() -> u64,
    stop: impl Fn() -> bool,
    hooks: &mut H,
) {
    let timeout = Duration::from_millis(opts.read_timeout_ms.clamp(1, 50));
    let mut port: Option<serialport::TTYPort> = None;
    let mut buf = [0u8; 4096];
    let path = device.to_string_lossy();
    let timeout_ns = timeout.as_nanos() as u64;
    let mut last_read = clock();
    while !stop() {
        let now = clock();
        if port.is_none() {
            if driver.wants_open(now) {
                let ev = match serialport::new(path.as_ref(), opts.baud)
                    .timeout(timeout)
                    .open_native()
                {
                    Ok(p) => {
                        port = Some(p);
                        Event::Opened
                    }
                    Err(_) => Event::OpenFailed,
                };
                step(driver, ev, clock(), &mut port, hooks);
            } else {
                std::thread::sleep(timeout);
            }
            hooks.on_cycle(driver, clock());
            last_read = clock();
            continue;
        }
        let read = match port.as_mut() {
            Some(p) => p.read(&mut buf),
            None => continue,
        };
        let now = clock();
        // a cycle far longer than the read timeout: the host froze us
        let frozen = host_freeze_ns(now.saturating_sub(last_read), timeout_ns);
        last_read = now;
        if frozen > 0 {
            driver.excuse(frozen);
        }
        match read {
            Ok(0) => step(driver, Event::IoError, now, &mut port, hooks),
            Ok(n) => step(driver, Event::Bytes(&buf[..n]), now, &mut port, hooks),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted
                ) =>
            {
                step(driver, Event::Tick, now, &mut port, hooks)
            }
            Err(_) => step(driver, Event::IoError, now, &mut port, hooks),
        }
        hooks.on_cycle(driver, now);
    }
    step(driver, Event::Shutdown, clock(), &mut port, hooks);
}

fn step<H: PortHooks>(
    driver: &mut Driver,
    ev: Event<'_>,
    now: u64,
    port: &mut Option<serialport::TTYPort>,
    hooks: &mut H,
) {
    let mut link = ShellLink {
        port,
        hooks,
        failed: false,
    };
    driver.step(ev, now, &mut link);
    if link.failed && ev != Event::Shutdown {
        driver.step(Event::IoError, now, &mut link);
        *link.port = None;
    }
    if !driver.port_open() {
        *link.port = None;
    }
}
