//! JSON encoding and JSON Schema of every ipc-types sample, as written to
//! the MCAP channels (message encoding `json`, schema encoding
//! `jsonschema`, the pair Foxglove decodes without a plug-in).
//!
//! One field list per type (the [`record_types!`] invocation below) gives
//! the encoder, the decoder and the schema, so the three cannot drift apart.
//! Padding fields (`_pad`) are not written; every other field is, under its
//! ipc-types name (the unit is in the name).
//!
//! Encoding rules:
//! - integers as JSON integers (`u64` exactly: readers that parse numbers as
//!   doubles, such as JavaScript, lose precision above 2^53, i.e. a
//!   `t_ns` beyond ~104 days of uptime);
//! - floats as the shortest decimal that reads back to the same value
//!   (`f32` features of `ObstacleMap` as `f32`);
//! - JSON has no NaN or infinity: a non-finite float is written as `null`.
//!   `null` alone means NaN; a ±∞ is `null` AND listed in the message's
//!   `"_inf"` object, path → sign, e.g. `"_inf": {"d_min_m": 1}` or
//!   `{"v_ob_mps[2]": -1}` (the object is present only when needed). A bad
//!   sample (NaN in a pose) is thus recorded as it was, never rejected;
//! - fixed arrays as JSON arrays of their full length (all 1081 laser
//!   ranges, `n_ranges` says how many are valid).

use ipc_types::*;
use serde_json::{json, Map, Value};
use std::fmt::Write as _;

/// Paths of the ±∞ values of one message, written as `"_inf"`.
#[derive(Default)]
pub struct InfList(Vec<(String, i8)>);

/// A field type that can be written to / read from JSON.
pub trait JsonField: Sized {
    /// Appends the JSON value; records ±∞ at `path` in `inf`.
    fn write_json(&self, out: &mut String, path: &dyn Fn() -> String, inf: &mut InfList);
    /// Reads the value; `path` names it in errors and in `inf`.
    fn read_json(
        v: &Value,
        path: &dyn Fn() -> String,
        inf: &Map<String, Value>,
    ) -> Result<Self, String>;
    /// The JSON Schema of the value.
    fn schema(desc: &str) -> Value;
}

macro_rules! int_field {
    ($($t:ty),*) => {$(
        impl JsonField for $t {
            #[inline]
            fn write_json(&self, out: &mut String, _: &dyn Fn() -> String, _: &mut InfList) {
                let _ = write!(out, "{self}");
            }
            fn read_json(v: &Value, path: &dyn Fn() -> String, _: &Map<String, Value>) -> Result<Self, String> {
                v.as_u64()
                    .and_then(|x| <$t>::try_from(x).ok())
                    .ok_or_else(|| format!("{}: expected an unsigned {}-bit integer, found {v}", path(), <$t>::BITS))
            }
            fn schema(desc: &str) -> Value {
                json!({"type": "integer", "minimum": 0, "maximum": <$t>::MAX, "description": desc})
            }
        }
    )*};
}
int_field!(u8, u32, u64);

impl JsonField for i64 {
    #[inline]
    fn write_json(&self, out: &mut String, _: &dyn Fn() -> String, _: &mut InfList) {
        let _ = write!(out, "{self}");
    }
    fn read_json(
        v: &Value,
        path: &dyn Fn() -> String,
        _: &Map<String, Value>,
    ) -> Result<Self, String> {
        v.as_i64()
            .ok_or_else(|| format!("{}: expected a signed 64-bit integer, found {v}", path()))
    }
    fn schema(desc: &str) -> Value {
        json!({"type": "integer", "minimum": i64::MIN, "maximum": i64::MAX, "description": desc})
    }
}

fn write_float(
    x: f64,
    shortest: &dyn Fn(&mut String),
    out: &mut String,
    path: &dyn Fn() -> String,
    inf: &mut InfList,
) {
    if x.is_finite() {
        shortest(out);
    } else {
        out.push_str("null");
        if x.is_infinite() {
            inf.0.push((path(), if x > 0.0 { 1 } else { -1 }));
        }
    }
}

