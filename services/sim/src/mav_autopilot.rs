//! The LL autopilot as a MAVLink 2 device: the emulator the flight software
//! talks to over a serial line (a pseudo-terminal) exactly as it talks to a
//! PX4-class flight controller.
//!
//! It runs the LL laws (19)(17)(16) of [`Autopilot`] and the vehicle physics
//! (2) of [`Vehicle`] (not reimplemented here) and speaks, signed:
//!
//! - out: `ATTITUDE_QUATERNION` + `LOCAL_POSITION_NED` every
//!   `stream_period_s` (200 Hz) with the same `time_boot_ms`, `HEARTBEAT` at
//!   1 Hz and at once on a mode change (PX4 encoding: main mode OFFBOARD while
//!   targets arrive, AUTO/LOITER while the failsafe holds), `TIMESYNC`
//!   answers (`tc1` = boot time \[ns\]);
//! - in: `SET_ATTITUDE_TARGET` → [`Autopilot::set_target`] with the thrust
//!   `T = thrust / hover_thrust_norm · m g` \[N\] (the inverse of the
//!   controller's normalisation), `TIMESYNC` requests, `HEARTBEAT`.
//!
//! Every received frame goes through [`mavlink_link::codec::Endpoint`]:
//! unsigned, badly signed, replayed and corrupted frames are dropped and
//! counted. The offboard-loss failsafe is the autopilot's own: no valid
//! target for longer than `offboard_timeout_s` (0.5 s) → level hover at the
//! position where it engaged.
//!
//! [`MavAutopilot`] is the byte-level emulator with an explicit clock (the
//! in-process and multi-process simulators drive it); [`serve_autopilot`]
//! puts it on a pseudo-terminal for `haptop emulate autopilot --link PATH`.

use crate::autopilot::{Autopilot, AutopilotParams};
use crate::vehicle::{Vehicle, VehicleParams};
use haptop_core::{check_range, G_MPS2};
use mavlink_link::codec::{Endpoint, EndpointConfig, Msg, RxCounters, RxFrame};
/// The signing-key file functions, for the shells that start this emulator
/// (`haptop emulate autopilot`, the flight's device set-up).
pub use mavlink_link::key::{load_key, write_key_file};
use mavlink_link::link::{
    px4_custom_mode, PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD, PX4_SUB_MODE_AUTO_LOITER,
};
use mavlink_link::mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot as MavAutopilotKind, MavModeFlag, MavState, MavType,
    ATTITUDE_QUATERNION_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, SET_ATTITUDE_TARGET_DATA,
    TIMESYNC_DATA,
};
use mavlink_link::pty::Pty;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Parameters of the MAVLink side of the emulated autopilot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MavAutopilotParams {
    /// Own MAVLink system id \[1\]. Range 1..=255. Default 1.
    pub system_id: u8,
    /// Own MAVLink component id \[1\]. Range 1..=255. Default 1
    /// (`MAV_COMP_ID_AUTOPILOT1`).
    pub component_id: u8,
    /// Signing link id of outgoing frames \[1\]. Range 0..=255. Default 0.
    pub signing_link_id: u8,
    /// Period of the ATTITUDE_QUATERNION + LOCAL_POSITION_NED stream \[s\].
    /// Range \[0.001, 1\]. Default 0.005 (200 Hz, the controller's rate).
    pub stream_period_s: f64,
    /// HEARTBEAT period \[s\]. Range \[0.1, 5\]. Default 1.0.
    pub heartbeat_period_s: f64,
    /// Normalised thrust at hover \[1\]: `T = thrust / hover_thrust_norm · m g`.
    /// Range \[0.05, 0.95\]. Default 0.5. Must equal the controller's
    /// `hover_thrust_norm` (PX4: `MPC_THR_HOVER`).
    pub hover_thrust_norm: f64,
}

impl Default for MavAutopilotParams {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            signing_link_id: 0,
            stream_period_s: 0.005,
            heartbeat_period_s: 1.0,
            hover_thrust_norm: 0.5,
        }
    }
}

impl MavAutopilotParams {
    /// Rejects non-finite and out-of-range values, naming the field and its
    /// allowed range.
    pub fn validate(&self) -> Result<(), String> {
        if self.system_id == 0 {
            return Err("system_id = 0 is out of range: allowed 1..=255".into());
        }
        if self.component_id == 0 {
            return Err("component_id = 0 is out of range: allowed 1..=255".into());
        }
        check_range("stream_period_s", self.stream_period_s, 0.001, 1.0, "s")?;
        check_range("heartbeat_period_s", self.heartbeat_period_s, 0.1, 5.0, "s")?;
        check_range("hover_thrust_norm", self.hover_thrust_norm, 0.05, 0.95, "")?;
        Ok(())
    }
}

/// A SET_ATTITUDE_TARGET the emulator accepted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReceivedTarget {
    /// Emulator time of arrival \[s\].
    pub t_s: f64,
    /// Attitude as received, body FRD → NED (w, x, y, z), f32 widened.
    pub q_wxyz: [f64; 4],
    /// Normalised thrust as received \[1\].
    pub thrust_norm: f64,
    /// Thrust given to the autopilot, `thrust_norm / hover_thrust_norm · m g` \[N\].
    pub thrust_n: f64,
}

/// One state sample as it was put on the wire (f32, as MAVLink carries it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamedState {
    /// Boot time of the sample \[ms\].
    pub time_boot_ms: u32,
    /// Position, NED \[m\].
    pub x_m: [f32; 3],
    /// Velocity, NED \[m/s\].
    pub v_mps: [f32; 3],
    /// Attitude, body FRD → NED (w, x, y, z).
    pub q_wxyz: [f32; 4],
    /// Body rates, FRD \[rad/s\].
    pub omega_radps: [f32; 3],
}

/// What the emulator did with the authentic frames it received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmuCounters {
    /// SET_ATTITUDE_TARGETs given to the autopilot.
    pub targets_accepted: u64,
    /// SET_ATTITUDE_TARGETs refused: addressed to another system/component,
    /// attitude or throttle marked ignored, body-thrust mode, non-finite or
    /// zero quaternion, thrust outside \[0, 1\].
    pub targets_rejected: u64,
    /// TIMESYNC requests answered.
    pub timesync_answered: u64,
    /// HEARTBEATs received.
    pub heartbeats: u64,
}

/// Boot time \[ms\] of emulator time `t_s` \[s\] (floor, saturating).
fn boot_ms(t_s: f64) -> u32 {
    let ms = (t_s * 1000.0 + 1e-6).floor();
    if ms.is_finite() && ms > 0.0 {
        ms.min(f64::from(u32::MAX)) as u32
    } else {
        0
    }
}

/// The emulated autopilot with its vehicle, at the byte level.
pub struct MavAutopilot {
    /// MAVLink parameters.
    pub params: MavAutopilotParams,
    /// The simulated vehicle (2).
    pub vehicle: Vehicle,
    /// The LL autopilot (19)(17)(16) with its offboard-loss failsafe.
    pub autopilot: Autopilot,
    ep: Endpoint,
    t_s: f64,
    next_stream_s: f64,
    next_hb_s: f64,
    hb_failsafe: bool,
    counters: EmuCounters,
    last_target: Option<ReceivedTarget>,
    last_streamed: Option<StreamedState>,
    t_companion_hb_s: Option<f64>,
    /// The state stream is off (the `autopilot_silent` fault).
    state_silent: bool,
    /// State samples not sent while silent.
    states_suppressed: u64,
}

impl MavAutopilot {
    /// A vehicle hovering at `x0_m` (NED) with yaw `yaw0_rad`, its autopilot
    /// holding position until the first target. `key = None`: unsigned
    /// (bench only). `sign_base_10us`: signing timestamp at emulator time 0.
    /// Validates every parameter set.
    pub fn new(
        params: MavAutopilotParams,
        vehicle: VehicleParams,
        autopilot: AutopilotParams,
        x0_m: [f64; 3],
        yaw0_rad: f64,
        key: Option<[u8; 32]>,
        sign_base_10us: u64,
    ) -> Result<Self, String> {
        params.validate()?;
        vehicle.validate()?;
        autopilot.validate()?;
        Ok(Self {
            ep: Endpoint::new(
                EndpointConfig {
                    system_id: params.system_id,
                    component_id: params.component_id,
                    link_id: params.signing_link_id,
                },
                key,
                sign_base_10us,
            ),
            params,
            vehicle: Vehicle::new(vehicle, x0_m, yaw0_rad),
            autopilot: Autopilot::new(autopilot, &vehicle),
            t_s: 0.0,
            next_stream_s: 0.0,
            next_hb_s: 0.0,
            hb_failsafe: true,
            counters: EmuCounters::default(),
            last_target: None,
            last_streamed: None,
            t_companion_hb_s: None,
            state_silent: false,
            states_suppressed: 0,
        })
    }

