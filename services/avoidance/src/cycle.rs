//! The avoidance step behind its former interface, for `haptop replay`
//! (`services/recorder/src/replay.rs`), which judges freshness itself and
//! hands the step already-fresh samples. Everything here forwards to the
//! service's one step, [`crate::AvoidanceState::step`] (`src/step.rs`), so
//! a replay still runs exactly the code the process runs. Remove this
//! module once replay calls that step with aged inputs.

use crate::AvoidParams;
use ipc_types::{
    Aged, JoystickSetpoint, LaserScan, ObstacleVelocity, TrajectorySetpoint, VehicleState,
};

/// The age limits the step judges by, under their former names: aliases of
/// `ipc_types::max_age::avoidance` (declared there once), not limits of
/// their own.
pub use ipc_types::max_age::avoidance::{
    JOYSTICK_NS as JOYSTICK_MAX_AGE_NS, LASER_SCAN_NS as LASER_MAX_AGE_NS,
    TRAJECTORY_NS as TRAJECTORY_MAX_AGE_NS, VEHICLE_NS as VEHICLE_MAX_AGE_NS,
};

/// The newest sample of each input that the caller judged fresh under the
/// limits above (`None`: stale or never received). Plausibility is judged
/// by the step.
#[derive(Clone, Copy, Default)]
pub struct CycleInputs<'a> {
    pub scan: Option<&'a LaserScan>,
    pub vehicle: Option<&'a VehicleState>,
    pub setpoint: Option<&'a TrajectorySetpoint>,
    pub joystick: Option<&'a JoystickSetpoint>,
}

/// What one cycle produced.
#[derive(Clone, Copy)]
pub struct CycleOutput {
    /// The sample to publish (`t_ns`/`seq` are the publisher's).
    pub vel: ObstacleVelocity,
    /// `ipc_types::fault` bits of this cycle.
    pub faults: u32,
    /// A new scan was projected this cycle: [`AvoidanceState::features`]
    /// holds its features (and [`crate::AvoidanceState::obstacle_map`] its
    /// map).
    pub projected: bool,
}

/// The service's state ([`crate::AvoidanceState`]) stepped with
/// already-fresh inputs and the parameters given per call.
#[derive(Clone)]
pub struct AvoidanceState(crate::AvoidanceState);

impl Default for AvoidanceState {
    fn default() -> Self {
        Self::new()
    }
}

impl AvoidanceState {
    /// Nothing seen yet (default parameters until the first [`step`](Self::step)).
    pub fn new() -> Self {
        Self(crate::AvoidanceState::new(AvoidParams::default()))
    }

    /// The service's state.
    pub fn inner(&self) -> &crate::AvoidanceState {
        &self.0
    }

    /// The features of the last projected scan.
    pub fn features(&self) -> &crate::Features {
        self.0.features()
    }

    /// Whether features of a usable scan are held.
    pub fn has_features(&self) -> bool {
        self.0.has_features()
    }

    /// `t_ns` of the last projected scan.
    pub fn last_scan_t_ns(&self) -> u64 {
        self.0.last_scan_t_ns()
    }

    /// One cycle of [`crate::AvoidanceState::step`] with parameters `p` on
    /// inputs the caller found fresh: each is handed to the step with age 0
    /// (fresh under every limit; a sample never stamped, `t_ns = 0`, is
    /// still stale).
    pub fn step(&mut self, inp: &CycleInputs, p: &AvoidParams) -> CycleOutput {
        if self.0.params() != p {
            self.0.set_params(*p);
        }
        fn now<T>(x: Option<&T>) -> Option<Aged<'_, T>> {
            x.map(|sample| Aged { sample, age_ns: 0 })
        }
        let out = self.0.step(
            &crate::AvoidanceInputs {
                scan: now(inp.scan),
                vehicle: now(inp.vehicle),
                setpoint: now(inp.setpoint),
                joystick: now(inp.joystick),
            },
            0,
        );
        CycleOutput {
            vel: out.vel,
            faults: out.faults,
            projected: out.map.is_some(),
        }
    }
}
