//! Parameters of the ground-station haptic loop.

use haptop_config_schema as cs;

/// Parameters of the haptic loop: mapping (3), rendering (10)–(13), local
/// master control (14), and the output stage.
///
/// Frames: the joystick frame is world-aligned (NED) through the diagonal
/// `K_m`; a joystick metre along x is `k_m[0]` UAV metres north.
///
/// Defaults are tuned for a Novint Falcon-class device (workspace about
/// ±0.045 m, 8.9 N peak force, effective end-effector mass about 0.2 kg) and a
/// vehicle flying indoors at up to 2 m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HapticParams {
    /// Radius r_* of the position sphere in the joystick frame (3) \[m\].
    /// Default 0.02. Range (0, 0.1]; it must lie inside the device workspace.
    pub r_star_m: f64,
    /// Diagonal of K_m (3), UAV metres per joystick metre, per axis (x, y, z)
    /// \[m/m\]. Default 25 (the 0.02 m sphere spans ±0.5 m of the vehicle).
    /// Range (0, 1000] each.
    pub k_m: [f64; 3],
    /// Diagonal of K_v (3): speed of the centre of operation x_c per joystick
    /// metre beyond r_* \[(m/s)/m = 1/s\]. Default 100 (1 cm beyond the sphere
    /// drifts x_c at 1 m/s). Range (0, 10000] each.
    pub k_v: [f64; 3],
    /// Spring constant k of the god-object force (11) \[N/m\]. Default 2000
    /// (stiff, yet passive on a Falcon at 1 kHz). Range (0, 20000].
    pub k_ob_npm: f64,
    /// Saturation Δ_ob of F_ob (11) \[N\]. Default 4.0. Range (0, 20].
    pub delta_ob_n: f64,
    /// Gain k_1 of F_err (12), newton per metre of vehicle position error
    /// \[N/m\]. Default 4.0 (0.5 m of error saturates). Range [0, 1000].
    pub k1_npm: f64,
    /// Saturation Δ_1 of F_err (12) \[N\]. Default 2.0. Range [0, 20].
    pub delta1_n: f64,
    /// Membrane (Fig. 5): radial stiffness through the shell just outside r_*
    /// \[N/m\]. Default 750 (peak 1.5 N with the default thickness).
    /// Range [0, 100000]; 0 disables the membrane.
    pub mem_k_npm: f64,
    /// Membrane shell thickness: the membrane is punctured at
    /// `r_star_m + mem_thickness_m` \[m\]. Default 0.002. Range (0, 0.02].
    pub mem_thickness_m: f64,
    /// Re-arm hysteresis: a punctured membrane re-arms once the handle is back
    /// inside `r_star_m - mem_rearm_m` \[m\]. Default 0.001. Range
    /// [0, r_star_m).
    pub mem_rearm_m: f64,
    /// Diagonal of Λ_1 (14), dimensionless (joystick metres per UAV metre; it
    /// turns the UAV-frame speed Ψ_m into a joystick speed). Default 0.15: the
    /// released handle returns with the rates Λ_1 K_v = 15 1/s and
    /// λ_2/(M_m Λ_1) = 20 1/s (both real: no oscillation). Range (0, 10] each.
    pub lambda1: [f64; 3],
    /// Gain λ_2 of (14) \[N·s/m\]: with K_v it makes the restoring stiffness
    /// λ_2 K_v outside the sphere (60 N/m), and λ_2/Λ_1 is the damping felt
    /// everywhere (4 N·s/m). Default 0.6. Range (0, 100].
    pub lambda2: f64,
    /// Effective end-effector mass M_m used by (14) \[kg\]. Default 0.2
    /// (Falcon-class, motor inertia reflected through the capstans).
    /// Range (0, 5].
    pub device_mass_kg: f64,
    /// Gravity compensation g_m of (14) \[N\]: the magnitude of the upward
    /// (−z in the NED-aligned joystick frame) force that holds the handle
    /// against its own weight. Default 1.0. Range [0, 20].
    pub device_gravity_comp_n: f64,
    /// Saturation of the total device force by its norm, direction kept \[N\].
    /// Default 8.0 (below the Falcon's 8.9 N peak). Range (0, 50].
    pub f_max_n: f64,
    /// Force ramp-in 0 → 1 from the loop's start (and again after an input
    /// fault) \[s\]. Default 1.0. Range [0, 60]; 0 disables the ramp.
    pub ramp_s: f64,
    /// World-frame gap between consecutive laser features that breaks a wall
    /// segment \[m\]. Default 0.3. Range (0, 100].
    pub break_distance_m: f64,
    /// Fade time of F_err and F_ob when the vehicle feedback goes stale (and
    /// fade-in when it is back) \[s\]. Default 0.2. Range (0, 10].
    pub feedback_fade_s: f64,
    /// Largest time step integrated in one tick; a longer `dt_s` (a stalled
    /// loop) is clamped to it so the centre of operation cannot jump \[s\].
    /// Default 0.05. Range (0, 1].
    pub dt_max_s: f64,
}

