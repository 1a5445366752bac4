//! `haptop-haptic`: the ground station's 1 kHz haptic loop as its own process.
//!
//! Every 1 ms (`ipc_types::SERVICES`): polls the haptic device (q_m, q̇_m of
//! (1)), the vehicle feedback (x from `VehicleState`, x_d from
//! `TrajectorySetpoint`), the obstacle map (§4.2 features) and the flight
//! mode; hands the newest sample of each, with its age at the cycle's due
//! time, to [`haptic::HapticCycle::step`] — every decision of the process:
//! freshness and plausibility, the failure table's fallbacks, the
//! (re-)anchoring of (3), the fault bits, and the loop itself: mapping (3),
//! walls through (10), god-object F_ob (11), F_err (12), membrane, F_e (13),
//! F_m (14) — and publishes what it returns: the device force
//! (`DeviceCommand`), the operator's reference (`JoystickSetpoint`: x_r,
//! ẋ_r, once anchored) and the loop's state (`HapticState`).
//!
//! Start: waits up to [`VEHICLE_WAIT_MS`] for the vehicle's position (a live
//! publisher's history) and hands it to [`haptic::HapticCycle::restore`].

use haptic::{HapticCycle, HapticInputs, HapticOutput, HapticParams};
use haptop_runtime::{ipc::step_clock_ns, now_ns, CycleResult, IpcNode, Pub, ServiceShell, Sub};
use ipc_types::{
    DeviceCommand, DeviceState, HapticState, JoystickSetpoint, ObstacleMap, SupervisorState,
    TrajectorySetpoint, VehicleState, DEFAULT_GROUND_PREFIX,
};
use std::process::ExitCode;

/// Setup: how long to wait for the first vehicle state \[ms\].
pub const VEHICLE_WAIT_MS: u64 = 2_000;

/// The haptic process's ports and its step: the per-cycle body of `main`.
pub struct HapticShell {
    device: Sub<DeviceState>,
    setpoint: Sub<TrajectorySetpoint>,
    vehicle: Sub<VehicleState>,
    map: Sub<ObstacleMap>,
    supervisor: Sub<SupervisorState>,
    cmd_pub: Pub<DeviceCommand>,
    joy_pub: Pub<JoystickSetpoint>,
    state_pub: Pub<HapticState>,
    step: HapticCycle,
}

impl HapticShell {
    /// Opens the ports, waits up to `vehicle_wait_ms` for the vehicle's
    /// position and builds the step around it (allocates its buffers).
    pub fn new(node: &IpcNode, p: HapticParams, vehicle_wait_ms: u64) -> Result<Self, String> {
        p.validate()?;
        let e = |e: haptop_runtime::Error| e.to_string();
        let mut vehicle = Sub::<VehicleState>::new(node).map_err(e)?;
        if vehicle_wait_ms > 0 {
            vehicle.wait_for_sample(vehicle_wait_ms);
        }
        let step = HapticCycle::restore(p, vehicle.aged(now_ns()));
        Ok(Self {
            device: Sub::new(node).map_err(e)?,
            setpoint: Sub::new(node).map_err(e)?,
            vehicle,
            map: Sub::new(node).map_err(e)?,
            supervisor: Sub::new(node).map_err(e)?,
            cmd_pub: Pub::new(node).map_err(e)?,
            joy_pub: Pub::new(node).map_err(e)?,
            state_pub: Pub::new(node).map_err(e)?,
            step,
        })
    }

    /// The last loop output.
    pub fn last_output(&self) -> &HapticOutput {
        self.step.last_output()
    }

    /// Whether the mapping is anchored (a JoystickSetpoint is published).
    pub fn anchored(&self) -> bool {
        self.step.anchored()
    }

    /// Samples published (DeviceCommand, JoystickSetpoint, HapticState).
    pub fn published(&self) -> u64 {
        self.cmd_pub.sent() + self.joy_pub.sent() + self.state_pub.sent()
    }
}

