//! The machinery of haptop's one configuration schema, with no service in
//! it, so that every service library can declare its own section and every
//! service binary can read the host file without depending on
//! `haptop-config` (which depends on the services).
//!
//! - [`Param<T>`]: one row of a section, declared once, next to the
//!   parameter struct `T` it reads and writes: key (ending in its unit),
//!   unit, allowed [`Range`], description and accessors. The default is not
//!   written in the row: it is `T::default()`. Build rows with
//!   [`param_f!`], [`param_u!`], [`param_3!`], [`param_s!`] (paths) and
//!   [`param_str!`] (other strings).
//! - [`Schema<R>`]: sections of rows lifted onto a root struct `R` (a
//!   service's own configuration, or `haptop_config::Config` for the whole
//!   host) through accessor functions, plus the cross-field checks (each
//!   struct's `validate()`).
//! - [`Document`]: a host file parsed with spans; malformed TOML is a
//!   [`ConfigError`] at its `file:line:col`.
//! - [`Schema::load`]: applies a document over the defaults and rejects
//!   unknown sections, unknown keys, wrong types and out-of-range values
//!   with `file:line:col: message` (the range and unit, or the allowed
//!   keys), every problem in file order; then runs the checks.
//! - [`Schema::render`]: the effective parameters as TOML, each key with a
//!   comment giving description, unit, range (and the default when it
//!   differs).
//!
//! A service reads only its own sections: the keys of a section it owns
//! are checked completely; sections it shares with other services (e.g.
//! `[devices]`) are marked [`Schema::shared`], and there only its own keys
//! are checked. Unknown keys of other services' sections are the business
//! of `haptop config check`. Unknown section names are rejected everywhere:
//! [`SECTIONS`] is the layout of every host file.

pub mod testing;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use toml::Spanned;

/// The sections of a host file, in file order.
pub const SECTIONS: [&str; 12] = [
    "haptic",
    "trajectory",
    "avoidance",
    "controller",
    "vehicle",
    "laser",
    "autopilot",
    "link",
    "loops",
    "devices",
    "keys",
    "domains",
];

/// A parameter's value.
#[derive(Debug, Clone, PartialEq)]
pub enum Val {
    F(f64),
    U(u64),
    S(String),
    V3([f64; 3]),
}

/// The TOML type a parameter takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A float (an integer literal is accepted too).
    Float,
    /// A non-negative integer.
    Int,
    /// A non-empty string.
    Str,
    /// An array of 3 floats.
    Float3,
}

impl Kind {
    /// How the messages name the type.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Float => "a float",
            Kind::Int => "an integer",
            Kind::Str => "a string",
            Kind::Float3 => "an array of 3 floats",
        }
    }
}

/// Allowed range of a numeric parameter (per element for arrays).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub lo_open: bool,
    pub hi: f64,
    pub hi_open: bool,
}

impl Range {
    /// Whether `v` is finite and inside.
    pub fn contains(&self, v: f64) -> bool {
        let lo = if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        };
        let hi = if self.hi_open {
            v < self.hi
        } else {
            v <= self.hi
        };
        v.is_finite() && lo && hi
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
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

/// A range with each end open or closed.
pub const fn r(lo: f64, lo_open: bool, hi: f64, hi_open: bool) -> Option<Range> {
    Some(Range {
        lo,
        lo_open,
        hi,
        hi_open,
    })
}
/// (lo, hi]
pub const fn oc(lo: f64, hi: f64) -> Option<Range> {
    r(lo, true, hi, false)
}
/// [lo, hi]
pub const fn cc(lo: f64, hi: f64) -> Option<Range> {
    r(lo, false, hi, false)
}
/// [lo, hi)
pub const fn co(lo: f64, hi: f64) -> Option<Range> {
    r(lo, false, hi, true)
}

/// One row of a section: a parameter of the struct `T`.
pub struct Param<T: 'static> {
    /// Key, ending in its unit (`_m`, `_s`, `_npm`, `_us`, ...).
    pub key: &'static str,
    /// Unit (`1` = dimensionless, `path` for a file path).
    pub unit: &'static str,
    pub kind: Kind,
    /// `None` for strings.
    pub range: Option<Range>,
    pub description: &'static str,
    pub get: fn(&T) -> Val,
    pub set: fn(&mut T, &Val),
}

