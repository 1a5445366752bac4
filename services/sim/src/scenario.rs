//! Flight scenarios: the world, the vehicle's start, the operator's script,
//! the wind and the injected faults, read from strict TOML files.
//!
//! The schema is documented in `scenarios/README.md`. Parsing is strict:
//! unknown keys, wrong types, missing required keys and out-of-range values
//! are all rejected with `file:line:column: message`, where the message names
//! the key and gives the allowed range or the expected keys. Values come
//! through [`toml::Spanned`] so that every range check can point at the line
//! of the offending value, also inside arrays of tables.
//!
//! The built-in scenarios (`scenarios/*.toml`) are embedded in the binary;
//! [`Scenario::load`] takes either a built-in name or a path.

use crate::hokuyo::{LaserFault, ScheduledLaserFault};
use crate::world::{
    Cylinder, Person, Wall, Waypoint, World, MAX_CYLINDER_RADIUS_M, MAX_PERSON_RADIUS_M,
    MIN_WALL_LENGTH_M,
};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::Range;
use toml::Spanned;

/// Longest scenario \[s\].
pub const MAX_DURATION_S: f64 = 600.0;
/// Radius of the haptic device's workspace (Novint Falcon) \[m\]: a hand
/// target must lie inside it.
pub const HAND_WORKSPACE_RADIUS_M: f64 = 0.045;
/// Largest accepted |coordinate| of anything in the world \[m\].
pub const MAX_COORD_M: f64 = 1000.0;
/// Highest vehicle start altitude accepted: `start_m[2]` in
/// \[−`MAX_ALTITUDE_M`, 0\] \[m\] (NED, z down, ground at 0).
pub const MAX_ALTITUDE_M: f64 = 100.0;
/// Largest accepted gust speed \[m/s\].
pub const MAX_WIND_MPS: f64 = 30.0;
/// Fastest accepted walking (or running) speed of a person \[m/s\].
pub const MAX_PERSON_SPEED_MPS: f64 = 10.0;
/// The vehicle must start at least this far (x-y) from every obstacle \[m\]:
/// r_u of Table 1, the radius of the vehicle itself.
pub const MIN_START_CLEARANCE_M: f64 = 0.5;

/// Values of `checks.suite`: which acceptance checks judge the flight.
pub const CHECK_SUITES: &[&str] = &[
    "wall",
    "hallway",
    "corner",
    "moving-person",
    "gust",
    "reverse",
    "none",
];

/// Process names a `kill` or `stop` fault can target.
pub const SERVICES: &[&str] = &[
    "haptic",
    "laser",
    "avoidance",
    "trajectory",
    "controller",
    "link",
];

/// One kind of injectable fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultKind {
    /// Value of `faults[].kind`.
    pub name: &'static str,
    /// Accepted values of `faults[].target`.
    pub targets: &'static [&'static str],
    /// Whether `duration_s` must be > 0 (a fault that lasts) or may be 0.
    pub needs_duration: bool,
    /// What the injector does.
    pub description: &'static str,
}

/// Every fault kind a scenario may inject.
pub const FAULT_KINDS: &[FaultKind] = &[
    FaultKind {
        name: "kill",
        targets: SERVICES,
        needs_duration: false,
        description:
            "SIGKILL the target process at t_s (the supervisor restarts it); duration_s unused",
    },
    FaultKind {
        name: "stop",
        targets: SERVICES,
        needs_duration: true,
        description: "SIGSTOP the target at t_s and SIGCONT it after duration_s (a hung service)",
    },
    FaultKind {
        name: "laser_checksum",
        targets: &["laser"],
        needs_duration: true,
        description: "the emulated Hokuyo sends SCIP frames with wrong checksums for duration_s",
    },
    FaultKind {
        name: "laser_silent",
        targets: &["laser"],
        needs_duration: true,
        description: "the emulated Hokuyo stops sending scans for duration_s",
    },
    FaultKind {
        name: "joystick_unplug",
        targets: &["joystick"],
        needs_duration: true,
        description: "the haptic device disappears for duration_s",
    },
    FaultKind {
        name: "link_loss",
        targets: &["link"],
        needs_duration: true,
        description: "the WiFi link between ground station and vehicle drops for duration_s",
    },
    FaultKind {
        name: "autopilot_silent",
        targets: &["autopilot"],
        needs_duration: true,
        description: "the autopilot stops sending its state (attitude, position) for duration_s",
    },
];

/// Names of the built-in scenarios, in the order of `scenarios/README.md`.
const BUILTIN_NAMES: &[&str] = &[
    "wall",
    "hallway",
    "corner",
    "moving-person",
    "gust",
    "reverse",
];

/// The built-in scenario files, embedded at compile time.
const BUILTINS: &[(&str, &str)] = &[
    ("wall", include_str!("../../../scenarios/wall.toml")),
    ("hallway", include_str!("../../../scenarios/hallway.toml")),
    ("corner", include_str!("../../../scenarios/corner.toml")),
    (
        "moving-person",
        include_str!("../../../scenarios/moving-person.toml"),
    ),
    ("gust", include_str!("../../../scenarios/gust.toml")),
    ("reverse", include_str!("../../../scenarios/reverse.toml")),
];

/// Where and how the vehicle starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VehicleStart {
    /// Start position, NED \[m\]; `z = −1.0` is 1 m above the ground. The
    /// vehicle starts hovering (at rest, level).
    pub start_m: [f64; 3],
    /// Start heading \[deg\], 0 = north, positive clockwise seen from above.
    pub yaw_deg: f64,
}

/// One step of the operator's script.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OperatorEvent {
    /// When the operator does it \[s\].
    pub t_s: f64,
    /// From `t_s` on, the hand (a stiff spring) pulls the end effector to
    /// this target in the joystick frame \[m\] (world-aligned through K_m).
    /// `None` together with `release`.
    pub hand_m: Option<[f64; 3]>,
    /// The operator lets go of the joystick at `t_s`.
    pub release: bool,
}

/// A wind gust: the air velocity rises smoothly from zero to
/// `velocity_mps` over `rise_s` after `start_s`, holds, and falls back to
/// zero over the last `rise_s` before `end_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gust {
    /// Start of the rise \[s\].
    pub start_s: f64,
    /// End of the fall: the gust is zero again from here \[s\].
    pub end_s: f64,
    /// Full air velocity ẋ_w, NED \[m/s\].
    pub velocity_mps: [f64; 3],
    /// Duration of the rise and of the fall \[s\] (raised-cosine shape).
    pub rise_s: f64,
}

