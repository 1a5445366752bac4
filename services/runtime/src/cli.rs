//! The common `main` of a periodic service process.
//!
//! [`service_main`] parses `--domain PREFIX`, `--config FILE` and
//! `--print-config`, loads the service's parameters (its sections of the
//! host file over the compiled-in defaults, [`crate::config`]), installs the
//! shutdown handler, opens the node (named after the service), builds the
//! service's shell and runs it with [`crate::run_shell`] at its
//! `ipc_types::SERVICES` period. Exit codes: 0 after a clean SIGTERM/SIGINT
//! stop (or after `--print-config`), 1 when the configuration is invalid or
//! the setup fails, 2 on a usage error.

use crate::ipc::IpcNode;
use crate::log::{error, info};
use crate::service_loop::{run_shell, CycleResult};
use crate::shutdown;
use haptop_config_schema::Schema;
use ipc_types::service_by_name;
use std::path::PathBuf;
use std::process::ExitCode;

/// A service's per-cycle body, owning its ports and its algorithm's state.
pub trait ServiceShell {
    /// One cycle at wake-up time `now_ns` (CLOCK_MONOTONIC): poll every
    /// input, check age and plausibility, step the algorithm, publish.
    /// Returns the `ipc_types::fault` bits of the inputs that were stale or
    /// implausible. Must not allocate, lock, format or block.
    fn cycle(&mut self, now_ns: u64) -> CycleResult;

    /// A descriptor whose readability means "an input arrived: run a cycle
    /// now" (a [`crate::WakeListener`]'s), or `None` (the default): the
    /// loop is purely periodic.
    fn wake_fd(&self) -> Option<i32> {
        None
    }

    /// Takes the pending wake-ups without blocking; returns how many there
    /// were (0 = spurious: no event cycle runs).
    fn drain_wake(&mut self) -> u64 {
        0
    }
}

/// Parsed command line of a service process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceArgs {
    /// iceoryx2 domain (config prefix).
    pub domain: String,
    /// `--config FILE`: the host file to read this service's sections from.
    pub config: Option<PathBuf>,
    /// `--print-config`: print the effective parameters and exit.
    pub print_config: bool,
}

/// The usage of `haptop-<name>`: the line, then one line per option.
pub fn usage(name: &str, default_domain: &str) -> String {
    format!(
        "usage: haptop-{name} [--domain PREFIX] [--config FILE] [--print-config]   (default domain {default_domain:?})

  --domain PREFIX  iceoryx2 domain (resource prefix)
  --config FILE    read this service's parameters from its [sections] of the
                   host file FILE (e.g. /etc/haptop/vehicle.toml); any error
                   (unknown key, wrong type, out of range, malformed TOML)
                   refuses the start with file:line:col. Without it: the
                   compiled-in defaults
  --print-config   print the effective parameters as TOML and exit"
    )
}

/// Parses `[--domain PREFIX] [--config FILE] [--print-config] [-h|--help]`
/// (the program name already removed; `--flag=VALUE` works too). An empty
/// value, a missing value, a repeated or an unknown argument is an error
/// carrying the usage.
pub fn parse_service_args<I: IntoIterator<Item = String>>(
    name: &str,
    default_domain: &str,
    args: I,
) -> Result<ServiceArgs, String> {
    let err = |m: String| format!("{m}\n{}", usage(name, default_domain));
    let mut domain: Option<String> = None;
    let mut config: Option<String> = None;
    let mut print_config = false;
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "-h" | "--help" => return Err(usage(name, default_domain)),
            "--print-config" => {
                print_config = true;
                continue;
            }
            _ => {}
        }
        let (flag, inline) = match a.split_once('=') {
            Some((f, v)) if f.starts_with("--") => (f, Some(v.to_string())),
            _ => (a.as_str(), None),
        };
        let slot = match flag {
            "--domain" => &mut domain,
            "--config" => &mut config,
            _ => return Err(err(format!("unknown argument {a:?}"))),
        };
        let v = match inline {
            Some(v) => v,
            None => it
                .next()
                .ok_or_else(|| err(format!("{flag} needs a value")))?,
        };
        if v.is_empty() {
            return Err(err(format!("{flag} must not be empty")));
        }
        if slot.is_some() {
            return Err(err(format!("{flag} given twice")));
        }
        *slot = Some(v);
    }
    Ok(ServiceArgs {
        domain: domain.unwrap_or_else(|| default_domain.to_string()),
        config: config.map(PathBuf::from),
        print_config,
    })
}

