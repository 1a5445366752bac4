//! controller::step, Controller::step and the service's CtrlState::step
//! must not allocate (RT path).

use controller::{step, AutopilotLink, Controller, CtrlInput, CtrlInputs, CtrlParams, CtrlState};
use haptop_core::alloc_count::{count_allocations, CountingAllocator};
use ipc_types::{fault, Aged, TrajectorySetpoint, VehicleState};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

#[test]
fn controller_step_makes_zero_allocations_in_10000_cycles() {
    let p = CtrlParams::default();
    let mut c = Controller::new(p, 0.0).expect("valid defaults");
    let mut acc = 0.0;
    let n = count_allocations(|| {
        for k in 0..10_000 {
            let t = k as f64 * 0.005;
            let i = CtrlInput {
                x_m: [t.sin() * 3.0, t.cos(), -1.0 + 0.1 * t.sin()],
                v_mps: [0.3 * t.cos(), -0.2, 0.05],
                x_d_m: [0.0, 0.5, -1.0],
                v_d_mps: [0.1, 0.0, 0.0],
                a_d_mps2: [0.0, 0.2, 0.0],
                // every 97th sample is faulty, to run the fallback path too
                yaw_d_rad: if k % 97 == 0 {
                    f64::NAN
                } else {
                    0.001 * k as f64
                },
            };
            let a = step(&p, &i);
            let b = c.step(&i);
            acc += a.thrust_n + b.thrust_norm + a.q_d_wxyz[0];
        }
    });
    std::hint::black_box(acc);
    assert_eq!(n, 0, "allocations on the RT path");
    assert!(acc.is_finite());
}

#[test]
fn service_step_makes_zero_allocations_in_10000_cycles() {
    let mut st = CtrlState::new(CtrlParams::default()).expect("valid defaults");
    let t0 = 1_000_000_000_000u64;
    let mut vs = VehicleState {
        t_ns: t0,
        seq: 1,
        x_m: [0.0, 0.0, -1.0],
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        ..VehicleState::zeroed()
    };
    let mut sp = TrajectorySetpoint {
        t_ns: t0,
        seq: 1,
        x_d_m: [0.5, 0.0, -1.0],
        yaw_d_rad: 0.2,
        ..TrajectorySetpoint::zeroed()
    };
    let (mut acc, mut faulty, mut sent, mut lost) = (0.0, 0u32, 0u32, 0u32);
    let n = count_allocations(|| {
        for k in 0..10_000u64 {
            let now = t0 + k * 5_000_000;
            // fresh, stale setpoint, NaN vehicle, stale vehicle, link lost,
            // nothing at all, in turn: every path of the step
            let case = k % 6;
            vs.t_ns = if case == 3 { now - 30_000_000 } else { now };
            vs.x_m[0] = if case == 2 {
                f64::NAN
            } else {
                0.1 * (k as f64 * 0.01).sin()
            };
            sp.t_ns = if case == 1 { now - 60_000_000 } else { now };
            sp.scan_t_ns = now;
            let inp = CtrlInputs {
                setpoint: Aged::at((case != 5).then_some(&sp), now),
                vehicle: Aged::at((case != 5).then_some(&vs), now),
                autopilot: Some(AutopilotLink { lost: case == 4 }),
            };
            let out = st.step(&inp, now);
            if out.faults != 0 {
                faulty += 1;
            }
            if out.faults & fault::DEVICE_STALE != 0 {
                lost += 1;
            }
            if let Some(t) = out.target {
                sent += 1;
                acc += t.thrust_norm;
            }
            acc += out.command.thrust_n + out.command.q_d_wxyz[0];
        }
    });
    std::hint::black_box(acc);
    assert_eq!(n, 0, "allocations on the RT path");
    assert!(acc.is_finite());
    // every cycle but the fresh ones (k % 6 == 0: 1667) is faulty; the
    // link-lost ones (1666) send nothing
    assert_eq!((faulty, lost, sent), (8_333, 1_666, 8_334));
}
