//! `ins`: the supervisor binary. Subcommands live in `commands/`.

mod commands;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Strapdown INS supervisor.
#[derive(Debug, Parser)]
#[command(name = "ins", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Multi-position calibration (lecture 22): estimate accelerometer bias, scale factor and
    /// misalignment and the gyro biases from static recordings, and write the calibration file.
    #[command(after_help = commands::calibrate::EXAMPLE)]
    Calibrate {
        /// The plan: site latitude and the static positions (recording, format, orientation).
        plan: PathBuf,
        /// Where to write the calibration TOML.
        #[arg(long, short)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calibrate { plan, out } => commands::calibrate::run(&plan, &out),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ins: error: {e}");
            ExitCode::FAILURE
        }
    }
}
