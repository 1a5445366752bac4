//! haptop's one configuration schema: every section of the host file,
//! aggregated, and the validating TOML loader over all of them.
//!
//! Each parameter is declared once, next to the struct it configures, as a
//! row of `haptop-config-schema` (key ending in its unit, unit, allowed
//! range, description, accessor): `HapticParams::PARAMS`,
//! `TrajParams::PARAMS`, `AvoidParams::PARAMS`, `CtrlParams::PARAMS`,
//! `VehicleParams::PARAMS`, the laser's `DriverParams::PARAMS` and
//! `laser::driver::DEVICE_PARAMS`, the autopilot link's `PortParams::PARAMS`
//! and `LinkParams::PARAMS`, `mavlink_link::key::KEY_PARAMS`, the WiFi
//! link's `LinkConfig::PARAMS` (`[link]`). The host-level
//! sections nobody else reads (`[loops]`, `[devices] haptic_device_path`,
//! `[domains]`) are declared here. [`config_schema`] lifts them all onto
//! [`Config`]; [`schema`] lists the rows. Defaults are not written in any
//! row: they are read from `Config::default()`, which is built from the
//! services' own `Default` impls and from `ipc_types::SERVICES` (periods,
//! priorities, CPUs) and `ipc_types::DEFAULT_*_PREFIX` (domains). So there
//! is one source of truth for each number.
//!
//! [`load_str`] parses a host file (the `toml` crate, with spans) and rejects
//! unknown sections, unknown keys, wrong types, out-of-range values and
//! malformed TOML with `file:line:col: message` (the range and unit, or the
//! list of allowed keys). After the per-key checks each parameter struct's
//! own `validate()` runs, so cross-field rules (e.g. `r_u < d_crit < d*`)
//! hold too. [`show`] prints the effective configuration as TOML with a
//! comment per key giving unit, range and description; [`unit_file`] renders
//! the systemd unit of a deployed service from it and [`units`] every unit
//! of a host, the supervisor's included (`deploy/`).
//!
//! The service binaries read the same file with `--config FILE`, each its
//! own sections through the same rows and loader (`haptop-config-schema`):
//! a file `haptop config check` accepts is accepted by every service, and a
//! service rejects what it reads with the same message.

use haptop_config_schema as cs;
use std::fmt::Write as _;

pub use cs::{line_col, ConfigError, Document, Kind, Range, Val, SECTIONS};

pub use avoidance::AvoidParams;
pub use controller::CtrlParams;
pub use haptic::HapticParams;
pub use laser::driver::DriverParams;
pub use link::config::LinkConfig;
pub use mavlink_link::link::LinkParams;
pub use mavlink_link::port::PortParams;
pub use sim::vehicle::VehicleParams;
pub use trajectory::TrajParams;

/// Where `deploy/install.sh` puts the host files (`vehicle.toml`,
/// `ground.toml`) that the units pass to the services with `--config`.
pub const CONFIG_DIR: &str = "/etc/haptop";

/// The real-time flight services (each with its `[loops]` contract), in
/// `ipc_types::SERVICES` order (the simulated world is not deployed).
pub const FLIGHT_SERVICES: [&str; 5] = ["haptic", "laser", "avoidance", "trajectory", "controller"];

/// The unit of the vehicle's supervisor in systemd mode (`haptop monitor`).
pub const SUPERVISOR_UNIT: &str = "haptop-supervisor.service";

/// Every service deployed as a systemd unit `haptop@<name>.service`: the
/// processes of `ipc_types::SERVICES` that run on a host (not the
/// simulated world), in that order: the flight services and the links.
pub fn deployed_services() -> Vec<&'static str> {
    ipc_types::SERVICES
        .iter()
        .filter(|s| s.side != ipc_types::Side::World)
        .map(|s| s.name)
        .collect()
}

/// The services of `side` (`ipc_types::Side::Vehicle` or `Ground`) that
/// systemd runs, in `ipc_types::SERVICES` order: what the supervisor of
/// that host watches.
pub fn services_of(side: ipc_types::Side) -> Vec<&'static str> {
    ipc_types::SERVICES
        .iter()
        .filter(|s| s.side == side)
        .map(|s| s.name)
        .collect()
}

/// The loop contract of one deployed service.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Loop period \[µs\].
    pub period_us: u64,
    /// SCHED_FIFO priority \[1..=99\].
    pub rt_priority: u64,
    /// CPU the loop is pinned to.
    pub cpu: u64,
    /// systemd `WatchdogSec=` \[ms\]: the service pings at half of it.
    pub watchdog_ms: u64,
}

/// Default watchdog of a service \[ms\]: 20 loop periods, at least 500 ms
/// (the VM this runs on freezes every process for up to 100 ms; the
/// supervisor's health check catches shorter hangs). The laser gets 2 s,
/// which covers one reconnect backoff of its driver (0.5 s) with margin.
pub fn default_watchdog_ms(name: &str, period_us: u64) -> u64 {
    if name == "laser" {
        2_000
    } else {
        (period_us.saturating_mul(20) / 1_000).max(500)
    }
}

/// Device paths (udev names from `deploy/99-haptop.rules`).
#[derive(Debug, Clone, PartialEq)]
pub struct Devices {
    /// Hokuyo UTM-30LN serial device.
    pub hokuyo_path: String,
    /// Haptic joystick device.
    pub haptic_device_path: String,
}

/// Key files.
#[derive(Debug, Clone, PartialEq)]
pub struct Keys {
    /// MAVLink 2 signing key (32 bytes, owner-readable only).
    pub mavlink_signing_key_path: String,
}

/// iceoryx2 domains (resource prefixes).
#[derive(Debug, Clone, PartialEq)]
pub struct Domains {
    pub vehicle_prefix: String,
    pub ground_prefix: String,
}

