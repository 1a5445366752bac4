//! One cycle of the trajectory service as a pure step: the generator
//! (4)(5)(6) on the freshest plausible inputs, with every decision the
//! process takes around it (DESIGN.md failure table):
//!
//! * each input judged by the one rule ([`ipc_types::accept`]) against its
//!   age limit ([`ipc_types::max_age::trajectory`]) and its plausibility
//!   check (`haptop_runtime::checks`), else a fault bit;
//! * a joystick setpoint with `device_ok = 0` is a device fault
//!   ([`fault::DEVICE_STALE`]); an avoidance output with `laser_ok = 0` is
//!   kept (its gate and yaw demand still act) but its v_ob is not used
//!   ([`fault::LASER_STALE`]);
//! * the two-stage fallback: such a fault (or a stale/implausible joystick
//!   or avoidance output) first HOLDS the reference (x̂_r of (4) braked to a
//!   stop and kept, v̂_ob of (5) still acting, on the last good v_ob if the
//!   avoidance output is the one missing) and becomes a safe hover once it
//!   has lasted [`FALLBACK_SAFE_HOVER_NS`]; the supervisor's `SafeHover` or
//!   `Startup` acts at once;
//! * the start at rest at the vehicle's position, or the restore from the
//!   topic's last published setpoint ([`TrajState::restored_from`]);
//! * x_r of (3) read at the time the cycle was due ([`reference_at`]);
//! * the length of each step of (4): fixed periods on the service's
//!   deadline grid, and event cycles (a mode change between two deadlines)
//!   that integrate only the time since the last deadline, so that the
//!   steps add up to real time;
//! * the fault bits and the `TrajectorySetpoint` to publish, stamped with
//!   the `scan_t_ns` of the avoidance output whose v_ob it used
//!   (docs/latency.md).
//!
//! No I/O, no clock (time comes in as `now_ns`), no allocation. The process
//! shell (`src/main.rs`) and the in-process flight call exactly
//! [`TrajState::step`].

use crate::{reference_at, TrajInput, TrajOutput, TrajParams, TrajectoryGenerator};
use haptop_runtime::checks;
use ipc_types::{
    accept, fault, max_age, Aged, JoystickSetpoint, Mode, ObstacleVelocity, SupervisorState,
    TrajectorySetpoint, VehicleState,
};

/// A joystick or avoidance fault (stale, implausible, `device_ok = 0`,
/// `laser_ok = 0`) first HOLDS the reference (brake x̂_r of (4) and keep it,
/// v̂_ob of (5) still acting); one lasting this long \[ns\] becomes a safe
/// hover. A late sample on a loaded machine therefore never re-bases x_d
/// onto the vehicle (measured on the shared test VM: wake-ups up to 100 ms
/// late; each re-base near a wall moved x_d toward it by the tracking lag);
/// a real loss is caught by the supervisor first (its contract) and by this
/// backstop.
pub const FALLBACK_SAFE_HOVER_NS: u64 = 250_000_000;

/// The service's period \[ns\], the contract's (`ipc_types::SERVICES`): the
/// `dt` of (4) of a periodic cycle.
pub const PERIOD_NS: u64 =
    ipc_types::SERVICES[ipc_types::svc::TRAJECTORY as usize].period_us * 1_000;

/// Shortest step of (4) \[ns\]: (4) needs `dt > 0`, so an event cycle with
/// no time to integrate (or a periodic one whose period an event already
/// covered) still steps this much; at most 1 µs is added per such cycle.
pub const MIN_STEP_NS: u64 = 1_000;

/// Which cycle [`TrajState::step`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cycle {
    /// A cycle of the service's deadline grid, due at `due_ns` (the wake-up
    /// minus its lateness; the in-process flight: `due_ns == now_ns`). It
    /// integrates one period (minus what event cycles since the previous
    /// deadline integrated): the service loop runs the deadlines a stall
    /// skipped right after it, so fixed steps follow real time.
    Periodic { due_ns: u64 },
    /// A cycle between two deadlines, run at once because the supervisor's
    /// mode changed (`ipc_types::SUPERVISOR_MODE_CHANGED`). It integrates
    /// the time since the latest periodic cycle's due time (at most one
    /// period); the next periodic cycle integrates only the rest of its
    /// period. An event at a deadline's own time integrates nothing but
    /// [`MIN_STEP_NS`]; a caller that runs that deadline's periodic cycle
    /// right after it (the in-process flight) may as well skip the event:
    /// the periodic cycle sees the new mode.
    Event,
}

/// The newest sample of each input with its age at the cycle's due time
/// (the shell: `Sub::aged(now)`; `None`: none received yet). Freshness and
/// plausibility are judged by the step.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrajInputs<'a> {
    /// x_r, ẋ_r of (3) and the device's health.
    pub joystick: Option<Aged<'a, JoystickSetpoint>>,
    /// v_ob of (8), the blind-spot gate and yaw demand of §4.3, the laser's
    /// health.
    pub avoidance: Option<Aged<'a, ObstacleVelocity>>,
    /// The vehicle's position (start, safe-hover entry) and attitude (start).
    pub vehicle: Option<Aged<'a, VehicleState>>,
    /// The supervisor's mode.
    pub supervisor: Option<Aged<'a, SupervisorState>>,
}

/// What one step produced.
#[derive(Debug, Clone, Copy)]
pub struct TrajStepOut {
    /// The setpoint to publish (`t_ns` and `seq` are the publisher's);
    /// `None` before the generator could start (no fresh, plausible vehicle
    /// state yet and nothing restored).
    pub setpoint: Option<TrajectorySetpoint>,
    /// `ipc_types::fault` bits of this cycle (the setpoint's `input_fault`
    /// is `faults != 0`).
    pub faults: u32,
    /// The setpoint's mode differs from the previous one published (or
    /// restored from): the shell notifies `TRAJECTORY_MODE_CHANGED`.
    pub mode_changed: bool,
}

