//! The supervisor's failsafe logic as a pure state machine of (clock,
//! observations) → (mode, alarm, faults, actions, events), after PX4's
//! failsafe: no I/O, no clock of its own, unit-tested on a fake clock.
//!
//! Inputs each check ([`Obs`]): the clock, per process whether it is still
//! running (the supervisor reaps its children) and the production time of its
//! newest output sample, the newest joystick setpoint (time, `device_ok`,
//! `in_sphere`), the newest laser scan and vehicle state times, and operator
//! restart requests.
//!
//! Rules (contracts in `ipc_types::contract`):
//! - **link loss**: no valid joystick setpoint for `JOYSTICK_MAX_AGE_NS`
//!   (a setpoint with the device reporting invalid readings is not valid), or
//!   the joystick's producer (the haptic process, `Criticality::Link`) exited
//!   or hung → safe hover in the same check. An invalid device alone waits for
//!   that age too, with host stalls removed like every other age: the haptic
//!   loop declares its device stale when the device's last reading is 20 ms
//!   old, which a host freeze of 20 ms or more makes it do for a healthy
//!   device (a 60 s flight on this VM: two 36–38 ms freezes, one false safe
//!   hover when an invalid reading meant safe hover at once). Invalid
//!   setpoints are forgiven after `DEVICE_STEADY_NS` of valid stream; a
//!   device that keeps flapping (an invalid setpoint `JOYSTICK_MAX_AGE_NS`
//!   after the first unforgiven one) is a lost link too;
//!   a stale laser or vehicle state → safe hover too.
//! - **leaving safe hover** (and start-up): every stream fresh, a valid
//!   joystick stream without gap for `RESUME_FRESH_NS`, the handle inside the
//!   position sphere, and no process past its restart intensity.
//! - **hang**: a running process whose output is older than its deadline
//!   (`deadline_periods` periods) → kill, then restart like an exit.
//! - **exit**: restart after the policy's backoff; more than `max_restarts`
//!   restarts within `window_ns` → the process stays down, safe hover, alarm.
//! - **stalls**: a check that comes more than `STALL_GAP_NS` after the
//!   previous one means the machine froze; the frozen time is not counted
//!   against any stream (the VM freezes every process for 10–100 ms at times).

pub mod record;

use ipc_types::contract::{limits, Contract, Criticality, CONTRACTS};
use ipc_types::{fault, Mode};

/// 1 ms \[ns\].
const MS_NS: u64 = 1_000_000;

/// Number of processes (indexes of `ipc_types::SERVICES`).
pub const N: usize = CONTRACTS.len();

/// Tunable limits (defaults from `ipc_types::contract::limits`).
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub joystick_max_age_ns: u64,
    pub resume_fresh_ns: u64,
    pub device_steady_ns: u64,
    pub laser_max_age_ns: u64,
    pub vehicle_max_age_ns: u64,
    pub check_period_ns: u64,
    pub stall_gap_ns: u64,
    /// See `limits::CPU_STALL_MAX_NS`.
    pub cpu_stall_max_ns: u64,
    /// CPU each process is pinned to (`ipc_types::SERVICES`); [`UNPINNED`]
    /// for a SCHED_OTHER process, which the scheduler moves to whichever CPU
    /// runs: its output proves nothing about a given CPU.
    pub cpus: [usize; N],
    /// Whether a laser stream is expected at all.
    pub laser_expected: bool,
}

/// `Limits::cpus` of a process that is not pinned.
pub const UNPINNED: usize = usize::MAX;

impl Default for Limits {
    fn default() -> Self {
        Limits {
            joystick_max_age_ns: limits::JOYSTICK_MAX_AGE_NS,
            resume_fresh_ns: limits::RESUME_FRESH_NS,
            device_steady_ns: limits::DEVICE_STEADY_NS,
            laser_max_age_ns: limits::LASER_MAX_AGE_NS,
            vehicle_max_age_ns: limits::VEHICLE_MAX_AGE_NS,
            check_period_ns: limits::CHECK_PERIOD_NS,
            stall_gap_ns: limits::STALL_GAP_NS,
            cpu_stall_max_ns: limits::CPU_STALL_MAX_NS,
            cpus: ipc_types::SERVICES.map(|s| if s.rt_priority == 0 { UNPINNED } else { s.cpu }),
            laser_expected: true,
        }
    }
}

/// The newest joystick setpoint seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joy {
    pub t_ns: u64,
    pub device_ok: bool,
    pub in_sphere: bool,
    /// Finite and bounded (`checks::joystick_setpoint_ok`).
    pub plausible: bool,
}

/// One process as observed this check.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProcObs {
    /// The process runs (not reaped). Ignored for unmanaged processes.
    pub running: bool,
    /// Production time of the newest output sample seen this check.
    pub output_t_ns: Option<u64>,
    /// Production time of the newest sample of any kind the process itself
    /// published this check (evidence that its CPU runs), when its judged
    /// output is produced elsewhere (the world's vehicle state comes through
    /// the controller's MAVLink link). `None`: `output_t_ns` is the evidence.
    pub alive_t_ns: Option<u64>,
    /// The operator asked for a restart (`haptop restart NAME`).
    pub restart_requested: bool,
}

/// Everything one check sees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Obs {
    pub now_ns: u64,
    pub procs: [ProcObs; N],
    /// Newest joystick setpoints seen this check, oldest first (a 2 ms check
    /// sees about two of the 1 kHz stream); `None` entries are ignored.
    pub joy: [Option<Joy>; 4],
    pub laser_t_ns: Option<u64>,
    pub vehicle_t_ns: Option<u64>,
    /// The vehicle end of the WiFi link: whether its peer's heartbeat is
    /// fresh (`LinkState::peer_ok`); `None` when the flight has no link or
    /// no link-health sample was seen yet.
    pub link_peer_ok: Option<bool>,
}

/// What the supervisor must do to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Action {
    #[default]
    None,
    /// SIGKILL it (hung, or an operator restart); the exit follows.
    Kill,
    /// Start it again.
    Restart,
}

