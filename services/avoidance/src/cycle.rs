//! One cycle of the avoidance service as a pure step: §4.2 on each new
//! scan, (7)(8)(23) and §4.3 every cycle, with the failure table's
//! fallbacks. The process shell (`src/main.rs`) feeds it the fresh samples
//! of its subscriptions; `haptop replay` feeds it recorded ones, so both run
//! exactly this code. No allocation.

use crate::{AvoidParams, BlindMemory, BlindSpot, Features, ScanGeometry, MAX_BEAMS};
use haptop_runtime::checks;
use ipc_types::{
    fault, JoystickSetpoint, LaserScan, ObstacleVelocity, TrajectorySetpoint, VehicleState,
};

/// Age limit of a laser scan \[ns\]: 3 periods of the 40 Hz scanner. The age
/// is that of the scan's acquisition time.
pub const LASER_MAX_AGE_NS: u64 = 75_000_000;
/// Age limit of the vehicle state (pose for the projection) \[ns\].
pub const VEHICLE_MAX_AGE_NS: u64 = 20_000_000;
/// Age limit of the trajectory setpoint (x_d, x̂_r) \[ns\].
pub const TRAJECTORY_MAX_AGE_NS: u64 = 50_000_000;
/// Age limit of the joystick setpoint (blind-spot rule) \[ns\].
pub const JOYSTICK_MAX_AGE_NS: u64 = 50_000_000;

/// The newest sample of each input that is younger than its age limit
/// (`None`: stale or never received). Plausibility is checked by the step.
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
    /// holds its features (the shell publishes them as the obstacle map).
    pub projected: bool,
}

/// A fresh input if plausible; a stale one sets `stale_bit`, an
/// implausible one `INPUT_IMPLAUSIBLE`.
fn pick<'a, T>(
    x: Option<&'a T>,
    ok: fn(&T) -> bool,
    stale_bit: u32,
    faults: &mut u32,
) -> Option<&'a T> {
    match x {
        None => {
            *faults |= stale_bit;
            None
        }
        Some(v) if ok(v) => Some(v),
        Some(_) => {
            *faults |= fault::INPUT_IMPLAUSIBLE;
            None
        }
    }
}

/// The state the avoidance service carries from cycle to cycle: the
/// projected features, the blind-sector memory and the blind-spot gate.
/// About 80 kB (boxed buffers): build one and reuse it.
#[derive(Clone)]
pub struct AvoidanceState {
    features: Box<Features>,
    memory: Box<BlindMemory>,
    blind: BlindSpot,
    have_features: bool,
    /// (seq, t_ns) of the last scan projected.
    last_scan: (u64, u64),
    scan_ok: bool,
}

impl Default for AvoidanceState {
    fn default() -> Self {
        Self::new()
    }
}

impl AvoidanceState {
    pub fn new() -> Self {
        Self {
            features: Box::default(),
            memory: Box::default(),
            blind: BlindSpot::new(),
            have_features: false,
            last_scan: (0, 0),
            scan_ok: false,
        }
    }

    /// The features of the last projected scan.
    pub fn features(&self) -> &Features {
        &self.features
    }

    /// Whether features of a usable scan are held.
    pub fn has_features(&self) -> bool {
        self.have_features
    }

    /// `t_ns` of the last projected scan.
    pub fn last_scan_t_ns(&self) -> u64 {
        self.last_scan.1
    }

    fn drop_laser_state(&mut self) {
        self.scan_ok = false;
        self.have_features = false;
        self.memory.clear();
    }

    /// Projects a new scan (§4.2) with the pose `v`, after ageing the
    /// previous scan's features into the blind memory.
    fn process_scan(
        &mut self,
        s: &LaserScan,
        v: &VehicleState,
        p: &AvoidParams,
        faults: &mut u32,
    ) -> bool {
        let n = s.n_ranges as usize;
        let geom = ScanGeometry {
            n,
            angle_min_rad: s.angle_min_rad,
            angle_increment_rad: s.angle_increment_rad,
        };
        let t_s = s.t_ns as f64 * 1e-9;
        let yaw = haptop_core::yaw_of_wxyz(v.q_wxyz);
        if self.have_features {
            let prev_s = self.last_scan.1 as f64 * 1e-9;
            self.memory
                .update(&self.features, prev_s, t_s, v.x_m, yaw, &geom, p);
        }
        let st = crate::project_scan(
            &s.ranges_mm[..n.min(MAX_BEAMS)],
            &geom,
            v.x_m,
            v.q_wxyz,
            p,
            &mut self.features,
        );
        self.last_scan = (s.seq, s.t_ns);
        if st.scan_fault {
            *faults |= fault::INPUT_IMPLAUSIBLE;
            self.drop_laser_state();
            return false;
        }
        self.scan_ok = true;
        self.have_features = true;
        true
    }

