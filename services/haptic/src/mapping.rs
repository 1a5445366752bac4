//! Joystick → UAV workspace mapping, Eq. (3).

use haptop_core::{a3, finite3, sat3, v3, Matrix3, Vector3};

use crate::HapticParams;

/// How far outside the position sphere \[m\] the handle still counts as
/// inside it for [`MapOut::in_sphere`], the "re-centred" flag the
/// supervisor needs to leave safe hover (and avoidance's fine positioning).
///
/// The local control (14) returns a released handle to the sphere from
/// outside along two real poles, with no overshoot (Proposition 2): it
/// reaches `|q_m| = r_*` only asymptotically, so with no tolerance a handle
/// nothing else pushes (the vehicle at rest on its frozen setpoint: F_err =
/// 0) never counts as re-centred, and safe hover never ends. At this
/// distance the centre of operation drifts at `K_v · 0.2 mm` (2 cm/s at the
/// default K_v = 100 /s), and the handle's fast pole (≈ 15 /s) ends that
/// drift within a fraction of a second.
pub const SPHERE_TOL_M: f64 = 2.0e-4;

/// The bounded part of Eq. (3): `q min(1, r_*/|q|)`, the handle position
/// clamped to the position sphere (this is `sat_{r_*}(q)`). Joystick frame \[m\].
#[inline]
pub fn sphere_clamp(q_m: &Vector3<f64>, r_star_m: f64) -> Vector3<f64> {
    sat3(*q_m, r_star_m)
}

/// Eq. (3): `Ψ_m(q) = K_v q max(0, 1 − r_*/|q|)`, the speed of the centre of
/// operation \[m/s, UAV frame\]. Zero inside the position sphere.
#[inline]
pub fn psi_m(q_m: &Vector3<f64>, k_v: &Vector3<f64>, r_star_m: f64) -> Vector3<f64> {
    k_v.component_mul(&(q_m - sphere_clamp(q_m, r_star_m)))
}

/// Jacobian `∂Ψ_m/∂q` of Eq. (3), used by the local control (14) \[1/s\].
///
/// Zero inside the sphere; outside, `K_v (I − (r_*/|q|)(I − q̂ q̂ᵀ))`: the full
/// `K_v` along the radius, `K_v (1 − r_*/|q|)` across it.
pub fn dpsi_m_dq(q_m: &Vector3<f64>, k_v: &Vector3<f64>, r_star_m: f64) -> Matrix3<f64> {
    let n = q_m.norm();
    if n.is_nan() || n <= r_star_m {
        return Matrix3::zeros();
    }
    let u = q_m / n;
    let j = Matrix3::identity() - (Matrix3::identity() - u * u.transpose()) * (r_star_m / n);
    Matrix3::from_diagonal(k_v) * j
}

/// Time derivative of [`sphere_clamp`] along `q̇` (needed for ẋ_r of Eq. (3)).
///
/// Inside: `q̇`. Outside: `(r_*/|q|)(I − q̂ q̂ᵀ) q̇` (only the tangential motion
/// moves the clamped point).
pub fn sphere_clamp_rate(q_m: &Vector3<f64>, qd_m: &Vector3<f64>, r_star_m: f64) -> Vector3<f64> {
    let n = q_m.norm();
    if n.is_nan() || n <= r_star_m {
        return *qd_m;
    }
    let u = q_m / n;
    (qd_m - u * u.dot(qd_m)) * (r_star_m / n)
}

/// Output of one [`Mapping::step`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapOut {
    /// Reference position x_r of the UAV, NED \[m\].
    pub x_r: [f64; 3],
    /// Reference velocity ẋ_r = K_m d/dt[q min(1, r_*/|q|)] + Ψ_m, NED \[m/s\].
    pub xd_r: [f64; 3],
    /// Ψ_m(q_m), the drift speed of the centre of operation, NED \[m/s\].
    pub psi_mps: [f64; 3],
    /// True when |q_m| ≤ r_* + [`SPHERE_TOL_M`]: the handle is in the
    /// position sphere, or so close to its surface that the centre of
    /// operation barely moves (the released handle's asymptotic rest).
    pub in_sphere: bool,
    /// True when the input was non-finite (or `dt_s` negative/non-finite):
    /// x_r is then held, ẋ_r = 0 and the state did not advance.
    pub fault: bool,
}

