//! The companion side of the autopilot link: a pure state machine fed the
//! received bytes and the host time, producing the frames to send.
//!
//! Out: `SET_ATTITUDE_TARGET` (#82) with the attitude `q_d` of (18)/(19)
//! (body FRD → NED) and the normalised thrust, body rates ignored, at the
//! controller's rate; `HEARTBEAT` (#0, `MAV_TYPE_ONBOARD_CONTROLLER`,
//! `MAV_AUTOPILOT_INVALID`) at 1 Hz; `TIMESYNC` (#111) requests.
//!
//! In: `HEARTBEAT` (mode → failsafe flag), `ATTITUDE_QUATERNION` (#31),
//! `LOCAL_POSITION_NED` (#32), `TIMESYNC`. A vehicle state is assembled on
//! every `LOCAL_POSITION_NED` with the latest attitude, if that attitude is
//! within `attitude_max_skew_s` of it, and stamped with the host-monotonic
//! time of the position sample (its `time_boot_ms` mapped through TIMESYNC).
//!
//! Only frames from the autopilot (`target_system`, `target_component`) are
//! used; the link is lost when no valid state arrived for longer than
//! `link_loss_limit_s`.

use crate::codec::{Endpoint, EndpointConfig, Msg, RxCounters, RxFrame};
use crate::timesync::TimeSync;
use haptop_config_schema as cs;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
    SET_ATTITUDE_TARGET_DATA, TIMESYNC_DATA,
};

/// PX4 custom main mode OFFBOARD (`custom_mode` bits 16..24).
pub const PX4_MAIN_MODE_OFFBOARD: u8 = 6;
/// PX4 custom main mode AUTO (`custom_mode` bits 16..24).
pub const PX4_MAIN_MODE_AUTO: u8 = 4;
/// PX4 AUTO sub mode LOITER (hold; `custom_mode` bits 24..32).
pub const PX4_SUB_MODE_AUTO_LOITER: u8 = 3;

/// `custom_mode` of a PX4 HEARTBEAT for a main and sub mode.
pub fn px4_custom_mode(main: u8, sub: u8) -> u32 {
    (u32::from(main) << 16) | (u32::from(sub) << 24)
}

/// PX4 main mode of a HEARTBEAT `custom_mode`.
pub fn px4_main_mode(custom_mode: u32) -> u8 {
    ((custom_mode >> 16) & 0xFF) as u8
}

/// `type_mask` of the attitude targets sent: body roll, pitch and yaw rates
/// ignored (attitude + thrust only).
pub fn attitude_target_type_mask() -> AttitudeTargetTypemask {
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
}

/// Parameters of the companion link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkParams {
    /// Own MAVLink system id \[1\]. Range 1..=255. Default 1 (a companion
    /// shares the vehicle's system id).
    pub system_id: u8,
    /// Own MAVLink component id \[1\]. Range 1..=255. Default 191
    /// (`MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// Autopilot system id: targets are addressed to it and only its frames
    /// are used \[1\]. Range 1..=255. Default 1.
    pub target_system: u8,
    /// Autopilot component id \[1\]. Range 1..=255. Default 1
    /// (`MAV_COMP_ID_AUTOPILOT1`).
    pub target_component: u8,
    /// Signing link id of outgoing frames \[1\]. Range 0..=255. Default 0.
    pub signing_link_id: u8,
    /// HEARTBEAT period \[s\]. Range \[0.1, 5\]. Default 1.0.
    pub heartbeat_period_s: f64,
    /// TIMESYNC request period \[s\]. Range \[0.01, 10\]. Default 0.1 (as PX4).
    pub timesync_period_s: f64,
    /// Longest TIMESYNC round trip used for the clock offset \[s\]. Range
    /// \[0.0005, 1\]. Default 0.01 (a serial link at 921600 Bd answers in
    /// ≈ 1–3 ms; longer round trips carry more asymmetry).
    pub timesync_rtt_max_s: f64,
    /// No valid state for longer than this → [`Link::link_lost`] \[s\]. Range
    /// \[0.005, 10\]. Default 0.1 (20 periods of the 200 Hz stream).
    pub link_loss_limit_s: f64,
    /// Largest age difference between the attitude and the position sample
    /// combined into one state \[s\]. Range \[0.001, 1\]. Default 0.02.
    pub attitude_max_skew_s: f64,
}