/// The whole `main` of a periodic service: see the module doc. Its
/// parameters are `default` overlaid by `schema`'s sections of `--config
/// FILE`; `--print-config` prints them and exits. `build` opens the
/// service's ports on the node and constructs its state from the
/// parameters (setup: it may allocate, wait for a first sample, and fail
/// with a message).
pub fn service_main<R: Clone, S: ServiceShell>(
    name: &'static str,
    default_domain: &str,
    schema: &Schema<R>,
    default: R,
    build: impl FnOnce(&IpcNode, R) -> Result<S, String>,
) -> ExitCode {
    let args = match parse_service_args(name, default_domain, std::env::args().skip(1)) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("haptop-{name}: {e}");
            return ExitCode::from(2);
        }
    };
    let file = args.config.as_deref();
    let params = match crate::config::load_or_exit(schema, default.clone(), file) {
        Ok(p) => p,
        Err(code) => return code,
    };
    if args.print_config {
        return crate::config::print(name, schema, &params, &default, file);
    }
    run_service(name, &args.domain, |node| build(node, params))
}

/// The process part of [`service_main`]: installs the shutdown handler,
/// opens the node, builds the shell and runs it at the service's
/// `ipc_types::SERVICES` period.
pub fn run_service<S: ServiceShell>(
    name: &'static str,
    domain: &str,
    build: impl FnOnce(&IpcNode) -> Result<S, String>,
) -> ExitCode {
    crate::log::init(&format!("haptop-{name}"));
    let Some((_, spec)) = service_by_name(name) else {
        error!(service = name, "haptop-{name}: not in ipc_types::SERVICES");
        return ExitCode::from(1);
    };
    if let Err(e) = shutdown::install() {
        error!(service = name, "haptop-{name}: {e}");
        return ExitCode::from(1);
    }
    let node = match crate::open_node(name, domain) {
        Ok(n) => n,
        Err(e) => {
            error!(service = name, "haptop-{name}: {e}");
            return ExitCode::from(1);
        }
    };
    let shell = match build(&node) {
        Ok(s) => s,
        Err(e) => {
            error!(service = name, "haptop-{name}: {e}");
            return ExitCode::from(1);
        }
    };
    info!(service = name, domain, "haptop-{name}: started");
    if shutdown::shutdown_requested() {
        return ExitCode::SUCCESS; // stopped during setup
    }
    let r = run_shell(spec, &node, shell);
    drop(node);
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!(service = name, "haptop-{name}: {e}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(v: &[&str]) -> Result<ServiceArgs, String> {
        parse_service_args("x", "dflt_", v.iter().map(|s| s.to_string()))
    }

    #[test]
    fn domain_argument_forms() {
        assert_eq!(parse(&[]).unwrap().domain, "dflt_");
        assert_eq!(parse(&["--domain", "a_"]).unwrap().domain, "a_");
        assert_eq!(parse(&["--domain=b_"]).unwrap().domain, "b_");
    }

    #[test]
    fn config_argument_forms() {
        let a = parse(&["--config", "/etc/haptop/vehicle.toml", "--print-config"]).unwrap();
        assert_eq!(
            a.config.as_deref(),
            Some(std::path::Path::new("/etc/haptop/vehicle.toml"))
        );
        assert!(a.print_config);
        let a = parse(&["--config=v.toml", "--domain", "a_"]).unwrap();
        assert_eq!(a.config.as_deref(), Some(std::path::Path::new("v.toml")));
        assert!(!a.print_config && a.domain == "a_");
        for bad in [
            &["--config"][..],
            &["--config="][..],
            &["--config", "a", "--config", "b"][..],
        ] {
            let e = parse(bad).expect_err("must fail");
            assert!(e.contains("[--config FILE]"), "{bad:?}: {e}");
        }
    }

    #[test]
    fn usage_errors_carry_the_usage_line() {
        for bad in [
            &["--domain"][..],
            &["--domain="][..],
            &["--domain", "a_", "--domain", "b_"][..],
            &["--frobnicate"][..],
            &["-h"][..],
        ] {
            let e = parse(bad).expect_err("must fail");
            assert!(
                e.contains("usage: haptop-x [--domain PREFIX]"),
                "{bad:?}: {e}"
            );
        }
    }
}
