//! `haptop-trajectory`: the trajectory generator (4)(5)(6) as its own process.
//!
//! Every 5 ms (200 Hz, `ipc_types::SERVICES`): polls the joystick setpoint
//! (x_r of (3)), the avoidance output (v_ob of (8) and the blind-spot gate of
//! §4.3), the vehicle state and the supervisor's mode; checks each against
//! its age limit and for plausibility; steps
//! [`trajectory::TrajectoryGenerator::step`] (eq. (4)(5)(6)) and publishes
//! the `TrajectorySetpoint` (x_d, ẋ_d, ẍ_d, yaw and the filter state needed
//! for a restart), stamped with the `scan_t_ns` of the avoidance output whose
//! v_ob it used (docs/latency.md).
//!
//! A mode change does not wait for the next deadline: the supervisor
//! notifies `ipc_types::SUPERVISOR_MODE_CHANGED` after publishing it, and
//! the loop runs an event cycle at once (its eq. (4) step covers the time
//! since the last deadline; the next periodic step the rest of the period).
//! After a setpoint whose mode differs from the previous one, the generator
//! notifies `TRAJECTORY_MODE_CHANGED`, which wakes the controller in turn.
//!
//! Safe hover (x_d frozen at the vehicle's position, zero velocity, v̂_ob still
//! acting; DESIGN.md failure table) when the supervisor says `SafeHover` or
//! `Startup`, OR — defence in depth, until the supervisor covers it — when
//! the joystick setpoint is stale (> [`JOYSTICK_MAX_AGE_NS`]), implausible or
//! reports `device_ok = 0`, when the avoidance output is stale
//! (> [`AVOIDANCE_MAX_AGE_NS`]) or implausible, or when it reports
//! `laser_ok = 0` (no flying blind). Such a fault first holds the reference
//! (x̂_r braked to a stop and kept: no motion toward anything, v̂_ob still
//! acting, on the last good v_ob if the avoidance output is the one missing)
//! and becomes a safe hover once it has lasted
//! [`FALLBACK_SAFE_HOVER_NS`]: a late sample must not re-base x_d onto the
//! vehicle (measured on the shared test VM: wake-ups up to 100 ms late; each
//! re-base near a wall moved x_d toward it by the tracking lag).
//!
//! Start: if a live `TrajectorySetpoint` publisher hands its history over
//! within [`RESTORE_WAIT_MS`] (a hot restart next to a still-running
//! instance), the generator is restored from it (`restore`, no jump);
//! otherwise it starts at rest at the vehicle's position. Note (iceoryx2
//! 0.10): a DEAD predecessor's history is not delivered, so after a crash the
//! generator starts at the vehicle's position, which the controller held
//! close to the last x_d.

use haptop_runtime::{
    checks, CycleResult, IpcNode, Pub, ServiceShell, Sub, WakeListener, WakeNotifier,
};
use ipc_types::{
    fault, JoystickSetpoint, Mode, ObstacleVelocity, SupervisorState, TrajectorySetpoint,
    VehicleState, DEFAULT_VEHICLE_PREFIX, SUPERVISOR_MODE_CHANGED, TRAJECTORY_MODE_CHANGED,
};
use std::process::ExitCode;
use trajectory::{TrajInput, TrajOutput, TrajParams, TrajectoryGenerator};

/// Age limit of the joystick setpoint \[ns\] (DESIGN.md: setpoint 50 ms;
/// 50 periods of the 1 kHz haptic loop, room for WiFi jitter).
pub const JOYSTICK_MAX_AGE_NS: u64 = 50_000_000;
/// Age limit of the avoidance output \[ns\]: 3 periods of its 100 Hz loop.
pub const AVOIDANCE_MAX_AGE_NS: u64 = 30_000_000;
/// Age limit of the vehicle state \[ns\]: 4 periods of a 200 Hz producer.
pub const VEHICLE_MAX_AGE_NS: u64 = 20_000_000;
/// Age limit of the supervisor state \[ns\]: 5 periods of its 50 Hz output.
pub const SUPERVISOR_MAX_AGE_NS: u64 = 100_000_000;
/// A joystick or avoidance fault (stale, implausible, `device_ok = 0`,
/// `laser_ok = 0`) first HOLDS the reference (brake x̂_r and keep it, v̂_ob
/// still acting); one lasting this long \[ns\] becomes a safe hover. A late
/// sample on a loaded machine therefore never re-bases x_d; a real loss is
/// caught by the supervisor first (its contract) and by this backstop.
pub const FALLBACK_SAFE_HOVER_NS: u64 = 250_000_000;
/// Setup: how long to wait for a live publisher's history \[ms\].
pub const RESTORE_WAIT_MS: u64 = 100;
/// Setup: how long to wait for the first vehicle state \[ms\] (after that the
/// loop starts and initialises on the first fresh one).
pub const VEHICLE_WAIT_MS: u64 = 2_000;
/// Loop period \[ns\], the service contract's (`ipc_types::SERVICES`): the
/// `dt` of eq. (4) of a periodic cycle.
const PERIOD_NS: u64 = ipc_types::SERVICES[ipc_types::svc::TRAJECTORY as usize].period_us * 1_000;

/// The wire sample back to the generator's state (for `restore`).
pub fn traj_output_of(s: &TrajectorySetpoint) -> TrajOutput {
    TrajOutput {
        x_d: s.x_d_m,
        v_d: s.v_d_mps,
        a_d: s.a_d_mps2,
        v_ob_hat: s.v_ob_hat_mps,
        xr_hat: s.xr_hat_m,
        yaw_d_rad: s.yaw_d_rad,
        yaw_rate_d_radps: s.yaw_rate_d_radps,
        input_fault: s.input_fault != 0,
        safe_hover: Mode::from_u8(s.mode) != Mode::Normal,
        ..TrajOutput::default()
    }
}

