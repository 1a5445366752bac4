//! The avoidance service's decisions, on a fake clock: the step
//! (`AvoidanceState::step`) with hand-made samples and their ages, as the
//! process shell and the in-process flight hand them. Each test fails if
//! the failure table's rule it names breaks.

use avoidance::{AvoidParams, AvoidanceInputs, AvoidanceState, MAX_BEAMS};
use ipc_types::input::FUTURE_TOLERANCE_NS;
use ipc_types::max_age::avoidance as max_age;
use ipc_types::{
    fault, Aged, JoystickSetpoint, LaserScan, ObstacleMap, ObstacleVelocity, TrajectorySetpoint,
    VehicleState,
};

const P_NS: u64 = 10_000_000;
const X0: [f64; 3] = [0.0, 0.0, -1.0];
/// A wall this far ahead (north) of the vehicle \[m\].
const WALL_M: f64 = 1.2;
const T0: u64 = 1_000_000_000_000;

/// A UTM-30LN scan of a wall `WALL_M` ahead of a level vehicle at yaw 0:
/// beams within ±60° of forward hit it, the others see nothing.
fn wall_scan(t_ns: u64) -> Box<LaserScan> {
    let mut s = Box::new(LaserScan {
        t_ns,
        seq: t_ns / 1_000,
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

fn vehicle(t: u64, x: [f64; 3], yaw: f64) -> VehicleState {
    VehicleState {
        t_ns: t,
        seq: 1,
        x_m: x,
        q_wxyz: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
        ..VehicleState::zeroed()
    }
}

fn setpoint(t: u64, x_d: [f64; 3], xr_hat: [f64; 3]) -> TrajectorySetpoint {
    TrajectorySetpoint {
        t_ns: t,
        seq: 1,
        x_d_m: x_d,
        xr_hat_m: xr_hat,
        ..TrajectorySetpoint::zeroed()
    }
}

fn joystick(t: u64, x_r: [f64; 3]) -> JoystickSetpoint {
    JoystickSetpoint {
        t_ns: t,
        seq: 1,
        x_r_m: x_r,
        device_ok: 1,
        ..JoystickSetpoint::zeroed()
    }
}

/// The newest sample of each input, as a subscriber holds them.
struct Held {
    scan: Option<Box<LaserScan>>,
    veh: Option<VehicleState>,
    sp: Option<TrajectorySetpoint>,
    joy: Option<JoystickSetpoint>,
}

impl Held {
    fn none() -> Self {
        Held {
            scan: None,
            veh: None,
            sp: None,
            joy: None,
        }
    }
    fn all_fresh(&mut self, t: u64) {
        self.veh = Some(vehicle(t, X0, 0.0));
        self.sp = Some(setpoint(t, X0, X0));
        self.joy = Some(joystick(t, X0));
    }
    fn inputs(&self, now: u64) -> AvoidanceInputs<'_> {
        AvoidanceInputs {
            scan: Aged::at(self.scan.as_deref(), now),
            vehicle: Aged::at(self.veh.as_ref(), now),
            setpoint: Aged::at(self.sp.as_ref(), now),
            joystick: Aged::at(self.joy.as_ref(), now),
        }
    }
}

/// One step at `now`: (output, map built this cycle, faults).
fn step(
    st: &mut AvoidanceState,
    h: &Held,
    now: u64,
) -> (ObstacleVelocity, Option<ObstacleMap>, u32) {
    let o = st.step(&h.inputs(now), now);
    (o.vel, o.map.copied(), o.faults)
}

fn state() -> AvoidanceState {
    AvoidanceState::new(AvoidParams::default())
}

#[test]
fn a_wall_ahead_pushes_the_setpoint_back_and_its_map_is_built_once() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.all_fresh(t);
    h.scan = Some(wall_scan(t - 5_000_000));
    let (o, map, faults) = step(&mut st, &h, t);
    assert_eq!(faults, 0);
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
    // χ (23) for the nearest feature bounds |v_ob| from above
    let p = AvoidParams::default();
    assert!(-o.v_ob_mps[0] <= avoidance::chi(WALL_M, &p) + 1e-9);
    // the map: the scan's features on the wall line x = 1.2 m, stamped
    // with the scan's acquisition time, the publisher's fields left 0
    let m = map.expect("a new scan builds a map");
    assert_eq!((m.t_ns, m.seq, m.scan_t_ns), (0, 0, t - 5_000_000));
    assert_eq!(m.n as usize, MAX_BEAMS);
    assert_eq!(m.n_valid as usize, st.features().n_valid);
    assert!(m.n_valid > 400, "{}", m.n_valid);
    for (xy, f) in m.xy_m.iter().zip(st.features().xy_m.iter()) {
        assert_eq!(xy[0].to_bits(), (f[0] as f32).to_bits());
        assert_eq!(xy[1].to_bits(), (f[1] as f32).to_bits());
    }
    for xy in m.xy_m[..m.n as usize].iter().filter(|p| p[0].is_finite()) {
        assert!((xy[0] as f64 - WALL_M).abs() < 0.002, "{xy:?}");
    }
    let held = st.obstacle_map();
    assert_eq!(
        (held.scan_t_ns, held.n, held.n_valid),
        (m.scan_t_ns, m.n, m.n_valid)
    );
    // the same scan is projected once: no second map, the same v_ob
    let t2 = t + P_NS;
    h.all_fresh(t2);
    let (o2, map, faults) = step(&mut st, &h, t2);
    assert_eq!((map, faults), (None, 0));
    assert_eq!((o2.laser_ok, o2.v_ob_mps), (1, o.v_ob_mps));
}

#[test]
fn a_stale_scan_means_laser_not_ok_and_zero_v_ob_and_the_features_are_kept() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.all_fresh(t);
    h.scan = Some(wall_scan(t));
    assert_eq!(step(&mut st, &h, t).0.laser_ok, 1);
    // exactly at the limit: still fresh
    let t1 = t + max_age::LASER_SCAN_NS;
    h.all_fresh(t1);
    let (o, _, f) = step(&mut st, &h, t1);
    assert_eq!((o.laser_ok, f), (1, 0));
    // 1 ns over it: stale
    let t2 = t1 + 1;
    h.all_fresh(t2);
    let (o, map, f) = step(&mut st, &h, t2);
    assert_eq!(f, fault::LASER_STALE);
    assert_eq!((o.laser_ok, o.v_ob_mps, o.scan_t_ns), (0, [0.0; 3], 0));
    assert_eq!(o.d_min_m, f64::INFINITY);
    assert!(map.is_none());
    assert!(st.has_features(), "a late scan keeps the features");
    // the laser comes back: ok again, a new map
    let t3 = t2 + P_NS;
    h.all_fresh(t3);
    h.scan = Some(wall_scan(t3));
    let (o, map, f) = step(&mut st, &h, t3);
    assert_eq!((o.laser_ok, f), (1, 0));
    assert!(map.is_some());
}

