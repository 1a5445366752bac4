//! The link's wire format: a small, fixed, versioned little-endian binary
//! encoding, one body layout per message kind. Pure: no I/O, no allocation.
//!
//! Every message is a 32-byte [`Header`] followed by its body:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 2 | magic `"HL"` ([`MAGIC`]) |
//! | 2 | 1 | version ([`VERSION`]) |
//! | 3 | 1 | kind ([`Kind`]) |
//! | 4 | 2 | body length \[bytes\] (u16) |
//! | 6 | 2 | reserved, 0 |
//! | 8 | 8 | sender's random per-process session id (u64, ≠ 0) |
//! | 16 | 8 | link sequence number, per stream, +1 per message from 1 (u64) |
//! | 24 | 8 | sender's CLOCK_MONOTONIC at send \[ns\] (u64, ≠ 0) |
//!
//! Bodies (all integers and floats little-endian, floats IEEE 754):
//! - [`Kind::Setpoint`] (up, [`SETPOINT_BODY`] = 90 B): `JoystickSetpoint`
//!   `t_ns`, `seq`, `x_r_m`, `xd_r_mps`, `q_m` (9 × f64), `in_sphere`,
//!   `device_ok` (u8, 0 or 1).
//! - [`Kind::Heartbeat`] (both ways, [`HEARTBEAT_BODY`] = 24 B): see
//!   [`Heartbeat`].
//! - [`Kind::VehicleState`] (down, [`VEHICLE_STATE_BODY`] = 121 B): `t_ns`,
//!   `seq`, `x_m`, `v_mps`, `q_wxyz`, `omega_radps` (13 × f64), `failsafe`.
//! - [`Kind::Trajectory`] (down, [`TRAJECTORY_BODY`] = 186 B): `t_ns`, `seq`,
//!   `scan_t_ns`, `x_d_m`, `v_d_mps`, `a_d_mps2`, `v_ob_hat_mps`, `xr_hat_m`,
//!   `xr_hat_dot_mps`, `yaw_d_rad`, `yaw_rate_d_radps` (20 × f64), `mode`,
//!   `input_fault`.
//! - [`Kind::Supervisor`] (down, [`SUPERVISOR_BODY`] = 34 B): `t_ns`, `seq`,
//!   `mode`, `alarm`, `faults` (u32), `safe_hover_events` (u32),
//!   `mode_since_ns`.
//! - [`Kind::Map`] (down, 52 + 4 × count B, at most [`MAP_BODY_MAX`]): see
//!   [`MapMsg`].
//!
//! Decoding checks the magic, the version, the kind, the exact body length
//! of the kind, that every float is finite, that flags are 0 or 1 and that
//! stamps are non-zero; anything else is a [`WireError`], never a panic.

use ipc_types::{JoystickSetpoint, SupervisorState, TrajectorySetpoint, VehicleState};

/// First two bytes of every message.
pub const MAGIC: [u8; 2] = *b"HL";
/// Wire format version; a change of any body layout is a new version.
pub const VERSION: u8 = 1;
/// Header size \[bytes\].
pub const HEADER_LEN: usize = 32;
/// Setpoint body size \[bytes\].
pub const SETPOINT_BODY: usize = 8 + 8 + 9 * 8 + 2;
/// Heartbeat body size \[bytes\].
pub const HEARTBEAT_BODY: usize = 3 * 8;
/// Vehicle-state body size \[bytes\].
pub const VEHICLE_STATE_BODY: usize = 8 + 8 + 13 * 8 + 1;
/// Trajectory-setpoint body size \[bytes\].
pub const TRAJECTORY_BODY: usize = 8 + 8 + 8 + 20 * 8 + 2;
/// Supervisor-state body size \[bytes\].
pub const SUPERVISOR_BODY: usize = 8 + 8 + 1 + 1 + 4 + 4 + 8;
/// Fixed part of the map body \[bytes\].
pub const MAP_BODY_FIXED: usize = 3 * 8 + 2 * 8 + 6 * 2;
/// Most features in one map message (count).
pub const MAX_MAP_POINTS: usize = 240;
/// Largest map body \[bytes\].
pub const MAP_BODY_MAX: usize = MAP_BODY_FIXED + 4 * MAX_MAP_POINTS;
/// Largest message of any kind \[bytes\] (1044): it fits one QUIC datagram
/// of Zenoh's mixed-reliability companion link (1150-byte batches) with
/// more than 100 bytes left for Zenoh's frame, push and key expression.
pub const MAX_WIRE_BYTES: usize = HEADER_LEN + MAP_BODY_MAX;
/// The map's "no feature here" marker (both coordinates): a break in a wall,
/// as the NaN of `ObstacleMap::xy_m`.
pub const MAP_BREAK: i16 = i16::MIN;

