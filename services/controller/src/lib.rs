//! Position controller of the slave UAV: the saturated thrust-vector law (24)
//! and its thrust/direction split (18)/(19).
//!
//! The paper's control law (Sec. 3.2, 4.5) treats the vehicle, once its LL
//! autopilot tracks a thrust direction (19), as a fully actuated point mass
//! with the model (15a), `m ẍ = −T R e3 + m g e3` (NED, body FRD: the thrust
//! acts along −body z, `η = R e3` is the body z axis in NED). With
//!
//! ```text
//! x̃ = x − x_d,   x̃̇ = ẋ − ẋ_d
//! γ = sat_Δp(k_p x̃) + sat_Δv(k_d x̃̇) + g e3 − ẍ_d          (24)
//! T = m |γ|,  η_d = γ / |γ|                                    (18)/(19)
//! ```
//!
//! and `η = η_d`, the closed loop is `ẍ̃ = −sat_Δp(k_p x̃) − sat_Δv(k_d x̃̇)`:
//! globally asymptotically stable (Proposition 1; Lyapunov function
//! `V = ∫₀^|x̃| sat_Δp(k_p s) ds + ½|x̃̇|²`, `V̇ = −x̃̇ᵀ sat_Δv(k_d x̃̇) ≤ 0`).
//!
//! Safety additions (not in the paper, documented on [`CtrlParams`]): the
//! vertical component of `γ` is kept at least `gamma_z_min_mps2` (so `γ ≠ 0`,
//! an assumption of Proposition 1), `η_d` is limited to a cone of
//! `tilt_max_deg` around `e3` by shrinking the horizontal part of `γ` (altitude
//! has priority), and `T ≤ thrust_max_n`.
//!
//! The service's whole cycle, with its input ages, fallbacks (hold, level
//! hover) and fault bits, is [`CtrlState::step`] (module `service`): what the
//! `haptop-controller` process and the in-process flight both run.
//!
//! Everything here is pure: no I/O, no clock, no heap allocation in [`step`]
//! and [`CtrlState::step`].

use haptop_config_schema as cs;
use haptop_core::{a3, finite3, sat3, v3, UnitQuaternion, Vector3, G_MPS2};

/// Parameters of the position controller (24).
///
/// The gains come from pole placement on the hover-linearised point mass
/// `ẍ̃ = −k_p x̃ − k_d x̃̇` (per axis, unsaturated), characteristic polynomial
/// `s² + k_d s + k_p`. The defaults place a double pole at `s = −2.5 rad/s`
/// (`k_p = 6.25 s⁻², k_d = 5 s⁻¹`, the paper's critically damped choice
/// `k_d = 2 √k_p`, Sec. 4.5): position time constant 0.4 s, against ≈ 0.085 s
/// for the Flybox LL autopilot's thrust-direction loop (19) and 0.025 s for
/// its rate loop (17) — the time-scale separation of Sec. 4.5. The pole is
/// chosen so that a sudden stop from 0.5 m/s (x_d frozen, zero velocity)
/// deviates < 10 cm and a 3 m/s wind (0.6 m/s² of drag) leaves < 10 cm of
/// steady error (there is no integrator in (24)).
///
/// `mass_kg` and `thrust_max_n` belong to the vehicle. The defaults are only a
/// placeholder for a 1.5 kg vehicle with `T_max = 1.8 m g`; the integrator must
/// fill them from the vehicle's model (in-process sim: `sim::vehicle::VehicleParams`)
/// or from the vehicle's configuration (see [`CtrlParams::for_vehicle`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CtrlParams {
    /// Vehicle mass `m` \[kg\]. Range (0.05, 50]. Default 1.5 (placeholder, fill from the vehicle).
    pub mass_kg: f64,
    /// Position gain `k_p` of (24) \[1/s²\]. Range (0, 100]. Default 6.25 (double pole at −2.5 rad/s).
    pub k_p_per_s2: f64,
    /// Velocity (damping) gain `k_d` of (24) \[1/s\]. Range (0, 50]. Default 5.0 (= 2 √k_p).
    pub k_d_per_s: f64,
    /// Saturation `Δ_p` of the position term of (24) \[m/s²\]. Range (0, 50]. Default 3.0.
    /// With `Δ_v > Δ_p` a large position error is closed at a velocity error
    /// of at most `Δ_p / k_d` (0.6 m/s by default), without overshoot.
    pub delta_p_mps2: f64,
    /// Saturation `Δ_v` of the velocity term of (24) \[m/s²\]. Range (0, 50]. Default 4.0.
    /// `Δ_p + Δ_v` (7 m/s²) stays below the Flybox's vertical thrust margin
    /// (`T_max/m − g ≈ 7.9 m/s²`).
    pub delta_v_mps2: f64,
    /// Safety addition: `η_d` is limited to a cone of this half-angle around
    /// `e3` \[deg\]. Range (0, 80]; sensible 15–45. Default 35.
    pub tilt_max_deg: f64,
    /// Maximum total thrust the vehicle can produce \[N\]. `T` is clamped to it.
    /// Range (m g, 20 m g]. Default 26.5 (placeholder, fill from the vehicle).
    pub thrust_max_n: f64,
    /// Normalised thrust at hover, for MAVLink `SET_ATTITUDE_TARGET`
    /// \[1\] (dimensionless, 0 = no thrust, 1 = full throttle). Range
    /// \[0.05, 0.95\]. Default 0.5. The normalised thrust is
    /// `thrust_norm = hover_thrust_norm · T / (m g)`, clamped to \[0, 1\]: a
    /// linear thrust model through the hover point, exact at hover (as PX4's
    /// `MPC_THR_HOVER`); the LL autopilot maps it back to newtons with the same
    /// constant.
    pub hover_thrust_norm: f64,
    /// Safety addition: the vertical component of `γ` (NED, down positive,
    /// i.e. the upward specific thrust) is kept at least this \[m/s²\], so
    /// that `γ ≠ 0` (Proposition 1) and the commanded downward acceleration
    /// never exceeds `g − gamma_z_min_mps2`. Range \[0.5, g). Default 2.0.
    pub gamma_z_min_mps2: f64,
}

