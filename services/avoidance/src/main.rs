//! `haptop-avoidance`: laser obstacle avoidance (§4.2, (7)(8)(23), §4.3) as
//! its own process.
//!
//! Every 10 ms (100 Hz, `ipc_types::SERVICES`), and at once when the laser
//! driver signals a new scan (`ipc_types::LASER_SCAN_READY`, an extra
//! event cycle between deadlines, so the scan → attitude-target latency
//! does not wait for the grid: docs/latency.md), the shell polls its four
//! subscriptions, hands their newest samples with their ages to the
//! service's step ([`avoidance::AvoidanceState::step`]) and publishes what
//! the step built: the `ObstacleVelocity` of every cycle and the
//! `ObstacleMap` of each projected scan. Every decision (freshness,
//! plausibility, the failure table's rules, what is published when) is the
//! step's; its doc lists them. The step's fault bits go to the health
//! sample.

use avoidance::{AvoidParams, AvoidanceInputs, AvoidanceState};
use haptop_runtime::ipc::step_clock_ns;
use haptop_runtime::{CycleResult, IpcNode, Pub, ServiceShell, Sub, WakeListener};
use ipc_types::{
    JoystickSetpoint, LaserScan, ObstacleMap, ObstacleVelocity, TrajectorySetpoint, VehicleState,
    DEFAULT_VEHICLE_PREFIX, LASER_SCAN_READY,
};
use std::process::ExitCode;

/// The avoidance process's ports and state: the per-cycle body of `main`.
pub struct AvoidanceShell {
    scan: Sub<LaserScan>,
    /// Woken by the laser driver right after each scan
    /// (`ipc_types::LASER_SCAN_READY`): the scan is projected and v_ob
    /// published at once, not at the next 10 ms deadline. `None` when the
    /// event could not be joined (warned once): avoidance then flies on at
    /// its deadlines only, as a flight service must not refuse to fly over
    /// a latency optimisation.
    scan_ready: Option<WakeListener>,
    vehicle: Sub<VehicleState>,
    setpoint: Sub<TrajectorySetpoint>,
    joystick: Sub<JoystickSetpoint>,
    vel_pub: Pub<ObstacleVelocity>,
    map_pub: Pub<ObstacleMap>,
    state: Box<AvoidanceState>,
    /// The map being published (the step's, stamped by the publisher).
    map: Box<ObstacleMap>,
    vel: ObstacleVelocity,
}

impl AvoidanceShell {
    /// Opens the ports; validates the parameters; preallocates the step's
    /// state and the map to publish (about 100 kB, boxed: the features with
    /// their cached beam directions, the blind memory, the maps).
    pub fn new(node: &IpcNode, p: AvoidParams) -> Result<Self, String> {
        p.validate()?;
        let e = |e: haptop_runtime::Error| e.to_string();
        Ok(Self {
            scan: Sub::new(node).map_err(e)?,
            scan_ready: WakeListener::or_warn(node, &LASER_SCAN_READY, "avoidance"),
            vehicle: Sub::new(node).map_err(e)?,
            setpoint: Sub::new(node).map_err(e)?,
            joystick: Sub::new(node).map_err(e)?,
            vel_pub: Pub::new(node).map_err(e)?,
            map_pub: Pub::new(node).map_err(e)?,
            state: Box::new(AvoidanceState::new(p)),
            map: Box::new(ObstacleMap::zeroed()),
            vel: ObstacleVelocity::zeroed(),
        })
    }

    /// The last ObstacleVelocity published.
    pub fn last_velocity(&self) -> &ObstacleVelocity {
        &self.vel
    }

    /// Samples published (ObstacleVelocity, ObstacleMap).
    pub fn published(&self) -> (u64, u64) {
        (self.vel_pub.sent(), self.map_pub.sent())
    }
}

impl ServiceShell for AvoidanceShell {
    /// Polls, runs the step on the newest samples aged at the cycle's due
    /// time ([`step_clock_ns`]) and publishes what it built. No allocation
    /// of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let _ = self.scan.poll();
        let _ = self.vehicle.poll();
        let _ = self.setpoint.poll();
        let _ = self.joystick.poll();
        let inputs = AvoidanceInputs {
            scan: self.scan.aged(now_ns),
            vehicle: self.vehicle.aged(now_ns),
            setpoint: self.setpoint.aged(now_ns),
            joystick: self.joystick.aged(now_ns),
        };
        let out = self.state.step(&inputs, step_clock_ns(now_ns));
        if let Some(m) = out.map {
            *self.map = *m;
            let _ = self.map_pub.publish(&mut self.map);
        }
        self.vel = out.vel;
        let faults = out.faults;
        let _ = self.vel_pub.publish(&mut self.vel);
        CycleResult::faults(faults)
    }

    fn wake_fd(&self) -> Option<i32> {
        self.scan_ready.as_ref().map(WakeListener::fd)
    }

    fn drain_wake(&mut self) -> u64 {
        self.scan_ready.as_mut().map_or(0, WakeListener::drain)
    }
}

