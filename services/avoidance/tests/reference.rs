//! The optimised §4.2 projection and Eq. (7)(8)(23) repulsion against the
//! straightforward implementation they replaced (issue 8): per-beam
//! `cos`/`sin`, every neighbour classified again, `hypot` distances. The
//! projection must agree bit for bit (features, NaNs and counters); v_ob to
//! rounding (the distances are `sqrt(dx² + dy²)` instead of `hypot`).

use avoidance::{
    chi, project_scan, v_ob_with_memory, AvoidParams, BlindMemory, Features, ProjStats,
    ScanGeometry, MAX_BEAMS,
};
use haptop_core::{beam_body_frd, finite3, UnitQuaternion};
use nalgebra::Quaternion;
use proptest::prelude::*;

// ------------------------------------------------ the reference (as it was)

#[derive(Clone, Copy)]
enum Beam {
    Error,
    OutOfRange,
    Range(f64),
}

fn classify(mm: u32, p: &AvoidParams) -> Beam {
    if mm < 20 {
        return Beam::Error;
    }
    let r = f64::from(mm) * 1e-3;
    if r < p.range_min_m || r > p.range_max_m {
        Beam::OutOfRange
    } else {
        Beam::Range(r)
    }
}

fn neighbour_range(ranges_mm: &[u32], j: Option<usize>, p: &AvoidParams) -> f64 {
    match j.and_then(|j| ranges_mm.get(j)) {
        Some(&mm) => match classify(mm, p) {
            Beam::Range(r) => r,
            _ => f64::INFINITY,
        },
        None => f64::INFINITY,
    }
}

fn geom_valid(g: &ScanGeometry) -> bool {
    g.validate().is_ok()
}

fn ref_project(
    ranges_mm: &[u32],
    geom: &ScanGeometry,
    position_m: [f64; 3],
    attitude_wxyz: [f64; 4],
    p: &AvoidParams,
    xy_out: &mut [[f64; 2]; MAX_BEAMS],
) -> ProjStats {
    *xy_out = [[f64::NAN; 2]; MAX_BEAMS];
    let mut st = ProjStats::default();
    let q = Quaternion::new(
        attitude_wxyz[0],
        attitude_wxyz[1],
        attitude_wxyz[2],
        attitude_wxyz[3],
    );
    let q_norm = q.norm();
    let pose_ok = finite3(&position_m) && q_norm.is_finite() && (q_norm - 1.0).abs() <= 0.05;
    if !geom_valid(geom) || ranges_mm.len() != geom.n || !pose_ok {
        st.scan_fault = true;
        return st;
    }
    let rot = UnitQuaternion::new_normalize(q).to_rotation_matrix();
    let m = rot.matrix();
    let rm = [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ];
    let ground_limit_z = p.ground_z_m - p.ground_margin_m;
    for (i, &mm) in ranges_mm.iter().enumerate() {
        let r = match classify(mm, p) {
            Beam::Error => {
                st.n_error += 1;
                continue;
            }
            Beam::OutOfRange => {
                st.n_out_of_range += 1;
                continue;
            }
            Beam::Range(r) => r,
        };
        let body = beam_body_frd(r, geom.angle_rad(i));
        let b = [body[0], body[1], body[2]];
        let w_of = |k: usize| position_m[k] + rm[k][0] * b[0] + rm[k][1] * b[1] + rm[k][2] * b[2];
        let w_z = w_of(2);
        if w_z > ground_limit_z || w_z.is_nan() {
            st.n_ground += 1;
            continue;
        }
        let jump = p.spike_min_jump_m.max(p.spike_rel_jump * r);
        let r_prev = neighbour_range(ranges_mm, i.checked_sub(1), p);
        let r_next = neighbour_range(ranges_mm, Some(i + 1), p);
        // a return within reach (`spike_keep_within_m`) is never a spike
        let within_reach = r < p.spike_keep_within_m;
        if r_prev - r > jump && r_next - r > jump && !within_reach {
            st.n_spike += 1;
            continue;
        }
        let (w_x, w_y) = (w_of(0), w_of(1));
        if !(w_x.is_finite() && w_y.is_finite()) {
            st.n_error += 1;
            continue;
        }
        xy_out[i] = [w_x, w_y];
        st.n_valid += 1;
    }
    st
}

