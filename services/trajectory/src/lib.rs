//! Trajectory generator of the paper, Eqs. (4)(5)(6).
//!
//! The operator's reference `x_r` (joystick mapping, Eq. (3)) is turned into a
//! dynamically feasible setpoint `x_d, ẋ_d, ẍ_d` for the position controller
//! (Eq. (24)):
//!
//! * Eq. (4): a saturated, critically damped second-order filter
//!   `ẍ̂_r = sat_{a_max}(−k_d ẋ̂_r − k_p (x̂_r − x_r))`, `ẋ̂_r := sat_{v_max}(ẋ̂_r)`,
//!   with `k_d = 2√k_p` (§4.5).
//! * Eq. (5): a low-pass filter of the raw avoidance velocity `v_ob` (Eq. (8)).
//!   We use the **unit-DC-gain** form `v̂_ob' = k_ob (v_ob − v̂_ob)`; see
//!   [`TrajParams::k_ob_per_s`] for why.
//! * Eq. (6): `x_d = x̂_r + ∫v̂_ob`, `ẋ_d = ẋ̂_r + v̂_ob`, `ẍ_d = ẍ̂_r + v̂_ob'`.
//!
//! The yaw reference is rate-limited toward the yaw the blind-spot rule of §4.3
//! asks for.
//!
//! Everything here is pure: no I/O, no clock, no allocation in
//! [`TrajectoryGenerator::step`] or [`TrajState::step`].
//!
//! The service's whole cycle is [`TrajState::step`] (module [`cycle`]): the
//! generator on the freshest plausible inputs, their age limits, the hold and
//! safe-hover fallbacks, the start and the restore after a restart, the fault
//! bits and the published `TrajectorySetpoint`. The process shell
//! (`src/main.rs`) and the in-process simulator call that one step.

pub mod cycle;
pub use cycle::{
    traj_output_of, Cycle, TrajInputs, TrajState, TrajStepOut, FALLBACK_SAFE_HOVER_NS, MIN_STEP_NS,
    PERIOD_NS,
};

use haptop_config_schema as cs;
use haptop_core::{a3, finite3, sat3, v3, wrap_pi, Vector3};

/// Largest time step \[s\] integrated in one call. A longer `dt_s` (a stalled
/// caller) is clamped to this, so the semi-implicit integration stays stable and
/// monotone for every `k_p_per_s2` that [`TrajParams::validate`] accepts.
pub const MAX_DT_S: f64 = 0.05;

/// Largest magnitude \[m\] or \[m/s\] accepted for a position or velocity input
/// component. Anything larger is not physical and is treated like NaN (an input
/// fault); this keeps every product in the filter finite.
pub const MAX_ABS_INPUT: f64 = 1.0e6;

/// Safe-hover entry re-bases `x_d` onto the vehicle; when `x_d` was within
/// this distance of it \[m\] (the vehicle is tracking it) the filter keeps
/// its velocity and brakes it to a stop at `safe_hover_brake_mps2`; farther away (a setpoint
/// the vehicle is not tracking) it starts at rest. 0.3 m is several times the worst tracking error
/// of a nominal flight (≈ 0.1 m in the hallway) and well below the closest
/// allowed approach to an obstacle.
pub const SAFE_HOVER_REBASE_M: f64 = 0.3;