/// The whole configuration of a host.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub haptic: HapticParams,
    pub trajectory: TrajParams,
    pub avoidance: AvoidParams,
    pub controller: CtrlParams,
    pub vehicle: VehicleParams,
    pub laser: DriverParams,
    /// The autopilot serial link (`path` is the udev name `/dev/autopilot`).
    pub autopilot: PortParams,
    /// The MAVLink 2 protocol side of the autopilot link.
    pub mavlink: LinkParams,
    /// The ground station <-> vehicle WiFi link (`[link]`).
    pub link: LinkConfig,
    /// Indexed like [`FLIGHT_SERVICES`].
    pub loops: [LoopConfig; 5],
    pub devices: Devices,
    pub keys: Keys,
    pub domains: Domains,
}

impl Default for Config {
    fn default() -> Self {
        let loops = FLIGHT_SERVICES.map(|n| {
            let s = ipc_types::service_by_name(n)
                .map(|(_, s)| *s)
                .expect("FLIGHT_SERVICES are in ipc_types::SERVICES");
            LoopConfig {
                period_us: s.period_us,
                rt_priority: u64::from(s.rt_priority),
                cpu: s.cpu as u64,
                watchdog_ms: default_watchdog_ms(n, s.period_us),
            }
        });
        let vehicle = VehicleParams::default();
        Self {
            haptic: HapticParams::default(),
            trajectory: TrajParams::default(),
            avoidance: AvoidParams::default(),
            // The controller's mass and thrust come from the vehicle model.
            controller: CtrlParams {
                mass_kg: vehicle.mass_kg,
                thrust_max_n: vehicle.thrust_max_n(),
                ..CtrlParams::default()
            },
            vehicle,
            laser: DriverParams::default(),
            autopilot: PortParams {
                path: mavlink_link::port::DEFAULT_AUTOPILOT_PATH.into(),
                ..PortParams::default()
            },
            mavlink: LinkParams::default(),
            link: LinkConfig::default(),
            loops,
            devices: Devices {
                hokuyo_path: laser::driver::DEFAULT_DEVICE_PATH.into(),
                haptic_device_path: "/dev/haptic".into(),
            },
            keys: Keys {
                mavlink_signing_key_path: mavlink_link::key::DEFAULT_KEY_PATH.into(),
            },
            domains: Domains {
                vehicle_prefix: ipc_types::DEFAULT_VEHICLE_PREFIX.into(),
                ground_prefix: ipc_types::DEFAULT_GROUND_PREFIX.into(),
            },
        }
    }
}

/// One row of the schema: a parameter lifted onto [`Config`], with its
/// section (`haptop_config_schema::Entry`).
pub type Param = cs::Entry<Config>;

/// The `[loops]` rows of one flight service (over its [`LoopConfig`]).
macro_rules! loop_rows {
    ($name:literal) => {
        &[
            cs::param_u!(
                concat!($name, "_period_us"),
                "us",
                cs::cc(100.0, 1.0e6),
                concat!("loop period of ", $name),
                u64,
                period_us
            ),
            cs::param_u!(
                concat!($name, "_rt_priority_prio"),
                "SCHED_FIFO priority",
                cs::cc(1.0, 99.0),
                concat!("real-time priority of ", $name, " (haptic highest)"),
                u64,
                rt_priority
            ),
            cs::param_u!(
                concat!($name, "_cpu_index"),
                "CPU index",
                cs::cc(0.0, 1023.0),
                concat!("CPU the ", $name, " loop is pinned to"),
                u64,
                cpu
            ),
            cs::param_u!(
                concat!($name, "_watchdog_ms"),
                "ms",
                cs::cc(100.0, 600_000.0),
                concat!("systemd WatchdogSec of ", $name, "; pinged at half of it"),
                u64,
                watchdog_ms
            ),
        ]
    };
}

/// `[loops]`, indexed like [`FLIGHT_SERVICES`].
const LOOP_ROWS: [&[cs::Param<LoopConfig>]; 5] = [
    loop_rows!("haptic"),
    loop_rows!("laser"),
    loop_rows!("avoidance"),
    loop_rows!("trajectory"),
    loop_rows!("controller"),
];

/// `[devices] haptic_device_path` (the laser declares `hokuyo_path`).
const HAPTIC_DEVICE_PARAMS: &[cs::Param<String>] =
    &[cs::param_s!("haptic_device_path", "haptic joystick device")];

/// `[domains]`.
const DOMAIN_PARAMS: &[cs::Param<Domains>] = &[
    cs::param_s!(
        "vehicle_prefix",
        "iceoryx2 domain (resource prefix) of the vehicle",
        vehicle_prefix
    ),
    cs::param_s!(
        "ground_prefix",
        "iceoryx2 domain (resource prefix) of the ground station",
        ground_prefix
    ),
];