impl Gust {
    /// Envelope in \[0, 1\] at `t_s` of this gust's share of the wind ẋ_w
    /// of Eq. (2): 0 outside (`start_s`, `end_s`), a raised cosine
    /// `½(1 − cos πu)` over the rise and the fall, 1 between. 0 for a NaN
    /// `t_s`.
    pub fn envelope(&self, t_s: f64) -> f64 {
        if !(t_s > self.start_s && t_s < self.end_s) {
            return 0.0;
        }
        if self.rise_s.is_nan() || self.rise_s <= 0.0 {
            return 1.0;
        }
        let u = ((t_s - self.start_s) / self.rise_s)
            .min((self.end_s - t_s) / self.rise_s)
            .min(1.0);
        0.5 * (1.0 - (std::f64::consts::PI * u).cos())
    }
}

/// A fault injected during the flight (see [`FAULT_KINDS`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fault {
    /// When it starts \[s\].
    pub t_s: f64,
    /// One of [`FAULT_KINDS`]' names.
    pub kind: String,
    /// What it hits; allowed values depend on `kind`.
    pub target: String,
    /// How long it lasts \[s\] (0 for instantaneous kinds).
    pub duration_s: f64,
    /// Where the fault stands in its file, `file:line:col` of its `kind`,
    /// for a flight mode that cannot inject it to refuse it there.
    pub at: String,
}

impl Fault {
    /// The error a flight mode gives for a fault it cannot inject.
    pub fn refuse(&self, why: &str) -> ScenarioError {
        ScenarioError {
            origin: self.at.clone(),
            line: None,
            column: None,
            message: format!("fault `{}` on `{}`: {why}", self.kind, self.target),
        }
    }
}

/// Which acceptance checks judge the flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Checks {
    /// One of [`CHECK_SUITES`].
    pub suite: String,
}

/// A validated flight scenario.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// Short name, `[a-z0-9_-]`, 1–64 characters.
    pub name: String,
    /// Free text: what the scenario reproduces.
    pub description: String,
    /// Flight duration \[s\], in (0, 600].
    pub duration_s: f64,
    /// Seed of every random source of the flight (laser noise, …).
    pub seed: u64,
    /// Start of the vehicle.
    pub vehicle: VehicleStart,
    /// Obstacles.
    pub world: World,
    /// The operator's script, strictly increasing in time.
    pub operator: Vec<OperatorEvent>,
    /// Wind gusts; the wind is their sum.
    pub wind: Vec<Gust>,
    /// Injected faults.
    pub faults: Vec<Fault>,
    /// Faults injected into the emulated Hokuyo's serial link when the
    /// laser is on a pseudo-terminal (`[[laser_faults]]`: `at_s` \[s\] of
    /// the flight, `kind` = bad_checksum | truncated_line | garbage_burst |
    /// stall | unplug, with `scans` \[1\], `bytes` \[bytes\] or
    /// `duration_s` \[s\]), in time order.
    pub laser_faults: Vec<ScheduledLaserFault>,
    /// Acceptance checks.
    pub checks: Checks,
}

/// Why a scenario was rejected: `origin:line:column: message`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioError {
    origin: String,
    line: Option<usize>,
    column: Option<usize>,
    message: String,
}

impl ScenarioError {
    fn new(origin: &str, pos: Option<(usize, usize)>, message: String) -> Self {
        Self {
            origin: origin.to_string(),
            line: pos.map(|p| p.0),
            column: pos.map(|p| p.1),
            message,
        }
    }

    /// The file (or built-in name) the error is in.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// 1-based line of the offending key or value, if known.
    pub fn line(&self) -> Option<usize> {
        self.line
    }

    /// 1-based column (in characters), if known.
    pub fn column(&self) -> Option<usize> {
        self.column
    }

