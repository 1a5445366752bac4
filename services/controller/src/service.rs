//! The controller service's cycle as one pure step: every decision the
//! `haptop-controller` process takes, so that the process shell and the
//! in-process flight run exactly the same code (issue 17).
//!
//! Per cycle ([`CtrlState::step`]): judge the trajectory setpoint (x_d, ẋ_d,
//! ẍ_d, ψ_d of (6)) and the vehicle state against the controller's age limits
//! ([`ipc_types::max_age::controller`]) and for plausibility
//! (`haptop_runtime::checks`), all through [`ipc_types::accept`]; run eq.
//! (24), (18)/(19) ([`Controller::step`]) on what is usable, with the failure
//! table's fallbacks (DESIGN.md):
//!
//! - trajectory setpoint stale or implausible: hold the last good x_d (and
//!   ψ_d) with zero velocity and acceleration, `holding = 1`. Before any
//!   setpoint, hold the vehicle's own position and heading.
//! - vehicle state stale or implausible: the level-hover target
//!   (`η_d = e3`, `T = m g`, the last good ψ_d), `holding = 1`.
//! - the MAVLink link to the autopilot lost (when the controller has one):
//!   `DEVICE_STALE`; the state it last delivered is not used (level hover in
//!   the record) and no target is sent, so that the autopilot's own
//!   offboard-loss failsafe holds the vehicle.
//!
//! Provenance (docs/latency.md): the command carries the `scan_t_ns` of the
//! setpoint it was computed from (of the held one while the setpoint is
//! stale; 0 before any, and 0 for the level hover, which uses none).
//!
//! No I/O, no clock, no heap allocation.

use crate::{AttitudeTarget, Controller, CtrlInput, CtrlParams};
use haptop_runtime::checks;
use ipc_types::{accept, fault, max_age, Aged, AttitudeCommand, TrajectorySetpoint, VehicleState};

/// The MAVLink link to the autopilot, as the step sees it (the link itself,
/// its bytes and its loss detection, `mavlink_link::Link::link_lost`, are the
/// shell's device I/O).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AutopilotLink {
    /// No valid autopilot state for longer than the link's
    /// `link_loss_limit_s` (or none yet).
    pub lost: bool,
}

/// What one controller cycle is given: per input, the newest sample held and
/// its age at the step clock (`Sub::aged(now)` in the shell).
#[derive(Clone, Copy, Debug, Default)]
pub struct CtrlInputs<'a> {
    /// The trajectory generator's setpoint.
    pub setpoint: Option<Aged<'a, TrajectorySetpoint>>,
    /// The vehicle state (from its topic, or from the MAVLink link).
    pub vehicle: Option<Aged<'a, VehicleState>>,
    /// `Some` when this controller talks to the autopilot over MAVLink
    /// (`--mavlink`/`--autopilot`, or a flight that models that link);
    /// `None`: the target only goes out as the published command.
    pub autopilot: Option<AutopilotLink>,
}

/// The reference held while the trajectory setpoint is stale or implausible.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hold {
    /// The x_d held (NED) \[m\]: the last good setpoint's, or the vehicle's
    /// position when there was none.
    pub x_d_m: [f64; 3],
    /// The ψ_d held \[rad\].
    pub yaw_d_rad: f64,
    /// `scan_t_ns` of the setpoint held \[ns\] (0: the vehicle's own position).
    pub scan_t_ns: u64,
}

/// What one controller cycle decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CtrlOutputs {
    /// The command, published every cycle. `t_ns` and `seq` are the
    /// publisher's, `written_ns` the shell's (the time its frame left); they
    /// are 0 here.
    pub command: AttitudeCommand,
    /// The target to send to the autopilot (`SET_ATTITUDE_TARGET`); `None`:
    /// send nothing (the link is lost). Always `Some` without a link.
    pub target: Option<AttitudeTarget>,
    /// `ipc_types::fault` bits of this cycle.
    pub faults: u32,
}

/// The controller service: its parameters and everything it carries from one
/// cycle to the next.
#[derive(Clone, Copy, Debug)]
pub struct CtrlState {
    ctrl: Controller,
    hold: Option<Hold>,
}