fn main() -> ExitCode {
    let schema = haptop_config_schema::Schema::single(
        AvoidParams::SECTION,
        AvoidParams::PARAMS,
        AvoidParams::validate,
    );
    haptop_runtime::service_main(
        "avoidance",
        DEFAULT_VEHICLE_PREFIX,
        &schema,
        AvoidParams::default(),
        AvoidanceShell::new,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use avoidance::MAX_BEAMS;
    use haptop_core::alloc_count::{count_allocations, CountingAllocator};
    use haptop_runtime::{now_ns, open_node, remove_all_resources};
    use ipc_types::fault;

    #[global_allocator]
    static ALLOC: CountingAllocator = CountingAllocator;

    const P_NS: u64 = 10_000_000;
    const X0: [f64; 3] = [0.0, 0.0, -1.0];
    /// A wall this far ahead (north) of the vehicle \[m\].
    const WALL_M: f64 = 1.2;

    struct DomainGuard(String);
    impl Drop for DomainGuard {
        fn drop(&mut self) {
            let _ = remove_all_resources(&self.0);
        }
    }

    struct World {
        scan: Pub<LaserScan>,
        veh: Pub<VehicleState>,
        sp: Pub<TrajectorySetpoint>,
        joy: Pub<JoystickSetpoint>,
        vel: Sub<ObstacleVelocity>,
        map: Sub<ObstacleMap>,
        /// The inputs as a second subscriber sees them (for the reference
        /// step).
        scan_sub: Sub<LaserScan>,
        veh_sub: Sub<VehicleState>,
        sp_sub: Sub<TrajectorySetpoint>,
        joy_sub: Sub<JoystickSetpoint>,
        _node: IpcNode,
    }

    /// A UTM-30LN scan of a wall `WALL_M` ahead of a level vehicle at yaw 0:
    /// beams within ±60° of forward hit it, the others see nothing.
    fn wall_scan(t_ns: u64) -> Box<LaserScan> {
        let mut s = Box::new(LaserScan {
            t_ns,
            n_ranges: MAX_BEAMS as u32,
            angle_min_rad: -135f64.to_radians(),
            angle_increment_rad: 0.25f64.to_radians(),
            ..LaserScan::zeroed()
        });
        for i in 0..MAX_BEAMS {
            let a = s.angle_min_rad + i as f64 * s.angle_increment_rad;
            s.ranges_mm[i] = if a.abs() < 60f64.to_radians() {
                (WALL_M / a.cos() * 1000.0).round() as u32
            } else {
                0 // no return (an error code)
            };
        }
        s
    }

    impl World {
        fn new(prefix: &str) -> Self {
            let node = open_node("world", prefix).expect("node");
            World {
                scan: Pub::new(&node).expect("pub"),
                veh: Pub::new(&node).expect("pub"),
                sp: Pub::new(&node).expect("pub"),
                joy: Pub::new(&node).expect("pub"),
                vel: Sub::new(&node).expect("sub"),
                map: Sub::new(&node).expect("sub"),
                scan_sub: Sub::new(&node).expect("sub"),
                veh_sub: Sub::new(&node).expect("sub"),
                sp_sub: Sub::new(&node).expect("sub"),
                joy_sub: Sub::new(&node).expect("sub"),
                _node: node,
            }
        }
        fn vehicle(&mut self, t: u64, x: [f64; 3], yaw: f64) {
            let mut v = VehicleState {
                t_ns: t,
                x_m: x,
                q_wxyz: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
                ..VehicleState::zeroed()
            };
            self.veh.publish_stamped(&mut v).expect("pub");
        }
        fn setpoint(&mut self, t: u64, x_d: [f64; 3], xr_hat: [f64; 3]) {
            let mut s = TrajectorySetpoint {
                t_ns: t,
                x_d_m: x_d,
                xr_hat_m: xr_hat,
                ..TrajectorySetpoint::zeroed()
            };
            self.sp.publish_stamped(&mut s).expect("pub");
        }
        fn joystick(&mut self, t: u64, x_r: [f64; 3]) {
            let mut j = JoystickSetpoint {
                t_ns: t,
                x_r_m: x_r,
                device_ok: 1,
                ..JoystickSetpoint::zeroed()
            };
            self.joy.publish_stamped(&mut j).expect("pub");
        }
        fn all_fresh(&mut self, t: u64) {
            self.vehicle(t, X0, 0.0);
            self.setpoint(t, X0, X0);
            self.joystick(t, X0);
        }
        fn poll_inputs(&mut self) {
            let _ = self.scan_sub.poll();
            let _ = self.veh_sub.poll();
            let _ = self.sp_sub.poll();
            let _ = self.joy_sub.poll();
        }
        fn out(&mut self) -> ObstacleVelocity {
            assert!(self.vel.poll().expect("poll"), "no ObstacleVelocity");
            *self.vel.latest().expect("vel")
        }
    }

    fn setup(test: &str) -> (DomainGuard, AvoidanceShell, World, IpcNode) {
        let prefix = format!("havd_{}_{}_", std::process::id(), test);
        let guard = DomainGuard(prefix.clone());
        let world = World::new(&prefix);
        let node = open_node("avoidance", &prefix).expect("node");
        let shell = AvoidanceShell::new(&node, AvoidParams::default()).expect("shell");
        (guard, shell, world, node)
    }

    /// The step of a fresh state on the same samples at the same clock:
    /// what the shell must have published.
    fn expected(
        st: &mut AvoidanceState,
        w: &World,
        now: u64,
    ) -> (ObstacleVelocity, Option<ObstacleMap>, u32) {
        let inputs = AvoidanceInputs {
            scan: w.scan_sub.aged(now),
            vehicle: w.veh_sub.aged(now),
            setpoint: w.sp_sub.aged(now),
            joystick: w.joy_sub.aged(now),
        };
        let out = st.step(&inputs, now);
        (out.vel, out.map.copied(), out.faults)
    }

    /// Equal but for the publisher's `t_ns` and `seq`.
    fn same_vel(a: &ObstacleVelocity, b: &ObstacleVelocity) -> bool {
        let (mut a, mut b) = (*a, *b);
        (a.t_ns, a.seq, b.t_ns, b.seq) = (0, 0, 0, 0);
        // NaN (no yaw demand) compares by bits
        a.yaw_target_rad.to_bits() == b.yaw_target_rad.to_bits() && {
            a.yaw_target_rad = 0.0;
            b.yaw_target_rad = 0.0;
            a == b
        }
    }

    #[test]
    fn the_shell_publishes_exactly_what_the_step_builds() {
        let (_g, mut sh, mut w, _n) = setup("wall");
        let mut reference = AvoidanceState::new(AvoidParams::default());
        let t = now_ns();
        w.all_fresh(t);
        w.scan
            .publish_stamped(&mut wall_scan(t - 5_000_000))
            .expect("pub");
        w.poll_inputs();
        assert_eq!(sh.cycle(t).fault_bits, 0);
        let (vel, map, faults) = expected(&mut reference, &w, t);
        assert_eq!(faults, 0);
        let o = w.out();
        assert!(same_vel(&o, &vel), "{o:?} vs {vel:?}");
        assert_eq!(o.laser_ok, 1);
        assert!(o.v_ob_mps[0] < -0.1, "the wall is north: {:?}", o.v_ob_mps);
        // the map: the step's, features on the wall line x = 1.2 m
        assert!(w.map.poll().expect("poll"));
        let m = *w.map.latest().expect("map");
        let want = map.expect("the step projected the scan");
        assert_eq!(
            (m.scan_t_ns, m.n, m.n_valid),
            (want.scan_t_ns, want.n, want.n_valid)
        );
        assert_eq!(
            m.xy_m.map(|p| p.map(f32::to_bits)),
            want.xy_m.map(|p| p.map(f32::to_bits))
        );
        assert_eq!(m.n as usize, MAX_BEAMS);
        assert!(m.n_valid > 400, "{}", m.n_valid);
        for xy in m.xy_m[..m.n as usize].iter().filter(|p| p[0].is_finite()) {
            assert!((xy[0] as f64 - WALL_M).abs() < 0.002, "{xy:?}");
        }
        // the same scan is projected once: no second map
        let t2 = t + P_NS;
        w.all_fresh(t2);
        w.poll_inputs();
        sh.cycle(t2);
        let (vel, map, _) = expected(&mut reference, &w, t2);
        assert!(map.is_none());
        assert!(!w.map.poll().expect("poll"));
        assert!(same_vel(&w.out(), &vel));
    }

    #[test]
    fn the_step_sees_the_ages_of_the_samples_the_shell_holds() {
        let (_g, mut sh, mut w, _n) = setup("ages");
        let t = now_ns();
        w.all_fresh(t);
        w.scan.publish_stamped(&mut wall_scan(t)).expect("pub");
        assert_eq!(sh.cycle(t).fault_bits, 0);
        assert_eq!(w.out().laser_ok, 1);
        // 80 ms later, no new scan (limit 75 ms), a 30 ms old pose (20 ms)
        let t2 = t + 80_000_000;
        w.vehicle(t2 - 30_000_000, X0, 0.0);
        w.setpoint(t2, X0, X0);
        w.joystick(t2, X0);
        assert_eq!(
            sh.cycle(t2).fault_bits,
            fault::LASER_STALE | fault::VEHICLE_STALE
        );
        let o = w.out();
        assert_eq!((o.laser_ok, o.v_ob_mps), (0, [0.0; 3]));
        // the laser comes back
        let t3 = t2 + P_NS;
        w.all_fresh(t3);
        w.scan.publish_stamped(&mut wall_scan(t3)).expect("pub");
        assert_eq!(sh.cycle(t3).fault_bits, 0);
        assert_eq!(w.out().laser_ok, 1);
        assert!(w.map.poll().expect("poll"));
    }

    #[test]
    fn wakes_on_the_scan_event_and_flies_on_without_it() {
        let (_g, sh, _w, node) = setup("wake");
        assert!(sh.wake_fd().is_some(), "joined the scan-ready event");
        // every other listener slot taken: a second shell cannot join the
        // event, and still starts (deadline-driven only)
        let slots = LASER_SCAN_READY.max_listeners - 1;
        let _taken: Vec<_> = (0..slots)
            .map(|_| WakeListener::new(&node, &LASER_SCAN_READY).expect("slot"))
            .collect();
        let mut late = AvoidanceShell::new(&node, AvoidParams::default()).expect("shell");
        assert_eq!(late.wake_fd(), None);
        assert_eq!(late.drain_wake(), 0);
    }

    #[test]
    fn ten_thousand_cycles_allocate_nothing_on_the_heap() {
        let (_g, mut sh, mut w, node) = setup("alloc");
        // the driver's scan-ready event, drained as the woken loop does
        let mut ready = haptop_runtime::WakeNotifier::new(&node, &LASER_SCAN_READY).expect("ev");
        let t0 = now_ns();
        let mut scan = wall_scan(t0);
        for k in 0..10u64 {
            let t = t0 + k * P_NS;
            w.all_fresh(t);
            scan.t_ns = t;
            w.scan.publish_stamped(&mut scan).expect("pub");
            sh.cycle(t);
            let _ = w.vel.poll();
            let _ = w.map.poll();
        }
        let before = sh.published();
        let mut n = 0;
        let mut faults = 0;
        let mut woken = 0;
        for k in 10..10_010u64 {
            let t = t0 + k * P_NS;
            match k % 8 {
                // a scan every 40 ms, inputs fresh
                0 | 4 => {
                    w.all_fresh(t);
                    scan.t_ns = t;
                    scan.n_ranges = MAX_BEAMS as u32;
                    w.scan.publish_stamped(&mut scan).expect("pub");
                    ready.notify();
                }
                1 | 2 | 5 => w.all_fresh(t),
                3 => {
                    // a corrupt scan
                    w.all_fresh(t);
                    scan.t_ns = t;
                    scan.n_ranges = 0;
                    w.scan.publish_stamped(&mut scan).expect("pub");
                }
                6 => w.vehicle(t, [f64::NAN, 0.0, -1.0], 0.0),
                _ => {} // everything ages
            }
            n += count_allocations(|| {
                woken += sh.drain_wake();
                if sh.cycle(t).fault_bits != 0 {
                    faults += 1;
                }
            });
            let _ = w.vel.poll();
            let _ = w.map.poll();
        }
        let after = sh.published();
        let published = (after.0 - before.0) + (after.1 - before.1);
        assert_eq!(after.0 - before.0, 10_000);
        assert!(after.1 - before.1 >= 2_000, "maps {}", after.1 - before.1);
        assert!(faults >= 3_000, "faulty cycles {faults}");
        assert_eq!(woken, 2_500, "one wake-up per good scan");
        assert_eq!(n, 0, "{n} heap allocations ({published} samples published)");
    }
}