/// (v_ob, n_inside, d_min) of Eqs. (7)(8) with `hypot`.
fn ref_v_ob(pts: &[[f64; 2]], x_d: [f64; 3], p: &AvoidParams) -> ([f64; 2], u32, f64) {
    let mut acc = [0.0, 0.0];
    let mut n = 0u32;
    let mut d_min = f64::INFINITY;
    for xy in pts {
        if !(xy[0].is_finite() && xy[1].is_finite()) {
            continue;
        }
        let (dx, dy) = (xy[0] - x_d[0], xy[1] - x_d[1]);
        let d = dx.hypot(dy);
        d_min = d_min.min(d);
        if d < p.d_star_m {
            n += 1;
            if d > 0.0 {
                let c = chi(d, p);
                acc[0] -= c * dx / d;
                acc[1] -= c * dy / d;
            }
        }
    }
    if n > 0 {
        acc = [acc[0] / f64::from(n), acc[1] / f64::from(n)];
    }
    (acc, n, d_min)
}

// ------------------------------------------------ comparisons

fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

fn check_projection(
    ranges: &[u32],
    geom: &ScanGeometry,
    pos: [f64; 3],
    q: [f64; 4],
    p: &AvoidParams,
    f: &mut Features,
) -> Result<ProjStats, String> {
    let st = project_scan(ranges, geom, pos, q, p, f);
    let mut want = Box::new([[f64::NAN; 2]; MAX_BEAMS]);
    let st_ref = ref_project(ranges, geom, pos, q, p, &mut want);
    if st != st_ref {
        return Err(format!("counters {st:?} != reference {st_ref:?}"));
    }
    for i in 0..MAX_BEAMS {
        let (a, b) = (f.xy_m[i], want[i]);
        if !(same(a[0], b[0]) && same(a[1], b[1])) {
            return Err(format!("beam {i}: {a:?} != reference {b:?}"));
        }
    }
    if f.n_valid != st.n_valid as usize {
        return Err(format!("n_valid {} vs {}", f.n_valid, st.n_valid));
    }
    Ok(st)
}

fn close(a: f64, b: f64, scale: f64) -> bool {
    same(a, b) || (a - b).abs() <= 1e-12 * (scale + a.abs().max(b.abs()))
}

fn check_v_ob(
    f: &Features,
    mem: &BlindMemory,
    x_d: [f64; 3],
    p: &AvoidParams,
) -> Result<(), String> {
    let o = v_ob_with_memory(f, mem, x_d, p);
    let mut all: Vec<[f64; 2]> = f.xy_m[..f.n.min(MAX_BEAMS)].to_vec();
    all.extend_from_slice(&mem.xy_m[..mem.n.min(MAX_BEAMS)]);
    let (v, n, d_min) = ref_v_ob(&all, x_d, p);
    // The sum of up to 2 × 1081 terms each bounded by the χ cap.
    let scale = p.v_max_mps.abs() * 100.0;
    if o.n_inside != n
        || !close(o.v_ob[0], v[0], scale)
        || !close(o.v_ob[1], v[1], scale)
        || o.v_ob[2] != 0.0
        || !close(o.d_min_m, d_min, 0.0)
    {
        return Err(format!(
            "v_ob {:?} n {} d_min {} != reference {v:?} n {n} d_min {d_min}",
            o.v_ob, o.n_inside, o.d_min_m
        ));
    }
    Ok(())
}

// ------------------------------------------------ inputs

use haptop_core::splitmix::SplitMix;
struct Rng(u64);

impl haptop_core::splitmix::SplitMix for Rng {
    fn state(&mut self) -> &mut u64 {
        &mut self.0
    }
}

