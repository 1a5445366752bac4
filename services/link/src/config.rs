//! The `[link]` section of the host file: what both link processes read
//! with `--config FILE` (a flag on the command line wins over the file), and
//! what `haptop-config` aggregates for `haptop config check|show|units`.
//!
//! One section, the same keys on both hosts; `endpoint` means this host's
//! side of the link:
//! - on the vehicle (`haptop-uav-link`), the endpoint to listen on
//!   (default [`DEFAULT_LISTEN_ENDPOINT`], every address, UDP port 7447);
//! - on the ground station (`haptop-gs-link`), the vehicle's address to
//!   connect to, e.g. `quic/192.168.1.20:7447`. The default is a listen
//!   address (`0.0.0.0`), which the ground link refuses to connect to: the
//!   ground station's file must name the vehicle.
//!
//! The defaults here are the only ones: the binaries' flags have none of
//! their own.

use crate::streams::validate_vehicle_id;
use crate::zconfig::check_endpoint_syntax;
use haptop_config_schema as cs;

/// Default vehicle id (key expressions `haptop/uav1/…`, certificate names
/// `haptop-gs-uav1`, `haptop-uav-uav1`).
pub const DEFAULT_VEHICLE_ID: &str = "uav1";
/// Default endpoint: the vehicle listens on every address, UDP port 7447.
pub const DEFAULT_LISTEN_ENDPOINT: &str = "quic/0.0.0.0:7447";
/// Default UDP port of the link (the firewall opening).
pub const DEFAULT_PORT: u16 = 7447;
/// Default directory of the link credentials (`ca.pem`, and `gs.pem` +
/// `gs.key` or `uav.pem` + `uav.key`); created mode 0700 by
/// `deploy/install.sh`.
pub const DEFAULT_KEYS_DIR: &str = "/etc/haptop/keys";
/// Default systemd `WatchdogSec=` of the link units \[ms\]. The link is
/// SCHED_OTHER and shares the CPUs with the SCHED_FIFO loops, which may
/// delay it for tens of milliseconds (and this VM freezes every process
/// for up to 100 ms): 2 s is long enough never to restart a live but
/// starved link, and a hung link is a "WiFi lost" for the supervisor
/// within 100 ms anyway (its `LinkState` stops), safe hover included; the
/// watchdog only decides when systemd replaces the process.
pub const DEFAULT_WATCHDOG_MS: u64 = 2_000;

/// The `[link]` parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// Vehicle id, 1–32 characters of `[A-Za-z0-9_-]`.
    pub vehicle_id: String,
    /// `quic/HOST:PORT`: the vehicle's listen endpoint, or on the ground
    /// the vehicle's address (see the module doc).
    pub endpoint: String,
    /// Directory of the link credentials.
    pub keys_dir: String,
    /// systemd `WatchdogSec=` of `haptop@gs-link`/`haptop@uav-link` \[ms\].
    pub watchdog_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            vehicle_id: DEFAULT_VEHICLE_ID.into(),
            endpoint: DEFAULT_LISTEN_ENDPOINT.into(),
            keys_dir: DEFAULT_KEYS_DIR.into(),
            watchdog_ms: DEFAULT_WATCHDOG_MS,
        }
    }
}

impl LinkConfig {
    /// The section of the host file.
    pub const SECTION: &'static str = "link";

    /// The rows of `[link]`. Defaults: `Self::default()`.
    pub const PARAMS: &'static [cs::Param<Self>] = &[
        cs::param_str!(
            "vehicle_id",
            "id",
            "vehicle id: key expressions haptop/<id>/..., certificates haptop-gs-<id>, haptop-uav-<id> (1-32 of A-Z a-z 0-9 _ -)",
            vehicle_id
        ),
        cs::param_str!(
            "endpoint",
            "quic/HOST:PORT",
            "vehicle: the UDP endpoint to listen on; ground station: the vehicle's address to connect to, e.g. quic/192.168.1.20:7447",
            endpoint
        ),
        cs::param_s!(
            "keys_dir",
            "directory of ca.pem and gs.pem/gs.key (ground) or uav.pem/uav.key (vehicle), keys mode 0600",
            keys_dir
        ),
        cs::param_u!(
            "watchdog_ms",
            "ms",
            cs::cc(100.0, 600_000.0),
            "systemd WatchdogSec of the link unit; pinged at half of it",
            u64,
            watchdog_ms
        ),
    ];

    /// What can be checked without the network or the key files: the
    /// vehicle id and the endpoint's syntax (`quic/HOST:PORT`). Resolving
    /// the host and reading the keys happen when the link starts.
    pub fn validate(&self) -> Result<(), String> {
        validate_vehicle_id(&self.vehicle_id)?;
        check_endpoint_syntax(&self.endpoint).map(|_| ())
    }

    /// The schema of a link binary: `[link]` alone, with [`Self::validate`].
    pub fn schema() -> cs::Schema<Self> {
        cs::Schema::single(Self::SECTION, Self::PARAMS, Self::validate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(src: &str) -> Result<LinkConfig, String> {
        let doc = cs::Document::parse("t.toml", src).map_err(|e| e.to_string())?;
        let mut c = LinkConfig::default();
        LinkConfig::schema()
            .load(&doc, &mut c)
            .map_err(|e| e.to_string())?;
        Ok(c)
    }

    #[test]
    fn defaults_are_valid_and_the_port_agrees() {
        let d = LinkConfig::default();
        assert!(d.validate().is_ok());
        assert!(d.endpoint.ends_with(&format!(":{DEFAULT_PORT}")));
        assert_eq!(load("").unwrap(), d);
    }

    #[test]
    fn values_are_read() {
        let c = load("[link]\nvehicle_id = \"hexa-2\"\nendpoint = \"quic/192.168.1.20:7447\"\nkeys_dir = \"/k\"\nwatchdog_ms = 900\n").unwrap();
        assert_eq!(c.vehicle_id, "hexa-2");
        assert_eq!(c.endpoint, "quic/192.168.1.20:7447");
        assert_eq!(c.keys_dir, "/k");
        assert_eq!(c.watchdog_ms, 900);
    }

    #[test]
    fn each_error_class_is_refused_with_its_position() {
        assert_eq!(
            load("[link]\n\nvehicle = \"x\"\n").unwrap_err(),
            "t.toml:3:1: unknown key [link] vehicle; allowed keys: vehicle_id, endpoint, keys_dir, watchdog_ms"
        );
        assert_eq!(
            load("[link]\nvehicle_id = 7\n").unwrap_err(),
            "t.toml:2:14: vehicle_id = 7: wrong type: expected a string (id)"
        );
        assert_eq!(
            load("[link]\nwatchdog_ms = 50\n").unwrap_err(),
            "t.toml:2:15: watchdog_ms = 50: must be in [100, 600000] ms"
        );
        let e = load("[link]\nendpoint = quic/1.2.3.4:7447\n").unwrap_err();
        assert!(
            e.starts_with("t.toml:2:12: malformed configuration: "),
            "{e}"
        );
        let e = load("[link]\nvehicle_id = \"a/b\"\n").unwrap_err();
        assert!(
            e.starts_with("t.toml:1:2: [link]: vehicle id \"a/b\""),
            "{e}"
        );
        let e = load("[link]\nendpoint = \"tcp/1.2.3.4:7447\"\n").unwrap_err();
        assert!(e.starts_with("t.toml:1:2: [link]: bad endpoint"), "{e}");
        // another host's name is fine at check time (no resolution)
        assert!(load("[link]\nendpoint = \"quic/vehicle.invalid:7447\"\n").is_ok());
    }
}
