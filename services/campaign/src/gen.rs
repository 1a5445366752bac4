//! The random worlds: eight documented classes (see `README.md` for every
//! parameter range), each with a random operator script, built as a
//! [`Scenario`], written as scenario TOML and parsed back through
//! [`Scenario::from_toml_str`], so every world passes the very validation a
//! scenario file does and its file flies the same flight.
//!
//! Everything is drawn from one splitmix64 stream seeded with the world's
//! seed ([`world_seed`]), so a world is a pure function of (class, seed).
//! Geometry is drawn in a local frame (the vehicle at the origin, the class's
//! "forward" along +x), then rotated by a random angle and rounded (1 mm,
//! 0.01 s, 0.1 mm of hand, 0.1°), so that the TOML reads cleanly.

use haptop_core::splitmix::SplitMix;
use serde::Serialize;
use sim::scenario::{Checks, Gust, OperatorEvent, Scenario, VehicleStart};
use sim::world::{Cylinder, Person, Wall, Waypoint, World};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI, TAU};
use std::fmt::Write as _;

/// The vehicle flies here (NED z, 1 m above the ground), as in the shipped
/// scenarios.
pub const ALTITUDE_Z_M: f64 = -1.0;
/// Position sphere radius r_* of the joystick mapping \[m\] (scenarios/README.md).
pub const R_STAR_M: f64 = 0.02;
/// Centre drift gain K_v of the joystick mapping \[1/s\]: a hand target at
/// radius r > r_* drifts the centre at K_v (r − r_*) m/s.
pub const K_V_PER_S: f64 = 100.0;
/// The hand spring settles about this short of a target beyond the sphere
/// \[m\] (scenarios/README.md); pushes add it so that the drift is the one
/// drawn.
pub const HAND_SHORTFALL_M: f64 = 0.001;
/// The fastest push drawn \[m/s\]: v_max of Table 1.
pub const PUSH_MAX_MPS: f64 = 2.0;
/// The slowest push drawn \[m/s\].
pub const PUSH_MIN_MPS: f64 = 0.2;
/// Largest hand target of fine positioning \[m\] (inside the sphere r_*).
pub const FINE_MAX_M: f64 = 0.018;
/// The campaign starts the vehicle at least this far from every obstacle
/// (except in corridors narrower than twice it, where the axis is the
/// farthest point) \[m\]: d_crit of Table 1, so that a collision is the
/// flight's doing, not the start's. The scenario rule itself is r_u = 0.5 m.
pub const START_CLEARANCE_M: f64 = 1.0;
/// Strongest wind (steady plus gust) \[m/s\].
pub const WIND_MAX_MPS: f64 = 4.0;
/// Fastest person \[m/s\].
pub const PERSON_MAX_MPS: f64 = 1.5;
/// Redraws of a world whose draw broke a class rule before giving up.
const MAX_DRAWS: usize = 200;

/// The world classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Class {
    /// Pillar forests: r from 2 cm to 0.5 m, surface gaps from 1.0 m.
    Pillars,
    /// A long wall with thin poles standing in front of it.
    WallPoles,
    /// Corridors 1.2–3 m wide with one or two bends of 30–90°.
    Corridor,
    /// A wall with a door (0.8–2.5 m) into a closed room.
    Door,
    /// A dead-end hallway (1.2–3 m wide) entered from a wall.
    DeadEnd,
    /// A free-standing U (1.5–4 m wide, 1–3 m deep) open towards the vehicle.
    UTrap,
    /// People crossing (0.4–1.5 m/s) in the open or beside a wall.
    People,
    /// Steady wind and gusts up to 4 m/s, near a wall or pillars.
    Wind,
}

impl Class {
    /// Every class, in the order worlds cycle through them.
    pub const ALL: [Class; 8] = [
        Class::Pillars,
        Class::WallPoles,
        Class::Corridor,
        Class::Door,
        Class::DeadEnd,
        Class::UTrap,
        Class::People,
        Class::Wind,
    ];

    /// The class's name in summaries and file names.
    pub fn name(self) -> &'static str {
        match self {
            Class::Pillars => "pillars",
            Class::WallPoles => "wall-poles",
            Class::Corridor => "corridor",
            Class::Door => "door",
            Class::DeadEnd => "dead-end",
            Class::UTrap => "u-trap",
            Class::People => "people",
            Class::Wind => "wind",
        }
    }

    /// The class of a name (as [`Class::name`] gives it).
    pub fn from_name(name: &str) -> Option<Class> {
        Class::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Every name, comma separated (for messages).
    pub fn names() -> String {
        Class::ALL.map(Class::name).join(", ")
    }
}