/// A scan with walls, error codes, out-of-range values, spikes, pairs and
/// exact repeats (ties of the spike test).
fn random_ranges(rng: &mut Rng, n: usize) -> Vec<u32> {
    let base = 300 + rng.below(8000) as u32;
    let mut v: Vec<u32> = (0..n)
        .map(|i| {
            let wall = base + ((i as f64 * 0.013).sin().abs() * 2500.0) as u32;
            match rng.below(40) {
                0 => rng.below(20) as u32,
                1 => 20 + rng.below(3) as u32,
                2 => 30_000 + rng.below(3) as u32,
                3 => 60_000 + rng.below(5536) as u32,
                4 | 5 => 20 + rng.below(wall as u64) as u32,
                6 => u32::MAX - rng.below(3) as u32,
                _ => wall,
            }
        })
        .collect();
    // A few exact pairs and plateaus.
    for _ in 0..rng.below(10) {
        let i = rng.below(n as u64) as usize;
        if i + 1 < n {
            v[i + 1] = v[i];
        }
    }
    v
}

fn random_quat(rng: &mut Rng) -> [f64; 4] {
    let q = UnitQuaternion::from_euler_angles(
        rng.uniform(-0.4, 0.4),
        rng.uniform(-0.4, 0.4),
        rng.uniform(-3.2, 3.2),
    );
    // Off unit by up to the accepted tolerance, sometimes beyond it.
    let s = 1.0 + rng.uniform(-0.06, 0.06);
    [q.w * s, q.i * s, q.j * s, q.k * s]
}

fn random_geometry(rng: &mut Rng) -> ScanGeometry {
    match rng.below(4) {
        0 | 1 => ScanGeometry::default(),
        2 => ScanGeometry::from_pp(44, 725, 1024, 384).unwrap(),
        _ => {
            let n = 1 + rng.below(MAX_BEAMS as u64) as usize;
            ScanGeometry {
                n,
                angle_min_rad: rng.uniform(-3.2, 0.0),
                angle_increment_rad: rng.uniform(1e-4, 6.0 / n as f64),
            }
        }
    }
}

/// Parameters: the defaults, random valid ones, and unvalidated ones (NaN,
/// ±∞, negative) that the projection must treat exactly as before.
fn random_params(rng: &mut Rng) -> AvoidParams {
    let mut p = AvoidParams::default();
    if rng.below(2) == 0 {
        return p;
    }
    p.ground_margin_m = rng.uniform(0.0, 2.0);
    p.ground_z_m = rng.uniform(-2.0, 1.0);
    p.spike_min_jump_m = rng.uniform(0.0, 1.0);
    p.spike_rel_jump = rng.uniform(0.0, 1.0);
    p.spike_keep_within_m = rng.uniform(0.0, 5.0);
    p.range_min_m = rng.uniform(0.0, 1.0);
    p.range_max_m = rng.uniform(1.0, 100.0);
    p.d_star_m = rng.uniform(1.01, 5.0);
    let odd = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.5, 0.0, -0.0];
    for _ in 0..rng.below(4) {
        let v = odd[rng.below(odd.len() as u64) as usize];
        match rng.below(8) {
            7 => p.spike_keep_within_m = v,
            0 => p.spike_min_jump_m = v,
            1 => p.spike_rel_jump = v,
            2 => p.ground_z_m = v,
            3 => p.ground_margin_m = v,
            4 => p.range_min_m = v,
            5 => p.range_max_m = v,
            _ => p.d_star_m = v,
        }
    }
    p
}

