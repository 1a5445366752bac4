//! The Hokuyo UTM-30LN laser driver (paper §4.1: 1080 points per scan, up to
//! 30 m, a 270° window, 40 Hz; the scans feed the laser projection of §4.2
//! and the obstacle features of Eq. (7)–(8) and (10)–(13)).
//!
//! * [`codec`] — SCIP 2.0 on the wire: checksums, 2/3/4-character
//!   encodings, the reply encoders the emulator uses, the 24-bit timestamp
//!   unwrapper and the streaming block decoder that yields only verified
//!   scans.
//! * [`driver`] — the connect-and-stream state machine (QT, SCIP2.0, TM2,
//!   drain, VV/PP/II, TM0/TM1×N/TM2, BM, MD), fault counting and reconnect
//!   with backoff. One step function, [`driver::Driver::step`].
//! * [`timesync`] — sensor-to-host clock offset (TM1 midpoints) and drift
//!   (arrival envelope), so every scan carries its acquisition time.
//! * [`output`] — what the process publishes: the `LaserScan` sample of a
//!   scan and the health sample's fault bits.
//! * [`port`] — the thin I/O shell on a `serialport` device.
//! * [`inproc`] — the same driver and shell decisions on an in-memory line
//!   to a pure device model (the in-process flight's Hokuyo emulator).
//! * [`pty`] — a pseudo-terminal for device emulators (used by `sim`).
//!
//! Everything but [`port`] and [`pty`] is pure: no I/O, no clock, no
//! threads, and no allocation per scan (`tests/alloc.rs`).

pub mod codec;
pub mod driver;
pub mod inproc;
pub mod output;
pub mod port;
pub mod pty;
pub mod timesync;
