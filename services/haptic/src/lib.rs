//! The ground-station haptic loop (1 kHz) of haptop.
//!
//! One [`HapticLoop::step`] per device tick does, after Omari, Hua, Ducard and
//! Hamel, "Bilateral Haptic Teleoperation of an Industrial Multirotor UAV":
//!
//! * the mapping (3) of the handle q_m to the UAV reference x_r, ẋ_r, with the
//!   position sphere and the drifting centre of operation ([`Mapping`]);
//! * the vertical walls from the laser features, mapped to the joystick frame
//!   by (10) with the latest x_d, rendered by a god-object proxy: F_ob (11)
//!   ([`GodObject`]);
//! * the position-error force F_err (12) and the membrane F_mem (Fig. 5),
//!   summed into F_e (13);
//! * the local master control F_m (14) with C_m = 0 (§4.4).
//!
//! The device receives `F_e + F_m`, saturated by its norm (direction kept) and
//! ramped in from zero at start. Everything here is pure: no I/O, no clock, no
//! thread, and no heap allocation after [`HapticLoop::new`].
//!
//! [`HapticCycle::step`] is the haptic process's whole cycle around that loop:
//! the inputs with their ages ([`HapticInputs`]) in, the samples to publish
//! ([`HapticStepOut`]) out, with every freshness and plausibility rule, the
//! failure table's fallbacks, the (re-)anchoring of (3) and the fault bits.
//! The process shell and the in-process flight call exactly this step.
//!
//! Frames: NED world; the joystick frame is world-aligned through the diagonal
//! K_m, so +z of the handle is "down" and gravity pulls the handle toward +z.

mod control;
mod cycle;
mod godobject;
mod mapping;
mod membrane;
mod params;

pub use control::local_control_force;
pub use cycle::{
    obstacle_map_ok, HapticCycle, HapticInputs, HapticStepOut, DEVICE_RAMP_RESET_NS, PERIOD_S,
};
pub use godobject::{GodObject, ProxyOut, MAX_FEATURES, MAX_SEGMENTS, PROXY_EPS_M};
pub use mapping::{
    dpsi_m_dq, psi_m, sphere_clamp, sphere_clamp_rate, MapOut, Mapping, SPHERE_TOL_M,
};
pub use membrane::Membrane;
pub use params::{HapticParams, MAX_DAMPING_RATE_PER_S};

use haptop_core::{a3, finite3, sat3, v3, Vector3};

/// Input of one haptic tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HapticInput {
    /// Handle position q_m, joystick frame \[m\].
    pub q_m: [f64; 3],
    /// Handle velocity q̇_m, joystick frame \[m/s\].
    pub qd_m: [f64; 3],
    /// Vehicle position x, NED \[m\] (for F_err (12)).
    pub x_m: [f64; 3],
    /// Vehicle setpoint x_d, NED \[m\] (origin of the rendered walls (10), and
    /// F_err (12)).
    pub x_d: [f64; 3],
    /// False when the vehicle feedback (x, x_d) is stale: F_err and F_ob are
    /// then faded out over `feedback_fade_s` (not frozen), using the last
    /// valid x and x_d; non-finite x, x_d are then ignored.
    pub feedback_valid: bool,
}

/// Output of one haptic tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HapticOutput {
    /// Reference position x_r (3), NED \[m\]. Held on an input fault.
    pub x_r: [f64; 3],
    /// Reference velocity ẋ_r (3), NED \[m/s\]. Zero on an input fault.
    pub xd_r: [f64; 3],
    /// Centre of operation x_c (3), NED \[m\].
    pub x_c: [f64; 3],
    /// Total device force `ramp · sat_{f_max}(F_e + F_m)`, joystick frame
    /// \[N\]. Zero on an input fault.
    pub force_n: [f64; 3],
    /// God-object force F_ob (11) after the feedback fade \[N\].
    pub f_ob_n: [f64; 3],
    /// Position-error force F_err (12) after the feedback fade \[N\].
    pub f_err_n: [f64; 3],
    /// Membrane force F_mem (Fig. 5) \[N\].
    pub f_mem_n: [f64; 3],
    /// Local master control F_m (14) \[N\].
    pub f_m_n: [f64; 3],
    /// God-object proxy q_p, joystick frame \[m\] (z follows q_m).
    pub q_proxy: [f64; 3],
    /// True when |q_m| ≤ r_* + [`SPHERE_TOL_M`] ([`MapOut::in_sphere`]).
    pub in_sphere: bool,
    /// True when a wall holds the proxy off the handle.
    pub contact: bool,
    /// Number of rendered wall segments.
    pub n_segments: u32,
    /// True when this tick's input was non-finite (see [`HapticLoop::step`]).
    pub input_fault: bool,
    /// The ramp factor applied this tick, in [0, 1].
    pub ramp: f64,
    /// The feedback fade factor applied to F_err and F_ob, in [0, 1].
    pub feedback_fade: f64,
    /// True while the membrane is intact (armed).
    pub membrane_armed: bool,
    /// Total number of input faults since construction.
    pub fault_count: u64,
}