/// Parameters of the trajectory generator. All fields are SI, unit in the name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajParams {
    /// Saturation of the filtered reference velocity `|ẋ̂_r|` in Eq. (4)
    /// \[m/s\]. Default 2.0 (Table 1), range (0, 20].
    pub v_max_mps: f64,
    /// Saturation of the filtered reference acceleration `|ẍ̂_r|` in Eq. (4),
    /// also the braking used by `hold_translation` \[m/s²\]. Default 3.0,
    /// range (0, 50].
    pub a_max_mps2: f64,
    /// Stiffness `k_p` of Eq. (4) \[1/s²\]. The damping `k_d = 2√k_p` \[1/s\] is
    /// derived (critically damped, §4.5), not a parameter. Default 4.0,
    /// range (0, 100].
    pub k_p_per_s2: f64,
    /// Bandwidth `k_ob` of the obstacle-velocity filter \[1/s\]. Default 20.0,
    /// range (0, 1000].
    ///
    /// Eq. (5) as printed, `v̂' = −k_p v̂ + v_ob`, has DC gain `1/k_p`: a
    /// constant `v_ob` settles at `v̂ = v_ob / k_p`. The stopping argument of
    /// §4.3 (Remark 1) needs the setpoint to stop where `χ(d_crit) = v_max`
    /// exactly cancels the operator's `v_max`, which only holds if the filter
    /// passes `v_ob` unscaled. We therefore use the unit-DC-gain form
    /// `v̂' = k_ob (v_ob − v̂)` (DESIGN.md, "two known traps"), integrated
    /// exactly for a zero-order-hold input (`α = 1 − e^{−k_ob dt}`), which is
    /// stable and monotone for any `dt`.
    pub k_ob_per_s: f64,
    /// Rate limit of the yaw reference \[rad/s\]. Default 0.8, range (0, 2π].
    pub yaw_rate_max_radps: f64,
    /// Deceleration of `ẋ̂_r` (of the part the vehicle flies, see
    /// `avoid_release_mps2`) to a stop on safe-hover entry \[m/s²\]
    /// (`hold_translation` and input faults brake at `a_max_mps2`). Default
    /// 5.0 (a 27° tilt, inside the controller's 35° cone), range (0, 50].
    ///
    /// The vehicle stops where its attitude response lets it: x_d braked
    /// at 3 m/s² comes to rest 6 cm past the entry point and the vehicle,
    /// ~0.1 s behind its thrust-direction command, overshoots it by 4 cm;
    /// braked harder, x_d stops sooner and the vehicle overshoots it more.
    /// On the Flybox model, from 0.61 m/s (the `wall` approach), the worst
    /// hold over the approach (`sim/tests/safe_hover.rs`, entries every
    /// 50 ms) is 10.2 cm at 3 m/s², 9.55 cm from 4.8 to 5.5 m/s², 9.8 cm
    /// at 6 and 10.5 cm at 6.6. A lag-shaped profile (the modelled vehicle
    /// deceleration as x_d, the step as feed-forward) was worse, 9.5 to
    /// 13 cm with up to 9 cm of height lost to the attitude lag.
    pub safe_hover_brake_mps2: f64,
    /// Release of the part of `ẋ̂_r` that avoidance cancels, whenever `ẋ̂_r`
    /// is braked to a stop (safe hover, `hold_translation`, input faults)
    /// \[m/s²\]. Default 1.0, range (0, 50].
    ///
    /// With the operator pushing toward a wall, avoidance holds the vehicle
    /// at rest with `ẋ̂_r ≈ −v̂_ob`. Braking all of `ẋ̂_r` at 5 m/s² then is
    /// a 5 m/s² jolt away from the wall (measured in the multi-process
    /// flight: 34° attitude error, 10.7 cm of height lost). Released at
    /// 1 m/s², the vehicle eases out of the avoidance field instead
    /// (`sim/tests/safe_hover.rs`, entries at rest against the wall).
    pub avoid_release_mps2: f64,
    /// Bound on the acceleration of the published reference `|ẍ_d|`
    /// \[m/s²\] (departure from Eq. (6), issue 18). Default 5.0, range
    /// (0, 50].
    ///
    /// Eq. (6) sums `ẍ̂_r` (≤ `a_max_mps2`) and `v̂_ob'`, which has no bound:
    /// a pole entering d* or the hyperbola of (23) asks for 10 m/s² and
    /// more. The controller (24) can give at most `g tan(tilt_max)` of
    /// horizontal acceleration (6.87 m/s² in the 35° cone of
    /// `controller.tilt_max_deg`) and needs part of it for its own
    /// feedback (wind, tracking error): 5.0 m/s² is a 27° tilt, leaving 8°
    /// of the cone to the controller. A reference beyond what the airframe
    /// follows is no guarantee for the vehicle: with `ẍ_d` bounded, `x_d`
    /// is where the vehicle can be, and avoidance, which measures its
    /// distances from `x_d` and from the vehicle, sees the real approach
    /// (its braking margin assumes at most this deceleration, see
    /// `avoidance.brake_decel_mps2`).
    pub a_ref_max_mps2: f64,
}

impl Default for TrajParams {
    fn default() -> Self {
        Self {
            v_max_mps: 2.0,
            a_max_mps2: 3.0,
            k_p_per_s2: 4.0,
            k_ob_per_s: 20.0,
            yaw_rate_max_radps: 0.8,
            safe_hover_brake_mps2: 5.0,
            avoid_release_mps2: 1.0,
            a_ref_max_mps2: 5.0,
        }
    }
}

