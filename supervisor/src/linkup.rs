//! The WiFi link of a simulated flight (issue 6): when the ground station
//! and the vehicle run in two iceoryx2 domains, the supervisor starts the
//! two `link` processes (`uav-link` listening, `gs-link` connecting) with the
//! flight's credentials, and, when the flight asks for an impaired link or
//! its scenario has a `link_loss` fault, the `haptop netem` proxy between
//! them. The only way from one domain to the other is then the link.

use anyhow::{bail, Context, Result};
use std::net::UdpSocket;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The link's part of a flight's arguments.
#[derive(Debug, Clone, Default)]
pub struct LinkArgs {
    /// Credentials (`ca.pem`, `gs.pem`, `gs.key`, `uav.pem`, `uav.key`);
    /// `None`: a fresh set in `OUT/keys`.
    pub keys: Option<PathBuf>,
    /// `haptop netem` impairment (`loss=0.1,delay_ms=20,jitter_ms=10`).
    pub impair: Option<String>,
    /// Partition windows `START_S+DURATION_S` (netem, from its start).
    pub partitions: Vec<String>,
}

impl LinkArgs {
    /// Whether the link goes through the impairment proxy.
    pub fn proxied(&self) -> bool {
        self.impair.is_some() || !self.partitions.is_empty()
    }

    /// The arguments that carry these settings to `haptop supervise`.
    pub fn to_cli(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(k) = &self.keys {
            v.extend(["--keys".to_string(), k.display().to_string()]);
        }
        if let Some(i) = &self.impair {
            v.extend(["--link-impair".to_string(), i.clone()]);
        }
        for p in &self.partitions {
            v.extend(["--link-partition".to_string(), p.clone()]);
        }
        v
    }
}

/// The vehicle id of simulated flights (key expressions `haptop/<id>/…`).
pub const SIM_VEHICLE_ID: &str = "uav1";

/// A running flight's link: addresses, credentials and the proxy.
pub struct Plan {
    pub keys: PathBuf,
    /// UDP port the vehicle link listens on.
    pub uav_port: u16,
    /// Port the ground link connects to (the proxy's when impaired).
    pub connect_port: u16,
    pub netem: Option<Child>,
}

/// A free UDP port on loopback (bound then released; the link binds it
/// right after).
fn free_udp_port() -> Result<u16> {
    let s = UdpSocket::bind("127.0.0.1:0").context("finding a free UDP port")?;
    Ok(s.local_addr()?.port())
}

impl Plan {
    /// Credentials, ports, and the proxy when asked for (`a` impairs the
    /// link, or `proxy`: a scenario's `link_loss` cuts it there by signal,
    /// SIGUSR1 cuts, SIGUSR2 heals). `adopt`: the ports of the running
    /// flight are in `OUT/link_ports.json`.
    pub fn start(a: &LinkArgs, out: &Path, adopt: bool, proxy: bool) -> Result<Plan> {
        let keys = match &a.keys {
            Some(k) => k.clone(),
            None => out.join("keys"),
        };
        if a.keys.is_none() && !keys.join("ca.pem").is_file() {
            link::keys::generate(&keys, SIM_VEHICLE_ID, &[], false)
                .map_err(|e| anyhow::anyhow!("generating the link credentials: {e}"))?;
        }
        for f in ["ca.pem", "gs.pem", "gs.key", "uav.pem", "uav.key"] {
            if !keys.join(f).is_file() {
                bail!(
                    "{}: missing {f}; `haptop keys --out {}` makes a set",
                    keys.display(),
                    keys.display()
                );
            }
        }
        let ports_file = out.join("link_ports.json");
        if adopt {
            let text = std::fs::read_to_string(&ports_file)
                .with_context(|| format!("reading {}", ports_file.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text)?;
            let p = |k: &str| {
                v[k].as_u64()
                    .map(|p| p as u16)
                    .context("bad link_ports.json")
            };
            return Ok(Plan {
                keys,
                uav_port: p("uav_port")?,
                connect_port: p("connect_port")?,
                netem: None,
            });
        }
        let uav_port = free_udp_port()?;
        let mut plan = Plan {
            keys,
            uav_port,
            connect_port: uav_port,
            netem: None,
        };
        if a.proxied() || proxy {
            let port = loop {
                let p = free_udp_port()?;
                if p != uav_port {
                    break p;
                }
            };
            let exe = std::env::current_exe().context("locating haptop")?;
            let mut cmd = Command::new(exe);
            cmd.arg("netem")
                .arg("--listen")
                .arg(format!("127.0.0.1:{port}"))
                .arg("--forward")
                .arg(format!("127.0.0.1:{uav_port}"))
                .arg("--report")
                .arg(out.join("netem.json"));
            if let Some(i) = &a.impair {
                let imp = crate::netem::Impairment::parse(i)?;
                cmd.args([
                    "--loss".to_string(),
                    imp.loss.to_string(),
                    "--burst-len".into(),
                    imp.burst_len.to_string(),
                    "--delay-ms".into(),
                    imp.delay_ms.to_string(),
                    "--jitter-ms".into(),
                    imp.jitter_ms.to_string(),
                ]);
                if imp.reorder {
                    cmd.arg("--reorder");
                }
            }
            for p in &a.partitions {
                cmd.arg("--partition").arg(p);
            }
            let log = std::fs::File::create(out.join("logs").join("netem.log"))?;
            cmd.stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .process_group(0);
            plan.netem = Some(cmd.spawn().context("starting haptop netem")?);
            plan.connect_port = port;
        }
        std::fs::write(
            &ports_file,
            serde_json::json!({"uav_port": plan.uav_port, "connect_port": plan.connect_port})
                .to_string()
                + "\n",
        )?;
        Ok(plan)
    }

    /// The link-specific arguments of `gs-link` or `uav-link`.
    pub fn service_args(&self, name: &str) -> Vec<String> {
        let mut v = vec![
            "--vehicle-id".to_string(),
            SIM_VEHICLE_ID.to_string(),
            "--keys".into(),
            self.keys.display().to_string(),
        ];
        match name {
            "uav-link" => v.extend([
                "--listen".to_string(),
                format!("quic/127.0.0.1:{}", self.uav_port),
            ]),
            _ => v.extend([
                "--connect".to_string(),
                format!("quic/127.0.0.1:{}", self.connect_port),
            ]),
        }
        v
    }

    pub fn netem_pid(&self) -> Option<u32> {
        self.netem.as_ref().map(|c| c.id())
    }

    /// Stops the proxy (SIGTERM: it writes its final report).
    pub fn stop(&mut self) {
        if let Some(mut c) = self.netem.take() {
            crate::launch::signal(c.id(), libc::SIGTERM);
            let end = std::time::Instant::now() + std::time::Duration::from_secs(2);
            while std::time::Instant::now() < end {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Plan {
    fn drop(&mut self) {
        self.stop();
    }
}