/// The 1 kHz ground-station haptic loop: (3), (10)–(14).
#[derive(Debug, Clone)]
pub struct HapticLoop {
    p: HapticParams,
    mapping: Mapping,
    god: GodObject,
    membrane: Membrane,
    x_m: Vector3<f64>,
    x_d: Vector3<f64>,
    fade: f64,
    t_ramp_s: f64,
    fault_count: u64,
    last_valid_fb: bool,
    last_in_sphere: bool,
    last_proxy: [f64; 3],
}

impl HapticLoop {
    /// A loop with centre of operation `x_c0` (NED \[m\]); x and x_d start at
    /// `x_c0` until the vehicle feedback arrives. Allocates the wall buffer
    /// (capacity [`MAX_FEATURES`]). The parameters should have passed
    /// [`HapticParams::validate`] (see [`HapticLoop::try_new`]); with invalid
    /// ones the loop still never emits a non-finite force (it reports
    /// `input_fault` and commands zero).
    pub fn new(p: HapticParams, x_c0: [f64; 3]) -> Self {
        let mapping = Mapping::new(&p, x_c0);
        let x0 = v3(mapping.x_c());
        Self {
            god: GodObject::new(p.k_m),
            p,
            mapping,
            membrane: Membrane::new(),
            x_m: x0,
            x_d: x0,
            fade: 0.0,
            t_ramp_s: 0.0,
            fault_count: 0,
            last_valid_fb: false,
            last_in_sphere: true,
            last_proxy: [0.0; 3],
        }
    }

    /// [`HapticLoop::new`] after [`HapticParams::validate`].
    pub fn try_new(p: HapticParams, x_c0: [f64; 3]) -> Result<Self, String> {
        p.validate()?;
        if !finite3(&x_c0) {
            return Err(format!("x_c0 = {x_c0:?} is not finite"));
        }
        Ok(Self::new(p, x_c0))
    }

    /// The parameters in use.
    pub fn params(&self) -> &HapticParams {
        &self.p
    }

    /// The mapping (3) state.
    pub fn mapping(&self) -> &Mapping {
        &self.mapping
    }

    /// New obstacle features arrived (40 Hz): world-frame x-y points in scan
    /// order; a non-finite point is "no return" and breaks the wall. Builds the
    /// vertical wall segments of §4.4 (consecutive valid points joined, broken
    /// at gaps larger than `break_distance_m`), rendered in the joystick frame
    /// through Eq. (10). No allocation (fixed capacity [`MAX_FEATURES`]; extra
    /// points are ignored).
    pub fn set_obstacles(&mut self, pts_xy_m: &[[f64; 2]]) {
        self.god.set_features(pts_xy_m, self.p.break_distance_m);
    }

    /// Removes every wall: a stale map renders nothing rather than an old map.
    pub fn clear_obstacles(&mut self) {
        self.god.clear();
    }

    /// Re-anchors the mapping (3) so that x_r equals `x_d` for the handle at
    /// `q_m` (after a safe hover: no setpoint jump).
    pub fn reanchor(&mut self, q_m: [f64; 3], x_d: [f64; 3]) {
        self.mapping.reanchor(q_m, x_d);
    }

