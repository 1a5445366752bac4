//! The haptic process's one step: everything it decides each 1 ms cycle.
//!
//! [`HapticCycle::step`] takes the newest sample of each input with its age
//! ([`HapticInputs`], built by the process shell from its subscribers or by
//! the in-process flight from the samples it models) and returns the samples
//! to publish ([`HapticStepOut`]). It judges every input with
//! [`ipc_types::accept`] against [`ipc_types::max_age::haptic`], applies the
//! failure table's fallbacks (DESIGN.md), runs [`HapticLoop::step`] —
//! mapping (3), walls through (10), F_ob (11), F_err (12), membrane, F_e
//! (13), F_m (14) — and sets the fault bits. No I/O, no clock (time comes in
//! as `now_ns`), no heap allocation after construction.
//!
//! Fallbacks:
//! - device stale (> [`max_age::haptic::DEVICE_NS`]) or implausible: zero
//!   force, and the joystick setpoint is published with `device_ok = 0`,
//!   x_r held and ẋ_r = 0, so the vehicle side knows the operator is gone
//!   (the trajectory holds; the supervisor's safe hover). The loop is not
//!   advanced. A device back after more than [`DEVICE_RAMP_RESET_NS`] ramps
//!   its force in again; after a shorter gap the loop resumes where it was;
//! - vehicle feedback (x or x_d) stale (> [`max_age::haptic::FEEDBACK_NS`])
//!   or implausible: `feedback_valid = false`: F_err and F_ob fade out;
//! - obstacle map stale (> [`max_age::haptic::OBSTACLE_MAP_NS`]) or
//!   implausible ([`obstacle_map_ok`]): the walls are cleared (render
//!   nothing rather than an old map);
//! - supervisor state stale (> [`max_age::haptic::SUPERVISOR_NS`]): not a
//!   fault (the ground domain may not carry it); its mode is then unknown.
//!
//! Anchoring (3): when the supervisor's mode goes from safe hover (or
//! start-up) back to normal, the mapping is re-anchored so that x_r = x_d
//! for the current handle position: no setpoint jump. The trajectory
//! generator's own short fallbacks (its setpoint's mode) do not re-anchor:
//! that would pull x_r back by the tracking lag each time. A cycle started
//! without a vehicle position ([`HapticCycle::restore`] with none) anchors on
//! the first fresh feedback, x_r = x_d (or the vehicle's position before the
//! trajectory runs), and publishes no joystick setpoint before that.

use ipc_types::{
    accept, fault, judge, max_age, svc, Aged, DeviceCommand, DeviceState, HapticState,
    JoystickSetpoint, Mode, ObstacleMap, SupervisorState, TrajectorySetpoint, VehicleState,
    MAX_BEAMS, SERVICES,
};

use haptop_runtime::checks;

use crate::{HapticInput, HapticLoop, HapticOutput, HapticParams};

/// The loop period \[s\]: the haptic service's period in the contract
/// (`ipc_types::SERVICES`, 1 kHz, §4.4). One period is integrated per step:
/// the service loop runs the cycles a stall skipped right after it, so fixed
/// steps follow real time (as the in-process flight's fixed step does).
pub const PERIOD_S: f64 = SERVICES[svc::HAPTIC as usize].period_us as f64 * 1e-6;

/// A device stale for this long \[ns\] ramps its force in again (over
/// `ramp_s`) when it returns; a shorter gap (a late sample) resumes at once,
/// so that the gravity compensation of (14) does not drop out each time.
pub const DEVICE_RAMP_RESET_NS: u64 = 200_000_000;

/// A plausible obstacle map: at most [`MAX_BEAMS`] points, of which at most
/// `n` valid. (Non-finite points are "no return" and break a wall.)
pub fn obstacle_map_ok(m: &ObstacleMap) -> bool {
    (m.n as usize) <= MAX_BEAMS && m.n_valid <= m.n
}

/// The newest sample of each input of one step, with its age at the step
/// clock (`None`: none received yet).
#[derive(Debug, Clone, Copy, Default)]
pub struct HapticInputs<'a> {
    /// The handle, q_m and q̇_m of (1).
    pub device: Option<Aged<'a, DeviceState>>,
    /// x_d (walls (10), F_err (12)).
    pub setpoint: Option<Aged<'a, TrajectorySetpoint>>,
    /// x (F_err (12)); the anchor before the trajectory runs.
    pub vehicle: Option<Aged<'a, VehicleState>>,
    /// The §4.2 features, rendered as walls.
    pub map: Option<Aged<'a, ObstacleMap>>,
    /// The flight mode (re-anchoring on recovery).
    pub supervisor: Option<Aged<'a, SupervisorState>>,
}