/// Message kinds (header byte 3).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    /// The operator's joystick setpoint (up).
    Setpoint = 1,
    /// Liveness and clock sync (both ways).
    Heartbeat = 2,
    /// x, ẋ, attitude (down).
    VehicleState = 3,
    /// x_d and the rest of the trajectory setpoint (down).
    Trajectory = 4,
    /// The supervisor's mode (down).
    Supervisor = 5,
    /// Decimated obstacle features (down).
    Map = 6,
}

impl Kind {
    /// Every kind, in wire-byte order.
    pub const ALL: [Kind; 6] = [
        Kind::Setpoint,
        Kind::Heartbeat,
        Kind::VehicleState,
        Kind::Trajectory,
        Kind::Supervisor,
        Kind::Map,
    ];
    /// Number of kinds (index space of [`Kind::index`]).
    pub const COUNT: usize = 6;

    /// Decodes the wire byte.
    pub fn from_u8(v: u8) -> Option<Kind> {
        Kind::ALL.get((v as usize).wrapping_sub(1)).copied()
    }

    /// 0-based index, for per-kind tables.
    pub fn index(self) -> usize {
        self as usize - 1
    }

    /// Exact body length of a fixed-size kind; `None` for the map.
    pub fn fixed_body_len(self) -> Option<usize> {
        match self {
            Kind::Setpoint => Some(SETPOINT_BODY),
            Kind::Heartbeat => Some(HEARTBEAT_BODY),
            Kind::VehicleState => Some(VEHICLE_STATE_BODY),
            Kind::Trajectory => Some(TRAJECTORY_BODY),
            Kind::Supervisor => Some(SUPERVISOR_BODY),
            Kind::Map => None,
        }
    }

    /// A short name for messages.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Setpoint => "setpoint",
            Kind::Heartbeat => "heartbeat",
            Kind::VehicleState => "vehicle_state",
            Kind::Trajectory => "trajectory_setpoint",
            Kind::Supervisor => "supervisor_state",
            Kind::Map => "obstacle_map",
        }
    }
}

/// Why bytes are not a valid message. `Copy` data: building one allocates
/// nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireError {
    /// Fewer bytes than the header or the declared body needs.
    Truncated {
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// More bytes than any message can have.
    Oversize {
        /// Bytes given.
        got: usize,
    },
    /// The first two bytes are not [`MAGIC`].
    BadMagic,
    /// A version this build does not speak.
    Version(u8),
    /// An unknown kind byte.
    UnknownKind(u8),
    /// The kind is not the one expected on this key expression.
    WrongKind {
        /// The kind of the key expression.
        expected: Kind,
        /// The kind in the header.
        got: Kind,
    },
    /// The body length does not fit the kind (or trailing bytes follow).
    BodyLength {
        /// The message kind.
        kind: Kind,
        /// Body bytes given.
        got: usize,
    },
    /// A float field is NaN or infinite.
    NonFinite(&'static str),
    /// A field holds a value no sender produces (zero stamp, flag not 0/1,
    /// non-zero reserved bytes, count beyond the maximum).
    BadField(&'static str),
}

impl core::fmt::Display for WireError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WireError::Truncated { need, got } => {
                write!(f, "truncated message: {got} bytes, need {need}")
            }
            WireError::Oversize { got } => {
                write!(f, "oversize message: {got} bytes > {MAX_WIRE_BYTES}")
            }
            WireError::BadMagic => write!(f, "bad magic"),
            WireError::Version(v) => write!(f, "unsupported wire version {v} (this is {VERSION})"),
            WireError::UnknownKind(k) => write!(f, "unknown message kind {k}"),
            WireError::WrongKind { expected, got } => write!(
                f,
                "message kind {} on the key of {}",
                got.name(),
                expected.name()
            ),
            WireError::BodyLength { kind, got } => {
                write!(f, "{} body of {got} bytes", kind.name())
            }
            WireError::NonFinite(field) => write!(f, "non-finite {field}"),
            WireError::BadField(field) => write!(f, "invalid {field}"),
        }
    }
}

impl std::error::Error for WireError {}

/// The link header every message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The message kind.
    pub kind: Kind,
    /// The sender's random per-process session id (≠ 0).
    pub session: u64,
    /// Link sequence number of the sender's stream of this kind (from 1).
    pub seq: u64,
    /// The sender's CLOCK_MONOTONIC when it sent the message \[ns\].
    pub send_ns: u64,
}

/// The heartbeat body: the NTP-style exchange of [`crate::monitor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Heartbeat {
    /// Session id of the peer heartbeat echoed (0 = none received yet).
    pub echo_session: u64,
    /// `send_ns` of the peer heartbeat echoed, in the PEER's clock (t1) \[ns\].
    pub echo_send_ns: u64,
    /// How long the sender held that heartbeat: its send time of this one
    /// minus its receive time of the echoed one (t3 − t2) \[ns\].
    pub hold_ns: u64,
}

