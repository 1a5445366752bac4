//! Pure math shared by every haptop algorithm crate.
//!
//! Nothing here allocates, blocks or performs I/O. Every function is a pure
//! function of its arguments, so it can run on a real-time path.

pub mod alloc_count;
pub mod splitmix;

pub use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};

/// Standard gravity \[m/s²\]. In NED, gravity is `+G_MPS2 * e3` (paper, eq. 2a).
pub const G_MPS2: f64 = 9.80665;

/// The classical saturation of the paper, below eq. (4):
/// `sat_Δ(x) = x · min(1, Δ/|x|)`.
///
/// It limits the norm of `x` to `delta` while keeping its direction. A zero
/// vector stays zero, and a non-finite or non-positive `delta` gives zero
/// (the safe output) rather than NaN.
pub fn sat3(x: Vector3<f64>, delta: f64) -> Vector3<f64> {
    if delta <= 0.0 || !delta.is_finite() {
        return Vector3::zeros();
    }
    let n = x.norm();
    if n > delta {
        x * (delta / n)
    } else {
        x
    }
}

/// [`sat3`] for planar vectors.
pub fn sat2(x: Vector2<f64>, delta: f64) -> Vector2<f64> {
    if delta <= 0.0 || !delta.is_finite() {
        return Vector2::zeros();
    }
    let n = x.norm();
    if n > delta {
        x * (delta / n)
    } else {
        x
    }
}

/// Checks that a parameter lies in `[lo, hi]` and is finite; the error names
/// the parameter, its value, its unit and the allowed range.
pub fn check_range(name: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), String> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(format!(
            "{name} = {value} {unit}: must be in [{lo}, {hi}] {unit}"
        ))
    }
}

/// Wraps an angle \[rad\] into `(-π, π]`.
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut r = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r += two_pi;
    }
    r
}

/// `[f64; 3]` (the IPC wire form) to a nalgebra vector.
#[inline]
pub fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// A nalgebra vector to `[f64; 3]` (the IPC wire form).
#[inline]
pub fn a3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// True when every component is finite.
#[inline]
pub fn finite3(a: &[f64; 3]) -> bool {
    a.iter().all(|x| x.is_finite())
}

/// `[w, x, y, z]` (the IPC wire form of a body→NED attitude) to a unit
/// quaternion, renormalised; the identity for a zero or non-finite one.
pub fn quat_wxyz(q: [f64; 4]) -> UnitQuaternion<f64> {
    let qq = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
    if qq.norm() <= 1e-9 || !q.iter().all(|v| v.is_finite()) {
        return UnitQuaternion::identity();
    }
    UnitQuaternion::from_quaternion(qq)
}

/// Yaw \[rad\] of a `[w, x, y, z]` body→NED attitude (see [`quat_wxyz`]).
pub fn yaw_of_wxyz(q: [f64; 4]) -> f64 {
    yaw_of(&quat_wxyz(q))
}

/// Yaw \[rad\] of a body-to-NED attitude (ZYX Euler convention).
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

/// Body-frame (FRD) position of a laser return.
///
/// Convention shared by the laser emulator and the avoidance service: the
/// Hokuyo's own frame is x forward, y left, z up, beam angles counter-clockwise
/// positive (SCIP: step AFRT is straight ahead, AMIN is at -135°, right-rear).
/// The scanner is mounted upright at the centre of mass, so a return at range
/// `r` \[m\] and angle `theta` \[rad\] lies at `(r cos θ, −r sin θ, 0)` in FRD.
#[inline]
pub fn beam_body_frd(range_m: f64, theta_rad: f64) -> Vector3<f64> {
    Vector3::new(range_m * theta_rad.cos(), -range_m * theta_rad.sin(), 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// sat keeps direction and never exceeds its bound.
        #[test]
        fn sat_bounds_norm_and_keeps_direction(x in -1e3..1e3f64, y in -1e3..1e3f64, z in -1e3..1e3f64, d in 1e-6..1e3f64) {
            let v = Vector3::new(x, y, z);
            let s = sat3(v, d);
            prop_assert!(s.norm() <= d * (1.0 + 1e-12));
            if v.norm() > 1e-9 {
                prop_assert!((s.normalize() - v.normalize()).norm() < 1e-9);
            }
            if v.norm() <= d { prop_assert_eq!(s, v); }
        }

        #[test]
        fn wrap_pi_in_range(a in -100.0..100.0f64) {
            let w = wrap_pi(a);
            prop_assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            prop_assert!(((a - w) / (2.0 * std::f64::consts::PI)).round() * 2.0 * std::f64::consts::PI - (a - w) < 1e-9);
        }
    }

    #[test]
    fn sat_degenerate_delta_is_zero() {
        assert_eq!(
            sat3(Vector3::new(1.0, 0.0, 0.0), f64::NAN),
            Vector3::zeros()
        );
        assert_eq!(sat3(Vector3::new(1.0, 0.0, 0.0), 0.0), Vector3::zeros());
    }
}