#[test]
fn no_scan_yet_is_stale() {
    let mut st = state();
    let mut h = Held::none();
    h.all_fresh(T0);
    let (o, map, f) = step(&mut st, &h, T0);
    assert_eq!(f, fault::LASER_STALE);
    assert_eq!((o.laser_ok, o.scan_t_ns, o.n_inside), (0, 0, 0));
    assert!(map.is_none());
    // nothing at all: every input stale, no demand, no panic
    let (o, _, f) = step(&mut st, &Held::none(), T0);
    assert_eq!(
        f,
        fault::LASER_STALE | fault::VEHICLE_STALE | fault::TRAJECTORY_STALE | fault::JOYSTICK_STALE
    );
    assert_eq!((o.laser_ok, o.hold_translation), (0, 0));
    assert!(o.yaw_target_rad.is_nan());
}

#[test]
fn a_scan_from_the_future_beyond_the_tolerance_is_stale() {
    let mut st = state();
    let mut h = Held::none();
    h.all_fresh(T0);
    h.scan = Some(wall_scan(T0 + FUTURE_TOLERANCE_NS));
    assert_eq!(step(&mut st, &h, T0).2, 0);
    let mut st = state();
    h.scan = Some(wall_scan(T0 + FUTURE_TOLERANCE_NS + 1));
    let (o, map, f) = step(&mut st, &h, T0);
    assert_eq!((o.laser_ok, f), (0, fault::LASER_STALE));
    assert!(map.is_none());
}