impl TrajParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "trajectory";

    /// The rows of `[trajectory]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!(
            "v_max_mps",
            "m/s",
            cs::oc(0.0, 20.0),
            "velocity saturation of (4) (Table 1)",
            v_max_mps
        ),
        cs::param_f!(
            "a_max_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "acceleration saturation of (4)",
            a_max_mps2
        ),
        cs::param_f!(
            "k_p_per_s2",
            "1/s^2",
            cs::oc(0.0, 100.0),
            "stiffness k_p of (4); k_d = 2 sqrt(k_p)",
            k_p_per_s2
        ),
        cs::param_f!(
            "k_ob_per_s",
            "1/s",
            cs::oc(0.0, 1000.0),
            "bandwidth of the obstacle-velocity filter (5)",
            k_ob_per_s
        ),
        cs::param_f!(
            "yaw_rate_max_radps",
            "rad/s",
            cs::oc(0.0, std::f64::consts::TAU),
            "yaw reference rate limit",
            yaw_rate_max_radps
        ),
        cs::param_f!(
            "safe_hover_brake_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "deceleration of the reference to a stop on safe-hover entry",
            safe_hover_brake_mps2
        ),
        cs::param_f!(
            "avoid_release_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "release of the part of the braked reference velocity that avoidance cancels",
            avoid_release_mps2
        ),
        cs::param_f!(
            "a_ref_max_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "bound on the reference acceleration |a_d| (within the controller's tilt cone)",
            a_ref_max_mps2
        ),
    ];
}

/// `Ok` when `v` is finite and in `(lo, hi]`, else a message naming the field.
fn check_open_closed(name: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), String> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err(format!(
            "{name} = {v} {unit} is outside the allowed range ({lo}, {hi}] {unit}"
        ))
    }
}

impl TrajParams {
    /// Damping `k_d = 2√k_p` \[1/s\] of Eq. (4) (critically damped, §4.5).
    pub fn k_d_per_s(&self) -> f64 {
        2.0 * self.k_p_per_s2.sqrt()
    }

    /// Rejects non-finite and out-of-range values; the message names the field
    /// and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check_open_closed("v_max_mps", self.v_max_mps, 0.0, 20.0, "m/s")?;
        check_open_closed("a_max_mps2", self.a_max_mps2, 0.0, 50.0, "m/s^2")?;
        check_open_closed("k_p_per_s2", self.k_p_per_s2, 0.0, 100.0, "1/s^2")?;
        check_open_closed("k_ob_per_s", self.k_ob_per_s, 0.0, 1000.0, "1/s")?;
        check_open_closed(
            "yaw_rate_max_radps",
            self.yaw_rate_max_radps,
            0.0,
            2.0 * std::f64::consts::PI,
            "rad/s",
        )?;
        check_open_closed(
            "safe_hover_brake_mps2",
            self.safe_hover_brake_mps2,
            0.0,
            50.0,
            "m/s^2",
        )?;
        check_open_closed(
            "avoid_release_mps2",
            self.avoid_release_mps2,
            0.0,
            50.0,
            "m/s^2",
        )?;
        check_open_closed("a_ref_max_mps2", self.a_ref_max_mps2, 0.0, 50.0, "m/s^2")?;
        Ok(())
    }
}

/// One step's input (NED, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajInput {
    /// Joystick reference position `x_r` of Eq. (3) \[m\], NED.
    pub x_r: [f64; 3],
    /// Rate of `x_r` \[m/s\], NED. Not used by Eq. (4); checked for validity only
    /// (a non-finite rate marks a corrupt joystick sample).
    pub xd_r: [f64; 3],
    /// Raw avoidance velocity `v_ob` of Eq. (8) \[m/s\], NED (z = 0).
    pub v_ob: [f64; 3],
    /// Blind-spot gate (§4.3): brake `x̂_r` to a stop within `a_max` and hold it
    /// (yaw only). `v̂_ob` still acts.
    pub hold_translation: bool,
    /// Yaw the vehicle should turn to \[rad\]. NaN = keep the current yaw
    /// reference (no demand).
    pub yaw_target_rad: f64,
    /// Supervisor safe-hover mode (DESIGN.md failure table).
    pub safe_hover: bool,
    /// Current vehicle position \[m\], NED. Used on safe-hover entry.
    pub x_vehicle: [f64; 3],
}

impl Default for TrajInput {
    /// Reference at the origin, no avoidance, no yaw demand, normal mode.
    fn default() -> Self {
        Self {
            x_r: [0.0; 3],
            xd_r: [0.0; 3],
            v_ob: [0.0; 3],
            hold_translation: false,
            yaw_target_rad: f64::NAN,
            safe_hover: false,
            x_vehicle: [0.0; 3],
        }
    }
}