/// The wire sample back to the generator's state (for
/// [`TrajectoryGenerator::restore`]).
pub fn traj_output_of(s: &TrajectorySetpoint) -> TrajOutput {
    TrajOutput {
        x_d: s.x_d_m,
        v_d: s.v_d_mps,
        a_d: s.a_d_mps2,
        v_ob_hat: s.v_ob_hat_mps,
        xr_hat: s.xr_hat_m,
        xr_hat_dot: s.xr_hat_dot_mps,
        yaw_d_rad: s.yaw_d_rad,
        yaw_rate_d_radps: s.yaw_rate_d_radps,
        input_fault: s.input_fault != 0,
        safe_hover: Mode::from_u8(s.mode) != Mode::Normal,
        ..TrajOutput::default()
    }
}

/// Everything the trajectory service carries from cycle to cycle.
#[derive(Debug, Clone)]
pub struct TrajState {
    params: TrajParams,
    /// `None` until the first fresh, plausible vehicle state (or a restore).
    gen: Option<TrajectoryGenerator>,
    /// Since when the operator or avoidance input is unusable (`None`: fine).
    degraded_since_ns: Option<u64>,
    /// The last v_ob from a fresh, plausible avoidance output with a good
    /// laser, and that output's `scan_t_ns`.
    last_good_v_ob: [f64; 3],
    last_good_scan_t_ns: u64,
    /// The due time of the latest periodic cycle \[ns\] (0: none yet).
    grid_ns: u64,
    /// Time integrated by event cycles past `grid_ns` \[ns\].
    ahead_ns: u64,
    /// The mode of the last setpoint produced (or restored from; Normal at a
    /// fresh start, so a first setpoint in safe hover is a change too).
    last_mode: u8,
}

impl TrajState {
    /// A fresh start: the generator starts at rest at the vehicle's position
    /// on the first fresh, plausible vehicle state. Invalid `params` fall
    /// back to the defaults (see [`TrajectoryGenerator::new`]; the shell
    /// validates them first).
    pub fn new(params: TrajParams) -> Self {
        Self {
            params: if params.validate().is_ok() {
                params
            } else {
                TrajParams::default()
            },
            gen: None,
            degraded_since_ns: None,
            last_good_v_ob: [0.0; 3],
            last_good_scan_t_ns: 0,
            grid_ns: 0,
            ahead_ns: 0,
            last_mode: Mode::Normal as u8,
        }
    }

    /// A hot restart from the topic's last published setpoint `last`: the
    /// generator continues from its filter state without a jump
    /// ([`TrajectoryGenerator::restore`]), in its mode (a restored safe
    /// hover is not a fresh entry, and leaving it is a mode change).
    /// `None` when `last` is not plausible
    /// (`checks::trajectory_setpoint_ok`): start with [`Self::new`].
    pub fn restored_from(params: TrajParams, last: &TrajectorySetpoint) -> Option<Self> {
        if !checks::trajectory_setpoint_ok(last) {
            return None;
        }
        let mut s = Self::new(params);
        let mut g = TrajectoryGenerator::new(s.params, last.x_d_m, last.yaw_d_rad);
        g.restore(&traj_output_of(last));
        s.gen = Some(g);
        s.last_mode = last.mode;
        Some(s)
    }

    /// The parameters in use.
    pub fn params(&self) -> &TrajParams {
        &self.params
    }

    /// The generator (`None` before it started).
    pub fn generator(&self) -> Option<&TrajectoryGenerator> {
        self.gen.as_ref()
    }

