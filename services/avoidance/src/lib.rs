//! Laser-based obstacle avoidance of the paper: §4.2 (laser preprocessing),
//! Eqs. (7)(8)(23) (repulsive velocities) and the 270° blind-spot rule of §4.3.
//!
//! * [`project_scan`] (§4.2): every Hokuyo return is placed in the body frame,
//!   rotated and translated into NED by the vehicle's pose, rejected if it hits
//!   the ground plane, and kept as an obstacle feature in the x-y plane
//!   (the environment is assumed to be vertical walls). Error codes,
//!   out-of-range values and lone spikes are rejected too.
//! * [`chi`] (Eq. (23)): the repulsion gain as a function of distance.
//! * [`v_ob()`] (Eqs. (7)(8)): `v_rep,i = −χ(d_i) η_i` for every feature inside
//!   `d*` of the setpoint, averaged over those features only.
//! * [`BlindSpot`] (§4.3): the scanner sees 270°; a displacement commanded
//!   outside ±90° of the heading is first yawed into view.
//!
//! * [`AvoidanceState::step`] (`step.rs`): the service's one step, every
//!   decision its process takes (freshness, plausibility, the failure
//!   table's fallbacks, what is published when); the process shell and the
//!   in-process flight both run it.
//!
//! Everything is pure: no I/O, no clock, no allocation in the per-scan and
//! per-step functions.

use haptop_config_schema as cs;

pub mod step;
pub use step::{AvoidanceInputs, AvoidanceOutputs, AvoidanceState};

use haptop_core::{finite3, wrap_pi, UnitQuaternion};
use nalgebra::Quaternion;

/// Capacity of [`Features`]: beams of a Hokuyo UTM-30LN full scan (AMIN 0 to
/// AMAX 1080).
pub const MAX_BEAMS: usize = 1081;

/// Hokuyo range values below this \[mm\] are error codes (SCIP 2.0), i.e. no
/// return.
pub const ERROR_CODE_LIMIT_MM: u32 = 20;

/// Tolerance on the norm of the attitude quaternion: a sample with
/// `| |q| − 1 | >` this is corrupt and the scan is rejected.
pub const QUAT_NORM_TOL: f64 = 0.05;

/// Parameters of the avoidance service. All SI, unit in the name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidParams {
    /// Influence distance `d*` of Eq. (23) \[m\]: features farther than this from
    /// the setpoint are ignored. Default 1.5 (Table 1), range (d_crit_m, 20].
    pub d_star_m: f64,
    /// Stopping distance `d_crit` of Eq. (23) \[m\], where `χ = v_max`.
    /// Default 1.0 (Table 1), range (r_u_m, d_star_m).
    pub d_crit_m: f64,
    /// Vehicle radius `r_u` of Eq. (23) \[m\], where χ → ∞. Default 0.5
    /// (Table 1), range (0, d_crit_m).
    pub r_u_m: f64,
    /// `v_max` of Eq. (23) \[m/s\], equal to the trajectory generator's velocity
    /// saturation. Default 2.0 (Table 1), range (0, 20].
    pub v_max_mps: f64,
    /// `ε` of Eq. (23) \[m\], bounds χ at `v_max (d_crit − r_u)/ε`.
    /// Default 0.01, range (0, d_crit_m − r_u_m] (a larger ε would make
    /// `χ(d_crit) < v_max`, a jump at d_crit, and break the stopping argument).
    pub eps_m: f64,
    /// Height of the ground plane \[m\], NED z (down positive). Default 0.0,
    /// range [−1000, 1000].
    pub ground_z_m: f64,
    /// Returns with world `z > ground_z_m − ground_margin_m` are ground hits
    /// \[m\]. Default 0.15, range [0, 2].
    pub ground_margin_m: f64,
    /// Shortest valid range \[m\]. Default 0.023 (UTM-30LN), range [0, 1].
    pub range_min_m: f64,
    /// Longest valid range \[m\]. Default 30.0 (UTM-30LN), range
    /// (range_min_m, 100].
    pub range_max_m: f64,
    /// Spike filter, absolute part \[m\]: a lone return closer than both
    /// neighbours by more than `max(spike_min_jump_m, spike_rel_jump · r)` is
    /// rejected. Default 0.3, range [0, 10].
    pub spike_min_jump_m: f64,
    /// Spike filter, relative part \[1\] (fraction of the return's own range).
    /// Default 0.2, range [0, 10].
    pub spike_rel_jump: f64,
    /// Blind-spot rule \[deg\]: translation is allowed only while the commanded
    /// bearing is within ±this of the heading. Default 90 (§4.3: 180° field),
    /// range (0, 135].
    pub fov_half_deg: f64,
    /// Hysteresis \[deg\]: once held, translation resumes only within ±this.
    /// Default 60, range (0, fov_half_deg].
    pub resume_half_deg: f64,
    /// Displacements shorter than this \[m\] make no blind-spot demand.
    /// Default 0.05, range [0, 5].
    pub blind_min_displacement_m: f64,
    /// While the joystick is inside its position sphere (position mode of
    /// (3)), a displacement must exceed this \[m\] to start the blind-spot
    /// rule. Default 0.5 = K_m·r_*, the sphere's reach: what the operator
    /// commands from inside the sphere is fine positioning (and a released
    /// handle drifts there), not a flight into the blind spot; turning the
    /// vehicle around for it would surprise the operator. Outside the sphere
    /// (velocity mode) `blind_min_displacement_m` applies. Range [0, 5].
    pub blind_position_mode_min_m: f64,
    /// Fine positioning is the joystick inside its sphere with the reference
    /// moving slower than this \[m/s\] (a deliberate stroke moves x_r at
    /// metres per second; a released handle drifts at a few tenths).
    /// Default 0.5, range [0, 10].
    pub blind_fine_speed_mps: f64,
    /// How long a feature seen earlier is remembered once it lies in the
    /// scanner's rear blind sector \[s\] (see [`BlindMemory`]). 0 disables the
    /// memory. Default 1.0, range [0, 5].
    pub blind_memory_s: f64,
    /// Remembered features farther than this from the vehicle are dropped
    /// \[m\]. Default 3.0, range [0, 30].
    pub blind_memory_range_m: f64,
    /// Deceleration the vehicle is assumed to brake at in the braking limit
    /// ([`brake_limit`], issue 18) \[m/s²\]. Default 3.5, range (0, 50].
    /// Below `trajectory.a_ref_max_mps2` (5.0, the bound on `ẍ_d`), so that
    /// the reference brakes as assumed and the controller keeps the rest of
    /// its 35° tilt cone (`g tan 35° = 6.87 m/s²`) for wind and tracking.
    pub brake_decel_mps2: f64,
    /// Time the vehicle flies on at its speed before it brakes \[s\]: the
    /// scan → attitude latency (a scan is up to 25 ms old when projected,
    /// one avoidance and one trajectory cycle of 5 ms, the filter (5) of
    /// 1/k_ob = 50 ms) plus the autopilot's attitude lag (≈ 0.1 s). Default
    /// 0.2, range [0, 2].
    pub brake_latency_s: f64,
    /// Clearance kept beyond `r_u_m` by the braking limit \[m\]: the
    /// vehicle's path tube has radius `r_u_m + brake_buffer_m`, and the
    /// vehicle stops `brake_buffer_m` outside r_u of the first feature in
    /// it (covers the tracking error at a stop). Default 0.05, range
    /// [0, 2]: keep `r_u + buffer` below half the narrowest corridor to be
    /// flown (1.2 m).
    pub brake_buffer_m: f64,
    /// The spike filter never drops a return closer than this \[m\]
    /// (issue 18): a thin pole near the vehicle may give a single return.
    /// Default 2.5 = d_crit + braking distance from v_max at
    /// `brake_decel_mps2` with `brake_latency_s` (1.0 + 0.57 + 0.4) plus a
    /// scan's travel, range [0, 100].
    pub spike_keep_within_m: f64,
    /// A remembered feature in the blind sector closer than this to the
    /// vehicle \[m\] is kept past `blind_memory_s`, until the scanner
    /// sees its place again (issue 18: a feature that moved into the blind
    /// sector is remembered as long as the vehicle could reach it).
    /// Default 2.0 = d* plus the path tube's radius, range [0, 30].
    pub blind_keep_within_m: f64,
}