/// The published setpoint (NED, SI).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrajOutput {
    /// Position setpoint `x_d = x̂_r + ∫v̂_ob` of Eq. (6) \[m\].
    pub x_d: [f64; 3],
    /// Velocity setpoint `ẋ_d = ẋ̂_r + v̂_ob` of Eq. (6) \[m/s\], bounded:
    /// `|ẋ_d| ≤ v_max_mps` and its rate `|ẍ_d| ≤ a_ref_max_mps2` (issue 18).
    pub v_d: [f64; 3],
    /// Acceleration setpoint `ẍ_d` \[m/s²\]: the realised rate of `ẋ_d`,
    /// `|·| ≤ a_ref_max_mps2` (Eq. (6)'s `ẍ̂_r + v̂_ob'` has no bound).
    pub a_d: [f64; 3],
    /// Filtered obstacle velocity `v̂_ob` of Eq. (5) \[m/s\].
    pub v_ob_hat: [f64; 3],
    /// Filtered operator reference `x̂_r` of Eq. (4) \[m\].
    pub xr_hat: [f64; 3],
    /// Yaw reference \[rad\], in (−π, π].
    pub yaw_d_rad: f64,
    /// Yaw-rate reference \[rad/s\], |·| ≤ `yaw_rate_max_radps`.
    pub yaw_rate_d_radps: f64,
    /// True when this step's input (or the last `restore`, or `dt_s`) was bad
    /// and was replaced by its safe substitute.
    pub input_fault: bool,
    /// Added field: `ẋ̂_r` of Eq. (4) \[m/s\], |·| ≤ `v_max_mps`.
    pub xr_hat_dot: [f64; 3],
    /// Added field: `ẍ̂_r` of Eq. (4) as realised by the integration \[m/s²\],
    /// |·| ≤ `a_max_mps2` (≤ `safe_hover_brake_mps2` in safe hover).
    pub xr_hat_ddot: [f64; 3],
    /// Added field: the generator was in safe hover when this was produced.
    /// Carry it through IPC so a restarted generator does not treat an ongoing
    /// safe hover as a fresh entry (which would re-base `x_d`).
    pub safe_hover: bool,
}

/// Saturated trajectory generator, Eqs. (4)(5)(6). See the crate doc.
#[derive(Debug, Clone)]
pub struct TrajectoryGenerator {
    p: TrajParams,
    xr_hat: Vector3<f64>,
    xr_hat_dot: Vector3<f64>,
    xr_hat_ddot: Vector3<f64>,
    v_ob_hat: Vector3<f64>,
    /// `x_d − x̂_r` \[m\]: `∫v̂_ob dt` of Eq. (6), less what the bounds on
    /// `ẋ_d` and `ẍ_d` took away (`∫(ẋ_d − ẋ̂_r) dt`).
    ob_int: Vector3<f64>,
    /// The published `ẋ_d` \[m/s\], `|·| ≤ v_max_mps`.
    v_d: Vector3<f64>,
    /// The published `ẍ_d` \[m/s²\], `|·| ≤ a_ref_max_mps2`.
    a_d: Vector3<f64>,
    yaw_d_rad: f64,
    yaw_rate_d_radps: f64,
    safe_hover: bool,
    fault: bool,
}

/// True when every component is finite and within [`MAX_ABS_INPUT`].
fn sane3(a: &[f64; 3]) -> bool {
    finite3(a) && a.iter().all(|x| x.abs() <= MAX_ABS_INPUT)
}

/// One braking step of `ẋ̂_r` (Eq. (4) replaced by a stop, in safe hover,
/// `hold_translation` and input faults), `dt` \[s\] long.
///
/// `ẋ̂_r = u + c`, where `c` is the part that the avoidance velocity `v̂_ob`
/// of Eq. (5) cancels: the component of `ẋ̂_r` against `v̂_ob`, at most
/// `|v̂_ob|` and at most what avoidance commands now along it (`v_ob_in`,
/// the filter's input this step: when avoidance stops pushing, a laser
/// gone or a bad `v_ob`, `v̂_ob` decays and nothing of `ẋ̂_r` may be kept
/// against it). The vehicle flies `ẋ_d = ẋ̂_r + v̂_ob` (Eq. (6)), so `u` is what
/// it actually flies and is braked at `brake` \[m/s²\]; `c` only holds the
/// vehicle against the avoidance push (the operator pushing toward a wall
/// that avoidance holds off) and is released at `release` \[m/s²\], within
/// what is left of `brake` in this step. Braking `c` as hard as `u` would
/// turn a vehicle at rest against that equilibrium into a jolt of `brake`
/// away from the wall. `|Δẋ̂_r| ≤ brake·dt`; the stop is exact.
fn brake_step(
    v: Vector3<f64>,
    v_ob_hat: Vector3<f64>,
    v_ob_in: Vector3<f64>,
    brake: f64,
    release: f64,
    dt: f64,
) -> Vector3<f64> {
    let ob = v_ob_hat.norm();
    let (n, c_mag) = if ob > 0.0 {
        let n = -v_ob_hat / ob;
        let pushing = (-v_ob_in.dot(&n)).max(0.0);
        (n, v.dot(&n).clamp(0.0, ob.min(pushing)))
    } else {
        (Vector3::zeros(), 0.0)
    };
    let c = n * c_mag;
    let u = v - c;
    let speed = u.norm();
    let (u_new, du) = if speed <= brake * dt {
        (Vector3::zeros(), speed)
    } else {
        (u * (1.0 - brake * dt / speed), brake * dt)
    };
    let dc = (release * dt).min(brake * dt - du).max(0.0).min(c_mag);
    u_new + n * (c_mag - dc)
}