    /// One cycle woken at `now_ns` (the clock of the fallback timer);
    /// `inp` aged at the cycle's due time. Eq. (4)(5)(6) on the freshest
    /// plausible inputs with the fallbacks of the module doc. No
    /// allocation; never panics.
    pub fn step(&mut self, inp: &TrajInputs, now_ns: u64, kind: Cycle) -> TrajStepOut {
        let dt_s = self.step_dt_s(now_ns, kind);
        let due_ns = match kind {
            Cycle::Periodic { due_ns } => due_ns,
            Cycle::Event => now_ns,
        };
        let mut faults = 0u32;

        let joy = match accept(
            inp.joystick,
            max_age::trajectory::JOYSTICK_NS,
            checks::joystick_setpoint_ok,
            fault::JOYSTICK_STALE,
            &mut faults,
        ) {
            Some(j) if j.device_ok == 0 => {
                faults |= fault::DEVICE_STALE;
                None
            }
            j => j,
        };
        let avoid = accept(
            inp.avoidance,
            max_age::trajectory::AVOIDANCE_NS,
            checks::obstacle_velocity_ok,
            fault::AVOIDANCE_STALE,
            &mut faults,
        );
        if avoid.is_some_and(|o| o.laser_ok == 0) {
            faults |= fault::LASER_STALE;
        }
        let veh = accept(
            inp.vehicle,
            max_age::trajectory::VEHICLE_NS,
            checks::vehicle_state_ok,
            fault::VEHICLE_STALE,
            &mut faults,
        );
        // any mode byte is meaningful (Mode::from_u8: unknown = safe hover)
        let mode = accept(
            inp.supervisor,
            max_age::trajectory::SUPERVISOR_NS,
            |_| true,
            fault::SUPERVISOR_STALE,
            &mut faults,
        )
        .map(|s| Mode::from_u8(s.mode));

        // the start position is the vehicle's (unless restored)
        if self.gen.is_none() {
            match veh {
                Some(v) => {
                    self.gen = Some(TrajectoryGenerator::new(
                        self.params,
                        v.x_m,
                        haptop_core::yaw_of_wxyz(v.q_wxyz),
                    ))
                }
                None => {
                    // nothing to publish yet
                    return TrajStepOut {
                        setpoint: None,
                        faults,
                        mode_changed: false,
                    };
                }
            }
        }
        let Some(gen) = self.gen.as_mut() else {
            return TrajStepOut {
                setpoint: None,
                faults,
                mode_changed: false,
            };
        };

        // Two-stage fallback for the defence-in-depth faults (operator or
        // avoidance unusable, laser not ok): hold at once (brake x̂_r and
        // keep it, v̂_ob still acting), safe hover once the fault has lasted
        // FALLBACK_SAFE_HOVER_NS. The supervisor's SafeHover/Startup acts
        // at once.
        let supervisor_hover = matches!(mode, Some(Mode::SafeHover | Mode::Startup));
        let v_ob_now = avoid.filter(|o| o.laser_ok != 0);
        let degraded = joy.is_none() || v_ob_now.is_none();
        let persistent = if degraded {
            let since = *self.degraded_since_ns.get_or_insert(now_ns);
            now_ns.saturating_sub(since) >= FALLBACK_SAFE_HOVER_NS
        } else {
            self.degraded_since_ns = None;
            false
        };
        let safe_hover = supervisor_hover || persistent;
        // v_ob: the fresh one while the laser is fine; during a short
        // fault's hold the last good one (it points away from the
        // obstacles: dropping it would let x_d drift toward a wall while x̂_r
        // brakes); in safe hover without a usable laser, none
        if let Some(o) = v_ob_now {
            self.last_good_v_ob = o.v_ob_mps;
            self.last_good_scan_t_ns = o.scan_t_ns;
        }
        // provenance: the scan behind the v_ob used (0: none)
        let (v_ob, scan_t_ns) = match v_ob_now {
            Some(o) => (o.v_ob_mps, o.scan_t_ns),
            None if !safe_hover => (self.last_good_v_ob, self.last_good_scan_t_ns),
            None => ([0.0; 3], 0),
        };
        let held = gen.output();
        let v_max = gen.params().v_max_mps;
        let step_in = TrajInput {
            // x_r of (3) at the time this cycle was due (continuous across
            // stalls)
            x_r: joy
                .map(|j| reference_at(j.x_r_m, j.xd_r_mps, j.t_ns, due_ns, v_max))
                .unwrap_or(held.xr_hat),
            xd_r: joy.map(|j| j.xd_r_mps).unwrap_or([0.0; 3]),
            v_ob,
            hold_translation: degraded || avoid.is_some_and(|o| o.hold_translation != 0),
            yaw_target_rad: avoid.map(|o| o.yaw_target_rad).unwrap_or(f64::NAN),
            safe_hover,
            x_vehicle: veh.map(|v| v.x_m).unwrap_or([f64::NAN; 3]),
        };
        let o = gen.step(&step_in, dt_s);
        if o.input_fault {
            faults |= fault::INPUT_IMPLAUSIBLE;
        }
        let sp = TrajectorySetpoint {
            scan_t_ns,
            x_d_m: o.x_d,
            v_d_mps: o.v_d,
            a_d_mps2: o.a_d,
            v_ob_hat_mps: o.v_ob_hat,
            xr_hat_m: o.xr_hat,
            xr_hat_dot_mps: o.xr_hat_dot,
            yaw_d_rad: o.yaw_d_rad,
            yaw_rate_d_radps: o.yaw_rate_d_radps,
            mode: if o.safe_hover {
                Mode::SafeHover as u8
            } else {
                Mode::Normal as u8
            },
            input_fault: (faults != 0) as u8,
            ..TrajectorySetpoint::zeroed()
        };
        let mode_changed = self.last_mode != sp.mode;
        self.last_mode = sp.mode;
        TrajStepOut {
            setpoint: Some(sp),
            faults,
            mode_changed,
        }
    }