impl Default for AvoidParams {
    fn default() -> Self {
        Self {
            d_star_m: 1.5,
            d_crit_m: 1.0,
            r_u_m: 0.5,
            v_max_mps: 2.0,
            eps_m: 0.01,
            ground_z_m: 0.0,
            ground_margin_m: 0.15,
            range_min_m: 0.023,
            range_max_m: 30.0,
            spike_min_jump_m: 0.3,
            spike_rel_jump: 0.2,
            fov_half_deg: 90.0,
            resume_half_deg: 60.0,
            blind_min_displacement_m: 0.05,
            blind_position_mode_min_m: 0.5,
            blind_fine_speed_mps: 0.5,
            blind_memory_s: 1.0,
            blind_memory_range_m: 3.0,
            brake_decel_mps2: 3.5,
            brake_latency_s: 0.2,
            brake_buffer_m: 0.05,
            spike_keep_within_m: 2.5,
            blind_keep_within_m: 2.0,
        }
    }
}

impl AvoidParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "avoidance";

    /// The rows of `[avoidance]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!(
            "d_star_m",
            "m",
            cs::oc(0.0, 20.0),
            "influence distance d* of (23) (Table 1; > d_crit_m)",
            d_star_m
        ),
        cs::param_f!(
            "d_crit_m",
            "m",
            cs::oc(0.0, 20.0),
            "stopping distance d_crit of (23) (Table 1; in (r_u_m, d_star_m))",
            d_crit_m
        ),
        cs::param_f!(
            "r_u_m",
            "m",
            cs::oc(0.0, 20.0),
            "vehicle radius r_u of (23) (Table 1; < d_crit_m)",
            r_u_m
        ),
        cs::param_f!(
            "v_max_mps",
            "m/s",
            cs::oc(0.0, 20.0),
            "v_max of (23), equal to trajectory.v_max_mps",
            v_max_mps
        ),
        cs::param_f!(
            "eps_m",
            "m",
            cs::oc(0.0, 20.0),
            "epsilon of (23) (<= d_crit_m - r_u_m)",
            eps_m
        ),
        cs::param_f!(
            "ground_z_m",
            "m",
            cs::cc(-1000.0, 1000.0),
            "ground plane height, NED z",
            ground_z_m
        ),
        cs::param_f!(
            "ground_margin_m",
            "m",
            cs::cc(0.0, 2.0),
            "returns this close to the ground are ground hits",
            ground_margin_m
        ),
        cs::param_f!(
            "range_min_m",
            "m",
            cs::cc(0.0, 1.0),
            "shortest valid laser range",
            range_min_m
        ),
        cs::param_f!(
            "range_max_m",
            "m",
            cs::oc(0.0, 100.0),
            "longest valid laser range (> range_min_m)",
            range_max_m
        ),
        cs::param_f!(
            "spike_min_jump_m",
            "m",
            cs::cc(0.0, 10.0),
            "spike filter, absolute part",
            spike_min_jump_m
        ),
        cs::param_f!(
            "spike_rel_jump_ratio",
            "1",
            cs::cc(0.0, 10.0),
            "spike filter, relative part (fraction of the range)",
            spike_rel_jump
        ),
        cs::param_f!(
            "fov_half_deg",
            "deg",
            cs::oc(0.0, 135.0),
            "blind-spot rule half field of view",
            fov_half_deg
        ),
        cs::param_f!(
            "resume_half_deg",
            "deg",
            cs::oc(0.0, 135.0),
            "blind-spot resume half angle (<= fov_half_deg)",
            resume_half_deg
        ),
        cs::param_f!(
            "blind_min_displacement_m",
            "m",
            cs::cc(0.0, 5.0),
            "shortest displacement making a blind-spot demand",
            blind_min_displacement_m
        ),
        cs::param_f!(
            "blind_position_mode_min_m",
            "m",
            cs::cc(0.0, 5.0),
            "same, while the joystick is inside its sphere",
            blind_position_mode_min_m
        ),
        cs::param_f!(
            "blind_fine_speed_mps",
            "m/s",
            cs::cc(0.0, 10.0),
            "reference speed below which positioning is fine",
            blind_fine_speed_mps
        ),
        cs::param_f!(
            "blind_memory_s",
            "s",
            cs::cc(0.0, 5.0),
            "memory of features in the rear blind sector; 0 disables",
            blind_memory_s
        ),
        cs::param_f!(
            "blind_memory_range_m",
            "m",
            cs::cc(0.0, 30.0),
            "remembered features farther than this are dropped",
            blind_memory_range_m
        ),
        cs::param_f!(
            "brake_decel_mps2",
            "m/s^2",
            cs::oc(0.0, 50.0),
            "deceleration assumed by the braking limit (< trajectory.a_ref_max_mps2)",
            brake_decel_mps2
        ),
        cs::param_f!(
            "brake_latency_s",
            "s",
            cs::cc(0.0, 2.0),
            "scan to attitude latency plus attitude lag, flown before braking",
            brake_latency_s
        ),
        cs::param_f!(
            "brake_buffer_m",
            "m",
            cs::cc(0.0, 2.0),
            "clearance beyond r_u_m kept by the braking limit",
            brake_buffer_m
        ),
        cs::param_f!(
            "spike_keep_within_m",
            "m",
            cs::cc(0.0, 100.0),
            "the spike filter never drops a return closer than this",
            spike_keep_within_m
        ),
        cs::param_f!(
            "blind_keep_within_m",
            "m",
            cs::cc(0.0, 30.0),
            "blind-sector features this close are kept past blind_memory_s",
            blind_keep_within_m
        ),
    ];
}

/// Range check with a message naming the field. `lo_open`/`hi_open` select
/// open or closed bounds.
fn check(name: &str, v: f64, lo: f64, hi: f64, lo_open: bool, hi_open: bool) -> Result<(), String> {
    let lo_ok = if lo_open { v > lo } else { v >= lo };
    let hi_ok = if hi_open { v < hi } else { v <= hi };
    if v.is_finite() && lo_ok && hi_ok {
        Ok(())
    } else {
        Err(format!(
            "{name} = {v} is outside the allowed range {}{lo}, {hi}{}",
            if lo_open { "(" } else { "[" },
            if hi_open { ")" } else { "]" }
        ))
    }
}