    /// Emulator time of the vehicle state \[s\].
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// Receive counters of the link (frames ok, bad CRC, unsigned, bad
    /// signature, replayed, parse errors, garbage bytes).
    pub fn rx_counters(&self) -> RxCounters {
        self.ep.counters
    }

    /// What was done with the authentic frames.
    pub fn counters(&self) -> EmuCounters {
        self.counters
    }

    /// The last accepted attitude target.
    pub fn last_target(&self) -> Option<&ReceivedTarget> {
        self.last_target.as_ref()
    }

    /// The last state sample streamed.
    pub fn last_streamed(&self) -> Option<&StreamedState> {
        self.last_streamed.as_ref()
    }

    /// Emulator time of the last companion HEARTBEAT \[s\].
    pub fn companion_heartbeat_s(&self) -> Option<f64> {
        self.t_companion_hb_s
    }

    /// Turns the state stream (ATTITUDE_QUATERNION, LOCAL_POSITION_NED) off
    /// or back on: the scenario fault `autopilot_silent`. The autopilot keeps
    /// flying, taking targets, answering TIMESYNC and sending its HEARTBEAT;
    /// only its state stops reaching the companion.
    pub fn set_state_silent(&mut self, silent: bool) {
        self.state_silent = silent;
    }

    /// Whether the state stream is off ([`MavAutopilot::set_state_silent`]).
    pub fn state_silent(&self) -> bool {
        self.state_silent
    }

    /// State samples the stream skipped while silent.
    pub fn states_suppressed(&self) -> u64 {
        self.states_suppressed
    }

    /// True while the offboard-loss failsafe holds the vehicle.
    pub fn failsafe_active(&self) -> bool {
        self.autopilot.failsafe_active()
    }

    /// Feeds bytes from the companion that arrived at emulator time `t_s`:
    /// valid SET_ATTITUDE_TARGETs (the attitude and thrust of Eq. (18)) reach
    /// [`Autopilot::set_target`], the target of Eq. (19); TIMESYNC
    /// requests are answered. No heap allocation.
    pub fn receive(&mut self, t_s: f64, bytes: &[u8]) {
        self.receive_observed(t_s, bytes, |_| {});
    }

    /// [`MavAutopilot::receive`], calling `on_target` for every target given
    /// to the autopilot. No heap allocation.
    pub fn receive_observed(
        &mut self,
        t_s: f64,
        bytes: &[u8],
        mut on_target: impl FnMut(&ReceivedTarget),
    ) {
        let mut rest = bytes;
        loop {
            let n = self.ep.push(rest);
            rest = &rest[n..];
            while let Some(f) = self.ep.next_frame() {
                if self.handle(t_s, f) {
                    if let Some(t) = self.last_target.as_ref() {
                        on_target(t);
                    }
                }
            }
            if rest.is_empty() {
                break;
            }
        }
    }

    /// Returns true when a target was accepted.
    fn handle(&mut self, t_s: f64, f: RxFrame) -> bool {
        match f.msg {
            Msg::SetAttitudeTarget(m) => return self.on_target(t_s, &m),
            Msg::Timesync(m) if m.tc1 == 0 => {
                let now_ns = (t_s.max(0.0) * 1e9) as u64;
                let reply = TIMESYNC_DATA {
                    tc1: (now_ns.min(i64::MAX as u64) as i64).max(1),
                    ts1: m.ts1,
                };
                self.ep.send(now_ns, &reply);
                self.counters.timesync_answered += 1;
            }
            Msg::Heartbeat(_) => {
                self.counters.heartbeats += 1;
                self.t_companion_hb_s = Some(t_s);
            }
            _ => {}
        }
        false
    }

    fn on_target(&mut self, t_s: f64, m: &SET_ATTITUDE_TARGET_DATA) -> bool {
        let own = |id: u8, mine: u8| id == 0 || id == mine;
        let unsupported = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET;
        let q = m.q.map(f64::from);
        let qn = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let thrust = f64::from(m.thrust);
        let ok = own(m.target_system, self.params.system_id)
            && own(m.target_component, self.params.component_id)
            && !m.type_mask.intersects(unsupported)
            && qn.is_finite()
            && qn > 1e-6
            && thrust.is_finite()
            && (0.0..=1.0).contains(&thrust);
        if !ok {
            self.counters.targets_rejected += 1;
            return false;
        }
        let thrust_n =
            thrust / self.params.hover_thrust_norm * self.vehicle.params.mass_kg * G_MPS2;
        self.autopilot.set_target(t_s, q, thrust_n);
        self.counters.targets_accepted += 1;
        self.last_target = Some(ReceivedTarget {
            t_s,
            q_wxyz: q,
            thrust_norm: thrust,
            thrust_n,
        });
        true
    }

    /// One step of the LL autopilot, Eq. (19)(17)(16), and the physics,
    /// Eq. (2), from `t_s` to `t_s + dt_s` under `wind_mps` (NED), then
    /// what is due on the wire at
    /// `t_s + dt_s`: the state stream, the HEARTBEAT (also at once when the
    /// failsafe engages or ends). No heap allocation.
    pub fn step(&mut self, t_s: f64, dt_s: f64, wind_mps: [f64; 3]) {
        let w = self.autopilot.step(t_s, &self.vehicle.state, dt_s);
        self.vehicle.step(w, wind_mps, dt_s);
        let t = t_s + dt_s;
        if t.is_finite() {
            self.t_s = t;
        }
        self.stream_due(self.t_s);
    }

    fn stream_due(&mut self, t: f64) {
        let now_ns = (t.max(0.0) * 1e9) as u64;
        let fs = self.autopilot.failsafe_active();
        if t + 1e-9 >= self.next_hb_s || fs != self.hb_failsafe {
            let (main, sub) = if fs {
                (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER)
            } else {
                (PX4_MAIN_MODE_OFFBOARD, 0)
            };
            let hb = HEARTBEAT_DATA {
                custom_mode: px4_custom_mode(main, sub),
                mavtype: MavType::MAV_TYPE_HEXAROTOR,
                autopilot: MavAutopilotKind::MAV_AUTOPILOT_PX4,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            };
            self.ep.send(now_ns, &hb);
            self.hb_failsafe = fs;
            if t + 1e-9 >= self.next_hb_s {
                self.next_hb_s = t + self.params.heartbeat_period_s;
            }
        }
        if t + 1e-9 >= self.next_stream_s && self.state_silent {
            self.states_suppressed += 1;
            let p = self.params.stream_period_s;
            self.next_stream_s = ((t + 1e-9) / p).floor() * p + p;
        } else if t + 1e-9 >= self.next_stream_s {
            let s = &self.vehicle.state;
            let st = StreamedState {
                time_boot_ms: boot_ms(t),
                x_m: s.x_m.map(|v| v as f32),
                v_mps: s.v_mps.map(|v| v as f32),
                q_wxyz: s.q_wxyz.map(|v| v as f32),
                omega_radps: s.omega_radps.map(|v| v as f32),
            };
            let att = ATTITUDE_QUATERNION_DATA {
                time_boot_ms: st.time_boot_ms,
                q1: st.q_wxyz[0],
                q2: st.q_wxyz[1],
                q3: st.q_wxyz[2],
                q4: st.q_wxyz[3],
                rollspeed: st.omega_radps[0],
                pitchspeed: st.omega_radps[1],
                yawspeed: st.omega_radps[2],
            };
            let pos = LOCAL_POSITION_NED_DATA {
                time_boot_ms: st.time_boot_ms,
                x: st.x_m[0],
                y: st.x_m[1],
                z: st.x_m[2],
                vx: st.v_mps[0],
                vy: st.v_mps[1],
                vz: st.v_mps[2],
            };
            self.ep.send(now_ns, &att);
            self.ep.send(now_ns, &pos);
            self.last_streamed = Some(st);
            // Next slot on the period grid (skipping missed slots).
            let p = self.params.stream_period_s;
            self.next_stream_s = ((t + 1e-9) / p).floor() * p + p;
        }
    }

