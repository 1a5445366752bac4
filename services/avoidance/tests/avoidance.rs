//! Physical properties of §4.2 projection, Eqs. (7)(8)(23) and the §4.3
//! blind-spot rule.

use avoidance::{
    chi, project_scan, v_ob, AvoidParams, BlindSpot, Features, ScanGeometry, MAX_BEAMS,
};
use haptop_core::{beam_body_frd, UnitQuaternion, Vector3};
use proptest::prelude::*;

const DEG: f64 = std::f64::consts::PI / 180.0;

fn quat(roll: f64, pitch: f64, yaw: f64) -> (UnitQuaternion<f64>, [f64; 4]) {
    let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    (q, [q.w, q.i, q.j, q.k])
}

/// A vertical wall `n·p = c` (n horizontal, unit).
#[derive(Clone, Copy)]
struct Wall {
    n: [f64; 2],
    c: f64,
}

/// Synthetic Hokuyo scan of vertical walls and the floor z = 0, seen from
/// `pos` with attitude `q`. Returns the ranges [mm] (1 = error code for no
/// echo within 30 m) and the exact hit points.
fn synth_scan(
    geom: &ScanGeometry,
    pos: Vector3<f64>,
    q: &UnitQuaternion<f64>,
    walls: &[Wall],
    floor: bool,
) -> (Vec<u32>, Vec<Option<Vector3<f64>>>) {
    let mut ranges = Vec::with_capacity(geom.n);
    let mut hits = Vec::with_capacity(geom.n);
    for i in 0..geom.n {
        let d = q * beam_body_frd(1.0, geom.angle_rad(i));
        let mut t = f64::INFINITY;
        for w in walls {
            let den = w.n[0] * d.x + w.n[1] * d.y;
            if den.abs() > 1e-12 {
                let ti = (w.c - (w.n[0] * pos.x + w.n[1] * pos.y)) / den;
                if ti > 0.0 {
                    t = t.min(ti);
                }
            }
        }
        if floor && d.z > 1e-12 {
            t = t.min(-pos.z / d.z);
        }
        if t <= 30.0 {
            let mm = (t * 1000.0).round() as u32;
            ranges.push(mm);
            // The point the sensor's integer range actually describes.
            hits.push(Some(pos + d * (f64::from(mm) * 1e-3)));
        } else {
            ranges.push(1);
            hits.push(None);
        }
    }
    (ranges, hits)
}

// ---------------------------------------------------------------- projection

/// A known scan, with rotation (yaw 30°, pitch 4°, roll −3°) and translation,
/// lands on the known wall x = 5 m within 1 mm; floor returns are rejected.
#[test]
fn projection_lands_on_known_wall_within_1mm() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let pos = Vector3::new(2.0, -1.0, -1.0);
    let (q, wxyz) = quat(-3.0 * DEG, 4.0 * DEG, 30.0 * DEG);
    let wall = Wall {
        n: [1.0, 0.0],
        c: 5.0,
    };
    let (ranges, hits) = synth_scan(&geom, pos, &q, &[wall], true);
    let mut f = Box::new(Features::new());
    let st = project_scan(&ranges, &geom, [pos.x, pos.y, pos.z], wxyz, &p, &mut f);
    assert!(!st.scan_fault);
    assert_eq!(f.n, MAX_BEAMS);
    let total = st.n_valid + st.n_error + st.n_out_of_range + st.n_ground + st.n_spike;
    assert_eq!(total as usize, geom.n, "every beam counted once");
    assert!(st.n_valid > 300, "only {} wall features", st.n_valid);
    assert!(
        st.n_ground > 50,
        "the nose-up pitch puts rear beams on the floor"
    );
    let mut worst: f64 = 0.0;
    for (i, xy) in f.xy_m.iter().enumerate() {
        if xy[0].is_nan() {
            continue;
        }
        assert!((xy[0] - 5.0).abs() < 1e-3, "beam {i} at x = {} m", xy[0]);
        let h = hits[i].expect("a feature needs a return");
        assert!(h.z < -0.15, "beam {i} hit the floor but was kept");
        let e = (xy[0] - h.x).hypot(xy[1] - h.y);
        worst = worst.max((xy[0] - 5.0).abs());
        assert!(e < 1e-9, "beam {i} projected {e} m off its hit point");
    }
    assert!(worst < 1e-3);
    assert_eq!(f.iter_valid().count(), st.n_valid as usize);
    assert_eq!(f.n_valid, st.n_valid as usize);
}