/// What one step publishes. `t_ns` and `seq` of the samples are left zero:
/// they are the publisher's.
#[derive(Debug, Clone, Copy)]
pub struct HapticStepOut {
    /// The device force, every step (zero while the device is not ok).
    pub command: DeviceCommand,
    /// The operator's reference x_r, ẋ_r (3); `None` until the mapping is
    /// anchored.
    pub joystick: Option<JoystickSetpoint>,
    /// The loop's state, for recording and plots.
    pub state: HapticState,
    /// [`fault`] bits of this step (stale or implausible inputs).
    pub faults: u32,
    /// The loop's output held by this step (the last one computed; on a
    /// step without a device, the one before it).
    pub out: HapticOutput,
}

/// The haptic process's state: the loop and everything the process carries
/// between its cycles.
#[derive(Debug, Clone)]
pub struct HapticCycle {
    hl: HapticLoop,
    anchored: bool,
    /// (seq, t_ns) of the map shown.
    last_map: (u64, u64),
    map_shown: bool,
    pts: Box<[[f64; 2]; MAX_BEAMS]>,
    last_sup_mode: Option<Mode>,
    /// Since when the device is stale (None = fresh).
    device_lost_ns: Option<u64>,
    out: HapticOutput,
    /// The last plausible handle position.
    q_m: [f64; 3],
}

impl HapticCycle {
    /// A cycle anchored with its centre of operation at `x0` (NED \[m\],
    /// e.g. the vehicle's start): the joystick setpoint is published from the
    /// first step. Allocates the map buffers. The parameters should have
    /// passed [`HapticParams::validate`] (see [`HapticLoop::new`]).
    pub fn new(p: HapticParams, x0: [f64; 3]) -> Self {
        let mut c = Self::build(p, x0);
        c.anchored = true;
        c
    }

    /// A cycle not anchored yet: it anchors on the first step with a fresh
    /// device and feedback (x_r = x_d, or the vehicle's position before the
    /// trajectory runs) and publishes no joystick setpoint before.
    pub fn unanchored(p: HapticParams) -> Self {
        Self::build(p, [0.0; 3])
    }

    /// The start of the process, also after a restart: anchored on the
    /// vehicle's position when its latest sample (`vehicle`, aged at the
    /// start) is fresh (under [`max_age::haptic::FEEDBACK_NS`]) and
    /// plausible, else [`HapticCycle::unanchored`].
    pub fn restore(p: HapticParams, vehicle: Option<Aged<'_, VehicleState>>) -> Self {
        match judge(
            vehicle,
            max_age::haptic::FEEDBACK_NS,
            checks::vehicle_state_ok,
        )
        .0
        {
            Some(v) => Self::new(p, v.x_m),
            None => Self::unanchored(p),
        }
    }

    fn build(p: HapticParams, x0: [f64; 3]) -> Self {
        let hl = HapticLoop::new(p, x0);
        let out = HapticOutput {
            x_r: hl.mapping().x_r(),
            x_c: hl.mapping().x_c(),
            ..HapticOutput::default()
        };
        Self {
            hl,
            anchored: false,
            last_map: (0, 0),
            map_shown: false,
            pts: Box::new([[f64::NAN; 2]; MAX_BEAMS]),
            last_sup_mode: None,
            device_lost_ns: None,
            out,
            q_m: [0.0; 3],
        }
    }

    /// Whether the mapping is anchored (a joystick setpoint is published).
    pub fn anchored(&self) -> bool {
        self.anchored
    }

    /// The loop (3), (10)–(14).
    pub fn haptic_loop(&self) -> &HapticLoop {
        &self.hl
    }

    /// The loop's last output.
    pub fn last_output(&self) -> &HapticOutput {
        &self.out
    }

    /// New map → walls; stale or implausible map → no walls.
    fn update_walls(&mut self, map: Option<Aged<'_, ObstacleMap>>, faults: &mut u32) {
        match accept(
            map,
            max_age::haptic::OBSTACLE_MAP_NS,
            obstacle_map_ok,
            fault::LASER_STALE,
            faults,
        ) {
            Some(m) => {
                if (m.seq, m.t_ns) != self.last_map {
                    self.last_map = (m.seq, m.t_ns);
                    let n = m.n as usize;
                    for (dst, src) in self.pts.iter_mut().zip(m.xy_m[..n].iter()) {
                        *dst = [f64::from(src[0]), f64::from(src[1])];
                    }
                    self.hl.set_obstacles(&self.pts[..n]);
                    self.map_shown = true;
                }
            }
            None => {
                if self.map_shown {
                    self.hl.clear_obstacles();
                    self.map_shown = false;
                }
                self.last_map = (0, 0);
            }
        }
    }