impl Default for CtrlParams {
    fn default() -> Self {
        Self {
            mass_kg: 1.5,
            k_p_per_s2: 6.25,
            k_d_per_s: 5.0,
            delta_p_mps2: 3.0,
            delta_v_mps2: 4.0,
            tilt_max_deg: 35.0,
            thrust_max_n: 26.5,
            hover_thrust_norm: 0.5,
            gamma_z_min_mps2: 2.0,
        }
    }
}

impl CtrlParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "controller";

    /// The rows of `[controller]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!(
            "mass_kg",
            "kg",
            cs::oc(0.05, 50.0),
            "vehicle mass m (default: vehicle.mass_kg)",
            mass_kg
        ),
        cs::param_f!(
            "k_p_per_s2",
            "1/s^2",
            cs::oc(0.0, 100.0),
            "position gain k_p of (24)",
            k_p_per_s2
        ),
        cs::param_f!(
            "k_d_per_s",
            "1/s",
            cs::oc(0.0, 50.0),
            "velocity gain k_d of (24)",
            k_d_per_s
        ),
        cs::param_f!(
            "delta_p_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "saturation of the position term of (24)",
            delta_p_mps2
        ),
        cs::param_f!(
            "delta_v_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "saturation of the velocity term of (24)",
            delta_v_mps2
        ),
        cs::param_f!(
            "tilt_max_deg",
            "deg",
            cs::oc(0.0, 80.0),
            "tilt cone half-angle",
            tilt_max_deg
        ),
        cs::param_f!(
            "thrust_max_n",
            "N",
            cs::oc(0.0, 10000.0),
            "maximum total thrust (in (m g, 20 m g]; default from the vehicle)",
            thrust_max_n
        ),
        cs::param_f!(
            "hover_thrust_norm",
            "1",
            cs::cc(0.05, 0.95),
            "normalised hover thrust for SET_ATTITUDE_TARGET",
            hover_thrust_norm
        ),
        cs::param_f!(
            "gamma_z_min_mps2",
            "m/s^2",
            cs::r(0.5, false, 9.81, true),
            "least upward specific thrust",
            gamma_z_min_mps2
        ),
    ];
}

fn check_range(
    name: &str,
    v: f64,
    lo: f64,
    lo_incl: bool,
    hi: f64,
    unit: &str,
) -> Result<(), String> {
    let lo_ok = if lo_incl { v >= lo } else { v > lo };
    if v.is_finite() && lo_ok && v <= hi {
        Ok(())
    } else {
        let open = if lo_incl { '[' } else { '(' };
        Err(format!(
            "{name} = {v} {unit} is out of range: allowed {open}{lo}, {hi}]"
        ))
    }
}