    /// One cycle. Fallbacks (DESIGN.md failure table):
    /// - laser scan stale, corrupt header or rejected by `project_scan`:
    ///   `laser_ok = 0`, v_ob = 0 (a corrupt scan also drops the features
    ///   and the blind memory; a stale one keeps them);
    /// - vehicle state stale or implausible: a new scan cannot be projected:
    ///   `laser_ok = 0` (the scan is projected once a fresh pose arrives
    ///   while it is still fresh);
    /// - trajectory setpoint stale: v_ob around the vehicle's position
    ///   instead of x_d;
    /// - joystick setpoint or x̂_r unavailable: no blind-spot demand.
    pub fn step(&mut self, inp: &CycleInputs, p: &AvoidParams) -> CycleOutput {
        let mut faults = 0u32;
        let veh = pick(
            inp.vehicle,
            checks::vehicle_state_ok,
            fault::VEHICLE_STALE,
            &mut faults,
        );
        let sp = pick(
            inp.setpoint,
            checks::trajectory_setpoint_ok,
            fault::TRAJECTORY_STALE,
            &mut faults,
        );
        let joy = pick(
            inp.joystick,
            checks::joystick_setpoint_ok,
            fault::JOYSTICK_STALE,
            &mut faults,
        );

        // the laser: fresh, plausible, projected with a fresh pose
        let mut laser_ok = false;
        let mut projected = false;
        match inp.scan {
            None => {
                // v_ob = 0 and laser_ok = 0 below; the features and the blind
                // memory are kept (the world is static over a late sample;
                // the memory ages them out by itself)
                faults |= fault::LASER_STALE;
                self.scan_ok = false;
            }
            Some(s) if !checks::laser_scan_header_ok(s) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                self.drop_laser_state();
            }
            Some(s) => {
                if (s.seq, s.t_ns) != self.last_scan {
                    match veh {
                        Some(v) => projected = self.process_scan(s, v, p, &mut faults),
                        // no pose: cannot use this scan (yet)
                        None => self.scan_ok = false,
                    }
                }
                laser_ok = self.scan_ok && veh.is_some();
            }
        }

        // (7)(8) around x_d (the vehicle's position until the trajectory runs)
        let centre = sp.map(|s| s.x_d_m).or(veh.map(|v| v.x_m));
        let (v_ob, n_inside, d_min_m) = match centre {
            Some(x_d) if laser_ok && self.have_features => {
                let vo = crate::v_ob_with_memory(&self.features, &self.memory, x_d, p);
                if vo.input_fault {
                    faults |= fault::INPUT_IMPLAUSIBLE;
                    ([0.0; 3], 0, f64::INFINITY)
                } else {
                    (vo.v_ob, vo.n_inside, vo.d_min_m)
                }
            }
            _ => ([0.0; 3], 0, f64::INFINITY),
        };

        // §4.3 on the operator's own displacement x_r − x̂_r
        let (hold, yaw_target) = match (joy, sp, veh) {
            (Some(j), Some(s), Some(v)) => {
                let g = self.blind.step_mode(
                    j.x_r_m,
                    s.xr_hat_m,
                    haptop_core::yaw_of_wxyz(v.q_wxyz),
                    BlindSpot::fine_positioning(j.in_sphere != 0, j.xd_r_mps, p),
                    p,
                );
                if g.input_fault {
                    faults |= fault::INPUT_IMPLAUSIBLE;
                }
                (g.hold_translation, g.yaw_target_rad)
            }
            _ => (false, f64::NAN),
        };

        CycleOutput {
            vel: ObstacleVelocity {
                // provenance: the scan whose features this v_ob comes from
                // (the last one projected), none while the laser is not ok
                scan_t_ns: if laser_ok && self.have_features {
                    self.last_scan.1
                } else {
                    0
                },
                v_ob_mps: v_ob,
                d_min_m,
                yaw_target_rad: yaw_target,
                n_inside,
                hold_translation: hold as u8,
                laser_ok: laser_ok as u8,
                ..ObstacleVelocity::zeroed()
            },
            faults,
            projected,
        }
    }
}