impl TrajectoryGenerator {
    /// A generator at rest at `x0` \[m\] with yaw reference `yaw0_rad` \[rad\].
    ///
    /// Never panics: invalid `p` falls back to [`TrajParams::default`],
    /// a non-finite `x0` to the origin and a non-finite `yaw0_rad` to 0; in
    /// each case the first output reports `input_fault`. Use [`Self::try_new`]
    /// to get the error instead.
    pub fn new(p: TrajParams, x0: [f64; 3], yaw0_rad: f64) -> Self {
        let p_ok = p.validate().is_ok();
        let x_ok = sane3(&x0);
        let yaw_ok = yaw0_rad.is_finite();
        Self {
            p: if p_ok { p } else { TrajParams::default() },
            xr_hat: if x_ok { v3(x0) } else { Vector3::zeros() },
            xr_hat_dot: Vector3::zeros(),
            xr_hat_ddot: Vector3::zeros(),
            v_ob_hat: Vector3::zeros(),
            ob_int: Vector3::zeros(),
            v_d: Vector3::zeros(),
            a_d: Vector3::zeros(),
            yaw_d_rad: if yaw_ok { wrap_pi(yaw0_rad) } else { 0.0 },
            yaw_rate_d_radps: 0.0,
            safe_hover: false,
            fault: !(p_ok && x_ok && yaw_ok),
        }
    }

    /// Like [`Self::new`] but returns the validation error instead of falling
    /// back.
    pub fn try_new(p: TrajParams, x0: [f64; 3], yaw0_rad: f64) -> Result<Self, String> {
        p.validate()?;
        if !sane3(&x0) {
            return Err(format!(
                "x0 = {x0:?} m must be finite with |x| <= {MAX_ABS_INPUT} m"
            ));
        }
        if !yaw0_rad.is_finite() {
            return Err(format!("yaw0_rad = {yaw0_rad} rad must be finite"));
        }
        Ok(Self::new(p, x0, yaw0_rad))
    }

    /// The parameters in use.
    pub fn params(&self) -> &TrajParams {
        &self.p
    }