    /// The reason, with the key and the allowed range or expected keys.
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.line, self.column) {
            (Some(l), Some(c)) => write!(f, "{}:{}:{}: {}", self.origin, l, c, self.message),
            (Some(l), None) => write!(f, "{}:{}: {}", self.origin, l, self.message),
            _ => write!(f, "{}: {}", self.origin, self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

// ---------------------------------------------------------------------------
// The raw (as-written) schema. Every value that gets a range check is
// `Spanned`, so the check can name its line.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    duration_s: Spanned<f64>,
    #[serde(default)]
    seed: u64,
    vehicle: RawVehicle,
    #[serde(default)]
    world: RawWorld,
    #[serde(default)]
    operator: Vec<RawOperatorEvent>,
    #[serde(default)]
    wind: Vec<RawGust>,
    #[serde(default)]
    faults: Vec<RawFault>,
    #[serde(default)]
    laser_faults: Vec<Spanned<ScheduledLaserFault>>,
    checks: RawChecks,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    start_m: Spanned<[f64; 3]>,
    yaw_deg: Spanned<f64>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawWorld {
    #[serde(default)]
    walls: Vec<RawWall>,
    #[serde(default)]
    cylinders: Vec<RawCylinder>,
    #[serde(default)]
    people: Vec<RawPerson>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWall {
    a_m: Spanned<[f64; 2]>,
    b_m: Spanned<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCylinder {
    center_m: Spanned<[f64; 2]>,
    radius_m: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPerson {
    radius_m: Spanned<f64>,
    waypoints: Spanned<Vec<RawWaypoint>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWaypoint {
    t_s: Spanned<f64>,
    at_m: Spanned<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOperatorEvent {
    t_s: Spanned<f64>,
    hand_m: Option<Spanned<[f64; 3]>>,
    release: Option<Spanned<bool>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGust {
    start_s: Spanned<f64>,
    end_s: Spanned<f64>,
    velocity_mps: Spanned<[f64; 3]>,
    rise_s: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    t_s: Spanned<f64>,
    kind: Spanned<String>,
    target: Spanned<String>,
    duration_s: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChecks {
    suite: Spanned<String>,
}

// ---------------------------------------------------------------------------
// Validation helpers.

/// A real interval with open or closed ends, printed as `(0, 600]`.
#[derive(Clone, Copy)]
struct Interval {
    lo: f64,
    lo_open: bool,
    hi: f64,
    hi_open: bool,
}

impl Interval {
    const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: false,
            hi,
            hi_open: false,
        }
    }
    const fn open_closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: true,
            hi,
            hi_open: false,
        }
    }
    fn contains(&self, v: f64) -> bool {
        let lo_ok = if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        };
        let hi_ok = if self.hi_open {
            v < self.hi
        } else {
            v <= self.hi
        };
        lo_ok && hi_ok
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{}, {}{}",
            if self.lo_open { '(' } else { '[' },
            self.lo,
            self.hi,
            if self.hi_open { ')' } else { ']' }
        )
    }
}

fn fmt_arr(a: &[f64]) -> String {
    let parts: Vec<String> = a.iter().map(|v| v.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

fn quoted_list(items: &[&str]) -> String {
    let parts: Vec<String> = items.iter().map(|s| format!("`{s}`")).collect();
    parts.join(", ")
}

/// 1-based (line, column in characters) of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut off = offset.min(text.len());
    while !text.is_char_boundary(off) {
        off -= 1;
    }
    let before = &text[..off];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let col = text[line_start..off].chars().count() + 1;
    (line, col)
}

/// The key written just before a value at `offset` on the same line
/// (`key = value`), if there is one.
fn key_before(text: &str, offset: usize) -> Option<&str> {
    let mut off = offset.min(text.len());
    while !text.is_char_boundary(off) {
        off -= 1;
    }
    let line_start = text[..off].rfind('\n').map_or(0, |i| i + 1);
    let head = &text[line_start..off];
    let eq = head.rfind('=')?;
    let key = head[..eq]
        .trim_end()
        .rsplit(|c: char| c.is_whitespace() || c == '{' || c == ',')
        .next()?;
    let ok = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.');
    ok.then_some(key)
}

/// Turns a toml/serde message into this schema's wording.
fn humanize(msg: &str, key: Option<&str>) -> String {
    let one_line = msg.trim().replace('\n', "; ");
    if let Some(rest) = one_line.strip_prefix("unknown field") {
        return format!(
            "unknown key{}",
            rest.replacen(", expected", "; expected", 1)
        );
    }
    if let Some(rest) = one_line.strip_prefix("missing field") {
        return format!("missing required key{rest}");
    }
    let body = match one_line.strip_prefix("invalid type:") {
        Some(rest) => format!("wrong type:{rest}"),
        None => one_line,
    };
    match key {
        Some(k) => format!("`{k}`: {body}"),
        None => body,
    }
}

/// Validation context: the text (for positions) and its origin.
struct Ctx<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Ctx<'_> {
    fn err(&self, span: Range<usize>, message: String) -> ScenarioError {
        ScenarioError::new(self.origin, Some(line_col(self.text, span.start)), message)
    }

    fn num(
        &self,
        key: &str,
        v: &Spanned<f64>,
        range: Interval,
        unit: &str,
    ) -> Result<f64, ScenarioError> {
        let x = *v.get_ref();
        if x.is_finite() && range.contains(x) {
            Ok(x)
        } else {
            Err(self.err(v.span(), format!("{key} = {x}: must be in {range} {unit}")))
        }
    }

    fn point<const N: usize>(
        &self,
        key: &str,
        v: &Spanned<[f64; N]>,
    ) -> Result<[f64; N], ScenarioError> {
        let a = *v.get_ref();
        if a.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORD_M) {
            Ok(a)
        } else {
            Err(self.err(
                v.span(),
                format!(
                    "{key} = {}: every component must be finite and in [-{MAX_COORD_M}, {MAX_COORD_M}] m",
                    fmt_arr(&a)
                ),
            ))
        }
    }
}

impl Scenario {
    /// Parses and validates a scenario written in TOML. `origin` names the
    /// text in errors (a file path or `scenarios/<name>.toml`).
    ///
    /// Every error reads `origin:line:column: message`: unknown keys list the
    /// expected keys, wrong types say what was found and expected, missing
    /// keys are named, and out-of-range values give the key, the value and
    /// the allowed range with its unit.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| {
            let span = e.span();
            let pos = span.as_ref().map(|s| line_col(text, s.start));
            let key = span.as_ref().and_then(|s| key_before(text, s.start));
            ScenarioError::new(origin, pos, humanize(e.message(), key))
        })?;
        Ctx { text, origin }.build(raw)
    }

    /// Loads a built-in scenario by name (see [`Scenario::builtin_names`]) or
    /// a scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some(text) = Self::builtin_text(name_or_path) {
            return Self::from_toml_str(text, &format!("scenarios/{name_or_path}.toml"));
        }
        match std::fs::read_to_string(name_or_path) {
            Ok(text) => Self::from_toml_str(&text, name_or_path),
            Err(e) => Err(ScenarioError::new(
                name_or_path,
                None,
                format!(
                    "not a built-in scenario ({}) and cannot be read as a file: {e}",
                    BUILTIN_NAMES.join(", ")
                ),
            )),
        }
    }

    /// Names of the built-in scenarios.
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// The TOML text of a built-in scenario.
    pub fn builtin_text(name: &str) -> Option<&'static str> {
        BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
    }

    /// The scripted hand target at `t_s` \[s\], joystick frame \[m\]: the
    /// `hand_m` of the latest operator event at or before `t_s`, toward which
    /// the operator's hand force F_h of Eq. (1) pulls the end effector q_m.
    /// `None` before the first event, after a release (until the next
    /// `hand_m`), and for a NaN `t_s`. Allocation-free.
    pub fn hand_target_at(&self, t_s: f64) -> Option<[f64; 3]> {
        if t_s.is_nan() {
            return None;
        }
        let i = self.operator.partition_point(|e| e.t_s <= t_s);
        let e = self.operator.get(i.checked_sub(1)?)?;
        if e.release {
            None
        } else {
            e.hand_m
        }
    }

    /// Wind (air) velocity ẋ_w of Eq. (2) at `t_s`, NED \[m/s\]: the sum of
    /// the gusts, each `velocity_mps ·` [`Gust::envelope`]. Zero for a
    /// non-finite `t_s`. Allocation-free.
    pub fn wind_at(&self, t_s: f64) -> [f64; 3] {
        let mut w = [0.0; 3];
        if !t_s.is_finite() {
            return w;
        }
        for g in &self.wind {
            let e = g.envelope(t_s);
            for (wi, vi) in w.iter_mut().zip(g.velocity_mps) {
                *wi += e * vi;
            }
        }
        w
    }
}