impl Default for LinkParams {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            signing_link_id: 0,
            heartbeat_period_s: 1.0,
            timesync_period_s: 0.1,
            timesync_rtt_max_s: 0.01,
            link_loss_limit_s: 0.1,
            attitude_max_skew_s: 0.02,
        }
    }
}

impl LinkParams {
    /// The section of the host file these parameters are read from.
    pub const SECTION: &'static str = "autopilot";

    /// The rows of `[autopilot]`, its MAVLink part; the serial-port part is
    /// [`crate::port::PortParams::PARAMS`]
    /// (`haptop_config_schema::Param`: key with unit, range, description).
    /// Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_u!(
            "system_id_num",
            "1",
            cs::cc(1.0, 255.0),
            "own MAVLink system id",
            u8,
            system_id
        ),
        cs::param_u!(
            "component_id_num",
            "1",
            cs::cc(1.0, 255.0),
            "own MAVLink component id (191 = onboard computer)",
            u8,
            component_id
        ),
        cs::param_u!(
            "target_system_num",
            "1",
            cs::cc(1.0, 255.0),
            "autopilot system id",
            u8,
            target_system
        ),
        cs::param_u!(
            "target_component_num",
            "1",
            cs::cc(1.0, 255.0),
            "autopilot component id",
            u8,
            target_component
        ),
        cs::param_u!(
            "signing_link_id_num",
            "1",
            cs::cc(0.0, 255.0),
            "MAVLink 2 signing link id",
            u8,
            signing_link_id
        ),
        cs::param_f!(
            "heartbeat_period_s",
            "s",
            cs::cc(0.1, 5.0),
            "HEARTBEAT period",
            heartbeat_period_s
        ),
        cs::param_f!(
            "timesync_period_s",
            "s",
            cs::cc(0.01, 10.0),
            "TIMESYNC request period",
            timesync_period_s
        ),
        cs::param_f!(
            "timesync_rtt_max_s",
            "s",
            cs::cc(0.0005, 1.0),
            "longest TIMESYNC round trip used",
            timesync_rtt_max_s
        ),
        cs::param_f!(
            "link_loss_limit_s",
            "s",
            cs::cc(0.005, 10.0),
            "no valid state for longer is a lost link",
            link_loss_limit_s
        ),
        cs::param_f!(
            "attitude_max_skew_s",
            "s",
            cs::cc(0.001, 1.0),
            "largest age difference of attitude and position in one state",
            attitude_max_skew_s
        ),
    ];
}

impl LinkParams {
    /// Rejects non-finite and out-of-range values, naming the field and its
    /// allowed range.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("system_id", self.system_id),
            ("component_id", self.component_id),
            ("target_system", self.target_system),
            ("target_component", self.target_component),
        ] {
            if v == 0 {
                return Err(format!("{name} = 0 is out of range: allowed 1..=255"));
            }
        }
        use haptop_core::check_range;
        check_range("heartbeat_period_s", self.heartbeat_period_s, 0.1, 5.0, "s")?;
        check_range("timesync_period_s", self.timesync_period_s, 0.01, 10.0, "s")?;
        check_range(
            "timesync_rtt_max_s",
            self.timesync_rtt_max_s,
            0.0005,
            1.0,
            "s",
        )?;
        check_range(
            "link_loss_limit_s",
            self.link_loss_limit_s,
            0.005,
            10.0,
            "s",
        )?;
        check_range(
            "attitude_max_skew_s",
            self.attitude_max_skew_s,
            0.001,
            1.0,
            "s",
        )?;
        Ok(())
    }
}