    /// Streams what is due at emulator time `t_s` without stepping the
    /// physics (the world process while its scenario clock has not started:
    /// the vehicle is frozen, the autopilot's boot clock runs). Sets the
    /// emulator time to `t_s`. No heap allocation.
    pub fn stream_at(&mut self, t_s: f64) {
        if t_s.is_finite() {
            self.t_s = t_s;
        }
        self.stream_due(self.t_s);
    }

    /// Runs `f` on this emulator with the vehicle and LL autopilot of a
    /// world that owns them in place of its own (one physics: the world
    /// process flies the vehicle its summary measures), then hands them
    /// back. No heap allocation.
    pub fn with_physics<R>(
        &mut self,
        vehicle: &mut Vehicle,
        autopilot: &mut Autopilot,
        f: impl FnOnce(&mut Self) -> R,
    ) -> R {
        std::mem::swap(&mut self.vehicle, vehicle);
        std::mem::swap(&mut self.autopilot, autopilot);
        let r = f(self);
        std::mem::swap(&mut self.vehicle, vehicle);
        std::mem::swap(&mut self.autopilot, autopilot);
        r
    }

    /// Bytes to write to the line.
    pub fn outbox(&self) -> &[u8] {
        self.ep.outbox()
    }

    /// The first `n` outbox bytes were written.
    pub fn consume_outbox(&mut self, n: usize) {
        self.ep.consume_outbox(n);
    }

    /// Drops the outbox (nobody listening).
    pub fn clear_outbox(&mut self) {
        self.ep.clear_outbox();
    }

    /// Frames dropped because the outbox was full.
    pub fn tx_dropped(&self) -> u64 {
        self.ep.tx_dropped
    }
}

/// Everything [`serve_autopilot_with`] needs.
#[derive(Clone, Copy, Debug)]
pub struct ServeConfig {
    /// MAVLink parameters.
    pub mav: MavAutopilotParams,
    /// The vehicle.
    pub vehicle: VehicleParams,
    /// The LL autopilot.
    pub autopilot: AutopilotParams,
    /// Start position, NED \[m\]. Default (0, 0, −1): 1 m above the ground.
    pub x0_m: [f64; 3],
    /// Start yaw \[rad\]. Default 0.
    pub yaw0_rad: f64,
    /// Physics step \[s\]. Default 0.001 (1 kHz, the LL rate).
    pub dt_s: f64,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            mav: MavAutopilotParams::default(),
            vehicle: VehicleParams::flybox(),
            autopilot: AutopilotParams::default(),
            x0_m: [0.0, 0.0, -1.0],
            yaw0_rad: 0.0,
            dt_s: 0.001,
        }
    }
}

/// What a [`serve_autopilot_with`] session did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ServeStats {
    /// Physics steps run.
    pub steps: u64,
    /// Steps skipped because the host fell more than 0.1 s behind.
    pub skipped_steps: u64,
    /// Receive counters at the end.
    pub rx: RxCounters,
    /// Target handling at the end.
    pub emu: EmuCounters,
    /// Outbox bytes discarded because no client read them.
    pub discarded_bytes: u64,
    /// Final vehicle position, NED \[m\].
    pub x_m: [f64; 3],
    /// Emulator time at the end \[s\].
    pub t_s: f64,
}

/// `haptop emulate autopilot --link PATH`: a pseudo-terminal whose slave is
/// symlinked at `link`, serving the emulated autopilot (Flybox, empty world,
/// no wind, hovering 1 m above the ground until targets come) until `stop`
/// is set. `key = None` serves unsigned (bench only).
pub fn serve_autopilot(link: &Path, key: Option<[u8; 32]>, stop: &AtomicBool) -> io::Result<()> {
    serve_autopilot_with(link, key, stop, &ServeConfig::default()).map(|_| ())
}

/// [`serve_autopilot`] with explicit parameters; returns the session's
/// statistics. The physics runs at `dt_s` on the host's monotonic clock
/// (catching up at most 0.1 s at a time); the emulator's boot clock is its
/// physics time.
pub fn serve_autopilot_with(
    link: &Path,
    key: Option<[u8; 32]>,
    stop: &AtomicBool,
    cfg: &ServeConfig,
) -> io::Result<ServeStats> {
    let dt = cfg.dt_s;
    if !(dt.is_finite() && dt > 0.0 && dt <= 0.01) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("dt_s = {dt} is out of range: allowed (0, 0.01] s"),
        ));
    }
    let t0 = Instant::now();
    let base = mavlink_link::key::signing_base_10us(0);
    let mut emu = MavAutopilot::new(
        cfg.mav,
        cfg.vehicle,
        cfg.autopilot,
        cfg.x0_m,
        cfg.yaw0_rad,
        key,
        base,
    )
    .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
    let pty = Pty::open_linked(link)?;
    let mut stats = ServeStats::default();
    let mut k: u64 = 0;
    let mut buf = [0u8; 1024];
    let max_catch_up = (0.1 / dt).ceil() as u64;
    while !stop.load(Ordering::Relaxed) {
        let wall_s = t0.elapsed().as_secs_f64();
        let t_now = k as f64 * dt;
        loop {
            match pty.read(&mut buf)? {
                0 => break,
                n => emu.receive(t_now, &buf[..n]),
            }
        }
        let due = (wall_s / dt).floor() as u64;
        if due > k + max_catch_up {
            stats.skipped_steps += due - max_catch_up - k;
            k = due - max_catch_up;
        }
        while k < due {
            emu.step(k as f64 * dt, dt, [0.0; 3]);
            k += 1;
            stats.steps += 1;
        }
        while !emu.outbox().is_empty() {
            match pty.write(emu.outbox()) {
                Ok(n) if n > 0 => emu.consume_outbox(n),
                Ok(_) => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    // Nobody reads the line: drop what is queued, like a UART.
                    stats.discarded_bytes += emu.outbox().len() as u64;
                    pty.discard_unread();
                    emu.clear_outbox();
                }
                Err(e) => return Err(e),
            }
        }
        let next = t0 + Duration::from_secs_f64((k + 1) as f64 * dt);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    stats.rx = emu.rx_counters();
    stats.emu = emu.counters();
    stats.x_m = emu.vehicle.state.x_m;
    stats.t_s = emu.t_s();
    Ok(stats)
}

#[cfg(test)]
mod tests {
    //! The emulator against the real companion link ([`mavlink_link::Link`])
    //! and the position controller (24), over in-memory byte pipes and over a
    //! real pseudo-terminal.

