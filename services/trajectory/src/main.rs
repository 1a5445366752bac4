//! `haptop-trajectory`: the trajectory generator (4)(5)(6) as its own process.
//!
//! The shell only: every 5 ms (200 Hz, `ipc_types::SERVICES`) it polls the
//! joystick setpoint, the avoidance output, the vehicle state and the
//! supervisor's state, hands the newest sample of each with its age to
//! [`trajectory::TrajState::step`] (which takes every decision: age limits,
//! plausibility, hold and safe hover, start and restore, fault bits; see
//! `trajectory::cycle`), publishes the `TrajectorySetpoint` it returns and
//! keeps health.
//!
//! A mode change does not wait for the next deadline: the supervisor
//! notifies `ipc_types::SUPERVISOR_MODE_CHANGED` after publishing it, and
//! the loop runs an event cycle at once ([`trajectory::Cycle::Event`]).
//! After a setpoint whose mode differs from the previous one
//! (`TrajStepOut::mode_changed`), the shell notifies
//! `TRAJECTORY_MODE_CHANGED`, which wakes the controller in turn.
//!
//! Start: if a live `TrajectorySetpoint` publisher hands its history over
//! within [`RESTORE_WAIT_MS`] (a hot restart next to a still-running
//! instance), the state is restored from it
//! ([`trajectory::TrajState::restored_from`], no jump) and the numbering
//! continues; otherwise the step starts the generator at the vehicle's
//! position. Note (iceoryx2 0.10): a DEAD predecessor's history is not
//! delivered, so after a crash the generator starts at the vehicle's
//! position, which the controller held close to the last x_d.

use haptop_runtime::{
    ipc::step_clock_ns, CycleResult, IpcNode, Pub, ServiceShell, Sub, WakeListener, WakeNotifier,
};
use ipc_types::{
    JoystickSetpoint, ObstacleVelocity, SupervisorState, TrajectorySetpoint, VehicleState,
    DEFAULT_VEHICLE_PREFIX, SUPERVISOR_MODE_CHANGED, TRAJECTORY_MODE_CHANGED,
};
use std::process::ExitCode;
use trajectory::{Cycle, TrajInputs, TrajParams, TrajState};

/// Setup: how long to wait for a live publisher's history \[ms\].
pub const RESTORE_WAIT_MS: u64 = 100;
/// Setup: how long to wait for the first vehicle state \[ms\] (after that the
/// loop starts and the step initialises on the first fresh one).
pub const VEHICLE_WAIT_MS: u64 = 2_000;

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
    state: TrajState,
    restored: bool,
    sp: TrajectorySetpoint,
}

impl TrajectoryShell {
    /// Opens the ports, then restores from a live publisher's history or
    /// starts fresh (see the crate doc); waits at most `restore_wait_ms` +
    /// `vehicle_wait_ms`.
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
            state: TrajState::new(params),
            restored: false,
            sp: TrajectorySetpoint::zeroed(),
        };
        // hot restart: the topic's history, from a publisher that is alive
        let mut history = Sub::<TrajectorySetpoint>::new(node).map_err(e)?;
        if restore_wait_ms > 0 && history.wait_for_sample(restore_wait_ms) {
            if let Some(last) = history.latest() {
                if let Some(state) = TrajState::restored_from(params, last) {
                    s.state = state;
                    s.restored = true;
                    s.out.continue_after(last.seq);
                }
            }
        }
        drop(history);
        if !s.restored && vehicle_wait_ms > 0 {
            s.vehicle.wait_for_sample(vehicle_wait_ms);
        }
        Ok(s)
    }

    /// True when the state was restored from the topic's history.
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

    /// The step's state.
    pub fn state(&self) -> &TrajState {
        &self.state
    }
}

impl ServiceShell for TrajectoryShell {
    /// Polls, runs [`TrajState::step`] on the newest samples aged at the
    /// cycle's due time, publishes. No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let kind = if std::mem::take(&mut self.woken) {
            Cycle::Event
        } else {
            Cycle::Periodic {
                due_ns: step_clock_ns(now_ns),
            }
        };
        if let Some(n) = self.mode_out.as_mut() {
            // a controller that (re)joined is connected here, not in the
            // cycle that must wake it (iceoryx2 allocates for it)
            n.update_connections();
        }
        let _ = self.joystick.poll();
        let _ = self.avoidance.poll();
        let _ = self.vehicle.poll();
        let _ = self.supervisor.poll();
        let inp = TrajInputs {
            joystick: self.joystick.aged(now_ns),
            avoidance: self.avoidance.aged(now_ns),
            vehicle: self.vehicle.aged(now_ns),
            supervisor: self.supervisor.aged(now_ns),
        };
        let out = self.state.step(&inp, now_ns, kind);
        if let Some(sp) = out.setpoint {
            self.sp = sp;
            let _ = self.out.publish(&mut self.sp);
            if out.mode_changed {
                if let Some(n) = self.mode_out.as_mut() {
                    n.notify();
                }
            }
        }
        CycleResult::faults(out.faults)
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
    use ipc_types::{fault, Mode};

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
            let mut o = ObstacleVelocity {
                t_ns: t,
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
        let g = sh.state().generator().expect("generator").output();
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
