//! HapticLoop::step and set_obstacles, and the process's whole step
//! HapticCycle::step, never touch the heap.
//!
//! A counting global allocator counts allocations made by the current thread
//! while a flag is raised; 10 000 cycles of set_obstacles (a full 1081-point
//! scan) + step must make none, and 10 000 HapticCycle steps through every
//! path (new, implausible and stale maps, device and feedback faults, the
//! ramp reset, safe hover and recovery) none either.

mod common;

use common::samples::{Samples, P_NS, X0};
use haptop_core::alloc_count::{count_allocations, CountingAllocator};

use haptic::{HapticCycle, HapticInput, HapticLoop, HapticParams, MAX_FEATURES};
use ipc_types::{fault, Mode};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn step_and_set_obstacles_do_not_allocate() {
    let x_d0 = [0.0, 0.0, -1.0];
    let mut l = HapticLoop::new(HapticParams::default(), x_d0);
    // A room seen from the middle: walls 1 m north, 1.2 m east, 1.5 m west,
    // with a few no-returns (NaN) and a range jump.
    let scan: Vec<[f64; 2]> = (0..MAX_FEATURES)
        .map(|i| {
            let th = (-135.0 + 0.25 * i as f64).to_radians();
            let (c, s) = (th.cos(), th.sin());
            if i % 97 == 0 {
                return [f64::NAN, f64::NAN];
            }
            let mut r = f64::INFINITY;
            if c > 1e-9 {
                r = r.min(1.0 / c);
            }
            if s > 1e-9 {
                r = r.min(1.2 / s);
            }
            if s < -1e-9 {
                r = r.min(1.5 / -s);
            }
            let r = r.min(30.0);
            [r * c, r * s]
        })
        .collect();
    // A sanity sample before counting: the scan renders and touches.
    l.set_obstacles(&scan);

    let mut contacts = 0u32;
    let mut segs = 0u32;
    let n = count_allocations(|| {
        for k in 0..10_000u32 {
            let t = k as f64 * 1e-3;
            // The handle sweeps into the north wall and along it; x_d drifts.
            let q = [
                0.03 + 0.015 * (t * 3.0).sin(),
                0.03 * (t * 1.3).cos(),
                0.005 * (t * 0.7).sin(),
            ];
            let qd = [0.045 * (t * 3.0).cos(), -0.039 * (t * 1.3).sin(), 0.0];
            let x_d = [0.05 * (t * 0.2).sin(), 0.0, -1.0];
            l.set_obstacles(&scan);
            let o = l.step(
                &HapticInput {
                    q_m: q,
                    qd_m: qd,
                    x_m: x_d,
                    x_d,
                    feedback_valid: k % 1000 < 900,
                },
                1e-3,
            );
            contacts += o.contact as u32;
            segs = o.n_segments;
        }
    });
    assert_eq!(n, 0, "{n} heap operations in 10 000 cycles");
    // The run did exercise the renderer.
    assert!(segs > 1000, "only {segs} segments");
    assert!(contacts > 1000, "only {contacts} ticks in contact");
}

#[test]
fn ten_thousand_process_steps_do_not_allocate() {
    let mut c = HapticCycle::unanchored(HapticParams::default());
    let mut s = Samples::new();
    let t0 = 1_000_000_000_000u64;
    s.wall(t0, 1.0); // the map buffer, before counting
    let (mut faults_seen, mut with_walls, mut ramp_resets, mut joy) = (0u32, 0u32, 0u32, 0u32);
    let n = count_allocations(|| {
        for k in 0..10_000u64 {
            let t = t0 + k * P_NS;
            let m = k % 1_000;
            let th = k as f64 * 1e-3;
            // the map: a new one every 25 ms, an implausible one at 600,
            // then none (stale from 801 on)
            if m < 600 && m % 25 == 0 {
                s.wall(t, 1.0 + (k % 7) as f32 * 0.01);
            } else if m == 600 {
                s.bad_map(t);
            }
            // the device: a NaN at 300, then gone until 561 (stale from
            // 321 on, long enough to reset the ramp)
            match m {
                300 => s.device(t, [f64::NAN, 0.0, 0.0]),
                301..=560 => {}
                _ => s.device_v(
                    t,
                    [
                        0.03 + 0.015 * (th * 3.0).sin(),
                        0.03 * (th * 1.3).cos(),
                        0.0,
                    ],
                    [0.045 * (th * 3.0).cos(), -0.039 * (th * 1.3).sin(), 0.0],
                ),
            }
            // the feedback: none from 700 to 899 (stale from 851 on)
            if !(700..=899).contains(&m) {
                let x_d = [0.05 * (th * 0.2).sin(), 0.0, -1.0];
                s.vehicle(t, X0);
                s.setpoint(t, x_d, Mode::Normal);
            }
            // a safe hover from 900 to 950, the recovery at 951
            let mode = if (900..=950).contains(&m) {
                Mode::SafeHover
            } else {
                Mode::Normal
            };
            s.supervisor(t, mode);
            let o = c.step(&s.inputs(t), t);
            faults_seen |= o.faults;
            with_walls += (o.state.n_segments > 0) as u32;
            ramp_resets += (m == 561 && o.out.ramp == 0.0) as u32;
            joy += o.joystick.is_some() as u32;
        }
    });
    assert_eq!(n, 0, "{n} heap operations in 10 000 steps");
    // the run went through every path
    let all = fault::DEVICE_STALE
        | fault::INPUT_IMPLAUSIBLE
        | fault::LASER_STALE
        | fault::VEHICLE_STALE
        | fault::TRAJECTORY_STALE;
    assert_eq!(faults_seen, all, "fault bits seen {faults_seen:#x}");
    assert!(with_walls > 5_000, "only {with_walls} steps with walls");
    assert!(with_walls < 9_000, "the stale map was still rendered");
    assert_eq!(ramp_resets, 10, "the force ramp restarted after each gap");
    assert_eq!(joy, 10_000, "anchored at the first step");
}