impl AvoidParams {
    /// Rejects non-finite and out-of-range values (including the orderings
    /// `r_u < d_crit < d*`, `eps ≤ d_crit − r_u`, `range_min < range_max`,
    /// `resume_half ≤ fov_half`); the message names the field and its range.
    pub fn validate(&self) -> Result<(), String> {
        check("r_u_m [m]", self.r_u_m, 0.0, 10.0, true, false)?;
        check(
            "d_crit_m [m]",
            self.d_crit_m,
            self.r_u_m,
            self.d_star_m,
            true,
            true,
        )?;
        check(
            "d_star_m [m]",
            self.d_star_m,
            self.d_crit_m,
            20.0,
            true,
            false,
        )?;
        check("v_max_mps [m/s]", self.v_max_mps, 0.0, 20.0, true, false)?;
        check(
            "eps_m [m]",
            self.eps_m,
            0.0,
            self.d_crit_m - self.r_u_m,
            true,
            false,
        )?;
        check(
            "ground_z_m [m]",
            self.ground_z_m,
            -1000.0,
            1000.0,
            false,
            false,
        )?;
        check(
            "ground_margin_m [m]",
            self.ground_margin_m,
            0.0,
            2.0,
            false,
            false,
        )?;
        check("range_min_m [m]", self.range_min_m, 0.0, 1.0, false, false)?;
        check(
            "blind_memory_s [s]",
            self.blind_memory_s,
            0.0,
            5.0,
            false,
            false,
        )?;
        check(
            "blind_memory_range_m [m]",
            self.blind_memory_range_m,
            0.0,
            30.0,
            false,
            false,
        )?;
        check(
            "range_max_m [m]",
            self.range_max_m,
            self.range_min_m,
            100.0,
            true,
            false,
        )?;
        check(
            "spike_min_jump_m [m]",
            self.spike_min_jump_m,
            0.0,
            10.0,
            false,
            false,
        )?;
        check(
            "spike_rel_jump [1]",
            self.spike_rel_jump,
            0.0,
            10.0,
            false,
            false,
        )?;
        check(
            "fov_half_deg [deg]",
            self.fov_half_deg,
            0.0,
            135.0,
            true,
            false,
        )?;
        check(
            "resume_half_deg [deg]",
            self.resume_half_deg,
            0.0,
            self.fov_half_deg,
            true,
            false,
        )?;
        check(
            "blind_fine_speed_mps [m/s]",
            self.blind_fine_speed_mps,
            0.0,
            10.0,
            false,
            false,
        )?;
        check(
            "blind_position_mode_min_m [m]",
            self.blind_position_mode_min_m,
            0.0,
            5.0,
            false,
            false,
        )?;
        check(
            "blind_min_displacement_m [m]",
            self.blind_min_displacement_m,
            0.0,
            5.0,
            false,
            false,
        )?;
        check(
            "brake_decel_mps2 [m/s^2]",
            self.brake_decel_mps2,
            0.0,
            50.0,
            true,
            false,
        )?;
        check(
            "brake_latency_s [s]",
            self.brake_latency_s,
            0.0,
            2.0,
            false,
            false,
        )?;
        check(
            "brake_buffer_m [m]",
            self.brake_buffer_m,
            0.0,
            2.0,
            false,
            false,
        )?;
        check(
            "blind_keep_within_m [m]",
            self.blind_keep_within_m,
            0.0,
            30.0,
            false,
            false,
        )?;
        check(
            "spike_keep_within_m [m]",
            self.spike_keep_within_m,
            0.0,
            100.0,
            false,
            false,
        )?;
        Ok(())
    }
}

/// Beam geometry of a scan, from the sensor's `PP` reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanGeometry {
    /// Number of beams \[1\], 1 ..= [`MAX_BEAMS`]. UTM-30LN: 1081.
    pub n: usize,
    /// Angle of beam 0 in the sensor frame \[rad\] (counter-clockwise positive,
    /// 0 = forward). UTM-30LN: −135° = −3π/4.
    pub angle_min_rad: f64,
    /// Angle between beams \[rad\], > 0. UTM-30LN: 0.25° = 2π/1440.
    pub angle_increment_rad: f64,
}

impl Default for ScanGeometry {
    /// Hokuyo UTM-30LN: AMIN 0, AMAX 1080, ARES 1440, AFRT 540.
    fn default() -> Self {
        Self {
            n: MAX_BEAMS,
            angle_min_rad: -135.0_f64.to_radians(),
            angle_increment_rad: 2.0 * std::f64::consts::PI / 1440.0,
        }
    }
}

impl ScanGeometry {
    /// From the SCIP 2.0 `PP` reply: first and last measurable step (AMIN,
    /// AMAX), steps per revolution (ARES) and the front step (AFRT).
    pub fn from_pp(amin: u32, amax: u32, ares: u32, afrt: u32) -> Result<Self, String> {
        if ares == 0 || amax < amin {
            return Err(format!(
                "PP reply AMIN={amin} AMAX={amax} ARES={ares}: need ARES > 0 and AMAX >= AMIN"
            ));
        }
        let inc = 2.0 * std::f64::consts::PI / f64::from(ares);
        let g = Self {
            n: (amax - amin) as usize + 1,
            angle_min_rad: (f64::from(amin) - f64::from(afrt)) * inc,
            angle_increment_rad: inc,
        };
        g.validate()?;
        Ok(g)
    }

    /// Allocation-free validity check used on the hot path.
    fn is_valid(&self) -> bool {
        self.n >= 1
            && self.n <= MAX_BEAMS
            && self.angle_min_rad.is_finite()
            && self.angle_increment_rad.is_finite()
            && self.angle_increment_rad > 0.0
            && (self.n - 1) as f64 * self.angle_increment_rad <= 2.0 * std::f64::consts::PI + 1e-9
    }

    /// Rejects `n` outside 1 ..= [`MAX_BEAMS`], non-finite angles, a
    /// non-positive increment and a scan wider than 360°.
    pub fn validate(&self) -> Result<(), String> {
        if self.is_valid() {
            Ok(())
        } else {
            Err(format!(
                "scan geometry n={} (allowed 1..={MAX_BEAMS}), angle_min_rad={}, \
                 angle_increment_rad={} (allowed > 0, span <= 2π) is invalid",
                self.n, self.angle_min_rad, self.angle_increment_rad
            ))
        }
    }

    /// Sensor-frame angle of beam `i` \[rad\].
    #[inline]
    pub fn angle_rad(&self, i: usize) -> f64 {
        self.angle_min_rad + i as f64 * self.angle_increment_rad
    }
}