impl<T> Clone for Param<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Param<T> {}

/// A float row: `param_f!(key, unit, range, description, field.path)`.
#[macro_export]
macro_rules! param_f {
    ($key:expr, $unit:literal, $range:expr, $desc:expr, $($f:ident).+) => {
        $crate::Param { key: $key, unit: $unit, kind: $crate::Kind::Float, range: $range,
            description: $desc,
            get: |c| $crate::Val::F(c.$($f).+),
            set: |c, v| if let $crate::Val::F(x) = v { c.$($f).+ = *x } }
    };
}

/// A row of 3 floats: `param_3!(key, unit, range, description, field.path)`.
#[macro_export]
macro_rules! param_3 {
    ($key:expr, $unit:literal, $range:expr, $desc:expr, $($f:ident).+) => {
        $crate::Param { key: $key, unit: $unit, kind: $crate::Kind::Float3, range: $range,
            description: $desc,
            get: |c| $crate::Val::V3(c.$($f).+),
            set: |c, v| if let $crate::Val::V3(x) = v { c.$($f).+ = *x } }
    };
}

/// An unsigned integer row of field type `ty` (the range must fit it):
/// `param_u!(key, unit, range, description, ty, field.path)`.
#[macro_export]
macro_rules! param_u {
    ($key:expr, $unit:literal, $range:expr, $desc:expr, $ty:ty, $($f:ident).+) => {
        $crate::Param { key: $key, unit: $unit, kind: $crate::Kind::Int, range: $range,
            description: $desc,
            get: |c| $crate::Val::U(c.$($f).+ as u64),
            set: |c, v| if let $crate::Val::U(x) = v { c.$($f).+ = *x as $ty } }
    };
}

/// A path row (unit `path`): `param_s!(key, description, field.path)`, or
/// `param_s!(key, description)` for a row over a `String` itself.
#[macro_export]
macro_rules! param_s {
    ($key:expr, $desc:expr, $($f:ident).+) => {
        $crate::Param { key: $key, unit: "path", kind: $crate::Kind::Str, range: None,
            description: $desc,
            get: |c| $crate::Val::S(c.$($f).+.clone()),
            set: |c, v| if let $crate::Val::S(x) = v { c.$($f).+ = x.clone() } }
    };
    ($key:expr, $desc:expr) => {
        $crate::Param::<String> { key: $key, unit: "path", kind: $crate::Kind::Str, range: None,
            description: $desc,
            get: |c| $crate::Val::S(c.clone()),
            set: |c, v| if let $crate::Val::S(x) = v { *c = x.clone() } }
    };
}

/// A string row with its own unit (what the text is: `id`, `endpoint`,
/// `dir`, ...), for strings that are not file paths:
/// `param_str!(key, unit, description, field.path)`.
#[macro_export]
macro_rules! param_str {
    ($key:expr, $unit:literal, $desc:expr, $($f:ident).+) => {
        $crate::Param { key: $key, unit: $unit, kind: $crate::Kind::Str, range: None,
            description: $desc,
            get: |c| $crate::Val::S(c.$($f).+.clone()),
            set: |c, v| if let $crate::Val::S(x) = v { c.$($f).+ = x.clone() } }
    };
}

type Getter<R> = Arc<dyn Fn(&R) -> Val + Send + Sync>;
type Setter<R> = Arc<dyn Fn(&mut R, &Val) + Send + Sync>;

/// A [`Param`] lifted onto the root struct `R`, with its section.
pub struct Entry<R> {
    pub section: &'static str,
    pub key: &'static str,
    pub unit: &'static str,
    pub kind: Kind,
    pub range: Option<Range>,
    pub description: &'static str,
    pub get: Getter<R>,
    pub set: Setter<R>,
}

