//! Issue 18, item 1: a reference the airframe can fly. Whatever the
//! operator, avoidance and the modes ask, the published setpoint keeps
//! |ẋ_d| ≤ v_max and |ẍ_d| ≤ a_ref_max, and x_d integrates ẋ_d (no jump
//! outside a safe-hover entry, which re-bases x_d onto the vehicle).

use proptest::prelude::*;
use trajectory::{TrajInput, TrajParams, TrajectoryGenerator};

const DT: f64 = 0.005;

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// A pillar behind the vehicle pushes along the operator's push: Eq. (6)
/// as printed flies v_max + |v_ob|; the bounded reference v_max.
#[test]
fn repulsion_never_speeds_the_push_past_v_max() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    let mut peak: f64 = 0.0;
    for k in 1..=1000 {
        let t = k as f64 * DT;
        let o = g.step(
            &TrajInput {
                x_r: [p.v_max_mps * t + 5.0, 0.0, -1.0],
                xd_r: [p.v_max_mps, 0.0, 0.0],
                v_ob: [1.0, 0.3, 0.0],
                ..Default::default()
            },
            DT,
        );
        peak = peak.max(norm(o.v_d));
    }
    assert!(peak <= p.v_max_mps + 1e-9, "|v_d| reached {peak} m/s");
    assert!(
        peak > p.v_max_mps - 1e-3,
        "the push still flies v_max: {peak}"
    );
}

/// A pole entering d* (v_ob jumps from 0 to −6 m/s): Eq. (6) as printed
/// asks for k_ob·6 = 120 m/s²; the bounded reference at most a_ref_max.
#[test]
fn a_sudden_repulsion_is_followed_within_the_tilt_cone() {
    let p = TrajParams::default();
    let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
    let mut peak: f64 = 0.0;
    for k in 1..=400 {
        let t = k as f64 * DT;
        let o = g.step(
            &TrajInput {
                x_r: [p.v_max_mps * t, 0.0, -1.0],
                xd_r: [p.v_max_mps, 0.0, 0.0],
                v_ob: if k > 200 { [-6.0, 0.0, 0.0] } else { [0.0; 3] },
                ..Default::default()
            },
            DT,
        );
        peak = peak.max(norm(o.a_d));
    }
    assert!(peak <= p.a_ref_max_mps2 + 1e-9, "|a_d| reached {peak} m/s²");
    assert!(peak > p.a_ref_max_mps2 - 1e-6, "{peak}");
}

fn v3s(m: f64) -> impl Strategy<Value = [f64; 3]> {
    [-m..m, -m..m, -m..m]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn every_output_is_flyable(
        segs in prop::collection::vec(
            (v3s(30.0), v3s(12.0), any::<bool>(), 0u8..8, 1usize..60),
            1..30,
        ),
    ) {
        let p = TrajParams::default();
        let mut g = TrajectoryGenerator::new(p, [0.0, 0.0, -1.0], 0.0);
        let mut prev = g.output();
        for (x_r, v_ob, hold, mode, n) in segs {
            for _ in 0..n {
                let safe_hover = mode == 0;
                let o = g.step(
                    &TrajInput {
                        x_r,
                        v_ob: [v_ob[0], v_ob[1], 0.0],
                        hold_translation: hold,
                        safe_hover,
                        x_vehicle: prev.x_d,
                        ..Default::default()
                    },
                    DT,
                );
                prop_assert!(norm(o.v_d) <= p.v_max_mps * (1.0 + 1e-12), "{o:?}");
                prop_assert!(norm(o.a_d) <= p.a_ref_max_mps2 * (1.0 + 1e-9), "{o:?}");
                let entry = safe_hover && !prev.safe_hover;
                if !entry {
                    for i in 0..3 {
                        let step = o.x_d[i] - prev.x_d[i] - o.v_d[i] * DT;
                        prop_assert!(step.abs() < 1e-9, "x_d jumped by {step} m: {o:?}");
                        let acc = o.v_d[i] - prev.v_d[i] - o.a_d[i] * DT;
                        prop_assert!(acc.abs() < 1e-9, "v_d jumped by {acc} m/s");
                    }
                }
                prev = o;
            }
        }
    }
}