/// Direction of every beam of one scan geometry, computed once per geometry
/// (§4.2): entry `i` is `[cos θ_i, −sin θ_i]` with `θ_i` =
/// [`ScanGeometry::angle_rad`]`(i)`, the body (FRD) x and y of
/// [`haptop_core::beam_body_frd`]`(1, θ_i)`, so that `r · entry` is that
/// function's point bit for bit. [`project_scan`] then needs no trigonometry
/// per beam.
///
/// Keyed by the exact bits of `(angle_min_rad, angle_increment_rad)`; all
/// [`MAX_BEAMS`] entries are filled, so a scan of fewer beams with the same
/// angles reuses the table. Lives inside [`Features`] (fixed size, no
/// allocation); a changed geometry refills it in place.
#[derive(Clone)]
struct BeamTable {
    /// `(angle_min_rad, angle_increment_rad)` bits the table was built for;
    /// `None` = never built.
    key: Option<(u64, u64)>,
    /// `[cos θ_i, −sin θ_i]` \[1\].
    dir: [[f64; 2]; MAX_BEAMS],
}

impl BeamTable {
    const EMPTY: BeamTable = BeamTable {
        key: None,
        dir: [[f64::NAN; 2]; MAX_BEAMS],
    };

    /// The table of `geom` (rebuilt only when its angles changed).
    #[inline]
    fn prepare(&mut self, geom: &ScanGeometry) -> &[[f64; 2]; MAX_BEAMS] {
        let key = (
            geom.angle_min_rad.to_bits(),
            geom.angle_increment_rad.to_bits(),
        );
        if self.key != Some(key) {
            self.fill(geom);
            self.key = Some(key);
        }
        &self.dir
    }

    #[cold]
    #[inline(never)]
    fn fill(&mut self, geom: &ScanGeometry) {
        for (i, d) in self.dir.iter_mut().enumerate() {
            let a = geom.angle_rad(i);
            // The same expressions as beam_body_frd(1, a).
            *d = [a.cos(), -a.sin()];
        }
    }
}

impl std::fmt::Debug for BeamTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BeamTable")
            .field(
                "key",
                &self
                    .key
                    .map(|(a, b)| (f64::from_bits(a), f64::from_bits(b))),
            )
            .finish_non_exhaustive()
    }
}

/// Obstacle features of one scan in the NED x-y plane, indexed by beam.
/// About 35 kB (the features and the cached beam directions of the scan
/// geometry): keep one per service (boxed or static) and reuse it.
#[derive(Debug, Clone)]
pub struct Features {
    /// World (NED) `[x, y]` of beam i's feature \[m\]; `[NaN, NaN]` = no feature.
    pub xy_m: [[f64; 2]; MAX_BEAMS],
    /// Number of beams of the scan (entries of `xy_m` in use) \[1\].
    pub n: usize,
    /// Number of valid (non-NaN) features \[1\].
    pub n_valid: usize,
    /// Beam directions of the last scan geometry [`project_scan`] saw.
    beams: BeamTable,
}

impl Features {
    /// No features.
    pub fn new() -> Self {
        Self {
            xy_m: [[f64::NAN; 2]; MAX_BEAMS],
            n: 0,
            n_valid: 0,
            beams: BeamTable::EMPTY,
        }
    }

    /// Clears to "no features" in place (no allocation). Keeps the cached
    /// beam directions (they depend on the scan geometry only).
    pub fn clear(&mut self) {
        self.xy_m = [[f64::NAN; 2]; MAX_BEAMS];
        self.n = 0;
        self.n_valid = 0;
    }

    /// The valid features, `[x, y]` \[m\].
    pub fn iter_valid(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.xy_m[..self.n.min(MAX_BEAMS)]
            .iter()
            .copied()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
    }
}

impl Default for Features {
    fn default() -> Self {
        Self::new()
    }
}

/// Per-scan counters of [`project_scan`]. Every beam is counted exactly once,
/// in the first matching class: error, out of range, ground, spike, valid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProjStats {
    /// Beams kept as features.
    pub n_valid: u32,
    /// Beams with a sensor error code (< 20 mm): no return.
    pub n_error: u32,
    /// Beams outside `[range_min_m, range_max_m]`.
    pub n_out_of_range: u32,
    /// Beams whose world point lies at or below `ground_z_m − ground_margin_m`
    /// in height (z down).
    pub n_ground: u32,
    /// Lone spikes.
    pub n_spike: u32,
    /// Added field: the whole scan was rejected (no features) because the
    /// geometry was invalid, the number of ranges differed from `geom.n`, or the
    /// pose was non-finite / not a unit quaternion. Treat as "laser corrupt".
    pub scan_fault: bool,
}

/// Range of a valid return \[m\], or `+∞` for no return: an error code
/// (< [`ERROR_CODE_LIMIT_MM`]) or a range outside `[range_min_m,
/// range_max_m]`. A valid range is always finite, so `+∞` is unambiguous;
/// it is also what the spike test takes for a missing neighbour.
#[inline(always)]
fn range_or_inf(mm: u32, p: &AvoidParams) -> f64 {
    let r = f64::from(mm) * 1e-3;
    if mm < ERROR_CODE_LIMIT_MM || r < p.range_min_m || r > p.range_max_m {
        f64::INFINITY
    } else {
        r
    }
}

/// `!(z <= limit)`: `z` above `limit`, or either of them NaN (one compare).
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn above_or_nan(z: f64, limit: f64) -> bool {
    !(z <= limit)
}

