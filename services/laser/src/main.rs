//! `haptop-laser`: the Hokuyo UTM-30LN driver process.
//!
//! Runs [`laser::driver::Driver`] on the serial device through
//! [`laser::port::run`], publishes every verified scan as the
//! `ipc_types::LaserScan` that [`laser::output::fill_laser_scan`] builds
//! (`t_ns` = host acquisition time), notifies `LASER_SCAN_READY`, and
//! publishes a `ServiceHealth` at 5 Hz with the fault bits of
//! [`laser::output::DeviceHealth`]. The decisions are the library's.
//!
//! ```text
//! haptop-laser --device /dev/ttyACM0 --domain uav
//! haptop-laser --config /etc/haptop/vehicle.toml --domain haptop_uav_
//! ```
//!
//! With `--config FILE` the driver's parameters come from `[laser]` and the
//! device from `[devices] hokuyo_path` of the host file; `--device` wins
//! over the file. `--print-config` prints the effective parameters.

use haptop_config_schema::Schema;
use haptop_runtime::log::{error, info, warn};
use haptop_runtime::WakeNotifier;
use haptop_runtime::{
    health::LoopStats, ipc::Pub, now_ns, open_node, periodic::Tick, rt, shutdown, HEALTH_PERIOD_NS,
};
use ipc_types::{service_by_name, LaserScan, ServiceHealth, LASER_SCAN_READY};
use laser::driver::{Driver, DriverParams, StampedScan};
use laser::output::{fill_laser_scan, DeviceHealth};
use laser::port::{run, PortHooks, PortOptions};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str =
    "usage: haptop-laser [--device PATH] [--config FILE] [--print-config] [--domain PREFIX]

Drives a Hokuyo UTM-30LN (SCIP 2.0) on the serial device PATH (a USB
CDC-ACM port such as /dev/ttyACM0, or the pty symlink of `haptop emulate
laser`) and publishes its scans on the iceoryx2 domain PREFIX (default: uav).

  --device PATH    serial device of the sensor; overrides the host file's
                   [devices] hokuyo_path (the flag wins). Required without
                   --config
  --config FILE    read [laser] and [devices] hokuyo_path from the host file
                   FILE (e.g. /etc/haptop/vehicle.toml); any error refuses the
                   start with file:line:col. Without it: the compiled-in
                   defaults
  --print-config   print the effective parameters as TOML and exit
  --domain PREFIX  iceoryx2 domain prefix (default uav)
  -h, --help       this help";

struct Args {
    device: Option<PathBuf>,
    domain: String,
    config: Option<PathBuf>,
    print_config: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        device: None,
        domain: "uav".to_string(),
        config: None,
        print_config: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--device" => a.device = Some(PathBuf::from(it.next().ok_or("--device needs a PATH")?)),
            "--domain" => a.domain = it.next().ok_or("--domain needs a PREFIX")?,
            "--config" => a.config = Some(PathBuf::from(it.next().ok_or("--config needs a FILE")?)),
            "--print-config" => a.print_config = true,
            "-h" | "--help" => return Err(String::new()),
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    Ok(a)
}

/// What the laser reads from the host file.
#[derive(Debug, Clone, PartialEq)]
struct LaserConfig {
    /// `[laser]`.
    driver: DriverParams,
    /// `[devices] hokuyo_path` (`[devices]` is shared with other services).
    hokuyo_path: String,
}

impl Default for LaserConfig {
    fn default() -> Self {
        Self {
            driver: DriverParams::default(),
            hokuyo_path: laser::driver::DEFAULT_DEVICE_PATH.into(),
        }
    }
}

fn config_schema() -> Schema<LaserConfig> {
    Schema::<LaserConfig>::new()
        .section(
            DriverParams::SECTION,
            DriverParams::PARAMS,
            |c| &c.driver,
            |c| &mut c.driver,
        )
        .section(
            "devices",
            laser::driver::DEVICE_PARAMS,
            |c| &c.hokuyo_path,
            |c| &mut c.hokuyo_path,
        )
        .shared("devices")
        .check(DriverParams::SECTION, |c| c.driver.validate())
}

/// Publishes scans and the health sample.
struct Shell {
    scans: Pub<LaserScan>,
    /// `ipc_types::LASER_SCAN_READY`, notified after each scan (`None`:
    /// not available, warned once; avoidance then polls at its deadlines).
    ready: Option<WakeNotifier>,
    health_pub: Option<Pub<ServiceHealth>>,
    sample: Box<LaserScan>,
    health: ServiceHealth,
    stats: LoopStats,
    period_ns: u64,
    last_rx_ns: u64,
    next_health_ns: u64,
    device: DeviceHealth,
    publish_errors: u64,
    /// systemd READY=1 (sent at construction, ports open) and WATCHDOG=1.
    notifier: haptop_runtime::notify::Notifier,
}