fn read_float(
    v: &Value,
    path: &dyn Fn() -> String,
    inf: &Map<String, Value>,
) -> Result<f64, String> {
    match v {
        Value::Null => Ok(match inf.get(&path()).and_then(Value::as_i64) {
            Some(s) if s > 0 => f64::INFINITY,
            Some(s) if s < 0 => f64::NEG_INFINITY,
            _ => f64::NAN,
        }),
        _ => v
            .as_f64()
            .ok_or_else(|| format!("{}: expected a number or null, found {v}", path())),
    }
}

/// f64 and f32: the shortest `{:?}` form that reads back exactly (exponent
/// form for very large or small values, valid JSON); NaN/±∞ as `write_float`.
macro_rules! impl_json_float {
    ($($t:ty),*) => {$(
        impl JsonField for $t {
            #[inline]
            fn write_json(&self, out: &mut String, path: &dyn Fn() -> String, inf: &mut InfList) {
                write_float(
                    *self as f64,
                    &|o: &mut String| {
                        let _ = write!(o, "{self:?}");
                    },
                    out,
                    path,
                    inf,
                );
            }
            fn read_json(
                v: &Value,
                path: &dyn Fn() -> String,
                inf: &Map<String, Value>,
            ) -> Result<Self, String> {
                read_float(v, path, inf).map(|x| x as $t)
            }
            fn schema(desc: &str) -> Value {
                json!({"type": ["number", "null"], "description": desc})
            }
        }
    )*};
}
impl_json_float!(f64, f32);

impl<F: JsonField + Copy, const N: usize> JsonField for [F; N] {
    fn write_json(&self, out: &mut String, path: &dyn Fn() -> String, inf: &mut InfList) {
        out.push('[');
        for (i, x) in self.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            x.write_json(out, &|| format!("{}[{i}]", path()), inf);
        }
        out.push(']');
    }
    fn read_json(
        v: &Value,
        path: &dyn Fn() -> String,
        inf: &Map<String, Value>,
    ) -> Result<Self, String> {
        let a = v
            .as_array()
            .ok_or_else(|| format!("{}: expected an array of {N}, found {v}", path()))?;
        if a.len() != N {
            return Err(format!(
                "{}: expected {N} elements, found {}",
                path(),
                a.len()
            ));
        }
        let mut out: Vec<F> = Vec::with_capacity(N);
        for (i, x) in a.iter().enumerate() {
            out.push(F::read_json(x, &|| format!("{}[{i}]", path()), inf)?);
        }
        out.try_into()
            .map_err(|_| format!("{}: array length", path()))
    }
    fn schema(desc: &str) -> Value {
        json!({
            "type": "array",
            "minItems": N,
            "maxItems": N,
            "items": F::schema(""),
            "description": desc,
        })
    }
}

/// A sample type as recorded: its schema, its JSON encoding and decoding.
pub trait JsonRecord: TopicOf + Default + Send {
    /// Schema name in the MCAP file (`haptop.<Type>`), also Foxglove's.
    const SCHEMA_NAME: &'static str;
    /// The JSON Schema (draft 2020-12) of the encoded message.
    fn schema() -> Value;
    /// Appends the JSON object of `self` to `out`.
    fn encode_json(&self, out: &mut String);
    /// Reads a sample back from its JSON object (padding zero). A field
    /// the object lacks stays zero (recordings of an older type version);
    /// a field of the wrong type is an error.
    fn decode_json(v: &Value) -> Result<Self, String>;
    /// The fields the JSON object lacks.
    fn missing_fields(v: &Value) -> Vec<&'static str>;
    /// The pinned iceoryx2 type name (`haptop::<Type>.vN`).
    fn pinned_type_name() -> &'static str;
    /// Sets the padding fields to zero (they are not recorded).
    fn zero_padding(&mut self);
    /// (byte offset, size) of every listed field and padding field.
    fn layout() -> Vec<(usize, usize)>;
    /// Distinguishes the publishers of a topic whose samples carry their
    /// own sequence each (`ServiceHealth`: service index and pid); 0 for
    /// topics with one publisher at a time.
    fn publisher_key(&self) -> u64 {
        0
    }
}