/// A vehicle pitched 10° nose-down 1 m above a floor: every floor return is
/// rejected; with a wall 3 m ahead, the wall returns are kept.
#[test]
fn ground_returns_rejected_when_tilted() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let pos = Vector3::new(0.0, 0.0, -1.0);
    let (q, wxyz) = quat(0.0, -10.0 * DEG, 0.0);

    // Floor only.
    let (ranges, hits) = synth_scan(&geom, pos, &q, &[], true);
    let floor_hits = hits.iter().filter(|h| h.is_some()).count();
    assert!(floor_hits > 300, "test setup: {floor_hits} floor hits");
    let mut f = Box::new(Features::new());
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_valid, 0, "a floor return was taken for a wall");
    assert_eq!(st.n_ground as usize, floor_hits);
    assert_eq!(f.iter_valid().count(), 0);

    // Same without the tilt: the level scan plane never meets the floor.
    let (ql, wxyz_l) = quat(0.0, 0.0, 0.0);
    let (ranges_l, _) = synth_scan(&geom, pos, &ql, &[], true);
    let st = project_scan(&ranges_l, &geom, [0.0, 0.0, -1.0], wxyz_l, &p, &mut f);
    assert_eq!(st.n_ground, 0);
    assert_eq!(st.n_error as usize, geom.n);

    // Floor plus a wall 2 m to the east (parallel to the heading): the
    // forward beams go to the floor (rejected), the sideways ones to the wall
    // (kept).
    let wall = Wall {
        n: [0.0, 1.0],
        c: 2.0,
    };
    let (ranges, hits) = synth_scan(&geom, pos, &q, &[wall], true);
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    let expected_wall = hits.iter().flatten().filter(|h| h.z < -0.15).count();
    assert!(expected_wall > 50);
    assert_eq!(st.n_valid as usize, expected_wall);
    assert!(st.n_ground > 100, "only {} floor returns", st.n_ground);
    for xy in f.iter_valid() {
        assert!((xy[1] - 2.0).abs() < 1e-3, "feature at y = {}", xy[1]);
    }
}

fn small_geom(n: usize) -> ScanGeometry {
    ScanGeometry {
        n,
        angle_min_rad: -(n as f64 - 1.0) * 0.5 * DEG,
        angle_increment_rad: DEG,
    }
}

/// Error codes (< 20 mm) and ranges outside [23 mm, 30 m] are rejected.
#[test]
fn error_codes_and_out_of_range_rejected() {
    // the filter alone: no range kept from it (`spike_keep_within_m` has
    // its own test in `braking.rs`)
    let p = AvoidParams {
        spike_keep_within_m: 0.0,
        ..AvoidParams::default()
    };
    let geom = small_geom(40);
    let mut ranges = vec![2000u32; 40];
    for (i, r) in ranges.iter_mut().enumerate().take(20) {
        *r = i as u32; // 0..=19: error codes
    }
    // 20 mm and 22 mm: too close; 30 001 mm and 65 533 mm: too far.
    ranges[20] = 20;
    ranges[21] = 22;
    ranges[22] = 30_001;
    ranges[23] = 65_533;
    ranges[24] = 23; // shortest valid
    ranges[25] = 30_000; // longest valid
    let (_, wxyz) = quat(0.0, 0.0, 0.0);
    let mut f = Box::new(Features::new());
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_error, 20);
    assert_eq!(st.n_out_of_range, 4);
    // 24 (23 mm, between invalid 65 533 mm and 30 m) is a lone close return:
    // a spike. 25 (30 m) is far, not a spike. 26..40 are the 2 m arc.
    assert_eq!(st.n_spike, 1);
    assert_eq!(st.n_valid, 1 + 14);
    for i in 0..25 {
        assert!(f.xy_m[i][0].is_nan(), "beam {i} should be rejected");
    }
    assert!((f.xy_m[25][0].hypot(f.xy_m[25][1]) - 30.0).abs() < 1e-9);
}