/// A decimated obstacle map (see [`crate::map`]): the features of an
/// `ObstacleMap` within the render range of the vehicle, thinned along each
/// wall, as i16 centimetres relative to `base_xy_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapMsg {
    /// `ObstacleMap::t_ns` (vehicle clock) \[ns\].
    pub t_ns: u64,
    /// `ObstacleMap::seq`.
    pub seq: u64,
    /// `ObstacleMap::scan_t_ns` (vehicle clock, 0 = none) \[ns\].
    pub scan_t_ns: u64,
    /// Reference point of the offsets: the vehicle's x-y when the map was
    /// decimated, NED \[m\].
    pub base_xy_m: [f64; 2],
    /// Entries of the source map (`ObstacleMap::n`).
    pub n_src: u16,
    /// Valid features of the source map (`ObstacleMap::n_valid`).
    pub n_valid_src: u16,
    /// Thinning distance used along walls \[mm\].
    pub spacing_mm: u16,
    /// Render range used around `base_xy_m` \[cm\].
    pub range_cm: u16,
    /// Entries used in `pts_cm`.
    pub count: u16,
    /// Features in scan order: (x, y) − base \[cm\]; [`MAP_BREAK`] in both
    /// coordinates = a break (no feature).
    pub pts_cm: [[i16; 2]; MAX_MAP_POINTS],
}

impl Default for MapMsg {
    fn default() -> Self {
        MapMsg {
            t_ns: 0,
            seq: 0,
            scan_t_ns: 0,
            base_xy_m: [0.0; 2],
            n_src: 0,
            n_valid_src: 0,
            spacing_mm: 0,
            range_cm: 0,
            count: 0,
            pts_cm: [[0; 2]; MAX_MAP_POINTS],
        }
    }
}

impl MapMsg {
    /// The used entries.
    pub fn points(&self) -> &[[i16; 2]] {
        &self.pts_cm[..(self.count as usize).min(MAX_MAP_POINTS)]
    }
    /// Encoded body size \[bytes\].
    pub fn body_len(&self) -> usize {
        MAP_BODY_FIXED + 4 * (self.count as usize).min(MAX_MAP_POINTS)
    }
}

/// A decoded message of any kind (for tests and tools; the bridge decodes
/// per kind without building this).
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// [`Kind::Setpoint`].
    Setpoint(JoystickSetpoint),
    /// [`Kind::Heartbeat`].
    Heartbeat(Heartbeat),
    /// [`Kind::VehicleState`].
    VehicleState(VehicleState),
    /// [`Kind::Trajectory`].
    Trajectory(TrajectorySetpoint),
    /// [`Kind::Supervisor`].
    Supervisor(SupervisorState),
    /// [`Kind::Map`].
    Map(Box<MapMsg>),
}

// ---------------------------------------------------------------- writing

struct W<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl W<'_> {
    #[inline]
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.pos..self.pos + b.len()].copy_from_slice(b);
        self.pos += b.len();
    }
    #[inline]
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    #[inline]
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    #[inline]
    fn i16(&mut self, v: i16) {
        self.bytes(&v.to_le_bytes());
    }
    #[inline]
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    #[inline]
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    #[inline]
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }
    #[inline]
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }
}

/// A buffer that holds any message.
pub type WireBuf = [u8; MAX_WIRE_BYTES];

fn write_header(w: &mut W<'_>, h: &Header, body_len: usize) {
    w.bytes(&MAGIC);
    w.u8(VERSION);
    w.u8(h.kind as u8);
    w.u16(body_len as u16);
    w.u16(0);
    w.u64(h.session);
    w.u64(h.seq);
    w.u64(h.send_ns);
}

/// Encodes a setpoint message into `buf`; returns its length. `h.kind` is
/// set to [`Kind::Setpoint`].
pub fn encode_setpoint(h: &Header, s: &JoystickSetpoint, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::Setpoint,
        ..*h
    };
    write_header(&mut w, &h, SETPOINT_BODY);
    w.u64(s.t_ns);
    w.u64(s.seq);
    w.f64s(&s.x_r_m);
    w.f64s(&s.xd_r_mps);
    w.f64s(&s.q_m);
    w.u8(s.in_sphere);
    w.u8(s.device_ok);
    w.pos
}

/// Encodes a heartbeat message into `buf`; returns its length.
pub fn encode_heartbeat(h: &Header, hb: &Heartbeat, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::Heartbeat,
        ..*h
    };
    write_header(&mut w, &h, HEARTBEAT_BODY);
    w.u64(hb.echo_session);
    w.u64(hb.echo_send_ns);
    w.u64(hb.hold_ns);
    w.pos
}

/// Encodes a vehicle-state message into `buf`; returns its length.
pub fn encode_vehicle_state(h: &Header, v: &VehicleState, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::VehicleState,
        ..*h
    };
    write_header(&mut w, &h, VEHICLE_STATE_BODY);
    w.u64(v.t_ns);
    w.u64(v.seq);
    w.f64s(&v.x_m);
    w.f64s(&v.v_mps);
    w.f64s(&v.q_wxyz);
    w.f64s(&v.omega_radps);
    w.u8(v.failsafe);
    w.pos
}