/// The vehicle state assembled from the autopilot's stream. All vectors NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotState {
    /// Host CLOCK_MONOTONIC time of the position sample \[ns\] (autopilot
    /// `time_boot_ms` mapped through TIMESYNC; ≤ the arrival time).
    pub t_ns: u64,
    /// Counter of assembled states.
    pub seq: u64,
    /// Autopilot boot time of the position sample \[ms\].
    pub time_boot_ms: u32,
    /// Autopilot boot time of the attitude sample \[ms\].
    pub att_time_boot_ms: u32,
    /// Position \[m\].
    pub x_m: [f64; 3],
    /// Velocity \[m/s\].
    pub v_mps: [f64; 3],
    /// Attitude, body FRD → NED, unit quaternion (w, x, y, z).
    pub q_wxyz: [f64; 4],
    /// Body rates, FRD \[rad/s\].
    pub omega_radps: [f64; 3],
    /// True unless the last HEARTBEAT reported offboard mode (the
    /// autopilot's own failsafe or any other mode holds the vehicle; also
    /// true before the first HEARTBEAT).
    pub failsafe: bool,
    /// True once a TIMESYNC round trip has been accepted (before that the
    /// stamp comes from arrival times).
    pub time_synced: bool,
}

/// Link health for the supervisor and the health sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkHealth {
    /// No valid state for longer than `link_loss_limit_s` (or none yet).
    pub link_lost: bool,
    /// Host time since the arrival of the last valid state \[s\]; +inf if none.
    pub state_age_s: f64,
    /// Host time since the last autopilot HEARTBEAT \[s\]; +inf if none.
    pub heartbeat_age_s: f64,
    /// A TIMESYNC round trip has been accepted.
    pub time_synced: bool,
    /// Autopilot clock − host clock \[ns\] (0 when unknown).
    pub clock_offset_ns: i64,
    /// Last accepted TIMESYNC round trip \[ns\].
    pub timesync_rtt_ns: u64,
    /// Receive counters (frames ok, bad CRC, unsigned, bad signature,
    /// replayed, parse errors, garbage bytes).
    pub rx: RxCounters,
    /// States assembled.
    pub states: u64,
    /// Authentic state messages with a non-finite or non-unit field (dropped).
    pub non_finite: u64,
    /// Position samples with the same `time_boot_ms` as the previous one
    /// (duplicates, dropped).
    pub out_of_order: u64,
    /// Position samples without an attitude within `attitude_max_skew_s`.
    pub unpaired: u64,
    /// Authentic frames from another system/component (ignored).
    pub foreign: u64,
    /// Autopilot reboots detected (`time_boot_ms` went back).
    pub autopilot_reboots: u64,
    /// Autopilot frames missing from the sequence numbers.
    pub lost_frames: u64,
    /// Frames queued for sending.
    pub tx_frames: u64,
    /// Frames dropped because the outbox was full.
    pub tx_dropped: u64,
    /// Attitude targets refused (non-finite or zero quaternion, non-finite
    /// thrust): nothing was sent.
    pub rejected_targets: u64,
    /// The autopilot reports that it is not in offboard mode.
    pub failsafe: bool,
}

#[derive(Clone, Copy, Debug)]
struct AttHalf {
    t_ms: u32,
    q: [f64; 4],
    omega: [f64; 3],
}

/// The companion side of the MAVLink link (see the module doc). Fixed size,
/// no heap allocation after construction.
pub struct Link {
    params: LinkParams,
    ep: Endpoint,
    ts: TimeSync,
    att: Option<AttHalf>,
    last_pos_ms: Option<u32>,
    state: Option<AutopilotState>,
    fresh: bool,
    t_last_state_ns: Option<u64>,
    t_last_hb_ns: Option<u64>,
    offboard: bool,
    next_hb_ns: u64,
    next_ts_ns: u64,
    last_seq: Option<u8>,
    states: u64,
    non_finite: u64,
    out_of_order: u64,
    unpaired: u64,
    foreign: u64,
    reboots: u64,
    lost_frames: u64,
    rejected_targets: u64,
}