impl Default for HapticParams {
    fn default() -> Self {
        Self {
            r_star_m: 0.02,
            k_m: [25.0; 3],
            k_v: [100.0; 3],
            k_ob_npm: 2000.0,
            delta_ob_n: 4.0,
            k1_npm: 4.0,
            delta1_n: 2.0,
            mem_k_npm: 750.0,
            mem_thickness_m: 0.002,
            mem_rearm_m: 0.001,
            lambda1: [0.15; 3],
            lambda2: 0.6,
            device_mass_kg: 0.2,
            device_gravity_comp_n: 1.0,
            f_max_n: 8.0,
            ramp_s: 1.0,
            break_distance_m: 0.3,
            feedback_fade_s: 0.2,
            dt_max_s: 0.05,
        }
    }
}

impl HapticParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "haptic";

    /// The rows of `[haptic]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!(
            "r_star_m",
            "m",
            cs::oc(0.0, 0.1),
            "radius r_* of the position sphere (3)",
            r_star_m
        ),
        cs::param_3!(
            "k_m_mpm",
            "m/m",
            cs::oc(0.0, 1000.0),
            "diagonal of K_m (3): UAV metres per joystick metre (x, y, z)",
            k_m
        ),
        cs::param_3!(
            "k_v_per_s",
            "1/s",
            cs::oc(0.0, 10000.0),
            "diagonal of K_v (3): drift speed of x_c per joystick metre beyond r_*",
            k_v
        ),
        cs::param_f!(
            "k_ob_npm",
            "N/m",
            cs::oc(0.0, 20000.0),
            "spring k of the god-object force (11)",
            k_ob_npm
        ),
        cs::param_f!(
            "delta_ob_n",
            "N",
            cs::oc(0.0, 20.0),
            "saturation of F_ob (11)",
            delta_ob_n
        ),
        cs::param_f!(
            "k1_npm",
            "N/m",
            cs::cc(0.0, 1000.0),
            "gain k_1 of F_err (12)",
            k1_npm
        ),
        cs::param_f!(
            "delta1_n",
            "N",
            cs::cc(0.0, 20.0),
            "saturation of F_err (12)",
            delta1_n
        ),
        cs::param_f!(
            "mem_k_npm",
            "N/m",
            cs::cc(0.0, 100000.0),
            "membrane stiffness (Fig. 5); 0 disables it",
            mem_k_npm
        ),
        cs::param_f!(
            "mem_thickness_m",
            "m",
            cs::oc(0.0, 0.02),
            "membrane shell thickness",
            mem_thickness_m
        ),
        cs::param_f!(
            "mem_rearm_m",
            "m",
            cs::r(0.0, false, 0.1, true),
            "membrane re-arm hysteresis (must be < r_star_m)",
            mem_rearm_m
        ),
        cs::param_3!(
            "lambda1_mpm",
            "m/m",
            cs::oc(0.0, 10.0),
            "diagonal of Lambda_1 (14): joystick metres per UAV metre",
            lambda1
        ),
        cs::param_f!(
            "lambda2_nspm",
            "N s/m",
            cs::oc(0.0, 100.0),
            "gain lambda_2 of (14)",
            lambda2
        ),
        cs::param_f!(
            "device_mass_kg",
            "kg",
            cs::oc(0.0, 5.0),
            "effective end-effector mass M_m of (14)",
            device_mass_kg
        ),
        cs::param_f!(
            "device_gravity_comp_n",
            "N",
            cs::cc(0.0, 20.0),
            "gravity compensation g_m of (14)",
            device_gravity_comp_n
        ),
        cs::param_f!(
            "f_max_n",
            "N",
            cs::oc(0.0, 50.0),
            "saturation of the total device force",
            f_max_n
        ),
        cs::param_f!(
            "ramp_s",
            "s",
            cs::cc(0.0, 60.0),
            "force ramp-in time; 0 disables",
            ramp_s
        ),
        cs::param_f!(
            "break_distance_m",
            "m",
            cs::oc(0.0, 100.0),
            "gap between laser features that breaks a wall segment",
            break_distance_m
        ),
        cs::param_f!(
            "feedback_fade_s",
            "s",
            cs::oc(0.0, 10.0),
            "fade of F_err/F_ob on stale vehicle feedback",
            feedback_fade_s
        ),
        cs::param_f!(
            "dt_max_s",
            "s",
            cs::oc(0.0, 1.0),
            "largest time step integrated in one tick",
            dt_max_s
        ),
    ];
}

