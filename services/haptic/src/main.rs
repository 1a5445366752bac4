//! `haptop-haptic`: the ground station's 1 kHz haptic loop as its own process.
//!
//! Every 1 ms (`ipc_types::SERVICES`): polls the haptic device (q_m, q̇_m of
//! (1)), the vehicle feedback (x from `VehicleState`, x_d from
//! `TrajectorySetpoint`), the obstacle map (§4.2 features) and the flight
//! mode; steps [`haptic::HapticLoop::step`] — mapping (3), walls through (10),
//! god-object F_ob (11), F_err (12), membrane, F_e (13), F_m (14) — and
//! publishes the device force (`DeviceCommand`), the operator's reference
//! (`JoystickSetpoint`: x_r, ẋ_r) and the loop's state (`HapticState`).
//!
//! Faults (DESIGN.md failure table, counted in the health sample):
//! - device stale (> [`DEVICE_MAX_AGE_NS`]) or implausible: zero force, and
//!   the setpoint is published with `device_ok = 0` and x_r held, so the
//!   vehicle side knows the operator is gone (the trajectory holds; the
//!   supervisor's safe hover). A device back after more than
//!   [`DEVICE_RAMP_RESET_NS`] ramps its force in again; after a shorter gap
//!   the loop resumes where it was;
//! - vehicle feedback (x or x_d) stale (> [`FEEDBACK_MAX_AGE_NS`]) or
//!   implausible: `feedback_valid = false`: F_err and F_ob fade out;
//! - obstacle map stale (> [`OBSTACLE_MAP_MAX_AGE_NS`]) or implausible: the
//!   walls are cleared (render nothing rather than an old map).
//!
//! Recovery: when the supervisor's mode (`SupervisorState`) goes from safe
//! hover (or start-up) back to normal, the mapping (3) is re-anchored so that
//! x_r = x_d for the current handle position: no setpoint jump. The
//! trajectory generator's own short fallbacks (a late sample) do not
//! re-anchor: that would pull x_r back by the tracking lag each time.
//!
//! Start: the centre of operation x_c is the vehicle's position (waited for
//! up to [`VEHICLE_WAIT_MS`] at start-up); otherwise the mapping is anchored
//! on the first fresh feedback, x_r = x_d (or the vehicle's position before
//! the trajectory runs). No `JoystickSetpoint` is published before that.

use haptic::{HapticInput, HapticLoop, HapticOutput, HapticParams};
use haptop_runtime::{checks, CycleResult, IpcNode, Pub, ServiceShell, Sub};
use ipc_types::{
    fault, DeviceCommand, DeviceState, HapticState, JoystickSetpoint, Mode, ObstacleMap,
    SupervisorState, TrajectorySetpoint, VehicleState, DEFAULT_GROUND_PREFIX, MAX_BEAMS,
};
use std::process::ExitCode;

/// Age limit of the device state \[ns\]: 20 periods of the 1 kHz device. An
/// unplugged device is still declared within 20 ms (the supervisor then has
/// the rest of its 100 ms link-loss budget); 5 ms declared a healthy device
/// unplugged whenever the host froze its core for longer.
pub const DEVICE_MAX_AGE_NS: u64 = 20_000_000;
/// Age limit of the vehicle feedback, x and x_d \[ns\]. It crosses the WiFi
/// link: 20 ms ± 10 ms of delay, sent at 50 Hz (`link`'s default
/// `--feedback-rate-hz`), so 150 ms is the delay plus five lost messages.
pub const FEEDBACK_MAX_AGE_NS: u64 = 150_000_000;
/// Age limit of the obstacle map \[ns\]: the link's 20 Hz map plus its
/// delay and two lost maps (walls are rendered, not avoided, here: the
/// vehicle's own avoidance uses every scan).
pub const OBSTACLE_MAP_MAX_AGE_NS: u64 = 200_000_000;
/// Age limit of the supervisor state \[ns\]: 5 periods of its 50 Hz output.
/// (Not a fault of this loop when stale: the ground domain may not carry it.)
pub const SUPERVISOR_MAX_AGE_NS: u64 = 100_000_000;
/// A device stale for this long \[ns\] ramps its force in again (over
/// `ramp_s`) when it returns; a shorter gap (a late sample) resumes at once,
/// so that the gravity compensation of (14) does not drop out each time.
pub const DEVICE_RAMP_RESET_NS: u64 = 200_000_000;
/// Setup: how long to wait for the first vehicle state \[ms\].
pub const VEHICLE_WAIT_MS: u64 = 2_000;
/// Loop period \[s\].
const PERIOD_S: f64 = 0.001;

