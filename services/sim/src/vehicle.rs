//! Hexacopter rigid-body physics, Eq. (2a)(2b)(2c), with first-order motor
//! lag, body drag on the air-relative velocity, rotor gyroscopic and spin-up
//! reaction torques, and a ground plane at z = 0.
//!
//! Frames: inertial NED (gravity `+g e3`), body FRD. The rotors push along
//! −body z (up at hover), so `m ẍ = −T R e3 + m g e3 + F_aero` as in (15a).
//! The paper prints (2a) with `F_t,i = c_T ϖ² e3`; with z down the thrust is
//! along `−e3`, which is what (15a) and the paper's torque `Γ` below (15) use.
//!
//! The numbers of the vehicle live in one place, [`VehicleParams::flybox`].

use controller::CtrlParams;
use haptop_config_schema as cs;
use haptop_core::{a3, finite3, v3, Matrix3, UnitQuaternion, Vector3, G_MPS2};
use nalgebra::Quaternion;

/// Number of rotors of the hexacopter.
pub const N_ROTORS: usize = 6;

/// Longest integration sub-step \[s\]: [`Vehicle::step`] splits its `dt_s`
/// into RK4 sub-steps no longer than this.
pub const SUBSTEP_MAX_S: f64 = 0.001;

/// Longest `dt_s` one [`Vehicle::step`] accepts \[s\]; longer steps are
/// clamped to it and reported.
pub const DT_MAX_S: f64 = 0.1;

/// Physical parameters of the hexacopter. [`Default`] is [`VehicleParams::flybox`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleParams {
    /// Mass `m` \[kg\]. Range (0.1, 20]. Flybox: 1.5 (airframe, battery,
    /// Atom board and the 210 g Hokuyo UTM-30LN).
    pub mass_kg: f64,
    /// Principal moments of inertia `J = diag(Jxx, Jyy, Jzz)` in body FRD
    /// \[kg m²\]. Range (1e-4, 10] each. Flybox: (0.020, 0.020, 0.035): six
    /// ~60 g motor+prop units at 0.25 m give 0.0225 kg m² about z and half of
    /// it about x/y; the 0.9 kg hub (battery, electronics, laser on top) adds
    /// ~0.01 about x/y and ~0.0125 about z.
    pub inertia_kgm2: [f64; 3],
    /// Rotor hub positions `d_i` in body FRD \[m\]. Each |d_i| in (0.05, 2].
    /// Flybox: arm length 0.25 m, rotor i at azimuth 30° + 60° i measured from
    /// body x towards body y (i = 0 front-right, then clockwise seen from
    /// above), in the plane of the centre of mass.
    pub rotor_pos_body_m: [[f64; 3]; N_ROTORS],
    /// Sign `λ_i` of rotor i's drag (reaction) torque about body z (FRD):
    /// `Q_i = λ_i c_Q ϖ_i² e3`. `+1`: the rotor turns counter-clockwise seen
    /// from above (its angular momentum points up, −z), so its drag turns the
    /// airframe clockwise seen from above (+z in FRD). Each must be ±1.
    /// Flybox: alternating `[+1, −1, +1, −1, +1, −1]`.
    pub rotor_lambda: [f64; N_ROTORS],
    /// Thrust coefficient `c_T`: `F_t,i = c_T ϖ_i²` \[N/(rad/s)²\]. Range
    /// (1e-8, 1e-3]. Flybox: 5.0e-6, an 8-inch propeller (`C_T ≈ 0.1`,
    /// `c_T = C_T ρ D⁴ / 4π²`).
    pub c_t_n_per_radps2: f64,
    /// Drag-torque coefficient `c_Q`: `|Q_i| = c_Q ϖ_i²` \[N m/(rad/s)²\].
    /// Range (1e-10, 1e-4]. Flybox: 8.0e-8 (`c_Q/c_T` = 16 mm, typical for 8").
    pub c_q_nm_per_radps2: f64,
    /// Minimum (idle) rotor speed `ϖ_min` \[rad/s\]. Range \[0, ϖ_max).
    /// Flybox: 100 rad/s (ESCs keep the motors spinning in flight).
    pub rotor_min_radps: f64,
    /// Maximum rotor speed `ϖ_max` \[rad/s\]. Range (0, 10000]. Flybox:
    /// 940 rad/s (≈ 9000 rpm), so that `T_max = 6 c_T ϖ_max² = 26.5 N`,
    /// `T_max / m g = 1.80`: hover needs 55.6 % of the maximum thrust per rotor
    /// (at 74.5 % of the maximum speed, 700 rad/s).
    pub rotor_max_radps: f64,
    /// Motor time constant `τ_m` of the first-order lag from commanded to
    /// actual rotor speed \[s\]. Range (0.001, 0.2]. Flybox: 0.025.
    pub motor_tau_s: f64,
    /// Rotor (propeller + motor bell) moment of inertia about its axis
    /// \[kg m²\], for the gyroscopic and spin-up reaction torques. Range
    /// \[0, 1e-2\]. Flybox: 2.0e-5.
    pub rotor_inertia_kgm2: f64,
    /// Linear drag coefficient (rotor induced drag / blade flapping), force
    /// `−c_lin (v − wind)` \[N/(m/s)\]. Range \[0, 10\]. Flybox: 0.15.
    pub drag_lin_n_per_mps: f64,
    /// Quadratic (fuselage) drag coefficient, force `−c_quad |v − wind| (v − wind)`
    /// \[N/(m/s)²\]. Range \[0, 10\]. Flybox: 0.05 (½ ρ C_d A with
    /// `C_d A ≈ 0.08 m²`). At 3 m/s air-relative the total drag is 0.9 N.
    pub drag_quad_n_per_mps2: f64,
    /// Rotational aerodynamic damping `Γ_aero = −c_rot ω` \[N m/(rad/s)\].
    /// Range \[0, 1\]. Flybox: 0.002.
    pub rot_drag_nm_per_radps: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self::flybox()
    }
}