impl<R> Clone for Entry<R> {
    fn clone(&self) -> Self {
        Self {
            section: self.section,
            key: self.key,
            unit: self.unit,
            kind: self.kind,
            range: self.range,
            description: self.description,
            get: self.get.clone(),
            set: self.set.clone(),
        }
    }
}

impl<R> std::fmt::Debug for Entry<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}] {} ({})", self.section, self.key, self.unit)
    }
}

impl<R: Default> Entry<R> {
    /// The default, read from `R::default()`.
    pub fn default_value(&self) -> Val {
        (self.get)(&R::default())
    }
}

/// A rejected configuration: each message is `file:line:col: ...`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    pub messages: Vec<String>,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.messages.join("\n"))
    }
}

impl std::error::Error for ConfigError {}

/// 1-based line and column of byte offset `pos` in `src`.
pub fn line_col(src: &str, pos: usize) -> (usize, usize) {
    let pos = pos.min(src.len());
    let before = &src.as_bytes()[..pos];
    let line = before.iter().filter(|b| **b == b'\n').count() + 1;
    let start = before
        .iter()
        .rposition(|b| *b == b'\n')
        .map_or(0, |i| i + 1);
    let col = String::from_utf8_lossy(&before[start..]).chars().count() + 1;
    (line, col)
}

type Sections = BTreeMap<Spanned<String>, Spanned<BTreeMap<Spanned<String>, Spanned<toml::Value>>>>;

/// A host file parsed with spans (not yet checked against any schema).
pub struct Document {
    file: String,
    src: String,
    sections: Sections,
}

impl Document {
    /// Parses `src`, named `file` in the messages. Malformed TOML, or a key
    /// outside every `[section]`, is an error at its position.
    pub fn parse(file: &str, src: &str) -> Result<Self, ConfigError> {
        match toml::from_str::<Sections>(src) {
            Ok(sections) => Ok(Self {
                file: file.to_string(),
                src: src.to_string(),
                sections,
            }),
            Err(e) => {
                let pos = e.span().map_or(0, |s| s.start);
                // One line per problem: the parser's message may span lines.
                let mut msg = e.message().trim().replace('\n', "; ");
                if msg.contains("expected a map") {
                    msg.push_str(" (every key belongs to a [section]: one of ");
                    msg.push_str(&SECTIONS.join(", "));
                    msg.push(')');
                }
                let (l, c) = line_col(src, pos);
                Err(ConfigError {
                    messages: vec![format!("{file}:{l}:{c}: malformed configuration: {msg}")],
                })
            }
        }
    }

    /// Reads and parses a file (named by its path in the messages).
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| ConfigError {
            messages: vec![format!("{name}: cannot read: {e}")],
        })?;
        Self::parse(&name, &src)
    }

    /// The file's name as the messages give it.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// `file:line:col` of byte offset `pos`.
    pub fn at(&self, pos: usize) -> String {
        let (l, c) = line_col(&self.src, pos);
        format!("{}:{l}:{c}", self.file)
    }

    /// Byte offset of the header of section `name`, if the file has it.
    pub fn section_pos(&self, name: &str) -> Option<usize> {
        self.sections
            .keys()
            .find(|k| k.get_ref() == name)
            .map(|k| k.span().start)
    }
}

fn short(v: &toml::Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 40 {
        format!("{}...", s.chars().take(40).collect::<String>())
    } else {
        s
    }
}

