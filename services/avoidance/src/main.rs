//! `haptop-avoidance`: laser obstacle avoidance (§4.2, (7)(8)(23), §4.3) as
//! its own process.
//!
//! Every 10 ms (100 Hz, `ipc_types::SERVICES`), and at once when the laser
//! driver signals a new scan (`ipc_types::LASER_SCAN_READY`, an extra
//! event cycle between deadlines, so the scan → attitude-target latency
//! does not wait for the grid: docs/latency.md):
//! - on each NEW laser scan: the blind-sector memory is updated with the
//!   previous scan's features, the scan is projected to the NED x-y plane
//!   with the latest vehicle pose ([`avoidance::project_scan`], §4.2) and the
//!   features are published as an `ObstacleMap` (for haptic rendering);
//! - every cycle: v_ob of eq. (7)(8) for the latest x_d
//!   ([`avoidance::v_ob_with_memory`]) and the blind-spot gate of §4.3
//!   ([`avoidance::BlindSpot::step_mode`], on the operator's displacement
//!   x_r − x̂_r), published as `ObstacleVelocity`, stamped with the
//!   `scan_t_ns` (acquisition time) of the scan its features come from
//!   (0 while `laser_ok = 0`): the first hop of the scan → attitude-target
//!   latency (docs/latency.md).
//!
//! Faults (DESIGN.md failure table, counted in the health sample):
//! - laser scan stale (> [`LASER_MAX_AGE_NS`] = 3 scan periods), corrupt
//!   header or a scan `project_scan` rejects: `laser_ok = 0`, v_ob = 0 (a
//!   corrupt scan also drops the features and the blind memory); the
//!   trajectory generator (and the supervisor) treat `laser_ok = 0` as a
//!   hold, then safe hover: no flying blind;
//! - vehicle state stale or implausible: a new scan cannot be projected:
//!   `laser_ok = 0` (the scan is kept and projected as soon as a fresh pose
//!   arrives while it is still fresh);
//! - trajectory setpoint stale: v_ob is computed around the vehicle's
//!   position instead of x_d (at start-up, before the trajectory runs);
//! - joystick setpoint or x̂_r unavailable: no blind-spot demand (no hold,
//!   no yaw target).

use avoidance::cycle::{AvoidanceState, CycleInputs};
pub use avoidance::cycle::{
    JOYSTICK_MAX_AGE_NS, LASER_MAX_AGE_NS, TRAJECTORY_MAX_AGE_NS, VEHICLE_MAX_AGE_NS,
};
use avoidance::AvoidParams;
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
    p: AvoidParams,
    state: Box<AvoidanceState>,
    map: Box<ObstacleMap>,
    vel: ObstacleVelocity,
}

impl AvoidanceShell {
    /// Opens the ports; validates the parameters; preallocates the feature
    /// buffers (about 80 kB, boxed: the features with their cached beam
    /// directions, the blind memory and the published map).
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
            p,
            state: Box::default(),
            map: Box::default(),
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

    /// Publishes the features of the scan just projected (for rendering).
    fn publish_map(&mut self) {
        let f = self.state.features();
        let m = &mut *self.map;
        m.scan_t_ns = self.state.last_scan_t_ns();
        m.n = f.n as u32;
        m.n_valid = f.n_valid as u32;
        for (dst, src) in m.xy_m.iter_mut().zip(f.xy_m.iter()) {
            *dst = [src[0] as f32, src[1] as f32];
        }
        let _ = self.map_pub.publish(m);
    }
}