impl VehicleParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "vehicle";

    /// The rows of `[vehicle]` (`haptop_config_schema::Param`: key
    /// with unit, range, description). Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_f!("mass_kg", "kg", cs::oc(0.1, 20.0), "mass m", mass_kg),
        cs::param_3!(
            "inertia_kgm2",
            "kg m^2",
            cs::oc(1e-4, 10.0),
            "principal moments of inertia (body FRD)",
            inertia_kgm2
        ),
        cs::param_f!(
            "c_t_n_per_radps2",
            "N/(rad/s)^2",
            cs::oc(1e-8, 1e-3),
            "rotor thrust coefficient c_T",
            c_t_n_per_radps2
        ),
        cs::param_f!(
            "c_q_nm_per_radps2",
            "N m/(rad/s)^2",
            cs::oc(1e-10, 1e-4),
            "rotor drag-torque coefficient c_Q",
            c_q_nm_per_radps2
        ),
        cs::param_f!(
            "rotor_min_radps",
            "rad/s",
            cs::cc(0.0, 10000.0),
            "idle rotor speed (< rotor_max_radps)",
            rotor_min_radps
        ),
        cs::param_f!(
            "rotor_max_radps",
            "rad/s",
            cs::oc(0.0, 10000.0),
            "maximum rotor speed",
            rotor_max_radps
        ),
        cs::param_f!(
            "motor_tau_s",
            "s",
            cs::oc(0.001, 0.2),
            "motor time constant",
            motor_tau_s
        ),
        cs::param_f!(
            "rotor_inertia_kgm2",
            "kg m^2",
            cs::cc(0.0, 1e-2),
            "rotor moment of inertia",
            rotor_inertia_kgm2
        ),
        cs::param_f!(
            "drag_lin_n_per_mps",
            "N/(m/s)",
            cs::cc(0.0, 10.0),
            "linear drag coefficient",
            drag_lin_n_per_mps
        ),
        cs::param_f!(
            "drag_quad_n_per_mps2",
            "N/(m/s)^2",
            cs::cc(0.0, 10.0),
            "quadratic drag coefficient",
            drag_quad_n_per_mps2
        ),
        cs::param_f!(
            "rot_drag_nm_per_radps",
            "N m/(rad/s)",
            cs::cc(0.0, 1.0),
            "rotational aerodynamic damping",
            rot_drag_nm_per_radps
        ),
    ];
}

fn range_err(name: &str, v: f64, allowed: &str) -> String {
    format!("{name} = {v} is out of range: allowed {allowed}")
}