/// §4.2 laser preprocessing: projects a scan onto the NED x-y plane.
///
/// `ranges_mm` are the ranges as the Hokuyo reports them \[mm\]; values < 20 are
/// its error codes (no return). Beam `i` is at sensor angle
/// `angle_min + i·inc` and its body (FRD) point is
/// [`haptop_core::beam_body_frd`]`(r, angle)`; it is moved to NED by the pose
/// (`position_m` \[m\] NED, `attitude_wxyz` body→NED unit quaternion
/// `[w, x, y, z]`), i.e. `p_w = x + R p_b`. A point with
/// `p_w.z > ground_z_m − ground_margin_m` hits the ground (e.g. a tilted vehicle
/// close to the floor) and is rejected. A lone return closer than both
/// neighbours by more than `max(spike_min_jump_m, spike_rel_jump·r)` is a
/// spike (dust, mixed pixel) and is rejected; a missing neighbour counts as
/// infinitely far. Two adjacent close returns are an object and are kept.
///
/// Writes `out` (all beams, NaN = no feature) and returns the counters. On a
/// corrupt scan or pose, `out` has no features and `scan_fault` is set.
/// No allocation.
///
/// Cost: each beam is classified once (its neighbours' ranges roll along),
/// and `cos θ_i`, `sin θ_i` come from a table kept in `out` and rebuilt only
/// when the geometry's angles change, so the loop is a few multiply-adds and
/// compares per beam.
pub fn project_scan(
    ranges_mm: &[u32],
    geom: &ScanGeometry,
    position_m: [f64; 3],
    attitude_wxyz: [f64; 4],
    p: &AvoidParams,
    out: &mut Features,
) -> ProjStats {
    let mut st = ProjStats::default();

    let q = Quaternion::new(
        attitude_wxyz[0],
        attitude_wxyz[1],
        attitude_wxyz[2],
        attitude_wxyz[3],
    );
    let q_norm = q.norm();
    let pose_ok =
        finite3(&position_m) && q_norm.is_finite() && (q_norm - 1.0).abs() <= QUAT_NORM_TOL;
    if !geom.is_valid() || ranges_mm.len() != geom.n || !pose_ok {
        out.clear();
        st.scan_fault = true;
        return st;
    }
    // The rotation as plain numbers: the per-beam loop then costs a few
    // multiply-adds (nalgebra's generic code is slow in debug builds, which the
    // in-process simulator and the tests use).
    let rot = UnitQuaternion::new_normalize(q).to_rotation_matrix();
    let m = rot.matrix();
    // Rows x, y, z of R, first two columns only: a body point of a beam has
    // z = 0 (`haptop_core::beam_body_frd`), and the third column's product
    // with it (±0) changes no sum (at most the sign of an exact zero).
    let rm = [
        [m[(0, 0)], m[(0, 1)]],
        [m[(1, 0)], m[(1, 1)]],
        [m[(2, 0)], m[(2, 1)]],
    ];
    let [px, py, pz] = position_m;
    // The tests below are the documented ones; their parameters are put in
    // a form that makes each a plain compare, with the same outcome for
    // every value (NaN included) as `w_z > limit || w_z.is_nan()` and
    // `d > max(spike_min_jump_m, spike_rel_jump · r)`:
    // * ground: `!(w_z <= limit)`; a NaN limit flags NaN heights only, as
    //   a +∞ limit does;
    let ground_limit_z = match p.ground_z_m - p.ground_margin_m {
        l if l.is_nan() => f64::INFINITY,
        l => l,
    };
    // * spike: `f64::max` ignores a NaN operand. r > 0 is finite, so
    //   `rel · r` is NaN only when rel is, and −∞ · r = −∞ drops out of a
    //   max like NaN does; both NaN: the max is NaN and no compare holds,
    //   as with a +∞ threshold.
    let (jump_min, jump_rel) = match (p.spike_min_jump_m.is_nan(), p.spike_rel_jump.is_nan()) {
        (false, false) => (p.spike_min_jump_m, p.spike_rel_jump),
        (true, false) => (f64::NEG_INFINITY, p.spike_rel_jump),
        (false, true) => (p.spike_min_jump_m, f64::NEG_INFINITY),
        (true, true) => (f64::INFINITY, f64::NEG_INFINITY),
    };
    // A world point can only be non-finite when the position is within a
    // beam's reach (at most 4.3e6 m) of overflowing: check per beam then only.
    let check_finite = !(px.abs() < 1e300 && py.abs() < 1e300);

    let n = geom.n;
    // Entries past the scan hold no feature (what `clear` gives); every
    // entry of the scan is written below.
    out.xy_m[n..].fill([f64::NAN; 2]);
    out.n = n;
    // cos/sin of every beam angle, computed once per geometry.
    let dirs = &out.beams.prepare(geom)[..n];
    let xy = &mut out.xy_m[..n];
    let ranges = &ranges_mm[..n];
    const NONE: [f64; 2] = [f64::NAN; 2];

    // Ranges of the previous, this and the next beam [m], +∞ = no return:
    // each beam is classified once.
    let mut r_prev;
    let mut r = f64::INFINITY;
    let mut r_next = range_or_inf(ranges[0], p);
    for i in 0..n {
        r_prev = r;
        r = r_next;
        r_next = match ranges.get(i + 1) {
            Some(&mm) => range_or_inf(mm, p),
            None => f64::INFINITY,
        };
        if r == f64::INFINITY {
            if ranges[i] < ERROR_CODE_LIMIT_MM {
                st.n_error += 1;
            } else {
                st.n_out_of_range += 1;
            }
            xy[i] = NONE;
            continue;
        }
        // Body (FRD) point beam_body_frd(r, θ_i) = r [cos θ_i, −sin θ_i, 0],
        // then p_w = x + R p_b.
        let [c, s] = dirs[i];
        let (b0, b1) = (r * c, r * s);
        let w_z = pz + rm[2][0] * b0 + rm[2][1] * b1;
        if above_or_nan(w_z, ground_limit_z) {
            st.n_ground += 1;
            xy[i] = NONE;
            continue;
        }
        let rel = jump_rel * r;
        let jump = if rel > jump_min { rel } else { jump_min };
        // Both neighbours farther by more than the jump (r_prev, r_next are
        // +∞ or finite: the rounded difference is monotonic, so the nearer
        // neighbour decides).
        let r_near = if r_next < r_prev { r_next } else { r_prev };
        // Never drop a return the vehicle could reach before it stops
        // (issue 18): a thin pole near the vehicle may give one return.
        let within_reach = r < p.spike_keep_within_m;
        if r_near - r > jump && !within_reach {
            st.n_spike += 1;
            xy[i] = NONE;
            continue;
        }
        let w_x = px + rm[0][0] * b0 + rm[0][1] * b1;
        let w_y = py + rm[1][0] * b0 + rm[1][1] * b1;
        if check_finite && !(w_x.is_finite() && w_y.is_finite()) {
            st.n_error += 1;
            xy[i] = NONE;
            continue;
        }
        xy[i] = [w_x, w_y];
        st.n_valid += 1;
    }
    out.n_valid = st.n_valid as usize;
    st
}

/// Eq. (23), exactly as printed (speed \[m/s\] of the repulsion at distance
/// `d_m` \[m\]):
///
/// * `v_max (d − d*)/(d_crit − d*)` for `d_crit < d < d*` (positive: numerator
///   and denominator are both negative; linear from 0 at d* to v_max at d_crit),
/// * `v_max (d_crit − r_u)/max(ε, d − r_u)` for `d ≤ d_crit` (a hyperbola,
///   v_max at d_crit, → ∞ as d → r_u, capped at `v_max (d_crit − r_u)/ε`),
/// * 0 for `d ≥ d*`.
///
/// Continuous at d* and d_crit (with equal slopes `−v_max/(d* − d_crit)` and
/// `−v_max/(d_crit − r_u)` at d_crit, which coincide for Table 1), and
/// non-increasing. NaN `d_m` (no distance) gives 0; `−∞` the cap; `+∞` 0.
pub fn chi(d_m: f64, p: &AvoidParams) -> f64 {
    if d_m.is_nan() || d_m >= p.d_star_m {
        0.0
    } else if d_m > p.d_crit_m {
        p.v_max_mps * (d_m - p.d_star_m) / (p.d_crit_m - p.d_star_m)
    } else {
        p.v_max_mps * (p.d_crit_m - p.r_u_m) / p.eps_m.max(d_m - p.r_u_m)
    }
}

/// Speed \[m/s\] from which the vehicle stops within `l_m` \[m\]: it flies
/// on for `τ = brake_latency_s`, then brakes at `a = brake_decel_mps2`:
/// `v τ + v²/(2a) = l`, i.e. `v = −aτ + √((aτ)² + 2 a l)`; 0 for `l ≤ 0`.
pub fn brake_speed(l_m: f64, p: &AvoidParams) -> f64 {
    let a = p.brake_decel_mps2;
    let at = a * p.brake_latency_s;
    if l_m > 0.0 {
        (at * at + 2.0 * a * l_m).sqrt() - at
    } else {
        0.0
    }
}

