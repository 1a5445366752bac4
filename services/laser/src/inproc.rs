//! The driver on an in-memory serial line to a pure device model (the
//! in-process flight's Hokuyo emulator): the same [`Driver::step`] as the
//! process, with the decisions of the I/O shell ([`crate::port::run`]: when
//! to open, what an unplug is, the host-freeze excuse) and of the process
//! ([`crate::output`]: the published sample), without a port, a clock or a
//! thread. Deterministic; no allocation after [`InProcessPort::new`].
//!
//! Call [`InProcessPort::cycle`] once per shell cycle of simulated time
//! (the process's shell cycles every read timeout, `PortOptions::
//! read_timeout_ms`, 2 ms by default, or sooner when bytes arrive). What
//! the driver writes in one cycle reaches the device at that cycle's time
//! and its reply is read in the next cycle: one cycle of line latency per
//! round trip, as a USB serial line has about a millisecond.

use crate::driver::{host_freeze_ns, Driver, Event, Link, StampedScan};
use crate::output::fill_laser_scan;
use ipc_types::LaserScan;

/// A device on the serial line, answering as the sensor does (the sim's
/// `hokuyo::Emulator` is one: `input`, `poll`, `link_up`).
pub trait Device {
    /// The host wrote `bytes` at `t_ns`: the device's reply bytes (valid
    /// until the next call).
    fn input(&mut self, bytes: &[u8], t_ns: u64) -> &[u8];
    /// What the device sends on its own by `t_ns` (the scans of a running
    /// stream), valid until the next call.
    fn poll(&mut self, t_ns: u64) -> &[u8];
    /// True while the device is plugged in at `t_ns` (opening succeeds and
    /// the line carries bytes).
    fn connected(&self, t_ns: u64) -> bool;
}

/// Bytes the driver writes within one cycle at most (a command is at most
/// 32 bytes; the driver writes one or two per step).
const TX_CAP: usize = 256;

/// The line's host end, as the driver's [`Link`].
struct Wire {
    tx: [u8; TX_CAP],
    tx_len: usize,
    tx_dropped: u64,
    /// Time of the first byte written this cycle.
    tx_t_ns: u64,
    now_ns: u64,
    close: bool,
    scan: Box<LaserScan>,
    published: u64,
}

impl Link for Wire {
    fn send(&mut self, bytes: &[u8]) {
        if self.tx_len == 0 {
            self.tx_t_ns = self.now_ns;
        }
        let n = bytes.len().min(TX_CAP - self.tx_len);
        self.tx[self.tx_len..self.tx_len + n].copy_from_slice(&bytes[..n]);
        self.tx_len += n;
        self.tx_dropped += (bytes.len() - n) as u64;
    }

    fn publish(&mut self, scan: &StampedScan) {
        fill_laser_scan(scan, &mut self.scan);
        self.published += 1;
        // the publisher's sequence number: the n-th sample published
        self.scan.seq = self.published;
    }

    fn close(&mut self) {
        // what was written before is on the line already
        self.close = true;
    }
}

/// The driver's serial port and scan publisher, in memory.
pub struct InProcessPort {
    wire: Wire,
    open: bool,
    read_timeout_ns: u64,
    /// Time of the last cycle (for the freeze excuse); `None` before the
    /// first.
    last_read_ns: Option<u64>,
}

impl InProcessPort {
    /// A closed port whose shell cycles every `read_timeout_ns` \[ns\]
    /// (the process's `PortOptions::read_timeout_ms`): a cycle that comes
    /// later than that by more than [`crate::driver::HOST_FREEZE_MARGIN_NS`]
    /// is a host freeze (a stopped process) and is excused, as the process
    /// does.
    pub fn new(read_timeout_ns: u64) -> Self {
        Self {
            wire: Wire {
                tx: [0; TX_CAP],
                tx_len: 0,
                tx_dropped: 0,
                tx_t_ns: 0,
                now_ns: 0,
                close: false,
                scan: Box::new(LaserScan::zeroed()),
                published: 0,
            },
            open: false,
            read_timeout_ns,
            last_read_ns: None,
        }
    }