impl CtrlParams {
    /// The defaults, with the vehicle's mass \[kg\] and maximum thrust \[N\].
    pub fn for_vehicle(mass_kg: f64, thrust_max_n: f64) -> Self {
        Self {
            mass_kg,
            thrust_max_n,
            ..Self::default()
        }
    }

    /// Rejects non-finite and out-of-range values; the message names the
    /// field and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check_range("mass_kg", self.mass_kg, 0.05, false, 50.0, "kg")?;
        check_range("k_p_per_s2", self.k_p_per_s2, 0.0, false, 100.0, "1/s^2")?;
        check_range("k_d_per_s", self.k_d_per_s, 0.0, false, 50.0, "1/s")?;
        check_range("delta_p_mps2", self.delta_p_mps2, 0.0, false, 50.0, "m/s^2")?;
        check_range("delta_v_mps2", self.delta_v_mps2, 0.0, false, 50.0, "m/s^2")?;
        check_range("tilt_max_deg", self.tilt_max_deg, 0.0, false, 80.0, "deg")?;
        let w = self.mass_kg * G_MPS2;
        check_range(
            "thrust_max_n",
            self.thrust_max_n,
            w,
            false,
            20.0 * w,
            "N (m g .. 20 m g)",
        )?;
        check_range(
            "hover_thrust_norm",
            self.hover_thrust_norm,
            0.05,
            true,
            0.95,
            "",
        )?;
        if !(self.gamma_z_min_mps2.is_finite()
            && self.gamma_z_min_mps2 >= 0.5
            && self.gamma_z_min_mps2 < G_MPS2)
        {
            return Err(format!(
                "gamma_z_min_mps2 = {} m/s^2 is out of range: allowed [0.5, {G_MPS2})",
                self.gamma_z_min_mps2
            ));
        }
        Ok(())
    }
}

/// One controller input sample. All vectors NED.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CtrlInput {
    /// Measured position `x` \[m\].
    pub x_m: [f64; 3],
    /// Measured velocity `ẋ` \[m/s\].
    pub v_mps: [f64; 3],
    /// Reference position `x_d` (trajectory generator, (6)) \[m\].
    pub x_d_m: [f64; 3],
    /// Reference velocity `ẋ_d` \[m/s\].
    pub v_d_mps: [f64; 3],
    /// Reference acceleration `ẍ_d` \[m/s²\].
    pub a_d_mps2: [f64; 3],
    /// Desired yaw `ψ_d` \[rad\] (ZYX Euler yaw of body FRD → NED).
    pub yaw_d_rad: f64,
}

/// The controller's output: the thrust vector and the attitude target sent to
/// the LL autopilot (MAVLink `SET_ATTITUDE_TARGET`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeTarget {
    /// Desired attitude, body FRD → NED, unit quaternion (w, x, y, z): yaw =
    /// `yaw_d_rad`, body z along `eta_d`.
    pub q_d_wxyz: [f64; 4],
    /// Desired thrust direction `η_d = γ/|γ|` (NED unit vector; body z axis).
    pub eta_d: [f64; 3],
    /// The thrust vector per unit mass actually commanded, `T η_d / m`
    /// \[m/s²\] (NED): `γ` of (24) after the safety limits.
    pub gamma_mps2: [f64; 3],
    /// Total thrust `T = m |γ|` \[N\], in \[0, thrust_max_n\].
    pub thrust_n: f64,
    /// `hover_thrust_norm · T / (m g)` clamped to \[0, 1\] \[1\].
    pub thrust_norm: f64,
    /// Yaw of `q_d_wxyz` \[rad\].
    pub yaw_d_rad: f64,
    /// True when an input was non-finite; the output is then the level hover
    /// target (`η_d = e3`, `T = m g`, yaw = `yaw_d_rad` if finite, else 0).
    pub input_fault: bool,
    /// True when a safety limit (tilt cone, `gamma_z_min_mps2` or
    /// `thrust_max_n`) changed `γ` of (24).
    pub limited: bool,
}

