//! `haptop config`: check a host's configuration file, print the effective
//! configuration with its defaults, and generate the systemd units from it
//! (the schema and the loader are `haptop-config`).

use haptop_config::{load_file, show, units, Config, Profile};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct ConfigArgs {
    #[command(subcommand)]
    cmd: ConfigCmd,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum ProfileArg {
    /// Every section.
    All,
    /// The vehicle's sections (deploy/vehicle.toml).
    Vehicle,
    /// The ground station's sections (deploy/ground.toml).
    Ground,
}

impl From<ProfileArg> for Profile {
    fn from(p: ProfileArg) -> Self {
        match p {
            ProfileArg::All => Profile::All,
            ProfileArg::Vehicle => Profile::Vehicle,
            ProfileArg::Ground => Profile::Ground,
        }
    }
}

#[derive(clap::Subcommand, Debug)]
enum ConfigCmd {
    /// Check FILE: exit 0 if valid, else 1 with one `file:line:col: ...`
    /// message per problem.
    Check { file: PathBuf },
    /// Print the effective configuration (FILE over the defaults, or the
    /// defaults) as TOML, with each key's unit, range and description.
    Show {
        /// Configuration file to apply over the defaults.
        file: Option<PathBuf>,
        /// Which host's sections to print.
        #[arg(long, value_enum, default_value = "all")]
        profile: ProfileArg,
    },
    /// Write the systemd units into DIR, from FILE (or the defaults):
    /// `haptop@<service>.service` of every deployed service (the flight
    /// services and the links) and the vehicle's `haptop-supervisor.service`.
    Units {
        dir: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Which host's units to write.
        #[arg(long, value_enum, default_value = "all")]
        profile: ProfileArg,
    },
}

fn load(file: Option<&PathBuf>) -> Result<Config, ExitCode> {
    match file {
        None => Ok(Config::default()),
        Some(f) => load_file(f).map_err(|e| {
            eprintln!("{e}");
            ExitCode::FAILURE
        }),
    }
}

pub fn run(a: ConfigArgs) -> anyhow::Result<ExitCode> {
    match a.cmd {
        ConfigCmd::Check { file } => match load_file(&file) {
            Ok(_) => {
                println!("{}: ok", file.display());
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprintln!("{e}");
                Ok(ExitCode::FAILURE)
            }
        },
        ConfigCmd::Show { file, profile } => match load(file.as_ref()) {
            Ok(c) => {
                print!("{}", show(&c, profile.into()));
                Ok(ExitCode::SUCCESS)
            }
            Err(code) => Ok(code),
        },
        ConfigCmd::Units {
            dir,
            config,
            profile,
        } => {
            let c = match load(config.as_ref()) {
                Ok(c) => c,
                Err(code) => return Ok(code),
            };
            std::fs::create_dir_all(&dir)?;
            for (name, text) in units(&c, profile.into()) {
                let path = dir.join(name);
                std::fs::write(&path, text)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                println!("{}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