impl PortHooks for Shell {
    fn on_scan(&mut self, s: &StampedScan) {
        let m = &mut self.sample;
        fill_laser_scan(s, m);
        if self.scans.publish_stamped(m).is_err() {
            self.publish_errors += 1;
        } else if let Some(w) = self.ready.as_mut() {
            // avoidance projects it now, not at its next 10 ms deadline
            w.notify();
        }
        // One "cycle" per scan: its arrival against the expected one (the
        // previous arrival plus a period) and the time to publish it.
        let deadline = if self.last_rx_ns == 0 {
            s.t_rx_ns
        } else {
            self.last_rx_ns + self.period_ns
        };
        let tick = Tick {
            deadline_ns: deadline,
            wake_ns: s.t_rx_ns,
            wake_latency_ns: s.t_rx_ns.saturating_sub(deadline),
            missed: 0,
        };
        self.stats.record(&tick, now_ns().saturating_sub(s.t_rx_ns));
        self.last_rx_ns = s.t_rx_ns;
    }

    fn on_cycle(&mut self, driver: &Driver, now: u64) {
        self.notifier.tick(now);
        if now < self.next_health_ns {
            return;
        }
        self.next_health_ns = now + HEALTH_PERIOD_NS;
        let bits = self.device.fault_bits(driver, now);
        self.stats.record_faults(bits);
        self.stats.fill(&mut self.health, now);
        if let Some(h) = self.health_pub.as_mut() {
            if h.publish(&mut self.health).is_err() {
                self.publish_errors += 1;
            }
        }
        self.stats.end_interval();
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) if e.is_empty() => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("haptop-laser: {e}\n\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let schema = config_schema();
    let defaults = LaserConfig::default();
    let file = args.config.as_deref();
    let mut cfg = match haptop_runtime::config::load_or_exit(&schema, defaults.clone(), file) {
        Ok(c) => c,
        Err(code) => return code,
    };

    // The flag wins over the file.
    if let Some(d) = &args.device {
        cfg.hokuyo_path = d.display().to_string();
    }
    if args.print_config {
        return haptop_runtime::config::print("laser", &schema, &cfg, &defaults, file);
    }
    if args.device.is_none() && args.config.is_none() {
        eprintln!("haptop-laser: --device PATH (or --config FILE) is required\n\n{USAGE}");
        return ExitCode::from(2);
    }
    haptop_runtime::log::init("haptop-laser");
    let device = PathBuf::from(&cfg.hokuyo_path);
    let Some((svc_index, spec)) = service_by_name("laser") else {
        error!("haptop-laser: no \"laser\" service in ipc_types::SERVICES");
        return ExitCode::FAILURE;
    };
    if let Err(e) = shutdown::install() {
        error!("haptop-laser: cannot install the signal handler: {e}");
        return ExitCode::FAILURE;
    }
    let node = match open_node(spec.name, &args.domain) {
        Ok(n) => n,
        Err(e) => {
            error!("haptop-laser: iceoryx2 node: {e}");
            return ExitCode::FAILURE;
        }
    };
    let scans = match Pub::<LaserScan>::new(&node) {
        Ok(p) => p,
        Err(e) => {
            error!("haptop-laser: LaserScan publisher: {e}");
            return ExitCode::FAILURE;
        }
    };
    let ready = WakeNotifier::or_warn(&node, &LASER_SCAN_READY, "haptop-laser");
    let health_pub = match Pub::<ServiceHealth>::new(&node) {
        Ok(p) => Some(p),
        Err(e) => {
            warn!("haptop-laser: no health samples ({e}); flying on");
            None
        }
    };
    let params = cfg.driver;
    let status = rt::apply(&rt::RtSettings::from_spec(spec));
    let start = now_ns();
    let mut shell = Shell {
        scans,
        ready,
        health_pub,
        sample: Box::new(LaserScan::zeroed()),
        health: ServiceHealth::zeroed(),
        stats: LoopStats::new(svc_index, status.rt_flags(), start),
        period_ns: spec.period_us * 1000,
        last_rx_ns: 0,
        next_health_ns: start,
        device: DeviceHealth::new(),
        publish_errors: 0,
        notifier: haptop_runtime::notify::Notifier::from_env("laser", start),
    };
    let mut driver = Driver::new(params);
    info!(
        "haptop-laser: driving {} on domain {}",
        device.display(),
        args.domain
    );
    run(
        &device,
        &mut driver,
        PortOptions::default(),
        now_ns,
        shutdown::shutdown_requested,
        &mut shell,
    );
    let c = driver.counters();
    info!(
        "haptop-laser: stopped: {} scans published, {} faults, {} reconnects, {} publish errors",
        c.scans_published,
        c.faults(),
        c.handshakes.saturating_sub(1),
        shell.publish_errors
    );
    ExitCode::SUCCESS
}
