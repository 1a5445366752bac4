//! A small bounded ring from Zenoh's callback threads to the bridge thread.
//!
//! iceoryx2 ports are not `Sync` and belong to the bridge thread; Zenoh
//! delivers samples on its own runtime threads. The subscriber callback
//! stamps the arrival time (CLOCK_MONOTONIC, for the clock sync and the
//! latency), copies the payload into a preallocated slot and wakes the
//! bridge thread; the bridge pops it. Capacity is fixed ([`RX_CAPACITY`]);
//! when full the OLDEST entry is overwritten (newest data wins, as
//! everywhere in haptop) and counted. No allocation after `new`.

use crate::wire::{WireBuf, MAX_WIRE_BYTES};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// Slots of the ring (≥ 60 ms of the 1 kHz setpoint stream).
pub const RX_CAPACITY: usize = 64;

/// One received payload.
#[derive(Clone)]
pub struct RxSlot {
    /// Local CLOCK_MONOTONIC at arrival in the callback \[ns\].
    pub rx_ns: u64,
    /// Index of the stream (key) it arrived on (`Stream::ALL` index).
    pub stream: u8,
    /// Payload length \[bytes\]; more than [`MAX_WIRE_BYTES`] = oversize (not
    /// copied).
    pub len: usize,
    /// The payload's first `len` bytes.
    pub buf: WireBuf,
}

impl Default for RxSlot {
    fn default() -> Self {
        Self {
            rx_ns: 0,
            stream: 0,
            len: 0,
            buf: [0; MAX_WIRE_BYTES],
        }
    }
}

impl RxSlot {
    /// The payload, or `None` when it was oversize.
    pub fn payload(&self) -> Option<&[u8]> {
        (self.len <= MAX_WIRE_BYTES).then(|| &self.buf[..self.len])
    }
}

struct Inner {
    slots: Box<[RxSlot]>,
    head: usize,
    len: usize,
    overwritten: u64,
    pushed: u64,
}

/// The ring (see the module doc).
pub struct RxRing {
    inner: Mutex<Inner>,
    cv: Condvar,
}

impl Default for RxRing {
    fn default() -> Self {
        Self::new()
    }
}

impl RxRing {
    /// A ring of [`RX_CAPACITY`] slots.
    pub fn new() -> Self {
        Self {
            inner: Mutex::new(Inner {
                slots: vec![RxSlot::default(); RX_CAPACITY].into_boxed_slice(),
                head: 0,
                len: 0,
                overwritten: 0,
                pushed: 0,
            }),
            cv: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // nothing panics while holding it; a poisoned lock still holds
        // consistent indices
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Stores a payload of `len` bytes arriving on `stream` at `rx_ns`;
    /// `fill` copies it into the slot's buffer (called only when it fits)
    /// and returns how many bytes it wrote. Wakes the bridge.
    pub fn push_with(
        &self,
        stream: u8,
        rx_ns: u64,
        len: usize,
        fill: impl FnOnce(&mut [u8]) -> usize,
    ) {
        {
            let mut g = self.lock();
            let cap = g.slots.len();
            if g.len == cap {
                g.head = (g.head + 1) % cap;
                g.len -= 1;
                g.overwritten += 1;
            }
            let idx = (g.head + g.len) % cap;
            let slot = &mut g.slots[idx];
            slot.rx_ns = rx_ns;
            slot.stream = stream;
            slot.len = if len <= MAX_WIRE_BYTES {
                fill(&mut slot.buf[..len]).min(len)
            } else {
                len
            };
            g.len += 1;
            g.pushed += 1;
        }
        self.cv.notify_one();
    }

    /// Moves the oldest entry into `out`; `false` when empty.
    pub fn pop(&self, out: &mut RxSlot) -> bool {
        let mut g = self.lock();
        if g.len == 0 {
            return false;
        }
        let h = g.head;
        let slot = &g.slots[h];
        out.rx_ns = slot.rx_ns;
        out.stream = slot.stream;
        out.len = slot.len;
        if slot.len <= MAX_WIRE_BYTES {
            out.buf[..slot.len].copy_from_slice(&slot.buf[..slot.len]);
        }
        let cap = g.slots.len();
        g.head = (h + 1) % cap;
        g.len -= 1;
        true
    }

    /// Blocks until an entry is available or `timeout` passed.
    pub fn wait(&self, timeout: Duration) {
        let g = self.lock();
        if g.len == 0 && !timeout.is_zero() {
            let _ = self.cv.wait_timeout_while(g, timeout, |i| i.len == 0);
        }
    }

    /// Entries overwritten because the bridge fell behind (count).
    pub fn overwritten(&self) -> u64 {
        self.lock().overwritten
    }

    /// Entries pushed (count).
    pub fn pushed(&self) -> u64 {
        self.lock().pushed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_overwrite_oldest_and_oversize() {
        let r = RxRing::new();
        let mut s = RxSlot::default();
        assert!(!r.pop(&mut s));
        for k in 0..(RX_CAPACITY + 3) {
            r.push_with(1, k as u64, 2, |b| {
                b.copy_from_slice(&[k as u8, 7]);
                2
            });
        }
        assert_eq!(r.overwritten(), 3);
        assert!(r.pop(&mut s));
        assert_eq!((s.rx_ns, s.payload()), (3, Some(&[3u8, 7][..])));
        r.push_with(2, 99, MAX_WIRE_BYTES + 1, |_| unreachable!());
        let mut n = 1;
        while r.pop(&mut s) {
            n += 1;
        }
        assert_eq!(n, RX_CAPACITY + 1);
        assert_eq!(s.payload(), None);
        assert_eq!(s.stream, 2);
    }

    #[test]
    fn wait_wakes_on_push() {
        let r = std::sync::Arc::new(RxRing::new());
        let r2 = r.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            r2.push_with(0, 1, 0, |_| 0);
        });
        let t0 = std::time::Instant::now();
        r.wait(Duration::from_secs(10));
        assert!(t0.elapsed() < Duration::from_secs(5));
        t.join().unwrap();
        let mut s = RxSlot::default();
        assert!(r.pop(&mut s));
    }
}
