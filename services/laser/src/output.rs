//! What the driver process publishes, decided here rather than in its
//! shell, so the process (`src/main.rs`) and the in-process flight
//! ([`crate::inproc`]) publish the same: the `LaserScan` sample of each
//! verified scan (paper §4.1, the input of §4.2) and the fault bits of the
//! laser's health sample. Pure: no I/O, no clock, no allocation.

use crate::driver::{Driver, DriverState, StampedScan};
use ipc_types::{fault, LaserScan, MAX_BEAMS};

/// `LaserScan::rx_delay_us`: the host receipt of the scan's last byte after
/// its acquisition stamp \[µs\], saturated to the field (0 when the receipt
/// is not after the stamp: unknown).
pub fn rx_delay_us(t_acq_ns: u64, t_rx_ns: u64) -> u32 {
    (t_rx_ns.saturating_sub(t_acq_ns) / 1_000).min(u32::MAX as u64) as u32
}

/// Writes the `LaserScan` sample of the driver's scan `s` into `out`:
/// `t_ns` = the host acquisition time (the publisher keeps it: the age
/// every consumer judges is the scan's, not its arrival's), the geometry,
/// at most [`MAX_BEAMS`] ranges (the rest zeroed) and the receipt delay.
/// `seq` is left to the publisher.
pub fn fill_laser_scan(s: &StampedScan, out: &mut LaserScan) {
    out.t_ns = s.t_acq_ns;
    out.sensor_t_ms = s.sensor_t_ms;
    out.angle_min_rad = s.angle_min_rad;
    out.angle_increment_rad = s.angle_increment_rad;
    let n = (s.n_ranges as usize).min(MAX_BEAMS).min(s.ranges_mm.len());
    out.n_ranges = n as u32;
    out.rx_delay_us = rx_delay_us(s.t_acq_ns, s.t_rx_ns);
    out.ranges_mm[..n].copy_from_slice(&s.ranges_mm[..n]);
    out.ranges_mm[n..].fill(0);
}

/// The fault bits of the laser's health sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceHealth {
    faults_seen: u64,
}

impl DeviceHealth {
    /// No fault seen yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The bits for a health sample at `now_ns`: `DEVICE_STALE` while the
    /// driver is not streaming, when its last scan arrived longer ago than
    /// the driver's own stall limit ([`Driver::stall_limit_ns`]:
    /// `stall_periods` scan periods), or when the driver counted a fault
    /// since the previous call.
    pub fn fault_bits(&mut self, driver: &Driver, now_ns: u64) -> u32 {
        let faults = driver.counters().faults();
        let stale = driver.state() != DriverState::Streaming
            || now_ns.saturating_sub(driver.last_publish_ns()) > driver.stall_limit_ns();
        let new_fault = faults > self.faults_seen;
        self.faults_seen = faults;
        if stale || new_fault {
            fault::DEVICE_STALE
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::MAX_STEPS;

    #[test]
    fn rx_delay_is_the_receipt_after_the_acquisition_in_microseconds() {
        // a UTM-30LN scan: step 0 acquired, last byte in 20.4567 ms later
        assert_eq!(rx_delay_us(1_000_000_000, 1_020_456_700), 20_456);
        // a receipt not after the stamp (a clock mapping glitch): unknown
        assert_eq!(rx_delay_us(2_000, 1_000), 0);
        assert_eq!(rx_delay_us(5, 5), 0);
        // saturated to the field, never wrapped
        assert_eq!(rx_delay_us(0, u64::MAX), u32::MAX);
    }

    #[test]
    fn the_sample_carries_the_acquisition_time_and_clears_stale_ranges() {
        let mut s = StampedScan {
            t_acq_ns: 7_000_000_000,
            t_rx_ns: 7_019_000_000,
            seq: 3,
            sensor_t_ms: 4242,
            angle_min_rad: -2.0,
            angle_increment_rad: 0.004,
            n_ranges: 5,
            ranges_mm: [0; MAX_STEPS],
        };
        s.ranges_mm[..5].copy_from_slice(&[100, 200, 3, 40_000, 60_000]);
        let mut out = LaserScan::zeroed();
        out.ranges_mm.fill(9);
        out.seq = 77;
        fill_laser_scan(&s, &mut out);
        assert_eq!(out.t_ns, 7_000_000_000);
        assert_eq!(out.seq, 77, "the publisher's");
        assert_eq!(
            (out.sensor_t_ms, out.n_ranges, out.rx_delay_us),
            (4242, 5, 19_000)
        );
        assert_eq!((out.angle_min_rad, out.angle_increment_rad), (-2.0, 0.004));
        assert_eq!(&out.ranges_mm[..6], &[100, 200, 3, 40_000, 60_000, 0]);
        assert!(out.ranges_mm[5..].iter().all(|&r| r == 0));
        // more steps than the sample holds: cut to MAX_BEAMS
        s.n_ranges = MAX_STEPS as u32 + 10;
        fill_laser_scan(&s, &mut out);
        assert_eq!(out.n_ranges as usize, MAX_BEAMS.min(MAX_STEPS));
    }
}