/// A process's lifecycle as the supervisor sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcState {
    /// Not managed in this flight (e.g. no laser driver without a serial port).
    Unmanaged,
    /// Started at `since`; no output yet.
    Starting {
        since: u64,
    },
    Up,
    /// Kill sent at `since`; waiting for the exit.
    Killing {
        since: u64,
    },
    /// Down since `since`; restart at `restart_at`.
    Down {
        since: u64,
        restart_at: u64,
    },
    /// Past its restart intensity: stays down.
    Failed,
}

impl ProcState {
    pub fn as_str(&self) -> &'static str {
        match self {
            ProcState::Unmanaged => "unmanaged",
            ProcState::Starting { .. } => "starting",
            ProcState::Up => "up",
            ProcState::Killing { .. } => "killing",
            ProcState::Down { .. } => "down",
            ProcState::Failed => "failed",
        }
    }
}

/// Why something happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EventKind {
    /// Mode change; `faults` is the set that caused it.
    Mode {
        from: Mode,
        to: Mode,
        faults: u32,
        /// Production time of the last valid joystick setpoint \[ns\] (0 = none).
        last_valid_joy_ns: u64,
    },
    /// The process exited (reaped) without being told to.
    Exited,
    /// No output for `age_ns` (> its deadline): hung.
    Hung { age_ns: u64 },
    /// Operator restart request.
    RestartRequested,
    /// Restart issued (the `attempt`-th in the intensity window).
    Restarted { attempt: u32 },
    /// First output after a (re)start; `down_ns` = since the fault was detected.
    Producing { first_output_ns: u64, down_ns: u64 },
    /// Past the restart intensity: stays down; alarm.
    IntensityExceeded { restarts: u32 },
    /// A (re)started process produced nothing within its start grace.
    StartTimeout,
    /// The machine froze for `gap_ns`; not counted against any stream.
    Stall { gap_ns: u64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    pub t_ns: u64,
    /// Index into `SERVICES`, or `None` for supervisor-wide events.
    pub service: Option<usize>,
    pub kind: EventKind,
}

/// The verdict of one check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub mode: Mode,
    pub alarm: bool,
    pub faults: u32,
    pub actions: [Action; N],
}

/// Per-process bookkeeping.
#[derive(Debug, Clone, Copy)]
struct Proc {
    state: ProcState,
    /// Newest output, virtual time (stalls removed).
    last_output_v: u64,
    /// Newest sample it published of any kind, virtual time.
    last_alive_v: u64,
    /// Restart times (real clock) within the window, ring.
    restarts: [u64; 16],
    n_restarts: usize,
    /// When the current outage was detected (for recovery times).
    fault_at: u64,
    operator: bool,
}

/// The failsafe state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    limits: Limits,
    contracts: [Contract; N],
    procs: [Proc; N],
    mode: Mode,
    alarm: bool,
    prev_now: Option<u64>,
    /// Total frozen time so far (virtual = real − credit) \[ns\].
    credit_ns: u64,
    /// The latest stalls, newest last: (start, end, credit before) \[ns\].
    stalls: [(u64, u64, u64); 8],
    n_stalls: usize,
    last_valid_joy_v: Option<u64>,
    last_valid_joy_real: u64,
    /// Start of the current gap-free valid joystick stream (virtual).
    stream_since_v: Option<u64>,
    /// First invalid joystick setpoint not yet forgiven by
    /// `device_steady_ns` of valid stream (virtual).
    invalid_since_v: Option<u64>,
    last_in_sphere: bool,
    last_device_ok: bool,
    laser_v: Option<u64>,
    vehicle_v: Option<u64>,
    safe_hover_events: u32,
    mode_since_ns: u64,
}

impl Failsafe {
    /// `managed[i]`: whether process `i` runs in this flight (started at `now_ns`).
    pub fn new(now_ns: u64, limits: Limits, managed: [bool; N]) -> Self {
        Self::with_contracts(now_ns, limits, managed, CONTRACTS)
    }

    pub fn with_contracts(
        now_ns: u64,
        limits: Limits,
        managed: [bool; N],
        contracts: [Contract; N],
    ) -> Self {
        let mut procs = [Proc {
            state: ProcState::Unmanaged,
            last_output_v: now_ns,
            last_alive_v: now_ns,
            restarts: [0; 16],
            n_restarts: 0,
            fault_at: now_ns,
            operator: false,
        }; N];
        for (i, p) in procs.iter_mut().enumerate() {
            if managed[i] {
                p.state = ProcState::Starting { since: now_ns };
            }
        }
        Failsafe {
            limits,
            contracts,
            procs,
            mode: Mode::Startup,
            alarm: false,
            prev_now: None,
            credit_ns: 0,
            stalls: [(0, 0, 0); 8],
            n_stalls: 0,
            last_valid_joy_v: None,
            last_valid_joy_real: 0,
            stream_since_v: None,
            invalid_since_v: None,
            last_in_sphere: false,
            last_device_ok: false,
            laser_v: None,
            vehicle_v: None,
            safe_hover_events: 0,
            mode_since_ns: now_ns,
        }
    }