impl CtrlState {
    /// Validates `params` ([`CtrlParams::validate`]). No reference is held
    /// yet: the first cycle without a usable setpoint holds the vehicle's
    /// position.
    pub fn new(params: CtrlParams) -> Result<Self, String> {
        Ok(Self {
            ctrl: Controller::new(params, 0.0)?,
            hold: None,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &CtrlParams {
        &self.ctrl.params
    }

    /// The reference held when the setpoint is not usable: the last good
    /// setpoint's x_d and ψ_d (`None` before any setpoint and before a
    /// vehicle state to hold at).
    pub fn hold(&self) -> Option<&Hold> {
        self.hold.as_ref()
    }

    /// One cycle: eq. (24), (18)/(19) on the fresh and plausible inputs, with
    /// the fallbacks of the module doc. `now_ns` is the step clock the ages
    /// of `inp` were taken at; the controller keeps no timer of its own, so
    /// it judges only those ages. Deterministic; no heap allocation.
    pub fn step(&mut self, inp: &CtrlInputs, _now_ns: u64) -> CtrlOutputs {
        let mut faults = 0u32;
        let link_lost = inp.autopilot.is_some_and(|a| a.lost);
        if link_lost {
            faults |= fault::DEVICE_STALE;
        }
        let sp = accept(
            inp.setpoint,
            max_age::controller::TRAJECTORY_NS,
            checks::trajectory_setpoint_ok,
            fault::TRAJECTORY_STALE,
            &mut faults,
        )
        .copied();
        // A lost link delivers no state: what it held is from before the loss.
        let vehicle = if link_lost { None } else { inp.vehicle };
        let vs = accept(
            vehicle,
            max_age::controller::VEHICLE_NS,
            checks::vehicle_state_ok,
            fault::VEHICLE_STALE,
            &mut faults,
        )
        .copied();
        if let Some(s) = &sp {
            self.hold = Some(Hold {
                x_d_m: s.x_d_m,
                yaw_d_rad: s.yaw_d_rad,
                scan_t_ns: s.scan_t_ns,
            });
        }

        // (target, holding, scan_t_ns of the setpoint used)
        let (target, holding, scan_t_ns) = match vs {
            None => {
                let yaw = self.hold.map_or(0.0, |h| h.yaw_d_rad);
                (AttitudeTarget::level_hover(self.params(), yaw), true, 0)
            }
            Some(v) => match &sp {
                Some(s) => {
                    let inp = CtrlInput {
                        x_m: v.x_m,
                        v_mps: v.v_mps,
                        x_d_m: s.x_d_m,
                        v_d_mps: s.v_d_mps,
                        a_d_mps2: s.a_d_mps2,
                        yaw_d_rad: s.yaw_d_rad,
                    };
                    (self.ctrl.step(&inp), false, s.scan_t_ns)
                }
                None => {
                    // hold the last x_d with zero velocity; before any
                    // setpoint, hold where the vehicle is
                    let h = *self.hold.get_or_insert(Hold {
                        x_d_m: v.x_m,
                        yaw_d_rad: haptop_core::yaw_of_wxyz(v.q_wxyz),
                        scan_t_ns: 0,
                    });
                    let inp = CtrlInput {
                        x_m: v.x_m,
                        v_mps: v.v_mps,
                        x_d_m: h.x_d_m,
                        v_d_mps: [0.0; 3],
                        a_d_mps2: [0.0; 3],
                        yaw_d_rad: h.yaw_d_rad,
                    };
                    (self.ctrl.step(&inp), true, h.scan_t_ns)
                }
            },
        };
        if target.input_fault {
            faults |= fault::INPUT_IMPLAUSIBLE;
        }
        let command = AttitudeCommand {
            scan_t_ns,
            q_d_wxyz: target.q_d_wxyz,
            eta_d: target.eta_d,
            gamma_mps2: target.gamma_mps2,
            thrust_n: target.thrust_n,
            thrust_norm: target.thrust_norm,
            holding: holding as u8,
            ..AttitudeCommand::zeroed()
        };
        CtrlOutputs {
            command,
            // Link lost: send nothing; the autopilot's failsafe holds.
            target: (!link_lost).then_some(target),
            faults,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::step as eq24;
    use haptop_core::G_MPS2;

    const TRAJ: u64 = max_age::controller::TRAJECTORY_NS;
    const VEH: u64 = max_age::controller::VEHICLE_NS;
    /// The fake clock's start \[ns\].
    const T0: u64 = 1_000_000_000_000;

    fn state() -> CtrlState {
        CtrlState::new(CtrlParams::default()).expect("defaults are valid")
    }

    fn vehicle(x: [f64; 3], t_ns: u64) -> VehicleState {
        VehicleState {
            t_ns,
            seq: 1,
            x_m: x,
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..VehicleState::zeroed()
        }
    }

    fn setpoint(x_d: [f64; 3], v_d: [f64; 3], t_ns: u64) -> TrajectorySetpoint {
        TrajectorySetpoint {
            t_ns,
            seq: 1,
            x_d_m: x_d,
            v_d_mps: v_d,
            a_d_mps2: [0.1, 0.0, 0.0],
            yaw_d_rad: 0.3,
            ..TrajectorySetpoint::zeroed()
        }
    }

    /// One step at `now` on these samples, no autopilot link.
    fn run(
        st: &mut CtrlState,
        sp: Option<&TrajectorySetpoint>,
        vs: Option<&VehicleState>,
        now: u64,
    ) -> CtrlOutputs {
        run_link(st, sp, vs, None, now)
    }

    fn run_link(
        st: &mut CtrlState,
        sp: Option<&TrajectorySetpoint>,
        vs: Option<&VehicleState>,
        autopilot: Option<AutopilotLink>,
        now: u64,
    ) -> CtrlOutputs {
        let inp = CtrlInputs {
            setpoint: Aged::at(sp, now),
            vehicle: Aged::at(vs, now),
            autopilot,
        };
        st.step(&inp, now)
    }

    /// What eq. (24) alone gives for the same numbers (the vehicle at rest).
    fn expected(
        x: [f64; 3],
        x_d: [f64; 3],
        v_d: [f64; 3],
        a_d: [f64; 3],
        yaw: f64,
    ) -> AttitudeTarget {
        eq24(
            &CtrlParams::default(),
            &CtrlInput {
                x_m: x,
                v_mps: [0.0; 3],
                x_d_m: x_d,
                v_d_mps: v_d,
                a_d_mps2: a_d,
                yaw_d_rad: yaw,
            },
        )
    }

    fn assert_is(c: &AttitudeCommand, e: &AttitudeTarget) {
        assert_eq!(c.q_d_wxyz, e.q_d_wxyz);
        assert_eq!(c.eta_d, e.eta_d);
        assert_eq!(c.gamma_mps2, e.gamma_mps2);
        assert_eq!(c.thrust_n, e.thrust_n);
        assert_eq!(c.thrust_norm, e.thrust_norm);
    }

    fn assert_level_hover(c: &AttitudeCommand, yaw: f64) {
        let m_g = CtrlParams::default().mass_kg * G_MPS2;
        assert_eq!((c.holding, c.eta_d), (1, [0.0, 0.0, 1.0]));
        assert!((c.thrust_n - m_g).abs() < 1e-9, "{}", c.thrust_n);
        assert!(
            (haptop_core::yaw_of_wxyz(c.q_d_wxyz) - yaw).abs() < 1e-9,
            "{:?}",
            c.q_d_wxyz
        );
    }

    #[test]
    fn fresh_inputs_run_eq_24_unchanged() {
        let mut st = state();
        let now = T0;
        let x = [0.0, 0.0, -1.0];
        let x_d = [1.0, 0.5, -1.2];
        let vs = vehicle(x, now - 2_000_000);
        let sp = setpoint(x_d, [0.2, 0.0, 0.0], now - 3_000_000);
        let out = run(&mut st, Some(&sp), Some(&vs), now);
        assert_eq!(out.faults, 0);
        let e = expected(x, x_d, [0.2, 0.0, 0.0], [0.1, 0.0, 0.0], 0.3);
        assert_eq!(out.command.holding, 0);
        assert_is(&out.command, &e);
        assert_eq!(out.target, Some(e));
        // t_ns, seq and written_ns are the publisher's and the shell's
        let c = out.command;
        assert_eq!((c.t_ns, c.seq, c.written_ns), (0, 0, 0));
        // x_d is 1 m north of x: the thrust tilts north (η_d = γ/|γ| with
        // γ_x = sat(k_p x̃) < 0: the body z axis leans south-down)
        assert!(c.eta_d[0] < -0.1, "{:?}", c.eta_d);
        // both exactly at their limits: still fresh
        let vs = vehicle(x, now - VEH);
        let sp = setpoint(x_d, [0.2, 0.0, 0.0], now - TRAJ);
        let out = run(&mut st, Some(&sp), Some(&vs), now);
        assert_eq!((out.faults, out.command.holding), (0, 0));
        assert_is(&out.command, &e);
    }

    #[test]
    fn stale_trajectory_holds_the_last_x_d_at_zero_velocity() {
        let mut st = state();
        let now = T0;
        let x = [0.0, 0.0, -1.0];
        let x_d = [0.4, 0.0, -1.0];
        let sp = setpoint(x_d, [1.0, 0.0, 0.0], now);
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, now)), now);
        assert_eq!(out.faults, 0);
        // 1 ns past the controller's 50 ms limit nothing new from the
        // trajectory: its last sample must not be used as fresh
        let later = now + TRAJ + 1;
        let out = run(
            &mut st,
            Some(&sp),
            Some(&vehicle(x, later - 1_000_000)),
            later,
        );
        assert_eq!(out.faults, fault::TRAJECTORY_STALE);
        assert_eq!(out.command.holding, 1);
        // the last x_d held, its 1 m/s and its acceleration dropped
        let e = expected(x, x_d, [0.0; 3], [0.0; 3], 0.3);
        assert_is(&out.command, &e);
        assert_eq!(out.target, Some(e));
        assert_ne!(
            out.command.q_d_wxyz,
            expected(x, x_d, [1.0, 0.0, 0.0], [0.1, 0.0, 0.0], 0.3).q_d_wxyz
        );
        // none at all from now on (the publisher gone): the same hold
        let later = later + 5_000_000;
        let out = run(&mut st, None, Some(&vehicle(x, later)), later);
        assert_eq!(
            (out.faults, out.command.holding),
            (fault::TRAJECTORY_STALE, 1)
        );
        assert_is(&out.command, &e);
        // a fresh setpoint again: tracking resumes at once
        let sp = setpoint([0.0, 1.0, -1.0], [0.0; 3], later);
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, later)), later);
        assert_eq!((out.faults, out.command.holding), (0, 0));
        assert_is(
            &out.command,
            &expected(x, [0.0, 1.0, -1.0], [0.0; 3], [0.1, 0.0, 0.0], 0.3),
        );
    }

    #[test]
    fn a_setpoint_from_the_future_is_not_fresh() {
        let mut st = state();
        let x = [0.0, 0.0, -1.0];
        let ahead = ipc_types::input::FUTURE_TOLERANCE_NS + 1;
        let sp = setpoint([0.4, 0.0, -1.0], [0.0; 3], T0 + ahead);
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, T0)), T0);
        assert_eq!(
            (out.faults, out.command.holding),
            (fault::TRAJECTORY_STALE, 1)
        );
        // never stamped (t_ns = 0) is never fresh either
        let sp = setpoint([0.4, 0.0, -1.0], [0.0; 3], 0);
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, T0)), T0);
        assert_eq!(out.faults, fault::TRAJECTORY_STALE);
    }

    #[test]
    fn nan_setpoint_is_implausible_and_held_like_a_stale_one() {
        let mut st = state();
        let now = T0;
        let x = [0.0, 0.0, -1.0];
        let good = [0.3, -0.2, -1.0];
        run(
            &mut st,
            Some(&setpoint(good, [0.0; 3], now)),
            Some(&vehicle(x, now)),
            now,
        );
        let t = now + 5_000_000;
        let bad = setpoint([f64::NAN, 0.0, -1.0], [0.0; 3], t);
        let out = run(&mut st, Some(&bad), Some(&vehicle(x, t)), t);
        assert_eq!(out.faults, fault::INPUT_IMPLAUSIBLE);
        assert_eq!(out.command.holding, 1);
        let e = expected(x, good, [0.0; 3], [0.0; 3], 0.3);
        assert_is(&out.command, &e);
        assert!(
            out.command.q_d_wxyz.iter().all(|v| v.is_finite()) && out.command.thrust_n.is_finite()
        );
        // a NaN yaw alone is implausible too: x_d and ψ_d both held
        let t = t + 5_000_000;
        let bad = TrajectorySetpoint {
            yaw_d_rad: f64::NAN,
            ..setpoint([2.0, 0.0, -1.0], [0.0; 3], t)
        };
        let out = run(&mut st, Some(&bad), Some(&vehicle(x, t)), t);
        assert_eq!(
            (out.faults, out.command.holding),
            (fault::INPUT_IMPLAUSIBLE, 1)
        );
        assert_is(&out.command, &e);
        assert_eq!(st.hold().map(|h| h.x_d_m), Some(good));
    }

    #[test]
    fn stale_or_nan_vehicle_state_gives_level_hover() {
        let mut st = state();
        let now = T0;
        // never any vehicle state, before any setpoint: yaw 0
        let out = run(&mut st, None, None, now);
        assert_eq!(out.faults, fault::VEHICLE_STALE | fault::TRAJECTORY_STALE);
        assert_level_hover(&out.command, 0.0);
        assert_eq!(out.command.scan_t_ns, 0);
        assert_eq!(out.target.map(|t| t.eta_d), Some([0.0, 0.0, 1.0]));
        // a setpoint but no vehicle state: level hover at its yaw
        let sp = setpoint([5.0, 0.0, -1.0], [0.0; 3], now);
        let out = run(&mut st, Some(&sp), None, now);
        assert_eq!(out.faults, fault::VEHICLE_STALE);
        assert_level_hover(&out.command, 0.3);
        // a vehicle state 1 ns past the controller's 20 ms limit (not the
        // supervisor's 250 ms)
        let t = now + 5_000_000;
        let sp = setpoint([5.0, 0.0, -1.0], [0.0; 3], t);
        let vs = vehicle([0.0, 0.0, -1.0], t - VEH - 1);
        let out = run(&mut st, Some(&sp), Some(&vs), t);
        assert_eq!(out.faults, fault::VEHICLE_STALE);
        assert_level_hover(&out.command, 0.3);
        // NaN position
        let t = t + 5_000_000;
        let sp = setpoint([5.0, 0.0, -1.0], [0.0; 3], t);
        let vs = vehicle([f64::NAN, 0.0, -1.0], t);
        let out = run(&mut st, Some(&sp), Some(&vs), t);
        assert_eq!(out.faults, fault::INPUT_IMPLAUSIBLE);
        assert_level_hover(&out.command, 0.3);
        // a vehicle state that is not a rotation
        let vs = VehicleState {
            q_wxyz: [0.5, 0.0, 0.0, 0.0],
            ..vehicle([0.0, 0.0, -1.0], t)
        };
        let out = run(&mut st, Some(&sp), Some(&vs), t);
        assert_eq!(out.faults, fault::INPUT_IMPLAUSIBLE);
        assert_level_hover(&out.command, 0.3);
        // a fresh state again: eq. (24) at once
        let vs = vehicle([0.0, 0.0, -1.0], t);
        let out = run(&mut st, Some(&sp), Some(&vs), t);
        assert_eq!((out.faults, out.command.holding), (0, 0));
        assert_is(
            &out.command,
            &expected(
                [0.0, 0.0, -1.0],
                [5.0, 0.0, -1.0],
                [0.0; 3],
                [0.1, 0.0, 0.0],
                0.3,
            ),
        );
    }

    #[test]
    fn before_any_setpoint_the_vehicle_holds_where_it_is() {
        let mut st = state();
        let now = T0;
        let x = [2.0, -1.0, -1.0];
        // heading 0.7 rad: the hold keeps it
        let yaw = 0.7_f64;
        let vs = VehicleState {
            q_wxyz: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
            ..vehicle(x, now)
        };
        let out = run(&mut st, None, Some(&vs), now);
        assert_eq!(out.faults, fault::TRAJECTORY_STALE);
        assert_eq!((out.command.holding, out.command.scan_t_ns), (1, 0));
        // x_d = x, no error: exactly the hover thrust, level
        let e = expected(x, x, [0.0; 3], [0.0; 3], yaw);
        assert_is(&out.command, &e);
        assert!((out.command.eta_d[2] - 1.0).abs() < 1e-12);
        assert!((out.command.thrust_n - CtrlParams::default().mass_kg * G_MPS2).abs() < 1e-9);
        // the vehicle drifts: the hold stays where it was taken
        let t = now + 5_000_000;
        let x2 = [2.5, -1.0, -1.0];
        let vs2 = VehicleState {
            x_m: x2,
            t_ns: t,
            ..vs
        };
        let out = run(&mut st, None, Some(&vs2), t);
        assert_eq!(out.command.holding, 1);
        assert_is(&out.command, &expected(x2, x, [0.0; 3], [0.0; 3], yaw));
        assert_eq!(
            st.hold().copied(),
            Some(Hold {
                x_d_m: x,
                yaw_d_rad: haptop_core::yaw_of_wxyz(vs.q_wxyz),
                scan_t_ns: 0
            })
        );
    }

    #[test]
    fn the_command_carries_the_scan_stamp_of_the_setpoint_it_used() {
        let mut st = state();
        let now = T0;
        let x = [0.0, 0.0, -1.0];
        let scan = now - 40_000_000;
        let sp = TrajectorySetpoint {
            scan_t_ns: scan,
            ..setpoint([0.2, 0.0, -1.0], [0.0; 3], now)
        };
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, now)), now);
        assert_eq!(out.command.scan_t_ns, scan);
        // the setpoint goes stale: the held x_d's stamp
        let later = now + TRAJ + 10_000_000;
        let out = run(&mut st, Some(&sp), Some(&vehicle(x, later)), later);
        assert_eq!(out.faults, fault::TRAJECTORY_STALE);
        assert_eq!((out.command.holding, out.command.scan_t_ns), (1, scan));
        // vehicle state stale: level hover, computed from no setpoint
        let later = later + VEH + 5_000_000;
        let sp2 = TrajectorySetpoint {
            scan_t_ns: scan + 25_000_000,
            ..setpoint([0.2, 0.0, -1.0], [0.0; 3], later)
        };
        let out = run(&mut st, Some(&sp2), Some(&vehicle(x, now)), later);
        assert_eq!(out.faults, fault::VEHICLE_STALE);
        assert_eq!(out.command.scan_t_ns, 0);
        // and the new setpoint is used as soon as the vehicle is back
        let out = run(&mut st, Some(&sp2), Some(&vehicle(x, later)), later);
        assert_eq!(out.command.scan_t_ns, scan + 25_000_000);
        // before any setpoint, holding the vehicle's own position: none
        let mut st = state();
        let out = run(&mut st, None, Some(&vehicle(x, now)), now);
        assert_eq!(out.command.scan_t_ns, 0);
    }

    #[test]
    fn a_lost_autopilot_link_is_a_fault_and_sends_no_target() {
        let mut st = state();
        let now = T0;
        let x = [0.0, 0.0, -1.0];
        let sp = setpoint([0.5, 0.0, -1.0], [0.0; 3], now);
        let vs = vehicle(x, now);
        let up = Some(AutopilotLink { lost: false });
        let lost = Some(AutopilotLink { lost: true });
        // link up: eq. (24), sent
        let out = run_link(&mut st, Some(&sp), Some(&vs), up, now);
        let e = expected(x, [0.5, 0.0, -1.0], [0.0; 3], [0.1, 0.0, 0.0], 0.3);
        assert_eq!((out.faults, out.target), (0, Some(e)));
        // link lost: even a state that looks fresh is not used, nothing sent,
        // the record shows the level hover the autopilot's failsafe holds
        let out = run_link(&mut st, Some(&sp), Some(&vs), lost, now);
        assert_eq!(out.faults, fault::DEVICE_STALE | fault::VEHICLE_STALE);
        assert_eq!(out.target, None);
        assert_level_hover(&out.command, 0.3);
        assert_eq!(out.command.scan_t_ns, 0);
        // no state ever, link lost (no autopilot yet)
        let mut st = state();
        let out = run_link(&mut st, None, None, lost, now);
        assert_eq!(
            out.faults,
            fault::DEVICE_STALE | fault::VEHICLE_STALE | fault::TRAJECTORY_STALE
        );
        assert_eq!(out.target, None);
        // back: sent again
        let out = run_link(&mut st, Some(&sp), Some(&vs), up, now);
        assert_eq!((out.faults, out.target), (0, Some(e)));
    }

    #[test]
    fn the_same_inputs_give_the_same_outputs() {
        // the in-process flight and the process must agree: no hidden input
        let mut a = state();
        let mut b = state();
        let x = [0.1, 0.0, -1.0];
        for k in 0..200u64 {
            let t = T0 + k * 5_000_000;
            let sp = setpoint([0.5, 0.002 * k as f64, -1.0], [0.1, 0.0, 0.0], t);
            let sp = (k % 7 != 3).then_some(sp);
            let vs = vehicle(x, t - (k % 5) * 6_000_000);
            let oa = run(&mut a, sp.as_ref(), Some(&vs), t);
            let ob = run(&mut b, sp.as_ref(), Some(&vs), t);
            assert_eq!(oa, ob, "cycle {k}");
        }
    }

    #[test]
    fn invalid_parameters_are_refused() {
        let p = CtrlParams {
            mass_kg: f64::NAN,
            ..CtrlParams::default()
        };
        assert!(CtrlState::new(p).unwrap_err().contains("mass_kg"));
        let s = state();
        assert_eq!(*s.params(), CtrlParams::default());
        assert!(s.hold().is_none());
    }
}
