//! The avoidance service's one step: §4.2 on each new scan, (7)(8)(23) and
//! §4.3 every cycle, with every decision the process takes (DESIGN.md
//! failure table). The process shell (`src/main.rs`) polls its
//! subscriptions and hands the step each input's newest sample with its
//! age; the in-process flight hands it the samples it models. The step
//! judges freshness against `ipc_types::max_age::avoidance` and
//! plausibility with `haptop_runtime::checks` through [`ipc_types::accept`]
//! (the one rule every service applies), and builds both samples the
//! process publishes: the `ObstacleVelocity` of every cycle and the
//! `ObstacleMap` of each projected scan. No I/O, no clock, no allocation.

use crate::{AvoidParams, BlindMemory, BlindSpot, Features, ScanGeometry, MAX_BEAMS};
use haptop_runtime::checks;
use ipc_types::max_age::avoidance as max_age;
use ipc_types::{
    accept, fault, judge, Aged, JoystickSetpoint, Judged, LaserScan, ObstacleMap, ObstacleVelocity,
    TrajectorySetpoint, VehicleState,
};

/// The newest sample of each input with its age at the step clock (`None`:
/// none received yet). Built by the shell with `Sub::aged(now)`, by the
/// in-process flight with `Aged::at(sample, now)`.
#[derive(Clone, Copy, Default)]
pub struct AvoidanceInputs<'a> {
    /// The laser driver's scan (its `t_ns` is the acquisition time).
    pub scan: Option<Aged<'a, LaserScan>>,
    /// The vehicle state: the pose a new scan is projected with (§4.2).
    pub vehicle: Option<Aged<'a, VehicleState>>,
    /// The trajectory setpoint: x_d of (7)(8), x̂_r of §4.3.
    pub setpoint: Option<Aged<'a, TrajectorySetpoint>>,
    /// The joystick setpoint: x_r of §4.3.
    pub joystick: Option<Aged<'a, JoystickSetpoint>>,
}

/// What one step produced: the samples to publish (`t_ns` and `seq` are the
/// publisher's) and the fault bits.
#[derive(Clone, Copy, Debug)]
pub struct AvoidanceOutputs<'a> {
    /// v_ob (7)(8)(23) and the blind-spot gate (§4.3): published every
    /// cycle, deadline or scan event.
    pub vel: ObstacleVelocity,
    /// The features of the scan projected this cycle (for haptic
    /// rendering), `None` when no new scan was projected: published once
    /// per projected scan.
    pub map: Option<&'a ObstacleMap>,
    /// `ipc_types::fault` bits of this cycle (the health sample's).
    pub faults: u32,
}

/// Everything the avoidance service carries from cycle to cycle: its
/// parameters, the projected features of the last scan, the blind-sector
/// memory, the blind-spot gate and the obstacle map built from the last
/// projection. About 90 kB (boxed buffers): build one and reuse it.
///
/// Restart: a restarted service starts from [`AvoidanceState::new`]. It
/// restores nothing from its own published samples: the features come
/// back with the next scan (the driver's topic history hands a restarted
/// instance the newest scan, projected at once while it is fresh), the
/// blind-sector memory refills within `blind_memory_s`, and the gate
/// re-triggers on the operator's displacement.
#[derive(Clone)]
pub struct AvoidanceState {
    p: AvoidParams,
    features: Box<Features>,
    memory: Box<BlindMemory>,
    map: Box<ObstacleMap>,
    blind: BlindSpot,
    have_features: bool,
    /// (seq, t_ns) of the last scan projected.
    last_scan: (u64, u64),
    scan_ok: bool,
}

impl AvoidanceState {
    /// A service that has seen nothing yet, flying with `params` (validate
    /// them first: [`AvoidParams::validate`]).
    pub fn new(params: AvoidParams) -> Self {
        Self {
            p: params,
            features: Box::default(),
            memory: Box::default(),
            map: Box::new(ObstacleMap::zeroed()),
            blind: BlindSpot::new(),
            have_features: false,
            last_scan: (0, 0),
            scan_ok: false,
        }
    }

