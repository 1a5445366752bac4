//! Issue 18, items 2 and 3: the braking limit. A thin pole between two
//! long walls, pushed into at v_max, with the bounded trajectory generator and a
//! vehicle that follows it through the controller's tilt cone with an
//! attitude lag: the vehicle stays outside r_u of the pole. With the
//! paper's average (8) alone the same vehicle hits the pole (the wall's
//! hundreds of returns dilute the pole's three), which shows the test can
//! fail.

use avoidance::{
    apply_brake_limit, brake_limit, brake_speed, v_ob_with_memory, AvoidParams, BlindMemory,
    Features,
};
use proptest::prelude::*;
use trajectory::{TrajInput, TrajParams, TrajectoryGenerator};

const DT: f64 = 0.005;

#[test]
fn brake_speed_flies_the_latency_then_stops_in_the_distance() {
    let p = AvoidParams::default();
    let (a, tau) = (p.brake_decel_mps2, p.brake_latency_s);
    assert_eq!(brake_speed(0.0, &p), 0.0);
    assert_eq!(brake_speed(-1.0, &p), 0.0);
    for k in 1..200 {
        let l = k as f64 * 0.02;
        let v = brake_speed(l, &p);
        assert!((v * tau + v * v / (2.0 * a) - l).abs() < 1e-12, "{l} {v}");
    }
}

fn features(pts: &[[f64; 2]]) -> Box<Features> {
    let mut f = Box::new(Features::new());
    for (i, xy) in pts.iter().enumerate() {
        f.xy_m[i] = *xy;
    }
    f.n = pts.len();
    f.n_valid = pts.len();
    f
}

#[test]
fn only_approach_to_features_in_the_path_tube_is_limited() {
    let p = AvoidParams::default();
    let r = p.r_u_m + p.brake_buffer_m;
    let m = BlindMemory::EMPTY;
    // corridor walls 0.6 m either side, flown along: no limit
    let walls: Vec<[f64; 2]> = (0..400)
        .flat_map(|i| {
            let x = -2.0 + i as f64 * 0.025;
            [[x, 0.6], [x, -0.6]]
        })
        .collect();
    let f = features(&walls);
    assert_eq!(brake_limit(&f, &m, [0.0; 3], [2.0, 0.0], &p), [2.0, 0.0]);
    // a pole straight ahead at 2 m: the speed toward it is brake_speed(d − R)
    let f = features(&[[2.0, 0.0]]);
    let v = brake_limit(&f, &m, [0.0; 3], [3.0, 0.0], &p);
    assert!((v[0] - brake_speed(2.0 - r, &p)).abs() < 1e-12, "{v:?}");
    assert!(v[1].abs() < 1e-12, "{v:?}");
    // slow enough: unchanged; moving away: unchanged
    assert_eq!(brake_limit(&f, &m, [0.0; 3], [0.5, 0.0], &p), [0.5, 0.0]);
    assert_eq!(brake_limit(&f, &m, [0.0; 3], [-3.0, 0.0], &p), [-3.0, 0.0]);
    // closer than R to a wall, flying along it and away from it: kept
    let wall: Vec<[f64; 2]> = (0..400).map(|i| [-2.0 + i as f64 * 0.025, 0.5]).collect();
    let f = features(&wall);
    let v = brake_limit(&f, &m, [0.0; 3], [1.5, -0.3], &p);
    assert!(v[1] <= -0.3 + 1e-12, "the retreat is kept: {v:?}");
    assert!(v[0] > 1.0, "the motion along the wall is kept: {v:?}");
    // toward that wall: the approach is removed
    let v = brake_limit(&f, &m, [0.0; 3], [0.0, 1.0], &p);
    assert!(v[1] <= 1e-12, "{v:?}");
    // remembered in the blind sector: limits as a seen one does
    let mut mem = Box::new(BlindMemory::EMPTY);
    mem.xy_m[0] = [2.0, 0.0];
    mem.n = 1;
    let none = features(&[]);
    let v = brake_limit(&none, &mem, [0.0; 3], [3.0, 0.0], &p);
    assert!((v[0] - brake_speed(2.0 - r, &p)).abs() < 1e-12, "{v:?}");
}

/// A vehicle following (x_d, v_d, a_d) with the controller's gains, its
/// horizontal acceleration within g tan 35°, through a first-order
/// attitude lag of 0.1 s.
struct Vehicle {
    x: [f64; 2],
    v: [f64; 2],
    a: [f64; 2],
}

impl Vehicle {
    fn step(&mut self, x_d: [f64; 3], v_d: [f64; 3], a_d: [f64; 3]) {
        let a_max = 9.81 * 35f64.to_radians().tan();
        let mut c: [f64; 2] = std::array::from_fn(|i| {
            a_d[i] + 6.25 * (x_d[i] - self.x[i]) + 5.0 * (v_d[i] - self.v[i])
        });
        let n = c[0].hypot(c[1]);
        if n > a_max {
            c = [c[0] * a_max / n, c[1] * a_max / n];
        }
        for (i, ci) in c.iter().enumerate() {
            self.a[i] += (ci - self.a[i]) * DT / 0.1;
            self.v[i] += self.a[i] * DT;
            self.x[i] += self.v[i] * DT;
        }
    }
}