impl VehicleParams {
    /// The Skybotix Flybox hexacopter with the Hokuyo UTM-30LN (paper Fig. 6);
    /// every number is justified on its field.
    pub fn flybox() -> Self {
        let arm_m = 0.25;
        let mut rotor_pos_body_m = [[0.0; 3]; N_ROTORS];
        for (i, d) in rotor_pos_body_m.iter_mut().enumerate() {
            let az = (30.0 + 60.0 * i as f64).to_radians();
            *d = [arm_m * az.cos(), arm_m * az.sin(), 0.0];
        }
        Self {
            mass_kg: 1.5,
            inertia_kgm2: [0.020, 0.020, 0.035],
            rotor_pos_body_m,
            rotor_lambda: [1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
            c_t_n_per_radps2: 5.0e-6,
            c_q_nm_per_radps2: 8.0e-8,
            rotor_min_radps: 100.0,
            rotor_max_radps: 940.0,
            motor_tau_s: 0.025,
            rotor_inertia_kgm2: 2.0e-5,
            drag_lin_n_per_mps: 0.15,
            drag_quad_n_per_mps2: 0.05,
            rot_drag_nm_per_radps: 0.002,
        }
    }

    /// Rotor speed at which the six rotors carry the weight, from
    /// `T = c_T Σ ϖ_i²` (15) = m g: `sqrt(m g / (6 c_T))` \[rad/s\] (700 rad/s for the Flybox).
    pub fn hover_rotor_speed_radps(&self) -> f64 {
        (self.mass_kg * G_MPS2 / (N_ROTORS as f64 * self.c_t_n_per_radps2)).sqrt()
    }

    /// Maximum total thrust `6 c_T ϖ_max²` \[N\] (`T` of (15) at `ϖ_max`;
    /// 26.5 N for the Flybox).
    pub fn thrust_max_n(&self) -> f64 {
        N_ROTORS as f64 * self.c_t_n_per_radps2 * self.rotor_max_radps * self.rotor_max_radps
    }

    /// Minimum total thrust `6 c_T ϖ_min²` \[N\] (`T` of (15) at `ϖ_min`).
    pub fn thrust_min_n(&self) -> f64 {
        N_ROTORS as f64 * self.c_t_n_per_radps2 * self.rotor_min_radps * self.rotor_min_radps
    }

    /// The position controller's parameters for this vehicle: the defaults of
    /// [`CtrlParams`] with this mass and maximum thrust (how the in-process
    /// simulator fills them).
    pub fn ctrl_params(&self) -> CtrlParams {
        CtrlParams::for_vehicle(self.mass_kg, self.thrust_max_n())
    }

    /// Rejects non-finite and out-of-range values, naming the field and its
    /// allowed range; also checks that hover lies strictly inside the rotor
    /// speed limits.
    pub fn validate(&self) -> Result<(), String> {
        let open_closed = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v > lo && v <= hi {
                Ok(())
            } else {
                Err(range_err(name, v, &format!("({lo}, {hi}]")))
            }
        };
        let closed = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(range_err(name, v, &format!("[{lo}, {hi}]")))
            }
        };
        open_closed("mass_kg", self.mass_kg, 0.1, 20.0)?;
        for (i, j) in self.inertia_kgm2.iter().enumerate() {
            open_closed(&format!("inertia_kgm2[{i}]"), *j, 1e-4, 10.0)?;
        }
        for (i, d) in self.rotor_pos_body_m.iter().enumerate() {
            let n = v3(*d).norm();
            if !(finite3(d) && n > 0.05 && n <= 2.0) {
                return Err(format!(
                    "rotor_pos_body_m[{i}] = {d:?} is out of range: allowed |d| in (0.05, 2] m"
                ));
            }
        }
        for (i, l) in self.rotor_lambda.iter().enumerate() {
            if *l != 1.0 && *l != -1.0 {
                return Err(range_err(&format!("rotor_lambda[{i}]"), *l, "-1 or +1"));
            }
        }
        open_closed("c_t_n_per_radps2", self.c_t_n_per_radps2, 1e-8, 1e-3)?;
        open_closed("c_q_nm_per_radps2", self.c_q_nm_per_radps2, 1e-10, 1e-4)?;
        open_closed("rotor_max_radps", self.rotor_max_radps, 0.0, 10000.0)?;
        if !(self.rotor_min_radps.is_finite()
            && self.rotor_min_radps >= 0.0
            && self.rotor_min_radps < self.rotor_max_radps)
        {
            return Err(range_err(
                "rotor_min_radps",
                self.rotor_min_radps,
                "[0, rotor_max_radps)",
            ));
        }
        open_closed("motor_tau_s", self.motor_tau_s, 0.001, 0.2)?;
        closed("rotor_inertia_kgm2", self.rotor_inertia_kgm2, 0.0, 1e-2)?;
        closed("drag_lin_n_per_mps", self.drag_lin_n_per_mps, 0.0, 10.0)?;
        closed("drag_quad_n_per_mps2", self.drag_quad_n_per_mps2, 0.0, 10.0)?;
        closed(
            "rot_drag_nm_per_radps",
            self.rot_drag_nm_per_radps,
            0.0,
            1.0,
        )?;
        let h = self.hover_rotor_speed_radps();
        if !(h > self.rotor_min_radps && h < self.rotor_max_radps) {
            return Err(format!(
                "hover rotor speed {h} rad/s (from mass_kg, c_t_n_per_radps2) is out of range: \
                 allowed (rotor_min_radps, rotor_max_radps) = ({}, {})",
                self.rotor_min_radps, self.rotor_max_radps
            ));
        }
        Ok(())
    }
}

