//! The haptic process's policy, on [`HapticCycle::step`] with a fake clock:
//! freshness and plausibility of each input, the fallbacks, (re-)anchoring
//! of (3), the device's force ramp after a gap, and the fault bits.

mod common;

use common::norm3;
use common::samples::{Samples, P_NS, X0};
use haptic::{HapticCycle, HapticParams, HapticStepOut, DEVICE_RAMP_RESET_NS};
use ipc_types::{fault, max_age::haptic as max_age, Aged, Mode, VehicleState};

/// An arbitrary start of the fake clock \[ns\].
const T0: u64 = 1_000_000_000_000;

/// x_r equal to x_d within `tol` \[m\] on every axis.
fn assert_near(x_r: [f64; 3], x_d: [f64; 3], tol: f64) {
    let ok = x_r.iter().zip(x_d.iter()).all(|(a, b)| (a - b).abs() < tol);
    assert!(ok, "x_r {x_r:?} vs x_d {x_d:?}");
}

fn unanchored() -> HapticCycle {
    HapticCycle::unanchored(HapticParams::default())
}

/// `n` cycles with every input fresh and the handle at `q`, from `t0`
/// (exclusive); returns the last time and output.
fn run_fresh(
    c: &mut HapticCycle,
    s: &mut Samples,
    t0: u64,
    n: u64,
    q: [f64; 3],
    x: [f64; 3],
) -> (u64, HapticStepOut) {
    let mut last = None;
    let mut t = t0;
    for k in 1..=n {
        t = t0 + k * P_NS;
        s.all_fresh(t, q, x, X0);
        last = Some(c.step(&s.inputs(t), t));
    }
    (t, last.expect("n > 0"))
}

#[test]
fn no_setpoint_before_the_mapping_is_anchored_then_x_r_is_x_d() {
    let mut c = unanchored();
    let mut s = Samples::new();
    s.device(T0, [0.0; 3]); // a device, but no vehicle feedback yet
    let o = c.step(&s.inputs(T0), T0);
    assert_eq!(
        o.faults,
        fault::VEHICLE_STALE | fault::TRAJECTORY_STALE | fault::LASER_STALE
    );
    assert!(
        o.joystick.is_none(),
        "x_r published before it means anything"
    );
    assert!(!c.anchored());
    assert!(o.command.force_n.iter().all(|f| f.is_finite()));
    // the first fresh feedback anchors x_r on x_d for the handle (q_m = 5 mm)
    let t1 = T0 + P_NS;
    let x_d = [1.0, 2.0, -1.5];
    s.device(t1, [0.005, 0.0, 0.0]);
    s.feedback(t1, X0, x_d);
    let o = c.step(&s.inputs(t1), t1);
    assert!(c.anchored());
    let j = o.joystick.expect("setpoint");
    assert_near(j.x_r_m, x_d, 1e-12);
    assert_eq!(j.device_ok, 1);
}

#[test]
fn before_the_trajectory_runs_it_anchors_on_the_vehicle() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let x = [3.0, -2.0, -1.0];
    s.device(T0, [0.0; 3]);
    s.vehicle(T0, x);
    let o = c.step(&s.inputs(T0), T0);
    assert_eq!(o.faults & fault::TRAJECTORY_STALE, fault::TRAJECTORY_STALE);
    assert_eq!(o.joystick.expect("setpoint").x_r_m, x);
    // no device: no anchoring (the handle's position is unknown)
    let mut c = unanchored();
    let mut s = Samples::new();
    s.feedback(T0, x, x);
    assert!(c.step(&s.inputs(T0), T0).joystick.is_none());
    assert!(!c.anchored());
}

#[test]
fn restore_anchors_on_a_fresh_plausible_vehicle_position_only() {
    let p = HapticParams::default();
    let x = [3.0, -2.0, -1.0];
    let v = VehicleState {
        t_ns: T0,
        seq: 1,
        x_m: x,
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        ..VehicleState::zeroed()
    };
    let c = HapticCycle::restore(p, Aged::at(Some(&v), T0 + 10 * P_NS));
    assert!(c.anchored());
    assert_eq!(c.haptic_loop().mapping().x_c(), x);
    // published from the first step, even without a device
    let mut c = c;
    let o = c.step(&Samples::new().inputs(T0), T0);
    let j = o.joystick.expect("setpoint");
    assert_eq!((j.x_r_m, j.device_ok), (x, 0));
    // too old, implausible, or none: anchored later
    let old = T0 + max_age::FEEDBACK_NS + 1;
    assert!(!HapticCycle::restore(p, Aged::at(Some(&v), old)).anchored());
    let bad = VehicleState {
        x_m: [f64::NAN, 0.0, 0.0],
        ..v
    };
    assert!(!HapticCycle::restore(p, Aged::at(Some(&bad), T0)).anchored());
    assert!(!HapticCycle::restore(p, None).anchored());
}