    /// One 1 kHz tick: mapping (3); walls mapped to the joystick frame by (10)
    /// with the latest x_d and the god-object proxy (11); F_err (12); the
    /// membrane (Fig. 5); F_e (13); F_m (14). Allocation-free.
    ///
    /// * `F_ob = −sat_{Δ_ob}(k (q_m − q_p))` (11), in the x-y plane (walls are
    ///   vertical; q_p follows q_m in z).
    /// * `F_err = sat_{Δ_1}(k_1 (x − x_d))`, eq. (12) with its sign turned
    ///   (a third trap in the printed equations, like (5)'s DC gain): as
    ///   printed, `−sat(k_1 (x − x_d))` points from the vehicle toward its
    ///   setpoint, so a vehicle lagging a setpoint that moved north pushes the
    ///   handle further north, which drifts the centre of operation (3)
    ///   further and feeds the lag back (positive feedback through the
    ///   mapping: after a release the setpoint creeps on instead of stopping).
    ///   The text asks that "the user can feel the inertia of the UAV" and
    ///   every disturbance: a spring from the handle to the *vehicle* does
    ///   that: pushing ahead of a lagging vehicle is resisted, and a gust that
    ///   pushes the vehicle north pushes the hand north. Proposition 2 only
    ///   needs `F_err → 0` as `x̃ → 0`, which holds for either sign.
    /// * `F_e = F_err + F_ob + F_mem` (13); the device gets
    ///   `ramp · sat_{f_max}(F_e + F_m)`, saturated by its norm so that its
    ///   direction is kept, with `ramp` rising 0 → 1 over `ramp_s`.
    ///
    /// `dt_s` is clamped to `dt_max_s`. Faults: a non-finite q_m, q̇_m or dt_s,
    /// a negative dt_s, or a non-finite x or x_d while `feedback_valid` give
    /// zero force, x_r held, ẋ_r = 0, `input_fault = true`; no state advances
    /// and the force ramp restarts from zero.
    pub fn step(&mut self, inp: &HapticInput, dt_s: f64) -> HapticOutput {
        let dev_ok = finite3(&inp.q_m) && finite3(&inp.qd_m) && dt_s.is_finite() && dt_s >= 0.0;
        let fb_ok = finite3(&inp.x_m) && finite3(&inp.x_d);
        if !dev_ok || (inp.feedback_valid && !fb_ok) {
            self.fault_count = self.fault_count.saturating_add(1);
            self.t_ramp_s = 0.0;
            return HapticOutput {
                x_r: self.mapping.x_r(),
                x_c: self.mapping.x_c(),
                q_proxy: self.last_proxy,
                in_sphere: self.last_in_sphere,
                n_segments: self.god.n_segments() as u32,
                input_fault: true,
                feedback_fade: self.fade,
                membrane_armed: self.membrane.armed(),
                fault_count: self.fault_count,
                ..HapticOutput::default()
            };
        }
        let p = &self.p;
        let dt = dt_s.min(p.dt_max_s);

        // Vehicle feedback, or its fade-out when stale.
        if inp.feedback_valid {
            if !self.last_valid_fb {
                self.god.request_reseed();
            }
            self.x_m = v3(inp.x_m);
            self.x_d = v3(inp.x_d);
            self.fade = (self.fade + dt / p.feedback_fade_s).min(1.0);
        } else {
            self.fade = (self.fade - dt / p.feedback_fade_s).max(0.0);
        }
        self.last_valid_fb = inp.feedback_valid;

        // (3)
        let m = self.mapping.step(inp.q_m, inp.qd_m, dt);
        let q = v3(inp.q_m);
        let qd = v3(inp.qd_m);

        // (10), (11)
        let po = self.god.step([self.x_d.x, self.x_d.y], [q.x, q.y]);
        let q_p = Vector3::new(po.q_proxy_xy[0], po.q_proxy_xy[1], q.z);
        let f_ob = -sat3((q - q_p) * p.k_ob_npm, p.delta_ob_n) * self.fade;
        // (12)
        let f_err = sat3((self.x_m - self.x_d) * p.k1_npm, p.delta1_n) * self.fade;
        // Fig. 5
        let f_mem = self.membrane.step(
            &q,
            p.r_star_m,
            p.mem_k_npm,
            p.mem_thickness_m,
            p.mem_rearm_m,
        );
        // (13), (14)
        let f_e = f_err + f_ob + f_mem;
        let f_m = local_control_force(p, &q, &qd);

        let ramp = if p.ramp_s > 0.0 {
            (self.t_ramp_s / p.ramp_s).clamp(0.0, 1.0)
        } else {
            1.0
        };
        self.t_ramp_s = (self.t_ramp_s + dt).min(p.ramp_s.max(0.0) + 1.0);
        let force = sat3(f_e + f_m, p.f_max_n) * ramp;
        if !finite3(&a3(&force)) {
            // Only reachable with parameters that fail `validate`: never let a
            // NaN reach the device.
            self.fault_count = self.fault_count.saturating_add(1);
            self.t_ramp_s = 0.0;
            return HapticOutput {
                x_r: m.x_r,
                x_c: self.mapping.x_c(),
                q_proxy: self.last_proxy,
                in_sphere: m.in_sphere,
                n_segments: self.god.n_segments() as u32,
                input_fault: true,
                feedback_fade: self.fade,
                membrane_armed: self.membrane.armed(),
                fault_count: self.fault_count,
                ..HapticOutput::default()
            };
        }

        self.last_in_sphere = m.in_sphere;
        self.last_proxy = a3(&q_p);
        HapticOutput {
            x_r: m.x_r,
            xd_r: m.xd_r,
            x_c: self.mapping.x_c(),
            force_n: a3(&force),
            f_ob_n: a3(&f_ob),
            f_err_n: a3(&f_err),
            f_mem_n: a3(&f_mem),
            f_m_n: a3(&f_m),
            q_proxy: a3(&q_p),
            in_sphere: m.in_sphere,
            contact: po.contact,
            n_segments: self.god.n_segments() as u32,
            input_fault: false,
            ramp,
            feedback_fade: self.fade,
            membrane_armed: self.membrane.armed(),
            fault_count: self.fault_count,
        }
    }
}