/// The haptic process's ports and state: the per-cycle body of `main`.
pub struct HapticShell {
    device: Sub<DeviceState>,
    setpoint: Sub<TrajectorySetpoint>,
    vehicle: Sub<VehicleState>,
    map: Sub<ObstacleMap>,
    supervisor: Sub<SupervisorState>,
    cmd_pub: Pub<DeviceCommand>,
    joy_pub: Pub<JoystickSetpoint>,
    state_pub: Pub<HapticState>,
    hl: HapticLoop,
    anchored: bool,
    /// (seq, t_ns) of the map shown.
    last_map: (u64, u64),
    map_shown: bool,
    pts: Box<[[f64; 2]; MAX_BEAMS]>,
    last_sup_mode: Option<Mode>,
    /// Since when the device is stale (None = fresh).
    device_lost_ns: Option<u64>,
    out: HapticOutput,
    cmd: DeviceCommand,
    joy: JoystickSetpoint,
    state: HapticState,
}

impl HapticShell {
    /// Opens the ports, waits up to `vehicle_wait_ms` for the vehicle's
    /// position and builds the loop around it (allocates the wall buffer).
    pub fn new(node: &IpcNode, p: HapticParams, vehicle_wait_ms: u64) -> Result<Self, String> {
        p.validate()?;
        let e = |e: haptop_runtime::Error| e.to_string();
        let mut vehicle = Sub::<VehicleState>::new(node).map_err(e)?;
        let x0 = if vehicle_wait_ms > 0 && vehicle.wait_for_sample(vehicle_wait_ms) {
            vehicle
                .latest()
                .filter(|v| checks::vehicle_state_ok(v))
                .map(|v| v.x_m)
        } else {
            None
        };
        Ok(Self {
            device: Sub::new(node).map_err(e)?,
            setpoint: Sub::new(node).map_err(e)?,
            vehicle,
            map: Sub::new(node).map_err(e)?,
            supervisor: Sub::new(node).map_err(e)?,
            cmd_pub: Pub::new(node).map_err(e)?,
            joy_pub: Pub::new(node).map_err(e)?,
            state_pub: Pub::new(node).map_err(e)?,
            hl: HapticLoop::try_new(p, x0.unwrap_or([0.0; 3]))?,
            anchored: x0.is_some(),
            last_map: (0, 0),
            map_shown: false,
            pts: Box::new([[f64::NAN; 2]; MAX_BEAMS]),
            last_sup_mode: None,
            device_lost_ns: None,
            out: HapticOutput::default(),
            cmd: DeviceCommand::zeroed(),
            joy: JoystickSetpoint::zeroed(),
            state: HapticState::zeroed(),
        })
    }

    /// The last loop output.
    pub fn last_output(&self) -> &HapticOutput {
        &self.out
    }

    /// Whether the mapping is anchored (a JoystickSetpoint is published).
    pub fn anchored(&self) -> bool {
        self.anchored
    }

    /// Samples published (DeviceCommand, JoystickSetpoint, HapticState).
    pub fn published(&self) -> u64 {
        self.cmd_pub.sent() + self.joy_pub.sent() + self.state_pub.sent()
    }

    /// New map → walls; stale or implausible map → no walls.
    fn update_walls(&mut self, now_ns: u64, faults: &mut u32) {
        match self.map.fresh(now_ns, OBSTACLE_MAP_MAX_AGE_NS) {
            Some(m) if (m.n as usize) <= MAX_BEAMS && m.n_valid <= m.n => {
                if (m.seq, m.t_ns) != self.last_map {
                    self.last_map = (m.seq, m.t_ns);
                    let n = m.n as usize;
                    for (dst, src) in self.pts.iter_mut().zip(m.xy_m[..n].iter()) {
                        *dst = [f64::from(src[0]), f64::from(src[1])];
                    }
                    self.hl.set_obstacles(&self.pts[..n]);
                    self.map_shown = true;
                }
            }
            Some(_) => {
                *faults |= fault::INPUT_IMPLAUSIBLE;
                self.clear_walls();
            }
            None => {
                *faults |= fault::LASER_STALE;
                self.clear_walls();
            }
        }
    }