/// Encodes a trajectory-setpoint message into `buf`; returns its length.
pub fn encode_trajectory(h: &Header, s: &TrajectorySetpoint, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::Trajectory,
        ..*h
    };
    write_header(&mut w, &h, TRAJECTORY_BODY);
    w.u64(s.t_ns);
    w.u64(s.seq);
    w.u64(s.scan_t_ns);
    w.f64s(&s.x_d_m);
    w.f64s(&s.v_d_mps);
    w.f64s(&s.a_d_mps2);
    w.f64s(&s.v_ob_hat_mps);
    w.f64s(&s.xr_hat_m);
    w.f64s(&s.xr_hat_dot_mps);
    w.f64(s.yaw_d_rad);
    w.f64(s.yaw_rate_d_radps);
    w.u8(s.mode);
    w.u8(s.input_fault);
    w.pos
}

/// Encodes a supervisor-state message into `buf`; returns its length.
pub fn encode_supervisor(h: &Header, s: &SupervisorState, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::Supervisor,
        ..*h
    };
    write_header(&mut w, &h, SUPERVISOR_BODY);
    w.u64(s.t_ns);
    w.u64(s.seq);
    w.u8(s.mode);
    w.u8(s.alarm);
    w.u32(s.faults);
    w.u32(s.safe_hover_events);
    w.u64(s.mode_since_ns);
    w.pos
}

/// Encodes a map message into `buf`; returns its length (at most
/// [`MAX_WIRE_BYTES`]; a `count` beyond [`MAX_MAP_POINTS`] is clamped).
pub fn encode_map(h: &Header, m: &MapMsg, buf: &mut WireBuf) -> usize {
    let mut w = W { buf, pos: 0 };
    let h = Header {
        kind: Kind::Map,
        ..*h
    };
    let pts = m.points();
    write_header(&mut w, &h, MAP_BODY_FIXED + 4 * pts.len());
    w.u64(m.t_ns);
    w.u64(m.seq);
    w.u64(m.scan_t_ns);
    w.f64s(&m.base_xy_m);
    w.u16(m.n_src);
    w.u16(m.n_valid_src);
    w.u16(m.spacing_mm);
    w.u16(m.range_cm);
    w.u16(pts.len() as u16);
    w.u16(0);
    for p in pts {
        w.i16(p[0]);
        w.i16(p[1]);
    }
    w.pos
}

// ---------------------------------------------------------------- reading

struct R<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl R<'_> {
    // Callers check the total length first; every read is in bounds.
    #[inline]
    fn arr<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.buf[self.pos..self.pos + N]);
        self.pos += N;
        a
    }
    #[inline]
    fn u8(&mut self) -> u8 {
        self.arr::<1>()[0]
    }
    #[inline]
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.arr())
    }
    #[inline]
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.arr())
    }
    #[inline]
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.arr())
    }
    #[inline]
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.arr())
    }
    #[inline]
    fn f64(&mut self, name: &'static str) -> Result<f64, WireError> {
        let v = f64::from_le_bytes(self.arr());
        if v.is_finite() {
            Ok(v)
        } else {
            Err(WireError::NonFinite(name))
        }
    }
    #[inline]
    fn f64s<const N: usize>(&mut self, name: &'static str) -> Result<[f64; N], WireError> {
        let mut a = [0.0; N];
        for x in a.iter_mut() {
            *x = self.f64(name)?;
        }
        Ok(a)
    }
    fn stamp(&mut self, name: &'static str) -> Result<u64, WireError> {
        match self.u64() {
            0 => Err(WireError::BadField(name)),
            v => Ok(v),
        }
    }
    fn flag(&mut self, name: &'static str) -> Result<u8, WireError> {
        match self.u8() {
            v @ (0 | 1) => Ok(v),
            _ => Err(WireError::BadField(name)),
        }
    }
}

/// Decodes and checks the header; returns it and the body (exactly the
/// declared body length, which must be the whole rest of `buf`).
pub fn decode_header(buf: &[u8]) -> Result<(Header, &[u8]), WireError> {
    if buf.len() > MAX_WIRE_BYTES {
        return Err(WireError::Oversize { got: buf.len() });
    }
    if buf.len() < HEADER_LEN {
        return Err(WireError::Truncated {
            need: HEADER_LEN,
            got: buf.len(),
        });
    }
    let mut r = R { buf, pos: 0 };
    if r.arr::<2>() != MAGIC {
        return Err(WireError::BadMagic);
    }
    let version = r.u8();
    if version != VERSION {
        return Err(WireError::Version(version));
    }
    let kind_byte = r.u8();
    let kind = Kind::from_u8(kind_byte).ok_or(WireError::UnknownKind(kind_byte))?;
    let body_len = r.u16() as usize;
    if r.u16() != 0 {
        return Err(WireError::BadField("reserved header bytes"));
    }
    let session = r.u64();
    let seq = r.u64();
    let send_ns = r.u64();
    if session == 0 {
        return Err(WireError::BadField("session id"));
    }
    if seq == 0 {
        return Err(WireError::BadField("link sequence number"));
    }
    if send_ns == 0 {
        return Err(WireError::BadField("send time"));
    }
    let need = HEADER_LEN + body_len;
    if buf.len() < need {
        return Err(WireError::Truncated {
            need,
            got: buf.len(),
        });
    }
    let body = &buf[HEADER_LEN..];
    let ok_len = match kind.fixed_body_len() {
        Some(n) => body_len == n,
        None => (MAP_BODY_FIXED..=MAP_BODY_MAX).contains(&body_len),
    };
    if !ok_len || body.len() != body_len {
        return Err(WireError::BodyLength {
            kind,
            got: body.len(),
        });
    }
    Ok((
        Header {
            kind,
            session,
            seq,
            send_ns,
        },
        body,
    ))
}