/// The JSON Schema of the `"_inf"` object.
fn inf_schema() -> Value {
    json!({
        "type": "object",
        "description": "Paths of the +/-infinite values written as null (1 = +inf, -1 = -inf). A null not listed here is NaN.",
        "additionalProperties": {"type": "integer", "enum": [-1, 1]}
    })
}

fn schema_of<F: JsonField>(_: &F, desc: &str) -> Value {
    F::schema(desc)
}

macro_rules! record_types {
    ($(
        $ty:ident, $desc:literal { $($f:ident : $fdesc:literal),* $(,)? } $(pad { $($p:ident),* })? ;
    )*) => {
        $(
            impl JsonRecord for $ty {
                const SCHEMA_NAME: &'static str = concat!("haptop.", stringify!($ty));

                fn schema() -> Value {
                    let z = $ty::zeroed();
                    let mut props = Map::new();
                    $( props.insert(stringify!($f).into(), schema_of(&z.$f, $fdesc)); )*
                    props.insert("_inf".into(), inf_schema());
                    json!({
                        "$schema": "https://json-schema.org/draft/2020-12/schema",
                        "title": Self::SCHEMA_NAME,
                        "description": concat!($desc, " iceoryx2 type ",
                            stringify!($ty), "; topic and QoS in ipc-types. Non-finite floats are null (see _inf)."),
                        "type": "object",
                        "properties": Value::Object(props),
                        "required": [$(stringify!($f)),*],
                    })
                }

                fn encode_json(&self, out: &mut String) {
                    let mut inf = InfList::default();
                    out.push('{');
                    let mut first = true;
                    $(
                        if !first { out.push(','); }
                        first = false;
                        out.push_str(concat!("\"", stringify!($f), "\":"));
                        self.$f.write_json(out, &|| stringify!($f).to_string(), &mut inf);
                    )*
                    let _ = first;
                    if !inf.0.is_empty() {
                        out.push_str(",\"_inf\":{");
                        for (i, (p, s)) in inf.0.iter().enumerate() {
                            if i > 0 { out.push(','); }
                            let _ = write!(out, "\"{p}\":{s}");
                        }
                        out.push('}');
                    }
                    out.push('}');
                }

                fn decode_json(v: &Value) -> Result<Self, String> {
                    let o = v.as_object().ok_or_else(|| format!(
                        concat!(stringify!($ty), ": expected a JSON object, found {}"), v))?;
                    let empty = Map::new();
                    let inf = o.get("_inf").and_then(Value::as_object).unwrap_or(&empty);
                    let mut s = $ty::zeroed();
                    $(
                        // a field missing (a recording of an older type
                        // version) stays zero; see `missing_fields`
                        if let Some(fv) = o.get(stringify!($f)) {
                            s.$f = JsonField::read_json(fv, &|| stringify!($f).to_string(), inf)
                                .map_err(|e| format!(concat!(stringify!($ty), ".{}"), e))?;
                        }
                    )*
                    Ok(s)
                }

                fn missing_fields(v: &Value) -> Vec<&'static str> {
                    let mut m = Vec::new();
                    $( if v.get(stringify!($f)).is_none() { m.push(stringify!($f)); } )*
                    m
                }

                fn zero_padding(&mut self) {
                    $($( self.$p = Default::default(); )*)?
                }

                fn layout() -> Vec<(usize, usize)> {
                    let z = $ty::zeroed();
                    vec![
                        $( (core::mem::offset_of!($ty, $f), core::mem::size_of_val(&z.$f)), )*
                        $($( (core::mem::offset_of!($ty, $p), core::mem::size_of_val(&z.$p)), )*)?
                    ]
                }

                fn pinned_type_name() -> &'static str {
                    // SAFETY: reading the name `#[type_name]` pinned; it is a
                    // constant string.
                    unsafe { <$ty as iceoryx2::prelude::ZeroCopySend>::type_name() }
                }

                record_types!(@key $ty);
            }
        )*
    };
    (@key ServiceHealth) => {
        fn publisher_key(&self) -> u64 {
            ((self.service as u64) << 32) | self.pid as u64
        }
    };
    (@key $ty:ident) => {};
}