/// Every section lifted onto [`Config`], in [`SECTIONS`] order, with each
/// struct's `validate()` as the cross-field check of its section.
pub fn config_schema() -> cs::Schema<Config> {
    let mut s = cs::Schema::<Config>::new()
        .section(
            HapticParams::SECTION,
            HapticParams::PARAMS,
            |c| &c.haptic,
            |c| &mut c.haptic,
        )
        .section(
            TrajParams::SECTION,
            TrajParams::PARAMS,
            |c| &c.trajectory,
            |c| &mut c.trajectory,
        )
        .section(
            AvoidParams::SECTION,
            AvoidParams::PARAMS,
            |c| &c.avoidance,
            |c| &mut c.avoidance,
        )
        .section(
            CtrlParams::SECTION,
            CtrlParams::PARAMS,
            |c| &c.controller,
            |c| &mut c.controller,
        )
        .section(
            VehicleParams::SECTION,
            VehicleParams::PARAMS,
            |c| &c.vehicle,
            |c| &mut c.vehicle,
        )
        .section(
            DriverParams::SECTION,
            DriverParams::PARAMS,
            |c| &c.laser,
            |c| &mut c.laser,
        )
        .section(
            PortParams::SECTION,
            PortParams::PARAMS,
            |c| &c.autopilot,
            |c| &mut c.autopilot,
        )
        .section(
            LinkParams::SECTION,
            LinkParams::PARAMS,
            |c| &c.mavlink,
            |c| &mut c.mavlink,
        )
        .section(
            LinkConfig::SECTION,
            LinkConfig::PARAMS,
            |c| &c.link,
            |c| &mut c.link,
        );
    type Part = (
        fn(&Config) -> &LoopConfig,
        fn(&mut Config) -> &mut LoopConfig,
    );
    let loops: [Part; 5] = [
        (|c| &c.loops[0], |c| &mut c.loops[0]),
        (|c| &c.loops[1], |c| &mut c.loops[1]),
        (|c| &c.loops[2], |c| &mut c.loops[2]),
        (|c| &c.loops[3], |c| &mut c.loops[3]),
        (|c| &c.loops[4], |c| &mut c.loops[4]),
    ];
    for (rows, (get, get_mut)) in LOOP_ROWS.into_iter().zip(loops) {
        s = s.section("loops", rows, get, get_mut);
    }
    s.section(
        "devices",
        laser::driver::DEVICE_PARAMS,
        |c| &c.devices.hokuyo_path,
        |c| &mut c.devices.hokuyo_path,
    )
    .section(
        "devices",
        HAPTIC_DEVICE_PARAMS,
        |c| &c.devices.haptic_device_path,
        |c| &mut c.devices.haptic_device_path,
    )
    .section(
        "keys",
        mavlink_link::key::KEY_PARAMS,
        |c| &c.keys.mavlink_signing_key_path,
        |c| &mut c.keys.mavlink_signing_key_path,
    )
    .section("domains", DOMAIN_PARAMS, |c| &c.domains, |c| &mut c.domains)
    .check("haptic", |c| c.haptic.validate())
    .check("trajectory", |c| c.trajectory.validate())
    .check("avoidance", |c| c.avoidance.validate())
    .check("controller", |c| c.controller.validate())
    .check("vehicle", |c| c.vehicle.validate())
    .check("laser", |c| c.laser.validate())
    .check("autopilot", |c| c.autopilot.validate())
    .check("autopilot", |c| c.mavlink.validate())
    .check(LinkConfig::SECTION, |c| c.link.validate())
}

/// Every parameter (see the module doc), in file order. Ranges are those
/// the structs' `validate()` enforce; cross-field rules are checked by
/// `validate()` after loading.
pub fn schema() -> Vec<Param> {
    config_schema().into_entries()
}

/// Parses and validates `src` (named `file` in the messages) over the
/// defaults. Every problem found is reported, not just the first.
pub fn load_str(file: &str, src: &str) -> Result<Config, ConfigError> {
    let doc = Document::parse(file, src)?;
    let schema = config_schema();
    let mut cfg = Config::default();
    let mut errs = schema.apply_keys(&doc, &mut cfg);
    if errs.is_empty() {
        // Cross-field rules, by the structs' own validation.
        errs = schema.run_checks(&doc, &cfg);
        for (i, n) in FLIGHT_SERVICES.iter().enumerate() {
            let l = &cfg.loops[i];
            if l.watchdog_ms.saturating_mul(1_000) < l.period_us.saturating_mul(4) {
                let pos = doc.section_pos("loops").unwrap_or(0);
                errs.push((
                    pos,
                    format!(
                        "{}: [loops] {n}_watchdog_ms = {}: must be at least 4 loop periods ({} us)",
                        doc.at(pos),
                        l.watchdog_ms,
                        l.period_us.saturating_mul(4)
                    ),
                ));
            }
        }
    }
    cs::into_result(errs).map(|()| cfg)
}

/// Reads and validates a file.
pub fn load_file(path: &std::path::Path) -> Result<Config, ConfigError> {
    let name = path.display().to_string();
    let src = std::fs::read_to_string(path).map_err(|e| ConfigError {
        messages: vec![format!("{name}: cannot read: {e}")],
    })?;
    load_str(&name, &src)
}

/// Which sections and loops a host profile shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// Every section.
    All,
    /// The vehicle (Atom computer).
    Vehicle,
    /// The ground station.
    Ground,
}

impl Profile {
    fn has(self, p: &Param) -> bool {
        // Parameters of the ground station only; the domains are on both.
        let ground_only = p.section == "haptic"
            || (p.section == "loops" && p.key.starts_with("haptic_"))
            || (p.section == "devices" && p.key == "haptic_device_path");
        match self {
            Profile::All => true,
            // `[link]` is on both: each host's side of the WiFi link.
            Profile::Ground => ground_only || p.section == "domains" || p.section == "link",
            Profile::Vehicle => !ground_only,
        }
    }
}

/// The configuration as TOML, every key with a comment giving its
/// description, unit and range (and the default when the value differs).
pub fn show(cfg: &Config, profile: Profile) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# haptop configuration{} (`haptop config show`).\n# Every key ends in its unit; `haptop config check FILE` validates a file.",
        match profile {
            Profile::All => "",
            Profile::Vehicle => " of the vehicle",
            Profile::Ground => " of the ground station",
        }
    );
    config_schema().render(&mut out, cfg, &Config::default(), |p| profile.has(p));
    out
}

/// The host of a deployed service: `"ground"` or `"vehicle"`.
fn side_name(name: &str) -> &'static str {
    match ipc_types::service_by_name(name).map(|(_, s)| s.side) {
        Some(ipc_types::Side::Ground) => "ground",
        _ => "vehicle",
    }
}