/// The braking limit (issue 18, a departure from Eqs. (7)(8)(23)) on a
/// velocity `v` \[m/s\] (x-y) flown from `from` \[m\]: for every feature
/// (scan and blind memory) in the path tube of radius `R = r_u_m +
/// brake_buffer_m` ahead along `v` (`d∥ > 0`, `d⊥ < R`), the speed toward
/// it, `v·η` (η the unit vector from `from` to it, `d` its distance), may
/// be at most [`brake_speed`]`(d − R)`: the speed from which the vehicle,
/// after `brake_latency_s` and braking at `brake_decel_mps2`, stops
/// `brake_buffer_m` outside r_u of it. The approach component of the most
/// violated constraint is removed, up to [`BRAKE_PASSES`] times (a corner
/// has two). Only approach is ever removed: a retreat or a motion along a
/// wall is kept.
///
/// Why: (23) stops the setpoint at d_crit from a lone wall, but (8)
/// averages over every feature within d*, so a pole with three returns
/// beside a wall with hundreds adds a hundredth of its χ; and the linear
/// ramp of (23) from d* to d_crit asks, from v_max, for `v_max²/(d* −
/// d_crit)` = 8 m/s², beyond the tilt cone. Neither holds the vehicle off.
/// This limit needs no average (one feature in the tube is enough), brakes
/// at what the airframe gives and flies the latency first: a margin that
/// grows with the speed, measured from the vehicle (which covers its
/// tracking error). Features beside the path (the walls of a corridor
/// flown along) do not limit it. No allocation.
pub fn brake_limit(
    f: &Features,
    mem: &BlindMemory,
    from: [f64; 3],
    v: [f64; 2],
    p: &AvoidParams,
) -> [f64; 2] {
    let mut v = v;
    if !(from[0].is_finite() && from[1].is_finite() && v[0].is_finite() && v[1].is_finite()) {
        return v;
    }
    let r = p.r_u_m + p.brake_buffer_m;
    let r2 = r * r;
    for _ in 0..BRAKE_PASSES {
        let n = v[0].hypot(v[1]);
        if n <= 0.0 {
            break;
        }
        let (ux, uy) = (v[0] / n, v[1] / n);
        let mut worst = 0.0;
        let mut eta = [0.0, 0.0];
        let pts = f.xy_m[..f.n.min(MAX_BEAMS)]
            .iter()
            .chain(mem.xy_m[..mem.n.min(MAX_BEAMS)].iter());
        for xy in pts {
            let (dx, dy) = (xy[0] - from[0], xy[1] - from[1]);
            let along = dx * ux + dy * uy;
            let side = dx * uy - dy * ux;
            // ahead and in the tube; NaN (no feature) fails both compares
            if along > 0.0 && side * side < r2 {
                let d = dx.hypot(dy);
                let approach = along * n / d;
                let viol = approach - brake_speed(d - r, p);
                if viol > worst {
                    worst = viol;
                    eta = [dx / d, dy / d];
                }
            }
        }
        if worst <= 0.0 {
            break;
        }
        v = [v[0] - worst * eta[0], v[1] - worst * eta[1]];
    }
    v
}

/// Most constraints [`brake_limit`] enforces one after the other.
pub const BRAKE_PASSES: usize = 3;

/// Applies [`brake_limit`] to the velocity the setpoint will fly, `push +
/// v_ob` (`push` \[m/s\] = the operator's part `ẋ̂_r` of Eq. (6)): that
/// velocity is first saturated at `v_max_mps` (as the trajectory generator
/// bounds `ẋ_d`; saturating here keeps its direction the one the limit
/// judged), then limited. Returns the new `v_ob` \[m/s\] (x-y; z = 0): the
/// limited velocity less `push`. Non-finite input returns `v_ob`
/// unchanged.
pub fn apply_brake_limit(
    f: &Features,
    mem: &BlindMemory,
    from: [f64; 3],
    push: [f64; 3],
    v_ob: [f64; 3],
    p: &AvoidParams,
) -> [f64; 3] {
    let mut v = [push[0] + v_ob[0], push[1] + v_ob[1]];
    let speed = v[0].hypot(v[1]);
    if !speed.is_finite() {
        return v_ob;
    }
    if speed > p.v_max_mps {
        let k = p.v_max_mps / speed;
        v = [v[0] * k, v[1] * k];
    }
    let v = brake_limit(f, mem, from, v, p);
    [v[0] - push[0], v[1] - push[1], 0.0]
}

/// Output of [`v_ob()`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VobOut {
    /// Obstacle velocity `v_ob` of Eq. (8) \[m/s\], NED, z = 0.
    pub v_ob: [f64; 3],
    /// Number of features within `d*` of the setpoint (the `N` of Eq. (8)).
    pub n_inside: u32,
    /// Distance from the setpoint to the nearest feature (any distance) \[m\],
    /// x-y plane; `+∞` when there is no feature.
    pub d_min_m: f64,
    /// Added field: `x_d` was non-finite; `v_ob` is zero.
    pub input_fault: bool,
}

/// Eqs. (7)(8): `v_rep,i = −χ(d_i) η_i`, with `d_i` the x-y distance from the
/// setpoint `x_d` \[m\] to feature i and `η_i` the unit vector from `x_d` to it,
/// for every feature with `d_i < d*`; `v_ob` is their average over the `N`
/// features **inside** d* (DESIGN.md trap 2: not over every laser return).
/// No feature inside d* gives zero. A feature exactly at `x_d` (no direction)
/// counts in N with zero velocity. Non-finite `x_d` gives zero and
/// `input_fault`. No allocation.
pub fn v_ob(f: &Features, x_d: [f64; 3], p: &AvoidParams) -> VobOut {
    v_ob_with_memory(f, &BlindMemory::EMPTY, x_d, p)
}

/// Eq. (7)(8) over the current scan's features **and** the features
/// remembered in the scanner's blind sector ([`BlindMemory`]): every feature
/// within d* of x_d, seen now or remembered, counts once in the average.
/// No allocation.
pub fn v_ob_with_memory(f: &Features, mem: &BlindMemory, x_d: [f64; 3], p: &AvoidParams) -> VobOut {
    let mut out = VobOut {
        v_ob: [0.0; 3],
        n_inside: 0,
        d_min_m: f64::INFINITY,
        input_fault: false,
    };
    if !finite3(&x_d) {
        out.input_fault = true;
        return out;
    }
    let mut acc = [0.0, 0.0];
    accumulate(&f.xy_m[..f.n.min(MAX_BEAMS)], x_d, p, &mut acc, &mut out);
    accumulate(
        &mem.xy_m[..mem.n.min(MAX_BEAMS)],
        x_d,
        p,
        &mut acc,
        &mut out,
    );
    if out.n_inside > 0 {
        let n = f64::from(out.n_inside);
        out.v_ob = [acc[0] / n, acc[1] / n, 0.0];
    }
    out
}

/// Squared distances \[m²\] inside which [`accumulate`] takes its fast path
/// (`sqrt(dx² + dy²)`, accurate to rounding); outside (a feature within
/// 1e-140 m of x_d or beyond 1e140 m, where `dx² + dy²` could underflow or
/// overflow) and for non-finite features it takes the exact `hypot` path.
const D2_FAST_MIN: f64 = 1e-280;
const D2_FAST_MAX: f64 = 1e280;