record_types! {
    JoystickSetpoint, "The operator's reference x_r, xd_r (eq. 3), from the haptic loop at 1 kHz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number, +1 per sample",
        x_r_m: "reference position x_r, NED [m]",
        xd_r_mps: "reference velocity, NED [m/s]",
        q_m: "end effector q_m, joystick frame [m]",
        in_sphere: "1 when |q_m| <= r_*",
        device_ok: "1 when the device reports valid readings",
    } pad { _pad };
    DeviceState, "What the haptic device reports, 1 kHz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        q_m: "end effector q_m, joystick frame [m]",
        qd_m_mps: "end-effector velocity [m/s]",
    };
    DeviceCommand, "Force commanded on the haptic device (F_e + F_m), 1 kHz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        force_n: "force on the end effector, joystick frame [N]",
    };
    HapticState, "The haptic loop's internal state (eqs. 10-14), 1 kHz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        q_m: "q_m [m]",
        q_proxy_m: "god-object proxy q_p [m]",
        f_ob_n: "F_ob (11) [N]",
        f_err_n: "F_err (12) [N]",
        f_mem_n: "F_mem (Fig. 5) [N]",
        f_m_n: "F_m (14) [N]",
        force_n: "total commanded force [N]",
        x_c_m: "centre of operation x_c (3) [m]",
        n_segments: "wall segments rendered this tick",
        contact: "1 when the proxy touches a wall",
        in_sphere: "1 when inside the position sphere",
        feedback_ok: "1 when the vehicle feedback is fresh",
    } pad { _pad };
    LaserScan, "One Hokuyo scan, 40 Hz. All 1081 ranges are written; n_ranges are valid." {
        t_ns: "CLOCK_MONOTONIC of the scan's acquisition [ns]",
        seq: "sequence number",
        sensor_t_ms: "sensor timestamp, unwrapped [ms]",
        angle_min_rad: "angle of return 0, sensor frame, ccw positive [rad]",
        angle_increment_rad: "angle between returns [rad]",
        n_ranges: "valid entries of ranges_mm",
        rx_delay_us: "host receipt of the scan's last byte after t_ns [us]; 0 = unknown",
        ranges_mm: "ranges [mm]; < 20 are the sensor's error codes",
    };
    VehicleState, "Vehicle state from the autopilot, 200 Hz or faster." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        x_m: "position, NED [m]",
        v_mps: "velocity, NED [m/s]",
        q_wxyz: "attitude body FRD -> NED, [w, x, y, z]",
        omega_radps: "body rates [rad/s]",
        failsafe: "1 when the autopilot's offboard-loss failsafe holds",
    } pad { _pad };
    ObstacleMap, "Projected obstacle features (sec. 4.2), 40 Hz. All 1081 entries; null = no feature." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        scan_t_ns: "t_ns of the scan these features come from [ns]",
        n: "entries used in xy_m",
        n_valid: "valid (non-NaN) features",
        xy_m: "inertial [x, y] of each feature [m]; null (NaN) = no feature",
    };
    ObstacleVelocity, "Avoidance output v_ob (7)(8) and the blind-spot gate, 100 Hz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        scan_t_ns: "t_ns of the scan v_ob comes from [ns]; 0 when none",
        v_ob_mps: "v_ob (8), NED [m/s]",
        d_min_m: "distance from x_d to the nearest feature [m] (inf when none)",
        yaw_target_rad: "yaw the blind-spot rule asks for [rad]; NaN (null) = none",
        n_inside: "features inside d_*",
        hold_translation: "1 = hold translation (sec. 4.3)",
        laser_ok: "1 when the laser input is fresh and plausible",
    } pad { _pad };
    TrajectorySetpoint, "The reference trajectory (6), 200 Hz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        scan_t_ns: "scan_t_ns of the ObstacleVelocity this step used [ns]; 0 when none",
        x_d_m: "x_d [m]",
        v_d_mps: "xd_d [m/s]",
        a_d_mps2: "xdd_d [m/s^2]",
        v_ob_hat_mps: "filtered obstacle velocity (5) [m/s]",
        xr_hat_m: "filtered reference (4) [m]",
        xr_hat_dot_mps: "its rate (4), the operator's filtered push [m/s]",
        yaw_d_rad: "yaw reference [rad]",
        yaw_rate_d_radps: "yaw-rate reference [rad/s]",
        mode: "flight mode: 0 startup, 1 normal, 2 safe hover",
        input_fault: "1 when an input was stale or implausible",
    } pad { _pad };
    AttitudeCommand, "Attitude/thrust target for the LL autopilot (24)(18), 200 Hz." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        scan_t_ns: "scan_t_ns of the setpoint this command was computed from [ns]; 0 when none",
        written_ns: "CLOCK_MONOTONIC after the SET_ATTITUDE_TARGET frame was written [ns]; 0 when not",
        q_d_wxyz: "desired attitude body -> NED, [w, x, y, z]",
        eta_d: "desired thrust direction",
        gamma_mps2: "gamma (24) [m/s^2]",
        thrust_n: "total thrust [N]",
        thrust_norm: "normalised thrust [0..1]",
        holding: "1 when holding on stale input",
    } pad { _pad };
    SupervisorState, "The supervisor's mode and faults, 50 Hz and on change." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number",
        mode: "0 startup, 1 normal, 2 safe hover",
        alarm: "1 = loud alarm",
        faults: "bit set of ipc_types::fault flags",
        safe_hover_events: "safe-hover entries since start",
        mode_since_ns: "CLOCK_MONOTONIC when the mode was entered [ns]",
    } pad { _pad };
    ServiceHealth, "Per-service loop timing and fault counters, 5 Hz per service." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number (per publisher)",
        service: "index into ipc_types::SERVICES",
        pid: "process id",
        cycles: "loop cycles since start",
        rate_hz: "achieved loop rate [Hz]",
        wake_p50_ns: "wake-up latency p50 [ns]",
        wake_p99_ns: "wake-up latency p99 [ns]",
        wake_p999_ns: "wake-up latency p99.9 [ns]",
        wake_max_ns: "wake-up latency max [ns]",
        run_p50_ns: "run time p50 [ns]",
        run_max_ns: "run time max [ns]",
        deadline_misses: "cycles that finished after the next deadline",
        input_faults: "cycles with a stale or implausible input",
        last_fault: "fault bits of the last interval",
        rt_flags: "1 SCHED_FIFO, 2 mlockall, 4 pinned, 8 stopping on purpose",
        cpu_time_ns: "process CPU time [ns]",
    };
    LinkState, "Ground-vehicle link health as one side sees it, 50 Hz per side." {
        t_ns: "CLOCK_MONOTONIC at production [ns]",
        seq: "sequence number (per publisher)",
        side: "0 ground, 1 vehicle",
        peer_ok: "1 when the peer's heartbeat is fresh",
        synced: "1 once the clock offset is estimated",
        _pad: "padding",
        last_rx_ns: "local time of the newest valid message from the peer [ns]",
        rtt_ns: "newest round-trip time [ns]",
        rtt_min_ns: "smallest round-trip time in the offset window [ns]",
        clock_offset_ns: "peer clock minus local clock [ns]",
        jitter_ns: "inter-arrival jitter, RFC 3550 [ns]",
        rx_msgs: "messages received from the peer",
        lost_msgs: "messages lost, from sequence gaps",
        loss_ratio: "loss over the last second [1]",
        rejected_replay: "messages refused as replayed or out of order",
        rejected_stale: "messages refused as too old or unsynced",
        rejected_malformed: "messages refused as malformed",
        setpoints: "joystick setpoints forwarded",
        setpoint_latency_p50_ns: "setpoint one-way latency p50 [ns]",
        setpoint_latency_p99_ns: "setpoint one-way latency p99 [ns]",
    };
}