/// Eq. (3): the position-sphere mapping with a drifting centre of operation.
///
/// Holds x_c (the centre of operation) and the last x_r (held on faults).
#[derive(Debug, Clone)]
pub struct Mapping {
    k_m: Vector3<f64>,
    k_v: Vector3<f64>,
    r_star_m: f64,
    dt_max_s: f64,
    x_c: Vector3<f64>,
    x_r: Vector3<f64>,
}

impl Mapping {
    /// A mapping with centre of operation `x_c0` (NED \[m\]).
    ///
    /// A non-finite `x_c0` is replaced by the origin.
    pub fn new(p: &HapticParams, x_c0: [f64; 3]) -> Self {
        let x_c = if finite3(&x_c0) {
            v3(x_c0)
        } else {
            Vector3::zeros()
        };
        Self {
            k_m: v3(p.k_m),
            k_v: v3(p.k_v),
            r_star_m: p.r_star_m,
            dt_max_s: p.dt_max_s,
            x_c,
            x_r: x_c,
        }
    }

    /// Eq. (3): `x_r = K_m q_m min(1, r_*/|q_m|) + x_c`, `ẋ_c = Ψ_m(q_m) =
    /// K_v q_m max(0, 1 − r_*/|q_m|)`.
    ///
    /// x_c is advanced by explicit Euler over `dt_s` (clamped to `dt_max_s`)
    /// before x_r is formed, so x_r is continuous at |q_m| = r_* (Ψ_m vanishes
    /// there). ẋ_r is computed analytically from `qd_m`. Non-finite input or a
    /// negative `dt_s`: x_r held, ẋ_r = 0, `fault` set, no state change.
    pub fn step(&mut self, q_m: [f64; 3], qd_m: [f64; 3], dt_s: f64) -> MapOut {
        if !finite3(&q_m) || !finite3(&qd_m) || !dt_s.is_finite() || dt_s < 0.0 {
            return MapOut {
                x_r: a3(&self.x_r),
                in_sphere: false,
                fault: true,
                ..MapOut::default()
            };
        }
        let dt = dt_s.min(self.dt_max_s);
        let q = v3(q_m);
        let qd = v3(qd_m);
        let psi = psi_m(&q, &self.k_v, self.r_star_m);
        self.x_c += psi * dt;
        self.x_r = self.k_m.component_mul(&sphere_clamp(&q, self.r_star_m)) + self.x_c;
        let xd_r = self
            .k_m
            .component_mul(&sphere_clamp_rate(&q, &qd, self.r_star_m))
            + psi;
        MapOut {
            x_r: a3(&self.x_r),
            xd_r: a3(&xd_r),
            psi_mps: a3(&psi),
            in_sphere: q.norm() <= self.r_star_m + SPHERE_TOL_M,
            fault: false,
        }
    }

    /// Re-anchors Eq. (3) so that x_r equals `x_d` for the handle at `q_m`
    /// (after a safe hover: no setpoint jump): `x_c = x_d − K_m q_m min(1,
    /// r_*/|q_m|)`. Non-finite arguments are ignored (the mapping is kept).
    pub fn reanchor(&mut self, q_m: [f64; 3], x_d: [f64; 3]) {
        if !finite3(&q_m) || !finite3(&x_d) {
            return;
        }
        let off = self
            .k_m
            .component_mul(&sphere_clamp(&v3(q_m), self.r_star_m));
        let xd = v3(x_d);
        self.x_c = xd - off;
        // x_r is x_d itself, exactly; the next step recomputes it from x_c
        // (equal to x_d up to rounding).
        self.x_r = xd;
    }

    /// The centre of operation x_c, NED \[m\].
    pub fn x_c(&self) -> [f64; 3] {
        a3(&self.x_c)
    }

    /// The last reference position x_r, NED \[m\].
    pub fn x_r(&self) -> [f64; 3] {
        a3(&self.x_r)
    }
}