#[test]
fn corrupt_scans_are_implausible_and_drop_the_features() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.all_fresh(t);
    h.scan = Some(wall_scan(t));
    step(&mut st, &h, t);
    assert!(st.has_features());
    for (k, mutate) in [
        |s: &mut LaserScan| s.n_ranges = 0,
        |s: &mut LaserScan| s.n_ranges = 5_000,
        |s: &mut LaserScan| s.angle_increment_rad = f64::NAN,
        |s: &mut LaserScan| s.angle_min_rad = f64::INFINITY,
    ]
    .iter()
    .enumerate()
    {
        let tk = t + (k as u64 + 1) * P_NS;
        h.all_fresh(tk);
        let mut s = wall_scan(tk);
        mutate(&mut s);
        h.scan = Some(s);
        let (o, map, f) = step(&mut st, &h, tk);
        assert_eq!(f, fault::INPUT_IMPLAUSIBLE, "case {k}");
        assert_eq!(
            (o.laser_ok, o.v_ob_mps, o.scan_t_ns),
            (0, [0.0; 3], 0),
            "case {k}"
        );
        assert!(map.is_none(), "case {k}");
        assert!(
            !st.has_features(),
            "case {k}: a corrupt scan drops the features"
        );
        assert_eq!(st.memory().n, 0, "case {k}: and the blind memory");
    }
    // a corrupt pose (not a rotation) with a good scan: cannot project
    let tk = t + 10 * P_NS;
    h.all_fresh(tk);
    h.veh = Some(VehicleState {
        q_wxyz: [0.0; 4],
        ..vehicle(tk, X0, 0.0)
    });
    h.scan = Some(wall_scan(tk));
    let (o, map, f) = step(&mut st, &h, tk);
    assert_ne!(f & fault::INPUT_IMPLAUSIBLE, 0);
    assert_eq!(o.laser_ok, 0);
    assert!(map.is_none());
}

#[test]
fn without_a_fresh_pose_the_scan_waits_and_is_projected_when_one_arrives() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.sp = Some(setpoint(t, X0, X0));
    h.joy = Some(joystick(t, X0));
    // 1 ns over the pose's limit
    h.veh = Some(vehicle(t - max_age::VEHICLE_NS - 1, X0, 0.0));
    h.scan = Some(wall_scan(t));
    let (o, map, f) = step(&mut st, &h, t);
    assert_eq!(f, fault::VEHICLE_STALE);
    assert_eq!(o.laser_ok, 0);
    assert!(map.is_none(), "projected without a pose");
    // the pose arrives while the scan is still fresh: projected then
    let t2 = t + P_NS;
    h.all_fresh(t2);
    let (o, map, f) = step(&mut st, &h, t2);
    assert_eq!((o.laser_ok, f), (1, 0));
    assert_eq!(map.expect("projected now").scan_t_ns, t);
}

#[test]
fn stale_trajectory_uses_the_vehicle_position_for_v_ob() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.veh = Some(vehicle(t, X0, 0.0));
    h.joy = Some(joystick(t, X0));
    h.sp = Some(setpoint(
        t - max_age::TRAJECTORY_NS - 1,
        [5.0, 5.0, -1.0],
        X0,
    ));
    h.scan = Some(wall_scan(t));
    let (o, _, f) = step(&mut st, &h, t);
    assert_eq!(f, fault::TRAJECTORY_STALE);
    assert_eq!(o.laser_ok, 1);
    assert!(
        o.v_ob_mps[0] < -0.1 && (o.d_min_m - WALL_M).abs() < 0.01,
        "around the vehicle, not the stale x_d: {o:?}"
    );
    // no x̂_r: no blind-spot demand
    assert_eq!(o.hold_translation, 0);
    assert!(o.yaw_target_rad.is_nan());
    // a fresh x_d far from the wall: no feature inside d*
    h.sp = Some(setpoint(t, [-20.0, 0.0, -1.0], X0));
    let (o, _, f) = step(&mut st, &h, t);
    assert_eq!((f, o.n_inside, o.v_ob_mps), (0, 0, [0.0; 3]));
}

#[test]
fn an_implausible_setpoint_is_not_used_and_says_so() {
    let mut st = state();
    let mut h = Held::none();
    h.all_fresh(T0);
    h.scan = Some(wall_scan(T0));
    h.sp = Some(setpoint(T0, [f64::NAN, 0.0, -1.0], X0));
    let (o, _, f) = step(&mut st, &h, T0);
    assert_eq!(f, fault::INPUT_IMPLAUSIBLE);
    // around the vehicle instead, no blind-spot demand
    assert!((o.d_min_m - WALL_M).abs() < 0.01);
    assert!(o.yaw_target_rad.is_nan());
}