    /// One step of Eqs. (4)(5)(6), `dt_s` \[s\] after the previous one.
    ///
    /// * Eq. (4), semi-implicit Euler: `a = sat_{a_max}(−k_d ẋ̂_r − k_p (x̂_r − x_r))`,
    ///   `ẋ̂_r ← sat_{v_max}(ẋ̂_r + a dt)`, `x̂_r ← x̂_r + ẋ̂_r dt`. The reported
    ///   `ẍ̂_r` is the realised `Δẋ̂_r/dt`, which never exceeds `a_max` (the
    ///   velocity saturation is a projection onto a ball, hence non-expansive).
    /// * Eq. (5), unit-DC-gain form integrated exactly:
    ///   `v̂_ob ← v̂_ob + (1 − e^{−k_ob dt})(v_ob − v̂_ob)`.
    /// * Eq. (6): `x_d = x̂_r + ∫v̂_ob`, `ẋ_d = ẋ̂_r + v̂_ob`, `ẍ_d = ẍ̂_r + v̂_ob'`.
    /// * Yaw: the reference moves toward `yaw_target_rad` along the shorter
    ///   way at most `yaw_rate_max_radps`; NaN target = hold the yaw reference.
    ///
    /// Modes: `safe_hover` (entry sets `x_d = x_vehicle` (`∫v̂_ob` folded into
    /// `x̂_r`) and brakes `ẋ̂_r` at `b = safe_hover_brake_mps2` to a stop: `x_d`
    /// comes to rest `|ẋ̂_r|²/(2 b)` past the vehicle's position and stays there
    /// (the part of `ẋ̂_r` that `v̂_ob` cancels is released at
    /// `avoid_release_mps2` instead, see `brake_step`); when
    /// `x_d` was more than [`SAFE_HOVER_REBASE_M`] from `x_vehicle`, `ẋ̂_r`
    /// starts at zero instead. Then `x_r` and the yaw target are
    /// ignored while `v̂_ob` still acts; on exit `∫v̂_ob` is folded into
    /// `x̂_r`, so that the re-anchored `x_r = x_d` causes no motion). `hold_translation`: brake `x̂_r` at
    /// `a_max` to a stop (the same split) and hold it; `v̂_ob` still acts.
    ///
    /// Faults (reported as `input_fault`, never NaN out): non-finite or
    /// absurd (> [`MAX_ABS_INPUT`]) `x_r`/`xd_r` or `v_ob` → hold as above and
    /// feed `v_ob = 0` to Eq. (5) (so `v̂_ob` decays smoothly, no jump);
    /// infinite `yaw_target_rad` → keep yaw; bad `x_vehicle` on safe-hover entry
    /// → freeze at the current `x_d`; `dt_s` non-finite or ≤ 0 → no
    /// integration, last output repeated. `dt_s` > [`MAX_DT_S`] is clamped.
    ///
    /// No allocation.
    pub fn step(&mut self, inp: &TrajInput, dt_s: f64) -> TrajOutput {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.fault = true;
            return self.output();
        }
        let dt = dt_s.min(MAX_DT_S);
        let p = self.p;
        let mut fault = false;

        let x_r_ok = sane3(&inp.x_r) && sane3(&inp.xd_r);
        let v_ob_ok = sane3(&inp.v_ob);
        fault |= !x_r_ok || !v_ob_ok;
        let v_ob_in = if v_ob_ok {
            v3(inp.v_ob)
        } else {
            Vector3::zeros()
        };

        // Mode edges.
        if inp.safe_hover && !self.safe_hover {
            // Entry. x_d = x̂_r + ∫v̂_ob becomes the hold target.
            let x_d = self.xr_hat + self.ob_int;
            let vehicle_ok = sane3(&inp.x_vehicle);
            let near = vehicle_ok && (x_d - v3(inp.x_vehicle)).norm() <= SAFE_HOVER_REBASE_M;
            if near {
                // The vehicle is tracking x_d: hold where the vehicle IS
                // (x_d may lead it by the tracking error), keeping the
                // filter's velocity, which the vehicle is flying, and brake
                // it to a stop at safe_hover_brake_mps2 below: a smooth deceleration the
                // vehicle can follow, not a velocity step it would overshoot.
                self.xr_hat = v3(inp.x_vehicle);
            } else {
                // x_d is not where the vehicle is (or the vehicle position is
                // unusable): freeze at the vehicle, else at x_d, at rest.
                if vehicle_ok {
                    self.xr_hat = v3(inp.x_vehicle);
                } else {
                    fault = true;
                    self.xr_hat = x_d;
                }
                self.xr_hat_dot = Vector3::zeros();
                self.v_d = Vector3::zeros();
            }
            self.ob_int = Vector3::zeros();
        } else if !inp.safe_hover && self.safe_hover {
            // Exit: fold the avoidance offset into x̂_r; x_d is unchanged.
            self.xr_hat += self.ob_int;
            self.ob_int = Vector3::zeros();
        }
        self.safe_hover = inp.safe_hover;

        // Eq. (4), semi-implicit Euler.
        let v_old = self.xr_hat_dot;
        let v_new = if self.safe_hover || inp.hold_translation || !x_r_ok || !v_ob_ok {
            // Brake to an exact stop: at safe_hover_brake in safe hover,
            // else at a_max; the part avoidance cancels is released gently.
            let brake = if self.safe_hover {
                p.safe_hover_brake_mps2
            } else {
                p.a_max_mps2
            };
            brake_step(
                v_old,
                self.v_ob_hat,
                v_ob_in,
                brake,
                p.avoid_release_mps2,
                dt,
            )
        } else {
            let e = self.xr_hat - v3(inp.x_r);
            let a = sat3(-p.k_d_per_s() * v_old - p.k_p_per_s2 * e, p.a_max_mps2);
            sat3(v_old + a * dt, p.v_max_mps)
        };
        self.xr_hat_ddot = (v_new - v_old) / dt;
        self.xr_hat_dot = v_new;
        self.xr_hat += v_new * dt;