/// The iceoryx2 domain of a host (`"ground"` or `"vehicle"`).
fn domain_of<'a>(cfg: &'a Config, side: &str) -> &'a str {
    if side == "ground" {
        &cfg.domains.ground_prefix
    } else {
        &cfg.domains.vehicle_prefix
    }
}

/// The systemd unit `haptop@<name>.service` of a deployed service (see
/// [`deployed_services`]): a flight service from its `[loops]` contract
/// (SCHED_FIFO, pinned), a link from `[link]` (the limits for the priority it
/// sets itself, after the network is online). `None` for any other name.
pub fn unit_file(cfg: &Config, name: &str) -> Option<String> {
    if !deployed_services().contains(&name) {
        return None;
    }
    let Some(i) = FLIGHT_SERVICES.iter().position(|n| *n == name) else {
        return Some(link_unit_file(cfg, name));
    };
    let l = &cfg.loops[i];
    let side = side_name(name);
    // Each service reads its own sections of the host file. The laser's
    // device is also passed as a flag (which wins over the file): both come
    // from the same `[devices] hokuyo_path`, since install.sh generates the
    // units from the installed host file.
    let config = format!("--config {CONFIG_DIR}/{side}.toml");
    let args = if name == "laser" {
        format!(
            "{config} --device {} --domain ${{HAPTOP_DOMAIN}}",
            cfg.devices.hokuyo_path
        )
    } else {
        format!("{config} --domain ${{HAPTOP_DOMAIN}}")
    };
    let mut s = String::new();
    let _ = write!(
        s,
        "# Generated by `haptop config units` from haptop-config (loop contract of
# ipc_types::SERVICES \"{name}\": period {period} us, SCHED_FIFO {prio}, CPU {cpu};
# watchdog {wd} ms). Do not edit: change the configuration and regenerate
# (deploy/install.sh generates the installed units from the host file).
# The service reads its parameters from the host file (--config).
#
# `systemctl restart haptop@{name}` is a supported operation in flight: see
# deploy/README.md.
[Unit]
Description=haptop {name} service ({side})
Documentation=file:/usr/local/share/doc/haptop/README.md
PartOf=haptop-{side}.target haptop.target
After=network.target
# Restart intensity: more than 5 starts in 30 s leave the unit failed.
StartLimitIntervalSec=30s
StartLimitBurst=5

[Service]
# READY=1 once the ports exist, WATCHDOG=1 from the loop every WatchdogSec/2
# (services/runtime/src/notify.rs).
Type=notify
NotifyAccess=main
WatchdogSec={wd}ms
Environment=HAPTOP_DOMAIN={domain}
EnvironmentFile=-/etc/haptop/haptop.env
ExecStart=/usr/local/bin/haptop-{name} {args}
Restart=on-failure
RestartSec=200ms
TimeoutStartSec=10s
# SIGTERM ends the loop cleanly: last health sample, ports released.
KillSignal=SIGTERM
TimeoutStopSec=5s
# One dedicated system user for every haptop service (never DynamicUser=):
# they share the iceoryx2 shared memory.
User=haptop
Group=haptop
SupplementaryGroups=dialout
# iceoryx2: keep its shared memory when the user's last unit stops
# (RemoveIPC=no), and no private /tmp that would hide its /tmp/iceoryx2 root.
RemoveIPC=no
PrivateTmp=no
# Real time: SCHED_FIFO at the contract's priority, pinned; the service's
# own RT setup (mlockall, stack prefault) needs the limits.
{rt}
[Install]
WantedBy=haptop-{side}.target
",
        period = l.period_us,
        prio = l.rt_priority,
        cpu = l.cpu,
        rt = rt_settings(l.rt_priority, l.cpu),
        wd = l.watchdog_ms,
        domain = domain_of(cfg, side),
    );
    Some(s)
}

/// The unit of a link service (`gs-link`, `uav-link`): the link sets its
/// own SCHED_FIFO priority and CPU (`ipc_types::SERVICES`) before Zenoh
/// starts its threads, so the unit grants the limits, not the policy.
fn link_unit_file(cfg: &Config, name: &str) -> String {
    let side = side_name(name);
    let spec = ipc_types::service_by_name(name)
        .map(|(_, s)| *s)
        .unwrap_or(ipc_types::SERVICES[ipc_types::svc::UAV_LINK as usize]);
    let (peer, role) = if side == "ground" {
        ("vehicle", "connects to the vehicle's [link] endpoint")
    } else {
        ("ground station", "listens on [link] endpoint")
    };
    format!(
        "# Generated by `haptop config units` from haptop-config ([link] of the host
# file: watchdog {wd} ms; ipc_types::SERVICES \"{name}\": SCHED_FIFO {prio}, CPU {cpu}). Do not
# edit: change the configuration and regenerate (deploy/install.sh generates
# the installed units from the host file).
# The link reads [link] (vehicle id, endpoint, keys directory) from the host
# file (--config); it {role}.
[Unit]
Description=haptop {name} service ({side}): the WiFi link to the {peer} (Zenoh, QUIC, mTLS)
Documentation=file:/usr/local/share/doc/haptop/README.md
PartOf=haptop-{side}.target haptop.target
# The link binds or dials an address of the WiFi interface: wait until the
# network is configured (network-online.target, not just network.target).
After=network-online.target
Wants=network-online.target
# Restart intensity: more than 5 starts in 30 s leave the unit failed.
StartLimitIntervalSec=30s
StartLimitBurst=5

[Service]
# READY=1 once its iceoryx2 ports and Zenoh session exist, WATCHDOG=1 from
# its bridge loop every WatchdogSec/2 (services/link/src/shell.rs).
Type=notify
NotifyAccess=main
WatchdogSec={wd}ms
Environment=HAPTOP_DOMAIN={domain}
EnvironmentFile=-/etc/haptop/haptop.env
ExecStart=/usr/local/bin/haptop-{name} --config {CONFIG_DIR}/{side}.toml --domain ${{HAPTOP_DOMAIN}}
Restart=on-failure
RestartSec=200ms
TimeoutStartSec=10s
# SIGTERM ends the loop cleanly: last health sample, Zenoh session closed
# (the peer learns at once), ports released.
KillSignal=SIGTERM
TimeoutStopSec=5s
# The same system user as every haptop service (iceoryx2 shared memory); it
# owns the keys directory (mode 0700, private keys 0600).
User=haptop
Group=haptop
RemoveIPC=no
PrivateTmp=no
# Priority, not real time: the link sets SCHED_FIFO {prio} (below every
# flight loop) and pins itself to CPU {cpu} before Zenoh starts its threads,
# which inherit both; Zenoh's threads allocate and block, so this is a
# priority, not an RT guarantee. The unit grants the limits it needs.
LimitRTPRIO={prio}
LimitRTTIME=infinity
LimitMEMLOCK=infinity

[Install]
WantedBy=haptop-{side}.target
",
        wd = cfg.link.watchdog_ms,
        domain = domain_of(cfg, side),
        prio = spec.rt_priority,
        cpu = spec.cpu,
    )
}

