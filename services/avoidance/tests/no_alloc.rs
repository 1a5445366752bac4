//! `project_scan`, `v_ob` and `BlindSpot::step` must not allocate
//! (real-time rule). Full 1081-beam scans, 10 000 cycles.
//!
//! A counting global allocator counts allocations made by *this* thread while
//! armed, so the test harness's own threads do not disturb the count.

use avoidance::{project_scan, v_ob, AvoidParams, BlindSpot, Features, ScanGeometry, MAX_BEAMS};
use haptop_core::alloc_count::{count_allocations, CountingAllocator};
use haptop_core::UnitQuaternion;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn count_allocs(f: impl FnOnce()) -> u64 {
    count_allocations(f)
}

#[test]
fn counter_sees_allocations() {
    let n = count_allocs(|| {
        let b = std::hint::black_box(Box::new([0u8; 64]));
        drop(b);
    });
    assert!(n >= 1);
}

#[test]
fn scan_pipeline_does_not_allocate() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    // A room: ranges varying with the beam, a few error codes and spikes.
    let mut ranges = vec![0u32; MAX_BEAMS];
    for (i, r) in ranges.iter_mut().enumerate() {
        *r = match i % 97 {
            0 => 3,
            50 => 400,
            _ => 1500 + ((i as f64 * 0.01).sin().abs() * 3000.0) as u32,
        };
    }
    let mut f = Box::new(Features::new());
    let mut b = BlindSpot::new();
    let mut sink = 0.0;
    let mut valid = 0u64;
    let n = count_allocs(|| {
        for k in 0..10_000u32 {
            let t = f64::from(k) * 0.025;
            let q = UnitQuaternion::from_euler_angles(0.05 * t.sin(), -0.08 * t.cos(), 0.3 * t);
            let pos = [0.2 * t.sin(), 0.1 * t.cos(), -1.0];
            let st = project_scan(&ranges, &geom, pos, [q.w, q.i, q.j, q.k], &p, &mut f);
            valid += u64::from(st.n_valid);
            let o = v_ob(&f, pos, &p);
            let g = b.step([pos[0] - 2.0, pos[1], -1.0], pos, 0.3 * t, &p);
            sink += o.v_ob[0] + g.yaw_target_rad.min(0.0);
        }
    });
    assert!(sink.is_finite());
    assert!(valid > 10_000 * 500, "the scans produced features: {valid}");
    assert_eq!(n, 0, "scan pipeline allocated {n} times");
}

/// The service's step (`AvoidanceState::step`), 10 000 cycles of 10 ms: a
/// scan every 40 ms, corrupt scans, an implausible pose, inputs ageing out,
/// the operator asking behind the vehicle.
#[test]
fn the_step_allocates_nothing() {
    use avoidance::{AvoidanceInputs, AvoidanceState};
    use ipc_types::{Aged, JoystickSetpoint, LaserScan, TrajectorySetpoint, VehicleState};

    const P_NS: u64 = 10_000_000;
    let x0 = [0.0, 0.0, -1.0];
    let mut scan = Box::new(LaserScan {
        n_ranges: MAX_BEAMS as u32,
        angle_min_rad: -135f64.to_radians(),
        angle_increment_rad: 0.25f64.to_radians(),
        ..LaserScan::zeroed()
    });
    for i in 0..MAX_BEAMS {
        scan.ranges_mm[i] = 1200 + (i as u32 * 7) % 900;
    }
    let mut veh = VehicleState {
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        x_m: x0,
        ..VehicleState::zeroed()
    };
    let mut sp = TrajectorySetpoint {
        x_d_m: x0,
        xr_hat_m: x0,
        ..TrajectorySetpoint::zeroed()
    };
    let mut joy = JoystickSetpoint {
        x_r_m: [-1.0, 0.0, -1.0],
        device_ok: 1,
        ..JoystickSetpoint::zeroed()
    };
    let mut st = AvoidanceState::new(AvoidParams::default());
    let t0 = 1_000_000_000_000u64;
    let mut maps = 0u32;
    let mut faulty = 0u32;
    let mut ok = 0u32;
    let mut sink = 0.0;
    let mut run = |k: u64,
                   st: &mut AvoidanceState,
                   scan: &mut LaserScan,
                   veh: &mut VehicleState,
                   sp: &mut TrajectorySetpoint,
                   joy: &mut JoystickSetpoint| {
        let t = t0 + k * P_NS;
        let fresh = |v: &mut VehicleState, s: &mut TrajectorySetpoint, j: &mut JoystickSetpoint| {
            v.t_ns = t;
            v.x_m = x0;
            s.t_ns = t;
            j.t_ns = t;
        };
        match k % 8 {
            0 | 4 => {
                fresh(veh, sp, joy);
                scan.t_ns = t;
                scan.seq += 1;
                scan.n_ranges = MAX_BEAMS as u32;
            }
            1 | 2 | 5 => fresh(veh, sp, joy),
            3 => {
                fresh(veh, sp, joy);
                scan.t_ns = t;
                scan.seq += 1;
                scan.n_ranges = 0;
            }
            6 => veh.x_m = [f64::NAN, 0.0, -1.0],
            _ => {}
        }
        let inputs = AvoidanceInputs {
            scan: Aged::at(Some(&*scan), t),
            vehicle: Aged::at(Some(&*veh), t),
            setpoint: Aged::at(Some(&*sp), t),
            joystick: Aged::at(Some(&*joy), t),
        };
        let out = st.step(&inputs, t);
        maps += u32::from(out.map.is_some());
        faulty += u32::from(out.faults != 0);
        ok += u32::from(out.vel.laser_ok);
        sink += out.vel.v_ob_mps[0];
    };
    // warm-up
    for k in 0..10 {
        run(k, &mut st, &mut scan, &mut veh, &mut sp, &mut joy);
    }
    let n = count_allocs(|| {
        for k in 10..10_010 {
            run(k, &mut st, &mut scan, &mut veh, &mut sp, &mut joy);
        }
    });
    assert!(sink.is_finite());
    assert!(maps >= 2_000, "maps built {maps}");
    assert!(faulty >= 3_000, "faulty cycles {faulty}");
    assert!(ok >= 2_000, "laser ok cycles {ok}");
    assert_eq!(n, 0, "the step allocated {n} times");
}