        // Eq. (5), unit-DC-gain form, exact zero-order-hold discretisation.
        let alpha = -(-p.k_ob_per_s * dt).exp_m1();
        let vob_old = self.v_ob_hat;
        self.v_ob_hat = vob_old + (v_ob_in - vob_old) * alpha;

        // Eq. (6), bounded (issue 18): the reference the airframe flies.
        // ẋ_d = ẋ̂_r + v̂_ob is saturated at v_max (repulsion may slow,
        // stop or deflect the push, never speed it past v_max: a pillar
        // behind the vehicle adds its repulsion to the push), and ẍ_d at
        // a_ref_max (the tilt cone). x_d integrates what is flown; the
        // difference to x̂_r is the avoidance offset as flown.
        let v_d_old = self.v_d;
        let target = sat3(v_new + self.v_ob_hat, p.v_max_mps);
        let v_d_new = v_d_old + sat3(target - v_d_old, p.a_ref_max_mps2 * dt);
        self.v_d = v_d_new;
        self.a_d = (v_d_new - v_d_old) / dt;
        self.ob_int += (v_d_new - v_new) * dt;

        // Yaw reference, rate-limited.
        let target = inp.yaw_target_rad;
        if target.is_infinite() {
            fault = true;
        }
        if !self.safe_hover && target.is_finite() {
            let max_step = p.yaw_rate_max_radps * dt;
            let step = wrap_pi(target - self.yaw_d_rad).clamp(-max_step, max_step);
            self.yaw_d_rad = wrap_pi(self.yaw_d_rad + step);
            self.yaw_rate_d_radps = step / dt;
        } else {
            self.yaw_rate_d_radps = 0.0;
        }

        self.fault = fault;
        self.output()
    }

    /// Restores the state from the latest published setpoint, so a restarted
    /// generator continues without a jump: `x̂_r = last.xr_hat`,
    /// `∫v̂_ob = last.x_d − last.xr_hat`, `v̂_ob = last.v_ob_hat`,
    /// `ẋ̂_r = sat_{v_max}(last.v_d − last.v_ob_hat)`, yaw and mode from `last`.
    /// Only the fields of the IPC contract are needed (not `xr_hat_dot`).
    ///
    /// Faults (the next output reports `input_fault`): if any needed field is
    /// non-finite or absurd but `last.x_d` is sane, the generator holds at
    /// `last.x_d` at rest (yaw kept if `last.yaw_d_rad` is bad); if `last.x_d` is
    /// bad too, the state is left unchanged.
    pub fn restore(&mut self, last: &TrajOutput) {
        let pos_ok = sane3(&last.x_d) && sane3(&last.xr_hat);
        let vel_ok = sane3(&last.v_d) && sane3(&last.v_ob_hat) && sane3(&last.a_d);
        let yaw_ok = last.yaw_d_rad.is_finite() && last.yaw_rate_d_radps.is_finite();
        if pos_ok && vel_ok && yaw_ok {
            self.xr_hat = v3(last.xr_hat);
            self.ob_int = v3(last.x_d) - v3(last.xr_hat);
            self.v_ob_hat = v3(last.v_ob_hat);
            self.xr_hat_dot = sat3(v3(last.v_d) - v3(last.v_ob_hat), self.p.v_max_mps);
            self.v_d = sat3(v3(last.v_d), self.p.v_max_mps);
            self.a_d = sat3(v3(last.a_d), self.p.a_ref_max_mps2);
            // All of ẍ_d is attributed to ẍ̂_r so that output() reproduces it;
            // the next step recomputes both parts.
            self.xr_hat_ddot = v3(last.a_d);
            self.yaw_d_rad = wrap_pi(last.yaw_d_rad);
            self.yaw_rate_d_radps = last
                .yaw_rate_d_radps
                .clamp(-self.p.yaw_rate_max_radps, self.p.yaw_rate_max_radps);
            self.safe_hover = last.safe_hover;
            self.fault = false;
            return;
        }
        if sane3(&last.x_d) {
            self.xr_hat = v3(last.x_d);
            self.ob_int = Vector3::zeros();
            self.xr_hat_dot = Vector3::zeros();
            self.xr_hat_ddot = Vector3::zeros();
            self.v_ob_hat = Vector3::zeros();
            self.v_d = Vector3::zeros();
            self.a_d = Vector3::zeros();
            if last.yaw_d_rad.is_finite() {
                self.yaw_d_rad = wrap_pi(last.yaw_d_rad);
            }
            self.yaw_rate_d_radps = 0.0;
            self.safe_hover = last.safe_hover;
        }
        self.fault = true;
    }

    /// The current setpoint (what the last `step` returned, or the restored
    /// or initial state).
    pub fn output(&self) -> TrajOutput {
        TrajOutput {
            x_d: a3(&(self.xr_hat + self.ob_int)),
            v_d: a3(&self.v_d),
            a_d: a3(&self.a_d),
            v_ob_hat: a3(&self.v_ob_hat),
            xr_hat: a3(&self.xr_hat),
            yaw_d_rad: self.yaw_d_rad,
            yaw_rate_d_radps: self.yaw_rate_d_radps,
            input_fault: self.fault,
            xr_hat_dot: a3(&self.xr_hat_dot),
            xr_hat_ddot: a3(&self.xr_hat_ddot),
            safe_hover: self.safe_hover,
        }
    }
}