fn convert<R>(p: &Entry<R>, v: &toml::Value) -> Result<Val, String> {
    let range_err = |x: f64| -> Option<String> {
        let r = p.range?;
        (!r.contains(x)).then(|| format!("must be in {r} {}", p.unit))
    };
    let wrong = || format!("wrong type: expected {} ({})", p.kind.name(), p.unit);
    let num = |v: &toml::Value| match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    };
    match p.kind {
        Kind::Float => {
            let x = num(v).ok_or_else(wrong)?;
            range_err(x).map_or(Ok(Val::F(x)), Err)
        }
        Kind::Int => {
            let toml::Value::Integer(i) = v else {
                return Err(wrong());
            };
            if let Some(e) = range_err(*i as f64) {
                return Err(e);
            }
            u64::try_from(*i).map(Val::U).map_err(|_| wrong())
        }
        Kind::Str => match v {
            toml::Value::String(s) if !s.is_empty() => Ok(Val::S(s.clone())),
            toml::Value::String(_) => Err("must not be empty".into()),
            _ => Err(wrong()),
        },
        Kind::Float3 => {
            let toml::Value::Array(a) = v else {
                return Err(wrong());
            };
            if a.len() != 3 {
                return Err(wrong());
            }
            let mut out = [0.0; 3];
            for (o, e) in out.iter_mut().zip(a) {
                *o = num(e).ok_or_else(wrong)?;
                if let Some(e) = range_err(*o) {
                    return Err(format!("each element {e}"));
                }
            }
            Ok(Val::V3(out))
        }
    }
}

/// A value as TOML.
pub fn fmt_val(v: &Val) -> String {
    // `{:?}` always prints a decimal point or an exponent: a TOML float.
    let f = |x: f64| format!("{x:?}");
    match v {
        Val::F(x) => f(*x),
        Val::U(x) => x.to_string(),
        Val::S(s) => toml::Value::String(s.clone()).to_string(),
        Val::V3(a) => format!("[{}, {}, {}]", f(a[0]), f(a[1]), f(a[2])),
    }
}

/// A cross-field check of the root struct, reported at its section.
type Check<R> = (&'static str, fn(&R) -> Result<(), String>);

/// Sections of [`Param`] rows lifted onto the root struct `R`, and the
/// checks that run once every key is valid (see the module doc).
pub struct Schema<R: 'static> {
    entries: Vec<Entry<R>>,
    shared: Vec<&'static str>,
    checks: Vec<Check<R>>,
}

impl<R: 'static> Default for Schema<R> {
    fn default() -> Self {
        Self::new()
    }
}