/// Adds `−χ(d_i) η_i` (7) of every feature within d* to `acc`, counts them
/// in `n_inside` (the N of (8)) and lowers `d_min_m` to the nearest
/// feature's distance.
///
/// Distances are compared squared: a feature with `d_i² ≥ d*²` (with a
/// margin of 1e-9 relative, so that no feature with `d_i < d*` is ever
/// skipped) needs neither a square root nor χ; the nearest distance is the
/// root of the least `d_i²` (the root is monotonic and correctly rounded).
#[inline]
fn accumulate(
    pts: &[[f64; 2]],
    x_d: [f64; 3],
    p: &AvoidParams,
    acc: &mut [f64; 2],
    out: &mut VobOut,
) {
    let d_star = p.d_star_m;
    let d2_gate = d_star * d_star * (1.0 + 1e-9);
    let [mut ax, mut ay] = *acc;
    let mut n_inside = out.n_inside;
    let mut d2_min = f64::INFINITY;
    let mut d_min_slow = f64::INFINITY;
    for xy in pts {
        let (dx, dy) = (xy[0] - x_d[0], xy[1] - x_d[1]);
        let d2 = dx * dx + dy * dy;
        if (D2_FAST_MIN..=D2_FAST_MAX).contains(&d2) {
            if d2 < d2_min {
                d2_min = d2;
            }
            if d2 < d2_gate {
                let d = d2.sqrt();
                if d < d_star {
                    // d > 0 here: d² ≥ D2_FAST_MIN.
                    n_inside += 1;
                    let c = chi(d, p);
                    ax -= c * dx / d;
                    ay -= c * dy / d;
                }
            }
        } else if let Some(d) = slow_distance(*xy, dx, dy) {
            // A distance at the ends of the range (NaN = no feature skipped).
            d_min_slow = d_min_slow.min(d);
            if d < d_star {
                n_inside += 1;
                if d > 0.0 {
                    let c = chi(d, p);
                    ax -= c * dx / d;
                    ay -= c * dy / d;
                }
            }
        }
    }
    *acc = [ax, ay];
    out.n_inside = n_inside;
    out.d_min_m = out.d_min_m.min(d2_min.sqrt()).min(d_min_slow);
}

/// [`accumulate`]'s exact path: `hypot(dx, dy)` of a finite feature, `None`
/// for a non-finite one (no feature). Out of line: it is rare, and a libm
/// call in the loop would make every iteration save its registers.
#[cold]
#[inline(never)]
fn slow_distance(xy: [f64; 2], dx: f64, dy: f64) -> Option<f64> {
    (xy[0].is_finite() && xy[1].is_finite()).then(|| dx.hypot(dy))
}

/// Features remembered where the scanner is blind (§4.3: it sees 270°).
///
/// The paper's hallway argument (§5, Fig. 8) is that inside a hallway "the
/// average repelling velocity has no component along the hallway". That
/// needs the wall *behind* the vehicle as well as the wall ahead; with the
/// rear 90° blind, the features behind are missing and the average pushes
/// the setpoint back, so it never reaches v_max. The walls are static over
/// a second, and the features behind were seen when they were ahead, so we
/// keep each feature of the previous scans that has moved into the blind
/// sector for `blind_memory_s`, within `blind_memory_range_m` of the
/// vehicle. A feature the scanner can see again is dropped from the memory
/// (the fresh scan speaks for it); a person walking in the blind sector
/// leaves a trail at most `blind_memory_s` long, except within
/// `blind_keep_within_m` of the vehicle: what it could reach is kept until
/// the scanner sees its place again (issue 18; a departure from §4.3,
/// which has no memory: a vehicle waiting beside a wall while it turns for
/// the yaw-first rule forgot the wall behind it after 1 s, and the walls it
/// could see pushed it into that one). Fixed capacity, no
/// allocation.
#[derive(Debug, Clone)]
pub struct BlindMemory {
    /// World `[x, y]` \[m\] of each remembered feature.
    pub xy_m: [[f64; 2]; MAX_BEAMS],
    /// When each was seen \[s\].
    pub seen_s: [f64; MAX_BEAMS],
    /// Entries in use.
    pub n: usize,
}

impl Default for BlindMemory {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl BlindMemory {
    /// No remembered features.
    pub const EMPTY: BlindMemory = BlindMemory {
        xy_m: [[f64::NAN; 2]; MAX_BEAMS],
        seen_s: [0.0; MAX_BEAMS],
        n: 0,
    };

    /// Forgets everything (e.g. after a laser fault).
    pub fn clear(&mut self) {
        self.n = 0;
    }

    /// Call once per new scan, *before* projecting it, with the previous
    /// scan's features `prev` (taken at `prev_s`), the time `now_s` and the
    /// vehicle's current position and yaw. Keeps remembered features that
    /// are still blind, recent and near; then adds the previous scan's
    /// features that the scanner can no longer see. No allocation.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        prev: &Features,
        prev_s: f64,
        now_s: f64,
        position_m: [f64; 3],
        yaw_rad: f64,
        geom: &ScanGeometry,
        p: &AvoidParams,
    ) {
        if p.blind_memory_s.is_nan()
            || p.blind_memory_s <= 0.0
            || !finite3(&position_m)
            || !yaw_rad.is_finite()
            || !now_s.is_finite()
        {
            self.n = 0;
            return;
        }
        let lo = geom.angle_min_rad;
        let hi = geom.angle_min_rad + geom.angle_increment_rad * (geom.n.saturating_sub(1)) as f64;
        // the range of a feature in the blind sector, None elsewhere
        let blind = |xy: [f64; 2]| -> Option<f64> {
            let (dx, dy) = (xy[0] - position_m[0], xy[1] - position_m[1]);
            let r = dx.hypot(dy);
            if r.is_nan() || r > p.blind_memory_range_m {
                return None;
            }
            // Bearing in the scanner frame (ccw positive; NED bearing is cw).
            let theta = -haptop_core::wrap_pi(dy.atan2(dx) - yaw_rad);
            (!(lo..=hi).contains(&theta)).then_some(r)
        };
        let mut k = 0;
        for i in 0..self.n.min(MAX_BEAMS) {
            let xy = self.xy_m[i];
            // recent, or within reach (issue 18): a wall the vehicle
            // waits beside while it turns is not forgotten after 1 s
            let keep = blind(xy).is_some_and(|r| {
                now_s - self.seen_s[i] <= p.blind_memory_s || r <= p.blind_keep_within_m
            });
            if keep {
                self.xy_m[k] = xy;
                self.seen_s[k] = self.seen_s[i];
                k += 1;
            }
        }
        if now_s - prev_s <= p.blind_memory_s {
            for xy in prev.iter_valid() {
                if k >= MAX_BEAMS {
                    break;
                }
                if blind(xy).is_some() {
                    self.xy_m[k] = xy;
                    self.seen_s[k] = prev_s;
                    k += 1;
                }
            }
        }
        self.n = k;
    }
}

/// Output of [`BlindSpot::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Hold translation (brake and hold `x̂_r`); yaw only.
    pub hold_translation: bool,
    /// Yaw the vehicle should turn to \[rad\], in (−π, π]; NaN = no yaw demand.
    pub yaw_target_rad: f64,
    /// Added field: an input was non-finite; translation is held.
    pub input_fault: bool,
}