/// [`decode_header`], and the kind must be `expected` (the kind of the key
/// expression the bytes arrived on).
pub fn decode_header_of(buf: &[u8], expected: Kind) -> Result<(Header, &[u8]), WireError> {
    let (h, body) = decode_header(buf)?;
    if h.kind != expected {
        return Err(WireError::WrongKind {
            expected,
            got: h.kind,
        });
    }
    Ok((h, body))
}

fn check_len(body: &[u8], kind: Kind, n: usize) -> Result<(), WireError> {
    if body.len() == n {
        Ok(())
    } else {
        Err(WireError::BodyLength {
            kind,
            got: body.len(),
        })
    }
}

/// Decodes a setpoint body.
pub fn decode_setpoint(body: &[u8]) -> Result<JoystickSetpoint, WireError> {
    check_len(body, Kind::Setpoint, SETPOINT_BODY)?;
    let mut r = R { buf: body, pos: 0 };
    Ok(JoystickSetpoint {
        t_ns: r.stamp("setpoint t_ns")?,
        seq: r.u64(),
        x_r_m: r.f64s("x_r_m")?,
        xd_r_mps: r.f64s("xd_r_mps")?,
        q_m: r.f64s("q_m")?,
        in_sphere: r.flag("in_sphere")?,
        device_ok: r.flag("device_ok")?,
        _pad: [0; 6],
    })
}

/// Decodes a heartbeat body.
pub fn decode_heartbeat(body: &[u8]) -> Result<Heartbeat, WireError> {
    check_len(body, Kind::Heartbeat, HEARTBEAT_BODY)?;
    let mut r = R { buf: body, pos: 0 };
    Ok(Heartbeat {
        echo_session: r.u64(),
        echo_send_ns: r.u64(),
        hold_ns: r.u64(),
    })
}

/// Decodes a vehicle-state body.
pub fn decode_vehicle_state(body: &[u8]) -> Result<VehicleState, WireError> {
    check_len(body, Kind::VehicleState, VEHICLE_STATE_BODY)?;
    let mut r = R { buf: body, pos: 0 };
    Ok(VehicleState {
        t_ns: r.stamp("vehicle state t_ns")?,
        seq: r.u64(),
        x_m: r.f64s("x_m")?,
        v_mps: r.f64s("v_mps")?,
        q_wxyz: r.f64s("q_wxyz")?,
        omega_radps: r.f64s("omega_radps")?,
        failsafe: r.flag("failsafe")?,
        _pad: [0; 7],
    })
}

/// Decodes a trajectory-setpoint body.
pub fn decode_trajectory(body: &[u8]) -> Result<TrajectorySetpoint, WireError> {
    check_len(body, Kind::Trajectory, TRAJECTORY_BODY)?;
    let mut r = R { buf: body, pos: 0 };
    Ok(TrajectorySetpoint {
        t_ns: r.stamp("trajectory t_ns")?,
        seq: r.u64(),
        scan_t_ns: r.u64(),
        x_d_m: r.f64s("x_d_m")?,
        v_d_mps: r.f64s("v_d_mps")?,
        a_d_mps2: r.f64s("a_d_mps2")?,
        v_ob_hat_mps: r.f64s("v_ob_hat_mps")?,
        xr_hat_m: r.f64s("xr_hat_m")?,
        xr_hat_dot_mps: r.f64s("xr_hat_dot_mps")?,
        yaw_d_rad: r.f64("yaw_d_rad")?,
        yaw_rate_d_radps: r.f64("yaw_rate_d_radps")?,
        mode: r.u8(),
        input_fault: r.flag("input_fault")?,
        _pad: [0; 6],
    })
}

/// Decodes a supervisor-state body.
pub fn decode_supervisor(body: &[u8]) -> Result<SupervisorState, WireError> {
    check_len(body, Kind::Supervisor, SUPERVISOR_BODY)?;
    let mut r = R { buf: body, pos: 0 };
    Ok(SupervisorState {
        t_ns: r.stamp("supervisor t_ns")?,
        seq: r.u64(),
        mode: r.u8(),
        alarm: r.flag("alarm")?,
        _pad: [0; 6],
        faults: r.u32(),
        safe_hover_events: r.u32(),
        mode_since_ns: r.u64(),
    })
}

