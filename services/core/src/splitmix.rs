//! splitmix64, the seedable generator of the fuzz and property tests (one
//! copy for every crate's tests): fast, reproducible from its seed, and
//! good enough to pick cases. Not for anything that must be unpredictable.

/// A splitmix64 generator over the `u64` state a type exposes. Implement
/// `state` and every other method comes with it.
pub trait SplitMix {
    /// The generator's state (any seed).
    fn state(&mut self) -> &mut u64;

    /// The next 64 random bits.
    fn next(&mut self) -> u64 {
        let s = self.state();
        *s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (0 when `n` is 0).
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    /// Uniform in `lo..=hi`.
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.below(hi - lo + 1)
    }
    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in `[lo, hi)`.
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform in `[lo, hi)`, single precision.
    fn f32_in(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Up to `max - 1` random bytes.
    fn bytes(&mut self, max: u64) -> Vec<u8> {
        let n = self.below(max);
        (0..n).map(|_| self.next() as u8).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::SplitMix;

    struct R(u64);
    impl SplitMix for R {
        fn state(&mut self) -> &mut u64 {
            &mut self.0
        }
    }

    #[test]
    fn reproducible_and_in_range() {
        // splitmix64's published first output for seed 0
        assert_eq!(R(0).next(), 0xE220_A839_7B1D_CDAF);
        let mut r = R(7);
        for _ in 0..10_000 {
            assert!(r.below(10) < 10);
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            let x = r.range(3, 5);
            assert!((3..=5).contains(&x));
            assert!(r.bytes(4).len() < 4);
        }
        assert_eq!(R(0).below(0), 0);
    }
}