fn s_to_ns(s: f64) -> u64 {
    (s * 1e9) as u64
}

impl Link {
    /// Validates `params`. `key = None` disables signing (bench only: then
    /// unsigned frames are accepted and none are signed). `sign_base_10us`:
    /// the signing timestamp at host time 0 (see
    /// [`crate::key::signing_base_10us`]).
    pub fn new(
        params: LinkParams,
        key: Option<[u8; 32]>,
        sign_base_10us: u64,
    ) -> Result<Self, String> {
        params.validate()?;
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
            ts: TimeSync::new(params.timesync_rtt_max_s),
            params,
            att: None,
            last_pos_ms: None,
            state: None,
            fresh: false,
            t_last_state_ns: None,
            t_last_hb_ns: None,
            offboard: false,
            next_hb_ns: 0,
            next_ts_ns: 0,
            last_seq: None,
            states: 0,
            non_finite: 0,
            out_of_order: 0,
            unpaired: 0,
            foreign: 0,
            reboots: 0,
            lost_frames: 0,
            rejected_targets: 0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &LinkParams {
        &self.params
    }

    /// Feeds bytes received from the port at host time `now_ns` and returns
    /// how many new vehicle states they completed: the measured `x`, `ẋ`
    /// fed back by the position controller, Eq. (24), and the attitude `R`
    /// of Eq. (2b) with the body rates `ω`. TIMESYNC requests from
    /// the autopilot are answered into the outbox. No heap allocation.
    pub fn receive(&mut self, now_ns: u64, bytes: &[u8]) -> u32 {
        self.receive_observed(now_ns, bytes, |_| {})
    }

    /// [`Link::receive`], calling `on_state` for every state assembled (the
    /// latest is also kept in [`Link::state`]). No heap allocation.
    pub fn receive_observed(
        &mut self,
        now_ns: u64,
        bytes: &[u8],
        mut on_state: impl FnMut(&AutopilotState),
    ) -> u32 {
        let mut rest = bytes;
        let mut n_states = 0;
        loop {
            let n = self.ep.push(rest);
            rest = &rest[n..];
            while let Some(f) = self.ep.next_frame() {
                if self.handle(now_ns, f) {
                    n_states += 1;
                    if let Some(s) = self.state.as_ref() {
                        on_state(s);
                    }
                }
            }
            if rest.is_empty() {
                break;
            }
        }
        n_states
    }

    fn handle(&mut self, now_ns: u64, f: RxFrame) -> bool {
        if f.system_id != self.params.target_system
            || f.component_id != self.params.target_component
        {
            self.foreign += 1;
            return false;
        }
        if let Some(last) = self.last_seq {
            self.lost_frames += u64::from(f.sequence.wrapping_sub(last).wrapping_sub(1));
        }
        self.last_seq = Some(f.sequence);
        match f.msg {
            Msg::Heartbeat(hb) => {
                self.t_last_hb_ns = Some(now_ns);
                self.offboard = px4_main_mode(hb.custom_mode) == PX4_MAIN_MODE_OFFBOARD;
                if let Some(s) = self.state.as_mut() {
                    s.failsafe = !self.offboard;
                }
                false
            }
            Msg::AttitudeQuaternion(a) => {
                let q = [
                    f64::from(a.q1),
                    f64::from(a.q2),
                    f64::from(a.q3),
                    f64::from(a.q4),
                ];
                let omega = [
                    f64::from(a.rollspeed),
                    f64::from(a.pitchspeed),
                    f64::from(a.yawspeed),
                ];
                let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                let ok =
                    n.is_finite() && (n - 1.0).abs() < 1e-3 && omega.iter().all(|w| w.is_finite());
                if !ok {
                    self.non_finite += 1;
                    return false;
                }
                self.att = Some(AttHalf {
                    t_ms: a.time_boot_ms,
                    q: [q[0] / n, q[1] / n, q[2] / n, q[3] / n],
                    omega,
                });
                false
            }
            Msg::LocalPositionNed(p) => {
                let x = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
                let v = [f64::from(p.vx), f64::from(p.vy), f64::from(p.vz)];
                if !(x.iter().chain(v.iter()).all(|c| c.is_finite())) {
                    self.non_finite += 1;
                    return false;
                }
                if let Some(last) = self.last_pos_ms {
                    if p.time_boot_ms == last {
                        self.out_of_order += 1;
                        return false;
                    }
                    if p.time_boot_ms < last {
                        // The boot clock went back: the autopilot rebooted
                        // (signed frames cannot be reordered on a serial line).
                        self.reboots += 1;
                        self.ts.reset();
                        self.att = self.att.filter(|a| a.t_ms <= p.time_boot_ms);
                    }
                }
                self.last_pos_ms = Some(p.time_boot_ms);
                let remote_ns = u64::from(p.time_boot_ms) * 1_000_000;
                self.ts.on_arrival(now_ns, remote_ns);
                let skew_ms = (self.params.attitude_max_skew_s * 1000.0) as i64;
                let att = match self.att {
                    Some(a) if (i64::from(a.t_ms) - i64::from(p.time_boot_ms)).abs() <= skew_ms => {
                        a
                    }
                    _ => {
                        self.unpaired += 1;
                        return false;
                    }
                };
                let t_ns = self.ts.to_host_ns(remote_ns, now_ns).unwrap_or(now_ns);
                self.states += 1;
                self.state = Some(AutopilotState {
                    t_ns,
                    seq: self.states,
                    time_boot_ms: p.time_boot_ms,
                    att_time_boot_ms: att.t_ms,
                    x_m: x,
                    v_mps: v,
                    q_wxyz: att.q,
                    omega_radps: att.omega,
                    failsafe: !self.offboard,
                    time_synced: self.ts.synced(),
                });
                self.fresh = true;
                self.t_last_state_ns = Some(now_ns);
                true
            }
            Msg::Timesync(t) => {
                if t.tc1 == 0 {
                    // A request from the autopilot: answer with our clock.
                    let reply = TIMESYNC_DATA {
                        tc1: (now_ns.min(i64::MAX as u64) as i64).max(1),
                        ts1: t.ts1,
                    };
                    self.ep.send(now_ns, &reply);
                } else {
                    self.ts.on_response(now_ns, t.tc1, t.ts1);
                }
                false
            }
            Msg::SetAttitudeTarget(_) | Msg::Other(_) => false,
        }
    }

    /// Latest assembled state.
    pub fn state(&self) -> Option<&AutopilotState> {
        self.state.as_ref()
    }

    /// The latest state if it was not taken yet.
    pub fn take_state(&mut self) -> Option<AutopilotState> {
        if self.fresh {
            self.fresh = false;
            self.state
        } else {
            None
        }
    }

    /// Queues a SET_ATTITUDE_TARGET with the attitude `q_d` of (18)/(19)
    /// (body FRD → NED, w x y z; normalised here) and the normalised thrust
    /// `hover_thrust_norm · T/(m g)` (clamped to \[0, 1\]); body rates are
    /// marked ignored. Eq. (18)/(19) output → the LL autopilot's (19).
    ///
    /// A non-finite or zero quaternion or a non-finite thrust sends nothing
    /// and is counted in `rejected_targets` (the autopilot then keeps its
    /// last target and falls back to its offboard-loss failsafe). Returns
    /// true when a frame was queued. No heap allocation.
    pub fn send_attitude_target(
        &mut self,
        now_ns: u64,
        q_d_wxyz: [f64; 4],
        thrust_norm: f64,
    ) -> bool {
        let n = q_d_wxyz.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(n.is_finite() && n > 1e-6 && thrust_norm.is_finite()) {
            self.rejected_targets += 1;
            return false;
        }
        let q = [
            (q_d_wxyz[0] / n) as f32,
            (q_d_wxyz[1] / n) as f32,
            (q_d_wxyz[2] / n) as f32,
            (q_d_wxyz[3] / n) as f32,
        ];
        let msg = SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: (now_ns / 1_000_000) as u32,
            q,
            body_roll_rate: 0.0,
            body_pitch_rate: 0.0,
            body_yaw_rate: 0.0,
            thrust: thrust_norm.clamp(0.0, 1.0) as f32,
            target_system: self.params.target_system,
            target_component: self.params.target_component,
            type_mask: attitude_target_type_mask(),
        };
        self.ep.send(now_ns, &msg)
    }

