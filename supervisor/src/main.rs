//! `haptop`: the one front command (DESIGN.md, "One front command").

mod bench;
mod campaign_cmd;
mod config_cmd;
mod control;
mod devices;
mod emulate;
mod jitter;
mod launch;
mod linkbench;
mod linkup;
mod monitor;
mod netem;
mod recording;
mod reference;
mod spawn;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use sim::flight::FlightParams;
use sim::scenario::Scenario;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "haptop",
    version,
    about = "Bilateral haptic teleoperation of a multirotor UAV"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario (a built-in name or a path to a TOML file).
    Sim {
        /// Built-in scenario name (see `haptop sim --list`) or a TOML file.
        scenario: Option<String>,
        /// Run the whole closed loop in one process on a fixed step
        /// (deterministic, much faster than real time).
        #[arg(long)]
        in_process: bool,
        /// Directory for summary.json, timeseries.csv and plot.svg.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// List the built-in scenarios and exit.
        #[arg(long)]
        list: bool,
        /// Print no progress.
        #[arg(long, short)]
        quiet: bool,
        /// The host configuration (`haptop config show` prints one); its
        /// `[domains]` give the iceoryx2 domains unless the flags below do.
        #[arg(long)]
        config: Option<PathBuf>,
        /// iceoryx2 domain (resource prefix) of the vehicle processes
        /// [default: from --config, else haptop_uav_].
        #[arg(long)]
        vehicle_domain: Option<String>,
        /// iceoryx2 domain of the ground-station processes [default: from
        /// --config, else the vehicle's + "gs_"; with --one-domain, the
        /// vehicle's]. A domain other than the vehicle's is joined to it
        /// only by the WiFi link (the `gs-link` and `uav-link` processes
        /// over Zenoh).
        #[arg(long)]
        ground_domain: Option<String>,
        /// The ground station in its own domain, joined to the vehicle only
        /// by the Zenoh link (mTLS over QUIC on loopback): the default, as
        /// on the two real hosts. Kept for scripts that ask for it.
        #[arg(long, conflicts_with = "one_domain")]
        link: bool,
        /// Both sides in the vehicle's domain, no link: the ground-station
        /// processes talk to the vehicle's over iceoryx2 directly (a bench
        /// setup, e.g. to judge the supervisor without the WiFi link).
        #[arg(long, conflicts_with_all = ["link", "link_impair", "link_partition", "keys"])]
        one_domain: bool,
        /// Impair the link with `haptop netem` between its two ends
        /// (implies --link): `loss=0.1,delay_ms=20,jitter_ms=10`
        /// (keys: loss [1], burst_len [datagrams], delay_ms, jitter_ms [ms]).
        #[arg(long)]
        link_impair: Option<String>,
        /// Cut the link for a while (implies --link): `START_S+DURATION_S`
        /// from the proxy's start; repeatable.
        #[arg(long)]
        link_partition: Vec<String>,
        /// Link credentials (`haptop keys` makes them) [default: a fresh
        /// set in OUT/keys].
        #[arg(long)]
        keys: Option<PathBuf>,
        /// Record every topic of the vehicle domain to MCAP in
        /// OUT/recording/ with the flight recorder (`haptop plot
        /// OUT/recording` redraws the figures from it).
        #[arg(long)]
        record: bool,
    },
    /// Fly N random worlds of the documented classes in process and judge
    /// the vehicle's clearance against r_u (exit 1 on any collision).
    Campaign(campaign_cmd::CampaignArgs),
    /// Serve an emulated device (the Hokuyo or the autopilot) on a
    /// pseudo-terminal for bench tests of any client.
    Emulate(emulate::EmulateArgs),
    /// Show every service of the running supervisor.
    Status(control::StatusArgs),
    /// Hot-restart one service of the running supervisor.
    Restart(control::RestartArgs),
    /// Check or print the configuration.
    Config(config_cmd::ConfigArgs),
    /// Measure every loop's deadline jitter against the platform's limit.
    Jitter(jitter::JitterArgs),
    /// Benchmarks: compute per step, IPC latency.
    Bench(bench::BenchArgs),
    /// Record every topic of an iceoryx2 domain to MCAP until SIGTERM/SIGINT.
    Record(recording::RecordArgs),
    /// Redraw the flight figures (plot.svg, timeseries.csv, summary.json)
    /// from a recording.
    Plot(recording::PlotArgs),
    /// Feed a recording through a service and compare with its recorded
    /// output (exit 1 beyond the tolerance).
    Replay(recording::ReplayArgs),
    /// Systemd mode: watch the services systemd runs on this host (no
    /// spawning): publish the flight mode (safe hover on a lost link or
    /// stream), SIGKILL a hung service so that systemd restarts it, adopt the
    /// restarted process.
    Monitor(monitor::MonitorArgs),
    /// Generate the link credentials of a new installation: a CA, the
    /// ground station's and the vehicle's certificates and private keys
    /// (mode 0600). Copy `ca.pem`, `gs.*` to the ground station and
    /// `ca.pem`, `uav.*` to the vehicle; keep `ca.key` offline.
    Keys {
        /// Directory to write (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// The vehicle's id (key expressions `haptop/<ID>/…`; certificate
        /// names `haptop-gs-<ID>`, `haptop-uav-<ID>`).
        #[arg(long, default_value = "uav1")]
        vehicle_id: String,
        /// Extra subject alternative name for both certificates (a host
        /// name or IP address the peer dials); repeatable.
        #[arg(long)]
        san: Vec<String>,
        /// Overwrite existing files.
        #[arg(long)]
        force: bool,
    },
    /// A UDP impairment proxy (loss, bursts, delay, jitter, partitions) for
    /// the ground ↔ vehicle link: what `tc netem` would do.
    Netem(netem::NetemArgs),
    /// Run the supervisor (started by `haptop sim`; in spawn mode it starts
    /// and monitors every service).
    #[command(hide = true)]
    Supervise {
        #[arg(long)]
        scenario: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        bin_dir: PathBuf,
        #[arg(long)]
        vehicle_domain: String,
        #[arg(long)]
        ground_domain: String,
        #[arg(long)]
        quiet: bool,
        /// Take over the running services of a supervisor that died.
        #[arg(long)]
        adopt: bool,
        #[arg(long)]
        keys: Option<PathBuf>,
        #[arg(long)]
        link_impair: Option<String>,
        #[arg(long)]
        link_partition: Vec<String>,
        #[arg(long)]
        record: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("haptop: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim {
            scenario,
            in_process,
            out,
            list,
            quiet,
            config,
            vehicle_domain,
            ground_domain,
            link,
            one_domain,
            link_impair,
            link_partition,
            keys,
            record,
        } => {
            if list {
                for n in Scenario::builtin_names() {
                    println!("{n}");
                }
                return Ok(ExitCode::SUCCESS);
            }
            let Some(name) = scenario else {
                bail!(
                    "name a scenario (built-in: {})",
                    Scenario::builtin_names().join(", ")
                );
            };
            let s = Scenario::load(&name).map_err(|e| anyhow::anyhow!("{e}"))?;
            if in_process {
                if record {
                    bail!("--record records the processes' topics: fly without --in-process");
                }
                sim_in_process(s, &out, quiet)
            } else {
                if let Some(i) = &link_impair {
                    netem::Impairment::parse(i).context("--link-impair")?;
                }
                let link_args = linkup::LinkArgs {
                    keys,
                    impair: link_impair,
                    partitions: link_partition,
                };
                let _ = link; // the default; only --one-domain turns it off
                let want_link = !one_domain;
                let (vehicle, ground) =
                    flight_domains(config.as_deref(), vehicle_domain, ground_domain, want_link)?;
                if link_args.proxied() && vehicle == ground {
                    bail!("--link-impair/--link-partition need two domains joined by the link");
                }
                // A fault this flight cannot inject: refused at its line.
                spawn::refuse_faults(
                    &s,
                    spawn::FaultSupport {
                        link: vehicle != ground,
                        laser_driver: !devices::service_args("laser", &out).is_empty(),
                    },
                )
                .map_err(|e| anyhow::anyhow!("{e}"))?;
                sim_multi_process(
                    &name, &s, &out, quiet, &vehicle, &ground, &link_args, record,
                )
            }
        }
        Cmd::Campaign(a) => campaign_cmd::run(a),
        Cmd::Emulate(a) => emulate::run(a),
        Cmd::Status(a) => control::status_main(a),
        Cmd::Restart(a) => control::restart_main(a),
        Cmd::Config(a) => config_cmd::run(a),
        Cmd::Jitter(a) => jitter::run(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Record(a) => Ok(recording::record(a)),
        Cmd::Plot(a) => recording::plot(a),
        Cmd::Replay(a) => Ok(recording::replay(a)),
        Cmd::Monitor(a) => monitor::run(a),
        Cmd::Keys {
            out,
            vehicle_id,
            san,
            force,
        } => {
            let files = link::keys::generate(&out, &vehicle_id, &san, force)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Netem(a) => netem::run(&a).map(|()| ExitCode::SUCCESS),
        Cmd::Supervise {
            scenario,
            out,
            bin_dir,
            vehicle_domain,
            ground_domain,
            quiet,
            adopt,
            keys,
            link_impair,
            link_partition,
            record,
        } => {
            let code = spawn::run(&spawn::SpawnArgs {
                scenario,
                out,
                bin_dir,
                vehicle_domain,
                ground_domain,
                quiet,
                adopt,
                link: linkup::LinkArgs {
                    keys,
                    impair: link_impair,
                    partitions: link_partition,
                },
                record,
            })?;
            Ok(ExitCode::from(code.clamp(0, 255) as u8))
        }
    }
}

/// The iceoryx2 domains of a flight: the flags, else the configuration's
/// `[domains]`, else the defaults (with `link`, the ground in the vehicle's
/// domain name followed by `gs_`; without, both sides in the vehicle's
/// domain). Two different domains are joined by the WiFi link.
fn flight_domains(
    config: Option<&std::path::Path>,
    vehicle: Option<String>,
    ground: Option<String>,
    link: bool,
) -> Result<(String, String)> {
    let cfg = match config {
        Some(p) => Some(haptop_config::load_file(p).map_err(|e| anyhow::anyhow!("{e}"))?),
        None => None,
    };
    let vehicle = vehicle
        .or_else(|| cfg.as_ref().map(|c| c.domains.vehicle_prefix.clone()))
        .unwrap_or_else(|| ipc_types::DEFAULT_VEHICLE_PREFIX.to_string());
    let ground = if link {
        ground
            .or_else(|| cfg.as_ref().map(|c| c.domains.ground_prefix.clone()))
            .unwrap_or_else(|| format!("{vehicle}gs_"))
    } else {
        // One domain means one: the configuration's ground prefix (that of
        // the two-host deployment) does not split it.
        match ground {
            Some(g) if g != vehicle => bail!(
                "--one-domain flies both sides in the vehicle's domain {vehicle:?}, but \
                 --ground-domain is {g:?}; drop one of the two"
            ),
            _ => vehicle.clone(),
        }
    };
    if link && ground == vehicle {
        bail!(
            "the link needs the ground station in a domain of its own, but both are {vehicle:?}; \
             give --ground-domain (or [domains] ground_prefix) another prefix, or fly with \
             --one-domain (no link)"
        );
    }
    Ok((vehicle, ground))
}

/// Flies a scenario with the supervisor and every service as separate OS
/// processes, in real time.
#[allow(clippy::too_many_arguments)]
fn sim_multi_process(
    name: &str,
    s: &Scenario,
    out: &std::path::Path,
    quiet: bool,
    vehicle_domain: &str,
    ground_domain: &str,
    link: &linkup::LinkArgs,
    record: bool,
) -> Result<ExitCode> {
    let mut needed = vec!["sim"];
    if record {
        needed.push("recorder");
    }
    let split = vehicle_domain != ground_domain;
    needed.extend(
        spawn::FLIGHT_SERVICES
            .iter()
            .filter(|n| **n != "laser" && (split || !spawn::is_link(n))),
    );
    let bin_dir = launch::binary_dir(&needed, quiet)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Stale outputs must not pass for this run's.
    for f in [
        "summary.json",
        "health.json",
        "timeseries.csv",
        "plot.svg",
        "pids.json",
        "latency.json",
        "front_events.json",
        "link.json",
        "netem.json",
        "link_ports.json",
        "scenario_clock.json",
        "world_faults.json",
    ] {
        let _ = std::fs::remove_file(out.join(f));
    }
    if !quiet {
        eprintln!(
            "haptop: flying {} ({:.0} s) with every service as its own process; logs in {}",
            s.name,
            s.duration_s,
            out.join("logs").display()
        );
    }
    // The supervisor is the `haptop` next to the service binaries: building
    // them (`cargo build --workspace --bins`) may have replaced this very
    // executable, and a replaced one has no path any more.
    let exe = match bin_dir.join("haptop") {
        p if p.is_file() => p,
        _ => std::env::current_exe().context("locating haptop")?,
    };
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("supervise")
        .arg("--scenario")
        .arg(name)
        .arg("--out")
        .arg(out)
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--vehicle-domain")
        .arg(vehicle_domain)
        .arg("--ground-domain")
        .arg(ground_domain)
        .args(link.to_cli());
    if quiet {
        cmd.arg("--quiet");
    }
    if record {
        cmd.arg("--record");
    }
    launch::interrupt::install();
    let (status, forwarded) = launch::supervise_supervisor(&mut cmd, out, quiet)?;
    reap_leftovers(out);
    if forwarded {
        eprintln!("haptop: flight interrupted; every process stopped");
        return Ok(ExitCode::from(130));
    }
    let summary_path = out.join("summary.json");
    let text = std::fs::read_to_string(&summary_path).with_context(|| {
        format!(
            "the flight ended ({status}) without a summary; see the logs in {}",
            out.join("logs").display()
        )
    })?;
    let summary: serde_json::Value = serde_json::from_str(&text)?;
    print_summary_json(&summary);
    if let Some(l) = std::fs::read_to_string(out.join("latency.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    {
        let ms = |k: &str| {
            l[k].as_f64()
                .map(|v| format!("{:.2}", v * 1e-6))
                .unwrap_or_else(|| "-".into())
        };
        println!(
            "  scan received -> SET_ATTITUDE_TARGET: n {} p50 {} p99 {} max {} ms (target p99 <= {:.1} ms); from acquisition p99 {} ms",
            l["count"],
            ms("p50_ns"),
            ms("p99_ns"),
            ms("max_ns"),
            l["target_ns"].as_f64().unwrap_or(0.0) * 1e-6,
            l["from_acquisition"]["p99_ns"]
                .as_f64()
                .map(|v| format!("{:.2}", v * 1e-6))
                .unwrap_or_else(|| "-".into())
        );
    }
    if let Some(ev) = std::fs::read_to_string(out.join("events.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    {
        print_faults(&ev);
    }
    if let Ok(h) = std::fs::read_to_string(out.join("health.json")) {
        if let Ok(h) = serde_json::from_str::<serde_json::Value>(&h) {
            print_health(&h);
        }
    }
    Ok(
        if status.success() && summary["pass"].as_bool() == Some(true) {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        },
    )
}

/// Kills any service the supervisor failed to stop (pids from pids.json).
fn reap_leftovers(out: &std::path::Path) {
    let Ok(text) = std::fs::read_to_string(out.join("pids.json")) else {
        return;
    };
    let Ok(pids) = serde_json::from_str::<std::collections::BTreeMap<String, u32>>(&text) else {
        return;
    };
    for (name, pid) in pids {
        let comm = std::fs::read_to_string(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        // the impairment proxy is `haptop netem`; the services, their binaries
        let mark = if name == "netem" {
            "netem".to_string()
        } else {
            launch::binary_name(&name)
        };
        if comm.contains(&mark) {
            eprintln!("haptop: warning: {name} (pid {pid}) outlived the supervisor; killing it");
            launch::signal(pid, libc::SIGKILL);
        }
    }
}

fn print_summary_json(s: &serde_json::Value) {
    println!(
        "scenario {} ({}): {}",
        s["scenario"].as_str().unwrap_or("?"),
        s["mode"].as_str().unwrap_or("?"),
        if s["pass"].as_bool() == Some(true) {
            "PASS"
        } else {
            "FAIL"
        }
    );
    println!(
        "  min clearance {:.3} m, setpoint {:.3} m, collision {}, max tracking error {:.3} m",
        s["min_clearance_m"].as_f64().unwrap_or(f64::NAN),
        s["min_setpoint_clearance_m"].as_f64().unwrap_or(f64::NAN),
        s["collision"],
        s["max_tracking_error_m"].as_f64().unwrap_or(f64::NAN)
    );
    for c in s["checks"].as_array().into_iter().flatten() {
        println!(
            "  {} {:<40} {:>12.4}  {}",
            if c["pass"].as_bool() == Some(true) {
                "ok  "
            } else {
                "FAIL"
            },
            c["name"].as_str().unwrap_or("?"),
            c["value"].as_f64().unwrap_or(f64::NAN),
            c["limit"].as_str().unwrap_or("")
        );
    }
}

/// Each injected fault's course (`events.json`'s `faults`).
fn print_faults(ev: &serde_json::Value) {
    let ms = |s: &serde_json::Value| {
        s["after_ms"]
            .as_f64()
            .map(|v| format!("+{v:.1} ms"))
            .unwrap_or_else(|| "-".into())
    };
    for c in ev["faults"].as_array().into_iter().flatten() {
        println!(
            "  fault {} {} of {} at t = {} s ({}): detected {} {}, restarted {}, first output {}, safe hover {}",
            c["index"],
            c["kind"].as_str().unwrap_or("?"),
            c["target"].as_str().unwrap_or("?"),
            c["injected_t_s"]
                .as_f64()
                .map(|t| format!("{t:.3}"))
                .unwrap_or_else(|| "- (not injected)".into()),
            c["at"].as_str().unwrap_or("?"),
            c["detected"]["event"].as_str().unwrap_or(""),
            ms(&c["detected"]),
            ms(&c["restarted"]),
            ms(&c["first_output"]),
            ms(&c["safe_hover"]),
        );
    }
}

fn print_health(h: &serde_json::Value) {
    println!(
        "  {:<11} {:>7} {:>9} {:>9} {:>9} {:>9} {:>7} {:>6}",
        "service", "pid", "rate Hz", "p50 us", "p99 us", "p99.9 us", "misses", "cpu %"
    );
    for (name, r) in h["services"].as_object().into_iter().flatten() {
        println!(
            "  {:<11} {:>7} {:>9.2} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>6.2}",
            name,
            r["pid"],
            r["rate_hz"].as_f64().unwrap_or(0.0),
            r["wake_p50_us"].as_f64().unwrap_or(0.0),
            r["wake_p99_us"].as_f64().unwrap_or(0.0),
            r["wake_p999_us"].as_f64().unwrap_or(0.0),
            r["deadline_misses"],
            100.0 * r["cpu_share"].as_f64().unwrap_or(0.0)
        );
    }
    for r in h["reference"]["runs"].as_array().into_iter().flatten() {
        println!(
            "  cyclictest  period {:>6} us prio {:>2} cpu {:>2}: p50 {:>6.1} p99 {:>7.1} p99.9 {:>7.1} max {:>8.1} us",
            r["period_us"], r["priority"],
            r["cpu"].as_u64().map_or("-".to_string(), |n| n.to_string()),
            r["p50_us"].as_f64().unwrap_or(0.0),
            r["p99_us"].as_f64().unwrap_or(0.0),
            r["p999_us"].as_f64().unwrap_or(0.0),
            r["max_us"].as_f64().unwrap_or(0.0)
        );
    }
    let note = h["reference"]["note"].as_str().unwrap_or("");
    if !note.is_empty() {
        println!("  reference: {note}");
    }
}

fn progress_bar(quiet: bool, label: &str) -> impl FnMut(f64) + '_ {
    let mut last = -1i64;
    move |f: f64| {
        if quiet {
            return;
        }
        let pct = (f * 100.0).round() as i64;
        if pct != last {
            last = pct;
            let n = (pct / 5) as usize;
            eprint!("\r{label} [{:<20}] {pct:3}%", "#".repeat(n));
            if pct >= 100 {
                eprintln!();
            }
            let _ = std::io::stderr().flush();
        }
    }
}

fn sim_in_process(s: Scenario, out: &std::path::Path, quiet: bool) -> Result<ExitCode> {
    let p = FlightParams::default();
    let cp = sim::check_params(&p);
    let label = format!("flying {} in process", s.name);
    let t0 = std::time::Instant::now();
    let (summary, f) = sim::fly_in_process(s, p, progress_bar(quiet, &label));
    let wall_s = t0.elapsed().as_secs_f64();
    sim::write_in_process_outputs(out, &f, &summary, &cp)
        .with_context(|| format!("writing the flight outputs to {}", out.display()))?;
    print_summary(&summary);
    if !quiet {
        eprintln!(
            "{:.1} s flown in {:.2} s ({:.0}x real time); outputs in {}",
            summary.duration_s,
            wall_s,
            summary.duration_s / wall_s.max(1e-9),
            out.display()
        );
    }
    Ok(if summary.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn print_summary(s: &sim::report::Summary) {
    println!(
        "scenario {} ({}): {}",
        s.scenario,
        s.mode,
        if s.pass { "PASS" } else { "FAIL" }
    );
    println!(
        "  min clearance {:.3} m, setpoint {:.3} m, collision {}, max tracking error {:.3} m",
        s.min_clearance_m, s.min_setpoint_clearance_m, s.collision, s.max_tracking_error_m
    );
    for c in &s.checks {
        println!(
            "  {} {:<40} {:>12.4}  {}",
            if c.pass { "ok  " } else { "FAIL" },
            c.name,
            c.value,
            c.limit
        );
    }
}

#[cfg(test)]
mod domain_tests {
    use super::flight_domains;

    fn cfg_file(tag: &str, text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("haptop-dom-{tag}-{}.toml", std::process::id()));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn domains_come_from_flags_then_config_then_defaults() {
        assert_eq!(
            flight_domains(None, None, None, false).unwrap(),
            ("haptop_uav_".into(), "haptop_uav_".into())
        );
        let same = cfg_file(
            "same",
            "[domains]\nvehicle_prefix = \"fleet_a_\"\nground_prefix = \"fleet_a_\"\n",
        );
        assert_eq!(
            flight_domains(Some(&same), None, None, false).unwrap(),
            ("fleet_a_".into(), "fleet_a_".into())
        );
        // flags win over the file
        assert_eq!(
            flight_domains(Some(&same), Some("x_".into()), Some("x_".into()), false).unwrap(),
            ("x_".into(), "x_".into())
        );
        let _ = std::fs::remove_file(same);
    }

    #[test]
    fn split_domains_are_joined_by_the_link_and_link_needs_two() {
        let split = cfg_file(
            "split",
            "[domains]\nvehicle_prefix = \"v_\"\nground_prefix = \"g_\"\n",
        );
        // the default (link): the file's two domains
        assert_eq!(
            flight_domains(Some(&split), None, None, true).unwrap(),
            ("v_".into(), "g_".into())
        );
        // --one-domain: one domain, whatever the file splits
        assert_eq!(
            flight_domains(Some(&split), None, None, false).unwrap(),
            ("v_".into(), "v_".into())
        );
        let e = flight_domains(None, Some("t_".into()), Some("g_".into()), false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--one-domain") && e.contains("\"g_\""), "{e}");
        // --link alone: the ground gets a domain of its own
        assert_eq!(
            flight_domains(None, Some("t_".into()), None, true).unwrap(),
            ("t_".into(), "t_gs_".into())
        );
        let e = flight_domains(None, Some("t_".into()), Some("t_".into()), true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("domain of its own"), "{e}");
        let _ = std::fs::remove_file(split);
    }

    #[test]
    fn a_bad_config_is_a_file_line_error() {
        let bad = cfg_file("bad", "[domains]\nvehicle_prefx = \"v_\"\n");
        let e = flight_domains(Some(&bad), None, None, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains(":2:"), "{e}");
        assert!(e.contains("vehicle_prefx"), "{e}");
        let _ = std::fs::remove_file(bad);
    }
}