use ipc_types::for_each_sample_type;

/// One recorded sample type.
pub struct TypeInfo {
    pub topic: &'static Topic,
    pub schema_name: &'static str,
    pub schema: Value,
    /// The pinned iceoryx2 type name (`haptop::<Type>.vN`).
    pub type_name: &'static str,
}

/// Topic, schema and type name of every sample type, in `ALL_TOPICS` order.
pub fn all_schemas() -> Vec<TypeInfo> {
    macro_rules! list {
        ($($t:ident),*) => { vec![$(TypeInfo {
            topic: &<$t as TopicOf>::TOPIC,
            schema_name: <$t as JsonRecord>::SCHEMA_NAME,
            schema: <$t as JsonRecord>::schema(),
            type_name: <$t as JsonRecord>::pinned_type_name(),
        }),*] };
    }
    for_each_sample_type!(list)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every byte of the sample in 0x30..=0x3F (every float finite, every
    /// field non-zero), padding zero.
    fn patterned<T: JsonRecord + Copy>() -> T {
        let mut s = T::default();
        // SAFETY: every ipc-types sample is plain old data (integers and
        // floats); any bit pattern is a valid value.
        let bytes = unsafe {
            core::slice::from_raw_parts_mut(&mut s as *mut T as *mut u8, core::mem::size_of::<T>())
        };
        for (i, b) in bytes.iter_mut().enumerate() {
            *b = 0x30 + (i % 16) as u8;
        }
        s.zero_padding();
        s
    }

    fn bytes_of<T>(s: &T) -> &[u8] {
        // SAFETY: reading the bytes of a plain-old-data value.
        unsafe {
            core::slice::from_raw_parts(s as *const T as *const u8, core::mem::size_of::<T>())
        }
    }

    fn round_trip<T: JsonRecord + Copy>() {
        let name = T::SCHEMA_NAME;
        let size = core::mem::size_of::<T>();
        // the listed fields and pads cover the struct but for alignment
        // gaps: a field missing from the list leaves a gap that does not
        // end at an aligned offset
        let mut covered = vec![false; size];
        for (o, n) in T::layout() {
            for c in &mut covered[o..o + n] {
                assert!(!*c, "{name}: overlapping fields at {o}");
                *c = true;
            }
        }
        let align = core::mem::align_of::<T>();
        let mut i = 0;
        while i < size {
            if covered[i] {
                i += 1;
                continue;
            }
            let start = i;
            while i < size && !covered[i] {
                i += 1;
            }
            assert!(
                i - start < align && (i == size || i % align == 0),
                "{name}: bytes {start}..{i} are in no listed field"
            );
        }
        let s = patterned::<T>();
        let mut out = String::new();
        s.encode_json(&mut out);
        let v: Value = serde_json::from_str(&out).expect("valid JSON");
        let back = T::decode_json(&v).expect("decodes");
        let (a, b) = (bytes_of(&s), bytes_of(&back));
        for (o, n) in T::layout() {
            assert_eq!(
                &a[o..o + n],
                &b[o..o + n],
                "{name}: field at byte {o} changed"
            );
        }
        // the schema names exactly the encoded fields
        let schema = T::schema();
        let props = schema["properties"].as_object().unwrap();
        for k in v.as_object().unwrap().keys() {
            assert!(props.contains_key(k), "{name}: {k} not in schema");
        }
        assert_eq!(props.len(), v.as_object().unwrap().len() + 1); // + _inf
    }

    #[test]
    fn every_type_round_trips_every_field() {
        macro_rules! all {
            ($($t:ident),*) => { $( round_trip::<$t>(); )* };
        }
        for_each_sample_type!(all);
    }

    #[test]
    fn the_type_list_is_exactly_all_topics() {
        let names: Vec<&str> = all_schemas().iter().map(|t| t.topic.name).collect();
        let all: Vec<&str> = ALL_TOPICS.iter().map(|t| t.name).collect();
        assert_eq!(names, all);
    }

    #[test]
    fn non_finite_values_are_null_and_infinity_is_listed() {
        let v = ObstacleVelocity {
            v_ob_mps: [f64::NAN, f64::NEG_INFINITY, 0.5],
            d_min_m: f64::INFINITY,
            yaw_target_rad: f64::NAN,
            ..ObstacleVelocity::zeroed()
        };
        let mut out = String::new();
        v.encode_json(&mut out);
        let j: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(j["v_ob_mps"], json!([null, null, 0.5]));
        assert_eq!(j["d_min_m"], Value::Null);
        assert_eq!(j["_inf"], json!({"v_ob_mps[1]": -1, "d_min_m": 1}));
        let back = ObstacleVelocity::decode_json(&j).unwrap();
        assert!(back.v_ob_mps[0].is_nan());
        assert_eq!(back.v_ob_mps[1], f64::NEG_INFINITY);
        assert_eq!(back.d_min_m, f64::INFINITY);
        assert!(back.yaw_target_rad.is_nan());
        // extreme finite values stay exact and valid JSON
        let h = VehicleState {
            x_m: [1e300, -1e-300, f64::MIN_POSITIVE],
            v_mps: [-0.0, 0.1, 1.0 / 3.0],
            ..VehicleState::zeroed()
        };
        let mut out = String::new();
        h.encode_json(&mut out);
        let back = VehicleState::decode_json(&serde_json::from_str(&out).unwrap()).unwrap();
        assert_eq!(back.x_m, h.x_m);
        assert_eq!(back.v_mps, h.v_mps);
    }

    #[test]
    fn a_no_feature_map_and_a_sensor_error_scan_encode() {
        let m = ObstacleMap {
            n: 3,
            xy_m: [[f32::NAN; 2]; MAX_BEAMS],
            ..ObstacleMap::zeroed()
        };
        let mut out = String::new();
        m.encode_json(&mut out);
        assert!(out.contains("[null,null]"));
        let back = ObstacleMap::decode_json(&serde_json::from_str(&out).unwrap()).unwrap();
        assert!(back.xy_m.iter().all(|p| p[0].is_nan() && p[1].is_nan()));
        assert_eq!(back.n, 3);
    }

    #[test]
    fn wrong_input_is_an_error_not_a_panic() {
        assert!(VehicleState::decode_json(&json!([1, 2])).is_err());
        // a missing field (older type version) is zero, and reported
        let old = VehicleState::decode_json(&json!({"t_ns": 1, "seq": 2})).unwrap();
        assert_eq!((old.t_ns, old.seq, old.x_m), (1, 2, [0.0; 3]));
        assert!(VehicleState::missing_fields(&json!({"t_ns": 1})).contains(&"x_m"));
        let mut out = String::new();
        VehicleState::zeroed().encode_json(&mut out);
        let mut v: Value = serde_json::from_str(&out).unwrap();
        v["x_m"] = json!([1, 2]);
        assert!(VehicleState::decode_json(&v).unwrap_err().contains("x_m"));
        v["x_m"] = json!([1, 2, 3]);
        v["failsafe"] = json!(300);
        assert!(VehicleState::decode_json(&v).is_err());
        v["failsafe"] = json!(-1);
        assert!(VehicleState::decode_json(&v).is_err());
    }
}