    /// The `dt_s` of this cycle's step of (4), such that the steps add up to
    /// real time (see [`Cycle`]): a periodic cycle integrates one period
    /// minus what event cycles integrated past the previous deadline; an
    /// event cycle the time since the latest periodic cycle's due time, at
    /// most up to the next deadline, and nothing before any periodic cycle.
    /// Never below [`MIN_STEP_NS`].
    fn step_dt_s(&mut self, now_ns: u64, kind: Cycle) -> f64 {
        let ns = match kind {
            Cycle::Event if self.grid_ns == 0 => 0, // no deadline yet to count from
            Cycle::Event => {
                let ahead = now_ns
                    .saturating_sub(self.grid_ns.saturating_add(self.ahead_ns))
                    .min(PERIOD_NS.saturating_sub(self.ahead_ns));
                self.ahead_ns += ahead;
                ahead
            }
            Cycle::Periodic { due_ns } => {
                self.grid_ns = self.grid_ns.max(due_ns);
                PERIOD_NS - std::mem::take(&mut self.ahead_ns).min(PERIOD_NS)
            }
        };
        ns.max(MIN_STEP_NS) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SAFE_HOVER_REBASE_M;

    const P_NS: u64 = PERIOD_NS;
    const X0: [f64; 3] = [1.0, 2.0, -1.0];
    const NORTH: [f64; 3] = [X0[0] + 1.0, X0[1], X0[2]];
    /// The fake clock's start (any time far from 0: 0 means "never stamped").
    const T0: u64 = 1_000_000_000_000;

    /// The newest sample of each input, as the shell's subscriptions hold
    /// them, and the state; `cycle` hands them to the step aged at the
    /// fake clock.
    struct Rig {
        st: TrajState,
        joy: Option<JoystickSetpoint>,
        avoid: Option<ObstacleVelocity>,
        veh: Option<VehicleState>,
        sup: Option<SupervisorState>,
        /// The last setpoint produced.
        last: Option<TrajectorySetpoint>,
    }

    impl Rig {
        fn new() -> Self {
            Self::with(TrajState::new(TrajParams::default()))
        }
        fn with(st: TrajState) -> Self {
            Rig {
                st,
                joy: None,
                avoid: None,
                veh: None,
                sup: None,
                last: None,
            }
        }
        /// Every input fresh at `t`: vehicle at `x`, joystick at `x_r`,
        /// laser fine, supervisor Normal.
        fn all_fresh(&mut self, t: u64, x: [f64; 3], x_r: [f64; 3]) {
            self.vehicle(t, x);
            self.joystick(t, x_r);
            self.avoidance(t, 1, [0.0; 3]);
            self.supervisor(t, Mode::Normal);
        }
        fn vehicle(&mut self, t: u64, x: [f64; 3]) {
            self.veh = Some(VehicleState {
                t_ns: t,
                x_m: x,
                q_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..VehicleState::zeroed()
            });
        }
        fn joystick(&mut self, t: u64, x_r: [f64; 3]) {
            self.joy = Some(JoystickSetpoint {
                t_ns: t,
                x_r_m: x_r,
                device_ok: 1,
                in_sphere: 1,
                ..JoystickSetpoint::zeroed()
            });
        }
        fn avoidance(&mut self, t: u64, laser_ok: u8, v_ob: [f64; 3]) {
            self.avoidance_of_scan(t, laser_ok, v_ob, 0);
        }
        fn avoidance_of_scan(&mut self, t: u64, laser_ok: u8, v_ob: [f64; 3], scan_t_ns: u64) {
            self.avoid = Some(ObstacleVelocity {
                t_ns: t,
                scan_t_ns,
                v_ob_mps: v_ob,
                d_min_m: f64::INFINITY,
                yaw_target_rad: f64::NAN,
                laser_ok,
                ..ObstacleVelocity::zeroed()
            });
        }
        fn supervisor(&mut self, t: u64, m: Mode) {
            self.sup = Some(SupervisorState {
                t_ns: t,
                mode: m as u8,
                ..SupervisorState::zeroed()
            });
        }
        fn run(&mut self, now: u64, kind: Cycle) -> TrajStepOut {
            let due = match kind {
                Cycle::Periodic { due_ns } => due_ns,
                Cycle::Event => now,
            };
            let inp = TrajInputs {
                joystick: Aged::at(self.joy.as_ref(), due),
                avoidance: Aged::at(self.avoid.as_ref(), due),
                vehicle: Aged::at(self.veh.as_ref(), due),
                supervisor: Aged::at(self.sup.as_ref(), due),
            };
            let out = self.st.step(&inp, now, kind);
            if out.setpoint.is_some() {
                self.last = out.setpoint;
            }
            out
        }
        /// A periodic cycle due (and run) at `t`; its fault bits.
        fn cycle(&mut self, t: u64) -> u32 {
            self.run(t, Cycle::Periodic { due_ns: t }).faults
        }
        fn last(&self) -> TrajectorySetpoint {
            self.last.expect("no setpoint produced")
        }
        /// `n` fresh cycles toward x_r = X0 + 1 m north after `t0`; the time
        /// of the last one.
        fn fly_north(&mut self, t0: u64, n: u64) -> u64 {
            let mut t = t0;
            for k in 1..=n {
                t = t0 + k * P_NS;
                self.all_fresh(t, X0, NORTH);
                assert_eq!(self.cycle(t), 0, "cycle {k}");
            }
            t
        }
        /// `n` cycles after `t0` with the vehicle at `x`, avoidance fresh
        /// (laser `laser_ok`, `v_ob`), supervisor Normal, and NO new joystick
        /// sample unless `x_r` is given; the last setpoint, time and the
        /// union of the fault bits.
        fn cycles(
            &mut self,
            t0: u64,
            n: u64,
            x: [f64; 3],
            x_r: Option<[f64; 3]>,
            laser_ok: u8,
            v_ob: [f64; 3],
        ) -> (TrajectorySetpoint, u64, u32) {
            let mut t = t0;
            let mut bits = 0;
            for k in 1..=n {
                t = t0 + k * P_NS;
                self.vehicle(t, x);
                self.avoidance(t, laser_ok, v_ob);
                self.supervisor(t, Mode::Normal);
                if let Some(x_r) = x_r {
                    self.joystick(t, x_r);
                }
                bits |= self.cycle(t);
            }
            (self.last(), t, bits)
        }
    }

    #[test]
    fn starts_at_the_vehicle_position_and_follows_the_joystick_when_all_is_fresh() {
        let mut r = Rig::new();
        // no input yet: nothing to publish, and it says why
        let out = r.run(T0, Cycle::Periodic { due_ns: T0 });
        assert!(out.setpoint.is_none());
        assert_eq!(
            out.faults,
            fault::JOYSTICK_STALE
                | fault::AVOIDANCE_STALE
                | fault::VEHICLE_STALE
                | fault::SUPERVISOR_STALE
        );
        // an implausible vehicle state does not start it either
        r.all_fresh(T0 + P_NS, [f64::NAN, 0.0, 0.0], NORTH);
        let out = r.run(T0 + P_NS, Cycle::Periodic { due_ns: T0 + P_NS });
        assert_eq!(
            (out.setpoint.is_none(), out.faults),
            (true, fault::INPUT_IMPLAUSIBLE)
        );
        let t0 = T0 + P_NS;
        for k in 1..=100u64 {
            let t = t0 + k * P_NS;
            r.all_fresh(t, X0, NORTH);
            let out = r.run(t, Cycle::Periodic { due_ns: t });
            assert_eq!(out.faults, 0, "cycle {k}");
            assert!(!out.mode_changed, "cycle {k}");
            let s = out.setpoint.expect("setpoint");
            assert_eq!((s.mode, s.input_fault), (Mode::Normal as u8, 0));
            assert_eq!((s.t_ns, s.seq), (0, 0), "the publisher's fields");
            if k == 1 {
                // at rest at the vehicle's position
                assert!((s.x_d_m[0] - X0[0]).abs() < 1e-3, "{:?}", s.x_d_m);
            }
        }
        // 0.5 s of a 1 m step: x_d has moved well toward x_r, not beyond it
        let s = r.last();
        assert!(
            s.x_d_m[0] > X0[0] + 0.2 && s.x_d_m[0] < NORTH[0],
            "{:?}",
            s.x_d_m
        );
    }

    #[test]
    fn every_input_is_judged_against_its_own_age_limit() {
        use max_age::trajectory as lim;
        // each input exactly at its limit is fresh, 1 ns beyond it stale
        for (limit, bit) in [
            (lim::JOYSTICK_NS, fault::JOYSTICK_STALE),
            (lim::AVOIDANCE_NS, fault::AVOIDANCE_STALE),
            (lim::VEHICLE_NS, fault::VEHICLE_STALE),
            (lim::SUPERVISOR_NS, fault::SUPERVISOR_STALE),
        ] {
            let mut r = Rig::new();
            let t = r.fly_north(T0, 5);
            let now = t + limit;
            r.all_fresh(now, X0, NORTH);
            match bit {
                fault::JOYSTICK_STALE => r.joystick(t, NORTH),
                fault::AVOIDANCE_STALE => r.avoidance(t, 1, [0.0; 3]),
                fault::VEHICLE_STALE => r.vehicle(t, X0),
                _ => r.supervisor(t, Mode::Normal),
            }
            assert_eq!(r.cycle(now), 0, "bit {bit:#x} at its limit");
            assert_eq!(r.cycle(now + 1), bit, "bit {bit:#x} 1 ns beyond it");
        }
    }

    #[test]
    fn stale_joystick_holds_at_once_and_becomes_safe_hover_after_250_ms() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 60);
        let moving = r.last();
        assert!(moving.v_d_mps[0] > 0.1, "{:?}", moving.v_d_mps);
        // the joystick falls silent; 60 ms later its last sample is stale
        let x_now = [X0[0] + 0.3, X0[1], X0[2]];
        let t = t + 60_000_000;
        r.vehicle(t, x_now);
        r.avoidance(t, 1, [0.0; 3]);
        r.supervisor(t, Mode::Normal);
        assert_eq!(r.cycle(t), fault::JOYSTICK_STALE);
        let s = r.last();
        // stage 1: hold, not yet safe hover, and x_d NOT re-based
        assert_eq!((s.mode, s.input_fault), (Mode::Normal as u8, 1));
        assert!(
            (s.x_d_m[0] - x_now[0]).abs() > 0.01,
            "re-based: {:?}",
            s.x_d_m
        );
        // it brakes (within a_max = 3 m/s²) instead of following the stale x_r
        let (s, t, bits) = r.cycles(t, 40, x_now, None, 1, [0.0; 3]);
        assert_eq!(bits, fault::JOYSTICK_STALE);
        assert_eq!(s.mode, Mode::Normal as u8, "safe hover before 250 ms");
        assert!(
            s.v_d_mps[0].abs() < 0.1 * moving.v_d_mps[0],
            "not braking: {:?} from {:?}",
            s.v_d_mps,
            moving.v_d_mps
        );
        // stage 2: 250 ms after the fault began (41 cycles so far, the 51st
        // is the first at 250 ms): safe hover at the vehicle (the hold had
        // already braked the filter to rest: nothing moves on)
        let (s, t, _) = r.cycles(t, 9, x_now, None, 1, [0.0; 3]);
        assert_eq!(s.mode, Mode::Normal as u8, "safe hover before 250 ms");
        let (s, _, _) = r.cycles(t, 1, x_now, None, 1, [0.0; 3]);
        assert_eq!(s.mode, Mode::SafeHover as u8, "no safe hover at 250 ms");
        for (i, x) in x_now.iter().enumerate() {
            assert!((s.x_d_m[i] - x).abs() < 0.01, "{:?} {x_now:?}", s.x_d_m);
            assert!(s.v_d_mps[i].abs() < 1e-9, "{:?}", s.v_d_mps);
        }
    }

    #[test]
    fn a_short_glitch_holds_and_then_flies_on_without_a_safe_hover() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 60);
        // 100 ms of missing joystick samples, then they return
        let (s, t, bits) = r.cycles(t + 50_000_000, 10, X0, None, 1, [0.0; 3]);
        assert_eq!(bits, fault::JOYSTICK_STALE);
        assert_eq!(s.mode, Mode::Normal as u8);
        let (s, _, bits) = r.cycles(t, 40, X0, Some(NORTH), 1, [0.0; 3]);
        assert_eq!(bits, 0);
        assert_eq!((s.mode, s.input_fault), (Mode::Normal as u8, 0));
        assert!(s.v_d_mps[0] > 0.05, "not flying on: {:?}", s.v_d_mps);
        // and the timer starts again with the next fault: a new silence of
        // 200 ms (stale for 150 ms) is still only a hold
        let (s, _, _) = r.cycles(t + 40 * P_NS + 50_000_000, 30, X0, None, 1, [0.0; 3]);
        assert_eq!(s.mode, Mode::Normal as u8);
    }

    #[test]
    fn laser_not_ok_holds_then_safe_hovers_and_v_ob_still_acts() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 20);
        // laser_ok = 0 from avoidance: hold, then safe hover
        let (s, t, bits) = r.cycles(t, 1, X0, Some(NORTH), 0, [0.0; 3]);
        assert_eq!(bits, fault::LASER_STALE);
        assert_eq!((s.mode, s.input_fault), (Mode::Normal as u8, 1));
        let (s, t, _) = r.cycles(t, 49, X0, Some(NORTH), 0, [0.0; 3]);
        assert_eq!(s.mode, Mode::Normal as u8, "before 250 ms");
        let (s, t, _) = r.cycles(t, 1, X0, Some(NORTH), 0, [0.0; 3]);
        assert_eq!(s.mode, Mode::SafeHover as u8, "no flying blind");
        // the supervisor's safe hover with a FRESH avoidance output (a person
        // walking up): v̂_ob keeps acting on the frozen x_d
        let y0 = s.x_d_m[1];
        for k in 1..=40u64 {
            let tk = t + k * P_NS;
            r.vehicle(tk, X0);
            r.joystick(tk, NORTH);
            r.avoidance(tk, 1, [0.0, 0.5, 0.0]);
            r.supervisor(tk, Mode::SafeHover);
            assert_eq!(r.cycle(tk), 0);
        }
        let s = r.last();
        assert_eq!(s.mode, Mode::SafeHover as u8);
        assert!(
            s.x_d_m[1] > y0 + 0.05,
            "v_ob did not move the frozen x_d: {:?}",
            s.x_d_m
        );
    }

    #[test]
    fn avoidance_stale_holds_on_the_last_good_v_ob_then_safe_hovers() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 20);
        // a person walking up from the west: v_ob 0.5 m/s east, then silence
        let (s, t, _) = r.cycles(t, 40, X0, Some(NORTH), 1, [0.0, 0.5, 0.0]);
        assert!(s.v_ob_hat_mps[1] > 0.45, "{:?}", s.v_ob_hat_mps);
        let mut bits = 0;
        // its last sample (at t) is stale from t + 30 ms on
        let t1 = t + max_age::trajectory::AVOIDANCE_NS + 1;
        for k in 0..60u64 {
            let tk = t1 + k * P_NS;
            r.vehicle(tk, X0);
            r.joystick(tk, NORTH);
            r.supervisor(tk, Mode::Normal);
            bits |= r.cycle(tk);
            let s = r.last();
            let expect = if k * P_NS < FALLBACK_SAFE_HOVER_NS {
                // the hold keeps the last good v_ob: v̂_ob does not decay
                assert!(s.v_ob_hat_mps[1] > 0.45, "cycle {k}: {:?}", s.v_ob_hat_mps);
                Mode::Normal
            } else {
                Mode::SafeHover
            };
            assert_eq!(s.mode, expect as u8, "cycle {k}");
        }
        assert_eq!(bits, fault::AVOIDANCE_STALE);
        // safe hover without a usable laser: no v_ob, v̂_ob decays (10
        // cycles at k_ob = 20/s: to e^-1 of it)
        assert!(r.last().v_ob_hat_mps[1] < 0.2, "{:?}", r.last());
    }

    #[test]
    fn supervisor_safe_hover_and_startup_win_over_fresh_inputs() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 20);
        let t1 = t + P_NS;
        r.all_fresh(t1, X0, NORTH);
        r.supervisor(t1, Mode::SafeHover);
        let out = r.run(t1, Cycle::Periodic { due_ns: t1 });
        assert_eq!((out.faults, out.mode_changed), (0, true));
        let s = r.last();
        assert_eq!(s.mode, Mode::SafeHover as u8, "at once");
        // x_d stays continuous next to the vehicle and brakes to rest,
        // whatever the (fresh) joystick asks
        assert!((s.x_d_m[0] - X0[0]).abs() < SAFE_HOVER_REBASE_M);
        let mut t1 = t1;
        for _ in 0..100 {
            t1 += P_NS;
            r.all_fresh(t1, X0, NORTH);
            r.supervisor(t1, Mode::SafeHover);
            assert!(!r.run(t1, Cycle::Periodic { due_ns: t1 }).mode_changed);
        }
        let s = r.last();
        assert_eq!(s.mode, Mode::SafeHover as u8);
        assert_eq!(s.v_d_mps, [0.0; 3]);
        // Startup also holds
        let t2 = t1 + P_NS;
        r.all_fresh(t2, X0, NORTH);
        r.supervisor(t2, Mode::Startup);
        r.cycle(t2);
        assert_eq!(r.last().mode, Mode::SafeHover as u8);
        // back to Normal: a mode change, and it flies again
        let t3 = t2 + P_NS;
        r.all_fresh(t3, X0, NORTH);
        let out = r.run(t3, Cycle::Periodic { due_ns: t3 });
        assert!(out.mode_changed);
        assert_eq!(r.last().mode, Mode::Normal as u8);
        // a stale supervisor is a fault bit but no safe hover of its own
        let t4 = t3 + max_age::trajectory::SUPERVISOR_NS + P_NS;
        r.vehicle(t4, X0);
        r.joystick(t4, NORTH);
        r.avoidance(t4, 1, [0.0; 3]);
        assert_eq!(r.cycle(t4), fault::SUPERVISOR_STALE);
        assert_eq!(r.last().mode, Mode::Normal as u8);
    }

    #[test]
    fn nan_joystick_is_implausible_device_not_ok_is_a_device_fault_both_hold() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 20);
        let t1 = t + P_NS;
        r.all_fresh(t1, X0, [f64::NAN, 0.0, -1.0]);
        assert_eq!(r.cycle(t1), fault::INPUT_IMPLAUSIBLE);
        let s = r.last();
        assert_eq!(
            (s.mode, s.input_fault),
            (Mode::Normal as u8, 1),
            "hold first"
        );
        assert!(checks::trajectory_setpoint_ok(&s), "{s:?}");
        // device_ok = 0 is a device fault: hold as well
        let t2 = t1 + P_NS;
        r.all_fresh(t2, X0, X0);
        r.joy = Some(JoystickSetpoint {
            t_ns: t2,
            x_r_m: X0,
            device_ok: 0,
            ..JoystickSetpoint::zeroed()
        });
        assert_eq!(r.cycle(t2), fault::DEVICE_STALE);
        assert_eq!(r.last().input_fault, 1);
        // an implausible sample with device_ok = 0 is implausible (first)
        let mut bad = r.joy.expect("joy");
        bad.x_r_m[1] = f64::INFINITY;
        r.joy = Some(bad);
        assert_eq!(r.cycle(t2 + 1), fault::INPUT_IMPLAUSIBLE);
        // both faults together for 250 ms: safe hover
        for k in 1..=50u64 {
            let tk = t2 + k * P_NS;
            r.vehicle(tk, X0);
            r.avoidance(tk, 1, [0.0; 3]);
            r.supervisor(tk, Mode::Normal);
            let mut j = r.joy.expect("joy");
            j.t_ns = tk;
            j.x_r_m = if k % 2 == 0 { X0 } else { [f64::NAN; 3] };
            r.joy = Some(j);
            let bits = r.cycle(tk);
            assert!(
                bits == fault::DEVICE_STALE || bits == fault::INPUT_IMPLAUSIBLE,
                "{bits:#x}"
            );
            let s = r.last();
            assert!(checks::trajectory_setpoint_ok(&s), "{s:?}");
            let expect = if tk - t1 < FALLBACK_SAFE_HOVER_NS {
                Mode::Normal
            } else {
                Mode::SafeHover
            };
            assert_eq!(s.mode, expect as u8, "cycle {k}");
        }
        assert_eq!(r.last().mode, Mode::SafeHover as u8);
    }

    /// The step lengths of periodic and event cycles add up to real time,
    /// also after a stall's catch-up cycles (which run the skipped deadlines
    /// after the newest one).
    #[test]
    fn event_and_periodic_steps_sum_to_real_time() {
        let mut st = TrajState::new(TrajParams::default());
        let t0 = T0;
        let ms = 1_000_000u64;
        let mut total = 0.0;
        let periodic = |st: &mut TrajState, due: u64, late: u64, total: &mut f64| {
            let dt = st.step_dt_s(due + late, Cycle::Periodic { due_ns: due });
            *total += dt;
            dt
        };
        let event = |st: &mut TrajState, t: u64, total: &mut f64| {
            let dt = st.step_dt_s(t, Cycle::Event);
            *total += dt;
            dt
        };
        // an event before any deadline (a restored generator): nothing to
        // count from, the 1 µs floor, and the grid is not moved
        assert!((event(&mut st, t0 - 2 * ms, &mut total) - 1e-6).abs() < 1e-15);
        assert_eq!((st.grid_ns, st.ahead_ns), (0, 0));
        assert!((periodic(&mut st, t0, 0, &mut total) - 0.005).abs() < 1e-12);
        total = 0.0; // from the first deadline on
        assert!((event(&mut st, t0 + 2 * ms, &mut total) - 0.002).abs() < 1e-12);
        assert!((periodic(&mut st, t0 + 5 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        assert!((periodic(&mut st, t0 + 10 * ms, 40_000, &mut total) - 0.005).abs() < 1e-12);
        assert!((event(&mut st, t0 + 11 * ms, &mut total) - 0.001).abs() < 1e-12);
        assert!((event(&mut st, t0 + 12 * ms, &mut total) - 0.001).abs() < 1e-12);
        assert!((periodic(&mut st, t0 + 15 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        // a stall: woken at 30.1 ms, the loop waits for deadline 35 and
        // runs the skipped 20, 25 and 30 after it; an event during that
        // wait integrates at most the one period up to 20
        assert!((event(&mut st, t0 + 33 * ms, &mut total) - 0.005).abs() < 1e-12);
        assert!((periodic(&mut st, t0 + 35 * ms, 0, &mut total) - 1e-6).abs() < 1e-15);
        for due in [20, 25, 30] {
            let late = t0 + 35 * ms - (t0 + due * ms);
            assert!((periodic(&mut st, t0 + due * ms, late, &mut total) - 0.005).abs() < 1e-12);
        }
        assert!((event(&mut st, t0 + 37 * ms, &mut total) - 0.002).abs() < 1e-12);
        assert!((periodic(&mut st, t0 + 40 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        assert!((total - 0.040).abs() < 2e-6, "{total}");
        assert!((event(&mut st, t0 + 40 * ms, &mut total) - 1e-6).abs() < 1e-15);
    }

    /// Issue 5 (the hold within 10 cm): an event cycle between two deadlines
    /// enters safe hover at once and reports the mode change; its step of
    /// (4) covers the 2 ms since the deadline and the next periodic step the
    /// remaining 3 ms (x̂_r brakes from the vehicle's position by |ẋ̂_r| dt
    /// each step).
    #[test]
    fn a_mode_event_enters_safe_hover_between_deadlines_and_keeps_real_time() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 40);
        assert!(r.last().v_d_mps[0] > 0.1, "{:?}", r.last().v_d_mps);
        let te = t + 2_000_000;
        r.all_fresh(te, X0, NORTH);
        r.supervisor(te, Mode::SafeHover);
        let out = r.run(te, Cycle::Event);
        assert!(out.mode_changed, "the controller must be woken");
        let s = out.setpoint.expect("setpoint");
        assert_eq!(s.mode, Mode::SafeHover as u8, "entered at the event");
        let (x_after_event, v_after_event) = (s.xr_hat_m[0], s.v_d_mps[0]);
        assert!(
            (x_after_event - X0[0] - v_after_event * 0.002).abs() < 1e-9,
            "{x_after_event} {v_after_event}"
        );
        let t1 = t + P_NS;
        r.all_fresh(t1, X0, NORTH);
        r.supervisor(t1, Mode::SafeHover);
        let out = r.run(t1, Cycle::Periodic { due_ns: t1 });
        assert!(!out.mode_changed, "same mode: no new change");
        let s2 = r.last();
        assert!(
            (s2.xr_hat_m[0] - x_after_event - s2.v_d_mps[0] * 0.003).abs() < 1e-9,
            "{} {}",
            s2.xr_hat_m[0],
            s2.v_d_mps[0]
        );
        // the way out is a change too
        let t2 = t1 + P_NS;
        r.all_fresh(t2, X0, NORTH);
        assert!(r.run(t2, Cycle::Periodic { due_ns: t2 }).mode_changed);
        assert_eq!(r.last().mode, Mode::Normal as u8);
    }

    /// A late periodic cycle reads x_r at its due time, and judges ages at
    /// it (the shell ages the inputs at the due time), not at the wake-up.
    #[test]
    fn a_late_cycle_reads_the_reference_at_its_due_time() {
        let mk = || {
            let mut r = Rig::new();
            let t = r.fly_north(T0, 20);
            let due = t + P_NS;
            r.all_fresh(due, X0, NORTH);
            let mut j = r.joy.expect("joy");
            j.xd_r_mps = [1.0, 0.0, 0.0];
            r.joy = Some(j);
            (r, due)
        };
        let (mut on_time, due) = mk();
        let (mut late, _) = mk();
        on_time.run(due, Cycle::Periodic { due_ns: due });
        // woken 40 ms late (a stall): same setpoint as on time
        late.run(due + 40_000_000, Cycle::Periodic { due_ns: due });
        assert_eq!(on_time.last(), late.last());
    }

    #[test]
    fn a_restored_state_continues_without_a_jump_and_in_its_mode() {
        let mut a = Rig::new();
        let mut t = a.fly_north(T0, 60);
        // a moving generator, avoidance pushing
        let (_, t1, _) = a.cycles(t, 20, X0, Some(NORTH), 1, [0.0, 0.3, 0.0]);
        t = t1;
        let mut last = a.last();
        last.t_ns = t;
        last.seq = 70;
        assert!(
            last.v_d_mps[0] > 0.1 && last.v_ob_hat_mps[1] > 0.2,
            "{last:?}"
        );
        let mut b =
            Rig::with(TrajState::restored_from(TrajParams::default(), &last).expect("plausible"));
        // the restored generator holds the published state
        let g = b.st.generator().expect("generator").output();
        assert_eq!(
            (g.x_d, g.v_d, g.xr_hat),
            (last.x_d_m, last.v_d_mps, last.xr_hat_m)
        );
        for k in 1..=20u64 {
            let tk = t + k * P_NS;
            for r in [&mut a, &mut b] {
                r.all_fresh(tk, X0, NORTH);
                r.avoidance(tk, 1, [0.0, 0.3, 0.0]);
            }
            let (oa, ob) = (
                a.run(tk, Cycle::Periodic { due_ns: tk }),
                b.run(tk, Cycle::Periodic { due_ns: tk }),
            );
            assert_eq!((oa.faults, ob.faults), (0, 0));
            assert!(!ob.mode_changed, "cycle {k}");
            let (sa, sb) = (a.last(), b.last());
            for i in 0..3 {
                // only ẍ̂_r / v̂_ob' of the first step differ, by less than
                // a_max dt² per step
                assert!(
                    (sa.x_d_m[i] - sb.x_d_m[i]).abs() < 1e-3,
                    "cycle {k}: {sa:?} {sb:?}"
                );
                assert!((sa.v_d_mps[i] - sb.v_d_mps[i]).abs() < 1e-6, "cycle {k}");
            }
        }
        // restored in safe hover: leaving it is a mode change, staying is not
        let mut sh = last;
        sh.mode = Mode::SafeHover as u8;
        let mut c = Rig::with(TrajState::restored_from(TrajParams::default(), &sh).expect("ok"));
        let tc = t + P_NS;
        c.all_fresh(tc, X0, NORTH);
        c.supervisor(tc, Mode::SafeHover);
        let out = c.run(tc, Cycle::Periodic { due_ns: tc });
        assert!(!out.mode_changed);
        let s = out.setpoint.expect("setpoint");
        // no re-entry: x_d is not re-based onto the vehicle
        assert!(
            (s.x_d_m[0] - sh.x_d_m[0]).abs() < 0.02,
            "{:?} {:?}",
            s.x_d_m,
            sh.x_d_m
        );
        c.supervisor(tc + P_NS, Mode::Normal);
        c.all_fresh(tc + P_NS, X0, NORTH);
        assert!(
            c.run(tc + P_NS, Cycle::Periodic { due_ns: tc + P_NS })
                .mode_changed
        );
        // an implausible setpoint is not restored from
        let mut bad = last;
        bad.v_d_mps[2] = f64::NAN;
        assert!(TrajState::restored_from(TrajParams::default(), &bad).is_none());
        // a restored state publishes even before any vehicle state
        let mut d = Rig::with(TrajState::restored_from(TrajParams::default(), &last).expect("ok"));
        let out = d.run(tc, Cycle::Event);
        assert!(out.setpoint.is_some());
        assert_ne!(out.faults & fault::VEHICLE_STALE, 0);
    }

    #[test]
    fn the_setpoint_carries_the_scan_stamp_of_the_v_ob_it_used() {
        let mut r = Rig::new();
        let t = r.fly_north(T0, 10);
        assert_eq!(r.last().scan_t_ns, 0, "no scan yet");
        let step = |r: &mut Rig, t, ok, scan| {
            r.vehicle(t, X0);
            r.joystick(t, NORTH);
            r.supervisor(t, Mode::Normal);
            r.avoidance_of_scan(t, ok, [-0.2, 0.0, 0.0], scan);
            r.cycle(t);
            r.last()
        };
        let scan1 = t - 30_000_000;
        let t = t + P_NS;
        assert_eq!(step(&mut r, t, 1, scan1).scan_t_ns, scan1);
        let scan2 = scan1 + 25_000_000;
        let t = t + P_NS;
        assert_eq!(step(&mut r, t, 1, scan2).scan_t_ns, scan2);
        // laser_ok = 0: the hold keeps the last good v_ob, and says whose
        let t = t + P_NS;
        let s = step(&mut r, t, 0, 0);
        assert_eq!((s.mode, s.scan_t_ns), (Mode::Normal as u8, scan2));
        // avoidance silent (its last output older than the limit): still
        // the held one
        let mut t = t + max_age::trajectory::AVOIDANCE_NS + P_NS;
        r.vehicle(t, X0);
        r.joystick(t, NORTH);
        r.supervisor(t, Mode::Normal);
        assert_ne!(r.cycle(t) & fault::AVOIDANCE_STALE, 0);
        let mut s = r.last();
        assert_eq!((s.mode, s.scan_t_ns), (Mode::Normal as u8, scan2));
        // the fault lasts: safe hover with no usable laser uses no v_ob
        for _ in 0..60 {
            t += P_NS;
            s = step(&mut r, t, 0, 0);
        }
        assert_eq!((s.mode, s.scan_t_ns), (Mode::SafeHover as u8, 0));
    }

    /// Same inputs, same outputs: the step has no hidden clock or state.
    #[test]
    fn the_step_is_deterministic() {
        let run = || {
            let mut r = Rig::new();
            let mut t = r.fly_north(T0, 30);
            let mut out = Vec::new();
            for k in 0..200u64 {
                t += P_NS;
                match k % 7 {
                    0 => r.avoidance(t, 0, [0.1, 0.0, 0.0]),
                    3 => r.supervisor(t, Mode::SafeHover),
                    _ => r.all_fresh(t, X0, NORTH),
                }
                out.push(r.run(t, Cycle::Periodic { due_ns: t }).setpoint);
                if k % 11 == 0 {
                    out.push(r.run(t + 1_500_000, Cycle::Event).setpoint);
                }
            }
            out
        };
        assert_eq!(run(), run());
    }
}
