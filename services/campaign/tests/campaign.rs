//! The campaign's promises: every class draws valid scenarios that read
//! back as written, the same seed gives the same result with any number of
//! threads, a worst-case file flies again bit for bit, Ctrl-C keeps what is
//! done, and the summary counts what it says.

use campaign::report::{self, percentile, Limits};
use campaign::{generate, to_toml, world_seed, Class, Outcome, Plan, WorldResult};
use sim::flight::FlightParams;
use sim::scenario::Scenario;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("campaign-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn hand_radius(h: [f64; 3]) -> f64 {
    (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt()
}

/// What a class's worlds must all satisfy (beyond the parser's rules).
fn check_world(class: Class, s: &Scenario) {
    let name = &s.name;
    // the start: the rule (r_u) and the class's promise
    let c0 = s.world.clearance_m([0.0, 0.0], 0.0);
    let promise = if class == Class::Corridor { 0.598 } else { 1.0 };
    assert!(c0 >= promise, "{name}: start clearance {c0}");
    assert_eq!(s.vehicle.start_m, [0.0, 0.0, -1.0], "{name}");
    assert!(c0.is_finite(), "{name}: an empty world");
    // the operator: from 0 on, sorted, within the device, ends released
    let ops = &s.operator;
    assert_eq!(ops[0].t_s, 0.0, "{name}");
    assert!(ops.last().is_some_and(|e| e.release), "{name}: ends held");
    assert!(
        s.duration_s - ops.last().map_or(0.0, |e| e.t_s) >= 3.0 - 1e-9,
        "{name}: no time after the last release"
    );
    for e in ops {
        if let Some(h) = e.hand_m {
            assert!(hand_radius(h) <= 0.0412, "{name}: hand {h:?}");
            assert_eq!(h[2], 0.0, "{name}: pushes are horizontal");
        }
    }
    // the wind: never above 4 m/s
    let mut t = 0.0;
    while t <= s.duration_s {
        let w = s.wind_at(t);
        assert!(hand_radius(w) <= 4.0 + 1e-9, "{name}: wind {w:?} at {t}");
        t += 0.01;
    }
    // people: at most 1.5 m/s
    for p in &s.world.people {
        for k in p.waypoints.windows(2) {
            let v = (k[1].at_m[0] - k[0].at_m[0]).hypot(k[1].at_m[1] - k[0].at_m[1])
                / (k[1].t_s - k[0].t_s);
            assert!(v <= 1.5 + 1e-9, "{name}: person at {v} m/s");
        }
    }
    let cyl = &s.world.cylinders;
    match class {
        Class::Pillars => {
            assert!(cyl.len() >= 3, "{name}: {} pillars", cyl.len());
            for (i, a) in cyl.iter().enumerate() {
                assert!(
                    (0.02..=0.5).contains(&a.radius_m),
                    "{name}: r {}",
                    a.radius_m
                );
                for b in &cyl[i + 1..] {
                    let gap = (a.center_m[0] - b.center_m[0]).hypot(a.center_m[1] - b.center_m[1])
                        - a.radius_m
                        - b.radius_m;
                    assert!(gap >= 1.0, "{name}: gap {gap}");
                }
            }
        }
        Class::WallPoles => {
            assert_eq!(s.world.walls.len(), 1, "{name}");
            assert!(!cyl.is_empty(), "{name}: no pole");
            let w = &s.world.walls[0];
            let len = (w.b_m[0] - w.a_m[0]).hypot(w.b_m[1] - w.a_m[1]);
            assert!((10.0 - 0.01..=30.01).contains(&len), "{name}: wall {len}");
            for c in cyl {
                assert!((0.02..=0.1).contains(&c.radius_m), "{name}");
                // its surface 0.1–1.5 m from the wall
                let only_wall = sim::world::World {
                    walls: vec![*w],
                    ..Default::default()
                };
                let d = only_wall.clearance_m(c.center_m, 0.0) - c.radius_m;
                assert!(
                    (0.098..=1.502).contains(&d),
                    "{name}: pole {d} m off the wall"
                );
            }
        }
        Class::Corridor => {
            // on the axis: half the width, 0.6–1.5 m
            assert!((0.598..=1.502).contains(&c0), "{name}: half width {c0}");
            assert!(matches!(s.world.walls.len(), 4 | 6), "{name}");
        }
        Class::Door | Class::DeadEnd => assert_eq!(s.world.walls.len(), 5, "{name}"),
        Class::UTrap => assert_eq!(s.world.walls.len(), 3, "{name}"),
        Class::People => assert!(
            (1..=3).contains(&s.world.people.len()),
            "{name}: {} people",
            s.world.people.len()
        ),
        Class::Wind => assert!(!s.wind.is_empty(), "{name}: no wind"),
    }
}

#[test]
fn every_class_generates_valid_scenarios_over_many_seeds() {
    let mut blind = [0usize; 8];
    let mut full = [0usize; 8];
    let mut fine = [0usize; 8];
    let mut strong_wind = 0;
    const N: u64 = 150;
    for (k, class) in Class::ALL.into_iter().enumerate() {
        for i in 0..N {
            let seed = world_seed(11, i);
            let g = generate(class, seed).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((g.class, g.seed, g.scenario.seed), (class, seed, seed));
            check_world(class, &g.scenario);
            // coverage of the operator's repertoire (the heading at the
            // start: a push > 135° off it is in the scanner's blind sector)
            let yaw = g.scenario.vehicle.yaw_deg.to_radians();
            let mut any_blind = false;
            for e in &g.scenario.operator {
                let Some(h) = e.hand_m else { continue };
                let r = hand_radius(h);
                if r > 0.0408 {
                    full[k] += 1;
                }
                if r > 0.0 && r < 0.02 {
                    fine[k] += 1;
                }
                let off = (h[1].atan2(h[0]) - yaw)
                    .sin()
                    .atan2((h[1].atan2(h[0]) - yaw).cos());
                if r > 0.021 && off.abs() > 135f64.to_radians() {
                    any_blind = true;
                }
            }
            blind[k] += usize::from(any_blind);
            if class == Class::Wind {
                let peak = (0..(g.scenario.duration_s * 10.0) as usize)
                    .map(|t| hand_radius(g.scenario.wind_at(t as f64 / 10.0)))
                    .fold(0.0, f64::max);
                strong_wind += usize::from(peak >= 3.0);
            }
        }
    }
    eprintln!("of {N} worlds per class: blind {blind:?}, pushes at v_max {full:?}, fine targets {fine:?}, wind >= 3 m/s {strong_wind}");
    for (k, c) in Class::ALL.into_iter().enumerate() {
        assert!(
            blind[k] as u64 >= N / 5,
            "{c}: {} worlds push into the blind sector",
            blind[k]
        );
        assert!(full[k] as u64 >= N / 2, "{c}: {} pushes at v_max", full[k]);
        assert!(fine[k] as u64 >= N / 2, "{c}: {} fine targets", fine[k]);
    }
    assert!(
        strong_wind as u64 >= N / 3,
        "{strong_wind} worlds with >= 3 m/s"
    );
}

#[test]
fn generated_worlds_round_trip_through_toml() {
    for class in Class::ALL {
        for i in 0..20 {
            let g = generate(class, world_seed(3, i)).unwrap();
            let again = Scenario::from_toml_str(&g.toml, "again.toml").unwrap();
            assert_eq!(again, g.scenario);
            assert_eq!(
                to_toml(&again).unwrap(),
                g.toml,
                "the text is a fixed point"
            );
            // and a world is a function of (class, seed) alone
            assert_eq!(generate(class, g.seed).unwrap().toml, g.toml);
        }
    }
    // the writer holds for hand-written scenarios too
    for name in Scenario::builtin_names() {
        let s = Scenario::load(name).unwrap();
        let text = to_toml(&s).unwrap();
        assert_eq!(Scenario::from_toml_str(&text, name).unwrap(), s, "{name}");
    }
}

#[test]
fn world_seeds_are_distinct_and_depend_on_the_campaign_seed() {
    let a: Vec<u64> = (0..1000).map(|i| world_seed(1, i)).collect();
    let mut u = a.clone();
    u.sort_unstable();
    u.dedup();
    assert_eq!(u.len(), a.len());
    assert!(a.iter().all(|s| *s <= i64::MAX as u64));
    assert_ne!(world_seed(2, 0), a[0]);
    // the plan cycles through its classes
    let p = Plan::new(10, 1);
    assert_eq!(p.class_of(0), Class::Pillars);
    assert_eq!(p.class_of(9), Class::WallPoles);
    assert_eq!(p.seed_of(7), a[7]);
}

fn fly(plan: &Plan, jobs: usize) -> Outcome {
    campaign::run(plan, jobs, &FlightParams::default(), &|| false, &mut |_| {})
}

#[test]
fn same_seed_same_result_with_any_number_of_threads() {
    let plan = Plan::new(8, 3);
    let one = fly(&plan, 1);
    let two = fly(&plan, 2);
    assert!(
        !one.interrupted && one.errors.is_empty(),
        "{:?}",
        one.errors
    );
    assert_eq!(one.results.len(), 8);
    assert_eq!(one.results, two.results);
    let lim = Limits::of(&FlightParams::default());
    assert_eq!(
        report::summarize(&one, &lim).result_only(),
        report::summarize(&two, &lim).result_only()
    );
    // one world of each class, in order
    let classes: Vec<Class> = one.results.iter().map(|w| w.class).collect();
    assert_eq!(classes, Class::ALL.to_vec());
    // a different seed flies different worlds
    let other = fly(&Plan::new(2, 4), 2);
    assert_ne!(other.results[0], one.results[0]);
}

#[test]
fn a_worst_case_file_flies_again_bit_for_bit() {
    let dir = temp_dir("refly");
    let mut plan = Plan::new(3, 9);
    plan.classes = vec![Class::Pillars, Class::Corridor, Class::UTrap];
    let p = FlightParams::default();
    let o = campaign::run(&plan, 2, &p, &|| false, &mut |_| {});
    let s = report::write(&dir, &o, &p, true, 2).unwrap();
    assert_eq!(s.worst.len(), 3);
    for w in &s.worst {
        assert_eq!(w.refly_identical, Some(true), "{}", w.file);
        // as `haptop sim FILE --in-process` flies it: load the file, fly it
        // with the default parameters
        let path = dir.join(&w.file);
        let sc = Scenario::load(path.to_str().unwrap()).unwrap();
        let again = sim::fly_in_process(sc, FlightParams::default(), |_| {}).0;
        let orig = o.results.iter().find(|r| r.index == w.index).unwrap();
        assert_eq!(again.min_clearance_m, orig.min_clearance_m, "{}", w.file);
        assert_eq!(
            again.min_setpoint_clearance_m, orig.min_setpoint_clearance_m,
            "{}",
            w.file
        );
        assert_eq!(again.max_tracking_error_m, orig.max_tracking_error_m);
        assert_eq!(again.collision, orig.collision);
        assert_eq!(w.min_clearance_m, orig.min_clearance_m);
        // the file's name says what it is
        assert!(w
            .file
            .starts_with(&format!("worst/{:02}-{}-{}", w.rank, w.class, w.seed)));
    }
    // worst first
    assert!(s
        .worst
        .windows(2)
        .all(|k| k[0].min_clearance_m <= k[1].min_clearance_m));
    for f in ["summary.json", "histogram.svg", "worlds.csv"] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(dir.join("worlds.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_interrupted_campaign_keeps_and_writes_what_is_done() {
    let dir = temp_dir("stop");
    let plan = Plan::new(10, 2);
    let asked = AtomicUsize::new(0);
    // "Ctrl-C" once two worlds have started
    let stop = || asked.fetch_add(1, Ordering::SeqCst) >= 2;
    let p = FlightParams::default();
    let mut last = None;
    let o = campaign::run(&plan, 1, &p, &stop, &mut |pr| last = Some(pr.clone()));
    assert!(o.interrupted);
    assert_eq!(o.results.len(), 2);
    assert_eq!(
        o.results.iter().map(|w| w.index).collect::<Vec<_>>(),
        vec![0, 1]
    );
    assert_eq!(last.map(|p| (p.done, p.total)), Some((2, 10)));
    let s = report::write(&dir, &o, &p, false, 1).unwrap();
    assert!(s.interrupted);
    assert_eq!((s.worlds, s.worlds_requested), (2, 10));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["interrupted"], serde_json::Value::Bool(true));
    assert_eq!(json["worlds"], 2);
    assert_eq!(json["worst"][0]["refly_identical"], serde_json::Value::Null);
    // the same two worlds as an uninterrupted run's first two
    let full = fly(&Plan::new(2, 2), 1);
    assert_eq!(full.results, o.results);
    let _ = std::fs::remove_dir_all(&dir);
}

fn result(index: usize, class: Class, c: f64, sc: f64) -> WorldResult {
    WorldResult {
        index,
        class,
        seed: 100 + index as u64,
        min_clearance_m: c,
        min_setpoint_clearance_m: sc,
        collision: c < 0.5,
        max_tracking_error_m: 0.1,
        duration_s: 10.0,
    }
}

#[test]
fn the_summary_counts_collisions_classes_and_percentiles() {
    let plan = Plan {
        worlds: 6,
        seed: 1,
        classes: vec![Class::Pillars, Class::Door],
    };
    let results = vec![
        result(0, Class::Pillars, 0.30, 0.9),
        result(1, Class::Door, 1.20, 1.1),
        result(2, Class::Pillars, 0.49, 0.45),
        result(3, Class::Door, 0.80, 0.7),
        result(4, Class::Pillars, 1.00, 1.0),
        result(5, Class::Door, 0.50, 0.6),
    ];
    let o = Outcome {
        plan,
        jobs: 2,
        results,
        errors: Vec::new(),
        interrupted: false,
        wall_s: 2.0,
        busy_s: 3.0,
        cpu_s: 2.0,
    };
    let s = report::summarize(&o, &Limits::of(&FlightParams::default()));
    assert_eq!(s.collisions, 2, "0.30 and 0.49; 0.50 is not inside r_u");
    assert_eq!(s.setpoint_inside_r_u, 1);
    assert_eq!(s.min_clearance_m, 0.30);
    assert_eq!(s.min_setpoint_clearance_m, 0.45);
    assert_eq!(s.clearance_distribution_m.p0, 0.30);
    assert_eq!(s.clearance_distribution_m.p50, 0.50);
    assert_eq!(s.clearance_distribution_m.p100, 1.20);
    assert_eq!(s.worlds_per_s, 3.0);
    assert_eq!(s.flight_time_s, 60.0);
    assert_eq!(s.real_time_per_core, 30.0);
    assert_eq!(s.real_time_per_thread, 20.0);
    let p = &s.classes["pillars"];
    assert_eq!((p.worlds, p.collisions, p.min_clearance_m), (3, 2, 0.30));
    assert_eq!(p.worst_seed, 100);
    let d = &s.classes["door"];
    assert_eq!((d.worlds, d.collisions, d.p50_clearance_m), (3, 0, 0.80));
    let order: Vec<usize> = s.worst.iter().map(|w| w.index).collect();
    assert_eq!(order, vec![0, 2, 5, 3, 4, 1]);
    assert_eq!(s.worst[0].file, "worst/01-pillars-100.toml");
    // nearest rank
    let v = [1.0, 2.0, 3.0, 4.0];
    assert_eq!(
        [0.0, 1.0, 25.0, 26.0, 50.0, 100.0].map(|p| percentile(&v, p)),
        [1.0, 1.0, 1.0, 2.0, 2.0, 4.0]
    );
    assert!(percentile(&[], 50.0).is_nan());
    // the histogram marks r_u and colours the collisions
    let svg = report::histogram_svg(&o, &s);
    assert!(svg.contains("r_u = 0.5 m") && svg.contains("#d62728"));
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
}
