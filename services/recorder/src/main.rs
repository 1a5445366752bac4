//! `haptop-recorder`: the flight recorder process (see the crate doc and
//! `docs/recorder.md`). `haptop-recorder --domain PREFIX --out DIR` records
//! until SIGTERM/SIGINT; `haptop-recorder replay FILE.mcap --service
//! avoidance` re-runs a service over a recording (as `haptop replay`).

use clap::{Parser, Subcommand};
use recorder::cli::{RecordArgs, ReplayArgs};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "haptop-recorder",
    version,
    about = "Record every haptop topic of an iceoryx2 domain to MCAP",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    record: Option<RecordArgs>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Re-run a service over a recording and compare with its recorded output.
    Replay(ReplayArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match (cli.cmd, cli.record) {
        (Some(Cmd::Replay(a)), _) => recorder::cli::replay_main(&a),
        (None, Some(a)) => recorder::cli::record_main(&a),
        (None, None) => {
            eprintln!("haptop-recorder: give --out DIR (see --help)");
            ExitCode::from(2)
        }
    }
}