/// The CPU and SCHED_FIFO priority of the vehicle's supervisor in systemd
/// mode, from the vehicle's `[loops]`:
///
/// - **priority**: one above the highest vehicle loop. A hung service may
///   spin at its own SCHED_FIFO priority; the checker that must notice and
///   SIGKILL it cannot sit below it if they ever share a CPU. It stays below
///   the haptic loop's (the highest by contract: the 1 kHz force loop, on a
///   bench host that runs both sides) as long as the vehicle loops are below
///   it (`[loops]` default: 76 < 80).
/// - **CPU**: the lowest CPU index no vehicle loop is pinned to (CPU 1 on
///   the 2-core Atom: the loops are on CPU 0), so its 500 Hz wake-ups never
///   preempt a flight loop and a spinning one cannot starve it. It is pinned
///   like every real-time process, so its latency does not depend on the
///   scheduler's placement.
pub fn supervisor_rt(cfg: &Config) -> (u64, u64) {
    let vehicle: Vec<&LoopConfig> = FLIGHT_SERVICES
        .iter()
        .zip(&cfg.loops)
        .filter(|(n, _)| side_name(n) == "vehicle")
        .map(|(_, l)| l)
        .collect();
    let prio = vehicle
        .iter()
        .map(|l| l.rt_priority)
        .max()
        .unwrap_or(0)
        .saturating_add(1)
        .clamp(1, 99);
    let cpu = (0u64..)
        .find(|c| vehicle.iter().all(|l| l.cpu != *c))
        .unwrap_or(0);
    (prio, cpu)
}

/// `WatchdogSec=` of the supervisor unit \[ms\]: the rule of every service
/// ([`default_watchdog_ms`]) at its 2 ms check period.
pub fn supervisor_watchdog_ms() -> u64 {
    default_watchdog_ms(
        "supervisor",
        ipc_types::contract::limits::CHECK_PERIOD_NS / 1_000,
    )
}

/// The vehicle's `haptop-supervisor.service`: `haptop monitor` (systemd
/// mode) watching every vehicle service of [`services_of`].
pub fn supervisor_unit_file(cfg: &Config) -> String {
    let (prio, cpu) = supervisor_rt(cfg);
    let watched = services_of(ipc_types::Side::Vehicle);
    let laser = watched.contains(&"laser");
    format!(
        "# Generated by `haptop config units` from haptop-config (the vehicle's
# [loops]: SCHED_FIFO {prio}, CPU {cpu}, see haptop_config::supervisor_rt; watchdog
# {wd} ms). Do not edit: change the configuration and regenerate.
#
# The supervisor in systemd mode (`haptop monitor`): systemd runs every
# service (haptop@*.service, Restart=on-failure); this process watches them
# every 2 ms, publishes the flight mode (safe hover on a lost link, joystick,
# laser or vehicle stream, or a crash loop) and SIGKILLs a hung service so
# that systemd restarts it. systemd restarts the supervisor itself.
[Unit]
Description=haptop supervisor (vehicle, systemd mode): deadlines, safe hover, hung services killed for systemd to restart
Documentation=file:/usr/local/share/doc/haptop/README.md
PartOf=haptop-vehicle.target haptop.target
After=network.target
# Never give up on it: without the supervisor nobody commands a safe hover.
StartLimitIntervalSec=0

[Service]
# READY=1 once its ports exist, WATCHDOG=1 from its 2 ms check loop.
Type=notify
NotifyAccess=main
WatchdogSec={wd}ms
Environment=HAPTOP_DOMAIN={domain}
EnvironmentFile=-/etc/haptop/haptop.env
ExecStart=/usr/local/bin/haptop monitor --domain ${{HAPTOP_DOMAIN}} --services {services} --laser {laser}
Restart=always
RestartSec=200ms
TimeoutStartSec=10s
KillSignal=SIGTERM
TimeoutStopSec=5s
# The services' user: it may signal them and open their pidfds, and it
# maps their iceoryx2 shared memory.
User=haptop
Group=haptop
RemoveIPC=no
PrivateTmp=no
# `haptop status`: the control socket in /run/haptop, kept across restarts.
RuntimeDirectory=haptop
RuntimeDirectoryMode=0755
RuntimeDirectoryPreserve=restart
# Real time, pinned: see the header.
{rt}
[Install]
WantedBy=haptop-vehicle.target
",
        wd = supervisor_watchdog_ms(),
        rt = rt_settings(prio, cpu),
        domain = cfg.domains.vehicle_prefix,
        services = watched.join(","),
    )
}