    /// Queues what is due at `now_ns`: the 1 Hz HEARTBEAT and the TIMESYNC
    /// request. Call once per cycle. No heap allocation.
    pub fn poll(&mut self, now_ns: u64) {
        if now_ns >= self.next_hb_ns {
            let hb = HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            };
            self.ep.send(now_ns, &hb);
            self.next_hb_ns = now_ns + s_to_ns(self.params.heartbeat_period_s);
        }
        if now_ns >= self.next_ts_ns {
            let ts1 = self.ts.request(now_ns);
            self.ep.send(now_ns, &TIMESYNC_DATA { tc1: 0, ts1 });
            self.next_ts_ns = now_ns + s_to_ns(self.params.timesync_period_s);
        }
    }

    /// Bytes to write to the port.
    pub fn outbox(&self) -> &[u8] {
        self.ep.outbox()
    }

    /// The first `n` outbox bytes were written.
    pub fn consume_outbox(&mut self, n: usize) {
        self.ep.consume_outbox(n);
    }

    /// The port was reopened (or closed): discards the outbox and any partial
    /// received frame, and forgets the clock mapping and the last sample
    /// times (the device behind the path may have rebooted or changed). The
    /// last state and the link-loss timer are kept. Replay protection is
    /// kept too: an old recording stays refused.
    pub fn reset_port(&mut self) {
        self.ep.clear_outbox();
        self.ep.reset_rx();
        self.last_seq = None;
        self.last_pos_ms = None;
        self.att = None;
        self.ts.reset();
    }

    /// True when no valid state arrived for longer than `link_loss_limit_s`
    /// before `now_ns`, or none ever did.
    pub fn link_lost(&self, now_ns: u64) -> bool {
        match self.t_last_state_ns {
            Some(t) => now_ns.saturating_sub(t) > s_to_ns(self.params.link_loss_limit_s),
            None => true,
        }
    }

    /// Autopilot boot time \[ms\] → host time \[ns\] (≤ `now_ns`), if known.
    pub fn host_time_of_boot_ms(&self, time_boot_ms: u32, now_ns: u64) -> Option<u64> {
        self.ts
            .to_host_ns(u64::from(time_boot_ms) * 1_000_000, now_ns)
    }

    /// Receive counters.
    pub fn counters(&self) -> RxCounters {
        self.ep.counters
    }

    /// Health at `now_ns`.
    pub fn health(&self, now_ns: u64) -> LinkHealth {
        let age =
            |t: Option<u64>| t.map_or(f64::INFINITY, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        LinkHealth {
            link_lost: self.link_lost(now_ns),
            state_age_s: age(self.t_last_state_ns),
            heartbeat_age_s: age(self.t_last_hb_ns),
            time_synced: self.ts.synced(),
            clock_offset_ns: self.ts.offset_ns().unwrap_or(0),
            timesync_rtt_ns: self.ts.last_rtt_ns,
            rx: self.ep.counters,
            states: self.states,
            non_finite: self.non_finite,
            out_of_order: self.out_of_order,
            unpaired: self.unpaired,
            foreign: self.foreign,
            autopilot_reboots: self.reboots,
            lost_frames: self.lost_frames,
            tx_frames: self.ep.tx_frames,
            tx_dropped: self.ep.tx_dropped,
            rejected_targets: self.rejected_targets,
            failsafe: !self.offboard,
        }
    }
}