impl AttitudeTarget {
    /// Level hover target of (18)/(19) with `γ = g e3`: `η_d = e3`, `T = m g`, the given yaw \[rad\]
    /// (0 if non-finite). `input_fault` and `limited` are false.
    pub fn level_hover(p: &CtrlParams, yaw_rad: f64) -> Self {
        let yaw = if yaw_rad.is_finite() { yaw_rad } else { 0.0 };
        let m = if p.mass_kg.is_finite() && p.mass_kg > 0.0 {
            p.mass_kg
        } else {
            0.0
        };
        let thrust_n = m * G_MPS2;
        Self {
            q_d_wxyz: attitude_from_thrust_dir([0.0, 0.0, 1.0], yaw),
            eta_d: [0.0, 0.0, 1.0],
            gamma_mps2: [0.0, 0.0, G_MPS2],
            thrust_n,
            thrust_norm: thrust_norm(p, thrust_n),
            yaw_d_rad: yaw,
            input_fault: false,
            limited: false,
        }
    }
}

/// `hover_thrust_norm · T / (m g)` clamped to \[0, 1\], with `T` of (18); 0 for non-finite
/// values (the normalisation of `SET_ATTITUDE_TARGET`, see
/// [`CtrlParams::hover_thrust_norm`]).
pub fn thrust_norm(p: &CtrlParams, thrust_n: f64) -> f64 {
    let r = p.hover_thrust_norm * thrust_n / (p.mass_kg * G_MPS2);
    if r.is_finite() {
        r.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Eq. (24): γ = sat_Δp(k_p x̃) + sat_Δv(k_d x̃̇) + g e3 − ẍ_d, with x̃ = x − x_d;
/// (18)/(19): T = m|γ|, η_d = γ/|γ|.
///
/// With the model m ẍ = −T R e3 + m g e3 (15a) this gives
/// ẍ = −sat(k_p x̃) − sat(k_d x̃̇) + ẍ_d. Then the safety limits (see
/// [`CtrlParams`]): `γ_z ≥ gamma_z_min_mps2`, `η_d` within `tilt_max_deg` of
/// `e3` (the horizontal part of `γ` is shortened), `T ≤ thrust_max_n`.
///
/// NaN/inf input -> level hover target (η_d = e3, T = m g, yaw kept if finite,
/// else 0), `input_fault = true`. `p` is assumed valid
/// ([`CtrlParams::validate`]); even so the output is always finite.
/// No heap allocation.
pub fn step(p: &CtrlParams, inp: &CtrlInput) -> AttitudeTarget {
    let inputs_ok = finite3(&inp.x_m)
        && finite3(&inp.v_mps)
        && finite3(&inp.x_d_m)
        && finite3(&inp.v_d_mps)
        && finite3(&inp.a_d_mps2)
        && inp.yaw_d_rad.is_finite();
    if !inputs_ok {
        return AttitudeTarget {
            input_fault: true,
            ..AttitudeTarget::level_hover(p, inp.yaw_d_rad)
        };
    }

    let x_err = v3(inp.x_m) - v3(inp.x_d_m);
    let v_err = v3(inp.v_mps) - v3(inp.v_d_mps);
    let e3 = Vector3::new(0.0, 0.0, 1.0);
    // Eq. (24).
    let gamma_raw = sat3(p.k_p_per_s2 * x_err, p.delta_p_mps2)
        + sat3(p.k_d_per_s * v_err, p.delta_v_mps2)
        + G_MPS2 * e3
        - v3(inp.a_d_mps2);

    // Safety limits. Altitude first: the vertical (upward) specific thrust is
    // at least gamma_z_min; then the horizontal part is shortened so that the
    // tilt stays inside the cone.
    let mut gamma = gamma_raw;
    gamma.z = gamma.z.max(p.gamma_z_min_mps2);
    let tan_max = p.tilt_max_deg.to_radians().tan();
    let h = (gamma.x * gamma.x + gamma.y * gamma.y).sqrt();
    let h_max = gamma.z * tan_max;
    if h > h_max && h > 0.0 {
        let s = h_max / h;
        gamma.x *= s;
        gamma.y *= s;
    }
    let mut g_norm = gamma.norm();
    let thrust_limit_mps2 = p.thrust_max_n / p.mass_kg;
    if g_norm > thrust_limit_mps2 {
        gamma *= thrust_limit_mps2 / g_norm;
        g_norm = thrust_limit_mps2;
    }
    let limited = (gamma - gamma_raw).norm() > 1e-12 * (1.0 + gamma_raw.norm());

    // (18)/(19). g_norm ≥ gamma_z_min > 0 for valid parameters.
    let thrust_n = p.mass_kg * g_norm;
    if g_norm.is_nan() || g_norm <= 0.0 || !thrust_n.is_finite() || !finite3(&a3(&gamma)) {
        // Only reachable with invalid parameters: stay safe and finite.
        return AttitudeTarget {
            input_fault: true,
            ..AttitudeTarget::level_hover(p, inp.yaw_d_rad)
        };
    }
    let eta_d = gamma / g_norm;
    AttitudeTarget {
        q_d_wxyz: attitude_from_thrust_dir(a3(&eta_d), inp.yaw_d_rad),
        eta_d: a3(&eta_d),
        gamma_mps2: a3(&gamma),
        thrust_n,
        thrust_norm: thrust_norm(p, thrust_n),
        yaw_d_rad: inp.yaw_d_rad,
        input_fault: false,
        limited,
    }
}

/// Attitude target -> quaternion with body z = η_d and the given yaw (shared
/// by the controller and anyone building a SET_ATTITUDE_TARGET); the thrust
/// direction of (18)/(19).
///
/// Returns the body FRD → NED unit quaternion (w, x, y, z) `R = R_z(ψ) R_y(θ)
/// R_x(φ)` (ZYX Euler) whose third column `R e3` is `η_d` and whose ZYX yaw
/// is exactly `yaw_rad`: with `z' = R_z(−ψ) η_d`, `φ = asin(−z'_y)`,
/// `θ = atan2(z'_x, z'_z)`. `eta_d` need not be normalised. A zero or
/// non-finite `eta_d` is taken as `e3` (level), a non-finite yaw as 0. The only
/// singular direction, `η_d` horizontal and perpendicular to the heading
/// (`φ = ±90°`), is handled by the same formula (finite result).
/// No heap allocation.
pub fn attitude_from_thrust_dir(eta_d: [f64; 3], yaw_rad: f64) -> [f64; 4] {
    let yaw = if yaw_rad.is_finite() { yaw_rad } else { 0.0 };
    let mut z = v3(eta_d);
    let n = z.norm();
    if !n.is_finite() || n < 1e-12 {
        z = Vector3::new(0.0, 0.0, 1.0);
    } else {
        z /= n;
    }
    let (s, c) = yaw.sin_cos();
    // z' = R_z(-ψ) z
    let zx = c * z.x + s * z.y;
    let zy = -s * z.x + c * z.y;
    let zz = z.z;
    let roll = (-zy).clamp(-1.0, 1.0).asin();
    let pitch = zx.atan2(zz);
    let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    [q.w, q.i, q.j, q.k]
}

/// Convenience wrapper holding the parameters and the last finite yaw
/// reference, so that a non-finite `yaw_d_rad` keeps the last good yaw instead
/// of falling back to 0 (the pure [`step`] has no memory).
#[derive(Clone, Copy, Debug)]
pub struct Controller {
    /// The parameters (validated by [`Controller::new`]).
    pub params: CtrlParams,
    last_yaw_rad: f64,
    /// Number of steps with non-finite input since construction.
    pub input_faults: u64,
}

impl Controller {
    /// Validates `params`; the initial yaw reference \[rad\] is used until the
    /// first finite `yaw_d_rad`.
    pub fn new(params: CtrlParams, yaw0_rad: f64) -> Result<Self, String> {
        params.validate()?;
        Ok(Self {
            params,
            last_yaw_rad: if yaw0_rad.is_finite() { yaw0_rad } else { 0.0 },
            input_faults: 0,
        })
    }

    /// Eq. (24), (18)/(19) through [`step`]. A non-finite `yaw_d_rad` alone is
    /// replaced by the last finite one (position control continues) and
    /// reported (`input_fault = true`, counted); any other non-finite input
    /// gives the level hover target of [`step`] at the last good yaw.
    /// No heap allocation.
    pub fn step(&mut self, inp: &CtrlInput) -> AttitudeTarget {
        let mut i = *inp;
        if i.yaw_d_rad.is_finite() {
            self.last_yaw_rad = i.yaw_d_rad;
        } else {
            i.yaw_d_rad = self.last_yaw_rad;
        }
        let out = step(&self.params, &i);
        if out.input_fault || !inp.yaw_d_rad.is_finite() {
            self.input_faults += 1;
            return AttitudeTarget {
                input_fault: true,
                ..out
            };
        }
        out
    }
}

mod service;
pub use service::{AutopilotLink, CtrlInputs, CtrlOutputs, CtrlState, Hold};

#[cfg(test)]
mod tests;