#[test]
fn fresh_inputs_give_the_reference_and_a_ramped_force() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.01, 0.0, 0.0]; // 1 cm forward, inside the 2 cm sphere
                              // the vehicle lags 0.4 m behind x_d: F_err (12) pulls the hand back
    let x = [X0[0] - 0.4, X0[1], X0[2]];
    // anchored with the handle centred, then moved
    let (t, first) = run_fresh(&mut c, &mut s, T0, 1, [0.0; 3], x);
    assert_eq!(first.command.force_n, [0.0; 3], "the ramp starts at zero");
    let (_, o) = run_fresh(&mut c, &mut s, t, 1_500, q, x);
    assert_eq!(o.faults, fault::LASER_STALE, "no map yet");
    let joy = o.joystick.expect("setpoint");
    assert_eq!(joy.device_ok, 1);
    assert_eq!(joy.in_sphere, 1);
    assert_eq!(joy.q_m, q);
    // (3): x_r = K_m q_m + x_c = 25 · 0.01 m north of the start
    assert_eq!(HapticParams::default().k_m, [25.0; 3]);
    assert!(
        (joy.x_r_m[0] - (X0[0] + 0.25)).abs() < 1e-9,
        "{:?}",
        joy.x_r_m
    );
    assert_eq!(o.state.feedback_ok, 1);
    assert_eq!(o.state.q_m, q);
    assert!(o.state.f_err_n[0] < -1.0, "F_err {:?}", o.state.f_err_n);
    // 1.5 s: the 1 s ramp is complete; the force is finite and bounded
    let f = norm3(o.command.force_n);
    assert!(f > 0.5 && f <= 8.0 + 1e-9, "{:?}", o.command.force_n);
    assert_eq!(o.state.force_n, o.command.force_n);
    assert_eq!(o.out.force_n, o.command.force_n);
    assert_eq!(o.command.t_ns, 0, "stamps are the publisher's");
}

#[test]
fn the_device_is_stale_one_nanosecond_past_its_limit() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let (t, _) = run_fresh(&mut c, &mut s, T0, 10, [0.0; 3], X0);
    s.feedback(t + max_age::DEVICE_NS, X0, X0);
    s.wall(t + max_age::DEVICE_NS, 1.2);
    let at = |c: &mut HapticCycle, s: &Samples, now| c.step(&s.inputs(now), now).faults;
    assert_eq!(at(&mut c, &s, t + max_age::DEVICE_NS), 0);
    assert_eq!(
        at(&mut c, &s, t + max_age::DEVICE_NS + 1),
        fault::DEVICE_STALE
    );
}

#[test]
fn stale_device_gives_zero_force_and_device_not_ok_then_resumes_or_ramps_in() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.01, 0.0, 0.0];
    let x = [X0[0] - 0.4, X0[1], X0[2]];
    let (t, o) = run_fresh(&mut c, &mut s, T0, 1_500, q, x);
    let f_full = norm3(o.command.force_n);
    assert!(f_full > 0.5);
    // the handle moving: ẋ_r (3) follows q̇_m
    let t = t + P_NS;
    s.device_v(t, q, [0.02, 0.0, 0.0]);
    s.feedback(t, x, X0);
    let o = c.step(&s.inputs(t), t);
    let joy = o.joystick.expect("setpoint");
    assert!(joy.xd_r_mps[0] > 0.4, "ẋ_r {:?}", joy.xd_r_mps);
    let x_r = joy.x_r_m;
    // the device stops reporting: one period past the limit its last sample
    // is stale
    let t1 = t + max_age::DEVICE_NS + P_NS;
    s.feedback(t1, x, X0);
    let o = c.step(&s.inputs(t1), t1);
    assert_eq!(o.faults & fault::DEVICE_STALE, fault::DEVICE_STALE);
    assert_eq!(o.command.force_n, [0.0; 3]);
    assert_eq!(o.state.force_n, [0.0; 3]);
    let joy = o.joystick.expect("setpoint published with device_ok = 0");
    assert_eq!(joy.device_ok, 0);
    assert_eq!(joy.x_r_m, x_r, "x_r held");
    assert_eq!(joy.xd_r_mps, [0.0; 3]);
    assert_eq!(joy.q_m, q, "the last handle position");
    // NaN from the device: the same, never a NaN force
    let t2 = t1 + P_NS;
    s.all_fresh(t2, [f64::NAN, 0.0, 0.0], x, X0);
    let o = c.step(&s.inputs(t2), t2);
    assert_eq!(
        o.faults & (fault::INPUT_IMPLAUSIBLE | fault::DEVICE_STALE),
        fault::INPUT_IMPLAUSIBLE
    );
    assert_eq!(o.command.force_n, [0.0; 3]);
    assert_eq!(o.joystick.expect("setpoint").device_ok, 0);
    // back after a short gap: the force resumes at once (the gravity
    // compensation must not drop out at every late sample)
    let t3 = t2 + P_NS;
    s.all_fresh(t3, q, x, X0);
    let o = c.step(&s.inputs(t3), t3);
    assert_eq!(o.joystick.expect("setpoint").device_ok, 1);
    let f = norm3(o.command.force_n);
    assert!((f - f_full).abs() < 0.1 * f_full, "{:?}", o.command.force_n);
}