    /// A supervisor restarted in flight takes over a running world: every
    /// managed process is taken as up (one that is in fact gone shows as an
    /// exit at the first check and is restarted), every stream as fresh at
    /// `now_ns` (a stale one is caught after its own age limit), and the
    /// mode is the one the flight is in (read from the trajectory's
    /// setpoint), so that taking over never by itself changes the mode.
    pub fn adopt(now_ns: u64, limits: Limits, managed: [bool; N], mode: Mode) -> Self {
        let mut f = Self::new(now_ns, limits, managed);
        for (i, p) in f.procs.iter_mut().enumerate() {
            if managed[i] {
                p.state = ProcState::Up;
            }
        }
        f.mode = match mode {
            Mode::Normal => Mode::Normal,
            _ => Mode::SafeHover,
        };
        f.last_valid_joy_v = Some(now_ns);
        f.last_valid_joy_real = now_ns;
        f.stream_since_v = Some(now_ns.saturating_sub(limits.resume_fresh_ns));
        f.last_device_ok = true;
        f.laser_v = Some(now_ns);
        f.vehicle_v = Some(now_ns);
        f
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn alarm(&self) -> bool {
        self.alarm
    }
    pub fn state(&self, i: usize) -> ProcState {
        self.procs[i].state
    }
    #[cfg(test)]
    pub fn restarts_in_window(&self, i: usize) -> usize {
        self.procs[i].n_restarts
    }
    pub fn safe_hover_events(&self) -> u32 {
        self.safe_hover_events
    }
    pub fn mode_since_ns(&self) -> u64 {
        self.mode_since_ns
    }

    /// Real → virtual time of a sample produced at `t`: the stalls before
    /// `t` removed (a sample produced before a stall but seen after it keeps
    /// the credit of its own time; one produced during a stall counts as
    /// produced at its start). Never in the virtual future.
    fn virt(&self, t: u64, vnow: u64) -> u64 {
        let mut credit = self.credit_ns;
        for k in (0..self.n_stalls).rev() {
            let (start, end, before) = self.stalls[k];
            if t >= end {
                break;
            }
            credit = before;
            if t >= start {
                return start.saturating_sub(before).min(vnow);
            }
        }
        t.saturating_sub(credit).min(vnow)
    }

    /// One check. Events are appended to `events`.
    pub fn step(&mut self, o: &Obs, events: &mut Vec<Event>) -> Verdict {
        let now = o.now_ns;
        if let Some(prev) = self.prev_now {
            let gap = now.saturating_sub(prev);
            if gap > self.limits.stall_gap_ns {
                if self.n_stalls == self.stalls.len() {
                    self.stalls.copy_within(1.., 0);
                    self.n_stalls -= 1;
                }
                self.stalls[self.n_stalls] = (prev, now, self.credit_ns);
                self.n_stalls += 1;
                self.credit_ns += gap - self.limits.check_period_ns;
                events.push(Event {
                    t_ns: now,
                    service: None,
                    kind: EventKind::Stall { gap_ns: gap },
                });
            }
        }
        self.prev_now = Some(now);
        let vnow = now.saturating_sub(self.credit_ns);
        // Liveness evidence of every process first: a hang is judged
        // against what its CPU neighbours did in the same check.
        for i in 0..N {
            let o = &o.procs[i];
            let t = match (o.output_t_ns, o.alive_t_ns) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
            if let Some(t) = t {
                let v = self.virt(t, vnow);
                let p = &mut self.procs[i];
                p.last_alive_v = p.last_alive_v.max(v);
            }
        }

        // Streams.
        for j in o.joy.iter().flatten() {
            let valid = j.device_ok && j.plausible;
            let jv = self.virt(j.t_ns, vnow);
            if valid {
                let gap_free = self
                    .last_valid_joy_v
                    .is_some_and(|l| jv.saturating_sub(l) <= self.limits.joystick_max_age_ns);
                if !gap_free || self.stream_since_v.is_none() {
                    self.stream_since_v = Some(jv);
                }
                self.last_valid_joy_v = Some(jv);
                self.last_valid_joy_real = j.t_ns;
            } else {
                self.stream_since_v = None;
                self.invalid_since_v.get_or_insert(jv);
            }
            self.last_device_ok = j.device_ok;
            self.last_in_sphere = j.in_sphere;
        }
        if let Some(t) = o.laser_t_ns {
            self.laser_v = Some(self.virt(t, vnow));
        }
        if let Some(t) = o.vehicle_t_ns {
            self.vehicle_v = Some(self.virt(t, vnow));
        }
        let stale = |t: Option<u64>, max: u64| t.is_none_or(|t| vnow.saturating_sub(t) > max);
        let mut faults = 0u32;
        if self
            .stream_since_v
            .is_some_and(|s| vnow.saturating_sub(s) >= self.limits.device_steady_ns)
        {
            self.invalid_since_v = None;
        }
        // Invalid setpoints for longer than the joystick's age limit, with
        // too little valid stream between them to forgive them: a flapping
        // device, as unusable as a silent one.
        let flapping = self
            .invalid_since_v
            .is_some_and(|s| vnow.saturating_sub(s) > self.limits.joystick_max_age_ns);
        let joy_old = stale(self.last_valid_joy_v, self.limits.joystick_max_age_ns);
        let joy_stale = flapping || joy_old;
        if joy_stale {
            faults |= fault::JOYSTICK_STALE;
        }
        // Reported while the device is invalid; a cause of safe hover only
        // once that has left the stream without a valid setpoint (above).
        if !self.last_device_ok {
            faults |= fault::DEVICE_STALE;
        }
        // (a flapping device resets the stream at each invalid setpoint)
        if joy_old && self.stream_since_v.is_some() {
            self.stream_since_v = None;
        }
        if self.limits.laser_expected && stale(self.laser_v, self.limits.laser_max_age_ns) {
            faults |= fault::LASER_STALE;
        }
        if stale(self.vehicle_v, self.limits.vehicle_max_age_ns) {
            faults |= fault::VEHICLE_STALE;
        }
        // The link's own view (its peer's heartbeats): reported, to say why
        // a joystick stream went stale. It does not decide by itself: the
        // link measures it on the wall clock, so a host freeze longer than
        // its heartbeat limit would read as lost WiFi, while the joystick's
        // age (its production time mapped through the link's clock offset:
        // application-level freshness) is judged here with stalls removed.
        if o.link_peer_ok == Some(false) {
            faults |= fault::LINK_STALE;
        }

        // Processes.
        let mut actions = [Action::None; N];
        for (i, action) in actions.iter_mut().enumerate() {
            *action = self.step_proc(i, now, vnow, &o.procs[i], events);
            match self.procs[i].state {
                ProcState::Failed => faults |= fault::CRASH_LOOP | fault::SERVICE_DOWN,
                ProcState::Down { .. } | ProcState::Killing { .. } => faults |= fault::SERVICE_DOWN,
                _ => {}
            }
        }

        // The joystick producer not up = the link is lost (a restarted
        // producer's stream is a new stream).
        let link_down = self.contracts.iter().zip(self.procs.iter()).any(|(c, p)| {
            c.criticality == Criticality::Link
                && !matches!(p.state, ProcState::Up | ProcState::Unmanaged)
        });
        if link_down {
            faults |= fault::JOYSTICK_STALE;
            self.stream_since_v = None;
        }

        // Mode.
        let hover_faults =
            fault::JOYSTICK_STALE | fault::LASER_STALE | fault::VEHICLE_STALE | fault::CRASH_LOOP;
        let mut cause = faults & hover_faults;
        if cause & fault::JOYSTICK_STALE != 0 {
            // why the stream went stale
            cause |= faults & fault::DEVICE_STALE;
        }
        let next = match self.mode {
            Mode::Normal if cause != 0 => Mode::SafeHover,
            Mode::Normal => Mode::Normal,
            Mode::SafeHover | Mode::Startup => {
                let stream_ok = self
                    .stream_since_v
                    .is_some_and(|s| vnow.saturating_sub(s) >= self.limits.resume_fresh_ns);
                if cause == 0 && stream_ok && self.last_in_sphere {
                    Mode::Normal
                } else {
                    self.mode
                }
            }
        };
        if next != self.mode {
            if next == Mode::SafeHover {
                self.safe_hover_events += 1;
            }
            events.push(Event {
                t_ns: now,
                service: None,
                kind: EventKind::Mode {
                    from: self.mode,
                    to: next,
                    faults: cause,
                    last_valid_joy_ns: self.last_valid_joy_real,
                },
            });
            self.mode = next;
            self.mode_since_ns = now;
        }
        Verdict {
            mode: self.mode,
            alarm: self.alarm,
            faults,
            actions,
        }
    }

    /// Whether another running process on `i`'s CPU published something
    /// within the last `window`. The hang check asks for the window after
    /// `i`'s next output was due (its age less one period and 1 ms): a
    /// neighbour that ran then proves the CPU ran when `i` should have; one
    /// that merely ran after `i`'s last output but before a freeze of the
    /// whole core proves nothing.
    fn cpu_ran(&self, i: usize, vnow: u64, window: u64) -> bool {
        let cpu = self.limits.cpus[i];
        cpu != UNPINNED
            && (0..N).any(|j| {
                j != i
                    && self.limits.cpus[j] == cpu
                    && matches!(
                        self.procs[j].state,
                        ProcState::Up | ProcState::Starting { .. }
                    )
                    && vnow.saturating_sub(self.procs[j].last_alive_v) < window
            })
    }

    fn step_proc(
        &mut self,
        i: usize,
        now: u64,
        vnow: u64,
        o: &ProcObs,
        events: &mut Vec<Event>,
    ) -> Action {
        let c = self.contracts[i];
        let ev = |events: &mut Vec<Event>, kind| {
            events.push(Event {
                t_ns: now,
                service: Some(i),
                kind,
            })
        };
        let out_v = o.output_t_ns.map(|t| self.virt(t, vnow));
        let p = &mut self.procs[i];
        if let Some(t) = out_v {
            p.last_output_v = t;
        }
        let world = c.criticality == Criticality::World;
        match p.state {
            ProcState::Unmanaged | ProcState::Failed => Action::None,
            ProcState::Starting { since } => {
                if !o.running {
                    ev(events, EventKind::Exited);
                    p.fault_at = now;
                    return self.schedule_restart(i, now, events);
                }
                if let Some(t) = o.output_t_ns {
                    if t >= since {
                        p.state = ProcState::Up;
                        let down = t.saturating_sub(p.fault_at);
                        ev(
                            events,
                            EventKind::Producing {
                                first_output_ns: t,
                                down_ns: down,
                            },
                        );
                        return Action::None;
                    }
                }
                if now.saturating_sub(since) > c.restart.start_grace_ns && !world {
                    ev(events, EventKind::StartTimeout);
                    p.fault_at = now;
                    p.state = ProcState::Killing { since: now };
                    return Action::Kill;
                }
                Action::None
            }
            ProcState::Up => {
                if !o.running {
                    ev(events, EventKind::Exited);
                    p.fault_at = now;
                    if world {
                        p.state = ProcState::Failed;
                        return Action::None;
                    }
                    return self.schedule_restart(i, now, events);
                }
                if o.restart_requested && !world {
                    ev(events, EventKind::RestartRequested);
                    p.fault_at = now;
                    p.operator = true;
                    p.state = ProcState::Killing { since: now };
                    return Action::Kill;
                }
                let age = vnow.saturating_sub(p.last_output_v);
                if age > c.deadline_ns()
                    && !world
                    && (self.cpu_ran(i, vnow, age.saturating_sub(c.period_ns() + MS_NS))
                        || age > self.limits.cpu_stall_max_ns)
                {
                    let p = &mut self.procs[i];
                    ev(events, EventKind::Hung { age_ns: age });
                    p.fault_at = now;
                    p.state = ProcState::Killing { since: now };
                    return Action::Kill;
                }
                Action::None
            }
            ProcState::Killing { since } => {
                if !o.running {
                    return self.schedule_restart(i, now, events);
                }
                // Re-send the kill every 100 ms until the exit is seen.
                if now.saturating_sub(since) >= 100_000_000 {
                    p.state = ProcState::Killing { since: now };
                    return Action::Kill;
                }
                Action::None
            }
            ProcState::Down { restart_at, .. } => {
                if now >= restart_at {
                    p.state = ProcState::Starting { since: now };
                    let attempt = p.n_restarts as u32;
                    ev(events, EventKind::Restarted { attempt });
                    return Action::Restart;
                }
                Action::None
            }
        }
    }

    /// The process is down (exit seen): restart it after its backoff, or
    /// give up past the intensity limit.
    fn schedule_restart(&mut self, i: usize, now: u64, events: &mut Vec<Event>) -> Action {
        let pol = self.contracts[i].restart;
        let p = &mut self.procs[i];
        let operator = std::mem::take(&mut p.operator);
        // Drop restarts that left the window.
        let mut k = 0;
        for j in 0..p.n_restarts {
            if now.saturating_sub(p.restarts[j]) <= pol.window_ns {
                p.restarts[k] = p.restarts[j];
                k += 1;
            }
        }
        p.n_restarts = k;
        if !operator {
            if p.n_restarts as u32 >= pol.max_restarts {
                p.state = ProcState::Failed;
                self.alarm = true;
                events.push(Event {
                    t_ns: now,
                    service: Some(i),
                    kind: EventKind::IntensityExceeded {
                        restarts: p.n_restarts as u32,
                    },
                });
                return Action::None;
            }
            if p.n_restarts < p.restarts.len() {
                p.restarts[p.n_restarts] = now;
                p.n_restarts += 1;
            }
        }
        let n = if operator { 0 } else { p.n_restarts - 1 };
        let delay = if n == 0 {
            pol.first_delay_ns
        } else {
            pol.backoff_base_ns
                .saturating_mul(1u64 << (n - 1).min(20))
                .min(pol.backoff_max_ns)
        };
        p.state = ProcState::Down {
            since: now,
            restart_at: now + delay,
        };
        if delay == 0 {
            p.state = ProcState::Starting { since: now };
            events.push(Event {
                t_ns: now,
                service: Some(i),
                kind: EventKind::Restarted {
                    attempt: p.n_restarts as u32,
                },
            });
            return Action::Restart;
        }
        Action::None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::svc;

    const MS: u64 = 1_000_000;
    const T0: u64 = 1_000 * MS;
    const TRAJ: usize = svc::TRAJECTORY as usize;
    const HAPTIC: usize = svc::HAPTIC as usize;
    const AVOID: usize = svc::AVOIDANCE as usize;
    const SIM: usize = svc::SIM as usize;
    const LASER: usize = svc::LASER as usize;

    /// A fake world: every managed process produces at its period, the
    /// joystick at 1 kHz, laser 40 Hz, vehicle 1 kHz; checks every 2 ms.
    struct Fake {
        fs: Failsafe,
        now: u64,
        running: [bool; N],
        producing: [bool; N],
        joy_on: bool,
        in_sphere: bool,
        device_ok: bool,
        laser_on: bool,
        /// The vehicle link's view of its peer (`None`: no link sample).
        link_ok: Option<bool>,
        events: Vec<Event>,
        restarts: [u32; N],
        kills: [u32; N],
    }

    fn managed() -> [bool; N] {
        let mut m = [true; N];
        m[LASER] = false;
        m
    }

    impl Fake {
        fn new() -> Fake {
            Fake {
                fs: Failsafe::new(T0, Limits::default(), managed()),
                now: T0,
                running: managed(),
                producing: managed(),
                joy_on: true,
                in_sphere: true,
                device_ok: true,
                laser_on: true,
                link_ok: None,
                events: Vec::new(),
                restarts: [0; N],
                kills: [0; N],
            }
        }
        fn obs(&self, dt: u64) -> Obs {
            let mut o = Obs {
                now_ns: self.now,
                ..Obs::default()
            };
            for (i, c) in CONTRACTS.iter().enumerate() {
                o.procs[i].running = self.running[i];
                let per = c.period_ns();
                // newest output within the last dt, if producing
                if self.running[i] && self.producing[i] {
                    o.procs[i].output_t_ns = Some(self.now - (self.now % per).min(dt));
                }
            }
            if self.joy_on && self.running[HAPTIC] && self.producing[HAPTIC] {
                o.joy[0] = Some(Joy {
                    t_ns: self.now - MS,
                    device_ok: self.device_ok,
                    in_sphere: self.in_sphere,
                    plausible: true,
                });
                o.joy[1] = Some(Joy {
                    t_ns: self.now,
                    device_ok: self.device_ok,
                    in_sphere: self.in_sphere,
                    plausible: true,
                });
            }
            if self.laser_on {
                o.laser_t_ns = Some(self.now - self.now % (25 * MS));
            }
            if self.running[SIM] {
                o.vehicle_t_ns = Some(self.now);
            }
            o.link_peer_ok = self.link_ok;
            o
        }
        /// Advances by `dt` and runs one check; applies the actions.
        fn tick(&mut self, dt: u64) -> Verdict {
            self.now += dt;
            let o = self.obs(dt);
            let v = self.fs.step(&o, &mut self.events);
            for i in 0..N {
                match v.actions[i] {
                    Action::Kill => {
                        self.kills[i] += 1;
                        self.running[i] = false;
                    }
                    Action::Restart => {
                        self.restarts[i] += 1;
                        self.running[i] = true;
                    }
                    Action::None => {}
                }
            }
            v
        }
        fn run(&mut self, ms: u64) -> Verdict {
            let mut v = self.tick(2 * MS);
            for _ in 1..ms / 2 {
                v = self.tick(2 * MS);
            }
            v
        }
        fn mode_events(&self) -> Vec<(u64, Mode, Mode, u32, u64)> {
            self.events
                .iter()
                .filter_map(|e| match e.kind {
                    EventKind::Mode {
                        from,
                        to,
                        faults,
                        last_valid_joy_ns,
                    } => Some((e.t_ns, from, to, faults, last_valid_joy_ns)),
                    _ => None,
                })
                .collect()
        }
    }

    fn flying() -> Fake {
        let mut f = Fake::new();
        let v = f.run(500);
        assert_eq!(v.mode, Mode::Normal, "{:?}", f.events);
        f
    }

    #[test]
    fn nominal_input_never_alarms() {
        let mut f = Fake::new();
        // 60 s of nominal input, with a few whole-machine freezes.
        for k in 0..30_000u64 {
            let dt = if k % 5_000 == 4_999 { 90 * MS } else { 2 * MS };
            let v = f.tick(dt);
            if k > 100 {
                assert_eq!(v.mode, Mode::Normal, "at check {k}: {:?}", f.events);
                assert_eq!(v.faults, 0);
                assert!(!v.alarm);
            }
        }
        assert_eq!(f.restarts, [0; N]);
        assert_eq!(f.kills, [0; N]);
        assert_eq!(f.fs.safe_hover_events(), 0);
        let stalls = f
            .events
            .iter()
            .filter(|e| matches!(e.kind, EventKind::Stall { .. }))
            .count();
        assert_eq!(stalls, 6);
    }

    #[test]
    fn startup_waits_for_a_fresh_centred_stream() {
        let mut f = Fake::new();
        f.in_sphere = false;
        assert_eq!(f.run(1000).mode, Mode::Startup);
        f.in_sphere = true;
        let v = f.tick(2 * MS);
        // stream already long: leaves at once
        assert_eq!(v.mode, Mode::Normal);
    }

    #[test]
    fn link_loss_means_safe_hover_within_100ms_of_last_setpoint() {
        let mut f = flying();
        f.joy_on = false;
        let last = f.now; // the last setpoint was produced at the previous check
        let mut entered = None;
        for _ in 0..100 {
            let v = f.tick(2 * MS);
            if v.mode == Mode::SafeHover {
                entered = Some(f.now);
                break;
            }
        }
        let t = entered.expect("no safe hover");
        assert!(t - last < 100 * MS, "{} ms", (t - last) / MS);
        // and not before the limit: no false alarm on a short gap
        assert!(t - last > limits::JOYSTICK_MAX_AGE_NS);
        let ev = f.mode_events();
        assert_eq!(ev.len(), 2);
        assert_eq!(ev[1].2, Mode::SafeHover);
        assert_eq!(ev[1].3 & fault::JOYSTICK_STALE, fault::JOYSTICK_STALE);
        assert_eq!(ev[1].4, last);
    }

    #[test]
    fn a_lost_link_is_the_stale_joystick_and_says_why() {
        let mut f = flying();
        f.link_ok = Some(true);
        assert_eq!(f.run(100).mode, Mode::Normal);
        // a freeze longer than the link's heartbeat limit while setpoints
        // keep arriving: reported, no safe hover
        f.link_ok = Some(false);
        let v = f.run(20);
        assert_eq!(v.mode, Mode::Normal);
        assert_eq!(v.faults & fault::LINK_STALE, fault::LINK_STALE);
        // the WiFi is gone: the setpoints stop too → safe hover, both bits
        f.joy_on = false;
        let v = f.run(100);
        assert_eq!(v.mode, Mode::SafeHover);
        assert_eq!(
            v.faults & (fault::LINK_STALE | fault::JOYSTICK_STALE),
            fault::LINK_STALE | fault::JOYSTICK_STALE
        );
        // back, fresh and centred: control resumes after the resume window
        f.link_ok = Some(true);
        f.joy_on = true;
        assert_eq!(f.tick(2 * MS).mode, Mode::SafeHover);
        let v = f.run(limits::RESUME_FRESH_NS / MS + 10);
        assert_eq!(v.mode, Mode::Normal);
        assert_eq!(v.faults & fault::LINK_STALE, 0);
        assert_eq!(f.fs.safe_hover_events(), 1);
    }

    #[test]
    fn an_unpinned_process_is_no_evidence_that_a_cpu_ran() {
        let l = Limits::default();
        for (i, s) in ipc_types::SERVICES.iter().enumerate() {
            assert_eq!(l.cpus[i] == UNPINNED, s.rt_priority == 0, "{}", s.name);
        }
        // a process that is not pinned never vouches for a CPU
        let mut l2 = l;
        l2.cpus[ipc_types::svc::TRAJECTORY as usize] = UNPINNED;
        let mut f = Fake::new();
        f.fs = Failsafe::new(T0, l2, managed());
        let v = f.run(500);
        assert_eq!(v.mode, Mode::Normal);
    }

    #[test]
    fn short_gap_is_no_link_loss() {
        let mut f = flying();
        f.joy_on = false;
        f.run(40);
        f.joy_on = true;
        let v = f.run(200);
        assert_eq!(v.mode, Mode::Normal);
        assert_eq!(f.fs.safe_hover_events(), 0);
    }

    #[test]
    fn invalid_device_is_safe_hover_once_the_last_valid_setpoint_is_too_old() {
        let mut f = flying();
        let last_valid = f.now;
        f.device_ok = false;
        let mut hover = None;
        for _ in 0..100 {
            let v = f.tick(2 * MS);
            assert_ne!(v.faults & fault::DEVICE_STALE, 0);
            if v.mode == Mode::SafeHover {
                hover = Some(f.now);
                break;
            }
        }
        let dt = hover.expect("no safe hover") - last_valid;
        assert!(dt > limits::JOYSTICK_MAX_AGE_NS, "{dt}");
        assert!(
            dt <= limits::JOYSTICK_MAX_AGE_NS + 2 * limits::CHECK_PERIOD_NS,
            "{dt}"
        );
        assert!(
            dt < 100 * MS,
            "issue 5: within 100 ms of the last valid setpoint"
        );
        let cause = f.events.iter().rev().find_map(|e| match e.kind {
            EventKind::Mode { faults, .. } => Some(faults),
            _ => None,
        });
        assert_eq!(
            cause,
            Some(fault::JOYSTICK_STALE | fault::DEVICE_STALE),
            "the mode event names the device as the cause"
        );
    }

    /// A device that flaps (valid for 10 ms, invalid for 10 ms) always has a
    /// valid setpoint younger than the joystick's age limit, yet is no
    /// usable stream: safe hover once the first invalid setpoint is 50 ms
    /// old, and no resume while it flaps.
    #[test]
    fn a_flapping_device_is_a_lost_link() {
        let mut f = flying();
        // produced 1 ms before the check that sees it (the fake's stream)
        let first_invalid = f.now + 2 * MS - MS;
        let mut hover = None;
        for k in 0..500u64 {
            f.device_ok = (k / 5) % 2 == 1;
            let v = f.tick(2 * MS);
            if v.mode == Mode::SafeHover && hover.is_none() {
                hover = Some(f.now);
            }
        }
        let dt = hover.expect("a flapping device never made safe hover") - first_invalid;
        assert!(dt > limits::JOYSTICK_MAX_AGE_NS, "{dt}");
        assert!(
            dt <= limits::JOYSTICK_MAX_AGE_NS + 2 * limits::CHECK_PERIOD_NS,
            "{dt}"
        );
        assert_eq!(f.fs.mode(), Mode::SafeHover, "resumed while flapping");
        // steady again: resumes after RESUME_FRESH_NS
        f.device_ok = true;
        assert_eq!(f.run(200).mode, Mode::Normal);
    }

    /// The 60 s flight that raised a false safe hover: the host froze for
    /// 38 ms, and the haptic loop, waking before the device's producer,
    /// published a few setpoints with `device_ok = 0`. A frozen host is not
    /// a lost device: the stream is valid again within the joystick's age
    /// limit, stalls removed.
    #[test]
    fn a_device_declared_stale_across_a_host_freeze_is_no_link_loss() {
        let mut f = flying();
        for _ in 0..3 {
            f.now += 38 * MS; // the freeze: no check, no sample
            f.device_ok = false; // the haptic loop wakes first
            assert_eq!(f.tick(2 * MS).mode, Mode::Normal);
            assert_eq!(f.tick(2 * MS).mode, Mode::Normal);
            f.device_ok = true;
            assert_eq!(f.run(100).mode, Mode::Normal);
        }
        assert_eq!(f.fs.safe_hover_events(), 0);
    }

    #[test]
    fn leaving_safe_hover_needs_fresh_stream_and_recentred_joystick() {
        let mut f = flying();
        f.joy_on = false;
        f.run(200);
        assert_eq!(f.fs.mode(), Mode::SafeHover);
        // stream back, handle pushed out of the sphere: stays
        f.joy_on = true;
        f.in_sphere = false;
        assert_eq!(f.run(1000).mode, Mode::SafeHover);
        // re-centred: leaves at once (the stream has been fresh for 1 s)
        f.in_sphere = true;
        assert_eq!(f.tick(2 * MS).mode, Mode::Normal);
        // lose again; back centred but only briefly fresh: not before RESUME_FRESH_NS
        f.joy_on = false;
        f.run(200);
        f.joy_on = true;
        let back = f.now;
        let mut left = None;
        for _ in 0..200 {
            if f.tick(2 * MS).mode == Mode::Normal {
                left = Some(f.now);
                break;
            }
        }
        let dt = left.expect("never resumed") - back;
        assert!(dt >= limits::RESUME_FRESH_NS, "{dt}");
        assert!(dt <= limits::RESUME_FRESH_NS + 4 * MS, "{dt}");
    }

    #[test]
    fn stale_laser_or_vehicle_means_safe_hover() {
        let mut f = flying();
        f.laser_on = false;
        f.run(80);
        assert_eq!(f.fs.mode(), Mode::Normal);
        let v = f.run(60);
        assert_eq!(v.mode, Mode::SafeHover);
        assert_ne!(v.faults & fault::LASER_STALE, 0);
        f.laser_on = true;
        assert_eq!(f.run(10).mode, Mode::Normal);
    }

    #[test]
    fn hang_detected_within_three_periods_then_killed_and_restarted() {
        let mut f = flying();
        f.producing[TRAJ] = false;
        let last = f.now - f.now % CONTRACTS[TRAJ].period_ns();
        let mut detected = None;
        for _ in 0..50 {
            f.tick(MS);
            if f.kills[TRAJ] > 0 {
                detected = Some(f.now);
                break;
            }
        }
        let t = detected.expect("hang not detected");
        let per = CONTRACTS[TRAJ].period_ns();
        assert!(t - last > 3 * per - MS, "{}", t - last);
        assert!(t - last <= 3 * per + MS, "{}", t - last);
        // killed → exit seen next check → restarted at once (first in window)
        f.producing[TRAJ] = true;
        f.run(10);
        assert_eq!(f.restarts[TRAJ], 1);
        assert_eq!(f.fs.state(TRAJ), ProcState::Up);
        assert_eq!(
            f.fs.mode(),
            Mode::Normal,
            "a restart alone is no safe hover"
        );
        assert!(f.events.iter().any(|e| e.service == Some(TRAJ)
            && matches!(e.kind, EventKind::Producing { down_ns, .. } if down_ns < 10 * MS)));
    }

    #[test]
    fn samples_from_before_a_freeze_seen_after_it_are_not_stale() {
        let mut f = flying();
        for _ in 0..20 {
            // the check after a 150 ms freeze sees only samples produced
            // just before it (the producers have not run yet)
            let before = f.now;
            f.now += 150 * MS;
            let mut o = f.obs(2 * MS);
            for p in o.procs.iter_mut() {
                p.output_t_ns = p.output_t_ns.map(|_| before);
            }
            for j in o.joy.iter_mut().flatten() {
                j.t_ns = before;
            }
            o.laser_t_ns = Some(before - 20 * MS);
            o.vehicle_t_ns = Some(before);
            let v = f.fs.step(&o, &mut f.events);
            assert_eq!(v.mode, Mode::Normal, "{:?}", f.events);
            assert_eq!(v.actions, [Action::None; N]);
            f.run(30);
        }
        assert_eq!(f.kills, [0; N]);
        assert_eq!(f.fs.safe_hover_events(), 0);
    }

    #[test]
    fn freeze_of_the_whole_machine_is_no_hang() {
        let mut f = flying();
        for _ in 0..20 {
            f.tick(100 * MS);
            f.run(20);
        }
        assert_eq!(f.kills, [0; N]);
        assert_eq!(f.fs.mode(), Mode::Normal);
    }

    #[test]
    fn exit_is_restarted_with_backoff_and_crash_loop_trips_intensity() {
        let mut f = flying();
        // the avoidance crashes at every start
        let mut starts = Vec::new();
        for _ in 0..10_000 {
            f.running[AVOID] = false;
            let before = f.restarts[AVOID];
            f.tick(2 * MS);
            if f.restarts[AVOID] > before {
                starts.push(f.now);
            }
        }
        let max = CONTRACTS[AVOID].restart.max_restarts as usize;
        assert_eq!(starts.len(), max, "no restart storm: {starts:?}");
        // backoff: 0, then 100 ms, 200 ms…
        for k in 1..starts.len() {
            let gap = starts[k] - starts[k - 1];
            let want = (100 * MS) << (k - 1);
            assert!(gap >= want && gap <= want + 6 * MS, "gap {k}: {gap}");
        }
        assert_eq!(f.fs.state(AVOID), ProcState::Failed);
        let v = f.tick(2 * MS);
        assert!(v.alarm);
        assert_eq!(v.mode, Mode::SafeHover);
        assert_ne!(v.faults & fault::CRASH_LOOP, 0);
        // stays down and in safe hover, however long
        f.running[AVOID] = false;
        assert_eq!(f.run(30_000).mode, Mode::SafeHover);
        assert_eq!(f.restarts[AVOID] as usize, max);
    }

    #[test]
    fn restarts_age_out_of_the_window() {
        let mut f = flying();
        for _ in 0..6 {
            f.running[AVOID] = false;
            f.run(20);
            assert_eq!(f.fs.state(AVOID), ProcState::Up);
            f.run(11_000); // > window
        }
        assert_eq!(f.restarts[AVOID], 6);
        assert!(!f.fs.alarm());
    }

    #[test]
    fn operator_restart_kills_and_restarts_without_counting() {
        let mut f = flying();
        for n in 1..=5 {
            f.now += 2 * MS;
            let mut o = f.obs(2 * MS);
            o.procs[AVOID].restart_requested = true;
            let v = f.fs.step(&o, &mut f.events);
            assert_eq!(v.actions[AVOID], Action::Kill);
            // still dying: no restart yet
            f.tick(2 * MS);
            assert_eq!(f.restarts[AVOID], n - 1, "restart waits for the exit");
            assert!(matches!(f.fs.state(AVOID), ProcState::Killing { .. }));
            f.running[AVOID] = false;
            f.tick(2 * MS);
            assert_eq!(f.restarts[AVOID], n, "restarted at once");
            f.run(10);
            assert_eq!(f.fs.state(AVOID), ProcState::Up);
        }
        assert!(!f.fs.alarm());
        assert_eq!(f.fs.restarts_in_window(AVOID), 0);
        assert_eq!(f.fs.mode(), Mode::Normal);
    }

    #[test]
    fn world_exit_is_not_restarted() {
        let mut f = flying();
        f.running[SIM] = false;
        f.run(500);
        assert_eq!(f.restarts[SIM], 0);
        assert_eq!(f.fs.state(SIM), ProcState::Failed);
        assert_eq!(f.fs.mode(), Mode::SafeHover, "vehicle state stale");
    }

    #[test]
    fn haptic_killed_means_safe_hover_at_once_then_resume_when_centred() {
        let mut f = flying();
        f.in_sphere = false; // the operator pushes
        f.running[HAPTIC] = false;
        let v = f.tick(2 * MS);
        assert_eq!(v.mode, Mode::SafeHover, "exit of the producer = link lost");
        assert_eq!(v.actions[HAPTIC], Action::Restart);
        let ev = f.mode_events();
        let last = ev.last().unwrap();
        assert_eq!(last.2, Mode::SafeHover);
        assert!(
            last.0 - last.4 <= 2 * MS,
            "within one check of the last setpoint"
        );
        // back and streaming, handle still pushed: stays
        assert_eq!(f.run(1000).mode, Mode::SafeHover);
        assert_eq!(f.fs.state(HAPTIC), ProcState::Up);
        // re-centred: resumes
        f.in_sphere = true;
        assert_eq!(f.tick(2 * MS).mode, Mode::Normal);
        // a hung producer: safe hover once detected
        f.producing[HAPTIC] = false;
        f.run(20);
        assert_eq!(f.fs.mode(), Mode::SafeHover);
        f.producing[HAPTIC] = true;
        f.run(1000);
        assert_eq!(f.fs.mode(), Mode::Normal);
        assert_eq!(f.restarts[HAPTIC], 2);
    }

    #[test]
    fn adopting_a_flying_world_keeps_normal_and_still_catches_faults() {
        // the operator is mid-push (handle outside the sphere): a fresh
        // start would stay in Startup, an adoption stays in Normal
        let mut f = Fake::new();
        f.in_sphere = false;
        f.fs = Failsafe::adopt(T0, Limits::default(), managed(), Mode::Normal);
        let v = f.run(1000);
        assert_eq!(v.mode, Mode::Normal);
        assert!(f.mode_events().is_empty(), "{:?}", f.mode_events());
        assert_eq!(f.restarts, [0; N]);
        // faults are still caught: the joystick link dies → safe hover
        f.joy_on = false;
        let v = f.run(100);
        assert_eq!(v.mode, Mode::SafeHover);
    }

    #[test]
    fn adopting_in_safe_hover_needs_the_recentred_handle_to_leave() {
        let mut f = Fake::new();
        f.in_sphere = false;
        f.fs = Failsafe::adopt(T0, Limits::default(), managed(), Mode::SafeHover);
        assert_eq!(f.run(1000).mode, Mode::SafeHover);
        f.in_sphere = true;
        assert_eq!(f.run(200).mode, Mode::Normal);
    }

    #[test]
    fn adopting_restarts_what_is_gone_and_catches_what_is_silent() {
        let mut f = Fake::new();
        f.running[AVOID] = false; // died with the old supervisor
        f.producing[TRAJ] = false; // hung
        f.fs = Failsafe::adopt(T0, Limits::default(), managed(), Mode::Normal);
        f.run(40);
        assert_eq!(
            f.restarts[AVOID], 1,
            "the gone process is restarted at once"
        );
        assert!(f.kills[TRAJ] >= 1, "the silent one is killed as hung");
    }

    #[test]
    fn a_frozen_cpu_is_not_a_hang_but_a_silent_process_next_to_busy_ones_is() {
        // every process of CPU 0 silent for 60 ms (the host froze that
        // core): no kill, no restart, no mode change
        let mut f = Fake::new();
        f.run(1000);
        let cpu0: Vec<usize> = (0..N)
            .filter(|&i| ipc_types::SERVICES[i].cpu == 0 && managed()[i])
            .collect();
        assert!(cpu0.len() >= 3);
        // at every phase of the 5 and 10 ms loops (their last outputs before
        // the freeze staggered differently each time)
        for phase_ms in 0..10u64 {
            f.run(2 * phase_ms + 2);
            for &i in &cpu0 {
                f.producing[i] = false;
            }
            f.run(60);
            for &i in &cpu0 {
                f.producing[i] = true;
            }
            let v = f.run(200);
            assert_eq!(
                f.kills, [0; N],
                "a core freeze killed processes (phase {phase_ms} ms)"
            );
            assert_eq!(v.mode, Mode::Normal);
        }
        // one of them silent while its neighbours run: hung at its deadline
        f.producing[TRAJ] = false;
        let mut t = 0;
        while f.kills[TRAJ] == 0 {
            f.tick(2 * MS);
            t += 2;
            assert!(t < 100, "not detected");
        }
        assert!(
            t as u64 * MS <= CONTRACTS[TRAJ].deadline_ns() + 2 * 2 * MS,
            "detected after {t} ms"
        );
    }

    #[test]
    fn a_whole_cpu_silent_past_the_stall_limit_is_hung() {
        let mut f = Fake::new();
        f.run(1000);
        for i in 0..N {
            if ipc_types::SERVICES[i].cpu == 0 {
                f.producing[i] = false;
            }
        }
        let limit_ms = limits::CPU_STALL_MAX_NS / MS;
        f.run(limit_ms - 10);
        assert_eq!(f.kills, [0; N]);
        f.run(30);
        assert!(
            f.kills[TRAJ] >= 1,
            "a silent core is judged hung past the limit"
        );
    }
}