impl<R: 'static> Schema<R> {
    pub fn new() -> Self {
        Self {
            entries: Vec::new(),
            shared: Vec::new(),
            checks: Vec::new(),
        }
    }

    /// The schema of one struct that is one whole section, with its
    /// `validate()`: what most services read.
    pub fn single(
        section: &'static str,
        params: &'static [Param<R>],
        validate: fn(&R) -> Result<(), String>,
    ) -> Self {
        Self::new()
            .section(section, params, |r| r, |r| r)
            .check(section, validate)
    }

    /// Adds the rows `params` of struct `T` to `section`, reached in `R`
    /// through `part`/`part_mut`. A section may be made of several parts.
    pub fn section<T: 'static>(
        mut self,
        section: &'static str,
        params: &'static [Param<T>],
        part: fn(&R) -> &T,
        part_mut: fn(&mut R) -> &mut T,
    ) -> Self {
        debug_assert!(SECTIONS.contains(&section), "[{section}] not in SECTIONS");
        for p in params {
            self.entries.push(Entry {
                section,
                key: p.key,
                unit: p.unit,
                kind: p.kind,
                range: p.range,
                description: p.description,
                get: Arc::new(move |r: &R| (p.get)(part(r))),
                set: Arc::new(move |r: &mut R, v: &Val| (p.set)(part_mut(r), v)),
            });
        }
        self
    }

    /// Marks `section` as shared with other services: keys of it that this
    /// schema does not know are left to them (and to `haptop config check`).
    pub fn shared(mut self, section: &'static str) -> Self {
        self.shared.push(section);
        self
    }

    /// Adds a cross-field check, reported at the header of `section`.
    pub fn check(mut self, section: &'static str, f: fn(&R) -> Result<(), String>) -> Self {
        self.checks.push((section, f));
        self
    }

    /// The rows, in the order they were added.
    pub fn entries(&self) -> &[Entry<R>] {
        &self.entries
    }

    pub fn into_entries(self) -> Vec<Entry<R>> {
        self.entries
    }

    /// Applies `doc` over `target`: every problem as (byte offset,
    /// `file:line:col: message`), unsorted. The checks run only when every
    /// key was valid.
    pub fn apply(&self, doc: &Document, target: &mut R) -> Vec<(usize, String)> {
        let errs = self.apply_keys(doc, target);
        if errs.is_empty() {
            self.run_checks(doc, target)
        } else {
            errs
        }
    }

    /// The per-key part of [`Self::apply`]: section names, keys, types and
    /// ranges; each valid value is set.
    pub fn apply_keys(&self, doc: &Document, target: &mut R) -> Vec<(usize, String)> {
        let mut errs: Vec<(usize, String)> = Vec::new();
        for (sec, table) in &doc.sections {
            let name = sec.get_ref().as_str();
            if !SECTIONS.contains(&name) {
                errs.push((
                    sec.span().start,
                    format!(
                        "{}: unknown section [{name}]; allowed sections: {}",
                        doc.at(sec.span().start),
                        SECTIONS.join(", ")
                    ),
                ));
                continue;
            }
            let mine: Vec<&Entry<R>> = self.entries.iter().filter(|p| p.section == name).collect();
            if mine.is_empty() {
                continue; // another service's section
            }
            for (key, value) in table.get_ref() {
                let Some(p) = mine.iter().find(|p| p.key == key.get_ref().as_str()) else {
                    if !self.shared.contains(&name) {
                        let allowed: Vec<&str> = mine.iter().map(|p| p.key).collect();
                        errs.push((
                            key.span().start,
                            format!(
                                "{}: unknown key [{name}] {}; allowed keys: {}",
                                doc.at(key.span().start),
                                key.get_ref(),
                                allowed.join(", ")
                            ),
                        ));
                    }
                    continue;
                };
                match convert(p, value.get_ref()) {
                    Ok(v) => (p.set)(target, &v),
                    Err(e) => errs.push((
                        value.span().start,
                        format!(
                            "{}: {} = {}: {e}",
                            doc.at(value.span().start),
                            p.key,
                            short(value.get_ref())
                        ),
                    )),
                }
            }
        }
        errs
    }

    /// The cross-field checks of [`Self::apply`], each at its section's
    /// header (line 1 when the file has no such section).
    pub fn run_checks(&self, doc: &Document, target: &R) -> Vec<(usize, String)> {
        let mut errs = Vec::new();
        for (sec, f) in &self.checks {
            if let Err(e) = f(target) {
                let pos = doc.section_pos(sec).unwrap_or(0);
                errs.push((pos, format!("{}: [{sec}]: {e}", doc.at(pos))));
            }
        }
        errs
    }

    /// [`Self::apply`], the problems in file order.
    pub fn load(&self, doc: &Document, target: &mut R) -> Result<(), ConfigError> {
        into_result(self.apply(doc, target))
    }

    /// Appends the rows `keep` selects as TOML: a `[section]` header where
    /// the section changes, and per key a comment with description, unit,
    /// range, and the default (from `defaults`) where `cfg` differs.
    pub fn render(
        &self,
        out: &mut String,
        cfg: &R,
        defaults: &R,
        keep: impl Fn(&Entry<R>) -> bool,
    ) {
        let mut current = "";
        for p in self.entries.iter().filter(|p| keep(p)) {
            if p.section != current {
                current = p.section;
                let _ = writeln!(out, "\n[{current}]");
            }
            let v = (p.get)(cfg);
            let d = (p.get)(defaults);
            let range = p.range.map_or(String::new(), |r| format!(", range {r}"));
            let dflt = if v == d {
                String::new()
            } else {
                format!(", default {}", fmt_val(&d))
            };
            let _ = writeln!(out, "# {} [{}{range}{dflt}]", p.description, p.unit);
            let _ = writeln!(out, "{} = {}", p.key, fmt_val(&v));
        }
    }
}