/// The `[Service]` lines of a SCHED_FIFO unit at `prio`, pinned to `cpu`,
/// with the limits the process's own RT setup (mlockall) needs: one text
/// for the flight services and the supervisor.
fn rt_settings(prio: impl std::fmt::Display, cpu: impl std::fmt::Display) -> String {
    format!(
        "CPUSchedulingPolicy=fifo
CPUSchedulingPriority={prio}
CPUSchedulingResetOnFork=yes
CPUAffinity={cpu}
LimitRTPRIO={prio}
LimitRTTIME=infinity
LimitMEMLOCK=infinity
"
    )
}

/// The vehicle's flight recorder unit (`haptop-recorder`, MCAP of every
/// topic of the vehicle domain).
pub const RECORDER_UNIT: &str = "haptop@recorder.service";
/// Where the deployed recorder writes (systemd `StateDirectory=`).
pub const RECORDINGS_DIR: &str = "/var/lib/haptop/recordings";
/// Nice value of the recorder: behind every real-time loop (they are
/// SCHED_FIFO anyway) and behind the host's interactive work.
pub const RECORDER_NICE: i32 = 10;
/// The recorder's watchdog \[ms\]: it pings from its poll loop (2 kHz), so
/// 2 s is a hang, not a busy disk (its writer thread absorbs the disk).
pub const RECORDER_WATCHDOG_MS: u64 = 2_000;

/// The vehicle's [`RECORDER_UNIT`]: not real time (`Nice=`), idle I/O
/// class, files rotated by the recorder, under [`RECORDINGS_DIR`].
pub fn recorder_unit_file(cfg: &Config) -> String {
    format!(
        "# Generated by `haptop config units` from haptop-config (the vehicle's
# [domains]; haptop_config::RECORDER_NICE, RECORDER_WATCHDOG_MS). Do not
# edit: change the configuration and regenerate.
#
# The flight recorder: every topic of the vehicle domain to MCAP (JSON
# Schema channels that Foxglove and the Python mcap reader open), a new file
# every 600 s or 256 MiB; a crash leaves the file readable up to its last
# chunk. Not real time: it only reads samples, so a slow disk costs
# recorded samples (counted per channel), never a control deadline.
[Unit]
Description=haptop flight recorder (vehicle): every topic to MCAP
Documentation=file:/usr/local/share/doc/haptop/README.md
PartOf=haptop-vehicle.target haptop.target
After=network.target
StartLimitIntervalSec=30s
StartLimitBurst=5

[Service]
# READY=1 once it polls, WATCHDOG=1 from its poll loop.
Type=notify
NotifyAccess=main
WatchdogSec={wd}ms
Environment=HAPTOP_DOMAIN={domain}
EnvironmentFile=-/etc/haptop/haptop.env
ExecStart=/usr/local/bin/haptop-recorder --domain ${{HAPTOP_DOMAIN}} --out {dir} --quiet
Restart=on-failure
RestartSec=1s
TimeoutStartSec=10s
# SIGTERM: the last chunk, the summary and the index are written.
KillSignal=SIGTERM
TimeoutStopSec=10s
User=haptop
Group=haptop
RemoveIPC=no
PrivateTmp=no
StateDirectory=haptop/recordings
StateDirectoryMode=0750
# Not real time: behind everything interactive, idle disk class.
Nice={nice}
IOSchedulingClass=idle

[Install]
WantedBy=haptop-vehicle.target
",
        wd = RECORDER_WATCHDOG_MS,
        domain = cfg.domains.vehicle_prefix,
        dir = RECORDINGS_DIR,
        nice = RECORDER_NICE,
    )
}

