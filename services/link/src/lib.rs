#![warn(missing_docs)]
//! The ground station ↔ vehicle WiFi link (issue 6).
//!
//! Each host has its own iceoryx2 domain; a `link` process on each side
//! bridges a declared set of topics over Zenoh (QUIC with TLS 1.3 and
//! mutual authentication, an access-control list, best-effort traffic over
//! QUIC datagrams):
//!
//! - `haptop-gs-link` (ground domain): every new `JoystickSetpoint` up; the
//!   feedback (`VehicleState`, `TrajectorySetpoint`, `SupervisorState`,
//!   decimated `ObstacleMap`) down, every `t_ns` mapped into the ground
//!   clock; `LinkState` (side GROUND) at 50 Hz.
//! - `haptop-uav-link` (vehicle domain): setpoints validated, freshness-
//!   and replay-guarded, published with the ground production time mapped
//!   into the vehicle clock; the feedback sent down; `LinkState` (side
//!   VEHICLE) at 50 Hz.
//!
//! The pure parts, each unit-tested:
//! - [`wire`]: the versioned little-endian codec with the link header
//!   (session id, per-stream sequence number, send time);
//! - [`map`]: obstacle-map decimation to one datagram;
//! - [`monitor`]: heartbeats, NTP clock sync with a min-RTT filter, loss,
//!   jitter, latency → `LinkState`;
//! - [`guard`]: replay and freshness guard;
//! - [`step`]: the decisions of each end as pure steps (what is published of
//!   what arrives, what is sent of this host's samples, the fault bits),
//!   which the shell and the in-process flight both call;
//! - [`streams`]: key expressions, kinds, priorities, identities;
//! - [`keys`]: credentials (`haptop keys`), the key-permission check;
//! - [`zconfig`]: the Zenoh configuration and ACL of each side;
//! - [`config`]: the `[link]` section of the host file.
//!
//! The I/O: [`ring`] (Zenoh callback → bridge thread) and [`shell`] (the
//! two processes). See `README.md` for topics, rates, sizes, QoS and the
//! security model.

pub mod config;
pub mod guard;
pub mod keys;
pub mod map;
pub mod monitor;
pub mod ring;
pub mod shell;
pub mod step;
pub mod streams;
pub mod wire;
pub mod zconfig;

pub use streams::{down_all, ground_cn, up_all, vehicle_cn, Stream};