#[test]
fn a_displacement_behind_the_vehicle_holds_translation_and_yaws_round() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.all_fresh(t);
    // the operator asks for 1 m south: behind the scanner's 270°
    h.joy = Some(joystick(t, [X0[0] - 1.0, X0[1], X0[2]]));
    h.scan = Some(wall_scan(t));
    let (o, _, _) = step(&mut st, &h, t);
    assert_eq!(o.hold_translation, 1);
    assert!(
        (o.yaw_target_rad.abs() - std::f64::consts::PI).abs() < 1e-6,
        "{}",
        o.yaw_target_rad
    );
    // joystick 1 ns over its limit: no demand (and it says so)
    let t2 = t + max_age::JOYSTICK_NS + 1;
    h.veh = Some(vehicle(t2, X0, 0.0));
    h.sp = Some(setpoint(t2, X0, X0));
    h.scan = Some(wall_scan(t2));
    let (o, _, f) = step(&mut st, &h, t2);
    assert_eq!(f, fault::JOYSTICK_STALE);
    assert_eq!(o.hold_translation, 0);
    assert!(o.yaw_target_rad.is_nan());
}

#[test]
fn the_output_carries_the_acquisition_stamp_of_the_scan_it_used() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    // no scan yet: no provenance
    h.all_fresh(t);
    assert_eq!(step(&mut st, &h, t).0.scan_t_ns, 0);
    // a scan acquired 22 ms ago (a UTM-30LN scan arrives ~19 ms after its
    // step 0): its acquisition stamp, not the arrival, is carried
    let t1 = t + P_NS;
    let acq1 = t1 - 22_000_000;
    h.all_fresh(t1);
    h.scan = Some(wall_scan(acq1));
    let o = step(&mut st, &h, t1).0;
    assert_eq!((o.laser_ok, o.scan_t_ns), (1, acq1));
    // between scans v_ob follows x_d on the same features: same stamp
    let t2 = t1 + P_NS;
    h.all_fresh(t2);
    assert_eq!(step(&mut st, &h, t2).0.scan_t_ns, acq1);
    // the next scan
    let t3 = t2 + P_NS;
    let acq2 = acq1 + 25_000_000;
    h.all_fresh(t3);
    h.scan = Some(wall_scan(acq2));
    assert_eq!(step(&mut st, &h, t3).0.scan_t_ns, acq2);
    // the laser goes stale: laser_ok = 0 and no scan used
    let t4 = acq2 + max_age::LASER_SCAN_NS + 5_000_000;
    h.all_fresh(t4);
    let (o, _, f) = step(&mut st, &h, t4);
    assert_eq!(f, fault::LASER_STALE);
    assert_eq!((o.laser_ok, o.scan_t_ns), (0, 0));
    // a corrupt scan: none either
    let t5 = t4 + P_NS;
    h.all_fresh(t5);
    let mut bad = wall_scan(t5);
    bad.n_ranges = 0;
    h.scan = Some(bad);
    assert_eq!(step(&mut st, &h, t5).0.scan_t_ns, 0);
}

#[test]
fn a_new_scan_ages_the_previous_features_into_the_blind_memory() {
    let mut st = state();
    let mut h = Held::none();
    let t = T0;
    h.all_fresh(t);
    h.scan = Some(wall_scan(t));
    step(&mut st, &h, t);
    assert_eq!(st.memory().n, 0);
    // the vehicle turned round (yaw π): the wall it saw is now behind,
    // in the blind sector, and the new scan sees nothing
    let t2 = t + 25_000_000;
    h.all_fresh(t2);
    h.veh = Some(vehicle(t2, X0, std::f64::consts::PI));
    let mut empty = wall_scan(t2);
    empty.ranges_mm.fill(0);
    h.scan = Some(empty);
    let (o, map, f) = step(&mut st, &h, t2);
    assert_eq!(f, 0);
    assert!(map.is_some_and(|m| m.n_valid == 0));
    assert!(st.memory().n > 100, "remembered {}", st.memory().n);
    // v_ob still sees the wall, from the memory
    assert!(o.v_ob_mps[0] < -0.1, "{:?}", o.v_ob_mps);
    assert!((o.d_min_m - WALL_M).abs() < 0.01, "{}", o.d_min_m);
}