/// Decodes a map body into `out` (no allocation).
pub fn decode_map_into(body: &[u8], out: &mut MapMsg) -> Result<(), WireError> {
    if body.len() < MAP_BODY_FIXED {
        return Err(WireError::BodyLength {
            kind: Kind::Map,
            got: body.len(),
        });
    }
    let mut r = R { buf: body, pos: 0 };
    let t_ns = r.stamp("map t_ns")?;
    let seq = r.u64();
    let scan_t_ns = r.u64();
    let base_xy_m = r.f64s::<2>("map base_xy_m")?;
    let n_src = r.u16();
    let n_valid_src = r.u16();
    let spacing_mm = r.u16();
    let range_cm = r.u16();
    let count = r.u16();
    if r.u16() != 0 {
        return Err(WireError::BadField("map reserved bytes"));
    }
    if count as usize > MAX_MAP_POINTS {
        return Err(WireError::BadField("map count"));
    }
    if n_src as usize > ipc_types::MAX_BEAMS || n_valid_src > n_src {
        return Err(WireError::BadField("map source counts"));
    }
    if body.len() != MAP_BODY_FIXED + 4 * count as usize {
        return Err(WireError::BodyLength {
            kind: Kind::Map,
            got: body.len(),
        });
    }
    for i in 0..count as usize {
        let x = r.i16();
        let y = r.i16();
        if (x == MAP_BREAK) != (y == MAP_BREAK) {
            return Err(WireError::BadField("map point (half a break marker)"));
        }
        out.pts_cm[i] = [x, y];
    }
    out.t_ns = t_ns;
    out.seq = seq;
    out.scan_t_ns = scan_t_ns;
    out.base_xy_m = base_xy_m;
    out.n_src = n_src;
    out.n_valid_src = n_valid_src;
    out.spacing_mm = spacing_mm;
    out.range_cm = range_cm;
    out.count = count;
    Ok(())
}