    /// One 1 ms cycle at the step clock `now_ns` (the time the cycle was
    /// due): judges the inputs, renders the map, (re-)anchors (3), steps the
    /// loop (3), (10)–(14) by [`PERIOD_S`] and builds the samples to
    /// publish, with the fallbacks of the module doc. Allocation-free.
    pub fn step(&mut self, inp: &HapticInputs<'_>, now_ns: u64) -> HapticStepOut {
        let mut faults = 0u32;
        let dev = accept(
            inp.device,
            max_age::haptic::DEVICE_NS,
            checks::device_state_ok,
            fault::DEVICE_STALE,
            &mut faults,
        )
        .copied();
        let sp = accept(
            inp.setpoint,
            max_age::haptic::FEEDBACK_NS,
            checks::trajectory_setpoint_ok,
            fault::TRAJECTORY_STALE,
            &mut faults,
        )
        .map(|s| s.x_d_m);
        let veh = accept(
            inp.vehicle,
            max_age::haptic::FEEDBACK_NS,
            checks::vehicle_state_ok,
            fault::VEHICLE_STALE,
            &mut faults,
        )
        .map(|v| v.x_m);
        self.update_walls(inp.map, &mut faults);
        // A stale supervisor state is no fault here: its mode is unknown.
        let sup_mode = judge(inp.supervisor, max_age::haptic::SUPERVISOR_NS, |_| true)
            .0
            .map(|s| Mode::from_u8(s.mode));

        // anchoring at start, re-anchoring after a safe hover
        if let Some(d) = &dev {
            if !self.anchored {
                // x_r = x_d (no setpoint jump); before the trajectory runs,
                // the vehicle's position
                if let Some(x0) = sp.or(veh) {
                    self.hl.reanchor(d.q_m, x0);
                    self.anchored = true;
                }
            } else if let Some(x_d) = sp {
                // only the supervisor's recovery: the trajectory's own brief
                // fallbacks (a late sample) must not pull x_r back each time
                if recovered(self.last_sup_mode, sup_mode) {
                    self.hl.reanchor(d.q_m, x_d);
                }
            }
        }
        if sup_mode.is_some() {
            self.last_sup_mode = sup_mode;
        }

        let feedback_valid = sp.is_some() && veh.is_some();
        match &dev {
            Some(d) => {
                self.device_lost_ns = None;
                self.q_m = d.q_m;
                let hin = HapticInput {
                    q_m: d.q_m,
                    qd_m: d.qd_m_mps,
                    x_m: veh.unwrap_or([f64::NAN; 3]),
                    x_d: sp.unwrap_or([f64::NAN; 3]),
                    feedback_valid,
                };
                self.out = self.hl.step(&hin, PERIOD_S);
                if self.out.input_fault {
                    faults |= fault::INPUT_IMPLAUSIBLE;
                }
            }
            None => {
                // zero force now; the loop is not advanced (x_r held). A
                // device gone for DEVICE_RAMP_RESET_NS ramps its force in
                // again when it returns: a non-finite handle makes the loop
                // restart its ramp. A shorter gap resumes where it was.
                let since = *self.device_lost_ns.get_or_insert(now_ns);
                if now_ns.saturating_sub(since) >= DEVICE_RAMP_RESET_NS && !self.out.input_fault {
                    let nan = HapticInput {
                        q_m: [f64::NAN; 3],
                        qd_m: [f64::NAN; 3],
                        x_m: [f64::NAN; 3],
                        x_d: [f64::NAN; 3],
                        feedback_valid: false,
                    };
                    self.out = self.hl.step(&nan, PERIOD_S);
                }
            }
        }

        let o = &self.out;
        let device_ok = dev.is_some() && !o.input_fault;
        let force_n = if device_ok { o.force_n } else { [0.0; 3] };
        let joystick = self.anchored.then(|| JoystickSetpoint {
            x_r_m: o.x_r,
            xd_r_mps: if device_ok { o.xd_r } else { [0.0; 3] },
            q_m: self.q_m,
            in_sphere: o.in_sphere as u8,
            device_ok: device_ok as u8,
            ..JoystickSetpoint::zeroed()
        });
        HapticStepOut {
            command: DeviceCommand {
                force_n,
                ..DeviceCommand::zeroed()
            },
            joystick,
            state: HapticState {
                q_m: self.q_m,
                q_proxy_m: o.q_proxy,
                f_ob_n: o.f_ob_n,
                f_err_n: o.f_err_n,
                f_mem_n: o.f_mem_n,
                f_m_n: o.f_m_n,
                force_n,
                x_c_m: o.x_c,
                n_segments: o.n_segments,
                contact: o.contact as u8,
                in_sphere: o.in_sphere as u8,
                feedback_ok: feedback_valid as u8,
                ..HapticState::zeroed()
            },
            faults,
            out: *o,
        }
    }
}

/// True on a safe-hover (or start-up) → normal edge of the supervisor's mode.
fn recovered(prev: Option<Mode>, now: Option<Mode>) -> bool {
    matches!(
        (prev, now),
        (Some(Mode::SafeHover | Mode::Startup), Some(Mode::Normal))
    )
}