    fn clear_walls(&mut self) {
        if self.map_shown {
            self.hl.clear_obstacles();
            self.map_shown = false;
        }
        self.last_map = (0, 0);
    }
}

/// True on a safe-hover → normal edge.
fn recovered(prev: Option<Mode>, now: Option<Mode>) -> bool {
    matches!(
        (prev, now),
        (Some(Mode::SafeHover | Mode::Startup), Some(Mode::Normal))
    )
}

impl ServiceShell for HapticShell {
    /// (3), (10)–(14) on the freshest plausible inputs, with the failure
    /// table's fallbacks (see the crate doc). No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let _ = self.device.poll();
        let _ = self.setpoint.poll();
        let _ = self.vehicle.poll();
        let _ = self.map.poll();
        let _ = self.supervisor.poll();
        let mut faults = 0u32;

        let dev = match self.device.fresh(now_ns, DEVICE_MAX_AGE_NS) {
            Some(d) if checks::device_state_ok(d) => Some(*d),
            Some(_) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                None
            }
            None => {
                faults |= fault::DEVICE_STALE;
                None
            }
        };
        let sp = match self.setpoint.fresh(now_ns, FEEDBACK_MAX_AGE_NS) {
            Some(s) if checks::trajectory_setpoint_ok(s) => Some(*s),
            Some(_) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                None
            }
            None => {
                faults |= fault::TRAJECTORY_STALE;
                None
            }
        };
        let veh = match self.vehicle.fresh(now_ns, FEEDBACK_MAX_AGE_NS) {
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
        self.update_walls(now_ns, &mut faults);

        // anchoring at start, re-anchoring after a safe hover
        let sup_mode = self
            .supervisor
            .fresh(now_ns, SUPERVISOR_MAX_AGE_NS)
            .map(|s| Mode::from_u8(s.mode));
        if let Some(d) = &dev {
            if !self.anchored {
                // x_r = x_d (no setpoint jump); before the trajectory
                // runs, the vehicle's position
                if let Some(x0) = sp.map(|s| s.x_d_m).or(veh.map(|v| v.x_m)) {
                    self.hl.reanchor(d.q_m, x0);
                    self.anchored = true;
                }
            } else if let Some(s) = &sp {
                // only the supervisor's recovery: the trajectory's own brief
                // fallbacks (a late sample) must not pull x_r back each time
                if recovered(self.last_sup_mode, sup_mode) {
                    self.hl.reanchor(d.q_m, s.x_d_m);
                }
            }
        }
        if sup_mode.is_some() {
            self.last_sup_mode = sup_mode;
        }

        // one period per cycle: the service loop runs the cycles a stall
        // skipped right after it, so fixed steps follow real time (as the
        // in-process flight's fixed step does)
        let dt_s = PERIOD_S;
        let feedback_valid = sp.is_some() && veh.is_some();
        match &dev {
            Some(d) => {
                self.device_lost_ns = None;
                let inp = HapticInput {
                    q_m: d.q_m,
                    qd_m: d.qd_m_mps,
                    x_m: veh.map(|v| v.x_m).unwrap_or([f64::NAN; 3]),
                    x_d: sp.map(|s| s.x_d_m).unwrap_or([f64::NAN; 3]),
                    feedback_valid,
                };
                self.out = self.hl.step(&inp, dt_s);
                if self.out.input_fault {
                    faults |= fault::INPUT_IMPLAUSIBLE;
                }
            }
            None => {
                // zero force now; the loop is not advanced (x_r held). A
                // device gone for DEVICE_RAMP_RESET_NS ramps its force in
                // again when it returns: a non-finite handle makes the loop
                // restart its ramp. A shorter gap resumes where it was.
                let since = *self.device_lost_ns.get_or_insert(now_ns);
                if now_ns.saturating_sub(since) >= DEVICE_RAMP_RESET_NS && !self.out.input_fault {
                    let nan = HapticInput {
                        q_m: [f64::NAN; 3],
                        qd_m: [f64::NAN; 3],
                        x_m: [f64::NAN; 3],
                        x_d: [f64::NAN; 3],
                        feedback_valid: false,
                    };
                    self.out = self.hl.step(&nan, dt_s);
                }
            }
        }
        let o = &self.out;
        let device_ok = dev.is_some() && !o.input_fault;

        self.cmd = DeviceCommand {
            force_n: if device_ok { o.force_n } else { [0.0; 3] },
            ..DeviceCommand::zeroed()
        };
        let _ = self.cmd_pub.publish(&mut self.cmd);
        if self.anchored {
            self.joy = JoystickSetpoint {
                x_r_m: o.x_r,
                xd_r_mps: if device_ok { o.xd_r } else { [0.0; 3] },
                q_m: dev.map(|d| d.q_m).unwrap_or(self.joy.q_m),
                in_sphere: o.in_sphere as u8,
                device_ok: device_ok as u8,
                ..JoystickSetpoint::zeroed()
            };
            let _ = self.joy_pub.publish(&mut self.joy);
        }
        self.state = HapticState {
            q_m: dev.map(|d| d.q_m).unwrap_or(self.state.q_m),
            q_proxy_m: o.q_proxy,
            f_ob_n: o.f_ob_n,
            f_err_n: o.f_err_n,
            f_mem_n: o.f_mem_n,
            f_m_n: o.f_m_n,
            force_n: self.cmd.force_n,
            x_c_m: o.x_c,
            n_segments: o.n_segments,
            contact: o.contact as u8,
            in_sphere: o.in_sphere as u8,
            feedback_ok: feedback_valid as u8,
            ..HapticState::zeroed()
        };
        let _ = self.state_pub.publish(&mut self.state);
        CycleResult::faults(faults)
    }
}