/// Stale for `n` cycles after a ramped-in 1.5 s, then back: the force of
/// the first cycle back.
fn force_after_a_gap_of(n: u64) -> f64 {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.01, 0.0, 0.0];
    let x = [X0[0] - 0.4, X0[1], X0[2]];
    let (t, _) = run_fresh(&mut c, &mut s, T0, 1_500, q, x);
    // stale from one period past the limit on
    let t_stale = t + max_age::DEVICE_NS + P_NS;
    let mut tk = t_stale;
    for k in 0..n {
        tk = t_stale + k * P_NS;
        s.feedback(tk, x, X0);
        let o = c.step(&s.inputs(tk), tk);
        assert_eq!(o.faults, fault::DEVICE_STALE | fault::LASER_STALE);
        assert_eq!(o.command.force_n, [0.0; 3]);
    }
    let t4 = tk + P_NS;
    s.all_fresh(t4, q, x, X0);
    let o = c.step(&s.inputs(t4), t4);
    assert_eq!(o.joystick.expect("setpoint").device_ok, 1);
    norm3(o.command.force_n)
}

#[test]
fn a_device_gone_for_the_ramp_reset_time_ramps_in_again_a_shorter_gap_resumes() {
    // stale at 0, 1, …, n−1 ms: the ramp restarts once a stale cycle is
    // DEVICE_RAMP_RESET_NS after the first
    let n_reset = DEVICE_RAMP_RESET_NS / P_NS + 1;
    let short = force_after_a_gap_of(n_reset - 1);
    assert!(short > 0.5, "a gap shorter than the reset lost the force");
    let long = force_after_a_gap_of(n_reset);
    assert!(long < 0.05, "no ramp after a long gap: {long}");
    assert!(force_after_a_gap_of(250) < 0.05);
}

#[test]
fn stale_feedback_fades_f_err_out_and_the_operator_still_flies() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.0; 3];
    let x = [X0[0] - 0.4, X0[1], X0[2]];
    let (t, o) = run_fresh(&mut c, &mut s, T0, 1_200, q, x);
    let f0 = norm3(o.state.f_err_n);
    assert!(f0 > 1.0);
    // x_d and x stop arriving (older than FEEDBACK_NS); the device keeps on
    let mut f_last = f0;
    let t_stale = t + max_age::FEEDBACK_NS + P_NS;
    for k in 0..2_000u64 {
        let tk = t_stale + k * P_NS;
        s.device(tk, q);
        s.supervisor(tk, Mode::Normal);
        let o = c.step(&s.inputs(tk), tk);
        assert_eq!(
            o.faults,
            fault::TRAJECTORY_STALE | fault::VEHICLE_STALE | fault::LASER_STALE
        );
        assert_eq!(o.state.feedback_ok, 0);
        assert_eq!(
            o.joystick.expect("setpoint").device_ok,
            1,
            "the operator still flies"
        );
        let f = norm3(o.state.f_err_n);
        assert!(f <= f_last + 1e-12, "F_err grew while fading");
        f_last = f;
    }
    assert!(f_last < 1e-9, "F_err not faded out after 2 s: {f_last}");
}