impl std::fmt::Display for Class {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for Class {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// The generator: splitmix64 over the world's seed.
pub struct Rng(pub u64);

impl SplitMix for Rng {
    fn state(&mut self) -> &mut u64 {
        &mut self.0
    }
}

impl Rng {
    /// True with probability `p`.
    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
    /// Uniform in ±`a`.
    fn sym(&mut self, a: f64) -> f64 {
        self.uniform(-a, a)
    }
    /// Log-uniform in \[lo, hi) (lo > 0): as many thin poles as thick pillars.
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo * (hi / lo).powf(self.unit())
    }
    /// +1 or −1.
    fn sign(&mut self) -> f64 {
        if self.chance(0.5) {
            1.0
        } else {
            -1.0
        }
    }
    /// Centiseconds uniform in \[lo, hi\].
    fn cs(&mut self, lo: u32, hi: u32) -> u32 {
        self.range(lo as u64, hi as u64) as u32
    }
}

/// The seed of world `index` of a campaign seeded `campaign_seed`: the
/// `index`-th output of splitmix64 seeded with `campaign_seed` (computed
/// directly, so a world does not depend on the others nor on how many run
/// at once), cut to 63 bits (a TOML integer).
pub fn world_seed(campaign_seed: u64, index: u64) -> u64 {
    let mut r = Rng(campaign_seed.wrapping_add(index.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    r.next() & (i64::MAX as u64)
}

/// One generated world.
#[derive(Debug, Clone)]
pub struct GeneratedWorld {
    pub class: Class,
    pub seed: u64,
    /// The scenario TOML (what a worst-case file holds, without its header).
    pub toml: String,
    /// The scenario as parsed back from `toml`: the one that is flown.
    pub scenario: Scenario,
}

/// Generates the world of `class` for `seed`: draws it (redrawing, from the
/// same stream, while a class rule such as the start clearance is broken),
/// writes its TOML and parses that back with [`Scenario::from_toml_str`].
/// An error means a generator bug: a draw the scenario rules reject, or a
/// TOML that does not read back as the scenario it was written from.
pub fn generate(class: Class, seed: u64) -> Result<GeneratedWorld, String> {
    let mut rng = Rng(seed);
    let origin = format!("{class}-{seed}.toml");
    for _ in 0..MAX_DRAWS {
        let Some(built) = draw(class, seed, &mut rng) else {
            continue;
        };
        let toml = to_toml(&built)?;
        let scenario = Scenario::from_toml_str(&toml, &origin)
            .map_err(|e| format!("the generated world does not validate: {e}\n{toml}"))?;
        if scenario != built {
            return Err(format!(
                "{origin}: the generated world does not read back as written\n{toml}"
            ));
        }
        return Ok(GeneratedWorld {
            class,
            seed,
            toml,
            scenario,
        });
    }
    Err(format!(
        "{origin}: no draw met the class's rules in {MAX_DRAWS} tries"
    ))
}

// ---------------------------------------------------------------------------
// A draw in the local frame.

/// What a class draws: the world and wind in the local frame (vehicle at
/// the origin), and what its operator does.
struct Draft {
    world: World,
    wind: Vec<Gust>,
    yaw_local_rad: f64,
    duration_cs: u32,
    ops: OpStyle,
    /// Least start clearance this class promises \[m\].
    start_clearance_m: f64,
    description: String,
}

/// How the operator of a class behaves: the route it means to fly (legs of
/// direction \[rad\] and length \[m\], local frame) and the weights of its
/// actions.
struct OpStyle {
    route: Vec<(f64, f64)>,
    /// Route pushes deviate from the leg's direction by up to ± this \[rad\].
    spread_rad: f64,
    /// Share of pushes at v_max.
    full_share: f64,
    /// Weights of: route push, random push, blind push, reversal, release,
    /// fine positioning.
    weights: [f64; 6],
}

const WEIGHTS: [f64; 6] = [0.55, 0.05, 0.08, 0.08, 0.10, 0.14];
const WEIGHTS_WIND: [f64; 6] = [0.35, 0.05, 0.07, 0.05, 0.30, 0.18];

fn wall(a: [f64; 2], b: [f64; 2]) -> Wall {
    Wall { a_m: a, b_m: b }
}

fn dir(a: f64) -> [f64; 2] {
    [a.cos(), a.sin()]
}

fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

fn scale(a: [f64; 2], k: f64) -> [f64; 2] {
    [a[0] * k, a[1] * k]
}

fn hypot(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

/// A yaw for the start: along `forward` ± 45° most of the time, else any.
fn start_yaw(rng: &mut Rng, forward: f64) -> f64 {
    if rng.chance(0.7) {
        forward + rng.sym(FRAC_PI_4)
    } else {
        rng.uniform(-PI, PI)
    }
}

/// Places up to `n` pillars by dart throwing in the box `x`, `y`, radii
/// log-uniform in `r`, keeping `gap_m` between surfaces and `keep_m` from the
/// start.
fn scatter_pillars(
    rng: &mut Rng,
    n: usize,
    x: (f64, f64),
    y: (f64, f64),
    r: (f64, f64),
    gap_m: f64,
    keep_m: f64,
) -> Vec<Cylinder> {
    let mut out: Vec<Cylinder> = Vec::with_capacity(n);
    for _ in 0..(40 * n) {
        if out.len() >= n {
            break;
        }
        let c = [rng.uniform(x.0, x.1), rng.uniform(y.0, y.1)];
        let rad = rng.log_uniform(r.0, r.1);
        // 3 mm beyond the rule: the rounding to 1 mm cannot break it.
        let clear = hypot(c) - rad >= keep_m + 0.003
            && out.iter().all(|o| {
                hypot([c[0] - o.center_m[0], c[1] - o.center_m[1]]) - rad - o.radius_m
                    >= gap_m + 0.003
            });
        if clear {
            out.push(Cylinder {
                center_m: c,
                radius_m: rad,
            });
        }
    }
    out
}

fn draw(class: Class, seed: u64, rng: &mut Rng) -> Option<Scenario> {
    let d = match class {
        Class::Pillars => pillars(rng),
        Class::WallPoles => wall_poles(rng),
        Class::Corridor => corridor(rng),
        Class::Door => door(rng),
        Class::DeadEnd => dead_end(rng),
        Class::UTrap => u_trap(rng),
        Class::People => people(rng),
        Class::Wind => wind(rng),
    };
    finish(class, seed, rng, d)
}

fn pillars(rng: &mut Rng) -> Draft {
    let gap = rng.uniform(1.0, 2.5);
    let len = rng.uniform(8.0, 16.0);
    let width = rng.uniform(6.0, 12.0);
    let n = rng.range(8, 30) as usize;
    let cyl = scatter_pillars(
        rng,
        n,
        (-3.0, len),
        (-0.5 * width, 0.5 * width),
        (0.02, 0.5),
        gap,
        START_CLEARANCE_M,
    );
    let forward = rng.sym(20f64.to_radians());
    let (rmin, rmax) = cyl.iter().fold((f64::INFINITY, 0.0f64), |(a, b), c| {
        (a.min(c.radius_m), b.max(c.radius_m))
    });
    Draft {
        description: format!(
            "pillar forest: {} pillars, r {rmin:.3}-{rmax:.3} m, surface gaps >= {gap:.2} m, {len:.1} m x {width:.1} m ahead",
            cyl.len()
        ),
        world: World {
            cylinders: cyl,
            ..World::default()
        },
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, forward),
        duration_cs: rng.cs(1500, 2500),
        ops: OpStyle {
            route: vec![(forward, len + 3.0)],
            spread_rad: 25f64.to_radians(),
            full_share: 0.5,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

fn wall_poles(rng: &mut Rng) -> Draft {
    let dist = rng.uniform(2.0, 5.0);
    let len = rng.uniform(10.0, 30.0);
    let y0 = rng.sym(3.0);
    let (ya, yb) = (y0 - 0.5 * len, y0 + 0.5 * len);
    let mut world = World {
        walls: vec![wall([dist, ya], [dist, yb])],
        ..World::default()
    };
    let n = rng.range(1, 5) as usize;
    let mut standoffs = Vec::new();
    for _ in 0..(40 * n) {
        if world.cylinders.len() >= n {
            break;
        }
        let r = rng.uniform(0.02, 0.1);
        let s = rng.uniform(0.1, 1.5);
        let c = [dist - s - r, rng.uniform(ya + 1.0, yb - 1.0)];
        let ok = hypot(c) - r >= START_CLEARANCE_M + 0.003
            && world.cylinders.iter().all(|o| {
                hypot([c[0] - o.center_m[0], c[1] - o.center_m[1]]) - r - o.radius_m >= 1.003
            });
        if ok {
            world.cylinders.push(Cylinder {
                center_m: c,
                radius_m: r,
            });
            standoffs.push(s);
        }
    }
    let side = rng.sign();
    let into = rng.sym(30f64.to_radians());
    Draft {
        description: format!(
            "long wall {len:.1} m at {dist:.2} m ahead with {} thin poles (r 0.02-0.1 m) {} m in front of it",
            world.cylinders.len(),
            standoffs
                .iter()
                .map(|s| format!("{s:.2}"))
                .collect::<Vec<_>>()
                .join("/")
        ),
        world,
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, 0.0),
        duration_cs: rng.cs(1600, 2800),
        ops: OpStyle {
            route: vec![
                (into, dist),
                (side * FRAC_PI_2 + side * rng.uniform(0.0, 0.5), 0.35 * len),
                (-side * FRAC_PI_2, 0.6 * len),
            ],
            spread_rad: 20f64.to_radians(),
            full_share: 0.35,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

/// The two walls of a corridor of width `w` along the centreline `pts`
/// (mitred at the bends).
fn corridor_walls(pts: &[[f64; 2]], w: f64, out: &mut Vec<Wall>) {
    let n = pts.len();
    let normal = |k: usize| {
        let d = [pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]];
        let l = hypot(d);
        [-d[1] / l, d[0] / l]
    };
    for side in [1.0, -1.0] {
        let mut off = Vec::with_capacity(n);
        for (k, p) in pts.iter().enumerate() {
            let o = if k == 0 {
                scale(normal(0), 0.5 * w)
            } else if k == n - 1 {
                scale(normal(n - 2), 0.5 * w)
            } else {
                let (a, b) = (normal(k - 1), normal(k));
                let m = add(a, b);
                let ml = hypot(m);
                let m = scale(m, 1.0 / ml);
                let cos_half = m[0] * b[0] + m[1] * b[1];
                scale(m, 0.5 * w / cos_half)
            };
            off.push(add(*p, scale(o, side)));
        }
        for k in 0..n - 1 {
            out.push(wall(off[k], off[k + 1]));
        }
    }
}

fn corridor(rng: &mut Rng) -> Draft {
    let w = rng.uniform(1.2, 3.0);
    let n_seg = rng.range(2, 3) as usize;
    let mut heading = 0.0;
    let mut pts = vec![[-1.5, 0.0]];
    let mut legs = Vec::new();
    let mut bends = Vec::new();
    let mut turned = 0.0;
    for k in 0..n_seg {
        let l = if k == 0 {
            rng.uniform(4.0, 8.0)
        } else {
            let mut b = rng.uniform(30.0, 90.0).to_radians() * rng.sign();
            // never fold back onto itself: at most 135° of turn in total
            if (turned + b).abs() > 135f64.to_radians() {
                b = -b;
            }
            turned += b;
            heading += b;
            bends.push(b.to_degrees());
            rng.uniform(3.0, 7.0)
        };
        let last = *pts.last().unwrap_or(&[0.0, 0.0]);
        pts.push(add(last, scale(dir(heading), l)));
        let fly = if k == 0 { l - 1.5 } else { l };
        legs.push((heading, if k == n_seg - 1 { fly + 3.0 } else { fly }));
    }
    let mut walls = Vec::new();
    corridor_walls(&pts, w, &mut walls);
    Draft {
        description: format!(
            "corridor {w:.2} m wide, {n_seg} segments, bends {} deg",
            bends
                .iter()
                .map(|b| format!("{b:.0}"))
                .collect::<Vec<_>>()
                .join("/")
        ),
        world: World {
            walls,
            ..World::default()
        },
        wind: Vec::new(),
        yaw_local_rad: if rng.chance(0.7) {
            rng.sym(30f64.to_radians())
        } else {
            rng.uniform(-PI, PI)
        },
        duration_cs: rng.cs(1800, 3000),
        ops: OpStyle {
            route: legs,
            spread_rad: 10f64.to_radians(),
            full_share: 0.4,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M.min(0.5 * w - 0.002),
    }
}

fn door(rng: &mut Rng) -> Draft {
    let dist = rng.uniform(2.5, 5.0);
    let half = rng.uniform(4.0, 8.0);
    let wd = rng.uniform(0.8, 2.5);
    let yc = rng.sym(1.5);
    let depth = rng.uniform(3.0, 6.0);
    let back = dist + depth;
    let walls = vec![
        wall([dist, -half], [dist, yc - 0.5 * wd]),
        wall([dist, yc + 0.5 * wd], [dist, half]),
        wall([back, -half], [back, half]),
        wall([dist, -half], [back, -half]),
        wall([dist, half], [back, half]),
    ];
    let to_door = yc.atan2(dist);
    Draft {
        description: format!(
            "door {wd:.2} m wide in a wall {dist:.2} m ahead, into a closed room {depth:.1} m deep"
        ),
        world: World {
            walls,
            ..World::default()
        },
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, to_door),
        duration_cs: rng.cs(1600, 2600),
        ops: OpStyle {
            route: vec![(to_door, dist.hypot(yc)), (0.0, depth)],
            spread_rad: 8f64.to_radians(),
            full_share: 0.35,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

fn dead_end(rng: &mut Rng) -> Draft {
    let w = rng.uniform(1.2, 3.0);
    let dist = rng.uniform(2.0, 4.0);
    let len = rng.uniform(3.0, 8.0);
    let yc = rng.sym(1.0);
    let (f1, f2) = (rng.uniform(2.0, 6.0), rng.uniform(2.0, 6.0));
    let (yl, yr) = (yc - 0.5 * w, yc + 0.5 * w);
    let end = dist + len;
    let walls = vec![
        wall([dist, yl], [end, yl]),
        wall([dist, yr], [end, yr]),
        wall([end, yl], [end, yr]),
        wall([dist, yl], [dist, yl - f1]),
        wall([dist, yr], [dist, yr + f2]),
    ];
    let to_mouth = yc.atan2(dist);
    Draft {
        description: format!(
            "dead-end hallway {w:.2} m wide, {len:.1} m deep, its mouth {dist:.2} m ahead in a wall"
        ),
        world: World {
            walls,
            ..World::default()
        },
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, to_mouth),
        duration_cs: rng.cs(1600, 2600),
        ops: OpStyle {
            route: vec![(to_mouth, dist.hypot(yc)), (0.0, len + 2.0)],
            spread_rad: 5f64.to_radians(),
            full_share: 0.5,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

fn u_trap(rng: &mut Rng) -> Draft {
    let wu = rng.uniform(1.5, 4.0);
    let du = rng.uniform(1.0, 3.0);
    let dist = rng.uniform(2.0, 5.0);
    let yc = rng.sym(1.5);
    let (yl, yr) = (yc - 0.5 * wu, yc + 0.5 * wu);
    let back = dist + du;
    let walls = vec![
        wall([dist, yl], [back, yl]),
        wall([dist, yr], [back, yr]),
        wall([back, yl], [back, yr]),
    ];
    let to_trap = yc.atan2(dist + 0.5 * du);
    Draft {
        description: format!(
            "U-trap {wu:.2} m wide, {du:.2} m deep, open towards the vehicle {dist:.2} m ahead"
        ),
        world: World {
            walls,
            ..World::default()
        },
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, to_trap),
        duration_cs: rng.cs(1400, 2400),
        ops: OpStyle {
            route: vec![(to_trap, (dist + du).hypot(yc) + 1.0)],
            spread_rad: 25f64.to_radians(),
            full_share: 0.5,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

fn people(rng: &mut Rng) -> Draft {
    let duration_cs = rng.cs(1400, 2400);
    let dur = duration_cs as f64 / 100.0;
    let forward = rng.sym(20f64.to_radians());
    let mut world = World::default();
    let beside = rng.chance(0.3);
    if beside {
        let y = rng.uniform(2.5, 4.0) * rng.sign();
        world.walls.push(wall([-6.0, y], [12.0, y]));
    }
    let n = rng.range(1, 3) as usize;
    let mut speeds = Vec::new();
    for _ in 0..n {
        let speed = rng.uniform(0.4, PERSON_MAX_MPS);
        let s = rng.uniform(0.0, 6.0);
        let p = add(scale(dir(forward), s), [0.0, rng.sym(0.5)]);
        let e = dir(rng.uniform(-PI, PI));
        let t_c = rng.uniform(2.0, dur - 3.0);
        let (mut a, b) = (rng.uniform(3.0, 8.0), rng.uniform(3.0, 8.0));
        // a walk that would begin before t = 0 begins at t = 0, part-way
        let t0 = (t_c - a / speed).max(0.0);
        a = (t_c - t0) * speed;
        let t1 = t_c + b / speed;
        world.people.push(Person {
            radius_m: rng.uniform(0.2, 0.35),
            waypoints: vec![
                Waypoint {
                    t_s: t0,
                    at_m: add(p, scale(e, -a)),
                },
                Waypoint {
                    t_s: t1,
                    at_m: add(p, scale(e, b)),
                },
            ],
        });
        speeds.push(speed);
    }
    Draft {
        description: format!(
            "{n} people crossing at {} m/s{}",
            speeds
                .iter()
                .map(|s| format!("{s:.2}"))
                .collect::<Vec<_>>()
                .join("/"),
            if beside { ", beside a wall" } else { "" }
        ),
        world,
        wind: Vec::new(),
        yaw_local_rad: start_yaw(rng, forward),
        duration_cs,
        ops: OpStyle {
            route: vec![(forward, rng.uniform(2.0, 8.0))],
            spread_rad: 30f64.to_radians(),
            full_share: 0.2,
            weights: WEIGHTS,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

fn wind(rng: &mut Rng) -> Draft {
    let duration_cs = rng.cs(1600, 2600);
    let dur = duration_cs as f64 / 100.0;
    let mut world = World::default();
    let env = rng.below(3);
    let towards = match env {
        0 => {
            let dist = rng.uniform(1.5, 4.0);
            world.walls.push(wall([dist, -6.0], [dist, 6.0]));
            Some(0.0)
        }
        1 => {
            let n = rng.range(3, 8) as usize;
            world.cylinders =
                scatter_pillars(rng, n, (-6.0, 6.0), (-6.0, 6.0), (0.05, 0.4), 1.5, 1.5);
            None
        }
        _ => {
            let dist = rng.uniform(4.0, 8.0);
            world.walls.push(wall([dist, -10.0], [dist, 10.0]));
            Some(0.0)
        }
    };
    let wind_dir = match towards {
        Some(a) if rng.chance(0.5) => a + rng.sym(30f64.to_radians()),
        _ => rng.uniform(-PI, PI),
    };
    let mut gusts = Vec::new();
    let steady = if rng.chance(0.4) {
        rng.uniform(3.0, WIND_MAX_MPS)
    } else {
        rng.uniform(0.0, 3.0)
    };
    let start = rng.uniform(0.5, 6.0);
    let to_end = rng.chance(0.6);
    let end = if to_end {
        dur
    } else {
        (start + rng.uniform(4.0, 10.0)).min(dur)
    };
    if steady > 0.05 && end - start > 1.0 {
        gusts.push(Gust {
            start_s: start,
            end_s: end,
            velocity_mps: [steady * wind_dir.cos(), steady * wind_dir.sin(), 0.0],
            rise_s: rng.uniform(0.5, 2.0).min(0.5 * (end - start)),
        });
    }
    // gusts one after the other, so that no two add up beyond WIND_MAX_MPS
    let mut t = rng.uniform(1.0, 4.0);
    for _ in 0..rng.range(if gusts.is_empty() { 1 } else { 0 }, 2) {
        let len = rng.uniform(1.0, 5.0);
        if t + len > dur {
            break;
        }
        let room = (WIND_MAX_MPS - steady).max(0.0);
        let speed = if gusts.is_empty() {
            rng.uniform(0.5 * WIND_MAX_MPS, WIND_MAX_MPS)
        } else {
            rng.uniform(0.0, room)
        };
        let a = if rng.chance(0.5) {
            wind_dir + rng.sym(FRAC_PI_4)
        } else {
            rng.uniform(-PI, PI)
        };
        gusts.push(Gust {
            start_s: t,
            end_s: t + len,
            velocity_mps: [speed * a.cos(), speed * a.sin(), 0.0],
            rise_s: rng.uniform(0.1, 1.0).min(0.5 * len),
        });
        t += len + rng.uniform(0.5, 4.0);
    }
    let envs = ["a wall near", "pillars", "a wall far"];
    let desc = format!(
        "wind near {}: steady {steady:.2} m/s from {start:.1} s{}, {} gusts",
        envs[env as usize],
        if to_end { " to the end" } else { "" },
        gusts.len().saturating_sub(usize::from(steady > 0.05))
    );
    Draft {
        description: desc,
        world,
        wind: gusts,
        yaw_local_rad: rng.uniform(-PI, PI),
        duration_cs,
        ops: OpStyle {
            route: vec![(towards.unwrap_or(0.0) + rng.sym(FRAC_PI_2), 3.0)],
            spread_rad: 30f64.to_radians(),
            full_share: 0.25,
            weights: WEIGHTS_WIND,
        },
        start_clearance_m: START_CLEARANCE_M,
    }
}

// ---------------------------------------------------------------------------
// The operator's script.

/// One hand action: a target (joystick frame, local) or a release.
#[derive(Clone, Copy)]
enum Hand {
    At([f64; 2]),
    Release,
}

/// The hand target that drifts the centre at `speed` towards `dir`.
fn push_target(dir: f64, speed: f64) -> [f64; 2] {
    let r = R_STAR_M + HAND_SHORTFALL_M + speed / K_V_PER_S;
    [r * dir.cos(), r * dir.sin()]
}

fn draw_speed(rng: &mut Rng, full_share: f64) -> f64 {
    if rng.chance(full_share) {
        PUSH_MAX_MPS
    } else {
        rng.uniform(PUSH_MIN_MPS, PUSH_MAX_MPS)
    }
}

fn wrap(a: f64) -> f64 {
    let mut x = (a + PI) % TAU;
    if x < 0.0 {
        x += TAU;
    }
    x - PI
}

/// The operator's script, local frame, in centiseconds: hold still at 0,
/// then actions until the tail, then a release held to the end.
fn script(rng: &mut Rng, ops: &OpStyle, yaw0: f64, duration_cs: u32) -> Vec<(u32, Hand)> {
    let mut ev = vec![(0u32, Hand::At([0.0, 0.0]))];
    let end = duration_cs - rng.cs(300, 500);
    let mut t = rng.cs(30, 150);
    // The heading the yaw-first rule (§4.3) leaves: a push outside ±90° of
    // it turns the vehicle first.
    let mut heading = yaw0;
    let mut last: Option<(f64, f64, bool)> = None; // dir, speed, on the route
    let mut leg = 0usize;
    let mut left = ops.route.first().map_or(0.0, |l| l.1);
    let total: f64 = ops.weights.iter().sum();
    fn push(ev: &mut Vec<(u32, Hand)>, t: u32, d: f64, v: f64, heading: &mut f64) {
        ev.push((t, Hand::At(push_target(d, v))));
        if wrap(d - *heading).abs() > FRAC_PI_2 {
            *heading = d;
        }
    }
    while end > t + 50 {
        let room = end - t;
        let mut u = rng.uniform(0.0, total);
        let mut action = 0;
        while action < 5 && u >= ops.weights[action] {
            u -= ops.weights[action];
            action += 1;
        }
        if action == 3 && last.is_none() {
            action = 4; // nothing to reverse yet: let go instead
        }
        let dur;
        match action {
            0 => {
                let (ldir, _) = ops.route.get(leg).copied().unwrap_or((0.0, 0.0));
                let d = ldir + rng.sym(ops.spread_rad);
                let v = draw_speed(rng, ops.full_share);
                let want = ((left.max(0.5) / v) * 100.0).round() as u32;
                dur = want.clamp(100, 600).min(room);
                left -= v * dur as f64 / 100.0;
                if left <= 0.2 && leg + 1 < ops.route.len() {
                    leg += 1;
                    left = ops.route[leg].1;
                }
                push(&mut ev, t, d, v, &mut heading);
                last = Some((d, v, true));
            }
            1 => {
                let d = rng.uniform(-PI, PI);
                let v = draw_speed(rng, ops.full_share);
                dur = rng.cs(50, 300).min(room);
                push(&mut ev, t, d, v, &mut heading);
                last = Some((d, v, false));
            }
            2 => {
                // into the scanner's rear 90° (blind sector) of the heading
                let d = heading + PI + rng.sym(FRAC_PI_4);
                let v = draw_speed(rng, ops.full_share);
                // long enough to fly after the yaw-first turn (0.8 rad/s)
                dur = rng.cs(200, 500).min(room);
                push(&mut ev, t, d, v, &mut heading);
                last = Some((d, v, false));
            }
            3 => {
                let (d0, v0, on_route) = last.unwrap_or((0.0, 1.0, false));
                let d = d0 + PI + rng.sym(0.2);
                let v = v0 * rng.uniform(0.5, 1.0);
                dur = rng.cs(50, 300).min(room);
                if on_route {
                    left += v * dur as f64 / 100.0;
                }
                push(&mut ev, t, d, v, &mut heading);
                last = Some((d, v, false));
            }
            4 => {
                dur = rng.cs(100, 400).min(room);
                ev.push((t, Hand::Release));
            }
            _ => {
                // fine positioning: a few targets inside the sphere
                let k = rng.range(2, 4);
                let mut used = 0;
                for _ in 0..k {
                    let step = rng.cs(50, 200);
                    if used + step > room {
                        break;
                    }
                    let r = rng.uniform(0.0, FINE_MAX_M);
                    let a = rng.uniform(-PI, PI);
                    ev.push((t + used, Hand::At([r * a.cos(), r * a.sin()])));
                    used += step;
                }
                if used == 0 {
                    break;
                }
                dur = used;
            }
        }
        t += dur;
    }
    ev.push((t, Hand::Release));
    ev
}

// ---------------------------------------------------------------------------
// From the local draft to the scenario (rotated and rounded).

fn round_to(x: f64, q: f64) -> f64 {
    let r = (x / q).round() * q;
    // one decimal representation: no −0 and no 0.30000000000000004
    let digits = (-q.log10()).round().max(0.0) as usize;
    let s = format!("{r:.digits$}");
    let v: f64 = s.parse().unwrap_or(r);
    if v == 0.0 {
        0.0
    } else {
        v
    }
}

fn finish(class: Class, seed: u64, rng: &mut Rng, d: Draft) -> Option<Scenario> {
    let theta = if rng.chance(0.25) {
        0.0
    } else {
        rng.uniform(-PI, PI)
    };
    let (c, s) = (theta.cos(), theta.sin());
    let rot = |p: [f64; 2]| {
        [
            round_to(c * p[0] - s * p[1], 1e-3),
            round_to(s * p[0] + c * p[1], 1e-3),
        ]
    };
    let world = World {
        walls: d
            .world
            .walls
            .iter()
            .map(|w| wall(rot(w.a_m), rot(w.b_m)))
            .collect(),
        cylinders: d
            .world
            .cylinders
            .iter()
            .map(|k| Cylinder {
                center_m: rot(k.center_m),
                radius_m: round_to(k.radius_m, 1e-3),
            })
            .collect(),
        people: d
            .world
            .people
            .iter()
            .map(|p| Person {
                radius_m: round_to(p.radius_m, 1e-3),
                waypoints: people_waypoints(&p.waypoints, &rot),
            })
            .collect(),
    };
    let wind = d
        .wind
        .iter()
        .map(|g| {
            let v = rot_round(g.velocity_mps, c, s, 1e-2);
            // rounding must not lift the wind above its bound
            let sp = v[0].hypot(v[1]);
            let v = if sp > WIND_MAX_MPS {
                let k = (WIND_MAX_MPS - 0.005) / sp;
                [round_to(v[0] * k, 1e-2), round_to(v[1] * k, 1e-2), 0.0]
            } else {
                v
            };
            let start_s = round_to(g.start_s, 1e-2);
            let mut end_s = round_to(g.end_s, 1e-2);
            while end_s <= start_s {
                end_s = round_to(end_s + 0.01, 1e-2);
            }
            // the parser's rule, in the same arithmetic: rise_s <= (end_s − start_s)/2
            let half = 0.5 * (end_s - start_s);
            let mut rise_s = round_to(g.rise_s, 1e-2);
            while rise_s > half {
                rise_s = round_to(rise_s - 0.01, 1e-2);
            }
            Gust {
                start_s,
                end_s,
                velocity_mps: v,
                rise_s: rise_s.max(0.0),
            }
        })
        .collect();
    let script = script(rng, &d.ops, d.yaw_local_rad, d.duration_cs);
    let operator = script
        .into_iter()
        .map(|(t_cs, h)| match h {
            Hand::At(p) => {
                let v = rot_round([p[0], p[1], 0.0], c, s, 1e-4);
                OperatorEvent {
                    t_s: t_cs as f64 / 100.0,
                    hand_m: Some(v),
                    release: false,
                }
            }
            Hand::Release => OperatorEvent {
                t_s: t_cs as f64 / 100.0,
                hand_m: None,
                release: true,
            },
        })
        .collect();
    let yaw_deg = round_to(wrap(d.yaw_local_rad + theta).to_degrees(), 0.1).clamp(-180.0, 180.0);
    let sc = Scenario {
        name: format!("{class}-{seed}"),
        description: format!(
            "haptop campaign world, class {class}, seed {seed}: {}",
            d.description
        ),
        duration_s: d.duration_cs as f64 / 100.0,
        seed,
        vehicle: VehicleStart {
            start_m: [0.0, 0.0, ALTITUDE_Z_M],
            yaw_deg,
        },
        world,
        operator,
        wind,
        faults: Vec::new(),
        laser_faults: Vec::new(),
        checks: Checks {
            suite: "none".into(),
        },
    };
    // The class's promise on the start (the rule itself is r_u).
    let clear = sc.world.clearance_m([0.0, 0.0], 0.0);
    if clear.is_nan() || clear < d.start_clearance_m {
        return None;
    }
    Some(sc)
}

fn rot_round(v: [f64; 3], c: f64, s: f64, q: f64) -> [f64; 3] {
    [
        round_to(c * v[0] - s * v[1], q),
        round_to(s * v[0] + c * v[1], q),
        round_to(v[2], q),
    ]
}

/// Rotated, rounded waypoints whose speed stays within [`PERSON_MAX_MPS`]
/// (the end time moves later by centiseconds if the rounding sped one up).
fn people_waypoints(wps: &[Waypoint], rot: &dyn Fn([f64; 2]) -> [f64; 2]) -> Vec<Waypoint> {
    let mut out: Vec<Waypoint> = Vec::with_capacity(wps.len());
    for w in wps {
        let at_m = rot(w.at_m);
        let mut t_s = round_to(w.t_s, 1e-2);
        if let Some(p) = out.last() {
            let dist = hypot([at_m[0] - p.at_m[0], at_m[1] - p.at_m[1]]);
            while t_s <= p.t_s || dist / (t_s - p.t_s) > PERSON_MAX_MPS {
                t_s = round_to(t_s + 0.01, 1e-2);
            }
        }
        out.push(Waypoint { t_s, at_m });
    }
    out
}

// ---------------------------------------------------------------------------
// TOML.

/// A number as TOML reads it back to the same f64: the shortest
/// round-trip form, with a `.0` for whole numbers (a TOML float).
fn num(x: f64) -> String {
    let s = format!("{x}");
    if s.contains(['.', 'e', 'E', 'i', 'N']) {
        s
    } else {
        format!("{s}.0")
    }
}

fn arr(a: &[f64]) -> String {
    let parts: Vec<String> = a.iter().map(|v| num(*v)).collect();
    format!("[{}]", parts.join(", "))
}

fn string(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            c if c.is_control() => {
                let _ = write!(o, "\\u{:04X}", c as u32);
            }
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

/// Writes a scenario as the TOML `Scenario::from_toml_str` reads back to
/// the same value (scenarios/README.md's schema). Scenarios with
/// `laser_faults` are refused (the campaign never makes them).
pub fn to_toml(s: &Scenario) -> Result<String, String> {
    if !s.laser_faults.is_empty() {
        return Err(format!("{}: laser_faults are not written", s.name));
    }
    let mut o = String::new();
    let _ = writeln!(o, "name = {}", string(&s.name));
    let _ = writeln!(o, "description = {}", string(&s.description));
    let _ = writeln!(o, "duration_s = {}", num(s.duration_s));
    let _ = writeln!(o, "seed = {}", s.seed);
    let _ = writeln!(o, "\n[vehicle]");
    let _ = writeln!(o, "start_m = {}", arr(&s.vehicle.start_m));
    let _ = writeln!(o, "yaw_deg = {}", num(s.vehicle.yaw_deg));
    for w in &s.world.walls {
        let _ = writeln!(
            o,
            "\n[[world.walls]]\na_m = {}\nb_m = {}",
            arr(&w.a_m),
            arr(&w.b_m)
        );
    }
    for c in &s.world.cylinders {
        let _ = writeln!(
            o,
            "\n[[world.cylinders]]\ncenter_m = {}\nradius_m = {}",
            arr(&c.center_m),
            num(c.radius_m)
        );
    }
    for p in &s.world.people {
        let _ = writeln!(
            o,
            "\n[[world.people]]\nradius_m = {}\nwaypoints = [",
            num(p.radius_m)
        );
        for w in &p.waypoints {
            let _ = writeln!(o, "  {{ t_s = {}, at_m = {} }},", num(w.t_s), arr(&w.at_m));
        }
        o.push_str("]\n");
    }
    for e in &s.operator {
        let _ = writeln!(o, "\n[[operator]]\nt_s = {}", num(e.t_s));
        match e.hand_m {
            Some(h) => {
                let _ = writeln!(o, "hand_m = {}", arr(&h));
            }
            None => o.push_str("release = true\n"),
        }
    }
    for g in &s.wind {
        let _ = writeln!(
            o,
            "\n[[wind]]\nstart_s = {}\nend_s = {}\nvelocity_mps = {}\nrise_s = {}",
            num(g.start_s),
            num(g.end_s),
            arr(&g.velocity_mps),
            num(g.rise_s)
        );
    }
    for f in &s.faults {
        let _ = writeln!(
            o,
            "\n[[faults]]\nt_s = {}\nkind = {}\ntarget = {}\nduration_s = {}",
            num(f.t_s),
            string(&f.kind),
            string(&f.target),
            num(f.duration_s)
        );
    }
    let _ = writeln!(o, "\n[checks]\nsuite = {}", string(&s.checks.suite));
    Ok(o)
}