fn main() -> ExitCode {
    let schema = haptop_config_schema::Schema::single(
        HapticParams::SECTION,
        HapticParams::PARAMS,
        HapticParams::validate,
    );
    haptop_runtime::service_main(
        "haptic",
        DEFAULT_GROUND_PREFIX,
        &schema,
        HapticParams::default(),
        |node, params| HapticShell::new(node, params, VEHICLE_WAIT_MS),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};
    use haptop_runtime::{now_ns, open_node, remove_all_resources};

    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    const P_NS: u64 = 1_000_000;
    const X0: [f64; 3] = [0.0, 0.0, -1.0];

    struct DomainGuard(String);
    impl Drop for DomainGuard {
        fn drop(&mut self) {
            let _ = remove_all_resources(&self.0);
        }
    }

    struct World {
        dev: Pub<DeviceState>,
        veh: Pub<VehicleState>,
        sp: Pub<TrajectorySetpoint>,
        map: Pub<ObstacleMap>,
        sup: Pub<SupervisorState>,
        cmd: Sub<DeviceCommand>,
        joy: Sub<JoystickSetpoint>,
        state: Sub<HapticState>,
        _node: IpcNode,
    }

    impl World {
        fn new(prefix: &str) -> Self {
            let node = open_node("world", prefix).expect("node");
            World {
                dev: Pub::new(&node).expect("pub"),
                veh: Pub::new(&node).expect("pub"),
                sp: Pub::new(&node).expect("pub"),
                map: Pub::new(&node).expect("pub"),
                sup: Pub::new(&node).expect("pub"),
                cmd: Sub::new(&node).expect("sub"),
                joy: Sub::new(&node).expect("sub"),
                state: Sub::new(&node).expect("sub"),
                _node: node,
            }
        }
        fn device(&mut self, t: u64, q: [f64; 3]) {
            let mut d = DeviceState {
                t_ns: t,
                q_m: q,
                ..DeviceState::zeroed()
            };
            self.dev.publish_stamped(&mut d).expect("pub");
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
        fn setpoint(&mut self, t: u64, x_d: [f64; 3], mode: Mode) {
            let mut s = TrajectorySetpoint {
                t_ns: t,
                x_d_m: x_d,
                mode: mode as u8,
                ..TrajectorySetpoint::zeroed()
            };
            self.sp.publish_stamped(&mut s).expect("pub");
        }
        fn supervisor(&mut self, t: u64, m: Mode) {
            let mut s = SupervisorState {
                t_ns: t,
                mode: m as u8,
                ..SupervisorState::zeroed()
            };
            self.sup.publish_stamped(&mut s).expect("pub");
        }
        /// A straight wall along y at x = `x_m` \[m\].
        fn wall(&mut self, t: u64, x_m: f32) {
            let mut m = Box::new(ObstacleMap {
                t_ns: t,
                n: 201,
                n_valid: 201,
                ..ObstacleMap::zeroed()
            });
            for i in 0..201 {
                m.xy_m[i] = [x_m, (i as f32 - 100.0) * 0.01];
            }
            self.map.publish_stamped(&mut m).expect("pub");
        }
        fn all_fresh(&mut self, t: u64, q: [f64; 3], x: [f64; 3], x_d: [f64; 3]) {
            self.device(t, q);
            self.vehicle(t, x);
            self.setpoint(t, x_d, Mode::Normal);
            self.supervisor(t, Mode::Normal);
        }
        fn outputs(&mut self) -> (DeviceCommand, Option<JoystickSetpoint>, HapticState) {
            assert!(self.cmd.poll().expect("poll"), "no DeviceCommand");
            assert!(self.state.poll().expect("poll"), "no HapticState");
            let joy = if self.joy.poll().expect("poll") {
                self.joy.latest().copied()
            } else {
                None
            };
            (
                *self.cmd.latest().expect("cmd"),
                joy,
                *self.state.latest().expect("state"),
            )
        }
    }

    fn norm(v: [f64; 3]) -> f64 {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    fn setup(test: &str) -> (DomainGuard, HapticShell, World, IpcNode) {
        let prefix = format!("hhap_{}_{}_", std::process::id(), test);
        let guard = DomainGuard(prefix.clone());
        let world = World::new(&prefix);
        let node = open_node("haptic", &prefix).expect("node");
        // no start-up wait: anchored on the first fresh feedback instead
        let shell = HapticShell::new(&node, HapticParams::default(), 0).expect("shell");
        assert!(!shell.anchored());
        (guard, shell, world, node)
    }

    #[test]
    fn anchors_at_the_vehicle_position_from_a_live_stream_at_start_up() {
        let prefix = format!("hhap_{}_start_", std::process::id());
        let _g = DomainGuard(prefix.clone());
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let p = prefix.clone();
        let streamer = std::thread::spawn(move || {
            let mut w = World::new(&p);
            while rx.try_recv().is_err() {
                w.vehicle(now_ns(), [3.0, -2.0, -1.0]);
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        });
        let node = open_node("haptic", &prefix).expect("node");
        let sh = HapticShell::new(&node, HapticParams::default(), 2_000).expect("shell");
        tx.send(()).expect("stop");
        streamer.join().expect("streamer");
        assert!(sh.anchored());
        assert_eq!(sh.hl.mapping().x_c(), [3.0, -2.0, -1.0]);
    }

    #[test]
    fn no_setpoint_before_the_mapping_is_anchored() {
        let (_g, mut sh, mut w, _n) = setup("unanchored");
        let t = now_ns();
        w.device(t, [0.0; 3]); // a device, but no vehicle feedback yet
        let r = sh.cycle(t);
        assert_ne!(r.fault_bits & fault::VEHICLE_STALE, 0);
        let (cmd, joy, _) = w.outputs();
        assert!(joy.is_none(), "x_r published before it means anything");
        assert!(cmd.force_n.iter().all(|f| f.is_finite()));
        // the first fresh feedback anchors x_r on the vehicle (q_m = 0)
        let t1 = t + P_NS;
        w.all_fresh(t1, [0.0; 3], X0, X0);
        sh.cycle(t1);
        assert!(sh.anchored());
        let (_, joy, _) = w.outputs();
        assert_eq!(joy.expect("setpoint").x_r_m, X0);
    }

    /// `n` fresh cycles with the handle at `q`; returns the last time.
    fn run_fresh(
        sh: &mut HapticShell,
        w: &mut World,
        t0: u64,
        n: u64,
        q: [f64; 3],
        x: [f64; 3],
    ) -> u64 {
        let mut t = t0;
        for k in 1..=n {
            t = t0 + k * P_NS;
            w.all_fresh(t, q, x, X0);
            sh.cycle(t);
        }
        t
    }

    #[test]
    fn fresh_inputs_give_the_reference_and_a_ramped_force() {
        let (_g, mut sh, mut w, _n) = setup("fresh");
        let q = [0.01, 0.0, 0.0]; // 1 cm forward, inside the 2 cm sphere
                                  // the vehicle lags 0.4 m behind x_d: F_err (12) pulls the hand back
        let x = [X0[0] - 0.4, X0[1], X0[2]];
        // anchored with the handle centred, then moved
        let t = run_fresh(&mut sh, &mut w, now_ns(), 1, [0.0; 3], x);
        let t = run_fresh(&mut sh, &mut w, t, 1_500, q, x);
        w.all_fresh(t + P_NS, q, x, X0);
        assert_eq!(
            sh.cycle(t + P_NS).fault_bits,
            fault::LASER_STALE,
            "no map yet"
        );
        let (cmd, joy, st) = w.outputs();
        let joy = joy.expect("setpoint");
        assert_eq!(joy.device_ok, 1);
        assert_eq!(joy.in_sphere, 1);
        // (3): x_r = K_m q_m + x_c = 25 · 0.01 m north of the start
        assert!(
            (joy.x_r_m[0] - (X0[0] + 0.25)).abs() < 1e-9,
            "{:?}",
            joy.x_r_m
        );
        assert_eq!(st.feedback_ok, 1);
        assert!(st.f_err_n[0] < -1.0, "F_err {:?}", st.f_err_n);
        // 1.5 s: the 1 s ramp is complete; the force is finite and bounded
        assert!(
            norm(cmd.force_n) > 0.5 && norm(cmd.force_n) <= 8.0 + 1e-9,
            "{:?}",
            cmd.force_n
        );
    }

    #[test]
    fn stale_device_gives_zero_force_and_device_not_ok_then_resumes_or_ramps_in() {
        let (_g, mut sh, mut w, _n) = setup("device");
        let q = [0.01, 0.0, 0.0];
        let x = [X0[0] - 0.4, X0[1], X0[2]];
        let t = run_fresh(&mut sh, &mut w, now_ns(), 1_500, q, x);
        let (cmd, joy, _) = w.outputs();
        let f_full = norm(cmd.force_n);
        assert!(f_full > 0.5);
        let x_r = joy.expect("setpoint").x_r_m;
        // the device stops reporting: one period past the limit its last
        // sample is stale
        let t1 = t + DEVICE_MAX_AGE_NS + P_NS;
        w.vehicle(t1, x);
        w.setpoint(t1, X0, Mode::Normal);
        w.supervisor(t1, Mode::Normal);
        let r = sh.cycle(t1);
        assert_eq!(r.fault_bits & fault::DEVICE_STALE, fault::DEVICE_STALE);
        let (cmd, joy, _) = w.outputs();
        assert_eq!(cmd.force_n, [0.0; 3]);
        let joy = joy.expect("setpoint published with device_ok = 0");
        assert_eq!(joy.device_ok, 0);
        assert_eq!(joy.x_r_m, x_r, "x_r held");
        assert_eq!(joy.xd_r_mps, [0.0; 3]);
        // NaN from the device: the same, never a NaN force
        let t2 = t1 + P_NS;
        w.all_fresh(t2, [f64::NAN, 0.0, 0.0], x, X0);
        assert_eq!(
            sh.cycle(t2).fault_bits & fault::INPUT_IMPLAUSIBLE,
            fault::INPUT_IMPLAUSIBLE
        );
        let (cmd, joy, _) = w.outputs();
        assert_eq!(cmd.force_n, [0.0; 3]);
        assert_eq!(joy.expect("setpoint").device_ok, 0);
        // back after a short gap: the force resumes at once (the gravity
        // compensation must not drop out at every late sample)
        let t3 = t2 + P_NS;
        w.all_fresh(t3, q, x, X0);
        sh.cycle(t3);
        let (cmd, joy, _) = w.outputs();
        assert_eq!(joy.expect("setpoint").device_ok, 1);
        assert!(
            (norm(cmd.force_n) - f_full).abs() < 0.1 * f_full,
            "{:?}",
            cmd.force_n
        );
        // gone for 250 ms (> 200 ms): the force ramps in from zero again
        let mut tk = t3;
        for k in 1..=250u64 {
            tk = t3 + DEVICE_MAX_AGE_NS + k * P_NS;
            w.vehicle(tk, x);
            w.setpoint(tk, X0, Mode::Normal);
            w.supervisor(tk, Mode::Normal);
            sh.cycle(tk);
            assert_eq!(w.outputs().0.force_n, [0.0; 3]);
        }
        let t4 = tk + P_NS;
        w.all_fresh(t4, q, x, X0);
        sh.cycle(t4);
        let (cmd, joy, _) = w.outputs();
        assert_eq!(joy.expect("setpoint").device_ok, 1);
        assert!(
            norm(cmd.force_n) < 0.05,
            "no ramp after a long gap: {:?}",
            cmd.force_n
        );
    }

    #[test]
    fn stale_feedback_fades_f_err_out() {
        let (_g, mut sh, mut w, _n) = setup("feedback");
        let q = [0.0; 3];
        let x = [X0[0] - 0.4, X0[1], X0[2]];
        let t = run_fresh(&mut sh, &mut w, now_ns(), 1_200, q, x);
        let (_, _, st) = w.outputs();
        let f0 = norm(st.f_err_n);
        assert!(f0 > 1.0);
        // x_d and x stop arriving (older than FEEDBACK_MAX_AGE_NS); the
        // device keeps going
        let mut f_last = f0;
        let mut tk = t;
        for k in 1..=2_000u64 {
            tk = t + FEEDBACK_MAX_AGE_NS + 10_000_000 + k * P_NS;
            w.device(tk, q);
            let r = sh.cycle(tk);
            assert_ne!(
                r.fault_bits & (fault::TRAJECTORY_STALE | fault::VEHICLE_STALE),
                0
            );
            let (_, joy, st) = w.outputs();
            assert_eq!(st.feedback_ok, 0);
            assert_eq!(
                joy.expect("setpoint").device_ok,
                1,
                "the operator still flies"
            );
            let f = norm(st.f_err_n);
            assert!(f <= f_last + 1e-12, "F_err grew while fading");
            f_last = f;
        }
        assert!(f_last < 1e-9, "F_err not faded out after 2 s: {f_last}");
        let _ = tk;
    }

    #[test]
    fn walls_from_a_fresh_map_and_none_from_a_stale_one() {
        let (_g, mut sh, mut w, _n) = setup("map");
        let t0 = now_ns();
        w.wall(t0, 1.2);
        w.all_fresh(t0, [0.0; 3], X0, X0);
        assert_eq!(sh.cycle(t0).fault_bits, 0);
        let (_, _, st) = w.outputs();
        assert!(st.n_segments > 0, "no wall rendered");
        // the map is now older than its limit: nothing rendered
        let t1 = t0 + OBSTACLE_MAP_MAX_AGE_NS + 5_000_000;
        w.all_fresh(t1, [0.0; 3], X0, X0);
        assert_eq!(sh.cycle(t1).fault_bits, fault::LASER_STALE);
        let (_, _, st) = w.outputs();
        assert_eq!(st.n_segments, 0, "an old map is still rendered");
        // an implausible map (more points than beams)
        let t2 = t1 + P_NS;
        let mut m = Box::new(ObstacleMap {
            t_ns: t2,
            n: MAX_BEAMS as u32 + 7,
            ..ObstacleMap::zeroed()
        });
        w.map.publish_stamped(&mut m).expect("pub");
        w.all_fresh(t2, [0.0; 3], X0, X0);
        assert_eq!(sh.cycle(t2).fault_bits, fault::INPUT_IMPLAUSIBLE);
        assert_eq!(w.outputs().2.n_segments, 0);
    }

    #[test]
    fn leaving_safe_hover_reanchors_x_r_on_x_d() {
        let (_g, mut sh, mut w, _n) = setup("reanchor");
        let q = [0.01, 0.005, 0.0];
        let t = run_fresh(&mut sh, &mut w, now_ns(), 10, q, X0);
        // the trajectory's own brief fallback (its setpoint mode flips while
        // the supervisor stays Normal) does NOT re-anchor
        let (_, joy, _) = w.outputs();
        let x_r0 = joy.expect("setpoint").x_r_m;
        let far = [X0[0] + 0.3, X0[1], X0[2]];
        for (k, m) in [Mode::SafeHover, Mode::Normal].into_iter().enumerate() {
            let tk = t + (k as u64 + 1) * P_NS;
            w.device(tk, q);
            w.vehicle(tk, far);
            w.setpoint(tk, far, m);
            w.supervisor(tk, Mode::Normal);
            sh.cycle(tk);
        }
        let (_, joy, _) = w.outputs();
        assert_eq!(
            joy.expect("setpoint").x_r_m,
            x_r0,
            "re-anchored on a trajectory glitch"
        );
        let t = t + 2 * P_NS;
        // safe hover: the vehicle was held and pushed 0.7 m east meanwhile
        let x_d = [X0[0], X0[1] + 0.7, X0[2]];
        let t1 = t + P_NS;
        w.device(t1, q);
        w.vehicle(t1, x_d);
        w.setpoint(t1, x_d, Mode::SafeHover);
        w.supervisor(t1, Mode::SafeHover);
        sh.cycle(t1);
        let (_, joy, _) = w.outputs();
        let before = joy.expect("setpoint").x_r_m;
        assert!(
            (before[1] - x_d[1]).abs() > 0.5,
            "x_r would jump: {before:?}"
        );
        // back to normal: x_r = x_d for the current handle, no jump
        let t2 = t1 + P_NS;
        w.device(t2, q);
        w.vehicle(t2, x_d);
        w.setpoint(t2, x_d, Mode::SafeHover); // the trajectory still in hover
        w.supervisor(t2, Mode::Normal);
        sh.cycle(t2);
        let (_, joy, _) = w.outputs();
        let after = joy.expect("setpoint").x_r_m;
        for i in 0..3 {
            assert!(
                (after[i] - x_d[i]).abs() < 1e-9,
                "x_r {after:?} vs x_d {x_d:?}"
            );
        }
    }

    #[test]
    fn ten_thousand_cycles_allocate_nothing_on_the_heap() {
        let (_g, mut sh, mut w, _n) = setup("alloc");
        let t0 = now_ns();
        w.wall(t0, 1.2);
        let t0 = run_fresh(&mut sh, &mut w, t0, 50, [0.0; 3], X0);
        let before = sh.published();
        let mut n = 0;
        let mut faults = 0;
        for k in 1..=10_000u64 {
            let t = t0 + k * P_NS;
            match k % 50 {
                0 => w.wall(t, 1.2 + (k % 7) as f32 * 0.01), // a new map (40 Hz-ish)
                1..=30 => w.all_fresh(t, [0.005, 0.0, 0.0], X0, X0),
                31 => w.all_fresh(t, [f64::NAN, 0.0, 0.0], X0, X0),
                32..=40 => {} // device stale after 5 ms
                41 => {
                    w.all_fresh(t, [0.0; 3], X0, X0);
                    w.supervisor(t, Mode::SafeHover);
                }
                _ => w.all_fresh(t, [0.0; 3], X0, X0),
            }
            n += count_allocations(|| {
                if sh.cycle(t).fault_bits != 0 {
                    faults += 1;
                }
            });
            let _ = w.cmd.poll();
            let _ = w.joy.poll();
            let _ = w.state.poll();
        }
        let published = sh.published() - before;
        assert_eq!(published, 30_000, "3 samples per cycle");
        assert!(faults > 1_000, "faulty cycles {faults}");
        assert_eq!(n, 0, "{n} heap allocations ({published} samples published)");
    }
}
