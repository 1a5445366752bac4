//! The blind-sector memory restores the paper's hallway property (§5,
//! Fig. 8): inside a hallway the average repelling velocity has no component
//! along it, although the scanner cannot see the walls behind the vehicle.

use avoidance::{
    project_scan, v_ob, v_ob_with_memory, AvoidParams, BlindMemory, Features, ScanGeometry,
    MAX_BEAMS,
};

/// Ranges \[mm\] from (x, 0) heading north inside a hallway between y = ±0.75
/// that runs from x = 0 to x = 20 (walls only; open ends).
fn hallway_scan(x: f64, geom: &ScanGeometry) -> [u32; MAX_BEAMS] {
    let mut out = [1u32; MAX_BEAMS]; // error code 1: no return
    for (i, o) in out.iter_mut().enumerate().take(geom.n) {
        let th = geom.angle_min_rad + geom.angle_increment_rad * i as f64;
        // Scanner frame: ccw positive, y left; NED: y right.
        let (dx, dy) = (th.cos(), -th.sin());
        if dy.abs() < 1e-9 {
            continue;
        }
        let r = 0.75 / dy.abs();
        let hit_x = x + r * dx;
        if (0.0..=20.0).contains(&hit_x) && r < 30.0 {
            *o = (r * 1000.0).round() as u32;
        }
    }
    out
}

#[test]
fn memory_cancels_the_along_hallway_push_that_the_blind_sector_causes() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let q = [1.0, 0.0, 0.0, 0.0];
    let (mut prev, mut cur) = (Features::new(), Features::new());
    let mut mem = BlindMemory::default();
    // Fly north at 2 m/s through the hallway, a scan every 25 ms.
    let mut x = 2.0;
    let mut t = 0.0;
    project_scan(
        &hallway_scan(x, &geom),
        &geom,
        [x, 0.0, -1.0],
        q,
        &p,
        &mut prev,
    );
    for _ in 0..40 {
        t += 0.025;
        x += 0.05;
        mem.update(&prev, t - 0.025, t, [x, 0.0, -1.0], 0.0, &geom, &p);
        project_scan(
            &hallway_scan(x, &geom),
            &geom,
            [x, 0.0, -1.0],
            q,
            &p,
            &mut cur,
        );
        std::mem::swap(&mut prev, &mut cur);
    }
    let x_d = [x, 0.0, -1.0];
    let without = v_ob(&prev, x_d, &p);
    let with = v_ob_with_memory(&prev, &mem, x_d, &p);
    // Without memory the visible walls ahead push the setpoint back hard.
    eprintln!(
        "without {:?} with {:?} n_mem {}",
        without.v_ob, with.v_ob, mem.n
    );
    assert!(
        without.v_ob[0] < -0.05,
        "blind sector push {:?}",
        without.v_ob
    );
    // With memory the push along the hallway nearly cancels (< 5 % of v_max),
    // while the symmetric walls still give no lateral push.
    assert!(
        with.v_ob[0].abs() < 0.05 * p.v_max_mps,
        "with memory {:?}",
        with.v_ob
    );
    assert!(with.v_ob[1].abs() < 1e-6, "lateral {:?}", with.v_ob);
    assert!(mem.n > 20, "remembered {}", mem.n);
}

#[test]
fn memory_forgets_old_features_and_what_the_scanner_sees_again() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let mut prev = Features::new();
    prev.xy_m[0] = [-1.0, 0.0]; // 1 m straight behind a vehicle at the origin facing north
    prev.xy_m[1] = [1.0, 0.0]; // 1 m ahead: visible, never remembered
    prev.n = 2;
    prev.n_valid = 2;
    let mut mem = BlindMemory::default();
    mem.update(&prev, 0.0, 0.025, [0.0, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(mem.n, 1);
    assert_eq!(mem.xy_m[0], [-1.0, 0.0]);
    // Still blind and recent: kept.
    let empty = Features::new();
    mem.update(&empty, 0.5, 0.5, [0.0, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(mem.n, 1);
    // The vehicle turns to face it: the scanner sees that spot again -> dropped.
    let mut m2 = mem.clone();
    m2.update(
        &empty,
        0.55,
        0.55,
        [0.0, 0.0, -1.0],
        std::f64::consts::PI,
        &geom,
        &p,
    );
    assert_eq!(m2.n, 0);
    // Older than blind_memory_s and out of reach (2.5 m away, beyond
    // blind_keep_within_m): dropped.
    let mut m3 = mem.clone();
    m3.update(&empty, 1.2, 1.2, [0.0, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(m3.n, 1, "within reach: kept");
    mem.update(&empty, 1.2, 1.2, [1.5, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(mem.n, 0);
    // NaN pose clears rather than keeping stale geometry.
    mem.update(&prev, 1.2, 1.225, [f64::NAN, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(mem.n, 0);
}

/// Issue 18: a feature that moved into the blind sector is remembered as
/// long as the vehicle could reach it. A vehicle at rest (turning in
/// place for the yaw-first rule) keeps a wall 0.7 m behind it for as long
/// as it waits; a feature farther than `blind_keep_within_m` is forgotten
/// after `blind_memory_s`; one the scanner sees again is dropped.
#[test]
fn a_reachable_feature_in_the_blind_sector_is_not_forgotten() {
    let p = AvoidParams::default();
    let geom = ScanGeometry::default();
    let mut prev = Features::new();
    // behind the vehicle (heading north at the origin): 0.7 m and 2.5 m
    prev.xy_m[0] = [-0.7, 0.0];
    prev.xy_m[1] = [-2.5, 0.0];
    prev.n = 2;
    prev.n_valid = 2;
    let empty = Features::new();
    let mut mem = BlindMemory::default();
    mem.update(&prev, 0.0, 0.025, [0.0, 0.0, -1.0], 0.0, &geom, &p);
    assert_eq!(mem.n, 2);
    let mut t = 0.025;
    while t < 10.0 {
        t += 0.025;
        mem.update(&empty, t - 0.025, t, [0.0, 0.0, -1.0], 0.0, &geom, &p);
    }
    assert!(t > 5.0 * p.blind_memory_s);
    assert_eq!(mem.n, 1, "only the reachable one is kept");
    assert_eq!(mem.xy_m[0], [-0.7, 0.0]);
    // it still pushes the setpoint away
    let vo = v_ob_with_memory(&empty, &mem, [0.0, 0.0, -1.0], &p);
    assert!(vo.v_ob[0] > 0.0, "{vo:?}");
    // turned around, the scanner sees its place: dropped
    mem.update(
        &empty,
        t,
        t + 0.025,
        [0.0, 0.0, -1.0],
        std::f64::consts::PI,
        &geom,
        &p,
    );
    assert_eq!(mem.n, 0);
}