/// A lone return 4 m in front of a 5 m wall is a spike; two adjacent
/// returns are an object and are kept; a lone return in empty space is a spike.
#[test]
fn lone_spike_rejected_two_return_object_kept() {
    // the filter alone (see above)
    let p = AvoidParams {
        spike_keep_within_m: 0.0,
        ..AvoidParams::default()
    };
    let geom = small_geom(21);
    let (_, wxyz) = quat(0.0, 0.0, 0.0);
    let mut f = Box::new(Features::new());

    let mut ranges = vec![5000u32; 21];
    ranges[10] = 1000;
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_spike, 1);
    assert_eq!(st.n_valid, 20);
    assert!(f.xy_m[10][0].is_nan());

    ranges[11] = 1000;
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_spike, 0);
    assert_eq!(st.n_valid, 21);
    for i in [10, 11] {
        let r = f.xy_m[i][0].hypot(f.xy_m[i][1]);
        assert!((r - 1.0).abs() < 1e-9, "object beam {i} at {r} m");
    }

    // A small jump (a 0.25 m step on a 5 m wall, below max(0.3, 0.2·4.75 m))
    // is structure, not a spike.
    let mut ranges = vec![5000u32; 21];
    ranges[5] = 4750;
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_spike, 0);

    // Spike at the scan edge.
    let mut ranges = vec![5000u32; 21];
    ranges[0] = 800;
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!(st.n_spike, 1);
    assert!(f.xy_m[0][0].is_nan());

    // A lone return among no-returns (dust in open space).
    let mut ranges = vec![0u32; 21];
    ranges[7] = 1200;
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], wxyz, &p, &mut f);
    assert_eq!((st.n_spike, st.n_valid, st.n_error), (1, 0, 20));
}

/// (ranges, geometry, position, attitude) of one scan.
type ScanCase<'a> = (&'a [u32], ScanGeometry, [f64; 3], [f64; 4]);

/// Corrupt scans (length mismatch, bad geometry, bad pose) give no features
/// and `scan_fault`, never a panic.
#[test]
fn corrupt_scan_gives_no_features() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let ranges = vec![2000u32; MAX_BEAMS];
    let (_, ok_q) = quat(0.0, 0.0, 0.0);
    let mut f = Box::new(Features::new());
    let cases: [ScanCase; 6] = [
        (&ranges[..1000], geom, [0.0, 0.0, -1.0], ok_q),
        (&ranges, geom, [f64::NAN, 0.0, -1.0], ok_q),
        (&ranges, geom, [0.0, 0.0, -1.0], [0.0; 4]),
        (&ranges, geom, [0.0, 0.0, -1.0], [2.0, 0.0, 0.0, 0.0]),
        (
            &ranges,
            geom,
            [0.0, 0.0, -1.0],
            [f64::INFINITY, 0.0, 0.0, 0.0],
        ),
        (
            &ranges,
            ScanGeometry {
                angle_increment_rad: f64::NAN,
                ..geom
            },
            [0.0, 0.0, -1.0],
            ok_q,
        ),
    ];
    for (k, (r, g, pos, q)) in cases.iter().enumerate() {
        // Pre-fill with a feature to see that it is cleared.
        f.n = 1;
        f.xy_m[0] = [1.0, 1.0];
        let st = project_scan(r, g, *pos, *q, &p, &mut f);
        assert!(st.scan_fault, "case {k}");
        assert_eq!(st.n_valid, 0);
        assert_eq!(f.iter_valid().count(), 0, "case {k}");
    }
    let st = project_scan(&ranges, &geom, [0.0, 0.0, -1.0], ok_q, &p, &mut f);
    assert!(!st.scan_fault);
    assert_eq!(st.n_valid as usize, MAX_BEAMS);
}