/// Problems (offset, message) as a result, in file order.
pub fn into_result(mut errs: Vec<(usize, String)>) -> Result<(), ConfigError> {
    if errs.is_empty() {
        return Ok(());
    }
    errs.sort_by_key(|(pos, _)| *pos);
    Err(ConfigError {
        messages: errs.into_iter().map(|(_, m)| m).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq)]
    struct P {
        a_m: f64,
        n: u32,
        v: [f64; 3],
    }
    impl Default for P {
        fn default() -> Self {
            Self {
                a_m: 1.0,
                n: 2,
                v: [1.0; 3],
            }
        }
    }
    const ROWS: &[Param<P>] = &[
        param_f!("a_m", "m", oc(0.0, 2.0), "a length", a_m),
        param_u!("n_count", "1", cc(1.0, 9.0), "a count", u32, n),
        param_3!("v_mps", "m/s", cc(0.0, 5.0), "a velocity", v),
    ];
    #[derive(Debug, Clone, PartialEq, Default)]
    struct Root {
        p: P,
        dev: String,
    }
    const DEV: &[Param<String>] = &[param_s!("hokuyo_path", "a device")];

    fn schema() -> Schema<Root> {
        Schema::<Root>::new()
            .section("laser", ROWS, |r| &r.p, |r| &mut r.p)
            .section("devices", DEV, |r| &r.dev, |r| &mut r.dev)
            .shared("devices")
            .check("laser", |r| {
                if r.p.a_m > 1.5 && r.p.n > 5 {
                    Err("a_m > 1.5 needs n_count <= 5".into())
                } else {
                    Ok(())
                }
            })
    }

    fn load(src: &str) -> Result<Root, String> {
        let doc = Document::parse("t.toml", src).map_err(|e| e.to_string())?;
        let mut r = Root::default();
        schema().load(&doc, &mut r).map_err(|e| e.to_string())?;
        Ok(r)
    }

    #[test]
    fn values_land_in_their_part() {
        let r = load("[laser]\na_m = 2\nv_mps = [0, 1.5, 2]\n[devices]\nhokuyo_path = \"/dev/x\"\nother_path = \"y\"\n[haptic]\nzz = 1\n").unwrap();
        assert_eq!(r.p.a_m, 2.0);
        assert_eq!(r.p.v, [0.0, 1.5, 2.0]);
        assert_eq!(r.dev, "/dev/x");
    }

    #[test]
    fn each_error_class_has_its_position() {
        let e = load("[laser]\nb = 1\n").unwrap_err();
        assert_eq!(
            e,
            "t.toml:2:1: unknown key [laser] b; allowed keys: a_m, n_count, v_mps"
        );
        let e = load("[laser]\nn_count = 1.5\n").unwrap_err();
        assert_eq!(
            e,
            "t.toml:2:11: n_count = 1.5: wrong type: expected an integer (1)"
        );
        let e = load("[laser]\na_m = 3.0\n").unwrap_err();
        assert_eq!(e, "t.toml:2:7: a_m = 3.0: must be in (0, 2] m");
        let e = load("[laser]\na_m = \n").unwrap_err();
        assert!(
            e.starts_with("t.toml:2:7: malformed configuration: "),
            "{e}"
        );
        let e = load("[lasr]\n").unwrap_err();
        assert!(e.starts_with("t.toml:1:2: unknown section [lasr]; allowed sections: haptic, "));
        let e = load("[laser]\na_m = 2.0\nn_count = 6\n").unwrap_err();
        assert_eq!(e, "t.toml:1:2: [laser]: a_m > 1.5 needs n_count <= 5");
        let e = Document::read(Path::new("/nonexistent/x.toml"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("/nonexistent/x.toml: cannot read: "), "{e}");
    }

    #[test]
    fn render_round_trips() {
        let mut r = Root::default();
        r.p.n = 7;
        r.dev = "/dev/y".into();
        let mut text = String::new();
        let s = schema();
        s.render(&mut text, &r, &Root::default(), |_| true);
        assert!(
            text.contains("# a count [1, range [1, 9], default 2]\nn_count = 7\n"),
            "{text}"
        );
        assert_eq!(load(&text).unwrap(), r);
    }
}