/// The trajectory process's ports and state: the per-cycle body of `main`.
pub struct TrajectoryShell {
    joystick: Sub<JoystickSetpoint>,
    avoidance: Sub<ObstacleVelocity>,
    vehicle: Sub<VehicleState>,
    supervisor: Sub<SupervisorState>,
    out: Pub<TrajectorySetpoint>,
    /// `ipc_types::SUPERVISOR_MODE_CHANGED`: a mode change runs a cycle at
    /// once (`None`: the mode is seen at the next deadline).
    mode_event: Option<WakeListener>,
    /// `ipc_types::TRAJECTORY_MODE_CHANGED`, notified after a setpoint whose
    /// mode differs from the previous one (`None`: the controller sees it
    /// at its next deadline).
    mode_out: Option<WakeNotifier>,
    /// The next cycle is an event cycle (set by `drain_wake`).
    woken: bool,
    /// The due time of the latest periodic cycle \[ns\] (0: none yet).
    grid_ns: u64,
    /// Time integrated by event cycles past `grid_ns` \[ns\]; the next
    /// periodic cycle integrates only the rest of its period.
    ahead_ns: u64,
    /// The mode of the last setpoint published (or restored from; Normal
    /// at a fresh start, so a first setpoint in safe hover notifies too).
    last_mode: u8,
    params: TrajParams,
    gen: Option<TrajectoryGenerator>,
    restored: bool,
    /// Since when the operator or avoidance input is unusable (None = fine).
    degraded_since_ns: Option<u64>,
    /// The last v_ob from a fresh avoidance output with a good laser.
    last_good_v_ob: [f64; 3],
    /// The `scan_t_ns` of that output.
    last_good_scan_t_ns: u64,
    sp: TrajectorySetpoint,
}

impl TrajectoryShell {
    /// Opens the ports, then restores from a live publisher's history or
    /// starts at the vehicle's position (see the crate doc); waits at most
    /// `restore_wait_ms` + `vehicle_wait_ms`.
    pub fn new(
        node: &IpcNode,
        params: TrajParams,
        restore_wait_ms: u64,
        vehicle_wait_ms: u64,
    ) -> Result<Self, String> {
        params.validate()?;
        let e = |e: haptop_runtime::Error| e.to_string();
        let mut s = Self {
            joystick: Sub::new(node).map_err(e)?,
            avoidance: Sub::new(node).map_err(e)?,
            vehicle: Sub::new(node).map_err(e)?,
            supervisor: Sub::new(node).map_err(e)?,
            out: Pub::new(node).map_err(e)?,
            mode_event: WakeListener::or_warn(node, &SUPERVISOR_MODE_CHANGED, "trajectory"),
            mode_out: WakeNotifier::or_warn(node, &TRAJECTORY_MODE_CHANGED, "trajectory"),
            woken: false,
            grid_ns: 0,
            ahead_ns: 0,
            last_mode: Mode::Normal as u8,
            params,
            gen: None,
            restored: false,
            degraded_since_ns: None,
            last_good_v_ob: [0.0; 3],
            last_good_scan_t_ns: 0,
            sp: TrajectorySetpoint::zeroed(),
        };
        // hot restart: the topic's history, from a publisher that is alive
        let mut history = Sub::<TrajectorySetpoint>::new(node).map_err(e)?;
        if restore_wait_ms > 0 && history.wait_for_sample(restore_wait_ms) {
            if let Some(last) = history
                .latest()
                .filter(|l| checks::trajectory_setpoint_ok(l))
            {
                let mut g = TrajectoryGenerator::new(params, last.x_d_m, last.yaw_d_rad);
                g.restore(&traj_output_of(last));
                s.gen = Some(g);
                s.restored = true;
                s.last_mode = last.mode;
                s.out.continue_after(last.seq);
            }
        }
        drop(history);
        if s.gen.is_none() && vehicle_wait_ms > 0 {
            s.vehicle.wait_for_sample(vehicle_wait_ms);
        }
        Ok(s)
    }

    /// True when the generator was restored from the topic's history.
    pub fn restored(&self) -> bool {
        self.restored
    }

    /// The last setpoint published.
    pub fn last_setpoint(&self) -> &TrajectorySetpoint {
        &self.sp
    }

    /// Setpoints published.
    pub fn published(&self) -> u64 {
        self.out.sent()
    }

    /// The `dt_s` of this cycle's eq. (4) step, such that the steps add up
    /// to real time. A periodic cycle (due at `now_ns − lateness_ns`)
    /// integrates one period: the service loop runs the deadlines a stall
    /// skipped right after it, so fixed steps follow real time (as the
    /// in-process flight's fixed step does). An event cycle (a mode
    /// change, between two deadlines) integrates the time since the latest
    /// periodic cycle's due time, and the next periodic cycle only the rest
    /// of its period; before any periodic cycle it integrates nothing. A
    /// step is never below 1 µs (eq. (4) needs `dt > 0`), which adds at
    /// most 1 µs per such step.
    fn step_dt_s(&mut self, now_ns: u64, lateness_ns: u64) -> f64 {
        const MIN_NS: u64 = 1_000;
        let ns = if std::mem::take(&mut self.woken) {
            if self.grid_ns == 0 {
                0 // no deadline yet to count from
            } else {
                let ahead = now_ns
                    .saturating_sub(self.grid_ns + self.ahead_ns)
                    .min(PERIOD_NS.saturating_sub(self.ahead_ns));
                self.ahead_ns += ahead;
                ahead
            }
        } else {
            let due = now_ns.saturating_sub(lateness_ns);
            self.grid_ns = self.grid_ns.max(due);
            PERIOD_NS - std::mem::take(&mut self.ahead_ns).min(PERIOD_NS)
        };
        ns.max(MIN_NS) as f64 * 1e-9
    }
}