/// The SCIP PP reply of a UTM-30LN gives the default geometry.
#[test]
fn geometry_from_pp_reply() {
    let g = ScanGeometry::from_pp(0, 1080, 1440, 540).expect("valid PP");
    let d = ScanGeometry::default();
    assert_eq!(g.n, 1081);
    assert!((g.angle_min_rad - d.angle_min_rad).abs() < 1e-12);
    assert!((g.angle_increment_rad - d.angle_increment_rad).abs() < 1e-15);
    assert!((g.angle_rad(540)).abs() < 1e-12, "AFRT is straight ahead");
    assert!((g.angle_rad(1080) - 135.0 * DEG).abs() < 1e-12);
    assert!(ScanGeometry::from_pp(0, 1080, 0, 540).is_err());
    assert!(ScanGeometry::from_pp(0, 5000, 1440, 540).is_err());
}

// ---------------------------------------------------------------- chi, Eq. (23)

/// χ is continuous at d_crit (= v_max) and at d* (= 0).
#[test]
fn chi_continuous_at_d_crit_and_d_star() {
    let p = AvoidParams::default();
    let h = 1e-9;
    assert_eq!(chi(p.d_crit_m, &p), p.v_max_mps);
    assert!((chi(p.d_crit_m + h, &p) - p.v_max_mps).abs() < 1e-6);
    assert!((chi(p.d_crit_m - h, &p) - p.v_max_mps).abs() < 1e-6);
    assert_eq!(chi(p.d_star_m, &p), 0.0);
    assert!(chi(p.d_star_m - h, &p).abs() < 1e-6);
    assert_eq!(chi(p.d_star_m + h, &p), 0.0);
    // Table 1 values: half way between d_crit and d* gives v_max / 2.
    assert!((chi(1.25, &p) - 1.0).abs() < 1e-12);
    // The printed first branch is positive.
    assert!(chi(1.4, &p) > 0.0);
}

/// χ → ∞ as d → r_u: monotone, equal to v_max (d_crit − r_u)/ε at r_u + ε,
/// and above 100 v_max there once ε < (d_crit − r_u)/100.
#[test]
fn chi_grows_without_bound_toward_r_u() {
    for eps in [0.01, 1e-3, 1e-4] {
        let p = AvoidParams {
            eps_m: eps,
            ..Default::default()
        };
        let cap = p.v_max_mps * (p.d_crit_m - p.r_u_m) / eps;
        assert!((chi(p.r_u_m + eps, &p) - cap).abs() < 1e-9 * cap);
        assert!((chi(p.r_u_m, &p) - cap).abs() < 1e-9 * cap);
        assert!((chi(0.0, &p) - cap).abs() < 1e-9 * cap);
        assert_eq!(chi(f64::NEG_INFINITY, &p), cap);
    }
    // Default ε = 1 cm caps χ at 50 v_max (100 m/s).
    let p = AvoidParams::default();
    assert!((chi(p.r_u_m + p.eps_m, &p) - 50.0 * p.v_max_mps).abs() < 1e-9);
    // ε = 1 mm: > 100 v_max near r_u + ε.
    let p = AvoidParams {
        eps_m: 1e-3,
        ..Default::default()
    };
    assert!(chi(p.r_u_m + 2.0 * p.eps_m, &p) > 100.0 * p.v_max_mps);
    // Hyperbola: halving d − r_u doubles χ.
    for delta in [0.4, 0.1, 0.02] {
        let r = chi(p.r_u_m + delta / 2.0, &p) / chi(p.r_u_m + delta, &p);
        assert!((r - 2.0).abs() < 1e-9);
    }
    // Monotone non-increasing on a 0.1 mm grid over [0, 3] m.
    let mut prev = f64::INFINITY;
    for k in 0..=30_000 {
        let c = chi(k as f64 * 1e-4, &p);
        assert!(c <= prev, "χ increased at d = {} m", k as f64 * 1e-4);
        assert!(c.is_finite() && c >= 0.0);
        prev = c;
    }
    assert_eq!(chi(f64::NAN, &p), 0.0);
    assert_eq!(chi(f64::INFINITY, &p), 0.0);
}