/// Decodes a whole message of any kind (allocates for a map; for tests and
/// tools).
pub fn decode(buf: &[u8]) -> Result<(Header, Message), WireError> {
    let (h, body) = decode_header(buf)?;
    let m = match h.kind {
        Kind::Setpoint => Message::Setpoint(decode_setpoint(body)?),
        Kind::Heartbeat => Message::Heartbeat(decode_heartbeat(body)?),
        Kind::VehicleState => Message::VehicleState(decode_vehicle_state(body)?),
        Kind::Trajectory => Message::Trajectory(decode_trajectory(body)?),
        Kind::Supervisor => Message::Supervisor(decode_supervisor(body)?),
        Kind::Map => {
            let mut m = Box::<MapMsg>::default();
            decode_map_into(body, &mut m)?;
            Message::Map(m)
        }
    };
    Ok((h, m))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr() -> Header {
        Header {
            kind: Kind::Setpoint,
            session: 0xDEAD_BEEF_1234_5678,
            seq: 42,
            send_ns: 1_000_000_123,
        }
    }

    fn setpoint() -> JoystickSetpoint {
        JoystickSetpoint {
            t_ns: 999_000_000,
            seq: 7,
            x_r_m: [1.0, -2.5, -1.25],
            xd_r_mps: [0.1, 0.2, -0.3],
            q_m: [0.01, -0.02, 0.003],
            in_sphere: 1,
            device_ok: 1,
            _pad: [0; 6],
        }
    }

    fn vehicle() -> VehicleState {
        VehicleState {
            t_ns: 5,
            seq: 6,
            x_m: [1.0, 2.0, -3.0],
            v_mps: [0.5, 0.0, -0.1],
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_radps: [0.01, 0.02, 0.03],
            failsafe: 1,
            _pad: [0; 7],
        }
    }

    fn trajectory() -> TrajectorySetpoint {
        TrajectorySetpoint {
            t_ns: 11,
            seq: 12,
            scan_t_ns: 13,
            x_d_m: [1.0, 2.0, 3.0],
            v_d_mps: [4.0, 5.0, 6.0],
            a_d_mps2: [7.0, 8.0, 9.0],
            v_ob_hat_mps: [0.1, 0.2, 0.3],
            xr_hat_m: [1.5, 2.5, 3.5],
            xr_hat_dot_mps: [0.0; 3],
            yaw_d_rad: 0.7,
            yaw_rate_d_radps: -0.1,
            mode: 1,
            input_fault: 1,
            _pad: [0; 6],
        }
    }

    fn supervisor() -> SupervisorState {
        SupervisorState {
            t_ns: 21,
            seq: 22,
            mode: 2,
            alarm: 1,
            _pad: [0; 6],
            faults: 0x1001,
            safe_hover_events: 3,
            mode_since_ns: 20,
        }
    }

    fn map(count: u16) -> MapMsg {
        let mut m = MapMsg {
            t_ns: 31,
            seq: 32,
            scan_t_ns: 30,
            base_xy_m: [10.0, -5.0],
            n_src: 1081,
            n_valid_src: 1000,
            spacing_mm: 100,
            range_cm: 500,
            count,
            ..MapMsg::default()
        };
        for i in 0..count as usize {
            m.pts_cm[i] = if i % 17 == 5 {
                [MAP_BREAK, MAP_BREAK]
            } else {
                [i as i16 * 3 - 300, 250 - i as i16]
            };
        }
        m
    }

    #[test]
    fn every_kind_round_trips() {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let h = hdr();

        let n = encode_setpoint(&h, &setpoint(), &mut buf);
        assert_eq!(n, HEADER_LEN + SETPOINT_BODY);
        let (hh, m) = decode(&buf[..n]).unwrap();
        assert_eq!(
            hh,
            Header {
                kind: Kind::Setpoint,
                ..h
            }
        );
        assert_eq!(m, Message::Setpoint(setpoint()));

        let hb = Heartbeat {
            echo_session: 9,
            echo_send_ns: 8,
            hold_ns: 7,
        };
        let n = encode_heartbeat(&h, &hb, &mut buf);
        let (hh, m) = decode(&buf[..n]).unwrap();
        assert_eq!(hh.kind, Kind::Heartbeat);
        assert_eq!(m, Message::Heartbeat(hb));

        let n = encode_vehicle_state(&h, &vehicle(), &mut buf);
        assert_eq!(
            decode(&buf[..n]).unwrap().1,
            Message::VehicleState(vehicle())
        );
        let n = encode_trajectory(&h, &trajectory(), &mut buf);
        assert_eq!(
            decode(&buf[..n]).unwrap().1,
            Message::Trajectory(trajectory())
        );
        let n = encode_supervisor(&h, &supervisor(), &mut buf);
        assert_eq!(
            decode(&buf[..n]).unwrap().1,
            Message::Supervisor(supervisor())
        );

        for count in [0u16, 1, 100, MAX_MAP_POINTS as u16] {
            let m = map(count);
            let n = encode_map(&h, &m, &mut buf);
            assert_eq!(n, HEADER_LEN + m.body_len());
            assert_eq!(decode(&buf[..n]).unwrap().1, Message::Map(Box::new(m)));
        }
    }

    #[test]
    fn the_largest_message_fits_one_datagram() {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let n = encode_map(&hdr(), &map(MAX_MAP_POINTS as u16), &mut buf);
        assert_eq!(n, MAX_WIRE_BYTES);
        // Zenoh's mixed-reliability datagram batch is 1150 bytes: keep > 100
        // bytes for its frame, push header and key expression.
        const _: () = assert!(MAX_WIRE_BYTES + 100 < 1150);
        // a count beyond the maximum is clamped, never written past the buffer
        let mut big = map(MAX_MAP_POINTS as u16);
        big.count = u16::MAX;
        assert_eq!(encode_map(&hdr(), &big, &mut buf), MAX_WIRE_BYTES);
    }

    #[test]
    fn every_truncation_is_an_error() {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let lens = [
            encode_setpoint(&hdr(), &setpoint(), &mut buf.clone()),
            encode_vehicle_state(&hdr(), &vehicle(), &mut buf.clone()),
            encode_map(&hdr(), &map(50), &mut buf.clone()),
        ];
        let n = encode_setpoint(&hdr(), &setpoint(), &mut buf);
        assert_eq!(n, lens[0]);
        for k in 0..n {
            assert!(decode(&buf[..k]).is_err(), "{k} bytes accepted");
        }
        let n = encode_map(&hdr(), &map(50), &mut buf);
        for k in 0..n {
            assert!(decode(&buf[..k]).is_err(), "{k} map bytes accepted");
        }
        // trailing garbage is not accepted either
        let mut long = [0u8; MAX_WIRE_BYTES];
        let n = encode_setpoint(&hdr(), &setpoint(), &mut long);
        assert!(matches!(
            decode(&long[..n + 1]),
            Err(WireError::BodyLength { .. })
        ));
    }

    #[test]
    fn header_corruption_is_an_error() {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let n = encode_setpoint(&hdr(), &setpoint(), &mut buf);
        let bad = |i: usize, v: u8| {
            let mut b = buf;
            b[i] = v;
            decode(&b[..n]).unwrap_err()
        };
        assert_eq!(bad(0, b'X'), WireError::BadMagic);
        assert_eq!(bad(2, 2), WireError::Version(2));
        assert_eq!(bad(2, 0), WireError::Version(0));
        assert_eq!(bad(3, 0), WireError::UnknownKind(0));
        assert_eq!(bad(3, 99), WireError::UnknownKind(99));
        // a heartbeat kind byte with a setpoint-size body
        assert!(matches!(bad(3, 2), WireError::BodyLength { .. }));
        assert!(matches!(bad(4, 200), WireError::Truncated { .. }));
        assert!(matches!(bad(6, 1), WireError::BadField(_)));
        // zero session, seq and send time
        let mut z = buf;
        z[8..16].fill(0);
        assert_eq!(
            decode(&z[..n]).unwrap_err(),
            WireError::BadField("session id")
        );
        let mut z = buf;
        z[16..24].fill(0);
        assert!(matches!(decode(&z[..n]), Err(WireError::BadField(_))));
        let mut z = buf;
        z[24..32].fill(0);
        assert!(matches!(decode(&z[..n]), Err(WireError::BadField(_))));
        // oversize
        let huge = [0u8; MAX_WIRE_BYTES + 1];
        assert_eq!(
            decode(&huge).unwrap_err(),
            WireError::Oversize {
                got: MAX_WIRE_BYTES + 1
            }
        );
        // wrong kind for the key
        assert_eq!(
            decode_header_of(&buf[..n], Kind::Heartbeat).unwrap_err(),
            WireError::WrongKind {
                expected: Kind::Heartbeat,
                got: Kind::Setpoint
            }
        );
        assert!(decode_header_of(&buf[..n], Kind::Setpoint).is_ok());
    }

    #[test]
    fn non_finite_and_bad_fields_are_errors() {
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut s = setpoint();
            s.xd_r_mps[1] = v;
            let n = encode_setpoint(&hdr(), &s, &mut buf);
            assert_eq!(
                decode(&buf[..n]).unwrap_err(),
                WireError::NonFinite("xd_r_mps")
            );
            let mut t = trajectory();
            t.yaw_d_rad = v;
            let n = encode_trajectory(&hdr(), &t, &mut buf);
            assert_eq!(
                decode(&buf[..n]).unwrap_err(),
                WireError::NonFinite("yaw_d_rad")
            );
            let mut x = vehicle();
            x.q_wxyz[3] = v;
            let n = encode_vehicle_state(&hdr(), &x, &mut buf);
            assert!(matches!(decode(&buf[..n]), Err(WireError::NonFinite(_))));
            let mut m = map(3);
            m.base_xy_m[0] = v;
            let n = encode_map(&hdr(), &m, &mut buf);
            assert!(matches!(decode(&buf[..n]), Err(WireError::NonFinite(_))));
        }
        let mut s = setpoint();
        s.device_ok = 2;
        let n = encode_setpoint(&hdr(), &s, &mut buf);
        assert_eq!(
            decode(&buf[..n]).unwrap_err(),
            WireError::BadField("device_ok")
        );
        let mut s = setpoint();
        s.t_ns = 0;
        let n = encode_setpoint(&hdr(), &s, &mut buf);
        assert!(matches!(decode(&buf[..n]), Err(WireError::BadField(_))));
        // half a break marker
        let mut m = map(3);
        m.pts_cm[1] = [MAP_BREAK, 5];
        let n = encode_map(&hdr(), &m, &mut buf);
        assert!(matches!(decode(&buf[..n]), Err(WireError::BadField(_))));
        // a declared count that disagrees with the body
        let m = map(10);
        let n = encode_map(&hdr(), &m, &mut buf);
        let mut b = buf;
        b[HEADER_LEN + 48..HEADER_LEN + 50].copy_from_slice(&11u16.to_le_bytes());
        assert!(decode(&b[..n]).is_err());
        // a count beyond the maximum
        let mut b = buf;
        b[HEADER_LEN + 48..HEADER_LEN + 50].copy_from_slice(&1000u16.to_le_bytes());
        assert!(decode(&b[..n]).is_err());
    }

    #[test]
    fn random_bytes_never_panic() {
        // xorshift: deterministic noise, including valid headers with
        // random bodies
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut buf: WireBuf = [0; MAX_WIRE_BYTES];
        let template = encode_map(&hdr(), &map(100), &mut buf);
        for i in 0..20_000 {
            let len = (next() as usize) % (MAX_WIRE_BYTES + 8);
            let mut b = vec![0u8; len];
            for v in b.iter_mut() {
                *v = next() as u8;
            }
            if i % 2 == 0 && len >= HEADER_LEN {
                // keep a plausible header so the body decoders run
                b[..8].copy_from_slice(&buf[..8]);
                b[3] = (next() % 7) as u8;
                let body = (len - HEADER_LEN) as u16;
                b[4..6].copy_from_slice(&body.to_le_bytes());
            }
            let _ = decode(&b);
        }
        assert!(template > 0);
    }

    #[test]
    fn kinds_index_and_names() {
        for (i, k) in Kind::ALL.iter().enumerate() {
            assert_eq!(k.index(), i);
            assert_eq!(Kind::from_u8(*k as u8), Some(*k));
        }
        assert_eq!(Kind::from_u8(0), None);
        assert_eq!(Kind::from_u8(7), None);
    }
}