impl ServiceShell for TrajectoryShell {
    /// Eq. (4)(5)(6) on the freshest plausible inputs, with the safe-hover
    /// fallbacks of the crate doc. No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let dt_s = self.step_dt_s(now_ns, haptop_runtime::ipc::cycle_lateness_ns());
        if let Some(n) = self.mode_out.as_mut() {
            // a controller that (re)joined is connected here, not in the
            // cycle that must wake it (iceoryx2 allocates for it)
            n.update_connections();
        }
        let _ = self.joystick.poll();
        let _ = self.avoidance.poll();
        let _ = self.vehicle.poll();
        let _ = self.supervisor.poll();
        let mut faults = 0u32;

        let joy = match self.joystick.fresh(now_ns, JOYSTICK_MAX_AGE_NS) {
            Some(j) if !checks::joystick_setpoint_ok(j) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                None
            }
            Some(j) if j.device_ok == 0 => {
                faults |= fault::DEVICE_STALE;
                None
            }
            Some(j) => Some(*j),
            None => {
                faults |= fault::JOYSTICK_STALE;
                None
            }
        };
        let avoid = match self.avoidance.fresh(now_ns, AVOIDANCE_MAX_AGE_NS) {
            Some(o) if checks::obstacle_velocity_ok(o) => {
                if o.laser_ok == 0 {
                    faults |= fault::LASER_STALE;
                }
                Some(*o)
            }
            Some(_) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                None
            }
            None => {
                faults |= fault::AVOIDANCE_STALE;
                None
            }
        };
        let veh = match self.vehicle.fresh(now_ns, VEHICLE_MAX_AGE_NS) {
            Some(v) if checks::vehicle_state_ok(v) => Some(*v),
            Some(_) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                None
            }
            None => {
                faults |= fault::VEHICLE_STALE;
                None
            }
        };
        let mode = match self.supervisor.fresh(now_ns, SUPERVISOR_MAX_AGE_NS) {
            Some(s) => Some(Mode::from_u8(s.mode)),
            None => {
                faults |= fault::SUPERVISOR_STALE;
                None
            }
        };

        // the start position is the vehicle's (unless restored)
        if self.gen.is_none() {
            match &veh {
                Some(v) => {
                    self.gen = Some(TrajectoryGenerator::new(
                        self.params,
                        v.x_m,
                        haptop_core::yaw_of_wxyz(v.q_wxyz),
                    ))
                }
                None => return CycleResult::faults(faults), // nothing to publish yet
            }
        }
        let Some(gen) = self.gen.as_mut() else {
            return CycleResult::faults(faults);
        };

        // Two-stage fallback for the defence-in-depth faults (operator or
        // avoidance unusable, laser not ok): hold at once (brake x̂_r and keep
        // it, v̂_ob still acting), safe hover once the fault has lasted
        // FALLBACK_SAFE_HOVER_NS. The supervisor's SafeHover/Startup acts
        // at once.
        let supervisor_hover = matches!(mode, Some(Mode::SafeHover | Mode::Startup));
        let laser_ok = avoid.map(|o| o.laser_ok != 0).unwrap_or(false);
        let degraded = joy.is_none() || !laser_ok;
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
        let v_ob_now = avoid.filter(|o| o.laser_ok != 0);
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
        let v_max = self.params.v_max_mps;
        let inp = TrajInput {
            // x_r at the time this cycle was due (continuous across stalls).
            x_r: joy
                .map(|j| {
                    let due = now_ns.saturating_sub(haptop_runtime::ipc::cycle_lateness_ns());
                    trajectory::reference_at(j.x_r_m, j.xd_r_mps, j.t_ns, due, v_max)
                })
                .unwrap_or(held.xr_hat),
            xd_r: joy.map(|j| j.xd_r_mps).unwrap_or([0.0; 3]),
            v_ob,
            hold_translation: degraded || avoid.map(|o| o.hold_translation != 0).unwrap_or(false),
            yaw_target_rad: avoid.map(|o| o.yaw_target_rad).unwrap_or(f64::NAN),
            safe_hover,
            x_vehicle: veh.map(|v| v.x_m).unwrap_or([f64::NAN; 3]),
        };
        let o = gen.step(&inp, dt_s);
        if o.input_fault {
            faults |= fault::INPUT_IMPLAUSIBLE;
        }
        self.sp = TrajectorySetpoint {
            scan_t_ns,
            x_d_m: o.x_d,
            v_d_mps: o.v_d,
            a_d_mps2: o.a_d,
            v_ob_hat_mps: o.v_ob_hat,
            xr_hat_m: o.xr_hat,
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
        let mode_changed = self.last_mode != self.sp.mode;
        self.last_mode = self.sp.mode;
        let _ = self.out.publish(&mut self.sp);
        if mode_changed {
            if let Some(n) = self.mode_out.as_mut() {
                n.notify();
            }
        }
        CycleResult::faults(faults)
    }

    fn wake_fd(&self) -> Option<i32> {
        self.mode_event.as_ref().map(WakeListener::fd)
    }

    fn drain_wake(&mut self) -> u64 {
        let n = self.mode_event.as_mut().map_or(0, WakeListener::drain);
        self.woken |= n > 0;
        n
    }
}