impl ServiceShell for AvoidanceShell {
    /// §4.2 on each new scan, (7)(8)(23) and §4.3 every cycle, with the
    /// failure table's fallbacks (see the crate doc). No allocation of its own.
    fn cycle(&mut self, now_ns: u64) -> CycleResult {
        let _ = self.scan.poll();
        let _ = self.vehicle.poll();
        let _ = self.setpoint.poll();
        let _ = self.joystick.poll();
        let inputs = CycleInputs {
            scan: self.scan.fresh(now_ns, LASER_MAX_AGE_NS),
            vehicle: self.vehicle.fresh(now_ns, VEHICLE_MAX_AGE_NS),
            setpoint: self.setpoint.fresh(now_ns, TRAJECTORY_MAX_AGE_NS),
            joystick: self.joystick.fresh(now_ns, JOYSTICK_MAX_AGE_NS),
        };
        let out = self.state.step(&inputs, &self.p);
        if out.projected {
            self.publish_map();
        }
        self.vel = out.vel;
        let _ = self.vel_pub.publish(&mut self.vel);
        CycleResult::faults(out.faults)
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

    #[test]
    fn a_wall_ahead_pushes_the_setpoint_back_and_is_published_as_a_map() {
        let (_g, mut sh, mut w, _n) = setup("wall");
        let t = now_ns();
        w.all_fresh(t);
        w.scan
            .publish_stamped(&mut wall_scan(t - 5_000_000))
            .expect("pub");
        assert_eq!(sh.cycle(t).fault_bits, 0);
        let o = w.out();
        assert_eq!(o.laser_ok, 1);
        // (7)(8): the wall is north, v_ob points south, symmetric in y
        assert!(o.v_ob_mps[0] < -0.1, "{:?}", o.v_ob_mps);
        assert!(
            o.v_ob_mps[1].abs() < 1e-6 * o.v_ob_mps[0].abs().max(1.0),
            "{:?}",
            o.v_ob_mps
        );
        assert!(o.n_inside > 10, "{}", o.n_inside);
        assert!((o.d_min_m - WALL_M).abs() < 0.01, "d_min {}", o.d_min_m);
        // χ (23) between d_crit and d*: v_max (d − d*)/(d_crit − d*) for the
        // nearest feature bounds |v_ob| from above
        let p = AvoidParams::default();
        assert!(-o.v_ob_mps[0] <= avoidance::chi(WALL_M, &p) + 1e-9);
        // the map: features on the wall line x = 1.2 m
        assert!(w.map.poll().expect("poll"));
        let m = w.map.latest().expect("map");
        assert_eq!(m.n as usize, MAX_BEAMS);
        assert!(m.n_valid > 400, "{}", m.n_valid);
        for xy in m.xy_m[..m.n as usize].iter().filter(|p| p[0].is_finite()) {
            assert!((xy[0] as f64 - WALL_M).abs() < 0.002, "{xy:?}");
        }
        // the same scan is projected once: no second map
        let t2 = t + P_NS;
        w.all_fresh(t2);
        sh.cycle(t2);
        assert!(!w.map.poll().expect("poll"));
        assert_eq!(w.out().laser_ok, 1);
    }

    #[test]
    fn a_stale_scan_means_laser_not_ok_and_zero_v_ob() {
        let (_g, mut sh, mut w, _n) = setup("stale");
        let t = now_ns();
        w.all_fresh(t);
        w.scan.publish_stamped(&mut wall_scan(t)).expect("pub");
        sh.cycle(t);
        assert_eq!(w.out().laser_ok, 1);
        // 80 ms later, no new scan (limit 75 ms)
        let t2 = t + 80_000_000;
        w.all_fresh(t2);
        assert_eq!(sh.cycle(t2).fault_bits, fault::LASER_STALE);
        let o = w.out();
        assert_eq!(o.laser_ok, 0);
        assert_eq!(o.v_ob_mps, [0.0; 3]);
        assert_eq!(o.d_min_m, f64::INFINITY);
        // the laser comes back: ok again
        let t3 = t2 + P_NS;
        w.all_fresh(t3);
        w.scan.publish_stamped(&mut wall_scan(t3)).expect("pub");
        assert_eq!(sh.cycle(t3).fault_bits, 0);
        assert_eq!(w.out().laser_ok, 1);
    }

    #[test]
    fn corrupt_scans_are_implausible_not_panics() {
        let (_g, mut sh, mut w, _n) = setup("corrupt");
        let t = now_ns();
        for (k, mutate) in [
            |s: &mut LaserScan| s.n_ranges = 0,
            |s: &mut LaserScan| s.n_ranges = 5_000,
            |s: &mut LaserScan| s.angle_increment_rad = f64::NAN,
            |s: &mut LaserScan| s.angle_min_rad = f64::INFINITY,
        ]
        .iter()
        .enumerate()
        {
            let tk = t + k as u64 * P_NS;
            w.all_fresh(tk);
            let mut s = wall_scan(tk);
            mutate(&mut s);
            w.scan.publish_stamped(&mut s).expect("pub");
            assert_eq!(
                sh.cycle(tk).fault_bits,
                fault::INPUT_IMPLAUSIBLE,
                "case {k}"
            );
            let o = w.out();
            assert_eq!((o.laser_ok, o.v_ob_mps), (0, [0.0; 3]), "case {k}");
        }
        // a corrupt pose (not a rotation) with a good scan: cannot project
        let tk = t + 10 * P_NS;
        let mut v = VehicleState {
            t_ns: tk,
            x_m: X0,
            q_wxyz: [0.0; 4],
            ..VehicleState::zeroed()
        };
        w.veh.publish_stamped(&mut v).expect("pub");
        w.setpoint(tk, X0, X0);
        w.joystick(tk, X0);
        w.scan.publish_stamped(&mut wall_scan(tk)).expect("pub");
        assert_ne!(sh.cycle(tk).fault_bits & fault::INPUT_IMPLAUSIBLE, 0);
        assert_eq!(w.out().laser_ok, 0);
    }

    #[test]
    fn without_a_fresh_pose_the_scan_waits_and_laser_is_not_ok() {
        let (_g, mut sh, mut w, _n) = setup("nopose");
        let t = now_ns();
        w.setpoint(t, X0, X0);
        w.joystick(t, X0);
        w.vehicle(t - 30_000_000, X0, 0.0); // 30 ms old (limit 20 ms)
        w.scan.publish_stamped(&mut wall_scan(t)).expect("pub");
        assert_eq!(sh.cycle(t).fault_bits, fault::VEHICLE_STALE);
        assert_eq!(w.out().laser_ok, 0);
        assert!(!w.map.poll().expect("poll"), "projected without a pose");
        // the pose arrives while the scan is still fresh: projected then
        let t2 = t + P_NS;
        w.all_fresh(t2);
        assert_eq!(sh.cycle(t2).fault_bits, 0);
        assert_eq!(w.out().laser_ok, 1);
        assert!(w.map.poll().expect("poll"));
    }

    #[test]
    fn stale_trajectory_uses_the_vehicle_position_for_v_ob() {
        let (_g, mut sh, mut w, _n) = setup("notraj");
        let t = now_ns();
        w.vehicle(t, X0, 0.0);
        w.joystick(t, X0);
        w.scan.publish_stamped(&mut wall_scan(t)).expect("pub");
        assert_eq!(sh.cycle(t).fault_bits, fault::TRAJECTORY_STALE);
        let o = w.out();
        assert_eq!(o.laser_ok, 1);
        assert!(
            o.v_ob_mps[0] < -0.1 && (o.d_min_m - WALL_M).abs() < 0.01,
            "{o:?}"
        );
        // no x̂_r: no blind-spot demand
        assert_eq!(o.hold_translation, 0);
        assert!(o.yaw_target_rad.is_nan());
    }

    #[test]
    fn a_displacement_behind_the_vehicle_holds_translation_and_yaws_round() {
        let (_g, mut sh, mut w, _n) = setup("blind");
        let t = now_ns();
        w.all_fresh(t);
        // the operator asks for 1 m south: behind the scanner's 270°
        w.joystick(t, [X0[0] - 1.0, X0[1], X0[2]]);
        w.scan.publish_stamped(&mut wall_scan(t)).expect("pub");
        sh.cycle(t);
        let o = w.out();
        assert_eq!(o.hold_translation, 1);
        assert!(
            (o.yaw_target_rad.abs() - std::f64::consts::PI).abs() < 1e-6,
            "{}",
            o.yaw_target_rad
        );
        // joystick stale: no demand (and it says so)
        let t2 = t + 60_000_000;
        w.vehicle(t2, X0, 0.0);
        w.setpoint(t2, X0, X0);
        w.scan.publish_stamped(&mut wall_scan(t2)).expect("pub");
        assert_eq!(sh.cycle(t2).fault_bits, fault::JOYSTICK_STALE);
        let o = w.out();
        assert_eq!(o.hold_translation, 0);
        assert!(o.yaw_target_rad.is_nan());
    }

    #[test]
    fn the_output_carries_the_acquisition_stamp_of_the_scan_it_used() {
        let (_g, mut sh, mut w, _n) = setup("provenance");
        let t = now_ns();
        // no scan yet: no provenance
        w.all_fresh(t);
        sh.cycle(t);
        assert_eq!(w.out().scan_t_ns, 0);
        // a scan acquired 22 ms ago (a UTM-30LN scan arrives ~19 ms after
        // its step 0): its acquisition stamp, not the arrival, is carried
        let t1 = t + P_NS;
        let acq1 = t1 - 22_000_000;
        w.all_fresh(t1);
        w.scan.publish_stamped(&mut wall_scan(acq1)).expect("pub");
        sh.cycle(t1);
        let o = w.out();
        assert_eq!((o.laser_ok, o.scan_t_ns), (1, acq1));
        assert_eq!(sh.last_velocity().scan_t_ns, acq1);
        // between scans v_ob follows x_d on the same features: same stamp
        let t2 = t1 + P_NS;
        w.all_fresh(t2);
        sh.cycle(t2);
        assert_eq!(w.out().scan_t_ns, acq1);
        // the next scan
        let t3 = t2 + P_NS;
        let acq2 = acq1 + 25_000_000;
        w.all_fresh(t3);
        w.scan.publish_stamped(&mut wall_scan(acq2)).expect("pub");
        sh.cycle(t3);
        assert_eq!(w.out().scan_t_ns, acq2);
        // the laser goes stale: laser_ok = 0 and no scan used
        let t4 = acq2 + LASER_MAX_AGE_NS + 5_000_000;
        w.all_fresh(t4);
        assert_eq!(sh.cycle(t4).fault_bits, fault::LASER_STALE);
        let o = w.out();
        assert_eq!((o.laser_ok, o.scan_t_ns), (0, 0));
        // a corrupt scan: none either
        let t5 = t4 + P_NS;
        w.all_fresh(t5);
        let mut bad = wall_scan(t5);
        bad.n_ranges = 0;
        w.scan.publish_stamped(&mut bad).expect("pub");
        sh.cycle(t5);
        assert_eq!(w.out().scan_t_ns, 0);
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