#[test]
fn one_stale_feedback_input_is_enough_to_fade() {
    for stale_vehicle in [true, false] {
        let mut c = unanchored();
        let mut s = Samples::new();
        let x = [X0[0] - 0.4, X0[1], X0[2]];
        let (t, _) = run_fresh(&mut c, &mut s, T0, 1_200, [0.0; 3], x);
        let mut o = None;
        for k in 1..=400u64 {
            let tk = t + max_age::FEEDBACK_NS + k * P_NS;
            s.device(tk, [0.0; 3]);
            if stale_vehicle {
                s.setpoint(tk, X0, Mode::Normal);
            } else {
                s.vehicle(tk, x);
            }
            o = Some(c.step(&s.inputs(tk), tk));
        }
        let o = o.expect("steps");
        let bit = if stale_vehicle {
            fault::VEHICLE_STALE
        } else {
            fault::TRAJECTORY_STALE
        };
        assert_eq!(o.faults, bit | fault::LASER_STALE);
        assert_eq!(o.state.feedback_ok, 0);
        assert!(norm3(o.state.f_err_n) < 1e-9, "{:?}", o.state.f_err_n);
    }
}

#[test]
fn walls_from_a_fresh_map_none_from_a_stale_or_implausible_one() {
    let mut c = unanchored();
    let mut s = Samples::new();
    s.wall(T0, 1.2);
    s.all_fresh(T0, [0.0; 3], X0, X0);
    let o = c.step(&s.inputs(T0), T0);
    assert_eq!(o.faults, 0);
    assert!(o.state.n_segments > 0, "no wall rendered");
    // at its limit it is still shown
    let t = T0 + max_age::OBSTACLE_MAP_NS;
    s.all_fresh(t, [0.0; 3], X0, X0);
    let o = c.step(&s.inputs(t), t);
    assert_eq!(o.faults, 0);
    assert!(o.state.n_segments > 0);
    // the map is now older than its limit: nothing rendered
    let t1 = T0 + max_age::OBSTACLE_MAP_NS + 1;
    s.all_fresh(t1, [0.0; 3], X0, X0);
    let o = c.step(&s.inputs(t1), t1);
    assert_eq!(o.faults, fault::LASER_STALE);
    assert_eq!(o.state.n_segments, 0, "an old map is still rendered");
    // a new map is rendered again
    let t2 = t1 + P_NS;
    s.wall(t2, 1.2);
    s.all_fresh(t2, [0.0; 3], X0, X0);
    let o = c.step(&s.inputs(t2), t2);
    assert_eq!(o.faults, 0);
    assert!(o.state.n_segments > 0);
    // an implausible map (more points than beams): nothing, and the fault
    let t3 = t2 + P_NS;
    s.bad_map(t3);
    s.all_fresh(t3, [0.0; 3], X0, X0);
    let o = c.step(&s.inputs(t3), t3);
    assert_eq!(o.faults, fault::INPUT_IMPLAUSIBLE);
    assert_eq!(o.state.n_segments, 0);
    assert!(!haptic::obstacle_map_ok(s.map.as_deref().expect("map")));
}

#[test]
fn a_wall_the_handle_pushes_into_is_felt_through_the_step() {
    // x_d at X0, a wall 1 m north: in the joystick frame (10) at
    // 1 m / K_m = 4 cm. The handle 5 mm beyond it: F_ob (11) pushes back.
    let p = HapticParams {
        ramp_s: 0.0,
        ..HapticParams::default()
    };
    let mut c = HapticCycle::new(p, X0);
    let mut s = Samples::new();
    let mut o = None;
    for k in 0..400u64 {
        let t = T0 + k * P_NS;
        if k % 25 == 0 {
            s.wall(t, 1.0);
        }
        // the handle moves slowly to 4.5 cm north
        let qx = (k as f64 * 0.0002).min(0.045);
        s.all_fresh(t, [qx, 0.0, 0.0], X0, X0);
        o = Some(c.step(&s.inputs(t), t));
    }
    let o = o.expect("steps");
    assert_eq!(o.state.contact, 1);
    assert!(o.state.f_ob_n[0] < -3.0, "F_ob {:?}", o.state.f_ob_n);
    assert!(o.state.q_proxy_m[0] < 0.0401, "{:?}", o.state.q_proxy_m);
}