proptest! {
    /// For any valid parameters, χ is finite, non-negative and non-increasing.
    #[test]
    fn chi_non_increasing(r_u in 0.05..1.0f64, gap1 in 0.05..1.0f64, gap2 in 0.05..2.0f64,
                          v in 0.1..10.0f64, eps_frac in 0.001..1.0f64,
                          d1 in -1.0..6.0f64, d2 in -1.0..6.0f64) {
        let p = AvoidParams {
            r_u_m: r_u,
            d_crit_m: r_u + gap1,
            d_star_m: r_u + gap1 + gap2,
            v_max_mps: v,
            eps_m: eps_frac * gap1,
            ..Default::default()
        };
        prop_assert!(p.validate().is_ok());
        let (lo, hi) = if d1 <= d2 { (d1, d2) } else { (d2, d1) };
        let (c_lo, c_hi) = (chi(lo, &p), chi(hi, &p));
        prop_assert!(c_lo.is_finite() && c_hi >= 0.0);
        prop_assert!(c_lo >= c_hi, "χ({lo}) = {c_lo} < χ({hi}) = {c_hi}");
        prop_assert!((chi(p.d_crit_m, &p) - v).abs() < 1e-12);
    }
}

// ---------------------------------------------------------------- v_ob, Eqs. (7)(8)

fn features(points: &[[f64; 2]]) -> Box<Features> {
    let mut f = Box::new(Features::new());
    for (i, pt) in points.iter().enumerate() {
        f.xy_m[i] = *pt;
    }
    f.n = points.len();
    f.n_valid = points.len();
    f
}

/// Eq. (8) averages over the features inside d* only: ten far returns do not
/// dilute the one close feature.
#[test]
fn v_ob_averages_only_inside_d_star() {
    let p = AvoidParams::default();
    let mut pts = vec![[1.2, 0.0]];
    for k in 0..10 {
        let a = k as f64 * 0.3 + 1.0;
        pts.push([3.0 * a.cos(), 3.0 * a.sin()]);
    }
    let f = features(&pts);
    let o = v_ob(&f, [0.0, 0.0, -1.0], &p);
    assert_eq!(o.n_inside, 1);
    let expect = -chi(1.2, &p); // = −1.2 m/s
    assert!((o.v_ob[0] - expect).abs() < 1e-12, "{:?}", o.v_ob);
    assert!(o.v_ob[1].abs() < 1e-12 && o.v_ob[2] == 0.0);
    assert!((o.d_min_m - 1.2).abs() < 1e-12);

    // Two inside: their plain average.
    let f = features(&[[1.2, 0.0], [0.0, 1.4], [0.0, -7.0]]);
    let o = v_ob(&f, [0.0, 0.0, -1.0], &p);
    assert_eq!(o.n_inside, 2);
    assert!((o.v_ob[0] + chi(1.2, &p) / 2.0).abs() < 1e-12);
    assert!((o.v_ob[1] + chi(1.4, &p) / 2.0).abs() < 1e-12);
}

