//! `TrajectoryGenerator::step` and the service's whole step `TrajState::step`
//! must not allocate (real-time rule).
//!
//! A counting global allocator counts allocations made by *this* thread while
//! armed, so the test harness's own threads do not disturb the count.

use haptop_core::alloc_count::{count_allocations, CountingAllocator};
use ipc_types::{
    Aged, JoystickSetpoint, Mode, ObstacleVelocity, SupervisorState, TrajectorySetpoint,
    VehicleState,
};
use trajectory::{
    Cycle, TrajInput, TrajInputs, TrajParams, TrajState, TrajectoryGenerator, PERIOD_NS,
};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn count_allocs(f: impl FnOnce()) -> u64 {
    count_allocations(f)
}

/// The counter works (the test can fail).
#[test]
fn counter_sees_allocations() {
    let n = count_allocs(|| {
        let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
        drop(v);
    });
    assert!(n >= 1);
}

/// 10 000 steps through every mode and fault path: zero allocations.
#[test]
fn step_does_not_allocate() {
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    let mut sink = 0.0;
    let n = count_allocs(|| {
        for k in 0..10_000u32 {
            let t = f64::from(k) * 0.005;
            let phase = k / 1000;
            let mut inp = TrajInput {
                x_r: [3.0 * (0.7 * t).sin(), 2.0 * t.cos(), -1.0],
                xd_r: [0.0; 3],
                v_ob: [-0.3, 0.1 * t.sin(), 0.0],
                hold_translation: phase == 3,
                yaw_target_rad: if phase % 2 == 0 { 2.5 } else { f64::NAN },
                safe_hover: phase == 5,
                x_vehicle: [0.1, 0.2, -1.0],
            };
            if phase == 7 {
                inp.x_r[0] = f64::NAN;
                inp.v_ob[1] = f64::INFINITY;
            }
            let o = g.step(&inp, 0.005);
            sink += o.x_d[0] + o.a_d[1];
            if k == 9_000 {
                g.restore(&o);
            }
        }
    });
    assert!(sink.is_finite());
    assert_eq!(n, 0, "TrajectoryGenerator::step allocated {n} times");
}

/// 10 000 service steps through every input case (fresh, stale, missing,
/// implausible, `device_ok = 0`, `laser_ok = 0`), both fallback stages, the
/// supervisor's modes, event cycles between deadlines and a restore: zero
/// allocations.
#[test]
fn service_step_does_not_allocate() {
    let mut st = TrajState::new(TrajParams::default());
    let mut joy = JoystickSetpoint {
        device_ok: 1,
        ..JoystickSetpoint::zeroed()
    };
    let mut avoid = ObstacleVelocity {
        d_min_m: f64::INFINITY,
        yaw_target_rad: f64::NAN,
        laser_ok: 1,
        ..ObstacleVelocity::zeroed()
    };
    let mut veh = VehicleState {
        x_m: [0.0, 0.0, -1.0],
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        ..VehicleState::zeroed()
    };
    let mut sup = SupervisorState::zeroed();
    let mut last = TrajectorySetpoint::zeroed();
    let (mut published, mut faulty, mut changes, mut hovering) = (0u32, 0u32, 0u32, 0u32);
    let t0 = 1_000_000_000_000u64;
    let n = count_allocs(|| {
        for k in 0..10_000u64 {
            let t = t0 + k * PERIOD_NS;
            let phase = (k / 100) % 8;
            let ts = t as f64 * 1e-9;
            // every input fresh by default, each phase breaks one
            joy.t_ns = t;
            joy.x_r_m = [(0.7 * ts).sin(), ts.cos(), -1.0];
            joy.device_ok = u8::from(phase != 2);
            avoid.t_ns = if phase == 3 { t0 } else { t };
            avoid.laser_ok = u8::from(phase != 4);
            avoid.v_ob_mps = [-0.2, 0.1 * ts.sin(), 0.0];
            avoid.hold_translation = u8::from(phase == 6);
            veh.t_ns = t;
            sup.t_ns = t;
            sup.mode = match phase {
                5 => Mode::SafeHover,
                7 if k % 100 < 10 => Mode::Startup,
                _ => Mode::Normal,
            } as u8;
            if phase == 1 {
                joy.x_r_m[0] = if k % 2 == 0 { f64::NAN } else { 1e9 };
            }
            let aged_at = |due| TrajInputs {
                joystick: if phase == 0 && k % 100 > 50 {
                    None
                } else {
                    Aged::at(Some(&joy), due)
                },
                avoidance: Aged::at(Some(&avoid), due),
                vehicle: Aged::at(Some(&veh), due),
                supervisor: Aged::at(Some(&sup), due),
            };
            let out = st.step(&aged_at(t), t, Cycle::Periodic { due_ns: t });
            // a mode event between two deadlines
            let ev = if k % 100 == 0 {
                let te = t + PERIOD_NS / 2;
                Some(st.step(&aged_at(te), te, Cycle::Event))
            } else {
                None
            };
            for o in std::iter::once(out).chain(ev) {
                if let Some(sp) = o.setpoint {
                    published += 1;
                    hovering += u32::from(sp.mode == Mode::SafeHover as u8);
                    last = sp;
                }
                faulty += u32::from(o.faults != 0);
                changes += u32::from(o.mode_changed);
            }
            if k == 9_000 {
                st = TrajState::restored_from(TrajParams::default(), &last).expect("restore");
            }
        }
    });
    assert_eq!(published, 10_100, "every step published");
    assert!(faulty >= 4_000, "faulty steps {faulty}");
    assert!(hovering >= 1_000, "safe-hover steps {hovering}");
    assert!(changes >= 10, "mode changes {changes}");
    assert!(last.x_d_m.iter().all(|x| x.is_finite()), "{last:?}");
    assert_eq!(n, 0, "TrajState::step allocated {n} times");
}