fn run_case(seed: u64, f: &mut Features) -> Result<(), String> {
    let mut rng = Rng(seed);
    let geom = random_geometry(&mut rng);
    let p = random_params(&mut rng);
    let mut ranges = random_ranges(&mut rng, geom.n);
    if rng.below(50) == 0 {
        ranges.pop(); // length mismatch: a corrupt scan
    }
    let pos = match rng.below(20) {
        0 => [f64::MAX, -f64::MAX, -1.0], // at the edge of overflowing
        1 => [f64::NAN, 0.0, -1.0],
        _ => [
            rng.uniform(-20.0, 20.0),
            rng.uniform(-20.0, 20.0),
            rng.uniform(-3.0, 0.5),
        ],
    };
    let q = random_quat(&mut rng);
    check_projection(&ranges, &geom, pos, q, &p, f).map_err(|e| format!("seed {seed:#x}: {e}"))?;
    let mut mem = BlindMemory::default();
    for k in 0..rng.below(200) as usize {
        mem.xy_m[k] = [rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0)];
        mem.n = k + 1;
    }
    for _ in 0..4 {
        let x_d = match rng.below(10) {
            // On a feature: a zero distance.
            0 if f.n_valid > 0 => {
                let xy = f.iter_valid().next().unwrap();
                [xy[0], xy[1], -1.0]
            }
            _ => [
                pos[0] + rng.uniform(-3.0, 3.0),
                pos[1] + rng.uniform(-3.0, 3.0),
                -1.0,
            ],
        };
        check_v_ob(f, &mem, x_d, &p).map_err(|e| format!("seed {seed:#x}: {e}"))?;
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Random scans, poses, geometries (changing between cases in one
    /// reused `Features`, so the cached beam table is exercised) and
    /// parameters: the projection is the reference's bit for bit, v_ob
    /// agrees to rounding.
    #[test]
    fn agrees_with_the_reference(seeds in proptest::collection::vec(any::<u64>(), 1..4)) {
        let mut f = Box::new(Features::new());
        for s in seeds {
            run_case(s, &mut f).map_err(TestCaseError::fail)?;
        }
    }
}

/// The benchmark's case (issue 8): a full scan of a room, level, and v_ob
/// for a setpoint near the wall.
#[test]
fn full_room_scan_agrees_with_the_reference() {
    let geom = ScanGeometry::default();
    let p = AvoidParams::default();
    let ranges: Vec<u32> = (0..geom.n)
        .map(|i| {
            let a = geom.angle_rad(i);
            let (dx, dy) = (a.cos(), -a.sin());
            let mut r = f64::INFINITY;
            if dx > 1e-9 {
                r = r.min(1.2 / dx);
            }
            if dx < -1e-9 {
                r = r.min(-3.0 / dx);
            }
            if dy.abs() > 1e-9 {
                r = r.min(1.2 / dy.abs());
            }
            (r * 1000.0).round() as u32
        })
        .collect();
    let mut f = Box::new(Features::new());
    let st = check_projection(
        &ranges,
        &geom,
        [0.0, 0.0, -1.0],
        [1.0, 0.0, 0.0, 0.0],
        &p,
        &mut f,
    )
    .unwrap();
    assert_eq!(st.n_valid as usize, geom.n);
    for k in 0..32 {
        let x_d = [0.2 + f64::from(k) * 1e-3, 0.0, -1.0];
        check_v_ob(&f, &BlindMemory::EMPTY, x_d, &p).unwrap();
    }
    // v_ob exactly on the boundary d = d*: a feature 1.5 m away is outside.
    let mut g = Box::new(Features::new());
    g.xy_m[0] = [1.5, 0.0];
    g.xy_m[1] = [0.0, -1.5];
    g.xy_m[2] = [0.9, 1.2]; // 1.5 m
    g.n = 3;
    check_v_ob(&g, &BlindMemory::EMPTY, [0.0, 0.0, -1.0], &p).unwrap();
    // Just inside d*: counted (the squared-distance gate keeps a margin).
    for k in 1..=16 {
        let d = p.d_star_m * (1.0 - f64::from(k) * f64::EPSILON);
        g.xy_m[0] = [d, 0.0];
        g.xy_m[1] = [0.6 * d, -0.8 * d];
        g.n = 2;
        check_v_ob(&g, &BlindMemory::EMPTY, [0.0, 0.0, -1.0], &p).unwrap();
        assert_eq!(
            v_ob_with_memory(&g, &BlindMemory::EMPTY, [0.0, 0.0, -1.0], &p).n_inside,
            2
        );
    }
    g.n = 3;
    // Huge and tiny distances take the exact path.
    g.xy_m[0] = [1e200, 0.0];
    g.xy_m[1] = [1e-200, 1e-200];
    g.xy_m[2] = [f64::INFINITY, 0.0];
    check_v_ob(&g, &BlindMemory::EMPTY, [0.0, 0.0, -1.0], &p).unwrap();
}