fn main() -> ExitCode {
    let schema = haptop_config_schema::Schema::single(
        TrajParams::SECTION,
        TrajParams::PARAMS,
        TrajParams::validate,
    );
    haptop_runtime::service_main(
        "trajectory",
        DEFAULT_VEHICLE_PREFIX,
        &schema,
        TrajParams::default(),
        |node, params| TrajectoryShell::new(node, params, RESTORE_WAIT_MS, VEHICLE_WAIT_MS),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};
    use haptop_runtime::{now_ns, open_node, remove_all_resources};

    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    const P_NS: u64 = 5_000_000;

    struct DomainGuard(String);
    impl Drop for DomainGuard {
        fn drop(&mut self) {
            let _ = remove_all_resources(&self.0);
        }
    }

    /// The test's side of the ports.
    struct World {
        joy: Pub<JoystickSetpoint>,
        avoid: Pub<ObstacleVelocity>,
        veh: Pub<VehicleState>,
        sup: Pub<SupervisorState>,
        sp: Sub<TrajectorySetpoint>,
        _node: IpcNode,
    }

    impl World {
        fn new(prefix: &str) -> Self {
            let node = open_node("world", prefix).expect("node");
            World {
                joy: Pub::new(&node).expect("pub"),
                avoid: Pub::new(&node).expect("pub"),
                veh: Pub::new(&node).expect("pub"),
                sup: Pub::new(&node).expect("pub"),
                sp: Sub::new(&node).expect("sub"),
                _node: node,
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
            let mut v = VehicleState {
                t_ns: t,
                x_m: x,
                q_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..VehicleState::zeroed()
            };
            self.veh.publish_stamped(&mut v).expect("pub");
        }
        fn joystick(&mut self, t: u64, x_r: [f64; 3]) {
            let mut j = JoystickSetpoint {
                t_ns: t,
                x_r_m: x_r,
                device_ok: 1,
                in_sphere: 1,
                ..JoystickSetpoint::zeroed()
            };
            self.joy.publish_stamped(&mut j).expect("pub");
        }
        fn avoidance(&mut self, t: u64, laser_ok: u8, v_ob: [f64; 3]) {
            self.avoidance_of_scan(t, laser_ok, v_ob, 0);
        }
        fn avoidance_of_scan(&mut self, t: u64, laser_ok: u8, v_ob: [f64; 3], scan_t_ns: u64) {
            let mut o = ObstacleVelocity {
                t_ns: t,
                scan_t_ns,
                v_ob_mps: v_ob,
                d_min_m: f64::INFINITY,
                yaw_target_rad: f64::NAN,
                laser_ok,
                ..ObstacleVelocity::zeroed()
            };
            self.avoid.publish_stamped(&mut o).expect("pub");
        }
        fn supervisor(&mut self, t: u64, m: Mode) {
            let mut s = SupervisorState {
                t_ns: t,
                mode: m as u8,
                ..SupervisorState::zeroed()
            };
            self.sup.publish_stamped(&mut s).expect("pub");
        }
        fn last(&mut self) -> TrajectorySetpoint {
            assert!(self.sp.poll().expect("poll"), "no setpoint published");
            *self.sp.latest().expect("sp")
        }
    }

    fn setup(test: &str) -> (DomainGuard, TrajectoryShell, World, IpcNode) {
        let prefix = format!("htrj_{}_{}_", std::process::id(), test);
        let guard = DomainGuard(prefix.clone());
        let world = World::new(&prefix);
        let node = open_node("trajectory", &prefix).expect("node");
        let shell = TrajectoryShell::new(&node, TrajParams::default(), 0, 0).expect("shell");
        (guard, shell, world, node)
    }

    const X0: [f64; 3] = [1.0, 2.0, -1.0];

    #[test]
    fn starts_at_the_vehicle_position_and_follows_the_joystick_when_all_is_fresh() {
        let (_g, mut sh, mut w, _n) = setup("normal");
        let t0 = now_ns();
        // no vehicle state yet: nothing to publish, and it says why
        assert_ne!(sh.cycle(t0).fault_bits & fault::VEHICLE_STALE, 0);
        assert!(!w.sp.poll().expect("poll"));
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        for k in 1..=100u64 {
            let t = t0 + k * P_NS;
            w.all_fresh(t, X0, x_r);
            assert_eq!(sh.cycle(t).fault_bits, 0, "cycle {k}");
            let s = w.last();
            assert_eq!(s.mode, Mode::Normal as u8);
            if k == 1 {
                // at rest at the vehicle's position
                assert!((s.x_d_m[0] - X0[0]).abs() < 1e-3, "{:?}", s.x_d_m);
            }
        }
        // 0.5 s of a 1 m step: x_d has moved well toward x_r, not beyond it
        let s = w.last_or(sh.last_setpoint());
        assert!(
            s.x_d_m[0] > X0[0] + 0.2 && s.x_d_m[0] < x_r[0],
            "{:?}",
            s.x_d_m
        );
        assert_eq!(s.input_fault, 0);
    }

    impl World {
        fn last_or(&mut self, s: &TrajectorySetpoint) -> TrajectorySetpoint {
            let _ = self.sp.poll();
            *self.sp.latest().unwrap_or(s)
        }
    }

    /// Runs `n` fresh cycles toward x_r = X0 + 1 m north, then returns the
    /// time of the last one.
    fn fly_north(sh: &mut TrajectoryShell, w: &mut World, t0: u64, n: u64) -> u64 {
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        let mut t = t0;
        for k in 1..=n {
            t = t0 + k * P_NS;
            w.all_fresh(t, X0, x_r);
            sh.cycle(t);
        }
        let _ = w.sp.poll();
        t
    }

    /// Cycles with the vehicle at `x`, avoidance fine (laser `laser_ok`,
    /// `v_ob`), supervisor Normal, and NO joystick unless `x_r` is given;
    /// returns the last setpoint and time.
    #[allow(clippy::too_many_arguments)]
    fn cycles(
        sh: &mut TrajectoryShell,
        w: &mut World,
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
            w.vehicle(t, x);
            w.avoidance(t, laser_ok, v_ob);
            w.supervisor(t, Mode::Normal);
            if let Some(x_r) = x_r {
                w.joystick(t, x_r);
            }
            bits |= sh.cycle(t).fault_bits;
        }
        (w.last(), t, bits)
    }

    #[test]
    fn stale_joystick_holds_at_once_and_becomes_safe_hover_after_250_ms() {
        let (_g, mut sh, mut w, _n) = setup("stalejoy");
        let t = fly_north(&mut sh, &mut w, now_ns(), 60);
        let moving = w.last_or(sh.last_setpoint());
        assert!(moving.v_d_mps[0] > 0.1, "{:?}", moving.v_d_mps);
        // the joystick falls silent; 60 ms later its last sample is stale
        let x_now = [X0[0] + 0.3, X0[1], X0[2]];
        let t = t + 60_000_000;
        w.vehicle(t, x_now);
        w.avoidance(t, 1, [0.0; 3]);
        w.supervisor(t, Mode::Normal);
        assert_eq!(sh.cycle(t).fault_bits, fault::JOYSTICK_STALE);
        let s = w.last();
        // stage 1: hold, not yet safe hover, and x_d NOT re-based
        assert_eq!(s.mode, Mode::Normal as u8);
        assert_eq!(s.input_fault, 1);
        assert!(
            (s.x_d_m[0] - x_now[0]).abs() > 0.01,
            "re-based: {:?}",
            s.x_d_m
        );
        // it brakes (within a_max = 3 m/s²) instead of following the stale x_r
        let (s, t, bits) = cycles(&mut sh, &mut w, t, 40, x_now, None, 1, [0.0; 3]);
        assert_eq!(bits, fault::JOYSTICK_STALE);
        assert_eq!(s.mode, Mode::Normal as u8, "safe hover before 250 ms");
        assert!(
            s.v_d_mps[0].abs() < 0.1 * moving.v_d_mps[0],
            "not braking: {:?} from {:?}",
            s.v_d_mps,
            moving.v_d_mps
        );
        // stage 2: 250 ms after the fault began: safe hover at the vehicle
        // (the hold had already braked the filter to rest: nothing moves on)
        let (s, _, _) = cycles(&mut sh, &mut w, t, 12, x_now, None, 1, [0.0; 3]);
        assert_eq!(s.mode, Mode::SafeHover as u8);
        for (i, x) in x_now.iter().enumerate() {
            assert!((s.x_d_m[i] - x).abs() < 0.01, "{:?} {x_now:?}", s.x_d_m);
            assert!(s.v_d_mps[i].abs() < 1e-9, "{:?}", s.v_d_mps);
        }
    }

    #[test]
    fn a_short_glitch_holds_and_then_flies_on_without_a_safe_hover() {
        let (_g, mut sh, mut w, _n) = setup("glitch");
        let t = fly_north(&mut sh, &mut w, now_ns(), 60);
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        // 100 ms of missing joystick samples, then they return
        let (s, t, _) = cycles(&mut sh, &mut w, t + 50_000_000, 10, X0, None, 1, [0.0; 3]);
        assert_eq!(s.mode, Mode::Normal as u8);
        let (s, _, bits) = cycles(&mut sh, &mut w, t, 40, X0, Some(x_r), 1, [0.0; 3]);
        assert_eq!(bits, 0);
        assert_eq!((s.mode, s.input_fault), (Mode::Normal as u8, 0));
        assert!(s.v_d_mps[0] > 0.05, "not flying on: {:?}", s.v_d_mps);
    }

    #[test]
    fn laser_not_ok_or_avoidance_stale_holds_then_safe_hovers_and_v_ob_still_acts() {
        let (_g, mut sh, mut w, _n) = setup("laser");
        let t = fly_north(&mut sh, &mut w, now_ns(), 20);
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        // laser_ok = 0 from avoidance: hold, then safe hover
        let (s, t, bits) = cycles(&mut sh, &mut w, t, 1, X0, Some(x_r), 0, [0.0; 3]);
        assert_eq!(bits, fault::LASER_STALE);
        assert_eq!(s.mode, Mode::Normal as u8);
        let (s, t, _) = cycles(&mut sh, &mut w, t, 50, X0, Some(x_r), 0, [0.0; 3]);
        assert_eq!(s.mode, Mode::SafeHover as u8, "no flying blind");
        // the supervisor's safe hover with a FRESH avoidance output (a person
        // walking up): v̂_ob keeps acting on the frozen x_d
        let y0 = s.x_d_m[1];
        let mut tk = t;
        for k in 1..=40u64 {
            tk = t + k * P_NS;
            w.vehicle(tk, X0);
            w.joystick(tk, x_r);
            w.avoidance(tk, 1, [0.0, 0.5, 0.0]);
            w.supervisor(tk, Mode::SafeHover);
            sh.cycle(tk);
        }
        let _ = tk;
        let s = w.last();
        assert_eq!(s.mode, Mode::SafeHover as u8);
        assert!(
            s.x_d_m[1] > y0 + 0.05,
            "v_ob did not move the frozen x_d: {:?}",
            s.x_d_m
        );

        // avoidance silent (limit 30 ms): hold at once, safe hover after 250 ms
        let (_g2, mut sh2, mut w2, _n2) = setup("avstale");
        let t = fly_north(&mut sh2, &mut w2, now_ns(), 20);
        // a person walking up from the west: v_ob 0.5 m/s east, then silence
        let (s, t, _) = cycles(&mut sh2, &mut w2, t, 40, X0, Some(x_r), 1, [0.0, 0.5, 0.0]);
        assert!(s.v_ob_hat_mps[1] > 0.45, "{:?}", s.v_ob_hat_mps);
        let mut bits = 0;
        let mut tk = t;
        for k in 1..=60u64 {
            tk = t + 40_000_000 + k * P_NS;
            w2.vehicle(tk, X0);
            w2.joystick(tk, x_r);
            w2.supervisor(tk, Mode::Normal);
            bits |= sh2.cycle(tk).fault_bits;
            let s = w2.last();
            if k < 40 {
                // the hold keeps the last good v_ob: v̂_ob does not decay
                assert!(s.v_ob_hat_mps[1] > 0.4, "cycle {k}: {:?}", s.v_ob_hat_mps);
            }
            let expect = if (k - 1) * P_NS < FALLBACK_SAFE_HOVER_NS {
                Mode::Normal
            } else {
                Mode::SafeHover
            };
            assert_eq!(s.mode, expect as u8, "cycle {k}");
        }
        assert_eq!(bits, fault::AVOIDANCE_STALE);
        let _ = tk;
    }

    #[test]
    fn supervisor_safe_hover_wins_over_fresh_inputs() {
        let (_g, mut sh, mut w, _n) = setup("sup");
        let t = fly_north(&mut sh, &mut w, now_ns(), 20);
        let t1 = t + P_NS;
        w.all_fresh(t1, X0, [X0[0] + 1.0, X0[1], X0[2]]);
        w.supervisor(t1, Mode::SafeHover);
        assert_eq!(sh.cycle(t1).fault_bits, 0);
        let s = w.last();
        assert_eq!(s.mode, Mode::SafeHover as u8);
        // x_d stays continuous next to the vehicle and brakes to rest,
        // whatever the (fresh) joystick asks
        assert!((s.x_d_m[0] - X0[0]).abs() < trajectory::SAFE_HOVER_REBASE_M);
        let mut t1 = t1;
        for _ in 0..100 {
            t1 += P_NS;
            w.all_fresh(t1, X0, [X0[0] + 1.0, X0[1], X0[2]]);
            w.supervisor(t1, Mode::SafeHover);
            sh.cycle(t1);
        }
        let s = w.last();
        assert_eq!(s.mode, Mode::SafeHover as u8);
        assert_eq!(s.v_d_mps, [0.0; 3]);
        // Startup also holds
        let t2 = t1 + P_NS;
        w.all_fresh(t2, X0, [X0[0] + 1.0, X0[1], X0[2]]);
        w.supervisor(t2, Mode::Startup);
        sh.cycle(t2);
        assert_eq!(w.last().mode, Mode::SafeHover as u8);
    }

    /// Issue 5 (the hold within 10 cm): the supervisor's mode-change event
    /// runs the safe-hover entry at once, between two deadlines, and the
    /// generator wakes the controller for the new mode in turn; the event
    /// cycle does not add time to eq. (4) (the steps still sum to real time).
    #[test]
    fn a_mode_event_enters_safe_hover_between_deadlines_and_wakes_the_controller() {
        let (_g, mut sh, mut w, node) = setup("modeev");
        assert!(sh.wake_fd().is_some(), "joined the supervisor's mode event");
        let mut to_trajectory = WakeNotifier::new(&node, &SUPERVISOR_MODE_CHANGED).expect("ev");
        let mut controller = WakeListener::new(&node, &TRAJECTORY_MODE_CHANGED).expect("ev");
        let t = fly_north(&mut sh, &mut w, now_ns(), 40);
        assert_eq!(controller.drain(), 0, "no mode change yet");
        assert_eq!(sh.drain_wake(), 0, "nothing pending: a spurious wake-up");
        let moving = w.last_or(sh.last_setpoint());
        assert!(moving.v_d_mps[0] > 0.1, "{:?}", moving.v_d_mps);

        // 2 ms after the last deadline the supervisor says safe hover
        let te = t + 2_000_000;
        w.all_fresh(te, X0, [X0[0] + 1.0, X0[1], X0[2]]);
        w.supervisor(te, Mode::SafeHover);
        assert_eq!(to_trajectory.notify(), 1, "one listener: the generator");
        assert_eq!(sh.drain_wake(), 1);
        sh.cycle(te);
        let s = w.last();
        assert_eq!(s.mode, Mode::SafeHover as u8, "entered at the event");
        assert_eq!(controller.drain(), 1, "the controller is woken for it");
        // the event cycle integrated the 2 ms since the deadline, the next
        // periodic one the remaining 3 ms: x̂_r brakes from the vehicle's
        // position by |ẋ̂_r| dt each step
        let x_after_event = s.xr_hat_m[0];
        let v_after_event = s.v_d_mps[0];
        assert!(
            (x_after_event - X0[0] - v_after_event * 0.002).abs() < 1e-9,
            "{x_after_event} {v_after_event}"
        );
        w.all_fresh(t + P_NS, X0, [X0[0] + 1.0, X0[1], X0[2]]);
        w.supervisor(t + P_NS, Mode::SafeHover);
        sh.cycle(t + P_NS);
        let s2 = w.last();
        assert!(
            (s2.xr_hat_m[0] - x_after_event - s2.v_d_mps[0] * 0.003).abs() < 1e-9,
            "{} {}",
            s2.xr_hat_m[0],
            s2.v_d_mps[0]
        );
        assert_eq!(controller.drain(), 0, "same mode: no new event");
        // the way out notifies too
        let tn = t + 2 * P_NS;
        w.all_fresh(tn, X0, [X0[0] + 1.0, X0[1], X0[2]]);
        w.supervisor(tn, Mode::Normal);
        sh.cycle(tn);
        assert_eq!(w.last().mode, Mode::Normal as u8);
        assert_eq!(controller.drain(), 1);
    }

    /// The step lengths of periodic and event cycles add up to real time,
    /// also after a stall's catch-up cycles (which run the skipped deadlines
    /// after the newest one).
    #[test]
    fn event_and_periodic_steps_sum_to_real_time() {
        let (_g, mut sh, _w, _n) = setup("dt");
        let t0 = 1_000_000_000_000u64;
        let ms = 1_000_000u64;
        let mut total = 0.0;
        let periodic = |sh: &mut TrajectoryShell, t: u64, late: u64, total: &mut f64| {
            let dt = sh.step_dt_s(t + late, late);
            *total += dt;
            dt
        };
        let event = |sh: &mut TrajectoryShell, t: u64, total: &mut f64| {
            sh.woken = true;
            let dt = sh.step_dt_s(t, 0);
            *total += dt;
            dt
        };
        // an event before any deadline (a restored generator): nothing to
        // count from, the 1 µs floor, and the grid is not moved
        assert!((event(&mut sh, t0 - 2 * ms, &mut total) - 1e-6).abs() < 1e-15);
        assert_eq!((sh.grid_ns, sh.ahead_ns), (0, 0));
        assert!((periodic(&mut sh, t0, 0, &mut total) - 0.005).abs() < 1e-12);
        total = 0.0; // from the first deadline on
        assert!((event(&mut sh, t0 + 2 * ms, &mut total) - 0.002).abs() < 1e-12);
        assert!((periodic(&mut sh, t0 + 5 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        assert!((periodic(&mut sh, t0 + 10 * ms, 40_000, &mut total) - 0.005).abs() < 1e-12);
        assert!((event(&mut sh, t0 + 11 * ms, &mut total) - 0.001).abs() < 1e-12);
        assert!((event(&mut sh, t0 + 12 * ms, &mut total) - 0.001).abs() < 1e-12);
        assert!((periodic(&mut sh, t0 + 15 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        // a stall: woken at 30.1 ms, the loop waits for deadline 35 and
        // runs the skipped 20, 25 and 30 after it; an event during that
        // wait integrates at most the one period up to 20
        assert!((event(&mut sh, t0 + 33 * ms, &mut total) - 0.005).abs() < 1e-12);
        assert!((periodic(&mut sh, t0 + 35 * ms, 0, &mut total) - 1e-6).abs() < 1e-15);
        for due in [20, 25, 30] {
            let late = t0 + 35 * ms - (t0 + due * ms);
            assert!((periodic(&mut sh, t0 + due * ms, late, &mut total) - 0.005).abs() < 1e-12);
        }
        assert!((event(&mut sh, t0 + 37 * ms, &mut total) - 0.002).abs() < 1e-12);
        assert!((periodic(&mut sh, t0 + 40 * ms, 0, &mut total) - 0.003).abs() < 1e-12);
        assert!((total - 0.040).abs() < 2e-6, "{total}");
        assert!((event(&mut sh, t0 + 40 * ms, &mut total) - 1e-6).abs() < 1e-15);
    }

    #[test]
    fn nan_joystick_is_implausible_holds_and_never_propagates() {
        let (_g, mut sh, mut w, _n) = setup("nan");
        let t = fly_north(&mut sh, &mut w, now_ns(), 20);
        let t1 = t + P_NS;
        w.vehicle(t1, X0);
        w.avoidance(t1, 1, [0.0; 3]);
        w.supervisor(t1, Mode::Normal);
        w.joystick(t1, [f64::NAN, 0.0, -1.0]);
        assert_eq!(sh.cycle(t1).fault_bits, fault::INPUT_IMPLAUSIBLE);
        let s = w.last();
        assert_eq!(
            (s.mode, s.input_fault),
            (Mode::Normal as u8, 1),
            "hold first"
        );
        assert!(checks::trajectory_setpoint_ok(&s), "{s:?}");
        // device_ok = 0 is a device fault: hold as well
        let t2 = t1 + P_NS;
        w.all_fresh(t2, X0, X0);
        let mut j = JoystickSetpoint {
            t_ns: t2,
            x_r_m: X0,
            device_ok: 0,
            ..JoystickSetpoint::zeroed()
        };
        w.joy.publish_stamped(&mut j).expect("pub");
        assert_eq!(sh.cycle(t2).fault_bits, fault::DEVICE_STALE);
        assert_eq!(w.last().input_fault, 1);
        // both faults together for 250 ms: safe hover
        let mut tk = t2;
        for k in 1..=50u64 {
            tk = t2 + k * P_NS;
            w.vehicle(tk, X0);
            w.avoidance(tk, 1, [0.0; 3]);
            w.supervisor(tk, Mode::Normal);
            j.t_ns = tk;
            w.joy.publish_stamped(&mut j).expect("pub");
            sh.cycle(tk);
        }
        let _ = tk;
        assert_eq!(w.last().mode, Mode::SafeHover as u8);
    }

    /// An old instance on its own thread, publishing every 5 ms with every
    /// input fresh (joystick at `x_r`, supervisor in `mode`). Returns once it
    /// has run 40 cycles: its thread (which returns its last setpoint) and
    /// the sender that stops it.
    fn old_instance(
        prefix: &str,
        mode: Mode,
        x_r: [f64; 3],
    ) -> (
        std::thread::JoinHandle<TrajectorySetpoint>,
        std::sync::mpsc::Sender<()>,
    ) {
        let (tx_ready, rx_ready) = std::sync::mpsc::channel();
        let (tx_stop, rx_stop) = std::sync::mpsc::channel::<()>();
        let p = prefix.to_string();
        let old = std::thread::spawn(move || {
            let mut w = World::new(&p);
            let node = open_node("trajectory", &p).expect("node");
            let mut sh = TrajectoryShell::new(&node, TrajParams::default(), 0, 0).expect("old");
            let t0 = now_ns();
            for k in 1u64.. {
                let t = now_ns();
                w.all_fresh(t, X0, x_r);
                w.supervisor(t, mode);
                sh.cycle(t);
                if k == 40 {
                    tx_ready.send(()).expect("ready");
                }
                if rx_stop.try_recv().is_ok() || now_ns() - t0 > 5_000_000_000 {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            *sh.last_setpoint()
        });
        rx_ready.recv().expect("old instance running");
        (old, tx_stop)
    }

    /// A generator restored in safe hover wakes the controller when its
    /// first own setpoint leaves it (its mode is compared with the restored
    /// one, not with a fresh start's).
    #[test]
    fn a_restored_generator_notifies_its_first_mode_change() {
        let prefix = format!("htrj_{}_restmode_", std::process::id());
        let _g = DomainGuard(prefix.clone());
        let (old, tx_stop) = old_instance(&prefix, Mode::SafeHover, X0);
        let node = open_node("trajectory", &prefix).expect("node");
        let mut controller = WakeListener::new(&node, &TRAJECTORY_MODE_CHANGED).expect("ev");
        let mut sh = TrajectoryShell::new(&node, TrajParams::default(), 500, 0).expect("new");
        tx_stop.send(()).expect("stop");
        old.join().expect("old thread");
        assert!(sh.restored(), "no history from the live instance");
        let _ = controller.drain(); // the old instance's own changes
        let mut w = World::new(&prefix);
        let t = now_ns();
        w.all_fresh(t, X0, X0);
        sh.cycle(t);
        assert_eq!(w.last().mode, Mode::Normal as u8);
        assert_eq!(
            controller.drain(),
            1,
            "the way out of the restored safe hover"
        );
    }

    #[test]
    fn hot_restart_next_to_a_live_instance_restores_without_a_jump() {
        let prefix = format!("htrj_{}_restart_", std::process::id());
        let _g = DomainGuard(prefix.clone());
        // the old instance flies north on its own thread, publishing at 200 Hz
        let (old, tx_stop) = old_instance(&prefix, Mode::Normal, [X0[0] + 3.0, X0[1], X0[2]]);
        let node = open_node("trajectory", &prefix).expect("node");
        let sh = TrajectoryShell::new(&node, TrajParams::default(), 500, 0).expect("new");
        tx_stop.send(()).expect("stop");
        let last_old = old.join().expect("old thread");
        assert!(sh.restored(), "no history from the live instance");
        // the restored state is the old instance's (within the few cycles it
        // ran on after the hand-over): no jump to the vehicle's position
        let g = sh.gen.as_ref().expect("generator").output();
        assert!(
            g.x_d[0] > X0[0] + 0.05,
            "restored x_d {:?} is the start",
            g.x_d
        );
        assert!(
            (g.x_d[0] - last_old.x_d_m[0]).abs() < 0.05,
            "{:?} vs {:?}",
            g.x_d,
            last_old.x_d_m
        );
        assert!(sh.out.seq() > 40, "numbering continues: {}", sh.out.seq());
    }

    #[test]
    fn the_setpoint_carries_the_scan_stamp_of_the_v_ob_it_used() {
        let (_g, mut sh, mut w, _n) = setup("provenance");
        let t = fly_north(&mut sh, &mut w, now_ns(), 10);
        assert_eq!(w.last_or(sh.last_setpoint()).scan_t_ns, 0, "no scan yet");
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        let step = |w: &mut World, sh: &mut TrajectoryShell, t, ok, scan| {
            w.vehicle(t, X0);
            w.joystick(t, x_r);
            w.supervisor(t, Mode::Normal);
            w.avoidance_of_scan(t, ok, [-0.2, 0.0, 0.0], scan);
            sh.cycle(t);
            w.last()
        };
        let scan1 = t - 30_000_000;
        let t = t + P_NS;
        assert_eq!(step(&mut w, &mut sh, t, 1, scan1).scan_t_ns, scan1);
        let scan2 = scan1 + 25_000_000;
        let t = t + P_NS;
        let s = step(&mut w, &mut sh, t, 1, scan2);
        assert_eq!((s.scan_t_ns, sh.last_setpoint().scan_t_ns), (scan2, scan2));
        // laser_ok = 0: the hold keeps the last good v_ob, and says whose
        let t = t + P_NS;
        let s = step(&mut w, &mut sh, t, 0, 0);
        assert_eq!((s.mode, s.scan_t_ns), (Mode::Normal as u8, scan2));
        // avoidance silent (its last output older than the limit): still
        // the held one
        let mut t = t + AVOIDANCE_MAX_AGE_NS + P_NS;
        w.vehicle(t, X0);
        w.joystick(t, x_r);
        w.supervisor(t, Mode::Normal);
        assert_ne!(sh.cycle(t).fault_bits & fault::AVOIDANCE_STALE, 0);
        let mut s = w.last();
        assert_eq!((s.mode, s.scan_t_ns), (Mode::Normal as u8, scan2));
        // the fault lasts: safe hover with no usable laser uses no v_ob
        for _ in 0..60 {
            t += P_NS;
            s = step(&mut w, &mut sh, t, 0, 0);
        }
        assert_eq!((s.mode, s.scan_t_ns), (Mode::SafeHover as u8, 0));
    }

    #[test]
    fn ten_thousand_cycles_allocate_nothing_on_the_heap() {
        let (_g, mut sh, mut w, node) = setup("alloc");
        // the controller listens: the mode changes below notify it
        let mut controller = WakeListener::new(&node, &TRAJECTORY_MODE_CHANGED).expect("ev");
        let t0 = fly_north(&mut sh, &mut w, now_ns(), 20);
        let mut woken = 0;
        let before = sh.published();
        let mut n = 0;
        let mut faults = 0;
        let x_r = [X0[0] + 1.0, X0[1], X0[2]];
        for k in 1..=10_000u64 {
            let t = t0 + k * P_NS;
            match k % 5 {
                0 => w.all_fresh(t, X0, x_r),
                1 => w.all_fresh(t, X0, [f64::NAN, 0.0, 0.0]),
                2 => w.avoidance(t, 0, [0.0; 3]),
                3 => {} // everything ages
                _ => {
                    w.all_fresh(t, X0, x_r);
                    w.supervisor(t, Mode::SafeHover);
                }
            }
            n += count_allocations(|| {
                if sh.cycle(t).fault_bits != 0 {
                    faults += 1;
                }
            });
            let _ = w.sp.poll();
            woken += controller.drain();
        }
        let published = sh.published() - before;
        assert_eq!(published, 10_000);
        assert!(woken >= 2_000, "mode-change events {woken}");
        assert!(faults >= 4_000, "faulty cycles {faults}");
        assert_eq!(n, 0, "{n} heap allocations ({published} samples published)");
    }
}