/// A single nearest feature and a dense wall push in the same direction
/// (the wall normal); the wall's average is smaller than χ(d_nearest).
#[test]
fn one_feature_and_dense_wall_same_direction() {
    let p = AvoidParams::default();
    let x_d = [0.0, 0.37, -1.0];
    // Wall x = 1.2 m, y from −3 m to 3 m every 1 cm.
    let wall: Vec<[f64; 2]> = (-300..=300).map(|k| [1.2, k as f64 * 0.01]).collect();
    let fw = features(&wall);
    let fs = features(&[[1.2, 0.37]]);
    let ow = v_ob(&fw, x_d, &p);
    let os = v_ob(&fs, x_d, &p);
    assert!(ow.n_inside > 100);
    let dir = |v: [f64; 3]| v[1].atan2(v[0]);
    assert!(
        (dir(ow.v_ob) - dir(os.v_ob)).abs() < 1e-6,
        "{:?} vs {:?}",
        ow.v_ob,
        os.v_ob
    );
    assert!(
        (dir(os.v_ob) - std::f64::consts::PI).abs() < 1e-12,
        "points away from the wall"
    );
    let (mw, ms) = (ow.v_ob[0].hypot(ow.v_ob[1]), os.v_ob[0].hypot(os.v_ob[1]));
    assert!(mw > 0.1 && mw < ms, "wall {mw} m/s, single {ms} m/s");
}

/// Features at or beyond d* give zero; NaN features are skipped; a NaN
/// setpoint gives zero and a fault.
#[test]
fn features_outside_d_star_give_zero() {
    let p = AvoidParams::default();
    let f = features(&[[1.5, 0.0], [0.0, -2.0], [-3.0, 4.0], [f64::NAN, 0.1]]);
    let o = v_ob(&f, [0.0, 0.0, -1.0], &p);
    assert_eq!(o.v_ob, [0.0; 3]);
    assert_eq!(o.n_inside, 0);
    assert!((o.d_min_m - 1.5).abs() < 1e-12);
    assert!(!o.input_fault);

    let empty = Box::new(Features::new());
    let o = v_ob(&empty, [0.0, 0.0, -1.0], &p);
    assert_eq!((o.v_ob, o.n_inside), ([0.0; 3], 0));
    assert!(o.d_min_m.is_infinite());

    let f = features(&[[0.5, 0.0]]);
    let o = v_ob(&f, [f64::NAN, 0.0, -1.0], &p);
    assert!(o.input_fault);
    assert_eq!(o.v_ob, [0.0; 3]);
    // A feature exactly at the setpoint: counted, no direction, finite.
    let f = features(&[[0.0, 0.0], [1.2, 0.0]]);
    let o = v_ob(&f, [0.0, 0.0, -1.0], &p);
    assert_eq!(o.n_inside, 2);
    assert!((o.v_ob[0] + chi(1.2, &p) / 2.0).abs() < 1e-12);
}

// ---------------------------------------------------------------- blind spot

/// A displacement behind the vehicle: hold translation, yaw target = bearing.
#[test]
fn blind_spot_behind_holds_and_yaws_to_bearing() {
    let p = AvoidParams::default();
    let mut b = BlindSpot::new();
    let g = b.step([-2.0, 0.5, -1.0], [0.0, 0.0, -1.0], 0.0, &p);
    assert!(g.hold_translation);
    assert!((g.yaw_target_rad - 0.5f64.atan2(-2.0)).abs() < 1e-12);
    assert!(!g.input_fault);
    // Heading west (yaw −90°), displacement east: behind.
    let mut b = BlindSpot::new();
    let g = b.step([0.0, 3.0, -1.0], [0.0, 0.0, -1.0], -90.0 * DEG, &p);
    assert!(g.hold_translation);
    assert!((g.yaw_target_rad - 90.0 * DEG).abs() < 1e-12);
}

/// Within ±90° of the heading: translate, no yaw demand.
#[test]
fn blind_spot_within_fov_translates() {
    let p = AvoidParams::default();
    for bearing_deg in [0.0f64, 45.0, -60.0, 89.0, -89.9] {
        let mut b = BlindSpot::new();
        let yaw = 170.0 * DEG; // across ±π
        let a = yaw + bearing_deg * DEG;
        let g = b.step(
            [2.0 * a.cos(), 2.0 * a.sin(), -1.0],
            [0.0, 0.0, -1.0],
            yaw,
            &p,
        );
        assert!(!g.hold_translation, "bearing {bearing_deg}°");
        assert!(g.yaw_target_rad.is_nan());
    }
    // Tiny displacements make no demand, even behind.
    let mut b = BlindSpot::new();
    let g = b.step([-0.04, 0.0, -1.0], [0.0, 0.0, -1.0], 0.0, &p);
    assert!(!g.hold_translation && g.yaw_target_rad.is_nan());
}

