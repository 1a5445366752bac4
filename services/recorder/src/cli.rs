//! Command-line arguments of the recorder and the replay, shared by the
//! `haptop-recorder` binary and the `haptop record` / `haptop replay`
//! subcommands.

use crate::record::RecordOptions;
use crate::replay::ReplayOptions;
use crate::sink::SinkOptions;
use clap::{Args, ValueEnum};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

/// Record every topic of a domain to MCAP.
#[derive(Args, Debug, Clone)]
pub struct RecordArgs {
    /// iceoryx2 domain (resource prefix) to record.
    #[arg(long, default_value = ipc_types::DEFAULT_VEHICLE_PREFIX)]
    pub domain: String,
    /// Output directory (MCAP files and recording.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Start a new file when the current one reaches this size [MiB]; 0 = never.
    #[arg(long, default_value_t = 256.0)]
    pub rotate_mib: f64,
    /// Start a new file when the current one has been open this long [s]; 0 = never.
    #[arg(long, default_value_t = 600)]
    pub rotate_s: u64,
    /// Close a chunk when it holds this much (uncompressed) data [KiB]: a
    /// crash loses at most the open chunk.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=65536))]
    pub chunk_kib: u64,
    /// Close a chunk when it has been open this long [ms].
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=60000))]
    pub chunk_ms: u64,
    /// Poll rate of every topic [Hz].
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u32).range(1..=20000))]
    pub poll_hz: u32,
    /// zstd compression level of the chunks (1 fast .. 19 small).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=19))]
    pub zstd_level: u32,
    /// Stop after this long [s]; 0 = until SIGTERM or SIGINT.
    #[arg(long, default_value_t = 0.0)]
    pub duration_s: f64,
    /// KEY=VALUE stored in the files' `haptop.recording` metadata (e.g.
    /// scenario=wall, read by `haptop plot`). Repeatable.
    #[arg(long, value_name = "KEY=VALUE")]
    pub meta: Vec<String>,
    /// A file attached to every MCAP file (e.g. the scenario or the host
    /// configuration). Repeatable.
    #[arg(long, value_name = "PATH")]
    pub attach: Vec<PathBuf>,
    /// Print nothing but errors and the final counts.
    #[arg(long, short)]
    pub quiet: bool,
}

fn media_type(p: &std::path::Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()) {
        Some("toml") => "application/toml",
        Some("json") => "application/json",
        Some("yaml" | "yml") => "application/yaml",
        Some("txt" | "md") => "text/plain",
        _ => "application/octet-stream",
    }
}

impl RecordArgs {
    /// The recorder's options (reads the attachments).
    pub fn options(&self) -> Result<RecordOptions, String> {
        let mut metadata = BTreeMap::new();
        for kv in &self.meta {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| format!("--meta {kv:?}: expected KEY=VALUE"))?;
            metadata.insert(k.trim().to_string(), v.to_string());
        }
        metadata.insert("domain".into(), self.domain.clone());
        let mut attachments = Vec::new();
        for p in &self.attach {
            let data = std::fs::read(p).map_err(|e| format!("--attach {}: {e}", p.display()))?;
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            attachments.push((name, media_type(p).to_string(), data));
        }
        if !(self.rotate_mib >= 0.0 && self.rotate_mib.is_finite()) {
            return Err(format!("--rotate-mib {}: must be >= 0", self.rotate_mib));
        }
        if !(self.duration_s >= 0.0 && self.duration_s.is_finite()) {
            return Err(format!("--duration-s {}: must be >= 0", self.duration_s));
        }
        Ok(RecordOptions {
            domain: self.domain.clone(),
            sink: SinkOptions {
                out_dir: self.out.clone(),
                chunk_kib: self.chunk_kib,
                chunk_ms: self.chunk_ms,
                rotate_mib: self.rotate_mib,
                rotate_s: self.rotate_s,
                zstd_level: self.zstd_level,
                metadata,
                attachments,
            },
            poll_hz: self.poll_hz,
            duration_s: self.duration_s,
            queue_len: 65_536,
            quiet: self.quiet,
        })
    }
}

/// Runs a recording in the foreground; prints the per-channel counts.
pub fn record_main(a: &RecordArgs) -> ExitCode {
    haptop_runtime::log::init("haptop-recorder");
    let run = a.options().and_then(|o| crate::record::run(&o));
    match run {
        Ok(rep) => {
            print!("{}", rep.table());
            ExitCode::SUCCESS
        }
        Err(e) => {
            haptop_runtime::log::error!("haptop-recorder: error: {e}");
            ExitCode::from(2)
        }
    }
}

/// A service that `replay` can re-run.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayService {
    /// Laser projection, v_ob and the blind-spot gate, against the
    /// recorded ObstacleVelocity.
    Avoidance,
}

/// Re-run a service over a recording and compare with its recorded output.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// MCAP files, or a recording directory (all its files, in order).
    #[arg(required = true)]
    pub recording: Vec<PathBuf>,
    /// The service to re-run.
    #[arg(long, value_enum)]
    pub service: ReplayService,
    /// Largest accepted |v_ob difference| [m/s].
    #[arg(long, default_value_t = 1e-6)]
    pub tol_mps: f64,
    /// Largest accepted |d_min difference| [m].
    #[arg(long, default_value_t = 1e-6)]
    pub tol_m: f64,
    /// Largest accepted |yaw_target difference| [rad].
    #[arg(long, default_value_t = 1e-6)]
    pub tol_rad: f64,
    /// How long before its output a cycle may have polled its inputs [us].
    #[arg(long, default_value_t = 1000)]
    pub race_window_us: u64,
}

/// Runs the replay; exit 0 when every compared cycle is within tolerance,
/// 1 when not, 2 on an error (unreadable recording, nothing to compare).
pub fn replay_main(a: &ReplayArgs) -> ExitCode {
    let ReplayService::Avoidance = a.service;
    let o = ReplayOptions {
        tol_mps: a.tol_mps,
        tol_m: a.tol_m,
        tol_rad: a.tol_rad,
        race_window_ns: a.race_window_us * 1_000,
        ..ReplayOptions::default()
    };
    let want = |t: &str| {
        [
            ipc_types::LASER_SCAN.name,
            ipc_types::VEHICLE_STATE.name,
            ipc_types::TRAJECTORY_SETPOINT.name,
            ipc_types::JOYSTICK_SETPOINT.name,
            ipc_types::OBSTACLE_VELOCITY.name,
            ipc_types::OBSTACLE_MAP.name,
        ]
        .contains(&t)
    };
    let mut rec = match crate::read::Recording::read(&a.recording, want) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("replay: error: {e}");
            return ExitCode::from(2);
        }
    };
    let res = crate::replay::replay_avoidance(&mut rec, &o);
    for w in &rec.warnings {
        eprintln!("replay: warning: {w}");
    }
    match res {
        Ok(rep) => {
            print!("{}", rep.text(&o));
            if rep.pass {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("replay: error: {e}");
            ExitCode::from(2)
        }
    }
}