    use super::*;
    use crate::vehicle::VehicleState;
    use controller::{CtrlInput, CtrlParams};
    use haptop_core::alloc_count::count_allocations;
    use haptop_core::{v3, Vector3};
    use mavlink_link::codec::HEADER_LEN;
    use mavlink_link::mavlink::dialects::common::TIMESYNC_DATA;
    use mavlink_link::port::{exchange, PortParams, SerialLink};
    use mavlink_link::{AutopilotState, Link, LinkParams};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestCaseError, TestRunner};
    use std::sync::Arc;

    const DT_S: f64 = 0.001;
    const KEY: [u8; 32] = [0x5A; 32];
    const OTHER_KEY: [u8; 32] = [0xA5; 32];
    /// Host clock = emulator boot clock + 100 s.
    const HOST_OFFSET_NS: u64 = 100_000_000_000;

    fn host_ns(t_s: f64) -> u64 {
        (t_s * 1e9).round() as u64 + HOST_OFFSET_NS
    }

    fn emu(key: Option<[u8; 32]>, x0: [f64; 3], base_10us: u64) -> MavAutopilot {
        MavAutopilot::new(
            MavAutopilotParams::default(),
            VehicleParams::flybox(),
            AutopilotParams::default(),
            x0,
            0.0,
            key,
            base_10us,
        )
        .expect("valid parameters")
    }

    fn companion(key: Option<[u8; 32]>, base_10us: u64) -> Link {
        Link::new(LinkParams::default(), key, base_10us).expect("valid parameters")
    }

    struct Record {
        state: AutopilotState,
        streamed: StreamedState,
        truth: VehicleState,
    }

    /// Companion (link + controller (24) at 200 Hz) ↔ emulator (LL + physics
    /// at 1 kHz) over in-memory pipes; each direction can be cut.
    struct Bench {
        emu: MavAutopilot,
        link: Link,
        ctrl: CtrlParams,
        k: u64,
        x_d_m: [f64; 3],
        yaw_d_rad: f64,
        targets_on: bool,
        uplink_on: bool,
        records: Vec<Record>,
        sent: Vec<([f64; 4], f64)>,
        received: Vec<ReceivedTarget>,
        last_state_rx_ns: Option<u64>,
    }

    impl Bench {
        fn new(x0: [f64; 3]) -> Self {
            Self {
                emu: emu(Some(KEY), x0, 5_000_000),
                link: companion(Some(KEY), 6_000_000),
                ctrl: VehicleParams::flybox().ctrl_params(),
                k: 0,
                x_d_m: x0,
                yaw_d_rad: 0.0,
                targets_on: true,
                uplink_on: true,
                records: Vec::new(),
                sent: Vec::new(),
                received: Vec::new(),
                last_state_rx_ns: None,
            }
        }

        fn t_s(&self) -> f64 {
            self.k as f64 * DT_S
        }

        fn step(&mut self) {
            let t = self.t_s();
            self.emu.step(t, DT_S, [0.0; 3]);
            let t1 = t + DT_S;
            let now = host_ns(t1);
            let up = self.emu.outbox().to_vec();
            self.emu.consume_outbox(up.len());
            if self.uplink_on {
                let streamed = self.emu.last_streamed().copied();
                let truth = self.emu.vehicle.state;
                let recs = &mut self.records;
                let n = self.link.receive_observed(now, &up, |s| {
                    if let Some(st) = streamed {
                        recs.push(Record {
                            state: *s,
                            streamed: st,
                            truth,
                        });
                    }
                });
                if n > 0 {
                    self.last_state_rx_ns = Some(now);
                }
            }
            if (self.k + 1).is_multiple_of(5) {
                self.link.poll(now);
                if self.targets_on {
                    if let Some(s) = self.link.state().copied() {
                        let out = controller::step(
                            &self.ctrl,
                            &CtrlInput {
                                x_m: s.x_m,
                                v_mps: s.v_mps,
                                x_d_m: self.x_d_m,
                                yaw_d_rad: self.yaw_d_rad,
                                ..CtrlInput::default()
                            },
                        );
                        if self
                            .link
                            .send_attitude_target(now, out.q_d_wxyz, out.thrust_norm)
                        {
                            self.sent.push((out.q_d_wxyz, out.thrust_norm));
                        }
                    }
                }
                let down = self.link.outbox().to_vec();
                self.link.consume_outbox(down.len());
                let rec = &mut self.received;
                self.emu.receive_observed(t1, &down, |r| rec.push(*r));
            }
            self.k += 1;
        }

        fn tilt_rad(&self) -> f64 {
            let e = self.emu.vehicle.attitude() * Vector3::z();
            e.z.clamp(-1.0, 1.0).acos()
        }
    }

    /// Companion → emulator → companion, signed, closed loop for 4 s
    /// towards a setpoint 0.7 m away: every state the companion assembles
    /// equals what the emulator streamed (exactly, f32 widened) and the
    /// emulator's f64 state within f32 precision, stamped on the host clock
    /// within 1 ms; every target the emulator receives equals what was sent
    /// (f32 precision) with the thrust mapped back to newtons; the vehicle
    /// arrives.
    #[test]
    fn round_trip_signed_state_and_target_equal_what_was_sent() {
        let mut b = Bench::new([0.0, 0.0, -1.0]);
        b.x_d_m = [0.5, -0.3, -1.2];
        b.yaw_d_rad = 0.4;
        for _ in 0..4000 {
            b.step();
        }
        let m_g = VehicleParams::flybox().mass_kg * G_MPS2;
        assert!(b.records.len() >= 795, "{} states", b.records.len());
        let (mut max_rel, mut max_stamp_ns) = (0.0f64, 0i64);
        for r in &b.records {
            let (s, w, tr) = (&r.state, &r.streamed, &r.truth);
            assert_eq!(s.time_boot_ms, w.time_boot_ms);
            assert_eq!(s.att_time_boot_ms, w.time_boot_ms);
            assert_eq!(s.x_m, w.x_m.map(f64::from));
            assert_eq!(s.v_mps, w.v_mps.map(f64::from));
            assert_eq!(s.omega_radps, w.omega_radps.map(f64::from));
            let pairs = s
                .x_m
                .iter()
                .zip(&tr.x_m)
                .chain(s.v_mps.iter().zip(&tr.v_mps))
                .chain(s.q_wxyz.iter().zip(&tr.q_wxyz))
                .chain(s.omega_radps.iter().zip(&tr.omega_radps));
            for (a, t) in pairs {
                max_rel = max_rel.max((a - t).abs() / (1.0 + t.abs()));
            }
            let truth_ns = u64::from(s.time_boot_ms) * 1_000_000 + HOST_OFFSET_NS;
            max_stamp_ns = max_stamp_ns.max((s.t_ns as i64 - truth_ns as i64).abs());
        }
        assert_eq!(b.sent.len(), b.received.len(), "every target arrived");
        let mut max_q = 0.0f64;
        for ((q, thr), r) in b.sent.iter().zip(&b.received) {
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            for (rq, sq) in r.q_wxyz.iter().zip(q) {
                max_q = max_q.max((rq - sq / n).abs());
            }
            assert!(
                (r.thrust_norm - thr).abs() < 1e-7,
                "{} vs {thr}",
                r.thrust_norm
            );
            assert!((r.thrust_n - r.thrust_norm / 0.5 * m_g).abs() < 1e-9);
        }
        let end = b.emu.vehicle.state.x_m;
        let err = (v3(end) - v3(b.x_d_m)).norm();
        let h = b.link.health(host_ns(b.t_s()));
        println!(
            "round trip: {} states, max relative state error {max_rel:.2e}, max stamp error {max_stamp_ns} ns, \
             {} targets, max q error {max_q:.2e}, final position error {err:.4} m, companion rx {:?}, emulator rx {:?}",
            b.records.len(),
            b.sent.len(),
            h.rx,
            b.emu.rx_counters()
        );
        assert!(max_rel < 1e-6, "{max_rel}");
        assert!(max_stamp_ns <= 1_000_000, "{max_stamp_ns}");
        assert!(max_q < 1e-7, "{max_q}");
        assert!(b.sent.len() >= 795);
        assert!(err < 0.02, "final error {err}");
        assert!(h.time_synced && !h.link_lost && !h.failsafe);
        assert_eq!(h.rx.dropped() + h.rx.garbage_bytes, 0);
        assert_eq!(
            b.emu.rx_counters().dropped() + b.emu.rx_counters().garbage_bytes,
            0
        );
        assert_eq!(h.lost_frames, 0);
        assert!(b.emu.counters().timesync_answered >= 39);
        assert!(b.emu.counters().heartbeats >= 4);
    }

    fn take(e: &mut MavAutopilot) -> Vec<u8> {
        let v = e.outbox().to_vec();
        e.consume_outbox(v.len());
        v
    }

    fn take_link(l: &mut Link) -> Vec<u8> {
        let v = l.outbox().to_vec();
        l.consume_outbox(v.len());
        v
    }

    /// Unsigned frames, frames signed with another key, a replayed frame and
    /// frames with a flipped byte are dropped and counted by the emulator
    /// (targets) and by the companion (states); genuine frames right after
    /// each attack still pass.
    #[test]
    fn signing_attacks_are_dropped_and_counted_on_both_sides() {
        // --- emulator side: attitude targets
        let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 1_000);
        let mut good = companion(Some(KEY), 2_000);
        let q = controller::attitude_from_thrust_dir([0.05, 0.0, 1.0], 0.2);
        let mut t = 0.0;
        let genuine = |e: &mut MavAutopilot, good: &mut Link, t: &mut f64| {
            *t += 0.005;
            let before = e.counters().targets_accepted;
            assert!(good.send_attitude_target(host_ns(*t), q, 0.5));
            e.receive(*t, &take_link(good));
            assert_eq!(
                e.counters().targets_accepted,
                before + 1,
                "genuine target accepted"
            );
        };
        genuine(&mut e, &mut good, &mut t);
        let mut unsigned = companion(None, 2_000);
        unsigned.send_attitude_target(host_ns(t), q, 0.9);
        e.receive(t, &take_link(&mut unsigned));
        let mut forger = companion(Some(OTHER_KEY), 9_000_000);
        forger.send_attitude_target(host_ns(t), q, 0.9);
        e.receive(t, &take_link(&mut forger));
        genuine(&mut e, &mut good, &mut t);
        // Replay: capture a genuine frame, deliver it, then again.
        good.send_attitude_target(host_ns(t + 0.001), q, 0.55);
        let captured = take_link(&mut good);
        e.receive(t, &captured);
        e.receive(t + 0.002, &captured);
        // Flipped payload byte (thrust) → CRC; flipped signature byte → signature.
        good.send_attitude_target(host_ns(t + 0.003), q, 0.6);
        let mut f = take_link(&mut good);
        f[HEADER_LEN + 20] ^= 0x01;
        e.receive(t, &f);
        genuine(&mut e, &mut good, &mut t);
        good.send_attitude_target(host_ns(t + 0.004), q, 0.6);
        let mut f = take_link(&mut good);
        let n = f.len();
        f[n - 3] ^= 0x80;
        e.receive(t, &f);
        genuine(&mut e, &mut good, &mut t);
        let c = e.rx_counters();
        println!("emulator after attacks: {c:?}, {:?}", e.counters());
        assert_eq!(c.unsigned, 1);
        assert_eq!(c.bad_signature, 2);
        assert_eq!(c.replayed, 1);
        assert!(c.bad_crc >= 1);
        assert_eq!(e.counters().targets_accepted, 5);
        assert!(e
            .last_target()
            .is_some_and(|r| (r.thrust_norm - 0.5).abs() < 1e-7));

        // --- companion side: vehicle states
        let mut l = companion(Some(KEY), 2_000);
        let mut ap = emu(Some(KEY), [0.0, 0.0, -1.0], 1_000);
        let mut k = 0u64;
        let genuine_state = |ap: &mut MavAutopilot, l: &mut Link, k: &mut u64| {
            for _ in 0..5 {
                ap.step(*k as f64 * DT_S, DT_S, [0.0; 3]);
                *k += 1;
            }
            let b = take(ap);
            l.receive(host_ns(*k as f64 * DT_S), &b) >= 1
        };
        assert!(genuine_state(&mut ap, &mut l, &mut k));
        let mut ap_unsigned = emu(None, [0.0, 0.0, -1.0], 1_000);
        ap_unsigned.step(0.0, DT_S, [0.0; 3]);
        assert_eq!(l.receive(host_ns(0.01), &take(&mut ap_unsigned)), 0);
        let mut ap_forger = emu(Some(OTHER_KEY), [0.0, 0.0, -1.0], 9_000_000);
        ap_forger.step(0.0, DT_S, [0.0; 3]);
        assert_eq!(l.receive(host_ns(0.01), &take(&mut ap_forger)), 0);
        assert!(genuine_state(&mut ap, &mut l, &mut k));
        for _ in 0..5 {
            ap.step(k as f64 * DT_S, DT_S, [0.0; 3]);
            k += 1;
        }
        let captured = take(&mut ap);
        assert_eq!(l.receive(host_ns(k as f64 * DT_S), &captured), 1);
        assert_eq!(l.receive(host_ns(k as f64 * DT_S), &captured), 0, "replay");
        for _ in 0..5 {
            ap.step(k as f64 * DT_S, DT_S, [0.0; 3]);
            k += 1;
        }
        let mut f = take(&mut ap);
        let last = f.len() - 14; // inside the position frame's CRC or payload
        f[last] ^= 0x04;
        assert_eq!(l.receive(host_ns(k as f64 * DT_S), &f), 0);
        assert!(genuine_state(&mut ap, &mut l, &mut k));
        let c = l.counters();
        println!("companion after attacks: {c:?}");
        // The unsigned emulator sent HEARTBEAT + the state pair; so did the forger.
        assert_eq!(c.unsigned, 3);
        assert_eq!(c.bad_signature, 3);
        assert!(c.replayed >= 2, "{c:?}");
        assert!(c.bad_crc >= 1);
        assert_eq!(l.health(0).states, 5);
    }

    /// The offboard-loss failsafe, closed loop through the link: targets stop
    /// at 2 s; the failsafe engages 0.5 s after the last target (to within
    /// one 1 ms step), the companion sees it in the next HEARTBEAT (sent at
    /// once), and the vehicle holds level within 10 cm of where it engaged
    /// for 6 s. Then the uplink is cut: the link is lost exactly when no
    /// state came for more than 100 ms.
    #[test]
    fn offboard_loss_failsafe_and_link_loss_closed_loop() {
        let x0 = [1.0, 2.0, -1.0];
        let mut b = Bench::new(x0);
        b.x_d_m = [1.3, 2.0, -1.0];
        for _ in 0..2000 {
            b.step();
        }
        b.targets_on = false;
        let t_last = b
            .emu
            .last_target()
            .map(|r| r.t_s)
            .expect("targets were accepted");
        let mut engaged: Option<(f64, [f64; 3])> = None;
        let mut seen_by_companion: Option<f64> = None;
        let (mut max_dev, mut max_tilt) = (0.0f64, 0.0f64);
        for _ in 0..6500 {
            // The autopilot step that starts at t decides on the failsafe.
            let t = b.t_s();
            b.step();
            if engaged.is_none() && b.emu.failsafe_active() {
                engaged = Some((t, b.emu.vehicle.state.x_m));
            }
            if let Some((_, p)) = engaged {
                max_dev = max_dev.max((v3(b.emu.vehicle.state.x_m) - v3(p)).norm());
                max_tilt = max_tilt.max(b.tilt_rad());
                if seen_by_companion.is_none() && b.link.state().is_some_and(|s| s.failsafe) {
                    seen_by_companion = Some(t);
                }
            }
        }
        let (t_eng, _) = engaged.expect("failsafe engaged");
        let after = t_eng - t_last;
        let seen = seen_by_companion.expect("companion saw the failsafe") - t_eng;
        println!(
            "offboard loss: last target {t_last:.3} s, failsafe at {t_eng:.3} s (+{after:.3} s), \
             companion knew {:.1} ms later, max deviation {max_dev:.4} m, max tilt {:.3}°",
            seen * 1e3,
            max_tilt.to_degrees()
        );
        assert!(
            after > 0.5 && after <= 0.5 + DT_S + 1e-9,
            "engaged {after} s after the last target"
        );
        assert!(seen <= 0.001 + 1e-9, "{seen}");
        assert!(max_dev < 0.10, "deviation {max_dev}");
        assert!(
            max_tilt.to_degrees() < 1.0,
            "tilt {}",
            max_tilt.to_degrees()
        );
        assert!(!b.link.link_lost(host_ns(b.t_s())));

        // Cut the uplink: link loss after 100 ms without a state.
        b.uplink_on = false;
        let last = b.last_state_rx_ns.expect("states came");
        let mut lost_at = None;
        for _ in 0..300 {
            b.step();
            let now = host_ns(b.t_s());
            let lost = b.link.link_lost(now);
            assert_eq!(
                lost,
                now - last > 100_000_000,
                "at {} ms after the last state",
                (now - last) / 1_000_000
            );
            if lost && lost_at.is_none() {
                lost_at = Some(now - last);
            }
        }
        println!(
            "link lost {:.0} ms after the last state",
            lost_at.unwrap_or(0) as f64 * 1e-6
        );
        assert!(b.link.health(host_ns(b.t_s())).link_lost);
        b.uplink_on = true;
        for _ in 0..10 {
            b.step();
        }
        assert!(!b.link.link_lost(host_ns(b.t_s())));
    }

    #[derive(Clone, Debug)]
    enum Item {
        Target([f32; 4], f32),
        Heartbeat,
        Timesync(i64),
        Raw(u32, Vec<u8>),
        Garbage(Vec<u8>),
    }

    fn item() -> impl Strategy<Value = Item> {
        prop_oneof![
            4 => (prop::array::uniform4(-1.5f32..1.5), -0.5f32..1.5).prop_map(|(q, t)| Item::Target(q, t)),
            1 => Just(Item::Heartbeat),
            1 => any::<i64>().prop_map(Item::Timesync),
            2 => (
                prop_oneof![Just(0u32), Just(82), Just(111), 0u32..300],
                prop::collection::vec(any::<u8>(), 0..50)
            )
                .prop_map(|(id, p)| Item::Raw(id, p)),
            1 => prop::collection::vec(any::<u8>(), 0..40).prop_map(Item::Garbage),
        ]
    }

    fn mutate(b: &mut Vec<u8>, op: (u8, usize, u8, usize)) {
        if b.is_empty() {
            return;
        }
        let (kind, p, v, n) = op;
        let len = b.len();
        let at = p % len;
        match kind % 6 {
            0 => b[at] ^= 1 << (v % 8),
            1 => b[at] = v,
            2 => {
                let ins: Vec<u8> = (0..n % 20 + 1)
                    .map(|i| v.wrapping_mul(i as u8 + 1))
                    .collect();
                b.splice(at..at, ins);
            }
            3 => {
                let end = (at + n % 30 + 1).min(len);
                b.drain(at..end);
            }
            4 => b.truncate(at),
            _ => {
                let end = (at + n % 120 + 1).min(len);
                let dup = b[at..end].to_vec();
                b.extend_from_slice(&dup);
            }
        }
    }

    /// splitmix64: a fast, seedable generator for the bulk of the fuzz cases
    /// (proptest's value trees cost ~0.2 ms per case in a debug build).
    use haptop_core::splitmix::SplitMix;
    struct Rng(u64);

    impl haptop_core::splitmix::SplitMix for Rng {
        fn state(&mut self) -> &mut u64 {
            &mut self.0
        }
    }

    impl Rng {
        fn item(&mut self) -> Item {
            match self.below(9) {
                0..=3 => {
                    let q = [0; 4].map(|_: i32| self.f32_in(-1.5, 1.5));
                    Item::Target(q, self.f32_in(-0.5, 1.5))
                }
                4 => Item::Heartbeat,
                5 => Item::Timesync(self.next() as i64),
                6 | 7 => {
                    let id = match self.below(4) {
                        0 => 0,
                        1 => 82,
                        2 => 111,
                        _ => self.below(300) as u32,
                    };
                    Item::Raw(id, self.bytes(50))
                }
                _ => Item::Garbage(self.bytes(40)),
            }
        }
        fn op(&mut self) -> (u8, usize, u8, usize) {
            (
                self.next() as u8,
                self.next() as usize,
                self.next() as u8,
                self.next() as usize,
            )
        }
    }

    /// One fuzz case against the emulator `e` (kept across cases, as a real
    /// device is) fed by the sender `tx` (its signing timestamps keep
    /// increasing). Returns (targets accepted, frames dropped).
    ///
    /// `recent` holds the authentic targets of the last 64 cases: a frame
    /// that arrived behind a false STX stays in the receive buffer until
    /// enough bytes (≤ 280) follow to refute that candidate, so it may be
    /// accepted (correctly: it is authentic and fresh) a few cases later.
    fn emulator_case(
        e: &mut MavAutopilot,
        tx: &mut Endpoint,
        k: &mut u64,
        recent: &mut std::collections::VecDeque<Vec<([f32; 4], f32)>>,
        items: &[Item],
        ops: &[(u8, usize, u8, usize)],
        chunks: &[usize],
    ) -> Result<(u64, u64), String> {
        let mut clean = Vec::new();
        let base_ns = *k * 1_000_000;
        for (i, it) in items.iter().enumerate() {
            let now = base_ns + i as u64;
            match it {
                Item::Target(q, thrust) => {
                    tx.send(
                        now,
                        &SET_ATTITUDE_TARGET_DATA {
                            q: *q,
                            thrust: *thrust,
                            target_system: 1,
                            target_component: 1,
                            type_mask: mavlink_link::link::attitude_target_type_mask(),
                            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
                        },
                    );
                }
                Item::Heartbeat => {
                    tx.send(
                        now,
                        &HEARTBEAT_DATA {
                            custom_mode: 0,
                            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                            autopilot: MavAutopilotKind::MAV_AUTOPILOT_INVALID,
                            base_mode: MavModeFlag::empty(),
                            system_status: MavState::MAV_STATE_ACTIVE,
                            mavlink_version: 3,
                        },
                    );
                }
                Item::Timesync(ts1) => {
                    tx.send(now, &TIMESYNC_DATA { tc1: 0, ts1: *ts1 });
                }
                Item::Raw(id, p) => {
                    tx.send_raw(now, *id, p);
                }
                Item::Garbage(g) => {
                    clean.extend_from_slice(tx.outbox());
                    tx.clear_outbox();
                    clean.extend_from_slice(g);
                }
            }
        }
        clean.extend_from_slice(tx.outbox());
        tx.clear_outbox();
        // The authentic targets of this case: what the sender encoded (the
        // raw frames with id 82 decoded the way any receiver would).
        let mut authentic: Vec<([f32; 4], f32)> = Vec::new();
        let mut verifier = Endpoint::new(tx.config(), None, 0);
        // Padding flushes a false STX near the end that would otherwise
        // keep the frames behind it waiting in the verifier's buffer.
        let mut padded = clean.clone();
        padded.extend_from_slice(&[0u8; mavlink_link::codec::MAX_FRAME_LEN]);
        verifier.receive(&padded, |f| {
            if let Msg::SetAttitudeTarget(m) = f.msg {
                authentic.push((m.q, m.thrust));
            }
        });
        recent.push_back(authentic);
        if recent.len() > 64 {
            recent.pop_front();
        }
        let mut bytes = clean;
        for op in ops {
            mutate(&mut bytes, *op);
        }
        let before = e.rx_counters().dropped();
        let mut accepted = 0u64;
        let mut bad = None;
        let (mut at, mut ci) = (0usize, 0usize);
        while at < bytes.len() {
            let n = chunks[ci % chunks.len()];
            ci += 1;
            let end = (at + n).min(bytes.len());
            let t = *k as f64 * DT_S;
            e.receive_observed(t, &bytes[at..end], |r| {
                accepted += 1;
                let ok = recent.iter().flatten().any(|(q, th)| {
                    (0..4).all(|i| r.q_wxyz[i] == f64::from(q[i]))
                        && r.thrust_norm == f64::from(*th)
                });
                if !ok {
                    bad = Some(format!("accepted a target that was not sent: {r:?}"));
                }
            });
            at = end;
        }
        e.step(*k as f64 * DT_S, DT_S, [0.0; 3]);
        e.clear_outbox();
        *k += 1;
        if let Some(b) = bad {
            return Err(b);
        }
        let s = e.vehicle.state;
        if !s
            .x_m
            .iter()
            .chain(&s.v_mps)
            .chain(&s.q_wxyz)
            .all(|c| c.is_finite())
        {
            return Err(format!("non-finite vehicle state {s:?}"));
        }
        Ok((accepted, e.rx_counters().dropped() - before))
    }

    /// Frame-handling fuzz of the emulator's receive path: authentic
    /// companion streams (targets with any q and thrust, heartbeats,
    /// TIMESYNC, authentic arbitrary payloads), mutated (bit flips, byte
    /// changes, insertions, deletions, truncation, duplicated ranges) and
    /// chunked, with a physics step after each case. No panic; every accepted
    /// target equals an authentic one of its case; the vehicle state stays
    /// finite. `HAPTOP_FUZZ_CASES` sets the number of cases (default 20 000),
    /// `HAPTOP_FUZZ_SEED` the seed.
    #[test]
    fn emulator_receive_path_fuzz() {
        let n_cases: u32 = std::env::var("HAPTOP_FUZZ_CASES")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(20_000);
        let seed: u64 = std::env::var("HAPTOP_FUZZ_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0x00E1_1A70);
        let cfg = EndpointConfig {
            system_id: 1,
            component_id: 191,
            link_id: 0,
        };
        let mut tx = Endpoint::new(cfg, Some(KEY), 1_000);
        let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 500);
        let mut k = 0u64;
        let mut recent = std::collections::VecDeque::new();
        let mut rng = Rng(seed);
        let (mut accepted, mut dropped) = (0u64, 0u64);
        let t0 = Instant::now();
        for case in 0..n_cases {
            let case_seed = rng.next();
            let mut r = Rng(case_seed);
            let items: Vec<Item> = (0..1 + r.below(5)).map(|_| r.item()).collect();
            let ops: Vec<_> = (0..r.below(4)).map(|_| r.op()).collect();
            let chunks: Vec<usize> = (0..1 + r.below(4))
                .map(|_| 1 + r.below(199) as usize)
                .collect();
            match emulator_case(&mut e, &mut tx, &mut k, &mut recent, &items, &ops, &chunks) {
                Ok((a, d)) => {
                    accepted += a;
                    dropped += d;
                }
                Err(err) => panic!(
                    "case {case} (seed {case_seed:#x}; items {items:?}, ops {ops:?}, chunks {chunks:?}): {err}"
                ),
            }
        }
        println!(
            "emulator fuzz: {n_cases} cases in {:.1} s, {accepted} targets accepted, {dropped} frames dropped, {:?}",
            t0.elapsed().as_secs_f64(),
            e.rx_counters()
        );
        assert!(accepted > u64::from(n_cases) / 4);
        assert!(dropped > u64::from(n_cases) / 10);
    }

    /// The companion's receive path fed by the emulator itself: the
    /// emulator streams at 1 kHz (5 pairs per case), the stream is mutated
    /// and chunked like above and fed to one companion link. Every state the
    /// companion accepts equals, field for field, a position and an attitude
    /// sample the emulator streamed. `HAPTOP_FUZZ_CASES / 10` cases (the
    /// 20 000-case companion fuzz against a synthetic autopilot is in
    /// mavlink-link's tests/fuzz.rs).
    #[test]
    fn companion_fed_by_the_emulator_accepts_only_streamed_states() {
        let n_cases: u32 = std::env::var("HAPTOP_FUZZ_CASES")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(20_000)
            / 10;
        let mut e = MavAutopilot::new(
            MavAutopilotParams {
                stream_period_s: 0.001,
                ..MavAutopilotParams::default()
            },
            VehicleParams::flybox(),
            AutopilotParams::default(),
            [0.0, 0.0, -1.0],
            0.3,
            Some(KEY),
            500,
        )
        .expect("params");
        let mut l = companion(Some(KEY), 700);
        let mut streamed: std::collections::HashMap<u32, StreamedState> = Default::default();
        let mut rng = Rng(0x5EED);
        let (mut k, mut accepted) = (0u64, 0u64);
        let t0 = Instant::now();
        for case in 0..n_cases {
            let mut bytes = Vec::new();
            for _ in 0..5 {
                // A gust now and then so that the samples differ.
                let wind = [(k % 700) as f64 * 0.004, 0.0, 0.0];
                e.step(k as f64 * DT_S, DT_S, wind);
                k += 1;
                if let Some(st) = e.last_streamed() {
                    streamed.insert(st.time_boot_ms, *st);
                }
                bytes.extend_from_slice(&take(&mut e));
            }
            for _ in 0..rng.below(4) {
                let op = rng.op();
                mutate(&mut bytes, op);
            }
            let mut bad = None;
            let mut at = 0;
            while at < bytes.len() {
                let end = (at + 1 + rng.below(150) as usize).min(bytes.len());
                l.receive_observed(host_ns(k as f64 * DT_S), &bytes[at..end], |s| {
                    accepted += 1;
                    let pos_ok = streamed.get(&s.time_boot_ms).is_some_and(|w| {
                        s.x_m == w.x_m.map(f64::from) && s.v_mps == w.v_mps.map(f64::from)
                    });
                    let att_ok = streamed.get(&s.att_time_boot_ms).is_some_and(|w| {
                        s.omega_radps == w.omega_radps.map(f64::from)
                            && (0..4).all(|i| (s.q_wxyz[i] - f64::from(w.q_wxyz[i])).abs() < 1e-7)
                    });
                    if !(pos_ok && att_ok) {
                        bad = Some(format!("state not streamed by the emulator: {s:?}"));
                    }
                });
                at = end;
            }
            l.consume_outbox(l.outbox().len());
            if let Some(b) = bad {
                panic!("case {case}: {b}");
            }
        }
        let h = l.health(host_ns(k as f64 * DT_S));
        println!(
            "companion fed by the emulator: {n_cases} cases in {:.1} s, {accepted} states accepted, rx {:?}",
            t0.elapsed().as_secs_f64(),
            h.rx
        );
        assert!(accepted > u64::from(n_cases), "{accepted}");
        assert!(h.rx.dropped() > u64::from(n_cases) / 10);
    }

    /// The same property under proptest (structured, shrinking cases), 256
    /// cases, each against a fresh emulator.
    #[test]
    fn emulator_receive_path_proptest() {
        let mut runner = TestRunner::new(Config {
            cases: 256,
            failure_persistence: None,
            ..Config::default()
        });
        let strategy = (
            prop::collection::vec(item(), 1..6),
            prop::collection::vec(
                (any::<u8>(), any::<usize>(), any::<u8>(), any::<usize>()),
                0..4,
            ),
            prop::collection::vec(1usize..200, 1..5),
        );
        let result = runner.run(&strategy, |(items, ops, chunks)| {
            let cfg = EndpointConfig {
                system_id: 1,
                component_id: 191,
                link_id: 0,
            };
            let mut tx = Endpoint::new(cfg, Some(KEY), 1_000);
            let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 500);
            let mut k = 0;
            let mut recent = std::collections::VecDeque::new();
            emulator_case(&mut e, &mut tx, &mut k, &mut recent, &items, &ops, &chunks)
                .map(|_| ())
                .map_err(TestCaseError::fail)
        });
        if let Err(e) = result {
            panic!("{e}");
        }
    }

    /// The emulator's per-step path (receive one target, LL + physics step,
    /// stream) allocates nothing.
    #[test]
    fn emulator_step_makes_zero_allocations() {
        let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 500);
        let mut l = companion(Some(KEY), 700);
        let q = controller::attitude_from_thrust_dir([0.0, 0.02, 1.0], 0.1);
        let mut frames = Vec::with_capacity(2000);
        for k in 0..2000u64 {
            l.send_attitude_target(k * 1_000_000, q, 0.5);
            frames.push(take_link(&mut l));
        }
        e.step(0.0, DT_S, [0.0; 3]);
        e.clear_outbox();
        let n = count_allocations(|| {
            for (k, f) in frames.iter().enumerate() {
                let t = (k + 1) as f64 * DT_S;
                e.receive(t, f);
                e.step(t, DT_S, [0.5, 0.0, 0.0]);
                e.clear_outbox();
            }
        });
        println!("emulator: {n} allocations in 2000 steps");
        assert_eq!(n, 0);
        assert_eq!(e.counters().targets_accepted, 2000);
    }

    /// `autopilot_silent`: while the state stream is off the companion
    /// assembles no state (the vehicle still flies and the HEARTBEAT still
    /// comes); once back on, the states resume at the stream's rate, with
    /// the vehicle's time.
    #[test]
    fn a_silent_autopilot_streams_no_state_but_keeps_its_heartbeat() {
        let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 500);
        let mut l = companion(Some(KEY), 700);
        let mut states = Vec::new();
        let mut hb_silent = 0u64;
        for k in 0..3000u64 {
            let t = k as f64 * DT_S;
            if k == 1000 {
                e.set_state_silent(true);
            }
            if k == 2000 {
                e.set_state_silent(false);
            }
            e.step(t, DT_S, [0.0; 3]);
            let bytes = take(&mut e);
            let hb = count_heartbeats(&bytes);
            if (1000..2000).contains(&k) {
                hb_silent += hb;
            }
            l.receive_observed(host_ns(t + DT_S), &bytes, |s| {
                states.push((k, s.time_boot_ms))
            });
            l.consume_outbox(l.outbox().len());
        }
        let during = states
            .iter()
            .filter(|(k, _)| (1000..2000).contains(k))
            .count();
        let before = states.iter().filter(|(k, _)| *k < 1000).count();
        let after = states.iter().filter(|(k, _)| *k >= 2000).count();
        println!(
            "silent autopilot: {before} states before, {during} while silent, {after} after, {} suppressed, {hb_silent} heartbeats while silent",
            e.states_suppressed()
        );
        assert_eq!(during, 0);
        assert!(before >= 190 && after >= 190, "{before} {after}");
        assert!(e.states_suppressed() >= 190, "{}", e.states_suppressed());
        assert!(hb_silent >= 1, "the heartbeat stopped too");
        // back with the vehicle's own clock: the first state after is ~2.0 s
        let first_after = states.iter().find(|(k, _)| *k >= 2000).unwrap().1;
        assert!((2000..=2010).contains(&first_after), "{first_after}");
        assert!(!e.state_silent());
    }

    /// HEARTBEAT frames in a byte stream (message id 0, MAVLink 2).
    fn count_heartbeats(bytes: &[u8]) -> u64 {
        let mut ep = Endpoint::new(
            EndpointConfig {
                system_id: 9,
                component_id: 9,
                link_id: 0,
            },
            Some(KEY),
            1,
        );
        let mut rest = bytes;
        let mut n = 0;
        loop {
            let used = ep.push(rest);
            rest = &rest[used..];
            while let Some(f) = ep.next_frame() {
                if matches!(f.msg, Msg::Heartbeat(_)) {
                    n += 1;
                }
            }
            if rest.is_empty() || used == 0 {
                break;
            }
        }
        n
    }

    #[test]
    fn targets_outside_the_contract_are_rejected() {
        let mut e = emu(Some(KEY), [0.0, 0.0, -1.0], 500);
        let mut tx = Endpoint::new(
            EndpointConfig {
                system_id: 1,
                component_id: 191,
                link_id: 0,
            },
            Some(KEY),
            1_000,
        );
        let base = SET_ATTITUDE_TARGET_DATA {
            q: [1.0, 0.0, 0.0, 0.0],
            thrust: 0.5,
            target_system: 1,
            target_component: 1,
            type_mask: mavlink_link::link::attitude_target_type_mask(),
            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
        };
        let bad = [
            SET_ATTITUDE_TARGET_DATA {
                target_system: 2,
                ..base.clone()
            },
            SET_ATTITUDE_TARGET_DATA {
                thrust: 1.5,
                ..base.clone()
            },
            SET_ATTITUDE_TARGET_DATA {
                thrust: f32::NAN,
                ..base.clone()
            },
            SET_ATTITUDE_TARGET_DATA {
                q: [0.0; 4],
                ..base.clone()
            },
            SET_ATTITUDE_TARGET_DATA {
                type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                ..base.clone()
            },
        ];
        for (i, m) in bad.iter().enumerate() {
            tx.send(i as u64, m);
        }
        tx.send(9, &base);
        e.receive(0.0, tx.outbox());
        assert_eq!(e.counters().targets_rejected, 5);
        assert_eq!(e.counters().targets_accepted, 1);
        assert!(e
            .last_target()
            .is_some_and(|r| (r.thrust_n - 1.5 * G_MPS2).abs() < 1e-9));
    }

    #[test]
    fn params_validate() {
        assert_eq!(MavAutopilotParams::default().validate(), Ok(()));
        let p = MavAutopilotParams {
            hover_thrust_norm: 0.99,
            ..Default::default()
        };
        assert!(p.validate().is_err_and(|e| e.contains("hover_thrust_norm")));
        let p = MavAutopilotParams {
            stream_period_s: f64::NAN,
            ..Default::default()
        };
        assert!(p.validate().is_err_and(|e| e.contains("stream_period_s")));
    }

    /// Over a REAL pseudo-terminal with the serialport crate: the emulator
    /// served by [`serve_autopilot_with`] in a thread, the companion through
    /// `mavlink_link::port` with the controller (24) holding 1 m altitude.
    /// Then the emulator stops (device gone: link lost, port closed) and a
    /// new one appears at the same path (the port reopens by itself).
    #[test]
    fn real_pty_with_serialport_round_trip_and_reconnect() {
        let path = std::env::temp_dir().join(format!("haptop-ap-{}", std::process::id()));
        let cfg = ServeConfig {
            x0_m: [0.5, 0.0, -1.0],
            ..ServeConfig::default()
        };
        let spawn = |stop: Arc<AtomicBool>, path: std::path::PathBuf| {
            std::thread::spawn(move || serve_autopilot_with(&path, Some(KEY), &stop, &cfg))
        };
        let mut port = SerialLink::new(PortParams {
            path: path.to_string_lossy().into_owned(),
            backoff_min_s: 0.01,
            backoff_max_s: 0.05,
            ..PortParams::default()
        })
        .expect("port params");
        let mut link = companion(Some(KEY), mavlink_link::key::signing_base_10us(0));
        let ctrl = VehicleParams::flybox().ctrl_params();
        let t0 = Instant::now();
        // Returns (states, targets sent, longest gap between states [s]).
        let fly = |port: &mut SerialLink, link: &mut Link, secs: f64| {
            let (mut states, mut targets) = (0u32, 0u32);
            let (mut last, mut max_gap) = (None::<Instant>, 0.0f64);
            let start = Instant::now();
            while start.elapsed().as_secs_f64() < secs {
                let now = Instant::now();
                let now_ns = (now - t0).as_nanos() as u64;
                states += exchange(port, link, now_ns, now);
                if let Some(s) = link.take_state() {
                    if let Some(l) = last {
                        max_gap = max_gap.max((now - l).as_secs_f64());
                    }
                    last = Some(now);
                    let out = controller::step(
                        &ctrl,
                        &CtrlInput {
                            x_m: s.x_m,
                            v_mps: s.v_mps,
                            x_d_m: [0.5, 0.0, -1.0],
                            ..CtrlInput::default()
                        },
                    );
                    if link.send_attitude_target(now_ns, out.q_d_wxyz, out.thrust_norm) {
                        targets += 1;
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            (states, targets, max_gap)
        };

        let stop = Arc::new(AtomicBool::new(false));
        let h = spawn(stop.clone(), path.clone());
        let (states, targets, max_gap) = fly(&mut port, &mut link, 1.2);
        let now_ns = t0.elapsed().as_nanos() as u64;
        let hl = link.health(now_ns);
        let s = link.state().copied().expect("states over the pty");
        stop.store(true, Ordering::Relaxed);
        let stats = h.join().expect("thread").expect("serve");
        println!(
            "pty session 1: {states} states, {targets} targets sent, longest gap {:.1} ms; companion {:?}; \
             emulator {:?}; port {:?}",
            max_gap * 1e3,
            hl,
            stats,
            port.stats()
        );
        // Timing bounds are loose: the machine is shared (2 cores).
        assert!(states >= 100, "{states} states in 1.2 s");
        assert!(stats.emu.targets_accepted >= 50, "{:?}", stats.emu);
        assert!(hl.time_synced, "{hl:?}");
        assert!(hl.state_age_s < 0.5, "{hl:?}");
        assert!(!s.failsafe, "offboard after targets came");
        assert!(
            (v3(s.x_m) - Vector3::new(0.5, 0.0, -1.0)).norm() < 0.05,
            "{:?}",
            s.x_m
        );
        assert_eq!(hl.rx.dropped(), 0);
        assert_eq!(stats.rx.dropped(), 0);

        // Device gone.
        let _ = fly(&mut port, &mut link, 0.3);
        assert!(link.link_lost(t0.elapsed().as_nanos() as u64));
        assert!(port.stats().disconnects >= 1, "{:?}", port.stats());

        // A new device at the same path.
        let stop = Arc::new(AtomicBool::new(false));
        let h = spawn(stop.clone(), path.clone());
        let (states, _, _) = fly(&mut port, &mut link, 0.8);
        stop.store(true, Ordering::Relaxed);
        let stats = h.join().expect("thread").expect("serve");
        println!(
            "pty session 2: {states} states; emulator {stats:?}; port {:?}",
            port.stats()
        );
        assert!(states >= 50, "{states} states after the reconnect");
        assert!(port.stats().connects >= 2);
        assert!(stats.emu.targets_accepted >= 20);
        assert!(
            std::fs::symlink_metadata(&path).is_err(),
            "symlink removed on exit"
        );
    }
}