/// The vehicle's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    /// Position of the centre of mass, NED \[m\]. `x_m[2] ≤ 0` (ground at z = 0).
    pub x_m: [f64; 3],
    /// Velocity, NED \[m/s\].
    pub v_mps: [f64; 3],
    /// Attitude, body FRD → NED, unit quaternion (w, x, y, z).
    pub q_wxyz: [f64; 4],
    /// Angular velocity of the body, in body FRD \[rad/s\].
    pub omega_radps: [f64; 3],
    /// Actual rotor speeds `ϖ_i` \[rad/s\] (after the motor lag).
    pub rotor_radps: [f64; N_ROTORS],
    /// Kinematic acceleration `ẍ`, NED \[m/s²\], at the end of the last step
    /// (zero vertical component while resting on the ground). The IMU's
    /// specific force is [`Vehicle::specific_force_body_mps2`].
    pub accel_mps2: [f64; 3],
}

/// The simulated hexacopter.
#[derive(Clone, Copy, Debug)]
pub struct Vehicle {
    /// Current state.
    pub state: VehicleState,
    /// Physical parameters.
    pub params: VehicleParams,
    /// Number of rejected or repaired inputs so far: non-finite rotor
    /// commands (that rotor's command is replaced by its current speed),
    /// non-finite wind (taken as calm), non-finite or non-positive `dt_s`
    /// (step skipped), `dt_s > DT_MAX_S` (clamped), and a step whose result
    /// was not finite (state kept).
    pub input_faults: u64,
}

/// Flat integration state: x(3) v(3) q(4) ω(3) ϖ(6).
const NS: usize = 19;
type Flat = [f64; NS];

fn to_flat(s: &VehicleState) -> Flat {
    let mut f = [0.0; NS];
    f[0..3].copy_from_slice(&s.x_m);
    f[3..6].copy_from_slice(&s.v_mps);
    f[6..10].copy_from_slice(&s.q_wxyz);
    f[10..13].copy_from_slice(&s.omega_radps);
    f[13..19].copy_from_slice(&s.rotor_radps);
    f
}

fn vec_at(f: &Flat, i: usize) -> Vector3<f64> {
    Vector3::new(f[i], f[i + 1], f[i + 2])
}

fn set_vec(f: &mut Flat, i: usize, v: &Vector3<f64>) {
    f[i] = v.x;
    f[i + 1] = v.y;
    f[i + 2] = v.z;
}

fn unit_quat(f: &Flat) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(f[6], f[7], f[8], f[9]))
}

impl Vehicle {
    /// Starts hovering at `x0_m` (NED, z clamped to ≤ 0) with the given yaw
    /// \[rad\]: level, at rest, all rotors at the hover speed.
    pub fn new(p: VehicleParams, x0_m: [f64; 3], yaw0_rad: f64) -> Self {
        let yaw = if yaw0_rad.is_finite() { yaw0_rad } else { 0.0 };
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        let mut x = if finite3(&x0_m) { x0_m } else { [0.0; 3] };
        x[2] = x[2].min(0.0);
        let w = p.hover_rotor_speed_radps();
        Self {
            state: VehicleState {
                x_m: x,
                v_mps: [0.0; 3],
                q_wxyz: [q.w, q.i, q.j, q.k],
                omega_radps: [0.0; 3],
                rotor_radps: [if w.is_finite() { w } else { 0.0 }; N_ROTORS],
                accel_mps2: [0.0; 3],
            },
            params: p,
            input_faults: 0,
        }
    }