/// Every unit of `profile`'s hosts as (file name, text): the
/// `haptop@<name>.service` of each [`deployed_services`] entry of the host,
/// and on the vehicle [`SUPERVISOR_UNIT`] and [`RECORDER_UNIT`]. What `haptop config units`
/// writes and `deploy/` holds.
pub fn units(cfg: &Config, profile: Profile) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = deployed_services()
        .into_iter()
        .filter(|n| match profile {
            Profile::All => true,
            Profile::Vehicle => side_name(n) == "vehicle",
            Profile::Ground => side_name(n) == "ground",
        })
        .filter_map(|n| unit_file(cfg, n).map(|t| (format!("haptop@{n}.service"), t)))
        .collect();
    if profile != Profile::Ground {
        out.push((SUPERVISOR_UNIT.to_string(), supervisor_unit_file(cfg)));
        out.push((RECORDER_UNIT.to_string(), recorder_unit_file(cfg)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(src: &str) -> String {
        load_str("t.toml", src).unwrap_err().to_string()
    }

    #[test]
    fn defaults_come_from_the_structs() {
        let c = Config::default();
        assert_eq!(c.haptic, HapticParams::default());
        assert_eq!(c.trajectory, TrajParams::default());
        assert_eq!(c.avoidance, AvoidParams::default());
        for (i, n) in FLIGHT_SERVICES.iter().enumerate() {
            let (_, s) = ipc_types::service_by_name(n).unwrap();
            assert_eq!(c.loops[i].period_us, s.period_us);
            assert_eq!(c.loops[i].rt_priority, u64::from(s.rt_priority));
        }
    }

    #[test]
    fn every_default_is_inside_its_range_and_keys_are_unique() {
        let c = Config::default();
        let s = schema();
        for p in &s {
            if let (Some(r), v) = (p.range, (p.get)(&c)) {
                match v {
                    Val::F(x) => assert!(r.contains(x), "{p:?} default {x} outside {r}"),
                    Val::U(x) => assert!(r.contains(x as f64), "{p:?} default {x} outside {r}"),
                    Val::V3(a) => assert!(a.iter().all(|x| r.contains(*x)), "{p:?}"),
                    Val::S(_) => panic!("{p:?} string with a range"),
                }
            }
            assert!(SECTIONS.contains(&p.section));
            assert_eq!(
                s.iter()
                    .filter(|q| q.section == p.section && q.key == p.key)
                    .count(),
                1
            );
        }
    }

    #[test]
    fn show_round_trips_to_the_same_config() {
        let text = show(&Config::default(), Profile::All);
        assert_eq!(load_str("show.toml", &text).unwrap(), Config::default());
        let mut c = Config::default();
        c.haptic.k_m = [10.0, 20.0, 30.0];
        c.loops[2].watchdog_ms = 900;
        c.devices.hokuyo_path = "/dev/ttyACM7".into();
        let text = show(&c, Profile::All);
        assert!(text.contains("default [25.0, 25.0, 25.0]"), "{text}");
        assert_eq!(load_str("show.toml", &text).unwrap(), c);
    }

    #[test]
    fn setters_reach_their_field() {
        // Setting each parameter to a different in-range value changes what
        // its getter reads, and nothing else.
        let d = Config::default();
        for p in schema() {
            let mut c = d.clone();
            let new = match (p.get)(&d) {
                Val::F(x) => Val::F(pick(p.range.unwrap(), x, false)),
                Val::U(x) => Val::U(pick(p.range.unwrap(), x as f64, true) as u64),
                Val::V3(a) => Val::V3(a.map(|x| pick(p.range.unwrap(), x, false))),
                Val::S(s) => Val::S(format!("{s}x")),
            };
            (p.set)(&mut c, &new);
            assert_eq!((p.get)(&c), new, "{p:?}");
            let changed = schema()
                .iter()
                .filter(|q| (q.get)(&c) != (q.get)(&d))
                .count();
            assert_eq!(changed, 1, "{p:?} changed {changed} parameters");
        }
    }

    /// An in-range value other than `x` (an integer when `int`).
    fn pick(r: Range, x: f64, int: bool) -> f64 {
        let mid = (r.lo + r.hi) / 2.0;
        [
            r.lo,
            r.hi,
            mid,
            mid.round(),
            r.lo + 1.0,
            r.hi - 1.0,
            mid * 1.5,
        ]
        .into_iter()
        .find(|c| r.contains(*c) && *c != x && (!int || c.fract() == 0.0))
        .expect("a range with two values")
    }

    #[test]
    fn out_of_range_names_line_range_and_unit() {
        let e = err("[haptic]\nr_star_m = 0.02\nk_ob_npm = 30000.0\n");
        assert!(
            e.starts_with("t.toml:3:12: k_ob_npm = 30000.0: must be in (0, 20000] N/m"),
            "{e}"
        );
    }

    #[test]
    fn unknown_key_lists_the_allowed_keys() {
        let e = err("[trajectory]\n\nv_max = 2.0\n");
        assert!(
            e.starts_with(
                "t.toml:3:1: unknown key [trajectory] v_max; allowed keys: v_max_mps, a_max_mps2"
            ),
            "{e}"
        );
    }

    #[test]
    fn wrong_type_names_the_expected_type() {
        let e = err("[loops]\nhaptic_period_us = 1000.5\n");
        assert!(
            e.starts_with(
                "t.toml:2:20: haptic_period_us = 1000.5: wrong type: expected an integer (us)"
            ),
            "{e}"
        );
        let e = err("[haptic]\nk_m_mpm = [1.0, 2.0]\n");
        assert!(
            e.starts_with(
                "t.toml:2:11: k_m_mpm = [1.0, 2.0]: wrong type: expected an array of 3 floats"
            ),
            "{e}"
        );
    }

    #[test]
    fn unknown_section_lists_the_sections() {
        let e = err("[haptic]\nr_star_m = 0.02\n\n[hapic]\nx = 1\n");
        assert!(
            e.starts_with(
                "t.toml:4:2: unknown section [hapic]; allowed sections: haptic, trajectory"
            ),
            "{e}"
        );
    }

    #[test]
    fn malformed_toml_gives_its_position() {
        let e = err("[haptic]\nr_star_m = = 0.02\n");
        assert!(e.starts_with("t.toml:2:"), "{e}");
        assert!(e.contains("malformed configuration"), "{e}");
        let e = err("r_star_m = 0.02\n");
        assert!(e.starts_with("t.toml:1:") && e.contains("[section]"), "{e}");
    }

    #[test]
    fn cross_field_rules_are_checked() {
        let e = err("[avoidance]\nd_crit_m = 1.6\n");
        assert!(e.starts_with("t.toml:1:2: [avoidance]:"), "{e}");
        let e = err("[loops]\nhaptic_watchdog_ms = 100\nlaser_period_us = 100000\nlaser_watchdog_ms = 300\n");
        assert!(
            e.contains("laser_watchdog_ms = 300: must be at least 4 loop periods"),
            "{e}"
        );
    }

    #[test]
    fn errors_come_in_file_order() {
        let e = load_str(
            "t.toml",
            "[trajectory]\nv_max_mps = \"fast\"\n[haptic]\nzz = 1\n[avoidance]\neps_m = 0.0\n",
        )
        .unwrap_err();
        let lines: Vec<&str> = e.messages.iter().map(|m| &m[..9]).collect();
        assert_eq!(lines, ["t.toml:2:", "t.toml:4:", "t.toml:6:"], "{e}");
    }

    #[test]
    fn all_errors_are_reported() {
        let e = load_str("t.toml", "[haptic]\nr_star_m = -1.0\nfoo = 1\n[x]\n").unwrap_err();
        assert_eq!(e.messages.len(), 3, "{e}");
    }

    #[test]
    fn unit_file_carries_the_contract() {
        let c = Config::default();
        let u = unit_file(&c, "haptic").unwrap();
        assert!(u.contains("CPUSchedulingPriority=80\n"), "{u}");
        assert!(u.contains("WatchdogSec=500ms\n"), "{u}");
        assert!(u.contains("Environment=HAPTOP_DOMAIN=haptop_gs_\n"), "{u}");
        let u = unit_file(&c, "laser").unwrap();
        assert!(u.contains("--device /dev/hokuyo"), "{u}");
        assert!(unit_file(&c, "sim").is_none());
        assert!(unit_file(&c, "supervisor").is_none());
    }

    #[test]
    fn link_units_grant_the_links_priority_and_wait_for_the_network() {
        let c = Config::default();
        for (n, side) in [("uav-link", "vehicle"), ("gs-link", "ground")] {
            let u = unit_file(&c, n).unwrap();
            assert!(u.contains(&format!("ExecStart=/usr/local/bin/haptop-{n} --config /etc/haptop/{side}.toml --domain ${{HAPTOP_DOMAIN}}\n")), "{u}");
            assert!(
                u.contains("Type=notify\n") && u.contains("WatchdogSec=2000ms\n"),
                "{u}"
            );
            assert!(
                u.contains("After=network-online.target\nWants=network-online.target\n"),
                "{u}"
            );
            let prio = ipc_types::service_by_name(n).unwrap().1.rt_priority;
            assert!(prio > 0);
            assert!(
                u.contains(&format!("LimitRTPRIO={prio}\n"))
                    && u.contains("LimitMEMLOCK=infinity\n")
                    && !u.contains("CPUScheduling"),
                "{u}"
            );
            assert!(
                u.contains(&format!("WantedBy=haptop-{side}.target\n")),
                "{u}"
            );
        }
        let mut c = Config::default();
        c.link.watchdog_ms = 3_000;
        assert!(unit_file(&c, "uav-link")
            .unwrap()
            .contains("WatchdogSec=3000ms\n"));
    }

    #[test]
    fn the_supervisor_unit_watches_every_vehicle_service_between_the_priorities() {
        let c = Config::default();
        let u = supervisor_unit_file(&c);
        assert!(u.contains("ExecStart=/usr/local/bin/haptop monitor --domain ${HAPTOP_DOMAIN} --services laser,avoidance,trajectory,controller,uav-link --laser true\n"), "{u}");
        assert!(
            u.contains("Restart=always\n") && u.contains("Type=notify\n"),
            "{u}"
        );
        assert!(u.contains("WatchdogSec=500ms\n"), "{u}");
        let (prio, cpu) = supervisor_rt(&c);
        assert_eq!((prio, cpu), (76, 1));
        let haptic = c.loops[0].rt_priority;
        assert!(c.loops[1..].iter().all(|l| l.rt_priority < prio) && prio < haptic);
        assert!(c.loops[1..].iter().all(|l| l.cpu != cpu));
        assert!(
            u.contains("CPUSchedulingPriority=76\nCPUSchedulingResetOnFork=yes\nCPUAffinity=1\n"),
            "{u}"
        );
        // follows [loops]
        let mut c2 = c.clone();
        c2.loops[4].rt_priority = 77;
        c2.loops[1].cpu = 1;
        assert_eq!(supervisor_rt(&c2), (78, 2));
    }

    #[test]
    fn the_recorder_unit_is_not_real_time_and_keeps_its_files() {
        let u = recorder_unit_file(&Config::default());
        assert!(
            u.contains(&format!("Nice={RECORDER_NICE}\n")) && RECORDER_NICE > 0,
            "{u}"
        );
        assert!(
            !u.contains("CPUScheduling") && !u.contains("LimitRTPRIO"),
            "{u}"
        );
        assert!(
            u.contains("Type=notify\n") && u.contains("WatchdogSec=2000ms\n"),
            "{u}"
        );
        assert!(u.contains(&format!("--out {RECORDINGS_DIR} ")), "{u}");
        assert!(u.contains("StateDirectory=haptop/recordings\n"), "{u}");
        assert!(
            u.contains("RemoveIPC=no\n") && u.contains("PrivateTmp=no\n"),
            "{u}"
        );
    }

    #[test]
    fn units_per_host() {
        let c = Config::default();
        let names = |p| units(&c, p).into_iter().map(|(n, _)| n).collect::<Vec<_>>();
        assert_eq!(
            names(Profile::Vehicle),
            [
                "haptop@laser.service",
                "haptop@avoidance.service",
                "haptop@trajectory.service",
                "haptop@controller.service",
                "haptop@uav-link.service",
                "haptop-supervisor.service",
                "haptop@recorder.service"
            ]
        );
        assert_eq!(
            names(Profile::Ground),
            ["haptop@haptic.service", "haptop@gs-link.service"]
        );
        assert_eq!(names(Profile::All).len(), 9);
    }

    #[test]
    fn the_link_section_is_checked_with_its_positions() {
        let e = err("[link]\nvehicle_id = \"uav 1\"\n");
        assert!(
            e.starts_with("t.toml:1:2: [link]: vehicle id \"uav 1\""),
            "{e}"
        );
        let e = err("[link]\nendpoint = \"quic/10.0.0.1\"\n");
        assert!(e.starts_with("t.toml:1:2: [link]: bad endpoint"), "{e}");
        let e = err("[link]\nkeys = \"/k\"\n");
        assert!(
            e.starts_with(
                "t.toml:2:1: unknown key [link] keys; allowed keys: vehicle_id, endpoint, keys_dir"
            ),
            "{e}"
        );
        let c = load_str("t.toml", "[link]\nendpoint = \"quic/192.168.1.20:7447\"\n").unwrap();
        assert_eq!(c.link.endpoint, "quic/192.168.1.20:7447");
        assert!(show(&c, Profile::Ground).contains("\n[link]\n"));
    }
}