    /// One shell cycle at `now_ns`: opens the port when the driver's backoff
    /// says so (an unplugged device fails to open), turns an unplug into an
    /// I/O fault, delivers what the driver wrote last cycle and the
    /// device's reply, then the device's own bytes (or a tick). Returns the
    /// scans published in this cycle (each one is a `LASER_SCAN_READY`
    /// event of the process); [`latest`](Self::latest) holds the newest.
    pub fn cycle(&mut self, driver: &mut Driver, dev: &mut impl Device, now_ns: u64) -> u32 {
        let before = self.wire.published;
        self.wire.now_ns = now_ns;
        if !self.open {
            // a closed port's cycle is not a read: the next read's cycle
            // is measured from here, as `port::run` does
            self.last_read_ns = Some(now_ns);
            if driver.wants_open(now_ns) {
                if dev.connected(now_ns) {
                    self.open = true;
                    self.wire.close = false;
                    self.wire.tx_len = 0;
                    driver.step(Event::Opened, now_ns, &mut self.wire);
                } else {
                    driver.step(Event::OpenFailed, now_ns, &mut self.wire);
                }
            }
            self.settle(driver, dev);
            return (self.wire.published - before) as u32;
        }
        if let Some(last) = self.last_read_ns {
            let frozen = host_freeze_ns(now_ns.saturating_sub(last), self.read_timeout_ns);
            if frozen > 0 {
                driver.excuse(frozen);
            }
        }
        self.last_read_ns = Some(now_ns);
        if !dev.connected(now_ns) {
            driver.step(Event::IoError, now_ns, &mut self.wire);
            // the line is gone, and what was written with it
            self.open = false;
            self.wire.tx_len = 0;
            return (self.wire.published - before) as u32;
        }
        if self.wire.tx_len > 0 {
            let n = self.wire.tx_len;
            let reply = dev.input(&self.wire.tx[..n], self.wire.tx_t_ns);
            self.wire.tx_len = 0;
            if !reply.is_empty() {
                driver.step(Event::Bytes(reply), now_ns, &mut self.wire);
            }
        }
        if self.open_after(driver) {
            let bytes = dev.poll(now_ns);
            if bytes.is_empty() {
                driver.step(Event::Tick, now_ns, &mut self.wire);
            } else {
                driver.step(Event::Bytes(bytes), now_ns, &mut self.wire);
            }
        }
        self.settle(driver, dev);
        (self.wire.published - before) as u32
    }

    /// Stop (the process's SIGTERM): the driver sends `QT` (delivered to the
    /// device at once) and stays closed.
    pub fn shutdown(&mut self, driver: &mut Driver, dev: &mut impl Device, now_ns: u64) {
        self.wire.now_ns = now_ns;
        driver.step(Event::Shutdown, now_ns, &mut self.wire);
        self.settle(driver, dev);
    }

    /// Whether the port is still open after the driver's last step.
    fn open_after(&self, driver: &Driver) -> bool {
        self.open && !self.wire.close && driver.port_open()
    }

    /// The port follows the driver: closed when it closed it, after what
    /// it wrote before reached the device (the reply is lost with the port).
    fn settle(&mut self, driver: &Driver, dev: &mut impl Device) {
        if self.open && !self.open_after(driver) {
            if self.wire.tx_len > 0 && dev.connected(self.wire.tx_t_ns) {
                let n = self.wire.tx_len;
                let _ = dev.input(&self.wire.tx[..n], self.wire.tx_t_ns);
            }
            self.open = false;
            self.wire.tx_len = 0;
        }
    }

    /// The newest `LaserScan` published (exactly the process's sample;
    /// `seq` = scans published), `None` before the first.
    pub fn latest(&self) -> Option<&LaserScan> {
        (self.wire.published > 0).then_some(&*self.wire.scan)
    }

    /// Scans published since creation.
    pub fn published(&self) -> u64 {
        self.wire.published
    }

    /// True while the port is open.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Bytes the driver wrote that did not fit the line's buffer (a bug if
    /// ever non-zero: every command fits).
    pub fn tx_dropped(&self) -> u64 {
        self.wire.tx_dropped
    }
}