/// Largest extrapolation [`reference_at`] applies \[s\].
pub const MAX_REFERENCE_EXTRAPOLATION_S: f64 = 0.05;

/// The joystick reference x_r of (3) at the time `t_ns` this cycle was due,
/// from a sample (`x_r`, its rate `xd_r`) stamped `t_sample_ns`: a first-order
/// hold, `x_r + ẋ_r (t − t_sample)`, limited to
/// ±[`MAX_REFERENCE_EXTRAPOLATION_S`] and to a rate of at most `max_rate_mps`
/// (the generator's v_max: grabbing or releasing the handle moves x_r at
/// several m/s for a few milliseconds, which must never be extrapolated into
/// a jump of the reference).
///
/// The generator (4) integrates at fixed steps; when the machine stalls, the
/// producer and this loop both catch up their missed cycles in bursts, in an
/// order nobody controls, so the newest sample may come from before or after
/// the cycle being caught up. Reading x_r at the cycle's own time keeps the
/// reference continuous whatever that order; with fresh samples the
/// correction is ẋ_r times a fraction of a millisecond. Non-finite input
/// returns `x_r` unchanged (the caller's plausibility checks handle it).
pub fn reference_at(
    x_r: [f64; 3],
    xd_r: [f64; 3],
    t_sample_ns: u64,
    t_ns: u64,
    max_rate_mps: f64,
) -> [f64; 3] {
    if !finite3(&x_r) || !finite3(&xd_r) || !max_rate_mps.is_finite() {
        return x_r;
    }
    let dt = (t_ns as f64 - t_sample_ns as f64) * 1e-9;
    let dt = dt.clamp(
        -MAX_REFERENCE_EXTRAPOLATION_S,
        MAX_REFERENCE_EXTRAPOLATION_S,
    );
    // Grabbing or releasing the handle moves x_r at several m/s for a few
    // milliseconds: never extrapolate that into a jump of the reference.
    let v = sat3(v3(xd_r), max_rate_mps.max(0.0));
    [x_r[0] + v.x * dt, x_r[1] + v.y * dt, x_r[2] + v.z * dt]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_fields_are_named() {
        assert!(TrajParams::default().validate().is_ok());
        let bad = TrajParams {
            a_max_mps2: f64::NAN,
            ..Default::default()
        };
        let msg = bad.validate().unwrap_err();
        assert!(
            msg.contains("a_max_mps2") && msg.contains("(0, 50]"),
            "{msg}"
        );
        let bad = TrajParams {
            k_p_per_s2: 1000.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("k_p_per_s2"));
        let bad = TrajParams {
            v_max_mps: 0.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("v_max_mps"));
        let bad = TrajParams {
            k_ob_per_s: -1.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("k_ob_per_s"));
        let bad = TrajParams {
            yaw_rate_max_radps: f64::INFINITY,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("yaw_rate_max_radps"));
    }

    #[test]
    fn k_d_is_critically_damped() {
        let p = TrajParams::default();
        assert!((p.k_d_per_s() - 4.0).abs() < 1e-12);
    }

    #[test]
    fn invalid_construction_falls_back_and_reports() {
        let bad = TrajParams {
            v_max_mps: -1.0,
            ..Default::default()
        };
        let g = TrajectoryGenerator::new(bad, [f64::NAN, 0.0, 0.0], f64::NAN);
        assert_eq!(*g.params(), TrajParams::default());
        let o = g.output();
        assert!(o.input_fault);
        assert_eq!(o.x_d, [0.0; 3]);
        assert_eq!(o.yaw_d_rad, 0.0);
        assert!(TrajectoryGenerator::try_new(bad, [0.0; 3], 0.0).is_err());
        assert!(TrajectoryGenerator::try_new(TrajParams::default(), [0.0; 3], 0.0).is_ok());
    }
}