/// Largest decay rate of the (14) damping, M_m⁻¹(M_m Λ_1 K_v + λ_2 Λ_1⁻¹)
/// \[1/s\], accepted by [`HapticParams::validate`]: the explicit 1 kHz loop is
/// stable up to 2000 1/s; half of that keeps a margin.
pub const MAX_DAMPING_RATE_PER_S: f64 = 1000.0;

fn check(name: &str, v: f64, lo: f64, lo_incl: bool, hi: f64) -> Result<(), String> {
    let ok_lo = if lo_incl { v >= lo } else { v > lo };
    if v.is_finite() && ok_lo && v <= hi {
        Ok(())
    } else {
        let open = if lo_incl { '[' } else { '(' };
        Err(format!(
            "{name} = {v} is outside its allowed range {open}{lo}, {hi}]"
        ))
    }
}

fn check3(name: &str, v: &[f64; 3], lo: f64, lo_incl: bool, hi: f64) -> Result<(), String> {
    for (i, x) in v.iter().enumerate() {
        check(&format!("{name}[{i}]"), *x, lo, lo_incl, hi)?;
    }
    Ok(())
}

impl HapticParams {
    /// Rejects non-finite and out-of-range values; the message names the
    /// field and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check("r_star_m", self.r_star_m, 0.0, false, 0.1)?;
        check3("k_m", &self.k_m, 0.0, false, 1000.0)?;
        check3("k_v", &self.k_v, 0.0, false, 10000.0)?;
        check("k_ob_npm", self.k_ob_npm, 0.0, false, 20000.0)?;
        check("delta_ob_n", self.delta_ob_n, 0.0, false, 20.0)?;
        check("k1_npm", self.k1_npm, 0.0, true, 1000.0)?;
        check("delta1_n", self.delta1_n, 0.0, true, 20.0)?;
        check("mem_k_npm", self.mem_k_npm, 0.0, true, 100000.0)?;
        check("mem_thickness_m", self.mem_thickness_m, 0.0, false, 0.02)?;
        check("mem_rearm_m", self.mem_rearm_m, 0.0, true, self.r_star_m)?;
        if self.mem_rearm_m >= self.r_star_m {
            return Err(format!(
                "mem_rearm_m = {} is outside its allowed range [0, r_star_m = {})",
                self.mem_rearm_m, self.r_star_m
            ));
        }
        check3("lambda1", &self.lambda1, 0.0, false, 10.0)?;
        check("lambda2", self.lambda2, 0.0, false, 100.0)?;
        check("device_mass_kg", self.device_mass_kg, 0.0, false, 5.0)?;
        check(
            "device_gravity_comp_n",
            self.device_gravity_comp_n,
            0.0,
            true,
            20.0,
        )?;
        check("f_max_n", self.f_max_n, 0.0, false, 50.0)?;
        check("ramp_s", self.ramp_s, 0.0, true, 60.0)?;
        check("break_distance_m", self.break_distance_m, 0.0, false, 100.0)?;
        check("feedback_fade_s", self.feedback_fade_s, 0.0, false, 10.0)?;
        check("dt_max_s", self.dt_max_s, 0.0, false, 1.0)?;
        for i in 0..3 {
            let rate = self.lambda1[i] * self.k_v[i]
                + self.lambda2 / (self.lambda1[i] * self.device_mass_kg);
            if rate > MAX_DAMPING_RATE_PER_S {
                return Err(format!(
                    "lambda1[{i}], lambda2, k_v[{i}], device_mass_kg give a (14) damping rate \
                     lambda1*k_v + lambda2/(lambda1*device_mass_kg) = {rate:.1} 1/s, outside its \
                     allowed range (0, {MAX_DAMPING_RATE_PER_S}] for the 1 kHz loop"
                ));
            }
        }
        Ok(())
    }
}