impl ServiceShell for HapticShell {
    /// Polls, steps [`HapticCycle::step`] at the cycle's due time, publishes.
    /// No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let _ = self.device.poll();
        let _ = self.setpoint.poll();
        let _ = self.vehicle.poll();
        let _ = self.map.poll();
        let _ = self.supervisor.poll();
        let inp = HapticInputs {
            device: self.device.aged(now_ns),
            setpoint: self.setpoint.aged(now_ns),
            vehicle: self.vehicle.aged(now_ns),
            map: self.map.aged(now_ns),
            supervisor: self.supervisor.aged(now_ns),
        };
        let mut out = self.step.step(&inp, step_clock_ns(now_ns));
        let _ = self.cmd_pub.publish(&mut out.command);
        if let Some(joy) = out.joystick.as_mut() {
            let _ = self.joy_pub.publish(joy);
        }
        let _ = self.state_pub.publish(&mut out.state);
        CycleResult::faults(out.faults)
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
    //! The IPC plumbing: samples reach the step, what it returns is
    //! published. The policy itself is tested on the library's step
    //! (`tests/cycle.rs`).
    use super::*;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};
    use haptop_runtime::{open_node, remove_all_resources};
    use ipc_types::{fault, Aged, Mode};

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

    /// The other side of every port, keeping a copy of each sample it
    /// published (as stamped) for a twin step fed without IPC.
    struct World {
        dev: Pub<DeviceState>,
        veh: Pub<VehicleState>,
        sp: Pub<TrajectorySetpoint>,
        map: Pub<ObstacleMap>,
        sup: Pub<SupervisorState>,
        cmd: Sub<DeviceCommand>,
        joy: Sub<JoystickSetpoint>,
        state: Sub<HapticState>,
        last_dev: Option<DeviceState>,
        last_veh: Option<VehicleState>,
        last_sp: Option<TrajectorySetpoint>,
        last_map: Option<Box<ObstacleMap>>,
        last_sup: Option<SupervisorState>,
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
                last_dev: None,
                last_veh: None,
                last_sp: None,
                last_map: None,
                last_sup: None,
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
            self.last_dev = Some(d);
        }
        fn vehicle(&mut self, t: u64, x: [f64; 3]) {
            let mut v = VehicleState {
                t_ns: t,
                x_m: x,
                q_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..VehicleState::zeroed()
            };
            self.veh.publish_stamped(&mut v).expect("pub");
            self.last_veh = Some(v);
        }
        fn setpoint(&mut self, t: u64, x_d: [f64; 3], mode: Mode) {
            let mut s = TrajectorySetpoint {
                t_ns: t,
                x_d_m: x_d,
                mode: mode as u8,
                ..TrajectorySetpoint::zeroed()
            };
            self.sp.publish_stamped(&mut s).expect("pub");
            self.last_sp = Some(s);
        }
        fn supervisor(&mut self, t: u64, m: Mode) {
            let mut s = SupervisorState {
                t_ns: t,
                mode: m as u8,
                ..SupervisorState::zeroed()
            };
            self.sup.publish_stamped(&mut s).expect("pub");
            self.last_sup = Some(s);
        }
        /// A straight wall along y at x = `x_m` \[m\].
        fn wall(&mut self, t: u64, x_m: f32) {
            let mut m = self.last_map.take().unwrap_or_else(|| {
                Box::new(ObstacleMap {
                    n: 201,
                    n_valid: 201,
                    ..ObstacleMap::zeroed()
                })
            });
            m.t_ns = t;
            for i in 0..201 {
                m.xy_m[i] = [x_m, (i as f32 - 100.0) * 0.01];
            }
            self.map.publish_stamped(&mut m).expect("pub");
            self.last_map = Some(m);
        }
        fn all_fresh(&mut self, t: u64, q: [f64; 3], x: [f64; 3], x_d: [f64; 3]) {
            self.device(t, q);
            self.vehicle(t, x);
            self.setpoint(t, x_d, Mode::Normal);
            self.supervisor(t, Mode::Normal);
        }
        /// What the shell's subscribers hold, as the step's inputs at `now`.
        fn inputs(&self, now: u64) -> HapticInputs<'_> {
            HapticInputs {
                device: Aged::at(self.last_dev.as_ref(), now),
                setpoint: Aged::at(self.last_sp.as_ref(), now),
                vehicle: Aged::at(self.last_veh.as_ref(), now),
                map: Aged::at(self.last_map.as_deref(), now),
                supervisor: Aged::at(self.last_sup.as_ref(), now),
            }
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
        assert_eq!(sh.step.haptic_loop().mapping().x_c(), [3.0, -2.0, -1.0]);
    }

    #[test]
    fn invalid_parameters_are_refused_at_start() {
        let prefix = format!("hhap_{}_badp_", std::process::id());
        let _g = DomainGuard(prefix.clone());
        let node = open_node("haptic", &prefix).expect("node");
        let p = HapticParams {
            r_star_m: f64::NAN,
            ..HapticParams::default()
        };
        assert!(HapticShell::new(&node, p, 0).is_err());
    }

    /// Strips the publisher's stamps.
    fn unstamped<T: ipc_types::Stamped>(mut s: T) -> T {
        s.stamp(0, 0);
        s
    }

    #[test]
    fn publishes_exactly_what_the_step_returns_for_the_polled_samples() {
        let (_g, mut sh, mut w, _n) = setup("twin");
        // the same step, fed the same samples without IPC
        let mut twin = HapticCycle::unanchored(HapticParams::default());
        let q = [0.01, 0.0, 0.0];
        let x = [X0[0] - 0.4, X0[1], X0[2]];
        let t0 = now_ns();
        let (mut n_joy, mut n_faulty, mut max_seg) = (0, 0, 0);
        let mut seq = (0, 0, 0);
        for k in 0..1_500u64 {
            let t = t0 + k * P_NS;
            match k {
                // a device but no feedback: not anchored, no setpoint
                0..=9 => w.device(t, [0.0; 3]),
                // the device stops for 30 ms (stale after 20 ms)
                700..=729 => {
                    w.vehicle(t, x);
                    w.setpoint(t, X0, Mode::Normal);
                }
                // a wall, refreshed every 25 ms
                _ if k % 25 == 0 => {
                    w.wall(t, 1.2);
                    w.all_fresh(t, q, x, X0);
                }
                // a safe hover and the recovery from it (re-anchoring)
                900..=919 => {
                    w.all_fresh(t, q, x, X0);
                    w.supervisor(t, Mode::SafeHover);
                }
                _ => w.all_fresh(t, q, x, X0),
            }
            let r = sh.cycle(t);
            let want = twin.step(&w.inputs(t), t);
            assert_eq!(r.fault_bits, want.faults, "cycle {k}");
            let (cmd, joy, st) = w.outputs();
            assert_eq!(unstamped(cmd), want.command, "cycle {k}");
            assert_eq!(joy.map(unstamped), want.joystick, "cycle {k}");
            assert_eq!(unstamped(st), want.state, "cycle {k}");
            // stamped by the shell's publishers, +1 per sample
            assert!(cmd.seq == seq.0 + 1 && st.seq == seq.1 + 1, "cycle {k}");
            assert!(cmd.t_ns > 0 && st.t_ns > 0);
            (seq.0, seq.1) = (cmd.seq, st.seq);
            if let Some(j) = joy {
                assert_eq!(j.seq, seq.2 + 1);
                seq.2 = j.seq;
                n_joy += 1;
            }
            n_faulty += (want.faults != 0) as u32;
            max_seg = max_seg.max(st.n_segments);
        }
        // the run went through every path
        assert_eq!(n_joy, 1_490, "a setpoint each cycle once anchored");
        assert!(n_faulty >= 30, "faulty cycles {n_faulty}");
        assert!(max_seg > 0, "no wall rendered");
        assert!(sh.anchored());
        assert_eq!(sh.last_output(), twin.last_output());
        let f = sh.last_output().force_n;
        assert!(f.iter().any(|c| c.abs() > 0.1), "no force: {f:?}");
    }

    #[test]
    fn ages_are_judged_at_the_cycle_s_clock() {
        // samples stamped at the cycle's time are fresh; a second later every
        // one of them is stale: the shell's `now` reaches the step as the
        // ages' clock
        let (_g, mut sh, mut w, _n) = setup("clock");
        let t = now_ns();
        w.all_fresh(t, [0.0; 3], X0, X0);
        w.wall(t, 1.2);
        assert_eq!(sh.cycle(t).fault_bits, 0);
        let stale = fault::DEVICE_STALE
            | fault::VEHICLE_STALE
            | fault::TRAJECTORY_STALE
            | fault::LASER_STALE;
        assert_eq!(sh.cycle(t + 1_000_000_000).fault_bits, stale);
    }

    #[test]
    fn ten_thousand_cycles_allocate_nothing_on_the_heap() {
        let (_g, mut sh, mut w, _n) = setup("alloc");
        let t0 = now_ns();
        w.wall(t0, 1.2);
        let mut t = t0;
        for k in 1..=50 {
            t = t0 + k * P_NS;
            w.all_fresh(t, [0.0; 3], X0, X0);
            sh.cycle(t);
        }
        let t0 = t;
        let before = sh.published();
        let mut n = 0;
        let mut faults = 0;
        for k in 1..=10_000u64 {
            let t = t0 + k * P_NS;
            let m = k % 100;
            if m % 25 == 0 {
                w.wall(t, 1.2 + (k % 7) as f32 * 0.01); // a new map, 40 Hz
            }
            match m {
                1..=30 => w.all_fresh(t, [0.005, 0.0, 0.0], X0, X0),
                31 => w.all_fresh(t, [f64::NAN, 0.0, 0.0], X0, X0),
                // nothing new: the NaN sample is implausible while fresh
                // (31..=51), then stale (52..=60)
                32..=60 => {}
                61 => {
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
        assert_eq!(faults, 3_000, "21 implausible and 9 stale cycles per 100");
        assert_eq!(n, 0, "{n} heap allocations ({published} samples published)");
    }
}