/// §4.3 blind-spot rule with hysteresis.
///
/// The scanner sees 270°. When the bearing of the commanded displacement
/// `x_r − x_d` (x-y plane) lies outside ±`fov_half_deg` of the heading,
/// translation is held and the yaw target is the displacement bearing; the
/// hold is released once the bearing is within ±`resume_half_deg`. From the
/// moment the rule triggers until the displacement is shorter than
/// `blind_min_displacement_m`, the yaw target keeps pointing along the
/// displacement, so the translation stays in the forward half.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BlindSpot {
    held: bool,
    tracking: bool,
}

impl BlindSpot {
    /// No hold, no yaw demand.
    pub fn new() -> Self {
        Self::default()
    }

    /// True while translation is held.
    pub fn is_holding(&self) -> bool {
        self.held
    }

    /// §4.3: one step. `x_r` operator reference \[m\] NED, `x_d` current setpoint
    /// \[m\] NED, `yaw_rad` the vehicle's current heading \[rad\] (the scanner is
    /// fixed to the body). Non-finite input: hold translation, no yaw demand,
    /// `input_fault`, state unchanged. No allocation.
    pub fn step(&mut self, x_r: [f64; 3], x_d: [f64; 3], yaw_rad: f64, p: &AvoidParams) -> Gate {
        self.step_mode(x_r, x_d, yaw_rad, false, p)
    }

    /// True when the operator is fine-positioning: the joystick inside its
    /// position sphere (`in_sphere`) and the reference rate `xd_r` \[m/s\]
    /// below `blind_fine_speed_mps`. Non-finite rates are not fine.
    pub fn fine_positioning(in_sphere: bool, xd_r: [f64; 3], p: &AvoidParams) -> bool {
        in_sphere && finite3(&xd_r) && xd_r[0].hypot(xd_r[1]) < p.blind_fine_speed_mps
    }

    /// [`BlindSpot::step`] knowing the joystick's mode: with `position_mode`
    /// (the joystick inside its position sphere) the rule starts only for a
    /// displacement beyond `blind_position_mode_min_m`; once started it runs
    /// on until the displacement is below `blind_min_displacement_m`.
    pub fn step_mode(
        &mut self,
        x_r: [f64; 3],
        x_d: [f64; 3],
        yaw_rad: f64,
        position_mode: bool,
        p: &AvoidParams,
    ) -> Gate {
        if !(finite3(&x_r) && finite3(&x_d) && yaw_rad.is_finite()) {
            return Gate {
                hold_translation: true,
                yaw_target_rad: f64::NAN,
                input_fault: true,
            };
        }
        let (dx, dy) = (x_r[0] - x_d[0], x_r[1] - x_d[1]);
        let d = dx.hypot(dy);
        let start_min = if position_mode {
            p.blind_position_mode_min_m
        } else {
            p.blind_min_displacement_m
        };
        if d < p.blind_min_displacement_m || (!self.tracking && d < start_min) {
            self.held = false;
            self.tracking = false;
            return Gate {
                hold_translation: false,
                yaw_target_rad: f64::NAN,
                input_fault: false,
            };
        }
        let bearing = dy.atan2(dx);
        let off_deg = wrap_pi(bearing - yaw_rad).abs().to_degrees();
        if self.held {
            if off_deg <= p.resume_half_deg {
                self.held = false;
            }
        } else if off_deg > p.fov_half_deg {
            self.held = true;
            self.tracking = true;
        }
        Gate {
            hold_translation: self.held,
            yaw_target_rad: if self.tracking {
                wrap_pi(bearing)
            } else {
                f64::NAN
            },
            input_fault: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use haptop_core::beam_body_frd;

    /// The cached beam directions are exactly `beam_body_frd(1, θ_i)`, are
    /// rebuilt when `angle_min` or `angle_increment` change (and only then),
    /// and survive `clear` and a change of `n` alone.
    #[test]
    fn beam_table_follows_the_geometry() {
        let mut f = Features::new();
        assert_eq!(f.beams.key, None);
        let check = |f: &Features, g: &ScanGeometry| {
            for i in 0..MAX_BEAMS {
                let b = beam_body_frd(1.0, g.angle_rad(i));
                let [c, s] = f.beams.dir[i];
                assert_eq!(
                    (c.to_bits(), s.to_bits()),
                    (b[0].to_bits(), b[1].to_bits()),
                    "beam {i}"
                );
            }
        };
        let g = ScanGeometry::default();
        f.beams.prepare(&g);
        check(&f, &g);
        let key = f.beams.key;
        assert!(key.is_some());
        f.clear();
        assert_eq!(f.beams.key, key, "clear keeps the table");
        f.beams.prepare(&ScanGeometry { n: 100, ..g });
        assert_eq!(f.beams.key, key, "n alone does not rebuild");
        check(&f, &g);
        for g2 in [
            ScanGeometry {
                angle_min_rad: g.angle_min_rad + 1e-9,
                ..g
            },
            ScanGeometry {
                angle_increment_rad: g.angle_increment_rad * 2.0,
                n: 500,
                ..g
            },
            ScanGeometry::from_pp(44, 725, 1024, 384).unwrap(),
        ] {
            f.beams.prepare(&g2);
            assert_ne!(f.beams.key, key, "{g2:?} must rebuild the table");
            check(&f, &g2);
        }
        // Back to the first geometry: rebuilt again, identical to the first.
        f.beams.prepare(&g);
        assert_eq!(f.beams.key, key);
        check(&f, &g);
    }

    /// A scan projected into a `Features` that last saw another geometry is
    /// bit for bit the one projected into a fresh `Features`.
    #[test]
    fn projection_after_a_geometry_change_uses_the_new_angles() {
        let p = AvoidParams::default();
        let q = [1.0, 0.0, 0.0, 0.0];
        let pos = [0.3, -0.2, -1.0];
        let a = ScanGeometry::default();
        let b = ScanGeometry::from_pp(44, 725, 1024, 384).unwrap();
        let ranges_a = vec![2000u32; a.n];
        let ranges_b: Vec<u32> = (0..b.n as u32).map(|i| 1500 + 3 * i).collect();
        let mut reused = Box::new(Features::new());
        project_scan(&ranges_a, &a, pos, q, &p, &mut reused);
        let st = project_scan(&ranges_b, &b, pos, q, &p, &mut reused);
        let mut fresh = Box::new(Features::new());
        let st_fresh = project_scan(&ranges_b, &b, pos, q, &p, &mut fresh);
        assert_eq!(st, st_fresh);
        assert_eq!(st.n_valid as usize, b.n);
        assert_eq!((reused.n, reused.n_valid), (fresh.n, fresh.n_valid));
        for (i, (u, v)) in reused.xy_m.iter().zip(fresh.xy_m.iter()).enumerate() {
            assert_eq!(
                (u[0].to_bits(), u[1].to_bits()),
                (v[0].to_bits(), v[1].to_bits()),
                "beam {i}"
            );
        }
        // Beams past the shorter scan hold no feature.
        assert!(reused.xy_m[b.n..]
            .iter()
            .all(|v| v[0].is_nan() && v[1].is_nan()));
    }
}