    /// Attitude as a unit quaternion (body FRD → NED).
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        let q = self.state.q_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
    }

    /// True while the vehicle rests on (or touches) the ground plane z = 0.
    pub fn on_ground(&self) -> bool {
        self.state.x_m[2] >= 0.0
    }

    /// What an accelerometer at the centre of mass measures: the specific
    /// force `Rᵀ(ẍ − g e3)` of (2a) in body FRD \[m/s²\] (≈ (0, 0, −g) at hover).
    pub fn specific_force_body_mps2(&self) -> [f64; 3] {
        let a = v3(self.state.accel_mps2) - Vector3::new(0.0, 0.0, G_MPS2);
        a3(&(self.attitude().inverse() * a))
    }

    /// Total rotor thrust `T = c_T Σ ϖ_i²` (15) \[N\] at the current rotor speeds.
    pub fn thrust_n(&self) -> f64 {
        self.params.c_t_n_per_radps2 * self.state.rotor_radps.iter().map(|w| w * w).sum::<f64>()
    }

    /// Time derivative of the flat state: Eq. (2a)(2b)(2c) plus motor lag.
    fn deriv(&self, f: &Flat, cmd: &[f64; N_ROTORS], wind: &Vector3<f64>) -> Flat {
        let p = &self.params;
        let mut d = [0.0; NS];
        let v = vec_at(f, 3);
        let q = unit_quat(f);
        let omega = vec_at(f, 10);
        let e3 = Vector3::z();

        let mut thrust = 0.0;
        let mut torque = Vector3::zeros();
        let mut lambda_w = 0.0; // Σ λ_i ϖ_i
        let mut lambda_wdot = 0.0; // Σ λ_i ϖ̇_i
        for i in 0..N_ROTORS {
            let w = f[13 + i].max(0.0);
            let wdot = (cmd[i] - f[13 + i]) / p.motor_tau_s;
            d[13 + i] = wdot;
            let fi = p.c_t_n_per_radps2 * w * w;
            thrust += fi;
            // d_i × F_t,i with F_t,i = −c_T ϖ² e3 (up in FRD), and the drag
            // torque λ_i c_Q ϖ² e3 (2c).
            torque += v3(p.rotor_pos_body_m[i]).cross(&(-fi * e3));
            torque.z += p.rotor_lambda[i] * p.c_q_nm_per_radps2 * w * w;
            lambda_w += p.rotor_lambda[i] * w;
            lambda_wdot += p.rotor_lambda[i] * wdot;
        }
        // Rotor angular momentum h_r = −J_r Σ λ_i ϖ_i e3 (λ = +1 spins about −z):
        // gyroscopic −ω × h_r and spin-up reaction −ḣ_r.
        torque += p.rotor_inertia_kgm2 * lambda_w * omega.cross(&e3);
        torque.z += p.rotor_inertia_kgm2 * lambda_wdot;
        // Γ_aero: rotational damping.
        torque -= p.rot_drag_nm_per_radps * omega;

        // (2a): m ẍ = −T R e3 + m g e3 + F_aero, drag on the air-relative velocity.
        let v_rel = v - wind;
        let f_aero = -p.drag_lin_n_per_mps * v_rel - p.drag_quad_n_per_mps2 * v_rel.norm() * v_rel;
        let acc = q * (-thrust * e3) / p.mass_kg + G_MPS2 * e3 + f_aero / p.mass_kg;

        // (2b): q̇ = ½ q ⊗ (0, ω).
        let qq = Quaternion::new(f[6], f[7], f[8], f[9]);
        let qdot = qq * Quaternion::new(0.0, omega.x, omega.y, omega.z) * 0.5;

        // (2c): J ω̇ = −ω × J ω + Γ.
        let j = Matrix3::from_diagonal(&v3(p.inertia_kgm2));
        let jw = j * omega;
        let wdot = Vector3::new(
            (torque.x - omega.cross(&jw).x) / p.inertia_kgm2[0],
            (torque.y - omega.cross(&jw).y) / p.inertia_kgm2[1],
            (torque.z - omega.cross(&jw).z) / p.inertia_kgm2[2],
        );

        set_vec(&mut d, 0, &v);
        set_vec(&mut d, 3, &acc);
        d[6] = qdot.w;
        d[7] = qdot.i;
        d[8] = qdot.j;
        d[9] = qdot.k;
        set_vec(&mut d, 10, &wdot);
        d
    }

    /// Eq. (2a)(2b)(2c): rotor thrust c_T ϖ² along −body z, reaction torque
    /// λ_i c_Q ϖ², d_i × F_t,i, first-order motor lag toward the commanded
    /// speeds (clamped to \[ϖ_min, ϖ_max\]), F_aero = linear + quadratic drag on
    /// the air-relative velocity (v − wind), rotor gyroscopic and spin-up
    /// reaction torques, rotational damping Γ_aero. Integrates `dt_s` with
    /// RK4 sub-steps of at most [`SUBSTEP_MAX_S`], renormalising the
    /// quaternion. A ground plane at z = 0: the vehicle cannot go below it;
    /// touching it stops its downward, horizontal and angular motion.
    ///
    /// Faults (counted in `input_faults`, never NaN in the state): a
    /// non-finite rotor command holds that rotor's current speed; non-finite
    /// wind is calm; a non-finite or non-positive `dt_s` skips the step;
    /// `dt_s > DT_MAX_S` is clamped; a non-finite result keeps the old state.
    /// No heap allocation.
    pub fn step(&mut self, rotor_cmd_radps: [f64; 6], wind_mps: [f64; 3], dt_s: f64) {
        let p = self.params;
        if !dt_s.is_finite() || dt_s <= 0.0 {
            self.input_faults += 1;
            return;
        }
        let dt = if dt_s > DT_MAX_S {
            self.input_faults += 1;
            DT_MAX_S
        } else {
            dt_s
        };
        let mut cmd = [0.0; N_ROTORS];
        let mut bad_cmd = false;
        for i in 0..N_ROTORS {
            let c = if rotor_cmd_radps[i].is_finite() {
                rotor_cmd_radps[i]
            } else {
                bad_cmd = true;
                self.state.rotor_radps[i]
            };
            cmd[i] = c.clamp(p.rotor_min_radps, p.rotor_max_radps);
        }
        if bad_cmd {
            self.input_faults += 1;
        }
        let wind = if finite3(&wind_mps) {
            v3(wind_mps)
        } else {
            self.input_faults += 1;
            Vector3::zeros()
        };

        let n_sub = ((dt / SUBSTEP_MAX_S).ceil() as usize).max(1);
        let h = dt / n_sub as f64;
        let mut f = to_flat(&self.state);
        for _ in 0..n_sub {
            let k1 = self.deriv(&f, &cmd, &wind);
            let k2 = self.deriv(&axpy(&f, 0.5 * h, &k1), &cmd, &wind);
            let k3 = self.deriv(&axpy(&f, 0.5 * h, &k2), &cmd, &wind);
            let k4 = self.deriv(&axpy(&f, h, &k3), &cmd, &wind);
            for i in 0..NS {
                f[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            // Renormalise the quaternion.
            let n = (f[6] * f[6] + f[7] * f[7] + f[8] * f[8] + f[9] * f[9]).sqrt();
            for qi in &mut f[6..10] {
                *qi /= n;
            }
            // Ground plane z = 0.
            if f[2] >= 0.0 {
                f[2] = 0.0;
                f[5] = f[5].min(0.0);
                if f[5] == 0.0 {
                    // resting: friction holds it, the legs stop the rotation
                    f[3] = 0.0;
                    f[4] = 0.0;
                    f[10] = 0.0;
                    f[11] = 0.0;
                    f[12] = 0.0;
                }
            }
        }
        if f.iter().any(|x| !x.is_finite()) {
            self.input_faults += 1;
            return;
        }
        let d = self.deriv(&f, &cmd, &wind);
        let mut accel = [d[3], d[4], d[5]];
        if f[2] >= 0.0 && accel[2] > 0.0 {
            accel = [0.0; 3]; // the ground carries the rest of the weight
        }
        self.state = VehicleState {
            x_m: [f[0], f[1], f[2]],
            v_mps: [f[3], f[4], f[5]],
            q_wxyz: [f[6], f[7], f[8], f[9]],
            omega_radps: [f[10], f[11], f[12]],
            rotor_radps: [f[13], f[14], f[15], f[16], f[17], f[18]],
            accel_mps2: accel,
        };
    }
}

/// `f + a k` on the flat state.
fn axpy(f: &Flat, a: f64, k: &Flat) -> Flat {
    let mut r = *f;
    for i in 0..NS {
        r[i] += a * k[i];
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    #[test]
    fn flybox_numbers_are_consistent() {
        let p = VehicleParams::flybox();
        assert_eq!(p.validate(), Ok(()));
        let w = p.mass_kg * G_MPS2;
        let ratio = p.thrust_max_n() / w;
        assert!((1.75..=2.05).contains(&ratio), "T_max/mg = {ratio}");
        let per_rotor = (w / 6.0) / (p.c_t_n_per_radps2 * p.rotor_max_radps.powi(2));
        assert!(
            (0.5..=0.6).contains(&per_rotor),
            "hover thrust fraction {per_rotor}"
        );
        assert!((p.hover_rotor_speed_radps() - 700.2).abs() < 0.1);
        // Alternating rotor directions, symmetric layout: Σλ = 0, Σ d = 0.
        assert_eq!(p.rotor_lambda.iter().sum::<f64>(), 0.0);
        let s: Vector3<f64> = p.rotor_pos_body_m.iter().map(|d| v3(*d)).sum();
        assert!(s.norm() < 1e-12);
        assert_eq!(
            Vehicle::new(p, [0.0; 3], 0.0).params,
            VehicleParams::default()
        );
        let c = p.ctrl_params();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.mass_kg, p.mass_kg);
        assert_eq!(c.thrust_max_n, p.thrust_max_n());
    }

    #[test]
    fn validate_rejects_bad_fields() {
        type Setter = fn(&mut VehicleParams);
        let cases: [(&str, Setter); 9] = [
            ("mass_kg", |p| p.mass_kg = f64::NAN),
            ("inertia_kgm2[1]", |p| p.inertia_kgm2[1] = 0.0),
            ("rotor_pos_body_m[3]", |p| p.rotor_pos_body_m[3] = [0.0; 3]),
            ("rotor_lambda[2]", |p| p.rotor_lambda[2] = 0.5),
            ("c_t_n_per_radps2", |p| p.c_t_n_per_radps2 = -1.0),
            ("rotor_min_radps", |p| p.rotor_min_radps = 2000.0),
            ("motor_tau_s", |p| p.motor_tau_s = f64::INFINITY),
            ("drag_quad_n_per_mps2", |p| p.drag_quad_n_per_mps2 = -0.1),
            ("hover rotor speed", |p| p.mass_kg = 10.0),
        ];
        for (name, set) in cases {
            let mut p = VehicleParams::flybox();
            set(&mut p);
            let e = p.validate().expect_err(name);
            assert!(e.contains(name) && e.contains("allowed"), "{e}");
        }
    }

    #[test]
    fn open_loop_hover_is_an_equilibrium() {
        let p = VehicleParams::flybox();
        let mut v = Vehicle::new(p, [0.0, 0.0, -1.0], 0.7);
        let w = p.hover_rotor_speed_radps();
        for _ in 0..2000 {
            v.step([w; 6], [0.0; 3], DT);
        }
        // 2 s with hover speeds, no wind: drifts less than 1 µm, stays level.
        let dx = (v3(v.state.x_m) - Vector3::new(0.0, 0.0, -1.0)).norm();
        assert!(dx < 1e-6, "drift {dx}");
        assert!(v3(v.state.omega_radps).norm() < 1e-9);
        assert!((v.attitude() * Vector3::z() - Vector3::z()).norm() < 1e-9);
        let f = v.specific_force_body_mps2();
        assert!((f[2] + G_MPS2).abs() < 1e-6, "specific force {f:?}");
    }

    #[test]
    fn free_fall_with_rotors_at_idle_matches_gravity_and_ground_stops_it() {
        let mut p = VehicleParams::flybox();
        p.drag_lin_n_per_mps = 0.0;
        p.drag_quad_n_per_mps2 = 0.0;
        p.rotor_min_radps = 0.0;
        p.motor_tau_s = 0.001;
        let mut v = Vehicle::new(p, [0.0, 0.0, -20.0], 0.0);
        v.state.rotor_radps = [0.0; 6];
        for _ in 0..1000 {
            v.step([0.0; 6], [0.0; 3], DT);
        }
        // z(1 s) = −20 + g/2 (no thrust, no drag).
        assert!(
            (v.state.x_m[2] - (-20.0 + 0.5 * G_MPS2)).abs() < 1e-6,
            "{:?}",
            v.state.x_m
        );
        assert!((v.state.v_mps[2] - G_MPS2).abs() < 1e-6);
        for _ in 0..3000 {
            v.step([0.0; 6], [0.0; 3], DT);
        }
        assert_eq!(v.state.x_m[2], 0.0, "cannot go below the ground");
        assert!(v.on_ground());
        assert_eq!(v.state.v_mps, [0.0; 3]);
        assert_eq!(v.state.accel_mps2, [0.0; 3]);
    }

    #[test]
    fn motor_lag_is_first_order_with_tau() {
        let p = VehicleParams::flybox();
        let mut v = Vehicle::new(p, [0.0, 0.0, -50.0], 0.0);
        let w0 = v.state.rotor_radps[0];
        let w1 = 900.0;
        let n = (p.motor_tau_s / DT).round() as usize;
        for _ in 0..n {
            v.step([w1; 6], [0.0; 3], DT);
        }
        // After one time constant: 63.2 % of the step.
        let frac = (v.state.rotor_radps[0] - w0) / (w1 - w0);
        assert!((frac - (1.0 - (-1.0f64).exp())).abs() < 1e-6, "{frac}");
        // Commands beyond the limits are clamped.
        for _ in 0..1000 {
            v.step([5000.0; 6], [0.0; 3], DT);
        }
        assert!((v.state.rotor_radps[0] - p.rotor_max_radps).abs() < 1e-6);
    }

    #[test]
    fn wind_drag_force_matches_model() {
        // Hold the vehicle at hover thrust in 3 m/s wind from the south (air
        // moving north): initial acceleration = drag / m = 0.9 N / 1.5 kg.
        let p = VehicleParams::flybox();
        let mut v = Vehicle::new(p, [0.0, 0.0, -1.0], 0.0);
        let w = p.hover_rotor_speed_radps();
        v.step([w; 6], [3.0, 0.0, 0.0], DT);
        let want = (p.drag_lin_n_per_mps * 3.0 + p.drag_quad_n_per_mps2 * 9.0) / p.mass_kg;
        assert!(
            (v.state.accel_mps2[0] - want).abs() < 1e-3 * want,
            "{:?}",
            v.state.accel_mps2
        );
        assert!((want - 0.6).abs() < 1e-12);
    }

    #[test]
    fn differential_rotor_speeds_give_torques_of_the_right_sign() {
        let p = VehicleParams::flybox();
        let w = p.hover_rotor_speed_radps();
        // Front rotors (0: 30°, 5: 330°) faster: nose up = positive pitch rate (FRD).
        let mut v = Vehicle::new(p, [0.0, 0.0, -10.0], 0.0);
        v.state.rotor_radps = [w + 50.0, w, w, w, w, w + 50.0];
        v.step([w + 50.0, w, w, w, w, w + 50.0], [0.0; 3], DT);
        assert!(v.state.omega_radps[1] > 1e-3, "{:?}", v.state.omega_radps);
        assert!(v.state.omega_radps[0].abs() < 1e-9);
        // Right rotors (0, 1, 2 at 30°, 90°, 150°) faster: left wing down = negative roll.
        let mut v = Vehicle::new(p, [0.0, 0.0, -10.0], 0.0);
        let c = [w + 50.0, w + 50.0, w + 50.0, w, w, w];
        v.state.rotor_radps = c;
        v.step(c, [0.0; 3], DT);
        assert!(v.state.omega_radps[0] < -1e-3, "{:?}", v.state.omega_radps);
        // λ = +1 rotors faster: yaw rate along +z (clockwise seen from above).
        let mut v = Vehicle::new(p, [0.0, 0.0, -10.0], 0.0);
        let c = [w + 50.0, w - 50.0, w + 50.0, w - 50.0, w + 50.0, w - 50.0];
        v.state.rotor_radps = c;
        v.step(c, [0.0; 3], DT);
        assert!(v.state.omega_radps[2] > 1e-4, "{:?}", v.state.omega_radps);
    }

    #[test]
    fn bad_inputs_are_counted_and_never_make_nan() {
        let p = VehicleParams::flybox();
        let mut v = Vehicle::new(p, [0.0, 0.0, -1.0], f64::NAN);
        let w = p.hover_rotor_speed_radps();
        v.step([f64::NAN, w, w, w, w, w], [0.0; 3], DT);
        v.step([w; 6], [f64::INFINITY, 0.0, 0.0], DT);
        v.step([w; 6], [0.0; 3], f64::NAN);
        v.step([w; 6], [0.0; 3], -1.0);
        v.step([w; 6], [0.0; 3], 5.0); // clamped to DT_MAX_S
        assert_eq!(v.input_faults, 5);
        let s = v.state;
        let all = s
            .x_m
            .iter()
            .chain(&s.v_mps)
            .chain(&s.q_wxyz)
            .chain(&s.omega_radps)
            .chain(&s.rotor_radps)
            .chain(&s.accel_mps2);
        assert!(all.into_iter().all(|x| x.is_finite()));
        // The NaN command held rotor 0 at hover: still near hover after 0.1 s.
        assert!(
            (v3(s.x_m) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3,
            "{:?}",
            s.x_m
        );
    }

    #[test]
    fn energy_is_conserved_in_torque_free_tumbling() {
        // RK4 accuracy check on (2b)(2c): no rotors, no drag, an asymmetric spin.
        let mut p = VehicleParams::flybox();
        p.rotor_min_radps = 0.0;
        p.rot_drag_nm_per_radps = 0.0;
        p.inertia_kgm2 = [0.02, 0.03, 0.045];
        let mut v = Vehicle::new(p, [0.0, 0.0, -1000.0], 0.0);
        v.state.rotor_radps = [0.0; 6];
        v.state.omega_radps = [3.0, 0.2, 1.0];
        let energy = |o: [f64; 3]| {
            0.5 * (p.inertia_kgm2[0] * o[0] * o[0]
                + p.inertia_kgm2[1] * o[1] * o[1]
                + p.inertia_kgm2[2] * o[2] * o[2])
        };
        let e0 = energy(v.state.omega_radps);
        for _ in 0..2000 {
            v.step([0.0; 6], [0.0; 3], DT);
        }
        let e1 = energy(v.state.omega_radps);
        assert!(
            ((e1 - e0) / e0).abs() < 1e-9,
            "relative energy drift {}",
            (e1 - e0) / e0
        );
        let qn: f64 = v.state.q_wxyz.iter().map(|x| x * x).sum();
        assert!((qn - 1.0).abs() < 1e-12);
    }
}