#[test]
fn leaving_safe_hover_reanchors_x_r_on_x_d_and_a_trajectory_glitch_does_not() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.01, 0.005, 0.0];
    let (t, o) = run_fresh(&mut c, &mut s, T0, 10, q, X0);
    let x_r0 = o.joystick.expect("setpoint").x_r_m;
    // the trajectory's own brief fallback (its setpoint's mode flips while
    // the supervisor stays Normal) does NOT re-anchor
    let far = [X0[0] + 0.3, X0[1], X0[2]];
    let mut o = None;
    for (k, m) in [Mode::SafeHover, Mode::Normal].into_iter().enumerate() {
        let tk = t + (k as u64 + 1) * P_NS;
        s.device(tk, q);
        s.vehicle(tk, far);
        s.setpoint(tk, far, m);
        s.supervisor(tk, Mode::Normal);
        o = Some(c.step(&s.inputs(tk), tk));
    }
    assert_eq!(
        o.expect("steps").joystick.expect("setpoint").x_r_m,
        x_r0,
        "re-anchored on a trajectory glitch"
    );
    let t = t + 2 * P_NS;
    // safe hover: the vehicle was held and pushed 0.7 m east meanwhile
    let x_d = [X0[0], X0[1] + 0.7, X0[2]];
    let t1 = t + P_NS;
    s.device(t1, q);
    s.vehicle(t1, x_d);
    s.setpoint(t1, x_d, Mode::SafeHover);
    s.supervisor(t1, Mode::SafeHover);
    let before = c.step(&s.inputs(t1), t1).joystick.expect("setpoint").x_r_m;
    assert!(
        (before[1] - x_d[1]).abs() > 0.5,
        "x_r would jump: {before:?}"
    );
    // back to normal: x_r = x_d for the current handle, no jump
    let t2 = t1 + P_NS;
    s.device(t2, q);
    s.vehicle(t2, x_d);
    s.setpoint(t2, x_d, Mode::SafeHover); // the trajectory still in hover
    s.supervisor(t2, Mode::Normal);
    let after = c.step(&s.inputs(t2), t2).joystick.expect("setpoint").x_r_m;
    assert_near(after, x_d, 1e-9);
}

#[test]
fn the_mode_before_a_stale_supervisor_state_counts_and_a_stale_one_is_no_fault() {
    let mut c = unanchored();
    let mut s = Samples::new();
    let q = [0.01, 0.0, 0.0];
    let (t, _) = run_fresh(&mut c, &mut s, T0, 10, q, X0);
    // safe hover, then the supervisor's state goes stale (no fault of this
    // loop) while the vehicle is moved
    let t1 = t + P_NS;
    s.device(t1, q);
    s.feedback(t1, X0, X0);
    s.supervisor(t1, Mode::SafeHover);
    c.step(&s.inputs(t1), t1);
    let x_d = [X0[0], X0[1] + 0.7, X0[2]];
    let t_stale = t1 + max_age::SUPERVISOR_NS + P_NS;
    s.device(t_stale, q);
    s.vehicle(t_stale, x_d);
    s.setpoint(t_stale, x_d, Mode::SafeHover);
    let o = c.step(&s.inputs(t_stale), t_stale);
    assert_eq!(
        o.faults,
        fault::LASER_STALE,
        "a stale supervisor is no fault"
    );
    let held = o.joystick.expect("setpoint").x_r_m;
    assert!(
        (held[1] - x_d[1]).abs() > 0.5,
        "re-anchored on a stale mode"
    );
    // Normal again: the recovery from the last known mode re-anchors
    let t2 = t_stale + P_NS;
    s.device(t2, q);
    s.feedback(t2, x_d, x_d);
    let after = c.step(&s.inputs(t2), t2).joystick.expect("setpoint").x_r_m;
    assert_near(after, x_d, 1e-9);
}

#[test]
fn the_same_inputs_give_the_same_outputs() {
    // deterministic: two cycles fed the same samples agree bit for bit
    let mut a = unanchored();
    let mut b = unanchored();
    let mut s = Samples::new();
    for k in 0..3_000u64 {
        let t = T0 + k * P_NS;
        if k % 25 == 0 {
            s.wall(t, 1.0 + (k % 7) as f32 * 0.01);
        }
        let th = k as f64 * 1e-3;
        if k % 500 < 450 {
            s.all_fresh(t, [0.03 * th.sin(), 0.01 * th.cos(), 0.0], X0, X0);
        }
        let (oa, ob) = (a.step(&s.inputs(t), t), b.step(&s.inputs(t), t));
        assert_eq!(oa.faults, ob.faults);
        assert_eq!(oa.command, ob.command);
        assert_eq!(oa.joystick, ob.joystick);
        assert_eq!(oa.state, ob.state);
        assert_eq!(oa.out, ob.out);
    }
}