/// Hysteresis: held beyond 90°, still held at 75°, released at 55°; then
/// still translating at 75°, held again at 95°.
#[test]
fn blind_spot_hysteresis() {
    let p = AvoidParams::default();
    let mut b = BlindSpot::new();
    let x_r = [5.0, 0.0, -1.0]; // bearing 0 (north)
    let x_d = [0.0, 0.0, -1.0];
    let seq = [
        (100.0, true),
        (75.0, true),
        (61.0, true),
        (55.0, false),
        (75.0, false),
        (89.0, false),
        (95.0, true),
        (-80.0, true), // still outside resume on the other side
        (-30.0, false),
    ];
    for (k, (off_deg, hold)) in seq.iter().enumerate() {
        // The vehicle heading is off the bearing by off_deg.
        let g = b.step(x_r, x_d, -off_deg * DEG, &p);
        assert_eq!(g.hold_translation, *hold, "step {k}: off {off_deg}°");
        assert!(
            g.yaw_target_rad.abs() < 1e-12,
            "yaw target tracks the bearing 0"
        );
        assert_eq!(b.is_holding(), *hold);
    }
    // Arrived (displacement < 5 cm): demand released.
    let g = b.step([0.01, 0.0, -1.0], x_d, 2.0, &p);
    assert!(!g.hold_translation && g.yaw_target_rad.is_nan());
}

/// NaN inputs: hold translation, no yaw demand, fault reported.
#[test]
fn blind_spot_nan_holds() {
    let p = AvoidParams::default();
    let mut b = BlindSpot::new();
    for (x_r, yaw) in [
        ([f64::NAN, 0.0, -1.0], 0.0),
        ([1.0, 0.0, -1.0], f64::INFINITY),
    ] {
        let g = b.step(x_r, [0.0, 0.0, -1.0], yaw, &p);
        assert!(g.hold_translation && g.yaw_target_rad.is_nan() && g.input_fault);
    }
}

/// Closed loop with the trajectory generator and a vehicle that tracks the yaw
/// reference: a command 180° behind yaws first (no translation beyond
/// braking), and while translating, the setpoint velocity stays within ±90° of
/// the heading.
#[test]
fn blind_spot_closed_loop_velocity_stays_in_forward_half() {
    use trajectory::{TrajInput, TrajParams, TrajectoryGenerator};
    let ap = AvoidParams::default();
    let dt = 0.005;
    let mut g = TrajectoryGenerator::new(TrajParams::default(), [0.0, 0.0, -1.0], 0.0);
    let mut b = BlindSpot::new();
    let x_r = [-4.0, 0.3, -1.0]; // behind
    let mut yaw = 0.0;
    let mut out = g.output();
    let mut moved_while_held: f64 = 0.0;
    let mut translated = false;
    for k in 0..4000 {
        let gate = b.step(x_r, out.x_d, yaw, &ap);
        if k == 0 {
            assert!(gate.hold_translation);
        }
        let before = out.x_d;
        out = g.step(
            &TrajInput {
                x_r,
                hold_translation: gate.hold_translation,
                yaw_target_rad: gate.yaw_target_rad,
                ..Default::default()
            },
            dt,
        );
        yaw = out.yaw_d_rad; // perfect yaw tracking
        let step = (out.x_d[0] - before[0]).hypot(out.x_d[1] - before[1]);
        if gate.hold_translation {
            moved_while_held = moved_while_held.max(step);
        }
        let v = out.v_d;
        let speed = v[0].hypot(v[1]);
        if speed > 1e-3 {
            translated = true;
            let off = haptop_core::wrap_pi(v[1].atan2(v[0]) - yaw).abs();
            assert!(
                off <= 90.0 * DEG,
                "step {k}: velocity {off} rad off the heading"
            );
        }
    }
    assert_eq!(moved_while_held, 0.0, "translated while held");
    assert!(translated);
    let err = (out.x_d[0] - x_r[0]).hypot(out.x_d[1] - x_r[1]);
    assert!(err < 0.01, "did not arrive: {err} m");
}