impl Ctx<'_> {
    fn build(&self, raw: RawScenario) -> Result<Scenario, ScenarioError> {
        let name = raw.name.get_ref();
        let name_ok = !name.is_empty()
            && name.len() <= 64
            && name
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' || c == '_');
        if !name_ok {
            return Err(self.err(
                raw.name.span(),
                format!("name = {name:?}: must be 1-64 characters of [a-z0-9_-]"),
            ));
        }
        let duration_s = self.num(
            "duration_s",
            &raw.duration_s,
            Interval::open_closed(0.0, MAX_DURATION_S),
            "s",
        )?;
        let in_flight = Interval::closed(0.0, duration_s);

        let start_m = self.point("vehicle.start_m", &raw.vehicle.start_m)?;
        if !(-MAX_ALTITUDE_M..=0.0).contains(&start_m[2]) {
            return Err(self.err(
                raw.vehicle.start_m.span(),
                format!(
                    "vehicle.start_m = {}: z must be in [-{MAX_ALTITUDE_M}, 0] m (NED, z down; ground at z = 0, 1 m altitude is z = -1)",
                    fmt_arr(&start_m)
                ),
            ));
        }
        let yaw_deg = self.num(
            "vehicle.yaw_deg",
            &raw.vehicle.yaw_deg,
            Interval::closed(-180.0, 180.0),
            "deg",
        )?;

        let world = self.world(&raw.world)?;
        let clearance = world.clearance_m([start_m[0], start_m[1]], 0.0);
        if clearance.is_nan() || clearance < MIN_START_CLEARANCE_M {
            return Err(self.err(
                raw.vehicle.start_m.span(),
                format!(
                    "vehicle.start_m = {}: clearance to the nearest obstacle at t = 0 is {clearance:.3} m; must be >= {MIN_START_CLEARANCE_M} m (r_u, the vehicle's radius)",
                    fmt_arr(&start_m)
                ),
            ));
        }

        let operator = self.operator(&raw.operator, in_flight)?;
        let wind = self.wind(&raw.wind)?;
        let faults = self.faults(&raw.faults, in_flight)?;
        let laser_faults = self.laser_faults(&raw.laser_faults, in_flight)?;

        let suite = raw.checks.suite.get_ref();
        if !CHECK_SUITES.contains(&suite.as_str()) {
            return Err(self.err(
                raw.checks.suite.span(),
                format!(
                    "checks.suite = {suite:?}: unknown check suite; expected one of {}",
                    quoted_list(CHECK_SUITES)
                ),
            ));
        }

        Ok(Scenario {
            name: name.clone(),
            description: raw.description,
            duration_s,
            seed: raw.seed,
            vehicle: VehicleStart { start_m, yaw_deg },
            world,
            operator,
            wind,
            faults,
            laser_faults,
            checks: Checks {
                suite: suite.clone(),
            },
        })
    }

    fn world(&self, raw: &RawWorld) -> Result<World, ScenarioError> {
        let mut world = World::default();
        for (i, w) in raw.walls.iter().enumerate() {
            let a_m = self.point(&format!("world.walls[{i}].a_m"), &w.a_m)?;
            let b_m = self.point(&format!("world.walls[{i}].b_m"), &w.b_m)?;
            let len = (b_m[0] - a_m[0]).hypot(b_m[1] - a_m[1]);
            if len < MIN_WALL_LENGTH_M {
                return Err(self.err(
                    w.b_m.span(),
                    format!(
                        "world.walls[{i}].b_m = {}: the wall is {len} m long; must be >= {MIN_WALL_LENGTH_M} m",
                        fmt_arr(&b_m)
                    ),
                ));
            }
            world.walls.push(Wall { a_m, b_m });
        }
        for (i, c) in raw.cylinders.iter().enumerate() {
            let center_m = self.point(&format!("world.cylinders[{i}].center_m"), &c.center_m)?;
            let radius_m = self.num(
                &format!("world.cylinders[{i}].radius_m"),
                &c.radius_m,
                Interval::open_closed(0.0, MAX_CYLINDER_RADIUS_M),
                "m",
            )?;
            world.cylinders.push(Cylinder { center_m, radius_m });
        }
        for (i, p) in raw.people.iter().enumerate() {
            let radius_m = self.num(
                &format!("world.people[{i}].radius_m"),
                &p.radius_m,
                Interval::open_closed(0.0, MAX_PERSON_RADIUS_M),
                "m",
            )?;
            let raw_wps = p.waypoints.get_ref();
            if raw_wps.is_empty() {
                return Err(self.err(
                    p.waypoints.span(),
                    format!("world.people[{i}].waypoints: at least one waypoint is required"),
                ));
            }
            let mut waypoints: Vec<Waypoint> = Vec::with_capacity(raw_wps.len());
            for (j, w) in raw_wps.iter().enumerate() {
                let key = format!("world.people[{i}].waypoints[{j}]");
                let t_s = self.num(
                    &format!("{key}.t_s"),
                    &w.t_s,
                    Interval::closed(0.0, MAX_DURATION_S),
                    "s",
                )?;
                let at_m = self.point(&format!("{key}.at_m"), &w.at_m)?;
                if let Some(prev) = waypoints.last() {
                    if t_s <= prev.t_s {
                        return Err(self.err(
                            w.t_s.span(),
                            format!(
                                "{key}.t_s = {t_s}: waypoints must be in strictly increasing time; must be > {} s (the previous waypoint)",
                                prev.t_s
                            ),
                        ));
                    }
                    let speed =
                        (at_m[0] - prev.at_m[0]).hypot(at_m[1] - prev.at_m[1]) / (t_s - prev.t_s);
                    if speed > MAX_PERSON_SPEED_MPS {
                        return Err(self.err(
                            w.at_m.span(),
                            format!(
                                "{key}.at_m = {}: reaching it needs {speed:.2} m/s; a person's speed must be <= {MAX_PERSON_SPEED_MPS} m/s",
                                fmt_arr(&at_m)
                            ),
                        ));
                    }
                }
                waypoints.push(Waypoint { t_s, at_m });
            }
            world.people.push(Person {
                radius_m,
                waypoints,
            });
        }
        Ok(world)
    }

    fn operator(
        &self,
        raw: &[RawOperatorEvent],
        in_flight: Interval,
    ) -> Result<Vec<OperatorEvent>, ScenarioError> {
        let mut out: Vec<OperatorEvent> = Vec::with_capacity(raw.len());
        for (i, e) in raw.iter().enumerate() {
            let key = format!("operator[{i}]");
            let t_s = self.num(
                &format!("{key}.t_s"),
                &e.t_s,
                in_flight,
                "s (within duration_s)",
            )?;
            if let Some(prev) = out.last() {
                if t_s <= prev.t_s {
                    return Err(self.err(
                        e.t_s.span(),
                        format!(
                            "{key}.t_s = {t_s}: operator events must be sorted by strictly increasing time; must be > {} s (operator[{}])",
                            prev.t_s,
                            i - 1
                        ),
                    ));
                }
            }
            let release = e.release.as_ref().is_some_and(|r| *r.get_ref());
            let hand_m = match &e.hand_m {
                Some(h) => {
                    let v = *h.get_ref();
                    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    if n.is_nan() || n > HAND_WORKSPACE_RADIUS_M {
                        return Err(self.err(
                            h.span(),
                            format!(
                                "{key}.hand_m = {}: |hand_m| = {n} m must be in [0, {HAND_WORKSPACE_RADIUS_M}] m (the device's workspace)",
                                fmt_arr(&v)
                            ),
                        ));
                    }
                    Some(v)
                }
                None => None,
            };
            if hand_m.is_some() == release {
                let span = e
                    .release
                    .as_ref()
                    .map(|r| r.span())
                    .unwrap_or_else(|| e.t_s.span());
                return Err(self.err(
                    span,
                    format!("{key}: an operator event needs exactly one of `hand_m = [x, y, z]` or `release = true`"),
                ));
            }
            out.push(OperatorEvent {
                t_s,
                hand_m,
                release,
            });
        }
        Ok(out)
    }

    fn wind(&self, raw: &[RawGust]) -> Result<Vec<Gust>, ScenarioError> {
        let mut out = Vec::with_capacity(raw.len());
        for (i, g) in raw.iter().enumerate() {
            let key = format!("wind[{i}]");
            let start_s = self.num(
                &format!("{key}.start_s"),
                &g.start_s,
                Interval::closed(0.0, MAX_DURATION_S),
                "s",
            )?;
            let end_s = self.num(
                &format!("{key}.end_s"),
                &g.end_s,
                Interval::open_closed(start_s, MAX_DURATION_S),
                "s (after start_s)",
            )?;
            let rise_s = self.num(
                &format!("{key}.rise_s"),
                &g.rise_s,
                Interval::closed(0.0, 0.5 * (end_s - start_s)),
                "s (at most half of end_s - start_s)",
            )?;
            let v = *g.velocity_mps.get_ref();
            let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if speed.is_nan() || speed > MAX_WIND_MPS {
                return Err(self.err(
                    g.velocity_mps.span(),
                    format!(
                        "{key}.velocity_mps = {}: |velocity_mps| = {speed} m/s must be in [0, {MAX_WIND_MPS}] m/s",
                        fmt_arr(&v)
                    ),
                ));
            }
            out.push(Gust {
                start_s,
                end_s,
                velocity_mps: v,
                rise_s,
            });
        }
        Ok(out)
    }

    fn laser_faults(
        &self,
        raw: &[Spanned<ScheduledLaserFault>],
        in_flight: Interval,
    ) -> Result<Vec<ScheduledLaserFault>, ScenarioError> {
        let mut out: Vec<ScheduledLaserFault> = Vec::with_capacity(raw.len());
        for (i, f) in raw.iter().enumerate() {
            let key = format!("laser_faults[{i}]");
            let v = *f.get_ref();
            let bad = |m: String| Err(self.err(f.span(), format!("{key}.{m}")));
            if !(v.at_s.is_finite() && in_flight.contains(v.at_s)) {
                return bad(format!(
                    "at_s = {}: must be within the flight, [0, {}] s",
                    v.at_s, in_flight.hi
                ));
            }
            if let Some(p) = out.last() {
                if v.at_s < p.at_s {
                    return bad(format!(
                        "at_s = {}: laser faults must be in time order (previous at {} s)",
                        v.at_s, p.at_s
                    ));
                }
            }
            match v.fault {
                LaserFault::BadChecksum { scans } | LaserFault::TruncatedLine { scans }
                    if !(1..=1000).contains(&scans) =>
                {
                    return bad(format!("scans = {scans}: must be in [1, 1000] scans"));
                }
                LaserFault::GarbageBurst { bytes } if !(1..=65_536).contains(&bytes) => {
                    return bad(format!("bytes = {bytes}: must be in [1, 65536] bytes"));
                }
                LaserFault::Stall { duration_s } | LaserFault::Unplug { duration_s }
                    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 60.0) =>
                {
                    return bad(format!("duration_s = {duration_s}: must be in (0, 60] s"));
                }
                _ => {}
            }
            out.push(v);
        }
        Ok(out)
    }

    fn faults(&self, raw: &[RawFault], in_flight: Interval) -> Result<Vec<Fault>, ScenarioError> {
        let mut out = Vec::with_capacity(raw.len());
        for (i, f) in raw.iter().enumerate() {
            let key = format!("faults[{i}]");
            let t_s = self.num(
                &format!("{key}.t_s"),
                &f.t_s,
                in_flight,
                "s (within duration_s)",
            )?;
            let kind_name = f.kind.get_ref();
            let Some(kind) = FAULT_KINDS.iter().find(|k| k.name == kind_name) else {
                let names: Vec<&str> = FAULT_KINDS.iter().map(|k| k.name).collect();
                return Err(self.err(
                    f.kind.span(),
                    format!(
                        "{key}.kind = {kind_name:?}: unknown fault kind; expected one of {}",
                        quoted_list(&names)
                    ),
                ));
            };
            let target = f.target.get_ref();
            if !kind.targets.contains(&target.as_str()) {
                return Err(self.err(
                    f.target.span(),
                    format!(
                        "{key}.target = {target:?}: not a target of `{}`; expected one of {}",
                        kind.name,
                        quoted_list(kind.targets)
                    ),
                ));
            }
            let duration_s = match &f.duration_s {
                Some(d) => {
                    let range = if kind.needs_duration {
                        Interval::open_closed(0.0, MAX_DURATION_S)
                    } else {
                        Interval::closed(0.0, MAX_DURATION_S)
                    };
                    self.num(&format!("{key}.duration_s"), d, range, "s")?
                }
                None if kind.needs_duration => {
                    return Err(self.err(
                        f.t_s.span(),
                        format!(
                            "{key}: missing required key `duration_s` for kind `{}`; must be in (0, {MAX_DURATION_S}] s",
                            kind.name
                        ),
                    ));
                }
                None => 0.0,
            };
            let (line, col) = line_col(self.text, f.kind.span().start);
            out.push(Fault {
                t_s,
                kind: kind_name.clone(),
                target: target.clone(),
                duration_s,
                at: format!("{}:{line}:{col}", self.origin),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A valid scenario whose line numbers the error tests rely on.
    const BASE: &str = r#"name = "t"
duration_s = 10.0
seed = 1

[vehicle]
start_m = [-3.0, 0.0, -1.0]
yaw_deg = 0.0

[[world.walls]]
a_m = [1.0, -10.0]
b_m = [1.0, 10.0]

[[operator]]
t_s = 0.0
hand_m = [0.0, 0.0, 0.0]

[[operator]]
t_s = 2.0
hand_m = [0.026, 0.0, 0.0]

[[operator]]
t_s = 8.0
release = true

[checks]
suite = "wall"
"#;

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(text, "t.toml")
    }

    fn with(line_no: usize, new_line: &str) -> String {
        BASE.lines()
            .enumerate()
            .map(|(i, l)| if i + 1 == line_no { new_line } else { l })
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn fail(text: &str) -> ScenarioError {
        match parse(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e,
        }
    }

    #[test]
    fn base_parses() {
        let s = parse(BASE).unwrap();
        assert_eq!(s.name, "t");
        assert_eq!(s.operator.len(), 3);
        assert_eq!(s.world.walls.len(), 1);
        assert_eq!(s.description, "");
    }

    #[test]
    fn every_builtin_parses_and_validates() {
        assert_eq!(Scenario::builtin_names().len(), BUILTINS.len());
        for &name in Scenario::builtin_names() {
            let s = Scenario::load(name).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(s.name, name);
            assert_eq!(s.checks.suite, name, "suite of {name}");
            assert!(!s.description.is_empty(), "{name} has no description");
            assert!(
                (s.vehicle.start_m[2] + 1.0).abs() < 1e-12,
                "{name} not at 1 m"
            );
            assert!(s.world.validate().is_ok(), "{name}");
            // The operator script ends inside the flight.
            assert!(s.operator.iter().all(|e| e.t_s <= s.duration_s));
        }
        let e = Scenario::load("no-such-scenario").unwrap_err();
        assert!(e
            .to_string()
            .starts_with("no-such-scenario: not a built-in scenario (wall, hallway"));
        assert_eq!(e.line(), None);
    }

    #[test]
    fn laser_faults_parse_and_bad_ones_name_their_line() {
        let text = format!(
            "{BASE}\n[[laser_faults]]\nat_s = 1.0\nkind = \"bad_checksum\"\n\n[[laser_faults]]\nat_s = 2.5\nkind = \"unplug\"\nduration_s = 0.5\n"
        );
        let s = parse(&text).expect("parses");
        assert_eq!(
            s.laser_faults,
            vec![
                ScheduledLaserFault {
                    at_s: 1.0,
                    fault: LaserFault::BadChecksum { scans: 1 }
                },
                ScheduledLaserFault {
                    at_s: 2.5,
                    fault: LaserFault::Unplug { duration_s: 0.5 }
                },
            ]
        );
        assert!(parse(BASE).unwrap().laser_faults.is_empty());
        let bad =
            format!("{BASE}\n[[laser_faults]]\nat_s = 20.0\nkind = \"stall\"\nduration_s = 0.2\n");
        let e = parse(&bad).unwrap_err();
        assert!(e.to_string().contains("laser_faults[0].at_s = 20"), "{e}");
        assert!(e.line().is_some(), "{e}");
        let bad =
            format!("{BASE}\n[[laser_faults]]\nat_s = 1.0\nkind = \"stall\"\nduration_s = -1.0\n");
        let e = parse(&bad).unwrap_err();
        assert!(
            e.to_string().contains("laser_faults[0].duration_s = -1"),
            "{e}"
        );
        let bad = format!("{BASE}\n[[laser_faults]]\nat_s = 1.0\nkind = \"smoke\"\n");
        assert!(parse(&bad).is_err());
    }

    #[test]
    fn builtin_wall_is_fig7() {
        let s = Scenario::load("wall").unwrap();
        // 4 m from the wall at x = 1.
        assert!((s.world.clearance_m([-3.0, 0.0], 0.0) - 4.0).abs() < 1e-12);
        assert_eq!(s.hand_target_at(0.2), Some([0.0, 0.0, 0.0]));
        // The push towards +x: nominal drift K_v (|q| − r_*) of "about
        // 0.5 m/s" (the hand spring settles ~1 mm short of its target).
        let h = s.hand_target_at(5.0).unwrap();
        let drift_mps = 100.0 * (h[0] - 0.02);
        // (the handle settles ~1 mm short of its target: ~0.1 m/s less in flight)
        assert!((0.5..=0.75).contains(&drift_mps), "{drift_mps}");
        assert_eq!((h[1], h[2]), (0.0, 0.0));
        assert_eq!(s.hand_target_at(8.0), None);
        assert_eq!(
            s.operator.iter().find(|e| e.release).map(|e| e.t_s),
            Some(8.0)
        );
        assert!(s.duration_s >= 13.0 && s.duration_s <= 15.0);
    }

    #[test]
    fn builtin_hallway_geometry() {
        let s = Scenario::load("hallway").unwrap();
        // On the hallway's axis the walls are 0.75 m away (1.5 m wide).
        assert!((s.world.clearance_m([4.0, 0.0], 0.0) - 0.75).abs() < 1e-12);
        // The hallway is at least 8 m long: a ray along its axis from its
        // entry leaves through the open end.
        assert_eq!(
            s.world
                .raycast([0.0, 0.0, -1.0], [1.0, 0.0, 0.0], 0.0, 30.0),
            None
        );
        let wall_len = s
            .world
            .walls
            .iter()
            .filter(|w| (w.a_m[1] - w.b_m[1]).abs() < 1e-12)
            .map(|w| (w.b_m[0] - w.a_m[0]).abs())
            .fold(0.0, f64::max);
        assert!(wall_len >= 8.0);
        // Misaligned start: straight ahead (north) is the wall beside the
        // opening, 3 m away.
        let r = s
            .world
            .raycast(s.vehicle.start_m, [1.0, 0.0, 0.0], 0.0, 30.0)
            .unwrap();
        assert!((r - 3.0).abs() < 1e-12);
        // Full-speed push along the axis: at least 2 cm beyond the sphere
        // (≥ 2 m/s = v_max), inside the device's workspace.
        let h = s.hand_target_at(10.0).unwrap();
        assert!(100.0 * (h[0] - 0.02) >= 2.0 && h[0] <= HAND_WORKSPACE_RADIUS_M);
        assert_eq!((h[1], h[2]), (0.0, 0.0));
    }

    #[test]
    fn builtin_gust_wind_profile() {
        let s = Scenario::load("gust").unwrap();
        assert!((s.world.clearance_m([0.0, 0.0], 0.0) - 1.6).abs() < 1e-12);
        assert_eq!(s.wind_at(1.9), [0.0, 0.0, 0.0]);
        assert_eq!(s.wind_at(2.0), [0.0, 0.0, 0.0]);
        // Half-way up the raised cosine.
        assert!((s.wind_at(2.25)[1] - 1.5).abs() < 1e-12);
        // Held at 3 m/s for 2 s.
        for t in [2.5, 3.0, 4.0, 4.5] {
            assert!((s.wind_at(t)[1] - 3.0).abs() < 1e-12, "t = {t}");
        }
        assert!((s.wind_at(4.75)[1] - 1.5).abs() < 1e-12);
        assert_eq!(s.wind_at(5.0), [0.0, 0.0, 0.0]);
        assert_eq!(s.wind_at(f64::NAN), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn builtin_moving_person_walks_through_the_vehicle() {
        let s = Scenario::load("moving-person").unwrap();
        let p = &s.world.people[0];
        assert_eq!(p.radius_m, 0.3);
        let v = p.velocity_at(5.0);
        assert!((v[0].hypot(v[1]) - 1.2).abs() < 1e-12);
        // 6 m ahead at the start, over the vehicle's position at t = 6 s.
        assert!((s.world.clearance_m([0.0, 0.0], 0.0) - (6.0f64.hypot(0.25) - 0.3)).abs() < 1e-12);
        assert!(s.world.clearance_m([0.0, 0.0], 6.0) < 0.0);
    }

    #[test]
    fn builtin_reverse_and_corner() {
        let s = Scenario::load("reverse").unwrap();
        let h = s.hand_target_at(5.0).unwrap();
        // Behind the vehicle (yaw 0): outside the 270° field of view.
        let bearing = h[1].atan2(h[0]).to_degrees().abs();
        assert!(bearing > 135.0, "bearing {bearing}");
        let s = Scenario::load("corner").unwrap();
        let h = s.hand_target_at(5.0).unwrap();
        assert!((h[0] - h[1]).abs() < 1e-12, "diagonal push");
        assert!((s.world.clearance_m([-1.0, -1.0], 0.0) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn error_unknown_key() {
        let e = fail(&with(2, "durtion_s = 10.0"));
        assert_eq!((e.line(), e.column()), (Some(2), Some(1)), "{e}");
        assert!(e.to_string().starts_with("t.toml:2:1: unknown key `durtion_s`; expected one of `name`, `description`, `duration_s`"), "{e}");
        // Nested: an unknown key in [vehicle] lists that table's keys.
        let e = fail(&with(7, "yaw = 0.0"));
        assert_eq!(e.line(), Some(7), "{e}");
        assert!(
            e.message()
                .contains("unknown key `yaw`; expected `start_m` or `yaw_deg`"),
            "{e}"
        );
        // Inside the third [[operator]].
        let e = fail(&with(23, "relase = true"));
        assert_eq!(e.line(), Some(23), "{e}");
        assert!(e.message().contains("unknown key `relase`"), "{e}");
    }

    #[test]
    fn error_wrong_type() {
        let e = fail(&with(3, "seed = \"one\""));
        assert_eq!((e.line(), e.column()), (Some(3), Some(8)), "{e}");
        assert!(
            e.message()
                .starts_with("`seed`: wrong type: string \"one\", expected u64"),
            "{e}"
        );
        let e = fail(&with(19, "hand_m = [0.026, 0.0, \"up\"]"));
        assert_eq!(e.line(), Some(19), "{e}");
        assert!(e.message().contains("`hand_m`: wrong type"), "{e}");
        let e = fail(&with(6, "start_m = [-3.0, 0.0]"));
        assert_eq!(e.line(), Some(6), "{e}");
        assert!(e.message().contains("expected an array of length 3"), "{e}");
    }

    #[test]
    fn error_out_of_range() {
        let e = fail(&with(2, "duration_s = -1"));
        assert_eq!(
            e.to_string(),
            "t.toml:2:14: duration_s = -1: must be in (0, 600] s"
        );
        let e = fail(&with(19, "hand_m = [0.05, 0.0, 0.0]"));
        assert_eq!(e.line(), Some(19), "{e}");
        assert!(
            e.message().contains("operator[1].hand_m") && e.message().contains("[0, 0.045] m"),
            "{e}"
        );
        let e = fail(&with(22, "t_s = 12.0"));
        assert_eq!(e.line(), Some(22), "{e}");
        assert!(
            e.message()
                .contains("operator[2].t_s = 12: must be in [0, 10] s"),
            "{e}"
        );
        let e = fail(&with(7, "yaw_deg = nan"));
        assert_eq!(e.line(), Some(7), "{e}");
        assert!(
            e.message()
                .contains("vehicle.yaw_deg = NaN: must be in [-180, 180] deg"),
            "{e}"
        );
        // Starting inside the wall's clearance r_u.
        let e = fail(&with(6, "start_m = [0.8, 0.0, -1.0]"));
        assert_eq!(e.line(), Some(6), "{e}");
        assert!(e.message().contains("must be >= 0.5 m"), "{e}");
        // Underground.
        let e = fail(&with(6, "start_m = [-3.0, 0.0, 1.0]"));
        assert!(e.message().contains("z must be in [-100, 0] m"), "{e}");
    }

    #[test]
    fn error_missing_required_key() {
        // yaw_deg missing: reported at the [vehicle] header.
        let e = fail(&with(7, ""));
        assert_eq!(e.line(), Some(5), "{e}");
        assert!(
            e.message().contains("missing required key `yaw_deg`"),
            "{e}"
        );
        // [checks] missing: top level, line 1.
        let text = BASE.replace("[checks]\nsuite = \"wall\"\n", "");
        let e = fail(&text);
        assert_eq!(e.line(), Some(1), "{e}");
        assert!(e.message().contains("missing required key `checks`"), "{e}");
        // An operator event without time: at its [[operator]] header.
        let e = fail(&with(18, ""));
        assert_eq!(e.line(), Some(17), "{e}");
        assert!(e.message().contains("missing required key `t_s`"), "{e}");
    }

    #[test]
    fn error_unknown_check_suite() {
        let e = fail(&with(26, "suite = \"walls\""));
        assert_eq!((e.line(), e.column()), (Some(26), Some(9)), "{e}");
        assert!(e.message().contains("checks.suite = \"walls\": unknown check suite; expected one of `wall`, `hallway`, `corner`, `moving-person`, `gust`, `reverse`, `none`"), "{e}");
    }

    #[test]
    fn error_unsorted_operator_events() {
        let e = fail(&with(18, "t_s = 9.0"));
        // The event that breaks the order is the third one (t = 8 after 9).
        assert_eq!(e.line(), Some(22), "{e}");
        assert!(e.message().contains("operator[2].t_s = 8: operator events must be sorted by strictly increasing time; must be > 9 s"), "{e}");
        // Equal times are ambiguous too.
        let e = fail(&with(18, "t_s = 0.0"));
        assert_eq!(e.line(), Some(18), "{e}");
    }

    #[test]
    fn error_other_classes() {
        // TOML syntax.
        let e = fail(&with(9, "[[world.walls]"));
        assert_eq!(e.line(), Some(9), "{e}");
        // An event with both a hand target and a release.
        let e = fail(&with(23, "release = true\nhand_m = [0.0, 0.0, 0.0]"));
        assert_eq!(e.line(), Some(23), "{e}");
        assert!(e.message().contains("exactly one of"), "{e}");
        // Faults: unknown kind, wrong target, missing duration.
        let fault = |body: &str| format!("{BASE}\n[[faults]]\nt_s = 3.0\n{body}\n");
        let e = fail(&fault("kind = \"explode\"\ntarget = \"laser\""));
        assert_eq!(e.line(), Some(30), "{e}");
        assert!(
            e.message()
                .contains("unknown fault kind; expected one of `kill`, `stop`, `laser_checksum`"),
            "{e}"
        );
        let e = fail(&fault(
            "kind = \"laser_checksum\"\ntarget = \"haptic\"\nduration_s = 1.0",
        ));
        assert_eq!(e.line(), Some(31), "{e}");
        assert!(e.message().contains("expected one of `laser`"), "{e}");
        let e = fail(&fault("kind = \"stop\"\ntarget = \"avoidance\""));
        assert!(
            e.message().contains("missing required key `duration_s`"),
            "{e}"
        );
        let s = parse(&fault("kind = \"kill\"\ntarget = \"avoidance\"")).unwrap();
        assert_eq!(s.faults[0].kind, "kill");
        // Gust with too long a rise.
        let gust = format!("{BASE}\n[[wind]]\nstart_s = 1.0\nend_s = 2.0\nvelocity_mps = [0.0, 3.0, 0.0]\nrise_s = 0.6\n");
        let e = fail(&gust);
        assert_eq!(e.line(), Some(32), "{e}");
        assert!(
            e.message()
                .contains("wind[0].rise_s = 0.6: must be in [0, 0.5] s"),
            "{e}"
        );
        // A person teleporting.
        let person = format!("{BASE}\n[[world.people]]\nradius_m = 0.3\nwaypoints = [\n  {{ t_s = 0.0, at_m = [5.0, 0.0] }},\n  {{ t_s = 1.0, at_m = [5.0, 20.0] }},\n]\n");
        let e = fail(&person);
        assert_eq!(e.line(), Some(32), "{e}");
        assert!(
            e.message().contains("a person's speed must be <= 10 m/s"),
            "{e}"
        );
    }

    #[test]
    fn hand_target_follows_the_script() {
        let s = parse(BASE).unwrap();
        assert_eq!(s.hand_target_at(-0.1), None);
        assert_eq!(s.hand_target_at(0.0), Some([0.0, 0.0, 0.0]));
        assert_eq!(s.hand_target_at(1.999), Some([0.0, 0.0, 0.0]));
        assert_eq!(s.hand_target_at(2.0), Some([0.026, 0.0, 0.0]));
        assert_eq!(s.hand_target_at(7.9), Some([0.026, 0.0, 0.0]));
        assert_eq!(s.hand_target_at(8.0), None);
        assert_eq!(s.hand_target_at(f64::NAN), None);
        assert_eq!(s.hand_target_at(f64::INFINITY), None);
    }

    proptest! {
        /// The wind never exceeds the sum of the gusts' speeds and changes by
        /// at most (π/2)·|v|·dt/rise per step dt (raised cosine: continuous).
        #[test]
        fn wind_is_bounded_and_continuous(
            t in 0.0..12.0f64,
            start in 0.0..5.0f64, len in 0.2..5.0f64, rise_frac in 0.0..0.5f64,
            vy in -10.0..10.0f64,
        ) {
            let rise = rise_frac * len;
            prop_assume!(rise > 1e-3);
            let s = Scenario {
                wind: vec![
                    Gust { start_s: start, end_s: start + len, velocity_mps: [0.0, vy, 0.0], rise_s: rise },
                    Gust { start_s: 1.0, end_s: 3.0, velocity_mps: [2.0, 0.0, 0.0], rise_s: 0.5 },
                ],
                ..parse(BASE).unwrap()
            };
            let w = s.wind_at(t);
            prop_assert!(w[1].abs() <= vy.abs() + 1e-12);
            prop_assert!((0.0..=2.0 + 1e-12).contains(&w[0]));
            let dt = 1e-4;
            let w2 = s.wind_at(t + dt);
            let bound = std::f64::consts::FRAC_PI_2 * vy.abs() * dt / rise + 1e-9;
            prop_assert!((w2[1] - w[1]).abs() <= bound, "jump {} > {}", (w2[1] - w[1]).abs(), bound);
        }
    }
}