/// Pushes at v_max along `dir_rad` from the origin for 6 s into a corridor
/// of long walls at y = ±`wall_y` with a 2 cm pole at `pole`; returns the
/// vehicle's least clearance to the pole's surface and to the walls.
fn fly(pole: [f64; 2], wall_y: f64, dir_rad: f64, brake: bool) -> (f64, f64) {
    let tp = TrajParams::default();
    let ap = AvoidParams::default();
    let r_pole = 0.02;
    // a corridor: the walls at ±wall_y, a return every 4 cm
    let mut pts: Vec<[f64; 2]> = (0..450)
        .flat_map(|i| {
            let x = -3.0 + i as f64 * 0.04;
            [[x, wall_y], [x, -wall_y]]
        })
        .collect();
    // the pole's three returns on the side facing the start
    let back = (-pole[1]).atan2(-pole[0]);
    for k in -1..=1 {
        let b = back + k as f64 * 0.5;
        pts.push([pole[0] + r_pole * b.cos(), pole[1] + r_pole * b.sin()]);
    }
    let f = features(&pts);
    let mem = BlindMemory::EMPTY;
    let mut g = TrajectoryGenerator::new(tp, [0.0, 0.0, -1.0], 0.0);
    let mut out = g.output();
    let mut veh = Vehicle {
        x: [0.0; 2],
        v: [0.0; 2],
        a: [0.0; 2],
    };
    let (mut c_pole, mut c_wall) = (f64::INFINITY, f64::INFINITY);
    let u = [dir_rad.cos(), dir_rad.sin()];
    for k in 1..=1200 {
        let t = k as f64 * DT;
        let vo = v_ob_with_memory(&f, &mem, out.x_d, &ap).v_ob;
        let vo = if brake {
            let push = out.xr_hat_dot;
            apply_brake_limit(&f, &mem, [veh.x[0], veh.x[1], -1.0], push, vo, &ap)
        } else {
            vo
        };
        let s = tp.v_max_mps * t;
        out = g.step(
            &TrajInput {
                x_r: [s * u[0], s * u[1], -1.0],
                xd_r: [tp.v_max_mps * u[0], tp.v_max_mps * u[1], 0.0],
                v_ob: vo,
                ..Default::default()
            },
            DT,
        );
        veh.step(out.x_d, out.v_d, out.a_d);
        let dp = (veh.x[0] - pole[0]).hypot(veh.x[1] - pole[1]) - r_pole;
        c_pole = c_pole.min(dp);
        c_wall = c_wall.min(wall_y - veh.x[1].abs());
    }
    (c_pole, c_wall)
}

#[test]
fn a_thin_pole_beside_a_long_wall_stops_the_vehicle() {
    let ap = AvoidParams::default();
    let (paper, _) = fly([4.0, 0.0], 1.0, 0.0, false);
    assert!(
        paper < ap.r_u_m,
        "the paper's average alone keeps {paper} m: the test would not fail"
    );
    let (c, w) = fly([4.0, 0.0], 1.0, 0.0, true);
    assert!(c >= ap.r_u_m, "pole clearance {c} m < r_u");
    assert!(w >= ap.r_u_m, "wall clearance {w} m < r_u");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Any pole ahead within ±0.2 m of the corridor's axis, any corridor
    /// 2 to 3 m wide, any push direction within 11° of the axis: the
    /// vehicle keeps r_u from the pole and the walls.
    #[test]
    fn the_vehicle_keeps_r_u_from_a_pole_beside_a_wall(
        px in 2.0f64..8.0,
        py in -0.2f64..0.2,
        wall_y in 1.0f64..1.5,
        dir in -0.2f64..0.2,
    ) {
        let ap = AvoidParams::default();
        let (c, w) = fly([px, py], wall_y, dir, true);
        prop_assert!(c >= ap.r_u_m, "pole clearance {c} m");
        prop_assert!(w >= ap.r_u_m, "wall clearance {w} m");
    }
}

/// The spike filter never drops a return the vehicle could reach before it
/// stops (a thin pole may give one return); farther, a lone return is
/// still a spike.
#[test]
fn the_spike_filter_keeps_a_lone_return_within_reach() {
    use avoidance::{project_scan, ScanGeometry};
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let lone = |mm: u32| {
        let mut r = vec![10_000u32; geom.n];
        r[geom.n / 2] = mm;
        let mut f = Box::new(Features::new());
        let st = project_scan(
            &r,
            &geom,
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0, 0.0],
            &p,
            &mut f,
        );
        (st.n_spike, f.xy_m[geom.n / 2])
    };
    let (spikes, xy) = lone(1500);
    assert_eq!(spikes, 0, "a lone return at 1.5 m is a feature");
    assert!((xy[0].hypot(xy[1]) - 1.5).abs() < 1e-9, "{xy:?}");
    let (spikes, xy) = lone(2400);
    assert_eq!(spikes, 0, "{xy:?}");
    let (spikes, xy) = lone(5000);
    assert_eq!(spikes, 1, "beyond reach a lone return is a spike");
    assert!(xy[0].is_nan());
}