// ---------------------------------------------------------------- params

#[test]
fn params_validate_names_field_and_range() {
    assert!(AvoidParams::default().validate().is_ok());
    let cases: [(AvoidParams, &str); 8] = [
        (
            AvoidParams {
                d_crit_m: 2.0,
                ..Default::default()
            },
            "d_crit_m",
        ),
        (
            AvoidParams {
                r_u_m: f64::NAN,
                ..Default::default()
            },
            "r_u_m",
        ),
        (
            AvoidParams {
                eps_m: 0.0,
                ..Default::default()
            },
            "eps_m",
        ),
        (
            AvoidParams {
                v_max_mps: -2.0,
                ..Default::default()
            },
            "v_max_mps",
        ),
        (
            AvoidParams {
                range_max_m: 0.01,
                ..Default::default()
            },
            "range_max_m",
        ),
        (
            AvoidParams {
                resume_half_deg: 100.0,
                ..Default::default()
            },
            "resume_half_deg",
        ),
        (
            AvoidParams {
                ground_margin_m: f64::INFINITY,
                ..Default::default()
            },
            "ground_margin_m",
        ),
        (
            AvoidParams {
                spike_rel_jump: -0.1,
                ..Default::default()
            },
            "spike_rel_jump",
        ),
    ];
    for (p, field) in cases {
        let msg = p.validate().expect_err(field);
        assert!(msg.contains(field), "{msg}");
        assert!(msg.contains('(') || msg.contains('['), "no range in: {msg}");
    }
    assert!(ScanGeometry::default().validate().is_ok());
    assert!(ScanGeometry {
        n: MAX_BEAMS + 1,
        ..Default::default()
    }
    .validate()
    .is_err());
}

/// In position mode (joystick inside its sphere) a displacement within the
/// sphere's reach starts no turn; the same displacement in velocity mode does.
#[test]
fn blind_spot_position_mode_ignores_fine_positioning_behind() {
    let p = AvoidParams::default();
    let behind = [-0.3, 0.0, -1.0];
    let here = [0.0, 0.0, -1.0];
    let mut b = BlindSpot::new();
    let g = b.step_mode(behind, here, 0.0, true, &p);
    assert!(!g.hold_translation && g.yaw_target_rad.is_nan());
    let g = b.step_mode(behind, here, 0.0, false, &p);
    assert!(g.hold_translation);
    assert!((g.yaw_target_rad.abs() - std::f64::consts::PI).abs() < 1e-9);
    // Once started, entering the sphere does not cancel the turn.
    let g = b.step_mode(behind, here, 0.0, true, &p);
    assert!(g.hold_translation);
    // Beyond the sphere's reach, position mode starts the rule too.
    let mut b = BlindSpot::new();
    let g = b.step_mode([-0.8, 0.0, -1.0], here, 0.0, true, &p);
    assert!(g.hold_translation);
}

#[test]
fn fine_positioning_needs_the_sphere_and_a_slow_reference() {
    let p = AvoidParams::default();
    assert!(BlindSpot::fine_positioning(true, [0.2, 0.1, 0.0], &p));
    assert!(!BlindSpot::fine_positioning(false, [0.2, 0.1, 0.0], &p));
    assert!(!BlindSpot::fine_positioning(true, [3.0, 0.0, 0.0], &p));
    assert!(!BlindSpot::fine_positioning(true, [f64::NAN, 0.0, 0.0], &p));
}