    /// `ẋ̂_r` of Eq. (4) \[m/s\] behind the setpoint `s` (what the
    /// generator publishes, `xr_hat_dot_mps`), saturated at v_max: the
    /// operator's push. Not `v_d − v̂_ob`: the published `ẋ_d` is bounded
    /// (|ẋ_d| ≤ v_max), so that difference is not the push once repulsion
    /// is large. A pure function of the sample, so a replay of the
    /// recorded inputs gives the same output.
    fn push_of(&self, s: &TrajectorySetpoint) -> [f64; 3] {
        let v = [s.xr_hat_dot_mps[0], s.xr_hat_dot_mps[1], 0.0];
        let n = v[0].hypot(v[1]);
        let vmax = self.p.v_max_mps;
        if !n.is_finite() {
            [0.0; 3]
        } else if n > vmax {
            [v[0] * vmax / n, v[1] * vmax / n, 0.0]
        } else {
            v
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &AvoidParams {
        &self.p
    }

    /// Replaces the parameters (the state carries on).
    pub fn set_params(&mut self, p: AvoidParams) {
        self.p = p;
    }

    /// The features of the last projected scan.
    pub fn features(&self) -> &Features {
        &self.features
    }

    /// The blind-sector memory.
    pub fn memory(&self) -> &BlindMemory {
        &self.memory
    }

    /// Whether features of a usable scan are held.
    pub fn has_features(&self) -> bool {
        self.have_features
    }

    /// `t_ns` of the last projected scan.
    pub fn last_scan_t_ns(&self) -> u64 {
        self.last_scan.1
    }

    /// The obstacle map built from the last projected scan (`n = 0` before
    /// the first).
    pub fn obstacle_map(&self) -> &ObstacleMap {
        &self.map
    }

    fn drop_laser_state(&mut self) {
        self.scan_ok = false;
        self.have_features = false;
        self.memory.clear();
    }

    /// Projects a new scan (§4.2) with the pose `v`, after ageing the
    /// previous scan's features into the blind memory; on success builds
    /// the obstacle map of its features.
    fn process_scan(&mut self, s: &LaserScan, v: &VehicleState, faults: &mut u32) -> bool {
        let p = &self.p;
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
        self.build_map();
        true
    }

    /// The `ObstacleMap` of the features just projected.
    fn build_map(&mut self) {
        let f = &*self.features;
        let m = &mut *self.map;
        m.t_ns = 0;
        m.seq = 0;
        m.scan_t_ns = self.last_scan.1;
        m.n = f.n as u32;
        m.n_valid = f.n_valid as u32;
        for (dst, src) in m.xy_m.iter_mut().zip(f.xy_m.iter()) {
            *dst = [src[0] as f32, src[1] as f32];
        }
    }

    /// One cycle at the step clock `now_ns` (the clock the inputs' ages
    /// were taken at; avoidance decides on those ages alone).
    ///
    /// Inputs are judged with [`ipc_types::accept`] against
    /// `ipc_types::max_age::avoidance` (scan 75 ms = 3 scan periods, by its
    /// acquisition time; vehicle 20 ms; trajectory and joystick 50 ms) and
    /// `haptop_runtime::checks`. Then (DESIGN.md failure table):
    /// - a NEW scan (another `(seq, t_ns)`) with a fresh pose: the previous
    ///   scan's features are aged into the blind memory, the scan is
    ///   projected (§4.2) and its features are output as the map;
    /// - laser scan stale: `laser_ok = 0`, v_ob = 0, `LASER_STALE`; the
    ///   features and the blind memory are kept (the world is static over
    ///   a late sample; the memory ages them out by itself);
    /// - laser scan with a corrupt header, or one `project_scan` rejects:
    ///   `laser_ok = 0`, v_ob = 0, `INPUT_IMPLAUSIBLE`, the features and
    ///   the blind memory are dropped;
    /// - vehicle state stale or implausible: a new scan cannot be
    ///   projected: `laser_ok = 0` (the scan is projected once a fresh pose
    ///   arrives while it is still fresh);
    /// - trajectory setpoint stale: v_ob (7)(8) around the vehicle's
    ///   position instead of x_d (at start-up, before the trajectory runs);
    /// - joystick setpoint or x̂_r unavailable: no blind-spot demand (no
    ///   hold, no yaw target).
    ///
    /// `scan_t_ns` of the output is the acquisition stamp of the scan whose
    /// features v_ob comes from (0 while `laser_ok = 0`): the first hop of
    /// the scan → attitude-target latency (docs/latency.md).
    pub fn step(&mut self, inp: &AvoidanceInputs<'_>, now_ns: u64) -> AvoidanceOutputs<'_> {
        let _ = now_ns; // the ages in `inp` are taken at it
        let mut faults = 0u32;
        let veh = accept(
            inp.vehicle,
            max_age::VEHICLE_NS,
            checks::vehicle_state_ok,
            fault::VEHICLE_STALE,
            &mut faults,
        );
        let sp = accept(
            inp.setpoint,
            max_age::TRAJECTORY_NS,
            checks::trajectory_setpoint_ok,
            fault::TRAJECTORY_STALE,
            &mut faults,
        );
        let joy = accept(
            inp.joystick,
            max_age::JOYSTICK_NS,
            checks::joystick_setpoint_ok,
            fault::JOYSTICK_STALE,
            &mut faults,
        );

        // the laser: fresh, plausible, projected with a fresh pose
        let mut laser_ok = false;
        let mut projected = false;
        match judge(
            inp.scan,
            max_age::LASER_SCAN_NS,
            checks::laser_scan_header_ok,
        ) {
            (Some(s), _) => {
                if (s.seq, s.t_ns) != self.last_scan {
                    match veh {
                        Some(v) => projected = self.process_scan(s, v, &mut faults),
                        // no pose: cannot use this scan (yet)
                        None => self.scan_ok = false,
                    }
                }
                laser_ok = self.scan_ok && veh.is_some();
            }
            (None, Judged::Implausible) => {
                faults |= fault::INPUT_IMPLAUSIBLE;
                self.drop_laser_state();
            }
            (None, _) => {
                faults |= fault::LASER_STALE;
                self.scan_ok = false;
            }
        }

        let push = sp.map(|s| self.push_of(s));
        let p = &self.p;
        // (7)(8) around x_d (the vehicle's position until the trajectory runs)
        let centre = sp.map(|s| s.x_d_m).or(veh.map(|v| v.x_m));
        let (v_ob, n_inside, d_min_m) = match centre {
            Some(x_d) if laser_ok && self.have_features => {
                let vo = crate::v_ob_with_memory(&self.features, &self.memory, x_d, p);
                if vo.input_fault {
                    faults |= fault::INPUT_IMPLAUSIBLE;
                    ([0.0; 3], 0, f64::INFINITY)
                } else {
                    // the braking limit (issue 18) on what the setpoint
                    // will fly, push + v_ob, from where the vehicle is
                    let v_ob = match (push, veh) {
                        (Some(push), Some(v)) => crate::apply_brake_limit(
                            &self.features,
                            &self.memory,
                            v.x_m,
                            push,
                            vo.v_ob,
                            p,
                        ),
                        _ => vo.v_ob,
                    };
                    (v_ob, vo.n_inside, vo.d_min_m)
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

        AvoidanceOutputs {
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
            map: projected.then_some(&*self.map),
            faults,
        }
    }
}
